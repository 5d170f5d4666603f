"""Many blobs in one object (issue 14 item 5): a mesh or point-cloud source whose points are
blobs with their own radius, weight, color and material slot from named attributes, edited in
Edit Mode with the surface following through ``bmesh``."""

import bmesh
import bpy
import numpy as np
import pytest
from bl_helpers import analytic_radius, new_model, update, verts

#: Three lone blobs: center, radius, weight, color, material slot.
BLOBS = [((-3.0, 0.0, 0.0), 1.0, 1.0, (1.0, 0.0, 0.0, 1.0), 0),
         ((0.0, 0.0, 0.0), 1.5, 2.0, (0.0, 1.0, 0.0, 1.0), 1),
         ((3.5, 0.0, 0.0), 0.8, 1.5, (0.0, 0.0, 1.0, 1.0), 1)]


def blob_mesh(name="Blobs", blobs=BLOBS):
    me = bpy.data.meshes.new(name)
    me.from_pydata([b[0] for b in blobs], [], [])
    for attr, kind, field, values in (("radius", "FLOAT", "value", [b[1] for b in blobs]),
                                      ("weight", "FLOAT", "value", [b[2] for b in blobs]),
                                      ("color", "FLOAT_COLOR", "color", [c for b in blobs for c in b[3]]),
                                      ("material", "INT", "value", [b[4] for b in blobs])):
        me.attributes.new(attr, kind, "POINT").data.foreach_set(field, values)
    return me


def blob_source(model, data, name="Blobs"):
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = model
    obj.implicit.role = "SOURCE"
    src = obj.implicit.source
    src.mesh_elements, src.thickness, src.attribute, src.radius = "VERTICES", "ATTRIBUTE", "radius", 1.0
    return obj


def model_with_materials():
    model = new_model(voxel=0.05)
    for name in ("Red", "Blue"):
        model.data.materials.append(bpy.data.materials.new(name))
    return model


