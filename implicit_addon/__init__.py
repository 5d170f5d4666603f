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

# Inner nodes of the blob tree (operators engineer): blends, CSG, morph, warps.
from .blends import Max, Ricci, Sum, SuperElliptic, blend_max, blend_sum, ricci, super_elliptic  # noqa: E402
from .csg import (  # noqa: E402
    Difference,
    Intersection,
    Offset,
    RDifference,
    RIntersection,
    RUnion,
    Shell,
    SmoothDifference,
    SmoothIntersection,
    SmoothUnion,
    Union,
    difference,
    intersection,
    offset,
    r_difference,
    r_intersection,
    r_union,
    shell,
    union,
)
from .morph import Morph, morph  # noqa: E402
from .warps import Bend, FreeFormDeformation, Taper, Twist, bend, ffd, taper, twist  # noqa: E402

__all__ += [
    "Sum", "Max", "Ricci", "SuperElliptic", "blend_sum", "blend_max", "ricci", "super_elliptic",
    "Union", "Intersection", "Difference", "SmoothUnion", "SmoothIntersection", "SmoothDifference",
    "RUnion", "RIntersection", "RDifference", "union", "intersection", "difference",
    "r_union", "r_intersection", "r_difference", "Offset", "Shell", "offset", "shell",
    "Morph", "morph",
    "Twist", "Taper", "Bend", "FreeFormDeformation", "twist", "taper", "bend", "ffd",
]

# Leaf primitives (primitives engineer): skeletal (distance/convolution) and algebraic.
from .algebraic import HalfSpace, Quadric, Sphere, Superellipsoid, Torus  # noqa: E402
from .skeletons import (  # noqa: E402
    BoxSkeleton,
    Curve,
    Polyline,
    Rectangle,
    Ring,
    Segment,
    Triangle,
    TriangleMesh,
)

__all__ += [
    "Segment", "Polyline", "Curve", "Ring", "Triangle", "TriangleMesh", "Rectangle", "BoxSkeleton",
    "Sphere", "Torus", "Superellipsoid", "Quadric", "HalfSpace",
]
