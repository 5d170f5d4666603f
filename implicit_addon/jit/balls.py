"""Point blobs (``Balls`` with Blender's kernel, spheres) on lattice blocks and at vertices, compiled.

The loops of :meth:`.nodes.balls.Balls.block_values` and
:meth:`.nodes.balls.Balls.evaluate_in_blocks`, with the very operations of
their NumPy versions in the same order, in the same precision: samples
``w (1 - |p - c|^2 / R^2)^3`` from the separable float64 per-axis terms
rounded to float32, summed per block in ascending ball order; gradients
``-6 w (1 - s)^2 (p - c) / R^2`` in float32. The results are bitwise the
NumPy ones. The field is the metaball sum of Blinn [1]_ with the compact
polynomial falloff of Wyvill, McPheeters & Wyvill [2]_ in Blender's
``(1 - s^2)^3`` form (:class:`.field.kernels.BlenderKernel`).

References
----------
.. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
       Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
.. [2] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
"""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def block_values(out, axes, start, balls, centers, inv_r2, cube_root_w, w_factor):
    """Add ball ``balls[start[b]:start[b + 1]]`` (ascending) into ``out[b]`` (B, n, n, n) float32.

    ``axes`` (B, 3, n) float64 lattice coordinates; per ball: ``inv_r2``
    ``1 / R^2``, ``cube_root_w`` the cube root of a positive weight (else 1,
    folded into the cubed term), ``w_factor`` the float32 weight of a
    non-positive ball (else 1: a product by one is exact).
    """
    nb, _, n = axes.shape
    ax = np.empty(n, dtype=np.float32)
    sy = np.empty(n, dtype=np.float64)
    sz = np.empty(n, dtype=np.float64)
    yz = np.empty((n, n), dtype=np.float32)
    zero = np.float32(0.0)
    for b in range(nb):
        for p in range(start[b], start[b + 1]):
            e = balls[p]
            r2 = inv_r2[e]
            cw = cube_root_w[e]
            wf = w_factor[e]
            # The term is positive only where ax[i] > yz[j, k] >= 0; yz[j, k] is at least
            # f32(cw sy[j]) and f32(cw sz[k]) (rounding is monotone), so the box of
            # lattice points where each of these is below the largest ax[i] holds every
            # sample the ball changes: the others would add exactly 0 (skipped).
            i0 = n
            i1 = -1
            amax = zero
            for i in range(n):  # selects, not branches: the ranges' ends are unpredictable
                d = axes[b, 0, i] - centers[e, 0]
                a = np.float32(cw * (1.0 - d * d * r2))
                ax[i] = a
                pos = a > zero
                i0 = min(i0, i if pos else n)
                i1 = max(i1, i if pos else -1)
                amax = max(amax, a)
                d = axes[b, 1, i] - centers[e, 1]
                sy[i] = d * d * r2
                d = axes[b, 2, i] - centers[e, 2]
                sz[i] = d * d * r2
            if i1 < 0:
                continue
            j0 = n
            j1 = -1
            k0 = n
            k1 = -1
            for j in range(n):
                py = np.float32(cw * sy[j]) < amax
                pz = np.float32(cw * sz[j]) < amax
                j0 = min(j0, j if py else n)
                j1 = max(j1, j if py else -1)
                k0 = min(k0, j if pz else n)
                k1 = max(k1, j if pz else -1)
            if j1 < 0 or k1 < 0:
                continue
            for k in range(k0, k1 + 1):
                for j in range(j0, j1 + 1):
                    yz[j, k] = np.float32(cw * (sy[j] + sz[k]))
            for i in range(i0, i1 + 1):
                a = ax[i]
                for j in range(j0, j1 + 1):
                    for k in range(k0, k1 + 1):
                        # Outside the sphere t is clamped to 0 and adds exactly nothing (a sum
                        # is never -0), as in NumPy; a select, not a branch (half the box).
                        t = a - yz[j, k]
                        t = t if t > zero else zero
                        out[b, i, j, k] += t * t * t * wf


