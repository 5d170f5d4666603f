"""Incremental re-meshing after an edit: the viewport's path.

When an artist drags one metaball, poses a bone or moves a curve point,
Blender re-tessellates the whole object. But every leaf of the blob tree
has a compact support (the soft objects of Wyvill, McPheeters & Wyvill
[1]_: ``F = sum w_i k(r_i / R_i)`` with ``k = 0`` beyond ``R_i``; a
skeleton's field is zero beyond its radius too), and every inner node
combines its children pointwise (warps: through their inverse map), so the
field changes only inside the supports of the elements that changed,
before and after the edit (:mod:`.edits`). Every lattice block those
regions do not touch keeps its samples, and with them its crossing edges,
its vertices (position, normal, color: all are read from the field inside
the block) and its triangles.

:class:`Remesher` keeps the previous run's blocks, samples and mesh. On the
next call it finds the changed elements of every leaf kind (balls,
segments and curve points, bones, triangles and mesh vertices, boxes, in
nested groups and under warps), marks the blocks their old and new
supports touch as *dirty*, re-samples and re-extracts only those, reuses
every vertex on a lattice edge no changed element reaches (finer than
blocks: such a vertex keeps its samples and its field even inside a dirty
block), and splices the new faces and vertices, and the mesh's edges, into
the kept part of the old mesh. The mesh is the one
:func:`.polygonize.polygonize` makes from scratch: the same vertices (to
the last bit, or within float rounding of the lattice frame: 1e-15) and
the same triangles, in another order.

Anything it cannot show to be local takes the full path and says why in
``mesh.stats["remesh_reason"]``: a changed threshold, voxel size or meshing
box, a group's blend type or parameters, a warp's parameters, a node
without a compact support (a plane, a quadric), element counts or names,
a mesher other than NumPy, or an edit touching most blocks.

References
----------
.. [1] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
"""

import time
from dataclasses import dataclass

import numpy as np

from ..field.attributes import AttributeAccumulator
from ..field.bounds import Box
from .backends import pick_mesher
from .edits import changed_regions, changed_rows, describe, first_difference, rest_regions, undo_updates
from .lattice import BLOCK, DEFAULT_BUDGET, Lattice, domain, voxel_size_for
from .marching import extract_blocks, lattice_edges
from .mesh import Mesh
from .polygonize import finish, mesh_blocks, polygonize
from .vertex_data import attribute_set, vertex_data

#: Lattice coordinates relative to the first run's frame are keyed within +-OFFSET.
OFFSET = 1 << 19
_SPAN = 2 * OFFSET
#: Above this share of dirty blocks the full path is cheaper.
MAX_DIRTY_FRACTION = 0.5
#: Blocks in the changed regions, before culling, above which (times the active blocks) the
#: full path is taken: boxes around thin skeletons hold many empty blocks, which the culling drops.
MAX_CANDIDATES = 8
#: Changed regions (two per changed element) above which the full path is taken.
MAX_SHAPES = 4096


@dataclass
class _State:
    """What a run leaves for the next one.

    Blocks live in rows that keep their index from run to run (a dirty
    block's row is freed, new blocks take free rows), so faces can name
    their block by row without renumbering after an edit.
    """

    settings: tuple
    signature: tuple
    units: list  # the model's packs of leaves with their element fingerprints (.edits.describe)
    anchor: np.ndarray  # lattice index of the frame's point 0 (multiple of BLOCK)
    blocks: np.ndarray  # (rows, 3) block coords in the anchor frame
    values: np.ndarray  # (rows, n, n, n) samples
    alive: np.ndarray  # (rows,) which rows hold an active block
    keys: np.ndarray  # (B,) sorted keys of the active blocks
    key_rows: np.ndarray  # (B,) row of each key
    mesh: Mesh
    face_block: np.ndarray  # (F,) row of the block whose cell made the face
    # The vertex index: made on first use (an animation that re-meshes
    # everything each frame never needs it), from ``lattice_vertices``.
    lattice_vertices: np.ndarray = None  # (V, 3) the vertices in lattice units (anchor frame)
    vertex_keys: np.ndarray = None  # (V,) key of the vertex's lattice edge
    box: object = None  # the model's bounds this run meshed (None: a meshing box was given)
    pool: object = None  # the arrays the splices write into (Remesher(reuse_arrays=True)), or None
    widest: float = None  # a bound on every support box's side (point blobs, kept_bounds), or None

    def index(self):
        if self.vertex_keys is None:
            self.vertex_keys = _edge_keys(lattice_edges(self.lattice_vertices))
            self.lattice_vertices = None
        return self

    def reindex(self):
        rows = np.flatnonzero(self.alive)
        k = _block_keys(self.blocks[rows])
        order = np.argsort(k)
        self.keys, self.key_rows = k[order], rows[order]


