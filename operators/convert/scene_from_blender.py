"""Blender objects -> engine scene dict.

The only place that knows how a Blender object stands for an engine node.
Everything is read through a depsgraph (``obj.evaluated_get(depsgraph)``),
so the same code serves the live viewport, frame-change handlers and final
renders (where the original datablocks are not animated).

Coordinates are those of the *model object* (its local space): the mesh the
engine returns is written straight into the model's mesh, and moving the
model moves its surface without re-meshing.

Public functions (reused by the runtime, the operators and the bake):

- :func:`find_model` (object -> its model or ``None``),
- :func:`model_objects`, :func:`source_tree`,
- :func:`scene_dict_for` (model, depsgraph, render) -> scene dict,
- :func:`model_from_scene_dict` (scene dict) -> engine ``Scene``,
- :func:`polygonize_settings` (model, render) -> keyword arguments,
- :func:`resolve_voxel_size`, :func:`meshing_box` (a relative resolution's voxel size).
"""

import gc

import numpy as np
from mathutils import Matrix, Vector
from mathutils.geometry import interpolate_bezier

from ...implicit_addon.choices import (
    BLEND_CHOICES,
    CSG_MODE_CHOICES,
    KERNEL_CHOICES,
    MESHER_CHOICES,
    MORPH_MODE_CHOICES,
    RICCI_MODE_CHOICES,
    SURFACE_CHOICES,
    WARP_CHOICES,
)
from ...implicit_addon.scene import schema as scene_schema
from ...implicit_addon.scene.readers import scene_from_dict
from ..properties import resolution_mode, upgrade
from . import resolution

ROLES_IN_TREE = {"SOURCE", "GROUP", "WARP"}

#: Blender kernel enum -> engine kernel name (the engine's table, implicit_addon.choices).
KERNEL_NAMES = KERNEL_CHOICES.names_by_identifier()
#: Blender mesher enum -> engine mesher name.
MESHER_NAMES = MESHER_CHOICES.names_by_identifier()


# ---------------------------------------------------------------------------
# hierarchy


def settings(obj):
    return getattr(obj, "implicit", None)


def role(obj):
    s = settings(obj)
    return s.role if s is not None else "NONE"


def is_model(obj):
    return obj is not None and obj.type == "MESH" and role(obj) == "MODEL"


def find_model(obj):
    """The model ``obj`` belongs to (walking up the parent chain), or ``None``.

    A model is its own model. Objects below a model through objects that are
    not part of the tree (a plain empty used as a pivot) still belong to it.
    """
    seen = 0
    while obj is not None and seen < 10000:
        if is_model(obj):
            return obj
        obj = obj.parent
        seen += 1
    return None


def model_objects(data=None):
    """Every implicit model object in ``bpy.data`` (or the given iterable)."""
    if data is None:
        import bpy

        data = bpy.data.objects
    return [o for o in data if is_model(o)]


def tree_children(obj):
    """Tree children of a model or group, ordered by name.

    Sources are found at any depth below it: through plain objects (a pivot
    empty) and through other sources (ears parented to a head blob join the
    head's group), but not into another group, warp or model, which own
    their subtrees.

    Order matters for Difference and Morph (first child = base / start), so
    it is made deterministic and user-controllable: rename to reorder.
    """
    below = {}
    for c in obj.children_recursive:  # one pass, then walk the parent links
        below.setdefault(c.parent, []).append(c)
    kids = []
    stack = list(below.get(obj, ()))
    while stack:
        c = stack.pop()
        r = role(c)
        if r in ROLES_IN_TREE:
            kids.append(c)
        if r in {"NONE", "SOURCE"}:  # see through it to what is parented below
            stack.extend(below.get(c, ()))
    return sorted(kids, key=lambda c: c.name)


def source_tree(model):
    """All tree objects below ``model`` (depth first, name order)."""
    out = []

    def walk(o):
        for c in tree_children(o):
            out.append(c)
            if role(c) in {"GROUP", "WARP"}:
                walk(c)

    walk(model)
    return out


# ---------------------------------------------------------------------------
# helpers


def _rows(m):
    return [list(r) for r in m]  # a Matrix's rows as lists of (Python) floats


def _np_matrix(m):
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], dtype=np.float64)


def _apply(mat, points):
    """Apply 4x4 numpy ``mat`` to (N, 3) ``points``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ mat[:3, :3].T + mat[:3, 3]


def _mean_scale(mat):
    """Geometric mean of the linear part's scale (radii of skeletons scale by it)."""
    det = abs(np.linalg.det(np.asarray(mat)[:3, :3]))
    return det ** (1.0 / 3.0) if det > 0 else 0.0


class ModelSpace:
    """Matrices of evaluated objects in the model's local space.

    Blender's world matrices are float32: going through them
    (``model_world^-1 @ obj_world``) loses digits as soon as the model sits
    far from the origin, and moving the model would then change every
    source a little. So for plain object parenting without constraints the
    matrix is composed down the parent chain from each object's own
    ``matrix_parent_inverse @ matrix_basis`` (evaluated: animation and
    drivers included); anything else (constraints, bone or vertex
    parenting, an object outside the model's hierarchy like a lattice)
    goes through world space.
    """

    def __init__(self, model, depsgraph):
        self.model = model
        self.depsgraph = depsgraph
        self.model_eval = model.evaluated_get(depsgraph)
        self.world_inv = self.model_eval.matrix_world.inverted_safe()
        self.threshold = float(self.model_eval.implicit.model.threshold)

    def of(self, obj_eval):
        chain = []
        o = obj_eval.original
        while o is not None and o != self.model:
            if o.parent is None or o.parent_type != "OBJECT" or len(o.constraints):
                return self.world_inv @ obj_eval.matrix_world
            chain.append(o)
            o = o.parent
        if o is None:
            return self.world_inv @ obj_eval.matrix_world
        m = None
        for o in reversed(chain):
            e = o.evaluated_get(self.depsgraph)
            local = e.matrix_parent_inverse @ e.matrix_basis
            m = local if m is None else m @ local
        return Matrix.Identity(4) if m is None else m


