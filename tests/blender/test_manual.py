"""Manual update mode means manual: no operator, import or property change re-meshes a
Manual model until Update Now or a switch back to Live (issue 14 item 1)."""

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, new_model, update, verts


def snapshot(model):
    """What the model shows: its vertex positions and its last-update stats."""
    ms = model.implicit.model
    return verts(model).tobytes(), len(model.data.polygons), ms.last_seconds, ms.last_vertices


def manual_model():
    model = new_model(voxel=0.1)
    add_empty(model, "A", location=(-0.4, 0, 0))
    add_empty(model, "B", location=(0.4, 0, 0))
    update(model)
    assert len(model.data.vertices) > 100
    model.implicit.model.update_mode = "MANUAL"
    bpy.context.view_layer.update()
    return model


def activate(obj, *selected):
    for o in bpy.context.selected_objects:
        o.select_set(False)
    for o in selected:
        o.select_set(True)
    bpy.context.view_layer.objects.active = obj


@pytest.fixture
def meshings(monkeypatch, addon):
    """Every meshing of a model (the engine call behind every re-mesh), by model name."""
    from implicit_modeling.operators.runtime import update as upd

    seen = []
    real = upd.mesh_model

    def counting(model, *args, **kwargs):
        seen.append(model.name)
        return real(model, *args, **kwargs)

    monkeypatch.setattr(upd, "mesh_model", counting)
    return seen


def test_no_operator_re_meshes_a_manual_model(scene, tmp_path, meshings):
    model = manual_model()
    meshings.clear()
    before = snapshot(model)
    ops = bpy.ops.implicit
    kinds = ["POINT", "ELLIPSOID", "CURVE", "RING", "MESH_VERTICES", "MESH_EDGES", "MESH_FACES", "ARMATURE",
             "BOX", "PLANE", "TORUS", "QUADRIC", "SUPERQUADRIC", "SPHERE"]
    for kind in kinds:
        activate(model)
        assert ops.add_source(kind=kind) == {"FINISHED"}
        assert snapshot(model) == before, kind
    plain = bpy.data.objects.new("Plain", None)
    bpy.context.scene.collection.objects.link(plain)
    activate(model, plain, model)
    assert ops.make_source() == {"FINISHED"} and plain.parent is model
    assert snapshot(model) == before
    activate(model, plain)
    assert ops.add_group(blend="SMOOTH_UNION", move_selected=True) == {"FINISHED"}
    assert plain.parent.implicit.role == "GROUP" and snapshot(model) == before
    for warp in ("TWIST", "FFD"):
        activate(model)
        assert ops.add_warp(warp=warp) == {"FINISHED"}
        assert snapshot(model) == before, warp
    activate(model)
    assert ops.select_sources() == {"FINISHED"} and snapshot(model) == before
    a, b = bpy.data.objects["A"], bpy.data.objects["B"]
    activate(a, a, b)
    assert ops.join_blobs() == {"FINISHED"} and snapshot(model) == before
    assert ops.separate_blobs() == {"FINISHED"} and snapshot(model) == before
    activate(model)
    assert ops.convert_to_mesh(keep_model=True) == {"FINISHED"}
    copy = bpy.context.active_object
    assert copy is not model and verts(copy).tobytes() == before[0]  # what it shows, not re-meshed
    # files in and out: the new models mesh (they are Live), the Manual one does not
    path = str(tmp_path / "two.json")
    activate(model)
    assert ops.export_scene(filepath=path) == {"FINISHED"}
    assert ops.import_scene(filepath=path) == {"FINISHED"}
    imported = bpy.context.active_object
    assert imported is not model and len(imported.data.vertices) > 0
    mb = bpy.data.metaballs.new("Mball")
    ball = bpy.data.objects.new("Mball", mb)
    bpy.context.scene.collection.objects.link(ball)
    mb.elements.new(type="BALL")
    activate(ball, ball)
    assert ops.import_metaballs() == {"FINISHED"}
    assert snapshot(model) == before
    assert model.name not in meshings  # not even meshed and thrown away
    # ... until Update Now
    activate(model)
    assert ops.update() == {"FINISHED"}
    assert snapshot(model) != before and meshings.count(model.name) == 1


def test_no_property_change_re_meshes_a_manual_model_until_live_again(scene, meshings):
    model = manual_model()
    meshings.clear()
    before = snapshot(model)
    ms = model.implicit.model
    a = bpy.data.objects["A"]
    a.implicit.source.radius = 1.4
    a.location.x = -0.8
    ms.threshold = 0.4
    ms.voxel_size = 0.08
    model.implicit.group.blend = "MAX"
    model.implicit.group.blend = "SUM"
    bpy.context.view_layer.update()
    scene.frame_set(2)  # a frame change (no bake cache) does not re-mesh it either
    assert snapshot(model) == before and model.name not in meshings
    ms.update_mode = "LIVE"  # switching back to Live re-meshes what changed meanwhile
    bpy.context.view_layer.update()
    assert snapshot(model) != before and meshings == [model.name]
    fresh = new_model(voxel=0.08, threshold=0.4, name="Fresh")
    add_empty(fresh, "FA", location=(-0.8, 0, 0), radius=1.4)
    add_empty(fresh, "FB", location=(0.4, 0, 0))
    update(fresh)
    assert len(model.data.vertices) == len(fresh.data.vertices)  # the surface of the edited sources
    np.testing.assert_allclose(np.sort(verts(model), axis=0), np.sort(verts(fresh), axis=0), atol=1e-6)


def test_scripted_adds_to_a_manual_model_do_no_meshing(scene, meshings):
    """Building N sources by script costs no meshing (issue 14: 40 adds took 63 meshings)."""
    model = manual_model()
    meshings.clear()
    before = snapshot(model)
    for i in range(40):
        activate(model)
        bpy.ops.implicit.add_source(kind="POINT")
        src = bpy.context.active_object
        src.location = (0.3 * i, 0, 0)
        src.implicit.source.radius = 0.5
    assert len([o for o in model.children if o.implicit.role == "SOURCE"]) == 42
    assert snapshot(model) == before and meshings == []
    activate(model)
    bpy.ops.implicit.update()
    assert meshings == [model.name] and verts(model)[:, 0].max() > 0.3 * 39
