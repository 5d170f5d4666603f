"""Lifecycle of the extension: register / unregister leave nothing behind
and never duplicate; undo, redo and file loading keep models live.

Headless limits (see docs/blender-ui.md, "What the tests cannot cover"):
background bpy has no undo stack (``bpy.ops.ed.undo.poll()`` is False) and
no event loop (timers never fire), so the undo/redo/load handlers are called
directly with the state a real undo leaves behind, and the timer callback is
run by hand (tests/blender/test_live_updates.py::test_live_timer_throttles_and_waits_for_release).
"""

import bpy
import numpy as np
import pytest
from bl_helpers import VOXEL, add_empty, components, new_model, update, verts

PACKAGE = "implicit_modeling"

HANDLER_LISTS = ("depsgraph_update_post", "load_post", "undo_post", "redo_post", "frame_change_post",
                 "render_init", "render_complete", "render_cancel", "save_pre", "depsgraph_update_pre",
                 "frame_change_pre", "load_pre")
MENUS = ("VIEW3D_MT_add", "TOPBAR_MT_file_import", "TOPBAR_MT_file_export")


def ours(fn):
    return getattr(fn, "__module__", "").startswith(PACKAGE)


def handler_counts():
    """Our functions in every handler list: {list name: count}."""
    return {name: sum(ours(h) for h in getattr(bpy.app.handlers, name)) for name in HANDLER_LISTS}


def menu_counts():
    return {m: sum(ours(f) for f in getattr(getattr(bpy.types, m).draw, "_draw_funcs", [])) for m in MENUS}


def our_types():
    return sorted(n for n in dir(bpy.types) if n.startswith(("IMPLICIT_", "VIEW3D_MT_implicit")))


def test_register_unregister_register_duplicates_nothing(addon, live_state):
    from implicit_modeling.operators.runtime import export_marker, live

    registered_handlers, registered_menus, registered_types = handler_counts(), menu_counts(), our_types()
    # what a registered extension owns: one of each, nothing twice
    assert registered_handlers["depsgraph_update_post"] == 2  # live + animation (a baked model edited)
    assert registered_handlers["load_post"] == 3  # live + animation + export marker (versioning), one each
    assert registered_handlers["undo_post"] == registered_handlers["redo_post"] == 1
    assert registered_handlers["frame_change_post"] == registered_handlers["frame_change_pre"] == 1
    assert registered_handlers["save_pre"] == 1  # settings versioning
    assert all(v == 1 for v in registered_menus.values()), registered_menus
    assert len(registered_types) > 15
    for _ in range(3):
        addon.unregister()
        assert sum(handler_counts().values()) == 0, handler_counts()
        assert sum(menu_counts().values()) == 0, menu_counts()
        assert our_types() == []
        assert not bpy.app.timers.is_registered(live._timer)
        assert not bpy.app.timers.is_registered(export_marker.ensure_all_once)
        assert live_state.draw_handle is None
        for prop in ("implicit", "implicit_cache"):
            assert not hasattr(bpy.types.Object, prop)
        assert not hasattr(bpy.types.WindowManager, "implicit_active_object")
        addon.register()
        assert handler_counts() == registered_handlers
        assert menu_counts() == registered_menus
        assert our_types() == registered_types


def test_stale_handlers_from_a_reloaded_module_are_replaced(addon):
    """"Reload Scripts" re-imports the modules: the old handler functions are
    different objects with the same name; registering must not keep both."""
    from implicit_modeling.operators.runtime import live

    def on_depsgraph_update(scene, depsgraph):  # a stand-in for the old module's copy
        raise AssertionError("a stale handler ran")

    on_depsgraph_update.__module__ = live.on_depsgraph_update.__module__
    bpy.app.handlers.depsgraph_update_post.append(on_depsgraph_update)
    try:
        live.register()
        assert on_depsgraph_update not in bpy.app.handlers.depsgraph_update_post
        assert [getattr(h, "__module__", "") for h in bpy.app.handlers.depsgraph_update_post].count(
            live.__name__) == 1
    finally:
        if on_depsgraph_update in bpy.app.handlers.depsgraph_update_post:
            bpy.app.handlers.depsgraph_update_post.remove(on_depsgraph_update)


