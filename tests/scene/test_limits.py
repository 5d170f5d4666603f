"""Hostile scene files (issue 12): numbers JSON cannot hold, deep trees, confined includes,
include amplification, and the loader's memory budget."""

import json
import os
import tracemalloc

import pytest

from implicit_addon import BudgetError, ModelError
from implicit_addon.scene import files, footprint, includes
from implicit_addon.scene.parsing import parse_json
from implicit_addon.scene.readers import expand_includes, read_scene, scene_from_dict
from implicit_addon.scene.schema import MAX_NESTING, MAX_NODES, LoadLimits
from implicit_addon.scene.writers import dump_scene


def error_of(source, **limits):
    with pytest.raises(ModelError) as e:
        read_scene(source, **limits)
    return e.value


def write(path, d):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(d if isinstance(d, str) else json.dumps(d))
    return path


def include(name, **extra):
    return {"type": "include", "file": name, **extra}


# ----------------------------------------------------------------------
# item 1: integer literals too large for a double
# ----------------------------------------------------------------------
@pytest.mark.parametrize("digits", [20, 31, 400, 4301, 6000])
def test_huge_integer_literals_are_named_not_crashed_on(digits):
    for sign in ("", "-"):
        text = '{"root": {"type": "ball", "radius": %s1%s}}' % (sign, "0" * (digits - 1))
        e = error_of(text)
        assert e.path == "root.radius", str(e)
        if digits > 30:
            assert f"an integer of {digits} digits (too large for a double)" in str(e)
        else:  # parsed exactly, then out of the scene's range
            assert "is out of range" in str(e)


def test_long_but_small_numbers_still_parse():
    # 40 digits of a float, integers up to the magnitude limit
    d = parse_json('{"a": 0.1234567890123456789012345678901234567890, "b": 999999999999, "c": -12}')
    assert d == {"a": 0.12345678901234568, "b": 999999999999, "c": -12}


def test_big_integer_built_in_code_is_out_of_range():
    e = pytest.raises(ModelError, scene_from_dict, {"root": {"type": "ball", "radius": 10**5000}}).value
    assert e.path == "root.radius" and "an integer of about 5001 digits is out of range" in str(e)


# ----------------------------------------------------------------------
# item 2: deep trees
# ----------------------------------------------------------------------
def nested(levels, inner):
    for _ in range(levels):
        inner = {"type": "sum", "children": [inner]}
    return inner


def test_deep_tree_around_an_include_is_a_clear_error(tmp_path):
    write(tmp_path / "b.json", {"root": {"type": "ball"}})
    main = write(tmp_path / "deep.json", {"root": nested(200, include("b.json"))})
    e = error_of(main)
    assert e.path == "root" and "nested too deeply" in str(e)


def test_depth_of_the_expanded_tree_counts_both_files(tmp_path):
    # each file alone is within the limit; expanded, the tree is not
    levels = MAX_NESTING // 2 - 10
    write(tmp_path / "part.json", {"root": nested(levels, {"type": "ball"})})
    main = write(tmp_path / "main.json", {"root": nested(levels, include("part.json"))})
    read_scene(tmp_path / "part.json")
    e = error_of(main)
    assert e.path == "root" and "nested too deeply once its includes are expanded" in str(e)


@pytest.mark.parametrize("key", ["metadata", "comment"])
def test_deep_metadata_or_comment_is_refused_when_read(key):
    deep = {"x": 1}
    for _ in range(600):
        deep = {"a": deep}
    e = error_of(json.dumps({"root": {"type": "ball"}, key: deep}))
    assert e.path == key and f"more than {MAX_NESTING} levels" in str(e)


def test_the_deepest_accepted_document_still_saves():
    # at the limit everything downstream (building, saving) still works without recursion errors
    deep = {"x": 1}
    for _ in range(MAX_NESTING - 2):
        deep = {"a": deep}
    s = read_scene(json.dumps({"root": {"type": "ball"}, "metadata": deep}))
    assert read_scene(dump_scene(s)).metadata == s.metadata


# ----------------------------------------------------------------------
# item 7: includes confined, regular files only, size-limited
# ----------------------------------------------------------------------
OUTSIDE = "leads outside the folder of the including file"


