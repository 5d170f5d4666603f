"""Bakes played by Blender itself (issue 16 items 1, 2, 5; issue 12 items 13, 15).

USD and Alembic bakes play through a Mesh Sequence Cache modifier, so a
.blend saved after baking shows every frame's own mesh in a Blender where
the add-on is not installed (checked in a separate bpy process that never
imports it, after moving the project folder), and Blender's own importers
read the caches back frame by frame. A damaged frame is meshed live, not
shown as the previous frame; clearing the bake restores live meshing.
"""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bl_helpers import add_empty, new_model  # noqa: E402

FRAMES = (1, 2, 3)

#: A bpy process WITHOUT the add-on: evaluates the saved model, then Blender's importer, per frame.
READER = r"""
import json, sys
import numpy as np
import bpy
blend, fmt, top, frames = sys.argv[1], sys.argv[2], sys.argv[3], [int(f) for f in sys.argv[4].split(",")]
bpy.ops.wm.open_mainfile(filepath=blend)
assert not hasattr(bpy.types.Object, "implicit"), "the add-on must not be loaded here"
scene = bpy.context.scene

def sample(ob):
    out = {}
    for f in frames:
        scene.frame_set(f)
        me = ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        co = np.zeros(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        out[f] = {"v": len(me.vertices), "f": len(me.polygons),
                  "lo": co.min(0).tolist() if len(co) else None,
                  "hi": co.max(0).tolist() if len(co) else None,
                  "attrs": sorted(a.name for a in me.attributes if not a.name.startswith("."))}
    return out

result = {"saved": sample(bpy.data.objects["Model"])}
if len(sys.argv) > 5:  # render the frames (Workbench, orthographic, from above): silhouette areas
    out = sys.argv[5]
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 96
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = out + "/r_"
    scene.frame_start, scene.frame_end = frames[0], frames[-1]
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 12.0
    cam.location = (0.0, 0.0, 20.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    bpy.ops.render.render(animation=True)
    areas = {}
    for f in frames:
        im = bpy.data.images.load(f"{out}/r_{f:04d}.png")
        a = np.array(im.pixels[:], dtype=np.float32).reshape(96, 96, 4)[..., 3]
        areas[f] = float(a.sum()) * (12.0 / 96) ** 2
    result["areas"] = areas
before = set(bpy.data.objects)
if fmt == "USD":
    bpy.ops.wm.usd_import(filepath=top, set_frame_range=False)
else:
    bpy.ops.wm.alembic_import(filepath=top, is_sequence=True, set_frame_range=False)
new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
assert len(new) == 1, [o.name for o in new]
result["imported"] = sample(new[0])
print("RESULT" + json.dumps(result))
"""


def changing_model():
    """One Wyvill blob growing and sliding: 3 frames of different topology (render voxel 0.12)."""
    model = new_model(voxel=0.2, name="Model")
    model.implicit.model.render_voxel_size = 0.12
    src = add_empty(model, "Blob", radius=2.0, kernel="WYVILL")
    for f, (r, x) in zip(FRAMES, ((2.0, 0.0), (2.5, 0.5), (3.0, 1.0))):
        src.implicit.source.radius = r
        src.location = (x, 0.0, 0.0)
        src.keyframe_insert("implicit.source.radius", frame=f)
        src.keyframe_insert("location", frame=f)
    src.implicit.source.color[:3] = (1.0, 0.2, 0.1)
    return model, src


def live_meshes(addon, model):
    scene = bpy.context.scene
    out = {}
    for f in FRAMES:
        scene.frame_set(f)
        m, _, _ = addon.operators.runtime.update.mesh_model(model, bpy.context.evaluated_depsgraph_get(),
                                                           render=True)
        v = np.asarray(m.vertices, np.float32)
        out[f] = {"v": len(v), "f": len(m.faces), "lo": v.min(0), "hi": v.max(0)}
    return out


def evaluated(model):
    me = model.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    co = np.zeros(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3), me


