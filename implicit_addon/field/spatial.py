"""Spatial culling: which points (or boxes) touch which element boxes.

Every skeletal primitive has a compact (or truncated) support, so a field
sum over ``M`` elements at ``N`` points needs only the (point, element)
pairs where the point lies in the element's support box. This module finds
those pairs with a uniform hash grid, fully vectorized (no Python loop over
points or elements):

1. pick a cell size ``c`` close to the typical element box size;
2. expand every element box into the grid cells it overlaps
   (``(cell key, element)`` pairs, sorted by key);
3. look every point's cell key up in that sorted table (``searchsorted``);
4. keep the pairs whose point is really inside the element box.

The cost is ``O((N + P) log P)`` for ``P`` cell/element pairs, independent
of ``N * M``.
"""

import numpy as np

_EMPTY = np.zeros(0, dtype=np.int64)


def candidate_pairs(points, lo, hi, cell_size=None):
    """Every ``(point, element)`` pair with the point inside the element box.

    Parameters
    ----------
    points : array_like (N, 3)
        Query points. Non-finite points match nothing.
    lo, hi : array_like (M, 3)
        Closed element boxes ``lo <= p <= hi``; a box with ``lo > hi`` on
        any axis is empty and matches nothing.
    cell_size : float, optional
        Hash-grid cell size; default: a third of the median element box
        size, grown until the number of (cell, element) pairs stays bounded.

    Returns
    -------
    point_idx, elem_idx : ndarray (K,) int64
        The pairs, sorted by point index (then by element index).

    See Also
    --------
    BoxIndex : the same query against boxes indexed once, for repeated use.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return _EMPTY, _EMPTY
    return BoxIndex(lo, hi, cell_size, n_points=len(p)).query(p)


class BoxIndex:
    """A uniform hash grid over element boxes, built once, queried many times.

    ``BoxIndex(lo, hi).query(points)`` is :func:`candidate_pairs`.
    """

    def __init__(self, lo, hi, cell_size=None, n_points=0):
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        if lo.shape != hi.shape:
            raise ValueError(f"lo and hi must have the same shape, got {lo.shape} and {hi.shape}")
        valid = np.all(hi >= lo, axis=1) & np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        self.empty = not valid.any()
        if self.empty:
            return
        elems = np.flatnonzero(valid)
        elo, ehi = lo[elems], hi[elems]
        origin = elo.min(axis=0)
        top = ehi.max(axis=0)
        c = _cell_size(elo, ehi, n_points, origin, top, cell_size)
        ilo = np.floor((elo - origin) / c).astype(np.int64)
        ihi = np.floor((ehi - origin) / c).astype(np.int64)
        dims = ihi.max(axis=0) + 1
        counts = ihi - ilo + 1
        per_elem = counts.prod(axis=1)
        # (cell key, element) table: each element expanded into its cells.
        owner = np.repeat(np.arange(len(elems)), per_elem)
        local = np.arange(len(owner)) - np.repeat(np.cumsum(per_elem) - per_elem, per_elem)
        cz = counts[owner, 2]
        cy = counts[owner, 1]
        iz = local % cz
        iy = (local // cz) % cy
        ix = local // (cz * cy)
        base = ilo[owner]
        keys = ((ix + base[:, 0]) * dims[1] + (iy + base[:, 1])) * dims[2] + (iz + base[:, 2])
        order = np.argsort(keys, kind="stable")
        self.keys = keys[order]
        self.owner = owner[order]
        self.elems, self.origin, self.top, self.c, self.dims = elems, origin, top, c, dims
        self.ecols = ([np.ascontiguousarray(elo[:, a]) for a in range(3)],
                      [np.ascontiguousarray(ehi[:, a]) for a in range(3)])
        ncells = int(np.prod(dims))
        self.directory = None
        if ncells <= 4 * len(self.keys) + 4 * max(n_points, 65536):
            # Dense cell directory: O(1) lookups.
            count = np.bincount(self.keys, minlength=ncells)
            self.directory = (np.cumsum(count) - count, count)

    def query(self, points):
        """``(point_idx, elem_idx)`` of every point inside an element box."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.empty or len(p) == 0:
            return _EMPTY, _EMPTY
        inside = np.all((p >= self.origin) & (p <= self.top), axis=1)
        pts = np.flatnonzero(inside)
        if len(pts) == 0:
            return _EMPTY, _EMPTY
        dims = self.dims
        pc = np.minimum(np.floor((p[pts] - self.origin) / self.c).astype(np.int64), dims - 1)
        pkey = (pc[:, 0] * dims[1] + pc[:, 1]) * dims[2] + pc[:, 2]
        if self.directory is not None:
            start, count = self.directory
            left, n = start[pkey], count[pkey]
        else:
            left = np.searchsorted(self.keys, pkey, side="left")
            n = np.searchsorted(self.keys, pkey, side="right") - left
        # Expand and test in chunks of points so the candidate list stays
        # bounded in memory however much the boxes overlap.
        total = np.cumsum(n)
        pcols = [np.ascontiguousarray(p[:, a]) for a in range(3)]
        out_p, out_e = [], []
        start = 0
        while start < len(pts):
            base = total[start - 1] if start else 0
            stop = max(int(np.searchsorted(total, base + _CHUNK, side="right")), start + 1)
            pi, ei = _expand(pcols, pts[start:stop], left[start:stop], n[start:stop], self.owner, self.ecols)
            out_p.append(pi)
            out_e.append(ei)
            start = stop
        point_idx = np.concatenate(out_p)
        e = np.concatenate(out_e)
        return point_idx, self.elems[e]


