"""From a network read from a file (converted to SI) to a scenario: lanes, headways, time step,
cells and demand, each by a rule of :class:`~headway.networks.options.ImportOptions`
(``docs/networks.md``), and the scenario folder written atomically.

The rules, per link with length ``L`` [m], free-flow time ``t0`` [s] and capacity ``C`` [veh/s]:

1. Time step ``dt``: the shortest ``t0`` of a link, ignoring links faster than ``min_dt_s``, at
   most ``max_dt_s``, floored to 0.1 s (``dt_s`` overrides). ``cells = min(cells_per_link,
   floor(t0 / dt))``, at least 1, so that every cell takes at least one step (CFL ``v dt <= L /
   cells``). Cells faster than ``dt`` (zero-time connectors) get ``v = cell length / dt``.
2. Lanes ``b``: from the file (GMNS) or ``round(C / capacity_per_lane)`` (TNTP), at least 1;
   raised where the human critical density ``C / v`` would exceed ``max_human_critical_fraction``
   of the jam density ``b kappa`` (eq. 1 needs it below jam; at half of jam the backward wave is
   no faster than free flow, so the CFL bound of ``dt`` holds for it).
3. Human headway ``beta^h = b v / C``: eq. 1 at autonomy fraction 0, ``C = v b / beta^h``,
   reproduces the file's capacity.
4. AV headway bounds ``[f_min beta^h, f_max beta^h]``; the minimum is raised where the CTM
   backward wave at the all-AV critical density ``b / beta_min`` would break the CFL condition:
   ``beta_min >= (cell + v dt) / (cell kappa)`` (which is also at least the jam spacing ``1 /
   kappa``).
5. Demand: each OD's flow times ``demand_scale`` during the loading window, shaped by
   ``demand_profile``; OD pairs with origin = destination or no path are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order

from headway.core.files import atomic_write_folder
from headway.core.scenarios import spec
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.write import DEFAULT_INLINE_LIMIT, scenario_files
from headway.networks.connectors import suspicious_links
from headway.networks.options import LENGTH_UNITS_M, ImportOptions

__all__ = [
    "Adjustment",
    "ImportResult",
    "NetworkFileError",
    "RawNetwork",
    "build_scenario",
    "coordinate_unit",
    "coordinates_m",
    "demand_against_capacity",
    "reachable_pairs",
    "write_scenario_dir",
]

#: Relative margin on the CFL bound of the AV minimum headway, against float round-off.
_CFL_MARGIN = 1e-9


class NetworkFileError(spec.ScenarioError):
    """A network file that cannot be imported: ``"{file}: {line N: field}: {reason}"``."""


@dataclass(frozen=True)
class Adjustment:
    """A change the import made to the file's data: how many items, and what was done."""

    count: int
    what: str

    def line(self) -> str:
        """``"774 links: ..."``."""
        return f"{self.count:,} {self.what}"


@dataclass(frozen=True, eq=False)
class RawNetwork:
    """A network as read from files, in SI units, before the conversion rules.

    Attributes:
        name: default scenario name.
        command: the import command (``"headway import tntp"``), for the header comment.
        inputs: names of the files read.
        node_ids: node identifiers (N).
        node_xy_m: (N, 2) node coordinates [m] (NaN: unknown); drawings only.
        node_through: (N,) False for zone nodes paths may not pass through.
        link_ids: link identifiers (L).
        link_from, link_to: (L,) node indices.
        length_m: (L,) link lengths [m], > 0.
        free_flow_time_s: (L,) free-flow travel times [s], >= 0.
        capacity_vps: (L,) link capacities (all lanes) [veh/s], > 0.
        lanes: (L,) lanes from the file, or ``None`` to derive them from the capacity.
        od_origin, od_destination: (W,) node indices of the OD pairs.
        od_flow_vps: (W,) demand [veh/s] before ``demand_scale``.
        notes: how units were decided, one line each.
        adjustments: changes already made while reading (OD pairs dropped, links added).
    """

    name: str
    command: str
    inputs: tuple[str, ...]
    node_ids: tuple[str, ...]
    node_xy_m: np.ndarray
    node_through: np.ndarray
    link_ids: tuple[str, ...]
    link_from: np.ndarray
    link_to: np.ndarray
    length_m: np.ndarray
    free_flow_time_s: np.ndarray
    capacity_vps: np.ndarray
    lanes: np.ndarray | None
    od_origin: np.ndarray
    od_destination: np.ndarray
    od_flow_vps: np.ndarray
    notes: tuple[str, ...] = ()
    adjustments: tuple[Adjustment, ...] = ()
    link_placeholder: np.ndarray | None = None
    """(L,) links whose capacity was a placeholder (set by the connector rule,
    :mod:`headway.networks.connectors`); not judged by the suspicious-link checks."""


