"""Convert UXsim's benchmark scenarios (the shared CSVs) into headway scenario files.

    python benchmarks/uxsim_to_headway.py siouxfalls --out /tmp/sf            # inline TOML
    python benchmarks/uxsim_to_headway.py chicago-sketch --out /tmp/chi       # TOML + CSV tables
    python benchmarks/uxsim_to_headway.py chicago-sketch --format inline --out /tmp/chi-inline

Writes ``OUT/scenario.toml`` (``--format inline``: every node, link and OD pair inline, the
schema today's ``headway.load_scenario`` reads) or ``OUT/scenario.toml`` with ``nodes.csv``,
``links.csv`` and ``demand.csv`` beside it (``--format tables``: the external-table schema of
the scenario format's CSV tables, ``nodes = { file = "nodes.csv" }`` ..., which the loader is
being extended to read). Defaults: inline for Sioux Falls, tables for Chicago-Sketch. Prints a
JSON summary of the conversion. Standard library only; it does not import headway or UXsim.

The mapping (the same input for both simulators), and why:

- **Traffic**: all human (``av_share = 0`` for every OD); UXsim has one vehicle class.
- **Link model**: CTM (``link_model = "ctm"``) with one cell per link (``cells = 1``) and
  ``dt_s = 5``: the coarsest discretisation, and the closest to UXsim's link-level model; the
  CFL condition ``max(v, w) dt <= length`` holds on every link of both networks (Sioux Falls'
  links are 2-10 km; on Chicago-Sketch, links of 100 m to 62 km, ``v dt <= 200 m`` and
  ``w dt = 25 m x lanes``, checked link by link). Finer cells are a user's choice and cost
  time: ``--max-cells-per-link N`` gives each link up to N cells, as many as the CFL
  condition allows (``cfl_cells``).
- **Horizon**: UXsim's ``tmax`` (7200 s and 10000 s, the values of UXsim's own test and
  example, see ``uxsim_run.py``) divided by ``dt_s``.
- **Paths**: ``max_paths_per_od = 4`` (the 4 shortest loopless paths by free-flow time).
- **Route choice rationality**: ``mu_human = mu_av = 0.1`` 1/s (``--mu``), the schema default
  and the paper's value; UXsim has no such parameter (see the differences below).
  ``--update-interval-steps K`` (default 1, the paper's every-step update) writes
  ``route_choice.update_interval_steps``.
- **Jam density**: UXsim's ``kappa`` of the link, which is a WHOLE-LINK value: UXsim's
  ``Link.__init__`` sets ``kappa = jam_density`` (default 0.2 veh/m) and only multiplies by
  the lanes when ``jam_density_per_lane`` is given. Sioux Falls' links are one lane with CSV
  ``kappa = 0.2``; Chicago-Sketch's scenario passes no jam density, so every link, whatever its
  lanes (1 to 13), has kappa = 0.2 veh/m, i.e. 0.2 / lanes per lane. ``jam_density_vpm`` is
  written as that whole-link value.
- **Human headway**: UXsim's link capacity (``Link.__init__``: ``tau = reaction_time /
  lanes``, ``w = 1 / (tau kappa)``, ``capacity = u w kappa / (u + w)``) equals
  ``lanes u / (u tau_r + lanes / kappa)`` with reaction time ``tau_r = 1`` s (UXsim's
  default, used by both scenarios): per lane ``u / (u tau_r + 1 / kappa_lane)``. Eq. 1 at
  alpha = 0 gives capacity ``v lanes / beta^h``, so ``beta^h = u tau_r + lanes / kappa``
  reproduces it (Sioux Falls: ``u + 5`` m). A link whose ``capacity_out`` is below that
  capacity would be a bottleneck; there ``beta^h = lanes u / capacity_out``. On
  Chicago-Sketch every ``capacity_out`` is exactly twice the link capacity (UXsim's default
  ``capacity * 2``, stored into the pickled scenario when it was saved), so no link is bound
  by it (the JSON summary counts them). With that capacity and jam density, headway's
  triangular diagram (eq. 3) has UXsim's backward wave speed ``w = lanes / (tau_r kappa)``.
- **AV headway bounds**: ``[beta^h, 2 beta^h]`` per link: valid (``lanes / av_headway_min_m``
  stays below jam density) and irrelevant (no AVs).
- **Demand**: ``--demand file`` (default): each OD at the file's constant rate over its window
  (Sioux Falls ``q`` [veh/s] over ``[start_t, end_t]``; Chicago ``volume / (t_end - t_start)``),
  written as breakpoints ``[t0, t0, t1, t1]`` with rates ``[0, q, q, 0]`` (inline) or a
  ``demand_profiles`` factor profile of that shape (tables). With demand sampled at the start
  of each step this gives exactly ``(t1 - t0) / dt`` steps at ``q``. ``--demand
  uxsim-platoons``: each OD's total replaced by the vehicles UXsim actually generates
  (``World.adddemand`` accumulates ``q * DELTAT`` per step and emits a platoon of ``deltan``
  each time the sum reaches ``deltan``, so the remainder below ``deltan`` per OD is dropped):
  34,690 of Sioux Falls' 37,501 vehicles and 968,520 of Chicago-Sketch's 1,079,457 (the
  JSON summary prints both), spread evenly over the same window; ODs left with no platoon are
  dropped. UXsim's platoons depart at the steps where the sum crosses ``deltan``, not evenly.
- **Nodes**: every node may be passed through (UXsim routes through any node; ``through`` is
  left at its default). Coordinates only place nodes in drawings, in metres: Sioux Falls'
  ``x, y`` are longitude/latitude, projected equirectangularly about their mean; Chicago-
  Sketch's are planar in an unnamed unit, scaled by the median of link length / straight-line
  node distance (0.2948 m per unit; the ratio is that value on every link to 5 digits).
- **Control**: ``control_interval_steps = 120`` (600 s); no AVs, so nothing is controlled.

UXsim model features headway does not have (what an agreement analysis must attribute
differences to):

1. **Route choice**: UXsim's DUO (``route_choice_principle = "homogeneous_DUO"``): every
   ``duo_update_time = 600`` s it finds, per destination, the shortest paths on
   instantaneous link travel times (length / current mean speed, refreshed every
   ``instantaneous_TT_timestep_interval = 5`` steps, 100x the free-flow time at zero speed,
   times a uniform noise in [1, 1 + ``duo_noise`` = 0.01]) and blends an all-or-nothing preference into
   the per-destination link preferences with weight ``duo_update_weight = 0.5``
   (``route_choice_update_gradual = False``: in one jump). Platoons draw their next link at
   EVERY node (en-route choice) from those preferences, over ALL links of the network (cycles
   allowed, ``no_cyclic_routing = False``). headway: a fixed set of 4 paths per OD chosen at the
   origin, shares updated every step by exponential weights (eqs. 6-7, rationality mu) on
   eq. 4/5 latencies, which at mu = 0.1 1/s shifts demand to the current best path within a
   few steps.
2. **Link dynamics**: UXsim moves platoons by Newell's simplified car-following model (the
   kinematic wave model solved without numerical diffusion: a vehicle needs the free-flow
   time to cross a free link, queues have a sharp front, lanes are separate car-following
   lanes). headway: CTM with one cell per link, so a link's outflow in free flow is
   ``v n`` (a fraction ``v dt / length`` of its vehicles per step): the first vehicles reach
   the link's end in one step and the link's travel time is spread around length / v
   (numerical diffusion), and a queue fills a whole link at once.
3. **Node model**: UXsim's incremental node model: each step, each outgoing link (one try per
   lane, in random order) takes at most one platoon from the heads of the incoming links that
   want it, drawn at random with probability proportional to ``merge_priority`` (Sioux Falls'
   CSV gives 1-6 per link; Chicago-Sketch all 1); an incoming link is strictly FIFO (only its
   head platoon may leave, so a blocked head holds back the others). headway: the node model
   of its core (today a FIFO diverge; the new core: Tampere et al. 2011, capacity-proportional
   priorities, deterministic). merge_priority is not carried over.
4. **Platoons**: ``deltan`` = 5 (Sioux Falls) or 30 (Chicago-Sketch) vehicles move together;
   UXsim's time step is ``reaction_time x deltan`` = 5 s or 30 s (headway: 5 s on both).
   Demand is rounded down to whole platoons per OD (see Demand) and departs at platoon times.
5. **Link entry and exit capacities**: ``capacity_in`` / ``capacity_out`` (Chicago-Sketch:
   both 2x the link capacity, enforced per step in platoon units, so they can bind through
   the quantisation) have no headway equivalent; only a ``capacity_out`` below the link's
   capacity would be expressed (through beta^h).
6. **Randomness**: merges, route draws at nodes and the DUO noise use UXsim's random generator
   (``random_seed``); headway is deterministic.
7. **Origins**: a UXsim platoon waits in its origin node's FIFO queue and picks its first link
   when it leaves; headway queues per OD pair and first link. Trip time counts the wait in
   both (UXsim's ``travel_time`` is arrival minus scheduled departure).
8. **Statistics**: UXsim's analyzer ``total_travel_time`` sums completed trips only;
   headway's TTT integrates all vehicles in the network and in origin queues over the horizon
   (``uxsim_run.py`` also reports UXsim's ``time_in_system_veh_s``, the comparable quantity).
9. **Not used by these scenarios** (no headway equivalent either): node ``flow_capacity``,
   signals, congestion pricing, ``adjust_node_capacity``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from uxsim_run import DEFAULT_DATA, SCENARIOS

Format = Literal["inline", "tables"]
DemandMode = Literal["file", "uxsim-platoons"]

#: UXsim's default reaction time, used by both scenarios [s].
REACTION_TIME_S = 1.0
#: UXsim's default jam density when a link gives none: whole link [veh/m].
UXSIM_DEFAULT_KAPPA_VPM = 0.2
_EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class UxNode:
    """A UXsim node: name and its file coordinates (unit depends on the file)."""

    name: str
    x: float
    y: float


@dataclass(frozen=True)
class UxLink:
    """A UXsim link as UXsim's ``addLink`` receives it.

    Attributes:
        kappa_vpm: jam density of the whole link [veh/m] (UXsim's ``kappa``).
        capacity_out_vps: UXsim's outflow capacity [veh/s], ``None`` if not given.
    """

    name: str
    start: str
    end: str
    length_m: float
    free_flow_speed_mps: float
    kappa_vpm: float
    lanes: int
    capacity_out_vps: float | None

    @property
    def uxsim_capacity_vps(self) -> float:
        """UXsim's link capacity ``u w kappa / (u + w)``, ``w = lanes / (tau_r kappa)`` [veh/s]."""
        u, n, k = self.free_flow_speed_mps, self.lanes, self.kappa_vpm
        return u * n / (u * REACTION_TIME_S + n / k)

    @property
    def capacity_vps(self) -> float:
        """The capacity headway is given: UXsim's, or a lower ``capacity_out`` [veh/s]."""
        cap = self.uxsim_capacity_vps
        return min(cap, self.capacity_out_vps) if self.capacity_out_vps is not None else cap

    @property
    def human_headway_m(self) -> float:
        """beta^h such that eq. 1 at alpha = 0 gives ``capacity_vps``: lanes v / C [m]."""
        return self.lanes * self.free_flow_speed_mps / self.capacity_vps


@dataclass(frozen=True)
class UxDemand:
    """One OD's demand: a constant ``rate_vps`` [veh/s] over ``[t_start_s, t_end_s]``."""

    orig: str
    dest: str
    t_start_s: float
    t_end_s: float
    rate_vps: float

    def uxsim_vehicles(self, deltan: int, deltat_s: float) -> int:
        """Vehicles UXsim's ``adddemand`` generates: whole platoons of ``deltan`` [veh]."""
        acc, platoons = 0.0, 0
        for _ in range(int(self.t_start_s / deltat_s), int(self.t_end_s / deltat_s)):
            acc += self.rate_vps * deltat_s
            while acc >= deltan:
                platoons += 1
                acc -= deltan
        return platoons * deltan


@dataclass(frozen=True)
class UxScenario:
    """One of UXsim's benchmark scenarios as read from the shared CSVs."""

    name: str
    nodes: tuple[UxNode, ...]
    links: tuple[UxLink, ...]
    demand: tuple[UxDemand, ...]
    deltan: int
    tmax_s: float


@dataclass(frozen=True)
class ConversionOptions:
    """How a UXsim scenario becomes a headway scenario (see the module docstring).

    Attributes:
        dt_s: headway time step [s].
        max_paths_per_od: paths per OD pair.
        mu_per_s: route-choice rationality mu^h = mu^a [1/s] (eqs. 6-7).
        demand: ``"file"`` (the file's rates) or ``"uxsim-platoons"`` (UXsim's generated totals).
        control_interval_steps: steps between headway decisions (no AVs: unused).
        update_interval_steps: route shares updated every this-many steps (1: the paper).
        max_cells_per_link: CTM cells per link, at most this many and no more than the CFL
            condition allows (``cells = floor(length / (max(v, w) dt))``, at least 1).
    """

    dt_s: float = 5.0
    max_paths_per_od: int = 4
    mu_per_s: float = 0.1
    demand: DemandMode = "file"
    control_interval_steps: int = 120
    update_interval_steps: int = 1
    max_cells_per_link: int = 1

    def __post_init__(self) -> None:
        if (self.dt_s <= 0 or self.max_paths_per_od < 1 or self.mu_per_s < 0
                or self.update_interval_steps < 1 or self.max_cells_per_link < 1):
            raise ValueError(f"invalid conversion options {self}")
        if self.demand not in ("file", "uxsim-platoons"):
            raise ValueError(f"demand must be 'file' or 'uxsim-platoons', got {self.demand!r}")


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def read_siouxfalls(folder: Path) -> UxScenario:
    """UXsim's Sioux Falls CSVs (as ``World.load_scenario_from_csv`` reads them)."""
    nodes = tuple(UxNode(r["name"], float(r["x"]), float(r["y"]))
                  for r in _rows(folder / "siouxfalls_nodes.csv"))
    links = tuple(
        UxLink(r["name"], r["start"], r["end"], float(r["length"]), float(r["u"]),
               float(r["kappa"]), 1, None)
        for r in _rows(folder / "siouxfalls_links.csv")
    )
    demand = tuple(
        UxDemand(r["orig"], r["dest"], float(r["start_t"]), float(r["end_t"]), float(r["q"]))
        for r in _rows(folder / "siouxfalls_demand.csv")
    )
    s = SCENARIOS["siouxfalls"]
    return UxScenario("siouxfalls", nodes, links, demand, s.deltan, s.tmax_s)


def read_chicago(folder: Path) -> UxScenario:
    """UXsim's Chicago-Sketch scenario (the pickle's ``addNode/addLink/adddemand`` arguments)."""
    nodes = tuple(UxNode(r["name"], float(r["x"]), float(r["y"])) for r in _rows(folder / "nodes.csv"))
    links = tuple(
        UxLink(r["name"], r["start_node"], r["end_node"], float(r["length"]),
               float(r["free_flow_speed"]), UXSIM_DEFAULT_KAPPA_VPM,
               int(r["number_of_lanes"] or 1),
               float(r["capacity_out"]) if r["capacity_out"] else None)
        for r in _rows(folder / "links.csv")
    )
    demand = []
    for r in _rows(folder / "demand.csv"):
        t0, t1, flow, vol = (float(r[k]) for k in ("t_start", "t_end", "flow", "volume"))
        # UXsim's adddemand: a positive volume overrides flow and is spread over the window.
        demand.append(UxDemand(r["orig"], r["dest"], t0, t1, vol / (t1 - t0) if vol > 0 else flow))
    s = SCENARIOS["chicago-sketch"]
    return UxScenario("chicago-sketch", nodes, links, tuple(demand), s.deltan, s.tmax_s)


READERS = {"siouxfalls": read_siouxfalls, "chicago-sketch": read_chicago}


def node_coordinates_m(sc: UxScenario) -> dict[str, tuple[float, float]]:
    """Node positions in metres for drawings (see the module docstring)."""
    xs = [n.x for n in sc.nodes]
    ys = [n.y for n in sc.nodes]
    if all(abs(x) <= 180 for x in xs) and all(abs(y) <= 90 for y in ys):
        lon0, lat0 = statistics.fmean(xs), statistics.fmean(ys)
        kx = _EARTH_RADIUS_M * math.radians(1.0) * math.cos(math.radians(lat0))
        ky = _EARTH_RADIUS_M * math.radians(1.0)
        return {n.name: ((n.x - lon0) * kx, (n.y - lat0) * ky) for n in sc.nodes}
    pos = {n.name: (n.x, n.y) for n in sc.nodes}
    ratios = []
    for lk in sc.links:
        (x0, y0), (x1, y1) = pos[lk.start], pos[lk.end]
        dist = math.hypot(x1 - x0, y1 - y0)
        if dist > 0:
            ratios.append(lk.length_m / dist)
    scale = statistics.median(ratios) if ratios else 1.0
    return {n.name: (n.x * scale, n.y * scale) for n in sc.nodes}


def od_rates(sc: UxScenario, opts: ConversionOptions) -> list[UxDemand]:
    """The demand headway gets: the file's rates, or UXsim's platoon totals over the window."""
    if opts.demand == "file":
        return list(sc.demand)
    deltat = REACTION_TIME_S * sc.deltan
    out = []
    for d in sc.demand:
        veh = d.uxsim_vehicles(sc.deltan, deltat)
        if veh > 0:
            out.append(UxDemand(d.orig, d.dest, d.t_start_s, d.t_end_s,
                                veh / (d.t_end_s - d.t_start_s)))
    return out


# ------------------------------------------------------------------------------- writing


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, Sequence):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _table(header: str, fields: dict[str, Any]) -> list[str]:
    return [header, *(f"{k} = {_toml(v)}" for k, v in fields.items()), ""]