def check_blobs(model, blobs=BLOBS):
    """Each lone blob has its analytic radius, its color and its material slot."""
    p = verts(model)
    me = model.data
    col = np.zeros(len(me.vertices) * 4)
    me.attributes["Color"].data.foreach_get("color", col)
    col = col.reshape(-1, 4)
    mat = np.zeros(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("material_index", mat)
    centers = np.array([b[0] for b in blobs])
    owner = np.argmin(np.linalg.norm(p[:, None] - centers[None], axis=2), axis=1)
    face_owner = owner[np.array([poly.vertices[0] for poly in me.polygons])]
    for i, (c, radius, weight, color, slot) in enumerate(blobs):
        r = np.linalg.norm(p[owner == i] - c, axis=1)
        assert len(r) > 50, i
        expected = analytic_radius("wyvill", radius, weight, model.implicit.model.threshold)
        assert np.abs(r - expected).max() < 0.02 * expected, i
        np.testing.assert_allclose(col[owner == i], np.tile(color, (len(r), 1)), atol=1e-3)
        assert set(mat[face_owner == i].tolist()) == {slot}, i


def test_mesh_vertices_are_blobs_with_their_own_settings(scene):
    model = model_with_materials()
    blob_source(model, blob_mesh())
    update(model)
    assert model.implicit.model.last_error == ""
    check_blobs(model)


def test_point_cloud_points_are_blobs_with_their_own_settings(scene):
    model = model_with_materials()
    pc = bpy.data.pointclouds.new("Cloud")
    pc.points.add(len(BLOBS)) if hasattr(pc.points, "add") else None
    if len(pc.points) != len(BLOBS):  # Blender 5.0: build it through a mesh's points
        me = blob_mesh("CloudMesh")
        pc = _pointcloud_from(me)
    obj = bpy.data.objects.new("Cloud", pc)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = model
    obj.implicit.role = "SOURCE"
    update(model)
    assert model.implicit.model.last_error == ""
    check_blobs(model)


def _pointcloud_from(me):
    """A point cloud with ``me``'s points and point attributes (radius, weight, color, material)."""
    from implicit_modeling.operators.ops.blobs import pointcloud_from_mesh

    return pointcloud_from_mesh(me, "Cloud")


def test_a_wrong_attribute_type_names_the_object(scene):
    model = model_with_materials()
    me = blob_mesh()
    me.attributes.remove(me.attributes["color"])
    me.attributes.new("color", "FLOAT", "POINT")
    blob_source(model, me)
    bpy.context.view_layer.update()
    err = model.implicit.model.last_error
    assert "Blobs" in err and "'color'" in err and "color point attribute" in err


def enter_edit_mode(obj):
    for o in bpy.context.selected_objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    assert obj.mode == "EDIT" and obj.data.is_editmode


def test_edit_mode_edits_drive_the_surface_through_bmesh(scene, monkeypatch):
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    model = model_with_materials()
    obj = blob_source(model, blob_mesh())
    update(model)
    reads = []
    real = sfb.edit_mesh_blobs
    monkeypatch.setattr(sfb, "edit_mesh_blobs", lambda o: reads.append(o.name) or real(o))
    enter_edit_mode(obj)
    bm = bmesh.from_edit_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    radius = bm.verts.layers.float["radius"]
    weight = bm.verts.layers.float["weight"]
    color = bm.verts.layers.float_color["color"]
    material = bm.verts.layers.int["material"]
    v = bm.verts[0]
    v.co = (-3.0, 2.0, 0.5)  # move the first blob, grow it, make it stronger, green, slot 1
    v[radius], v[weight], v[color], v[material] = 1.3, 1.4, (0.0, 1.0, 0.0, 1.0), 1
    bmesh.update_edit_mesh(obj.data)
    bpy.context.view_layer.update()  # what a drag in Edit Mode does on every step
    edited = [((-3.0, 2.0, 0.5), 1.3, 1.4, (0.0, 1.0, 0.0, 1.0), 1)] + BLOBS[1:]
    assert reads and set(reads) == {"Blobs"} and model.implicit.model.last_error == ""
    check_blobs(model, edited)
    assert tuple(obj.data.vertices[0].co) == BLOBS[0][0]  # the mesh itself waits for Object Mode
    shown = verts(model).copy()
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    assert tuple(obj.data.vertices[0].co) == (-3.0, 2.0, 0.5)
    check_blobs(model, edited)
    np.testing.assert_allclose(np.sort(verts(model), axis=0), np.sort(shown, axis=0), atol=1e-6)


def test_an_edit_mode_drag_of_one_of_many_blobs_re_meshes_incrementally(scene):
    model = new_model(voxel=0.1)
    grid = [((x, y, 0.0), 0.9, 1.0, (0.8, 0.8, 0.8, 1.0), 0) for x in range(-4, 5) for y in range(-4, 5)]
    obj = blob_source(model, blob_mesh(blobs=grid))
    update(model)
    enter_edit_mode(obj)
    bm = bmesh.from_edit_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    for step in range(3):
        bm.verts[40].co.z += 0.05 * (step + 1)
        bmesh.update_edit_mesh(obj.data)
        bpy.context.view_layer.update()
        assert model.implicit.model.last_remesh.startswith("incremental"), model.implicit.model.last_remesh
    done, total = (int(x) for x in model.implicit.model.last_remesh.split(": ")[1].split()[::2])
    assert done < 0.25 * total
    bpy.ops.object.mode_set(mode="OBJECT")


@pytest.mark.parametrize("missing", ["weight", "color", "material"])
def test_absent_blob_attributes_fall_back_to_the_source_settings(scene, missing):
    model = model_with_materials()
    me = blob_mesh()
    me.attributes.remove(me.attributes[missing])
    obj = blob_source(model, me)
    src = obj.implicit.source
    src.weight, src.color, src.material_slot = 1.2, (0.2, 0.3, 0.4, 1.0), 1
    update(model)
    fallback = {"weight": lambda b: (b[0], b[1], 1.2 * 1.0, b[3], b[4]),  # the source's Weight alone
                "color": lambda b: (b[0], b[1], 1.2 * b[2], (0.2, 0.3, 0.4, 1.0), b[4]),
                "material": lambda b: (b[0], b[1], 1.2 * b[2], b[3], 1)}[missing]
    check_blobs(model, [fallback(b) for b in BLOBS])