@pytest.fixture
def project(tmp_path):
    """``tmp_path/project/scene.json`` and a secret file beside the project folder."""
    (tmp_path / "secret.json").write_text(json.dumps({"root": {"type": "ball"}}))
    (tmp_path / "project").mkdir()
    return tmp_path / "project"


@pytest.mark.parametrize("name", ["../secret.json", "../missing.json", "sub/../../secret.json",
                                  "SECRET_ABS", "/no/such/dir/x.json"])
def test_includes_outside_the_folder_are_refused_alike(project, name):
    if name == "SECRET_ABS":
        name = str(project.parent / "secret.json")
    main = write(project / "scene.json", {"root": {"type": "sum", "children": [include(name)]}})
    e = error_of(main)
    assert e.path == "root.children[0].file" and OUTSIDE in str(e) and "--allow-include-outside" in str(e)
    # the message is the same whether the file out there exists or not
    assert "no such file" not in str(e) and str(e).replace(repr(name), "NAME") == str(
        error_of(write(project / "other.json", {"root": {"type": "sum", "children": [
            include("../nothing-here.json")]}}))).replace(repr("../nothing-here.json"), "NAME")


def test_a_symbolic_link_out_of_the_folder_is_refused(project):
    os.symlink(project.parent / "secret.json", project / "link.json")
    os.symlink(project.parent, project / "up")
    for name in ("link.json", "up/secret.json"):
        e = error_of(write(project / "scene.json", {"root": include(name)}))
        assert OUTSIDE in str(e), str(e)
    # a link that stays inside is followed
    write(project / "parts" / "ball.json", {"root": {"type": "ball", "radius": 0.5}})
    os.symlink(project / "parts" / "ball.json", project / "inner.json")
    main = write(project / "scene.json", {"root": include("inner.json")})
    assert read_scene(main).model.root.radii[0] == 0.5


def test_allowing_outside_includes(project):
    main = write(project / "scene.json", {"root": include("../secret.json")})
    assert read_scene(main, allow_include_outside=True).model.root.type_name == "ball"
    e = error_of(write(project / "x.json", {"root": include("../missing.json")}), allow_include_outside=True)
    assert "no such file" in str(e)
    # bake and other callers expand through expand_includes with the same rule
    d = {"root": include("../secret.json")}
    assert pytest.raises(ModelError, expand_includes, d, project).value.path == "root.file"
    assert expand_includes(d, project, allow_include_outside=True)["root"]["type"] == "ball"


def test_an_include_must_be_a_regular_file(project):
    os.mkfifo(project / "fifo.json")
    (project / "dir.json").mkdir()
    for name, words in (("fifo.json", "not a regular file"), ("dir.json", "is a directory")):
        e = error_of(write(project / "scene.json", {"root": include(name)}))
        assert e.path == "root.file" and words in str(e), str(e)
    # devices too, when outside includes are allowed
    e = error_of(write(project / "scene.json", {"root": include("/dev/zero")}), allow_include_outside=True)
    assert "not a regular file" in str(e)


def test_the_top_level_scene_must_be_a_regular_file(tmp_path):
    os.mkfifo(tmp_path / "fifo.json")
    assert "not a regular file" in str(error_of(tmp_path / "fifo.json"))
    assert "not a regular file" in str(error_of("/dev/zero"))


def test_files_larger_than_the_limit_are_refused_before_reading(project):
    write(project / "big.json", {"root": {"type": "ball"}, "comment": "x" * 5000})
    main = write(project / "scene.json", {"root": include("big.json")})
    e = error_of(main, max_file_bytes=4096)
    assert e.path == "root.file" and "larger than the limit of 4 KiB" in str(e)
    assert "larger than the limit" in str(error_of(project / "big.json", max_file_bytes=4096))
    read_scene(main, max_file_bytes=8192)


def test_read_file_stops_at_the_limit_even_if_fstat_lied(tmp_path, monkeypatch):
    f = tmp_path / "a.json"
    f.write_bytes(b" " * 10_000)
    real = os.fstat

    class Small:
        def __init__(self, st):
            self.st_mode, self.st_size = st.st_mode, 10

    monkeypatch.setattr(os, "fstat", lambda fd: Small(real(fd)))
    with pytest.raises(ModelError) as e:
        files.read_file(f, 100)
    assert "larger than the limit" in str(e.value)


