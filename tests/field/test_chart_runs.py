"""Leaves registered one after another with the spherical chart share one chart range, and the
texture coordinates are the ones each leaf's own chart gives (bitwise)."""

import numpy as np

from implicit_addon.field.attributes import AttributeAccumulator, spherical_chart


def _other_chart(rest, elements):
    return np.stack([rest[:, 0] * 0.5 + elements, rest[:, 1]], axis=1)


def test_a_run_of_spherical_leaves_is_one_range_with_the_same_uvs():
    rng = np.random.default_rng(0)
    n = 5000
    acc = AttributeAccumulator(n, rest=True)
    firsts = [acc.new_elements([f"b{i}"]) for i in range(40)]
    mid = acc.new_elements(["s0", "s1", "s2"], chart=_other_chart)
    firsts += [acc.new_elements([f"c{i}"]) for i in range(10)]
    assert [(f, c) for f, c, _ in acc.charts] == [(0, 40), (40, 3), (43, 10)] and mid == 40
    acc.element = rng.integers(-1, 53, n)  # -1: no element reaches the vertex
    rest = rng.normal(size=(n, 3))
    got = acc.uvs(rest)
    want = np.empty((n, 2))
    for e in range(-1, 53):  # each vertex through its own leaf's chart, one leaf at a time
        rows = np.flatnonzero(acc.element == e)
        if 40 <= e < 43:
            want[rows] = _other_chart(rest[rows], acc.element[rows] - 40)
        else:
            want[rows] = spherical_chart(rest[rows])
    assert np.array_equal(got, want)
    # the spherical chart itself: longitude / 2 pi and latitude of the rest direction
    u, v = spherical_chart(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -2.0]])).T
    assert np.allclose(u, [0.25, 0.0]) and np.allclose(v, [0.5, 0.0])
