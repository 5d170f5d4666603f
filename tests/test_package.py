"""The extension package: manifest, bundled wheels, build, validate, install.

Builds the zip for this machine's platform with scripts/build_extension.py
(which downloads the pinned wheels into wheels/ on first use), validates it
with Blender's own ``blender_ext.py validate``, installs it the way a user
does (``bpy.ops.extensions.package_install_files``) into a throw-away
``BLENDER_USER_RESOURCES`` in a subprocess, and checks the add-on registered
and that the bundled wheels alone are enough for marching cubes.
"""

import json
import os
import subprocess
import sys
import tomllib
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "scripts"))

import build_extension as bx  # noqa: E402

SUPPORTED = {"linux-x64", "windows-x64", "macos-arm64", "macos-x64"}
#: The bundled wheels: scikit-image and the two it needs, numba and its llvmlite.
BUNDLED = {"scikit_image", "lazy_loader", "packaging", "numba", "llvmlite"}


@pytest.fixture(scope="module")
def blender_ext():
    return bx.load_blender_ext()


@pytest.fixture(scope="module")
def manifest():
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as fh:
        return tomllib.load(fh)


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory, blender_ext):
    out = tmp_path_factory.mktemp("dist")
    stage = tmp_path_factory.mktemp("stage") / "extension"
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "build_extension.py"), "--platform", "current",
         "--output-dir", str(out), "--stage-dir", str(stage)],
        capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    zips = sorted(out.glob("*.zip"))
    assert len(zips) == 1, zips
    return zips[0]


def test_manifest_required_fields(manifest):
    assert manifest["schema_version"] == "1.0.0"
    assert manifest["id"] == "implicit_modeling"
    assert manifest["name"] == "Implicit Modeling"
    assert manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert set(manifest["platforms"]) == SUPPORTED
    assert "files" in manifest["permissions"]
    excluded = manifest["build"]["paths_exclude_pattern"]
    for folder in ("tests", "docs", "scripts", "out", "dist", "wheels"):
        assert f"/{folder}/" in excluded, folder
    assert ".*" in excluded  # .ci/, .venv/, .git/


def test_manifest_passes_blender_validation(blender_ext, manifest):
    errors = blender_ext.pkg_manifest_from_dict_and_validate_all_errros(
        manifest, from_repo=False, strict=True)
    assert not isinstance(errors, list), errors


def test_wheels_cover_every_platform_and_python(blender_ext, manifest):
    wheels = [os.path.basename(w) for w in manifest["wheels"]]
    assert not [w for w in wheels if w.lower().startswith("numpy")], "numpy must never be bundled"
    dists = {w.split("-")[0].lower() for w in wheels}
    assert dists == BUNDLED
    for w in wheels:
        dist, version = w.split("-")[:2]
        pins = {k.replace("-", "_").lower(): v for k, v in bx.WHEEL_PINS.items()}
        assert pins[dist.lower()] == version, w
    for platform in SUPPORTED:
        for py in ("cp311", "cp313"):
            for dist in ("scikit_image", "numba", "llvmlite"):
                matching = [w for w in wheels if w.startswith(dist + "-") and f"-{py}-" in w
                            and platform in bx.wheel_platforms(w, blender_ext)]
                assert len(matching) == 1, (dist, platform, py, matching)


