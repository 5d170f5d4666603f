"""USD frame layers of a bake cache, combined by a top-level stage of value clips.

Layout (inside the cache folder)::

    bake.usda                  the stage to open: a Mesh /ImplicitModel whose time samples
                               come from one clip per frame (template value clips)
    manifest.usda              typed specs of every attribute the clips vary (no values)
    frames/frame.0001.usdc     one self-contained layer per frame, samples at time = frame

Each frame layer is written by whoever bakes that frame and by nobody
else; ``bake.usda`` and ``manifest.usda`` are pure functions of the cache
index (its frames and their attribute schemas), rewritten under the cache
lock as frames are recorded. So chunks of a range baked by separate
processes or machines combine without rewriting each other, and the files
are byte-identical however the range was split (USD's crate writer is
deterministic for equal input authored in a fixed order).

What a frame layer carries (all time-sampled at the frame, Z up, meters)::

    points            point3f[]     the vertices (model-local)
    faceVertexCounts  int[]         3 per triangle; topology changes every frame
    faceVertexIndices int[]
    normals           normal3f[]    per vertex (``vertex`` interpolation)
    velocities        vector3f[]    the engine's ``velocity``, units per second
    extent            float3[2]
    primvars:<name>   every other per-vertex attribute (``vertex``), and every
                      per-face attribute (``uniform``): floats as float[],
                      float2[], float3[], float4[], integers as int[]...;
                      ``color`` (RGBA) becomes ``primvars:Color`` color4f[]
                      (Blender's color attribute name) and ``primvars:displayColor``
                      color3f[] (what other USD tools show); the per-face
                      ``material`` becomes ``primvars:material_index`` (Blender's
                      attribute; Blender's Mesh Sequence Cache reads it every frame); the
                      texture coordinate ``uv`` also becomes ``primvars:st`` texCoord2f[]
                      (``faceVarying``, unwrapped across seams like Blender's ``UVMap``)

and, in ``customLayerData["implicit_modeling"]``, the frame's metadata
record (canonical JSON) that the cache verifies against its index.

Clips supply time samples, not metadata: the primvars' interpolation is
declared in ``bake.usda``. A frame missing from the folder is silent in
USD (the previous clip is held), which is why the cache's verification
compares the folder with the index and the range.

``pxr`` comes from Blender's bundled USD inside Blender (or bpy) and from
the ``usd-core`` package elsewhere (:func:`load_pxr`).
"""

import json
import math
import os
import sys
import uuid
from functools import reduce
from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..meshing.mesh import Mesh
from .npz_frames import storable
from .tracks import canonical_json

NAME = "usd"
PRIM = "/ImplicitModel"
TOP = "bake.usda"
MANIFEST = "manifest.usda"
FRAMES_DIR = "frames"
META_KEY = "implicit_modeling"
#: The usd-core release that matches Blender 5.0's bundled USD (0.25.08).
USD_CORE = "usd-core==25.8"

_pxr = None


def _blender_site_packages():
    """Blender's bundled site-packages (which holds its ``pxr``), when bpy is loaded as a module."""
    bpy = sys.modules.get("bpy")
    if bpy is None or not getattr(bpy, "__file__", None):
        return None
    for cand in sorted(Path(bpy.__file__).parent.glob("*/python/lib/python*/site-packages")):
        if (cand / "pxr").is_dir():
            return str(cand)
    return None


def load_pxr():
    """The ``pxr`` modules ``(Usd, UsdGeom, Sdf, Vt, Gf, Tf)``.

    Inside Blender its bundled USD (put first on ``sys.path`` when ``bpy``
    is loaded as a module); elsewhere the ``usd-core`` package.

    Load it before anything meshes in a process (``bake`` and its workers
    do, the add-on at registration): the first import of pxr's libraries can
    deadlock against another thread's first import of an extension module
    (the compiled kernels' background import of numba, :mod:`implicit_addon.jit`).

    Raises
    ------
    ModelError
        Neither is installed (the message says what to install).
    """
    global _pxr
    if _pxr is not None:
        return _pxr
    if "pxr" not in sys.modules:
        sp = _blender_site_packages()
        if sp is not None and sp not in sys.path:
            sys.path.insert(0, sp)
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt
    except ImportError:
        raise ModelError("format", f"USD caches need the usd-core package (pip install {USD_CORE}); "
                                   "or bake with --format npz") from None
    _pxr = (Usd, UsdGeom, Sdf, Vt, Gf, Tf)
    return _pxr


def available():
    """Whether ``pxr`` can be imported."""
    try:
        load_pxr()
    except ModelError:
        return False
    return True


