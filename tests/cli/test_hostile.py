"""Hostile input through the command line (issue 12): every case exits 2 with one line and writes
nothing, or succeeds; the memory budget holds for the whole run."""

import json
import os
import tracemalloc
from pathlib import Path

import pytest
from test_cli import assert_one_line_error, run_cli, run_main

from implicit_addon.scene.schema import MAX_NODES

MiB = 1 << 20
FIXTURES = Path(__file__).parents[1] / "fixtures" / "hostile"


def write(path, d):
    path.write_text(d if isinstance(d, str) else json.dumps(d))
    return path


SUM = '{"type": "sum", "children": ['


@pytest.mark.parametrize("text, words", [
    ('{"root": {"type": "ball", "radius": 1%s}}' % ("0" * 400), "an integer of 401 digits"),
    ('{"root": {"type": "ball", "radius": 1%s}}' % ("0" * 5000), "an integer of 5001 digits"),
    ('{"root": %s{"type": "ball"}%s}' % (SUM * 200, "]}" * 200), "nested too deeply"),
    ('{"root": {"type": "ball"}, "metadata": %s1%s}' % ('{"a": ' * 600, "}" * 600),
     "metadata: nested too deeply"),
    ('{"root": {"type": "include", "file": "/etc/passwd"}}', "leads outside the folder"),
    ('{"root": {"type": "include", "file": "../x.json"}}', "leads outside the folder"),
])
@pytest.mark.parametrize("command", ["check", "mesh", "flatten"])
def test_hostile_scenes_are_one_line_errors(tmp_path, capsys, text, words, command):
    scene = write(tmp_path / "s.json", text)
    out = tmp_path / ("out.json" if command == "flatten" else "out.ply")
    args = [command, scene] + ([] if command == "check" else ["-o", out])
    assert_one_line_error(run_main(capsys, *args), words)
    assert not out.exists()


def test_include_amplification_is_refused_fast_with_the_limit(tmp_path, capsys):
    write(tmp_path / "l0.json", '{"root":{"type":"ball"}}')
    for lv in range(1, 6):
        kids = ",".join(['{"type":"include","file":"l%d.json"}' % (lv - 1)] * 10)
        write(tmp_path / f"l{lv}.json", '{"root":{"type":"sum","children":[%s]}}' % kids)
    line = assert_one_line_error(run_main(capsys, "check", tmp_path / "l5.json"), "111111 nodes",
                                 "limit of 20000", "--max-nodes")
    assert "l5.json" in line
    r = run_main(capsys, "check", tmp_path / "l3.json", "--max-nodes", "2000")
    assert r.returncode == 0 and "1000 elements" in r.stdout


def test_allow_include_outside_flag(tmp_path, capsys):
    (tmp_path / "parts").mkdir()
    write(tmp_path / "ball.json", {"root": {"type": "ball"}})
    scene = write(tmp_path / "parts" / "s.json", {"root": {"type": "include", "file": "../ball.json"}})
    assert_one_line_error(run_main(capsys, "check", scene), "leads outside")
    assert run_main(capsys, "check", scene, "--allow-include-outside").returncode == 0


def test_a_fifo_include_does_not_hang(tmp_path):
    os.mkfifo(tmp_path / "fifo.json")
    scene = write(tmp_path / "s.json", {"root": {"type": "include", "file": "fifo.json"}})
    r = run_cli("check", scene)  # a subprocess: a hang would hit its timeout
    assert_one_line_error(r, "not a regular file")


def test_a_voxel_size_too_small_for_the_lattice(tmp_path, capsys):
    scene = write(tmp_path / "s.json", {"root": {"type": "ball"}})
    for extra in ([], ["--allow-empty"]):
        out = tmp_path / "o.ply"
        assert_one_line_error(run_main(capsys, "mesh", scene, "-o", out, "--voxel-size", "1e-20", *extra),
                              "voxel_size", "too small")
        assert not out.exists()


ANIMATED = {"root": {"type": "ball", "name": "B", "radius": 1.0},
            "animation": {"frame_start": 1, "frame_end": 2,
                          "tracks": [{"path": "root.radius", "keys": [[1, 1.0], [2, 1.2]]}]}}


def test_bake_refuses_a_voxel_size_too_small_for_the_lattice_and_writes_nothing(tmp_path, capsys):
    """Item 6 through ``bake``: it exited 0 with empty meshes."""
    scene = write(tmp_path / "s.json", ANIMATED)
    out = tmp_path / "cache"
    assert_one_line_error(run_main(capsys, "bake", scene, "--out", out, "--format", "npz",
                                   "--voxel-size", "1e-20"), "voxel_size", "too small")
    assert not out.exists()


def test_bake_confines_includes_unless_allowed(tmp_path, capsys):
    (tmp_path / "parts").mkdir()
    write(tmp_path / "ball.json", {"root": ANIMATED["root"]})
    outside = {"type": "include", "file": "../ball.json"}
    scene = write(tmp_path / "parts" / "s.json", dict(ANIMATED, root=outside))
    out = tmp_path / "cache"
    assert_one_line_error(run_main(capsys, "bake", scene, "--out", out, "--format", "npz"), "leads outside")
    assert not out.exists()
    r = run_main(capsys, "bake", scene, "--out", out, "--format", "npz", "--allow-include-outside")
    assert r.returncode == 0 and "baked 2 frames" in r.stdout, r.stderr


