"""The ``.npz`` frame file of a bake cache: NumPy arrays in a deterministic zip.

One file per frame, ``frame_000012.npz`` (``frame_{frame:06d}.npz``) at the
top of the cache folder, read with ``numpy.load`` or :func:`read_frame`:

- ``vertices`` float32 (V, 3) positions
- ``faces`` int32 (F, 3) triangles, counter-clockwise seen from outside
- ``normals`` float32 (V, 3) unit outward normals from the field gradient
- ``vertex_<name>`` every per-vertex attribute of the mesh (``color`` (V, 4)
  RGBA, ``material``, ``element``, ``velocity`` (V, 3) in units per second,
  ``rest_position``, curvatures...), floats as float32, integers as int32
- ``face_<name>`` per-face attributes, e.g. ``face_material`` int32 (F,)
- ``meta`` uint8: the UTF-8 canonical JSON of the frame's metadata record

DEFLATE-compressed entries with fixed 1980-01-01 dates: equal data gives
equal bytes, whichever process wrote it. It needs nothing but NumPy (the
USD format needs ``pxr``), and the add-on's frame handler plays it back.
"""

import io
import json
import re
import zipfile

import numpy as np

from ..atomic import atomic_write
from ..errors import ModelError
from ..meshing.mesh import Mesh
from .tracks import canonical_json

NAME = "npz"
FILE_RE = re.compile(r"^frame_(-?\d+)\.npz$")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def frame_file(frame):
    """File name of a frame, relative to the cache folder: ``frame_000012.npz``."""
    return f"frame_{int(frame):06d}.npz"


def storable(a, name):
    """``a`` as float32 (floats) or int32 (integers, booleans), C-contiguous."""
    a = np.asarray(a)
    if a.dtype.kind == "f":
        return np.ascontiguousarray(a, dtype=np.float32)
    if a.dtype.kind in "iub":
        if a.size and (a.max() > np.iinfo(np.int32).max or a.min() < np.iinfo(np.int32).min):
            raise ModelError(name, "does not fit in int32")
        return np.ascontiguousarray(a, dtype=np.int32)
    raise ModelError(name, f"cannot store dtype {a.dtype} in a cache frame")


def frame_arrays(mesh, meta):
    """The named arrays of a frame file (see the module docs), sorted by name."""
    arrays = {
        "vertices": storable(np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3), "vertices"),
        "faces": storable(np.asarray(mesh.faces).reshape(-1, 3), "faces"),
    }
    if mesh.normals is not None:
        arrays["normals"] = storable(np.asarray(mesh.normals, dtype=np.float64).reshape(-1, 3), "normals")
    for name, a in mesh.vertex_attributes.items():
        arrays[f"vertex_{name}"] = storable(a, f"vertex_{name}")
    for name, a in mesh.face_attributes.items():
        arrays[f"face_{name}"] = storable(a, f"face_{name}")
    arrays["meta"] = np.frombuffer(canonical_json(meta).encode("utf-8"), dtype=np.uint8)
    return dict(sorted(arrays.items()))


def encode_frame(mesh, meta):
    """Bytes of a frame file (equal input, equal bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, a in frame_arrays(mesh, meta).items():
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3
            info.external_attr = 0o644 << 16
            npy = io.BytesIO()
            np.lib.format.write_array(npy, a, allow_pickle=False)
            z.writestr(info, npy.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=6)
    return buf.getvalue()


def write_frame(path, mesh, meta):
    """Write a frame file atomically; returns its bytes."""
    data = encode_frame(mesh, meta)
    atomic_write(path, data)
    return data


def _arrays(path):
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # BadZipFile, zlib.error, EOFError, ValueError...: all mean "damaged"
        raise ModelError("", f"{path}: not a readable frame file ({type(e).__name__}: {e})") from None


def _meta(arrays, path):
    try:
        meta = json.loads(bytes(arrays.pop("meta")).decode("utf-8"))
    except (KeyError, ValueError) as e:
        raise ModelError("", f"{path}: frame file without readable metadata ({e})") from None
    if not isinstance(meta, dict):
        raise ModelError("", f"{path}: frame metadata is not a record")
    return meta


def read_meta(path):
    """The metadata record of a frame file."""
    return _meta(_arrays(path), path)


def read_frame(path):
    """Read a frame file: ``(Mesh, meta)``; positions and normals as float64."""
    arrays = _arrays(path)
    meta = _meta(arrays, path)
    try:
        mesh = Mesh(
            vertices=arrays.pop("vertices").astype(np.float64).reshape(-1, 3),
            faces=arrays.pop("faces").astype(np.int64).reshape(-1, 3),
            normals=arrays.pop("normals").astype(np.float64) if "normals" in arrays else None,
            element_names=list(meta.get("element_names", [])),
            stats={"mesher": meta.get("mesher"), "voxel_size": meta.get("voxel_size"), "cached": True},
        )
    except (KeyError, ValueError) as e:
        raise ModelError("", f"{path}: frame file lacks its mesh ({e})") from None
    for k, a in arrays.items():
        if k.startswith("vertex_"):
            mesh.vertex_attributes[k[7:]] = a
        elif k.startswith("face_"):
            mesh.face_attributes[k[5:]] = a
    return mesh, meta
