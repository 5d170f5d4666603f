"""Polygonize a model into one welded, watertight, outward-oriented mesh.

Pipeline
--------
1. **Domain and lattice** (:mod:`.lattice`). The domain is ``model.bounds()``
   (or ``bounds``) grown by one voxel. Samples sit on a global lattice
   ``h * (g + 1/2)`` (``g`` integer, ``h`` the voxel size) — the lattice
   Blender's metaball tessellator uses (corner ``i`` at ``(i - 0.5) * size``)
   — so the mesh does not swim when the bounds move.
2. **Narrow band by interval culling.** The lattice is cut into blocks of
   ``BLOCK`` (8) cells. Starting from a few large blocks, every block is
   tested with ``root.interval(lo, hi)``: a block whose range of ``F`` lies
   entirely above or entirely below the threshold ``T`` holds no surface
   and is dropped (whole octants at a time); the others are split into 8
   until the 8-cell blocks remain. Only those blocks are sampled; the dense
   grid is never filled nor scanned.
3. **Extraction** by one of the backends (``mesher``, :mod:`.backends`):
   ``"numpy"`` — :mod:`.marching`, vectorized marching cubes [1]_ over the
   active cells only, welded by construction; ``"skimage"`` —
   ``skimage.measure.marching_cubes`` (Lewiner et al. [2]_) per block,
   welded by lattice edge;
   ``"openvdb"`` — OpenVDB's volume-to-mesh (bundled with Blender) on a
   sparse grid built from the active blocks, with ``adaptivity``.
4. **Per-vertex data** (:mod:`.vertex_data`): normals from the analytic
   gradient (``-grad F / |grad F|``), blended colors, dominant element and
   material, rest coordinates and texture coordinates
   (:meth:`~implicit_addon.field.node.Node.accumulate_attributes`),
   optionally mean and Gaussian curvature from the Hessian.

Guarantee
---------
``interval`` is conservative for every node, so a culled block contains no
lattice sample on the other side of ``T`` from the rest of the block: **the
mesh is exactly the one marching cubes would produce on the full dense
lattice of the same voxel size** (culling loses nothing). In particular
every part of the surface that separates lattice samples is found: every
component or thin feature that contains at least one lattice sample
(anything at least one voxel thick in every direction is sure to), and
every hole or gap that leaves one out.

Mesh properties
---------------
One welded mesh; closed 2-manifold wherever the surface lies inside the
domain; where ``bounds`` cuts the model, lattice samples outside the box
count as outside, so the cut is capped (within a voxel of the box face) and
the mesh stays closed (the ``"numpy"`` and ``"skimage"`` backends; OpenVDB's adaptive
meshing is closed but may be non-manifold at high adaptivity); faces
counter-clockwise seen from outside; no degenerate faces (a vertex stays at
least 0.001 voxel from the lattice points).

Memory
------
Sampling costs about :data:`.lattice.BYTES_PER_SAMPLE` bytes per lattice
point of an active block. Before anything large is allocated the request is
checked against ``budget_bytes`` (default :data:`.lattice.DEFAULT_BUDGET`): an
absurd resolution is refused from the lattice size alone, a large one from the
projected number of active blocks after the first culling levels, and finally
from the exact count; each refusal is a
:class:`~implicit_addon.errors.BudgetError` stating the requested size and the
budget.

References
----------
.. [1] W. E. Lorensen and H. E. Cline, "Marching Cubes: A High Resolution 3D
       Surface Construction Algorithm," Computer Graphics (Proc. SIGGRAPH
       '87), vol. 21, no. 4, pp. 163-169, 1987.
.. [2] T. Lewiner, H. Lopes, A. W. Vieira and G. Tavares, "Efficient
       Implementation of Marching Cubes' Cases with Topological Guarantees,"
       Journal of Graphics Tools, vol. 8, no. 2, pp. 1-15, 2003.
"""

import time

import numpy as np

from .. import jit
from ..errors import ModelError
from ..field.attributes import AttributeAccumulator
from ..field.bounds import Box
from .backends import extract_openvdb, extract_skimage, pick_mesher
from .budget import MemoryPlan
from .lattice import BLOCK, DEFAULT_BUDGET, Lattice, check_indices, domain, voxel_size_for
from .marching import Extraction, extract_blocks, warm_up_parts
from .mesh import Mesh
from .progress import WORK_PER_CHUNK, Progress, check_work, per_point, upfront_work
from .vertex_data import attribute_set, vertex_data


