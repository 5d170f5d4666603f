"""``python -m implicit_addon bench``: speed and agreement with Blender's metaballs.

Scenes (seeded, ``--cases``): 10, 100 and 1000 Blender-compatible balls
(kernel ``blender``, ``stiffness * (1 - r^2/R^2)^3`` with the stiffness as
weight, threshold 0.6, Blender's defaults); the capsule figure (48 capsules,
8 limbs of 6, as Blender's metaball and as our segments); the armature
figure (48 bones under a max); and a skeleton scene of segments and
triangles; each at 64, 128 and 256 voxels along the longest side of the
model's bounds. For each case, in one run, interleaved, ``--reps`` times:

ours
    :func:`~implicit_addon.meshing.polygonize.polygonize` (field, sparse sampling, mesh, analytic
    normals; no color/material attributes).
e2e
    ours plus writing the result into a Blender mesh datablock with the
    fast path (:func:`write_blender_mesh`: positions, triangles, the
    field's normals as custom normals), when ``bpy`` is importable; the
    edges go through the add-on's ``write_edges`` when the bench was given
    the add-on's mesh writer (see below), else Blender builds them.
native
    Blender's own Metaball object with the same elements (co, radius,
    stiffness; the capsules' type, size and rotation), ``resolution`` = our voxel size and the same threshold:
    nudge an element, ``view_layer.update()``, read the evaluated mesh with
    ``evaluated_get(depsgraph).to_mesh()``. Blender samples its field at
    ``(i - 1/2) * resolution`` (``mball_tessellate.cc``), the very lattice
    the polygonizer uses, so the two meshes can be compared vertex for
    vertex.
naive
    The whole dense lattice in NumPy (each ball added into its support
    sub-box) and one ``skimage.measure.marching_cubes`` call.
edit, edit e2e
    The edit an artist makes, alternately one way and back: move ball 0 or
    capsule 0 by half a voxel along x, pose one bone, move one polyline
    point; re-meshed with a :class:`~implicit_addon.meshing.remesh.Remesher`,
    which redoes only the blocks the change reaches. Each repetition times
    one edit each way (a drag back and forth) and gives their mean; "edit
    e2e" adds the Blender write, edit after edit into a mesh of their own
    (as the viewport writes a drag: one way the mesh gains faces and grows
    in place, the other way it loses some and is rewritten). Native
    re-tessellates the whole metaball on any nudge, so its column is the
    time of the same edit in Blender.

Each row prints median and min seconds, the ratios e2e/native and
ours/naive, and two correctness gates: symmetric mean distance between our
surface and Blender's below a quarter voxel and vertex counts within 3 %;
and "edit = full": the last edit's mesh has the vertices and triangles of
a from-scratch polygonize of the same model, and the edges it carries are
exactly its triangles' sides.

add-on writer
    One write of the same mesh with the add-on's own writer.

The add-on's writer is Blender-layer code (``operators/convert/mesh_writer.py``),
which the engine never imports: :func:`run_bench` receives it as
``mesh_writer``, any object with ``write_mesh(target, mesh, smooth=True)``
and ``write_edges(target, mesh, vertex_count)`` (the module
``operators.convert.mesh_writer`` is one). The ``bench`` command hands over the
writer that :func:`implicit_addon.cli.host.extension_mesh_writer` finds.

This is the one engine module that talks to Blender: it imports ``bpy``
lazily, only when run, to measure Blender itself; nothing else in
``implicit_addon`` does.
"""

import argparse
import os
import platform
import sys
import time
from dataclasses import dataclass

import numpy as np

from .. import jit
from ..field.model import Model
from ..field.spatial import candidate_pairs
from ..jit import threads
from ..meshing.analysis import corner_edges
from ..meshing.backends import MESHERS
from ..meshing.polygonize import polygonize
from ..meshing.remesh import Remesher
from ..nodes.balls import Balls, quaternion_matrix
from ..nodes.blends import Max, Sum
from ..nodes.skeletons import Polyline, Segment, TriangleMesh

THRESHOLD = 0.6
STIFFNESS = 2.0


# -- scenes ---------------------------------------------------------------------

def ball_scene(n, seed=0):
    """``n`` balls: radii 1..2, centers uniform in a cube sized so they blend."""
    rng = np.random.default_rng(seed + n)
    s = 1.2 * n ** (1.0 / 3.0)
    centers = rng.uniform(-s, s, (n, 3))
    radii = rng.uniform(1.0, 2.0, n)
    model = Model(Balls(centers, radii, STIFFNESS, kernel="blender"), THRESHOLD, name=f"{n} balls")
    return model, (centers, radii)


