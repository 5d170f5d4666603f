"""Kernels split between threads give bitwise the one-thread results; the culling's start level."""

import numpy as np
import pytest

from implicit_addon import Model, jit
from implicit_addon.cli.bench import same_mesh
from implicit_addon.field.spatial import lattice_grid
from implicit_addon.jit import threads
from implicit_addon.meshing import lattice as lattice_module
from implicit_addon.meshing.polygonize import Lattice, polygonize
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.nodes.balls import Balls


@pytest.fixture(autouse=True, scope="module")
def compiled():
    assert jit.wait(timeout=600), jit.status()


@pytest.fixture
def thread_count():
    """Set the thread count inside a test, restored after it."""
    old = threads.set_threads(1)
    yield threads.set_threads
    threads.set_threads(old)


@pytest.fixture
def splits(monkeypatch):
    """Record how many parts every threads.run call got."""
    seen = []
    real = threads.run

    def counting(calls):
        seen.append(len(calls))
        return real(calls)

    monkeypatch.setattr(threads, "run", counting)
    return seen


def slab(n, seed=0, weights=None):
    """``n`` blobs in a 10 x 10 x 2 slab, crowded as particles are (radii 1-2 mean spacings)."""
    rng = np.random.default_rng(seed)
    side = np.array([10.0, 10.0, 2.0])
    spacing = (np.prod(side) / n) ** (1 / 3)
    centers = rng.uniform(0, 1, (n, 3)) * side
    radii = rng.uniform(1.0, 2.0, n) * spacing
    w = np.full(n, 2.0) if weights is None else weights
    return Model(Balls(centers, radii, w, kernel="blender"), threshold=0.6)


def test_cuts_cover_the_items_in_parts_of_about_equal_work():
    w = np.r_[np.ones(1000), np.full(1000, 3.0)]
    c = threads.cuts(w, parts=2, minimum=0)
    assert c[0] == 0 and c[-1] == 2000 and len(c) == 3
    left, right = w[c[0]:c[1]].sum(), w[c[1]:c[2]].sum()
    assert abs(left - right) <= 2 * 3.0  # the cut item goes to one side: twice the largest item at most
    c4 = threads.cuts(w, parts=4, minimum=0)
    assert c4 == sorted(c4) and len(c4) == 5 and c4[-1] == 2000


def test_cuts_keep_small_work_and_one_thread_in_one_part():
    assert threads.cuts(np.ones(10), parts=2, minimum=100) == [0, 10]
    assert threads.cuts(np.ones(10_000), parts=1, minimum=0) == [0, 10_000]
    assert threads.cuts(np.ones(1), parts=4, minimum=0) == [0, 1]
    assert threads.even_cuts(0, minimum=0) == [0, 0]


def test_run_returns_results_in_order_and_raises_after_every_part_ends():
    assert threads.run([lambda k=k: k * k for k in range(5)]) == [0, 1, 4, 9, 16]
    done = []

    def slow():
        import time

        time.sleep(0.05)
        done.append(1)

    def broken():
        raise ValueError("part 1 failed")

    with pytest.raises(ValueError, match="part 1 failed"):
        threads.run([slow, broken, slow])
    assert len(done) == 2  # the raise waited for both other parts


def test_thread_count_from_the_environment(monkeypatch):
    monkeypatch.setenv("IMPLICIT_THREADS", "3")
    assert threads._default_threads() == 3
    monkeypatch.setenv("IMPLICIT_THREADS", "1000")
    assert threads._default_threads() == threads.MAX_THREADS
    monkeypatch.setenv("IMPLICIT_THREADS", "many")  # malformed: the default, no crash
    assert 1 <= threads._default_threads() <= threads.MAX_THREADS


