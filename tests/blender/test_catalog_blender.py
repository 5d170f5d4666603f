"""The catalogue of issue 11 in Blender: B-spline and sixth-order kernels, convolution with the new
kernels, and the Branch, Polynomial Blend and p-Norm Blend group types, against closed forms
(sphere and tube radii), the skeleton distance (no bulge) and the engine's own nodes built
directly (the Blender mapping), plus the panel's convolution warning and scene import."""

import json
import math

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, new_model, update, verts

VOXEL = 0.04


def scene_dict(model):
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    return sfb.scene_dict_for(model, bpy.context.evaluated_depsgraph_get())


@pytest.mark.parametrize("kernel", ["BSPLINE", "SIXTH_ORDER"])
def test_new_kernels_give_their_analytic_sphere(scene, kernel):
    from implicit_modeling.implicit_addon.field.kernels import make_kernel

    model = new_model(voxel=VOXEL, threshold=0.3)
    add_empty(model, "Ball", radius=1.0, kernel=kernel, weight=1.5)
    update(model)
    assert model.implicit.model.last_error == ""
    expected = make_kernel(kernel.lower()).inverse(0.3 / 1.5)
    r = np.linalg.norm(verts(model), axis=1)
    assert np.abs(r - expected).max() < 0.1 * VOXEL


def _bar(model, kernel, radius=0.3, weight=1.5):
    me = bpy.data.meshes.new("Bar")
    me.from_pydata([(-3, 0, 0), (0, 0, 0), (3, 0, 0)], [(0, 1), (1, 2)], [])
    bar = bpy.data.objects.new("Bar", me)
    bpy.context.scene.collection.objects.link(bar)
    bar.parent, bar.implicit.role = model, "SOURCE"
    src = bar.implicit.source
    src.mesh_elements, src.kernel, src.surface = "EDGES", kernel, "CONVOLUTION"
    src.radius, src.weight = radius, weight
    return bar


def test_gaussian_convolution_tube_has_the_erf_radius(scene):
    """Long Gaussian segment: F(sigma) = w e^(-b s^2) erf(sqrt(b (S^2 - s^2))) / erf(sqrt(b) S), s = d / R."""
    model = new_model(voxel=0.02)
    bar = _bar(model, "GAUSSIAN")
    beta = bar.implicit.source.blobbiness
    update(model)
    assert model.implicit.model.last_error == ""
    S = math.sqrt(math.log(1e4) / beta)

    def f(s):
        return 1.5 * math.exp(-beta * s * s) * math.erf(math.sqrt(beta * (S * S - s * s))) / math.erf(
            math.sqrt(beta) * S)

    lo, hi = 0.0, S
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0.5 else (lo, mid)
    v = verts(model)
    mid = v[np.abs(v[:, 0]) < 1.5]
    rho = np.hypot(mid[:, 1], mid[:, 2])
    assert len(mid) > 200 and np.abs(rho - 0.3 * lo).max() < 0.1 * 0.02


@pytest.mark.parametrize("kernel", ["BSPLINE", "SIXTH_ORDER", "CUBIC", "NISHIMURA"])
def test_new_convolution_kernels_mesh_in_blender(scene, kernel):
    model = new_model(voxel=VOXEL)
    _bar(model, kernel, radius=0.6)
    update(model)
    assert model.implicit.model.last_error == "" and len(model.data.vertices) > 100


class _Recorder:
    """A layout stand-in that records labels and checks the props it is asked to draw."""

    def __init__(self):
        self.labels = []
        self.props = []

    def __getattr__(self, name):
        if name in {"row", "column", "box", "split"}:
            return lambda *a, **k: self
        raise AttributeError(name)

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def prop(self, data, prop, **kw):
        assert prop in data.bl_rna.properties, prop
        self.props.append(prop)

    def prop_search(self, *a, **kw):
        pass

    def label(self, text="", **kw):
        self.labels.append(text)


