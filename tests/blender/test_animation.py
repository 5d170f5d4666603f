"""Animated models in Blender: renders follow the keyframes, bake cache, velocity.

Renders are tiny (64x64, orthographic camera looking down -Z, transparent
film) and compared through silhouettes (alpha): areas and centroids, never
file equality.
"""

import math
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bl_helpers import add_empty, new_model, verts  # noqa: E402

from implicit_addon.field.kernels import KERNELS  # noqa: E402

SIZE = 64
ORTHO = 5.0  # the camera sees x, y in [-2.5, 2.5]
PX = ORTHO / SIZE
RADII = (2.0, 2.5, 3.0)  # keyed source radius at frames 1, 2, 3
XS = (0.0, 0.5, 1.0)  # keyed source x at frames 1, 2, 3
C = KERNELS["wyvill"]().inverse(0.5)  # surface radius / R for a lone Wyvill blob at T = 0.5


def frames(addon):
    return addon.operators.runtime.frames


def state(addon):
    return addon.operators.runtime.state.STATE


def demos(addon):
    import importlib

    return importlib.import_module(f"{addon.__name__}.operators.demos")  # not imported by register()


def keyed_model():
    model = new_model(voxel=0.15, name="Model")
    model.implicit.model.render_voxel_size = 0.06
    src = add_empty(model, "Blob", radius=RADII[0], kernel="WYVILL")
    for f, (r, x) in enumerate(zip(RADII, XS), start=1):
        src.implicit.source.radius = r
        src.location = (x, 0.0, 0.0)
        src.keyframe_insert("implicit.source.radius", frame=f)
        src.keyframe_insert("location", frame=f)
    return model, src


def setup_render(scene, engine, path):
    scene.render.engine = engine
    scene.render.resolution_x = scene.render.resolution_y = SIZE
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = str(path)
    scene.frame_start, scene.frame_end = 1, 3
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = ORTHO
    cam.location = (0.0, 0.0, 10.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    if engine == "CYCLES":
        scene.cycles.samples = 4
        scene.cycles.use_denoising = False
        scene.cycles.device = "CPU"


def alpha(path):
    im = bpy.data.images.load(str(path))
    try:
        a = np.array(im.pixels[:], dtype=np.float32).reshape(im.size[1], im.size[0], 4)[..., 3]
    finally:
        bpy.data.images.remove(im)
    return a


def silhouette(path):
    """(area in px, centroid x in world units) of the alpha mask."""
    a = alpha(path)
    mask = a > 0.5
    cols = np.nonzero(mask)[1]
    return float(mask.sum()), (cols.mean() + 0.5) * PX - ORTHO / 2


def expected_area(radius):
    return math.pi * (C * radius / PX) ** 2


def test_workbench_animation_follows_radius_and_location_keys(scene, addon, tmp_path):
    keyed_model()
    setup_render(scene, "BLENDER_WORKBENCH", tmp_path / "wb_")
    # As on a render farm: a saved file, opened fresh (the handlers are persistent).
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "shot.blend"))
    scene = bpy.context.scene
    model = bpy.data.objects["Model"]
    counts = []
    record = lambda s, *a: counts.append(len(model.data.vertices))  # noqa: E731
    bpy.app.handlers.render_post.append(record)
    try:
        scene.frame_set(1)
        viewport_count = len(model.data.vertices)
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.render_post.remove(record)
    areas, xs = zip(*(silhouette(tmp_path / f"wb_{f:04d}.png") for f in (1, 2, 3)))
    for f in range(3):
        assert areas[f] == pytest.approx(expected_area(RADII[f]), rel=0.08), f
        assert xs[f] == pytest.approx(XS[f], abs=0.6 * PX), f
    assert areas[0] < areas[1] < areas[2]
    # Frames were meshed with the render voxel size (0.06), finer than the viewport's (0.15).
    assert len(counts) == 3 and min(counts) > 3 * viewport_count
    # After the render the viewport mesh is back.
    assert len(model.data.vertices) == viewport_count
    assert scene.render.use_lock_interface


