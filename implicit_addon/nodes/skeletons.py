"""Skeletal primitives: segments, polylines, curves, rings, triangles, meshes, planes, boxes.

A skeletal primitive of weight ``w`` and radius ``R`` around a skeleton
``S`` (Bloomenthal & Wyvill [1]_; distance and convolution surfaces as
compared by Bloomenthal & Shoemake [2]_) has one of two surface types:

``"distance"``
    ``F(p) = w k(d(p) / R(p))``, ``d`` the distance from ``p`` to the
    nearest point of the skeleton (a distance surface is defined by the
    distance to a set of skeletal elements [2]_; a union of skeletons takes
    the nearest one). With per-vertex
    radii, ``R(p)`` is the radius linearly interpolated at the skeleton
    point nearest to ``p`` (barycentric on triangles). For several elements
    we take ``F = w k(min_e d_e / R_e)``: the element of smallest normalized
    distance (identical to the nearest skeleton point for a uniform radius,
    and continuous where radii differ). Every kernel of :mod:`.kernels` works.
    A distance surface is the union of its elements' surfaces: no bulge at
    joints, but a crease where a bent skeleton is concave [2]_ -- the
    convolution surface removes it.
    The surface of a lone segment of weight ``w`` at threshold ``T`` is the
    capsule of radius ``R k^-1(T / w)``.

``"convolution"``
    The kernel integrated over the skeleton, exactly (:mod:`.convolution`):
    ``F(p) = w / (R C) * sum_e int_e lambda k(|p - u| / R) du`` with ``C``
    the kernel's integral across a whole line (``R^2 C_2`` for triangles),
    so a long segment reads ``w`` on its axis. Splitting a segment or a
    triangle gives the same field (superposition). Kernels:
    :data:`.convolution.CONVOLUTION_KERNELS` (every kernel but ``inverse_power``,
    whose integral has no closed form). *What varies with per-vertex radii*: the kernel
    width is the constant ``R = max(radii)``, and the line density
    ``lambda(u) = r(u) / R`` is linearly interpolated inside the integral
    (``r(u)`` the linearly interpolated radius). A thinner end thus gets
    less matter and a thinner surface while the integral stays a
    polynomial (or Cauchy rational) in ``u``: closed form, and the
    superposition still exact when a segment is split at a point with the
    interpolated radius. The optional ``width`` sets ``R`` explicitly
    (density ``r / width``): separate primitives sharing one width
    superpose exactly too, so a figure built from many nodes has seamless
    joints. Triangles likewise get the area density ``r(y) / width``,
    linear over each triangle (closed form via the divergence theorem,
    :func:`.convolution.triangle_pairs`).

Blender's plane and cube metaball elements are :class:`Rectangle` and
:class:`BoxSkeleton`: the distance to a rectangle of half-sizes ``(a, b)`` (in the
local XY plane) or a box of half-sizes ``(a, b, c)``, pushed through the
kernel, ``w k(d / R)`` -- exactly Blender's ``densfunc``
(``mball_tessellate.cc``: the point is clamped into the box, then
``s (1 - r^2/R^2)^3``), a flat plateau inside the box.

All evaluations touch only (point, element) pairs whose element support box
holds the point (:func:`.spatial.candidate_pairs`), so a 500-triangle mesh
costs what its overlaps cost, not ``points x elements``.

References
----------
.. [1] J. Bloomenthal and B. Wyvill, "Interactive Techniques for Implicit
       Modeling," Computer Graphics (1990 Symposium on Interactive 3D
       Graphics), vol. 24, no. 2, pp. 109-116, 1990.
.. [2] J. Bloomenthal and K. Shoemake, "Convolution Surfaces," Computer
       Graphics (Proc. SIGGRAPH '91), vol. 25, no. 4, pp. 251-256, 1991.
"""

import numpy as np

from ..choices import SURFACE_CHOICES
from ..errors import ModelError
from ..field import validate as V
from ..field.bounds import Box as _Box
from ..field.kernels import Kernel, make_kernel
from ..field.node import Primitive, as_points
from ..field.spatial import candidate_pairs
from ..packed.pack import Pack
from ..packed.skeletal import BoxElements, SegmentElements, TriangleElements, boxes_to_world, leaf_frame
from ..scene.registry import register
from .convolution import profile
from .geometry import triangle_barycentrics
from .leaf_files import SKELETAL_KEYS, radii_from, radius_dict, skeletal_fields_dict, skeletal_fields_from
from .skeletal_bounds import (
    PAIR_CHUNK,
    POINT_CHUNK,
    convolution_growth,
    convolution_lipschitz,
    distance_growth,
    distance_lipschitz,
    nearest_elements,
    refine_box,
)

SURFACES = SURFACE_CHOICES.names()
_GREY = (0.8, 0.8, 0.8, 1.0)


