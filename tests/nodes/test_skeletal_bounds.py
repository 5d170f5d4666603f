"""The skeletal bounds as pure functions, against closed forms and sampled fields."""

import numpy as np
import pytest

from implicit_addon import Model, Polyline, Segment
from implicit_addon.field.bounds import Box
from implicit_addon.field.kernels import make_kernel
from implicit_addon.nodes.skeletal_bounds import (
    distance_growth,
    distance_lipschitz,
    nearest_elements,
    refine_box,
)

RNG_SEED = 7


def test_distance_growth_is_the_capsule_radius():
    # Blender's kernel k(s) = (1 - s^2)^3: w k(r / R) = T at r = R sqrt(1 - (T / w)^(1/3)).
    k = make_kernel("blender")
    R, w, T = np.array([0.5, 2.0]), 1.5, 0.6
    np.testing.assert_allclose(distance_growth(w, k, R, T), R * np.sqrt(1 - (T / w) ** (1 / 3)), rtol=1e-12)
    assert distance_growth(w, k, R, w * k.peak) is None  # the field never exceeds its peak


def test_distance_lipschitz_is_tight_for_a_uniform_radius():
    # |grad (d / R)| = 1 / R exactly: the bound is w max|k'| / R, reached along a radial line.
    R, w = 0.8, 2.0
    seg = Model(Segment([0, 0, 0], [1, 0, 0], radius=R, weight=w), threshold=0.5).root
    k = seg.kernel  # calibrated to the threshold
    bound = distance_lipschitz(w, k, np.array([R]), np.array([R]), np.zeros(1))
    assert bound == pytest.approx(w * k.max_slope / R, rel=1e-12)
    assert seg.lipschitz() == pytest.approx(bound, rel=1e-12)
    r = np.linspace(0, R, 20001)
    _, g = seg.evaluate(np.stack([np.full_like(r, 0.5), r, np.zeros_like(r)], axis=1))
    sampled = np.linalg.norm(g, axis=1).max()
    assert sampled <= bound * (1 + 1e-9)
    assert sampled > 0.95 * bound  # tight: max|k'| itself is bounded with a small margin


def test_convolution_bounds_hold_the_level_set(rng):
    # A bent convolution polyline: every sample outside its box at the level reads below it.
    leaf = Model(Polyline([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]], radius=[0.3, 0.5, 0.4, 0.6],
                          surface="convolution"), threshold=0.4).root
    level = 0.4
    box = leaf.bounds(level)
    p = rng.uniform(-2, 3, (200000, 3))
    outside = ~np.all((p >= box.lo) & (p <= box.hi), axis=1)
    assert outside.sum() > 100000
    assert leaf.values(p[outside]).max() <= level
    inside = leaf.values(p[~outside])
    assert inside.max() > level  # the box is not empty


def _ball_interval(lo, hi):
    """Exact interval of f(p) = 1 - |p|^2 over boxes: its max at the point nearest the origin."""
    near = np.clip(0.0, lo, hi)
    far = np.where(np.abs(lo) > np.abs(hi), lo, hi)
    return 1 - (far ** 2).sum(axis=1), 1 - (near ** 2).sum(axis=1)


def test_refine_box_keeps_the_level_set_and_shrinks_to_it():
    # {1 - |p|^2 > 0.75} is the ball of radius 0.5; cells of 8/8/4 = 0.25 after two rounds.
    box = refine_box(_ball_interval, Box(np.full(3, -4.0), np.full(3, 4.0)), 0.75)
    assert np.all(box.lo <= -0.5) and np.all(box.hi >= 0.5)
    assert np.all(box.lo >= -0.5 - 0.25) and np.all(box.hi <= 0.5 + 0.25)
    assert refine_box(_ball_interval, Box(np.full(3, -4.0), np.full(3, 4.0)), 1.5).is_empty


def test_nearest_elements_matches_brute_force(rng):
    # Elements are balls (center, R) with support boxes of half-size 2 R; d / R by hand.
    centers = rng.uniform(-3, 3, (40, 3))
    R = rng.uniform(0.2, 0.6, 40)
    slo, shi = centers - 2 * R[:, None], centers + 2 * R[:, None]

    def normalized(p, e):
        return np.linalg.norm(p - centers[e], axis=1) / R[e]

    p = np.concatenate([rng.uniform(-3, 3, (3000, 3)), [[50.0, 50.0, 50.0]]])  # the last outside every box
    got = nearest_elements(p, slo, shi, normalized)
    s = np.linalg.norm(p[:, None] - centers[None], axis=2) / R[None]
    inside = np.any(np.all((p[:, None] >= slo[None]) & (p[:, None] <= shi[None]), axis=2), axis=1)
    # In some box: the nearest among the boxes holding the point; outside all: the nearest of all.
    masked = np.where(np.all((p[:, None] >= slo[None]) & (p[:, None] <= shi[None]), axis=2), s, np.inf)
    want = np.where(inside, masked.argmin(axis=1), s.argmin(axis=1))
    np.testing.assert_array_equal(got, want)
    assert not inside[-1] and got[-1] == s[-1].argmin()
