"""Generate every image under docs/images/ from the project's own code and renders.

- ``docs/images/kernels/<name>.png``: profile plot of each kernel in
  :data:`implicit_addon.field.kernels.KERNELS` (value and derivative), drawn from
  the kernel's own ``value`` / ``derivative`` (Pillow only, no matplotlib);
- ``docs/images/features/<name>.png``: a Workbench render of a small model
  for each source / blend / warp type the engine has (built from a scene
  dict with :func:`implicit_addon.scene.scene_from_dict`, meshed by the
  engine's polygonizer when present), one per entry of :data:`FEATURES`;
  features whose node types do not exist yet are listed and skipped;
- ``docs/images/rest_position_checker.png``: a checker texture on a moving,
  merging blob (Cycles, three frames) in ``rest_position``, in the
  ``UVMap`` and in Object coordinates (:func:`render_sticky_texture`);
- ``docs/images/demo.png`` and ``docs/images/demo.gif``: a still and a
  downscaled animation from the demo's frames in ``out/frames`` (run
  ``./scripts/demo.sh`` first, or pass ``--demo-frames``).

Usage::

    .venv/bin/python scripts/make_docs_images.py [--only kernels,features,sticky,demo]
"""

import argparse
import glob
import math
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _p in (ROOT, os.path.join(ROOT, "scripts")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

from PIL import Image, ImageDraw, ImageFont  # noqa: E402

from implicit_addon.field.kernels import KERNELS  # noqa: E402

IMAGES = os.path.join(ROOT, "docs", "images")


# ----------------------------------------------------------------------------
# Kernel profile plots
def _font(size):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        return ImageFont.load_default()


def kernel_instance(name):
    """The kernel with its default parameters, calibrated like a model with T = 0.5."""
    return KERNELS[name]().bind(0.5)


def plot_kernel(name, path, size=(520, 300)):
    """Plot k(s)/k(0) and k'(s)/k(0) for s in [0, min(support, 3)]."""
    k = kernel_instance(name)
    s_max = min(float(k.support), 3.0)
    s = np.linspace(0.0, s_max, 600)
    peak = k.peak
    v = k.value(s) / peak
    dv = k.derivative(s) / peak
    lo, hi = min(-0.1, float(dv.min()) - 0.1), 1.1

    w, h = size
    ml, mr, mt, mb = 52, 16, 30, 40
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    f_small, f_title = _font(12), _font(15)

    def px(x, y):
        return (ml + (w - ml - mr) * x / s_max, mt + (h - mt - mb) * (hi - y) / (hi - lo))

    # grid and axes
    for gy in np.arange(math.ceil(lo * 2) / 2, hi, 0.5):
        y = px(0, gy)[1]
        d.line([(ml, y), (w - mr, y)], fill=(225, 225, 225))
        d.text((ml - 8, y), f"{gy:g}", fill=(90, 90, 90), font=f_small, anchor="rm")
    step = 0.5 if s_max <= 3 else 1.0
    for gx in np.arange(0.0, s_max + 1e-9, step):
        x = px(gx, 0)[0]
        d.line([(x, mt), (x, h - mb)], fill=(235, 235, 235))
        d.text((x, h - mb + 6), f"{gx:g}", fill=(90, 90, 90), font=f_small, anchor="mt")
    d.line([px(0, 0), px(s_max, 0)], fill=(120, 120, 120))
    d.line([(ml, mt), (ml, h - mb)], fill=(120, 120, 120))
    # iso line of a lone unit-weight primitive in a T = 0.5 model
    y_iso = px(0, 0.5 / peak)[1]
    for x0 in range(ml, w - mr, 8):
        d.line([(x0, y_iso), (x0 + 4, y_iso)], fill=(200, 120, 120))
    # curves
    d.line([px(a, b) for a, b in zip(s, dv, strict=True)], fill=(230, 140, 30), width=2)
    d.line([px(a, b) for a, b in zip(s, v, strict=True)], fill=(30, 90, 200), width=3)
    d.text((ml, 8), f"{name}: k(s)/k(0) (blue), k'(s)/k(0) (orange)", fill=(20, 20, 20), font=f_title)
    d.text((w - mr, h - 14), "s = r / R", fill=(60, 60, 60), font=f_small, anchor="rm")
    d.text((w - mr, y_iso - 4), "T/k(0), T = 0.5", fill=(200, 90, 90), font=f_small, anchor="rb")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    img.save(path, optimize=True)
    return path


def make_kernel_plots():
    return [plot_kernel(name, os.path.join(IMAGES, "kernels", f"{name}.png")) for name in KERNELS]


# ----------------------------------------------------------------------------
# Feature renders
def _ball(center, radius, **kw):
    return {"type": "ball", "center": list(center), "radius": radius, **kw}


def _three_balls():
    return [_ball((-0.55, 0, 0), 1.0), _ball((0.55, 0, 0), 1.0), _ball((0, 0, 0.8), 0.8)]


def _csg_pair():
    """A rounded cube and a sphere overlapping it (signed-distance leaves)."""
    return [{"type": "superellipsoid", "radii": [0.8, 0.8, 0.8], "e1": 0.3, "e2": 0.3},
            {"type": "sphere", "center": [0.45, -0.45, 0.45], "radius": 0.75}]


def _bar(axis="z", length=1.2, thick=0.22, radius=0.5):
    half = [thick, thick, thick]
    half["xyz".index(axis)] = length
    return {"type": "box", "half_size": half, "radius": radius}


def _ffd_points(n=5, half=1.4):
    """An n^3 lattice over [-half, half]^3; only interior points move (no tearing at the border):
    the top middle is pulled up, the lower interior ring pinched in."""
    c = np.linspace(-half, half, n)
    pts = np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1)
    mid = n // 2
    pts[1:-1, 1:-1, n - 2, 2] += 0.35
    pts[mid, mid, n - 2, 2] += 0.25
    pts[1:-1, 1:-1, 1, :2] *= 0.2
    return pts.tolist()