def test_undo_post_remeshes_a_model_whose_mesh_was_restored_stale(scene):
    """After an undo Blender restores the model's mesh and its sources from
    the undo step; the add-on's change signatures are then stale, so an
    unchanged-looking source would never re-mesh. undo_post forgets them."""
    from implicit_modeling.operators.runtime import live

    model = new_model(voxel=0.1)
    add_empty(model, "Ball")
    bpy.context.view_layer.update()
    n = len(model.data.vertices)
    assert n > 100
    model.data.clear_geometry()  # the state an undo step can restore: sources as meshed, mesh not
    bpy.context.view_layer.update()
    assert len(model.data.vertices) == 0  # the signature says "unchanged": no re-mesh on its own
    for handler in (live.on_undo_redo,):
        assert handler in bpy.app.handlers.undo_post and handler in bpy.app.handlers.redo_post
    live.on_undo_redo(bpy.context.scene)
    live.flush()  # what the timer does on its next tick in the UI
    assert len(model.data.vertices) == n
    assert model.implicit.model.last_error == ""


def test_redo_of_a_source_edit_remeshes(scene, live_state):
    from implicit_modeling.operators.runtime import live

    model = new_model(voxel=0.1)
    ball = add_empty(model, "Ball")
    bpy.context.view_layer.update()
    model.implicit.model.update_mode = "MANUAL"  # simulate "the edit was restored without an update"
    ball.location.x = 1.0
    bpy.context.view_layer.update()
    assert abs(verts(model).mean(axis=0)[0]) < 0.01
    model.implicit.model.update_mode = "LIVE"
    live.on_undo_redo(bpy.context.scene)
    live.flush()
    assert abs(verts(model).mean(axis=0)[0] - 1.0) < 0.01
    # manual models stay manual after undo/redo: queued only by Update Now
    model.implicit.model.update_mode = "MANUAL"
    live.on_undo_redo(bpy.context.scene)
    assert not live_state.is_queued(model)


