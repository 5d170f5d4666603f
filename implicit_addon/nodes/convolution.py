"""Closed-form convolution of falloff kernels along segments and over triangles.

A convolution surface (Bloomenthal & Shoemake [1]_) integrates the kernel
over the skeleton instead of taking the distance to it::

    F(p) = w / N * integral over S of k(|p - u| / R) du

Because the integral is linear in the skeleton, splitting a segment (or a
triangle) into pieces gives *the same* field: the superposition property
of convolution [1]_ (the sum of the convolutions of the pieces of a
skeleton is the convolution of the whole skeleton), hence no bulges and no
creases where pieces meet.

Everything here is evaluated exactly, in closed form:

* **Cauchy kernel** ``k(s) = 1 / (1 + s^2)^2`` (McCormack & Sherstyuk
  [2]_). With ``q^2 = rho^2 + R^2`` (``rho`` the distance from the
  point to the segment's line) the integrand along the line is
  ``R^4 / (tau^2 + q^2)^2``, whose antiderivatives
  ``tau / (2 q^2 D) + atan(tau / q) / (2 q^3)`` and ``-1 / (2 D)``
  (``D = tau^2 + q^2``) are theirs; over a triangle we use their
  angular decomposition (a fan of triangles around the foot point of ``p``
  in the triangle's plane, each integrated in polar coordinates).
* **Polynomial kernels** ``blender`` ``(1 - s^2)^3``, ``wyvill``
  ``1 - 22/9 s^2 + 17/9 s^4 - 4/9 s^6`` and ``sixth_order``
  ``(1 - s^2)^3 (1 + 3 s^2)``. These are polynomials in ``s^2``,
  so along a segment, once the segment is clipped to the kernel's support
  ball, the integrand is a polynomial of degree <= 7 in the arc length
  (derived here). Gauss-Legendre quadrature with 5 nodes integrates
  polynomials of degree <= 9 *exactly*, so the 5-node rule *is* the closed
  form (and avoids the cancellation of evaluating a degree-7 antiderivative
  at nearby ends). Over a triangle, the same fan decomposition reduces the
  area integral to a line integral of ``Psi(r^2) = Phi(r) / r^2``, a
  polynomial (``Phi`` the radial antiderivative, in closed form; derived
  here), again integrated exactly by Gauss-Legendre (``n + 2`` nodes for a
  polynomial of degree ``n`` in ``s^2``).
* **Kernels with odd powers of s and the Gaussian** (``cubic``,
  ``nishimura``, ``bspline``, ``gaussian``): :mod:`.profiles` (closed forms
  on shells of the kernel's pieces; erf for the Gaussian, whose fan-line
  integral over triangles is the one quadrature, of documented accuracy).
  ``inverse_power`` has no closed-form integral and is refused.

Linear densities. Along a segment the density ``lambda = lambda_h + beta tau``
only adds the first moment. Over a triangle, ``lambda(y) = lambda(p') +
G . (y - p')`` and ``(y - p') f = grad_y Phi(|y - p'|)``, so the divergence
theorem turns the first moment into ``sum_edges (G . n_out) int_edge Phi dl``
(derived here): still closed form, still exactly superposable.

Numerical note. Segment fields agree with their split versions to ~1e-12
relative everywhere; the fan decomposition of a triangle sums signed pieces,
so its error is ~1e-17 of the peak value (1e-9 relative wherever
``F >= 1e-6`` of the peak, i.e. at every useful threshold).

Truncation. Kernels in :mod:`.kernels` are zero beyond their ``support``
``S`` (the Cauchy kernel is cut where it falls to ``CUTOFF``). We integrate
exactly that truncated kernel: the segment or triangle is clipped to the
ball of radius ``S R`` around ``p``. Superposition therefore holds exactly,
and every convolution primitive has a finite support. The truncated Cauchy
kernel jumps by ``k(S) = 1e-4`` at the support; the gradients below include
the boundary terms of that jump (Leibniz rule), so they are the exact
gradients of the field that is evaluated.

Gradients. Along a segment: derivatives of the integral with respect to the
foot-point coordinate ``h`` and the squared distance ``rho^2`` (moments of
``k'``). Over a triangle: the in-plane gradient by the divergence theorem,
``grad_p' \\int_T f = -\\oint_{dT} f n dl`` (the segment integrals of the three
edges), and the normal derivative from the fan decomposition of ``f'``
(plus, for the truncated Cauchy kernel, the jump term ``-k(S) z`` times the
angle of the support circle inside the triangle).

Normalization. A segment's integral is divided by ``R C_1`` and a
triangle's by ``R^2 C_2``, where ``C_1`` (``C_2``) is the integral of the
kernel along a whole line (over a whole plane) through the center: an
infinitely long segment (an infinite plane) of weight ``w`` reads exactly
``w`` on its skeleton, like a distance surface.

References
----------
.. [1] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
       Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
.. [2] J. McCormack and A. Sherstyuk, "Creating and Rendering Convolution
       Surfaces," Computer Graphics Forum, vol. 17, no. 2, pp. 113-120, 1998.
"""

