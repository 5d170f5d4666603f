"""Convolution with the rest of the kernel catalogue: sixth_order, cubic, nishimura, bspline, gaussian.

References computed here, independently of :mod:`implicit_addon.nodes.profiles`: composite
Gauss-Legendre quadrature of the kernel (``kernel.value``) along the segment, split at the
kernel's piece boundaries (where the integrand has a kink) and clipped to the support ball;
over triangles a polar quadrature around the foot point of ``p``, split at the directions
of the vertices and of every crossing of an edge with a piece circle or the support circle
(so each panel is smooth); normalization constants integrated by hand; the long-segment and
large-triangle fields of the truncated Gaussian in closed form (erf, exp).
"""

import math

import numpy as np
import pytest

from implicit_addon.errors import ModelError
from implicit_addon.field.kernels import KERNELS, make_kernel
from implicit_addon.field.model import Model
from implicit_addon.nodes import convolution as C
from implicit_addon.nodes import profiles as P
from implicit_addon.nodes import skeletons as S
from implicit_addon.scene.registry import build_node

NEW = ("sixth_order", "cubic", "nishimura", "bspline", "gaussian")
PIECEWISE_KNOTS = {"nishimura": (1 / 3,), "bspline": (0.5,)}
T = 0.5
XG, WG = np.polynomial.legendre.leggauss(24)


def bound(node, threshold=T):
    """The bound copy a model at ``threshold`` evaluates."""
    return Model(node, threshold).root


def line_norm(name):
    """int_{-S}^{S} k(|t|) dt by hand (R = 1; the Gaussian at k(0) = 1)."""
    S_g = math.sqrt(math.log(1e4))  # sqrt(beta) S for the Gaussian, beta = 1
    return {"sixth_order": 128 / 105, "cubic": 1.0, "nishimura": 8 / 9, "bspline": 3 / 4,
            "gaussian": math.sqrt(math.pi) * math.erf(S_g)}[name]


def plane_norm(name):
    """2 pi int_0^S k(r) r dr by hand."""
    return {"sixth_order": 0.4 * math.pi, "cubic": 0.3 * math.pi, "nishimura": 13 * math.pi / 54,
            "bspline": 7 * math.pi / 40, "gaussian": math.pi * (1 - 1e-4)}[name]


def unit_kernel(name):
    """The kernel scaled to k(0) = 1 (the Gaussian is calibrated to a threshold)."""
    k = make_kernel(name).bind(T)
    return lambda s: k.value(s) / k.peak, k


def composite(fun, a, b, breaks=(), panels=8):
    """Composite 24-point Gauss-Legendre of ``fun`` on ``[a, b]`` split at ``breaks``."""
    pts = np.unique(np.clip(np.r_[a, b, list(breaks)], a, b))
    tot = 0.0
    for lo, hi in zip(pts[:-1], pts[1:]):
        if hi <= lo:
            continue
        e = np.linspace(lo, hi, panels + 1)
        mid = 0.5 * (e[1:] + e[:-1])[:, None]
        half = 0.5 * (e[1:] - e[:-1])[:, None]
        tot += float(np.sum((half * WG).ravel() * fun((mid + half * XG).ravel())))
    return tot


def knots(name, support):
    return (*PIECEWISE_KNOTS.get(name, ()), support)


def quad_segment(name, p, a, b, la, lb, R):
    """int_0^L lambda k(|p - x| / R) dl by composite quadrature, split where |p - x| crosses a knot."""
    k1, k = unit_kernel(name)
    e = b - a
    L = np.linalg.norm(e)
    n = e / L
    h = (p - a) @ n
    rho2 = max(float((p - a) @ (p - a)) - h * h, 0.0)
    breaks = [h]
    for q in knots(name, k.support):
        m2 = (q * R) ** 2 - rho2
        if m2 > 0:
            breaks += [h - math.sqrt(m2), h + math.sqrt(m2)]
    return composite(lambda t: (la + t / L * (lb - la)) * k1(np.sqrt(rho2 + (t - h) ** 2) / R),
                     0.0, L, breaks)


