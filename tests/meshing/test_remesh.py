"""Incremental re-meshing (implicit_addon.meshing.remesh): same surface as a full polygonize."""

import numpy as np
import pytest

from implicit_addon import Ball, Balls, BudgetError, Max, Model, ModelError, Polyline, Segment, Sum, analyze
from implicit_addon.meshing.analysis import corner_edges
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.meshing.remesh import Remesher


def canonical(mesh):
    """Vertices sorted lexicographically; faces renumbered, rotated to start at their
    smallest index (orientation kept) and sorted; and the vertex order used."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    order = np.lexsort(v.T[::-1])
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    ff = inv[f]
    r = np.argmin(ff, axis=1)
    ff = np.stack([ff[np.arange(len(ff)), (r + i) % 3] for i in range(3)], axis=1)
    return v[order], ff[np.lexsort(ff.T[::-1])], order


def assert_same_mesh(a, b, normal_tol=1e-5):
    va, fa, oa = canonical(a)
    vb, fb, ob = canonical(b)
    assert va.shape == vb.shape, "vertex counts differ"
    assert np.abs(va - vb).max(initial=0.0) < 1e-12
    assert np.array_equal(fa, fb)
    assert np.abs(a.normals[oa] - b.normals[ob]).max(initial=0.0) < normal_tol
    assert set(a.vertex_attributes) == set(b.vertex_attributes)
    for name in b.vertex_attributes:
        x, y = a.vertex_attributes[name][oa], b.vertex_attributes[name][ob]
        if np.issubdtype(y.dtype, np.floating):  # blends summed in another block order: rounding
            assert np.abs(x - y).max(initial=0.0) < 1e-12, name
        else:
            assert np.array_equal(x, y), name
    fa_mat = a.face_attributes.get("material")
    if fa_mat is not None:  # per-face material: compare as a multiset per sorted face
        assert np.array_equal(np.sort(fa_mat), np.sort(b.face_attributes["material"]))


def assert_edges_describe_faces(mesh):
    """``mesh.edges`` / ``corner_edges`` are exactly the sides of ``mesh.faces``."""
    e, ce, f = np.asarray(mesh.edges), np.asarray(mesh.corner_edges), np.asarray(mesh.faces)
    ref, _ = corner_edges(f)
    assert len(e) == len(ref)
    assert np.array_equal(np.unique(np.sort(e, axis=1), axis=0), ref)  # each side once, no others
    ends = np.sort(e[ce.ravel()], axis=1)
    sides = np.sort(np.stack([f.ravel(), f[:, [1, 2, 0]].ravel()], axis=1), axis=1)
    assert np.array_equal(ends, sides)  # corner k's edge joins corners k and k + 1


def with_edges(mesh):
    """What the Blender writer does after its first write: read the edges back."""
    mesh.edges, mesh.corner_edges = corner_edges(mesh.faces)
    return mesh


def random_balls(rng, n=40, ellipsoids=False):
    c = rng.uniform(-3, 3, (n, 3))
    r = rng.uniform(0.8, 1.6, n)
    w = rng.uniform(0.5, 2.0, n)
    col = rng.uniform(0, 1, (n, 4))
    mat = rng.integers(0, 3, n)
    mats = np.array([np.diag(rng.uniform(0.6, 1.5, 3)) for _ in range(n)]) if ellipsoids else None
    return c, r, w, col, mat, mats


@pytest.mark.parametrize("ellipsoids, bounds, wrap, reuse", [
    (False, None, False, False),
    (True, None, True, True),  # each edit spliced into the last one's arrays
    # a box cutting the blobs: capped walls and vertices on edges of inactive blocks
    (False, ([-2.5, -2.0, -3.5], [2.2, 3.1, 1.7]), True, True),
])
def test_edits_give_the_full_polygonize(ellipsoids, bounds, wrap, reuse):
    rng = np.random.default_rng(5)
    c, r, w, col, mat, mats = random_balls(rng, ellipsoids=ellipsoids)
    rm = Remesher(reuse_arrays=reuse)
    paths = []
    for step in range(12):
        k = rng.integers(len(c), size=1 + step % 2)
        kind = step % 4
        if kind == 0:
            c[k] += rng.normal(0, 0.4, (len(k), 3))
        elif kind == 1:
            r[k] *= rng.uniform(0.8, 1.2, len(k))
        elif kind == 2:
            w[k] *= rng.uniform(0.7, 1.3, len(k))
        else:
            col[k] = rng.uniform(0, 1, (len(k), 4))
            mat[k] = (mat[k] + 1) % 3
        balls = Balls(c, r, w, matrices=mats, colors=col, materials=mat)
        model = Model(Sum([balls]) if wrap else balls, 0.5)
        a = rm.polygonize(model, voxel_size=0.09, bounds=bounds)
        b = polygonize(model, voxel_size=0.09, bounds=bounds)
        assert_same_mesh(a, b)
        paths.append(a.stats["remesh"])
        if a.stats["remesh"] == "full":
            with_edges(a)  # as the writer does; later edits keep the edges up to date
        else:
            assert_edges_describe_faces(a)
    assert paths[0] == "full" and paths[1:].count("incremental") >= 10, paths


def test_a_nudge_redoes_few_blocks_and_keeps_the_topology():
    # Two separate blobs and a torus-like ring of balls: move one blob a little.
    ring = [[2.0 * np.cos(t), 2.0 * np.sin(t), 0.0] for t in np.linspace(0, 2 * np.pi, 16, endpoint=False)]
    c = np.array(ring + [[7.0, 0.0, 0.0], [-7.0, 0.0, 0.0]])
    r = np.array([1.0] * 16 + [1.0, 1.0])
    rm = Remesher()
    rm.polygonize(Model(Balls(c, r, 2.0), 0.6), voxel_size=0.08, attributes=False)
    c2 = c.copy()
    c2[16, 0] += 0.03
    a = rm.polygonize(Model(Balls(c2, r, 2.0), 0.6), voxel_size=0.08, attributes=False)
    assert a.stats["remesh"] == "incremental"
    assert a.stats["remeshed_blocks"] < 0.25 * a.stats["active_blocks"]
    info = analyze(a)
    # three closed components, total genus 1 (two spheres and a torus): chi = 2 + 2 + 0
    assert info["components"] == 3 and info["watertight"] and info["euler_characteristic"] == 4
    assert info["genus"] == 1 and info["consistently_oriented"]
    # the moved blob is still a sphere of Blender's radius R sqrt(1 - (T/s)^(1/3))
    blob = a.vertices[a.vertices[:, 0] > 5.0]
    radius = np.sqrt(1 - (0.6 / 2.0) ** (1 / 3))
    assert np.abs(np.linalg.norm(blob - c2[16], axis=1) - radius).max() < 0.1 * 0.08
    assert_same_mesh(a, polygonize(Model(Balls(c2, r, 2.0), 0.6), voxel_size=0.08, attributes=False))


def test_unchanged_model_returns_the_same_surface():
    m = Model(Balls([[0, 0, 0], [1.2, 0, 0]], [1.0, 1.0], 2.0), 0.6)
    rm = Remesher()
    first = rm.polygonize(m, voxel_size=0.1)
    again = rm.polygonize(Model(Balls([[0, 0, 0], [1.2, 0, 0]], [1.0, 1.0], 2.0), 0.6), voxel_size=0.1)
    assert again.stats["remesh"] == "unchanged"
    assert np.array_equal(again.vertices, first.vertices) and np.array_equal(again.faces, first.faces)


def test_returned_arrays_are_read_only():
    m = Model(Balls([[0, 0, 0]], [1.0], 2.0), 0.6)
    mesh = Remesher().polygonize(m, voxel_size=0.1)
    with pytest.raises(ValueError):
        mesh.vertices[0, 0] = 5.0
    with pytest.raises(ValueError):
        mesh.faces[0, 0] = 0


ARM = Segment([0, 0, 0], [1, 0, 0], radius=0.5)


@pytest.mark.parametrize("change, reason", [
    (lambda c, r: (Model(Balls(c, r, 2.0), 0.5), {}), "threshold"),
    (lambda c, r: (Model(Balls(c[:-1], r[:-1], 2.0), 0.6), {}), "structure"),
    (lambda c, r: (Model(Balls(c, r, 2.0), 0.6), {"voxel_size": 0.11}), "voxel size"),
    (lambda c, r: (Model(Balls(c, r, 2.0, kernel="wyvill"), 0.6), {}), "structure"),
    (lambda c, r: (Model(Balls(c, r, 2.0) + ARM, 0.6), {}), "structure"),
    (lambda c, r: (Model(Balls(c, r, 2.0) - ARM, 0.6), {}), "structure changed at root"),
    (lambda c, r: (Model(Balls(c, r, 2.0), 0.6), {"mesher": "skimage"}), "mesher"),
    (lambda c, r: (Model(Balls(c + 0.05, r, 2.0), 0.6), {}), "most blocks"),
])
def test_what_cannot_be_local_takes_the_full_path(change, reason):
    rng = np.random.default_rng(2)
    c, r = rng.uniform(-2, 2, (12, 3)), rng.uniform(0.8, 1.2, 12)
    rm = Remesher()
    rm.polygonize(Model(Balls(c, r, 2.0), 0.6), voxel_size=0.1)
    model, kw = change(c, r)
    kw = {"voxel_size": 0.1, **kw}
    mesh = rm.polygonize(model, **kw)
    assert mesh.stats["remesh"] == "full"
    assert reason in mesh.stats["remesh_reason"]
    assert_same_mesh(mesh, polygonize(model, **kw))


def test_errors_are_those_of_polygonize():
    rm = Remesher()
    rm.polygonize(Model(Ball(radius=1.0), 0.5), voxel_size=0.1)
    with pytest.raises(ModelError, match="voxel_size"):
        rm.polygonize(Model(Ball(radius=1.0), 0.5), voxel_size=-1.0)
    with pytest.raises(BudgetError):
        rm.polygonize(Model(Ball(radius=1.0), 0.5), voxel_size=1e-7)
    # and the next call still gives the right surface
    model = Model(Ball(center=(0.05, 0, 0), radius=1.0), 0.5)
    assert_same_mesh(rm.polygonize(model, voxel_size=0.1), polygonize(model, voxel_size=0.1))


def test_a_ball_dragged_out_of_the_first_bounds():
    # the lattice grows (and its origin moves) as the ball leaves: blocks keep their place
    cluster = [[0.0, 0, 0], [1.2, 0, 0], [0, 1.3, 0], [0.4, 0.3, 1.1]]
    c = np.array(cluster + [[3.0 * i, -3.0, 0] for i in range(6)])
    r = np.full(len(c), 1.0)
    rm = Remesher()
    for step in range(8):
        c = c.copy()
        c[0] += [-0.7, -0.4, -0.3]
        model = Model(Balls(c, r, 2.0), 0.6)
        a = rm.polygonize(model, voxel_size=0.1)
        assert_same_mesh(a, polygonize(model, voxel_size=0.1))
        if step:
            assert a.stats["remesh"] == "incremental", a.stats["remesh_reason"]


@pytest.mark.parametrize("seed", range(6))
def test_slots_keep_rows_and_place_new_ones(seed):
    from implicit_addon.meshing.remesh import _Slots

    rng = np.random.default_rng(seed)
    n_old = int(rng.integers(0, 40))
    keep = rng.random(n_old) < rng.random()
    n_new = int(rng.integers(0, 30))
    old = np.arange(n_old) * 10
    new = -1 - np.arange(n_new)
    s = _Slots(keep, n_new)
    out = s.place(old, new)
    # exactly the kept rows and the new rows, once each
    assert sorted(out.tolist()) == sorted(old[keep].tolist() + new.tolist())
    assert np.array_equal(out[s.new], new)
    # renumber sends each kept row's old index to where its value went
    kept = np.flatnonzero(keep)
    assert np.array_equal(out[s.renumber(kept)], old[kept])
    dropped_tail = np.flatnonzero(~keep)
    dropped_tail = dropped_tail[dropped_tail >= s.size]
    if len(dropped_tail) and len(s.src):
        assert s.renumber(dropped_tail) is None


def test_balls_beside_skeletons_remesh_incrementally_and_so_does_a_skeleton():
    # the add-on's shape: one sum of the point blobs and the skeleton sources
    rng = np.random.default_rng(8)
    c, r = rng.uniform(-3, 3, (25, 3)), rng.uniform(0.8, 1.3, 25)
    arm = Segment([-3, 0, 0], [3, 0.5, 0], radius=0.6, weight=2.0)
    rm = Remesher()
    for step in range(4):
        c = c.copy()
        c[step] += 0.1
        model = Model(Sum([Balls(c, r, 2.0, colors=[0.2, 0.5, 0.9, 1.0]), arm]), 0.6)
        a = rm.polygonize(model, voxel_size=0.1)
        assert a.stats["remesh"] == ("full" if step == 0 else "incremental"), a.stats["remesh_reason"]
        assert_same_mesh(a, polygonize(model, voxel_size=0.1))
    bent = Segment([-3, 0, 0], [3, 0.7, 0], radius=0.6, weight=2.0)
    model = Model(Sum([Balls(c, r, 2.0, colors=[0.2, 0.5, 0.9, 1.0]), bent]), 0.6)
    a = rm.polygonize(model, voxel_size=0.1)
    assert a.stats["remesh"] == "incremental", a.stats["remesh_reason"]
    assert a.stats["remeshed_blocks"] < 0.5 * a.stats["active_blocks"]
    assert_same_mesh(a, polygonize(model, voxel_size=0.1))


@pytest.mark.parametrize("attributes", [True, ("color",)])
def test_moving_a_polyline_point_refreshes_its_rest_coordinates_everywhere(attributes):
    """A polyline's rest coordinates (arc length, frames) depend on every segment: moving its
    first point re-meshes the blocks near it and recomputes the rest and texture
    coordinates of the kept vertices the polyline reaches, as a from-scratch run has them."""
    pts = np.array([[-3.0, 0, 0], [-1, 0.5, 0], [1, -0.3, 0.2], [3, 0.2, 0]])
    rm = Remesher()
    rm.polygonize(Model(Polyline(pts, radius=0.6, weight=2.0), 0.6), voxel_size=0.05, attributes=attributes)
    pts[0] += [0.0, 0.12, 0.0]
    model = Model(Polyline(pts, radius=0.6, weight=2.0), 0.6)
    a = rm.polygonize(model, voxel_size=0.05, attributes=attributes)
    assert a.stats["remesh"] == "incremental", a.stats["remesh_reason"]
    assert a.stats["remeshed_blocks"] < 0.5 * a.stats["active_blocks"]
    if attributes is True:
        assert a.stats["rest_refreshed"] > 0.5 * len(a.vertices)
    else:
        assert "rest_refreshed" not in a.stats
    assert_same_mesh(a, polygonize(model, voxel_size=0.05, attributes=attributes))


def test_curvature_attributes_follow_an_edit():
    rng = np.random.default_rng(4)
    c, r = rng.uniform(-2.5, 2.5, (20, 3)), rng.uniform(0.8, 1.3, 20)
    rm = Remesher()
    rm.polygonize(Model(Balls(c, r, 2.0), 0.6), voxel_size=0.1, curvature=True)
    c[3] += 0.15
    model = Model(Balls(c, r, 2.0), 0.6)
    a = rm.polygonize(model, voxel_size=0.1, curvature=True)
    assert a.stats["remesh"] == "incremental"
    assert {"mean_curvature", "gaussian_curvature"} <= set(a.vertex_attributes)
    assert_same_mesh(a, polygonize(model, voxel_size=0.1, curvature=True))


def test_edges_are_kept_on_a_mesh_whose_vertex_pairs_overflow_int32():
    # more than 46341 vertices: a vertex-pair key v_lo * V + v_hi no longer fits 32 bits
    from implicit_addon.cli.bench import ball_scene, nudged

    _, balls = ball_scene(100)
    h = 0.15
    rm = Remesher()
    first = with_edges(rm.polygonize(nudged(balls, 0, h), voxel_size=h, attributes=False))
    assert len(first.vertices) > 46341 and first.faces.dtype == np.int32
    for k in (1, -1):
        mesh = rm.polygonize(nudged(balls, k, h), voxel_size=h, attributes=False)
        assert mesh.stats["remesh"] == "incremental" and mesh.edges is not None
        assert_edges_describe_faces(mesh)


# -- every leaf kind -------------------------------------------------------------------

class Figure:
    """A model of every leaf kind: an armature (bones under a max), curves with per-point
    radii and a triangle mesh in a nested sum, capsules (framed segments), balls, a plane
    element, a twisted group and an affinely placed polyline. ``edit`` changes one thing."""

    def __init__(self, seed, surface):
        rng = self.rng = np.random.default_rng(seed)
        self.surface = surface
        self.curves = [np.cumsum(rng.normal(0, 0.7, (5, 3)), axis=0) for _ in range(3)]
        self.curve_r = [rng.uniform(0.4, 0.7, 5) for _ in range(3)]
        self.joints = np.cumsum(np.vstack([[0.0, 2.5, 0.0], rng.normal(0, 0.8, (4, 3))]), axis=0)
        self.tri = rng.uniform(-2, 2, (5, 3)) + [0, -2.5, 0]
        self.caps = []
        for _ in range(3):
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = q, rng.normal(0, 1.5, 3)
            self.caps.append(m)
        self.balls = rng.uniform(-2.5, 2.5, (4, 3))
        self.twisted = np.array([[7.0, 0, -1.0], [7.2, 0.3, 1.0], [6.5, -0.4, 0.0]])
        self.placed = np.array([[0.0, 0, 0], [1.0, 0.5, 0], [1.5, 1.5, 0.3]])
        self.weight = 2.0
        self.color = (0.8, 0.2, 0.1, 1.0)
        self.plane = np.eye(4)
        self.plane[:3, 3] = [-2.5, 2.5, 1.0]

    def model(self):
        from implicit_addon import Curve, Rectangle, Transform, TriangleMesh, Twist

        s = self.surface
        bones = [Segment(a, b, radius=[0.55, 0.45], weight=2.0, surface=s, name=f"bone{i}")
                 for i, (a, b) in enumerate(zip(self.joints[:-1], self.joints[1:]))]
        curves = [Curve(c, radius=r, weight=self.weight if i == 0 else 2.0, surface=s, name=f"curve{i}",
                        color=self.color if i == 1 else (0.8, 0.8, 0.8, 1.0))
                  for i, (c, r) in enumerate(zip(self.curves, self.curve_r))]
        sheet = TriangleMesh(self.tri, [[0, 1, 2], [1, 2, 3], [2, 3, 4]], radius=0.5, weight=2.0, surface=s)
        capsules = [Segment([-0.6, 0, 0], [0.6, 0, 0], radius=0.5, weight=2.0, transform=m, surface=s)
                    for m in self.caps]
        balls = [Ball(c, 0.8, 2.0, name=f"ball{i}") for i, c in enumerate(self.balls)]
        twisted = Twist(Sum([Segment(self.twisted[0], self.twisted[1], radius=0.5, weight=2.0, surface=s),
                             Ball(self.twisted[2], 0.7, 2.0)]), amount=0.3, center=[7.0, 0, 0])
        m = np.eye(4)
        m[:3, :3] = [[1.0, 0.3, 0], [0, 1.2, 0], [0, 0, 0.8]]
        m[:3, 3] = [-7.0, 0, 0]
        placed = Transform(Polyline(self.placed, radius=0.5, weight=2.0, surface=s), m)
        kids = [Max(bones), Sum(curves + [sheet]), twisted, placed] + capsules + balls
        if s == "distance":
            kids.append(Rectangle([0.6, 0.3], 0.4, weight=2.0, transform=self.plane))
        return Model(Sum(kids), 0.6)

    EDITS = ("curve point", "curve radius", "bone", "mesh vertex", "capsule", "ball", "twisted leaf",
             "placed leaf", "plane", "weight", "color")

    def edit(self, what):
        rng = self.rng
        if what == "curve point":
            self.curves[rng.integers(3)][rng.integers(5)] += rng.normal(0, 0.15, 3)
        elif what == "curve radius":
            self.curve_r[rng.integers(3)][rng.integers(5)] *= rng.uniform(0.85, 1.15)
        elif what == "bone":  # pose: the bone's tail and every joint after it turn about its head
            k = int(rng.integers(1, 4))
            c, s = np.cos(0.15), np.sin(0.15)
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            self.joints[k:] = (self.joints[k:] - self.joints[k - 1]) @ rot.T + self.joints[k - 1]
        elif what == "mesh vertex":
            self.tri[rng.integers(5)] += rng.normal(0, 0.15, 3)
        elif what == "capsule":
            self.caps[rng.integers(3)][:3, 3] += rng.normal(0, 0.15, 3)
        elif what == "ball":
            self.balls[rng.integers(4)] += rng.normal(0, 0.2, 3)
        elif what == "twisted leaf":
            self.twisted[rng.integers(3)] += rng.normal(0, 0.15, 3)
        elif what == "placed leaf":
            self.placed[rng.integers(3)] += rng.normal(0, 0.15, 3)
        elif what == "plane":
            self.plane[:3, 3] += rng.normal(0, 0.15, 3)
        elif what == "weight":
            self.weight *= rng.uniform(0.9, 1.1)
        else:
            self.color = tuple(rng.uniform(0, 1, 4))


@pytest.mark.parametrize("surface", ["distance", "convolution"])
def test_random_edits_of_every_leaf_kind_give_the_full_polygonize(surface):
    fig = Figure(7, surface)
    rm = Remesher()
    first = with_edges(rm.polygonize(fig.model(), voxel_size=0.12))
    assert first.stats["remesh"] == "full"
    edits = [e for e in Figure.EDITS if surface == "distance" or e != "plane"] * 2
    fig.rng.shuffle(edits)
    for what in edits:
        fig.edit(what)
        model = fig.model()
        a = rm.polygonize(model, voxel_size=0.12)
        assert a.stats["remesh"] == "incremental", (what, a.stats["remesh_reason"])
        assert a.stats["remeshed_blocks"] < 0.5 * a.stats["active_blocks"], what
        assert_same_mesh(a, polygonize(model, voxel_size=0.12))
        assert_edges_describe_faces(a)


def _figure_change(change):
    from implicit_addon import HalfSpace, Twist

    fig = Figure(3, "distance")
    base = fig.model()
    root = base.root
    kids = list(root.children)
    if change == "threshold":
        return base, Model(root, 0.55)
    if change == "blend type":
        kids[0] = Sum(list(kids[0].children))
    elif change == "warp parameter":
        tw = kids[2]
        kids[2] = Twist(tw.child, amount=0.35, center=[7.0, 0, 0])
    elif change == "unbounded node":
        return (Model(Sum(kids + [HalfSpace(offset=-9.0)]), 0.6),
                Model(Sum(kids + [HalfSpace(offset=-8.9)]), 0.6))
    elif change == "normalizing warp":
        from implicit_addon import Curve

        pts = np.array([[0.0, 0, -1], [0.5, 0, 0], [1.0, 0.2, 1.0]])
        before = Twist(Curve(pts, radius=0.5, weight=2.0), amount=0.3, normalize=True)
        pts[2, 0] += 0.8  # farther from the twist axis: a larger factor
        after = Twist(Curve(pts, radius=0.5, weight=2.0), amount=0.3, normalize=True)
        return Model(Sum([before] + kids[4:]), 0.6), Model(Sum([after] + kids[4:]), 0.6)
    elif change == "element count":
        kids[0] = Max(list(kids[0].children)[:-1])
    return base, Model(Sum(kids), 0.6)


@pytest.mark.parametrize("change, reason", [
    ("threshold", "threshold"),
    ("blend type", "structure changed at root.children[0]"),
    ("warp parameter", "root.children[2]: the twist node's parameters changed"),
    ("unbounded node", "compact support"),
    ("normalizing warp", "normalizing warp's factor"),
    ("element count", "structure changed"),
])
def test_non_local_edits_take_the_full_path_and_say_why(change, reason):
    before, after = _figure_change(change)
    rm = Remesher()
    kw = {"voxel_size": 0.15}
    if change == "unbounded node":
        kw["bounds"] = ([-9, -6, -5], [9, 6, 5])
    rm.polygonize(before, **kw)
    mesh = rm.polygonize(after, **kw)
    assert mesh.stats["remesh"] == "full"
    assert reason in mesh.stats["remesh_reason"], mesh.stats["remesh_reason"]
    assert_same_mesh(mesh, polygonize(after, **kw))
