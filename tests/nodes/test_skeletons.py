"""Skeletal primitives (distance surfaces, plus the shared culling contract).

Analytic expectations: a lone segment's distance surface is the capsule of
radius ``R k^-1(T / w)``; varying radii interpolate linearly; a square made
of two triangles is exactly the rectangle element; rectangle and box match
Blender's ``densfunc``; rings classify like tori; gradients match central
differences; bounds and intervals are conservative.
"""

import numpy as np
import pytest
from helpers_fields import T
from helpers_fields import bound_tree as bound

from implicit_addon.errors import ModelError
from implicit_addon.field.kernels import KERNELS, make_kernel
from implicit_addon.field.model import Model
from implicit_addon.nodes import skeletons as S
from implicit_addon.nodes.geometry import closest_on_segments
from implicit_addon.scene.registry import build_node

RNG = np.random.default_rng(20261214)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def affine(rot=None, scale=(1, 1, 1), shift=(0, 0, 0)):
    m = np.eye(4)
    m[:3, :3] = (np.eye(3) if rot is None else rot) @ np.diag(scale)
    m[:3, 3] = shift
    return m




def perpendicular(u):
    a = np.cross(u, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(u, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(u, a)


@pytest.mark.parametrize("kname", sorted(KERNELS))
def test_lone_segment_surface_sits_at_closed_form_radius(kname):
    w, R = 1.3, 0.4
    a, b = np.array([0.2, -0.1, 0.3]), np.array([1.4, 0.6, -0.2])
    seg = bound(S.Segment(a, b, radius=R, weight=w, kernel=kname))
    rstar = R * seg.kernel.inverse(T / w)  # capsule radius of the iso-surface
    u = (b - a) / np.linalg.norm(b - a)
    e1, e2 = perpendicular(u)
    th = RNG.uniform(0, 2 * np.pi, 50)
    radial = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    t = RNG.uniform(0, 1, 50)[:, None]
    side = a + t * (b - a) + rstar * radial
    cap_dir = RNG.normal(size=(50, 3))
    cap_dir -= np.minimum(cap_dir @ u, 0)[:, None] * u  # hemisphere beyond b
    cap_dir /= np.linalg.norm(cap_dir, axis=1, keepdims=True)
    cap = b + rstar * cap_dir
    for pts in (side, cap):
        assert np.allclose(seg.values(pts), T, rtol=0, atol=1e-9)
        assert np.all(seg.classify(a + (pts - a) * 0.99 + 0.01 * (a + ((pts - a) @ u)[:, None] * u - a)) >= 0)
    inner = a + 0.5 * (b - a) + 0.99 * rstar * e1
    outer = a + 0.5 * (b - a) + 1.01 * rstar * e1
    assert seg.classify(inner)[0] == 1 and seg.classify(outer)[0] == -1


def test_varying_radius_interpolates_linearly():
    r0, r1, L = 0.2, 0.6, 2.0
    seg = bound(S.Segment([0, 0, 0], [L, 0, 0], radius=[r0, r1], kernel="blender"))
    t = np.linspace(0.05, 0.95, 19)
    rho = 0.15
    pts = np.stack([t * L, rho * np.ones_like(t), np.zeros_like(t)], axis=1)
    Rt = r0 + t * (r1 - r0)
    assert np.allclose(seg.values(pts), (1 - rho**2 / Rt**2) ** 3, rtol=0, atol=1e-13)
    # Surface radius along the segment: R(t) k^-1(T) for weight 1.
    s_star = np.sqrt(1 - T ** (1 / 3))
    surf = np.stack([t * L, Rt * s_star, np.zeros_like(t)], axis=1)
    assert np.allclose(seg.values(surf), T, atol=1e-12)
    # Beyond the ends the radius is the end radius (sphere caps).
    assert np.isclose(seg.values([[-0.1, 0, 0]])[0], (1 - 0.01 / r0**2) ** 3)
    assert np.isclose(seg.values([[L + 0.3, 0, 0]])[0], (1 - 0.09 / r1**2) ** 3)


def test_polyline_is_nearest_segment_and_curve_accepts_many_points():
    th = np.linspace(0, 3 * np.pi, 400)
    pts = np.stack([np.cos(th), np.sin(th), 0.2 * th], axis=1)  # a helix as a curve
    curve = bound(S.Curve(pts, radius=0.3, kernel="wyvill"))
    assert curve.element_count() == 399
    dense_t = np.linspace(0, 1, 200)[:, None]
    dense = (pts[:-1, None, :] + dense_t[None] * (pts[1:] - pts[:-1])[:, None, :]).reshape(-1, 3)
    q = RNG.uniform(curve.support().lo, curve.support().hi, (300, 3))
    d = np.array([np.min(np.linalg.norm(dense - p, axis=1)) for p in q])
    expect = make_kernel("wyvill").value(d / 0.3)
    assert np.allclose(curve.values(q), expect, atol=2e-4)


def test_negative_weight_subtracts():
    pos = bound(S.Polyline([[0, 0, 0], [1, 0, 0], [1, 1, 0]], radius=0.5))
    neg = bound(S.Polyline([[0, 0, 0], [1, 0, 0], [1, 1, 0]], radius=0.5, weight=-2.0))
    p = RNG.uniform(-0.5, 1.5, (200, 3))
    assert np.allclose(neg.values(p), -2.0 * pos.values(p))
    assert neg.bounds(T).is_empty


@pytest.mark.parametrize("surface,kernel", [("distance", "blender"), ("convolution", "cauchy"),
                                            ("convolution", "blender")])
def test_ring_classifies_like_a_torus(surface, kernel):
    ring = bound(S.Ring(ring_radius=1.0, radius=0.3, segments=64, surface=surface, kernel=kernel,
                        transform=affine(rotation([1, 1, 0], 0.7), shift=(0.5, -0.2, 0.1))))
    m = ring.transform
    th = np.linspace(0, 2 * np.pi, 97)
    axis_pts = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1) @ m[:3, :3].T + m[:3, 3]
    assert np.all(ring.classify(axis_pts) == 1)  # on the tube axis: inside
    hole = m[:3, 3]
    assert ring.classify(hole)[0] == -1  # the hole's center: outside
    above = np.array([0, 0, 0.6]) @ m[:3, :3].T + m[:3, 3]
    assert ring.classify(above)[0] == -1


def test_triangle_distance_with_barycentric_radii():
    v = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]])
    r = np.array([0.4, 0.8, 0.6])
    tri = bound(S.Triangle(v, radius=r))
    bary = RNG.dirichlet([1, 1, 1], 40)
    foot = bary @ v
    h = RNG.uniform(-0.3, 0.3, 40)
    p = foot + h[:, None] * np.array([0, 0, 1.0])
    R = bary @ r
    assert np.allclose(tri.values(p), (1 - h**2 / R**2) ** 3, atol=1e-12)
    # Beyond the hypotenuse the nearest point is on the edge (1,1,0) direction.
    p = np.array([[1.0 + 0.1, 1.0 + 0.1, 0.05]])
    d = np.sqrt(0.02 + 0.0025)
    Redge = 0.5 * (0.8 + 0.6)
    assert np.isclose(tri.values(p)[0], (1 - d**2 / Redge**2) ** 3)


