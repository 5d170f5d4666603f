"""Progressive preview (issue 14 item 2): while edits arrive in quick succession a slow model
meshes at the coarser preview level, and once they stop it refines to exactly the viewport
mesh. The policy is a pure function of arrival times; the live timer is driven by hand (there
is no event loop headless) with its own clock."""

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, update, verts


@pytest.fixture
def policy(addon):
    from implicit_modeling.operators.runtime import preview

    return preview


def simulate(policy, edits, until, cost, preview_cost, factor=2, tick=0.02, mode="LIVE"):
    """Run :func:`decide` the way the timer does: edits arrive at ``edits``, a tick every
    ``tick`` s; returns ``[(time, level)]`` of the meshings it asks for."""
    done, arrived, pending, on_screen, t, i = [], [], False, None, 0.0, 0
    while t <= until:
        while i < len(edits) and edits[i] <= t:
            arrived.append(edits[i])
            pending = True
            i += 1
        action = policy.decide(arrived[-4:], t, pending, on_screen, cost, preview_cost, factor, mode)
        if action in (policy.PREVIEW, policy.VIEWPORT):
            pending, on_screen = False, action
            done.append((round(t, 3), action))
        t += tick
    return done


def test_a_drag_previews_then_refines_once_edits_stop(policy):
    drag = [0.1 + 0.016 * k for k in range(60)]  # one second of mouse moves
    done = simulate(policy, drag, 2.0, cost=0.08, preview_cost=0.015)
    levels = [lv for _, lv in done]
    assert levels[0] == "VIEWPORT"  # the first edit cannot know a drag follows
    assert set(levels[1:-1]) == {"PREVIEW"} and len(levels) > 30  # one preview per tick while dragging
    t_refine, last = done[-1]
    refine_at = drag[-1] + policy.REFINE_DELAY
    assert last == "VIEWPORT" and refine_at <= t_refine < refine_at + 0.05


def test_no_preview_when_the_viewport_keeps_up_or_preview_is_off(policy):
    drag = [0.1 + 0.016 * k for k in range(30)]
    assert {lv for _, lv in simulate(policy, drag, 1.5, cost=0.01, preview_cost=None)} == {"VIEWPORT"}
    off = simulate(policy, drag, 1.5, cost=0.08, preview_cost=None, factor=1)
    assert {lv for _, lv in off} == {"VIEWPORT"}


def test_a_single_edit_meshes_at_the_viewport_level_at_once(policy):
    assert simulate(policy, [0.1], 1.0, cost=0.08, preview_cost=0.01) == [(0.1, "VIEWPORT")]


def test_too_slow_even_to_preview_waits_for_release(policy):
    drag = [0.1 + 0.016 * k for k in range(30)]
    done = simulate(policy, drag, 2.0, cost=0.9, preview_cost=0.3)
    # nothing until the drag has paused for the release delay
    assert len(done) == 1 and done[0][1] == "VIEWPORT" and done[0][0] >= drag[-1] + policy.RELEASE_DELAY
    done = simulate(policy, drag, 2.0, cost=0.1, preview_cost=0.3)  # a preview as slow: wait as well
    assert [lv for _, lv in done] == ["VIEWPORT", "VIEWPORT"] and done[1][0] >= drag[-1] + policy.REFINE_DELAY
    release = simulate(policy, drag, 2.0, cost=0.01, preview_cost=None, mode="RELEASE")
    assert len(release) == 1 and release[0][0] >= drag[-1] + policy.RELEASE_DELAY


def test_idle_when_nothing_is_pending_and_the_viewport_level_shows(policy):
    assert policy.decide([0.1], 5.0, False, "VIEWPORT", 0.1, 0.01, 2) == policy.IDLE
    assert policy.decide([0.1, 0.12], 0.2, False, "PREVIEW", 0.1, 0.01, 2) == policy.WAIT
    assert policy.in_gesture([0.1, 0.12], 0.2) and not policy.in_gesture([0.1, 0.5], 0.6)


