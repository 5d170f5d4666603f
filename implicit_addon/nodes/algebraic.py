"""Algebraic primitives: quadric, sphere, torus, superellipsoid, half-space.

These are *signed-distance style* nodes (``docs/conventions.md``): each
computes a signed distance ``d`` (negative inside) in its local frame and
returns ``F = T - d`` (``T`` the model threshold), so inside is ``F > T`` and
``F - T`` is a length near the surface. Where ``d`` is only an estimate
the sign is still exact, so classification is exact.

Sources: Barr's superquadrics [1]_; Taubin's first-order distance
``q / |grad q|`` [2]_; the exact torus distance as in Hart's sphere tracing
[3]_.

References
----------
.. [1] A. H. Barr, "Superquadrics and Angle-Preserving Transformations,"
       IEEE Computer Graphics and Applications, vol. 1, no. 1, pp. 11-23,
       1981.
.. [2] G. Taubin, "Estimation of Planar Curves, Surfaces, and Nonplanar
       Space Curves Defined by Implicit Equations with Applications to Edge
       and Range Image Segmentation," IEEE Transactions on Pattern Analysis
       and Machine Intelligence, vol. 13, no. 11, pp. 1115-1138, 1991.
.. [3] J. C. Hart, "Sphere Tracing: A Geometric Method for the Antialiased
       Ray Tracing of Implicit Surfaces," The Visual Computer, vol. 12,
       no. 10, pp. 527-545, 1996.
"""

import numpy as np

from ..errors import ModelError
from ..field import validate as V
from ..field.bounds import Box
from ..field.node import Primitive, as_points
from ..scene.registry import register

_GREY = (0.8, 0.8, 0.8, 1.0)
_KEYS = {"transform", "color", "material"}


def _positive(v, what):
    v = float(v)
    if not (v > 0 and np.isfinite(v)):
        raise ValueError(f"{what} must be > 0")
    return v


def _abs_range(lo, hi):
    """Per-axis range of ``|x|`` over ``[lo, hi]``: ``(near, far)``."""
    near = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    far = np.maximum(np.abs(lo), np.abs(hi))
    return near, far


class AlgebraicPrimitive(Primitive):
    """Base: subclasses implement ``distance(p) -> (d, grad d)`` and ``distance_range``."""

    type_name = "algebraic"

    #: Lipschitz constant of ``d`` in the local frame (``None`` = unknown).
    local_lipschitz = None

    def distance(self, p):
        raise NotImplementedError

    def lipschitz(self):
        """Upper bound of ``|grad F|`` in world units, or ``None``."""
        lip = self.local_lipschitz
        return None if lip is None else lip * self._inv_norm

    def distance_range(self, lo, hi):
        """Conservative ``(dmin, dmax)`` of ``d`` over local boxes."""
        n = len(lo)
        return np.full(n, -np.inf), np.full(n, np.inf)

    def local_box(self, delta):
        """Local box holding ``{d < delta}`` (``None`` = unbounded)."""
        return None

    def local_evaluate(self, points):
        d, g = self.distance(as_points(points))
        return self.iso - d, -g

    def local_bounds(self, level):
        return self.local_box(self.iso - float(level))

    def local_interval(self, lo, hi):
        dmin, dmax = self.distance_range(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        return self.iso - dmax, self.iso - dmin

    def _common_dict(self):
        d = {}
        if not self._identity:
            d["transform"] = self.transform.tolist()
        d["color"] = list(self.color)
        d["material"] = self.material
        if self.name:
            d["name"] = self.name
        return d


@register
class Sphere(AlgebraicPrimitive):
    """Sphere ``|p - c| = r`` with the exact signed distance ``|p - c| - r``.

    Scene type ``"sphere"``: ``radius``, ``center`` (optional, [0, 0, 0]),
    ``transform``, ``color``, ``material``, ``name``.
    """

    type_name = "sphere"
    local_lipschitz = 1.0  # exact signed distance

    def __init__(self, radius=1.0, center=(0.0, 0.0, 0.0), transform=None, color=_GREY, material=0,
                 name=""):
        super().__init__(transform, color, material, name)
        self.radius = _positive(radius, "radius")
        self.center = np.asarray(center, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(self.center)):
            raise ValueError("center must be finite")

    def distance(self, p):
        x = p - self.center
        r = np.linalg.norm(x, axis=1)
        return r - self.radius, x / np.where(r > 0, r, 1.0)[:, None]

    def distance_range(self, lo, hi):
        near, far = _abs_range(lo - self.center, hi - self.center)
        return np.linalg.norm(near, axis=1) - self.radius, np.linalg.norm(far, axis=1) - self.radius

    def local_box(self, delta):
        r = self.radius + delta
        if r <= 0:
            return Box.empty()
        return Box(self.center - r, self.center + r)

    def describe(self):
        return f"sphere (r={self.radius:g})"

    def to_dict(self):
        d = {"type": self.type_name, "radius": self.radius, "center": self.center.tolist()}
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, _KEYS | {"radius", "center"})
        return V.construct(cls, path, V.get_number(d, "radius", path, 1.0, positive=True),
                      V.get_vec3(d, "center", path, np.zeros(3)), **V.get_primitive_fields(d, path))


