"""Animated models: frame-change re-meshing, render handlers, live motion-blur velocity.

Frame change
    A persistent ``frame_change_post`` handler re-meshes every model of the
    scene whose scene dict changed, reading all values through the depsgraph
    it is given (``obj.evaluated_get(depsgraph)``): during
    ``render(animation=True)`` and ``blender -b file.blend -a`` the original
    datablocks are *not* animated, the render depsgraph is. A mesh written
    from ``frame_change_post`` is picked up by the render (Blender evaluates
    the depsgraph a second time when a frame handler tagged data).
Render vs viewport
    A render depsgraph (``depsgraph.mode == 'RENDER'``) meshes with the
    model's *Render Voxel Size*, the viewport with *Viewport Voxel Size*.
    ``render_init`` sets ``RenderSettings.use_lock_interface`` (writing a
    mesh from a frame handler while the UI draws it can crash Blender) and
    marks the render (:attr:`.state.LiveState.rendering`) so the live-update
    handler keeps out of the way until ``render_complete`` / ``render_cancel``.
    Cycles' motion-blur sub-frame evaluations do not re-mesh (the mesh of the
    frame and its velocity attribute are what Cycles blurs).
Bake cache
    While a frame is in the model's bake cache (:mod:`.cache`), still current
    (the frame's scene dict has the hash the bake recorded) and its file
    verifies against the cache index, playback and rendering show it instead
    of re-meshing: USD and Alembic bakes through the model's Mesh Sequence
    Cache modifier (turned on for the frame), ``.npz`` bakes by loading the
    frame into the mesh. A stale, missing or damaged frame turns the modifier
    off and is meshed live (a damaged one is reported in the panel and on the
    console), so the model never keeps showing another frame.
Motion blur
    A mesh written here carries a ``velocity`` attribute (FLOAT_VECTOR,
    POINT domain, model-local units per second) when something uses it
    (:func:`velocity_needed`): a render with motion blur, an exporter
    evaluating frames for render (Alembic, USD), or the model's *Compute
    Velocity* set to *Always*. Cycles turns it into motion blur although the
    topology changes every frame. Otherwise scrubbing and playback cost what
    meshing costs. Baked frames carry the exact level-set velocity
    (:mod:`..ops.bake`); live frames, where a handler cannot evaluate other
    times, use the backward difference to the previous frame when that frame
    was the last one meshed (sequential playback and animation renders).
"""

import os
import time
import traceback

import bpy
from bpy.app.handlers import persistent

from ...implicit_addon.animation import bake as engine_bake
from ...implicit_addon.animation import usd_cache
from ...implicit_addon.choices import VELOCITY_CHOICES
from ...implicit_addon.errors import ModelError
from ..convert import mesh_writer
from ..convert import scene_from_blender as sfb
from . import cache, handlers, update
from .state import STATE


def scene_fps(scene):
    return scene.render.fps / (scene.render.fps_base or 1.0)


def models_in(scene):
    """The models linked into ``scene``."""
    names = set(scene.objects.keys())
    return [m for m in sfb.model_objects() if m.name in names]


def engine_model(d):
    return sfb.model_from_scene_dict(d).model


def _write(model, mesh, velocity=None):
    ms = model.implicit.model
    extra = {} if velocity is None else {"velocity": velocity}
    mesh_writer.write_mesh(model.data, mesh, smooth=ms.smooth_shading, extra_attributes=extra)


