"""The branching rule, the polynomial blend and the signed-distance p-norm blend (issue 11).

Expectations computed here independently of the nodes: the rules' formulas on the children's
own values, the polynomial blend's smooth max as ``int |x - y| kappa(y) dy`` by quadrature of
the kernel written out by hand (Quilez's ``max + (R - |d|)^2 / (4R)`` for ``n = 0``), the p-norm
fillet of two perpendicular half-spaces (a p-circle of radius R), distances to the skeleton for
the no-bulge check, and exact hard CSG far from the seam.
"""

import json
import math

import numpy as np
import pytest
from helpers_fields import (
    SphereSDF,
    assert_gradient_matches,
    assert_interval_conservative,
    model_error,
    registered_test_leaves,
    smooth_points,
)

from implicit_addon import (
    Ball,
    Branch,
    HalfSpace,
    Model,
    PNormBlend,
    PolynomialBlend,
    Segment,
    Sphere,
    Sum,
    branch,
    pnorm_blend,
    polynomial_blend,
)
from implicit_addon.scene.registry import build_node

T = 0.5


def bind(node, t=T):
    """The bound copy a model at threshold ``t`` evaluates."""
    return Model(node, t).root


@pytest.fixture(autouse=True, scope="module")
def _test_leaves():
    with registered_test_leaves():
        yield


@pytest.fixture
def rng():
    return np.random.default_rng(21)


# ---------------------------------------------------------------------------
# Branch
# ---------------------------------------------------------------------------
def y_junction(parent_weight=2.0, R=1.0):
    """Parent limb along -x into the origin, two child limbs out of it (wyvill distance surfaces)."""
    parent = Segment([-3, 0, 0], [0, 0, 0], radius=R, weight=parent_weight, kernel="wyvill")
    kids = [Segment([0, 0, 0], [3 * math.cos(a), 3 * math.sin(a), 0], radius=R, kernel="wyvill")
            for a in (math.radians(35), math.radians(-35))]
    return parent, kids


def skeleton_distance(p, segs):
    out = np.full(len(p), np.inf)
    for s in segs:
        a, b = s.points[0], s.points[1]
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        out = np.minimum(out, np.linalg.norm(p - a - t[:, None] * (b - a), axis=1))
    return out


def test_branch_is_max_of_parent_and_sum_of_children(rng):
    parent, kids = y_junction()
    node = bind(Branch([parent, *kids]))
    p = rng.uniform(-3, 3, (5000, 3)) * [1, 1, 0.4]
    expect = np.maximum(parent.values(p), kids[0].values(p) + kids[1].values(p))
    np.testing.assert_array_equal(node.values(p), expect)
    # at the branch point itself: max(w_p k(0), 2 k(0)) = 2 = each side
    assert node.values([[0.0, 0, 0]])[0] == pytest.approx(2.0)
    assert isinstance(branch(parent, *kids), Branch) and branch(parent, kids).children[1:] == tuple(kids)


def test_branch_does_not_bulge_where_sum_does(rng):
    """Parent weight = n x child weight (continuity at the shared endpoint): every point inside the
    branch is within the parent's surface radius of the skeleton; the plain sum bulges past it."""
    parent, kids = y_junction()
    from implicit_addon.field.kernels import WyvillKernel

    r_parent = WyvillKernel().inverse(T / 2.0)  # 2 k(s) = T
    r_child = WyvillKernel().inverse(T)  # k(s) = T: 1/2 exactly
    assert r_child == pytest.approx(0.5) and r_parent > r_child
    p = rng.uniform(-1.2, 1.2, (200000, 3))
    dist = skeleton_distance(p, [parent, *kids])
    inside_branch = bind(Branch([parent, *kids])).values(p) > T
    inside_sum = bind(Sum([parent, *kids])).values(p) > T
    assert inside_branch.sum() > 10000
    assert dist[inside_branch].max() <= r_parent + 1e-9
    assert dist[inside_sum].max() > 1.15 * r_parent  # the sum's joint bulges
    # far along the children the branch keeps the child's radius
    q = np.array([[2 * math.cos(math.radians(35)), 2 * math.sin(math.radians(35)), z] for z in
                  np.linspace(0.45, 0.55, 101)])
    v = bind(Branch([parent, *kids])).values(q)
    assert abs(q[np.argmin(np.abs(v - T)), 2] - r_child) < 1e-3


