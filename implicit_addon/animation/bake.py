"""Bake an animated scene to a per-frame mesh cache, and play it back.

:func:`bake` (``python -m implicit_addon bake SCENE.json --frames 1-48 --out
CACHE --jobs 4``, :mod:`implicit_addon.cli.bake`) meshes every frame of the
scene's animation (:mod:`.tracks`) and writes one file per frame. Each frame
depends only on the scene, the frame number and the mesh settings, never on
which process or in which order it was made, so any split of a range
(``--jobs``, several machines baking chunks into one directory, ``blender -b``
workers) gives byte-identical files.

Cache format (version 1)
------------------------
A directory holding:

``index.json``
    ``{"format": "implicit-modeling-cache", "version": 1,
    "source_hash": sha256 of the whole scene file (animation included) or
    null, "settings": {voxel_size, resolution, mesher, adaptivity,
    velocity, velocity_dt}, "fps": frames per second of the velocities,
    "frames": [{"frame", "file", "scene_hash", "vertices", "faces",
    "sha256"}, ...]}`` sorted by frame; ``scene_hash`` is the sha256 of the
    frame's static scene (canonical JSON, :func:`.tracks.canonical_json`),
    so a player can tell a stale frame; ``sha256`` is the file's digest. No
    timestamps: the index is identical however the range was split.
``scene.json``
    The baked scene (CLI bakes).
``frame_000001.npz`` (``frame_{frame:06d}.npz``)
    A NumPy ``.npz`` (a zip of ``.npy`` arrays, DEFLATE-compressed, fixed
    1980-01-01 entry dates so that equal data gives equal bytes), read with
    ``numpy.load`` or :func:`read_frame`:

    - ``vertices`` float32 (V, 3) world-space positions
    - ``faces`` int32 (F, 3) triangles, counter-clockwise seen from outside
    - ``normals`` float32 (V, 3) unit outward normals from the field gradient
    - ``vertex_<name>`` per-vertex attributes: ``vertex_color`` float32
      (V, 4) RGBA, ``vertex_material`` int32 (V,), ``vertex_element`` int32
      (V,), ``vertex_velocity`` float32 (V, 3) in scene units **per
      second** at the index's ``fps`` (what Cycles reads; divide by fps for
      units per frame), curvatures when present
    - ``face_<name>`` per-face attributes, e.g. ``face_material`` int32 (F,)
    - ``meta`` uint8: UTF-8 JSON ``{"frame", "scene_hash", "settings",
      "fps", "element_names", "mesher", "voxel_size"}``

Frames are written atomically (temporary file, then rename) and the index
is updated under a lock after each frame, so an interrupted bake leaves a
valid cache of the frames it finished. Bad input is refused before anything
is written: every frame's scene is validated first (a track that drives a
radius below zero names the frame), and a refused first frame (memory
budget) removes the directory the bake created. ``include`` nodes are
expanded relative to the scene file before baking.
"""

import hashlib
import io
import json
import math
import os
import re
import time
import zipfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ..atomic import atomic_write
from ..choices import VELOCITY_CHOICES
from ..errors import ModelError
from ..meshing.mesh import Mesh
from ..meshing.polygonize import polygonize
from ..scene.readers import check_json_values, expand_includes, parse_json, read_source, scene_from_dict
from .tracks import Animation, canonical_json, scene_at
from .velocity import robust_velocity, surface_velocity

CACHE_FORMAT = "implicit-modeling-cache"
CACHE_VERSION = 1
INDEX = "index.json"
SCENE = "scene.json"
_FRAME_RE = re.compile(r"^frame_(-?\d+)\.npz$")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
#: Velocity settings of a bake (the velocity modes, or "none").
VELOCITY_MODES = VELOCITY_CHOICES.names()
#: Frames a single spec may expand to (catches ``1-100000000`` typos).
MAX_FRAMES = 100_000


