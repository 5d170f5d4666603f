"""The Blender-side live benchmark: what editing costs in the add-on, end to end (issue 14).

Run from the checkout's root with Blender as a Python module::

    .venv/bin/python scripts/bench_live.py                 # every case, 100 blobs, 5 repetitions
    .venv/bin/python scripts/bench_live.py --reps 2 --blobs 20 --adds 10 --steps 4   # a smoke run

It registers this checkout's add-on (``scripts/checkout.py``) in a headless bpy and times,
with the model at the add-on's default settings (relative resolution 96 voxels across,
preview Half, Live, velocity Full computed when needed) unless a case says otherwise:

``manual adds``
    ``--adds`` scripted ``bpy.ops.implicit.add_source(kind="POINT")`` (+ location and radius)
    on a Manual model, against one meshing of the finished model from scratch (Update Now
    with fresh re-meshers); gate: the mesh is untouched by the adds. The notes give, from
    the same repetitions, what Blender's own ``bpy.ops.object.empty_add`` (+ parent and
    location) costs for as many empties: the floor of an add through ``bpy.ops``, which
    updates the view layer (a relations rebuild for the new object) before and after
    every call.
``drag step``
    ``--blobs`` point empties; move one by half a voxel (alternately +x / -x) and
    ``view_layer.update()``: the depsgraph handler reads the scene, re-meshes incrementally
    and writes the mesh (background mode meshes in the handler, as the UI's timer does).
``preview drag step``
    The same drag driven through the live timer as in the UI (the handler only queues;
    ``runtime.live._timer`` meshes), with the preview forced (``preview.STEP_BUDGET = 0``),
    at the preview level (2x the viewport voxel); gate: once edits stop, the refine gives
    exactly the mesh a from-scratch polygonize at the viewport voxel size gives.
``frame scrub``
    ``--blobs`` empties, every one keyframed on each frame (a random walk); ``frame_set``
    frame after frame with motion blur off, against meshing alone (the same frames meshed
    from scratch with ``runtime.update.mesh_model`` + the writer, frame handlers
    suspended); and, for
    reference, the same scrub with *Compute Velocity: Always* (what every scrub cost before).
``edit mode drag``
    One mesh source of ``--blobs`` vertex blobs (radius attribute) in Edit Mode: move one
    vertex through ``bmesh`` by half a voxel, ``bmesh.update_edit_mesh``, ``view_layer.update()``.
``scripting doc``
    The complete example of ``docs/blender-scripting.md`` (wall time, meshings).

Blob layout: centers uniform in a cube of side ``2.4 N^(1/3)`` and radii uniform in
[1, 2] (the engine bench's scenes), the add-on's default Wyvill kernel, weight 1,
threshold 0.5. Repetitions are interleaved with their baselines. Times are medians (min)
in ms of the wall clock; the notes give the process's median CPU time per step as well,
which a machine shared with other work inflates much less. Never a test:
``tests/blender/test_bench_live.py`` runs it small for its gates.
"""

import argparse
import os
import platform
import re
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import checkout  # noqa: E402  (scripts/checkout.py: the checkout as the extension package)

ROOT = checkout.ROOT


def _med(ts):
    ts = np.asarray(ts) * 1000.0
    return f"{np.median(ts):.1f} / {ts.min():.1f}"


def _ms(ts):
    return float(np.median(ts) * 1000.0)


def _yes(ok):
    return "yes" if ok else "no"


def layout(n, seed=0):
    rng = np.random.default_rng(seed + n)
    s = 1.2 * n ** (1.0 / 3.0)
    return rng.uniform(-s, s, (n, 3)), rng.uniform(1.0, 2.0, n)


