"""Bake, Clear Cache and Play Bake: every frame's render mesh into a cache folder beside the .blend.

:class:`IMPLICIT_OT_bake` writes the render-resolution mesh of every frame
of a range into ``//implicit_cache/<cache id>/`` (folder:
:mod:`..runtime.cache`) in the model's format: USD (the engine's writer on
Blender's ``pxr``), Alembic (Blender's exporter, :mod:`.alembic_frame`) or
``.npz`` (:mod:`implicit_addon.animation.cache`), with velocities from central
differences at sub-frames. USD and Alembic bakes then play through a Mesh
Sequence Cache modifier (also without the add-on); the frame handler
(:mod:`..runtime.frames`) checks each frame and meshes live where the cache
is stale or damaged. :class:`IMPLICIT_OT_clear_cache` deletes the cache and
the modifier. Several ``blender -b`` processes may bake chunks of one range
into the same cache (``bpy.ops.implicit.bake(frame_start=.., frame_end=..,
play=False)``); :class:`IMPLICIT_OT_play_bake` then checks the whole range and
attaches the cache (docs/animation.md, *Render farms*).
"""

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty

from ...implicit_addon.animation import bake as engine_bake
from ...implicit_addon.choices import VELOCITY_CHOICES
from ...implicit_addon.errors import ModelError
from ..convert import scene_from_blender as sfb
from ..runtime import cache, frames
from ..runtime.state import STATE
from ..runtime.update import error_message, mesh_model
from . import alembic_frame
from .common import active_model, end_modal_progress, poll_object_mode

_WHICH = [("ACTIVE", "Active", "The active model"), ("ALL", "All", "Every model of the scene")]


def velocity_between(points, d_now, d_before, d_after, dt, mode, fps):
    """Velocity (units per second) at ``points`` from scene dicts at ``t``, ``t -+ dt/2``.

    ``None`` when neither neighbouring time has a valid model.
    """
    from ...implicit_addon.animation.velocity import robust_velocity, surface_velocity

    m = frames.engine_model(d_now)

    def other(d):
        # A neighbouring time without sources or with an invalid model: use this side only.
        if d is d_now or d["root"] is None:
            return m
        try:
            return frames.engine_model(d)
        except (ModelError, ValueError):
            return m

    m0, m1 = other(d_before), other(d_after)
    if m0 is m and m1 is m:
        return None
    if m0 is m or m1 is m:  # one-sided
        return surface_velocity(points, m, m0, m1, dt=dt / 2, mode=VELOCITY_CHOICES.name_of(mode), fps=fps)
    return robust_velocity(points, m, m0, m1, dt=dt, mode=VELOCITY_CHOICES.name_of(mode), fps=fps)


def bake_model(context, model, frame_start, frame_end, dt=engine_bake.BakeSettings.velocity_dt,
               report=None, play=True):
    """Bake ``model``'s render meshes for ``frame_start..frame_end`` into its cache.

    Writes the model's chosen format (``implicit_cache.format``) and, for
    USD and Alembic, makes the model play the cache through a Mesh Sequence
    Cache modifier (``play``; :func:`..runtime.cache.attach`). Returns the
    :class:`~implicit_addon.animation.cache.Cache`. The scene's frame is
    restored afterwards. Raises ModelError (bad model at some frame, a
    cache that cannot be written) and ValueError (unsaved file, no frames).
    ``report(frame, mesh)`` is called after each frame is written.
    """
    steps = bake_steps(context, model, frame_start, frame_end, dt, play)
    while True:
        try:
            f, mesh = next(steps)
        except StopIteration as done:
            return done.value
        if report:
            report(f, mesh)


