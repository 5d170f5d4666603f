"""Engine scene file -> an editable Implicit Model (Blender objects).

The inverse of :mod:`.scene_from_blender`. The file is first loaded by the
engine (validated, ``include`` nodes expanded) and written back inline
(``scene_to_dict``), so every node arrives in its canonical form; each node
then becomes the Blender object that :mod:`.scene_from_blender` turns back
into the same node:

- ball, ellipsoid -> point empty (location, rotation, scale), rectangle /
  box -> point empty with an extent, a few balls -> point empties in a Sum
  group, a point cloud of balls -> a vertex mesh with a ``radius`` attribute;
- curve, polyline, ring -> poly curve (point radii); segment -> capsule empty
  or a one-edge mesh; triangle(s) -> face mesh with per-vertex radii;
- sphere, torus, superellipsoid, half space, quadric -> shaped empties;
- blends, CSG, morph, offset, shell -> group empties; twist, bend, taper ->
  warp empties at the warp's frame; ffd -> a Lattice object; transform -> a
  Sum group empty at that frame, its subtree parented below it.

A node type with no Blender counterpart is refused with its path before
anything is created. A value the engine accepts but a Blender property
cannot hold (a material slot past 32766, a color channel above 1) is never
clamped silently: every property is set through :class:`Checked`, which reads
the value back, and the import is undone with a message naming the node, the
value and the property's range (:func:`import_scene_dict`).
"""

import contextvars

import bpy
import numpy as np
from mathutils import Matrix, Quaternion, Vector

from ...implicit_addon.choices import (
    BLEND_CHOICES,
    CSG_MODE_CHOICES,
    KERNEL_CHOICES,
    MESHER_CHOICES,
    MORPH_MODE_CHOICES,
    RICCI_MODE_CHOICES,
    SHAPE_CHOICES,
    SURFACE_CHOICES,
    WARP_CHOICES,
)
from ...implicit_addon.errors import ModelError
from .visibility import hide_from_cameras

#: Path of the node being built (for messages about values Blender cannot hold).
_NODE = contextvars.ContextVar("node", default="root")


class Checked:
    """A Blender property group whose assignments are read back: a value the property clamps
    (its hard range) raises ModelError at the node being built instead of changing silently."""

    def __init__(self, group):
        object.__setattr__(self, "_group", group)

    def __getattr__(self, name):
        return getattr(self._group, name)

    def __setattr__(self, name, value):
        group = self._group
        setattr(group, name, value)
        got = getattr(group, name)
        if not _holds(got, value):
            prop = group.bl_rna.properties[name]
            lo, hi = getattr(prop, "hard_min", None), getattr(prop, "hard_max", None)
            span = f" ({_num(lo)}..{_num(hi)})" if lo is not None else ""
            raise ModelError(_NODE.get(), f"{_num(value)} does not fit Blender's {prop.name}{span}, which "
                                          f"would make it {_num(got)}; nothing was imported")


def _holds(got, value):
    """``got`` (read back from Blender) is ``value`` to the precision of a float32 property."""
    if isinstance(value, str) or isinstance(got, str):
        return got == value
    a = np.asarray(got, dtype=np.float64).ravel()
    b = np.asarray(value, dtype=np.float64).ravel()
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= 1e-6 * np.maximum(np.abs(b), 1e-30) + 1e-37))


def _num(v):
    if isinstance(v, str) or v is None:
        return repr(v)
    a = np.asarray(v, dtype=np.float64).ravel()
    return f"{a[0]:.6g}" if a.size == 1 else "(" + ", ".join(f"{x:.6g}" for x in a) + ")"


_BLENDS = set(BLEND_CHOICES.names())
_WARPS = set(WARP_CHOICES.names())
_LEAVES = {"ball", "ellipsoid", "balls", "curve", "polyline", "ring", "segment", "triangle", "triangle_mesh",
           "rectangle", "box", "sphere", "torus", "superellipsoid", "halfspace", "quadric"}
#: Up to this many balls of a ``balls`` node become separate empties.
MAX_BALL_EMPTIES = 64


def check_importable(d, path="root"):
    """Raise ModelError at the first node that cannot become Blender objects."""
    t = d.get("type")
    if t in _BLENDS or t in _WARPS or t == "transform":
        for i, c in enumerate(d.get("children", [])):
            check_importable(c, f"{path}.children[{i}]")
    elif t not in _LEAVES:
        raise ModelError(f"{path}.type", f"node type {t!r} cannot be imported as Blender objects")


def _m(d, key="transform"):
    return Matrix(d[key]) if key in d else Matrix.Identity(4)