# ---------------------------------------------------------------------------
# Base class
# ---------------------------------------------------------------------------
class SkeletalPrimitive(Primitive):
    """Common machinery of every skeletal primitive (see the module docstring).

    Subclasses set ``_elem_box`` (per-element skeleton boxes) and
    ``_elem_radii`` (radii at each element's vertices), implement
    ``_distance``, ``_convolve`` and ``_measure`` for (point, element)
    pairs, and call :meth:`_finish`.

    Parameters
    ----------
    weight : float
        Multiplies the kernel; negative weights subtract.
    kernel : str or Kernel
        Falloff (:data:`.kernels.KERNELS`); convolution needs one of
        :data:`.convolution.CONVOLUTION_KERNELS`.
    surface : {"distance", "convolution"}
    width : float, optional
        Convolution only: the kernel width ``R`` (default ``max(radii)``);
        the line density is ``r / width``. Primitives that must join
        seamlessly (superposition across primitives) share one width.
    transform, color, material, name
        See :class:`.field.Primitive`.
    """

    type_name = "skeletal"
    _dim = 1

    def __init__(self, weight=1.0, kernel="blender", surface="distance", transform=None,
                 color=_GREY, material=0, name="", kernel_params=None, width=None):
        super().__init__(transform, color, material, name)
        weight = float(weight)
        if not np.isfinite(weight):
            raise ValueError("weight must be finite")
        self.weight = weight
        self.kernel = kernel if isinstance(kernel, Kernel) else make_kernel(kernel, **(kernel_params or {}))
        if surface not in SURFACES:
            raise ValueError(f"surface must be one of {', '.join(SURFACES)}, got {surface!r}")
        self.surface = surface
        if surface == "convolution":
            profile(self.kernel)  # refuses kernels without a closed-form convolution
        if width is not None:
            width = float(width)
            if surface != "convolution":
                raise ValueError("width applies to convolution surfaces only")
            if not (width > 0 and np.isfinite(width)):
                raise ValueError("width must be > 0")
        self.width = width

    @property
    def _profile(self):
        """The convolution profile of the current (threshold-bound) kernel, or ``None``.

        Looked up on each use: the Gaussian's profile carries the bound kernel's peak, so it
        follows the kernel when the threshold changes.
        """
        return profile(self.kernel) if self.surface == "convolution" else None

    # -- setup -----------------------------------------------------------------
    def _finish(self):
        """Per-element support boxes and radius ranges (after geometry is set)."""
        r = self._elem_radii  # (E, n) radii at the element's vertices
        self._rmin = r.min(axis=1)
        self._rmax = r.max(axis=1)
        lo, hi = self._elem_box
        if self.surface == "convolution":
            self._width = float(r.max()) if self.width is None else self.width
            grow = np.full(len(lo), self._width * self._profile.support)
        else:
            grow = self._rmax * self.kernel.support
        self._slo, self._shi = lo - grow[:, None], hi + grow[:, None]
        self._bounds_cache = {}
        self._packs = {}

    def on_bind(self, iso):
        # A kernel calibrated to this threshold, and fresh caches (``_finish``
        # replaces the bounds cache the copy shares with the original).
        self.kernel = self.kernel.bind(iso)
        self._finish()

    def support_boxes(self):
        """Per-element support boxes ``(lo (E, 3), hi (E, 3))`` in the primitive's frame.

        The field is 0 outside them (the memory budget sizes the culling's
        candidate lists from them, :mod:`implicit_addon.meshing.budget`).
        """
        return self._slo, self._shi

    def element_count(self):
        return len(self._elem_box[0])

    def describe(self):
        r = self._elem_radii
        rad = f"R={r.min():g}" if np.ptp(r) == 0 else f"R in [{r.min():g}, {r.max():g}]"
        return (f"{self.type_name} ({self.element_count()} {self._unit}, {self.surface}, "
                f"kernel {self.kernel.name}, w={self.weight:g}, {rad})")

    _unit = "elements"

    # -- packed elements (subclasses) -------------------------------------------------
    #: The :class:`.packed.skeletal.SkeletalElements` kind of this leaf.
    _elements_class = None
    #: Whether the elements may be mapped to world space (a similarity keeps distances).
    _world_elements = True

    def _element_arrays(self, mapping, scale):
        """Per-element arrays of the elements class, skeleton points through ``mapping``,
        lengths times ``scale``."""
        raise NotImplementedError

    def _measure(self):
        """Length (area) of each element."""
        raise NotImplementedError

    def _elements(self, world):
        """This leaf's elements: in world space (``world``) or in its own frame."""
        n = self.element_count()
        if not world or self._identity:
            mapping, scale, inv, origin = (lambda x: x), 1.0, None, None
        elif self._world_elements:
            mapping, scale, inv, origin = leaf_frame(self.transform, n)
        else:
            mapping, scale = (lambda x: x), 1.0
            inv = np.broadcast_to(self.inverse[:3, :3], (n, 3, 3)).copy()
            origin = np.broadcast_to(self.transform[:3, 3], (n, 3)).copy()
        arrays = self._element_arrays(mapping, scale)
        if world:
            self._world_scale = scale
        r = self._elem_radii * scale
        width = self._width * scale if self.surface == "convolution" else 0.0
        shared = {"kernel": self.kernel, "surface": self.surface}
        if self.surface == "convolution":
            shared["profile"] = self._profile
        return self._elements_class(
            np.zeros(n, np.int64), [self.name or self.type_name], shared, inv=inv, origin=origin,
            rmin=r.min(axis=1), rmax=r.max(axis=1), R=np.full(n, width if width else 1.0),
            weight=np.array([self.weight]), colors=np.array([self.color], np.float64),
            materials=np.array([self.material], np.int64), **arrays)

    def packed_elements(self):
        """The packed-leaf protocol: this leaf's elements in world space (see :mod:`..packed`)."""
        return self._pack(True).elements

    def _pack(self, world):
        """A pack of one: this leaf's elements in world space or in its own frame (cached)."""
        world = bool(world) and not self._identity
        if self._identity:
            self._world_scale = 1.0  # the own frame is the world
        pack = self._packs.get(world)
        if pack is None:
            pack = self._packs[world] = Pack(self._elements(world), [self])
        return pack

    def _ball_measure(self, r):
        """Largest length (area) of one element inside a ball of radius ``r``."""
        return 2.0 * r if self._dim == 1 else np.pi * r * r

    def _norm(self):
        return self._width ** self._dim * (self._profile.line_norm if self._dim == 1
                                           else self._profile.plane_norm)

    def _density_max(self):
        """Largest line (area) density ``r / width`` of a convolution surface."""
        return float(self._rmax.max() / self._width) if self.surface == "convolution" else 1.0

    # -- evaluation: a pack of one --------------------------------------------------------
    def values(self, points):
        return self._pack(True).evaluate(as_points(points), gradient=False)[0]

    def evaluate(self, points):
        return self._pack(True).evaluate(as_points(points))

    def interval(self, lo, hi):
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        fmin, fmax = np.zeros(len(lo)), np.zeros(len(lo))
        step = max(1, POINT_CHUNK // 8)  # boxes per chunk: bounded (box, element) pair memory
        for s0 in range(0, len(lo), step):
            fmin[s0:s0 + step], fmax[s0:s0 + step] = self._pack(True).interval(lo[s0:s0 + step],
                                                                                hi[s0:s0 + step])
        return fmin, fmax

    def support(self):
        return self._pack(True).support()

    def accumulate_attributes(self, points, acc, index=None):
        first = acc.new_elements([self.name or self.type_name], chart=self.rest_chart)
        self._pack(True).accumulate_attributes(as_points(points), acc, np.array([first]), index)

    # -- the polygonizer's block protocol (:mod:`..packed.blocks`) ----------------------
    def block_values(self, origins, step, n, dtype=np.float32):
        """Field on ``n^3`` lattices ``origins[b] + step * (i, j, k)`` (shared samples bitwise equal)."""
        return self._pack(True).block_values(origins, step, n, dtype)

    def evaluate_in_blocks(self, points, point_block, origins, step, n, dtype=np.float64, values=True):
        """:meth:`evaluate` for points known to lie in the last sampled blocks (no spatial query)."""
        return self._pack(True).evaluate_in_blocks(as_points(points), point_block, origins, step, n, dtype,
                                                   values)

    def accumulate_attributes_in_blocks(self, points, acc, point_block, origins, step, n):
        first = acc.new_elements([self.name or self.type_name], chart=self.rest_chart)
        self._pack(True).accumulate_attributes_in_blocks(as_points(points), acc, np.array([first]),
                                                         point_block, origins, step, n)

    def _radius_slope(self):
        """Upper bound of ``|grad R|`` per element (radius interpolation)."""
        return np.zeros(len(self._rmax))

    def lipschitz(self):
        """Upper bound of ``|grad F|`` in world units (``None`` = unbounded).

        :func:`.skeletal_bounds.distance_lipschitz` or
        :func:`.skeletal_bounds.convolution_lipschitz`; the truncated Cauchy kernel's jump
        makes its convolution field non-Lipschitz at the support (``None``).
        """
        if self.surface == "distance":
            local = distance_lipschitz(self.weight, self.kernel, self._rmin, self._rmax, self._radius_slope())
        elif self._profile.edge_value:
            return None
        else:
            local = convolution_lipschitz(
                self.weight, self.kernel, self._width, self._density_max(), self._measure(),
                self._ball_measure(self._profile.support * self._width), self._norm(), self._slo, self._shi)
        return local * self._inv_norm

    # -- culling ---------------------------------------------------------------------------
    def _grow_for_level(self, level):
        """Per-element growth (E,) of the skeleton boxes that holds ``{F > level}``."""
        if self.surface == "distance":
            return distance_growth(self.weight, self.kernel, self._rmax, level)
        return convolution_growth(self.weight, self.kernel, self._profile, self._width, self._density_max(),
                                  self._dim, self._measure(), self._norm(), level)

    def bounds(self, level=None):
        """Box holding ``{F > level}``: the skeleton grown by :meth:`_grow_for_level` (world space).

        Convolution surfaces refine that a-priori box with the interval test
        (:func:`.skeletal_bounds.refine_box`), once per level.
        """
        level = self.iso if level is None else float(level)
        if level < 0:
            return None  # F >= min(0, ...) > level far away
        if self.weight <= 0:
            return _Box.empty()
        if level == 0:
            return self.support()
        grow = self._grow_for_level(level)
        if grow is None:
            return _Box.empty()
        el = self._pack(True).elements
        lo, hi = el.skeleton_boxes()
        g = (grow * self._world_scale)[:, None]
        lo, hi = lo - g, hi + g
        if el.inv is not None:
            lo, hi = boxes_to_world(lo, hi, el.inv, el.origin)
        box = _Box(lo.min(axis=0), hi.max(axis=0))
        if self.surface == "convolution":
            if level not in self._bounds_cache:
                self._bounds_cache[level] = refine_box(self.interval, box, level)
            cached = self._bounds_cache[level]
            box = _Box(cached.lo.copy(), cached.hi.copy())
        return box

    # -- rest coordinates --------------------------------------------------------------------
    def nearest_elements(self, points):
        """Index (K,) of the element nearest each local point: smallest ``d / R``, as the field's
        (:func:`.skeletal_bounds.nearest_elements`)."""
        return nearest_elements(points, self._slo, self._shi, self._normalized_distance)

    def _distance(self, q, e, gradient=True, cull=True):
        """``(d, grad d, R, grad R)`` of local points ``q`` to elements ``e`` (the own-frame pack's)."""
        return self._pack(False).elements.distance(q, e, gradient, cull)

    def _normalized_distance(self, q, e):
        d, _, R, _ = self._distance(q, e, gradient=False, cull=False)
        return d / R

    # -- scene files ----------------------------------------------------------------------------
    def _common_dict(self):
        return skeletal_fields_dict(self.weight, self.kernel, self.surface, self.width,
                                    None if self._identity else self.transform, self.color, self.material,
                                    self.name)


# ---------------------------------------------------------------------------
# Segments, polylines, curves, rings
# ---------------------------------------------------------------------------
@register
class Polyline(SkeletalPrimitive):
    """A chain of segments with per-point radii (a "polyline").

    Parameters
    ----------
    points : array_like (N, 3)
        Skeleton points, N >= 2 (>= 3 when closed). Consecutive duplicates
        are skipped (they make zero-length segments).
    radius : float or array_like (N,)
        Uniform radius or one radius per point (linearly interpolated along
        each segment).
    closed : bool
        Join the last point to the first (a ring).
    **kwargs
        ``weight``, ``kernel``, ``surface``, ``transform``, ``color``,
        ``material``, ``name`` (:class:`SkeletalPrimitive`).

    Scene type ``"polyline"``: ``points``, ``radius`` or ``radii``,
    ``closed`` and the common fields.
    """

    type_name = "polyline"
    _unit = "segments"

    def __init__(self, points, radius=1.0, closed=False, **kwargs):
        super().__init__(**kwargs)
        pts = np.array(points, dtype=np.float64)  # a copy: nodes never change
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise ValueError("points must be a finite (N, 3) array")
        n = len(pts)
        closed = bool(closed)
        if n < (3 if closed else 2):
            raise ValueError(f"a {'closed ' if closed else ''}polyline needs at least "
                             f"{3 if closed else 2} points, got {n}")
        radii = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)).copy()
        if not np.all(np.isfinite(radii)) or np.any(radii <= 0):
            raise ValueError("radii must be finite and > 0")
        self.points, self.radii, self.closed = pts, radii, closed
        ia = np.arange(n if closed else n - 1)
        ib = (ia + 1) % n
        keep = np.linalg.norm(pts[ib] - pts[ia], axis=1) > 1e-12 * (1.0 + np.abs(pts).max())
        if not keep.any():
            raise ValueError("all points coincide: the polyline has no segment")
        ia, ib = ia[keep], ib[keep]
        self._a, self._b = pts[ia], pts[ib]
        self._ra, self._rb = radii[ia], radii[ib]
        self._e = self._b - self._a
        self._inv_l2 = 1.0 / np.einsum("ki,ki->k", self._e, self._e)
        self._dr = self._rb - self._ra
        self._elem_radii = np.stack([self._ra, self._rb], axis=1)
        self._elem_box = (np.minimum(self._a, self._b), np.maximum(self._a, self._b))
        self._finish()

    _elements_class = SegmentElements

    def _element_arrays(self, mapping, scale):
        return dict(a=mapping(self._a), b=mapping(self._b), ra=self._ra * scale, rb=self._rb * scale)

    def _measure(self):
        return np.linalg.norm(self._b - self._a, axis=1)

    def _radius_slope(self):
        return np.abs(self._rb - self._ra) / self._measure()

    # -- rest coordinates ------------------------------------------------------------------
    @property
    def rest_spans_leaf(self):
        """Whether a change of one segment moves the rest coordinates of the others (arc length,
        frames): for the re-mesher (:func:`..meshing.edits.rest_regions`)."""
        return self.element_count() > 1

    def rest_frames(self):
        """Per segment: arc length at its start (E,) and its frame ``(t, n1, n2)`` (3 x (E, 3)).

        ``t`` is the unit tangent; ``n1, n2 = t x n1`` the normals of a
        *rotation-minimizing* (parallel-transport) frame [1]_: from one
        segment to the next the frame turns by the smallest rotation taking
        one tangent to the other [2]_, so it does not twist about the curve.
        The first normal is the local ``+x`` axis turned by the smallest
        rotation taking ``-y`` to the first tangent: ``n1 = +y``, ``n2 = +z``
        for a segment along ``+x`` (a Blender capsule's own axes). Like any
        such rule it has one singular direction, here a first segment along
        ``+y`` (backward from a character facing ``-y``, Blender's front view;
        arms, spine, legs and feet are all regular).

        References
        ----------
        .. [1] R. L. Bishop, "There is More than One Way to Frame a Curve,"
               The American Mathematical Monthly, vol. 82, no. 3, pp. 246-251, 1975.
        .. [2] A. J. Hanson and H. Ma, "Parallel Transport Approach to Curve
               Framing," Technical Report 425, Indiana University Computer
               Science Department, 1995.
        """
        cached = getattr(self, "_rest_frames", None)
        if cached is not None:
            return cached
        length = np.linalg.norm(self._e, axis=1)
        t = self._e / length[:, None]
        n1 = np.empty_like(t)
        n1[0] = _min_rotation(np.array([0.0, -1.0, 0.0]), t[0], np.array([1.0, 0.0, 0.0]))
        for k in range(1, len(t)):
            n1[k] = _min_rotation(t[k - 1], t[k], n1[k - 1])
        n2 = np.cross(t, n1)
        start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
        self._rest_frames = (start, float(length.sum()), t, n1, n2)
        return self._rest_frames

    def rest_coordinates(self, local_points):
        """The polyline *straightened*: ``(s, y, z)`` per point (K, 3).

        In segment ``k``'s frame (:meth:`rest_frames`) a point ``q`` has the
        straight-tube coordinates ``c_k = (s_k + (q - a_k) . t_k, (q - a_k) . n1_k,
        (q - a_k) . n2_k)``: ``s`` the arc length along the skeleton, ``(y, z)``
        the offset from it. Near a joint two segments disagree (on the outer
        side of a bend by ``2 rho sin(alpha / 2)`` at distance ``rho``, bend angle
        ``alpha``), so the coordinates are blended like the vertex colors:
        ``sum_k w_k c_k / sum_k w_k`` with ``w_k = k(d_k / R_k)`` each segment's
        own kernel value, which is continuous and equals ``c_k`` wherever one
        segment alone reaches. On a closed polyline ``s`` is periodic and
        blends as an angle. None of this changes when the skeleton moves,
        turns or bends (a posed bone, an animated curve): a texture in these
        coordinates follows the tube.
        """
        q = as_points(local_points)
        start, total, t, n1, n2 = self.rest_frames()
        k = len(q)
        num = np.zeros((k, 4))  # s (or its cosine and sine when closed), y, z
        den = np.zeros(k)
        period = 2.0 * np.pi / total
        for s0 in range(0, k, POINT_CHUNK):
            qc = q[s0:s0 + POINT_CHUNK]
            pi, ei = candidate_pairs(qc, self._slo, self._shi)
            for c0 in range(0, len(pi), PAIR_CHUNK):
                a, e = pi[c0:c0 + PAIR_CHUNK], ei[c0:c0 + PAIR_CHUNK]
                d, _, R, _ = self._distance(qc[a], e, gradient=False, cull=False)
                w = np.maximum(self.kernel.value(d / R), 0.0)
                c = self._segment_coordinates(qc[a], e, start, t, n1, n2)
                rows = a + s0
                den += np.bincount(rows, w, minlength=k)
                if self.closed:
                    num[:, 0] += np.bincount(rows, w * np.cos(period * c[:, 0]), minlength=k)
                    num[:, 3] += np.bincount(rows, w * np.sin(period * c[:, 0]), minlength=k)
                else:
                    num[:, 0] += np.bincount(rows, w * c[:, 0], minlength=k)
                for i in (1, 2):
                    num[:, i] += np.bincount(rows, w * c[:, i], minlength=k)
        out = np.empty((k, 3))
        has = den > 0
        out[has] = num[has, :3] / den[has, None]
        if self.closed:
            out[has, 0] = np.mod(np.arctan2(num[has, 3], num[has, 0]) / period, total)
        lost = np.flatnonzero(~has)  # beyond every segment's kernel: the nearest segment's frame
        if len(lost):
            out[lost] = self._segment_coordinates(q[lost], self.nearest_elements(q[lost]), start, t, n1, n2)
        return out

    def _segment_coordinates(self, q, e, start, t, n1, n2):
        x = q - self._a[e]
        return np.stack([start[e] + np.einsum("ki,ki->k", x, t[e]), np.einsum("ki,ki->k", x, n1[e]),
                         np.einsum("ki,ki->k", x, n2[e])], axis=1)

    def rest_chart(self, rest, elements):
        """``(u, v)``: the angle around the axis / 2 pi (from ``n1`` toward ``n2``) and ``s`` / length."""
        r = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
        total = self.rest_frames()[1]
        return np.stack([np.mod(np.arctan2(r[:, 2], r[:, 1]) / (2.0 * np.pi), 1.0), r[:, 0] / total], axis=1)


    def to_dict(self):
        d = {"type": self.type_name, "points": self.points.tolist()}
        d.update(radius_dict(self.radii))
        d["closed"] = self.closed
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, SKELETAL_KEYS | {"points", "closed"})
        pts = V.get_array(d, "points", path, (-1, 3))
        closed = d.get("closed", False)
        if not isinstance(closed, bool):
            raise ModelError(V.join(path, "closed"), f"must be true or false, got {V.type_name(closed)}")
        need = 3 if closed else 2
        if len(pts) < need:
            raise ModelError(V.join(path, "points"), f"needs at least {need} points, got {len(pts)}")
        radii = radii_from(d, path, len(pts))
        return V.construct(cls, path, pts, radii, closed=closed, **skeletal_fields_from(d, path))


