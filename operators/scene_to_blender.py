"""Engine scene file -> an editable Implicit Model (Blender objects).

The inverse of :mod:`.scene_from_blender`: every node type that module
writes becomes the same kind of Blender object again (balls -> empties,
point clouds -> a vertex mesh, curves -> poly curves, segment and triangle
skeletons -> meshes, blends -> group empties), so a scene exported from
Blender comes back editable. A node type with no Blender counterpart is
refused with its path, before anything is created.
"""

import bpy
import numpy as np
from mathutils import Matrix

from ..implicit_addon.errors import ModelError
from . import scene_from_blender as sfb

_KERNELS = {v: k for k, v in sfb.KERNEL_NAMES.items()}
_BLENDS = {v[0]: k for k, v in sfb.BLENDS.items()}
_WARPS = {"twist", "bend", "taper"}
_LEAVES = {"ball", "balls", "curve", "polyline", "segment", "triangle_mesh", "rectangle", "box"}


def check_importable(d, path="root"):
    """Raise ModelError at the first node that cannot become Blender objects."""
    t = d.get("type")
    if t in _BLENDS:
        for i, c in enumerate(d.get("children", [])):
            check_importable(c, f"{path}.children[{i}]")
    elif t in _WARPS:
        for i, c in enumerate(d.get("children", [])):
            check_importable(c, f"{path}.children[{i}]")
    elif t not in _LEAVES:
        raise ModelError(f"{path}.type", f"node type {t!r} cannot be imported as Blender objects yet")


def _common(obj, d):
    src = obj.implicit.source
    obj.implicit.role = "SOURCE"
    src.kernel = _KERNELS.get(d.get("kernel", "blender"), "BLENDER")
    params = d.get("kernel_params", {})
    if "blobbiness" in params:
        src.blobbiness = params["blobbiness"]
    if "exponent" in params:
        src.exponent = params["exponent"]
    w = d.get("weight", d.get("weights", 1.0))
    src.weight = float(w if np.isscalar(w) else np.mean(w))
    col = d.get("color", (d.get("colors") or [[0.8, 0.8, 0.8, 1.0]])[0])
    src.color = tuple(col) + (1.0,) * (4 - len(col))
    mat = d.get("material", (d.get("materials") or [0])[0])
    src.material_slot = int(mat)
    src.surface = "CONVOLUTION" if d.get("surface") == "convolution" else "DISTANCE"
    return src


def _mesh_object(name, points, edges=(), faces=()):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(p) for p in points], [tuple(e) for e in edges], [tuple(f) for f in faces])
    obj = bpy.data.objects.new(name, me)
    obj.display_type = "WIRE"
    obj.hide_render = True
    return obj


def _radius_attribute(obj, radii):
    attr = obj.data.attributes.new("radius", "FLOAT", "POINT")
    attr.data.foreach_set("value", np.asarray(radii, dtype=np.float32))
    src = obj.implicit.source
    src.thickness = "ATTRIBUTE"
    src.attribute = "radius"
    src.radius = 1.0


def _leaf(d, name):
    t = d["type"]
    if t in {"ball", "rectangle", "box"} or (t == "segment" and _is_capsule(d)):
        obj = bpy.data.objects.new(name, None)
        obj.empty_display_type = "SPHERE"
        src = _common(obj, d)
        src.shape = "POINT"
        src.radius = float(d.get("radius", 1.0))
        m = np.asarray(d.get("transform", np.eye(4)), dtype=np.float64)
        if "center" in d:
            m = m.copy()
            m[:3, 3] += d["center"]
        obj.matrix_basis = Matrix(m.tolist())
        if t == "segment":
            src.extent = (abs(d["end"][0]), 0.0, 0.0)
        elif t in {"rectangle", "box"}:
            hs = list(d["half_size"]) + [0.0]
            src.extent = hs[:3]
        return obj
    if t == "balls":
        obj = _mesh_object(name, d["centers"])
        src = _common(obj, d)
        src.mesh_elements = "VERTICES"
        radii = np.broadcast_to(np.asarray(d["radii"], dtype=np.float64), (len(d["centers"]),))
        _radius_attribute(obj, radii)
        return obj
    if t in {"curve", "polyline"}:
        cu = bpy.data.curves.new(name, "CURVE")
        cu.dimensions = "3D"
        sp = cu.splines.new("POLY")
        pts = d["points"]
        sp.points.add(len(pts) - 1)
        radii = np.broadcast_to(np.asarray(d.get("radii", d.get("radius", 1.0)), dtype=float), (len(pts),))
        for p, r, q in zip(sp.points, radii, pts):
            p.co = (*q, 1.0)
            p.radius = r
        sp.use_cyclic_u = bool(d.get("closed", False))
        obj = bpy.data.objects.new(name, cu)
        src = _common(obj, d)
        src.radius = 1.0
        return obj
    if t == "segment":
        obj = _mesh_object(name, [d["start"], d["end"]], edges=[(0, 1)])
        src = _common(obj, d)
        src.mesh_elements = "EDGES"
        _radius_attribute(obj, np.broadcast_to(d.get("radii", d.get("radius", 1.0)), (2,)))
    else:
        obj = _mesh_object(name, d["vertices"], faces=d["faces"])
        src = _common(obj, d)
        src.mesh_elements = "FACES"
        _radius_attribute(obj, np.broadcast_to(d.get("radii", d.get("radius", 1.0)), (len(d["vertices"]),)))
    if "transform" in d:
        obj.matrix_basis = Matrix(d["transform"])
    return obj