#: Candidate pairs expanded at once (bounds the working memory).
_CHUNK = 4_000_000


def _expand(pcols, pts, left, n, owner, ecols):
    point_idx = np.repeat(pts, n)
    pos = np.arange(len(point_idx)) - np.repeat(np.cumsum(n) - n, n) + np.repeat(left, n)
    e = owner[pos]
    # Exact test (a cell is coarser than a box), one contiguous axis at a time.
    keep = None
    for axis in range(3):
        q = pcols[axis][point_idx]
        k = q >= ecols[0][axis][e]
        k &= q <= ecols[1][axis][e]
        keep = k if keep is None else keep & k
    # Sorted by point (np.repeat of sorted points) and, within a point, by
    # element (a stable sort kept the element order per cell).
    return point_idx[keep], e[keep]


def _cell_size(elo, ehi, n_points, origin, top, cell_size):
    """Cell size: typical element size, grown while the cell table explodes."""
    span = float(np.max(top - origin))
    if cell_size is not None:
        c = float(cell_size)
        if not (c > 0 and np.isfinite(c)):
            raise ValueError("cell_size must be > 0")
    else:
        # A third of the typical box size: a point's cell then holds few boxes
        # that miss it, and a box spans only a few cells.
        ext = (ehi - elo).max(axis=1)
        c = 0.3 * float(np.median(ext))
        if not c > 0:
            c = max(float(ext.max()), span / 64.0, 1e-12)
    limit = max(64 * len(elo), 4 * n_points, 65536)
    for _ in range(64):
        dims = np.floor((top - origin) / c) + 1
        cells = np.prod(np.floor(ehi / c) - np.floor(elo / c) + 2, axis=1).sum()
        if cells <= limit and np.prod(dims) < 2.0**62:
            break
        c *= 2.0
    return c


def box_pairs(lo_a, hi_a, lo_b, hi_b):
    """Every pair ``(i, j)`` of overlapping closed boxes ``A_i`` and ``B_j``.

    Uses :func:`candidate_pairs` on the centers of the ``A`` boxes against
    the ``B`` boxes grown by the largest half-size of the ``A`` boxes, then
    an exact overlap test. Efficient when the ``A`` boxes have similar sizes
    (grid blocks).

    Returns
    -------
    a_idx, b_idx : ndarray (K,) int64
    """
    lo_a = np.asarray(lo_a, dtype=np.float64).reshape(-1, 3)
    hi_a = np.asarray(hi_a, dtype=np.float64).reshape(-1, 3)
    lo_b = np.asarray(lo_b, dtype=np.float64).reshape(-1, 3)
    hi_b = np.asarray(hi_b, dtype=np.float64).reshape(-1, 3)
    if len(lo_a) == 0 or len(lo_b) == 0:
        return _EMPTY, _EMPTY
    half = 0.5 * (hi_a - lo_a)
    grow = np.maximum(half.max(axis=0), 0.0)
    ai, bj = candidate_pairs(0.5 * (lo_a + hi_a), lo_b - grow, hi_b + grow)
    keep = np.all((lo_a[ai] <= hi_b[bj]) & (hi_a[ai] >= lo_b[bj]), axis=1)
    keep &= np.all(hi_a[ai] >= lo_a[ai], axis=1)
    return ai[keep], bj[keep]


