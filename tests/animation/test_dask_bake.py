"""Bakes on a Dask cluster (issue 15 item 3): a real ``distributed.LocalCluster`` of 2 worker processes.

One worker is killed mid-bake (``os._exit`` from the frame hook, once, keyed
by a marker file); Dask reschedules its chunk and the cache comes out valid
and byte-identical to a local bake.
"""

import functools
import os
import sys

import cloudpickle
import distributed  # an optional CLI dependency (scripts/requirements-dev.txt)
import pytest
from test_bake import SETTINGS, main, moving_scene, write_scene
from test_cache_integrity import FORMATS

from implicit_addon.animation.bake import Cache, bake


def die_once(marker, frame):
    """Kill the worker process the first time any worker reaches frame 3."""
    if frame == 3 and not os.path.exists(marker):
        with open(marker, "w") as fh:
            fh.write(str(os.getpid()))
        os._exit(1)


@pytest.fixture(scope="module")
def cluster():
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import this test
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  memory_limit="1GiB", silence_logs=40) as c:
        with distributed.Client(c) as client:
            yield c, client


def files_of(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in d.rglob("*") if p.is_file()}


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_killed_worker_is_retried_and_the_cache_equals_a_local_bake(cluster, tmp_path, fmt):
    _, client = cluster
    local = bake(moving_scene(), tmp_path / "local", frames="1-4", settings=SETTINGS, frame_format=fmt)
    marker = tmp_path / "killed"
    seen = []
    pids_before = set(client.run(os.getpid).values())
    cache = bake(moving_scene(), tmp_path / "dask", frames="1-4", settings=SETTINGS, frame_format=fmt,
                 scheduler=client, chunk_size=2, before_frame=functools.partial(die_once, str(marker)),
                 progress=lambda e: seen.append(e["frame"]))
    assert marker.exists() and int(marker.read_text()) in pids_before  # a worker really died
    assert sorted(seen) == [1, 2, 3, 4]  # progress per frame, each frame once
    assert cache.problems(range(1, 5)) == {}
    assert files_of(tmp_path / "dask") == files_of(local.directory)


def test_the_cli_bakes_on_a_scheduler_address(cluster, tmp_path, capsys):
    c, _ = cluster
    scene = write_scene(tmp_path, moving_scene())
    out = tmp_path / "c"
    assert main([str(scene), "-o", str(out), "--frames", "1-3", "--voxel-size", "0.12",
                 "--scheduler", c.scheduler_address]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sorted(line.split(":")[0] for line in lines if line.startswith("frame ")) == [
        "frame 1", "frame 2", "frame 3"]
    assert Cache(out).problems(range(1, 4)) == {}
    ref = bake(moving_scene(), tmp_path / "ref", frames="1-3", settings=SETTINGS)
    assert files_of(out) == files_of(ref.directory)


def test_without_dask_the_scheduler_option_is_one_clear_line(tmp_path, capsys, monkeypatch):
    scene = write_scene(tmp_path, moving_scene())
    monkeypatch.setitem(sys.modules, "distributed", None)  # "import distributed" fails
    out = tmp_path / "c"
    assert main([str(scene), "-o", str(out), "--frames", "1", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err == ('error: scheduler: baking on a Dask cluster needs the dask[distributed] package '
                   '(pip install "dask[distributed]")\n')
    assert not out.exists()
