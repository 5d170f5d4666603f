"""Packed evaluation (implicit_addon.packed): a blend's leaves of one kind evaluated together
give what the leaves give one by one.

The reference for every comparison is the unpacked evaluation: each leaf
evaluated on its own (as a pack of one) and the blend taken over them, here
``numpy`` sums and ``argmax`` over the children's own results.
"""

import zlib

import numpy as np
import pytest

from implicit_addon import (
    Ball,
    Balls,
    BoxSkeleton,
    Curve,
    Ellipsoid,
    Max,
    Model,
    Polyline,
    Rectangle,
    Ring,
    Segment,
    Sum,
    Triangle,
    TriangleMesh,
    polygonize,
    scene_from_dict,
    scene_to_dict,
)
from implicit_addon.field.attributes import AttributeAccumulator
from implicit_addon.field.kernels import KERNELS
from implicit_addon.field.node import Primitive
from implicit_addon.field.spatial import lattice_coords
from implicit_addon.meshing.analysis import analyze
from implicit_addon.nodes.convolution import CONVOLUTION_KERNELS

T = 0.45


def frame(rng, kind):
    """A random 4x4 transform: None, rigid, similarity or a non-uniform (shearing) one."""
    if kind == "none":
        return None
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    m = np.eye(4)
    m[:3, :3] = q * (rng.uniform(0.6, 1.5) if kind == "similar" else 1.0)
    if kind == "affine":
        m[:3, :3] = m[:3, :3] @ np.diag(rng.uniform(0.6, 1.5, 3))
    m[:3, 3] = rng.normal(0, 0.8, 3)
    return m


FRAMES = ("none", "rigid", "similar", "affine")


def skeletal_leaves(rng, kind, surface, kernel):
    """Several leaves of one kind with per-point radii, weights, colors, transforms."""
    common = lambda i: dict(weight=rng.uniform(0.6, 2.0) * (-0.5 if i == 2 else 1.0), kernel=kernel,  # noqa: E731
                            surface=surface, color=tuple(rng.uniform(0, 1, 4)), material=int(i % 3),
                            name=f"{kind}{i}", transform=frame(rng, FRAMES[i % 4]))
    out = []
    for i in range(5):
        if kind == "segments":  # polylines, curves, single segments (bones: head and tail radii)
            pts = np.cumsum(rng.normal(0, 0.7, (5, 3)), axis=0)
            cls = (Polyline, Curve, Polyline, Curve, Polyline)[i]
            out.append(cls(pts, radius=rng.uniform(0.4, 0.9, 5), **common(i)))
            radii = list(rng.uniform(0.4, 0.8, 2))
            out.append(Segment(rng.normal(0, 1, 3), rng.normal(0, 1, 3), radius=radii, **common(i + 5)))
        elif kind == "rings":
            out.append(Ring(rng.uniform(0.8, 1.5), rng.uniform(0.2, 0.4), segments=int(rng.integers(6, 20)),
                            **common(i)))
        elif kind == "triangles":
            v = rng.uniform(-1.5, 1.5, (5, 3))
            out.append(TriangleMesh(v, [[0, 1, 2], [1, 2, 3], [2, 3, 4]], radius=rng.uniform(0.3, 0.7, 5),
                                    **common(i)))
            out.append(Triangle(rng.uniform(-1.5, 1.5, (3, 3)), radius=list(rng.uniform(0.3, 0.7, 3)),
                                **common(i + 5)))
        elif kind == "boxes":
            cls = Rectangle if i % 2 else BoxSkeleton
            out.append(cls(rng.uniform(0.1, 0.6, 2 if cls is Rectangle else 3), rng.uniform(0.3, 0.7),
                           **common(i)))
    return out


def point_leaves(rng, kernel):
    out = []
    for i in range(4):
        n = int(rng.integers(1, 6))
        mats = np.array([np.diag(rng.uniform(0.6, 1.4, 3)) for _ in range(n)]) if i % 2 else None
        out.append(Balls(rng.normal(0, 1, (n, 3)), rng.uniform(0.5, 1.2, n), rng.uniform(-0.5, 2, n),
                         matrices=mats, kernel=kernel, colors=rng.uniform(0, 1, (n, 4)),
                         materials=rng.integers(0, 3, n), names=[f"b{i}.{k}" for k in range(n)]))
    out.append(Ball(rng.normal(0, 1, 3), 0.8, 1.5, kernel=kernel, name="lone",
                    transform=frame(rng, "similar")))
    out.append(Ellipsoid(rng.normal(0, 1, 3), 0.9, scale=(1.4, 0.7, 1.0), rotation=(0.9, 0.1, 0.3, 0.2),
                         kernel=kernel, name="egg"))
    return out


