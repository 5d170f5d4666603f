"""Blend nodes: combine child *densities* into one density.

All nodes here follow the engine convention (surface ``F = T``, inside
``F > T``, see ``docs/conventions.md``) and operate on the children's density
values directly:

=================  ====================================================
``sum``            ``F = sum F_i`` - the classic soft-object blend.
``max``            ``F = max F_i`` - union of skeletons (no blending).
``ricci``          Ricci's p-norm ``(sum F_i^p)^(1/p)`` (or its dual).
``super_elliptic`` Rockwood's super-elliptic blend of k children with a
                   thumbweight, and the improved gradient-angle variant.
=================  ====================================================

Sources: the sum of Blinn [1]_ and the Wyvills [2]_; the union of
distance surfaces and of skeletons as compared by Bloomenthal & Shoemake
[3]_; Ricci's p-norm [4]_; Rockwood's super-elliptic blend [5]_. Each node
cites its own.

References
----------
.. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
       Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
.. [2] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
.. [3] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
       Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
.. [4] A. Ricci, "A Constructive Geometry for Computer Graphics," The
       Computer Journal, vol. 16, no. 2, pp. 157-160, 1973.
.. [5] A. P. Rockwood, "The Displacement Method for Implicit Blending
       Surfaces in Solid Models," ACM Transactions on Graphics, vol. 8,
       no. 4, pp. 279-297, 1989.
"""

import math

import numpy as np

from ..choices import RICCI_MODE_CHOICES
from ..errors import ModelError
from ..field.bounds import intersection as box_intersection
from ..field.bounds import union as box_union
from ..field.node import operator_node
from ..field.validate import check_keys, get, get_number, get_string, join, number
from ..packed.blend import PackedBlend
from ..scene.registry import register
from .inner import (
    BlockValuesMixin,
    InnerNode,
    boxes_overlap,
    child_lipschitz,
    culled_evaluate,
    culled_hessians,
    culled_values,
    weighted_gradient,
)

#: Gradient magnitudes below this are treated as zero by the super-elliptic
#: blend's distance estimate (avoids 0/0 at skeleton centers and outside
#: compact supports; such points get ``P = +-(T - F) / GRAD_FLOOR``).
GRAD_FLOOR = 1e-12


def _stack(evals):
    v = np.stack([e[0] for e in evals])
    return v, [e[1] for e in evals]


@register
@operator_node("+")
class Sum(PackedBlend, BlockValuesMixin, InnerNode):
    """Sum of the children's fields, ``F = sum_i F_i``.

    The soft-object blend of Blinn [1]_, Nishimura et al. [2]_ and the
    Wyvills [3]_, and the weighted union of distance surfaces
    ``F = sum c_i F_i(r_i)`` of Bloomenthal & Shoemake [4]_ (the weights
    live in the children). Negative children subtract. Leaf children of one
    kind are evaluated together (:class:`..packed.blend.PackedBlend`).

    Parameters
    ----------
    children : sequence of Node

    References
    ----------
    .. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
           Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
    .. [2] H. Nishimura, M. Hirai, T. Kawai, T. Kawata, I. Shirakawa and
           K. Omura, "Object Modeling by Distribution Function and a Method
           of Image Generation," Trans. IECE Japan, vol. J68-D, no. 4, 1985
           (in Japanese).
    .. [3] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
           Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
    .. [4] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
           Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
    """

    type_name = "sum"
    blend = "sum"

    def lipschitz(self):
        ls = [child_lipschitz(c) for c in self.children]
        return None if any(v is None for v in ls) else float(sum(ls))

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children"})
        return cls(cls.read_children(d, path), name=d.get("name", ""))