def test_cycles_frame_reflects_its_mesh(scene, addon, tmp_path):
    keyed_model()
    setup_render(scene, "CYCLES", tmp_path / "cy.png")
    scene.frame_set(2)
    bpy.ops.render.render(write_still=True)
    area, x = silhouette(tmp_path / "cy.png")
    assert area == pytest.approx(expected_area(RADII[1]), rel=0.1)
    assert x == pytest.approx(XS[1], abs=PX)


def test_live_frames_carry_velocity_along_the_motion(scene, addon):
    model, _ = keyed_model()
    model.implicit_cache.velocity_use = "ALWAYS"  # the user asks for it while scrubbing
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_set(1)
    scene.frame_set(2)
    attr = model.data.attributes.get("velocity")
    assert attr is not None and attr.data_type == "FLOAT_VECTOR" and attr.domain == "POINT"
    v = np.zeros(len(model.data.vertices) * 3, dtype=np.float32)
    attr.data.foreach_get("vector", v)
    v = v.reshape(-1, 3)
    p = verts(model)
    n = (p - [XS[1], 0, 0]) / np.linalg.norm(p - [XS[1], 0, 0], axis=1, keepdims=True)
    # Backward difference frame 1 -> 2: the center moved +0.5 and the surface radius grew
    # 0.5 C; the normal speed is the distance to the frame-1 sphere along the normal, per
    # second at 24 fps.
    vn = np.sum(v * n, axis=1)
    b = np.sum(p * n, axis=1)
    s = -b + np.sqrt(b * b - (np.sum(p * p, axis=1) - (C * RADII[0]) ** 2))
    np.testing.assert_allclose(vn, -24 * s, atol=24 * 0.03)
    # Tangential part: the rigid motion of the source, +x.
    vt = v - vn[:, None] * n
    tx = np.array([1.0, 0, 0]) - n[:, 0:1] * n
    np.testing.assert_allclose(vt, 24 * 0.5 * tx, atol=1.5)


def test_bake_playback_equals_remeshing_and_clear(scene, addon, tmp_path):
    """The .npz format, played back by the add-on's frame handler (USD/Alembic: test_bake_playback)."""
    cache_of = addon.operators.runtime.cache.open_cache
    model, src = keyed_model()
    model.implicit_cache.format = "NPZ"
    blend = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    model = bpy.data.objects["Model"]
    bpy.context.view_layer.objects.active = model
    assert bpy.ops.implicit.bake(frame_start=1, frame_end=3) == {"FINISHED"}
    assert all(m.type != "MESH_SEQUENCE_CACHE" for m in model.modifiers)  # .npz: the add-on plays it
    cache_dir = tmp_path / "implicit_cache" / model.implicit_cache.cache_id
    assert model.implicit_cache.cache_id.startswith("Model_")
    assert sorted(os.listdir(cache_dir)) == [".implicit_cache", "frame_000001.npz", "frame_000002.npz",
                                             "frame_000003.npz", "index.json"]
    cache = cache_of(model)
    assert cache.frames == [1, 2, 3]
    for f in (1, 2, 3):
        state(addon).forget_frames()
        scene.frame_set(f)
        assert state(addon).last_frame(model)["sig"]  # the handler ran
        played = verts(model)
        baked = cache.load(f)
        np.testing.assert_array_equal(played.astype(np.float32), baked.vertices.astype(np.float32))
        # ... and the baked frame is the render-resolution mesh of that frame.
        depsgraph = bpy.context.evaluated_depsgraph_get()
        fresh, _, _ = addon.operators.runtime.update.mesh_model(model, depsgraph, render=True)
        np.testing.assert_array_equal(baked.vertices, fresh.vertices.astype(np.float32))
        np.testing.assert_array_equal(baked.faces, fresh.faces)
        # Velocity from the bake (differences at frame +- 0.005): per second, along +x on the
        # leading side; at frames 1 and 3 the F-curves are at rest (constant outside the keys).
        vel = baked.vertex_attributes["velocity"]
        lead = baked.vertices[:, 0] > XS[f - 1] + 0.9 * C * RADII[f - 1]
        assert lead.any()
        if f in (1, 3):
            assert np.abs(vel).max() < 1e-3
        else:
            assert np.all(vel[lead, 0] > 1.0)
    # A change the bake did not see makes the cache stale: the handler re-meshes instead.
    state(addon).forget_frames()
    src.implicit.source.weight = 1.5
    assert frames(addon).update_for_frame(model, scene, bpy.context.evaluated_depsgraph_get()) == "mesh"
    assert bpy.ops.implicit.clear_cache() == {"FINISHED"}
    assert not cache_dir.exists() and cache_of(model) is None


