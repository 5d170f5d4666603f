"""Blends that evaluate their leaf children as packs: ``sum`` and ``max``.

:class:`PackedBlend` is mixed into :class:`..nodes.blends.Sum` and
:class:`..nodes.blends.Max`. The node keeps its children as given (its scene
dict is the user's tree); on first use it sorts them into *groups*: the
leaves whose :meth:`packed_elements` share a :meth:`.elements.Elements.key`
are joined into one :class:`.pack.Pack`, every other child stays a group of
its own. The blend is then taken over groups: the sum of their fields, or
the maximum with ``numpy.argmax``'s rule (ties go to the first child).

Each group reads only the points inside its support (:func:`..nodes.inner.culled_evaluate`
for single children; a pack's spatial query for packs), so a blend of
``N`` leaves costs what their overlaps cost.
"""

import numpy as np

from ..field.attributes import spherical_chart
from ..field.bounds import union as box_union
from ..nodes.inner import culled_evaluate, culled_values
from .elements import Elements
from .pack import Pack
from .points import PointElements


def _calibration(node):
    """What the leaves' elements depend on besides their own parameters: the threshold
    their kernels are calibrated to (the one place the packs read it)."""
    return getattr(node, "iso", None)


class Groups:
    """The children of a blend sorted into packs and single children.

    Attributes
    ----------
    packs : list of (Pack, ndarray)
        Each pack with the child index of each of its leaves.
    members : list of list of Elements
        Per pack, its leaves' own element sets (for their attribute names).
    singles : list of int
        Children evaluated on their own.
    """

    def __init__(self, children, calibration):
        self.calibration = calibration
        buckets, self.singles = {}, []
        for i, c in enumerate(children):
            f = getattr(c, "packed_elements", None)
            el = f() if f is not None else None
            if not isinstance(el, Elements):
                self.singles.append(i)
                continue
            buckets.setdefault(el.key(), []).append((i, el))
        self.packs, self.members = [], []
        for members in buckets.values():
            if len(members) == 1:  # a pack of one: the child evaluates itself the same way
                self.singles.append(members[0][0])
                continue
            idx = np.array([i for i, _ in members], dtype=np.int64)
            els = [el for _, el in members]
            self.packs.append((Pack(type(els[0]).concat(els), [children[i] for i in idx]), idx))
            self.members.append(els)
        self.singles.sort()

    @classmethod
    def after_edit(cls, old, children, changed):
        """The groups of ``children`` when only ``children[i]`` for ``i`` in ``changed`` differ from
        the children ``old`` was made of, or None when that needs a fresh :class:`Groups`.

        A changed leaf of a pack of balls with as many balls as before and the
        same kernel keeps its place: the pack's arrays are copied with its rows
        replaced (the arrays :meth:`.points.PointElements.concat` would make,
        value for value); every other pack keeps its element set. Anything else
        (a leaf that joins or leaves a pack, another kind of pack) returns None.
        """
        where = {int(i): (k, j) for k, (_, idx) in enumerate(old.packs) for j, i in enumerate(idx)}
        edits = {}
        for i in changed:
            f = getattr(children[i], "packed_elements", None)
            el = f() if f is not None else None
            if i not in where:
                if isinstance(el, Elements):
                    return None  # a single child that may now join a pack
                continue
            k, j = where[i]
            was = old.members[k][j]
            if not (isinstance(el, PointElements) and type(el) is type(was) and el.key() == was.key()
                    and len(el.centers) == len(was.centers) and el.n_leaves == was.n_leaves):
                return None
            edits.setdefault(k, []).append((j, el))
        new = cls.__new__(cls)
        new.calibration, new.singles = old.calibration, list(old.singles)
        new.packs, new.members = [], []
        for k, ((pack, idx), members) in enumerate(zip(old.packs, old.members)):
            members = list(members)
            el = pack.elements
            if k in edits:
                for j, m in edits[k]:
                    members[j] = m
                el = _replaced_rows(el, members, [j for j, _ in edits[k]])
                if el is None:
                    return None
            new.packs.append((Pack(el, [children[i] for i in idx]), idx))
            new.members.append(members)
        return new


def _replaced_rows(el, members, changed):
    """``el`` (the concat of the old ``members``) with the rows of members ``changed`` taken from
    the new ``members`` (same counts), or None when its frames do not allow it."""
    starts = np.cumsum([0] + [len(m.centers) for m in members])
    arrays = {k: getattr(el, k).copy() for k in el.element_fields}
    names = list(el.names)
    linear, inv = el.linear, el.inv_linear
    if linear is not None:
        linear, inv = linear.copy(), inv.copy()
    for j in changed:
        m, rows = members[j], slice(starts[j], starts[j + 1])
        for k in el.element_fields:
            arrays[k][rows] = getattr(m, k)
        names[rows] = list(m.names)
        if (linear is None) != (m.linear is None):
            if linear is None:
                return None  # the pack gains frames: concat's identity rows elsewhere
            linear[rows], inv[rows] = np.eye(3), np.eye(3)
        elif linear is not None:
            linear[rows], inv[rows] = m.linear, m.inv_linear
    shared = members[0].shared if 0 in changed else el.shared
    return type(el)(el.leaf, names, shared, linear=linear, inv_linear=inv, **arrays)


