"""Inner nodes are local: far from the blend zone every blend/CSG node gives the hard result.

Kernel densities are 0 outside their support. A node over them must be 0
where every child is, give the hard (unblended) result wherever a child is
absent, and its ``support``, ``bounds`` and ``interval`` must hold every
point where it is non-zero. The samples crowd the places where a violation
would show: just inside and outside the children's support spheres and the
node's support box, and the seam where the children's surfaces meet.
"""

import numpy as np
import pytest
from helpers_fields import SphereSDF, assert_gradient_matches, assert_interval_conservative, smooth_points

from implicit_addon.field.model import Model
from implicit_addon.nodes.balls import Ball, Balls
from implicit_addon.nodes.blends import Max, Ricci, Sum, SuperElliptic
from implicit_addon.nodes.branch import Branch
from implicit_addon.nodes.csg import (
    Difference,
    Intersection,
    Offset,
    RDifference,
    RIntersection,
    RUnion,
    Shell,
    SmoothDifference,
    SmoothIntersection,
    SmoothUnion,
    Union,
)
from implicit_addon.nodes.morph import Morph
from implicit_addon.nodes.sdf_blends import PNormBlend, PolynomialBlend
from implicit_addon.nodes.skeletons import Segment
from implicit_addon.nodes.warps import Bend, FreeFormDeformation, Taper, Transform, Twist

K = 0.2  # blend radius


def pair_balls():
    # b's peak (stiffness 3) exceeds 2T: the subtracted child of a difference is stronger than 2T.
    return Ball([0, 0, 0], 1.0, kernel="blender"), Ball([1.2, 0.1, 0], 0.9, 3.0, kernel="wyvill")


def pair_skeletal():
    return (Balls([[0, 0, 0], [0.5, 0.3, 0]], [0.8, 0.6], [1.0, 1.2], kernel="gaussian"),
            Segment([0.6, -0.8, 0], [1.6, 0.4, 0.2], 0.5, weight=1.5, kernel="cubic"))


PAIRS = {"balls": pair_balls, "skeletal": pair_skeletal}

UNION_LIKE = [Union, SmoothUnion, RUnion]
INTERSECTION_LIKE = [Intersection, SmoothIntersection, RIntersection]
DIFFERENCE_LIKE = [Difference, SmoothDifference, RDifference]


def csg(cls, a, b):
    return cls([a, b], K) if cls.smooth else cls([a, b])


# Each case: (id, builder (a, b) -> node, hard(fa, fb, T, a, b, p) on points where a child is absent).
def _union_hard(fa, fb, T, *_):
    return np.maximum(fa, fb)


def _inter_hard(fa, fb, T, *_):
    return np.minimum(fa, fb)


def _diff_hard(fa, fb, T, *_):
    return np.minimum(fa, np.maximum(2 * T - fb, 0.0))


def _super_elliptic_hard(fa, fb, T, a, b, p, r=0.3, t=2.0):
    """Rockwood's blend in density form: ``T (u_a^t + u_b^t)^(1/t)``, ``u_i = [1 - P_i / r]_+``,
    ``P_i = (T - F_i) / |grad F_i|`` (an absent child has ``u = 0``)."""
    u = []
    for child, f in ((a, fa), (b, fb)):
        g = np.linalg.norm(child.gradients(p), axis=1)
        with np.errstate(divide="ignore"):
            P = np.where(g > 1e-12, (T - f) / np.where(g > 0, g, 1.0), np.inf)
        u.append(np.maximum(1.0 - P / r, 0.0))
    return T * (u[0] ** t + u[1] ** t) ** (1.0 / t)


