"""Writing scene files: the scene dict of a model, its JSON text, saved atomically.

:func:`scene_to_dict` is the inverse of :func:`.readers.scene_from_dict`
(every node's ``to_dict``, the settings of the scene it was loaded from,
defaults left out); :func:`dump_scene` formats it with :func:`format_json`
(flat numeric arrays on one line, so files read and diff well);
:func:`save_scene` writes it with :func:`~implicit_addon.atomic.atomic_write`.
"""

import json
import math

import numpy as np

from ..atomic import atomic_write
from ..errors import ModelError
from ..field import validate
from ..field.bounds import Box
from ..field.model import Model
from ..field.node import DEFAULT_THRESHOLD, Node
from .schema import FORMAT, TOP_LEVEL_KEYS, VERSION, Scene


def scene_to_dict(model, **settings):
    """The scene object of ``model`` (a :class:`Model`, :class:`Scene` or root :class:`Node`).

    ``settings`` override or add top-level keys (``name``, ``materials``,
    ``voxel_size``, ``resolution``, ``bounds`` (a Box or 2x3), ``mesher``,
    ``adaptivity``, ``attributes``, ``metadata``). Settings of a :class:`Scene` (or of the
    scene a model was loaded from) are kept.
    """
    scene = model if isinstance(model, Scene) else getattr(model, "scene", None)
    if isinstance(model, Scene):
        model = model.model
    if isinstance(model, Node):
        model = Model(model, DEFAULT_THRESHOLD)
    if not isinstance(model, Model):
        raise TypeError(f"expected a Model, Scene or Node, got {type(model).__name__}")
    out = {"format": FORMAT, "version": VERSION, "name": model.name, "threshold": model.threshold}
    if scene is not None:
        out.update(
            materials=scene.materials,
            voxel_size=scene.voxel_size,
            resolution=scene.resolution,
            bounds=scene.bounds,
            mesher=scene.mesher,
            adaptivity=scene.adaptivity,
            attributes=scene.attributes,
            metadata=scene.metadata,
            animation=scene.animation,
            comment=scene.comment,
        )
    unknown = sorted(set(settings) - set(TOP_LEVEL_KEYS) - {"root"})
    if unknown:
        raise TypeError(f"unknown scene setting {unknown[0]!r}")
    out.update(settings)
    if isinstance(out.get("bounds"), Box):
        out["bounds"] = [out["bounds"].lo.tolist(), out["bounds"].hi.tolist()]
    # Drop defaults so saved files stay short and readable.
    defaults = {"materials": [], "voxel_size": None, "resolution": None, "bounds": None,
                "mesher": "auto", "adaptivity": 0.0, "attributes": None, "metadata": {}, "comment": None,
                "animation": None}
    for k, dv in defaults.items():
        if k in out and _same(out[k], dv):
            del out[k]
    if "root" not in out:
        out["root"] = model.root.to_dict()
    # Settings first, then the tree, then the animation that refers into it.
    order = ["format", "version", "name", "comment", "threshold", "materials", "voxel_size", "resolution",
             "bounds", "mesher", "adaptivity", "attributes", "metadata", "root", "animation"]
    out = {k: out[k] for k in order if k in out}
    return _plain(out, "")


def _same(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return False
    return (a is None and b is None) or (type(a) is type(b) and a == b)


def _plain(v, path):
    """Convert numpy scalars/arrays to JSON types; refuse non-finite numbers."""
    if isinstance(v, dict):
        return {str(k): _plain(c, validate.join(path, str(k))) for k, c in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(c, validate.join(path, i)) for i, c in enumerate(v)]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist(), path)
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            raise ModelError(path, "cannot save a non-finite number (NaN or infinity)")
        return float(v)
    if v is None or isinstance(v, str):
        return v
    raise TypeError(f"{path}: cannot save a {type(v).__name__} in a scene file")


def dump_scene(model, **settings):
    """Scene JSON text of ``model`` (see :func:`scene_to_dict`), ending in a newline.

    Numeric arrays (vectors, matrix rows, radii lists) are written on one
    line each so files stay readable and diff well.
    """
    return format_json(scene_to_dict(model, **settings)) + "\n"


def save_scene(model, path, **settings):
    """Write ``model``'s scene to ``path`` atomically (never half-written)."""
    text = dump_scene(model, **settings)
    atomic_write(path, text.encode("utf-8"))


def format_json(v, indent=0, step=2):
    """JSON text with objects indented and flat numeric arrays kept on one line."""
    pad = " " * (indent + step)
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = [f"{pad}{json.dumps(k)}: {format_json(c, indent + step, step)}" for k, c in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    if isinstance(v, list):
        if not v:
            return "[]"
        flat = all(not isinstance(c, (dict, list)) for c in v)
        rows = all(isinstance(c, list) and all(not isinstance(x, (dict, list)) for x in c) for c in v)
        if flat or (rows and len(v) <= 4):
            inner = ", ".join(format_json(c, indent + step, step) for c in v)
            if len(inner) + indent < 100:
                return "[" + inner + "]"
        items = [pad + format_json(c, indent + step, step) for c in v]
        return "[\n" + ",\n".join(items) + "\n" + " " * indent + "]"
    return json.dumps(v, allow_nan=False)