class Remesher:
    """Polygonize a model again and again, redoing only what an edit changed.

    ``Remesher().polygonize(model, ...)`` takes the arguments of
    :func:`.polygonize.polygonize` and returns the same surface; between
    calls it keeps the active blocks' samples (4 bytes per lattice point)
    and the last mesh. ``mesh.stats["remesh"]`` says which path ran:
    ``"full"``, ``"incremental"`` or ``"unchanged"``. The arrays of a
    returned mesh are shared with the next call's state and made read-only:
    copy them before changing them in place.

    ``reuse_arrays=True`` (the viewport's, which writes each mesh into
    Blender at once) splices the next edit into the same arrays, grown with
    some slack, instead of copies: an edit then writes what it changed, not
    the whole mesh. A returned mesh is then valid only until the next call.
    """

    def __init__(self, reuse_arrays=False):
        self._state = None
        self.reuse_arrays = bool(reuse_arrays)

    def reset(self):
        """Forget the previous run (the next call takes the full path)."""
        self._state = None

    def polygonize(self, model, voxel_size=None, resolution=None, bounds=None, mesher="auto",
                   adaptivity=0.0, attributes=True, curvature=False, budget_bytes=None):
        t_start = time.perf_counter()
        budget = DEFAULT_BUDGET if budget_bytes is None else int(budget_bytes)
        reason = _unsupported(model, mesher, adaptivity, budget)
        if reason:
            self._state = None
            mesh = polygonize(model, voxel_size, resolution, bounds, mesher, adaptivity, attributes,
                              curvature, budget_bytes)
            mesh.stats.update(remesh="full", remesh_reason=reason)
            return mesh
        old = self._state
        signature, units = describe(model, old.units if old is not None else None)
        try:  # describe updated the last run's fingerprints: a refusal here must put them back
            edited = kept_bounds(old, model, signature, units) if bounds is None else None
            kept = edited is not None
            box, widest, sides = edited if kept else (None, None, None)
            if box is None:
                box = domain(model, bounds)
            if box is not None:
                h = voxel_size_for(box, voxel_size, resolution)
                grid = Lattice(box, h)
                grid.check_size(budget)
        except BaseException:
            undo_updates(units)
            raise
        if box is None:
            self._state = None
            return finish(Mesh.empty(), {"remesh": "full", "remesh_reason": "empty domain"},
                           "numpy", None, t_start)
        groups = attribute_set(attributes)
        settings = (h, _bounds_key(bounds), float(model.threshold), groups, bool(curvature), budget)
        self._state = None  # a failure below must not leave a stale state
        reason = _mismatch(old, settings, signature, grid)
        if reason:
            mesh, state = _full(model, grid, bounds, attributes, curvature, budget, settings, signature,
                                units)
            mesh.stats.update(remesh="full", remesh_reason=reason)
        else:
            pool = (old.pool if old.pool is not None else _Pool()) if self.reuse_arrays else None
            mesh, state, reason = _incremental(old, model, grid, bounds, units, attributes, curvature, pool)
            if state is None:
                mesh, state = _full(model, grid, bounds, attributes, curvature, budget, settings, signature,
                                    units)
                mesh.stats.update(remesh="full", remesh_reason=reason)
        state.box = box if bounds is None else None  # the model's bounds, for kept_bounds
        state.widest = widest
        mesh.stats["bounds_kept"] = kept
        mesh.stats["bounds_sides_redone"] = sides
        self._state = state
        return finish(mesh, mesh.stats, "numpy", h, t_start)


def kept_bounds(old, model, signature, units):
    """The edited model's bounds from the last run's, when an edit of point blobs provably allows it,
    else None: ``(box, widest, sides)`` (``sides``: how many sides were redone locally).

    ``model.bounds()`` of many blobs is the union of the blobs' boxes
    (:meth:`..packed.points.PointElements.sum_bounds`), and a blob's box
    depends on itself and on how many support boxes meet its own (``K``).
    So an edit changes only the boxes of the changed blobs and of the blobs
    whose support boxes meet a changed one's old or new support box (the set
    ``S``), all inside those supports grown by the widest support box (the
    region ``R``). A side ``R`` does not reach is the same, bitwise. On a
    side it reaches, the old side is the best of the blobs outside ``S``
    (unchanged) whenever no blob of ``S`` had a box reaching it before the
    edit, and the new side is then the better of it and the blobs of ``S``
    after the edit: both found from the few blobs of ``S`` whose support
    reaches the side, their counts ``K`` taken among the support boxes
    meeting ``R`` -- no pass over all blobs but a few column compares. When
    a blob of ``S`` did set the side, None (the full bounds). Taken only for
    a model whose root is one point leaf (a particle system, a point
    cloud), with the same signature (kind, kernel, count) and threshold.

    ``widest`` is a bound on every support box's side, carried from run to
    run (the last one's, grown by the changed blobs' new boxes).
    """
    from ..packed.points import PointElements

    box = getattr(old, "box", None)
    if box is None or old.signature != signature or len(units) != 1 or len(old.units) != 1:
        return None
    level = float(model.threshold)
    if old.settings[2] != level or units[0].leaves != (model.root,):
        return None
    new_el, old_el = units[0].elements, old.units[0].elements
    if not (isinstance(new_el, PointElements) and isinstance(old_el, PointElements)) or units[0].warps:
        return None
    rows = changed_rows(old.units[0], units[0])
    if rows is None or len(rows) > MAX_BOUNDS_ROWS:
        return None  # many blobs: recompute
    widest = old.widest
    if widest is None:
        olo_all, ohi_all = old_el.support_boxes()
        widest = float((ohi_all - olo_all).max())
    if len(rows) == 0:
        return box, widest, 0  # the same blobs: the same bounds
    (olo, ohi), (nlo, nhi) = _row_supports(old_el, rows), _row_supports(new_el, rows)
    widest = max(widest, float((nhi - nlo).max()))
    clo = np.minimum(olo.min(axis=0), nlo.min(axis=0))  # the changed supports' box
    chi = np.maximum(ohi.max(axis=0), nhi.max(axis=0))
    lo, hi = clo - widest, chi + widest
    margin = 1e-6 * float(np.max(box.hi - box.lo)) + 1e-9
    if not np.all(np.isfinite([lo, hi])):
        return None
    reached = [(0, a) for a in range(3) if not lo[a] > box.lo[a] + margin]
    reached += [(1, a) for a in range(3) if not hi[a] < box.hi[a] - margin]
    if not reached:
        return box, widest, 0
    if level <= 0:
        return None  # the counts K bound the boxes of a positive level only
    out = np.array([box.lo, box.hi], dtype=np.float64)
    near = _near_blobs(old_el, new_el, rows, clo, chi, lo, hi, widest, level)
    for side, axis in reached:
        sign = 1.0 if side == 0 else -1.0
        best = sign * out[side, axis]
        before, after = near[0].best(side, axis, best), near[1].best(side, axis, best)
        if before is None or after is None or before <= best:
            return None  # a blob the edit reaches had set this side (or too many to count): in full
        out[side, axis] = sign * min(best, after)
    return Box(out[0], out[1]), widest, len(reached)


