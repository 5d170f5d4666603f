"""Local smooth CSG of signed distances: the polynomial blend and the p-norm blend.

Both work, like :mod:`.csg`, on the children's signed values
``phi_i = F_i - T`` (inside positive, a length near the surface of
signed-distance children) and return ``F = T + phi``. Each replaces the hard
``max`` (union; ``min`` for intersection, ``min(phi_1, -phi_2, ...)`` for
difference) by a smooth operator ``S`` near the seam where two surfaces
meet, and by nothing elsewhere:

``phi = H + W(a) W(b) (S(a, b) - H)``,  ``H = max(a, b)``,

``W(phi) = smootherstep((r2 - |phi|) / (r2 - r1))`` a window that is 1 for
``|phi| <= r1`` and 0 for ``|phi| >= r2`` (``6 t^5 - 15 t^4 + 10 t^3``, C2).
``r1`` is chosen per operator so that the window is 1 on the blended
surface itself (the zero set is exactly that of ``S``), and ``r2 = r1 + R``.
So the node is **local**: wherever a child is farther than ``r2`` from its
surface, in or out, the result is the hard one -- far from everything it is
exactly the hard union, and with density children (compact supports, whose
``phi`` is ``-T`` outside them) the window is capped at ``T`` so the field
is exactly 0 wherever the children are 0 (a density blend cannot reach
farther than the children do; with a radius larger than ``T / (r1/R + 1)``
the fillet is then trimmed by the cap, and with ``T <= 0`` such children
get the hard result). ``S`` is non-decreasing in both arguments, and so is
the windowed form up to the window's slope; intervals are bounded by the
hard operator's plus the largest ``S - H`` (see :meth:`_bump`).

Sources: the survey's polynomial ``(1 - (d/R)^2)^n (a + b (d/R)^2)`` of a
distance measure ``d`` and blend radius ``R`` used as the smoothing kernel
of ``max`` (derived here; its ``n = 0``, ``b = 0`` member is Quilez's
polynomial smooth minimum [1]_), the polynomial falloff family of the
Wyvills' soft objects [2]_; Ricci's p-norm union and intersection [3]_
applied to distances offset by the blend radius, whose ``p = 2`` member is
the rounded union of signed-distance libraries [4]_.

References
----------
.. [1] I. Quilez, "Smooth Minimum," iquilezles.org, 2013.
.. [2] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
.. [3] A. Ricci, "A Constructive Geometry for Computer Graphics," The
       Computer Journal, vol. 16, no. 2, pp. 157-160, 1973.
.. [4] Mercury demogroup, "hg_sdf: A GLSL Library for Building Signed
       Distance Functions," mercury.sexy/hg_sdf, 2016.
"""

import math

import numpy as np

from ..errors import ModelError
from ..field.bounds import intersection as box_intersection
from ..field.bounds import union as box_union
from ..field.validate import check_keys, get_number, get_string, join
from ..scene.registry import register
from .inner import BlockValuesMixin, InnerNode, culled_evaluate, culled_values, weighted_gradient

MODES = ("union", "intersection", "difference")


def _smootherstep(t):
    """``6 t^5 - 15 t^4 + 10 t^3`` on ``[0, 1]`` (clamped) and its derivative."""
    t = np.clip(t, 0.0, 1.0)
    return t ** 3 * (t * (6.0 * t - 15.0) + 10.0), 30.0 * t * t * (t - 1.0) ** 2


