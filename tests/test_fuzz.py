"""Property-based fuzz of the scene loader and the command line (issue 12), with Hypothesis.

Scenes are the example files with one value replaced by a hostile one (numbers JSON cannot
hold, deep nesting, control characters, include nodes aimed at devices, FIFOs and other
folders, odd types) or with their text cut or spliced. Seeded (``derandomize``), no example
database, a bounded number of examples and a deadline each, so the suite stays fast and
repeatable:

- the loader, in this process: a scene loads (and meshes within a small budget and work
  limit) or raises :class:`ModelError` with a one-line message, nothing else;
- the command line, in a subprocess under ``resource.setrlimit`` (address space and CPU
  time): exit 0, or exit 2 with exactly one ``error:`` line; never a traceback; nothing at
  the output path on failure (no temporary file either).
"""

import json
import os
import resource
import shutil
import subprocess
import sys
from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from implicit_addon import ModelError
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.scene.readers import read_scene

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "docs" / "examples").glob("*.json"))
HOLE = "__HOLE__"
MiB = 1 << 20

#: Hostile JSON snippets, spliced in as raw text (Python's json cannot write some of them).
RAW = st.one_of(
    st.integers(min_value=20, max_value=6000).map(lambda n: "1" + "0" * n),  # too large for a double
    st.sampled_from(["NaN", "-Infinity", "1e999", "-1e-400", "0", "-0.0", "1e12", "1.0000001e12", "true",
                     "null", "[]", "{}", '""', '"\\u0000\\n\\r"', '"\\ud800"', "[[[[[[[[1]]]]]]]]"]),
    st.integers(min_value=100, max_value=700).map(lambda n: "[" * n + "]" * n),  # deep nesting
    st.integers(min_value=100, max_value=400).map(lambda n: '{"a":' * n + "1" + "}" * n),
    st.sampled_from(["/dev/zero", "/etc/passwd", "../outside.json", "fifo.json", "missing.json", "",
                     "stick-figure.json", "self.json", "dir", "sub/../../x.json"]).map(
        lambda f: json.dumps({"type": "include", "file": f})),
    st.text(max_size=12).map(json.dumps),  # any characters, control ones included
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(min_value=-(10**15), max_value=10**15).map(str),
    st.lists(st.floats(-1e3, 1e3), max_size=8).map(json.dumps),
)


def json_paths(v, path=()):
    yield path
    if isinstance(v, dict):
        for k, c in v.items():
            yield from json_paths(c, path + (k,))
    elif isinstance(v, list):
        for i, c in enumerate(v):
            yield from json_paths(c, path + (i,))


def with_hole(d, path):
    """``d`` serialized with the value at ``path`` replaced by the placeholder string."""
    import copy

    d = copy.deepcopy(d)
    if not path:
        return json.dumps(HOLE)
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    parent[path[-1]] = HOLE
    return json.dumps(d)


@st.composite
def scene_texts(draw):
    """``(name, text)``: an example scene with one hostile change."""
    f = draw(st.sampled_from(EXAMPLES))
    d = json.loads(f.read_text())
    kind = draw(st.sampled_from(["replace", "replace", "replace", "cut", "splice"]))
    if kind == "replace":
        paths = list(json_paths(d))
        path = paths[draw(st.integers(0, len(paths) - 1))]
        return f.name, with_hole(d, path).replace(json.dumps(HOLE), draw(RAW))
    text = json.dumps(d)
    at = draw(st.integers(0, len(text)))
    if kind == "cut":
        return f.name, text[:at]
    return f.name, text[:at] + draw(st.sampled_from(["\x00", "\n", '"', "]", "}", ",", "\u2028", "\udc80"])) \
        + text[at:]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A project folder with the examples (for includes), a FIFO, a folder and a file beside it."""
    base = tmp_path_factory.mktemp("fuzz")
    project = base / "project"
    project.mkdir()
    for f in EXAMPLES:
        shutil.copy(f, project / f.name)
    os.mkfifo(project / "fifo.json")
    (project / "dir").mkdir()
    (base / "outside.json").write_text('{"root": {"type": "ball"}}')
    return project


def write_scene(folder, text):
    path = folder / "self.json"
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    return path


FAST = settings(derandomize=True, database=None, max_examples=120, deadline=timedelta(seconds=10),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])


@FAST
@given(case=scene_texts())
def test_the_loader_loads_or_says_what_is_wrong_in_one_line(folder, case):
    _, text = case
    path = write_scene(folder, text)
    try:
        scene = read_scene(path, budget_bytes=256 * MiB)
        mesh = polygonize(scene.model, resolution=10, budget_bytes=128 * MiB, max_work=2e7,
                          bounds=scene.bounds or _finite_bounds(scene))
    except ModelError as e:
        assert "\n" not in str(e) and str(e).strip(), repr(str(e))
        event("refused: " + str(e).split(":")[0][:40])
        return
    event("meshed")
    assert mesh.vertex_count == len(mesh.normals)


def _finite_bounds(scene):
    b = scene.model.bounds()
    return ([-2, -2, -2], [2, 2, 2]) if b is None else None


def _limits():
    """In the child: at most 2 GiB of address space and 60 s of CPU."""
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
    resource.setrlimit(resource.RLIMIT_CPU, (60, 60))


COMMANDS = st.sampled_from([
    ["check"], ["info"], ["info", "--json", "-v"], ["mesh", "--resolution", "12"],
    ["mesh", "--resolution", "12", "--ascii"], ["mesh", "--voxel-size", "1e-30"],
    ["mesh", "--resolution", "12", "--allow-empty"], ["flatten"],
])

SLOW = settings(derandomize=True, database=None, max_examples=14, deadline=timedelta(seconds=60),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])


@SLOW
@given(case=scene_texts(), command=COMMANDS, fmt=st.sampled_from(["ply", "obj"]))
def test_the_command_line_exits_0_or_2_with_one_line_under_limits(folder, case, command, fmt):
    _, text = case
    path = write_scene(folder, text)
    out_dir = folder.parent / "out"
    shutil.rmtree(out_dir, ignore_errors=True)
    out_dir.mkdir()
    out = out_dir / ("o.json" if command[0] == "flatten" else f"o.{fmt}")
    args = [command[0], str(path), *command[1:]]
    if command[0] in ("mesh", "flatten"):
        args += ["-o", str(out)]
    if command[0] == "mesh":
        args += ["--budget", "256MiB", "--max-work", "5e7"]
        if "--ascii" in args and fmt == "obj":
            args.remove("--ascii")
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env.pop("IMPLICIT_DEBUG", None)
    r = subprocess.run([sys.executable, "-m", "implicit_addon", *args], capture_output=True, text=True,
                       env=env, timeout=90, preexec_fn=_limits, errors="backslashreplace")
    assert "Traceback" not in r.stderr + r.stdout
    assert r.returncode in (0, 2), (r.returncode, r.stderr)
    event(f"exit {r.returncode}")
    if r.returncode == 2:
        lines = r.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
        assert not out.exists()
    elif command[0] in ("mesh", "flatten"):
        assert out.exists()
    assert not [p.name for p in out_dir.iterdir() if p.name.endswith(".tmp")]