def skeleton_scene(seed=0, moved=0.0):
    """A figure of segment chains (limbs) and a triangle sheet, summed.

    ``moved``: how far point 3 of the first chain is moved along x (the edit).
    """
    rng = np.random.default_rng(seed)
    parts = []
    for i in range(8):
        steps = rng.normal(0, 1.0, (6, 3))
        pts = np.cumsum(np.vstack([rng.uniform(-2, 2, (1, 3)), steps]), axis=0)
        if i == 0:
            pts[3, 0] += moved
        parts.append(Polyline(pts, radius=rng.uniform(0.6, 1.0, len(pts)), weight=STIFFNESS))
    v = rng.uniform(-3, 3, (6, 3))
    parts.append(TriangleMesh(v, [[0, 1, 2], [1, 2, 3], [3, 4, 5]], radius=0.7, weight=STIFFNESS))
    return Model(Sum(parts), THRESHOLD, name="skeleton"), None


#: The figures' limbs point along the 8 diagonals of a cube.
_DIAGONALS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) / np.sqrt(3.0)


def _limbs(rng, steps=(0.35, 0.5), wobble=0.15):
    """A figure's joints, (8, 7, 3): 8 limbs of 6 steps from near the center outward.

    Each step is ``steps`` long, along the limb's diagonal bent by ``wobble``;
    with radii 0.5-0.8 the pieces overlap and blend into 8 smooth limbs
    (about 60 000 vertices at 128 voxels across, the figure of issue 13).
    """
    out = np.empty((8, 7, 3))
    for i, d0 in enumerate(_DIAGONALS):
        p = 0.5 * d0
        out[i, 0] = p
        for k in range(6):
            d = d0 + wobble * rng.normal(size=3)
            p = p + rng.uniform(*steps) * d / np.linalg.norm(d)
            out[i, k + 1] = p
    return out


def _frame_quaternion(d):
    """Unit quaternion ``(w, x, y, z)`` of a rotation taking the x axis to unit vector ``d``."""
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, d))
    if c < -1.0 + 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])  # half a turn about z
    axis = np.cross(x, d)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


def capsule_figure(seed=0, moved=0.0):
    """48 capsules (8 limbs of 6, radii 0.5-0.8, stiffness 2): our model and Blender's elements.

    Each capsule is Blender's capsule element (``size_x`` the half length
    along its local x, ``co`` its center, ``rotation`` a quaternion); ours is
    the segment ``(-size_x, 0, 0)``-``(size_x, 0, 0)`` placed by the same
    frame, which is what *Import Blender Metaballs* makes of it
    (``operators/metaballs.py``). ``moved`` shifts capsule 0 along x (the edit).
    """
    rng = np.random.default_rng(seed + 48)
    joints = _limbs(rng)
    radii = rng.uniform(0.5, 0.8, (8, 6))
    elements, parts = [], []
    for i in range(8):
        for k in range(6):
            a, b = joints[i, k], joints[i, k + 1]
            half = 0.5 * float(np.linalg.norm(b - a))
            q = _frame_quaternion((b - a) / (2.0 * half))
            co = 0.5 * (a + b) + ([moved, 0.0, 0.0] if not elements else 0.0)
            elements.append({"type": "CAPSULE", "co": co, "rotation": q, "size_x": half,
                             "radius": float(radii[i, k]), "stiffness": STIFFNESS})
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = quaternion_matrix(q), co
            parts.append(Segment([-half, 0, 0], [half, 0, 0], radius=float(radii[i, k]), weight=STIFFNESS,
                                 transform=m, name=f"capsule{len(parts)}"))
    return Model(Sum(parts), THRESHOLD, name="capsules"), elements


def armature_figure(seed=0, pose=0.0):
    """An armature of 48 bones (8 chains of 6) as the Blender layer reads it.

    Each bone is a segment from head to tail with its head and tail radii
    (0.5-0.8), distance surface, stiffness 2, under a ``max`` (the union of
    an armature's bones, ``operators/scene_from_blender.armature_source``).
    ``pose``: bone 4 of the first chain is turned by this angle (radians)
    about its head, carrying its child bone 5 (the edit: posing one bone).
    """
    rng = np.random.default_rng(seed + 6)
    joints = _limbs(rng)
    radii = rng.uniform(0.5, 0.8, (8, 7))
    if pose:
        axis = np.cross(joints[0, 5] - joints[0, 4], [0.0, 0.0, 1.0])
        axis /= np.linalg.norm(axis)
        c, s_ = np.cos(pose), np.sin(pose)
        rot = c * np.eye(3) + s_ * np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                                            [-axis[1], axis[0], 0]]) + (1 - c) * np.outer(axis, axis)
        joints[0, 5:] = (joints[0, 5:] - joints[0, 4]) @ rot.T + joints[0, 4]
    bones = [Segment(joints[i, k], joints[i, k + 1], radius=[radii[i, k], radii[i, k + 1]], weight=STIFFNESS,
                     name=f"Armature:limb{i}.{k}") for i in range(8) for k in range(6)]
    return Model(Max(bones), THRESHOLD, name="armature"), None


