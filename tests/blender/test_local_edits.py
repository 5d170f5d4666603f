"""Posing a bone and moving a curve point re-mesh only near the change (the viewport's
incremental path), give the from-scratch surface, and leave a mesh Blender finds valid."""

import math

import bpy
import numpy as np
from bl_helpers import add_empty, new_model, source, verts


def _armature(model, name, joints):
    """An armature source whose bones chain through ``joints`` (parented, connected)."""
    data = bpy.data.armatures.new(name)
    arm = source(model, name, data, radius=1.0, kernel="BLENDER", weight=2.0)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i, (a, b) in enumerate(zip(joints[:-1], joints[1:])):
        eb = data.edit_bones.new(f"Bone{i}")
        eb.head, eb.tail = a, b
        eb.head_radius, eb.tail_radius = 0.45, 0.4
        if parent is not None:
            eb.parent, eb.use_connect = parent, True
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def _curve(name, points, radius):
    cu = bpy.data.curves.new(name, "CURVE")
    cu.dimensions = "3D"
    sp = cu.splines.new("POLY")
    sp.points.add(len(points) - 1)
    for p, co in zip(sp.points, points):
        p.co = (*co, 1.0)
        p.radius = radius
    return cu


def _matches_from_scratch(model):
    from implicit_modeling.implicit_addon.meshing.polygonize import polygonize
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    dg = bpy.context.evaluated_depsgraph_get()
    engine = sfb.model_from_scene_dict(sfb.scene_dict_for(model, dg))
    ref = polygonize(engine.model, attributes=False, **sfb.polygonize_settings(model, False, dg))
    from implicit_modeling.implicit_addon.field.spatial import candidate_pairs

    got, want = verts(model), ref.vertices
    assert got.shape == want.shape and len(model.data.polygons) == len(ref.faces)
    # one to one within float32 rounding (vertices are at least 0.001 voxel apart)
    gi, wi = candidate_pairs(got, want - 1e-5, want + 1e-5)
    assert len(gi) == len(got) and np.array_equal(np.sort(wi), np.arange(len(want)))
    assert not model.data.validate(verbose=False)  # nothing for Blender to fix


def _redone(ms, live_state, model):
    assert ms.last_error == "", ms.last_error
    reason = live_state.existing_remesher(model)._state.mesh.stats.get("remesh_reason")
    assert ms.last_remesh.startswith("incremental: "), (ms.last_remesh, reason)
    done, total = (int(x) for x in ms.last_remesh.split(": ")[1].split(" blocks")[0].split(" of "))
    return done, total


def test_posing_a_bone_and_moving_a_curve_point_remesh_incrementally(scene, live_state):
    model = new_model(voxel=0.04, threshold=0.6)  # about 120 voxels across
    arm = _armature(model, "Arm", [(0, 0, 0), (0, 0, 1.0), (0, 0, 2.0), (0, 0, 3.0), (0, 0, 4.0)])
    tail = _curve("Tail", [(2.0, 0, 0), (2.5, 0.5, 1.0), (3.0, 0, 2.0), (3.5, 0.5, 3.0)], 0.45)
    curve = source(model, "Tail", tail, radius=1.0, kernel="BLENDER", weight=2.0)
    for i in range(6):
        add_empty(model, f"Blob{i}", location=(-2.0 + 0.3 * i, 0.4 * i, 0.5 * i), radius=0.8,
                  kernel="BLENDER", weight=2.0)
    bpy.context.view_layer.update()
    ms = model.implicit.model
    assert ms.last_error == "" and ms.last_remesh == "full"
    # pose the top bone: only its segment moves
    pb = arm.pose.bones["Bone3"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (math.radians(25), 0, 0)
    bpy.context.view_layer.update()
    done, total = _redone(ms, live_state, model)
    assert 0 < done < 0.5 * total
    _matches_from_scratch(model)
    # move one point of the curve: its two segments change
    curve.data.splines[0].points[2].co = (3.2, 0.3, 2.1, 1.0)
    curve.data.update_tag()
    bpy.context.view_layer.update()
    done, total = _redone(ms, live_state, model)
    assert 0 < done < 0.5 * total
    _matches_from_scratch(model)
    # and re-radius another
    curve.data.splines[0].points[1].radius = 0.6
    curve.data.update_tag()
    bpy.context.view_layer.update()
    _redone(ms, live_state, model)
    _matches_from_scratch(model)