@register
class Torus(AlgebraicPrimitive):
    """Torus around the local z axis, exact signed distance.

    ``d = |(sqrt(x^2 + y^2) - R, z)| - r``, the torus distance of Hart's
    sphere tracing [1]_: the distance to the core circle minus the tube
    radius, exact also for spindle tori ``r > R``.

    Scene type ``"torus"``: ``major_radius`` (R), ``minor_radius`` (r) and
    the common fields.

    References
    ----------
    .. [1] J. C. Hart, "Sphere Tracing: A Geometric Method for the
           Antialiased Ray Tracing of Implicit Surfaces," The Visual
           Computer, vol. 12, no. 10, pp. 527-545, 1996.
    """

    type_name = "torus"
    local_lipschitz = 1.0  # exact signed distance

    def __init__(self, major_radius=1.0, minor_radius=0.25, transform=None, color=_GREY, material=0,
                 name=""):
        super().__init__(transform, color, material, name)
        self.major_radius = _positive(major_radius, "major_radius")
        self.minor_radius = _positive(minor_radius, "minor_radius")

    def distance(self, p):
        rho = np.hypot(p[:, 0], p[:, 1])
        u = rho - self.major_radius
        z = p[:, 2]
        t = np.hypot(u, z)
        ts = np.where(t > 0, t, 1.0)
        rs = np.where(rho > 0, rho, 1.0)
        g = np.stack([u / ts * p[:, 0] / rs, u / ts * p[:, 1] / rs, z / ts], axis=1)
        return t - self.minor_radius, g

    def distance_range(self, lo, hi):
        # The exact distance is 1-Lipschitz: d(c) -+ half diagonal.
        c = 0.5 * (lo + hi)
        h = 0.5 * np.linalg.norm(hi - lo, axis=1)
        d = self.distance(c)[0]
        return d - h, d + h

    def local_box(self, delta):
        r = self.minor_radius + delta
        if r <= 0:
            return Box.empty()
        e = self.major_radius + r
        return Box([-e, -e, -r], [e, e, r])

    def describe(self):
        return f"torus (R={self.major_radius:g}, r={self.minor_radius:g})"

    def rest_chart(self, rest, elements):
        """``(u, v)``: the angle around the main axis and the angle around the tube, each / 2 pi."""
        r = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
        rho = np.hypot(r[:, 0], r[:, 1])
        two_pi = 2.0 * np.pi
        return np.stack([np.mod(np.arctan2(r[:, 1], r[:, 0]) / two_pi, 1.0),
                         np.mod(np.arctan2(r[:, 2], rho - self.major_radius) / two_pi, 1.0)], axis=1)

    def to_dict(self):
        d = {"type": self.type_name, "major_radius": self.major_radius, "minor_radius": self.minor_radius}
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, _KEYS | {"major_radius", "minor_radius"})
        return V.construct(cls, path, V.get_number(d, "major_radius", path, 1.0, positive=True),
                           V.get_number(d, "minor_radius", path, 0.25, positive=True),
                           **V.get_primitive_fields(d, path))