import math

import numpy as np

from ..field.kernels import CauchyKernel, make_kernel
from . import profiles
from .geometry import TriangleGeometry
from .line_profile import LineProfile

#: Polynomial kernels as coefficients of ``k`` in powers of ``v = 1 - s^2``
#: (derived: ``(1 - s^2)^3 = v^3``; Wyvill's ``1 - 22/9 u + 17/9 u^2 - 4/9 u^3``
#: with ``u = 1 - v`` is ``5/9 v^2 + 4/9 v^3``). Positive coefficients in ``v``
#: keep the evaluation free of cancellation near the support, where
#: ``k`` is tiny (the expanded form in ``s^2`` loses 8 digits there).
POLYNOMIALS = {
    "blender": (0.0, 0.0, 0.0, 1.0),
    "wyvill": (0.0, 0.0, 5.0 / 9.0, 4.0 / 9.0),
    # (1 - s^2)^3 (1 + 3 s^2) = v^3 (4 - 3 v): the v^4 term never exceeds 3/4 of the v^3 term.
    "sixth_order": (0.0, 0.0, 0.0, 4.0, -3.0),
}

#: Kernels whose convolution has a closed form here (along segments, and over triangles except
#: the Gaussian's one quadrature, see :mod:`.profiles`), in the order the docs list them.
CONVOLUTION_KERNELS = ("blender", "wyvill", "sixth_order", "cubic", "nishimura", "bspline", "gaussian",
                       "cauchy")


def _poly(c, u):
    out = np.zeros_like(u) + c[-1]
    for a in c[-2::-1]:
        out = out * u + a
    return out