def quad_triangle(name, p, v, R, lam=(1.0, 1.0, 1.0), panels=40):
    """iint_T lambda k(|p - y| / R) dA in polar coordinates about the foot point of ``p``."""
    k1, k = unit_kernel(name)
    nrm = np.cross(v[1] - v[0], v[2] - v[0])
    nrm /= np.linalg.norm(nrm)
    z = float((p - v[0]) @ nrm)
    foot = p - z * nrm
    e1 = (v[1] - v[0]) / np.linalg.norm(v[1] - v[0])
    e2 = np.cross(nrm, e1)
    q = np.array([[(x - foot) @ e1, (x - foot) @ e2] for x in v])  # vertices around the foot point
    # in-plane gradient of the linear density: G.(v_i - v_0) = lam_i - lam_0, G.n = 0
    G = np.linalg.solve(np.array([v[1] - v[0], v[2] - v[0], nrm]), [lam[1] - lam[0], lam[2] - lam[0], 0.0])
    radii = [math.sqrt(max((c * R) ** 2 - z * z, 0.0)) for c in knots(name, k.support)]
    radii = [r for r in radii if r > 0]
    rc = radii[-1]
    # angular breakpoints: vertex directions and circle/edge crossings
    ang = [math.atan2(y, x) for x, y in q]
    for r in radii:
        for i in range(3):
            A, B = q[i], q[(i + 1) % 3]
            D = B - A
            aa, bb, cc = D @ D, 2 * A @ D, A @ A - r * r
            disc = bb * bb - 4 * aa * cc
            if disc > 0:
                for t in ((-bb - math.sqrt(disc)) / (2 * aa), (-bb + math.sqrt(disc)) / (2 * aa)):
                    if 0 < t < 1:
                        X = A + t * D
                        ang.append(math.atan2(X[1], X[0]))
    ang = np.sort(np.mod(np.array(ang), 2 * np.pi))
    ang = np.r_[ang, ang[0] + 2 * np.pi]

    # inward edge normals m_i (inside: m_i . (r d - A_i) >= 0)
    A = q
    m = np.array([[q[i][1] - q[(i + 1) % 3][1], q[(i + 1) % 3][0] - q[i][0]] for i in range(3)])
    for i in range(3):
        if m[i] @ (q[(i + 2) % 3] - q[i]) < 0:
            m[i] = -m[i]

    def angular(theta):
        """int over the ray of lambda k r dr, vectorized over directions ``theta``."""
        d = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        lo, hi = np.zeros(len(theta)), np.full(len(theta), rc)
        for i in range(3):
            den = d @ m[i]
            num = float(m[i] @ A[i])
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            lo = np.where(den > 0, np.maximum(lo, t), lo)
            hi = np.where(den < 0, np.minimum(hi, t), hi)
            hi = np.where((den == 0) & (num > 0), lo, hi)
        hi = np.maximum(hi, lo)
        d3 = np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2
        total = np.zeros(len(theta))
        edges = [0.0, *radii]
        for r0, r1 in zip(edges[:-1], edges[1:]):
            a, b = np.clip(lo, r0, r1), np.clip(hi, r0, r1)
            for j in range(2):  # two panels per shell
                aa, bb = a + (b - a) * j / 2, a + (b - a) * (j + 1) / 2
                r = 0.5 * (aa + bb)[:, None] + 0.5 * (bb - aa)[:, None] * XG
                y = foot + r[..., None] * d3[:, None, :]
                dens = lam[0] + (y - v[0]) @ G
                vals = dens * k1(np.sqrt(r * r + z * z) / R) * r
                total += 0.5 * (bb - aa) * (vals @ WG)
        return total

    total = 0.0
    for t0, t1 in zip(ang[:-1], ang[1:]):
        if t1 - t0 < 1e-15:
            continue
        # graded panels: r_in(theta) = d / cos(theta - theta_0) is steep near the vertex directions
        g = np.linspace(-1, 1, 2 * panels + 1)
        e = np.unique(np.r_[t0, 0.5 * (t0 + t1) + 0.5 * (t1 - t0) * np.sign(g) * np.abs(g) ** 3, t1])
        mid, half = 0.5 * (e[1:] + e[:-1])[:, None], 0.5 * (e[1:] - e[:-1])[:, None]
        total += float(np.sum((half * WG).ravel() * angular((mid + half * XG).ravel())))
    return total


# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", NEW)
def test_normalization_constants(name):
    prof = C.profile(make_kernel(name).bind(T))
    peak = make_kernel(name).bind(T).peak
    assert math.isclose(prof.line_norm / peak, line_norm(name), rel_tol=1e-13)
    assert math.isclose(prof.plane_norm / peak, plane_norm(name), rel_tol=1e-13)


@pytest.mark.parametrize("name", NEW)
def test_segment_closed_form_matches_quadrature(name):
    rng = np.random.default_rng(3)
    a, b = np.array([0.1, -0.3, 0.2]), np.array([1.7, 0.4, -0.5])
    r0, r1, w = 0.6, 0.35, 1.7
    seg = bound(S.Segment(a, b, radius=[r0, r1], weight=w, surface="convolution", kernel=name))
    R = max(r0, r1)
    supp = seg._profile.support * R
    t = rng.uniform(-0.2, 1.2, (40, 1))
    axis = a + rng.uniform(0.05, 0.95, (6, 1)) * (b - a)  # on the skeleton: rho = 0 exactly
    pts = np.concatenate([a + t * (b - a) + rng.normal(size=(40, 3)) * 0.4 * supp, axis,
                          axis + 1e-7 * np.cross(b - a, [0, 0, 1])])
    got = seg.values(pts)
    ref = np.array([quad_segment(name, p, a, b, r0 / R, r1 / R, R) for p in pts]) * w / (R * line_norm(name))
    assert np.count_nonzero(ref) > 30
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("name", ["blender", "wyvill"])
def test_power_profile_agrees_with_the_polynomial_profile(name):
    """Two closed forms of one kernel: shells of powers of s (odd and even) vs Gauss-Legendre in s^2."""
    rng = np.random.default_rng(4)
    a, b = C.PolynomialProfile(name), P.PowerProfile(name)
    R, K = 0.7, 4000
    rho2 = rng.uniform(0, (0.99 * R) ** 2, K)
    m = np.sqrt(R * R - rho2)
    ta = rng.uniform(-1, 1, K) * m
    tb = np.minimum(ta + rng.uniform(0, 2, K) * m, m)
    for x, y in zip(a.line_moments(rho2, ta, tb, R), b.line_moments(rho2, ta, tb, R)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-14)
    z = rng.uniform(-0.99, 0.99, K) * R
    rc = np.sqrt(R * R - z * z)
    d = rc * rng.uniform(0, 1, K) ** 3
    sc = np.sqrt(rc * rc - d * d)
    s1 = rng.uniform(-1, 1, K) * sc
    s2 = np.minimum(s1 + rng.uniform(0, 2, K) * sc, sc)
    for fa, fb in ((a.radial(rc, z, R), b.radial(rc, z, R)),
                   (a.fan_line(d, z, s1, s2, R), b.fan_line(d, z, s1, s2, R)),
                   (a.edge_phi(d, z, s1, s2, R), b.edge_phi(d, z, s1, s2, R))):
        for x, y in zip(fa, fb):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-14)


TRIANGLES = [
    np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 0.2], [0.2, 0.9, -0.1]]),
    np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]]),  # support discs cut it
]


def edge_distance(p, v):
    """In-plane distance from the foot point of ``p`` to the nearest edge line of triangle ``v``."""
    n = np.cross(v[1] - v[0], v[2] - v[0])
    n /= np.linalg.norm(n)
    foot = p - ((p - v[0]) @ n) * n
    out = []
    for i in range(3):
        a, e = v[i], v[(i + 1) % 3] - v[i]
        w = foot - a
        out.append(np.linalg.norm(w - (w @ e) / (e @ e) * e))
    return min(out)


