"""Typed readers of scenario fields: each returns the value or raises a :class:`ScenarioError`
naming the file, the field and the reason (shared by the TOML parser and the CSV tables)."""

from __future__ import annotations

import math
from typing import Any

from headway.core.scenarios.spec import ScenarioError, unknown_name_reason

__all__ = ["read_ident", "read_int", "read_number", "read_table"]


def read_number(src: str, where: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(src, where, f"expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ScenarioError(src, where, f"must be finite, got {value!r}")
    if positive and x <= 0:
        raise ScenarioError(src, where, f"must be > 0, got {value!r}")
    if nonneg and x < 0:
        raise ScenarioError(src, where, f"must be >= 0, got {value!r}")
    return x


def read_int(src: str, where: str, value: Any, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(src, where, f"expected an integer, got {value!r}")
    if value < minimum:
        raise ScenarioError(src, where, f"must be >= {minimum}, got {value!r}")
    return value


def read_table(src: str, where: str, value: Any, allowed: frozenset[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(src, where, f"expected a table, got {type(value).__name__}")
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise ScenarioError(
            src, f"{where}.{unknown[0]}" if where else unknown[0],
            unknown_name_reason(unknown[0], allowed),
        )
    return value


def read_ident(src: str, where: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise ScenarioError(src, where, f"expected a string or integer id, got {value!r}")
    return str(value)
