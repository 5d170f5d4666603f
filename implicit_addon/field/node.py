"""The blob tree: base classes every node of a model derives from.

Convention (one for the whole engine)
-------------------------------------
Every node returns a *density-style* field ``F(p)``. The model surface is the
iso-surface ``F(p) = T`` of the root (``T`` = the model threshold), and
**inside is ``F > T``**. Kernel primitives are densities (``>= 0`` for a
positive weight, 0 outside their support). Signed-distance style nodes
(algebraic primitives, hard and smooth CSG) are brought into the same
convention by ``F = T - d`` where ``d`` is a signed distance (negative
inside), so that ``F - T`` is a distance in the model's units near their
surface and CSG blend radii are lengths. See ``docs/conventions.md``.

Each node knows the threshold ``iso`` it is evaluated against. Nodes are
immutable with respect to it: :meth:`Node.bind` returns a *bound copy* of a
subtree (the same nodes, shallow-copied, arrays shared) and never changes
the tree it is called on, so a :class:`~.model.Model` holds its own bound
copy and two models over one tree evaluate independently.

Evaluation API
--------------
``values(points)`` (N,) and ``gradients(points)`` (N, 3) for an (N, 3) array;
``evaluate`` returns both at once (nodes override it to share work).
``bounds(level)`` is a box holding ``{F > level}`` (``None`` = unbounded),
``support()`` a box outside which ``F == 0`` exactly (``None`` = not
compact), and ``interval(lo, hi)`` bounds ``F`` over many boxes at once
(used by the polygonizer to skip blocks that cannot hold surface).
"""

import copy

import numpy as np

from .attributes import spherical_chart

_EYE4 = np.eye(4)

#: Threshold used when a node is evaluated outside any model.
DEFAULT_THRESHOLD = 0.5

#: Step of the central differences used where a node has no analytic
#: derivative (documented per node). Relative to the node's scale.
FD_STEP = 1e-5