@pytest.mark.parametrize("name", NEW)
def test_triangle_matches_polar_quadrature(name):
    rng = np.random.default_rng(5)
    for v, R in zip(TRIANGLES, (0.8, 0.6)):
        lam = np.array([1.0, 0.55, 0.8])
        tri = bound(S.Triangle(v, radius=lam * R, surface="convolution", kernel=name, weight=1.3))
        supp = tri._profile.support * R
        pts = np.concatenate([
            rng.dirichlet([1, 1, 1], 10) @ v + rng.normal(size=(10, 3)) * [0.3, 0.3, 0.4] * supp,
            rng.dirichlet([1, 1, 1], 3) @ v,  # in the triangle's plane (z = 0)
        ])
        # The reference converges slowly where the foot point nearly touches an edge line
        # (the near-edge test below treats that case with a finer rule).
        pts = pts[[edge_distance(p, v) > 0.02 for p in pts]]
        got = tri.values(pts)
        ref = np.array([quad_triangle(name, p, v, R, lam) for p in pts]) * 1.3 / (R * R * plane_norm(name))
        assert np.count_nonzero(ref) > 7
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("name", NEW)
def test_triangle_near_an_edge_matches_a_fine_quadrature(name):
    # Foot points 1e-3 inside and outside the edge y = 0 of a triangle cut by the support disc.
    v, R = TRIANGLES[1], 0.6
    lam = np.array([1.0, 0.55, 0.8])
    tri = bound(S.Triangle(v, radius=lam * R, surface="convolution", kernel=name))
    pts = np.array([[1.01, 1e-3, 0.06], [0.93, -1e-3, -0.1]])
    ref = np.array([quad_triangle(name, p, v, R, lam, panels=200) for p in pts]) / (R * R * plane_norm(name))
    np.testing.assert_allclose(tri.values(pts), ref, rtol=1e-8)  # the reference's own accuracy


@pytest.mark.parametrize("threshold", [0.2, 0.5, 1.7])
def test_gaussian_long_segment_and_large_triangle_closed_forms(threshold):
    """Untouched by the ends: F = w e^(-b sigma^2) erf(sqrt(b (S^2 - sigma^2))) / erf(sqrt(b) S) on a line;
    F = w e^(-b z^2) (1 - e^(-b (S^2 - z^2))) / (1 - e^(-b S^2)) over a plane (b = blobbiness)."""
    beta, w, R = 1.7, 1.3, 0.2
    kw = dict(surface="convolution", kernel="gaussian", kernel_params={"blobbiness": beta}, weight=w)
    seg = bound(S.Segment([-3, 0, 0], [3, 0, 0], radius=R, **kw), threshold)
    tri = bound(S.Triangle([[-4, -4, 0], [5, -4, 0], [-4, 5, 0]], radius=R, **kw), threshold)
    Sg = math.sqrt(math.log(1e4) / beta)
    sig = np.linspace(0, 0.999 * Sg, 40)
    x = np.random.default_rng(6).uniform(-1, 1, 40)
    p = np.stack([x, sig * R * 0.6, sig * R * 0.8], axis=1)
    erf = np.vectorize(math.erf)
    line = w * np.exp(-beta * sig**2) * erf(np.sqrt(beta * (Sg**2 - sig**2))) / math.erf(math.sqrt(beta) * Sg)
    np.testing.assert_allclose(seg.values(p), line, rtol=1e-13, atol=1e-16)
    q = np.stack([x, -x, sig * R], axis=1)
    plane = w * np.exp(-beta * sig**2) * -np.expm1(-beta * (Sg**2 - sig**2)) / -math.expm1(-beta * Sg**2)
    np.testing.assert_allclose(tri.values(q), plane, rtol=1e-13, atol=1e-16)


