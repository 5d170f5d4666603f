"""Build a scene again after an edit of a few leaves, reusing what the edit left as it was.

A live drag moves one source of a hundred: the scene dict of the next step
differs from the last one in one child of the root blend. Checking and
building the whole tree from the dict again (:func:`.readers.scene_from_dict`),
packing every ball again and finding the model's bounds from nothing are a
fixed cost of every step that has nothing to do with the edit.
:class:`SceneReuse` keeps the last dict and the scene built from it; when
the next dict differs only in a few leaf children of a root ``sum`` or
``max`` (same top-level settings, same root, same number of children, each
changed child a leaf of the same type), it checks and builds only the
changed children and makes a new model over the kept (bound) children.
Everything else -- a changed setting, an added or removed child, an inner
node, an include, an animation, a bad value -- takes the full build, which
also reports any error with its path. The scene is the one the full build
makes: the same nodes with the same arrays, so the same field and mesh
(``tests/scene/test_reuse.py`` compares both).

:meth:`SceneReuse.bounds` does the same for the model's bounds: after an
edit of a few balls under a root sum whose leaves are one pack of balls,
the last bounds are kept when provably unchanged
(:func:`..packed.edit_bounds.kept_sum_bounds`).
"""

import copy

from ..field.model import Model
from ..packed.edit_bounds import kept_sum_bounds
from ..packed.points import PointElements
from ..scene.registry import NODE_TYPES, build_nodes
from . import readers
from .includes import INCLUDE, Includes
from .parsing import check_json_values

#: Changed children above which the whole scene is built again.
MAX_CHANGED = 16
#: Root node types whose children are reused.
BLENDS = ("sum", "max")


class SceneReuse:
    """The scene of a scene dict, built from the last one's parts where an edit allows.

    Attributes
    ----------
    last_path : str
        How the last :meth:`build` ran: ``"full"`` or ``"reused"`` (and
        :attr:`last_reason`, why not, after a full build).
    """

    def __init__(self):
        self.reset()

    def reset(self):
        """Forget the last build (the next one is full)."""
        self._last = None  # (top-level settings, root settings, child dicts, scene)
        self._bounds = None  # (scene, its model's bounds)
        self._edited = None  # (scene before, scene after) of the last reused build
        self.last_path, self.last_reason = "full", "first build"
        self.bounds_kept = False  # whether the last bounds() kept the previous box

    # -- the scene ----------------------------------------------------------------
    def build(self, d):
        """The :class:`.schema.Scene` of scene dict ``d`` (raises ModelError as
        :func:`.readers.scene_from_dict` does). ``d`` must not change afterwards."""
        scene, reason = None, "first build"
        if self._last is not None:
            try:
                scene, reason = self._rebuild(d)
            except Exception:  # an error or a surprise: the full build says what it is
                scene, reason = None, "a changed child did not build on its own"
        if scene is None:
            self._last = self._edited = None
            scene = readers.scene_from_dict(d)
            self.last_path, self.last_reason = "full", reason
        else:
            self.last_path, self.last_reason = "reused", ""
        self._remember(d, scene)
        return scene

    def _remember(self, d, scene):
        root = d.get("root") if isinstance(d, dict) else None
        blend = isinstance(root, dict) and root.get("type") in BLENDS
        if not (blend and isinstance(root.get("children"), list)):
            self._last = None
            return
        head = copy.deepcopy({k: v for k, v in d.items() if k != "root"})
        root_head = copy.deepcopy({k: v for k, v in root.items() if k != "children"})
        self._last = (head, root_head, list(root["children"]), scene)

    def _rebuild(self, d):
        """``(scene, "")`` built from the last scene's parts, or ``(None, why not)``."""
        head, root_head, old_children, old_scene = self._last
        if not isinstance(d, dict) or "animation" in d:
            return None, "not a plain scene"
        root = d.get("root")
        if not isinstance(root, dict) or not isinstance(root.get("children"), list):
            return None, "the root is not a blend"
        if {k: v for k, v in d.items() if k != "root"} != head:
            return None, "a setting changed"
        if {k: v for k, v in root.items() if k != "children"} != root_head:
            return None, "the root changed"
        children = root["children"]
        if len(children) != len(old_children):
            return None, "children added or removed"
        changed = [i for i, (a, b) in enumerate(zip(children, old_children)) if a != b]
        if len(changed) > MAX_CHANGED:
            return None, f"{len(changed)} children changed"
        old_model = old_scene.model
        kids = list(old_model.root.children)
        if len(kids) != len(children):
            return None, "the last tree does not match its dict"
        materials = len(old_scene.materials)
        includes = Includes(readers.LoadLimits(), None)
        for i in changed:
            new, old = children[i], old_children[i]
            if not _plain_leaf(new) or not _plain_leaf(old) or new["type"] != old["type"]:
                return None, f"child {i} is not a leaf of the same type"
            path = f"root.children[{i}]"
            check_json_values(new, path)
            base = readers.base_path(None)
            if includes.census(new, path, base) != includes.census(old, path, base):
                return None, f"child {i} changed shape"  # the tree's limits are counted again
            readers._check_materials(new, path, materials)
            (node,) = build_nodes([new], path)
            kids[i] = node.bind(old_model.threshold)
        root_node = copy.copy(old_model.root)  # bound: its iso and settings as they were
        root_node.children = tuple(kids)
        # the last tree's packs with the changed leaves' rows replaced (each kept child keeps
        # its own pack)
        root_node.adopt_groups(old_model.root, changed)
        model = Model.over_bound(root_node, old_model.threshold, old_model.name)
        scene = copy.copy(old_scene)
        scene.model = model
        model.scene = scene
        self._edited = (old_scene, scene)
        return scene, ""

    # -- its bounds ---------------------------------------------------------------
    def bounds(self, scene):
        """``scene.model.bounds()``, kept from the last scene's when an edit provably leaves them.

        ``scene`` is the last :meth:`build`'s. Kept for a root ``sum`` whose
        leaves are one pack of balls (:func:`..packed.edit_bounds.kept_sum_bounds`);
        otherwise computed.
        """
        box = None
        last = self._bounds
        if last is not None and self._edited is not None and self._edited[0] is last[0] \
                and self._edited[1] is scene and last[1] is not None:
            old, new = _one_ball_pack(last[0].model), _one_ball_pack(scene.model)
            if old is not None and new is not None:
                box = kept_sum_bounds(old, new, last[1], scene.model.threshold)
        self.bounds_kept = box is not None
        if box is None:
            box = scene.model.bounds()
        self._bounds = (scene, box)
        return box


def _plain_leaf(d):
    """A node dict without children of a registered type (no include)."""
    if not isinstance(d, dict):
        return False
    t = d.get("type")
    return isinstance(t, str) and t != INCLUDE and t in NODE_TYPES and "children" not in d


def _one_ball_pack(model):
    """The balls of a root ``sum`` whose children are all one pack of point elements, or None."""
    root = model.root
    if getattr(root, "blend", None) != "sum" or not hasattr(root, "groups") or type(root).type_name != "sum":
        return None
    g = root.groups()
    if g.singles or len(g.packs) != 1:
        return None
    el = g.packs[0][0].elements
    if not isinstance(el, PointElements) or getattr(el, "sum_bounds", None) is None:
        return None
    return el