class PolynomialProfile(LineProfile):
    """Exact integrals of a kernel polynomial in ``s^2`` (Gauss-Legendre exact).

    ``f(d^2) = Q(v)``, ``v = (R^2 - d^2) / R^2``, ``df/d(d^2) = -Q'(v) / R^2``.
    """

    def __init__(self, name):
        self.name = name
        self.c = np.asarray(POLYNOMIALS[name], dtype=np.float64)
        self.dc = -self.c[1:] * np.arange(1, len(self.c))  # dk/du = -dQ/dv
        # Degree n in v: every integrand below is a polynomial of degree <= 2 n + 2 in the
        # arc length (edge_phi's r^2 Psi), integrated exactly by n + 2 Gauss-Legendre nodes
        # (5 for the cubics in v, 6 for sixth_order).
        self._gx, self._gw = np.polynomial.legendre.leggauss(len(self.c) + 1)

    def line_moments(self, rho2, ta, tb, R, derivative=True):
        mid = 0.5 * (ta + tb)[:, None]
        half = 0.5 * (tb - ta)[:, None]
        tau = mid + half * self._gx
        v = ((R * R - rho2)[:, None] - tau * tau) / (R * R)
        w = half * self._gw
        f = _poly(self.c, v) * w
        if not derivative:
            return f.sum(1), (f * tau).sum(1), None, None, None
        fp = _poly(self.dc, v) * w / (R * R)
        return (f.sum(1), (f * tau).sum(1), fp.sum(1), (fp * tau).sum(1), (fp * tau * tau).sum(1))

    @staticmethod
    def _psi(coeffs, alpha, v):
        """``Psi(r^2) = Phi(r) / r^2`` in closed form (derived here).

        With ``alpha = r_c^2 / R^2`` and ``v = (r_c^2 - r^2) / R^2`` (the
        kernel's ``v`` at in-plane radius ``r``), substituting ``r'^2`` gives
        ``Phi(r) = R^2/2 int_v^alpha Q(u) du``, hence
        ``Psi = 1/2 sum_j c_j / (j + 1) h_j(alpha, v)`` with
        ``h_j = sum_i alpha^(j-i) v^i`` (``(alpha^(j+1) - v^(j+1)) / (alpha - v)``
        without the cancellation). Recurrence ``h_j = alpha h_(j-1) + v^j``.
        """
        h = np.ones_like(v)
        vj = np.ones_like(v)
        out = coeffs[0] * h
        for j in range(1, len(coeffs)):
            vj = vj * v
            h = alpha * h + vj
            out = out + coeffs[j] / (j + 1) * h
        return 0.5 * out

    def fan_line(self, d, z, s1, s2, R, derivative=True):
        mid = 0.5 * (s1 + s2)[:, None]
        half = 0.5 * (s2 - s1)[:, None]
        s = mid + half * self._gx
        rc2 = (R * R - z * z)[:, None]
        alpha = rc2 / (R * R)
        v = (rc2 - d[:, None] ** 2 - s * s) / (R * R)  # >= 0 on the clipped chord
        w = half * self._gw * d[:, None]
        f = (self._psi(self.c, alpha, v) * w).sum(1)
        if not derivative:
            return f, None
        return f, (self._psi(self.dc, alpha, v) * w).sum(1) / (R * R)

    def edge_phi(self, d, z, s1, s2, R, derivative=True):
        # Phi(r) = r^2 Psi(r^2): a polynomial of degree 8 in s, integrated exactly.
        mid = 0.5 * (s1 + s2)[:, None]
        half = 0.5 * (s2 - s1)[:, None]
        s = mid + half * self._gx
        rc2 = (R * R - z * z)[:, None]
        r2 = d[:, None] ** 2 + s * s
        v = (rc2 - r2) / (R * R)
        w = half * self._gw * r2
        f = (self._psi(self.c, rc2 / (R * R), v) * w).sum(1)
        if not derivative:
            return f, None
        return f, (self._psi(self.dc, rc2 / (R * R), v) * w).sum(1) / (R * R)

    def radial(self, rc, z, R):
        r2 = rc * rc
        alpha = (R * R - z * z) / (R * R)
        zero = np.zeros_like(alpha)
        return (r2 * self._psi(self.c, alpha, zero), r2 * self._psi(self.dc, alpha, zero) / (R * R))