def update_for_frame(model, scene, depsgraph):
    """Bring ``model``'s mesh to the depsgraph's frame. Returns what it did.

    ``"cache"`` (loaded a baked frame), ``"mesh"`` (re-meshed), ``"same"``
    (inputs unchanged), ``"skip"`` (nothing to write: edit mode, library
    data, outside the depsgraph, a linked duplicate) or ``"error"``
    (message in the panel, the last good mesh stays). The state checks and
    error messages are the live updater's (:func:`.update.is_instance`,
    :func:`.update.error_message`).
    """
    render = depsgraph.mode == "RENDER"
    ms = model.implicit.model
    frame = scene.frame_current + scene.frame_subframe
    if render and scene.frame_subframe != 0.0:
        return "skip"  # Cycles motion-blur steps: keep the frame's mesh and velocity
    if model.mode == "EDIT":
        return "skip"  # never rewrite a mesh the user is editing
    if not update.is_writable(model) or not model.evaluated_get(depsgraph).is_evaluated:
        # library data shows what its file saved; a model outside this depsgraph's
        # view layer has no evaluated sources (meshing would wipe it)
        return "skip"
    if not render and ms.update_mode == "MANUAL" and not model.implicit_cache.use_cache:
        return "skip"
    t0 = time.perf_counter()
    d = None
    try:
        d = sfb.scene_dict_for(model, depsgraph, render=render, resolve=False)
        # the live updater's state checks, before the "unchanged" test so fixes retry:
        # shape keys are refused (the mesh would look frozen), a linked duplicate
        # (Alt+D, no sources of its own) shows its sharer's surface and is not written
        if update.is_instance(model, d):
            update.record(ms, error="")
            return "skip"
        sig = update.signature(d)
        last = STATE.last_frame(model)
        md = cache.playback_modifier(model)
        if md is not None:
            # Blender's Mesh Sequence Cache plays the bake; this checks the frame first
            # (a missing frame would silently hold the previous one) and meshes live if needed.
            if _native_frame_is_good(model, scene, depsgraph, d, frame, render):
                cache.set_playing(md, True)
                update.record(ms, seconds=time.perf_counter() - t0, elements=ms.last_elements)
                _remember(model, frame, render, d, sig)
                return "cache"
            cache.set_playing(md, False)
            last = None  # the base mesh may show another frame: write this one
        if last is not None and last["sig"] == sig and last["mode"] == render:
            return "same"
        if md is None and model.implicit_cache.use_cache and float(frame).is_integer():
            mesh = _baked_mesh(model, scene, depsgraph, d, frame, render)
            if mesh is not None:
                _write(model, mesh)
                update.record(ms, seconds=time.perf_counter() - t0, mesh=mesh, elements=ms.last_elements,
                              level="RENDER")
                _remember(model, frame, render, d, sig)
                return "cache"
        if not render and ms.update_mode == "MANUAL":
            return "skip"
        mesh, _, elements = update.mesh_for_frame(model, depsgraph, render, d)
        velocity = _live_velocity(model, scene, frame, d, mesh) if velocity_needed(model, scene, depsgraph) \
            else None
    except (ModelError, ValueError, MemoryError) as e:
        update.record(ms, error=update.error_message(e, d))  # "Object: path: message"
        return "error"
    except Exception as e:  # never break playback or a render farm job
        traceback.print_exc()
        update.record(ms, error=f"internal error: {type(e).__name__}: {e}")
        return "error"
    _write(model, mesh, velocity)
    update.record(ms, seconds=time.perf_counter() - t0, mesh=mesh, elements=elements,
                  error="" if d["root"] is not None else "no sources: add sources below the model",
                  level="RENDER" if render else "VIEWPORT")
    _remember(model, frame, render, d, sig)
    return "mesh"


def _current_cache(model, depsgraph, d, frame, render):
    """The model's cache when ``frame`` is baked from this very scene dict, else ``None``."""
    if not model.implicit_cache.use_cache or not float(frame).is_integer():
        return None
    baked = cache.open_cache(model)
    if baked is None or int(frame) not in baked.frames:
        return None
    d_render = d if render else sfb.scene_dict_for(model, depsgraph, render=True)
    sfb.resolve_voxel_size(d_render, model.implicit.model)  # the bake hashed the dict with its voxel size
    return baked if baked.is_current(int(frame), engine_bake.scene_hash(d_render)) else None


def _report_problem(model, problem):
    """Show (and print once) a baked frame that failed verification; ``""`` clears it."""
    cs = model.implicit_cache
    if cs.last_problem != problem:
        cs.last_problem = problem
        if problem:
            print(f"Implicit Modeling: {model.name}: {problem}; meshed live instead")


def _native_frame_is_good(model, scene, depsgraph, d, frame, render):
    """Whether the Mesh Sequence Cache may show ``frame`` (baked, current, and its file verifies)."""
    baked = _current_cache(model, depsgraph, d, frame, render)
    if baked is None:
        return False
    problem = baked.check(int(frame))
    _report_problem(model, problem or "")
    return problem is None


def _baked_mesh(model, scene, depsgraph, d, frame, render):
    """The verified baked mesh of ``frame`` (add-on playback of ``.npz`` caches), or ``None``."""
    baked = _current_cache(model, depsgraph, d, frame, render)
    if baked is None or baked.frame_format != "npz":
        return None
    try:
        mesh = baked.load(int(frame))
    except (KeyError, engine_bake.CacheFrameError) as e:
        _report_problem(model, str(e.args[0] if isinstance(e, KeyError) else e))
        return None
    _report_problem(model, "")
    vel = mesh.vertex_attributes.get("velocity")
    if vel is not None and abs(baked.fps - scene_fps(scene)) > 1e-9:
        # Per-second velocities follow the scene's current frame rate.
        mesh.vertex_attributes["velocity"] = vel * (scene_fps(scene) / baked.fps)
    return mesh


def velocity_needed(model, scene, depsgraph):
    """True when a live frame of ``model`` must carry its velocity attribute.

    Computing it costs a field evaluation at every vertex for two models,
    several times the meshing; it is needed by a render with motion blur
    (Cycles' scene and object settings on), by an exporter evaluating frames
    for render outside a render (Alembic, USD: a render depsgraph while no
    render runs), and when the user asks (*Compute Velocity*: *Always*).
    Scrubbing and playback in the viewport never need it. Bakes compute
    their own (:mod:`..ops.bake`).
    """
    cs = model.implicit_cache
    if cs.velocity == "NONE":
        return False
    if cs.velocity_use == "ALWAYS":
        return True
    if depsgraph.mode != "RENDER":
        return False
    if not STATE.rendering:
        return True  # an exporter stepping through frames with render evaluation
    cycles = getattr(model, "cycles", None)
    if cycles is not None and not (cycles.use_motion_blur and cycles.use_deform_motion):
        return False  # this object opts out of (deformation) motion blur
    return bool(scene.render.use_motion_blur)