BINARY = (
    [(c.type_name, lambda a, b, c=c: csg(c, a, b), _union_hard) for c in UNION_LIKE]
    + [(c.type_name, lambda a, b, c=c: csg(c, a, b), _inter_hard) for c in INTERSECTION_LIKE]
    + [(c.type_name, lambda a, b, c=c: csg(c, a, b), _diff_hard) for c in DIFFERENCE_LIKE]
    + [
        ("sum", lambda a, b: Sum([a, b]), lambda fa, fb, *_: fa + fb),
        ("max", lambda a, b: Max([a, b]), _union_hard),
        ("ricci_union", lambda a, b: Ricci([a, b], 3.0), _union_hard),
        ("ricci_intersection", lambda a, b: Ricci([a, b], 3.0, "intersection"), _inter_hard),
        ("super_elliptic", lambda a, b: SuperElliptic([a, b], 0.3, 2.0), _super_elliptic_hard),
        ("morph", lambda a, b: Morph(a, b, 0.3, "cosine"),
         lambda fa, fb, *_: np.cos(0.15 * np.pi) ** 2 * fa + np.sin(0.15 * np.pi) ** 2 * fb),
        ("branch", lambda a, b: Branch([a, b]), _union_hard),
    ]
    + [(f"{cls.type_name}_{mode}", lambda a, b, cls=cls, mode=mode: cls([a, b], K, mode=mode), hard)
       for cls in (PolynomialBlend, PNormBlend)
       for mode, hard in (("union", _union_hard), ("intersection", _inter_hard), ("difference", _diff_hard))]
)


def displaced_lattice():
    g = np.linspace(-1.0, 1.0, 3)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1)
    pts[1, 1, 2] += [0.3, 0.2, 0.4]
    pts[2, 1, 1] += [0.3, -0.2, 0.0]
    return pts


# Unary nodes over the pair's sum: 0 wherever the sum is.
UNARY = [
    ("offset_grow", lambda s: Offset(s, 0.15)),
    ("offset_shrink", lambda s: Offset(s, -0.2)),
    ("shell", lambda s: Shell(s, 0.2)),
    ("twist", lambda s: Twist(s, 1.0, "x")),
    ("twist_normalized", lambda s: Twist(s, 1.0, "x", normalize=True)),
    ("taper", lambda s: Taper(s, 0.3, "x")),
    ("bend", lambda s: Bend(s, 0.4, "x", "y")),
    ("ffd", lambda s: FreeFormDeformation(s, (-1, -1, -1), (1, 1, 1), points=displaced_lattice())),
    ("taper_normalized", lambda s: Taper(s, 0.3, "x", normalize=True)),
    ("bend_normalized", lambda s: Bend(s, 0.4, "x", "y", normalize=True)),
    ("transform_normalized", lambda s: Transform(s, np.diag([1.6, 1.0, 0.7, 1.0]), normalize=True)),
    ("smooth_union_of_sums", lambda s: SmoothUnion([s, Ball([0.4, 0.9, 0], 0.7)], K)),
]


