"""Esc stops a long Update Now (issue 12 item 10, the Blender side).

Blender handles no events while Python runs on its main thread, so the
operator, invoked from the UI, meshes in a worker thread
(``operators/runtime/background.py``) and hands its modal events to
``BackgroundUpdates.handle``; these tests drive that handler with the events
the operator's ``modal`` receives (headless Blender has no window to invoke
a modal operator in). The worker's first progress report waits for the
test's Esc, so the stop lands mid-run every time.
"""

import threading

import bpy
import numpy as np
from bl_helpers import add_empty, new_model, update, verts

WAIT = 60.0  # seconds: far beyond any step here, only a guard against a hang


def manual_pair():
    model = new_model(voxel=0.1)
    a = add_empty(model, "A", location=(-0.4, 0, 0))
    add_empty(model, "B", location=(0.4, 0, 0))
    update(model)
    model.implicit.model.update_mode = "MANUAL"  # edits below do not re-mesh it by themselves
    a.location.x = -1.5  # what Update Now will mesh: two separate blobs instead of one
    bpy.context.view_layer.update()
    return model


def drive(jobs, events=()):
    """Feed ``events`` then timers until the job is done; the handler's answers."""
    answers = [jobs.handle(e) for e in events]
    deadline = threading.Event()
    for _ in range(int(WAIT / 0.01)):
        answers.append(jobs.handle("TIMER"))
        if answers[-1] == "DONE":
            return answers
        deadline.wait(0.01)
    raise AssertionError("the background update never finished")


def held_at_first_report(monkeypatch, update_module):
    """Make the engine's first progress report wait until ``release`` is set (then behave as usual)."""
    reached, release = threading.Event(), threading.Event()
    real = update_module._polygonize()

    def polygonize(*a, progress=None, **k):
        def held(fraction, stage):
            if not reached.is_set():
                reached.set()
                assert release.wait(WAIT)
            return progress(fraction, stage)

        return real(*a, progress=held if progress is not None else None, **k)

    monkeypatch.setattr(update_module, "_polygonize", lambda: polygonize)
    return reached, release


def test_esc_stops_the_meshing_and_the_last_mesh_stays(scene, monkeypatch):
    from implicit_modeling.operators.runtime import update as upd
    from implicit_modeling.operators.runtime.background import BackgroundUpdates
    from implicit_modeling.operators.runtime.state import STATE

    model = manual_pair()
    before = verts(model).copy()
    assert before[:, 0].min() > -1.2  # one blob around the origin: the edit is not meshed yet
    reached, release = held_at_first_report(monkeypatch, upd)
    jobs = BackgroundUpdates([model])
    assert jobs.start()
    assert STATE.busy  # edits arriving now are queued
    assert reached.wait(WAIT)
    assert jobs.handle("TIMER") == "RUNNING"  # the worker is still at its first report
    assert jobs.handle("ESC") == "RUNNING"  # the flag is set; the worker stops at its next report
    release.set()
    drive(jobs)
    assert jobs.stopped and jobs.finished == [] and not STATE.busy
    assert "stopped by the user" in model.implicit.model.last_error
    assert np.array_equal(verts(model), before)  # the last good mesh, untouched
    # the next Update Now meshes the edit: the stop lost nothing
    jobs = BackgroundUpdates([model])
    jobs.start()
    release.set()
    drive(jobs)
    assert model.implicit.model.last_error == ""
    assert verts(model)[:, 0].min() < -1.7


def test_without_esc_the_worker_writes_the_same_mesh_as_update_now(scene):
    from implicit_modeling.operators.runtime.background import BackgroundUpdates

    model = manual_pair()
    jobs = BackgroundUpdates([model])
    jobs.start()
    assert drive(jobs)[-1] == "DONE"
    assert jobs.finished == [model.name] and not jobs.stopped and jobs.errors == []
    threaded = verts(model).copy()
    assert bpy.ops.implicit.update() == {"FINISHED"}  # meshes in place
    assert np.allclose(np.sort(threaded, axis=0), np.sort(verts(model), axis=0))
    assert threaded[:, 0].min() < -1.7


def test_edits_during_the_background_meshing_are_queued_and_meshed_after(scene, monkeypatch):
    from implicit_modeling.operators.runtime import update as upd
    from implicit_modeling.operators.runtime.background import BackgroundUpdates

    model = manual_pair()
    other = new_model(voxel=0.1, name="Other")
    ball = add_empty(other, "C")
    update(other)
    reached, release = held_at_first_report(monkeypatch, upd)
    jobs = BackgroundUpdates([model])
    jobs.start()
    assert reached.wait(WAIT)
    ball.location.x = 3.0
    assert upd.update_model(other, force=True) is False  # queued, not meshed beside the worker
    assert verts(other)[:, 0].max() < 2.0
    release.set()
    drive(jobs)
    assert verts(other)[:, 0].min() > 1.5  # meshed once the worker was done