# -- Blender --------------------------------------------------------------------

class Blender:
    """Blender's metaball object and a target mesh for the end-to-end timing.

    ``mesh_writer``: the add-on's writer (see the module docstring), or None.
    """

    def __init__(self, mesh_writer=None):
        import bpy  # only the benchmark imports Blender, and only when run (see the module docstring)

        self.bpy = bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.scene = bpy.context.scene
        self.view_layer = bpy.context.view_layer
        self.target = bpy.data.meshes.new("bench_ours")
        obj = bpy.data.objects.new("bench_ours", self.target)
        self.scene.collection.objects.link(obj)
        # the edits' own mesh: edit after edit into one mesh, as the viewport writes a drag
        self.edit_target = bpy.data.meshes.new("bench_edit")
        self.scene.collection.objects.link(bpy.data.objects.new("bench_edit", self.edit_target))
        self.mesh_writer = mesh_writer
        self.version = bpy.app.version_string
        self.mball = None

    def set_balls(self, centers, radii, h):
        self.set_elements([{"co": c, "radius": r, "stiffness": STIFFNESS} for c, r in zip(centers, radii)], h)

    def set_elements(self, elements, h):
        """A fresh metaball of ``elements`` (dicts: ``co``, ``radius``, ``stiffness``, optional
        ``type``, ``size_x``, ``rotation``), resolution ``h``, the benchmark's threshold."""
        bpy = self.bpy
        if self.mball is not None:
            bpy.data.objects.remove(self.mball_obj)
            bpy.data.metaballs.remove(self.mball)
        mb = bpy.data.metaballs.new("bench_native")
        mb.resolution = h
        mb.render_resolution = h
        mb.threshold = THRESHOLD
        mb.update_method = "UPDATE_ALWAYS"
        for e in elements:
            el = mb.elements.new(type=e.get("type", "BALL"))
            el.co = tuple(float(x) for x in e["co"])
            el.radius = float(e["radius"])
            el.stiffness = float(e["stiffness"])
            if "size_x" in e:
                el.size_x = float(e["size_x"])
            if "rotation" in e:
                el.rotation = tuple(float(x) for x in e["rotation"])
        obj = bpy.data.objects.new("bench_native", mb)
        self.scene.collection.objects.link(obj)
        self.mball, self.mball_obj = mb, obj
        self._flip = 1.0

    def native(self, keep=False):
        """Re-tessellate (nudge one element) and read the evaluated mesh."""
        el = self.mball.elements[0]
        self._flip = -self._flip
        el.co.x += self._flip * 1e-7
        self.view_layer.update()
        dg = self.bpy.context.evaluated_depsgraph_get()
        ob = self.mball_obj.evaluated_get(dg)
        me = ob.to_mesh()
        nv = len(me.vertices)
        verts = faces = None
        if keep:
            verts = np.empty(nv * 3, np.float32)
            me.vertices.foreach_get("co", verts)
            verts = verts.reshape(-1, 3).astype(np.float64)
            loops = np.empty(len(me.loops), np.int32)
            me.loops.foreach_get("vertex_index", loops)
            tot = np.empty(len(me.polygons), np.int32)
            me.polygons.foreach_get("loop_total", tot)
            faces = _fan(loops, np.cumsum(tot) - tot, tot)
        ob.to_mesh_clear()
        return nv, verts, faces

    def write(self, mesh, target=None):
        edges = None if self.mesh_writer is None else self.mesh_writer.write_edges
        geometry = getattr(self.mesh_writer, "write_geometry", None)
        write_blender_mesh(self.target if target is None else target, mesh, edges, geometry)

    def write_addon(self, mesh):
        if self.mesh_writer is None:
            return None
        t = _now()
        self.mesh_writer.write_mesh(self.target, mesh, smooth=True)
        return _now() - t


