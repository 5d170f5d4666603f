r"""Mesh files: PLY (binary or ASCII) and Wavefront OBJ, written and read back.

Writers take a :class:`~.mesh.Mesh` and a binary file object, or a path
(written atomically with :func:`~implicit_addon.atomic.atomic_write`: on
any error the file is left as it was). Per-vertex normals are always written (PLY ``nx ny nz``, OBJ
``vn``); colors as PLY ``red green blue alpha`` (uchar) and as OBJ's
``v x y z r g b`` extension (both read by Blender's importers); the
dominant element's material slot as a PLY vertex/face ``material``
property and as OBJ ``usemtl`` groups.

Names (the OBJ object and ``usemtl`` names, PLY comments and material
names) are written through :func:`~implicit_addon.printable.printable`: a
control character or line break is escaped (``\x0a``), so a name can never
add a line of its own; a PLY header stays ASCII (other characters escaped as
``\u00e9``), an OBJ file is UTF-8 with ``#`` and ``\`` escaped (a comment,
a line continuation). :func:`~implicit_addon.printable.unprintable` reads
them back.

The readers exist for tests and round trips; they understand what the
writers write and ordinary triangle/polygon files.
"""

import io
import re
from pathlib import Path

import numpy as np

from ..atomic import atomic_write
from ..printable import printable
from .mesh import Mesh

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _open_for(target, func, *args, **kwargs):
    """``func(file, ...)`` on a binary file object, or on a path written atomically."""
    if isinstance(target, (str, Path)):
        out = []
        atomic_write(target, lambda f: out.append(func(f, *args, **kwargs)))
        return out[0]
    return func(target, *args, **kwargs)


