"""Fast paths of segment packs (distance surfaces, elements in world space).

The kinds' generic evaluation (:mod:`.pack`) gathers each (point, element)
pair's parameters and point; the paths here instead walk the polygonizer's
blocks one element rank at a time (:func:`.blocks.block_plan`): the points
of each block share its elements, so the r-th element of every block
applies to one prefix of the block-sorted points and its parameters come by
``np.repeat`` of per-block rows; columns are contiguous float32 arrays.

For a segment ``[a, a + e]`` of radii ``ra`` to ``ra + dr`` at ``p``, with
``x = p - a``, ``t' = x.e / |e|^2``, ``t = clamp(t', 0, 1)``, ``d = x - t e``
and ``R = ra + t dr``: ``s^2 = |d|^2 / R^2`` and

    grad s^2 = 2 d / R^2 - 2 |d|^2 / R^3 grad R,   grad R = dr e / |e|^2 (0 < t' < 1, else 0).

With Blender's kernel ``w (1 - s^2)^3`` (Blender's metaball capsule, the
add-on's bones and curves by default) the gradient is
``-3 w (1 - s^2)^2 grad s^2``: no square root. For other kernels, or leaves of
several elements (a distance surface takes its nearest element), each
(point, leaf) keeps its smallest ``s`` across the ranks and its gradient is
taken once, by the generic pair evaluation, when the leaf's run of ranks
ends.
"""

import numpy as np

from .elements import row


def segment_table(el, dtype):
    """Per-element columns (12, E): ``a``, ``e / |e|^2``, ``e``, ``ra``, ``dr``, the leaf's weight."""
    u = el.e * el.inv_l2[:, None]
    w = el.weight[el.leaf]
    return np.concatenate([el.a, u, el.e, el.ra[:, None], el.dr[:, None], w[:, None]], axis=1).astype(dtype)


def _geometry(q, par):
    """``(d (3 columns), |d|^2, R, inner)`` of the rank's pairs (columns of ``par``)."""
    x = [q[:, c] - par[:, c] for c in range(3)]
    tr = x[0] * par[:, 3]
    tr += x[1] * par[:, 4]
    tr += x[2] * par[:, 5]
    t = np.maximum(tr, row(tr, 0.0))
    np.minimum(t, row(tr, 1.0), out=t)
    inner = tr == t
    inner &= tr > 0.0
    inner &= tr < 1.0
    d2 = None
    for c in range(3):
        x[c] -= t * par[:, 6 + c]
        sq = x[c] * x[c]
        d2 = sq if d2 is None else d2 + sq
    R = t * par[:, 10]
    R += par[:, 9]
    return x, d2, R, inner


def blender_single_in_blocks(el, q, steps, blend, dtype, values):
    """Field and gradient at block-sorted points ``q``, every leaf a single segment, kernel blender.

    Sum: the terms added in element order. Max: the largest leaf, ties to
    the first (``winner`` its leaf, -1 where a leaf missing the point wins
    at 0).
    """
    nq = len(q)
    table = segment_table(el, dtype)
    g = np.zeros((nq, 3), dtype=dtype)
    v = np.zeros(nq, dtype=dtype) if (values or blend == "max") else None
    winner = np.full(nq, -1, dtype=np.int64) if blend == "max" else None
    count = np.zeros(nq, dtype=np.int64)
    if blend == "max":
        v[:] = -np.inf
    for k, elems, lens in steps:
        count[:k] += 1
        par = np.repeat(table[elems], lens, axis=0)
        d, d2, R, inner = _geometry(q[:k], par)
        inv_r2 = 1.0 / (R * R)
        s2 = d2 * inv_r2
        tk = np.subtract(dtype(1.0), s2, out=s2)
        np.maximum(tk, row(tk, 0.0), out=tk)
        wt2 = par[:, 11] * tk
        wt2 *= tk
        coef = wt2 * inv_r2
        coef *= dtype(-6.0)
        # the radius's slope along the segment, where the nearest point is inside it
        slope = np.where(inner, par[:, 10] * d2 / R, 0.0).astype(dtype)
        gr = [coef * (d[c] - slope * par[:, 3 + c]) for c in range(3)]
        if blend == "sum":
            for c in range(3):
                g[:k, c] += gr[c]
            if values:
                v[:k] += wt2 * tk
            continue
        val = wt2 * tk
        better = val > v[:k]
        v[:k] = np.where(better, val, v[:k])
        winner[:k] = np.where(better, el.leaf[np.repeat(elems, lens)], winner[:k])
        for c in range(3):
            g[:k, c] = np.where(better, gr[c], g[:k, c])
    if blend == "max":
        _floor(v, g, winner, count < el.n_leaves)
    return v, g, winner


