"""The engine's choice tables: stable numbers, and exactly the names the engine accepts.

Blender stores an enum value by number in .blend files and keyframes, so the
(identifier, number) pairs below are a contract with every saved file: they
are written out here on purpose, and a table that renumbers or drops an
entry fails. New entries take new numbers (add them here too).
"""

import numpy as np
import pytest

from implicit_addon import choices as C
from implicit_addon.animation import bake, velocity
from implicit_addon.errors import ModelError
from implicit_addon.field.kernels import KERNELS
from implicit_addon.meshing.backends import MESHERS, available_meshers, pick_mesher
from implicit_addon.nodes import sdf_blends
from implicit_addon.nodes.blends import Ricci
from implicit_addon.nodes.convolution import CONVOLUTION_KERNELS
from implicit_addon.nodes.morph import Morph
from implicit_addon.nodes.skeletons import SURFACES
from implicit_addon.scene.readers import scene_from_dict
from implicit_addon.scene.registry import register_node_types

SAVED = {
    "KERNEL_CHOICES": ["BLENDER", "WYVILL", "NISHIMURA", "CUBIC", "GAUSSIAN", "INVERSE_POWER", "CAUCHY",
                       "BSPLINE", "SIXTH_ORDER"],
    "MESHER_CHOICES": ["AUTO", "NUMPY", "SKIMAGE", "OPENVDB"],
    "SURFACE_CHOICES": ["DISTANCE", "CONVOLUTION"],
    "SHAPE_CHOICES": ["POINT", "BOX", "PLANE", "TORUS", "QUADRIC", "SUPERQUADRIC", "SPHERE"],
    "BLEND_CHOICES": ["SUM", "UNION", "INTERSECTION", "DIFFERENCE", "SMOOTH_UNION", "SMOOTH_INTERSECTION",
                      "SMOOTH_DIFFERENCE", "RICCI", "MORPH", "SUPER_ELLIPTIC", "MAX", "R_UNION",
                      "R_INTERSECTION", "R_DIFFERENCE", "OFFSET", "SHELL", "BRANCH", "POLYNOMIAL", "P_NORM"],
    "CSG_MODE_CHOICES": ["UNION", "INTERSECTION", "DIFFERENCE"],
    "RICCI_MODE_CHOICES": ["UNION", "INTERSECTION"],
    "MORPH_MODE_CHOICES": ["LINEAR", "COSINE"],
    "WARP_CHOICES": ["TWIST", "BEND", "TAPER", "FFD"],
    "VELOCITY_CHOICES": ["FULL", "FIELD", "NONE"],
    "CACHE_FORMAT_CHOICES": ["USD", "ALEMBIC", "NPZ"],
}


@pytest.mark.parametrize("table", sorted(SAVED))
def test_identifiers_keep_their_saved_numbers(table):
    entries = getattr(C, table)
    assert [(c.identifier, c.number) for c in entries] == [(k, i) for i, k in enumerate(SAVED[table])]
    for c in entries:
        assert c.label and c.description and c.name == c.name.lower()


def test_every_table_is_checked_here():
    tables = {k for k, v in vars(C).items() if isinstance(v, C.Choices)}
    assert tables == set(SAVED)


def test_the_engine_accepts_exactly_the_table_names():
    types = register_node_types()
    assert set(C.KERNEL_CHOICES.names()) == set(KERNELS)
    assert MESHERS == C.MESHER_CHOICES.names()
    assert SURFACES == C.SURFACE_CHOICES.names()
    assert Ricci.MODES == C.RICCI_MODE_CHOICES.names() and Morph.MODES == C.MORPH_MODE_CHOICES.names()
    assert sdf_blends.MODES == C.CSG_MODE_CHOICES.names()
    assert bake.VELOCITY_MODES == C.VELOCITY_CHOICES.names() and velocity.MODES == ("full", "field")
    assert bake.FORMATS == C.CACHE_FORMAT_CHOICES.names() and set(bake.ENGINE_FORMATS) < set(bake.FORMATS)
    for table in (C.BLEND_CHOICES, C.WARP_CHOICES, C.SHAPE_CHOICES):
        assert set(table.names()) <= set(types), table.names()
    for name in C.MESHER_CHOICES.names():
        if name == "auto" or name in available_meshers():
            assert pick_mesher(name) in MESHERS
        else:
            with pytest.raises(ModelError, match="not available"):
                pick_mesher(name)


def test_every_kernel_surface_and_mode_name_builds_its_node():
    """Each name of the tables is read by the scene loader into a node that evaluates."""
    p = np.array([[0.0, 0.0, 0.0], [0.3, 0.1, 0.0]])
    for kernel in C.KERNEL_CHOICES.names():
        for surface in C.SURFACE_CHOICES.names():
            if surface == "convolution" and kernel not in CONVOLUTION_KERNELS:
                continue  # only these integrate in closed form (docs/kernels.md)
            seg = {"type": "segment", "start": [-1, 0, 0], "end": [1, 0, 0], "kernel": kernel,
                   "surface": surface}
            v = scene_from_dict({"root": seg}).model.values(p)
            assert np.all(np.isfinite(v)) and v[0] > 0.5  # on the skeleton, inside
    ball = {"type": "ball", "radius": 1.0}
    for mode in C.RICCI_MODE_CHOICES.names():
        root = scene_from_dict({"root": {"type": "ricci", "mode": mode, "children": [ball]}}).model.root
        assert root.mode == mode
    for mode in C.MORPH_MODE_CHOICES.names():
        root = scene_from_dict({"root": {"type": "morph", "mode": mode, "factor": 0.5,
                                               "children": [ball, ball]}}).model.root
        assert root.mode == mode


def test_lookups_and_a_table_with_duplicates():
    assert C.KERNEL_CHOICES.name_of("INVERSE_POWER") == "inverse_power"
    assert C.BLEND_CHOICES.identifier_of("smooth_union") == "SMOOTH_UNION"
    assert C.WARP_CHOICES.names_by_identifier()["FFD"] == "ffd"
    with pytest.raises(KeyError):
        C.KERNEL_CHOICES.name_of("wyvill")  # a name is not an identifier
    with pytest.raises(KeyError):
        C.SHAPE_CHOICES.identifier_of("segment")
    a = C.Choice("A", "a", "A", "first", 0)
    for dup in (C.Choice("A", "b", "B", "same identifier", 1), C.Choice("B", "a", "B", "same name", 1),
                C.Choice("B", "b", "B", "same number", 0)):
        with pytest.raises(ValueError, match="duplicate"):
            C.Choices(a, dup)