def _common(obj, d):
    src = Checked(obj.implicit.source)
    obj.implicit.role = "SOURCE"
    src.kernel = KERNEL_CHOICES.identifier_of(d.get("kernel", "blender"))
    params = d.get("kernel_params", {})
    if "blobbiness" in params:
        src.blobbiness = params["blobbiness"]
    if "exponent" in params:
        src.exponent = params["exponent"]
    w = d.get("weight", d.get("weights", 1.0))
    src.weight = float(w if np.isscalar(w) else np.mean(w))
    col = list(d.get("color", (d.get("colors") or [[0.8, 0.8, 0.8, 1.0]])[0]))
    src.color = tuple(col) + (1.0,) * (4 - len(col))
    mat = d.get("material", (d.get("materials") or [0])[0])
    src.material_slot = int(mat)
    src.surface = SURFACE_CHOICES.identifier_of(d.get("surface", "distance"))
    return src


def _empty(name, display="SPHERE", size=0.5):
    obj = bpy.data.objects.new(name, None)
    obj.empty_display_type = display
    obj.empty_display_size = size
    return obj


def _mesh_object(name, points, edges=(), faces=()):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(p) for p in points], [tuple(e) for e in edges], [tuple(f) for f in faces])
    obj = bpy.data.objects.new(name, me)
    hide_from_cameras(obj)
    return obj


def _radius_attribute(obj, radii):
    attr = obj.data.attributes.new("radius", "FLOAT", "POINT")
    attr.data.foreach_set("value", np.asarray(radii, dtype=np.float32))
    src = Checked(obj.implicit.source)
    src.thickness = "ATTRIBUTE"
    src.attribute = "radius"
    src.radius = 1.0


def _radii(d, n):
    return np.broadcast_to(np.asarray(d.get("radii", d.get("radius", 1.0)), dtype=np.float64), (n,))


def _poly_curve(name, points, radii, closed):
    cu = bpy.data.curves.new(name, "CURVE")
    cu.dimensions = "3D"
    sp = cu.splines.new("POLY")
    sp.points.add(len(points) - 1)
    for p, r, q in zip(sp.points, radii, points):
        p.co = (*q, 1.0)
        p.radius = r
    sp.use_cyclic_u = bool(closed)
    return bpy.data.objects.new(name, cu)


def _rotation_to(normal):
    """Rotation taking local +Z to ``normal``."""
    return Vector((0.0, 0.0, 1.0)).rotation_difference(Vector(normal).normalized()).to_matrix().to_4x4()


def leaf(d, name):
    """``(object, model-space matrix)`` for a leaf node dict."""
    t = d["type"]
    m = _m(d)
    if t in {"ball", "ellipsoid", "rectangle", "box", "segment"} and not (
            t == "segment" and not _is_capsule(d)):
        obj = _empty(name)
        src = _common(obj, d)
        src.shape = "POINT"
        src.radius = float(d.get("radius", d.get("radii", [1.0])[0] if t == "segment" else 1.0))
        if "center" in d:
            m = m @ Matrix.Translation(Vector(d["center"]))
        if t == "ellipsoid":
            q = Quaternion(d.get("rotation", (1, 0, 0, 0))).to_matrix().to_4x4()
            m = m @ q @ Matrix.Diagonal((*d.get("scale", (1, 1, 1)), 1.0))
        if t == "segment":
            src.extent = (abs(d["end"][0]), 0.0, 0.0)
        elif t in {"rectangle", "box"}:
            src.extent = (list(d["half_size"]) + [0.0])[:3]
        return obj, m
    if t in {"curve", "polyline"}:
        pts = d["points"]
        obj = _poly_curve(name, pts, _radii(d, len(pts)), d.get("closed", False))
        _common(obj, d).radius = 1.0
        return obj, m
    if t == "ring":
        n, rr = int(d.get("segments", 48)), float(d.get("ring_radius", 1.0))
        a = 2 * np.pi * np.arange(n) / n
        pts = np.stack([rr * np.cos(a), rr * np.sin(a), np.zeros(n)], axis=1)
        obj = _poly_curve(name, pts, np.full(n, float(d.get("radius", 0.25))), True)
        _common(obj, d).radius = 1.0
        return obj, m
    if t == "segment":
        obj = _mesh_object(name, [d["start"], d["end"]], edges=[(0, 1)])
        _common(obj, d).mesh_elements = "EDGES"
        _radius_attribute(obj, _radii(d, 2))
        return obj, m
    if t in {"triangle", "triangle_mesh"}:
        faces = d.get("faces", [[0, 1, 2]])
        obj = _mesh_object(name, d["vertices"], faces=faces)
        _common(obj, d).mesh_elements = "FACES"
        _radius_attribute(obj, _radii(d, len(d["vertices"])))
        return obj, m
    # algebraic (signed-distance) shapes: no kernel, weight 1
    obj = _empty(name, "PLAIN_AXES" if t == "halfspace" else "SPHERE")
    obj.implicit.role = "SOURCE"
    src = Checked(obj.implicit.source)
    col = list(d.get("color", (0.8, 0.8, 0.8, 1.0)))
    src.color = tuple(col) + (1.0,) * (4 - len(col))
    src.material_slot = int(d.get("material", 0))
    src.shape = SHAPE_CHOICES.identifier_of(t)  # sphere, torus, superellipsoid, halfspace, quadric
    if t == "sphere":
        src.radius = float(d["radius"])
        m = m @ Matrix.Translation(Vector(d.get("center", (0, 0, 0))))
    elif t == "torus":
        src.radius, src.minor_radius = float(d["major_radius"]), float(d["minor_radius"])
    elif t == "superellipsoid":
        src.radius = 1.0
        src.exponent_1, src.exponent_2 = float(d.get("e1", 1.0)), float(d.get("e2", 1.0))
        m = m @ Matrix.Diagonal((*d.get("radii", (1, 1, 1)), 1.0))
    elif t == "halfspace":
        n = Vector(d.get("normal", (0, 0, 1))).normalized()
        m = m @ Matrix.Translation(n * float(d.get("offset", 0.0))) @ _rotation_to(n)
    elif t == "quadric":
        a, b, c, dd, e, f, g, h, j, k = d["coefficients"]
        src.quadric_diagonal = (a, b, c)
        src.quadric_cross = (2 * dd, 2 * f, 2 * e)  # xy, yz, zx
        src.quadric_linear = (2 * g, 2 * h, 2 * j)
        src.quadric_constant = k
    return obj, m


