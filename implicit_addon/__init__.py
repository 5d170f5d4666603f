"""Implicit Modeling field engine: pure Python + NumPy, no Blender.

Describe a model as a blob tree of skeletal primitives, blends, CSG and
warps; evaluate its field and gradient anywhere; polygonize it into a
welded, watertight mesh.
"""

from .bounds import Box
from .errors import BudgetError, ModelError
from .field import DEFAULT_THRESHOLD, AttributeAccumulator, Model, Node, Primitive
from .kernels import KERNELS, Kernel, make_kernel

__all__ = [
    "Box",
    "BudgetError",
    "ModelError",
    "DEFAULT_THRESHOLD",
    "AttributeAccumulator",
    "Model",
    "Node",
    "Primitive",
    "KERNELS",
    "Kernel",
    "make_kernel",
]
