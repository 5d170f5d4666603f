"""Incremental re-meshing after an edit: the viewport's path.

When an artist drags one metaball, Blender re-tessellates the whole
metaball object. But the field of a sum of compactly supported balls
(seed 001, "Blobby Molecules" / "Soft Objects": ``F = sum w_i k(r_i / R_i)``
with ``k = 0`` beyond ``R_i``) changes only inside the supports of the balls
that changed. Every lattice block those supports do not touch keeps its
samples, and with them its crossing edges, its vertices (position, normal,
color: all are read from the field inside the block) and its triangles.

:class:`Remesher` keeps the previous run's blocks, samples and mesh. On the
next call it finds the changed balls, marks the blocks their old and new
supports touch as *dirty*, re-samples only those, re-extracts them together
with the blocks just below them (whose cells use vertices that dirty blocks
own, :mod:`.marching`), and splices the result into the kept part of the old
mesh. The mesh is the one :func:`.polygonize.polygonize` makes from scratch:
the same vertices (to the last bit, or within float rounding of the
lattice frame: 1e-15) and the same triangles, in another order.

Anything it cannot show to be local takes the full path and says why in
``mesh.stats["remesh_reason"]``: a root other than one ``Balls`` node (or a
sum of one), a changed threshold, kernel, voxel size, meshing box, ball
count or names, a mesher other than NumPy, or an edit touching most blocks.
"""

import time
from dataclasses import dataclass

import numpy as np

from .balls import Balls
from .blends import Sum
from .marching import CORNER_OFFSETS, extract_blocks
from .mesh import Mesh
from .polygonize import (
    BLOCK,
    DEFAULT_BUDGET,
    Lattice,
    _domain,
    _finish,
    _pick_mesher,
    _vertex_data,
    _voxel,
    mesh_blocks,
    polygonize,
)

#: Lattice coordinates relative to the first run's frame are keyed within +-OFFSET.
OFFSET = 1 << 19
_SPAN = 2 * OFFSET
#: Above this share of dirty blocks the full path is cheaper.
MAX_DIRTY_FRACTION = 0.5


@dataclass
class _State:
    settings: tuple
    signature: tuple
    balls: dict
    anchor: np.ndarray  # lattice index of the frame's point 0 (multiple of BLOCK)
    block_keys: np.ndarray  # (B,) sorted
    blocks: np.ndarray  # (B, 3) block coords in the anchor frame, in key order
    values: np.ndarray  # (B, n, n, n) samples, in key order
    mesh: Mesh
    face_block: np.ndarray  # (F,) row of ``blocks`` whose cell made the face
    # The vertex index: made on first use (an animation that re-meshes
    # everything each frame never needs it), from ``vertex_edges``.
    vertex_edges: np.ndarray = None  # (V, 4) lattice edges (anchor frame points + axis)
    vertex_owner: np.ndarray = None  # (V,) row of ``blocks`` owning the vertex's edge, -1 if not active
    vertex_keys: np.ndarray = None  # (V,) key of the vertex's lattice edge
    sorted_keys: np.ndarray = None  # vertex_keys, sorted
    sorted_ids: np.ndarray = None  # vertex of each sorted key

    def index(self):
        if self.vertex_keys is None:
            self.vertex_keys = _edge_keys(self.vertex_edges)
            self.sorted_ids = np.argsort(self.vertex_keys, kind="stable")
            self.sorted_keys = self.vertex_keys[self.sorted_ids]
            self.vertex_owner = _owner_rows(self.block_keys, self.vertex_edges)
            self.vertex_edges = None
        return self