def test_branch_is_local_and_its_boxes_are_conservative(rng):
    parent, kids = y_junction()
    node = bind(Branch([parent, *kids]))
    far = rng.uniform(-50, 50, (3000, 3))
    far = far[np.linalg.norm(far, axis=1) > 6]
    assert np.all(node.values(far) == 0.0)
    supp = node.support()
    p = rng.uniform(supp.lo - 1, supp.hi + 1, (40000, 3))
    v = node.values(p)
    assert np.all(v[~supp.contains(p)] == 0.0)
    for level in (0.1, T, 1.5):
        box = node.bounds(level)
        assert box.contains(p[v > level]).all()
    assert_interval_conservative(node, rng, lo_range=(-3, 3), max_size=1.0)
    pts = smooth_points(node, rng.uniform(-2, 2, (400, 3)) * [1, 1, 0.3])
    assert len(pts) > 200
    assert_gradient_matches(node, pts)


def test_branch_scene_format_and_errors():
    d = {"type": "branch", "name": "elbow", "children": [
        {"type": "ball", "radius": 1.0}, {"type": "ball", "center": [1, 0, 0], "radius": 1.0}]}
    node = build_node(json.loads(json.dumps(d)), "root")
    assert isinstance(node, Branch)
    assert node.to_dict() == {**d, "children": [c.to_dict() for c in node.children]}
    one = {"type": "branch", "children": [d["children"][0]]}
    assert "root.children: needs at least 2" in model_error(one)
    assert "root.radius: unknown field" in model_error({**d, "radius": 1})


@pytest.mark.parametrize("make", [
    lambda ch: Branch(ch),
    lambda ch: PolynomialBlend(ch, 0.1, 2, 1.0, 1.0),
    lambda ch: PNormBlend(ch, 0.1, 3.0, "intersection"),
], ids=["branch", "polynomial", "pnorm"])
def test_block_fast_path_matches_values(make):
    """The polygonizer's lattice path (children's block values combined) equals ``values``."""
    node = bind(make([Ball((0, 0, 0), 1.0), Ball((0.7, 0, 0), 0.8), Ball((-0.6, 0.3, 0), 0.9)]))
    assert node.block_values is not None
    org = np.array([[-1.5, -1.5, -1.5]])
    blocks = node.block_values(org, 0.1, 31, np.float64)
    g = np.arange(31) * 0.1
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + org[0]
    np.testing.assert_allclose(blocks.reshape(-1), node.values(grid), atol=1e-12)


def test_intervals_of_unbounded_children_have_no_nan():
    for node in (PolynomialBlend([HalfSpace(), Sphere()], 0.2), PNormBlend([HalfSpace(), Sphere()], 0.2, 2.0,
                                                                           "difference"),
                 Branch([HalfSpace(), Sphere(), Sphere(center=(1, 0, 0))])):
        node = bind(node, 0.0)
        lo = np.array([[-1e9, -1e9, -1e9], [-1, -1, -1], [0.0, 0.0, 5.0]])
        a, b = node.interval(lo, lo + [[2e9, 2e9, 2e9], [2, 2, 2], [0.1, 0.1, 0.1]])
        assert not np.isnan(a).any() and not np.isnan(b).any() and np.all(a <= b)


# ---------------------------------------------------------------------------
# Polynomial blend
# ---------------------------------------------------------------------------
def kappa_by_hand(n, a, b):
    """The normalized (1 - y^2)^n (a + b y^2) on [-1, 1] (normalized by 400-node quadrature)."""
    x, w = np.polynomial.legendre.leggauss(400)
    raw = (1 - x * x) ** n * (a + b * x * x)
    c = 1.0 / float(raw @ w)
    return lambda y: np.where(np.abs(y) < 1, c * (1 - y * y) ** n * (a + b * y * y), 0.0)


