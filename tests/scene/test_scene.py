"""Scene files: loading, path-precise errors, saving, round trips, mesh files."""

import io
import json
import os

import numpy as np
import pytest

from implicit_addon import ModelError
from implicit_addon.atomic import atomic_write
from implicit_addon.meshing import meshio
from implicit_addon.meshing.mesh import Mesh
from implicit_addon.scene.readers import load_scene, read_scene
from implicit_addon.scene.registry import register_node_types
from implicit_addon.scene.schema import FORMAT
from implicit_addon.scene.writers import dump_scene, save_scene, scene_to_dict


def assert_same_field(a, b):
    """Equal to the last few ulps: two evaluations of the same tree are not promised to be
    bitwise equal (the engine may sum culled contributions in another order)."""
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


T = 0.5


def scene_text(root, **top):
    return json.dumps({"format": FORMAT, "version": 1, "threshold": T, "root": root, **top})


def error_of(text):
    with pytest.raises(ModelError) as e:
        read_scene(text)
    return e.value


BALLS = {"type": "balls", "centers": [[0, 0, 0], [1.2, 0, 0], [0, 1.2, 0]], "radii": [1, 1, 0.8],
         "weights": [1, 1, 1]}


NESTED = json.dumps({"root": {"type": "sum", "children": [
    {"type": "ball", "center": [0, 0, 0], "radius": 1.0},
    {"type": "morph", "factor": 0.25, "children": [{"type": "ball", "center": [2, 0, 0]},
                                                   {"type": "ball", "center": [3, 0, 0]}]},
    {"type": "ellipsoid", "center": [0, 2, 0], "scale": [1, 2, 1]},
    {"type": "ball", "center": [0, 0, 2], "radius": 0.7, "weight": -1}]}})


# ----------------------------------------------------------------------
# loading
# ----------------------------------------------------------------------
def test_lone_blender_ball_surface_radius():
    # Blender kernel s (1 - r^2/R^2)^3 = T  ->  r = R sqrt(1 - (T/s)^(1/3)).
    m = load_scene(scene_text({"type": "ball", "center": [1, 2, 3], "radius": 2.0, "weight": 2.0}))
    r = 2.0 * np.sqrt(1 - (T / 2.0) ** (1 / 3))
    p = np.array([[1 + r, 2, 3], [1, 2 - r, 3], [1, 2, 3 + r]])
    np.testing.assert_allclose(m.values(p), T, atol=1e-12)
    assert m.threshold == T


def test_defaults_and_settings():
    s = read_scene(scene_text(BALLS, name="blobs", materials=["skin", "eyes"], voxel_size=0.05,
                              bounds=[[-2, -2, -2], [3, 3, 3]], mesher="numpy", adaptivity=0.25,
                              metadata={"asset": "A-17"}))
    assert s.name == "blobs" and s.model.name == "blobs"
    assert s.materials == ["skin", "eyes"]
    assert s.voxel_size == 0.05 and s.resolution is None
    np.testing.assert_array_equal(s.bounds.lo, [-2, -2, -2])
    assert s.mesh_settings()["mesher"] == "numpy" and s.adaptivity == 0.25
    assert s.metadata == {"asset": "A-17"}
    assert s.model.scene is s
    # Only "root" is required.
    assert read_scene(json.dumps({"root": BALLS})).model.threshold == 0.5


def test_load_from_path_and_bytes(tmp_path):
    f = tmp_path / "s.json"
    f.write_text(scene_text(BALLS))
    assert read_scene(f).source == str(f)
    assert read_scene(str(f)).model.root.element_count() == 3
    assert read_scene(scene_text(BALLS).encode()).model.root.element_count() == 3


