"""SceneReuse: a scene built again after an edit of a few leaves from the last build's parts
is the scene a full build makes (same mesh, bitwise; same bounds, bitwise), and anything it
cannot reuse falls back to the full build, errors included."""

import copy

import numpy as np
import pytest

from implicit_addon import ModelError
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.packed.edit_bounds import kept_sum_bounds
from implicit_addon.packed.points import PointElements
from implicit_addon.scene.readers import scene_from_dict
from implicit_addon.scene.reuse import SceneReuse
from implicit_addon.scene.schema import FORMAT

VOXEL = 0.2


def _rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def ball(rng, i, kernel="wyvill", ellipsoid=False, center=False):
    """A ball dict as the Blender layer writes it (a transform; a few with a center, some
    rotated and scaled: ellipsoids)."""
    t = np.eye(4)
    t[:3, 3] = rng.uniform(-3, 3, 3)
    if ellipsoid:
        t[:3, :3] = _rotation(rng) @ np.diag(rng.uniform(0.6, 1.4, 3))
    d = {"type": "ball", "name": f"Blob.{i:03d}", "weight": float(rng.uniform(0.8, 1.5)), "kernel": kernel,
         "color": [float(x) for x in rng.uniform(0, 1, 3)] + [1.0], "material": int(i % 2),
         "radius": float(rng.uniform(0.8, 1.6)), "transform": t.tolist()}
    if center:
        d["center"] = [float(x) for x in rng.uniform(-0.3, 0.3, 3)]
    return d


def scene(n=24, seed=0, **kw):
    rng = np.random.default_rng(seed)
    kids = [ball(rng, i, ellipsoid=kw.get("ellipsoids", False) and i % 3 == 0, center=i % 4 == 1,
                 kernel=kw.get("kernel", "wyvill")) for i in range(n)]
    return {"format": FORMAT, "version": 1, "name": "m", "threshold": 0.5, "materials": ["a", "b"],
            "root": {"type": "sum", "name": "Model", "children": kids}}


def moved(d, i, dx=(0.11, -0.05, 0.02)):
    d = copy.deepcopy(d)
    t = d["root"]["children"][i]["transform"]
    for axis in range(3):
        t[axis][3] += dx[axis]
    return d


def assert_same_mesh(a, b):
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.normals, b.normals)
    assert a.vertex_attributes.keys() == b.vertex_attributes.keys()
    for k in a.vertex_attributes:
        assert np.array_equal(a.vertex_attributes[k], b.vertex_attributes[k]), k


def assert_same_packs(a, b):
    """Groups kept from the last tree (rows replaced) hold the arrays a fresh grouping makes."""
    assert a.singles == b.singles and len(a.packs) == len(b.packs)
    for (pa, ia), (pb, ib) in zip(a.packs, b.packs):
        assert np.array_equal(ia, ib)
        ea, eb = pa.elements, pb.elements
        for k in (*ea.element_fields, "leaf", "linear", "inv_linear"):
            x, y = getattr(ea, k), getattr(eb, k)
            assert (x is None and y is None) or np.array_equal(x, y), k
        assert list(ea.names) == list(eb.names) and ea.key() == eb.key()


def assert_same_box(a, b):
    assert np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)


@pytest.mark.parametrize("kw", [{}, {"ellipsoids": True}, {"kernel": "blender"}])
def test_a_moved_leaf_rebuilds_only_itself_and_gives_the_full_builds_mesh(kw):
    reuse = SceneReuse()
    d = scene(**kw)
    reuse.build(d)
    reuse.bounds(reuse.build(copy.deepcopy(d)))  # unchanged: reused too
    assert reuse.last_path == "reused"
    for step, i in enumerate([0, 5, 5, 13, 1]):
        d = moved(d, i)
        d["root"]["children"][i]["radius"] *= 1.01 if step % 2 else 1.0
        got = reuse.build(d)
        assert reuse.last_path == "reused", reuse.last_reason
        assert got.model.root._groups_cache is not None  # the last packs, rows replaced
        want = scene_from_dict(copy.deepcopy(d))
        assert_same_box(reuse.bounds(got), want.model.bounds())
        assert got.model.root.element_count() == want.model.root.element_count()
        assert_same_mesh(polygonize(got.model, voxel_size=VOXEL), polygonize(want.model, voxel_size=VOXEL))
        assert got.materials == want.materials and got.tree_bytes == want.tree_bytes
        assert_same_packs(got.model.root.groups(), want.model.root.groups())


def test_the_incremental_remesher_on_reused_scenes_gives_the_from_scratch_mesh():
    reuse, remesher = SceneReuse(), Remesher()
    d = scene(40, seed=2)
    remesher.polygonize(reuse.build(d).model, voxel_size=VOXEL)
    for i in (3, 3, 17, 30):
        d = moved(d, i)
        got = remesher.polygonize(reuse.build(d).model, voxel_size=VOXEL)
        assert reuse.last_path == "reused" and got.stats["remesh"] == "incremental"
        want = polygonize(scene_from_dict(copy.deepcopy(d)).model, voxel_size=VOXEL)
        assert len(got.vertices) == len(want.vertices) and len(got.faces) == len(want.faces)
        a, b = got.vertices[np.lexsort(got.vertices.T)], want.vertices[np.lexsort(want.vertices.T)]
        assert np.abs(a - b).max() <= 1e-12


