"""Coordinates that stick: ``rest_position`` and ``uv`` against their analytic definitions.

A texture looked up in ``rest_position`` must follow the sources: a ball that
translates or turns keeps each surface point's rest coordinates, a segment's
chart is the angle around and the distance along its axis, a warp's children
see the un-warped position, and merging blobs blend continuously.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from implicit_addon import Model, ModelError
from implicit_addon.field.attributes import spherical_chart
from implicit_addon.meshing import analysis as A
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.meshing.remesh import Remesher
from implicit_addon.meshing.vertex_data import DEFAULT_ATTRIBUTES, attribute_set
from implicit_addon.nodes.balls import Ball, Balls, Ellipsoid, quaternion_matrix
from implicit_addon.nodes.blends import Sum
from implicit_addon.nodes.skeletons import BoxSkeleton, Polyline, Segment, Triangle
from implicit_addon.nodes.warps.axis import Twist
from implicit_addon.scene.readers import scene_from_dict

T = 0.5
RHO = np.sqrt(1 - T ** (1 / 3))  # unit-stiffness blender ball: surface at RHO * R
H = 0.04


def rest_of(mesh):
    return mesh.vertex_attributes["rest_position"], mesh.vertex_attributes["uv"]


def translate(x):
    m = np.eye(4)
    m[:3, 3] = x
    return m


def test_translating_ball_keeps_every_vertex_rest_position():
    """Rest = vertex - center exactly, and the rest surface is the same sphere at every frame."""
    path = [(0.0, 0.0, 0.0), (0.013, 0.2, -0.07), (0.517, 0.333, 0.111)]  # off-lattice moves
    clouds = []
    for c in path:
        mesh = polygonize(Model(Ball(radius=1.0, transform=translate(c)), T), voxel_size=H)
        rest, _ = rest_of(mesh)
        np.testing.assert_allclose(rest, mesh.vertices - c, atol=1e-12)
        # every vertex sits at its rest point on the rest sphere, within half a voxel
        assert np.abs(np.linalg.norm(rest, axis=1) - RHO).max() < 0.5 * H
        clouds.append(rest)
    # the same rest points: each vertex of a later frame lies within half a voxel of a
    # rest point of frame 1's mesh surface (its vertices are at most ~0.7 h apart)
    tree = cKDTree(clouds[0])
    for b in clouds[1:]:
        assert tree.query(b)[0].max() < H


def test_turning_ball_rest_position_turns_with_it():
    """A ball placed by a rotation: rest = Q^T (p - c); p = c + Q rest for every vertex."""
    for angle in (0.0, 0.7, 2.1):
        q = (np.cos(angle / 2), 0.3 * np.sin(angle / 2), 0.0, 0.95 * np.sin(angle / 2))
        m = np.eye(4)
        m[:3, :3] = quaternion_matrix(q)
        m[:3, 3] = (0.2, -0.1, 0.3)
        mesh = polygonize(Model(Ball(radius=1.0, transform=m), T), voxel_size=H)
        rest, uv = rest_of(mesh)
        np.testing.assert_allclose(rest @ m[:3, :3].T + m[:3, 3], mesh.vertices, atol=1e-12)
        # the marked point (rest direction +x) is where the rotation takes it
        tip = mesh.vertices[np.argmax(rest[:, 0])]
        assert np.linalg.norm(tip - (m[:3, 3] + RHO * m[:3, 0])) < 2 * H
        # uv is the spherical chart of the rest coordinates
        expect_u = np.mod(np.arctan2(rest[:, 1], rest[:, 0]) / (2 * np.pi), 1.0)
        expect_v = np.arcsin(np.clip(rest[:, 2] / np.linalg.norm(rest, axis=1), -1, 1)) / np.pi + 0.5
        np.testing.assert_allclose(uv[:, 0], expect_u, atol=1e-12)
        np.testing.assert_allclose(uv[:, 1], expect_v, atol=1e-9)


def test_ellipsoid_rest_position_is_unscaled_unrotated():
    """An ellipsoid's rest space is its unit frame: S^-1 Q^T (p - c), a sphere of radius RHO R."""
    rot = (0.9, 0.1, -0.3, 0.2)
    e = Ellipsoid(center=(0.1, 0.2, 0.0), radius=1.0, scale=(1.6, 1.0, 0.7), rotation=rot)
    mesh = polygonize(Model(e, T), voxel_size=H)
    rest, _ = rest_of(mesh)
    Q = quaternion_matrix(rot)
    expect = ((mesh.vertices - (0.1, 0.2, 0.0)) @ Q) / (1.6, 1.0, 0.7)
    np.testing.assert_allclose(rest, expect, atol=1e-12)
    assert np.abs(np.linalg.norm(rest, axis=1) - RHO).max() < 0.5 * H