@pytest.mark.parametrize(
    "text, path, words",
    [
        ('{"root": {"type": "ball",\n "radius": 1,\n "center": [0, 0 0]}}', "", "line 3, column"),
        ('{"root": {"type": "ball", "radius": NaN}}', "root.radius", "NaN"),
        ('{"root": {"type": "ball", "center": [0, Infinity, 0]}}', "root.center[1]", "Infinity"),
        ('{"root": {"type": "ball", "center": [0, 0, -Infinity]}}', "root.center[2]", "-Infinity"),
        ('{"root": {"type": "ball", "radius": 1e999}}', "root.radius", "too large"),
        ('{"root": {"type": "ball", "center": [1e300, 0, 0]}}', "root.center[0]", "out of range"),
        ('{"root": {"type": "ball", "radius": 0}}', "root.radius", "must be > 0"),
        ('{"root": {"type": "ball", "radius": -2.5}}', "root.radius", "must be > 0"),
        ('{"root": {"type": "ball", "radius": "big"}}', "root.radius", "must be a number"),
        ('{"root": {"type": "balls", "centers": [[0, 0, 0], [1, 0, 0]], "radii": [1, 0]}}',
         "root.radii[1]", "must be > 0"),
        ('{"root": {"type": "balls", "radii": [1]}}', "root.centers", "missing"),
        ('{"root": {"type": "blobby"}}', "root.type", "unknown node type 'blobby'"),
        ('{"root": {"radius": 1}}', "root.type", "missing"),
        (NESTED.replace('"radius": 0.7', '"radius": 0'), "root.children[3].radius", "must be > 0"),
        (NESTED.replace('"radius": 0.7', '"radius": -0.7'), "root.children[3].radius", "must be > 0"),
        (NESTED.replace('"center": [2, 0, 0]', '"center": [2, NaN, 0]'),
         "root.children[1].children[0].center[1]", "NaN"),
        (NESTED.replace('"type": "ellipsoid"', '"type": "elipsoid"'), "root.children[2].type", "elipsoid"),
        (NESTED.replace('"factor": 0.25', '"factor": "half"'), "root.children[1].factor", "must be a number"),
        (NESTED.replace('"factor": 0.25, ', ''), "root.children[1].factor", "missing"),
        (NESTED.replace(', {"type": "ball", "center": [3, 0, 0]}', ''), "root.children[1].children", "2"),
        ('{"root": {"type": "ball", "radious": 1}}', "root.radious", "unknown field"),
        ('{"root": {"type": "ball", "radius": 1, "radius": 2}}', "root.radius", "duplicate key"),
        ('{"root": {"type": "ball"}, "threshold": "high"}', "threshold", "must be a number"),
        ('{"root": {"type": "ball"}, "resolution": 1000000000}', "resolution", "must be <="),
        ('{"root": {"type": "ball"}, "resolution": 64.5}', "resolution", "integer"),
        ('{"root": {"type": "ball"}, "voxel_size": -0.1}', "voxel_size", "must be > 0"),
        ('{"root": {"type": "ball"}, "voxel_size": 0.1, "resolution": 64}', "resolution", "not both"),
        ('{"root": {"type": "ball"}, "bounds": [[0, 0, 0], [1, 1, 0]]}', "bounds[1][2]", "must be >"),
        ('{"root": {"type": "ball"}, "bounds": [0, 0, 0]}', "bounds", "shape"),
        ('{"root": {"type": "ball"}, "materials": ["a", "a"]}', "materials[1]", "duplicate"),
        ('{"root": {"type": "ball", "material": 2}, "materials": ["a", "b"]}', "root.material",
         "slot 2 does not exist"),
        ('{"root": {"type": "ball"}, "format": "obj"}', "format", "implicit-modeling-scene"),
        ('{"root": {"type": "ball"}, "version": 7}', "version", "newer"),
        ('{"root": {"type": "ball"}, "roots": 1}', "roots", "unknown top-level key"),
        ('{"type": "ball", "radius": 1}', "root", "bare node"),
        ('{"threshold": 0.5}', "root", "missing"),
        ('[{"type": "ball"}]', "", "must be a JSON object"),
        ('{"root": [1, 2]}', "root", "must be an object"),
        ('{"root": {"type": "ball", "kernel": "gaussian"}, "threshold": 0}', "threshold", "> 0"),
    ],
)
def test_bad_input_names_the_exact_path(text, path, words):
    e = error_of(text)
    assert e.path == path, str(e)
    assert words in str(e)
    assert "\n" not in str(e)


def test_absurdly_deep_tree_is_a_clear_error():
    root = {"type": "ball"}
    for _ in range(400):
        root = {"type": "sum", "children": [root]}
    e = error_of(json.dumps({"root": root}))
    assert e.path == "root" and "nested too deeply" in str(e)


def test_non_finite_floats_in_dicts_built_in_code():
    """A dict built in code (the Blender layer, scripts) has no literal to quote:
    NaN and infinity read like the node readers' own check, never "too large"."""
    from implicit_addon.scene.readers import scene_from_dict

    for bad in (float("nan"), float("inf"), -float("inf"), np.float64("nan")):
        for where, path in (({"radius": bad}, "radius"), ({"center": [0.0, bad, 0.0]}, "center[1]"),
                            ({"comment": [bad]}, "comment[0]")):
            with pytest.raises(ModelError) as e:
                scene_from_dict({"root": {"type": "sum", "children": [{"type": "ball", **where}]}})
            expected = f"root.children[0].{path}: must be finite (got NaN or infinity)"
            assert str(e.value) == expected, str(e.value)