@njit(cache=True, nogil=True)
def gradients(points, point_block, start, balls, params):
    """Float32 gradients of the blob sum at ``points`` (V, 3) float32, returned as float64 (V, 3).

    ``point_block[v]`` is the block holding point ``v``, whose balls are
    ``balls[start[b]:start[b + 1]]`` (ascending); ``params`` (M, 5) float32:
    center, ``1 / R^2``, weight.
    """
    nv = points.shape[0]
    g = np.empty((nv, 3), dtype=np.float64)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    m6 = np.float32(-6.0)
    for v in range(nv):
        b = point_block[v]
        qx = points[v, 0]
        qy = points[v, 1]
        qz = points[v, 2]
        gx = zero
        gy = zero
        gz = zero
        for p in range(start[b], start[b + 1]):
            e = balls[p]
            dx = qx - params[e, 0]
            dy = qy - params[e, 1]
            dz = qz - params[e, 2]
            r2 = params[e, 3]
            t = dx * dx
            t += dy * dy
            t += dz * dz
            t *= r2
            t = one - t
            if t < zero:
                t = zero
            s = params[e, 4] * t
            s *= t
            s *= r2
            s *= m6
            gx += dx * s
            gy += dy * s
            gz += dz * s
        g[v, 0] = gx
        g[v, 1] = gy
        g[v, 2] = gz
    return g


@njit(cache=True, nogil=True)
def octant_gradients(points, point_block, axes, start, balls, centers, reach2, slack, params):
    """:func:`gradients` with each vertex's balls from its block's octant only.

    Octant ``o = 4 x + 2 y + z`` of block ``b`` is the box of its lattice
    points ``0..h`` or ``h..n-1`` (``h = (n - 1) / 2``) along each axis, and
    a vertex is in the one of the halves each coordinate falls in. The
    octant's balls are those of the block (ascending) whose support sphere
    (``reach2``: squared radius with a margin) comes within ``slack[b]`` (the
    float32 rounding of the gradient terms) of the octant: the others add
    exactly 0 at every vertex there, so the sums are bitwise those of
    :func:`gradients` over the block's whole list. Only the octants holding
    a vertex get a list. ``points`` (V, 3) float64, rounded to float32 as
    the NumPy path does.
    """
    nv = points.shape[0]
    nb, _, n = axes.shape
    half = (n - 1) // 2
    octant = np.empty(nv, dtype=np.int64)
    count = np.zeros(8 * nb + 1, dtype=np.int64)
    need = np.zeros(8 * nb, dtype=np.bool_)
    for v in range(nv):
        b = point_block[v]
        o = 0
        for d in range(3):
            if points[v, d] >= axes[b, d, half]:
                o |= 1 << (2 - d)
        octant[v] = 8 * b + o
        need[8 * b + o] = True
    near = np.empty((3, 2))
    mask = np.zeros(balls.shape[0], dtype=np.uint8)
    for b in range(nb):
        wanted = False
        for o in range(8):
            wanted |= need[8 * b + o]
        if not wanted:
            continue
        for p in range(start[b], start[b + 1]):
            e = balls[p]
            r = np.sqrt(reach2[e]) + slack[b]
            r2 = r * r
            for d in range(3):
                c = centers[e, d]
                for up in range(2):
                    lo = axes[b, d, half] if up else axes[b, d, 0]
                    hi = axes[b, d, n - 1] if up else axes[b, d, half]
                    x = lo - c if c < lo else (c - hi if c > hi else 0.0)
                    near[d, up] = x * x
            m = 0
            for o in range(8):
                k = 8 * b + o
                if need[k] and near[0, o >> 2] + near[1, (o >> 1) & 1] + near[2, o & 1] < r2:
                    m |= 1 << o
                    count[k + 1] += 1
            mask[p] = m
    for k in range(8 * nb):
        count[k + 1] += count[k]
    oballs = np.empty(count[8 * nb], dtype=np.int64)
    fill = count[:8 * nb].copy()
    for b in range(nb):
        for p in range(start[b], start[b + 1]):
            m = mask[p]
            if m == 0:
                continue
            for o in range(8):
                if (m >> o) & 1:
                    k = 8 * b + o
                    oballs[fill[k]] = balls[p]
                    fill[k] += 1
    g = np.empty((nv, 3), dtype=np.float64)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    m6 = np.float32(-6.0)
    for v in range(nv):
        qx = np.float32(points[v, 0])
        qy = np.float32(points[v, 1])
        qz = np.float32(points[v, 2])
        gx = zero
        gy = zero
        gz = zero
        k = octant[v]
        for p in range(count[k], count[k + 1]):
            e = oballs[p]
            dx = qx - params[e, 0]
            dy = qy - params[e, 1]
            dz = qz - params[e, 2]
            r2 = params[e, 3]
            t = dx * dx
            t += dy * dy
            t += dz * dz
            t *= r2
            t = one - t
            if t < zero:
                t = zero
            s = params[e, 4] * t
            s *= t
            s *= r2
            s *= m6
            gx += dx * s
            gy += dy * s
            gz += dz * s
        g[v, 0] = gx
        g[v, 1] = gy
        g[v, 2] = gz
    return g


