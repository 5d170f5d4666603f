"""The benchmark command runs and its correctness gates pass (a smoke run, not a timing)."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.parametrize("blender, compiled", [(True, True), (False, True), (True, False)])
def test_bench_prints_rows_whose_gates_pass(blender, compiled):
    if blender:
        pytest.importorskip("bpy")
    args = ["--balls", "10", "--res", "24", "--reps", "2", "--no-skeleton",
            "--vs-numpy" if compiled else "--no-jit"]
    # With Blender: through scripts/bench.py, which runs the bench inside the extension package so
    # that it gets the add-on's mesh writer (implicit_addon/cli/host.py).
    cmd = ([sys.executable, os.path.join(ROOT, "scripts", "bench.py"), *args] if blender
           else [sys.executable, "-m", "implicit_addon", "bench", *args, "--no-blender"])
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert lines[1].startswith("# compiled kernels (numba" if compiled else "# NumPy only"), lines[1]
    rows = [line for line in lines if line.startswith("| 10 balls")]
    assert len(rows) == 2, out.stdout  # the case, and its stage times below
    stages = [c.strip() for c in rows[1].strip("|").split("|")]
    assert len(stages) == 9 and all(float(x) >= 0 for x in stages[2:6])  # cull, sample, extract, normals
    assert (stages[6] != "—") == blender  # the Blender write, when there is a Blender
    assert (stages[8] != "—") == compiled and (not compiled or float(stages[8]) > 0)  # --vs-numpy's ratio
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    header = [c.strip() for c in next(ln for ln in lines if ln.startswith("| scene")).strip("|").split("|")]
    row = dict(zip(header, cells))
    assert row["edit = full"] == "PASS"  # the edit path's mesh is the from-scratch one
    done, total = (int(x) for x in row["redone blocks"].split(" of "))
    assert 0 < done <= total  # the nudged ball's blocks, of the active ones
    if blender:
        assert "(add-on writer implicit_modeling.operators.convert.mesh_writer)" in out.stdout.splitlines()[0]
        assert row["gate"] == "PASS"  # same vertex count as Blender's metaball, < 1/4 voxel apart
        assert float(row["edit e2e/native"]) > 0
        assert float(row["add-on writer ms"]) >= 0  # the add-on's writer loaded and ran
    assert "FAILED" not in out.stdout


def test_the_mesh_writer_is_found_only_in_the_extension_package(monkeypatch):
    """The engine never loads Blender code by path: top-level it finds no writer (no entry point)."""
    from importlib import metadata

    from implicit_addon.cli import host

    assert host.extension_package("implicit_addon") is None
    assert host.extension_package("bl_ext.user_default.implicit_modeling.implicit_addon") == \
        "bl_ext.user_default.implicit_modeling"
    monkeypatch.setattr(metadata, "entry_points", lambda group: [])
    assert host.extension_mesh_writer("implicit_addon") is None
    assert host.extension_mesh_writer("no_such_extension_package.implicit_addon") is None

    class Entry:
        def load(self):
            return "the writer"

    monkeypatch.setattr(metadata, "entry_points", lambda group: [Entry()] if group == host.MESH_WRITER_GROUP
                        else [])
    assert host.extension_mesh_writer("implicit_addon") == "the writer"


def test_bench_skeletal_cases_have_edit_columns_whose_gates_pass():
    cmd = [sys.executable, "-m", "implicit_addon", "bench", "--cases", "capsules,armature,skeleton",
           "--res", "24", "--reps", "1", "--no-blender", "--naive-max", "0", "--clock", "cpu"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert any("times in ms (cpu clock)" in ln for ln in lines), out.stdout  # --clock cpu: process time
    header = [c.strip() for c in next(ln for ln in lines if ln.startswith("| scene")).strip("|").split("|")]
    rows = {}
    for line in out.stdout.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == len(header) and cells[0] in ("capsules", "armature", "skeleton"):
            rows[cells[0]] = dict(zip(header, cells))
    assert set(rows) == {"capsules", "armature", "skeleton"}, out.stdout
    for row in rows.values():
        assert row["edit = full"] == "PASS"  # the edited mesh is the from-scratch one
        done, total = (int(x) for x in row["redone blocks"].split(" of "))
        assert 0 < done < total
    bad = subprocess.run([sys.executable, "-m", "implicit_addon", "bench", "--cases", "spheres"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "unknown case 'spheres'" in bad.stderr