_TRI = [[-1.0, -0.6, 0.0], [1.0, -0.6, 0.0], [0.0, 1.0, 0.2]]
_ZIGZAG = [[-1.2, 0, -0.3], [-0.4, 0, 0.4], [0.4, 0, -0.4], [1.2, 0, 0.3]]

#: name -> (title, node types needed, scene dict). Rendered in this order.
FEATURES = {
    # -- point sources
    "ball": ("Ball (point) source", {"ball"}, {"root": _ball((0, 0, 0), 1.0)}),
    "ellipsoid": ("Ellipsoid: a ball with per-axis scale and rotation", {"ellipsoid"}, {
        "root": {"type": "ellipsoid", "center": [0, 0, 0], "radius": 1.0, "scale": [1.6, 0.8, 0.6],
                 "rotation": [0.924, 0.0, 0.383, 0.0]}}),
    "balls": ("Many balls in one node (a point cloud)", {"balls"}, {
        "root": {"type": "balls",
                 "centers": [[math.cos(a) * 0.9, math.sin(a) * 0.9, 0.25 * math.sin(3 * a)]
                             for a in np.linspace(0, 2 * math.pi, 9, endpoint=False)],
                 "radii": 0.55}}),
    "negative": ("Negative weight subtracts", {"ball", "sum"}, {
        "root": {"type": "sum", "children": [_ball((0, 0, 0), 1.2), _ball((0.62, 0.34, 0.1), 1.0,
                                                                         weight=-0.7)]}}),
    # -- skeletal sources
    "segment": ("Segment with a radius varying along it", {"segment"}, {
        "root": {"type": "segment", "start": [-1.2, 0, 0], "end": [1.2, 0, 0], "radii": [0.9, 0.35]}}),
    "polyline_distance": ("Polyline, distance surface", {"polyline"}, {
        "root": {"type": "polyline", "points": _ZIGZAG, "radius": 0.6, "kernel": "wyvill"}}),
    "polyline_convolution": ("Polyline, convolution surface (no bulges at joints)", {"polyline"}, {
        "root": {"type": "polyline", "points": _ZIGZAG, "radius": 0.6, "kernel": "wyvill",
                 "surface": "convolution"}}),
    "convolution_gaussian": ("Gaussian convolution: a polyline and a triangle fan", {
        "polyline", "triangle_mesh", "sum"}, {
        "root": {"type": "sum", "children": [
            {"type": "polyline", "points": [[x, y - 0.9, z] for x, y, z in _ZIGZAG], "radius": 0.3,
             "kernel": "gaussian", "kernel_params": {"blobbiness": 1.5}, "surface": "convolution"},
            {"type": "triangle_mesh", "vertices": [[0, 0.8, 0.5], [1, 0.5, -0.2], [0, 1.6, -0.2],
                                                   [-1, 0.5, -0.2]],
             "faces": [[0, 1, 2], [0, 2, 3], [0, 3, 1]], "radius": 0.22, "kernel": "gaussian",
             "kernel_params": {"blobbiness": 1.5}, "surface": "convolution"}]}}),
    "curve": ("Curve skeleton with per-point radii", {"curve"}, {
        "root": {"type": "curve",
                 "points": [[1.1 * math.cos(a), 1.1 * math.sin(a), 0.35 * a - 1.0]
                            for a in np.linspace(0, 2 * math.pi, 40)],
                 "radii": list(np.linspace(0.55, 0.2, 40))}}),
    "ring": ("Ring (closed circle skeleton)", {"ring"}, {
        "root": {"type": "ring", "ring_radius": 1.0, "radius": 0.6}}),
    "triangle": ("Triangle skeleton", {"triangle"}, {
        "root": {"type": "triangle", "vertices": _TRI, "radius": 0.45}}),
    "triangle_mesh": ("Triangle-mesh skeleton with per-vertex radii", {"triangle_mesh"}, {
        "root": {"type": "triangle_mesh",
                 "vertices": [[0, 0, 1.1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]],
                 "faces": [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]],
                 "radii": [0.3, 0.6, 0.45, 0.6, 0.45]}}),
    "rectangle": ("Rectangle (Blender's plane element)", {"rectangle"}, {
        "root": {"type": "rectangle", "half_size": [1.0, 0.6], "radius": 0.6}}),
    "box": ("Box (Blender's cube element)", {"box"}, {
        "root": {"type": "box", "half_size": [0.8, 0.5, 0.35], "radius": 0.6}}),
    # -- algebraic sources
    "sphere": ("Algebraic sphere (exact distance)", {"sphere"}, {
        "root": {"type": "sphere", "radius": 1.0}}),
    "torus": ("Algebraic torus", {"torus"}, {
        "root": {"type": "torus", "major_radius": 1.0, "minor_radius": 0.35}}),
    "superellipsoid": ("Superellipsoid (Barr), e1 = 0.4, e2 = 1.6", {"superellipsoid"}, {
        "root": {"type": "superellipsoid", "radii": [1.0, 1.0, 0.8], "e1": 0.4, "e2": 1.6}}),
    "quadric": ("Quadric (a hyperboloid of one sheet) cut by a sphere", {"quadric", "intersection",
                                                                          "sphere"}, {
        "root": {"type": "intersection", "children": [
            {"type": "quadric", "coefficients": [1, 1, -0.6, 0, 0, 0, 0, 0, 0, -0.25]},
            {"type": "sphere", "radius": 1.2}]}}),
    "halfspace": ("Half-space cutting a sphere", {"halfspace", "intersection", "sphere"}, {
        "root": {"type": "intersection", "children": [
            {"type": "sphere", "radius": 1.0},
            {"type": "halfspace", "normal": [0.3, -0.4, 1], "offset": 0.3}]}}),
    # -- blends
    "blend_sum": ("Sum blend (classic soft blend)", {"ball", "sum"},
                  {"root": {"type": "sum", "children": _three_balls()}}),
    "blend_max": ("Max blend (union of skeletons, no bulge)", {"ball", "max"},
                  {"root": {"type": "max", "children": _three_balls()}}),
    "blend_ricci": ("Ricci p-norm blend, p = 4", {"ball", "ricci"},
                    {"root": {"type": "ricci", "exponent": 4, "children": _three_balls()}}),
    "blend_super_elliptic": ("Super-elliptic blend, thumbweight 2", {"ball", "super_elliptic"},
                             {"root": {"type": "super_elliptic", "radius": 0.4,
                                       "children": _three_balls()}}),
    "blend_branch": ("Branch: max(parent, sum of children), no bulge at the fork", {"branch", "segment"}, {
        "root": {"type": "branch", "children": [
            {"type": "segment", "start": [-1.4, 0, 0], "end": [0, 0, 0], "radius": 0.7, "weight": 2.0,
             "kernel": "wyvill"},
            {"type": "segment", "start": [0, 0, 0], "end": [1.2, 0.8, 0.3], "radius": 0.7,
             "kernel": "wyvill"},
            {"type": "segment", "start": [0, 0, 0], "end": [1.2, -0.8, -0.3], "radius": 0.7,
             "kernel": "wyvill"}]}}),
    # -- CSG
    "csg_union": ("Hard union", {"union"}, {"root": {"type": "union", "children": _csg_pair()}}),
    "csg_intersection": ("Hard intersection", {"intersection"},
                         {"root": {"type": "intersection", "children": _csg_pair()}}),
    "csg_difference": ("Hard difference", {"difference"},
                       {"root": {"type": "difference", "children": _csg_pair()}}),
    "csg_smooth_union": ("Smooth union, radius 0.3", {"smooth_union"},
                         {"root": {"type": "smooth_union", "radius": 0.3, "children": _csg_pair()}}),
    "csg_smooth_intersection": ("Smooth intersection, radius 0.3", {"smooth_intersection"},
                                {"root": {"type": "smooth_intersection", "radius": 0.3,
                                          "children": _csg_pair()}}),
    "csg_smooth_difference": ("Smooth difference, radius 0.3", {"smooth_difference"},
                              {"root": {"type": "smooth_difference", "radius": 0.3,
                                        "children": _csg_pair()}}),
    "csg_polynomial_blend": ("Polynomial blend, n = 2, a = 1, b = 2, radius 0.3", {"polynomial_blend"}, {
        "root": {"type": "polynomial_blend", "radius": 0.3, "n": 2, "a": 1.0, "b": 2.0,
                 "children": _csg_pair()}}),
    "csg_pnorm_blend": ("p-norm blend, p = 2 (round fillet), radius 0.3", {"pnorm_blend"}, {
        "root": {"type": "pnorm_blend", "radius": 0.3, "exponent": 2.0, "children": _csg_pair()}}),
    "csg_r_union": ("R-function union", {"r_union"},
                    {"root": {"type": "r_union", "children": _csg_pair()}}),
    "csg_r_intersection": ("R-function intersection", {"r_intersection"},
                           {"root": {"type": "r_intersection", "children": _csg_pair()}}),
    "csg_r_difference": ("R-function difference", {"r_difference"},
                         {"root": {"type": "r_difference", "children": _csg_pair()}}),
    "offset": ("Offset +0.2 of the three-ball sum (compare the sum blend)", {"offset", "sum", "ball"}, {
        "root": {"type": "offset", "distance": 0.2, "children": [
            {"type": "sum", "children": _three_balls()}]}}),
    "shell": ("Shell of thickness 0.12 around a sphere, cut open by a half-space", {
        "shell", "smooth_intersection", "halfspace", "sphere"}, {
        "root": {"type": "smooth_intersection", "radius": 0.06, "children": [
            {"type": "shell", "thickness": 0.12, "children": [{"type": "sphere", "radius": 1.0}]},
            {"type": "halfspace", "normal": [0.35, -0.6, 1.0], "offset": 0.25}]}}),
    # -- morph
    "morph_linear": ("Morph, linear, factor 0.35 (ball to ring)", {"morph", "ball", "ring"}, {
        "root": {"type": "morph", "factor": 0.35, "mode": "linear", "children": [
            _ball((0, 0, 0), 2.0), {"type": "ring", "ring_radius": 1.0, "radius": 0.6}]}}),
    "morph_cosine": ("Morph, cosine, factor 0.35", {"morph", "ball", "ring"}, {
        "root": {"type": "morph", "factor": 0.35, "mode": "cosine", "children": [
            _ball((0, 0, 0), 2.0), {"type": "ring", "ring_radius": 1.0, "radius": 0.6}]}}),
    # -- warps
    "warp_twist": ("Twist, 1.2 rad per unit about z", {"twist", "box"}, {
        "root": {"type": "twist", "amount": 1.2, "axis": "z", "children": [_bar("z")]}}),
    "warp_taper": ("Taper, -0.35 per unit along z", {"taper", "box"}, {
        "root": {"type": "taper", "amount": -0.35, "axis": "z", "children": [_bar("z", thick=0.45)]}}),
    "warp_bend": ("Bend, curvature 0.7, a bar along x toward z", {"bend", "box"}, {
        "root": {"type": "bend", "amount": 0.7, "axis": "x", "toward": "z", "children": [_bar("x")]}}),
    "warp_ffd": ("Free-form deformation, 5x5x5 lattice", {"ffd", "ball"}, {
        "root": {"type": "ffd", "lo": [-1.4, -1.4, -1.4], "hi": [1.4, 1.4, 1.4], "points": _ffd_points(),
                 "children": [_ball((0, 0, 0), 2.0)]}}),
}