def bake_steps(context, model, frame_start, frame_end, dt=engine_bake.BakeSettings.velocity_dt, play=True):
    """:func:`bake_model` one frame at a time: a generator that yields ``(frame, mesh)`` after
    each frame is written and returns the Cache.

    Closing it early (Esc in the modal :class:`IMPLICIT_OT_bake`) stops the
    bake: the frames written so far stay in the cache (its index lists
    them), the scene's frame is restored, and the model keeps playing what
    it played before.
    """
    scene = context.scene
    if int(frame_end) < int(frame_start):
        raise ValueError(f"no frames: end frame {frame_end} is before start frame {frame_start}")
    if cache.cache_dir(model) is None and cache.cache_root(model) is None:
        raise ValueError("save the .blend first: the cache goes next to it (//implicit_cache/)")
    d = cache.ensure_cache_id(model)
    ms = model.implicit.model
    mode = model.implicit_cache.velocity
    fmt = cache.frame_format(model)
    res = sfb.resolution.spec(ms, render=True, mode=sfb.resolution_mode(ms))  # recorded in the index
    settings = engine_bake.BakeSettings(
        voxel_size=res.get("voxel_size"), resolution=res.get("voxels"), mesher=sfb.MESHER_NAMES[ms.mesher],
        adaptivity=float(ms.adaptivity), velocity=VELOCITY_CHOICES.name_of(mode), velocity_dt=dt)
    fps = frames.scene_fps(scene)
    writer = engine_bake.CacheWriter(d, settings, fps, source_hash=None, overwrite=True, frame_format=fmt)
    frame0, sub0 = scene.frame_current, scene.frame_subframe

    def dict_at(frame, subframe=0.0):
        scene.frame_set(frame, subframe=subframe)
        return sfb.scene_dict_for(model, context.evaluated_depsgraph_get(), render=True)

    try:
        with writer, STATE.frames_suspended():  # this loop meshes each frame itself
            for f in range(int(frame_start), int(frame_end) + 1):
                now = dict_at(f)
                depsgraph = context.evaluated_depsgraph_get()
                try:
                    # No sources at this frame (all disabled): an empty frame.
                    mesh, _, _ = mesh_model(model, depsgraph, True, scene_dict=now)
                except ModelError as e:
                    raise _at_frame(e, f, now) from None
                if mode != "NONE" and len(mesh.vertices):
                    before = dict_at(f - 1, 1.0 - dt / 2)
                    after = dict_at(f, dt / 2)
                    v = velocity_between(mesh.vertices, now, before, after, dt, mode, fps)
                    if v is not None:
                        mesh.vertex_attributes["velocity"] = v
                try:
                    if fmt == "abc":
                        scene.frame_set(f)
                        def export(path, m=mesh, f=f):
                            alembic_frame.export(context, model, m, f, path)

                        writer.write_file(f, mesh, engine_bake.scene_hash(now), export)
                    else:
                        writer.write(f, mesh, engine_bake.scene_hash(now))
                except ModelError as e:
                    raise _at_frame(e, f, now) from None
                yield f, mesh
    finally:
        scene.frame_set(frame0, subframe=sub0)  # (handlers back on: the viewport follows)
    baked = engine_bake.Cache(d)
    model.implicit_cache.baked_frames = len(baked.frames)
    model.implicit_cache.last_bake = f"{frame_start}-{frame_end} into {d}"
    model.implicit_cache.last_problem = ""
    STATE.forget_frame(model)
    STATE.forget_cache(d)
    if play:
        play_cache(model, baked)
    return baked


def play_cache(model, baked):
    """Play ``baked`` natively (USD, Alembic) or through the add-on (``.npz``: no modifier)."""
    if baked.frame_format == "npz":
        cache.detach(model)
    else:
        cache.attach(model, baked)
    STATE.forget_frame(model)


def _at_frame(error, frame, scene_dict):
    """``error`` (same class) saying the frame, still explainable by
    :func:`..runtime.update.error_message` against the scene dict it came from."""
    e = type(error)(error.path, f"{error.message} (at frame {frame})")
    e.scene_dict = getattr(error, "scene_dict", scene_dict)
    return e


def frame_range(op, scene):
    """``(start, end)`` of an operator's ``frame_start`` / ``frame_end`` (-1: the scene's)."""
    start = scene.frame_start if op.frame_start < 0 else op.frame_start
    end = scene.frame_end if op.frame_end < 0 else op.frame_end
    return start, end


def target_models(context, which):
    """The active object's model (``"ACTIVE"``) or every model of the scene (``"ALL"``)."""
    if which == "ALL":
        return frames.models_in(context.scene)
    m = active_model(context)
    return [m] if m is not None else []


