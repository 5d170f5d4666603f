"""What every command of the command line shares: exit codes, the one-line error, argument types.

Bad input (a malformed or invalid scene, an impossible option, a request
over the memory budget) prints ONE line on stderr,
``error: scene.json: root.children[3].radius: must be > 0``, and the
command exits with :data:`EXIT_BAD_INPUT`, without a traceback. A bad
option reads ``error: argument --jobs/-j: must be >= 1, got 0 (see python
-m implicit_addon bake --help)``.
"""

import argparse
import re
import sys

import numpy as np

from ..printable import one_line
from ..scene.schema import MAX_RESOLUTION

#: Exit status for bad input (scene, options, budget), like argparse's.
EXIT_BAD_INPUT = 2
#: Exit status for a bug in the engine (an unexpected exception).
EXIT_INTERNAL = 1
#: Exit status after Ctrl-C.
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A bad command-line option (reported as one line, exit 2)."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line naming the command's ``--help``."""

    def error(self, message):
        raise UsageError(f"{message} (see {self.prog} --help)")


def fail(where, message):
    """Print the one-line error and return the bad-input exit status.

    Line breaks in the message become spaces and other control characters
    are escaped (a name from a file cannot add a line or drive the terminal).
    """
    text = f"{where}: {message}" if where else str(message)
    print("error: " + one_line(text), file=sys.stderr)
    return EXIT_BAD_INPUT


# ----------------------------------------------------------------------
# argument types: each raises ArgumentTypeError with what is wrong
# ----------------------------------------------------------------------
_UNITS = {"": 1, "b": 1, "k": 1e3, "kb": 1e3, "kib": 1024, "m": 1e6, "mb": 1e6, "mib": 1024**2,
          "g": 1e9, "gb": 1e9, "gib": 1024**3, "t": 1e12, "tb": 1e12, "tib": 1024**4}


def parse_bytes(text):
    """``"2GiB"`` / ``"512MB"`` / ``"1e9"`` -> bytes (int)."""
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*([A-Za-z]*)\s*", text)
    if not m or m.group(2).lower() not in _UNITS:
        raise argparse.ArgumentTypeError(f"not a size: {text!r} (e.g. 2GiB, 512MB)")
    try:
        v = float(m.group(1)) * _UNITS[m.group(2).lower()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size: {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return int(v)


def positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def resolution(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if v < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2, got {v}")
    if v > MAX_RESOLUTION:
        raise argparse.ArgumentTypeError(f"must be <= {MAX_RESOLUTION}, got {v}")
    return v


def unit_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
    return v


def finite_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def whole_number(text):
    """An integer >= 1 (worker counts, repetitions)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def integer_list(lo, hi):
    """Type of a comma-separated list of integers within ``lo..hi`` (``"10,100,1000"``)."""

    def parse(text):
        try:
            values = [int(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"takes comma-separated integers, got {text!r}") from None
        if not values:
            raise argparse.ArgumentTypeError("needs at least one value")
        bad = [v for v in values if not lo <= v <= hi]
        if bad:
            raise argparse.ArgumentTypeError(f"each value must be within {lo}..{hi}, got {bad[0]}")
        return values

    return parse