#: Sources as the add-on's Shift+A menu makes them (bpy.ops.implicit.add_source kinds):
#: name -> (kind, title). Rendered through the add-on: Blender objects -> model -> mesh.
ADDON_FEATURES = {
    "blender_point": ("POINT", "Point: an empty"),
    "blender_ellipsoid": ("ELLIPSOID", "Ellipsoid: an empty scaled 1 x 0.6 x 0.4"),
    "blender_curve": ("CURVE", "Curve: a Bézier curve, control-point radius = thickness"),
    "blender_ring": ("RING", "Ring: a closed Bézier circle"),
    "blender_mesh_vertices": ("MESH_VERTICES", "Mesh Vertices: one blob per vertex"),
    "blender_mesh_edges": ("MESH_EDGES", "Mesh Edges: one segment per edge"),
    "blender_mesh_faces": ("MESH_FACES", "Mesh Faces: one triangle per face"),
    "blender_armature": ("ARMATURE", "Armature: bones with head and tail radii"),
}

#: Coarser voxels where the engine is slow (the FFD inverts the lattice by Newton iteration).
VOXEL_OVERRIDES = {"warp_ffd": 0.055}


def available_node_types():
    from implicit_addon.scene.registry import register_node_types

    return set(register_node_types())


def mesh_scene(sc, voxel):
    """Mesh a loaded scene with the engine's polygonizer (dense fallback if absent)."""
    try:
        from implicit_addon.meshing.polygonize import polygonize
    except ImportError:
        polygonize = None
    if polygonize is not None:
        mesh = polygonize(sc.model, voxel_size=voxel, bounds=sc.bounds)
        return np.asarray(mesh.vertices), np.asarray(mesh.faces), "polygonize"
    import demo_scene

    box = sc.model.bounds()
    lo, hi = np.asarray(box.lo) - 2 * voxel, np.asarray(box.hi) + 2 * voxel
    old = demo_scene.THRESHOLD
    demo_scene.THRESHOLD = sc.model.threshold
    try:
        v, f = demo_scene.mesh_field(sc.model.values, lo, hi, voxel)
    finally:
        demo_scene.THRESHOLD = old
    return v, f, "dense fallback"


