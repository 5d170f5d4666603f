"""Falloff kernels: field contribution as a function of normalized distance.

Every kernel is a decreasing function ``k(s)`` of the normalized distance
``s = r / R`` (``r`` the distance to the skeleton, ``R`` the primitive's
radius), with ``k'(0) = 0`` so gradients vanish smoothly on the skeleton.
A primitive of weight ``w`` contributes ``w * k(r / R)``; negative weights
subtract.

Compact kernels are exactly zero for ``s >= 1``. Global kernels (Gaussian,
inverse power, Cauchy) never reach zero; they are truncated at
``support = s_c`` where ``k(s_c) = CUTOFF * k(0)`` (``CUTOFF = 1e-4``), and
set to 0 beyond it, so every primitive has a finite bounding box. Blinn's
Gaussian [1]_ never vanishes, so some cut-off is needed to evaluate it over
a bounded set of primitives.

Sources: Blinn's blobby molecule [1]_, Nishimura's metaball [2]_, the
Wyvills' soft object [3]_ and the Cauchy kernel of McCormack & Sherstyuk
[4]_; each kernel class cites its own.

References
----------
.. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
       Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
.. [2] H. Nishimura, M. Hirai, T. Kawai, T. Kawata, I. Shirakawa and
       K. Omura, "Object Modeling by Distribution Function and a Method of
       Image Generation," Trans. IECE Japan, vol. J68-D, no. 4, 1985 (in
       Japanese).
.. [3] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
.. [4] J. McCormack and A. Sherstyuk, "Creating and Rendering Convolution
       Surfaces," Computer Graphics Forum, vol. 17, no. 2, pp. 113-120, 1998.
"""

import math

import numpy as np

#: Relative value at which global kernels are truncated.
CUTOFF = 1e-4


class Kernel:
    """Base class. Subclasses implement :meth:`value` and :meth:`derivative`.

    Attributes
    ----------
    name : str
        Identifier used in scene files.
    support : float
        Normalized radius beyond which the kernel is (or is cut to) zero.
    """

    name = ""
    support = 1.0

    def params(self):
        """Parameters as a JSON-able dict (kernel name excluded)."""
        return {}

    def value(self, s):
        """Kernel value at normalized distance ``s`` (array, ``s >= 0``)."""
        raise NotImplementedError

    def derivative(self, s):
        """``dk/ds`` at normalized distance ``s``."""
        raise NotImplementedError

    # ------------------------------------------------------------------
    @property
    def peak(self):
        """``k(0)``, the largest value the kernel takes."""
        return float(self.value(np.zeros(1))[0])

    @property
    def max_slope(self):
        """An upper bound of ``|k'(s)|`` (Lipschitz constant in ``s``).

        Computed once by dense sampling with a 2 % margin; the kernels are
        smooth and their slope varies slowly, so the margin covers the
        sampling error.
        """
        cached = getattr(self, "_max_slope", None)
        if cached is None:
            s = np.linspace(0.0, self.support, 20001)
            cached = float(np.abs(self.derivative(s)).max()) * 1.02
            self._max_slope = cached
        return cached

    def inverse(self, y):
        """Normalized distance ``s`` with ``k(s) = y``.

        ``y`` may be a scalar (returns a float) or an array (returns an
        array, so many primitives' radii are found in one call). Values
        ``y >= k(0)`` give 0, values at or below the cut-off give
        ``support``. Subclasses supply :meth:`_inverse` for the open range,
        in closed form where one exists.
        """
        ya = np.asarray(y, dtype=np.float64)
        out = np.full(ya.shape, float(self.support))
        out[ya >= self.peak] = 0.0
        mid = (ya < self.peak) & (ya > self._inverse_floor())
        if mid.any():
            out[mid] = np.clip(self._inverse(ya[mid]), 0.0, self.support)
        return float(out) if out.ndim == 0 else out

    def _inverse_floor(self):
        """Largest ``y`` whose inverse is ``support``."""
        return 0.0

    def _inverse(self, y):
        """Inverse on ``0 < y < k(0)``: vectorized bisection (monotone kernel,
        exact to double precision after 64 halvings)."""
        lo = np.zeros_like(y)
        hi = np.full_like(y, float(self.support))
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            above = self.value(mid) > y
            lo = np.where(above, mid, lo)
            hi = np.where(above, hi, mid)
        return 0.5 * (lo + hi)

    def bind(self, iso):
        """Return the kernel calibrated for threshold ``iso`` (default: itself)."""
        return self

    def __eq__(self, other):
        return type(self) is type(other) and self.params() == other.params()

    def __hash__(self):
        return hash((self.name, tuple(sorted(self.params().items()))))

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({args})"


