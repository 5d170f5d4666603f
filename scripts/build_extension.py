"""Build the Implicit Modeling extension zips (one per platform).

Steps:

1. download the bundled wheels (scikit-image, lazy_loader, packaging, numba,
   llvmlite; never NumPy, which Blender ships) for every Blender platform and Python version
   into ``wheels/`` with ``pip download --only-binary=:all: --no-deps``
   (skipped when the files the manifest lists are already there);
2. check that the manifest's ``wheels`` list is exactly what was downloaded
   (``--update-manifest`` rewrites the list instead);
3. stage a copy of the repository in ``build/extension/`` (for a subset of
   platforms, with the manifest's ``platforms`` and ``wheels`` narrowed to
   them) and run Blender's own ``blender_ext.py build --split-platforms``,
   then ``blender_ext.py validate`` on every zip it wrote.

Usage::

    .venv/bin/python scripts/build_extension.py                 # all platforms -> dist/
    .venv/bin/python scripts/build_extension.py --platform current
    .venv/bin/python scripts/build_extension.py --update-manifest

``blender_ext.py`` is found inside the ``bpy`` wheel (or set ``BLENDER_EXT``).
"""

import argparse
import glob
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANIFEST = os.path.join(ROOT, "blender_manifest.toml")
WHEEL_DIR = os.path.join(ROOT, "wheels")

#: Pinned so the manifest's file names are reproducible. scikit-image's
#: marching cubes imports with only its first three (tests/test_package.py checks it);
#: numba (with its llvmlite) compiles the polygonizer's hot loops (implicit_addon/jit/).
#: numba 0.62.1 is the newest with wheels for macOS 11 on both Macs, cp311 and cp313.
WHEEL_PINS = {"scikit-image": "0.26.0", "lazy_loader": "0.6", "packaging": "26.4",
              "numba": "0.62.1", "llvmlite": "0.45.1"}
PURE_WHEELS = ("lazy_loader", "packaging")
BINARY_WHEELS = ("scikit-image", "numba", "llvmlite")

#: Blender's Python versions: 3.11 for Blender 4.2-5.0, 3.13 for 5.1+.
PYTHON_VERSIONS = ("3.11", "3.13")

#: Blender platform -> the newest wheel platform tag pip may pick for it
#: (pip also accepts older macOS tags). Blender 4.2 needs glibc 2.28
#: and macOS 11.2, so nothing newer is allowed.
PLATFORM_TAGS = {
    "linux-x64": "manylinux_2_28_x86_64",
    "windows-x64": "win_amd64",
    "macos-arm64": "macosx_11_0_arm64",
    "macos-x64": "macosx_11_0_x86_64",
}
#: More tags pip may pick: numba's Linux wheels are manylinux2014 (glibc 2.17), which pip
#: does not infer from 2_28; its cp313 Mac wheels need macOS 12, and the Blender that runs
#: Python 3.13 (5.1+) needs macOS 13 or newer anyway.
EXTRA_TAGS = {
    ("linux-x64", "3.11"): ("manylinux_2_17_x86_64",),
    ("linux-x64", "3.13"): ("manylinux_2_17_x86_64",),
    ("macos-arm64", "3.13"): ("macosx_12_0_arm64",),
}


def platform_args(platform, py):
    """pip's ``--platform`` options for a Blender platform and Python version."""
    out = []
    for tag in (PLATFORM_TAGS[platform], *EXTRA_TAGS.get((platform, py), ())):
        out += ["--platform", tag]
    return out

#: Never copied into the staging directory (large, or not part of the package).
STAGE_IGNORE = (".git", ".venv", "out", "dist", "build", "wheels", "__pycache__", ".pytest_cache",
                ".ruff_cache", "*.pyc", "*.zip", "*.blend1")


class BuildError(RuntimeError):
    """A build step failed; the message says which and why."""


def blender_ext_path():
    """Path of Blender's ``blender_ext.py`` (``$BLENDER_EXT`` or inside the bpy wheel)."""
    env = os.environ.get("BLENDER_EXT")
    if env:
        return env
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("bpy is not importable: run scripts/bootstrap.sh or set BLENDER_EXT")
    base = list(spec.submodule_search_locations)[0]
    found = sorted(glob.glob(os.path.join(base, "*", "scripts", "addons_core", "bl_pkg", "cli",
                                          "blender_ext.py")))
    if not found:
        raise BuildError(f"blender_ext.py not found under {base}")
    return found[-1]


