"""Many blobs in one object: join point-empty sources into one multi-blob mesh source, and back.

A *multi-blob source* is a mesh (or point cloud) source whose vertices are
point blobs, each with its own radius, weight, color and material slot from
the point attributes ``radius``, ``weight``, ``color`` and ``material``
(:func:`..convert.scene_from_blender.blob_attributes`). Hundreds of blobs are
then one object in the outliner, edited in Edit Mode like any mesh (the
surface follows through ``bmesh``), instead of hundreds of empties.

:class:`IMPLICIT_OT_join_blobs` turns the selected point empties of a model
into one such source per parent and kernel; :class:`IMPLICIT_OT_separate_blobs`
turns one back into empties. Both keep, per blob: the position, the radius
(times the empty's uniform scale), the weight, the color, the material slot,
the kernel and its parameters, the name (kept on the mesh as the ID property
``implicit_blob_names``), and the keyframes of the location, radius, weight,
color and material slot (as keyframes of ``vertices[i].co`` and of the
attributes' ``data[i]`` values, with their interpolation and handles).

What one vertex cannot carry stays an empty (each reported): ellipsoids
(non-uniform scale) and extents (capsules, boxes), other shapes, disabled or
hidden sources, sources with children, constraints or drivers, and sources
whose group does not sum its children (only a sum is the same field as one
``balls`` node). Keyframes that cannot be carried are reported and dropped:
animated scale or rotation of a parent between the empty and its group,
``enabled`` and kernel switches, and (going back) the multi-blob object's own
transform or source-setting animation.
"""

import bpy
import numpy as np
from bpy_extras import anim_utils
from mathutils import Matrix

from ..convert import scene_from_blender as sfb
from ..convert.visibility import hide_from_cameras
from ..runtime.update import update_after_edit
from .common import active_model, select_only, unique_name

#: ID property on a multi-blob mesh: the names of the empties it was joined from.
NAMES_PROPERTY = "implicit_blob_names"
#: Source settings copied to and from a multi-blob source (one value for all its blobs).
SHARED = ("kernel", "blobbiness", "exponent")
#: Attribute names a joined source writes (and its settings name).
ATTRIBUTES = {"radius": "radius", "weight": "weight", "color": "color", "material": "material"}


def tree_parent(obj):
    """The group, warp or model whose blend ``obj`` takes part in (through pivots and sources)."""
    p = obj.parent
    while p is not None and sfb.role(p) in {"NONE", "SOURCE"} and not sfb.is_model(p):
        p = p.parent
    return p


def _np(m):
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], dtype=np.float64)


def _uniform_scale(lin, tol=1e-6):
    """``s`` when the 3x3 ``lin`` is ``s`` times a rotation, else ``None``."""
    u, sv, vt = np.linalg.svd(lin)
    if sv.max() <= 0 or sv.max() - sv.min() > tol * sv.max():
        return None
    return float(sv.mean())


def _scaled_identity(lin, tol=1e-6):
    """``s`` when the 3x3 ``lin`` is ``s`` times the identity (a keyframed axis stays that axis)."""
    s = float(np.trace(lin) / 3.0)
    return s if np.allclose(lin, s * np.eye(3), atol=tol * max(abs(s), 1.0)) else None


def channelbag(id_data):
    """The F-curves animating ``id_data`` (its action's channelbag for its slot), or ``None``."""
    ad = getattr(id_data, "animation_data", None)
    if ad is None or ad.action is None:
        return None
    return anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)


def fcurves_of(id_data):
    cb = channelbag(id_data)
    return list(cb.fcurves) if cb is not None else []


def has_drivers(id_data):
    ad = getattr(id_data, "animation_data", None)
    return ad is not None and len(ad.drivers) > 0