def soft_max_by_quadrature(pa, pb, R, n, a, b):
    """(pa + pb)/2 + R/2 int |x - y| kappa(y) dy, x = (pa - pb)/R, by split quadrature."""
    kap = kappa_by_hand(n, a, b)
    xg, wg = np.polynomial.legendre.leggauss(64)
    out = []
    for u, v in zip(pa, pb):
        x = (u - v) / R
        tot = 0.0
        for lo, hi in ((-1.0, min(max(x, -1.0), 1.0)), (min(max(x, -1.0), 1.0), 1.0)):
            if hi > lo:
                y = 0.5 * (lo + hi) + 0.5 * (hi - lo) * xg
                tot += 0.5 * (hi - lo) * float((np.abs(x - y) * kap(y)) @ wg)
        if abs(x) >= 1:
            tot = abs(x)
        out.append(0.5 * (u + v) + 0.5 * R * tot)
    return np.array(out)


@pytest.mark.parametrize("n,a,b", [(0, 1.0, 0.0), (1, 1.0, 0.0), (2, 1.0, 2.0), (3, 1.0, 3.0), (2, 0.0, 1.0)])
def test_polynomial_soft_max_is_max_smoothed_by_its_kernel(n, a, b, rng):
    R = 0.3
    node = PolynomialBlend([SphereSDF(), SphereSDF()], R, n, a, b)
    pa = rng.uniform(-0.2, 0.2, 300)
    pb = pa + rng.uniform(-1.3, 1.3, 300) * R
    S, Sa, Sb = node._soft_max(pa, pb)
    np.testing.assert_allclose(S, soft_max_by_quadrature(pa, pb, R, n, a, b), rtol=0, atol=1e-14)
    np.testing.assert_allclose(Sa + Sb, 1.0, atol=1e-14)
    # d2S/da2 = kappa(x) / R (the kernel is the blend's curvature profile)
    h = 1e-4
    x = (pa - pb) / R
    keep = np.abs(np.abs(x) - 1) > 3 * h / R
    d2 = (node._soft_max(pa + h, pb)[0] - 2 * S + node._soft_max(pa - h, pb)[0]) / h**2
    np.testing.assert_allclose(d2[keep], kappa_by_hand(n, a, b)(x[keep]) / R, rtol=1e-4, atol=1e-4)
    if n == 0 and b == 0:  # Quilez's polynomial smooth max, exactly
        quilez = np.maximum(pa, pb) + np.maximum(R - np.abs(pa - pb), 0) ** 2 / (4 * R)
        np.testing.assert_allclose(S, quilez, rtol=0, atol=1e-15)


def test_polynomial_blend_fillet_of_two_half_spaces():
    """Perpendicular planes x = 0 and y = 0 (inside x > 0 or y > 0): on the bisector the surface
    sits where x + B0 R = 0, B0 = int_0^1 y kappa(y) dy (the windows keep the exact fillet)."""
    R = 0.4
    for n, a, b in ((0, 1, 0), (1, 1, 0), (3, 1, 3)):
        hx = HalfSpace(normal=(-1, 0, 0), offset=0.0)  # F = T - d, d = -x: inside x > 0
        hy = HalfSpace(normal=(0, -1, 0), offset=0.0)
        node = bind(PolynomialBlend([hx, hy], R, n, a, b), 0.0)
        y, w = np.polynomial.legendre.leggauss(60)
        kap = kappa_by_hand(n, a, b)
        y01 = 0.5 + 0.5 * y
        b0 = 0.5 * float((y01 * kap(y01)) @ w)
        t = np.linspace(-0.5, 0, 200001)
        v = node.values(np.stack([t, t, np.zeros_like(t)], axis=1))
        t_surface = t[np.argmin(np.abs(v))]
        assert t_surface == pytest.approx(-b0 * R, abs=5e-6)
        # exactly the planes away from the corner
        q = np.array([[-0.5, 2.0, 0.3], [3.0, -1.0, 0.0], [-2.0, -2.2, 1.0]])
        np.testing.assert_allclose(node.values(q), np.maximum(q[:, 0], q[:, 1]), atol=1e-15)


# ---------------------------------------------------------------------------
# p-norm blend
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("p", [1.0, 2.0, 3.5, 8.0])
def test_pnorm_blend_formula(p, rng):
    R = 0.25
    node = PNormBlend([SphereSDF(), SphereSDF()], R, p)
    a = rng.uniform(-2 * R, R, 2000)
    b = rng.uniform(-2 * R, R, 2000)
    S, Sa, Sb = node._soft_max(a, b)
    zone = (a > -R) & (b > -R)
    expect = np.where(zone, ((R + a).clip(0) ** p + (R + b).clip(0) ** p) ** (1 / p) - R, np.maximum(a, b))
    np.testing.assert_allclose(S, expect, rtol=0, atol=1e-15)
    assert np.all(S >= np.maximum(a, b) - 1e-15)