class _WindowedBlend(BlockValuesMixin, InnerNode):
    """Fold of ``H + W(a) W(b) (S - H)`` over the children (module docstring).

    Subclasses implement :meth:`_soft_max` (``S`` for the union, with its
    partial derivatives), :meth:`_reach` (``r1 / R``) and :meth:`_bump`
    (an upper bound of ``S - H`` where both windows are nonzero).
    """

    min_children = 1

    def __init__(self, children, radius=0.2, mode="union", name=""):
        super().__init__(children, name)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError("blend radius must be a finite number > 0")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if mode == "difference" and len(self.children) < 2:
            raise ValueError("a difference needs at least 2 children")
        self.radius = float(radius)
        self.mode = mode

    # -- the operator ------------------------------------------------------------------
    def _soft_max(self, a, b):
        raise NotImplementedError

    def _reach(self):
        raise NotImplementedError

    def _bump(self):
        raise NotImplementedError

    def _window_radii(self, compact):
        """``(r1, r2)`` of an operand; compact (density) operands are capped at ``T``."""
        r1 = self._reach() * self.radius
        r2 = r1 + self.radius
        if compact:
            cap = max(float(self.iso), 0.0)
            if r2 > cap:
                r2 = cap
                r1 = min(r1, 0.5 * cap)
        return r1, r2

    def _window(self, phi, radii):
        r1, r2 = radii
        if r2 <= 0:
            return np.zeros_like(phi), np.zeros_like(phi)
        w, dw = _smootherstep((r2 - np.abs(phi)) / (r2 - r1))
        return w, -np.sign(phi) * dw / (r2 - r1)

    def _union(self, a, b, ra, rb):
        """``(phi, d/da, d/db)`` of the windowed smooth union of ``a``, ``b``."""
        first = a >= b
        H = np.where(first, a, b)
        Ha = first.astype(np.float64)
        S, Sa, Sb = self._soft_max(a, b)
        wa, dwa = self._window(a, ra)
        wb, dwb = self._window(b, rb)
        W = wa * wb
        D = S - H
        return H + W * D, Ha + dwa * wb * D + W * (Sa - Ha), (1.0 - Ha) + wa * dwb * D + W * (Sb - (1.0 - Ha))

    def _op(self, a, b, ra, rb):
        if self.mode == "union":
            return self._union(a, b, ra, rb)
        v, da, db = self._union(-a, -b, ra, rb)  # min(a, b) = -max(-a, -b); windows are even
        return -v, da, db

    def _compact(self):
        return [c.support() is not None for c in self.children]

    def _operands(self, phis):
        """The fold's operands and ``d operand / d phi_i``: ``phi_1``, then ``+-phi_i``.

        For a difference the complement ``-phi_i`` of a density child (compact support) is
        floored at ``-T`` (``2T - F_i >= 0``), as for the hard difference: a strong subtracted
        density carves its first operand but never pushes empty space below 0.
        """
        T = float(self.iso)
        ops, der = [phis[0]], [np.ones_like(phis[0])]
        for phi, comp in zip(phis[1:], self._compact()[1:]):
            if self.mode != "difference":
                ops.append(phi)
                der.append(np.ones_like(phi))
            elif comp and T > 0:
                ops.append(np.maximum(-phi, -T))
                der.append(np.where(-phi > -T, -1.0, 0.0))
            else:
                ops.append(-phi)
                der.append(-np.ones_like(phi))
        return ops, der

    def _fold(self, phis, want_weights):
        ops, der = self._operands(phis)
        compact = self._compact()
        v = ops[0]
        comp_v = compact[0]
        weights = [np.ones_like(v)] if want_weights else None
        for op, comp in zip(ops[1:], compact[1:]):
            v, da, db = self._op(v, op, self._window_radii(comp_v), self._window_radii(comp))
            if want_weights:
                weights = [w * da for w in weights] + [db]
            comp_v = comp_v and comp  # -T outside every support only if both operands are
        if want_weights:
            weights = [w * d for w, d in zip(weights, der)]
        return v, weights

    # -- Node API --------------------------------------------------------------------------
    def values(self, points):
        T = self.iso
        return T + self._fold([culled_values(c, points) - T for c in self.children], False)[0]

    def _combine_blocks(self, arrays):
        T = float(self.iso)
        out = T + self._fold([np.asarray(a, dtype=np.float64) - T for a in arrays], False)[0]
        return out.astype(arrays[0].dtype)

    def evaluate(self, points):
        T = self.iso
        ev = [culled_evaluate(c, points) for c in self.children]
        v, w = self._fold([e[0] - T for e in ev], True)
        return T + v, weighted_gradient(w, [e[1] for e in ev])

    def support(self):
        # Outside every child's support each phi_i = -T, whose window is 0 (capped): the hard
        # result, max or min of the children's 0 (and of negative densities inside supports).
        return box_union(c.support() for c in self.children)

    def bounds(self, level=None):
        level = self.iso if level is None else level
        if self.mode == "difference":
            return self.children[0].bounds(level)  # phi <= phi_1 - ... never above the first child
        if self.mode == "intersection":
            return box_intersection(c.bounds(level) for c in self.children)  # phi <= min phi_i
        # Above the hard max only where a fold step's operands are both inside their windows,
        # which needs phi_i > -r2 of some child: F_i > T - r2 (F > level also needs, else,
        # max phi_i > level - T).
        T = self.iso
        boxes = [c.bounds(level) for c in self.children]
        for c, comp in zip(self.children, self._compact()):
            boxes.append(c.bounds(T - self._window_radii(comp)[1]))
        return box_union(boxes)

    def interval(self, lo, hi):
        """Hard operator's interval, widened by the bump where both windows can be nonzero."""
        T = self.iso
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        compact = self._compact()
        iv = []
        for i, (c, comp) in enumerate(zip(self.children, compact)):
            a, b = c.interval(lo, hi)
            a, b = a - T, b - T
            if i and self.mode == "difference":  # the (floored) complement, non-increasing in phi
                a, b = -b, -a
                if comp and T > 0:
                    a, b = np.maximum(a, -T), np.maximum(b, -T)
            iv.append((a, b))
        vlo, vhi = iv[0]
        comp_v = compact[0]
        bump = self._bump()
        for (a, b), comp in zip(iv[1:], compact[1:]):
            rv, rb = self._window_radii(comp_v)[1], self._window_radii(comp)[1]
            # both operands may sit inside their windows (|phi| < r2) somewhere on the box
            near = (vlo < rv) & (vhi > -rv) & (a < rb) & (b > -rb)
            if self.mode == "union":
                vlo, vhi = np.maximum(vlo, a), np.maximum(vhi, b) + np.where(near, bump, 0.0)
            else:
                vlo, vhi = np.minimum(vlo, a) - np.where(near, bump, 0.0), np.minimum(vhi, b)
            comp_v = comp_v and comp
        return T + vlo, T + vhi

    def params(self):
        return {"radius": self.radius, "mode": self.mode}

    @classmethod
    def _common_from(cls, d, path):
        children = cls.read_children(d, path)
        mode = get_string(d, "mode", path, "union", choices=MODES)
        if mode == "difference" and len(children) < 2:
            raise ModelError(join(path, "children"),
                             f"a difference needs at least 2 children, got {len(children)}")
        return children, get_number(d, "radius", path, 0.2, positive=True), mode


