"""Bound on work (issue 12 item 10): progress reports, a way to stop, and the projected work
refused up front beyond a limit."""

import numpy as np
import pytest

from implicit_addon import BudgetError
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.meshing.progress import STAGES, Interrupted
from implicit_addon.scene.readers import scene_from_dict


def cauchy_segments(n, seed=1):
    """``n`` overlapping Cauchy convolution segments (the slow case of the report)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, 3))
    b = a + rng.normal(0, 0.5, (n, 3))
    return {"type": "sum", "children": [
        {"type": "segment", "start": p.tolist(), "end": q.tolist(), "radius": 0.3, "surface": "convolution",
         "kernel": "cauchy"} for p, q in zip(a, b)]}


class Recorder:
    def __init__(self, stop_at=None):
        self.calls, self.work, self.stop_at = [], None, stop_at

    def __call__(self, fraction, stage):
        self.calls.append((fraction, stage))
        return self.stop_at is not None and stage == self.stop_at

    def projected(self, work):
        self.work = work


def test_progress_goes_through_the_stages_in_order_to_the_end():
    model = scene_from_dict({"root": cauchy_segments(12)}).model
    rec = Recorder()
    rec.interval = 0.0  # no throttling: every stage reaches the callback
    mesh = polygonize(model, resolution=24, progress=rec)
    assert mesh.face_count > 0
    fractions = [f for f, _ in rec.calls]
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and fractions[-1] == 1.0
    order = list(STAGES)
    stages = [order.index(s) for _, s in rec.calls]
    assert stages == sorted(stages)
    assert {"bounds", "cull", "sample", "extract", "attributes"} <= {s for _, s in rec.calls}
    assert rec.work is not None and rec.work > 0


@pytest.mark.parametrize("stage", ["bounds", "cull", "sample"])
def test_a_true_return_stops_the_run(stage):
    model = scene_from_dict({"root": cauchy_segments(12)}).model
    rec = Recorder(stop_at=stage)
    with pytest.raises(Interrupted) as e:
        polygonize(model, resolution=24, progress=rec)
    assert stage in str(e.value) and rec.calls[-1][1] == stage


def test_slow_kernels_report_between_chunks_and_the_mesh_is_the_same(monkeypatch):
    for module in ("lattice", "polygonize"):  # small chunks: several in this small case
        monkeypatch.setattr(f"implicit_addon.meshing.{module}.WORK_PER_CHUNK", 1200)
    model = scene_from_dict({"root": cauchy_segments(12)}).model
    plain = polygonize(model, resolution=24)
    rec = Recorder()
    rec.interval = 0.0  # every call reaches the callback
    mesh = polygonize(model, resolution=24, progress=rec)
    stages = [s for _, s in rec.calls]
    per_chunk = 1200 // 12  # vertices per chunk of normals or attributes (12 leaves each)
    assert mesh.vertex_count > 2 * per_chunk
    assert stages.count("sample") > 3
    assert stages.count("normals") >= mesh.vertex_count // per_chunk
    assert stages.count("attributes") >= mesh.vertex_count // per_chunk
    np.testing.assert_allclose(mesh.vertices, plain.vertices)
    np.testing.assert_array_equal(mesh.faces, plain.faces)
    np.testing.assert_allclose(mesh.normals, plain.normals, atol=1e-12)
    for key in ("element", "material"):
        np.testing.assert_array_equal(mesh.vertex_attributes[key], plain.vertex_attributes[key])
    for key in ("color", "rest_position", "uv"):
        np.testing.assert_allclose(mesh.vertex_attributes[key], plain.vertex_attributes[key], atol=1e-12)
    assert mesh.element_names == plain.element_names


def test_work_far_beyond_the_limit_is_refused_up_front(monkeypatch):
    model = scene_from_dict({"root": cauchy_segments(200)}).model
    bounds_called = []
    root = model.root
    monkeypatch.setattr(type(root), "bounds", lambda self, level=None: bounds_called.append(1))
    with pytest.raises(BudgetError) as e:
        polygonize(model, resolution=20, max_work=1e6)
    assert e.value.path == "max_work" and "element evaluations, over the limit of 1e+06" in str(e.value)
    assert "--max-work" in str(e.value) and not bounds_called  # refused before the (long) bounds


def test_the_projection_after_culling_is_checked_too():
    model = scene_from_dict({"root": {"type": "balls", "centers": np.random.default_rng(0).uniform(
        -3, 3, (300, 3)).tolist(), "radii": 0.8}}).model
    assert "work_estimate" not in polygonize(model, resolution=32).stats  # not projected unless asked
    mesh = polygonize(model, resolution=32, max_work=1e30)
    work = mesh.stats["work_estimate"]
    assert work > 0
    with pytest.raises(BudgetError) as e:  # the up-front figure is below it: refused after culling
        polygonize(model, resolution=32, max_work=work / 2)
    assert "surface blocks" in str(e.value) and "over the limit" in str(e.value)