class Remesher:
    """Polygonize a model again and again, redoing only what an edit changed.

    ``Remesher().polygonize(model, ...)`` takes the arguments of
    :func:`.polygonize.polygonize` and returns the same surface; between
    calls it keeps about 40 bytes per lattice sample of the active blocks
    plus the mesh. ``mesh.stats["remesh"]`` says which path ran:
    ``"full"``, ``"incremental"`` or ``"unchanged"``. The arrays of a
    returned mesh are shared with the next call's state and made read-only:
    copy them before changing them in place.
    """

    def __init__(self):
        self._state = None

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
        box = _domain(model, bounds)
        if box is None:
            self._state = None
            return _finish(Mesh.empty(), {"remesh": "full", "remesh_reason": "empty domain"},
                           "numpy", None, t_start)
        h = _voxel(box, voxel_size, resolution)
        grid = Lattice(box, h)
        grid.check_size(budget)
        balls = _balls_of(model)
        settings = (h, _bounds_key(bounds), float(model.threshold), bool(attributes), bool(curvature), budget)
        signature = _signature(balls)
        old = self._state
        self._state = None  # a failure below must not leave a stale state
        reason = _mismatch(old, settings, signature, grid)
        if reason:
            mesh, state = _full(model, grid, bounds, attributes, curvature, budget, settings, signature)
            mesh.stats.update(remesh="full", remesh_reason=reason)
        else:
            mesh, state, reason = _incremental(old, model, grid, bounds, balls, attributes, curvature, budget)
            if state is None:
                mesh, state = _full(model, grid, bounds, attributes, curvature, budget, settings, signature)
                mesh.stats.update(remesh="full", remesh_reason=reason)
        self._state = state
        return _finish(mesh, mesh.stats, "numpy", h, t_start)


# -- eligibility ----------------------------------------------------------------

def _balls_of(model):
    root = model.root
    if isinstance(root, Sum) and len(root.children) == 1:
        root = root.children[0]
    return root if isinstance(root, Balls) else None


def _unsupported(model, mesher, adaptivity, budget):
    if _pick_mesher(mesher) != "numpy":
        return f"mesher {_pick_mesher(mesher)!r} (only the NumPy mesher re-meshes incrementally)"
    if float(adaptivity) != 0.0:
        return "adaptivity"
    if budget <= 0:
        return "budget"
    if _balls_of(model) is None:
        return "the root is not a Balls node (or a sum of one)"
    return ""


def _bounds_key(bounds):
    if bounds is None:
        return None
    try:
        lo, hi = (bounds.lo, bounds.hi) if hasattr(bounds, "lo") else bounds
        return tuple(float(x) for x in np.ravel([lo, hi]))
    except (TypeError, ValueError):
        return ("invalid", repr(bounds))


def _signature(balls):
    k = balls.kernel
    return (type(balls).__name__, k.name, repr(sorted(k.params().items())), float(balls.iso),
            len(balls.centers), balls.linear is None, tuple(balls.names))


def _arrays(balls):
    out = {"centers": balls.centers, "radii": balls.radii, "weights": balls.weights,
           "colors": balls.colors, "materials": balls.materials}
    if balls.linear is not None:
        out["linear"] = balls.linear.reshape(len(balls.centers), -1)
    return {k: np.array(v, copy=True) for k, v in out.items()}


def _mismatch(old, settings, signature, grid):
    if old is None:
        return "first run"
    if old.settings != settings:
        return "voxel size, meshing box, threshold or outputs changed"
    if old.signature != signature:
        return "kernel, ball count or names changed"
    rel = grid.g0 - old.anchor
    if np.any(np.abs(rel) + grid.shape > OFFSET - 2 * BLOCK):
        return "the model moved too far from where it was first meshed"
    if len(old.block_keys) == 0:
        return "the previous mesh was empty"
    return ""


# -- the two paths ----------------------------------------------------------------

