"""The sampling lattice of the polygonizer: domain, voxel size, blocks, culling, sampling.

Samples sit on a global lattice ``h * (g + 1/2)`` (``g`` integer, ``h`` the
voxel size) -- the lattice Blender's metaball tessellator uses (corner ``i``
at ``(i - 0.5) * size``) -- so a mesh does not swim when the bounds move. The
lattice is cut into blocks of :data:`BLOCK` cells on one world-anchored grid;
:meth:`Lattice.cull` keeps the blocks whose field interval straddles the
threshold, :meth:`Lattice.sample` samples them. Both the polygonizer
(:mod:`.polygonize`) and the re-mesher (:mod:`.remesh`) work on it.

Memory: every size is checked against a budget before anything large is
allocated (:class:`~implicit_addon.errors.BudgetError`).
"""

import numpy as np

from ..errors import BudgetError, ModelError
from ..field.bounds import Box
from .budget import MemoryPlan
from .progress import WORK_PER_CHUNK, per_point

#: Cells per block side (blocks are sampled on ``(BLOCK + 1)^3`` points).
BLOCK = 8
#: Default memory budget for samples and working arrays.
DEFAULT_BUDGET = 2 * 1024**3
#: Working memory per sampled lattice point (value, masks, vertex table...).
BYTES_PER_SAMPLE = 48
#: Largest lattice side accepted at all (keeps integer keys exact).
MAX_SIDE = 1 << 20
#: Default resolution when neither ``voxel_size`` nor ``resolution`` is given.
DEFAULT_RESOLUTION = 64
#: Largest lattice index (exactly representable as a float64, far inside int64).
MAX_INDEX = 2.0**52
#: The block fast path (per-block fills) evaluates this many times faster than the point path,
#: so its progress chunks are this many times larger.
FAST_PATH_CHUNKS = 8
#: Elements per box above which a coarse culling level is skipped (:meth:`Lattice.start_level`).
CROWDED_BOXES = 8


def domain(model, bounds):
    """The box to mesh: ``bounds`` (a Box or ``(lo, hi)``), else ``model.bounds()``; ``None`` if empty.

    Raises ModelError for an unbounded model without ``bounds`` and for
    malformed or non-finite bounds.
    """
    if bounds is None:
        box = model.bounds()
        if box is None:
            raise ModelError("bounds", "the model is unbounded: pass bounds=(lo, hi)")
    elif isinstance(bounds, Box):
        box = bounds
    else:
        try:
            lo, hi = bounds
            box = Box(lo, hi)
        except (TypeError, ValueError):
            raise ModelError("bounds", "must be a Box or a pair (lo, hi) of 3-vectors") from None
    if not (np.all(np.isfinite(box.lo)) and np.all(np.isfinite(box.hi))) and not box.is_empty:
        raise ModelError("bounds", "must be finite")
    if box.is_empty:
        return None
    return box


def voxel_size_for(box, voxel_size=None, resolution=None):
    """The lattice spacing: ``voxel_size``, else the longest side of ``box`` over ``resolution``.

    ``resolution`` defaults to :data:`DEFAULT_RESOLUTION`; bad values raise ModelError.
    """
    side = float(box.size.max())
    if voxel_size is not None:
        h = float(voxel_size)
        if not (np.isfinite(h) and h > 0):
            raise ModelError("voxel_size", f"must be a finite number > 0, got {voxel_size}")
        return h
    res = DEFAULT_RESOLUTION if resolution is None else resolution
    if isinstance(res, bool) or not isinstance(res, (int, np.integer, float)) or not np.isfinite(res) \
            or res < 1 or int(res) != res:
        raise ModelError("resolution", f"must be an integer >= 1, got {resolution}")
    if side <= 0:
        side = 1e-6
    return side / int(res)


