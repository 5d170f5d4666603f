"""Balls: many point (and ellipsoid) primitives in one vectorized node.

The field of ``M`` balls is the classic metaball sum of Blinn's blobby
molecules [1]_ and the Wyvills' soft objects [2]_::

    F(p) = sum_i  w_i * k( |A_i (p - c_i)| / R_i )

with centers ``c_i``, radii ``R_i``, weights ``w_i`` (negative subtracts) and
one falloff kernel ``k`` (:mod:`.kernels`). ``A_i`` is the inverse of the
ball's local-to-world linear map ``L_i`` (identity for a sphere): a
non-uniform scale and rotation make the ball an ellipsoid whose semi-axes
are the columns of ``R_i L_i``. With the ``blender`` kernel and the weight
as stiffness this is Blender's Metaball field for ball and ellipsoid
elements, ``s * (1 - r^2/R^2)^3`` (``mball_tessellate.cc``, ``densfunc``).

The node holds and validates the balls and reads and writes them in scene
files; its field is evaluated by :class:`..packed.points.PointElements`
(the packed-leaf protocol: a ``balls`` node is a pack of one, and the balls
leaves of one sum are evaluated as one pack), which touches only the
(point, ball) pairs where the point lies in the ball's support box, so 1000
balls cost what their overlap costs, not ``N * M``.

Scene types: ``"balls"`` (many), ``"ball"`` (one point) and
``"ellipsoid"`` (one point with per-axis scale and a rotation).

References
----------
.. [1] J. F. Blinn, "A Generalization of Algebraic Surface Drawing," ACM
       Transactions on Graphics, vol. 1, no. 3, pp. 235-256, 1982.
.. [2] G. Wyvill, C. McPheeters and B. Wyvill, "Data Structure for Soft
       Objects," The Visual Computer, vol. 2, no. 4, pp. 227-234, 1986.
"""

import numpy as np

from ..errors import ModelError
from ..field import validate as V
from ..field.kernels import make_kernel
from ..field.node import Node, as_points
from ..packed.elements import IndexedNames, rgba
from ..packed.pack import Pack
from ..packed.points import PointElements
from ..scene.registry import register
from .leaf_files import kernel_dict, kernel_from

_GREY = (0.8, 0.8, 0.8, 1.0)
_GREY_RGBA = np.array(_GREY)
_EYE = np.eye(3)
_NEAR_EYE = 1e-8 + 1e-5 * _EYE  # numpy.allclose's default tolerance against the identity


