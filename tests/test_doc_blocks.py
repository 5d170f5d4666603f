"""Every code block of the docs runs as the docs say to run it.

``python`` blocks run as saved scripts and ``sh`` blocks line by line with bash, from a
folder that looks like the checkout's root to them (``docs/``, ``scripts/`` and ``.venv``
linked in, ``PYTHONPATH`` = the checkout, ``python`` = the venv's), so what they write lands
there and never in the checkout. Blocks with no language are output samples and command
synopses, shown, not run. The few runnable blocks that need more than that are run by the
test named for them in :data:`RUN_ELSEWHERE`, and this test checks those exist.
"""

import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = ["README.md"] + sorted(os.path.join("docs", f) for f in os.listdir(os.path.join(ROOT, "docs"))
                               if f.endswith(".md"))
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)

#: (page, first line of the block) -> the test that runs it its own way.
RUN_ELSEWHERE = {
    ("README.md", "./scripts/demo.sh"): "tests/test_demo.py",  # the main job, run small
    ("README.md", "./scripts/test.sh"): ".ci/run",  # this very suite
    ("docs/blender-scripting.md", "import math"): "tests/blender/test_scripting_doc.py",  # needs bpy
    # needs bpy and the model of the page's first block
    ("docs/blender-scripting.md", 'me = bpy.data.meshes.new("Blobs")'): "tests/blender/test_scripting_doc.py",
    # the whole benchmark takes about 20 minutes: its command runs small cases there
    ("docs/performance.md", "python scripts/bench.py            # everything (about 20 minutes on 2 cores)"):
        "tests/cli/test_bench.py",
}


def blocks():
    out = []
    for page in PAGES:
        text = open(os.path.join(ROOT, page), encoding="utf-8").read()
        for lang, body in FENCE.findall(text):
            if lang in ("python", "sh"):
                out.append(pytest.param(page, lang, body, id=f"{page}:{body.splitlines()[0][:40]}"))
    return out


def _checkout_like(tmp_path):
    """A folder where the blocks' relative paths resolve as in the checkout's root."""
    for name in ("docs", "scripts", ".venv"):
        os.symlink(os.path.join(ROOT, name), tmp_path / name)
    bin_dir = os.path.dirname(sys.executable)
    return dict(os.environ, PYTHONPATH=ROOT, PATH=bin_dir + os.pathsep + os.environ.get("PATH", ""))


@pytest.mark.parametrize("page, lang, body", blocks())
def test_block_runs(page, lang, body, tmp_path):
    first = body.splitlines()[0]
    elsewhere = RUN_ELSEWHERE.get((page, first))
    if elsewhere:
        assert os.path.exists(os.path.join(ROOT, elsewhere)), f"{page}: {first!r} is run by {elsewhere}: gone"
        return
    env = _checkout_like(tmp_path)
    if lang == "python":
        script = tmp_path / "block.py"
        script.write_text(body, encoding="utf-8")
        cmd = [sys.executable, script.name]
    else:
        cmd = ["bash", "-euo", "pipefail", "-c", body]
    run = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"{page}: block {first!r} failed:\n{run.stdout[-1500:]}\n{run.stderr[-3000:]}"


def test_every_runnable_block_is_found():
    """The fence pattern finds the blocks (a broken pattern would make the test above vacuous)."""
    found = {(p.values[0], p.values[2].splitlines()[0]) for p in blocks()}
    assert set(RUN_ELSEWHERE) <= found
    assert sum(1 for p in blocks() if p.values[1] == "python") >= 4
