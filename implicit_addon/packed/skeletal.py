"""Skeletal elements (segments, triangles, boxes) in both surface types.

The field of one skeletal leaf of weight ``w`` (see :mod:`..nodes.skeletons`
for the details) is

* distance surface [1]_: ``w k(min_e s_e)``, ``s_e = d_e(p) / R_e(p)`` the
  distance to element ``e`` over the radius interpolated at its nearest
  point (``combine = "min"``);
* convolution surface [2]_: ``w / (R^dim C) sum_e int_e lambda k(|p - u| / R) du``
  (``combine = "sum"``), exact closed forms of :mod:`..nodes.convolution`,
  ``R`` the leaf's kernel width.

Elements are stored in world space: a leaf whose transform is a similarity
(rotation, uniform scale ``c``, translation) has its skeleton mapped and its
radii and width scaled by ``c`` (distances scale by ``c``, so ``s`` and the
normalized integrals are unchanged); under any other transform the elements
keep the leaf's frame (``inv``, ``origin``), and points are mapped into it,
as :class:`..field.node.Primitive` does.

References
----------
.. [1] J. Bloomenthal and B. Wyvill, "Interactive Techniques for Implicit
       Modeling," Computer Graphics (1990 Symposium on Interactive 3D
       Graphics), vol. 24, no. 2, pp. 109-116, 1990.
.. [2] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
       Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
"""

from functools import partial

import numpy as np

from .. import jit
from ..jit import threads
from ..nodes import convolution as conv
from ..nodes import geometry
from .elements import Elements, row, runs

_GREY = (0.8, 0.8, 0.8, 1.0)
#: Fewest vertices whose gradients are split between threads (below, one thread is faster).
GRADIENT_SPLIT = 8_192
_EYE3, _EYE4 = np.eye(3), np.eye(4)


def similarity_scale(transform):
    """``c`` if the 4x4 ``transform``'s linear part is ``c`` times a rotation, else None."""
    a = np.asarray(transform, dtype=np.float64)[:3, :3]
    m = a.T @ a
    c2 = (m[0, 0] + m[1, 1] + m[2, 2]) / 3.0
    if c2 > 0 and np.abs(m - c2 * _EYE3).max() <= 1e-12 * c2:
        return float(np.sqrt(c2))
    return None


def leaf_frame(transform, n):
    """``(map, scale, inv, origin)`` placing a leaf's ``n`` elements in world space.

    ``map(points)`` sends local skeleton points to where the elements keep
    them (world for a similarity, the local frame otherwise), ``scale``
    multiplies lengths (radii, widths), ``inv``/``origin`` are the per-element
    frames (None for a similarity).
    """
    m = np.asarray(transform, dtype=np.float64)
    if not (m != _EYE4).any():
        return (lambda x: x), 1.0, None, None
    c = similarity_scale(m)
    if c is not None:
        a, t = m[:3, :3], m[:3, 3]
        return (lambda x: x @ a.T + t), c, None, None
    inv = np.broadcast_to(np.linalg.inv(m[:3, :3]), (n, 3, 3)).copy()
    origin = np.broadcast_to(m[:3, 3], (n, 3)).copy()
    return (lambda x: x), 1.0, inv, origin


def _mapped(leaf):
    """Whether a leaf's elements were mapped to world space (a similarity, :func:`leaf_frame`),
    rather than kept in its own frame."""
    return not leaf._identity and getattr(leaf, "_world_elements", False) and \
        similarity_scale(leaf.transform) is not None


def kernel_key(kernel):
    return (kernel.name, tuple(sorted(kernel.params().items())), getattr(kernel, "iso", None))