def frame_file(frame):
    """Frame layer path relative to the cache folder: ``frames/frame.0012.usdc``.

    (Template value clips need ``basename.####.ext``.)
    """
    return f"{FRAMES_DIR}/frame.{int(frame):04d}.usdc"


# ----------------------------------------------------------------------
# engine attribute <-> USD attribute
# ----------------------------------------------------------------------
_FLOAT_TYPES = {1: "float[]", 2: "float2[]", 3: "float3[]", 4: "float4[]"}
_INT_TYPES = {1: "int[]", 2: "int2[]", 3: "int3[]", 4: "int4[]"}
_VT_OF_TYPE = {"float[]": "FloatArray", "float2[]": "Vec2fArray", "float3[]": "Vec3fArray",
               "float4[]": "Vec4fArray", "int[]": "IntArray", "int2[]": "Vec2iArray",
               "int3[]": "Vec3iArray", "int4[]": "Vec4iArray", "color3f[]": "Vec3fArray",
               "color4f[]": "Vec4fArray", "point3f[]": "Vec3fArray", "normal3f[]": "Vec3fArray",
               "vector3f[]": "Vec3fArray", "texCoord2f[]": "Vec2fArray"}
#: The engine's texture coordinate (a vertex attribute) and the USD primvar of its unwrapped corners.
UV_SOURCE, UV_PRIMVAR = "uv", "primvars:st"


def _primvar_name(name):
    """A USD identifier for an engine attribute name (invalid characters become ``_``)."""
    out = "".join(c if (c.isascii() and (c.isalnum() or c == "_")) else "_" for c in str(name))
    return out if out and not out[0].isdigit() else "_" + out


def _usd_attributes(mesh):
    """``{usd attribute name: (type name, interpolation or None, float32/int32 array)}``."""
    v = storable(np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3), "vertices")
    f = storable(np.asarray(mesh.faces).reshape(-1, 3), "faces")
    out = {
        "points": ("point3f[]", None, v),
        "faceVertexCounts": ("int[]", None, np.full(len(f), 3, dtype=np.int32)),
        "faceVertexIndices": ("int[]", None, f.ravel()),
    }
    if len(v):
        out["extent"] = ("float3[]", None, np.stack([v.min(axis=0), v.max(axis=0)]))
    if mesh.normals is not None and len(mesh.normals) == len(v):
        out["normals"] = ("normal3f[]", "vertex",
                          storable(np.asarray(mesh.normals, dtype=np.float64).reshape(-1, 3), "normals"))
    for domain, attrs, interp in (("vertex", mesh.vertex_attributes, "vertex"),
                                  ("face", mesh.face_attributes, "uniform")):
        for name, a in sorted(attrs.items()):
            a = storable(a, f"{domain}_{name}")
            a = a.reshape(len(a), -1) if a.ndim > 1 else a
            width = 1 if a.ndim == 1 else a.shape[1]
            if domain == "vertex" and name == "velocity" and width == 3:
                out["velocities"] = ("vector3f[]", None, a)
                continue
            if domain == "vertex" and name == "color" and width == 4 and a.dtype == np.float32:
                out["primvars:Color"] = ("color4f[]", interp, a)
                out["primvars:displayColor"] = ("color3f[]", interp, np.ascontiguousarray(a[:, :3]))
                continue
            if domain == "face" and name == "material":
                key = "primvars:material_index"
            else:
                key = f"primvars:{_primvar_name(name)}"
            types = _FLOAT_TYPES if a.dtype == np.float32 else _INT_TYPES
            if width not in types or key in out:
                continue  # no USD type for it (e.g. 5 components): the .npz format keeps everything
            out[key] = (types[width], interp, a)
    corner_uvs = getattr(mesh, "corner_uvs", None)
    st = corner_uvs(UV_SOURCE, dtype=np.float32) if corner_uvs is not None else None
    if st is not None:  # the texture coordinate unwrapped across seams, as a UV map per corner
        out[UV_PRIMVAR] = ("texCoord2f[]", "faceVarying", np.ascontiguousarray(st.reshape(-1, 2)))
    return dict(sorted(out.items()))


def schema_of(mesh):
    """``{attribute: [type name, interpolation]}`` of a frame (what the manifest and top declare)."""
    return {k: [t, i] for k, (t, i, _) in sorted(_usd_attributes(mesh).items())}


def _vt_array(vt, type_name, a):
    cls = getattr(vt, _VT_OF_TYPE[type_name])
    if a.size == 0:
        return cls()
    return cls.FromNumpy(np.ascontiguousarray(a))


