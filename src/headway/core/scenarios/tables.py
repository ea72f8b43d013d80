"""External CSV tables of a scenario file: ``{ file = "links.csv" }`` instead of an inline array.

A top-level array of a scenario (``nodes``, ``links``, ``demand``) is either inline (``[[links]]``)
or a CSV table beside the TOML file (``links = { file = "links.csv" }``, relative to the TOML's
folder). The schema is in ``docs/scenarios.md`` ("External tables"):

* the CSV header holds the inline field names; an empty cell means "not set" (the ``[defaults]``
  value or the field's default applies); booleans are ``true``/``false``;
* ``demand.csv`` has ``origin,destination,av_share,rate_vps[,profile]``: the OD's demand is
  ``rate_vps x factor(t)`` of the named ``[demand_profiles.NAME]`` (``times_s``, ``factors``,
  piecewise linear), or constant ``rate_vps`` without a profile.

:func:`resolve_tables` turns such a document into the inline form that
:func:`headway.core.scenarios.parse.parse_scenario` reads, and :func:`locate_row_error` reports an
error of a row as ``links.csv: line 12: lanes: <reason>``.
:func:`headway.core.scenarios.write.scenario_files` writes the reverse.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from headway.core.scenarios.fields import read_number
from headway.core.scenarios.spec import ScenarioError, unknown_name_reason

__all__ = ["LINK_VALUE_FIELDS", "TableOrigins", "locate_row_error", "resolve_tables"]

_ID, _NUM, _BOOL = "id", "number", "bool"
#: Column -> cell type. Ids stay text ("01" is not "1"); numbers are int or float as in TOML.
_COLUMNS: dict[str, dict[str, str]] = {
    "nodes": {"id": _ID, "x": _NUM, "y": _NUM, "through": _BOOL},
    "links": {
        "id": _ID, "from": _ID, "to": _ID, "length_m": _NUM, "lanes": _NUM,
        "free_flow_speed_mps": _NUM, "jam_density_vpm": _NUM, "jam_density_vpm_per_lane": _NUM,
        "human_headway_m": _NUM, "av_headway_min_m": _NUM, "av_headway_max_m": _NUM,
        "controllable": _BOOL, "cells": _NUM, "initial_av": _NUM, "initial_human": _NUM,
        "capacity_model": _ID,
    },
    "demand": {"origin": _ID, "destination": _ID, "av_share": _NUM, "rate_vps": _NUM,
               "profile": _ID},
}
#: Link fields after id, from, to, in the order tables and TOML files write them.
LINK_VALUE_FIELDS = ("length_m", "lanes", "free_flow_speed_mps", "jam_density_vpm",
                      "human_headway_m", "av_headway_min_m", "av_headway_max_m", "controllable",
                      "cells", "initial_av", "initial_human")
_INTEGER = re.compile(r"[+-]?\d+")
_ROW_FIELD = re.compile(r"^(nodes|links|demand)\[(\d+)\](?:\.(.+))?$")


@dataclass(frozen=True)
class _Origin:
    """Where the rows of a table came from: the CSV file and each row's line number."""

    source: str
    lines: tuple[int, ...]


# ----------------------------------------------------------------------------- reading


#: Where the rows of each CSV table came from, by table name (``links``, ...).
TableOrigins = dict[str, _Origin]


def resolve_tables(
    data: dict[str, Any], base_dir: Path, source: str
) -> tuple[dict[str, Any], TableOrigins]:
    """The document ``data`` with every ``{file = "x.csv"}`` table replaced by its rows, and
    where those rows came from (for :func:`locate_row_error`).

    Rows are typed as TOML would type them (numbers, booleans; an empty cell leaves the key out);
    ``[demand_profiles]`` with the ``rate_vps``/``profile`` demand columns become each OD's
    ``times_s``/``rates_vps``. The result is what
    :func:`headway.core.scenarios.parse.parse_scenario` reads.

    Raises:
        ScenarioError: naming the CSV file, the line and the column, or ``source`` and the field
            for a malformed ``{file = ...}`` entry or profile.
    """
    return _resolve(data, Path(base_dir), source)


def locate_row_error(exc: ScenarioError, origins: TableOrigins) -> ScenarioError:
    """``exc`` (raised while parsing the resolved document) restated against the CSV file and
    line of the row it is about (``links.csv: line 12: lanes: ...``), or ``exc`` itself when the
    field is not in a CSV table."""
    m = _ROW_FIELD.match(exc.field_name)
    if m is None or m.group(1) not in origins:
        return exc
    origin = origins[m.group(1)]
    where = f"line {origin.lines[int(m.group(2))]}"
    if m.group(3):
        where += f": {_csv_column(m.group(3))}"
    return ScenarioError(origin.source, where, exc.reason)


def _csv_column(field_name: str) -> str:
    """The CSV column behind a parsed field: a demand row's ``rates_vps``/``times_s`` come from
    its ``rate_vps`` and ``profile`` columns."""
    if field_name.startswith("rates_vps"):
        return "rate_vps"
    if field_name.startswith("times_s"):
        return "profile"
    return field_name


def _resolve(
    data: dict[str, Any], base_dir: Path, source: str
) -> tuple[dict[str, Any], dict[str, _Origin]]:
    out = dict(data)
    profiles = _read_profiles(out.pop("demand_profiles", {}), source)
    origins: dict[str, _Origin] = {}
    for name in _COLUMNS:
        ref = data.get(name)
        if not isinstance(ref, dict):
            continue  # inline (or missing: parse_scenario says so)
        csv_source, rows, lines = _read_table(name, ref, base_dir, source)
        if name == "demand":
            rows = [
                _expand_demand(row, profiles, csv_source, line)
                for row, line in zip(rows, lines, strict=True)
            ]
        out[name] = rows
        origins[name] = _Origin(csv_source, lines)
    return out, origins