def test_bake_needs_a_saved_file_and_metamorphosis_demo_morphs(scene, addon):
    model = demos(addon).build_metamorphosis_demo(bpy.context, 1, 5)
    bpy.context.view_layer.objects.active = model
    assert not bpy.ops.implicit.bake.poll()  # unsaved file: nowhere to put the cache
    model.implicit.model.voxel_size = 0.15
    scene.frame_set(1)
    first = verts(model)
    scene.frame_set(5)
    last = verts(model)
    assert len(first) and len(last)
    # Frame 1 is the seed ball (Wyvill R = 2: surface radius 2 C, as tall as wide);
    # frame 5 is the flat ring of petals (R = 0.9 at distance 1.3: wider, much lower).
    assert np.abs(first[:, 2]).max() == pytest.approx(2 * C, abs=0.1)
    assert np.linalg.norm(first[:, :2], axis=1).max() == pytest.approx(2 * C, abs=0.1)
    assert np.abs(last[:, 2]).max() == pytest.approx(0.9 * C, abs=0.1)
    assert np.linalg.norm(last[:, :2], axis=1).max() == pytest.approx(1.3 + 0.9 * C, abs=0.15)


def test_metamorphosis_demo_renders_the_morph(scene, addon, tmp_path):
    model = demos(addon).build_metamorphosis_demo(bpy.context, 1, 5)
    model.implicit.model.render_voxel_size = 0.1
    setup_render(scene, "BLENDER_WORKBENCH", tmp_path / "mm_")
    scene.frame_start, scene.frame_end, scene.frame_step = 1, 5, 4
    bpy.ops.render.render(animation=True)
    first, last = alpha(tmp_path / "mm_0001.png"), alpha(tmp_path / "mm_0005.png")
    c = SIZE // 2
    # Seed ball: solid in the middle. Ring of petals: a hole in the middle, petals at 1.3.
    assert first[c - 1:c + 1, c - 1:c + 1].min() > 0.5
    assert last[c - 1:c + 1, c - 1:c + 1].max() < 0.5
    petal = int(round(c + 1.3 / PX))
    assert last[c, petal - 1] > 0.5 and first[c, petal - 1] < 0.5


def moments(a):
    """Alpha-weighted variances (x, y) of an image, in pixels^2."""
    h, w = a.shape
    y, x = np.mgrid[0:h, 0:w]
    m = a.sum()
    cx, cy = (a * x).sum() / m, (a * y).sum() / m
    return (a * (x - cx) ** 2).sum() / m, (a * (y - cy) ** 2).sum() / m


def test_cycles_motion_blur_uses_the_baked_velocity(scene, addon, tmp_path):
    model, _ = keyed_model()
    setup_render(scene, "CYCLES", tmp_path / "sharp.png")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "blur.blend"))
    scene = bpy.context.scene
    bpy.context.view_layer.objects.active = bpy.data.objects["Model"]
    assert bpy.ops.implicit.bake(frame_start=2, frame_end=2) == {"FINISHED"}
    scene.frame_set(2)
    bpy.ops.render.render(write_still=True)
    scene.render.use_motion_blur = True
    scene.render.motion_blur_shutter = 2.0  # +-1 frame: +-0.5 units along x
    scene.render.filepath = str(tmp_path / "blur.png")
    bpy.ops.render.render(write_still=True)
    sx, sy = moments(alpha(tmp_path / "sharp.png"))
    bx, by = moments(alpha(tmp_path / "blur.png"))
    assert sx / sy == pytest.approx(1.0, abs=0.05)
    # Blurred along the motion (x) by a 1-unit box, about (1 / PX)^2 / 12 px^2 of variance
    # on top of what the growth (radial velocity) adds to both axes.
    assert bx / by > 1.1 and by > sy
    assert bx - sx > (by - sy) + 0.5 * (1.0 / PX) ** 2 / 12


