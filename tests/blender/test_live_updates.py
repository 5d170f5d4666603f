"""Live updating: edits re-mesh the right models (incrementally while dragging),
manual mode waits for Update Now, the timer throttles and waits for release."""

import bpy
import numpy as np
from bl_helpers import (
    VOXEL,
    add_empty,
    components,
    new_model,
    ring_curve,
    source,
    update,
    verts,
    volume,
)


def test_moving_the_empty_moves_the_mesh_live(scene):
    model = new_model(voxel=VOXEL)
    ball = add_empty(model, "Ball", radius=1.0)
    bpy.context.view_layer.update()  # the depsgraph handler re-meshes (background: at once)
    c0 = verts(model).mean(axis=0)
    assert np.allclose(c0, 0.0, atol=0.01)
    ball.location = (0.7, -0.2, 0.3)
    bpy.context.view_layer.update()
    assert np.allclose(verts(model).mean(axis=0), (0.7, -0.2, 0.3), atol=0.01)
    # moving the model itself moves the surface without re-meshing (local space)
    n = model.implicit.model.last_seconds
    model.location = (5, 0, 0)
    bpy.context.view_layer.update()
    assert np.allclose(verts(model).mean(axis=0), (0.7, -0.2, 0.3), atol=0.01)
    assert model.implicit.model.last_seconds == n


def test_dragging_one_of_many_empties_remeshes_only_near_it(scene, live_state):
    """The viewport path re-meshes incrementally (implicit_addon.meshing.remesh) and
    writes exactly the surface a from-scratch polygonize gives."""
    from implicit_modeling.implicit_addon.meshing.polygonize import polygonize
    from implicit_modeling.operators.convert import scene_from_blender as sfb
    from implicit_modeling.operators.runtime.update import remesh_summary

    model = new_model(voxel=0.08)
    rng = np.random.default_rng(3)
    balls = [add_empty(model, f"Ball{i}", location=tuple(rng.uniform(-3, 3, 3)), radius=1.0, kernel="BLENDER",
                       weight=2.0) for i in range(30)]
    # a skeleton source beside the blobs (the sum keeps it; edits of blobs stay incremental)
    source(model, "Ring", ring_curve("Ring", radius=1.5, point_radius=1.0, n=16), radius=0.3)
    bpy.context.view_layer.update()
    ms = model.implicit.model
    assert ms.last_remesh == "full" and ms.last_error == ""
    for _ in range(3):
        balls[0].location.x += 0.05
        bpy.context.view_layer.update()
        assert ms.last_error == ""
        assert ms.last_remesh.startswith("incremental: "), ms.last_remesh
        done, total = (int(x) for x in ms.last_remesh.split(": ")[1].split(" blocks")[0].split(" of "))
        assert 0 < done < 0.3 * total
        # the engine tree was rebuilt from the last one's nodes (the moved empty's alone)
        assert live_state.scene_reuse(model, None).last_path == "reused"
    # what Blender shows is the full polygonize of the same scene
    dg = bpy.context.evaluated_depsgraph_get()
    d = sfb.scene_dict_for(model, dg)
    engine = sfb.model_from_scene_dict(d)
    ref = polygonize(engine.model, attributes=False, **sfb.polygonize_settings(model, False, dg))
    got = verts(model).astype(np.float32)
    want = ref.vertices.astype(np.float32)  # as Blender stores them: the same sort order
    assert got.shape == want.shape
    key = np.lexsort(got.T[::-1]), np.lexsort(want.T[::-1])
    assert np.abs(got[key[0]] - want[key[1]]).max() < 1e-5
    assert len(model.data.polygons) == len(ref.faces) and components(model) >= 1
    assert ms.last_vertices == len(ref.vertices)
    # the edges came from the remesher (kept up to date, no calc_edges) and are Blender-valid
    state = live_state.existing_remesher(model)._state
    assert state.mesh.edges is not None and len(state.mesh.edges) == len(model.data.edges)
    assert len(model.data.edges) * 2 == len(model.data.polygons) * 3  # closed triangle mesh
    assert not model.data.validate(verbose=False)  # nothing for Blender to fix
    # a render-time mesh is always from scratch
    assert remesh_summary(polygonize(engine.model, voxel_size=0.08).stats) == ""
    # editing the skeleton source re-meshes incrementally too (its changed segments' supports)
    ring = next(o for o in model.children if o.type == "CURVE")
    ring.data.splines[0].points.foreach_set("radius", [1.5] * 16)
    ring.data.update_tag()
    bpy.context.view_layer.update()
    assert ms.last_error == "" and ms.last_remesh.startswith("incremental: "), ms.last_remesh
    dg = bpy.context.evaluated_depsgraph_get()
    engine = sfb.model_from_scene_dict(sfb.scene_dict_for(model, dg))
    ref = polygonize(engine.model, attributes=False, **sfb.polygonize_settings(model, False, dg))
    assert len(model.data.vertices) == len(ref.vertices) and len(model.data.polygons) == len(ref.faces)
    assert not model.data.validate(verbose=False)


def test_manual_mode_waits_for_update(scene):
    model = new_model(voxel=VOXEL)
    ball = add_empty(model, "Ball")
    update(model)
    model.implicit.model.update_mode = "MANUAL"
    ball.location.x = 1.0
    bpy.context.view_layer.update()
    assert abs(verts(model).mean(axis=0)[0]) < 0.01
    bpy.context.view_layer.objects.active = model
    bpy.ops.implicit.update()
    assert abs(verts(model).mean(axis=0)[0] - 1.0) < 0.01