#: Changed blobs above which an edit's bounds are recomputed in full.
MAX_BOUNDS_ROWS = 64
#: (ball, box) pairs counted for one side of an edit's bounds, above which they are recomputed in full.
MAX_BOUNDS_PAIRS = 1 << 22


def _row_supports(el, rows):
    """``el.support_boxes()`` of balls ``rows`` only, bitwise (the same elementwise operations)."""
    h = el._half_extent_rows(el.radii[rows] * el.kernel.support, rows)
    c = el.centers[rows]
    return c - h, c + h


def _near_blobs(old_el, new_el, rows, clo, chi, lo, hi, widest, level):
    """:class:`_NearBlobs` of the elements before and after an edit of balls ``rows``.

    The balls whose center lies within ``widest`` of ``[lo, hi]`` (a ball's
    center lies within ``widest`` of its box), found once, by column
    compares on the new centers (the others are the same balls, and the
    changed ones lie inside), then their boxes: the new ones, and the old
    ones where the balls changed.
    """
    # a superset is harmless (the counts test boxes exactly): room for the rounding of c - h, c + h
    tiny = 1e-9 * (float(np.max(np.abs([lo, hi]))) + widest)
    lo, hi = lo - tiny, hi + tiny
    pad = widest + tiny
    c = new_el.centers
    idx = np.flatnonzero((c[:, 0] >= lo[0] - pad) & (c[:, 0] <= hi[0] + pad))
    for a in (1, 2):
        idx = idx[(c[idx, a] >= lo[a] - pad) & (c[idx, a] <= hi[a] + pad)]
    idx = np.union1d(idx, rows)
    nlo, nhi = _row_supports(new_el, idx)
    at = np.searchsorted(idx, rows)
    olo, ohi = nlo.copy(), nhi.copy()
    olo[at], ohi[at] = _row_supports(old_el, rows)
    return (_NearBlobs(old_el, idx, olo, ohi, clo, chi, lo, hi, level),
            _NearBlobs(new_el, idx, nlo, nhi, clo, chi, lo, hi, level))


def _meets(alo, ahi, blo, bhi):
    """Closed boxes ``[alo, ahi]`` (n, 3) meeting the box ``[blo, bhi]``, column by column."""
    hit = (alo[:, 0] <= bhi[0]) & (ahi[:, 0] >= blo[0])
    for a in (1, 2):
        hit &= (alo[:, a] <= bhi[a]) & (ahi[:, a] >= blo[a])
    return hit


class _NearBlobs:
    """The positive balls of one version of the elements whose support box meets ``[lo, hi]``.

    ``[clo, chi]`` holds every changed ball's old and new support box and
    ``[lo, hi]`` is it grown by a bound on every support box's side: a ball
    whose box meets a changed one's lies inside ``[lo, hi]``, and so do the
    boxes its own meets. ``idx``: candidate balls (ascending) with their
    support boxes ``[blo, bhi]`` in this version.
    """

    def __init__(self, el, idx, blo, bhi, clo, chi, lo, hi, level):
        self.el, self.level = el, level
        keep = (el.weights[idx] > 0) & _meets(blo, bhi, lo, hi)
        self.idx, self.lo, self.hi = idx[keep], blo[keep], bhi[keep]
        # the set S: those meeting the changed supports' box
        self.s = np.flatnonzero(_meets(self.lo, self.hi, clo, chi))

    def best(self, side, axis, limit):
        """The best (``sign * coordinate``, least) box side of the balls of ``S`` on one side, or inf
        (None: too many pairs to count here).

        Only balls whose support reaches ``limit`` (with a rounding margin)
        can reach it: their counts ``K`` among the boxes here, then their
        boxes as :meth:`..packed.points.PointElements.sum_bounds` computes them.
        """
        sign = 1.0 if side == 0 else -1.0
        ends = self.lo if side == 0 else self.hi
        reach = sign * ends[self.s, axis]
        q = self.s[reach <= limit + 1e-9 * (abs(limit) + 1.0)]
        if len(q) == 0:
            return np.inf
        if len(q) * len(self.idx) > MAX_BOUNDS_PAIRS:
            return None
        qlo, qhi = self.lo[q], self.hi[q]
        meets = np.ones((len(q), len(self.idx)), dtype=bool)
        for a in range(3):  # closed boxes, as the binning's overlap counts
            meets &= (qlo[:, a, None] <= self.hi[None, :, a]) & (qhi[:, a, None] >= self.lo[None, :, a])
        rows = self.idx[q]
        r, ok = self.el._bound_radii(rows, meets.sum(axis=1), self.level)
        if not ok.any():
            return np.inf
        h = self.el._half_extent_rows(r, rows[ok])[:, axis]
        return float(np.min(sign * (self.el.centers[rows[ok], axis] - sign * h)))


# -- eligibility ----------------------------------------------------------------

def _unsupported(model, mesher, adaptivity, budget):
    if pick_mesher(mesher) != "numpy":
        return f"mesher {pick_mesher(mesher)!r} (only the NumPy mesher re-meshes incrementally)"
    if float(adaptivity) != 0.0:
        return "adaptivity"
    if budget <= 0:
        return "budget"
    return ""


def _bounds_key(bounds):
    if bounds is None:
        return None
    try:
        lo, hi = (bounds.lo, bounds.hi) if hasattr(bounds, "lo") else bounds
        return tuple(float(x) for x in np.ravel([lo, hi]))
    except (TypeError, ValueError):
        return ("invalid", repr(bounds))


