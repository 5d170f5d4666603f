"""Join Blobs / Separate Blobs (issue 14 item 5): point empties become one multi-blob mesh
source and back, keeping every per-blob setting and keyframe Blender can carry; the surface,
at every frame, is the same before and after."""

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, new_model, verts

FRAMES = (1, 4, 10)


def animated_model():
    model = new_model(voxel=0.08)
    model.data.materials.append(bpy.data.materials.new("A"))
    model.data.materials.append(bpy.data.materials.new("B"))
    blobs = []
    for i in range(5):
        b = add_empty(model, f"Blob.{i}", location=(1.1 * i - 2.2, 0.3 * (i % 2), 0.0), radius=0.8 + 0.1 * i,
                      weight=1.0 + 0.2 * i)
        b.implicit.source.color = (0.2 * i, 1.0 - 0.2 * i, 0.5, 1.0)
        b.implicit.source.material_slot = i % 2
        blobs.append(b)
    blobs[1].scale = (1.5, 1.5, 1.5)  # a uniform scale folds into the radius
    blobs[4].implicit.source.weight = -0.6  # a negative blob carves
    blobs[4].location = (0.0, 0.0, 0.7)
    pivot = bpy.data.objects.new("Pivot", None)  # a plain empty between a blob and the model
    bpy.context.scene.collection.objects.link(pivot)
    pivot.parent = model
    pivot.location = (0.0, 1.0, 0.0)
    blobs[3].parent = pivot
    # keyframes: location, radius, weight, color, material slot
    b = blobs[2]
    for f, (x, r, w, g) in zip(FRAMES, ((0.0, 1.0, 1.4, 0.1), (0.5, 1.3, 1.0, 0.6), (1.2, 0.9, 1.8, 0.9))):
        b.location.x, b.implicit.source.radius, b.implicit.source.weight = x, r, w
        b.implicit.source.color = (0.3, g, 0.2, 1.0)
        b.keyframe_insert("location", frame=f)
        for prop in ("radius", "weight", "color"):
            b.implicit.source.keyframe_insert(prop, frame=f)
    blobs[0].implicit.source.material_slot = 0
    blobs[0].implicit.source.keyframe_insert("material_slot", frame=1)
    blobs[0].implicit.source.material_slot = 1
    blobs[0].implicit.source.keyframe_insert("material_slot", frame=6)
    return model, blobs


def surfaces(model):
    """The model's mesh (sorted vertices, material indices, colors) at each of FRAMES."""
    out = []
    for f in FRAMES:
        bpy.context.scene.frame_set(f)
        bpy.context.view_layer.update()
        me = model.data
        v = verts(model)
        order = np.lexsort(v.T)
        col = np.zeros(len(v) * 4)
        me.attributes["Color"].data.foreach_get("color", col)
        mat = np.zeros(len(me.polygons), dtype=np.int64)
        me.polygons.foreach_get("material_index", mat)
        out.append((v[order], col.reshape(-1, 4)[order], np.bincount(mat, minlength=2)))
    bpy.context.scene.frame_set(1)
    return out


def assert_same_surfaces(a, b):
    from scipy.spatial import cKDTree

    for (va, ca, ma), (vb, cb, mb) in zip(a, b):
        assert len(va) == len(vb) > 500
        dist, j = cKDTree(vb).query(va)  # the same vertices (in whatever order)
        assert dist.max() < 1e-5 and len(set(j.tolist())) == len(vb)
        np.testing.assert_allclose(ca, cb[j], atol=1e-4)
        assert (ma == mb).all()


def select(*objs):
    for o in bpy.context.selected_objects:
        o.select_set(False)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0]


def test_join_and_separate_keep_the_surface_at_every_frame(scene):
    model, blobs = animated_model()
    before = surfaces(model)
    settings = {b.name: (b.implicit.source.radius * b.scale[0], b.implicit.source.weight,
                         tuple(b.implicit.source.color), b.implicit.source.material_slot,
                         tuple(b.matrix_world.translation)) for b in blobs}
    select(*blobs)
    assert bpy.ops.implicit.join_blobs() == {"FINISHED"}
    joined = bpy.context.active_object
    assert joined.type == "MESH" and joined.parent is model and len(joined.data.vertices) == 5
    assert not any(n in bpy.data.objects for n in settings)  # the empties are gone
    src = joined.implicit.source
    assert (src.mesh_elements, src.thickness, src.attribute) == ("VERTICES", "ATTRIBUTE", "radius")
    assert_same_surfaces(before, surfaces(model))  # the same field, keyframes included
    # ... and it is one object in Edit Mode
    assert bpy.ops.implicit.separate_blobs() == {"FINISHED"}
    back = {o.name: o for o in bpy.context.selected_objects}
    assert set(back) == set(settings)  # names kept
    for name, (r, w, c, m, t) in settings.items():
        o = back[name]
        s = o.implicit.source
        assert o.implicit.role == "SOURCE" and o.type == "EMPTY" and s.shape == "POINT"
        if name not in {"Blob.0", "Blob.2"}:  # (the keyframed ones are checked through their surface)
            assert s.radius == pytest.approx(r, rel=1e-5) and s.weight == pytest.approx(w, rel=1e-6)
            assert tuple(s.color) == pytest.approx(c, abs=1e-6) and np.allclose(o.matrix_world.translation, t)
            assert s.material_slot == m and o.scale[:] == (1.0, 1.0, 1.0)
    assert_same_surfaces(before, surfaces(model))
    assert back["Blob.2"].animation_data.action is not None  # its keyframes came back to the empty