@dataclass(frozen=True, eq=False)
class ImportResult:
    """An imported scenario with what the import decided and changed."""

    scenario: Scenario
    """The scenario (not yet validated against path sets: load the written folder)."""
    options: ImportOptions
    """The options used."""
    command: str
    """The import command, for the header comment."""
    inputs: tuple[str, ...]
    """Names of the files read."""
    notes: tuple[str, ...]
    """Unit and time-step decisions, one line each."""
    adjustments: tuple[Adjustment, ...]
    """Every change to the file's data, with counts."""
    vehicles: float
    """Vehicles the demand releases over the loading window [veh]."""
    load_lines: tuple[str, ...] = ()
    """The demand against the network's capacity (:func:`demand_against_capacity`)."""

    def summary_lines(self) -> list[str]:
        """What the scenario holds and every adjustment, as the command prints it."""
        s, o = self.scenario, self.options
        zones = sum(not n.through for n in s.nodes)
        cells = sum(lk.cells for lk in s.links)
        sim = s.simulation
        out = [
            f"nodes      {len(s.nodes):,} ({zones:,} zone nodes that paths may not pass through)",
            f"links      {len(s.links):,} ({cells:,} cells, link model {sim.link_model})",
            f"OD pairs   {len(s.demand):,}",
            f"vehicles   {self.vehicles:,.1f} over {o.loading_window_s:,g} s ({o.demand_profile} "
            f"profile, scale {o.demand_scale:g}, AV share {o.av_share:g})",
            f"horizon    {s.horizon_s:,g} s = {sim.horizon_steps:,} steps of dt {sim.dt_s:g} s",
        ]
        out += [f"demand     {n}" for n in self.load_lines]
        out += [f"note       {n}" for n in self.notes]
        out += [f"adjusted   {a.line()}" for a in self.adjustments] or ["adjusted   nothing"]
        return out

    def header_comment(self) -> str:
        """The header comment of the written scenario: inputs, options, decisions, adjustments."""
        lines = [f"Imported by `{self.command}` (docs/networks.md) from "
                 f"{', '.join(self.inputs)}.", "", "Conversion options:"]
        lines += [f"  {ln}" for ln in self.options.describe()]
        lines += ["", "What the import found and did:"] + [f"  {ln}" for ln in self.summary_lines()]
        return "\n".join(lines)


# ----------------------------------------------------------------------------- conversion


def _time_step(fft_s: np.ndarray, o: ImportOptions) -> tuple[float, str]:
    if o.dt_s is not None:
        return o.dt_s, f"dt = {o.dt_s:g} s (dt_s given)"
    slow = fft_s[fft_s >= o.min_dt_s]
    if slow.size == 0:
        return o.min_dt_s, f"dt = {o.min_dt_s:g} s: every link is faster than min_dt_s"
    bound = min(o.max_dt_s, float(slow.min()))
    dt = math.floor(bound * 10.0 + 1e-9) / 10.0
    if dt <= 0.0 or dt > bound:
        dt = bound
    why = ("max_dt_s" if bound == o.max_dt_s else
           f"the shortest free-flow time of a link, {slow.min():.4g} s, floored to 0.1 s")
    return dt, f"dt = {dt:g} s ({why}; CFL: v dt <= cell length)"


