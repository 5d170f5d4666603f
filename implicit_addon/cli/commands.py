"""The command line, ``python -m implicit_addon COMMAND ...``: one parser tree and its entry point.

Commands
--------
``mesh``, ``info``, ``check``, ``flatten``
    Scene files: polygonize, describe, validate, write self-contained
    (:mod:`.scenes`).
``bake``
    Mesh every frame of an animated scene into a cache (:mod:`.bake`).
``bench``
    Speed and agreement with Blender's metaballs (:mod:`.bench`); with ``--attributes``, what the
    per-vertex attributes and the export marker cost (:mod:`.bench_attributes`).

Every command's options are in :func:`build_parser`. Bad input (a malformed
or invalid scene, an impossible option, a request over the memory budget)
prints ONE line on stderr, ``error: scene.json: root.children[3].radius:
must be > 0``, and exits with status 2, without a traceback; a bug in the
engine prints one line too (``--debug`` or ``IMPLICIT_DEBUG=1`` show its
traceback) and exits with status 1.
"""

import contextlib
import os
import signal
import sys
import threading
from pathlib import Path

from ..animation.bake import DEFAULT_FORMAT, ENGINE_FORMATS, VELOCITY_MODES
from ..errors import ModelError
from ..jit import threads
from ..meshing.backends import MESHERS
from ..printable import one_line
from ..scene.schema import MAX_NODES
from . import bake, bench, bench_attributes, bench_particles, host, scenes
from .options import (
    EXIT_BAD_INPUT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    Parser,
    UsageError,
    fail,
    finite_float,
    integer_list,
    parse_bytes,
    positive_float,
    resolution,
    unit_float,
    whole_number,
)

#: Default of ``mesh --max-work``: about an hour of the slowest kernels.
MAX_WORK = 1e11