def polygonize(model, voxel_size=None, resolution=None, bounds=None, mesher="auto", adaptivity=0.0,
               attributes=True, curvature=False, budget_bytes=None, progress=None, max_work=None):
    """Mesh the surface ``F = T`` of ``model``.

    Parameters
    ----------
    model : Model
    voxel_size : float, optional
        Lattice spacing in model units.
    resolution : int, optional
        Voxels along the longest side of the bounds (used when
        ``voxel_size`` is not given; default 64).
    bounds : Box or (lo, hi), optional
        Domain; default ``model.bounds()``. Required for unbounded models.
    mesher : {"auto", "numpy", "skimage", "openvdb"}
        Extraction backend; ``mesh.stats["mesher"]`` says which ran.
    adaptivity : float in [0, 1]
        OpenVDB only: merge faces in flat regions (0 = uniform mesh).
    attributes : bool, str or iterable of str
        Attribute groups (:data:`.vertex_data.ATTRIBUTE_GROUPS`): ``"color"``
        computes ``"color"``, ``"material"``, ``"element"`` per vertex and
        ``"material"`` per face; ``"rest"`` the coordinates that stick,
        ``"rest_position"`` (V, 3) and ``"uv"`` (V, 2) (see
        ``docs/user-guide.md``, "Texture coordinates that stick"). ``True``
        (the default) is both, ``False`` none.
    curvature : bool
        Also compute ``"mean_curvature"`` and ``"gaussian_curvature"``.
    budget_bytes : int, optional
        Memory budget (default :data:`DEFAULT_BUDGET`), for everything the
        run allocates (:mod:`.budget`).
    progress : callable, optional
        ``progress(fraction, stage)``, called between blocks of work;
        returning true stops the run (:class:`.progress.Interrupted`).
    max_work : float, optional
        Refuse a run projected to take more element evaluations
        (:func:`.progress.projected_work`), before sampling.

    Returns
    -------
    Mesh

    Raises
    ------
    BudgetError
        The request would exceed the memory budget (raised before the
        memory is allocated) or ``max_work``.
    Interrupted
        ``progress`` asked to stop.
    ModelError
        Bad parameters (non-positive voxel size, unbounded model without
        ``bounds``, unknown mesher...).
    """
    t_start = time.perf_counter()
    stats = {}
    attributes = attribute_set(attributes)  # a bad name fails before any work
    budget = DEFAULT_BUDGET if budget_bytes is None else int(budget_bytes)
    if budget <= 0:
        raise ModelError("budget_bytes", "must be > 0")
    backend = pick_mesher(mesher)
    if not (0.0 <= float(adaptivity) <= 1.0):
        raise ModelError("adaptivity", f"must be within [0, 1], got {adaptivity}")

    plan = MemoryPlan(model, None, budget)  # refuses too many elements before anything is allocated
    report = Progress(progress)
    report("bounds", force=True)  # a first chance to stop, before the bounds (long for many leaves)
    if max_work is not None or report:
        work = upfront(model, plan, bounds, voxel_size, resolution)
        check_work(plan, None, max_work, work)
        if hasattr(progress, "projected"):
            progress.projected(work)
    if bounds is None:
        plan.check_bounds()
    box = domain(model, bounds)
    if box is None:
        return finish(Mesh.empty(), stats, backend, None, t_start)
    h = voxel_size_for(box, voxel_size, resolution)
    grid = Lattice(box, h)
    stats.update(voxel_size=h, lattice=grid.shape.tolist())
    grid.check_size(budget)

    t0 = time.perf_counter()
    blocks, inside_blocks = grid.cull(model, plan, report)
    if report:
        report.per_point = per_point(plan)  # element evaluations per vertex: the chunks' size
    stats.update(active_blocks=len(blocks), seconds_cull=time.perf_counter() - t0)
    if len(blocks) == 0:
        return finish(Mesh.empty(), stats, backend, h, t_start)
    if max_work is not None or report:  # projected only when asked for: it counts the crowding
        stats["work_estimate"] = check_work(plan, len(blocks), max_work)

    t0 = time.perf_counter()
    # Outside model.bounds() F <= T already; only a user box needs clamping.
    values = grid.sample(model, blocks, clamp=bounds is not None, progress=report)
    stats["seconds_sample"] = time.perf_counter() - t0

    plan.check_mesh(values, attributes)  # the vertices the samples can make, before extraction
    stats["memory_estimate"] = int(plan.peak)
    report("extract", force=True)

    t0 = time.perf_counter()
    if backend == "numpy":
        mesh, _ = mesh_blocks(model, grid, blocks, values, attributes, curvature, stats, progress=report)
        report("attributes", 1, 1, force=True)
        return finish(mesh, stats, backend, h, t_start)
    if backend == "skimage":
        lat, faces = extract_skimage(values, blocks)
    else:
        lat, faces = extract_openvdb(values, blocks, inside_blocks, adaptivity)
    stats["seconds_extract"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh = Mesh(grid.to_world(lat), faces.astype(np.int64, copy=False))
    vertex_data(model, mesh, attributes, curvature, *reporting(model, None, None, report))
    stats["seconds_attributes"] = time.perf_counter() - t0
    report("attributes", 1, 1, force=True)
    return finish(mesh, stats, backend, h, t_start)


def upfront(model, plan, bounds, voxel_size, resolution):
    """:func:`.progress.upfront_work` with the lattice spacing the run will use, from the leaves'
    own boxes (or ``bounds``) before the model's bounds are computed."""
    if bounds is not None:
        box = domain(model, bounds)
    else:
        lo = [leaf.lo.min(axis=0) for leaf in plan.leaves() if len(leaf.lo)]
        hi = [leaf.hi.max(axis=0) for leaf in plan.leaves() if len(leaf.hi)]
        box = Box(np.min(lo, axis=0), np.max(hi, axis=0)) if lo else None
    if box is None or box.is_empty or not np.all(np.isfinite(box.size)):
        return 0.0
    h = voxel_size_for(box, voxel_size, resolution)
    check_indices(box.grown(h), h)  # a voxel size the lattice cannot hold is that, not "much work"
    return upfront_work(plan, h, passes=4)


def mesh_blocks(model, grid, blocks, values, attributes, curvature, stats, frame=None, details=False,
                progress=None):
    """NumPy marching cubes of sampled blocks, then the per-vertex data.

    ``frame`` (lattice index of lattice point 0, a multiple of ``BLOCK``;
    default ``grid.g0``) says in which frame ``blocks`` are given. Returns
    ``(mesh, extraction)``; the :class:`.marching.Extraction` says which
    block made each face only with ``details``. ``progress`` (a
    :class:`.progress.Progress`) is told between chunks of normals and
    attributes.
    """
    t0 = time.perf_counter()
    if details or jit.enabled():  # the compiled extraction also gives the mesh's edges
        ex = extract_blocks(values, blocks, BLOCK, details=True)
    else:
        v, f, vb = extract_blocks(values, blocks, BLOCK, return_blocks=True)
        ex = Extraction(v, f, vb, None)
    stats["seconds_extract"] = time.perf_counter() - t0
    frame = grid.g0 if frame is None else frame
    t0 = time.perf_counter()
    mesh = Mesh(grid.to_world(ex.vertices, frame), ex.faces, edges=ex.edges, corner_edges=ex.corner_edges)
    evaluate = accumulate = None
    # Reuse the (block, element) pairs of the sampling pass.
    origins = grid.block_lo(blocks, frame=frame)
    fast = getattr(model.root, "evaluate_in_blocks", None)
    if fast is not None:
        # Normals alone need no float64 (about 1e-5 of a unit vector);
        # curvatures from the same gradients get full precision.
        dtype = np.float64 if curvature else np.float32

        def evaluate(p, rows):
            return fast(p, ex.vertex_blocks[rows], origins, grid.h, BLOCK + 1, dtype=dtype, values=False)
    fast_acc = getattr(model.root, "accumulate_attributes_in_blocks", None)
    rows_acc = None
    if fast_acc is not None:
        def rows_acc(p, acc, rows):
            fast_acc(p, acc, ex.vertex_blocks[rows], origins, grid.h, BLOCK + 1)

        def accumulate(p, acc):
            rows_acc(p, acc, slice(None))
    vertex_data(model, mesh, attributes, curvature,
                *reporting(model, evaluate, accumulate, progress, rows_acc))
    stats["seconds_attributes"] = time.perf_counter() - t0
    return mesh, ex


def reporting(model, evaluate, accumulate, progress, rows_acc=None):
    """``(evaluate, accumulate)`` for :func:`.vertex_data.vertex_data` that report to ``progress``.

    Normals go in chunks of about :data:`.progress.WORK_PER_CHUNK` element
    evaluations, and so do the attributes: through ``rows_acc(p, acc, rows)``
    (the block fast path, for the vertices ``rows``) when given, else the
    tree's own ``accumulate_attributes``. Without ``progress`` both are
    returned unchanged.
    """
    if not progress:
        return evaluate, accumulate
    step = max(1, int(WORK_PER_CHUNK // max(getattr(progress, "per_point", 1.0), 1.0)))
    inner = evaluate or (lambda p, rows: model.evaluate(p))

    def evaluate_reporting(p, rows):
        start = rows.start or 0
        if len(p) <= step:
            out = inner(p, rows)
            progress("normals", rows.stop, rows.stop)
            return out
        v, g = [], []
        for s in range(0, len(p), step):
            e = min(s + step, len(p))
            vs, gs = inner(p[s:e], slice(start + s, start + e))
            v.append(vs)
            g.append(gs)
            progress("normals", start + e, start + len(p))
        return (None if v[0] is None else np.concatenate(v)), np.concatenate(g)

    if accumulate is None or rows_acc is not None:
        def accumulate(p, acc):
            # Chunks of vertices, each into its own accumulator (element ids are
            # given per call in the same leaf order, so every chunk numbers them
            # alike), copied into the rows of ``acc``, which are disjoint.
            for s in range(0, len(p), step):
                e = min(s + step, len(p))
                part = AttributeAccumulator(e - s, rest=acc.rest is not None)
                if rows_acc is not None:
                    rows_acc(p[s:e], part, slice(s, e))
                else:
                    model.root.accumulate_attributes(p[s:e], part)
                for key in ("weight", "color", "best", "element", "material", "rest"):
                    if getattr(acc, key) is not None:
                        getattr(acc, key)[s:e] = getattr(part, key)
                acc.names, acc.charts = part.names, part.charts
                progress("attributes", e, len(p))
    return evaluate_reporting, accumulate


def _warm_up_kernels():
    """Every compiled kernel once, with the argument types of a real run (:func:`.jit.add_warm_up`)."""
    from ..field.model import Model
    from ..nodes.balls import Balls
    from ..nodes.blends import Max, Sum
    from ..nodes.skeletons import Polyline, Segment

    model = Model(Balls([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0]], [1.0, 0.8], [2.0, -0.2], kernel="blender"), 0.6)
    polygonize(model, resolution=12, attributes=True)
    # the merge of block lists that threads made (a model this small is never split)
    start, balls = np.array([0, 1, 1], dtype=np.int64), np.array([0], dtype=np.int64)
    jit.kernels().balls.merge_block_lists(start, balls, start, balls)
    warm_up_parts(jit.kernels().marching)
    # the add-on's default kernel (Wyvill: jit/wyvill.py)
    polygonize(Model(Balls([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0]], [1.0, 0.8], [2.0, 1.0], kernel="wyvill"), 0.6),
               resolution=12, attributes=True)
    # a domain box cut through the model: the extraction's fix-up path for unsampled owners
    polygonize(model, resolution=12, bounds=(np.array([-1.2, -1.2, -1.2]), np.array([0.3, 1.2, 1.2])))
    # segment packs (bones, capsules: one segment a leaf; curves: several), both blends, both radii
    bones = [Segment([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], radius=0.5, weight=2.0),
             Segment([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], radius=[0.5, 0.4], weight=2.0)]
    curves = [Polyline([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]], radius=0.5, weight=2.0),
              Polyline([[0.0, 0.0, 0.5], [0.0, 1.0, 0.5]], radius=[0.5, 0.4], weight=2.0)]
    for blend in (Sum, Max):
        polygonize(Model(blend(bones), 0.6), resolution=12)
        polygonize(Model(blend(curves), 0.6), resolution=12)


jit.add_warm_up(_warm_up_kernels)


def finish(mesh, stats, backend, h, t_start):
    """Complete ``mesh``'s normals and ``stats`` (mesher, counts, seconds since ``t_start``)."""
    if mesh.normals is None:
        mesh.normals = np.zeros((len(mesh.vertices), 3))
    stats.update(mesher=backend, voxel_size=h, vertices=len(mesh.vertices), faces=len(mesh.faces),
                 seconds=time.perf_counter() - t_start)
    mesh.stats.update(stats)
    return mesh