def _mismatch(old, settings, signature, grid):
    if old is None:
        return "first run"
    if old.settings != settings:
        return "voxel size, meshing box, threshold or outputs changed"
    if old.signature != signature:
        return first_difference(old.signature, signature)
    rel = grid.g0 - old.anchor
    if np.any(np.abs(rel) + grid.shape > OFFSET - 2 * BLOCK):
        return "the model moved too far from where it was first meshed"
    if len(old.keys) == 0:
        return "the previous mesh was empty"
    return ""


# -- the two paths ----------------------------------------------------------------

def _full(model, grid, bounds, attributes, curvature, budget, settings, signature, units):
    stats = {}
    t0 = time.perf_counter()
    blocks, _ = grid.cull(model, budget)
    stats.update(active_blocks=len(blocks), seconds_cull=time.perf_counter() - t0)
    t0 = time.perf_counter()
    values = grid.sample(model, blocks, clamp=bounds is not None)
    stats["seconds_sample"] = time.perf_counter() - t0
    if len(blocks):
        mesh, ex = mesh_blocks(model, grid, blocks, values, attributes, curvature, stats, details=True)
        if len(mesh.vertices) < 2**31:  # int32 faces: half the splice's traffic, Blender's own type
            mesh.faces = mesh.faces.astype(np.int32)
        lattice, face_block = ex.vertices, ex.face_blocks
    else:
        mesh = Mesh.empty()
        lattice, face_block = np.zeros((0, 3)), np.zeros(0, np.int64)
    mesh.stats.update(stats)
    state = _State(settings, signature, units, grid.g0.copy(), blocks, values,
                   np.ones(len(blocks), dtype=bool), None, None, mesh, face_block, lattice_vertices=lattice)
    state.reindex()
    _freeze(mesh)
    return mesh, state