@pytest.mark.parametrize("count", [2, 3])
def test_particle_mesh_is_bitwise_the_one_thread_mesh(thread_count, splits, count):
    model = slab(6000, seed=count)
    thread_count(1)
    one = polygonize(model, resolution=64, attributes=False)
    assert max(splits, default=1) == 1
    thread_count(count)
    many = polygonize(model, resolution=64, attributes=False)
    assert max(splits) == count  # block fill, pairs, culling and normals were really split
    assert len(one.vertices) > 1000
    np.testing.assert_array_equal(one.vertices, many.vertices)
    np.testing.assert_array_equal(one.faces, many.faces)
    np.testing.assert_array_equal(one.normals, many.normals)


def test_split_intervals_and_pairs_equal_the_one_call(thread_count):
    model = slab(5000, seed=7, weights=np.random.default_rng(1).uniform(-1.0, 3.0, 5000))
    lat = Lattice(model.bounds(), h=0.15)
    coords = np.stack(np.meshgrid(*[np.arange(n) for n in lat.nblocks], indexing="ij"), -1).reshape(-1, 3)
    lo = lat.block_lo(coords, 8)
    hi = lo + 8 * lat.h
    thread_count(1)
    one = model.root.interval(lo, hi)
    thread_count(2)
    two = model.root.interval(lo, hi)
    np.testing.assert_array_equal(one[0], two[0])
    np.testing.assert_array_equal(one[1], two[1])
    # the merged per-block lists of two ball ranges are the lists of all balls
    fast = jit.kernels()
    grid = lattice_grid(lo, hi)
    c = model.root.centers
    slo, shi = c - 2.0, c + 2.0
    reach2 = np.full(len(c), 4.0)
    args = (grid[2], grid[3], grid[0], grid[1], lo, hi, slo, shi, np.ascontiguousarray(c), reach2)
    start, balls = fast.balls.block_pairs_range(*args, 0, len(c))
    a = fast.balls.block_pairs_range(*args, 0, 1700)
    b = fast.balls.block_pairs_range(*args, 1700, len(c))
    merged = fast.balls.merge_block_lists(*a, *b)
    np.testing.assert_array_equal(start, merged[0])
    np.testing.assert_array_equal(balls, merged[1])
    assert len(balls) > len(c)  # balls meet several blocks: the merge interleaves per block


def test_crowded_models_start_culling_finer_and_keep_the_same_mesh(monkeypatch):
    model = slab(20_000, seed=3)
    lat = Lattice(model.bounds(), h=0.08)
    assert lat.levels() > 0
    assert lat.start_level(20_000) < lat.levels()  # 20 000 blobs crowd the coarse boxes
    assert lat.start_level(10) == lat.levels()  # a few blobs: the whole hierarchy
    fine = polygonize(model, voxel_size=0.08, attributes=False)
    monkeypatch.setattr(lattice_module, "CROWDED_BOXES", 1e30)  # never skip: the full hierarchy
    full = polygonize(model, voxel_size=0.08, attributes=False)
    # the blocks come in another order (the hierarchy lists them parent by parent), the mesh is the same
    assert len(fine.vertices) > 1000 and same_mesh(fine, full)
    a, b = np.lexsort(fine.vertices.T[::-1]), np.lexsort(full.vertices.T[::-1])
    np.testing.assert_array_equal(fine.normals[a], full.normals[b])


def test_threaded_remesh_equals_a_from_scratch_mesh(thread_count):
    thread_count(2)
    rng = np.random.default_rng(5)
    model = slab(6000, seed=5)
    balls = model.root
    remesher = Remesher()
    remesher.polygonize(model, voxel_size=0.12, attributes=False)
    centers = balls.centers.copy()
    centers[17] += rng.uniform(-0.05, 0.05, 3)
    moved = Model(Balls(centers, balls.radii, balls.weights, kernel="blender"), threshold=0.6)
    edited = remesher.polygonize(moved, voxel_size=0.12, attributes=False)
    assert edited.stats["remesh"] == "incremental"
    thread_count(1)
    assert same_mesh(edited, polygonize(moved, voxel_size=0.12, attributes=False))