def copy_fcurve(fc, target, data_path, index, scale=1.0, offset=0.0):
    """Copy F-curve ``fc`` onto ``target``'s ``data_path[index]`` (``index`` -1: not an array),
    values mapped to ``scale * v + offset``.

    Keys keep their frames, interpolation, easing, handle types and handles
    (mapped alike), and the curve its extrapolation.
    """
    keys = fc.keyframe_points
    if not len(keys):
        return None
    # keyframe_insert makes the curve the way Blender makes it for that property (an integer
    # property's curve evaluates rounded); then the keys are replaced by the mapped copies
    if not target.keyframe_insert(data_path, index=index, frame=keys[0].co[0]):
        return None
    out = channelbag(target).fcurves.find(data_path, index=max(index, 0))
    out.keyframe_points.clear()
    out.keyframe_points.add(len(keys))
    for a, b in zip(keys, out.keyframe_points):
        b.co = (a.co[0], scale * a.co[1] + offset)
        b.interpolation, b.easing = a.interpolation, a.easing
        b.handle_left_type, b.handle_right_type = a.handle_left_type, a.handle_right_type
        b.handle_left = (a.handle_left[0], scale * a.handle_left[1] + offset)
        b.handle_right = (a.handle_right[0], scale * a.handle_right[1] + offset)
        b.back, b.amplitude, b.period = a.back, a.amplitude, a.period
    out.extrapolation = fc.extrapolation
    out.update()
    return out


def pointcloud_from_mesh(mesh, name):
    """A point cloud with ``mesh``'s vertices and point attributes (``mesh`` is used up)."""
    tmp = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(tmp)
    with bpy.context.temp_override(active_object=tmp, object=tmp, selected_objects=[tmp],
                                   selected_editable_objects=[tmp]):
        bpy.ops.object.convert(target="POINTCLOUD")
    pc = tmp.data
    bpy.data.objects.remove(tmp)
    pc.name = name
    return pc


# -- empties -> one source -----------------------------------------------------------

def joinable(obj):
    """``""`` when the empty ``obj`` can be a vertex of a multi-blob source, else why not."""
    src = obj.implicit.source
    if sfb.role(obj) != "SOURCE" or obj.type != "EMPTY":
        return "not an empty source"
    if src.shape != "POINT":
        return f"a {src.shape.lower()}, not a point blob"
    if any(float(v) > 0 for v in src.extent):
        return "has an extent (capsule, rectangle or box)"
    if not src.enabled or obj.hide_viewport or obj.hide_render:
        return "disabled or hidden"
    if obj.children:
        return "has children"
    if len(obj.constraints) or has_drivers(obj):
        return "has constraints or drivers"
    parent = tree_parent(obj)
    if parent is None:
        return "not below a model"
    if sfb.role(parent) != "WARP" and parent.implicit.group.blend != "SUM":
        return f"{parent.name} blends by {parent.implicit.group.blend.replace('_', ' ').title()}, not a sum"
    m = _np(parent.matrix_world.inverted_safe() @ obj.matrix_world)
    if _uniform_scale(m[:3, :3]) is None:
        return "scaled non-uniformly (an ellipsoid)"
    return ""


def _kernel_key(src):
    key = [src.kernel]
    if src.kernel == "GAUSSIAN":
        key.append(round(float(src.blobbiness), 9))
    if src.kernel == "INVERSE_POWER":
        key.append(round(float(src.exponent), 9))
    return tuple(key)