def load_blender_ext():
    """Import ``blender_ext.py`` as a module (to reuse its platform rules)."""
    path = blender_ext_path()
    spec = importlib.util.spec_from_file_location("blender_ext", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("blender_ext", module)
    spec.loader.exec_module(module)
    return module


def wheel_platforms(filename, blender_ext):
    """Blender platforms a wheel file serves (``None`` = every platform)."""
    tag = os.path.splitext(os.path.basename(filename))[0].split("-")[-1]
    if tag == "any":
        return None
    found = set()
    for part in tag.split("."):
        found.update(blender_ext.blender_platforms_from_wheel_platform(part))
    return found


def read_manifest():
    with open(MANIFEST, "rb") as fh:
        return tomllib.load(fh)


def manifest_wheels_for(platforms, blender_ext, manifest=None):
    """Manifest wheel paths that any of ``platforms`` needs."""
    manifest = manifest or read_manifest()
    out = []
    for w in manifest.get("wheels", []):
        served = wheel_platforms(w, blender_ext)
        if served is None or served & set(platforms):
            out.append(w)
    return out


def pip_download(args):
    cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q",
           "--only-binary=:all:", "--no-deps", "-d", WHEEL_DIR, *args]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"pip download failed ({' '.join(args)}):\n{result.stderr.strip()}")


def download_wheels(platforms, blender_ext):
    """Download pinned wheels for ``platforms`` into wheels/; return their relative paths."""
    os.makedirs(WHEEL_DIR, exist_ok=True)
    expected = manifest_wheels_for(platforms, blender_ext)
    if expected and all(os.path.isfile(os.path.join(ROOT, w)) for w in expected):
        return expected  # cached from an earlier build
    pip_download([f"{name}=={WHEEL_PINS[name]}" for name in PURE_WHEELS])
    for platform in platforms:
        for py in PYTHON_VERSIONS:
            pip_download([*platform_args(platform, py), "--python-version", py,
                          "--implementation", "cp",
                          *[f"{name}=={WHEEL_PINS[name]}" for name in BINARY_WHEELS]])
    return sorted(f"./wheels/{f}" for f in wheels_on_disk(platforms, blender_ext))


def wheels_on_disk(platforms, blender_ext):
    """Pinned wheel files in wheels/ serving ``platforms`` and Blender's Pythons."""
    names = []
    pyvers = {"cp" + v.replace(".", "") for v in PYTHON_VERSIONS}
    for path in sorted(glob.glob(os.path.join(WHEEL_DIR, "*.whl"))):
        fname = os.path.basename(path)
        parts = fname[:-4].split("-")
        dist = parts[0].replace("_", "-").lower()
        pins = {k.replace("_", "-").lower(): v for k, v in WHEEL_PINS.items()}
        if dist not in pins or parts[1] != pins[dist]:
            continue
        served = wheel_platforms(fname, blender_ext)
        if served is None:
            names.append(fname)
        elif served & set(platforms) and parts[2] in pyvers:
            names.append(fname)
    return names


def format_wheels_block(wheels):
    lines = ["wheels = ["] + [f'  "{w}",' for w in sorted(wheels)] + ["]"]
    return "\n".join(lines)


def replace_list(text, key, block):
    """Replace the TOML array ``key = [...]`` in ``text`` by ``block``."""
    pattern = re.compile(rf"^{key} = \[.*?\]", re.S | re.M)
    if not pattern.search(text):
        raise BuildError(f"blender_manifest.toml has no '{key} = [...]' list")
    return pattern.sub(lambda _m: block, text, count=1)


def update_manifest(wheels):
    with open(MANIFEST, encoding="utf-8") as fh:
        text = fh.read()
    new = replace_list(text, "wheels", format_wheels_block(wheels))
    if new != text:
        with open(MANIFEST, "w", encoding="utf-8") as fh:
            fh.write(new)
    return new != text


