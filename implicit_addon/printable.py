"""Names made safe to write: control characters escaped, so one name stays one token on one line.

Scene, node and material names come from files and users; written raw into
a line-based format (an OBJ ``usemtl`` line, a PLY header comment, a
terminal line) a newline would start a new ``v``, ``f`` or ``mtllib`` line,
a carriage return or an escape sequence would rewrite the terminal.
:func:`printable` escapes every character that can break a line or control a
device, Python-style (``\\n`` -> ``\\x0a``, U+2028 -> ``\\u2028``), and
:func:`unprintable` undoes it.
"""

import re
import unicodedata

#: Characters always escaped: C0 and C1 controls, DEL, and every character
#: ``str.splitlines`` breaks at (U+2028, U+2029 and the C0/C1 separators);
#: lone surrogates (which no UTF-8 file can hold) are escaped too.
_CONTROL = "".join(chr(c) for c in (*range(0x20), *range(0x7F, 0xA0))) + "\u2028\u2029"


def printable(text, also="", ascii=False):
    """``text`` with control and line-break characters escaped as ``\\xNN`` / ``\\uNNNN``.

    Parameters
    ----------
    text : str
    also : str
        More characters to escape (a format's own specials: ``#`` in OBJ).
        A backslash is escaped as ``\\x5c`` whenever it is listed here or
        ``ascii`` is set, so the result can be read back with
        :func:`unprintable` and never ends in a backslash (a line
        continuation in OBJ).
    ascii : bool
        Escape every non-ASCII character too (a PLY header is ASCII).
    """
    text = str(text)
    special = set(_CONTROL) | set(also)
    if ascii:
        special.add("\\")
    if text.isprintable() and not special.intersection(text) and (text.isascii() or not ascii):
        return text
    out = []
    for ch in text:
        code = ord(ch)
        if ch in special or (ascii and code > 0x7E) or unicodedata.category(ch) == "Cs":
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000
                       else f"\\U{code:08x}")
        else:
            out.append(ch)
    return "".join(out)


_ESCAPE = re.compile(r"\\(x[0-9a-f]{2}|u[0-9a-f]{4}|U[0-9a-f]{8})")


def unprintable(text):
    """Undo :func:`printable` (given the backslash was escaped too)."""
    return _ESCAPE.sub(lambda m: chr(int(m.group(1)[1:], 16)), text)


def one_line(text):
    """``text`` as one line: line breaks become spaces, other control characters are escaped."""
    text = re.sub(r"[\r\n\u2028\u2029\x0b\x0c\x1c-\x1e\x85]+", " ", str(text))
    return printable(text)
