"""Operators on an existing model: Update Now, Convert to Mesh, Select Sources."""

import bpy
from bpy.props import BoolProperty

from ..convert import scene_from_blender as sfb
from ..runtime.background import BackgroundUpdates
from ..runtime.update import update_model
from .common import active_model, end_modal_progress, link, poll_model, select_only


class IMPLICIT_OT_update(bpy.types.Operator):
    """Re-mesh the active model now (or every model); from the UI it shows its progress and Esc
    stops it (the model keeps its last good mesh)"""

    bl_idname = "implicit.update"
    bl_label = "Update Now"
    bl_options = {"REGISTER", "UNDO"}

    all: BoolProperty(name="All Models", default=False)

    @classmethod
    def poll(cls, context):
        if context.mode != "OBJECT":
            cls.poll_message_set("Only in Object Mode")
            return False
        if not sfb.model_objects():
            cls.poll_message_set("There is no Implicit Model in this file")
            return False
        return True

    def targets(self, context):
        active = active_model(context)
        return sfb.model_objects() if self.all or active is None else [active]

    def execute(self, context):
        """Mesh in place (scripts, headless runs, redo): nothing to stop."""
        errors = []
        for m in self.targets(context):
            update_model(m, force=True)
            if m.implicit.model.last_error and not m.implicit.model.last_error.startswith("no sources"):
                errors.append(f"{m.name}: {m.implicit.model.last_error}")
        if errors:
            self.report({"WARNING"}, "; ".join(errors))
        return {"FINISHED"}

    def invoke(self, context, event):
        """From the UI: mesh in a worker thread (:mod:`..runtime.background`), Esc stops."""
        if bpy.app.background or context.window is None:
            return self.execute(context)
        self._jobs = BackgroundUpdates(self.targets(context))
        wm = context.window_manager
        if not self._jobs.start():
            return self._end(context)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if self._jobs.handle(event.type, event.value) == "DONE":
            return self._end(context)
        context.window_manager.progress_update(int(100 * self._jobs.fraction))
        context.workspace.status_text_set(self._jobs.status())
        # every event is ours while it meshes: an edit or a frame change now would race the worker
        return {"RUNNING_MODAL"}

    def cancel(self, context):  # a file load or a closed window: stop and wait for the worker
        self._jobs.close()
        self._end(context)

    def _end(self, context):
        end_modal_progress(self, context)
        jobs = self._jobs
        if jobs.errors:
            self.report({"WARNING"}, "; ".join(jobs.errors))
        if jobs.stopped:
            self.report({"INFO"}, f"Stopped: {len(jobs.finished)} of {jobs.total} model(s) meshed "
                                  "(a stopped model keeps its last mesh)")
        return {"FINISHED"} if jobs.finished else {"CANCELLED"}  # an undo step for what was written


class IMPLICIT_OT_convert_to_mesh(bpy.types.Operator):
    """Turn the active model into a plain mesh (optionally keeping the model and its sources); a Manual
    model converts the surface it shows"""

    bl_idname = "implicit.convert_to_mesh"
    bl_label = "Convert to Mesh"
    bl_options = {"REGISTER", "UNDO"}

    keep_model: BoolProperty(
        name="Keep Model", default=False,
        description="Keep the model and its sources and add a plain copy of its mesh",
    )

    @classmethod
    def poll(cls, context):
        return poll_model(cls, context)

    def execute(self, context):
        model = active_model(context)
        manual = model.implicit.model.update_mode == "MANUAL"
        if manual:  # a Manual model converts the surface it shows (Update Now first for a fresh one)
            if not model.data.vertices:
                self.report({"ERROR"}, f"{model.name} is in Manual update mode and shows no surface yet: "
                            "press Update Now first")
                return {"CANCELLED"}
        else:
            update_model(model, force=True)
        if model.implicit.model.last_error and not model.data.vertices:
            self.report({"ERROR"}, model.implicit.model.last_error)
            return {"CANCELLED"}
        if self.keep_model:
            obj = model.copy()
            obj.data = model.data.copy()
            obj.name = model.name + " Mesh"
            obj.parent = None
            obj.matrix_world = model.matrix_world
            obj.implicit.role = "NONE"
            link(context, obj)
        else:
            obj = model
            world = obj.matrix_world.copy()
            for src in reversed(sfb.source_tree(model)):
                bpy.data.objects.remove(src, do_unlink=True)
            obj.implicit.role = "NONE"
            obj.matrix_world = world
        select_only(context, obj)
        return {"FINISHED"}


class IMPLICIT_OT_select_sources(bpy.types.Operator):
    """Select every source, group and warp of the active model"""

    bl_idname = "implicit.select_sources"
    bl_label = "Select Sources"
    bl_options = {"REGISTER", "UNDO"}

    extend: BoolProperty(name="Extend", default=False, description="Keep the current selection")

    @classmethod
    def poll(cls, context):
        if not poll_model(cls, context, edits=False):
            return False
        if not sfb.source_tree(active_model(context)):
            cls.poll_message_set("The model has no sources")
            return False
        return True

    def execute(self, context):
        model = active_model(context)
        if not self.extend:
            for o in context.selected_objects:
                o.select_set(False)
        n = 0
        for o in sfb.source_tree(model):
            if o.visible_get():
                o.select_set(True)
                n += 1
        self.report({"INFO"}, f"{n} object(s) selected")
        return {"FINISHED"}

CLASSES = (
    IMPLICIT_OT_update,
    IMPLICIT_OT_convert_to_mesh,
    IMPLICIT_OT_select_sources,
)
