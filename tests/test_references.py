"""Citations: formulas cite publications, never the project's private source notes.

The engine's formulas were first taken from lecture notes and a survey that are not part
of this repository ("seed 001", "survey 004", ...). Those labels mean nothing to a reader,
so every docstring, comment and docs page must cite the publication instead (numpydoc
``References`` sections in the code, plain citations in the docs). These tests fail on any
leftover label and on a ``References`` section whose ``[n]_`` marks and ``.. [n]`` entries
disagree.
"""

import ast
import inspect
import os
import re
import sys

import pytest

from implicit_addon.field.kernels import KERNELS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Where the labels must not appear: the engine, the Blender layer, the docs, the README,
#: and the tests (this file excepted: it spells the patterns out).
SCANNED = ["implicit_addon", "operators", "docs", "README.md", "tests", "scripts", "__init__.py"]
TEXT_SUFFIXES = (".py", ".md", ".toml", ".json", ".txt", ".rst", ".cfg", ".ini", ".yaml", ".yml")

#: "seed 001", "Seed 004", "seeds 000/001", "seed00x", "seed_002", "survey 004",
#: "lecture notes 001", "seeds/", "shared/seeds".
LABEL_RE = re.compile(
    r"\bseeds?[\s_-]*0\d|\bseeds?/|shared/seeds|\b(?:survey|notes)[\s_-]*0\d\d\b",
    re.IGNORECASE,
)


def text_files():
    out = []
    for entry in SCANNED:
        path = os.path.join(ROOT, entry)
        if os.path.isfile(path):
            out.append(path)
            continue
        for dirpath, dirnames, filenames in os.walk(path):
            dirnames[:] = [d for d in dirnames if not d.startswith(".") and d != "__pycache__"]
            out.extend(os.path.join(dirpath, f) for f in filenames if f.endswith(TEXT_SUFFIXES))
    return sorted(p for p in out if os.path.abspath(p) != os.path.abspath(__file__))


def label_hits(text):
    """``(line number, line)`` of every private-source label in ``text``."""
    return [(i, line.strip()) for i, line in enumerate(text.splitlines(), 1) if LABEL_RE.search(line)]


def test_the_label_pattern_catches_every_spelling():
    for bad in ("seed 001", "(Seed 004)", "seeds 000/001", "seed00x", "seed_002", "survey 004",
                "lecture notes 001", "shared/seeds", "see seeds/README.md", "SEED 002"):
        assert label_hits(bad), bad
    for fine in ("--seed S", "seed=0", "the seed ball", "Scenes are seeded", "seed Newton",
                 "rng(seed + n)", "a survey by Shapiro", "0.001 voxel"):
        assert not label_hits(fine), fine


def test_the_scan_covers_the_code_and_the_docs():
    files = {os.path.relpath(p, ROOT) for p in text_files()}
    for expected in ("README.md", "docs/kernels.md", "implicit_addon/field/kernels.py",
                     "implicit_addon/nodes/blends.py", "operators/properties.py"):
        assert expected in files


@pytest.mark.parametrize("path", text_files(), ids=lambda p: os.path.relpath(p, ROOT))
def test_no_private_source_labels(path):
    with open(path, encoding="utf-8") as fh:
        hits = label_hits(fh.read())
    where = "; ".join(f"line {i}: {line}" for i, line in hits)
    assert not hits, f"{os.path.relpath(path, ROOT)} cites material not in the repository ({where}); " \
                     "cite the publication instead"


# -- numpydoc References sections ------------------------------------------------------
MARK_RE = re.compile(r"\[(\d+)\]_")
ENTRY_RE = re.compile(r"^\s*\.\. \[(\d+)\]\s+\S", re.MULTILINE)
SECTION_RE = re.compile(r"^(\s*)References\n\1-{10}\n", re.MULTILINE)


def docstrings(path):
    """``(name, docstring)`` of the module and of every class and function in ``path``."""
    with open(path, encoding="utf-8") as fh:
        tree = ast.parse(fh.read(), filename=path)
    out = []
    for node in [tree, *ast.walk(tree)]:
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                out.append((getattr(node, "name", "<module>"), doc))
    return out