def _carry_object_keys(empty, i, mesh, to_parent, report):
    """Keyframes of ``empty`` -> keyframes of vertex ``i`` of ``mesh`` (what can be carried)."""
    fcs = fcurves_of(empty)
    if not fcs:
        return
    # vertex = A @ (location + delta_location), A the map from the empty's parent space to its
    # group's: constant unless an object between them is animated
    a_np = _np(to_parent @ empty.matrix_basis.inverted_safe())
    lin = _scaled_identity(a_np[:3, :3])
    between, p = [], empty.parent
    while p is not None and p != tree_parent(empty):
        between.append(p)
        p = p.parent
    if any(fcurves_of(b) or has_drivers(b) for b in between):
        lin = None
    radius_scale = _uniform_scale(_np(to_parent)[:3, :3])  # the attribute is radius x the empty's scale
    for fc in fcs:
        path, k = fc.data_path, fc.array_index
        if path == "location" and lin is not None:
            offset = float(a_np[k, 3]) + lin * float(empty.delta_location[k])
            copy_fcurve(fc, mesh, f"vertices[{i}].co", k, lin, offset)
        elif path == "implicit.source.radius":
            copy_fcurve(fc, mesh, f'attributes["radius"].data[{i}].value', -1, radius_scale)
        elif path == "implicit.source.weight":
            copy_fcurve(fc, mesh, f'attributes["weight"].data[{i}].value', -1)
        elif path == "implicit.source.color":
            copy_fcurve(fc, mesh, f'attributes["color"].data[{i}].color', k)
        elif path == "implicit.source.material_slot":
            copy_fcurve(fc, mesh, f'attributes["material"].data[{i}].value', -1)
        elif path in {"rotation_euler", "rotation_quaternion", "rotation_axis_angle"}:
            continue  # a round blob does not turn
        else:
            report.append(f"{empty.name}: keyframes of {path} not carried")


def join(context, empties, report):
    """One multi-blob mesh source per (group, kernel) of ``empties``; returns the new objects."""
    groups = {}
    for o in sorted(empties, key=lambda o: o.name):
        groups.setdefault((tree_parent(o).name, _kernel_key(o.implicit.source)), []).append(o)
    made = []
    for (parent_name, _), members in groups.items():
        parent = bpy.data.objects[parent_name]
        inv = parent.matrix_world.inverted_safe()
        n = len(members)
        co = np.zeros((n, 3))
        radius, weight, material = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int32)
        color = np.zeros((n, 4))
        for i, o in enumerate(members):
            m = inv @ o.matrix_world
            src = o.implicit.source
            co[i] = m.translation[:]
            radius[i] = float(src.radius) * _uniform_scale(_np(m)[:3, :3])
            weight[i], color[i], material[i] = float(src.weight), src.color[:], int(src.material_slot)
        name = unique_name("Blobs")
        me = bpy.data.meshes.new(name)
        me.from_pydata(co.tolist(), [], [])
        for attr, kind, field, values in (("radius", "FLOAT", "value", radius),
                                          ("weight", "FLOAT", "value", weight),
                                          ("color", "FLOAT_COLOR", "color", color.ravel()),
                                          ("material", "INT", "value", material)):
            me.attributes.new(attr, kind, "POINT").data.foreach_set(field, values)
        me[NAMES_PROPERTY] = [o.name for o in members]
        obj = bpy.data.objects.new(name, me)
        for coll in members[0].users_collection:
            coll.objects.link(obj)
        obj.parent = parent
        obj.matrix_parent_inverse = Matrix.Identity(4)
        obj.matrix_basis = Matrix.Identity(4)
        obj.implicit.role = "SOURCE"
        src, first = obj.implicit.source, members[0].implicit.source
        src.mesh_elements, src.thickness, src.attribute = "VERTICES", "ATTRIBUTE", ATTRIBUTES["radius"]
        src.weight_attribute, src.color_attribute = ATTRIBUTES["weight"], ATTRIBUTES["color"]
        src.material_attribute = ATTRIBUTES["material"]
        src.radius, src.weight = 1.0, 1.0
        src.color, src.material_slot = first.color, first.material_slot
        for key in SHARED:
            setattr(src, key, getattr(first, key))
        hide_from_cameras(obj)
        for i, o in enumerate(members):
            _carry_object_keys(o, i, me, inv @ o.matrix_world, report)
        made.append(obj)
        for o in members:
            bpy.data.objects.remove(o, do_unlink=True)
    return made