def _compact(s, expr):
    """Evaluate ``expr`` where ``s < 1`` and 0 elsewhere."""
    s = np.asarray(s, dtype=np.float64)
    return np.where(s < 1.0, expr(np.minimum(s, 1.0)), 0.0)


class BlenderKernel(Kernel):
    """Modified Wyvill ``(1 - s^2)^3``: Blender's Metaball falloff.

    Blender's metaball field is ``stiffness * (1 - r^2/R^2)^3`` summed over
    elements (``source/blender/blenkernel/intern/mball_tessellate.cc``,
    ``densfunc``); the stiffness is the primitive's weight here, so a model
    with these kernels and the same threshold reproduces a Blender metaball
    family. Like the Wyvills' soft object [1]_ it is a compact polynomial in
    ``s^2`` (no square root) with ``k(0) = 1`` and ``k(1) = k'(0) = k'(1) =
    0``, but ``k(1/2) = 27/64`` instead of ``1/2``.

    References
    ----------
    .. [1] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
           Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
    """

    name = "blender"

    def value(self, s):
        return _compact(s, lambda s: (1.0 - s * s) ** 3)

    def derivative(self, s):
        return _compact(s, lambda s: -6.0 * s * (1.0 - s * s) ** 2)

    def _inverse(self, y):
        return np.sqrt(1.0 - np.cbrt(y))


class WyvillKernel(Kernel):
    """Wyvill soft object ``1 - 4/9 s^6 + 17/9 s^4 - 22/9 s^2``.

    The field function of Wyvill, McPheeters & Wyvill [1]_:
    ``D(0) = 1``, ``D(R) = 0``, ``D(R/2) = 1/2``, ``D'(0) = D'(R) = 0``.

    References
    ----------
    .. [1] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
           Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
    """

    name = "wyvill"

    def value(self, s):
        def f(s):
            s2 = s * s
            return 1.0 + s2 * (-22.0 / 9.0 + s2 * (17.0 / 9.0 - 4.0 / 9.0 * s2))

        return _compact(s, f)

    def derivative(self, s):
        def f(s):
            s2 = s * s
            return s * (-44.0 / 9.0 + s2 * (68.0 / 9.0 - 24.0 / 9.0 * s2))

        return _compact(s, f)

    def _inverse(self, y):
        # x = s^2 solves P(x) = 4x^3 - 17x^2 + 22x - 9(1 - y) = 0. P' =
        # 2(6x - 11)(x - 1) >= 0 on [0, 1] and P(0) < 0 < P(1) = 9y, so one
        # root lies in [0, 1]. Closed form of the depressed cubic: Cardano
        # where it has one real root, the trigonometric (Vieta) form where
        # it has three (keep the one in [0, 1]); one Newton step polishes.
        a, b, c = -17.0 / 4.0, 22.0 / 4.0, -9.0 * (1.0 - y) / 4.0
        p = b - a * a / 3.0
        q = 2.0 * a**3 / 27.0 - a * b / 3.0 + c
        disc = q * q / 4.0 + p**3 / 27.0
        sq = np.sqrt(np.maximum(disc, 0.0))
        one = np.cbrt(-q / 2.0 + sq) + np.cbrt(-q / 2.0 - sq) - a / 3.0
        m = 2.0 * np.sqrt(-p / 3.0)
        theta = np.arccos(np.clip(3.0 * q / (p * m), -1.0, 1.0)) / 3.0
        roots = [m * np.cos(theta - 2.0 * np.pi * j / 3.0) - a / 3.0 for j in range(3)]
        three = np.select([(r >= -1e-9) & (r <= 1.0 + 1e-9) for r in roots], roots, 0.5)
        x = np.clip(np.where(disc > 0, one, three), 0.0, 1.0)
        g = 4.0 * x**3 - 17.0 * x**2 + 22.0 * x - 9.0 * (1.0 - y)
        dg = 2.0 * (6.0 * x - 11.0) * (x - 1.0)  # vanishes at x = 1 (y = 0)
        safe = dg > 1e-3
        x = np.where(safe, np.clip(x - g / np.where(safe, dg, 1.0), 0.0, 1.0), x)
        return np.sqrt(x)