def lattice_grid(lo, hi, max_cells=1 << 24):
    """Boxes that are cells of one regular grid, as ``(origin, step, cells, dims)``, or None.

    ``cells`` (N, 3) int64 are the boxes' grid indices (``lo = origin +
    cells * step``, every box ``step`` wide on every axis), ``dims`` the
    grid's extent from ``origin`` (the lowest box corner); None when the
    boxes are not such a grid or the grid would exceed ``max_cells``.
    """
    size = hi - lo
    step = size[0]
    if not (np.all(step > 0) and np.all(np.isfinite(step)) and np.all(np.abs(size - step) <= 1e-9 * step)):
        return None
    origin = lo.min(axis=0)
    g = np.rint((lo - origin) / step)
    if np.any(np.abs(origin + g * step - lo) > 1e-9 * step):
        return None
    g = g.astype(np.int64)
    dims = g.max(axis=0) + 1
    if float(np.prod(dims.astype(np.float64))) > max_cells:
        return None
    return origin, step, g, dims


def lattice_box_pairs(lo_a, hi_a, lo_b, hi_b, max_cells=1 << 24):
    """:func:`box_pairs` for ``A`` boxes that are cells of one regular grid.

    The polygonizer's blocks all have one size and lie on a lattice, so
    instead of hashing, each ``B`` box's range of grid cells is computed
    by integer arithmetic, enumerated, and looked up in a dense table of
    the ``A`` cells; the same exact closed-box test as :func:`box_pairs`
    then removes the range ends that only come close. Returns ``None`` when
    the ``A`` boxes are not such a grid (or its table would exceed
    ``max_cells``), so the caller can fall back to :func:`box_pairs`.

    Returns
    -------
    a_idx, b_idx : ndarray (K,) int64 or None
        The same pairs as :func:`box_pairs`, grouped by ``B`` box (order
        otherwise unspecified).
    """
    lo_a = np.asarray(lo_a, dtype=np.float64).reshape(-1, 3)
    hi_a = np.asarray(hi_a, dtype=np.float64).reshape(-1, 3)
    lo_b = np.asarray(lo_b, dtype=np.float64).reshape(-1, 3)
    hi_b = np.asarray(hi_b, dtype=np.float64).reshape(-1, 3)
    if len(lo_a) == 0 or len(lo_b) == 0:
        return _EMPTY, _EMPTY
    grid = lattice_grid(lo_a, hi_a, max_cells)
    if grid is None:
        return None
    origin, step, g, dims = grid
    table = np.full(tuple(dims), -1, dtype=np.int64)
    table[g[:, 0], g[:, 1], g[:, 2]] = np.arange(len(g))
    # Cell g meets the closed box [lo_b, hi_b] iff (lo_b - o)/s - 1 <= g <= (hi_b - o)/s;
    # the range is widened against rounding, the exact test below trims it.
    if not (np.all(np.isfinite(lo_b)) and np.all(np.isfinite(hi_b))):
        return None
    i0 = np.floor((lo_b - origin) / step) - 1
    i1 = np.floor((hi_b - origin) / step + 1e-6)
    i0 = np.maximum(i0, 0)
    i1 = np.minimum(i1, dims - 1)
    ok = np.all(i1 >= i0, axis=1)
    bsel = np.flatnonzero(ok)
    i0 = i0[bsel].astype(np.int64)
    span = i1[bsel].astype(np.int64) - i0 + 1
    tot = span[:, 0] * span[:, 1] * span[:, 2]
    if tot.sum() == 0:
        return _EMPTY, _EMPTY
    bj = np.repeat(np.arange(len(bsel)), tot)
    r = np.arange(len(bj)) - np.repeat(np.cumsum(tot) - tot, tot)
    syz = (span[:, 1] * span[:, 2])[bj]
    sz = span[:, 2][bj]
    ix = i0[bj, 0] + r // syz
    rem = r % syz
    iy = i0[bj, 1] + rem // sz
    iz = i0[bj, 2] + rem % sz
    ai = table[ix, iy, iz]
    hit = ai >= 0
    ai, bj = ai[hit], bsel[bj[hit]]
    keep = np.all((lo_a[ai] <= hi_b[bj]) & (hi_a[ai] >= lo_b[bj]), axis=1)
    return ai[keep], bj[keep]


def lattice_coords(origins, step, n):
    """World coordinates of block lattices, identical for shared lattice points.

    Blocks ``origins[b] + step * (i, j, k)`` of a polygonizer lattice share
    their face samples with their neighbours; computing ``origin + step * i``
    directly rounds differently in the two blocks, which can flip the sign
    of a sample right at the threshold and crack the mesh. Here the origin
    is snapped to the nearest half-integer multiple of ``step`` and each
    coordinate is ``step * (k + i)``, with ``k + i`` exact, so a lattice
    point gets the very same float64 coordinate in every block.

    Returns
    -------
    ndarray (B, 3, n) float64
        ``out[b, axis, i]``.
    """
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    k = np.rint(2.0 * origins / step) / 2.0
    return (k[:, :, None] + np.arange(n)) * step
