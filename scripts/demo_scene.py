"""The demo's scene: stage (camera, lights, ground) and the three implicit parts.

Used by scripts/demo.py and scripts/make_docs_images.py. Needs bpy.

The parts are described once, as skeletons with radii plus the per-frame
parameters (arm angle, morph factor, twist rate), in :data:`PARTS`. The
driver turns them into meshes for each frame.
"""

import math

import bpy
import numpy as np
from mathutils import Vector

#: Threshold of every demo model.
THRESHOLD = 0.5

#: Part name -> (location x, base color).
PART_LAYOUT = {
    "Figure": (-2.7, (0.90, 0.42, 0.18, 1.0)),
    "Metamorphosis": (0.0, (0.10, 0.55, 0.75, 1.0)),
    "Twist": (2.7, (0.55, 0.30, 0.85, 1.0)),
}


def loop(frame, frames):
    """0 -> 1 -> 0 over the animation, smooth at both ends (a seamless GIF loop)."""
    return 0.5 - 0.5 * math.cos(2.0 * math.pi * (frame - 1) / max(frames, 1))


# ----------------------------------------------------------------------------
# Stage
def _material(name, color, roughness=0.4):
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = color
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = color
        bsdf.inputs["Roughness"].default_value = roughness
    return mat


def build_stage(scene):
    """Camera, sun, sky and a ground plane, framed for the three parts."""
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = 38
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (0.0, -10.0, 3.4)
    direction = Vector((0.0, 0.0, 1.05)) - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam

    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy = 3.5
    sun_data.angle = math.radians(12)
    sun = bpy.data.objects.new("Sun", sun_data)
    sun.rotation_euler = (math.radians(50), math.radians(10), math.radians(-35))
    scene.collection.objects.link(sun)

    world = bpy.data.worlds.new("World")
    world.color = (0.30, 0.33, 0.38)
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (0.30, 0.34, 0.40, 1.0)
        bg.inputs["Strength"].default_value = 0.8
    scene.world = world

    ground_mesh = bpy.data.meshes.new("Ground")
    s = 30.0
    ground_mesh.from_pydata([(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [], [(0, 1, 2, 3)])
    ground = bpy.data.objects.new("Ground", ground_mesh)
    ground_mesh.materials.append(_material("Ground", (0.55, 0.55, 0.57, 1.0), roughness=0.8))
    scene.collection.objects.link(ground)
    return cam


# ----------------------------------------------------------------------------
# Skeletons of the three parts (model units; z up, ground at z = 0)
def figure_segments(wave):
    """Segments (a, b, R) of the blobby figure; ``wave`` in [0, 1] lifts the arm."""
    segs = []
    segs.append(((0, 0, 0.95), (0, 0, 1.55), 0.80))         # torso
    segs.append(((0, 0, 2.08), (0, 0, 2.08), 0.72))         # head
    for side in (-1, 1):
        hip, knee, foot = (side * 0.22, 0, 0.95), (side * 0.27, 0, 0.50), (side * 0.30, -0.06, 0.10)
        segs += [(hip, knee, 0.42), (knee, foot, 0.40)]
    # left arm hangs
    segs += [((-0.38, 0, 1.55), (-0.70, 0, 1.20), 0.36), ((-0.70, 0, 1.20), (-0.80, 0, 0.88), 0.34)]
    # right arm waves: the forearm swings about the raised elbow
    elbow = np.array([0.80, 0.0, 1.72])
    angle = math.radians(-25 + 70 * wave)
    hand = elbow + 0.42 * np.array([math.sin(angle), 0.0, math.cos(angle)])
    segs += [((0.38, 0, 1.55), tuple(elbow), 0.36), (tuple(elbow), tuple(hand), 0.34)]
    return segs


def ring_points(center, radius, n=48, tilt=0.0):
    """A ring in the xz plane (facing the camera), turned by ``tilt`` about x, as a closed polyline."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c = np.asarray(center, float)
    z = np.sin(t)
    return c + radius * np.stack([np.cos(t), -math.sin(tilt) * z, math.cos(tilt) * z], axis=1)


#: Three strands at 120 degrees around the twist axis, far enough apart to stay three
#: strands (their fields sum to under the threshold between them), so the twist winds them
#: into a rope instead of fusing them into one column.
_STRANDS = [(0.42 * math.cos(a), 0.42 * math.sin(a))
            for a in (math.pi / 2 + k * 2 * math.pi / 3 for k in range(3))]
TWIST_BARS = [((x, y, 0.25), (x, y, 2.05), 0.5) for x, y in _STRANDS]

#: Morph factor at the start and the middle of the loop. The ball flattens into a disc and
#: the ring's hole opens at factor 0.5 (linear morph), so the loop spends its frames on that
#: change instead of holding the finished ring for most of them.
MORPH_RANGE = (0.15, 0.85)
#: The ring's tilt towards the camera (about x): face on, the flattening would not show.
RING_TILT = math.radians(35)


# ----------------------------------------------------------------------------
# Fallback field (used until the add-on's operators can build the scene):
# Blender's metaball kernel (1 - s^2)^3 of the distance to each segment.
def _segment_distance(p, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    L2 = float(ab @ ab)
    if L2 == 0.0:
        return np.linalg.norm(p - a, axis=1)
    t = np.clip((p - a) @ ab / L2, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _kernel(d, R):
    s2 = np.minimum((d / R) ** 2, 1.0)
    return (1.0 - s2) ** 3


def segments_field(p, segs):
    f = np.zeros(len(p))
    for a, b, R in segs:
        f += _kernel(_segment_distance(p, a, b), R)
    return f


def polyline_segments(points, R, closed=True):
    n = len(points)
    idx = range(n if closed else n - 1)
    return [(tuple(points[i]), tuple(points[(i + 1) % n]), R) for i in idx]


def part_field(name, frame, frames):
    """(field function, bounds lo, bounds hi) of a part in its own frame."""
    t = loop(frame, frames)
    if name == "Figure":
        segs = figure_segments(t)
        return (lambda p: segments_field(p, segs)), (-1.5, -0.6, -0.1), (1.6, 0.6, 2.6)
    if name == "Metamorphosis":
        ball = [((0, 0, 1.1), (0, 0, 1.1), 1.75)]
        ring = polyline_segments(ring_points((0, 0, 1.1), 0.72, tilt=RING_TILT), 0.55)
        t = MORPH_RANGE[0] + (MORPH_RANGE[1] - MORPH_RANGE[0]) * t
        # The ring is a polyline of segments, so normalize its (overlapping)
        # sum by the value it takes on the skeleton.
        on_skel = segments_field(np.array(ring[0][:1]), ring)[0]

        def f(p):
            return (1.0 - t) * segments_field(p, ball) + t * segments_field(p, ring) / on_skel

        return f, (-1.2, -1.0, 0.0), (1.2, 1.0, 2.2)
    if name == "Twist":
        rate = 1.8 * t  # radians per unit of height

        def f(p):
            ang = -rate * (p[:, 2] - 0.25)
            c, s = np.cos(ang), np.sin(ang)
            q = np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1)
            return segments_field(q, TWIST_BARS)

        return f, (-0.9, -0.9, -0.1), (0.9, 0.9, 2.4)
    raise KeyError(name)


def mesh_field(func, lo, hi, voxel):
    """Dense-grid marching cubes of ``func = THRESHOLD`` (fallback polygonizer)."""
    from skimage.measure import marching_cubes

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = np.maximum(np.ceil((hi - lo) / voxel).astype(int) + 1, 2)
    axes = [lo[i] + voxel * np.arange(n[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    vol = func(grid).reshape(n)
    vol = np.pad(vol, 1, constant_values=0.0)
    if vol.max() <= THRESHOLD:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    verts, faces, _, _ = marching_cubes(vol, THRESHOLD, spacing=(voxel,) * 3)
    verts = verts + lo - voxel
    # skimage orients faces for a field that increases outward; ours
    # increases inward, so flip them to face out.
    return verts, faces[:, ::-1].astype(np.int64)


def write_mesh(me, verts, faces):
    """Replace ``me``'s geometry with a triangle mesh, via foreach_set (fast path)."""
    me.clear_geometry()
    nv, nf = len(verts), len(faces)
    me.vertices.add(nv)
    me.loops.add(3 * nf)
    me.polygons.add(nf)
    me.attributes["position"].data.foreach_set("vector", np.ascontiguousarray(verts, np.float32).ravel())
    me.attributes[".corner_vert"].data.foreach_set("value", np.ascontiguousarray(faces, np.int32).ravel())
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nf, 3, dtype=np.int32))
    me.update()
    me.shade_smooth()