def test_split_extraction_gives_the_one_call_arrays(thread_count):
    """Case bits, active cells and the emission on parts: the very arrays of one extract call."""
    from implicit_addon.meshing import marching

    model = Model(Balls(np.random.default_rng(2).uniform(-5, 5, (60, 3)), 1.5, 2.0, kernel="blender"), 0.6)
    seen = {}
    real = marching._compiled_phases

    def keep(k, vals, n, bc, above):
        seen.update(k=k, args=(vals, n, bc, above))
        return real(k, vals, n, bc, above)

    marching._compiled_phases = keep
    try:
        polygonize(model, resolution=96, attributes=False)
    finally:
        marching._compiled_phases = real
    k, (vals, n, bc, above) = seen["k"], seen["args"]
    assert len(bc) >= 3 * marching.EXTRACT_SPLIT  # enough blocks for three parts
    tables = (marching.CASE_NTRI, marching.CASE_TRIS, marching.EDGE_AXIS, marching.EDGE_ORIGIN,
              marching.VERT_SLOT, marching.SIDE_CODE, marching.SEG_OFF, marching.N_OWN)
    one = k.extract(vals, n, bc, above, *tables)
    assert len(one[2]) > 1000
    for count in (2, 3):
        thread_count(count)
        parts = real(k, vals, n, bc, above)
        for a, b in zip(one[:5], parts[:5]):
            np.testing.assert_array_equal(a, b)
        assert one[5] == parts[5]


@pytest.mark.parametrize("scene", ["capsules", "skeleton", "armature"])
def test_segment_packs_on_threads_give_the_one_thread_mesh(thread_count, splits, scene):
    """Capsules (single segments, summed), curves (several segments a leaf) and bones (a maximum)."""
    from implicit_addon.cli import bench

    make = {"capsules": bench.capsule_figure, "skeleton": bench.skeleton_scene,
            "armature": bench.armature_figure}[scene]
    model = make()[0]
    thread_count(1)
    one = polygonize(model, resolution=112, attributes=False)
    thread_count(2)
    splits.clear()
    two = polygonize(model, resolution=112, attributes=False)
    assert splits.count(2) >= 2  # the fill and the extraction at least
    assert len(one.vertices) > 20_000
    np.testing.assert_array_equal(one.vertices, two.vertices)
    np.testing.assert_array_equal(one.faces, two.faces)
    np.testing.assert_array_equal(one.normals, two.normals)


def test_shutdown_stops_the_pool_and_a_later_split_starts_another(thread_count):
    thread_count(2)
    assert threads.run([lambda: 1, lambda: 2]) == [1, 2]
    pool = threads._STATE["pool"]
    assert pool is not None
    threads.shutdown()
    assert threads._STATE["pool"] is None
    assert threads.run([lambda: 3, lambda: 4]) == [3, 4]
    assert threads._STATE["pool"] is not pool


def test_wyvill_blobs_on_threads_give_the_one_thread_mesh_and_attributes(thread_count, splits):
    """The add-on's default kernel: block fill, normals and attributes split, bitwise the same."""
    rng = np.random.default_rng(11)
    n = 400
    balls = Balls(rng.uniform(-6, 6, (n, 3)), rng.uniform(1.0, 2.0, n), 1.0, kernel="wyvill",
                  colors=rng.uniform(0, 1, (n, 4)), materials=rng.integers(0, 3, n))
    model = Model(balls, 0.5)
    thread_count(1)
    one = polygonize(model, resolution=128, attributes=True)
    thread_count(2)
    splits.clear()
    two = polygonize(model, resolution=128, attributes=True)
    assert splits.count(2) >= 3 and len(one.vertices) > 3 * 8_192
    np.testing.assert_array_equal(one.vertices, two.vertices)
    np.testing.assert_array_equal(one.faces, two.faces)
    np.testing.assert_array_equal(one.normals, two.normals)
    assert {"color", "material"} <= set(one.vertex_attributes) and set(one.vertex_attributes) == set(
        two.vertex_attributes)
    for name in one.vertex_attributes:
        np.testing.assert_array_equal(one.vertex_attributes[name], two.vertex_attributes[name])