def test_deleting_and_reparenting_sources_remesh_the_right_models(scene):
    a = new_model(voxel=VOXEL, name="A")
    b = new_model(voxel=VOXEL, name="B")
    add_empty(a, "A1", location=(-0.5, 0, 0))
    moving = add_empty(a, "A2", location=(0.5, 0, 0))
    add_empty(b, "B1")
    bpy.context.view_layer.update()
    two = volume(a)
    assert two > 1.5 * volume(b)
    moving.parent = b  # leaves model A for model B
    bpy.context.view_layer.update()
    assert volume(a) < 0.7 * two and volume(b) > 0.9 * two
    bpy.data.objects.remove(moving, do_unlink=True)
    bpy.context.view_layer.update()
    assert volume(b) < 0.7 * two


def test_live_timer_throttles_and_waits_for_release(scene, live_state, monkeypatch):
    """The timer callback (run by hand: background mode has no event loop)."""
    from implicit_modeling.operators.runtime import live

    model = new_model(voxel=VOXEL)
    add_empty(model, "Ball")
    update(model)
    calls = []
    monkeypatch.setattr(live, "update_models", lambda models, *a, **k: [calls.append(m.name) for m in models])
    now = live.time.monotonic()
    live_state.clear_queue()
    live_state.queue(model, now)  # a live model re-meshes on the next tick
    assert live._timer() == live.LIVE_DELAY and calls == ["Model"]
    model.implicit.model.update_mode = "RELEASE"
    live_state.queue(model, live.time.monotonic())  # just edited: wait
    live._timer()
    assert calls == ["Model"] and live_state.is_queued(model)
    live_state.queue(model, live.time.monotonic() - live.RELEASE_DELAY - 0.01)  # edits paused
    live._timer()
    assert calls == ["Model", "Model"] and not live_state.has_pending()
    assert live._timer() is None  # nothing pending: the timer stops itself
    model.implicit.model.update_mode = "LIVE"
    model.implicit.model.last_seconds = 2 * live.SLOW_MESH  # a slow live model also waits
    live_state.queue(model, live.time.monotonic())
    live._timer()
    assert calls == ["Model", "Model"]
    live_state.clear_queue()


def test_the_change_signature_sees_every_ball_of_many(scene):
    """Hundreds of empties are hashed column by column (one array per field of the sibling
    ball dicts), not packed: the signature still changes with any one ball, its order, its
    name, and stays the same for the same tree."""
    from implicit_modeling.operators.runtime import update

    rng = np.random.default_rng(2)

    def tree(centers, names):
        kids = [{"type": "ball", "center": c.tolist(), "radius": 1.0, "weight": 2.0, "name": n,
                 "color": [0.8, 0.8, 0.8, 1.0]} for c, n in zip(centers, names)]
        kids.append({"type": "segment", "a": [0, 0, 0], "b": [1, 0, 0], "radius": 0.5})
        return {"format": "implicit-scene", "threshold": 0.6, "root": {"type": "sum", "children": kids}}

    c = rng.uniform(-3, 3, (40, 3))
    names = [f"Empty.{i:03d}" for i in range(40)]
    base = update.signature(tree(c, names))
    assert update.signature(tree(c.copy(), list(names))) == base
    moved = c.copy()
    moved[17, 1] += 0.01
    assert update.signature(tree(moved, names)) != base
    assert update.signature(tree(c[::-1], names[::-1])) != base  # order is part of the tree
    renamed = list(names)
    renamed[3] = "Other"
    assert update.signature(tree(c, renamed)) != base


def test_dragging_default_blobs_rebuilds_one_node_keeps_the_bounds_and_shows_the_scratch_surface(scene,
                                                                                               live_state):
    """The add-on's defaults (Wyvill kernel, relative resolution): a drag rebuilds the moved
    empty's node only, keeps the model's bounds while the blob stays inside, finds them again
    when it moves out, and Blender shows the from-scratch surface every step."""
    from implicit_modeling.implicit_addon.field.spatial import candidate_pairs
    from implicit_modeling.implicit_addon.meshing.polygonize import polygonize
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    model = new_model()
    ms = model.implicit.model
    ms.resolution_mode = "RELATIVE"
    rng = np.random.default_rng(5)
    blobs = [add_empty(model, f"Blob{i:02d}", location=tuple(rng.uniform(-2.5, 2.5, 3)),
                       radius=float(rng.uniform(0.8, 1.4))) for i in range(30)]
    bpy.context.view_layer.update()
    reuse = live_state.scene_reuse(model, None)
    inner = min(blobs, key=lambda o: o.location.length)
    outer = max(blobs, key=lambda o: o.location.x)
    for obj, dx, kept in ((inner, 0.03, True), (inner, -0.03, True), (outer, 0.6, False)):
        obj.location.x += dx
        bpy.context.view_layer.update()
        assert ms.last_error == "", ms.last_error
        assert reuse.last_path == "reused" and reuse.bounds_kept == kept
        if kept:
            assert ms.last_remesh.startswith("incremental: "), ms.last_remesh
        dg = bpy.context.evaluated_depsgraph_get()
        d = sfb.scene_dict_for(model, dg)
        ref = polygonize(sfb.model_from_scene_dict(d).model, voxel_size=d["voxel_size"], attributes=False)
        got, want = verts(model), ref.vertices
        assert got.shape == want.shape and len(model.data.polygons) == len(ref.faces)
        gi, wi = candidate_pairs(got, want - 1e-5, want + 1e-5)
        assert len(gi) == len(got) and np.array_equal(np.sort(wi), np.arange(len(want)))