class CauchyProfile(LineProfile):
    """McCormack & Sherstyuk's closed forms for the (truncated) Cauchy kernel."""

    name = "cauchy"
    support = CauchyKernel.support
    edge_value = 1.0 / (1.0 + CauchyKernel.support ** 2) ** 2  # = CUTOFF

    def line_moments(self, rho2, ta, tb, R, derivative=True):
        q2 = rho2 + R * R
        q = np.sqrt(q2)
        R4 = R ** 4

        def prim(t):
            D = t * t + q2
            at = np.arctan(t / q)
            a20 = t / (2 * q2 * D) + at / (2 * q2 * q)
            a21 = -1.0 / (2 * D)
            if not derivative:
                return a20, a21
            a30 = t / (4 * q2 * D * D) + 3 * t / (8 * q2 * q2 * D) + 3 * at / (8 * q2 * q2 * q)
            a31 = -1.0 / (4 * D * D)
            a32 = t / (8 * q2 * D) - t / (4 * D * D) + at / (8 * q2 * q)
            return a20, a21, a30, a31, a32

        A, B = prim(tb), prim(ta)
        if not derivative:
            return R4 * (A[0] - B[0]), R4 * (A[1] - B[1]), None, None, None
        M0, M1, J0, J1, J2 = (x - y for x, y in zip(A, B))
        return R4 * M0, R4 * M1, -2 * R4 * J0, -2 * R4 * J1, -2 * R4 * J2

    def fan_line(self, d, z, s1, s2, R, derivative=True):
        R4 = R ** 4
        q2 = R * R + z * z
        g2 = q2 + d * d
        g = np.sqrt(g2)
        da = np.arctan(s2 / g) - np.arctan(s1 / g)
        i1 = da / g  # int ds / (g^2 + s^2)
        i2 = (s2 / (g2 + s2 * s2) - s1 / (g2 + s1 * s1)) / (2 * g2) + da / (2 * g2 * g)
        f = d * R4 / (2 * q2) * i1
        fp = -d * R4 / (2 * q2 * q2) * (i1 + q2 * i2)
        return f, fp

    def edge_phi(self, d, z, s1, s2, R, derivative=True):
        # Phi(r) = R^4/(2 q^2) (1 - q^2 / (g^2 + s^2)), g^2 = q^2 + d^2.
        R4 = R ** 4
        q2 = R * R + z * z
        g2 = q2 + d * d
        g = np.sqrt(g2)
        da = np.arctan(s2 / g) - np.arctan(s1 / g)
        f = R4 / (2 * q2) * ((s2 - s1) - q2 * da / g)
        if not derivative:
            return f, None
        # Phi_f'(r) = R^4/2 (1 / (g^2 + s^2)^2 - 1 / q^4)
        i2 = (s2 / (g2 + s2 * s2) - s1 / (g2 + s1 * s1)) / (2 * g2) + da / (2 * g2 * g)
        return f, 0.5 * R4 * (i2 - (s2 - s1) / (q2 * q2))

    def radial(self, rc, z, R):
        R4 = R ** 4
        q2 = R * R + z * z
        r2 = rc * rc
        f = R4 * r2 / (2 * q2 * (q2 + r2))
        fp = 0.5 * R4 * (1.0 / (q2 + r2) ** 2 - 1.0 / (q2 * q2))
        return f, fp


_PROFILES = {}


def profile(kernel):
    """The :class:`LineProfile` of ``kernel`` (a :class:`~.kernels.Kernel`).

    Raises
    ------
    ValueError
        The kernel has no closed-form convolution here.
    """
    name = getattr(kernel, "name", kernel)
    if name not in CONVOLUTION_KERNELS:
        raise ValueError(
            f"convolution surfaces need a kernel with a closed-form integral "
            f"({', '.join(CONVOLUTION_KERNELS)}), got {name!r}; use surface 'distance' for it"
        )
    params = kernel.params() if hasattr(kernel, "params") else {}
    key = (name, tuple(sorted(params.items())), getattr(kernel, "iso", None))
    if key not in _PROFILES:
        if name == "cauchy":
            prof = CauchyProfile()
        elif name in POLYNOMIALS:
            prof = PolynomialProfile(name)
        elif name == "gaussian":
            # In the bound kernel's units (its peak depends on the threshold); the primitive's
            # normalization divides the amplitude out again.
            if not hasattr(kernel, "peak"):
                kernel = make_kernel(name)
            prof = profiles.GaussianProfile(kernel.blobbiness, kernel.peak)
        else:
            prof = profiles.PowerProfile(name)
        _PROFILES[key] = prof
    return _PROFILES[key]