def _is_capsule(d):
    """A segment along local X, symmetric about the origin (Blender capsule)."""
    a, b = d.get("start"), d.get("end")
    return (a is not None and b is not None and a[1:] == [0.0, 0.0] and b[1:] == [0.0, 0.0]
            and a[0] == -b[0] and np.isscalar(d.get("radius", 1.0)) and "radii" not in d)


def _set_group(g, d):
    g.blend = BLEND_CHOICES.identifier_of(d["type"])
    if "radius" in d and np.isscalar(d["radius"]):
        g.blend_radius = d["radius"]
    if d["type"] == "ricci":
        g.ricci_exponent = d.get("exponent", 2.0)
        g.ricci_mode = RICCI_MODE_CHOICES.identifier_of(d.get("mode", "union"))
    if d["type"] == "morph":
        g.morph_factor = d.get("factor", 0.0)
        g.morph_curve = MORPH_MODE_CHOICES.identifier_of(d.get("mode", "linear"))
    if d["type"] == "super_elliptic":
        g.thumbweight = d.get("thumbweight", 2.0)
        g.improved = d.get("improved", False)
    if d["type"] == "polynomial_blend":
        g.poly_n, g.poly_a, g.poly_b = int(d.get("n", 1)), d.get("a", 1.0), d.get("b", 0.0)
    if d["type"] == "pnorm_blend":
        g.pnorm_exponent = d.get("exponent", 2.0)
    if d["type"] in {"polynomial_blend", "pnorm_blend"}:
        g.csg_mode = CSG_MODE_CHOICES.identifier_of(d.get("mode", "union"))
    if d["type"] == "offset":
        g.offset_distance = d["distance"]
    if d["type"] == "shell":
        g.shell_thickness = d["thickness"]