def _stage_metadata(layer, start, end, fps):
    layer.startTimeCode, layer.endTimeCode = float(start), float(end)
    layer.timeCodesPerSecond = layer.framesPerSecond = float(fps)
    layer.pseudoRoot.SetInfo("upAxis", "Z")
    layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
    layer.defaultPrim = PRIM.strip("/")


def _export(layer, path):
    """Write ``layer`` to ``path`` through a temporary file renamed into place.

    A reader (Blender holding the old file) sees the old or the new file;
    ``Usd.Stage.CreateNew(path)`` would refuse while the file is open.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex}.tmp{path.suffix}")
    try:
        ok = layer.Export(str(tmp))
    except Exception as e:  # pxr raises Tf.ErrorException for an unwritable place
        ok = False
        err = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
    else:
        err = "write failed"
    if not ok:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise ModelError("", f"{path}: cannot write ({err})")
    try:
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise ModelError("", f"{path}: cannot write ({e.strerror or e})") from None


def _define_mesh(Sdf, layer, specifier="def"):
    prim = Sdf.CreatePrimInLayer(layer, PRIM)
    prim.specifier = Sdf.SpecifierDef if specifier == "def" else Sdf.SpecifierOver
    if specifier == "def":
        prim.typeName = "Mesh"
    return prim


def _attribute_spec(Sdf, prim, name, type_name, interp, variability=None):
    spec = Sdf.AttributeSpec(prim, name, Sdf.ValueTypeNames.Find(type_name),
                             variability if variability is not None else Sdf.VariabilityVarying)
    if interp is not None:
        spec.SetInfo("interpolation", interp)
    return spec


def write_frame(path, mesh, meta, fps):
    """Write one frame's layer (atomically) to ``path``; returns its bytes."""
    Usd, UsdGeom, Sdf, Vt, Gf, Tf = load_pxr()
    frame = float(meta["frame"])
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    _stage_metadata(layer, frame, frame, fps)
    layer.customLayerData = {META_KEY: canonical_json(meta)}
    prim = _define_mesh(Sdf, layer)
    sub = _attribute_spec(Sdf, prim, "subdivisionScheme", "token", None, Sdf.VariabilityUniform)
    sub.default = "none"
    for name, (type_name, interp, a) in _usd_attributes(mesh).items():
        spec = _attribute_spec(Sdf, prim, name, type_name, interp)
        layer.SetTimeSample(spec.path, frame, _vt_array(Vt, type_name, a))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    _export(layer, path)
    return Path(path).read_bytes()


def _open_layer(path):
    Usd, UsdGeom, Sdf, Vt, Gf, Tf = load_pxr()
    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
    except Exception as e:
        why = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise ModelError("", f"{path}: not a readable USD layer ({why})") from None
    if layer is None:
        raise ModelError("", f"{path}: not a readable USD layer")
    return layer


def _meta_of(layer, path):
    try:
        meta = json.loads(layer.customLayerData[META_KEY])
    except (KeyError, TypeError, ValueError):
        raise ModelError("", f"{path}: USD layer without the cache's frame metadata") from None
    if not isinstance(meta, dict):
        raise ModelError("", f"{path}: frame metadata is not a record")
    return meta


def read_meta(path):
    """The metadata record of a frame layer."""
    return _meta_of(_open_layer(path), path)


def read_frame(path):
    """Read a frame layer back into ``(Mesh, meta)`` (positions, normals float64)."""
    layer = _open_layer(path)
    meta = _meta_of(layer, path)
    frame = float(meta.get("frame", 0))
    prim = layer.GetPrimAtPath(PRIM)
    if prim is None:
        raise ModelError("", f"{path}: no {PRIM} mesh in the layer")

    def sample(spec):
        value = layer.QueryTimeSample(spec.path, frame)
        return None if value is None else np.asarray(value)

    arrays = {name: (spec, sample(spec)) for name, spec in prim.attributes.items()}
    try:
        v = arrays["points"][1].astype(np.float64).reshape(-1, 3)
        f = arrays["faceVertexIndices"][1].astype(np.int64).reshape(-1, 3)
    except (KeyError, AttributeError, ValueError) as e:
        raise ModelError("", f"{path}: the layer lacks its mesh ({e})") from None
    normals = arrays.get("normals", (None, None))[1]
    mesh = Mesh(vertices=v, faces=f, normals=None if normals is None else normals.astype(np.float64),
                element_names=list(meta.get("element_names", [])),
                stats={"mesher": meta.get("mesher"), "voxel_size": meta.get("voxel_size"), "cached": True})
    if arrays.get("velocities", (None, None))[1] is not None:
        mesh.vertex_attributes["velocity"] = arrays["velocities"][1]
    for name, (spec, a) in arrays.items():
        if not name.startswith("primvars:") or a is None or name in ("primvars:displayColor", UV_PRIMVAR):
            continue  # (derived from Color and uv)
        key = name[len("primvars:"):]
        if spec.GetInfo("interpolation") == "uniform":
            mesh.face_attributes["material" if key == "material_index" else key] = a
        else:
            mesh.vertex_attributes["color" if key == "Color" else key] = a
    return mesh, meta


