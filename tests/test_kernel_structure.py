"""The code agrees with its documentation: no function in ``src/`` over 100 lines, compiled or
not (the kernel is a driver of named phases), and every function that docs/model.md's equation table names
exists and is reached from the kernel, so that the table cannot point at code the simulation
does not run."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "headway"
ENGINE = SRC / "core" / "engine"
MAX_FUNCTION_LINES = 100
_REF = re.compile(r"`core/engine/(\w+)\.py::(\w+)`")


def _functions(path: Path) -> list[tuple[str, int]]:
    """(name, lines from ``def`` to its last line) of every function in a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
            and node.end_lineno is not None]


def test_no_function_in_src_is_over_100_lines() -> None:
    long = [f"{path.relative_to(SRC)}::{name} ({n} lines)"
            for path in sorted(SRC.rglob("*.py")) for name, n in _functions(path)
            if n > MAX_FUNCTION_LINES]
    assert not long, long


def test_the_function_size_check_sees_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    path = tmp_path / "long.py"
    path.write_text(f"def long():\n{body}\n")
    assert _functions(path) == [("long", MAX_FUNCTION_LINES + 1)]


# ----------------------------------------------------------------- reached from the kernel


def _module_names(module: str) -> tuple[dict[str, ast.FunctionDef], dict[str, tuple[str, str]],
                                        dict[str, str]]:
    """An engine module's own functions, the functions it imports from other engine modules
    (name -> (module, name)) and the engine modules it imports (alias -> module)."""
    tree = ast.parse((ENGINE / f"{module}.py").read_text(encoding="utf-8"))
    defs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    imported: dict[str, tuple[str, str]] = {}
    modules: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module == "headway.core.engine":
            for a in node.names:
                modules[a.asname or a.name] = a.name
        elif (isinstance(node, ast.ImportFrom)
              and (node.module or "").startswith("headway.core.engine.")):
            source = (node.module or "").rsplit(".", 1)[1]
            for a in node.names:
                imported[a.asname or a.name] = (source, a.name)
    return defs, imported, modules


def reached_from(module: str, function: str) -> set[tuple[str, str]]:
    """Every engine function (module, name) that ``module.function`` calls, directly or through
    the functions it calls, itself included."""
    seen: set[tuple[str, str]] = set()
    todo = [(module, function)]
    while todo:
        mod, name = todo.pop()
        if (mod, name) in seen or not (ENGINE / f"{mod}.py").is_file():
            continue
        defs, imported, modules = _module_names(mod)
        if name not in defs:
            if name in imported:
                todo.append(imported[name])
            continue
        seen.add((mod, name))
        for node in ast.walk(defs[name]):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            if isinstance(f, ast.Name):
                todo.append(imported.get(f.id, (mod, f.id)))
            elif (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                  and f.value.id in modules):
                todo.append((modules[f.value.id], f.attr))
    return seen


def _equation_table() -> list[str]:
    """The rows of docs/model.md's equation table (after its header and separator)."""
    text = (REPO / "docs" / "model.md").read_text(encoding="utf-8")
    section = text.split("\n## Equations\n", 1)[1].split("\n## ", 1)[0]
    rows: list[str] = []
    for ln in section.splitlines():  # the section's first table: its rows up to a non-row line
        if ln.startswith("|"):
            rows.append(ln)
        elif rows:
            break
    return rows[2:]


def test_the_reach_finds_calls_through_imports_and_module_aliases() -> None:
    reach = reached_from("kernel", "simulate_kernel")
    assert ("ops", "exp_lanes") in reach  # through route_choice's ``ops.exp_lanes``
    assert ("equations", "fundamental_flow_vps") in reach  # through cell_flows_lanes
    assert ("equations", "link_latency_s") not in reach  # Python callers only
    assert ("node_model", "node_model") not in reach


def test_every_function_in_the_equation_table_exists_and_the_kernel_reaches_it() -> None:
    rows = _equation_table()
    assert len(rows) >= 8, rows
    reach = reached_from("kernel", "simulate_kernel")
    for row in rows:
        refs = _REF.findall(row)
        assert refs, f"an equation row names no function: {row}"
        for module, name in refs:
            mod = importlib.import_module(f"headway.core.engine.{module}")
            where = f"core/engine/{module}.py::{name}"
            assert callable(getattr(mod, name, None)), f"{where} does not exist"
            assert (module, name) in reach, f"the kernel does not reach {where}"


def test_every_phase_that_the_kernel_docstring_names_is_called() -> None:
    doc = ast.get_docstring(ast.parse((ENGINE / "kernel.py").read_text(encoding="utf-8"))) or ""
    named = {(m, f) for m, f in re.findall(r"``(\w+)\.(\w+)``", doc)
             if (ENGINE / f"{m}.py").is_file()}
    assert len(named) >= 10, named
    missing = named - reached_from("kernel", "simulate_kernel")
    assert not missing, missing


def test_every_module_the_kernel_reaches_is_in_the_cache_stamp() -> None:
    """numba keys the kernel's cache on core/engine/kernel.py alone: every module whose
    functions it compiles in must be hashed by core/engine/kernel_cache.py, or an edit to it
    would load stale machine code."""
    from headway.core.engine import kernel_cache

    stamped = {m.__name__.rsplit(".", 1)[1] for m in kernel_cache._INLINED}
    reached = {module for module, _ in reached_from("kernel", "simulate_kernel")} - {"kernel"}
    assert reached <= stamped, reached - stamped
