"""The command line, run as users run it: ``python -m implicit_addon ...`` in a subprocess."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def assert_same_field(a, b):
    """Equal to the last few ulps: two evaluations of the same tree are not promised to be
    bitwise equal (the engine may sum culled contributions in another order)."""
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


ROOT = Path(__file__).resolve().parents[2]

BALLS = {"type": "balls", "centers": [[0, 0, 0], [1.2, 0, 0], [0, 1.2, 0]], "radii": [1, 1, 0.8],
         "weights": [1, 1, 1]}
PRECIOUS = b"an artist's earlier mesh\n"


def run_cli(*args, cwd=None, stdin=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("IMPLICIT_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "implicit_addon", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or ROOT, env=env, timeout=120, input=stdin)


def write_scene(tmp_path, root=None, filename="scene.json", raw=None, **top):
    f = tmp_path / filename
    if raw is None:
        raw = json.dumps({"format": "implicit-modeling-scene", "version": 1, "threshold": 0.5,
                          "root": root if root is not None else BALLS, **top}, indent=2)
    f.write_text(raw)
    return f


class Result:
    """What a CLI run gave: like subprocess.CompletedProcess."""

    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def run_main(capsys, *args):
    """The CLI in this process (fast; the subprocess tests cover the real entry point)."""
    from implicit_addon.cli import commands as cli

    rc = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return Result(rc, out, err)


def assert_one_line_error(r, *fragments):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: ")
    assert "Traceback" not in r.stderr
    for frag in fragments:
        assert frag in lines[0], lines[0]
    return lines[0]


# ----------------------------------------------------------------------
# bad input: one line, exact path, exit 2, no output written or truncated
# ----------------------------------------------------------------------
BAD = {
    "malformed": ('{\n  "root": {"type": "ball",\n    "radius": 1\n    "center": [0, 0, 0]}\n}\n',
                  "line 4, column 5"),
    "unknown_type": ('{"root": {"type": "metaball", "radius": 1}}',
                     "root.type: unknown node type 'metaball'"),
    "missing_field": ('{"root": {"type": "balls", "radii": [1, 1]}}', "root.centers: missing"),
    "wrong_type": ('{"root": {"type": "ball", "radius": [1]}}', "root.radius: must be a number"),
    "nan": ('{"root": {"type": "ball", "center": [0, NaN, 0]}}', "root.center[1]: must be a finite number"),
    "infinity": ('{"root": {"type": "ball", "weight": Infinity}}', "root.weight: must be a finite number"),
    "zero_radius": ('{"root": {"type": "balls", "centers": [[0,0,0],[1,0,0]], "radii": [1, 0]}}',
                    "root.radii[1]: must be > 0"),
    "negative_radius": ('{"root": {"type": "ball", "radius": -1}}', "root.radius: must be > 0"),
    "absurd_resolution": ('{"root": {"type": "ball"}, "resolution": 1e12}', "resolution: must be"),
    "not_json_object": ("[1, 2, 3]", "must be a JSON object"),
    "nested_zero_radius": (json.dumps({"root": {"type": "sum", "children": [
        {"type": "ball"}, {"type": "ball", "center": [1, 0, 0]}, {"type": "ball", "center": [2, 0, 0]},
        {"type": "ball", "center": [3, 0, 0], "radius": 0}]}}), "root.children[3].radius: must be > 0"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scene_gives_one_line_and_keeps_output(tmp_path, case):
    text, expected = BAD[case]
    scene = write_scene(tmp_path, raw=text)
    out = tmp_path / "out.ply"
    out.write_bytes(PRECIOUS)
    r = run_cli("mesh", scene, "-o", out, "--resolution", 16)
    line = assert_one_line_error(r, expected)
    assert line.startswith(f"error: {scene}: ")
    assert out.read_bytes() == PRECIOUS
    assert sorted(os.listdir(tmp_path)) == ["out.ply", "scene.json"]  # no temp file left behind
    assert r.stdout == ""


@pytest.mark.parametrize("case", ["malformed", "zero_radius", "nan"])
def test_info_and_check_report_the_same_errors(tmp_path, capsys, case):
    text, expected = BAD[case]
    scene = write_scene(tmp_path, raw=text)
    assert_one_line_error(run_main(capsys, "info", scene), expected)
    assert_one_line_error(run_main(capsys, "check", scene), expected)


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--resolution", "1000000"], "--resolution: must be <="),
        (["--resolution", "-3"], "--resolution: must be >= 2"),
        (["--resolution", "lots"], "--resolution: must be an integer"),
        (["--voxel-size", "0"], "--voxel-size: must be a finite number > 0"),
        (["--voxel-size", "nan"], "--voxel-size: must be a finite number > 0"),
        (["--voxel-size", "0.1", "--resolution", "8"], "not allowed with"),
        (["--adaptivity", "2"], "--adaptivity: must be in [0, 1]"),
        (["--mesher", "magic"], "invalid choice"),
        (["--bounds", "0", "0", "0", "1", "-1", "1"], "--bounds: each max"),
    ],
)
def test_bad_options_give_one_line(tmp_path, capsys, args, expected):
    scene = write_scene(tmp_path)
    out = tmp_path / "out.ply"
    out.write_bytes(PRECIOUS)
    assert_one_line_error(run_main(capsys, "mesh", scene, "-o", out, *args), expected)
    assert out.read_bytes() == PRECIOUS


def test_bad_output_paths(tmp_path):
    scene = write_scene(tmp_path)
    assert_one_line_error(run_cli("mesh", scene, "-o", tmp_path / "out.stl"), "out.stl", ".ply or .obj")
    assert_one_line_error(run_cli("mesh", scene, "-o", tmp_path / "no" / "out.ply"), "does not exist")
    assert_one_line_error(run_cli("mesh", scene, "-o", tmp_path / "x.obj", "--ascii"), "--ascii")
    assert sorted(os.listdir(tmp_path)) == ["scene.json"]


def test_missing_scene_file(tmp_path):
    line = assert_one_line_error(run_cli("info", tmp_path / "nope.json"), "nope.json", "no such file")
    assert line.count("nope.json") == 1


def test_no_command_is_usage_error():
    r = run_cli()
    assert r.returncode == 2 and "usage" in r.stderr.lower()


# ----------------------------------------------------------------------
# info / check
# ----------------------------------------------------------------------
def test_info_prints_tree_bounds_and_counts(tmp_path):
    scene = write_scene(tmp_path, name="trio", materials=["skin"])
    r = run_cli("info", scene)
    assert r.returncode == 0, r.stderr
    assert "balls (3 balls, kernel blender)" in r.stdout
    assert "elements:   3" in r.stdout
    assert "name:       trio" in r.stdout and "0=skin" in r.stdout
    assert "bounds:" in r.stdout


def test_info_json_bounds_contain_the_balls(tmp_path):
    scene = write_scene(tmp_path)
    r = run_cli("info", scene, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["elements"] == 3 and s["leaves"] == 1 and s["node_types"] == {"balls": 1}
    lo, hi = np.array(s["bounds"])
    # Each lone ball of weight 1 reaches r = R sqrt(1 - T^(1/3)) on its own; the box must hold that.
    reach = np.array(BALLS["radii"]) * np.sqrt(1 - 0.5 ** (1 / 3))
    c = np.array(BALLS["centers"], float)
    assert np.all(lo <= (c - reach[:, None]).min(axis=0)) and np.all(hi >= (c + reach[:, None]).max(axis=0))
    # ...and no more than the kernels' support.
    assert np.all(lo >= (c - np.array(BALLS["radii"])[:, None]).min(axis=0) - 1e-9)


def test_check_many_files(tmp_path):
    good = write_scene(tmp_path, filename="good.json")
    bad = write_scene(tmp_path, filename="bad.json", raw='{"root": {"type": "ball", "radius": 0}}')
    r = run_cli("check", good, bad)
    assert r.returncode == 2
    assert f"ok: {good}: 3 elements" in r.stdout
    assert_one_line_error(r, "bad.json: root.radius: must be > 0")


# ----------------------------------------------------------------------
# mesh
# ----------------------------------------------------------------------
def reference_mesh(scene, **kw):
    from implicit_addon.meshing.polygonize import polygonize
    from implicit_addon.scene.readers import read_scene

    s = read_scene(scene)
    settings = s.mesh_settings()
    settings.update(kw)
    return polygonize(s.model, **settings)


@pytest.mark.parametrize("suffix, extra", [(".ply", []), (".ply", ["--ascii"]), (".obj", [])])
def test_mesh_writes_a_readable_closed_mesh(tmp_path, suffix, extra):
    from implicit_addon.meshing import meshio

    scene = write_scene(tmp_path, materials=["a"])
    out = tmp_path / f"out{suffix}"
    out.write_bytes(PRECIOUS)  # replaced on success
    r = run_cli("mesh", scene, "-o", out, "--resolution", 24, *extra)
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and "closed" in r.stdout
    m = meshio.read_mesh(out)
    ref = reference_mesh(scene, resolution=24)
    assert m.vertex_count == ref.vertex_count > 0 and m.face_count == ref.face_count
    np.testing.assert_allclose(m.vertices, ref.vertices, atol=1e-5 * np.abs(ref.vertices).max())
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-5)
    assert meshio.is_closed(m.faces)
    assert len(np.unique(m.vertices, axis=0)) == m.vertex_count  # welded: each position once
    # Normals point outward: along the offset from the blob's center at the extreme vertex.
    i = np.argmax(m.vertices[:, 0])
    assert m.normals[i, 0] > 0.9
    assert sorted(os.listdir(tmp_path)) == sorted([out.name, "scene.json"])


def test_mesh_voxel_size_and_bounds_options(tmp_path):
    from implicit_addon.meshing import meshio

    scene = write_scene(tmp_path)
    out = tmp_path / "half.ply"
    # A region that cuts the blobs (x < 0.4) instead of the model's own bounds.
    r = run_cli("mesh", scene, "-o", out, "--voxel-size", 0.1, "--bounds", -2, -2, -2, 0.4, 2, 2)
    assert r.returncode == 0, r.stderr
    m = meshio.read_mesh(out)
    ref = reference_mesh(scene, voxel_size=0.1, bounds=((-2, -2, -2), (0.4, 2, 2)))
    assert m.vertex_count == ref.vertex_count
    assert ref.stats["voxel_size"] == 0.1
    # The region is the region: nothing beyond x = 0.4 (cut capped within a voxel), still closed.
    assert m.vertices[:, 0].max() <= 0.4 + 0.1 + 1e-6
    assert m.vertices[:, 0].max() > 0.3 and meshio.is_closed(m.faces)


def test_mesh_over_budget_is_refused_before_allocating(tmp_path):
    scene = write_scene(tmp_path)
    out = tmp_path / "out.ply"
    out.write_bytes(PRECIOUS)
    r = run_cli("mesh", scene, "-o", out, "--resolution", 60000)
    line = assert_one_line_error(r, str(scene))
    assert "budget" in line.lower()
    assert out.read_bytes() == PRECIOUS
    r = run_cli("mesh", scene, "-o", out, "--resolution", 64, "--budget", "1KiB")
    assert "budget" in assert_one_line_error(r).lower()
    assert out.read_bytes() == PRECIOUS


def test_mesh_of_an_empty_surface_is_an_error(tmp_path):
    scene = write_scene(tmp_path, raw=json.dumps({"threshold": 5.0, "root": BALLS}))
    out = tmp_path / "out.ply"
    out.write_bytes(PRECIOUS)
    assert_one_line_error(run_cli("mesh", scene, "-o", out, "--resolution", 16), "surface is empty")
    assert out.read_bytes() == PRECIOUS
    assert run_cli("mesh", scene, "-o", out, "--resolution", 16, "--allow-empty").returncode == 0
    from implicit_addon.meshing import meshio

    assert meshio.read_ply(out).vertex_count == 0


def test_unbounded_model_needs_bounds(tmp_path):
    from implicit_addon.meshing import meshio

    root = {"type": "halfspace", "normal": [0, 0, 1], "offset": 0.25}
    scene = write_scene(tmp_path, root=root)
    out = tmp_path / "plane.obj"
    r = run_cli("mesh", scene, "-o", out, "--resolution", 8)
    assert_one_line_error(r, "bounds")
    assert not out.exists()
    r = run_cli("mesh", scene, "-o", out, "--resolution", 8, "--bounds", -1, -1, -1, 1, 1, 1)
    assert r.returncode == 0, r.stderr
    m = meshio.read_obj(out)
    # A slab capped by the bounds: its top is the plane z = 0.25, exactly (linear field).
    top = m.vertices[:, 2] > 0.2  # lattice planes are at z = ..., -0.125, 0.125 (voxel 0.25)
    np.testing.assert_allclose(m.vertices[top, 2], 0.25, atol=1e-9)
    assert top.sum() > 10 and np.all(np.abs(m.vertices) <= 1 + 0.25 + 1e-9)
    assert meshio.is_closed(m.faces)


def test_frame_applies_the_animation(tmp_path):
    from implicit_addon.meshing import meshio

    example = ROOT / "docs/examples/blobs-to-torus.json"
    r = run_cli("info", example, "--frame", 48)
    assert r.returncode == 0 and "factor=1" in r.stdout and "frame:      48" in r.stdout, r.stdout
    outs = []
    for frame in (1, 48):
        out = tmp_path / f"f{frame}.ply"
        r = run_cli("mesh", example, "-o", out, "--resolution", 32, "--frame", frame)
        assert r.returncode == 0, r.stderr
        outs.append(meshio.read_ply(out))
    # Frame 48 is the torus R = 1, r = 0.3: vertices 0.7..1.3 from the axis, |z| <= 0.3.
    v = outs[1].vertices
    rho = np.hypot(v[:, 0], v[:, 1])
    h = 3.26 / 32
    assert rho.min() > 0.7 - h and rho.max() < 1.3 + h and np.abs(v[:, 2]).max() < 0.3 + h
    assert outs[0].vertex_count != outs[1].vertex_count
    bad = write_scene(tmp_path, raw=json.dumps({"root": {"type": "ball"}, "animation": {
        "tracks": [{"path": "root.radius", "keys": [[1, 1.0], [10, -1.0]]}]}}))
    assert_one_line_error(run_cli("mesh", bad, "-o", tmp_path / "x.ply", "--frame", 10), "root.radius")
    assert not (tmp_path / "x.ply").exists()


# ----------------------------------------------------------------------
# dispatch and internal errors (in process)
# ----------------------------------------------------------------------
def test_bench_and_bake_get_their_arguments(monkeypatch):
    from implicit_addon.cli import bake, bench
    from implicit_addon.cli import commands as cli

    seen = {}
    monkeypatch.setattr(bench, "cmd_bench",
                        lambda args, mesh_writer=None: seen.setdefault("bench", args) and 7)
    monkeypatch.setattr(bake, "cmd_bake", lambda args: seen.setdefault("bake", args) and 7)
    assert cli.main(["bench", "--balls", "10,100", "--res", "24", "--no-blender"]) == 7
    assert cli.main(["bake", "s.json", "--frames", "1-4", "-o", "out"]) == 7
    b, k = seen["bench"], seen["bake"]
    assert (b.balls, b.res, b.reps, b.no_blender, b.mesher) == ([10, 100], [24], 5, True, "auto")
    assert (k.scene, k.frames, k.out, k.jobs, k.velocity) == ("s.json", "1-4", "out", 1, "full")


def test_bench_threads_option_sets_the_kernels_thread_count_and_prints_it(monkeypatch, capsys):
    from implicit_addon.jit import threads

    monkeypatch.delenv("IMPLICIT_THREADS", raising=False)
    old = threads.set_threads(None)
    try:
        r = run_main(capsys, "bench", "--cases", "balls", "--balls", "5", "--res", "16", "--reps", "1",
                     "--no-blender", "--naive-max", "0", "--threads", "1")
        assert r.returncode == 0 and "1 thread(s)" in r.stdout
        assert threads.threads() == 1 and os.environ["IMPLICIT_THREADS"] == "1"  # the child processes' too
    finally:
        threads.set_threads(old)


def test_engine_bug_is_reported_as_internal_error(tmp_path, monkeypatch, capsys):
    from implicit_addon.cli import commands as cli
    from implicit_addon.cli import scenes
    from implicit_addon.scene import readers as scene

    def broken(*args, **kwargs):
        raise KeyError("oops")

    monkeypatch.setattr(scenes, "read_scene", broken)
    f = write_scene(tmp_path)
    assert cli.main(["info", str(f)]) == cli.EXIT_INTERNAL
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: internal error") and "KeyError" in err[0]
    with pytest.raises(KeyError):
        cli.main(["--debug", "info", str(f)])
    assert scene.read_scene is not broken


def test_info_verbose_shows_every_node_box():
    r = run_cli("info", "-v", ROOT / "docs/examples/csg-bracket.json")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if "el, " in ln]
    assert len(lines) == 7  # every node of the tree
    assert any("'bolt hole'" in ln and "unbounded" in ln for ln in lines)  # an infinite quadric cylinder
    plate = next(ln for ln in lines if "'plate'" in ln)
    assert "(-1.5, -0.8, -0.2)..(1.5, 0.8, 0.2)" in plate  # the superellipsoid's own radii


def test_scene_from_standard_input(tmp_path):
    out = tmp_path / "out.obj"
    r = run_cli("mesh", "-", "-o", out, "--resolution", 16, stdin=json.dumps({"root": BALLS}))
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 0
    r = run_cli("info", "-", stdin='{"root": {"type": "ball", "radius": -1}}')
    assert_one_line_error(r, "error: <stdin>: root.radius: must be > 0")


def test_flatten_inlines_includes_and_bakes_a_frame(tmp_path, capsys):
    from implicit_addon.scene.readers import read_scene

    flat = tmp_path / "flat.json"
    r = run_main(capsys, "flatten", ROOT / "docs/examples/assembly.json", "-o", flat)
    assert r.returncode == 0, r.stderr
    assert '"include"' not in flat.read_text()
    p = np.random.default_rng(4).uniform(-1, 1, (2000, 3)) * [1, 1, 1.5] + [0, 0, 1.5]
    a, b = read_scene(flat).model, read_scene(ROOT / "docs/examples/assembly.json").model
    assert_same_field(a.values(p), b.values(p))

    baked = tmp_path / "frame48.json"
    r = run_main(capsys, "flatten", ROOT / "docs/examples/blobs-to-torus.json", "-o", baked, "--frame", 48)
    assert r.returncode == 0, r.stderr
    d = json.loads(baked.read_text())
    assert "animation" not in d and d["root"]["factor"] == 1.0
    ref = read_scene(ROOT / "docs/examples/blobs-to-torus.json", frame=48).model
    assert_same_field(read_scene(baked).model.values(p), ref.values(p))

    baked.write_text("keep")
    assert_one_line_error(run_main(capsys, "flatten", ROOT / "docs/examples/gallery.json", "-o",
                                   tmp_path / "x.ply"), ".json")
    bad = write_scene(tmp_path, raw='{"root": {"type": "ball", "radius": 0}}')
    assert_one_line_error(run_main(capsys, "flatten", bad, "-o", baked), "root.radius")
    assert baked.read_text() == "keep"
