"""Progress of a long polygonization, a way to stop it, and its projected work.

:func:`~.polygonize.polygonize` takes ``progress``, a callable
``progress(fraction, stage)`` that the engine calls between blocks of work
(every culling level, every chunk of sampled blocks, of normals and of
attributes): ``fraction`` in ``[0, 1]`` of the whole run, ``stage`` one of
:data:`STAGES`. Returning a true value stops the run there with
:class:`Interrupted` (nothing is half-made: the caller gets no mesh). The
command line draws a progress line and stops on Ctrl+C; Blender's update
operator draws the window manager's progress and stops on Esc.

The work is projected twice, in element evaluations: up front, before the
model's bounds are computed (:func:`upfront_work`: every lattice point in
every element's support box, from the leaves' own boxes, plus each leaf's
passes), and after culling, before sampling (:func:`projected_work`, from
the active blocks). ``max_work`` refuses a run beyond it at either point (a
:class:`~implicit_addon.errors.BudgetError` saying how much); a progress
object with a ``projected(work)`` method is told the up-front figure (the
command line warns when it is large).
"""

import time

import numpy as np

from ..errors import BudgetError

#: Stages and their share of a typical run's time.
STAGES = {"bounds": (0.0, 0.05), "cull": (0.05, 0.15), "sample": (0.15, 0.6), "extract": (0.6, 0.7),
          "normals": (0.7, 0.9), "attributes": (0.9, 1.0)}
#: Evaluation-equivalents of one leaf's pass (its bounds refinement, one
#: culling level): the Python work per leaf that element counts miss.
LEAF_PASS = 100_000
#: Element evaluations per chunk between two progress calls (about a
#: second of the slowest kernels, far less for balls).
WORK_PER_CHUNK = 2_000_000


class Interrupted(Exception):
    """The caller stopped a polygonization (its progress callback returned true)."""


class Progress:
    """The engine's side of a ``progress(fraction, stage)`` callback (``None``: nothing reported).

    Calls are throttled to one per ``interval`` seconds (the callback's own
    ``interval`` attribute if it has one), except the first of each stage,
    and a true return raises :class:`Interrupted`.
    """

    def __init__(self, callback=None, interval=0.1):
        self.callback = callback
        self.interval = getattr(callback, "interval", interval)
        self._last = 0.0
        self._stage = None

    def __bool__(self):
        return self.callback is not None

    def __call__(self, stage, done=0, total=1, force=False):
        if self.callback is None:
            return
        now = time.monotonic()
        if not force and stage == self._stage and now - self._last < self.interval:
            return
        self._last, self._stage = now, stage
        lo, hi = STAGES[stage]
        fraction = lo + (hi - lo) * (min(max(done, 0), total) / total if total else 1.0)
        if self.callback(fraction, stage):
            raise Interrupted(f"stopped during {stage} ({fraction:.0%} done)")


def per_point(plan):
    """Element evaluations per lattice point or vertex: each leaf's elements that may hold it."""
    plan.crowding()
    return sum(min(float(len(leaf.lo)), leaf.crowd[0]) for leaf in plan.leaves())


def projected_work(plan, blocks):
    """Element evaluations the sampling, normals and attributes of ``blocks`` active blocks will take.

    The samples' from the (block, element) pairs of the block fast path
    (or per point, :func:`per_point`), the vertices' (about one per block
    face cell, three evaluations each: normal, attributes) per point.
    """
    n = plan.grid.block_size + 1
    points = blocks * float(n**3)
    if getattr(plan.model.root, "block_values", None) is not None:
        total, _ = plan.pairs(plan.grid.block_size, plan.grid.nblocks)
        sampling = min(total, blocks * float(max(plan.elements, 1))) * n**3
    else:
        sampling = points * per_point(plan)
    vertices = blocks * float(2 * plan.grid.block_size**2)
    return sampling + 3.0 * vertices * per_point(plan)


def upfront_work(plan, h, passes):
    """Element evaluations projected before the bounds are known, at lattice spacing ``h``.

    Every lattice point in every element's support box once (what sampling
    the whole lattice would evaluate), three evaluations per vertex of a
    surface crossing each element box, and ``passes`` passes of every leaf
    (:data:`LEAF_PASS` each).
    """
    points = 0.0
    for leaf in plan.leaves():
        with np.errstate(invalid="ignore", over="ignore"):
            ext = np.clip(np.nan_to_num(leaf.hi - leaf.lo, posinf=0.0, neginf=0.0), 0.0, None)
        n = ext / h + 1.0
        points += float(np.prod(n, axis=1).sum()) + 6.0 * float((n[:, 0] * n[:, 1]).sum())
    return points + len(plan.leaves()) * passes * LEAF_PASS


def check_work(plan, blocks, max_work, work=None):
    """Refuse ``blocks`` active blocks whose projected work exceeds ``max_work``; returns the projection.

    ``work`` given: that (up-front) projection is checked instead.
    """
    work = projected_work(plan, blocks) if work is None else work
    if max_work is not None and work > max_work:
        what = f"{blocks} surface blocks" if blocks is not None else f"{len(plan.leaves())} leaves"
        raise BudgetError("max_work", f"meshing {what} of {plan.elements} elements "
                          f"would take about {work:.3g} element evaluations, over the limit of "
                          f"{float(max_work):.3g}; use a larger voxel_size (lower resolution), fewer or "
                          "smaller elements, or raise the limit (--max-work, max_work=)")
    return work


def chunks(total, work_per_item, minimum=1):
    """``(start, stop)`` ranges over ``total`` items of ``work_per_item`` evaluations each,
    about :data:`WORK_PER_CHUNK` evaluations per range."""
    step = max(int(minimum), int(WORK_PER_CHUNK // max(work_per_item, 1.0)))
    return [(s, min(s + step, total)) for s in range(0, total, step)]
