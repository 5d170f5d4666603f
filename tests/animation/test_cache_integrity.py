"""Damaged and shared caches (issue 12, items 5, 13-15): every load verifies, writers never clobber.

Each case makes the damage a user or a farm would: a truncated, bit-flipped,
swapped or forged frame file, a malformed index entry, an unreadable index,
a lock left by a killed bake, concurrent ``--overwrite`` bakes, ``--clear``
on a folder that is not a cache, a cache folder that cannot be written.
"""

import json
import os
import shutil
import socket
import subprocess
import sys
import time

import pytest
from test_bake import ROOT, SETTINGS, main, moving_scene, write_scene

from implicit_addon.animation.bake import Cache, CacheFrameError, bake, clear_cache, mesh_frame, scene_hash
from implicit_addon.animation.cache import INDEX, MARKER, FrameFiles, is_cache_dir
from implicit_addon.animation.cache_lock import CacheLock
from implicit_addon.animation.tracks import scene_at
from implicit_addon.errors import ModelError

FORMATS = ("usd", "npz")


@pytest.fixture(scope="module", params=FORMATS)
def baked(request, tmp_path_factory):
    """A pristine 4-frame cache of each format (copied by each test before damaging it)."""
    d = tmp_path_factory.mktemp(f"baked_{request.param}") / "cache"
    bake(moving_scene(), d, frames="1-4", settings=SETTINGS, frame_format=request.param)
    return d


@pytest.fixture
def cache_copy(baked, tmp_path):
    d = tmp_path / "cache"
    shutil.copytree(baked, d)
    return d


def rewrite_index(d, change):
    index = json.loads((d / INDEX).read_text())
    change(index)
    (d / INDEX).write_text(json.dumps(index))


def test_a_pristine_cache_verifies_and_loads_every_frame(cache_copy):
    cache = Cache(cache_copy)
    assert cache.frames == [1, 2, 3, 4] and cache.problems() == {}
    for f in cache.frames:
        assert len(cache.load(f).vertices) == cache.entry(f)["vertices"] > 100