@register
class Max(PackedBlend, BlockValuesMixin, InnerNode):
    """Maximum of the children's fields, ``F = max_i F_i``.

    The field of a union of skeletons, ``f(S, p) = max_s ...``, as in
    Bloomenthal & Shoemake [1]_: each point takes the field of its dominant
    child, giving a hard union with creases where children meet. Equal to
    the hard CSG union of the children. Leaf children of one kind are
    evaluated together (:class:`..packed.blend.PackedBlend`); ties go to the
    first child.

    References
    ----------
    .. [1] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
           Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
    """

    type_name = "max"
    blend = "max"

    def lipschitz(self):
        ls = [child_lipschitz(c) for c in self.children]
        return None if any(v is None for v in ls) else float(max(ls))

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children"})
        return cls(cls.read_children(d, path), name=d.get("name", ""))


@register
class Ricci(BlockValuesMixin, InnerNode):
    """Ricci's p-norm blend of non-negative densities.

    Ricci's smooth union and intersection [1]_. Written for densities
    (inside ``F > T``), the union is the p-norm and the intersection its dual:

    ``union:        F = (sum_i F_i^p)^(1/p)``
    ``intersection: F = (sum_i F_i^-p)^(-1/p)``

    Children are clamped to ``F_i >= 0`` first (the p-norm of densities).
    ``p = 1`` gives the sum (full soft blend); ``p -> inf`` gives ``max``
    (union) or ``min`` (intersection): the exponent dials the blend from soft
    to hard. Gradients are analytic: ``dF/dF_i = (F_i / F)^(p-1)`` (union),
    ``(F / F_i)^(p+1)`` (intersection).

    The blend is defined for densities, so it needs a threshold ``T > 0``
    (with ``T <= 0`` the clamped field would sit at ``T`` on the whole
    outside); binding it to ``T <= 0`` raises :class:`ModelError` naming the
    node. Use the CSG or super-elliptic nodes in signed-distance scenes.

    Parameters
    ----------
    children : sequence of Node
    exponent : float
        ``p >= 1``.
    mode : {"union", "intersection"}

    References
    ----------
    .. [1] A. Ricci, "A Constructive Geometry for Computer Graphics," The
           Computer Journal, vol. 16, no. 2, pp. 157-160, 1973.
    """

    type_name = "ricci"
    MODES = RICCI_MODE_CHOICES.names()

    def __init__(self, children, exponent=2.0, mode="union", name=""):
        super().__init__(children, name)
        if not (math.isfinite(exponent) and exponent >= 1):
            raise ValueError("exponent must be a finite number >= 1")
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {', '.join(self.MODES)}")
        self.exponent = float(exponent)
        self.mode = mode

    def params(self):
        return {"exponent": self.exponent, "mode": self.mode}

    def on_bind(self, iso):
        if not iso > 0:
            raise ModelError(getattr(self, "path", "") or "threshold",
                             f"the ricci blend works on densities and needs a threshold > 0, got {iso:g}")

    def _combine(self, v):
        """Blend of stacked child values ``v`` (n, N); returns ``(F, dF/dF_i)``."""
        p = self.exponent
        a = np.maximum(v, 0.0)
        if self.mode == "union":
            m = a.max(axis=0)
            safe = np.where(m > 0, m, 1.0)
            r = a / safe
            f = m * np.sum(r ** p, axis=0) ** (1.0 / p)
            w = np.where((v > 0) & (m > 0), (a / np.where(f > 0, f, 1.0)) ** (p - 1.0), 0.0)
            return f, w
        m = a.min(axis=0)
        pos = m > 0
        safe_a = np.where(a > 0, a, 1.0)
        r = np.where(pos, m, 0.0) / safe_a  # in [0, 1]: no overflow
        total = np.where(pos, np.sum(r ** p, axis=0), 1.0)  # >= 1 where pos
        f = np.where(pos, m * total ** (-1.0 / p), 0.0)
        w = np.where(pos, (f / safe_a) ** (p + 1.0), 0.0)
        return f, w

    def values(self, points):
        return self._combine(np.stack([culled_values(c, points) for c in self.children]))[0]

    def _combine_blocks(self, arrays):
        shape = arrays[0].shape
        return self._combine(np.stack([a.reshape(-1) for a in arrays]))[0].reshape(shape)

    def evaluate(self, points):
        v, grads = _stack([culled_evaluate(c, points) for c in self.children])
        f, w = self._combine(v)
        return f, weighted_gradient(list(w), grads)

    def support(self):
        boxes = [c.support() for c in self.children]
        return box_union(boxes) if self.mode == "union" else box_intersection(boxes)

    def bounds(self, level=None):
        level = self.iso if level is None else level
        if level < 0:
            return None
        if self.mode == "union":
            # max F_i <= F <= n^(1/p) max F_i
            sub = level / len(self.children) ** (1.0 / self.exponent)
            return box_union(c.bounds(sub) for c in self.children)
        return box_intersection(c.bounds(level) for c in self.children)  # F <= min F_i

    def interval(self, lo, hi):
        # The blend is non-decreasing in every child value.
        iv = [c.interval(lo, hi) for c in self.children]
        fmin = self._combine_ends(np.stack([a for a, _ in iv]))
        return fmin, self._combine_ends(np.stack([b for _, b in iv]))

    def _combine_ends(self, v):
        """:meth:`_combine` for interval ends, which may be infinite."""
        big = np.isposinf(v)
        if not big.any():
            return self._combine(v)[0]
        if self.mode == "union":
            return np.where(big.any(axis=0), np.inf, self._combine(np.where(big, 0.0, v))[0])
        # Infinite children drop out of sum F_i^-p; only all-infinite columns stay infinite.
        with np.errstate(invalid="ignore", divide="ignore"):
            f = self._combine(v)[0]
        return np.where(big.all(axis=0), np.inf, f)

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children", "exponent", "mode"})
        p = get_number(d, "exponent", path, 2.0, min=1.0)
        mode = get(d, "mode", path, "union")
        if mode not in cls.MODES:
            raise ModelError(join(path, "mode"), f"must be one of {', '.join(cls.MODES)}, got {mode!r}")
        node = cls(cls.read_children(d, path), p, mode, name=d.get("name", ""))
        node.path = path  # named by on_bind() if the model's threshold does not suit it
        return node


