"""The complete example of docs/blender-scripting.md runs and builds what it says."""

import json
import os
import re
import subprocess
import sys

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DOC = os.path.join(ROOT, "docs", "blender-scripting.md")


def example_script():
    text = open(DOC, encoding="utf-8").read()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "docs/blender-scripting.md has no python block"
    return blocks[0]


def test_the_documented_script_runs(addon, monkeypatch):
    from implicit_modeling.operators.convert import scene_from_blender as sfb
    from implicit_modeling.operators.runtime import update

    meshed = []  # every meshing of a model with sources (the empty model's first one costs nothing)
    real = update.mesh_model

    def counting(model, *args, **kwargs):
        if sfb.source_tree(model):
            meshed.append(model.name)
        return real(model, *args, **kwargs)

    bpy.ops.wm.read_homefile(use_empty=True)  # what earlier tests left is not the script's to mesh
    monkeypatch.setattr(update, "mesh_model", counting)
    namespace = {"__name__": "__main__"}
    exec(compile(example_script(), "docs/blender-scripting.md", "exec"), namespace)
    model = namespace["model"]
    s = model.implicit.model
    assert s.last_error == "" and s.last_vertices == len(model.data.vertices) > 1000
    # Manual until the end: the build meshes once (it used to re-mesh after every add, ~18 of its 23 s)
    assert meshed == [model.name] and s.resolution_mode == "RELATIVE" and s.last_level == "VIEWPORT"
    kinds = {(o.type, o.implicit.source.shape if o.type == "EMPTY" else "") for o in model.children_recursive
             if o.implicit.role == "SOURCE"}
    assert {("EMPTY", "POINT"), ("CURVE", ""), ("MESH", ""), ("ARMATURE", ""), ("EMPTY", "BOX"),
            ("EMPTY", "TORUS"), ("EMPTY", "SUPERQUADRIC"), ("EMPTY", "QUADRIC")} <= kinds
    assert s.update_mode == "LIVE"
    inner = {(o.implicit.role, o.implicit.group.blend if o.implicit.role == "GROUP" else o.implicit.warp.warp)
             for o in model.children_recursive if o.implicit.role in {"GROUP", "WARP"}}
    assert {("GROUP", "SMOOTH_UNION"), ("WARP", "TWIST")} <= inner  # blends and warps are set
    assert s.last_faces == len(model.data.polygons) and s.last_elements > 10 and s.last_seconds > 0
    # the keyframed radius is animated and live editing works after the script
    body = namespace["body"]
    assert body.animation_data is not None and body.animation_data.action is not None  # keys on the object
    n = len(model.data.vertices)
    namespace["ear_l"].location.x = -1.5
    bpy.context.view_layer.update()
    assert len(model.data.vertices) != n


def test_the_documented_multi_blob_source_runs(addon):
    text = open(DOC, encoding="utf-8").read()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    namespace = {"__name__": "__main__"}
    exec(compile(blocks[0], "docs/blender-scripting.md", "exec"), namespace)
    model = namespace["model"]
    n = len(model.data.vertices)
    exec(compile(blocks[1], "docs/blender-scripting.md (blobs)", "exec"), namespace)
    bpy.context.view_layer.update()  # the model is Live again: the three blobs join its surface
    blobs = namespace["blobs"]
    assert blobs.parent is model and len(blobs.data.vertices) == 3
    assert model.implicit.model.last_error == "" and len(model.data.vertices) != n


def test_the_documented_script_runs_as_the_page_says(tmp_path):
    """Saved as build.py in the checkout's root and run by a fresh ``python`` with bpy: the
    page's ``runpy`` line is all it takes to register the add-on."""
    script = os.path.join(ROOT, f".build_{os.getpid()}.py")
    report = tmp_path / "report.json"
    epilogue = (
        "\nimport json\n"
        f"json.dump({{'vertices': len(model.data.vertices), 'error': settings.last_error,"
        f" 'mode': settings.update_mode}}, open({str(report)!r}, 'w'))\n"
    )
    with open(script, "w", encoding="utf-8") as f:
        f.write(example_script() + epilogue)
    try:
        run = subprocess.run([sys.executable, os.path.basename(script)], cwd=ROOT, capture_output=True,
                             text=True, timeout=600)
    finally:
        os.remove(script)
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(report.read_text())
    assert out["error"] == "" and out["vertices"] > 1000 and out["mode"] == "LIVE"