@register
class Curve(Polyline):
    """A curve supplied as a sequence of points with per-point radii.

    The skeleton is the polyline through the points (a Blender curve's
    evaluated points, a spline sampled densely); thousands of points are
    fine, evaluation only visits nearby segments. Scene type ``"curve"``,
    same fields as ``"polyline"``.
    """

    type_name = "curve"


@register
class Segment(Polyline):
    """One segment from ``start`` to ``end`` with radius varying linearly.

    Scene type ``"segment"``: ``start``, ``end`` ([x, y, z]), ``radius`` or
    ``radii`` ([r_start, r_end]) and the common fields. A Blender *capsule*
    (tube) element of half-length ``a`` is ``start = (-a, 0, 0)``,
    ``end = (a, 0, 0)``.
    """

    type_name = "segment"

    def __init__(self, start, end, radius=1.0, **kwargs):
        super().__init__(np.array([start, end], dtype=np.float64), radius, closed=False, **kwargs)

    def to_dict(self):
        d = {"type": self.type_name, "start": self.points[0].tolist(), "end": self.points[1].tolist()}
        d.update(radius_dict(self.radii))
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, SKELETAL_KEYS | {"start", "end"})
        a = V.get_vec3(d, "start", path)
        b = V.get_vec3(d, "end", path)
        if np.allclose(a, b, rtol=0, atol=1e-12):
            raise ModelError(V.join(path, "end"), "must differ from start (zero-length segment)")
        return V.construct(cls, path, a, b, radii_from(d, path, 2), **skeletal_fields_from(d, path))


