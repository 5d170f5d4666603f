"""Balls: many point (and ellipsoid) primitives in one vectorized node.

The field of ``M`` balls is the classic metaball sum of Blinn's blobby
molecules [1]_ and the Wyvills' soft objects [2]_::

    F(p) = sum_i  w_i * k( |A_i (p - c_i)| / R_i )

with centers ``c_i``, radii ``R_i``, weights ``w_i`` (negative subtracts) and
one falloff kernel ``k`` (:mod:`.kernels`). ``A_i`` is the inverse of the
ball's local-to-world linear map ``L_i`` (identity for a sphere): a
non-uniform scale and rotation make the ball an ellipsoid whose semi-axes
are the columns of ``R_i L_i``. With the ``blender`` kernel and the weight
as stiffness this is Blender's Metaball field for ball and ellipsoid
elements, ``s * (1 - r^2/R^2)^3`` (``mball_tessellate.cc``, ``densfunc``).

Every evaluation touches only the (point, ball) pairs where the point lies
in the ball's support box (:func:`.spatial.candidate_pairs`), so 1000 balls
cost what their overlap costs, not ``N * M``.

Scene types: ``"balls"`` (many), ``"ball"`` (one point) and
``"ellipsoid"`` (one point with per-axis scale and a rotation).

References
----------
.. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
       Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
.. [2] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
"""

import numpy as np

from .. import jit
from ..errors import ModelError
from ..field import validate as V
from ..field.bounds import Box
from ..field.kernels import KERNELS, make_kernel
from ..field.node import Node, as_points
from ..field.spatial import BoxIndex, box_pairs, lattice_box_pairs, lattice_coords, lattice_grid
from ..scene.registry import register

_GREY = (0.8, 0.8, 0.8, 1.0)


def _kernel_from(d, path):
    name = V.get_string(d, "kernel", path, "blender", choices=set(KERNELS))
    params = V.get(d, "kernel_params", path, {})
    if not isinstance(params, dict):
        raise ModelError(V.join(path, "kernel_params"), f"must be an object, got {V.type_name(params)}")
    try:
        return make_kernel(name, **params)
    except (TypeError, ValueError) as e:
        raise ModelError(V.join(path, "kernel_params"), str(e)) from None


def _kernel_dict(kernel):
    out = {"kernel": kernel.name}
    if kernel.params():
        out["kernel_params"] = kernel.params()
    return out


