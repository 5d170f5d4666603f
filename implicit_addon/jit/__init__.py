"""Compiled kernels (numba) for the polygonizer's hot loops, with NumPy as the reference.

The polygonizer's inner loops — the interval culling and the sampling of
point blobs on the lattice blocks (:mod:`.balls`), the sampling of segment
packs (:mod:`.segments`: bones, capsules, curves), marching cubes over the
active cells (:mod:`.marching`) and the vertex gradients for the normals —
are written twice: vectorized NumPy (always there, the reference) and plain
loops compiled by numba, used once they are compiled. Both give the same
mesh: the loops make the same floating-point operations in the same order
(no fast-math, no fused multiply-add), so samples, vertices, faces,
normals and attributes are bitwise equal (``tests/jit/test_jit.py``), and a
run may switch from one to the other at any point. The compiled marching
cubes also lists the mesh's edges, which spares Blender its edge rebuild.

numba is optional: the extension bundles it (``blender_manifest.toml``).
Without it, with the environment variable ``IMPLICIT_JIT=0``, or after
:func:`set_enabled(False) <set_enabled>`, everything runs in NumPy.

Compiling takes seconds (numba's first compilation on a machine; later
sessions load it from numba's disk cache, ``cache=True``: next to this
package when it is writable, else in the user's cache folder; see
``docs/performance.md`` for both latencies). Nothing is imported or
compiled at import time. By default the first call that wants the kernels
starts compiling them in a background thread and gets NumPy meanwhile, so
an artist never waits for the compiler; ``IMPLICIT_JIT=wait`` (the
benchmark) or ``kernels(wait=True)`` block until they are ready instead.
"""

import os
import threading
import time

_MODE = os.environ.get("IMPLICIT_JIT", "1").strip().lower()
_STATE = {
    "enabled": _MODE not in ("0", "false", "no", "off"),
    "wait": _MODE == "wait",
    "kernels": None,  # the namespace once ready; False when numba cannot be used
    "thread": None,
    "error": "",
    "seconds": None,
}
_LOCK = threading.Lock()
_READY = threading.Event()
_LOCAL = threading.local()  # the warm-up thread sees the kernels before they are published


def set_enabled(flag):
    """Use the compiled kernels (``True``, once numba has compiled them) or NumPy only (``False``).

    Returns the previous setting, so a caller can restore it.
    """
    old = _STATE["enabled"]
    _STATE["enabled"] = bool(flag)
    return old


def enabled():
    """Whether the compiled kernels run now (switched on, and compiled); never waits."""
    return kernels() is not None


def kernels(wait=None):
    """The compiled kernels as a namespace (``balls``, ``marching``), or None to use NumPy.

    None while they are being compiled (the first call starts that in a
    background thread), when numba is missing or failed, or when switched
    off. ``wait=True`` (default: ``IMPLICIT_JIT=wait``) compiles or loads
    them first and then returns them.
    """
    if not _STATE["enabled"]:
        return None
    warming = getattr(_LOCAL, "kernels", None)
    if warming is not None:
        return warming
    ready = _STATE["kernels"]
    if ready is not None:
        return ready or None
    if _STATE["wait"] if wait is None else wait:
        _start()
        _READY.wait()
        return _STATE["kernels"] or None
    _start()
    return None


def wait(timeout=None):
    """Block until the kernels are compiled (or known unusable); True when they are ready."""
    if not _STATE["enabled"]:
        return False
    _start()
    _READY.wait(timeout)
    return bool(_STATE["kernels"])


def status():
    """``{"ready", "error", "seconds"}``: compiled or not, why not, how long it took."""
    return {"ready": bool(_STATE["kernels"]), "error": _STATE["error"], "seconds": _STATE["seconds"]}


def _start():
    with _LOCK:
        if _STATE["thread"] is None and _STATE["kernels"] is None:
            _STATE["thread"] = threading.Thread(target=_compile, name="implicit-jit", daemon=True)
            _STATE["thread"].start()


def _compile():
    """Import numba and the kernels, run them once on a small model (compiles or loads them)."""
    t0 = time.perf_counter()
    result = False
    try:
        import numba  # noqa: F401
    except ImportError as exc:
        _STATE["error"] = f"numba is not available ({exc})"
    else:
        try:
            from types import SimpleNamespace

            ns = SimpleNamespace(balls=_load("balls"), marching=_load("marching"), segments=_load("segments"),
                                 binning=_load("binning"), wyvill=_load("wyvill"))
            _LOCAL.kernels = ns
            try:
                _warm_up()
            except Exception:
                # a disk cache that does not load (written by another copy, a stale or
                # broken file): compile again without it rather than fall back to NumPy
                _without_disk_cache(ns)
                _warm_up()
            result = ns
        except Exception as exc:  # a broken numba must never break meshing: NumPy takes over
            _STATE["error"] = f"{type(exc).__name__}: {exc}"
        finally:
            _LOCAL.kernels = None
    _STATE["seconds"] = time.perf_counter() - t0
    _STATE["kernels"] = result
    _READY.set()


def _load(name):
    """Kernel module ``name`` (this folder's ``name.py``), under a module name of its own.

    numba's disk cache refers to the module a function was compiled in by its
    name, so the same file imported under two package names (``implicit_addon``
    in a script, ``bl_ext.user_default.implicit_modeling.implicit_addon`` in
    Blender, ``implicit_modeling.implicit_addon`` in the add-on's tests) would
    find the other's cache and fail to load it. The kernel modules import only
    NumPy and numba, so they load as top-level modules named after their file's
    location instead: one name per copy of the add-on, whatever imports it.
    """
    import hashlib
    import importlib.util
    import sys

    path = os.path.realpath(os.path.join(os.path.dirname(__file__), name + ".py"))  # symlinks resolved
    modname = f"_implicit_jit_{name}_{hashlib.sha1(path.encode()).hexdigest()[:12]}"
    module = sys.modules.get(modname)
    if module is None:
        spec = importlib.util.spec_from_file_location(modname, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[modname] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[modname]
            raise
    return module


def _without_disk_cache(ns):
    """Forget the kernels' cache entries (rewritten by the next compilation), or bypass the cache."""
    from numba.core.caching import NullCache
    from numba.core.dispatcher import Dispatcher

    for module in vars(ns).values():
        for obj in vars(module).values():
            if isinstance(obj, Dispatcher):
                try:
                    obj._cache.flush()
                except Exception:  # a cache folder we may not write: compile without it
                    obj._cache = NullCache()


_WARM_UPS = []


def add_warm_up(fn):
    """Have the compiling thread call ``fn()`` once: code that runs every kernel on a small input.

    numba compiles a kernel on its first call, for the argument types of that
    call, so the thread must make the calls the real runs make (the
    polygonizer registers a tiny polygonization). A kernel no warm-up
    reached compiles on its first real call instead, in the caller's thread.
    """
    if fn not in _WARM_UPS:
        _WARM_UPS.append(fn)


def _warm_up():
    for fn in list(_WARM_UPS):
        fn()