class FallbackDriver:
    """Meshes each part per frame with :func:`part_field` and writes it to a mesh object."""

    def __init__(self, scene, args):
        self.voxel = args.voxel
        self.frames = args.frames
        self.objects = {}
        for name, (x, color) in PART_LAYOUT.items():
            me = bpy.data.meshes.new(name)
            me.materials.append(_material(name, color))
            obj = bpy.data.objects.new(name, me)
            obj.location = (x, 0.0, 0.0)
            scene.collection.objects.link(obj)
            self.objects[name] = obj

    def describe(self):
        return "the fallback dense-grid mesher (the add-on operators are not available)"

    def finish(self):
        pass

    def can_render_animation(self):
        return False

    def update(self, scene, frame):
        counts = []
        for name, obj in self.objects.items():
            func, lo, hi = part_field(name, frame, self.frames)
            verts, faces = mesh_field(func, lo, hi, self.voxel)
            write_mesh(obj.data, verts, faces)
            counts.append(f"{name} {len(faces)} tris")
        return ", ".join(counts)


# ----------------------------------------------------------------------------
# The real thing: the three parts as Implicit Models built with the add-on's
# operators and RNA properties, animated with ordinary keyframes.
def _keyframe_loop(owner, path, values, frames, index=-1, interpolation=None):
    """Key ``owner.path`` to values[0] at frame 1, values[1] mid-way, values[0] at the end + 1
    (new keys take ``interpolation``, e.g. ``"LINEAR"``, else the user's default)."""
    mid = 1 + frames // 2
    edit = bpy.context.preferences.edit
    default = edit.keyframe_new_interpolation_type
    edit.keyframe_new_interpolation_type = interpolation or default
    try:
        for frame, value in ((1, values[0]), (mid, values[1]), (frames + 1, values[0])):
            if index >= 0:
                getattr(owner, path)[index] = value
            else:
                setattr(owner, path, value)
            owner.keyframe_insert(path, index=index, frame=frame)
    finally:
        edit.keyframe_new_interpolation_type = default


