"""Vectorized marching cubes over sparse blocks, welded by construction.

The case table is generated, not typed in: for each of the 256 sign
configurations of a cube, every face contributes segments between its
crossing edges, with one fixed rule on ambiguous faces (two diagonal
corners inside): **inside corners are separated** (each is cut off on its
own). The rule depends only on the face's four corners, so the two cubes
sharing a face always agree on it and the mesh has no cracks; every
crossing edge lies on exactly two faces, so the segments close into
cycles, which are oriented so their normal points from the inside
corners to the outside ones and fanned into triangles. This is the
cube-table construction of Bloomenthal's polygonizer ("An implicit surface
polygonizer", Graphics Gems IV, 1994), the same one Blender's metaball
tessellator uses (``mball_tessellate.cc``, ``makecubetable``).

Extraction (:func:`extract_blocks`) works on ``B`` blocks of ``c^3`` cells
sampled on ``(c+1)^3`` lattice points (neighbouring blocks share their face
samples). A vertex is identified by its lattice edge; each edge is owned
by the block holding its origin point in ``[0, c)^3``, so vertex ids are
unique and the output is one welded mesh with no post-hoc merging.
"""

from functools import partial
from typing import NamedTuple

import numpy as np

from .. import jit
from ..jit import threads

#: Fewest blocks whose compiled extraction is split between threads.
EXTRACT_SPLIT = 128
#: Corner ``n`` of a cube sits at offset ``(n & 1, n >> 1 & 1, n >> 2 & 1)``.
CORNER_OFFSETS = np.array([[n & 1, (n >> 1) & 1, (n >> 2) & 1] for n in range(8)], dtype=np.int64)


def _edges():
    edges = []
    for axis in range(3):
        for c in range(8):
            if not (c >> axis) & 1:
                edges.append((c, c | (1 << axis), axis))
    return edges


#: 12 cube edges as (corner a, corner b, axis), ``a`` the lower end.
EDGES = _edges()
EDGE_AXIS = np.array([e[2] for e in EDGES], dtype=np.int64)
EDGE_ORIGIN = CORNER_OFFSETS[[e[0] for e in EDGES]]


def _faces():
    """6 faces as 4 corners in cyclic order."""
    faces = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for side in (0, 1):
            base = side << axis
            faces.append([base, base | 1 << u, base | 1 << u | 1 << v, base | 1 << v])
    return faces


FACES = _faces()


def _edge_index(a, b):
    a, b = min(a, b), max(a, b)
    for i, (c0, c1, _) in enumerate(EDGES):
        if (c0, c1) == (a, b):
            return i
    raise KeyError((a, b))


def _case_polygons(case):
    """Oriented cycles of edge indices for one sign configuration."""
    inside = [(case >> c) & 1 for c in range(8)]
    links = {}
    for quad in FACES:
        crossing = [
            (k, _edge_index(quad[k], quad[(k + 1) % 4]))
            for k in range(4)
            if inside[quad[k]] != inside[quad[(k + 1) % 4]]
        ]
        if len(crossing) == 2:
            segs = [(crossing[0][1], crossing[1][1])]
        elif len(crossing) == 4:
            # Ambiguous face: pair the two edges around each inside corner.
            segs = []
            for k in range(4):
                if inside[quad[k]]:
                    segs.append((_edge_index(quad[k - 1], quad[k]), _edge_index(quad[k], quad[(k + 1) % 4])))
        else:
            segs = []
        for a, b in segs:
            links.setdefault(a, []).append(b)
            links.setdefault(b, []).append(a)
    cycles, seen = [], set()
    for start in sorted(links):
        if start in seen:
            continue
        cyc, prev, cur = [start], None, start
        seen.add(start)
        while True:
            nxt = [e for e in links[cur] if e != prev]
            nxt = nxt[0] if nxt else links[cur][0]
            if nxt == start:
                break
            cyc.append(nxt)
            seen.add(nxt)
            prev, cur = cur, nxt
        cycles.append(_orient(cyc, inside))
    return cycles


def _orient(cyc, inside):
    """Order a cycle so its (Newell) normal points from inside to outside."""
    pts = np.array([0.5 * (CORNER_OFFSETS[EDGES[e][0]] + CORNER_OFFSETS[EDGES[e][1]]) for e in cyc])
    normal = np.zeros(3)
    for i in range(len(pts)):
        normal += np.cross(pts[i], pts[(i + 1) % len(pts)])
    out = np.zeros(3)
    for e in cyc:
        a, b, _ = EDGES[e]
        out += (CORNER_OFFSETS[b] - CORNER_OFFSETS[a]) * (1 if inside[a] else -1)
    return cyc if normal @ out > 0 else cyc[::-1]


