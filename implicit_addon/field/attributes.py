"""Per-vertex attributes blended from the leaves that reach each vertex.

Colors and rest coordinates
---------------------------
Every leaf element adds, at each vertex it reaches, a weight ``w_e`` (its
own field value, clamped at 0), its color and -- when the accumulator was
made with ``rest=True`` -- the vertex's *rest coordinates* ``r_e``: where
the vertex sits in the element's own frame (:meth:`.node.Primitive.rest_coordinates`;
for a ball ``A_e (p - c_e)``, the offset from its center un-rotated and
un-scaled). The vertex gets the weight-averaged values
``sum_e w_e r_e / sum_e w_e``, so where blobs merge the coordinates blend
continuously, like the colors.

Texture coordinates
-------------------
The 2D coordinate of a vertex is its blended rest coordinates seen through
the *chart* of the dominant element (the one of largest weight): a ball's
chart is the spherical angles of ``r`` (:func:`spherical_chart`), a
segment's the angle around and the distance along its axis, a triangle's
the barycentric coordinates of the nearest point. Each leaf registers its
chart with :meth:`AttributeAccumulator.new_elements`.
"""

import numpy as np

TWO_PI = 2.0 * np.pi


def spherical_chart(rest, elements=None):
    """``(u, v)`` = longitude / 2 pi and latitude of rest coordinates ``rest`` (K, 3).

    ``u = atan2(y, x) / 2 pi`` in ``[0, 1)`` around the local ``z`` axis (it
    wraps: the mesh's UV map unwraps it per face), ``v = 1 - theta / pi`` from
    0 at the ``-z`` pole to 1 at the ``+z`` pole (``theta`` the polar angle),
    the layout of Blender's UV sphere. ``elements`` is ignored (one chart
    for every element).
    """
    r = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
    out = np.empty((len(r), 2))
    out[:, 0] = np.mod(np.arctan2(r[:, 1], r[:, 0]) / TWO_PI, 1.0)
    norm = np.sqrt(np.einsum("ki,ki->k", r, r))
    cos_theta = np.clip(r[:, 2] / np.where(norm > 0, norm, 1.0), -1.0, 1.0)
    out[:, 1] = 1.0 - np.arccos(cos_theta) / np.pi
    return out


