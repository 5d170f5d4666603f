"""One model, once: Blender objects -> scene dict -> engine model -> mesh -> the model's mesh.

``update_model(model, depsgraph)`` re-meshes one model and writes its mesh;
``mesh_model`` computes the engine mesh without writing anything. Errors
(``ModelError`` / ``BudgetError`` with their path, or anything unexpected)
go to the model's ``last_error`` and leave the last good mesh.

An edit that arrives while a model is meshing (the depsgraph evaluating a
deletion, a handler, a driver) is queued and meshed after it, never dropped
and never meshed inside the running update (:func:`update_model`,
:func:`flush_queue`).

A model is only re-meshed when its scene dict actually changed (its
*signature*, :func:`signature`), so the add-on's own writes (mesh, stats)
never loop and moving the model object itself costs nothing. Viewport
updates re-mesh incrementally (one :class:`~implicit_addon.meshing.remesh.Remesher`
per model, kept in :data:`.state.STATE`); renders always mesh from scratch.
"""

import hashlib
import json
import re
import time
import traceback

import bpy
import numpy as np

from ...implicit_addon.errors import BudgetError, ModelError
from ...implicit_addon.meshing.mesh import Mesh
from ...implicit_addon.meshing.progress import Interrupted
from ..convert import mesh_writer, resolution
from ..convert import scene_from_blender as sfb
from .state import STATE


def _polygonize():
    from ...implicit_addon.meshing.polygonize import polygonize

    return polygonize


def _new_remesher():
    from ...implicit_addon.meshing.remesh import Remesher

    return Remesher(reuse_arrays=True)  # each mesh is written into Blender before the next edit


def _new_scene_reuse():
    from ...implicit_addon.scene.reuse import SceneReuse

    return SceneReuse()


def _canonical(v):
    """JSON-able digest of a scene dict value.

    Numeric arrays (points, radii, matrices) are hashed as float32 (Blender's
    own precision) in one NumPy call instead of being serialized digit by
    digit, and so are the columns of many sibling dicts of one shape (the
    ``ball`` dicts of hundreds of empties: one array per field), which keeps
    the check cheap for thousands of points.
    """
    if isinstance(v, dict):
        return {k: _canonical(x) for k, x in v.items()}
    if isinstance(v, list):
        if v and not isinstance(v[0], (dict, str)):
            a = _numeric(v)
            if a is not None:
                return [list(a.shape), hashlib.sha1(a.astype(np.float32).tobytes()).hexdigest()]
        if len(v) >= 8 and all(isinstance(x, dict) for x in v):
            return _dict_columns(v)
        return [_canonical(x) for x in v]
    if isinstance(v, float):
        return float(np.float32(v))
    return v


def _numeric(values):
    """``values`` as a float64 array, or None when they are not a regular array of numbers."""
    if any(isinstance(x, (str, dict, bool)) for x in values[:1]):
        return None
    try:
        a = np.asarray(values, dtype=np.float64)
    except (ValueError, TypeError):
        return None
    return a if a.dtype != object else None


def _dict_columns(dicts):
    """Digest of sibling dicts: per set of keys, the members' positions and one digest per field."""
    groups = {}
    for i, x in enumerate(dicts):
        groups.setdefault(tuple(sorted(x)), []).append(i)
    out = []
    for keys, rows in groups.items():
        cols = {}
        for k in keys:
            col = [dicts[i][k] for i in rows]
            a = _numeric(col) if all(isinstance(c, (int, float, list)) and not isinstance(c, bool)
                                     for c in col) else None
            cols[k] = ([list(a.shape), hashlib.sha1(a.astype(np.float32).tobytes()).hexdigest()]
                       if a is not None else [_canonical(c) for c in col])
        out.append([rows, cols])
    return ["dicts", len(dicts), out]


