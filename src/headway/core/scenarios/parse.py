"""Scenario files (TOML) -> :class:`Scenario`, with errors that name the file and the field.

The schema is documented in ``docs/scenarios.md``. Every error is a :class:`ScenarioError` whose
message names the file, the field (for example ``links[3].lanes``) and the reason, so that the
CLI can print one line and exit.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path
from typing import Any

from headway.core.scenarios.builtins import builtin_names, builtin_path
from headway.core.scenarios.fields import read_ident, read_int, read_number, read_table
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import (
    CAPACITY_MODELS,
    DemandSpec,
    LinkSpec,
    NodeSpec,
    RouteChoiceSpec,
    ScenarioError,
    SimulationSpec,
)
from headway.core.scenarios.tables import locate_row_error, resolve_tables

__all__ = ["LINK_FIELDS", "load_scenario", "parse_scenario", "resolve_scenario"]

#: Fields a link may set, and which ``[defaults]`` may set for every link.
LINK_FIELDS: frozenset[str] = frozenset(
    {
        "id",
        "from",
        "to",
        "length_m",
        "lanes",
        "free_flow_speed_mps",
        "jam_density_vpm",
        "jam_density_vpm_per_lane",
        "human_headway_m",
        "av_headway_min_m",
        "av_headway_max_m",
        "controllable",
        "cells",
        "initial_av",
        "initial_human",
        "capacity_model",
    }
)
_TOP_FIELDS = frozenset(
    {"name", "description", "simulation", "route_choice", "defaults", "nodes", "links", "demand"}
)
_SIM_FIELDS = frozenset(
    {"dt_s", "horizon_steps", "control_interval_steps", "link_model", "max_latency_factor"}
)
_RC_FIELDS = frozenset({"mu_human", "mu_av", "max_paths_per_od", "update_interval_steps"})
_DEMAND_FIELDS = frozenset(
    {"origin", "destination", "av_share", "times_s", "rates_vps", "paths"}
)


def _require(src: str, where: str, raw: dict[str, Any], names: tuple[str, ...], reason: str) -> None:
    for name in names:
        if name not in raw:
            raise ScenarioError(src, f"{where}.{name}", reason)


def _endpoints(src: str, where: str, raw: dict[str, Any], keys: tuple[str, str],
               nodes: set[str]) -> dict[str, str]:
    """The two node ids ``raw[keys[0]]``, ``raw[keys[1]]``, each a known node."""
    ends = {}
    for key in keys:
        nid = read_ident(src, f"{where}.{key}", raw[key])
        if nid not in nodes:
            raise ScenarioError(src, f"{where}.{key}", f"unknown node {nid!r}")
        ends[key] = nid
    return ends


def parse_scenario(data: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Build and validate a :class:`Scenario` from a parsed TOML document.

    Raises:
        ScenarioError: naming ``source``, the field and the reason.
    """
    src = source
    read_table(src, "", data, _TOP_FIELDS)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(src, "name", "required, a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(src, "description", "must be a string")

    sim = _parse_simulation(src, data.get("simulation", {}))
    rc = _parse_route_choice(src, data.get("route_choice", {}))

    defaults = read_table(src, "defaults", data.get("defaults", {}), LINK_FIELDS - {"id", "from", "to"})

    seen_nodes: set[str] = set()
    nodes = [_parse_node(src, where, nd, seen_nodes) for where, nd in _array(src, data, "nodes")]
    seen_links: set[str] = set()
    links = [_parse_link(src, where, _with_defaults(src, where, lk, defaults), seen_nodes,
                         seen_links) for where, lk in _array(src, data, "links")]
    link_ids = {lk.id for lk in links}
    demand = [_parse_demand(src, where, d, seen_nodes, link_ids)
              for where, d in _array(src, data, "demand")]

    return Scenario(
        name=name,
        description=description,
        simulation=sim,
        route_choice=rc,
        nodes=tuple(nodes),
        links=tuple(links),
        demand=tuple(demand),
        source=src,
    )


def _array(src: str, data: dict[str, Any], key: str) -> list[tuple[str, Any]]:
    """The entries of the top-level array of tables ``key``, each with its field name."""
    raw = data.get(key, [])
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(src, key, f"required, a non-empty array of tables [[{key}]]")
    return [(f"{key}[{i}]", item) for i, item in enumerate(raw)]


def _parse_node(src: str, where: str, nd: Any, seen: set[str]) -> NodeSpec:
    read_table(src, where, nd, frozenset({"id", "x", "y", "through"}))
    if "id" not in nd:
        raise ScenarioError(src, f"{where}.id", "required")
    nid = read_ident(src, f"{where}.id", nd["id"])
    if nid in seen:
        raise ScenarioError(src, f"{where}.id", f"duplicate node id {nid!r}")
    seen.add(nid)
    x = read_number(src, f"{where}.x", nd["x"]) if "x" in nd else None
    y = read_number(src, f"{where}.y", nd["y"]) if "y" in nd else None
    through = nd.get("through", True)
    if not isinstance(through, bool):
        raise ScenarioError(src, f"{where}.through", "must be true or false")
    return NodeSpec(nid, x, y, through)


def _with_defaults(src: str, where: str, lk: Any, defaults: dict[str, Any]) -> dict[str, Any]:
    """A link's fields over the ``[defaults]``; a link's own jam density, in either form,
    overrides the default in either form."""
    read_table(src, where, lk, LINK_FIELDS)
    merged = {**defaults, **lk}
    for own, other in (("jam_density_vpm", "jam_density_vpm_per_lane"),
                       ("jam_density_vpm_per_lane", "jam_density_vpm")):
        if own in lk and other not in lk:
            merged.pop(other, None)
    return merged


def _parse_simulation(src: str, raw: Any) -> SimulationSpec:
    sim_raw = read_table(src, "simulation", raw, _SIM_FIELDS)
    link_model = sim_raw.get("link_model", "paper")
    if link_model not in ("paper", "ctm"):
        raise ScenarioError(
            src, "simulation.link_model", f"must be 'paper' or 'ctm', got {link_model!r}"
        )
    return SimulationSpec(
        dt_s=read_number(src, "simulation.dt_s", sim_raw.get("dt_s", 1.0), positive=True),
        horizon_steps=read_int(src, "simulation.horizon_steps", sim_raw.get("horizon_steps", 200)),
        control_interval_steps=read_int(
            src, "simulation.control_interval_steps", sim_raw.get("control_interval_steps", 10)
        ),
        link_model=link_model,
        max_latency_factor=read_number(
            src, "simulation.max_latency_factor", sim_raw.get("max_latency_factor", 100.0),
            positive=True,
        ),
    )


def _parse_route_choice(src: str, raw: Any) -> RouteChoiceSpec:
    rc_raw = read_table(src, "route_choice", raw, _RC_FIELDS)
    return RouteChoiceSpec(
        mu_human=read_number(src, "route_choice.mu_human", rc_raw.get("mu_human", 0.1), nonneg=True),
        mu_av=read_number(src, "route_choice.mu_av", rc_raw.get("mu_av", 0.1), nonneg=True),
        max_paths_per_od=read_int(
            src, "route_choice.max_paths_per_od", rc_raw.get("max_paths_per_od", 8)
        ),
        update_interval_steps=read_int(
            src, "route_choice.update_interval_steps", rc_raw.get("update_interval_steps", 1)
        ),
    )


def _parse_link(
    src: str, where: str, raw: dict[str, Any], nodes: set[str], seen: set[str]
) -> LinkSpec:
    _require(src, where, raw, ("id", "from", "to", "length_m", "lanes", "free_flow_speed_mps",
                               "human_headway_m", "av_headway_min_m", "av_headway_max_m"),
             "required (in the link or in [defaults])")
    lid = read_ident(src, f"{where}.id", raw["id"])
    if lid in seen:
        raise ScenarioError(src, f"{where}.id", f"duplicate link id {lid!r}")
    seen.add(lid)
    ends = _endpoints(src, where, raw, ("from", "to"), nodes)
    if ends["from"] == ends["to"]:
        raise ScenarioError(src, f"{where}.to", "a link cannot start and end at the same node")
    lanes = read_number(src, f"{where}.lanes", raw["lanes"], positive=True)
    has_whole = "jam_density_vpm" in raw
    has_lane = "jam_density_vpm_per_lane" in raw
    if has_whole and has_lane:
        raise ScenarioError(
            src, f"{where}.jam_density_vpm",
            "give jam_density_vpm or jam_density_vpm_per_lane, not both",
        )
    if has_whole:
        jam = read_number(src, f"{where}.jam_density_vpm", raw["jam_density_vpm"], positive=True)
    elif has_lane:
        jam = lanes * read_number(
            src, f"{where}.jam_density_vpm_per_lane", raw["jam_density_vpm_per_lane"],
            positive=True,
        )
    else:
        raise ScenarioError(
            src, f"{where}.jam_density_vpm", "required: jam_density_vpm or jam_density_vpm_per_lane"
        )
    controllable = raw.get("controllable", True)
    if not isinstance(controllable, bool):
        raise ScenarioError(src, f"{where}.controllable", "must be true or false")
    capacity_model = raw.get("capacity_model", "mixed")
    if capacity_model not in CAPACITY_MODELS:
        raise ScenarioError(src, f"{where}.capacity_model",
                            f"must be 'mixed' or 'platoon', got {capacity_model!r}")
    return LinkSpec(
        id=lid,
        from_node=ends["from"],
        to_node=ends["to"],
        length_m=read_number(src, f"{where}.length_m", raw["length_m"], positive=True),
        lanes=lanes,
        free_flow_speed_mps=read_number(
            src, f"{where}.free_flow_speed_mps", raw["free_flow_speed_mps"], positive=True
        ),
        jam_density_vpm=jam,
        human_headway_m=read_number(src, f"{where}.human_headway_m", raw["human_headway_m"], positive=True),
        av_headway_min_m=read_number(
            src, f"{where}.av_headway_min_m", raw["av_headway_min_m"], positive=True
        ),
        av_headway_max_m=read_number(
            src, f"{where}.av_headway_max_m", raw["av_headway_max_m"], positive=True
        ),
        controllable=controllable,
        cells=read_int(src, f"{where}.cells", raw.get("cells", 1)),
        initial_av=read_number(src, f"{where}.initial_av", raw.get("initial_av", 0.0), nonneg=True),
        initial_human=read_number(
            src, f"{where}.initial_human", raw.get("initial_human", 0.0), nonneg=True
        ),
        capacity_model=capacity_model,
    )


def _parse_demand(
    src: str, where: str, raw: Any, nodes: set[str], link_ids: set[str]
) -> DemandSpec:
    read_table(src, where, raw, _DEMAND_FIELDS)
    _require(src, where, raw, ("origin", "destination", "av_share", "times_s", "rates_vps"),
             "required")
    ends = _endpoints(src, where, raw, ("origin", "destination"), nodes)
    if ends["origin"] == ends["destination"]:
        raise ScenarioError(src, f"{where}.destination", "must differ from the origin")
    share = read_number(src, f"{where}.av_share", raw["av_share"])
    if not 0.0 <= share <= 1.0:
        raise ScenarioError(src, f"{where}.av_share", f"must be in [0, 1], got {share}")
    times, rates = raw["times_s"], raw["rates_vps"]
    for key, arr in (("times_s", times), ("rates_vps", rates)):
        if not isinstance(arr, list) or not arr:
            raise ScenarioError(src, f"{where}.{key}", "must be a non-empty array of numbers")
    if len(times) != len(rates):
        raise ScenarioError(
            src, f"{where}.rates_vps",
            f"has {len(rates)} values but times_s has {len(times)}; they must be equal",
        )
    t = tuple(read_number(src, f"{where}.times_s[{j}]", v, nonneg=True) for j, v in enumerate(times))
    r = tuple(read_number(src, f"{where}.rates_vps[{j}]", v, nonneg=True) for j, v in enumerate(rates))
    for j in range(1, len(t)):
        if t[j] < t[j - 1]:
            raise ScenarioError(src, f"{where}.times_s[{j}]", "times must be non-decreasing")
    paths_raw = raw.get("paths", "auto")
    paths: tuple[tuple[str, ...], ...] | None
    if paths_raw == "auto":
        paths = None
    elif isinstance(paths_raw, list) and paths_raw:
        plist = []
        for j, p in enumerate(paths_raw):
            if not isinstance(p, list) or not p:
                raise ScenarioError(src, f"{where}.paths[{j}]", "must be a non-empty list of link ids")
            ids = tuple(read_ident(src, f"{where}.paths[{j}]", x) for x in p)
            for x in ids:
                if x not in link_ids:
                    raise ScenarioError(src, f"{where}.paths[{j}]", f"unknown link {x!r}")
            plist.append(ids)
        paths = tuple(plist)
    else:
        raise ScenarioError(src, f"{where}.paths", "must be \"auto\" or a list of link-id lists")
    return DemandSpec(ends["origin"], ends["destination"], share, t, r, paths)


def unknown_scenario_reason(name: str) -> str:
    """Why ``name`` names no scenario: no such file and no built-in, with the closest built-in
    name (``did you mean 'braess-paper'?``) when one is close, and the list of built-ins."""
    names = builtin_names()
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return (f"no such file, and not a built-in scenario ({hint}built-ins: "
            f"{', '.join(names)})")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path (with its CSV tables, if it
    names any: ``docs/scenarios.md``, "External tables").

    Raises:
        ScenarioError: for an unknown name, an unreadable file or an invalid scenario.
    """
    text_name = str(name_or_path)
    if isinstance(name_or_path, str) and text_name in builtin_names():
        path = builtin_path(text_name)
        source = f"<builtin {text_name}>"
    else:
        path = Path(name_or_path)
        source = str(path)
        if not path.exists():
            raise ScenarioError(source, "file", unknown_scenario_reason(text_name))
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "toml", str(exc)) from None
    except UnicodeDecodeError:
        raise ScenarioError(source, "file", "not UTF-8 text (a TOML file must be UTF-8)") from None
    except OSError as exc:
        raise ScenarioError(source, "file", exc.strerror or str(exc)) from None
    resolved, origins = resolve_tables(data, path.parent, source)
    try:
        return parse_scenario(resolved, source)
    except ScenarioError as exc:
        located = locate_row_error(exc, origins)
        if located is exc:
            raise
        raise located from None


def resolve_scenario(scenario: str | Path | Scenario) -> Scenario:
    """A :class:`Scenario` from a scenario object, a built-in name or a TOML path."""
    if isinstance(scenario, Scenario):
        return scenario
    return load_scenario(scenario)