def _warp(d, name):
    """``(object, model-space matrix)`` of a warp node."""
    t = d["type"]
    if t == "ffd":
        pts = np.asarray(d["points"], dtype=np.float64)
        u, v, w = pts.shape[:3]
        lat = bpy.data.lattices.new(name)
        lat.points_u, lat.points_v, lat.points_w = u, v, w
        obj = bpy.data.objects.new(name, lat)
        obj.implicit.role = "WARP"
        obj.implicit.warp.warp = WARP_CHOICES.identifier_of("ffd")
        lo, hi = np.asarray(d["lo"]), np.asarray(d["hi"])
        # Blender lays the rest grid out itself (its span depends on the
        # point counts): map the engine's box [lo, hi] onto that grid.
        rest = np.array([p.co[:] for p in lat.points], dtype=np.float64)
        r_lo, r_hi = rest.min(axis=0), rest.max(axis=0)
        r_center = (r_lo + r_hi) / 2
        scale = (hi - lo) / (r_hi - r_lo)
        center = (lo + hi) / 2
        m = (_m(d) @ Matrix.Translation(Vector(center)) @ Matrix.Diagonal((*scale, 1.0))
             @ Matrix.Translation(Vector(-r_center)))
        local = r_center + (pts - center) / scale
        flat = local.transpose(2, 1, 0, 3).reshape(-1, 3)  # Blender: u fastest, then v, then w
        for p, q in zip(lat.points, flat):
            p.co_deform = tuple(q)
        return obj, m
    obj = _empty(name, "SINGLE_ARROW", 0.5)
    obj.implicit.role = "WARP"
    wp = Checked(obj.implicit.warp)
    wp.warp = WARP_CHOICES.identifier_of(t)
    wp.axis = d.get("axis", "x" if t == "bend" else "z").upper()
    wp.amount = d.get("amount", 0.0)
    wp.normalize = d.get("normalize", False)
    if t == "bend":
        wp.bend_toward = d.get("toward", "z").upper()
        if "range" in d:
            wp.use_range = True
            wp.bend_range = d["range"]
    m = _m(d) if "transform" in d else Matrix.Translation(Vector(d.get("center", (0, 0, 0))))
    return obj, m


def _build(d, parent, parent_matrix, index, coll, frame=None, path="root"):
    """Create the objects of node ``d`` (at ``path``) below ``parent`` (model-space ``parent_matrix``).

    ``frame`` maps the node's own coordinates to the model (the product of
    the ``transform`` nodes above it; identity without them).
    """
    _NODE.set(path)
    t = d["type"]
    name = f"{index:03d} {d.get('name') or t}"
    kids = []
    child_path = f"{path}.children"
    frame = Matrix.Identity(4) if frame is None else frame
    if t == "transform":  # an affine placement: a Sum group empty at that frame (Blender parenting)
        frame = frame @ Matrix(d["matrix"])
        obj, m = _empty(name, "ARROWS", 0.3), frame
        obj.implicit.role = "GROUP"
        obj.implicit.group.blend = "SUM"
        kids = d["children"]
    elif t == "balls" and len(d["centers"]) <= MAX_BALL_EMPTIES or t == "balls" and _varied(d):
        obj, m = _empty(name, "CUBE", 0.2), parent_matrix
        obj.implicit.role = "GROUP"
        obj.implicit.group.blend = "SUM"
        kids = _split_balls(d)
        child_path = f"{path}.centers"
    elif t == "balls":
        obj, m = _mesh_object(name, d["centers"]), frame @ _m(d)
        _common(obj, d).mesh_elements = "VERTICES"
        _radius_attribute(obj, _radii(d, len(d["centers"])))
    elif t in _WARPS:
        obj, m = _warp(d, name)
        m = frame @ m
        kids = d["children"]
    elif t in _BLENDS:
        obj, m = _empty(name, "CUBE", 0.2), parent_matrix
        obj.implicit.role = "GROUP"
        _set_group(Checked(obj.implicit.group), d)
        kids = d["children"]
    else:
        obj, m = leaf(d, name)
        m = frame @ m
    coll.objects.link(obj)
    obj.parent = parent
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = parent_matrix.inverted_safe() @ m
    for i, c in enumerate(kids):
        _build(c, obj, m, i, coll, frame, f"{child_path}[{i}]")
    return obj


def _varied(d):
    """Per-ball matrices, weights, colors or materials that one mesh source cannot hold."""
    if "matrices" in d:
        return True
    for key in ("weights", "materials", "colors"):
        v = d.get(key)
        if isinstance(v, list) and len(v) and np.ptp(np.asarray(v, dtype=np.float64), axis=0).max() > 0:
            return True
    return False


def _split_balls(d):
    """One ``ball`` dict per row of a ``balls`` node."""
    n = len(d["centers"])
    out = []
    names = d.get("names") or [f"ball {i}" for i in range(n)]
    for i in range(n):
        b = {"type": "ball", "center": d["centers"][i], "radius": float(_radii(d, n)[i]),
             "name": names[i], "kernel": d.get("kernel", "blender")}
        if "kernel_params" in d:
            b["kernel_params"] = d["kernel_params"]
        for key, one in (("weights", "weight"), ("colors", "color"), ("materials", "material")):
            v = d.get(key)
            if v is not None:
                b[one] = v[i] if isinstance(v, list) else v
        m = np.asarray(d.get("transform", np.eye(4)), dtype=np.float64)
        if "matrices" in d:
            mi = np.asarray(d["matrices"][i], dtype=np.float64)
            if mi.shape == (3, 3):
                full = np.eye(4)
                full[:3, :3] = mi
                mi = full
            # ball frame: transform @ translate(center) @ matrix
            t = np.eye(4)
            t[:3, 3] = b.pop("center")
            b["transform"] = (m @ t @ mi).tolist()
        elif "transform" in d:
            b["transform"] = m.tolist()
        out.append(b)
    return out


