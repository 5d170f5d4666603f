"""Implicit Modeling field engine: pure Python + NumPy, no Blender.

Describe a model as a blob tree of skeletal primitives, blends, CSG and
warps; evaluate its field and gradient anywhere; polygonize it into a
welded, watertight mesh::

    from implicit_addon import Ball, Model, Segment, polygonize
    model = Model(Ball(radius=1.0) + Segment([0, 0, 0], [2, 0, 0], radius=0.5), threshold=0.5)
    mesh = polygonize(model, voxel_size=0.05)

Importing the package registers every node type, so scene dicts and files
load right away (:func:`load_scene`, :func:`scene_from_dict`).
"""

from .algebraic import HalfSpace, Quadric, Sphere, Superellipsoid, Torus
from .analysis import analyze
from .balls import Ball, Balls, Ellipsoid
from .blends import Max, Ricci, Sum, SuperElliptic, blend_max, blend_sum, ricci, super_elliptic
from .bounds import Box
from .csg import (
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
from .errors import BudgetError, ModelError
from .field import DEFAULT_THRESHOLD, AttributeAccumulator, Model, Node, Primitive
from .kernels import KERNELS, Kernel, make_kernel
from .mesh import Mesh
from .morph import Morph, morph
from .polygonize import available_meshers, polygonize
from .remesh import Remesher
from .scene import dump_scene, load_scene, save_scene, scene_from_dict, scene_to_dict
from .skeletons import BoxSkeleton, Curve, Polyline, Rectangle, Ring, Segment, Triangle, TriangleMesh
from .warps import Bend, FreeFormDeformation, Taper, Transform, Twist, bend, ffd, taper, transform, twist

__all__ = [
    # foundations
    "Box", "BudgetError", "ModelError", "DEFAULT_THRESHOLD", "AttributeAccumulator", "Model", "Node",
    "Primitive", "KERNELS", "Kernel", "make_kernel", "Mesh",
    # leaves
    "Ball", "Balls", "Ellipsoid",
    "Segment", "Polyline", "Curve", "Ring", "Triangle", "TriangleMesh", "Rectangle", "BoxSkeleton",
    "Sphere", "Torus", "Superellipsoid", "Quadric", "HalfSpace",
    # blends, CSG, morph
    "Sum", "Max", "Ricci", "SuperElliptic", "blend_sum", "blend_max", "ricci", "super_elliptic",
    "Union", "Intersection", "Difference", "SmoothUnion", "SmoothIntersection", "SmoothDifference",
    "RUnion", "RIntersection", "RDifference", "union", "intersection", "difference",
    "r_union", "r_intersection", "r_difference", "Offset", "Shell", "offset", "shell",
    "Morph", "morph",
    # warps
    "Transform", "Twist", "Taper", "Bend", "FreeFormDeformation",
    "transform", "twist", "taper", "bend", "ffd",
    # meshing and scenes
    "polygonize", "Remesher", "available_meshers", "analyze",
    "load_scene", "save_scene", "dump_scene", "scene_from_dict", "scene_to_dict",
]
