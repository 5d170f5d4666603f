"""Engine :class:`~implicit_addon.meshing.mesh.Mesh` -> Blender mesh datablock.

Writes with ``vertices.add`` / ``loops.add`` / ``polygons.add`` and
``foreach_set`` on flat NumPy buffers (``from_pydata`` is ~50x slower on a
hot path). The mesh's materials survive (``clear_geometry`` keeps them).

Per-vertex engine attributes become Blender attributes of the same name
(``color`` becomes the active color attribute ``Color``; ``velocity`` stays
``velocity`` for Cycles motion blur; ``rest_position`` keeps Blender's name
for it, read by an Attribute node); the texture coordinate ``uv`` becomes
the active UV map ``UVMap`` (corner domain, unwrapped across seams per
face: :meth:`~implicit_addon.meshing.mesh.Mesh.corner_uvs`), which image
textures use without any node and Blender's Alembic and USD exporters
write; the per-face ``material`` becomes ``material_index``; the field's
analytic normals become custom normals when shading smooth.
"""

import numpy as np

from ...implicit_addon.meshing.analysis import edges_fit

#: Engine vertex attribute -> Blender attribute name.
RENAMES = {"color": "Color"}
#: Engine vertex attribute written as the mesh's UV map, and that map's name
#: (Blender's default, so image textures and exporters pick it up).
UV_SOURCE, UV_MAP = "uv", "UVMap"
#: Engine vertex attributes not written as point attributes (used otherwise).
SKIPPED = {"material", UV_SOURCE}


def _data_type(values):
    v = np.asarray(values)
    if v.ndim == 1:
        if v.dtype.kind == "b":
            return "BOOLEAN", "value"
        return ("INT", "value") if v.dtype.kind in "iu" else ("FLOAT", "value")
    if v.ndim == 2 and v.shape[1] == 3:
        return "FLOAT_VECTOR", "vector"
    if v.ndim == 2 and v.shape[1] == 4:
        return "FLOAT_COLOR", "color"
    if v.ndim == 2 and v.shape[1] == 2:
        return "FLOAT2", "vector"
    return None, None


def write_attribute(mesh, name, values, domain="POINT"):
    """Create or replace attribute ``name`` on ``mesh`` from an array."""
    data_type, field = _data_type(values)
    if data_type is None:
        return None
    old = mesh.attributes.get(name)
    if old is not None:
        mesh.attributes.remove(old)
    attr = mesh.attributes.new(name, data_type, domain)
    dtype = {"INT": np.int32, "BOOLEAN": bool}.get(data_type, np.float32)
    attr.data.foreach_set(field, np.ascontiguousarray(values, dtype=dtype).ravel())
    return attr


def write_mesh(mesh, engine_mesh, smooth=True, extra_attributes=None):
    """Replace the geometry of Blender ``mesh`` with ``engine_mesh``.

    Parameters
    ----------
    mesh : bpy.types.Mesh
        Target datablock (its materials are kept). A mesh linked from a
        library (or a library override) is left untouched.
    engine_mesh : implicit_addon.meshing.mesh.Mesh
        Triangles in the target object's local space.
    smooth : bool
        Shade smooth with the engine's analytic normals as custom normals;
        ``False`` shades flat.
    extra_attributes : dict of str -> ndarray (V, ...), optional
        More per-vertex attributes to write (e.g. ``velocity``).
    """
    if mesh.library is not None or mesh.override_library is not None:
        # library data is not ours to change, and writing geometry into a
        # linked mesh segfaults Blender 5.0 (in Mesh.update): leave it as saved
        return mesh
    verts = np.asarray(engine_mesh.vertices, dtype=np.float32).reshape(-1, 3)
    faces = np.asarray(engine_mesh.faces, dtype=np.int32).reshape(-1, 3)
    how = write_geometry(mesh, engine_mesh, verts, faces, edges=False)
    if not how:
        mesh.update()
        return mesh

    mat = engine_mesh.face_attributes.get("material")
    if mat is not None and len(mat) == len(faces) and np.any(mat):
        # the generic attribute, in one raw copy: polygons.foreach_set("material_index")
        # goes through a per-face RNA setter (36 ms for 200 k faces); absent means slot 0
        write_attribute(mesh, "material_index", np.asarray(mat, dtype=np.int32), domain="FACE")

    attrs = dict(engine_mesh.vertex_attributes)
    attrs.update(extra_attributes or {})
    for name, values in attrs.items():
        if name in SKIPPED or len(values) != len(verts):
            continue
        attr = write_attribute(mesh, RENAMES.get(name, name), values)
        if name == "color" and attr is not None:
            mesh.color_attributes.active_color = attr
            mesh.color_attributes.render_color_index = mesh.color_attributes.active_color_index

    corner_uv = engine_mesh.corner_uvs(UV_SOURCE, dtype=np.float32)
    if corner_uv is not None:
        write_uv_map(mesh, corner_uv)

    write_edges(mesh, engine_mesh, len(verts), checked=how == "grown")
    normals = engine_mesh.normals
    if smooth:
        # faces are smooth unless "sharp_face" says otherwise (clear_geometry removed it)
        if normals is not None and len(normals) == len(verts):
            _set_custom_normals(mesh, np.asarray(normals, dtype=np.float32).reshape(-1, 3))
    else:
        write_attribute(mesh, "sharp_face", np.ones(len(faces), dtype=bool), domain="FACE")
    return mesh


