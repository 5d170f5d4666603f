"""Convolution surfaces: closed forms against quadrature, superposition, profiles.

References computed here independently of the implementation: composite
Gauss-Legendre quadrature of the kernel (from :mod:`implicit_addon.field.kernels`)
along the segment / over the triangle, clipped to the support ball by
solving the quadratic in the test; the closed-form line/plane profiles of
``(1 - s^2)^3`` (``(1 - sigma^2)^(7/2)`` and ``(1 - z^2)^4``, derived by hand).
"""

import math

import numpy as np
import pytest
from helpers_fields import T
from helpers_fields import bound_tree as bound

from implicit_addon.field.kernels import KERNELS, CauchyKernel, make_kernel
from implicit_addon.nodes import convolution as C
from implicit_addon.nodes import skeletons as S

RNG = np.random.default_rng(7)
KS = ("blender", "wyvill", "cauchy")
SC = CauchyKernel.support




def line_norm(name):
    """Integral of k along a full line through the center, by hand."""
    return {
        "blender": 32.0 / 35.0,
        "wyvill": 2.0 * (1 - 22 / 27 + 17 / 45 - 4 / 63),
        "cauchy": SC / (1 + SC**2) + math.atan(SC),
    }[name]


def plane_norm(name):
    return {
        "blender": math.pi / 4,
        "wyvill": 2 * math.pi * (1 / 2 - 22 / 36 + 17 / 54 - 4 / 72),
        "cauchy": math.pi * (1 - 1 / (1 + SC**2)),
    }[name]


@pytest.mark.parametrize("name", KS)
def test_normalization_constants(name):
    prof = C.profile(make_kernel(name))
    assert math.isclose(prof.line_norm, line_norm(name), rel_tol=1e-13)
    assert math.isclose(prof.plane_norm, plane_norm(name), rel_tol=1e-13)


def quad_segment(k, p, a, b, la, lb, R, panels=64, nodes=16):
    """Composite Gauss-Legendre of lambda(t) k(|p - x(t)| / R) |b - a| dt on the clipped interval."""
    e = b - a
    L = np.linalg.norm(e)
    x = p - a
    # |x - t e|^2 = (S R)^2  ->  L^2 t^2 - 2 (x.e) t + |x|^2 - (S R)^2 = 0
    A, B, Cc = L * L, -2 * x @ e, x @ x - (k.support * R) ** 2
    disc = B * B - 4 * A * Cc
    if disc <= 0:
        return 0.0
    t0 = max(0.0, (-B - math.sqrt(disc)) / (2 * A))
    t1 = min(1.0, (-B + math.sqrt(disc)) / (2 * A))
    if t1 <= t0:
        return 0.0
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    edges = np.linspace(t0, t1, panels + 1)
    mid = 0.5 * (edges[1:] + edges[:-1])[:, None]
    half = 0.5 * (edges[1:] - edges[:-1])[:, None]
    t = (mid + half * xg).ravel()
    w = (half * wg).ravel()
    d = np.linalg.norm(x - t[:, None] * e, axis=1)
    return float(np.sum(w * (la + t * (lb - la)) * k.value(np.minimum(d / R, k.support * (1 - 1e-15))) * L))


@pytest.mark.parametrize("name", KS)
def test_segment_closed_form_matches_quadrature(name):
    k = make_kernel(name)
    a, b = np.array([0.1, -0.3, 0.2]), np.array([1.7, 0.4, -0.5])
    r0, r1, w = 0.6, 0.35, 1.7
    seg = bound(S.Segment(a, b, radius=[r0, r1], weight=w, surface="convolution", kernel=name))
    R = max(r0, r1)
    supp = k.support * R
    pts = np.concatenate([
        a + RNG.uniform(-0.2, 1.2, (40, 1)) * (b - a) + RNG.normal(size=(40, 3)) * 0.4 * supp,
        RNG.uniform(seg.support().lo, seg.support().hi, (20, 3)),
    ])
    got = seg.values(pts)
    ref = np.array([quad_segment(k, p, a, b, r0 / R, r1 / R, R) for p in pts]) * w / (R * line_norm(name))
    assert np.count_nonzero(ref) > 30
    assert np.allclose(got, ref, rtol=1e-10, atol=1e-14)


