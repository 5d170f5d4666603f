"""Nodes are immutable with respect to the threshold: a Model binds a private copy.

Every registered node type, built over leaves whose field depends on the
threshold (Gaussian kernels scale with ``T``, signed-distance leaves are
``T - d``), evaluates the same in a first model after a second model at
another threshold is built over the same tree, and the second model agrees
with a model over a fresh copy of the tree.
"""

import json

import numpy as np
import pytest

from implicit_addon.field.model import Model
from implicit_addon.scene.registry import build_node, register_node_types

T1, T2 = 0.3, 0.8

GAUSS = {"type": "ball", "center": [0.2, 0.0, 0.0], "radius": 0.9, "kernel": "gaussian"}
GAUSS2 = {"type": "ball", "center": [-0.5, 0.3, 0.0], "radius": 0.7, "weight": 1.5, "kernel": "gaussian",
          "kernel_params": {"blobbiness": 2.0}}
SPHERE = {"type": "sphere", "center": [0.4, 0.0, 0.1], "radius": 0.8}
SKELETAL = {"kernel": "gaussian", "surface": "distance", "weight": 1.2}
LATTICE = [[[[x, y, z] for z in (-1.5, 0.0, 1.5)] for y in (-1.5, 0.0, 1.5)] for x in (-1.5, 0.0, 1.5)]
LATTICE[1][1][2] = [0.3, 0.2, 1.9]


def two(**extra):
    return dict(extra, children=[GAUSS, GAUSS2])


def mixed(**extra):
    return dict(extra, children=[GAUSS, SPHERE])


#: One tree per registered node type whose field reads the threshold.
TREES = {
    "ball": GAUSS,
    "balls": {"type": "balls", "centers": [[0, 0, 0], [0.8, 0, 0]], "radii": [0.6, 0.5],
              "kernel": "gaussian"},
    "ellipsoid": {"type": "ellipsoid", "center": [0, 0, 0], "radius": 0.7, "scale": [1.4, 0.8, 1],
                  "kernel": "gaussian"},
    "segment": dict(SKELETAL, type="segment", start=[-0.6, 0, 0], end=[0.6, 0, 0], radii=[0.4, 0.3]),
    "polyline": dict(SKELETAL, type="polyline", points=[[-0.6, 0, 0], [0, 0.5, 0], [0.6, 0, 0]], radius=0.3),
    "curve": dict(SKELETAL, type="curve", points=[[-0.6, 0, 0], [0, 0.5, 0], [0.6, 0, 0], [0.8, -0.4, 0]],
                  radii=[0.3, 0.35, 0.3, 0.25]),
    "ring": dict(SKELETAL, type="ring", ring_radius=0.6, radius=0.2),
    "triangle": dict(SKELETAL, type="triangle", vertices=[[-0.6, -0.4, 0], [0.6, -0.4, 0], [0, 0.6, 0]],
                     radius=0.3),
    "triangle_mesh": dict(SKELETAL, type="triangle_mesh", vertices=[[-0.6, -0.6, 0], [0.6, -0.6, 0],
                                                                      [0.6, 0.6, 0], [-0.6, 0.6, 0.2]],
                          faces=[[0, 1, 2], [0, 2, 3]], radii=[0.3, 0.3, 0.35, 0.3]),
    "rectangle": dict(SKELETAL, type="rectangle", half_size=[0.6, 0.4], radius=0.3),
    "box": dict(SKELETAL, type="box", half_size=[0.4, 0.3, 0.2], radius=0.3),
    "sphere": SPHERE,
    "torus": {"type": "torus", "major_radius": 0.8, "minor_radius": 0.3},
    "superellipsoid": {"type": "superellipsoid", "radii": [0.9, 0.6, 0.4], "e1": 0.5, "e2": 0.8},
    "quadric": {"type": "quadric", "coefficients": [1, 1, 1, 0, 0, 0, 0, 0, 0, -0.64]},
    "halfspace": {"type": "halfspace", "normal": [0, 0, 1], "offset": 0.3},
    "sum": two(type="sum"),
    "max": two(type="max"),
    "ricci": two(type="ricci", exponent=3.0),
    "super_elliptic": mixed(type="super_elliptic", radius=0.3),
    "branch": dict(type="branch", children=[GAUSS, GAUSS2, SPHERE]),
    "polynomial_blend": mixed(type="polynomial_blend", radius=0.2, n=2, b=2.0),
    "pnorm_blend": mixed(type="pnorm_blend", radius=0.2, exponent=3.0, mode="intersection"),
    "union": mixed(type="union"),
    "intersection": mixed(type="intersection"),
    "difference": mixed(type="difference"),
    "smooth_union": mixed(type="smooth_union", radius=0.2),
    "smooth_intersection": mixed(type="smooth_intersection", radius=0.2),
    "smooth_difference": mixed(type="smooth_difference", radius=0.2),
    "r_union": mixed(type="r_union"),
    "r_intersection": mixed(type="r_intersection"),
    "r_difference": mixed(type="r_difference"),
    "offset": {"type": "offset", "distance": 0.1, "children": [SPHERE]},
    "shell": {"type": "shell", "thickness": 0.1, "children": [two(type="sum")]},
    "transform": {"type": "transform", "normalize": True, "children": [SPHERE],
                  "matrix": [[1.5, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 0.8, 0], [0, 0, 0, 1]]},
    "twist": {"type": "twist", "amount": 1.2, "axis": "z", "normalize": True, "children": [SPHERE]},
    "taper": {"type": "taper", "amount": -0.3, "axis": "z", "normalize": True, "children": [SPHERE]},
    "bend": {"type": "bend", "amount": 0.6, "axis": "x", "toward": "z", "normalize": True,
             "children": [SPHERE]},
    "ffd": {"type": "ffd", "lo": [-1.5] * 3, "hi": [1.5] * 3, "points": LATTICE,
            "children": [two(type="sum")]},
    "morph": two(type="morph", factor=0.3, mode="cosine"),
}