CASES = [("points", "distance", k) for k in KERNELS] + \
    [(kind, "distance", k) for kind in ("segments", "rings", "triangles", "boxes") for k in KERNELS] + \
    [(kind, "convolution", k) for kind in ("segments", "rings", "triangles") for k in CONVOLUTION_KERNELS]


def leaves_of(rng, kind, surface, kernel):
    return point_leaves(rng, kernel) if kind == "points" else skeletal_leaves(rng, kind, surface, kernel)


def near(node, rng, n):
    """Points within about a radius of the node's elements (each element equally likely)."""
    el = node.groups().packs[0][0].elements
    if hasattr(el, "skeleton_boxes"):
        lo, hi = el.skeleton_boxes()
        lo, hi = lo - 1.2 * el.rmax[:, None], hi + 1.2 * el.rmax[:, None]
        if el.inv is not None:
            from implicit_addon.packed.skeletal import boxes_to_world

            lo, hi = boxes_to_world(lo, hi, el.inv, el.origin)
    else:
        lo, hi = el.centers - 1.2 * el.radii[:, None], el.centers + 1.2 * el.radii[:, None]
    e = rng.integers(len(lo), size=n)
    return rng.uniform(lo[e], hi[e])


def unpacked(node, p):
    """The blend over the children, each evaluated on its own."""
    vals = np.stack([c.values(p) for c in node.children])
    grads = np.stack([c.evaluate(p)[1] for c in node.children])
    if isinstance(node, Sum):
        return vals.sum(axis=0), grads.sum(axis=0)
    i = np.argmax(vals, axis=0)
    n = np.arange(len(p))
    return vals[i, n], grads[i, n]


def central_hessian(grad, p, h):
    out = np.empty((len(p), 3, 3))
    for a in range(3):
        d = np.zeros(3)
        d[a] = h
        out[:, :, a] = (grad(p + d) - grad(p - d)) / (2.0 * h)
    return 0.5 * (out + out.transpose(0, 2, 1))