class AttributeAccumulator:
    """Blends per-element attributes at mesh vertices.

    Each leaf element adds a non-negative weight (its own field value) at
    the points it influences. The blended color is the weight-averaged
    color; the dominant element (and its material slot) is the one with the
    largest weight. With ``rest=True`` leaves also add their rest
    coordinates (:attr:`rest`), blended the same way (see the module
    docstring); leaves test :attr:`rest` and pass ``rest=`` to :meth:`add`
    only then.

    Parameters
    ----------
    n : int
        Number of vertices.
    rest : bool
        Accumulate rest coordinates too.
    """

    def __init__(self, n, rest=False):
        self.weight = np.zeros(n)
        self.color = np.zeros((n, 4))
        self.best = np.zeros(n)
        self.element = np.full(n, -1, dtype=np.int64)
        self.material = np.zeros(n, dtype=np.int64)
        #: Weighted sum of rest coordinates (n, 3), or None when not asked for.
        self.rest = np.zeros((n, 3)) if rest else None
        self._next_id = 0
        self.names = []
        self.charts = []  # (first id, count, chart)

    def new_elements(self, names, chart=spherical_chart):
        """Reserve ids for a leaf's elements; returns the first id.

        ``chart(rest (K, 3), elements (K,)) -> (K, 2)`` maps blended rest
        coordinates at vertices this leaf dominates (``elements``: the
        leaf's own element indices, ``0 .. len(names) - 1``) to the texture
        coordinate.
        """
        first = self._next_id
        self._next_id += len(names)
        self.names.extend(names)
        if chart is not None and len(names):
            last = self.charts[-1] if self.charts else None
            if chart is spherical_chart and last is not None and last[2] is chart and sum(last[:2]) == first:
                # one range for a run of leaves with the spherical chart (it ignores the element
                # indices): uvs() then maps them in one call, not one pass over the vertices each
                self.charts[-1] = (last[0], last[1] + len(names), chart)
            else:
                self.charts.append((first, len(names), chart))
        return first

    def add(self, rows, weights, colors, materials, element_ids, rest=None):
        """Accumulate ``weights`` (K,) at accumulator ``rows`` (K,).

        ``colors`` (K, 4) or (4,), ``materials`` and ``element_ids`` (K,) or
        scalars, ``rest`` (K, 3) rest coordinates (ignored unless the
        accumulator collects them). Rows may repeat (several elements at
        one vertex).
        """
        rows = np.asarray(rows, dtype=np.int64)
        w = np.maximum(np.asarray(weights, dtype=np.float64), 0.0)
        colors = np.broadcast_to(np.asarray(colors, dtype=np.float64), (len(rows), 4))
        materials = np.broadcast_to(np.asarray(materials, dtype=np.int64), rows.shape)
        element_ids = np.broadcast_to(np.asarray(element_ids, dtype=np.int64), rows.shape)
        # np.bincount: the same sums as np.add.at, an order of magnitude faster.
        n = len(self.weight)
        self.weight += np.bincount(rows, w, minlength=n)
        for c in range(4):
            self.color[:, c] += np.bincount(rows, w * colors[:, c], minlength=n)
        if rest is not None and self.rest is not None:
            rest = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
            for c in range(3):
                self.rest[:, c] += np.bincount(rows, w * rest[:, c], minlength=n)
        self.dominate(rows, w, element_ids, materials)

    def dominate(self, rows, weights, element_ids, materials):
        """Make each row's dominant element the one of largest weight seen so far.

        Ties go to the smallest element id (the first element in the tree's
        order), whatever order the contributions arrive in, so a blend that
        evaluates its children together (:mod:`..packed`) names the same
        element as one that visits them one by one.
        """
        rows = np.asarray(rows, dtype=np.int64)
        if len(rows) == 0:
            return
        w = np.asarray(weights, dtype=np.float64)
        ids = np.asarray(element_ids, dtype=np.int64)
        materials = np.broadcast_to(np.asarray(materials, dtype=np.int64), rows.shape)
        new = rows[1:] != rows[:-1]
        if np.all((rows[1:] >= rows[:-1]) & (new | (ids[1:] >= ids[:-1]))):
            # Sorted by row, then id (a pack's pairs): per row the first largest weight, no sort.
            starts = np.flatnonzero(np.r_[True, new])
            run = np.cumsum(np.r_[False, new])
            top = np.flatnonzero(w == np.maximum.reduceat(w, starts)[run])
            order = top[np.r_[True, run[top][1:] != run[top][:-1]]]
        else:
            # Increasing weight, and for equal weights decreasing id: the last entry of a row
            # (fancy assignment keeps the last of repeated indices) is its largest weight with
            # the smallest id.
            order = np.lexsort((-ids, w))
        r, wo, io = rows[order], w[order], ids[order]
        best = self.best[r]
        better = (wo > best) | ((wo == best) & (wo > 0) & (io < self.element[r]))
        r, wo = r[better], wo[better]
        self.best[r] = wo
        self.element[r] = io[better]
        self.material[r] = materials[order][better]

    def _mean(self, total, fallback):
        """``total / weight`` per row, ``fallback`` (broadcast to ``total``) where nothing weighs in."""
        has = self.weight > 0
        if has.all():  # the usual case: no boolean gathers (several times slower on (n, k) arrays)
            return total / self.weight[:, None]
        mean = total / np.where(has, self.weight, 1.0)[:, None]
        return np.where(has[:, None], mean, np.broadcast_to(fallback, total.shape))

    def colors(self, default=(0.8, 0.8, 0.8, 1.0)):
        return self._mean(self.color, np.asarray(default, dtype=np.float64))

    def rest_positions(self, fallback):
        """Blended rest coordinates (n, 3); ``fallback`` (n, 3) where no element weighs in."""
        return self._mean(self.rest, np.asarray(fallback, dtype=np.float64).reshape(-1, 3))

    def uvs(self, rest):
        """Texture coordinates (n, 2): each vertex's ``rest`` (n, 3) through its dominant element's chart.

        Vertices no element reaches, or whose dominant element registered no
        chart, get the spherical chart.
        """
        rest = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
        out = np.empty((len(rest), 2))
        done = np.zeros(len(rest), dtype=bool)
        for first, count, chart in self.charts:
            rows = np.flatnonzero((self.element >= first) & (self.element < first + count))
            if len(rows):
                out[rows] = chart(rest[rows], self.element[rows] - first)
                done[rows] = True
        if not done.all():
            out[~done] = spherical_chart(rest[~done])
        return out