def _incremental(old, model, grid, bounds, units, attributes, curvature, pool=None):
    """``(mesh, state, "")``, or ``(None, None, reason)`` for the full path."""
    stats = {}
    regions = changed_regions(old.units, units)
    if isinstance(regions, str):
        return None, None, regions
    if not any(len(r) for r in regions):
        mesh = _copy_mesh(old.mesh)
        mesh.stats.update(remesh="unchanged", active_blocks=len(old.keys))
        old.mesh = mesh
        old.units = units
        return mesh, old, ""
    if len(regions[2]) + len(regions[3]) > MAX_SHAPES:
        return None, None, f"the edit changed too many elements ({len(regions[2]) + len(regions[3])} regions)"
    rest = None
    if "rest" in attribute_set(attributes):
        rest = rest_regions(old.units, units)
        if isinstance(rest, str):
            return None, None, rest
        if not any(len(r) for r in rest):
            rest = None
    frame = old.anchor
    shift = (grid.g0 - frame) // BLOCK  # this run's blocks, in the anchor frame
    dirty = _Dirty(*regions, grid.h, frame)

    # Clean blocks keep their field, so they stay active exactly where they
    # were; only the dirty blocks are culled again, and take free rows.
    t0 = time.perf_counter()
    live = old.key_rows
    dirty_rows = live[dirty.contains(old.blocks[live])]
    candidates = dirty.candidates(grid, shift)
    if len(candidates) > MAX_CANDIDATES * max(len(live), 1):  # before culling them (cheap as it is)
        return None, None, "the edit touches most blocks"
    found = candidates[grid.classify(model, candidates - shift)[0]] if len(candidates) else candidates
    if len(found) > MAX_DIRTY_FRACTION * max(len(live) - len(dirty_rows) + len(found), 1):
        return None, None, "the edit touches most blocks"
    dropped = np.zeros(len(old.alive), dtype=bool)
    dropped[dirty_rows] = True
    state = _State(old.settings, old.signature, units, frame, old.blocks, old.values, old.alive, None, None,
                   None, None, pool=pool)
    state.alive[dirty_rows] = False
    free = np.flatnonzero(~state.alive)
    if len(found) > len(free):  # grow by a quarter at least, so growing stays rare
        extra = max(len(found) - len(free), len(state.alive) // 4)
        state.blocks = np.concatenate([state.blocks, np.zeros((extra, 3), np.int64)])
        state.values = np.concatenate([state.values, np.empty((extra,) + state.values.shape[1:],
                                                              state.values.dtype)])
        state.alive = np.concatenate([state.alive, np.zeros(extra, bool)])
        dropped = np.concatenate([dropped, np.zeros(extra, bool)])
        free = np.flatnonzero(~state.alive)
    fresh = free[:len(found)]
    state.blocks[fresh] = found
    state.alive[fresh] = True
    state.reindex()
    stats.update(active_blocks=len(state.keys), dirty_blocks=len(fresh),
                 seconds_cull=time.perf_counter() - t0)

    t0 = time.perf_counter()
    if len(fresh):
        state.values[fresh] = grid.sample(model, found - shift, clamp=bounds is not None)
    stats["seconds_sample"] = time.perf_counter() - t0

    # Re-extract the dirty blocks. A vertex on a clean lattice edge (no changed
    # ball reaches it) is the old one: same samples, same crossing, same field.
    # Clean blocks keep their faces: all their cells and edges are clean.
    t0 = time.perf_counter()
    old.index()
    rows = np.sort(fresh)
    stats["remeshed_blocks"] = len(rows)
    ex = extract_blocks(state.values[rows], state.blocks[rows], BLOCK, details=True)
    edges = lattice_edges(ex.vertices)
    ekeys = _edge_keys(edges)
    edge_dirty = dirty.meets_edges(edges)

    # The old faces of dirty blocks go, and with them the old vertices on
    # dirty edges (only those faces use them). The cells of a dirty block
    # were the same cells before, so every clean vertex they need is among
    # the vertices of its old faces: look it up there, by edge key.
    keep_f = ~dropped[old.face_block]
    gone_f = np.flatnonzero(~keep_f)
    mark = np.zeros(len(old.mesh.vertices), dtype=bool)
    mark[old.mesh.faces[gone_f].ravel()] = True
    used = np.flatnonzero(mark)
    used_keys = old.vertex_keys[used]
    keep_v = np.ones(len(old.mesh.vertices), dtype=bool)
    keep_v[used[dirty.meets_edges(_key_edges(used_keys))]] = False
    reuse = np.full(len(ekeys), -1, dtype=np.int64)
    clean = np.flatnonzero(~edge_dirty)
    if len(clean):
        order = np.argsort(used_keys)
        known = used_keys[order]
        at = np.minimum(np.searchsorted(known, ekeys[clean]), max(len(known) - 1, 0))
        if len(known) == 0 or not np.array_equal(known[at], ekeys[clean]):
            return None, None, "a clean vertex is not in the last mesh (internal check)"
        reuse[clean] = used[order[at]]
    is_new = reuse < 0
    sv = _Slots(keep_v, int(is_new.sum()), pool)
    r_to_new = np.empty(len(ex.vertices), dtype=np.int64)
    r_to_new[is_new] = sv.new
    reused = sv.renumber(reuse[~is_new])
    sf = _Slots(keep_f, len(ex.faces), pool)
    faces = None
    if reused is not None:
        r_to_new[~is_new] = reused
        new_faces = r_to_new[ex.faces].astype(old.mesh.faces.dtype)
        faces = sv.renumber(sf.place(old.mesh.faces, new_faces), in_place=True)
    if faces is None or (len(r_to_new) and r_to_new.min() < 0):
        return None, None, "a kept face or vertex lost its vertex (internal check)"
    stats["seconds_extract"] = time.perf_counter() - t0

    # Per-vertex data of the new vertices only (the kept ones read clean blocks).
    t0 = time.perf_counter()
    fresh_mesh = Mesh(grid.to_world(ex.vertices[is_new], frame), np.zeros((0, 3), np.int64))
    made_by = rows[ex.vertex_blocks[is_new]]
    _new_vertex_data(model, grid, fresh_mesh, made_by, fresh, state.blocks - shift, attributes, curvature)
    om = old.mesh
    mesh = Mesh(sv.place(om.vertices, fresh_mesh.vertices), faces, sv.place(om.normals, fresh_mesh.normals))
    for name, a in om.vertex_attributes.items():
        extra = fresh_mesh.vertex_attributes.get(name)
        if extra is None:  # no new vertex
            extra = np.zeros((0,) + a.shape[1:], dtype=a.dtype)
        mesh.vertex_attributes[name] = sv.place(a, extra)
    mesh.element_names = list(fresh_mesh.element_names or om.element_names)
    if ex.corner_edges is not None:  # the compiled extraction paired the new faces' sides already
        topology = _splice_numbered_edges(om, gone_f, sf, sv, new_faces, r_to_new[ex.edges], ex.corner_edges)
    else:
        topology = _splice_edges(om, keep_f, sf, sv, new_faces, sv.size)
    if topology is not None:
        mesh.edges, mesh.corner_edges = topology
    vertex_keys = sv.place(old.vertex_keys, ekeys[is_new])
    if rest is not None:
        stats["rest_refreshed"] = _refresh_rest(model, mesh, _Dirty(*rest, grid.h, frame), vertex_keys, sv)
    if "color" in attribute_set(attributes):
        m = mesh.vertex_attributes["material"][new_faces]
        mesh.face_attributes["material"] = sf.place(om.face_attributes["material"],
                                                    np.where(m[:, 1] == m[:, 2], m[:, 1], m[:, 0]))
    stats["seconds_attributes"] = time.perf_counter() - t0
    stats.update(remesh="incremental", remesh_reason="")
    mesh.stats.update(stats)

    state.mesh = mesh
    state.face_block = sf.place(old.face_block, rows[ex.face_blocks])
    state.vertex_keys = vertex_keys
    _freeze(mesh)
    return mesh, state, ""


def _refresh_rest(model, mesh, region, vertex_keys, sv):
    """Recompute the rest and texture coordinates of the kept vertices in ``region`` (in place).

    A polyline's rest coordinates depend on all its segments
    (:func:`.edits.rest_regions`): moving one point changes them wherever
    the polyline reaches, also at vertices whose position did not change.
    Returns how many vertices were redone.
    """
    redo = region.meets_edges(_key_edges(vertex_keys))
    redo[sv.new] = False  # new vertices have theirs already
    rows = np.flatnonzero(redo)
    if len(rows):
        v = mesh.vertices[rows]
        acc = AttributeAccumulator(len(rows), rest=True)
        model.root.accumulate_attributes(v, acc)
        r = acc.rest_positions(v)
        mesh.vertex_attributes["rest_position"][rows] = r
        mesh.vertex_attributes["uv"][rows] = acc.uvs(r)
    return len(rows)


class _Pool:
    """Arrays a :class:`Remesher` owns and splices in place (``reuse_arrays``).

    Each is a view of a buffer with room to grow; a splice writes the new
    rows into the buffer of the array it replaces when that buffer is one
    of these and is large enough, else it takes a new buffer a quarter
    larger than needed (and drops the old one).
    """

    def __init__(self):
        self._buffers = {}

    def buffer_of(self, a, size, dtype):
        base = a.base if isinstance(a, np.ndarray) else None
        if base is None or id(base) not in self._buffers or self._buffers[id(base)] is not base:
            return None
        if base.dtype != dtype or len(base) < size or base.shape[1:] != a.shape[1:] or \
                a.__array_interface__["data"][0] != base.__array_interface__["data"][0]:
            return None
        return base

    def new(self, old, size, dtype):
        base = old.base if isinstance(old, np.ndarray) else None
        if base is not None and self._buffers.get(id(base)) is base:
            del self._buffers[id(base)]
        buf = np.empty((size + size // 4 + 64,) + old.shape[1:], dtype=dtype)
        self._buffers[id(buf)] = buf
        return buf[:size]


class _Slots:
    """Where rows go when the ``keep`` rows of an array stay and ``n_new`` rows come.

    The result has ``size = kept + n_new`` rows. Kept rows keep their
    index, except kept rows past the new end, which move into holes; the
    new rows fill the other holes (and are appended if there are not
    enough). So a splice is one copy plus writes proportional to the edit,
    and the few moved indices are renumbered with :meth:`renumber`.
    """

    def __init__(self, keep, n_new, pool=None):
        self.pool = pool
        n_old = len(keep)
        self.n_old = n_old
        holes = np.flatnonzero(~keep)
        self.size = n_old - len(holes) + int(n_new)
        front = holes[holes < self.size]
        self.src = np.flatnonzero(keep[self.size:]) + self.size  # kept rows past the end
        if n_new >= len(front):
            self.new = np.concatenate([front, np.arange(n_old, self.size)])
            self.dst = front[:0]
        else:
            self.new, self.dst = front[:n_new], front[n_new:]
        assert len(self.src) == len(self.dst)
        self.copy = min(n_old, self.size)

    def place(self, old, new):
        """``old``'s kept rows and ``new`` in one array; written into ``old``'s own buffer when
        the pool owns it (then ``old`` is spliced, not copied)."""
        dtype = np.result_type(old, new)
        buf = None if self.pool is None else self.pool.buffer_of(old, self.size, dtype)
        if buf is not None:
            out = buf[:self.size]
            out[self.new] = new
            out[self.dst] = buf[self.src]
            return out
        if self.pool is None:
            out = np.empty((self.size,) + old.shape[1:], dtype=dtype)
        else:
            out = self.pool.new(old, self.size, dtype)
        out[:self.copy] = old[:self.copy]
        out[self.new] = new
        out[self.dst] = old[self.src]
        return out

    def renumber(self, ids, in_place=False):
        """Old indices of kept rows -> their indices after :meth:`place` (moved ones change).

        ``in_place`` for an array the caller owns (a fresh :meth:`place`
        result): only the moved entries are written. None if an index named
        a dropped row past the new end.
        """
        if len(self.src) == 0:
            return ids
        tail = np.full(self.n_old - self.size, -1, dtype=np.int64)
        tail[self.src - self.size] = self.dst
        if not in_place:
            ids = np.array(ids, copy=True)
        flat = ids.reshape(-1)
        big = np.flatnonzero(flat >= self.size)
        moved = tail[flat[big] - self.size]
        if len(moved) and moved.min() < 0:
            return None  # a kept row pointed at a dropped one
        flat[big] = moved
        return ids


# -- helpers ------------------------------------------------------------------------

def _block_keys(blocks):
    x = np.asarray(blocks, dtype=np.int64) + OFFSET // BLOCK
    span = _SPAN // BLOCK
    return (x[:, 0] * span + x[:, 1]) * span + x[:, 2]


def _edge_keys(edges):
    x = edges[:, :3] + OFFSET
    return ((x[:, 0] * _SPAN + x[:, 1]) * _SPAN + x[:, 2]) * 3 + edges[:, 3]


def _key_edges(keys):
    """Lattice edges (V, 4) of edge keys: the inverse of :func:`_edge_keys`."""
    out = np.empty((len(keys), 4), dtype=np.int64)
    out[:, 3] = keys % 3
    p = keys // 3
    out[:, 2] = p % _SPAN
    p //= _SPAN
    out[:, 1] = p % _SPAN
    out[:, 0] = p // _SPAN
    out[:, :3] -= OFFSET
    return out


def _new_vertex_data(model, grid, mesh, made_by, fresh, blocks, attributes, curvature):
    """Normals and attributes of new vertices, from the pairs of this run's sampling.

    ``made_by`` is the block row that made each vertex; those made by a
    freshly sampled block (rows ``fresh``, in sampling order) reuse its
    (block, element) pairs (the root's ``evaluate_in_blocks``, e.g.
    :meth:`..packed.pack.Pack.evaluate_in_blocks`), the rare others (a
    domain-boundary edge next to a clean block) the general evaluation, as
    does a root without that fast path. ``blocks``: every row's block in
    this run's frame.
    """
    slot = np.full(len(blocks), -1, dtype=np.int64)
    slot[fresh] = np.arange(len(fresh))
    point_block = slot[made_by] if len(made_by) else np.zeros(0, np.int64)
    fast = getattr(model.root, "evaluate_in_blocks", None)
    if fast is None or len(made_by) == 0 or np.any(point_block < 0) or curvature:
        vertex_data(model, mesh, attributes, curvature)
        return
    origins = grid.block_lo(blocks[fresh])

    def evaluate(p, sel):
        return fast(p, point_block[sel], origins, grid.h, BLOCK + 1, dtype=np.float32, values=False)

    accumulate = None
    fast_acc = getattr(model.root, "accumulate_attributes_in_blocks", None)
    if fast_acc is not None:
        def accumulate(p, acc):
            fast_acc(p, acc, point_block, origins, grid.h, BLOCK + 1)

    vertex_data(model, mesh, attributes, curvature, evaluate, accumulate)


class _Dirty:
    """The blocks an edit can change: those a changed element's support reaches, before or after.

    Capsules (segments: the set within their support radius; balls: a
    capsule of one point, an ellipsoid's largest semi-axis) and boxes (other
    elements' padded support boxes, anything under a warp), grown by a
    voxel, in lattice units of the anchor frame; a block is dirty when its
    box of lattice points may meet one. The block fill pairs an element
    with a block only on (a subset of) that test
    (:meth:`..packed.elements.Elements.block_pairs`), and an element adds
    nothing outside its support, so a clean block's samples do not change,
    nor do the normals and colors of its vertices.
    """

    def __init__(self, a, b, radii, lo, hi, h, frame):
        self.a = np.asarray(a, dtype=np.float64).reshape(-1, 3) / h - 0.5 - frame
        self.b = np.asarray(b, dtype=np.float64).reshape(-1, 3) / h - 0.5 - frame
        self.radii = np.asarray(radii, dtype=np.float64) / h + 1.0
        self.box_lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3) / h - 0.5 - frame - 1.0
        self.box_hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3) / h - 0.5 - frame + 1.0
        r = self.radii[:, None]
        lo_all = np.concatenate([np.minimum(self.a, self.b) - r, self.box_lo])
        hi_all = np.concatenate([np.maximum(self.a, self.b) + r, self.box_hi])
        self.lo = np.floor(lo_all).astype(np.int64) // BLOCK - 1
        self.hi = np.ceil(hi_all).astype(np.int64) // BLOCK

    def contains(self, blocks):
        blocks = np.asarray(blocks, dtype=np.int64).reshape(-1, 3)
        hit = np.zeros(len(blocks), dtype=bool)
        lo = blocks * BLOCK
        nc = len(self.a)
        half = 0.5 * BLOCK * np.sqrt(3.0)
        cols = [blocks[:, c] for c in range(3)]
        for k, (blo, bhi) in enumerate(zip(self.lo, self.hi)):
            box = (cols[0] >= blo[0]) & (cols[0] <= bhi[0])  # column by column: see meets_edges
            for c in (1, 2):
                box &= (cols[c] >= blo[c]) & (cols[c] <= bhi[c])
            near = np.flatnonzero(box)
            if len(near) == 0:
                continue
            if k >= nc:
                a, b = self.box_lo[k - nc], self.box_hi[k - nc]
                hit[near[np.all((lo[near] <= b) & (lo[near] + BLOCK >= a), axis=1)]] = True
                continue
            a, b, r = self.a[k], self.b[k], self.radii[k]
            if np.array_equal(a, b):  # a ball: the exact distance to the block's box
                d = np.maximum(np.maximum(lo[near] - a, a - (lo[near] + BLOCK)), 0.0)
                hit[near[np.einsum("ij,ij->i", d, d) <= r * r]] = True
            else:  # the ball around the block's center holding the block
                d2 = _segment_distance2(lo[near] + 0.5 * BLOCK, a, b)
                hit[near[d2 <= (r + half) ** 2]] = True
        return hit

    def meets_edges(self, edges):
        """Which lattice edges (V, 4: point, axis; anchor frame) a changed element reaches.

        A vertex on an edge no region meets keeps its position (both end
        samples are unchanged), its normal and its colors (the field along
        the edge is unchanged). Column by column (a reduction over a short
        axis of (V, 3) arrays costs NumPy several times more), and each
        region looks only at the edges inside its box.
        """
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 4)
        hit = np.zeros(len(edges), dtype=bool)
        if len(edges) == 0:
            return hit
        p = [edges[:, c].astype(np.float64) for c in range(3)]
        axis = edges[:, 3]
        for a, b, r in zip(self.a, self.b, self.radii):
            lo, hi = np.minimum(a, b) - r - 1.0, np.maximum(a, b) + r
            box = (p[0] >= lo[0]) & (p[0] <= hi[0])
            for c in (1, 2):
                box &= (p[c] >= lo[c]) & (p[c] <= hi[c])
            near = np.flatnonzero(box)
            if len(near) == 0:
                continue
            ax = axis[near]
            if np.array_equal(a, b):
                d2 = np.zeros(len(near))
                for c in range(3):
                    d = a[c] - p[c][near]
                    own = ax == c  # the nearest point of the edge p + t e_axis, t in [0, 1]
                    d[own] -= np.clip(d[own], 0.0, 1.0)
                    d2 += d * d
                hit[near[d2 <= r * r]] = True
            else:  # the edge lies within half a unit of its midpoint
                mid = [p[c][near] + 0.5 * (ax == c) for c in range(3)]
                hit[near[_segment_distance2(mid, a, b) <= (r + 0.5) ** 2]] = True
        for a, b in zip(self.box_lo, self.box_hi):
            box = np.ones(len(edges), dtype=bool)
            for c in range(3):
                box &= (p[c] <= b[c]) & (p[c] + (axis == c) >= a[c])
            hit |= box
        return hit

    def candidates(self, grid, shift):
        """Dirty blocks (anchor frame) within this run's lattice."""
        lo_lim, hi_lim = shift, shift + grid.nblocks - 1
        parts = []
        for lo, hi in zip(self.lo, self.hi):
            lo, hi = np.maximum(lo, lo_lim), np.minimum(hi, hi_lim)
            if np.any(hi < lo):
                continue
            axes = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
            parts.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
        if not parts:
            return np.zeros((0, 3), dtype=np.int64)
        blocks = np.concatenate(parts)
        blocks = blocks[np.unique(_block_keys(blocks), return_index=True)[1]]  # sorted, once each
        return blocks[self.contains(blocks)]


