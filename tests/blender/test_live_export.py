"""Blender's own Alembic and USD exporters write a live (un-baked) model's every frame.

The model's topology changes over frames 1-12 (a ball flows into another, a
radius is keyed). Each exporter's file is read back frame by frame -- USD
with ``pxr`` (the ``points`` time samples), Alembic with Blender's importer
and its Mesh Sequence Cache evaluated per frame -- and compared with the
live meshes. The export marker that makes this work is checked too: added
to new models, kept on save and reload, added to old files on load,
removed by Convert to Mesh, and really needed (without it both exporters
freeze frame 1).
"""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bl_helpers import add_empty, new_model, update  # noqa: E402

FRAMES = range(1, 13)


def marker_module(addon):
    return addon.operators.runtime.export_marker


def flowing_model(scene):
    """A ball flowing into another while its radius grows: new topology every few frames."""
    scene.frame_start, scene.frame_end = FRAMES[0], FRAMES[-1]
    model = new_model(voxel=0.1)
    # the exporters evaluate for render by default (the handler then meshes at the render
    # voxel size): one size for both, so the live viewport meshes are the reference
    model.implicit.model.render_voxel_size = 0.1
    add_empty(model, "Still", location=(0.0, 0.0, 0.0), radius=1.0, kernel="WYVILL")
    mover = add_empty(model, "Mover", location=(3.2, 0.0, 0.0), radius=0.6, kernel="WYVILL")
    for f, x, r in ((1, 3.2, 0.6), (12, 0.9, 1.1)):
        mover.location = (x, 0.0, 0.0)
        mover.implicit.source.radius = r
        mover.keyframe_insert("location", frame=f)
        mover.keyframe_insert("implicit.source.radius", frame=f)
    return model


def live_counts(scene, model):
    out = []
    for f in FRAMES:
        scene.frame_set(f)
        assert model.implicit.model.last_error == ""
        out.append(len(model.data.vertices))
    scene.frame_set(FRAMES[0])
    return out


def usd_point_counts(path, prim_name):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and prim_name in str(p.GetPath())]
    assert len(meshes) == 1, [str(p.GetPath()) for p in stage.Traverse()]
    points = UsdGeom.Mesh(meshes[0]).GetPointsAttr()
    samples = points.GetTimeSamples()
    counts = [len(points.Get(f)) for f in FRAMES]
    return stage, samples, counts, meshes[0]  # the stage keeps the prim valid


def test_usd_export_writes_each_frames_topology(scene, tmp_path):
    model = flowing_model(scene)
    live = live_counts(scene, model)
    assert len(set(live)) >= 4  # the topology really changes
    path = tmp_path / "live.usda"
    bpy.ops.wm.usd_export(filepath=str(path), export_animation=True, selected_objects_only=False)
    _stage, samples, counts, prim = usd_point_counts(path, model.name)
    assert list(samples) == [float(f) for f in FRAMES]
    assert counts == live
    # the coordinates that stick travel along, per frame
    from pxr import UsdGeom

    rest = UsdGeom.PrimvarsAPI(prim).GetPrimvar("rest_position")
    assert rest and [len(rest.Get(f)) for f in FRAMES] == live


def test_alembic_export_reads_back_frame_by_frame(scene, tmp_path):
    model = flowing_model(scene)
    live = live_counts(scene, model)
    path = tmp_path / "live.abc"
    bpy.ops.wm.alembic_export(filepath=str(path), start=FRAMES[0], end=FRAMES[-1])
    assert path.exists()
    assert alembic_counts(path) == live
    obj = next(o for o in bpy.context.scene.objects if o.type == "MESH")
    assert any(md.type == "MESH_SEQUENCE_CACHE" for md in obj.modifiers)
    # the UV map survives Alembic (its exporter drops generic attributes such as rest_position)
    assert "UVMap" in obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.uv_layers


