"""Fixtures shared by the engine's tests (``tests/blender/conftest.py`` adds Blender's).

The tests mirror the engine's packages: ``tests/field``, ``tests/nodes``, ``tests/packed``,
``tests/meshing``, ``tests/scene``, ``tests/animation``, ``tests/cli``; ``tests/blender`` runs inside bpy; the
top level holds what spans the whole repository (docs, packaging, import graph, demo).
Helpers the tests import live in ``tests/helpers_fields.py`` (``tests`` is on the path).
"""

import numpy as np
import pytest
from helpers_fields import registered_test_leaves


@pytest.fixture
def rng(request):
    """A generator seeded by the test module's ``RNG_SEED`` (0 if it has none): each
    module keeps its own, fixed sample points."""
    return np.random.default_rng(getattr(request.module, "RNG_SEED", 0))


@pytest.fixture(scope="module")
def test_leaves():
    """The analytic test leaves of ``helpers_fields`` loadable by scene type for one module
    (``pytestmark = pytest.mark.usefixtures("test_leaves")``); the product's registry
    never keeps them."""
    with registered_test_leaves():
        yield