# ----------------------------------------------------------------------
# Settings, frames, names
# ----------------------------------------------------------------------
@dataclass(frozen=True)
class BakeSettings:
    """What a frame's mesh depends on besides the scene and the frame.

    ``None`` fields fall back to the scene's own settings (``voxel_size``,
    ``resolution``, ``mesher``, ``adaptivity`` keys). ``velocity`` is a
    :mod:`.velocity` mode or ``"none"``; ``velocity_dt`` the central
    difference step in frames. ``budget_bytes`` only decides whether a
    frame is refused, so it is not part of the cache key.
    """

    voxel_size: float = None
    resolution: int = None
    mesher: str = None
    adaptivity: float = None
    velocity: str = "full"
    velocity_dt: float = 1e-2
    budget_bytes: int = None

    def __post_init__(self):
        if self.velocity not in VELOCITY_MODES:
            raise ModelError("velocity", f"must be one of {', '.join(VELOCITY_MODES)}, got {self.velocity!r}")
        if self.voxel_size is not None and self.resolution is not None:
            raise ModelError("resolution", "give either voxel_size or resolution, not both")
        if self.voxel_size is not None and not (self.voxel_size > 0 and math.isfinite(self.voxel_size)):
            raise ModelError("voxel_size", "must be > 0")
        if self.resolution is not None and not (int(self.resolution) == self.resolution >= 2):
            raise ModelError("resolution", "must be an integer >= 2")
        if not (self.velocity_dt > 0 and math.isfinite(self.velocity_dt)):
            raise ModelError("velocity_dt", "must be > 0")

    def key(self):
        """The settings that change the output (stored in the index)."""
        d = asdict(self)
        d.pop("budget_bytes")
        return d


def parse_frames(spec):
    """Frames of a spec like ``"1-48"``, ``"1-48:2"``, ``"1,5,10-12"`` (sorted, unique).

    Raises
    ------
    ModelError
        A malformed spec, an empty or reversed range, too many frames.
    """
    if isinstance(spec, (list, tuple, range)):
        frames = [int(f) for f in spec]
    else:
        frames = []
        for part in str(spec).split(","):
            m = re.fullmatch(r"\s*(-?\d+)\s*(?:-\s*(-?\d+)\s*)?(?::\s*(\d+)\s*)?", part)
            if not m:
                raise ModelError("frames", f"cannot read {part.strip()!r} (use e.g. 1-48, 1-48:2 or 1,5,9)")
            a = int(m.group(1))
            b = int(m.group(2)) if m.group(2) is not None else a
            step = int(m.group(3)) if m.group(3) is not None else 1
            if b < a:
                raise ModelError("frames", f"range {a}-{b} runs backwards")
            if step < 1:
                raise ModelError("frames", "step must be >= 1")
            if (b - a) // step + 1 + len(frames) > MAX_FRAMES:
                raise ModelError("frames", f"more than {MAX_FRAMES} frames")
            frames.extend(range(a, b + 1, step))
    if not frames:
        raise ModelError("frames", "no frames")
    return sorted(set(frames))


def frame_file(frame):
    """File name of a frame: ``frame_000012.npz``."""
    return f"frame_{int(frame):06d}.npz"


def scene_hash(scene):
    """sha256 hex digest of a scene dict's canonical JSON."""
    return hashlib.sha256(canonical_json(scene).encode("utf-8")).hexdigest()


# ----------------------------------------------------------------------
# One frame
# ----------------------------------------------------------------------
def _mesh_kwargs(scene, settings):
    kw = scene.mesh_settings()  # the scene's "attributes" groups, when it sets them
    if settings.voxel_size is not None or settings.resolution is not None:
        kw["voxel_size"], kw["resolution"] = settings.voxel_size, settings.resolution
    if kw.get("voxel_size") is None and kw.get("resolution") is None:
        kw["resolution"] = 64
    if settings.mesher is not None:
        kw["mesher"] = settings.mesher
    if settings.adaptivity is not None:
        kw["adaptivity"] = settings.adaptivity
    return kw