def bake_shot(addon, tmp_path, fmt):
    model, src = changing_model()
    model.implicit_cache.format = fmt
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    model = bpy.data.objects["Model"]
    bpy.context.view_layer.objects.active = model
    live = live_meshes(addon, model)
    assert len({live[f]["v"] for f in FRAMES}) == 3  # the topology changes every frame
    assert bpy.ops.implicit.bake(frame_start=1, frame_end=3) == {"FINISHED"}
    return model, src, live


@pytest.mark.parametrize("fmt", ["USD", "ALEMBIC"])
def test_the_saved_blend_plays_every_frame_without_the_add_on(scene, addon, tmp_path, fmt):
    (tmp_path / "project").mkdir()
    model, _, live = bake_shot(addon, tmp_path / "project", fmt)
    md = model.modifiers[0]
    assert md.type == "MESH_SEQUENCE_CACHE" and md.cache_file.filepath.startswith("//implicit_cache/")
    for f in FRAMES:  # with the add-on: the modifier plays each frame's own mesh
        bpy.context.scene.frame_set(f)
        co, me = evaluated(model)
        assert md.show_viewport and len(co) == live[f]["v"] and len(me.polygons) == live[f]["f"]
        np.testing.assert_allclose(co.min(0), live[f]["lo"], atol=1e-5)
        np.testing.assert_allclose(co.max(0), live[f]["hi"], atol=1e-5)
    bpy.ops.wm.save_mainfile()
    # Somewhere else, in a Blender without the add-on (a farm node, a colleague).
    moved = tmp_path / "elsewhere"
    shutil.copytree(tmp_path / "project", moved)
    cache = addon.operators.runtime.cache.open_cache(model)
    top = moved / cache.top.relative_to(tmp_path / "project")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    args = [str(moved / "shot.blend"), fmt, str(top), "1,2,3"] + ([str(tmp_path)] if fmt == "USD" else [])
    run = subprocess.run([sys.executable, "-c", READER, *args],
                         capture_output=True, text=True, timeout=240, env=env, cwd=str(moved))
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(run.stdout.split("RESULT", 1)[1])
    for how in ("saved", "imported"):
        for f in FRAMES:
            got = result[how][str(f)]
            assert (got["v"], got["f"]) == (live[f]["v"], live[f]["f"]), (how, f)
            np.testing.assert_allclose(got["lo"], live[f]["lo"], atol=1e-5)
            np.testing.assert_allclose(got["hi"], live[f]["hi"], atol=1e-5)
            assert "velocity" in got["attrs"], (how, got["attrs"])
            assert "Color" in got["attrs"] or "displayColor" in got["attrs"], (how, got["attrs"])
    if fmt == "USD":  # every engine attribute comes through USD (generic primvars included)
        assert {"element", "material_index", "Color"} <= set(result["saved"]["2"]["attrs"])
        # The render (no add-on, no frame handler) shows each frame's blob: a disc of the
        # mesh's radius seen from above, pi r^2 to within the pixels on its rim.
        for f in FRAMES:
            r = (live[f]["hi"][0] - live[f]["lo"][0]) / 2
            assert result["areas"][str(f)] == pytest.approx(np.pi * r * r, rel=0.05), f


@pytest.mark.parametrize("fmt", ["USD", "ALEMBIC", "NPZ"])
def test_a_damaged_frame_is_meshed_live_and_reported(scene, addon, tmp_path, fmt):
    model, _, live = bake_shot(addon, tmp_path, fmt)
    cache = addon.operators.runtime.cache.open_cache(model)
    p = cache.path(2)
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    state = addon.operators.runtime.state.STATE
    mesh_model = addon.operators.runtime.update.mesh_model
    for f in (1, 2, 3, 2):
        state.forget_frames()
        bpy.context.scene.frame_set(f)
        co, me = evaluated(model)
        # every frame shows its own mesh: the bad one meshed live (at the viewport's voxel
        # size), never the previous frame
        want = live[f]
        if f == 2:
            m, _, _ = mesh_model(model, bpy.context.evaluated_depsgraph_get(), render=False)
            want = {"v": len(m.vertices), "hi": np.asarray(m.vertices, np.float32).max(0)}
        assert len(co) == want["v"], f
        np.testing.assert_allclose(co.max(0), want["hi"], atol=1e-5)
        problem = model.implicit_cache.last_problem
        if f == 2:
            assert problem.startswith("frame 2:") and "does not match the cache index" in problem
        else:
            assert problem == ""
        if fmt != "NPZ":
            assert model.modifiers[0].show_render == (f != 2)