def as_points(points):
    """Validate and convert to a float64 (N, 3) array."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == 3:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    return p


class Node:
    """A node of the blob tree.

    Subclasses implement :meth:`values` and usually :meth:`evaluate`
    (value and analytic gradient), :meth:`bounds`, :meth:`support` and
    :meth:`interval`.
    """

    #: Scene-file ``type`` of this node.
    type_name = "node"

    iso = DEFAULT_THRESHOLD
    children = ()

    # -- evaluation ---------------------------------------------------
    def values(self, points):
        """Field value at each point, shape (N,)."""
        return self.evaluate(points)[0]

    def gradients(self, points):
        """Field gradient at each point, shape (N, 3)."""
        return self.evaluate(points)[1]

    def evaluate(self, points):
        """``(values, gradients)``. The default uses central differences."""
        p = as_points(points)
        return self.values(p), central_difference_gradient(self.values, p, self.fd_step())

    def fd_step(self):
        """Finite-difference step for this node (scaled to its size)."""
        b = self.bounds(self.iso)
        scale = 1.0 if b is None or b.is_empty else max(float(b.size.max()), 1e-6)
        return FD_STEP * scale

    def hessians(self, points):
        """Hessian of the field, shape (N, 3, 3).

        Central differences of the analytic gradient (second-order
        accurate); used for curvature, where the error is far below the
        mesh's own discretization error.
        """
        p = as_points(points)
        h = self.fd_step() * 10.0
        out = np.empty((len(p), 3, 3))
        for axis in range(3):
            d = np.zeros(3)
            d[axis] = h
            out[:, :, axis] = (self.gradients(p + d) - self.gradients(p - d)) / (2.0 * h)
        return 0.5 * (out + out.transpose(0, 2, 1))

    # -- culling --------------------------------------------------------
    def bounds(self, level=None):
        """Box containing every point where ``F > level`` (default ``iso``).

        ``None`` means unbounded. Must be conservative (never too small).
        """
        return None

    def support(self):
        """Box outside which ``F == 0`` exactly, or ``None``."""
        return None

    def interval(self, lo, hi):
        """Bounds ``(fmin, fmax)`` of ``F`` over boxes ``[lo[i], hi[i]]``.

        ``lo`` and ``hi`` have shape (B, 3); returns two (B,) arrays. Must be
        conservative. The default knows nothing: ``(-inf, +inf)``.
        """
        n = len(lo)
        return np.full(n, -np.inf), np.full(n, np.inf)

    # -- tree -----------------------------------------------------------
    def bind(self, iso):
        """This subtree evaluated against threshold ``iso``: a bound copy.

        Never changes ``self`` or its children. Every node of the subtree is
        shallow-copied (``copy.copy``: per-element arrays are shared, not
        duplicated, so binding costs a few attribute copies per node whatever
        the number of balls), the copy's ``iso`` is set and its
        threshold-dependent state refreshed by :meth:`on_bind`. The copy
        serializes exactly like the original (``to_dict`` does not store the
        threshold; the scene file does).

        Returns
        -------
        Node
            The bound copy.
        """
        iso = float(iso)
        node = copy.copy(self)
        node.iso = iso
        if self.children:
            node.children = tuple(c.bind(iso) for c in self.children)
        node.on_bind(iso)
        return node

    def on_bind(self, iso):
        """Refresh, on a freshly bound copy, the state that depends on ``iso``.

        Called by :meth:`bind` on the copy (never on a node in use): kernels
        calibrated to the threshold, caches keyed by it. Mutable caches
        must be replaced here, not updated in place, since the copy shares
        them with the original. Raise :class:`~implicit_addon.errors.ModelError`
        for a threshold the node cannot work with. The default does nothing.
        """

    def leaves(self):
        """All leaf primitives under this node, depth first."""
        if not self.children:
            yield self
            return
        for c in self.children:
            yield from c.leaves()

    def element_count(self):
        """Number of skeletal elements (balls, segments, triangles...)."""
        return sum(c.element_count() for c in self.children) if self.children else 1

    def accumulate_attributes(self, points, acc, index=None):
        """Add each leaf's share of per-vertex attributes into ``acc``.

        ``index`` maps rows of ``points`` to rows of the accumulator
        (``None`` = identity). Inner nodes recurse; warps pass warped points;
        leaves call :meth:`AttributeAccumulator.add` with their own field.
        """
        for c in self.children:
            c.accumulate_attributes(points, acc, index)

    def describe(self):
        """One-line summary used by ``implicit_addon info``."""
        return self.type_name

    # -- convenience ---------------------------------------------------
    def normals(self, points):
        """Outward unit normals ``-grad F / |grad F|`` (inside is ``F > T``)."""
        g = self.gradients(points)
        n = np.linalg.norm(g, axis=1, keepdims=True)
        return -g / np.where(n > 0, n, 1.0)

    def classify(self, points, tol=1e-9):
        """+1 inside, 0 on the surface (``|F - T| <= tol``), -1 outside."""
        v = self.values(points) - self.iso
        return np.where(np.abs(v) <= tol, 0, np.where(v > 0, 1, -1))

    # -- composition (fogleman/sdf style) ------------------------------
    def __or__(self, other):
        """``a | b``: hard union (:class:`~implicit_addon.nodes.csg.Union`)."""
        return compose("|", self, other)

    def __and__(self, other):
        """``a & b``: hard intersection (:class:`~implicit_addon.nodes.csg.Intersection`)."""
        return compose("&", self, other)

    def __sub__(self, other):
        """``a - b``: hard difference (:class:`~implicit_addon.nodes.csg.Difference`)."""
        return compose("-", self, other)

    def __add__(self, other):
        """``a + b``: soft blend, the field sum (:class:`~implicit_addon.nodes.blends.Sum`)."""
        return compose("+", self, other)


#: The node class each operator of :class:`Node` builds: ``|`` Union, ``&``
#: Intersection, ``-`` Difference (``nodes/csg.py``) and ``+`` Sum
#: (``nodes/blends.py``). Those classes derive from Node, so this module
#: cannot import them; each registers itself here with :func:`operator_node`
#: when its module loads (importing :mod:`implicit_addon`, or any of its
#: modules, loads them all).
OPERATOR_NODES = {}


def operator_node(op):
    """Class decorator: ``a <op> b`` builds ``cls([a, b])`` (``op`` one of ``| & - +``)."""
    if op not in ("|", "&", "-", "+"):
        raise ValueError(f"not a node operator: {op!r}")

    def decorate(cls):
        OPERATOR_NODES[op] = cls
        return cls

    return decorate


def compose(op, a, b):
    """The node ``a <op> b`` (see :data:`OPERATOR_NODES`)."""
    cls = OPERATOR_NODES.get(op)
    if cls is None:
        raise TypeError(f"'a {op} b' needs the node families: import implicit_addon first")
    return cls([a, b])


def central_difference_gradient(f, p, h):
    """Gradient of scalar field ``f`` at ``p`` (N, 3) by central differences."""
    g = np.empty_like(p)
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = h
        g[:, axis] = (f(p + d) - f(p - d)) / (2.0 * h)
    return g


class Primitive(Node):
    """A leaf with a 4x4 local-to-world ``transform`` and display attributes.

    Subclasses implement the local field with :meth:`local_evaluate`,
    :meth:`local_bounds`, :meth:`local_support` and :meth:`local_interval`
    in the primitive's own frame; this class maps points, gradients and
    boxes through the transform. A non-uniform scale turns a ball into an
    ellipsoid (the field is then evaluated at the inverse-mapped point, so
    it is no longer a distance field; the threshold surface is exact).

    Parameters
    ----------
    transform : array_like (4, 4), optional
        Local-to-world matrix (must be invertible).
    color : sequence of 4 floats, optional
        RGBA carried to mesh vertices.
    material : int, optional
        Material slot index carried to mesh vertices.
    name : str, optional
        Element name (shown as the dominant element).
    """

    type_name = "primitive"

    def __init__(self, transform=None, color=(0.8, 0.8, 0.8, 1.0), material=0, name=""):
        m = np.eye(4) if transform is None else np.asarray(transform, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ValueError("transform must be a finite 4x4 matrix")
        self.transform = m
        self._identity = bool(np.allclose(m, _EYE4))
        if not (m != _EYE4).any():  # no transform: no LAPACK calls (tiny ones cost 20 us each)
            self.inverse, self._inv_norm = _EYE4.copy(), 1.0
        else:
            if abs(np.linalg.det(m[:3, :3])) < 1e-12:
                raise ValueError("transform must be invertible (zero scale?)")
            self.inverse = np.linalg.inv(m)
            # Operator norm of the inverse linear part: how much the transform
            # amplifies gradients (for Lipschitz/interval bounds).
            self._inv_norm = float(np.linalg.norm(self.inverse[:3, :3], 2))
        self.color = tuple(float(c) for c in color)
        self.material = int(material)
        self.name = name

    # -- frame mapping -------------------------------------------------
    def to_local(self, points):
        p = as_points(points)
        if self._identity:
            return p
        return p @ self.inverse[:3, :3].T + self.inverse[:3, 3]

    def _box_to_local(self, lo, hi):
        if self._identity:
            return lo, hi
        a = self.inverse[:3, :3]
        c = 0.5 * (lo + hi) @ a.T + self.inverse[:3, 3]
        e = 0.5 * (hi - lo) @ np.abs(a).T
        return c - e, c + e

    def _box_to_world(self, box):
        if box is None or self._identity:
            return box
        return box.transformed(self.transform)

    # -- Node API --------------------------------------------------------
    def values(self, points):
        return self.local_values(self.to_local(points))

    def evaluate(self, points):
        v, g = self.local_evaluate(self.to_local(points))
        if not self._identity:
            g = g @ self.inverse[:3, :3]  # grad_world = A^T grad_local
        return v, g

    def bounds(self, level=None):
        level = self.iso if level is None else level
        return self._box_to_world(self.local_bounds(level))

    def support(self):
        return self._box_to_world(self.local_support())

    def interval(self, lo, hi):
        return self.local_interval(*self._box_to_local(np.asarray(lo), np.asarray(hi)))

    def accumulate_attributes(self, points, acc, index=None):
        first = acc.new_elements([self.name or self.type_name], chart=self.rest_chart)
        v = self.values(points)
        rows = np.arange(len(v)) if index is None else np.asarray(index)
        hit = v > 0
        extra = {}  # rest coordinates only when asked for (acc.rest)
        if acc.rest is not None:
            extra["rest"] = self.rest_coordinates(self.to_local(as_points(points)[hit]))
        acc.add(rows[hit], v[hit], self.color, self.material, first, **extra)

    # -- rest coordinates (textures that stick) ------------------------------
    def rest_coordinates(self, local_points):
        """Rest coordinates (K, 3) of points given in this primitive's own frame.

        The default is the local point itself: the position relative to the
        primitive's ``transform`` at the current frame (un-translated,
        un-rotated, un-scaled), so the coordinates move with the primitive.
        Skeletons whose shape is their animation override it (a polyline
        straightens itself, :meth:`.skeletons.Polyline.rest_coordinates`).
        """
        return local_points

    def rest_chart(self, rest, elements):
        """Texture coordinates (K, 2) of blended rest coordinates (``elements`` ignored here).

        The default is :func:`.attributes.spherical_chart` around the local
        ``z`` axis; primitives with a natural parameterization override it.
        """
        return spherical_chart(rest)

    # -- to implement ------------------------------------------------------
    def local_values(self, points):
        return self.local_evaluate(points)[0]

    def local_evaluate(self, points):
        raise NotImplementedError

    def local_bounds(self, level):
        return None

    def local_support(self):
        return None

    def local_interval(self, lo, hi):
        n = len(lo)
        return np.full(n, -np.inf), np.full(n, np.inf)