def shell_points(rng, center, radius, n, spread):
    """Points at distance ``radius +- spread`` from ``center`` (around a support sphere)."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return center + d * (radius + rng.uniform(-spread, spread, (n, 1)))


def box_face_points(rng, box, n, spread):
    """Points within ``spread`` of the faces of ``box`` (both sides)."""
    p = rng.uniform(box.lo - spread, box.hi + spread, (n, 3))
    axis = rng.integers(0, 3, n)
    side = rng.integers(0, 2, n)
    face = np.where(side == 1, box.hi[axis], box.lo[axis])
    p[np.arange(n), axis] = face + rng.uniform(-spread, spread, n)
    return p


def samples(rng, model, extent=4.0):
    """Uniform points, plus dense ones near each leaf's support and the node's support box and seam."""
    pts = [rng.uniform(-extent, extent, (20000, 3))]
    for leaf in model.root.leaves():
        box = leaf.support()
        if box is None:
            continue
        c, h = 0.5 * (box.lo + box.hi), 0.5 * (box.hi - box.lo)
        pts.append(shell_points(rng, c, float(h.min()), 6000, 0.05))
        pts.append(box_face_points(rng, box, 4000, 0.03))
    sup = model.root.support()
    if sup is not None:
        pts.append(box_face_points(rng, sup, 8000, 0.03))
    # Near the seam: where the children's fields are close to each other and to T.
    p = rng.uniform(-2.5, 2.5, (60000, 3))
    kids = model.root.leaves()
    vals = np.stack([leaf.values(p) for leaf in kids])
    near = np.all(np.abs(vals - model.threshold) < 3 * K, axis=0) | (np.ptp(vals, axis=0) < K)
    pts.append(p[near & np.any(vals > 0, axis=0)])
    return np.vstack(pts)


def assert_local(model, rng, levels):
    """support() and bounds(level) hold every sampled point where the field is non-zero / > level."""
    p = samples(rng, model)
    v = model.values(p)
    assert np.all(np.isfinite(v))
    sup = model.root.support()
    assert sup is not None, "a node over compact densities must have a support"
    nonzero = v != 0
    assert nonzero.sum() > 1000
    outside = nonzero & ~sup.contains(p)
    assert not outside.any(), (p[outside][:3], v[outside][:3])
    for level in levels:
        box = model.root.bounds(level)
        assert box is not None
        inside = v > level
        assert not (inside & ~box.contains(p)).any(), level
    return p, v


RNG_SEED = 20  # the seed of the shared ``rng`` fixture (tests/conftest.py)


@pytest.mark.parametrize("T", [0.5, 0.3])
@pytest.mark.parametrize("pair", sorted(PAIRS))
@pytest.mark.parametrize("case", BINARY, ids=[c[0] for c in BINARY])
def test_binary_far_field_is_the_hard_result(case, pair, T, rng):
    name, build, hard = case
    a, b = PAIRS[pair]()
    model = Model(build(a, b), T)
    ka, kb = model.root.children
    p, v = assert_local(model, rng, [T, 0.6 * T, 0.1 * T, 1e-3])
    fa, fb = ka.values(p), kb.values(p)
    both_absent = (fa == 0) & (fb == 0)
    one_absent = (fa == 0) ^ (fb == 0)
    assert both_absent.sum() > 1000 and one_absent.sum() > 1000
    np.testing.assert_array_equal(v[both_absent], 0.0)
    q = one_absent
    np.testing.assert_allclose(v[q], hard(fa[q], fb[q], T, ka, kb, p[q]), rtol=0, atol=1e-12)
    # A ball 6 units away, summed with the node, keeps its own field exactly (the report's case).
    other = Ball([6.0, 0, 0], 1.0, kernel="blender")
    both = Model(Sum([build(*PAIRS[pair]()), other]), T)
    probe = np.array([[6.0, 0, 0], [6.5, 0, 0], [6.9, 0.2, 0], [26.0, 0, 0], [6.0, 20.0, 0]])
    np.testing.assert_allclose(both.values(probe), Model(other, T).values(probe), rtol=0, atol=1e-12)


@pytest.mark.parametrize("case", BINARY, ids=[c[0] for c in BINARY])
def test_binary_intervals_near_the_blend_zone(case, rng):
    _, build, _ = case
    a, b = pair_balls()
    node = Model(build(a, b), 0.5).root
    assert_interval_conservative(node, rng, lo_range=(-1.6, 2.0), n_boxes=80, max_size=0.6)
    # Boxes far from both children are proved empty (F = 0 on them).
    lo = np.array([[3.0, 3.0, 3.0], [-4.0, 0.0, 0.0]])
    fmin, fmax = node.interval(lo, lo + 0.5)
    np.testing.assert_array_equal(fmin, 0.0)
    np.testing.assert_array_equal(fmax, 0.0)


@pytest.mark.parametrize("T", [0.5, 0.3])
@pytest.mark.parametrize("case", UNARY, ids=[c[0] for c in UNARY])
def test_unary_far_field_is_zero(case, T, rng):
    _, build = case
    a, b = pair_balls()
    model = Model(build(Sum([a, b])), T)
    p, v = assert_local(model, rng, [T, 0.5 * T, 0.05 * T])
    s = Model(Sum(pair_balls()), T)
    absent = s.values(p) == 0
    if isinstance(model.root, (Twist, Bend, Taper, Transform, FreeFormDeformation)):
        absent = s.values(model.root.warp_points(p)) == 0
    if isinstance(model.root, SmoothUnion):
        absent &= Model(Ball([0.4, 0.9, 0], 0.7), T).values(p) == 0
    assert absent.sum() > 1000
    np.testing.assert_array_equal(v[absent], 0.0)
    assert_interval_conservative(model.root, rng, lo_range=(-1.6, 2.0), n_boxes=60, max_size=0.6)


@pytest.mark.parametrize("cls", [SmoothUnion, SmoothIntersection, SmoothDifference])
def test_smooth_csg_of_densities_is_quilez_where_both_are_present(cls, rng):
    """Where both children exceed T - 5k/4 the node is exactly T + smax/smin(phi_a, +-phi_b) (Quilez)."""
    T = 0.5
    a, b = Ball([0, 0, 0], 1.0, 1.5, kernel="blender"), Ball([0.7, 0.1, 0], 0.9, 2.0, kernel="wyvill")
    model = Model(cls([a, b], K), T)
    ka, kb = model.root.children
    p = rng.uniform(-1.0, 1.6, (100000, 3))
    fa, fb = ka.values(p), kb.values(p)
    keep = (fa >= T - 1.25 * K) & (fb >= T - 1.25 * K)
    assert keep.sum() > 2000
    x, y = fa[keep] - T, fb[keep] - T
    if cls is SmoothDifference:
        y = np.maximum(-y, -T)
    h = np.maximum(K - np.abs(x - y), 0.0) / K
    expect = np.maximum(x, y) + K * h * h / 4 if cls is SmoothUnion else np.minimum(x, y) - K * h * h / 4
    assert np.count_nonzero(h) > 200  # the blend zone itself is in the sample
    np.testing.assert_allclose(model.values(p[keep]), T + expect, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cls", [SmoothUnion, SmoothIntersection, SmoothDifference, RUnion, RIntersection,
                                 RDifference])
def test_signed_distance_children_keep_the_plain_formula(cls, rng):
    """Signed-distance children are never absent: no presence window, the textbook operator."""
    from implicit_addon.nodes.csg import op_r_intersection, op_r_union, op_smooth_max, op_smooth_min

    T = 0.0
    a, b = SphereSDF((0, 0, 0), 1.0), SphereSDF((1.2, 0, 0), 0.8)
    model = Model(csg(cls, a, b), T)
    ka, kb = model.root.children
    p = rng.uniform(-3, 3, (20000, 3))
    x, y = ka.values(p) - T, kb.values(p) - T
    if cls.kind == "difference":
        y = -y
    op = {SmoothUnion: op_smooth_max, SmoothIntersection: op_smooth_min, SmoothDifference: op_smooth_min,
          RUnion: op_r_union, RIntersection: op_r_intersection, RDifference: op_r_intersection}[cls]
    np.testing.assert_allclose(model.values(p), T + op(x, y, K)[0], rtol=0, atol=1e-12)
    if cls.smooth:  # far from the seam (|a - b| >= k) the hard result, exactly
        far = np.abs(x - y) >= K
        hard = np.maximum(x, y) if cls is SmoothUnion else np.minimum(x, y)
        assert far.sum() > 1000
        np.testing.assert_array_equal(model.values(p)[far], T + hard[far])


@pytest.mark.parametrize("case", [c for c in BINARY if c[0] != "super_elliptic"] + UNARY,
                         ids=[c[0] for c in BINARY if c[0] != "super_elliptic"] + [c[0] for c in UNARY])
def test_gradients_through_the_presence_windows(case, rng):
    """Analytic gradients agree with central differences, also where the windows open (0 < F < L)."""
    build = case[1]
    a, b = pair_balls()
    node = Model(build(a, b) if len(case) == 3 else build(Sum([a, b])), 0.5).root
    box = node.support()
    p = rng.uniform(box.lo, box.hi, (40000, 3))
    p = p[node.values(p) != 0][:4000]
    ok = smooth_points(node, p)
    assert len(ok) > 300
    assert_gradient_matches(node, ok, rtol=1e-5, atol=1e-6)
