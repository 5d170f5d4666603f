"""Reading scene files: strict JSON, value checks, includes, limits, and the :class:`~.schema.Scene`.

Every problem with a scene raises :class:`~implicit_addon.errors.ModelError`
whose path names the offending value exactly as it sits in the file
(``root.children[3].radius: must be > 0``), so front-ends can print one
clear line. The JSON itself is checked by :mod:`.parsing` (line and column
of malformed text; non-finite, overflowing and out-of-range numbers,
duplicate keys, too deep nesting, each with its path).

An ``{"type": "include", "file": ...}`` node stands for the tree of another
scene file; the loader expands it (:mod:`.includes`: confined to the
including file's folder, each file read once, the expanded tree counted
before it is built), so saving writes the tree inline.

What one load may take is a :class:`~.schema.LoadLimits`: its memory budget
is checked before the text is parsed and again before the tree is built
(:mod:`.footprint`), a :class:`~implicit_addon.errors.BudgetError` naming
what and how much.
"""

import math
import os
from pathlib import Path

from ..animation.tracks import Animation
from ..errors import ModelError
from ..field import validate
from ..field.bounds import Box
from ..field.model import Model
from ..field.node import DEFAULT_THRESHOLD
from ..meshing.backends import MESHERS
from ..meshing.vertex_data import ATTRIBUTE_GROUPS, attribute_set
from . import footprint
from .files import read_file
from .includes import Includes, base_path, has_include
from .parsing import check_json_values, parse_json
from .registry import build_node, register_node_types
from .schema import (
    FORMAT,
    MAX_RESOLUTION,
    TOP_LEVEL_KEYS,
    VERSION,
    LoadLimits,
    Scene,
)

__all__ = ["read_scene", "load_scene", "scene_from_dict", "expand_includes", "read_source", "parse_json",
           "check_json_values"]


def read_source(source, limits=None):
    """``(text, name)`` from a path, JSON text or bytes.

    A path must be a regular file no larger than ``limits.max_file_bytes``
    (:func:`.files.read_file`).
    """
    if isinstance(source, (bytes, bytearray)):
        return bytes(source), "<string>"
    if isinstance(source, os.PathLike) or (isinstance(source, str) and source.lstrip()[:1] not in ("{", "[")):
        limits = LoadLimits() if limits is None else limits
        p = Path(source)
        return read_file(p, limits.max_file_bytes), str(p)
    if isinstance(source, str):
        return source, "<string>"
    raise TypeError(f"expected a path or JSON text, got {type(source).__name__}")


def read_scene(source, frame=None, limits=None, **limit_args):
    """Load a scene from a file path, JSON text (``str`` starting with ``{``) or bytes.

    ``frame`` applies the scene's animation tracks at that frame first
    (see :mod:`implicit_addon.animation.tracks`); without it the values are used as written.

    Parameters
    ----------
    source : str, Path or bytes
    frame : float, optional
    limits : LoadLimits, optional
        What the load may read and take; or give its fields as keywords
        (``allow_include_outside=True``, ``max_nodes=``, ``max_file_bytes=``,
        ``budget_bytes=``).

    Returns
    -------
    Scene

    Raises
    ------
    ModelError
        Anything wrong with the scene, with the path of the bad value.
    BudgetError
        Reading or building it would take more memory than the budget
        (raised before that memory is taken).
    """
    limits = _limits(limits, limit_args)
    text, name = read_source(source, limits)
    from_file = name != "<string>"
    base = Path(name).parent if from_file else Path.cwd()
    stack = (Path(name).resolve(),) if from_file else ()
    try:
        footprint.check_parse(text, limits.budget_bytes)
        scene = scene_from_dict(parse_json(text), frame, base_dir=base, limits=limits, _stack=stack)
    except ModelError as e:
        e.source = name  # front-ends print "file: path: message"
        raise
    scene.source = name
    return scene


def load_scene(source, frame=None, limits=None, **limit_args):
    """Load a scene and return its :class:`Model` (settings in ``model.scene``)."""
    return read_scene(source, frame, limits, **limit_args).model


def _limits(limits, kwargs):
    if limits is None:
        limits = LoadLimits(**kwargs)
    elif kwargs:
        raise TypeError("give limits or its fields as keywords, not both")
    return limits


