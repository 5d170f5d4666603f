"""Bad input coming from Blender, as an artist or a script would produce it.

Every case goes through the live path (the depsgraph handler, as in the UI)
or ``update.update_model``: the model's ``last_error`` names the object and the
problem, the last good mesh stays, nothing escapes the handler, and a healthy
model next to the broken one keeps updating.
"""

import math

import bpy
import numpy as np
import pytest
from bl_helpers import VOXEL as FINE_VOXEL
from bl_helpers import add_empty, new_model, ring_curve, source, update, verts

VOXEL = 0.1


def radius_of(kernel, R, weight=1.0, T=0.5):
    from implicit_modeling.implicit_addon.field.kernels import make_kernel

    return R * make_kernel(kernel).inverse(T / weight)


def meshed_pair():
    """A broken-to-be model with one ball, and a healthy neighbour model."""
    bad = new_model(voxel=VOXEL, name="Bad")
    ball = add_empty(bad, "Ball", radius=1.0)
    good = new_model(voxel=VOXEL, name="Good")
    other = add_empty(good, "Other", radius=1.0)
    bpy.context.view_layer.update()  # background mode: the handler meshes at once
    assert bad.implicit.model.last_error == "" and len(bad.data.vertices) > 100
    return bad, ball, good, other


def _nan_radius(ball, bad):
    ball.implicit.source.radius = math.nan


def _nan_weight(ball, bad):
    ball.implicit.source.weight = math.nan


def _nan_location(ball, bad):
    ball.location.x = math.nan


def _inf_scale(ball, bad):
    ball.scale = (math.inf, 1.0, 1.0)


def _zero_scale(ball, bad):
    ball.scale = (1.0, 0.0, 1.0)


def _nan_threshold(ball, bad):
    bad.implicit.model.threshold = math.nan


def _nan_voxel(ball, bad):
    bad.implicit.model.voxel_size = math.nan


def _tiny_voxel(ball, bad):
    bad.implicit.model.voxel_size = 1e-4  # ~10^12 voxels: refused before allocating


def _nan_bounds(ball, bad):
    bad.implicit.model.use_bounds = True
    bad.implicit.model.bounds_max = (math.nan, 2.0, 2.0)


#: (edit, text the error must contain: the object and/or the setting).
BAD_EDITS = {
    "nan radius": (_nan_radius, "Ball: root.children[0].radius: must be finite (got NaN or infinity)"),
    "nan weight": (_nan_weight, "Ball: root.children[0].weight: must be finite (got NaN or infinity)"),
    "nan location": (_nan_location, "Ball: root.children[0].transform"),
    "inf scale": (_inf_scale, "Ball: root.children[0].transform"),
    "zero scale": (_zero_scale, "invertible"),
    "nan threshold": (_nan_threshold, "threshold: must be finite (got NaN or infinity)"),
    "nan voxel size": (_nan_voxel, "voxel_size: must be finite (got NaN or infinity)"),
    "voxel too small for memory": (_tiny_voxel, "Memory Limit"),
    "nan bounds": (_nan_bounds, "bounds"),
}


@pytest.mark.parametrize("case", list(BAD_EDITS))
def test_bad_value_names_it_keeps_the_mesh_and_spares_the_neighbour(scene, case):
    edit, expected = BAD_EDITS[case]
    bad, ball, good, other = meshed_pair()
    before = verts(bad).copy()
    edit(ball, bad)
    other.location.x = 0.5  # the same depsgraph update also edits the healthy model
    bpy.context.view_layer.update()  # must not raise: the handler swallows and records
    err = bad.implicit.model.last_error
    assert expected in err, err
    if case == "zero scale":
        assert err.startswith("Ball: "), err
    assert np.array_equal(verts(bad), before)  # the last good mesh stays, untouched
    assert good.implicit.model.last_error == ""
    assert abs(verts(good).mean(axis=0)[0] - 0.5) < 0.01  # and the neighbour re-meshed


