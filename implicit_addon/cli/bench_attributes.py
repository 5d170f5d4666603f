"""``python -m implicit_addon bench --attributes``: what the per-vertex attributes and the export marker cost.

The same seeded scenes as the main bench (:mod:`.bench`: balls, the
skeleton figure), at each resolution, ``--reps`` times, interleaved:

none, color, color+rest
    :func:`~implicit_addon.meshing.polygonize.polygonize` with
    ``attributes=False``, ``["color"]`` and ``["color", "rest"]`` (the
    default): the cost of colors and of the coordinates that stick
    (``rest_position`` and ``uv``).
write color, write color+rest
    The add-on's writer (``write_mesh``, when the bench was given it, see
    :mod:`.bench`) writing each of the two meshes into a Blender mesh: the
    rest group adds one point attribute and the ``UVMap`` (one raw copy
    each).
drag plain, drag marker
    What a viewport drag step costs after meshing: the color+rest mesh
    written into the mesh of an object, then ``view_layer.update()`` and the
    evaluated mesh read (``evaluated_get(depsgraph).data``), for an object
    with no modifier and for one carrying the add-on's export marker, a
    pass-through Geometry Nodes modifier (:func:`passthrough_modifier`
    builds the same group: geometry input linked to the output), three
    times per repetition, alternating. "eval" is the part after the write
    (the depsgraph update and the evaluated mesh), where the modifier runs;
    "marker cost" the difference of the two eval medians. Drawing (GPU
    batches) is not part of a headless run.

Needs ``bpy`` for the write and drag columns (else "—"); like :mod:`.bench`
it imports Blender lazily, only when run.
"""

import time

import numpy as np

from ..meshing.polygonize import polygonize
from .bench import THRESHOLD, ball_scene, skeleton_scene

GROUPS = {"none": False, "color": ["color"], "color+rest": ["color", "rest"]}


def passthrough_modifier(bpy, obj):
    """A Geometry Nodes modifier on ``obj`` whose group links its geometry input to its output."""
    group = bpy.data.node_groups.new(".bench pass-through", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput")
    group.links.new(gi.outputs[0], go.inputs[0])
    md = obj.modifiers.new("marker", "NODES")
    md.node_group = group
    return md


class Targets:
    """Two mesh objects in an empty file: one plain, one with the pass-through modifier."""

    def __init__(self):
        import bpy  # only the benchmark imports Blender, and only when run

        self.bpy = bpy
        bpy.ops.wm.read_homefile(use_empty=True)
        self.view_layer = bpy.context.view_layer
        self.objects = {}
        for name in ("plain", "marker"):
            obj = bpy.data.objects.new(f"bench_{name}", bpy.data.meshes.new(f"bench_{name}"))
            bpy.context.scene.collection.objects.link(obj)
            self.objects[name] = obj
        passthrough_modifier(bpy, self.objects["marker"])
        self.version = bpy.app.version_string

    def drag(self, name, writer, mesh):
        """``(write + evaluate seconds, evaluate seconds, evaluated vertex count)``."""
        obj = self.objects[name]
        t = time.perf_counter()
        writer.write_mesh(obj.data, mesh, smooth=True)
        t1 = time.perf_counter()
        self.view_layer.update()
        ev = obj.evaluated_get(self.bpy.context.evaluated_depsgraph_get()).data
        n = len(ev.vertices)
        t2 = time.perf_counter()
        return t2 - t, t2 - t1, n


def _med(ts):
    return float(np.median(ts)) if ts else None


def run_case(name, model, res, reps, targets, writer, out):
    h = float(model.bounds().size.max()) / res
    t = {k: [] for k in ("none", "color", "color+rest", "write color", "write color+rest",
                         "drag plain", "drag marker", "eval plain", "eval marker")}
    meshes = {}
    for rep in range(reps):
        for label, groups in GROUPS.items():
            s = time.perf_counter()
            meshes[label] = polygonize(model, voxel_size=h, attributes=groups)
            t[label].append(time.perf_counter() - s)
        if targets is None or writer is None:
            continue
        for label in ("color", "color+rest"):
            s = time.perf_counter()
            writer.write_mesh(targets.objects["plain"].data, meshes[label], smooth=True)
            t[f"write {label}"].append(time.perf_counter() - s)
        for k in range(3):
            order = ("plain", "marker") if (rep + k) % 2 == 0 else ("marker", "plain")
            counts = {}
            for obj in order:
                dt, de, counts[obj] = targets.drag(obj, writer, meshes["color+rest"])
                t[f"drag {obj}"].append(dt)
                t[f"eval {obj}"].append(de)
            if counts["plain"] != counts["marker"] or counts["plain"] != len(meshes["color+rest"].vertices):
                raise RuntimeError("the pass-through modifier changed the mesh")
    row = {k: _med(v) for k, v in t.items()}
    row.update(scene=name, res=res, vertices=len(meshes["none"].vertices))
    _print_row(row, out)
    return row


def _ms(s):
    return "—" if s is None else f"{1000 * s:.1f}"


def _pct(a, b):
    return "—" if a is None or b is None else f"{100 * (a / b - 1):+.0f} %"


HEADER = ("| scene | res | verts | none ms | color ms | color+rest ms | rest vs color | write color ms "
          "| write color+rest ms | drag plain ms | drag marker ms | eval plain ms | eval marker ms "
          "| marker cost ms |")


def _diff(a, b):
    return "—" if a is None or b is None else f"{1000 * (a - b):+.1f}"


def _print_row(r, out):
    print(f"| {r['scene']} | {r['res']}³ | {r['vertices']} | {_ms(r['none'])} | {_ms(r['color'])} "
          f"| {_ms(r['color+rest'])} | {_pct(r['color+rest'], r['color'])} | {_ms(r['write color'])} "
          f"| {_ms(r['write color+rest'])} | {_ms(r['drag plain'])} | {_ms(r['drag marker'])} "
          f"| {_ms(r['eval plain'])} | {_ms(r['eval marker'])} "
          f"| {_diff(r['eval marker'], r['eval plain'])} |", file=out, flush=True)


def run(counts=(100, 1000), resolutions=(128,), reps=5, skeleton=True, blender=True, seed=0,
        mesh_writer=None, out=None):
    """Print the table (to ``out``, default stdout); returns the rows."""
    import sys

    out = sys.stdout if out is None else out
    targets = None
    if blender:
        try:
            targets = Targets()
        except ImportError:
            targets = None
    if targets is None:
        where = "Blender not available"
    else:
        where = f"Blender {targets.version}" + ("" if mesh_writer else " (no add-on writer: no write/drag)")
    print(f"# implicit_addon bench --attributes: {where}; reps={reps} (interleaved), medians in ms; "
          f"threshold {THRESHOLD}", file=out)
    print(HEADER, file=out)
    print("|" + "---|" * (HEADER.count("|") - 1), file=out)
    rows = []
    for n in counts:
        model, _ = ball_scene(n, seed)
        rows += [run_case(f"{n} balls", model, res, reps, targets, mesh_writer, out) for res in resolutions]
    if skeleton:
        model, _ = skeleton_scene(seed)
        rows += [run_case("skeleton", model, res, reps, targets, mesh_writer, out) for res in resolutions]
    return rows


def cmd(args, mesh_writer=None):
    """``bench --attributes`` (options of :mod:`.commands`' ``bench``); returns 0."""
    run(args.balls, args.res, args.reps, skeleton=not args.no_skeleton, blender=not args.no_blender,
        seed=args.seed, mesh_writer=mesh_writer)
    return 0