@register
class Superellipsoid(AlgebraicPrimitive):
    """Barr's superellipsoid with radii ``(a, b, c)`` and exponents ``e1``, ``e2``.

    Inside-outside function (Barr 1981)::

        f = ((|x|/a)^(2/e2) + (|y|/b)^(2/e2))^(e2/e1) + (|z|/c)^(2/e1)

    ``f < 1`` inside. ``g = f^(e1/2)`` is homogeneous of degree 1 (``g(t p) =
    t g(p)``; evaluated on ``p / max_i(|p_i| / a_i)`` so no power overflows).
    Distance estimate, sign-exact always:

    * ``max(e1, e2) <= 2`` (ellipsoids, boxy shapes, cylinders, up to the
      octahedron): the first-order (Taubin) distance ``d = (g - 1) / |grad g|``,
      as for quadrics: unit gradient on the surface, so ``F - T`` is the
      distance to first order whatever the radii (``|p| - r`` exactly for a
      sphere). Its gradient uses the analytic Hessian of ``g``.
    * ``max(e1, e2) > 2`` (pinched stars, cusps along the axes where
      ``|grad g|`` is unbounded): the radial scale ``d = r_min (g - 1)``,
      ``r_min = min(a, b, c)``.

    ``e1 = e2 = 1`` is the ellipsoid ``x^2/a^2 + y^2/b^2 + z^2/c^2 = 1``;
    exponents below 1 give boxy shapes, 2 a diamond (octahedron), above 2
    pinched stars. Bounds and intervals use ``|grad g| >= 1 / |(a, b, c)|``
    (Euler: ``p . grad g = g``) and, for exponents <= 2,
    ``|grad g| <= |(1/a, 1/b, 1/c)|`` (derived here from the exponents).

    Scene type ``"superellipsoid"``: ``radii`` ([a, b, c]), ``e1``
    (north-south exponent), ``e2`` (east-west exponent), each in [0.02, 10],
    and the common fields.
    """

    type_name = "superellipsoid"

    def __init__(self, radii=(1.0, 1.0, 1.0), e1=1.0, e2=1.0, transform=None, color=_GREY, material=0,
                 name=""):
        super().__init__(transform, color, material, name)
        r = np.asarray(radii, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError("radii must be 3 numbers > 0")
        for v, nm in ((e1, "e1"), (e2, "e2")):
            if not (np.isfinite(v) and 0.02 <= v <= 10.0):
                raise ValueError(f"{nm} must be in [0.02, 10]")
        self.radii, self.e1, self.e2 = r, float(e1), float(e2)
        self._rmin = float(r.min())
        self.taubin = max(self.e1, self.e2) <= 2.0
        self._gmin = 1.0 / float(np.linalg.norm(r))
        self._gmax = float(np.linalg.norm(1.0 / r)) if self.taubin else np.inf

    def gauge(self, u, hessian=False):
        """``g``, ``dg/du`` (and ``d2g/du2`` (K, 3, 3)) at ``u = |p_i| / a_i`` (K, 3)."""
        m = u.max(axis=1)
        ms = np.where(m > 0, m, 1.0)
        x = u / ms[:, None]  # max component 1, so f >= 1 below
        e1, e2 = self.e1, self.e2
        n2, n1, me, h = 2 / e2, 2 / e1, e2 / e1, e1 / 2
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            P = np.stack([x[:, 0] ** n2, x[:, 1] ** n2, x[:, 2] ** n1], axis=1)
            ex = np.array([n2, n2, n1])
            pos = x > 0
            dP = np.where(pos, ex * P / np.where(pos, x, 1.0), 0.0)
            S = P[:, 0] + P[:, 1]
            f = S ** me + P[:, 2]
            Sm1 = np.where(S > 0, S ** (me - 1), 0.0)
            fi = np.stack([me * Sm1 * dP[:, 0], me * Sm1 * dP[:, 1], dP[:, 2]], axis=1)
            g = m * f ** h
            gi = (h * f ** (h - 1))[:, None] * fi
        gi[m == 0] = 0.0
        g = np.where(m > 0, g, 0.0)
        if not hessian:
            return g, gi
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ddP = np.where(pos, ex * (ex - 1) * P / np.where(pos, x, 1.0) ** 2, 0.0)
            Sm2 = np.where(S > 0, S ** (me - 2), 0.0)
            fij = np.zeros((len(u), 3, 3))
            for i in range(2):
                for j in range(2):
                    fij[:, i, j] = me * (me - 1) * Sm2 * dP[:, i] * dP[:, j]
                fij[:, i, i] += me * Sm1 * ddP[:, i]
            fij[:, 2, 2] = ddP[:, 2]
            H = (h * (h - 1) * f ** (h - 2))[:, None, None] * fi[:, :, None] * fi[:, None, :] \
                + (h * f ** (h - 1))[:, None, None] * fij
            H = H / ms[:, None, None]  # the Hessian is homogeneous of degree -1
        H[~np.isfinite(H)] = 0.0  # curvature singularities on the coordinate planes (measure zero)
        H[m == 0] = 0.0
        return g, gi, H

    def distance(self, p):
        u = np.abs(p) / self.radii
        sa = np.sign(p) / self.radii
        if not self.taubin:
            g, dg = self.gauge(u)
            return self._rmin * (g - 1.0), self._rmin * dg * sa
        g, dg, H = self.gauge(u, hessian=True)
        G = dg * sa  # grad_p g
        Hp = H * sa[:, :, None] * sa[:, None, :]
        n = np.maximum(np.linalg.norm(G, axis=1), self._gmin)
        d = (g - 1.0) / n
        hg = np.einsum("kij,kj->ki", Hp, G)
        grad = G / n[:, None] - ((g - 1.0) / n ** 3)[:, None] * hg
        return d, grad

    def distance_range(self, lo, hi):
        # g increases with every |p_i|: its range over a box is exact at two corners.
        near, far = _abs_range(lo, hi)
        gl = self.gauge(near / self.radii)[0] - 1.0
        gh = self.gauge(far / self.radii)[0] - 1.0
        if not self.taubin:
            return self._rmin * gl, self._rmin * gh
        # d = (g - 1) / |grad g| with gmin <= |grad g| <= gmax.
        with np.errstate(divide="ignore", invalid="ignore"):
            dlo = np.where(gl >= 0, gl / self._gmax, gl / self._gmin)
            dhi = np.where(gh >= 0, gh / self._gmin, gh / self._gmax)
        return dlo, dhi

    def local_box(self, delta):
        # g >= |p_i| / a_i; d < delta gives g < 1 + delta * (r_min, or the |grad g| bound).
        if self.taubin:
            t = 1.0 + delta * (self._gmax if delta > 0 else self._gmin)
        else:
            t = 1.0 + delta / self._rmin
        if t <= 0:
            return Box.empty()
        return Box(-t * self.radii, t * self.radii)

    def describe(self):
        a, b, c = self.radii
        return f"superellipsoid (radii {a:g}, {b:g}, {c:g}, e1={self.e1:g}, e2={self.e2:g})"

    def to_dict(self):
        d = {"type": self.type_name, "radii": self.radii.tolist(), "e1": self.e1, "e2": self.e2}
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, _KEYS | {"radii", "e1", "e2"})
        r = V.get_array(d, "radii", path, (3,), positive=True) if "radii" in d else np.ones(3)
        e1 = V.get_number(d, "e1", path, 1.0, min=0.02, max=10.0)
        e2 = V.get_number(d, "e2", path, 1.0, min=0.02, max=10.0)
        return V.construct(cls, path, r, e1, e2, **V.get_primitive_fields(d, path))