def test_panel_warns_when_a_kernel_has_no_convolution(scene):
    from implicit_modeling.operators.ui import panels as ui

    model = new_model(voxel=VOXEL)
    bar = _bar(model, "INVERSE_POWER")
    rec = _Recorder()
    ui.draw_object_settings(rec, bar)
    assert any("No closed-form convolution" in t for t in rec.labels)
    from implicit_modeling.operators.runtime.update import update_model

    update_model(model, force=True)
    assert model.implicit.model.last_error.startswith(
        "Bar: root.children[0].kernel: convolution surfaces need a kernel with a closed-form integral")
    for kernel in ("GAUSSIAN", "BSPLINE", "CAUCHY"):
        bar.implicit.source.kernel = kernel
        rec = _Recorder()
        ui.draw_object_settings(rec, bar)
        assert not any("convolution" in t for t in rec.labels)


def _capsule(parent, name, start, end, weight):
    """A capsule empty (extent along local X) from start to end."""
    a, b = np.array(start, float), np.array(end, float)
    obj = add_empty(parent, name, location=tuple((a + b) / 2), radius=1.0, kernel="WYVILL", weight=weight)
    d = b - a
    obj.rotation_euler = (0.0, 0.0, math.atan2(d[1], d[0]))
    obj.implicit.source.extent = (float(np.linalg.norm(d)) / 2, 0.0, 0.0)
    return obj


def _fork(blend):
    model = new_model(voxel=VOXEL)
    g = add_empty(model, "Fork", role="GROUP")
    g.implicit.group.blend = blend
    tips = [(2 * math.cos(a), 2 * math.sin(a), 0.0) for a in (math.radians(35), math.radians(-35))]
    _capsule(g, "A parent", (-2, 0, 0), (0, 0, 0), 2.0)
    _capsule(g, "B child", (0, 0, 0), tips[0], 1.0)
    _capsule(g, "C child", (0, 0, 0), tips[1], 1.0)
    update(model)
    assert model.implicit.model.last_error == ""
    segs = [((-2, 0, 0), (0, 0, 0)), ((0, 0, 0), tips[0]), ((0, 0, 0), tips[1])]
    return model, segs


def _skeleton_distance(p, segs):
    out = np.full(len(p), np.inf)
    for a, b in segs:
        a, b = np.array(a), np.array(b)
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        out = np.minimum(out, np.linalg.norm(p - a - t[:, None] * (b - a), axis=1))
    return out


def test_branch_group_joins_limbs_without_a_bulge(scene):
    from implicit_modeling.implicit_addon.field.kernels import WyvillKernel

    model, segs = _fork("BRANCH")
    d = scene_dict(model)["root"]
    fork = d if d["type"] == "branch" else d["children"][0]
    assert fork["type"] == "branch" and fork["children"][0]["name"] == "A parent"
    r_parent = WyvillKernel().inverse(0.5 / 2.0)  # parent weight 2: 2 k(s) = T
    near = verts(model)
    near = near[np.linalg.norm(near, axis=1) < 1.2]  # around the fork
    assert len(near) > 200
    assert _skeleton_distance(near, segs).max() < r_parent + 0.5 * VOXEL
    summed, _ = _fork("SUM")
    near = verts(summed)
    near = near[np.linalg.norm(near, axis=1) < 1.2]
    assert _skeleton_distance(near, segs).max() > 1.15 * r_parent  # a plain sum bulges


@pytest.mark.parametrize("blend,extra,cls_name", [
    ("POLYNOMIAL", {"poly_n": 2, "poly_a": 1.0, "poly_b": 2.0}, "PolynomialBlend"),
    ("P_NORM", {"pnorm_exponent": 3.0}, "PNormBlend"),
])
@pytest.mark.parametrize("mode", ["UNION", "INTERSECTION", "DIFFERENCE"])
def test_sdf_blend_groups_mesh_like_the_engine_nodes(scene, blend, extra, cls_name, mode):
    import implicit_modeling.implicit_addon as engine
    from implicit_modeling.implicit_addon.meshing.polygonize import polygonize

    model = new_model(voxel=VOXEL)
    g = add_empty(model, "Group", role="GROUP")
    g.implicit.group.blend = blend
    g.implicit.group.blend_radius = 0.25
    g.implicit.group.csg_mode = mode
    for k, v in extra.items():
        setattr(g.implicit.group, k, v)
    for name, x, r in (("A", -0.4, 0.7), ("B", 0.4, 0.6)):
        s = add_empty(g, name, location=(x, 0, 0), radius=r)
        s.implicit.source.shape = "SPHERE"
    update(model)
    assert model.implicit.model.last_error == ""
    spheres = [engine.Sphere(radius=0.7, center=(-0.4, 0, 0)), engine.Sphere(radius=0.6, center=(0.4, 0, 0))]
    if cls_name == "PolynomialBlend":
        node = engine.PolynomialBlend(spheres, 0.25, 2, 1.0, 2.0, mode.lower())
    else:
        node = engine.PNormBlend(spheres, 0.25, 3.0, mode.lower())
    ref = polygonize(engine.Model(node, 0.5), voxel_size=VOXEL)
    ours = verts(model)
    assert abs(len(ours) - ref.vertex_count) <= 0.01 * ref.vertex_count + 10
    np.testing.assert_allclose(ours.min(axis=0), ref.vertices.min(axis=0), atol=VOXEL)
    np.testing.assert_allclose(ours.max(axis=0), ref.vertices.max(axis=0), atol=VOXEL)


