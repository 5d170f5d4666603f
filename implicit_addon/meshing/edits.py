"""What an edit changed: the regions of space where a model's field may differ from the last one.

Every node of the blob tree combines its children pointwise (sums, maxima,
CSG folds, morphs, offsets: the value, gradient and attributes at ``p``
depend only on the children's at ``p``), except warps, which read their
child at ``W^-1(p)``. So when a leaf's elements change, the field changes
only inside those elements' supports, before and after the edit, carried
forward through the warps above them (:meth:`..nodes.warps.Warp.forward_box`).

:func:`describe` walks a model and returns

* a *signature*: the tree's structure and every parameter that acts
  beyond the supports (node types, inner nodes' parameters, element counts
  and names, a normalizing warp's factor, any leaf without a compact
  support); two models with equal signatures differ only in their
  elements;
* its *units*: every pack of leaves (a blend's packed children, or a leaf
  of its own) with one fingerprint row per element
  (:meth:`..packed.elements.Elements.fingerprint`, kept as a copy of its
  columns where the elements list them, ``fingerprint_parts``), and the
  warps above it.

:func:`changed_regions` compares two descriptions' units row by row and
returns the capsules and boxes (world space) outside which nothing changed,
or a one-line reason why the edit is not local. Rest coordinates (the
``rest`` attribute group) are pointwise too, except a polyline's, which
depend on the whole polyline (arc length, parallel-transport frames):
:func:`rest_regions` gives where they changed besides.
"""

import json
from dataclasses import dataclass, field

import numpy as np

from ..field.bounds import Box
from ..packed.elements import names_key


@dataclass
class Unit:
    """A pack of leaves (or one leaf) and what is needed to diff it."""

    path: str
    elements: object = None  # Elements, or None for a leaf evaluated on its own terms
    fingerprint: tuple = None  # copies of the fingerprint's columns (see :func:`fingerprint_of`)
    warps: tuple = ()  # warp nodes above, outermost first
    text: str = ""  # a leaf without elements: its scene serialization
    support: Box = None  # ... and its support box (None: unbounded)
    leaves: tuple = ()  # the leaf nodes (leaf ``i`` of ``elements`` is ``leaves[i]``)
    extra: dict = field(default_factory=dict)


def describe(model, previous=None):
    """``(signature, units)`` of a model (see the module docstring).

    ``previous``: the units of the last description (a re-mesher's). A unit
    at the same place with fingerprint columns of the same shapes does not
    copy its columns: the previous copy is brought up to date in place (the
    changed rows only, found on the way and kept for :func:`changed_rows`)
    and handed on, so an edit of one of 10^5 balls allocates nothing of the
    balls' size. The previous units' fingerprints are then this model's:
    :func:`undo_updates` puts them back (a caller that keeps the previous
    description after a failure).
    """
    sig, units = [("threshold", float(model.threshold))], []
    _walk(model.root, "root", (), sig, units)
    previous = list(previous or ())
    for i, u in enumerate(units):
        if u.elements is None:
            continue
        old = previous[i] if i < len(previous) else None
        if old is None or old.path != u.path or old.elements is None or not _update(old, u):
            u.fingerprint = fingerprint_of(u.elements)
    return tuple(sig), units


def _update(old_unit, new_unit):
    """Bring ``old_unit``'s fingerprint copy up to ``new_unit``'s elements in place; False if it cannot."""
    parts = getattr(new_unit.elements, "fingerprint_parts", None)
    fa = old_unit.fingerprint
    if parts is None or fa is None:
        return False
    live = [np.asarray(p) for p in parts()]
    if len(live) != len(fa) or any(x.shape != y.shape or x.dtype != y.dtype for x, y in zip(fa, live)):
        return False
    rows = _diff(fa, live)
    undo = [(x, x[rows].copy()) for x in fa] if len(rows) else []
    for x, y in zip(fa, live):
        x[rows] = y[rows]
    new_unit.fingerprint = fa
    new_unit.extra["changed_rows"] = (id(old_unit), rows)
    new_unit.extra["undo"] = (rows, undo)
    return True


def undo_updates(units):
    """Put back the fingerprint copies :func:`describe` brought up to date for ``units``."""
    for u in units:
        rows, undo = u.extra.pop("undo", (None, ()))
        for x, before in undo:
            x[rows] = before


