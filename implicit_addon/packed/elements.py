"""The packed-leaf protocol: a leaf's skeleton as arrays of elements.

Every packable leaf kind describes its skeleton with a subclass of
:class:`Elements`, in world space. What a kind provides:

``leaf`` (E,)
    the leaf (row of the pack's leaf list) each element belongs to;
``support_boxes()``
    per-element world boxes outside which the element adds nothing;
``pair_terms(p, e, gradient)``
    one vectorized pass over (point, element) pairs: the element's
    weighted term (``combine = "sum"``: balls, convolution surfaces) or its
    normalized distance ``s`` (``combine = "min"``: distance surfaces, whose
    leaf field is ``w k(min_e s_e)``), with the gradient;
``block_terms(axes, e, dtype)``
    the same on the whole lattice of a polygonizer block per pair;
``fingerprint()``
    one row per element of everything its field and attributes depend on
    (the re-mesher compares them to find what an edit changed);
``key()``
    what leaves must share to be packed together (kind, kernel, surface).

Optional frames: a kind whose elements live in their own affine frame
(boxes; skeletons under a non-similarity transform) sets ``inv`` (E, 3, 3)
and ``origin`` (E, 3); points are mapped to ``inv (p - origin)`` per pair
and gradients back by ``inv^T`` (:meth:`Elements.local`, :meth:`Elements.to_world`).
"""

import numpy as np

from ..field.spatial import BoxIndex, box_pairs, lattice_box_pairs


class Elements:
    """Elements of one kind, from one or several leaves, in world space.

    Subclasses list their per-element arrays in ``element_fields`` and
    their per-leaf arrays in ``leaf_fields`` (so :meth:`concat` can join
    packs in bulk), keep what all of them share in ``shared`` and compute
    derived arrays in :meth:`derive`.
    """

    #: Short name of the kind (``"points"``, ``"segments"``...).
    kind = ""
    #: How a leaf combines its elements: ``"sum"`` or ``"min"`` (of ``s``).
    combine = "sum"
    #: Attribute elements: one per ``"element"`` (balls) or per ``"leaf"``.
    attribute_unit = "leaf"
    element_fields = ()
    leaf_fields = ()

    def __init__(self, leaf, names, shared, inv=None, origin=None, **arrays):
        self.leaf = np.asarray(leaf, dtype=np.int64)
        self._n_leaves = int(self.leaf[-1]) + 1 if len(self.leaf) else 0
        self.names = list(names)
        self.shared = dict(shared)
        self.inv = inv
        self.origin = origin
        for k, v in arrays.items():
            setattr(self, k, v)
        self.derive()

    # -- what subclasses implement ------------------------------------------
    def derive(self):
        """Compute derived per-element arrays (after construction or :meth:`concat`)."""

    def key(self):
        """Hashable: leaves whose elements share it can be packed together."""
        return (type(self),)

    def support_boxes(self):
        raise NotImplementedError

    def pair_terms(self, p, e, gradient=True):
        raise NotImplementedError

    def block_terms(self, axes, e, dtype):
        """Per pair, the term (``sum``) or ``s^2`` (``min``) on its block's lattice (P, n, n, n).

        The default evaluates :meth:`pair_terms` at the lattice points;
        kinds override it with a separable form.
        """
        n = axes.shape[2]
        g = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 3)
        out = np.empty((len(e), n ** 3), dtype=dtype)
        rows = max(1, 65536 // n ** 3)
        for s0 in range(0, len(e), rows):
            a = axes[s0:s0 + rows]
            pts = np.stack([a[:, c][:, g[:, c]] for c in range(3)], axis=-1).reshape(-1, 3)
            t = self.pair_terms(pts, np.repeat(e[s0:s0 + rows], n ** 3), gradient=False)[0]
            if self.combine == "min":
                t = t * t
            out[s0:s0 + rows] = t.reshape(-1, n ** 3)
        return out.reshape(len(e), n, n, n)

    def fingerprint(self):
        """(E, m) float64: one row per element; equal rows, equal field and attributes."""
        raise NotImplementedError

    # -- shared machinery -------------------------------------------------------
    @property
    def n_elements(self):
        return len(self.leaf)

    @property
    def n_leaves(self):
        return self._n_leaves

    def unit_leaf(self):
        """Leaf of each attribute unit."""
        return self.leaf if self.attribute_unit == "element" else np.arange(self.n_leaves)

    def local(self, p, e):
        """Pair points ``p`` (K, 3) in the frame of their elements ``e``."""
        if self.inv is None:
            return p
        return np.einsum("kij,kj->ki", self.inv[e], p - self.origin[e])

    def rest_coordinates(self, p, e):
        """Rest coordinates (K, 3) of pair points ``p`` for per-element attribute units: the
        point in its element's frame (:meth:`..field.node.Primitive.rest_coordinates`)."""
        return self.local(p, e)

    def to_world(self, g, e):
        """Local gradients of pairs back to world (``inv^T g``)."""
        if self.inv is None or g is None:
            return g
        return np.einsum("kji,kj->ki", self.inv[e], g)

    def block_pairs(self, blo, bhi):
        """(block, element) pairs whose support may reach a block, sorted by block then element.

        ``blo``, ``bhi`` are the blocks' lattice corners. The support boxes
        get a margin far above float32 rounding: an element whose rounded
        term is nonzero at a shared face sample must be paired with every
        block holding that sample, or the blocks' sums would differ.
        """
        bi, ei = grid_pairs(blo, bhi, *self.padded_support())
        if len(bi):
            keep = self.refine_block_pairs(blo, bhi, bi, ei)
            if keep is not None:
                bi, ei = bi[keep], ei[keep]
        order = np.lexsort((ei, bi))
        return bi[order], ei[order]

    def padded_support(self):
        """The support boxes with the margin :meth:`block_pairs` pairs blocks with."""
        slo, shi = self.support_boxes()
        pad = 1e-3 * (shi - slo) + 1e-9 * (1.0 + np.abs(slo) + np.abs(shi))
        return slo - pad, shi + pad

    def dirty_shapes(self, rows):
        """``("boxes", lo, hi)``: world regions outside which elements ``rows`` change no sample,
        no field value and no attribute (their padded support boxes)."""
        lo, hi = self.padded_support()
        return "boxes", lo[rows], hi[rows]

    def refine_block_pairs(self, blo, bhi, bi, ei):
        """Mask of the pairs to keep after the box test (None: keep all)."""
        return None

    @classmethod
    def concat(cls, parts):
        """One element set holding ``parts`` (same :meth:`key`), leaves renumbered in order."""
        parts = list(parts)
        if len(parts) == 1:
            return parts[0]
        first = parts[0]
        offsets = np.cumsum([0] + [p.n_leaves for p in parts[:-1]])
        fields = cls.element_fields + cls.leaf_fields
        arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in fields}
        inv = origin = None
        if any(p.inv is not None for p in parts):
            eye = np.eye(3)
            inv = np.concatenate([p.inv if p.inv is not None else np.broadcast_to(eye, (p.n_elements, 3, 3))
                                  for p in parts])
            origin = np.concatenate([p.origin if p.origin is not None else np.zeros((p.n_elements, 3))
                                     for p in parts])
        leaf = np.concatenate([p.leaf + o for p, o in zip(parts, offsets)])
        names = [n for p in parts for n in p.names]
        return cls(leaf, names, first.shared, inv=inv, origin=origin, **arrays)

    def frame_fingerprint(self):
        """The frames' part of :meth:`fingerprint` (empty without frames)."""
        if self.inv is None:
            return np.zeros((self.n_elements, 0))
        return np.concatenate([self.inv.reshape(-1, 9), self.origin], axis=1)