def quaternion_matrix(q):
    """3x3 rotation of a unit quaternion ``(w, x, y, z)`` (Blender's order)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class Balls(Node):
    """``M`` balls or ellipsoids summed with one kernel.

    Parameters
    ----------
    centers : array_like (M, 3)
    radii : array_like (M,)
        Kernel radii ``R_i > 0`` (the support radius of compact kernels).
    weights : array_like (M,), optional
        ``w_i`` (default 1); negative weights subtract. For the ``blender``
        kernel this is Blender's stiffness.
    matrices : array_like (M, 3, 3) or (M, 4, 4), optional
        Local-to-world linear map of each ball (rotation times scale); a
        4x4's translation is added to the center.
    kernel : Kernel or str
        Falloff (default ``"blender"``); calibrated by :meth:`bind`.
    colors : array_like (M, 4) or (M, 3), optional
    materials : array_like (M,) of int, optional
    names : list of str, optional
    transform : array_like (4, 4), optional
        Applied to every ball (centers and matrices) at construction.
    """

    type_name = "balls"

    def __init__(self, centers, radii, weights=None, matrices=None, kernel="blender",
                 colors=None, materials=None, names=None, transform=None):
        c = np.array(centers, dtype=np.float64).reshape(-1, 3)
        m = len(c)
        r = _per_element(radii, m, np.float64)
        w = np.ones(m) if weights is None else _per_element(weights, m, np.float64)
        if m == 0:
            raise ValueError("balls: needs at least one ball")
        if not (np.isfinite(c).all() and np.isfinite(r).all() and np.isfinite(w).all()):
            raise ValueError("balls: centers, radii and weights must be finite")
        if (r <= 0).any():
            raise ValueError(f"balls: radius {int(np.argmax(r <= 0))} must be > 0")
        # c is not written in place below (a transform makes a new array): no copy of 10^5 centers
        self._input = dict(centers=c, matrices=None if matrices is None else np.array(matrices, float),
                           transform=None if transform is None else np.array(transform, float))
        lin = None
        if matrices is not None:
            mats = np.asarray(matrices, dtype=np.float64)
            if mats.shape == (m, 4, 4):
                c = c + mats[:, :3, 3]
                mats = mats[:, :3, :3]
            if mats.shape != (m, 3, 3) or not np.isfinite(mats).all():
                raise ValueError(f"balls: matrices must be finite with shape ({m}, 3, 3) or ({m}, 4, 4)")
            lin = mats.copy()
        if transform is not None:
            t = self._input["transform"]
            if t.shape != (4, 4) or not np.isfinite(t).all():
                raise ValueError("balls: transform must be a finite 4x4 matrix")
            c = c @ t[:3, :3].T + t[:3, 3]
            tl = t[:3, :3]
            lin = np.repeat(tl[None], m, axis=0) if lin is None else np.einsum("ij,mjk->mik", tl, lin)
        if lin is not None and (np.abs(lin - _EYE) <= _NEAR_EYE).all():  # np.allclose(lin, I), cheaper
            lin = None
        if lin is not None:
            det = np.abs(np.linalg.det(lin))
            if (det < 1e-12).any():
                bad = int(np.argmax(det < 1e-12))
                raise ValueError(f"balls: matrix {bad} is not invertible (zero scale?)")
        self.centers = c
        self.radii = r
        self.weights = w
        self.linear = lin  # local-to-world (M,3,3) or None
        self.inv = None if lin is None else np.linalg.inv(lin)
        self.kernel = make_kernel(kernel) if isinstance(kernel, str) else kernel
        # the defaults are read-only views of one value: 10^5 particles allocate no colors of their own
        self.colors = (np.broadcast_to(_GREY_RGBA, (m, 4)) if colors is None
                       else rgba(colors, m, "balls: colors"))
        self.materials = (np.broadcast_to(np.int64(0), (m,)) if materials is None
                          else _per_element(materials, m, np.int64))
        # the default names are made only when read (10^6 particles have no names of their own)
        self.names = IndexedNames("ball", m) if names is None else [str(s) for s in names]
        if len(self.names) != m:
            raise ValueError(f"balls: {len(self.names)} names for {m} balls")
        self.name = ""
        self._pack = None

    # -- tree -------------------------------------------------------------
    def on_bind(self, iso):
        # The kernel is calibrated to the threshold (Gaussian); the copy gets its own,
        # and its own pack (the one it shares with the original holds the old kernel).
        self.kernel = self.kernel.bind(iso)
        self._pack = None

    def element_count(self):
        return len(self.centers)

    def describe(self):
        label = f" {self.name!r}" if self.name else ""
        if len(self.centers) == 1 and self.type_name != "balls":
            return f"{self.type_name}{label} (radius {self.radii[0]:g}, weight {self.weights[0]:g}, " \
                f"kernel {self.kernel.name})"
        kind = "ellipsoids" if self.linear is not None else "balls"
        return f"{self.type_name}{label} ({len(self.centers)} {kind}, kernel {self.kernel.name})"

    # -- the packed-leaf protocol ----------------------------------------------------
    def packed_elements(self):
        """These balls as :class:`..packed.points.PointElements` (see :mod:`..packed`)."""
        return self.pack.elements

    @property
    def pack(self):
        """The pack of one evaluating this node (rebuilt when the kernel is rebound)."""
        if self._pack is None:
            el = PointElements(np.zeros(len(self.centers), np.int64), self.names, {"kernel": self.kernel},
                               linear=self.linear, inv_linear=self.inv, centers=self.centers,
                               radii=self.radii, weights=self.weights, colors=self.colors,
                               materials=self.materials)
            self._pack = Pack(el, [self])
        return self._pack

    def support_boxes(self):
        """Per-ball support boxes ``(lo (M,3), hi (M,3))``: the field is 0 outside."""
        return self.pack.elements.support_boxes()

    # -- evaluation (PointElements) -------------------------------------------------
    def values(self, points):
        return self.pack.evaluate(as_points(points), gradient=False)[0]

    def evaluate(self, points):
        return self.pack.evaluate(as_points(points))

    def block_values(self, origins, step, n, dtype=np.float32):
        """Field on ``n^3`` lattices ``origins[b] + step * (i, j, k)``, ``(B, n, n, n)``.

        The polygonizer's fast path (:meth:`..packed.points.PointElements.sum_block_values`):
        shared face samples of neighbouring blocks are bitwise equal.
        """
        return self.pack.block_values(origins, step, n, dtype)

    def evaluate_in_blocks(self, points, point_block, origins, step, n, dtype=np.float64, values=True):
        """:meth:`evaluate` for points known to lie in the last sampled blocks (no spatial query)."""
        return self.pack.evaluate_in_blocks(as_points(points), point_block, origins, step, n, dtype, values)

    def accumulate_attributes_in_blocks(self, points, acc, point_block, origins, step, n):
        """:meth:`accumulate_attributes` for points in the last sampled blocks."""
        first = acc.new_elements(self.names)
        self.pack.accumulate_attributes_in_blocks(as_points(points), acc, first + np.arange(len(self.names)),
                                                  point_block, origins, step, n)

    def accumulate_attributes(self, points, acc, index=None):
        first = acc.new_elements(self.names)
        self.pack.accumulate_attributes(as_points(points), acc, first + np.arange(len(self.names)), index)

    # -- culling ---------------------------------------------------------------------
    def support(self):
        return self.pack.support()

    def ball_bounds(self, level=None):
        """Per-ball boxes ``(lo, hi, keep)`` whose union holds ``{F > level}``
        (:meth:`..packed.points.PointElements.ball_bounds`)."""
        return self.pack.elements.ball_bounds(self.iso if level is None else level)

    def bounds(self, level=None):
        return self.pack.elements.sum_bounds(self.iso if level is None else level)

    def interval(self, lo, hi):
        """Conservative ``(fmin, fmax)`` of ``F`` over boxes, vectorized."""
        return self.pack.interval(lo, hi)

    # -- scene files -----------------------------------------------------------------
    def to_dict(self):
        d = {
            "type": "balls",
            "centers": self._input["centers"].tolist(),
            "radii": self.radii.tolist(),
            "weights": self.weights.tolist(),
        }
        if self._input["matrices"] is not None:
            d["matrices"] = self._input["matrices"].tolist()
        if self._input["transform"] is not None:
            d["transform"] = self._input["transform"].tolist()
        d.update(kernel_dict(self.kernel))
        d["colors"] = self.colors.tolist()
        d["materials"] = self.materials.tolist()
        d["names"] = list(self.names)
        if self.name:
            d["name"] = self.name
        return d

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, {"centers", "radii", "weights", "matrices", "transform", "kernel",
                               "kernel_params", "colors", "materials", "names"})
        c = V.get_array(d, "centers", path, (-1, 3))
        m = len(c)
        radii = _per_ball(d, "radii", path, m, None, positive=True)
        weights = _per_ball(d, "weights", path, m, 1.0)
        mats = None
        if "matrices" in d:
            p = V.join(path, "matrices")
            a = np.asarray(d["matrices"], dtype=object)
            shape = (m, 4, 4) if a.ndim == 3 and a.shape[1:] == (4, 4) else (m, 3, 3)
            mats = V.array(d["matrices"], p, shape)
            det = np.abs(np.linalg.det(mats[:, :3, :3]))
            if np.any(det < 1e-12):
                raise ModelError(f"{p}[{int(np.argmax(det < 1e-12))}]", "must be invertible (zero scale?)")
        transform = V.get_matrix4(d, "transform", path)
        kernel = kernel_from(d, path)
        colors = None
        if "colors" in d:
            p = V.join(path, "colors")
            a = V.array(d["colors"], p, (m, -1), nonnegative=True)
            if a.shape[1] not in (3, 4):
                raise ModelError(p, "each color must have 3 or 4 components (RGB or RGBA)")
            colors = a
        materials = None
        if "materials" in d:
            materials = V.array(d["materials"], V.join(path, "materials"), (m,), nonnegative=True)
            bad = materials != np.round(materials)
            if bad.any():
                raise ModelError(f"{V.join(path, 'materials')}[{int(np.argmax(bad))}]", "must be an integer")
        names = None
        if "names" in d:
            p = V.join(path, "names")
            names = d["names"]
            if not isinstance(names, list) or len(names) != m:
                raise ModelError(p, f"must be an array of {m} strings")
            for i, s in enumerate(names):
                if not isinstance(s, str):
                    raise ModelError(f"{p}[{i}]", f"must be a string, got {V.type_name(s)}")
        node_name = V.get_string(d, "name", path, "")
        try:
            node = cls(c, radii, weights, mats, kernel, colors, materials, names, transform)
        except ValueError as e:
            raise ModelError(path, str(e)) from None
        node.name = node_name
        return node


def _per_element(x, m, dtype):
    """``x`` (one value, or one per ball) as a fresh (m,) array (``np.broadcast_to``'s rules, cheaper)."""
    a = np.array(x, dtype=dtype).reshape(-1) if np.ndim(x) else np.array([x], dtype=dtype)
    if len(a) == m:
        return a
    if len(a) == 1:
        return np.full(m, a[0], dtype=dtype)
    raise ValueError(f"balls: {len(a)} values for {m} balls")


def _per_ball(d, key, path, m, default, **limits):
    """A per-ball number list of length ``m``, or one number for all."""
    if key not in d:
        if default is None:
            raise ModelError(V.join(path, key), "missing")
        return np.full(m, default)
    v = d[key]
    p = V.join(path, key)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return np.full(m, V.number(v, p, **limits))
    return V.array(v, p, (m,), **limits)


class Ball(Balls):
    """One point primitive: ``w * k(|p - c| / R)`` (``"ball"`` in scene files).

    ``transform`` (4x4) places the ball; a non-uniform scale makes it an
    ellipsoid.
    """

    type_name = "ball"

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, weight=1.0, kernel="blender",
                 color=_GREY, material=0, name="", transform=None):
        super().__init__([center], [radius], [weight], None, kernel, [color], [material],
                         [name or "ball"], transform)
        self.name = name

    def to_dict(self):
        d = {"type": self.type_name, "center": self._input["centers"][0].tolist(),
             "radius": float(self.radii[0]), "weight": float(self.weights[0])}
        return _single_dict(self, d)

    _KEYS = frozenset({"type", "name", "comment", "center", "radius", "weight", "kernel", "kernel_params",
                       "color", "material", "transform"})

    @classmethod
    def from_dicts(cls, dicts, paths):
        """Many ``ball`` dicts (siblings) at once, or None to read them one by one.

        Only plain, valid dicts are taken (the checks of :meth:`from_dict`,
        vectorized); anything else (another key, a wrong type, a bad value)
        returns None, so :meth:`from_dict` names the exact error.
        """
        n = len(dicts)
        if n < 8 or any(not (d.keys() <= cls._KEYS) for d in dicts):
            return None
        spec = {(d.get("kernel", "blender"), repr(d.get("kernel_params", {}))) for d in dicts}
        if len(spec) != 1:
            return None
        try:
            nums = [_plain_numbers(d, k, default, size) for k, default, size in _BULK_FIELDS for d in dicts]
            names = [d.get("name", "") for d in dicts]
            kernel = kernel_from(dicts[0], paths[0])
        except (TypeError, ValueError):  # ModelError too: the one-by-one path names it
            return None
        if nums.count(None) or any(not isinstance(x, str) for x in names):
            return None
        k = len(_BULK_FIELDS)
        cols = [np.array(nums[i * n:(i + 1) * n], dtype=np.float64) for i in range(k)]
        center, radius, weight, color, material, transform = cols
        if color.shape[1] == 3:
            color = np.concatenate([color, np.ones((n, 1))], axis=1)
        t = transform.reshape(n, 4, 4)
        lin = t[:, :3, :3]
        det = np.abs(np.linalg.det(lin))
        if (not np.isfinite(np.concatenate([c.reshape(n, -1) for c in cols], axis=1)).all()
                or (radius <= 0).any() or (color < 0).any() or (material < 0).any()
                or (material != np.round(material)).any() or (det < 1e-12).any()):
            return None
        world = np.einsum("nij,nj->ni", lin, center) + t[:, :3, 3]
        plain = np.all(np.abs(lin - _EYE) <= _NEAR_EYE, axis=(1, 2))
        inv = np.zeros_like(lin)
        if not plain.all():
            inv[~plain] = np.linalg.inv(lin[~plain])
        given = [("transform" in d) for d in dicts]
        out = []
        for i in range(n):
            b = cls.__new__(cls)
            b._input = dict(centers=center[i:i + 1].copy(), matrices=None,
                            transform=t[i].copy() if given[i] else None)
            b.centers, b.radii = world[i:i + 1].copy(), radius[i:i + 1].copy()
            b.weights = weight[i:i + 1].copy()
            b.linear = None if plain[i] else lin[i:i + 1].copy()
            b.inv = None if plain[i] else inv[i:i + 1].copy()
            b.kernel, b.colors = kernel, color[i:i + 1].copy()
            b.materials = material[i:i + 1].astype(np.int64)
            b.names, b.name, b._pack = [names[i] or "ball"], names[i], None
            out.append(b)
        return out

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, {"center", "radius", "weight", "kernel", "kernel_params", "color",
                               "material", "transform"})
        kw = _single_fields(d, path)
        transform = V.get_matrix4(d, "transform", path)  # outside the try: ModelError is a ValueError
        try:
            return cls(transform=transform, **kw)
        except ValueError as e:
            raise ModelError(path, str(e)) from None