def _segment_distance2(p, a, b):
    """Squared distances from points ``p`` (N, 3, or a list of its 3 columns) to the segment ``[a, b]``."""
    e = b - a
    x = [(p[c] if isinstance(p, list) else p[:, c]) - a[c] for c in range(3)]
    t = x[0] * e[0] + x[1] * e[1] + x[2] * e[2]
    t *= 1.0 / max(float(e @ e), 1e-300)
    np.clip(t, 0.0, 1.0, out=t)
    d2 = None
    for c in range(3):
        x[c] -= t * e[c]
        x[c] *= x[c]
        d2 = x[c] if d2 is None else d2 + x[c]
    return d2


def _freeze(mesh):
    for a in [mesh.vertices, mesh.faces, mesh.normals, mesh.edges, mesh.corner_edges,
              *mesh.vertex_attributes.values(), *mesh.face_attributes.values()]:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False


def _copy_mesh(mesh):
    return Mesh(mesh.vertices, mesh.faces, mesh.normals, dict(mesh.vertex_attributes),
                dict(mesh.face_attributes), list(mesh.element_names), mesh.edges, mesh.corner_edges)


def _splice_numbered_edges(om, gone_f, sf, sv, new_faces, new_edges, new_corner):
    """:func:`_splice_edges` for new faces whose sides come numbered (the compiled extraction).

    ``new_edges`` (En, 2, new vertex numbering) and ``new_corner`` (Fn, 3)
    number the new faces' sides: a side whose partner is a new face shares
    its edge, a side along the border of the re-extracted blocks has an
    edge of its own, which must be an old edge that lost one face. So only
    those few are matched by vertex pair, not every side. None as there.
    """
    if om.edges is None or om.corner_edges is None or len(om.corner_edges) != len(om.faces):
        return None
    old_e, old_ce = np.asarray(om.edges), np.asarray(om.corner_edges)
    ids = old_ce[gone_f].ravel()
    if len(ids) and (ids.min() < 0 or ids.max() >= len(old_e)):
        return None
    seen = np.bincount(ids, minlength=len(old_e))[ids]
    if len(seen) and seen.max() > 2:
        return None
    keep_e = np.ones(len(old_e), dtype=bool)
    keep_e[ids[seen == 2]] = False
    half = ids[seen == 1]  # once each: an edge seen once is listed once
    sides = np.bincount(new_corner.ravel(), minlength=len(new_edges))
    if len(sides) != len(new_edges) or (len(sides) and sides.max() > 2):
        return None
    single = np.flatnonzero(sides == 1)
    if len(single) != len(half):
        return None
    half_v = sv.renumber(old_e[half].astype(np.int64), in_place=True)
    if half_v is None:
        return None
    single_v = new_edges[single].astype(np.int64)
    v = np.int64(sv.size)
    hk = half_v.min(axis=1) * v + half_v.max(axis=1)
    sk = single_v.min(axis=1) * v + single_v.max(axis=1)
    ho, so = np.argsort(hk), np.argsort(sk)
    if not np.array_equal(hk[ho], sk[so]) or (len(hk) > 1 and np.any(hk[ho][1:] == hk[ho][:-1])):
        return None  # a border side without its old edge, or two on one vertex pair
    fresh = np.flatnonzero(sides == 2)
    se = _Slots(keep_e, len(fresh), sf.pool)
    local = np.empty(len(new_edges), dtype=np.int64)
    local[single[so]] = half[ho]
    local[fresh] = se.new
    corner = se.renumber(sf.place(old_ce, local[new_corner].astype(old_ce.dtype)), in_place=True)
    edges = sv.renumber(se.place(old_e, new_edges[fresh].astype(old_e.dtype)), in_place=True)
    if corner is None or edges is None:
        return None
    return edges, corner