def cfl_cells(lk: UxLink, dt_s: float, max_cells: int) -> int:
    """Cells of ``lk``: at most ``max_cells``, each at least ``max(v, w) dt`` long (the CFL
    condition at the critical density ``lanes / beta^h``, the largest it reaches: no AVs)."""
    crit = lk.lanes / lk.human_headway_m
    wave = lk.free_flow_speed_mps * crit / (lk.kappa_vpm - crit)
    fit = math.floor(lk.length_m / (max(lk.free_flow_speed_mps, wave) * dt_s) * (1 - 1e-12))
    return max(1, min(max_cells, fit))


def _link_fields(lk: UxLink, opts: ConversionOptions) -> dict[str, Any]:
    beta = lk.human_headway_m
    fields = {
        "id": lk.name, "from": lk.start, "to": lk.end, "length_m": lk.length_m,
        "lanes": lk.lanes, "free_flow_speed_mps": lk.free_flow_speed_mps,
        "jam_density_vpm": lk.kappa_vpm, "human_headway_m": beta,
        "av_headway_min_m": beta, "av_headway_max_m": 2.0 * beta,
    }
    if opts.max_cells_per_link > 1:
        fields["cells"] = cfl_cells(lk, opts.dt_s, opts.max_cells_per_link)
    return fields