def _build_table():
    polys = [_case_polygons(case) for case in range(256)]
    ntri = np.array([sum(len(c) - 2 for c in p) for p in polys], dtype=np.int64)
    table = np.zeros((256, max(ntri.max(), 1), 3), dtype=np.int64)
    for case, cycles in enumerate(polys):
        t = 0
        for cyc in cycles:
            for i in range(1, len(cyc) - 1):
                table[case, t] = (cyc[0], cyc[i], cyc[i + 1])
                t += 1
    return ntri, table


#: Triangles per case and their edge triples (padded).
CASE_NTRI, CASE_TRIS = _build_table()
#: Per case: do the 3 edges at corner 0 (along x, y, z) cross?
ORIGIN_CROSS = np.array([[(c & 1) != ((c >> b) & 1) for b in (1, 2, 4)] for c in range(256)])
#: Which padded slots of a case hold a triangle.
CASE_VALID = np.arange(CASE_TRIS.shape[1])[None, :] < CASE_NTRI[:, None]


# -- edge numbering (used by the compiled extraction, implicit_addon/jit/marching.py) --------
# A side of a cell's triangles is a diagonal of the cell's polygon fan (the cell's own edge)
# or the segment the surface cuts through one of the cell's faces: a cell owns the segments
# on its three lower faces, and one on an upper face belongs to the neighbour across it,
# where it has the same slot (0, or 0/1 on an ambiguous face, by its inside corner).


def _edge_tables():
    """Per case: the edge of every triangle side, and where the cell's own edges sit.

    Returns ``side_code (256, slots, 3)``: for side ``k`` (corner ``k`` to
    ``k + 1``) of triangle slot ``s``, an offset ``>= 0`` among the cell's
    own edges, or ``-(1 + 2 axis + slot)`` for a segment on the cell's upper
    face along ``axis`` (owned by the neighbour there); ``seg_off (256, 3,
    2)``: offset of the segment ``slot`` on the lower face along each axis
    (-1 when absent); ``n_own (256,)``: the cell's own edges (its lower
    faces' segments, then its fan diagonals).
    """
    slots = int(CASE_NTRI.max())
    side_code = np.zeros((256, max(slots, 1), 3), dtype=np.int64)
    seg_off = np.full((256, 3, 2), -1, dtype=np.int64)
    n_own = np.zeros(256, dtype=np.int64)
    for case in range(256):
        inside = [(case >> c) & 1 for c in range(8)]
        segment = {}  # frozenset of two cube edges -> (face, slot)
        for f, quad in enumerate(FACES):
            axis = f // 2
            u, v = [a for a in range(3) if a != axis]
            cross = [k for k in range(4) if inside[quad[k]] != inside[quad[(k + 1) % 4]]]
            pairs = []
            if len(cross) == 2:
                pairs = [(_edge_index(quad[cross[0]], quad[(cross[0] + 1) % 4]),
                          _edge_index(quad[cross[1]], quad[(cross[1] + 1) % 4]), 0)]
            elif len(cross) == 4:
                corners = [quad[k] for k in range(4) if inside[quad[k]]]
                labels = sorted(((c >> u) & 1) + 2 * ((c >> v) & 1) for c in corners)
                for k in range(4):
                    if inside[quad[k]]:
                        c = quad[k]
                        label = ((c >> u) & 1) + 2 * ((c >> v) & 1)
                        pairs.append((_edge_index(quad[k - 1], c), _edge_index(c, quad[(k + 1) % 4]),
                                      labels.index(label)))
            for ea, eb, slot in pairs:
                segment[frozenset((ea, eb))] = (f, slot)
        own = 0
        for axis in range(3):
            for slot in range(2):
                if any(fs == (2 * axis, slot) for fs in segment.values()):
                    seg_off[case, axis, slot] = own
                    own += 1
        t = 0
        for cyc in _case_polygons(case):
            first_diag = own
            own += len(cyc) - 3
            for i in range(1, len(cyc) - 1):
                tri = (cyc[0], cyc[i], cyc[i + 1])
                for k in range(3):
                    side_code[case, t, k] = _side_code(tri[k], tri[(k + 1) % 3], cyc, first_diag, segment,
                                                       seg_off[case])
                t += 1
        n_own[case] = own
    return side_code, seg_off, n_own