class SkeletalElements(Elements):
    """Common part of skeletal kinds: the two surface types, intervals, attributes.

    Subclasses implement ``distance(q, e, gradient, cull)`` (``(d, grad d,
    R, grad R)`` in the elements' frame), ``convolve(q, e, gradient)``
    (unnormalized integral and gradient), ``skeleton_boxes()`` (per-element
    boxes of the skeleton itself, in the frame) and ``measure()`` (length or
    area).

    Shared: ``kernel``, ``surface``, ``profile`` (convolution), ``dim``.
    Per element: ``rmin``, ``rmax`` (radius range at its vertices), ``R``
    (kernel width, convolution). Per leaf: ``weight``, ``colors``,
    ``materials``.
    """

    leaf_fields = ("weight", "colors", "materials")
    dim = 1

    @property
    def kernel(self):
        return self.shared["kernel"]

    @property
    def surface(self):
        return self.shared["surface"]

    @property
    def profile(self):
        return self.shared.get("profile")

    def key(self):
        return (type(self), self.surface, kernel_key(self.kernel))

    def derive(self):
        self.combine = "min" if self.surface == "distance" else "sum"
        lo, hi = self.skeleton_boxes()
        if self.surface == "convolution":
            grow = self.R * self.profile.support
            prof = self.profile
            cn = prof.line_norm if self.dim == 1 else prof.plane_norm
            self.coef = self.weight[self.leaf] / (self.R ** self.dim * cn)
            lam = np.zeros(self.n_leaves)
            np.maximum.at(lam, self.leaf, self.rmax / self.R)
            self.lam = lam[self.leaf]  # largest density r / width of the element's leaf
        else:
            grow = self.rmax * self.kernel.support
        lo, hi = lo - grow[:, None], hi + grow[:, None]
        if self.inv is not None:
            lo, hi = boxes_to_world(lo, hi, self.inv, self.origin)
        self._support = (lo, hi)
        self._scale = np.ones(self.n_elements) if self.inv is None else \
            np.linalg.norm(self.inv, ord=2, axis=(1, 2))

    def support_boxes(self):
        return self._support

    def leaf_bounds(self, level):
        """Union of every leaf's ``{F_leaf > level}`` box, or NotImplemented (then ask the leaves).

        Distance surfaces, vectorized: leaf ``l`` exceeds ``level`` only
        within ``R_max k^-1(level / w_l)`` of its skeleton (the leaves' own
        :meth:`..nodes.skeletons.SkeletalPrimitive.bounds`). Convolution
        leaves refine their bounds each with its interval test: the leaves
        answer themselves.
        """
        from ..field.bounds import Box

        if self.surface != "distance":
            return NotImplemented
        level = float(level)
        if level < 0:
            return None
        w = self.weight[self.leaf]
        pos = w > 0
        if level == 0:
            lo, hi = self.support_boxes()
        else:
            y = np.where(pos, level / np.where(pos, w, 1.0), np.inf)
            pos &= y < self.kernel.peak
            grow = self.rmax * self.kernel.inverse(np.where(pos, y, self.kernel.peak))
            lo, hi = self.skeleton_boxes()
            lo, hi = lo - grow[:, None], hi + grow[:, None]
            if self.inv is not None:
                lo, hi = boxes_to_world(lo, hi, self.inv, self.origin)
        if not pos.any():
            return Box.empty()
        return Box(lo[pos].min(axis=0), hi[pos].max(axis=0))

    # -- pointwise -------------------------------------------------------------
    def pair_terms(self, p, e, gradient=True):
        q = self.local(p, e)
        if self.surface == "convolution":
            v, g = self.convolve(q, e, gradient)
            c = self.coef[e]
            return c * v, (self.to_world(g * c[:, None], e) if gradient else None)
        d, gd, R, gR = self.distance(q, e, gradient, True)
        s = d / R
        if not gradient:
            return s, None
        with np.errstate(invalid="ignore"):  # d = inf for pairs rejected early: never the nearest
            ds = gd / R[:, None] - (s / R)[:, None] * gR
        return s, self.to_world(ds, e)

    def leaf_value(self, s, li, ds):
        """``w k(s)`` and ``w k'(s) grad s`` of leaves ``li`` at their smallest ``s``."""
        w = self.weight[li]
        v = w * self.kernel.value(s)
        if ds is None:
            return v, None
        return v, (w * self.kernel.derivative(s))[:, None] * ds

    # -- blocks -------------------------------------------------------------------
    def evaluate_in_blocks(self, pack, p, point_block, origins, step, n, dtype, values, blend):
        """``(v, g, winner)`` at points in the last filled blocks, block by block
        (:mod:`.segment_fast`), or None (then the pack's generic path)."""
        from . import segment_fast
        from .blocks import block_plan, cached_pairs

        if self.inv is not None or self.surface != "distance":
            return None
        segments = isinstance(self, SegmentElements)
        single = segments and self.kernel.name == "blender" and self.n_leaves == self.n_elements
        if single and blend == "sum" and dtype == np.float32 and not values:
            fast = jit.kernels()
            pairs = cached_pairs(pack, origins, step, n) if fast is not None else None
            if pairs is not None and hasattr(fast, "segments"):  # compiled: the same float32 sums
                start = np.searchsorted(pairs[0], np.arange(len(np.reshape(origins, (-1, 3))) + 1))
                table = segment_fast.segment_table(self, np.float32)
                pb = np.asarray(point_block, dtype=np.int64)
                g = _by_vertex_runs(fast.segments.gradients, (p.astype(np.float32), pb),
                                    (start, pairs[1], table))
                return None, g, np.full(len(p), -1, dtype=np.int64)
        curves = segments and self.kernel.name == "blender" and not single
        if curves and blend == "sum" and dtype == np.float32 and not values:
            fast = jit.kernels()
            pairs = cached_pairs(pack, origins, step, n) if fast is not None else None
            if pairs is not None and hasattr(fast, "segments"):  # compiled: nearest_in_blocks' operations
                start = np.searchsorted(pairs[0], np.arange(len(np.reshape(origins, (-1, 3))) + 1))
                pb = np.asarray(point_block, dtype=np.int64)
                p64 = np.ascontiguousarray(p, dtype=np.float64)
                tables = [segment_fast.segment_table(self, t) for t in (np.float32, np.float64)]
                rest = (start, pairs[1], np.asarray(self.leaf, dtype=np.int64), *tables,
                        np.asarray(self.weight, dtype=np.float64), np.float32(self.kernel.support))
                g = _by_vertex_runs(fast.segments.nearest_gradients, (p64.astype(np.float32), p64, pb), rest)
                return None, g, np.full(len(p), -1, dtype=np.int64)
        plan = block_plan(pack, point_block, origins, step, n)
        if plan is None:
            return None
        order, steps = plan
        if blend == "max":
            dtype = np.float64  # the winner decides the gradient: no float32 near-ties at creases
        if single:
            q = p.astype(dtype)[order]
            fv, fg, fw = segment_fast.blender_single_in_blocks(self, q, steps, blend, dtype, values)
        elif segments:
            fv, fg, fw = segment_fast.nearest_in_blocks(self, pack, p, order, steps, blend, dtype)
        else:
            def rank_s(qk, elems, lens):
                return self.pair_terms(qk.astype(np.float64), np.repeat(elems, lens), False)[0]

            def fields(pts, e):
                s, ds = self.pair_terms(pts, e, True)
                return self.leaf_value(s, self.leaf[e], ds)

            fv, fg, fw = segment_fast.nearest_in_blocks(self, pack, p, order, steps, blend, np.float64,
                                                        rank_s, fields)
        v = np.zeros(len(p)) if fv is not None else None
        g = np.zeros((len(p), 3))
        winner = np.full(len(p), -1, dtype=np.int64)
        g[order] = fg
        if v is not None:
            v[order] = fv
        if fw is not None:
            winner[order] = fw
        return v, g, winner

    def block_finish(self, s2, li, dtype):
        """Leaf values ``w k(s)`` from the smallest ``s^2`` per (block, leaf): (G, n, n, n), or
        (n^3, G) with the groups innermost."""
        w = self.weight[li]
        w = w[:, None, None, None] if s2.ndim == 4 else w
        if self.kernel.name == "blender":
            t = np.subtract(dtype(1.0), s2, out=s2)
            np.maximum(t, row(t, 0.0), out=t)
            v = t * t
            v *= t
            v *= w.astype(dtype)
            return v
        np.maximum(s2, row(s2, 0.0), out=s2)
        v = self.kernel.value(np.sqrt(s2)) * w
        return v.astype(dtype)

    def refine_block_pairs(self, blo, bhi, bi, ei):
        # The ball around the block's center holding the block must come within the support.
        c = 0.5 * (blo[bi] + bhi[bi])
        half = 0.5 * np.linalg.norm(bhi[bi] - blo[bi], axis=1) * self._scale[ei]
        d = self.distance(self.local(c, ei), ei, False, False)[0]
        reach = self.R * self.profile.support if self.surface == "convolution" else \
            self.rmax * self.kernel.support
        return d - half < 1.002 * reach[ei]

    # -- attributes and fingerprints -------------------------------------------------
    def fingerprint(self):
        per_leaf = np.concatenate([self.weight[:, None], self.colors, self.materials[:, None]], axis=1)
        return np.concatenate([self.geometry_fingerprint(), self.R[:, None], per_leaf[self.leaf],
                               self.frame_fingerprint()], axis=1)

    # -- intervals ---------------------------------------------------------------------
    def leaf_intervals(self, lo, hi, pack):
        """Per (box, leaf) conservative ranges ``(bi, li, fmin, fmax)``."""
        from .elements import grid_pairs

        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        slo, shi = self.support_boxes()
        bi, ei = grid_pairs(lo, hi, slo, shi)
        if len(bi) == 0:
            z = np.zeros(0, np.int64)
            return z, z, np.zeros(0), np.zeros(0)
        c = 0.5 * (lo + hi)
        delta = 0.5 * np.linalg.norm(hi - lo, axis=1)[bi] * self._scale[ei]
        d = self.distance(self.local(c[bi], ei), ei, False, False)[0]
        li = self.leaf[ei]
        key = bi * np.int64(self.n_leaves) + li
        order = np.argsort(key, kind="stable")
        key, bi, ei, li, d, delta = key[order], bi[order], ei[order], li[order], d[order], delta[order]
        starts, run = runs(key)
        gb, gl = bi[starts], li[starts]
        w = self.weight[gl]
        if self.surface == "distance":
            s_lo = np.minimum.reduceat(np.maximum(d - delta, 0.0) / self.rmax[ei], starts)
            s_hi = np.minimum.reduceat((d + delta) / self.rmin[ei], starts)
            a, b = w * self.kernel.value(s_lo), w * self.kernel.value(s_hi)
            return gb, gl, np.minimum(a, b), np.maximum(a, b)
        prof, R = self.profile, self.R[ei]
        cn = prof.line_norm if self.dim == 1 else prof.plane_norm
        norm = R ** self.dim * cn
        meas = self.measure()[ei]
        SR = prof.support * R
        # Only the part of an element within S R of a point counts: at most a chord of
        # 2 S R (a disc of area pi (S R)^2); within S R + delta of the box center.
        near = np.minimum(meas, self._ball_measure(SR))
        sig = np.maximum(d - delta, 0.0) / R
        up = self.lam[ei] * np.minimum(conv.table_upper(conv.decay_table(prof, self.dim), sig),
                                       near * self.kernel.value(sig) / norm)
        upper = np.abs(w) * np.bincount(run, up)
        # |F(p) - F(c)| <= sum_e lam |e near| (max_slope delta / R + k(S)) / norm (the
        # k(S) term covers the jump of a truncated kernel).
        near = np.minimum(meas, self._ball_measure(SR + delta))
        lip = self.lam[ei] * near * (self.kernel.max_slope * delta / R + prof.edge_value) / norm
        spread = np.abs(w) * np.bincount(run, lip)
        fc = _leaf_values_at(pack, c, gb, gl, self.n_leaves)
        pos = w >= 0
        fmax = np.where(pos, np.minimum(upper, fc + spread), 0.0)
        fmin = np.where(pos, np.clip(fc - spread, 0.0, fmax), np.maximum(-upper, fc - spread))
        fmax = np.where(pos, fmax, np.clip(fc + spread, fmin, 0.0))
        return gb, gl, fmin, fmax

    def _ball_measure(self, r):
        """Largest length (area) of one element inside a ball of radius ``r``."""
        return 2.0 * r if self.dim == 1 else np.pi * r * r