def _common(src, obj):
    """Fields every primitive carries."""
    d = {
        "name": obj.name,
        "weight": float(src.weight),
        "kernel": KERNEL_NAMES[src.kernel],
        "color": [float(c) for c in src.color],
        "material": int(src.material_slot),
    }
    if src.kernel == "GAUSSIAN":
        d["kernel_params"] = {"blobbiness": float(src.blobbiness)}
    elif src.kernel == "INVERSE_POWER":
        d["kernel_params"] = {"exponent": float(src.exponent)}
    return d


def _surface(src):
    return SURFACE_CHOICES.name_of(src.surface)


def convolves(kernel_item):
    """True if the kernel enum item has a convolution surface (a closed-form integral)."""
    from ...implicit_addon.nodes.convolution import CONVOLUTION_KERNELS

    return KERNEL_NAMES[kernel_item] in CONVOLUTION_KERNELS


# ---------------------------------------------------------------------------
# sources


def empty_source(obj, obj_eval, to_model, src):
    """Empty -> point blob / ellipsoid or an algebraic primitive."""
    m = to_model.of(obj_eval)
    d = _common(src, obj)
    shape = src.shape
    if shape == "POINT":
        ex, ey, ez = (max(float(v), 0.0) for v in src.extent)
        d.update(radius=float(src.radius), transform=_rows(m))
        if ex == ey == ez == 0.0:
            d["type"] = "ball"
        elif ey == ez == 0.0:  # Blender's capsule: a segment along local X
            d.update(type="segment", start=[-ex, 0.0, 0.0], end=[ex, 0.0, 0.0])
        elif ez == 0.0:  # Blender's plane element
            d.update(type="rectangle", half_size=[ex, ey])
        else:  # Blender's cube element
            d.update(type="box", half_size=[ex, ey, ez])
        return d
    # Algebraic primitives are signed distances: keep the transform rigid
    # (a scaled transform would distort the distance) and pass sizes.
    loc, rot, scale = m.decompose()
    rigid = Matrix.LocRotScale(loc, rot, Vector((1.0, 1.0, 1.0)))
    size = np.abs(np.array(scale[:], dtype=np.float64))
    if shape == "BOX":
        return _rounded_box(d, src, rigid, size, to_model.threshold)
    d = {"name": obj.name, "color": d["color"], "material": d["material"], "transform": _rows(rigid)}
    if src.weight < 0:  # a signed distance has no strength; a negative weight means "cut it away"
        d[SUBTRACT] = True
    if shape == "PLANE":
        d.update(type="halfspace", normal=[0.0, 0.0, 1.0], offset=0.0)
    elif shape == "SPHERE":
        d.update(type="sphere", radius=float(src.radius) * float(np.cbrt(size.prod())))
    elif shape == "TORUS":
        s = float(np.cbrt(size.prod()))
        d.update(type="torus", major_radius=float(src.radius) * s, minor_radius=float(src.minor_radius) * s)
    elif shape == "SUPERQUADRIC":
        d.update(type="superellipsoid", radii=(size * src.radius).tolist(),
                 e1=float(src.exponent_1), e2=float(src.exponent_2))
    elif shape == "QUADRIC":
        a, b, c = src.quadric_diagonal
        xy, yz, zx = src.quadric_cross
        gx, gy, gz = src.quadric_linear
        # engine order: A x^2 + B y^2 + C z^2 + 2D xy + 2E xz + 2F yz + 2G x + 2H y + 2J z + K
        d["transform"] = _rows(m)
        d.update(type="quadric", coefficients=[a, b, c, xy / 2, zx / 2, yz / 2, gx / 2, gy / 2, gz / 2,
                                               src.quadric_constant])
    return d


def _rounded_box(d, src, rigid, size, threshold):
    """Box of outer half-size ``scale * radius`` with rounded corners.

    A box skeleton (distance to a solid box through the kernel) has the
    surface ``dist = R k^-1(T / w)``: a box grown by that offset with round
    edges of that radius. So the skeleton is the outer box shrunk by the
    rounding ``rho`` and ``R = rho / k^-1(T / w)`` (``T`` is bound later by
    the model; the offset is solved here for the model's threshold).
    """
    from ...implicit_addon.field.kernels import make_kernel

    outer = size * src.radius
    rho = max(float(src.rounding), 0.02 * float(outer.min()))
    rho = min(rho, float(outer.min()))
    kernel = make_kernel(d["kernel"], **d.get("kernel_params", {})).bind(threshold)
    w = abs(float(src.weight)) or 1.0
    s = kernel.inverse(min(threshold / w, 0.999999))
    if not s > 0:
        raise ValueError(f"{d['name']}: weight {src.weight:g} is too small to reach the threshold")
    d.update(type="box", half_size=np.maximum(outer - rho, 0.0).tolist(), radius=rho / s,
             transform=_rows(rigid))
    return d


def _bezier_samples(spline, resolution):
    pts = list(spline.bezier_points)
    n = len(pts)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0)
    if n == 1:
        return np.array([pts[0].co[:]]), np.array([pts[0].radius])
    segs = list(zip(pts[:-1], pts[1:]))
    if spline.use_cyclic_u:
        segs.append((pts[-1], pts[0]))
    ease = spline.radius_interpolation == "EASE"
    co, rad = [], []
    for a, b in segs:
        samples = interpolate_bezier(a.co, a.handle_right, b.handle_left, b.co, resolution + 1)
        t = np.linspace(0.0, 1.0, resolution + 1)[:-1]
        if ease:
            t = t * t * (3.0 - 2.0 * t)
        co.extend(v[:] for v in samples[:-1])
        rad.extend((1.0 - t) * a.radius + t * b.radius)
    if not spline.use_cyclic_u:
        co.append(pts[-1].co[:])
        rad.append(pts[-1].radius)
    return np.array(co, dtype=np.float64), np.array(rad, dtype=np.float64)


