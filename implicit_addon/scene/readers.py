"""Reading scene files: strict JSON, value checks, includes, and the :class:`~.schema.Scene`.

Every problem with a scene raises :class:`~implicit_addon.errors.ModelError`
whose path names the offending value exactly as it sits in the file
(``root.children[3].radius: must be > 0``), so front-ends can print one
clear line. Malformed JSON gives its line and column. JSON's non-standard
``NaN`` / ``Infinity`` literals (which Python's :mod:`json` would accept),
numbers too large for a double and numbers beyond
:data:`~.schema.MAX_MAGNITUDE` are rejected with their path, and so are
duplicate keys (JSON would silently keep the last one).

An ``{"type": "include", "file": ...}`` node stands for the tree of another
scene file; the loader expands it (see :func:`scene_from_dict`), so saving
writes the tree inline.
"""

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from ..animation.tracks import Animation
from ..errors import ModelError
from ..field import validate
from ..field.bounds import Box
from ..field.model import Model
from ..field.node import DEFAULT_THRESHOLD
from ..meshing.backends import MESHERS
from ..meshing.vertex_data import ATTRIBUTE_GROUPS, attribute_set
from .registry import build_node, register_node_types
from .schema import (
    FORMAT,
    INCLUDE,
    MAX_INCLUDE_DEPTH,
    MAX_MAGNITUDE,
    MAX_RESOLUTION,
    TOP_LEVEL_KEYS,
    VERSION,
    Scene,
)


# ----------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------
class _Object(dict):
    """A JSON object that remembers keys it saw more than once."""

    duplicates = ()


def _pairs(pairs):
    d = _Object()
    dup = []
    for k, v in pairs:
        if k in d:
            dup.append(k)
        d[k] = v
    if dup:
        d.duplicates = dup
    return d


class _NonFinite(float):
    """A ``NaN``/``Infinity`` literal, kept so the checker can name it."""

    literal = "NaN"


def _constant(name):
    v = _NonFinite(float(name.replace("Infinity", "inf")))
    v.literal = name
    return v


def _float_literal(text):
    """``parse_float`` that keeps an overflowing literal (``1e999``) nameable."""
    v = float(text)
    if math.isfinite(v):
        return v
    v = _NonFinite(v)
    v.literal = f"{text} (too large for a double)"
    return v


#: Text that may hold a float literal too large for a double (an exponent of
#: 3+ digits, or 300+ digits in a row): only then is the slower hook used.
_MAYBE_OVERFLOW = re.compile(r"[eE][+]?0*[1-9][0-9]{2,}|[0-9]{300,}")


def parse_json(text):
    """Parse scene JSON text; malformed input raises ModelError with line:column."""
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise ModelError("", f"not UTF-8 text (byte {e.start}): not a JSON scene file") from None
    try:
        # float() turns 1e999 into inf silently; the hook marks it as a literal
        hook = _float_literal if _MAYBE_OVERFLOW.search(text) else None
        return json.loads(text, object_pairs_hook=_pairs, parse_constant=_constant, parse_float=hook)
    except json.JSONDecodeError as e:
        raise ModelError("", f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except RecursionError:
        raise ModelError("", "invalid JSON: nested too deeply") from None


def check_json_values(v, path=""):
    """Reject duplicate keys, non-finite and absurdly large numbers anywhere in ``v``.

    Runs before any node is built, so the error names the exact spot even in
    fields no node reads (``root.children[2].comment`` included).
    """
    stack = [(v, path)]
    while stack:
        v, path = stack.pop()
        if isinstance(v, dict):
            for k in getattr(v, "duplicates", ()):
                raise ModelError(validate.join(path, k), "duplicate key (JSON keeps only the last one)")
            # Reverse so the first offending value in file order is reported.
            stack.extend((c, validate.join(path, k)) for k, c in reversed(list(v.items())))
        elif isinstance(v, list):
            if len(v) >= 64 and _finite_numbers(v):
                continue  # numbers or rows of numbers (10^5 blob centers, radii): one vectorized pass
            if all(type(c) is float or type(c) is int for c in v):
                # a plain list of numbers (points, radii, matrices' rows): checked in one pass,
                # a path built only for the first bad one (file order)
                bad = next((i for i, c in enumerate(v)
                            if not (math.isfinite(c) and abs(c) <= MAX_MAGNITUDE)), None)
                if bad is not None:
                    stack.append((v[bad], validate.join(path, bad)))
                continue
            stack.extend((c, validate.join(path, i)) for i, c in reversed(list(enumerate(v))))
        elif isinstance(v, float) and not math.isfinite(v):
            if isinstance(v, _NonFinite):  # the JSON literal as written: NaN, Infinity, 1e999
                raise ModelError(path, f"must be a finite number, got {v.literal}")
            # a float built in code (the Blender layer, scripts): the node readers' wording
            raise ModelError(path, "must be finite (got NaN or infinity)")
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) > MAX_MAGNITUDE:
            raise ModelError(path, f"{v:.3g} is out of range (a scene's numbers must be within "
                             f"+-{MAX_MAGNITUDE:.0e})")