def _window_profile(d: UxDemand) -> tuple[list[float], list[float]]:
    """Breakpoints and factors of a constant window ``[t0, t1]`` (zero outside)."""
    return [d.t_start_s, d.t_start_s, d.t_end_s, d.t_end_s], [0.0, 1.0, 1.0, 0.0]


def _header(sc: UxScenario, opts: ConversionOptions) -> list[str]:
    lines = [
        f"# UXsim's {sc.name} benchmark scenario, converted by benchmarks/uxsim_to_headway.py",
        "# (mapping and model differences: that file's docstring). All-human traffic, CTM with",
        f"# up to {opts.max_cells_per_link} cell(s) per link, dt {opts.dt_s:g} s, horizon = UXsim's tmax {sc.tmax_s:g} s, "
        f"{opts.max_paths_per_od} paths per OD, demand: {opts.demand}.",
    ]
    if sc.name == "chicago-sketch":
        lines += [
            "# Derived from the Chicago-Sketch network of the Transportation Networks for Research",
            "# collection (github.com/bstabler/TransportationNetworks): academic research use only;",
            "# publications must cite the source.",
        ]
    return [*lines, ""]


def _top(sc: UxScenario, opts: ConversionOptions, refs: Sequence[str] = ()) -> list[str]:
    """Top-level keys (``refs``: the table references) and the settings tables."""
    horizon = round(sc.tmax_s / opts.dt_s)
    lines = [
        f"name = {_toml('uxsim-' + sc.name)}",
        f"description = {_toml(f'UXsim benchmark {sc.name}: all-human, CTM 1 cell/link')}",
        *refs,
        "",
    ]
    lines += _table("[simulation]", {
        "dt_s": opts.dt_s, "horizon_steps": horizon,
        "control_interval_steps": opts.control_interval_steps, "link_model": "ctm",
    })
    lines += _table("[route_choice]", {
        "mu_human": opts.mu_per_s, "mu_av": opts.mu_per_s,
        "max_paths_per_od": opts.max_paths_per_od,
        "update_interval_steps": opts.update_interval_steps,
    })
    lines += _table("[defaults]", {"cells": 1})
    return lines