def _nurbs_samples(spline, resolution):
    """Evaluate a NURBS spline and its radii with the same rational basis.

    Cox-de Boor recursion (Piegl & Tiller, *The NURBS Book*, A2.2) over a
    uniform knot vector, clamped when ``use_endpoint_u`` (Blender's
    ``BKE_nurb_knot_calc_u``); cyclic splines wrap ``order - 1`` points.
    """
    pts = list(spline.points)
    n = len(pts)
    order = max(2, min(int(spline.order_u), n))
    cw = np.array([p.co[:] for p in pts], dtype=np.float64)
    rad = np.array([p.radius for p in pts], dtype=np.float64)
    if n < 2:
        return cw[:, :3], rad
    cyclic = spline.use_cyclic_u
    if cyclic:
        cw = np.concatenate([cw, cw[: order - 1]])
        rad = np.concatenate([rad, rad[: order - 1]])
    m = len(cw)
    if spline.use_endpoint_u and not cyclic:
        inner = np.arange(1, m - order + 1, dtype=np.float64)
        knots = np.concatenate([np.zeros(order), inner, np.full(order, m - order + 1.0)])
    else:
        knots = np.arange(m + order, dtype=np.float64)
    t0, t1 = knots[order - 1], knots[m]
    count = max(2, resolution * (n if cyclic else n - 1) + (0 if cyclic else 1))
    t = np.linspace(t0, t1, count, endpoint=not cyclic)
    t = np.minimum(t, t1 - 1e-9)
    basis = ((knots[None, :-1] <= t[:, None]) & (t[:, None] < knots[None, 1:])).astype(np.float64)
    for k in range(2, order + 1):
        new = np.zeros((len(t), len(knots) - k))
        for i in range(len(knots) - k):
            d1 = knots[i + k - 1] - knots[i]
            d2 = knots[i + k] - knots[i + 1]
            if d1 > 0:
                new[:, i] += (t - knots[i]) / d1 * basis[:, i]
            if d2 > 0:
                new[:, i] += (knots[i + k] - t) / d2 * basis[:, i + 1]
        basis = new
    w = cw[:, 3]
    wb = basis * w[None, :]
    denom = wb.sum(axis=1, keepdims=True)
    denom = np.where(denom > 0, denom, 1.0)
    return (wb @ cw[:, :3]) / denom, (wb @ rad) / denom[:, 0]


def curve_polylines(obj_eval, resolution=0):
    """Evaluated polylines of a curve: list of ``(points (N,3), radii (N,), closed)``.

    In the curve object's local space; radii are Blender's per-point
    ``radius`` interpolated like Blender does along the spline.
    """
    out = []
    curve = obj_eval.data
    for spline in curve.splines:
        res = resolution or max(1, int(spline.resolution_u))
        if spline.type == "BEZIER":
            co, rad = _bezier_samples(spline, res)
        elif spline.type == "NURBS":
            co, rad = _nurbs_samples(spline, res)
        else:
            co = np.array([p.co[:3] for p in spline.points], dtype=np.float64).reshape(-1, 3)
            rad = np.array([p.radius for p in spline.points], dtype=np.float64)
        if len(co):
            out.append((co, rad, bool(spline.use_cyclic_u)))
    return out


#: Smallest skeleton radius passed to the engine (Blender allows 0, the
#: engine needs > 0); a zero-radius point thins the surface to nothing.
MIN_RADIUS = 1e-6


def _union(nodes, src, name):
    """Several skeleton pieces of one source as one node.

    Distance surfaces take the nearest piece (``max`` of the kernels is the
    kernel of the minimum distance, since kernels decrease), so joints do
    not bulge; convolution surfaces superpose exactly (``sum``).
    """
    if len(nodes) <= 1:  # an empty source (no edges, no bones) adds nothing
        return nodes
    kind = "sum" if src.surface == "CONVOLUTION" or src.weight < 0 else "max"
    return [{"type": kind, "name": name, "children": nodes}]


def _polyline(src, obj, name, pts, radii, closed):
    d = _common(src, obj)
    d.update(
        type="curve",
        name=name,
        points=np.asarray(pts).tolist(),
        radii=np.maximum(np.asarray(radii, dtype=np.float64), MIN_RADIUS).tolist(),
        closed=bool(closed),
        surface=_surface(src),
    )
    return d


def curve_source(obj, obj_eval, to_model, src):
    """Curve object -> one curve skeleton per spline.

    A spline of a single point is a point skeleton (a ball of that point's
    radius), the limit of a spline whose points all coincide; a curve
    without splines adds nothing.
    """
    m = _np_matrix(to_model.of(obj_eval))
    s = _mean_scale(m) * src.radius
    nodes = []
    for i, (co, rad, closed) in enumerate(curve_polylines(obj_eval, src.curve_resolution)):
        closed = closed and len(co) >= 3
        name = obj.name if i == 0 else f"{obj.name}[{i}]"
        if len(co) == 1:
            d = _common(src, obj)
            d.update(type="ball", name=name, center=_apply(m, co)[0].tolist(),
                     radius=max(float(rad[0] * s), MIN_RADIUS))
            nodes.append(d)
            continue
        nodes.append(_polyline(src, obj, name, _apply(m, co), rad * s, closed))
    return _union(nodes, src, obj.name)