@register
class Quadric(AlgebraicPrimitive):
    """General quadric ``q(p) = P^T Q P`` (``P = (x, y, z, 1)``), inside ``q < 0``.

    Coefficients in the usual layout: ``A x^2 + B y^2 + C z^2 + 2D xy + 2E xz +
    2F yz + 2G x + 2H y + 2J z + K`` with
    ``Q = [[A, D, E, G], [D, B, F, H], [E, F, C, J], [G, H, J, K]]``.
    Distance: Taubin's first-order estimate ``d = q / |grad q|`` [1]_, exact on
    the surface to first order, sign-exact everywhere, invariant to scaling
    the coefficients; ``|grad q|`` is floored at ``1e-12`` (the center of a
    sphere gets a huge, correctly signed value). Gradient analytic:
    ``grad d = grad q / |grad q| - q H grad q / |grad q|^3`` with
    ``H = 2 Q_3`` the Hessian. Ellipsoids get a bounding box
    (:meth:`local_box`); other quadrics are unbounded (``bounds`` is ``None``).

    Scene type ``"quadric"``: ``coefficients`` (10 numbers A..K) *or*
    ``matrix`` (4x4 symmetric), and the common fields.

    References
    ----------
    .. [1] G. Taubin, "Estimation of Planar Curves, Surfaces, and Nonplanar
           Space Curves Defined by Implicit Equations with Applications to
           Edge and Range Image Segmentation," IEEE Transactions on Pattern
           Analysis and Machine Intelligence, vol. 13, no. 11,
           pp. 1115-1138, 1991.
    """

    type_name = "quadric"

    def __init__(self, matrix=None, coefficients=None, transform=None, color=_GREY, material=0, name=""):
        super().__init__(transform, color, material, name)
        if (matrix is None) == (coefficients is None):
            raise ValueError("give either matrix or coefficients")
        if coefficients is not None:
            matrix = self.matrix_from_coefficients(coefficients)
        q = np.asarray(matrix, dtype=np.float64)
        if q.shape != (4, 4) or not np.all(np.isfinite(q)):
            raise ValueError("matrix must be a finite 4x4 array")
        if not np.allclose(q, q.T, rtol=1e-12, atol=1e-12 * np.abs(q).max()):
            raise ValueError("matrix must be symmetric")
        if not np.any(q[:3, :3]) and not np.any(q[:3, 3]):
            raise ValueError("quadric has no x, y, z terms (constant function)")
        self.matrix = 0.5 * (q + q.T)
        self._A = self.matrix[:3, :3]
        self._b = self.matrix[:3, 3]
        self._c = self.matrix[3, 3]
        self._hnorm = 2.0 * float(np.linalg.norm(self._A, 2))

    @staticmethod
    def matrix_from_coefficients(c):
        c = np.asarray(c, dtype=np.float64).reshape(-1)
        if len(c) != 10:
            raise ValueError("coefficients must be 10 numbers A, B, C, D, E, F, G, H, J, K")
        A, B, C, D, E, F, G, H, J, K = c
        return np.array([[A, D, E, G], [D, B, F, H], [E, F, C, J], [G, H, J, K]])

    @property
    def coefficients(self):
        m = self.matrix
        return [m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2], m[0, 3], m[1, 3], m[2, 3], m[3, 3]]

    def quadric(self, p):
        """``q(p)`` and ``grad q``."""
        ap = p @ self._A
        q = np.einsum("ki,ki->k", ap, p) + 2.0 * p @ self._b + self._c
        return q, 2.0 * (ap + self._b)

    def distance(self, p):
        q, gq = self.quadric(p)
        n = np.maximum(np.linalg.norm(gq, axis=1), 1e-12)
        hg = 2.0 * gq @ self._A
        grad = gq / n[:, None] - (q / n ** 3)[:, None] * hg
        return q / n, grad

    def distance_range(self, lo, hi):
        # q(c + v) = q(c) + grad q(c).v + v^T A v with |v_i| <= e_i.
        c = 0.5 * (lo + hi)
        e = 0.5 * (hi - lo)
        q, gq = self.quadric(c)
        lin = np.einsum("ki,ki->k", np.abs(gq), e)
        quad = np.einsum("ki,ij,kj->k", e, np.abs(self._A), e)
        qlo, qhi = q - lin - quad, q + lin + quad
        gn = np.linalg.norm(gq, axis=1)
        spread = self._hnorm * np.linalg.norm(e, axis=1)  # |grad q(p) - grad q(c)| <= |H| |v|
        gmin = np.maximum(gn - spread, 0.0)
        gmax = gn + spread
        with np.errstate(divide="ignore", invalid="ignore"):
            dlo = np.where(qlo > 0, qlo / gmax, np.where(gmin > 0, qlo / gmin, -np.inf))
            dhi = np.where(qhi < 0, qhi / gmax, np.where(gmin > 0, qhi / gmin, np.inf))
        dlo = np.where(qlo == 0, 0.0, dlo)
        dhi = np.where(qhi == 0, 0.0, dhi)
        return dlo, dhi

    def local_box(self, delta):
        """Box of ``{q / |grad q| < delta}`` for ellipsoids (``A`` positive definite), else ``None``.

        With ``q = (p - m)^T A (p - m) - kappa`` (``m = -A^-1 b``,
        ``kappa = b^T A^-1 b - c``): for ``delta <= 0`` the set lies in the
        ellipsoid ``q < 0``, whose box has half-sizes
        ``sqrt(kappa (A^-1)_ii)``; for ``delta > 0``, ``q < 2 delta |A y|`` and
        ``q >= lmin |y|^2 - kappa`` bound ``|y|`` by the positive root of
        ``lmin r^2 - 2 delta lmax r - kappa``.
        """
        lam = np.linalg.eigvalsh(self._A)
        if lam[0] <= 1e-12 * max(abs(lam[-1]), 1e-300):
            return None
        ainv = np.linalg.inv(self._A)
        m = -ainv @ self._b
        kappa = float(self._b @ ainv @ self._b - self._c)
        if delta <= 0:
            if kappa <= 0:
                return Box.empty()
            h = np.sqrt(kappa * np.diag(ainv))
            return Box(m - h, m + h)
        disc = (delta * lam[-1]) ** 2 + lam[0] * kappa
        if disc < 0:
            return Box.empty()
        r = (delta * lam[-1] + np.sqrt(disc)) / lam[0]
        return Box(m - r, m + r)

    def describe(self):
        return "quadric (" + ", ".join(f"{v:g}" for v in self.coefficients) + ")"

    def to_dict(self):
        d = {"type": self.type_name, "coefficients": [float(v) for v in self.coefficients]}
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, _KEYS | {"coefficients", "matrix"})
        if ("coefficients" in d) == ("matrix" in d):
            raise ModelError(V.join(path, "coefficients"), "give either 'coefficients' (10 numbers) "
                             "or 'matrix' (4x4), not both or neither")
        if "matrix" in d:
            m = V.get_array(d, "matrix", path, (4, 4))
            bad = np.abs(m - m.T) > 1e-12 * max(np.abs(m).max(), 1e-300)
            if bad.any():
                i, j = np.argwhere(bad)[0]
                raise ModelError(f"{V.join(path, 'matrix')}[{i}][{j}]",
                                 f"must equal matrix[{j}][{i}] (Q is symmetric)")
            return V.construct(cls, path, matrix=m, **V.get_primitive_fields(d, path))
        c = V.get_array(d, "coefficients", path, (10,))
        if not np.any(c[:9]):
            raise ModelError(V.join(path, "coefficients"), "has no x, y, z terms (constant function)")
        return V.construct(cls, path, coefficients=c, **V.get_primitive_fields(d, path))


