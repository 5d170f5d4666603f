"""A pack: leaves of one kind evaluated together at arbitrary points.

Pipeline of every evaluation (values, gradients, attributes, intervals):

1. one spatial query gives the (point, element) pairs whose support box
   holds the point, sorted by point then element (:class:`.elements.PairIndex`);
2. one vectorized pass over the pairs (:meth:`.elements.Elements.pair_terms`);
3. per (point, leaf): the sum of the terms, or for a distance surface the
   element of smallest normalized distance ``s`` (ties: the first), whose
   ``w k(s)`` is the leaf's field (:func:`leaf_reduce`);
4. per point, the blend: the sum over leaves, or the maximum (ties: the
   first leaf, as ``numpy.argmax`` over the unpacked children).

Pairs are processed in chunks cut between points, so memory stays bounded
whatever the number of points, and no (point, leaf) group is split.
"""

import numpy as np

from . import blocks
from .elements import PairIndex, first_minima, runs

#: (point, element) pairs evaluated at once.
PAIR_CHUNK = 131072


class Pack:
    """Leaves of one kind (their :class:`.elements.Elements` joined), evaluated together.

    Parameters
    ----------
    elements : Elements
        The joined element set (leaf ``i`` of it is ``leaves[i]``).
    leaves : sequence of Node, optional
        The leaf nodes, for their bounds.
    """

    def __init__(self, elements, leaves=()):
        self.elements = elements
        self.leaves = list(leaves)
        self.index = PairIndex(elements)
        self.block_cache = None

    @property
    def n_leaves(self):
        return self.elements.n_leaves

    # -- pairs -----------------------------------------------------------------
    def pairs(self, p):
        return self.index.query(p)

    def _chunks(self, pi):
        """Slices of the pair list, cut between points, of about PAIR_CHUNK pairs."""
        n = len(pi)
        if n <= PAIR_CHUNK:
            return [slice(0, n)] if n else []
        cuts = np.searchsorted(pi, pi[np.arange(PAIR_CHUNK, n, PAIR_CHUNK)], side="left")
        cuts = np.unique(np.r_[0, cuts, n])
        return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]

    # -- per (point, leaf) ---------------------------------------------------------
    def leaf_fields(self, p, gradient=True, pairs=None):
        """Sparse per-(point, leaf) fields ``(pi, li, v, g)``, sorted by point then leaf.

        ``g`` is None without ``gradient``. Leaves whose support misses a
        point have no entry there (their field is 0). ``pairs``: (point,
        element) pairs to use instead of the spatial query (any superset of
        it sorted the same way gives the same fields).
        """
        pi, ei = self.pairs(p) if pairs is None else pairs
        out = [leaf_reduce(self.elements, p, pi[s], ei[s], gradient) for s in self._chunks(pi)]
        if not out:
            z = np.zeros(0, np.int64)
            return z, z, np.zeros(0), (np.zeros((0, 3)) if gradient else None)
        cat = [np.concatenate([o[k] for o in out]) for k in range(3)]
        return cat[0], cat[1], cat[2], (np.concatenate([o[3] for o in out]) if gradient else None)

    # -- blended -------------------------------------------------------------------------
    def evaluate(self, p, blend="sum", gradient=True, pairs=None):
        """Blended ``(values (N,), gradients (N, 3) or None)`` of the pack's leaves."""
        n = len(p)
        el = self.elements
        if blend == "sum":
            fast = getattr(el, "sum_evaluate", None)
            if fast is not None:
                return fast(p, self.pairs(p) if pairs is None else pairs, gradient)
            v = np.zeros(n)
            g = np.zeros((n, 3)) if gradient else None
            pi, ei = self.pairs(p) if pairs is None else pairs
            for s in self._chunks(pi):
                a, e = pi[s], ei[s]
                if el.combine == "sum":
                    t, dt = el.pair_terms(p[a], e, gradient)
                    rows = a
                else:
                    rows, _, t, dt = leaf_reduce(el, p, a, e, gradient)
                v += np.bincount(rows, t, minlength=n)
                if gradient:
                    for ax in range(3):
                        g[:, ax] += np.bincount(rows, dt[:, ax], minlength=n)
            return v, g
        v, g, _ = self.max_fields(p, gradient, pairs)
        return v, g

    def max_fields(self, p, gradient=True, pairs=None):
        """``max`` over the leaves: ``(v, g, winner)``, ``winner`` the leaf (-1: a leaf reading 0)."""
        n = len(p)
        pi, li, f, fg = self.leaf_fields(p, gradient, pairs)
        v = np.zeros(n)
        g = np.zeros((n, 3)) if gradient else None
        winner = np.full(n, -1, dtype=np.int64)
        if len(pi) == 0:
            return v, g, winner
        order = np.lexsort((li, -f, pi))  # per point: largest first, ties to the first leaf
        top = order[np.r_[True, pi[order][1:] != pi[order][:-1]]]
        rows = pi[top]
        count = np.bincount(pi, minlength=n)[rows]
        # A leaf that misses the point reads 0 there (and has no gradient).
        take = (f[top] > 0) | (count == self.n_leaves)
        rows, top = rows[take], top[take]
        v[rows] = f[top]
        winner[rows] = li[top]
        if gradient:
            g[rows] = fg[top]
        return v, g, winner

    # -- attributes -----------------------------------------------------------------------
    def accumulate_attributes(self, p, acc, unit_ids, index=None, pairs=None):
        """Add each attribute unit's share at ``p`` into ``acc`` (ids ``unit_ids`` per unit)."""
        el = self.elements
        index = None if index is None else np.asarray(index)

        def rows_of(r):
            return r if index is None else index[r]

        rest = acc.rest is not None  # rest coordinates asked for
        if el.attribute_unit == "element":
            pi, ei = self.pairs(p) if pairs is None else pairs
            for s in self._chunks(pi):
                a, e = pi[s], ei[s]
                t = el.pair_terms(p[a], e, gradient=False)[0]
                hit = t > 0
                a, e, t = a[hit], e[hit], t[hit]
                extra = {"rest": el.rest_coordinates(p[a], e)} if rest else {}
                acc.add(rows_of(a), t, el.colors[e], el.materials[e], unit_ids[e], **extra)
            return
        if pairs is None:
            pairs = self.pairs(p)
        terms = None
        if rest and el.combine == "min" and hasattr(el, "leaf_rest"):
            # The pairs within their element's kernel, and their s (the rest coordinates'
            # weights): the others add nothing to the fields or the rest coordinates.
            kept = [self._near_pairs(p, pairs[0][c], pairs[1][c]) for c in self._chunks(pairs[0])]
            if kept:
                pairs = tuple(np.concatenate([k[j] for k in kept]) for j in range(2))
                terms = np.concatenate([k[2] for k in kept])
        pi, li, f, _ = self.leaf_fields(p, gradient=False, pairs=pairs)
        hit = f > 0
        pi, li, f = pi[hit], li[hit], f[hit]
        extra = {"rest": self.leaf_rest_coordinates(p, pi, li, pairs, terms)} if rest else {}
        acc.add(rows_of(pi), f, el.colors[li], el.materials[li], unit_ids[li], **extra)

    def _near_pairs(self, p, a, e):
        s = self.elements.pair_terms(p[a], e, gradient=False)[0]
        near = s < self.elements.kernel.support
        return a[near], e[near], s[near]

    def leaf_rest_coordinates(self, p, pi, li, pairs, terms=None):
        """Rest coordinates (K, 3) at points ``p[pi]`` of leaves ``li`` (entries sorted by point,
        then leaf; ``pairs`` those of :meth:`leaf_fields`, ``terms`` their ``s`` if known): each leaf's own
        (:meth:`..field.node.Primitive.rest_coordinates` of the point in its frame), in one
        pass where the kind can (``leaf_rest``), else leaf by leaf."""
        out = np.empty((len(pi), 3))
        if len(pi) == 0:
            return out
        joint = getattr(self.elements, "leaf_rest", None)
        res = joint(self.leaves, p, pairs[0], pairs[1], pi * np.int64(self.n_leaves) + li, terms) \
            if joint is not None else None
        if res is None:
            todo = np.arange(len(pi))
        else:
            out, lost = res
            todo = np.flatnonzero(lost)
        order = todo[np.argsort(li[todo], kind="stable")]
        starts, _ = runs(li[order])
        for a, b in zip(starts, np.r_[starts[1:], len(order)]):
            rows = order[a:b]
            leaf = self.leaves[li[rows[0]]]
            out[rows] = leaf.rest_coordinates(leaf.to_local(p[pi[rows]]))
        return out

    def unit_ids(self, leaf_first):
        """Accumulator id of each attribute unit from the first id of each leaf."""
        el = self.elements
        leaf_first = np.asarray(leaf_first, dtype=np.int64)
        if el.attribute_unit != "element":
            return leaf_first
        start = np.searchsorted(el.leaf, np.arange(el.n_leaves))
        return leaf_first[el.leaf] + np.arange(el.n_elements) - start[el.leaf]

    # -- the polygonizer's blocks (:mod:`.blocks`) ----------------------------------------
    def block_values(self, origins, step, n, dtype=np.float32, blend="sum"):
        fast = getattr(self.elements, "sum_block_values", None)
        if blend == "sum" and fast is not None:
            return fast(self, origins, step, n, dtype)
        return blocks.block_values(self, origins, step, n, dtype, blend)

    def evaluate_in_blocks(self, p, point_block, origins, step, n, dtype=np.float64, values=True,
                           blend="sum"):
        """The blended field at points known to lie in the last sampled blocks (no spatial query).

        ``(values or None, gradients)`` for a sum; ``(values, gradients,
        winner)`` for a max (:meth:`max_fields`).
        """
        el = self.elements
        fast = getattr(el, "evaluate_in_blocks", None)
        res = fast(self, p, point_block, origins, step, n, dtype, values, blend) if fast is not None else None
        if res is not None:
            return res[:2] if blend == "sum" else res
        if blend == "sum":
            fast = getattr(el, "sum_evaluate_in_blocks", None)
            if fast is not None:
                return fast(self, p, point_block, origins, step, n, dtype, values)
        pairs = blocks.point_pairs(self, point_block, origins, step, n)
        if blend == "sum":
            v, g = self.evaluate(p, "sum", True, pairs)
            return (v if values else None), g
        return self.max_fields(p, True, pairs)

    def accumulate_attributes_in_blocks(self, p, acc, unit_ids, point_block, origins, step, n):
        fast = getattr(self.elements, "accumulate_in_blocks", None)
        if fast is not None:
            return fast(self, p, acc, unit_ids, point_block, origins, step, n)
        pairs = blocks.point_pairs(self, point_block, origins, step, n)
        self.accumulate_attributes(p, acc, unit_ids, pairs=pairs)

    # -- culling -----------------------------------------------------------------------------
    def interval(self, lo, hi, blend="sum"):
        """Conservative ``(fmin, fmax)`` of the blended field over boxes."""
        nb = len(lo)
        el = self.elements
        fast = getattr(el, "sum_interval", None)
        if blend == "sum" and fast is not None:
            return fast(lo, hi)
        bi, li, a, b = el.leaf_intervals(lo, hi, self)
        if blend == "sum":
            return np.bincount(bi, a, minlength=nb), np.bincount(bi, b, minlength=nb)
        # max: leaves that miss a box are exactly 0 on it
        fmin, fmax = np.full(nb, -np.inf), np.full(nb, -np.inf)
        np.maximum.at(fmin, bi, a)
        np.maximum.at(fmax, bi, b)
        count = np.bincount(bi, minlength=nb)
        missed = count < self.n_leaves
        fmin[missed] = np.maximum(fmin[missed], 0.0)
        fmax[missed] = np.maximum(fmax[missed], 0.0)
        return fmin, fmax

    def support(self):
        from ..field.bounds import Box

        lo, hi = self.elements.support_boxes()
        return Box(lo.min(axis=0), hi.max(axis=0))


def leaf_reduce(el, p, a, e, gradient):
    """Per-(point, leaf) fields of pairs ``(a, e)`` sorted by point then element.

    Returns ``(pi, li, v, g)`` with one row per (point, leaf) group.
    """
    li = el.leaf[e]
    key = a * np.int64(el.n_leaves) + li
    starts, run = runs(key)
    if el.combine == "sum":
        t, dt = el.pair_terms(p[a], e, gradient)
        v = np.bincount(run, t)
        g = None
        if gradient:
            g = np.stack([np.bincount(run, dt[:, ax], minlength=len(starts)) for ax in range(3)], axis=1)
        return a[starts], li[starts], v, g
    # The nearest element of each (point, leaf) first; the gradient only for those
    # within the kernel's support (the others read exactly 0).
    t = el.pair_terms(p[a], e, False)[0]
    best = first_minima(t, starts, run)
    best = best[t[best] < el.kernel.support]
    ds = el.pair_terms(p[a[best]], e[best], True)[1] if gradient else None
    v, g = el.leaf_value(t[best], li[best], ds)
    return a[best], li[best], v, g