def _fan(loops, start, tot):
    """Triangulate Blender polygons (tris and quads) into (F, 3) vertex indices."""
    out = []
    for k in (3, 4):
        s = start[tot == k]
        if len(s) == 0:
            continue
        corners = loops[s[:, None] + np.arange(k)]
        out.append(corners[:, [0, 1, 2]])
        if k == 4:
            out.append(corners[:, [0, 2, 3]])
    return np.concatenate(out) if out else np.zeros((0, 3), np.int64)


def write_blender_mesh(target, mesh, write_edges=None, write_geometry=None):
    """The fast path: counts, then ``foreach_set`` of positions and corners.

    ``vertices.add`` / ``loops.add`` / ``polygons.add``, ``position`` and
    ``.corner_vert`` attributes, ``loop_start``, then the edges: with the
    add-on's ``write_edges`` (a remesher's mesh after an edit hands over its
    own ``.edge_verts`` and ``.corner_edge``; otherwise Blender builds them
    and they are read back for the next edit), or ``update(calc_edges=True)``;
    then the field's analytic normals as Blender 5's free custom normals (a
    ``FLOAT_VECTOR`` ``custom_normal`` attribute on points: one
    ``foreach_set``, 0.3 ms per 100k vertices, exact; older Blenders derive
    their own smooth normals, as for their metaball mesh).

    The add-on's ``write_geometry``, when given, does all of that but the
    normals, and grows the mesh in place instead of clearing it when the
    new one has more faces (no per-face ``loop_start`` for the old faces).
    """
    v = np.asarray(mesh.vertices, np.float32)
    f = np.asarray(mesh.faces, np.int32)
    if write_geometry is not None:  # the add-on's: also grows the last mesh in place when it can
        if not write_geometry(target, mesh, v, f):
            target.update()
            return
    else:
        target.clear_geometry()
        target.vertices.add(len(v))
        target.loops.add(f.size)
        target.polygons.add(len(f))
        target.attributes["position"].data.foreach_set("vector", v.ravel())
        target.attributes[".corner_vert"].data.foreach_set("value", f.ravel())
        target.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
        if write_edges is None:
            target.update(calc_edges=True)
        else:  # the add-on's: a remesher mesh's own edges after an edit, Blender's otherwise
            write_edges(target, mesh, len(v))
    if mesh.normals is not None and len(mesh.normals) == len(v):
        try:
            attr = target.attributes.new("custom_normal", "FLOAT_VECTOR", "POINT")
        except (RuntimeError, TypeError):
            return  # no free custom normals in this Blender
        attr.data.foreach_set("vector", np.asarray(mesh.normals, np.float32).ravel())


#: The clock of the timings: ``time.perf_counter`` (wall, ``--clock wall``) or
#: ``time.process_time`` (``--clock cpu``: this process's CPU time, all its threads, Blender's
#: included; a loaded machine's waits left out).
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_CLOCK = [time.perf_counter]


def _now():
    return _CLOCK[0]()


def _numba_version():
    import numba

    return numba.__version__


def _blender(mesh_writer=None):
    try:
        return Blender(mesh_writer)
    except ImportError:
        return None


# -- naive baseline ---------------------------------------------------------------

def naive_balls(centers, radii, h, box):
    """Dense lattice + one marching_cubes call (the straightforward approach)."""
    from skimage.measure import marching_cubes  # optional package: only the naive baseline needs it

    g0 = np.floor(box.lo / h - 0.5) - 1
    g1 = np.ceil(box.hi / h - 0.5) + 1
    shape = (g1 - g0 + 1).astype(int)
    grid = np.zeros(shape, np.float32)
    axes = [((np.arange(shape[a]) + g0[a]) + 0.5) * h for a in range(3)]
    for c, r in zip(centers, radii):
        sl, d2 = [], []
        for a in range(3):
            i0 = max(int(np.floor((c[a] - r) / h - 0.5 - g0[a])), 0)
            i1 = min(int(np.ceil((c[a] + r) / h - 0.5 - g0[a])) + 1, shape[a])
            sl.append(slice(i0, i1))
            d2.append(((axes[a][i0:i1] - c[a]) / r).astype(np.float32) ** 2)
        s2 = d2[0][:, None, None] + d2[1][None, :, None] + d2[2][None, None, :]
        t = np.maximum(1.0 - s2, 0.0)
        grid[tuple(sl)] += STIFFNESS * t * t * t
    v, f, _, _ = marching_cubes(grid, THRESHOLD)
    return v.shape[0]