class NishimuraKernel(Kernel):
    """Nishimura's piecewise-quadratic metaball.

    ``1 - 3 s^2`` for ``s <= 1/3`` and ``3/2 (1 - s)^2`` for ``1/3 <= s <= 1``:
    the metaball of Nishimura et al. [1]_, ``a (1 - 3 r^2 / b^2)`` and
    ``3a/2 (1 - r/b)^2``, with ``a = 1`` and ``b = R``. C1 at ``s = 1/3`` and
    at ``s = 1``.

    References
    ----------
    .. [1] H. Nishimura, M. Hirai, T. Kawai, T. Kawata, I. Shirakawa and
           K. Omura, "Object Modeling by Distribution Function and a Method
           of Image Generation," Trans. IECE Japan, vol. J68-D, no. 4, 1985
           (in Japanese).
    """

    name = "nishimura"

    def value(self, s):
        return _compact(s, lambda s: np.where(s <= 1.0 / 3.0, 1.0 - 3.0 * s * s, 1.5 * (1.0 - s) ** 2))

    def derivative(self, s):
        return _compact(s, lambda s: np.where(s <= 1.0 / 3.0, -6.0 * s, -3.0 * (1.0 - s)))

    def _inverse(self, y):
        return np.where(y >= 2.0 / 3.0, np.sqrt(np.maximum(1.0 - y, 0.0) / 3.0), 1.0 - np.sqrt(y / 1.5))


class CubicKernel(Kernel):
    """Cubic ``1 - 3 s^2 + 2 s^3``, C1 at 0 and 1.

    The cubic in ``r`` with the end conditions of the Wyvills' soft object
    [1]_ (``k(0) = 1``, ``k(1) = 0``, ``k'(0) = k'(1) = 0``, and
    ``k(1/2) = 1/2``); their sixth-degree polynomial meets the same
    conditions in ``r^2``, which avoids a square root. Here the distance is
    needed anyway (skeletons), so the cubic is the cheapest compact kernel.

    References
    ----------
    .. [1] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
           Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
    """

    name = "cubic"

    def value(self, s):
        return _compact(s, lambda s: 1.0 - 3.0 * s * s + 2.0 * s ** 3)

    def derivative(self, s):
        return _compact(s, lambda s: -6.0 * s + 6.0 * s * s)

    def _inverse(self, y):
        # 1 - k = 3s^2 - 2s^3 is smoothstep, whose inverse is
        # 1/2 - sin(asin(1 - 2x) / 3) with x = 1 - y.
        return 0.5 - np.sin(np.arcsin(2.0 * y - 1.0) / 3.0)