@pytest.mark.parametrize("kind, surface, kernel", CASES, ids=[f"{a}-{b}-{c}" for a, b, c in CASES])
@pytest.mark.parametrize("blend", [Sum, Max])
def test_packed_equals_unpacked(kind, surface, kernel, blend):
    rng = np.random.default_rng(zlib.crc32(f"{kind} {surface} {kernel}".encode()))
    node = Model(blend(leaves_of(rng, kind, surface, kernel)), T).root
    groups = node.groups()
    assert len(groups.packs) == 1 and not groups.singles  # every leaf in one pack
    p = near(node, rng, 3000)
    v, g = node.evaluate(p)
    rv, rg = unpacked(node, p)
    assert np.count_nonzero(np.abs(rv) > 1e-3) > 300  # the points see the field
    np.testing.assert_allclose(v, rv, rtol=0, atol=1e-9)
    np.testing.assert_allclose(g, rg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(node.values(p), rv, rtol=0, atol=1e-9)
    # Hessians (curvature): central differences of the gradients with the node's own step
    q = p[np.abs(rv) > 1e-3][:300]
    h = node.fd_step() * 10.0
    ref = central_hessian(lambda x: unpacked(node, x)[1], q, h)
    np.testing.assert_allclose(node.hessians(q), ref, rtol=0, atol=1e-9 * max(1.0, np.abs(ref).max()))
    # attributes: blended colors, dominant element and its material, element names, rest
    # coordinates and texture coordinates; skeletal leaves by the generic Primitive rule
    # (their values, rest coordinates of the points they reach, their chart)
    a, b = AttributeAccumulator(len(p), rest=True), AttributeAccumulator(len(p), rest=True)
    node.accumulate_attributes(p, a)
    for c in node.children:
        kind = Primitive if isinstance(c, Primitive) else type(c)
        kind.accumulate_attributes(c, p, b)
    assert a.names == b.names
    np.testing.assert_allclose(a.weight, b.weight, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.colors(), b.colors(), rtol=0, atol=1e-9)
    assert np.array_equal(a.element, b.element) and np.array_equal(a.material, b.material)
    rest = a.rest_positions(p)
    np.testing.assert_allclose(rest, b.rest_positions(p), rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.uvs(rest), b.uvs(rest), rtol=0, atol=1e-9)
    # intervals stay conservative
    lo = near(node, rng, 400)
    hi = lo + rng.uniform(0.05, 0.6, (400, 3))
    fmin, fmax = node.interval(lo, hi)
    inside = rng.uniform(lo[:, None, :], hi[:, None, :], (400, 8, 3)).reshape(-1, 3)
    f = node.values(inside).reshape(400, 8)
    assert np.all(f >= fmin[:, None] - 1e-9) and np.all(f <= fmax[:, None] + 1e-9)


def test_mixed_kinds_pack_by_kind_and_keep_child_order():
    """A blend of several kinds makes one pack per kind (and kernel); the dominant element
    of a tie is the first child, whatever the packing."""
    rng = np.random.default_rng(3)
    kids = [Ball([0, 0, 0], 1.0, 2.0, name="a"), Segment([-1, 0, 0], [1, 0, 0], radius=0.5, name="s"),
            Ball([0, 0, 0], 1.0, 2.0, name="b"),  # the same field as "a": a tie everywhere
            Ball([0.5, 0, 0], 1.0, 2.0, kernel="wyvill", name="w"),
            Segment([0, -1, 0], [0, 1, 0], radius=0.5, name="t")]
    node = Model(Sum(kids), T).root
    g = node.groups()
    assert len(g.packs) == 2 and g.singles == [3]  # balls (blender kernel), segments; the wyvill ball alone
    p = rng.uniform(-1, 1, (2000, 3))
    acc = AttributeAccumulator(len(p))
    node.accumulate_attributes(p, acc)
    assert acc.names == ["a", "s", "b", "w", "t"]
    ball_wins = np.isin(acc.element, [0, 2])
    assert ball_wins.any() and not np.any(acc.element == 2)  # ties go to "a"
    rv, rg = unpacked(node, p)
    v, gr = node.evaluate(p)
    np.testing.assert_allclose(v, rv, atol=1e-9)
    np.testing.assert_allclose(gr, rg, atol=1e-9)


@pytest.mark.parametrize("kind, surface", [("points", "distance"), ("segments", "distance"),
                                           ("triangles", "distance"), ("boxes", "distance"),
                                           ("segments", "convolution")])
@pytest.mark.parametrize("blend", [Sum, Max])
def test_block_fill_matches_values_and_shares_faces_bitwise(kind, surface, blend):
    rng = np.random.default_rng(11)
    node = Model(blend(leaves_of(rng, kind, surface, "blender")), T).root
    n, h = 9, 0.13
    g = np.stack(np.meshgrid(np.arange(-3, 3), np.arange(-3, 3), np.arange(-3, 3), indexing="ij"), -1)
    g = g.reshape(-1, 3)
    origins = h * (g * (n - 1) + 0.5)
    vals = node.block_values(origins, h, n)
    axes = lattice_coords(origins, h, n)
    ii = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.stack([axes[:, c][:, ii[:, c]] for c in range(3)], axis=-1).reshape(-1, 3)
    ref = node.values(pts).reshape(vals.shape)
    assert np.abs(ref).max() > 0.5
    assert np.abs(vals - ref).max() < 1e-4 * max(1.0, np.abs(ref).max())  # float32 lattices
    # the face x = n - 1 of a block is the face x = 0 of its +x neighbour: bitwise
    index = {tuple(c): k for k, c in enumerate(g)}
    pairs = [(k, index[(c[0] + 1, c[1], c[2])]) for k, c in enumerate(g) if (c[0] + 1, c[1], c[2]) in index]
    a, b = np.array(pairs).T
    assert np.array_equal(vals[a, -1], vals[b, 0])


@pytest.mark.parametrize("kind", ["segments", "triangles", "boxes", "points"])
def test_packed_scenes_mesh_watertight(kind):
    rng = np.random.default_rng(5)
    leaves = [c for c in leaves_of(rng, kind, "distance", "blender") if getattr(c, "weight", 1.0) > 0]
    mesh = polygonize(Model(Sum(leaves), T), voxel_size=0.06)
    info = analyze(mesh)
    assert info["watertight"] and info["boundary_edges"] == 0 and info["non_manifold_edges"] == 0
    assert len(mesh.vertices) > 1000


def test_a_scene_round_trip_gives_the_users_tree():
    """Packing is how the blend evaluates, not a change of the tree: the dict is the input's."""
    rng = np.random.default_rng(2)
    kids = [{"type": "ball", "name": f"E{i}", "center": rng.normal(size=3).tolist(), "radius": 0.8,
             "weight": 2.0} for i in range(30)]
    kids += [{"type": "segment", "name": f"bone{i}", "start": rng.normal(size=3).tolist(),
              "end": rng.normal(size=3).tolist(), "radii": [0.5, 0.3]} for i in range(10)]
    d = {"format": "implicit-modeling-scene", "version": 1, "threshold": 0.6,
         "root": {"type": "sum", "children": kids}}
    scene = scene_from_dict(d)
    root = scene.model.root
    assert len(root.children) == 40 and len(root.groups().packs) == 2
    out = scene_to_dict(scene)["root"]
    assert [c["type"] for c in out["children"]] == ["ball"] * 30 + ["segment"] * 10
    again = scene_from_dict(scene_to_dict(scene)).model
    p = rng.uniform(-2, 2, (500, 3))
    assert np.array_equal(again.values(p), scene.model.values(p))


def test_sibling_balls_load_in_bulk_as_they_load_one_by_one():
    """Ball.from_dicts builds the same nodes as Ball.from_dict, and leaves any run it cannot
    take as it is to the one-by-one path, so an error still names its exact place."""
    from implicit_addon.errors import ModelError

    rng = np.random.default_rng(0)
    kids = []
    for i in range(40):
        k = {"type": "ball", "name": f"b{i}", "radius": float(rng.uniform(0.5, 2)), "weight": 2.0,
             "kernel": "blender", "color": [0.1, 0.2, 0.3], "center": list(rng.normal(size=3)),
             "material": i % 3}
        if i % 3 == 0:
            t = np.eye(4)
            t[:3, :3] = np.diag(rng.uniform(0.5, 2, 3)) if i % 2 else np.eye(3)
            t[:3, 3] = rng.normal(size=3)
            k["transform"] = t.tolist()
        kids.append(k)
    d = {"format": "implicit-modeling-scene", "version": 1, "threshold": 0.6,
         "root": {"type": "sum", "children": kids}}
    bulk = scene_from_dict(d).model.root.children
    one = [Ball.from_dict(k, f"root.children[{i}]").bind(0.6) for i, k in enumerate(kids)]
    for a, b in zip(bulk, one):
        assert a.to_dict() == b.to_dict()
        for name in ("centers", "radii", "weights", "colors", "materials"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert (a.linear is None) == (b.linear is None)
        if a.linear is not None:
            assert np.array_equal(a.linear, b.linear) and np.array_equal(a.inv, b.inv)
    for i, key, bad, message in [(13, "radius", -1.0, "root.children[13].radius: must be > 0"),
                                 (7, "transform", np.zeros((4, 4)).tolist(), "root.children[7].transform"),
                                 (21, "center", [1.0, 2.0], "root.children[21].center"),
                                 (30, "weight", True, "root.children[30].weight: must be a number"),
                                 (5, "colour", [1, 0, 0], "root.children[5].colour: unknown field")]:
        broken = {**d, "root": {"type": "sum", "children": [dict(k) for k in kids]}}
        broken["root"]["children"][i][key] = bad
        with pytest.raises(ModelError) as e:
            scene_from_dict(broken)
        assert str(e.value).startswith(message), str(e.value)


def test_dominant_element_does_not_depend_on_the_order_of_contributions():
    """The accumulator's sorted-input path (a pack's pairs) and its general path agree:
    per row the largest weight wins, ties to the smallest element id."""
    rng = np.random.default_rng(11)
    n, k = 400, 5000
    rows = np.sort(rng.integers(n, size=k))
    ids = rng.integers(40, size=k)
    order = np.lexsort((ids, rows))
    rows, ids = rows[order], ids[order]
    w = rng.choice([0.0, 0.25, 0.5, 0.75], size=k)  # many ties
    mats = ids % 7
    a, b = AttributeAccumulator(n), AttributeAccumulator(n)
    a.dominate(rows, w, ids, mats)  # sorted by row then id
    shuffle = rng.permutation(k)
    b.dominate(rows[shuffle], w[shuffle], ids[shuffle], mats[shuffle])
    assert np.array_equal(a.element, b.element) and np.array_equal(a.best, b.best)
    assert np.array_equal(a.material, b.material)
    # and again on top of what is there (a second pack of the same blend)
    rows2 = np.sort(rng.integers(n, size=k))
    ids2 = 40 + rng.integers(40, size=k)
    w2 = rng.choice([0.0, 0.25, 0.5, 0.75], size=k)
    o2 = np.lexsort((ids2, rows2))
    a.dominate(rows2[o2], w2[o2], ids2[o2], ids2[o2] % 7)
    s2 = rng.permutation(k)
    b.dominate(rows2[s2], w2[s2], ids2[s2], ids2[s2] % 7)
    assert np.array_equal(a.element, b.element) and np.array_equal(a.material, b.material)