def _side_code(ea, eb, cyc, first_diag, segment, seg_off):
    """The code of the triangle side between cube edges ``ea`` and ``eb`` of cycle ``cyc``."""
    ia, ib = cyc.index(ea), cyc.index(eb)
    if (ia - ib) % len(cyc) in (1, len(cyc) - 1):  # a side of the polygon: a face segment
        f, slot = segment[frozenset((ea, eb))]
        axis, side = divmod(f, 2)
        return seg_off[axis, slot] if side == 0 else -(1 + 2 * axis + slot)
    return first_diag + max(ia, ib) - 2  # the fan diagonal from cyc[0] to cyc[i], i >= 2


SIDE_CODE, SEG_OFF, N_OWN = _edge_tables()
#: Per case and axis: index of the cell's vertex on its origin edge along that axis among
#: the cell's own vertices (they come in axis order), or -1 where that edge does not cross.
VERT_SLOT = np.array([[sum(ORIGIN_CROSS[case, :a]) if ORIGIN_CROSS[case, a] else -1 for a in range(3)]
                      for case in range(256)], dtype=np.int64)


def extract_blocks(values, block_coords, cells, return_blocks=False, details=False):
    """Marching cubes over sparse blocks into one welded triangle mesh.

    Parameters
    ----------
    values : ndarray (B, c+1, c+1, c+1)
        ``F - T`` at each block's lattice points; inside is ``> 0``. Shared
        face samples of neighbouring blocks must be bitwise identical.
    block_coords : ndarray (B, 3) int
        Block position in block units (block ``b`` covers lattice points
        ``c * block_coords[b] + [0, c]^3``).
    cells : int
        ``c``, cells per block side.
    return_blocks : bool
        Also return, per vertex, the block whose samples made it.
    details : bool
        Return an :class:`Extraction` (which also says which block made
        each face) instead of a tuple; :func:`lattice_edges` of its vertices
        tells each vertex's lattice edge.

    Returns
    -------
    vertices : ndarray (V, 3) float64
        Positions in lattice units (relative to block (0, 0, 0)'s origin).
    faces : ndarray (F, 3) int64
        Triangles, counter-clockwise seen from outside (``F < T``).
    vertex_blocks : ndarray (V,) int64
        Only with ``return_blocks``.
    """
    c = int(cells)
    n = c + 1
    nb = len(values)
    empty = (np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    if return_blocks:
        empty += (np.zeros(0, np.int64),)
    if details:
        empty = Extraction(empty[0], empty[1], np.zeros(0, np.int64), np.zeros(0, np.int64))
    if nb == 0:
        return empty
    bc = np.asarray(block_coords, dtype=np.int64)
    fast = jit.kernels()
    if fast is not None:
        return _extract_compiled(fast.marching, values, bc, c, return_blocks, details, empty)
    n3 = n ** 3
    # Case bits: corner (x, y, z) is bit x + 2y + 4z. Computed for every
    # lattice point p as an OR of 8 shifted views of the flat inside mask
    # (long contiguous runs, cheaper than slicing the short block axes);
    # points with a coordinate = c are not cells (their cube wraps into the
    # next row or block) and are dropped with the empty and full cases.
    ins = (values > 0).view(np.uint8).reshape(-1)
    span = ins.size - (n * n + n + 1)
    case = np.zeros(ins.size, dtype=np.uint8)
    case[:span] = ins[:span]
    for bit in range(1, 8):
        off = int(CORNER_OFFSETS[bit] @ (n * n, n, 1))
        case[:span] |= ins[off:off + span] << np.uint8(bit)
    case.reshape(nb, n3)[:, ~_cell_points(n)] = 0
    active = np.flatnonzero((case + np.uint8(1)) > 1)  # case not 0 or 255
    if len(active) == 0:
        return empty
    acase = case[active]
    # int32 indices halve the memory traffic (tables stay far below 2^31).
    itype = np.int32 if nb * 3 * n3 < 2**31 - 1 else np.int64
    active = active.astype(itype)
    cb, local = np.divmod(active, itype(n3))

    # Vertex table per block, indexed [block, axis, i, j, k] with i, j, k in
    # [0, c]: entries with all coordinates < c are the block's own edges (an
    # edge belongs to the cell at its lower end, which is active when the
    # edge crosses), the others (on its upper faces) hold the vertices that
    # the neighbours above own: each owner writes its vertex there too.
    oc = ORIGIN_CROSS[acase]  # (K, 3): which of the cell's 3 origin edges cross
    sel = np.flatnonzero(oc).astype(itype)
    vcell, va = np.divmod(sel, itype(3))
    vb, vlocal = cb[vcell], local[vcell]
    vi, rem = np.divmod(vlocal, itype(n * n))
    vj, vk = np.divmod(rem, itype(n))
    pos = vb * (3 * n3) + va * n3 + vlocal
    ids = np.arange(len(pos), dtype=np.int32)
    vid = np.full(nb * 3 * n3, -1, dtype=np.int32)
    vid[pos] = ids
    below = _neighbours(bc, -1)
    # Vertices on a block's lower faces are also on the upper faces of the
    # blocks below (across a face, or an edge of the block for two zeros).
    on_low = np.flatnonzero((vi == 0) | (vj == 0) | (vk == 0))
    lc = np.stack([vi[on_low], vj[on_low], vk[on_low]], axis=1)
    la = va[on_low]
    strides = np.array([n * n, n, 1])
    for code in range(1, 8):
        dims = [d for d in range(3) if (code >> d) & 1]
        if len(dims) > 2:
            continue  # an edge lies on at most two faces of the cell grid
        ok = np.ones(len(on_low), dtype=bool)
        for d in dims:
            ok &= (lc[:, d] == 0) & (la != d)
        rows = np.flatnonzero(ok)
        tb = below[vb[on_low[rows]], code]
        hit = tb >= 0
        rows, tb = rows[hit], tb[hit]
        shift = sum(c * int(strides[d]) for d in dims)
        vid[tb * (3 * n3) + la[rows].astype(np.int64) * n3 + vlocal[on_low[rows]] + shift] = ids[on_low[rows]]

    # Triangles: all (padded) slots of each active cell, then the real ones.
    cell_base = cb * (3 * n3) + local
    nt = CASE_NTRI[acase].astype(itype)
    slots = CASE_TRIS.shape[1]
    first = np.cumsum(nt) - nt
    # Row of each triangle in the flattened (case, slot) table.
    trow = np.arange(int(nt.sum()), dtype=itype) - np.repeat(first - acase.astype(itype) * slots, nt)
    flat = _tri_offsets(n).reshape(-1, 3)[trow]  # (F, 3) offsets in the vertex table
    if flat.dtype != itype:
        flat = flat.astype(itype)
    flat += np.repeat(cell_base, nt)[:, None]
    faces = vid[flat].astype(np.int64)

    # Positions of the owned vertices (linear interpolation along the edge).
    idx0 = vb * n3 + vlocal  # flat index of the edge's lower sample
    vals = values.reshape(-1)
    v0 = vals[idx0].astype(np.float64)
    v1 = vals[idx0 + strides[va]].astype(np.float64)
    verts = (bc * c).astype(np.float64)[vb]
    verts += np.stack([vi, vj, vk], axis=1)
    verts.reshape(-1)[np.arange(len(pos)) * 3 + va] += _crossing(v0, v1)

    missing = faces < 0
    if missing.any():
        verts, vb = _fill_missing(faces, missing, flat[missing], verts, vb, values, bc, c)
    return _output(verts, faces, vb, np.repeat(cb, nt) if details else None, return_blocks, details)


def _output(verts, faces, vb, fb, return_blocks, details):
    if details:
        return Extraction(verts, faces, vb.astype(np.int64), fb.astype(np.int64))
    if return_blocks:
        return verts, faces, vb.astype(np.int64)
    return verts, faces


def _extract_compiled(k, values, bc, c, return_blocks, details, empty):
    """The compiled extraction (:func:`.jit.marching.extract`): the same mesh, and its edges."""
    vals = np.ascontiguousarray(values, dtype=np.float32).reshape(-1)
    verts, vb, faces, fb, corner, n_edges = _compiled_phases(k, vals, c + 1, bc, _neighbours(bc, 1))
    if len(faces) == 0:
        return empty
    missing = faces < 0
    if missing.any():
        verts, vb = _fill_missing(faces, missing, -faces[missing] - 1, verts, vb, values, bc, c)
    if not details:
        return _output(verts, faces, vb, fb, return_blocks, details)
    edges, corner = k.edge_vertices(faces, corner, n_edges)
    return Extraction(verts, faces, vb, fb, edges, corner)


def _compiled_phases(k, vals, n, bc, above, parts=None):
    """:func:`.jit.marching.extract`, its phases on parts in parallel threads when there are enough blocks.

    Case bits and active cells by runs of blocks, the emission by runs of
    active cells; each part computes exactly what the one call would, so
    the arrays are bitwise the same (``tests/jit/test_threads.py``).
    ``parts``: block boundaries to use instead of the thread count's.
    """
    tables = (CASE_NTRI, CASE_TRIS, EDGE_AXIS, EDGE_ORIGIN, VERT_SLOT, SIDE_CODE, SEG_OFF, N_OWN)
    nb, c = len(bc), n - 1
    parts = threads.even_cuts(nb, minimum=EXTRACT_SPLIT) if parts is None else parts
    if len(parts) == 2:
        return k.extract(vals, n, bc, above, *tables)
    runs = list(zip(parts[:-1], parts[1:]))
    cases = np.empty(nb * n ** 3, dtype=np.uint8)
    threads.run([partial(k.case_bits, vals, n, cases, a, b) for a, b in runs])
    row_first = np.empty(nb * c * c, dtype=np.int32)
    row_mask = np.zeros(nb * c * c, dtype=np.int32)
    acts = threads.run([partial(k.active_cells, cases, n, row_first, row_mask, a, b) for a, b in runs])
    before = 0
    for (a, b), act in zip(runs, acts):  # ordinals counted from each run's first block: made global
        row_first[a * c * c:b * c * c] += before
        before += len(act)
    act = np.concatenate(acts)
    vfirst, ffirst, efirst, nv, nt, ne = k.cell_offsets(cases, act, VERT_SLOT, CASE_NTRI, N_OWN)
    verts = np.empty((nv, 3), dtype=np.float64)
    vblock = np.empty(nv, dtype=np.int64)
    faces = np.empty((nt, 3), dtype=np.int64)
    fblock = np.empty(nt, dtype=np.int64)
    corner = np.empty((nt, 3), dtype=np.int32)
    emit = partial(k.emit, vals, n, bc, above, cases, act, row_first, row_mask, vfirst, ffirst, efirst,
                   CASE_NTRI, CASE_TRIS, EDGE_AXIS, EDGE_ORIGIN, VERT_SLOT, SIDE_CODE, SEG_OFF, verts, vblock,
                   faces, fblock, corner)
    cells = [0, len(act)] if len(runs) == 1 else threads.even_cuts(len(act), minimum=0)
    threads.run([partial(emit, a, b) for a, b in zip(cells[:-1], cells[1:])])
    return verts, vblock, faces, fblock, corner, ne


def warm_up_parts(k):
    """Compile the split extraction's phases as the threads call them (a model too small to be split)."""
    n = 3
    vals = np.full(2 * n ** 3, -1.0, dtype=np.float32)
    vals[n ** 3 - 1] = 1.0
    bc = np.array([[0, 0, 0], [0, 0, 1]], dtype=np.int64)
    _compiled_phases(k, vals, n, bc, _neighbours(bc, 1), parts=[0, 1, 2])


def _fill_missing(faces, missing, f, verts, vb, values, bc, c):
    """Vertices on edges whose owner block was not sampled (domain boundary, or a
    neighbour culled within rounding): made from the block that needs them.

    ``f``: the missing corners' offsets in the vertex table (block, axis,
    lattice point), in face order; each edge's vertex is made once, appended
    in lattice order. ``faces`` is filled in place.
    """
    n = c + 1
    strides = np.array([n * n, n, 1])
    vals = values.reshape(-1)
    mb, rem = np.divmod(f, 3 * n ** 3)
    ma, rem = np.divmod(rem, n ** 3)
    loc = np.stack(np.unravel_index(rem, (n, n, n)), axis=1)
    glat = bc[mb] * c + loc
    gmin = glat.min(axis=0)
    span = glat.max(axis=0) - gmin + 1
    rel = glat - gmin
    gk = ((rel[:, 0] * span[1] + rel[:, 1]) * span[2] + rel[:, 2]) * 3 + ma
    _, first, inv = np.unique(gk, return_index=True, return_inverse=True)
    faces[missing] = len(verts) + inv
    i0 = mb[first] * n ** 3 + rem[first]
    w0 = vals[i0].astype(np.float64)
    w1 = vals[i0 + strides[ma[first]]].astype(np.float64)
    extra = glat[first].astype(np.float64)
    extra[np.arange(len(first)), ma[first]] += _crossing(w0, w1)
    return np.concatenate([verts, extra]), np.concatenate([vb, mb[first]])


class Extraction(NamedTuple):
    """:func:`extract_blocks` with ``details=True``."""

    vertices: np.ndarray
    """(V, 3) float64 positions in lattice units (relative to block (0, 0, 0)'s origin)."""
    faces: np.ndarray
    """(F, 3) int64 triangles, counter-clockwise seen from outside."""
    vertex_blocks: np.ndarray
    """(V,) int64: the block (row of ``block_coords``) whose samples made each vertex."""
    face_blocks: np.ndarray
    """(F,) int64: the block whose cell made each face."""
    edges: np.ndarray = None
    """(E, 2) int32: each side of the faces once (compiled extraction only, else None)."""
    corner_edges: np.ndarray = None
    """(F, 3) int32: the edge from corner ``k`` to corner ``k + 1`` of each face (with ``edges``)."""


def lattice_edges(vertices):
    """The lattice edge of each vertex of an extraction: (V, 4) int64, lower point and axis.

    ``vertices`` in lattice units as :func:`extract_blocks` makes them: the
    lattice point is exact integers in float64 plus the crossing parameter
    ``t`` in ``[0.001, 0.999]`` along the edge's axis, so the floor is the
    point and the one fractional coordinate the axis.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    out = np.empty((len(v), 4), dtype=np.int64)
    point = np.floor(v)
    out[:, :3] = point
    out[:, 3] = np.argmax(v - point, axis=1)
    return out


def _neighbours(bc, sign=1):
    """``nbr[b, code]``: index of block ``bc[b] + sign * CORNER_OFFSETS[code]`` or -1."""
    nb = len(bc)
    lo = bc.min(axis=0) - 1
    dims = bc.max(axis=0) - lo + 2
    keys = ((bc[:, 0] - lo[0]) * dims[1] + (bc[:, 1] - lo[1])) * dims[2] + (bc[:, 2] - lo[2])
    order = np.argsort(keys)
    skeys = keys[order]
    nbr = np.empty((nb, 8), dtype=np.int64)
    for code, off in enumerate(CORNER_OFFSETS):
        q = keys + sign * ((off[0] * dims[1] + off[1]) * dims[2] + off[2])
        at = np.minimum(np.searchsorted(skeys, q), nb - 1)
        nbr[:, code] = np.where(skeys[at] == q, order[at], -1)
    return nbr


_TRI_OFFSETS = {}
_CELL_POINTS = {}


def _cell_points(n):
    """Per lattice point of an ``n^3`` block: is it the origin of a cell?"""
    if n not in _CELL_POINTS:
        g = np.indices((n, n, n)).reshape(3, -1)
        _CELL_POINTS[n] = (g < n - 1).all(axis=0)
    return _CELL_POINTS[n]


def _tri_offsets(n):
    """Per case, slot and corner: offset of the vertex in a block's vertex table."""
    if n not in _TRI_OFFSETS:
        ext = EDGE_AXIS * n ** 3 + (EDGE_ORIGIN[:, 0] * n + EDGE_ORIGIN[:, 1]) * n + EDGE_ORIGIN[:, 2]
        _TRI_OFFSETS[n] = ext[CASE_TRIS].astype(np.int32)
    return _TRI_OFFSETS[n]


def _crossing(v0, v1):
    """Linear-interpolation parameter of the zero on an edge, kept off the ends.

    Clamping to ``[1e-3, 1 - 1e-3]`` keeps vertices of different edges from
    coinciding when a sample is exactly at the threshold, so no face is
    degenerate; it moves a vertex by at most 0.001 voxel.
    """
    d = v0 - v1
    zero = d == 0  # never on a crossing edge (the ends differ in sign); kept for safety
    if zero.any():
        d[zero] = 1.0
        t = v0 / d
        t[zero] = 0.5
    else:
        t = np.divide(v0, d, out=d)
    return np.clip(t, 1e-3, 1.0 - 1e-3, out=t)
