"""``python -m implicit_addon bench --cases particles``: point blobs by the hundred thousand.

The scene of issue 15: ``n`` point blobs (10⁴, 10⁵, 10⁶ by default,
``--particles``) uniform in a 20 × 20 × 4 slab, radii 1-2 mean spacings
(they fuse into one sheet), Blender's kernel, stiffness 2, threshold 0.6,
at 128 and 256 voxels across the slab (``--particle-res``). For each case,
in one run, interleaved, ``--reps`` times:

ours
    :func:`~implicit_addon.meshing.polygonize.polygonize` from scratch
    (no attributes).
e2e
    ours plus the write into a Blender mesh (:func:`.bench.write_blender_mesh`).
GN
    What a Blender user reaches for today: a Geometry Nodes modifier on a
    mesh of the same points, *Mesh to Points* (radius from a ``radius``
    attribute) → *Points to Volume* (voxel size = ours, each point's
    radius) → *Volume to Mesh* (the grid's own voxels, threshold 0.1),
    re-evaluated (a density nudge, ``view_layer.update()``) and its
    evaluated mesh read. GN unions spheres, it does not blend: each point
    gets the radius of the surface an isolated blob of ours has,
    ``R sqrt(1 - (T / w)^(1/3))``, so a lone particle looks the same in both.
edit e2e, inner edit e2e
    One particle moved by half a voxel (alternately there and back), end to
    end: the new :class:`~implicit_addon.nodes.balls.Balls` built from the
    arrays, re-meshed by a :class:`~implicit_addon.meshing.remesh.Remesher`,
    written into Blender. "edit" moves particle 0 (here on the slab's upper
    side: the model's bounds are recomputed), "inner edit" the particle
    nearest the slab's center (the re-mesher keeps the bounds,
    :func:`~implicit_addon.meshing.remesh.kept_bounds`), each with its own
    re-mesher.

Once per case, untimed:

peak memory
    A fresh Python process builds the scene and polygonizes it once; its
    peak resident memory (``VmHWM``; the whole process: interpreter, NumPy, numba) and, beside
    it, the same process's peak before the scene was made.
accuracy gate
    The brute-force reference: the Blender kernel summed over every ball on
    the dense lattice in float64 (each ball into its support sub-box, in
    chunks), no culling, no binning. Its sign-changing lattice edges are the
    vertices any marching-cubes mesh of it has: our vertex count must equal
    theirs, and each of our vertices must lie within 0.05 voxel of the
    reference's linear crossing on its lattice edge. "edit = full": the last
    edit's mesh is the from-scratch mesh of the same particles.

Like :mod:`.bench`, it imports ``bpy`` lazily, only when run.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np

from ..errors import BudgetError
from ..field.model import Model
from ..meshing.polygonize import polygonize
from ..meshing.remesh import Remesher
from ..nodes.balls import Balls
from ..printable import one_line
from .bench import STIFFNESS, THRESHOLD, fmt_ms, median_min, pass_text, ratio_of, same_mesh

#: The slab's sides (x, y, z).
SLAB = (20.0, 20.0, 4.0)
COUNTS = (10_000, 100_000, 1_000_000)
RESOLUTIONS = (128, 256)
#: Largest distance (voxels) of a vertex of ours from the brute-force crossing.
GATE_VOXELS = 0.05
#: The memory budget of every run here (``budget_bytes``): the memory plan's per-element
#: constants (:mod:`..meshing.budget`, issue 12) were measured before the point path's bulk
#: binning and refuse 10^5-10^6 blobs under the default 2 GiB although they peak far lower
#: (the peak column measures it); twice the issue's 4 GiB target until the two are reconciled.
BUDGET = 8 * 2**30


def particle_slab(n, seed=0):
    """``(centers (n, 3), radii (n,))``: ``n`` blobs uniform in :data:`SLAB`, radii 1-2 mean spacings."""
    rng = np.random.default_rng(seed + n)
    half = 0.5 * np.array(SLAB)
    centers = rng.uniform(-half, half, (n, 3))
    spacing = (np.prod(SLAB) / n) ** (1.0 / 3.0)
    return centers, rng.uniform(1.0, 2.0, n) * spacing


def slab_model(centers, radii):
    return Model(Balls(centers, radii, STIFFNESS, kernel="blender"), THRESHOLD, name="particles")


def lone_radius(radii):
    """The surface radius of an isolated blob: ``w (1 - d^2/R^2)^3 = T``."""
    return np.asarray(radii) * np.sqrt(1.0 - (THRESHOLD / STIFFNESS) ** (1.0 / 3.0))


# -- the brute-force reference --------------------------------------------------------

def dense_reference(centers, radii, h, chunk=20_000):
    """The Blender-kernel sum on the dense lattice ``h (g + 1/2)`` in float64: ``(grid, g0)``.

    Every ball adds ``w (1 - d^2/R^2)^3`` into the lattice points of its
    support box (a cube of the widest box's side, points outside the ball
    adding 0), ``chunk`` balls at a time through one ``bincount``.
    """
    g0 = np.floor((centers - radii[:, None]).min(axis=0) / h - 0.5).astype(np.int64) - 1
    g1 = np.ceil((centers + radii[:, None]).max(axis=0) / h - 0.5).astype(np.int64) + 1
    shape = g1 - g0 + 1
    flat = np.zeros(int(np.prod(shape)))
    k = int(np.ceil(2.0 * radii.max() / h)) + 2
    off = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3)
    for a in range(0, len(centers), chunk):
        c, r = centers[a:a + chunk], radii[a:a + chunk]
        first = np.ceil((c - r[:, None]) / h - 0.5).astype(np.int64)  # lowest lattice index in the box
        g = first[:, None, :] + off[None]                              # (m, k^3, 3)
        d2 = ((((g + 0.5) * h) - c[:, None, :]) ** 2).sum(-1) / (r[:, None] ** 2)
        t = np.maximum(1.0 - d2, 0.0)
        keep = t > 0
        idx = g - g0
        lin = (idx[..., 0] * shape[1] + idx[..., 1]) * shape[2] + idx[..., 2]
        flat += np.bincount(lin[keep], weights=STIFFNESS * t[keep] ** 3, minlength=len(flat))
    return flat.reshape(shape), g0


def gate(mesh, grid, g0, h):
    """``(reference vertex count, max distance in voxels)`` of ``mesh`` against the dense ``grid``."""
    inside = grid > THRESHOLD
    count = sum(int((inside[(slice(None),) * a + (slice(1, None),)] !=
                     inside[(slice(None),) * a + (slice(None, -1),)]).sum()) for a in range(3))
    u = np.asarray(mesh.vertices) / h - 0.5 - g0  # lattice units in the grid's frame
    frac = np.abs(u - np.round(u))
    axis = np.argmax(frac, axis=1)  # a vertex sits on a lattice edge: one coordinate is not whole
    base = np.round(u).astype(np.int64)
    rows = np.arange(len(u))
    base[rows, axis] = np.floor(u[rows, axis]).astype(np.int64)
    if len(u) and (base.min() < 0 or np.any(base.max(axis=0) >= np.array(grid.shape) - 1)):
        return count, float("inf")
    step = np.zeros_like(base)
    step[rows, axis] = 1
    f0 = grid[tuple(base.T)]
    f1 = grid[tuple((base + step).T)]
    crosses = (f0 > THRESHOLD) != (f1 > THRESHOLD)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (THRESHOLD - f0) / (f1 - f0)
    d = np.where(crosses, np.abs(u[rows, axis] - base[rows, axis] - t), np.inf)
    return count, float(d.max(initial=0.0))


# -- peak memory (a fresh process) ---------------------------------------------------

def _rss_mib():
    """This process's peak resident memory in MiB: ``VmHWM`` (Linux; unlike ``ru_maxrss`` it is not
    carried over from the forked parent across ``exec``), else ``ru_maxrss``."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (2.0**20 if sys.platform == "darwin" else 1024.0)  # bytes on macOS, KiB on Linux


