"""Operators that add: models, sources, existing objects as sources, groups, warps.

Every operator is undo-aware (``bl_options = {'REGISTER', 'UNDO'}``) and its
``poll`` says why it is greyed out (``poll_message_set``).
"""

import math

import bpy
from bpy.props import BoolProperty, EnumProperty
from mathutils import Vector

from ..convert import scene_from_blender as sfb
from ..convert.visibility import hide_from_cameras
from ..properties import BLEND_ITEMS, WARP_ITEMS
from ..runtime.update import update_after_edit
from .common import insertion_parent, link, place, poll_model, poll_object_mode, select_only, unique_name

SOURCE_KINDS = [
    ("POINT", "Point", "Empty: a point blob (scale it non-uniformly for an ellipsoid)", "SPHERE", 0),
    ("ELLIPSOID", "Ellipsoid", "Empty scaled 1 x 0.6 x 0.4: an ellipsoid blob", "MESH_UVSPHERE", 1),
    ("CURVE", "Curve", "Bezier curve skeleton (point radius = thickness)", "CURVE_BEZCURVE", 2),
    ("RING", "Ring", "Closed Bezier circle skeleton (a torus-like blob)", "CURVE_BEZCIRCLE", 3),
    ("MESH_VERTICES", "Mesh Vertices", "Mesh whose vertices are point blobs", "VERTEXSEL", 4),
    ("MESH_EDGES", "Mesh Edges", "Mesh whose edges are segment skeletons", "EDGESEL", 5),
    ("MESH_FACES", "Mesh Faces", "Mesh whose faces are triangle skeletons", "FACESEL", 6),
    ("ARMATURE", "Armature", "Armature whose bones are segments (head/tail radii)", "ARMATURE_DATA", 7),
    ("BOX", "Box", "Algebraic box (the empty's scale sets its size)", "MESH_CUBE", 8),
    ("PLANE", "Plane", "Half space below the empty's XY plane", "MESH_PLANE", 9),
    ("TORUS", "Torus", "Algebraic torus about the empty's Z axis", "MESH_TORUS", 10),
    ("QUADRIC", "Quadric", "General quadric surface", "SURFACE_NSPHERE", 11),
    ("SUPERQUADRIC", "Superquadric", "Barr superellipsoid", "META_CUBE", 12),
    ("SPHERE", "Sphere", "Exact signed-distance sphere (for CSG)", "MESH_UVSPHERE", 13),
]


#: Object types that can be sources.
SOURCE_TYPES = {"EMPTY", "CURVE", "MESH", "ARMATURE", "POINTCLOUD"}


