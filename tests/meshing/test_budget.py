"""The memory budget counts everything a polygonization allocates (issue 12 item 9): elements,
candidate lists, samples and mesh are estimated from the tree before they are allocated, a request
over the budget is refused with what and how much, and a run within it stays within it (peaks
measured with tracemalloc, which sees NumPy's buffers)."""

import tracemalloc

import numpy as np
import pytest

from implicit_addon import BudgetError, jit
from implicit_addon.meshing import budget as B
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.scene.readers import scene_from_dict

MiB = 1 << 20
RNG_SEED = 12


def peak_of(run):
    """``(result or the exception, peak bytes)`` of ``run()`` under tracemalloc.

    The compiled kernels are made first: their one-time compilation (a background thread
    that imports numba) is not the run's memory."""
    jit.wait()
    tracemalloc.start()
    try:
        try:
            out = run()
        except BudgetError as e:
            out = e
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_two_million_balls_under_256_mib_are_refused_before_anything_is_allocated():
    from implicit_addon.nodes.balls import Balls

    rng = np.random.default_rng(0)
    model = scene_from_dict({"root": {"type": "ball"}}).model
    model = type(model)(Balls(rng.uniform(-50, 50, (2_000_000, 3)), 0.3), 0.5)
    err, peak = peak_of(lambda: polygonize(model, resolution=256, budget_bytes=256 * MiB))
    assert isinstance(err, BudgetError)
    assert "the 2000000 elements of the tree would need about" in str(err) and "256 MiB" in str(err)
    assert peak < 4 * MiB  # refused from the element count: no support box, no candidate list


def scenes(rng):
    n = 1500
    faces = np.stack([np.arange(2 * n) % n, (np.arange(2 * n) + 1) % n, (np.arange(2 * n) + 7) % n], 1)
    return {
        "small balls": ({"type": "balls", "centers": rng.uniform(-10, 10, (8000, 3)).tolist(), "radii": 0.4},
                        48),
        "large balls": ({"type": "balls", "centers": rng.uniform(-10, 10, (60, 3)).tolist(), "radii": 4.0},
                        48),
        "clustered balls": ({"type": "balls", "centers": np.concatenate([
            rng.normal(0, 0.4, (1500, 3)), rng.uniform(-20, 20, (1500, 3))]).tolist(), "radii": 0.5}, 48),
        "segments": ({"type": "sum", "children": [
            {"type": "segment", "start": a, "end": b, "radius": 0.4}
            for a, b in zip(rng.uniform(-5, 5, (60, 3)).tolist(), rng.uniform(-5, 5, (60, 3)).tolist())]},
                     32),
        "polyline": ({"type": "polyline", "points": np.cumsum(rng.normal(0, 0.3, (2000, 3)), 0).tolist(),
                      "radius": 0.3}, 40),
        "triangle mesh": ({"type": "triangle_mesh", "vertices": rng.uniform(-3, 3, (n, 3)).tolist(),
                           "faces": faces.tolist(), "radius": 0.2}, 24),
        "smooth union": ({"type": "smooth_union", "radius": 0.3, "children": [
            {"type": "balls", "centers": rng.uniform(-3, 3, (300, 3)).tolist(), "radii": 0.8},
            {"type": "torus", "major_radius": 3, "minor_radius": 1}]}, 40),
        "ball nodes": ({"type": "sum", "children": [{"type": "ball", "center": c, "radius": 0.7}
                                                    for c in rng.uniform(-4, 4, (60, 3)).tolist()]}, 40),
        "twist": ({"type": "twist", "amount": 0.5, "children": [
            {"type": "balls", "centers": rng.uniform(-3, 3, (200, 3)).tolist(), "radii": 0.9}]}, 40),
        "convolution": ({"type": "sum", "children": [
            {"type": "segment", "start": [0, 0, 0], "end": [1, 0.1 * i, 0], "radius": 0.5,
             "surface": "convolution", "kernel": "cauchy"} for i in range(20)]}, 24),
    }


KINDS = ["small balls", "large balls", "clustered balls", "segments", "polyline", "triangle mesh",
         "smooth union", "ball nodes", "twist", "convolution"]


@pytest.mark.parametrize("kind", KINDS)
def test_the_estimate_bounds_what_meshing_allocates(kind, rng):
    root, res = scenes(rng)[kind]
    model = scene_from_dict({"root": root}).model
    mesh, peak = peak_of(lambda: polygonize(model, resolution=res, budget_bytes=1 << 40))
    assert mesh.face_count > 0
    estimate = mesh.stats["memory_estimate"]
    assert peak <= estimate, (peak / MiB, estimate / MiB)
    # ... and under a budget between the two it is refused, without having taken it
    tight = (peak + estimate) // 2 if estimate > 2 * peak else int(peak * 0.9)
    err, peak2 = peak_of(lambda: polygonize(model, resolution=res, budget_bytes=tight))
    if isinstance(err, BudgetError):
        assert peak2 <= tight and "over the memory budget" in str(err)
    else:  # accepted: then it stayed within
        assert peak2 <= tight


