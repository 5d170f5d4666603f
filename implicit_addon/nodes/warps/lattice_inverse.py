"""The inverse of a Bernstein lattice: ``X(s) = p`` solved by projected, damped Newton iteration.

For points ``p`` of the lattice frame, :func:`solve` finds lattice
coordinates ``s`` in ``[0, 1]^3`` with ``X(s) = p`` to ``1e-10`` of the
lattice size: first from the undeformed coordinates (enough for moderate
lattices), then, for the points that did not converge, from the centre of
the best of the lattice's parameter cells whose image box holds ``p``
(:class:`.bernstein.BernsteinLattice`). A folded (non-injective) lattice has
several pre-images; the one nearest that cell's centre is taken. A point
with no pre-image (its solution lies outside the cube) is reported as not
converged.
"""

import numpy as np

from ...field.spatial import candidate_pairs

#: Newton steps per start.
NEWTON_ITERATIONS = 30


def solve(lattice, p, iterations=NEWTON_ITERATIONS):
    """Lattice coordinates ``s`` (N, 3) in ``[0, 1]^3`` with ``X(s) = p``, and a converged mask (N,)."""
    s = np.clip((p - lattice.lo) / lattice.size, 0.0, 1.0)
    conv = newton(lattice, p, s, np.arange(len(p)), iterations)
    again = np.nonzero(~conv)[0]
    if len(again):
        s[again] = cell_starts(lattice, p[again])
        conv |= newton(lattice, p, s, again, iterations)
    return s, conv


def inverse_jacobians(lattice, s):
    """``diag(size) (dX/ds)^-1`` at lattice coordinates ``s`` (N, 3): the Jacobian of the pre-image map.

    Where ``dX/ds`` is singular (a fold of the lattice, or a lattice so
    deformed that its determinant is lost to rounding) the pre-image has no
    derivative: those rows are 0, like the points without a pre-image.
    An empty ``s`` gives an empty (0, 3, 3) array.
    """
    out = np.zeros((len(s), 3, 3))
    if len(s) == 0:
        return out
    _, J = lattice.forward(s, jacobian=True)
    with np.errstate(all="ignore"):
        det = np.linalg.det(J)
        scale = np.abs(J).max(axis=(1, 2)) ** 3
        ok = np.isfinite(det) & (np.abs(det) > 1e-12 * scale) & np.all(np.isfinite(J), axis=(1, 2))
        if ok.any():
            out[ok] = lattice.size[None, :, None] * np.linalg.inv(J[ok])
    out[~np.all(np.isfinite(out), axis=(1, 2))] = 0.0
    return out


def cell_starts(lattice, p):
    """Newton restart per point: centre of the nearest cell whose image box holds it."""
    s0 = np.clip((p - lattice.lo) / lattice.size, 0.0, 1.0)
    pi, ci = candidate_pairs(p, lattice.cell_img_lo, lattice.cell_img_hi)
    if len(pi):
        d2 = np.sum((lattice.cell_x[ci] - p[pi]) ** 2, axis=1)
        order = np.lexsort((d2, pi))
        pi, ci = pi[order], ci[order]
        first = np.ones(len(pi), dtype=bool)
        first[1:] = pi[1:] != pi[:-1]
        s0[pi[first]] = lattice.cell_s[ci[first]]
    return s0


def newton(lattice, p, s, todo, iterations=NEWTON_ITERATIONS):
    """Projected damped Newton on rows ``todo`` of ``s`` (in place); converged mask."""
    tol = 1e-10 * float(lattice.size.max())
    conv = np.zeros(len(p), dtype=bool)
    for _ in range(iterations):
        if len(todo) == 0:
            break
        X, J = lattice.forward(s[todo], jacobian=True)
        r = X - p[todo]
        good = np.linalg.norm(r, axis=1) < tol
        conv[todo[good]] = True
        todo, J, r = todo[~good], J[~good], r[~good]
        if len(todo) == 0:
            break
        regular = np.abs(np.linalg.det(J)) > 1e-300
        step = np.zeros_like(r)
        if regular.any():
            step[regular] = np.linalg.solve(J[regular], r[regular][:, :, None])[:, :, 0]
        # Damped (at most a quarter lattice per step) and projected on the cube.
        n = np.linalg.norm(step, axis=1, keepdims=True)
        step *= np.minimum(1.0, 0.25 / np.maximum(n, 1e-300))
        new = np.clip(s[todo] - step, 0.0, 1.0)
        # A point pinned against the cube (its solution lies outside the
        # lattice) stops moving: it has no pre-image, stop iterating it.
        moving = np.abs(new - s[todo]).max(axis=1) > 1e-13
        s[todo] = new
        todo = todo[moving]
    return conv


def to_cube_boundary(s):
    """Push lattice coordinates in ``[0, 1]^3`` to the nearest face of the cube."""
    s = s.copy()
    gap = np.minimum(s, 1.0 - s)
    axis = np.argmin(gap, axis=1)
    rows = np.arange(len(s))
    s[rows, axis] = np.where(s[rows, axis] < 0.5, 0.0, 1.0)
    return s