def stage(platforms, wheels, stage_dir):
    """Copy the package to ``stage_dir`` with a manifest narrowed to ``platforms``."""
    stage_dir = os.path.abspath(stage_dir)
    if os.path.commonpath([stage_dir, ROOT]) == stage_dir:
        raise BuildError(f"refusing to stage into {stage_dir}: it contains the repository")
    if os.path.exists(stage_dir):
        shutil.rmtree(stage_dir)
    shutil.copytree(ROOT, stage_dir, ignore=shutil.ignore_patterns(*STAGE_IGNORE), symlinks=False)
    os.makedirs(os.path.join(stage_dir, "wheels"))
    for w in wheels:
        shutil.copy2(os.path.join(ROOT, w), os.path.join(stage_dir, w))
    with open(MANIFEST, encoding="utf-8") as fh:
        text = fh.read()
    text = replace_list(text, "platforms", "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]")
    text = replace_list(text, "wheels", format_wheels_block(wheels))
    with open(os.path.join(stage_dir, "blender_manifest.toml"), "w", encoding="utf-8") as fh:
        fh.write(text)


def run_blender_ext(*args):
    result = subprocess.run([sys.executable, blender_ext_path(), *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed:\n{result.stdout}{result.stderr}")
    return result.stdout


def build(platforms, output_dir, blender_ext, stage_dir=None):
    """Download, check, stage, build and validate; return the zip paths."""
    wheels = download_wheels(platforms, blender_ext)
    listed = manifest_wheels_for(platforms, blender_ext)
    if sorted(listed) != sorted(wheels):
        raise BuildError(
            "blender_manifest.toml 'wheels' does not match the downloaded wheels for "
            f"{', '.join(platforms)}:\n  listed: {sorted(listed)}\n  downloaded: {sorted(wheels)}\n"
            "Run: .venv/bin/python scripts/build_extension.py --update-manifest")
    if any(os.path.basename(w).lower().startswith("numpy") for w in wheels):
        raise BuildError("numpy must never be bundled (Blender ships it)")
    stage_dir = stage_dir or os.path.join(ROOT, "build", "extension")
    stage(platforms, wheels, stage_dir)
    os.makedirs(output_dir, exist_ok=True)
    manifest = read_manifest()
    zips = [os.path.join(output_dir, f"{manifest['id']}-{manifest['version']}-{p.replace('-', '_')}.zip")
            for p in platforms]
    for z in zips:
        if os.path.exists(z):
            os.unlink(z)
    run_blender_ext("build", "--source-dir", stage_dir, "--output-dir", output_dir, "--split-platforms")
    for z in zips:
        if not os.path.isfile(z):
            raise BuildError(f"blender_ext.py build did not write {z}")
        run_blender_ext("validate", z)
    return zips


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--platform", action="append", choices=[*PLATFORM_TAGS, "current"],
                        help="build only this platform (repeatable; default: all)")
    parser.add_argument("--output-dir", default=os.path.join(ROOT, "dist"))
    parser.add_argument("--stage-dir", default=None,
                        help="where to assemble the package (default: build/extension)")
    parser.add_argument("--update-manifest", action="store_true",
                        help="download every wheel and rewrite the manifest's wheels list")
    args = parser.parse_args(argv)
    try:
        blender_ext = load_blender_ext()
        if args.update_manifest:
            platforms = list(PLATFORM_TAGS)
            pip_download([f"{name}=={WHEEL_PINS[name]}" for name in PURE_WHEELS])
            for platform in platforms:
                for py in PYTHON_VERSIONS:
                    pip_download([*platform_args(platform, py), "--python-version", py,
                                  "--implementation", "cp",
                                  *[f"{n}=={WHEEL_PINS[n]}" for n in BINARY_WHEELS]])
            wheels = [f"./wheels/{f}" for f in wheels_on_disk(platforms, blender_ext)]
            changed = update_manifest(wheels)
            print(f"manifest wheels {'updated' if changed else 'already up to date'}: {len(wheels)} files")
            return 0
        platforms = args.platform or list(PLATFORM_TAGS)
        platforms = [blender_ext.platform_from_this_system() if p == "current" else p for p in platforms]
        for p in platforms:
            if p not in PLATFORM_TAGS:
                raise BuildError(f"this system's platform {p!r} is not one the extension supports")
        platforms = list(dict.fromkeys(platforms))
        for z in build(platforms, os.path.abspath(args.output_dir), blender_ext, args.stage_dir):
            print(f"built and validated: {os.path.relpath(z, ROOT)} ({os.path.getsize(z) // 1024} KiB)")
    except BuildError as exc:
        print(f"build_extension: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