@register
class Ring(Polyline):
    """A closed polyline on a circle of radius ``ring_radius`` in the local XY plane.

    ``segments`` vertices at angles ``2 pi i / segments``; the tube radius is
    ``radius``. With ``surface="convolution"`` the superposition property
    makes the ring bulge-free at its vertices. Scene type ``"ring"``:
    ``ring_radius``, ``segments`` (default 48), ``radius`` and the common
    fields.
    """

    type_name = "ring"

    def __init__(self, ring_radius=1.0, radius=0.25, segments=48, **kwargs):
        ring_radius = float(ring_radius)
        if not (ring_radius > 0 and np.isfinite(ring_radius)):
            raise ValueError("ring_radius must be > 0")
        segments = int(segments)
        if segments < 3:
            raise ValueError("a ring needs at least 3 segments")
        th = 2.0 * np.pi * np.arange(segments) / segments
        pts = ring_radius * np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
        self.ring_radius, self.segments = ring_radius, segments
        super().__init__(pts, radius, closed=True, **kwargs)

    def to_dict(self):
        d = {"type": self.type_name, "ring_radius": self.ring_radius, "segments": self.segments,
             "radius": float(self.radii[0])}
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, (SKELETAL_KEYS - {"radii"}) | {"ring_radius", "segments"})
        return V.construct(
            cls, path,
            V.get_number(d, "ring_radius", path, 1.0, positive=True),
            V.get_number(d, "radius", path, 0.25, positive=True),
            V.get_number(d, "segments", path, 48, integer=True, min=3, max=100000),
            **skeletal_fields_from(d, path),
        )


