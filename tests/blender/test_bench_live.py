"""The live benchmark (scripts/bench_live.py) runs and its correctness gates pass: a smoke run
of every case, small. Its times are never asserted (the benchmark reports them)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_bench_live_runs_every_case_and_its_gates_pass():
    cmd = [sys.executable, os.path.join("scripts", "bench_live.py"),
           "--reps", "1", "--blobs", "12", "--adds", "4", "--steps", "3"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    lines = out.stdout.splitlines()
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| case")]
    header = next(line for line in out.stdout.splitlines() if line.startswith("| case"))
    columns = [c.strip() for c in header.strip("|").split("|")]
    cases = {}
    for line in rows:
        cells = dict(zip(columns, (c.strip() for c in line.strip("|").split("|"))))
        cases[cells["case"]] = cells
    assert len(cases) == 6, out.stdout
    assert all(c["gate"] == "PASS" for c in cases.values()), out.stdout
    adds = next(c for name, c in cases.items() if "scripted adds" in name)
    assert float(adds["ratio"]) > 0 and "mesh untouched" in adds["notes"]
    preview = next(c for name, c in cases.items() if name.startswith("preview"))
    assert "voxel" in preview["notes"]
    assert "FAILED" not in out.stdout
