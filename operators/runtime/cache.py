"""Where a model's bake cache lives, opening it once per index version, and native playback.

Folder
    ``<Cache Folder>/<cache id>/`` (default ``//implicit_cache/`` beside the
    .blend). The cache id is stored on the model (``implicit_cache.cache_id``,
    set by its first bake: its clean name plus 8 hex digits of its exact
    name's digest), so models named "A.001", "A_001" and "A 001" never share a
    folder, farm workers opening one .blend agree on it, and a rename keeps
    the folder. A duplicate (Shift+D) that copied the id gets its own at its
    first bake.
Native playback
    A USD or Alembic bake is played by Blender's own *Mesh Sequence Cache*
    modifier (:data:`MODIFIER`, first in the stack) reading ``bake.usda``
    (or the per-frame ``frame.####.abc`` sequence) through a relative path.
    The .blend therefore renders every frame's own mesh where the add-on is
    not installed (a farm node, a colleague). Where it is, the frame handler
    (:mod:`.frames`) verifies each frame against the cache index and turns
    the modifier off for a frame that is stale, missing or damaged, meshing
    it live instead. Clearing the bake removes the modifier and its cache
    file datablock.
"""

import hashlib
import os
import sys
import uuid

import bpy

from ...implicit_addon.animation import bake as engine_bake
from ...implicit_addon.animation import usd_cache
from ...implicit_addon.choices import CACHE_FORMAT_CHOICES
from ..properties import CACHE_ROOT
from .state import STATE

#: Name of the Mesh Sequence Cache modifier that plays a bake.
MODIFIER = "Implicit Bake"
_READ_DATA = {"VERT", "POLY", "UV", "COLOR", "ATTRIBUTES"}
#: The object (and mesh) an Alembic frame file holds (:mod:`..ops.alembic_frame`).
ALEMBIC_OBJECT = "IMPLICIT_bake_frame"


def frame_format(model):
    """The engine frame format of the model's chosen bake format (``"usd"``, ``"abc"``, ``"npz"``)."""
    return CACHE_FORMAT_CHOICES.name_of(model.implicit_cache.format)


def cache_root(model):
    root = model.implicit_cache.directory or CACHE_ROOT
    if root.startswith("//") and not bpy.data.filepath:
        return None
    return bpy.path.abspath(root.rstrip("/\\") + "/")


def cache_dir(model):
    """Absolute cache folder of ``model``, or ``None`` (unsaved file with a relative folder, never baked)."""
    root = cache_root(model)
    cid = model.implicit_cache.cache_id
    if root is None or not cid:
        return None
    return os.path.join(root, cid)


def _held_by_another(model, cid):
    return any(o is not model and getattr(o, "implicit_cache", None) is not None
               and o.implicit_cache.cache_id == cid for o in bpy.data.objects)


def ensure_cache_id(model):
    """Give ``model`` a cache id of its own (kept while no other object holds the same).

    A new id is the clean name plus 8 hex digits of the sha256 of the exact
    name: farm workers opening the same .blend agree on it without saving
    it; only if that is taken (a duplicate renamed) is it random.
    """
    cs = model.implicit_cache
    if not cs.cache_id or _held_by_another(model, cs.cache_id):
        digest = hashlib.sha256(model.name_full.encode("utf-8")).hexdigest()[:8]
        cid = f"{bpy.path.clean_name(model.name)}_{digest}"
        if _held_by_another(model, cid):
            cid = f"{bpy.path.clean_name(model.name)}_{uuid.uuid4().hex[:8]}"
        cs.cache_id = cid
    return cache_dir(model)


def open_cache(model):
    """The model's :class:`~implicit_addon.animation.cache.Cache`, or ``None``.

    The index is re-read only when its modification time changed, so
    playback does not parse it on every frame.
    """
    d = cache_dir(model)
    if d is None:
        return None
    try:
        mtime = os.stat(os.path.join(d, engine_bake.INDEX)).st_mtime_ns
    except OSError:
        STATE.forget_cache(d)
        return None
    return STATE.cached(d, mtime, engine_bake.Cache.open)


def playback_modifier(model):
    """The model's bake-playing Mesh Sequence Cache modifier, or ``None``."""
    md = model.modifiers.get(MODIFIER)
    return md if md is not None and md.type == "MESH_SEQUENCE_CACHE" else None


def _reload_usd_layers(paths):
    """Make this process's USD (Blender's, when loaded) re-read files a bake replaced."""
    if "pxr" not in sys.modules:
        return
    try:
        from pxr import Sdf
    except ImportError:
        return
    for p in paths:
        layer = Sdf.Layer.Find(str(p))
        if layer is not None:
            layer.Reload(force=True)


def _object_path(frame_format):
    if frame_format == "usd":
        return usd_cache.PRIM
    return f"/{ALEMBIC_OBJECT}/{ALEMBIC_OBJECT}"  # flattened export: the xform, then its mesh


def attach(model, cache):
    """Play ``cache`` (USD or Alembic) on ``model`` through a Mesh Sequence Cache modifier.

    An existing modifier is pointed at the (re-)baked files and made to
    re-read them. Returns the modifier.
    """
    top = str(cache.top)
    md = playback_modifier(model)
    cf = md.cache_file if md is not None else None
    if cf is None or os.path.normpath(bpy.path.abspath(cf.filepath)) != os.path.normpath(top):
        before = set(bpy.data.cache_files)
        bpy.ops.cachefile.open(filepath=top)
        cf = (set(bpy.data.cache_files) - before).pop()
        cf.name = f"{MODIFIER} {model.name}"
    rel = bpy.path.relpath(top) if bpy.data.filepath else top
    cf.filepath = rel  # (re)assigning the path makes Blender re-open the stage: re-baked frames show
    cf.scale = 1.0  # cachefile.open leaves 0
    if cache.frame_format == "abc":
        cf.is_sequence = True
        cf.velocity_name, cf.velocity_unit = ".velocities", "SECOND"
    else:
        _reload_usd_layers([top, *(cache.path(f) for f in cache.frames)])
    if md is None:
        md = model.modifiers.new(MODIFIER, "MESH_SEQUENCE_CACHE")
        i = list(model.modifiers).index(md)
        if i:
            model.modifiers.move(i, 0)
    old = md.cache_file
    md.cache_file = cf
    md.object_path = _object_path(cache.frame_format)
    md.read_data = _READ_DATA
    if old is not None and old != cf and not _cache_file_used(old):
        bpy.data.batch_remove([old])  # (cache_files has no remove())
    md.show_viewport = md.show_render = False
    set_playing(md, True)
    return md


def _cache_file_used(cf):
    return any(m.type == "MESH_SEQUENCE_CACHE" and m.cache_file == cf
               for o in bpy.data.objects for m in o.modifiers)


def detach(model):
    """Remove the playback modifier (and its cache file when nothing else uses it)."""
    md = playback_modifier(model)
    if md is None:
        return False
    cf = md.cache_file
    model.modifiers.remove(md)
    if cf is not None and not _cache_file_used(cf):
        bpy.data.batch_remove([cf])
    return True


def set_playing(md, on):
    """Turn the playback modifier on or off (only when it changes: every change re-evaluates).

    Turning it on empties the model's own mesh: the modifier builds each frame's
    mesh on top of it and would carry its attribute layers along (a second,
    stale ``Color``).
    """
    if on and not (md.show_viewport and md.show_render):
        me = md.id_data.data
        if me is not None and me.library is None and len(me.vertices):
            me.clear_geometry()
    if md.show_viewport != on:
        md.show_viewport = on
    if md.show_render != on:
        md.show_render = on