# ----------------------------------------------------------------------
# the combining stage
# ----------------------------------------------------------------------
def clip_set(frames):
    """The value-clip dictionary of ``bake.usda`` for these frames.

    Template clips (``frames/frame.####.usdc`` from start to end by stride)
    when the frames are an arithmetic progression of non-negative numbers,
    else explicit clips (one asset per frame, active at its frame).
    """
    Usd, UsdGeom, Sdf, Vt, Gf, Tf = load_pxr()
    frames = sorted(int(f) for f in frames)
    steps = [b - a for a, b in zip(frames, frames[1:])]
    stride = reduce(math.gcd, steps) if steps else 1
    regular = frames[0] >= 0 and all(s == stride for s in steps)
    common = {"primPath": PRIM, "manifestAssetPath": Sdf.AssetPath(f"./{MANIFEST}")}
    if regular:
        return {**common, "templateAssetPath": f"./{FRAMES_DIR}/frame.####.usdc",
                "templateStartTime": float(frames[0]), "templateEndTime": float(frames[-1]),
                "templateStride": float(stride)}
    return {**common,
            "assetPaths": Sdf.AssetPathArray([f"./{frame_file(f)}" for f in frames]),
            "active": Vt.Vec2dArray([Gf.Vec2d(f, i) for i, f in enumerate(frames)]),
            "times": Vt.Vec2dArray([Gf.Vec2d(f, f) for f in frames])}


def union_schema(schemas):
    """One ``{attribute: [type, interpolation]}`` for all frames (first declaration wins)."""
    out = {}
    for s in schemas:
        for name, ti in sorted((s or {}).items()):
            out.setdefault(name, list(ti))
    return dict(sorted(out.items()))


def write_manifest(path, schema):
    """The clip manifest: a typed, value-less spec for every attribute the clips vary."""
    Usd, UsdGeom, Sdf, Vt, Gf, Tf = load_pxr()
    layer = Sdf.Layer.CreateAnonymous(".usda")
    prim = _define_mesh(Sdf, layer, specifier="over")
    for name, (type_name, _interp) in schema.items():
        _attribute_spec(Sdf, prim, name, type_name, None)
    _export(layer, path)


def write_top(path, frames, schema, fps):
    """``bake.usda``: the mesh prim, its primvars' interpolation, and the clip set."""
    Usd, UsdGeom, Sdf, Vt, Gf, Tf = load_pxr()
    layer = Sdf.Layer.CreateAnonymous(".usda")
    _stage_metadata(layer, min(frames), max(frames), fps)
    prim = _define_mesh(Sdf, layer)
    sub = _attribute_spec(Sdf, prim, "subdivisionScheme", "token", None, Sdf.VariabilityUniform)
    sub.default = "none"
    for name, (type_name, interp) in schema.items():
        if interp is not None:  # clips carry samples, never the interpolation
            _attribute_spec(Sdf, prim, name, type_name, interp)
    prim.SetInfo("clips", {"default": clip_set(frames)})
    _export(layer, path)


def combine(directory, frames, schemas, fps):
    """Rewrite ``manifest.usda`` and ``bake.usda`` for the recorded ``frames``."""
    if not frames:
        return
    schema = union_schema(schemas)
    write_manifest(Path(directory) / MANIFEST, schema)
    write_top(Path(directory) / TOP, frames, schema, fps)


def stage_samples(top, frames):
    """Vertex and face counts the composed stage gives at each frame (a check for tests and tools)."""
    Usd, UsdGeom, Sdf, Vt, Gf, Tf = load_pxr()
    stage = Usd.Stage.Open(str(top))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(PRIM))
    out = {}
    for f in frames:
        pts = mesh.GetPointsAttr().Get(float(f))
        counts = mesh.GetFaceVertexCountsAttr().Get(float(f))
        out[int(f)] = (0 if pts is None else len(pts), 0 if counts is None else len(counts))
    return out
