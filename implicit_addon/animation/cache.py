"""The bake cache folder: its index, verified reads, writers that share it, clearing.

A cache folder holds

``.implicit_cache``
    The marker: ``{"format": "implicit-modeling-cache"}``. ``clear`` and
    ``--overwrite`` touch only folders that carry it (or a valid index).
``index.json``
    ``{"format": "implicit-modeling-cache", "version": 2, "frame_format":
    "usd" | "npz" | "abc", "source_hash": sha256 of the whole scene or
    null, "settings": {...}, "fps": ..., "frames": [{"frame", "file",
    "scene_hash", "vertices", "faces", "sha256", "schema"}, ...]}`` sorted by
    frame, no timestamps (identical however the range was split).
    ``scene_hash`` is the sha256 of the frame's static scene (canonical
    JSON), ``sha256`` the frame file's digest, ``schema`` the USD attributes
    of the frame. Version 1 indexes (``.npz`` caches) are read as ``npz``.
``scene.json``
    The baked scene (CLI bakes).
frame files
    One per frame, in the index's ``frame_format``
    (:mod:`.usd_cache` ``frames/frame.0001.usdc`` + ``bake.usda`` +
    ``manifest.usda``; :mod:`.npz_frames` ``frame_000001.npz``; Alembic
    ``frames/frame.0001.abc``, written by Blender's exporter).

Verification (:meth:`Cache.check`) on every load: the file exists, its
sha256 equals the index's (truncated, bit-flipped, swapped or forged files
fail here), it decodes, and its own metadata names the same frame, scene
hash, settings and source as the index. A bad frame is reported and the
caller meshes it live; a malformed index entry is skipped with a reason and
never blocks the other frames.

Writers (:class:`CacheWriter`, one per bake process) update the index under
:class:`.cache_lock.CacheLock` after each frame. An unreadable index is
rebuilt from the frame files that verify against their own metadata (never
silently dropped); a folder that is not a cache is refused; a bake's
clean-up after a failure only removes a folder it created and that no other
writer uses.
"""

import hashlib
import json
import os
import re
import uuid
from pathlib import Path

from ..atomic import atomic_write
from ..choices import CACHE_FORMAT_CHOICES
from ..errors import ModelError
from . import npz_frames, usd_cache
from .cache_lock import CacheLock
from .tracks import canonical_json

CACHE_FORMAT = "implicit-modeling-cache"
CACHE_VERSION = 2
INDEX = "index.json"
SCENE = "scene.json"
MARKER = ".implicit_cache"
#: Frame formats a cache may hold (the choice table's names) ...
FORMATS = CACHE_FORMAT_CHOICES.names()
#: ... and those the engine writes itself (Alembic needs Blender's exporter).
ENGINE_FORMATS = ("usd", "npz")
#: The format a bake writes unless told otherwise.
DEFAULT_FORMAT = "usd"
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_FRAME_FILE_RE = re.compile(r"^frame\.(-?\d+)\.(usdc|abc)$")
_WRITER_PREFIX = ".writer."


class CacheFrameError(ModelError):
    """A frame of a cache failed verification (missing, damaged, forged, stale metadata)."""

    def __init__(self, frame, message):
        self.frame = frame
        super().__init__("", message)


def frame_file(frame, frame_format="npz"):
    """A frame's file, relative to the cache folder."""
    if frame_format == "npz":
        return npz_frames.frame_file(frame)
    if frame_format == "usd":
        return usd_cache.frame_file(frame)
    if frame_format == "abc":
        return f"{usd_cache.FRAMES_DIR}/frame.{int(frame):04d}.abc"
    raise ModelError("format", f"must be one of {', '.join(FORMATS)}, got {frame_format!r}")


def require_format(frame_format):
    """Refuse an unknown format, or USD without ``pxr`` (before anything is written)."""
    frame_file(0, frame_format)
    if frame_format == "usd":
        usd_cache.load_pxr()


def read_frame_file(path, frame_format):
    """``(Mesh, meta)`` of a frame file (no index checks)."""
    if frame_format == "npz":
        return npz_frames.read_frame(path)
    if frame_format == "usd":
        return usd_cache.read_frame(path)
    raise ModelError("format", f"{frame_format} frames are read by Blender, not by the engine")


