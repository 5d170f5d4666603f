"""Velocity only when used (issue 14 item 4): scrubbing writes none and computes none; a
render with motion blur, an exporter evaluating for render, or *Compute Velocity: Always*
get it, and it is the motion's."""

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, new_model, verts

FPS = 24
STEP = 0.5  # the blob moves +x by this much per frame


def moving_blob():
    """A lone Wyvill blob of radius 1.5 translating +x at STEP per frame (constant radius)."""
    model = new_model(voxel=0.1, name="Model")
    model.implicit.model.render_voxel_size = 0.1  # renders and exports as cheap as the viewport
    src = add_empty(model, "Blob", radius=1.5)
    for f in (1, 2, 3):
        src.location = (STEP * (f - 1), 0.0, 0.0)
        src.keyframe_insert("location", frame=f)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, 3
    return model


@pytest.fixture
def velocity_calls(monkeypatch, addon):
    """Every live velocity computation (the expensive part), by frame."""
    from implicit_modeling.operators.runtime import frames

    calls = []
    real = frames._live_velocity

    def counting(model, scene, frame, *args):
        calls.append(frame)
        return real(model, scene, frame, *args)

    monkeypatch.setattr(frames, "_live_velocity", counting)
    return calls


def velocity(model):
    attr = model.data.attributes.get("velocity")
    if attr is None:
        return None
    assert attr.data_type == "FLOAT_VECTOR" and attr.domain == "POINT"
    v = np.zeros(len(attr.data) * 3, dtype=np.float32)
    attr.data.foreach_get("vector", v)
    return v.reshape(-1, 3)


def check_translation(points, v, center):
    """A rigid translation of STEP per frame: the backward difference gives, at each vertex,
    the distance along the normal back to the previous frame's sphere per frame time, plus
    the skeleton's motion along the surface."""
    q = points - center
    r = np.linalg.norm(q, axis=1).mean()  # the meshed sphere's radius
    n = q / np.linalg.norm(q, axis=1, keepdims=True)
    back = points - (center - (STEP, 0, 0))  # from the previous frame's center
    b = np.sum(back * n, axis=1)
    s = b - np.sqrt(b * b - (np.sum(back * back, axis=1) - r * r))  # |back - s n| = r
    vn = np.sum(v * n, axis=1)
    np.testing.assert_allclose(vn, FPS * s, atol=0.03 * FPS * STEP)
    vt = v - vn[:, None] * n
    along = np.array([1.0, 0, 0]) - n[:, 0:1] * n  # the motion's part along the surface
    np.testing.assert_allclose(vt, FPS * STEP * along, atol=0.1 * FPS * STEP)


def test_scrubbing_writes_and_computes_no_velocity(scene, velocity_calls):
    model = moving_blob()
    xs = []
    for f in (1, 2, 3, 2, 3):
        scene.frame_set(f)
        assert len(model.data.vertices) > 500 and velocity(model) is None, f
        xs.append(verts(model)[:, 0].mean())
    np.testing.assert_allclose(xs, [0, STEP, 2 * STEP, STEP, 2 * STEP], atol=1e-3)  # it did re-mesh
    assert velocity_calls == []


def test_velocity_when_the_user_asks_is_the_motion(scene, velocity_calls):
    model = moving_blob()
    model.implicit_cache.velocity_use = "ALWAYS"
    scene.frame_set(1)
    scene.frame_set(2)
    v = velocity(model)
    assert v is not None and len(v) == len(model.data.vertices) and velocity_calls[-1] == 2
    check_translation(verts(model), v, center=np.array([STEP, 0, 0]))
    model.implicit_cache.velocity = "NONE"  # no velocity at all, even when asked
    scene.frame_set(3)
    assert velocity(model) is None