def _links(raw: RawNetwork, o: ImportOptions, dt: float) -> tuple[list[spec.LinkSpec], list[Adjustment],
                                                                   list[str]]:
    L, fft, C = raw.length_m, raw.free_flow_time_s, raw.capacity_vps
    kappa = o.jam_density_vpm_per_lane
    cells = np.clip(np.floor(fft / dt + 1e-9), 1, o.cells_per_link).astype(np.int64)
    cell_len = L / cells
    slowed = fft / cells < dt * (1.0 - 1e-12)
    with np.errstate(divide="ignore"):
        v = np.where(slowed, cell_len / dt, L / np.where(fft > 0, fft, 1.0))
    if raw.lanes is None:
        lanes = np.maximum(1.0, np.floor(C * 3600.0 / o.capacity_per_lane_vph + 0.5))
    else:
        lanes = raw.lanes.astype(np.float64)
    n_human = C / v
    needed = n_human / (o.max_human_critical_fraction * kappa)
    raised = lanes < needed * (1.0 - 1e-12)
    lanes = np.where(raised, np.ceil(needed), lanes)
    human = lanes * v / C  # eq. 1 at alpha = 0: C = v * lanes / beta_h
    cfl = (cell_len + v * dt) / (cell_len * kappa) * (1.0 + _CFL_MARGIN)
    av_min = np.maximum(o.av_headway_min_factor * human, cfl)
    av_min_raised = cfl > o.av_headway_min_factor * human
    av_max = np.maximum(o.av_headway_max_factor * human, av_min)

    adjustments = []
    if slowed.any():
        adjustments.append(Adjustment(int(slowed.sum()), (
            f"links: free-flow time per cell below dt = {dt:g} s (zero-time connectors or very "
            f"short links) raised to dt; their speed is cell length / dt")))
    if raised.any():
        adjustments.append(Adjustment(int(raised.sum()), (
            f"links: human critical density C/v above {o.max_human_critical_fraction:g} x jam "
            "density; lanes raised to the fewest that keep it below (capacity kept)")))
    if av_min_raised.any():
        adjustments.append(Adjustment(int(av_min_raised.sum()), (
            f"links: AV minimum headway {o.av_headway_min_factor:g} x human raised to the CFL "
            f"bound (cell + v dt) / (cell x jam per lane) at dt = {dt:g} s")))
    notes = suspicious_links(raw.link_ids, raw.link_from, raw.link_to, C,
                             np.where(slowed, 0.0, v), raw.link_placeholder)

    ids = raw.node_ids
    specs = [
        spec.LinkSpec(
            id=raw.link_ids[i], from_node=ids[raw.link_from[i]], to_node=ids[raw.link_to[i]],
            length_m=float(L[i]), lanes=float(lanes[i]), free_flow_speed_mps=float(v[i]),
            jam_density_vpm=float(lanes[i] * kappa), human_headway_m=float(human[i]),
            av_headway_min_m=float(av_min[i]), av_headway_max_m=float(av_max[i]),
            cells=int(cells[i]),
        )
        for i in range(len(raw.link_ids))
    ]
    return specs, adjustments, notes


def reachable_pairs(raw: RawNetwork) -> np.ndarray:
    """(W,) whether each OD pair has a path that passes through no zone node (``through =
    False``) other than its own ends."""
    n = len(raw.node_ids)
    # Links into a zone node end at a sink copy of it (index n + node), which has no way out.
    head = np.where(raw.node_through[raw.link_to], raw.link_to, n + raw.link_to)
    graph = csr_matrix((np.ones(head.size), (raw.link_from, head)), shape=(2 * n, 2 * n))
    ok = np.zeros(raw.od_origin.size, dtype=bool)
    order = np.argsort(raw.od_origin, kind="stable")
    origins, starts = np.unique(raw.od_origin[order], return_index=True)
    bounds = [*starts[1:], order.size]
    for o, a, b in zip(origins.tolist(), starts.tolist(), bounds, strict=True):
        reached = np.zeros(2 * n, dtype=bool)
        reached[breadth_first_order(graph, o, directed=True, return_predecessors=False)] = True
        rows = order[a:b]
        dest = raw.od_destination[rows]
        ok[rows] = reached[dest] | reached[n + dest]
    return ok


