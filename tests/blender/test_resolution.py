"""Resolutions relative to the model's size by default, absolute voxel sizes on request, and
files and scripts from before relative resolutions keep their voxel sizes (issue 14 item 3)."""

import math

import bpy
import numpy as np
import pytest
from bl_helpers import add_empty, analytic_radius, update, verts


def default_model(name="Model", scale=1.0):
    """A model with the add-on's default settings (nothing set by the script)."""
    me = bpy.data.meshes.new(name)
    model = bpy.data.objects.new(name, me)
    model.implicit.role = "MODEL"
    bpy.context.scene.collection.objects.link(model)
    add_empty(model, name + ".A", location=(-0.5 * scale, 0.1 * scale, 0), radius=1.2 * scale)
    add_empty(model, name + ".B", location=(0.7 * scale, -0.2 * scale, 0.3 * scale), radius=0.9 * scale)
    return model


def test_snap_is_a_power_of_two_quarter_octave_and_relative_sizes_scale(addon):
    from implicit_modeling.operators.convert import resolution

    for h in (1e-3, 0.0123, 0.05, 0.1, 0.7, 3.0):
        s = resolution.snap(h)
        k = math.log2(s) * resolution.STEPS_PER_OCTAVE
        assert k == pytest.approx(round(k), abs=1e-9)  # an integer step
        assert abs(math.log2(s / h)) <= 0.5 / resolution.STEPS_PER_OCTAVE + 1e-12  # the nearest one
        assert resolution.snap(2 * h) == pytest.approx(2 * s, rel=1e-12)
    # a drag that grows the box by a few percent keeps the voxel size (the re-mesher stays incremental)
    assert resolution.relative_voxel_size(10.0, 96) == resolution.relative_voxel_size(10.4, 96)
    assert resolution.voxel_size({"mode": "absolute", "voxel_size": 0.07}, None) == 0.07


def test_defaults_are_relative_and_scale_with_the_model(scene):
    small, large = default_model("Small"), default_model("Large", scale=2.0)
    for m in (small, large):
        assert m.implicit.model.resolution_mode == "RELATIVE"
        update(m)
    hs, hl = small.implicit.model.last_voxel_size, large.implicit.model.last_voxel_size
    assert hl == pytest.approx(2 * hs, rel=1e-6)
    # the same lattice scaled by 2: the same mesh, scaled by 2
    assert len(large.data.vertices) == len(small.data.vertices) > 1000
    np.testing.assert_allclose(np.sort(verts(large), axis=0), 2 * np.sort(verts(small), axis=0),
                               atol=1e-4 * hl)
    # about `resolution` voxels across the field's bounds
    p = verts(small)
    side = (p.max(axis=0) - p.min(axis=0)).max()
    n = small.implicit.model.resolution
    assert n * 2 ** -0.2 < side / hs < n * 2 ** 0.2


def test_render_resolution_is_relative_and_finer(scene, addon):
    from implicit_modeling.operators.runtime import update as upd

    model = default_model()
    ms = model.implicit.model
    dg = bpy.context.evaluated_depsgraph_get()
    viewport, d_view, _ = upd.mesh_model(model, dg)
    render, d_render, _ = upd.mesh_model(model, dg, render=True)
    from implicit_modeling.operators.convert import resolution
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    box = sfb.model_from_scene_dict(d_view).model.bounds()
    side = float((box.hi - box.lo).max())
    assert d_view["voxel_size"] == resolution.relative_voxel_size(side, ms.resolution)
    assert d_render["voxel_size"] == resolution.relative_voxel_size(side, ms.render_resolution)
    assert render.vertex_count > 4 * viewport.vertex_count
    assert d_view["metadata"]["blender"]["resolution"] == {"mode": "relative", "voxels": ms.resolution}


def test_a_lone_blob_at_defaults_is_smooth(scene):
    model = default_model()
    bpy.data.objects.remove(bpy.data.objects["Model.B"])
    update(model)
    r = np.linalg.norm(verts(model) - (-0.5, 0.1, 0), axis=1)
    expected = analytic_radius("wyvill", 1.2, 1.0, 0.5)
    # ~96 voxels across its diameter: every vertex within 0.2 % of the sphere
    assert np.abs(r - expected).max() < 2e-3 * expected
    assert model.implicit.model.last_voxel_size < expected / 40


def test_voxel_size_means_absolute_and_resolution_means_relative(scene):
    model = default_model()
    ms = model.implicit.model
    ms.voxel_size = 0.08  # a script from before relative resolutions
    assert ms.resolution_mode == "ABSOLUTE"
    update(model)
    assert ms.last_voxel_size == pytest.approx(0.08, rel=1e-6)
    ms.resolution = 64
    assert ms.resolution_mode == "RELATIVE"
    update(model)
    assert ms.last_voxel_size != pytest.approx(0.08, rel=1e-3)
    ms.render_voxel_size = 0.03
    assert ms.resolution_mode == "ABSOLUTE"


def test_files_from_before_resolution_modes_keep_their_voxel_sizes(scene, tmp_path, addon):
    """A model saved by the add-on before ``resolution_mode`` existed: its settings hold a
    voxel size (or the stats of a meshing), and no mode, no version."""
    old = default_model("Old")
    old.implicit.model["voxel_size"] = 0.09  # raw ID properties: what the old add-on left in the file
    old.implicit.model["last_vertices"] = 1234
    meshed = default_model("Meshed")  # meshed by the old add-on at its default voxel size 0.05
    meshed.implicit.model["last_vertices"] = 4321
    fresh = default_model("Fresh")
    for m in (old, meshed, fresh):
        ms = m.implicit.model
        assert ms.settings_version == 0 and not ms.is_property_set("resolution_mode")
    path = str(tmp_path / "old.blend")
    # saved without the add-on's save handler (an old add-on did not have it)
    from implicit_modeling.operators.runtime import live

    bpy.app.handlers.save_pre.remove(live.on_save_pre)
    try:
        bpy.ops.wm.save_as_mainfile(filepath=path)
    finally:
        bpy.app.handlers.save_pre.append(live.on_save_pre)
    bpy.ops.wm.open_mainfile(filepath=path)
    old, meshed, fresh = (bpy.data.objects[n] for n in ("Old", "Meshed", "Fresh"))
    assert old.implicit.model.resolution_mode == meshed.implicit.model.resolution_mode == "ABSOLUTE"
    assert fresh.implicit.model.resolution_mode == "RELATIVE"  # nothing to keep: today's default
    assert all(m.implicit.model.settings_version == 1 for m in (old, meshed, fresh))
    assert old.implicit.model.last_voxel_size == pytest.approx(0.09, rel=1e-6)  # meshed at load
    assert meshed.implicit.model.last_voxel_size == pytest.approx(0.05, rel=1e-6)
    # saved again by this add-on, reopened: unchanged
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert bpy.data.objects["Old"].implicit.model.resolution_mode == "ABSOLUTE"
    assert bpy.data.objects["Fresh"].implicit.model.resolution_mode == "RELATIVE"


def test_an_old_model_reads_as_absolute_before_anything_writes(scene, addon):
    """The pure read (what evaluated copies in a render see) agrees with the upgrade."""
    from implicit_modeling.operators import properties

    model = default_model()
    ms = model.implicit.model
    ms["render_voxel_size"] = 0.04
    assert ms.resolution_mode == "RELATIVE" and properties.resolution_mode(ms) == "ABSOLUTE"
    assert properties.upgrade(model) and ms.resolution_mode == "ABSOLUTE"
    assert not properties.upgrade(model)  # once