def test_overflowing_literal_is_quoted_and_huge_exponents_still_parse():
    e = error_of('{"root": {"type": "ball", "radius": 1e999}}')
    assert str(e) == "root.radius: must be a finite number, got 1e999 (too large for a double)"
    e = error_of('{"root": {"type": "ball", "center": [0, -2.5E+400, 0]}}')
    assert str(e) == "root.center[1]: must be a finite number, got -2.5E+400 (too large for a double)"
    # the slow path (taken for 3-digit exponents) keeps finite values exact
    from implicit_addon.scene.readers import parse_json

    assert parse_json('{"a": [1e-300, 1.5e100, 0.1]}')["a"] == [1e-300, 1.5e100, 0.1]


def test_non_utf8_and_missing_files(tmp_path):
    assert "UTF-8" in str(error_of(b"\xff\xfe{"))
    assert "no such file" in str(error_of(str(tmp_path / "nope.json")))
    assert "directory" in str(error_of(str(tmp_path)))


def test_every_node_module_registers():
    types = register_node_types()
    assert {"ball", "balls", "ellipsoid"} <= set(types)


# ----------------------------------------------------------------------
# saving and round trips
# ----------------------------------------------------------------------
def random_points(box, n=2000, seed=3):
    rng = np.random.default_rng(seed)
    lo, hi = box.lo - 0.3, box.hi + 0.3
    return lo + rng.random((n, 3)) * (hi - lo)


def assert_round_trip(scene):
    text = dump_scene(scene)
    again = read_scene(text)
    p = random_points(scene.model.bounds())
    assert_same_field(again.model.values(p), scene.model.values(p))
    assert_same_field(again.model.gradients(p), scene.model.gradients(p))
    assert dump_scene(again) == text  # dump is a fixed point
    return again


def test_round_trip_keeps_field_and_settings():
    s = read_scene(scene_text(BALLS, name="trio", materials=["a", "b"], resolution=80,
                              metadata={"k": [1, 2]}, comment="keep me"))
    again = assert_round_trip(s)
    assert (again.name, again.materials, again.resolution, again.metadata, again.comment) == (
        "trio", ["a", "b"], 80, {"k": [1, 2]}, "keep me")
    assert list(json.loads(dump_scene(again)))[:4] == ["format", "version", "name", "comment"]


def test_round_trip_of_a_model_without_scene():
    from implicit_addon import Model
    from implicit_addon.nodes.balls import Ellipsoid

    m = Model(Ellipsoid(center=(1, 0, 0), radius=1.5, scale=(1, 2, 0.5), rotation=(0.9, 0.1, 0.3, 0)), 0.4)
    again = load_scene(dump_scene(m))
    p = random_points(m.bounds())
    assert_same_field(again.values(p), m.values(p))
    assert again.threshold == 0.4


def test_dump_is_readable_json():
    text = dump_scene(read_scene(scene_text(BALLS)))
    d = json.loads(text)
    assert d["format"] == FORMAT and d["version"] == 1 and d["root"]["type"] == "balls"
    assert '"radii": [1.0, 1.0, 0.8]' in text  # numeric arrays on one line
    assert "materials" not in d  # defaults are left out


def test_save_refuses_non_finite_and_leaves_file(tmp_path):
    s = read_scene(scene_text(BALLS))
    f = tmp_path / "s.json"
    f.write_text("precious")
    s.model.root.weights[1] = np.nan  # corrupt the model behind the loader's back
    with pytest.raises(ModelError) as e:
        save_scene(s, f)
    assert e.value.path == "root.weights[1]"
    assert f.read_text() == "precious"
    assert os.listdir(tmp_path) == ["s.json"]


def test_scene_to_dict_settings_override():
    d = scene_to_dict(read_scene(scene_text(BALLS)), name="x", voxel_size=0.2)
    assert d["name"] == "x" and d["voxel_size"] == 0.2
    with pytest.raises(TypeError):
        scene_to_dict(read_scene(scene_text(BALLS)), voxelsize=0.2)