#: (key, default, number of values) of the numeric fields :meth:`Ball.from_dicts` reads.
_BULK_FIELDS = (("center", (0.0, 0.0, 0.0), 3), ("radius", 1.0, 0), ("weight", 1.0, 0),
                ("color", (0.8, 0.8, 0.8, 1.0), 4), ("material", 0, 0),
                ("transform", ((1.0, 0, 0, 0), (0, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0)), 16))


def _plain_numbers(d, key, default, size):
    """Field ``key`` of ``d`` as a flat list of ``size`` numbers (a number if 0), or None."""
    v = d.get(key, default)
    if size == 0:
        return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None
    if key == "transform":
        rows = isinstance(v, (list, tuple)) and len(v) == 4
        if not (rows and all(isinstance(r, (list, tuple)) and len(r) == 4 for r in v)):
            return None
        v = [x for r in v for x in r]
    elif key == "color" and isinstance(v, (list, tuple)) and len(v) == 3:
        v = list(v) + [1.0]
    if not (isinstance(v, (list, tuple)) and len(v) == size):
        return None
    if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        return None
    return v


def _single_dict(node, d):
    """Finish a one-element node's dict (ball, ellipsoid): kernel, display fields, transform."""
    d.update(kernel_dict(node.kernel))
    d.update(color=node.colors[0].tolist(), material=int(node.materials[0]))
    if node.name:
        d["name"] = node.name
    if node._input["transform"] is not None:
        d["transform"] = node._input["transform"].tolist()
    return d


