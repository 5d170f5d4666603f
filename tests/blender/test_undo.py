"""Every operator undoes and redoes, and models stay live afterwards.

Headless Blender has a window manager with one window but never pushes undo
steps for operators called from Python, and an operator call with
``undo=True`` crashes the background build. So each test pushes the steps
itself around the operator (``ed.undo_push``, exactly what Blender's
operator loop does after an operator with ``{'UNDO'}``) inside a window /
area override, then walks the memfile undo stack with ``ed.undo`` and
``ed.redo`` and checks the scene against snapshots taken before and after.
"""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


@pytest.fixture
def undo_context(scene):
    win = bpy.context.window_manager.windows[0]
    area = max(win.screen.areas, key=lambda a: a.type == "VIEW_3D")
    with bpy.context.temp_override(window=win, screen=win.screen, area=area):
        bpy.ops.ed.undo_push(message="start")
        yield


def snapshot():
    """Object names with their role, parent and (for models) vertex count."""
    out = {}
    for o in bpy.data.objects:
        n = len(o.data.vertices) if o.type == "MESH" else None
        out[o.name] = (o.implicit.role, o.parent.name if o.parent else None, n)
    return out


def model_named(name):
    return bpy.data.objects[name]


def check_undo_redo(run):
    """Run ``run()`` as one undo step; undo restores, redo re-applies."""
    before = snapshot()
    result = run()
    assert result == {"FINISHED"}
    bpy.ops.ed.undo_push(message="op")
    after = snapshot()
    assert after != before, "the operator changed nothing"
    bpy.ops.ed.undo()
    assert snapshot() == before
    bpy.ops.ed.redo()
    assert snapshot() == after
    return after


def _new_model():
    bpy.ops.implicit.add_model()
    model = bpy.context.active_object
    model.implicit.model.voxel_size = 0.1
    bpy.ops.implicit.update()
    bpy.ops.ed.undo_push(message="model")
    return model.name


def test_add_model_undoes_and_redoes(undo_context):
    after = check_undo_redo(lambda: bpy.ops.implicit.add_model())
    models = [k for k, v in after.items() if v[0] == "MODEL"]
    assert len(models) == 1 and after[models[0]][2] > 100  # redo brings the meshed model back


@pytest.mark.parametrize("kind", ["POINT", "ELLIPSOID", "CURVE", "RING", "MESH_EDGES", "ARMATURE"])
def test_add_source_undoes_and_redoes(undo_context, kind):
    name = _new_model()

    def run():
        bpy.context.view_layer.objects.active = model_named(name)
        return bpy.ops.implicit.add_source(kind=kind)

    after = check_undo_redo(run)
    assert sum(1 for v in after.values() if v[1] == name) == 2  # the default point and the new source


@pytest.mark.parametrize("op", ["add_group", "add_warp", "select_then_convert", "convert_keep"])
def test_tree_edits_undo_and_redo(undo_context, op):
    name = _new_model()
    bpy.context.view_layer.objects.active = model_named(name)

    def run():
        bpy.context.view_layer.objects.active = model_named(name)
        if op == "add_group":
            return bpy.ops.implicit.add_group(blend="SMOOTH_UNION")
        if op == "add_warp":
            return bpy.ops.implicit.add_warp(warp="TWIST")
        if op == "select_then_convert":
            return bpy.ops.implicit.convert_to_mesh(keep_model=False)
        return bpy.ops.implicit.convert_to_mesh(keep_model=True)

    check_undo_redo(run)


def test_import_scene_and_metaballs_undo(undo_context, tmp_path):
    name = _new_model()
    bpy.context.view_layer.objects.active = model_named(name)
    path = str(tmp_path / "s.json")
    assert bpy.ops.implicit.export_scene(filepath=path) == {"FINISHED"}
    check_undo_redo(lambda: bpy.ops.implicit.import_scene(filepath=path))

    mb = bpy.data.metaballs.new("Mball")
    obj = bpy.data.objects.new("Mball", mb)
    bpy.context.scene.collection.objects.link(obj)
    mb.resolution = 0.1
    e = mb.elements.new(type="BALL")
    e.co, e.radius = (0, 0, 0), 1.0
    bpy.context.view_layer.objects.active = obj
    bpy.ops.ed.undo_push(message="metaball")
    check_undo_redo(lambda: bpy.ops.implicit.import_metaballs())


def test_models_stay_live_after_undo(undo_context):
    name = _new_model()
    src = next(o for o in bpy.data.objects if o.parent and o.parent.name == name)
    src.location.x = 1.0
    bpy.context.view_layer.update()
    bpy.ops.ed.undo_push(message="move")
    bpy.ops.ed.undo()
    model = model_named(name)
    src = next(o for o in bpy.data.objects if o.parent is model)
    assert src.location.x == 0.0
    assert abs(float(np.mean([v.co.x for v in model.data.vertices]))) < 0.02  # mesh back at the origin
    # the restored file is live: editing a source re-meshes its model
    src.location.x = 2.0
    bpy.context.view_layer.update()
    assert np.mean([v.co.x for v in model.data.vertices]) == pytest.approx(2.0, abs=0.02)
