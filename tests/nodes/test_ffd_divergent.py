"""A free-form deformation whose Newton solve converges nowhere (issue 12 item 3).

A control point at 2^31 folds the lattice so far that no sampled point has a
pre-image: the node must give the documented answer (the child's value on the
rest box's boundary, gradient 0) instead of failing on the empty Jacobian set.
"""

import json
from pathlib import Path

import numpy as np

from implicit_addon.meshing.meshio import is_closed
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.nodes.balls import Ball
from implicit_addon.nodes.warps.ffd import FreeFormDeformation
from implicit_addon.nodes.warps.lattice_inverse import inverse_jacobians, solve
from implicit_addon.scene.readers import read_scene

FIXTURE = Path(__file__).parents[1] / "fixtures" / "hostile" / "ffd_diverging.json"


def diverging():
    g = np.stack(np.meshgrid(*[np.linspace(0.0, 1.0, 2)] * 3, indexing="ij"), -1)
    g[0, 0, 0] = 2.0**31
    return FreeFormDeformation(Ball(center=(0, 0, 0), radius=0.5), (0, 0, 0), (1, 1, 1), g)


def test_no_point_converges_and_evaluate_still_answers():
    f = diverging()
    p = np.random.default_rng(0).uniform(-0.5, 1.5, (50, 3))
    _, conv = solve(f.lattice, p)
    assert not conv.any()  # the case of the report: nothing converges
    v, g = f.evaluate(p)
    np.testing.assert_allclose(v, f.values(p), rtol=1e-12, atol=1e-15)
    inside = f.lattice.box.contains(p)
    assert inside.any() and np.all(g[inside] == 0.0)  # no pre-image: no derivative
    # outside the rest box the point is its own pre-image: the child's field itself
    np.testing.assert_allclose(v[~inside], f.child.values(p[~inside]))


def test_inverse_jacobians_of_a_flat_lattice_are_zero():
    # every control point at z = 0: dX/ds is singular everywhere
    g = np.stack(np.meshgrid(*[np.linspace(0.0, 1.0, 2)] * 3, indexing="ij"), -1)
    g[..., 2] = 0.0
    f = FreeFormDeformation(Ball(), (0, 0, 0), (1, 1, 1), g)
    s = np.random.default_rng(1).uniform(0, 1, (10, 3))
    assert np.all(inverse_jacobians(f.lattice, s) == 0.0)
    assert inverse_jacobians(f.lattice, np.zeros((0, 3))).shape == (0, 3, 3)
    # a regular lattice: the exact inverse, diag(size) (dX/ds)^-1 = identity for the undeformed box
    f = FreeFormDeformation(Ball(), (0, 0, 0), (2, 2, 2), shape=(3, 3, 3))
    np.testing.assert_allclose(inverse_jacobians(f.lattice, s), np.broadcast_to(np.eye(3), (10, 3, 3)),
                               atol=1e-12)


def test_the_fixture_meshes_to_a_closed_surface():
    scene = read_scene(FIXTURE)
    assert json.loads(FIXTURE.read_text())["root"]["points"][0][0][0] == [2**31] * 3
    mesh = polygonize(scene.model, resolution=8, bounds=scene.bounds)
    assert mesh.face_count > 0 and is_closed(mesh.faces)
    assert np.all(np.isfinite(mesh.normals))