# ---------------------------------------------------------------------------
# Segments
# ---------------------------------------------------------------------------
def segment_integral(prof, p, a, b, la, lb, R, gradient=True):
    """``int_0^L lambda(t) f(|p - x(t)|^2) dt`` for K (point, segment) pairs.

    ``x(t) = a + t n`` (``n`` unit, ``L = |b - a|``), ``lambda`` the linear
    density from ``la`` at ``a`` to ``lb`` at ``b``. The segment is clipped
    to the support ball ``|p - x| < S R``. Returns ``(value (K,), gradient
    (K, 3))`` (unnormalized), exact.
    """
    e = b - a
    L = np.sqrt(np.einsum("ki,ki->k", e, e))
    n = e / L[:, None]
    x = p - a
    h = np.einsum("ki,ki->k", x, n)
    xp = x - h[:, None] * n
    rho2 = np.einsum("ki,ki->k", xp, xp)
    m2 = (prof.support * R) ** 2 - rho2
    m = np.sqrt(np.maximum(m2, 0.0))
    ta = np.maximum(-h, -m)
    tb = np.minimum(L - h, m)
    ok = (m2 > 0) & (tb > ta)
    val = np.zeros(len(p))
    grad = np.zeros((len(p), 3)) if gradient else None
    if not ok.any():
        return val, grad
    k = np.flatnonzero(ok)
    rho2k, tak, tbk = rho2[k], ta[k], tb[k]
    beta = (lb[k] - la[k]) / L[k]
    lh = la[k] + beta * h[k]
    M0, M1, N0, N1, N2 = prof.line_moments(rho2k, tak, tbk, R, gradient)
    val[k] = lh * M0 + beta * M1
    if not gradient:
        return val, grad
    dh = -2.0 * (lh * N1 + beta * N2)
    dr = lh * N0 + beta * N1
    if prof.edge_value:
        fc = prof.edge_value
        mk = m[k]
        up = (L[k] - h[k]) > mk  # upper end clipped by the support ball
        lo = -h[k] < -mk
        lam_up = np.where(up, lh + beta * mk, 0.0)
        lam_lo = np.where(lo, lh - beta * mk, 0.0)
        dh += fc * (lam_up - lam_lo)
        dr -= fc * (lam_up + lam_lo) / (2.0 * mk)
    grad[k] = dh[:, None] * n[k] + (2.0 * dr)[:, None] * xp[k]
    return val, grad


# ---------------------------------------------------------------------------
# Triangles
# ---------------------------------------------------------------------------
def triangle_integral(prof, p, v0, v1, v2, R, gradient=True):
    """``iint_T f(|p - y|^2) dA(y)`` for K (point, triangle) pairs, exact.

    Convenience form of :func:`triangle_pairs` taking the vertices per pair.
    """
    one = np.ones(len(p))
    return triangle_pairs(prof, p, TriangleGeometry(v0, v1, v2, one, one, one), np.arange(len(p)), R,
                          gradient)


