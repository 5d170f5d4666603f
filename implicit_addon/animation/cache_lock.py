"""A cross-process lock on a cache directory that a killed bake cannot leave behind.

The lock is a directory, ``DIR/.lock`` (``mkdir`` is atomic on every file
system, network ones included), holding ``owner.json``: the host, process id
and time of the bake that holds it. Bakes hold it only while they rewrite the
index (milliseconds), so a waiter can tell a dead owner at once:

- same host, and that process id no longer runs: stale, broken at once;
- another host (a farm sharing a disk): stale once older than ``stale`` seconds;
- an ``owner.json`` that is missing or unreadable for longer than ``stale``
  (a bake killed between ``mkdir`` and writing it): stale.

A lock held longer than ``timeout`` by a live owner is an error naming it.
"""

import json
import os
import socket
import time
import uuid
from pathlib import Path

from ..errors import ModelError

OWNER = "owner.json"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists, owned by someone else
    return True


class CacheLock:
    """``with CacheLock(directory):`` holds ``directory/.lock``.

    Parameters
    ----------
    directory : path
    timeout : float
        Seconds to wait for a live owner before giving up (ModelError).
    stale : float
        Age in seconds after which a lock of another host, or one without a
        readable owner, counts as left behind.
    """

    def __init__(self, directory, timeout=60.0, stale=30.0):
        self.path = Path(directory) / ".lock"
        self.timeout, self.stale = timeout, stale
        self.token = uuid.uuid4().hex

    def owner(self):
        """The holder's record ``{"host", "pid", "time", "token"}``, or ``None``."""
        try:
            return json.loads((self.path / OWNER).read_text("utf-8"))
        except (OSError, ValueError):
            return None

    def _is_stale(self, owner):
        try:
            age = time.time() - self.path.stat().st_mtime
        except OSError:
            return False  # gone meanwhile: just retry
        if not isinstance(owner, dict):
            return age > self.stale
        if owner.get("host") == socket.gethostname() and isinstance(owner.get("pid"), int):
            return not _alive(owner["pid"])
        return age > self.stale

    def _break(self, owner):
        """Remove a stale lock, without removing one a live bake took meanwhile."""
        aside = self.path.with_name(f".lock.stale.{os.getpid()}.{self.token}")
        try:
            os.rename(self.path, aside)
        except OSError:
            return
        try:
            seen = json.loads((aside / OWNER).read_text("utf-8"))
        except (OSError, ValueError):
            seen = None
        if seen != owner:  # another waiter broke it first and a live bake holds this one
            try:
                os.rename(aside, self.path)
                return
            except OSError:
                pass
        for p in aside.iterdir() if aside.is_dir() else ():
            try:
                p.unlink()
            except OSError:
                pass
        try:
            aside.rmdir()
        except OSError:
            pass

    def __enter__(self):
        start = time.monotonic()
        while True:
            try:
                os.mkdir(self.path)
            except FileExistsError:
                owner = self.owner()
                if self._is_stale(owner):
                    self._break(owner)
                    continue
                if time.monotonic() - start > self.timeout:
                    who = (f"pid {owner.get('pid')} on {owner.get('host')}" if isinstance(owner, dict)
                           else "another bake")
                    raise ModelError("", f"{self.path.parent}: cache is locked by {who} "
                                         f"(remove {self.path} if no bake is running)") from None
                time.sleep(0.01)
                continue
            except OSError as e:
                raise ModelError("", f"{self.path.parent}: cannot lock the cache "
                                     f"({e.strerror or e})") from None
            record = {"host": socket.gethostname(), "pid": os.getpid(), "time": time.time(),
                      "token": self.token}
            try:
                (self.path / OWNER).write_text(json.dumps(record), "utf-8")
            except OSError:
                pass  # an owner-less lock is broken by age, never kept forever
            return self

    def __exit__(self, *exc):
        owner = self.owner()
        if isinstance(owner, dict) and owner.get("token") != self.token:
            return  # not ours any more (judged stale and taken over): leave it
        try:
            (self.path / OWNER).unlink()
        except OSError:
            pass
        try:
            os.rmdir(self.path)
        except OSError:
            pass
