"""A pack on the polygonizer's blocks: lattices filled per (block, element) pair.

The polygonizer samples ``n^3`` lattices ``origins[b] + step * (i, j, k)``.
For a pack:

1. the (block, element) pairs come by grid arithmetic against the elements'
   support boxes (with a margin; :meth:`.elements.Elements.block_pairs`),
   sorted by block then element;
2. each pair fills its block's whole lattice in one vectorized pass
   (:meth:`.elements.Elements.block_terms`, separable per-axis terms where
   the kind allows), in chunks that stay in cache;
3. per (block, leaf): the elements' terms summed, or for a distance surface
   the smallest ``s^2``, turned into ``w k(s)``;
4. per block: the leaves' fields summed (or their maximum).

Every sum runs strictly in ascending element (leaf) order, one rank at a
time (:func:`reduce_rank_major`), never pairwise: a lattice point shared by two
blocks gets bitwise the same value in both, since elements paired with
only one of them add exactly 0 there (no cracks at block seams).
"""

import numpy as np

from ..field.spatial import lattice_coords
from .elements import runs

#: Lattice values (pairs x n^3) computed at once: small enough to stay in cache.
CHUNK_VALUES = 262_144


def rank_major(group):
    """Traversal of rows grouped by ``group`` (sorted) one rank at a time.

    Returns ``(starts, order, run, bounds)``: ``starts`` the first row of each
    group, ``order`` the rows sorted by (rank within the group, group), so
    rows ``order[bounds[r]:bounds[r + 1]]`` are the r-th row of every group
    that has one and rank 0 lists every group once, in order; ``run`` the
    group of each row of ``order``.
    """
    starts, grp = runs(group)
    rank = np.arange(len(group)) - starts[grp]
    order = np.lexsort((grp, rank))
    rk = rank[order]
    bounds = np.searchsorted(rk, np.arange(int(rk[-1]) + 2)) if len(rk) else np.zeros(1, np.int64)
    return starts, order, grp[order], bounds


def reduce_rank_major(v, run, bounds, op):
    """Per group, ``op`` over its rows of ``v`` (in rank-major order) strictly in row order.

    ``numpy.add.reduceat`` sums pairwise, whose grouping depends on how
    many rows a group has; here the r-th row of every group is combined at
    once, so a group's result does not depend on the other groups.
    """
    acc = v[:bounds[1]]
    for r0, r1 in zip(bounds[1:-1], bounds[2:]):
        rows = run[r0:r1]
        acc[rows] = op(acc[rows], v[r0:r1])
    return acc


def sequential_sums(v, group):
    """Row sums of ``v`` (P, ...) per ``group`` (sorted), each added strictly in row order;
    returns ``(sums, starts)``."""
    starts, order, run, bounds = rank_major(group)
    if len(starts) == len(v):
        return v, starts
    return reduce_rank_major(v[order], run, bounds, np.add), starts


def prefix_plan(group):
    """Rank-major traversal of rows grouped by ``group`` (sorted), groups by descending size.

    Returns ``(order, bounds, groups)``: ``groups`` the group ids, largest
    first (ties in id order); rows ``order[bounds[r]:bounds[r + 1]]`` are the
    r-th row of the first ``bounds[r + 1] - bounds[r]`` groups of ``groups``
    (those with more than r rows). So a reduction over the rows is a
    running one over a prefix of columns per rank: no scatter.
    """
    starts, _ = runs(group)
    count = np.diff(np.r_[starts, len(group)])
    groups = np.argsort(-count, kind="stable")
    cs = count[groups]
    sizes = np.searchsorted(-cs, -np.arange(int(cs[0])), side="left")  # groups with more than r rows
    bounds = np.r_[0, np.cumsum(sizes)]
    order = np.concatenate([starts[groups[:m]] + r for r, m in enumerate(sizes)])
    return order, bounds, groups


def reduce_prefix(v, bounds, op):
    """Per column group, ``op`` over its ranks strictly in rank order: ``v`` (..., rows in
    :func:`prefix_plan` order) -> (..., groups). Sums never regroup (no pairwise
    summation), so a group's result does not depend on the other groups."""
    acc = v[..., :bounds[1]]
    for r0, r1 in zip(bounds[1:-1], bounds[2:]):
        m = r1 - r0
        op(acc[..., :m], v[..., r0:r1], out=acc[..., :m])
    return acc