def inline_toml(sc: UxScenario, opts: ConversionOptions) -> str:
    """The whole scenario as one TOML file (today's loader reads it)."""
    lines = _header(sc, opts) + _top(sc, opts)
    for name, (x, y) in node_coordinates_m(sc).items():
        lines += _table("[[nodes]]", {"id": name, "x": x, "y": y})
    for lk in sc.links:
        lines += _table("[[links]]", _link_fields(lk, opts))
    for d in od_rates(sc, opts):
        times, factors = _window_profile(d)
        lines += _table("[[demand]]", {
            "origin": d.orig, "destination": d.dest, "av_share": 0.0, "times_s": times,
            "rates_vps": [f * d.rate_vps for f in factors],
        })
    return "\n".join(lines)


def _csv(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([repr(v) if isinstance(v, float) else v for v in r] for r in rows)
    return buf.getvalue()


def table_files(sc: UxScenario, opts: ConversionOptions) -> dict[str, str]:
    """``scenario.toml`` referencing ``nodes.csv``, ``links.csv``, ``demand.csv`` (file name -> text)."""
    demand = od_rates(sc, opts)
    profiles: dict[tuple[float, float], str] = {}
    for d in demand:
        profiles.setdefault((d.t_start_s, d.t_end_s), f"window_{d.t_start_s:g}_{d.t_end_s:g}")
    refs = ('nodes = { file = "nodes.csv" }', 'links = { file = "links.csv" }',
            'demand = { file = "demand.csv" }')
    lines = _header(sc, opts) + _top(sc, opts, refs)
    for (t0, t1), name in profiles.items():
        times, factors = _window_profile(UxDemand("", "", t0, t1, 1.0))
        lines += _table(f"[demand_profiles.{name}]", {"times_s": times, "factors": factors})
    link_rows = [list(_link_fields(lk, opts).values()) for lk in sc.links]
    return {
        "scenario.toml": "\n".join(lines),
        "nodes.csv": _csv(("id", "x", "y"), ((k, x, y) for k, (x, y) in node_coordinates_m(sc).items())),
        "links.csv": _csv(tuple(_link_fields(sc.links[0], opts)), link_rows),
        "demand.csv": _csv(
            ("origin", "destination", "av_share", "rate_vps", "profile"),
            ((d.orig, d.dest, 0.0, d.rate_vps, profiles[d.t_start_s, d.t_end_s]) for d in demand),
        ),
    }


def summary(sc: UxScenario, opts: ConversionOptions) -> dict[str, Any]:
    """Facts of the conversion (printed as JSON)."""
    demand = od_rates(sc, opts)
    deltat = REACTION_TIME_S * sc.deltan
    betas = [lk.human_headway_m for lk in sc.links]
    return {
        "scenario": sc.name, "nodes": len(sc.nodes), "links": len(sc.links),
        "od_pairs_in_file": len(sc.demand), "od_pairs_written": len(demand),
        "demand_in_file_veh": sum(d.rate_vps * (d.t_end_s - d.t_start_s) for d in sc.demand),
        "demand_uxsim_generates_veh": sum(d.uxsim_vehicles(sc.deltan, deltat) for d in sc.demand),
        "demand_written_veh": sum(d.rate_vps * (d.t_end_s - d.t_start_s) for d in demand),
        "links_bound_by_capacity_out": sum(
            lk.capacity_out_vps is not None and lk.capacity_out_vps < lk.uxsim_capacity_vps
            for lk in sc.links),
        "capacity_out_over_uxsim_capacity": sorted({
            round(lk.capacity_out_vps / lk.uxsim_capacity_vps, 9)
            for lk in sc.links if lk.capacity_out_vps is not None}),
        "human_headway_m_min_max": [min(betas), max(betas)],
        "horizon_steps": round(sc.tmax_s / opts.dt_s), "dt_s": opts.dt_s,
        "demand_mode": opts.demand,
        "update_interval_steps": opts.update_interval_steps,
        "cells": sum(cfl_cells(lk, opts.dt_s, opts.max_cells_per_link) for lk in sc.links),
    }


def convert(scenario: str, out: Path, fmt: Format, opts: ConversionOptions,
            data: Path = DEFAULT_DATA) -> dict[str, Any]:
    """Read ``data/<scenario>``, write the headway scenario into ``out``; return the summary."""
    sc = READERS[scenario](data / scenario)
    files = {"scenario.toml": inline_toml(sc, opts)} if fmt == "inline" else table_files(sc, opts)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (out / name).write_text(text, encoding="utf-8")
    return {**summary(sc, opts), "format": fmt, "files": sorted(str(out / n) for n in files)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", choices=sorted(READERS))
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--format", choices=("inline", "tables"), default=None,
                        help="default: inline for siouxfalls, tables for chicago-sketch")
    parser.add_argument("--demand", choices=("file", "uxsim-platoons"), default="file")
    parser.add_argument("--mu", type=float, default=0.1, help="rationality mu [1/s]")
    parser.add_argument("--dt", type=float, default=5.0, help="time step [s]")
    parser.add_argument("--max-paths-per-od", type=int, default=4)
    parser.add_argument("--update-interval-steps", type=int, default=1,
                        help="route-choice update interval [steps]")
    parser.add_argument("--max-cells-per-link", type=int, default=1,
                        help="CTM cells per link, at most (CFL-limited)")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    args = parser.parse_args(argv)
    fmt = args.format or ("inline" if args.scenario == "siouxfalls" else "tables")
    opts = ConversionOptions(dt_s=args.dt, max_paths_per_od=args.max_paths_per_od,
                             mu_per_s=args.mu, demand=args.demand,
                             update_interval_steps=args.update_interval_steps,
                             max_cells_per_link=args.max_cells_per_link)
    print(json.dumps(convert(args.scenario, args.out, fmt, opts, args.data), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
