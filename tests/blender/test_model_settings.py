"""Model settings do what they say (against closed forms or the engine's own
report of what ran), every setting is a keyframable RNA property, and every
operator's poll says why it is greyed out."""

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, new_model, verts


def radius_of(kernel, R, weight=1.0, T=0.5):
    from implicit_modeling.implicit_addon.field.kernels import make_kernel

    return R * make_kernel(kernel).inverse(T / weight)


def test_threshold_sets_the_iso_surface(scene):
    model = new_model(voxel=0.05)
    add_empty(model, "Ball", radius=1.0)
    for T in (0.2, 0.5, 0.8):
        model.implicit.model.threshold = T
        bpy.context.view_layer.update()  # a model setting edit re-meshes live
        r = np.linalg.norm(verts(model), axis=1)
        assert np.abs(r - radius_of("wyvill", 1.0, T=T)).max() < 0.005, T


def test_render_voxel_size_is_used_for_renders_only(scene):
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=0.2)
    add_empty(model, "Ball", radius=1.0)
    model.implicit.model.render_voxel_size = 0.05
    dg = bpy.context.evaluated_depsgraph_get()
    coarse, _, _ = update.mesh_model(model, dg, render=False)
    fine, _, _ = update.mesh_model(model, dg, render=True)
    assert coarse.stats["voxel_size"] == pytest.approx(0.2)
    assert fine.stats["voxel_size"] == pytest.approx(0.05)
    # marching cubes vertex count on a sphere grows as 1 / voxel^2: 16x
    assert 10 < fine.vertex_count / coarse.vertex_count < 22


@pytest.mark.parametrize("mesher", ["NUMPY", "SKIMAGE", "OPENVDB"])
def test_chosen_mesher_runs_and_meshes_the_same_sphere(scene, mesher):
    model = new_model(voxel=0.05)
    add_empty(model, "Ball", radius=1.0)
    model.implicit.model.mesher = mesher
    bpy.context.view_layer.update()
    ms = model.implicit.model
    assert ms.last_error == ""
    assert ms.last_mesher == mesher.lower()
    r = np.linalg.norm(verts(model), axis=1)
    assert np.abs(r - radius_of("wyvill", 1.0)).max() < 0.1 * 0.05


def test_adaptivity_merges_faces_with_openvdb(scene):
    model = new_model(voxel=0.05)
    add_empty(model, "Ball", radius=1.0)
    model.implicit.model.mesher = "OPENVDB"
    bpy.context.view_layer.update()
    dense = len(model.data.polygons)
    model.implicit.model.adaptivity = 0.9
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == ""
    assert len(model.data.polygons) < 0.8 * dense
    r = np.linalg.norm(verts(model), axis=1)
    assert np.abs(r - radius_of("wyvill", 1.0)).max() < 0.05  # merged faces: within a voxel


#: Settings the add-on writes itself (read-only reports), not user settings.
OUTPUTS = {"last_error", "last_seconds", "last_vertices", "last_faces", "last_elements", "last_mesher",
           "last_remesh", "last_level", "last_voxel_size", "settings_version"}


def _user_properties():
    from implicit_modeling.operators import properties

    for cls in (properties.ImplicitModelSettings, properties.ImplicitSourceSettings,
                properties.ImplicitGroupSettings, properties.ImplicitWarpSettings):
        for p in cls.bl_rna.properties:
            if p.identifier in {"rna_type", "name"} or p.identifier in OUTPUTS:
                continue
            yield cls.__name__, p