def read_source(source):
    """``(text, name)`` from a path, JSON text or bytes."""
    if isinstance(source, (bytes, bytearray)):
        return bytes(source), "<string>"
    if isinstance(source, os.PathLike) or (isinstance(source, str) and source.lstrip()[:1] not in ("{", "[")):
        p = Path(source)
        try:
            return p.read_bytes(), str(p)
        except IsADirectoryError:
            raise ModelError("", f"{p}: is a directory, not a scene file") from None
        except FileNotFoundError:
            raise ModelError("", f"{p}: no such file") from None
        except OSError as e:
            raise ModelError("", f"{p}: cannot read ({e.strerror})") from None
    if isinstance(source, str):
        return source, "<string>"
    raise TypeError(f"expected a path or JSON text, got {type(source).__name__}")


def read_scene(source, frame=None):
    """Load a scene from a file path, JSON text (``str`` starting with ``{``) or bytes.

    ``frame`` applies the scene's animation tracks at that frame first
    (see :mod:`implicit_addon.animation.tracks`); without it the values are used as written.

    Returns
    -------
    Scene

    Raises
    ------
    ModelError
        Anything wrong with the scene, with the path of the bad value.
    """
    text, name = read_source(source)
    from_file = name != "<string>"
    base = Path(name).parent if from_file else Path.cwd()
    stack = (Path(name).resolve(),) if from_file else ()
    try:
        scene = scene_from_dict(parse_json(text), frame, base_dir=base, _stack=stack)
    except ModelError as e:
        e.source = name  # front-ends print "file: path: message"
        raise
    scene.source = name
    return scene


def load_scene(source, frame=None):
    """Load a scene and return its :class:`Model` (settings in ``model.scene``)."""
    return read_scene(source, frame).model


def scene_from_dict(d, frame=None, base_dir=None, _stack=()):
    """Build a :class:`Scene` from a parsed scene object (at ``frame`` if given).

    ``base_dir`` is where ``include`` nodes' relative file names start
    (default: the current directory).
    """
    if not isinstance(d, dict):
        raise ModelError("", f"a scene must be a JSON object, got {validate.type_name(d)}")
    check_json_values(d)
    if "root" not in d and "type" in d:
        raise ModelError("root", 'missing: this looks like a bare node; put it under "root"')
    if "root" in d and _has_include(d["root"]):
        d = dict(d)
        d["root"] = _expand_includes(d["root"], "root", Path.cwd() if base_dir is None else Path(base_dir),
                                     _stack, d.get("threshold", DEFAULT_THRESHOLD))
    animation = None
    if "animation" in d:
        animation = d["animation"]
        anim = Animation.from_dict(animation, d)
        if frame is not None:
            try:
                return _build_scene(anim.apply(d, frame), animation, float(frame))
            except ModelError as e:  # a track drove a value out of range: say when
                raise ModelError(e.path, f"{e.message} (at frame {float(frame):g})") from None
    elif frame is not None and not math.isfinite(frame):
        raise ModelError("frame", "must be finite")
    return _build_scene(d, animation, None)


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
def expand_includes(d, base_dir=None):
    """Copy of the scene dict ``d`` with every ``include`` node replaced by its file's tree.

    ``base_dir`` is where relative file names start (default: the current
    directory; pass the scene file's folder). Raises ModelError like the loader.
    """
    if not isinstance(d, dict) or "root" not in d or not _has_include(d["root"]):
        return d
    out = dict(d)
    out["root"] = _expand_includes(d["root"], "root", Path.cwd() if base_dir is None else Path(base_dir), (),
                                   d.get("threshold", DEFAULT_THRESHOLD))
    return out