class IMPLICIT_OT_bake(bpy.types.Operator):
    """Bake the render-resolution mesh of every frame into a cache next to the .blend"""

    bl_idname = "implicit.bake"
    bl_label = "Bake Animation"
    bl_options = {"REGISTER"}  # writes files, not undoable data

    frame_start: IntProperty(name="Start", default=-1, description="First frame (-1: the scene's)")
    frame_end: IntProperty(name="End", default=-1, description="Last frame (-1: the scene's)")
    models: EnumProperty(name="Models", items=_WHICH, default="ACTIVE")
    play: BoolProperty(name="Play the Bake", default=True,
                       description="Make the model play the cache (Mesh Sequence Cache for USD and Alembic); "
                                   "farm chunks turn it off and a final Play Bake checks all frames")

    @classmethod
    def poll(cls, context):
        if not poll_object_mode(cls, context):
            return False
        if not bpy.data.filepath:
            cls.poll_message_set("Save the .blend first: the cache is written next to it")
            return False
        if not frames.models_in(context.scene):
            cls.poll_message_set("The scene has no Implicit Model")
            return False
        return True

    def frame_range(self, context):
        return frame_range(self, context.scene)

    def _targets(self, context):
        """``(start, end, models)`` to bake, or ``None`` after reporting why there is nothing."""
        start, end = self.frame_range(context)
        if end < start:
            self.report({"ERROR"}, f"End frame {end} is before start frame {start}")
            return None
        models = target_models(context, self.models)
        if not models:
            self.report({"ERROR"}, "No Implicit Model to bake (select one, or bake All)")
            return None
        return start, end, models

    def execute(self, context):
        """Bake in place (scripts, ``blender -b``, farms): nothing to stop."""
        targets = self._targets(context)
        if targets is None:
            return {"CANCELLED"}
        start, end, models = targets
        context.scene.render.use_lock_interface = True
        wm = context.window_manager
        total = (end - start + 1) * len(models)
        wm.progress_begin(0, total)
        done = 0
        try:
            for model in models:
                def step(f, mesh):
                    nonlocal done
                    done += 1
                    wm.progress_update(done)

                bake_model(context, model, start, end, report=step, play=self.play)
        except (ModelError, ValueError, OSError) as e:
            # "Blob: root.children[0].radius: ... (at frame 2)"
            self.report({"ERROR"}, f"{model.name}: {error_message(e)}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        self.report({"INFO"}, f"Baked frames {start}-{end} of {len(models)} model(s)")
        return {"FINISHED"}

    def invoke(self, context, event):
        """From the UI: one frame per timer event (:class:`BakeSteps`), the status bar says which,
        and Esc stops between two frames (the frames baked so far stay in the cache)."""
        if bpy.app.background or context.window is None:
            return self.execute(context)
        targets = self._targets(context)
        if targets is None:
            return {"CANCELLED"}
        start, end, models = targets
        self._steps = BakeSteps(context, models, start, end, self.play)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.05, window=context.window)
        wm.progress_begin(0, self._steps.total)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        steps = self._steps
        steps.context = context  # the modal's own context, not the invoke's
        if steps.handle(event.type, event.value) == "RUNNING":
            context.window_manager.progress_update(steps.done)
            context.workspace.status_text_set(steps.status())
            return {"RUNNING_MODAL"}  # every event is ours: an edit or a frame change would race the bake
        return self._end(context)

    def cancel(self, context):  # a file load or a closed window
        self._steps.stop()
        self._end(context)

    def _end(self, context):
        end_modal_progress(self, context)
        steps = self._steps
        if steps.error:
            self.report({"ERROR"}, steps.error)
            return {"CANCELLED"}
        self.report({"INFO"}, steps.summary())
        return {"FINISHED"}


class BakeSteps:
    """The modal bake's work: one frame of one model per :meth:`handle` ``TIMER``; ``ESC`` stops.

    ``done`` frames so far of ``total``; ``error`` the one-line message of a
    failure (the bake stops there; the frames before it stay); ``stopped``
    after Esc. Headless tests drive :meth:`handle` with the events the
    operator's ``modal`` receives.
    """

    def __init__(self, context, models, start, end, play=True):
        self.context, self.models, self.start, self.end, self.play = context, list(models), start, end, play
        self.n_models = len(self.models)
        self.total = (end - start + 1) * self.n_models
        self.done, self.frame, self.error, self.stopped = 0, None, "", False
        self._model, self._steps = None, None
        self.context.scene.render.use_lock_interface = True

    def handle(self, event_type, value="PRESS"):
        """One modal event: ``"RUNNING"`` while frames are left, ``"DONE"`` when it is over."""
        if event_type == "ESC" and value == "PRESS":
            self.stop()
        elif event_type == "TIMER" and not self.finished:
            self._step()
        return "DONE" if self.finished else "RUNNING"

    @property
    def finished(self):
        return self.stopped or bool(self.error) or (self._steps is None and not self.models)

    def stop(self):
        """Stop between two frames: the frames written stay in the cache, the frame is restored."""
        if self.finished:
            return
        if self._steps is not None:
            self._steps.close()  # its finally: the scene's frame back, the writer closed
            self._steps = None
        self.stopped = True

    def _step(self):
        try:
            if self._steps is None:
                self._model = self.models.pop(0)
                self._steps = bake_steps(self.context, self._model, self.start, self.end, play=self.play)
            try:
                self.frame, _ = next(self._steps)
                self.done += 1
            except StopIteration:
                self._steps = None
        except (ModelError, ValueError, OSError) as e:
            self._steps = None
            self.error = f"{self._model.name}: {error_message(e)}"

    def status(self):
        name = self._model.name if self._model is not None else ""
        return f"Implicit: baking {name} frame {self.frame} ({self.done}/{self.total}) - Esc to stop"

    def summary(self):
        if self.stopped:
            return (f"Stopped after {self.done} of {self.total} frame(s): the frames baked so far are in "
                    "the cache")
        return f"Baked frames {self.start}-{self.end} of {self.n_models} model(s)"


