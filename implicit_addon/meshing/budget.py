"""The memory a polygonization will take, estimated from the tree before it is taken.

Every stage of :func:`~.polygonize.polygonize` is checked against the
budget before it allocates (:class:`MemoryPlan`), so a request over the
budget is refused with a :class:`~implicit_addon.errors.BudgetError` that
names the stage and the amount, and nothing large has been allocated:

1. **the elements** (:class:`MemoryPlan` itself): every element costs
   :data:`ELEMENT_BYTES` in a culling, sampling or bounds pass whatever its
   size (its support box, the hash-grid cells it is entered in): a
   two-million-ball scene under a 256 MiB budget is refused from its element
   count, before any box is made;
2. **the model's bounds** (:meth:`MemoryPlan.check_bounds`): a leaf pairs
   its overlapping element boxes (:func:`crowding` counts them from a grid of
   the boxes' centers, clusters included);
3. **the candidate lists of each culling level**
   (:meth:`MemoryPlan.check_level`): the (block, element) pairs a level's
   interval test forms, at most ``prod(extent / block + 3)`` per element
   (more under a warp), capped by the level's blocks per axis;
4. **the samples** (:meth:`MemoryPlan.check_samples`): the active blocks'
   lattice points at the lattice's ``sample_bytes``, with the (block,
   element) pairs of the block fast path or the (point, element) pairs of a
   chunk of points;
5. **the mesh** (:meth:`MemoryPlan.check_mesh`): before extraction, from
   the samples: at most one vertex per lattice edge whose ends differ in
   sign (:func:`crossings`), at :data:`VERTEX_BYTES` each with the (vertex,
   element) pairs of the normals and attributes.

Leaves are evaluated one after the other, so the transient candidate lists
are those of the largest leaf, while the caches the leaves keep (their
(block, element) pairs) add up. The constants are upper bounds measured with
:mod:`tracemalloc` (NumPy registers its buffers with it) on balls (sparse,
dense, clustered), segments, polylines, triangle meshes, convolution
surfaces, CSG and warps (``tests/meshing/test_budget.py`` measures the peaks
again and checks they stay under the estimate). Leaves under a scaling
transform are estimated in their own frame.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import BudgetError

#: Bytes every element costs in a culling, sampling or bounds pass whatever
#: its size (its support box, the hash-grid cells it is entered in).
ELEMENT_BYTES = 4096
#: The same for a point blob (a ball or ellipsoid row of a pack: center, radius, weight, color,
#: material, its support box and bins): about 200 bytes measured with tracemalloc at 10^5
#: and 10^6 blobs, counted with a margin.
POINT_ELEMENT_BYTES = 512
#: Scene types whose elements are point blobs (:data:`POINT_ELEMENT_BYTES` each).
POINT_TYPES = frozenset({"ball", "balls", "ellipsoid"})
#: Bytes per (block, element) candidate pair of a culling or block-sampling pass.
PAIR_BYTES = 160
#: Bytes per (point, element) pair of a point evaluation (samples, normals,
#: attributes): a convolution surface's closed forms take the most.
POINT_PAIR_BYTES = 384
#: Bytes per candidate pair a leaf keeps after a pass (its cached pairs).
CACHED_PAIR_BYTES = 16
#: Bytes per pair of overlapping element boxes (a leaf's bounds test).
BOX_PAIR_BYTES = 80
#: Bytes per mesh vertex: extraction tables, position, normal, color,
#: material, element, and its two faces.
VERTEX_BYTES = 1024
#: Bytes per point and node of a point evaluation (a node's values and
#: gradients, its children's while it combines them), counted for the
#: widest node's children and the nodes on the deepest path.
NODE_POINT_BYTES = 64
#: Bytes per lattice value of a pack's block fill (:func:`..packed.blocks.block_values`) for a
#: distance surface: the pair terms and their temporaries (a convolution surface's closed
#: forms take :data:`POINT_PAIR_BYTES` per value).
PACK_VALUE_BYTES = 48
#: Lattice values a pack's block fill computes at once: ``packed.blocks.CHUNK_VALUES``, times 4
#: where the pairs go innermost (distance surfaces).
PACK_CHUNK_VALUES = 262_144
#: Points the generic sampling evaluates at once (:meth:`.lattice.Lattice.sample`).
EVAL_CHUNK = 200_000
#: Vertices whose normals are evaluated at once (:func:`.vertex_data.vertex_data`).
NORMAL_CHUNK = 262_144
#: A leaf with at most this many elements counts all of them as crowding one point.
_FEW = 64
#: Elements the estimate walks at once (bounds its own memory).
_CHUNK = 1 << 16


def format_bytes(n):
    """``1.5 GiB``, ``640 MiB``, ``830 bytes``: sizes in messages."""
    n = float(n)
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            v = n / size
            return f"{v:.0f} {unit}" if v >= 100 else f"{v:.3g} {unit}"
    return f"{int(n)} bytes"


def _point_leaf(node):
    """Is ``node`` a leaf of point blobs (its pack's elements are ``PointElements``)?"""
    from ..packed.points import PointElements

    f = getattr(node, "packed_elements", None)
    return f is not None and isinstance(f(), PointElements)


@dataclass
class _Leaf:
    """A leaf's element boxes, how far a query box reaches beyond them, and its crowding."""

    lo: np.ndarray
    hi: np.ndarray
    widen: float
    crowd: tuple = None  # (most at a point, typical at a point, typical for a box)
    points: bool = False  # point blobs: their bounds count the boundary blobs' overlaps, no box pairs
    extent: np.ndarray = None  # hi - lo, inf where not finite: computed once, read by every level

    def extents(self):
        if self.extent is None:
            with np.errstate(invalid="ignore", over="ignore"):
                ext = self.hi - self.lo
            self.extent = np.where(np.isfinite(ext), ext, np.inf)
        return self.extent


class MemoryPlan:
    """The budget of one polygonization and the tree's element boxes it is checked with.

    Parameters
    ----------
    model : Model
    grid : Lattice or None
        Its ``h``, ``shape``, ``nblocks``, ``block_size`` (cells per block side) and
        ``sample_bytes`` (working bytes per sampled point); ``None`` until
        the domain is known (:meth:`attach`).
    budget : int
        Bytes.

    Raises
    ------
    BudgetError
        Already the elements alone exceed the budget (checked from the
        element count, before any box is computed).
    """

    def __init__(self, model, grid, budget):
        self.budget = int(budget)
        self.grid = grid
        self.elements = int(model.root.element_count())
        self.widest, self.holding, self.depth = _shape(model.root)
        self.peak = 0  # the largest estimate checked so far (reported in mesh.stats)
        self.element_bytes = _element_bytes(model.root)
        self._check(self.element_bytes, f"the {self.elements} elements of the tree")
        self._leaves = None
        self._pairs = {}  # pairs() by (step, dims, points)
        self.model = model
        self.skeletal, self.closed_forms = _surfaces(model.root)

    def attach(self, grid):
        """Check against the lattice ``grid`` from now on (a plan made before the domain was known)."""
        self.grid = grid
        return self

    # -- what the tree holds --------------------------------------------------
    def leaves(self):
        """Per leaf its element boxes: support boxes where it has them, else its bounds (E times)."""
        if self._leaves is None:
            out = []
            stack = [(self.model.root, 0)]
            while stack:
                node, warps = stack.pop()
                warps += hasattr(node, "preimage_boxes")  # a warp's pre-image boxes outgrow the blocks
                if node.children:
                    stack.extend((c, warps) for c in node.children)
                    continue
                # a box of extent e meets at most e / step + 2 blocks per axis; point packs pair
                # blocks with their support boxes padded by 1e-3 of the extent (2.1 holds it)
                widen = (2.1 if node.type_name in POINT_TYPES else 3.0) + 3.0 * warps
                get = getattr(node, "support_boxes", None)
                if get is not None:
                    lo, hi = get()
                    out.append(_Leaf(np.asarray(lo, np.float64), np.asarray(hi, np.float64), widen,
                                     points=_point_leaf(node)))
                    continue
                b = node.support()
                b = node.bounds(node.iso) if b is None else b
                n = max(1, int(node.element_count()))
                if b is None or b.is_empty:
                    lo, hi = np.full((1, 3), -np.inf), np.full((1, 3), np.inf)
                else:
                    lo, hi = b.lo[None], b.hi[None]
                out.append(_Leaf(np.broadcast_to(lo, (n, 3)), np.broadcast_to(hi, (n, 3)), widen))
            self._leaves = out
        return self._leaves

    def pairs(self, size, dims, points=False):
        """``(total, largest leaf's)`` upper estimates of the (block, element) pairs for blocks of
        ``size`` cells, ``dims`` per axis; with ``points``, of the (lattice point, element) pairs
        (``size`` 1, ``dims`` the points per axis): ``prod(extent / h + 1)`` per element."""
        step = size * self.grid.h
        cap = np.maximum(np.asarray(dims, dtype=np.float64), 1.0)
        key = (float(step), tuple(cap.tolist()), bool(points))
        if key in self._pairs:  # the last culling level and the sampling ask the same
            return self._pairs[key]
        total = most = 0.0
        for leaf in self.leaves():
            n, widen = 0.0, 1.0 if points else leaf.widen
            extent = leaf.extents()
            for s in range(0, len(extent), _CHUNK):
                span = extent[s:s + _CHUNK] / step  # inf stays inf, then the cap
                span += widen
                np.clip(span, 1.0, cap, out=span)
                n += float(np.prod(span, axis=1).sum())
            total, most = total + n, max(most, n)
        self._pairs[key] = (total, most)
        return total, most

    def point_pairs(self, points, per_point):
        """(point, element) pairs of evaluating ``points`` lattice points (or vertices on lattice
        edges, ``per_point`` 3) at once, largest leaf: the fewer of the crowding bound and the
        points each element's box holds."""
        _, in_boxes = self.pairs(1, self.grid.shape + 1, points=True)
        return min(points * self.crowding()[0], per_point * in_boxes)

    def crowding(self):
        """``(at the most crowded point, at a typical point, per element box)``: the largest over the
        leaves of the element boxes that may hold one point (:func:`crowding`)."""
        out = np.zeros(3)
        for leaf in self.leaves():
            if leaf.crowd is None:
                leaf.crowd = crowding(leaf.lo, leaf.hi)
            out = np.maximum(out, leaf.crowd)
        return tuple(float(x) for x in out)

    # -- the checks -------------------------------------------------------------
    def check_bounds(self):
        """Before the model's bounds are computed (a leaf pairs its overlapping element boxes)."""
        # Point blobs' bounds (PointElements.sum_bounds) count only the boundary blobs' overlaps,
        # chunk by chunk, from one bulk binning: no pair per overlapping box (issue 15)
        pairs = 0.0
        for leaf in self.leaves():
            if not leaf.points:
                if leaf.crowd is None:
                    leaf.crowd = crowding(leaf.lo, leaf.hi)
                pairs = max(pairs, len(leaf.lo) * leaf.crowd[2])
        self._check(self.element_bytes + pairs * BOX_PAIR_BYTES,
                    f"bounding {self.elements} elements (about {pairs:.3g} overlapping pairs)")

    def level_need(self, blocks, size, dims):
        """``(bytes, pairs)`` of a culling level testing ``blocks`` blocks of ``size`` cells."""
        total, most = self.pairs(size, dims)
        cap = float(blocks) * max(self.elements, 1)
        total, most = min(total, cap), min(most, cap)
        return self.element_bytes + most * PAIR_BYTES + blocks * 64.0, total

    def check_level(self, blocks, size, dims):
        """Before a culling level tests ``blocks`` blocks of ``size`` cells (``dims`` per axis)."""
        need, pairs = self.level_need(blocks, size, dims)
        self._check(need, f"culling {self.elements} elements against {blocks} blocks (about "
                          f"{pairs:.3g} candidate pairs)")

    def samples_need(self, blocks):
        """``(bytes, pairs)`` of sampling ``blocks`` active blocks."""
        points = blocks * float((self.grid.block_size + 1) ** 3)
        need = points * self.grid.sample_bytes + self.element_bytes
        if getattr(self.model.root, "block_values", None) is not None:
            # the block fast path: (block, element) pairs of the final level, kept by the
            # leaves; an inner node holds its children's lattices at once
            total, most = self.pairs(self.grid.block_size, self.grid.nblocks)
            cap = float(blocks) * max(self.elements, 1)
            total, most = min(total, cap), min(most, cap)
            need += most * PAIR_BYTES + total * CACHED_PAIR_BYTES + points * 4.0 * (self.widest + self.depth)
            if self.skeletal:  # a skeletal pack fills its pairs' lattices a chunk at a time
                per_block = (self.grid.block_size + 1) ** 3
                chunk, each = ((PACK_CHUNK_VALUES, POINT_PAIR_BYTES) if self.closed_forms
                               else (4 * PACK_CHUNK_VALUES, PACK_VALUE_BYTES))
                need += min(total * per_block, chunk + per_block * max(self.elements, 1)) * each
            return need, total
        chunk = min(points, EVAL_CHUNK)  # point evaluation, chunk by chunk, leaf by leaf
        pairs = self.point_pairs(chunk, 1)
        need += pairs * POINT_PAIR_BYTES + chunk * NODE_POINT_BYTES * (self.holding + self.depth)
        return need, pairs

    def check_samples(self, blocks):
        """Before ``blocks`` active blocks are sampled."""
        need, pairs = self.samples_need(blocks)
        self._check(need, f"sampling {blocks} surface blocks (about {pairs:.3g} candidate pairs)")

    def mesh_need(self, blocks, vertices, attributes=True):
        """Bytes of a mesh of ``vertices`` vertices from ``blocks`` blocks, its normals and attributes."""
        samples = blocks * float((self.grid.block_size + 1) ** 3 * 4)  # the float32 samples stay
        v = float(vertices)
        chunk = min(v, NORMAL_CHUNK)
        root = self.model.root
        if getattr(root, "evaluate_in_blocks", None) is not None and (
                not attributes or getattr(root, "accumulate_attributes_in_blocks", None) is not None):
            pairs = 0.0  # the block fast paths reuse the samples' (block, element) pairs, kept already
        else:  # normals chunk by chunk (the most crowded points), attributes at once (typical ones)
            pairs = self.point_pairs(chunk, 3)
            if attributes:
                pairs += min(v * self.crowding()[1], self.point_pairs(v, 3)) * PAIR_BYTES / POINT_PAIR_BYTES
        nodes = chunk * NODE_POINT_BYTES * (self.holding + self.depth)  # values and gradients per chunk
        return samples + v * VERTEX_BYTES + pairs * POINT_PAIR_BYTES + nodes

    def check_mesh(self, values, attributes=True):
        """Before extraction: the mesh the samples ``values`` (B, n, n, n) will make.

        Its vertices are at most the lattice edges whose samples change sign
        (:func:`crossings`; edges on block faces counted twice). Returns that count.
        """
        v = crossings(values)
        self._check(self.mesh_need(len(values), v, attributes),
                    f"a mesh of about {v} vertices from {len(values)} surface blocks")
        return v

    def _check(self, need, what):
        self.peak = max(self.peak, need)
        if need > self.budget:
            raise BudgetError("budget_bytes", f"{what} would need about {format_bytes(need)}, over the "
                              f"memory budget of {format_bytes(self.budget)}; use a larger voxel_size (lower "
                              "resolution), fewer elements, or raise the budget (--budget, budget_bytes, "
                              "Memory Limit)")


def _element_bytes(root):
    """What the tree's elements cost in a pass: :data:`POINT_ELEMENT_BYTES` per point blob,
    :data:`ELEMENT_BYTES` per other element."""
    total, stack = 0, [root]
    while stack:
        node = stack.pop()
        if node.children:
            stack.extend(node.children)
            continue
        per = POINT_ELEMENT_BYTES if node.type_name in POINT_TYPES else ELEMENT_BYTES
        total += per * max(1, int(node.element_count()))
    return total


def _surfaces(root):
    """``(skeletal, convolution)``: does the tree hold skeletal leaves (packed block fills of
    pair terms), and convolution surfaces among them (whose closed forms take the most)?"""
    skeletal = convolution = False
    stack = [root]
    while stack:
        node = stack.pop()
        surface = getattr(node, "surface", None)
        skeletal |= surface is not None
        convolution |= surface == "convolution"
        stack.extend(node.children or ())
    return skeletal, convolution


def _shape(root):
    """``(widest, holding, depth)`` of a tree: the most lattices or point arrays a node holds at
    once (:func:`_width`), the most of a node that holds its children's point values at once (a
    sum adds them one at a time), the most nodes on a root-to-leaf path."""
    widest, holding, depth, stack = 1, 1, 1, [(root, 1)]
    while stack:
        node, d = stack.pop()
        kids = node.children
        width = _width(node)
        widest, depth = max(widest, width), max(depth, d)
        if node.type_name != "sum":
            holding = max(holding, width)
        stack.extend((c, d + 1) for c in kids)
    return widest, holding, depth


def _width(node):
    """The parts a node combines at once: a packing blend's groups (one per pack of leaves of one
    kind, one per other child: :class:`..packed.blend.Groups`), else its children."""
    groups = getattr(node, "groups", None)
    if callable(groups):
        g = groups()
        return len(g.packs) + len(g.singles)
    return len(node.children)


def crowding(lo, hi):
    """``(most, typical, per_box)``: how many of the boxes ``[lo, hi]`` (E, 3) may hold one point.

    The centers of the boxes no larger than twice the 90th percentile
    extent are counted in grids of cells of side ``c / 4`` and ``c / 2``,
    ``c`` the largest of their extents. A box holding a point has its center
    within two ``c / 4`` cells of the point's on every axis: ``most`` is at
    most the largest sum of 5^3 neighbouring cells, ``typical`` the mean of
    that sum over the boxes (the points near an element see about what its
    center sees). Two boxes meet when their centers are within two ``c / 2``
    cells: ``per_box`` is the mean of those 5^3 sums (a bounds test's pairs
    per box). Every larger (or unbounded) box counts as holding every point.
    """
    if len(lo) <= _FEW:
        return (float(len(lo)),) * 3  # all of them: exact enough, and no grid to build per small leaf
    with np.errstate(invalid="ignore", over="ignore"):
        ext = (hi - lo).max(axis=1)
    finite = np.isfinite(ext) & np.all(np.isfinite(lo), axis=1)
    if not finite.any():
        return (float(len(lo)),) * 3
    small = finite & (ext <= 2.0 * float(np.percentile(ext[finite], 90)))
    c = max(float(ext[small].max()), 1e-12)
    big = float(len(lo) - np.count_nonzero(small))
    centers = 0.5 * (lo[small] + hi[small])
    near, weight = _neighbours(centers, 0.25 * c)
    most, typical = float(near.max()), float((near * weight).sum())
    near, weight = _neighbours(centers, 0.5 * c)
    return most + big, typical + big, float((near * weight).sum()) + big


def _neighbours(centers, side):
    """Per occupied cell of side ``side``: the centers within two cells on every axis, and the
    cell's share of all centers."""
    cell = np.floor((centers - centers.min(axis=0)) / side).astype(np.int64)
    dims = cell.max(axis=0) + 5
    keys = ((cell[:, 0] + 2) * dims[1] + cell[:, 1] + 2) * dims[2] + cell[:, 2] + 2
    occupied, count = np.unique(keys, return_counts=True)
    near = np.zeros(len(occupied))
    for dx in range(-2, 3):
        for dy in range(-2, 3):
            for dz in range(-2, 3):
                k = occupied + (dx * dims[1] + dy) * dims[2] + dz
                j = np.minimum(np.searchsorted(occupied, k), len(occupied) - 1)
                near += np.where(occupied[j] == k, count[j], 0)
    return near, count / count.sum()


def crossings(values, chunk=4096):
    """Lattice edges of the blocks ``values`` (B, n, n, n) whose two samples differ in sign.

    An upper bound of the vertices marching cubes makes from them (one per
    such edge; an edge on a block face is counted in both blocks). Counted
    in chunks of blocks, so it takes a few MiB whatever the count.
    """
    total = 0
    for s in range(0, len(values), chunk):
        inside = values[s:s + chunk] > 0
        total += int(np.count_nonzero(inside[:, 1:] != inside[:, :-1]))
        total += int(np.count_nonzero(inside[:, :, 1:] != inside[:, :, :-1]))
        total += int(np.count_nonzero(inside[:, :, :, 1:] != inside[:, :, :, :-1]))
    return total