def edge_chains(edges, n_vertices):
    """Split an edge graph into chains: ``[(vertex indices, closed)]``.

    Chains break at vertices whose degree is not 2, so every edge is in
    exactly one chain and a ring of edges becomes one closed polyline.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    adj = [[] for _ in range(n_vertices)]
    for k, (a, b) in enumerate(edges):
        if a != b:
            adj[a].append((b, k))
            adj[b].append((a, k))
    used = np.zeros(len(edges), dtype=bool)
    chains = []

    def walk(start, first_edge, first_next):
        chain = [start, first_next]
        used[first_edge] = True
        cur = first_next
        while len(adj[cur]) == 2:
            nxt = [(v, k) for v, k in adj[cur] if not used[k]]
            if not nxt:
                break
            v, k = nxt[0]
            used[k] = True
            chain.append(v)
            cur = v
        return chain

    for v in range(n_vertices):
        if len(adj[v]) != 2:
            for w, k in adj[v]:
                if not used[k]:
                    chains.append((walk(v, k, w), False))
    for v in range(n_vertices):  # what is left are rings
        for w, k in adj[v]:
            if not used[k]:
                chain = walk(v, k, w)
                closed = chain[-1] == chain[0]
                chains.append((chain[:-1] if closed else chain, closed))
    return chains


def _point_thickness(obj, mesh, src):
    """Per-vertex radius factor from a vertex group or a float attribute."""
    n = len(mesh.vertices)
    if src.thickness == "VERTEX_GROUP" and src.vertex_group:
        vg = obj.vertex_groups.get(src.vertex_group)
        out = np.zeros(n)
        if vg is None:
            raise ValueError(f"{obj.name}: vertex group {src.vertex_group!r} not found")
        gi = vg.index
        for v in mesh.vertices:
            for g in v.groups:
                if g.group == gi:
                    out[v.index] = g.weight
        return out
    if src.thickness == "ATTRIBUTE" and src.attribute:
        attr = mesh.attributes.get(src.attribute)
        if attr is None or attr.domain != "POINT" or attr.data_type not in {"FLOAT", "INT"}:
            raise ValueError(f"{obj.name}: no float point attribute {src.attribute!r}")
        out = np.zeros(n, dtype=np.float64 if attr.data_type == "FLOAT" else np.int64)
        attr.data.foreach_get("value", out)
        return out.astype(np.float64)
    return np.ones(n)


#: Per-blob attributes of mesh-vertex and point-cloud sources: setting -> (accepted data types, kind).
BLOB_ATTRIBUTES = {
    "weight_attribute": ({"FLOAT", "INT"}, "float"),
    "color_attribute": ({"FLOAT_COLOR", "BYTE_COLOR"}, "color"),
    "material_attribute": ({"INT", "INT8"}, "integer"),
}


def _checked_attribute(obj, attributes, setting, src):
    """The named point attribute a blob setting reads, or ``None`` (no name, or no such attribute)."""
    name = getattr(src, setting)
    attr = attributes.get(name) if name else None
    if attr is None:
        return None
    kinds, kind = BLOB_ATTRIBUTES[setting]
    if attr.domain != "POINT" or attr.data_type not in kinds:
        raise ValueError(f"{obj.name}: attribute {name!r} must be a {kind} point attribute "
                         f"(it is {attr.data_type} on {attr.domain})")
    return attr


def blob_attributes(obj, attributes, n, src):
    """Per-blob ``(weights, colors, materials)`` of a source whose points are blobs.

    Each comes from the point attribute its setting names (``weight_attribute``
    scaling the source's Weight, ``color_attribute``, ``material_attribute``
    giving the material slot), or is the source's own value when the
    attribute is absent.
    """
    weights = np.full(n, float(src.weight))
    attr = _checked_attribute(obj, attributes, "weight_attribute", src)
    if attr is not None:
        w = np.zeros(n, dtype=np.float64 if attr.data_type == "FLOAT" else np.int64)
        attr.data.foreach_get("value", w)
        weights = weights * w
    colors = np.tile(np.asarray(src.color, dtype=np.float64), (n, 1))
    attr = _checked_attribute(obj, attributes, "color_attribute", src)
    if attr is not None:
        c = np.zeros(n * 4)
        attr.data.foreach_get("color", c)  # scene-linear for byte colors too
        colors = c.reshape(n, 4)
    materials = np.full(n, int(src.material_slot), dtype=np.int64)
    attr = _checked_attribute(obj, attributes, "material_attribute", src)
    if attr is not None:
        attr.data.foreach_get("value", materials)
        materials = np.maximum(materials, 0)
    return weights, colors, materials


def reads_edit_mesh(obj):
    """True when a mesh source's blobs come from its edit mesh (:func:`edit_mesh_blobs`):
    it is in Edit Mode and has no modifiers between the edit mesh and what it shows."""
    return obj.mode == "EDIT" and obj.data.is_editmode and not any(m.show_viewport for m in obj.modifiers)


def _srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def edit_mesh_blobs(obj):
    """Points and per-blob values of a mesh source in Edit Mode, read through ``bmesh``.

    In Edit Mode the mesh lives in its ``BMesh`` (``obj.data`` holds the
    geometry from before Edit Mode until it is left), so the surface follows
    every move, radius or weight change as it is made. Returns ``(points
    (N, 3) in the object's space, radius factors, weights, colors,
    materials)``, the same values :func:`mesh_source` reads from the mesh
    outside Edit Mode.
    """
    import bmesh

    src = obj.implicit.source
    bm = bmesh.from_edit_mesh(obj.data)
    verts = bm.verts
    n = len(verts)
    co = np.array([v.co[:] for v in verts], dtype=np.float64).reshape(-1, 3)
    layers = verts.layers

    def layer(setting_name, kinds):
        """The bmesh layer of the attribute a setting names, checked like the mesh's."""
        name = getattr(src, setting_name)
        if not name:
            return None, None
        for kind, coll in kinds:
            lay = coll.get(name)
            if lay is not None:
                return kind, lay
        attr = obj.data.attributes.get(name)  # another type or domain: the same message as outside
        if attr is not None and setting_name in BLOB_ATTRIBUTES:
            _checked_attribute(obj, obj.data.attributes, setting_name, src)
        return None, None

    radius = np.ones(n)
    if src.thickness == "VERTEX_GROUP" and src.vertex_group:
        vg = obj.vertex_groups.get(src.vertex_group)
        if vg is None:
            raise ValueError(f"{obj.name}: vertex group {src.vertex_group!r} not found")
        deform = layers.deform.active
        radius = np.zeros(n)
        if deform is not None:
            radius = np.array([v[deform].get(vg.index, 0.0) for v in verts], dtype=np.float64)
    elif src.thickness == "ATTRIBUTE" and src.attribute:
        _, lay = layer("attribute", (("float", layers.float), ("int", layers.int)))
        if lay is None:
            raise ValueError(f"{obj.name}: no float point attribute {src.attribute!r}")
        radius = np.array([v[lay] for v in verts], dtype=np.float64)
    weights = np.full(n, float(src.weight))
    _, lay = layer("weight_attribute", (("float", layers.float), ("int", layers.int)))
    if lay is not None:
        weights = weights * np.array([v[lay] for v in verts], dtype=np.float64)
    colors = np.tile(np.asarray(src.color, dtype=np.float64), (n, 1))
    kind, lay = layer("color_attribute", (("float", layers.float_color), ("byte", layers.color)))
    if lay is not None:
        colors = np.array([v[lay][:] for v in verts], dtype=np.float64).reshape(n, 4)
        if kind == "byte":  # bmesh gives a byte color's stored (sRGB) values; the mesh gives linear
            colors[:, :3] = _srgb_to_linear(colors[:, :3])
    materials = np.full(n, int(src.material_slot), dtype=np.int64)
    _, lay = layer("material_attribute", (("int", layers.int),))
    if lay is not None:
        materials = np.maximum(np.array([v[lay] for v in verts], dtype=np.int64), 0)
    return co, radius, weights, colors, materials


