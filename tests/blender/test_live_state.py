"""The live state (``operators.runtime.state.STATE``) is keyed by ``session_uid``:
a model rebuilt under old names meshes at once, renaming keeps a model's state,
and nothing survives a file load or an unregister (issue 12, item 16)."""

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, new_model, verts


def test_a_model_rebuilt_under_the_same_names_meshes_at_once(scene):
    """Delete every object, build the same "Model" with the same "Ball" again:
    the new model's scene dict equals the old one's, but it is another model
    with an empty mesh, so it must mesh at once (name-keyed signatures said
    "unchanged" and left it at 0 vertices)."""
    model = new_model(voxel=0.1)
    add_empty(model, "Ball")
    bpy.context.view_layer.update()
    n = len(model.data.vertices)
    assert n > 100
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o, do_unlink=True)
    bpy.context.view_layer.update()
    model = new_model(voxel=0.1)
    assert model.name == "Model"
    add_empty(model, "Ball")
    bpy.context.view_layer.update()
    assert len(model.data.vertices) == n
    assert model.implicit.model.last_vertices == n and model.implicit.model.last_error == ""


def test_a_new_mesh_datablock_under_a_model_is_meshed(scene):
    """The signature remembers which mesh holds the surface: giving the model a
    fresh (empty) mesh re-meshes it, though its sources did not change."""
    model = new_model(voxel=0.1)
    add_empty(model, "Ball")
    bpy.context.view_layer.update()
    n = len(model.data.vertices)
    model.data = bpy.data.meshes.new("Fresh")
    bpy.context.view_layer.update()
    assert len(model.data.vertices) == n


def test_renaming_a_model_and_its_sources_keeps_their_state(scene, live_state):
    """After renaming, the model keeps its incremental re-mesher (the next drag
    re-meshes a few blocks, not everything) and its overlay scene."""
    model = new_model(voxel=0.08)
    rng = np.random.default_rng(5)
    balls = [add_empty(model, f"Ball{i}", location=tuple(rng.uniform(-3, 3, 3)), radius=1.0, kernel="BLENDER",
                       weight=2.0) for i in range(30)]
    bpy.context.view_layer.update()
    ms = model.implicit.model
    assert ms.last_remesh == "full"
    remesher = live_state.existing_remesher(model)
    assert remesher is not None
    model.name = "Renamed Model"
    balls[0].name = "Renamed Ball"
    bpy.context.view_layer.update()
    assert live_state.existing_remesher(model) is remesher
    balls[0].location.x += 0.05
    bpy.context.view_layer.update()
    assert ms.last_error == ""
    assert ms.last_remesh.startswith("incremental: "), ms.last_remesh
    assert live_state.last_scene(model)["name"] == "Renamed Model"


def test_a_source_renamed_then_moved_to_another_model_leaves_the_first(scene):
    """The object -> model membership survives renaming both: the model a
    source left is re-meshed without it."""
    a = new_model(voxel=0.1, name="A")
    b = new_model(voxel=0.1, name="B")
    add_empty(a, "A1", location=(-0.5, 0, 0))
    moving = add_empty(a, "A2", location=(0.5, 0, 0))
    add_empty(b, "B1", location=(0, 4, 0))
    bpy.context.view_layer.update()
    a.name, moving.name = "First", "Traveller"
    bpy.context.view_layer.update()
    assert verts(a)[:, 0].max() > 0.8  # still both blobs (a lone one at x = -0.5 ends near 0)
    moving.parent = b
    bpy.context.view_layer.update()
    assert verts(a)[:, 0].max() < 0.2  # the traveller left
    assert verts(b)[:, 0].max() > 0.8


def test_live_velocity_history_survives_renaming_the_model(scene):
    """The frame handler's previous frame is found by key, not name: renaming
    between frames keeps the backward-difference velocity."""
    model = new_model(voxel=0.15)
    model.implicit_cache.velocity_use = "ALWAYS"  # live frames carry it (by default only renders need it)
    src = add_empty(model, "Blob", radius=2.0)
    for f, x in ((1, 0.0), (2, 0.5)):
        src.location.x = x
        src.keyframe_insert("location", frame=f)
    scene.frame_set(1)
    model.name = "Renamed"
    scene.frame_set(2)
    attr = model.data.attributes.get("velocity")
    assert attr is not None and len(attr.data) == len(model.data.vertices) > 100
    v = np.zeros(len(model.data.vertices) * 3, dtype=np.float32)
    attr.data.foreach_get("vector", v)
    assert v.reshape(-1, 3)[:, 0].max() > 1.0  # moving +x at 0.5 units per frame


def test_what_a_deleted_model_held_is_freed_when_a_new_model_meshes(scene, live_state):
    old = new_model(voxel=0.2, name="Old")
    add_empty(old, "Ball")
    bpy.context.view_layer.update()
    key = old.session_uid
    assert live_state.scene_keys() == {key}
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o, do_unlink=True)
    fresh = new_model(voxel=0.2, name="Fresh")
    add_empty(fresh, "Ball")
    bpy.context.view_layer.update()
    assert live_state.scene_keys() == {fresh.session_uid}  # the old scene dict and re-mesher are gone
    assert live_state.existing_remesher(fresh) is not None


