"""Marching cubes over sparse blocks, compiled: :func:`.meshing.marching.extract_blocks` as loops.

Same lattice, case table, vertex ownership and output order as the NumPy
extraction (vertices by owner block, cell and axis; faces by block, cell
and case slot), the same float64 crossing arithmetic, so the mesh is
bitwise the same.

It also numbers the mesh's edges, which the case table gives for free:
every side of a cell's triangles is either a diagonal of the cell's
polygon fan (the cell's own) or the segment the surface cuts through one
of the cell's six faces, shared with the cell across it. A cell owns the
segments on its three lower faces; one on an upper face is found in the
neighbour that owns it, by its slot on the face (0, or 0/1 for the two
segments of an ambiguous face, ordered by their inside corners' lattice
positions, so both cells name it alike). No search, no hashing: Blender
then skips its edge rebuild (``update(calc_edges=True)``).

The algorithm is marching cubes [1]_ with the cube table of Bloomenthal's
polygonizer [2]_, as in :mod:`.meshing.marching`.

References
----------
.. [1] W. E. Lorensen and H. E. Cline, "Marching Cubes: A High Resolution 3D
       Surface Construction Algorithm," Computer Graphics (Proc. SIGGRAPH
       '87), vol. 21, no. 4, pp. 163-169, 1987.
.. [2] J. Bloomenthal, "An Implicit Surface Polygonizer," in Graphics Gems IV,
       P. S. Heckbert, Ed. Academic Press, 1994, pp. 324-349.
"""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def extract(vals, n, bc, above, case_ntri, case_tris, edge_axis, edge_origin, vert_slot, side_code, seg_off,
            n_own):
    """Vertices, faces, their blocks and the faces' edges from ``vals`` (B * n^3 float32, ``F - T``).

    ``above[b, code]``: the block at ``bc[b] + CORNER_OFFSETS[code]``, or -1;
    ``vert_slot[case, axis]``: which of a cell's own vertices sits on its
    origin edge along ``axis`` (-1: none). Returns ``(verts (V, 3) float64
    lattice units, vertex_blocks (V,), faces (F, 3) int64, face_blocks (F,),
    corner_edges (F, 3) int32, n_edges)``. A face corner whose edge's owner
    cell was not sampled holds ``-(flat + 1)``, ``flat`` its offset in the
    NumPy extraction's vertex table, for the caller's fix-up; a side whose
    face segment's owner was not sampled has edge -1 (the caller numbers
    those).

    The phases, in one thread: :func:`case_bits`, :func:`active_cells`,
    :func:`cell_offsets`, :func:`emit`. The caller may instead run the
    first, second and fourth on parts (blocks, blocks, active cells) in
    parallel threads: each part's results are exactly those of the whole.
    """
    c = n - 1
    nb = bc.shape[0]
    n3 = n * n * n
    cases = np.empty(nb * n3, dtype=np.uint8)
    case_bits(vals, n, cases, 0, nb)
    row_first = np.empty(nb * c * c, dtype=np.int32)
    row_mask = np.zeros(nb * c * c, dtype=np.int32)
    act = active_cells(cases, n, row_first, row_mask, 0, nb)
    vfirst, ffirst, efirst, nv, nt, ne = cell_offsets(cases, act, vert_slot, case_ntri, n_own)
    verts = np.empty((nv, 3), dtype=np.float64)
    vblock = np.empty(nv, dtype=np.int64)
    faces = np.empty((nt, 3), dtype=np.int64)
    fblock = np.empty(nt, dtype=np.int64)
    corner = np.empty((nt, 3), dtype=np.int32)
    emit(vals, n, bc, above, cases, act, row_first, row_mask, vfirst, ffirst, efirst, case_ntri, case_tris,
         edge_axis, edge_origin, vert_slot, side_code, seg_off, verts, vblock, faces, fblock, corner, 0,
         act.shape[0])
    return verts, vblock, faces, fblock, corner, ne