class IMPLICIT_OT_clear_cache(bpy.types.Operator):
    """Delete the baked cache of the model(s); they re-mesh live again"""

    bl_idname = "implicit.clear_cache"
    bl_label = "Clear Cache"
    bl_options = {"REGISTER"}

    models: EnumProperty(name="Models", items=_WHICH, default="ACTIVE")

    @classmethod
    def poll(cls, context):
        if not target_models(context, "ACTIVE") and not frames.models_in(context.scene):
            cls.poll_message_set("The scene has no Implicit Model")
            return False
        return True

    def execute(self, context):
        removed = 0
        for model in target_models(context, self.models):
            cache.detach(model)  # live meshing again, also where the add-on is not installed
            d = cache.cache_dir(model)
            if d is not None:
                try:
                    removed += engine_bake.clear_cache(d)
                except ModelError as e:  # a folder that is not a cache: never deleted
                    self.report({"ERROR"}, f"{model.name}: {e}")
                    return {"CANCELLED"}
                STATE.forget_cache(d)
            cs = model.implicit_cache
            cs.baked_frames, cs.last_bake, cs.last_problem = 0, "", ""
            STATE.forget_frame(model)
        frames.on_frame_change(context.scene, context.evaluated_depsgraph_get())
        self.report({"INFO"}, f"Removed {removed} cache file(s)")
        return {"FINISHED"}


def check_range(baked, start, end):
    """``None`` when every frame of ``start..end`` is in ``baked`` and verifies, else the first problem."""
    problems = baked.problems(range(int(start), int(end) + 1))
    if not problems:
        return None
    missing = [f for f in problems if f not in baked.frames]
    head = f"{len(problems)} of {int(end) - int(start) + 1} frames bad or missing"
    if missing:
        head += f" (first missing: {min(missing)})"
    return f"{head}; {problems[min(problems)]}"


class IMPLICIT_OT_play_bake(bpy.types.Operator):
    """Check that every frame of the range is baked and intact, then play the cache (farm's last step)"""

    bl_idname = "implicit.play_bake"
    bl_label = "Play Bake"
    bl_options = {"REGISTER", "UNDO"}  # adds a modifier and a cache file datablock

    frame_start: IntProperty(name="Start", default=-1, description="First frame (-1: the scene's)")
    frame_end: IntProperty(name="End", default=-1, description="Last frame (-1: the scene's)")
    models: EnumProperty(name="Models", items=_WHICH, default="ACTIVE")

    @classmethod
    def poll(cls, context):
        if not poll_object_mode(cls, context):
            return False
        if not frames.models_in(context.scene):
            cls.poll_message_set("The scene has no Implicit Model")
            return False
        return True

    def execute(self, context):
        scene = context.scene
        start, end = frame_range(self, scene)
        models = target_models(context, self.models)
        if not models:
            self.report({"ERROR"}, "No Implicit Model (select one, or choose All)")
            return {"CANCELLED"}
        for model in models:
            d = cache.cache_dir(model)
            baked = engine_bake.Cache.open(d) if d else None
            if baked is None:
                self.report({"ERROR"}, f"{model.name}: not baked (no cache in {d or 'its cache folder'})")
                return {"CANCELLED"}
            problem = check_range(baked, start, end)
            if problem:
                self.report({"ERROR"}, f"{model.name}: {problem}")
                return {"CANCELLED"}
            play_cache(model, baked)
            model.implicit_cache.baked_frames = len(baked.frames)
        frames.on_frame_change(scene, context.evaluated_depsgraph_get())
        self.report({"INFO"}, f"Playing frames {start}-{end} of {len(models)} model(s) from their caches")
        return {"FINISHED"}


CLASSES = (IMPLICIT_OT_bake, IMPLICIT_OT_clear_cache, IMPLICIT_OT_play_bake)