def test_long_blender_segment_has_closed_form_profile():
    # int_{-a}^{a} (a^2 - tau^2)^3 dtau = 32/35 a^7 with a^2 = 1 - sigma^2, so F = w (1 - sigma^2)^(7/2).
    w, R = 1.5, 0.4
    seg = bound(S.Segment([-1, 0, 0], [1, 0, 0], radius=R, weight=w, surface="convolution"))
    sig = np.linspace(0, 0.99, 50)
    phi = RNG.uniform(0, 2 * np.pi, 50)
    x = RNG.uniform(-1 + R, 1 - R, 50)
    p = np.stack([x, R * sig * np.cos(phi), R * sig * np.sin(phi)], axis=1)
    assert np.allclose(seg.values(p), w * (1 - sig**2) ** 3.5, rtol=1e-12, atol=1e-15)
    s_star = math.sqrt(1 - (T / w) ** (2 / 7))  # the convolution surface's radius
    assert seg.classify([[0, 0.99 * s_star * R, 0]])[0] == 1
    assert seg.classify([[0, 1.01 * s_star * R, 0]])[0] == -1


def test_large_blender_triangle_has_closed_form_profile():
    # iint_disc (a^2 - r^2)^3 dA = pi a^8 / 4 with a^2 = 1 - z^2: F = w (1 - z^2)^4 over the interior.
    w, R = 1.2, 0.3
    tri = bound(S.Triangle([[-2, -2, 0], [3, -2, 0], [-2, 3, 0]], radius=R, weight=w, surface="convolution"))
    z = np.linspace(-0.99, 0.99, 41)
    p = np.stack([RNG.uniform(-1, 0, 41), RNG.uniform(-1, 0, 41), z * R], axis=1)
    assert np.allclose(tri.values(p), w * (1 - z**2) ** 4, rtol=1e-12, atol=1e-15)


def test_long_cauchy_segment_profile():
    # Untruncated: int R^4 / (tau^2 + q^2)^2 = pi R^4 / (2 q^3); the 1e-4 cut-off changes it by < 1e-3.
    R = 0.2
    seg = bound(S.Segment([-10, 0, 0], [10, 0, 0], radius=R, surface="convolution", kernel="cauchy"))
    sig = np.linspace(0, 3, 31)
    got = seg.values(np.stack([np.zeros_like(sig), sig * R, np.zeros_like(sig)], axis=1))
    expect = (math.pi / 2) * (1 + sig**2) ** -1.5 / line_norm("cauchy")
    assert np.allclose(got, expect, rtol=0, atol=1e-3)


def test_varying_radius_is_a_linear_density():
    # On the axis, with the support inside the segment: F = w lambda(t) = w r(t) / max(r).
    r0, r1, w = 0.3, 0.15, 1.0
    seg = bound(S.Segment([0, 0, 0], [4, 0, 0], radius=[r0, r1], weight=w, surface="convolution"))
    x = np.linspace(0.5, 3.5, 13)
    got = seg.values(np.stack([x, 0 * x, 0 * x], axis=1))
    assert np.allclose(got, w * (r0 + x / 4 * (r1 - r0)) / r0, rtol=1e-12)


def relative_close(f_whole, f_parts, rel=1e-9):
    scale = np.maximum(np.abs(f_whole), 1e-300)
    bad = np.abs(f_whole - f_parts) > rel * scale + 1e-300
    return not bad.any(), np.max(np.abs(f_whole - f_parts) / scale)


@pytest.mark.parametrize("name", KS)
def test_segment_superposition(name):
    a, b = np.array([-0.4, 0.2, 0.1]), np.array([1.3, -0.5, 0.9])
    r0, r1 = 0.5, 0.25
    tx = np.eye(4)
    tx[:3, :3] = [[1, 0.2, 0], [0, 0.8, 0.1], [0.3, 0, 1.2]]
    whole = bound(S.Segment(a, b, radius=[r0, r1], surface="convolution", kernel=name, transform=tx))
    supp = whole._profile.support * r0
    local = a + RNG.uniform(-0.3, 1.3, (3000, 1)) * (b - a) + RNG.normal(size=(3000, 3)) * 0.5 * supp
    p = local @ tx[:3, :3].T
    fw, gw = whole.evaluate(p)
    # Segments keep 1e-9 relative down to 1e-12 of the peak (no cancellation in the
    # clipped Gauss-Legendre / atan forms).
    inside = fw > 1e-12 * np.abs(fw).max()
    assert inside.sum() > 1500
    for cuts in ([0.5], [0.1], [0.37], [0.93], [0.2, 0.55, 0.8], list(np.linspace(0.05, 0.95, 19))):
        t = np.array([0.0, *cuts, 1.0])
        pts = a + t[:, None] * (b - a)
        radii = r0 + t * (r1 - r0)
        parts = bound(S.Polyline(pts, radius=radii, surface="convolution", kernel=name, transform=tx))
        fp, gp = parts.evaluate(p)
        ok, err = relative_close(fw[inside], fp[inside])
        assert ok, f"cuts {cuts}: relative error {err}"
        assert np.allclose(fp, fw, rtol=1e-9, atol=1e-15)
        assert np.allclose(gp, gw, rtol=1e-8, atol=1e-12)
    # ...and so is a sum of separate segment nodes sharing the kernel width (same radius).
    one = bound(S.Segment(a, b, radius=r0, surface="convolution", kernel=name, transform=tx))
    c = a + 0.3 * (b - a)
    s1 = bound(S.Segment(a, c, radius=r0, surface="convolution", kernel=name, transform=tx))
    s2 = bound(S.Segment(c, b, radius=r0, surface="convolution", kernel=name, transform=tx))
    f1 = one.values(p)
    ok, err = relative_close(f1[f1 > 1e-12], (s1.values(p) + s2.values(p))[f1 > 1e-12])
    assert ok, err