def write_geometry(mesh, engine_mesh, verts=None, faces=None, edges=True):
    """Positions, triangles (and with ``edges`` the edges) of ``engine_mesh`` into ``mesh``.

    A mesh of triangles only grows in place when the new one has more
    faces and no fewer vertices and edges (:func:`_grow`); otherwise it is
    cleared and filled. Either way no other attribute is left (as after
    ``clear_geometry``), and the new geometry is written in full. Returns
    ``"grown"``, ``"cleared"``, or ``""`` when the new mesh is empty (it is
    cleared then, and nothing more is written).
    """
    if verts is None:
        verts = np.asarray(engine_mesh.vertices, dtype=np.float32).reshape(-1, 3)
    if faces is None:
        faces = np.asarray(engine_mesh.faces, dtype=np.int32).reshape(-1, 3)
    how = "grown" if _grow(mesh, engine_mesh, len(verts), len(faces)) else "cleared"
    if how == "cleared":
        mesh.clear_geometry()
        if len(verts) == 0 or len(faces) == 0:
            return ""
        mesh.vertices.add(len(verts))
        mesh.loops.add(faces.size)
        mesh.polygons.add(len(faces))
        mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.attributes["position"].data.foreach_set("vector", verts.ravel())
    mesh.attributes[".corner_vert"].data.foreach_set("value", faces.ravel())
    if edges:
        write_edges(mesh, engine_mesh, len(verts), checked=how == "grown")
    return how


#: What a mesh grown in place keeps, with its type (rewritten in full, or Blender's selection
#: flags); every other attribute goes, as ``clear_geometry`` would remove it.
KEPT = {"position": "FLOAT_VECTOR", ".corner_vert": "INT", ".corner_edge": "INT", ".edge_verts": "INT32_2D",
        ".select_vert": "BOOLEAN", ".select_edge": "BOOLEAN", ".select_poly": "BOOLEAN"}
#: Most new faces whose offsets are set one by one (about a microsecond each) when growing.
MAX_GROWN_FACES = 2000


def _grow(mesh, engine_mesh, n_verts, n_faces):
    """Grow ``mesh`` in place to ``n_verts`` vertices and ``n_faces`` triangles; False when it cannot.

    ``polygons.foreach_set("loop_start")`` is a per-face RNA setter (about
    6 ms for 120 k faces), the largest part of writing an edit. A mesh of
    triangles only (as many corners as 3 x faces: every face has at least
    3, so each has exactly 3, starting at 3 i) keeps its face offsets when
    faces are added (``polygons.add`` copies them), so only the new faces'
    are set. Blender cannot remove elements, so fewer faces, vertices or
    edges than the mesh has, or new faces without edges to hand over
    (Blender's edge rebuild would keep the old edges), take the clearing
    path. ``polygons.add`` of at least one face also drops the mesh's
    cached data (bounds, triangulation, normals) — hence "more faces".
    """
    if mesh.is_editmode or mesh.shape_keys is not None:
        return False
    old_faces = len(mesh.polygons)
    if old_faces == 0 or len(mesh.loops) != 3 * old_faces:
        return False
    if not old_faces < n_faces <= old_faces + MAX_GROWN_FACES:
        return False
    if n_verts < len(mesh.vertices) or engine_mesh.edges is None or len(engine_mesh.edges) < len(mesh.edges):
        return False
    if not edges_fit(engine_mesh.edges, engine_mesh.corner_edges, engine_mesh.faces, n_verts):
        return False
    names = [a.name for a in mesh.attributes]
    if any(name in KEPT and mesh.attributes[name].data_type != KEPT[name] for name in names):
        return False  # Blender 5.0's edge rebuild makes ".select_edge" INT32_2D: a fresh write has a BOOLEAN
    for name in names:
        attr = mesh.attributes.get(name) if name not in KEPT else None
        if attr is not None:  # (a UV map's own flags went with it)
            mesh.attributes.remove(attr)
    mesh.vertices.add(n_verts - len(mesh.vertices))
    polygons = mesh.polygons
    polygons.add(n_faces - old_faces)  # before the corners: it copies the offsets, [old_faces] = 3 old_faces
    mesh.loops.add(3 * (n_faces - old_faces))  # sets the last offset to the new corner count
    for i in range(old_faces + 1, n_faces):
        polygons[i].loop_start = 3 * i
    return True