def test_square_of_two_triangles_equals_rectangle_element():
    a, b = 1.2, 0.7
    v = [[-a, -b, 0], [a, -b, 0], [a, b, 0], [-a, b, 0]]
    mesh = bound(S.TriangleMesh(v, [[0, 1, 2], [0, 2, 3]], radius=0.5))
    rect = bound(S.Rectangle([a, b], radius=0.5))
    p = RNG.uniform(-2, 2, (2000, 3))
    assert np.allclose(mesh.values(p), rect.values(p), atol=1e-14)


def blender_densfunc(p, kind, expx, expy, expz, rad, s):
    """Blender's mball_tessellate.cc densfunc, transcribed (local coordinates)."""
    d = np.array(p, dtype=float).copy()
    if kind == "cube":
        d[:, 2] = np.where(d[:, 2] > expz, d[:, 2] - expz, np.where(d[:, 2] < -expz, d[:, 2] + expz, 0.0))
    if kind in ("cube", "plane"):
        d[:, 1] = np.where(d[:, 1] > expy, d[:, 1] - expy, np.where(d[:, 1] < -expy, d[:, 1] + expy, 0.0))
    d[:, 0] = np.where(d[:, 0] > expx, d[:, 0] - expx, np.where(d[:, 0] < -expx, d[:, 0] + expx, 0.0))
    dist2 = 1.0 - np.sum(d * d, axis=1) / rad**2
    return np.where(dist2 < 0, 0.0, s * dist2**3)