@njit(cache=True, nogil=True, inline="always")
def _cell_range(lo, hi, origin, step, dims, axis):
    """Grid cells a closed box may meet along ``axis`` (as :func:`.spatial.lattice_box_pairs`)."""
    i0 = np.floor((lo - origin[axis]) / step[axis]) - 1
    i1 = np.floor((hi - origin[axis]) / step[axis] + 1e-6)
    return max(np.int64(i0), 0), min(np.int64(i1), dims[axis] - 1)


@njit(cache=True, nogil=True)
def _cell_table(cells, dims):
    table = np.empty(dims[0] * dims[1] * dims[2], dtype=np.int32)
    for x in range(table.shape[0]):
        table[x] = -1
    for b in range(cells.shape[0]):
        table[(cells[b, 0] * dims[1] + cells[b, 1]) * dims[2] + cells[b, 2]] = b
    return table


@njit(cache=True, nogil=True)
def intervals_slab(fmin, fmax, x_begin, x_end, balls, cells, dims, origin, step, lo, hi, slo, shi, centers,
                   inv_r2, weights):
    """``(fmin, fmax)`` of the blob sum over grid boxes, as :meth:`.nodes.balls.Balls.interval`, added
    into ``fmin``, ``fmax`` for the boxes of grid columns ``x_begin <= x < x_end``.

    For each ball of ``balls`` in ascending order (at least those whose
    support box reaches the slab), the boxes of the grid (``cells``, in
    ``dims`` cells from ``origin``, ``step`` wide) its support box
    ``[slo, shi]`` meets get the kernel at the nearest and farthest point of
    the box: the NumPy version's pairs, terms and summation order, without
    the pair arrays. Slabs that do not overlap touch disjoint boxes, and each
    box still sums its balls in ascending order, so slabs run in parallel
    threads give bitwise the result of one slab of all columns.
    """
    table = _cell_table(cells, dims)
    for q in range(balls.shape[0]):
        e = balls[q]
        x0, x1 = _cell_range(slo[e, 0], shi[e, 0], origin, step, dims, 0)
        x0 = max(x0, x_begin)
        x1 = min(x1, x_end - 1)
        if x1 < x0:
            continue
        y0, y1 = _cell_range(slo[e, 1], shi[e, 1], origin, step, dims, 1)
        z0, z1 = _cell_range(slo[e, 2], shi[e, 2], origin, step, dims, 2)
        r2 = inv_r2[e]
        w = weights[e]
        for ix in range(x0, x1 + 1):
            for iy in range(y0, y1 + 1):
                for iz in range(z0, z1 + 1):
                    a = table[(ix * dims[1] + iy) * dims[2] + iz]
                    if a < 0:
                        continue
                    near2 = 0.0
                    far2 = 0.0
                    meets = True
                    for d in range(3):
                        if lo[a, d] > shi[e, d] or hi[a, d] < slo[e, d]:
                            meets = False
                        qc = abs(0.5 * (lo[a, d] + hi[a, d]) - centers[e, d])
                        qh = 0.5 * (hi[a, d] - lo[a, d])
                        near = max(qc - qh, 0.0)
                        far = qc + qh
                        near2 += near * near
                        far2 += far * far
                    if not meets:
                        continue
                    khi = max(1.0 - near2 * r2, 0.0)
                    khi = w * khi * khi * khi
                    klo = max(1.0 - far2 * r2, 0.0)
                    klo = w * klo * klo * klo
                    fmin[a] += min(khi, klo)
                    fmax[a] += max(khi, klo)


