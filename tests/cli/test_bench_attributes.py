"""``bench --attributes`` runs and fills every column (a smoke run, not a timing).

The drag columns also check that the pass-through modifier leaves the
evaluated mesh as written (the bench stops with an error otherwise).
"""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.parametrize("blender", [True, False])
def test_attribute_bench_prints_every_column(blender):
    if blender:
        pytest.importorskip("bpy")
    args = ["--attributes", "--balls", "10", "--res", "16", "--reps", "1", "--no-skeleton"]
    cmd = ([sys.executable, os.path.join(ROOT, "scripts", "bench.py"), *args] if blender
           else [sys.executable, "-m", "implicit_addon", "bench", *args, "--no-blender"])
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    header = [c.strip() for c in lines[1].strip("|").split("|")]
    rows = [line for line in lines if line.startswith("| 10 balls")]
    assert len(rows) == 1, out.stdout
    row = dict(zip(header, (c.strip() for c in rows[0].strip("|").split("|"))))
    for col in ("none ms", "color ms", "color+rest ms"):
        assert float(row[col]) > 0
    blender_cols = ("write color ms", "write color+rest ms", "drag plain ms", "drag marker ms",
                    "eval plain ms", "eval marker ms")
    for col in blender_cols:
        assert (float(row[col]) > 0) if blender else row[col] == "—"
