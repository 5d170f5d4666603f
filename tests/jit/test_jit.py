"""Compiled kernels (numba) = the NumPy reference, bit for bit; the compiled edges are the faces' sides."""

import os
import subprocess
import sys

import numpy as np
import pytest

from implicit_addon import Model, jit
from implicit_addon.field.bounds import Box
from implicit_addon.meshing import analysis as A
from implicit_addon.meshing.marching import extract_blocks
from implicit_addon.meshing.polygonize import BLOCK, Lattice, polygonize
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.nodes.balls import Balls
from implicit_addon.nodes.blends import Sum
from implicit_addon.nodes.skeletons import Segment

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(autouse=True, scope="module")
def compiled():
    """The kernels compiled (or loaded from numba's cache) before these tests compare them."""
    assert jit.wait(timeout=600), jit.status()


def test_numba_is_installed_here():
    # requirements-dev.txt pins numba and the extension bundles it: the compiled path is the one that runs
    assert jit.enabled() and jit.status()["ready"] and jit.status()["error"] == ""


@pytest.fixture
def numpy_only():
    """Run a block with the compiled kernels off, then restore the setting."""

    class Switch:
        def __enter__(self):
            self.old = jit.set_enabled(False)

        def __exit__(self, *exc):
            jit.set_enabled(self.old)

    return Switch()


def blobs(n, seed, mixed=False, spread=None):
    rng = np.random.default_rng(seed)
    s = spread if spread is not None else 1.2 * n ** (1 / 3)
    w = rng.uniform(-1.0, 2.5, n) if mixed else rng.uniform(0.5, 3.0, n)
    w[0] = 2.5  # something to mesh
    colors = rng.uniform(0, 1, (n, 4))
    balls = Balls(rng.uniform(-s, s, (n, 3)), rng.uniform(0.6, 1.8, n), w, kernel="blender", colors=colors,
                  materials=rng.integers(0, 3, n))
    return Model(balls, threshold=0.45)


def same(a, b):
    """Bitwise the same mesh: vertices, faces, normals, every attribute."""
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.normals, b.normals)
    assert a.vertex_attributes.keys() == b.vertex_attributes.keys()
    for k in a.vertex_attributes:
        assert np.array_equal(a.vertex_attributes[k], b.vertex_attributes[k]), k
    for k in a.face_attributes:
        assert np.array_equal(a.face_attributes[k], b.face_attributes[k]), k
    assert a.stats["active_blocks"] == b.stats["active_blocks"]


def sides_are_edges(mesh):
    """``mesh.edges`` is each side of the faces once, and ``corner_edges`` names the right one."""
    e, ce, f = np.asarray(mesh.edges), np.asarray(mesh.corner_edges), np.asarray(mesh.faces, np.int64)
    ref, _ = A.corner_edges(f)
    assert e.dtype == np.int32 and ce.dtype == np.int32 and ce.shape == f.shape
    assert len(e) == len(ref)
    assert np.array_equal(np.unique(np.sort(e, axis=1), axis=0), ref)
    sides = np.sort(np.stack([f.ravel(), f[:, [1, 2, 0]].ravel()], axis=1), axis=1)
    assert np.array_equal(np.sort(e[ce.ravel()], axis=1), sides)


@pytest.mark.parametrize("n, seed, mixed, res", [(1, 0, False, 24), (12, 1, False, 48), (40, 2, True, 64),
                                                 (300, 3, False, 56), (60, 4, True, 40)])
def test_compiled_polygonize_is_the_numpy_one(numpy_only, n, seed, mixed, res):
    model = blobs(n, seed, mixed)
    fast = polygonize(model, resolution=res)
    with numpy_only:
        ref = polygonize(model, resolution=res)
    same(fast, ref)
    assert len(fast.vertices) > 100
    assert ref.edges is None and fast.edges is not None  # only the compiled extraction lists them
    sides_are_edges(fast)
    assert A.is_watertight(fast.faces)


def test_compiled_is_the_numpy_one_with_a_cut_box_and_curvature(numpy_only):
    model = blobs(30, 5)
    box = model.bounds()
    cut = Box(box.lo, 0.5 * (box.lo + box.hi) + 0.37)
    fast = polygonize(model, resolution=50, bounds=cut, curvature=True)
    with numpy_only:
        ref = polygonize(model, resolution=50, bounds=cut, curvature=True)
    same(fast, ref)
    sides_are_edges(fast)
    assert A.is_watertight(fast.faces)  # the cut is capped


def test_compiled_extraction_with_unsampled_neighbours(numpy_only):
    # dropping blocks leaves edges whose owner was not sampled (the fix-up path) and open borders
    model = blobs(50, 6)
    grid = Lattice(model.bounds(), 0.09)
    blocks, _ = grid.cull(model, 2**31)
    values = grid.sample(model, blocks)
    keep = np.arange(len(blocks)) % 5 != 2
    fast = extract_blocks(values[keep], blocks[keep], BLOCK, details=True)
    with numpy_only:
        ref = extract_blocks(values[keep], blocks[keep], BLOCK, details=True)
    for a, b in zip(fast[:4], ref[:4]):
        assert np.array_equal(a, b)
    assert not A.is_watertight(fast.faces)  # the holes are there, as in NumPy
    from implicit_addon.meshing.mesh import Mesh

    sides_are_edges(Mesh(fast.vertices, fast.faces, edges=fast.edges, corner_edges=fast.corner_edges))