@njit(cache=True, nogil=True)
def case_bits(vals, n, cases, b0, b1):
    """The marching-cubes case of every lattice point of blocks ``b0 <= b < b1`` into ``cases``.

    Corner (x, y, z) of a point's cube is bit x + 2y + 4z, inside when
    ``vals > 0``, as the NumPy extraction's OR of 8 shifted views of the
    flat inside mask; points whose cube leaves the lattice get the bits
    that stay in it (they are not cells: :func:`active_cells` skips them).
    """
    n2 = n * n
    npts = vals.shape[0]
    p0 = b0 * n2 * n
    p1 = b1 * n2 * n
    reach = n2 + n + 1
    # the inside mask of the range and the corners its cubes reach, then an OR of 8 shifted
    # views of it: plain loops over slices, which vectorize (a loop of 8 compares does not)
    top = min(p1 + reach, npts)
    ins = np.empty(top - p0, dtype=np.uint8)
    for p in range(top - p0):
        ins[p] = vals[p0 + p] > 0
    span = min(p1, npts - reach) - p0
    dst = cases[p0:p1]
    for p in range(max(span, 0)):
        dst[p] = ins[p]
    for p in range(max(span, 0), p1 - p0):  # the last points: never cells, kept as NumPy has them (0)
        dst[p] = 0
    for bit in range(1, 8):
        off = (bit & 1) * n2 + ((bit >> 1) & 1) * n + ((bit >> 2) & 1)
        src = ins[off:off + max(span, 0)]
        shift = np.uint8(bit)
        for p in range(max(span, 0)):
            dst[p] |= src[p] << shift


@njit(cache=True, nogil=True)
def active_cells(cases, n, row_first, row_mask, b0, b1):
    """The active cells (case not 0 or 255) of blocks ``b0 <= b < b1``, in order (block, i, j, k).

    Returns their flat lattice-point indices; per row (b, i, j) of cells,
    ``row_first`` gets the ordinal of its first active cell counted from
    block ``b0`` (the caller adds the active cells before ``b0``) and
    ``row_mask`` the bit mask of its active cells (no lattice-sized map,
    whose fresh pages would cost more than the scan).
    """
    c = n - 1
    n2 = n * n
    n3 = n2 * n
    act = np.empty((b1 - b0) * c * c * c, dtype=np.int32)  # pages past the active cells are never touched
    na = 0
    for b in range(b0, b1):
        for i in range(c):
            for j in range(c):
                row = b * n3 + i * n2 + j * n
                r = (b * c + i) * c + j
                row_first[r] = na
                mask = 0
                for k in range(c):
                    case = cases[row + k]
                    if case == 0 or case == 255:
                        continue
                    mask |= 1 << k
                    act[na] = row + k
                    na += 1
                row_mask[r] = mask
    return act[:na]


@njit(cache=True, nogil=True)
def cell_offsets(cases, act, vert_slot, case_ntri, n_own):
    """Per active cell, where its vertices, faces and own edges start; and the three totals."""
    na = act.shape[0]
    vfirst = np.empty(na, dtype=np.int32)
    ffirst = np.empty(na, dtype=np.int32)
    efirst = np.empty(na, dtype=np.int32)
    nv = 0
    nt = 0
    ne = 0
    for x in range(na):
        case = cases[act[x]]
        vfirst[x] = nv
        ffirst[x] = nt
        efirst[x] = ne
        nv += (vert_slot[case, 0] >= 0) + (vert_slot[case, 1] >= 0) + (vert_slot[case, 2] >= 0)
        nt += case_ntri[case]
        ne += n_own[case]
    return vfirst, ffirst, efirst, nv, nt, ne


