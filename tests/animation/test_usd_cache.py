"""USD bake caches read by ``pxr`` (usd-core): time samples, attributes, value clips, missing frames."""

import subprocess
import sys

import numpy as np
import pytest
from pxr import Usd, UsdGeom  # usd-core (scripts/requirements-dev.txt)
from test_bake import ROOT, SETTINGS, main, moving_scene, write_scene

from implicit_addon.animation import usd_cache
from implicit_addon.animation.bake import Cache, bake, mesh_frame


@pytest.fixture(scope="module")
def usd_bake(tmp_path_factory):
    d = tmp_path_factory.mktemp("usd") / "cache"
    scene = moving_scene()
    scene["root"]["children"][0]["color"] = [1.0, 0.2, 0.1]
    return scene, bake(scene, d, frames="1-4", settings=SETTINGS)


def test_the_stage_has_one_time_sample_per_frame_with_each_frames_topology(usd_bake):
    scene, cache = usd_bake
    stage = Usd.Stage.Open(str(cache.top))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and stage.GetTimeCodesPerSecond() == 24
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 4)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(usd_cache.PRIM))
    points = mesh.GetPointsAttr()
    assert points.GetTimeSamples() == [1.0, 2.0, 3.0, 4.0]
    counts = set()
    for f in (1, 2, 3, 4):
        live = mesh_frame(scene, f, SETTINGS)
        p = np.asarray(points.Get(f))
        idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(f)).reshape(-1, 3)
        np.testing.assert_array_equal(p, live.vertices.astype(np.float32))
        np.testing.assert_array_equal(idx, live.faces)
        assert set(np.asarray(mesh.GetFaceVertexCountsAttr().Get(f))) == {3}
        np.testing.assert_array_equal(np.asarray(mesh.GetExtentAttr().Get(f)),
                                      [p.min(axis=0), p.max(axis=0)])
        counts.add(len(p))
        # normals per vertex, velocities in units per second (the sliding ball: 2.4 along +x)
        assert mesh.GetNormalsInterpolation() == "vertex"
        np.testing.assert_array_equal(np.asarray(mesh.GetNormalsAttr().Get(f)),
                                      live.normals.astype(np.float32))
        np.testing.assert_array_equal(np.asarray(mesh.GetVelocitiesAttr().Get(f)),
                                      live.vertex_attributes["velocity"].astype(np.float32))
        pv = UsdGeom.PrimvarsAPI(mesh)
        col = pv.GetPrimvar("Color")
        assert col.GetInterpolation() == "vertex" and col.GetTypeName() == "color4f[]"
        rgba = live.vertex_attributes["color"].astype(np.float32)
        np.testing.assert_array_equal(np.asarray(col.Get(f)), rgba)
        np.testing.assert_array_equal(np.asarray(pv.GetPrimvar("displayColor").Get(f)),
                                      live.vertex_attributes["color"][:, :3].astype(np.float32))
        mi = pv.GetPrimvar("material_index")
        assert mi.GetInterpolation() == "uniform"
        np.testing.assert_array_equal(np.asarray(mi.Get(f)), live.face_attributes["material"])
        el = pv.GetPrimvar("element")
        np.testing.assert_array_equal(np.asarray(el.Get(f)), live.vertex_attributes["element"])
    assert len(counts) > 1  # the topology changes over the range


def test_every_vertex_attribute_is_written_generically(tmp_path):
    """Attributes the engine does not know by name (rest_position, a float, a float2) become primvars."""
    m = mesh_frame(moving_scene(), 1, SETTINGS)
    n = len(m.vertices)
    m.vertex_attributes["rest_position"] = m.vertices - [0.1, 0, 0]
    m.vertex_attributes["density"] = np.linspace(0, 1, n)
    m.vertex_attributes["uv-like coord"] = np.stack([np.arange(n), -np.arange(n)], axis=1) * 0.5
    m.face_attributes["patch"] = np.arange(len(m.faces)) % 7
    m.vertex_attributes["uv"] = np.column_stack([(np.arange(n) * 0.37) % 1.0, np.linspace(0, 1, n)])
    meta = {"frame": 1}
    usd_cache.write_frame(tmp_path / "f.usdc", m, meta, 24.0)
    layer_stage = Usd.Stage.Open(str(tmp_path / "f.usdc"))
    pv = UsdGeom.PrimvarsAPI(layer_stage.GetPrimAtPath(usd_cache.PRIM))
    rest = pv.GetPrimvar("rest_position")
    assert rest.GetTypeName() == "float3[]" and rest.GetInterpolation() == "vertex"
    np.testing.assert_array_equal(np.asarray(rest.Get(1)), (m.vertices - [0.1, 0, 0]).astype(np.float32))
    assert pv.GetPrimvar("density").GetTypeName() == "float[]"
    assert pv.GetPrimvar("uv_like_coord").GetTypeName() == "float2[]"
    assert pv.GetPrimvar("patch").GetInterpolation() == "uniform"
    # the texture coordinate: per vertex as it is, and per corner unwrapped across its seam (a UV map)
    st = pv.GetPrimvar("st")
    assert st.GetTypeName() == "texCoord2f[]" and st.GetInterpolation() == "faceVarying"
    corners = np.asarray(st.Get(1)).reshape(-1, 3, 2)
    np.testing.assert_array_equal(corners, m.corner_uvs("uv", dtype=np.float32))
    assert np.abs(corners - corners[:, :1]).max() <= 0.5  # corners within half a period of the first
    back, meta_back = usd_cache.read_frame(tmp_path / "f.usdc")
    assert meta_back == meta
    for k in ("rest_position", "density", "color", "element", "velocity"):
        a = np.asarray(m.vertex_attributes[k])
        want = a.astype(np.float32) if a.dtype.kind == "f" else a
        np.testing.assert_array_equal(back.vertex_attributes[k], want)
    np.testing.assert_array_equal(back.face_attributes["patch"], m.face_attributes["patch"])


