"""Checked reads of model descriptions (scene-file dicts).

Every reader takes the dict, the key and the *path* of the dict in the
scene (``"root.children[3]"``) and raises
:class:`~implicit_addon.errors.ModelError` naming the full path of the bad
value (``root.children[3].radius: must be > 0``). Node classes use these in
their ``from_dict``; the node registry that builds nodes from dicts is
:mod:`implicit_addon.scene.registry`.
"""

import math

import numpy as np

from ..errors import ModelError

#: Default of the ``get_*`` readers meaning "required" (a missing key raises).
MISSING = object()

def join(path, key):
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def spelled(path):
    """The text of a lazy path: a string, or ``(parent, key)`` pairs nested from the root.

    Walks over large trees keep ``(parent, key)`` and spell a path only when it is reported:
    formatting one string per container is most of such a walk's time.
    """
    keys = []
    while isinstance(path, tuple):
        path, key = path
        keys.append(key)
    for key in reversed(keys):
        path = join(path, key)
    return path


def type_name(v):
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}.get(
        type(v), "number" if isinstance(v, (int, float)) else type(v).__name__
    )


def get(d, key, path, default=MISSING):
    if key in d:
        return d[key]
    if default is MISSING:
        raise ModelError(join(path, key), "missing")
    return default


def check_keys(d, path, allowed):
    """Reject keys a node does not know (catches typos like ``radious``)."""
    extra = sorted(set(d) - set(allowed) - {"type", "name", "comment"})
    if extra:
        raise ModelError(join(path, extra[0]), f"unknown field (allowed: {', '.join(sorted(allowed))})")


def number(v, path, *, positive=False, nonnegative=False, min=None, max=None, integer=False):
    """Check ``v`` is a finite number within the given limits."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ModelError(path, f"must be a number, got {type_name(v)}")
    if not math.isfinite(v):
        raise ModelError(path, "must be finite (got NaN or infinity)")
    if integer and int(v) != v:
        raise ModelError(path, "must be an integer")
    if positive and not v > 0:
        raise ModelError(path, "must be > 0")
    if nonnegative and not v >= 0:
        raise ModelError(path, "must be >= 0")
    if min is not None and v < min:
        raise ModelError(path, f"must be >= {min}")
    if max is not None and v > max:
        raise ModelError(path, f"must be <= {max}")
    return int(v) if integer else float(v)


def get_number(d, key, path, default=MISSING, **limits):
    v = get(d, key, path, default)
    if v is default and default is not MISSING:
        return v
    return number(v, join(path, key), **limits)


def get_string(d, key, path, default=MISSING, choices=None):
    v = get(d, key, path, default)
    if v is default and default is not MISSING:
        return v
    p = join(path, key)
    if not isinstance(v, str):
        raise ModelError(p, f"must be a string, got {type_name(v)}")
    if choices is not None and v not in choices:
        raise ModelError(p, f"must be one of {', '.join(sorted(choices))}, got {v!r}")
    return v


def array(v, path, shape, *, positive=False, nonnegative=False):
    """Check ``v`` is a finite numeric array of ``shape`` (-1 = any length >= 1)."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (ValueError, TypeError):
        raise ModelError(path, f"must be a numeric array of shape {_shape(shape)}") from None
    if a.dtype == object or a.ndim != len(shape) or any(
        s != -1 and s != n for s, n in zip(shape, a.shape)
    ) or a.size == 0 and -1 in shape:
        raise ModelError(path, f"must be an array of shape {_shape(shape)}, got shape {list(a.shape)}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise ModelError(_elem(path, bad), "must be finite (got NaN or infinity)")
    if positive and (a <= 0).any():
        raise ModelError(_elem(path, a <= 0), "must be > 0")
    if nonnegative and (a < 0).any():
        raise ModelError(_elem(path, a < 0), "must be >= 0")
    return a


def get_array(d, key, path, shape, default=MISSING, **limits):
    v = get(d, key, path, default)
    if v is default and default is not MISSING:
        return v
    return array(v, join(path, key), shape, **limits)


def get_vec3(d, key, path, default=MISSING):
    return get_array(d, key, path, (3,), default)


def get_matrix4(d, key, path, default=None):
    """A 4x4 row-major matrix (list of 4 rows), invertible."""
    m = get_array(d, key, path, (4, 4), default)
    if m is None:
        return None
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise ModelError(join(path, key), "must be invertible (zero scale?)")
    return m


def get_color(d, key, path, default=(0.8, 0.8, 0.8, 1.0)):
    v = get(d, key, path, default)
    if v is default:
        return tuple(default)
    a = array(v, join(path, key), (-1,), nonnegative=True)
    if len(a) not in (3, 4):
        raise ModelError(join(path, key), "must have 3 or 4 components (RGB or RGBA)")
    return tuple(a.tolist()) + ((1.0,) if len(a) == 3 else ())


def _shape(shape):
    return "[" + ", ".join("N" if s == -1 else str(s) for s in shape) + "]"


def _elem(path, mask):
    idx = np.argwhere(mask)[0]
    return path + "".join(f"[{int(i)}]" for i in idx)


def get_primitive_fields(d, path):
    """The fields every :class:`~.field.Primitive` takes: ``transform``,
    ``color``, ``material`` and ``name``, as constructor keywords."""
    return dict(
        transform=get_matrix4(d, "transform", path),
        color=get_color(d, "color", path),
        material=get_number(d, "material", path, 0, integer=True, nonnegative=True),
        name=get_string(d, "name", path, ""),
    )


def construct(cls, path, *args, **kw):
    """``cls(*args, **kw)``, turning a constructor's ValueError/TypeError into
    a :class:`ModelError` at ``path`` (a ModelError passes through as is)."""
    try:
        return cls(*args, **kw)
    except ModelError:
        raise
    except (ValueError, TypeError) as e:
        raise ModelError(path, str(e)) from None