class BSplineKernel(Kernel):
    """The cubic B-spline ``3/2 B_3(2 s)``: Gaussian-like, compact, C2.

    ``B_3`` is the uniform cubic B-spline centered at 0 (support ``[-2, 2]``,
    integral 1, ``B_3(0) = 2/3``), the piecewise-cubic filter Bloomenthal
    compares with the Gaussian and the Wyvills' kernel as a convolution
    kernel [1]_, [2]_: ``B_3(x) = 2/3 - x^2 + |x|^3 / 2`` for ``|x| <= 1`` and
    ``(2 - |x|)^3 / 6`` for ``1 <= |x| <= 2``. Scaled here to ``k(0) = 1``
    and support 1 (``x = 2 s``)::

        k(s) = 1 - 6 s^2 + 6 s^3      for s <= 1/2
        k(s) = 2 (1 - s)^3            for 1/2 <= s <= 1

    C2 at ``s = 1/2`` and at ``s = 1``; ``k(1/2) = 1/4``. Its half-height
    point ``s = 0.36118`` is the ``h(0.72235) = h(0) / 2`` of the B-spline
    of support 2. Closed-form inverse: the trigonometric root of the inner
    cubic, the cube root of the outer one (two Newton steps polish both).

    References
    ----------
    .. [1] J. Bloomenthal, "Skeletal Design of Natural Forms," Ph.D. thesis,
           University of Calgary, 1995 (chapter 5, kernels for convolution).
    .. [2] J. Bloomenthal, C. Bajaj, J. Blinn, M.-P. Cani-Gascuel, A. Rockwood,
           B. Wyvill and G. Wyvill, "Introduction to Implicit Surfaces,"
           Morgan Kaufmann, 1997.
    """

    name = "bspline"

    def value(self, s):
        return _compact(s, lambda s: np.where(s <= 0.5, 1.0 + s * s * (6.0 * s - 6.0), 2.0 * (1.0 - s) ** 3))

    def derivative(self, s):
        return _compact(s, lambda s: np.where(s <= 0.5, s * (18.0 * s - 12.0), -6.0 * (1.0 - s) ** 2))

    def _inverse(self, y):
        # Outer piece (y <= 1/4): 2 (1 - s)^3 = y. Inner (y >= 1/4): 6 s^3 - 6 s^2 + 1 - y = 0; with
        # s = t + 1/3 the depressed cubic t^3 - t/3 + q = 0, q = (1 - y)/6 - 2/27, has three real
        # roots (|q| <= 2/27); the one in [0, 1/2] is t = 2/3 cos(acos(-27 q / 2) / 3 - 2 pi / 3).
        outer = 1.0 - np.cbrt(y / 2.0)
        q = (1.0 - y) / 6.0 - 2.0 / 27.0
        inner = 1.0 / 3.0 + 2.0 / 3.0 * np.cos(np.arccos(np.clip(-13.5 * q, -1.0, 1.0)) / 3.0
                                               - 2.0 * np.pi / 3.0)
        s = _newton(self, np.clip(np.where(y <= 0.25, outer, inner), 0.0, 1.0), y)
        # Near the flat top the cubic's root is ill-conditioned in y; there s solves
        # s^2 (6 - 6 s) = 1 - y, a fast contraction.
        e = 1.0 - y
        top = e < 1e-3
        if top.any():
            st = np.sqrt(e[top] / 6.0)
            for _ in range(10):
                st = np.sqrt(e[top] / (6.0 - 6.0 * st))
            s = s.copy()
            s[top] = st
        return s


class SixthOrderKernel(Kernel):
    """The survey's sixth-order soft-object kernel ``(1 - s^2)^3 (1 + 3 s^2)``.

    Expanded, ``1 - 6 s^4 + 8 s^6 - 3 s^8``: the soft-object polynomial that
    the survey lists with the Wyvills' polynomials [1]_, [2]_ as their
    sixth-order variant (the order of its ``(1 - s^2)^3`` factor). It is
    *not* the ``blender`` kernel ``(1 - s^2)^3`` (Wyvill's modified kernel):
    the ``(1 + 3 s^2)`` factor cancels the ``s^2`` term, so the top is flat
    to third order (the first three derivatives vanish at ``s = 0``: the field
    barely moves near a skeleton), and value, slope and curvature vanish at
    ``s = 1`` (C2 at the support). ``dk/ds = -24 s^3 (1 - s^2)^2``.

    Inverse in closed form: with ``u = 1 - s^2``, ``u^3 (4 - 3 u) = y``;
    ``w = 1/u`` solves the quartic ``w^4 - 4 w / y + 3 / y = 0``, which has
    no ``w^2`` term, so Ferrari's resolvent cubic ``m^3 - 3 m / y - 2 / y^2 = 0``
    has the single real root ``m = y^(-2/3) (cbrt(1 + c) + cbrt(1 - c))``,
    ``c = sqrt(1 - y)``, and ``w = (a + sqrt(8 / (y a) - a^2)) / 2`` with
    ``a = sqrt(2 m)`` (derived here); two Newton steps on ``s^2`` polish it.

    References
    ----------
    .. [1] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
           Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
    .. [2] J. Bloomenthal, C. Bajaj, J. Blinn, M.-P. Cani-Gascuel, A. Rockwood,
           B. Wyvill and G. Wyvill, "Introduction to Implicit Surfaces,"
           Morgan Kaufmann, 1997.
    """

    name = "sixth_order"

    def value(self, s):
        return _compact(s, lambda s: (1.0 - s * s) ** 3 * (1.0 + 3.0 * s * s))

    def derivative(self, s):
        return _compact(s, lambda s: -24.0 * s ** 3 * (1.0 - s * s) ** 2)

    def _inverse(self, y):
        c = np.sqrt(np.maximum(1.0 - y, 0.0))
        m = y ** (-2.0 / 3.0) * (np.cbrt(1.0 + c) + np.cbrt(1.0 - c))
        a = np.sqrt(2.0 * m)
        w = 0.5 * (a + np.sqrt(np.maximum(8.0 / (y * a) - a * a, 0.0)))
        x = np.clip(1.0 - 1.0 / w, 0.0, 1.0)  # x = s^2
        # Newton on g(x) = (1 - x)^3 (1 + 3 x) - y, g' = -12 x (1 - x)^2; g' vanishes at both
        # ends, where the step is skipped (the closed form is exact to rounding there).
        for _ in range(2):
            g = (1.0 - x) ** 3 * (1.0 + 3.0 * x) - y
            dg = -12.0 * x * (1.0 - x) ** 2
            safe = dg < -1e-6
            x = np.where(safe, np.clip(x - g / np.where(safe, dg, -1.0), 0.0, 1.0), x)
        # Near the flat top, x solves x^2 (6 - 8 x + 3 x^2) = 1 - y (a fast contraction), which
        # stays accurate where the quartic's closed form cancels.
        e = 1.0 - y
        top = e < 1e-3
        if top.any():
            xt = np.sqrt(e[top] / 6.0)
            for _ in range(10):
                xt = np.sqrt(e[top] / (6.0 - 8.0 * xt + 3.0 * xt * xt))
            x = x.copy()
            x[top] = xt
        return np.sqrt(x)