def scene_from_dict(d, frame=None, base_dir=None, limits=None, _stack=(), _includes=None, **limit_args):
    """Build a :class:`Scene` from a parsed scene object (at ``frame`` if given).

    ``base_dir`` is where ``include`` nodes' relative file names start
    (default: the current directory); includes may not lead out of it
    unless ``limits.allow_include_outside``. ``limits`` (or its fields as
    keywords) as for :func:`read_scene`.
    """
    limits = _limits(limits, limit_args)
    if not isinstance(d, dict):
        raise ModelError("", f"a scene must be a JSON object, got {validate.type_name(d)}")
    check_json_values(d)
    if "root" not in d and "type" in d:
        raise ModelError("root", 'missing: this looks like a bare node; put it under "root"')
    includes = Includes(limits, _build_part) if _includes is None else _includes
    census = includes.census(d.get("root"), "root", base_path(base_dir), _stack)
    includes.check(census, "root")
    tree_bytes = footprint.check_tree(census, limits.budget_bytes)
    if census.includes:
        d = dict(d)
        d["root"] = includes.expand(d["root"], "root", base_path(base_dir), _stack,
                                    d.get("threshold", DEFAULT_THRESHOLD))
    animation = None
    if "animation" in d:
        animation = d["animation"]
        anim = Animation.from_dict(animation, d)
        if frame is not None:
            try:
                scene = _build_scene(anim.apply(d, frame), animation, float(frame))
            except ModelError as e:  # a track drove a value out of range: say when
                raise ModelError(e.path, f"{e.message} (at frame {float(frame):g})") from None
            scene.tree_bytes = tree_bytes
            return scene
    elif frame is not None and not math.isfinite(frame):
        raise ModelError("frame", "must be finite")
    scene = _build_scene(d, animation, None)
    scene.tree_bytes = tree_bytes
    return scene


def _build_part(d, base_dir, stack, includes):
    """An included file's scene, validated on its own (its includes shared with the load)."""
    return scene_from_dict(d, base_dir=base_dir, limits=includes.limits, _stack=stack, _includes=includes)


def _attributes(d):
    """The ``attributes`` list (attribute group names), or None when absent."""
    if "attributes" not in d:
        return None
    a = d["attributes"]
    if not isinstance(a, list):
        raise ModelError("attributes", f"must be an array of attribute group names "
                         f"({', '.join(ATTRIBUTE_GROUPS)}), got {validate.type_name(a)}")
    for i, x in enumerate(a):
        if not isinstance(x, str):
            raise ModelError(f"attributes[{i}]", f"must be a string, got {validate.type_name(x)}")
    attribute_set(a)  # names checked, the path says which
    return list(a)


def _build_scene(d, animation, frame):
    unknown = sorted(set(d) - set(TOP_LEVEL_KEYS))
    if unknown:
        hint = " (a node? put it under \"root\")" if "type" in d else ""
        raise ModelError(unknown[0], f"unknown top-level key{hint} (allowed: {', '.join(TOP_LEVEL_KEYS)})")
    fmt = validate.get_string(d, "format", "", default=FORMAT)
    if fmt != FORMAT:
        raise ModelError("format", f"must be {FORMAT!r}, got {fmt!r}")
    version = validate.get_number(d, "version", "", default=VERSION, integer=True, min=1)
    if version > VERSION:
        raise ModelError("version", f"{version} is newer than this Implicit Modeling reads ({VERSION})")
    name = validate.get_string(d, "name", "", default="model")
    threshold = validate.get_number(d, "threshold", "", default=DEFAULT_THRESHOLD)
    materials = _materials(d)
    voxel_size = validate.get_number(d, "voxel_size", "", default=None, positive=True)
    resolution = validate.get_number(
        d, "resolution", "", default=None, integer=True, min=2, max=MAX_RESOLUTION
    )
    if voxel_size is not None and resolution is not None:
        raise ModelError("resolution", "give either voxel_size or resolution, not both")
    bounds = _bounds(d)
    mesher = validate.get_string(d, "mesher", "", default="auto", choices=MESHERS)
    adaptivity = validate.get_number(d, "adaptivity", "", default=0.0, min=0.0, max=1.0)
    attributes = _attributes(d)
    metadata = validate.get(d, "metadata", "", default={})
    if not isinstance(metadata, dict):
        raise ModelError("metadata", f"must be an object, got {validate.type_name(metadata)}")

    register_node_types()
    try:
        root = build_node(validate.get(d, "root", ""), "root")
        _check_materials(d["root"], "root", len(materials))
        try:
            model = Model(root, threshold, name=name)
        except ModelError:
            raise
        except (ValueError, TypeError) as e:  # e.g. a Gaussian kernel needs T > 0
            raise ModelError("threshold", str(e)) from None
    except RecursionError:
        raise ModelError("root", "the tree is nested too deeply; flatten it (a sum or union takes any "
                         "number of children)") from None
    scene = Scene(
        model=model,
        name=name,
        materials=materials,
        voxel_size=voxel_size,
        resolution=resolution,
        bounds=bounds,
        mesher=mesher,
        adaptivity=adaptivity,
        attributes=attributes,
        metadata=dict(metadata),
        animation=animation,
        frame=frame,
        comment=d.get("comment"),
    )
    model.scene = scene
    return scene