def cache_files(d):
    return sorted(p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file())


@pytest.mark.parametrize("fmt, count", [("USD", 7), ("NPZ", 5)])
def test_baking_a_range_in_chunks_gives_the_same_files(scene, addon, tmp_path, fmt, count):
    model, _ = keyed_model()
    model.implicit_cache.format = fmt
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "chunks.blend"))
    model = bpy.data.objects["Model"]
    bpy.context.view_layer.objects.active = model
    assert bpy.ops.implicit.bake(frame_start=1, frame_end=3) == {"FINISHED"}
    model.implicit_cache.directory = "//chunked/"
    # Like two farm workers: frames 2-3 first, then frame 1, into one cache.
    assert bpy.ops.implicit.bake(frame_start=2, frame_end=3) == {"FINISHED"}
    assert bpy.ops.implicit.bake(frame_start=1, frame_end=1) == {"FINISHED"}
    cid = model.implicit_cache.cache_id
    whole, chunked = tmp_path / "implicit_cache" / cid, tmp_path / "chunked" / cid
    names = cache_files(whole)
    assert names == cache_files(chunked) and len(names) == count
    for n in names:
        assert (whole / n).read_bytes() == (chunked / n).read_bytes(), n


FARM_WORKER = """
import os, sys, importlib, tempfile
import bpy
tmp = tempfile.mkdtemp()
os.symlink({root!r}, os.path.join(tmp, "implicit_modeling"))
sys.path.insert(0, tmp)
importlib.import_module("implicit_modeling").register()   # the installed extension
bpy.ops.wm.open_mainfile(filepath={blend!r})
bpy.context.view_layer.objects.active = bpy.data.objects["Model"]
assert bpy.ops.implicit.bake(frame_start={a}, frame_end={b}, play=False) == {{"FINISHED"}}
"""