def new_source_object(context, kind, name=None):
    """Create (unlinked-from-tree) Blender data for a source of ``kind``."""
    name = name or unique_name(kind.title().replace("_", ""))
    if kind in {"POINT", "ELLIPSOID", "BOX", "PLANE", "TORUS", "QUADRIC", "SUPERQUADRIC", "SPHERE"}:
        obj = bpy.data.objects.new(name, None)
        obj.empty_display_type = {"BOX": "CUBE", "PLANE": "PLAIN_AXES", "TORUS": "CIRCLE"}.get(kind, "SPHERE")
        obj.empty_display_size = 0.5
        src = obj.implicit.source
        src.shape = "POINT" if kind == "ELLIPSOID" else kind
        if kind == "ELLIPSOID":
            obj.scale = (1.0, 0.6, 0.4)
        if kind in {"BOX", "SUPERQUADRIC"}:
            src.radius = 0.5
        if kind == "TORUS":
            src.radius, src.minor_radius = 0.6, 0.2
    elif kind in {"CURVE", "RING"}:
        cu = bpy.data.curves.new(name, "CURVE")
        cu.dimensions = "3D"
        sp = cu.splines.new("BEZIER")
        if kind == "RING":
            n, r = 4, 1.0
            sp.bezier_points.add(n - 1)
            k = 4.0 / 3.0 * math.tan(math.pi / (2 * n)) * r  # circle handle length
            for i, bp in enumerate(sp.bezier_points):
                a = 2 * math.pi * i / n
                p = Vector((r * math.cos(a), r * math.sin(a), 0.0))
                t = Vector((-math.sin(a), math.cos(a), 0.0)) * k
                bp.co, bp.handle_left, bp.handle_right = p, p - t, p + t
                bp.radius = 1.0
            sp.use_cyclic_u = True
        else:
            sp.bezier_points.add(1)
            a, b = sp.bezier_points
            a.co, a.handle_left, a.handle_right = (-1, 0, 0), (-1.5, -0.5, 0), (-0.5, 0.5, 0)
            b.co, b.handle_left, b.handle_right = (1, 0, 0), (0.5, -0.5, 0), (1.5, 0.5, 0)
            a.radius, b.radius = 1.0, 0.5
        obj = bpy.data.objects.new(name, cu)
        obj.implicit.source.radius = 0.3
    elif kind.startswith("MESH_"):
        me = bpy.data.meshes.new(name)
        verts = [(-0.5, -0.5, 0), (0.5, -0.5, 0), (0.5, 0.5, 0), (-0.5, 0.5, 0)]
        if kind == "MESH_FACES":
            me.from_pydata(verts, [], [(0, 1, 2, 3)])
        elif kind == "MESH_EDGES":
            me.from_pydata(verts, [(0, 1), (1, 2), (2, 3), (3, 0)], [])
        else:
            me.from_pydata(verts, [], [])
        obj = bpy.data.objects.new(name, me)
        src = obj.implicit.source
        src.mesh_elements = kind[5:]
        src.radius = 0.3
        hide_from_cameras(obj)
    elif kind == "ARMATURE":
        arm = bpy.data.armatures.new(name)
        obj = bpy.data.objects.new(name, arm)
    else:
        raise ValueError(f"unknown source kind {kind!r}")
    obj.implicit.role = "SOURCE"
    return obj


def _build_bones(context, obj):
    """Two-bone chain (needs edit mode on the armature)."""
    prev = context.view_layer.objects.active
    context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        eb = obj.data.edit_bones
        a = eb.new("Upper")
        a.head, a.tail = (0, 0, 0), (0, 0, 1)
        b = eb.new("Lower")
        b.head, b.tail = (0, 0, 1), (0, 0, 1.8)
        b.parent, b.use_connect = a, True
        a.head_radius, a.tail_radius, b.tail_radius = 0.35, 0.25, 0.15
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        context.view_layer.objects.active = prev


class IMPLICIT_OT_add_model(bpy.types.Operator):
    """Add an Implicit Model (a mesh whose surface comes from its sources) with one point source"""

    bl_idname = "implicit.add_model"
    bl_label = "Implicit Model"
    bl_options = {"REGISTER", "UNDO"}

    with_source: BoolProperty(name="With a Point Source", default=True)

    @classmethod
    def poll(cls, context):
        return poll_object_mode(cls, context)

    def execute(self, context):
        me = bpy.data.meshes.new("Implicit Model")
        obj = bpy.data.objects.new("Implicit Model", me)
        obj.implicit.role = "MODEL"
        obj.location = context.scene.cursor.location
        link(context, obj)
        if self.with_source:
            src = link(context, new_source_object(context, "POINT"))
            place(context, src, obj, fresh_parent=True)
        select_only(context, obj)
        update_after_edit(obj)
        return {"FINISHED"}


class IMPLICIT_OT_add_source(bpy.types.Operator):
    """Add a source below the active model (or the active group)"""

    bl_idname = "implicit.add_source"
    bl_label = "Add Implicit Source"
    bl_options = {"REGISTER", "UNDO"}

    kind: EnumProperty(name="Kind", items=SOURCE_KINDS, default="POINT")

    @classmethod
    def poll(cls, context):
        return poll_model(cls, context)

    def execute(self, context):
        parent = insertion_parent(context)
        obj = link(context, new_source_object(context, self.kind))
        if self.kind == "ARMATURE":
            _build_bones(context, obj)
        place(context, obj, parent)
        select_only(context, obj)
        update_after_edit(sfb.find_model(parent))
        return {"FINISHED"}