def mesh_frame(scene, frame, settings=BakeSettings()):
    """Mesh of ``scene`` (a scene dict, animation included) at ``frame``.

    Adds ``vertex_attributes["velocity"]`` (units per second at the
    animation's fps) unless ``settings.velocity == "none"``.
    """
    sc = scene_from_dict(scene, frame)
    mesh = polygonize(sc.model, budget_bytes=settings.budget_bytes, **_mesh_kwargs(sc, settings))
    if settings.velocity != "none" and len(mesh.vertices):
        fps = Animation.of_scene(scene).fps
        mesh.vertex_attributes["velocity"] = _frame_velocity(
            scene, frame, sc.model, mesh.vertices, settings, fps)
    return mesh


def _frame_velocity(scene, frame, model, points, settings, fps):
    """Velocity by differences in time (:func:`.velocity.robust_velocity`).

    One-sided where a neighbouring time is invalid.

    (A radius keyed down to zero makes the scene invalid just past that
    frame; the frame itself still gets a velocity.)
    """
    h = settings.velocity_dt / 2

    def at(f):
        try:
            return scene_from_dict(scene, f).model
        except ModelError:
            return None

    before, after = at(frame - h), at(frame + h)
    if before is None and after is None:
        return np.zeros((len(points), 3))
    if before is not None and after is not None:
        return robust_velocity(points, model, before, after, dt=settings.velocity_dt,
                               mode=settings.velocity, fps=fps)
    return surface_velocity(points, model, model if before is None else before,
                            model if after is None else after, dt=h, mode=settings.velocity, fps=fps)


def _float_or_int(a, name):
    a = np.asarray(a)
    if a.dtype.kind == "f":
        return np.ascontiguousarray(a, dtype=np.float32)
    if a.dtype.kind in "iub":
        if a.size and (a.max() > np.iinfo(np.int32).max or a.min() < np.iinfo(np.int32).min):
            raise ModelError(name, "does not fit in int32")
        return np.ascontiguousarray(a, dtype=np.int32)
    raise TypeError(f"{name}: cannot store dtype {a.dtype} in a cache frame")


def frame_arrays(mesh, meta):
    """The named arrays of a frame file (see the module docs), sorted by name."""
    arrays = {
        "vertices": _float_or_int(np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3), "vertices"),
        "faces": _float_or_int(np.asarray(mesh.faces).reshape(-1, 3), "faces"),
    }
    if mesh.normals is not None:
        normals = np.asarray(mesh.normals, dtype=np.float64).reshape(-1, 3)
        arrays["normals"] = _float_or_int(normals, "normals")
    for name, a in mesh.vertex_attributes.items():
        arrays[f"vertex_{name}"] = _float_or_int(a, f"vertex_{name}")
    for name, a in mesh.face_attributes.items():
        arrays[f"face_{name}"] = _float_or_int(a, f"face_{name}")
    arrays["meta"] = np.frombuffer(canonical_json(meta).encode("utf-8"), dtype=np.uint8)
    return dict(sorted(arrays.items()))


def encode_frame(mesh, meta):
    """Bytes of a frame file: a deterministic ``.npz`` (equal input, equal bytes)."""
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