def test_fixing_the_value_clears_the_error(scene):
    bad, ball, _, _ = meshed_pair()
    n = len(bad.data.vertices)
    ball.implicit.source.radius = math.nan
    bpy.context.view_layer.update()
    assert bad.implicit.model.last_error
    ball.implicit.source.radius = 1.2
    bpy.context.view_layer.update()
    assert bad.implicit.model.last_error == ""
    r = np.linalg.norm(verts(bad), axis=1)
    assert len(bad.data.vertices) > n  # a bigger ball now
    assert np.abs(r - radius_of("wyvill", 1.2)).max() < 0.1 * VOXEL


def test_radius_below_zero_is_clamped_and_a_vanished_surface_says_why(scene):
    bad, ball, _, _ = meshed_pair()
    ball.implicit.source.radius = -1.0  # RNA clamps to its minimum (1e-12: any radius > 0 the engine takes)
    assert ball.implicit.source.radius == pytest.approx(1e-12)
    bpy.context.view_layer.update()
    ms = bad.implicit.model
    assert len(bad.data.vertices) == 0  # a ball far below one voxel: honestly nothing
    assert ms.last_error.startswith("empty surface:") and "voxel size 0.1" in ms.last_error


def test_zero_curve_point_radii_give_an_empty_surface_message(scene):
    model = new_model(voxel=VOXEL)
    cu = bpy.data.curves.new("Thin", "CURVE")
    sp = cu.splines.new("POLY")
    sp.points.add(1)
    sp.points[1].co = (1, 0, 0, 1)
    for p in sp.points:
        p.radius = 0.0
    obj = bpy.data.objects.new("Thin", cu)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent, obj.implicit.role = model, "SOURCE"
    bpy.context.view_layer.update()
    assert "empty surface" in model.implicit.model.last_error


def _link_source(parent, name, data):
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = parent
    obj.implicit.role = "SOURCE"
    return obj


@pytest.mark.parametrize("spline_type", ["POLY", "BEZIER", "NURBS"])
def test_single_point_curve_is_a_ball_of_that_points_radius(scene, spline_type):
    model = new_model(voxel=0.05)
    cu = bpy.data.curves.new("Dot", "CURVE")
    cu.dimensions = "3D"
    sp = cu.splines.new(spline_type)
    p = sp.bezier_points[0] if spline_type == "BEZIER" else sp.points[0]
    p.co = (0.5, -0.25, 0.3) if spline_type == "BEZIER" else (0.5, -0.25, 0.3, 1.0)
    p.radius = 0.5
    dot = _link_source(model, "Dot", cu)
    dot.implicit.source.radius = 2.0  # radius scale x point radius = 1.0
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == ""
    r = np.linalg.norm(verts(model) - (0.5, -0.25, 0.3), axis=1)
    assert len(r) > 100 and np.abs(r - radius_of("wyvill", 1.0)).max() < 0.1 * 0.05


def _armature_without_bones():
    return bpy.data.armatures.new("NoBones")


@pytest.mark.parametrize("kind", ["curve without splines", "mesh vertices", "mesh edges", "mesh faces",
                                  "edges of a point mesh", "armature without bones"])
def test_empty_sources_add_nothing_and_break_nothing(scene, kind):
    """An emptied source (all vertices deleted, a geometry-nodes count at 0)
    is legal mid-edit or mid-animation: it contributes nothing."""
    model = new_model(voxel=VOXEL)
    add_empty(model, "Ball", radius=1.0)
    if kind == "curve without splines":
        data = bpy.data.curves.new("C", "CURVE")
    elif kind == "armature without bones":
        data = _armature_without_bones()
    else:
        data = bpy.data.meshes.new("M")
        if kind == "edges of a point mesh":
            data.from_pydata([(0, 0, 3)], [], [])
    obj = _link_source(model, "Empty Source", data)
    if data.__class__.__name__ == "Mesh":
        obj.implicit.source.mesh_elements = "VERTICES" if kind == "mesh vertices" else (
            "FACES" if kind == "mesh faces" else "EDGES")
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == ""
    r = np.linalg.norm(verts(model), axis=1)
    assert np.abs(r - radius_of("wyvill", 1.0)).max() < 0.1 * VOXEL  # just the ball
    bpy.data.objects["Ball"].implicit.source.enabled = False  # only the empty source is left
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error.startswith("no sources")
    assert len(model.data.vertices) == 0