def quaternion_matrix(q):
    """3x3 rotation of a unit quaternion ``(w, x, y, z)`` (Blender's order)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class Balls(Node):
    """``M`` balls or ellipsoids summed with one kernel.

    Parameters
    ----------
    centers : array_like (M, 3)
    radii : array_like (M,)
        Kernel radii ``R_i > 0`` (the support radius of compact kernels).
    weights : array_like (M,), optional
        ``w_i`` (default 1); negative weights subtract. For the ``blender``
        kernel this is Blender's stiffness.
    matrices : array_like (M, 3, 3) or (M, 4, 4), optional
        Local-to-world linear map of each ball (rotation times scale); a
        4x4's translation is added to the center.
    kernel : Kernel or str
        Falloff (default ``"blender"``); calibrated by :meth:`bind`.
    colors : array_like (M, 4) or (M, 3), optional
    materials : array_like (M,) of int, optional
    names : list of str, optional
    transform : array_like (4, 4), optional
        Applied to every ball (centers and matrices) at construction.
    """

    type_name = "balls"

    def __init__(self, centers, radii, weights=None, matrices=None, kernel="blender",
                 colors=None, materials=None, names=None, transform=None):
        c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        m = len(c)
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (m,)).copy()
        w = np.ones(m) if weights is None else np.broadcast_to(
            np.asarray(weights, dtype=np.float64), (m,)).copy()
        if m == 0:
            raise ValueError("balls: needs at least one ball")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(np.isfinite(w))):
            raise ValueError("balls: centers, radii and weights must be finite")
        if np.any(r <= 0):
            raise ValueError(f"balls: radius {int(np.argmax(r <= 0))} must be > 0")
        self._input = dict(centers=c.copy(), matrices=None if matrices is None else np.array(matrices, float),
                           transform=None if transform is None else np.array(transform, float))
        lin = None
        if matrices is not None:
            mats = np.asarray(matrices, dtype=np.float64)
            if mats.shape == (m, 4, 4):
                c = c + mats[:, :3, 3]
                mats = mats[:, :3, :3]
            if mats.shape != (m, 3, 3) or not np.all(np.isfinite(mats)):
                raise ValueError(f"balls: matrices must be finite with shape ({m}, 3, 3) or ({m}, 4, 4)")
            lin = mats.copy()
        if transform is not None:
            t = np.asarray(transform, dtype=np.float64)
            if t.shape != (4, 4) or not np.all(np.isfinite(t)):
                raise ValueError("balls: transform must be a finite 4x4 matrix")
            c = c @ t[:3, :3].T + t[:3, 3]
            tl = t[:3, :3]
            lin = np.broadcast_to(tl, (m, 3, 3)) if lin is None else np.einsum("ij,mjk->mik", tl, lin)
        if lin is not None and np.allclose(lin, np.eye(3)):
            lin = None
        if lin is not None:
            det = np.abs(np.linalg.det(lin))
            if np.any(det < 1e-12):
                bad = int(np.argmax(det < 1e-12))
                raise ValueError(f"balls: matrix {bad} is not invertible (zero scale?)")
        self.centers = c
        self.radii = r
        self.weights = w
        self.linear = lin  # local-to-world (M,3,3) or None
        self.inv = None if lin is None else np.linalg.inv(lin)
        self.kernel = make_kernel(kernel) if isinstance(kernel, str) else kernel
        self.colors = np.tile(_GREY, (m, 1)) if colors is None else _rgba(colors, m)
        self.materials = np.zeros(m, np.int64) if materials is None else np.broadcast_to(
            np.asarray(materials, dtype=np.int64), (m,)).copy()
        self.names = [f"ball{i}" for i in range(m)] if names is None else [str(s) for s in names]
        if len(self.names) != m:
            raise ValueError(f"balls: {len(self.names)} names for {m} balls")
        self._support_cache = None
        self._index = None
        self.name = ""

    # -- tree -------------------------------------------------------------
    def on_bind(self, iso):
        # The kernel is calibrated to the threshold (Gaussian); the copy gets its own.
        self.kernel = self.kernel.bind(iso)
        self._support_cache = None
        self._index = None

    def element_count(self):
        return len(self.centers)

    def describe(self):
        label = f" {self.name!r}" if self.name else ""
        if len(self.centers) == 1 and self.type_name != "balls":
            return f"{self.type_name}{label} (radius {self.radii[0]:g}, weight {self.weights[0]:g}, " \
                f"kernel {self.kernel.name})"
        kind = "ellipsoids" if self.linear is not None else "balls"
        return f"{self.type_name}{label} ({len(self.centers)} {kind}, kernel {self.kernel.name})"

    # -- geometry helpers -------------------------------------------------------
    def _half_extent(self, rho):
        """World half-size of each ball's region ``|A (p-c)| <= rho`` (M, 3)."""
        rho = np.asarray(rho, dtype=np.float64).reshape(-1, 1)
        if self.linear is None:
            return np.broadcast_to(rho, (len(self.centers), 3))
        # {c + L u : |u| <= rho}: half-size along axis j is rho * |row j of L|.
        return rho * np.linalg.norm(self.linear, axis=2)

    def support_boxes(self):
        """Per-ball support boxes ``(lo (M,3), hi (M,3))``: the field is 0 outside."""
        if self._support_cache is None:
            h = self._half_extent(self.radii * self.kernel.support)
            self._support_cache = (self.centers - h, self.centers + h)
        return self._support_cache

    def _local(self, points, pi, ei):
        """``q = A_i (p - c_i)`` for pairs, shape (K, 3)."""
        d = points[pi] - self.centers[ei]
        if self.inv is None:
            return d
        return np.einsum("kij,kj->ki", self.inv[ei], d)

    def _pairs(self, points):
        if self._index is None:
            self._index = BoxIndex(*self.support_boxes())
        return self._index.query(points)

    # -- evaluation ----------------------------------------------------------
    def values(self, points):
        p = as_points(points)
        pi, ei = self._pairs(p)
        q = self._local(p, pi, ei)
        s = np.sqrt(np.einsum("ki,ki->k", q, q)) / self.radii[ei]
        return np.bincount(pi, self.weights[ei] * self.kernel.value(s), minlength=len(p))

    def evaluate(self, points):
        p = as_points(points)
        pi, ei = self._pairs(p)
        if self.kernel.name == "blender" and self.inv is None:
            # Spheres, column by column (contiguous gathers).
            inv_r2 = (1.0 / self.radii ** 2)[ei]
            d = [p[:, a][pi] - self.centers[:, a][ei] for a in range(3)]
            t = np.maximum(1.0 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) * inv_r2, 0.0)
            wt2 = self.weights[ei] * t * t
            v = np.bincount(pi, wt2 * t, minlength=len(p))
            coef = -6.0 * wt2 * inv_r2
            g = np.empty((len(p), 3))
            for a in range(3):
                g[:, a] = np.bincount(pi, d[a] * coef, minlength=len(p))
            return v, g
        q = self._local(p, pi, ei)
        if self.kernel.name == "blender":
            # (1 - s^2)^3 needs no square root: value w t^3 and gradient
            # -6 w t^2 A^T q / R^2 with t = 1 - |q|^2 / R^2.
            inv_r2 = 1.0 / self.radii[ei] ** 2
            t = np.maximum(1.0 - np.einsum("ki,ki->k", q, q) * inv_r2, 0.0)
            w = self.weights[ei]
            t2 = t * t
            v = np.bincount(pi, w * t2 * t, minlength=len(p))
            gl = q * (-6.0 * w * t2 * inv_r2)[:, None]
            if self.inv is not None:
                gl = np.einsum("kji,kj->ki", self.inv[ei], gl)
            g = np.empty((len(p), 3))
            for axis in range(3):
                g[:, axis] = np.bincount(pi, gl[:, axis], minlength=len(p))
            return v, g
        r = np.sqrt(np.einsum("ki,ki->k", q, q))
        rad = self.radii[ei]
        s = r / rad
        w = self.weights[ei]
        v = np.bincount(pi, w * self.kernel.value(s), minlength=len(p))
        # grad_p k(|A(p-c)|/R) = k'(s) A^T q / (|q| R)
        coef = w * self.kernel.derivative(s) / (np.where(r > 0, r, 1.0) * rad)
        gl = q * coef[:, None]
        if self.inv is not None:
            gl = np.einsum("kji,kj->ki", self.inv[ei], gl)
        g = np.zeros((len(p), 3))
        for axis in range(3):
            g[:, axis] = np.bincount(pi, gl[:, axis], minlength=len(p))
        return v, g

    def block_values(self, origins, step, n, dtype=np.float32):
        """Field on ``n^3`` lattices ``origins[b] + step * (i, j, k)``.

        The polygonizer's fast path: separable per-axis offsets, (block,
        ball) pairs in vectorized chunks, no point array. Coordinates come
        from :func:`.spatial.lattice_coords` and each block sums its balls
        in one fixed order, so a lattice point shared by two blocks gets
        bitwise the same value in both (no cracks at block seams).

        Returns
        -------
        ndarray (B, n, n, n) of ``dtype``, indexed ``[b, i, j, k]``.
        """
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        nb = len(origins)
        out = np.zeros((nb, n, n, n), dtype=dtype)
        if nb == 0:
            return out
        axes = lattice_coords(origins, step, n)  # (B, 3, n)
        blo, bhi = axes[:, :, 0], axes[:, :, -1]
        # Pair tests get a margin far above float32 rounding: a ball whose
        # rounded value is nonzero at a shared face sample must be paired
        # with every block holding that sample, or the sums would differ.
        slo, shi = self.support_boxes()
        pad = 1e-3 * (shi - slo)
        slo, shi = slo - pad, shi + pad
        blender = self.kernel.name == "blender"
        fast = jit.kernels() if blender and self.inv is None and dtype == np.float32 else None
        grid = lattice_grid(blo, bhi) if fast is not None and np.all(np.isfinite([slo, shi])) else None
        if grid is not None:
            # the same pairs, in the same order, from compiled loops
            reach2 = (1.002 * self.radii * self.kernel.support) ** 2
            start, ei = fast.balls.block_pairs(grid[2], grid[3], grid[0], grid[1], blo, bhi, slo, shi,
                                               self.centers, reach2)
            bi = np.repeat(np.arange(nb), np.diff(start))
        else:
            start = None
            bi, ei = _block_pairs(blo, bhi, slo, shi)
            if len(bi) == 0:
                return out
            # Drop pairs whose support ball misses the block (box corners).
            qc = 0.5 * (blo[bi] + bhi[bi]) - self.centers[ei]
            qh = 0.5 * (bhi[bi] - blo[bi])
            if self.inv is not None:
                qc = np.einsum("kij,kj->ki", self.inv[ei], qc)
                qh = np.einsum("kij,kj->ki", np.abs(self.inv[ei]), qh)
            near = np.maximum(np.abs(qc) - qh, 0.0)
            hit = np.einsum("ki,ki->k", near, near) < (1.002 * self.radii[ei] * self.kernel.support) ** 2
            bi, ei = bi[hit], ei[hit]
            # Per block, balls in ascending index: every block sums a shared
            # sample's terms in the same order (balls missing a block add 0.0).
            order = np.lexsort((ei, bi))
            bi, ei = bi[order], ei[order]
        if len(bi) == 0:
            return out
        self._block_cache = (origins.copy(), float(step), int(n), bi, ei)
        if fast is not None:
            if start is None:
                start = np.searchsorted(bi, np.arange(nb + 1))
            cw, wf = self._separable_weights()
            fast.balls.block_values(out, axes, start, ei, self.centers, 1.0 / self.radii ** 2, cw,
                                    wf.astype(np.float32))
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
            v = self._pair_block_values(axes[b], e, blender, dtype)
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

    def _pair_block_values(self, axes, e, blender, dtype):
        """``w_e k(...)`` of ball ``e[p]`` on the ``n^3`` lattice of ``axes[p]`` (P, 3, n)."""
        d = axes - self.centers[e][:, :, None]  # (P, 3, n) float64
        inv_r2 = 1.0 / self.radii[e] ** 2
        w = self.weights[e]
        if self.inv is None and blender:
            # t = 1 - |d|^2 / R^2 is separable: (1 - dx^2/R^2) - (dy^2 + dz^2)/R^2,
            # one (P, n, n) plane and one full-size pass; a positive weight is
            # folded in as cbrt(w) so w t^3 = (cbrt(w) t)^3 needs no extra pass.
            # Chosen per ball, so a sample never depends on which balls share its chunk.
            sq = d * d * inv_r2[:, None, None]
            cw, wf = self._separable_weights()
            c = cw[e]
            ax = (c[:, None] * (1.0 - sq[:, 0])).astype(dtype)
            yz = (c[:, None, None] * (sq[:, 1, :, None] + sq[:, 2, None, :])).astype(dtype)
            t = np.subtract(ax[:, :, None, None], yz[:, None, :, :])
            np.maximum(t, 0.0, out=t)
            v = t * t
            v *= t
            if np.any(w <= 0):
                v *= wf[e].astype(dtype)[:, None, None, None]  # 1 for positive balls: exact
            return v
        d = d.astype(dtype)
        inv_r2 = inv_r2.astype(dtype)
        if self.inv is None:
            sq = d * d * inv_r2[:, None, None]
            r2 = sq[:, 0, :, None, None] + sq[:, 1, None, :, None] + sq[:, 2, None, None, :]
        else:
            a = self.inv[e].astype(dtype)  # (P, 3, 3)
            r2 = None
            for comp in range(3):
                t = a[:, comp, :, None] * d  # (P, 3, n)
                q = t[:, 0, :, None, None] + t[:, 1, None, :, None] + t[:, 2, None, None, :]
                r2 = q * q if r2 is None else r2 + q * q
            r2 *= inv_r2[:, None, None, None]
        if blender:
            t = np.maximum(np.subtract(1.0, r2, out=r2), 0.0, out=r2)
            v = t * t
            v *= t
        else:
            v = self.kernel.value(np.sqrt(r2)).astype(dtype)
        v *= w.astype(dtype)[:, None, None, None]
        return v

    def _separable_weights(self):
        """Per ball: the factor inside the cube (cbrt of a positive weight, else 1) and after it."""
        pos = self.weights > 0
        inside = np.where(pos, np.cbrt(np.where(pos, self.weights, 1.0)), 1.0)
        after = np.where(pos, 1.0, self.weights)
        return inside, after

    def _block_cache_fits(self, origins, step, n):
        """Whether the last :meth:`block_values` call was on these blocks (its pairs apply)."""
        cache = getattr(self, "_block_cache", None)
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        return not (cache is None or cache[1] != float(step) or cache[2] != int(n)
                    or cache[0].shape != origins.shape or not np.array_equal(cache[0], origins))

    def _block_plan(self, point_block, origins, step, n):
        """Rank-major traversal of the cached (block, ball) pairs for points in blocks.

        ``None`` when the last :meth:`block_values` call was not on these
        blocks. Otherwise ``(order, steps)``: the points are grouped by
        block and the blocks sorted by descending ball count, so the r-th
        ball of every block applies to one prefix ``[:k]`` of
        ``points[order]``; ``steps`` lists ``(k, balls)`` per rank with
        ``balls`` (k,) the ball of each point at that rank (ascending ball
        order per point). Ball parameters then come by ``np.repeat`` of
        per-block rows, not by per-pair gathers.
        """
        if not self._block_cache_fits(origins, step, n):
            return None
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        bi, ei = self._block_cache[3], self._block_cache[4]
        nb = len(origins)
        count = np.bincount(bi, minlength=nb)
        start = np.cumsum(count) - count
        pb = np.asarray(point_block, dtype=np.int64)
        by_block = np.argsort(pb, kind="stable")  # nearly sorted already: cheap
        nverts = np.bincount(pb, minlength=nb)
        vstart = np.cumsum(nverts) - nverts
        bo = np.argsort(-count, kind="stable")
        bo = bo[(nverts[bo] > 0) & (count[bo] > 0)]
        lens = nverts[bo]
        order = by_block[np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens - vstart[bo], lens)]
        cb = count[bo]
        cum = np.cumsum(lens)
        steps = []
        for r in range(int(cb[0]) if len(cb) else 0):
            m = int(np.searchsorted(-cb, -r, side="left"))  # blocks with more than r balls
            steps.append((int(cum[m - 1]), ei[start[bo[:m]] + r], lens[:m]))
        return order, steps

    def evaluate_in_blocks(self, points, point_block, origins, step, n, dtype=np.float64, values=True):
        """:meth:`evaluate` for points known to lie in lattice blocks.

        ``point_block[k]`` is the block (row of ``origins``) holding
        ``points[k]``. Reuses the (block, ball) pairs of the last
        :meth:`block_values` call on the same blocks instead of a hash-grid
        query; a ball that misses a point's block contributes exactly 0, so
        the result equals :meth:`evaluate` (to rounding). ``dtype=np.float32``
        halves the memory traffic (enough for normals); ``values=False``
        skips the field values (returned as ``None``) when only gradients
        are wanted.
        """
        p = as_points(points)
        plan = None
        if self.kernel.name == "blender" and self.inv is None:
            fast = jit.kernels() if dtype == np.float32 and not values else None
            if fast is not None and self._block_cache_fits(origins, step, n):
                bi, ei = self._block_cache[3], self._block_cache[4]
                start = np.searchsorted(bi, np.arange(len(self._block_cache[0]) + 1))
                params = np.empty((len(self.centers), 5), dtype=np.float32)
                params[:, :3] = self.centers
                params[:, 3] = 1.0 / self.radii ** 2
                params[:, 4] = self.weights
                pb = np.asarray(point_block, dtype=np.int64)
                return None, fast.balls.gradients(p.astype(np.float32), pb, start, ei, params)
            plan = self._block_plan(point_block, origins, step, n)
        if plan is None:
            return self.evaluate(points)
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
            np.maximum(t, 0.0, out=t)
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

    def accumulate_attributes_in_blocks(self, points, acc, point_block, origins, step, n):
        """:meth:`accumulate_attributes` for points known to lie in lattice blocks.

        Same blend (colors weighted by each ball's field, dominant ball and
        its material) from the pairs of the last :meth:`block_values` call,
        without a hash-grid query; falls back to :meth:`accumulate_attributes`.
        """
        plan = self._block_plan(point_block, origins, step, n)
        if plan is None:
            return self.accumulate_attributes(points, acc)
        first = acc.new_elements(self.names)
        p = as_points(points)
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
            ql = self._local(q[:k], slice(None), e)
            v = self.weights[e] * self.kernel.value(np.sqrt(np.einsum("ki,ki->k", ql, ql)) / self.radii[e])
            v = np.maximum(v, 0.0)  # only positive contributions blend
            wsum[:k] += v
            csum[:k] += v[:, None] * self.colors[e]
            if rsum is not None:  # rest coordinates: the offset in the ball's own frame
                rsum[:k] += v[:, None] * ql
            better = v > best[:k]
            best[:k] = np.where(better, v, best[:k])
            elem[:k] = np.where(better, e, elem[:k])
        rows = order
        hit = elem >= 0
        acc.weight[rows] += wsum
        acc.color[rows] += csum
        if rsum is not None:
            acc.rest[rows] += rsum
        r, b, el = rows[hit], best[hit], elem[hit]
        better = b > acc.best[r]
        r, b, el = r[better], b[better], el[better]
        acc.best[r] = b
        acc.element[r] = first + el
        acc.material[r] = self.materials[el]

    # -- culling ---------------------------------------------------------------
    def support(self):
        lo, hi = self.support_boxes()
        return Box(lo.min(axis=0), hi.max(axis=0))

    def ball_bounds(self, level=None):
        """Per-ball boxes ``(lo, hi, keep)`` whose union holds ``{F > level}``.

        For ``level > 0``: at a point where ``F > level`` the largest
        positive contribution exceeds ``level / n``, ``n`` the number of
        positive balls whose support contains the point; all those supports
        overlap the dominant ball's, so ``n <= K_i`` (the positive balls whose
        support box meets ball ``i``'s). Hence the point lies within
        ``R_i k^-1(level / (w_i K_i))`` of ball ``i`` in its own metric. A lone
        ball gets the exact ``R k^-1(level / w)``. Negative balls only lower
        ``F`` and are ignored.
        """
        level = self.iso if level is None else float(level)
        pos = self.weights > 0
        lo, hi = self.support_boxes()
        if level <= 0:
            return lo, hi, pos
        idx = np.flatnonzero(pos)
        a, b = box_pairs(lo[idx], hi[idx], lo[idx], hi[idx])
        k = np.bincount(a, minlength=len(idx)).astype(np.float64)
        rho = np.zeros(len(self.centers))
        keep = np.zeros(len(self.centers), bool)
        peak = self.kernel.peak
        y = level / (self.weights[idx] * k)
        reach = y < peak
        rho[idx[reach]] = self.radii[idx[reach]] * self.kernel.inverse(y[reach])
        keep[idx[reach]] = True
        h = self._half_extent(rho)
        return self.centers - h, self.centers + h, keep

    def bounds(self, level=None):
        level = self.iso if level is None else float(level)
        if level < 0 and np.any(self.weights < 0):
            return None  # F < 0 near negative balls, F = 0 elsewhere: {F > level} is everything
        if level < 0:
            return None
        lo, hi, keep = self.ball_bounds(level)
        if not keep.any():
            return Box.empty()
        return Box(lo[keep].min(axis=0), hi[keep].max(axis=0))

    def interval(self, lo, hi):
        """Conservative ``(fmin, fmax)`` of ``F`` over boxes, vectorized.

        For each (box, ball) pair the box is mapped to the ball's frame and
        bounded by an axis-aligned box there (exact for spheres); the
        nearest and farthest distances of that box to the center bound
        ``s``, and the decreasing kernel turns them into value bounds.
        """
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        nb = len(lo)
        slo, shi = self.support_boxes()
        if self.kernel.name == "blender" and self.inv is None and nb and np.all(np.isfinite([slo, shi])):
            fast = jit.kernels()
            grid = lattice_grid(lo, hi) if fast is not None else None
            if grid is not None:  # the polygonizer's blocks: the same sums from compiled loops
                return fast.balls.intervals(grid[2], grid[3], grid[0], grid[1], lo, hi, slo, shi,
                                            self.centers, 1.0 / self.radii ** 2, self.weights)
        bi, ei = _block_pairs(lo, hi, slo, shi)
        qc = 0.5 * (lo[bi] + hi[bi]) - self.centers[ei]
        qh = 0.5 * (hi[bi] - lo[bi])
        if self.inv is not None:
            a = self.inv[ei]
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
        fmin = np.bincount(bi, np.minimum(khi, klo), minlength=nb)
        fmax = np.bincount(bi, np.maximum(khi, klo), minlength=nb)
        return fmin, fmax

    # -- attributes --------------------------------------------------------------
    def accumulate_attributes(self, points, acc, index=None):
        first = acc.new_elements(self.names)
        p = as_points(points)
        pi, ei = self._pairs(p)
        q = self._local(p, pi, ei)
        v = self.weights[ei] * self.kernel.value(np.sqrt(np.einsum("ki,ki->k", q, q)) / self.radii[ei])
        hit = v > 0
        rows = pi if index is None else np.asarray(index)[pi]
        # Rest coordinates (asked for by acc.rest): the vertex in the ball's own frame, q = A_i (p - c_i).
        extra = {} if acc.rest is None else {"rest": q[hit]}
        acc.add(rows[hit], v[hit], self.colors[ei[hit]], self.materials[ei[hit]], first + ei[hit], **extra)

    # -- scene files -----------------------------------------------------------------
    def to_dict(self):
        d = {
            "type": "balls",
            "centers": self._input["centers"].tolist(),
            "radii": self.radii.tolist(),
            "weights": self.weights.tolist(),
        }
        if self._input["matrices"] is not None:
            d["matrices"] = self._input["matrices"].tolist()
        if self._input["transform"] is not None:
            d["transform"] = self._input["transform"].tolist()
        d.update(_kernel_dict(self.kernel))
        d["colors"] = self.colors.tolist()
        d["materials"] = self.materials.tolist()
        d["names"] = list(self.names)
        if self.name:
            d["name"] = self.name
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, {"centers", "radii", "weights", "matrices", "transform", "kernel",
                               "kernel_params", "colors", "materials", "names"})
        c = V.get_array(d, "centers", path, (-1, 3))
        m = len(c)
        radii = _per_ball(d, "radii", path, m, None, positive=True)
        weights = _per_ball(d, "weights", path, m, 1.0)
        mats = None
        if "matrices" in d:
            p = V.join(path, "matrices")
            a = np.asarray(d["matrices"], dtype=object)
            shape = (m, 4, 4) if a.ndim == 3 and a.shape[1:] == (4, 4) else (m, 3, 3)
            mats = V.array(d["matrices"], p, shape)
            det = np.abs(np.linalg.det(mats[:, :3, :3]))
            if np.any(det < 1e-12):
                raise ModelError(f"{p}[{int(np.argmax(det < 1e-12))}]", "must be invertible (zero scale?)")
        transform = V.get_matrix4(d, "transform", path)
        kernel = _kernel_from(d, path)
        colors = None
        if "colors" in d:
            p = V.join(path, "colors")
            a = V.array(d["colors"], p, (m, -1), nonnegative=True)
            if a.shape[1] not in (3, 4):
                raise ModelError(p, "each color must have 3 or 4 components (RGB or RGBA)")
            colors = a
        materials = None
        if "materials" in d:
            materials = V.array(d["materials"], V.join(path, "materials"), (m,), nonnegative=True)
            bad = materials != np.round(materials)
            if bad.any():
                raise ModelError(f"{V.join(path, 'materials')}[{int(np.argmax(bad))}]", "must be an integer")
        names = None
        if "names" in d:
            p = V.join(path, "names")
            names = d["names"]
            if not isinstance(names, list) or len(names) != m:
                raise ModelError(p, f"must be an array of {m} strings")
            for i, s in enumerate(names):
                if not isinstance(s, str):
                    raise ModelError(f"{p}[{i}]", f"must be a string, got {V.type_name(s)}")
        node_name = V.get_string(d, "name", path, "")
        try:
            node = cls(c, radii, weights, mats, kernel, colors, materials, names, transform)
        except ValueError as e:
            raise ModelError(path, str(e)) from None
        node.name = node_name
        return node