def test_names_with_control_characters_in_the_outputs(tmp_path, capsys):
    evil = "x\nv 1 2 3\nf 1 2 3\nmtllib evil.mtl"
    scene = write(tmp_path / "s.json", {"name": evil, "materials": [evil, "é 名"], "root": {
        "type": "sum", "children": [{"type": "ball", "material": 0},
                                    {"type": "ball", "center": [1.5, 0, 0], "material": 1}]}})
    for out in ("o.obj", "o.ply"):
        r = run_main(capsys, "mesh", scene, "-o", tmp_path / out, "--resolution", "12")
        assert r.returncode == 0, r.stderr
    lines = (tmp_path / "o.obj").read_text("utf-8").splitlines()
    assert not any(line.startswith("mtllib") for line in lines)
    assert sum(line.startswith("o ") for line in lines) == 1
    header = (tmp_path / "o.ply").read_bytes().split(b"end_header")[0]
    header.decode("ascii")
    r = run_main(capsys, "info", scene)
    assert r.returncode == 0 and "mtllib evil.mtl" in r.stdout and "\nmtllib" not in r.stdout


def test_the_ffd_whose_newton_converges_nowhere_meshes(tmp_path, capsys):
    out = tmp_path / "o.ply"
    r = run_main(capsys, "mesh", FIXTURES / "ffd_diverging.json", "-o", out, "--resolution", "8")
    assert r.returncode == 0, r.stderr
    assert out.exists()


def two_million_balls(path):
    """A 2 000 000-ball scene file (about 30 MB), written without building it in memory."""
    centers = ",".join(f"[{x % 97 * 0.5},{x % 89 * 0.5},{x % 83 * 0.5}]" for x in range(1000))
    with open(path, "w") as f:
        f.write('{"root": {"type": "balls", "radii": 0.3, "centers": [')
        f.write(",".join([centers] * 2000))
        f.write("]}}")
    return path


def test_two_million_balls_under_256_mib_stay_within_the_budget(tmp_path, capsys):
    scene = two_million_balls(tmp_path / "big.json")
    out = tmp_path / "big.ply"
    tracemalloc.start()
    try:
        r = run_main(capsys, "mesh", scene, "-o", out, "--budget", "256MiB")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert_one_line_error(r, "over the budget of 256 MiB", "--budget")
    assert peak < 256 * MiB and not out.exists()


def cauchy_scene(path, n, seed=1):
    """``n`` overlapping Cauchy convolution segments at resolution 20 (the slow case of the report)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, 3))
    b = a + rng.normal(0, 0.5, (n, 3))
    root = {"type": "sum", "children": [
        {"type": "segment", "start": p.tolist(), "end": q.tolist(), "radius": 0.3, "surface": "convolution",
         "kernel": "cauchy"} for p, q in zip(a, b)]}
    return write(path, {"root": root, "resolution": 20})


def test_progress_lines_and_the_work_limit(tmp_path, capsys):
    scene = cauchy_scene(tmp_path / "c.json", 8)
    out = tmp_path / "c.ply"
    r = run_main(capsys, "mesh", scene, "-o", out, "--progress")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert lines[0] == "progress: bounds 0%" and lines[-1] == "progress: attributes 100%"
    out.unlink()
    assert_one_line_error(run_main(capsys, "mesh", scene, "-o", out, "--max-work", "1000"),
                          "max_work", "element evaluations, over the limit of 1e+03", "--max-work")
    assert not out.exists()


def test_the_thousand_cauchy_segments_are_warned_up_front_and_stop_on_ctrl_c(tmp_path):
    import signal
    import subprocess
    import sys

    from test_cli import ROOT

    scene = cauchy_scene(tmp_path / "c.json", 1000)
    out = tmp_path / "c.ply"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "implicit_addon", "mesh", str(scene), "-o", str(out),
                             "--progress"], stderr=subprocess.PIPE, text=True, env=env)
    seen = []
    for line in proc.stderr:  # the warning comes before any long work
        seen.append(line)
        if line.startswith("warning: about"):
            break
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert any("element evaluations projected" in s for s in seen), seen
    assert rest.strip().splitlines()[-1] == "error: interrupted; nothing written"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]


def test_bake_takes_the_node_limit_of_the_load_for_every_frame(tmp_path, capsys):
    """``bake --max-nodes``: the tree is counted once, when the scene is read; the frames
    (rebuilt in this process or in workers) are not held to the default limit again."""
    kids = [{"type": "ball", "center": [(i % 100) * 0.2, (i // 100 % 100) * 0.2, (i // 10000) * 0.2],
             "radius": 0.05} for i in range(MAX_NODES + 1)]
    scene = write(tmp_path / "s.json", {"root": {"type": "sum", "children": kids}, "animation": {
        "frame_start": 1, "frame_end": 2,
        "tracks": [{"path": "root.children[0].radius", "keys": [[1, 0.05], [2, 0.08]]}]}})
    out = tmp_path / "cache"
    args = ("bake", scene, "--out", out, "--format", "npz", "--resolution", "8", "--velocity", "none",
            "--quiet")
    assert_one_line_error(run_main(capsys, *args), f"more than the limit of {MAX_NODES}", "--max-nodes")
    assert not out.exists()
    assert_one_line_error(run_main(capsys, *args, "--max-nodes", "10"), "more than the limit of 10")
    r = run_main(capsys, *args, "--max-nodes", str(MAX_NODES + 2))  # the balls and their sum
    assert r.returncode == 0, r.stderr
    assert len(list(out.glob("frame_*.npz"))) == 2