def test_farm_workers_baking_halves_match_one_bake(scene, addon, tmp_path):
    import subprocess
    import sys

    keyed_model()
    model = bpy.data.objects["Model"]
    assert model.implicit_cache.cache_id == ""  # saved before any bake: each worker finds the same folder
    blend = tmp_path / "farm.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    model = bpy.data.objects["Model"]
    bpy.context.view_layer.objects.active = model
    assert bpy.ops.implicit.bake(frame_start=1, frame_end=3) == {"FINISHED"}
    whole = tmp_path / "implicit_cache" / model.implicit_cache.cache_id
    reference = {n: (whole / n).read_bytes() for n in cache_files(whole)}
    assert bpy.ops.implicit.clear_cache() == {"FINISHED"} and not whole.exists()
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    scripts = [FARM_WORKER.format(root=root, blend=str(blend), a=a, b=b) for a, b in ((2, 3), (1, 1))]
    procs = [subprocess.Popen([sys.executable, "-c", s], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for s in scripts]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err[-2000:]
    assert cache_files(whole) == sorted(reference)
    for n, data in reference.items():
        assert (whole / n).read_bytes() == data, n
    # The farm's last step checks every frame and makes the model play the cache.
    with pytest.raises(RuntimeError, match=r"Model: 1 of 4 frames bad or missing \(first missing: 4\)"):
        bpy.ops.implicit.play_bake(frame_start=1, frame_end=4)  # frame 4 was never baked
    assert bpy.ops.implicit.play_bake(frame_start=1, frame_end=3) == {"FINISHED"}
    assert model.modifiers[0].type == "MESH_SEQUENCE_CACHE"


def test_exported_animated_scene_bakes_without_blender(scene, addon, tmp_path):
    from implicit_addon.animation.bake import BakeSettings, mesh_frame
    from implicit_addon.scene.readers import read_scene

    model, _ = keyed_model()
    bpy.context.view_layer.objects.active = model
    path = tmp_path / "shot.json"
    assert bpy.ops.implicit.export_animation(filepath=str(path), frame_start=1, frame_end=3) == {"FINISHED"}
    s = read_scene(path)
    tracks = {t["path"] for t in s.animation["tracks"]}
    assert any(p.endswith(".radius") for p in tracks) and any("transform" in p for p in tracks)
    import json

    d = json.loads(path.read_text())
    for f in (1, 2, 3):
        scene.frame_set(f)
        mine = mesh_frame(d, f, BakeSettings(voxel_size=0.06, velocity="none"))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        theirs, _, _ = addon.operators.runtime.update.mesh_model(model, depsgraph, render=True)
        # The same mesh (tracks reproduce each frame's values to rounding).
        # Vertex order follows the polygonizer's block traversal, and the
        # track values differ from Blender's by rounding: compare the vertex
        # sets (every sampled vertex has a twin within 1e-4, both ways).
        assert len(mine.vertices) == len(theirs.vertices)
        a, b = np.asarray(mine.vertices, float), np.asarray(theirs.vertices, float)
        rng = np.random.default_rng(f)
        for x, y in ((a, b), (b, a)):
            sample = x[rng.choice(len(x), min(400, len(x)), replace=False)]
            gap = np.sqrt(((sample[:, None, :] - y[None, :, :]) ** 2).sum(-1)).min(1)
            assert gap.max() < 1e-4, gap.max()


def test_bake_survives_sources_switched_off_by_keys(scene, addon, tmp_path):
    model = new_model(voxel=0.15, name="Model")
    model.implicit.model.render_voxel_size = 0.1
    src = add_empty(model, "Only", radius=2.0)
    for f, on in ((1, True), (2, False), (3, True)):
        src.implicit.source.enabled = on
        src.keyframe_insert("implicit.source.enabled", frame=f)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "onoff.blend"))
    bpy.context.view_layer.objects.active = bpy.data.objects["Model"]
    assert bpy.ops.implicit.bake(frame_start=1, frame_end=3) == {"FINISHED"}
    cache = addon.operators.runtime.cache.open_cache(bpy.data.objects["Model"])
    counts = [len(cache.load(f).vertices) for f in (1, 2, 3)]
    assert counts[1] == 0 and counts[0] == counts[2] > 100


# --------------------------------------------------------------------------
# Every kind of parameter animates in a render (values read through the
# render depsgraph): weight, curve point positions and radii, warp amount,
# armature pose.


def extent(path):
    """(max |x|, max |y|) of the alpha mask in world units (pixel edges, not centers)."""
    mask = alpha(path) > 0.5
    rows, cols = np.nonzero(mask)
    half = SIZE / 2
    return (max(cols.max() + 1 - half, half - cols.min()) * PX,
            max(rows.max() + 1 - half, half - rows.min()) * PX)


def _keyed_weight(model):
    src = add_empty(model, "Blob", radius=1.5, kernel="WYVILL")
    for f, w in ((1, 1.0), (2, 2.0)):
        src.implicit.source.weight = w
        src.keyframe_insert("implicit.source.weight", frame=f)


def _keyed_curve(model):
    cu = bpy.data.curves.new("Ring", "CURVE")
    cu.dimensions = "3D"
    sp = cu.splines.new("POLY")
    sp.points.add(23)
    sp.use_cyclic_u = True
    obj = bpy.data.objects.new("Ring", cu)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = model
    obj.implicit.role = "SOURCE"
    obj.implicit.source.radius = 0.2
    for f, (ring, pr) in ((1, (1.5, 1.0)), (2, (1.0, 2.0))):  # the ring shrinks, the tube doubles
        for i, p in enumerate(sp.points):
            a = 2 * math.pi * i / 24
            p.co = (ring * math.cos(a), ring * math.sin(a), 0.0, 1.0)
            p.radius = pr
            p.keyframe_insert("co", frame=f)
            p.keyframe_insert("radius", frame=f)