def test_a_budget_that_fits_meshes_and_one_that_does_not_refuses_early(rng):
    root = {"type": "balls", "centers": rng.uniform(-10, 10, (5000, 3)).tolist(), "radii": 0.5}
    model = scene_from_dict({"root": root}).model
    mesh = polygonize(model, resolution=48, budget_bytes=512 * MiB)
    need = mesh.stats["memory_estimate"]
    assert need <= 512 * MiB
    with pytest.raises(BudgetError) as e:
        polygonize(model, resolution=48, budget_bytes=need // 2)
    assert e.value.path == "budget_bytes" and "would need about" in str(e.value)


def test_crossings_bound_the_vertices(rng):
    root = {"type": "balls", "centers": rng.uniform(-4, 4, (200, 3)).tolist(), "radii": 1.0}
    model = scene_from_dict({"root": root}).model
    mesh = polygonize(model, resolution=40)
    from implicit_addon.meshing.lattice import Lattice, domain, voxel_size_for

    box = domain(model, None)
    grid = Lattice(box, voxel_size_for(box, None, 40))
    blocks, _ = grid.cull(model, 1 << 40)
    count = B.crossings(grid.sample(model, blocks, clamp=False))  # the vertices' upper bound
    assert mesh.vertex_count <= count <= 1.5 * mesh.vertex_count
    # one block, one plane x = 3.5 cutting it: 9 x 9 crossing edges
    v = np.where(np.arange(9)[:, None, None] < 4, 1.0, -1.0) * np.ones((1, 9, 9, 9))
    assert B.crossings(v.astype(np.float32)) == 81


def test_pairs_estimate_bounds_the_candidate_lists():
    # balls on a regular grid: each support box meets at most prod(extent / block + 3) blocks
    from implicit_addon.meshing.lattice import BLOCK, Lattice, domain, voxel_size_for

    g = np.stack(np.meshgrid(*[np.arange(6.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    model = scene_from_dict({"root": {"type": "balls", "centers": g.tolist(), "radii": 0.8}}).model
    box = domain(model, None)
    grid = Lattice(box, voxel_size_for(box, None, 64))
    plan = B.MemoryPlan(model, grid, 1 << 40)
    blocks = np.stack(np.meshgrid(*[np.arange(n) for n in grid.nblocks], indexing="ij"), -1).reshape(-1, 3)
    lo = grid.block_lo(blocks)
    bi, _ = model.root.pack.elements.block_pairs(lo, lo + BLOCK * grid.h)
    total, largest = plan.pairs(BLOCK, grid.nblocks)
    assert len(bi) <= total == largest <= 30 * len(bi)


def test_crowding_bounds_the_boxes_holding_a_point(rng):
    from implicit_addon.field.spatial import candidate_pairs

    clustered = np.concatenate([rng.normal(0, 0.3, (1000, 3)), rng.uniform(-30, 30, (1000, 3))])
    for centers, half in ((rng.uniform(0, 10, (2000, 3)), 0.5), (clustered, 0.4),
                          (rng.uniform(0, 10, (500, 3)), rng.uniform(0.05, 2.0, (500, 1)))):
        lo, hi = centers - half, centers + half
        most, typical, per_box = B.crowding(lo, hi)
        probe = np.concatenate([centers, rng.uniform(lo.min(0), hi.max(0), (5000, 3))])
        pi, _ = candidate_pairs(probe, lo, hi)
        held = np.bincount(pi, minlength=len(probe))
        assert held.max() <= most and held[:len(centers)].mean() <= typical
        a, _ = candidate_pairs(centers, lo - (hi - lo).max() / 2, hi + (hi - lo).max() / 2)
        assert len(a) / len(centers) <= per_box * 1.0001 or per_box == len(centers)


def test_a_sum_of_many_ball_nodes_is_estimated_as_the_one_pack_it_evaluates(rng):
    """The blend packs its 200 ball children into one lattice per block: the estimate counts one
    part, not 200 (it refused 100 blobs at a fine voxel size under the 1 GiB default, asking for
    2.4 GiB where meshing takes a tenth of that)."""
    root = {"type": "sum", "children": [{"type": "ball", "center": c, "radius": 0.7}
                                        for c in rng.uniform(-4, 4, (200, 3)).tolist()]}
    model = scene_from_dict({"root": root}).model
    plan = B.MemoryPlan(model, None, 1 << 40)
    assert plan.widest == 1
    mesh, peak = peak_of(lambda: polygonize(model, resolution=96, budget_bytes=1 << 40))
    estimate = mesh.stats["memory_estimate"]
    assert peak <= estimate <= 8 * peak, (peak / MiB, estimate / MiB)