class IMPLICIT_OT_join_blobs(bpy.types.Operator):
    """Join the selected point sources into one mesh source whose vertices are the blobs (edit
    them in Edit Mode); each keeps its radius, weight, color, material slot, name and keyframes"""

    bl_idname = "implicit.join_blobs"
    bl_label = "Join Blobs"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.mode != "OBJECT":
            cls.poll_message_set("Only in Object Mode")
            return False
        if not [o for o in context.selected_objects if o.type == "EMPTY" and sfb.role(o) == "SOURCE"]:
            cls.poll_message_set("Select point sources (empties) of a model")
            return False
        return True

    def execute(self, context):
        report, chosen = [], []
        for o in context.selected_objects:
            if o.type != "EMPTY" or sfb.role(o) != "SOURCE":
                continue
            why = joinable(o)
            if why:
                report.append(f"{o.name}: {why}, kept as an empty")
            else:
                chosen.append(o)
        if not chosen:
            self.report({"ERROR"}, "Nothing to join: " + "; ".join(report))
            return {"CANCELLED"}
        models = {sfb.find_model(o).name for o in chosen}
        made = join(context, chosen, report)
        select_only(context, made[0])
        for name in models:
            update_after_edit(bpy.data.objects[name])
        for line in report:
            self.report({"WARNING"}, line)
        self.report({"INFO"}, f"{len(chosen)} blobs joined into {len(made)} source(s)")
        return {"FINISHED"}


# -- one source -> empties -----------------------------------------------------------

def separable(obj):
    """``""`` when ``obj`` is a multi-blob source (mesh vertices or a point cloud), else why not."""
    if sfb.role(obj) != "SOURCE":
        return "not a source"
    src = obj.implicit.source
    if obj.type == "MESH" and src.mesh_elements == "VERTICES" and not src.use_particles:
        return ""
    if obj.type == "POINTCLOUD":
        return ""
    return "not a mesh-vertices or point-cloud source"


def blob_values(obj):
    """``(positions in the object's space, radius factors, weights, colors, materials)``."""
    src = obj.implicit.source
    data = obj.data
    if obj.type == "POINTCLOUD":
        n = len(data.points)
        co = np.zeros(n * 3)
        data.attributes["position"].data.foreach_get("vector", co)
        factor = np.ones(n)
        if "radius" in data.attributes:
            data.attributes["radius"].data.foreach_get("value", factor)
    else:
        n = len(data.vertices)
        co = np.zeros(n * 3)
        data.vertices.foreach_get("co", co)
        factor = sfb._point_thickness(obj, data, src)
    weights, colors, materials = sfb.blob_attributes(obj, data.attributes, n, src)
    return co.reshape(-1, 3), factor, weights, colors, materials


def _carry_vertex_keys(obj, empties, to_parent, report):
    """Keyframes of ``obj``'s vertices and blob attributes -> keyframes of the empties."""
    src = obj.implicit.source
    lin = _scaled_identity(_np(to_parent)[:3, :3])
    t = _np(to_parent)[:3, 3]
    scale = _uniform_scale(_np(to_parent)[:3, :3])
    position = "vertices[{}].co" if obj.type == "MESH" else 'attributes["position"].data[{}].vector'
    radius_attr = src.attribute if obj.type == "MESH" and src.thickness == "ATTRIBUTE" else \
        ("radius" if obj.type == "POINTCLOUD" else None)
    targets = {}
    for i in range(len(empties)):
        targets[position.format(i)] = (i, "location", "position")
        if radius_attr:
            targets[f'attributes["{radius_attr}"].data[{i}].value'] = (i, "implicit.source.radius", "radius")
        if src.weight_attribute:
            targets[f'attributes["{src.weight_attribute}"].data[{i}].value'] = (i, "implicit.source.weight",
                                                                                "weight")
        if src.color_attribute:
            targets[f'attributes["{src.color_attribute}"].data[{i}].color'] = (
                i, "implicit.source.color", "color")
        if src.material_attribute:
            targets[f'attributes["{src.material_attribute}"].data[{i}].value'] = (
                i, "implicit.source.material_slot", "material")
    for fc in fcurves_of(obj.data):
        hit = targets.get(fc.data_path)
        if hit is None:
            report.append(f"{obj.data.name}: keyframes of {fc.data_path} not carried")
            continue
        i, path, what = hit
        e = empties[i]
        if what == "position":
            if lin is None:
                report.append(f"{obj.name}: keyframes of vertex {i} not carried (the object is rotated)")
                continue
            copy_fcurve(fc, e, path, fc.array_index, lin, float(t[fc.array_index]))
        elif what == "radius":
            copy_fcurve(fc, e, path, -1, float(src.radius) * scale)
        elif what == "weight":
            copy_fcurve(fc, e, path, -1, float(src.weight))
        elif what == "material":
            copy_fcurve(fc, e, path, -1)
        else:
            copy_fcurve(fc, e, path, fc.array_index)
    for fc in fcurves_of(obj):
        report.append(f"{obj.name}: keyframes of {fc.data_path} not carried")