# ----------------------------------------------------------------------
# item 8: include amplification, counted before anything is built
# ----------------------------------------------------------------------
def amplifier(folder, levels, fan=10):
    """``l<levels>.json``: ``fan`` includes of ``l<levels-1>.json``..., down to one ball."""
    write(folder / "l0.json", '{"root":{"type":"ball"}}')
    for lv in range(1, levels + 1):
        kids = ",".join(['{"type":"include","file":"l%d.json"}' % (lv - 1)] * fan)
        write(folder / f"l{lv}.json", '{"root":{"type":"sum","children":[%s]}}' % kids)
    return folder / f"l{levels}.json"


def test_include_amplification_is_refused_from_the_counts(tmp_path, monkeypatch):
    top = amplifier(tmp_path, 5)  # 100 000 balls from six small files
    reads, builds = [], []
    real_read = files.read_file
    monkeypatch.setattr(includes, "read_file", lambda *a: reads.append(a[0]) or real_read(*a))
    from implicit_addon.scene import registry

    real_build = registry.build_node
    monkeypatch.setattr("implicit_addon.scene.readers.build_node",
                        lambda *a: builds.append(1) or real_build(*a))
    e = error_of(top)
    assert e.path == "root" and "111111 nodes" in str(e) and f"limit of {MAX_NODES}" in str(e)
    assert "--max-nodes" in str(e)
    assert len(reads) == 5 and not builds  # each file read once, nothing built


def test_amplification_within_the_limit_reads_each_file_once(tmp_path, monkeypatch):
    top = amplifier(tmp_path, 3)
    reads = []
    real_read = files.read_file
    monkeypatch.setattr(includes, "read_file", lambda *a: reads.append(a[0]) or real_read(*a))
    s = read_scene(top)
    assert s.model.root.element_count() == 1000 and len(reads) == 3
    assert "1111 nodes" in str(error_of(top, max_nodes=1000))


def test_shared_includes_are_independent_copies(tmp_path):
    # an animation track on one occurrence must not move the other
    write(tmp_path / "ball.json", {"root": {"type": "ball", "radius": 1.0}})
    main = write(tmp_path / "scene.json", {"root": {"type": "sum", "children": [
        include("ball.json"), include("ball.json")]}, "animation": {"tracks": [
            {"path": "root.children[1].radius", "keys": [[1, 1.0], [10, 2.0]]}]}})
    s = read_scene(main, frame=10)
    assert [c.radii[0] for c in s.model.root.children] == [1.0, 2.0]


# ----------------------------------------------------------------------
# the loader's memory budget (item 9, the reading part)
# ----------------------------------------------------------------------
def test_reading_over_the_budget_is_refused_before_parsing(tmp_path):
    f = write(tmp_path / "s.json", {"root": {"type": "balls", "centers": [[0, 0, 0]] * 20000, "radii": 1}})
    with pytest.raises(BudgetError) as e:
        read_scene(f, budget_bytes=1 << 20)
    assert "reading this" in str(e.value) and "over the budget of 1 MiB" in str(e.value)
    assert "--budget" in str(e.value)
    read_scene(f, budget_bytes=64 << 20)


def test_building_over_the_budget_is_refused_before_building(tmp_path):
    part = write(tmp_path / "part.json", {"root": {"type": "balls", "centers": [[0, 0, 0]] * 2000,
                                                   "radii": 1}})
    main = write(tmp_path / "s.json", {"root": {"type": "sum", "children": [include("part.json")] * 50}})
    assert part.stat().st_size < 40_000
    with pytest.raises(BudgetError) as e:
        read_scene(main, budget_bytes=16 << 20)
    assert e.value.path == "root" and "building the tree of 51 nodes holding 300000 numbers" in str(e.value)
    assert "50 include(s) expanded" in str(e.value)