class IMPLICIT_OT_make_source(bpy.types.Operator):
    """Make the selected objects sources of the active model (parenting them to it)"""

    bl_idname = "implicit.make_source"
    bl_label = "Make Sources"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not poll_model(cls, context):
            return False
        if not [o for o in context.selected_objects if o.type in SOURCE_TYPES
                and sfb.role(o) != "MODEL"]:
            cls.poll_message_set("Select empties, curves, meshes or armatures, then the model last")
            return False
        return True

    def execute(self, context):
        parent = insertion_parent(context)
        n = 0
        for o in context.selected_objects:
            if o is parent or sfb.role(o) == "MODEL" or o.type not in SOURCE_TYPES:
                continue
            world = o.matrix_world.copy()
            o.parent = parent
            o.matrix_world = world
            o.implicit.role = "SOURCE"
            if o.type == "MESH":
                o.display_type = "WIRE"
            n += 1
        self.report({"INFO"}, f"{n} source(s) added")
        update_after_edit(sfb.find_model(parent))
        return {"FINISHED"}


def _insert_inner_node(context, make, move_selected):
    """Add the group/warp object ``make()`` under the insertion parent and,
    if asked, move the selected sources of the same model into it (keeping
    their world placement)."""
    parent = insertion_parent(context)
    model = sfb.find_model(parent)
    chosen = [o for o in context.selected_objects
              if sfb.role(o) in sfb.ROLES_IN_TREE and sfb.find_model(o) is model]
    obj = make()
    link(context, obj)
    place(context, obj, parent)
    if move_selected:
        context.view_layer.update()
        for o in chosen:
            world = o.matrix_world.copy()
            o.parent = obj
            o.matrix_world = world
    select_only(context, obj)
    update_after_edit(model)
    return {"FINISHED"}


class IMPLICIT_OT_add_group(bpy.types.Operator):
    """Add a group empty whose children are blended by one rule (move sources into it by parenting)"""

    bl_idname = "implicit.add_group"
    bl_label = "Add Implicit Group"
    bl_options = {"REGISTER", "UNDO"}

    blend: EnumProperty(name="Blend", items=BLEND_ITEMS, default="SMOOTH_UNION")
    move_selected: BoolProperty(
        name="Move Selected Sources In", default=True,
        description="Parent the selected sources of the same model to the new group",
    )

    @classmethod
    def poll(cls, context):
        return poll_model(cls, context)

    def execute(self, context):
        def make():
            obj = bpy.data.objects.new(unique_name("Group"), None)
            obj.empty_display_type = "CUBE"
            obj.empty_display_size = 0.25
            obj.implicit.role = "GROUP"
            obj.implicit.group.blend = self.blend
            return obj

        return _insert_inner_node(context, make, self.move_selected)


class IMPLICIT_OT_add_warp(bpy.types.Operator):
    """Add a warp (twist, bend, taper about the empty's axis, or a lattice) deforming its children"""

    bl_idname = "implicit.add_warp"
    bl_label = "Add Implicit Warp"
    bl_options = {"REGISTER", "UNDO"}

    warp: EnumProperty(name="Warp", items=WARP_ITEMS, default="TWIST")
    move_selected: BoolProperty(name="Move Selected Sources In", default=True)

    @classmethod
    def poll(cls, context):
        return poll_model(cls, context)

    def execute(self, context):
        def make():
            if self.warp == "FFD":
                lat = bpy.data.lattices.new(unique_name("Lattice"))
                lat.points_u = lat.points_v = lat.points_w = 3
                obj = bpy.data.objects.new(lat.name, lat)
                obj.scale = (2.5, 2.5, 2.5)
            else:
                obj = bpy.data.objects.new(unique_name("Warp"), None)
                obj.empty_display_type = "SINGLE_ARROW"
            obj.implicit.role = "WARP"
            obj.implicit.warp.warp = self.warp
            return obj

        return _insert_inner_node(context, make, self.move_selected)

CLASSES = (
    IMPLICIT_OT_add_model,
    IMPLICIT_OT_add_source,
    IMPLICIT_OT_make_source,
    IMPLICIT_OT_add_group,
    IMPLICIT_OT_add_warp,
)