def _read_profiles(raw: Any, src: str) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
    if not isinstance(raw, dict):
        raise ScenarioError(src, "demand_profiles", "expected a table of [demand_profiles.NAME]")
    profiles = {}
    for name, prof in raw.items():
        where = f"demand_profiles.{name}"
        if not isinstance(prof, dict):
            raise ScenarioError(src, where, "expected a table with times_s and factors")
        unknown = sorted(set(prof) - {"times_s", "factors"})
        if unknown:
            raise ScenarioError(src, f"{where}.{unknown[0]}",
                                unknown_name_reason(unknown[0], ("times_s", "factors")))
        arrays = {}
        for key in ("times_s", "factors"):
            arr = prof.get(key)
            if not isinstance(arr, list) or not arr:
                raise ScenarioError(src, f"{where}.{key}", "required, a non-empty array of numbers")
            arrays[key] = tuple(
                read_number(src, f"{where}.{key}[{j}]", v, nonneg=True) for j, v in enumerate(arr)
            )
        times, factors = arrays["times_s"], arrays["factors"]
        if len(times) != len(factors):
            raise ScenarioError(
                src, f"{where}.factors",
                f"has {len(factors)} values but times_s has {len(times)}; they must be equal",
            )
        for j in range(1, len(times)):
            if times[j] < times[j - 1]:
                raise ScenarioError(src, f"{where}.times_s[{j}]", "times must be non-decreasing")
        profiles[name] = (times, factors)
    return profiles


def _read_table(
    name: str, ref: dict[str, Any], base_dir: Path, src: str
) -> tuple[str, list[dict[str, Any]], tuple[int, ...]]:
    unknown = sorted(set(ref) - {"file"})
    if unknown:
        raise ScenarioError(src, f"{name}.{unknown[0]}", "unknown field (a table reference has "
                            "only file = \"x.csv\")")
    file = ref.get("file")
    if not isinstance(file, str) or not file:
        raise ScenarioError(src, f"{name}.file", "required, the CSV file name (relative to the "
                            "scenario's folder)")
    path = base_dir / file
    csv_source = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: spreadsheets write a BOM
    except FileNotFoundError:
        raise ScenarioError(csv_source, "file", f"no such file (named by {name}.file in {src})"
                            ) from None
    except UnicodeDecodeError:
        raise ScenarioError(csv_source, "file", "not UTF-8 text") from None
    except OSError as exc:
        raise ScenarioError(csv_source, "file", exc.strerror or str(exc)) from None
    rows, lines = _typed_rows(csv_source, text, _COLUMNS[name])
    if not rows:
        raise ScenarioError(csv_source, "line 2", f"no rows: {name} needs at least one")
    return csv_source, rows, lines


def _typed_rows(
    src: str, text: str, columns: Mapping[str, str]
) -> tuple[list[dict[str, Any]], tuple[int, ...]]:
    reader = csv.reader(io.StringIO(text))
    header = [h.strip() for h in next(reader, [])]
    if not any(header):
        raise ScenarioError(src, "line 1", "empty file: a header row of column names is needed")
    seen: set[str] = set()
    for col in header:
        if col not in columns:
            raise ScenarioError(src, f"line 1: {col or '<empty>'}",
                                unknown_name_reason(col, columns, "column"))
        if col in seen:
            raise ScenarioError(src, f"line 1: {col}", "column given twice")
        seen.add(col)
    kinds = [columns[c] for c in header]
    rows: list[dict[str, Any]] = []
    lines: list[int] = []
    for cells in reader:
        if not cells or (len(cells) == 1 and not cells[0].strip()):
            continue  # blank line
        line = reader.line_num
        if len(cells) != len(header):
            raise ScenarioError(src, f"line {line}",
                                f"has {len(cells)} cells, the header has {len(header)}")
        row = {}
        for col, kind, cell in zip(header, kinds, cells, strict=True):
            cell = cell.strip()
            if cell:
                row[col] = _typed(src, line, col, kind, cell)
        rows.append(row)
        lines.append(line)
    return rows, tuple(lines)


def _typed(src: str, line: int, col: str, kind: str, cell: str) -> Any:
    if kind == _ID:
        return cell
    if kind == _BOOL:
        low = cell.lower()
        if low in ("true", "false"):
            return low == "true"
        raise ScenarioError(src, f"line {line}: {col}", f"expected true or false, got {cell!r}")
    try:
        return int(cell) if _INTEGER.fullmatch(cell) else float(cell)
    except ValueError:
        raise ScenarioError(src, f"line {line}: {col}", f"expected a number, got {cell!r}"
                            ) from None


def _expand_demand(
    row: dict[str, Any], profiles: Mapping[str, tuple[tuple[float, ...], tuple[float, ...]]],
    src: str, line: int,
) -> dict[str, Any]:
    row = dict(row)
    if "rate_vps" not in row:
        raise ScenarioError(src, f"line {line}: rate_vps", "required")
    rate = row.pop("rate_vps")
    name = row.pop("profile", None)
    if name is None:
        row["times_s"], row["rates_vps"] = [0.0], [rate]
        return row
    if name not in profiles:
        known = ", ".join(sorted(profiles)) or "none"
        raise ScenarioError(src, f"line {line}: profile",
                            f"unknown profile {name!r} (defined in [demand_profiles]: {known})")
    times, factors = profiles[name]
    row["times_s"] = list(times)
    # A non-number rate is passed on as is, for parse_scenario to report against this line.
    row["rates_vps"] = [rate * f for f in factors] if isinstance(rate, int | float) else [rate]
    return row