def test_errors_are_reported_and_the_other_models_still_mesh(scene):
    from implicit_modeling.operators.runtime.background import BackgroundUpdates

    bad = manual_pair()
    bad.implicit.model.voxel_size = 1e-6  # far over the memory budget
    good = new_model(voxel=0.1, name="Good")
    add_empty(good, "G")
    jobs = BackgroundUpdates([bad, good])
    jobs.start()
    drive(jobs)
    assert jobs.finished == [bad.name, good.name]
    assert len(jobs.errors) == 1 and jobs.errors[0].startswith(bad.name + ":"), jobs.errors
    assert len(good.data.vertices) > 100


def test_closing_stops_and_waits_for_the_worker(scene, monkeypatch):
    """The operator's ``cancel`` (a file load, a closed window): nothing keeps running or busy."""
    from implicit_modeling.operators.runtime import update as upd
    from implicit_modeling.operators.runtime.background import BackgroundUpdates
    from implicit_modeling.operators.runtime.state import STATE

    model = manual_pair()
    before = verts(model).copy()
    reached, release = held_at_first_report(monkeypatch, upd)
    jobs = BackgroundUpdates([model, new_model(name="Never")])
    jobs.start()
    assert reached.wait(WAIT)
    threading.Timer(0.05, release.set).start()
    jobs.close()
    assert not STATE.busy and jobs.handle("TIMER") == "DONE"
    assert np.array_equal(verts(model), before)
    assert not any(t.name.startswith("implicit-mesh-") for t in threading.enumerate())


def test_the_operator_without_a_window_meshes_in_place(scene):
    model = manual_pair()
    bpy.context.view_layer.objects.active = model
    assert bpy.ops.implicit.update("INVOKE_DEFAULT") == {"FINISHED"}
    assert verts(model)[:, 0].min() < -1.7


def shot(tmp_path, frames=5):
    """A saved .blend with one blob whose radius is keyed over ``frames`` frames (npz bakes)."""
    model = new_model(voxel=0.25, name="Model")
    src = add_empty(model, "Blob", radius=1.0)
    for f in range(1, frames + 1):
        src.implicit.source.radius = 1.0 + 0.1 * f
        src.keyframe_insert("implicit.source.radius", frame=f)
    model.implicit_cache.format = "NPZ"
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    return bpy.data.objects["Model"]


def cached_frames(addon, model):
    from implicit_modeling.operators.runtime import cache

    return addon.implicit_addon.animation.bake.Cache(cache.cache_dir(model)).frames


def test_esc_stops_the_modal_bake_between_frames_and_keeps_the_frames_baked(scene, addon, tmp_path):
    from implicit_modeling.operators.ops.bake import BakeSteps

    model = shot(tmp_path)
    bpy.context.scene.frame_set(4)
    steps = BakeSteps(bpy.context, [model], 1, 5)
    assert steps.handle("TIMER") == "RUNNING" and steps.handle("TIMER") == "RUNNING"
    assert (steps.done, steps.frame) == (2, 2)
    assert steps.handle("ESC") == "DONE"
    assert steps.stopped and steps.summary().startswith("Stopped after 2 of 5 frame(s)")
    assert bpy.context.scene.frame_current == 4  # the scene's frame is back
    assert cached_frames(addon, model) == [1, 2]  # what was baked stays, indexed
    assert steps.handle("TIMER") == "DONE" and steps.done == 2  # nothing after the stop
    # without Esc every frame is baked, as the in-place bake does
    steps = BakeSteps(bpy.context, [model], 1, 5)
    drive(steps)
    assert not steps.stopped and steps.error == "" and steps.done == 5
    assert cached_frames(addon, model) == [1, 2, 3, 4, 5]
    assert model.implicit_cache.baked_frames == 5


def test_a_bad_frame_ends_the_modal_bake_with_its_message(scene, addon, tmp_path):
    from implicit_modeling.operators.ops.bake import BakeSteps

    model = shot(tmp_path, frames=3)
    ms = model.implicit.model
    for f, h in ((1, ms.render_voxel_size), (2, 1e-4)):  # frame 2 on: far over the memory limit
        ms.render_voxel_size = h
        model.keyframe_insert("implicit.model.render_voxel_size", frame=f)
    action = model.animation_data.action
    for fc in [fc for layer in action.layers for strip in layer.strips
               for bag in strip.channelbags for fc in bag.fcurves]:  # Blender 5 layered actions
        for k in fc.keyframe_points:
            k.interpolation = "CONSTANT"
    steps = BakeSteps(bpy.context, [model], 1, 3)
    drive(steps)
    assert steps.done == 1 and steps.error.startswith("Model: ") and "(at frame 2)" in steps.error
    assert cached_frames(addon, model) == [1]


def test_the_bake_operator_without_a_window_bakes_in_place(scene, addon, tmp_path):
    model = shot(tmp_path, frames=2)
    bpy.context.view_layer.objects.active = model
    assert bpy.ops.implicit.bake("INVOKE_DEFAULT", frame_start=1, frame_end=2) == {"FINISHED"}
    assert cached_frames(addon, model) == [1, 2]