def _keyed_taper(model):
    warp = add_empty(model, "Warp", role="WARP")
    warp.implicit.warp.warp, warp.implicit.warp.axis = "TAPER", "Z"
    box = add_empty(model, "Box", radius=1.0)
    box.scale = (0.3, 0.3, 1.0)
    box.implicit.source.shape = "BOX"
    box.implicit.source.rounding = 0.05
    box.parent = warp
    for f, amount in ((1, 0.0), (2, 0.5)):
        warp.implicit.warp.amount = amount
        warp.keyframe_insert("implicit.warp.amount", frame=f)


def _keyed_pose(model):
    bpy.context.view_layer.objects.active = model
    bpy.ops.implicit.add_source(kind="ARMATURE")
    arm = bpy.context.active_object
    bone = arm.pose.bones["Lower"]
    bone.rotation_mode = "XYZ"
    for f, angle in ((1, 0.0), (2, math.pi / 2)):
        bone.rotation_euler = (angle, 0.0, 0.0)
        bone.keyframe_insert("rotation_euler", frame=f)


def _keyed_kernel_exponent(model):
    model.implicit.model.threshold = 0.25
    src = add_empty(model, "Blob", radius=0.8, kernel="INVERSE_POWER")
    for f, k in ((1, 2.0), (2, 4.0)):
        src.implicit.source.exponent = k
        src.keyframe_insert("implicit.source.exponent", frame=f)


def _keyed_ricci_exponent(model):
    model.implicit.group.blend = "RICCI"
    add_empty(model, "A", radius=1.5)
    add_empty(model, "B", radius=1.5)  # coincident: (2 f^n)^(1/n) = 2^(1/n) f
    for f, n in ((1, 1.0), (2, 2.0)):
        model.implicit.group.ricci_exponent = n
        model.keyframe_insert("implicit.group.ricci_exponent", frame=f)


