"""``include`` nodes: another scene file's tree in place of the node, counted before it is expanded.

``{"type": "include", "file": "parts/arm.json"}`` stands for the ``root``
of that file. One load (:class:`Includes`) reads, parses, counts and
validates each distinct file once, however often it is included, and
refuses before expanding anything:

- a path outside the including file's folder (:func:`.files.confined`), a
  file that is not a regular one or is too large (:func:`.files.read_file`);
- a cycle, or a chain of files more than
  :data:`~.schema.MAX_INCLUDE_DEPTH` deep;
- an expanded tree of more than ``max_nodes`` nodes or nested deeper than
  :data:`~.schema.MAX_NESTING`: :func:`Includes.census` multiplies the
  counts of the included files (ten includes of ten includes... of a ball
  are ``10 ** levels`` nodes, found from a handful of small files).

Only then :meth:`Includes.expand` copies each included tree in (an error
inside an included file names both places, ``root.children[1].file:
parts/arm.json: root.radius: must be > 0``).
"""

import copy
from dataclasses import dataclass
from pathlib import Path

from ..errors import ModelError
from ..field import validate
from .files import confined, read_file
from .footprint import generated_elements
from .parsing import check_json_values, parse_json
from .schema import INCLUDE, MAX_INCLUDE_DEPTH, MAX_NESTING, LoadLimits


@dataclass
class Census:
    """What a tree (includes expanded) holds, counted on its JSON without building it.

    ``nodes`` objects with a ``type``; ``numbers`` numbers in arrays (a
    ``balls`` node's centers, radii...: what its arrays hold); ``generated``
    elements a node makes beyond them (:func:`.footprint.generated_elements`);
    ``items`` array items and object entries; ``containers`` objects and
    arrays; ``text`` characters of strings; ``depth`` the nesting of
    objects and arrays; ``includes`` include nodes replaced.
    """

    nodes: int = 0
    numbers: int = 0
    generated: int = 0
    items: int = 0
    containers: int = 0
    text: int = 0
    depth: int = 0
    includes: int = 0

    def add(self, other, depth_offset=0):
        for key in ("nodes", "numbers", "generated", "items", "containers", "text", "includes"):
            setattr(self, key, getattr(self, key) + getattr(other, key))
        self.depth = max(self.depth, other.depth + depth_offset)


class _Part:
    """One included file: its parsed scene, its census, and once validated its tree."""

    def __init__(self, file, data):
        self.file, self.data = file, data
        self.census = None  # None while being counted (seen again: a cycle)
        self.root = None  # canonical root dict, once validated
        self.threshold = None


_NUMBERS = {float, int}


