"""Conservative bounds of skeletal fields: Lipschitz constants, level-set boxes, nearest elements.

Pure functions of a skeletal leaf's arrays (per-element radii, support boxes, lengths or
areas), so each bound can be checked on its own against sampled fields
(``tests/nodes/test_skeletal_bounds.py``). :class:`.skeletons.SkeletalPrimitive` calls them.

The distance surface ``F = w k(d / R)`` and the convolution surface
``F = w / (R^dim C) sum_e int_e lambda k(|p - u| / R) du`` are those of Bloomenthal &
Shoemake [1]_; the interval refinement is the subdivision of Snyder [2]_.

References
----------
.. [1] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer Graphics
       (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
.. [2] J. M. Snyder, "Interval Analysis for Computer Graphics," Computer Graphics
       (Proc. SIGGRAPH '92), vol. 26, no. 2, pp. 121-130, 1992.
"""

import numpy as np

from ..field.bounds import Box
from ..field.spatial import box_pairs, candidate_pairs
from .convolution import decay_table, table_inverse

#: Points, and (point, element) pairs, handled at a time: memory stays bounded.
POINT_CHUNK = 65536
PAIR_CHUNK = 131072


def distance_lipschitz(weight, kernel, rmin, rmax, radius_slope):
    """Upper bound of ``|grad F|`` of a distance surface ``w k(d / R)``.

    ``|grad (d / R)| <= 1 / R + d |grad R| / R^2`` with ``d <= S R_max`` inside the kernel's
    support ``S``; times ``|w| max|k'|``. ``radius_slope`` (E,) bounds ``|grad R|`` per
    element (0 for a uniform radius).
    """
    per = 1.0 / rmin + kernel.support * rmax * radius_slope / rmin ** 2
    return abs(weight) * kernel.max_slope * float(per.max())


def convolution_lipschitz(weight, kernel, width, density_max, measure, ball_measure, norm, slo, shi):
    """Upper bound of ``|grad F|`` of a convolution surface.

    ``|w| lambda_max max|k'| / R`` times the most skeleton length (area) within the support
    of one point, over the normalization ``norm``. The elements whose support holds a point
    all overlap one of them, each adding at most ``ball_measure`` (a chord of the support
    ball), so the length is bounded by the largest sum of ``min(measure, ball_measure)``
    over the elements overlapping one element's support box (``slo``, ``shi``).
    """
    capped = np.minimum(measure, ball_measure)
    a, b = box_pairs(slo, shi, slo, shi)
    near = float(np.bincount(a, capped[b], minlength=len(measure)).max())
    total = min(float(measure.sum()), near)
    return abs(weight) * density_max * kernel.max_slope / width * total / norm


def distance_growth(weight, kernel, rmax, level):
    """Per-element growth (E,) of the skeleton boxes that holds ``{w k(d / R) > level}``:
    ``R_max k^-1(level / w)``; ``None`` when the field never exceeds ``level``."""
    y = level / weight
    if y >= kernel.peak:
        return None
    return rmax * kernel.inverse(y)


def convolution_growth(weight, kernel, profile, width, density_max, dim, measure, norm, level):
    """Growth (E,) of the skeleton boxes that holds ``{F > level}`` of a convolution surface.

    ``F <= w lambda min(n_e P(D / R), |S| k(D / R) / (R^dim C))`` at distance ``D`` from
    every element (``P`` the profile's decay, ``|S|`` the total skeleton measure), both
    decreasing in ``D``: the smaller of their inverses at ``level``. ``None`` when the
    field never exceeds ``level``.
    """
    n_e = len(measure)
    y2 = level * norm / (weight * density_max * measure.sum())
    if y2 >= kernel.peak:
        return None
    s1 = table_inverse(decay_table(profile, dim), level / (weight * density_max * n_e))
    s2 = kernel.inverse(y2)
    return np.full(n_e, width * min(s1, s2))


def refine_box(interval, box, level, rounds=2, start=8, max_cells=50000):
    """Shrink ``box`` to the cells whose conservative interval can exceed ``level``.

    Cells of a ``start^3`` grid over ``box``, split in octants ``rounds`` times, are kept when
    ``interval(lo, hi)[1] > level``; every point with ``F > level`` lies in a kept cell, so
    the kept cells' box is still conservative (and far tighter than an a-priori bound that
    must let every element add up at one point).
    """
    if box.is_empty:
        return box
    ticks = [np.linspace(box.lo[a], box.hi[a], start + 1) for a in range(3)]
    g = np.stack(np.meshgrid(np.arange(start), np.arange(start), np.arange(start), indexing="ij"),
                 -1).reshape(-1, 3)
    lo = np.stack([ticks[a][g[:, a]] for a in range(3)], axis=1)
    hi = np.stack([ticks[a][g[:, a] + 1] for a in range(3)], axis=1)
    octants = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.float64)
    for r in range(rounds + 1):
        keep = interval(lo, hi)[1] > level
        lo, hi = lo[keep], hi[keep]
        if len(lo) == 0:
            return Box.empty()
        if r == rounds or 8 * len(lo) > max_cells:
            break
        half = 0.5 * (hi - lo)
        lo = (lo[:, None, :] + octants[None] * half[:, None, :]).reshape(-1, 3)
        hi = lo + np.repeat(half, 8, axis=0)
    return Box(lo.min(axis=0), hi.max(axis=0))


def nearest_elements(points, slo, shi, normalized_distance):
    """Index (K,) of the element of smallest normalized distance ``d / R`` to each point.

    ``normalized_distance(p, e)`` gives ``d / R`` for (point, element) pairs. Pairs come
    from the support boxes ``slo``, ``shi`` (E, 3) first; points outside every box (rare: a
    vertex a leaf reaches lies in one of its boxes) are compared with every element.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full(len(p), -1, dtype=np.int64)
    best = np.full(len(p), np.inf)
    for s0 in range(0, len(p), POINT_CHUNK):
        pi, ei = candidate_pairs(p[s0:s0 + POINT_CHUNK], slo, shi)
        _keep_nearest(p, pi + s0, ei, normalized_distance, out, best)
    lost = np.flatnonzero(out < 0)
    n_e = len(slo)
    step = max(1, PAIR_CHUNK // n_e)
    for s0 in range(0, len(lost), step):
        rows = lost[s0:s0 + step]
        _keep_nearest(p, np.repeat(rows, n_e), np.tile(np.arange(n_e), len(rows)), normalized_distance,
                      out, best)
    return out


def _keep_nearest(p, rows, elems, normalized_distance, out, best):
    for c0 in range(0, len(rows), PAIR_CHUNK):
        a, e = rows[c0:c0 + PAIR_CHUNK], elems[c0:c0 + PAIR_CHUNK]
        s = normalized_distance(p[a], e)
        order = np.argsort(-s, kind="stable")  # smallest last: it wins the fancy assignment
        a, e, s = a[order], e[order], s[order]
        better = s < best[a]
        a, e, s = a[better], e[better], s[better]
        best[a] = s
        out[a] = e