def _vertex_columns(mesh, attributes):
    """``[(ply_name, ply_type, (V,) array)]`` for every vertex property."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    cols = [("x", "float", v[:, 0]), ("y", "float", v[:, 1]), ("z", "float", v[:, 2])]
    if mesh.normals is not None and len(mesh.normals) == len(v):
        n = np.asarray(mesh.normals, dtype=np.float64)
        cols += [("nx", "float", n[:, 0]), ("ny", "float", n[:, 1]), ("nz", "float", n[:, 2])]
    if not attributes:
        return cols
    for name, a in mesh.vertex_attributes.items():
        a = np.asarray(a)
        if len(a) != len(v) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
            continue
        if name == "color":
            c = np.clip(np.rint(np.asarray(a, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
            if c.shape[1] == 3:
                c = np.concatenate([c, np.full((len(c), 1), 255, np.uint8)], axis=1)
            cols += [(ch, "uchar", c[:, i]) for i, ch in enumerate(("red", "green", "blue", "alpha"))]
            continue
        kind = "int" if np.issubdtype(a.dtype, np.integer) else "float"
        if a.ndim == 1:
            cols.append((name, kind, a))
        elif a.ndim == 2:
            cols += [(f"{name}_{i}", kind, a[:, i]) for i in range(a.shape[1])]
    return cols


def write_ply(target, mesh, binary=True, attributes=True, comment="Implicit Modeling", material_names=()):
    """Write ``mesh`` as PLY to a path or binary file object.

    Parameters
    ----------
    target : str, Path or binary file
    mesh : Mesh
    binary : bool
        ``binary_little_endian`` (default) or ``ascii``.
    attributes : bool
        Also write colors, material slots and other vertex attributes.
    material_names : sequence of str
        Names of the material slots, recorded as ``comment material <slot> <name>``
        header lines (PLY has no material table).
    """
    return _open_for(target, _write_ply, mesh, binary, attributes, comment, material_names)


def _write_ply(f, mesh, binary, attributes, comment, material_names=()):
    cols = _vertex_columns(mesh, attributes)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    fmat = mesh.face_attributes.get("material") if attributes else None
    if fmat is not None and len(fmat) != len(faces):
        fmat = None
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0"]
    header += [f"comment {printable(line, ascii=True)}" for line in str(comment).splitlines() if line]
    if attributes:
        header += [f"comment material {i} {printable(n, ascii=True)}" for i, n in enumerate(material_names)]
    header.append(f"element vertex {len(mesh.vertices)}")
    header += [f"property {t} {name}" for name, t, _ in cols]
    header.append(f"element face {len(faces)}")
    header.append("property list uchar int vertex_indices")
    if fmat is not None:
        header.append("property int material")
    header.append("end_header")
    f.write(("\n".join(header) + "\n").encode("ascii"))
    if binary:
        vdt = np.dtype([(name, "<" + _PLY_TYPES[t]) for name, t, _ in cols])
        vrec = np.empty(len(mesh.vertices), dtype=vdt)
        for name, _, a in cols:
            vrec[name] = a
        f.write(vrec.tobytes())
        fdt = [("n", "u1"), ("v", "<i4", (3,))] + ([("material", "<i4")] if fmat is not None else [])
        frec = np.empty(len(faces), dtype=np.dtype(fdt))
        frec["n"] = 3
        frec["v"] = faces
        if fmat is not None:
            frec["material"] = fmat
        f.write(frec.tobytes())
    else:
        text = io.StringIO()
        if len(mesh.vertices):
            fmts = ["%.9g" if t == "float" else "%d" for _, t, _ in cols]
            table = np.empty((len(mesh.vertices), len(cols)), dtype=object)
            for j, (_, t, a) in enumerate(cols):
                table[:, j] = a.astype(np.float64) if t == "float" else a.astype(np.int64)
            np.savetxt(text, table, fmt=" ".join(fmts))
        if len(faces):
            ftable = np.column_stack([np.full(len(faces), 3), faces] + ([fmat] if fmat is not None else []))
            np.savetxt(text, ftable.astype(np.int64), fmt="%d")
        f.write(text.getvalue().encode("ascii"))


def write_obj(target, mesh, attributes=True, material_names=(), object_name="implicit"):
    """Write ``mesh`` as Wavefront OBJ (``v``, ``vn``, ``f a//a ...``).

    Vertex colors use the common ``v x y z r g b`` extension. With more than
    one material slot in ``mesh.face_attributes["material"]``, faces are
    grouped under ``usemtl`` with names from ``material_names`` (or
    ``slot<N>``).
    """
    return _open_for(target, _write_obj, mesh, attributes, material_names, object_name)


def _write_obj(f, mesh, attributes, material_names, object_name):
    v = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    out = io.StringIO()
    out.write("# Implicit Modeling\n")
    out.write(f"o {_obj_name(object_name or 'implicit')}\n")
    color = mesh.vertex_attributes.get("color") if attributes else None
    if color is not None and len(color) == len(v):
        np.savetxt(out, np.column_stack([v, np.asarray(color, dtype=np.float64)[:, :3]]),
                   fmt="v %.9g %.9g %.9g %.6g %.6g %.6g")
    elif len(v):
        np.savetxt(out, v, fmt="v %.9g %.9g %.9g")
    has_normals = mesh.normals is not None and len(mesh.normals) == len(v) and len(v) > 0
    if has_normals:
        np.savetxt(out, np.asarray(mesh.normals, dtype=np.float64), fmt="vn %.7g %.7g %.7g")
    fmt = "f %d//%d %d//%d %d//%d" if has_normals else "f %d %d %d"

    def emit(fs):
        if len(fs):
            idx = fs + 1
            np.savetxt(out, np.repeat(idx, 2, axis=1) if has_normals else idx, fmt=fmt)

    fmat = mesh.face_attributes.get("material") if attributes else None
    if fmat is not None and len(fmat) == len(faces) and len(np.unique(fmat)) > 1:
        fmat = np.asarray(fmat, dtype=np.int64)
        for slot in np.unique(fmat):
            name = material_names[slot] if 0 <= slot < len(material_names) else f"slot{slot}"
            out.write(f"usemtl {_obj_name(name)}\n")
            emit(faces[fmat == slot])
    else:
        emit(faces)
    f.write(out.getvalue().encode("utf-8"))


def _obj_name(name):
    """A name on one OBJ line: controls, ``#`` (a comment) and ``\\`` (a continuation) escaped."""
    return printable(name, also="#\\") or "_"


def write_mesh(target, mesh, fmt=None, **kwargs):
    """Write by format name (``"ply"``, ``"ply-ascii"``, ``"obj"``) or path suffix."""
    if fmt is None:
        fmt = mesh_format(target)
    binary = kwargs.pop("binary", True) and fmt != "ply-ascii"
    if fmt in ("ply", "ply-ascii"):
        kwargs.pop("object_name", None)
        return write_ply(target, mesh, binary=binary, **kwargs)
    if fmt == "obj":
        return write_obj(target, mesh, **kwargs)
    raise ValueError(f"unknown mesh format {fmt!r}")


MESH_SUFFIXES = {".ply": "ply", ".obj": "obj"}


def mesh_format(path):
    """``"ply"`` or ``"obj"`` from a file name; ValueError otherwise."""
    suffix = Path(str(path)).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"unsupported mesh file type {suffix or '(none)'!r} (use .ply or .obj)")
    return MESH_SUFFIXES[suffix]