def signature(scene_dict):
    """Stable hash of a scene dict (what the mesh depends on).

    The voxel size is left out: ``metadata.blender.resolution`` holds the spec
    it comes from, so a relative model's signature needs no meshing box, and
    a model's preview and viewport levels share one signature (the level is
    remembered beside it, :meth:`.state.LiveState.remember_signature`).
    Hundreds of point blobs are a few arrays, each hashed in one NumPy call
    (:func:`_canonical`).
    """
    d = {k: v for k, v in scene_dict.items() if k != "voxel_size"}
    text = json.dumps(_canonical(d), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()


_TOKEN = re.compile(r"\.?([A-Za-z_]\w*)|\[(\d+)\]")


def object_for_path(scene_dict, path):
    """Name of the Blender object whose node holds scene ``path`` (or "").

    Engine errors name a scene path (``root.children[2].radius``); the node
    dicts carry the object names, so the panel can say which object is wrong.
    """
    node, name = scene_dict, ""
    for key, index in _TOKEN.findall(path or ""):
        try:
            node = node[key] if key else node[int(index)]
        except (KeyError, IndexError, TypeError):
            break
        if isinstance(node, dict) and node.get("name") and "type" in node:
            name = node["name"]
    return name


def explain(error, scene_dict):
    """``"Object: path: message"`` for an engine error inside ``scene_dict``."""
    name = object_for_path(scene_dict, getattr(error, "path", ""))
    return f"{name}: {error}" if name else str(error)


def record(ms, error="", seconds=0.0, mesh=None, elements=0, level="VIEWPORT"):
    if ms.last_error != error:  # an unchanged write would still tag the model (and re-queue it)
        ms.last_error = error
    if mesh is not None:
        ms.last_seconds = seconds
        ms.last_vertices = mesh.vertex_count
        ms.last_faces = mesh.face_count
        ms.last_elements = elements
        ms.last_mesher = str(mesh.stats.get("mesher", ""))
        ms.last_remesh = remesh_summary(mesh.stats)
        if ms.last_level != level:
            ms.last_level = level
        h = mesh.stats.get("voxel_size")
        ms.last_voxel_size = float(h) if h else 0.0


def remesh_summary(stats):
    """``"incremental: 165 of 1632 blocks"``, ``"full"``, ... for the panel ("" for a render)."""
    path = stats.get("remesh", "")
    if path == "incremental":
        return f"incremental: {stats.get('remeshed_blocks', 0)} of {stats.get('active_blocks', 0)} blocks"
    return str(path)


def mesh_model(model, depsgraph=None, render=False, scene_dict=None, level=None, fresh=False):
    """Compute the engine Mesh of ``model`` (no Blender writes).

    ``level``: ``"VIEWPORT"`` (default), ``"PREVIEW"`` (the viewport voxel
    size times the model's preview factor) or, with ``render``, ``"RENDER"``.
    Viewport levels re-mesh incrementally, one re-mesher per level (``fresh``:
    from scratch, forgetting that level's re-mesher); renders mesh from scratch.
    Returns ``(mesh, scene_dict, element_count)``; ``mesh`` is an empty Mesh for a model without sources, and
    ``scene_dict`` has its ``voxel_size`` (the viewport's or the render's)
    resolved. Raises ModelError/BudgetError (with the path of
    the bad value) and ValueError for Blender-side problems.
    """
    run, d, elements = plan_mesh(model, depsgraph, render, scene_dict, level, fresh)
    return run(), d, elements


def plan_mesh(model, depsgraph=None, render=False, scene_dict=None, level=None, fresh=False):
    """:func:`mesh_model` in two halves: what reads Blender, now; the meshing, later.

    Returns ``(run, scene_dict, element_count)``: ``run(progress=None)``
    returns the mesh and touches no Blender data, so it may run in a worker
    thread (:mod:`.background`); ``progress`` is the engine's
    ``progress(fraction, stage)`` callback (a true return stops it with
    :class:`~implicit_addon.meshing.progress.Interrupted`), called when the
    run meshes from scratch (``fresh`` or ``render``: the incremental
    re-mesher reports no progress).
    """
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    level = "RENDER" if render else (level or "VIEWPORT")
    d = scene_dict if scene_dict is not None else sfb.scene_dict_for(model, depsgraph, render=render,
                                                                     resolve=False)
    if d["root"] is None:
        sfb.resolve_voxel_size(d, None)
        return (lambda progress=None: Mesh.empty()), d, 0
    # the tree as read from Blender: the engine packs what it evaluates together (point
    # blobs, segments, bones... of one kind under one blend), the tree keeps the user's shape
    try:
        # viewport levels rebuild from the last build's parts what an edit left as it was (a
        # drag of one source of many: its node, not the tree); renders build from scratch
        reuse = None if render else STATE.scene_reuse(model, _new_scene_reuse)
        if fresh and reuse is not None:
            reuse.reset()  # from scratch: the tree too
        scene = sfb.model_from_scene_dict(d) if reuse is None else reuse.build(d)
        ms = model.evaluated_get(depsgraph).implicit.model
        kwargs = sfb.meshing_settings(ms)
        box = kwargs["bounds"]
        if box is None:
            # a relative resolution sizes itself on it (kept from the last build when provably equal)
            field = scene.model.bounds() if reuse is None else reuse.bounds(scene)
            # ... and the re-mesher asks again: this engine model is built for this meshing
            # and never changes, so its bounds are computed once
            scene.model.bounds = lambda: field
            if field is None:  # unbounded (planes, quadrics): the model's box, grown
                box = kwargs["bounds"] = sfb.meshing_box(scene.model, ms)
            elif not field.is_empty:
                box = (field.lo.tolist(), field.hi.tolist())
        h = sfb.resolve_voxel_size(d, ms, scene.model, box)
        if level == "PREVIEW":
            h *= resolution.preview_factor(ms)
        groups = True if scene.attributes is None else scene.attributes  # the model's Rest Coordinates
        if fresh and not render:
            remesher = STATE.existing_remesher(model, level)
            if remesher is not None:
                remesher.reset()  # what it kept is older than what is now shown
        incremental = not (render or fresh) and STATE.remesher(model, _new_remesher, level)
    except ModelError as e:
        e.scene_dict = d
        raise

    def run(progress=None):
        try:
            if not incremental:
                return _polygonize()(scene.model, voxel_size=h, attributes=groups, progress=progress,
                                     **kwargs)
            return incremental.polygonize(scene.model, voxel_size=h, attributes=groups, **kwargs)
        except ModelError as e:
            e.scene_dict = d
            raise

    return run, d, scene.model.root.element_count()


#: After a frame whose incremental re-mesh fell back to a full one (most of the model moved
#: between frames), this many frames mesh from scratch before the incremental path is
#: tried again: a failed attempt costs more than meshing from scratch.
FRESH_FRAMES = 8


def mesh_for_frame(model, depsgraph, render, scene_dict):
    """:func:`mesh_model` for the frame handler (:mod:`.frames`).

    Playback and scrubbing move most of an animated model from frame to frame:
    after one frame that shows it (its re-mesh fell back to the full path)
    the next :data:`FRESH_FRAMES` mesh from scratch, then the incremental path
    is tried again (an animation of a few blobs among many stays incremental).
    """
    if render:
        return mesh_model(model, depsgraph, True, scene_dict=scene_dict)
    fresh = STATE.take_fresh_frame(model)
    out = mesh_model(model, depsgraph, False, scene_dict=scene_dict, fresh=fresh)
    stats = out[0].stats
    if not fresh and stats.get("remesh") == "full" and stats.get("remesh_reason") not in ("", "first run"):
        STATE.set_fresh_frames(model, FRESH_FRAMES)
    return out


def update_model(model, depsgraph=None, render=False, force=True, level="VIEWPORT"):
    """Re-mesh one model now (at viewport ``level``, or for a render). Returns True if its
    mesh was rewritten.

    Never raises for a bad model: the error goes to
    ``model.implicit.model.last_error`` and the last good mesh stays.
    With ``force=False`` nothing happens when the scene dict is unchanged.

    Edits that arrive while it meshes are meshed right after it
    (:func:`flush_queue`). Called while another update is meshing (from a
    handler the depsgraph runs inside it), the model is queued instead and
    meshed after that update, from the scene as it is by then: meshing it
    inside would be overwritten by the outer update's older result.
    """
    if STATE.busy:
        if model.implicit.model.update_mode != "MANUAL":
            STATE.queue(model, time.monotonic())
        return False
    with STATE.meshing():
        wrote = _update(model, depsgraph, render, force, level)
    flush_queue()
    return wrote


def update_after_edit(model):
    """An operator changed ``model``'s tree: re-mesh it now, unless it is Manual.

    A Manual model keeps the mesh it shows until *Update Now*
    (:class:`~..ops.misc.IMPLICIT_OT_update`) or a switch back to Live, so
    building it by script costs no meshing at all. Returns True if its mesh
    was rewritten.
    """
    if model is None or model.implicit.model.update_mode == "MANUAL":
        return False
    return update_model(model, force=True)


def update_models(models, depsgraph=None, force=False, level="VIEWPORT"):
    """Re-mesh ``models`` at ``level`` (one meshing: edits arriving meanwhile are queued,
    not meshed inside). Returns the names of the models whose mesh was rewritten."""
    done = []
    with STATE.meshing():
        for model in models:
            if sfb.is_model(model) and _update(model, depsgraph, False, force, level):
                done.append(model.name)
    return done


#: At most this many rounds of "mesh what was queued while meshing" per flush; a model
#: edited by every meshing of another (a driver loop) waits for the next update.
MAX_PASSES = 8


def flush_queue(force=False, depsgraph=None):
    """Re-mesh every queued model now, then what was queued while they meshed.

    ``force`` and ``depsgraph`` apply to the models queued before the call; later
    rounds re-mesh only what changed, with a fresh depsgraph. Inside a running
    update this does nothing: that update flushes the queue when it is done.
    Returns the names of the models whose mesh was rewritten.
    """
    if STATE.busy:
        return []
    done = []
    for i in range(MAX_PASSES):
        models = STATE.take_pending()
        if not models:
            break
        done += update_models(models, depsgraph if i == 0 else None, force=force and i == 0)
    return done


def _update(model, depsgraph, render, force, level="VIEWPORT"):
    job = prepare_update(model, depsgraph, render, force, level)
    return job is not None and job.finish(job.compute())


class Update:
    """One model's update in steps, so that the meshing may run elsewhere.

    :func:`prepare_update` reads the model's scene (main thread).
    :meth:`compute` meshes it through :func:`mesh_model`; or, after
    :meth:`plan` (main thread: what the meshing reads of Blender),
    ``compute(progress)`` touches no Blender data, so a worker thread may run
    it with a ``progress`` callback that can stop it (:mod:`.background`).
    :meth:`finish` writes the mesh or the error (main thread). ``compute``
    returns what ``finish`` takes: a mesh, or the exception that stopped it.
    """

    def __init__(self, model, depsgraph, scene_dict, render, level, t0):
        self.model, self.depsgraph, self.scene_dict = model, depsgraph, scene_dict
        self.render, self.level, self.t0 = render, level, t0
        self.elements, self._run, self._error = 0, None, None

    def plan(self):
        """Read what the meshing needs from Blender now (before :meth:`compute` runs elsewhere); the
        meshing will be from scratch, reporting progress."""
        try:
            self._run, _, self.elements = plan_mesh(self.model, self.depsgraph, self.render, self.scene_dict,
                                                    self.level, fresh=True)
        except Exception as e:
            self._error = e
        return self

    def compute(self, progress=None):
        try:
            if self._error is not None:
                return self._error
            if self._run is not None:
                return self._run(progress)
            mesh, _, self.elements = mesh_model(self.model, self.depsgraph, self.render,
                                                scene_dict=self.scene_dict, level=self.level)
            return mesh
        except Exception as e:  # reported by finish, on the main thread
            return e

    def finish(self, result):
        """Write ``result`` (a mesh or an exception) to the model. True if its mesh was rewritten."""
        model, ms = self.model, self.model.implicit.model
        if isinstance(result, BaseException):
            _record_error(ms, result, self.scene_dict)
            return False
        mesh_writer.write_mesh(model.data, result, smooth=ms.smooth_shading)
        seconds = time.perf_counter() - self.t0
        STATE.note_cost(model, self.level, seconds)
        record(ms, seconds=seconds, mesh=result, elements=self.elements,
               error=_empty_note(self.scene_dict, result), level=self.level)
        return True


def _record_error(ms, e, scene_dict):
    if isinstance(e, Interrupted):  # the user stopped it: the last good mesh stays
        record(ms, error=f"stopped by the user, {e} (the previous mesh is kept)")
    elif isinstance(e, (ModelError, ValueError, MemoryError)):
        record(ms, error=error_message(e, scene_dict))
    else:  # an engine bug must not break Blender or other models
        traceback.print_exception(e)
        record(ms, error=f"internal error: {type(e).__name__}: {e}")


def prepare_update(model, depsgraph=None, render=False, force=True, level="VIEWPORT"):
    """What :func:`update_model` reads from Blender before meshing: an :class:`Update`, or
    ``None`` when there is nothing to mesh (unchanged, an instance, not writable, an error: the
    error is recorded)."""
    ms = model.implicit.model
    level = "RENDER" if render else level
    if model.mode == "EDIT":
        return None
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    if not is_writable(model):  # library data: it shows what its file saved
        if model.library is None and model.data is not None:  # a local object (override) on a linked mesh
            lib = model.data.library or model.data.override_library.reference.library
            record(ms, error=f"{model.name}: its mesh is linked from library {lib.name if lib else '?'}; "
                   "make it local to re-mesh here (Object > Relations > Make Local > Object and Data)")
        return None
    if not model.evaluated_get(depsgraph).is_evaluated:
        # not in this view layer (another scene, an excluded collection, disabled):
        # its sources are not evaluated either, so meshing would wipe its mesh
        return None
    t0 = time.perf_counter()
    d = None
    try:
        d = sfb.scene_dict_for(model, depsgraph, render=render, resolve=False)
        # checks of state outside the scene dict come before the "unchanged"
        # test, so fixing them (removing shape keys, Make Single User) retries
        if is_instance(model, d):
            record(ms, error="")
            return None
        if STATE.take_conflict(model):  # resolved since: re-check even if unchanged
            force = True
        sig = signature(d)
        if not force and STATE.is_unchanged(model, sig, level):
            STATE.not_an_edit(model)
            return None
        STATE.remember_signature(model, sig, level)
        STATE.set_last_scene(model, d)
        STATE.note_members(model, sfb.source_tree(model))
    except Exception as e:
        _record_error(ms, e, d)
        return None
    return Update(model, depsgraph, d, render, level, t0)


def is_instance(model, scene_dict):
    """State checks outside the scene dict (shared with the animation frame handler).

    True for a linked duplicate (Alt+D: a model without sources sharing its
    mesh with another model), which shows that model's surface and must not
    be written. Raises ValueError for a model that cannot be meshed: shape
    keys on its mesh, or a mesh shared with another model that has sources.
    """
    if model.data.shape_keys is not None:
        # the evaluated mesh would keep showing the shape keys' old positions
        raise ValueError(f"{model.name}: the model's mesh has shape keys, which cannot follow a surface "
                         "that is re-meshed on every update; remove them (Object Data > Shape Keys) "
                         "and animate the sources instead")
    sharers = _mesh_sharers(model)
    if not sharers:
        return False
    if scene_dict["root"] is None:  # an instance of the sharer's surface
        return True
    owners = [o.name for o in sharers if sfb.source_tree(o)]
    if owners:
        STATE.add_conflict(model)
        raise ValueError(f"{model.name}: its mesh is shared with model {owners[0]}, which has "
                         "sources of its own; give one of them its own mesh "
                         "(Object > Relations > Make Single User)")
    return False


def error_message(error, scene_dict=None):
    """Panel text for a ModelError/BudgetError/ValueError/MemoryError raised while
    meshing ``scene_dict``: the object's name, the scene path, and for a budget
    refusal the Blender settings to change."""
    if not isinstance(error, ModelError):
        return str(error)  # Blender-side problems already name the object
    d = getattr(error, "scene_dict", scene_dict)  # the tree its path is in
    msg = explain(error, d) if d is not None else str(error)
    if isinstance(error, BudgetError):  # say which Blender settings to change
        msg += " (model settings: Viewport/Render Resolution or Voxel Size, Memory Limit)"
    return msg


def _empty_note(scene_dict, mesh):
    """Why a mesh came out empty ("" when it did not).

    An empty result is written (it is what the field says), but the panel
    says why, so a vanished model is never a silent mystery.
    """
    if scene_dict["root"] is None:
        return "no sources: add sources below the model (or enable them, or give them geometry)"
    if mesh.vertex_count:
        return ""
    return (f"empty surface: the field never reaches the threshold {scene_dict['threshold']:g} at voxel size "
            f"{scene_dict['voxel_size']:g} (radii too small for the voxel size, weights too low, "
            "or negative sources cancel everything)")


def is_writable(model):
    """False for a model linked from a library (object or mesh): such data is
    not editable here, and writing geometry into a linked mesh crashes
    Blender (segfault in ``Mesh.update``, Blender 5.0)."""
    me = model.data
    return model.library is None and me is not None and me.library is None and me.override_library is None


def _mesh_sharers(model):
    """Other model objects using ``model``'s mesh datablock (linked duplicates)."""
    me = model.data
    if me is None or me.users < 2:
        return []
    return [o for o in bpy.data.objects if o is not model and o.data == me and sfb.is_model(o)]


def update_all(depsgraph=None, force=True):
    """Re-mesh every model; a failing model does not stop the others."""
    done = []
    for model in sfb.model_objects():
        if update_model(model, depsgraph, force=force):
            done.append(model.name)
    return done


