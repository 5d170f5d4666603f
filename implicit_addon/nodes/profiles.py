"""Convolution profiles of the Gaussian and of the piecewise-polynomial kernels in ``s``.

:mod:`.convolution` integrates a kernel along segments and over triangles
through four line integrals of a :class:`~.line_profile.LineProfile`
(``line_moments``, ``fan_line``, ``radial``, ``edge_phi``). This module
supplies them for the kernels whose polynomial is not one in ``s^2``:

* **Piecewise powers of s** (:class:`PowerProfile`): ``cubic``
  ``1 - 3 s^2 + 2 s^3``, ``nishimura`` (pieces ``1 - 3 s^2`` and
  ``3/2 (1 - s)^2``) and ``bspline`` (``1 - 6 s^2 + 6 s^3`` and
  ``2 (1 - s)^3``). With ``u = rho^2 + tau^2`` on a line at distance
  ``rho``, ``s^j = u^(j/2) / R^j``, and every integral needed is a sum of
  ``int u^(p/2) dtau`` (``p >= -1``): polynomials for even ``p``; for odd
  ``p`` the recurrence ``(p + 1) I_p = tau u^(p/2) + p rho^2 I_(p-2)``
  from ``I_-1 = asinh(tau / rho)`` (the standard reduction of
  ``int (rho^2 + tau^2)^(p/2)``). Each piece is integrated over the part
  of the segment (or fan line) inside its shell ``s_lo <= s <= s_hi``, so
  the result is exact, in closed form (derived here):

  - along a segment: ``M_0 = sum_p a_p R^-p I_p``,
    ``M_1 = sum_p a_p R^-p u^(p/2+1) / (p + 2)`` and the same moments of
    ``f' = df/du = sum_j j c_j s^(j-2) / (2 R^2)``;
  - over a triangle, the fan decomposition of McCormack & Sherstyuk [2]_
    needs ``Phi(r) = int_0^r f(r'^2 + z^2) r' dr'``, on each shell a
    constant plus ``P(u) = sum_p a_p R^-p u^(p/2+1) / (p + 2)``
    (``u = r^2 + z^2``), and its line integrals along an edge at in-plane
    distance ``d``: ``int Phi ds`` (powers of ``u = g^2 + s^2``,
    ``g^2 = d^2 + z^2``: the same ``I_p`` with ``rho = g``) and
    ``d int Phi / r^2 ds`` with ``r^2 = d^2 + s^2 = u - z^2``. On the
    innermost shell ``Phi / r^2`` is the divided difference
    ``(P(u) - P(z^2)) / (u - z^2)``, a sum of
    ``D_m = (u^(m/2) - |z|^m) / (u - z^2)``: for even ``m`` the polynomial
    ``sum_i u^i z^(m-2-2i)``; for odd ``m``
    ``sum_i |z|^i w^(m-1-i) / (w + |z|)`` (``w = sqrt(u)``), integrated by
    ``J_n = int w^n / (w + c) ds = I_(n-1) - c J_(n-1)`` from
    ``J_0 = asinh(s / g) - (c / d) atan(s d (d^2 + s^2) / ((c + w)(d^2 w + c s^2)))``
    (``c = |z|``; derived from ``1/(w + c) = (w - c) / (d^2 + s^2)``, the
    arctangent difference combined into one). Outer shells add a constant
    ``E`` times ``int ds / (d^2 + s^2) = (atan(s2/d) - atan(s1/d)) / d``.

* **Gaussian** (:class:`GaussianProfile`), ``k = A exp(-beta s^2)``
  truncated at ``k = CUTOFF A`` (Blinn [1]_). Along a segment, in closed
  form with the error function (Bloomenthal & Shoemake [3]_:
  the Gaussian is separable, ``exp(-a (rho^2 + tau^2)) =
  exp(-a rho^2) exp(-a tau^2)``): ``M_0 = A e^(-a rho^2) sqrt(pi) /
  (2 sqrt(a)) [erf(sqrt(a) tau)]``, ``a = beta / R^2``, and ``f' = -a f``.
  Over a triangle ``Phi`` and ``int Phi ds`` are closed forms
  (``Phi = A e^(-a z^2) (1 - e^(-a r^2)) / (2 a)``); the fan-line integral
  ``d int Phi / r^2 ds`` of ``(1 - e^(-x)) / x`` has no elementary
  antiderivative (it is Owen's T function), so it is integrated by
  Gauss-Legendre quadrature: the integrand is an entire function of
  ``s``, and on the clipped chord ``a s^2 <= beta S^2 = ln 10^4``, so
  :data:`GAUSS_FAN_NODES` nodes on each half of the chord reach a relative
  error of 3e-14 (tested against a 400-node rule; 12 nodes would give
  1e-13, 16 are at rounding level). Everything else of
  the triangle (edges, gradients, densities) stays closed form.

``erf`` is computed here (NumPy has none; the engine must not need SciPy):
the everywhere-positive series ``erf(x) = 2/sqrt(pi) e^(-x^2) sum_n
2^n x^(2n+1) / (1 3 5 ... (2n+1))``, summed until the terms are below
1e-17 of the sum (relative error ~1e-15, tested against :func:`math.erf`),
and ``+-1`` for ``|x| >= 6`` (where ``1 - erf < 2e-17``).

References
----------
.. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
       Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
.. [2] J. McCormack and A. Sherstyuk, "Creating and Rendering Convolution
       Surfaces," Computer Graphics Forum, vol. 17, no. 2, pp. 113-120, 1998.
.. [3] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
       Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
"""

