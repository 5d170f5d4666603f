"""An edit of point blobs keeps the model's bounds, or redoes only the sides it reaches from the few
blobs near it, without recomputing them: the box is bitwise the recomputed one, and the mesh is the
from-scratch mesh. An edit of a blob that set a side recomputes the bounds."""

import numpy as np

from implicit_addon import Model
from implicit_addon.cli.bench import same_mesh
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.nodes.balls import Balls


def slab(rng, n=4000):
    """Blobs of radius 0.3-0.6 (about one spacing) in a 12 x 12 x 6 slab: they fuse."""
    c = rng.uniform((-6, -6, -3), (6, 6, 3), (n, 3))
    return c, rng.uniform(0.3, 0.6, n)


def model(c, r, w=2.0):
    return Model(Balls(c, r, w, kernel="blender"), 0.6)


def test_interior_edits_keep_the_bounds_bitwise_and_the_mesh(rng):
    c, r = slab(rng)
    h = 12.0 / 64
    rm = Remesher()
    rm.polygonize(model(c, r), voxel_size=h, attributes=False)
    inner = np.flatnonzero(np.all(np.abs(c) < (3.0, 3.0, 0.5), axis=1))[:6]
    assert len(inner) == 6
    for k, i in enumerate(inner):
        c = c.copy()
        c[i] += rng.normal(0, 0.5 * h, 3)
        r = r.copy()
        r[i] *= 1.1 if k % 2 else 0.9  # a radius change too
        m = model(c, r)
        mesh = rm.polygonize(m, voxel_size=h, attributes=False)
        assert mesh.stats["bounds_kept"] and mesh.stats["remesh"] == "incremental"
        fresh = m.bounds()
        assert np.array_equal(rm._state.box.lo, fresh.lo) and np.array_equal(rm._state.box.hi, fresh.hi)
        assert same_mesh(mesh, polygonize(m, voxel_size=h, attributes=False))


def test_an_edit_near_a_side_updates_that_side_bitwise(rng):
    c, r = slab(rng)
    h = 12.0 / 64
    rm = Remesher()
    rm.polygonize(model(c, r), voxel_size=h, attributes=False)
    lo, hi, keep = model(c, r).root.ball_bounds(0.6)
    setter = int(np.flatnonzero(keep)[np.argmax(hi[keep, 2])])  # the blob whose box sets the upper z side
    top = int(next(i for i in np.argsort(-c[:, 2]) if i != setter))  # a high blob not setting it
    before = model(c, r).bounds()
    c = c.copy()
    c[top, 2] = before.hi[2] + 0.1  # outward, past the side: the bounds grow there
    m = model(c, r)
    mesh = rm.polygonize(m, voxel_size=h, attributes=False)
    assert mesh.stats["bounds_kept"] and mesh.stats["bounds_sides_redone"] >= 1
    fresh = m.bounds()
    assert fresh.hi[2] > before.hi[2]  # keeping the old box would have been wrong
    assert np.array_equal(rm._state.box.lo, fresh.lo) and np.array_equal(rm._state.box.hi, fresh.hi)
    assert same_mesh(mesh, polygonize(m, voxel_size=h, attributes=False))


def test_moving_the_blob_that_sets_a_side_inward_recomputes_the_bounds(rng):
    c, r = slab(rng)
    h = 12.0 / 64
    rm = Remesher()
    rm.polygonize(model(c, r), voxel_size=h, attributes=False)
    lo, hi, keep = model(c, r).root.ball_bounds(0.6)
    setter = int(np.flatnonzero(keep)[np.argmax(hi[keep, 2])])
    before = model(c, r).bounds()
    c = c.copy()
    c[setter, 2] -= 0.5  # inward: another blob sets the side now, found by the full bounds
    m = model(c, r)
    mesh = rm.polygonize(m, voxel_size=h, attributes=False)
    assert not mesh.stats["bounds_kept"]
    fresh = m.bounds()
    assert fresh.hi[2] < before.hi[2]
    assert np.array_equal(rm._state.box.lo, fresh.lo) and np.array_equal(rm._state.box.hi, fresh.hi)
    assert same_mesh(mesh, polygonize(m, voxel_size=h, attributes=False))


def test_many_edits_near_every_side_keep_the_bounds_bitwise(rng):
    """Single and grouped moves, radius and weight changes, near the sides and inside: after each,
    the re-mesher's box is the recomputed one, bit for bit, and the mesh the from-scratch one."""
    c, r = slab(rng, 2000)
    w = np.full(len(c), 2.0)
    h = 12.0 / 40
    rm = Remesher()
    rm.polygonize(model(c, r, w), voxel_size=h, attributes=False)
    redone = set()
    for k in range(40):
        c, r, w = c.copy(), r.copy(), w.copy()
        axis = k % 3
        near_side = np.argsort(-np.abs(c[:, axis]))[:40]
        rows = rng.choice(near_side if k % 4 else len(c), size=1 + k % 3, replace=False)
        c[rows] += rng.normal(0, 0.3, (len(rows), 3))
        if k % 5 == 0:
            r[rows[0]] *= 1.3
        if k % 7 == 0:
            w[rows[-1]] = 0.5 if w[rows[-1]] > 1 else 2.0
        m = model(c, r, w)
        mesh = rm.polygonize(m, voxel_size=h, attributes=False)
        fresh = m.bounds()
        assert np.array_equal(rm._state.box.lo, fresh.lo) and np.array_equal(rm._state.box.hi, fresh.hi)
        redone.add(mesh.stats["bounds_sides_redone"])
        if k % 8 == 0:
            assert same_mesh(mesh, polygonize(m, voxel_size=h, attributes=False))
    assert {0} < redone  # some sides were redone locally, some edits kept every side


def test_a_weight_change_inside_keeps_the_bounds_and_a_model_of_two_leaves_does_not(rng):
    c, r = slab(rng)
    h = 12.0 / 48
    w = np.full(len(c), 2.0)
    rm = Remesher()
    rm.polygonize(model(c, r, w), voxel_size=h, attributes=False)
    i = int(np.argmin(np.linalg.norm(c, axis=1)))
    w = w.copy()
    w[i] = -1.0  # a negative blob in the middle
    m = model(c, r, w)
    mesh = rm.polygonize(m, voxel_size=h, attributes=False)
    assert mesh.stats["bounds_kept"]
    assert same_mesh(mesh, polygonize(m, voxel_size=h, attributes=False))
    from implicit_addon.nodes.blends import Sum

    two = Model(Sum([Balls(c[:100], r[:100]), Balls(c[100:], r[100:])]), 0.6)
    rm2 = Remesher()
    rm2.polygonize(two, voxel_size=h, attributes=False)
    c2 = c.copy()
    c2[i] += 0.1
    two = Model(Sum([Balls(c2[:100], r[:100]), Balls(c2[100:], r[100:])]), 0.6)
    assert not rm2.polygonize(two, voxel_size=h, attributes=False).stats["bounds_kept"]