def test_gaussian_fan_quadrature_has_its_documented_accuracy():
    rng = np.random.default_rng(8)
    K = 20000
    for beta in (0.3, 1.0, 4.0):
        g = P.GaussianProfile(beta, 1.0)
        R = 0.7
        SR = g.support * R
        z = rng.uniform(-1, 1, K) * SR * 0.999
        rc = np.sqrt(SR**2 - z * z)
        d = rc * rng.uniform(0, 1, K)
        sc = np.sqrt(np.maximum(rc * rc - d * d, 0))
        s1 = rng.uniform(-1, 1, K) * sc
        s2 = np.minimum(s1 + rng.uniform(0, 2, K) * sc, sc)
        got = g.fan_line(d, z, s1, s2, R)[0]
        # reference: 400-node Gauss-Legendre of d int (1 - e^(-a r^2)) / (2 a r^2) e^(-a z^2) ds
        a = beta / R**2
        x, w = np.polynomial.legendre.leggauss(400)
        s = 0.5 * (s1 + s2)[:, None] + 0.5 * (s2 - s1)[:, None] * x
        r2 = d[:, None] ** 2 + s * s
        ref = d * 0.5 * (s2 - s1) * ((-np.expm1(-a * r2) / (2 * a * r2)) @ w) * np.exp(-a * z * z)
        np.testing.assert_allclose(got, ref, rtol=3e-14, atol=1e-300)


def test_erf_matches_the_standard_library():
    x = np.concatenate([np.linspace(-7, 7, 4001), np.logspace(-300, 0.8, 200), [0.0]])
    ref = np.array([math.erf(t) for t in x])
    np.testing.assert_allclose(P.erf(x), ref, rtol=3e-15, atol=1e-300)


@pytest.mark.parametrize("name", NEW)
def test_gradients_match_central_differences(name):
    rng = np.random.default_rng(9)
    R = 0.3
    seg = bound(S.Segment([-0.5, 0, 0], [0.6, 0.2, 0], radius=[R, 0.6 * R], surface="convolution",
                          kernel=name))
    tri = bound(S.Triangle([[-0.5, -0.5, 0], [0.7, -0.4, 0.1], [0, 0.6, 0]], radius=[R, 0.7 * R, 0.8 * R],
                           surface="convolution", kernel=name))
    supp = seg._profile.support * R
    for prim in (seg, tri):
        p = rng.uniform(-0.6, 0.6, (300, 3)) * [1, 1, 0.3] + rng.normal(size=(300, 3)) * 0.2 * supp
        v, g = prim.evaluate(p)
        live = v > 1e-6 * v.max()
        p, g = p[live], g[live]
        h = 1e-6
        fd = np.zeros_like(p)
        for ax in range(3):
            e = np.zeros(3)
            e[ax] = h
            fd[:, ax] = (prim.values(p + e) - prim.values(p - e)) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * np.abs(g).max())


@pytest.mark.parametrize("name", NEW)
def test_splitting_the_skeleton_gives_the_same_field(name):
    rng = np.random.default_rng(10)
    a, b = np.array([-0.4, 0.2, 0.1]), np.array([1.3, -0.5, 0.9])
    whole = bound(S.Segment(a, b, radius=[0.5, 0.25], surface="convolution", kernel=name))
    pts = np.array([a + t * (b - a) for t in (0, 0.3, 0.7, 1)])
    parts = bound(S.Polyline(pts, radius=[0.5, 0.425, 0.325, 0.25], surface="convolution", kernel=name))
    p = a + rng.uniform(-0.3, 1.3, (3000, 1)) * (b - a) + rng.normal(size=(3000, 3)) * 0.3
    fw, gw = whole.evaluate(p)
    fp, gp = parts.evaluate(p)
    # Closed forms in powers of s cancel near the support (tiny values): absolute 1e-14 of the peak.
    assert np.abs(fw - fp).max() <= 1e-14 * fw.max()
    assert np.abs(gw - gp).max() <= 1e-12 * np.abs(gw).max()
    v = np.array([[0.0, 0.0, 0.0], [1.5, 0.2, 0.3], [0.3, 1.2, -0.2]])
    tri = bound(S.Triangle(v, radius=0.4, surface="convolution", kernel=name))
    m = v[1] + 0.35 * (v[2] - v[1])
    two = bound(S.TriangleMesh([*v, m], [[0, 1, 3], [0, 3, 2]], radius=0.4, surface="convolution",
                               kernel=name))
    q = rng.dirichlet([1, 1, 1], 3000) @ v + rng.normal(size=(3000, 3)) * 0.3
    ft, f2 = tri.values(q), two.values(q)
    assert np.abs(ft - f2).max() <= 1e-14 * ft.max()