def triangle_pairs(prof, p, g, e, R, gradient=True, density=None):
    """``iint_T f(|p - y|^2) dA(y)`` for points ``p`` (K, 3) and triangles ``e`` (K,).

    ``g`` is a :class:`~.geometry.TriangleGeometry`. Fan decomposition
    around the foot point ``p'`` of ``p`` in the triangle's plane (McCormack
    & Sherstyuk 1998): the triangle is the signed sum of the three
    triangles ``(p', A, B)`` over its edges, each integrated in polar
    coordinates around ``p'``. Along an edge at distance ``d`` from ``p'``,
    the part inside the support disc of radius ``r_c = sqrt(S^2 R^2 - z^2)``
    contributes ``d int Psi(d^2 + s^2) ds`` and the part outside it
    ``Phi(r_c)`` times the angle it subtends. Returns ``(value, gradient or
    None)``.

    ``density = (lam0 (K,), G (K, 3))`` integrates ``lambda(y) f`` with the
    linear density ``lambda(y) = lam0 + G . (y - v0)`` (``G`` in the plane).
    Derived here: ``lambda = lambda(p') + G . (y - p')`` and
    ``(y - p') f = grad_y Phi(|y - p'|) `` (truncated ``Phi``, Lipschitz), so by
    the divergence theorem the first moment is
    ``sum_edges (G . n_out) int_edge Phi dl`` -- line integrals in closed form.
    The gradient follows the same way: in the plane
    ``-oint lambda f n_out dl + G iint f``; along the normal
    ``2 z iint lambda f'`` (same decomposition with ``f'``) minus the
    truncation term ``k(S) z int_{arc in T} lambda dtheta``.
    """
    k_all = len(p)
    val = np.zeros(k_all)
    grad = np.zeros((k_all, 3)) if gradient else None
    nrm = g.n[e]
    z = np.einsum("ki,ki->k", p - g.v0[e], nrm)
    rc2 = (prof.support * R) ** 2 - z * z
    # Signed in-plane distances to the three edge lines (positive inside).
    delta = np.einsum("kij,kij->ki", p[:, None, :] - g.A[e], g.m[e])
    rc_all = np.sqrt(np.maximum(rc2, 0.0))
    ok = (rc2 > 0) & np.all(delta > -rc_all[:, None], axis=1)  # else the disc misses T
    if not ok.any():
        return val, grad
    k = np.flatnonzero(ok)
    ek, zk, pk = e[k], z[k], p[k]
    rc = rc_all[k]
    phi_f, phi_fp = prof.radial(rc, zk, R)
    tot_f = np.zeros(len(k))
    tot_fp = np.zeros(len(k))
    theta_in = np.zeros(len(k))
    g_plane = np.zeros((len(k), 3)) if gradient else None
    lin = density is not None and np.any(density[1])
    if lin:
        lam0, G = density[0][k], density[1][k]
        lam_p = lam0 + np.einsum("ki,ki->k", pk - g.v0[ek], G)  # lambda at the foot point
        mom_f = np.zeros(len(k))
        mom_fp = np.zeros(len(k))
        arc = np.zeros((len(k), 3))
    for i in range(3):
        di = delta[k, i]
        sign = np.sign(di)
        d = np.abs(di)
        A, u, le = g.A[ek, i], g.u[ek, i], g.le[ek, i]
        sA = np.einsum("ki,ki->k", A - pk, u)  # (A - p').u = (A - p).u
        sB = sA + le
        span = np.arctan2(sB, d) - np.arctan2(sA, d)
        sc = np.sqrt(np.maximum(rc * rc - d * d, 0.0))
        s1 = np.maximum(sA, -sc)
        s2 = np.minimum(sB, sc)
        inside = (d < rc) & (s2 > s1)
        s1 = np.where(inside, s1, 0.0)
        s2 = np.where(inside, s2, 0.0)
        in_f, in_fp = prof.fan_line(d, zk, s1, s2, R, gradient)
        span_in = np.where(inside, np.arctan2(s2, d) - np.arctan2(s1, d), 0.0)
        out = span - span_in
        tot_f += sign * (in_f + phi_f * out)
        if lin:
            # First moment: (G . n_out) int_edge Phi dl, Phi constant = Phi(r_c) off the disc.
            gn = -np.einsum("ki,ki->k", G, g.m[ek, i])
            e_f, e_fp = prof.edge_phi(d, zk, s1, s2, R, gradient)
            off = le - np.where(inside, s2 - s1, 0.0)
            mom_f += gn * (e_f + phi_f * off)
            if gradient:
                mom_fp += gn * (e_fp + phi_fp * off)
                # Arcs of the support circle inside the fan triangle: first moment of directions.
                foot = -sign[:, None] * g.m[ek, i]
                pa, pb = np.arctan2(sA, d), np.arctan2(sB, d)
                p1, p2 = np.arctan2(s1, d), np.arctan2(s2, d)
                a_sin = np.where(inside, (np.sin(p1) - np.sin(pa)) + (np.sin(pb) - np.sin(p2)),
                                 np.sin(pb) - np.sin(pa))
                a_cos = np.where(inside, (np.cos(pa) - np.cos(p1)) + (np.cos(p2) - np.cos(pb)),
                                 np.cos(pa) - np.cos(pb))
                arc += sign[:, None] * (a_sin[:, None] * foot + a_cos[:, None] * u)
        if gradient:
            tot_fp += sign * (in_fp + phi_fp * out)
            theta_in += sign * out
            # Divergence theorem: grad_p' iint_T lambda f = -oint lambda f n_out dl + G iint f,
            # n_out = -m.
            if lin:
                la = lam0 + np.einsum("ki,ki->k", A - g.v0[ek], G)
                lb = la + np.einsum("ki,ki->k", g.E[ek, i], G)
            else:
                la = lb = np.ones(len(k))
            ev, _ = segment_integral(prof, pk, A, A + g.E[ek, i], la, lb, R, gradient=False)
            g_plane += ev[:, None] * g.m[ek, i]
    if not lin:
        c = 1.0 if density is None else density[0][k]  # constant density
        val[k] = c * tot_f
        if gradient:
            dz = 2.0 * zk * tot_fp - prof.edge_value * zk * theta_in
            grad[k] = (g_plane + dz[:, None] * nrm[k]) * np.broadcast_to(c, len(k))[:, None]
        return val, grad
    val[k] = lam_p * tot_f + mom_f
    if gradient:
        g_plane += G * tot_f[:, None]
        arc_lam = lam_p * theta_in + rc * np.einsum("ki,ki->k", G, arc)
        dz = 2.0 * zk * (lam_p * tot_fp + mom_fp) - prof.edge_value * zk * arc_lam
        grad[k] = g_plane + dz[:, None] * nrm[k]
    return val, grad


