"""The compiled block paths of point blobs with the Wyvills' kernel (:mod:`..jit.wyvill`).

:class:`.points.PointElements` hands spheres with the
:class:`~..field.kernels.WyvillKernel` (the add-on's default kernel) to
these functions on the polygonizer's block paths: the lattice samples of a
block fill and the vertex gradients (normals) from its (block, ball) pairs.
The block fill returns None when the compiled kernels are not there (or
the blocks are not a lattice), and the caller takes its NumPy path, which
gives the same samples bitwise; the gradients have a NumPy twin here
(``tests/jit/test_wyvill.py`` compares both).
"""

from functools import partial

import numpy as np

from .. import jit
from ..field.spatial import lattice_coords, lattice_grid
from ..jit import threads
from .blocks import cached_pairs

#: Fewest vertices whose normals or attributes are split between threads.
VERTEX_SPLIT = 8_192


def _by_vertex_runs(kernel, per_vertex, rest):
    """``kernel(*per_vertex, *rest)`` on runs of the vertices, one thread each; each of its results
    concatenated (vertices are independent, so the arrays are the one call's)."""
    parts = threads.even_cuts(len(per_vertex[0]), minimum=VERTEX_SPLIT)
    out = threads.run([partial(kernel, *(x[a:b] for x in per_vertex), *rest)
                       for a, b in zip(parts[:-1], parts[1:])])
    return out[0] if len(out) == 1 else tuple(np.concatenate(r) for r in zip(*out))


def takes(el, dtype=np.float32):
    """Whether ``el`` (PointElements) is for these paths: spheres, the Wyvill kernel, float32 samples."""
    return el.kernel.name == "wyvill" and el.inv_linear is None and dtype == np.float32


def block_values(el, pack, origins, step, n):
    """:meth:`.points.PointElements.sum_block_values` (float32) from compiled loops, or None.

    Sets ``pack.block_cache`` to the (block, ball) pairs, as the NumPy path does.
    """
    fast = jit.kernels()
    if fast is None:
        return None
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    nb = len(origins)
    axes = lattice_coords(origins, step, n)  # (B, 3, n)
    blo, bhi = axes[:, :, 0], axes[:, :, -1]
    slo, shi = el.support_boxes()
    grid = lattice_grid(blo, bhi) if np.all(np.isfinite([slo, shi])) else None
    if grid is None:
        return None
    # the pairs of PointElements.block_pairs, in the same order, from compiled loops
    pad = 1e-3 * (shi - slo)
    centers = np.ascontiguousarray(el.centers, dtype=np.float64)
    reach2 = (1.002 * el.radii * el.kernel.support) ** 2
    start, ei = el._compiled_block_pairs(fast, grid, blo, bhi, slo - pad, shi + pad, reach2)
    bi = np.repeat(np.arange(nb), np.diff(start))
    pack.block_cache = (origins.copy(), float(step), int(n), bi, ei)
    out = np.zeros((nb, n, n, n), dtype=np.float32)
    if len(ei):
        rest = (ei, centers, (1.0 / el.radii ** 2).astype(np.float32), el.weights.astype(np.float32))
        parts = threads.cuts(np.diff(start))  # blocks are independent: runs of them, one thread each
        threads.run([partial(fast.wyvill.block_values, out[a:b], axes[a:b], start[a:b + 1], *rest)
                     for a, b in zip(parts[:-1], parts[1:])])
    return out


def _block_lists(pack, origins, step, n):
    """The last fill's per-block ball lists ``(start, balls)`` on these blocks, or None."""
    pairs = cached_pairs(pack, origins, step, n)
    if pairs is None:
        return None
    bi, ei = pairs
    return np.searchsorted(bi, np.arange(len(np.reshape(origins, (-1, 3))) + 1)), ei


def _ball_arrays(el):
    """Centers, radii and weights as the compiled loops take them (float64, contiguous)."""
    return tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (el.centers, el.radii, el.weights))


def evaluate_in_blocks(el, pack, points, point_block, origins, step, n, values):
    """``(values or None, gradients)`` of the sum at points in the last filled blocks, float64,
    from that fill's (block, ball) pairs (None when the last fill was not on these blocks).

    Each point sums the balls of its block in ascending order (a superset of
    those whose support holds it: the others add nothing), ``r^2`` from
    column products ``(q_x^2 + q_y^2) + q_z^2``: compiled loops, or the same
    operations in NumPy (:func:`_numpy_evaluate`), bitwise equal. The
    pointwise :meth:`.points.PointElements.sum_evaluate` gives the same to
    rounding (its ``einsum`` may sum ``r^2`` in another order).
    """
    lists = _block_lists(pack, origins, step, n)
    if lists is None:
        return None
    start, ei = lists
    p = np.ascontiguousarray(points, dtype=np.float64)
    pb = np.ascontiguousarray(point_block, dtype=np.int64)
    fast = jit.kernels()
    if fast is None:
        f, g = _numpy_evaluate(el, p, pb, start, ei, values)
    else:
        f, g = _by_vertex_runs(fast.wyvill.evaluate, (p, pb), (start, ei, *_ball_arrays(el), bool(values)))
    return (f if values else None), g


#: (point, ball) pairs per chunk of the NumPy twins (each point with every ball of its block).
PAIR_CHUNK = 1 << 20


def _chunks(point_block, count):
    """Slices of the points holding about :data:`PAIR_CHUNK` (point, ball) pairs each."""
    ends = np.cumsum(count[point_block])
    cuts, a, nv = [], 0, len(point_block)
    while a < nv:
        base = ends[a - 1] if a else 0
        b = max(int(np.searchsorted(ends, base + PAIR_CHUNK, side="right")), a + 1)
        cuts.append(slice(a, b))
        a = b
    return cuts