@pytest.mark.parametrize("name", NEW)
@pytest.mark.parametrize("threshold", [0.15, 0.5, 1.2])
def test_support_bounds_and_intervals_are_conservative(name, threshold):
    rng = np.random.default_rng(11)
    prims = [
        S.Polyline([[-0.8, 0, 0], [0, 0.3, 0], [0.7, -0.2, 0.3]], radius=[0.4, 0.3, 0.2],
                   surface="convolution", kernel=name, weight=3.0),
        S.Triangle([[-0.5, -0.5, 0], [0.7, -0.4, 0.1], [0, 0.6, 0]], radius=0.35, surface="convolution",
                   kernel=name, weight=3.0),
    ]
    for prim in prims:
        prim = bound(prim, threshold)
        supp = prim.support()
        pad = supp.size * 0.3
        p = rng.uniform(supp.lo - pad, supp.hi + pad, (30000, 3))
        v = prim.values(p)
        assert np.all(v[~supp.contains(p)] == 0.0)
        box = prim.bounds(threshold)
        inside = v > threshold
        assert inside.any() and box.contains(p[inside]).all()
        lo = rng.uniform(supp.lo - pad, supp.hi, (60, 3))
        hi = lo + rng.uniform(0.02, 0.6, (60, 3))
        fmin, fmax = prim.interval(lo, hi)
        for i in range(60):
            q = rng.uniform(lo[i], hi[i], (300, 3))
            fv = prim.values(q)
            assert fv.min() >= fmin[i] - 1e-12 and fv.max() <= fmax[i] + 1e-12


def test_a_gaussian_convolution_follows_the_threshold_it_is_bound_to():
    """The profile is looked up from the bound kernel, so bounds stay right after re-binding."""
    seg = S.Segment([0, 0, 0], [1, 0, 0], radius=0.3, surface="convolution", kernel="gaussian")
    p = np.random.default_rng(12).uniform(-1, 2, (20000, 3))
    values = {}
    for t in (0.05, 2.0, 0.5):
        node = bound(seg, t)
        v = node.values(p)
        values[t] = v
        assert node.bounds(t).contains(p[v > t]).all()
    # normalized: the field does not depend on the threshold the Gaussian is calibrated to
    np.testing.assert_allclose(values[0.05], values[2.0], rtol=1e-13, atol=1e-16)


def test_kernels_without_a_closed_form_are_refused_clearly():
    missing = sorted(set(KERNELS) - set(C.CONVOLUTION_KERNELS))
    assert missing == ["inverse_power"]
    with pytest.raises(ValueError, match="closed-form integral"):
        S.Triangle([[0, 0, 0], [1, 0, 0], [0, 1, 0]], surface="convolution", kernel="inverse_power")
    with pytest.raises(ModelError, match=r"^root\.kernel: convolution surfaces need a kernel with a "
                                         r"closed-form integral .*got 'inverse_power'"):
        build_node({"type": "polyline", "points": [[0, 0, 0], [1, 0, 0]], "kernel": "inverse_power",
                    "surface": "convolution"}, "root")
    for name in C.CONVOLUTION_KERNELS:  # every other kernel loads on both skeleton kinds
        for d in ({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0]},
                  {"type": "triangle", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}):
            node = build_node({**d, "kernel": name, "surface": "convolution"}, "root")
            assert bound(node).values([[0.2, 0.1, 0.0]])[0] > 0