def _full(model, grid, bounds, attributes, curvature, budget, settings, signature):
    stats = {}
    t0 = time.perf_counter()
    blocks, _ = grid.cull(model, budget)
    stats.update(active_blocks=len(blocks), seconds_cull=time.perf_counter() - t0)
    t0 = time.perf_counter()
    values = grid.sample(model, blocks, clamp=bounds is not None)
    stats["seconds_sample"] = time.perf_counter() - t0
    if len(blocks):
        mesh, ex = mesh_blocks(model, grid, blocks, values, attributes, curvature, stats, details=True)
        edges, face_block = ex.vertex_edges, ex.face_blocks
    else:
        mesh = Mesh.empty()
        edges, face_block = np.zeros((0, 4), np.int64), np.zeros(0, np.int64)
    mesh.stats.update(stats)
    anchor = grid.g0.copy()
    keys = _block_keys(blocks)
    order = np.argsort(keys)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    state = _State(settings, signature, _arrays(_balls_of(model)), anchor, keys[order], blocks[order],
                   values[order], mesh, rank[face_block], vertex_edges=edges)
    _freeze(mesh)
    return mesh, state


def _incremental(old, model, grid, bounds, balls, attributes, curvature, budget):
    """``(mesh, state, "")``, or ``(None, None, reason)`` for the full path."""
    stats = {}
    new = _arrays(balls)
    changed = np.zeros(len(balls.centers), dtype=bool)
    for k, v in new.items():
        a = old.balls[k]
        changed |= (a != v).reshape(len(v), -1).any(axis=1)
    if not changed.any():
        mesh = _copy_mesh(old.mesh)
        mesh.stats.update(remesh="unchanged", active_blocks=len(old.block_keys))
        return mesh, _replace_mesh(old, mesh), ""
    frame = old.anchor
    shift = (grid.g0 - frame) // BLOCK  # this run's blocks, in the anchor frame
    dirty_boxes = _dirty_boxes(old.balls, new, changed, balls, grid.h, frame)

    # Clean blocks keep their field, so they stay active exactly where they
    # were; only blocks in the dirty ranges are culled again.
    t0 = time.perf_counter()
    dirty_old = _in_boxes(old.blocks, dirty_boxes)
    candidates = _blocks_in(dirty_boxes, grid, shift)
    if len(candidates) > MAX_DIRTY_FRACTION * max(len(old.blocks), 1) * 2:
        return None, None, "the edit touches most blocks"
    found = candidates[_straddles(model, grid, candidates - shift)]
    blocks = np.concatenate([old.blocks[~dirty_old], found])
    keys = _block_keys(blocks)
    order = np.argsort(keys)
    keys, blocks = keys[order], blocks[order]
    dirty_new = _in_boxes(blocks, dirty_boxes)
    stats.update(active_blocks=len(blocks), seconds_cull=time.perf_counter() - t0)
    if dirty_new.sum() > MAX_DIRTY_FRACTION * max(len(blocks), 1):
        return None, None, "the edit touches most blocks"
    redo = dirty_new.copy()
    for off in CORNER_OFFSETS[1:]:
        redo |= _in_boxes(blocks + off, dirty_boxes)
    stats.update(dirty_blocks=int(dirty_new.sum()), remeshed_blocks=int(redo.sum()))

    # Samples: fresh for dirty blocks, kept for the rest.
    t0 = time.perf_counter()
    values = np.empty((len(blocks),) + old.values.shape[1:], dtype=old.values.dtype)
    clean_rows = np.flatnonzero(~dirty_new)
    values[clean_rows] = old.values[np.searchsorted(old.block_keys, keys[clean_rows])]
    fresh = np.flatnonzero(dirty_new)
    if len(fresh):
        values[fresh] = grid.sample(model, blocks[fresh] - shift, clamp=bounds is not None)
    stats["seconds_sample"] = time.perf_counter() - t0

    # Re-extract the redo blocks; vertices on clean-owned edges are the old ones.
    t0 = time.perf_counter()
    old.index()
    rows = np.flatnonzero(redo)
    ex = extract_blocks(values[rows], blocks[rows], BLOCK, details=True)
    owner_dirty = _in_boxes(ex.vertex_edges[:, :3] // BLOCK, dirty_boxes)
    ekeys = _edge_keys(ex.vertex_edges)
    at = np.minimum(np.searchsorted(old.sorted_keys, ekeys), max(len(old.sorted_keys) - 1, 0))
    found = (~owner_dirty) & (old.sorted_keys[at] == ekeys) if len(old.sorted_keys) else ~owner_dirty & False
    reuse = np.where(found, old.sorted_ids[at] if len(old.sorted_ids) else 0, -1)

    # Splice: old vertices not owned by dirty blocks, old faces not made by redone ones.
    keep_v = _kept_vertices(old, dirty_old, dirty_boxes)
    drop_block = dirty_old.copy()
    drop_block[np.searchsorted(old.block_keys, keys[rows][np.isin(keys[rows], old.block_keys)])] = True
    keep_f = ~drop_block[old.face_block]
    n_keep = int(keep_v.sum())
    old_to_new = np.full(len(old.mesh.vertices), -1, dtype=np.int64)
    old_to_new[keep_v] = np.arange(n_keep)
    is_new = reuse < 0
    r_to_new = np.empty(len(ex.vertices), dtype=np.int64)
    r_to_new[is_new] = n_keep + np.arange(int(is_new.sum()))
    r_to_new[~is_new] = old_to_new[reuse[~is_new]]
    if len(r_to_new) and r_to_new.min() < 0:
        return None, None, "a reused vertex was dropped"
    kept_faces = old_to_new[old.mesh.faces[keep_f]]
    if len(kept_faces) and kept_faces.min() < 0:
        return None, None, "a kept face lost a vertex"
    faces = np.concatenate([kept_faces, r_to_new[ex.faces]])
    stats["seconds_extract"] = time.perf_counter() - t0

    # Per-vertex data of the new vertices only (the kept ones read clean blocks).
    t0 = time.perf_counter()
    fresh_mesh = Mesh(grid.to_world(ex.vertices[is_new], frame), np.zeros((0, 3), np.int64))
    _new_vertex_data(model, balls, grid, fresh_mesh, rows, fresh, ex.vertex_blocks[is_new],
                     blocks - shift, attributes, curvature)
    om = old.mesh
    mesh = Mesh(np.concatenate([om.vertices[keep_v], fresh_mesh.vertices]), faces,
                np.concatenate([om.normals[keep_v], fresh_mesh.normals]))
    for name, a in om.vertex_attributes.items():
        extra = fresh_mesh.vertex_attributes.get(name)
        if extra is None:  # no new vertex
            extra = np.zeros((0,) + a.shape[1:], dtype=a.dtype)
        mesh.vertex_attributes[name] = np.concatenate([a[keep_v], extra])
    mesh.element_names = list(fresh_mesh.element_names or om.element_names)
    if attributes:
        m = mesh.vertex_attributes["material"][faces]
        mesh.face_attributes["material"] = np.where(m[:, 1] == m[:, 2], m[:, 1], m[:, 0])
    stats["seconds_attributes"] = time.perf_counter() - t0
    stats.update(remesh="incremental", remesh_reason="")
    mesh.stats.update(stats)

    # The next call's state, blocks in key order.
    old_rank = np.full(len(old.block_keys), -1, dtype=np.int64)
    kept_blocks = ~dirty_old
    old_rank[kept_blocks] = np.searchsorted(keys, old.block_keys[kept_blocks])
    face_block = np.concatenate([old_rank[old.face_block[keep_f]], rows[ex.face_blocks]])
    new_edges = ex.vertex_edges[is_new]
    owner = np.full(n_keep, -1, dtype=np.int64)
    kept_owner = old.vertex_owner[keep_v]
    owned = kept_owner >= 0
    owner[owned] = old_rank[kept_owner[owned]]
    owner = np.concatenate([owner, _owner_rows(keys, new_edges)])
    vkeys = np.concatenate([old.vertex_keys[keep_v], ekeys[is_new]])
    sorted_keys, sorted_ids = _merge_sorted(old, keep_v, old_to_new, ekeys[is_new], n_keep)
    state = _State(old.settings, old.signature, new, frame, keys, blocks, values, mesh, face_block,
                   vertex_owner=owner, vertex_keys=vkeys, sorted_keys=sorted_keys, sorted_ids=sorted_ids)
    _freeze(mesh)
    return mesh, state, ""


# -- helpers ------------------------------------------------------------------------

def _block_keys(blocks):
    x = np.asarray(blocks, dtype=np.int64) + OFFSET // BLOCK
    span = _SPAN // BLOCK
    return (x[:, 0] * span + x[:, 1]) * span + x[:, 2]


def _edge_keys(edges):
    x = edges[:, :3] + OFFSET
    return ((x[:, 0] * _SPAN + x[:, 1]) * _SPAN + x[:, 2]) * 3 + edges[:, 3]


def _key_points(keys):
    """Lattice points (anchor frame) of edge keys: the inverse of :func:`_edge_keys`."""
    p = keys // 3
    z = p % _SPAN
    p //= _SPAN
    return np.stack([p // _SPAN, p % _SPAN, z], axis=1) - OFFSET


def _owner_rows(block_keys, edges):
    """Row of ``block_keys`` (sorted) owning each vertex's lattice edge, -1 if none."""
    owner_keys = _block_keys(edges[:, :3] // BLOCK)
    if len(block_keys) == 0:
        return np.full(len(owner_keys), -1, dtype=np.int64)
    at = np.minimum(np.searchsorted(block_keys, owner_keys), len(block_keys) - 1)
    return np.where(block_keys[at] == owner_keys, at, -1)


def _merge_sorted(old, keep_v, old_to_new, new_keys, n_keep):
    """Sorted edge keys of the spliced mesh, from the old sorted ones (no full sort)."""
    alive = keep_v[old.sorted_ids]
    ka, ia = old.sorted_keys[alive], old_to_new[old.sorted_ids[alive]]
    order = np.argsort(new_keys, kind="stable")
    kb, ib = new_keys[order], n_keep + order
    at = np.searchsorted(ka, kb) + np.arange(len(kb))
    keys = np.empty(len(ka) + len(kb), dtype=np.int64)
    ids = np.empty(len(keys), dtype=np.int64)
    rest = np.ones(len(keys), dtype=bool)
    rest[at] = False
    keys[at], ids[at] = kb, ib
    keys[rest], ids[rest] = ka, ia
    return keys, ids


def _blocks_in(boxes, grid, shift):
    """Blocks (anchor frame) in the union of block ranges, within this run's lattice."""
    lo_lim, hi_lim = shift, shift + grid.nblocks - 1
    parts = []
    for lo, hi in boxes:
        lo, hi = np.maximum(lo, lo_lim), np.minimum(hi, hi_lim)
        if np.any(hi < lo):
            continue
        axes = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
        parts.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
    if not parts:
        return np.zeros((0, 3), dtype=np.int64)
    return np.unique(np.concatenate(parts), axis=0)


def _straddles(model, grid, coords):
    """Level-0 test of :meth:`.polygonize.Lattice.cull` on blocks (this run's frame)."""
    if len(coords) == 0:
        return np.zeros(0, dtype=bool)
    T = model.threshold
    eps = 1e-5 * (abs(T) + 1.0)
    lo = grid.block_lo(coords)
    hi = lo + BLOCK * grid.h
    fmin, fmax = model.root.interval(lo, hi)
    keep = (fmax >= T - eps) & (fmin <= T + eps)
    full = fmin > T + eps
    meets = np.all((lo <= grid.clip.hi) & (hi >= grid.clip.lo), axis=1)
    within = np.all((lo >= grid.clip.lo) & (hi <= grid.clip.hi), axis=1)
    return meets & (keep | (full & ~within))


def _new_vertex_data(model, balls, grid, mesh, rows, fresh, made_by, blocks, attributes, curvature):
    """Normals and attributes of new vertices, from the pairs of this run's sampling.

    ``made_by`` is the row of ``rows`` (the re-extracted blocks) that made
    each vertex; those made by a freshly sampled block reuse its (block,
    ball) pairs (:meth:`.balls.Balls.evaluate_in_blocks`), the rare others
    (a domain-boundary edge next to a clean block) the general evaluation.
    """
    slot = np.full(int(rows.max()) + 1 if len(rows) else 0, -1, dtype=np.int64)
    slot[fresh] = np.arange(len(fresh))
    point_block = slot[rows[made_by]] if len(made_by) else np.zeros(0, np.int64)
    if len(made_by) == 0 or np.any(point_block < 0) or curvature:
        _vertex_data(model, mesh, attributes, curvature)
        return
    origins = grid.block_lo(blocks[fresh])

    def evaluate(p, sel):
        return balls.evaluate_in_blocks(p, point_block[sel], origins, grid.h, BLOCK + 1,
                                        dtype=np.float32, values=False)

    def accumulate(p, acc):
        balls.accumulate_attributes_in_blocks(p, acc, point_block, origins, grid.h, BLOCK + 1)

    _vertex_data(model, mesh, attributes, curvature, evaluate, accumulate)


def _kept_vertices(old, dirty_old, dirty_boxes):
    keep = np.ones(len(old.vertex_owner), dtype=bool)
    owned = old.vertex_owner >= 0
    keep[owned] = ~dirty_old[old.vertex_owner[owned]]
    stray = np.flatnonzero(~owned)  # on edges of blocks that were not active (domain boundary)
    if len(stray):
        keep[stray] = ~_in_boxes(_key_points(old.vertex_keys[stray]) // BLOCK, dirty_boxes)
    return keep


def _dirty_boxes(old, new, changed, balls, h, frame):
    """Block ranges (anchor frame, inclusive) that a changed ball reaches, before or after."""
    out = []
    for arrays in (old, new):
        rho = arrays["radii"][changed] * balls.kernel.support
        if "linear" in arrays:  # an ellipsoid's box: rho * |row j of its linear map|
            half = rho[:, None] * np.linalg.norm(arrays["linear"][changed].reshape(-1, 3, 3), axis=2)
        else:
            half = np.repeat(rho[:, None], 3, axis=1)
        lo, hi = arrays["centers"][changed] - half, arrays["centers"][changed] + half
        pad = 1e-3 * (hi - lo) + h  # the pairing margin of Balls.block_values, and a voxel
        g_lo = np.floor((lo - pad) / h - 0.5).astype(np.int64) - frame
        g_hi = np.ceil((hi + pad) / h - 0.5).astype(np.int64) - frame
        # a lattice point on a block face belongs to the blocks on both sides
        out.append(np.stack([(g_lo - 1) // BLOCK, g_hi // BLOCK], axis=1))
    return np.concatenate(out)


def _in_boxes(blocks, boxes):
    blocks = np.asarray(blocks)
    hit = np.zeros(len(blocks), dtype=bool)
    for lo, hi in boxes:
        hit |= np.all((blocks >= lo) & (blocks <= hi), axis=1)
    return hit


def _freeze(mesh):
    for a in [mesh.vertices, mesh.faces, mesh.normals, *mesh.vertex_attributes.values(),
              *mesh.face_attributes.values()]:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False


def _copy_mesh(mesh):
    out = Mesh(mesh.vertices, mesh.faces, mesh.normals, dict(mesh.vertex_attributes),
               dict(mesh.face_attributes), list(mesh.element_names))
    return out


def _replace_mesh(state, mesh):
    state.mesh = mesh
    return state
