"""The bounds of a blob sum after an edit of a few balls, kept when provably unchanged.

A live drag moves one point blob of a hundred; the model's bounds (the
union of the balls' boxes, :meth:`.points.PointElements.sum_bounds`) then
rarely change, yet finding them again from nothing is a few milliseconds of
every step. :func:`kept_sum_bounds` shows, for the balls an edit can reach,
that none of them sets or reaches a side of the last box, and then returns
that box: the same box a fresh :meth:`~.points.PointElements.sum_bounds`
gives, bitwise.

Why that suffices: ball ``i``'s box is ``c_i +- R_i k^-1(T / (w_i K_i))``
(:meth:`~.points.PointElements.ball_bounds`), a function of its own
parameters and of ``K_i``, the count of support boxes meeting its own. An
edit changes the boxes of the changed balls and of the balls whose ``K``
it changes (among those whose support box meets a changed ball's old or
new support box), and of no other. When every such box, before and after
the edit, lies strictly inside the last union (with a margin far above
rounding), each side of that union was set by a ball whose box the edit
leaves as it was, and the new union has the same sides.
"""

import numpy as np

from ..field.bounds import Box
from .binning import BoxGrid
from .points import PointElements
from .skeletal import kernel_key

#: Changed balls above which the bounds are found again from nothing.
MAX_CHANGED = 64
#: (balls x changed balls) box tests above which the bounds are found again from nothing.
MAX_TESTS = 1 << 22


def changed_balls(old, new):
    """Rows of the balls whose geometry (center, radius, weight, frame) differs, or None when
    ``old`` and ``new`` are not the same set of balls edited (count, kernel, frames)."""
    if len(old.centers) != len(new.centers) or kernel_key(old.kernel) != kernel_key(new.kernel):
        return None
    if (old.linear is None) != (new.linear is None):
        return None
    diff = np.any(old.centers != new.centers, axis=1)
    diff |= (old.radii != new.radii) | (old.weights != new.weights)
    if old.linear is not None:
        diff |= np.any(old.linear.reshape(-1, 9) != new.linear.reshape(-1, 9), axis=1)
    return np.flatnonzero(diff)


def kept_sum_bounds(old, new, old_box, level):
    """``old_box`` (a copy) when it is provably ``new.sum_bounds(level)``, else None.

    Parameters
    ----------
    old, new : PointElements
        The balls before and after an edit (the same count, kernel and kind of frames).
    old_box : Box
        ``old.sum_bounds(level)``.
    level : float
        The level the bounds hold (the model's threshold share).
    """
    if not (isinstance(old, PointElements) and isinstance(new, PointElements)) or old_box is None:
        return None
    level = float(level)
    if level <= 0 or old_box.is_empty or not np.all(np.isfinite([old_box.lo, old_box.hi])):
        return None
    if not (np.all(old.weights > 0) and np.all(new.weights > 0)):
        return None  # negative balls are left out of the counts: recompute
    rows = changed_balls(old, new)
    if rows is None or len(rows) > MAX_CHANGED:
        return None
    if len(rows) == 0:
        return Box(old_box.lo.copy(), old_box.hi.copy())
    olo, ohi = old.support_boxes()
    nlo, nhi = new.support_boxes()
    if len(olo) * 2 * len(rows) > MAX_TESTS:
        return None
    # the balls whose count K may change: support boxes meeting a changed ball's old or new
    # one (padded, so a closed-box test anywhere else counts no ball this misses)
    qlo = np.concatenate([olo[rows], nlo[rows]])
    qhi = np.concatenate([ohi[rows], nhi[rows]])
    pad = 1e-6 * float(np.max(qhi - qlo)) + 1e-9
    meets = np.zeros(len(olo), dtype=bool)
    for a, b in zip(qlo - pad, qhi + pad):
        meets |= np.all((ohi >= a) & (olo <= b), axis=1) | np.all((nhi >= a) & (nlo <= b), axis=1)
    reach = np.union1d(rows, np.flatnonzero(meets))
    k_old = BoxGrid(olo, ohi).overlap_counts(olo[reach], ohi[reach])
    k_new = BoxGrid(nlo, nhi).overlap_counts(nlo[reach], nhi[reach])
    # a ball the edit left as it was, with the same count, has the same box (bitwise): only
    # the changed balls and those whose count changed can move a side
    is_changed = np.zeros(len(olo), dtype=bool)
    is_changed[rows] = True
    moved = is_changed[reach] | (k_old != k_new)
    lo, hi = old_box.lo, old_box.hi
    margin = 1e-6 * float(np.max(hi - lo)) + 1e-9
    for el, slo, shi, counts in ((old, olo, ohi, k_old), (new, nlo, nhi, k_new)):
        m = reach[moved]
        if np.all(slo[m] > lo + margin) and np.all(shi[m] < hi - margin):
            continue  # a ball's box lies in its support box: inside, without the kernel's inverse
        blo, bhi = _ball_boxes(el, m, counts[moved], level)
        if len(blo) and not (np.all(blo > lo + margin) and np.all(bhi < hi - margin)):
            return None  # such a ball sets (or may set) a side
    return Box(lo.copy(), hi.copy())


def _ball_boxes(el, rows, counts, level):
    """The boxes of balls ``rows`` with support-box counts ``counts`` (those reaching ``level``)."""
    r, ok = el._bound_radii(rows, counts, level)
    h = el._half_extent_rows(r, rows[ok])
    c = el.centers[rows[ok]]
    return c - h, c + h