def _live_velocity(model, scene, frame, d, mesh):
    """Backward-difference velocity to the previous frame, or ``None``.

    A handler cannot evaluate other times, so this needs the previous frame's
    scene dict (sequential playback and animation renders). A failure here
    only costs the velocity, never the frame's mesh.
    """
    mode = model.implicit_cache.velocity
    prev = STATE.scene_at_frame(model, frame - 1)
    if mode == "NONE" or prev is None or prev["root"] is None or d["root"] is None or not len(mesh.vertices):
        return None
    from ...implicit_addon.animation.velocity import frame_difference_velocity

    try:
        return frame_difference_velocity(mesh.vertices, engine_model(d), engine_model(prev),
                                         dt=1.0, mode=VELOCITY_CHOICES.name_of(mode), fps=scene_fps(scene))
    except Exception:  # e.g. the previous frame's model is invalid
        traceback.print_exc()
        return None


def _remember(model, frame, render, d, sig):
    STATE.remember_frame(model, frame, render, d, sig)
    if not render:
        # What the viewport shows now: the live updater need not redo it.
        STATE.remember_signature(model, sig)


@persistent
def on_frame_change(scene, depsgraph=None):
    if STATE.frames_are_suspended:  # a bake stepping through frames, or this handler itself
        return
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    with STATE.frames_suspended():
        models = models_in(scene)
        if models and depsgraph.mode != "RENDER" and not scene.render.use_lock_interface:
            # Renders of this scene will write meshes from this handler: lock the UI then
            # (F12 reads the flag before render_init runs).
            scene.render.use_lock_interface = True
        for model in models:
            update_for_frame(model, scene, depsgraph)


@persistent
def on_frame_change_pre(scene, depsgraph=None):
    """Before the new frame is evaluated: a baked frame whose file fails verification is not read.

    The Mesh Sequence Cache would read it during this evaluation (a missing
    frame holds the previous one; a file truncated under Blender's memory map
    can crash it); the post handler then meshes the frame live.
    """
    if STATE.frames_are_suspended:
        return
    frame = scene.frame_current
    for obj in scene.objects:
        md = cache.playback_modifier(obj) if obj.modifiers else None
        if md is None or not (md.show_viewport or md.show_render):
            continue
        baked = cache.open_cache(obj)
        problem = "no cache" if baked is None else baked.check(frame)
        if problem is not None:
            cache.set_playing(md, False)


@persistent
def on_depsgraph_update(scene, depsgraph=None):
    """A baked model edited since its frame was played shows the live mesh, not the stale bake.

    The live updater re-meshes an edited model into its base mesh (and
    remembers the new signature); the Mesh Sequence Cache would keep
    covering it with the baked frame until the next frame change. A re-mesh
    with unchanged inputs leaves the bake playing over an emptied base mesh.
    """
    if STATE.frames_are_suspended:
        return
    for obj in scene.objects:
        md = cache.playback_modifier(obj) if obj.modifiers else None
        if md is None or not md.show_viewport:
            continue
        last = STATE.last_frame(obj)
        if last is None or last["mode"]:
            continue
        if not STATE.is_unchanged(obj, last["sig"]):
            cache.set_playing(md, False)
        elif obj.data is not None and obj.data.library is None and len(obj.data.vertices):
            # re-meshed with the same inputs (after an undo): the baked frame stays, and the
            # modifier must not build on the live mesh's attribute layers
            obj.data.clear_geometry()


@persistent
def on_render_init(scene, *_args):
    STATE.render_started()
    # Frame handlers write meshes the UI may be drawing: lock it (for this
    # and later renders; F12 reads the flag before render_init).
    if not scene.render.use_lock_interface:
        scene.render.use_lock_interface = True


@persistent
def on_render_done(scene, *_args):
    STATE.render_finished()


@persistent
def on_load_post(*_args):
    """Lock the interface of scenes with models (their renders write meshes from handlers)."""
    for scene in bpy.data.scenes:
        if models_in(scene) and not scene.render.use_lock_interface:
            scene.render.use_lock_interface = True


HANDLERS = (
    ("frame_change_pre", on_frame_change_pre),
    ("frame_change_post", on_frame_change),
    ("depsgraph_update_post", on_depsgraph_update),
    ("render_init", on_render_init),
    ("render_complete", on_render_done),
    ("render_cancel", on_render_done),
    ("load_post", on_load_post),
)


def register():
    # Blender's USD reads .usdc files with pread instead of a memory map: a frame file
    # truncated by another program while Blender holds it then fails to read instead of
    # crashing Blender (SIGBUS). Set before any crate file is opened; a user's value wins.
    os.environ.setdefault("USDC_USE_PREAD", "1")
    # Blender's pxr now, before anything meshes: its first import can deadlock against
    # the compiled kernels' background import of numba (implicit_addon.jit)
    usd_cache.available()
    handlers.install(HANDLERS)


def unregister():
    handlers.remove(HANDLERS)
