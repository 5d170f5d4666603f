"""Triangle meshes produced by the polygonizer.

:class:`Mesh` is the engine's output and the only thing the Blender layer
turns into a Blender mesh. Vertices are welded (each shared once), faces are
triangles oriented outward (counter-clockwise seen from outside).
"""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Mesh:
    """A welded triangle mesh with per-vertex data.

    Attributes
    ----------
    vertices : ndarray (V, 3) float64
        World-space positions.
    faces : ndarray (F, 3) int
        Vertex indices of each triangle, outward orientation (int64; int32
        from :class:`.remesh.Remesher`, which splices them at every edit).
    normals : ndarray (V, 3) float64
        Unit outward normals from the field's analytic gradient.
    vertex_attributes : dict of str -> ndarray (V, ...)
        ``"color"`` (V, 4) blended element colors, ``"material"`` (V,) the
        dominant element's material slot, ``"element"`` (V,) the dominant
        element's index, ``"rest_position"`` (V, 3) the blended position in
        the sources' own frames and ``"uv"`` (V, 2) the dominant source's
        texture coordinate (:mod:`.vertex_data`, group ``"rest"``; faces get
        them unwrapped by :meth:`corner_uvs`), ``"mean_curvature"`` and
        ``"gaussian_curvature"`` (V,) when requested, ``"velocity"`` (V, 3)
        when computed.
    face_attributes : dict of str -> ndarray (F, ...)
        ``"material"`` (F,) material slot per face (majority of its corners).
    edges : ndarray (E, 2) or None
        Each undirected side of ``faces`` once, when known (a Blender write
        reads them back for :class:`.remesh.Remesher`, which then keeps them
        up to date so the next write can skip rebuilding them).
    corner_edges : ndarray (F, 3) or None
        With ``edges``: the edge from corner ``k`` to corner ``k + 1`` of
        each face (Blender's ``.corner_edge``). Both describe ``faces``;
        code that makes new faces makes a new Mesh (they default to None).
    element_names : list of str
        Names indexed by ``vertex_attributes["element"]``.
    stats : dict
        Timings and counters of the run that made the mesh (``mesher``,
        ``voxel_size``, ``seconds``...).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray = None
    vertex_attributes: dict = field(default_factory=dict)
    face_attributes: dict = field(default_factory=dict)
    element_names: list = field(default_factory=list)
    edges: np.ndarray = None
    corner_edges: np.ndarray = None
    stats: dict = field(default_factory=dict)

    @classmethod
    def empty(cls):
        return cls(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)))

    @property
    def vertex_count(self):
        return len(self.vertices)

    @property
    def face_count(self):
        return len(self.faces)

    def corner_uvs(self, name="uv", dtype=np.float64):
        """Per-corner texture coordinates (F, 3, 2) of vertex attribute ``name``, unwrapped per face.

        Angles (a ball's longitude, the angle around a segment) are stored
        as ``angle / 2 pi`` in ``[0, 1)`` and jump from 1 to 0 on a seam: a
        face across it would squeeze the whole texture into itself. So each
        corner is moved by whole periods to within 1/2 of its face's first
        corner: a face whose corners lie on an arc shorter than 1/2 gets
        that arc (the face across the seam gets ``0.98 .. 1.01``), and a face
        spanning less than 1/2 does not move. ``None`` when the mesh has no
        such attribute. ``dtype``: of the result (Blender stores float32).
        """
        uv = self.vertex_attributes.get(name)
        if uv is None or len(uv) != len(self.vertices):
            return None
        uv = np.asarray(uv)
        corners = np.ascontiguousarray(np.asarray(self.faces).T)  # (3, F): each corner contiguous
        out = np.empty((corners.shape[1], 3, 2), dtype)
        for c in range(2):  # contiguous (F,) rows: a broadcast over (F, 3) is several times slower
            col = np.take(np.ascontiguousarray(uv[:, c], dtype=dtype), corners)
            for k in (1, 2):
                col[k] += np.rint(col[0] - col[k])
            out[:, :, c] = col.T
        return out
