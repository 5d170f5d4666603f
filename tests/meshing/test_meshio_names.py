"""Names written into mesh and scene files (issue 12 items 4 and 11): never a new line, never an
encoding error, read back as written; every mesh writer atomic for a path (item 12)."""

import io
import json

import numpy as np
import pytest

from implicit_addon.meshing import meshio
from implicit_addon.meshing.mesh import Mesh
from implicit_addon.printable import one_line, printable, unprintable
from implicit_addon.scene.readers import read_scene
from implicit_addon.scene.writers import dump_scene

INJECTION = "skin\nv 1 2 3\nf 1 2 3\nmtllib evil.mtl\r\nusemtl x\\"
NAMES = [INJECTION, "Haut é", "名前", "tab\there", "nul\x00", "sep\u2028line", "bell\x07", "esc\x1b[2J",
         "hash#tag", "lone \udc80 surrogate", "back\\slash\\", "\x85next"]


def two_materials():
    """A small mesh with two material slots (so OBJ groups faces by usemtl)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    n = v - v.mean(axis=0)
    m = Mesh(v, f, n / np.linalg.norm(n, axis=1, keepdims=True))
    m.face_attributes["material"] = np.array([0, 0, 1, 1])
    return m


@pytest.mark.parametrize("name", NAMES)
def test_printable_is_one_line_and_reversible(name):
    for kwargs in ({"also": "#\\"}, {"ascii": True}):
        out = printable(name, **kwargs)
        assert len(out.splitlines()) <= 1 and out.isprintable() or out == ""
        assert not out.endswith("\\")
        out.encode("utf-8")  # lone surrogates escaped too
        if kwargs.get("ascii"):
            assert out.isascii()
        assert unprintable(out) == name
    assert len(one_line(name).splitlines()) == 1


def test_obj_injection_adds_no_lines():
    mesh = two_materials()
    buf = io.BytesIO()
    meshio.write_obj(buf, mesh, material_names=[INJECTION, "b\nmtllib x.mtl"], object_name=INJECTION)
    lines = buf.getvalue().decode("utf-8").splitlines()
    tags = [line.split()[0] for line in lines if line.strip()]
    assert tags.count("v") == 4 and tags.count("f") == 4 and tags.count("vn") == 4
    assert tags.count("o") == 1 and tags.count("usemtl") == 2 and "mtllib" not in tags
    assert set(tags) == {"#", "o", "v", "vn", "usemtl", "f"}
    o = next(line for line in lines if line.startswith("o "))
    assert unprintable(o[2:]) == INJECTION
    back = meshio.read_obj(io.BytesIO(buf.getvalue()))
    np.testing.assert_array_equal(back.faces, mesh.faces)
    assert len(back.element_names) == 2


@pytest.mark.parametrize("binary", [True, False])
def test_ply_header_stays_ascii_with_any_material_name(binary):
    mesh = two_materials()
    buf = io.BytesIO()
    meshio.write_ply(buf, mesh, binary=binary, material_names=NAMES, comment="made\nby\x00me é")
    data = buf.getvalue()
    header = data[:data.index(b"end_header")].decode("ascii")  # strictly ASCII
    lines = header.splitlines()
    materials = [line for line in lines if line.startswith("comment material ")]
    assert len(materials) == len(NAMES)
    for i, line in enumerate(materials):
        assert unprintable(line.split(" ", 3)[3]) == NAMES[i]
    assert all(line.split()[0] in ("ply", "format", "comment", "element", "property") for line in lines)
    back = meshio.read_ply(io.BytesIO(data))
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_array_equal(back.face_attributes["material"], [0, 0, 1, 1])


def test_scene_json_output_escapes_names():
    d = {"name": INJECTION, "materials": [INJECTION, "名前"], "root": {"type": "ball", "name": "a\u2028b"}}
    text = dump_scene(read_scene(json.dumps(d)))
    assert text.isascii() and all(line.strip() for line in text.splitlines())
    back = read_scene(text)
    assert back.name == INJECTION and back.materials == [INJECTION, "名前"]
    assert back.model.root.name == "a\u2028b"


@pytest.mark.parametrize("writer", ["write_ply", "write_obj", "write_mesh"])
def test_mesh_writers_given_a_path_are_atomic(tmp_path, writer):
    target = tmp_path / ("out.ply" if writer != "write_obj" else "out.obj")
    target.write_bytes(b"precious")
    bad = two_materials()
    bad.vertices = np.zeros((4, 2))  # fails half-way through the writer
    with pytest.raises((IndexError, ValueError)):
        getattr(meshio, writer)(target, bad)
    assert target.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]
    getattr(meshio, writer)(target, two_materials())
    assert meshio.read_mesh(target).face_count == 4