@njit(cache=True, nogil=True)
def merge_block_lists(start_a, balls_a, start_b, balls_b):
    """One ``(start, balls)`` from two block lists whose every ball of ``a`` precedes every ball of ``b``.

    Block ``k``'s list is ``a``'s then ``b``'s, so it stays ascending:
    :func:`block_pairs_range` over consecutive ball ranges, merged in
    order, is bitwise :func:`block_pairs_range` over all balls.
    """
    nb = start_a.shape[0] - 1
    start = np.empty(nb + 1, dtype=np.int64)
    start[0] = 0
    for k in range(nb):
        start[k + 1] = start[k] + (start_a[k + 1] - start_a[k]) + (start_b[k + 1] - start_b[k])
    out = np.empty(start[nb], dtype=np.int64)
    for k in range(nb):
        p = start[k]
        for q in range(start_a[k], start_a[k + 1]):
            out[p] = balls_a[q]
            p += 1
        for q in range(start_b[k], start_b[k + 1]):
            out[p] = balls_b[q]
            p += 1
    return start, out


@njit(cache=True, nogil=True)
def block_pairs_range(cells, dims, origin, step, lo, hi, slo, shi, centers, reach2, e_begin, e_end):
    """The (block, ball) pairs of :meth:`.nodes.balls.Balls.block_values` for balls ``e_begin <= e <
    e_end`` (one thread's part), sorted by block then ball.

    A pair when the ball's (padded) support box meets the block's box of
    lattice points ``[lo, hi]`` and its support sphere (``reach2``: squared
    radius) the block. Returns ``(start (B + 1,), balls)``: block ``b``'s
    balls are ``balls[start[b]:start[b + 1]]``, ascending.
    """
    nb = cells.shape[0]
    table = _cell_table(cells, dims)
    count = np.zeros(nb + 1, dtype=np.int64)
    for sweep in range(2):
        if sweep == 1:
            for b in range(nb):
                count[b + 1] += count[b]
            out = np.empty(count[nb], dtype=np.int64)
            fill = count[:nb].copy()
        for e in range(e_begin, e_end):
            x0, x1 = _cell_range(slo[e, 0], shi[e, 0], origin, step, dims, 0)
            y0, y1 = _cell_range(slo[e, 1], shi[e, 1], origin, step, dims, 1)
            z0, z1 = _cell_range(slo[e, 2], shi[e, 2], origin, step, dims, 2)
            for ix in range(x0, x1 + 1):
                for iy in range(y0, y1 + 1):
                    for iz in range(z0, z1 + 1):
                        a = table[(ix * dims[1] + iy) * dims[2] + iz]
                        if a < 0:
                            continue
                        near2 = 0.0
                        meets = True
                        for d in range(3):
                            if lo[a, d] > shi[e, d] or hi[a, d] < slo[e, d]:
                                meets = False
                            qc = abs(0.5 * (lo[a, d] + hi[a, d]) - centers[e, d])
                            near = max(qc - 0.5 * (hi[a, d] - lo[a, d]), 0.0)
                            near2 += near * near
                        if not meets or not near2 < reach2[e]:
                            continue
                        if sweep == 0:
                            count[a + 1] += 1
                        else:
                            out[fill[a]] = e
                            fill[a] += 1
    return count, out