def mesh_source(obj, obj_eval, to_model, src):
    """Mesh object -> point blobs (vertices), segments (edges) or triangles (faces).

    Vertex blobs take per-vertex weights, colors and material slots from the
    point attributes the source names (:func:`blob_attributes`); in Edit Mode
    they are read from the edit mesh (:func:`edit_mesh_blobs`).
    """
    m = _np_matrix(to_model.of(obj_eval))
    if src.mesh_elements == "VERTICES" and reads_edit_mesh(obj):
        co, factor, weights, colors, materials = edit_mesh_blobs(obj)
        return _balls(src, obj, _apply(m, co), factor * src.radius * _mean_scale(m), weights, colors,
                      materials)
    mesh = obj_eval.to_mesh()
    try:
        n = len(mesh.vertices)
        if n == 0:  # nothing (a Geometry Nodes modifier may have made it points: geometry_point_blobs)
            return []
        co = np.zeros(n * 3)
        mesh.vertices.foreach_get("co", co)
        pts = _apply(m, co.reshape(-1, 3))
        radii = _point_thickness(obj, mesh, src) * src.radius * _mean_scale(m)
        d = _common(src, obj)
        if src.mesh_elements == "VERTICES":
            return _balls(src, obj, pts, radii, *blob_attributes(obj, mesh.attributes, n, src))
        if src.mesh_elements == "EDGES":
            e = np.zeros(len(mesh.edges) * 2, dtype=np.int64)
            mesh.edges.foreach_get("vertices", e)
            nodes = []
            for i, (chain, closed) in enumerate(edge_chains(e, n)):
                closed = closed and len(chain) >= 3
                nodes.append(_polyline(src, obj, obj.name if i == 0 else f"{obj.name}[{i}]",
                                       pts[chain], radii[chain], closed))
            return _union(nodes, src, obj.name)
        mesh.calc_loop_triangles()
        t = np.zeros(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", t)
        tris = t.reshape(-1, 3)
        if not len(tris):
            return []
        used = np.unique(tris)
        remap = np.full(n, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        d.update(type="triangle_mesh", vertices=pts[used].tolist(),
                 radii=np.maximum(radii[used], MIN_RADIUS).tolist(), faces=remap[tris].tolist(),
                 surface=_surface(src))
        return [d]
    finally:
        obj_eval.to_mesh_clear()


def armature_source(obj, obj_eval, to_model, src):
    """Armature -> its (posed) bones as segments with head and tail radii."""
    m = _np_matrix(to_model.of(obj_eval))
    s = _mean_scale(m) * src.radius
    nodes = []
    for pb in obj_eval.pose.bones:
        bone = pb.bone
        if src.deform_bones_only and not bone.use_deform:
            continue
        a, b = _apply(m, [pb.head[:], pb.tail[:]])
        d = _common(src, obj)
        d.update(type="segment", name=f"{obj.name}:{bone.name}", start=a.tolist(), end=b.tolist(),
                 radii=[max(bone.head_radius * s, MIN_RADIUS), max(bone.tail_radius * s, MIN_RADIUS)],
                 surface=_surface(src))
        nodes.append(d)
    return _union(nodes, src, obj.name)


def _balls(src, obj, centers, radii, weights=None, colors=None, materials=None):
    """Many point blobs as one vectorized ``balls`` node (or nothing).

    ``weights``, ``colors``, ``materials``: per blob (default: the source's
    own). Blobs of zero radius add nothing and are left out.
    """
    keep = radii > 0
    n = int(keep.sum())
    if not n:
        return []
    d = _common(src, obj)
    weight, color, material = d.pop("weight"), d.pop("color"), d.pop("material")
    # 10^5-10^6 rows of lists: without the cyclic collector, which would rescan every object of
    # Blender's Python each few hundred new lists (seconds at 10^5 blobs; the lists hold no cycles)
    was = gc.isenabled()
    gc.disable()
    try:
        d.update(type="balls", centers=np.asarray(centers)[keep].tolist(), radii=radii[keep].tolist(),
                 weights=weight if weights is None else np.asarray(weights, dtype=np.float64)[keep].tolist(),
                 colors=[color] * n if colors is None else
                 np.asarray(colors, dtype=np.float64)[keep].tolist(),
                 materials=[material] * n if materials is None else
                 np.asarray(materials, dtype=np.int64)[keep].tolist())
    finally:
        if was:
            gc.enable()
    return [d]


class _Alive:
    """RNA value of the ALIVE particle state (read once, from RNA itself)."""

    @property
    def value(self):
        import bpy

        return bpy.types.Particle.bl_rna.properties["alive_state"].enum_items["ALIVE"].value


_ALIVE = _Alive()


def particle_source(obj, obj_eval, to_model, src):
    """Alive particles of every particle system -> point blobs (size scales the radius)."""
    m = _np_matrix(to_model.of(obj_eval))
    world_to_obj = np.linalg.inv(_np_matrix(obj_eval.matrix_world))
    centers, radii = [], []
    for ps in obj_eval.particle_systems:
        parts = ps.particles
        n = len(parts)
        if not n:
            continue
        loc = np.zeros(n * 3)
        parts.foreach_get("location", loc)
        size = np.zeros(n)
        parts.foreach_get("size", size)
        alive = np.zeros(n, dtype=np.int64)
        parts.foreach_get("alive_state", alive)
        ok = alive == _ALIVE.value
        # particle locations are in world space
        centers.append(_apply(m @ world_to_obj, loc.reshape(-1, 3)[ok]))
        radii.append(size[ok] * src.radius * _mean_scale(m @ world_to_obj))
    if not centers:
        return []
    return _balls(src, obj, np.concatenate(centers), np.concatenate(radii))


def cloud_blobs(obj, pc, m, src):
    """A point cloud datablock's points -> point blobs, in the model's space (``m``).

    The radius is the points' ``radius`` attribute times the source's Radius,
    or, with Thickness "Attribute", the float point attribute the source
    names; per-point weights, colors and material slots come from the
    attributes the source names (:func:`blob_attributes`).
    """
    n = len(pc.points)
    co = np.zeros(n * 3)
    pc.attributes["position"].data.foreach_get("vector", co)
    r = np.full(n, 1.0)
    name = src.attribute if src.thickness == "ATTRIBUTE" and src.attribute else "radius"
    attr = pc.attributes.get(name)
    if attr is not None:
        if attr.domain != "POINT" or attr.data_type not in {"FLOAT", "INT"}:
            raise ValueError(f"{obj.name}: no float point attribute {name!r}")
        if attr.data_type == "INT":
            r = np.zeros(n, dtype=np.int64)
        attr.data.foreach_get("value", r)
    elif name != "radius":
        raise ValueError(f"{obj.name}: no float point attribute {name!r}")
    return _balls(src, obj, _apply(m, co.reshape(-1, 3)), r.astype(np.float64) * src.radius * _mean_scale(m),
                  *blob_attributes(obj, pc.attributes, n, src))


def pointcloud_source(obj, obj_eval, to_model, src):
    """Point cloud object -> point blobs (:func:`cloud_blobs`). Edit Mode edits the
    point cloud itself, so the evaluated one is current there too."""
    return cloud_blobs(obj, obj_eval.data, _np_matrix(to_model.of(obj_eval)), src)


def geometry_point_blobs(obj, obj_eval, to_model, src):
    """The points a Geometry Nodes modifier outputs on a mesh object, as blobs (:func:`cloud_blobs`).

    A mesh object's evaluated geometry can hold points beside (or instead
    of) its mesh (*Mesh to Points*, *Distribute Points on Faces*,
    *Points*); ``to_mesh()`` sees only the mesh, so the points are read from
    the evaluated geometry set (``Object.evaluated_geometry()``, Blender
    4.4+). Instances are not points: *Realize Instances* makes them so.
    """
    get = getattr(obj_eval, "evaluated_geometry", None)
    if get is None or not obj_eval.modifiers:
        return []
    geometry = get()  # owns the point cloud: keep it alive while the points are read
    pc = geometry.pointcloud
    if pc is None or not len(pc.points):
        return []
    return cloud_blobs(obj, pc, _np_matrix(to_model.of(obj_eval)), src)


def source_nodes(obj, obj_eval, to_model):
    """Node dicts for one source object (a list: one object may give several).

    Settings are read from the *evaluated* object: during an animation
    render only the evaluated copies carry the animated values.
    """
    src = obj_eval.implicit.source
    if not src.enabled:
        return []
    if obj.type == "EMPTY":
        return [empty_source(obj, obj_eval, to_model, src)]
    if obj.type == "CURVE":
        return curve_source(obj, obj_eval, to_model, src)
    if obj.type == "MESH":
        if src.use_particles:
            return particle_source(obj, obj_eval, to_model, src)
        # a Geometry Nodes point output: its points are blobs too
        return list(mesh_source(obj, obj_eval, to_model, src)) + geometry_point_blobs(obj, obj_eval,
                                                                                      to_model, src)
    if obj.type == "POINTCLOUD":
        return pointcloud_source(obj, obj_eval, to_model, src)
    if obj.type == "ARMATURE":
        return armature_source(obj, obj_eval, to_model, src)
    return []


# ---------------------------------------------------------------------------
# groups and warps

#: Group blend enum -> the node's fields read from the group settings (besides its children).
BLEND_FIELDS = {
    "SMOOTH_UNION": lambda g: {"radius": float(g.blend_radius)},
    "SMOOTH_INTERSECTION": lambda g: {"radius": float(g.blend_radius)},
    "SMOOTH_DIFFERENCE": lambda g: {"radius": float(g.blend_radius)},
    "RICCI": lambda g: {"exponent": float(g.ricci_exponent),
                        "mode": RICCI_MODE_CHOICES.name_of(g.ricci_mode)},
    "MORPH": lambda g: {"factor": float(g.morph_factor), "mode": MORPH_MODE_CHOICES.name_of(g.morph_curve)},
    "OFFSET": lambda g: {"distance": float(g.offset_distance)},
    "SHELL": lambda g: {"thickness": float(g.shell_thickness)},
    "SUPER_ELLIPTIC": lambda g: {
        "radius": float(g.blend_radius), "thumbweight": float(g.thumbweight), "improved": bool(g.improved)},
    "POLYNOMIAL": lambda g: {
        "radius": float(g.blend_radius), "n": int(g.poly_n), "a": float(g.poly_a), "b": float(g.poly_b),
        "mode": CSG_MODE_CHOICES.name_of(g.csg_mode)},
    "P_NORM": lambda g: {
        "radius": float(g.blend_radius), "exponent": float(g.pnorm_exponent),
        "mode": CSG_MODE_CHOICES.name_of(g.csg_mode)},
}


def _no_fields(g):
    return {}


#: Group blend enum -> (engine node type, function group settings -> extra fields).
BLENDS = {c.identifier: (c.name, BLEND_FIELDS.get(c.identifier, _no_fields)) for c in BLEND_CHOICES}


#: Engine node types whose field is signed-distance style (F = T - d).
SDF_TYPES = {"sphere", "torus", "superellipsoid", "halfspace", "quadric"}
#: Blends that take exactly one child (a group of several wraps them in a sum).
SINGLE_CHILD = {"offset", "shell"}
#: Blends that add or compare raw densities: a signed-distance child would
#: swamp them (T - d is hugely negative far away), so such children join by
#: hard union instead (see :func:`group_node`).
DENSITY_BLENDS = {"sum", "max", "ricci", "branch"}
#: Nodes that keep their children's signed-distance style (F = T + phi).
SDF_PRESERVING = {"union", "intersection", "difference", "smooth_union", "smooth_intersection",
                  "smooth_difference", "offset", "shell", "morph", "twist", "bend", "taper", "ffd",
                  "polynomial_blend", "pnorm_blend"}


def is_sdf(d):
    """True if node dict ``d`` is signed-distance style throughout."""
    if d.get("type") in SDF_TYPES:
        return True
    kids = d.get("children")
    return bool(kids) and d.get("type") in SDF_PRESERVING and all(is_sdf(c) for c in kids)


#: Marker (never given to the engine) on a signed-distance source whose
#: weight is negative: :func:`group_node` subtracts it from its siblings.
SUBTRACT = "_subtract"


def _subtracted(group_settings, children, name):
    """``difference(blend(others), subtracted...)``, or ``None`` if nothing is subtracted."""
    neg = [c for c in children if c.get(SUBTRACT)]
    if not neg:
        return None
    for c in neg:
        del c[SUBTRACT]
    pos = [c for c in children if c not in neg]
    if not pos:
        raise ValueError(f"{neg[0].get('name', name)}: a negative weight cuts this shape away, but {name} "
                         "has no positive source to cut it from")
    return {"type": "difference", "name": name, "children": [group_node(group_settings, pos, name)] + neg}


def group_node(group_settings, children, name):
    """A blend/CSG/morph node dict over ``children`` (dicts).

    Algebraic primitives (torus, superellipsoid, half space, quadric) are
    signed distances; in a density blend (sum, max, Ricci) they would not
    mean anything, so there they are combined with the
    blended densities by hard union: ``union(blend(densities), sdf...)``.
    Use a Smooth Union group for a fillet between them. Signed-distance
    sources with a negative weight are cut from the blend of the others
    (``difference``), like negative blobs carve a sum.
    """
    cut = _subtracted(group_settings, children, name)
    if cut is not None:
        return cut
    type_name, extra = BLENDS[group_settings.blend]
    if type_name in DENSITY_BLENDS:
        sdf = [c for c in children if is_sdf(c)]
        dens = [c for c in children if not is_sdf(c)]
        if sdf:
            parts = list(sdf)
            if dens:
                inner = {"type": type_name, "name": name, "children": dens}
                inner.update(extra(group_settings))
                parts.insert(0, inner)
            return parts[0] if len(parts) == 1 else {"type": "union", "name": name, "children": parts}
    if type_name in SINGLE_CHILD and len(children) > 1:
        children = [group_node(_SumSettings, children, name + " (sum)")]
    d = {"type": type_name, "name": name, "children": children}
    d.update(extra(group_settings))
    return d


class _SumSettings:
    blend = "SUM"


def warp_node(obj, obj_eval, to_model, children, depsgraph):
    """Twist / taper / bend about the warp empty's frame, or a lattice FFD."""
    w = obj_eval.implicit.warp
    if len(children) > 1 or any(c.get(SUBTRACT) for c in children):
        children = [group_node(_SumSettings, children, obj.name + " (sum)")]
    kids = children
    if obj.type == "LATTICE" or w.warp == "FFD":
        lat = obj if obj.type == "LATTICE" else w.lattice
        if lat is None:
            raise ValueError(f"{obj.name}: lattice warp has no Lattice object")
        return lattice_node(lat, lat.evaluated_get(depsgraph), to_model, kids, obj.name)
    d = {
        "type": WARP_CHOICES.name_of(w.warp),
        "name": obj.name,
        "transform": _rows(to_model.of(obj_eval)),
        "axis": w.axis.lower(),
        "amount": float(w.amount),
        "children": kids,
    }
    if w.warp == "BEND":
        toward = w.bend_toward.lower()
        if toward == d["axis"]:
            raise ValueError(f"{obj.name}: bend 'Toward' axis must differ from its axis")
        d["toward"] = toward
        if w.use_range:
            d["range"] = [float(w.bend_range[0]), float(w.bend_range[1])]
    if w.normalize:
        d["normalize"] = True
    return d


def lattice_node(lat, lat_eval, to_model, kids, name):
    """Lattice -> free-form deformation (Sederberg & Parry) in the lattice's frame.

    ``transform`` maps the lattice frame to the model; ``lo``/``hi`` is the
    rest grid's box and ``points`` the deformed control points, both in the
    lattice's own space (Blender orders points u fastest, then v, then w).
    Blender deforms meshes with B-spline weights; the engine uses Bernstein
    polynomials, which coincide for 2 points per axis.
    """
    data = lat_eval.data
    u, v, w = data.points_u, data.points_v, data.points_w
    if min(u, v, w) < 2:
        raise ValueError(f"{lat.name}: the lattice needs at least 2 points along each axis")
    co = np.zeros(len(data.points) * 3)
    data.points.foreach_get("co_deform", co)
    rest = np.zeros(len(data.points) * 3)
    data.points.foreach_get("co", rest)
    rest = rest.reshape(-1, 3)
    pts = co.reshape(w, v, u, 3).transpose(2, 1, 0, 3)
    return {
        "type": "ffd",
        "name": name,
        "transform": _rows(to_model.of(lat_eval)),
        "lo": rest.min(axis=0).tolist(),
        "hi": rest.max(axis=0).tolist(),
        "points": pts.tolist(),
        "children": kids,
    }


def _subtree(obj, depsgraph, to_model):
    """Node dicts for the tree children of ``obj`` (model or group)."""
    out = []
    for c in tree_children(obj):
        r = role(c)
        c_eval = c.evaluated_get(depsgraph)
        if not c_eval.is_evaluated:
            # not in this depsgraph: unlinked from the scene, in an excluded
            # collection, or disabled for this kind of evaluation (viewport /
            # render), exactly like Blender treats the object itself
            continue
        if r == "SOURCE":
            out.extend(source_nodes(c, c_eval, to_model))
        elif r == "GROUP":
            g = c_eval.implicit.group
            if not g.enabled:
                continue
            kids = _subtree(c, depsgraph, to_model)
            if kids:
                out.append(group_node(g, kids, c.name))
        elif r == "WARP":
            if not c_eval.implicit.warp.enabled:
                continue
            kids = _subtree(c, depsgraph, to_model)
            if kids:
                out.append(warp_node(c, c_eval, to_model, kids, depsgraph))
    return out


def root_dict(model, depsgraph):
    """The model's blob tree as a node dict, or ``None`` if it has no sources."""
    to_model = ModelSpace(model, depsgraph)
    kids = _subtree(model, depsgraph, to_model)
    if not kids:
        return None
    return group_node(model.evaluated_get(depsgraph).implicit.group, kids, model.name)


def polygonize_settings(model, render=False, depsgraph=None):
    """Keyword arguments for ``polygonize`` from the model's settings.

    ``bounds`` is the model's bounds box when "Limit to Box" is on, else
    ``None`` (the engine derives the region from the field). ``voxel_size`` is
    the viewport's (or with ``render`` the render's); a relative resolution is
    resolved against the model's meshing box, which needs its scene dict (and
    a depsgraph). The attribute groups travel in the scene dict (:func:`scene_dict_for`).
    """
    ms = (model.evaluated_get(depsgraph) if depsgraph is not None else model).implicit.model
    res = resolution.spec(ms, render, mode=resolution_mode(ms))
    kw = dict(voxel_size=res.get("voxel_size"), **meshing_settings(ms))
    if kw["voxel_size"] is None:
        import bpy

        dg = depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get()
        kw["voxel_size"] = scene_dict_for(model, dg, render=render)["voxel_size"]
    return kw


def meshing_settings(ms):
    """``polygonize`` keyword arguments of model settings ``ms`` but the voxel size:
    mesher, adaptivity, memory budget, and the Bounds box when "Limit to Box" is on."""
    return {
        "mesher": MESHER_NAMES[ms.mesher],
        "adaptivity": float(ms.adaptivity),
        "budget_bytes": int(ms.memory_limit) * (1 << 20),
        "bounds": bounds_box(ms) if ms.use_bounds else None,
    }


def meshing_box(engine_model, ms, bounds=None):
    """The box a model is meshed in: ``bounds`` if given, else the field's own
    bounds, else (an unbounded field: planes, quadrics) the model's Bounds box
    grown to hold every bounded leaf's support, so compact sources are never
    cut by it. ``(lo, hi)`` lists, or ``None`` when the field is empty.
    """
    if bounds is not None:
        return bounds
    b = engine_model.bounds()
    if b is not None:
        return None if b.is_empty else (b.lo.tolist(), b.hi.tolist())
    lo, hi = (np.asarray(v, dtype=np.float64) for v in bounds_box(ms))
    for leaf in engine_model.root.leaves():
        lb = leaf.support() or leaf.bounds(leaf.iso)
        if lb is not None and not lb.is_empty:
            lo, hi = np.minimum(lo, lb.lo), np.maximum(hi, lb.hi)
    return lo.tolist(), hi.tolist()


def resolve_voxel_size(d, ms, engine_model=None, bounds=None):
    """Give scene dict ``d`` its ``voxel_size`` (a relative resolution needs the model's box).

    ``engine_model`` (the engine model of ``d``, built here if not given) and
    ``bounds`` (the explicit meshing box) spare a second build. Returns the
    voxel size; ``d`` is changed in place.
    """
    if d.get("voxel_size") is not None:
        return d["voxel_size"]
    res = d["metadata"]["blender"]["resolution"]
    box = None
    if d["root"] is not None:
        if engine_model is None:
            engine_model = model_from_scene_dict(d).model
        box = meshing_box(engine_model, ms, bounds if bounds is not None else d.get("bounds"))
    d["voxel_size"] = resolution.voxel_size(res, box)
    return d["voxel_size"]


def attribute_groups(ms):
    """The engine attribute groups of model settings ``ms``: colors always, rest coordinates by choice."""
    return ["color", "rest"] if ms.rest_coordinates else ["color"]


def bounds_box(ms):
    """The model's meshing box (model local space) as ``(lo, hi)`` lists.

    Raises ValueError when the box is empty (a max below its min).
    """
    lo = np.minimum(ms.bounds_min[:], ms.bounds_max[:])
    hi = np.maximum(ms.bounds_min[:], ms.bounds_max[:])
    if np.any(hi - lo <= 0):
        raise ValueError("Bounds: the meshing box is empty (min and max are equal on an axis)")
    return lo.tolist(), hi.tolist()


def scene_dict_for(model, depsgraph, render=False, resolve=True):
    """The full engine scene dict of ``model`` read through ``depsgraph``.

    ``render`` picks the render resolution. ``root`` is ``None`` for a
    model without (enabled) sources. Raises ``ValueError`` for Blender-side
    problems (a missing vertex group or lattice), naming the object.

    ``metadata.blender.resolution`` records the resolution spec
    (:mod:`.resolution`). With a relative resolution the voxel size depends on
    the model's box, so ``resolve=False`` leaves ``voxel_size`` out (the live
    updater checks for changes first and resolves while meshing, from the
    engine model it builds anyway: :func:`resolve_voxel_size`).
    """
    upgrade(model)  # a model from before resolution modes: say so once, before reading it
    model_eval = model.evaluated_get(depsgraph)
    ms = model_eval.implicit.model
    res = resolution.spec(ms, render, mode=resolution_mode(ms))
    materials = [s.material.name if s.material else "" for s in model_eval.material_slots]
    d = {
        "format": scene_schema.FORMAT,
        "version": scene_schema.VERSION,
        "name": model.name,
        "threshold": float(ms.threshold),
        "voxel_size": res.get("voxel_size"),
        "mesher": MESHER_NAMES[ms.mesher],
        "adaptivity": float(ms.adaptivity),
        "root": root_dict(model, depsgraph),
        # Blender-side settings the mesh depends on (kept as is by the engine;
        # part of the live updater's change signature)
        "metadata": {"blender": {"object": model.name, "memory_limit_mb": int(ms.memory_limit),
                                 "smooth_shading": bool(ms.smooth_shading), "resolution": res}},
    }
    if d["voxel_size"] is None:
        del d["voxel_size"]
    if materials:
        d["materials"] = materials
    if not ms.rest_coordinates:  # the default groups otherwise (files stay short)
        d["attributes"] = attribute_groups(ms)
    if ms.use_bounds:
        d["bounds"] = list(bounds_box(ms))
    if resolve:
        resolve_voxel_size(d, ms)
    return d


def model_from_scene_dict(d):
    """Engine ``Scene`` (model + settings) from a scene dict (raises ModelError)."""
    return scene_from_dict(d)