def _source(obj, parent, radius, kernel="BLENDER"):
    obj.parent = parent
    obj.implicit.role = "SOURCE"
    src = obj.implicit.source
    src.radius = radius
    src.kernel = kernel
    return obj


def _add_model(scene, name, x, color, voxel):
    scene.cursor.location = (x, 0.0, 0.0)
    bpy.ops.implicit.add_model(with_source=False)
    model = bpy.context.view_layer.objects.active
    model.name = name
    model.data.name = name
    model.data.materials.append(_material(name, color))
    ms = model.implicit.model
    ms.threshold = THRESHOLD
    ms.render_voxel_size = voxel
    ms.voxel_size = max(voxel, 0.06)
    ms.update_mode = "MANUAL"  # the demo re-meshes each frame itself
    return model


def _figure_armature(scene, model, frames):
    """An armature whose bones are the figure's limbs; the right forearm waves."""
    arm = bpy.data.armatures.new("FigureRig")
    rig = bpy.data.objects.new("FigureRig", arm)
    scene.collection.objects.link(rig)
    _source(rig, model, 1.0)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bones = {}
    for name, (a, b, r) in zip(BONE_NAMES, figure_segments(0.0), strict=True):
        if a == b:  # the head: a short vertical bone
            a, b = (a[0], a[1], a[2] - 0.12), (b[0], b[1], b[2] + 0.12)
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = a, b
        eb.head_radius = eb.tail_radius = r
        eb.roll = 0.0
        bones[name] = eb
    bones["Forearm.R"].parent = bones["UpperArm.R"]
    bpy.ops.object.mode_set(mode="OBJECT")
    pb = rig.pose.bones["Forearm.R"]
    pb.rotation_mode = "XYZ"
    _keyframe_loop(pb, "rotation_euler", (math.radians(35), math.radians(-35)), frames, index=2)
    return rig


BONE_NAMES = ("Torso", "Head", "Thigh.L", "Shin.L", "Thigh.R", "Shin.R",
              "UpperArm.L", "Forearm.L", "UpperArm.R", "Forearm.R")