TEXTS = {
    "numbers": "[" + ",".join(["[1.25, -3.5, 7.125]"] * 20000) + "]",
    "small ints": "[" + "1," * 60000 + "1]",
    "empty lists": "[" + "[]," * 60000 + "[]]",
    "empty objects": "[" + "{}," * 60000 + "{}]",
    "small objects": "[" + '{"a":1},' * 30000 + '{"a":1}]',
    "many keys": "{" + ",".join('"k%d":0' % i for i in range(30000)) + "}",
    "strings": "[" + ",".join('"s%d"' % i for i in range(30000)) + "]",
    "wide strings": '["' + "\U0001f600" * 30000 + '"]',
    "nested": "[" * 200 + "]" * 200,
}


@pytest.mark.parametrize("kind", sorted(TEXTS))
def test_the_parse_estimate_bounds_the_parse(kind):
    text = TEXTS[kind].encode()
    tracemalloc.start()
    try:
        parse_json(text)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= footprint.parse_bytes(text), (peak, footprint.parse_bytes(text))


def trees():
    import numpy as np

    rng = np.random.default_rng(3)
    n = 4000
    faces = np.stack([np.arange(2 * n) % n, (np.arange(2 * n) + 1) % n, (np.arange(2 * n) + 7) % n], 1)
    return {
        "balls": {"type": "balls", "centers": rng.uniform(-5, 5, (20000, 3)).tolist(), "radii": 0.3},
        "ball nodes": {"type": "sum", "children": [{"type": "ball", "center": c} for c in
                                                   rng.uniform(-5, 5, (500, 3)).tolist()]},
        "triangle mesh": {"type": "triangle_mesh", "vertices": rng.uniform(-1, 1, (n, 3)).tolist(),
                          "faces": faces.tolist(), "radius": 0.1},
        "polyline": {"type": "polyline", "points": rng.uniform(-5, 5, (10000, 3)).tolist(), "radius": 0.1},
        "segments": {"type": "sum", "children": [
            {"type": "segment", "start": a, "end": b, "radius": 0.2}
            for a, b in zip(rng.uniform(-5, 5, (300, 3)).tolist(), rng.uniform(-5, 5, (300, 3)).tolist())]},
        "ring": {"type": "ring", "segments": 20000, "radius": 0.1},
        "ffd": {"type": "ffd", "lo": [-1, -1, -1], "hi": [1, 1, 1], "shape": [16, 16, 16],
                "children": [{"type": "ball"}]},
    }


@pytest.mark.parametrize("kind", sorted(trees()))
def test_the_tree_estimate_bounds_the_build(kind):
    d = {"root": trees()[kind]}
    census = includes.Includes().census(d["root"], "root", ".")
    tracemalloc.start()
    try:
        scene_from_dict(d)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= footprint.tree_bytes(census), (peak, footprint.tree_bytes(census))


def test_limits_as_an_object_or_as_keywords(tmp_path):
    main = write(tmp_path / "s.json", {"root": {"type": "ball"}})
    assert read_scene(main, limits=LoadLimits(max_nodes=5)).model is not None
    with pytest.raises(TypeError):
        read_scene(main, limits=LoadLimits(), max_nodes=5)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 2e12, -2e12, 1e308])
def test_a_bad_number_among_plain_floats_is_found_where_it_is(bad):
    """Lists of plain floats are checked in bulk: a bad value inside one is still named exactly."""
    from implicit_addon.scene.parsing import check_json_values

    row = [0.5, 1.5, 2.5, 3.5]
    d = {"root": {"type": "sum", "children": [{"type": "ball", "center": [0.0, 1.0, 2.0]},
                                              {"type": "ball", "transform": [list(row) for _ in range(4)]}]}}
    d["root"]["children"][1]["transform"][2][3] = bad
    if bad == 1e308:
        d["root"]["children"][1]["transform"][2][2] = 1e308  # together past a double's range
    with pytest.raises(ModelError) as e:
        check_json_values(d)
    want = "root.children[1].transform[2][2]" if bad == 1e308 else "root.children[1].transform[2][3]"
    assert e.value.path == want
    check_json_values({"root": {"type": "ball", "center": [1e12, -1e12, 0.0]}})  # at the limit: fine