def naive_generic(model, h, box):
    """The same baseline for any model: its values on the dense lattice, one slab at a time."""
    from skimage.measure import marching_cubes  # optional package: only the naive baseline needs it

    g0 = np.floor(box.lo / h - 0.5) - 1
    g1 = np.ceil(box.hi / h - 0.5) + 1
    shape = (g1 - g0 + 1).astype(int)
    axes = [((np.arange(shape[a]) + g0[a]) + 0.5) * h for a in range(3)]
    grid = np.empty(shape, np.float32)
    for i in range(shape[0]):  # one slab at a time keeps memory bounded
        p = np.stack(np.meshgrid([axes[0][i]], axes[1], axes[2], indexing="ij"), -1).reshape(-1, 3)
        grid[i] = model.values(p).reshape(shape[1], shape[2])
    v, f, _, _ = marching_cubes(grid, THRESHOLD)
    return v.shape[0]


# -- agreement ------------------------------------------------------------------------

def surface_distance(a_verts, b_verts, b_faces, h, rng, sample=20000):
    """Mean distance from vertices of ``a`` to surface ``b`` (in voxels)."""
    if len(a_verts) == 0 or len(b_faces) == 0:
        return float("inf")
    a = a_verts[rng.choice(len(a_verts), min(sample, len(a_verts)), replace=False)]
    k = 3
    u, w = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    keep = u + w <= k
    bary = np.stack([u[keep], w[keep], k - u[keep] - w[keep]], 1) / k
    pts = np.einsum("bj,fjc->fbc", bary, b_verts[b_faces]).reshape(-1, 3)
    r = 2.0 * h
    pi, ai = candidate_pairs(pts, a - r, a + r)
    d = np.full(len(a), r)
    np.minimum.at(d, ai, np.linalg.norm(a[ai] - pts[pi], axis=1))
    return float(d.mean() / h)


# -- running ----------------------------------------------------------------------------

def median_min(ts):
    if not ts:
        return None
    return float(np.median(ts)), float(np.min(ts))


def nudged(balls, k, h):
    """Ball scene ``balls`` with ball 0 moved by ``k`` half-voxels along x."""
    centers, radii = balls
    c = np.array(centers, dtype=np.float64)
    c[0, 0] += 0.5 * k * h
    return Model(Balls(c, radii, STIFFNESS, kernel="blender"), THRESHOLD, name="nudged")


def same_mesh(a, b):
    """Same vertex positions (to 1e-9 of the model size) and the same triangles."""
    if a.vertices.shape != b.vertices.shape or a.faces.shape != b.faces.shape:
        return False
    keys = []
    for m in (a, b):
        order = np.lexsort(np.asarray(m.vertices).T[::-1])
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        f = np.sort(inv[m.faces], axis=1)
        keys.append((m.vertices[order], f[np.lexsort(f.T[::-1])]))
    (va, fa), (vb, fb) = keys
    scale = float(np.abs(va).max(initial=1.0))
    return bool(np.abs(va - vb).max(initial=0.0) <= 1e-9 * scale and np.array_equal(fa, fb)
                and edges_match(a))


def edges_match(mesh):
    """A mesh that carries its edges (a remesher's after an edit) carries the right ones."""
    if mesh.edges is None:
        return True
    ref, _ = corner_edges(mesh.faces)
    e, ce, f = np.asarray(mesh.edges), np.asarray(mesh.corner_edges), np.asarray(mesh.faces, np.int64)
    if len(e) != len(ref) or ce.shape != f.shape:
        return False
    sides = np.sort(np.stack([f.ravel(), f[:, [1, 2, 0]].ravel()], axis=1), axis=1)
    return bool(np.array_equal(np.unique(np.sort(e, axis=1), axis=0), ref)
                and np.array_equal(np.sort(e[ce.ravel()], axis=1), sides))


@dataclass
class Case:
    """One benchmark scene.

    ``edit(h)`` returns ``(start, [a, b])``: the model meshed first, then the
    two states each edit alternates between (so every repetition is a real
    change), or None for no edit column; ``native(blender, h)`` builds
    Blender's own metaball of the same elements (None: Blender has no
    equivalent); ``naive(h, box)`` the dense baseline's vertex count.
    """

    name: str
    model: Model
    edit: object = None
    native: object = None
    naive: object = None


def ball_case(n, seed=0):
    model, balls = ball_scene(n, seed)
    return Case(f"{n} balls", model,
                edit=lambda h: (nudged(balls, 0, h), [nudged(balls, k, h) for k in (1, -1)]),
                native=lambda blender, h: blender.set_balls(*balls, h),
                naive=lambda h, box: naive_balls(*balls, h, box))


def capsule_case(seed=0):
    model, elements = capsule_figure(seed)
    return Case("capsules", model,
                edit=lambda h: (model, [capsule_figure(seed, k * 0.5 * h)[0] for k in (1, -1)]),
                native=lambda blender, h: blender.set_elements(elements, h),
                naive=lambda h, box: naive_generic(model, h, box))