def _walk(node, path, warps, sig, units):
    from ..nodes.inner import InnerNode
    from ..nodes.warps import Warp

    if not isinstance(node, InnerNode):
        _leaf(node, path, warps, sig, units)
        return
    params = json.dumps(node.params(), sort_keys=True, default=repr)
    sig.append((path, node.type_name, len(node.children), params))
    if isinstance(node, Warp):
        if node.normalize:
            sig.append((path, "normalization factor", float(node.lipschitz_factor())))
        warps = warps + (node,)
    groups = node.groups() if hasattr(node, "groups") else None
    packed = set()
    if groups is not None:
        for pack, idx in groups.packs:
            packed.update(idx.tolist())
            el = pack.elements
            where = f"{path}.children{idx.tolist()}"
            sig.append((where, "pack", repr(el.key()), el.n_elements, names_key(el.names)))
            units.append(Unit(where, el, None, warps, leaves=tuple(pack.leaves)))
    for i, c in enumerate(node.children):
        if i not in packed:
            _walk(c, f"{path}.children[{i}]", warps, sig, units)


def _leaf(node, path, warps, sig, units):
    f = getattr(node, "packed_elements", None)
    el = f() if f is not None else None
    if el is not None:
        sig.append((path, "leaf", type(node).__name__, repr(el.key()), el.n_elements, names_key(el.names)))
        units.append(Unit(path, el, None, warps, leaves=(node,)))
        return
    text = json.dumps(node.to_dict(), sort_keys=True, default=repr)
    support = node.support()
    if support is None:
        sig.append((path, "unbounded leaf", text))  # any change of it reaches everywhere
        return
    sig.append((path, "leaf", type(node).__name__))
    units.append(Unit(path, None, None, warps, text, support))


def fingerprint_of(elements):
    """A copy of ``elements``' fingerprint as a tuple of column arrays, one row per element.

    Elements that list their fingerprint's columns (``fingerprint_parts``,
    e.g. :class:`..packed.points.PointElements`) are copied column by column:
    for 10^5 balls that is a few contiguous copies instead of one (E, 10)
    concatenation, and :func:`changed_rows` compares them the same way. A
    copy, so an edit made in place to the elements' arrays is still seen.
    """
    parts = getattr(elements, "fingerprint_parts", None)
    if parts is None:
        return (np.asarray(elements.fingerprint()),)
    return tuple(np.array(p, copy=True) for p in parts())


def changed_rows(old_unit, new_unit):
    """Ascending indices of the elements whose fingerprint row differs; None if the shapes differ.

    Column block by column block: one elementwise compare and one
    ``flatnonzero`` each (a reduction along a short axis costs NumPy
    several times more). Cached on ``new_unit`` for the same ``old_unit``
    (the re-mesher asks for it more than once per edit).
    """
    cached = new_unit.extra.get("changed_rows")  # by id: holding old_unit would chain every edit's units
    if cached is not None and cached[0] == id(old_unit):
        return cached[1]
    fa, fb = old_unit.fingerprint, new_unit.fingerprint
    if len(fa) != len(fb) or any(x.shape != y.shape for x, y in zip(fa, fb)):
        rows = None
    else:
        rows = _diff(fa, fb)
    new_unit.extra["changed_rows"] = (id(old_unit), rows)
    return rows