def _newton(kernel, s, y, steps=2):
    """Polish roots ``s`` of ``k(s) = y`` by Newton steps where the slope is not tiny."""
    for _ in range(steps):
        dk = kernel.derivative(s)
        safe = dk < -1e-6
        s = np.where(safe, np.clip(s - (kernel.value(s) - y) / np.where(safe, dk, -1.0), 0.0, 1.0), s)
    return s


class GaussianKernel(Kernel):
    """Blinn's blobby molecule ``b exp(-a r^2)``, calibrated to the threshold.

    Blinn's density ``b exp(-a r^2)`` [1]_. A lone blob meets the threshold
    ``T`` at ``r = R`` when ``a = ln(b / T) / R^2`` (solve
    ``b exp(-a R^2) = T``); with ``b = T e^beta`` (``beta`` = *blobbiness*)
    the kernel is ``k(s) = T exp(beta (1 - s^2))``, so a lone blob of weight
    1 has its surface exactly at ``r = R`` for threshold ``T``. Truncated at
    ``k = CUTOFF k(0)``.

    Parameters
    ----------
    blobbiness : float
        ``beta > 0``; larger values give a sharper falloff around ``R``.
    iso : float
        Threshold the radius is calibrated to (set by the model).

    References
    ----------
    .. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
           Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
    """

    name = "gaussian"

    def __init__(self, blobbiness=1.0, iso=0.5):
        if not (blobbiness > 0 and math.isfinite(blobbiness)):
            raise ValueError("blobbiness must be > 0")
        if not (iso > 0 and math.isfinite(iso)):
            raise ValueError("the Gaussian kernel needs a threshold > 0")
        self.blobbiness = float(blobbiness)
        self.iso = float(iso)
        # k(s) / k(0) = exp(-beta s^2) = CUTOFF
        self.support = math.sqrt(math.log(1.0 / CUTOFF) / self.blobbiness)

    def params(self):
        return {"blobbiness": self.blobbiness}

    def bind(self, iso):
        return GaussianKernel(self.blobbiness, iso)

    # The calibration is part of the field (values scale with T) though not of the scene
    # file (``params``): kernels bound to different thresholds are different kernels.
    def __eq__(self, other):
        return super().__eq__(other) and self.iso == other.iso

    def __hash__(self):
        return hash((super().__hash__(), self.iso))

    def value(self, s):
        s = np.asarray(s, dtype=np.float64)
        v = self.iso * np.exp(self.blobbiness * (1.0 - s * s))
        return np.where(s < self.support, v, 0.0)

    def derivative(self, s):
        s = np.asarray(s, dtype=np.float64)
        v = -2.0 * self.blobbiness * s * self.iso * np.exp(self.blobbiness * (1.0 - s * s))
        return np.where(s < self.support, v, 0.0)

    def _inverse_floor(self):
        return self.peak * CUTOFF

    def _inverse(self, y):
        return np.sqrt(1.0 - np.log(y / self.iso) / self.blobbiness)