def peak_child(n, res, seed):
    """In a fresh process: build the slab, polygonize it once; print the peaks (MiB) as JSON."""
    from .. import jit

    jit.kernels(wait=True)
    before = _rss_mib()
    centers, radii = particle_slab(n, seed)
    model = slab_model(centers, radii)
    polygonize(model, voxel_size=SLAB[0] / res, attributes=False, budget_bytes=BUDGET)
    print(json.dumps({"before": before, "peak": _rss_mib()}))


def peak_memory(n, res, seed):
    """``(peak MiB, MiB before the scene)`` of :func:`peak_child` run in a subprocess, or None."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    code = ("import sys; from implicit_addon.cli.bench_particles import peak_child; "
            f"peak_child({int(n)}, {int(res)}, {int(seed)})")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                           timeout=1800, check=True)
        d = json.loads(p.stdout.strip().splitlines()[-1])
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return None
    return d["peak"], d["before"]


# -- Geometry Nodes ------------------------------------------------------------------

class GeometryNodesChain:
    """A mesh of the points with a *Mesh to Points → Points to Volume → Volume to Mesh* modifier."""

    def __init__(self, blender, centers, radii, h):
        bpy = blender.bpy
        self.bpy, self.view_layer = bpy, blender.view_layer
        me = bpy.data.meshes.new("bench_gn_points")
        me.vertices.add(len(centers))
        me.vertices.foreach_set("co", np.asarray(centers, np.float32).ravel())
        me.attributes.new("radius", "FLOAT", "POINT").data.foreach_set(
            "value", lone_radius(radii).astype(np.float32))
        self.obj = bpy.data.objects.new("bench_gn", me)
        blender.scene.collection.objects.link(self.obj)
        tree = bpy.data.node_groups.new(".bench points to volume", "GeometryNodeTree")
        tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
        new, link = tree.nodes.new, tree.links.new
        gi, go = new("NodeGroupInput"), new("NodeGroupOutput")
        to_points, attr = new("GeometryNodeMeshToPoints"), new("GeometryNodeInputNamedAttribute")
        attr.data_type = "FLOAT"
        attr.inputs["Name"].default_value = "radius"
        to_volume, radius = new("GeometryNodePointsToVolume"), new("GeometryNodeInputRadius")
        to_volume.inputs["Resolution Mode"].default_value = "Size"
        to_volume.inputs["Voxel Size"].default_value = h
        to_mesh = new("GeometryNodeVolumeToMesh")  # resolution mode "Grid": the volume's voxels
        link(gi.outputs[0], to_points.inputs["Mesh"])
        link(attr.outputs["Attribute"], to_points.inputs["Radius"])
        link(to_points.outputs[0], to_volume.inputs["Points"])
        link(radius.outputs[0], to_volume.inputs["Radius"])
        link(to_volume.outputs[0], to_mesh.inputs["Volume"])
        link(to_mesh.outputs[0], go.inputs[0])
        self.tree, self.density = tree, to_volume.inputs["Density"]
        self.obj.modifiers.new("points to volume", "NODES").node_group = tree
        self._flip = 0

    def run(self):
        """Re-evaluate (nudge the density) and read the evaluated mesh; its vertex count."""
        self._flip ^= 1
        self.density.default_value = 1.0 + 1e-6 * self._flip
        self.view_layer.update()
        ob = self.obj.evaluated_get(self.bpy.context.evaluated_depsgraph_get())
        nv = len(ob.to_mesh().vertices)
        ob.to_mesh_clear()
        return nv

    def remove(self):
        me = self.obj.data
        self.bpy.data.objects.remove(self.obj)
        self.bpy.data.meshes.remove(me)
        self.bpy.data.node_groups.remove(self.tree)


# -- running --------------------------------------------------------------------------

def run_case(n, res, reps, blender, mesher, out, seed=0, memory=True):
    centers, radii = particle_slab(n, seed)
    model = slab_model(centers, radii)
    h = SLAB[0] / res
    gn = GeometryNodesChain(blender, centers, radii, h) if blender is not None else None
    timers = {k: [] for k in ("ours", "e2e", "gn", "edit_e2e", "inner_e2e")}
    inner = int(np.argmin(np.linalg.norm(centers, axis=1)))
    remeshers, targets = {}, {}
    for key in ("edit_e2e", "inner_e2e"):
        remeshers[key] = Remesher(reuse_arrays=True)  # as the viewport's (operators/runtime/update.py)
        first = remeshers[key].polygonize(model, voxel_size=h, mesher=mesher, attributes=False,
                                          budget_bytes=BUDGET)
        if blender is not None:  # each edit stream writes into a mesh of its own, as a drag does
            data = blender.bpy.data
            targets[key] = data.objects.new(f"bench_{key}", data.meshes.new(f"bench_{key}"))
            blender.scene.collection.objects.link(targets[key])
            blender.write(first, targets[key].data)
    row = {"n": n, "res": res, "voxel": h}
    mesh, last = None, {}
    for rep in range(reps):
        t = time.perf_counter()
        mesh = polygonize(model, voxel_size=h, mesher=mesher, attributes=False, budget_bytes=BUDGET)
        timers["ours"].append(time.perf_counter() - t)
        if blender is not None:
            blender.write(mesh)
            timers["e2e"].append(time.perf_counter() - t)
            t = time.perf_counter()
            row["gn_vertices"] = gn.run()
            timers["gn"].append(time.perf_counter() - t)
        for key, which in (("edit_e2e", 0), ("inner_e2e", inner)):
            moved = centers.copy()
            moved[which, 0] += 0.5 * h * (1 if rep % 2 == 0 else -1)
            t = time.perf_counter()
            edit = remeshers[key].polygonize(slab_model(moved, radii), voxel_size=h, mesher=mesher,
                                             attributes=False, budget_bytes=BUDGET)
            if blender is not None:
                blender.write(edit, targets[key].data)
            timers[key].append(time.perf_counter() - t)
            last[key] = (edit, moved)
    if gn is not None:
        gn.remove()
    for obj in targets.values():
        me = obj.data
        blender.bpy.data.objects.remove(obj)
        blender.bpy.data.meshes.remove(me)
    for k, ts in timers.items():
        row[k] = median_min(ts)
    row["vertices"] = len(mesh.vertices)
    edit = last["inner_e2e"][0]
    row["edit_blocks"] = (edit.stats.get("remeshed_blocks"), edit.stats.get("active_blocks"))
    row["kept"] = {k: e.stats.get("bounds_kept") for k, (e, _) in last.items()}
    row["edit_gate"] = all(same_mesh(e, polygonize(slab_model(m, radii), voxel_size=h, mesher=mesher,
                                                   attributes=False, budget_bytes=BUDGET))
                           for e, m in last.values())
    grid, g0 = dense_reference(centers, radii, h)
    row["ref_vertices"], row["distance"] = gate(mesh, grid, g0, h)
    del grid
    row["gate"] = bool(row["ref_vertices"] == row["vertices"] and row["distance"] < GATE_VOXELS)
    row["memory"] = peak_memory(n, res, seed) if memory else None
    _print_row(row, out)
    return row


HEADER = ("| blobs | res | verts | ours ms (med / min) | e2e ms | GN ms | GN verts | e2e/GN | ours/GN "
          "| edit e2e ms | inner edit e2e ms | inner redone blocks | peak MiB (before scene) | ref verts "
          "| max dist (vox) | gate | edit = full |")


def _print_row(row, out):
    mem = row.get("memory")
    b = row["edit_blocks"]
    kept = ", bounds kept" if row["kept"]["inner_e2e"] else ""
    print(f"| {row['n']} | {row['res']}³ | {row['vertices']} | {fmt_ms(row['ours'])} | {fmt_ms(row['e2e'])} "
          f"| {fmt_ms(row['gn'])} | {row.get('gn_vertices', '—')} | {ratio_of(row['e2e'], row['gn'])} "
          f"| {ratio_of(row['ours'], row['gn'])} | {fmt_ms(row['edit_e2e'])} | {fmt_ms(row['inner_e2e'])} "
          f"| {'—' if b[0] is None else f'{b[0]} of {b[1]}'}{kept} "
          f"| {'—' if mem is None else f'{mem[0]:.0f} ({mem[1]:.0f})'} | {row['ref_vertices']} "
          f"| {row['distance']:.2g} | {pass_text(row['gate'])} | {pass_text(row['edit_gate'])} |",
          file=out, flush=True)


def run_particles(counts=COUNTS, resolutions=RESOLUTIONS, reps=5, blender=None, mesher="auto", seed=0,
                  out=None, memory=True):
    """Every (count, resolution) case; ``blender`` a :class:`.bench.Blender` or None. Returns the rows."""
    out = sys.stdout if out is None else out
    print(f"\n# particles: blobs uniform in a {' x '.join(f'{s:g}' for s in SLAB)} slab, radii 1-2 mean "
          f"spacings, kernel blender, stiffness {STIFFNESS}, threshold {THRESHOLD}; reps={reps} "
          "(interleaved); GN = Mesh to Points -> Points to Volume -> Volume to Mesh on the same points "
          "(each the radius of a lone blob's surface); peak = peak resident memory (VmHWM) of a fresh "
          "process meshing the case once", file=out)
    print(HEADER, file=out)
    print("|" + "---|" * (HEADER.count("|") - 1), file=out)
    rows = []
    for n in counts:
        for res in resolutions:
            try:
                rows.append(run_case(n, res, reps, blender, mesher, out, seed, memory))
            except BudgetError as e:  # the memory plan's refusal is a result too: say it, go on
                print(f"| {n} | {res}³ | refused: {one_line(str(e))} |", file=out, flush=True)
    return rows
