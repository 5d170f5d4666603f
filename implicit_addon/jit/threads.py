"""Running a compiled kernel on several cores: contiguous parts, one thread each.

The compiled kernels release the GIL (``nogil=True``), so plain Python
threads run them in parallel. Work is split only where the parts are
independent and each result is computed exactly as in one call — blocks
of the lattice, vertices, a slab of grid cells — so the mesh is bitwise
the same whatever the thread count (``tests/jit/test_threads.py``). That is
also why numba's own ``parallel=True`` is not used: its default threading
layer aborts when two Python threads launch parallel kernels at once (the
add-on meshes in a worker thread while Blender's main thread may mesh too),
and its reductions do not keep a summation order.

``IMPLICIT_THREADS=1`` (or :func:`set_threads(1) <set_threads>`) keeps every
kernel in the calling thread; the default is one thread per CPU this
process may use, at most :data:`MAX_THREADS`.
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

#: More threads than this gain little on the kernels' sizes (a lattice of a few thousand blocks).
MAX_THREADS = 8
#: Below this much work (in the caller's units, e.g. block-ball pairs) one thread is faster.
MIN_SPLIT = 2_000

_LOCK = threading.Lock()
_STATE = {"threads": None, "pool": None}


def _default_threads():
    text = os.environ.get("IMPLICIT_THREADS", "").strip()
    if text:
        try:
            return max(1, min(int(text), MAX_THREADS))
        except ValueError:
            pass  # a malformed setting: the default, not a crash at meshing time
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # macOS and Windows have no affinity call
        cpus = os.cpu_count() or 1
    return max(1, min(cpus, MAX_THREADS))


def threads():
    """How many threads a split kernel uses (1: no split)."""
    if _STATE["threads"] is None:
        _STATE["threads"] = _default_threads()
    return _STATE["threads"]


def set_threads(count):
    """Use ``count`` threads (None: the default again); returns the previous setting."""
    old = threads()
    _STATE["threads"] = None if count is None else max(1, min(int(count), MAX_THREADS))
    return old


def _pool():
    with _LOCK:
        if _STATE["pool"] is None:
            # created on first use (nothing runs at import time); idle workers exit at shutdown()
            _STATE["pool"] = ThreadPoolExecutor(MAX_THREADS - 1, thread_name_prefix="implicit-split")
        return _STATE["pool"]


def shutdown():
    """Stop the pool's threads (after the running parts end); the next split starts a new pool."""
    with _LOCK:
        pool, _STATE["pool"] = _STATE["pool"], None
    if pool is not None:
        pool.shutdown(wait=True)


def cuts(weights, parts=None, minimum=MIN_SPLIT):
    """Boundaries ``0 = c_0 <= ... <= c_k = len(weights)`` of ``k`` parts of about equal total weight.

    ``weights`` (N,) non-negative work per item. Returns a list of ints;
    one part (``[0, N]``) when the total is below ``minimum`` (the work
    a thread's start-up would not pay for) or one thread is in use.
    """
    weights = np.asarray(weights, dtype=np.float64)
    n = len(weights)
    parts = threads() if parts is None else int(parts)
    total = float(weights.sum()) if n else 0.0
    if parts <= 1 or n < 2 or total < minimum:
        return [0, n]
    acc = np.cumsum(weights)
    inner = np.searchsorted(acc, total * np.arange(1, parts) / parts, side="left") + 1
    return [0] + sorted(set(int(c) for c in np.clip(inner, 1, n - 1))) + [n]


def even_cuts(n, minimum=MIN_SPLIT):
    """:func:`cuts` of ``n`` items of equal work."""
    return cuts(np.ones(int(n)), minimum=minimum)


def run(calls):
    """Call each of ``calls`` (zero-argument functions), in parallel; their results in order.

    The first runs in the calling thread, the others in the shared pool; an
    exception in any is raised here after all have finished.
    """
    if len(calls) <= 1:
        return [call() for call in calls]
    futures = [_pool().submit(call) for call in calls[1:]]
    first = None
    try:
        first = calls[0]()
    finally:
        rest = [f.exception() for f in futures]  # wait for every part before raising anything
    for exc in rest:
        if exc is not None:
            raise exc
    return [first] + [f.result() for f in futures]