class InversePowerKernel(Kernel):
    """Inverse power ``1 / (1 + s^k)``; ``k > 1``.

    The inverse-power field of a point source, ``D(r) = 1 / r^2`` in Bourke's
    account of blobby models [1]_, regularized so it is finite (and smooth)
    at the center: ``1 / (1 + (r/R)^k)`` is 1 at the center and 1/2 at
    ``r = R``, and decays like ``(R/r)^k``. For ``k = 2`` it is the square
    root of the Cauchy kernel of McCormack & Sherstyuk [2]_.

    References
    ----------
    .. [1] P. Bourke, "Implicit Surfaces (Metaballs, Blobbies, Soft
           Objects)," web article, 1997.
    .. [2] J. McCormack and A. Sherstyuk, "Creating and Rendering
           Convolution Surfaces," Computer Graphics Forum, vol. 17, no. 2,
           pp. 113-120, 1998.
    """

    name = "inverse_power"

    def __init__(self, exponent=2.0):
        if not (exponent > 1 and math.isfinite(exponent)):
            raise ValueError("exponent must be > 1")
        self.exponent = float(exponent)
        self.support = (1.0 / CUTOFF - 1.0) ** (1.0 / self.exponent)

    def params(self):
        return {"exponent": self.exponent}

    def value(self, s):
        s = np.asarray(s, dtype=np.float64)
        return np.where(s < self.support, 1.0 / (1.0 + s ** self.exponent), 0.0)

    def derivative(self, s):
        s = np.asarray(s, dtype=np.float64)
        k = self.exponent
        d = -k * s ** (k - 1.0) / (1.0 + s ** k) ** 2
        return np.where(s < self.support, d, 0.0)

    def _inverse_floor(self):
        return CUTOFF

    def _inverse(self, y):
        return (1.0 / y - 1.0) ** (1.0 / self.exponent)


class CauchyKernel(Kernel):
    """Cauchy kernel ``1 / (1 + s^2)^2`` (McCormack & Sherstyuk [1]_).

    Their ``h(r) = 1 / (1 + s^2 r^2)^2`` with width ``s = 1 / R``. Its
    integral along segments and over triangles has a closed form, which is
    why it is the kernel of choice for convolution surfaces.

    References
    ----------
    .. [1] J. McCormack and A. Sherstyuk, "Creating and Rendering
           Convolution Surfaces," Computer Graphics Forum, vol. 17, no. 2,
           pp. 113-120, 1998.
    """

    name = "cauchy"
    support = math.sqrt(1.0 / math.sqrt(CUTOFF) - 1.0)

    def value(self, s):
        s = np.asarray(s, dtype=np.float64)
        return np.where(s < self.support, 1.0 / (1.0 + s * s) ** 2, 0.0)

    def derivative(self, s):
        s = np.asarray(s, dtype=np.float64)
        return np.where(s < self.support, -4.0 * s / (1.0 + s * s) ** 3, 0.0)

    def _inverse_floor(self):
        return CUTOFF

    def _inverse(self, y):
        return np.sqrt(1.0 / np.sqrt(y) - 1.0)


KERNELS = {
    k.name: k
    for k in (
        BlenderKernel,
        WyvillKernel,
        NishimuraKernel,
        CubicKernel,
        BSplineKernel,
        SixthOrderKernel,
        GaussianKernel,
        InversePowerKernel,
        CauchyKernel,
    )
}


def make_kernel(name, **params):
    """Build a kernel from its scene-file name and parameters.

    Raises
    ------
    KeyError
        Unknown kernel name.
    ValueError, TypeError
        Bad parameters.
    """
    if isinstance(name, Kernel):
        return name
    cls = KERNELS[name]
    return cls(**params)