@register
class PolynomialBlend(_WindowedBlend):
    """Smooth CSG whose blend profile is the polynomial ``(1 - (d/R)^2)^n (a + b (d/R)^2)``.

    The distance measure is the difference ``d = phi_1 - phi_2`` of the two
    signed distances and ``R`` the blend radius. The smooth maximum is
    ``max`` smoothed by the polynomial as a kernel (derived here)::

        kappa(y) = c (1 - y^2)^n (a + b y^2) on [-1, 1],   int kappa = 1
        S(a, b) = (a + b) / 2 + R alpha(x) / 2,            x = (a - b) / R
        alpha(x) = int |x - y| kappa(y) dy = 2 (x M0(x) - M1(x)) - x

    with ``M0``, ``M1`` the zeroth and first moments of ``kappa`` from
    ``-1`` to ``x`` (polynomials). ``alpha = |x|`` for ``|x| >= 1``, so the
    blend is the hard ``max`` wherever the distances differ by ``R`` or
    more; ``alpha'' = 2 kappa``, so ``S`` is C^(n+1): ``n`` sets the
    continuity (``n = 0``: C1, ``n = 1``: C2, ...), ``a`` and ``b`` the
    shape (``b = n a`` flattens the kernel's top: the sixth-order kernel
    ``(1 - y^2)^3 (1 + 3 y^2)`` for ``n = 3``; the family is the compact
    polynomial falloff of soft objects [2]_). ``n = 0``, ``b = 0`` is
    Quilez's polynomial smooth minimum [1]_ ``max + (R - |d|)^2 / (4R)``
    exactly. The partial derivatives are ``M0(x)`` and ``1 - M0(x)`` (in
    [0, 1], summing to 1). The fillet bulges at most ``B0 R`` along the seam,
    ``B0 = int_0^1 y kappa(y) dy``; the window's inner radius is
    ``r1 = R (1 + B0)`` (module docstring).

    Parameters
    ----------
    children : sequence of Node
    radius : float
        Blend radius ``R`` > 0 (a length for signed-distance children).
    n : int
        Exponent ``n`` >= 0 (at most 8).
    a, b : float
        Shape coefficients, ``a >= 0`` and ``a + b >= 0`` (the kernel is
        non-negative), not both zero; only their ratio matters.
    mode : {"union", "intersection", "difference"}

    References
    ----------
    .. [1] I. Quilez, "Smooth Minimum," iquilezles.org, 2013.
    .. [2] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
           Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
    """

    type_name = "polynomial_blend"

    def __init__(self, children, radius=0.2, n=1, a=1.0, b=0.0, mode="union", name=""):
        super().__init__(children, radius, mode, name)
        if isinstance(n, bool) or not float(n).is_integer() or not 0 <= n <= 8:
            raise ValueError(f"n must be an integer in 0..8, got {n!r}")
        if not (math.isfinite(a) and math.isfinite(b) and a >= 0 and a + b >= 0 and (a > 0 or a + b > 0)):
            raise ValueError("a and b must keep the kernel a + b y^2 >= 0 on [0, 1] and not zero: "
                             f"a >= 0, a + b >= 0, got a={a:g}, b={b:g}")
        self.n, self.a, self.b = int(n), float(a), float(b)
        P = np.polynomial.Polynomial
        kappa = P([1.0, 0.0, -1.0]) ** self.n * P([self.a, 0.0, self.b])
        kappa = kappa / kappa.integ(lbnd=-1.0)(1.0)
        self._kappa = kappa
        self._m0 = kappa.integ(lbnd=-1.0)
        self._m1 = (P([0.0, 1.0]) * kappa).integ(lbnd=-1.0)
        self._b0 = float(-self._m1(0.0))

    def params(self):
        return {"radius": self.radius, "n": self.n, "a": self.a, "b": self.b, "mode": self.mode}

    def _reach(self):
        return 1.0 + self._b0

    def _bump(self):
        return self._b0 * self.radius

    def _soft_max(self, a, b):
        R = self.radius
        with np.errstate(invalid="ignore"):
            x = (a - b) / R
        inside = np.abs(x) < 1.0
        xs = np.where(inside, x, 0.0)
        m0 = self._m0(xs)
        alpha = np.where(inside, 2.0 * (xs * m0 - self._m1(xs)) - xs, np.abs(x))
        with np.errstate(invalid="ignore"):
            S = np.where(inside, 0.5 * (a + b) + 0.5 * R * alpha, np.maximum(a, b))
        Sa = np.where(inside, m0, (x >= 1.0).astype(np.float64))
        return S, Sa, 1.0 - Sa

    def kernel(self, y):
        """``kappa(y)``, the normalized polynomial (0 outside ``[-1, 1]``)."""
        y = np.asarray(y, dtype=np.float64)
        return np.where(np.abs(y) < 1.0, self._kappa(np.clip(y, -1.0, 1.0)), 0.0)

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children", "radius", "n", "a", "b", "mode"})
        children, radius, mode = cls._common_from(d, path)
        n = get_number(d, "n", path, 1, integer=True, min=0, max=8)
        a = get_number(d, "a", path, 1.0, min=0.0)
        b = get_number(d, "b", path, 0.0)
        if not (a + b >= 0 and (a > 0 or a + b > 0)):
            raise ModelError(join(path, "b"),
                             f"must keep a + b >= 0 with a and b not both 0, got a={a:g}, b={b:g}")
        return cls(children, radius, int(n), a, b, mode, name=d.get("name", ""))


