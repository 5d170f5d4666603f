"""The branching rule of skeletal limbs: ``F = max(F_parent, sum F_children)``.

Where limbs branch, summing every limb's field bulges the joint: the parent
and all its children overlap there. Bloomenthal & Wyvill [1]_ join a parent
limb to its children by ``f(P) = max(f_parent(P), sum_i f_child_i(P)) - c``
(their surface is ``f = 0`` for the threshold ``c``; here the threshold is
the model's, so the node returns the max itself). The children still blend
with one another (their sum), but the parent no longer adds to them, so the
joint is at most as thick as the thicker of the parent and the children's
blend; for continuity at the shared endpoint the parent's field should
equal the children's sum there (with distance surfaces of equal kernels:
a parent weight ``n`` times the children's, which makes the parent the
thicker limb, as the paper notes).

References
----------
.. [1] J. Bloomenthal and B. Wyvill, "Interactive Techniques for Implicit
       Modeling," Computer Graphics (1990 Symposium on Interactive 3D
       Graphics), vol. 24, no. 2, pp. 109-116, 1990.
"""

import numpy as np

from ..field.bounds import union as box_union
from ..field.validate import check_keys
from ..scene.registry import register
from .inner import BlockValuesMixin, InnerNode, child_lipschitz, culled_evaluate, culled_values


@register
class Branch(BlockValuesMixin, InnerNode):
    """A limb's parent joined to its children: ``F = max(F_parent, sum_i F_child_i)``.

    The branching rule of Bloomenthal & Wyvill [1]_. The first child is the
    parent, the others its children. Local: where every child is 0 the
    field is 0 (``max(0, 0)``), so the support is the union of the
    children's supports. The gradient is the parent's where it dominates
    (ties go to the parent), the sum of the children's gradients elsewhere;
    like ``max`` the field has a crease where the two are equal (off the
    surface when the limbs meet at their shared endpoint with equal fields).

    Parameters
    ----------
    children : sequence of Node
        Parent first, then at least one child limb.

    References
    ----------
    .. [1] J. Bloomenthal and B. Wyvill, "Interactive Techniques for
           Implicit Modeling," Computer Graphics (1990 Symposium on
           Interactive 3D Graphics), vol. 24, no. 2, pp. 109-116, 1990.
    """

    type_name = "branch"
    min_children = 2

    @property
    def parent(self):
        return self.children[0]

    @property
    def limbs(self):
        return self.children[1:]

    def values(self, points):
        total = culled_values(self.limbs[0], points)
        for c in self.limbs[1:]:
            total = total + culled_values(c, points)
        return np.maximum(culled_values(self.parent, points), total)

    def evaluate(self, points):
        fp, gp = culled_evaluate(self.parent, points)
        v, g = culled_evaluate(self.limbs[0], points)
        v, g = v.copy(), g.copy()
        for c in self.limbs[1:]:
            cv, cg = culled_evaluate(c, points)
            v += cv
            g += cg
        first = fp >= v
        return np.where(first, fp, v), np.where(first[:, None], gp, g)

    def _combine_blocks(self, arrays):
        return np.maximum(arrays[0], sum(arrays[2:], arrays[1]))

    def support(self):
        return box_union(c.support() for c in self.children)

    def bounds(self, level=None):
        level = self.iso if level is None else level
        # F > level iff F_parent > level or sum F_i > level; for the sum, every F_i <= level / n
        # would give sum <= level (pigeonhole, any sign of level).
        share = level / len(self.limbs)
        return box_union([self.parent.bounds(level)] + [c.bounds(share) for c in self.limbs])

    def interval(self, lo, hi):
        # max and + are non-decreasing in every argument: the ends map through exactly.
        pmin, pmax = self.parent.interval(lo, hi)
        smin, smax = self.limbs[0].interval(lo, hi)
        for c in self.limbs[1:]:
            a, b = c.interval(lo, hi)
            smin, smax = smin + a, smax + b
        return np.maximum(pmin, smin), np.maximum(pmax, smax)

    def lipschitz(self):
        lp = child_lipschitz(self.parent)
        ls = [child_lipschitz(c) for c in self.limbs]
        if lp is None or any(v is None for v in ls):
            return None
        return float(max(lp, sum(ls)))

    @classmethod
    def from_dict(cls, d, path):
        check_keys(d, path, {"children"})
        return cls(cls.read_children(d, path), name=d.get("name", ""))


def branch(parent, *children):
    """``max(F_parent, sum F_children)``: a parent limb joined to its children (:class:`Branch`)."""
    if len(children) == 1 and isinstance(children[0], (list, tuple)):
        children = tuple(children[0])
    return Branch([parent, *children])