# ----------------------------------------------------------------------
# include: a node that stands for the tree of another scene file
# ----------------------------------------------------------------------
def expand_includes(d, base_dir=None, limits=None, **limit_args):
    """Copy of the scene dict ``d`` with every ``include`` node replaced by its file's tree.

    ``base_dir`` is where relative file names start (default: the current
    directory; pass the scene file's folder) and what they may not lead out
    of (unless ``limits.allow_include_outside``). Raises ModelError like the
    loader, and refuses an expansion over ``limits.max_nodes`` before making it.
    """
    limits = _limits(limits, limit_args)
    if not isinstance(d, dict) or "root" not in d or not has_include(d["root"]):
        return d
    includes = Includes(limits, _build_part)
    includes.check(includes.census(d["root"], "root", base_path(base_dir)), "root")
    out = dict(d)
    out["root"] = includes.expand(d["root"], "root", base_path(base_dir), (),
                                  d.get("threshold", DEFAULT_THRESHOLD))
    return out


def _materials(d):
    v = validate.get(d, "materials", "", default=[])
    if not isinstance(v, list):
        raise ModelError("materials", f"must be an array of names, got {validate.type_name(v)}")
    seen = set()
    for i, m in enumerate(v):
        p = validate.join("materials", i)
        if not isinstance(m, str):
            raise ModelError(p, f"must be a string, got {validate.type_name(m)}")
        if not m.strip():
            raise ModelError(p, "must not be empty")
        if m in seen:
            raise ModelError(p, f"duplicate material name {m!r}")
        seen.add(m)
    return list(v)


def _bounds(d):
    b = validate.get_array(d, "bounds", "", (2, 3), default=None)
    if b is None:
        return None
    for axis in range(3):
        if not b[1, axis] > b[0, axis]:
            raise ModelError(f"bounds[1][{axis}]", f"must be > bounds[0][{axis}] = {b[0, axis]:g}")
    return Box(b[0], b[1])


def _check_materials(d, path, count):
    """Every ``material`` index must name a slot when slots are listed."""
    if not count:  # no slots listed: nothing to check (and no walk over every number of the tree)
        return
    stack = [(d, path)]
    while stack:
        v, path = stack.pop()
        if isinstance(v, dict):
            m = v.get("material")
            ms = v.get("materials")
            if count and "type" in v:
                for key, vals in (("material", [m]), ("materials", ms if isinstance(ms, list) else [])):
                    for j, mj in enumerate(vals):
                        if isinstance(mj, int) and not isinstance(mj, bool) and not 0 <= mj < count:
                            p = validate.join(path, key) + ("" if key == "material" else f"[{j}]")
                            raise ModelError(p, f"slot {mj} does not exist (the scene lists {count} "
                                                f"materials: 0..{count - 1})")
            stack.extend((c, validate.join(path, k)) for k, c in v.items() if isinstance(c, (dict, list)))
        elif isinstance(v, list):
            stack.extend((c, validate.join(path, i)) for i, c in enumerate(v))