class _CommandParser(Parser):
    """The top of the tree: an unknown option is reported with the help of its command."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.commands = {}  # name -> the command's parser (build_parser fills it)

    def parse_args(self, args=None, namespace=None):
        args, extras = self.parse_known_args(args, namespace)
        if extras:
            self.commands.get(getattr(args, "command", None), self).error(
                "unrecognized arguments: " + " ".join(extras))
        return args


def _bench(args):
    if args.threads is not None:  # here and in the peak-memory processes the bench starts
        os.environ["IMPLICIT_THREADS"] = str(args.threads)
        threads.set_threads(args.threads)
    writer = None if args.no_blender else host.extension_mesh_writer()
    if args.attributes:
        return bench_attributes.cmd(args, mesh_writer=writer)
    if "particles" not in args.cases:
        return bench.cmd_bench(args, mesh_writer=writer)

    def particles(**kw):  # run by the bench after its other cases, on its Blender
        return bench_particles.run_particles(args.particles or bench_particles.COUNTS,
                                             args.particle_res or bench_particles.RESOLUTIONS,
                                             memory=not args.no_memory, **kw)

    return bench.cmd_bench(args, mesh_writer=writer, more_cases=particles)


def build_parser():
    """The parser of every command (``args.run(args)`` runs the chosen one)."""
    p = _CommandParser(prog="python -m implicit_addon", description="Implicit Modeling field engine.")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    def command(name, run, **kw):
        c = p.commands[name] = sub.add_parser(name, **kw)
        c.set_defaults(run=run)
        return c

    def loading(c):
        """The options of reading a scene: include confinement, node limit."""
        c.add_argument("--allow-include-outside", action="store_true",
                       help="let include nodes name files outside the including file's folder")
        c.add_argument("--max-nodes", type=whole_number, default=MAX_NODES, metavar="N",
                       help=f"most nodes of the tree with its includes expanded (default {MAX_NODES})")

    m = command("mesh", scenes.cmd_mesh, help="polygonize a scene into a PLY or OBJ mesh")
    m.add_argument("scene", help="scene file (.json), or - for standard input")
    m.add_argument("-o", "--output", required=True, help="output mesh: .ply or .obj")
    dens = m.add_mutually_exclusive_group()
    dens.add_argument("--voxel-size", type=positive_float, help="grid cell size in scene units")
    dens.add_argument("--resolution", type=resolution, help="voxels along the longest side of the bounds")
    m.add_argument("--bounds", type=finite_float, nargs=6,
                   metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   help="region to mesh (default: the scene's bounds, else the model's)")
    m.add_argument("--mesher", choices=MESHERS, help="marching-cubes back end (default: scene or auto)")
    m.add_argument("--adaptivity", type=unit_float, help="0..1, merge flat regions (OpenVDB mesher)")
    m.add_argument("--ascii", action="store_true", help="ASCII PLY instead of binary")
    m.add_argument("--no-attributes", action="store_true", help="positions and normals only")
    m.add_argument("--curvature", action="store_true", help="also write mean/Gaussian curvature")
    m.add_argument("--budget", type=parse_bytes, metavar="SIZE", help="memory budget, e.g. 2GiB")
    m.add_argument("--allow-empty", action="store_true", help="write an empty mesh instead of failing")
    m.add_argument("--frame", type=finite_float, help="apply the scene's animation at this frame")
    m.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    m.add_argument("--progress", action="store_true",
                   help="report progress on stderr (always on a terminal)")
    m.add_argument("--max-work", type=positive_float, default=MAX_WORK, metavar="N",
                   help=f"refuse a run projected to take more element evaluations (default {MAX_WORK:.0e})")
    loading(m)

    i = command("info", scenes.cmd_info, help="print a scene's tree, bounds and element counts")
    i.add_argument("scene", help="scene file (.json), or - for standard input")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.add_argument("-v", "--verbose", action="store_true", help="element count and bounds of every node")
    i.add_argument("--frame", type=finite_float, help="apply the scene's animation at this frame")
    i.add_argument("--budget", type=parse_bytes, metavar="SIZE", help="memory budget, e.g. 2GiB")
    loading(i)

    c = command("check", scenes.cmd_check, help="validate scene files (one line each)")
    c.add_argument("scenes", nargs="+")
    c.add_argument("--budget", type=parse_bytes, metavar="SIZE", help="memory budget, e.g. 2GiB")
    loading(c)

    f = command("flatten", scenes.cmd_flatten, help="write a scene as one self-contained, normalized file")
    f.add_argument("scene", help="scene file (.json), or - for standard input")
    f.add_argument("-o", "--output", required=True, help="output scene (.json)")
    f.add_argument("--frame", type=finite_float,
                   help="bake the animation at this frame into a static scene (the tracks are dropped)")
    f.add_argument("--budget", type=parse_bytes, metavar="SIZE", help="memory budget, e.g. 2GiB")
    loading(f)

    b = command("bench", _bench, help="speed and agreement with Blender's metaballs",
                description=bench.DESCRIPTION)
    b.add_argument("--cases", type=bench.case_list, default=list(bench.DEFAULT_CASES),
                   help=f"scenes to run, comma separated, of {', '.join(bench.CASES)} "
                        f"(default {', '.join(bench.DEFAULT_CASES)})")
    b.add_argument("--particles", type=integer_list(1, 10_000_000), default=None,
                   help="blob counts of the particles case (default 10000,100000,1000000)")
    b.add_argument("--particle-res", type=integer_list(8, 1024), default=None,
                   help="resolutions of the particles case (default 128,256)")
    b.add_argument("--no-memory", action="store_true",
                   help="particles case: skip the peak-memory subprocess")
    b.add_argument("--balls", type=integer_list(1, 1_000_000), default=[10, 100, 1000],
                   help="ball counts (comma separated)")
    b.add_argument("--res", type=integer_list(8, 1024), default=[64, 128, 256],
                   help="resolutions (comma separated)")
    b.add_argument("--reps", type=whole_number, default=5, help="repetitions per case (interleaved)")
    b.add_argument("--no-skeleton", action="store_true", help="skip the skeleton scene")
    b.add_argument("--no-blender", action="store_true", help="do not use bpy even if importable")
    b.add_argument("--mesher", default="auto", choices=MESHERS, help="polygonizer backend (default auto)")
    b.add_argument("--naive-max", type=int, default=256, help="skip the naive baseline above this resolution")
    b.add_argument("--no-jit", action="store_true",
                   help="NumPy only: no compiled kernels (the same meshes, the speed without numba)")
    b.add_argument("--vs-numpy", action="store_true",
                   help="also time each from-scratch run without the compiled kernels, interleaved")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--threads", type=whole_number, default=None, metavar="N",
                   help="threads of the compiled kernels (default: one per CPU, or IMPLICIT_THREADS)")
    b.add_argument("--clock", choices=sorted(bench.CLOCKS), default="wall",
                   help="time with the wall clock (default) or this process's CPU time (cpu: steadier "
                        "on a loaded machine; Blender's threads count too)")
    b.add_argument("--attributes", action="store_true",
                   help="measure instead what the attribute groups (colors, rest coordinates) and the "
                        "export marker (a pass-through modifier) cost")

    k = command("bake", bake.cmd_bake, help="mesh every frame of an animated scene into a cache directory",
                description=bake.DESCRIPTION)
    k.add_argument("scene", nargs="?",
                   help="scene file (JSON) with an 'animation' section (not needed with --clear or --verify)")
    k.add_argument("--frames", type=bake.frames,
                   help="frames, e.g. 1-48, 1-48:2, 1,5,9 (default: the animation's range)")
    k.add_argument("--out", "-o", required=True, help="cache directory")
    k.add_argument("--format", choices=ENGINE_FORMATS, default=DEFAULT_FORMAT,
                   help="frame files: usd (default; needs usd-core) or npz")
    k.add_argument("--jobs", "-j", type=whole_number, default=1, help="worker processes (default 1)")
    k.add_argument("--scheduler", metavar="ADDRESS",
                   help="mesh the frames on a Dask cluster, e.g. tcp://HOST:8786 (needs dask[distributed])")
    k.add_argument("--chunk-size", type=whole_number, default=1, help="frames per Dask task (default 1)")
    loading(k)
    g = k.add_mutually_exclusive_group()
    g.add_argument("--voxel-size", type=float, help="voxel size (default: the scene's)")
    g.add_argument("--resolution", type=int, help="voxels along the longest side (default: the scene's)")
    k.add_argument("--mesher", choices=MESHERS)
    k.add_argument("--adaptivity", type=float)
    k.add_argument("--velocity", choices=VELOCITY_MODES, default="full",
                   help="per-vertex velocity for motion blur (default full)")
    k.add_argument("--budget", type=parse_bytes, help="memory budget per frame, e.g. 2GiB or 512MB")
    k.add_argument("--overwrite", action="store_true",
                   help="replace a cache of another scene, other settings or format in --out")
    m = k.add_mutually_exclusive_group()
    m.add_argument("--clear", action="store_true", help="only delete the cache in --out")
    m.add_argument("--verify", action="store_true",
                   help="only check the cache in --out: every frame of --frames (default: the indexed ones) "
                        "present and intact (exit 2 if not)")
    k.add_argument("--quiet", "-q", action="store_true")
    return p


def main(argv=None):
    """Run the CLI; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    for stream in (sys.stdout, sys.stderr):  # names in any script on any console, never a crash
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    debug = "--debug" in argv[:1]
    with _terminate_as_interrupt():
        return _main(argv, debug)


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (``kill``, a job scheduler) stops a run like Ctrl-C: temporary files are removed.

    Only where signals can be handled (the main thread); the previous
    handler is restored after the run.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGTERM"):
        yield
        return

    def stop(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main(argv, debug):
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except UsageError as e:
            return fail("", e)
        except SystemExit as e:  # --help printed the help
            return e.code if isinstance(e.code, int) else 0
        if args.command is None:
            parser.print_help(sys.stderr)
            return EXIT_BAD_INPUT
        rc = args.run(args)
        return 0 if rc is None else int(rc)
    except KeyboardInterrupt:
        print("error: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `info | head`
        return 0
    except ModelError as e:  # raised outside the usual places: still bad input
        return fail("", e)
    except MemoryError:
        return fail("", "out of memory: lower the resolution or --budget, or simplify the scene")
    except Exception as e:
        if debug or os.environ.get("IMPLICIT_DEBUG"):
            raise
        return _internal(e)


def _internal(e):
    where = ""
    tb = e.__traceback__
    while tb is not None:
        where = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}"
        tb = tb.tb_next
    print(
        one_line(f"error: internal error{where}: {type(e).__name__}: {e} "
                 "(please report it; rerun with --debug for a traceback)"),
        file=sys.stderr,
    )
    return EXIT_INTERNAL
