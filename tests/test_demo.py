"""The README's main job: scripts/demo.py renders frames, a GIF and a .blend.

Runs the demo small (3 frames, Workbench, coarse voxels) in a subprocess,
then opens the saved .blend in another one and checks what it holds (and
that it renders again on its own, as on a render farm): three
Implicit Models with meshes, keyframed morph factor / twist amount / arm
pose, and that the rendered metamorphosis really changes shape: at frame 1
it is a ball (the model's center is covered), at the middle frame a ring
(the center is the hole, so the ground shows through).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FRAMES = 3
SIZE = (160, 90)


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    cmd = [sys.executable, os.path.join(ROOT, "scripts", "demo.py"), "--out", str(out),
           "--frames", str(FRAMES), "--size", f"{SIZE[0]}x{SIZE[1]}", "--engine", "WORKBENCH",
           "--voxel", "0.08"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=str(out))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "the Implicit Modeling add-on" in result.stdout, "the demo fell back instead of using the add-on"
    return out


INSPECT = r"""
import json, sys
sys.path[:0] = [sys.argv[-2], sys.argv[-2] + "/scripts"]
import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector
import demo
demo.load_extension()
bpy.ops.wm.open_mainfile(filepath=sys.argv[-1])
scene = bpy.context.scene
models = {o.name: o for o in scene.objects if o.implicit.role == "MODEL"}
anim = {}
for o in bpy.data.objects:
    ad = o.animation_data
    if ad and ad.action:
        for fc in getattr(ad.action, "fcurves", []) or []:
            anim.setdefault(o.name, []).append(fc.data_path)
        for layer in getattr(ad.action, "layers", []) or []:
            for strip in layer.strips:
                for bag in strip.channelbags:
                    for fc in bag.fcurves:
                        anim.setdefault(o.name, []).append(fc.data_path)
def uv_of(name, local):
    uv = world_to_camera_view(scene, scene.camera, models[name].matrix_world @ Vector(local))
    return [uv.x, uv.y]
print("REPORT " + json.dumps({
    "models": {n: len(o.data.polygons) for n, o in models.items()},
    "blend": {n: o.implicit.group.blend for n, o in models.items()},
    "animated": anim,
    "morph_center_uv": uv_of("Metamorphosis", (0.0, 0.0, 1.1)),
    "twist_box_uv": [uv_of("Twist", (x, y, z))
                     for x in (-0.75, 0.75) for y in (-0.75, 0.75) for z in (0.1, 2.3)],
    "figure_torso_uv": uv_of("Figure", (0.0, 0.0, 1.25)),
    "frames": [scene.frame_start, scene.frame_end],
}))
"""


@pytest.fixture(scope="module")
def blend_report(demo_out):
    result = subprocess.run([sys.executable, "-c", INSPECT, ROOT, str(demo_out / "demo.blend")],
                            capture_output=True, text=True, timeout=300, cwd=str(demo_out))
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("REPORT ")]
    assert result.returncode == 0 and lines, result.stdout[-3000:] + result.stderr[-3000:]
    return json.loads(lines[-1][len("REPORT "):])


def test_frames_gif_and_blend_written(demo_out):
    frames = sorted((demo_out / "frames").glob("frame_*.png"))
    assert [f.name for f in frames] == [f"frame_{i:04d}.png" for i in range(1, FRAMES + 1)]
    for f in frames:
        assert Image.open(f).size == SIZE
    gif = Image.open(demo_out / "demo.gif")
    assert gif.n_frames == FRAMES and gif.size == SIZE
    assert (demo_out / "demo.blend").stat().st_size > 10000


def test_blend_holds_three_meshed_models(blend_report):
    assert set(blend_report["models"]) == {"Figure", "Metamorphosis", "Twist"}
    for name, faces in blend_report["models"].items():
        assert faces > 500, (name, faces)
    assert blend_report["blend"]["Metamorphosis"] == "MORPH"
    assert blend_report["frames"] == [1, FRAMES]


def test_parameters_are_keyframed(blend_report):
    anim = blend_report["animated"]
    assert "implicit.group.morph_factor" in anim["Metamorphosis"]
    assert "implicit.warp.amount" in anim["TwistWarp"]
    assert any("Forearm.R" in p and "rotation_euler" in p for p in anim["FigureRig"])


def _rgb_at(img, uv):
    """Mean color of the 3x3 pixels at normalized camera coordinates ``uv``."""
    a = np.asarray(img.convert("RGB")).astype(int)
    h, w = a.shape[:2]
    x, y = int(round(uv[0] * w)), int(round((1.0 - uv[1]) * h))
    return a[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2].reshape(-1, 3).mean(axis=0)


def _morph_colored(img, uv):
    """Is the pixel at ``uv`` the metamorphosis' (blue) material?"""
    r, g, b = _rgb_at(img, uv)
    return b > r + 40


