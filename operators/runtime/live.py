"""Live re-meshing: depsgraph, undo and load handlers, and the debounce timer.

A persistent ``depsgraph_update_post`` handler maps every updated ID to the
model(s) it belongs to (parent chain; data-blocks through their users) and
queues them; a ``bpy.app.timers`` callback re-meshes the queued models
(:func:`.update.update_model`) at the level the preview policy picks
(:func:`.preview.decide`): "Live" ones at most once per tick (a burst of
edits is coalesced), at the coarser preview level while edits arrive in quick
succession and a viewport update would take longer than a frame, refined to
the viewport level once they stop; "On Release" ones -- and "Live" ones too
slow even to preview -- once edits have stopped for
:data:`.preview.RELEASE_DELAY`; "Manual" ones never (Update Now). In
background mode there is no event loop to run timers, so the queue is
flushed right in the handler, at the viewport level.

Handlers are persistent, so models stay live after loading a file and after
undo/redo; :func:`unregister` removes every handler and timer. What the
updater remembers (queue, signatures, re-meshers, edit times) is
:data:`.state.STATE`.
"""

import time

import bpy

from ..convert import resolution
from ..convert import scene_from_blender as sfb
from ..properties import upgrade
from . import handlers, preview
from .state import STATE
from .update import flush_queue, update_models

#: Timer period: live models re-mesh at most once per tick, so a drag that
#: fires many depsgraph updates per tick costs one re-mesh (throttle).
LIVE_DELAY = 0.02
RELEASE_DELAY = preview.RELEASE_DELAY
SLOW_MESH = preview.SLOW_MESH
#: The clock edits are timed with (tests and the live benchmark drive their own).
_clock = time.monotonic
#: Background mode meshes in the depsgraph handler (no timers run there). The
#: live benchmark turns this off to drive the timer by hand, as the UI does.
BACKGROUND_FLUSH = True


def _users_models(id_data):
    """Models affected by an updated datablock (object, its data, a scene...)."""
    if isinstance(id_data, bpy.types.Object):
        models = []
        m = sfb.find_model(id_data)
        if m is not None:
            models.append(m)
        old = STATE.former_model(id_data)  # re-parented away from (or deleted under) a model
        if old is not None and old != m and sfb.is_model(old):
            models.append(old)
        return models
    if isinstance(id_data, (bpy.types.Scene, bpy.types.Collection)):
        return sfb.model_objects()  # link / unlink / re-parent: check every model
    models = []
    for o in bpy.data.objects:
        if o.data is not None and o.data == id_data:
            m = sfb.find_model(o)
            if m is not None:
                models.append(m)
    return models


def queue(model, now=None):
    """Schedule ``model`` for a re-mesh (respecting its update mode)."""
    ms = model.implicit.model
    if ms.update_mode == "MANUAL":
        return
    STATE.queue(model, _clock() if now is None else now)
    _ensure_timer()


def flush(force=False, depsgraph=None):
    """Re-mesh every queued model now, and what gets queued meanwhile (tests and
    background mode; :func:`.update.flush_queue`)."""
    return flush_queue(force=force, depsgraph=depsgraph)


def _rendering():
    if STATE.rendering:
        return True
    try:
        return bpy.app.is_job_running("RENDER")
    except Exception:
        return False


@bpy.app.handlers.persistent
def on_depsgraph_update(scene, depsgraph):
    # (switching scenes evaluates a fresh depsgraph whose updates list every
    # object, so models skipped while their scene was inactive catch up).
    # While a model is meshing (this handler then runs inside it) the edits
    # are queued all the same: flush() waits, the running update meshes them after.
    if _rendering():
        return
    if not any(m.implicit.model.update_mode != "MANUAL" for m in sfb.model_objects()):
        return  # nothing live (a script building Manual models): no per-update lookups
    models = {m.session_uid: m for m in STATE.conflict_models()}
    for update in depsgraph.updates:
        original = getattr(update.id, "original", update.id)
        for m in _users_models(original):
            models[m.session_uid] = m
    if not models:
        return
    for m in models.values():
        queue(m)
    if bpy.app.background and BACKGROUND_FLUSH:
        flush(depsgraph=depsgraph)


@bpy.app.handlers.persistent
def on_load_post(*_args):
    """After opening a file: forget the old file, bring the models' settings up to date
    (a file from before resolution modes keeps its voxel sizes) and re-mesh every model."""
    STATE.clear()
    for m in sfb.model_objects():
        upgrade(m)
        queue(m)
    if bpy.app.background:
        flush(force=True)


@bpy.app.handlers.persistent
def on_save_pre(*_args):
    """Files this add-on saves say which settings version they hold."""
    for m in sfb.model_objects():
        upgrade(m)


@bpy.app.handlers.persistent
def on_undo_redo(*_args):
    """Undo/redo restore mesh and sources together; re-check every model."""
    STATE.forget_signatures()
    for m in sfb.model_objects():
        queue(m)


def _timer(now=None):
    """One tick: mesh each queued (or previewed) model at the level :func:`.preview.decide` picks.

    ``now`` (:data:`_clock` by default) lets tests drive it with their own clock.
    Returns the delay to the next tick, or ``None`` (unregister) when nothing is left.
    """
    now = _clock() if now is None else now
    waiting = {STATE.key(m): (m, t) for m, t in STATE.pending()}
    for m in STATE.previewed():
        waiting.setdefault(STATE.key(m), (m, None))
    if not waiting:
        return None
    plan = {preview.PREVIEW: [], preview.VIEWPORT: []}
    for model, t in waiting.values():
        if not sfb.is_model(model) or model.implicit.model.update_mode == "MANUAL":
            STATE.unqueue(model)
            continue
        action = decide(model, now, t)
        if action in plan:
            STATE.unqueue(model)
            plan[action].append(model)
    for level, models in plan.items():
        if models:
            update_models(models, force=False, level=level)  # edits arriving meanwhile: the next ticks
    return LIVE_DELAY


def decide(model, now, queued_at=None):
    """:func:`.preview.decide` for ``model``, from what :data:`.state.STATE` and its settings say.

    ``queued_at`` is the arrival time of its pending edit (``None``: nothing pending).
    """
    ms = model.implicit.model
    times = STATE.edit_times(model)  # the pending edit's time is the last one
    on_screen = STATE.level_on_screen(model)
    # the panel's time is the viewport's when that level is on screen (also after a reload)
    viewport = ms.last_seconds if ms.last_level in ("VIEWPORT", "") else STATE.cost(model, preview.VIEWPORT)
    return preview.decide(times, now, queued_at is not None, on_screen, viewport,
                          STATE.cost(model, preview.PREVIEW), resolution.preview_factor(ms),
                          "RELEASE" if ms.update_mode == "RELEASE" else "LIVE")


def _ensure_timer():
    if bpy.app.background:
        return
    if not bpy.app.timers.is_registered(_timer):
        bpy.app.timers.register(_timer, first_interval=LIVE_DELAY)


HANDLERS = (
    ("depsgraph_update_post", on_depsgraph_update),
    ("load_post", on_load_post),
    ("save_pre", on_save_pre),
    ("undo_post", on_undo_redo),
    ("redo_post", on_undo_redo),
)


def register():
    handlers.install(HANDLERS)


def unregister():
    handlers.remove(HANDLERS)
    if bpy.app.timers.is_registered(_timer):
        bpy.app.timers.unregister(_timer)
