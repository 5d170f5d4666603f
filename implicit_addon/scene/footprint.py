"""How much memory reading a scene takes, estimated before it is taken.

Two checks against the load's budget (:class:`~.schema.LoadLimits`), each a
:class:`~implicit_addon.errors.BudgetError` naming what and how much:

1. :func:`check_parse`, before the JSON is parsed: from the length of the
   text and a count of its structural characters (every ``,``, ``:``,
   ``{``, ``[`` and ``"`` stands for at most one Python object of a known
   size), an upper estimate of the parsed document;
2. :func:`check_tree`, before the includes are expanded and the nodes
   built: from the :class:`~.includes.Census` of the expanded tree (its
   nodes, array rows and items), the copies the expansion makes and the
   node objects, which stay alive while the document is also alive.

The constants are upper bounds measured with :mod:`tracemalloc` on
CPython 3.11 and NumPy 1.26 (``tests/scene/test_limits.py`` measures them
again on numeric arrays, small objects, long strings and empty containers).
"""

from ..errors import BudgetError
from ..meshing.lattice import DEFAULT_BUDGET
from .files import format_bytes

#: Bytes of the parsed document per structural character of the text.
PARSE_BYTES = {",": 40, ":": 240, "{": 120, "[": 80, '"': 40}
#: Bytes per character of the text itself (the bytes read and the decoded str).
TEXT_BYTES = 2
#: Fixed overhead of a parse (the decoder's state).
PARSE_OVERHEAD = 64 * 1024

#: Bytes of a built node (the Python object, its attribute dict, the small
#: arrays every node holds; a warp's lattice cells).
NODE_BYTES = 12 * 1024
#: Bytes of a built node per number of its arrays (the float64 copies its
#: constructor keeps, per-element data derived from them: a triangle's
#: plane and edges, a ball's color, material and name).
NUMBER_BYTES = 256
#: Bytes per element a node generates beyond its arrays (a ring's segments).
ELEMENT_BYTES = 1024
#: Generated elements per control point of a free-form deformation (its
#: lattice cells' image boxes re-expand every control point per cell).
FFD_ELEMENTS_PER_POINT = 16
#: Bytes of an expanded (copied) document per item and per container.
ITEM_BYTES = 48
CONTAINER_BYTES = 120

#: How to raise the budget, named in every refusal.
RAISE_HINT = "raise it with --budget (budget_bytes= when loading) or simplify the scene"


def budget_of(budget_bytes):
    """The budget in bytes (``None``: the default; ``0``: unlimited, returned as ``None``)."""
    if budget_bytes is None:
        return DEFAULT_BUDGET
    return None if int(budget_bytes) == 0 else int(budget_bytes)


def parse_bytes(text):
    """Upper estimate of the memory :func:`.parsing.parse_json` takes for ``text`` (bytes or str)."""
    per_char = TEXT_BYTES if text.isascii() else TEXT_BYTES + 4  # a str of wide characters
    n = len(text) * per_char + PARSE_OVERHEAD
    for ch, size in PARSE_BYTES.items():
        n += text.count(ch if isinstance(text, str) else ch.encode()) * size
    return n


def check_parse(text, budget_bytes):
    """Refuse ``text`` whose parse would take more than the budget; returns the estimate."""
    budget = budget_of(budget_bytes)
    need = parse_bytes(text)
    if budget is not None and need > budget:
        raise BudgetError("", f"reading this {format_bytes(len(text))} scene would take about "
                              f"{format_bytes(need)} of memory, over the budget of {format_bytes(budget)}; "
                              f"{RAISE_HINT}")
    return need


def generated_elements(node):
    """Elements the node dict ``node`` makes beyond what its arrays hold (counted by the census).

    A ``ring`` makes ``segments`` segments; an ``ffd`` works on its lattice
    cells for every control point (:data:`FFD_ELEMENTS_PER_POINT` each).
    Malformed values count as nothing here: the node's reader refuses them.
    """
    t = node.get("type")
    if t == "ring":
        n = node.get("segments", 48)
        return int(min(n, 1e15)) if _count(n) else 0
    if t == "ffd":
        shape = node.get("shape", [2, 2, 2])
        pts = node.get("points")
        if isinstance(pts, list):
            shape, level = [], pts
            while isinstance(level, list) and len(shape) < 3:
                shape.append(len(level))
                level = level[0] if level else None
        if isinstance(shape, list) and len(shape) == 3 and all(_count(n) for n in shape):
            points = 1
            for n in shape:
                points *= int(min(n, 1e5))
            return points * FFD_ELEMENTS_PER_POINT
    return 0


def _count(n):
    return isinstance(n, (int, float)) and not isinstance(n, bool) and n > 0


def tree_bytes(census):
    """Upper estimate of the memory the nodes of a tree of ``census`` take once built."""
    return census.nodes * NODE_BYTES + census.numbers * NUMBER_BYTES + census.generated * ELEMENT_BYTES


def expansion_bytes(census):
    """Memory of the expanded copy of a tree with includes (0 without)."""
    if not census.includes:
        return 0
    return census.items * ITEM_BYTES + census.containers * CONTAINER_BYTES + census.text


def check_tree(census, budget_bytes):
    """Refuse a tree whose expansion and nodes would take more than the budget.

    Returns the estimate of the built nodes alone (what stays once the
    document is freed).
    """
    budget = budget_of(budget_bytes)
    nodes = tree_bytes(census)
    need = nodes + expansion_bytes(census)
    if budget is not None and need > budget:
        what = f"{census.nodes} nodes" + (f" holding {census.numbers} numbers" if census.numbers else "")
        if census.includes:
            what += f" (its {census.includes} include(s) expanded)"
        raise BudgetError("root", f"building the tree of {what} would take about {format_bytes(need)} of "
                                  f"memory, over the budget of {format_bytes(budget)}; {RAISE_HINT}")
    return nodes