def _setup_feature_scene(size):
    import bpy
    from mathutils import Vector

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "SINGLE"
    shading.single_color = (0.85, 0.55, 0.35)
    shading.show_cavity = True
    shading.show_shadows = False
    world = bpy.data.worlds.new("World")
    world.color = (0.93, 0.94, 0.96)
    scene.world = world
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    me = bpy.data.meshes.new("Model")
    obj = bpy.data.objects.new("Model", me)
    scene.collection.objects.link(obj)
    return scene, cam, obj, Vector


def render_features(size=(360, 240), voxel=0.03, only=None):
    """Render each available feature (or those in ``only``); return (written paths, missing names)."""
    import bpy
    import demo_scene

    from implicit_addon.scene.readers import scene_from_dict

    have = available_node_types()
    written, missing = [], []
    for name, (_title, needs, d) in FEATURES.items():
        if only and name not in only:
            continue
        if not needs <= have:
            missing.append(f"{name} (needs node types {sorted(needs - have)})")
            continue
        scene, cam, obj, Vector = _setup_feature_scene(size)
        sc = scene_from_dict({"format": "implicit-modeling-scene", "version": 1, "threshold": 0.5, **d})
        verts, faces, how = mesh_scene(sc, VOXEL_OVERRIDES.get(name, voxel))
        demo_scene.write_mesh(obj.data, verts, faces)
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        center = Vector(((lo + hi) / 2).tolist())
        radius = float(np.linalg.norm(hi - lo)) / 2
        direction = Vector((0.55, -1.0, 0.45)).normalized()
        cam.data.lens = 50
        cam.location = center + direction * (radius * 3.3)
        cam.rotation_euler = (center - cam.location).to_track_quat("-Z", "Y").to_euler()
        path = os.path.join(IMAGES, "features", f"{name}.png")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        _optimize_png(path)
        print(f"features: {name}: {len(faces)} triangles ({how}) -> {os.path.relpath(path, ROOT)}")
        written.append(path)
    return written, missing