def _diff(fa, fb):
    hits = []
    for x, y in zip(fa, fb):
        hit = np.flatnonzero(np.not_equal(x, y).reshape(-1))
        width = max(int(np.prod(x.shape[1:])), 1)
        hits.append(hit // width if width > 1 else hit)
    return np.unique(np.concatenate(hits)) if hits else np.zeros(0, np.int64)


def first_difference(old, new):
    """A one-line description of where two signatures first differ (for ``remesh_reason``)."""
    for a, b in zip(old, new):
        if a == b:
            continue
        if a[0] == "threshold":
            return "the threshold changed"
        kind = a[1] if a[1] == b[1] else None
        if kind == "unbounded leaf":
            return f"{a[0]}: a node without a compact support changed (its field reaches everywhere)"
        if kind == "normalization factor":
            return f"{a[0]}: the normalizing warp's factor changed (it scales the field everywhere)"
        if kind in ("pack", "leaf"):
            return (f"the model's structure changed: {a[0]} has another element count, names, kernel "
                    "or surface type")
        if kind is not None and len(a) == 4 and a[2] == b[2]:
            return f"{a[0]}: the {a[1]} node's parameters changed"
        return f"the model's structure changed at {a[0]} (a node of another type, added or removed)"
    return "the model's structure changed (nodes added or removed)"


def changed_regions(old_units, new_units):
    """World ``(a, b, radii, lo, hi)``: capsules and boxes holding every change, or a reason.

    A capsule is the set within ``radius`` of the segment ``[a, b]`` (a ball
    when ``a == b``). Units correspond one to one (equal signatures). An
    element changed if any entry of its fingerprint row did; its support
    before and after (carried through the warps above it) bounds where the
    field changed.
    """
    out = _Regions()
    for a, b in zip(old_units, new_units):
        if b.elements is None:
            if a.text == b.text:
                continue
            boxes = [u.support for u in (a, b) if not u.support.is_empty]
            lo = np.array([x.lo for x in boxes]).reshape(-1, 3)
            hi = np.array([x.hi for x in boxes]).reshape(-1, 3)
            if not _add_boxes(lo, hi, b.warps, out.los, out.his):
                return f"{b.path}: a warp above the changed node maps it everywhere"
            continue
        rows = changed_rows(a, b)
        if rows is None:
            return f"{b.path}: the elements changed shape"
        if len(rows) == 0:
            continue
        for u in (a, b):
            if not out.add(u, rows):
                return f"{b.path}: a warp above the changed elements maps them everywhere"
    return out.arrays()


def rest_regions(old_units, new_units):
    """Where rest coordinates changed beyond :func:`changed_regions`: ``(a, b, radii, lo, hi)`` or a reason.

    A leaf whose rest coordinates depend on all its elements (a polyline's
    arc length and parallel-transport frames, ``rest_spans_leaf``) changes
    them wherever it reaches when any of its elements changes: the supports
    of all its elements (after the edit; before it they are the same, or the
    changed elements' own, which :func:`changed_regions` holds). Units
    correspond one to one (equal signatures).
    """
    out = _Regions()
    for a, b in zip(old_units, new_units):
        if b.elements is None:
            continue
        spans = [bool(getattr(leaf, "rest_spans_leaf", False)) for leaf in b.leaves]
        if not any(spans):
            continue
        rows = changed_rows(a, b)
        if rows is None:
            continue
        leaf = b.elements.leaf
        touched = np.unique(leaf[rows])
        touched = touched[np.asarray(spans)[touched]]
        if len(touched) and not out.add(b, np.flatnonzero(np.isin(leaf, touched))):
            return f"{b.path}: a warp above the changed elements maps them everywhere"
    return out.arrays()


class _Regions:
    """Capsules and boxes (world space) being collected."""

    def __init__(self):
        self.ca, self.cb, self.radii, self.los, self.his = [], [], [], [], []

    def add(self, unit, rows):
        """The supports of elements ``rows`` of ``unit``, through its warps; False if unbounded."""
        shapes = unit.elements.dirty_shapes(rows)
        if shapes[0] == "capsules" and not unit.warps:
            self.ca.append(shapes[1])
            self.cb.append(shapes[2])
            self.radii.append(shapes[3])
            return True
        if shapes[0] == "capsules":
            r = shapes[3][:, None]
            lo, hi = np.minimum(shapes[1], shapes[2]) - r, np.maximum(shapes[1], shapes[2]) + r
        else:
            lo, hi = shapes[1], shapes[2]
        return _add_boxes(lo, hi, unit.warps, self.los, self.his)

    def arrays(self):
        def cat(parts, shape):
            return np.concatenate(parts) if parts else np.zeros(shape)

        return (cat(self.ca, (0, 3)), cat(self.cb, (0, 3)), cat(self.radii, (0,)), cat(self.los, (0, 3)),
                cat(self.his, (0, 3)))


def _add_boxes(lo, hi, warps, los, his):
    """Boxes carried forward through ``warps`` (innermost first) into ``los``/``his``; False if unbounded."""
    if not warps:
        los.append(lo)
        his.append(hi)
        return True
    for a, b in zip(lo, hi):
        box = Box(a, b)
        for w in reversed(warps):
            box = w.forward_box(box)
            if box is None:
                return False
        if not box.is_empty:
            los.append(box.lo[None])
            his.append(box.hi[None])
    return True