def _block_pairs(lo, hi, slo, shi):
    """(box, ball) pairs: by grid arithmetic for lattice blocks, else hashing."""
    pairs = lattice_box_pairs(lo, hi, slo, shi)
    return box_pairs(lo, hi, slo, shi) if pairs is None else pairs


def _per_ball(d, key, path, m, default, **limits):
    """A per-ball number list of length ``m``, or one number for all."""
    if key not in d:
        if default is None:
            raise ModelError(V.join(path, key), "missing")
        return np.full(m, default)
    v = d[key]
    p = V.join(path, key)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return np.full(m, V.number(v, p, **limits))
    return V.array(v, p, (m,), **limits)


def _rgba(colors, m):
    a = np.asarray(colors, dtype=np.float64)
    if a.ndim == 1:
        a = np.broadcast_to(a, (m, len(a)))
    if a.shape[0] != m or a.shape[1] not in (3, 4):
        raise ValueError(f"balls: colors must have shape ({m}, 3) or ({m}, 4)")
    if a.shape[1] == 3:
        a = np.concatenate([a, np.ones((m, 1))], axis=1)
    return a.copy()


class Ball(Balls):
    """One point primitive: ``w * k(|p - c| / R)`` (``"ball"`` in scene files).

    ``transform`` (4x4) places the ball; a non-uniform scale makes it an
    ellipsoid.
    """

    type_name = "ball"

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, weight=1.0, kernel="blender",
                 color=_GREY, material=0, name="", transform=None):
        super().__init__([center], [radius], [weight], None, kernel, [color], [material],
                         [name or "ball"], transform)
        self.name = name

    def to_dict(self):
        d = {"type": self.type_name, "center": self._input["centers"][0].tolist(),
             "radius": float(self.radii[0]), "weight": float(self.weights[0])}
        return _single_dict(self, d)

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, {"center", "radius", "weight", "kernel", "kernel_params", "color",
                               "material", "transform"})
        kw = _single_fields(d, path)
        transform = V.get_matrix4(d, "transform", path)  # outside the try: ModelError is a ValueError
        try:
            return cls(transform=transform, **kw)
        except ValueError as e:
            raise ModelError(path, str(e)) from None


