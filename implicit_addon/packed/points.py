"""Point elements: balls and ellipsoids, the metaball sum.

The field of ``M`` balls is the classic metaball sum of Blinn's blobby
molecules [1]_ and the Wyvills' soft objects [2]_::

    F(p) = sum_i  w_i * k( |A_i (p - c_i)| / R_i )

with centers ``c_i``, radii ``R_i``, weights ``w_i`` (negative subtracts) and
one falloff kernel ``k``. ``A_i`` is the inverse of the ball's
local-to-world linear map ``L_i`` (identity for a sphere): the ball is then
an ellipsoid whose semi-axes are the columns of ``R_i L_i``. With the
``blender`` kernel and the weight as stiffness this is Blender's Metaball
field for ball and ellipsoid elements, ``s * (1 - r^2/R^2)^3``
(``mball_tessellate.cc``, ``densfunc``).

Each ball is one element and one attribute unit (its color, material and
name). A leaf's field is the sum of its balls, so a pack of balls leaves
under a sum is itself one sum of balls: :class:`PointElements` has fast
paths for that case (``sum_*``): sphere columns without square roots, a
separable block fill, the block pairs reused for normals and attributes.

References
----------
.. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
       Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
.. [2] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
"""

from functools import partial

import numpy as np

from .. import jit
from ..field.bounds import Box
from ..field.spatial import lattice_coords, lattice_grid
from ..jit import threads
from . import wyvill_blocks
from .binning import BoxGrid, side_candidates
from .blocks import block_plan, cached_pairs
from .elements import Elements, grid_pairs, row, runs
from .skeletal import kernel_key

#: Fewest vertices whose gradients are split between threads (below, one thread is faster).
GRADIENT_SPLIT = 8_192
#: Fewest balls whose culling pass is split between threads (slabs of grid columns).
INTERVAL_SPLIT = 2_000
#: Fewest balls whose (block, ball) pairs are listed by several threads.
PAIRS_SPLIT = 2_000
#: Most balls per block for which attributes are blended from the block's pairs (every ball of
#: a point's block at the point); more take the pointwise path (a spatial query per point).
MAX_BLOCK_RANKS = 48


#: Balls below which :meth:`PointElements.local_balls` does not look for the few near some blocks.
LOCAL_MIN_BALLS = 4096


def paired_balls(ei, n):
    """``(used, local)``: the balls ``ei`` names, ascending, and ``ei`` renumbered into them, when
    they are few of the ``n`` (the pairs of an edit's blocks); else ``(slice(None), ei)`` (every ball:
    ``a[used]`` is then a view of ``a``).

    The per-ball arrays a compiled loop reads are then gathered for those
    balls only; the pairs keep their order, so every sum is the same, bitwise.
    """
    if 4 * len(ei) >= n:
        return slice(None), ei
    used, local = np.unique(ei, return_inverse=True)
    return used, local.astype(np.int64)


