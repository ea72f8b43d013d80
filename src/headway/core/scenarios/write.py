"""Scenario -> files in the schema of ``docs/scenarios.md``: one TOML file, with its large tables
(nodes, links, demand) as CSV beside it when asked; the files load back to an equal scenario
(:func:`headway.core.scenarios.parse.load_scenario`)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from headway.core.files import atomic_write_text
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import DemandSpec, LinkSpec, NodeSpec
from headway.core.scenarios.tables import LINK_VALUE_FIELDS

__all__ = ["DEFAULT_INLINE_LIMIT", "scenario_files", "scenario_to_files", "scenario_to_toml"]

#: Tables with more rows than this are written as CSV by :func:`scenario_files` [rows].
DEFAULT_INLINE_LIMIT = 200
#: More distinct demand profiles than this keep the demand inline (a CSV would not be shorter).
_MAX_PROFILES = 32
#: Demand profiles by name: (times [s], factors [-]).
_Profiles = dict[str, tuple[tuple[float, ...], tuple[float, ...]]]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def scenario_to_toml(s: Scenario, header_comment: str = "") -> str:
    """TOML text of a scenario with every table inline; ``header_comment`` lines become ``#``
    comments at the top."""
    return scenario_files(s, math.inf, header_comment)[0]



def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(float(v))  # float(): numpy scalars print as np.float64(...)
    return str(v)


def _csv(header: Iterable[str], rows: Iterable[Iterable[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(header))
    w.writerows([_cell(v) for v in row] for row in rows)
    return buf.getvalue()


def _node_lines(n: NodeSpec) -> list[str]:
    out = ["[[nodes]]", f"id = {_toml_value(n.id)}"]
    out += [f"{k} = {_toml_value(float(v))}" for k, v in (("x", n.x_m), ("y", n.y_m))
            if v is not None]
    if not n.through:
        out.append("through = false")
    return out


def _link_lines(lk: LinkSpec) -> list[str]:
    return [
        "[[links]]", f"id = {_toml_value(lk.id)}", f"from = {_toml_value(lk.from_node)}",
        f"to = {_toml_value(lk.to_node)}",
    ] + [f"{k} = {_toml_value(getattr(lk, k))}" for k in LINK_VALUE_FIELDS] + (
        [f"capacity_model = {_toml_value(lk.capacity_model)}"]
        if lk.capacity_model != "mixed" else [])


def _demand_lines(d: DemandSpec) -> list[str]:
    paths = '"auto"' if d.paths is None else _toml_value([list(p) for p in d.paths])
    return [
        "[[demand]]", f"origin = {_toml_value(d.origin)}",
        f"destination = {_toml_value(d.destination)}", f"av_share = {_toml_value(d.av_share)}",
        f"times_s = {_toml_value(list(d.times_s))}",
        f"rates_vps = {_toml_value(list(d.rates_vps))}",
        f"paths = {paths}",
    ]


def _demand_table(
    demand: tuple[DemandSpec, ...],
) -> tuple[dict[str, tuple[tuple[float, ...], tuple[float, ...]]], list[tuple[Any, ...]]] | None:
    """Profiles and ``origin,destination,av_share,rate_vps,profile`` rows that reproduce
    ``demand`` exactly (``rate * factor == rate_i`` in float64), or ``None`` if there are none."""
    if any(d.paths is not None for d in demand):
        return None  # explicit paths have no CSV column
    names: dict[tuple[tuple[float, ...], tuple[float, ...]], str] = {}
    rows: list[tuple[str, str, float, float, str | None]] = []
    for d in demand:
        if d.times_s == (0.0,):
            rows.append((d.origin, d.destination, d.av_share, d.rates_vps[0], None))
            continue
        rate = max(d.rates_vps)
        factors = tuple(r / rate for r in d.rates_vps) if rate > 0 else None
        if factors is None:  # all zero: any profile with these times reproduces it
            factors = next((f for t, f in names if t == d.times_s), tuple(0.0 for _ in d.times_s))
        if any(rate * f != r for f, r in zip(factors, d.rates_vps, strict=True)):
            return None
        key = (d.times_s, factors)
        if key not in names:
            if len(names) == _MAX_PROFILES:
                return None
            names[key] = f"profile{len(names) + 1}"
        rows.append((d.origin, d.destination, d.av_share, rate, names[key]))
    return {name: key for key, name in names.items()}, rows


def scenario_files(
    s: Scenario, inline_limit: float = DEFAULT_INLINE_LIMIT, header_comment: str = "",
    table_prefix: str = "",
) -> tuple[str, dict[str, str]]:
    """The TOML text of ``s`` and the CSV tables it references, by file name.

    Tables with more than ``inline_limit`` rows become ``nodes.csv``, ``links.csv`` or
    ``demand.csv``, each name preceded by ``table_prefix`` (``inline_limit = math.inf``: one
    self-contained TOML). Demand stays inline if it has explicit paths or no exact profile
    form. Loading the result gives a scenario equal to ``s`` (floats are written with ``repr``,
    which round-trips).
    """
    tables, profiles = _tables(s, inline_limit)
    lines = [f"# {ln}" if ln else "#" for ln in header_comment.splitlines()]
    lines += [f"name = {_toml_value(s.name)}", f"description = {_toml_value(s.description)}"]
    lines += [f'{file[:-4]} = {{ file = "{table_prefix}{file}" }}' for file in tables]
    lines.append("")
    sim, rc = s.simulation, s.route_choice
    lines += ["[simulation]"] + [
        f"{k} = {_toml_value(getattr(sim, k))}"
        for k in ("dt_s", "horizon_steps", "control_interval_steps", "link_model",
                  "max_latency_factor")
    ] + ["", "[route_choice]"] + [
        f"{k} = {_toml_value(getattr(rc, k))}"
        for k in ("mu_human", "mu_av", "max_paths_per_od", "update_interval_steps")
    ] + [""]
    for name, (times, factors) in profiles.items():
        lines += [f"[demand_profiles.{name}]", f"times_s = {_toml_value(list(times))}",
                  f"factors = {_toml_value(list(factors))}", ""]
    if "nodes.csv" not in tables:
        lines += [ln for n in s.nodes for ln in _node_lines(n)] + [""]
    if "links.csv" not in tables:
        lines += [ln for lk in s.links for ln in _link_lines(lk)] + [""]
    if "demand.csv" not in tables:
        lines += [ln for d in s.demand for ln in _demand_lines(d)]
    return "\n".join(lines) + "\n", {table_prefix + f: t for f, t in tables.items()}


def _tables(s: Scenario, inline_limit: float) -> tuple[dict[str, str], _Profiles]:
    """The CSV text of every table of ``s`` longer than ``inline_limit`` rows, by file name,
    and the demand profiles that ``demand.csv`` names."""
    tables: dict[str, str] = {}
    profiles: _Profiles = {}
    if len(s.nodes) > inline_limit:
        tables["nodes.csv"] = _csv(
            ("id", "x", "y", "through"), ((n.id, n.x_m, n.y_m, n.through) for n in s.nodes))
    if len(s.links) > inline_limit:
        # capacity_model only when a link leaves the default, so that other files keep theirs.
        fields = LINK_VALUE_FIELDS + (
            ("capacity_model",) if any(lk.capacity_model != "mixed" for lk in s.links) else ())
        tables["links.csv"] = _csv(
            ("id", "from", "to", *fields),
            ((lk.id, lk.from_node, lk.to_node, *(getattr(lk, k) for k in fields))
             for lk in s.links))
    demand_table = _demand_table(s.demand) if len(s.demand) > inline_limit else None
    if demand_table is not None:
        profiles, rows = demand_table
        with_profile = any(r[4] is not None for r in rows)
        header = ("origin", "destination", "av_share", "rate_vps") + (
            ("profile",) if with_profile else ())
        tables["demand.csv"] = _csv(header, (r if with_profile else r[:4] for r in rows))
    return tables, profiles


def scenario_to_files(
    s: Scenario,
    out_dir: Path,
    inline_limit: float = DEFAULT_INLINE_LIMIT,
    header_comment: str = "",
    toml_name: str = "scenario.toml",
    table_prefix: str = "",
) -> list[Path]:
    """Write ``out_dir/scenario.toml`` and its CSV tables (see :func:`scenario_files`), each file
    atomically; return the paths written, the TOML first."""
    text, tables = scenario_files(s, inline_limit, header_comment, table_prefix)
    out_dir = Path(out_dir)
    written = []
    # Tables first, so that a reader of the TOML never finds a table missing.
    for file, csv_text in tables.items():
        atomic_write_text(out_dir / file, csv_text)
        written.append(out_dir / file)
    atomic_write_text(out_dir / toml_name, text)
    return [out_dir / toml_name, *written]

