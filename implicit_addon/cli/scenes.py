"""The commands on scene files: ``mesh``, ``info``, ``check`` and ``flatten``.

``mesh SCENE.json -o OUT.ply``
    Polygonize a scene into a welded mesh with normals (PLY binary or
    ASCII, or OBJ), written atomically: on any error nothing is written and
    an existing output file is left untouched.
``info SCENE.json``
    Print the blob tree, bounds and element counts (``--json`` for tools).
``check SCENE.json ...``
    Validate scene files; one line per file.
``flatten SCENE.json -o OUT.json [--frame F]``
    Write the scene self-contained (includes inlined, every field explicit),
    optionally with its animation baked at one frame.

Their options are in the parser tree of :mod:`.commands`; each ``cmd_*``
takes the parsed arguments and returns the exit status.
"""

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..animation.tracks import Animation
from ..atomic import atomic_write
from ..errors import BudgetError, ModelError
from ..field.bounds import Box
from ..meshing import meshio
from ..meshing.budget import format_bytes
from ..meshing.lattice import DEFAULT_BUDGET
from ..meshing.polygonize import polygonize
from ..printable import printable
from ..scene.files import too_large
from ..scene.readers import read_scene
from ..scene.schema import MAX_NODES, LoadLimits
from ..scene.writers import dump_scene
from .options import fail


def limits_of(args):
    """The :class:`~implicit_addon.scene.schema.LoadLimits` of a command's options."""
    return LoadLimits(allow_include_outside=getattr(args, "allow_include_outside", False),
                      max_nodes=getattr(args, "max_nodes", MAX_NODES),
                      budget_bytes=getattr(args, "budget", None))


def load(path, frame=None, limits=None):
    """``(scene, None)`` or ``(None, exit status)``; ``"-"`` reads the scene from stdin."""
    try:
        if path == "-":
            limit = (limits or LoadLimits()).max_file_bytes
            text = sys.stdin.buffer.read(limit + 1)
            if len(text) > limit:
                raise ModelError("", too_large("<stdin>", len(text), limit))
            scene = read_scene(text, frame, limits)
            scene.source = "<stdin>"
            return scene, None
        return read_scene(Path(path), frame, limits), None
    except ModelError as e:
        # Errors reading the file already name it; errors inside it carry .source.
        where = "<stdin>" if path == "-" else path
        return None, fail(where if hasattr(e, "source") else "", e)


