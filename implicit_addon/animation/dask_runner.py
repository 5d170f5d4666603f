"""Bake frame chunks on a Dask distributed cluster (``bake --scheduler tcp://HOST:PORT``).

The client (the machine running ``python -m implicit_addon bake``) cuts the
frames into chunks of ``chunk_size``, submits one task per chunk and writes
every frame file itself as results arrive, through the same
:class:`~.cache.CacheWriter` a local bake uses. The workers only mesh: they
return each frame's :class:`~implicit_addon.meshing.mesh.Mesh` and scene
hash, they never touch the cache folder. Hence

- the files are byte-identical to a local bake's (same encoder, same data);
- the workers need the engine (``pip install`` it, or put the extension's
  folder on their ``PYTHONPATH``) but no shared disk and no ``pxr``;
- a worker that dies mid-chunk leaves nothing behind: Dask reschedules the
  chunk on another worker (up to ``distributed.scheduler.allowed-failures``
  times, 3 by default), and a frame that arrives twice is written twice with
  the same bytes.

Progress is per frame: each frame of a finished chunk is reported as it is
written.

Dask is an optional dependency of the command line (``pip install
"dask[distributed]"``), never bundled in the Blender extension.
"""

from ..errors import ModelError

#: What to install for ``--scheduler``.
DASK_PACKAGE = 'dask[distributed]'


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ModelError("scheduler", f"baking on a Dask cluster needs the {DASK_PACKAGE} package "
                                      f"(pip install \"{DASK_PACKAGE}\")") from None
    return distributed


def chunks(frames, size):
    """``frames`` cut into consecutive lists of at most ``size``."""
    size = int(size)
    if size < 1:
        raise ModelError("chunk_size", "must be >= 1")
    return [list(frames[i:i + size]) for i in range(0, len(frames), size)]


def mesh_chunk(scene, frames, settings, mesh_one, before_frame=None):
    """Mesh ``frames`` with ``mesh_one(scene, frame, settings) -> (mesh, scene_hash)`` (on a worker).

    Returns ``[(frame, mesh, scene_hash), ...]``; bad input comes back as
    ``("error", path, message)`` (a plain tuple, which pickles whatever the
    exception class).
    """
    out = []
    for f in frames:
        if before_frame is not None:
            before_frame(f)
        try:
            mesh, h = mesh_one(scene, f, settings)
        except ModelError as e:
            return ("error", e.path, e.message)
        out.append((f, mesh, h))
    return out


class DaskRunner:
    """Runs a bake's frames on the cluster of a ``distributed.Client``."""

    def __init__(self, client, own_client):
        self.client, self.own_client = client, own_client

    def run(self, scene, frames, settings, writer, mesh_one, progress=None, chunk_size=1, before_frame=None):
        """Mesh ``frames`` on the cluster, writing each into ``writer`` (see the module docs)."""
        distributed = _distributed()
        parts = chunks(frames, chunk_size)
        # The scene travels inside each task, not scattered: scattered data dies with the
        # worker that holds it, and a task that needs it could no longer be retried.
        futures = [self.client.submit(mesh_chunk, scene, part, settings, mesh_one, before_frame,
                                      pure=False)
                   for part in parts]
        try:
            for future in distributed.as_completed(futures):
                try:
                    result = future.result()
                except distributed.KilledWorker as e:
                    raise ModelError("scheduler", f"Dask gave up on a chunk after its workers died ({e})") \
                        from None
                if isinstance(result, tuple):
                    raise ModelError(result[1], result[2])
                for f, mesh, h in result:
                    entry = writer.encode(f, mesh, h)
                    writer.record([entry])
                    if progress:
                        progress(entry)
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise

    def close(self):
        if self.own_client:
            self.client.close()


def connect(scheduler, timeout=10):
    """A :class:`DaskRunner` on ``scheduler`` (an address or a ``distributed.Client``)."""
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        return DaskRunner(scheduler, own_client=False)
    try:
        client = distributed.Client(str(scheduler), timeout=timeout)
    except (OSError, TimeoutError) as e:
        raise ModelError("scheduler", f"cannot reach the Dask scheduler at {scheduler} ({e})") from None
    return DaskRunner(client, own_client=True)