@njit(cache=True, nogil=True)
def emit(vals, n, bc, above, cases, act, row_first, row_mask, vfirst, ffirst, efirst, case_ntri, case_tris,
         edge_axis, edge_origin, vert_slot, side_code, seg_off, verts, vblock, faces, fblock, corner, x0, x1):
    """The vertices, faces and face edges of active cells ``x0 <= x < x1`` into the output arrays.

    Each cell writes only its own rows (from ``vfirst``, ``ffirst``) and
    reads the tables of the whole lattice, so parts run in parallel give
    the one call's arrays.
    """
    c = n - 1
    n2 = n * n
    n3 = n2 * n
    stride = np.empty(3, dtype=np.int64)
    stride[0] = n2
    stride[1] = n
    stride[2] = 1
    for x in range(x0, x1):
        p = act[x]
        case = cases[p]
        b = p // n3
        r = p - b * n3
        i = r // n2
        r -= i * n2
        j = r // n
        k = r - j * n
        v = vfirst[x]
        for a in range(3):
            if vert_slot[case, a] >= 0:
                v0 = np.float64(vals[p])
                v1 = np.float64(vals[p + stride[a]])
                d = v0 - v1
                t = 0.5 if d == 0 else v0 / d
                t = min(max(t, 1e-3), 1.0 - 1e-3)
                verts[v, 0] = np.float64(bc[b, 0] * c + i)
                verts[v, 1] = np.float64(bc[b, 1] * c + j)
                verts[v, 2] = np.float64(bc[b, 2] * c + k)
                verts[v, a] += t
                vblock[v] = b
                v += 1
        own_e = efirst[x]
        f = ffirst[x]
        for s in range(case_ntri[case]):
            for m in range(3):
                e = case_tris[case, s, m]
                a = edge_axis[e]
                pi = i + edge_origin[e, 0]
                pj = j + edge_origin[e, 1]
                pk = k + edge_origin[e, 2]
                ob, qi, qj, qk = _cell(above, b, pi, pj, pk, c)
                o = -1
                if ob >= 0:
                    oc = _ordinal(row_first, row_mask, ob, qi, qj, qk, c)
                    if oc >= 0:
                        slot = vert_slot[cases[ob * n3 + qi * n2 + qj * n + qk], a]
                        if slot >= 0:
                            o = vfirst[oc] + slot
                if o >= 0:
                    faces[f, m] = o
                else:
                    faces[f, m] = -(b * 3 * n3 + a * n3 + (pi * n + pj) * n + pk + 1)
                sc = side_code[case, s, m]
                if sc >= 0:
                    corner[f, m] = own_e + sc
                else:
                    ax = (-sc - 1) // 2
                    slot = (-sc - 1) - 2 * ax
                    ob, qi, qj, qk = _cell(above, b, i + (ax == 0), j + (ax == 1), k + (ax == 2), c)
                    eid = -1
                    if ob >= 0:
                        oc = _ordinal(row_first, row_mask, ob, qi, qj, qk, c)
                        if oc >= 0:
                            off = seg_off[cases[ob * n3 + qi * n2 + qj * n + qk], ax, slot]
                            if off >= 0:
                                eid = efirst[oc] + off
                    corner[f, m] = eid
            fblock[f] = b
            f += 1


@njit(cache=True, nogil=True, inline="always")
def _cell(above, b, pi, pj, pk, c):
    """Cell (pi, pj, pk) of block ``b``, a coordinate possibly ``c`` (the cell then lies in the
    block above along that axis): ``(block, i, j, k)`` there, block -1 when not sampled."""
    code = (pi == c) * 1 + (pj == c) * 2 + (pk == c) * 4
    if code == 0:
        return b, pi, pj, pk
    return above[b, code], (0 if pi == c else pi), (0 if pj == c else pj), (0 if pk == c else pk)


@njit(cache=True, nogil=True, inline="always")
def _ordinal(row_first, row_mask, b, i, j, k, c):
    """Ordinal of cell (i, j, k) of block ``b`` among the active cells, or -1 if it is not active."""
    r = (b * c + i) * c + j
    mask = row_mask[r]
    if not (mask >> k) & 1:
        return -1
    before = mask & ((1 << k) - 1)
    count = 0
    while before:
        before &= before - 1
        count += 1
    return row_first[r] + count


@njit(cache=True, nogil=True)
def edge_vertices(faces, corner, n_edges):
    """``(edges (E, 2) int32, corner)`` from the faces: sides without an edge (-1) get new ones."""
    nf = faces.shape[0]
    extra = 0
    for f in range(nf):
        for m in range(3):
            if corner[f, m] < 0:
                corner[f, m] = n_edges + extra
                extra += 1
    edges = np.empty((n_edges + extra, 2), dtype=np.int32)
    for f in range(nf):
        for m in range(3):
            e = corner[f, m]
            edges[e, 0] = faces[f, m]
            edges[e, 1] = faces[f, (m + 1) % 3]
    return edges, corner
