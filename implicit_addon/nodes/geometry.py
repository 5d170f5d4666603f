"""Skeleton geometry: closest points on segments and triangles, vectorized over pairs.

Shared by the distance surfaces (:mod:`.skeletons`: ``d`` and the radius
interpolated at the nearest skeleton point) and the convolution surfaces
(:mod:`.convolution`: the per-triangle constants of :class:`TriangleGeometry`).
Every function works on ``K`` (point, element) pairs at once.
"""

import numpy as np


def closest_on_segments(p, a, b, ra, rb):
    """Nearest points of segments ``[a, b]`` to ``p`` (all (K, 3)).

    Returns ``d``, ``grad d`` (unit ``(p - q) / d``, 0 on the skeleton), the
    radius ``R`` interpolated at the nearest point and ``grad R`` (nonzero
    only where the nearest point is inside the segment:
    ``dt/dp = (b - a) / |b - a|^2``).
    """
    e = b - a
    return segment_distances(p, a, e, 1.0 / np.einsum("ki,ki->k", e, e), ra, rb - ra, True)


def segment_distances(p, a, e, inv_l2, ra, dr, gradient):
    """:func:`closest_on_segments` from per-pair ``a``, ``e = b - a``, ``1/|e|^2``, ``ra``, ``rb - ra``."""
    x = p - a
    t_raw = np.einsum("ki,ki->k", x, e) * inv_l2
    t = np.clip(t_raw, 0.0, 1.0)
    x -= t[:, None] * e
    d = np.sqrt(np.einsum("ki,ki->k", x, x))
    R = ra + t * dr
    if not gradient:
        return d, None, R, None
    gd = x / np.where(d > 0, d, 1.0)[:, None]
    inner = (t_raw > 0.0) & (t_raw < 1.0)
    gR = np.where(inner, dr * inv_l2, 0.0)[:, None] * e
    return d, gd, R, gR


class TriangleGeometry:
    """Per-triangle constants shared by distance and convolution evaluation.

    ``n`` unit normal; ``e1, e2`` edges from ``v0``; Gram terms and the
    in-plane gradient ``G`` of the linearly interpolated radius; per edge
    ``i`` (``v_i -> v_{i+1}``): start ``A``, vector ``E``, ``1/|E|^2``, unit
    direction ``u``, length, inward in-plane normal ``m = n x u``, and the
    radius at its start and its increment.
    """

    def __init__(self, v0, v1, v2, r0, r1, r2):
        self.v0, self.e1, self.e2 = v0, v1 - v0, v2 - v0
        n = np.cross(self.e1, self.e2)
        self.n = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.d00 = np.einsum("ki,ki->k", self.e1, self.e1)
        self.d01 = np.einsum("ki,ki->k", self.e1, self.e2)
        self.d11 = np.einsum("ki,ki->k", self.e2, self.e2)
        self.inv_den = 1.0 / (self.d00 * self.d11 - self.d01 ** 2)
        self.r0, self.a1, self.a2 = r0, r1 - r0, r2 - r0
        c1 = (self.d11 * self.a1 - self.d01 * self.a2) * self.inv_den
        c2 = (self.d00 * self.a2 - self.d01 * self.a1) * self.inv_den
        self.G = c1[:, None] * self.e1 + c2[:, None] * self.e2
        verts, radii = (v0, v1, v2), (r0, r1, r2)
        self.A = np.stack(verts, axis=1)  # (E, 3 edges, 3)
        self.E = np.stack([verts[(i + 1) % 3] - verts[i] for i in range(3)], axis=1)
        self.le = np.linalg.norm(self.E, axis=2)
        self.inv_l2 = 1.0 / self.le ** 2
        self.u = self.E / self.le[..., None]
        self.m = np.cross(self.n[:, None, :], self.u)
        self.rA = np.stack(radii, axis=1)
        self.dr = np.stack([radii[(i + 1) % 3] - radii[i] for i in range(3)], axis=1)


