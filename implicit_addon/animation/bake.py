"""Bake an animated scene to a per-frame mesh cache, and play it back.

:func:`bake` (``python -m implicit_addon bake SCENE.json --frames 1-48 --out
CACHE --jobs 4``, :mod:`implicit_addon.cli.bake`) meshes every frame of the
scene's animation (:mod:`.tracks`) and writes one file per frame: a USD layer
by default (:mod:`.usd_cache`, combined by ``bake.usda``), or a NumPy ``.npz``
(:mod:`.npz_frames`). Each frame depends only on the scene, the frame number
and the mesh settings, never on which process or in which order it was made,
so any split of a range (``--jobs``, chunks baked by separate machines into
one folder, ``blender -b`` workers, a Dask cluster with ``--scheduler``,
:mod:`.dask_runner`) gives byte-identical files.

The folder, its index and the verification of every frame on load are
:mod:`.cache`. Bad input is refused before anything is written: every
frame's scene is validated first (a track that drives a radius below zero
names the frame), a USD bake without ``pxr`` says what to install, and a
refused first frame (memory budget) removes the folder the bake created.
``include`` nodes are expanded relative to the scene file before baking.
"""


import hashlib
import math
import re
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ..choices import VELOCITY_CHOICES
from ..errors import ModelError
from ..meshing.polygonize import polygonize
from ..scene.readers import check_json_values, expand_includes, parse_json, read_source, scene_from_dict
from ..scene.schema import LoadLimits
from .cache import (  # noqa: F401  (the cache's public names, re-exported)
    CACHE_FORMAT,
    CACHE_VERSION,
    DEFAULT_FORMAT,
    ENGINE_FORMATS,
    FORMATS,
    INDEX,
    MARKER,
    SCENE,
    Cache,
    CacheFrameError,
    CacheWriter,
    FrameFiles,
    clear_cache,
    frame_file,
    frame_meta,
    is_cache_dir,
    require_format,
)
from .npz_frames import encode_frame, read_frame  # noqa: F401
from .tracks import Animation, canonical_json, scene_at
from .velocity import robust_velocity, surface_velocity

#: The limits of building one frame of a prepared scene (:func:`prepare`): its tree was
#: counted once against the load's node limit (``--max-nodes``), and tracks change values,
#: never the tree, so a frame is not counted again (the memory budget still applies).
FRAME_LIMITS = LoadLimits(max_nodes=2 ** 62)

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
    sc = scene_from_dict(scene, frame, limits=FRAME_LIMITS)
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
            return scene_from_dict(scene, f, limits=FRAME_LIMITS).model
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


# ----------------------------------------------------------------------
# Baking a scene file
# ----------------------------------------------------------------------
def bake_frame(scene, frame, settings):
    """Mesh one frame: ``(Mesh, frame scene hash)``; errors say the frame."""
    try:
        mesh = mesh_frame(scene, frame, settings)
    except ModelError as e:
        raise type(e)(e.path, _at_frame(e.message, frame)) from None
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
    scene, frame, settings, files = args
    try:
        # pxr first: its libraries' first import deadlocks against the JIT's background
        # import of numba (both load extension modules, one holding the GIL)
        require_format(files.frame_format)
        mesh, h = bake_frame(scene, frame, settings)
        return files.encode(frame, mesh, h)
    except ModelError as e:
        return ("error", e.path, e.message)


def prepare(scene, limits=None):
    """A scene dict (or file) ready to bake: parsed, includes expanded, validated.

    ``limits``: the :class:`~implicit_addon.scene.schema.LoadLimits` of the
    load (includes outside the scene's folder, the node limit, the file size).
    """
    base_dir = None
    if not isinstance(scene, dict):
        text, name = read_source(scene, limits)
        scene = parse_json(text)
        if name != "<string>":
            base_dir = Path(name).resolve().parent
    check_json_values(scene)
    # Include nodes name files relative to the scene file: expand them here, so
    # workers (and the frame hashes) see one self-contained tree whatever the
    # current directory.
    scene = expand_includes(scene, base_dir, limits)
    scene_from_dict(scene, limits=limits)  # validates the scene and its animation before anything is written
    return scene


def bake(scene, out, frames=None, jobs=1, settings=BakeSettings(), overwrite=False, progress=None,
         frame_format=DEFAULT_FORMAT, scheduler=None, chunk_size=1, before_frame=None, limits=None):
    """Bake frames of an animated scene into a cache folder.

    Parameters
    ----------
    scene : dict or path
        A scene dict (with its ``animation`` section) or a scene file.
    out : path
        Cache folder (created).
    frames : iterable of int or str, optional
        Frames or a spec (:func:`parse_frames`); default the animation's
        ``frame_start..frame_end``.
    jobs : int
        Worker processes on this machine (1 = in this process).
    settings : BakeSettings
    overwrite : bool
        Replace a cache of another scene, other settings or format in ``out``.
    progress : callable, optional
        Called with each finished frame's index entry.
    frame_format : {"usd", "npz"}
        Frame files (:mod:`.cache`).
    scheduler : str, optional
        A Dask scheduler address (``tcp://HOST:PORT``), or a
        ``distributed.Client``: mesh the frames on that cluster
        (:mod:`.dask_runner`) instead of ``jobs`` local processes.
    chunk_size : int
        Frames per Dask task.
    before_frame : callable, optional
        Called on the Dask worker with each frame number before it is meshed
        (instrumentation; tests kill a worker from it).
    limits : LoadLimits, optional
        What reading the scene file may do (:func:`prepare`).

    Returns
    -------
    Cache
    """
    scene = prepare(scene, limits)
    anim = Animation.of_scene(scene)
    frames = anim.frames if frames is None else parse_frames(frames)
    if not frames:
        raise ModelError("frames", "no frames to bake")
    jobs = int(jobs)
    if jobs < 1:
        raise ModelError("jobs", "must be >= 1")
    require_format(frame_format)
    runner = None
    if scheduler is not None:
        from . import dask_runner  # optional dependency, loaded only when asked for

        runner = dask_runner.connect(scheduler)
    # Every frame's scene must be valid before the first file is written: a
    # track that drives a radius below zero at frame 40 is bad input, not an
    # interrupted bake (building a frame's model is cheap next to meshing it).
    if "animation" in scene:
        for f in frames:
            scene_from_dict(scene, f, limits=FRAME_LIMITS)
    writer = CacheWriter(out, settings, anim.fps, source_hash=scene_hash(scene), overwrite=overwrite,
                         scene=scene, frame_format=frame_format)
    failed = True
    try:
        if runner is not None:
            runner.run(scene, frames, settings, writer, bake_frame, progress, chunk_size=chunk_size,
                       before_frame=before_frame)
        else:
            _run_local(scene, frames, jobs, settings, writer, progress)
        failed = False
    finally:
        # A refusal (memory budget) before any frame landed leaves nothing behind
        # in a folder this bake created (and that no other bake uses).
        writer.close(failed=failed)
        if runner is not None:
            runner.close()
    return Cache(writer.directory)


def _run_local(scene, frames, jobs, settings, writer, progress):
    """Mesh ``frames`` (in ``jobs`` processes) into ``writer``'s folder."""
    tasks = [(scene, f, settings, writer.files) for f in frames]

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