def test_plane_and_cube_match_blender_convention():
    p = RNG.uniform(-2.5, 2.5, (4000, 3))
    rect = bound(S.Rectangle([1.0, 0.4], radius=0.8, weight=2.0))
    box = bound(S.BoxSkeleton([1.0, 0.4, 0.3], radius=0.8, weight=2.0))
    assert np.allclose(rect.values(p), blender_densfunc(p, "plane", 1.0, 0.4, 0.0, 0.8, 2.0), atol=1e-13)
    assert np.allclose(box.values(p), blender_densfunc(p, "cube", 1.0, 0.4, 0.3, 0.8, 2.0), atol=1e-13)
    # A Blender capsule (tube) element is a segment along x.
    tube = bound(S.Segment([-1.0, 0, 0], [1.0, 0, 0], radius=0.8, weight=2.0))
    assert np.allclose(tube.values(p), blender_densfunc(p, "tube", 1.0, 0, 0, 0.8, 2.0), atol=1e-13)


TX = affine(rotation([0.3, 1, 0.2], 0.9), scale=(1.0, 1.4, 0.8), shift=(0.2, -0.3, 0.5))


def all_primitives():
    pts = RNG.normal(size=(12, 3))
    verts = RNG.normal(size=(8, 3))
    return [
        S.Segment([0, 0, 0], [1, 0.5, 0.2], radius=[0.3, 0.7], kernel="wyvill"),
        S.Segment([0, 0, 0], [1, 0.5, 0.2], radius=[0.3, 0.7], kernel="gaussian", transform=TX),
        S.Polyline(pts, radius=RNG.uniform(0.2, 0.6, 12), kernel="nishimura"),
        S.Polyline(pts, radius=0.4, closed=True, kernel="cubic", transform=TX),
        S.Curve(pts, radius=RNG.uniform(0.2, 0.6, 12), kernel="inverse_power"),
        S.Ring(1.0, 0.3, segments=10, kernel="cauchy"),
        S.Triangle([[0, 0, 0], [1, 0, 0.1], [0.2, 1, 0]], radius=[0.2, 0.5, 0.3], transform=TX),
        S.TriangleMesh(verts, [[0, 1, 2], [2, 3, 4], [4, 5, 6], [1, 6, 7]], radius=RNG.uniform(0.3, 0.5, 8)),
        S.Rectangle([0.8, 0.3], radius=0.4, transform=TX),
        S.BoxSkeleton([0.5, 0.3, 0.2], radius=0.4, weight=1.5),
        # convolution surfaces share the culling contract
        S.Segment([0, 0, 0], [1, 0.5, 0.2], radius=[0.3, 0.7], surface="convolution", kernel="blender"),
        S.Polyline(pts, radius=RNG.uniform(0.2, 0.6, 12), surface="convolution", kernel="cauchy",
                   transform=TX),
        S.Ring(1.0, 0.3, segments=10, surface="convolution", kernel="wyvill", weight=-1.0, width=0.4),
        S.TriangleMesh(verts, [[0, 1, 2], [2, 3, 4], [4, 5, 6]], radius=RNG.uniform(0.3, 0.5, 8),
                       surface="convolution", kernel="cauchy"),
        S.Triangle([[0, 0, 0], [1, 0, 0.1], [0.2, 1, 0]], radius=[0.4, 0.25, 0.3], surface="convolution",
                   kernel="blender", transform=TX),
    ]


def ids(prims):
    return [f"{i}-{p.type_name}-{p.surface}-{p.kernel.name}" for i, p in enumerate(prims)]


PRIMS = all_primitives()


def samples(node, n=1500):
    """Points around the skeleton (within about 2 radii), in world space."""
    lo, hi = node._elem_box
    e = RNG.integers(0, len(lo), n)
    local = RNG.uniform(lo[e], hi[e]) + RNG.normal(size=(n, 3)) * node._rmax.max()
    m = node.transform
    return local @ m[:3, :3].T + m[:3, 3]


@pytest.mark.parametrize("prim", PRIMS, ids=ids(PRIMS))
def test_gradients_match_central_differences(prim):
    prim = bound(prim)
    p = samples(prim)
    v, g = prim.evaluate(p)
    assert np.allclose(prim.values(p), v)
    step = 1e-6
    fd = np.zeros_like(p)
    for ax in range(3):
        e = np.zeros(3)
        e[ax] = step
        fd[:, ax] = (prim.values(p + e) - prim.values(p - e)) / (2 * step)
    scale = max(1.0, float(np.abs(g).max()))
    err = np.abs(fd - g).max(axis=1) / scale
    # Kernels with a kink (nishimura's C1 join, the cut-off of global kernels)
    # spoil a few central differences that straddle it; everything else is tight.
    assert np.quantile(err, 0.99) < 1e-6
    assert v.max() > T or v.min() < -T  # the samples do reach the surface