def block_values(pack, origins, step, n, dtype=np.float32, blend="sum"):
    """The pack's blended field on ``n^3`` lattices, ``(B, n, n, n)`` of ``dtype``.

    Kinds that offer ``block_terms_t`` compute with the pairs innermost
    (``(n, n, n, P)``: per-axis terms broadcast over long contiguous rows,
    per-pair parameters as rows); the others with the pairs outermost.
    """
    el = pack.elements
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    nb = len(origins)
    out = np.zeros((nb, n, n, n), dtype=dtype)
    if nb == 0:
        return out
    axes = lattice_coords(origins, step, n)  # (B, 3, n)
    bi, ei = el.block_pairs(axes[:, :, 0], axes[:, :, -1])
    pack.block_cache = (origins.copy(), float(step), int(n), bi, ei)
    if len(bi) == 0:
        return out
    compiled = getattr(el, "compiled_fill", None)
    if compiled is not None and compiled(out, axes, bi, ei, blend, dtype):
        return out  # the compiled loops: the same samples, bitwise
    n_leaves = np.int64(el.n_leaves)
    li = el.leaf[ei]
    inner = getattr(el, "block_terms_t", None)
    # chunks end between blocks, so no block's reduction is split
    first = np.flatnonzero(np.r_[True, bi[1:] != bi[:-1]])
    limit = max(1, (4 if inner is not None else 1) * CHUNK_VALUES // n ** 3)
    cuts = first[np.r_[True, np.diff(first // limit) > 0]].tolist() + [len(bi)]
    # Every leaf one element (capsules, bones, lone balls): each pair is its leaf's field,
    # reduced per block directly; so is a sum of sums (balls, convolution surfaces).
    per_block = el.n_leaves == el.n_elements or (el.combine == "sum" and blend == "sum")
    op = np.add if blend == "sum" else np.maximum
    flat = out.reshape(nb, -1)
    for a, z in zip(cuts[:-1], cuts[1:]):
        b, e, lf = bi[a:z], ei[a:z], li[a:z]
        if inner is None:
            _chunk_outer(el, axes, b, e, lf, out, per_block, op, blend, dtype, n_leaves)
            continue
        if per_block:
            order, bounds, groups = prefix_plan(b)
            v = inner(axes[b[order]], e[order], dtype).reshape(n ** 3, -1)
            if el.combine == "min":
                v = el.block_finish(v, lf[order], dtype)
            v = reduce_prefix(v, bounds, op)
            gb = b[runs(b)[0]][groups]
            if blend == "max":  # a leaf missing the block reads 0
                missed = _group_sizes(b)[groups] < el.n_leaves
                v[:, missed] = np.maximum(v[:, missed], 0)
            flat[gb] = v.T
            continue
        # first per (block, leaf): the sum of its elements' terms or the smallest s^2
        key = b * n_leaves + lf
        order, bounds, groups = prefix_plan(key)
        v = inner(axes[b[order]], e[order], dtype).reshape(n ** 3, -1)
        v = reduce_prefix(v, bounds, np.minimum if el.combine == "min" else np.add)
        starts, _ = runs(key)
        gkey = key[starts][groups]  # the (block, leaf) of each column
        if el.combine == "min":
            v = el.block_finish(v, lf[starts][groups], dtype)
        # then per block over its leaves (ascending): the sum, or the maximum
        by = np.argsort(gkey, kind="stable")  # columns back in (block, leaf) order
        gb = gkey[by] // n_leaves
        order2, bounds2, groups2 = prefix_plan(gb)
        m = reduce_prefix(v[:, by[order2]], bounds2, op)
        blocks_ = gb[runs(gb)[0]][groups2]
        if blend == "max":
            missed = _group_sizes(gb)[groups2] < el.n_leaves
            m[:, missed] = np.maximum(m[:, missed], 0)
        flat[blocks_] = m.T
    return out


def _group_sizes(group):
    starts, _ = runs(group)
    return np.diff(np.r_[starts, len(group)])


def _chunk_outer(el, axes, b, e, lf, out, per_block, op, blend, dtype, n_leaves):
    """One chunk with the pairs outermost (``(P, n, n, n)``), for kinds without ``block_terms_t``."""
    if per_block:
        # Pairs in rank-major order by block: the terms come out so, each rank one slice.
        starts, order, run, bounds = rank_major(b)
        v = el.block_terms(axes[b[order]], e[order], dtype)
        if el.combine == "min":
            v = el.block_finish(v, lf[order], dtype)
        v = reduce_rank_major(v, run, bounds, op)
        gb = b[starts]
        if blend == "max":  # a leaf missing the block reads 0
            missed = np.diff(np.r_[starts, len(b)]) < el.n_leaves
            v[missed] = np.maximum(v[missed], 0)
        out[gb] = v
        return
    # first per (block, leaf): the sum of its elements' terms or the smallest s^2
    starts, order, run, bounds = rank_major(b * n_leaves + lf)
    v = el.block_terms(axes[b[order]], e[order], dtype)
    v = reduce_rank_major(v, run, bounds, np.minimum if el.combine == "min" else np.add)
    if el.combine == "min":
        v = el.block_finish(v, lf[starts], dtype)
    gb = b[starts]
    # then per block over its leaves (ascending): the sum, or the maximum
    bstarts, border, brun, bbounds = rank_major(gb)
    m = reduce_rank_major(v[border], brun, bbounds, op)
    if blend == "max":
        missed = np.diff(np.r_[bstarts, len(gb)]) < el.n_leaves
        m[missed] = np.maximum(m[missed], 0)
    out[gb[bstarts]] = m


def cached_pairs(pack, origins, step, n):
    """The (block, element) pairs of the last :func:`block_values` call on these blocks, or None."""
    cache = pack.block_cache
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    if (cache is None or cache[1] != float(step) or cache[2] != int(n)
            or cache[0].shape != origins.shape or not np.array_equal(cache[0], origins)):
        return None
    return cache[3], cache[4]


def point_pairs(pack, point_block, origins, step, n):
    """(point, element) pairs from the cached block pairs: each point with its block's elements.

    Sorted by point then element, like a spatial query's; a superset of the
    pairs whose support holds the point (the others add nothing). None when
    the last :func:`block_values` call was not on these blocks.
    """
    pairs = cached_pairs(pack, origins, step, n)
    if pairs is None:
        return None
    bi, ei = pairs
    nb = len(np.asarray(origins).reshape(-1, 3))
    count = np.bincount(bi, minlength=nb)
    start = np.cumsum(count) - count
    pb = np.asarray(point_block, dtype=np.int64)
    k = count[pb]
    pi = np.repeat(np.arange(len(pb)), k)
    pos = np.arange(len(pi)) - np.repeat(np.cumsum(k) - k, k) + np.repeat(start[pb], k)
    return pi, ei[pos]


def block_plan(pack, point_block, origins, step, n):
    """Rank-major traversal of the cached (block, element) pairs for points in blocks.

    ``None`` when the last block fill was not on these blocks. Otherwise
    ``(order, steps)``: the points are grouped by block and the blocks
    sorted by descending element count, so the r-th element of every block
    applies to one prefix ``[:k]`` of ``points[order]``; ``steps`` lists
    ``(k, elements, lens)`` per rank, ``elements`` (m,) the r-th element of
    each of the ``m`` blocks that have one (ascending element order per
    block) and ``lens`` (m,) their point counts. Element parameters then come
    by ``np.repeat`` of per-block rows, not by per-pair gathers.
    """
    pairs = cached_pairs(pack, origins, step, n)
    if pairs is None:
        return None
    bi, ei = pairs
    nb = len(np.asarray(origins).reshape(-1, 3))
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
        m = int(np.searchsorted(-cb, -r, side="left"))  # blocks with more than r elements
        steps.append((int(cum[m - 1]), ei[start[bo[:m]] + r], lens[:m]))
    return order, steps