class PointElements(Elements):
    """Balls (and ellipsoids) of one kernel.

    Per element: ``centers`` (E, 3), ``radii``, ``weights``, ``colors``
    (E, 4), ``materials``; optional ``linear`` (E, 3, 3) local-to-world maps
    and their inverses ``inv_linear`` (None for spheres). Shared: ``kernel``.
    """

    kind = "points"
    combine = "sum"
    attribute_unit = "element"
    element_fields = ("centers", "radii", "weights", "colors", "materials")

    def __init__(self, leaf, names, shared, linear=None, inv_linear=None, **arrays):
        self.linear = linear
        self.inv_linear = inv_linear if inv_linear is not None or linear is None else np.linalg.inv(linear)
        super().__init__(leaf, names, shared, **arrays)

    @property
    def kernel(self):
        return self.shared["kernel"]

    def key(self):
        return (type(self), kernel_key(self.kernel))

    def derive(self):
        self._support = None
        self._widest = None
        self._local = None  # the last local_balls: (lo, hi, balls, rows)

    @classmethod
    def concat(cls, parts):
        parts = list(parts)
        if len(parts) == 1:
            return parts[0]
        offsets = np.cumsum([0] + [p.n_leaves for p in parts[:-1]])
        arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in cls.element_fields}
        linear = inv = None
        if any(p.linear is not None for p in parts):
            eye = np.eye(3)
            linear = np.concatenate([p.linear if p.linear is not None else
                                     np.broadcast_to(eye, (p.n_elements, 3, 3)) for p in parts])
            inv = np.concatenate([p.inv_linear if p.linear is not None else
                                  np.broadcast_to(eye, (p.n_elements, 3, 3)) for p in parts])
        leaf = np.concatenate([p.leaf + o for p, o in zip(parts, offsets)])
        names = parts[0].names if len(parts) == 1 else [n for p in parts for n in p.names]
        return cls(leaf, names, parts[0].shared, linear=linear,
                   inv_linear=inv, **arrays)

    # -- geometry ----------------------------------------------------------------
    def half_extent(self, rho):
        """World half-size of each ball's region ``|A (p-c)| <= rho`` (M, 3)."""
        rho = np.asarray(rho, dtype=np.float64).reshape(-1, 1)
        if self.linear is None:
            return np.broadcast_to(rho, (len(self.centers), 3))
        # {c + L u : |u| <= rho}: half-size along axis j is rho * |row j of L|.
        return rho * np.linalg.norm(self.linear, axis=2)

    def support_boxes(self):
        """Per-ball support boxes ``(lo (M,3), hi (M,3))``: the field is 0 outside."""
        if self._support is None:
            h = self.half_extent(self.radii * self.kernel.support)
            self._support = (self.centers - h, self.centers + h)
        return self._support

    def dirty_shapes(self, rows):
        """``("capsules", c, c, radii)``: balls of each ball's support radius (an ellipsoid's
        largest semi-axis) with the 0.2 % margin :meth:`block_pairs` pairs blocks with."""
        rho = self.radii[rows] * self.kernel.support
        if self.linear is not None:
            rho = rho * np.linalg.norm(self.linear[rows], ord=2, axis=(1, 2))
        return "capsules", self.centers[rows], self.centers[rows], rho * 1.002

    def fingerprint(self):
        parts = [self.centers, self.radii[:, None], self.weights[:, None], self.colors,
                 self.materials[:, None]]
        if self.linear is not None:
            parts.append(self.linear.reshape(-1, 9))
        return np.concatenate(parts, axis=1)

    def local_balls(self, lo, hi):
        """``(balls, rows)``: the spheres whose (padded) support box may meet the box ``[lo, hi]``,
        as elements of their own, and their indices here (ascending); None when that is most of them.

        For the few blocks an edit re-samples out of 10^5 balls: a ball
        outside is paired with none of the blocks (:meth:`block_pairs` pads
        the support box by 0.1 % a side, this by 1 %), and the balls inside
        keep their order, so the blocks' sums and bounds are bitwise those
        of every ball. Found by column compares of the centers, no per-ball
        boxes; a box inside the last one's reuses its balls (more balls than
        needed change no sum).
        """
        n = len(self.centers)
        if self.linear is not None or n < LOCAL_MIN_BALLS or getattr(self, "_is_local", False):
            return None
        if self._widest is None:
            self._widest = 1.01 * float(self.radii.max()) * float(self.kernel.support)
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        last = self._local
        if last is not None and np.all(lo >= last[0]) and np.all(hi <= last[1]):
            return last[2], last[3]  # inside the last box (the sampled blocks are among the culled)
        pad = self._widest + 1e-9 * (1.0 + float(np.max(np.abs([lo, hi]))))
        if not (np.isfinite(pad) and np.all(np.isfinite([lo, hi]))):
            return None
        c = self.centers
        rows = np.flatnonzero((c[:, 0] >= lo[0] - pad) & (c[:, 0] <= hi[0] + pad))
        for a in (1, 2):
            if 2 * len(rows) > n:
                return None
            rows = rows[(c[rows, a] >= lo[a] - pad) & (c[rows, a] <= hi[a] + pad)]
        if 2 * len(rows) > n:
            return None
        sub = PointElements(self.leaf[rows], self.names, self.shared,
                            **{k: getattr(self, k)[rows] for k in self.element_fields})
        sub._is_local = True
        self._local = (lo, hi, sub, rows)
        return sub, rows

    def fingerprint_parts(self):
        """The columns of :meth:`fingerprint` as they are, one array each (a re-mesher diffs them
        one by one: no (E, 10) concatenation of 10^5 balls per edit)."""
        parts = [self.centers, self.radii, self.weights, self.colors, self.materials]
        if self.linear is not None:
            parts.append(self.linear)
        return parts

    def local_offsets(self, d, e):
        """``A_e d`` for pair offsets ``d = p - c_e`` (K, 3)."""
        if self.inv_linear is None:
            return d
        return np.einsum("kij,kj->ki", self.inv_linear[e], d)

    def rest_coordinates(self, p, e):
        """A ball's rest coordinates: the offset in its own frame, ``A_e (p - c_e)``."""
        return self.local_offsets(p - self.centers[e], e)

    # -- pointwise ---------------------------------------------------------------------
    def pair_terms(self, p, e, gradient=True):
        q = self.local_offsets(p - self.centers[e], e)
        r = np.sqrt(np.einsum("ki,ki->k", q, q))
        rad = self.radii[e]
        s = r / rad
        w = self.weights[e]
        v = w * self.kernel.value(s)
        if not gradient:
            return v, None
        # grad_p k(|A(p-c)|/R) = k'(s) A^T q / (|q| R)
        gl = q * (w * self.kernel.derivative(s) / (np.where(r > 0, r, 1.0) * rad))[:, None]
        if self.inv_linear is not None:
            gl = np.einsum("kji,kj->ki", self.inv_linear[e], gl)
        return v, gl

    def sum_evaluate(self, p, pairs, gradient=True):
        """The sum of every ball: ``(values, gradients or None)``."""
        pi, ei = pairs
        n = len(p)
        if not gradient:
            q = self.local_offsets(p[pi] - self.centers[ei], ei)
            s = np.sqrt(np.einsum("ki,ki->k", q, q)) / self.radii[ei]
            return np.bincount(pi, self.weights[ei] * self.kernel.value(s), minlength=n), None
        if self.kernel.name == "blender" and self.inv_linear is None:
            # Spheres, column by column (contiguous gathers).
            inv_r2 = (1.0 / self.radii ** 2)[ei]
            d = [p[:, a][pi] - self.centers[:, a][ei] for a in range(3)]
            t = np.maximum(1.0 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) * inv_r2, 0.0)
            wt2 = self.weights[ei] * t * t
            v = np.bincount(pi, wt2 * t, minlength=n)
            coef = -6.0 * wt2 * inv_r2
            g = np.empty((n, 3))
            for a in range(3):
                g[:, a] = np.bincount(pi, d[a] * coef, minlength=n)
            return v, g
        q = self.local_offsets(p[pi] - self.centers[ei], ei)
        if self.kernel.name == "blender":
            # (1 - s^2)^3 needs no square root: value w t^3 and gradient
            # -6 w t^2 A^T q / R^2 with t = 1 - |q|^2 / R^2.
            inv_r2 = 1.0 / self.radii[ei] ** 2
            t = np.maximum(1.0 - np.einsum("ki,ki->k", q, q) * inv_r2, 0.0)
            w = self.weights[ei]
            t2 = t * t
            v = np.bincount(pi, w * t2 * t, minlength=n)
            gl = q * (-6.0 * w * t2 * inv_r2)[:, None]
            if self.inv_linear is not None:
                gl = np.einsum("kji,kj->ki", self.inv_linear[ei], gl)
        else:
            r = np.sqrt(np.einsum("ki,ki->k", q, q))
            rad = self.radii[ei]
            s = r / rad
            w = self.weights[ei]
            v = np.bincount(pi, w * self.kernel.value(s), minlength=n)
            gl = q * (w * self.kernel.derivative(s) / (np.where(r > 0, r, 1.0) * rad))[:, None]
            if self.inv_linear is not None:
                gl = np.einsum("kji,kj->ki", self.inv_linear[ei], gl)
        g = np.empty((n, 3))
        for axis in range(3):
            g[:, axis] = np.bincount(pi, gl[:, axis], minlength=n)
        return v, g

    # -- blocks ----------------------------------------------------------------------------
    def block_pairs(self, blo, bhi):
        """(block, ball) pairs whose support ball meets the block, sorted by block then ball.

        The box test gets a margin far above float32 rounding (a ball whose
        rounded value is nonzero at a shared face sample must be paired
        with every block holding it), then the support ball itself is tested
        against the block (box corners), with a 0.2 % margin.
        """
        slo, shi = self.support_boxes()
        pad = 1e-3 * (shi - slo)
        bi, ei = grid_pairs(blo, bhi, slo - pad, shi + pad)
        if len(bi) == 0:
            return bi, ei
        qc = 0.5 * (blo[bi] + bhi[bi]) - self.centers[ei]
        qh = 0.5 * (bhi[bi] - blo[bi])
        if self.inv_linear is not None:
            qc = np.einsum("kij,kj->ki", self.inv_linear[ei], qc)
            qh = np.einsum("kij,kj->ki", np.abs(self.inv_linear[ei]), qh)
        near = np.maximum(np.abs(qc) - qh, 0.0)
        hit = np.einsum("ki,ki->k", near, near) < (1.002 * self.radii[ei] * self.kernel.support) ** 2
        bi, ei = bi[hit], ei[hit]
        order = np.lexsort((ei, bi))
        return bi[order], ei[order]

    def sum_block_values(self, pack, origins, step, n, dtype=np.float32):
        """The sum of every ball on ``n^3`` lattices ``origins[b] + step * (i, j, k)``.

        Separable per-axis offsets, (block, ball) pairs in vectorized chunks,
        no point array. Coordinates come from :func:`..field.spatial.lattice_coords`
        and each block sums its balls in ascending order, so a lattice point
        shared by two blocks gets bitwise the same value in both.

        Returns
        -------
        ndarray (B, n, n, n) of ``dtype``, indexed ``[b, i, j, k]``.
        """
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        nb = len(origins)
        out = np.zeros((nb, n, n, n), dtype=dtype)
        if nb == 0:
            return out
        if wyvill_blocks.takes(self, dtype):  # the add-on's default kernel, compiled
            fast = wyvill_blocks.block_values(self, pack, origins, step, n)
            if fast is not None:
                return fast
        axes = lattice_coords(origins, step, n)  # (B, 3, n)
        blo, bhi = axes[:, :, 0], axes[:, :, -1]
        local = self.local_balls(blo.min(axis=0), bhi.max(axis=0))
        if local is not None:  # a few blocks (an edit's): the balls near them, the same sums
            out = local[0].sum_block_values(pack, origins, step, n, dtype)
            o, s, m, bi, ei = pack.block_cache
            pack.block_cache = (o, s, m, bi, local[1][ei])  # the pairs in this pack's numbering
            return out
        blender = self.kernel.name == "blender"
        fast = jit.kernels() if blender and self.inv_linear is None and dtype == np.float32 else None
        slo, shi = self.support_boxes()
        grid = lattice_grid(blo, bhi) if fast is not None and np.all(np.isfinite([slo, shi])) else None
        start = None
        if grid is not None:
            # the same pairs, in the same order, from compiled loops
            pad = 1e-3 * (shi - slo)
            reach2 = (1.002 * self.radii * self.kernel.support) ** 2
            start, ei = self._compiled_block_pairs(fast, grid, blo, bhi, slo - pad, shi + pad, reach2)
            bi = np.repeat(np.arange(nb), np.diff(start))
        else:
            bi, ei = self.block_pairs(blo, bhi)
        pack.block_cache = (origins.copy(), float(step), int(n), bi, ei)
        if len(bi) == 0:
            return out
        if fast is not None:  # compiled loops: the same terms, summed in the same order (bitwise)
            if start is None:
                start = np.searchsorted(bi, np.arange(nb + 1))
            cw, wf = self.separable_weights()
            fill = partial(fast.balls.block_values, balls=ei, centers=self.centers,
                           inv_r2=1.0 / self.radii ** 2, cube_root_w=cw, w_factor=wf.astype(np.float32))
            # blocks are independent: contiguous runs of them, about equal in pairs, one thread each
            parts = threads.cuts(np.diff(start))
            threads.run([partial(fill, out[a:b], axes[a:b], start[a:b + 1])
                         for a, b in zip(parts[:-1], parts[1:])])
            return out
        flat = out.reshape(nb, -1)
        first = np.flatnonzero(np.r_[True, bi[1:] != bi[:-1]])
        rank = np.arange(len(bi)) - np.repeat(first, np.diff(np.r_[first, len(bi)]))
        # Small chunks keep the (pairs, n^3) working arrays in cache; chunk
        # boundaries fall between blocks, so no block's sum is split.
        limit = max(1, 262_144 // n**3)
        cuts = first[np.r_[True, np.diff(first // limit) > 0]].tolist() + [len(bi)]
        for start, stop in zip(cuts[:-1], cuts[1:]):
            # Rank-major order inside the chunk: the r-th ball of every block
            # is one contiguous slice, and rank 0 holds each block once.
            by_rank = start + np.lexsort((bi[start:stop], rank[start:stop]))
            b, e, rk = bi[by_rank], ei[by_rank], rank[by_rank]
            v = self.pair_block_values(axes[b], e, blender, dtype)
            v = v.reshape(len(b), -1)
            bounds = np.searchsorted(rk, np.arange(rk[-1] + 2))
            nblk = bounds[1]
            acc = v[:nblk]  # rank 0: one row per block of the chunk, in block order
            local = np.searchsorted(b[:nblk], b)
            # Strictly sequential sums in ball order (np.add.reduceat sums
            # pairwise, whose grouping depends on how many zero terms a
            # block has): add the r-th ball of every block at once.
            for r0, r1 in zip(bounds[1:-1], bounds[2:]):
                rows = local[r0:r1]
                acc[rows] += v[r0:r1]
            flat[b[:nblk]] = acc
        return out

    def _compiled_block_pairs(self, fast, grid, blo, bhi, slo, shi, reach2):
        """``fast.balls.block_pairs_range`` over consecutive ball ranges, one thread each, merged in order."""
        origin, step, cells, dims = grid
        pairs = partial(fast.balls.block_pairs_range, cells, dims, origin, step, blo, bhi, slo, shi,
                        self.centers, reach2)
        parts = threads.even_cuts(len(self.centers), minimum=PAIRS_SPLIT)
        lists = threads.run([partial(pairs, a, b) for a, b in zip(parts[:-1], parts[1:])])
        start, ei = lists[0]
        for more in lists[1:]:
            start, ei = fast.balls.merge_block_lists(start, ei, *more)
        return start, ei

    def block_terms(self, axes, e, dtype):
        return self.pair_block_values(axes, e, self.kernel.name == "blender", dtype)

    def separable_weights(self):
        """Per ball: the factor inside the cube (cbrt of a positive weight, else 1) and after it."""
        pos = self.weights > 0
        inside = np.where(pos, np.cbrt(np.where(pos, self.weights, 1.0)), 1.0)
        after = np.where(pos, 1.0, self.weights)
        return inside, after

    def pair_block_values(self, axes, e, blender, dtype):
        """``w_e k(...)`` of ball ``e[p]`` on the ``n^3`` lattice of ``axes[p]`` (P, 3, n)."""
        d = axes - self.centers[e][:, :, None]  # (P, 3, n) float64
        inv_r2 = 1.0 / self.radii[e] ** 2
        w = self.weights[e]
        if self.inv_linear is None and blender:
            # t = 1 - |d|^2 / R^2 is separable: (1 - dx^2/R^2) - (dy^2 + dz^2)/R^2,
            # one (P, n, n) plane and one full-size pass; a positive weight is
            # folded in as cbrt(w) so w t^3 = (cbrt(w) t)^3 needs no extra pass.
            sq = d * d * inv_r2[:, None, None]
            cw, wf = self.separable_weights()
            c = cw[e]  # chosen per ball, so a sample never depends on which balls share its chunk
            ax = (c[:, None] * (1.0 - sq[:, 0])).astype(dtype)
            yz = (c[:, None, None] * (sq[:, 1, :, None] + sq[:, 2, None, :])).astype(dtype)
            t = np.subtract(ax[:, :, None, None], yz[:, None, :, :])
            np.maximum(t, row(t, 0.0), out=t)
            v = t * t
            v *= t
            if np.any(w <= 0):
                v *= wf[e].astype(dtype)[:, None, None, None]  # 1 for positive balls: exact
            return v
        d = d.astype(dtype)
        inv_r2 = inv_r2.astype(dtype)
        if self.inv_linear is None:
            sq = d * d * inv_r2[:, None, None]
            r2 = sq[:, 0, :, None, None] + sq[:, 1, None, :, None] + sq[:, 2, None, None, :]
        else:
            a = self.inv_linear[e].astype(dtype)  # (P, 3, 3)
            r2 = None
            for comp in range(3):
                t = a[:, comp, :, None] * d  # (P, 3, n)
                q = t[:, 0, :, None, None] + t[:, 1, None, :, None] + t[:, 2, None, None, :]
                r2 = q * q if r2 is None else r2 + q * q
            r2 *= inv_r2[:, None, None, None]
        if blender:
            t = np.subtract(1.0, r2, out=r2)
            np.maximum(t, row(t, 0.0), out=t)
            v = t * t
            v *= t
        else:
            v = self.kernel.value(np.sqrt(r2)).astype(dtype)
        v *= w.astype(dtype)[:, None, None, None]
        return v

    def sum_evaluate_in_blocks(self, pack, points, point_block, origins, step, n, dtype=np.float64,
                               values=True):
        """The sum's ``(values, gradients)`` at points known to lie in the last filled blocks.

        ``point_block[k]`` is the block (row of ``origins``) holding
        ``points[k]``. Reuses the (block, ball) pairs of the last block fill
        on the same blocks instead of a spatial query; a ball that misses a
        point's block contributes exactly 0, so the result equals the
        pointwise sum (to rounding). ``dtype=np.float32`` halves the memory
        traffic (enough for normals); ``values=False`` skips the values
        (returned as ``None``).
        """
        p = np.asarray(points, dtype=np.float64)
        plan = None
        if wyvill_blocks.takes(self):  # the add-on's default kernel, compiled (the float64 sums below)
            fast = wyvill_blocks.evaluate_in_blocks(self, pack, p, point_block, origins, step, n, values)
            if fast is not None:
                return fast
        if self.kernel.name == "blender" and self.inv_linear is None:
            fast = jit.kernels() if dtype == np.float32 and not values else None
            pairs = cached_pairs(pack, origins, step, n) if fast is not None else None
            if pairs is not None:  # compiled loops: the same float32 sums, bitwise
                bi, ei = pairs
                start = np.searchsorted(bi, np.arange(len(np.reshape(origins, (-1, 3))) + 1))
                used, ei = paired_balls(ei, len(self.centers))  # an edit's few blocks: their balls only
                centers, radii = self.centers[used], self.radii[used]
                params = np.empty((len(centers), 5), dtype=np.float32)
                params[:, :3] = centers
                params[:, 3] = 1.0 / radii ** 2
                params[:, 4] = self.weights[used]
                pb = np.asarray(point_block, dtype=np.int64)
                # Each vertex reads the balls of its block's octant only: the others are
                # exactly 0 there, so the sums are bitwise those over the block's list.
                axes = lattice_coords(np.reshape(origins, (-1, 3)), step, n)
                slack = 1e-6 * (1.0 + np.abs(axes).max(axis=(1, 2)))
                reach2 = (1.002 * radii * self.kernel.support) ** 2
                p = np.ascontiguousarray(p)
                grad = partial(fast.balls.octant_gradients, axes=axes, start=start, balls=ei,
                               centers=centers, reach2=reach2, slack=slack, params=params)
                parts = threads.even_cuts(len(p), minimum=GRADIENT_SPLIT)  # vertices are independent
                g = threads.run([partial(grad, p[a:b], pb[a:b]) for a, b in zip(parts[:-1], parts[1:])])
                return None, g[0] if len(g) == 1 else np.concatenate(g)
            plan = block_plan(pack, point_block, origins, step, n)
        if plan is None:
            v, g = self.sum_evaluate(p, pack.pairs(p))
            return (v if values else None), g
        order, steps = plan
        q = p.astype(dtype, copy=False)[order]  # convert, then gather fewer bytes
        params = np.empty((len(self.centers), 5), dtype=dtype)
        params[:, :3] = self.centers
        params[:, 3] = 1.0 / self.radii ** 2
        params[:, 4] = self.weights
        vq = np.zeros(len(q) if values else 0, dtype=dtype)
        gq = np.zeros((len(q), 3), dtype=dtype)
        for k, balls, lens in steps:
            par = np.repeat(params[balls], lens, axis=0)
            d = q[:k] - par[:, :3]
            t = d[:, 0] * d[:, 0]  # column products: about twice as fast as einsum here
            t += d[:, 1] * d[:, 1]
            t += d[:, 2] * d[:, 2]
            t *= par[:, 3]
            np.subtract(1.0, t, out=t)
            np.maximum(t, row(t, 0.0), out=t)
            wt2 = par[:, 4] * t
            wt2 *= t
            if values:
                vq[:k] += wt2 * t
            wt2 *= par[:, 3]
            wt2 *= dtype(-6.0)
            d *= wt2[:, None]
            gq[:k] += d
        g = np.zeros((len(p), 3))
        g[order] = gq
        if not values:
            return None, g
        v = np.zeros(len(p))
        v[order] = vq
        return v, g

    def accumulate_in_blocks(self, pack, points, acc, unit_ids, point_block, origins, step, n):
        """Attributes at points known to lie in the last filled blocks, from its pairs.

        Same blend (colors weighted by each ball's field, dominant ball and
        its material, ties to the first) without a spatial query; falls
        back to the pointwise path.
        """
        if wyvill_blocks.takes(self) and wyvill_blocks.accumulate_in_blocks(
                self, pack, points, acc, unit_ids, point_block, origins, step, n, MAX_BLOCK_RANKS):
            return  # the add-on's default kernel, compiled
        plan = block_plan(pack, point_block, origins, step, n)
        p = np.asarray(points, dtype=np.float64)
        if plan is None or len(plan[1]) > MAX_BLOCK_RANKS:
            # crowded blocks (dense particles): the block's every ball at every point is far
            # more pairs than the spatial query's balls whose support holds the point
            return pack.accumulate_attributes(p, acc, unit_ids)
        order, steps = plan
        q = p[order]
        nq = len(q)
        wsum = np.zeros(nq)
        csum = np.zeros((nq, 4))
        best = np.zeros(nq)
        elem = np.full(nq, -1, dtype=np.int64)
        rsum = None if acc.rest is None else np.zeros((nq, 3))
        for k, balls, lens in steps:
            e = np.repeat(balls, lens)
            ql = self.local_offsets(q[:k] - self.centers[e], e)
            v = self.weights[e] * self.kernel.value(np.sqrt(np.einsum("ki,ki->k", ql, ql)) / self.radii[e])
            v = np.maximum(v, 0.0)  # only positive contributions blend
            wsum[:k] += v
            csum[:k] += v[:, None] * self.colors[e]
            if rsum is not None:  # rest coordinates: the offset in the ball's own frame
                rsum[:k] += v[:, None] * ql
            better = v > best[:k]  # ascending ball order per point: ties stay with the first
            best[:k] = np.where(better, v, best[:k])
            elem[:k] = np.where(better, e, elem[:k])
        rows = order
        hit = elem >= 0
        acc.weight[rows] += wsum
        acc.color[rows] += csum
        if rsum is not None:
            acc.rest[rows] += rsum
        acc.dominate(rows[hit], best[hit], unit_ids[elem[hit]], self.materials[elem[hit]])

    # -- culling ---------------------------------------------------------------------------
    def _pair_ranges(self, lo, hi, bi, ei):
        """Per (box, ball) pair, the ball's values at the nearest and farthest box points."""
        qc = 0.5 * (lo[bi] + hi[bi]) - self.centers[ei]
        qh = 0.5 * (hi[bi] - lo[bi])
        if self.inv_linear is not None:
            a = self.inv_linear[ei]
            qc = np.einsum("kij,kj->ki", a, qc)
            qh = np.einsum("kij,kj->ki", np.abs(a), qh)
        aqc = np.abs(qc)
        near = np.maximum(aqc - qh, 0.0)
        far = np.add(aqc, qh, out=aqc)
        w = self.weights[ei]
        if self.kernel.name == "blender":
            # (1 - s^2)^3 from s^2 directly: no square roots.
            inv_r2 = 1.0 / self.radii[ei] ** 2
            khi = np.maximum(1.0 - np.einsum("ki,ki->k", near, near) * inv_r2, 0.0)
            khi = w * khi * khi * khi
            klo = np.maximum(1.0 - np.einsum("ki,ki->k", far, far) * inv_r2, 0.0)
            klo = w * klo * klo * klo
        else:
            rad = self.radii[ei]
            khi = w * self.kernel.value(np.sqrt(np.einsum("ki,ki->k", near, near)) / rad)
            klo = w * self.kernel.value(np.sqrt(np.einsum("ki,ki->k", far, far)) / rad)
        return np.minimum(khi, klo), np.maximum(khi, klo)

    def sum_interval(self, lo, hi):
        """Conservative ``(fmin, fmax)`` of the sum over boxes, vectorized.

        For each (box, ball) pair the box is mapped to the ball's frame and
        bounded by an axis-aligned box there (exact for spheres); the
        nearest and farthest distances of that box to the center bound
        ``s``, and the decreasing kernel turns them into value bounds.
        """
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        nb = len(lo)
        local = self.local_balls(lo.min(axis=0), hi.max(axis=0)) if nb else None
        if local is not None:  # a few boxes (an edit's): the balls near them give the same sums
            return local[0].sum_interval(lo, hi)
        slo, shi = self.support_boxes()
        spheres = self.kernel.name == "blender" and self.inv_linear is None
        if spheres and nb and np.all(np.isfinite([slo, shi])):
            fast = jit.kernels()
            grid = lattice_grid(lo, hi) if fast is not None else None
            if grid is not None:  # the polygonizer's blocks: the same sums from compiled loops
                return self._compiled_intervals(fast, grid, lo, hi, slo, shi)
        if nb and wyvill_blocks.takes(self):  # the add-on's default kernel, compiled
            fast = wyvill_blocks.intervals(self, lo, hi)
            if fast is not None:
                return fast
        bi, ei = grid_pairs(lo, hi, slo, shi)
        a, b = self._pair_ranges(lo, hi, bi, ei)
        return np.bincount(bi, a, minlength=nb), np.bincount(bi, b, minlength=nb)

    def _compiled_intervals(self, fast, grid, lo, hi, slo, shi):
        """:meth:`sum_interval` by the compiled loops, in slabs of grid columns, one thread each."""
        origin, step, cells, dims = grid
        fmin = np.zeros(len(lo))
        fmax = np.zeros(len(lo))
        fill = partial(fast.balls.intervals_slab, fmin, fmax, cells=cells, dims=dims, origin=origin,
                       step=step, lo=lo, hi=hi, slo=slo, shi=shi, centers=self.centers,
                       inv_r2=1.0 / self.radii ** 2, weights=self.weights)
        m = len(self.centers)
        edges = [0, int(dims[0])]
        if threads.threads() > 1 and dims[0] > 1 and m >= INTERVAL_SPLIT:
            # slabs of grid columns split at quantiles of the centers' columns, each visiting
            # only the balls whose support box reaches it (a box sums its balls in order)
            q = np.quantile(self.centers[:, 0], np.arange(1, threads.threads()) / threads.threads())
            inner = np.clip(np.floor((q - origin[0]) / step[0]).astype(np.int64), 1, dims[0] - 1)
            edges = [0] + sorted(set(inner.tolist())) + [int(dims[0])]
        if len(edges) == 2:
            fill(0, edges[1], np.arange(m))
            return fmin, fmax
        # the column range _cell_range gives each ball (a superset is harmless: the kernel clamps)
        x0 = np.floor((slo[:, 0] - origin[0]) / step[0]) - 1
        x1 = np.floor((shi[:, 0] - origin[0]) / step[0] + 1e-6)
        threads.run([partial(fill, a, b, np.flatnonzero((x1 >= a) & (x0 <= b - 1)))
                     for a, b in zip(edges[:-1], edges[1:])])
        return fmin, fmax

    def leaf_intervals(self, lo, hi, pack):
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        bi, ei = grid_pairs(lo, hi, *self.support_boxes())
        a, b = self._pair_ranges(lo, hi, bi, ei)
        key = bi * np.int64(self.n_leaves) + self.leaf[ei]
        order = np.argsort(key, kind="stable")
        starts, run = runs(key[order])
        return (bi[order][starts], self.leaf[ei][order][starts], np.bincount(run, a[order]),
                np.bincount(run, b[order]))

    def ball_bounds(self, level):
        """Per-ball boxes ``(lo, hi, keep)`` whose union holds ``{F > level}`` of the sum.

        For ``level > 0``: at a point where ``F > level`` the largest
        positive contribution exceeds ``level / n``, ``n`` the number of
        positive balls whose support contains the point; all those supports
        overlap the dominant ball's, so ``n <= K_i`` (the positive balls whose
        support box meets ball ``i``'s). Hence the point lies within
        ``R_i k^-1(level / (w_i K_i))`` of ball ``i`` in its own metric. A lone
        ball gets the exact ``R k^-1(level / w)``. Negative balls only lower
        ``F`` and are ignored. The counts ``K_i`` come from one binning of the
        support boxes (:class:`.binning.BoxGrid`), in bulk.
        """
        level = float(level)
        pos = self.weights > 0
        lo, hi = self.support_boxes()
        if level <= 0:
            return lo, hi, pos
        idx = np.flatnonzero(pos)
        rho = np.zeros(len(self.centers))
        keep = np.zeros(len(self.centers), bool)
        if len(idx):
            grid = BoxGrid(lo[idx], hi[idx])
            r, ok = self._bound_radii(idx, grid.overlap_counts(lo[idx], hi[idx]), level)
            rho[idx[ok]] = r
            keep[idx[ok]] = True
        h = self.half_extent(rho)
        return self.centers - h, self.centers + h, keep

    def _bound_radii(self, rows, counts, level):
        """``R k^-1(level / (w K))`` of balls ``rows`` with counts ``K``, for those that reach it."""
        y = level / (self.weights[rows] * counts.astype(np.float64))
        reach = y < self.kernel.peak
        return self.radii[rows[reach]] * self.kernel.inverse(y[reach]), reach

    def _half_extent_rows(self, rho, rows):
        rho = np.asarray(rho, dtype=np.float64).reshape(-1, 1)
        if self.linear is None:
            return np.broadcast_to(rho, (len(rows), 3))
        return rho * np.linalg.norm(self.linear[rows], axis=2)

    def sum_bounds(self, level):
        """Box holding ``{F > level}`` of the sum of every ball (None: unbounded).

        The union of :meth:`ball_bounds`' boxes, found without counting the
        neighbours of every ball: a ball's box lies inside its support box,
        so on each of the six sides only the balls whose support reaches past
        the best side found so far can move it. They are taken in the order
        of their support's reach, their counts ``K_i`` found in bulk, until
        the next support falls short -- a few balls along the boundary, not
        all ``N`` (the same box, bitwise).
        """
        level = float(level)
        if level < 0:
            return None  # F = 0 far away (and F < 0 near negative balls): {F > level} is everything
        lo, hi = self.support_boxes()
        pos = self.weights > 0
        if level == 0:
            if not pos.any():
                return Box.empty()
            return Box(lo[pos].min(axis=0), hi[pos].max(axis=0))
        every = bool(pos.all())
        idx = np.arange(len(pos)) if every else np.flatnonzero(pos)
        if len(idx) == 0:
            return Box.empty()
        plo, phi = (lo, hi) if every else (lo[idx], hi[idx])
        # A lone ball's box (K = 1) lies inside its exact box (K >= 1): the lone boxes' union
        # is a first bound on each side, and only the balls whose support reaches past it
        # can set that side (rounding of the kernel's inverse is covered by a margin).
        w = self.weights[idx]
        if w.min() == w.max():  # one weight: one inverse (the same value per ball)
            s_lone = self.kernel.inverse(np.array([level / w[0]]))
            rho = self.radii[idx] * s_lone if level / w[0] < self.kernel.peak else np.full(len(idx), -1.0)
        else:
            rho = np.full(len(idx), -1.0)
            r, ok = self._bound_radii(idx, np.ones(len(idx), np.int64), level)
            rho[ok] = r
        fast = jit.kernels() if self.linear is None else None
        if fast is not None:
            centers = self.centers if every else self.centers[idx]
            first, start, rows = fast.binning.side_candidates(
                np.ascontiguousarray(plo), np.ascontiguousarray(phi), centers, rho, 1e-9)
            lists = [rows[start[k]:start[k + 1]] for k in range(6)]
        else:
            keep = rho >= 0
            h = self._half_extent_rows(rho[keep], idx[keep])
            c = self.centers[idx[keep]]
            first, lists = side_candidates(plo, phi, c - h, c + h, 1e-9)
        grid = None
        out = np.empty((2, 3))
        for side in (0, 1):
            sign = 1.0 if side == 0 else -1.0  # minimize sign * coordinate
            ends = plo if side == 0 else phi
            for axis in range(3):
                bound = sign * first[side, axis]
                best = np.inf
                for k in (0, 1):
                    if k == 0:
                        part = lists[3 * side + axis]
                    elif best <= bound:
                        break  # every ball left reaches no further than the first bound
                    else:
                        part = np.flatnonzero(sign * ends[:, axis] > bound)
                    # the support's reach on this side bounds what a ball's box can reach
                    reach = sign * ends[part, axis]
                    order = np.argsort(reach, kind="stable")
                    part, reach = part[order], reach[order]
                    a, size = 0, 16
                    while a < len(part) and reach[a] <= best:
                        chunk = part[a:a + size]
                        rows = idx[chunk]
                        if grid is None:
                            grid = BoxGrid(plo, phi)
                        counts = grid.overlap_counts(plo[chunk], phi[chunk])
                        r, ok = self._bound_radii(rows, counts, level)
                        if ok.any():
                            h = self._half_extent_rows(r, rows[ok])[:, axis]
                            best = min(best, float(np.min(sign * (self.centers[rows[ok], axis] - sign * h))))
                        a, size = a + size, 2 * size
                if best == np.inf:
                    return Box.empty()  # no ball reaches the level
                out[side, axis] = sign * best
        return Box(out[0], out[1])
