"""The compiled Wyvill-kernel block paths (``jit/wyvill.py``) = the NumPy reference, bit for bit,
and the surface they mesh is the analytic one."""

import numpy as np
import pytest

from implicit_addon import Model, jit
from implicit_addon.meshing.polygonize import BLOCK, Lattice, polygonize
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.nodes.balls import Balls
from implicit_addon.nodes.blends import Sum


@pytest.fixture(autouse=True, scope="module")
def compiled():
    assert jit.wait(timeout=600), jit.status()


class _NumpyOnly:
    def __enter__(self):
        self.old = jit.set_enabled(False)

    def __exit__(self, *exc):
        jit.set_enabled(self.old)


numpy_only = _NumpyOnly()


def wyvill_blobs(n, seed, mixed=False):
    rng = np.random.default_rng(seed)
    s = 1.2 * n ** (1 / 3)
    w = rng.uniform(-1.0, 2.5, n) if mixed else rng.uniform(0.8, 2.0, n)
    w[0] = 2.5
    return Balls(rng.uniform(-s, s, (n, 3)), rng.uniform(0.8, 2.0, n), w, kernel="wyvill",
                 colors=rng.uniform(0, 1, (n, 4)), materials=rng.integers(0, 3, n))


def same(a, b):
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.normals, b.normals)
    assert a.vertex_attributes.keys() == b.vertex_attributes.keys()
    for k in a.vertex_attributes:
        assert np.array_equal(a.vertex_attributes[k], b.vertex_attributes[k]), k


def _blocks(h):
    g = np.array([[i, j, k] for i in range(-6, 6) for j in range(-5, 5) for k in range(-4, 4)])
    return h * (g * BLOCK + 0.5)


@pytest.mark.parametrize("mixed", [False, True])
def test_block_samples_match_numpy_bitwise(mixed):
    balls = Model(wyvill_blobs(80, 7, mixed), 0.5).root
    origins = _blocks(0.071)
    fast = balls.block_values(origins, 0.071, BLOCK + 1)
    fast_pairs = balls.pack.block_cache[3:]
    with numpy_only:
        ref = balls.block_values(origins, 0.071, BLOCK + 1)
        ref_pairs = balls.pack.block_cache[3:]
    assert fast.dtype == ref.dtype == np.float32
    assert np.array_equal(fast, ref) and np.abs(fast).max() > 0.5
    assert all(np.array_equal(a, b) for a, b in zip(fast_pairs, ref_pairs))


