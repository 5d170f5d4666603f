"""Compiled block fill of segment packs (distance surfaces, Blender's kernel): bitwise the NumPy one.

The loops make, per lattice point, the very float32 operations of the
vectorized path (:func:`implicit_addon.packed.skeletal.segment_s2`, the
leaf's ``w (1 - s^2)^3`` of ``block_finish``, and the per-block reductions
of :mod:`implicit_addon.packed.blocks`), in the same order: the per-axis
terms in float64 rounded to float32, ``t' = x0 + (x1 + x2)`` and ``|x|^2``
alike, ``t = min(max(t', 0), 1)``, ``s^2 = |x|^2 - (|e|^2 s) t (2 t' - t)``
(``R = ra + t dr`` for varying radii), the smallest ``s^2`` of each leaf's
elements, then the leaves summed (or their maximum) in ascending order. So
a block filled here and its neighbour filled in NumPy share bitwise equal
face samples, and the re-mesher may meet both in one mesh. The normals
likewise: :func:`gradients` for leaves of one segment (bones, capsules),
:func:`nearest_gradients` for leaves of several (curves: each leaf's nearest
element, then its gradient), both for a sum.

This module imports only NumPy and numba (:func:`implicit_addon.jit._load`).
"""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def block_values(out, axes, start, elems, leaf, a, u, sc, scale, ra, dr, w, uniform, use_max, n_leaves):
    """Fill ``out`` (B, n, n, n) float32 with the blended field of segment leaves.

    Block ``b``'s elements are ``elems[start[b]:start[b + 1]]`` (ascending;
    a leaf's elements consecutive). Per element: ``a`` (E, 3) start,
    ``u`` (E, 3) ``e / |e|^2``, ``sc`` ``1/R^2`` for uniform radii (else 1),
    ``scale`` float32 ``sc |e|^2``, ``ra``/``dr`` float32 radius at the start
    and its increment; per leaf: ``w`` float32 weight. ``uniform``: every
    element has one radius; ``use_max``: the blend is a maximum (a leaf
    missing a block reads 0 there), else a sum.
    """
    nb, _, n = axes.shape
    tr = np.empty((3, n), dtype=np.float32)
    xx = np.empty((3, n), dtype=np.float32)
    cur = np.empty((n, n, n), dtype=np.float32)
    acc = np.empty((n, n, n), dtype=np.float32)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    two = np.float32(2.0)
    for b in range(nb):
        p = start[b]
        stop = start[b + 1]
        if p == stop:
            continue
        leaves = 0
        while p < stop:
            lf = leaf[elems[p]]
            q = p
            while q < stop and leaf[elems[q]] == lf:
                e = elems[q]
                for c in range(3):
                    for i in range(n):
                        x = axes[b, c, i] - a[e, c]
                        tr[c, i] = np.float32(x * u[e, c])
                        xx[c, i] = np.float32(x * x * sc[e])
                s = scale[e]
                r0 = ra[e]
                d = dr[e]
                for i in range(n):
                    for j in range(n):
                        for k in range(n):
                            traw = tr[0, i] + (tr[1, j] + tr[2, k])
                            s2 = xx[0, i] + (xx[1, j] + xx[2, k])
                            t = traw if traw > zero else zero
                            if t > one:
                                t = one
                            v = traw * two
                            v -= t
                            v *= t
                            v *= s
                            s2 -= v
                            if not uniform:
                                rr = t * d
                                rr += r0
                                rr *= rr
                                s2 /= rr
                            if q == p or s2 < cur[i, j, k]:
                                cur[i, j, k] = s2
                q += 1
            wl = w[lf]
            for i in range(n):
                for j in range(n):
                    for k in range(n):
                        t = one - cur[i, j, k]
                        if t < zero:
                            t = zero
                        v = t * t
                        v *= t
                        v *= wl
                        if leaves == 0:
                            acc[i, j, k] = v
                        elif use_max:
                            if v > acc[i, j, k]:
                                acc[i, j, k] = v
                        else:
                            acc[i, j, k] = acc[i, j, k] + v
            leaves += 1
            p = q
        floor = use_max and leaves < n_leaves
        for i in range(n):
            for j in range(n):
                for k in range(n):
                    v = acc[i, j, k]
                    if floor and v < zero:
                        v = zero
                    out[b, i, j, k] = v


