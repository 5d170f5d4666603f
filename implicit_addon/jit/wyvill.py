"""Point blobs with the Wyvills' soft-object kernel on lattice blocks and at vertices, compiled.

The loops of :meth:`.packed.points.PointElements.sum_block_values` and
:meth:`~.packed.points.PointElements.sum_evaluate` for spheres with the
:class:`.field.kernels.WyvillKernel` (the add-on's default), with the very
operations of their NumPy versions in the same order and precision: block
samples ``w k(s)``, ``s = sqrt(r^2 / R^2)`` from float32 per-axis terms
``(d_x^2 / R^2 + d_y^2 / R^2) + d_z^2 / R^2``, the kernel in float64, summed
per block in float32 in ascending ball order; vertex values and gradients
``w k'(s) (p - c) / (|p - c| R)`` in float64 over the balls of the vertex's
block in ascending order (the balls a vertex's spatial query would add that
are missing here add exactly 0). The results are bitwise the NumPy ones
(``tests/jit/test_wyvill.py``).

The kernel is the soft object of Wyvill, McPheeters & Wyvill [1]_,
``k(s) = 1 - 22/9 s^2 + 17/9 s^4 - 4/9 s^6`` for ``s < 1``, else 0.

References
----------
.. [1] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
"""

import numpy as np
from numba import njit

# the coefficients as the NumPy kernel spells them (``field.kernels.WyvillKernel``)
_A = -22.0 / 9.0
_B = 17.0 / 9.0
_C = 4.0 / 9.0
_DA = -44.0 / 9.0
_DB = 68.0 / 9.0
_DC = 24.0 / 9.0


@njit(cache=True, nogil=True, inline="always")
def _value(s):
    """``k(s)`` for ``0 <= s < 1`` (float64), as ``WyvillKernel.value``."""
    s2 = s * s
    return 1.0 + s2 * (_A + s2 * (_B - _C * s2))


@njit(cache=True, nogil=True, inline="always")
def _slope(s):
    """``k'(s)`` for ``0 <= s < 1`` (float64), as ``WyvillKernel.derivative``."""
    s2 = s * s
    return s * (_DA + s2 * (_DB - _DC * s2))


@njit(cache=True, nogil=True)
def block_values(out, axes, start, balls, centers, inv_r2, weights):
    """Add ball ``balls[start[b]:start[b + 1]]`` (ascending) into ``out[b]`` (B, n, n, n) float32.

    ``axes`` (B, 3, n) float64 lattice coordinates; per ball ``inv_r2``
    ``1 / R^2`` and ``weights``, both float32 (as NumPy rounds them). A
    lattice point with ``r^2 / R^2 >= 1`` gets ``k = 0``: skipped (it adds
    exactly nothing).
    """
    nb, _, n = axes.shape
    sx = np.empty(n, dtype=np.float32)
    sy = np.empty(n, dtype=np.float32)
    sz = np.empty(n, dtype=np.float32)
    one = np.float32(1.0)
    for b in range(nb):
        for p in range(start[b], start[b + 1]):
            e = balls[p]
            r2 = inv_r2[e]
            w = weights[e]
            for i in range(n):
                d = np.float32(axes[b, 0, i] - centers[e, 0])
                sx[i] = d * d * r2
                d = np.float32(axes[b, 1, i] - centers[e, 1])
                sy[i] = d * d * r2
                d = np.float32(axes[b, 2, i] - centers[e, 2])
                sz[i] = d * d * r2
            for i in range(n):
                if sx[i] >= one:
                    continue
                for j in range(n):
                    a = sx[i] + sy[j]
                    if a >= one:
                        continue
                    for k in range(n):
                        t = a + sz[k]
                        if t >= one:
                            continue  # s >= 1: k(s) = 0
                        s = np.float64(np.sqrt(t))
                        if s < 1.0:
                            out[b, i, j, k] += np.float32(_value(s)) * w


@njit(cache=True, nogil=True)
def evaluate(points, point_block, start, balls, centers, radii, weights, values):
    """Float64 ``(values (V,) or empty, gradients (V, 3))`` of the blob sum at ``points`` (V, 3).

    ``point_block[v]`` is the block holding point ``v``, whose balls are
    ``balls[start[b]:start[b + 1]]`` (ascending); ``values``: also the values.
    """
    nv = points.shape[0]
    g = np.zeros((nv, 3), dtype=np.float64)
    f = np.zeros(nv if values else 0, dtype=np.float64)
    for v in range(nv):
        b = point_block[v]
        px = points[v, 0]
        py = points[v, 1]
        pz = points[v, 2]
        fv = 0.0
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for p in range(start[b], start[b + 1]):
            e = balls[p]
            qx = px - centers[e, 0]
            qy = py - centers[e, 1]
            qz = pz - centers[e, 2]
            r = np.sqrt(qx * qx + qy * qy + qz * qz)
            rad = radii[e]
            s = r / rad
            if not s < 1.0:
                continue  # k = k' = 0 there: the term adds exactly nothing
            w = weights[e]
            fv += w * _value(s)
            c = w * _slope(s) / ((r if r > 0 else 1.0) * rad)
            gx += qx * c
            gy += qy * c
            gz += qz * c
        if values:
            f[v] = fv
        g[v, 0] = gx
        g[v, 1] = gy
        g[v, 2] = gz
    return f, g


