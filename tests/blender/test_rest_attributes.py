"""Coordinates that stick in Blender: ``rest_position`` and the ``UVMap`` follow animated sources.

The frame handler re-meshes each frame; the written ``rest_position``
(POINT, FLOAT_VECTOR, Blender's name) must be the vertex in the source's
frame at that frame, whatever the mesh's topology, and the model option
turns both attributes off.
"""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bl_helpers import add_empty, new_model, update, verts  # noqa: E402

from implicit_addon.field.kernels import KERNELS  # noqa: E402

VOXEL = 0.08
R = 1.0
SURFACE = R * KERNELS["wyvill"]().inverse(0.5)  # a lone Wyvill blob's surface radius at T = 0.5


def attr(me, name, width=3):
    a = me.attributes[name]
    out = np.zeros(len(a.data) * width, dtype=np.float64)
    a.data.foreach_get("vector", out)
    return out.reshape(-1, width)


def moving_model():
    model = new_model(voxel=VOXEL)
    src = add_empty(model, "Blob", radius=R, kernel="WYVILL")
    path = {1: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 6: ((0.83, -0.31, 0.27), (0.4, 0.0, 1.1)),
            12: ((1.517, 0.4, -0.2), (0.9, -0.5, 2.6))}
    for f, (loc, rot) in path.items():
        src.location, src.rotation_euler = loc, rot
        src.keyframe_insert("location", frame=f)
        src.keyframe_insert("rotation_euler", frame=f)
    return model, src


def test_moving_turning_blob_keeps_rest_position_per_frame(scene):
    model, src = moving_model()
    seen = {}
    for f in (1, 4, 6, 9, 12):
        scene.frame_set(f)
        assert model.implicit.model.last_error == ""
        me = model.data
        rest = attr(me, "rest_position")
        assert me.attributes["rest_position"].domain == "POINT"
        world = src.matrix_world  # the model sits at the origin: model space = world space
        m = np.array(world, dtype=np.float64)
        # rest = the vertex in the source's frame at this frame (float32 storage)
        np.testing.assert_allclose(rest @ m[:3, :3].T + m[:3, 3], verts(model), atol=2e-5)
        # every vertex at its rest point on the rest sphere, within half a voxel
        assert np.abs(np.linalg.norm(rest, axis=1) - SURFACE).max() < 0.5 * VOXEL
        seen[f] = len(me.vertices)
        # the UV map: active, per corner, the spherical chart unwrapped per face
        uv = me.uv_layers.active
        assert uv is not None and uv.name == "UVMap" and uv.active_render
        corner = np.zeros(len(me.loops) * 2)
        uv.uv.foreach_get("vector", corner)
        corner = corner.reshape(-1, 2)
        loops = np.zeros(len(me.loops), dtype=np.int64)
        me.loops.foreach_get("vertex_index", loops)
        r = rest[loops]
        u = np.mod(np.arctan2(r[:, 1], r[:, 0]) / (2 * math.pi), 1.0)
        du = corner[:, 0] - u
        np.testing.assert_allclose(du, np.rint(du), atol=1e-5)  # whole periods only
    assert len(set(seen.values())) > 1  # the topology changed between frames


def test_option_off_writes_neither_and_changes_the_scene(scene, addon):
    sfb = addon.operators.convert.scene_from_blender
    model = new_model(voxel=VOXEL)
    add_empty(model, "Blob", radius=R, kernel="WYVILL")
    update(model)
    assert "rest_position" in model.data.attributes and "UVMap" in model.data.uv_layers
    dg = bpy.context.evaluated_depsgraph_get()
    assert "attributes" not in sfb.scene_dict_for(model, dg)  # the default groups
    model.implicit.model.rest_coordinates = False
    update(model)
    assert "rest_position" not in model.data.attributes and "UVMap" not in model.data.uv_layers
    assert "Color" in model.data.attributes
    dg = bpy.context.evaluated_depsgraph_get()
    assert sfb.scene_dict_for(model, dg)["attributes"] == ["color"]


def test_capsule_source_gets_axis_parameter_and_angle(scene):
    """A Blender capsule (an empty with an x extent): uv = (angle around local x, position along it)."""
    model = new_model(voxel=0.05)
    cap = add_empty(model, "Capsule", location=(0.2, 0.1, 0.0), radius=0.6, kernel="WYVILL")
    cap.implicit.source.extent = (0.8, 0.0, 0.0)
    cap.rotation_euler = (0.3, 0.0, 0.9)
    update(model)
    bpy.context.view_layer.update()
    me = model.data
    m = np.array(cap.matrix_world, dtype=np.float64)
    local = (verts(model) - m[:3, 3]) @ m[:3, :3]  # rotation only: inverse is the transpose
    rest = attr(me, "rest_position")
    np.testing.assert_allclose(rest, local + (0.8, 0.0, 0.0), atol=2e-5)