@pytest.mark.parametrize("p", [2.0, 4.0])
def test_pnorm_rounded_union_of_perpendicular_planes_is_a_p_circle(p):
    R = 0.3
    hx = HalfSpace(normal=(-1, 0, 0), offset=0.0)
    hy = HalfSpace(normal=(0, -1, 0), offset=0.0)
    node = bind(PNormBlend([hx, hy], R, p), 0.0)
    for ang in np.linspace(0.05, 0.45, 9) * math.pi:  # rays from the p-circle's center (-R, -R)
        r = np.linspace(0.5 * R, 1.5 * R, 100001)
        pts = np.stack([-R + r * math.cos(ang), -R + r * math.sin(ang), np.zeros_like(r)], axis=1)
        v = node.values(pts)
        r_surface = r[np.argmin(np.abs(v))]
        expect = R / (abs(math.cos(ang)) ** p + abs(math.sin(ang)) ** p) ** (1 / p)
        assert r_surface == pytest.approx(expect, abs=2e-5)


# ---------------------------------------------------------------------------
# Both SDF blends: locality, boxes, gradients, scenes
# ---------------------------------------------------------------------------
SDF_BLENDS = [
    lambda ch, mode: PolynomialBlend(ch, 0.3, 1, 1.0, 0.0, mode),
    lambda ch, mode: PolynomialBlend(ch, 0.3, 3, 1.0, 3.0, mode),
    lambda ch, mode: PNormBlend(ch, 0.3, 2.0, mode),
    lambda ch, mode: PNormBlend(ch, 0.3, 5.0, mode),
]
IDS = ["poly1", "poly3", "pnorm2", "pnorm5"]


def spheres():
    return [Sphere(radius=1.0, center=(-0.6, 0, 0)), Sphere(radius=0.8, center=(0.6, 0.2, 0)),
            Sphere(radius=0.6, center=(0, 0.9, 0.3))]


def hard(mode, phis):
    if mode == "union":
        return np.max(phis, axis=0)
    if mode == "intersection":
        return np.min(phis, axis=0)
    return np.min([phis[0], *[-x for x in phis[1:]]], axis=0)


@pytest.mark.parametrize("make", SDF_BLENDS, ids=IDS)
@pytest.mark.parametrize("mode", ["union", "intersection", "difference"])
def test_sdf_blends_are_hard_far_from_the_seams(make, mode, rng):
    kids = spheres()
    node = bind(make(kids, mode), 0.0)
    far = rng.uniform(-40, 40, (20000, 3))
    far = far[np.linalg.norm(far, axis=1) > 4]
    phis = np.array([c.values(far) for c in node.children])
    np.testing.assert_allclose(node.values(far), hard(mode, phis), rtol=0, atol=1e-12)
    # and wherever some child is farther than the window from its surface
    p = rng.uniform(-2.5, 2.5, (20000, 3))
    phis = np.array([c.values(p) for c in node.children])
    r2 = node._window_radii(False)[1]
    out = np.any(np.abs(phis[:2]) >= r2, axis=0) & (np.abs(phis[2]) >= r2)
    assert out.sum() > 5000
    np.testing.assert_allclose(node.values(p)[out], hard(mode, phis)[out], rtol=0, atol=1e-12)


