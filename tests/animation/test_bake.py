"""Baking an animated scene: cache contents, determinism across process splits, errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from implicit_addon.animation.bake import (
    BakeSettings,
    Cache,
    bake,
    clear_cache,
    frame_file,
    mesh_frame,
    parse_frames,
)
from implicit_addon.animation.cache import read_frame_file
from implicit_addon.cli import commands as cli
from implicit_addon.errors import ModelError

ROOT = Path(__file__).resolve().parents[2]
K = np.sqrt(1.0 - 0.5 ** (1.0 / 3.0))  # blender kernel surface radius / R at T = 0.5
SETTINGS = BakeSettings(voxel_size=0.12)


def main(argv):
    """``python -m implicit_addon bake ARGV``, in this process."""
    return cli.main(["bake", *argv])


def moving_scene():
    """Ball 0 slides along x at 0.1 per frame; ball 1 grows. fps 24."""
    return {
        "threshold": 0.5,
        "root": {"type": "sum", "children": [
            {"type": "ball", "center": [0.0, 0.0, 0.0], "radius": 1.0},
            {"type": "ball", "center": [0.0, 3.0, 0.0], "radius": 0.8},
        ]},
        "animation": {"fps": 24, "frame_start": 1, "frame_end": 4, "tracks": [
            {"path": "root.children[0].center", "keys": [[1, [0, 0, 0]], [11, [1, 0, 0]]]},
            {"path": "root.children[1].radius", "keys": [[1, 0.8], [4, 1.1]], "interpolation": "smooth"},
        ]},
    }


def write_scene(tmp_path, scene):
    p = tmp_path / "scene.json"
    p.write_text(json.dumps(scene))
    return p


def test_parse_frames():
    assert parse_frames("1-5") == [1, 2, 3, 4, 5]
    assert parse_frames("1-9:4") == [1, 5, 9]
    assert parse_frames("3, 1, 2-3") == [1, 2, 3]
    assert parse_frames("-2-0") == [-2, -1, 0]
    for bad in ("", "5-1", "a-b", "1-3:0", "1-1000000000"):
        with pytest.raises(ModelError) as e:
            parse_frames(bad)
        assert e.value.path == "frames"


FORMATS = ("usd", "npz")


@pytest.mark.parametrize("fmt", FORMATS)
def test_baked_frames_equal_remeshing_each_frame(tmp_path, fmt):
    s = moving_scene()
    cache = bake(s, tmp_path / "cache", frames="1-3", settings=SETTINGS, frame_format=fmt)
    assert cache.frames == [1, 2, 3] and cache.fps == 24 and cache.frame_format == fmt
    for f in (1, 2, 3):
        baked, meta = read_frame_file(cache.path(f), fmt)
        fresh = mesh_frame(s, f, SETTINGS)
        assert meta["frame"] == f and len(fresh.vertices) > 100
        np.testing.assert_array_equal(baked.vertices, fresh.vertices.astype(np.float32))
        np.testing.assert_array_equal(baked.faces, fresh.faces)
        np.testing.assert_array_equal(baked.normals, fresh.normals.astype(np.float32))
        assert set(baked.vertex_attributes) == set(fresh.vertex_attributes)
        for k, a in fresh.vertex_attributes.items():
            np.testing.assert_array_equal(baked.vertex_attributes[k], np.asarray(a).astype(
                np.float32 if np.asarray(a).dtype.kind == "f" else np.int32))
        assert cache.verify(f)
        np.testing.assert_array_equal(cache.load(f).vertices, baked.vertices)
    # The sliding ball moves the mesh: frame 3 reaches 0.2 further along +x than frame 1.
    x1 = cache.load(1).vertices[:, 0].max()
    x3 = cache.load(3).vertices[:, 0].max()
    assert x3 - x1 == pytest.approx(0.2, abs=0.06)


def test_velocity_in_the_cache_is_per_second_along_the_motion(tmp_path):
    s = moving_scene()
    cache = bake(s, tmp_path / "c", frames="2", settings=SETTINGS)
    m = cache.load(2)
    v = m.vertex_attributes["velocity"]
    sliding = m.vertices[:, 1] < 1.5  # the ball at y = 0
    # 0.1 units per frame at 24 fps = 2.4 units per second along +x, everywhere on that ball.
    np.testing.assert_allclose(v[sliding], np.tile([2.4, 0, 0], (sliding.sum(), 1)), atol=0.05)
    # The growing ball's vertices move outward (radial component > 0).
    grow = ~sliding
    radial = np.sum(v[grow] * (m.vertices[grow] - [0, 3, 0]), axis=1)
    assert np.all(radial > 0)


def cache_files(d):
    """Every file of a cache folder (relative paths, sorted), the marker included."""
    return sorted(p.relative_to(d).as_posix() for p in Path(d).rglob("*") if p.is_file())


@pytest.mark.parametrize("fmt", FORMATS)
def test_two_processes_baking_halves_match_one_process_byte_for_byte(tmp_path, fmt):
    scene = write_scene(tmp_path, moving_scene())
    whole, split, pooled = tmp_path / "whole", tmp_path / "split", tmp_path / "pooled"
    common = ["--voxel-size", "0.12", "-q", "--format", fmt]
    assert main([str(scene), "--frames", "1-4", "--out", str(whole), *common]) == 0
    cmd = [sys.executable, "-m", "implicit_addon", "bake", str(scene), "--out", str(split), *common,
           "--frames"]
    procs = [subprocess.Popen(cmd + [r], cwd=ROOT, stderr=subprocess.PIPE, text=True) for r in ("3-4", "1-2")]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    assert main([str(scene), "--frames", "1-4", "--out", str(pooled), "--jobs", "2", *common]) == 0
    names = cache_files(whole)
    stages = ["bake.usda", "manifest.usda"] if fmt == "usd" else []
    assert names == sorted([".implicit_cache", "index.json", "scene.json", *stages]
                           + [Cache(whole).path(f).relative_to(whole).as_posix() for f in range(1, 5)])
    for other in (split, pooled):
        assert cache_files(other) == names
        for n in names:
            assert (whole / n).read_bytes() == (other / n).read_bytes(), n


def test_cache_refuses_foreign_directories_and_other_scenes(tmp_path):
    d = tmp_path / "c"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    with pytest.raises(ModelError, match="not a cache"):
        bake(moving_scene(), d, frames="1", settings=SETTINGS)
    assert (d / "notes.txt").read_text() == "mine" and not (d / "index.json").exists()

    c2 = tmp_path / "c2"
    bake(moving_scene(), c2, frames="1", settings=SETTINGS, frame_format="npz")
    other = moving_scene()
    other["root"]["children"][1]["radius"] = 0.7
    with pytest.raises(ModelError, match="another scene"):
        bake(other, c2, frames="1", settings=SETTINGS, frame_format="npz")
    assert Cache(c2).frames == [1]
    bake(other, c2, frames="2", settings=SETTINGS, overwrite=True, frame_format="npz")
    assert Cache(c2).frames == [2] and not (c2 / frame_file(1)).exists()  # the old scene's frames are gone

    (c2 / "keep.txt").write_text("x")
    assert clear_cache(c2) == 4  # marker, index, scene, one frame
    assert sorted(p.name for p in c2.iterdir()) == ["keep.txt"]


def test_bad_scene_is_refused_before_anything_is_written(tmp_path, capsys):
    s = moving_scene()
    s["animation"]["tracks"][0]["path"] = "root.children[7].center"
    p = write_scene(tmp_path, s)
    out = tmp_path / "out"
    assert main([str(p), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "animation.tracks[0].path" in err and "out of range" in err
    assert "\n" not in err and not out.exists()
    p = write_scene(tmp_path, moving_scene())
    assert main([str(p), "--out", str(out), "--frames", "4-1"]) == 2
    assert "backwards" in capsys.readouterr().err


def test_a_frame_that_breaks_the_model_names_the_frame(tmp_path):
    s = moving_scene()
    # The radius crosses zero between frames 2 (0.2) and 3 (-0.4): frame 3's scene is invalid.
    s["animation"]["tracks"][1] = {"path": "root.children[1].radius", "keys": [[1, 0.8], [3, -0.4]]}
    with pytest.raises(ModelError) as e:
        bake(s, tmp_path / "c", frames="1-3", settings=SETTINGS)
    assert "frame 3" in str(e.value) and "radius" in str(e.value)
    assert str(e.value).count("at frame") == 1, str(e.value)
    # Bad input is refused before frames 1-2 are meshed: nothing is half-written.
    assert not (tmp_path / "c").exists()
    p = write_scene(tmp_path, s)
    assert main([str(p), "--out", str(tmp_path / "d"), "--frames", "1-3", "-q"]) == 2
    assert not (tmp_path / "d").exists()


def test_budget_refusal_names_the_frame_and_corrupt_caches_are_reported(tmp_path):
    with pytest.raises(ModelError) as e:
        bake(moving_scene(), tmp_path / "c", frames="2",
             settings=BakeSettings(voxel_size=0.12, budget_bytes=1000))
    assert "at frame 2" in str(e.value)
    assert not (tmp_path / "c").exists()  # the refused bake leaves no directory behind
    # ... but keeps a cache that was already there
    bake(moving_scene(), tmp_path / "c", frames="1", settings=SETTINGS)
    with pytest.raises(ModelError):
        bake(moving_scene(), tmp_path / "c", frames="2",
             settings=BakeSettings(voxel_size=0.12, budget_bytes=1000), overwrite=True)
    assert (tmp_path / "c").is_dir()
    (tmp_path / "c" / "index.json").write_text("{not json")
    with pytest.raises(ModelError, match="unreadable cache index"):
        Cache(tmp_path / "c")
    assert Cache.open(tmp_path / "nowhere") is None
    # A frame file changed after baking fails verification.
    cache = bake(moving_scene(), tmp_path / "d", frames="1", settings=SETTINGS)
    p = cache.path(1)
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    assert not cache.verify(1)


def test_cli_usage_errors_are_one_line(tmp_path, capsys):
    scene = write_scene(tmp_path, moving_scene())
    for argv in ([str(scene), "--out", str(tmp_path / "o"), "--jobs", "two"],
                 [str(scene)],
                 [str(scene), "--out", str(tmp_path / "o"), "--budget", "lots"],
                 [str(scene), "--out", str(tmp_path / "o"), "--voxel-size", "-1"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error:") and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()
    # Bad argument values name the argument, not the scene file.
    for argv, words in (([str(scene), "-o", str(tmp_path / "o"), "--jobs", "0"], "argument --jobs"),
                        ([str(scene), "-o", str(tmp_path / "o"), "--frames", "1.5"], "argument --frames")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {words}") and str(scene) not in err, err
    assert not (tmp_path / "o").exists()


def test_included_parts_are_found_next_to_the_scene_file(tmp_path, monkeypatch):
    """An include resolves against the scene file's folder, not the current directory."""
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "ball.json").write_text(json.dumps(
        {"threshold": 0.5, "root": {"type": "ball", "center": [0, 0, 0], "radius": 1.0}}))
    s = moving_scene()
    s["root"]["children"][0] = {"type": "include", "file": "parts/ball.json"}
    s["animation"]["tracks"] = s["animation"]["tracks"][1:]
    p = write_scene(tmp_path, s)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    cache = bake(p, tmp_path / "c", frames="1", settings=SETTINGS)
    mesh = cache.load(1)
    v = np.asarray(mesh.vertices)
    near = v[np.linalg.norm(v, axis=1) < 1.5]  # the included unit ball, alone near the origin
    np.testing.assert_allclose(np.linalg.norm(near, axis=1), K, atol=0.02)