def read_frame(path):
    """Read a frame file: ``(Mesh, meta)``; positions and normals as float64."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays.pop("meta")).decode("utf-8"))
    mesh = Mesh(
        vertices=arrays.pop("vertices").astype(np.float64),
        faces=arrays.pop("faces").astype(np.int64),
        normals=arrays.pop("normals").astype(np.float64) if "normals" in arrays else None,
        element_names=list(meta.get("element_names", [])),
        stats={"mesher": meta.get("mesher"), "voxel_size": meta.get("voxel_size"), "cached": True},
    )
    for k, a in arrays.items():
        if k.startswith("vertex_"):
            mesh.vertex_attributes[k[7:]] = a
        elif k.startswith("face_"):
            mesh.face_attributes[k[5:]] = a
    return mesh, meta


def frame_meta(frame, frame_scene_hash, settings, fps, mesh):
    """The ``meta`` record of a frame (deterministic: no timings)."""
    return {
        "frame": int(frame),
        "scene_hash": frame_scene_hash,
        "settings": settings.key(),
        "fps": fps,
        "element_names": list(mesh.element_names),
        "mesher": mesh.stats.get("mesher"),
        "voxel_size": _jsonable(mesh.stats.get("voxel_size")),
    }


def _jsonable(v):
    if v is None:
        return None
    if isinstance(v, (np.ndarray, list, tuple)):
        return [float(x) for x in np.asarray(v).ravel()]
    return float(v)


# ----------------------------------------------------------------------
# The cache directory
# ----------------------------------------------------------------------
class _Lock:
    """Cross-process lock: an exclusive ``.lock`` directory (atomic everywhere)."""

    def __init__(self, directory, timeout=120.0, stale=300.0):
        self.path = Path(directory) / ".lock"
        self.timeout, self.stale = timeout, stale

    def __enter__(self):
        start = time.monotonic()
        while True:
            try:
                os.mkdir(self.path)
                return self
            except FileExistsError:
                try:
                    if time.time() - self.path.stat().st_mtime > self.stale:
                        os.rmdir(self.path)  # left by a killed process
                        continue
                except OSError:
                    continue
                if time.monotonic() - start > self.timeout:
                    raise ModelError("", f"{self.path}: cache is locked by another bake") from None
                time.sleep(0.02)

    def __exit__(self, *exc):
        try:
            os.rmdir(self.path)
        except OSError:
            pass


def _index_text(index):
    return json.dumps(index, indent=1, sort_keys=True) + "\n"


class Cache:
    """A baked cache directory (read side).

    Parameters
    ----------
    directory : path
        The cache directory (holding ``index.json``).
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        p = self.directory / INDEX
        try:
            self.index = json.loads(p.read_text("utf-8"))
        except FileNotFoundError:
            raise ModelError("", f"{self.directory}: not a cache (no {INDEX})") from None
        except (OSError, ValueError) as e:
            raise ModelError("", f"{p}: unreadable cache index ({e})") from None
        if self.index.get("format") != CACHE_FORMAT:
            raise ModelError("", f"{p}: not an Implicit Modeling cache index")
        if int(self.index.get("version", 0)) > CACHE_VERSION:
            raise ModelError("", f"{p}: cache version {self.index['version']} is newer than this reader")
        self._entries = {int(e["frame"]): e for e in self.index.get("frames", [])}

    @classmethod
    def open(cls, directory):
        """The cache in ``directory``, or ``None`` when there is none."""
        try:
            return cls(directory)
        except ModelError:
            return None

    @property
    def frames(self):
        return sorted(self._entries)

    @property
    def fps(self):
        return float(self.index.get("fps") or Animation().fps)

    @property
    def settings(self):
        return dict(self.index.get("settings", {}))

    def __contains__(self, frame):
        f = float(frame)
        return f.is_integer() and int(f) in self._entries and self.path(int(f)).exists()

    def entry(self, frame):
        return self._entries[int(frame)]

    def path(self, frame):
        return self.directory / frame_file(frame)

    def is_current(self, frame, frame_scene_hash):
        """Whether ``frame`` is baked from a frame scene with this hash."""
        return frame in self and self.entry(frame).get("scene_hash") == frame_scene_hash

    def load(self, frame):
        """The :class:`Mesh` of a baked frame (KeyError when not baked)."""
        if frame not in self:
            raise KeyError(f"frame {frame} is not in the cache {self.directory}")
        return read_frame(self.path(int(float(frame))))[0]

    def verify(self, frame):
        """Whether the frame file's sha256 matches the index."""
        data = self.path(frame).read_bytes()
        return hashlib.sha256(data).hexdigest() == self.entry(frame)["sha256"]


def clear_cache(directory):
    """Delete a cache's files (index, scene, frames); other files are left alone.

    Returns the number of files removed; the directory itself is removed
    when it ends up empty.
    """
    d = Path(directory)
    if not d.is_dir():
        return 0
    removed = 0
    for p in d.iterdir():
        if p.name in (INDEX, SCENE) or _FRAME_RE.match(p.name) or (
                p.name.startswith(".frame_") and p.name.endswith(".tmp")):
            p.unlink()
            removed += 1
    try:
        (d / ".lock").rmdir()
    except OSError:
        pass
    try:
        d.rmdir()
    except OSError:
        pass
    return removed