def _splice_edges(om, keep_f, sf, sv, new_faces, n_vertices):
    """The spliced mesh's ``(edges, corner_edges)`` from the old ones, or None.

    The mesh is closed (every edge on two faces), so an old edge both of
    whose faces were dropped goes; one that lost one face is the edge a new
    face must join; every other side of a new face pairs with another new
    side. Sides are matched by vertex pair among those few, and the new
    edges take the dropped ones' places (:class:`_Slots`). None (the writer
    then rebuilds the edges) when the old mesh had no edges or a side finds
    no partner.
    """
    if om.edges is None or om.corner_edges is None or len(om.corner_edges) != len(om.faces):
        return None
    old_e, old_ce = np.asarray(om.edges), np.asarray(om.corner_edges)  # int32 from Blender
    count = np.bincount(old_ce[np.flatnonzero(~keep_f)].ravel(), minlength=len(old_e))
    if len(count) > len(old_e) or (len(count) and count.max() > 2):
        return None
    gone, half = np.flatnonzero(count == 2), np.flatnonzero(count == 1)
    # the vertex pairs, in the new numbering
    # int64 before the products below (NumPy 1.x would keep int32 and overflow)
    a = new_faces.ravel().astype(np.int64)
    b = new_faces[:, [1, 2, 0]].ravel().astype(np.int64)
    half_v = sv.renumber(old_e[half].astype(np.int64), in_place=True)
    if half_v is None:
        return None
    v = np.int64(n_vertices)
    lo, hi = half_v.min(axis=1), half_v.max(axis=1)
    keys = np.concatenate([lo * v + hi, np.minimum(a, b) * v + np.maximum(a, b)])
    order = np.argsort(keys)
    k = keys[order]
    if len(k) % 2 or not np.array_equal(k[0::2], k[1::2]) or (len(k) > 2 and np.any(k[2::2] == k[1:-1:2])):
        return None  # a side without a partner, or three on one edge
    first = np.minimum(order[0::2], order[1::2])  # an old edge (index < n_half) first
    second = np.maximum(order[0::2], order[1::2])
    n_half = len(half)
    if np.any(second < n_half):
        return None  # two old edges on one vertex pair
    joins = first < n_half  # a new side joining an old edge
    keep_e = np.ones(len(old_e), dtype=bool)
    keep_e[gone] = False
    fresh_pairs = ~joins
    se = _Slots(keep_e, int(fresh_pairs.sum()), sf.pool)
    side_edge = np.empty(len(a), dtype=np.int64)
    side_edge[second[joins] - n_half] = half[first[joins]]
    side_edge[first[fresh_pairs] - n_half] = se.new
    side_edge[second[fresh_pairs] - n_half] = se.new
    new_edges = np.stack([a[first[fresh_pairs] - n_half], b[first[fresh_pairs] - n_half]], axis=1)
    corner = se.renumber(sf.place(old_ce, side_edge.reshape(-1, 3).astype(old_ce.dtype)), in_place=True)
    edges = sv.renumber(se.place(old_e, new_edges.astype(old_e.dtype)), in_place=True)
    if corner is None or edges is None:
        return None
    return edges, corner