def _leaf_values_at(pack, c, gb, gl, n_leaves):
    """Each leaf's field at the box centers ``c``, for the (box, leaf) groups ``(gb, gl)``."""
    boxes = np.unique(gb)
    pi, li, v, _ = pack.leaf_fields(c[boxes], gradient=False)
    have = boxes[pi] * np.int64(n_leaves) + li  # sorted: leaf_fields sorts by point, then leaf
    want = gb * np.int64(n_leaves) + gl
    out = np.zeros(len(want))
    if len(have):
        at = np.minimum(np.searchsorted(have, want), len(have) - 1)
        hit = have[at] == want
        out[hit] = v[at[hit]]
    return out


def boxes_to_world(lo, hi, inv, origin):
    """World boxes of local boxes of frames ``p = inv^-1 q + origin``."""
    a = np.linalg.inv(inv)
    c = np.einsum("kij,kj->ki", a, 0.5 * (lo + hi)) + origin
    e = np.einsum("kij,kj->ki", np.abs(a), 0.5 * (hi - lo))
    return c - e, c + e


def by_width(R, one, gradient):
    """``one(rows, width)`` for the pairs of each kernel width, gathered into (K,) and (K, 3).

    The closed forms take one width per call; leaves of one pack may have
    their own (a convolution leaf's default width is its largest radius).
    """
    widths = np.unique(R)
    if len(widths) == 1:
        return one(slice(None), float(widths[0]))
    v = np.zeros(len(R))
    g = np.zeros((len(R), 3)) if gradient else None
    for w in widths:
        rows = np.flatnonzero(R == w)
        rv, rg = one(rows, float(w))
        v[rows] = rv
        if gradient:
            g[rows] = rg
    return v, g