def _morph_sources(scene, model, frames):
    """A ball and a ring below a model whose blend is Morph (factor keyframed)."""
    ball = bpy.data.objects.new("A_Ball", None)
    ball.empty_display_type = "SPHERE"
    scene.collection.objects.link(ball)
    _source(ball, model, 1.75)
    ball.location = (0.0, 0.0, 1.1)
    cu = bpy.data.curves.new("B_Ring", "CURVE")
    cu.dimensions = "3D"
    sp = cu.splines.new("POLY")
    pts = ring_points((0.0, 0.0, 0.0), 0.72, tilt=RING_TILT)
    sp.points.add(len(pts) - 1)
    for p, c in zip(sp.points, pts, strict=True):
        p.co = (c[0], c[1], c[2], 1.0)
        p.radius = 1.0
    sp.use_cyclic_u = True
    ring = bpy.data.objects.new("B_Ring", cu)
    scene.collection.objects.link(ring)
    _source(ring, model, 0.55)
    ring.location = (0.0, 0.0, 1.1)
    g = model.implicit.group
    g.blend = "MORPH"
    g.morph_curve = "LINEAR"  # evenly timed: the cosine curve would rush through the hole's opening
    _keyframe_loop(g, "morph_factor", MORPH_RANGE, frames, interpolation="LINEAR")
    return [ball, ring]


def _twist_sources(scene, model, frames):
    """Three vertical strands (mesh-edges sources) under a Twist warp (amount keyframed): a rope."""
    bpy.context.view_layer.objects.active = model
    bpy.ops.implicit.add_warp(warp="TWIST", move_selected=False)
    warp = bpy.context.view_layer.objects.active
    warp.name = "TwistWarp"
    w = warp.implicit.warp
    w.axis = "Z"
    _keyframe_loop(w, "amount", (0.0, 2.4), frames)
    # One mesh-edges source per strand: the warp sums its children (a single source
    # would take the nearest strand's field only).
    bars = []
    for i, (a, b, r) in enumerate(TWIST_BARS):
        me = bpy.data.meshes.new(f"Bar{i}")
        me.from_pydata([a, b], [(0, 1)], [])
        bar = bpy.data.objects.new(f"Bar{i}", me)
        scene.collection.objects.link(bar)
        bar.display_type = "WIRE"
        _source(bar, warp, r)
        bar.implicit.source.mesh_elements = "EDGES"
        bars.append(bar)
    return [warp, *bars]


class AddonDriver:
    """Re-meshes the add-on's models for each frame at their render voxel size."""

    def __init__(self, scene, args, live):
        self.live = live
        self.models = []
        for name, (x, color) in PART_LAYOUT.items():
            model = _add_model(scene, name, x, color, args.voxel)
            if name == "Figure":
                _figure_armature(scene, model, args.frames)
            elif name == "Metamorphosis":
                _morph_sources(scene, model, args.frames)
            else:
                _twist_sources(scene, model, args.frames)
            self.models.append(model)
        scene.cursor.location = (0.0, 0.0, 0.0)
        bpy.context.view_layer.update()

    def describe(self):
        return "the Implicit Modeling add-on (armature, morph group, twist warp)"

    def finish(self):
        """Hand the saved file to the user with live updating on (the demo meshed frames itself)."""
        for model in self.models:
            model.implicit.model.update_mode = "LIVE"

    def can_render_animation(self):
        """The add-on re-meshes on frame change (its frame_change_post handler is registered)."""
        return any(getattr(h, "__module__", "").endswith("operators.runtime.frames")
                   for h in bpy.app.handlers.frame_change_post)

    def stats(self):
        out = []
        for model in self.models:
            ms = model.implicit.model
            if ms.last_error:
                raise RuntimeError(f"demo: model {model.name!r} failed to mesh: {ms.last_error}")
            out.append(f"{model.name} {len(model.data.polygons)} faces ({ms.last_seconds:.2f} s)")
        return ", ".join(out)

    def update(self, scene, frame):
        depsgraph = bpy.context.evaluated_depsgraph_get()
        out = []
        for model in self.models:
            self.live.update_model(model, depsgraph, render=True, force=True)
            ms = model.implicit.model
            if ms.last_error:
                raise RuntimeError(f"demo: model {model.name!r} failed to mesh at frame {frame}: "
                                   f"{ms.last_error}")
            out.append(f"{model.name} {ms.last_faces} faces ({ms.last_seconds:.2f} s)")
        return ", ".join(out)


def build_parts(scene, args, extension=None):
    """Create the three parts; return a driver with ``update(scene, frame)``.

    With the add-on registered (``extension`` = its package module) the parts
    are real Implicit Models; otherwise a dense-grid fallback meshes the same
    skeletons (``--fallback`` forces it).
    """
    if extension is not None and not getattr(args, "fallback", False) \
            and "add_model" in dir(bpy.ops.implicit):
        import importlib

        live = importlib.import_module(f"{extension.__name__}.operators.runtime.update")
        return AddonDriver(scene, args, live)
    return FallbackDriver(scene, args)