def cmd_mesh(args):
    out = Path(args.output)
    try:
        fmt = meshio.mesh_format(out)
    except ValueError as e:
        return fail(args.output, e)
    if fmt == "ply" and args.ascii:
        fmt = "ply-ascii"
    elif args.ascii:
        return fail(args.output, "--ascii only applies to .ply output")
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        return fail(args.output, "is a directory")
    if not parent.is_dir():
        return fail(args.output, f"directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        return fail(args.output, f"directory {str(parent)!r} is not writable")

    scene, rc = load(args.scene, args.frame, limits_of(args))
    if scene is None:
        return rc
    settings = scene.mesh_settings()
    if args.voxel_size is not None or args.resolution is not None:
        settings["voxel_size"], settings["resolution"] = args.voxel_size, args.resolution
    if args.bounds is not None:
        lo, hi = np.array(args.bounds[:3]), np.array(args.bounds[3:])
        if not np.all(hi > lo):
            return fail("--bounds", "each max must be greater than its min")
        settings["bounds"] = Box(lo, hi)
    if args.mesher is not None:
        settings["mesher"] = args.mesher
    if args.adaptivity is not None:
        settings["adaptivity"] = args.adaptivity

    # The budget covers the whole run: what the tree took is not the meshing's to spend.
    budget = (DEFAULT_BUDGET if args.budget is None else args.budget) - scene.tree_bytes
    if budget <= 0:
        return fail(args.scene, BudgetError("budget_bytes", f"the tree alone takes about "
                                            f"{format_bytes(scene.tree_bytes)}, the whole memory budget; "
                                            "raise it with --budget"))
    start = time.perf_counter()
    line = ProgressLine(sys.stderr) if args.progress or sys.stderr.isatty() else None
    try:
        if args.no_attributes:
            settings["attributes"] = False
        mesh = polygonize(
            scene.model,
            curvature=args.curvature,
            budget_bytes=budget,
            progress=line,
            max_work=args.max_work,
            **settings,
        )
    except BudgetError as e:
        return fail(args.scene, e)
    except ModelError as e:
        return fail(args.scene, e)
    except MemoryError:
        return fail(args.scene, "out of memory: use a coarser --voxel-size or --resolution")
    finally:
        if line is not None:
            line.finish()
    seconds = time.perf_counter() - start
    if mesh.face_count == 0 and not args.allow_empty:
        return fail(
            args.scene,
            f"the surface is empty (no point of the field exceeds threshold {scene.model.threshold:g} "
            "inside the bounds); nothing written (use --allow-empty to write it anyway)",
        )

    kwargs = {"attributes": not args.no_attributes, "material_names": scene.materials}
    if fmt == "obj":
        kwargs["object_name"] = scene.name
    try:
        atomic_write(out, lambda f: meshio.write_mesh(f, mesh, fmt, **kwargs))
    except OSError as e:
        return fail(args.output, f"cannot write ({e.strerror or e})")
    if not args.quiet:
        closed = "closed" if meshio.is_closed(mesh.faces) else "open (touches the bounds?)"
        mesher = mesh.stats.get("mesher", "?")
        print(
            f"wrote {args.output}: {mesh.vertex_count} vertices, {mesh.face_count} triangles, {closed}; "
            f"mesher {mesher}, {seconds:.2f} s"
        )
    return 0


class ProgressLine:
    """The ``mesh`` command's progress on stderr: one line rewritten in place on a terminal,
    a line per tenth of the run otherwise (``--progress`` into a file or pipe)."""

    def __init__(self, stream):
        self.stream = stream
        self.tty = stream.isatty()
        self.shown = -1
        self.width = 0

    def __call__(self, fraction, stage):
        if self.tty:
            self._write(f"\rmeshing: {stage:<10s} {fraction:4.0%} (Ctrl+C stops)")
        elif int(fraction * 10) > self.shown:
            self.shown = int(fraction * 10)
            self.stream.write(f"progress: {stage} {fraction:.0%}\n")
            self.stream.flush()
        return False

    def projected(self, work):
        """The engine's up-front projection: warn when it is large."""
        if work > WARN_WORK:
            self.finish()
            self.stream.write(f"warning: about {work:.3g} element evaluations projected; this may take a "
                              "while (Ctrl+C stops it; --max-work refuses such runs)\n")
            self.stream.flush()

    def _write(self, text):
        self.stream.write(text + " " * max(0, self.width - len(text)))
        self.width = len(text)
        self.stream.flush()

    def finish(self):
        """End the line on a terminal (the next line starts clean)."""
        if self.tty and self.width:
            self.stream.write("\r" + " " * self.width + "\r")
            self.stream.flush()
            self.width = 0


#: Up-front projected work (element evaluations) from which ``mesh`` warns.
WARN_WORK = 1e8


def tree_lines(node, prefix="", last=True, top=True, verbose=False):
    """ASCII drawing of the blob tree, one node per line.

    ``verbose`` adds each node's element count and its box ``bounds(T)``.
    """
    label = node.describe()
    name = getattr(node, "name", "")
    if isinstance(name, str) and name and name not in label:
        label += f"  {name!r}"
    if verbose:
        b = node.bounds(node.iso)
        box = "unbounded" if b is None else "empty" if b.is_empty else f"{_fmt_vec(b.lo)}..{_fmt_vec(b.hi)}"
        label += f"  [{node.element_count()} el, {box}]"
    if top:
        lines = [label]
        child_prefix = ""
    else:
        lines = [prefix + ("`- " if last else "+- ") + label]
        child_prefix = prefix + ("   " if last else "|  ")
    kids = list(node.children)
    for j, c in enumerate(kids):
        lines += tree_lines(c, child_prefix, j == len(kids) - 1, top=False, verbose=verbose)
    return lines


def scene_summary(scene):
    """Counts and bounds of a scene as a JSON-able dict."""
    model = scene.model
    nodes, types = 0, {}
    stack = [model.root]
    while stack:
        node = stack.pop()
        nodes += 1
        types[node.type_name] = types.get(node.type_name, 0) + 1
        stack.extend(node.children)
    leaves = list(model.root.leaves())
    b = model.bounds()
    return {
        "source": scene.source,
        "name": scene.name,
        "threshold": model.threshold,
        "materials": scene.materials,
        "nodes": nodes,
        "leaves": len(leaves),
        "elements": model.root.element_count(),
        "node_types": dict(sorted(types.items())),
        "bounds": None if b is None else ([] if b.is_empty else [b.lo.tolist(), b.hi.tolist()]),
        "mesh_settings": {
            k: ([v.lo.tolist(), v.hi.tolist()] if isinstance(v, Box) else v)
            for k, v in scene.mesh_settings().items()
        },
        "metadata": scene.metadata,
        "frame": scene.frame,
        "animated": scene.animation is not None,
    }


def _fmt_vec(v):
    return "(" + ", ".join(f"{x:.6g}" for x in v) + ")"


def cmd_info(args):
    scene, rc = load(args.scene, args.frame, limits_of(args))
    if scene is None:
        return rc
    s = scene_summary(scene)
    if args.json:
        s["tree"] = tree_lines(scene.model.root, verbose=args.verbose)
        print(json.dumps(s, indent=2))
        return 0
    print(f"scene:      {scene.source}")
    print(f"name:       {printable(s['name'])}")
    print(f"threshold:  {s['threshold']:g}")
    if s["materials"]:
        print("materials:  " + ", ".join(f"{i}={printable(m)}" for i, m in enumerate(s["materials"])))
    print("tree:")
    for line in tree_lines(scene.model.root, verbose=args.verbose):
        print("  " + line)
    print(f"nodes:      {s['nodes']} ({s['leaves']} leaves)")
    print(f"elements:   {s['elements']}")
    print("node types: " + ", ".join(f"{t} x{n}" for t, n in s["node_types"].items()))
    b = scene.model.bounds()
    if b is None:
        print("bounds:     unbounded (give \"bounds\" in the scene or --bounds to mesh it)")
    elif b.is_empty:
        print("bounds:     empty (no point of the field exceeds the threshold)")
    else:
        print(f"bounds:     {_fmt_vec(b.lo)} .. {_fmt_vec(b.hi)}  size {_fmt_vec(b.size)}")
    if scene.animation is not None:
        a = Animation.from_dict(scene.animation)
        paths = [t.path for t in a.tracks]
        print(f"animation:  frames {a.frame_start}..{a.frame_end} at {a.fps:g} fps, {len(paths)} track(s): "
              + ", ".join(paths[:6]) + (" ..." if len(paths) > 6 else ""))
        if scene.frame is not None:
            print(f"frame:      {scene.frame:g} (tracks applied)")
    ms = {k: v for k, v in s["mesh_settings"].items() if v not in (None, "auto", 0.0)}
    if ms:
        print("meshing:    " + ", ".join(f"{k}={v}" for k, v in ms.items()))
    return 0


def cmd_check(args):
    worst = 0
    for path in args.scenes:
        scene, rc = load(path, limits=limits_of(args))
        if scene is None:
            worst = rc
            continue
        print(f"ok: {path}: {scene.model.root.element_count()} elements")
    return worst


def cmd_flatten(args):
    """Includes inlined, every field explicit, optionally the animation baked at one frame."""
    out = Path(args.output)
    if out.suffix.lower() != ".json":
        return fail(args.output, "the output of flatten is a scene file: use a .json name")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        return fail(args.output, f"directory {str(parent)!r} does not exist")
    scene, rc = load(args.scene, args.frame, limits_of(args))
    if scene is None:
        return rc
    if args.frame is not None:
        scene.animation = None  # its values are in the tree now
    try:
        text = dump_scene(scene)
    except ModelError as e:
        return fail(args.scene, e)
    try:
        atomic_write(out, text.encode("utf-8"))
    except OSError as e:
        return fail(args.output, f"cannot write ({e.strerror or e})")
    return 0