def test_block_values_and_intervals_match_numpy(numpy_only):
    balls = blobs(80, 7, mixed=True).root
    h = 0.071
    g = np.array([[i, j, k] for i in range(-6, 6) for j in range(-5, 5) for k in range(-4, 4)])
    origins = h * (g * BLOCK + 0.5)
    lo, hi = origins, origins + BLOCK * h
    fast_v = balls.block_values(origins, h, BLOCK + 1)
    fast_i = balls.interval(lo, hi)
    with numpy_only:
        ref_v = balls.block_values(origins, h, BLOCK + 1)
        ref_i = balls.interval(lo, hi)
    assert np.array_equal(fast_v, ref_v)
    assert np.abs(fast_v).max() > 0.5
    for a, b in zip(fast_i, ref_i):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    # the interval holds the samples (conservative), both ways
    flat = fast_v.reshape(len(g), -1)
    assert np.all(flat.min(axis=1) >= fast_i[0] - 1e-5) and np.all(flat.max(axis=1) <= fast_i[1] + 1e-5)


def test_other_kernels_and_ellipsoids_take_numpy_and_agree(numpy_only):
    rng = np.random.default_rng(8)
    c = rng.uniform(-1.5, 1.5, (20, 3))
    for model in (Model(Balls(c, 0.9, 1.0, kernel="wyvill"), 0.3),
                  Model(Balls(c, 0.9, 1.0, matrices=np.tile(np.diag([1.0, 0.6, 1.3]), (20, 1, 1))), 0.3),
                  Model(Sum([Balls(c, 0.9, 1.5), Segment([0, 0, 0], [1, 1, 0], radius=0.8)]), 0.4)):
        fast = polygonize(model, resolution=40)
        with numpy_only:
            ref = polygonize(model, resolution=40)
        same(fast, ref)
        sides_are_edges(fast)


def test_remesher_full_path_carries_the_compiled_edges_and_edits_keep_them():
    model = blobs(40, 9)
    r = Remesher()
    first = r.polygonize(model, resolution=48)
    assert first.stats["remesh"] == "full"
    sides_are_edges(first)
    c = model.root.centers.copy()
    c[3] += 0.05
    b = model.root
    moved = Model(Balls(c, b.radii, b.weights, kernel="blender", colors=b.colors, materials=b.materials),
                  threshold=0.45)
    edit = r.polygonize(moved, resolution=48)
    assert edit.stats["remesh"] == "incremental"
    sides_are_edges(edit)  # spliced from the compiled ones, no Blender read-back needed


def test_edit_sequences_splice_the_numbered_edges_of_the_compiled_extraction(numpy_only):
    # edit after edit, each splice starts from the edges the last one left: only the sides on the
    # border of the re-extracted blocks are matched to old edges, the others come numbered
    rng = np.random.default_rng(5)
    pts = np.cumsum(rng.uniform(-0.5, 0.5, (16, 3)), axis=0)  # a random walk of 15 segments
    fast, ref = Remesher(reuse_arrays=True), Remesher()
    paths, shared = [], []
    last = None
    for step in range(10):
        pts[(5 * step) % 16] += rng.normal(0, 0.04, 3)
        model = Model(Sum([Segment(pts[k], pts[k + 1], radius=0.3) for k in range(15)]), 0.5)
        a = fast.polygonize(model, voxel_size=0.03, attributes=False)
        with numpy_only:
            b = ref.polygonize(model, voxel_size=0.03, attributes=False)
        same(a, b)
        sides_are_edges(a)
        paths.append(a.stats["remesh"])
        if last is not None:  # spliced into the last edit's arrays (reuse_arrays), not copied
            shared.append(all(np.shares_memory(getattr(a, k), x) for k, x in last.items()))
        last = {k: getattr(a, k) for k in ("vertices", "normals", "faces", "edges", "corner_edges")}
    assert paths[0] == "full" and paths[1:].count("incremental") >= 8, paths
    assert shared.count(True) >= 7, shared


def run_fresh(code, mode):
    env = dict(os.environ, IMPLICIT_JIT=mode)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         check=True, timeout=600)
    return out.stdout.split()


def test_switched_off_by_the_environment():
    code = ("from implicit_addon import jit, Model, Ball, polygonize\n"
            "m = polygonize(Model(Ball(radius=1.0), 0.5), resolution=16)\n"
            "print(jit.wait(60), jit.enabled(), m.edges is None)")
    assert run_fresh(code, "0") == ["False", "False", "True"]


def test_first_use_compiles_in_the_background_and_waiting_blocks():
    # by default the first call gets NumPy (the same mesh) while a thread compiles; "wait" blocks instead
    code = ("from implicit_addon import jit, Model, Ball, polygonize\n"
            "import threading\n"
            "model = Model(Ball(radius=1.0), 0.5)\n"
            "first = jit.kernels() is not None\n"
            "m = polygonize(model, resolution=16)\n"
            "ready = jit.wait(600)\n"
            "m2 = polygonize(model, resolution=16)\n"
            "import numpy as np\n"
            "same = np.array_equal(m.vertices, m2.vertices) and np.array_equal(m.faces, m2.faces)\n"
            "print(first, ready, same, m2.edges is not None, jit.status()['seconds'] > 0)")
    assert run_fresh(code, "1") == ["False", "True", "True", "True", "True"]
    code = "from implicit_addon import jit\nprint(jit.kernels() is not None, jit.status()['ready'])"
    assert run_fresh(code, "wait") == ["True", "True"]