# ---------------------------------------------------------------------------
# Profiles used for bounds
# ---------------------------------------------------------------------------
_TABLES = {}


def decay_table(prof, dim):
    """Normalized field of an infinite line (dim 1) or plane (dim 2) by distance.

    Returns ``(sigma, value)`` on a fine grid of ``sigma = D / R`` in
    ``[0, S]``, decreasing, with ``value[0] = 1``: the largest field a
    whole line (plane) of unit weight and density can produce at distance
    ``D``; a segment (triangle) produces less.
    """
    key = (prof.key, dim)
    if key not in _TABLES:
        sig = np.linspace(0.0, prof.support, 4097)
        if dim == 1:
            m = np.sqrt(np.maximum(prof.support ** 2 - sig * sig, 0.0))
            v = prof.line_moments(sig * sig, -m, m, 1.0)[0] / prof.line_norm
        else:
            rc = np.sqrt(np.maximum(prof.support ** 2 - sig * sig, 0.0))
            v = 2.0 * math.pi * prof.radial(rc, sig, 1.0)[0] / prof.plane_norm
        v = np.minimum.accumulate(np.maximum(v, 0.0))
        v[-1] = 0.0
        _TABLES[key] = (sig, v)
    return _TABLES[key]


def table_upper(table, sigma):
    """Conservative (never too small) table lookup of a decreasing function."""
    sig, v = table
    i = np.clip(np.floor(np.asarray(sigma) / sig[1]).astype(np.int64), 0, len(sig) - 1)
    return np.where(np.asarray(sigma) >= sig[-1], 0.0, v[i])


def table_inverse(table, y):
    """Smallest grid ``sigma`` with ``value(sigma) <= y`` (conservative inverse)."""
    sig, v = table
    if y <= 0:
        return float(sig[-1])
    i = int(np.searchsorted(-v, -y, side="left"))
    return float(sig[min(i, len(sig) - 1)])