def test_irregular_frames_use_explicit_clips_and_every_frame_plays(tmp_path):
    cache = bake(moving_scene(), tmp_path / "c", frames="1,2,4", settings=SETTINGS)
    top = cache.top.read_text()
    assert "assetPaths" in top and "templateAssetPath" not in top
    got = usd_cache.stage_samples(cache.top, [1, 2, 4])
    assert got == {f: (cache.entry(f)["vertices"], cache.entry(f)["faces"]) for f in (1, 2, 4)}
    # A stride gives template clips again.
    cache = bake(moving_scene(), tmp_path / "d", frames="1-5:2", settings=SETTINGS)
    assert "double templateStride = 2" in cache.top.read_text()
    assert usd_cache.stage_samples(cache.top, [1, 3, 5]) == {
        f: (cache.entry(f)["vertices"], cache.entry(f)["faces"]) for f in (1, 3, 5)}


def test_chunks_baked_by_separate_processes_combine_into_the_same_stage(tmp_path, capsys):
    """Farm-style: three processes, chunks 1-2, 3, 4, in any order; then the combine check."""
    scene = write_scene(tmp_path, moving_scene())
    whole = bake(moving_scene(), tmp_path / "whole", frames="1-4", settings=SETTINGS)
    out = tmp_path / "farm"
    cmd = [sys.executable, "-m", "implicit_addon", "bake", str(scene), "--out", str(out), "--voxel-size",
           "0.12", "-q", "--frames"]
    procs = [subprocess.Popen(cmd + [r], cwd=ROOT, stderr=subprocess.PIPE, text=True) for r in ("4", "1-2")]
    for p in procs:
        assert p.wait(timeout=120) == 0, p.stderr.read()
    # frame 3 not baked yet: the stage would silently hold frame 2 there; the check says so
    assert main(["--verify", "--out", str(out), "--frames", "1-4"]) == 2
    assert "(missing: 3)" in capsys.readouterr().err
    assert main([str(scene), "--out", str(out), "--voxel-size", "0.12", "-q", "--frames", "3"]) == 0
    assert main(["--verify", "--out", str(out), "--frames", "1-4"]) == 0
    frame_files = [f"frames/frame.000{f}.usdc" for f in range(1, 5)]
    for name in ("bake.usda", "manifest.usda", "index.json", *frame_files):
        assert (out / name).read_bytes() == (whole.directory / name).read_bytes(), name
    assert usd_cache.stage_samples(out / "bake.usda", range(1, 5)) == {
        f: (whole.entry(f)["vertices"], whole.entry(f)["faces"]) for f in range(1, 5)}


def test_missing_usd_core_is_one_clear_line_and_nothing_is_written(tmp_path, capsys, monkeypatch):
    scene = write_scene(tmp_path, moving_scene())
    d = tmp_path / "c"
    bake(moving_scene(), d, frames="1", settings=SETTINGS)  # a previous USD cache stays as it was
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    monkeypatch.setattr(usd_cache, "_pxr", None)
    for name in [m for m in sys.modules if m == "pxr" or m.startswith("pxr.")]:
        monkeypatch.setitem(sys.modules, name, None)  # "import pxr" now fails: usd-core is not installed
    monkeypatch.setattr(usd_cache, "_blender_site_packages", lambda: None)
    assert not usd_cache.available()
    for out in (d, tmp_path / "new"):
        assert main([str(scene), "-o", str(out), "--frames", "2", "--voxel-size", "0.12"]) == 2
        err = capsys.readouterr().err
        assert err.strip() == ("error: format: USD caches need the usd-core package (pip install "
                               "usd-core==25.8); or bake with --format npz"), err
    assert not (tmp_path / "new").exists()
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before
    # npz needs no pxr
    assert main([str(scene), "-o", str(tmp_path / "npz"), "--frames", "1", "--voxel-size", "0.12", "-q",
                 "--format", "npz"]) == 0
    assert Cache(tmp_path / "npz").frames == [1]