def _single_dict(node, d):
    """Finish a one-element node's dict (ball, ellipsoid): kernel, display fields, transform."""
    d.update(_kernel_dict(node.kernel))
    d.update(color=node.colors[0].tolist(), material=int(node.materials[0]))
    if node.name:
        d["name"] = node.name
    if node._input["transform"] is not None:
        d["transform"] = node._input["transform"].tolist()
    return d


def _single_fields(d, path):
    return dict(
        center=V.get_vec3(d, "center", path, np.zeros(3)),
        radius=V.get_number(d, "radius", path, 1.0, positive=True),
        weight=V.get_number(d, "weight", path, 1.0),
        kernel=_kernel_from(d, path),
        color=V.get_color(d, "color", path),
        material=V.get_number(d, "material", path, 0, nonnegative=True, integer=True),
        name=V.get_string(d, "name", path, ""),
    )


class Ellipsoid(Balls):
    """A point primitive stretched by per-axis ``scale`` and turned by ``rotation``.

    Semi-axes of the kernel support are ``R * scale`` along the rotated
    axes; the field is ``w * k(|S^-1 Q^T (p - c)| / R)`` (Blender's
    ellipsoid element: ``densfunc`` divides the local offset by ``exp*``).

    Parameters
    ----------
    scale : (3,) positive floats
    rotation : quaternion ``(w, x, y, z)``, optional
    """

    type_name = "ellipsoid"

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, scale=(1.0, 1.0, 1.0),
                 rotation=(1.0, 0.0, 0.0, 0.0), weight=1.0, kernel="blender", color=_GREY,
                 material=0, name="", transform=None):
        scale = np.asarray(scale, dtype=np.float64)
        if scale.shape != (3,) or np.any(~np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError("ellipsoid: scale must be 3 numbers > 0")
        rotation = np.asarray(rotation, dtype=np.float64)
        if rotation.shape != (4,) or not np.all(np.isfinite(rotation)) or np.linalg.norm(rotation) == 0:
            raise ValueError("ellipsoid: rotation must be a non-zero quaternion (w, x, y, z)")
        lin = quaternion_matrix(rotation) * scale[None, :]
        super().__init__([center], [radius], [weight], lin[None], kernel, [color], [material],
                         [name or "ellipsoid"], transform)
        self.scale, self.rotation, self.name = scale, rotation, name

    def to_dict(self):
        d = {"type": self.type_name, "center": self._input["centers"][0].tolist(),
             "radius": float(self.radii[0]), "scale": self.scale.tolist(),
             "rotation": self.rotation.tolist(), "weight": float(self.weights[0])}
        return _single_dict(self, d)

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, {"center", "radius", "scale", "rotation", "weight", "kernel",
                               "kernel_params", "color", "material", "transform"})
        kw = _single_fields(d, path)
        scale = V.get_array(d, "scale", path, (3,), np.ones(3), positive=True)
        rot = V.get_array(d, "rotation", path, (4,), np.array([1.0, 0, 0, 0]))
        if np.linalg.norm(rot) == 0:
            raise ModelError(V.join(path, "rotation"), "must be a non-zero quaternion (w, x, y, z)")
        transform = V.get_matrix4(d, "transform", path)  # outside the try: ModelError is a ValueError
        try:
            return cls(scale=scale, rotation=rot, transform=transform, **kw)
        except ValueError as e:
            raise ModelError(path, str(e)) from None


for _cls in (Balls, Ball, Ellipsoid):
    register(_cls)

__all__ = ["Balls", "Ball", "Ellipsoid", "quaternion_matrix"]
