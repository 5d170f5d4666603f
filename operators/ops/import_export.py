"""Import and export: engine scene files (JSON) both ways, Blender metaballs in,
and a model's animation out as one scene with keyframe tracks."""

import json

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ...implicit_addon.atomic import atomic_write
from ...implicit_addon.errors import ModelError
from ...implicit_addon.printable import one_line
from ...implicit_addon.scene.writers import format_json
from ..convert import metaballs, scene_to_blender
from ..convert import scene_from_blender as sfb
from ..convert.animated_scene import animated_scene_dict
from ..runtime.update import update_model
from .common import active_model, poll_model, poll_object_mode, select_only


class IMPLICIT_OT_export_scene(bpy.types.Operator, ExportHelper):
    """Export the active model as an Implicit Modeling scene file (JSON)"""

    bl_idname = "implicit.export_scene"
    bl_label = "Export Implicit Scene"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return poll_model(cls, context, edits=False)

    def execute(self, context):
        model = active_model(context)
        try:
            d = sfb.scene_dict_for(model, context.evaluated_depsgraph_get())
            if d["root"] is None:
                raise ModelError("root", "the model has no sources")
            sfb.model_from_scene_dict(d)  # refuse to write a file the engine cannot read
        except (ModelError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        try:  # never leave a half-written file, nor clobber the old one on failure
            atomic_write(self.filepath, json.dumps(d, indent=1).encode("utf-8"))
        except OSError as e:
            self.report({"ERROR"}, f"Cannot write {self.filepath}: {e.strerror or e}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Exported {model.name} to {self.filepath}")
        return {"FINISHED"}


class IMPLICIT_OT_import_scene(bpy.types.Operator, ImportHelper):
    """Import an Implicit Modeling scene file (JSON) as a new model with editable sources"""

    bl_idname = "implicit.import_scene"
    bl_label = "Import Implicit Scene"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    allow_include_outside: BoolProperty(
        name="Allow Includes Outside", default=False,
        description="Let the file's include nodes read files outside its folder (absolute paths, "
                    "'..'): only for files you trust",
    )

    @classmethod
    def poll(cls, context):
        return poll_object_mode(cls, context)

    def execute(self, context):
        try:
            model = scene_to_blender.import_scene_file(context, self.filepath, self.allow_include_outside)
        except (ModelError, ValueError, OSError) as e:
            self.report({"ERROR"}, one_line(e))
            return {"CANCELLED"}
        except (MemoryError, RecursionError, OverflowError, ArithmeticError) as e:  # never a traceback
            self.report({"ERROR"}, one_line(f"Cannot import {self.filepath}: {type(e).__name__}: {e}"))
            return {"CANCELLED"}
        select_only(context, model)
        update_model(model, force=True)
        return {"FINISHED"}


class IMPLICIT_OT_import_metaballs(bpy.types.Operator):
    """Turn the active metaball family into an Implicit Model on the same iso-surface"""

    bl_idname = "implicit.import_metaballs"
    bl_label = "Import Blender Metaballs"
    bl_options = {"REGISTER", "UNDO"}

    hide_original: BoolProperty(name="Hide Metaballs", default=True)

    @classmethod
    def poll(cls, context):
        if context.mode != "OBJECT":
            cls.poll_message_set("Only in Object Mode")
            return False
        obj = context.active_object
        if obj is None or obj.type != "META":
            cls.poll_message_set("Make a Metaball object active")
            return False
        return True

    def execute(self, context):
        try:
            model = metaballs.import_family(context, context.active_object)
        except (ModelError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if self.hide_original:
            for o in metaballs.family(context.active_object):
                o.hide_set(True)
                o.hide_render = True
        select_only(context, model)
        update_model(model, force=True)
        return {"FINISHED"}


class IMPLICIT_OT_export_animation(bpy.types.Operator, ExportHelper):
    """Export the active model with its animation over the scene's frame range as an engine
    scene file (JSON with keyframe tracks), to bake on machines without Blender"""

    bl_idname = "implicit.export_animation"
    bl_label = "Export Animated Scene"
    bl_options = {"REGISTER"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    frame_start: IntProperty(name="Start", default=-1, description="First frame (-1: the scene's)")
    frame_end: IntProperty(name="End", default=-1, description="Last frame (-1: the scene's)")

    @classmethod
    def poll(cls, context):
        return poll_model(cls, context, edits=False)

    def execute(self, context):
        scene = context.scene
        start = scene.frame_start if self.frame_start < 0 else self.frame_start
        end = scene.frame_end if self.frame_end < 0 else self.frame_end
        if end < start:
            self.report({"ERROR"}, f"End frame {end} is before start frame {start}")
            return {"CANCELLED"}
        model = active_model(context)
        try:
            d = animated_scene_dict(context, model, start, end)
            atomic_write(self.filepath, (format_json(d) + "\n").encode("utf-8"))
        except (ModelError, ValueError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        n = len(d["animation"]["tracks"])
        self.report({"INFO"}, f"Exported {model.name}, frames {start}-{end} ({n} tracks) to {self.filepath}")
        return {"FINISHED"}


CLASSES = (
    IMPLICIT_OT_export_scene,
    IMPLICIT_OT_import_scene,
    IMPLICIT_OT_import_metaballs,
    IMPLICIT_OT_export_animation,
)