def read_frame_meta(path, frame_format):
    """A frame file's own metadata record, or ``None`` for formats without one (Alembic)."""
    if frame_format == "npz":
        return npz_frames.read_meta(path)
    if frame_format == "usd":
        return usd_cache.read_meta(path)
    return None


def _jsonable(v):
    if v is None:
        return None
    if hasattr(v, "ravel") or isinstance(v, (list, tuple)):
        return [float(x) for x in (v.ravel() if hasattr(v, "ravel") else v)]
    return float(v)


def frame_meta(frame, frame_scene_hash, settings, fps, mesh, source_hash=None):
    """The metadata record a frame file carries (deterministic: no timings)."""
    return {
        "frame": int(frame),
        "scene_hash": frame_scene_hash,
        "source_hash": source_hash,
        "settings": settings.key(),
        "fps": fps,
        "element_names": list(mesh.element_names),
        "mesher": mesh.stats.get("mesher"),
        "voxel_size": _jsonable(mesh.stats.get("voxel_size")),
    }


def index_text(index):
    return json.dumps(index, indent=1, sort_keys=True) + "\n"


def _entry_problem(e):
    """Why an index entry is malformed (``None`` when it is well formed)."""
    if not isinstance(e, dict):
        return "not a record"
    f = e.get("frame")
    if not isinstance(f, int) or isinstance(f, bool):
        return f"frame {f!r} is not an integer"
    file = e.get("file")
    if not isinstance(file, str) or not file or file.startswith(("/", "\\")) or ".." in Path(file).parts:
        return f"frame {f}: file {file!r} is not a path inside the cache"
    if not isinstance(e.get("sha256"), str) or not _HEX64.match(e["sha256"]):
        return f"frame {f}: no sha256"
    return None


def is_cache_dir(directory):
    """Whether ``directory`` carries the cache marker or an index of this format."""
    d = Path(directory)
    if (d / MARKER).is_file():
        return True
    try:
        return json.loads((d / INDEX).read_text("utf-8")).get("format") == CACHE_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