@pytest.mark.parametrize("name", KS)
def test_triangle_superposition(name):
    v = np.array([[0.0, 0.0, 0.0], [1.5, 0.2, 0.3], [0.3, 1.2, -0.2]])
    R = 0.4
    whole = bound(S.Triangle(v, radius=R, surface="convolution", kernel=name))
    supp = whole._profile.support * R
    p = RNG.dirichlet([1, 1, 1], 3000) @ v + RNG.normal(size=(3000, 3)) * 0.4 * supp
    fw, gw = whole.evaluate(p)
    # The fan decomposition sums signed pieces: its absolute error is ~1e-17 of the peak,
    # so the 1e-9 relative check holds wherever F >= 1e-6 of the peak (every surface of
    # interest), and below that the fields agree to 1e-15 of the peak.
    peak = fw.max()
    inside = fw > 1e-6 * peak
    assert inside.sum() > 1500
    for t in (0.5, 0.3, 0.85):
        m = v[1] + t * (v[2] - v[1])
        two = bound(S.TriangleMesh([v[0], v[1], v[2], m], [[0, 1, 3], [0, 3, 2]], radius=R,
                                   surface="convolution", kernel=name))
        fp, gp = two.evaluate(p)
        ok, err = relative_close(fw[inside], fp[inside])
        assert ok, f"split at {t}: relative error {err}"
        assert np.abs(fp - fw).max() <= 1e-14 * peak
        assert np.allclose(gp, gw, rtol=1e-8, atol=1e-12)
    c = 0.5 * v[0] + 0.3 * v[1] + 0.2 * v[2]  # an interior point of the plane
    three = bound(S.TriangleMesh([*v, c], [[0, 1, 3], [1, 2, 3], [2, 0, 3]], radius=R, surface="convolution",
                                 kernel=name))
    ok, err = relative_close(fw[inside], three.values(p)[inside])
    assert ok, err
    assert np.abs(three.values(p) - fw).max() <= 1e-14 * peak


def quad_triangle(k, p, v, R, n=48, lam=(1.0, 1.0, 1.0)):
    """Duffy-collapsed tensor Gauss-Legendre of ``lambda k`` over a triangle (smooth integrands).

    ``lam`` is the density at the three vertices (linear in between).
    """
    xg, wg = np.polynomial.legendre.leggauss(n)
    u = 0.5 * (xg + 1)
    wu = 0.5 * wg
    U, W = np.meshgrid(u, u, indexing="ij")
    WW = np.outer(wu, wu)
    s, t = U, W * (1 - U)  # (s, t) in the unit triangle, Jacobian (1 - U)
    y = v[0] + s[..., None] * (v[1] - v[0]) + t[..., None] * (v[2] - v[0])
    area2 = np.linalg.norm(np.cross(v[1] - v[0], v[2] - v[0]))
    d = np.linalg.norm(y - p, axis=-1)
    dens = lam[0] + s * (lam[1] - lam[0]) + t * (lam[2] - lam[0])
    return float(np.sum(WW * (1 - U) * dens * k.value(d / R)) * area2)


@pytest.mark.parametrize("name", KS)
def test_triangle_closed_form_matches_quadrature(name):
    k = make_kernel(name)
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 0.2], [0.2, 0.9, -0.1]])
    R = 1.2 if name != "cauchy" else 0.3  # supports (S R) reach every vertex: smooth integrand
    tri = bound(S.Triangle(v, radius=R, surface="convolution", kernel=name))
    c = v.mean(axis=0)
    pts = c + RNG.normal(size=(30, 3)) * 0.3
    far = np.linalg.norm(pts[:, None, :] - v[None], axis=2).max(axis=1)
    pts = pts[far < 0.95 * k.support * R]
    assert len(pts) > 15
    ref = np.array([quad_triangle(k, p, v, R) for p in pts]) / (R * R * plane_norm(name))
    assert np.allclose(tri.values(pts), ref, rtol=1e-10, atol=1e-14)