def test_clearing_the_bake_restores_live_meshing(scene, addon, tmp_path):
    model, src, live = bake_shot(addon, tmp_path, "USD")
    d = addon.operators.runtime.cache.cache_dir(model)
    bpy.context.scene.frame_set(2)
    assert bpy.ops.implicit.clear_cache() == {"FINISHED"}
    assert all(m.type != "MESH_SEQUENCE_CACHE" for m in model.modifiers)
    assert not list(bpy.data.cache_files) and not os.path.exists(d)
    co, _ = evaluated(model)
    assert len(co) > 0 and model.implicit.model.last_error == ""
    src.implicit.source.radius = 1.0  # live editing works again
    addon.operators.runtime.update.update_model(model)
    small, _ = evaluated(model)
    assert np.abs(small).max() < np.abs(co).max()


def test_models_with_look_alike_names_get_their_own_cache_folders(scene, addon, tmp_path):
    models = []
    for i, name in enumerate(("A.001", "A_001", "A 001")):
        m = new_model(voxel=0.3, name=name)
        m.implicit.model.render_voxel_size = 0.2
        add_empty(m, f"src{i}", radius=1.0 + 0.5 * i, kernel="WYVILL")
        m.implicit_cache.format = "NPZ"
        models.append(m)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "names.blend"))
    cache = addon.operators.runtime.cache
    for name in ("A.001", "A_001", "A 001"):
        bpy.context.view_layer.objects.active = bpy.data.objects[name]
        assert bpy.ops.implicit.bake(frame_start=1, frame_end=1) == {"FINISHED"}
    dirs = [cache.cache_dir(bpy.data.objects[n]) for n in ("A.001", "A_001", "A 001")]
    assert len(set(dirs)) == 3 and all(os.path.isdir(d) for d in dirs)
    sizes = [cache.open_cache(bpy.data.objects[n]).entry(1)["vertices"] for n in ("A.001", "A_001", "A 001")]
    assert sizes[0] < sizes[1] < sizes[2]  # each folder holds its own model's bake
    # A rename keeps the folder; a duplicate that copied the id gets its own at its first bake.
    a = bpy.data.objects["A.001"]
    a.name = "Renamed"
    assert cache.cache_dir(a) == dirs[0]
    dup = a.copy()
    bpy.context.scene.collection.objects.link(dup)
    assert dup.implicit_cache.cache_id == a.implicit_cache.cache_id
    assert cache.ensure_cache_id(dup) != dirs[0] and cache.cache_dir(a) == dirs[0]


def test_an_unwritable_cache_folder_is_one_message_and_the_previous_bake_stays(scene, addon, tmp_path):
    model, _, live = bake_shot(addon, tmp_path, "USD")
    d = addon.operators.runtime.cache.cache_dir(model)
    before = {p: open(p, "rb").read() for p in (os.path.join(r, n) for r, _, fs in os.walk(d) for n in fs)}
    if subprocess.run(["chattr", "+i", d], capture_output=True).returncode:
        pytest.fail("chattr +i is needed to make a folder read-only for root")
    try:
        with pytest.raises(RuntimeError) as e:
            bpy.ops.implicit.bake(frame_start=1, frame_end=3)
    finally:
        subprocess.run(["chattr", "-i", d], check=True)
    msg = str(e.value)
    assert msg.startswith("Error: Model:") and "cannot write" in msg and msg.count("\n") <= 1, msg
    after = {p: open(p, "rb").read() for p in (os.path.join(r, n) for r, _, fs in os.walk(d) for n in fs)}
    assert after == before and model.modifiers[0].type == "MESH_SEQUENCE_CACHE"
    # A folder that cannot even be made.
    model.implicit_cache.directory = "/sys/implicit_cache_test/"
    with pytest.raises(RuntimeError, match="cannot write"):
        bpy.ops.implicit.bake(frame_start=1, frame_end=1)
    assert not os.path.exists("/sys/implicit_cache_test")
    # No frames: refused before anything.
    model.implicit_cache.directory = "//implicit_cache/"
    with pytest.raises(RuntimeError, match="End frame 1 is before start frame 3"):
        bpy.ops.implicit.bake(frame_start=3, frame_end=1)
    assert {p: open(p, "rb").read() for p in before} == before


