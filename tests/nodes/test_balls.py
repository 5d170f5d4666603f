"""Balls: analytic surface radii, gradients, ellipsoids, subtraction, culling, scene dicts."""

import numpy as np
import pytest

from implicit_addon import Model, ModelError
from implicit_addon.field.attributes import AttributeAccumulator
from implicit_addon.field.kernels import KERNELS, make_kernel
from implicit_addon.nodes.balls import Ball, Balls, Ellipsoid, quaternion_matrix
from implicit_addon.scene.registry import build_node

T = 0.5


def radial_root(model, direction, r_max):
    """Surface radius along ``direction`` found from the *sampled* field (bisection)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    r = np.linspace(0, r_max, 4001)
    v = model.values(r[:, None] * d) - model.threshold
    i = int(np.argmax(v < 0))  # first outside sample
    lo, hi = r[i - 1], r[i]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if model.values(mid * d[None]) [0] > model.threshold:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("name", sorted(KERNELS))
def test_lone_ball_surface_radius_every_kernel(name):
    R, w = 1.7, 1.3
    model = Model(Balls([[0.3, -0.2, 0.5]], [R], [w], kernel=name), threshold=T)
    k = model.root.kernel
    # closed forms where they exist (independent of Kernel.inverse's code path)
    y = T / w

    def root_in_unit(coeffs):
        r = np.roots(coeffs)
        r = r[np.abs(r.imag) < 1e-12].real
        return r[(r >= 0) & (r <= 1)][0]

    def root_in_half(coeffs):
        r = np.roots(coeffs)
        r = r[np.abs(r.imag) < 1e-12].real
        return r[(r >= 0) & (r <= 0.5)][0]

    closed = {
        "blender": lambda: np.sqrt(1 - y ** (1 / 3)),
        "nishimura": lambda: np.sqrt((1 - y) / 3) if y >= 2 / 3 else 1 - np.sqrt(y / 1.5),
        "gaussian": lambda: np.sqrt(1 + np.log(w) / k.blobbiness),
        "inverse_power": lambda: (1 / y - 1) ** (1 / k.exponent),
        "cauchy": lambda: np.sqrt(np.sqrt(1 / y) - 1),
        "cubic": lambda: root_in_unit([2, -3, 0, 1 - y]),
        "wyvill": lambda: np.sqrt(root_in_unit([-4 / 9, 17 / 9, -22 / 9, 1 - y])),
        # inner piece 1 - 6 s^2 + 6 s^3 on [0, 1/2] (k(1/2) = 1/4), outer 2 (1 - s)^3
        "bspline": lambda: (root_in_half([6, -6, 0, 1 - y]) if y >= 0.25 else 1 - (y / 2) ** (1 / 3)),
        "sixth_order": lambda: np.sqrt(root_in_unit([-3, 8, -6, 0, 1 - y])),
    }[name]()
    expect = R * closed
    for direction in ([1, 0, 0], [0, -1, 0], [1, 1, 1]):
        got = radial_root(
            Model(Balls([[0, 0, 0]], [R], [w], kernel=name), threshold=T), direction, R * k.support
        )
        assert got == pytest.approx(expect, rel=1e-6)
    # tight bounds: exactly the analytic radius around the center
    b = model.root.bounds(T)
    np.testing.assert_allclose(b.hi - b.lo, 2 * expect, rtol=1e-9)


def test_wyvill_half_value_at_half_radius():
    m = Model(Balls([[0, 0, 0]], [2.0], kernel="wyvill"), threshold=T)
    assert m.values([[1.0, 0, 0]])[0] == pytest.approx(0.5, abs=1e-12)
    assert m.values([[2.0, 0, 0]])[0] == 0.0


def test_gaussian_surface_at_radius():
    for blob in (0.5, 1.0, 4.0):
        m = Model(Balls([[1, 2, 3]], [0.8], kernel=make_kernel("gaussian", blobbiness=blob)), threshold=0.3)
        assert m.values([[1.8, 2, 3]])[0] == pytest.approx(0.3, rel=1e-12)


def random_balls(seed=0, ellipsoids=False, kernel="blender"):
    rng = np.random.default_rng(seed)
    m = 12
    mats = None
    if ellipsoids:
        mats = np.array([quaternion_matrix(rng.normal(size=4)) * rng.uniform(0.5, 2, 3) for _ in range(m)])
    return Balls(rng.uniform(-1, 1, (m, 3)), rng.uniform(0.5, 1.2, m), rng.uniform(-0.5, 2, m), mats, kernel)


@pytest.mark.parametrize("ellipsoids", [False, True])
@pytest.mark.parametrize("kernel", ["blender", "wyvill", "gaussian", "cauchy", "nishimura"])
def test_gradient_matches_central_differences(ellipsoids, kernel):
    model = Model(random_balls(1, ellipsoids, kernel), threshold=T)
    p = np.random.default_rng(2).uniform(-1.5, 1.5, (300, 3))
    v, g = model.evaluate(p)
    np.testing.assert_allclose(v, model.values(p))
    h = 1e-6
    fd = np.stack([(model.values(p + h * e) - model.values(p - h * e)) / (2 * h) for e in np.eye(3)], 1)
    np.testing.assert_allclose(g, fd, atol=1e-5 * max(1, np.abs(fd).max()))
    assert np.abs(g).max() > 0.1


def test_ellipsoid_classification():
    q = quaternion_matrix([np.cos(0.3), 0, 0, np.sin(0.3)])  # 0.6 rad about z
    e = Ellipsoid(center=[1, 0, 0], radius=1.0, scale=[3, 1, 0.5], rotation=[np.cos(0.3), 0, 0, np.sin(0.3)])
    model = Model(e, threshold=T)
    rho = np.sqrt(1 - T ** (1 / 3))  # unit-weight blender kernel surface, in the ball's own metric
    axes = q * np.array([3, 1, 0.5])  # columns: semi-axis directions * lengths
    c = np.array([1.0, 0, 0])
    for j in range(3):
        for sign in (1, -1):
            assert model.classify(c + sign * 0.98 * rho * axes[:, j])[0] == 1
            assert model.classify(c + sign * 1.02 * rho * axes[:, j])[0] == -1
    # bounds are tight: the support of the ellipsoid, mapped to the world
    b = model.root.bounds(T)
    half = rho * np.linalg.norm(axes, axis=1)
    np.testing.assert_allclose(b.hi - c, half, rtol=1e-9)


def test_negative_ball_subtracts():
    model = Model(Balls([[0, 0, 0], [0.9, 0, 0]], [1.5, 0.8], [1.0, -1.0]), threshold=T)
    assert model.classify([[-0.5, 0, 0]])[0] == 1
    assert model.classify([[0.5, 0, 0]])[0] == -1  # inside the lone positive ball, carved away
    lone = Model(Balls([[0, 0, 0]], [1.5], [1.0]), threshold=T)
    assert lone.classify([[0.5, 0, 0]])[0] == 1


def test_blended_bounds_hold_the_sum():
    # two balls whose sum exceeds T between them where neither does alone
    model = Model(Balls([[-0.3, 0, 0], [0.3, 0, 0]], [1.0, 1.0], [0.45, 0.45]), threshold=T)
    assert model.values([[0.0, 0, 0]])[0] > T  # inside only because of blending
    b = model.bounds()
    assert not b.is_empty and b.contains(np.array([[0.0, 0, 0]]))[0]
    rng = np.random.default_rng(0)
    p = rng.uniform(-2, 2, (20000, 3))
    inside = model.values(p) > T
    assert inside.any() and b.contains(p[inside]).all()


def test_interval_is_conservative_and_tight_for_spheres():
    for ell in (False, True):
        model = Model(random_balls(3, ell), threshold=T)
        rng = np.random.default_rng(4)
        lo = rng.uniform(-2, 2, (200, 3))
        hi = lo + rng.uniform(0.01, 0.4, (200, 3))
        fmin, fmax = model.root.interval(lo, hi)
        for i in range(0, 200, 7):
            p = lo[i] + rng.uniform(0, 1, (400, 3)) * (hi[i] - lo[i])
            v = model.values(p)
            assert fmin[i] - 1e-12 <= v.min() and v.max() <= fmax[i] + 1e-12
    one = Model(Balls([[0, 0, 0]], [1.0]), threshold=T)
    fmin, fmax = one.root.interval(np.array([[0.5, -0.1, -0.1]]), np.array([[0.6, 0.1, 0.1]]))
    assert fmax[0] == pytest.approx((1 - 0.25) ** 3) and fmin[0] == pytest.approx((1 - 0.38) ** 3)


def test_block_values_match_values():
    for ell in (False, True):
        for kernel in ("blender", "cauchy"):
            model = Model(random_balls(5, ell, kernel), threshold=T)
            n, h = 5, 0.13
            # origins on the polygonizer's lattice h * (g + 1/2)
            origins = h * (np.array([[-8, -4, 0], [2, 1, -2], [40, 40, 40]]) + 0.5)
            got = model.root.block_values(origins, h, n, dtype=np.float64)
            idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
            for b, o in enumerate(origins):
                ref = model.values(o + h * idx).reshape(n, n, n)
                np.testing.assert_allclose(got[b], ref, atol=1e-9)
            assert np.abs(got).max() > 0.1


def test_block_values_bitwise_equal_on_shared_faces():
    model = Model(random_balls(8, True), threshold=T)
    h, c = 0.037, 8
    g = np.array([[i, j, k] for i in range(-3, 3) for j in range(-3, 3) for k in range(-3, 3)])
    vals = model.root.block_values(h * (g * c + 0.5), h, c + 1)
    at = {tuple(x): i for i, x in enumerate(g.tolist())}
    checked = 0
    for i, x in enumerate(g.tolist()):
        j = at.get((x[0] + 1, x[1], x[2]))
        if j is not None:
            assert np.array_equal(vals[i, -1], vals[j, 0])
            checked += np.count_nonzero(vals[i, -1])
    assert checked > 100


def test_attributes_per_ball():
    b = Balls([[0, 0, 0], [3, 0, 0]], [1.0, 1.0], colors=[[1, 0, 0, 1], [0, 0, 1, 1]], materials=[2, 5],
              names=["red", "blue"])
    b = Model(b, T).root
    acc = AttributeAccumulator(3)
    b.accumulate_attributes(np.array([[0.1, 0, 0], [2.9, 0, 0], [10, 0, 0]]), acc)
    assert acc.element.tolist() == [0, 1, -1] and acc.material[:2].tolist() == [2, 5]
    np.testing.assert_allclose(acc.colors()[:2], [[1, 0, 0, 1], [0, 0, 1, 1]])
    assert [acc.names[i] for i in acc.element[:2]] == ["red", "blue"]


def test_scene_round_trip_and_types():
    rng = np.random.default_rng(0)
    mats = np.array([quaternion_matrix(rng.normal(size=4)) * rng.uniform(0.5, 2, 3) for _ in range(4)])
    b = Balls(rng.uniform(-1, 1, (4, 3)), [0.5, 0.6, 0.7, 0.8], [1, -1, 2, 1], mats, "gaussian",
              colors=rng.uniform(0, 1, (4, 4)), materials=[0, 1, 2, 3], names=list("abcd"))
    for node in (b, Ball([1, 2, 3], 0.5, 2.0, kernel="wyvill", color=(1, 0, 0, 1), name="x"),
                 Ellipsoid([0, 1, 0], 1.0, [2, 1, 1], [1, 0, 0.3, 0], weight=1.5)):
        d = node.to_dict()
        again = build_node(d, "root")
        assert type(again) is type(node)
        p = rng.uniform(-2, 2, (100, 3))
        np.testing.assert_allclose(Model(again, T).values(p), Model(node, T).values(p))
        assert again.to_dict() == d


@pytest.mark.parametrize(
    "d, path",
    [
        ({"type": "balls", "centers": [[0, 0, 0], [1, 0, 0]], "radii": [1, -1]},
         "root.radii[1]: must be > 0"),
        ({"type": "balls", "centers": [[0, 0, 0], [1, 0, "x"]], "radii": 1}, "root.centers"),
        ({"type": "balls", "centers": [[0, 0, 0]], "radii": [float("nan")]}, "root.radii[0]: must be finite"),
        ({"type": "balls", "centers": [[0, 0, 0]]}, "root.radii: missing"),
        ({"type": "balls", "centers": [[0, 0, 0]], "radii": 1, "kernel": "nope"},
         "root.kernel: must be one of"),
        ({"type": "balls", "centers": [[0, 0, 0]], "radii": 1, "kernel": "gaussian",
          "kernel_params": {"blobbiness": -1}}, "root.kernel_params: blobbiness must be > 0"),
        ({"type": "balls", "centers": [[0, 0, 0]] * 2, "radii": 1, "matrices": [np.eye(3).tolist(),
          np.zeros((3, 3)).tolist()]}, "root.matrices[1]: must be invertible"),
        ({"type": "balls", "centers": [[0, 0, 0]], "radii": 1, "colors": [[1, 0]]}, "root.colors"),
        ({"type": "balls", "centers": [[0, 0, 0]], "radii": 1, "radius": 1}, "root.radius: unknown field"),
        ({"type": "ball", "radius": 0}, "root.radius: must be > 0"),
        ({"type": "ellipsoid", "scale": [1, 0, 1]}, "root.scale[1]: must be > 0"),
        ({"type": "ellipsoid", "rotation": [0, 0, 0, 0]}, "root.rotation: must be a non-zero quaternion"),
    ],
)
def test_bad_input_names_the_path(d, path):
    with pytest.raises(ModelError) as e:
        build_node(d, "root")
    assert str(e.value).startswith(path)


def test_node_name_round_trip_and_describe():
    d = {"type": "balls", "centers": [[0, 0, 0], [1, 0, 0]], "radii": 1, "name": "cluster"}
    node = build_node(d, "root")
    assert node.name == "cluster" and node.to_dict()["name"] == "cluster"
    assert "cluster" in node.describe() and "2 balls" in node.describe()
    assert "1 balls" not in Ball(radius=2.0).describe()
    with pytest.raises(ModelError, match="root.name"):
        build_node(dict(d, name=5), "root")


def test_evaluate_in_blocks_equals_evaluate():
    model = Model(random_balls(12, False), threshold=T)
    h, c = 0.05, 8
    g = np.array([[i, j, k] for i in range(-4, 4) for j in range(-4, 4) for k in range(-4, 4)])
    origins = h * (g * c + 0.5)
    model.root.block_values(origins, h, c + 1)
    rng = np.random.default_rng(0)
    pb = rng.integers(0, len(g), 3000)
    p = origins[pb] + rng.uniform(0, c * h, (3000, 3))
    v, grad = model.root.evaluate_in_blocks(p, pb, origins, h, c + 1)
    v0, g0 = model.evaluate(p)
    np.testing.assert_allclose(v, v0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(grad, g0, rtol=0, atol=1e-12)
    assert np.abs(v).max() > 0.1


@pytest.mark.parametrize("kind", ["ball", "ellipsoid"])
def test_bad_transform_is_reported_once_with_its_path(kind):
    from implicit_addon.errors import ModelError
    from implicit_addon.scene.registry import build_node

    bad = [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    with pytest.raises(ModelError) as e:
        build_node({"type": kind, "transform": bad}, "root.children[0]")
    assert str(e.value) == "root.children[0].transform: must be invertible (zero scale?)"