@pytest.mark.parametrize("damage", ["truncated", "bit-flipped", "swapped", "emptied"])
def test_a_damaged_frame_file_is_reported_and_the_others_still_load(cache_copy, damage):
    cache = Cache(cache_copy)
    p = cache.path(2)
    data = p.read_bytes()
    if damage == "truncated":
        p.write_bytes(data[: len(data) // 2])
    elif damage == "bit-flipped":
        b = bytearray(data)
        b[len(b) // 3] ^= 0x10
        p.write_bytes(bytes(b))
    elif damage == "swapped":  # a valid frame 3 copied over frame 2 (different vertex count)
        p.write_bytes(cache.path(3).read_bytes())
        assert cache.entry(3)["vertices"] != cache.entry(2)["vertices"]
    else:
        p.write_bytes(b"")
    cache = Cache(cache_copy)
    problem = cache.check(2)
    assert problem.startswith("frame 2:") and "does not match the cache index" in problem, problem
    with pytest.raises(CacheFrameError) as e:
        cache.load(2)
    assert e.value.frame == 2 and "\n" not in str(e.value)
    for f in (1, 3, 4):  # one bad frame blocks no other
        assert cache.check(f) is None and len(cache.load(f).vertices) == cache.entry(f)["vertices"]


def test_a_swap_with_a_forged_index_digest_is_caught_by_the_frame_metadata(cache_copy):
    """Frame 3's file over frame 2 AND its digest forged into the index: the file still says frame 3."""
    cache = Cache(cache_copy)
    cache.path(2).write_bytes(cache.path(3).read_bytes())
    rewrite_index(cache_copy, lambda ix: ix["frames"][1].update(sha256=cache.entry(3)["sha256"]))
    problem = Cache(cache_copy).check(2)
    assert "holds frame 3, the index says 2" in problem, problem


def test_a_forged_frame_of_another_scene_is_refused(cache_copy):
    """A well-formed file written for another scene, with its digest forged into the index."""
    cache = Cache(cache_copy)
    other = moving_scene()
    other["root"]["children"][1]["center"] = [0.0, 3.3, 0.0]  # not animated: frame 2's scene differs
    scratch = cache_copy.parent / "scratch"  # the frame encoder alone, writing elsewhere
    scratch.mkdir()
    files = FrameFiles(scratch, SETTINGS, 24.0, scene_hash(other), cache.frame_format)
    entry = files.encode(2, mesh_frame(other, 2, SETTINGS), scene_hash(scene_at(other, 2)))
    cache.path(2).write_bytes((scratch / entry["file"]).read_bytes())
    rewrite_index(cache_copy, lambda ix: ix["frames"][1].update(sha256=entry["sha256"]))
    problem = Cache(cache_copy).check(2)
    assert problem is not None and "scene_hash" in problem, problem


def test_a_file_that_is_not_a_frame_at_all_is_reported_not_raised(cache_copy):
    cache = Cache(cache_copy)
    junk = b"PK\x03\x04 not really a zip" if cache.frame_format == "npz" else b"PXR-USDC garbage"
    cache.path(1).write_bytes(junk)
    rewrite_index(cache_copy, lambda ix: ix["frames"][0].update(
        sha256=__import__("hashlib").sha256(junk).hexdigest()))
    problem = Cache(cache_copy).check(1)
    assert problem.startswith("frame 1:") and "not a readable" in problem, problem


def test_one_malformed_index_entry_does_not_block_the_other_frames(cache_copy):
    def damage(ix):
        ix["frames"][0]["sha256"] = 5
        ix["frames"][1]["file"] = "../../etc/passwd"
        ix["frames"].append("nonsense")

    rewrite_index(cache_copy, damage)
    cache = Cache(cache_copy)
    assert cache.frames == [3, 4] and len(cache.bad_entries) == 3
    assert any("no sha256" in b for b in cache.bad_entries)
    assert any("not a path inside the cache" in b for b in cache.bad_entries)
    assert len(cache.load(3).vertices) > 100


def test_bake_verify_lists_missing_and_damaged_frames(cache_copy, capsys):
    assert main(["--verify", "--out", str(cache_copy), "--frames", "1-4"]) == 0
    Cache(cache_copy).path(3).unlink()
    assert main(["--verify", "--out", str(cache_copy), "--frames", "1-6", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "3 of 6 frames bad or missing (missing: 5-6)" in err
    assert "frame 3:" in err and "is missing" in err


def test_an_unreadable_index_is_rebuilt_from_the_verified_frames(cache_copy, tmp_path):
    """A partial re-bake after the index got damaged keeps every valid frame (44 frames lost before)."""
    fmt = Cache(cache_copy).frame_format
    good = {f: Cache(cache_copy).entry(f) for f in (1, 2, 4)}
    p3 = Cache(cache_copy).path(3)
    b = bytearray(p3.read_bytes())
    b[len(b) // 2] ^= 0xFF  # frame 3 damaged too: it must not come back
    p3.write_bytes(bytes(b))
    (cache_copy / INDEX).write_text("{broken")
    with pytest.raises(ModelError, match="unreadable cache index"):
        Cache(cache_copy)
    cache = bake(moving_scene(), cache_copy, frames="2", settings=SETTINGS, frame_format=fmt)
    if fmt == "usd":  # the USD reader may or may not decode a flipped byte: the digest then decides
        assert cache.frames in ([1, 2, 4], [1, 2, 3, 4])
        if 3 in cache.frames:
            assert cache.check(3) is None
    else:
        assert cache.frames == [1, 2, 4]
    for f in (1, 4):
        assert cache.entry(f) == good[f] and cache.check(f) is None
    assert cache.check(2) is None


def test_a_lock_left_by_a_killed_bake_does_not_block(tmp_path):
    d = tmp_path / "c"
    bake(moving_scene(), d, frames="1", settings=SETTINGS, frame_format="npz")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    (d / ".lock").mkdir()
    (d / ".lock" / "owner.json").write_text(json.dumps({"host": socket.gethostname(), "pid": int(dead),
                                                        "time": time.time(), "token": "x"}))
    t0 = time.monotonic()
    bake(moving_scene(), d, frames="2", settings=SETTINGS, frame_format="npz")
    assert time.monotonic() - t0 < 30 and Cache(d).frames == [1, 2] and not (d / ".lock").exists()
    # Another host's lock: stale once old, kept while fresh.
    (d / ".lock").mkdir()
    (d / ".lock" / "owner.json").write_text(json.dumps({"host": "farm-node-7", "pid": 1, "time": 0}))
    with pytest.raises(ModelError, match="locked by pid 1 on farm-node-7"):
        with CacheLock(d, timeout=0.2, stale=60):
            pass
    old = time.time() - 120
    os.utime(d / ".lock", (old, old))
    with CacheLock(d, timeout=0.2, stale=60):
        assert json.loads((d / ".lock" / "owner.json").read_text())["pid"] == os.getpid()
    # A live owner (this process) is waited for, then named.
    with CacheLock(d):
        with pytest.raises(ModelError, match=f"locked by pid {os.getpid()}"):
            with CacheLock(d, timeout=0.2):
                pass


def test_concurrent_overwrite_bakes_into_one_new_folder_keep_each_others_files(tmp_path):
    scene = write_scene(tmp_path, moving_scene())
    for trial in range(2):
        out = tmp_path / f"new{trial}"
        cmd = [sys.executable, "-m", "implicit_addon", "bake", str(scene), "--out", str(out), "--overwrite",
               "--voxel-size", "0.12", "--velocity", "none", "--format", "npz", "-q", "--frames"]
        procs = [subprocess.Popen(cmd + [r], cwd=ROOT, stderr=subprocess.PIPE, text=True)
                 for r in ("1-2", "3", "4")]
        for p in procs:
            _, err = p.communicate(timeout=120)
            assert p.returncode == 0, err
        cache = Cache(out)
        assert cache.frames == [1, 2, 3, 4] and cache.problems() == {}
        leftovers = [p.name for p in out.iterdir() if p.name.startswith(".") and p.name != MARKER]
        assert leftovers == []


def test_clear_refuses_a_folder_that_is_not_a_cache(tmp_path, capsys):
    d = tmp_path / "photos"
    d.mkdir()
    for n in ("index.json", "scene.json", "frame_000001.npz"):  # names a cache uses, but not a cache
        (d / n).write_text("mine")
    assert not is_cache_dir(d)
    with pytest.raises(ModelError, match="not an Implicit Modeling cache"):
        clear_cache(d)
    assert main(["--clear", "--out", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1 and "nothing deleted" in err
    assert sorted(p.name for p in d.iterdir()) == ["frame_000001.npz", "index.json", "scene.json"]
    # A cache whose index was damaged is still a cache (its marker): --clear works.
    c = tmp_path / "c"
    bake(moving_scene(), c, frames="1", settings=SETTINGS)
    (c / INDEX).write_text("{broken")
    (c / "notes.txt").write_text("keep")
    assert main(["--clear", "--out", str(c), "-q"]) == 0
    assert sorted(p.name for p in c.iterdir()) == ["notes.txt"]


def test_baking_into_a_place_that_cannot_be_written_is_one_line(tmp_path, capsys):
    scene = write_scene(tmp_path, moving_scene())
    # /sys refuses new folders even to root (chmod would not stop root).
    assert main([str(scene), "-o", "/sys/implicit_cache_test", "--frames", "1", "--format", "npz"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: /sys/implicit_cache_test: cannot write") and err.count("\n") == 1, err
    assert not os.path.exists("/sys/implicit_cache_test")
    # An existing cache made read-only (immutable) keeps its frames and says so in one line.
    d = tmp_path / "kept"
    for fmt in FORMATS:
        if d.exists():
            shutil.rmtree(d)
        bake(moving_scene(), d, frames="1", settings=SETTINGS, frame_format=fmt)
        before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
        if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode != 0:
            pytest.fail("chattr +i is needed to make a folder read-only for root")
        try:
            assert main([str(scene), "-o", str(d), "--frames", "2", "--voxel-size", "0.12",
                         "--format", fmt]) == 2
        finally:
            subprocess.run(["chattr", "-i", str(d)], check=True)
        err = capsys.readouterr().err
        assert err.startswith("error:") and "cannot write" in err and err.count("\n") == 1, err
        assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before


def test_no_frames_is_refused_before_anything_is_written(tmp_path, capsys):
    scene = write_scene(tmp_path, moving_scene())
    d = tmp_path / "c"
    bake(moving_scene(), d, frames="1", settings=SETTINGS)
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    for spec in ("", "5-2"):
        assert main([str(scene), "-o", str(d), "--frames", spec, "--voxel-size", "0.12"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: argument --frames") and err.count("\n") == 1, err
    with pytest.raises(ModelError, match="no frames"):
        bake(moving_scene(), d, frames=[], settings=SETTINGS)
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before
    assert Cache(d).check(1) is None