def render_addon_sources(size=(360, 240), voxel=0.03, only=None):
    """Render each Shift+A source kind through the add-on; return the written paths."""
    import bpy
    import demo

    ext = None
    written = []
    for name, (kind, _title) in ADDON_FEATURES.items():
        if only and name not in only:
            continue
        scene, cam, obj, Vector = _setup_feature_scene(size)
        if ext is None:
            ext = demo.load_extension()
            live = __import__(f"{ext.__name__}.operators.runtime.update", fromlist=["update_model"])
        bpy.data.objects.remove(obj)
        bpy.ops.implicit.add_model(with_source=False)
        model = bpy.context.view_layer.objects.active
        model.implicit.model.voxel_size = voxel
        bpy.ops.implicit.add_source(kind=kind)
        bpy.context.view_layer.update()
        live.update_model(model, bpy.context.evaluated_depsgraph_get(), force=True)
        if model.implicit.model.last_error:
            raise SystemExit(f"make_docs_images: {name}: {model.implicit.model.last_error}")
        verts = np.array([model.matrix_world @ v.co for v in model.data.vertices])
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        center = Vector(((lo + hi) / 2).tolist())
        radius = float(np.linalg.norm(hi - lo)) / 2
        cam.data.lens = 50
        # frame the height too (the camera is wider than tall)
        fit = max(radius, 1.5 * float(hi[2] - lo[2]) / 2)
        cam.location = center + Vector((0.55, -1.0, 0.45)).normalized() * (fit * 3.3)
        cam.rotation_euler = (center - cam.location).to_track_quat("-Z", "Y").to_euler()
        path = os.path.join(IMAGES, "features", f"{name}.png")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        _optimize_png(path)
        print(f"features: {name}: {len(model.data.polygons)} faces (add-on) -> {os.path.relpath(path, ROOT)}")
        written.append(path)
    return written