RNG = np.random.default_rng(11)
P = RNG.uniform(-2.0, 2.0, (3000, 3))
LO = RNG.uniform(-2.0, 1.5, (50, 3))
HI = LO + RNG.uniform(0.05, 0.8, (50, 3))


def snapshot(model):
    v, g = model.evaluate(P)
    b = model.bounds()
    box = None if b is None else (b.lo.copy(), b.hi.copy())
    return v.copy(), g.copy(), model.root.interval(LO, HI), box


def assert_same(a, b):
    for x, y in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(x, y)
    assert (a[3] is None) == (b[3] is None)
    if a[3] is not None:
        np.testing.assert_array_equal(a[3][0], b[3][0])
        np.testing.assert_array_equal(a[3][1], b[3][1])


def test_every_node_type_is_covered():
    types = {t for t in register_node_types() if not t.startswith("test_")}
    assert sorted(types - set(TREES)) == []


@pytest.mark.parametrize("kind", sorted(TREES))
def test_two_models_over_one_tree_evaluate_independently(kind):
    d = json.loads(json.dumps(TREES[kind]))
    tree = build_node(d, "root")
    assert tree.type_name == kind
    alone = tree.values(P).copy()
    m1 = Model(tree, T1)
    first = snapshot(m1)
    m2 = Model(tree, T2)
    # The threshold matters for this tree (so the next assertions can fail) ...
    assert np.abs(m2.values(P) - first[0]).max() > 1e-3
    # ... and building m2 (and evaluating it) changed nothing in m1 or in the tree.
    snapshot(m2)
    assert_same(snapshot(m1), first)
    np.testing.assert_array_equal(tree.values(P), alone)
    # Each model is what a model over its own fresh tree gives.
    assert_same(snapshot(m2), snapshot(Model(build_node(d, "root"), T2)))
    assert_same(first, snapshot(Model(build_node(d, "root"), T1)))
    # The bound copy serializes like the tree (the threshold lives in the scene, not the nodes).
    assert m1.root.to_dict() == m2.root.to_dict() == tree.to_dict()


def test_smooth_union_of_sphere_and_torus_does_not_leak():
    """The report's case: m1 = Model(s, 0.5); Model(s, 0.0) must leave m1.values alone."""
    s = build_node({"type": "smooth_union", "radius": 0.3, "children": [
        {"type": "sphere", "radius": 0.5}, {"type": "torus", "major_radius": 1.0, "minor_radius": 0.25}]},
        "root")
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.7, 0.0, 0.2]])
    m1 = Model(s, 0.5)
    v = m1.values(p).copy()
    assert v[0] == pytest.approx(0.5 + 0.5)  # T - d at the sphere's center, d = -0.5
    Model(s, 0.0)
    np.testing.assert_array_equal(m1.values(p), v)


def test_binding_shares_the_element_arrays():
    """A bound copy costs a few attribute copies per node, not a copy of the balls' arrays."""
    from implicit_addon.nodes.balls import Balls

    rng = np.random.default_rng(3)
    balls = Balls(rng.uniform(-5, 5, (20000, 3)), 0.3, kernel="gaussian")
    root = Model(balls, 0.3).root
    assert root is not balls
    for name in ("centers", "radii", "weights", "colors", "materials"):
        assert getattr(root, name) is getattr(balls, name)
    assert root.kernel is not balls.kernel and root.kernel.iso == 0.3 and balls.kernel.iso == 0.5
