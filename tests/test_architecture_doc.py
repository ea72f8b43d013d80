"""docs/architecture.md names every subpackage and module of ``src/headway`` by its path, and
every module path it names exists (in the package, or from the repository's root), so that the tour of the layers cannot fall behind the code
(a new module fails here until the doc says where it sits)."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "src" / "headway"
DOC = REPO / "docs" / "architecture.md"
_PATH = re.compile(r"`((?:[a-z_]+/)+[a-z_]+\.py)(?:::\w+)?`")


def _modules() -> list[str]:
    """Every module of the package as ``sub/module.py`` (``__init__.py`` of a subpackage
    counted only where it holds more than a docstring and imports)."""
    out = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).as_posix()
        if "/" not in rel:
            continue  # headway/__init__.py: the public API, README's subject
        if path.name == "__init__.py" and not _has_code(path):
            continue
        out.append(rel)
    return out


def _has_code(path: Path) -> bool:
    """Whether a module defines a function or class."""
    return re.search(r"^(def|class) ", path.read_text(encoding="utf-8"), re.M) is not None


def _named(doc: str) -> set[str]:
    """The module paths the doc names in backticks: ``core/x.py`` (also ``core/x.py::f``)."""
    return set(_PATH.findall(doc))


def test_every_module_is_named_by_its_path() -> None:
    named = _named(DOC.read_text(encoding="utf-8"))
    missing = [m for m in _modules() if m not in named]
    assert not missing, f"docs/architecture.md does not name: {missing}"


def test_every_module_path_the_doc_names_exists() -> None:
    stale = sorted(m for m in _named(DOC.read_text(encoding="utf-8"))
                   if not any((root / m).is_file() for root in (PKG, REPO / "src", REPO)))
    assert not stale, f"docs/architecture.md names modules that do not exist: {stale}"


def test_every_subpackage_has_a_row_in_the_layer_table() -> None:
    doc = DOC.read_text(encoding="utf-8")
    table = doc.split("## What each layer may import", 1)[1].split("\n## ", 1)[0]
    rows = {ln.split("|")[1].strip().strip("`") for ln in table.splitlines()
            if ln.startswith("| `")}
    subpackages = {p.parent.name for p in PKG.glob("*/__init__.py")}
    assert subpackages <= rows, subpackages - rows


def test_the_check_sees_a_module_the_doc_does_not_name() -> None:
    assert "core/engine/kernel.py" in _named("`core/engine/kernel.py::simulate_kernel` and `a/b.py`")
    assert "core/engine/kernel.py" not in _named("core/engine/kernel.py without backticks")
