"""Re-meshing an edit of many point blobs (a particle system): the paths that touch only the blobs near
the edit give the from-scratch mesh exactly.

With more than ``LOCAL_MIN_BALLS`` balls the re-mesher finds the changed blobs by comparing the
fingerprint columns (updated in place), samples and culls the dirty blocks from the balls near them
(:meth:`PointElements.local_balls`), reads the normals' per-ball parameters for the paired balls only
(:func:`paired_balls`) and updates the bounds from the blobs near the edit (``kept_bounds``). Each
edit's mesh is compared with a from-scratch polygonize: vertices, triangles, normals, colors and
materials, and the edges it carries.
"""

import numpy as np
import pytest
from test_remesh import assert_same_mesh

from implicit_addon import BudgetError, Model
from implicit_addon.meshing.edits import Unit, changed_rows, describe, fingerprint_of
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.nodes.balls import Balls
from implicit_addon.packed import points
from implicit_addon.packed.points import LOCAL_MIN_BALLS, paired_balls

N = 6000
assert N > LOCAL_MIN_BALLS  # the local paths run


def slab(rng, n=N):
    """Blobs of radius 0.35-0.7 (about one spacing) in a 16 x 16 x 4 slab: they fuse into a sheet."""
    c = rng.uniform((-8, -8, -2), (8, 8, 2), (n, 3))
    return c, rng.uniform(0.35, 0.7, n)


def model(c, r, colors=None, materials=None, w=2.0):
    return Model(Balls(c, r, w, kernel="blender", colors=colors, materials=materials), 0.6)


H = 16.0 / 48


def scratch(m, attributes):
    return polygonize(m, voxel_size=H, attributes=attributes)


@pytest.mark.parametrize("attributes", [False, True])
def test_edits_of_side_inner_and_several_blobs_give_the_full_polygonize(rng, attributes):
    c, r = slab(rng)
    colors = rng.uniform(0, 1, (N, 4)) if attributes else None
    materials = rng.integers(0, 3, N) if attributes else None
    rm = Remesher(reuse_arrays=True)
    rm.polygonize(model(c, r, colors, materials), voxel_size=H, attributes=attributes)
    lo, hi, keep = model(c, r).root.ball_bounds(0.6)
    setter = int(np.flatnonzero(keep)[np.argmax(hi[keep, 2])])  # its box sets the upper z side
    side = int(next(i for i in np.argsort(-c[:, 2]) if i != setter))  # near it: that side is updated
    inner = int(np.argmin(np.linalg.norm(c, axis=1)))
    several = rng.choice(N, 5, replace=False)
    seen = set()
    for k, rows in enumerate([[side], [inner], several, [side], [inner], several]):
        c = c.copy()
        c[rows] += rng.normal(0, 0.4 * H, (len(rows), 3))
        if attributes and k == 2:
            colors = colors.copy()
            colors[rows[0]] = (1.0, 0.0, 0.0, 1.0)  # a color change alone is an edit too
        m = model(c, r, colors, materials)
        mesh = rm.polygonize(m, voxel_size=H, attributes=attributes)
        assert mesh.stats["remesh"] == "incremental", mesh.stats.get("remesh_reason")
        seen.add(mesh.stats["bounds_sides_redone"])
        fresh = m.bounds()
        assert np.array_equal(rm._state.box.lo, fresh.lo) and np.array_equal(rm._state.box.hi, fresh.hi)
        assert_same_mesh(mesh, scratch(m, attributes))
    assert 0 in seen and max(s or 0 for s in seen) >= 1  # inner edits keep every side, side edits redo one


def test_a_blob_added_or_removed_takes_the_full_path_and_says_why(rng):
    c, r = slab(rng)
    rm = Remesher()
    rm.polygonize(model(c, r), voxel_size=H, attributes=False)
    for cc, rr in [(np.vstack([c, [[0.1, 0.2, 0.3]]]), np.r_[r, 0.5]), (c[1:], r[1:])]:
        m = model(cc, rr)
        mesh = rm.polygonize(m, voxel_size=H, attributes=False)
        assert mesh.stats["remesh"] == "full"
        assert "element count" in mesh.stats["remesh_reason"]
        assert_same_mesh(mesh, scratch(m, False))
        c, r = cc, rr
    c = c.copy()
    c[7] += 0.1  # and the next edit is incremental again
    m = model(c, r)
    mesh = rm.polygonize(m, voxel_size=H, attributes=False)
    assert mesh.stats["remesh"] == "incremental"
    assert_same_mesh(mesh, scratch(m, False))


