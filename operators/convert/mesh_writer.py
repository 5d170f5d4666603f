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
    mesh.clear_geometry()
    if len(verts) == 0 or len(faces) == 0:
        mesh.update()
        return mesh
    mesh.vertices.add(len(verts))
    mesh.loops.add(faces.size)
    mesh.polygons.add(len(faces))
    mesh.attributes["position"].data.foreach_set("vector", verts.ravel())
    mesh.attributes[".corner_vert"].data.foreach_set("value", faces.ravel())
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))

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

    write_edges(mesh, engine_mesh, len(verts))
    normals = engine_mesh.normals
    if smooth:
        # faces are smooth unless "sharp_face" says otherwise (clear_geometry removed it)
        if normals is not None and len(normals) == len(verts):
            _set_custom_normals(mesh, np.asarray(normals, dtype=np.float32).reshape(-1, 3))
    else:
        write_attribute(mesh, "sharp_face", np.ones(len(faces), dtype=bool), domain="FACE")
    return mesh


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


def write_edges(mesh, engine_mesh, n_vertices):
    """Edges and ``.corner_edge`` from the engine mesh when it has them, else Blender's.

    ``update(calc_edges=True)`` rebuilds every edge from the corners (about
    15 ms per 100 k vertices); a mesh from :class:`.remesh.Remesher` after an
    edit carries its edges, kept up to date from the last mesh, and is
    written with two raw copies. After Blender builds them, they are read
    back into a remesher mesh (two raw copies) for the next edit to update.
    """
    edges, corner = engine_mesh.edges, engine_mesh.corner_edges
    n_faces = len(engine_mesh.faces)
    # indices out of range would crash Blender: edges_fit checks them, and
    # spot-checks 4096 corners that their edge joins them to the next corner
    if edges is not None and corner is not None and edges_fit(edges, corner, engine_mesh.faces, n_vertices):
        e = np.asarray(edges, dtype=np.int32).reshape(-1, 2)
        ce = np.asarray(corner, dtype=np.int32).reshape(-1)
        mesh.edges.add(len(e))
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