class Cache:
    """A baked cache folder (read side), verifying every frame it loads.

    Parameters
    ----------
    directory : path
        The cache folder (holding ``index.json``).

    Attributes
    ----------
    bad_entries : list of str
        Why malformed index entries were skipped.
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
        if not isinstance(self.index, dict) or self.index.get("format") != CACHE_FORMAT:
            raise ModelError("", f"{p}: not an Implicit Modeling cache index")
        try:
            version = int(self.index.get("version", 0))
        except (TypeError, ValueError):
            raise ModelError("", f"{p}: unreadable cache version {self.index.get('version')!r}") from None
        if version > CACHE_VERSION:
            raise ModelError("", f"{p}: cache version {version} is newer than this reader")
        self.frame_format = self.index.get("frame_format", "npz")
        if self.frame_format not in FORMATS:
            raise ModelError("", f"{p}: unknown frame format {self.frame_format!r}")
        self.bad_entries = []
        self._entries = {}
        frames = self.index.get("frames", [])
        for e in frames if isinstance(frames, list) else []:
            problem = _entry_problem(e)
            if problem is None:
                self._entries[e["frame"]] = e
            else:
                self.bad_entries.append(problem)
        self._checked = {}

    @classmethod
    def open(cls, directory):
        """The cache in ``directory``, or ``None`` when there is none (or it is unreadable)."""
        try:
            return cls(directory)
        except ModelError:
            return None

    @property
    def frames(self):
        """Frames with a well-formed index entry (their files are checked on load)."""
        return sorted(self._entries)

    @property
    def fps(self):
        try:
            return float(self.index.get("fps") or 24.0)
        except (TypeError, ValueError):
            return 24.0

    @property
    def settings(self):
        s = self.index.get("settings", {})
        return dict(s) if isinstance(s, dict) else {}

    @property
    def source_hash(self):
        return self.index.get("source_hash")

    @property
    def top(self):
        """The file a player opens: ``bake.usda`` (USD), the first frame file (Alembic), else ``None``."""
        if self.frame_format == "usd":
            return self.directory / usd_cache.TOP
        if self.frame_format == "abc" and self.frames:
            return self.path(self.frames[0])
        return None

    def __contains__(self, frame):
        f = float(frame)
        return f.is_integer() and int(f) in self._entries and self.path(int(f)).exists()

    def entry(self, frame):
        return self._entries[int(frame)]

    def path(self, frame):
        e = self._entries.get(int(frame))
        rel = e["file"] if e is not None else frame_file(frame, self.frame_format)
        return self.directory / rel

    def is_current(self, frame, frame_scene_hash):
        """Whether ``frame`` is recorded as baked from a frame scene with this hash (index only)."""
        return frame in self and self.entry(frame).get("scene_hash") == frame_scene_hash

    def check(self, frame):
        """``None`` when ``frame``'s file verifies against the index, else what is wrong (one line).

        Results are remembered per file state (size, modification time).
        """
        f = int(frame)
        e = self._entries.get(f)
        if e is None:
            return f"frame {f} is not in the cache {self.directory}"
        p = self.directory / e["file"]
        try:
            st = p.stat()
        except OSError:
            return f"frame {f}: {p} is missing"
        key = (st.st_size, st.st_mtime_ns, st.st_ino)
        hit = self._checked.get(f)
        if hit is not None and hit[0] == key:
            return hit[1]
        problem = self._check_file(f, e, p)
        self._checked[f] = (key, problem)
        return problem

    def _check_file(self, f, e, p):
        try:
            data = p.read_bytes()
        except OSError as err:
            return f"frame {f}: {p} is unreadable ({err.strerror or err})"
        if hashlib.sha256(data).hexdigest() != e["sha256"]:
            return (f"frame {f}: {p.name} does not match the cache index (changed, truncated or "
                    "replaced after the bake)")
        if self.frame_format == "abc":
            return None  # no metadata inside Alembic files: the digest is the check
        try:
            meta = read_frame_meta(p, self.frame_format)
        except ModelError as err:
            return f"frame {f}: {err.message}"
        expected = {"frame": f, "scene_hash": e.get("scene_hash"), "settings": self.settings,
                    "fps": self.index.get("fps")}
        for k, v in expected.items():
            if meta.get(k) != v:
                return f"frame {f}: {p.name} holds {k} {meta.get(k)!r}, the index says {v!r}"
        if "source_hash" in meta and meta["source_hash"] != self.source_hash:
            return f"frame {f}: {p.name} was baked from another scene than the index's"
        return None

    def verify(self, frame):
        """Whether the frame's file verifies (see :meth:`check`)."""
        return self.check(frame) is None

    def load(self, frame):
        """The verified :class:`Mesh` of a baked frame.

        Raises
        ------
        KeyError
            The frame is not in the index.
        CacheFrameError
            Its file is missing, damaged or does not match the index.
        """
        f = float(frame)
        if not f.is_integer() or int(f) not in self._entries:
            raise KeyError(f"frame {frame} is not in the cache {self.directory}")
        problem = self.check(int(f))
        if problem is not None:
            raise CacheFrameError(int(f), problem)
        try:
            return read_frame_file(self.path(int(f)), self.frame_format)[0]
        except ModelError as e:
            raise CacheFrameError(int(f), f"frame {int(f)}: {e.message}") from None

    def problems(self, frames=None):
        """``{frame: problem}`` over ``frames`` (default: the indexed ones), missing frames included."""
        frames = self.frames if frames is None else [int(f) for f in frames]
        out = {f: self.check(f) for f in frames}
        return {f: p for f, p in out.items() if p is not None}


def _cache_files(d):
    """Every file a cache of any format may own in ``d`` (relative paths), temp files included."""
    out = []
    for p in d.iterdir():
        n = p.name
        if n in (INDEX, SCENE, MARKER, usd_cache.TOP, usd_cache.MANIFEST) or npz_frames.FILE_RE.match(n) or (
                n.startswith(".") and n.endswith((".tmp", ".tmp.usda", ".tmp.usdc"))) or n.startswith(
                _WRITER_PREFIX):
            out.append(p)
    frames_dir = d / usd_cache.FRAMES_DIR
    if frames_dir.is_dir():
        for p in frames_dir.iterdir():
            if _FRAME_FILE_RE.match(p.name) or (p.name.startswith(".") and ".tmp" in p.name):
                out.append(p)
    return out