def grid_pairs(lo, hi, slo, shi):
    """(box, element) pairs: by grid arithmetic for lattice blocks, else hashing."""
    pairs = lattice_box_pairs(lo, hi, slo, shi)
    return box_pairs(lo, hi, slo, shi) if pairs is None else pairs


class PairIndex:
    """The hash grid of an element set's support boxes, built on first use."""

    def __init__(self, elements):
        self.elements = elements
        self._index = None

    def query(self, p):
        if self._index is None:
            self._index = BoxIndex(*self.elements.support_boxes())
        return self._index.query(p)


def runs(keys):
    """Start of every run of equal values in a sorted key array (and the run of each entry)."""
    new = np.r_[True, keys[1:] != keys[:-1]] if len(keys) else np.zeros(0, bool)
    starts = np.flatnonzero(new)
    return starts, np.cumsum(new) - 1


def first_minima(s, starts, run):
    """Per run, the index of its first smallest ``s`` (ties: the first, i.e. lowest element)."""
    mins = np.minimum.reduceat(s, starts)
    hit = np.flatnonzero(s == mins[run])
    return hit[np.r_[True, run[hit][1:] != run[hit][:-1]]]


def rgba(colors, m, what="colors"):
    """(m, 4) float64 colors from (m, 3|4) or one color."""
    a = np.asarray(colors, dtype=np.float64)
    if a.ndim == 1:
        a = np.broadcast_to(a, (m, len(a)))
    if a.shape[0] != m or a.shape[1] not in (3, 4):
        raise ValueError(f"{what} must have shape ({m}, 3) or ({m}, 4)")
    if a.shape[1] == 3:
        a = np.concatenate([a, np.ones((m, 1))], axis=1)
    return np.array(a, dtype=np.float64)


def row(a, value):
    """``value`` in the shape of ``a`` but its first axis (``a``'s dtype), to broadcast against it.

    NumPy 1.x's ``maximum``/``minimum`` against a scalar run 5-7x slower
    than against an array (no SIMD loop for the scalar case); against an
    array broadcast along the first axis they run at full speed.
    """
    return np.full(a.shape[1:] if a.ndim > 1 else a.shape, value, dtype=a.dtype)
