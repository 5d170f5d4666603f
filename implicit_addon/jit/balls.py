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
    yz = np.empty((n, n), dtype=np.float32)
    for b in range(nb):
        for p in range(start[b], start[b + 1]):
            e = balls[p]
            r2 = inv_r2[e]
            cw = cube_root_w[e]
            wf = w_factor[e]
            for i in range(n):
                d = axes[b, 0, i] - centers[e, 0]
                ax[i] = np.float32(cw * (1.0 - d * d * r2))
                d = axes[b, 1, i] - centers[e, 1]
                sy[i] = d * d * r2
            for k in range(n):
                d = axes[b, 2, k] - centers[e, 2]
                sz = d * d * r2
                for j in range(n):
                    yz[j, k] = np.float32(cw * (sy[j] + sz))
            for i in range(n):
                a = ax[i]
                for j in range(n):
                    for k in range(n):
                        t = a - yz[j, k]
                        if t > 0:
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
def intervals(cells, dims, origin, step, lo, hi, slo, shi, centers, inv_r2, weights):
    """``(fmin, fmax)`` of the blob sum over grid boxes, as :meth:`.nodes.balls.Balls.interval`.

    For each ball in ascending order, the boxes of the grid (``cells``, in
    ``dims`` cells from ``origin``, ``step`` wide) its support box
    ``[slo, shi]`` meets get the kernel at the nearest and farthest point of
    the box: the NumPy version's pairs, terms and summation order, without
    the pair arrays.
    """
    nb = cells.shape[0]
    table = _cell_table(cells, dims)
    fmin = np.zeros(nb)
    fmax = np.zeros(nb)
    for e in range(centers.shape[0]):
        x0, x1 = _cell_range(slo[e, 0], shi[e, 0], origin, step, dims, 0)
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
    return fmin, fmax


@njit(cache=True, nogil=True)
def block_pairs(cells, dims, origin, step, lo, hi, slo, shi, centers, reach2):
    """The (block, ball) pairs of :meth:`.nodes.balls.Balls.block_values`, sorted by block then ball.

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
        for e in range(centers.shape[0]):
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
