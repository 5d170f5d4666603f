"""Sederberg-Parry free-form deformation (``ffd``) [1]_: the warp of a Bernstein lattice.

The polynomial and its cells are :mod:`.bernstein`, the numerical inverse
:mod:`.lattice_inverse`; this module is the node: which pre-image a point
takes (the deformed solid), evaluation with the exact gradient, culling, and
the scene-file form.

References
----------
.. [1] T. W. Sederberg and S. R. Parry, "Free-Form Deformation of Solid
       Geometric Models," Computer Graphics (Proc. SIGGRAPH '86), vol. 20,
       no. 4, pp. 151-160, 1986.
"""

import numpy as np

from ...errors import ModelError
from ...field.spatial import box_pairs
from ...field.validate import check_keys, get_array, get_matrix4, get_vec3, join
from ...scene.registry import register
from ..inner import boxes_affine
from .base import FramedWarp
from .bernstein import BernsteinLattice
from .lattice_inverse import NEWTON_ITERATIONS, inverse_jacobians, solve, to_cube_boundary


@register
class FreeFormDeformation(FramedWarp):
    """Sederberg-Parry free-form deformation by a Bernstein lattice.

    The lattice spans the box ``[lo, hi]`` of its frame; a point with
    lattice coordinates ``s = (s, t, u) in [0, 1]^3`` moves to

    ``X(s, t, u) = sum_ijk B_i^l(s) B_j^m(t) B_k^n(u) P_ijk``

    (Sederberg & Parry 1986), ``P`` the ``(l+1) x (m+1) x (n+1)`` control
    points. An undisplaced lattice (``P`` on the regular grid) is the
    identity (linear precision of the Bernstein basis). Points outside the
    lattice box are not moved.

    **The deformed solid.** The warped shape is the image of the child's
    solid: a point ``p`` is inside when one of its pre-images is. ``p`` has
    the pre-image ``X^-1(p)`` inside the lattice (when the deformed lattice
    covers it) and, outside the rest box only, itself; the field is the
    child's value at the pre-image, the larger of the two where both exist,
    so material pushed out of the rest box is kept. A point of the rest box
    that the deformed lattice no longer covers has no pre-image (the
    material moved away): it takes the child's value on the rest box's
    boundary (at the nearest lattice-boundary pre-image), which is outside
    when the shape lies inside the lattice - keep it there, as in the
    original FFD, or displace only interior control points.

    **Inverse (numerical).** ``X(s) = p`` is solved by projected, damped
    Newton iteration in ``[0, 1]^3`` to ``1e-10`` of the lattice size
    (:func:`.lattice_inverse.solve`), restarted where needed from the
    centre of the best of ``CELLS^3`` parameter cells whose image box (the
    cell's re-expanded control points, :class:`.bernstein.BernsteinLattice`)
    holds ``p``. A folded (non-injective) lattice has several pre-images;
    the one nearest the best cell's centre is taken.
    The gradient is exact for a solved pre-image,
    ``J = diag(hi - lo) (dX/ds)^-1`` (chain rule through the implicit
    function theorem); where there is no pre-image it is taken as 0.

    **Culling.** The cell image boxes give tight, conservative pre-image
    boxes for ``interval`` and image boxes for ``bounds``.

    Parameters
    ----------
    child : Node
    lo, hi : array_like (3,)
        Corners of the undeformed lattice box, ``lo < hi`` (lattice frame).
    points : array_like (L, M, N, 3), optional
        Control points (lattice-frame positions), ``L, M, N >= 2``.
    shape : (int, int, int), optional
        With no ``points``: an undisplaced lattice of that many points.
    transform : array_like (4, 4), optional
        Lattice frame to world (a rotated or scaled lattice, e.g. a Blender
        Lattice object's matrix); default: the world frame.
    """

    type_name = "ffd"
    MAX_POINTS_PER_AXIS = 16
    NEWTON_ITERATIONS = NEWTON_ITERATIONS
    #: Parameter-space cells per axis used to seed Newton and bound images.
    CELLS = 8

    def __init__(self, child, lo, hi, points=None, shape=None, transform=None, name=""):
        super().__init__(child, None, transform, False, name)
        lo = np.asarray(lo, dtype=np.float64).reshape(3)
        hi = np.asarray(hi, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            raise ValueError("lattice box needs finite lo < hi on every axis")
        self.lo, self.hi, self.size = lo, hi, hi - lo
        if points is None:
            if shape is None:
                shape = (2, 2, 2)
            shape = tuple(int(x) for x in shape)
            if len(shape) != 3 or min(shape) < 2 or max(shape) > self.MAX_POINTS_PER_AXIS:
                raise ValueError(f"lattice shape must be 3 counts in 2..{self.MAX_POINTS_PER_AXIS}")
            grids = np.meshgrid(*[np.linspace(0.0, 1.0, n) for n in shape], indexing="ij")
            points = lo + np.stack(grids, axis=-1) * self.size
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 4 or points.shape[3] != 3 or min(points.shape[:3]) < 2 \
                or max(points.shape[:3]) > self.MAX_POINTS_PER_AXIS:
            raise ValueError(f"points must have shape (L, M, N, 3) with 2 <= L, M, N <= "
                             f"{self.MAX_POINTS_PER_AXIS}")
        if not np.all(np.isfinite(points)):
            raise ValueError("control points must be finite")
        self.points = points
        self.degrees = tuple(n - 1 for n in points.shape[:3])
        #: The polynomial and its parameter cells (evaluation, image boxes).
        self.lattice = BernsteinLattice(lo, hi, points, self.CELLS)
        self._boundary_cache = None

    def params(self):
        d = {"lo": self.lo.tolist(), "hi": self.hi.tolist(), "points": self.points.tolist()}
        d.update(self.frame_params())
        return d

    def describe(self):
        shape = "x".join(str(n) for n in self.points.shape[:3])
        label = f" {self.name!r}" if self.name else ""
        return f"{self.type_name}{label} ({shape} lattice, lo={self.lo.tolist()}, hi={self.hi.tolist()})"

    # -- the deformation and its pre-images ----------------------------------
    def local_forward(self, p):
        """The deformation in the lattice frame (outside the lattice: identity)."""
        return self.lattice.deform(p)

    def forward(self, points):
        """The deformation itself, for world points (outside the lattice: identity)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        q = p @ self.frame_inv[:3, :3].T + self.frame_inv[:3, 3]
        return self.local_forward(q) @ self.frame[:3, :3].T + self.frame[:3, 3]

    def _local_maps(self, q, jacobian):
        """Pre-images in the lattice frame.

        Returns ``(q0, J0, alt, q1, J1)``: the main pre-image of every point,
        and for the rows ``alt`` (outside the rest box, with a lattice
        pre-image) the second one (the lattice pre-image; the main one is
        the point itself).
        """
        n = len(q)
        inbox = self.lattice.box.contains(q)
        near = self.lattice.reach.contains(q) | inbox
        q0 = q.copy()
        J0 = np.broadcast_to(np.eye(3), (n, 3, 3)).copy() if jacobian else None
        alt = np.zeros(0, dtype=np.int64)
        q1 = np.zeros((0, 3))
        J1 = np.zeros((0, 3, 3)) if jacobian else None
        if not near.any():
            return q0, J0, alt, q1, J1
        idx = np.nonzero(near)[0]
        s, conv = solve(self.lattice, q[idx], self.NEWTON_ITERATIONS)
        rest = self.lo + s * self.size
        # (0, 3, 3) when nothing converged: the rows below index it with empty masks
        Jl = inverse_jacobians(self.lattice, s[conv]) if jacobian else None
        box_rows = inbox[idx]
        # Inside the rest box: the lattice pre-image, or the boundary one.
        main = box_rows & conv
        q0[idx[main]] = rest[main]
        if jacobian:
            J0[idx[main]] = Jl[box_rows[conv]]
        lost = box_rows & ~conv
        if lost.any():
            q0[idx[lost]] = self.lo + to_cube_boundary(s[lost]) * self.size
            if jacobian:
                J0[idx[lost]] = 0.0
        # Outside the rest box: itself, and the lattice pre-image if any.
        extra = ~box_rows & conv
        alt = idx[extra]
        q1 = rest[extra]
        if jacobian:
            J1 = Jl[~box_rows[conv]]
        return q0, J0, alt, q1, J1

    def _world_maps(self, points, jacobian):
        a, ai = self.frame[:3, :3], self.frame_inv[:3, :3]
        q = points @ ai.T + self.frame_inv[:3, 3]
        q0, J0, alt, q1, J1 = self._local_maps(q, jacobian)
        t = self.frame[:3, 3]
        if jacobian:
            J0 = np.einsum("ab,nbc,cd->nad", a, J0, ai)
            J1 = np.einsum("ab,nbc,cd->nad", a, J1, ai)
        return q0 @ a.T + t, J0, alt, q1 @ a.T + t, J1

    def inverse_map(self, points, jacobian=False):
        """Main pre-image ``(p0, J)`` (see the class notes; attributes use it)."""
        p0, J0, alt, p1, J1 = self._world_maps(points, jacobian)
        if len(alt):
            # Where both exist, the lattice pre-image is the one inside the child.
            v0, v1 = self.child.values(p0[alt]), self.child.values(p1)
            take = v1 > v0
            p0[alt[take]] = p1[take]
            if jacobian:
                J0[alt[take]] = J1[take]
        return p0, J0

    def values(self, points):
        p0, _, alt, p1, _ = self._world_maps(np.asarray(points, dtype=np.float64).reshape(-1, 3), False)
        v = self.child.values(p0)
        if len(alt):
            v[alt] = np.maximum(v[alt], self.child.values(p1))
        return v

    def evaluate(self, points):
        p0, J0, alt, p1, J1 = self._world_maps(np.asarray(points, dtype=np.float64).reshape(-1, 3), True)
        v, g = self.child.evaluate(p0)
        g = np.einsum("nji,nj->ni", J0, g)
        if len(alt):
            v1, g1 = self.child.evaluate(p1)
            g1 = np.einsum("nji,nj->ni", J1, g1)
            take = v1 > v[alt]
            v[alt[take]], g[alt[take]] = v1[take], g1[take]
        return v, g

    # -- culling ---------------------------------------------------------------
    def _boundary_interval(self):
        """Child's value range on the rest box's faces (where lost points look)."""
        if self._boundary_cache is not None and self._boundary_cache[0] == self.iso:
            return self._boundary_cache[1]
        lo, hi = self.lo, self.hi
        flo, fhi = [], []
        for axis in range(3):
            for end in (lo[axis], hi[axis]):
                a, b = lo.copy(), hi.copy()
                a[axis] = b[axis] = end
                flo.append(a)
                fhi.append(b)
        wlo, whi = boxes_affine(np.array(flo), np.array(fhi), self.frame)
        a, b = self.child.interval(wlo, whi)
        out = (float(a.min()), float(b.max()))
        self._boundary_cache = (self.iso, out)
        return out

    def interval(self, lo, hi):
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        nb = len(lo)
        llo, lhi = boxes_affine(lo, hi, self.frame_inv)
        # Pre-image box: the box itself where it leaves the rest box (identity),
        # plus the rest boxes of every cell whose image meets it.
        inside = np.all((llo >= self.lo) & (lhi <= self.hi), axis=1)
        plo = np.where(inside[:, None], np.inf, llo)
        phi = np.where(inside[:, None], -np.inf, lhi)
        bi, ci = box_pairs(llo, lhi, self.lattice.cell_img_lo, self.lattice.cell_img_hi)
        if len(bi):
            np.minimum.at(plo, bi, self.lattice.cell_rest_lo[ci])
            np.maximum.at(phi, bi, self.lattice.cell_rest_hi[ci])
        have = np.all(plo <= phi, axis=1)
        fmin, fmax = np.full(nb, np.inf), np.full(nb, -np.inf)
        if have.any():
            wlo, whi = boxes_affine(plo[have], phi[have], self.frame)
            fmin[have], fmax[have] = self.child.interval(wlo, whi)
        # Rest-box points the lattice no longer covers read the boundary faces.
        meets = np.all((lhi >= self.lo) & (llo <= self.hi), axis=1)
        if meets.any():
            a, b = self._boundary_interval()
            fmin[meets] = np.minimum(fmin[meets], a)
            fmax[meets] = np.maximum(fmax[meets], b)
        return fmin, fmax

    def local_preimage(self, lo, hi):  # pragma: no cover - interval() is overridden
        raise NotImplementedError

    def local_forward_box(self, lo, hi):
        parts_lo, parts_hi = [], []
        if not (np.all(lo >= self.lo) and np.all(hi <= self.hi)):
            parts_lo.append(lo)
            parts_hi.append(hi)  # the part outside the rest box stays put
        hit = np.all((self.lattice.cell_rest_hi >= lo) & (self.lattice.cell_rest_lo <= hi), axis=1)
        if hit.any():
            parts_lo.append(self.lattice.cell_img_lo[hit].min(axis=0))
            parts_hi.append(self.lattice.cell_img_hi[hit].max(axis=0))
        if np.all(hi >= self.lo) and np.all(lo <= self.hi):
            on_face = np.any((lo <= self.lo) | (hi >= self.hi))
            if on_face:  # boundary values can show anywhere the lattice vacated
                parts_lo.append(self.lo)
                parts_hi.append(self.hi)
        if not parts_lo:
            return np.full(3, np.inf), np.full(3, -np.inf)
        return np.min(parts_lo, axis=0), np.max(parts_hi, axis=0)

    def local_lipschitz(self, lo, hi):
        return np.inf  # never normalized

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children", "lo", "hi", "points", "shape", "transform"})
        (child,) = cls.read_children(d, path)
        lo = get_vec3(d, "lo", path)
        hi = get_vec3(d, "hi", path)
        for i in range(3):
            if not hi[i] > lo[i]:
                raise ModelError(f"{join(path, 'hi')}[{i}]", f"must be > lo[{i}] ({lo[i]:g})")
        if "points" in d and "shape" in d:
            raise ModelError(join(path, "shape"), "give either points or shape, not both")
        points = shape = None
        mx = cls.MAX_POINTS_PER_AXIS
        if "points" in d:
            pp = join(path, "points")
            points = get_array(d, "points", path, (-1, -1, -1, 3))
            for i, n in enumerate(points.shape[:3]):
                if not 2 <= n <= mx:
                    raise ModelError(pp, f"lattice needs 2..{mx} control points per axis, got shape "
                                         f"{list(points.shape)} (axis {i})")
        else:
            sv = get_array(d, "shape", path, (3,), [2, 2, 2])
            for i, n in enumerate(np.asarray(sv).tolist()):
                if int(n) != n or not 2 <= n <= mx:
                    raise ModelError(f"{join(path, 'shape')}[{i}]", f"must be an integer in 2..{mx}")
            shape = [int(n) for n in np.asarray(sv).tolist()]
        transform = get_matrix4(d, "transform", path, None)
        return cls(child, lo, hi, points, shape, transform, name=d.get("name", ""))


def ffd(node, lo, hi, points=None, shape=None, transform=None):
    """Free-form deform ``node`` by a Bernstein lattice over ``[lo, hi]``."""
    return FreeFormDeformation(node, lo, hi, points, shape, transform)
