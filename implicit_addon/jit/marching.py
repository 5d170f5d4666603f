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
    """
    c = n - 1
    nb = bc.shape[0]
    n2 = n * n
    n3 = n2 * n
    npts = nb * n3
    # Case bits per lattice point, as in the NumPy extraction: an OR of 8
    # shifted views of the inside mask (plain loops over slices vectorize).
    ins = np.empty(npts, dtype=np.uint8)
    for p in range(npts):
        ins[p] = vals[p] > 0
    span = npts - (n2 + n + 1)
    cases = np.zeros(npts, dtype=np.uint8)
    dst = cases[:span]
    for p in range(span):
        dst[p] = ins[p]
    for bit in range(1, 8):
        off = (bit & 1) * n2 + ((bit >> 1) & 1) * n + ((bit >> 2) & 1)
        src = ins[off:off + span]
        shift = np.uint8(bit)
        for p in range(span):
            dst[p] |= src[p] << shift
    # Active cells in order (block, i, j, k). A cell's ordinal among them is
    # found from its row (b, i, j): the ordinal of the row's first active cell
    # plus the active cells before it in the row's mask (no lattice-sized map,
    # whose fresh pages would cost more than the scan).
    rows = nb * c * c
    row_first = np.empty(rows, dtype=np.int32)
    row_mask = np.zeros(rows, dtype=np.int32)
    act = np.empty(nb * c * c * c, dtype=np.int32)  # pages past the active cells are never touched
    na = 0
    for b in range(nb):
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
    vfirst = np.empty(na, dtype=np.int32)
    efirst = np.empty(na, dtype=np.int32)
    nv = 0
    nt = 0
    ne = 0
    for x in range(na):
        case = cases[act[x]]
        vfirst[x] = nv
        efirst[x] = ne
        nv += (vert_slot[case, 0] >= 0) + (vert_slot[case, 1] >= 0) + (vert_slot[case, 2] >= 0)
        nt += case_ntri[case]
        ne += n_own[case]
    verts = np.empty((nv, 3), dtype=np.float64)
    vblock = np.empty(nv, dtype=np.int64)
    faces = np.empty((nt, 3), dtype=np.int64)
    fblock = np.empty(nt, dtype=np.int64)
    corner = np.empty((nt, 3), dtype=np.int32)
    stride = np.empty(3, dtype=np.int64)
    stride[0] = n2
    stride[1] = n
    stride[2] = 1
    v = 0
    f = 0
    for x in range(na):
        p = act[x]
        case = cases[p]
        b = p // n3
        r = p - b * n3
        i = r // n2
        r -= i * n2
        j = r // n
        k = r - j * n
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
    return verts, vblock, faces, fblock, corner, ne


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