def armature_case(seed=0):
    model, _ = armature_figure(seed)
    # the posed bone's tail moves by about half a voxel either way
    return Case("armature", model,
                edit=lambda h: (model, [armature_figure(seed, k * 0.5 * h / 1.1)[0] for k in (1, -1)]),
                naive=lambda h, box: naive_generic(model, h, box))


def skeleton_case(seed=0):
    model, _ = skeleton_scene(seed)
    return Case("skeleton", model,
                edit=lambda h: (model, [skeleton_scene(seed, k * 0.5 * h)[0] for k in (1, -1)]),
                naive=lambda h, box: naive_generic(model, h, box))


def run_case(case, res, reps, blender, mesher, out, seed=0, naive_max=256, vs_numpy=False):
    model = case.model
    box = model.bounds()
    h = float(box.size.max()) / res
    timers = {"ours": [], "e2e": [], "native": [], "naive": [], "edit": [], "edit_e2e": []}
    stages = {k: [] for k in STAGES}
    native = blender is not None and case.native is not None
    if native:
        case.native(blender, h)
    row = {"scene": case.name, "res": res, "voxel": h}
    mesh = edit = None
    remesher = moves = None
    if case.edit is not None:
        start, moves = case.edit(h)
        remesher = Remesher(reuse_arrays=True)  # as the viewport's (operators/runtime/update.py)
        remesher.polygonize(start, voxel_size=h, mesher=mesher, attributes=False)
    step = 0
    for rep in range(reps):
        t = _now()
        mesh = polygonize(model, voxel_size=h, mesher=mesher, attributes=False)
        timers["ours"].append(_now() - t)
        for k in STAGES[:4]:
            stages[k].append(mesh.stats.get(f"seconds_{k}", 0.0))
        if remesher is not None:  # a drag back and forth: one edit each way, their mean
            t = _now()
            for _ in range(2):
                edit = remesher.polygonize(moves[step % 2], voxel_size=h, mesher=mesher, attributes=False)
                last, step = moves[step % 2], step + 1
            timers["edit"].append((_now() - t) / 2)
        if blender is not None:
            t = _now()
            m2 = polygonize(model, voxel_size=h, mesher=mesher, attributes=False)
            t_write = _now()
            blender.write(m2)
            timers["e2e"].append(_now() - t)
            stages["write"].append(_now() - t_write)
            if remesher is not None:
                t = _now()
                for _ in range(2):
                    edit = remesher.polygonize(moves[step % 2], voxel_size=h, mesher=mesher, attributes=False)
                    blender.write(edit, blender.edit_target)
                    last, step = moves[step % 2], step + 1
                timers["edit_e2e"].append((_now() - t) / 2)
            if native:
                t = _now()
                nv, nverts, nfaces = blender.native(keep=rep == 0)
                timers["native"].append(_now() - t)
                if rep == 0:
                    row["native_vertices"] = nv
                    native_mesh = (nverts, nfaces)
        if vs_numpy:  # the same from-scratch run without the compiled kernels (the same mesh)
            was = jit.set_enabled(False)
            try:
                t = _now()
                m3 = polygonize(model, voxel_size=h, mesher=mesher, attributes=False)
                if blender is not None:
                    blender.write(m3)
                stages["numpy"].append(_now() - t)
            finally:
                jit.set_enabled(was)
        if res <= naive_max and case.naive is not None:
            t = _now()
            case.naive(h, box)
            timers["naive"].append(_now() - t)
    for k, ts in timers.items():
        row[k] = median_min(ts)
    row["stages"] = {k: median_min(ts) for k, ts in stages.items()}
    row["stages"]["e2e" if blender is not None else "ours"] = row["e2e" if blender is not None else "ours"]
    row["vertices"] = len(mesh.vertices)
    row["mesher"] = mesh.stats["mesher"]
    if edit is not None:
        row["edit_path"] = edit.stats.get("remesh")
        row["edit_blocks"] = (edit.stats.get("remeshed_blocks"), edit.stats.get("active_blocks"))
        row["edit_gate"] = same_mesh(edit, polygonize(last, voxel_size=h, mesher=mesher, attributes=False))
    if blender is not None:
        w = blender.write_addon(mesh)
        row["addon_writer"] = None if w is None else (w, w)
    if "native_vertices" in row:
        rng = np.random.default_rng(seed)
        nverts, nfaces = native_mesh
        d1 = surface_distance(mesh.vertices, nverts, nfaces, h, rng)
        d2 = surface_distance(nverts, mesh.vertices, mesh.faces, h, rng)
        row["distance_voxels"] = 0.5 * (d1 + d2)
        row["vertex_ratio"] = len(mesh.vertices) / max(row["native_vertices"], 1)
        row["gate"] = bool(row["distance_voxels"] < 0.25 and abs(row["vertex_ratio"] - 1) < 0.03)
    _print_row(row, out)
    return row