def _demand(raw: RawNetwork, o: ImportOptions) -> tuple[list[spec.DemandSpec], list[Adjustment],
                                                       float, np.ndarray]:
    adjustments: list[Adjustment] = []
    keep = raw.od_origin != raw.od_destination
    if (~keep).any():
        adjustments.append(Adjustment(int((~keep).sum()), (
            "OD pairs dropped: origin = destination (intra-zonal trips use no link)")))
    positive = raw.od_flow_vps > 0
    if (keep & ~positive).any():
        adjustments.append(Adjustment(int((keep & ~positive).sum()), "OD pairs dropped: zero demand"))
    keep &= positive
    reach = reachable_pairs(raw)
    if (keep & ~reach).any():
        adjustments.append(Adjustment(int((keep & ~reach).sum()), (
            "OD pairs dropped: no path from origin to destination (not through zone nodes)")))
    keep &= reach
    w = o.loading_window_s
    if o.demand_profile == "constant":
        times, factors = (0.0, w, w), (1.0, 1.0, 0.0)
    else:  # triangle with the same area as the constant profile
        times, factors = (0.0, w / 2.0, w), (0.0, 2.0, 0.0)
    ids = raw.node_ids
    rates = raw.od_flow_vps * o.demand_scale
    specs = [
        spec.DemandSpec(ids[raw.od_origin[i]], ids[raw.od_destination[i]], o.av_share, times,
                   tuple(float(rates[i]) * f for f in factors))
        for i in np.flatnonzero(keep).tolist()
    ]
    return specs, adjustments, float(rates[keep].sum() * w), keep


def demand_against_capacity(raw: RawNetwork, keep: np.ndarray, scale: float) -> list[str]:
    """The demand [veh/h] that leaves each origin against the capacity of the links out of it,
    network-wide and for the most loaded origins (``keep``: the OD pairs imported)."""
    n = len(raw.node_ids)
    demand = np.bincount(raw.od_origin[keep], weights=raw.od_flow_vps[keep] * scale,
                         minlength=n) * 3600.0
    out_cap = np.bincount(raw.link_from, weights=raw.capacity_vps, minlength=n) * 3600.0
    origins = np.flatnonzero(demand > 0)
    if origins.size == 0:
        return ["none"]
    ratio = demand[origins] / np.where(out_cap[origins] > 0, out_cap[origins], np.inf)
    over = origins[ratio > 1.0]
    worst = int(origins[np.argmax(ratio)])
    lines = [f"{demand.sum():,.0f} veh/h from {origins.size:,} origins, whose links out carry "
             f"{out_cap[origins].sum():,.0f} veh/h ({demand.sum() / out_cap[origins].sum():.0%})"]
    lines.append(f"{over.size:,} origins demand more than their links out carry"
                 + (f"; the most loaded, {raw.node_ids[worst]}: {demand[worst]:,.0f} against "
                    f"{out_cap[worst]:,.0f} veh/h" if over.size else ""))
    return lines