@register
class PNormBlend(_WindowedBlend):
    """Ricci's p-norm of signed distances offset by the blend radius: a rounded union.

    With ``u_i = R + phi_i`` (inside positive; the distance to the surface
    offset outward by ``R``), the union is ``S = ||u||_p - R`` where both
    ``u_i > 0`` (both surfaces within ``R``) and the hard ``max`` elsewhere:
    Ricci's p-norm union [1]_ of the offsets, i.e. the survey's
    ``f = -((-f_1)^p + (-f_2)^p)^(1/p)`` (inside negative) applied to
    ``f_i - R``, then shifted back. The fillet is the p-circle of radius
    ``R`` tangent to both surfaces: ``p = 2`` is the circular rounded union
    of signed-distance libraries [2]_, ``p = 1`` a chamfer, large ``p`` tends
    to the hard union. Intersection and difference are the duals
    (``-S(-a, -b)``). C1 for ``p > 1``; the partial derivatives
    ``(u_i / ||u||_p)^(p-1)``. The zero set lies within ``R`` of both
    surfaces, so the window's inner radius is ``r1 = R`` (module docstring).

    Parameters
    ----------
    children : sequence of Node
    radius : float
        Blend radius ``R`` > 0.
    exponent : float
        ``p >= 1``.
    mode : {"union", "intersection", "difference"}

    References
    ----------
    .. [1] A. Ricci, "A Constructive Geometry for Computer Graphics," The
           Computer Journal, vol. 16, no. 2, pp. 157-160, 1973.
    .. [2] Mercury demogroup, "hg_sdf: A GLSL Library for Building Signed
           Distance Functions," mercury.sexy/hg_sdf, 2016.
    """

    type_name = "pnorm_blend"

    def __init__(self, children, radius=0.2, exponent=2.0, mode="union", name=""):
        super().__init__(children, radius, mode, name)
        if not (math.isfinite(exponent) and exponent >= 1):
            raise ValueError("exponent must be a finite number >= 1")
        self.exponent = float(exponent)

    def params(self):
        return {"radius": self.radius, "exponent": self.exponent, "mode": self.mode}

    def _reach(self):
        return 1.0

    def _bump(self):
        # ||u||_p - max u over the window, u_i <= R + r2 = 3R: at most (2^(1/p) - 1) 3 R.
        return (2.0 ** (1.0 / self.exponent) - 1.0) * 3.0 * self.radius

    def _soft_max(self, a, b):
        R, p = self.radius, self.exponent
        with np.errstate(invalid="ignore"):
            ua, ub = R + a, R + b
        zone = (ua > 0) & (ub > 0) & np.isfinite(ua) & np.isfinite(ub)
        ua_s, ub_s = np.where(zone, ua, 1.0), np.where(zone, ub, 1.0)
        m = np.maximum(ua_s, ub_s)
        norm = m * ((ua_s / m) ** p + (ub_s / m) ** p) ** (1.0 / p)
        first = a >= b
        S = np.where(zone, norm - R, np.maximum(a, b))
        Sa = np.where(zone, (ua_s / norm) ** (p - 1.0), first.astype(np.float64))
        Sb = np.where(zone, (ub_s / norm) ** (p - 1.0), 1.0 - first)
        return S, Sa, Sb

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children", "radius", "exponent", "mode"})
        children, radius, mode = cls._common_from(d, path)
        p = get_number(d, "exponent", path, 2.0, min=1.0)
        return cls(children, radius, p, mode, name=d.get("name", ""))


# -- composable API -------------------------------------------------------------------------
def _nodes(nodes):
    if len(nodes) == 1 and isinstance(nodes[0], (list, tuple)):
        return list(nodes[0])
    return list(nodes)


def polynomial_blend(*nodes, radius=0.2, n=1, a=1.0, b=0.0, mode="union"):
    """Smooth union (intersection, difference) with the polynomial profile (:class:`PolynomialBlend`)."""
    return PolynomialBlend(_nodes(nodes), radius, n, a, b, mode)


def pnorm_blend(*nodes, radius=0.2, exponent=2.0, mode="union"):
    """Rounded union (intersection, difference) by the p-norm of offset distances (:class:`PNormBlend`)."""
    return PNormBlend(_nodes(nodes), radius, exponent, mode)
