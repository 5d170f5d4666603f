"""The compiled segment fill and normals (implicit_addon.jit.segments) = the NumPy path, bit for bit.

A block sampled by one and its neighbour by the other must share their face
samples exactly (the re-mesher keeps clean blocks from earlier runs, and the
kernels may finish compiling between two runs), so whole meshes must agree.
"""

import numpy as np
import pytest

from implicit_addon import Max, Model, Polyline, Remesher, Segment, Sum, jit, polygonize
from implicit_addon.cli.bench import armature_figure, capsule_figure


@pytest.fixture(autouse=True, scope="module")
def compiled():
    assert jit.wait(timeout=600), jit.status()


def numpy_mesh(model, **kw):
    old = jit.set_enabled(False)
    try:
        return polygonize(model, **kw)
    finally:
        jit.set_enabled(old)


def assert_bitwise(a, b):
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.normals, b.normals)
    for name in b.vertex_attributes:
        assert np.array_equal(a.vertex_attributes[name], b.vertex_attributes[name]), name


def chains(rng, blend, per_point):
    leaves = []
    for i in range(6):
        pts = np.cumsum(rng.normal(0, 0.6, (4, 3)), axis=0)
        radius = rng.uniform(0.35, 0.6, 4) if per_point else 0.5
        leaves.append(Polyline(pts, radius=radius, weight=rng.uniform(1.0, 2.5), name=f"c{i}"))
    for i in range(6):  # bones: one segment a leaf
        a, b = rng.normal(0, 1.2, (2, 3))
        leaves.append(Segment(a, b, radius=[0.5, 0.4] if per_point else 0.45, weight=2.0, name=f"b{i}"))
    return Model(blend(leaves), 0.6)


@pytest.mark.parametrize("blend", [Sum, Max])
@pytest.mark.parametrize("per_point", [False, True])
def test_compiled_fill_and_normals_are_the_numpy_ones(blend, per_point):
    model = chains(np.random.default_rng(4), blend, per_point)
    a = polygonize(model, voxel_size=0.08)
    assert len(a.vertices) > 1000
    assert_bitwise(a, numpy_mesh(model, voxel_size=0.08))


@pytest.mark.parametrize("figure", [capsule_figure, armature_figure])
def test_the_figures_mesh_bitwise_alike(figure):
    model = figure()[0]
    assert_bitwise(polygonize(model, resolution=64), numpy_mesh(model, resolution=64))


def test_an_edit_after_the_kernels_switch_on_gives_the_full_mesh():
    # the first meshing in NumPy, the edit's dirty blocks compiled: the seams still close
    rng = np.random.default_rng(2)
    model = chains(rng, Sum, True)
    rm = Remesher()
    old = jit.set_enabled(False)
    try:
        rm.polygonize(model, voxel_size=0.08)
    finally:
        jit.set_enabled(old)
    leaves = list(model.root.children)
    last = leaves[-1].points
    moved = Segment(last[0] + 0.1, last[1], radius=[0.5, 0.4], weight=2.0, name="b5")
    edited = Model(Sum(leaves[:-1] + [moved]), 0.6)
    mesh = rm.polygonize(edited, voxel_size=0.08)
    assert mesh.stats["remesh"] == "incremental", mesh.stats["remesh_reason"]
    ref = numpy_mesh(edited, voxel_size=0.08)
    va, vb = np.asarray(mesh.vertices), ref.vertices
    oa, ob = np.lexsort(va.T[::-1]), np.lexsort(vb.T[::-1])
    assert va.shape == vb.shape and np.abs(va[oa] - vb[ob]).max() < 1e-12


def test_curve_normals_come_from_the_compiled_nearest_element_kernel(monkeypatch):
    # leaves of several segments (curves) under a sum: the compiled kernel takes each leaf's
    # nearest element in float32 and its gradient in float64, as nearest_in_blocks does
    from implicit_addon.cli.bench import skeleton_scene

    segments = jit.kernels().segments
    calls = []
    kernel = segments.nearest_gradients
    monkeypatch.setattr(segments, "nearest_gradients", lambda *a: calls.append(len(a[0])) or kernel(*a))
    model = skeleton_scene()[0]
    a = polygonize(model, resolution=64)
    assert calls and sum(calls) == len(a.vertices)
    assert_bitwise(a, numpy_mesh(model, resolution=64))