def alembic_counts(path):
    """Per-frame vertex counts of an Alembic file through Blender's importer, in an empty file:
    the imported object's Mesh Sequence Cache evaluated at every frame."""
    bpy.ops.wm.read_homefile(use_empty=True)
    s = bpy.context.scene
    s.frame_start, s.frame_end = FRAMES[0], FRAMES[-1]
    bpy.ops.wm.alembic_import(filepath=str(path))
    objs = [o for o in s.objects if o.type == "MESH"]
    assert len(objs) == 1
    counts = []
    for f in FRAMES:
        s.frame_set(f)
        counts.append(len(objs[0].evaluated_get(bpy.context.evaluated_depsgraph_get()).data.vertices))
    return counts


def test_without_the_marker_both_exporters_freeze_frame_one(scene, tmp_path, addon):
    """The mechanism is needed: strip the marker and the USD file holds no animation at all."""
    model = flowing_model(scene)
    assert marker_module(addon).remove(model) == 1
    path = tmp_path / "static.usda"
    bpy.ops.wm.usd_export(filepath=str(path), export_animation=True, selected_objects_only=False)
    _stage, samples, counts, _ = usd_point_counts(path, model.name)
    assert len(samples) == 0 and len(set(counts)) == 1
    abc = tmp_path / "static.abc"
    bpy.ops.wm.alembic_export(filepath=str(abc), start=FRAMES[0], end=FRAMES[-1])
    assert len(set(alembic_counts(abc))) == 1


def test_marker_is_a_pass_through_kept_on_save_and_added_on_load(scene, tmp_path, addon):
    em = marker_module(addon)
    model = new_model(voxel=0.1)
    add_empty(model, "Blob", radius=1.0, kernel="WYVILL")
    update(model)
    found = em.markers(model)
    assert len(found) == 1 and found[0].name == em.MODIFIER_NAME and not found[0].show_expanded
    group = found[0].node_group
    assert group.name.startswith(".")  # kept out of data-block menus
    kinds = sorted(n.bl_idname for n in group.nodes)
    assert kinds == ["NodeGroupInput", "NodeGroupOutput"] and len(group.links) == 1
    link = group.links[0]
    assert link.from_node.bl_idname == "NodeGroupInput" and link.to_node.bl_idname == "NodeGroupOutput"
    # it changes nothing: the evaluated mesh is the written mesh
    dg = bpy.context.evaluated_depsgraph_get()
    ev = model.evaluated_get(dg).data
    a, b = np.zeros(len(ev.vertices) * 3), np.zeros(len(model.data.vertices) * 3)
    ev.vertices.foreach_get("co", a)
    model.data.vertices.foreach_get("co", b)
    assert len(a) == len(b) and np.array_equal(a, b)
    assert "rest_position" in ev.attributes and "UVMap" in ev.uv_layers
    # a second ensure adds nothing
    em.ensure(model)
    assert len(em.markers(model)) == 1
    # saved and reloaded: still there, one group
    path = tmp_path / "marked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    m = bpy.data.objects["Model"]
    assert len(em.markers(m)) == 1
    assert sum(em.is_marker_group(g) for g in bpy.data.node_groups) == 1
    # a file saved before the marker existed gets one on load (versioning)
    em.remove(m)
    bpy.data.node_groups.remove(em.passthrough_group())
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert len(em.markers(bpy.data.objects["Model"])) == 1


def test_convert_to_mesh_and_role_change_remove_the_marker(scene, addon):
    em = marker_module(addon)
    model = new_model(voxel=0.1)
    add_empty(model, "Blob", radius=1.0, kernel="WYVILL")
    update(model)
    assert em.markers(model)
    bpy.context.view_layer.objects.active = model
    model.select_set(True)
    bpy.ops.implicit.convert_to_mesh(keep_model=True)
    copy = bpy.data.objects["Model Mesh"]
    assert copy.implicit.role == "NONE" and not em.markers(copy) and em.markers(model)
    model.implicit.role = "NONE"
    assert not em.markers(model)
    model.implicit.role = "MODEL"
    assert len(em.markers(model)) == 1
    bpy.context.view_layer.objects.active = model
    bpy.ops.implicit.convert_to_mesh(keep_model=False)
    assert not em.markers(model) and model.implicit.role == "NONE"