# ----------------------------------------------------------------------
# Readers
# ----------------------------------------------------------------------
def read_ply(source):
    """Read a PLY file (ascii or binary) into a :class:`Mesh`.

    Polygons are fan-triangulated. Vertex properties other than position
    and normal land in ``vertex_attributes`` (colors as ``"color"`` (V, 4)
    floats in [0, 1]).
    """
    data = Path(source).read_bytes() if isinstance(source, (str, Path)) else source.read()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError("not a PLY file")
    body_start = data.index(b"\n", end) + 1
    header = data[:body_start].decode("utf-8", "replace").split("\n")
    fmt = None
    elements = []
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info", "end_header"):
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if parts[1] == "list":
                elements[-1][2].append((parts[4], "list", _PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]]))
            else:
                elements[-1][2].append((parts[2], "scalar", _PLY_TYPES[parts[1]], None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"unsupported PLY format {fmt!r}")
    tables = {}
    if fmt == "ascii":
        tokens = data[body_start:].split()
        pos = 0
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row = {}
                for pname, kind, _t, lt in props:
                    if kind == "list":
                        n = int(tokens[pos])
                        conv = int if lt[0] in "iu" else float
                        row[pname] = [conv(x) for x in tokens[pos + 1:pos + 1 + n]]
                        pos += 1 + n
                    else:
                        row[pname] = float(tokens[pos])
                        pos += 1
                rows.append(row)
            tables[name] = rows
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        pos = body_start
        for name, count, props in elements:
            rows = []
            if all(kind == "scalar" for _, kind, _, _ in props):
                dt = np.dtype([(p, order + t) for p, _, t, _ in props])
                rec = np.frombuffer(data, dtype=dt, count=count, offset=pos)
                pos += dt.itemsize * count
                tables[name] = rec
                continue
            for _ in range(count):
                row = {}
                for pname, kind, t, lt in props:
                    if kind == "list":
                        n = int(np.frombuffer(data, order + t, 1, pos)[0])
                        pos += np.dtype(t).itemsize
                        row[pname] = np.frombuffer(data, order + lt, n, pos).tolist()
                        pos += np.dtype(lt).itemsize * n
                    else:
                        row[pname] = np.frombuffer(data, order + t, 1, pos)[0].item()
                        pos += np.dtype(t).itemsize
                rows.append(row)
            tables[name] = rows
    return _mesh_from_tables(tables)


def _column(table, name):
    if isinstance(table, np.ndarray):
        return np.asarray(table[name], dtype=np.float64)
    return np.array([row[name] for row in table], dtype=np.float64)


def _names(table):
    if isinstance(table, np.ndarray):
        return list(table.dtype.names)
    return list(table[0]) if table else []


def _mesh_from_tables(tables):
    vt = tables.get("vertex", [])
    names = _names(vt)
    vertices = np.column_stack([_column(vt, c) for c in "xyz"]) if len(vt) else np.zeros((0, 3))
    normals = None
    if {"nx", "ny", "nz"} <= set(names):
        normals = np.column_stack([_column(vt, c) for c in ("nx", "ny", "nz")])
    attrs = {}
    if {"red", "green", "blue"} <= set(names):
        ch = ["red", "green", "blue"] + (["alpha"] if "alpha" in names else [])
        c = np.column_stack([_column(vt, n) for n in ch]) / 255.0
        if c.shape[1] == 3:
            c = np.column_stack([c, np.ones(len(c))])
        attrs["color"] = c
    for n in names:
        if n not in ("x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha"):
            attrs[n] = _column(vt, n)
    ft = tables.get("face", [])
    tris, fattrs = [], {}
    if isinstance(ft, np.ndarray):  # only scalar props: no faces list
        ft = []
    mats = []
    for row in ft:
        poly = row.get("vertex_indices", row.get("vertex_index", []))
        for i in range(1, len(poly) - 1):
            tris.append((poly[0], poly[i], poly[i + 1]))
            if "material" in row:
                mats.append(row["material"])
    if mats:
        fattrs["material"] = np.asarray(mats, dtype=np.int64)
    faces = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    return Mesh(vertices, faces, normals, attrs, fattrs)


def read_obj(source):
    """Read a Wavefront OBJ into a :class:`Mesh` (polygons fan-triangulated).

    Normals are returned per vertex when every face corner uses the normal
    with its vertex's index (as :func:`write_obj` writes); colors from
    ``v x y z r g b`` lines land in ``vertex_attributes["color"]``.
    """
    data = Path(source).read_bytes() if isinstance(source, (str, Path)) else source.read()
    text = data.decode("utf-8")
    verts, colors, vns, tris, corner_n, mats, names = [], [], [], [], [], [], {}
    current = 0
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        tag = parts[0]
        if tag == "v":
            verts.append([float(x) for x in parts[1:4]])
            if len(parts) >= 7:
                colors.append([float(x) for x in parts[4:7]])
        elif tag == "vn":
            vns.append([float(x) for x in parts[1:4]])
        elif tag == "usemtl":
            current = names.setdefault(parts[1] if len(parts) > 1 else "", len(names))
        elif tag == "f":
            vi, ni = [], []
            for c in parts[1:]:
                s = c.split("/")
                a = int(s[0])
                vi.append(a - 1 if a > 0 else len(verts) + a)
                if len(s) > 2 and s[2]:
                    b = int(s[2])
                    ni.append(b - 1 if b > 0 else len(vns) + b)
            for i in range(1, len(vi) - 1):
                tris.append((vi[0], vi[i], vi[i + 1]))
                mats.append(current)
                if ni:
                    corner_n.append((ni[0], ni[i], ni[i + 1]))
    vertices = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    normals = None
    if vns and len(corner_n) == len(tris) and np.array_equal(np.asarray(corner_n).reshape(-1, 3), faces):
        normals = np.asarray(vns, dtype=np.float64)
    attrs = {}
    if colors and len(colors) == len(verts):
        attrs["color"] = np.column_stack([np.asarray(colors), np.ones(len(colors))])
    fattrs = {"material": np.asarray(mats, dtype=np.int64)} if len(names) > 1 else {}
    mesh = Mesh(vertices, faces, normals, attrs, fattrs)
    mesh.element_names = list(names)
    return mesh


def read_mesh(path):
    """Read a ``.ply`` or ``.obj`` file by its suffix."""
    return read_ply(path) if mesh_format(path) == "ply" else read_obj(path)



def is_closed(faces):
    """True when every edge of the triangles is shared by exactly two faces
    with opposite orientation (a closed, consistently oriented surface)."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return False
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = int(f.max()) + 1
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    # Each directed edge must appear once, and its reverse once.
    if len(np.unique(key)) != len(key):
        return False
    return bool(np.all(np.isin(rev, key)))
