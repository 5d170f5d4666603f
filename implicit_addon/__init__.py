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

from .errors import BudgetError, ModelError
from .field.attributes import AttributeAccumulator
from .field.bounds import Box
from .field.kernels import KERNELS, Kernel, make_kernel
from .field.model import Model
from .field.node import DEFAULT_THRESHOLD, Node, Primitive
from .meshing.analysis import analyze
from .meshing.backends import available_meshers
from .meshing.mesh import Mesh
from .meshing.polygonize import polygonize
from .meshing.remesh import Remesher
from .nodes.algebraic import HalfSpace, Quadric, Sphere, Superellipsoid, Torus
from .nodes.balls import Ball, Balls, Ellipsoid
from .nodes.blends import Max, Ricci, Sum, SuperElliptic, blend_max, blend_sum, ricci, super_elliptic
from .nodes.branch import Branch, branch
from .nodes.csg import (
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
from .nodes.morph import Morph, morph
from .nodes.sdf_blends import PNormBlend, PolynomialBlend, pnorm_blend, polynomial_blend
from .nodes.skeletons import BoxSkeleton, Curve, Polyline, Rectangle, Ring, Segment, Triangle, TriangleMesh
from .nodes.warps import (
    Bend,
    FreeFormDeformation,
    Taper,
    Transform,
    Twist,
    bend,
    ffd,
    taper,
    transform,
    twist,
)
from .scene.readers import load_scene, scene_from_dict
from .scene.writers import dump_scene, save_scene, scene_to_dict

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
    "Branch", "branch", "PolynomialBlend", "PNormBlend", "polynomial_blend", "pnorm_blend",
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