@pytest.mark.parametrize("prim", PRIMS, ids=ids(PRIMS))
def test_intervals_are_conservative(prim):
    prim = bound(prim)
    c = samples(prim, 300)
    half = RNG.uniform(0.01, 0.4, (300, 3))
    fmin, fmax = prim.interval(c - half, c + half)
    inner = c[:, None, :] + half[:, None, :] * RNG.uniform(-1, 1, (300, 20, 3))
    v = prim.values(inner.reshape(-1, 3)).reshape(300, 20)
    assert np.all(fmin[:, None] <= v + 1e-12) and np.all(fmax[:, None] >= v - 1e-12)
    assert np.any(fmax - fmin < np.abs(prim.weight))  # and not trivially (-inf, inf)


@pytest.mark.parametrize("prim", PRIMS, ids=ids(PRIMS))
def test_bounds_and_support_are_conservative(prim):
    prim = bound(prim)
    p = samples(prim, 6000)
    v = prim.values(p)
    sup = prim.support()
    assert np.all(v[~sup.contains(p)] == 0)
    for level in (0.05, T, 0.9):
        b = prim.bounds(level)
        assert b.contains(p[v > level]).all()
    if prim.weight > 0:
        b = prim.bounds(T)
        assert np.all(b.size <= sup.size + 1e-9)


@pytest.mark.parametrize("prim", PRIMS, ids=ids(PRIMS))
def test_round_trip_through_dict(prim):
    prim = bound(prim)
    d = prim.to_dict()
    again = bound(build_node(d, "root"))
    assert type(again) is type(prim) and again.to_dict() == d
    p = samples(prim, 300)
    assert np.allclose(again.values(p), prim.values(p), rtol=0, atol=1e-14)
    assert again.element_count() == prim.element_count()
    assert prim.type_name in prim.describe()


def test_lipschitz_bounds_gradients():
    for prim in PRIMS:
        prim = bound(prim)
        lip = prim.lipschitz()
        if lip is None:
            continue
        g = prim.gradients(samples(prim, 2000))
        assert np.linalg.norm(g, axis=1).max() <= lip * (1 + 1e-9)


BAD = [
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 0},
     "root.children[3].radius: must be > 0"),
    ({"type": "segment", "start": [0, 0, 0], "end": [0, 0, 0]},
     "root.children[3].end: must differ from start (zero-length segment)"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radii": [0.1, 0.2, 0.3]},
     "root.children[3].radii: must be an array of shape [2], got shape [3]"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radii": [0.1, -0.2]},
     "root.children[3].radii[1]: must be > 0"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 1, "radii": [1, 2]},
     "root.children[3].radii: give either 'radius' or 'radii', not both"),
    ({"type": "polyline", "points": [[0, 0, 0], [1, 0, float("nan")]]},
     "root.children[3].points[1][2]: must be finite (got NaN or infinity)"),
    ({"type": "polyline", "points": [[0, 0, 0], [1, 0, 0]], "radii": [1, 2, 3]},
     "root.children[3].radii: must be an array of shape [2], got shape [3]"),
    ({"type": "polyline", "points": [[0, 0, 0], [1, 0, 0]], "closed": True},
     "root.children[3].points: needs at least 3 points, got 2"),
    ({"type": "curve", "points": [[0, 0, 0], [1, 0, 0]], "radious": 1},
     "root.children[3].radious: unknown field"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "surface": "convolution",
      "kernel": "inverse_power"},
     "root.children[3].kernel: convolution surfaces need a kernel with a closed-form integral"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "surface": "volume"},
     "root.children[3].surface: must be one of convolution, distance, got 'volume'"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "kernel": "inverse_power",
      "kernel_params": {"exponent": 0.5}},
     "root.children[3].kernel_params: exponent must be > 1"),
    ({"type": "ring", "segments": 2}, "root.children[3].segments: must be >= 3"),
    ({"type": "ring", "ring_radius": -1}, "root.children[3].ring_radius: must be > 0"),
    ({"type": "triangle", "vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0]]},
     "root.children[3].vertices: degenerate triangle (zero area)"),
    ({"type": "triangle_mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]],
      "faces": [[0, 1, 2], [0, 1, 3]]}, "root.children[3].faces[1]: degenerate triangle (zero area)"),
    ({"type": "triangle_mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 3]]},
     "root.children[3].faces[0][2]: must be a vertex index in 0..2"),
    ({"type": "rectangle", "half_size": [1, -1]}, "root.children[3].half_size[1]: must be >= 0"),
    ({"type": "box", "half_size": [1, 1]}, "root.children[3].half_size: must be an array of shape [3]"),
    ({"type": "box", "half_size": [1, 1, 1], "surface": "convolution"},
     "root.children[3].surface: only 'distance' is supported for this element"),
    ({"type": "box", "half_size": [1, 1, 1], "weight": float("inf")},
     "root.children[3].weight: must be finite (got NaN or infinity)"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "material": 1.5},
     "root.children[3].material: must be an integer"),
    ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "transform": [[1, 0, 0, 0]] * 4},
     "root.children[3].transform: must be invertible"),
]