def test_atomic_write_failure_keeps_old_file(tmp_path):
    f = tmp_path / "out.ply"
    f.write_bytes(b"old")

    def boom(fh):
        fh.write(b"half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        atomic_write(f, boom)
    assert f.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["out.ply"]
    atomic_write(f, b"new")
    assert f.read_bytes() == b"new"
    umask = os.umask(0)
    os.umask(umask)
    assert f.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600


# ----------------------------------------------------------------------
# mesh files
# ----------------------------------------------------------------------
def octahedron():
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    color = np.column_stack([np.linspace(0, 1, 6), np.full(6, 0.5), np.zeros(6), np.ones(6)])
    return Mesh(v, f, v.copy(), {"color": color, "material": np.array([0, 0, 1, 1, 0, 1])},
                {"material": np.array([0, 0, 0, 0, 1, 1, 1, 1])})


@pytest.mark.parametrize("fmt", ["ply", "ply-ascii", "obj"])
def test_mesh_writers_round_trip(fmt):
    m = octahedron()
    buf = io.BytesIO()
    meshio.write_mesh(buf, m, fmt, **({"material_names": ["a", "b"]} if fmt == "obj" else {}))
    buf.seek(0)
    back = meshio.read_obj(buf) if fmt == "obj" else meshio.read_ply(buf)
    np.testing.assert_allclose(back.vertices, m.vertices, atol=1e-6)
    np.testing.assert_allclose(back.normals, m.normals, atol=1e-6)
    np.testing.assert_allclose(back.vertex_attributes["color"][:, :3], m.vertex_attributes["color"][:, :3],
                               atol=1 / 255 if fmt != "obj" else 1e-6)
    if fmt == "obj":  # faces regrouped by material
        assert sorted(map(tuple, back.faces)) == sorted(map(tuple, m.faces))
        assert back.element_names == ["a", "b"]
    else:
        np.testing.assert_array_equal(back.faces, m.faces)
        np.testing.assert_array_equal(back.face_attributes["material"], m.face_attributes["material"])
        np.testing.assert_array_equal(back.vertex_attributes["material"], m.vertex_attributes["material"])
    assert meshio.is_closed(back.faces)


def test_ply_header_is_what_blender_reads():
    buf = io.BytesIO()
    meshio.write_ply(buf, octahedron(), material_names=["skin", "hard shell"])
    head = buf.getvalue().split(b"end_header")[0].decode()
    for line in ("format binary_little_endian 1.0", "element vertex 6", "property float nx",
                 "property uchar red", "element face 8", "property list uchar int vertex_indices",
                 "comment material 1 hard shell"):
        assert line in head


def test_is_closed():
    m = octahedron()
    assert meshio.is_closed(m.faces)
    assert not meshio.is_closed(m.faces[:-1])  # a hole
    flipped = m.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not meshio.is_closed(flipped)  # inconsistent orientation


def test_mesh_format_from_suffix():
    assert meshio.mesh_format("a/b.PLY") == "ply" and meshio.mesh_format("x.obj") == "obj"
    with pytest.raises(ValueError):
        meshio.mesh_format("x.stl")


# ----------------------------------------------------------------------
# fuzzing: any mutation of a valid scene loads or raises ModelError, nothing else
# ----------------------------------------------------------------------
ODD_VALUES = [0, -1, -0.5, 1e308, 10**30, "x", "", [], {}, None, True, [1, 2], [[1, 2, 3]], [0, 0, 0],
              [[0] * 4] * 4, 1e-320, 3, 100000]


def _json_paths(v, p=()):
    yield p
    items = v.items() if isinstance(v, dict) else enumerate(v) if isinstance(v, list) else ()
    for k, c in items:
        yield from _json_paths(c, p + (k,))


def _mutate(d, rng):
    import copy

    d = copy.deepcopy(d)
    p = rng.choice(list(_json_paths(d))[1:])
    parent = d
    for k in p[:-1]:
        parent = parent[k]
    if isinstance(parent, dict) and rng.random() < 0.2:
        del parent[p[-1]]
    else:
        parent[p[-1]] = copy.deepcopy(rng.choice(ODD_VALUES))
    return d


def test_mutated_examples_fail_only_with_model_errors():
    import random
    from pathlib import Path

    from implicit_addon.scene.readers import scene_from_dict

    rng = random.Random(7)
    probe = np.random.default_rng(0).normal(size=(40, 3))
    failures = 0
    for f in sorted((Path(__file__).parents[2] / "docs" / "examples").glob("*.json")):
        base = json.loads(f.read_text())
        for _ in range(60):
            d = _mutate(base, rng)
            try:
                with np.errstate(all="ignore"):
                    s = scene_from_dict(d)
                    s.model.evaluate(probe)
                    s.model.bounds()
            except ModelError as e:
                failures += 1
                assert "\n" not in str(e)
    assert failures > 50  # the mutations do hit checks


# ----------------------------------------------------------------------
# include
# ----------------------------------------------------------------------
def write(path, d):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(d))
    return path