def test_every_setting_is_an_animatable_rna_property(scene):
    """Keyframe every user setting on an object (drivers and Alt-edits use
    the same RNA paths): each becomes an F-curve of the object's action."""
    obj = bpy.data.objects.new("Keyed", None)
    bpy.context.scene.collection.objects.link(obj)
    groups = {"ImplicitModelSettings": "model", "ImplicitSourceSettings": "source",
              "ImplicitGroupSettings": "group", "ImplicitWarpSettings": "warp"}
    paths = []
    for cls_name, p in _user_properties():
        group = getattr(obj.implicit, groups[cls_name])
        if p.type in {"POINTER", "STRING"}:  # object pointers and names: not animatable in Blender
            continue
        assert p.is_animatable, f"{cls_name}.{p.identifier}"
        assert group.keyframe_insert(p.identifier, frame=1), p.identifier
        paths.append(f"implicit.{groups[cls_name]}.{p.identifier}")
    assert obj.implicit.keyframe_insert("role", frame=1)
    action = obj.animation_data.action
    fcurves = [fc for layer in action.layers for strip in layer.strips
               for bag in strip.channelbags for fc in bag.fcurves]  # Blender 5 layered actions
    keyed = {fc.data_path for fc in fcurves}
    assert set(paths) <= keyed
    assert len(paths) > 50


#: Every operator of operators/ops/ (checked against ops.CLASSES below).
OPERATORS = ["implicit.add_model", "implicit.add_source", "implicit.make_source", "implicit.add_group",
             "implicit.add_warp", "implicit.update", "implicit.convert_to_mesh", "implicit.select_sources",
             "implicit.export_scene", "implicit.import_scene", "implicit.import_metaballs",
             "implicit.export_animation", "implicit.bake", "implicit.clear_cache", "implicit.play_bake",
             "implicit.join_blobs", "implicit.separate_blobs"]


def test_the_poll_list_covers_every_operator(addon):
    from implicit_modeling.operators import ops

    assert sorted(OPERATORS) == sorted(cls.bl_idname for cls in ops.CLASSES)


GENERIC = "context is incorrect"


@pytest.mark.parametrize("idname", OPERATORS)
def test_every_operator_explains_why_it_is_greyed_out(scene, idname):
    """Outside Object Mode (edit mode on a mesh) and, where it needs one,
    without an active model: the poll fails with a message of its own."""
    mod, name = idname.split(".")
    op = getattr(getattr(bpy.ops, mod), name)
    me = bpy.data.meshes.new("Plain")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    plain = bpy.data.objects.new("Plain", me)
    bpy.context.scene.collection.objects.link(plain)
    bpy.context.view_layer.objects.active = plain
    messages = []
    if not op.poll():  # a plain mesh active, object mode
        with pytest.raises(RuntimeError) as e:
            op()
        messages.append(str(e.value))
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        assert not op.poll(), f"{idname} runs in Edit Mode"
        with pytest.raises(RuntimeError) as e:
            op()
        messages.append(str(e.value))
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    for msg in messages:
        assert GENERIC not in msg, msg
        assert len(msg.split(":", 1)[-1].strip()) > 10, msg


def test_a_driver_on_a_source_setting_shapes_the_mesh(scene):
    """Drivers evaluate in the depsgraph; the add-on reads the evaluated value."""
    model = new_model(voxel=0.05)
    ball = add_empty(model, "Ball", radius=1.0)
    ctrl = bpy.data.objects.new("Control", None)
    bpy.context.scene.collection.objects.link(ctrl)
    ctrl.location.x = 1.6
    fc = ball.implicit.source.driver_add("radius")
    var = fc.driver.variables.new()
    var.name, var.type = "x", "TRANSFORMS"
    var.targets[0].id = ctrl
    var.targets[0].transform_type = "LOC_X"
    fc.driver.expression = "x"  # a simple expression: evaluated without Python scripts enabled
    bpy.context.view_layer.update()
    bpy.context.view_layer.update()
    r = np.linalg.norm(verts(model), axis=1)
    assert model.implicit.model.last_error == ""
    assert np.abs(r - radius_of("wyvill", 1.6)).max() < 0.1 * 0.05
    ctrl.location.x = 1.2  # moving the driver's target (not a source) re-meshes live
    bpy.context.view_layer.update()
    r = np.linalg.norm(verts(model), axis=1)
    assert np.abs(r - radius_of("wyvill", 1.2)).max() < 0.1 * 0.05