@njit(cache=True, nogil=True)
def attributes(points, point_block, start, balls, centers, radii, weights, colors, rest):
    """Per point, over the balls of its block (ascending): ``(wsum, csum (V, 4), rsum (V, 3) or
    (0, 3), best, elem)``, the sums of the positive terms ``w k(s)``, of them times the ball's
    color and (``rest``) its offset ``p - c``, and the largest term with its ball (the first on
    a tie; -1 where none is positive), as :meth:`.packed.points.PointElements.accumulate_in_blocks`.
    """
    nv = points.shape[0]
    wsum = np.zeros(nv)
    csum = np.zeros((nv, 4))
    rsum = np.zeros((nv if rest else 0, 3))
    best = np.zeros(nv)
    elem = np.full(nv, -1, dtype=np.int64)
    for v in range(nv):
        b = point_block[v]
        px = points[v, 0]
        py = points[v, 1]
        pz = points[v, 2]
        for p in range(start[b], start[b + 1]):
            e = balls[p]
            qx = px - centers[e, 0]
            qy = py - centers[e, 1]
            qz = pz - centers[e, 2]
            s = np.sqrt(qx * qx + qy * qy + qz * qz) / radii[e]
            if not s < 1.0:
                continue
            t = weights[e] * _value(s)
            if not t > 0.0:
                continue  # only positive terms blend (a zero adds nothing)
            wsum[v] += t
            for c in range(4):
                csum[v, c] += t * colors[e, c]
            if rest:
                rsum[v, 0] += t * qx
                rsum[v, 1] += t * qy
                rsum[v, 2] += t * qz
            if t > best[v]:
                best[v] = t
                elem[v] = e
    return wsum, csum, rsum, best, elem


@njit(cache=True, nogil=True, inline="always")
def _cell_range(lo, hi, origin, step, dims, axis):
    """Grid cells a closed box may meet along ``axis`` (as :func:`.field.spatial.lattice_box_pairs`)."""
    i0 = np.floor((lo - origin[axis]) / step[axis]) - 1
    i1 = np.floor((hi - origin[axis]) / step[axis] + 1e-6)
    return max(np.int64(i0), 0), min(np.int64(i1), dims[axis] - 1)


@njit(cache=True, nogil=True)
def intervals(cells, dims, origin, step, lo, hi, slo, shi, centers, radii, weights):
    """``(fmin, fmax)`` of the blob sum over grid boxes, as :meth:`.packed.points.PointElements.sum_interval`.

    For each ball in ascending order, the boxes of the grid (``cells``, in
    ``dims`` cells from ``origin``, ``step`` wide) its support box
    ``[slo, shi]`` meets get ``w k(s)`` at the box's nearest and farthest
    point (the NumPy version's pairs and terms; its sums to rounding).
    """
    nb = cells.shape[0]
    table = np.empty(dims[0] * dims[1] * dims[2], dtype=np.int32)
    for x in range(table.shape[0]):
        table[x] = -1
    for b in range(nb):
        table[(cells[b, 0] * dims[1] + cells[b, 1]) * dims[2] + cells[b, 2]] = b
    fmin = np.zeros(nb)
    fmax = np.zeros(nb)
    for e in range(centers.shape[0]):
        x0, x1 = _cell_range(slo[e, 0], shi[e, 0], origin, step, dims, 0)
        y0, y1 = _cell_range(slo[e, 1], shi[e, 1], origin, step, dims, 1)
        z0, z1 = _cell_range(slo[e, 2], shi[e, 2], origin, step, dims, 2)
        rad = radii[e]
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
                    s = np.sqrt(near2) / rad
                    khi = w * _value(s) if s < 1.0 else 0.0
                    s = np.sqrt(far2) / rad
                    klo = w * _value(s) if s < 1.0 else 0.0
                    fmin[a] += min(khi, klo)
                    fmax[a] += max(khi, klo)
    return fmin, fmax