def test_include_stands_for_the_other_files_tree(tmp_path):
    arm = {"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 0.3, "weight": 1.5}
    write(tmp_path / "parts" / "arm.json", {"threshold": T, "root": arm})
    main = write(tmp_path / "scene.json", {"threshold": T, "root": {"type": "sum", "children": [
        {"type": "ball", "weight": 2}, {"type": "include", "file": "parts/arm.json", "name": "left arm"}]}})
    s = read_scene(main)
    inline = read_scene(scene_text({"type": "sum", "children": [{"type": "ball", "weight": 2}, arm]}))
    p = random_points(inline.model.bounds())
    assert_same_field(s.model.values(p), inline.model.values(p))
    assert s.model.root.children[1].name == "left arm"
    # Saving inlines the included tree: the saved file stands alone.
    assert "include" not in dump_scene(s)
    assert_same_field(read_scene(dump_scene(s)).model.values(p), inline.model.values(p))


@pytest.mark.parametrize(
    "part, path, words",
    [
        ({"root": {"type": "sum", "children": [{"type": "ball"}, {"type": "ball", "radius": -1}]}},
         "root.children[1].file", "part.json: root.children[1].radius: must be > 0"),
        ({"threshold": 0.6, "root": {"type": "ball"}}, "root.children[1].file", "threshold 0.6"),
        ({"root": {"type": "ball"}, "animation": {"tracks": []}}, "root.children[1].file", "animation"),
        ('{"root": {"type": "ball",}}', "root.children[1].file", "part.json: invalid JSON at line 1"),
        (None, "root.children[1].file", "no such file"),
    ],
)
def test_include_errors_name_both_files_paths(tmp_path, part, path, words):
    if part is not None:
        f = tmp_path / "part.json"
        f.write_text(part if isinstance(part, str) else json.dumps(part))
    main = write(tmp_path / "scene.json", {"root": {"type": "sum", "children": [
        {"type": "ball"}, {"type": "include", "file": "part.json"}]}})
    e = error_of(str(main))
    assert e.path == path and words in str(e), str(e)


def test_include_cycles_and_bad_include_nodes(tmp_path):
    write(tmp_path / "a.json", {"root": {"type": "include", "file": "sub/b.json"}})
    write(tmp_path / "sub" / "b.json", {"root": {"type": "sum", "children": [
        {"type": "include", "file": "../a.json"}]}})
    # ../a.json leaves sub/: refused unless allowed, then the cycle is found
    assert "leads outside the folder" in str(error_of(str(tmp_path / "a.json")))
    with pytest.raises(ModelError) as e:
        read_scene(tmp_path / "a.json", allow_include_outside=True)
    assert "includes itself (a.json -> b.json -> a.json)" in str(e.value)
    write(tmp_path / "x.json", {"root": {"type": "include", "file": "y.json"}})
    write(tmp_path / "y.json", {"root": {"type": "sum", "children": [{"type": "include", "file": "x.json"}]}})
    assert "includes itself (x.json -> y.json -> x.json)" in str(error_of(str(tmp_path / "x.json")))
    main = write(tmp_path / "c.json", {"root": {"type": "include", "file": "a.json", "scale": 2}})
    assert error_of(str(main)).path == "root.scale"
    main = write(tmp_path / "d.json", {"root": {"type": "include"}})
    assert error_of(str(main)).path == "root.file"


def test_public_expand_includes(tmp_path):
    from implicit_addon.scene.readers import expand_includes

    write(tmp_path / "parts" / "b.json", {"root": {"type": "ball", "radius": 0.5}})
    d = {"root": {"type": "sum", "children": [{"type": "include", "file": "parts/b.json"}]}}
    out = expand_includes(d, tmp_path)
    assert out["root"]["children"][0]["type"] == "ball" and out["root"]["children"][0]["radius"] == 0.5
    assert d["root"]["children"][0]["type"] == "include"  # the input is not modified
    assert expand_includes({"root": {"type": "ball"}}) == {"root": {"type": "ball"}}
    with pytest.raises(ModelError) as e:
        expand_includes(d, tmp_path / "elsewhere")
    assert e.value.path == "root.children[0].file" and "no such file" in str(e.value)