class Bench:
    def __init__(self, args):
        import bpy

        self.bpy = bpy
        self.args = args
        self.pkg = checkout.register()
        ops = "implicit_modeling.operators"
        import importlib

        self.update = importlib.import_module(f"{ops}.runtime.update")
        self.live = importlib.import_module(f"{ops}.runtime.live")
        self.preview = importlib.import_module(f"{ops}.runtime.preview")
        self.state = importlib.import_module(f"{ops}.runtime.state").STATE
        self.sfb = importlib.import_module(f"{ops}.convert.scene_from_blender")
        self.writer = importlib.import_module(f"{ops}.convert.mesh_writer")
        engine = "implicit_modeling.implicit_addon"
        self.polygonize = importlib.import_module(f"{engine}.meshing.polygonize").polygonize
        self.rows = []

    # -- scenes ------------------------------------------------------------------
    def fresh(self):
        self.bpy.ops.wm.read_homefile(use_empty=True)

    def model(self, name="Model"):
        bpy = self.bpy
        model = bpy.data.objects.new(name, bpy.data.meshes.new(name))
        model.implicit.role = "MODEL"
        bpy.context.scene.collection.objects.link(model)
        return model

    def empties(self, model, n):
        bpy = self.bpy
        centers, radii = layout(n, self.args.seed)
        out = []
        for i, (c, r) in enumerate(zip(centers, radii)):
            o = bpy.data.objects.new(f"Blob.{i:03d}", None)
            bpy.context.scene.collection.objects.link(o)
            o.parent = model
            o.location = c.tolist()
            o.implicit.role = "SOURCE"
            o.implicit.source.radius = float(r)
            out.append(o)
        return out

    def mesh_key(self, model):
        me = model.data
        co = np.zeros(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
        return co.tobytes(), len(me.polygons)

    def row(self, case, value, baseline="", ratio="", target="", meets="", gate="", note=""):
        """One table row. ``meets`` (the issue's target, timing: informational) is never a
        gate; ``gate`` is a correctness check (PASS / FAIL)."""
        line = f"| {case} | {value} | {baseline} | {ratio} | {target} | {meets} | {gate} | {note} |"
        print(line, flush=True)
        self.rows.append((case, gate))

    # -- cases ---------------------------------------------------------------------
    def manual_adds(self):
        bpy, n = self.bpy, self.args.adds
        centers, radii = layout(n, self.args.seed)
        adds, meshing, empties, untouched = [], [], [], True
        for _ in range(self.args.reps):
            self.fresh()
            bpy.ops.implicit.add_model(with_source=True)
            model = bpy.context.active_object
            model.implicit.model.update_mode = "MANUAL"
            before = self.mesh_key(model)
            t0 = time.perf_counter()
            for c, r in zip(centers, radii):
                bpy.context.view_layer.objects.active = model
                bpy.ops.implicit.add_source(kind="POINT")
                src = bpy.context.active_object
                src.location = c.tolist()
                src.implicit.source.radius = float(r)
            bpy.context.view_layer.update()
            adds.append(time.perf_counter() - t0)
            untouched &= self.mesh_key(model) == before
            self.state.forget_remeshers()  # one meshing from scratch
            bpy.context.view_layer.objects.active = model
            t0 = time.perf_counter()
            bpy.ops.implicit.update()
            meshing.append(time.perf_counter() - t0)
            verts = model.implicit.model.last_vertices
            empties.append(self._blender_adds(centers))
        ratio = _ms(adds) / _ms(meshing)
        self.row(f"{n} scripted adds, Manual", _med(adds), f"one meshing {_med(meshing)}", f"{ratio:.2f}",
                 "< 0.5x one meshing, mesh untouched", _yes(ratio < 0.5), "PASS" if untouched else "FAIL",
                 f"mesh untouched by the adds; {verts} verts; Blender's own "
                 f"{n} x bpy.ops.object.empty_add (+ parent, location) on the same model: {_med(empties)}")

    def _blender_adds(self, centers):
        """The floor of a scripted add: Blender's own ``empty_add`` operator, parented and placed, on a
        fresh Manual model (every ``bpy.ops`` call updates the view layer before and after it)."""
        bpy = self.bpy
        self.fresh()
        bpy.ops.implicit.add_model(with_source=True)
        model = bpy.context.active_object
        model.implicit.model.update_mode = "MANUAL"
        t0 = time.perf_counter()
        for c in centers:
            bpy.context.view_layer.objects.active = model
            bpy.ops.object.empty_add(type="SPHERE")
            empty = bpy.context.active_object
            empty.parent = model
            empty.location = c.tolist()
        bpy.context.view_layer.update()
        return time.perf_counter() - t0

    def _drag_model(self):
        self.fresh()
        model = self.model()
        blobs = self.empties(model, self.args.blobs)
        self.bpy.context.view_layer.update()
        self.update.update_model(model, force=True)
        return model, blobs

    def _across(self, model):
        ms = model.implicit.model
        p = np.zeros(len(model.data.vertices) * 3)
        model.data.vertices.foreach_get("co", p)
        p = p.reshape(-1, 3)
        return (p.max(axis=0) - p.min(axis=0)).max() / ms.last_voxel_size if len(p) else 0.0

    def _steps(self, model, blob, n, cpu=None):
        """``n`` drag steps of ``blob`` (half a voxel, alternately +x / -x), each timed
        (wall clock; the process's CPU time appended to ``cpu``)."""
        bpy = self.bpy
        h = model.implicit.model.last_voxel_size
        out = []
        for k in range(n):
            blob.location.x += 0.5 * h * (1 if k % 2 == 0 else -1)
            t0, c0 = time.perf_counter(), time.process_time()
            bpy.context.view_layer.update()
            out.append(time.perf_counter() - t0)
            if cpu is not None:
                cpu.append(time.process_time() - c0)
        return out

    def drag(self):
        model, blobs = self._drag_model()
        ms = model.implicit.model
        steps, old, cpu = [], [], []
        for _ in range(self.args.reps):  # interleaved with the old default, an absolute voxel of 0.05
            ms.resolution_mode = "RELATIVE"
            self.bpy.context.view_layer.update()
            steps += self._steps(model, blobs[0], self.args.steps, cpu)
            h, n, path, across = ms.last_voxel_size, ms.last_vertices, ms.last_remesh, self._across(model)
            ms.voxel_size = 0.05
            self.bpy.context.view_layer.update()
            old += self._steps(model, blobs[0], max(2, self.args.steps // 3))
            old_n, old_error = ms.last_vertices, ms.last_error
        # the baseline must really mesh at its finer voxel (a refused meshing keeps the last mesh)
        ok = path.startswith("incremental") and not old_error and old_n > n
        self.row(f"drag step, {len(blobs)} point blobs, defaults, end to end (viewport level)", _med(steps),
                 f"old default voxel 0.05: {_med(old)}", f"{_ms(steps) / _ms(old):.2f}", "<= 33 ms",
                 _yes(_ms(steps) <= 33), "PASS" if ok else "FAIL",
                 f"CPU {_ms(cpu):.1f} ms; {n} verts (old default: {old_n}), voxel {h:.4g} "
                 f"(~{across:.0f} across), {path}")

    def preview_drag(self):
        bpy, live, preview = self.bpy, self.live, self.preview
        model, blobs = self._drag_model()
        ms = model.implicit.model
        h = ms.last_voxel_size
        clock = [1000.0]
        saved = live.BACKGROUND_FLUSH, live._clock, preview.STEP_BUDGET, preview.SLOW_MESH
        live.BACKGROUND_FLUSH, live._clock = False, (lambda: clock[0])
        preview.STEP_BUDGET, preview.SLOW_MESH = 0.0, 1e9  # preview forced, never "too slow"
        steps, levels, cpu = [], [], []
        try:
            for k in range(self.args.steps * self.args.reps + 2):
                blobs[0].location.x += 0.5 * h * (1 if k % 2 == 0 else -1)
                t0, c0 = time.perf_counter(), time.process_time()
                bpy.context.view_layer.update()  # queues (the UI's handler)
                live._timer(now=clock[0] + 0.001)  # the timer's tick meshes it
                dt, dc = time.perf_counter() - t0, time.process_time() - c0
                levels.append(ms.last_level)
                if k >= 2:  # the first step meshes the viewport level, the second the preview's first run
                    steps.append(dt)
                    cpu.append(dc)
                clock[0] += 0.016
            pre_remesh, pre_verts, pre_h = ms.last_remesh, ms.last_vertices, ms.last_voxel_size
            for tick in range(4):  # edits stopped: refine
                live._timer(now=clock[0] + preview.REFINE_DELAY + 0.01 + 0.02 * tick)
        finally:
            live.BACKGROUND_FLUSH, live._clock, preview.STEP_BUDGET, preview.SLOW_MESH = saved
        gate = levels[2:] == ["PREVIEW"] * (len(levels) - 2) and ms.last_level == "VIEWPORT" \
            and self._same_as_scratch(model)
        self.row(f"preview drag step, {len(blobs)} point blobs (preview forced)", _med(steps), "", "",
                 "<= 16 ms", _yes(_ms(steps) <= 16), "PASS" if gate else "FAIL",
                 f"CPU {_ms(cpu):.1f} ms; {pre_verts} verts, voxel {pre_h:.4g}, {pre_remesh}; "
                 "the refine = a full viewport mesh")

    def _same_as_scratch(self, model):
        bpy, sfb = self.bpy, self.sfb
        d = sfb.scene_dict_for(model, bpy.context.evaluated_depsgraph_get())
        engine = sfb.model_from_scene_dict(d).model
        fresh = self.polygonize(engine, voxel_size=d["voxel_size"], attributes=True)
        me = model.data
        va = np.zeros(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", va)
        va = va.reshape(-1, 3)
        vb = np.asarray(fresh.vertices).astype(np.float32)
        if len(va) != len(vb):
            return False
        index = {tuple(v): i for i, v in enumerate(vb)}
        try:
            to_b = np.array([index[tuple(v)] for v in va])
        except KeyError:
            return False
        fa = np.zeros(len(me.polygons) * 3, dtype=np.int64)
        me.polygons.foreach_get("vertices", fa)
        return {frozenset(t) for t in to_b[fa.reshape(-1, 3)].tolist()} == \
            {frozenset(t) for t in np.asarray(fresh.faces).tolist()}

    def scrub(self):
        bpy = self.bpy
        self.fresh()
        scene = bpy.context.scene
        model = self.model()
        blobs = self.empties(model, self.args.blobs)
        frames = list(range(1, self.args.steps + 2))
        rng = np.random.default_rng(self.args.seed)
        for b in blobs:
            base = np.array(b.location[:])
            for f in frames:
                b.location = (base + 0.15 * (f - 1) * rng.normal(size=3)).tolist()
                b.keyframe_insert("location", frame=f)
        scene.frame_start, scene.frame_end = frames[0], frames[-1]
        scene.render.use_motion_blur = False
        ms, cs = model.implicit.model, model.implicit_cache
        scene.frame_set(frames[0])
        scrub, alone, always, gates = [], [], [], True
        for _ in range(self.args.reps):
            cs.velocity_use = "AUTO"
            scene.frame_set(frames[0])
            for f in frames[1:]:
                t0 = time.perf_counter()
                scene.frame_set(f)
                scrub.append(time.perf_counter() - t0)
            gates &= "velocity" not in model.data.attributes
            for f in frames[1:]:
                with self.state.frames_suspended():
                    scene.frame_set(f)
                dg = bpy.context.evaluated_depsgraph_get()
                t0 = time.perf_counter()
                mesh, _, _ = self.update.mesh_model(model, dg, fresh=True)  # the frame from scratch
                self.writer.write_mesh(model.data, mesh, smooth=ms.smooth_shading)
                alone.append(time.perf_counter() - t0)
            cs.velocity_use = "ALWAYS"
            scene.frame_set(frames[0])
            for f in frames[1:]:
                t0 = time.perf_counter()
                scene.frame_set(f)
                always.append(time.perf_counter() - t0)
            gates &= "velocity" in model.data.attributes
        ratio = _ms(scrub) / _ms(alone)
        self.row(f"frame scrub, {len(blobs)} blobs, motion blur off", _med(scrub),
                 f"meshing alone {_med(alone)}", f"{ratio:.2f}", "<= 1.1x meshing alone", _yes(ratio <= 1.1),
                 "PASS" if gates else "FAIL",
                 f"no velocity while scrubbing; {ms.last_vertices} verts; with Compute Velocity: Always "
                 f"{_med(always)} = {_ms(always) / _ms(alone):.2f}x meshing alone")

    def edit_mode_drag(self):
        import bmesh

        bpy = self.bpy
        self.fresh()
        model = self.model()
        centers, radii = layout(self.args.blobs, self.args.seed)
        me = bpy.data.meshes.new("Blobs")
        me.from_pydata(centers.tolist(), [], [])
        me.attributes.new("radius", "FLOAT", "POINT").data.foreach_set("value", radii)
        obj = bpy.data.objects.new("Blobs", me)
        bpy.context.scene.collection.objects.link(obj)
        obj.parent = model
        obj.implicit.role = "SOURCE"
        src = obj.implicit.source
        src.mesh_elements, src.thickness, src.attribute, src.radius = "VERTICES", "ATTRIBUTE", "radius", 1.0
        bpy.context.view_layer.update()
        self.update.update_model(model, force=True)
        ms = model.implicit.model
        h = ms.last_voxel_size
        bpy.context.view_layer.objects.active = obj
        obj.select_set(True)
        bpy.ops.object.mode_set(mode="EDIT")
        bm = bmesh.from_edit_mesh(me)
        bm.verts.ensure_lookup_table()
        steps, cpu = [], []
        for k in range(self.args.steps * self.args.reps):
            t0, c0 = time.perf_counter(), time.process_time()
            bm.verts[0].co.x += 0.5 * h * (1 if k % 2 == 0 else -1)
            bmesh.update_edit_mesh(me)
            bpy.context.view_layer.update()
            steps.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        ok = ms.last_remesh.startswith("incremental") and ms.last_error == ""
        bpy.ops.object.mode_set(mode="OBJECT")
        self.row(f"Edit Mode drag, 1 of {len(centers)} blobs in one mesh source", _med(steps), "", "",
                 "<= 33 ms", _yes(_ms(steps) <= 33), "PASS" if ok else "FAIL",
                 f"CPU {_ms(cpu):.1f} ms; read through bmesh; {ms.last_vertices} verts, {ms.last_remesh}")

    def scripting_doc(self):
        text = open(os.path.join(ROOT, "docs", "blender-scripting.md"), encoding="utf-8").read()
        block = re.findall(r"```python\n(.*?)```", text, flags=re.S)[0]
        meshed = []
        real = self.update.mesh_model

        def counting(model, *a, **k):
            if self.sfb.source_tree(model):
                meshed.append(model.name)
            return real(model, *a, **k)

        self.update.mesh_model = counting
        cwd = os.getcwd()
        os.chdir(ROOT)
        try:
            t0 = time.perf_counter()
            ns = {"__name__": "__main__"}
            exec(compile(block, "docs/blender-scripting.md", "exec"), ns)
            dt = time.perf_counter() - t0
        finally:
            os.chdir(cwd)
            self.update.mesh_model = real
        ok = ns["settings"].last_error == "" and len(meshed) == 1
        self.row("docs/blender-scripting.md example", f"{dt * 1000:.0f}", "", "", "faster than before (23 s)",
                 "",
                 "PASS" if ok else "FAIL", f"{len(meshed)} meshing(s), {ns['settings'].last_vertices} verts")


CASES = ("adds", "drag", "preview", "scrub", "edit", "doc")


def main(argv=None):
    p = argparse.ArgumentParser(prog="scripts/bench_live.py", description=__doc__.split("\n")[0])
    p.add_argument("--blobs", type=int, default=100, help="blobs of the drag, scrub and Edit Mode cases")
    p.add_argument("--adds", type=int, default=40, help="scripted adds of the Manual case")
    p.add_argument("--steps", type=int, default=10, help="drag steps / scrubbed frames per repetition")
    p.add_argument("--reps", type=int, default=5, help="repetitions")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma separated, of {', '.join(CASES)}")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    if any(c not in CASES for c in cases) or min(args.blobs, args.adds, args.steps, args.reps) < 1:
        print(f"bench_live: --cases of {CASES}; --blobs, --adds, --steps, --reps >= 1", file=sys.stderr)
        return 2
    bench = Bench(args)
    import bpy

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# bench_live: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {load:.1f} at start, Python {platform.python_version()}, NumPy {np.__version__}, "
          f"Blender {bpy.app.version_string}")
    print(f"# reps={args.reps}, steps={args.steps}, blobs={args.blobs}, adds={args.adds}; times in ms as "
          "median / min")
    print("| case | ms (med / min) | baseline (med / min) | ratio | target | meets it here | gate | notes |")
    print("|---|---|---|---|---|---|---|---|")
    run = {"adds": bench.manual_adds, "drag": bench.drag, "preview": bench.preview_drag, "scrub": bench.scrub,
           "edit": bench.edit_mode_drag, "doc": bench.scripting_doc}
    for c in cases:
        run[c]()
    failed = [case for case, gate in bench.rows if gate == "FAIL"]
    if failed:
        print(f"# gate FAILED: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