def test_load_post_remeshes_every_model_and_forgets_the_old_file(scene, live_state, tmp_path):

    a = new_model(voxel=0.1, name="A")
    add_empty(a, "A1")
    b = new_model(voxel=0.1, name="B")
    add_empty(b, "B1", location=(0, 0, 1))
    bpy.context.view_layer.update()
    counts = {m.name: len(m.data.vertices) for m in (a, b)}
    for m in (a, b):
        m.data.clear_geometry()
    path = str(tmp_path / "two.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)  # load_post (persistent) re-meshes both
    for name, n in counts.items():
        assert len(bpy.data.objects[name].data.vertices) == n
    # what the overlay draws: exactly the two models of this file (nothing of the old one)
    assert live_state.scene_keys() == {bpy.data.objects[n].session_uid for n in ("A", "B")}
    assert np.allclose(verts(bpy.data.objects["B"]).mean(axis=0), (0, 0, 1), atol=0.01)


def test_an_edit_remeshes_only_the_models_it_belongs_to(scene, monkeypatch):
    from implicit_modeling.operators.runtime import update

    models = [new_model(voxel=0.1, name=n) for n in ("A", "B", "C")]
    srcs = [add_empty(m, m.name + "1") for m in models]
    group = add_empty(models[2], "Group", role="GROUP")
    srcs[2].parent = group
    bpy.context.view_layer.update()
    calls = []
    real = update.mesh_model
    monkeypatch.setattr(update, "mesh_model", lambda m, *a, **k: calls.append(m.name) or real(m, *a, **k))
    srcs[0].location.x = 0.2
    bpy.context.view_layer.update()
    assert calls == ["A"]
    calls.clear()
    srcs[2].implicit.source.radius = 1.3  # a property edit below a group: only C
    bpy.context.view_layer.update()
    assert calls == ["C"]
    calls.clear()
    group.implicit.group.blend = "UNION"
    bpy.context.view_layer.update()
    assert calls == ["C"]
    calls.clear()
    models[1].location.z = 3.0  # moving a model itself costs no re-mesh (local space)
    bpy.context.view_layer.update()
    assert calls == []


def test_edit_mode_edits_and_constraint_targets_remesh_live(scene):
    """A TD's everyday paths: moving vertices of a mesh source in Edit Mode,
    and moving the target of a source's constraint (not itself a source)."""
    import bmesh

    model = new_model(voxel=0.1)
    me = bpy.data.meshes.new("Pts")
    me.from_pydata([(0, 0, 0)], [], [])
    pts = bpy.data.objects.new("Pts", me)
    bpy.context.scene.collection.objects.link(pts)
    pts.parent, pts.implicit.role = model, "SOURCE"
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = pts
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        bm = bmesh.from_edit_mesh(pts.data)
        bm.verts.ensure_lookup_table()
        bm.verts[0].co.x = 1.0
        bmesh.update_edit_mesh(pts.data)
        bpy.context.view_layer.update()
        assert np.allclose(verts(model).mean(axis=0), (1, 0, 0), atol=0.01)  # while still editing
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    ball = add_empty(model, "Ball", location=(-5, 0, 0))
    target = bpy.data.objects.new("Target", None)
    bpy.context.scene.collection.objects.link(target)
    target.location = (0, 2, 0)
    ball.constraints.new("COPY_LOCATION").target = target
    pts.implicit.source.enabled = False
    bpy.context.view_layer.update()
    assert np.allclose(verts(model).mean(axis=0), (0, 2, 0), atol=0.01)
    target.location = (0, 0, 1.5)
    bpy.context.view_layer.update()
    assert np.allclose(verts(model).mean(axis=0), (0, 0, 1.5), atol=0.01)
    model.location = (3, 0, 0)  # the constrained source stays put in the world
    bpy.context.view_layer.update()
    assert np.allclose(verts(model).mean(axis=0), (-3, 0, 1.5), atol=0.01)


def test_models_of_another_scene_are_left_alone_and_stay_live(scene, tmp_path):
    """A model in scene A while scene B is active is not in B's depsgraph (nor
    are its sources): re-meshing it there would wipe its mesh. It is skipped,
    survives save/reopen with B active, and is live again back in A."""
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=0.1)
    ball = add_empty(model, "Ball")
    bpy.context.view_layer.update()
    n = len(model.data.vertices)
    other = bpy.data.scenes.new("Other")
    bpy.context.window.scene = other
    update.update_all()  # Update Now (all), load_post, undo: every model in the file
    assert len(model.data.vertices) == n and model.implicit.model.last_error == ""
    path = str(tmp_path / "scenes.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert bpy.context.scene.name == "Other"
    model, ball = bpy.data.objects["Model"], bpy.data.objects["Ball"]
    assert len(model.data.vertices) == n and model.implicit.model.last_error == ""
    ball.location.x = 0.5  # edited while away (a script, a driver): skipped in "Other"
    bpy.context.view_layer.update()
    assert np.allclose(verts(model).mean(axis=0), 0, atol=0.01)
    bpy.context.window.scene = bpy.data.scenes["Scene"]
    bpy.context.view_layer.update()  # the first update in scene A catches up
    assert abs(verts(model).mean(axis=0)[0] - 0.5) < 0.01
    ball.location.x = -0.5  # and it is live
    bpy.context.view_layer.update()
    assert abs(verts(model).mean(axis=0)[0] + 0.5) < 0.01


def test_a_broken_model_reopens_with_its_last_good_mesh_and_its_error(scene, tmp_path):
    model = new_model(voxel=0.1)
    warp = add_empty(model, "Warp", role="WARP")
    add_empty(warp, "Ball")
    warp.implicit.warp.amount = 0.0
    bpy.context.view_layer.update()
    n = len(model.data.vertices)
    warp.implicit.warp.warp = "FFD"  # no lattice: an error, the mesh stays
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error.startswith("Warp: ") and len(model.data.vertices) == n
    path = str(tmp_path / "broken.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)  # load_post re-meshes: fails again, keeps the mesh
    model = bpy.data.objects["Model"]
    assert model.implicit.model.last_error == "Warp: lattice warp has no Lattice object"
    assert len(model.data.vertices) == n
    bpy.data.objects["Warp"].implicit.warp.warp = "TWIST"  # fixed: live again
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == "" and len(model.data.vertices) == n


def test_linked_duplicate_of_a_model_is_an_instance_of_its_surface(scene):
    """Alt+D on a model: a second object sharing the mesh (and copying the
    model settings) without sources. It shows the same surface instead of
    wiping it; two sharers with sources of their own are told to split."""
    model = new_model(voxel=0.1)
    ball = add_empty(model, "Ball")
    bpy.context.view_layer.update()
    n = len(model.data.vertices)
    twin = bpy.data.objects.new("Twin", model.data)
    bpy.context.scene.collection.objects.link(twin)
    twin.implicit.role = "MODEL"
    twin.location.x = 3.0
    bpy.context.view_layer.update()
    assert len(model.data.vertices) == n and twin.implicit.model.last_error == ""
    ball.location.z = 0.5  # editing the original updates both (one mesh)
    bpy.context.view_layer.update()
    assert abs(verts(twin).mean(axis=0)[2] - 0.5) < 0.01
    from implicit_modeling.operators.runtime import update

    add_empty(twin, "Own", location=(0, 2, 0))  # the twin gets sources of its own: a conflict
    bpy.context.view_layer.update()
    assert "Make Single User" in twin.implicit.model.last_error
    update.update_all()
    for m in (model, twin):
        assert "Make Single User" in m.implicit.model.last_error, m.implicit.model.last_error
    assert abs(verts(model).mean(axis=0)[2] - 0.5) < 0.01  # the last good mesh stays
    twin.data = model.data.copy()  # Make Single User: both live again, without Update Now
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == "" and twin.implicit.model.last_error == ""
    assert abs(verts(twin).mean(axis=0)[1] - 2.0) < 0.01 and abs(verts(model).mean(axis=0)[2] - 0.5) < 0.01


def test_sources_at_any_depth_below_the_model_count(scene, live_state):
    """Artists parent blobs to blobs (ears to a head) and to plain pivot
    empties; those sources belong to the model's (or group's) blend."""
    model = new_model(voxel=0.1)
    head = add_empty(model, "Head")
    add_empty(head, "Ear", location=(0, 2, 0))  # a source parented to a source
    pivot = bpy.data.objects.new("Pivot", None)  # a plain empty (no role) used as a pivot
    bpy.context.scene.collection.objects.link(pivot)
    pivot.parent = model
    pivot.location = (2, 0, 0)
    add_empty(pivot, "Spun", location=(1, 0, 0))
    group = add_empty(model, "Group", role="GROUP")
    group.implicit.group.blend = "UNION"
    inner = add_empty(group, "Inner", location=(-2, 0, 0))
    add_empty(inner, "Inner Child", location=(0, 0, -2))  # stays in the group, not the root
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == ""
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    tree = {o.name for o in sfb.source_tree(model)}
    assert tree == {"Head", "Ear", "Spun", "Group", "Inner", "Inner Child"}  # not the Pivot itself
    group_node = next(c for c in live_state.last_scene(model)["root"]["children"] if c.get("name") == "Group")
    assert sorted(c["name"] for c in group_node["children"]) == ["Inner", "Inner Child"]
    assert components(model) == 5
    v = verts(model)
    for center in ((0, 0, 0), (0, 2, 0), (3, 0, 0), (-2, 0, 0), (-2, 0, -2)):
        assert np.linalg.norm(v - center, axis=1).min() < 0.6, center
    pivot.rotation_euler.z = np.pi / 2  # turning the pivot swings what hangs below it
    bpy.context.view_layer.update()
    assert np.linalg.norm(verts(model) - (2, 1, 0), axis=1).min() < 0.6
    assert np.linalg.norm(verts(model) - (3, 0, 0), axis=1).min() > 0.6
    head.location.x = 0.5  # moving the head moves the ear along
    bpy.context.view_layer.update()
    assert np.linalg.norm(verts(model) - (0.5, 2, 0), axis=1).min() < 0.6


def test_models_linked_from_a_library_are_shown_as_saved_not_rewritten(scene, tmp_path):
    """Writing geometry into a linked mesh crashes Blender 5.0 (segfault in
    Mesh.update): linked models are left as their library saved them; a
    local object on a linked mesh says what to do."""
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=0.1)
    ball = add_empty(model, "Ball")
    ball.implicit.source.keyframe_insert("radius", frame=1)
    ball.implicit.source.radius = 1.5
    ball.implicit.source.keyframe_insert("radius", frame=5)  # animated: frame changes re-mesh it
    bpy.context.view_layer.update()
    n = len(model.data.vertices)
    lib = str(tmp_path / "lib.blend")
    bpy.ops.wm.save_as_mainfile(filepath=lib)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(lib, link=True) as (_, dst):
        dst.objects = ["Model", "Ball"]
    for o in dst.objects:
        bpy.context.scene.collection.objects.link(o)
    linked = bpy.data.objects["Model"]
    assert linked.library is not None
    bpy.context.view_layer.update()  # the handler sees a model: must not touch it
    assert not update.update_model(linked, force=True)
    assert not update.update_all() and len(linked.data.vertices) == n
    bpy.context.scene.frame_set(3)  # the animation layer's frame handler writes through mesh_writer too
    assert len(linked.data.vertices) == n
    bpy.context.view_layer.objects.active = linked  # editing operators refuse, reading ones work
    for op in (bpy.ops.implicit.convert_to_mesh, bpy.ops.implicit.add_source, bpy.ops.implicit.add_group):
        with pytest.raises(RuntimeError, match="linked from a library: make it local"):
            op()
    assert bpy.ops.implicit.export_scene(filepath=str(tmp_path / "linked.json")) == {"FINISHED"}
    assert bpy.ops.implicit.select_sources() == {"FINISHED"}
    local = bpy.data.objects.new("Local", linked.data)  # a local model object on the linked mesh
    bpy.context.scene.collection.objects.link(local)
    local.implicit.role = "MODEL"
    add_empty(local, "Own")
    bpy.context.view_layer.update()
    assert "linked from library lib.blend" in local.implicit.model.last_error
    assert len(linked.data.vertices) == n


# --------------------------------------------------------------------------
# disable / enable, save / reopen


def test_register_unregister_twice(addon):
    from implicit_modeling.operators.runtime import export_marker, live

    for _ in range(2):
        addon.unregister()
        assert not hasattr(bpy.types.Object, "implicit")
        assert not hasattr(bpy.types, "IMPLICIT_OT_add_model")
        assert live.on_depsgraph_update not in bpy.app.handlers.depsgraph_update_post
        assert live.on_load_post not in bpy.app.handlers.load_post
        assert not bpy.app.timers.is_registered(live._timer)
        assert not bpy.app.timers.is_registered(export_marker.ensure_all_once)
        assert not hasattr(bpy.types, "VIEW3D_MT_implicit_add")
        addon.register()
        assert hasattr(bpy.types.Object, "implicit")
        assert hasattr(bpy.types, "IMPLICIT_OT_add_model")
        assert bpy.app.handlers.depsgraph_update_post.count(live.on_depsgraph_update) == 1
        assert bpy.app.handlers.load_post.count(live.on_load_post) == 1


def test_models_stay_live_after_disable_and_enable(addon, scene):
    model = new_model(voxel=VOXEL)
    ball = add_empty(model, "Ball")
    bpy.context.view_layer.update()
    addon.unregister()
    addon.register()
    ball.location.y = 0.8
    bpy.context.view_layer.update()
    assert abs(verts(model).mean(axis=0)[1] - 0.8) < 0.01


def test_saved_and_reopened_file_remeshes(scene, tmp_path):
    model = new_model(voxel=VOXEL)
    add_empty(model, "Ball", radius=1.0)
    update(model)
    n = len(model.data.vertices)
    model.data.clear_geometry()  # saved without its mesh: reopening must re-mesh it
    path = str(tmp_path / "blobs.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    model = bpy.data.objects["Model"]
    assert len(model.data.vertices) == n
    bpy.data.objects["Ball"].location.z = 1.0  # and it is still live
    bpy.context.view_layer.update()
    assert abs(verts(model).mean(axis=0)[2] - 1.0) < 0.01