class SegmentElements(SkeletalElements):
    """Segments ``[a, b]`` with radii ``ra``, ``rb`` (polylines, curves, rings, bones)."""

    kind = "segments"
    element_fields = ("a", "b", "ra", "rb", "rmin", "rmax", "R")

    def derive(self):
        self.e = self.b - self.a
        self.inv_l2 = 1.0 / np.einsum("ki,ki->k", self.e, self.e)
        self.dr = self.rb - self.ra
        self.uniform = bool(np.all(self.dr == 0))
        super().derive()

    def skeleton_boxes(self):
        return np.minimum(self.a, self.b), np.maximum(self.a, self.b)

    def dirty_shapes(self, rows):
        """``("capsules", a, b, reach)``: the segments' supports (the distance test
        :meth:`block_pairs` pairs blocks with, margin included); boxes in a frame."""
        if self.inv is not None:
            return super().dirty_shapes(rows)
        conv = self.surface == "convolution"
        reach = self.R * self.profile.support if conv else self.rmax * self.kernel.support
        scale = 1.0 + np.abs(self.a[rows]).max(axis=1) + np.abs(self.b[rows]).max(axis=1)
        return "capsules", self.a[rows], self.b[rows], 1.002 * reach[rows] + 1e-9 * scale

    def pair_terms(self, p, e, gradient=True):
        if gradient or self.inv is not None or self.surface != "distance":
            return super().pair_terms(p, e, gradient)
        # s alone, column by column from one gather of a per-element table (no (K, 3) temporaries)
        if getattr(self, "_table", None) is None:
            u = self.e * self.inv_l2[:, None]
            self._table = np.ascontiguousarray(np.concatenate(
                [self.a, u, self.e, self.ra[:, None], self.dr[:, None]], axis=1).T)
        g = self._table[:, e]
        x = [p[:, c] - g[c] for c in range(3)]
        t = x[0] * g[3]
        t += x[1] * g[4]
        t += x[2] * g[5]
        np.clip(t, 0.0, 1.0, out=t)
        d2 = None
        for c in range(3):
            x[c] -= t * g[6 + c]
            x[c] *= x[c]
            d2 = x[c] if d2 is None else d2 + x[c]
        t *= g[10]
        t += g[9]
        return np.sqrt(d2) / t, None

    def measure(self):
        return np.sqrt(1.0 / self.inv_l2)

    # -- rest coordinates (:meth:`..nodes.skeletons.Polyline.rest_coordinates`, vectorized) --------
    def _rest_table(self, leaves):
        """Per element: arc length at its start in its leaf's frame, and the three vectors whose
        dot products with ``x - a`` (pack frame) are the local ``(along, n1, n2)`` offsets; per
        leaf: length, closed. False unless every leaf is a polyline."""
        cached = getattr(self, "_rest", None)
        if cached is not None:
            return cached
        if not all(hasattr(leaf, "rest_frames") for leaf in leaves) or len(leaves) != self.n_leaves:
            self._rest = False
            return False
        start = np.empty(self.n_elements)
        vec = np.empty((self.n_elements, 3, 3))
        total = np.empty(self.n_leaves)
        closed = np.zeros(self.n_leaves, bool)
        lo = np.searchsorted(self.leaf, np.arange(self.n_leaves))
        hi = np.r_[lo[1:], self.n_elements]
        for i, leaf in enumerate(leaves):
            st, total[i], t, n1, n2 = leaf.rest_frames()
            closed[i] = bool(getattr(leaf, "closed", False))
            f = np.stack([t, n1, n2], axis=1)  # (E_leaf, 3 frame vectors, 3)
            if _mapped(leaf):  # world elements of a similarity
                f = f @ np.asarray(leaf.inverse, dtype=np.float64)[:3, :3]  # x . (M^-T v) = (M^-1 x) . v
            start[lo[i]:hi[i]], vec[lo[i]:hi[i]] = st, f
        cols = np.concatenate([self.a.T, start[None], vec.reshape(-1, 9).T])  # (13, E)
        self._rest = (np.ascontiguousarray(cols), total, closed)
        return self._rest

    def leaf_rest(self, leaves, p, pa, pe, keys, s=None):
        """Rest coordinates of the (point, leaf) entries ``keys`` (sorted ``point * L + leaf``),
        from the pairs ``(pa, pe)`` (a superset of each entry's elements whose support holds the
        point; ``s`` their normalized distances, if known), or None when this pack cannot (then
        each leaf answers itself).

        Returns ``(rest (K, 3), lost (K,))``: ``lost`` entries, beyond every kernel of their
        leaf, are left to the leaf (its nearest segment's frame).
        """
        table = self._rest_table(leaves) if self.surface == "distance" else False
        if table is False:
            return None
        cols, total, closed = table
        any_closed = bool(closed.any())
        nl = np.int64(self.n_leaves)
        k = len(keys)
        num = np.zeros((k, 4))
        den = np.zeros(k)
        for c0 in range(0, len(pa), 131072):
            a, e = pa[c0:c0 + 131072], pe[c0:c0 + 131072]
            at = np.searchsorted(keys, a * nl + self.leaf[e])
            at = np.minimum(at, max(k - 1, 0))
            mine = keys[at] == a * nl + self.leaf[e] if k else np.zeros(len(a), bool)
            a, e, at = a[mine], e[mine], at[mine]
            q = self.local(p[a], e)
            if s is None:
                d, _, R, _ = self.distance(q, e, gradient=False, cull=False)
                sk = d / R
            else:
                sk = s[c0:c0 + 131072][mine]
            w = np.maximum(self.kernel.value(sk), 0.0)
            g = cols[:, e]  # one gather of the per-element table: a, start, the frame vectors
            x = [q[:, i] - g[i] for i in range(3)]
            c = [g[4 + 3 * f] * x[0] + g[5 + 3 * f] * x[1] + g[6 + 3 * f] * x[2] for f in range(3)]
            c[0] += g[3]
            den += np.bincount(at, w, minlength=k)
            cl = closed[self.leaf[e]] if any_closed else None
            if cl is not None and cl.any():
                ang = (2.0 * np.pi / total[self.leaf[e]]) * c[0]
                num[:, 0] += np.bincount(at, w * np.where(cl, np.cos(ang), c[0]), minlength=k)
                num[:, 3] += np.bincount(at, w * np.where(cl, np.sin(ang), 0.0), minlength=k)
            else:
                num[:, 0] += np.bincount(at, w * c[0], minlength=k)
            for i in (1, 2):
                num[:, i] += np.bincount(at, w * c[i], minlength=k)
        out = np.zeros((k, 3))
        has = den > 0
        out[has] = num[has, :3] / den[has, None]
        lk = keys % nl
        cl = closed[lk] & has
        if cl.any():
            per = 2.0 * np.pi / total[lk[cl]]
            out[cl, 0] = np.mod(np.arctan2(num[cl, 3], num[cl, 0]) / per, total[lk[cl]])
        return out, ~has

    def geometry_fingerprint(self):
        return np.concatenate([self.a, self.b, self.ra[:, None], self.rb[:, None]], axis=1)

    def distance(self, q, e, gradient=True, cull=True):
        return geometry.segment_distances(q, self.a[e], self.e[e], self.inv_l2[e], self.ra[e], self.dr[e],
                                          gradient)

    def convolve(self, q, e, gradient=True):
        def one(rows, R):
            er = e[rows]
            return conv.segment_integral(self.profile, q[rows], self.a[er], self.b[er], self.ra[er] / R,
                                         self.rb[er] / R, R, gradient)

        return by_width(self.R[e], one, gradient)

    @property
    def block_terms_t(self):
        """``s^2`` on block lattices with the pairs innermost, ``(n, n, n, P)`` (None in a frame)."""
        if self.inv is not None or self.surface != "distance":
            return None
        return self._block_terms_t

    def compiled_fill(self, out, axes, bi, ei, blend, dtype):
        """Fill ``out`` with the compiled loops (:mod:`..jit.segments`), bitwise the NumPy fill;
        False when they do not apply (not compiled yet, a frame, convolution, another kernel)."""
        if (self.inv is not None or self.surface != "distance" or self.kernel.name != "blender"
                or dtype != np.float32):
            return False
        fast = jit.kernels()
        if fast is None or not hasattr(fast, "segments"):
            return False
        if getattr(self, "_compiled_args", None) is None:
            sc = 1.0 / self.ra ** 2 if self.uniform else np.ones(self.n_elements)
            c = np.ascontiguousarray
            self._compiled_args = (c(self.a), c(self.e * self.inv_l2[:, None]), c(sc),
                                   c((sc / self.inv_l2).astype(dtype)), c(self.ra.astype(dtype)),
                                   c(self.dr.astype(dtype)), c(self.weight.astype(dtype)))
        a, u, sc, scale, ra, dr, w = self._compiled_args
        start = np.searchsorted(bi, np.arange(len(out) + 1))
        rest = (ei, self.leaf, a, u, sc, scale, ra, dr, w, self.uniform, blend == "max", self.n_leaves)
        parts = threads.cuts(np.diff(start))  # blocks are independent: runs of them, one thread each
        threads.run([partial(fast.segments.block_values, out[b0:b1], axes[b0:b1], start[b0:b1 + 1], *rest)
                     for b0, b1 in zip(parts[:-1], parts[1:])])
        return True

    def _block_terms_t(self, axes, e, dtype):
        return segment_s2(axes, self.a[e], self.e[e], self.inv_l2[e], self.ra[e], self.dr[e], self.uniform,
                          dtype)