def _single_fields(d, path):
    return dict(
        center=V.get_vec3(d, "center", path, np.zeros(3)),
        radius=V.get_number(d, "radius", path, 1.0, positive=True),
        weight=V.get_number(d, "weight", path, 1.0),
        kernel=kernel_from(d, path),
        color=V.get_color(d, "color", path),
        material=V.get_number(d, "material", path, 0, nonnegative=True, integer=True),
        name=V.get_string(d, "name", path, ""),
    )


class Ellipsoid(Balls):
    """A point primitive stretched by per-axis ``scale`` and turned by ``rotation``.

    Semi-axes of the kernel support are ``R * scale`` along the rotated
    axes; the field is ``w * k(|S^-1 Q^T (p - c)| / R)`` (Blender's
    ellipsoid element: ``densfunc`` divides the local offset by ``exp*``).

    Parameters
    ----------
    scale : (3,) positive floats
    rotation : quaternion ``(w, x, y, z)``, optional
    """

    type_name = "ellipsoid"

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, scale=(1.0, 1.0, 1.0),
                 rotation=(1.0, 0.0, 0.0, 0.0), weight=1.0, kernel="blender", color=_GREY,
                 material=0, name="", transform=None):
        scale = np.asarray(scale, dtype=np.float64)
        if scale.shape != (3,) or np.any(~np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError("ellipsoid: scale must be 3 numbers > 0")
        rotation = np.asarray(rotation, dtype=np.float64)
        if rotation.shape != (4,) or not np.all(np.isfinite(rotation)) or np.linalg.norm(rotation) == 0:
            raise ValueError("ellipsoid: rotation must be a non-zero quaternion (w, x, y, z)")
        lin = quaternion_matrix(rotation) * scale[None, :]
        super().__init__([center], [radius], [weight], lin[None], kernel, [color], [material],
                         [name or "ellipsoid"], transform)
        self.scale, self.rotation, self.name = scale, rotation, name

    def to_dict(self):
        d = {"type": self.type_name, "center": self._input["centers"][0].tolist(),
             "radius": float(self.radii[0]), "scale": self.scale.tolist(),
             "rotation": self.rotation.tolist(), "weight": float(self.weights[0])}
        return _single_dict(self, d)

    @classmethod
    def from_dict(cls, d, path):
        V.check_keys(d, path, {"center", "radius", "scale", "rotation", "weight", "kernel",
                               "kernel_params", "color", "material", "transform"})
        kw = _single_fields(d, path)
        scale = V.get_array(d, "scale", path, (3,), np.ones(3), positive=True)
        rot = V.get_array(d, "rotation", path, (4,), np.array([1.0, 0, 0, 0]))
        if np.linalg.norm(rot) == 0:
            raise ModelError(V.join(path, "rotation"), "must be a non-zero quaternion (w, x, y, z)")
        transform = V.get_matrix4(d, "transform", path)  # outside the try: ModelError is a ValueError
        try:
            return cls(scale=scale, rotation=rot, transform=transform, **kw)
        except ValueError as e:
            raise ModelError(path, str(e)) from None


for _cls in (Balls, Ball, Ellipsoid):
    register(_cls)

__all__ = ["Balls", "Ball", "Ellipsoid", "quaternion_matrix"]