def reference_problems(doc):
    """What is wrong with the citations of one docstring (empty when all is well)."""
    marks = set(MARK_RE.findall(doc))
    entries = ENTRY_RE.findall(doc)
    problems = []
    if (marks or entries) and not SECTION_RE.search(doc):
        problems.append("citations without a 'References' heading underlined with dashes")
    if len(entries) != len(set(entries)):
        problems.append(f"duplicate entries {sorted(entries)}")
    if marks - set(entries):
        problems.append(f"cited but not listed: {sorted(marks - set(entries))}")
    if set(entries) - marks:
        problems.append(f"listed but never cited: {sorted(set(entries) - marks)}")
    if entries and [int(e) for e in entries] != list(range(1, len(entries) + 1)):
        problems.append(f"entries not numbered 1..n in order: {entries}")
    return problems


def test_reference_checker_can_fail():
    good = "F = x [1]_.\n\nReferences\n----------\n.. [1] A. Author, \"Title,\" Venue, 2000.\n"
    assert reference_problems(good) == []
    assert reference_problems(good.replace("[1]_", "[2]_"))
    assert reference_problems(good.replace("----------\n", ""))
    assert reference_problems(good + ".. [1] Again.\n")


def engine_modules():
    out = []
    for top in ("implicit_addon", "operators"):
        for dirpath, _, filenames in os.walk(os.path.join(ROOT, top)):
            out.extend(os.path.join(dirpath, f) for f in filenames if f.endswith(".py"))
    return sorted(out)


@pytest.mark.parametrize("path", engine_modules(), ids=lambda p: os.path.relpath(p, ROOT))
def test_references_sections_are_consistent(path):
    bad = {name: p for name, doc in docstrings(path) if (p := reference_problems(doc))}
    assert not bad, f"{os.path.relpath(path, ROOT)}: {bad}"


def references_of(obj):
    """The References sections of ``obj``'s docstring and of its module's docstring."""
    docs = [inspect.getdoc(obj) or "", sys.modules[obj.__module__].__doc__ or ""]
    return " ".join(" ".join(d[m.end():].split()) for d in docs if (m := SECTION_RE.search(d)))


def test_every_kernel_cites_its_publication():
    for name, cls in KERNELS.items():
        doc = inspect.getdoc(cls) or ""
        assert SECTION_RE.search(doc) and ENTRY_RE.search(doc), f"kernel {name!r} has no References"


# Keyed by the public objects (not by file), so moving a class keeps the check meaningful.
CITED = {
    "WyvillKernel": ["Wyvill", "Soft Objects"],
    "NishimuraKernel": ["Nishimura"],
    "GaussianKernel": ["Blinn"],
    "CauchyKernel": ["McCormack", "Sherstyuk"],
    "Sum": ["Blinn", "Wyvill"],
    "Max": ["Bloomenthal"],
    "Ricci": ["Ricci"],
    "SuperElliptic": ["Rockwood", "Bloomenthal"],
    "Union": ["Ricci"],
    "Intersection": ["Ricci"],
    "Difference": ["Pasko"],
    "RUnion": ["Pasko", "Shapiro"],
    "Offset": ["Pasko"],
    "Morph": ["Pasko"],
    "Twist": ["Barr"],
    "Taper": ["Barr"],
    "Bend": ["Barr"],
    "Transform": ["Barr"],
    "FreeFormDeformation": ["Sederberg", "Parry"],
    "Segment": ["Bloomenthal"],
    "Balls": ["Blinn", "Wyvill"],
    "Torus": ["Hart"],
    "Quadric": ["Taubin"],
    "Superellipsoid": ["Barr"],
    "polygonize": ["Lorensen", "Lewiner"],
    "Remesher": ["Wyvill"],
    "BSplineKernel": ["Bloomenthal"],
    "SixthOrderKernel": ["Wyvill"],
    "Branch": ["Bloomenthal", "Wyvill"],
    "PolynomialBlend": ["Quilez"],
    "PNormBlend": ["Ricci"],
}


@pytest.mark.parametrize("name", sorted(CITED))
def test_formula_objects_cite_their_publications(name):
    import implicit_addon
    from implicit_addon.field import kernels

    obj = getattr(implicit_addon, name, None) or getattr(kernels, name)
    refs = references_of(obj)
    missing = [n for n in CITED[name] if n not in refs]
    assert not missing, f"{name}: no References entry naming {missing}"
