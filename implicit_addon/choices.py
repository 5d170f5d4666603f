"""Every choice the engine offers a user, one table each: kernels, meshers, blends, warps, shapes...

Each table lists the options of one setting as :class:`Choice` entries:

``identifier``
    Stable upper-case name front-ends use (the Blender enum identifier).
``name``
    The engine's and the scene file's name (``"wyvill"``, ``"smooth_union"``).
``label``, ``description``
    What a user interface shows (menu text, tooltip).
``number``
    Stable integer. Blender stores enum values by number in ``.blend``
    files and keyframes: a number is never reused or changed, new entries
    take new numbers.

The Blender layer derives its enum items from these tables, and the engine
takes its lists of accepted names from them (:meth:`Choices.names`), so an
option is added in one place.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class Choice:
    """One option of a setting (see the module docstring)."""

    identifier: str
    name: str
    label: str
    description: str
    number: int


class Choices(tuple):
    """The options of one setting, in menu order; identifiers, names and numbers are unique."""

    def __new__(cls, *entries):
        table = super().__new__(cls, entries)
        for field in ("identifier", "name", "number"):
            values = [getattr(c, field) for c in table]
            dup = sorted({v for v in values if values.count(v) > 1}, key=str)
            if dup:
                raise ValueError(f"duplicate {field} {dup[0]!r} in a choice table")
        return table

    def names(self):
        """The engine / scene-file names, in order."""
        return tuple(c.name for c in self)

    def name_of(self, identifier):
        """Engine name of the entry with this identifier (KeyError if none)."""
        for c in self:
            if c.identifier == identifier:
                return c.name
        raise KeyError(identifier)

    def identifier_of(self, name):
        """Identifier of the entry with this engine name (KeyError if none)."""
        for c in self:
            if c.name == name:
                return c.identifier
        raise KeyError(name)

    def names_by_identifier(self):
        """``{identifier: name}``."""
        return {c.identifier: c.name for c in self}


#: Falloff kernels of skeletal primitives (``implicit_addon.field.kernels.KERNELS``).
KERNEL_CHOICES = Choices(
    Choice("BLENDER", "blender", "Blender", "Blender metaball falloff (1 - s^2)^3, stiffness = weight", 0),
    Choice("WYVILL", "wyvill", "Wyvill", "Wyvill soft object polynomial", 1),
    Choice("NISHIMURA", "nishimura", "Nishimura", "Nishimura piecewise quadratic metaball", 2),
    Choice("CUBIC", "cubic", "Cubic", "Cubic 1 - 3s^2 + 2s^3", 3),
    Choice("GAUSSIAN", "gaussian", "Gaussian", "Blinn's blobby molecule exp(-b s^2) (global, truncated)", 4),
    Choice("INVERSE_POWER", "inverse_power", "Inverse Power", "1 / (1 + s^k) (global, truncated)", 5),
    Choice("CAUCHY", "cauchy", "Cauchy", "Cauchy kernel 1 / (1 + s^2)^2 (global, truncated)", 6),
    Choice("BSPLINE", "bspline", "B-Spline", "Cubic B-spline: Gaussian-shaped but compact and C2", 7),
    Choice("SIXTH_ORDER", "sixth_order", "Sixth Order",
           "(1 - s^2)^3 (1 + 3 s^2): flat top, C2 at the support", 8),
)

#: Polygonizer backends (``mesher``; ``auto`` picks the fastest available).
MESHER_CHOICES = Choices(
    Choice("AUTO", "auto", "Auto", "Best available mesher", 0),
    Choice("NUMPY", "numpy", "NumPy", "Built-in marching cubes (always available)", 1),
    Choice("SKIMAGE", "skimage", "scikit-image", "scikit-image marching cubes", 2),
    Choice("OPENVDB", "openvdb", "OpenVDB", "OpenVDB volume to mesh, supports adaptivity", 3),
)

#: Surface types of skeletal primitives (``surface``).
SURFACE_CHOICES = Choices(
    Choice("DISTANCE", "distance", "Distance", "Kernel of the distance to the skeleton (sharp joins)", 0),
    Choice("CONVOLUTION", "convolution", "Convolution",
           "Kernel integrated along the skeleton (seamless joins)", 1),
)

#: What a point source (a Blender empty) stands for; ``name`` is the node type it becomes
#: (a point with an extent becomes a segment, rectangle or box skeleton).
SHAPE_CHOICES = Choices(
    Choice("POINT", "ball", "Point", "Point blob; non-uniform scale and rotation make an ellipsoid", 0),
    Choice("BOX", "box", "Box",
           "Box of half size scale x radius, edges rounded by Rounding (blends like a blob)", 1),
    Choice("PLANE", "halfspace", "Plane", "Half space below the empty's local XY plane (signed distance: "
           "joins sum groups by union; meshed inside the model's Bounds)", 2),
    Choice("TORUS", "torus", "Torus",
           "Torus about the empty's local Z axis (signed distance: joins sums by union)", 3),
    Choice("QUADRIC", "quadric", "Quadric",
           "General quadric from the coefficients (signed distance estimate)", 4),
    Choice("SUPERQUADRIC", "superellipsoid", "Superquadric",
           "Barr superellipsoid with exponents e1, e2 (signed distance)", 5),
    Choice("SPHERE", "sphere", "Sphere",
           "Exact signed-distance sphere of Radius (for CSG with other shapes)", 6),
)

#: How a group blends its children; ``name`` is the node type.
BLEND_CHOICES = Choices(
    Choice("SUM", "sum", "Sum", "Classic metaball sum: fields add (negative weights subtract)", 0),
    Choice("UNION", "union", "Union", "Hard union: max of the fields (sharp crease)", 1),
    Choice("INTERSECTION", "intersection", "Intersection", "Hard intersection: min of the fields", 2),
    Choice("DIFFERENCE", "difference", "Difference", "First child minus the others (hard)", 3),
    Choice("SMOOTH_UNION", "smooth_union", "Smooth Union", "Union with a rounded fillet of Blend Radius", 4),
    Choice("SMOOTH_INTERSECTION", "smooth_intersection", "Smooth Intersection",
           "Intersection with a rounded edge", 5),
    Choice("SMOOTH_DIFFERENCE", "smooth_difference", "Smooth Difference",
           "Difference with a rounded edge", 6),
    Choice("RICCI", "ricci", "Ricci",
           "Ricci p-norm blend (exponent n: 1 = sum, large = hard union/intersection)", 7),
    Choice("MORPH", "morph", "Morph", "Metamorphosis between the first two children by Factor", 8),
    Choice("SUPER_ELLIPTIC", "super_elliptic", "Super-Elliptic",
           "Rockwood's super-elliptic blend with a thumbweight", 9),
    Choice("MAX", "max", "Max", "Union of skeletons: max of the densities (no blending)", 10),
    Choice("R_UNION", "r_union", "R-Union",
           "Rvachev R-function union (smooth field, sharp surface edges)", 11),
    Choice("R_INTERSECTION", "r_intersection", "R-Intersection", "Rvachev R-function intersection", 12),
    Choice("R_DIFFERENCE", "r_difference", "R-Difference", "Rvachev R-function difference", 13),
    Choice("OFFSET", "offset", "Offset",
           "Grow (or shrink, negative) the child's surface by Offset Distance", 14),
    Choice("SHELL", "shell", "Shell", "Hollow shell of Shell Thickness around the child's surface", 15),
    Choice("BRANCH", "branch", "Branch",
           "Limbs that fork: max(first child, sum of the others), no bulge at the fork", 16),
    Choice("POLYNOMIAL", "polynomial_blend", "Polynomial Blend",
           "Smooth CSG with the fillet profile (1 - (d/R)^2)^n (a + b (d/R)^2)", 17),
    Choice("P_NORM", "pnorm_blend", "p-Norm Blend",
           "Rounded CSG: a p-circle fillet of Blend Radius (p = 2 round, 1 chamfer)", 18),
)

#: Operation of the polynomial and p-norm blends (``polynomial_blend`` / ``pnorm_blend`` ``mode``).
CSG_MODE_CHOICES = Choices(
    Choice("UNION", "union", "Union", "Smooth union", 0),
    Choice("INTERSECTION", "intersection", "Intersection", "Smooth intersection", 1),
    Choice("DIFFERENCE", "difference", "Difference", "First child minus the others, smoothly", 2),
)

#: The two Ricci blends (``ricci`` node ``mode``).
RICCI_MODE_CHOICES = Choices(
    Choice("UNION", "union", "Union", "(sum F_i^n)^(1/n)", 0),
    Choice("INTERSECTION", "intersection", "Intersection", "Dual p-norm: a smooth intersection", 1),
)

#: Interpolation of a morph (``morph`` node ``mode``).
MORPH_MODE_CHOICES = Choices(
    Choice("LINEAR", "linear", "Linear", "(1 - t) F0 + t F1", 0),
    Choice("COSINE", "cosine", "Cosine", "cos^2(pi t / 2) F0 + sin^2(pi t / 2) F1", 1),
)

#: Space warps; ``name`` is the node type.
WARP_CHOICES = Choices(
    Choice("TWIST", "twist", "Twist", "Rotate about the empty's axis by Amount radians per unit length", 0),
    Choice("BEND", "bend", "Bend", "Bend about the empty's axis with curvature Amount (1 / radius)", 1),
    Choice("TAPER", "taper", "Taper", "Scale across the empty's axis by 1 + Amount * height", 2),
    Choice("FFD", "ffd", "Lattice (FFD)", "Free-form deformation by a Lattice object", 3),
)

#: Per-vertex velocity of baked and rendered meshes (motion blur).
VELOCITY_CHOICES = Choices(
    Choice("FULL", "full", "Full", "Normal speed from the field plus the skeleton's tangential motion", 0),
    Choice("FIELD", "field", "Field Only", "Normal speed of the surface from the field's time derivative", 1),
    Choice("NONE", "none", "None", "No velocity attribute (no motion blur of the surface)", 2),
)

#: Bake cache frame formats (:mod:`.animation.cache`): Blender's identifier, the engine's name.
CACHE_FORMAT_CHOICES = Choices(
    Choice("USD", "usd", "USD", "One USD layer per frame combined by bake.usda (value clips); "
           "every attribute", 0),
    Choice("ALEMBIC", "abc", "Alembic", "One Alembic file per frame (Blender's exporter): mesh, normals, "
           "velocity, rest position as UV maps, corner colors", 1),
    Choice("NPZ", "npz", "NumPy (.npz)", "One .npz per frame; played back by the add-on only", 2),
)