def _by_vertex_runs(grad, per_vertex, rest):
    """``grad(*per_vertex, *rest)`` on runs of the vertices, one thread each, concatenated (they are
    independent)."""
    parts = threads.even_cuts(len(per_vertex[-1]), minimum=GRADIENT_SPLIT)
    g = threads.run([partial(grad, *(x[v0:v1] for x in per_vertex), *rest)
                     for v0, v1 in zip(parts[:-1], parts[1:])])
    return g[0] if len(g) == 1 else np.concatenate(g)


def _inner(terms, dtype):
    """Per-axis terms (P, 3, n) as (3, n, P) ``dtype``: the pairs innermost."""
    return np.ascontiguousarray(terms.astype(dtype).transpose(1, 2, 0))


def _separable(t):
    """``t[0, i] + t[1, j] + t[2, k]`` for per-axis terms (3, n, P): (n, n, n, P).

    With the pairs innermost every broadcast runs over long contiguous rows
    (the pairs); with them outermost each would run over 9 or 81 values at a
    time, an order of magnitude slower.
    """
    yz = t[1][:, None, :] + t[2][None, :, :]
    return t[0][:, None, None, :] + yz[None]


def segment_s2(axes, a, ev, inv_l2, ra, dr, uniform, dtype, t_out=False):
    """``s^2 = d^2 / R^2`` of segments ``[a, a + ev]`` on block lattices ``axes`` (P, 3, n).

    Returns (n, n, n, P): the pairs innermost (:func:`_separable`).
    Separable: ``x = p - a`` is a sum of per-axis terms, so the raw
    parameter ``t' = x.e / |e|^2`` and ``|x|^2`` are sums of three broadcast
    vectors, and with ``t = clamp(t', 0, 1)``,
    ``d^2 = |x - t e|^2 = |x|^2 - |e|^2 t (2 t' - t)``. ``R = ra + t dr``
    (``1/R^2`` is folded into the per-axis terms for uniform radii). With
    ``t_out`` also returns ``t`` (before it is overwritten).
    """
    x = axes - a[:, :, None]  # (P, 3, n) float64
    sc = 1.0 / ra ** 2 if uniform else np.ones(len(a))
    traw = _separable(_inner(x * (ev * inv_l2[:, None])[:, :, None], dtype))
    s2 = _separable(_inner(x * x * sc[:, None, None], dtype))
    t = np.maximum(traw, row(traw, 0.0))
    np.minimum(t, row(traw, 1.0), out=t)
    traw *= 2.0
    traw -= t
    traw *= t
    traw *= (sc / inv_l2).astype(dtype)
    s2 -= traw
    tt = t.copy() if t_out else None
    if not uniform:
        t *= dr.astype(dtype)
        t += ra.astype(dtype)
        t *= t
        s2 /= t
    return (s2, tt) if t_out else s2