def test_built_zip_validates_with_blender_ext(built_zip):
    result = subprocess.run([sys.executable, bx.blender_ext_path(), "validate", str(built_zip)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "FATAL" not in result.stdout


def test_built_zip_contents(built_zip, blender_ext):
    platform = blender_ext.platform_from_this_system()
    with zipfile.ZipFile(built_zip) as zf:
        names = zf.namelist()
        generated = zf.read("blender_manifest.toml").decode()
    assert "__init__.py" in names
    assert "implicit_addon/__init__.py" in names
    assert "implicit_addon/field/kernels.py" in names
    for folder in ("tests/", "docs/", "scripts/", ".ci/", ".venv/", "out/", "dist/", ".git/"):
        assert not [n for n in names if n.startswith(folder)], folder
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    wheels = [n for n in names if n.endswith(".whl")]
    assert {w.split("/")[-1].split("-")[0] for w in wheels} == BUNDLED
    for w in wheels:
        served = bx.wheel_platforms(w, blender_ext)
        assert served is None or platform in served, w
    assert f'platforms = ["{platform}"]' in generated


INSTALL_SCRIPT = r"""
import json, os, sys
import bpy
zip_path = sys.argv[-1]
report = {}
report["install"] = sorted(bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True))
report["enabled"] = "bl_ext.user_default.implicit_modeling" in bpy.context.preferences.addons
report["operators"] = sorted(dir(bpy.ops.implicit))
report["object_settings"] = hasattr(bpy.types.Object, "implicit")
# Use it as a user would: a model with its default point source, meshed now.
bpy.ops.implicit.add_model()
model = bpy.context.view_layer.objects.active
bpy.ops.implicit.update()
src = [c for c in model.children if c.implicit.role == "SOURCE"][0]
co = [model.matrix_world @ v.co - src.matrix_world.translation for v in model.data.vertices]
report["model"] = {
    "faces": len(model.data.polygons), "error": model.implicit.model.last_error,
    "kernel": src.implicit.source.kernel, "radius": src.implicit.source.radius,
    "threshold": model.implicit.model.threshold, "voxel": model.implicit.model.voxel_size,
    "r_min": min(v.length for v in co) if co else 0.0, "r_max": max(v.length for v in co) if co else 0.0,
}
import importlib
jit = importlib.import_module("bl_ext.user_default.implicit_modeling.implicit_addon.jit")
report["jit"] = jit.wait(600)  # started by the first meshing above, in the background
report["jit_status"] = jit.status()
site = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local", "lib",
                    "python%d.%d" % sys.version_info[:2], "site-packages")
report["site_contents"] = sorted(os.listdir(site)) if os.path.isdir(site) else []
# Disabling the extension removes its wheels: keep a copy for the isolation test.
import shutil
report["site"] = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "site_snapshot")
shutil.copytree(site, report["site"])
bpy.ops.preferences.addon_disable(module="bl_ext.user_default.implicit_modeling")
report["operators_after_disable"] = sorted(dir(bpy.ops.implicit))
report["object_settings_after_disable"] = hasattr(bpy.types.Object, "implicit")
print("REPORT " + json.dumps(report))
"""


@pytest.fixture(scope="module")
def installed(built_zip, tmp_path_factory):
    user = tmp_path_factory.mktemp("blender_user")
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    result = subprocess.run([sys.executable, "-c", INSTALL_SCRIPT, str(built_zip)],
                            capture_output=True, text=True, timeout=300, env=env, cwd=str(user))
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("REPORT ")]
    assert result.returncode == 0 and lines, result.stdout[-3000:] + result.stderr[-3000:]
    return json.loads(lines[-1][len("REPORT "):])


def test_install_registers_and_disable_unregisters(installed):
    assert installed["install"] == ["FINISHED"]
    assert installed["enabled"]
    # The operators of the Shift+A menu and the RNA settings every model/source carries.
    for op in ("add_model", "add_source", "add_group", "add_warp", "update", "convert_to_mesh"):
        assert op in installed["operators"], (op, installed["operators"])
    assert installed["object_settings"]
    assert not installed["object_settings_after_disable"]
    assert installed["operators_after_disable"] == []


def test_installed_extension_meshes_a_model(installed):
    """The zip alone (no tests/, scripts/) meshes the default model: a ball at its analytic radius."""
    from implicit_addon.field.kernels import KERNELS

    m = installed["model"]
    assert m["error"] == "" and m["faces"] > 100, m
    assert installed["jit"], installed["jit_status"]  # the kernels compile inside Blender
    kernel = KERNELS[m["kernel"].lower()]().bind(m["threshold"])
    expected = m["radius"] * kernel.inverse(m["threshold"])
    assert abs(m["r_min"] - expected) < 0.25 * m["voxel"], (m, expected)
    assert abs(m["r_max"] - expected) < 0.25 * m["voxel"], (m, expected)


def test_bundled_wheels_alone_give_marching_cubes(installed, tmp_path):
    """Only the installed wheels + NumPy on sys.path: a sphere comes out at its radius."""
    import numpy

    assert {"skimage", "lazy_loader", "packaging", "numba", "llvmlite"} <= set(installed["site_contents"])
    numpy_only = tmp_path / "numpy_only"
    numpy_only.mkdir()
    np_dir = os.path.dirname(numpy.__file__)
    os.symlink(np_dir, numpy_only / "numpy")
    libs = os.path.join(os.path.dirname(np_dir), "numpy.libs")
    if os.path.isdir(libs):
        os.symlink(libs, numpy_only / "numpy.libs")
    code = (
        "import sys, json\n"
        f"sys.path[:0] = [{installed['site']!r}, {str(numpy_only)!r}]\n"
        "import numpy as np\n"
        "from skimage.measure import marching_cubes\n"
        "x = np.linspace(-1, 1, 41)\n"
        "X, Y, Z = np.meshgrid(x, x, x, indexing='ij')\n"
        "v, f, n, _ = marching_cubes(X*X + Y*Y + Z*Z, 0.36, spacing=(x[1] - x[0],) * 3)\n"
        "r = np.linalg.norm(v - 1.0, axis=1)\n"
        "import skimage\n"
        "heavy = {m.split('.')[0] for m in sys.modules} & {'scipy', 'PIL', 'imageio', 'networkx'}\n"
        "import numba\n"
        "cube = numba.njit(lambda a: a * a * a)\n"
        "print(json.dumps({'rmin': r.min(), 'rmax': r.max(), 'faces': len(f),\n"
        "                  'skimage': skimage.__file__, 'heavy': sorted(heavy),\n"
        "                  'numba': numba.__file__, 'cube': float(cube(np.float32(1.5)))}))\n"
    )
    result = subprocess.run([sys.executable, "-I", "-S", "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout.strip().splitlines()[-1])
    assert info["skimage"].startswith(installed["site"])
    assert info["faces"] > 1000
    voxel = 2.0 / 40
    assert abs(info["rmin"] - 0.6) < 0.1 * voxel * 4 and abs(info["rmax"] - 0.6) < 0.1 * voxel * 4
    assert info["heavy"] == []
    assert info["numba"].startswith(installed["site"]) and info["cube"] == 3.375  # the bundled numba compiles


def test_stage_refuses_to_wipe_the_repository(monkeypatch):
    def no_rmtree(path, *a, **k):
        raise AssertionError(f"stage() tried to delete {path}")

    monkeypatch.setattr(bx.shutil, "rmtree", no_rmtree)  # never risk the checkout, even if broken
    with pytest.raises(bx.BuildError, match="contains the repository"):
        bx.stage(["linux-x64"], [], ROOT)
    with pytest.raises(bx.BuildError, match="contains the repository"):
        bx.stage(["linux-x64"], [], os.path.dirname(ROOT))
    assert os.path.isfile(os.path.join(ROOT, "blender_manifest.toml"))


def test_manifest_out_of_date_is_a_clear_error(monkeypatch, blender_ext, tmp_path):
    """When the downloads differ from the manifest's list, the build stops and says what to run."""
    listed = bx.manifest_wheels_for(["linux-x64"], blender_ext)
    stale = [w.replace("0.26.0", "0.99.0") for w in listed]
    monkeypatch.setattr(bx, "download_wheels", lambda platforms, ext: stale)
    with pytest.raises(bx.BuildError, match="--update-manifest"):
        bx.build(["linux-x64"], str(tmp_path), blender_ext, str(tmp_path / "stage"))
    assert not list(tmp_path.glob("*.zip"))


def test_numpy_is_refused(monkeypatch, blender_ext, tmp_path):
    listed = bx.manifest_wheels_for(["linux-x64"], blender_ext)
    numpy_wheel = "./wheels/numpy-1.26.4-cp311-cp311-manylinux_2_17_x86_64.whl"
    monkeypatch.setattr(bx, "download_wheels", lambda platforms, ext: listed + [numpy_wheel])
    monkeypatch.setattr(bx, "manifest_wheels_for",
                        lambda platforms, ext, manifest=None: listed + [numpy_wheel])
    with pytest.raises(bx.BuildError, match="numpy must never be bundled"):
        bx.build(["linux-x64"], str(tmp_path), blender_ext, str(tmp_path / "stage"))


def test_manifest_wheels_block_round_trips():
    with open(os.path.join(ROOT, "blender_manifest.toml"), encoding="utf-8") as fh:
        text = fh.read()
    wheels = tomllib.loads(text)["wheels"]
    again = bx.replace_list(text, "wheels", bx.format_wheels_block(wheels))
    assert tomllib.loads(again) == tomllib.loads(text)
