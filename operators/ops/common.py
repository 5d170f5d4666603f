"""What the operators share: the active model, poll messages, placing new objects."""

import bpy
from mathutils import Matrix, Vector

from ..convert import scene_from_blender as sfb
from ..runtime.update import is_writable


def active_model(context):
    obj = context.active_object
    return sfb.find_model(obj) if obj is not None else None


def poll_model(cls, context, edits=True):
    """Poll of the operators that need an active model (``edits``: one that is not library data)."""
    if context.mode != "OBJECT":
        cls.poll_message_set("Only in Object Mode")
        return False
    model = active_model(context)
    if model is None:
        cls.poll_message_set("The active object is not an Implicit Model or one of its sources")
        return False
    if edits and not is_writable(model):
        cls.poll_message_set("The model is linked from a library: make it local first "
                             "(Object > Relations > Make Local)")
        return False
    return True


def poll_object_mode(cls, context):
    if context.mode != "OBJECT":
        cls.poll_message_set("Only in Object Mode")
        return False
    return True


def end_modal_progress(op, context):
    """Undo what a modal operator's ``invoke`` set up for a long run: its event timer, the window
    manager's progress and the status-bar text (idempotent: ``op._timer`` is cleared)."""
    wm = context.window_manager
    if getattr(op, "_timer", None) is not None:
        wm.event_timer_remove(op._timer)
        op._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)


def link(context, obj):
    coll = context.collection or context.scene.collection
    coll.objects.link(obj)
    return obj


def insertion_parent(context):
    """Where new sources go: the active group/warp, else the active object's model."""
    obj = context.active_object
    if obj is not None and sfb.role(obj) in {"GROUP", "WARP"} and sfb.find_model(obj) is not None:
        return obj
    return active_model(context)


def place(context, obj, parent, fresh_parent=False):
    """Parent ``obj`` and put it at the 3D cursor (world space).

    ``parent.matrix_world`` is current when an operator starts (``bpy.ops`` and the
    window manager evaluate the view layer first), so only a parent made by the same
    operator (``fresh_parent``) needs a view-layer update here; skipping it keeps a
    scripted build of N sources O(N).
    """
    if fresh_parent:
        context.view_layer.update()
    obj.parent = parent
    obj.matrix_parent_inverse = Matrix.Identity(4)
    cursor = context.scene.cursor.location
    obj.location = parent.matrix_world.inverted_safe() @ Vector(cursor)


def select_only(context, obj):
    for o in context.selected_objects:
        o.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj


def unique_name(prefix):
    """Next free object name ``prefix.NNN`` (names order children)."""
    i = 1
    while f"{prefix}.{i:03d}" in bpy.data.objects:
        i += 1
    return f"{prefix}.{i:03d}"