class CacheWriter:
    """Writes frames into a cache directory and keeps its index current.

    Several writers (processes, machines sharing a disk) may fill one
    directory at once when they agree on ``source_hash`` and ``settings``.

    Parameters
    ----------
    directory : path
    settings : BakeSettings
    fps : float
        Frames per second the velocities are expressed at.
    source_hash : str, optional
        Identity of the source (the scene file's hash for CLI bakes).
    overwrite : bool
        Replace a cache made from another source or with other settings
        (otherwise that is refused).
    """

    def __init__(self, directory, settings, fps, source_hash=None, overwrite=False, scene=None):
        self.directory = Path(directory)
        self.settings = settings
        self.fps = float(fps)
        self.source_hash = source_hash
        if self.directory.exists() and not self.directory.is_dir():
            raise ModelError("", f"{self.directory}: exists and is not a directory")
        self.directory.mkdir(parents=True, exist_ok=True)
        with _Lock(self.directory):
            index = self._read_index()
            if index is None:
                foreign = [p.name for p in self.directory.iterdir()
                           if not (p.name in (INDEX, SCENE, ".lock") or _FRAME_RE.match(p.name)
                                   or p.name.startswith("."))]
                if foreign and not overwrite:
                    raise ModelError("", f"{self.directory}: not empty and not a cache "
                                         f"(holds {foreign[0]!r}); choose another directory")
                index = self._new_index()
            elif not self._compatible(index):
                if not overwrite:
                    raise ModelError("", f"{self.directory}: holds a cache of another scene or other "
                                         "settings; clear it first or use --overwrite")
                for p in self.directory.iterdir():
                    if _FRAME_RE.match(p.name):
                        p.unlink()
                index = self._new_index()
            atomic_write(self.directory / INDEX, _index_text(index).encode("utf-8"))
            if scene is not None:
                atomic_write(self.directory / SCENE, (canonical_json(scene) + "\n").encode("utf-8"))

    def _new_index(self):
        return {"format": CACHE_FORMAT, "version": CACHE_VERSION, "source_hash": self.source_hash,
                "settings": self.settings.key(), "fps": self.fps, "frames": []}

    def _compatible(self, index):
        return (index.get("format") == CACHE_FORMAT and index.get("source_hash") == self.source_hash
                and index.get("settings") == self.settings.key() and index.get("fps") == self.fps)

    def _read_index(self):
        try:
            return json.loads((self.directory / INDEX).read_text("utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return None  # a broken index is rebuilt

    def write(self, frame, mesh, frame_scene_hash):
        """Write one frame file and record it in the index; returns its entry."""
        meta = frame_meta(frame, frame_scene_hash, self.settings, self.fps, mesh)
        data = encode_frame(mesh, meta)
        atomic_write(self.directory / frame_file(frame), data)
        entry = {"frame": int(frame), "file": frame_file(frame), "scene_hash": frame_scene_hash,
                 "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
                 "sha256": hashlib.sha256(data).hexdigest()}
        self.record([entry])
        return entry

    def record(self, entries):
        """Add index entries (written by this or another process)."""
        with _Lock(self.directory):
            index = self._read_index() or self._new_index()
            if not self._compatible(index):
                raise ModelError("", f"{self.directory}: the cache was replaced by another bake meanwhile")
            by_frame = {int(e["frame"]): e for e in index["frames"]}
            for e in entries:
                by_frame[int(e["frame"])] = e
            index["frames"] = [by_frame[f] for f in sorted(by_frame)]
            atomic_write(self.directory / INDEX, _index_text(index).encode("utf-8"))


# ----------------------------------------------------------------------
# Baking a scene file
# ----------------------------------------------------------------------
def _bake_one(scene, frame, settings):
    """Mesh one frame and encode it (runs in worker processes)."""
    mesh = mesh_frame(scene, frame, settings)
    return mesh, scene_hash(scene_at(scene, frame))


def _at_frame(message, frame):
    """``message`` ending in ``(at frame N)`` exactly once (the scene loader may have said it)."""
    suffix = f"(at frame {float(frame):g})"
    return message if message.endswith(suffix) else f"{message} {suffix}"


def _worker(args):
    """Bake one frame into its file; returns its index entry or ``("error", path, message)``.

    Errors travel back as plain tuples: exceptions with extra constructor
    arguments do not survive the trip between processes.
    """
    scene, frame, settings, directory, fps = args
    try:
        mesh, h = _bake_one(scene, frame, settings)
    except ModelError as e:
        return ("error", e.path, _at_frame(e.message, frame))
    meta = frame_meta(frame, h, settings, fps, mesh)
    data = encode_frame(mesh, meta)
    atomic_write(Path(directory) / frame_file(frame), data)
    return {"frame": int(frame), "file": frame_file(frame), "scene_hash": h,
            "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
            "sha256": hashlib.sha256(data).hexdigest()}


def bake(scene, out, frames=None, jobs=1, settings=BakeSettings(), overwrite=False, progress=None):
    """Bake frames of an animated scene into a cache directory.

    Parameters
    ----------
    scene : dict or path
        A scene dict (with its ``animation`` section) or a scene file.
    out : path
        Cache directory (created).
    frames : iterable of int or str, optional
        Frames or a spec (:func:`parse_frames`); default the animation's
        ``frame_start..frame_end``.
    jobs : int
        Worker processes (1 = in this process).
    settings : BakeSettings
    overwrite : bool
        Replace a cache of another scene or other settings in ``out``.
    progress : callable, optional
        Called with each finished frame's index entry.

    Returns
    -------
    Cache
    """
    base_dir = None
    if not isinstance(scene, dict):
        text, name = read_source(scene)
        scene = parse_json(text)
        if name != "<string>":
            base_dir = Path(name).resolve().parent
    check_json_values(scene)
    # Include nodes name files relative to the scene file: expand them here, so
    # workers (and the frame hashes) see one self-contained tree whatever the
    # current directory.
    scene = expand_includes(scene, base_dir)
    scene_from_dict(scene)  # validates the scene and its animation before anything is written
    anim = Animation.of_scene(scene)
    frames = anim.frames if frames is None else parse_frames(frames)
    jobs = int(jobs)
    if jobs < 1:
        raise ModelError("jobs", "must be >= 1")
    # Every frame's scene must be valid before the first file is written: a
    # track that drives a radius below zero at frame 40 is bad input, not an
    # interrupted bake (building a frame's model is cheap next to meshing it).
    if "animation" in scene:
        for f in frames:
            scene_from_dict(scene, f)
    fresh = not Path(out).exists()
    writer = CacheWriter(out, settings, anim.fps, source_hash=scene_hash(scene), overwrite=overwrite,
                         scene=scene)
    try:
        _run_bake(scene, frames, jobs, settings, writer, anim.fps, progress)
    except ModelError:
        # A refusal (memory budget) before any frame landed leaves nothing behind
        # in a directory this bake created.
        if fresh and not Cache(writer.directory).frames:
            clear_cache(writer.directory)
        raise
    return Cache(writer.directory)


def _run_bake(scene, frames, jobs, settings, writer, fps, progress):
    """Mesh ``frames`` (in ``jobs`` processes) into ``writer``'s directory."""
    tasks = [(scene, f, settings, str(writer.directory), fps) for f in frames]

    def done(entry):
        if isinstance(entry, tuple):
            raise ModelError(entry[1], entry[2])
        writer.record([entry])
        if progress:
            progress(entry)

    if jobs == 1 or len(frames) == 1:
        for t in tasks:
            done(_worker(t))
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(frames)), mp_context=get_context("spawn")) as pool:
            try:
                for entry in pool.map(_worker, tasks):
                    done(entry)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