# ---------------------------------------------------------------------------
# Triangles
# ---------------------------------------------------------------------------
@register
class TriangleMesh(SkeletalPrimitive):
    """A polygonal skeleton: triangles with per-vertex radii.

    Parameters
    ----------
    vertices : array_like (N, 3)
    faces : array_like (M, 3) of int
        Vertex indices; degenerate (zero-area) triangles are refused.
    radius : float or array_like (N,)
        Uniform or per-vertex radius (barycentric interpolation at the
        nearest point for distance surfaces; a linear area density
        ``r / width`` for convolution surfaces).

    Scene type ``"triangle_mesh"``: ``vertices``, ``faces``, ``radius`` or
    ``radii`` and the common fields.
    """

    type_name = "triangle_mesh"
    _unit = "triangles"
    _dim = 2

    def __init__(self, vertices, faces, radius=1.0, **kwargs):
        super().__init__(**kwargs)
        v = np.array(vertices, dtype=np.float64)  # a copy: nodes never change
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or not np.all(np.isfinite(v)):
            raise ValueError("vertices must be a finite (N, 3) array with N >= 3")
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.all(f == np.round(f)):
            raise ValueError("faces must be an (M, 3) array of vertex indices")
        f = f.astype(np.int64)
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"faces index vertices 0..{len(v) - 1}, got {int(f.min())}..{int(f.max())}")
        radii = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(v),)).copy()
        if not np.all(np.isfinite(radii)) or np.any(radii <= 0):
            raise ValueError("radii must be finite and > 0")
        area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
        bad = area2 <= 1e-12 * scale * scale
        if bad.any():
            raise ValueError(f"face {int(np.argmax(bad))} is a degenerate triangle (zero area)")
        self.vertices, self.faces, self.radii = v, f, radii
        self._v = (v[f[:, 0]], v[f[:, 1]], v[f[:, 2]])
        self._r = (radii[f[:, 0]], radii[f[:, 1]], radii[f[:, 2]])
        self._elem_radii = np.stack(self._r, axis=1)
        tri = np.stack(self._v, axis=1)
        self._elem_box = (tri.min(axis=1), tri.max(axis=1))
        self._area = 0.5 * area2
        self._finish()

    _elements_class = TriangleElements

    def _element_arrays(self, mapping, scale):
        v0, v1, v2 = (mapping(v) for v in self._v)
        r0, r1, r2 = (r * scale for r in self._r)
        return dict(v0=v0, v1=v1, v2=v2, r0=r0, r1=r1, r2=r2)

    def _measure(self):
        return self._area

    def _radius_slope(self):
        v0, v1, v2 = self._v
        r0, r1, r2 = self._r
        e1, e2 = v1 - v0, v2 - v0
        d00, d01, d11 = (np.einsum("ki,ki->k", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
        den = d00 * d11 - d01 * d01
        a1, a2 = r1 - r0, r2 - r0
        c1 = (d11 * a1 - d01 * a2) / den
        c2 = (d00 * a2 - d01 * a1) / den
        return np.linalg.norm(c1[:, None] * e1 + c2[:, None] * e2, axis=1)

    def rest_chart(self, rest, elements):
        """``(u, v) = (b1, b2)``: barycentric coordinates of the nearest point of the nearest triangle.

        Each triangle is its own chart (``u`` toward its second vertex, ``v``
        toward its third); rest coordinates are the local position.
        """
        r = as_points(rest)
        return triangle_barycentrics(r, self._pack(False).elements.geom, self.nearest_elements(r))[:, 1:]

    def to_dict(self):
        d = {"type": self.type_name, "vertices": self.vertices.tolist(), "faces": self.faces.tolist()}
        d.update(radius_dict(self.radii))
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, SKELETAL_KEYS | {"vertices", "faces"})
        v = V.get_array(d, "vertices", path, (-1, 3))
        f = V.get_array(d, "faces", path, (-1, 3))
        fp = V.join(path, "faces")
        bad = (f != np.round(f)) | (f < 0) | (f >= len(v))
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ModelError(f"{fp}[{i}][{j}]", f"must be a vertex index in 0..{len(v) - 1}")
        f = f.astype(np.int64)
        area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
        bad = area2 <= 1e-12 * scale * scale
        if bad.any():
            raise ModelError(f"{fp}[{int(np.argmax(bad))}]", "degenerate triangle (zero area)")
        return V.construct(cls, path, v, f, radii_from(d, path, len(v)), **skeletal_fields_from(d, path))


@register
class Triangle(TriangleMesh):
    """One triangle skeleton. Scene type ``"triangle"``: ``vertices`` (3 points),
    ``radius`` or ``radii`` (3) and the common fields."""

    type_name = "triangle"

    def __init__(self, vertices, radius=1.0, **kwargs):
        super().__init__(vertices, [[0, 1, 2]], radius, **kwargs)

    def to_dict(self):
        d = super().to_dict()
        del d["faces"]
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, SKELETAL_KEYS | {"vertices"})
        v = V.get_array(d, "vertices", path, (3, 3))
        if np.linalg.norm(np.cross(v[1] - v[0], v[2] - v[0])) <= 1e-12 * max(float(np.ptp(v)), 1e-300) ** 2:
            raise ModelError(V.join(path, "vertices"), "degenerate triangle (zero area)")
        return V.construct(cls, path, v, radii_from(d, path, 3), **skeletal_fields_from(d, path))