def _floor(v, g, winner, missed):
    """Max over leaves: a leaf missing the point reads 0 there, with no gradient."""
    lose = missed & (v <= 0)
    v[lose], g[lose], winner[lose] = 0.0, 0.0, -1


def segment_fields(el, p, e):
    """Leaf fields ``w k(s)`` and gradients of single (point, segment) pairs, column by column
    (float64; Blender's kernel without square roots)."""
    d, d2, R, inner = _geometry(p, segment_table(el, np.float64)[e])
    inv_r2 = 1.0 / (R * R)
    s2 = d2 * inv_r2
    w = el.weight[el.leaf[e]]
    # grad s^2 = 2 (d - |d|^2 / R grad R) / R^2, grad R = dr e / |e|^2 inside the segment
    slope = np.where(inner, el.dr[e] * d2 / R, 0.0)
    u = el.e[e] * el.inv_l2[e][:, None]
    gs2 = np.stack([2.0 * inv_r2 * (d[c] - slope * u[:, c]) for c in range(3)], axis=1)
    if el.kernel.name == "blender":
        tk = np.maximum(1.0 - s2, 0.0)
        return w * tk ** 3, (-3.0 * w * tk * tk)[:, None] * gs2
    s = np.sqrt(s2)
    ds = gs2 / np.where(s > 0, 2.0 * s, 1.0)[:, None]
    return w * el.kernel.value(s), (w * el.kernel.derivative(s))[:, None] * ds


def nearest_in_blocks(el, pack, p, order, steps, blend, dtype, rank_s=None, fields=None):
    """Field and gradient of leaves of several elements each (any kernel) at points in blocks.

    Per point, the smallest ``s`` of the current leaf is kept across the
    ranks (the elements of a leaf are consecutive in a block's list); when
    the leaf changes, or the point's list ends, the leaf's ``w k(s)`` and
    gradient are taken once for its nearest element (float64) and added
    (sum) or compared (max, ties to the first). ``rank_s(q, e)`` gives ``s``
    of pairs (default: segments, column by column), ``fields(p, e)`` a
    pair's field and gradient (default: :func:`segment_fields`).
    """
    nq = len(order)
    q = p.astype(dtype)[order]
    if rank_s is None:
        table = segment_table(el, dtype)

        def rank_s(qk, elems, lens):
            par = np.repeat(table[elems], lens, axis=0)
            d, d2, R, _ = _geometry(qk, par)
            return np.sqrt(d2) / R
    if fields is None:
        def fields(pts, e):
            return segment_fields(el, pts, e)
    best_s = np.full(nq, np.inf, dtype=dtype)
    best_e = np.zeros(nq, dtype=np.int64)
    v = np.zeros(nq) if blend == "sum" else np.full(nq, -np.inf)
    g = np.zeros((nq, 3))
    winner = np.full(nq, -1, dtype=np.int64)
    count = np.zeros(nq, dtype=np.int64)  # leaves seen per point
    reach = el.kernel.support
    pq = p[order]

    def finish(rows):
        rows = rows[best_s[rows] < reach]
        if len(rows) == 0:
            return
        e = best_e[rows]
        fv, fg = fields(pq[rows], e)
        if blend == "sum":
            v[rows] += fv
            g[rows] += fg
            return
        better = fv > v[rows]
        r = rows[better]
        v[r], g[r], winner[r] = fv[better], fg[better], el.leaf[e[better]]

    prev = None
    for k, elems, lens in steps:
        if prev is None:
            count[:k] += 1
        else:
            # points whose block moves on to another leaf: their last leaf is done
            new = el.leaf[elems] != el.leaf[prev[:len(elems)]]
            rows = np.flatnonzero(np.repeat(new, lens))
            finish(rows)
            best_s[rows] = np.inf
            count[rows] += 1
        s = rank_s(q[:k], elems, lens)
        better = s < best_s[:k]
        best_s[:k] = np.where(better, s, best_s[:k])
        best_e[:k] = np.where(better, np.repeat(elems, lens), best_e[:k])
        prev = elems
    finish(np.arange(nq))
    if blend == "max":
        _floor(v, g, winner, count < el.n_leaves)
    return v, g, winner
