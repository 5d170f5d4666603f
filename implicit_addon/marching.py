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

import numpy as np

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


def extract_blocks(values, block_coords, cells):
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

    Returns
    -------
    vertices : ndarray (V, 3) float64
        Positions in lattice units (relative to block (0, 0, 0)'s origin).
    faces : ndarray (F, 3) int64
        Triangles, counter-clockwise seen from outside (``F < T``).
    """
    c = int(cells)
    nb = len(values)
    empty = (np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    if nb == 0:
        return empty
    inside = values > 0
    ins8 = inside.view(np.uint8)
    case = np.zeros((nb, c, c, c), dtype=np.uint8)
    for n, (x, y, z) in enumerate(CORNER_OFFSETS):
        case |= ins8[:, x:x + c, y:y + c, z:z + c] << np.uint8(n)
    ntri_cell = CASE_NTRI[case]
    active = np.flatnonzero(ntri_cell)
    if len(active) == 0:
        return empty
    acase = case.ravel()[active]
    cb, rem = np.divmod(active, c ** 3)
    ci, rem = np.divmod(rem, c * c)
    cj, ck = np.divmod(rem, c)

    # Owned crossing edges -> vertex ids (table indexed [block, axis, i, j, k]).
    own = np.empty((nb, 3, c, c, c), dtype=bool)
    base = inside[:, :c, :c, :c]
    own[:, 0] = base != inside[:, 1:, :c, :c]
    own[:, 1] = base != inside[:, :c, 1:, :c]
    own[:, 2] = base != inside[:, :c, :c, 1:]
    pos = np.flatnonzero(own)
    vid = np.full(own.size, -1, dtype=np.int64)
    vid[pos] = np.arange(len(pos))
    vb, rem = np.divmod(pos, 3 * c ** 3)
    va, rem = np.divmod(rem, c ** 3)
    vi, rem = np.divmod(rem, c * c)
    vj, vk = np.divmod(rem, c)

    # Neighbour blocks (for edges on a block's upper faces).
    bc = np.asarray(block_coords, dtype=np.int64)
    lo = bc.min(axis=0)
    dims = bc.max(axis=0) - lo + 2
    keys = ((bc[:, 0] - lo[0]) * dims[1] + (bc[:, 1] - lo[1])) * dims[2] + (bc[:, 2] - lo[2])
    order = np.argsort(keys)
    skeys = keys[order]
    nbr = np.empty((nb, 8), dtype=np.int64)
    for n, off in enumerate(CORNER_OFFSETS):
        q = keys + (off[0] * dims[1] + off[1]) * dims[2] + off[2]
        at = np.minimum(np.searchsorted(skeys, q), nb - 1)
        nbr[:, n] = np.where(skeys[at] == q, order[at], -1)

    # Triangles: one row per (cell, triangle), three edge ids each.
    nt = CASE_NTRI[acase]
    tcell = np.repeat(np.arange(len(active)), nt)
    tslot = np.arange(len(tcell)) - np.repeat(np.cumsum(nt) - nt, nt)
    tedge = CASE_TRIS[acase[tcell], tslot]  # (T, 3)
    cell = tcell[:, None]
    p = np.stack([ci[cell] + EDGE_ORIGIN[tedge, 0], cj[cell] + EDGE_ORIGIN[tedge, 1],
                  ck[cell] + EDGE_ORIGIN[tedge, 2]], axis=-1)  # (T, 3, 3) local edge origin
    over = p >= c
    code = over[..., 0] + 2 * over[..., 1] + 4 * over[..., 2]
    owner = nbr[cb[cell], code]
    p = p - c * over
    axis = EDGE_AXIS[tedge]
    flat = (((owner * 3 + axis) * c + p[..., 0]) * c + p[..., 1]) * c + p[..., 2]
    faces = np.where(owner >= 0, vid[np.where(owner >= 0, flat, 0)], -1)

    # Lattice positions of owned vertices.
    lat = bc[vb] * c + np.stack([vi, vj, vk], axis=1)
    e = np.zeros((len(pos), 3), dtype=np.int64)
    e[np.arange(len(pos)), va] = 1
    v0 = values[vb, vi, vj, vk].astype(np.float64)
    v1 = values[vb, vi + e[:, 0], vj + e[:, 1], vk + e[:, 2]].astype(np.float64)
    verts = lat + _crossing(v0, v1)[:, None] * e

    missing = faces < 0
    if missing.any():
        # Edge owned by a block that was not sampled (domain boundary, or a
        # neighbour culled within rounding): make the vertex from this block.
        mb = np.broadcast_to(cb[cell], faces.shape)[missing]
        glat = bc[mb] * c + (p + c * over)[missing]
        ax = axis[missing]
        span = glat.max(axis=0) + 2
        gmin = glat.min(axis=0)
        rel = glat - gmin
        gk = ((rel[:, 0] * span[1] + rel[:, 1]) * span[2] + rel[:, 2]) * 3 + ax
        _, first, inv = np.unique(gk, return_index=True, return_inverse=True)
        faces[missing] = len(verts) + inv
        loc = (p + c * over)[missing][first]  # local to the referencing block
        ub = mb[first]
        ue = np.zeros((len(first), 3), dtype=np.int64)
        ue[np.arange(len(first)), ax[first]] = 1
        w0 = values[ub, loc[:, 0], loc[:, 1], loc[:, 2]].astype(np.float64)
        w1 = values[ub, loc[:, 0] + ue[:, 0], loc[:, 1] + ue[:, 1], loc[:, 2] + ue[:, 2]].astype(np.float64)
        verts = np.concatenate([verts, glat[first] + _crossing(w0, w1)[:, None] * ue])
    return verts, faces


def _crossing(v0, v1):
    """Linear-interpolation parameter of the zero on an edge, kept off the ends.

    Clamping to ``[1e-3, 1 - 1e-3]`` keeps vertices of different edges from
    coinciding when a sample is exactly at the threshold, so no face is
    degenerate; it moves a vertex by at most 0.001 voxel.
    """
    d = v0 - v1
    t = np.where(d != 0, v0 / np.where(d != 0, d, 1.0), 0.5)
    return np.clip(t, 1e-3, 1.0 - 1e-3)