def write_uv_map(mesh, corner_uv, name=UV_MAP):
    """``corner_uv`` (F, 3, 2) as the active (and render) UV map ``name``, in one raw copy.

    A FLOAT2 corner attribute is a UV map in Blender.
    """
    attr = write_attribute(mesh, name, np.asarray(corner_uv).reshape(-1, 2), domain="CORNER")
    layer = mesh.uv_layers.get(name)
    if layer is not None:
        mesh.uv_layers.active = layer
        layer.active_render = True
    return attr


def write_edges(mesh, engine_mesh, n_vertices, checked=False):
    """Edges and ``.corner_edge`` from the engine mesh when it has them, else Blender's.

    ``update(calc_edges=True)`` rebuilds every edge from the corners (about
    15 ms per 100 k vertices); a mesh from :class:`.remesh.Remesher` after an
    edit carries its edges, kept up to date from the last mesh, and is
    written with two raw copies. After Blender builds them, they are read
    back into a remesher mesh (two raw copies) for the next edit to update.
    ``checked``: the edges were found to fit the faces already (:func:`_grow`).
    """
    edges, corner = engine_mesh.edges, engine_mesh.corner_edges
    n_faces = len(engine_mesh.faces)
    # indices out of range would crash Blender: edges_fit checks them, and
    # spot-checks 4096 corners that their edge joins them to the next corner
    if edges is not None and corner is not None and (
            checked or edges_fit(edges, corner, engine_mesh.faces, n_vertices)):
        e = np.asarray(edges, dtype=np.int32).reshape(-1, 2)
        ce = np.asarray(corner, dtype=np.int32).reshape(-1)
        mesh.edges.add(len(e) - len(mesh.edges))  # a mesh grown in place has some already
        mesh.attributes[".edge_verts"].data.foreach_set("value", e.ravel())
        mesh.attributes[".corner_edge"].data.foreach_set("value", ce)
        mesh.update()
        return
    mesh.update(calc_edges=True)
    if "remesh" in engine_mesh.stats and n_faces:
        e = np.empty(len(mesh.edges) * 2, dtype=np.int32)
        mesh.attributes[".edge_verts"].data.foreach_get("value", e)
        ce = np.empty(n_faces * 3, dtype=np.int32)
        mesh.attributes[".corner_edge"].data.foreach_get("value", ce)
        engine_mesh.edges, engine_mesh.corner_edges = e.reshape(-1, 2), ce.reshape(-1, 3)


def _set_custom_normals(mesh, normals):
    """The field's analytic normals as the mesh's custom normals.

    Blender 5 stores "free" custom normals as a ``custom_normal`` float
    vector point attribute: one ``foreach_set`` (about 3x faster than
    ``normals_split_custom_set_from_vertices``, which encodes them per
    corner, for the same shading). Older versions take the encoding path.
    """
    try:
        attr = mesh.attributes.new("custom_normal", "FLOAT_VECTOR", "POINT")
    except (RuntimeError, TypeError):
        attr = None
    if attr is None or not mesh.has_custom_normals:
        if attr is not None:
            mesh.attributes.remove(attr)
        mesh.normals_split_custom_set_from_vertices(normals)
        return
    attr.data.foreach_set("vector", normals.ravel())
