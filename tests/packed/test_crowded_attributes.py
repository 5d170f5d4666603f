"""Colors of crowded point blobs (dense particles): both attribute paths give the blend itself.

A block holding more than ``MAX_BLOCK_RANKS`` balls takes the pointwise path (a spatial query per
vertex) instead of every ball of the block at every vertex; either way a vertex's color is
``sum_i v_i c_i / sum_i v_i`` over the balls' positive fields ``v_i = w_i k(|p - c_i| / R_i)``,
computed here by brute force over all balls.
"""

import numpy as np
import pytest

from implicit_addon.field.model import Model
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.nodes.balls import Balls
from implicit_addon.packed import points

RNG_SEED = 31


@pytest.mark.parametrize("ranks", [0, 10**9])  # pointwise everywhere, block pairs everywhere
def test_colors_of_crowded_balls_are_the_field_weighted_blend(ranks, rng, monkeypatch):
    monkeypatch.setattr(points, "MAX_BLOCK_RANKS", ranks)
    n = 400
    centers = rng.uniform(-1, 1, (n, 3)) * [2.0, 2.0, 0.5]
    radii = rng.uniform(0.3, 0.5, n)
    colors = np.where(rng.uniform(size=(n, 1)) < 0.5, [1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0])
    model = Model(Balls(centers, radii, colors=colors), 0.5)
    mesh = polygonize(model, resolution=40, attributes=["color"])
    v = mesh.vertices
    assert len(v) > 1000
    kernel = model.root.kernel
    field = np.zeros((len(v), n))
    for s in range(0, len(v), 2000):  # brute force: every ball at every vertex
        d = np.linalg.norm(v[s:s + 2000, None, :] - centers[None], axis=2) / radii[None]
        field[s:s + 2000] = np.maximum(kernel.value(d.ravel()).reshape(d.shape), 0.0)
    want = field @ colors / field.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(mesh.vertex_attributes["color"], want, atol=1e-9)
