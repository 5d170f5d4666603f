"""The ``bake`` command: mesh every frame of an animated scene into a cache folder.

``python -m implicit_addon bake SCENE.json --frames 1-48 --out CACHE --jobs 4``
(``--format npz``, ``--scheduler tcp://HOST:8786`` for a Dask cluster,
``--verify`` to check a cache, ``--clear`` to delete one); the cache format
and the baking itself are :mod:`implicit_addon.animation.bake`. Its options
are in the parser tree of :mod:`.commands`.
"""

import argparse
import sys
import time

from ..animation.bake import BakeSettings, Cache, bake, clear_cache, parse_frames
from ..errors import ModelError
from ..scene.schema import LoadLimits
from .options import EXIT_BAD_INPUT, EXIT_INTERRUPTED, fail

DESCRIPTION = ("Mesh every frame of an animated scene into a cache folder: one USD layer per frame "
               "combined by bake.usda (default), or one .npz per frame; see docs/animation.md.")


def frames(text):
    """Argument type of ``--frames``: a spec :func:`~implicit_addon.animation.bake.parse_frames` reads."""
    try:
        parse_frames(text)
    except ModelError as e:
        raise argparse.ArgumentTypeError(e.message) from None
    return text


def one_line(text):
    return " ".join(str(text).split())


def cmd_verify(args):
    """``--verify``: every expected frame present and intact; exit 2 listing what is not."""
    try:
        cache = Cache(args.out)
        expected = parse_frames(args.frames) if args.frames else cache.frames
        if not expected:
            return fail("", f"{args.out}: the cache holds no frames")
        problems = cache.problems(expected)
    except ModelError as e:
        return fail("", one_line(e))
    if problems:
        first = problems[min(problems)]
        missing = sorted(f for f in problems if f not in cache.frames)
        what = f"{len(problems)} of {len(expected)} frames bad or missing"
        if missing:
            what += f" (missing: {_ranges(missing)})"
        return fail("", one_line(f"{args.out}: {what}; first: {first}"))
    if not args.quiet:
        print(f"{args.out}: {len(expected)} frames verified ({cache.frame_format})")
    return 0


def _ranges(frames):
    out, start = [], None
    for i, f in enumerate(frames):
        if start is None:
            start = f
        if i + 1 == len(frames) or frames[i + 1] != f + 1:
            out.append(str(start) if start == f else f"{start}-{f}")
            start = None
    return ",".join(out)


def cmd_bake(args):
    """Bake (or with ``--clear`` delete, with ``--verify`` check) the cache; returns the exit status."""
    if args.clear:
        try:
            n = clear_cache(args.out)
        except ModelError as e:
            return fail("", one_line(e))
        if not args.quiet:
            print(f"removed {n} cache files from {args.out}")
        return 0
    if args.verify:
        return cmd_verify(args)
    if not args.scene:
        return fail("", "bake needs a scene file (or --clear / --verify) "
                        "(see python -m implicit_addon bake --help)")
    start = time.perf_counter()

    def report(entry):
        if not args.quiet:
            print(f"frame {entry['frame']}: {entry['vertices']} vertices, {entry['faces']} faces", flush=True)

    try:
        settings = BakeSettings(voxel_size=args.voxel_size, resolution=args.resolution, mesher=args.mesher,
                                adaptivity=args.adaptivity, velocity=args.velocity,
                                budget_bytes=args.budget)
        cache = bake(args.scene, args.out, frames=args.frames, jobs=args.jobs, settings=settings,
                     overwrite=args.overwrite, progress=report, frame_format=args.format,
                     scheduler=args.scheduler, chunk_size=args.chunk_size,
                     limits=LoadLimits(allow_include_outside=args.allow_include_outside,
                                         max_nodes=args.max_nodes))
    except ModelError as e:
        where = getattr(e, "source", None) or (args.scene if e.path or "animation" in str(e) else None)
        if e.path in ("format", "scheduler", "chunk_size"):
            where = None
        return fail("", one_line(f"{where}: {e}" if where else e))
    except KeyboardInterrupt:
        print("error: interrupted; the frames finished so far are in the cache", file=sys.stderr)
        return EXIT_INTERRUPTED
    if not args.quiet:
        print(f"baked {len(cache.frames)} frames into {cache.directory} "
              f"in {time.perf_counter() - start:.1f} s")
    return 0 if cache.frames else EXIT_BAD_INPUT