def test_segment_chart_is_axis_parameter_and_angle():
    """A capsule along local +x from -a to a, placed by a rotation: rest = (x + a, y, z) in its frame,
    uv = (atan2(z, y) / 2 pi, (x + a) / 2a)."""
    a = 0.8
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix((0.8, 0.2, 0.5, -0.1))
    m[:3, 3] = (0.3, 0.1, -0.2)
    seg = Segment((-a, 0, 0), (a, 0, 0), radius=0.5, transform=m)
    mesh = polygonize(Model(seg, T), voxel_size=H)
    rest, uv = rest_of(mesh)
    local = (mesh.vertices - m[:3, 3]) @ m[:3, :3]
    np.testing.assert_allclose(rest, local + (a, 0, 0), atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], (local[:, 0] + a) / (2 * a), atol=1e-9)
    du = np.mod(uv[:, 0] - np.arctan2(local[:, 2], local[:, 1]) / (2 * np.pi) + 0.5, 1.0) - 0.5
    assert np.abs(du).max() < 1e-9
    # along the body the parameter spans the segment, the angle the whole turn
    body = np.abs(local[:, 0]) < a
    assert uv[body, 1].min() < 0.02 and uv[body, 1].max() > 0.98
    assert np.histogram(uv[body, 0], bins=8, range=(0, 1))[0].min() > 0


def test_bent_polyline_is_straightened_by_parallel_transport():
    """An L-shaped skeleton: after the corner the frame has turned by 90 degrees about z, the arc
    length goes on from the first leg's length, and the offsets are measured in the turned frame."""
    pts = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [1.5, 1.2, 0.0]])
    mesh = polygonize(Model(Polyline(pts, radius=0.3), T), voxel_size=H)
    rest, uv = rest_of(mesh)
    v = mesh.vertices
    first = (v[:, 0] < 1.2) & (v[:, 0] > 0.1)  # clearly nearest the first leg
    second = (v[:, 1] > 0.3) & (v[:, 1] < 1.1)  # clearly nearest the second leg
    # first leg along +x: n1 = +y, n2 = +z
    np.testing.assert_allclose(rest[first], v[first], atol=1e-9)
    # second leg along +y: turned about z, n1 = -x, n2 = +z; s continues from 1.5
    d = v[second] - pts[1]
    np.testing.assert_allclose(rest[second], np.stack([1.5 + d[:, 1], -d[:, 0], d[:, 2]], 1), atol=1e-9)
    np.testing.assert_allclose(uv[second, 1], (1.5 + d[:, 1]) / 2.7, atol=1e-9)
    # around the corner the two legs' coordinates blend: continuous (a nearest-leg coordinate
    # would jump by up to 2 rho sin(45 deg) on the outer side and 2 rho tan(45 deg) on the inner)
    e = _edges(mesh.faces)
    dr = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    dp = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    jump = 2 * RHO * 0.3  # nearest-leg coordinates at the surface, inner side: 2 rho tan(45 deg)
    assert (dr / dp).max() < 4.0 and dr.max() < 0.5 * jump