@pytest.mark.parametrize("chunk", [1 << 20, 997])
def test_vertex_values_and_gradients_match_numpy_bitwise(chunk, monkeypatch):
    from implicit_addon.packed import wyvill_blocks

    monkeypatch.setattr(wyvill_blocks, "PAIR_CHUNK", chunk)  # the NumPy twin in one chunk, or many
    balls = Model(wyvill_blobs(60, 3, mixed=True), 0.5).root
    h = 0.09
    origins = _blocks(h)
    rng = np.random.default_rng(1)
    point_block = rng.integers(0, len(origins), 20000)
    points = origins[point_block] + rng.uniform(0, BLOCK * h, (20000, 3))
    balls.block_values(origins, h, BLOCK + 1)  # the pairs the vertices read
    fast = balls.evaluate_in_blocks(points, point_block, origins, h, BLOCK + 1, dtype=np.float32, values=True)
    with numpy_only:
        ref = balls.evaluate_in_blocks(points, point_block, origins, h, BLOCK + 1, dtype=np.float32,
                                       values=True)
    assert np.array_equal(fast[0], ref[0]) and np.array_equal(fast[1], ref[1])
    assert np.abs(fast[1]).max() > 0.1
    # the pointwise evaluation agrees (a spatial query, another summation path)
    v, g = balls.evaluate(points)
    np.testing.assert_allclose(fast[0], v, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast[1], g, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n, seed, mixed, res", [(1, 0, False, 24), (30, 1, False, 48), (50, 2, True, 40)])
def test_compiled_polygonize_is_the_numpy_one(n, seed, mixed, res):
    model = Model(wyvill_blobs(n, seed, mixed), 0.5)
    fast = polygonize(model, resolution=res)
    with numpy_only:
        ref = polygonize(model, resolution=res)
    same(fast, ref)
    assert len(fast.vertices) > 100


def test_incremental_edits_with_the_compiled_kernel_give_the_from_scratch_mesh():
    rng = np.random.default_rng(4)
    c = rng.uniform(-3, 3, (40, 3))
    r = rng.uniform(0.8, 1.6, 40)
    remesher = Remesher()
    for step in range(4):
        c[7] += [0.03, -0.02, 0.01]
        model = Model(Sum([Balls(c[i:i + 1], r[i:i + 1], 1.0, kernel="wyvill") for i in range(40)]), 0.5)
        got = remesher.polygonize(model, voxel_size=0.12)
        with numpy_only:
            ref = polygonize(model, voxel_size=0.12)
        if step:
            assert got.stats["remesh"] == "incremental"
        a, b = got.vertices[np.lexsort(got.vertices.T)], ref.vertices[np.lexsort(ref.vertices.T)]
        assert a.shape == b.shape and np.abs(a - b).max() <= 1e-12
        na, nb = got.normals[np.lexsort(got.vertices.T)], ref.normals[np.lexsort(ref.vertices.T)]
        assert np.abs(na - nb).max() <= 1e-12


def test_one_soft_object_meshes_the_sphere_of_half_its_radius():
    """Wyvill, McPheeters & Wyvill: D(R/2) = 1/2, so one ball of weight 1 at threshold 1/2 is the
    sphere of radius R/2, with radial normals."""
    R = 2.0
    mesh = polygonize(Model(Balls([[0.1, -0.2, 0.3]], [R], [1.0], kernel="wyvill"), 0.5), voxel_size=0.05)
    q = mesh.vertices - [0.1, -0.2, 0.3]
    d = np.linalg.norm(q, axis=1)
    assert np.abs(d - R / 2).max() < 2e-3
    assert np.abs(np.einsum("ni,ni->n", mesh.normals, q / d[:, None]) - 1).max() < 1e-3
    assert jit.enabled() and Lattice is not None


@pytest.mark.parametrize("rest, chunk", [(False, 1 << 20), (True, 1 << 20), (True, 997)])
def test_vertex_attributes_match_numpy_bitwise_and_the_pointwise_blend(rest, chunk, monkeypatch):
    from implicit_addon.field.attributes import AttributeAccumulator
    from implicit_addon.packed import wyvill_blocks

    monkeypatch.setattr(wyvill_blocks, "PAIR_CHUNK", chunk)

    balls = Model(wyvill_blobs(60, 5, mixed=True), 0.5).root
    h = 0.09
    origins = _blocks(h)
    rng = np.random.default_rng(2)
    point_block = rng.integers(0, len(origins), 20000)
    points = origins[point_block] + rng.uniform(0, BLOCK * h, (20000, 3))
    balls.block_values(origins, h, BLOCK + 1)
    accs = []
    for compiled in (True, False):
        acc = AttributeAccumulator(len(points), rest=rest)
        if compiled:
            balls.accumulate_attributes_in_blocks(points, acc, point_block, origins, h, BLOCK + 1)
        else:
            with numpy_only:
                balls.accumulate_attributes_in_blocks(points, acc, point_block, origins, h, BLOCK + 1)
        accs.append(acc)
    fast, ref = accs
    for k in ("weight", "color", "best", "element", "material") + (("rest",) if rest else ()):
        assert np.array_equal(getattr(fast, k), getattr(ref, k)), k
    assert (fast.element >= 0).mean() > 0.3 and len(np.unique(fast.element)) > 20
    # the pointwise blend (a spatial query per point) names the same elements, the same sums to rounding
    point = AttributeAccumulator(len(points), rest=rest)
    balls.accumulate_attributes(points, point)
    assert np.array_equal(point.element, fast.element) and np.array_equal(point.material, fast.material)
    np.testing.assert_allclose(point.color, fast.color, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(point.weight, fast.weight, rtol=1e-12, atol=1e-12)
    if rest:
        np.testing.assert_allclose(point.rest, fast.rest, rtol=1e-12, atol=1e-12)


def test_block_intervals_match_numpy_and_hold_the_samples():
    balls = Model(wyvill_blobs(80, 9, mixed=True), 0.5).root
    h = 0.071
    origins = _blocks(h)
    lo, hi = origins, origins + BLOCK * h
    fast = balls.interval(lo, hi)
    with numpy_only:
        ref = balls.interval(lo, hi)
    for a, b in zip(fast, ref):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert np.abs(fast[1]).max() > 0.5 and np.abs(fast[0]).max() > 0.1
    v = balls.block_values(origins, h, BLOCK + 1).reshape(len(origins), -1)
    assert np.all(v.min(axis=1) >= fast[0] - 1e-5) and np.all(v.max(axis=1) <= fast[1] + 1e-5)