class TriangleElements(SkeletalElements):
    """Triangles with per-vertex radii (triangle meshes)."""

    kind = "triangles"
    element_fields = ("v0", "v1", "v2", "r0", "r1", "r2", "rmin", "rmax", "R")
    dim = 2

    def derive(self):
        self.geom = geometry.TriangleGeometry(self.v0, self.v1, self.v2, self.r0, self.r1, self.r2)
        self.area = 0.5 * np.linalg.norm(np.cross(self.v1 - self.v0, self.v2 - self.v0), axis=1)
        super().derive()

    def skeleton_boxes(self):
        tri = np.stack([self.v0, self.v1, self.v2], axis=1)
        return tri.min(axis=1), tri.max(axis=1)

    def measure(self):
        return self.area

    def geometry_fingerprint(self):
        return np.concatenate([self.v0, self.v1, self.v2, self.r0[:, None], self.r1[:, None],
                               self.r2[:, None]], axis=1)

    def distance(self, q, e, gradient=True, cull=True):
        # |z| >= R_max S: the kernel is 0 there whatever the in-plane position.
        reject = self.rmax[e] * self.kernel.support if cull else None
        return geometry.triangle_distances(q, self.geom, e, gradient, reject=reject)

    @property
    def block_terms_t(self):
        """``s^2`` on block lattices with the pairs innermost, ``(n, n, n, P)`` (None in a frame)."""
        if self.inv is not None or self.surface != "distance":
            return None
        return self._block_terms_t

    def _block_terms_t(self, axes, e, dtype):
        # Separable like segments: the plane coordinate z, the barycentric
        # coordinates and the interpolated radius are linear in p. Outside the
        # prism the nearest point is on an edge facing the point (its opposite
        # coordinate negative there), the nearest of those. An edge that faces
        # no point of the block (with a margin far above float32 rounding) is
        # not measured: where it would be, it is masked out anyway, so every
        # block gives a shared sample the same value.
        g = self.geom
        x = axes - self.v0[e][:, :, None]  # (P, 3, n)
        d00, d01, d11, inv = g.d00[e], g.d01[e], g.d11[e], g.inv_den[e]
        e1, e2 = g.e1[e], g.e2[e]
        tv = x * ((d11 * inv)[:, None] * e1 - (d01 * inv)[:, None] * e2)[:, :, None]
        tw = x * ((d00 * inv)[:, None] * e2 - (d01 * inv)[:, None] * e1)[:, :, None]

        def low(t):  # the smallest value over the block of a separable form
            return t.min(axis=2).sum(axis=1)

        margin = 1e-4
        # the opposite coordinate of edge i (v_i -> v_i+1): bw, bu = 1 - (bv + bw), bv
        can_face = np.stack([low(tw) < margin, 1.0 + low(-(tv + tw)) < margin, low(tv) < margin])
        # pairs measured against edges first: contiguous columns below, one reordering at the end
        order = np.argsort(~can_face.any(axis=0), kind="stable")
        k = int(can_face.any(axis=0).sum())
        x, e, tv, tw, axes = x[order], e[order], tv[order], tw[order], axes[order]
        can_face = can_face[:, order]
        z = _separable(_inner(x * g.n[e][:, :, None], dtype))
        d2 = z * z
        R = _separable(_inner(x * g.G[e][:, :, None], dtype))  # r0 + G . x: G lies in the plane
        R += g.r0[e].astype(dtype)
        if k:
            bv, bw = _separable(_inner(tv[:k], dtype)), _separable(_inner(tw[:k], dtype))
            bvw = bv + bw
            facing = (bw < 0, bvw > 1, bv < 0)
            best = np.full(bv.shape, np.inf, dtype=dtype)
            best_r = np.ones(bv.shape, dtype=dtype)
            ee = e[:k]
            for i in range(3):
                if not can_face[i, :k].any():
                    continue
                s2, t = segment_s2(axes[:k], g.A[ee, i], g.E[ee, i], g.inv_l2[ee, i], np.ones(k),
                                   g.dr[ee, i], True, dtype, t_out=True)
                closer = facing[i] & (s2 < best)
                np.copyto(best, s2, where=closer)
                t *= g.dr[ee, i].astype(dtype)
                t += g.rA[ee, i].astype(dtype)
                np.copyto(best_r, t, where=closer)
            inside = ~(facing[0] | facing[1] | facing[2])
            np.copyto(best, d2[..., :k], where=inside)
            np.copyto(best_r, R[..., :k], where=inside)
            d2[..., :k], R[..., :k] = best, best_r
        np.maximum(d2, row(d2, 0.0), out=d2)
        R *= R
        d2 /= R
        back = np.empty_like(order)
        back[order] = np.arange(len(order))
        return d2 if k == 0 or np.array_equal(order, np.arange(len(order))) else d2[..., back]

    def convolve(self, q, e, gradient=True):
        # Area density r(y) / width, linear over each triangle (r barycentric).
        def one(rows, R):
            er = e[rows]
            dens = (self.geom.rA[er, 0] / R, self.geom.G[er] / R)
            return conv.triangle_pairs(self.profile, q[rows], self.geom, er, R, gradient, dens)

        return by_width(self.R[e], one, gradient)


class BoxElements(SkeletalElements):
    """Blender's plane and cube elements: distance to the box ``|x_i| <= h_i`` of a frame."""

    kind = "boxes"
    element_fields = ("h", "rmin", "rmax", "R")

    def skeleton_boxes(self):
        return -self.h, self.h

    def measure(self):
        return np.ones(self.n_elements)

    def geometry_fingerprint(self):
        return np.concatenate([self.h, self.rmax[:, None]], axis=1)

    def distance(self, q, e, gradient=True, cull=True):
        h = self.h[e]
        diff = q - np.clip(q, -h, h)
        d = np.sqrt(np.einsum("ki,ki->k", diff, diff))
        R = self.rmax[e]
        if not gradient:
            return d, None, R, None
        gd = diff / np.where(d > 0, d, 1.0)[:, None]
        return d, gd, R, np.zeros_like(q)
