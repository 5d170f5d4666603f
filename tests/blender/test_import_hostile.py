"""Hostile scene files through Blender's Import Scene (issue 12 items 1, 2, 7, 8 and 17): a clear
error and nothing created, never a traceback; values the engine accepts are imported as they are
or refused with what Blender could not hold."""

import json
import os
import threading

import bpy
import pytest
from bl_helpers import update


def write(path, d):
    path.write_text(d if isinstance(d, str) else json.dumps(d))
    return str(path)


def scene_file(tmp_path, root, **top):
    d = {"format": "implicit-modeling-scene", "version": 1, "root": root, **top}
    return write(tmp_path / "s.json", d)


def counts():
    return tuple(len(getattr(bpy.data, k)) for k in ("objects", "meshes", "curves", "lattices", "materials"))


@pytest.mark.parametrize("text, words", [
    ('{"root": {"type": "ball", "radius": 1%s}}' % ("0" * 400), "an integer of 401 digits"),
    ('{"root": {"type": "ball", "radius": 1%s}}' % ("0" * 5000), "an integer of 5001 digits"),
    ('{"root": %s{"type": "ball"}%s}' % ('{"type": "sum", "children": [' * 200, "]}" * 200),
     "nested too deeply"),
    ('{"root": {"type": "include", "file": "/etc/passwd"}}', "leads outside the folder"),
])
def test_hostile_files_are_refused_without_a_traceback(scene, tmp_path, text, words):
    path = write(tmp_path / "s.json", text)
    before = counts()
    with pytest.raises(RuntimeError, match=words) as e:
        bpy.ops.implicit.import_scene(filepath=path)
    assert "Traceback" not in str(e.value)
    assert counts() == before


def unblock_later(fifo, seconds=10.0):
    """A reader blocked on ``fifo`` (the bug) gets a scene after ``seconds``, so the test fails
    on the message instead of hanging the suite."""
    def feed():
        try:
            fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # fails at once when nobody reads it
        except OSError:
            return
        os.write(fd, b'{"root": {"type": "ball"}}')
        os.close(fd)

    timer = threading.Timer(seconds, feed)
    timer.start()
    return timer


def test_a_fifo_is_refused_at_once(scene, tmp_path):
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    timer = unblock_later(fifo)
    try:
        with pytest.raises(RuntimeError, match="not a regular file"):
            bpy.ops.implicit.import_scene(filepath=str(fifo))
        path = scene_file(tmp_path, {"type": "include", "file": "fifo.json"})
        with pytest.raises(RuntimeError, match="not a regular file"):
            bpy.ops.implicit.import_scene(filepath=path)
        assert timer.is_alive()  # refused before the watchdog had to unblock anything
    finally:
        timer.cancel()


def test_includes_outside_the_folder_need_the_option(scene, tmp_path):
    (tmp_path / "project").mkdir()
    write(tmp_path / "part.json", {"root": {"type": "ball", "radius": 0.7}})
    path = write(tmp_path / "project" / "s.json", {"root": {"type": "include", "file": "../part.json"}})
    with pytest.raises(RuntimeError, match="leads outside the folder.*Allow|leads outside the folder"):
        bpy.ops.implicit.import_scene(filepath=path)
    assert bpy.ops.implicit.import_scene(filepath=path, allow_include_outside=True) == {"FINISHED"}


def test_include_amplification_is_refused(scene, tmp_path):
    write(tmp_path / "l0.json", '{"root":{"type":"ball"}}')
    for lv in range(1, 6):
        kids = ",".join(['{"type":"include","file":"l%d.json"}' % (lv - 1)] * 10)
        write(tmp_path / f"l{lv}.json", '{"root":{"type":"sum","children":[%s]}}' % kids)
    before = counts()
    with pytest.raises(RuntimeError, match="111111 nodes.*limit of 20000"):
        bpy.ops.implicit.import_scene(filepath=str(tmp_path / "l5.json"))
    assert counts() == before


@pytest.mark.parametrize("top, root, prop, value", [
    ({"threshold": -0.1}, {"type": "sum", "children": [{"type": "ball", "weight": -1.0}, {"type": "ball"}]},
     "threshold", -0.1),
    ({"threshold": 0.0}, {"type": "ball"}, "threshold", 0.0),
    ({}, {"type": "ball", "radius": 1e-6}, "radius", 1e-6),
    ({"voxel_size": 1e-6}, {"type": "ball"}, "voxel_size", 1e-6),
    ({"resolution": 4}, {"type": "ball"}, "resolution", 4),
])
def test_values_the_engine_accepts_are_imported_as_they_are(scene, tmp_path, top, root, prop, value):
    from implicit_modeling.operators.convert import scene_to_blender

    path = scene_file(tmp_path, root, **top)
    model = scene_to_blender.import_scene_file(bpy.context, path)
    if prop == "radius":
        src = next(o for o in model.children_recursive if o.implicit.role == "SOURCE")
        got = src.implicit.source.radius
    else:
        got = getattr(model.implicit.model, prop)
    assert got == pytest.approx(value, rel=1e-6, abs=1e-12)
    # and they go back out unchanged
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    d = sfb.scene_dict_for(model, bpy.context.evaluated_depsgraph_get())
    if prop == "threshold":
        assert d["threshold"] == pytest.approx(value, rel=1e-6, abs=1e-12)  # float32 properties
    if prop == "radius":
        assert d["root"]["children"][0]["radius"] == pytest.approx(1e-6, rel=1e-6)


@pytest.mark.parametrize("root, top, words", [
    ({"type": "ball", "material": 40000}, {},
     r"root: 40000 does not fit Blender's Material Slot \(0..32766\)"),
    ({"type": "ball"}, {"materials": [f"m{i}" for i in range(40001)]},
     "materials: 40001 material slots, more than a Blender mesh holds"),  # Blender would abort
    ({"type": "sum", "children": [{"type": "ball"}, {"type": "ball", "color": [2.0, 0.5, 0.5, 1.0]}]}, {},
     r"root.children\[1\]: \(2, 0.5, 0.5, 1\) does not fit Blender's Color"),
])
def test_values_blender_cannot_hold_are_refused_and_nothing_is_created(scene, tmp_path, root, top, words):
    path = scene_file(tmp_path, root, **top)
    before = counts()
    with pytest.raises(RuntimeError, match=words + ".*nothing was imported"):
        bpy.ops.implicit.import_scene(filepath=path)
    assert counts() == before


def test_a_valid_import_still_meshes(scene, tmp_path):
    path = scene_file(tmp_path, {"type": "sum", "children": [{"type": "ball"}, {"type": "ball",
                                                                                "center": [1.2, 0, 0]}]})
    assert bpy.ops.implicit.import_scene(filepath=path) == {"FINISHED"}
    model = bpy.context.active_object
    update(model)
    assert len(model.data.vertices) > 100 and model.implicit.model.last_error == ""