import math

import numpy as np

from ..field.kernels import CUTOFF
from .line_profile import LineProfile

#: Kernels polynomial in ``s`` on shells: ``name -> ((s_hi, (c_0, c_1, ...)), ...)`` with
#: ``k(s) = sum_j c_j s^j`` for ``s_lo <= s <= s_hi`` (``s_lo`` the previous piece's end, 0
#: first). Written from each kernel's formula in :mod:`..field.kernels`.
PIECES = {
    "cubic": ((1.0, (1.0, 0.0, -3.0, 2.0)),),
    "nishimura": ((1.0 / 3.0, (1.0, 0.0, -3.0)), (1.0, (1.5, -3.0, 1.5))),
    "bspline": ((0.5, (1.0, 0.0, -6.0, 6.0)), (1.0, (2.0, -6.0, 6.0, -2.0))),
    # Polynomials in s^2 (also exact through convolution.PolynomialProfile; kept here so the two
    # closed forms can be checked against each other).
    "blender": ((1.0, (1.0, 0.0, -3.0, 0.0, 3.0, 0.0, -1.0)),),
    "wyvill": ((1.0, (1.0, 0.0, -22.0 / 9.0, 0.0, 17.0 / 9.0, 0.0, -4.0 / 9.0)),),
}

#: Gauss-Legendre nodes per half chord for the Gaussian's fan-line integral (see module doc).
GAUSS_FAN_NODES = 16
_FAN_X, _FAN_W = np.polynomial.legendre.leggauss(GAUSS_FAN_NODES)


# ---------------------------------------------------------------------------
# erf
# ---------------------------------------------------------------------------
def erf(x):
    """The error function, vectorized, to ~1e-15 relative (see the module docstring)."""
    x = np.asarray(x, dtype=np.float64)
    ax = np.abs(x)
    out = np.sign(x)  # |x| >= 6
    small = ax < 6.0
    if small.any():
        xs = x[small]
        x2 = xs * xs
        term = xs.copy()
        total = xs.copy()
        n = 0
        while True:
            n += 1
            term = term * (2.0 * x2 / (2 * n + 1))
            total += term
            if n % 8 == 0 and np.all(np.abs(term) <= 1e-17 * np.abs(total)):
                break
        out = out.astype(np.float64)
        out[small] = (2.0 / math.sqrt(math.pi)) * np.exp(-x2) * total
    return out


# ---------------------------------------------------------------------------
# int_0^t (rho^2 + tau^2)^(p/2) dtau
# ---------------------------------------------------------------------------
def line_powers(rho2, t, pmax):
    """``[I_0, ..., I_pmax]``, ``I_p(t) = int_0^t (rho^2 + tau^2)^(p/2) dtau`` for ``t >= 0``.

    Recurrence ``(p + 1) I_p = t u^(p/2) + p rho^2 I_(p-2)`` (``u = rho^2 + t^2``) from
    ``I_0 = t`` and ``rho^2 I_-1 = rho^2 asinh(t / rho)`` (0 when ``rho = 0``).
    """
    u = rho2 + t * t
    w = np.sqrt(u)
    rho = np.sqrt(rho2)
    r2_im1 = np.where(rho2 > 0, rho2 * np.arcsinh(t / np.where(rho > 0, rho, 1.0)), 0.0)
    out = [t]
    if pmax >= 1:
        out.append(0.5 * (t * w + r2_im1))
    up = w  # u^(p/2)
    for p in range(2, pmax + 1):
        up = up * w
        out.append((t * up + p * rho2 * out[p - 2]) / (p + 1))
    return out