def test_scene_with_the_new_nodes_imports_and_exports_the_same_parameters(scene, tmp_path):
    from implicit_modeling.operators.convert import scene_to_blender

    root = {"type": "sum", "children": [
        {"type": "polynomial_blend", "name": "poly", "radius": 0.2, "n": 3, "a": 1.0, "b": 3.0,
         "mode": "intersection", "children": [{"type": "sphere", "radius": 0.8},
                                              {"type": "sphere", "center": [0.5, 0, 0], "radius": 0.6}]},
        {"type": "pnorm_blend", "name": "pn", "radius": 0.15, "exponent": 4.0, "mode": "difference",
         "children": [{"type": "sphere", "center": [3, 0, 0], "radius": 0.8},
                      {"type": "sphere", "center": [3.5, 0, 0], "radius": 0.5}]},
        {"type": "branch", "name": "fork", "children": [
            {"type": "ball", "center": [0, 3, 0], "radius": 1.0, "weight": 2.0, "kernel": "bspline"},
            {"type": "ball", "center": [0.6, 3, 0], "radius": 1.0, "kernel": "sixth_order"}]}]}
    path = tmp_path / "catalog.json"
    path.write_text(json.dumps({"format": "implicit-modeling-scene", "version": 1, "threshold": 0.5,
                                "voxel_size": 0.1, "root": root}))
    model = scene_to_blender.import_scene_file(bpy.context, str(path))
    update(model)
    assert model.implicit.model.last_error == ""
    out = scene_dict(model)["root"]

    def find(d, t):
        if d.get("type") == t:
            return d
        for c in d.get("children", []):
            got = find(c, t)
            if got:
                return got
        return None

    poly, pn, fork = find(out, "polynomial_blend"), find(out, "pnorm_blend"), find(out, "branch")
    assert (poly["n"], poly["a"], poly["b"], poly["mode"]) == (3, 1.0, 3.0, "intersection")
    assert poly["radius"] == pytest.approx(0.2)
    assert (pn["exponent"], pn["mode"]) == (4.0, "difference") and pn["radius"] == pytest.approx(0.15)
    kernels = [c.get("kernel") for c in fork["children"]]
    assert kernels == ["bspline", "sixth_order"] and fork["children"][0]["weight"] == 2.0


def test_group_panel_draws_the_new_blend_parameters(scene):
    from implicit_modeling.operators.ui import panels as ui

    model = new_model(voxel=VOXEL)
    g = add_empty(model, "Group", role="GROUP")
    drawn = {}
    for blend in ("BRANCH", "POLYNOMIAL", "P_NORM"):
        g.implicit.group.blend = blend
        rec = _Recorder()
        ui.draw_group_params(rec, g.implicit.group)
        drawn[blend] = (rec.props, rec.labels)
    assert drawn["POLYNOMIAL"][0] == ["blend_radius", "csg_mode", "poly_n", "poly_a", "poly_b"]
    assert drawn["P_NORM"][0] == ["blend_radius", "csg_mode", "pnorm_exponent"]
    assert drawn["BRANCH"][0] == [] and "parent" in drawn["BRANCH"][1][0]