class PackedBlend:
    """Mixin of ``sum`` and ``max``: children of one kind evaluated as packs.

    Subclasses set ``blend`` (``"sum"`` or ``"max"``).
    """

    blend = "sum"
    _groups_cache = None

    # -- groups ------------------------------------------------------------------
    def groups(self):
        g = self._groups_cache
        if g is None or g.calibration != _calibration(self):
            g = self._groups_cache = Groups(self.children, _calibration(self))
        return g

    def on_bind(self, iso):
        # the bound copy groups its own (bound) children; the cache it shares with the
        # original holds the original's
        self._groups_cache = None
        super().on_bind(iso)

    def adopt_groups(self, old, changed):
        """Group this blend's children from ``old``'s groups (``old``: a blend of the same type
        and threshold whose children were these but ``changed``), rows replaced where a changed
        leaf keeps its pack (:meth:`Groups.after_edit`); else they are grouped on first use."""
        g = old._groups_cache
        ok = g is not None and g.calibration == _calibration(self) and len(old.children) == len(self.children)
        self._groups_cache = Groups.after_edit(g, self.children, changed) if ok else None

    def _parts(self, p, gradient):
        """``(values, gradients, child index)`` of every group at ``p`` (the index per point for packs)."""
        g = self.groups()
        for pack, idx in g.packs:
            if self.blend == "sum":
                v, gr = pack.evaluate(p, "sum", gradient)
                yield v, gr, idx[0]
            else:
                v, gr, winner = pack.max_fields(p, gradient)
                yield v, gr, np.where(winner >= 0, idx[np.maximum(winner, 0)], idx[0])
        for i in g.singles:
            c = self.children[i]
            if gradient:
                v, gr = culled_evaluate(c, p)
            else:
                v, gr = culled_values(c, p), None
            yield v, gr, i

    # -- evaluation -------------------------------------------------------------------
    def values(self, points):
        p = _points(points)
        return self._combine(p, False)[0]

    def evaluate(self, points):
        p = _points(points)
        return self._combine(p, True)

    def _combine(self, p, gradient):
        n = len(p)
        if self.blend == "sum":
            v = np.zeros(n)
            g = np.zeros((n, 3)) if gradient else None
            for cv, cg, _ in self._parts(p, gradient):
                v += cv
                if gradient:
                    g += cg
            return v, g
        v = np.full(n, -np.inf)
        g = np.zeros((n, 3)) if gradient else None
        first = np.full(n, np.iinfo(np.int64).max)
        for cv, cg, ci in self._parts(p, gradient):
            better = (cv > v) | ((cv == v) & (ci < first))
            v = np.where(better, cv, v)
            first = np.where(better, ci, first)
            if gradient:
                g[better] = cg[better]
        return v, g

    # -- culling -------------------------------------------------------------------------
    def interval(self, lo, hi):
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        g = self.groups()
        parts = [pack.interval(lo, hi, self.blend) for pack, _ in g.packs]
        parts += [self.children[i].interval(lo, hi) for i in g.singles]
        if self.blend == "sum":
            return sum(a for a, _ in parts[1:]) + parts[0][0], sum(b for _, b in parts[1:]) + parts[0][1]
        return np.max([a for a, _ in parts], axis=0), np.max([b for _, b in parts], axis=0)

    def support(self):
        g = self.groups()
        return box_union([pack.support() for pack, _ in g.packs] +
                         [self.children[i].support() for i in g.singles])

    def bounds(self, level=None):
        level = self.iso if level is None else level
        g = self.groups()
        if self.blend == "max":
            parts = [_leaves_bounds(pack, level) for pack, _ in g.packs]
            return box_union(parts + [self.children[i].bounds(level) for i in g.singles])
        # Pigeonhole over units: if every unit's F_u <= level / n then sum F_u <= level, so
        # {F > level} lies in the union of the units' {F_u > level / n}. A pack whose field is
        # one sum of its elements (balls) is one unit with its own joint bound; other packs
        # count each leaf. Much tighter than the union of supports for wide kernels (Cauchy).
        units, count = [], 0
        for pack, _ in g.packs:
            joint = getattr(pack.elements, "sum_bounds", None)
            if joint is not None:
                units.append(joint)
                count += 1
            else:  # each leaf a unit, all at the same share
                units.append(lambda share, pack=pack: _leaves_bounds(pack, share))
                count += pack.n_leaves
        units += [self.children[i].bounds for i in g.singles]
        share = level / (count + len(g.singles))
        return box_union(u(share) for u in units)

    # -- the polygonizer's block protocol --------------------------------------------------------
    @property
    def block_values(self):
        g = self.groups()
        if all(getattr(self.children[i], "block_values", None) is not None for i in g.singles):
            return self._packed_block_values
        return None

    def _packed_block_values(self, origins, step, n, dtype=np.float32):
        g = self.groups()
        arrays = [pack.block_values(origins, step, n, dtype, self.blend) for pack, _ in g.packs]
        arrays += [self.children[i].block_values(origins, step, n, dtype) for i in g.singles]
        if self.blend == "sum":
            out = arrays[0]
            for a in arrays[1:]:
                out = out + a
            return np.asarray(out, dtype=dtype)
        return np.asarray(np.max(np.stack(arrays), axis=0), dtype=dtype)

    def evaluate_in_blocks(self, points, point_block, origins, step, n, dtype=np.float64, values=True):
        """:meth:`evaluate` reusing each group's pairs of the last ``block_values`` call."""
        p = _points(points)
        gr = self.groups()
        parts = []
        for pack, idx in gr.packs:
            want = values or self.blend == "max"
            res = pack.evaluate_in_blocks(p, point_block, origins, step, n, dtype, want, self.blend)
            if self.blend == "sum":
                parts.append((res[0], res[1], idx[0]))
            else:
                parts.append((res[0], res[1], np.where(res[2] >= 0, idx[np.maximum(res[2], 0)], idx[0])))
        for i in gr.singles:
            c = self.children[i]
            fast = getattr(c, "evaluate_in_blocks", None)
            if fast is not None and self.blend == "sum":
                cv, cg = fast(p, point_block, origins, step, n, dtype=dtype, values=values)
            else:
                cv, cg = culled_evaluate(c, p)
            parts.append((cv, cg, i))
        n_p = len(p)
        g = np.zeros((n_p, 3))
        if self.blend == "sum":
            v = np.zeros(n_p) if values else None
            for cv, cg, _ in parts:
                if values:
                    v += cv
                g += cg
            return v, g
        v = np.full(n_p, -np.inf)
        first = np.full(n_p, np.iinfo(np.int64).max)
        for cv, cg, ci in parts:
            better = (cv > v) | ((cv == v) & (ci < first))
            v = np.where(better, cv, v)
            first = np.where(better, ci, first)
            g[better] = cg[better]
        return (v if values else None), g

    # -- attributes -----------------------------------------------------------------------------
    def accumulate_attributes(self, points, acc, index=None):
        self._attributes(acc, lambda pack, ids: pack.accumulate_attributes(points, acc, ids, index),
                         lambda c: c.accumulate_attributes(points, acc, index))

    def accumulate_attributes_in_blocks(self, points, acc, point_block, origins, step, n):
        def single(c):
            fast = getattr(c, "accumulate_attributes_in_blocks", None)
            if fast is not None:
                return fast(points, acc, point_block, origins, step, n)
            return c.accumulate_attributes(points, acc)

        self._attributes(acc, lambda pack, ids: pack.accumulate_attributes_in_blocks(
            points, acc, ids, point_block, origins, step, n), single)

    def _attributes(self, acc, add_pack, add_single):
        """Element ids are reserved in child order (as the unpacked tree would), then each
        group adds its share; the accumulator's dominance rule does not depend on the order."""
        g = self.groups()
        leaf_first = {}
        where = {int(i): (k, j) for k, (_, idx) in enumerate(g.packs) for j, i in enumerate(idx)}
        singles = set(g.singles)
        for i, c in enumerate(self.children):
            if i in singles:
                add_single(c)
            else:
                k, j = where[i]
                leaf = g.packs[k][0].leaves[j]
                leaf_first[(k, j)] = acc.new_elements(g.members[k][j].names,
                                                      chart=getattr(leaf, "rest_chart", spherical_chart))
        for k, (pack, idx) in enumerate(g.packs):
            firsts = [leaf_first[(k, j)] for j in range(len(idx))]
            add_pack(pack, pack.unit_ids(firsts))


def _leaves_bounds(pack, level):
    """Union of the pack's leaves' ``bounds(level)`` (vectorized where the kind can)."""
    joint = getattr(pack.elements, "leaf_bounds", None)
    box = joint(level) if joint is not None else NotImplemented
    if box is NotImplemented:
        return box_union(leaf.bounds(level) for leaf in pack.leaves)
    return box


def _points(points):
    from ..field.node import as_points

    return as_points(points)