def fmt_ms(s):
    if s is None:
        return "—"
    digits = 1 if s[0] < 0.1 else 0  # tenths of a ms below 100 ms, where targets sit
    return f"{1000 * s[0]:.{digits}f} / {1000 * s[1]:.{digits}f}"


def ratio_of(a, b):
    if a is None or b is None:
        return "—"
    return f"{a[0] / b[0]:.2f}"


HEADER = ("| scene | res | verts | ours ms (med / min) | e2e ms | native ms | naive ms "
          "| e2e/native | ours/native | ours/naive | edit ms | edit e2e ms | edit e2e/native "
          "| redone blocks | add-on writer ms | dist (vox) | verts vs native | gate | edit = full |")


def pass_text(gate):
    return "—" if gate is None else ("PASS" if gate else "FAIL")


def _blocks(row):
    b = row.get("edit_blocks")
    if not b or b[0] is None:
        return "—" if not row.get("edit_path") else row["edit_path"]
    return f"{b[0]} of {b[1]}"


#: Stage timers of a from-scratch run (``mesh.stats["seconds_<stage>"]``), the Blender write,
#: and (``--vs-numpy``) the same run end to end without the compiled kernels.
STAGES = ("cull", "sample", "extract", "attributes", "write", "numpy")


def _print_stages(rows, out):
    """Where a from-scratch run's time goes: medians of the stage timers, per case."""
    print("\n# from scratch, stage medians in ms (normals = normals and attributes; write = into Blender; "
          "NumPy only = the same e2e run, interleaved, without the compiled kernels: --vs-numpy)", file=out)
    print("| scene | res | cull | sample | extract | normals | Blender write | NumPy only e2e ms "
          "| e2e / NumPy only |", file=out)
    print("|---|---|---|---|---|---|---|---|---|", file=out)
    for row in rows:
        st = row["stages"]
        cells = ["—" if st[k] is None else fmt_ms(st[k]).split(" / ")[0] for k in STAGES]
        total = st.get("e2e", st.get("ours"))
        cells.append(ratio_of(total, st["numpy"]))
        print(f"| {row['scene']} | {row['res']}³ | " + " | ".join(cells) + " |", file=out, flush=True)


def _print_row(row, out):
    gate = row.get("gate")
    dist = row.get("distance_voxels")
    vr = row.get("vertex_ratio")
    aw = "—" if row.get("addon_writer") is None else f"{1000 * row['addon_writer'][0]:.0f}"
    print(
        f"| {row['scene']} | {row['res']}³ | {row['vertices']} | {fmt_ms(row['ours'])} "
        f"| {fmt_ms(row['e2e'])} "
        f"| {fmt_ms(row['native'])} | {fmt_ms(row['naive'])} | {ratio_of(row['e2e'], row['native'])} "
        f"| {ratio_of(row['ours'], row['native'])} | {ratio_of(row['ours'], row['naive'])} "
        f"| {fmt_ms(row['edit'])} | {fmt_ms(row['edit_e2e'])} | {ratio_of(row['edit_e2e'], row['native'])} "
        f"| {_blocks(row)} "
        f"| {aw} "
        f"| {'—' if dist is None else f'{dist:.3f}'} "
        f"| {'—' if vr is None else f'{100 * (vr - 1):+.2f} %'} "
        f"| {'—' if gate is None else ('PASS' if gate else 'FAIL')} "
        f"| {pass_text(row.get('edit_gate'))} |",
        file=out, flush=True,
    )


DESCRIPTION = __doc__.split("\n")[0]


def cmd_bench(args, mesh_writer=None, more_cases=None):
    """The ``bench`` command (options in the parser tree of :mod:`.commands`); returns 0.

    ``more_cases``: the ``particles`` case's runner (see :func:`run_bench`)."""
    cases = [c for c in args.cases if not (args.no_skeleton and c == "skeleton")]
    return run_bench(args.balls, args.res, args.reps, blender=not args.no_blender, mesher=args.mesher,
                     naive_max=args.naive_max, seed=args.seed, mesh_writer=mesh_writer,
                     compiled=not args.no_jit, vs_numpy=args.vs_numpy, cases=cases,
                     clock=getattr(args, "clock", "wall"), more_cases=more_cases)