def test_rotating_polyline_keeps_its_straightened_coordinates():
    """A bent skeleton turned as a whole (its points rewritten, as Blender's curve and bone sources
    are): the straightened coordinates of corresponding surface points do not change."""
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [1.6, 0.9, 0.3], [1.8, 1.8, 0.5]])
    meshes = []
    for angle in (0.0, 0.6):
        R = quaternion_matrix((np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)))  # about z
        meshes.append((R, polygonize(Model(Polyline(pts @ R.T, radius=0.25), T), voxel_size=H)))
    (_, m0), (R1, m1) = meshes
    r0, r1 = rest_of(m0)[0], rest_of(m1)[0]
    # map frame-2 vertices back into frame 1 (undo the turn): same surface, so the nearest
    # frame-1 vertex carries (nearly) the same rest coordinates
    back = m1.vertices @ R1  # R1^T p
    dist, j = cKDTree(m0.vertices).query(back)
    near = dist < 0.5 * H
    assert near.mean() > 0.5
    assert np.abs(r1[near] - r0[j[near]]).max() < H


def test_warp_children_see_the_unwarped_position():
    """Under a twist about z by k z the rest coordinates are the un-twisted position."""
    k = 0.9
    box = BoxSkeleton((0.3, 0.2, 0.8), radius=0.3)
    mesh = polygonize(Model(Twist(box, k, axis="z"), T), voxel_size=H)
    rest, _ = rest_of(mesh)
    x, y, z = mesh.vertices.T
    th = -k * z  # undo the rotation by k z
    expect = np.stack([x * np.cos(th) - y * np.sin(th), x * np.sin(th) + y * np.cos(th), z], axis=1)
    np.testing.assert_allclose(rest, expect, atol=1e-9)


def test_merging_balls_blend_continuously_by_their_weights():
    """Two merged balls: rest = sum_i w_i (p - c_i) / sum_i w_i with w_i = (1 - |p - c_i|^2/R^2)^3,
    continuous across the neck (a dominant-only coordinate would jump by |c1 - c2| there)."""
    c = np.array([[-0.55, 0.0, 0.0], [0.6, 0.05, 0.0]])
    R = np.array([1.0, 0.9])
    mesh = polygonize(Model(Balls(c, R), T), voxel_size=H)
    assert A.analyze(mesh)["components"] == 1  # they merged
    rest, _ = rest_of(mesh)
    p = mesh.vertices
    w = np.maximum(1 - ((p[:, None, :] - c[None]) ** 2).sum(axis=2) / R ** 2, 0.0) ** 3
    expect = (w[:, :, None] * (p[:, None, :] - c[None])).sum(axis=1) / w.sum(axis=1)[:, None]
    np.testing.assert_allclose(rest, expect, atol=1e-9)
    # continuity: across every mesh edge the coordinates change about as much as the position
    e = _edges(mesh.faces)
    dr = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    dp = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1)
    assert (dr / dp).max() < 3.0
    jump = np.linalg.norm(c[1] - c[0])
    assert dr.max() < 0.1 * jump


def _edges(faces):
    f = np.asarray(faces)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def test_triangle_chart_is_barycentric():
    """Above a triangle's interior, uv = the barycentric (b1, b2) of the foot point."""
    v = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.4, 1.5, 0.0]])
    mesh = polygonize(Model(Triangle(v, radius=0.3), T), voxel_size=H)
    rest, uv = rest_of(mesh)
    np.testing.assert_allclose(rest, mesh.vertices, atol=1e-12)
    p = mesh.vertices
    # solve p_xy = v0 + b1 (v1 - v0) + b2 (v2 - v0)
    M = np.stack([v[1, :2] - v[0, :2], v[2, :2] - v[0, :2]], axis=1)
    b = np.linalg.solve(M, (p[:, :2] - v[0, :2]).T).T
    inside = (b.min(axis=1) > 0.05) & (b.sum(axis=1) < 0.95)
    assert inside.sum() > 100
    np.testing.assert_allclose(uv[inside], b[inside], atol=1e-9)
    # outside the prism: the nearest edge point, coordinates in [0, 1] summing to at most 1
    assert uv.min() >= -1e-12 and uv.sum(axis=1).max() <= 1 + 1e-12