def _numpy_evaluate(el, p, point_block, start, balls, values):
    """The loops of :func:`..jit.wyvill.evaluate` in NumPy: the same terms summed in the same order."""
    nv = len(p)
    f = np.zeros(nv if values else 0)
    g = np.zeros((nv, 3))
    count = np.diff(start)
    for part in _chunks(point_block, count):
        a, pb = part.start, point_block[part]
        k = count[pb]
        pi = np.repeat(np.arange(len(pb)), k)
        e = balls[np.arange(len(pi)) - np.repeat(np.cumsum(k) - k, k) + np.repeat(start[pb], k)]
        q = [p[part, axis][pi] - el.centers[e, axis] for axis in range(3)]
        r = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
        rad = el.radii[e]
        s = r / rad
        w = el.weights[e]
        m = len(pb)
        if values:
            f[a:a + m] = np.bincount(pi, w * el.kernel.value(s), minlength=m)
        c = w * el.kernel.derivative(s) / (np.where(r > 0, r, 1.0) * rad)
        for axis in range(3):
            g[a:a + m, axis] = np.bincount(pi, q[axis] * c, minlength=m)
    return f, g


def accumulate_in_blocks(el, pack, points, acc, unit_ids, point_block, origins, step, n, max_balls):
    """:meth:`.points.PointElements.accumulate_in_blocks` from the last fill's pairs: the positive
    terms of each point's block's balls (ascending), compiled or in NumPy (:func:`_numpy_attributes`,
    bitwise equal). False (nothing added) when the last fill was not on these blocks or a block
    holds more than ``max_balls`` balls (the caller's pointwise path)."""
    lists = _block_lists(pack, origins, step, n)
    if lists is None:
        return False
    start, ei = lists
    pb = np.ascontiguousarray(point_block, dtype=np.int64)
    if len(pb) and np.diff(start)[pb].max() > max_balls:
        return False
    p = np.ascontiguousarray(points, dtype=np.float64)
    rest = acc.rest is not None
    fast = jit.kernels()
    if fast is None:
        wsum, csum, rsum, best, elem = _numpy_attributes(el, p, pb, start, ei, rest)
    else:
        wsum, csum, rsum, best, elem = _by_vertex_runs(fast.wyvill.attributes, (p, pb), (
            start, ei, *_ball_arrays(el), np.ascontiguousarray(el.colors, dtype=np.float64), rest))
    acc.weight += wsum
    acc.color += csum
    if rest:
        acc.rest += rsum
    hit = np.flatnonzero(elem >= 0)
    acc.dominate(hit, best[hit], np.asarray(unit_ids)[elem[hit]], el.materials[elem[hit]])
    return True


def _numpy_attributes(el, p, point_block, start, balls, rest):
    """The loops of :func:`..jit.wyvill.attributes` in NumPy: the same terms, summed in the same order."""
    nv = len(p)
    wsum, csum = np.zeros(nv), np.zeros((nv, 4))
    rsum = np.zeros((nv if rest else 0, 3))
    best, elem = np.zeros(nv), np.full(nv, -1, dtype=np.int64)
    count = np.diff(start)
    for part in _chunks(point_block, count):
        a, pb = part.start, point_block[part]
        m = len(pb)
        k = count[pb]
        pi = np.repeat(np.arange(m), k)
        e = balls[np.arange(len(pi)) - np.repeat(np.cumsum(k) - k, k) + np.repeat(start[pb], k)]
        q = [p[part, axis][pi] - el.centers[e, axis] for axis in range(3)]
        t = el.weights[e] * el.kernel.value(np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]) / el.radii[e])
        pos = t > 0.0
        pi, e, t, q = pi[pos], e[pos], t[pos], [x[pos] for x in q]
        wsum[a:a + m] = np.bincount(pi, t, minlength=m)
        for c in range(4):
            csum[a:a + m, c] = np.bincount(pi, t * el.colors[e, c], minlength=m)
        if rest:
            for axis in range(3):
                rsum[a:a + m, axis] = np.bincount(pi, t * q[axis], minlength=m)
        if len(pi):  # per point the first largest term (the pairs are sorted by point, then ball)
            starts = np.flatnonzero(np.r_[True, pi[1:] != pi[:-1]])
            run = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(pi)]))
            top = np.flatnonzero(t == np.maximum.reduceat(t, starts)[run])
            top = top[np.r_[True, run[top][1:] != run[top][:-1]]]
            best[a + pi[top]] = t[top]
            elem[a + pi[top]] = e[top]
    return wsum, csum, rsum, best, elem


def intervals(el, lo, hi):
    """:meth:`.points.PointElements.sum_interval` over the polygonizer's blocks from compiled loops
    (the NumPy pairs and terms; the sums to rounding), or None (not compiled, not a lattice)."""
    fast = jit.kernels()
    slo, shi = el.support_boxes()
    grid = lattice_grid(lo, hi) if fast is not None and np.all(np.isfinite([slo, shi])) else None
    if grid is None:
        return None
    return fast.wyvill.intervals(grid[2], grid[3], grid[0], grid[1], lo, hi, slo, shi,
                                 np.ascontiguousarray(el.centers, dtype=np.float64),
                                 np.ascontiguousarray(el.radii, dtype=np.float64),
                                 np.ascontiguousarray(el.weights, dtype=np.float64))