@pytest.mark.parametrize("make", SDF_BLENDS, ids=IDS)
@pytest.mark.parametrize("mode", ["union", "intersection", "difference"])
def test_sdf_blend_boxes_and_gradients(make, mode, rng):
    node = bind(make(spheres(), mode), 0.0)
    assert_interval_conservative(node, rng, lo_range=(-2.5, 2.5), max_size=1.0)
    p = rng.uniform(-2.5, 2.5, (40000, 3))
    v = node.values(p)
    for level in (-0.2, 0.0, 0.2):
        box = node.bounds(level)
        if box is not None and (v > level).any():
            assert box.contains(p[v > level]).all()
    pts = smooth_points(node, rng.uniform(-1.6, 1.6, (500, 3)))
    assert len(pts) > 300
    assert_gradient_matches(node, pts, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("make", SDF_BLENDS, ids=IDS)
@pytest.mark.parametrize("threshold", [0.3, 0.5])
def test_sdf_blends_of_densities_are_zero_where_the_children_are(make, threshold, rng):
    kids = [Ball((-0.6, 0, 0), 1.0, kernel="wyvill"), Ball((0.6, 0, 0), 1.0, kernel="wyvill"),
            Ball((5.0, 0, 0), 1.0, kernel="wyvill")]
    for mode in ("union", "intersection", "difference"):
        node = bind(make(kids, mode), threshold)
        supp = node.support()
        p = rng.uniform(-3, 7, (60000, 3)) * [1, 0.6, 0.6]
        v = node.values(p)
        child = np.array([c.values(p) for c in node.children])
        zero = np.all(child == 0, axis=0)
        assert zero.sum() > 1000 and np.all(v[zero] == 0.0)
        assert np.all(v[~supp.contains(p)] == 0.0)
        if mode == "union":  # the lone far ball is untouched by the blend of the two others
            lone = (child[:2] == 0).all(axis=0) & (child[2] > 0)
            assert lone.sum() > 100
            np.testing.assert_allclose(v[lone], child[2][lone], atol=1e-15)
        box = node.bounds(threshold)
        if (v > threshold).any():
            assert box.contains(p[v > threshold]).all()


def test_sdf_blend_scene_format_round_trip_and_errors():
    kids = [{"type": "sphere", "radius": 1.0}, {"type": "sphere", "center": [1, 0, 0], "radius": 0.7}]
    for d in ({"type": "polynomial_blend", "radius": 0.25, "n": 2, "a": 1.0, "b": 2.0, "mode": "union",
               "children": kids},
              {"type": "pnorm_blend", "radius": 0.25, "exponent": 3.0, "mode": "difference",
               "children": kids}):
        node = build_node(json.loads(json.dumps(d)), "root")
        again = build_node(node.to_dict(), "root")
        p = np.random.default_rng(0).uniform(-2, 2, (2000, 3))
        node, again = bind(node, 0.0), bind(again, 0.0)
        np.testing.assert_array_equal(node.values(p), again.values(p))
        assert node.to_dict()["radius"] == 0.25
    poly, pn = {"type": "polynomial_blend", "children": kids}, {"type": "pnorm_blend", "children": kids}
    assert "root.n: must be an integer" in model_error({**poly, "n": 1.5})
    assert "root.a: must be >= 0" in model_error({**poly, "a": -1})
    assert "root.b: must keep a + b >= 0" in model_error({**poly, "b": -2})
    assert "root.radius: must be > 0" in model_error({**pn, "radius": 0})
    assert "root.exponent: must be >= 1" in model_error({**pn, "exponent": 0.5})
    assert "root.mode: must be one of" in model_error({**pn, "mode": "xor"})
    assert "root.children: a difference needs at least 2" in model_error(
        {"type": "pnorm_blend", "mode": "difference", "children": kids[:1]})
    with pytest.raises(ValueError, match="integer"):
        PolynomialBlend([Sphere()], n=-1)
    with pytest.raises(ValueError, match="exponent"):
        PNormBlend([Sphere()], exponent=0.9)
    assert isinstance(polynomial_blend(Sphere(), Sphere()), PolynomialBlend)
    assert isinstance(pnorm_blend([Sphere(), Sphere()], mode="intersection"), PNormBlend)


def test_two_models_over_one_sdf_blend_stay_consistent_with_their_thresholds(rng):
    """Each model's bound copy reads its own threshold (the window cap follows it)."""
    kids = [Ball((-0.6, 0, 0), 1.0, kernel="wyvill"), Ball((0.6, 0, 0), 1.0, kernel="wyvill")]
    p = rng.uniform(-2, 2, (5000, 3))
    node = PNormBlend(kids, 0.2)
    fresh = {t: bind(PNormBlend([Ball((-0.6, 0, 0), 1.0, kernel="wyvill"),
                                 Ball((0.6, 0, 0), 1.0, kernel="wyvill")], 0.2), t) for t in (0.3, 0.6)}
    ref = {t: n.values(p) for t, n in fresh.items()}
    models = {t: Model(node, t) for t in (0.3, 0.6)}
    for t in (0.3, 0.6, 0.3):
        np.testing.assert_array_equal(models[t].values(p), ref[t])
    assert not np.array_equal(ref[0.3], ref[0.6])
