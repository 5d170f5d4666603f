"""The particles benchmark: its brute-force reference, its gate (which can fail), and a smoke run."""

import io
import os
import subprocess
import sys

import numpy as np
import pytest

from implicit_addon.cli import bench_particles as BP
from implicit_addon.meshing.mesh import Mesh
from implicit_addon.meshing.polygonize import polygonize

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_the_dense_reference_is_the_kernel_sum_at_every_lattice_point():
    rng = np.random.default_rng(3)
    c = rng.uniform(-1, 1, (40, 3))
    r = rng.uniform(0.3, 0.6, 40)
    h = 0.07
    grid, g0 = BP.dense_reference(c, r, h, chunk=7)  # chunks that split the balls unevenly
    g = np.stack(np.meshgrid(*[np.arange(s) for s in grid.shape], indexing="ij"), -1).reshape(-1, 3)
    p = (g + g0 + 0.5) * h
    d2 = ((p[:, None, :] - c[None]) ** 2).sum(-1) / r**2
    expect = (BP.STIFFNESS * np.maximum(1 - d2, 0) ** 3).sum(1)
    assert np.allclose(grid.ravel(), expect, rtol=0, atol=1e-12)
    assert grid.max() > BP.THRESHOLD  # the reference has a surface to compare against


def test_the_gate_passes_our_mesh_and_fails_a_moved_one():
    c, r = BP.particle_slab(300, seed=1)
    h = BP.SLAB[0] / 48
    mesh = polygonize(BP.slab_model(c, r), voxel_size=h, attributes=False)
    grid, g0 = BP.dense_reference(c, r, h)
    count, dist = BP.gate(mesh, grid, g0, h)
    assert count == len(mesh.vertices) and dist < BP.GATE_VOXELS
    moved = Mesh(mesh.vertices + [0.2 * h, 0.0, 0.0], mesh.faces)  # 0.2 voxel off along x
    assert BP.gate(moved, grid, g0, h)[1] > BP.GATE_VOXELS


def test_the_table_has_a_passing_row_per_case_without_blender():
    out = io.StringIO()
    rows = BP.run_particles(counts=[500], resolutions=[32], reps=2, blender=None, out=out, memory=False)
    assert len(rows) == 1 and rows[0]["gate"] and rows[0]["edit_gate"]
    line = next(ln for ln in out.getvalue().splitlines() if ln.startswith("| 500 |"))
    assert line.count("PASS") == 2


def test_bench_particles_case_with_blender_and_peak_memory():
    pytest.importorskip("bpy")
    args = ["--cases", "particles", "--particles", "2000", "--particle-res", "32", "--reps", "2"]
    out = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bench.py"), *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    header = [c.strip() for c in next(ln for ln in lines if ln.startswith("| blobs")).strip("|").split("|")]
    row = dict(zip(header, [c.strip() for c in next(ln for ln in lines if ln.startswith("| 2000 |"))
                            .strip("|").split("|")]))
    assert int(row["GN verts"]) > 0 and float(row["e2e/GN"]) > 0  # GN's chain ran on the same points
    peak, before = (float(x.strip("()")) for x in row["peak MiB (before scene)"].split())
    assert 0 < before <= peak  # a fresh process's own peaks
    assert row["gate"] == "PASS" and row["edit = full"] == "PASS"
    assert "FAILED" not in out.stdout
