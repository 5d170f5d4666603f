"""Atomic output (issue 12 item 12): stale temporary files of killed runs are cleaned, an existing
file keeps its mode, a symbolic link is written through, a failure leaves the old file."""

import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from implicit_addon import atomic
from implicit_addon.atomic import STALE_SECONDS, atomic_write, remove_stale

ROOT = Path(__file__).resolve().parents[1]

#: A writer that stops half-way (flushes a first part, then waits to be killed).
HALF_WRITER = """
import sys, time
from implicit_addon.atomic import atomic_write
def data(f):
    f.write(b"half"); f.flush()
    print("writing", flush=True)
    time.sleep(60)
atomic_write(sys.argv[1], data)
"""


def tmp_files(folder):
    return sorted(p.name for p in Path(folder).iterdir() if p.name.endswith(".tmp"))


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_writer_leaves_the_target_and_its_temp_file_is_cleaned_next_time(tmp_path, sig):
    target = tmp_path / "mesh.ply"
    target.write_bytes(b"old")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", HALF_WRITER, str(target)], stdout=subprocess.PIPE, env=env)
    assert proc.stdout.readline() == b"writing\n"
    proc.send_signal(sig)
    proc.wait(timeout=30)
    assert target.read_bytes() == b"old"
    left = tmp_files(tmp_path)
    assert len(left) == 1 and left[0].startswith(".mesh.ply.")  # SIGKILL and default SIGTERM leave it
    atomic_write(target, b"new")  # the next run removes it: its writer is gone
    assert target.read_bytes() == b"new" and tmp_files(tmp_path) == []


def test_the_cli_removes_its_temp_file_on_sigterm(tmp_path):
    # the command line turns SIGTERM into an interrupt: nothing is left behind at all
    script = HALF_WRITER.replace("atomic_write(sys.argv[1], data)",
                                 "from implicit_addon.cli import commands\n"
                                 "guard = commands._terminate_as_interrupt()\nguard.__enter__()\n"
                                 "try:\n    atomic_write(sys.argv[1], data)\n"
                                 "except KeyboardInterrupt:\n    sys.exit(130)")
    target = tmp_path / "scene.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE, env=env)
    assert proc.stdout.readline() == b"writing\n"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 130
    assert list(tmp_path.iterdir()) == []


def test_only_our_abandoned_files_are_removed(tmp_path):
    target = tmp_path / "a.obj"
    host = atomic._host_tag()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    names = {
        f".a.obj.{host}-{dead.pid}-abcdefgh.tmp": True,  # ours, its process is gone
        f".a.obj.{host}-{os.getpid()}-abcdefgh.tmp": False,  # ours, a write of this process
        f".a.obj.{host}-1-abcdefgh.tmp": False,  # ours, its process runs (pid 1)
        f".a.obj.ffff-{dead.pid}-abcdefgh.tmp": False,  # another host's, recent
        ".a.obj.abcdefgh.tmp": False,  # an older version's, recent
        ".b.obj.abcdefgh.tmp": False,  # another target's
        f".a.obj.{host}-{dead.pid}-abc.tmp": False,  # not our pattern
        "a.obj.tmp": False,
        ".a.obj.tmp": False,
    }
    for n in names:
        (tmp_path / n).write_bytes(b"x")
    assert sorted(remove_stale(target)) == sorted(n for n, gone in names.items() if gone)
    # a day later everything of ours for this target goes, whoever wrote it
    later = time.time() + STALE_SECONDS + 60
    gone = set(remove_stale(target, now=later))
    assert gone == {f".a.obj.{host}-1-abcdefgh.tmp", f".a.obj.ffff-{dead.pid}-abcdefgh.tmp",
                    ".a.obj.abcdefgh.tmp"}
    assert (tmp_path / f".a.obj.{host}-{os.getpid()}-abcdefgh.tmp").exists()


@pytest.mark.parametrize("mode", [0o600, 0o640, 0o755])
def test_an_existing_file_keeps_its_mode(tmp_path, mode):
    target = tmp_path / "keep.json"
    target.write_bytes(b"old")
    os.chmod(target, mode)
    atomic_write(target, b"new")
    assert stat.S_IMODE(os.stat(target).st_mode) == mode and target.read_bytes() == b"new"


def test_a_new_file_gets_the_umask_mode(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write(tmp_path / "new.json", b"x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "new.json").st_mode) == 0o640


def test_a_symbolic_link_is_written_through(tmp_path):
    (tmp_path / "real").mkdir()
    real = tmp_path / "real" / "mesh.obj"
    real.write_bytes(b"old")
    os.chmod(real, 0o600)
    link = tmp_path / "mesh.obj"
    os.symlink(Path("real") / "mesh.obj", link)
    atomic_write(link, b"new")
    assert link.is_symlink() and os.readlink(link) == str(Path("real") / "mesh.obj")
    assert real.read_bytes() == b"new" and stat.S_IMODE(os.stat(real).st_mode) == 0o600
    dangling = tmp_path / "dangling.obj"
    os.symlink(tmp_path / "real" / "later.obj", dangling)
    atomic_write(dangling, b"made")
    assert dangling.is_symlink() and (tmp_path / "real" / "later.obj").read_bytes() == b"made"


def test_a_failure_keeps_the_old_file_and_leaves_nothing(tmp_path):
    target = tmp_path / "x.ply"
    target.write_bytes(b"old")

    def boom(f):
        f.write(b"partial")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        atomic_write(target, boom)
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["x.ply"]


def test_a_very_long_name_still_writes(tmp_path):
    target = tmp_path / ("n" * 240 + ".ply")
    atomic_write(target, b"x")
    assert target.read_bytes() == b"x"
