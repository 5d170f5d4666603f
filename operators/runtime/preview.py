"""Progressive preview: which level to mesh a model at, from when its edits arrived.

While edits arrive in quick succession (a drag, a slider scrub) a model whose
viewport update takes longer than a frame (:data:`STEP_BUDGET`) is meshed at
the coarser *preview* level (the viewport voxel size times its preview
factor, ``implicit.model.preview``); once edits stop for
:data:`REFINE_DELAY` it is refined to the viewport level. Both levels keep
their own incremental re-mesher, so a drag of point blobs stays incremental
at either level, and the refine redoes only the blocks the whole drag
touched. Blender's metaball has the same idea in its *Half* update mode.

:func:`decide` is the whole policy, a pure function of the arrival times and
costs (so it is tested without a clock or an event loop); the live timer
(:func:`.live._timer`) feeds it the state of every queued model.
"""

#: Edits closer together than this are one gesture (mouse moves come every ~16 ms).
BURST_GAP = 0.25
#: Quiet time after the last edit of a gesture before the viewport level is meshed.
REFINE_DELAY = 0.3
#: A viewport update slower than this (a frame at 30 fps) is previewed during a gesture.
STEP_BUDGET = 1.0 / 30.0
#: Quiet time before an "On Release" (or too slow) model re-meshes.
RELEASE_DELAY = 0.4
#: A model whose update at the level it would use takes longer than this waits for release.
SLOW_MESH = 0.25

PREVIEW, VIEWPORT, WAIT, IDLE = "PREVIEW", "VIEWPORT", "WAIT", "IDLE"


def in_gesture(times, now):
    """True while edits arrive in quick succession: the last two came within
    :data:`BURST_GAP` of each other and the last is under :data:`REFINE_DELAY` old."""
    return len(times) >= 2 and 0.0 <= times[-1] - times[-2] <= BURST_GAP and now - times[-1] < REFINE_DELAY


def decide(times, now, pending, on_screen, viewport_cost, preview_cost, factor, mode="LIVE"):
    """What the timer does with one model now.

    Parameters
    ----------
    times : list of float
        Arrival times of the model's recent edits, oldest first (the pending
        one last, if any).
    now : float
        The current time (same clock).
    pending : bool
        An edit is waiting to be meshed.
    on_screen : str or None
        The level the model's mesh was last made at (``"PREVIEW"``, ``"VIEWPORT"``...).
    viewport_cost, preview_cost : float or None
        Seconds the model's last meshing at that level took (``None``: unknown).
    factor : int
        The model's preview factor (1: preview off).
    mode : {"LIVE", "RELEASE"}
        Its update mode (Manual models are never queued).

    Returns
    -------
    str
        ``"PREVIEW"`` or ``"VIEWPORT"`` (mesh now at that level), ``"WAIT"``
        (ask again on the next tick), ``"IDLE"`` (nothing left to do).
    """
    last = times[-1] if times else now
    quiet = now - last
    if not pending:
        if on_screen != PREVIEW:
            return IDLE
        return VIEWPORT if quiet >= REFINE_DELAY else WAIT
    if mode == "RELEASE":
        return VIEWPORT if quiet >= RELEASE_DELAY else WAIT
    slow = viewport_cost is not None and viewport_cost > STEP_BUDGET
    if slow and factor > 1 and in_gesture(times, now):
        if preview_cost is not None and preview_cost > SLOW_MESH:
            return VIEWPORT if quiet >= RELEASE_DELAY else WAIT  # even the preview cannot keep up
        return PREVIEW
    if viewport_cost is not None and viewport_cost > SLOW_MESH:
        return VIEWPORT if quiet >= RELEASE_DELAY else WAIT  # no preview to show: wait for release
    return VIEWPORT