# ---------------------------------------------------------------------------
# Blender's plane and cube elements
# ---------------------------------------------------------------------------
class _Clamped(SkeletalPrimitive):
    """Distance to an axis-aligned box ``|x_i| <= h_i`` (some ``h_i`` may be 0)."""

    _unit = "element"

    def __init__(self, half_size, radius=1.0, **kwargs):
        if kwargs.get("surface", "distance") != "distance":
            raise ValueError(f"{self.type_name}: only surface 'distance' is supported "
                             "(Blender's plane/cube elements are distance surfaces)")
        super().__init__(**kwargs)
        h = np.zeros(3)
        hs = np.asarray(half_size, dtype=np.float64).reshape(-1)
        if len(hs) != self._naxes or not np.all(np.isfinite(hs)) or np.any(hs < 0):
            raise ValueError(f"half_size must be {self._naxes} finite numbers >= 0")
        h[: self._naxes] = hs
        radius = float(radius)
        if not (radius > 0 and np.isfinite(radius)):
            raise ValueError("radius must be > 0")
        self.half_size, self.radius, self._h = hs, radius, h
        self._elem_radii = np.array([[radius]])
        self._elem_box = (-h[None, :], h[None, :])
        self._finish()

    _elements_class = BoxElements
    _world_elements = False  # the clamp is along the box's own axes: it keeps its frame

    def _element_arrays(self, mapping, scale):
        return dict(h=self._h[None, :].copy())

    def _measure(self):
        return np.ones(1)

    def to_dict(self):
        d = {"type": self.type_name, "half_size": self.half_size.tolist(), "radius": self.radius}
        d.update(self._common_dict())
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, (SKELETAL_KEYS - {"radii", "width"}) | {"half_size"})
        hs = V.get_array(d, "half_size", path, (cls._naxes,), nonnegative=True)
        common = skeletal_fields_from(d, path)
        if common["surface"] != "distance":
            raise ModelError(V.join(path, "surface"), "only 'distance' is supported for this element")
        return V.construct(cls, path, hs, V.get_number(d, "radius", path, 1.0, positive=True), **common)