def test_clipped_triangle_matches_fine_quadrature():
    # Support disc cutting the triangle: the blender kernel vanishes to third order on the
    # support sphere, so a fine composite rule converges well.
    k = make_kernel("blender")
    v = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    R = 0.7
    tri = bound(S.Triangle(v, radius=R, surface="convolution"))
    sub = [v]
    for _ in range(4):
        nxt = []
        for a, b, c in sub:
            ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
            nxt += [np.array(x) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        sub = nxt
    pts = np.array([[0.3, 0.4, 0.2], [1.0, 0.9, -0.3], [-0.2, 1.2, 0.1], [1.9, 0.05, 0.4]])
    ref = np.array([sum(quad_triangle(k, p, t, R, n=12) for t in sub) for p in pts])
    ref /= R * R * plane_norm("blender")
    assert np.allclose(tri.values(pts), ref, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("name", KS)
def test_gradient_includes_truncation_terms(name):
    # The support ball clips both ends of a long segment and the edges of a large triangle.
    k = make_kernel(name)
    R = 0.1
    supp = k.support * R
    seg = bound(S.Segment([-4 * supp, 0, 0], [4 * supp, 0, 0], radius=[R, 0.6 * R], surface="convolution",
                          kernel=name))
    tri = bound(S.Triangle([[-4 * supp, -4 * supp, 0], [4 * supp, -4 * supp, 0], [0, 4 * supp, 0]], radius=R,
                           surface="convolution", kernel=name))
    sig = RNG.uniform(0.05, 0.9, 40)
    p = np.stack([RNG.uniform(-supp, supp, 40), sig * supp, RNG.uniform(-0.3, 0.3, 40) * sig * supp], axis=1)
    for prim, pts in ((seg, p), (tri, p[:, [0, 2, 1]] * [1, 1, 1])):
        v, g = prim.evaluate(pts)
        h = 1e-6 * supp
        fd = np.zeros_like(pts)
        for ax in range(3):
            e = np.zeros(3)
            e[ax] = h
            fd[:, ax] = (prim.values(pts + e) - prim.values(pts - e)) / (2 * h)
        assert np.allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(g).max())


@pytest.mark.parametrize("name", sorted(set(KERNELS) - set(C.CONVOLUTION_KERNELS)))
def test_kernels_without_closed_form_are_refused(name):
    with pytest.raises(ValueError, match="closed-form integral"):
        S.Segment([0, 0, 0], [1, 0, 0], surface="convolution", kernel=name)
    with pytest.raises(ValueError, match="closed-form integral"):
        C.profile(make_kernel(name))


def test_joint_of_a_straight_polyline_is_invisible():
    # Convolution: two collinear pieces give exactly the single segment (no bulge at the
    # joint), whereas summing two *distance* segments doubles the field around the joint.
    R = 0.3
    pts = [[-2, 0, 0], [0, 0, 0], [2, 0, 0]]
    joint = bound(S.Polyline(pts, radius=R, surface="convolution"))
    one = bound(S.Segment([-2, 0, 0], [2, 0, 0], radius=R, surface="convolution"))
    q = RNG.uniform(-1, 1, (500, 3)) * [2, R, R]
    assert np.allclose(joint.values(q), one.values(q), rtol=1e-12, atol=1e-15)
    d1 = bound(S.Segment([-2, 0, 0], [0, 0, 0], radius=R))
    d2 = bound(S.Segment([0, 0, 0], [2, 0, 0], radius=R))
    dist = bound(S.Segment([-2, 0, 0], [2, 0, 0], radius=R))
    at_joint = np.array([[0.0, 0.5 * R, 0.0]])
    assert np.isclose(d1.values(at_joint) + d2.values(at_joint), 2 * dist.values(at_joint))


@pytest.mark.parametrize("name", KS)
def test_shared_width_makes_separate_primitives_superpose(name):
    # Two segment nodes with different radii but one kernel width equal the single
    # tapered segment with that width: seamless joints across primitives.
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0.4, 0]), np.array([1.8, 1.2, 0.3])
    kw = dict(surface="convolution", kernel=name, width=0.5)
    whole = bound(S.Polyline([a, b, c], radius=[0.5, 0.35, 0.2], **kw))
    s1 = bound(S.Segment(a, b, radius=[0.5, 0.35], **kw))
    s2 = bound(S.Segment(b, c, radius=[0.35, 0.2], **kw))
    t = RNG.uniform(0, 1, (3000, 1))
    p = np.where(t < 0.5, a + 2 * t * (b - a), b + (2 * t - 1) * (c - b)) + RNG.normal(size=(3000, 3)) * 0.3
    fw = whole.values(p)
    live = fw > 1e-12
    assert live.sum() > 500
    ok, err = relative_close(fw[live], (s1.values(p) + s2.values(p))[live])
    assert ok, err
    # The width is the kernel's: a long segment of radius r and width W reads w r / W on its axis.
    seg = bound(S.Segment([-5, 0, 0], [5, 0, 0], radius=0.3, **kw))
    assert math.isclose(seg.values([[0.0, 0, 0]])[0], 0.3 / 0.5, rel_tol=1e-12)
    tri = bound(S.Triangle([[-20, -20, 0], [20, -20, 0], [0, 20, 0]], radius=0.3, **kw))
    assert math.isclose(tri.values([[0.0, -1, 0]])[0], 0.3 / 0.5, rel_tol=1e-12)