@register
class HalfSpace(AlgebraicPrimitive):
    """Half-space ``n . p < offset`` with the exact signed distance ``n . p - offset``.

    ``n`` is normalized, so ``offset`` is the plane's distance from the
    origin along it. Scene type ``"halfspace"``: ``normal`` ([x, y, z],
    nonzero), ``offset`` (default 0) and the common fields.
    """

    type_name = "halfspace"
    local_lipschitz = 1.0  # exact signed distance

    def __init__(self, normal=(0.0, 0.0, 1.0), offset=0.0, transform=None, color=_GREY, material=0,
                 name=""):
        super().__init__(transform, color, material, name)
        n = np.asarray(normal, dtype=np.float64).reshape(3)
        ln = np.linalg.norm(n)
        if not (np.isfinite(ln) and ln > 0):
            raise ValueError("normal must be a finite nonzero vector")
        self._normal_in = n  # as given (kept for to_dict)
        self.normal = n / ln
        self.offset = float(offset)
        if not np.isfinite(self.offset):
            raise ValueError("offset must be finite")

    def distance(self, p):
        return p @ self.normal - self.offset, np.broadcast_to(self.normal, p.shape).copy()

    def distance_range(self, lo, hi):
        c = 0.5 * (lo + hi) @ self.normal - self.offset
        e = 0.5 * (hi - lo) @ np.abs(self.normal)
        return c - e, c + e

    def rest_chart(self, rest, elements):
        """``(u, v)``: the rest point's coordinates along two fixed unit axes of the plane (unbounded)."""
        n = self.normal
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(a, n)  # (b, a) = (x, y) for the default normal +z
        r = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
        return np.stack([r @ b, r @ a], axis=1)

    def describe(self):
        n = self.normal
        return f"halfspace (n=({n[0]:g}, {n[1]:g}, {n[2]:g}), offset={self.offset:g})"

    def to_dict(self):
        d = {"type": self.type_name, "normal": self._normal_in.tolist(), "offset": self.offset}
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, _KEYS | {"normal", "offset"})
        n = V.get_vec3(d, "normal", path, np.array([0.0, 0.0, 1.0]))
        if not np.any(n):
            raise ModelError(V.join(path, "normal"), "must be a nonzero vector")
        offset = V.get_number(d, "offset", path, 0.0)
        return V.construct(cls, path, n, offset, **V.get_primitive_fields(d, path))
