"""Atomic file output: a file is replaced whole, or left as it was.

Every writer of the engine and the add-on (scene files, mesh files, bake
caches, Blender-side exports) writes through :func:`atomic_write`, so an
error or an interrupted run never leaves a half-written file behind:

- the data goes to a hidden temporary file beside the target
  (``.NAME.<host>-<pid>-<random>.tmp``), flushed to disk, then renamed over
  the target in one step;
- an existing target keeps its permission bits (a ``0600`` file stays
  ``0600``); a new one gets the usual ``0666 & ~umask``;
- a symbolic link is written through: its target file is replaced, the
  link stays a link;
- a run killed by SIGKILL (or a power cut) cannot remove its temporary
  file, so each write first removes the stale ones of the same target
  that are provably ours and abandoned (:func:`remove_stale`): our name
  pattern, and either written by a process of this host that no longer
  runs or older than :data:`STALE_SECONDS`.
"""

import errno
import hashlib
import os
import re
import socket
import stat
import tempfile
import time
from pathlib import Path

#: A temporary file of ours this old is abandoned, whoever wrote it.
STALE_SECONDS = 24 * 3600
#: Longest target name kept in a temporary file's name (the rest of the
#: name must fit the file system's 255 bytes).
_NAME_KEEP = 180


def _host_tag():
    """Four hex digits naming this host (a pid means nothing on another one)."""
    return hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:4]


def _stem(name):
    return name if len(name.encode("utf-8", "surrogateescape")) <= _NAME_KEEP else name[:_NAME_KEEP // 4]


def _pattern(name):
    """Our temporary files for target ``name``: this version's (host, pid) and the older, anonymous ones."""
    return re.compile(r"\." + re.escape(_stem(name)) + r"\.(?:([0-9a-f]{4})-([0-9]+)-)?[A-Za-z0-9_]{8}\.tmp")


def _running(pid):
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: it runs, as another user
        return True
    return True


def remove_stale(path, now=None):
    """Remove the abandoned temporary files of ours beside ``path``; returns their names.

    A file counts only if its name is one :func:`atomic_write` makes for this
    target, and it was written by a process of this host that no longer runs,
    or is older than :data:`STALE_SECONDS` (another host's, or an older
    version's). Anything else (other programs' files, a write under way) is
    left alone; errors are ignored (the write itself reports what matters).
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    pat = _pattern(path.name)
    host = _host_tag()
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        m = pat.fullmatch(entry.name)
        if m is None:
            continue
        try:
            st = entry.stat(follow_symlinks=False)
            if not stat.S_ISREG(st.st_mode):
                continue
            old = now - st.st_mtime > STALE_SECONDS
            dead = m.group(1) == host and not _running(int(m.group(2)))
            if (old or dead) and int(m.group(2) or -1) != os.getpid():
                os.unlink(entry.path)
                removed.append(entry.name)
        except (OSError, ValueError):
            continue
    return removed


def _umask():
    """The process umask, read without changing it (``os.umask`` sets it, racing other threads)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path, data):
    """Write ``data`` (bytes, or a callable taking a binary file) to ``path`` atomically.

    The data goes to a temporary file in the directory of the file that is
    replaced (the target of ``path`` when it is a symbolic link), which
    replaces it only once fully written and flushed; on any failure the
    temporary file is removed and an existing file is left untouched. The
    replaced file's permission bits are kept.
    """
    path = Path(path)
    if path.is_symlink():  # write through the link: replace what it points to
        path = Path(os.path.realpath(path))
    remove_stale(path)
    directory = path.parent if str(path.parent) else Path(".")
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        mode = 0o666 & ~_umask()
    except OSError as e:
        if e.errno not in (errno.ENOENT, errno.ENOTDIR):
            raise
        mode = 0o666 & ~_umask()
    prefix = f".{_stem(path.name)}.{_host_tag()}-{os.getpid()}-"
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=prefix, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