def test_moving_most_blobs_is_not_local(rng):
    c, r = slab(rng)
    rm = Remesher()
    rm.polygonize(model(c, r), voxel_size=H, attributes=False)
    m = model(c + (0.3 * H, 0.0, 0.0), r)  # the whole system moves
    mesh = rm.polygonize(m, voxel_size=H, attributes=False)
    assert mesh.stats["remesh"] == "full" and mesh.stats["remesh_reason"]
    assert not mesh.stats["bounds_kept"]
    assert_same_mesh(mesh, scratch(m, False))


def test_a_refused_edit_leaves_the_last_state_as_it_was(rng):
    """describe() updates the last run's fingerprint copy in place; a refusal (the memory budget)
    puts it back, so the same edit, retried, is still seen as an edit."""
    c, r = slab(rng)
    rm = Remesher()
    rm.polygonize(model(c, r), voxel_size=H, attributes=False)
    c = c.copy()
    c[3] += 0.3
    m = model(c, r)
    with pytest.raises(BudgetError):
        rm.polygonize(m, voxel_size=H, attributes=False, budget_bytes=1000)
    mesh = rm.polygonize(m, voxel_size=H, attributes=False)
    assert mesh.stats["remesh"] == "incremental"  # not "unchanged": the refusal put the copy back
    assert_same_mesh(mesh, scratch(m, False))


def test_changed_rows_finds_every_kind_of_change_and_sees_edits_in_place(rng):
    c, r = slab(rng, 50)
    el = model(c, r).root.packed_elements()
    old = Unit("root", el, fingerprint_of(el))
    for field, row in [("centers", 3), ("radii", 7), ("weights", 11), ("colors", 13), ("materials", 17)]:
        arrays = {k: np.array(getattr(el, k), copy=True) for k in el.element_fields}
        arrays[field][row] = arrays[field][row] + 1
        new_el = points.PointElements(el.leaf, el.names, el.shared, **arrays)
        new = Unit("root", new_el, fingerprint_of(new_el))
        assert changed_rows(old, new).tolist() == [row], field
    # an array written in place after its description is still a change (the fingerprint is a copy)
    b = Balls(c, r)
    _, first = describe(Model(b, 0.6))
    b.centers[9, 1] += 0.5
    _, second = describe(Model(b, 0.6))
    assert changed_rows(first[0], second[0]).tolist() == [9]
    shorter = Unit("root", points.PointElements(el.leaf[:-1], el.names, el.shared,
                                                **{k: getattr(el, k)[:-1] for k in el.element_fields}))
    shorter.fingerprint = fingerprint_of(shorter.elements)
    assert changed_rows(old, shorter) is None


def test_local_balls_give_the_sums_of_every_ball_bitwise(rng, monkeypatch):
    c, r = slab(rng)
    w = np.where(rng.uniform(size=N) < 0.1, -1.0, 2.0)  # some negative blobs too
    m = model(c, r, w=w)
    el = m.root.packed_elements()
    origins = np.array([[0.0, 0.0, 0.0], [H * 8, 0.0, 0.0], [0.0, -H * 8, -H * 8]]) - 0.5 * H
    lo, hi = origins, origins + 8 * H
    local = el.local_balls(lo.min(axis=0), hi.max(axis=0))
    assert local is not None and 0 < len(local[1]) < N // 4
    values = m.root.block_values(origins, H, 9)
    pairs = m.root.pack.block_cache[3:]
    fmin, fmax = m.root.interval(lo, hi)
    monkeypatch.setattr(points, "LOCAL_MIN_BALLS", 10**9)  # every ball
    m2 = model(c, r, w=w)
    assert m2.root.packed_elements().local_balls(lo.min(axis=0), hi.max(axis=0)) is None
    assert np.array_equal(values, m2.root.block_values(origins, H, 9))
    for a, b in zip(pairs, m2.root.pack.block_cache[3:]):
        assert np.array_equal(a, b)  # the pairs in the pack's own numbering
    f2 = m2.root.interval(lo, hi)
    assert np.array_equal(fmin, f2[0]) and np.array_equal(fmax, f2[1])


def test_paired_balls_renumbers_the_few_balls_a_pair_list_names():
    ei = np.array([7, 3, 7, 9, 3])
    used, local = paired_balls(ei, 100)
    assert used.tolist() == [3, 7, 9] and np.array_equal(used[local], ei)
    used, local = paired_balls(ei, 8)  # most of them: every ball, as they were
    assert used == slice(None) and local is ei