@register
class Rectangle(_Clamped):
    """Blender's *plane* element: a rectangle of half-sizes ``(a, b)`` in the local XY plane.

    ``F = w k(d / R)``, ``d`` the distance to the rectangle. Scene type
    ``"rectangle"``: ``half_size`` ([a, b], each >= 0), ``radius`` and the
    common fields (``surface`` must be ``"distance"``).
    """

    type_name = "rectangle"
    _naxes = 2

    def rest_chart(self, rest, elements):
        """``(u, v)`` of the nearest rectangle point: 0..1 across its sides (0.5 for a zero side)."""
        r = as_points(rest)
        h = self._h[:2]
        safe = np.where(h > 0, h, 1.0)
        return np.where(h > 0, 0.5 + 0.5 * np.clip(r[:, :2], -h, h) / safe, 0.5)


@register
class BoxSkeleton(_Clamped):
    """Blender's *cube* element: a box of half-sizes ``(a, b, c)``.

    ``F = w k(d / R)``, ``d`` the distance to the box (0 inside: a plateau).
    Scene type ``"box"``: ``half_size`` ([a, b, c], each >= 0), ``radius``
    and the common fields (``surface`` must be ``"distance"``).
    """

    type_name = "box"
    _naxes = 3


def _min_rotation(a, b, v):
    """``v`` turned by the smallest rotation taking unit ``a`` to unit ``b``, re-orthogonalized to ``b``.

    ``R = I + [w]x + [w]x^2 / (1 + c)`` with ``w = a x b``, ``c = a . b``; for
    opposite tangents (a hairpin) any axis works and ``v`` keeps its direction.
    """
    w = np.cross(a, b)
    c = float(np.dot(a, b))
    if 1.0 + c > 1e-12:
        wv = np.cross(w, v)
        v = v + wv + np.cross(w, wv) / (1.0 + c)
    v = v - np.dot(v, b) * b
    n = np.linalg.norm(v)
    if n < 1e-12:  # v along b: any normal
        v = np.cross(b, [1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0])
        n = np.linalg.norm(v)
    return v / n