def _is_capsule(d):
    """A segment written by an empty with an X extent (Blender capsule)."""
    a, b = d.get("start"), d.get("end")
    return ("transform" in d and a is not None and b is not None
            and a[1:] == [0.0, 0.0] and b[1:] == [0.0, 0.0] and a[0] == -b[0])


def _build(context, d, parent, index, coll):
    t = d["type"]
    name = f"{index:03d} {d.get('name') or t}"
    if t in _BLENDS or t in _WARPS:
        obj = bpy.data.objects.new(name, None)
        if t in _WARPS:
            obj.implicit.role = "WARP"
            w = obj.implicit.warp
            w.warp = t.upper()
            w.axis = d.get("axis", "z").upper()
            w.amount = d.get("amount", 0.0)
            obj.matrix_basis = Matrix(d.get("transform", np.eye(4).tolist()))
            kids = d["children"]
        else:
            obj.implicit.role = "GROUP"
            _set_group(obj.implicit.group, d)
            kids = d["children"]
        obj.empty_display_type = "CUBE"
        obj.empty_display_size = 0.2
    else:
        obj = _leaf(d, name)
        kids = []
    coll.objects.link(obj)
    world = obj.matrix_basis.copy()
    obj.parent = parent
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = world if parent.implicit.role == "MODEL" else parent.matrix_basis.inverted() @ world
    for i, c in enumerate(kids):
        _build(context, c, obj, i, coll)
    return obj


def _set_group(g, d):
    g.blend = _BLENDS[d["type"]]
    if "radius" in d and np.isscalar(d["radius"]):
        g.blend_radius = d["radius"]
    if "exponent" in d:
        g.ricci_exponent = d["exponent"]
    if "mode" in d and d["type"] == "ricci":
        g.ricci_mode = d["mode"].upper()
    if "mode" in d and d["type"] == "morph":
        g.morph_curve = d["mode"].upper()
    if "factor" in d:
        g.morph_factor = d["factor"]
    if "thumbweight" in d:
        g.thumbweight = d["thumbweight"]
    if "improved" in d:
        g.improved = d["improved"]


def import_scene_dict(context, d, name="Imported Model"):
    """Create a model from a scene dict; returns the model object."""
    sfb.model_from_scene_dict(d)  # validate first: a bad file creates nothing
    root = d["root"]
    check_importable(root)
    me = bpy.data.meshes.new(d.get("name", name))
    model = bpy.data.objects.new(d.get("name", name), me)
    model.implicit.role = "MODEL"
    ms = model.implicit.model
    ms.threshold = d.get("threshold", 0.5)
    if d.get("voxel_size"):
        ms.voxel_size = d["voxel_size"]
    ms.mesher = d.get("mesher", "auto").upper()
    ms.adaptivity = d.get("adaptivity", 0.0)
    coll = context.collection or context.scene.collection
    coll.objects.link(model)
    if root["type"] in _BLENDS:
        _set_group(model.implicit.group, root)
        for i, c in enumerate(root["children"]):
            _build(context, c, model, i, coll)
    else:
        _build(context, root, model, 0, coll)
    return model


def import_scene_file(context, path):
    from ..implicit_addon import scene as engine_scene

    try:
        with open(path, "rb") as f:
            text = f.read()
    except OSError as e:
        raise ModelError("", f"{path}: cannot read ({e.strerror})") from None
    d = engine_scene.parse_json(text)
    if not isinstance(d, dict):
        raise ModelError("", f"{path}: not a scene file (expected a JSON object)")
    return import_scene_dict(context, d, name=bpy.path.display_name_from_filepath(path))