#: The scenes, in the order they run (``--cases``).
CASES = ("balls", "capsules", "armature", "skeleton", "particles")
#: Those run without ``--cases``: the particle slabs (:mod:`.bench_particles`, 10^6 blobs) only on request.
DEFAULT_CASES = CASES[:4]


def run_bench(counts=(10, 100, 1000), resolutions=(64, 128, 256), reps=5, skeleton=True, blender=True,
              mesher="auto", naive_max=256, seed=0, mesh_writer=None, out=None, compiled=True,
              vs_numpy=False, cases=DEFAULT_CASES, clock="wall", more_cases=None):
    """Run every case and print the table (to ``out``, default stdout); returns 0.

    ``blender``: measure Blender too when ``bpy`` is importable;
    ``mesh_writer``: the add-on's writer for its column and the edge
    hand-over of the e2e columns (see the module docstring);
    ``compiled``: use the compiled kernels (:mod:`..jit`; waits for them
    before timing); ``vs_numpy``: also time every from-scratch run
    without them, interleaved; ``cases``: which of :data:`CASES` to run
    (``skeleton=False`` drops the skeleton scene); ``clock``: of :data:`CLOCKS`;
    ``more_cases``: what runs the ``particles`` case after the others, in
    the same run and on the same Blender (``more_cases(reps=, blender=,
    mesher=, seed=, out=)`` returning its rows:
    :func:`.bench_particles.run_particles`, which the ``bench`` command
    hands over; this module does not import it).
    """
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        raise ValueError(f"unknown case {unknown[0]!r} (cases: {', '.join(CASES)})")
    if mesher not in MESHERS:
        raise ValueError(f"mesher must be one of {', '.join(MESHERS)}, got {mesher!r}")
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {', '.join(CLOCKS)}, got {clock!r}")
    _CLOCK[0] = CLOCKS[clock]
    if not compiled:
        jit.set_enabled(False)
    t = time.perf_counter()
    ready = jit.kernels(wait=True) is not None  # compile (or load) before timing anything
    why = jit.status()["error"]
    jit_line = (f"compiled kernels (numba {_numba_version()}, ready in {time.perf_counter() - t:.1f} s), "
                f"{threads.threads()} thread(s) (--threads, IMPLICIT_THREADS)"
                if ready else "NumPy only" + (f" ({why})" if why else ""))
    blender = _blender(mesh_writer) if blender else None
    out = sys.stdout if out is None else out
    if blender is None:
        where = "Blender not available"
    elif mesh_writer is None:
        where = f"Blender {blender.version} (no add-on writer: Blender builds the edges)"
    else:
        where = f"Blender {blender.version} (add-on writer {getattr(mesh_writer, '__name__', 'given')})"
    print(f"# implicit_addon bench: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, NumPy {np.__version__}, {where}", file=out)
    print(f"# {jit_line}", file=out)
    print(f"# reps={reps} (interleaved), times in ms ({clock} clock) as median / min; "
          f"threshold {THRESHOLD}, stiffness {STIFFNESS}, kernel blender", file=out)
    rows, todo = [], []
    for name in cases:
        if name == "particles":
            continue
        if name == "balls":
            todo += [(ball_case(n, seed), naive_max) for n in counts]
        elif name != "skeleton" or skeleton:
            make = {"capsules": capsule_case, "armature": armature_case, "skeleton": skeleton_case}[name]
            todo.append((make(seed), min(naive_max, 128)))  # the dense generic baseline is slow
    if todo:
        print(HEADER, file=out)
        print("|" + "---|" * (HEADER.count("|") - 1), file=out)
    for case, case_naive_max in todo:
        for res in resolutions:
            rows.append(run_case(case, res, reps, blender, mesher, out, seed, case_naive_max, vs_numpy))
    if rows:
        _print_stages(rows, out)
    if "particles" in cases and more_cases is not None:
        rows += more_cases(reps=reps, blender=blender, mesher=mesher, seed=seed, out=out)
    failed = [r for r in rows if r.get("gate") is False or r.get("edit_gate") is False]
    if failed:
        print(f"# correctness gate FAILED for {len(failed)} case(s)", file=out)
    return 0


def case_list(text):
    """``--cases``: comma-separated names of :data:`CASES` (argparse type)."""
    names = [c.strip() for c in text.split(",") if c.strip()]
    unknown = [c for c in names if c not in CASES] or ([] if names else [text])
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown case {unknown[0]!r} (cases: {', '.join(CASES)})")
    return names