def blob_model():
    me = bpy.data.meshes.new("Model")
    model = bpy.data.objects.new("Model", me)
    model.implicit.role = "MODEL"
    bpy.context.scene.collection.objects.link(model)
    # a 5 x 5 sheet: one blob reaches a fraction of the blocks even at the preview level
    blobs = [add_empty(model, f"B{i:02d}", location=(i % 5 - 2.0, i // 5 - 2.0, 0.1 * (i % 3)),
                       radius=1.0 + 0.02 * i) for i in range(25)]
    update(model)
    return model, blobs


def same_mesh(model, engine_mesh):
    """The Blender mesh of ``model`` is ``engine_mesh`` (vertices as float32, the same triangles)."""
    me = model.data
    va = verts(model).astype(np.float32)
    vb = np.asarray(engine_mesh.vertices).astype(np.float32)
    if len(va) != len(vb):
        return False
    index = {tuple(v): i for i, v in enumerate(vb)}
    if len(index) != len(vb):
        return False
    try:
        to_b = np.array([index[tuple(v)] for v in va])
    except KeyError:
        return False
    fa = np.zeros(len(me.polygons) * 3, dtype=np.int64)
    me.polygons.foreach_get("vertices", fa)
    ta = {frozenset(t) for t in to_b[fa.reshape(-1, 3)].tolist()}
    tb = {frozenset(t) for t in np.asarray(engine_mesh.faces).tolist()}
    return ta == tb and len(ta) == len(engine_mesh.faces)


def test_timer_previews_a_drag_and_refines_to_exactly_the_viewport_mesh(scene, live_state, monkeypatch):
    from implicit_modeling.implicit_addon.meshing.polygonize import polygonize
    from implicit_modeling.operators.convert import scene_from_blender as sfb
    from implicit_modeling.operators.runtime import live, preview
    from implicit_modeling.operators.ui.panels import level_text

    model, blobs = blob_model()
    ms = model.implicit.model
    assert ms.preview == "HALF" and ms.last_level == "VIEWPORT"
    viewport_h = ms.last_voxel_size
    monkeypatch.setattr(live, "BACKGROUND_FLUSH", False)  # queue like the UI; the timer meshes
    monkeypatch.setattr(preview, "STEP_BUDGET", 0.0)  # this small model counts as slow,
    monkeypatch.setattr(preview, "SLOW_MESH", 1e9)  # but never too slow (whatever the machine's load)
    clock = [1000.0]
    monkeypatch.setattr(live, "_clock", lambda: clock[0])
    levels, counts = [], []
    for _ in range(6):
        blobs[12].location.x += 0.03
        bpy.context.view_layer.update()  # the depsgraph handler queues the model: mouse moves 16 ms apart
        assert live_state.is_queued(model)
        t = clock[0]
        assert live._timer(now=t + 0.001) == live.LIVE_DELAY
        levels.append(ms.last_level)
        counts.append(len(model.data.vertices))
        clock[0] += 0.016
    assert levels == ["VIEWPORT"] + ["PREVIEW"] * 5
    assert ms.last_voxel_size == pytest.approx(2 * viewport_h, rel=1e-9)
    assert max(counts[1:]) < 0.5 * counts[0]  # the preview is much lighter
    assert ms.last_remesh.startswith("incremental")  # the preview level's own re-mesher
    assert level_text(ms).startswith("Preview") and "refine" in level_text(ms)
    # edits stopped: nothing until the refine delay has passed, then the viewport level
    live._timer(now=t + 0.1)
    assert ms.last_level == "PREVIEW"
    assert live._timer(now=t + preview.REFINE_DELAY + 0.01) == live.LIVE_DELAY
    assert ms.last_level == "VIEWPORT" and ms.last_voxel_size == viewport_h
    assert ms.last_remesh.startswith("incremental")  # the viewport re-mesher redid the drag's blocks
    seconds = ms.last_seconds
    # the refine's own write comes back as a (non-)edit: checked, nothing re-meshed, then the timer stops
    ticks = [live._timer(now=t + 1.0 + 0.02 * k) for k in range(3)]
    assert ticks[-1] is None and ms.last_seconds == seconds and ms.last_level == "VIEWPORT"
    # exactly what meshing the final sources from scratch at the viewport voxel size gives
    dg = bpy.context.evaluated_depsgraph_get()
    d = sfb.scene_dict_for(model, dg)
    engine = sfb.model_from_scene_dict(d).model
    fresh = polygonize(engine, voxel_size=d["voxel_size"], attributes=True)
    assert d["voxel_size"] == viewport_h and len(model.data.vertices) == len(fresh.vertices)
    assert same_mesh(model, fresh)


def test_preview_off_meshes_every_step_at_the_viewport_level(scene, live_state, monkeypatch):
    from implicit_modeling.operators.runtime import live, preview

    model, blobs = blob_model()
    model.implicit.model.preview = "OFF"
    monkeypatch.setattr(live, "BACKGROUND_FLUSH", False)
    monkeypatch.setattr(preview, "STEP_BUDGET", 0.0)
    monkeypatch.setattr(preview, "SLOW_MESH", 1e9)
    clock = [1000.0]
    monkeypatch.setattr(live, "_clock", lambda: clock[0])
    for _ in range(3):
        blobs[0].location.z += 0.05
        bpy.context.view_layer.update()
        live._timer(now=clock[0] + 0.001)
        assert model.implicit.model.last_level == "VIEWPORT"
        clock[0] += 0.016


@pytest.mark.parametrize("method, mode, preview", [
    ("UPDATE_ALWAYS", "LIVE", "OFF"), ("HALFRES", "LIVE", "HALF"), ("FAST", "RELEASE", "HALF"),
    ("NEVER", "MANUAL", "HALF")])
def test_metaball_update_methods_import_as_update_modes(scene, method, mode, preview):
    mb = bpy.data.metaballs.new("Mball")
    mb.update_method = method
    ball = bpy.data.objects.new("Mball", mb)
    bpy.context.scene.collection.objects.link(ball)
    mb.elements.new(type="BALL")
    bpy.context.view_layer.objects.active = ball
    assert bpy.ops.implicit.import_metaballs() == {"FINISHED"}
    model = bpy.context.active_object
    ms = model.implicit.model
    assert (ms.update_mode, ms.preview) == (mode, preview)
    assert len(model.data.vertices) > 100  # a new model is meshed once, even a Manual one