class Includes:
    """The include files of one load, each read, parsed, counted and validated once.

    Parameters
    ----------
    limits : LoadLimits, optional
    build : callable
        ``build(scene_dict, base_dir, stack, includes)`` -> Scene: validates an
        included scene (the loader's ``scene_from_dict``).
    """

    def __init__(self, limits=None, build=None):
        self.limits = LoadLimits() if limits is None else limits
        self.build = build
        self.parts = {}

    # -- counting ------------------------------------------------------------
    def census(self, v, path, base_dir, stack=()):
        """:class:`Census` of the tree ``v`` (at ``path``) with every include counted as its file's tree."""
        total = Census()
        todo = [(v, path, 1)]
        while todo:
            v, path, depth = todo.pop()  # path: lazy (validate.spelled), spelled where an include is
            total.depth = max(total.depth, depth)
            if isinstance(v, dict):
                total.containers += 1
                total.items += len(v)
                t = v.get("type")
                if t == INCLUDE:
                    total.add(self._part_census(v, validate.spelled(path), base_dir, stack), depth - 1)
                    total.includes += 1
                    continue
                if isinstance(t, str):
                    total.nodes += 1
                    total.generated += generated_elements(v)
                kids = v.items()
            elif isinstance(v, list):
                total.containers += 1
                total.items += len(v)
                if set(map(type, v)) <= _NUMBERS:  # a vector or a matrix row: nothing inside to walk
                    total.numbers += len(v)
                    continue
                total.numbers += sum(1 for c in v if type(c) is float or type(c) is int)
                kids = enumerate(v)
            else:
                if isinstance(v, str):
                    total.text += len(v)
                continue
            for k, c in kids:
                if isinstance(c, (dict, list)):
                    todo.append((c, (path, k), depth + 1))
                elif isinstance(c, str):
                    total.text += len(c)
        return total

    def check(self, census, path):
        """Refuse an expanded tree over the node limit or the nesting limit."""
        limit = self.limits.max_nodes
        if census.nodes > limit:
            raise ModelError(path, f"the tree has {census.nodes} nodes once its {census.includes} include(s) "
                                   f"are expanded, more than the limit of {limit} (raise it with --max-nodes "
                                   "N, or max_nodes= when loading; a point cloud is best one 'balls' node)")
        if census.depth > MAX_NESTING:
            raise ModelError(path, f"nested too deeply once its includes are expanded ({census.depth} levels "
                                   f"of objects and arrays, more than {MAX_NESTING}); flatten the tree")

    def _part_census(self, node, path, base_dir, stack):
        part, _, _ = self._part(node, path, base_dir, stack)
        return part.census

    def _part(self, node, path, base_dir, stack):
        """``(part, file, where)`` of an include node, read and counted (once per file)."""
        validate.check_keys(node, path, {"file"})
        where = validate.join(path, "file")
        name = validate.get_string(node, "file", path)
        file = confined(name, base_dir, self.limits.allow_include_outside, where)
        if file in stack:
            chain = " -> ".join(p.name for p in (*stack, file))
            raise ModelError(where, f"{name!r} includes itself ({chain})")
        if len(stack) >= MAX_INCLUDE_DEPTH:
            raise ModelError(where, f"includes nested more than {MAX_INCLUDE_DEPTH} files deep")
        part = self.parts.get(file)
        if part is None:
            try:
                text = read_file(file, self.limits.max_file_bytes, name)
            except ModelError as e:  # its message names the file already
                raise ModelError(where, e.message) from None
            try:
                data = parse_json(text)
                if isinstance(data, dict):
                    check_json_values(data)
                    if "animation" in data:
                        raise ModelError("animation", "an included scene's animation is not applied; "
                                                      "animate its nodes from the including scene")
                    if "root" not in data:
                        raise ModelError("root", "missing")
                else:
                    raise ModelError("", f"a scene must be a JSON object, got {validate.type_name(data)}")
            except ModelError as e:
                raise ModelError(where, _inside(name, e)) from None
            part = self.parts[file] = _Part(file, data)
        if part.census is None:
            try:
                part.census = self.census(part.data["root"], "root", file.parent, (*stack, file))
            except ModelError as e:
                del self.parts[file]  # counted again (and refused again) if met again
                raise ModelError(where, _inside(name, e)) from None
        return part, file, where

    # -- expanding -----------------------------------------------------------
    def expand(self, v, path, base_dir, stack, threshold):
        """Copy of the tree ``v`` with every include node replaced by its file's (validated) root."""
        def sub(c, key):
            return self.expand(c, validate.join(path, key), base_dir, stack, threshold)

        if isinstance(v, list):
            return [sub(c, i) for i, c in enumerate(v)]
        if not isinstance(v, dict):
            return v
        if v.get("type") != INCLUDE:
            return {k: sub(c, k) for k, c in v.items()}
        part, file, where = self._part(v, path, base_dir, stack)
        name = v["file"]
        if part.root is None:
            try:
                scene = self.build(part.data, file.parent, (*stack, file), self)
            except ModelError as e:
                raise ModelError(where, _inside(name, e)) from None
            part.root, part.threshold = scene.model.root.to_dict(), scene.model.threshold
        numeric = isinstance(threshold, (int, float)) and not isinstance(threshold, bool)
        if "threshold" in part.data and numeric and part.threshold != threshold:
            raise ModelError(where, f"{name} is made for threshold {part.threshold:g}, this scene uses "
                                    f"{threshold:g} (its shapes would change size)")
        root = copy.deepcopy(part.root)  # each occurrence its own: animation tracks change one
        if "name" in v:
            root["name"] = validate.get_string(v, "name", path)
        return root


def has_include(v):
    """True when the tree ``v`` holds an include node anywhere."""
    stack = [v]
    while stack:
        v = stack.pop()
        if isinstance(v, dict):
            if v.get("type") == INCLUDE:
                return True
            stack.extend(c for c in v.values() if isinstance(c, (dict, list)))
        elif isinstance(v, list):
            stack.extend(c for c in v if isinstance(c, (dict, list)))
    return False


def _inside(name, e):
    """An error inside included file ``name`` (its own path first)."""
    return f"{name}: {e}"


def base_path(base_dir):
    return Path.cwd() if base_dir is None else Path(base_dir)