WYVILL = KERNELS["wyvill"]()
CASES = {
    # name: (builder, expected (max |x|, max |y|) at frames 1 and 2, or None)
    "weight": (_keyed_weight, [(1.5 * WYVILL.inverse(0.5),) * 2, (1.5 * WYVILL.inverse(0.25),) * 2]),
    # polyline vertex at angle 0 lies on +x: x_max = ring radius + tube radius exactly
    "curve_points": (_keyed_curve, [(1.5 + 0.2 * C, None), (1.0 + 0.4 * C, None)]),
    # taper s(z) = 1 + 0.5 z: the top (z = 1) section is 1.5 times as wide
    "warp_amount": (_keyed_taper, [(0.3, 0.3), (0.45, 0.45)]),
    # Lower bone (length 0.8, tail radius 0.15) swings from +z (seen end-on: the upper
    # bone's head, radius 0.35, is the widest) to lying along y: max |y| = 0.8 + 0.15 C.
    # 1 / (1 + s^k) = T = 1/4 at s = 3^(1/k)
    "kernel_parameter": (_keyed_kernel_exponent, [(0.8 * 3 ** 0.5,) * 2, (0.8 * 3 ** 0.25,) * 2]),
    # Ricci union of two coincident balls: surface where f = T / 2^(1/n)
    "blend_parameter": (_keyed_ricci_exponent, [(1.5 * WYVILL.inverse(0.25),) * 2,
                                                (1.5 * WYVILL.inverse(0.5 / 2 ** 0.5),) * 2]),
    "armature_pose": (_keyed_pose, [(0.35 * C, 0.35 * C), (0.35 * C, 0.8 + 0.15 * C)]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_render_follows_every_kind_of_keyed_parameter(case, scene, addon, tmp_path):
    build, expect = CASES[case]
    model = new_model(voxel=0.15, name="Model")
    model.implicit.model.render_voxel_size = 0.04
    build(model)
    setup_render(scene, "BLENDER_WORKBENCH", tmp_path / "k_")
    scene.frame_start, scene.frame_end = 1, 2
    # A saved file opened fresh, as on a farm: only the render depsgraph is animated.
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "keys.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "keys.blend"))
    bpy.ops.render.render(animation=True)
    got = [extent(tmp_path / f"k_{f:04d}.png") for f in (1, 2)]
    for f in range(2):
        for g, e in zip(got[f], expect[f]):
            if e is not None:  # a pixel of quantization plus the mesh's error
                assert g == pytest.approx(e, abs=PX + 0.03), (case, f, got)


# --------------------------------------------------------------------------
# The frame handler treats models like the live updater does.


def test_frame_change_keeps_a_linked_duplicates_shared_surface(scene, addon):
    """Alt+D on a keyed model: the twin (no sources, same mesh) is an instance;
    frame changes must not write its empty "no sources" mesh over the surface."""
    model, _ = keyed_model()
    twin = bpy.data.objects.new("Twin", model.data)
    scene.collection.objects.link(twin)
    twin.implicit.role = "MODEL"
    twin.location.y = 6.0
    for f in (1, 2, 3):
        scene.frame_set(f)
        assert len(model.data.vertices) > 100, f
        assert abs(verts(model).mean(axis=0)[0] - XS[f - 1]) < 0.02, f
        assert twin.implicit.model.last_error == "", twin.implicit.model.last_error
    n = len(model.data.vertices)
    dg = bpy.context.evaluated_depsgraph_get()
    assert frames(addon).update_for_frame(twin, scene, dg) == "skip"
    assert len(model.data.vertices) == n


def test_frame_change_error_names_the_object_and_keeps_the_mesh(scene, addon):
    model, src = keyed_model()
    scene.frame_set(1)
    before = verts(model).copy()
    src.animation_data_clear()  # a plain edit: the frame handler meets the bad value
    src.implicit.source.radius = math.nan
    model.implicit.model.last_error = ""
    state(addon).forget_frames()
    dg = bpy.context.evaluated_depsgraph_get()
    assert frames(addon).update_for_frame(model, scene, dg) == "error"
    err = model.implicit.model.last_error
    assert err.startswith("Blob: root.children[0].radius: "), err
    assert np.array_equal(verts(model), before)


def test_frame_change_refuses_shape_keys_like_the_live_update(scene, addon):
    model, _ = keyed_model()
    scene.frame_set(1)
    model.shape_key_add(name="Basis")
    model.implicit.model.last_error = ""
    dg = bpy.context.evaluated_depsgraph_get()
    state(addon).forget_frames()
    assert frames(addon).update_for_frame(model, scene, dg) == "error"
    err = model.implicit.model.last_error
    assert "shape keys" in err and err.startswith("Model: "), err
    scene.frame_set(2)  # still refused on playback, never silently frozen
    assert "shape keys" in model.implicit.model.last_error
    model.shape_key_clear()
    scene.frame_set(3)
    dg = bpy.context.evaluated_depsgraph_get()
    co = np.array([v.co[:] for v in model.evaluated_get(dg).data.vertices])
    assert model.implicit.model.last_error == "" and abs(co.mean(axis=0)[0] - XS[2]) < 0.02


def test_bake_error_names_the_object_and_the_frame(scene, addon, tmp_path):
    model, src = keyed_model()
    src.implicit.source.radius = math.nan
    src.keyframe_insert("implicit.source.radius", frame=2)  # a broken key in the middle
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "bad.blend"))
    model = bpy.data.objects["Model"]
    with pytest.raises(addon.implicit_addon.errors.ModelError) as e:
        addon.operators.ops.bake.bake_model(bpy.context, model, 1, 3)
    msg = addon.operators.runtime.update.error_message(e.value)
    assert msg.startswith("Blob: root.children[0].radius: must be finite"), msg
    assert msg.endswith("(at frame 2)"), msg