def _optimize_png(path, colors=128):
    """Palette PNG: renders of smooth shapes lose nothing visible at 128 colors, half the bytes."""
    img = Image.open(path).convert("RGB")
    img.quantize(colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
        path, optimize=True)


# ----------------------------------------------------------------------------
# Coordinates that stick: a checker that follows a moving, merging blob
STICKY_FRAMES = (1, 6, 12)
STICKY_ROWS = (
    ("rest_position", "Attribute node: rest_position"),
    ("uv", "UV map: UVMap"),
    ("object", "Texture Coordinate: Object (swims)"),
)


def _checker_material(bpy, name, coordinates):
    """A checker whose vector is ``rest_position``, the UV map, or the object coordinates."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    checker = nt.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Color1"].default_value = (0.95, 0.75, 0.2, 1.0)
    checker.inputs["Color2"].default_value = (0.12, 0.22, 0.6, 1.0)
    if coordinates == "rest_position":
        src = nt.nodes.new("ShaderNodeAttribute")
        src.attribute_type, src.attribute_name = "GEOMETRY", "rest_position"
        out, scale = src.outputs["Vector"], 3.0
    elif coordinates == "uv":
        src = nt.nodes.new("ShaderNodeTexCoord")
        out, scale = src.outputs["UV"], 8.0
    else:
        src = nt.nodes.new("ShaderNodeTexCoord")
        out, scale = src.outputs["Object"], 3.0
    checker.inputs["Scale"].default_value = scale
    nt.links.new(out, checker.inputs["Vector"])
    nt.links.new(checker.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.6
    return mat


def render_sticky_texture(size=(260, 190), samples=16, voxel=0.03):
    """Cycles renders of one animated model under three checker set-ups, frames side by side.

    A still ball and a second one that flows into it while turning a quarter
    turn and growing; rows: the checker in ``rest_position`` (Attribute
    node), in the ``UVMap``, and in Object coordinates (which swim).
    """
    import bpy
    import demo

    if "implicit_modeling" not in sys.modules:
        demo.load_extension()
    live = __import__("implicit_modeling.operators.runtime.update", fromlist=["update_model"])
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.9, 0.92, 0.95, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    scene.world = world
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 4.0
    sun.rotation_euler = (0.9, -0.35, -0.3)
    scene.collection.objects.link(sun)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 4.6
    cam.location = (0.75, -6.0, 1.55)
    cam.rotation_euler = (math.radians(76), 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam

    model = bpy.data.objects.new("Blob", bpy.data.meshes.new("Blob"))
    scene.collection.objects.link(model)
    model.implicit.role = "MODEL"
    model.implicit.model.voxel_size = model.implicit.model.render_voxel_size = voxel

    def source(name, location, radius):
        obj = bpy.data.objects.new(name, None)
        scene.collection.objects.link(obj)
        obj.parent = model
        obj.location = location
        obj.implicit.role = "SOURCE"
        obj.implicit.source.kernel, obj.implicit.source.radius = "WYVILL", radius
        return obj

    source("Still", (-0.35, 0.0, 0.0), 1.4)
    mover = source("Mover", (2.3, 0.0, 0.25), 1.0)
    for f, x, z, turn, r in ((1, 2.3, 0.25, 0.0, 1.0), (12, 1.25, 0.0, math.pi / 2, 1.2)):
        mover.location = (x, 0.0, z)
        mover.rotation_euler = (0.0, turn / 2, turn)
        mover.implicit.source.radius = r
        mover.keyframe_insert("location", frame=f)
        mover.keyframe_insert("rotation_euler", frame=f)
        mover.keyframe_insert("implicit.source.radius", frame=f)

    tiles = {}
    tmp = os.path.join(IMAGES, ".sticky_tile.png")
    for key, _label in STICKY_ROWS:
        model.data.materials.clear()
        model.data.materials.append(_checker_material(bpy, key, key))
        for f in STICKY_FRAMES:
            scene.frame_set(f)
            live.update_model(model, bpy.context.evaluated_depsgraph_get(), force=True)
            if model.implicit.model.last_error:
                raise SystemExit(f"make_docs_images: sticky: {model.implicit.model.last_error}")
            scene.render.filepath = tmp
            bpy.ops.render.render(write_still=True)
            tiles[key, f] = Image.open(tmp).convert("RGB")
    os.remove(tmp)

    w, h = size
    left, top = 150, 22
    sheet = Image.new("RGB", (left + w * len(STICKY_FRAMES), top + h * len(STICKY_ROWS)), "white")
    d = ImageDraw.Draw(sheet)
    font = _font(12)
    for j, f in enumerate(STICKY_FRAMES):
        d.text((left + j * w + w // 2, top // 2), f"frame {f}", fill=(40, 40, 40), font=font, anchor="mm")
    for i, (key, label) in enumerate(STICKY_ROWS):
        y = top + i * h
        d.multiline_text((8, y + h // 2), label.replace(": ", ":\n"), fill=(40, 40, 40), font=font,
                         anchor="lm")
        for j, f in enumerate(STICKY_FRAMES):
            sheet.paste(tiles[key, f], (left + j * w, y))
    path = os.path.join(IMAGES, "rest_position_checker.png")
    sheet.save(path)
    _optimize_png(path, colors=160)
    return [path]


# ----------------------------------------------------------------------------
# Demo still + GIF
def make_demo_images(frames_dir, gif_width=360, gif_frames=12):
    frames = sorted(glob.glob(os.path.join(frames_dir, "frame_*.png")))
    if not frames:
        raise SystemExit(f"make_docs_images: no frames in {frames_dir}; run ./scripts/demo.sh first")
    still = Image.open(frames[len(frames) // 2]).convert("RGB")
    still_path = os.path.join(IMAGES, "demo.png")
    os.makedirs(IMAGES, exist_ok=True)
    still.save(still_path, optimize=True)
    step = max(1, len(frames) // gif_frames)
    picked = frames[::step]
    imgs = []
    for p in picked:
        im = Image.open(p).convert("RGB")
        h = round(im.height * gif_width / im.width)
        imgs.append(im.resize((gif_width, h), Image.Resampling.LANCZOS))
    pal = [im.quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE) for im in imgs]
    gif_path = os.path.join(IMAGES, "demo.gif")
    fps = max(1.0, 12.0 * len(picked) / len(frames))
    pal[0].save(gif_path, save_all=True, append_images=pal[1:], duration=int(1000 / fps), loop=0,
                optimize=True, disposal=1)
    return [still_path, gif_path]


def main(argv=None):
    p = argparse.ArgumentParser(description="Regenerate docs/images from the project's own renders.")
    p.add_argument("--only", default="kernels,features,sticky,demo",
                   help="comma-separated subset of: kernels, features, sticky, demo")
    p.add_argument("--demo-frames", default=os.path.join(ROOT, "out", "frames"))
    p.add_argument("--features", default="", help="comma-separated feature names (default: all)")
    args = p.parse_args(argv)
    parts = {x.strip() for x in args.only.split(",") if x.strip()}
    unknown = parts - {"kernels", "features", "sticky", "demo"}
    if unknown:
        p.error(f"--only: unknown part(s) {sorted(unknown)}")
    if "kernels" in parts:
        for path in make_kernel_plots():
            print(f"kernels: {os.path.relpath(path, ROOT)}")
    if "features" in parts:
        only = {x.strip() for x in args.features.split(",") if x.strip()}
        unknown = only - set(FEATURES) - set(ADDON_FEATURES)
        if unknown:
            known = ", ".join([*FEATURES, *ADDON_FEATURES])
            p.error(f"--features: unknown {sorted(unknown)}; known: {known}")
        _, missing = render_features(only=only or None)
        render_addon_sources(only=only or None)
        for m in missing:
            print(f"features: not rendered yet: {m}")
    if "sticky" in parts:
        for path in render_sticky_texture():
            print(f"sticky: {os.path.relpath(path, ROOT)} ({os.path.getsize(path) // 1024} KiB)")
    if "demo" in parts:
        for path in make_demo_images(args.demo_frames):
            print(f"demo: {os.path.relpath(path, ROOT)} ({os.path.getsize(path) // 1024} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