def triangle_distances(p, g, e, gradient, reject=None):
    """Nearest points of triangles ``e`` (rows of :class:`TriangleGeometry` ``g``) to ``p``.

    Interior region: the orthogonal projection, radius by barycentric
    interpolation (its gradient is the in-plane gradient ``G`` of the
    linear radius). Outside it the nearest point lies on an edge *facing*
    the projected point (a negative barycentric coordinate; the triangle is
    convex): only those one or two edges are measured. Pairs whose plane
    distance already reaches ``reject`` (K,) are skipped (``d = inf``).
    """
    x = p - g.v0[e]
    z = np.einsum("ki,ki->k", x, g.n[e])
    k = len(p)
    d = np.abs(z)
    R = np.ones(k)
    gd = gR = None
    if gradient:
        gd = np.sign(z)[:, None] * g.n[e]
        gR = g.G[e].copy()
    live = np.ones(k, bool) if reject is None else d < reject
    d[~live] = np.inf
    li = np.flatnonzero(live)
    if len(li) == 0:
        return d, gd, R, gR
    el, xl = e[li], x[li]
    d20 = np.einsum("ki,ki->k", xl, g.e1[el])
    d21 = np.einsum("ki,ki->k", xl, g.e2[el])
    bv = (g.d11[el] * d20 - g.d01[el] * d21) * g.inv_den[el]
    bw = (g.d00[el] * d21 - g.d01[el] * d20) * g.inv_den[el]
    bu = 1.0 - bv - bw
    R[li] = g.r0[el] + bv * g.a1[el] + bw * g.a2[el]
    # Edge i (v_i -> v_{i+1}) faces the point when the coordinate of the opposite vertex is < 0.
    opposite = (bw, bu, bv)
    out = (bu < 0) | (bv < 0) | (bw < 0)
    if out.any():
        o_rows = li[out]
        best = np.full(len(o_rows), np.inf)
        for i in range(3):
            need = opposite[i][out] < 0
            if not need.any():
                continue
            rows = o_rows[need]
            ee = e[rows]
            res = segment_distances(p[rows], g.A[ee, i], g.E[ee, i], g.inv_l2[ee, i], g.rA[ee, i],
                                    g.dr[ee, i], gradient)
            better = res[0] < best[need]
            sel = np.flatnonzero(need)[better]
            best[sel] = res[0][better]
            r = rows[better]
            d[r], R[r] = res[0][better], res[2][better]
            if gradient:
                gd[r], gR[r] = res[1][better], res[3][better]
    return d, gd, R, gR


def closest_on_triangles(p, v0, v1, v2, r0, r1, r2):
    """Nearest points of triangles to ``p``: same outputs as :func:`closest_on_segments`."""
    g = TriangleGeometry(v0, v1, v2, r0, r1, r2)
    return triangle_distances(p, g, np.arange(len(p)), True)


def triangle_barycentrics(p, g, e):
    """Barycentric coordinates ``(b0, b1, b2)`` (K, 3) of the points of triangles ``e`` nearest to ``p``.

    Inside the triangle's prism the orthogonal projection's coordinates;
    outside it the nearest point lies on an edge (the triangle is convex),
    whose coordinates are ``(1 - t, t)`` on that edge's two vertices.
    """
    x = p - g.v0[e]
    d20 = np.einsum("ki,ki->k", x, g.e1[e])
    d21 = np.einsum("ki,ki->k", x, g.e2[e])
    b1 = (g.d11[e] * d20 - g.d01[e] * d21) * g.inv_den[e]
    b2 = (g.d00[e] * d21 - g.d01[e] * d20) * g.inv_den[e]
    out = np.stack([1.0 - b1 - b2, b1, b2], axis=1)
    outside = np.flatnonzero(out.min(axis=1) < 0)
    if len(outside):
        po, eo = p[outside], e[outside]
        best = np.full(len(outside), np.inf)
        for i in range(3):
            xa = po - g.A[eo, i]
            t = np.clip(np.einsum("ki,ki->k", xa, g.E[eo, i]) * g.inv_l2[eo, i], 0.0, 1.0)
            r = xa - t[:, None] * g.E[eo, i]
            d2 = np.einsum("ki,ki->k", r, r)
            better = d2 < best
            best[better] = d2[better]
            rows = outside[better]
            out[rows] = 0.0
            out[rows, i] = 1.0 - t[better]
            out[rows, (i + 1) % 3] = t[better]
    return out