def clear_cache(directory):
    """Delete a cache's files (index, scene, frames, stages, marker); other files are left alone.

    Returns the number of files removed (0 when there is no folder); the
    folder itself is removed when it ends up empty.

    Raises
    ------
    ModelError
        ``directory`` is not a cache (no marker, no cache index): nothing is deleted.
    """
    d = Path(directory)
    if not d.exists():
        return 0
    if not d.is_dir():
        raise ModelError("", f"{d}: not a folder")
    if not is_cache_dir(d):
        raise ModelError("", f"{d}: not an Implicit Modeling cache (no {MARKER} or cache {INDEX}); "
                             "nothing deleted")
    removed = 0
    with CacheLock(d):
        for p in _cache_files(d):
            try:
                p.unlink()
                removed += 1
            except FileNotFoundError:
                pass
            except OSError as e:
                raise ModelError("", f"{p}: cannot delete ({e.strerror or e})") from None
    for p in (d / usd_cache.FRAMES_DIR, d):
        try:
            p.rmdir()
        except OSError:
            pass
    return removed


class FrameFiles:
    """Makes the frame files of one cache (picklable: what a worker process needs).

    Parameters are those of :class:`CacheWriter`.
    """

    def __init__(self, directory, settings, fps, source_hash, frame_format):
        self.directory = Path(directory)
        self.settings, self.fps = settings, float(fps)
        self.source_hash, self.frame_format = source_hash, frame_format

    def meta(self, frame, frame_scene_hash, mesh):
        """The metadata record a frame file carries."""
        return frame_meta(frame, frame_scene_hash, self.settings, self.fps, mesh, self.source_hash)

    def entry(self, frame, frame_scene_hash, mesh, data):
        """The index entry of a frame file holding ``data``."""
        e = {"frame": int(frame), "file": frame_file(frame, self.frame_format),
             "scene_hash": frame_scene_hash, "vertices": int(len(mesh.vertices)),
             "faces": int(len(mesh.faces)), "sha256": hashlib.sha256(data).hexdigest()}
        if self.frame_format == "usd":
            e["schema"] = usd_cache.schema_of(mesh)
        return e

    def encode(self, frame, mesh, frame_scene_hash):
        """Write one frame's file (atomically); returns its index entry (not yet recorded)."""
        path = self.directory / frame_file(frame, self.frame_format)
        meta = self.meta(frame, frame_scene_hash, mesh)
        try:
            if self.frame_format == "npz":
                data = npz_frames.write_frame(path, mesh, meta)
            elif self.frame_format == "usd":
                data = usd_cache.write_frame(path, mesh, meta, self.fps)
            else:
                raise ModelError("format", "Alembic frames are written by Blender (CacheWriter.write_file)")
        except OSError as e:
            raise ModelError("", f"{path}: cannot write ({e.strerror or e})") from None
        return self.entry(frame, frame_scene_hash, mesh, data)


