"""Reading scene files from disk: regular files only, size-limited, includes confined.

A scene names other files (``include``), so a scene from elsewhere must not
make the loader read whatever it likes: :func:`confined` keeps an included
path inside the folder of the file that includes it (no absolute path, no
``..`` or symbolic link leading out) unless the user allows it, and says so
in the same words whether or not the file outside exists; :func:`read_file`
reads only regular files (a FIFO would block forever, ``/dev/zero`` never
ends) and refuses one larger than the limit before reading it.
"""

import os
import stat
from pathlib import Path, PurePath

from ..errors import ModelError
from ..meshing.budget import format_bytes

#: The option that lifts the confinement, named in the refusal.
ALLOW_OUTSIDE_HINT = "--allow-include-outside, or allow_include_outside=True when loading"


def confined(name, base_dir, allow_outside, where):
    """The resolved path of include ``name``, relative to ``base_dir``.

    Raises ModelError at ``where`` when ``name`` is empty or malformed,
    or (unless ``allow_outside``) absolute or leading out of ``base_dir``,
    the same message whether the target exists or not.
    """
    if not name.strip():
        raise ModelError(where, "must name a file")
    if "\x00" in name:
        raise ModelError(where, "must not contain a NUL character")
    outside = ModelError(where, f"{name!r} leads outside the folder of the including file; an include "
                                f"must name a file in that folder or below it (to allow others: "
                                f"{ALLOW_OUTSIDE_HINT})")
    if PurePath(name).is_absolute() and not allow_outside:
        raise outside
    base = Path(base_dir)
    try:
        file = (base / name).resolve()
        root = base.resolve()
    except (OSError, RuntimeError):  # a symbolic-link loop
        raise ModelError(where, f"{name!r}: cannot resolve the path (a symbolic-link loop?)") from None
    if not allow_outside and not file.is_relative_to(root):
        raise outside
    return file


def read_file(path, max_bytes, shown=None):
    """The bytes of the regular file ``path``; ModelError if it is not one or exceeds ``max_bytes``.

    The file is opened without blocking (a FIFO would wait for a writer)
    and checked with ``fstat`` on the open descriptor, so what is checked
    is what is read. ``shown`` is the name used in messages (default
    ``path``).
    """
    shown = str(path) if shown is None else shown
    flags = os.O_RDONLY
    for name in ("O_NONBLOCK", "O_NOCTTY", "O_BINARY"):  # the ones this platform has
        flags |= getattr(os, name, 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise ModelError("", f"{shown}: no such file") from None
    except IsADirectoryError:
        raise ModelError("", f"{shown}: is a directory, not a scene file") from None
    except OSError as e:
        raise ModelError("", f"{shown}: cannot read ({e.strerror})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ModelError("", f"{shown}: is a directory, not a scene file")
        if not stat.S_ISREG(st.st_mode):
            raise ModelError("", f"{shown}: not a regular file (a device, pipe or socket); a scene must be "
                                 "a file (the command line reads standard input from -)")
        if st.st_size > max_bytes:
            raise ModelError("", too_large(shown, st.st_size, max_bytes))
        chunks, size = [], 0
        while True:  # a file growing while read still stops at the limit
            chunk = os.read(fd, min(1 << 24, max_bytes + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > max_bytes:
                raise ModelError("", too_large(shown, size, max_bytes))
        return b"".join(chunks)
    except OSError as e:
        raise ModelError("", f"{shown}: cannot read ({e.strerror})") from None
    finally:
        os.close(fd)


def too_large(shown, size, limit):
    return (f"{shown}: {format_bytes(size)} is larger than the limit of {format_bytes(limit)} for a "
            "scene file (raise it with max_file_bytes when loading)")
