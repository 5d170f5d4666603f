"""Viewport handles of the active source (issue 14 item 6): registered and unregistered
cleanly, the target property get/set functions drive the source (and so the surface), drags
map mouse motion to values, and a finished drag is undoable and auto-keyed. Gizmos cannot
draw headless, so their binding and math are what is tested."""

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, analytic_radius, new_model, update, verts


@pytest.fixture
def gizmos(addon):
    from implicit_modeling.operators.ui import gizmos

    return gizmos


def registered(cls):
    return "bl_rna" in cls.__dict__


def test_the_gizmo_types_and_group_register_and_unregister(gizmos):
    assert all(registered(c) for c in gizmos.CLASSES)
    gizmos.unregister()
    try:
        assert not any(registered(c) for c in gizmos.CLASSES)
    finally:
        gizmos.register()
    assert all(registered(c) for c in gizmos.CLASSES)
    assert gizmos.IMPLICIT_GGT_source.bl_options == {"3D", "PERSISTENT"}


def test_the_add_on_unregisters_its_gizmos(addon, gizmos):
    addon.unregister()
    try:
        assert not any(registered(c) for c in gizmos.CLASSES)
    finally:
        addon.register()
    assert all(registered(c) for c in gizmos.CLASSES)


def test_the_handles_show_for_an_empty_source_in_object_mode(scene, gizmos):
    model = new_model(voxel=0.1)
    blob = add_empty(model, "Blob")
    torus = add_empty(model, "Torus")
    torus.implicit.source.shape = "TORUS"
    plane = add_empty(model, "Plane")
    plane.implicit.source.shape = "PLANE"
    loose = bpy.data.objects.new("Loose", None)
    bpy.context.scene.collection.objects.link(loose)
    poll = gizmos.IMPLICIT_GGT_source.poll
    for obj, shown in ((blob, True), (torus, True), (plane, False), (model, False), (loose, False)):
        bpy.context.view_layer.objects.active = obj
        assert poll(bpy.context) is shown, obj.name


class StandIn:
    """Records what a gizmo is bound to (a real one needs a viewport region)."""

    def target_set_handler(self, target, get, set):
        self.target, self.get, self.set = target, get, set


def test_the_radius_ring_drives_the_source_and_the_surface(scene, gizmos):
    model = new_model(voxel=0.05)
    blob = add_empty(model, "Blob", radius=1.0)
    blob.scale = (2.0, 2.0, 2.0)  # the ring is in world units: radius x scale
    update(model)
    bpy.context.view_layer.objects.active = blob
    ring = StandIn()
    gizmos.bind(ring, gizmos.radius_get, gizmos.radius_set)
    assert ring.target == "value" and ring.get() == pytest.approx(2.0)
    ring.set(3.0)  # what dragging the ring out to 1.5x does
    assert blob.implicit.source.radius == pytest.approx(1.5)
    bpy.context.view_layer.update()  # the model follows, like a panel edit
    r = np.linalg.norm(verts(model), axis=1)
    assert r.mean() == pytest.approx(2.0 * analytic_radius("wyvill", 1.5, 1.0, 0.5), rel=0.01)
    ring.set(-1.0)  # never below the property's minimum
    assert blob.implicit.source.radius == pytest.approx(gizmos.MIN_RADIUS)
    bpy.context.view_layer.objects.active = model  # not a source: the binding reads nothing
    assert ring.get() == 0.0
    ring.set(5.0)
    assert blob.implicit.source.radius == pytest.approx(gizmos.MIN_RADIUS)


def test_the_weight_handle_drives_the_source(scene, gizmos):
    model = new_model(voxel=0.05)
    blob = add_empty(model, "Blob", radius=1.0, weight=1.0)
    update(model)
    bpy.context.view_layer.objects.active = blob
    handle = StandIn()
    gizmos.bind(handle, gizmos.weight_get, gizmos.weight_set)
    assert handle.get() == 1.0
    handle.set(2.5)
    bpy.context.view_layer.update()
    assert blob.implicit.source.weight == 2.5
    r = np.linalg.norm(verts(model), axis=1)
    assert r.mean() == pytest.approx(analytic_radius("wyvill", 1.0, 2.5, 0.5), rel=0.01)


def test_drags_map_mouse_motion_to_values(gizmos):
    assert gizmos.drag_radius(1.0, 50.0, 100.0) == pytest.approx(2.0)  # twice as far: twice the radius
    assert gizmos.drag_radius(1.0, 50.0, 100.0, precise=True) == pytest.approx(1.1)
    assert gizmos.drag_radius(1.0, 50.0, 61.7, snap=True) == 1.2
    assert gizmos.drag_radius(1.0, 50.0, 0.0) == gizmos.MIN_RADIUS
    assert gizmos.drag_radius(0.7, 0.0, 30.0) == 0.7  # a click on the center: unchanged
    assert gizmos.drag_weight(1.0, 100.0) == pytest.approx(1.0 + gizmos.WEIGHT_PER_100PX)
    assert gizmos.drag_weight(1.0, -400.0) == pytest.approx(1.0 - 4 * gizmos.WEIGHT_PER_100PX)  # negative
    assert gizmos.drag_weight(1.0, 100.0, precise=True) == pytest.approx(1.0 + gizmos.WEIGHT_PER_100PX / 10)
    assert gizmos.drag_weight(1.0, 33.0, snap=True) == pytest.approx(1.2)


def test_a_finished_drag_is_one_undo_step_and_auto_keyed(scene, gizmos, monkeypatch):
    model = new_model(voxel=0.1)
    blob = add_empty(model, "Blob", radius=1.0)
    update(model)
    pushed = []
    monkeypatch.setattr(gizmos, "_undo_push", pushed.append)
    blob.implicit.source.radius = 1.6  # as a drag leaves it
    assert gizmos.finish_drag(blob, "radius", 1.0, cancel=False, scene=scene) == "done"
    assert pushed == ["Implicit Source Radius"] and blob.implicit.source.radius == pytest.approx(1.6)
    scene.tool_settings.use_keyframe_insert_auto = True
    scene.frame_set(7)
    blob.implicit.source.weight = -0.5
    assert gizmos.finish_drag(blob, "weight", 1.0, cancel=False, scene=scene) == "keyed"
    fcurves = [fc for layer in blob.animation_data.action.layers for strip in layer.strips
               for bag in strip.channelbags for fc in bag.fcurves]
    keyed = {fc.data_path: fc for fc in fcurves}
    assert keyed["implicit.source.weight"].evaluate(7) == pytest.approx(-0.5)
    # cancelled (Esc / right click): the value goes back, nothing is pushed
    blob.implicit.source.radius = 2.4
    assert gizmos.finish_drag(blob, "radius", 1.6, cancel=True, scene=scene,
                              setter=gizmos.radius_set) == "cancelled"
    assert blob.implicit.source.radius == pytest.approx(1.6) and len(pushed) == 2
