"""The built-in scenarios: TOML files shipped in ``headway/core/scenarios/builtin``
(docs/scenarios.md)."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

__all__ = ["builtin_descriptions", "builtin_names", "builtin_path"]

_FOLDER = "builtin"


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    folder = resources.files(__package__) / _FOLDER
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def builtin_path(name: str) -> Path:
    """The TOML file of built-in scenario ``name`` (which need not exist)."""
    return Path(str(resources.files(__package__) / _FOLDER / f"{name}.toml"))


def builtin_descriptions() -> dict[str, str]:
    """Built-in scenario name -> the first line of its description."""
    out = {}
    for name in builtin_names():
        data = tomllib.loads(builtin_path(name).read_text(encoding="utf-8"))
        description = str(data.get("description", "")).strip()
        out[name] = description.splitlines()[0] if description else ""
    return out