def test_model_with_no_sources_says_so(scene):
    bpy.ops.implicit.add_model(with_source=False)
    model = bpy.context.active_object
    assert model.implicit.model.last_error.startswith("no sources")
    assert len(model.data.vertices) == 0
    assert not bpy.ops.implicit.select_sources.poll()


def test_deleted_lattice_names_the_warp_and_keeps_the_mesh(scene):
    model = new_model(voxel=VOXEL)
    lat = bpy.data.objects.new("Cage", bpy.data.lattices.new("Cage"))
    bpy.context.scene.collection.objects.link(lat)
    lat.scale = (3, 3, 3)
    warp = add_empty(model, "Warp", role="WARP")
    warp.implicit.warp.warp = "FFD"
    warp.implicit.warp.lattice = lat
    add_empty(warp, "Ball", radius=1.0)
    good = new_model(voxel=VOXEL, name="Good")
    add_empty(good, "Other")
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == ""
    before = verts(model).copy()
    bpy.data.objects.remove(lat, do_unlink=True)  # the pointer becomes None
    good.children[0].location.z = 0.5
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == "Warp: lattice warp has no Lattice object"
    assert np.array_equal(verts(model), before)
    assert abs(verts(good).mean(axis=0)[2] - 0.5) < 0.01


def test_an_engine_crash_is_recorded_and_does_not_escape_the_handler(scene, monkeypatch):
    """An unexpected exception (an engine bug) in one model: recorded as an
    internal error, the handler returns normally, other models update."""
    from implicit_modeling.operators.runtime import update

    bad, ball, good, other = meshed_pair()
    n = len(bad.data.vertices)
    real = update.mesh_model

    def exploding(model, *a, **k):
        if model.name == "Bad":
            raise ZeroDivisionError("boom")
        return real(model, *a, **k)

    monkeypatch.setattr(update, "mesh_model", exploding)
    ball.location.x = 0.3
    other.location.x = 0.5
    bpy.context.view_layer.update()
    assert bad.implicit.model.last_error == "internal error: ZeroDivisionError: boom"
    assert len(bad.data.vertices) == n
    assert abs(verts(good).mean(axis=0)[0] - 0.5) < 0.01


def test_many_empties_are_one_vectorized_update(scene, monkeypatch):
    """200 empties: every one is an element, moving one re-meshes the model
    once (not once per empty) and leaves other models alone."""
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=0.2)
    rng = np.random.default_rng(7)
    for i in range(200):
        add_empty(model, f"E{i:03d}", location=tuple(rng.uniform(-3, 3, 3)), radius=0.6)
    bystander = new_model(voxel=VOXEL, name="Bystander")
    add_empty(bystander, "Alone")
    bpy.context.view_layer.update()
    ms = model.implicit.model
    assert ms.last_error == "" and ms.last_elements == 200
    calls = []
    real = update.mesh_model
    monkeypatch.setattr(update, "mesh_model", lambda m, *a, **k: calls.append(m.name) or real(m, *a, **k))
    e = bpy.data.objects["E100"]
    e.location = (10, 10, 10)  # far from everything: its own component
    bpy.context.view_layer.update()
    assert calls == [model.name]
    assert verts(model).max(axis=0).min() > 10.0