@njit(cache=True, nogil=True)
def gradients(points, point_block, start, elems, table):
    """Float32 gradients of the sum of single-segment leaves (Blender's kernel) at points in blocks.

    ``point_block[v]``: the block holding point ``v``, whose elements are
    ``elems[start[b]:start[b + 1]]`` (ascending); ``table`` (E, 12) float32
    per element: start ``a``, ``e / |e|^2``, ``e``, ``ra``, ``dr``, the leaf's
    weight. The operations of :func:`implicit_addon.packed.segment_fast.blender_single_in_blocks`,
    in its order, so the normals are bitwise the NumPy ones. Returns (V, 3) float64.
    """
    nv = points.shape[0]
    g = np.empty((nv, 3), dtype=np.float64)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    m6 = np.float32(-6.0)
    for v in range(nv):
        b = point_block[v]
        gx = zero
        gy = zero
        gz = zero
        for p in range(start[b], start[b + 1]):
            e = elems[p]
            x0 = points[v, 0] - table[e, 0]
            x1 = points[v, 1] - table[e, 1]
            x2 = points[v, 2] - table[e, 2]
            tr = x0 * table[e, 3]
            tr += x1 * table[e, 4]
            tr += x2 * table[e, 5]
            t = tr if tr > zero else zero
            if t > one:
                t = one
            inner = tr == t and tr > zero and tr < one
            x0 -= t * table[e, 6]
            x1 -= t * table[e, 7]
            x2 -= t * table[e, 8]
            d2 = x0 * x0 + x1 * x1
            d2 += x2 * x2
            r = t * table[e, 10]
            r += table[e, 9]
            inv_r2 = one / (r * r)
            s2 = d2 * inv_r2
            tk = one - s2
            if tk < zero:
                tk = zero
            wt2 = table[e, 11] * tk
            wt2 *= tk
            coef = wt2 * inv_r2
            coef *= m6
            slope = table[e, 10] * d2 / r if inner else zero
            gx += coef * (x0 - slope * table[e, 3])
            gy += coef * (x1 - slope * table[e, 4])
            gz += coef * (x2 - slope * table[e, 5])
        g[v, 0] = gx
        g[v, 1] = gy
        g[v, 2] = gz
    return g


@njit(cache=True, nogil=True)
def nearest_gradients(q, p, point_block, start, elems, leaf, t32, t64, weight, reach):
    """Float64 gradients of the sum of segment leaves of several elements each (Blender's kernel).

    Per point, per leaf (a run of the block's elements ``elems[start[b]:start[b + 1]]``),
    the element of smallest ``s = |d| / R`` in float32 (``q``, ``t32``; ties to the first),
    then, where that ``s < reach``, its gradient in float64 (``p``, ``t64``) added in the
    list's order: the operations of
    :func:`implicit_addon.packed.segment_fast.nearest_in_blocks` and ``segment_fields``,
    in their order. ``t32``/``t64``: the (E, 12) segment table; ``weight`` per leaf.
    """
    nv = q.shape[0]
    g = np.zeros((nv, 3), dtype=np.float64)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    for v in range(nv):
        b = point_block[v]
        k = start[b]
        stop = start[b + 1]
        gx = 0.0
        gy = 0.0
        gz = 0.0
        while k < stop:
            lf = leaf[elems[k]]
            best = np.float32(np.inf)
            be = -1
            while k < stop and leaf[elems[k]] == lf:
                e = elems[k]
                x0 = q[v, 0] - t32[e, 0]
                x1 = q[v, 1] - t32[e, 1]
                x2 = q[v, 2] - t32[e, 2]
                tr = x0 * t32[e, 3]
                tr += x1 * t32[e, 4]
                tr += x2 * t32[e, 5]
                t = tr if tr > zero else zero
                if t > one:
                    t = one
                x0 -= t * t32[e, 6]
                x1 -= t * t32[e, 7]
                x2 -= t * t32[e, 8]
                d2 = x0 * x0 + x1 * x1
                d2 += x2 * x2
                r = t * t32[e, 10]
                r += t32[e, 9]
                s = np.sqrt(d2) / r
                if s < best:
                    best = s
                    be = e
                k += 1
            if be < 0 or not best < reach:
                continue
            e = be
            x0 = p[v, 0] - t64[e, 0]
            x1 = p[v, 1] - t64[e, 1]
            x2 = p[v, 2] - t64[e, 2]
            tr = x0 * t64[e, 3]
            tr += x1 * t64[e, 4]
            tr += x2 * t64[e, 5]
            t = tr if tr > 0.0 else 0.0
            if t > 1.0:
                t = 1.0
            inner = tr == t and tr > 0.0 and tr < 1.0
            x0 -= t * t64[e, 6]
            x1 -= t * t64[e, 7]
            x2 -= t * t64[e, 8]
            d2 = x0 * x0 + x1 * x1
            d2 += x2 * x2
            r = t * t64[e, 10]
            r += t64[e, 9]
            inv_r2 = 1.0 / (r * r)
            s2 = d2 * inv_r2
            w = weight[lf]
            slope = t64[e, 10] * d2 / r if inner else 0.0
            tk = 1.0 - s2
            if tk < 0.0:
                tk = 0.0
            c = -3.0 * w * tk * tk
            two = 2.0 * inv_r2
            gx = gx + c * (two * (x0 - slope * t64[e, 3]))
            gy = gy + c * (two * (x1 - slope * t64[e, 4]))
            gz = gz + c * (two * (x2 - slope * t64[e, 5]))
        g[v, 0] = gx
        g[v, 1] = gy
        g[v, 2] = gz
    return g
