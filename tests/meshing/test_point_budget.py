"""The point path's memory budget: many blobs are refused with one clear line before their working
arrays are allocated (polygonize and the re-mesher alike); what fits is meshed."""

import numpy as np
import pytest

from implicit_addon import Model
from implicit_addon.errors import BudgetError
from implicit_addon.meshing import polygonize as P
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.nodes.balls import Balls
from implicit_addon.nodes.blends import Sum


def slab(rng, n):
    c = rng.uniform((-10, -10, -2), (10, 10, 2), (n, 3))
    return c, rng.uniform(1.0, 2.0, n) * (1600.0 / n) ** (1 / 3)


def test_the_pair_bound_counts_the_blocks_each_box_spans():
    # one ball of support radius 1 at the origin on blocks of side 1: its box [-1, 1]^3 spans
    # the blocks [-1, 0), [0, 1), [1, 2) per axis (the upper side 1.0 lies on the third)
    balls = Balls([[0.0, 0.0, 0.0], [10.5, 0.5, 0.5]], [1.0, 0.2], kernel="blender")
    el = balls.packed_elements()
    assert el.kernel.support == 1.0
    assert el.block_pair_bound(1.0) == 27 + 1


def _forbid(monkeypatch, name, calls):
    def refuse(*args, **kwargs):
        calls.append(name)
        raise AssertionError(f"Lattice.{name} ran before the refusal")

    monkeypatch.setattr(P.Lattice, name, refuse)


def test_many_blobs_are_refused_before_the_culling_pass(rng, monkeypatch):
    c, r = slab(rng, 20000)
    model = Model(Sum([Balls(c[:10000], r[:10000]), Balls(c[10000:], r[10000:])]), 0.6)
    calls = []
    _forbid(monkeypatch, "cull", calls)
    for mesh in (P.polygonize, Remesher().polygonize):
        with pytest.raises(BudgetError) as e:
            mesh(model, resolution=64, budget_bytes=20000 * P.BYTES_PER_BLOB - 1)
        msg = str(e.value)
        assert "20000 point blobs" in msg and "budget" in msg and "\n" not in msg
    assert not calls


def test_block_blob_pairs_are_refused_before_sampling(rng, monkeypatch):
    c, r = slab(rng, 100000)
    model = Model(Balls(c, r), 0.6)
    h = 20.0 / 64
    active = P.polygonize(model, voxel_size=h).stats["active_blocks"]
    pairs = model.root.packed_elements().block_pair_bound(8 * h, active)
    assert pairs > 100000  # most blobs reach more than one block
    need = 100000 * P.BYTES_PER_BLOB + P.BYTES_PER_PAIR * pairs
    calls = []
    _forbid(monkeypatch, "sample", calls)
    for mesh in (P.polygonize, Remesher().polygonize):
        with pytest.raises(BudgetError) as e:
            mesh(model, voxel_size=h, budget_bytes=int(need) - 1)
        assert "block-blob pairs" in str(e.value)
    assert not calls
    monkeypatch.undo()
    assert len(P.polygonize(model, voxel_size=h, budget_bytes=int(need) + 1).vertices) > 1000


def test_ellipsoids_count_their_stretched_boxes():
    m = np.diag([4.0, 1.0, 1.0, 1.0])  # each ball stretched 4x along x
    plain = Balls([[0.0, 0.0, 0.0]], [1.0]).packed_elements()
    long = Balls([[0.0, 0.0, 0.0]], [1.0], matrices=[m]).packed_elements()
    # [-1, 1] on blocks of side 0.5: the blocks -2 .. 2 (the upper side lies on block 2)
    assert plain.block_pair_bound(0.5) == 5 ** 3
    assert long.block_pair_bound(0.5) == 17 * 5 * 5  # [-4, 4] along x: blocks -8 .. 8