def test_the_state_is_cleared_on_file_load_and_unregister(addon, scene, live_state, tmp_path):
    model = new_model(voxel=0.1)
    add_empty(model, "Ball")
    bpy.context.view_layer.update()
    assert live_state.scene_keys() == {model.session_uid}
    assert live_state.existing_remesher(model) is not None
    path = str(tmp_path / "one.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    old = model.session_uid
    bpy.ops.wm.open_mainfile(filepath=path)  # load_post: forget the old file, re-mesh this one
    model = bpy.data.objects["Model"]
    assert old not in live_state.scene_keys() and live_state.scene_keys() == {model.session_uid}
    addon.unregister()
    try:
        assert live_state.scene_keys() == set() and not live_state.has_pending()
        assert live_state.existing_remesher(model) is None and live_state.draw_handle is None
        assert not live_state.busy and not live_state.rendering and not live_state.frames_are_suspended
    finally:
        addon.register()


# --------------------------------------------------------------------------
# edits that arrive while a model is meshing (issue 12, item 18)


def _names(node):
    """Object names in a scene-dict subtree."""
    out = {node["name"]} if node.get("name") else set()
    for c in node.get("children", []):
        out |= _names(c)
    return out


@pytest.mark.parametrize("entry", ["live", "update_now"])
def test_a_source_deleted_while_meshing_leaves_no_stale_mesh(scene, monkeypatch, entry):
    """A live re-mesh (or Update Now) is meshing when the depsgraph reports a
    source's deletion (its handler runs inside the meshing): the deletion is
    queued and meshed after, so the final mesh is that of the final scene."""
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=0.1)
    model.implicit.model.render_voxel_size = 0.1  # the reference below meshes from scratch (render path)
    a = add_empty(model, "A", location=(-0.6, 0, 0))
    b = add_empty(model, "B", location=(0.6, 0, 0))
    bpy.context.view_layer.update()
    assert verts(model)[:, 0].max() > 0.9  # both blobs
    real = update.mesh_model
    calls = []

    def deleting_meanwhile(m, *args, **kwargs):
        calls.append(m.name)
        if len(calls) == 1:  # this meshing read its scene with B still in it
            bpy.data.objects.remove(b, do_unlink=True)
            bpy.context.view_layer.update()  # the depsgraph reports it now, inside the meshing
        return real(m, *args, **kwargs)

    monkeypatch.setattr(update, "mesh_model", deleting_meanwhile)
    if entry == "live":
        a.location.x = -0.5  # an edit: the live updater re-meshes
        bpy.context.view_layer.update()
    else:
        bpy.context.view_layer.objects.active = model
        assert bpy.ops.implicit.update() == {"FINISHED"}
    monkeypatch.undo()
    assert calls == ["Model", "Model"]  # the stale result, then the queued deletion
    ref, d, _ = real(model, bpy.context.evaluated_depsgraph_get(), render=True)  # from scratch, now
    assert _names(d["root"]) == {"Model", "A"} and model.implicit.model.last_error == ""
    got = verts(model)
    assert got[:, 0].max() < 0.3  # A alone
    assert got.shape == ref.vertices.shape
    gap = np.linalg.norm(got[:, None] - ref.vertices[None], axis=2)  # every vertex on one of the other's
    assert gap.min(axis=1).max() < 1e-5 and gap.min(axis=0).max() < 1e-5


def test_an_edit_of_another_model_while_meshing_is_applied_after(scene, monkeypatch):
    """A handler (here: a patched meshing) edits model B while model A meshes:
    B's edit is not dropped, B is re-meshed once A is done."""
    from implicit_modeling.operators.runtime import update

    a = new_model(voxel=0.1, name="A")
    a1 = add_empty(a, "A1")
    b = new_model(voxel=0.1, name="B")
    b1 = add_empty(b, "B1")
    bpy.context.view_layer.update()
    real = update.mesh_model
    calls = []

    def editing_b_meanwhile(m, *args, **kwargs):
        calls.append(m.name)
        if m.name == "A" and calls.count("A") == 1:
            b1.location.x = 1.0
            bpy.context.view_layer.update()
        return real(m, *args, **kwargs)

    monkeypatch.setattr(update, "mesh_model", editing_b_meanwhile)
    a1.location.x = 0.2
    bpy.context.view_layer.update()
    assert calls == ["A", "B"]
    assert abs(verts(a).mean(axis=0)[0] - 0.2) < 0.01
    assert abs(verts(b).mean(axis=0)[0] - 1.0) < 0.01
    assert not update.STATE.has_pending() and not update.STATE.busy


def test_a_model_edited_by_every_meshing_stops_after_a_bounded_number_of_rounds(scene, monkeypatch):
    """An edit made by every meshing of the same model (a feedback loop) cannot
    spin forever: the flush stops after MAX_PASSES rounds and leaves the model
    queued for the next update."""
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=0.2)
    ball = add_empty(model, "Ball")
    bpy.context.view_layer.update()
    real = update.mesh_model
    calls = []

    def feedback(m, *args, **kwargs):
        calls.append(m.name)
        ball.location.x += 0.01
        bpy.context.view_layer.update()
        return real(m, *args, **kwargs)

    monkeypatch.setattr(update, "mesh_model", feedback)
    ball.location.z = 0.5
    bpy.context.view_layer.update()
    assert len(calls) == update.MAX_PASSES
    assert update.STATE.is_queued(model) and not update.STATE.busy
    monkeypatch.undo()
    update.STATE.clear_queue()