def test_packed_point_blobs_are_the_same_field(scene):
    """The Blender layer hands over the tree as read (one ``ball`` per empty); the engine's
    sum packs them, one pack per kernel: the field (values, gradients) and colors equal
    the one-node-per-empty sum."""
    from implicit_modeling.implicit_addon.field.attributes import AttributeAccumulator
    from implicit_modeling.operators.convert import scene_from_blender as sfb
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=VOXEL)
    rng = np.random.default_rng(3)
    for i in range(12):
        e = add_empty(model, f"E{i:02d}", location=tuple(rng.uniform(-1.5, 1.5, 3)), radius=0.5 + 0.1 * i,
                      kernel=("WYVILL", "BLENDER", "GAUSSIAN")[i % 3], weight=(1.0, -0.4, 2.0)[i % 3])
        e.scale = tuple(rng.uniform(0.5, 1.5, 3))
        e.rotation_euler = tuple(rng.uniform(0, 3, 3))
        e.implicit.source.color = tuple(rng.uniform(0, 1, 3)) + (1.0,)
    add_empty(model, "Torus", radius=0.6).implicit.source.shape = "TORUS"  # not a point blob: left alone
    d = sfb.scene_dict_for(model, bpy.context.evaluated_depsgraph_get())
    blend = d["root"]["children"][0]
    assert [c["type"] for c in blend["children"]].count("ball") == 12  # as read, nothing reshaped
    engine = sfb.model_from_scene_dict(d).model
    node = engine.root.children[0]
    assert len(node.children) == 12 and len(node.groups().packs) == 3  # one pack per kernel
    p = rng.uniform(-2.5, 2.5, (4000, 3))
    v, g = node.evaluate(p)
    v0 = sum(c.values(p) for c in node.children)
    g0 = sum(c.evaluate(p)[1] for c in node.children)
    assert np.count_nonzero(v0 > 0.5) > 100
    assert np.allclose(v, v0, atol=1e-9) and np.allclose(g, g0, atol=1e-9)
    packed, single = AttributeAccumulator(len(p)), AttributeAccumulator(len(p))
    node.accumulate_attributes(p, packed)
    for c in node.children:
        c.accumulate_attributes(p, single)
    assert np.allclose(packed.colors(), single.colors(), atol=1e-12)
    assert np.array_equal(packed.element, single.element) and packed.names == single.names
    bpy.context.view_layer.update()
    assert model.implicit.model.last_error == "" and model.implicit.model.last_elements == 13
    # a bad empty among them: its error names it
    bpy.data.objects["E07"].implicit.source.radius = math.nan
    n = len(model.data.vertices)
    assert not update.update_model(model)
    assert model.implicit.model.last_error.startswith("E07: "), model.implicit.model.last_error
    assert len(model.data.vertices) == n


def test_shape_keys_on_the_model_are_refused_not_frozen(scene):
    """Shape keys pin the evaluated mesh to their stored positions: the model
    would look frozen. The update refuses with a message; removing them heals it."""
    model = new_model(voxel=VOXEL)
    ball = add_empty(model, "Ball")
    bpy.context.view_layer.update()
    model.shape_key_add(name="Basis")
    ball.location.x = 0.3
    bpy.context.view_layer.update()
    err = model.implicit.model.last_error
    assert "shape keys" in err and err.startswith("Model: "), err
    model.shape_key_clear()
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    me = model.evaluated_get(dg).data
    co = np.array([v.co[:] for v in me.vertices])
    assert model.implicit.model.last_error == "" and abs(co.mean(axis=0)[0] - 0.3) < 0.01  # what is displayed


def test_export_to_an_unwritable_place_is_refused_and_keeps_the_old_file(scene, tmp_path):
    import json

    model = new_model(voxel=0.2)
    add_empty(model, "Ball", radius=1.0)
    bpy.context.view_layer.objects.active = model
    good = tmp_path / "scene.json"
    assert bpy.ops.implicit.export_scene(filepath=str(good)) == {"FINISHED"}
    before = good.read_bytes()
    assert json.loads(before)["root"] is not None
    with pytest.raises(RuntimeError, match="Cannot write"):
        bpy.ops.implicit.export_scene(filepath=str(tmp_path / "no_such_dir" / "scene.json"))
    # a directory in the way: the write fails, and nothing half-written is left behind
    (tmp_path / "blocked.json").mkdir()
    with pytest.raises(RuntimeError, match="Cannot write"):
        bpy.ops.implicit.export_scene(filepath=str(tmp_path / "blocked.json"))
    assert good.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocked.json", "scene.json"]


def test_edges_that_do_not_fit_the_faces_are_rebuilt_not_written():
    """The writer hands Blender an engine mesh's own edges only when they fit its faces
    (indices in range, spot-checked corners); otherwise Blender rebuilds them."""
    from implicit_modeling.implicit_addon import Balls, Model, polygonize
    from implicit_modeling.implicit_addon.meshing.analysis import corner_edges
    from implicit_modeling.operators.convert import mesh_writer

    engine = polygonize(Model(Balls([[0, 0, 0], [1.2, 0, 0]], 1.0, 2.0), 0.6), voxel_size=0.1)
    edges, corners = corner_edges(engine.faces)
    me = bpy.data.meshes.new("edges")
    for bad in ("swapped", "out of range"):
        wrong = corners.copy()
        if bad == "swapped":
            wrong[0, 0], wrong[5, 1] = wrong[5, 1], wrong[0, 0]
        else:
            wrong[3, 2] = len(edges) + 7
        engine.edges, engine.corner_edges = edges, wrong
        mesh_writer.write_mesh(me, engine)
        assert len(me.edges) == len(edges)
        assert not me.validate(verbose=False), bad  # nothing left for Blender to fix
    engine.edges, engine.corner_edges = edges, corners  # the right ones are used as they are
    mesh_writer.write_mesh(me, engine)
    assert len(me.edges) == len(edges) and not me.validate(verbose=False)