def check_indices(box, h):
    """Refuse a voxel size whose lattice indices would not fit the integer lattice (before any cast).

    Indices are ``coordinate / h``: a tiny ``h`` (``1e-20``) or coordinates
    far from the origin overflow int64 (and lose exactness well before);
    the lattice's side alone must also stay within :data:`MAX_SIDE`.
    """
    with np.errstate(all="ignore"):
        lo = np.floor(box.lo / h - 0.5)
        hi = np.ceil(box.hi / h - 0.5)
    reach = float(max(np.abs(box.lo).max(), np.abs(box.hi).max()))
    finite = np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    if not finite or max(np.abs(lo).max(), np.abs(hi).max()) > MAX_INDEX:
        raise BudgetError("voxel_size", f"voxel size {h:.4g} is too small for a model reaching {reach:.4g} "
                          "from the origin (lattice indices beyond 2^52); use a larger voxel_size")
    side = hi - lo
    if np.any(side > MAX_SIDE):
        shape = "x".join(f"{s:.4g}" for s in side)
        raise BudgetError("voxel_size", f"a lattice of {shape} voxels (voxel size {h:.4g}) is too large "
                          f"(at most {MAX_SIDE} per side); use a larger voxel_size (lower resolution)")


class Lattice:
    """The sampling lattice ``h * (g + 1/2)`` over a domain, cut into blocks.

    ``plan`` is the :class:`~.budget.MemoryPlan` of the last :meth:`cull`
    (its :meth:`sample` is checked against it too).
    """

    block_size = BLOCK
    sample_bytes = BYTES_PER_SAMPLE
    plan = None

    def __init__(self, box, h):
        self.h = float(h)
        self.clip = box
        pad = box.grown(self.h)
        check_indices(pad, self.h)
        self.g0 = np.floor(pad.lo / self.h - 0.5).astype(np.int64)
        # Blocks sit on one world-anchored grid (lattice index multiple of
        # BLOCK), whatever the bounds: after an edit that moves the bounds
        # a block keeps its samples, which lets remesh.Remesher reuse it.
        self.g0 -= self.g0 % BLOCK
        g1 = np.ceil(pad.hi / self.h - 0.5).astype(np.int64)
        self.shape = np.maximum(g1 - self.g0, 1)  # cells per axis
        self.nblocks = -(-self.shape // BLOCK)

    def to_world(self, lattice_points, frame=None):
        """World positions of points in lattice units (``frame``: index of point 0, default ``g0``)."""
        out = np.array(lattice_points, dtype=np.float64)  # a copy: the input is kept
        out += (self.g0 if frame is None else frame) + 0.5
        out *= self.h
        return out

    def block_lo(self, coords, size=BLOCK, frame=None):
        return ((np.asarray(coords) * size + (self.g0 if frame is None else frame)) + 0.5) * self.h

    def check_size(self, budget):
        if np.any(self.shape > MAX_SIDE) or not np.all(np.isfinite(self.shape)):
            raise BudgetError("resolution", f"a lattice of {self.describe()} voxels is too large "
                              f"(at most {MAX_SIDE} per side); use a larger voxel_size")
        # The top level of the culling hierarchy alone must fit.
        top = self.shape.astype(float) / (BLOCK * 2.0 ** self.levels())
        if np.prod(np.ceil(top)) * 4096 > budget:
            raise self._refuse(np.prod(np.ceil(top)) * 4096, budget, "")

    def describe(self):
        return "x".join(str(int(s)) for s in self.shape)

    def levels(self):
        """Culling levels above the 8-cell blocks (top blocks: <= 4 per axis)."""
        return max(0, int(np.ceil(np.log2(max(float(self.nblocks.max()) / 4.0, 1.0)))))

    def start_level(self, elements):
        """The culling level to start at: the top, or finer where the coarse boxes are crowded.

        Every element visits every level it reaches, so a level of far fewer
        boxes than elements (``CROWDED_BOXES`` or more per box: 10^5 particles
        in one slab) costs a pass over all elements and prunes next to
        nothing. Starting finer keeps the same surface blocks: a block is
        kept when its own interval allows the surface, whatever its parent's.
        """
        level = self.levels()
        while level > 0 and np.prod(np.ceil(self.nblocks / 2 ** (level - 1))) * CROWDED_BOXES <= elements:
            level -= 1
        return level

    def _refuse(self, nbytes, budget, what):
        return BudgetError(
            "resolution",
            f"a {self.describe()} lattice (voxel size {self.h:.4g}) would need about "
            f"{nbytes / 2**30:.3g} GiB{what}, over the memory budget of {budget / 2**30:.3g} GiB; "
            "use a larger voxel_size (lower resolution) or raise budget_bytes",
        )

    def cull(self, model, budget, progress=None):
        """Blocks (8-cell, block units) that may straddle ``T``; plus wholly-inside boxes.

        ``budget`` (bytes, or a :class:`~.budget.MemoryPlan`) is checked
        before every level from the tree's elements (:mod:`.budget`);
        ``progress`` (a :class:`~.progress.Progress`) is told after each.
        Returns ``(active (B, 3) int64, inside list of (lo_g, hi_g) lattice ranges)``.
        """
        plan = budget.attach(self) if isinstance(budget, MemoryPlan) else MemoryPlan(model, self, budget)
        self.plan, budget = plan, plan.budget
        level = top = self.start_level(plan.elements)
        per = np.ceil(self.nblocks / 2**level).astype(np.int64)
        coords = np.stack(np.meshgrid(*[np.arange(n) for n in per], indexing="ij"), -1).reshape(-1, 3)
        inside = []
        sample_bytes = (BLOCK + 1) ** 3 * BYTES_PER_SAMPLE
        while True:
            size = BLOCK * 2**level
            plan.check_level(len(coords), size, np.ceil(self.nblocks / 2**level))
            keep, full = self.classify(model, coords, size)
            if progress is not None:
                progress("cull", top - level + 1, top + 1, force=True)
            if full.any():
                inside.append((coords[full] * size, coords[full] * size + size))
            coords = coords[keep]
            if level == 0 or len(coords) == 0:
                break
            # Projection: a surface's block count grows ~4x per level.
            projected = len(coords) * 4.0**level * sample_bytes
            if len(coords) >= 64 and projected > 4 * budget:
                raise self._refuse(projected, budget, f" (about {len(coords) * 4.0**level:.3g} "
                                   "surface blocks projected)")
            if len(coords) * 8 * 1024 > budget:
                raise self._refuse(len(coords) * 8 * 1024.0, budget, " just to find the surface")
            level -= 1
            kids = (coords[:, None, :] * 2 + _OCT[None]).reshape(-1, 3)
            inb = np.all(kids * 2**level < self.nblocks, axis=1)
            coords = kids[inb]
        need = len(coords) * float(sample_bytes)
        if need > budget:
            raise self._refuse(need, budget, f" for {len(coords)} surface blocks")
        return coords.astype(np.int64), inside

    def classify(self, model, coords, size=BLOCK, frame=None):
        """Interval test of blocks of ``size`` cells: ``(may hold surface, wholly inside)``.

        A block is kept when ``root.interval`` over its box does not rule
        out ``F = T``; "inside" blocks (``F > T`` throughout, within the
        domain box) are reported for backends that fill them.
        """
        T = model.threshold
        eps = 1e-5 * (abs(T) + 1.0)
        lo = self.block_lo(coords, size, frame=frame)
        hi = lo + size * self.h
        fmin, fmax = model.root.interval(lo, hi)
        keep = (fmax >= T - eps) & (fmin <= T + eps)
        full = fmin > T + eps
        # Samples outside the domain box count as outside, so a block the
        # box cuts through holds the cap; one wholly outside holds nothing.
        meets = np.all((lo <= self.clip.hi) & (hi >= self.clip.lo), axis=1)
        within = np.all((lo >= self.clip.lo) & (hi <= self.clip.hi), axis=1)
        keep = meets & (keep | (full & ~within))
        return keep, full & within

    def sample(self, model, blocks, clamp=True, frame=None, progress=None):
        """``F - T`` (float32) on each block's ``(BLOCK+1)^3`` lattice points.

        Checked first against the memory plan of the last :meth:`cull`, if any.
        With ``progress`` (a :class:`~.progress.Progress`) point evaluation
        goes in chunks of about :data:`~.progress.WORK_PER_CHUNK` element
        evaluations, reported (and stoppable) between them; the block fast
        path in chunks :data:`FAST_PATH_CHUNKS` times larger (one call when
        they would be one).
        """
        if self.plan is not None:
            self.plan.check_samples(len(blocks))
        n = BLOCK + 1
        root, T = model.root, model.threshold
        g0 = self.g0 if frame is None else frame
        fast = getattr(root, "block_values", None)
        if fast is not None:
            # Lattice coordinates are formed from integers the same way in
            # every block, so shared face samples are bitwise identical.
            lo = self.block_lo(blocks, frame=g0)
            chunk = len(blocks)
            if progress and self.plan is not None:  # whole blocks per chunk: the same samples
                per_block = max(n**3 * per_point(self.plan), 1.0)
                chunk = max(1, int(FAST_PATH_CHUNKS * WORK_PER_CHUNK // per_block))
            if chunk >= len(blocks):
                vals = fast(lo, self.h, n)
                if progress:
                    progress("sample", len(blocks), len(blocks))
            else:
                # (the leaves then keep the last chunk's pairs only: the normals query theirs)
                vals = np.empty((len(blocks), n, n, n), dtype=np.float32)
                for s in range(0, len(blocks), chunk):
                    vals[s:s + chunk] = fast(lo[s:s + chunk], self.h, n)
                    progress("sample", s + chunk, len(blocks))
        else:
            vals = np.empty((len(blocks), n, n, n), dtype=np.float32)
            ramp = np.arange(n)
            local = np.stack(np.meshgrid(ramp, ramp, ramp, indexing="ij"), -1).reshape(-1, 3)
            chunk = max(1, 200_000 // n**3)
            if progress and self.plan is not None:
                chunk = min(chunk, max(1, int(WORK_PER_CHUNK // max(n**3 * per_point(self.plan), 1.0))))
            for s in range(0, len(blocks), chunk):
                g = (blocks[s:s + chunk, None, :] * BLOCK + local[None]).reshape(-1, 3)
                pts = (g + g0 + 0.5) * self.h
                vals[s:s + chunk] = root.values(pts).reshape(-1, n, n, n)
                if progress:
                    progress("sample", s + chunk, len(blocks))
        vals -= np.float32(T)
        if clamp:
            self._clamp_outside(vals, blocks, g0)
        return vals

    def _clamp_outside(self, vals, blocks, frame=None):
        """Make samples outside the domain box outside (``<= 0``): closes cuts."""
        n = BLOCK + 1
        lo = self.block_lo(blocks, frame=frame)
        hi = lo + BLOCK * self.h
        cut = np.flatnonzero(~np.all((lo >= self.clip.lo) & (hi <= self.clip.hi), axis=1))
        if len(cut) == 0:
            return
        ramp = np.arange(n) * self.h
        out = np.zeros((len(cut), n, n, n), dtype=bool)
        for a in range(3):
            x = lo[cut, a, None] + ramp  # (C, n)
            o = (x < self.clip.lo[a]) | (x > self.clip.hi[a])
            shape = [len(cut), 1, 1, 1]
            shape[a + 1] = n
            out |= o.reshape(shape)
        sub = vals[cut]
        sub[out] = -np.abs(sub[out])
        vals[cut] = sub


_OCT = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.int64)