def test_corner_uvs_unwrap_the_seam():
    """Faces across the longitude seam get their corners within a small span; no face elsewhere moves."""
    mesh = polygonize(Model(Ball(radius=1.0), T), voxel_size=H)
    uv = mesh.vertex_attributes["uv"]
    raw = uv[mesh.faces]
    corner = mesh.corner_uvs()
    assert corner.shape == (len(mesh.faces), 3, 2)
    rho = np.linalg.norm(mesh.vertices[:, :2], axis=1)[mesh.faces].min(axis=1)
    away = rho > 0.3 * RHO  # away from the poles, where longitude is undefined
    seam = np.ptp(raw[:, :, 0], axis=1) > 0.5
    assert (seam & away).sum() > 10  # the seam exists
    assert np.ptp(corner[away, :, 0], axis=1).max() < 0.1
    np.testing.assert_array_equal(corner[~seam & away], raw[~seam & away])
    # an unwrapped face differs from its vertices' values by whole periods only
    d = corner - raw
    np.testing.assert_allclose(d, np.rint(d), atol=1e-12)


def test_attribute_groups_api_and_scene_option():
    model = Model(Ball(radius=1.0), T)
    only = polygonize(model, voxel_size=0.1, attributes=["rest"])
    assert {"rest_position", "uv"} <= set(only.vertex_attributes) and "color" not in only.vertex_attributes
    none = polygonize(model, voxel_size=0.1, attributes=False)
    assert not none.vertex_attributes
    colors = polygonize(model, voxel_size=0.1, attributes="color")
    assert "color" in colors.vertex_attributes and "rest_position" not in colors.vertex_attributes
    assert attribute_set(True) == DEFAULT_ATTRIBUTES
    with pytest.raises(ModelError, match=r"attributes\[1\].*unknown attribute group 'uvs'"):
        polygonize(model, voxel_size=0.1, attributes=["rest", "uvs"])
    scene = {"root": {"type": "ball", "radius": 1.0}, "attributes": ["color"], "voxel_size": 0.1}
    sc = scene_from_dict(scene)
    assert sc.attributes == ["color"]
    mesh = polygonize(sc.model, **sc.mesh_settings())
    assert "rest_position" not in mesh.vertex_attributes and "color" in mesh.vertex_attributes
    with pytest.raises(ModelError, match=r"attributes\[0\]"):
        scene_from_dict(dict(scene, attributes=["rest_positions"]))
    with pytest.raises(ModelError, match="attributes"):
        scene_from_dict(dict(scene, attributes="rest"))


def test_incremental_remesh_keeps_rest_coordinates():
    """The live re-mesher splices old and new vertices: both carry the analytic rest coordinates."""
    c = np.array([[0.0, 0.0, 0.0], [1.3, 0.0, 0.0], [3.0, 0.1, 0.0]])
    rm = Remesher()
    rm.polygonize(Model(Balls(c, 0.8), T), voxel_size=H)
    c2 = c.copy()
    c2[2] += (0.05, 0.03, 0.0)
    mesh = rm.polygonize(Model(Balls(c2, 0.8), T), voxel_size=H)
    assert mesh.stats["remesh"] == "incremental"
    p = mesh.vertices
    w = np.maximum(1 - ((p[:, None, :] - c2[None]) ** 2).sum(axis=2) / 0.64, 0.0) ** 3
    expect = (w[:, :, None] * (p[:, None, :] - c2[None])).sum(axis=1) / w.sum(axis=1)[:, None]
    np.testing.assert_allclose(mesh.vertex_attributes["rest_position"], expect, atol=1e-5)
    np.testing.assert_allclose(mesh.vertex_attributes["uv"], spherical_chart(expect), atol=1e-4)


def test_ball_fast_path_matches_general_path():
    """The lattice-block fast path (a root balls node) and the general evaluation agree."""
    c = np.array([[0.0, 0.0, 0.0], [0.9, 0.3, 0.0]])
    fast = polygonize(Model(Balls(c, 0.8), T), voxel_size=H)
    slow = polygonize(Model(Sum([Ball(c[0], 0.8), Ball(c[1], 0.8)]), T), voxel_size=H)
    np.testing.assert_allclose(fast.vertices, slow.vertices, atol=1e-9)
    rest = "rest_position"
    np.testing.assert_allclose(fast.vertex_attributes[rest], slow.vertex_attributes[rest], atol=1e-9)