class Recorder:
    """A layout that records labels, properties and operators (no window needed)."""

    def __init__(self):
        object.__setattr__(self, "calls", [])

    def __setattr__(self, name, value):
        pass  # use_property_split, alert...

    def row(self, **kw):
        return self

    column = row

    def prop(self, data, prop, **kw):
        assert prop in data.bl_rna.properties, prop
        self.calls.append(("prop", prop))

    def operator(self, idname, **kw):
        mod, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, mod), name), idname
        self.calls.append(("operator", idname))

    def label(self, text="", **kw):
        self.calls.append(("label", text))


def panel_text(addon):
    layout = Recorder()
    addon.operators.ui.panels.IMPLICIT_PT_animation.draw(type("P", (), {"layout": layout})(), bpy.context)
    return layout.calls


def test_the_bake_panel_says_how_the_cache_plays_and_what_failed(scene, addon, tmp_path):
    model, _, _ = bake_shot(addon, tmp_path, "USD")
    calls = panel_text(addon)
    labels = [c[1] for c in calls if c[0] == "label"]
    assert ("prop", "format") in calls and "Baked 3 frames (1-3), USD" in labels
    assert any("Mesh Sequence Cache" in t for t in labels)
    cache = addon.operators.runtime.cache.open_cache(model)
    cache.path(3).write_bytes(b"")
    bpy.context.scene.frame_set(3)
    labels = [c[1] for c in panel_text(addon) if c[0] == "label"]
    assert any(t.startswith("frame 3:") for t in labels) and "That frame was meshed live instead" in labels


def test_alembic_frames_carry_rest_position_and_colors_the_ways_the_exporter_keeps(scene, addon, tmp_path):
    """Blender 5.0's Alembic exporter drops generic attributes: rest_position travels as UV maps."""
    from implicit_modeling.implicit_addon.meshing.mesh import Mesh

    model = new_model(voxel=0.3, name="Model")
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    rest = v * 2.0 + [0.5, -1.0, 3.0]
    color = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1], [1, 1, 1, 1]], float)
    m = Mesh(vertices=v, faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]),
             vertex_attributes={"rest_position": rest, "color": color,
                                "velocity": np.tile([2.4, 0.0, 0.0], (4, 1))})
    path = tmp_path / "frame.0001.abc"
    addon.operators.ops.alembic_frame.export(bpy.context, model, m, 1, path)
    assert "IMPLICIT_bake_frame" not in bpy.data.objects  # the temporary object is gone
    bpy.ops.wm.alembic_import(filepath=str(path))
    me = bpy.data.objects["IMPLICIT_bake_frame"].data
    corners = np.zeros(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", corners)
    co = np.zeros(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    # the importer may reorder vertices: match them back by position
    order = [int(np.argmin(np.linalg.norm(v - c, axis=1))) for c in co]
    xy = np.zeros(len(me.loops) * 2, np.float32)
    me.uv_layers["rest_xy"].data.foreach_get("uv", xy)
    z = np.zeros(len(me.loops) * 2, np.float32)
    me.uv_layers["rest_z"].data.foreach_get("uv", z)
    got = np.column_stack([xy.reshape(-1, 2), z.reshape(-1, 2)[:, 0]])
    np.testing.assert_allclose(got, rest[[order[c] for c in corners]], atol=1e-6)
    col = me.color_attributes["Color"]
    assert col.domain == "CORNER"
    rgba = np.zeros(len(me.loops) * 4, np.float32)
    col.data.foreach_get("color", rgba)
    np.testing.assert_allclose(rgba.reshape(-1, 4), color[[order[c] for c in corners]], atol=1 / 255)