def test_edits_it_cannot_reuse_build_the_whole_scene():
    d = scene(24)
    cases = {
        "a setting changed": lambda e: e.update(threshold=0.4),
        "children added or removed": lambda e: e["root"]["children"].pop(),
        "the root changed": lambda e: e["root"].update(name="Other"),
        "child 2 is not a leaf of the same type": lambda e: e["root"]["children"].__setitem__(
            2, {"type": "sum", "children": [e["root"]["children"][2]]}),
        "24 children changed": lambda e: [c.update(radius=c["radius"] * 1.1) for c in e["root"]["children"]],
        "child 4 changed shape": lambda e: e["root"]["children"][4].update(comment="a longer note"),
    }
    for why, edit in cases.items():
        reuse = SceneReuse()
        reuse.build(d)
        e = copy.deepcopy(d)
        edit(e)
        got = reuse.build(e)
        assert reuse.last_path == "full" and why in reuse.last_reason, (why, reuse.last_reason)
        want = scene_from_dict(copy.deepcopy(e))
        assert_same_mesh(polygonize(got.model, voxel_size=VOXEL), polygonize(want.model, voxel_size=VOXEL))
    # a changed kernel changes the leaf's pack: still reused, and the same mesh
    reuse = SceneReuse()
    reuse.build(d)
    e = copy.deepcopy(d)
    e["root"]["children"][3]["kernel"] = "cauchy"  # (as long a name: the same census)
    got = reuse.build(e)
    assert reuse.last_path == "reused"
    want = scene_from_dict(copy.deepcopy(e))
    assert_same_box(reuse.bounds(got), want.model.bounds())
    assert_same_mesh(polygonize(got.model, voxel_size=VOXEL), polygonize(want.model, voxel_size=VOXEL))


@pytest.mark.parametrize("bad, path", [
    (("radius", -1.0), "root.children[5].radius"),
    (("radius", float("nan")), "root.children[5].radius"),
    (("material", 7), "root.children[5].material"),
    (("weight", "heavy"), "root.children[5].weight"),
])
def test_a_bad_value_in_a_changed_child_is_refused_as_the_full_build_refuses_it(bad, path):
    reuse = SceneReuse()
    d = scene(12)
    reuse.build(d)
    e = copy.deepcopy(d)
    e["root"]["children"][5][bad[0]] = bad[1]
    with pytest.raises(ModelError) as want:
        scene_from_dict(copy.deepcopy(e))
    with pytest.raises(ModelError) as got:
        reuse.build(e)
    assert got.value.path == want.value.path == path and str(got.value) == str(want.value)
    # and the next good dict builds in full, then reuses again
    reuse.build(moved(d, 1))
    assert reuse.last_path == "full"
    reuse.build(moved(moved(d, 1), 2))
    assert reuse.last_path == "reused"


def _balls(rng, n, linear=False):
    c = rng.uniform(-4, 4, (n, 3))
    kw = {}
    if linear:
        lin = np.stack([_rotation(rng) @ np.diag(rng.uniform(0.7, 1.3, 3)) for _ in range(n)])
        kw = {"linear": lin}
    from implicit_addon.field.kernels import make_kernel

    return PointElements(np.arange(n), [f"b{i}" for i in range(n)], {"kernel": make_kernel("wyvill")},
                         centers=c, radii=rng.uniform(0.8, 1.6, n), weights=rng.uniform(0.8, 1.5, n),
                         colors=np.ones((n, 4)), materials=np.zeros(n, np.int64), **kw)


def _edited(el, rows, rng, scale):
    c = el.centers.copy()
    c[rows] += rng.normal(scale=scale, size=(len(rows), 3))
    lin = None if el.linear is None else el.linear.copy()
    return PointElements(el.leaf, el.names, el.shared, linear=lin, centers=c, radii=el.radii.copy(),
                         weights=el.weights.copy(), colors=el.colors, materials=el.materials)


@pytest.mark.parametrize("linear", [False, True])
def test_kept_bounds_are_the_bounds_found_from_nothing(linear):
    """Whenever the last bounds are kept they are bitwise the fresh ones; balls moved past a
    side (or next to a ball that sets one) are found again."""
    rng = np.random.default_rng(7)
    kept = found = 0
    el = _balls(rng, 80, linear)
    for trial in range(60):
        rows = rng.choice(80, size=1 + trial % 3, replace=False)
        new = _edited(el, rows, rng, 0.05 if trial % 4 else 1.5)
        box = kept_sum_bounds(el, new, el.sum_bounds(0.5), 0.5)
        fresh = new.sum_bounds(0.5)
        if box is not None:
            assert_same_box(box, fresh)
            kept += 1
        else:
            found += 1
        el = new
    assert kept > 20 and found > 3  # both paths ran
    # a ball moved out past the box: never kept
    side = int(np.argmax(el.centers[:, 0]))
    out = _edited(el, np.array([side]), rng, 0.0)
    out.centers[side, 0] += 2.0
    out.derive()
    assert kept_sum_bounds(el, out, el.sum_bounds(0.5), 0.5) is None