def _log_ratio(rho2, t1, t2):
    """``int_t1^t2 (rho^2 + tau^2)^(-1/2) dtau`` for ``0 <= t1 <= t2`` (away from ``rho = t1 = 0``)."""
    a = t1 + np.sqrt(rho2 + t1 * t1)
    b = t2 + np.sqrt(rho2 + t2 * t2)
    ok = (t2 > t1) & (a > 0)
    return np.where(ok, np.log(np.where(ok, b, 1.0) / np.where(ok, a, 1.0)), 0.0)


class _Span:
    """Integrals of powers of ``u = rho^2 + tau^2`` over ``[t1, t2]``, ``0 <= t1 <= t2``."""

    def __init__(self, rho2, t1, t2, pmax):
        self.rho2, self.t1, self.t2 = rho2, t1, t2
        self._a = line_powers(rho2, t1, pmax)
        self._b = line_powers(rho2, t2, pmax)

    def power(self, p):
        """``int u^(p/2) dtau`` (``p >= -1``)."""
        if p == -1:
            return _log_ratio(self.rho2, self.t1, self.t2)
        return self._b[p] - self._a[p]

    def first_moment(self, p):
        """``int tau u^(p/2) dtau = [u^(p/2 + 1) / (p + 2)]``."""
        ua = self.rho2 + self.t1 * self.t1
        ub = self.rho2 + self.t2 * self.t2
        q = 0.5 * p + 1.0
        return (ub ** q - ua ** q) / (p + 2)


def _sides(s1, s2):
    """Both halves of ``[s1, s2]`` as intervals of ``|s|``: ``((+1, a, b), (-1, a, b))``."""
    return ((1.0, np.maximum(s1, 0.0), np.maximum(s2, 0.0)),
            (-1.0, np.maximum(-s2, 0.0), np.maximum(-s1, 0.0)))


def _clip(a, b, lo, hi):
    """``[a, b] & [lo, hi]`` as ``(t1, t2)`` with ``t2 = t1`` when empty."""
    t1 = np.maximum(a, lo)
    t2 = np.maximum(np.minimum(b, hi), t1)
    return t1, t2


