"""Default element names made only when read: they read like the list they stand for."""

import pytest

from implicit_addon import Model
from implicit_addon.meshing.polygonize import polygonize
from implicit_addon.nodes.balls import Balls
from implicit_addon.packed.elements import IndexedNames, names_key


def test_indexed_names_read_like_the_list():
    names = IndexedNames("ball", 4)
    listed = ["ball0", "ball1", "ball2", "ball3"]
    assert len(names) == 4 and list(names) == listed and names == listed and names != listed[:3]
    assert names[2] == "ball2" and names[-1] == "ball3" and names[1:3] == ["ball1", "ball2"]
    with pytest.raises(IndexError):
        names[4]
    assert names == IndexedNames("ball", 4) and names != IndexedNames("ball", 5)
    assert names_key(names) != names_key(IndexedNames("ball", 5))
    assert names_key(listed) == tuple(listed)


def test_unnamed_balls_name_their_mesh_elements_ball_i():
    b = Balls([[0, 0, 0], [3, 0, 0]], [1.0, 1.0])
    assert isinstance(b.names, IndexedNames) and b.to_dict()["names"] == ["ball0", "ball1"]
    mesh = polygonize(Model(b, 0.5), resolution=24)
    assert list(mesh.element_names) == ["ball0", "ball1"]
    assert set(mesh.vertex_attributes["element"].tolist()) == {0, 1}
