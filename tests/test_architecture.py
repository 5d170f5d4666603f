"""docs/architecture.md names every module of the engine and of the Blender layer."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGE = os.path.join(ROOT, "docs", "architecture.md")


def modules(package):
    """Every module of ``package`` as a path relative to it (``field/node.py``)."""
    out = []
    for dirpath, dirnames, files in os.walk(os.path.join(ROOT, package)):
        dirnames[:] = [d for d in dirnames if d != "__pycache__"]
        for f in files:
            if f.endswith(".py"):
                out.append(os.path.relpath(os.path.join(dirpath, f), os.path.join(ROOT, package)))
    return sorted(out)


def named(text, path):
    """Is ``path`` named in the page: itself in backticks, or as a file of a listed folder
    (``nodes/warps/`` ... ``ffd.py``); a subpackage's ``__init__.py`` by its folder."""
    folder, name = os.path.split(path)
    if f"`{path}`" in text:
        return True
    if folder and re.search(rf"`{re.escape(folder)}/`[^\n]*`{re.escape(name)}`", text):
        return True
    if name == "__init__.py":  # a package is in the tree when its folder or one of its modules is
        return f"`{folder}/" in text if folder else "`__init__.py`" in text
    return False


def test_every_module_is_in_the_tree():
    text = open(PAGE, encoding="utf-8").read()
    for package, section in (("implicit_addon", "### `implicit_addon/`"), ("operators", "### `operators/`")):
        start = text.index(section)
        end = text.find("\n### ", start + 1)
        part = text[start:end if end > 0 else None]
        missing = [m for m in modules(package) if not named(part, m)]
        assert not missing, f"docs/architecture.md does not name {package}/ modules {missing}"


def test_the_check_can_fail():
    assert not named("| `field/node.py` | x |", "field/model.py")
    assert named("| `nodes/warps/` | `base.py`, `ffd.py` |", "nodes/warps/ffd.py")