def _finite_numbers(v):
    """True when ``v`` is a regular list of plain numbers, or of rows of them, all finite and in range.

    Anything else (ragged rows, strings, dicts, a bad number) returns False,
    and the caller walks ``v`` value by value to name the exact spot.
    """
    first = v[0]
    row = first if type(first) is list else [first]
    if not row or not all(type(c) is float or type(c) is int for c in row):
        return False
    try:
        a = np.array(v)
    except (ValueError, TypeError, OverflowError):
        return False
    return a.ndim == (2 if type(first) is list else 1) and a.dtype.kind in "if" and bool(
        np.isfinite(a).all() and (np.abs(a) <= MAX_MAGNITUDE).all())


def _has_include(v):
    stack = [v]
    while stack:
        v = stack.pop()
        if isinstance(v, dict):
            if v.get("type") == INCLUDE:
                return True
            stack.extend(c for c in v.values() if isinstance(c, (dict, list)))
        elif isinstance(v, list):
            if v and not isinstance(v[0], dict) and not (type(v[0]) is list and v[0]
                                                         and isinstance(v[0][0], (dict, list))):
                continue  # numbers or rows of numbers (blob centers, radii, matrices): no node in them
            stack.extend(c for c in v if isinstance(c, (dict, list)))  # not every number of the tree
    return False


def _expand_includes(v, path, base_dir, stack, threshold):
    """Copy of the tree ``v`` with every include node replaced by its file's root."""
    def sub(c, key):
        return _expand_includes(c, validate.join(path, key), base_dir, stack, threshold)

    if isinstance(v, list):
        return [sub(c, i) for i, c in enumerate(v)]
    if not isinstance(v, dict):
        return v
    if v.get("type") != INCLUDE:
        return {k: sub(c, k) for k, c in v.items()}
    validate.check_keys(v, path, {"file"})
    fp = validate.join(path, "file")
    name = validate.get_string(v, "file", path)
    file = (base_dir / name).resolve()
    if file in stack:
        chain = " -> ".join(p.name for p in (*stack, file))
        raise ModelError(fp, f"{name!r} includes itself ({chain})")
    if len(stack) >= MAX_INCLUDE_DEPTH:
        raise ModelError(fp, f"includes nested more than {MAX_INCLUDE_DEPTH} files deep")
    try:
        text, _ = read_source(file)
        inner = parse_json(text)
        if isinstance(inner, dict) and "animation" in inner:
            raise ModelError("animation", "an included scene's animation is not applied; "
                             "animate its nodes from the including scene")
        # Validate the included scene on its own, so errors name paths in *its* file.
        scene = scene_from_dict(inner, base_dir=file.parent, _stack=(*stack, file))
    except ModelError as e:
        raise ModelError(fp, f"{name}: {e}") from None
    numeric = isinstance(threshold, (int, float)) and not isinstance(threshold, bool)
    if "threshold" in inner and numeric and scene.model.threshold != threshold:
        raise ModelError(fp, f"{name} is made for threshold {scene.model.threshold:g}, this scene uses "
                         f"{threshold:g} (its shapes would change size)")
    root = scene.model.root.to_dict()
    if "name" in v:
        root["name"] = validate.get_string(v, "name", path)
    return root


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
