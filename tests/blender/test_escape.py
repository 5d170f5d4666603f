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
