"""The node registry: scene ``type`` names -> node classes, and building nodes from dicts.

Node classes register themselves with :func:`register` when their module
is imported; :func:`register_node_types` imports every node module of the
engine (:data:`NODE_MODULES`), so a scene can name any of them;
:func:`build_node` and :func:`get_children` build nodes from scene dicts,
raising :class:`~implicit_addon.errors.ModelError` at the path of a bad
value (readers of the values themselves are in :mod:`..field.validate`).
"""

import importlib

from ..errors import ModelError
from ..field.validate import MISSING, get, join, type_name

#: Scene ``type`` -> node class; filled by :func:`register`.
NODE_TYPES = {}

#: Engine modules (under ``nodes``) that define node types; imported (if
#: present) by :func:`register_node_types` so their classes register.
NODE_MODULES = (
    "balls",
    "skeletons",
    "convolution",
    "algebraic",
    "blends",
    "branch",
    "sdf_blends",
    "csg",
    "morph",
    "warps",
)

#: The engine package (this module is ``<engine>.scene.registry``).
_ENGINE = __package__.rpartition(".")[0]
_registered = False


def register(cls):
    """Class decorator: make ``cls`` loadable under ``cls.type_name``.

    The class must define ``from_dict(cls, d, path)`` (a classmethod) and
    ``to_dict(self)``.
    """
    if cls.type_name in NODE_TYPES and NODE_TYPES[cls.type_name] is not cls:
        raise RuntimeError(f"node type {cls.type_name!r} registered twice")
    NODE_TYPES[cls.type_name] = cls
    return cls


def build_node(d, path):
    """Build a node from its dict ``d`` found at ``path``."""
    if not isinstance(d, dict):
        raise ModelError(path, f"must be an object with a 'type', got {type_name(d)}")
    t = d.get("type", MISSING)
    if t is MISSING:
        raise ModelError(join(path, "type"), "missing")
    if not isinstance(t, str):
        raise ModelError(join(path, "type"), f"must be a string, got {type_name(t)}")
    cls = NODE_TYPES.get(t)
    if cls is None:
        known = ", ".join(sorted(NODE_TYPES))
        raise ModelError(join(path, "type"), f"unknown node type {t!r} (known: {known})")
    try:
        return cls.from_dict(d, path)
    except ModelError:
        raise
    except (ValueError, TypeError) as e:  # constructor-level checks
        raise ModelError(path, str(e)) from None


def get_children(d, key, path, min_count=1, max_count=None):
    """Build the child nodes listed under ``key``."""
    v = get(d, key, path)
    p = join(path, key)
    if not isinstance(v, list):
        raise ModelError(p, f"must be an array of nodes, got {type_name(v)}")
    if len(v) < min_count:
        raise ModelError(p, f"needs at least {min_count} child node(s), got {len(v)}")
    if max_count is not None and len(v) > max_count:
        raise ModelError(p, f"takes at most {max_count} child node(s), got {len(v)}")
    return build_nodes(v, p)


def build_nodes(dicts, path):
    """Build a list of node dicts found at ``path`` (``path[i]`` for each).

    Runs of siblings of one type whose class offers
    ``from_dicts(dicts, paths)`` are built in bulk (hundreds of point blobs
    read in one vectorized pass); it returns None when it cannot take the
    run as it is, and the nodes are then built one by one, so any error
    still names its exact path.
    """
    out, i = [], 0
    while i < len(dicts):
        d = dicts[i]
        t = d.get("type") if isinstance(d, dict) else None
        bulk = getattr(NODE_TYPES.get(t), "from_dicts", None) if isinstance(t, str) else None
        j = i + 1
        if bulk is not None:
            while j < len(dicts) and isinstance(dicts[j], dict) and dicts[j].get("type") == d["type"]:
                j += 1
            nodes = bulk(dicts[i:j], [join(path, k) for k in range(i, j)]) if j - i > 1 else None
            if nodes is not None:
                out.extend(nodes)
                i = j
                continue
        out.extend(build_node(c, join(path, k)) for k, c in zip(range(i, j), dicts[i:j]))
        i = j
    return out


def register_node_types():
    """Import every engine module that defines node types (once).

    Modules that are not part of this build are skipped; a module that
    exists but fails to import is a real bug and is re-raised.
    """
    global _registered
    if _registered:
        return NODE_TYPES
    for name in NODE_MODULES:
        try:
            importlib.import_module(f"{_ENGINE}.nodes.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{_ENGINE}.nodes.{name}":
                raise
    _registered = True
    return NODE_TYPES
