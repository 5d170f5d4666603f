"""The writer grows a mesh of triangles in place when the next one has more faces (the old
faces keep their offsets), and the result is exactly what writing into a fresh mesh gives."""

import bpy
import numpy as np
import pytest

FIELDS = {"FLOAT_VECTOR": ("vector", 3), "FLOAT_COLOR": ("color", 4), "FLOAT2": ("vector", 2),
          "INT32_2D": ("value", 2), "FLOAT": ("value", 1), "INT": ("value", 1), "BOOLEAN": ("value", 1)}


def dump(me):
    """Every attribute (name, domain, type -> values) and the face offsets and sizes."""
    out = {}
    for name in [a.name for a in me.attributes]:
        a = me.attributes[name]  # by name: iterating may report another layer's type
        field, width = FIELDS[a.data_type]
        arr = np.empty(len(a.data) * width, bool if a.data_type == "BOOLEAN" else
                       np.int32 if a.data_type.startswith("INT") else np.float32)
        a.data.foreach_get(field, arr)
        out[(a.name, a.domain, a.data_type)] = arr
    for prop in ("loop_start", "loop_total"):
        arr = np.empty(len(me.polygons), np.int32)
        me.polygons.foreach_get(prop, arr)
        out[prop] = arr
    return out


def assert_same(me, ref):
    a, b = dump(me), dump(ref)
    assert a.keys() == b.keys(), set(a) ^ set(b)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert me.uv_layers.active.name == ref.uv_layers.active.name
    assert me.color_attributes.active_color.name == ref.color_attributes.active_color.name
    assert not me.validate(verbose=False)


@pytest.fixture
def edits():
    """A remesher's meshes (with their edges, colors, materials and texture coordinates) of 5 blobs
    whose first one grows from edit to edit: each has more faces than the last."""
    from implicit_modeling.implicit_addon import Balls, Model
    from implicit_modeling.implicit_addon.meshing.analysis import corner_edges
    from implicit_modeling.implicit_addon.meshing.remesh import Remesher

    rng = np.random.default_rng(2)
    c = rng.uniform(-1.5, 1.5, (5, 3))
    r = Remesher()
    meshes = []
    for k in range(4):
        radii = np.array([0.8 + 0.04 * k, 0.9, 1.0, 0.7, 0.85])
        m = r.polygonize(Model(Balls(c, radii, 2.0, colors=rng.uniform(0, 1, (5, 4)),
                                     materials=[0, 1, 2, 1, 0]), 0.6), voxel_size=0.08)
        if m.edges is None:  # NumPy's extraction: as if read back from Blender (the compiled one has them)
            m.edges, m.corner_edges = corner_edges(m.faces)
        meshes.append(m)
    return meshes


def test_a_growing_mesh_is_written_in_place_and_equals_a_fresh_write(addon, edits, monkeypatch):
    from implicit_modeling.operators.convert import mesh_writer

    assert all(len(a.faces) < len(b.faces) for a, b in zip(edits, edits[1:]))
    paths = []
    grow = mesh_writer._grow
    monkeypatch.setattr(mesh_writer, "_grow", lambda *a: paths.append(grow(*a)) or paths[-1])
    me = bpy.data.meshes.new("grown")
    mesh_writer.write_mesh(me, edits[0])
    for m in edits[1:]:
        before = len(me.polygons)
        mesh_writer.write_mesh(me, m)
        assert len(me.polygons) == len(m.faces) > before
        monkeypatch.setattr(mesh_writer, "_grow", grow)
        ref = bpy.data.meshes.new("fresh")
        mesh_writer.write_mesh(ref, m)
        monkeypatch.setattr(mesh_writer, "_grow", lambda *a: paths.append(grow(*a)) or paths[-1])
        assert_same(me, ref)
        bpy.data.meshes.remove(ref)
    assert paths == [False, True, True, True]  # the first write into an empty mesh clears it


def test_a_shrinking_mesh_or_a_mesh_with_other_faces_is_cleared(addon, edits):
    from implicit_modeling.operators.convert import mesh_writer

    me = bpy.data.meshes.new("shrunk")
    mesh_writer.write_mesh(me, edits[-1])
    assert mesh_writer.write_geometry(me, edits[0]) == "cleared"  # fewer faces: Blender cannot drop any
    mesh_writer.write_mesh(me, edits[0], smooth=False)
    ref = bpy.data.meshes.new("fresh")
    mesh_writer.write_mesh(ref, edits[0], smooth=False)
    assert_same(me, ref)
    # a quad among the faces: the offsets are not 3 i, so the mesh is cleared, not grown
    quad = bpy.data.meshes.new("quad")
    quad.from_pydata([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [], [(0, 1, 2, 3)])
    assert mesh_writer.write_geometry(quad, edits[1]) == "cleared"
    mesh_writer.write_mesh(quad, edits[1], smooth=False)  # flat now: from smooth to flat
    mesh_writer.write_mesh(ref, edits[1], smooth=False)
    assert_same(quad, ref)