def _purple_share(img, corners_uv):
    """Share of the twist part's screen box (its projected corners) in its purple material."""
    a = np.asarray(img.convert("RGB")).astype(int)
    h, w = a.shape[:2]
    uv = np.asarray(corners_uv)
    x0, x1 = int(uv[:, 0].min() * w), int(np.ceil(uv[:, 0].max() * w))
    y0, y1 = int((1.0 - uv[:, 1].max()) * h), int(np.ceil((1.0 - uv[:, 1].min()) * h))
    r, g, b = np.moveaxis(a[max(y0, 0):y1, max(x0, 0):x1], -1, 0)
    return float(np.mean((b > g + 25) & (r > g + 8)))


def test_every_part_is_rendered_in_every_frame(demo_out, blend_report):
    """The figure (orange) and the twisted rope (purple) are in every rendered frame."""
    for i in range(1, FRAMES + 1):
        img = Image.open(demo_out / "frames" / f"frame_{i:04d}.png")
        r, g, b = _rgb_at(img, blend_report["figure_torso_uv"])
        assert r > b + 40, f"frame {i}: no figure at its torso ({r:.0f}, {g:.0f}, {b:.0f})"
        share = _purple_share(img, blend_report["twist_box_uv"])
        assert share > 0.15, f"frame {i}: no twisted rope ({share:.2f} of its box)"


def test_metamorphosis_goes_from_ball_to_ring(demo_out, blend_report):
    uv = blend_report["morph_center_uv"]
    first = Image.open(demo_out / "frames" / "frame_0001.png")
    middle = Image.open(demo_out / "frames" / f"frame_{1 + FRAMES // 2:04d}.png")
    assert _morph_colored(first, uv), "frame 1: the ball should cover the morph's center"
    assert not _morph_colored(middle, uv), "middle frame: the ring's hole should show the background"


RERENDER = r"""
import sys
sys.path[:0] = [sys.argv[-3], sys.argv[-3] + "/scripts"]
import bpy
import demo
demo.load_extension()
bpy.ops.wm.open_mainfile(filepath=sys.argv[-2])
scene = bpy.context.scene
scene.render.filepath = sys.argv[-1] + "/re_"
bpy.ops.render.render(animation=True)
"""


def test_saved_blend_rerenders_on_its_own(demo_out, blend_report, tmp_path):
    """A render-farm worker with the extension: open demo.blend, render the animation, same morph."""
    result = subprocess.run([sys.executable, "-c", RERENDER, ROOT, str(demo_out / "demo.blend"),
                             str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=str(tmp_path))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    uv = blend_report["morph_center_uv"]
    first = Image.open(tmp_path / "re_0001.png")
    middle = Image.open(tmp_path / f"re_{1 + FRAMES // 2:04d}.png")
    assert _morph_colored(first, uv) and not _morph_colored(middle, uv)
    share = _purple_share(middle, blend_report["twist_box_uv"])
    assert share > 0.15, f"the twisted rope is missing from the re-render ({share:.2f} of its box)"
