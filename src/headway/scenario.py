"""Scenario files (TOML): schema, validation with precise errors, and the built-in registry.

A scenario is plain data: the network (nodes, links), the demand per origin-destination (OD)
pair, the route-choice rationality and the simulation settings. All quantities are SI:
metres, seconds, vehicles. The schema is documented in ``docs/scenarios.md``.

Validation errors are :class:`ScenarioError`, whose message names the file, the field (for
example ``links[3].lanes``) and the reason, so that the CLI can print one line and exit.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal

LinkModel = Literal["paper", "ctm"]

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
    }
)
_TOP_FIELDS = frozenset(
    {"name", "description", "simulation", "route_choice", "defaults", "nodes", "links", "demand"}
)
_SIM_FIELDS = frozenset(
    {"dt_s", "horizon_steps", "control_interval_steps", "link_model", "max_latency_factor"}
)
_RC_FIELDS = frozenset({"mu_human", "mu_av", "max_paths_per_od"})
_DEMAND_FIELDS = frozenset(
    {"origin", "destination", "av_share", "times_s", "rates_vps", "paths"}
)


class ScenarioError(ValueError):
    """A scenario that cannot be used, with the file, the field and the reason."""

    def __init__(self, source: str, field_name: str, reason: str) -> None:
        self.source = source
        self.field_name = field_name
        self.reason = reason
        super().__init__(f"{source}: {field_name}: {reason}")


@dataclass(frozen=True)
class SimulationSpec:
    """Time discretisation and the link model.

    Attributes:
        dt_s: simulation time step [s].
        horizon_steps: number of steps in an episode [steps].
        control_interval_steps: steps between two headway decisions [steps].
        link_model: ``"paper"`` (one cell per link, the paper's eq. 3 outflow) or ``"ctm"``
            (Daganzo's cell transmission model, any number of cells per link).
        max_latency_factor: link latency is capped at this multiple of its free-flow time
            [dimensionless], since eq. 4 diverges as the flow goes to zero at jam density.
    """

    dt_s: float = 1.0
    horizon_steps: int = 200
    control_interval_steps: int = 10
    link_model: LinkModel = "paper"
    max_latency_factor: float = 100.0


@dataclass(frozen=True)
class RouteChoiceSpec:
    """Rationality of the exponential-weights route choice (paper eqs. 6-7).

    Attributes:
        mu_human: rationality of human drivers, mu^h [1/s]; multiplies a path latency [s].
        mu_av: rationality of autonomous vehicles, mu^a [1/s].
        max_paths_per_od: with ``paths = "auto"``, all simple paths are used when there are at
            most this many; otherwise the this-many shortest by free-flow time.
    """

    mu_human: float = 0.1
    mu_av: float = 0.1
    max_paths_per_od: int = 8


@dataclass(frozen=True)
class NodeSpec:
    """A network node; ``x_m``, ``y_m`` [m] only place it in drawings."""

    id: str
    x_m: float | None = None
    y_m: float | None = None


@dataclass(frozen=True)
class LinkSpec:
    """One directed road segment.

    Attributes:
        id: link identifier, unique in the scenario.
        from_node, to_node: node ids.
        length_m: length d_l [m].
        lanes: number of lanes b_l [lanes]; may be fractional in theory, must be > 0.
        free_flow_speed_mps: free-flow speed v_l [m/s].
        jam_density_vpm: jam density of the whole link (all lanes) [veh/m].
        human_headway_m: human space headway beta^h_l [m].
        av_headway_min_m, av_headway_max_m: bounds of the AV headway control beta^a_l [m].
        controllable: whether a controller may change this link's AV headway.
        cells: number of CTM cells (1 for the paper model).
        initial_av, initial_human: vehicles on the link at time 0 [veh].
    """

    id: str
    from_node: str
    to_node: str
    length_m: float
    lanes: float
    free_flow_speed_mps: float
    jam_density_vpm: float
    human_headway_m: float
    av_headway_min_m: float
    av_headway_max_m: float
    controllable: bool = True
    cells: int = 1
    initial_av: float = 0.0
    initial_human: float = 0.0

    @property
    def max_critical_density_vpm(self) -> float:
        """Largest critical density the link can reach: all AVs at the minimum headway [veh/m]."""
        return self.lanes / min(self.av_headway_min_m, self.human_headway_m)


@dataclass(frozen=True)
class DemandSpec:
    """Demand of one OD pair.

    Attributes:
        origin, destination: node ids.
        av_share: fraction alpha_w of the demand that is autonomous [0-1].
        times_s: breakpoints of the piecewise-linear demand profile [s], increasing.
        rates_vps: demand at each breakpoint [veh/s]; constant beyond the last breakpoint.
        paths: ``None`` for automatic enumeration, else explicit paths as lists of link ids.
    """

    origin: str
    destination: str
    av_share: float
    times_s: tuple[float, ...]
    rates_vps: tuple[float, ...]
    paths: tuple[tuple[str, ...], ...] | None = None

    def rate_vps(self, time_s: float) -> float:
        """Demand at ``time_s`` [veh/s], linear between breakpoints, held outside them."""
        times, rates = self.times_s, self.rates_vps
        if time_s <= times[0]:
            return rates[0]
        for i in range(1, len(times)):
            if time_s <= times[i]:
                span = times[i] - times[i - 1]
                frac = (time_s - times[i - 1]) / span if span > 0 else 1.0
                return rates[i - 1] + frac * (rates[i] - rates[i - 1])
        return rates[-1]


@dataclass(frozen=True)
class Scenario:
    """A complete, validated scenario. Build it with :func:`load_scenario` or :func:`parse_scenario`."""

    name: str
    description: str
    simulation: SimulationSpec
    route_choice: RouteChoiceSpec
    nodes: tuple[NodeSpec, ...]
    links: tuple[LinkSpec, ...]
    demand: tuple[DemandSpec, ...]
    source: str = "<memory>"
    link_index: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.link_index:
            object.__setattr__(self, "link_index", {lk.id: i for i, lk in enumerate(self.links)})

    @property
    def horizon_s(self) -> float:
        """Episode length [s]."""
        return self.simulation.dt_s * self.simulation.horizon_steps

    def with_changes(self, **changes: Any) -> Scenario:
        """A validated copy with top-level fields replaced (e.g. ``route_choice=...``)."""
        new = replace(self, link_index={}, **changes)
        validate(new)
        return new

    def with_mu(self, mu: float) -> Scenario:
        """A copy with mu^a = mu^h = ``mu`` [1/s]."""
        rc = replace(self.route_choice, mu_human=mu, mu_av=mu)
        return self.with_changes(route_choice=rc)

    def with_av_share(self, av_share: float) -> Scenario:
        """A copy where every OD and every link's initial vehicles have AV share ``av_share``.

        The total number of vehicles is kept, only its split between classes changes (as in
        the paper's sensitivity study to alpha_{O-D}).
        """
        demand = tuple(replace(d, av_share=av_share) for d in self.demand)
        links = tuple(
            replace(
                lk,
                initial_av=(lk.initial_av + lk.initial_human) * av_share,
                initial_human=(lk.initial_av + lk.initial_human) * (1.0 - av_share),
            )
            for lk in self.links
        )
        return self.with_changes(demand=demand, links=links)


# ----------------------------------------------------------------------------- parsing


def _num(src: str, where: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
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


def _int(src: str, where: str, value: Any, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(src, where, f"expected an integer, got {value!r}")
    if value < minimum:
        raise ScenarioError(src, where, f"must be >= {minimum}, got {value!r}")
    return value


def _table(src: str, where: str, value: Any, allowed: frozenset[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(src, where, f"expected a table, got {type(value).__name__}")
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise ScenarioError(
            src, f"{where}.{unknown[0]}" if where else unknown[0], "unknown field"
        )
    return value


def _ident(src: str, where: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise ScenarioError(src, where, f"expected a string or integer id, got {value!r}")
    return str(value)


def parse_scenario(data: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Build and validate a :class:`Scenario` from a parsed TOML document.

    Raises:
        ScenarioError: naming ``source``, the field and the reason.
    """
    src = source
    _table(src, "", data, _TOP_FIELDS)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(src, "name", "required, a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(src, "description", "must be a string")

    sim_raw = _table(src, "simulation", data.get("simulation", {}), _SIM_FIELDS)
    link_model = sim_raw.get("link_model", "paper")
    if link_model not in ("paper", "ctm"):
        raise ScenarioError(
            src, "simulation.link_model", f"must be 'paper' or 'ctm', got {link_model!r}"
        )
    sim = SimulationSpec(
        dt_s=_num(src, "simulation.dt_s", sim_raw.get("dt_s", 1.0), positive=True),
        horizon_steps=_int(src, "simulation.horizon_steps", sim_raw.get("horizon_steps", 200)),
        control_interval_steps=_int(
            src, "simulation.control_interval_steps", sim_raw.get("control_interval_steps", 10)
        ),
        link_model=link_model,
        max_latency_factor=_num(
            src, "simulation.max_latency_factor", sim_raw.get("max_latency_factor", 100.0),
            positive=True,
        ),
    )
    rc_raw = _table(src, "route_choice", data.get("route_choice", {}), _RC_FIELDS)
    rc = RouteChoiceSpec(
        mu_human=_num(src, "route_choice.mu_human", rc_raw.get("mu_human", 0.1), nonneg=True),
        mu_av=_num(src, "route_choice.mu_av", rc_raw.get("mu_av", 0.1), nonneg=True),
        max_paths_per_od=_int(
            src, "route_choice.max_paths_per_od", rc_raw.get("max_paths_per_od", 8)
        ),
    )

    defaults = _table(src, "defaults", data.get("defaults", {}), LINK_FIELDS - {"id", "from", "to"})

    nodes_raw = data.get("nodes", [])
    if not isinstance(nodes_raw, list) or not nodes_raw:
        raise ScenarioError(src, "nodes", "required, a non-empty array of tables [[nodes]]")
    nodes: list[NodeSpec] = []
    seen_nodes: set[str] = set()
    for i, nd in enumerate(nodes_raw):
        where = f"nodes[{i}]"
        _table(src, where, nd, frozenset({"id", "x", "y"}))
        if "id" not in nd:
            raise ScenarioError(src, f"{where}.id", "required")
        nid = _ident(src, f"{where}.id", nd["id"])
        if nid in seen_nodes:
            raise ScenarioError(src, f"{where}.id", f"duplicate node id {nid!r}")
        seen_nodes.add(nid)
        x = _num(src, f"{where}.x", nd["x"]) if "x" in nd else None
        y = _num(src, f"{where}.y", nd["y"]) if "y" in nd else None
        nodes.append(NodeSpec(nid, x, y))

    links_raw = data.get("links", [])
    if not isinstance(links_raw, list) or not links_raw:
        raise ScenarioError(src, "links", "required, a non-empty array of tables [[links]]")
    links: list[LinkSpec] = []
    seen_links: set[str] = set()
    for i, lk_raw in enumerate(links_raw):
        where = f"links[{i}]"
        _table(src, where, lk_raw, LINK_FIELDS)
        merged = {**defaults, **lk_raw}
        # A link's own jam density, in either form, overrides the default in either form.
        for own, other in (("jam_density_vpm", "jam_density_vpm_per_lane"),
                           ("jam_density_vpm_per_lane", "jam_density_vpm")):
            if own in lk_raw and other not in lk_raw:
                merged.pop(other, None)
        links.append(_parse_link(src, where, merged, seen_nodes, seen_links))

    demand_raw = data.get("demand", [])
    if not isinstance(demand_raw, list) or not demand_raw:
        raise ScenarioError(src, "demand", "required, a non-empty array of tables [[demand]]")
    link_ids = {lk.id for lk in links}
    demand = [
        _parse_demand(src, f"demand[{i}]", d, seen_nodes, link_ids)
        for i, d in enumerate(demand_raw)
    ]

    scenario = Scenario(
        name=name,
        description=description,
        simulation=sim,
        route_choice=rc,
        nodes=tuple(nodes),
        links=tuple(links),
        demand=tuple(demand),
        source=src,
    )
    validate(scenario)
    return scenario


def _parse_link(
    src: str, where: str, raw: dict[str, Any], nodes: set[str], seen: set[str]
) -> LinkSpec:
    for req in ("id", "from", "to", "length_m", "lanes", "free_flow_speed_mps",
                "human_headway_m", "av_headway_min_m", "av_headway_max_m"):
        if req not in raw:
            raise ScenarioError(src, f"{where}.{req}", "required (in the link or in [defaults])")
    lid = _ident(src, f"{where}.id", raw["id"])
    if lid in seen:
        raise ScenarioError(src, f"{where}.id", f"duplicate link id {lid!r}")
    seen.add(lid)
    ends = {}
    for key in ("from", "to"):
        nid = _ident(src, f"{where}.{key}", raw[key])
        if nid not in nodes:
            raise ScenarioError(src, f"{where}.{key}", f"unknown node {nid!r}")
        ends[key] = nid
    if ends["from"] == ends["to"]:
        raise ScenarioError(src, f"{where}.to", "a link cannot start and end at the same node")
    lanes = _num(src, f"{where}.lanes", raw["lanes"], positive=True)
    has_whole = "jam_density_vpm" in raw
    has_lane = "jam_density_vpm_per_lane" in raw
    if has_whole and has_lane:
        raise ScenarioError(
            src, f"{where}.jam_density_vpm",
            "give jam_density_vpm or jam_density_vpm_per_lane, not both",
        )
    if has_whole:
        jam = _num(src, f"{where}.jam_density_vpm", raw["jam_density_vpm"], positive=True)
    elif has_lane:
        jam = lanes * _num(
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
    return LinkSpec(
        id=lid,
        from_node=ends["from"],
        to_node=ends["to"],
        length_m=_num(src, f"{where}.length_m", raw["length_m"], positive=True),
        lanes=lanes,
        free_flow_speed_mps=_num(
            src, f"{where}.free_flow_speed_mps", raw["free_flow_speed_mps"], positive=True
        ),
        jam_density_vpm=jam,
        human_headway_m=_num(src, f"{where}.human_headway_m", raw["human_headway_m"], positive=True),
        av_headway_min_m=_num(
            src, f"{where}.av_headway_min_m", raw["av_headway_min_m"], positive=True
        ),
        av_headway_max_m=_num(
            src, f"{where}.av_headway_max_m", raw["av_headway_max_m"], positive=True
        ),
        controllable=controllable,
        cells=_int(src, f"{where}.cells", raw.get("cells", 1)),
        initial_av=_num(src, f"{where}.initial_av", raw.get("initial_av", 0.0), nonneg=True),
        initial_human=_num(
            src, f"{where}.initial_human", raw.get("initial_human", 0.0), nonneg=True
        ),
    )


def _parse_demand(
    src: str, where: str, raw: Any, nodes: set[str], link_ids: set[str]
) -> DemandSpec:
    _table(src, where, raw, _DEMAND_FIELDS)
    for req in ("origin", "destination", "av_share", "times_s", "rates_vps"):
        if req not in raw:
            raise ScenarioError(src, f"{where}.{req}", "required")
    ends = {}
    for key in ("origin", "destination"):
        nid = _ident(src, f"{where}.{key}", raw[key])
        if nid not in nodes:
            raise ScenarioError(src, f"{where}.{key}", f"unknown node {nid!r}")
        ends[key] = nid
    if ends["origin"] == ends["destination"]:
        raise ScenarioError(src, f"{where}.destination", "must differ from the origin")
    share = _num(src, f"{where}.av_share", raw["av_share"])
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
    t = tuple(_num(src, f"{where}.times_s[{j}]", v, nonneg=True) for j, v in enumerate(times))
    r = tuple(_num(src, f"{where}.rates_vps[{j}]", v, nonneg=True) for j, v in enumerate(rates))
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
            ids = tuple(_ident(src, f"{where}.paths[{j}]", x) for x in p)
            for x in ids:
                if x not in link_ids:
                    raise ScenarioError(src, f"{where}.paths[{j}]", f"unknown link {x!r}")
            plist.append(ids)
        paths = tuple(plist)
    else:
        raise ScenarioError(src, f"{where}.paths", "must be \"auto\" or a list of link-id lists")
    return DemandSpec(ends["origin"], ends["destination"], share, t, r, paths)


# -------------------------------------------------------------------------- validation

#: Margin below jam density at which the critical density is clamped [fraction of jam].
CRITICAL_DENSITY_MARGIN = 1e-3


def validate(s: Scenario) -> None:
    """Check the physical consistency of a scenario. Raises :class:`ScenarioError`.

    Checks: headway bounds ordered; the critical density (paper eq. 1) stays at or below jam
    density for every autonomy fraction and headway in bounds; human-only critical density
    strictly below jam; CTM cells satisfy the CFL condition ``max(v, w) dt <= cell length``
    (w the backward wave speed at the largest reachable critical density); the paper
    link model uses one cell per link; every OD has a path; every path is connected; initial
    vehicles sit on links that some path uses.
    """
    src = s.source
    dt = s.simulation.dt_s
    if s.simulation.max_latency_factor < 1.0:
        raise ScenarioError(
            src, "simulation.max_latency_factor",
            f"must be >= 1 (the cap is a multiple of the free-flow time), got "
            f"{s.simulation.max_latency_factor:g}",
        )
    for i, lk in enumerate(s.links):
        where = f"links[{i}]"
        if lk.av_headway_min_m > lk.av_headway_max_m:
            raise ScenarioError(
                src, f"{where}.av_headway_min_m",
                f"{lk.av_headway_min_m} m exceeds av_headway_max_m = {lk.av_headway_max_m} m",
            )
        human_nc = lk.lanes / lk.human_headway_m
        if human_nc >= lk.jam_density_vpm:
            raise ScenarioError(
                src, f"{where}.human_headway_m",
                f"link {lk.id!r}: human-only critical density lanes/human_headway = "
                f"{lk.lanes:g}/{lk.human_headway_m:g} m = {human_nc:.4g} veh/m reaches jam density "
                f"{lk.jam_density_vpm:.4g} veh/m",
            )
        # Equality (jam spacing = minimum AV headway) is the degenerate point of the triangular
        # diagram; it is allowed and handled by clamping n_c below jam (see docs/model.md).
        nc_max = lk.lanes / lk.av_headway_min_m
        if nc_max > lk.jam_density_vpm * (1.0 + 1e-12):
            raise ScenarioError(
                src, f"{where}.av_headway_min_m",
                f"link {lk.id!r}: an all-AV mix at the minimum headway gives critical density "
                f"lanes/av_headway_min = {lk.lanes:g}/{lk.av_headway_min_m:g} m = {nc_max:.4g} veh/m, "
                f"above jam density {lk.jam_density_vpm:.4g} veh/m; raise av_headway_min_m to at "
                f"least {lk.lanes / lk.jam_density_vpm:.4g} m or raise the jam density",
            )
        if s.simulation.link_model == "paper" and lk.cells != 1:
            raise ScenarioError(
                src, f"{where}.cells", "the paper link model uses one cell per link; use ctm"
            )
        cell_len = lk.length_m / lk.cells
        if s.simulation.link_model == "ctm" and lk.free_flow_speed_mps * dt > cell_len * (1 + 1e-12):
            raise ScenarioError(
                src, f"{where}.cells",
                f"link {lk.id!r}: CFL condition broken: free_flow_speed * dt = "
                f"{lk.free_flow_speed_mps:g} m/s * {dt:g} s = {lk.free_flow_speed_mps * dt:g} m "
                f"exceeds the cell length {cell_len:g} m; use fewer cells or a smaller dt_s",
            )
    # Paths: explicit ones must be connected and go from origin to destination.
    by_id = {lk.id: lk for lk in s.links}
    for i, d in enumerate(s.demand):
        if d.paths is None:
            continue
        for j, p in enumerate(d.paths):
            where = f"demand[{i}].paths[{j}]"
            if by_id[p[0]].from_node != d.origin:
                raise ScenarioError(src, where, f"does not start at origin {d.origin!r}")
            if by_id[p[-1]].to_node != d.destination:
                raise ScenarioError(src, where, f"does not end at destination {d.destination!r}")
            for a, b in zip(p[:-1], p[1:], strict=True):
                if by_id[a].to_node != by_id[b].from_node:
                    raise ScenarioError(src, where, f"links {a!r} and {b!r} are not consecutive")
            if len(set(p)) != len(p):
                raise ScenarioError(src, where, "a path may not use a link twice")
    # Connectivity and initial-vehicle placement need the enumerated paths.
    from headway.network import enumerate_paths  # local import: network imports this module

    used: set[str] = set()
    av_reachable: set[str] = {lk.id for lk in s.links if lk.initial_av > 0}
    for i, d in enumerate(s.demand):
        paths = enumerate_paths(s, d)
        if not paths:
            raise ScenarioError(
                src, f"demand[{i}]", f"no path from {d.origin!r} to {d.destination!r}"
            )
        for p in paths:
            used.update(p)
            if d.av_share > 0:
                av_reachable.update(p)
    if s.simulation.link_model == "ctm":
        for i, lk in enumerate(s.links):
            # The congested branch needs the backward wave speed w = C / (jam - n_c) within
            # the CFL bound too. w is largest at the largest critical density the link can
            # reach: all AVs at the minimum headway (clamped below jam as in the kernel) if AVs
            # can be on it, else the human-only value.
            where = f"links[{i}]"
            cell_len = lk.length_m / lk.cells
            nc = lk.max_critical_density_vpm if lk.id in av_reachable else (
                lk.lanes / lk.human_headway_m)
            nc = min(nc, lk.jam_density_vpm * (1 - CRITICAL_DENSITY_MARGIN))
            wave = lk.free_flow_speed_mps * nc / (lk.jam_density_vpm - nc)
            if wave * dt > cell_len * (1 + 1e-12):
                raise ScenarioError(
                    src, f"{where}.cells",
                    f"link {lk.id!r}: CFL condition broken for the backward wave: at its largest "
                    f"critical density {nc:.4g} veh/m the wave speed is {wave:.4g} m/s, and "
                    f"{wave:.4g} m/s * {dt:g} s = {wave * dt:.4g} m exceeds the cell length "
                    f"{cell_len:g} m; use fewer cells, a smaller dt_s or a larger "
                    "av_headway_min_m",
                )
    for i, lk in enumerate(s.links):
        if lk.initial_av + lk.initial_human > 0 and lk.id not in used:
            raise ScenarioError(
                src, f"links[{i}].initial_av",
                f"link {lk.id!r} holds initial vehicles but no path uses it",
            )
        storage = lk.jam_density_vpm * lk.length_m
        if lk.initial_av + lk.initial_human > storage * (1 + 1e-12):
            raise ScenarioError(
                src, f"links[{i}].initial_av",
                f"link {lk.id!r}: {lk.initial_av + lk.initial_human:g} initial vehicles exceed "
                f"its storage jam_density * length = {storage:g} veh",
            )


# ----------------------------------------------------------------------------- loading


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    folder = resources.files("headway") / "scenarios"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def _builtin_path(name: str) -> Path:
    return Path(str(resources.files("headway") / "scenarios" / f"{name}.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path.

    Raises:
        ScenarioError: for an unknown name, an unreadable file or an invalid scenario.
    """
    text_name = str(name_or_path)
    if isinstance(name_or_path, str) and text_name in builtin_names():
        path = _builtin_path(text_name)
        source = f"<builtin {text_name}>"
    else:
        path = Path(name_or_path)
        source = str(path)
        if not path.exists():
            raise ScenarioError(
                source, "file",
                f"no such file, and not a built-in scenario (built-ins: {', '.join(builtin_names())})",
            )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "toml", str(exc)) from None
    except UnicodeDecodeError:
        raise ScenarioError(source, "file", "not UTF-8 text (a TOML file must be UTF-8)") from None
    except OSError as exc:
        raise ScenarioError(source, "file", exc.strerror or str(exc)) from None
    return parse_scenario(data, source)


def builtin_descriptions() -> dict[str, str]:
    """Built-in scenario name -> its one-line description."""
    out = {}
    for name in builtin_names():
        data = tomllib.loads(_builtin_path(name).read_text(encoding="utf-8"))
        out[name] = str(data.get("description", "")).strip().splitlines()[0] if data.get(
            "description") else ""
    return out


# ----------------------------------------------------------------------------- writing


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
    """TOML text of a scenario, in the schema of ``docs/scenarios.md`` (round-trips through
    :func:`parse_scenario`)."""
    lines = [f"# {ln}" if ln else "#" for ln in header_comment.splitlines()]
    lines += [f"name = {_toml_value(s.name)}", f"description = {_toml_value(s.description)}", ""]
    sim, rc = s.simulation, s.route_choice
    lines += ["[simulation]"] + [
        f"{k} = {_toml_value(getattr(sim, k))}"
        for k in ("dt_s", "horizon_steps", "control_interval_steps", "link_model",
                  "max_latency_factor")
    ] + ["", "[route_choice]"] + [
        f"{k} = {_toml_value(getattr(rc, k))}" for k in ("mu_human", "mu_av", "max_paths_per_od")
    ] + [""]
    for n in s.nodes:
        lines += ["[[nodes]]", f"id = {_toml_value(n.id)}"]
        if n.x_m is not None and n.y_m is not None:
            lines += [f"x = {_toml_value(float(n.x_m))}", f"y = {_toml_value(float(n.y_m))}"]
    lines.append("")
    for lk in s.links:
        lines += [
            "[[links]]", f"id = {_toml_value(lk.id)}", f"from = {_toml_value(lk.from_node)}",
            f"to = {_toml_value(lk.to_node)}",
        ] + [
            f"{k} = {_toml_value(getattr(lk, k))}"
            for k in ("length_m", "lanes", "free_flow_speed_mps", "jam_density_vpm",
                      "human_headway_m", "av_headway_min_m", "av_headway_max_m", "controllable",
                      "cells", "initial_av", "initial_human")
        ]
    lines.append("")
    for d in s.demand:
        lines += [
            "[[demand]]", f"origin = {_toml_value(d.origin)}",
            f"destination = {_toml_value(d.destination)}", f"av_share = {_toml_value(d.av_share)}",
            f"times_s = {_toml_value(list(d.times_s))}",
            f"rates_vps = {_toml_value(list(d.rates_vps))}",
            "paths = " + ('"auto"' if d.paths is None else _toml_value([list(p) for p in d.paths])),
        ]
    return "\n".join(lines) + "\n"