def build_scenario(raw: RawNetwork, options: ImportOptions) -> ImportResult:
    """Apply the conversion rules of this module to ``raw`` (see the module docstring)."""
    o = options
    dt, dt_note = _time_step(raw.free_flow_time_s, o)
    links, link_adjustments, link_notes = _links(raw, o, dt)
    demand, demand_adjustments, vehicles, keep = _demand(raw, o)
    nodes = []
    for i, nid in enumerate(raw.node_ids):
        x, y = (float(c) for c in raw.node_xy_m[i])
        known = math.isfinite(x) and math.isfinite(y)
        nodes.append(spec.NodeSpec(nid, x if known else None, y if known else None,
                              bool(raw.node_through[i])))
    sim = spec.SimulationSpec(
        dt_s=dt,
        horizon_steps=max(1, math.ceil(o.horizon_or_default_s / dt - 1e-9)),
        control_interval_steps=max(1, round(o.control_interval_s / dt)),
        link_model=o.link_model,
    )
    name = o.name or raw.name
    scenario = Scenario(
        name=name,
        description=f"{raw.name}: imported by `{raw.command}` (options in the header comment)",
        simulation=sim,
        route_choice=spec.RouteChoiceSpec(o.mu_per_s, o.mu_per_s, o.max_paths_per_od),
        nodes=tuple(nodes), links=tuple(links), demand=tuple(demand), source="<import>",
    )
    return ImportResult(
        scenario=scenario, options=o, command=raw.command, inputs=raw.inputs,
        notes=(*raw.notes, dt_note, *link_notes),
        adjustments=(*raw.adjustments, *demand_adjustments, *link_adjustments),
        vehicles=vehicles,
        load_lines=tuple(demand_against_capacity(raw, keep, o.demand_scale)),
    )


#: Mean Earth radius [m] (IUGG), for drawing longitude/latitude in metres.
_EARTH_RADIUS_M = 6_371_008.8


def coordinates_m(xy: np.ndarray, unit: str) -> np.ndarray:
    """(N, 2) coordinates in ``unit`` -> metres. ``deg`` (longitude, latitude) is projected
    equirectangularly about the mean point, which is accurate for drawing a city."""
    xy = np.asarray(xy, dtype=np.float64)
    if unit != "deg":
        return xy * LENGTH_UNITS_M[unit]
    known = np.isfinite(xy).all(axis=1)
    lon0, lat0 = xy[known].mean(axis=0) if known.any() else (0.0, 0.0)
    rad = math.pi / 180.0
    x = _EARTH_RADIUS_M * math.cos(lat0 * rad) * (xy[:, 0] - lon0) * rad
    y = _EARTH_RADIUS_M * (xy[:, 1] - lat0) * rad
    return np.stack([x, y], axis=1)


def coordinate_unit(xy: np.ndarray, option: str, known: tuple[str, str] | None,
                    fallback: str) -> tuple[str, str]:
    """The unit of node coordinates and why: the option, else ``deg`` when every point is a
    valid longitude/latitude, else ``known`` (unit, documentation), else ``fallback``."""
    if option != "auto":
        return option, f"coordinates in {option} (coordinate_unit given)"
    pts = np.asarray(xy, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if pts.size and (np.abs(pts[:, 0]) <= 180).all() and (np.abs(pts[:, 1]) <= 90).all():
        return "deg", "coordinates read as longitude/latitude in degrees (all within range)"
    if known is not None:
        return known[0], f"coordinates in {known[0]} ({known[1]})"
    return fallback, f"coordinates assumed in {fallback}, the length unit (used for drawings only)"


# ----------------------------------------------------------------------------- writing


def write_scenario_dir(
    result: ImportResult, out: Path, inline_limit: float = DEFAULT_INLINE_LIMIT,
    force: bool = False,
) -> list[str]:
    """Write ``out/scenario.toml`` and its CSV tables; return the file names written.

    Everything is written into a temporary folder beside ``out`` that is renamed to ``out`` at
    the end, so an error leaves nothing behind (:func:`headway.core.files.staged_folder`).
    ``out`` must not exist or be an empty folder, unless ``force`` (then it is replaced whole).
    Files and the folder honour the umask.

    Raises:
        ValueError: ``out`` holds files and no ``force``.
    """
    text, tables = scenario_files(result.scenario, inline_limit, result.header_comment())
    try:
        atomic_write_folder(out, {**tables, "scenario.toml": text}, force)
    except FileExistsError as exc:
        raise ValueError(f"--out: {exc}") from None
    return ["scenario.toml", *tables]
