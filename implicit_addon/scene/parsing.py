"""Scene JSON text to Python values, strictly: what :mod:`json` lets through is caught here.

Malformed JSON gives its line and column. JSON's non-standard ``NaN`` /
``Infinity`` literals (which Python's :mod:`json` would accept), numbers too
large for a double (``1e999``, an integer of 400 digits, which Python would
turn into ``inf`` or refuse with a bare ``ValueError`` past 4300 digits), numbers
beyond :data:`~.schema.MAX_MAGNITUDE`, duplicate keys (JSON would silently
keep the last one) and nesting deeper than :data:`~.schema.MAX_NESTING` are
rejected by :func:`check_json_values` with the path of the value.
"""

import json
import math
import re

from ..errors import ModelError
from ..field import validate
from .schema import MAX_MAGNITUDE, MAX_NESTING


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


#: Digits of the largest integer literal read as a number: far above any
#: in-range value (:data:`MAX_MAGNITUDE`), far below Python's 4300-digit
#: conversion limit.
_MAX_INT_DIGITS = 30


def _int_literal(text):
    """``parse_int`` that never converts a huge literal (Python refuses past 4300 digits)."""
    digits = len(text) - text.startswith("-")
    if digits <= _MAX_INT_DIGITS:
        return int(text)
    v = _NonFinite(math.copysign(math.inf, -1.0 if text.startswith("-") else 1.0))
    v.literal = f"an integer of {digits} digits (too large for a double)"
    return v


#: Text that may hold a float literal too large for a double (an exponent of
#: 3+ digits, or 300+ digits in a row): only then is the slower hook used.
_MAYBE_OVERFLOW = re.compile(r"[eE][+]?0*[1-9][0-9]{2,}|[0-9]{300,}")
#: Text that may hold an integer literal of more than _MAX_INT_DIGITS digits.
_MAYBE_LONG_INT = re.compile(r"[0-9]{%d,}" % (_MAX_INT_DIGITS + 1))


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
        int_hook = _int_literal if _MAYBE_LONG_INT.search(text) else None
        return json.loads(text, object_pairs_hook=_pairs, parse_constant=_constant, parse_float=hook,
                          parse_int=int_hook)
    except json.JSONDecodeError as e:
        raise ModelError("", f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except RecursionError:
        raise ModelError("", f"invalid JSON: nested too deeply (at most {MAX_NESTING} levels of objects "
                             "and arrays)") from None


def check_json_values(v, path=""):
    """Reject duplicate keys, non-finite and absurdly large numbers, and too deep nesting in ``v``.

    Runs before any node is built, so the error names the exact spot even in
    fields no node reads (``root.children[2].comment`` included). Iterative:
    any depth is walked without recursion, and nothing deeper than
    :data:`~.schema.MAX_NESTING` passes (every later stage recurses).
    """
    stack = [(v, path, 0)]
    while stack:
        v, path, depth = stack.pop()  # path: lazy (validate.spelled), spelled when reported
        if isinstance(v, dict):
            items = v.items()
            for k in getattr(v, "duplicates", ()):
                raise ModelError(validate.join(validate.spelled(path), k),
                                 "duplicate key (JSON keeps only the last one)")
        elif isinstance(v, list):
            if _plain_floats(v):
                continue
            items = enumerate(v)
        else:
            _check_scalar(v, validate.spelled(path))
            continue
        if depth >= MAX_NESTING and v:
            raise too_deep(validate.spelled(path))
        kids = []
        for k, c in items:
            if isinstance(c, (dict, list)):
                kids.append((c, (path, k), depth + 1))
            elif isinstance(c, (int, float)) and not isinstance(c, bool) and (
                    type(c) is _NonFinite or not -MAX_MAGNITUDE <= c <= MAX_MAGNITUDE):
                # checked (and reported) once what precedes it in the file is
                kids.append((c, (path, k), depth + 1))
                break
        # Reversed so the first offending value in file order is reported.
        stack.extend(reversed(kids))


def _plain_floats(v):
    """Is list ``v`` plain finite floats within range (a vector, a matrix row)? Checked in a few
    C calls: most of a scene's lists are such, and a walk of their numbers one by one in
    Python was most of a Blender update's scene check. Anything else takes the slow walk."""
    if not v or set(map(type, v)) != _FLOAT:  # (the literals NaN, Infinity are a float subclass)
        return False
    try:
        total = math.fsum(v)  # NaN or infinite if any is
    except OverflowError:  # finite values past a double's range together: out of range anyway
        return False
    return math.isfinite(total) and -MAX_MAGNITUDE <= min(v) and max(v) <= MAX_MAGNITUDE


_FLOAT = {float}


def too_deep(path):
    """The refusal of a document nested deeper than :data:`~.schema.MAX_NESTING`, at its top-level key."""
    top = path.split(".")[0].split("[")[0]
    return ModelError(top, f"nested too deeply (more than {MAX_NESTING} levels of objects and arrays); "
                           "flatten the tree (a sum or union takes any number of children)")


def _check_scalar(v, path):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return
    if isinstance(v, float) and not math.isfinite(v):
        if isinstance(v, _NonFinite):  # the JSON literal as written: NaN, Infinity, 1e999
            raise ModelError(path, f"must be a finite number, got {v.literal}")
        # a float built in code (the Blender layer, scripts): the node readers' wording
        raise ModelError(path, "must be finite (got NaN or infinity)")
    if abs(v) > MAX_MAGNITUDE:
        shown = f"{v:.3g}" if isinstance(v, float) or abs(v) < 10**300 else \
            f"an integer of about {int(v.bit_length() * 0.30103) + 1} digits"
        raise ModelError(path, f"{shown} is out of range (a scene's numbers must be within "
                         f"+-{MAX_MAGNITUDE:.0e})")
