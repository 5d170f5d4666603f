"""Viewport handles for the active source: a radius ring to drag, and a weight handle.

:class:`IMPLICIT_GGT_source` shows, around the active empty source, a ring of
the blob's radius facing the viewer (drag it out or in: *Radius*) and above
it a handle whose height is the *Weight* (drag it up or down; red when the
weight is negative). Shift drags finely, Ctrl snaps; right click or Esc
cancels. Releasing pushes one undo step (like any edit) and, with
auto-keying on, keys the property; the model re-meshes live as it changes
(through the property's update, like a panel edit).

The gizmos read and write the source through :func:`radius_get` /
:func:`radius_set` and :func:`weight_get` / :func:`weight_set`
(``target_set_handler``), and turn mouse motion into values with the pure
:func:`drag_radius` and :func:`drag_weight`; :func:`finish_drag` ends a drag.
Those are what the headless tests drive (gizmos do not draw without a GPU).
"""

import math

import bpy
from mathutils import Matrix, Vector

from ..convert import scene_from_blender as sfb

#: Shapes whose Radius is a size the ring can show (their blob or surface radius).
RING_SHAPES = {"POINT", "SPHERE", "TORUS", "BOX", "SUPERQUADRIC"}
#: Shapes with a strength (a weight handle); the exact shapes only take its sign.
WEIGHT_SHAPES = {"POINT", "BOX"}
#: Smallest radius a drag leaves (the property's own minimum).
MIN_RADIUS = 1e-4
#: Weight change per 100 pixels of vertical drag.
WEIGHT_PER_100PX = 0.5
#: The weight handle's height above the ring, in radii per unit of weight.
HANDLE_HEIGHT = 0.5


def gizmo_source(context):
    """The active object when it is an empty source the handles apply to, else ``None``."""
    obj = getattr(context, "object", None)
    if obj is None or obj.type != "EMPTY" or sfb.role(obj) != "SOURCE" or sfb.find_model(obj) is None:
        return None
    if obj.implicit.source.shape not in RING_SHAPES or obj.library is not None:
        return None
    return obj


def world_scale(obj):
    """The mean scale of ``obj``'s world matrix (object-frame radius x this = world radius)."""
    s = obj.matrix_world.to_scale()
    return abs(s[0] * s[1] * s[2]) ** (1.0 / 3.0) or 1.0


def radius_get(obj):
    """The ring's radius: the source's Radius in world units."""
    return float(obj.implicit.source.radius) * world_scale(obj)


def radius_set(obj, value):
    """Set the source's Radius so that the ring's radius is ``value`` (world units)."""
    r = max(float(value) / world_scale(obj), MIN_RADIUS)
    if obj.implicit.source.radius != r:
        obj.implicit.source.radius = r


def weight_get(obj):
    return float(obj.implicit.source.weight)


def weight_set(obj, value):
    if obj.implicit.source.weight != float(value):
        obj.implicit.source.weight = float(value)


def drag_radius(initial, start_distance, distance, precise=False, snap=False):
    """The radius after dragging the ring from ``start_distance`` to ``distance`` (pixels
    from its center): it scales with the distance, a tenth as fast when ``precise``,
    rounded to 2 significant digits when ``snap``."""
    if start_distance <= 0:
        return initial
    factor = distance / start_distance
    if precise:
        factor = 1.0 + (factor - 1.0) / 10.0
    value = max(initial * factor, MIN_RADIUS)
    if snap:
        value = float(f"{value:.2g}")
    return value


def drag_weight(initial, dy, precise=False, snap=False):
    """The weight after dragging its handle ``dy`` pixels up (down: negative)."""
    value = initial + dy / 100.0 * WEIGHT_PER_100PX / (10.0 if precise else 1.0)
    if snap:
        value = round(value * 10.0) / 10.0
    return value


def _undo_push(message):
    """One undo step for a finished drag (gizmo tweaks do not push one themselves)."""
    try:
        if bpy.ops.ed.undo_push.poll():
            bpy.ops.ed.undo_push(message=message)
    except RuntimeError:
        pass


def finish_drag(obj, prop, initial, cancel, scene=None, setter=None):
    """End a drag of source setting ``prop`` of ``obj`` that began at value ``initial``.

    Cancelled: the value goes back (through ``setter`` when given). Else one
    undo step is pushed, and with auto-keying on the property is keyed at
    the current frame. Returns ``"cancelled"``, ``"keyed"`` or ``"done"``.
    """
    src = obj.implicit.source
    if cancel:
        if setter is not None:
            setter(obj, initial)
        else:
            setattr(src, prop, initial)
        return "cancelled"
    _undo_push(f"Implicit Source {prop.title()}")
    scene = scene or bpy.context.scene
    if scene is not None and scene.tool_settings.use_keyframe_insert_auto:
        src.keyframe_insert(prop, frame=scene.frame_current)
        return "keyed"
    return "done"


def _circle(n=48):
    pts = [(math.cos(2 * math.pi * i / n), math.sin(2 * math.pi * i / n), 0.0) for i in range(n)]
    return [p for i in range(n) for p in (pts[i], pts[(i + 1) % n])]


def _handle():
    """A stem from the ring's top (0, 0) up to the handle, and a small square at (0, 1)."""
    s = 0.08
    square = [(-s, 1 - s), (s, 1 - s), (s, 1 + s), (-s, 1 + s)]
    lines = [(0.0, 0.0, 0.0), (0.0, 1.0 - s, 0.0)]
    for i in range(4):
        lines += [(*square[i], 0.0), (*square[(i + 1) % 4], 0.0)]
    return lines


def _scalar(v):
    return float(v[0]) if isinstance(v, (tuple, list)) else float(v)