class CacheWriter:
    """Writes frames into a cache folder and keeps its index (and USD stage) current.

    Several writers (processes, machines sharing a disk) may fill one folder
    at once when they agree on format, ``source_hash`` and ``settings``.

    Parameters
    ----------
    directory : path
    settings : BakeSettings
    fps : float
        Frames per second the velocities are expressed at.
    source_hash : str, optional
        Identity of the source (the scene file's hash for CLI bakes).
    overwrite : bool
        Replace a cache made from another source, with other settings or in
        another format (otherwise that is refused).
    scene : dict, optional
        Written to ``scene.json``.
    frame_format : str
        ``"usd"``, ``"npz"`` or ``"abc"`` (frames written by the caller,
        :meth:`write_file`).
    """

    def __init__(self, directory, settings, fps, source_hash=None, overwrite=False, scene=None,
                 frame_format=DEFAULT_FORMAT):
        self.directory = Path(directory)
        self.settings = settings
        self.fps = float(fps)
        self.source_hash = source_hash
        self.frame_format = frame_format
        require_format(frame_format)
        self.files = FrameFiles(self.directory, settings, fps, source_hash, frame_format)
        self.created = False
        self._token = uuid.uuid4().hex
        if self.directory.exists() and not self.directory.is_dir():
            raise ModelError("", f"{self.directory}: exists and is not a folder")
        try:
            if not self.directory.exists():
                self.directory.mkdir(parents=True)
                self.created = True
            self._presence = self.directory / f"{_WRITER_PREFIX}{self._token}"
            self._presence.write_bytes(b"")
        except FileExistsError:
            self._presence = self.directory / f"{_WRITER_PREFIX}{self._token}"
            self._presence.write_bytes(b"")
        except OSError as e:
            raise ModelError("", f"{self.directory}: cannot write the cache folder "
                                 f"({e.strerror or e})") from None
        try:
            with CacheLock(self.directory):
                index = self._read_index()
                if index is None:
                    index = self._adopt_or_refuse(overwrite)
                elif not self._compatible(index):
                    if not overwrite:
                        raise ModelError("", f"{self.directory}: holds a cache of another scene, other "
                                             "settings or another format; clear it first or use --overwrite")
                    self._remove_frames()
                    index = self._new_index()
                self._write(MARKER, (json.dumps({"format": CACHE_FORMAT}) + "\n").encode("utf-8"))
                self._write(INDEX, index_text(index).encode("utf-8"))
                if scene is not None:
                    self._write(SCENE, (canonical_json(scene) + "\n").encode("utf-8"))
        except BaseException:
            self.close(failed=True)
            raise

    # -- index ---------------------------------------------------------
    def _new_index(self):
        return {"format": CACHE_FORMAT, "version": CACHE_VERSION, "frame_format": self.frame_format,
                "source_hash": self.source_hash, "settings": self.settings.key(), "fps": self.fps,
                "frames": []}

    def _compatible(self, index):
        return (index.get("format") == CACHE_FORMAT and index.get("frame_format", "npz") == self.frame_format
                and index.get("source_hash") == self.source_hash
                and index.get("settings") == self.settings.key() and index.get("fps") == self.fps)

    def _read_index(self):
        """The index, or ``None`` when there is none or it cannot be read (then rebuilt)."""
        try:
            index = json.loads((self.directory / INDEX).read_text("utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(index, dict) or index.get("format") != CACHE_FORMAT or not isinstance(
                index.get("frames"), list):
            return None
        return index

    def _adopt_or_refuse(self, overwrite):
        """A new index for a folder without a readable one: empty, or rebuilt from its frames."""
        d = self.directory
        mine = {p.resolve() for p in _cache_files(d)}
        foreign = [p.name for p in d.iterdir() if p.resolve() not in mine and not p.name.startswith(".")
                   and p.name != usd_cache.FRAMES_DIR]
        if foreign and not (d / MARKER).is_file() and not overwrite:
            raise ModelError("", f"{d}: not empty and not a cache (holds {sorted(foreign)[0]!r}); "
                                 "choose another folder")
        index = self._new_index()
        if any(p.parent.name == usd_cache.FRAMES_DIR or npz_frames.FILE_RE.match(p.name)
               for p in _cache_files(d) if not p.name.startswith(".")):
            index["frames"] = self._rebuild_entries()
        return index

    def _rebuild_entries(self):
        """Index entries of the frame files in the folder that verify against their own metadata."""
        if self.frame_format == "abc":
            frames = [p for p in _cache_files(self.directory) if _FRAME_FILE_RE.match(p.name)]
            if frames:
                raise ModelError("", f"{self.directory / INDEX} is unreadable and Alembic frames carry no "
                                     "metadata to rebuild it from; clear the cache and bake again")
            return []
        entries = []
        for p in sorted(_cache_files(self.directory)):
            if not (npz_frames.FILE_RE.match(p.name) if self.frame_format == "npz"
                    else _FRAME_FILE_RE.match(p.name) and p.suffix == ".usdc"):
                continue
            try:
                mesh, meta = read_frame_file(p, self.frame_format)
            except ModelError:
                continue  # damaged: it will be baked again
            f = meta.get("frame")
            rel = p.relative_to(self.directory).as_posix()
            if (not isinstance(f, int) or rel != frame_file(f, self.frame_format)
                    or meta.get("settings") != self.settings.key() or meta.get("fps") != self.fps
                    or meta.get("source_hash", self.source_hash) != self.source_hash):
                continue
            entries.append(self._entry(f, meta["scene_hash"], mesh, p.read_bytes()))
        return entries

    def _remove_frames(self):
        for p in _cache_files(self.directory):
            if p.name in (INDEX, MARKER, SCENE) or p.name.startswith(".") or p == self._presence:
                continue
            try:
                p.unlink()
            except OSError:
                pass

    def _write(self, rel, data):
        try:
            atomic_write(self.directory / rel, data)
        except OSError as e:
            raise ModelError("", f"{self.directory / rel}: cannot write ({e.strerror or e})") from None

    # -- frames --------------------------------------------------------
    def _entry(self, frame, frame_scene_hash, mesh, data):
        return self.files.entry(frame, frame_scene_hash, mesh, data)

    def encode(self, frame, mesh, frame_scene_hash):
        """Write one frame's file (atomically); returns its index entry (not yet recorded)."""
        return self.files.encode(frame, mesh, frame_scene_hash)

    def write(self, frame, mesh, frame_scene_hash):
        """Write one frame file and record it in the index; returns its entry."""
        entry = self.encode(frame, mesh, frame_scene_hash)
        self.record([entry])
        return entry

    def write_file(self, frame, mesh, frame_scene_hash, write):
        """Record a frame whose file ``write(path)`` makes (Blender's Alembic exporter)."""
        path = self.directory / frame_file(frame, self.frame_format)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{self._token}.tmp{path.suffix}")
        try:
            write(tmp)
            data = tmp.read_bytes()
            os.replace(tmp, path)
        except OSError as e:
            raise ModelError("", f"{path}: cannot write ({e.strerror or e})") from None
        finally:
            try:
                tmp.unlink()
            except OSError:
                pass
        entry = self._entry(frame, frame_scene_hash, mesh, data)
        self.record([entry])
        return entry

    def record(self, entries):
        """Add index entries (written by this or another process); rewrites the USD stage."""
        with CacheLock(self.directory):
            index = self._read_index()
            if index is None:  # deleted or damaged meanwhile: rebuild, never drop frames
                index = self._new_index()
                index["frames"] = self._rebuild_entries()
            if not self._compatible(index):
                raise ModelError("", f"{self.directory}: the cache was replaced by another bake meanwhile")
            by_frame = {}
            for e in index["frames"]:
                if _entry_problem(e) is None:
                    by_frame[e["frame"]] = e
            for e in entries:
                by_frame[int(e["frame"])] = e
            index["frames"] = [by_frame[f] for f in sorted(by_frame)]
            if self.frame_format == "usd":
                usd_cache.combine(self.directory, sorted(by_frame),
                                  [e.get("schema") for e in index["frames"]], self.fps)
            self._write(INDEX, index_text(index).encode("utf-8"))

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        self.close(failed=exc_type is not None)

    def close(self, failed=False):
        """End this writer; after a failure, remove a folder it created that holds no frames.

        Only when no other writer is registered in the folder (``.writer.*``):
        a concurrent bake's index and files are never deleted.
        """
        presence = getattr(self, "_presence", None)
        if presence is not None:
            try:
                presence.unlink()
            except OSError:
                pass
        if not (failed and self.created) or not self.directory.is_dir():
            return
        try:
            with CacheLock(self.directory):
                others = [p for p in self.directory.iterdir() if p.name.startswith(_WRITER_PREFIX)]
                index = self._read_index()
                if others or (index is not None and index["frames"]):
                    return
                frames_dir = self.directory / usd_cache.FRAMES_DIR
                if frames_dir.is_dir() and not any(frames_dir.iterdir()):
                    frames_dir.rmdir()
                leftovers = [p for p in self.directory.iterdir()
                             if p.name not in (INDEX, SCENE, MARKER, ".lock")]
                if leftovers:
                    return
                for n in (INDEX, SCENE, MARKER):
                    try:
                        (self.directory / n).unlink()
                    except OSError:
                        pass
        except ModelError:
            return
        try:
            self.directory.rmdir()
        except OSError:
            pass