@pytest.mark.parametrize("d,message", BAD, ids=[m.split(": ")[0].split(".")[-1] + str(i)
                                                for i, (_, m) in enumerate(BAD)])
def test_validation_messages_name_the_path(d, message):
    with pytest.raises(ModelError) as e:
        build_node(d, "root.children[3]")
    assert str(e.value).startswith(message)


def test_constructor_refusals():
    with pytest.raises(ValueError, match="closed-form"):
        S.Polyline([[0, 0, 0], [1, 0, 0]], surface="convolution", kernel="inverse_power")
    with pytest.raises(ValueError, match="degenerate"):
        S.Triangle([[0, 0, 0], [1, 1, 1], [2, 2, 2]])
    with pytest.raises(ValueError, match="radii"):
        S.Polyline([[0, 0, 0], [1, 0, 0]], radius=[1.0, np.nan])
    with pytest.raises(ValueError, match="no segment"):
        S.Polyline([[1, 0, 0], [1, 0, 0]])


def test_many_elements_touch_only_nearby_pairs(monkeypatch):
    """A 200-point polyline evaluates through candidate pairs, not points x elements."""
    th = np.linspace(0, 4 * np.pi, 200)
    curve = bound(S.Curve(np.stack([np.cos(th), np.sin(th), 0.1 * th], axis=1), radius=0.1))
    from implicit_addon.packed.skeletal import SegmentElements

    seen = []
    real = SegmentElements.pair_terms

    def spy(self, p, *args):
        seen.append(len(p))  # the (point, element) pairs evaluated
        return real(self, p, *args)

    monkeypatch.setattr(SegmentElements, "pair_terms", spy)
    p = RNG.uniform(-1.2, 1.2, (5000, 3)) * [1, 1, 1.2] + [0, 0, 0.6]
    v = curve.values(p)
    assert sum(seen) > 0 and np.count_nonzero(v) > 100
    assert sum(seen) < 0.05 * len(p) * curve.element_count()


def test_polygonized_ring_is_a_torus_and_capsule_sits_at_its_radius():
    from implicit_addon.meshing.analysis import genus, is_watertight
    from implicit_addon.meshing.polygonize import polygonize

    for surface, kernel in (("distance", "blender"), ("convolution", "cauchy")):
        ring = S.Ring(1.0, 0.3, segments=24, surface=surface, kernel=kernel)
        mesh = polygonize(Model(ring, T), resolution=40)
        assert is_watertight(mesh.faces) and genus(mesh.vertex_count, mesh.faces) == 1
    w, R = 1.0, 0.5
    a, b = np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.5, 0.0])
    seg = S.Segment(a, b, radius=R, weight=w, kernel="wyvill")
    mesh = polygonize(Model(seg, T), resolution=60)
    rstar = R / 2  # Wyvill's D(R/2) = 1/2: at T = 1/2 the capsule radius is R/2
    d = closest_on_segments(mesh.vertices, np.tile(a, (mesh.vertex_count, 1)),
                            np.tile(b, (mesh.vertex_count, 1)), np.ones(mesh.vertex_count),
                            np.ones(mesh.vertex_count))[0]
    h = float(np.max(seg.bounds(T).size)) / 60
    assert np.abs(d - rstar).max() < 0.05 * h + 1e-3
    assert genus(mesh.vertex_count, mesh.faces) == 0