# ---------------------------------------------------------------------------
# Piecewise powers of s
# ---------------------------------------------------------------------------
class PowerProfile(LineProfile):
    """Closed-form integrals of a kernel that is a polynomial in ``s`` on shells (module doc).

    Parameters
    ----------
    name : str
        A key of :data:`PIECES`.
    """

    support = 1.0
    edge_value = 0.0

    def __init__(self, name):
        self.name = name
        self.knots = [0.0] + [float(s) for s, _ in PIECES[name]]
        # Per piece: {p: a_p} of f (u^(p/2) / R^p) and of f' * R^2 (f' = sum_j j c_j s^(j-2) / (2 R^2)).
        self.f_terms = [{j: float(c) for j, c in enumerate(cs) if c} for _, cs in PIECES[name]]
        self.fp_terms = [{j - 2: 0.5 * j * float(c) for j, c in enumerate(cs) if c and j}
                         for _, cs in PIECES[name]]
        self.pmax = max(max(t) for t in self.f_terms) + 2

    def _shells(self):
        return zip(self.knots[:-1], self.knots[1:])

    # -- along a line ----------------------------------------------------------------------
    def line_moments(self, rho2, ta, tb, R, derivative=True):
        zero = np.zeros_like(rho2)
        M0, M1, N0, N1, N2 = (zero.copy() for _ in range(5))
        for i, (slo, shi) in enumerate(self._shells()):
            lo = np.sqrt(np.maximum((slo * R) ** 2 - rho2, 0.0))
            hi = np.sqrt(np.maximum((shi * R) ** 2 - rho2, 0.0))
            for sign, a, b in _sides(ta, tb):
                t1, t2 = _clip(a, b, lo, hi)
                span = _Span(rho2, t1, t2, self.pmax)
                for p, c in self.f_terms[i].items():
                    c = c / R ** p
                    M0 += c * span.power(p)
                    M1 += sign * c * span.first_moment(p)
                if derivative:
                    for p, c in self.fp_terms[i].items():
                        c = c / R ** (p + 2)
                        ip = span.power(p)
                        N0 += c * ip
                        N1 += sign * c * span.first_moment(p)
                        N2 += c * (span.power(p + 2) - rho2 * ip)
        if not derivative:
            return M0, M1, None, None, None
        return M0, M1, N0, N1, N2

    # -- over a plane -----------------------------------------------------------------------------
    @staticmethod
    def _P(terms, u, R, scale):
        """``P(u) = sum_p a_p R^-p u^(p/2+1) / (p + 2)`` times ``scale``."""
        out = np.zeros_like(u)
        for p, c in terms.items():
            out += c / R ** p * u ** (0.5 * p + 1.0) / (p + 2)
        return scale * out

    def _terms(self, derivative, R):
        """``(terms, scale)`` pairs for f and (if asked) f'."""
        out = [(self.f_terms, 1.0)]
        if derivative:
            out.append((self.fp_terms, 1.0 / (R * R)))
        return out

    def _shell_constants(self, terms, scale, c2, R):
        """Per shell: ``(U_lo, U_hi, K, E)``; ``Phi = K + P(u)`` on the shell, ``E = K + P(c^2)``."""
        acc = np.zeros_like(c2)
        out = []
        for i, (slo, shi) in enumerate(self._shells()):
            ulo, uhi = (slo * R) ** 2, (shi * R) ** 2
            start = np.maximum(ulo, c2)
            active = uhi > c2
            p_start = self._P(terms[i], start, R, scale)
            K = acc - p_start
            # The innermost shell (the one holding u = z^2) has E = 0 exactly (divided difference).
            E = np.where(ulo <= c2, 0.0, K + self._P(terms[i], c2, R, scale))
            out.append((ulo, uhi, K, E))
            acc = acc + np.where(active, self._P(terms[i], np.full_like(c2, uhi), R, scale) - p_start, 0.0)
        return out

    def radial(self, rc, z, R):
        c2 = z * z
        ub = rc * rc + c2
        res = []
        for terms, scale in self._terms(True, R):
            phi = np.zeros_like(rc)
            for i, (slo, shi) in enumerate(self._shells()):
                a = np.clip(c2, (slo * R) ** 2, (shi * R) ** 2)
                b = np.clip(ub, (slo * R) ** 2, (shi * R) ** 2)
                phi += self._P(terms[i], b, R, scale) - self._P(terms[i], a, R, scale)
            res.append(phi)
        return res[0], res[1]

    def edge_phi(self, d, z, s1, s2, R, derivative=True):
        c2 = z * z
        g2 = d * d + c2
        res = []
        for terms, scale in self._terms(derivative, R):
            total = np.zeros_like(d)
            for i, (ulo, uhi, K, _E) in enumerate(self._shell_constants(terms, scale, c2, R)):
                lo = np.sqrt(np.maximum(ulo - g2, 0.0))
                hi = np.sqrt(np.maximum(uhi - g2, 0.0))
                for _sign, a, b in _sides(s1, s2):
                    t1, t2 = _clip(a, b, lo, hi)
                    span = _Span(g2, t1, t2, self.pmax)
                    part = K * (t2 - t1)
                    for p, c in terms[i].items():
                        part = part + scale * c / R ** p / (p + 2) * span.power(p + 2)
                    total += part
            res.append(total)
        return res[0], (res[1] if derivative else None)

    def fan_line(self, d, z, s1, s2, R, derivative=True):
        c = np.abs(z)
        c2 = c * c
        g2 = d * d + c2
        on_line = d <= 0  # p' on the edge's line: a degenerate fan triangle, no area
        ds = np.where(on_line, 1.0, d)
        gs = np.sqrt(np.where(on_line, 1.0, g2))
        res = []
        for terms, scale in self._terms(derivative, R):
            total = np.zeros_like(d)
            for i, (ulo, uhi, _K, E) in enumerate(self._shell_constants(terms, scale, c2, R)):
                lo = np.sqrt(np.maximum(ulo - g2, 0.0))
                hi = np.sqrt(np.maximum(uhi - g2, 0.0))
                for _sign, a, b in _sides(s1, s2):
                    t1, t2 = _clip(a, b, lo, hi)
                    span = _Span(g2, t1, t2, self.pmax)
                    part = E * (np.arctan(t2 / ds) - np.arctan(t1 / ds))
                    J = None
                    for p, coef in terms[i].items():
                        m = p + 2
                        coef = scale * coef / R ** p / m
                        if m % 2 == 0:
                            dm = sum(c2 ** (m // 2 - 1 - k) * span.power(2 * k) for k in range(m // 2))
                        else:
                            if J is None:
                                J = self._j_integrals(span, c, ds, gs, self.pmax)
                            dm = sum(c ** k * J[m - 1 - k] for k in range(m))
                        part = part + ds * coef * dm
                    total += part
            res.append(np.where(on_line, 0.0, total))
        return res[0], (res[1] if derivative else None)

    @staticmethod
    def _j_integrals(span, c, d, g, nmax):
        """``J_n = int w^n / (w + c) ds`` over the span, ``n = 0..nmax`` (module doc)."""

        def j0(s):
            w = np.sqrt(g * g + s * s)
            den = (c + w) * (d * d * w + c * s * s)
            y = np.where(s > 0, s * (d * d + s * s) / np.where(den > 0, den, 1.0), 0.0)
            x = d * y
            atanc = np.where(x > 1e-8, np.arctan(x) / np.where(x > 1e-8, x, 1.0), 1.0 - x * x / 3.0)
            return np.arcsinh(s / g) - c * y * atanc

        J = [j0(span.t2) - j0(span.t1)]
        for n in range(1, nmax + 1):
            J.append(span.power(n - 1) - c * J[n - 1])
        return J


# ---------------------------------------------------------------------------
# Gaussian
# ---------------------------------------------------------------------------
class GaussianProfile(LineProfile):
    """Integrals of Blinn's truncated Gaussian ``A exp(-beta s^2)`` (module doc).

    Parameters
    ----------
    blobbiness : float
        ``beta`` of :class:`~..field.kernels.GaussianKernel`.
    amplitude : float
        ``A = k(0)`` of the (threshold-bound) kernel, so the profile's
        integrals are in the kernel's units (the normalization divides it out).
    """

    name = "gaussian"

    def __init__(self, blobbiness, amplitude):
        self.beta = float(blobbiness)
        self.amplitude = float(amplitude)
        self.support = math.sqrt(math.log(1.0 / CUTOFF) / self.beta)
        self.edge_value = self.amplitude * CUTOFF  # k(S): the jump at the truncation

    @property
    def key(self):
        return (self.name, self.beta)

    def line_moments(self, rho2, ta, tb, R, derivative=True):
        a = self.beta / (R * R)
        sa = math.sqrt(a)
        amp = self.amplitude * np.exp(-a * rho2)
        ea, eb = np.exp(-a * ta * ta), np.exp(-a * tb * tb)
        M0 = amp * (0.5 * math.sqrt(math.pi) / sa) * (erf(sa * tb) - erf(sa * ta))
        M1 = amp * (ea - eb) / (2.0 * a)
        if not derivative:
            return M0, M1, None, None, None
        # f' = -a f; int tau^2 e^(-a tau^2) = int e^(-a tau^2) / (2a) - [tau e^(-a tau^2)] / (2a).
        N2 = -0.5 * M0 + 0.5 * amp * (tb * eb - ta * ea)
        return M0, M1, -a * M0, -a * M1, N2

    def radial(self, rc, z, R):
        a = self.beta / (R * R)
        f = self.amplitude * np.exp(-a * z * z) * -np.expm1(-a * rc * rc) / (2.0 * a)
        return f, -a * f

    def edge_phi(self, d, z, s1, s2, R, derivative=True):
        a = self.beta / (R * R)
        sa = math.sqrt(a)
        inner = np.exp(-a * d * d) * (0.5 * math.sqrt(math.pi) / sa) * (erf(sa * s2) - erf(sa * s1))
        f = self.amplitude * np.exp(-a * z * z) / (2.0 * a) * ((s2 - s1) - inner)
        return f, (-a * f if derivative else None)

    def fan_line(self, d, z, s1, s2, R, derivative=True):
        a = self.beta / (R * R)
        total = np.zeros_like(d)
        for _sign, lo, hi in _sides(s1, s2):
            mid = 0.5 * (lo + hi)[:, None]
            half = 0.5 * (hi - lo)[:, None]
            x = a * ((d * d)[:, None] + (mid + half * _FAN_X) ** 2)
            phi = np.where(x > 0, -np.expm1(-x) / np.where(x > 0, x, 1.0), 1.0)  # (1 - e^-x) / x
            total += (half[:, 0]) * (phi @ _FAN_W)
        f = d * 0.5 * self.amplitude * np.exp(-a * z * z) * total
        return f, (-a * f if derivative else None)