def separate(context, obj, report):
    """The empties of multi-blob source ``obj`` (which is removed); returns them."""
    parent = tree_parent(obj) or obj.parent
    to_parent = parent.matrix_world.inverted_safe() @ obj.matrix_world
    m = _np(to_parent)
    scale = _uniform_scale(m[:3, :3])
    if scale is None:
        raise ValueError(f"{obj.name} is scaled non-uniformly: its blobs would be ellipsoids; "
                         "apply the scale first (Object > Apply > Scale)")
    co, factor, weights, colors, materials = blob_values(obj)
    names = list(obj.data.get(NAMES_PROPERTY, [])) if obj.type == "MESH" else []
    if len(names) != len(co) or len(set(names)) != len(names):
        names = []
    src = obj.implicit.source
    empties = []
    collections = list(obj.users_collection)
    for i in range(len(co)):
        name = names[i] if names and names[i] not in bpy.data.objects else unique_name(obj.name)
        e = bpy.data.objects.new(name, None)
        e.empty_display_type = "SPHERE"
        for coll in collections:
            coll.objects.link(e)
        e.parent = parent
        e.matrix_parent_inverse = Matrix.Identity(4)
        e.location = (m[:3, :3] @ co[i] + m[:3, 3]).tolist()
        e.implicit.role = "SOURCE"
        s = e.implicit.source
        s.shape = "POINT"
        s.radius = max(float(factor[i] * src.radius * scale), 1e-4)
        e.empty_display_size = s.radius
        s.weight, s.color, s.material_slot = float(weights[i]), colors[i].tolist(), int(materials[i])
        for key in SHARED:
            setattr(s, key, getattr(src, key))
        empties.append(e)
    _carry_vertex_keys(obj, empties, to_parent, report)
    data = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    if data.users == 0:
        (bpy.data.meshes if isinstance(data, bpy.types.Mesh) else bpy.data.pointclouds).remove(data)
    return empties


class IMPLICIT_OT_separate_blobs(bpy.types.Operator):
    """Turn the active multi-blob source (mesh vertices or a point cloud) back into one point
    source (empty) per blob, keeping each blob's radius, weight, color, material slot, name and keyframes"""

    bl_idname = "implicit.separate_blobs"
    bl_label = "Separate Blobs"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.mode != "OBJECT":
            cls.poll_message_set("Only in Object Mode")
            return False
        obj = context.active_object
        why = separable(obj) if obj is not None else "no active object"
        if why:
            cls.poll_message_set(f"The active object is {why}")
            return False
        return True

    def execute(self, context):
        obj = context.active_object
        model = active_model(context)
        report = []
        try:
            empties = separate(context, obj, report)
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if empties:
            select_only(context, empties[0])
            for e in empties[1:]:
                e.select_set(True)
        update_after_edit(model)
        for line in report:
            self.report({"WARNING"}, line)
        self.report({"INFO"}, f"{len(empties)} point sources")
        return {"FINISHED"}


CLASSES = (IMPLICIT_OT_join_blobs, IMPLICIT_OT_separate_blobs)