def import_scene_dict(context, d, name="Imported Model", base_dir=None, limits=None):
    """Create a model from a scene dict; returns the model object.

    The dict is validated (and its includes expanded, within ``limits``, a
    :class:`~implicit_addon.scene.schema.LoadLimits`) by the engine first,
    and a value Blender cannot hold is refused (:class:`Checked`): a bad file
    creates nothing.
    """
    from ...implicit_addon.scene.readers import scene_from_dict
    from ...implicit_addon.scene.writers import scene_to_dict

    scene = scene_from_dict(d, base_dir=base_dir, limits=limits)
    canon = scene_to_dict(scene)
    root = canon["root"]
    check_importable(root)
    before = _datablocks()
    try:
        return _create(context, canon, name)
    except BaseException:
        _remove_new(before)  # nothing half-made stays in the file
        raise
    finally:
        _NODE.set("root")


#: The datablock collections an import adds to.
_KINDS = ("objects", "meshes", "curves", "lattices", "materials")


def _datablocks():
    return {kind: {id.as_pointer() for id in getattr(bpy.data, kind)} for kind in _KINDS}


def _remove_new(before):
    """Remove every datablock created since ``before`` (:func:`_datablocks`)."""
    for kind in _KINDS:
        coll = getattr(bpy.data, kind)
        for id in [i for i in coll if i.as_pointer() not in before[kind]]:
            coll.remove(id)


#: Material slots a Blender mesh holds (``MAXMAT``; more would abort Blender).
MAX_MATERIAL_SLOTS = 32767


def _create(context, canon, name):
    root = canon["root"]
    materials = canon.get("materials") or []
    if len(materials) > MAX_MATERIAL_SLOTS:
        raise ModelError("materials", f"{len(materials)} material slots, more than a Blender mesh holds "
                                      f"({MAX_MATERIAL_SLOTS}); nothing was imported")
    model_name = canon.get("name") or name
    me = bpy.data.meshes.new(model_name)
    model = bpy.data.objects.new(model_name, me)
    model.implicit.role = "MODEL"
    ms = Checked(model.implicit.model)
    ms.threshold = canon.get("threshold", 0.5)
    if canon.get("voxel_size"):
        ms.voxel_size = canon["voxel_size"]
        ms.render_voxel_size = min(ms.render_voxel_size, canon["voxel_size"])
    elif canon.get("resolution"):
        ms.resolution = canon["resolution"]
        ms.render_resolution = max(ms.render_resolution, canon["resolution"])
    ms.mesher = MESHER_CHOICES.identifier_of(canon.get("mesher", "auto"))
    ms.adaptivity = canon.get("adaptivity", 0.0)
    ms.rest_coordinates = "rest" in canon.get("attributes", ["rest"])  # colors are always on in Blender
    if canon.get("bounds"):  # the author chose the region: keep it
        ms.bounds_min, ms.bounds_max = canon["bounds"]
        ms.use_bounds = True
    for mat_name in materials:
        me.materials.append(bpy.data.materials.get(mat_name) or bpy.data.materials.new(mat_name))
    coll = context.collection or context.scene.collection
    coll.objects.link(model)
    identity = Matrix.Identity(4)
    if root["type"] in _BLENDS:
        _set_group(Checked(model.implicit.group), root)
        for i, c in enumerate(root["children"]):
            _build(c, model, identity, i, coll, path=f"root.children[{i}]")
    else:
        _build(root, model, identity, 0, coll)
    return model


def import_scene_file(context, path, allow_include_outside=False):
    """Import a scene file (relative ``include`` files resolve next to it, confined to its folder
    unless ``allow_include_outside``); the file must be a regular one (a FIFO would block)."""
    import os

    from ...implicit_addon.scene.files import read_file
    from ...implicit_addon.scene.footprint import check_parse
    from ...implicit_addon.scene.readers import parse_json
    from ...implicit_addon.scene.schema import LoadLimits

    limits = LoadLimits(allow_include_outside=allow_include_outside)
    text = read_file(path, limits.max_file_bytes)
    check_parse(text, limits.budget_bytes)
    d = parse_json(text)
    return import_scene_dict(context, d, name=bpy.path.display_name_from_filepath(path),
                             base_dir=os.path.dirname(os.path.abspath(path)), limits=limits)