def test_what_one_vertex_cannot_carry_stays_an_empty(scene):
    model, blobs = animated_model()
    ellipsoid = add_empty(model, "Ellipsoid", location=(0, -2, 0))
    ellipsoid.scale = (1.0, 0.6, 0.4)
    capsule = add_empty(model, "Capsule", location=(0, 2, 0))
    capsule.implicit.source.extent = (0.5, 0, 0)
    box = add_empty(model, "Box", location=(0, 0, 2))
    box.implicit.source.shape = "BOX"
    off = add_empty(model, "Off", location=(2, 2, 2))
    off.implicit.source.enabled = False
    gauss = add_empty(model, "Gauss", location=(-2, -2, 0), kernel="GAUSSIAN")
    select(*blobs, ellipsoid, capsule, box, off, gauss)
    assert bpy.ops.implicit.join_blobs() == {"FINISHED"}
    for name in ("Ellipsoid", "Capsule", "Box", "Off"):
        assert name in bpy.data.objects, name
    joined = [o for o in model.children_recursive if o.type == "MESH" and o.implicit.role == "SOURCE"]
    # one source per kernel: the Gaussian blob gets its own
    assert sorted(len(o.data.vertices) for o in joined) == [1, 5]
    assert {o.implicit.source.kernel for o in joined} == {"WYVILL", "GAUSSIAN"}


def test_blobs_of_a_non_sum_group_are_not_joined(scene):
    model = new_model(voxel=0.1)
    bpy.context.view_layer.objects.active = model
    bpy.ops.implicit.add_group(blend="SMOOTH_UNION", move_selected=False)
    group = bpy.context.active_object
    a = add_empty(group, "A", location=(-0.5, 0, 0))
    b = add_empty(group, "B", location=(0.5, 0, 0))
    select(a, b)
    with pytest.raises(RuntimeError, match="Smooth Union, not a sum"):
        bpy.ops.implicit.join_blobs()
    assert "A" in bpy.data.objects and "B" in bpy.data.objects


def test_polls_say_what_is_needed(scene):
    model = new_model(voxel=0.1)
    select(model)
    assert not bpy.ops.implicit.join_blobs.poll()
    assert not bpy.ops.implicit.separate_blobs.poll()
    a = add_empty(model, "A")
    select(a)
    assert bpy.ops.implicit.join_blobs.poll() and not bpy.ops.implicit.separate_blobs.poll()


def test_a_point_cloud_source_separates_into_empties(scene):
    from implicit_modeling.operators.ops.blobs import pointcloud_from_mesh

    model = new_model(voxel=0.08)
    me = bpy.data.meshes.new("CloudMesh")
    me.from_pydata([(-1.5, 0, 0), (1.5, 0, 0)], [], [])
    me.attributes.new("radius", "FLOAT", "POINT").data.foreach_set("value", [0.7, 1.1])
    me.attributes.new("weight", "FLOAT", "POINT").data.foreach_set("value", [1.0, 2.0])
    cloud = bpy.data.objects.new("Cloud", pointcloud_from_mesh(me, "Cloud"))
    bpy.context.scene.collection.objects.link(cloud)
    cloud.parent = model
    cloud.location = (0.0, 0.5, 0.0)
    cloud.implicit.role = "SOURCE"
    before = surfaces(model)
    select(cloud)
    assert bpy.ops.implicit.separate_blobs() == {"FINISHED"}
    empties = sorted(bpy.context.selected_objects, key=lambda o: o.location.x)
    assert [o.type for o in empties] == ["EMPTY", "EMPTY"] and "Cloud" not in bpy.data.objects
    assert [round(o.implicit.source.radius, 6) for o in empties] == [0.7, 1.1]
    assert [o.implicit.source.weight for o in empties] == [1.0, 2.0]
    assert np.allclose(empties[0].matrix_world.translation, (-1.5, 0.5, 0))
    assert_same_surfaces(before, surfaces(model))