def test_width_is_for_convolution_only():
    with pytest.raises(ValueError, match="convolution"):
        S.Segment([0, 0, 0], [1, 0, 0], width=0.3)
    from implicit_addon.errors import ModelError
    from implicit_addon.scene.registry import build_node

    with pytest.raises(ModelError, match=r"^root\.width: applies to surface 'convolution' only"):
        build_node({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "width": 1}, "root")
    with pytest.raises(ModelError, match=r"^root\.width: must be > 0"):
        build_node({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "width": 0,
                    "surface": "convolution"}, "root")


@pytest.mark.parametrize("name", KS)
def test_triangle_with_vertex_radii_is_a_linear_area_density(name):
    k = make_kernel(name)
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 0.2], [0.2, 0.9, -0.1]])
    radii = np.array([1.2, 0.6, 0.9]) if name != "cauchy" else np.array([0.3, 0.15, 0.22])
    W = radii.max()
    tri = bound(S.Triangle(v, radius=radii, surface="convolution", kernel=name, weight=1.3))
    pts = v.mean(axis=0) + RNG.normal(size=(30, 3)) * 0.3
    far = np.linalg.norm(pts[:, None, :] - v[None], axis=2).max(axis=1)
    pts = pts[far < 0.95 * k.support * W]
    assert len(pts) > 15
    ref = np.array([quad_triangle(k, p, v, W, lam=radii / W) for p in pts]) * 1.3 / (W * W * plane_norm(name))
    assert np.allclose(tri.values(pts), ref, rtol=1e-10, atol=1e-14)
    # Superposition with interpolated radii: split at an edge point and at an interior point.
    fw = tri.values(pts)
    m = 0.4 * v[1] + 0.6 * v[2]
    rm = 0.4 * radii[1] + 0.6 * radii[2]
    two = bound(S.TriangleMesh([*v, m], [[0, 1, 3], [0, 3, 2]], radius=[*radii, rm], surface="convolution",
                               kernel=name, weight=1.3))
    assert np.allclose(two.values(pts), fw, rtol=1e-9, atol=1e-15)
    b = np.array([0.2, 0.5, 0.3])
    three = bound(S.TriangleMesh([*v, b @ v], [[0, 1, 3], [1, 2, 3], [2, 0, 3]], radius=[*radii, b @ radii],
                                 surface="convolution", kernel=name, weight=1.3))
    assert np.allclose(three.values(pts), fw, rtol=1e-9, atol=1e-15)


def test_large_tapered_triangle_reads_the_local_density():
    # Disc of support inside the triangle: the first moment vanishes by symmetry,
    # F = w lambda(p') (1 - z^2 / W^2)^4 for the blender kernel.
    v = np.array([[-3.0, -3.0, 0.0], [4.0, -3.0, 0.0], [-3.0, 4.0, 0.0]])
    radii = np.array([0.3, 0.15, 0.2])
    tri = bound(S.Triangle(v, radius=radii, surface="convolution", weight=1.1))
    W = 0.3
    q = np.stack([RNG.uniform(-1, 0.5, 30), RNG.uniform(-1, 0.5, 30), RNG.uniform(-0.99, 0.99, 30) * W],
                 axis=1)
    bary = np.linalg.solve(np.vstack([v[:, :2].T, np.ones(3)]), np.vstack([q[:, :2].T, np.ones(30)])).T
    lam = bary @ radii / W
    assert np.allclose(tri.values(q), 1.1 * lam * (1 - (q[:, 2] / W) ** 2) ** 4, rtol=1e-11, atol=1e-15)