class _SourceGizmo:
    """What the two handles share: the view-facing frame at the source, the drag's life cycle.

    ``matrix_basis`` (set by the group) is the source's position with the view's
    rotation; each handle draws its unit shape scaled by :meth:`_scale`.
    """

    __slots__ = ()
    bl_target_properties = ({"id": "value", "type": "FLOAT", "array_length": 1},)

    def value(self):
        return _scalar(self.target_get_value("value"))

    def _matrix(self):
        (sx, sy), dy = self._scale()
        return self.matrix_basis @ Matrix.Translation((0.0, dy, 0.0)) @ Matrix.Diagonal((sx, sy, 1.0, 1.0))

    def draw(self, context):
        self.draw_custom_shape(self.shape, matrix=self._matrix())

    def draw_select(self, context, select_id):
        self.draw_custom_shape(self.shape, matrix=self._matrix(), select_id=select_id)

    def invoke(self, context, event):
        from bpy_extras.view3d_utils import location_3d_to_region_2d

        self.initial = self.value()
        center = location_3d_to_region_2d(context.region, context.region_data, self.matrix_basis.translation)
        self.center_2d = center if center is not None else Vector((0.0, 0.0))
        self.start = Vector((event.mouse_region_x, event.mouse_region_y))
        return {"RUNNING_MODAL"}

    def modal(self, context, event, tweak):
        mouse = Vector((event.mouse_region_x, event.mouse_region_y))
        value = self.dragged(mouse, "PRECISE" in tweak, "SNAP" in tweak)
        self.target_set_value("value", value)
        context.area.header_text_set(f"{self.prop.title()} {value:.4g}")
        return {"RUNNING_MODAL"}

    def exit(self, context, cancel):
        context.area.header_text_set(None)
        obj = gizmo_source(context)
        if obj is not None:
            finish_drag(obj, self.prop, self.initial, cancel, context.scene, self.setter)


class IMPLICIT_GT_radius_ring(_SourceGizmo, bpy.types.Gizmo):
    """A ring of the source's radius, facing the viewer: drag it to change the Radius."""

    bl_idname = "IMPLICIT_GT_radius_ring"
    __slots__ = ("shape", "initial", "start", "center_2d")
    prop = "radius"
    setter = staticmethod(radius_set)

    def setup(self):
        if not hasattr(self, "shape"):
            self.shape = self.new_custom_shape("LINES", _circle())

    def _scale(self):
        r = self.value()
        return (r, r), 0.0

    def dragged(self, mouse, precise, snap):
        start = (self.start - self.center_2d).length
        return drag_radius(self.initial, start, (mouse - self.center_2d).length, precise, snap)


class IMPLICIT_GT_weight_handle(_SourceGizmo, bpy.types.Gizmo):
    """A handle above the ring whose height is the Weight: drag it up or down."""

    bl_idname = "IMPLICIT_GT_weight_handle"
    __slots__ = ("shape", "initial", "start", "center_2d", "ring")
    prop = "weight"
    setter = staticmethod(weight_set)

    def setup(self):
        if not hasattr(self, "shape"):
            self.shape = self.new_custom_shape("LINES", _handle())
        self.ring = 1.0

    def _scale(self):
        r = max(self.ring, MIN_RADIUS)
        return (r, HANDLE_HEIGHT * r * self.value()), r

    def dragged(self, mouse, precise, snap):
        return drag_weight(self.initial, mouse.y - self.start.y, precise, snap)


def bind(gizmo, get, set_):
    """Target ``gizmo``'s value at the active source's ``get`` / ``set_`` (looked up on each
    call: a persistent group outlives a change of the active object)."""

    def getter():
        obj = gizmo_source(bpy.context)
        return get(obj) if obj is not None else 0.0

    def setter(value):
        obj = gizmo_source(bpy.context)
        if obj is not None:
            set_(obj, _scalar(value))

    gizmo.target_set_handler("value", get=getter, set=setter)
    return getter, setter


class IMPLICIT_GGT_source(bpy.types.GizmoGroup):
    """Radius ring and weight handle of the active empty source."""

    bl_idname = "IMPLICIT_GGT_source"
    bl_label = "Implicit Source Handles"
    bl_space_type = "VIEW_3D"
    bl_region_type = "WINDOW"
    bl_options = {"3D", "PERSISTENT"}

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT" and gizmo_source(context) is not None

    def setup(self, context):
        self.ring = self.gizmos.new(IMPLICIT_GT_radius_ring.bl_idname)
        bind(self.ring, radius_get, radius_set)
        self.weight = self.gizmos.new(IMPLICIT_GT_weight_handle.bl_idname)
        bind(self.weight, weight_get, weight_set)
        for gz, color in ((self.ring, (0.35, 0.8, 1.0)), (self.weight, (1.0, 0.8, 0.2))):
            gz.color, gz.alpha = color, 0.6
            gz.color_highlight, gz.alpha_highlight = (1.0, 1.0, 1.0), 0.9
            gz.use_draw_modal = True

    def draw_prepare(self, context):
        obj = gizmo_source(context)
        if obj is None:
            return
        rv3d = context.region_data
        rot = rv3d.view_rotation.to_matrix().to_4x4() if rv3d is not None else Matrix.Identity(4)
        basis = Matrix.Translation(obj.matrix_world.translation) @ rot
        self.ring.matrix_basis = basis
        self.weight.matrix_basis = basis
        self.weight.ring = radius_get(obj)
        self.weight.color = (1.0, 0.3, 0.25) if obj.implicit.source.weight < 0 else (1.0, 0.8, 0.2)
        self.weight.hide = obj.implicit.source.shape not in WEIGHT_SHAPES


CLASSES = (IMPLICIT_GT_radius_ring, IMPLICIT_GT_weight_handle, IMPLICIT_GGT_source)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