@pytest.mark.parametrize("blur", [True, False])
def test_renders_get_velocity_with_motion_blur_only(scene, tmp_path, velocity_calls, blur):
    model = moving_blob()
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.filepath = str(tmp_path / "f_")
    scene.render.use_motion_blur = blur
    scene.frame_end = 2
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = (0.0, 0.0, 10.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    seen = {}

    def record(sc, *_):
        v = velocity(model)
        seen[sc.frame_current] = None if v is None else (verts(model), v)

    bpy.app.handlers.render_post.append(record)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.render_post.remove(record)
    assert sorted(seen) == [1, 2]
    if blur:
        assert seen[1] is None  # no frame before the first: nothing to difference
        check_translation(*seen[2], center=np.array([STEP, 0, 0]))
    else:
        assert seen == {1: None, 2: None} and velocity_calls == []


def test_an_export_evaluating_for_render_gets_velocity(scene, tmp_path, velocity_calls):
    model = moving_blob()
    seen = {}

    def record(sc, *_):  # after the add-on's own frame handler
        v = velocity(model)
        seen[sc.frame_current] = None if v is None else (verts(model), v)

    bpy.app.handlers.frame_change_post.append(record)
    try:
        assert bpy.ops.wm.alembic_export(filepath=str(tmp_path / "shot.abc"), start=1, end=3,
                                         evaluation_mode="RENDER") == {"FINISHED"}
        n = len(velocity_calls)
        assert n >= 2  # frames 2 and 3 (frame 1 has no frame before it)
        check_translation(*seen[3], center=np.array([2 * STEP, 0, 0]))
        # a viewport-evaluated export is like scrubbing: the user asks for velocity if it needs it
        assert bpy.ops.wm.alembic_export(filepath=str(tmp_path / "view.abc"), start=1, end=3,
                                         evaluation_mode="VIEWPORT") == {"FINISHED"}
        assert len(velocity_calls) == n
    finally:
        bpy.app.handlers.frame_change_post.remove(record)


def test_velocity_needed_follows_scene_and_object_motion_blur(scene, live_state, addon):
    from implicit_modeling.operators.runtime.frames import velocity_needed

    model = moving_blob()

    class Depsgraph:
        def __init__(self, mode):
            self.mode = mode

    viewport, render = Depsgraph("VIEWPORT"), Depsgraph("RENDER")
    assert not velocity_needed(model, scene, viewport)
    assert velocity_needed(model, scene, render)  # outside a render: an exporter
    live_state.render_started()
    try:
        scene.render.use_motion_blur = False
        assert not velocity_needed(model, scene, render)
        scene.render.use_motion_blur = True
        assert velocity_needed(model, scene, render)
        model.cycles.use_motion_blur = False  # the object opts out (Object > Motion Blur)
        assert not velocity_needed(model, scene, render)
    finally:
        live_state.render_finished()
    model.implicit_cache.velocity_use = "ALWAYS"
    assert velocity_needed(model, scene, viewport)


def test_scrubbing_meshes_from_scratch_when_everything_moves(scene, addon):
    """After a frame whose incremental re-mesh fell back to the full path, the next frames
    mesh from scratch (no failed attempt first); an animation of one blob among many stays
    incremental. Either way the frame's mesh is its surface."""
    from implicit_modeling.operators.runtime import update

    model = new_model(voxel=0.1)
    grid = [add_empty(model, f"B{i:02d}", location=(i % 5 - 2.0, i // 5 - 2.0, 0.0), radius=0.9)
            for i in range(25)]
    for f in (1, 2, 3, 4):
        for b in grid:  # all of them move
            b.location.z = 0.3 * f
            b.keyframe_insert("location", frame=f)
    paths = []
    for f in (1, 2, 3, 4):
        scene.frame_set(f)
        paths.append(model.implicit.model.last_remesh)
        assert verts(model)[:, 2].mean() == pytest.approx(0.3 * f, abs=1e-3)
    assert paths[1] == "full" and paths[2:] == ["", ""]  # "": meshed from scratch
    assert update.FRESH_FRAMES >= 2
    # one blob of 25 animated: incremental frame after frame
    lone = new_model(voxel=0.1, name="Lone")
    blobs = [add_empty(lone, f"L{i:02d}", location=(i % 5 - 2.0, i // 5 - 2.0, 5.0), radius=0.9)
             for i in range(25)]
    for f in (1, 2, 3, 4):
        blobs[12].location.x = 0.1 * f
        blobs[12].keyframe_insert("location", frame=f)
    lone_paths = []
    for f in (1, 2, 3, 4):
        scene.frame_set(f)
        lone_paths.append(lone.implicit.model.last_remesh)
    assert all(p.startswith("incremental") for p in lone_paths[1:]), lone_paths