def test_compiled_extraction_edges_are_written_and_valid(addon):
    """A from-scratch polygonize with the compiled kernels carries its edges (marching cubes
    numbers them); the writer hands them to Blender as they are, and Blender finds nothing to fix."""
    from implicit_modeling.implicit_addon import Balls, Model, jit, polygonize
    from implicit_modeling.operators.convert import mesh_writer

    assert jit.wait(timeout=600), jit.status()
    rng = np.random.default_rng(3)
    engine = polygonize(Model(Balls(rng.uniform(-1.5, 1.5, (25, 3)), rng.uniform(0.5, 1.0, 25), 2.0), 0.6),
                        voxel_size=0.06)
    assert engine.edges is not None and engine.corner_edges is not None
    me = bpy.data.meshes.new("compiled_edges")
    mesh_writer.write_mesh(me, engine)
    got = np.empty(2 * len(me.edges), dtype=np.int32)
    me.attributes[".edge_verts"].data.foreach_get("value", got)
    assert np.array_equal(got.reshape(-1, 2), engine.edges)  # written, not rebuilt
    assert len(me.polygons) == len(engine.faces) and not me.validate(verbose=False)


# --------------------------------------------------------------------------
# errors keep the last mesh and name the object (finer voxels)


def test_error_keeps_last_mesh_and_others_update(scene):
    from implicit_modeling.operators.runtime.update import update_all

    good = new_model(voxel=FINE_VOXEL, name="Good")
    add_empty(good, "G1")
    bad = new_model(voxel=FINE_VOXEL, name="Bad")
    tube = source(bad, "Tube", ring_curve("Tube", n=8), radius=0.3)
    update_all()
    n = len(bad.data.vertices)
    assert n > 0
    # a bad parameter: convolution needs a kernel with a closed-form integral
    tube.implicit.source.kernel, tube.implicit.source.surface = "INVERSE_POWER", "CONVOLUTION"
    good.children[0].location.x = 0.5
    update_all()
    err = bad.implicit.model.last_error
    assert err.startswith("Tube: root.children[0].kernel: convolution surfaces need"), err
    assert len(bad.data.vertices) == n  # the last good mesh stays
    assert good.implicit.model.last_error == ""  # and the other model still updates
    assert abs(verts(good).mean(axis=0)[0] - 0.5) < 0.01
    # an absurd resolution is refused by the memory budget, before allocating
    tube.implicit.source.kernel = "WYVILL"
    bad.implicit.model.voxel_size = 1e-4
    update_all()
    err = bad.implicit.model.last_error.lower()
    assert "budget" in err or "memory" in err, err
    assert len(bad.data.vertices) == n
    bad.implicit.model.voxel_size = FINE_VOXEL  # fixing it clears the error
    update_all()
    assert bad.implicit.model.last_error == "" and len(bad.data.vertices) != n


def test_zero_scale_and_missing_lattice_name_the_object(scene):
    from implicit_modeling.operators.runtime.update import update_model

    model = new_model(voxel=FINE_VOXEL)
    flat = add_empty(model, "Flat")
    update(model)
    n = len(model.data.vertices)
    flat.scale = (1, 0, 1)
    assert not update_model(model)
    err = model.implicit.model.last_error
    assert err.startswith("Flat: ") and "invertible" in err, err
    assert len(model.data.vertices) == n
    flat.scale = (1, 1, 1)
    warp = add_empty(model, "Warp", role="WARP")
    warp.implicit.warp.warp = "FFD"  # an FFD warp empty without a lattice
    flat.parent = warp
    assert not update_model(model)
    assert "Warp: lattice warp has no Lattice object" in model.implicit.model.last_error