@register
class SuperElliptic(InnerNode):
    """Super-elliptic blend of k children with a thumbweight.

    Rockwood's super-elliptic blend [1]_ of ``k`` children, as used for
    skeletal primitives by Bloomenthal & Shoemake [2]_:

    ``B = 1 - sum_i [1 - P_i / r_i]_+^t``, surface ``B = 0``, inside ``B < 0``,

    where ``P_i`` is the algebraic distance to child ``i`` (negative inside),
    ``r_i`` its range of influence and ``t >= 1`` the thumbweight.

    **Density form used here.** Each child density is turned into a distance
    estimate ``P_i = (T - F_i) / |grad F_i|`` (exact for signed-distance
    children ``F_i = T - d_i``; first-order accurate near the surface of
    kernel children), then ``u_i = [1 - P_i / r_i]_+`` and

    ``F = T * (sum_i u_i^t)^(1/t)``.

    Then ``F = T  <=>  sum u_i^t = 1  <=>  B = 0`` and ``F > T <=> B < 0``:
    the same surface and inside as ``B`` above, expressed as a density
    so it nests under every other node. ``t = 1`` is the sum of the
    normalized linear densities ``T [1 - P_i/r_i]_+``; ``t -> inf`` tends to
    ``T max_i u_i``, the hard union. ``F >= 0``, and ``F = 0`` wherever no
    child is within its range.

    **Distance form.** ``T G`` (``G = (sum u_i^t)^(1/t)``) degenerates for a
    threshold ``T <= 0`` (signed-distance scenes use ``T = 0``), so there, or
    with ``output="distance"``, the node returns
    ``F = T + l (G - 1)``, ``l = min_i r_i``: the same surface and inside
    (``G = 1``), and for a lone distance child of range ``r`` exactly
    ``F = T - d``, a distance field that smooth CSG above can use. Far from
    every child it is ``T - l`` instead of 0 (no compact support).

    **Improved variant** (``improved=True``, the angle-diminished blend of
    Bloomenthal & Shoemake [2]_): each range becomes ``r_i (1 - cos theta)``,
    ``theta`` the angle between the two children's gradients, with
    ``cos theta`` clamped to ``[0, 1]`` so ranges never grow: tangent
    (parallel-gradient) contact gives the plain union, perpendicular or
    concave contact the full blend. It is defined for two primitives,
    so the improved node takes exactly two children (nest for more). The
    diminished range is floored at ``1e-6 r_i``.

    **Gradient.** Analytic chain rule through ``P_i`` and ``cos theta``; it
    needs each child's Hessian, taken from ``child.hessians`` (central
    differences of the child's analytic gradient, see
    :meth:`Node.hessians`). ``values`` needs only child values and gradients.

    **Culling.** Child ``i`` influences a point only where ``u_i > 0``, i.e.
    ``F_i > T - r_i |grad F_i|``. Its influence box is the child's support
    when it has one (for ``T > 0``), else ``child.bounds(T - r_i L_i)`` with
    ``L_i`` the child's ``lipschitz()`` bound; without either the blend is
    unbounded. ``interval`` (see :meth:`interval`) proves boxes empty where
    no child reaches and inside where a child is inside on the whole box.

    Parameters
    ----------
    children : sequence of Node
    radius : float or sequence of float
        Range(s) of influence ``r_i > 0`` (one per child, or one for all), in
        model length units.
    thumbweight : float
        ``t >= 1``.
    improved : bool
        Use the gradient-angle variant (exactly two children).
    output : {"auto", "distance"}
        ``"auto"``: density form ``T G`` when ``T > 0``, distance form
        otherwise; ``"distance"``: always the distance form.

    References
    ----------
    .. [1] A. P. Rockwood, "The Displacement Method for Implicit Blending
           Surfaces in Solid Models," ACM Transactions on Graphics, vol. 8,
           no. 4, pp. 279-297, 1989.
    .. [2] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
           Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
    """

    type_name = "super_elliptic"

    OUTPUTS = ("auto", "distance")

    def __init__(self, children, radius=0.25, thumbweight=2.0, improved=False, output="auto", name=""):
        super().__init__(children, name)
        r = np.atleast_1d(np.asarray(radius, dtype=np.float64))
        if r.ndim != 1 or len(r) not in (1, len(self.children)):
            raise ValueError(f"radius must be one number or one per child ({len(self.children)})")
        if not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError("radius must be finite and > 0")
        if not (math.isfinite(thumbweight) and thumbweight >= 1):
            raise ValueError("thumbweight must be a finite number >= 1")
        if improved and len(self.children) != 2:
            raise ValueError("the improved super-elliptic blend takes exactly 2 children")
        self._radius_input = r.tolist() if len(r) > 1 else float(r[0])
        self.radii = np.broadcast_to(r, (len(self.children),)).copy()
        self.thumbweight = float(thumbweight)
        self.improved = bool(improved)
        if output not in self.OUTPUTS:
            raise ValueError(f"output must be one of {', '.join(self.OUTPUTS)}")
        self.output = output

    def params(self):
        d = {"radius": self._radius_input, "thumbweight": self.thumbweight, "improved": self.improved}
        if self.output != "auto":
            d["output"] = self.output
        return d

    @property
    def distance_form(self):
        """True when the node returns ``T + l (G - 1)`` rather than ``T G``."""
        return self.output == "distance" or self.iso <= 0

    def _out(self, G):
        """Field value from ``G = (sum u_i^t)^(1/t)``, and ``dF/dG``."""
        if self.distance_form:
            ell = float(self.radii.min())
            return self.iso + ell * (G - 1.0), ell
        return self.iso * G, self.iso

    # -- core ------------------------------------------------------------
    def _terms(self, evals):
        """Per-child ``P_i``, ``|g_i|``, effective range and ``cos theta`` data."""
        T = self.iso
        v = np.stack([e[0] for e in evals])  # (n, N)
        g = np.stack([e[1] for e in evals])  # (n, N, 3)
        gn = np.linalg.norm(g, axis=2)
        gs = np.maximum(gn, GRAD_FLOOR)
        P = (T - v) / gs
        r = np.repeat(self.radii[:, None], v.shape[1], axis=1)
        cos = None
        if self.improved:
            gh = g / gs[:, :, None]
            raw = np.einsum("nj,nj->n", gh[0], gh[1])
            cos = np.clip(raw, 0.0, 1.0)
            r = r * np.maximum(1.0 - cos, 1e-6)[None, :]
            active = (raw > 0.0) & (raw < 1.0 - 1e-6) & (gn[0] > GRAD_FLOOR) & (gn[1] > GRAD_FLOOR)
            cos = (cos, active, gh)
        return v, g, gn, gs, P, r, cos

    def _blend(self, u):
        t = self.thumbweight
        m = u.max(axis=0)
        safe = np.where(m > 0, m, 1.0)
        G = m * np.sum((u / safe) ** t, axis=0) ** (1.0 / t)
        return G

    def values(self, points):
        v, g, gn, gs, P, r, _ = self._terms([culled_evaluate(c, points) for c in self.children])
        u = np.maximum(1.0 - P / r, 0.0)
        return self._out(self._blend(u))[0]

    def evaluate(self, points):
        T, t = self.iso, self.thumbweight
        v, g, gn, gs, P, r, cos = self._terms([culled_evaluate(c, points) for c in self.children])
        u = np.maximum(1.0 - P / r, 0.0)
        G = self._blend(u)
        n, N = v.shape
        H = np.stack([culled_hessians(c, points) for c in self.children])  # (n, N, 3, 3)
        ok = gn > GRAD_FLOOR
        ghat = g / gs[:, :, None]
        # grad |g| = H g / |g|;  grad P = -g/|g| - (T - F) H g / |g|^3
        Hg = np.einsum("inab,inb->ina", H, g)
        dP = -ghat - ((T - v) / gs ** 3)[:, :, None] * Hg
        dP = np.where(ok[:, :, None], dP, 0.0)
        du = -dP / r[:, :, None]
        if cos is not None:
            c, active, gh = cos
            # grad cos = (I - h1 h1^T) H1 h2 / |g1| + (I - h2 h2^T) H2 h1 / |g2|
            dc = np.zeros((N, 3))
            for i, j in ((0, 1), (1, 0)):
                Hh = np.einsum("nab,nb->na", H[i], gh[j])
                proj = Hh - gh[i] * np.einsum("na,na->n", gh[i], Hh)[:, None]
                dc += proj / gs[i][:, None]
            dc = np.where(active[:, None], dc, 0.0)
            # u = 1 - P / (r0 (1 - c)):  du/dc = -P r0 / r^2 ... with r = r0 (1 - c)
            for i in range(n):
                du[i] += (-(P[i] * self.radii[i]) / r[i] ** 2)[:, None] * dc
        du = np.where((u > 0)[:, :, None], du, 0.0)
        safe = np.where(G > 0, G, 1.0)
        w = np.where(G > 0, (u / safe) ** (t - 1.0), 0.0)  # dG/du_i
        F, dFdG = self._out(G)
        return F, dFdG * np.einsum("in,ina->na", w, du)

    # -- culling ----------------------------------------------------------
    def _influence_boxes(self):
        out = []
        for c, r in zip(self.children, self.radii):
            box = c.support() if self.iso > 0 else None
            if box is None:
                lip = child_lipschitz(c)
                box = None if lip is None else c.bounds(self.iso - r * lip)
            out.append(box)
        return out

    def support(self):
        if self.distance_form:
            return None  # F = T - l far away
        return box_union(self._influence_boxes())

    def bounds(self, level=None):
        level = self.iso if level is None else level
        # G >= 0 everywhere and G = 0 outside every influence box.
        g_min = self._out(0.0)[0]  # the value where no child reaches
        return box_union(self._influence_boxes()) if level >= g_min else None

    def interval(self, lo, hi):
        """Conservative range of ``F`` over boxes.

        Child ``i`` reaches a box (``u_i > 0``) only if the box meets its
        influence box and ``max F_i > T - r_i L_i`` (``L_i`` its Lipschitz
        bound, when known). Where ``min F_i > T`` the child is inside on the
        whole box, so ``P_i < 0`` and ``u_i > 1``; with ``L_i`` known,
        ``u_i >= 1 + (min F_i - T) / (L_i r_i)`` (the diminished ranges of the
        improved variant only raise ``u_i`` there). ``G >= max_i u_i``.
        """
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        T = self.iso
        hit = np.zeros(len(lo), dtype=bool)
        g_lo = np.zeros(len(lo))
        for c, r, box in zip(self.children, self.radii, self._influence_boxes()):
            near = boxes_overlap(lo, hi, box)
            if not near.any():
                continue
            a, b = c.interval(lo, hi)
            lip = child_lipschitz(c)
            if lip is not None and lip > 0:
                near &= b > T - r * lip
                u_lo = np.where(a > T, 1.0 + (a - T) / (lip * r), 0.0)
            else:
                u_lo = np.where(a > T, 1.0, 0.0)
            hit |= near
            g_lo = np.maximum(g_lo, u_lo)
        floor = self._out(0.0)[0]
        return self._out(g_lo)[0], np.where(hit, np.inf, floor)

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children", "radius", "thumbweight", "improved", "output"})
        children = cls.read_children(d, path)
        rv = get(d, "radius", path, 0.25)
        rp = join(path, "radius")
        if isinstance(rv, list):
            if len(rv) != len(children):
                raise ModelError(rp, f"has {len(rv)} values but there are {len(children)} children")
            radius = [number(x, join(rp, i), positive=True) for i, x in enumerate(rv)]
        else:
            radius = number(rv, rp, positive=True)
        t = get_number(d, "thumbweight", path, 2.0, min=1.0)
        improved = get(d, "improved", path, False)
        if not isinstance(improved, bool):
            raise ModelError(join(path, "improved"), "must be true or false")
        if improved and len(children) != 2:
            raise ModelError(join(path, "children"), "the improved super-elliptic blend takes exactly "
                             f"2 children, got {len(children)}")
        output = get_string(d, "output", path, "auto", choices=cls.OUTPUTS)
        return cls(children, radius, t, improved, output, name=d.get("name", ""))


# -- composable API -------------------------------------------------------
def _nodes(nodes):
    if len(nodes) == 1 and isinstance(nodes[0], (list, tuple)):
        return list(nodes[0])
    return list(nodes)


def blend_sum(*nodes):
    """Soft blend ``sum(F_i)`` of nodes (``a + b``)."""
    return Sum(_nodes(nodes))


def blend_max(*nodes):
    """Union of skeletons ``max(F_i)``."""
    return Max(_nodes(nodes))


def ricci(*nodes, exponent=2.0, mode="union"):
    """Ricci p-norm blend of nodes."""
    return Ricci(_nodes(nodes), exponent, mode)


def super_elliptic(*nodes, radius=0.25, thumbweight=2.0, improved=False, output="auto"):
    """Super-elliptic blend of nodes."""
    return SuperElliptic(_nodes(nodes), radius, thumbweight, improved, output)
