"""Physical consistency of a scenario: :func:`validate` raises :class:`ScenarioError` naming the
file, the field and the reason, and returns the path sets it had to enumerate (so that they are
enumerated once per scenario).
"""

from __future__ import annotations

import numpy as np

from headway.core.scenarios.paths import PathTable, scenario_paths
from headway.core.scenarios.spec import (
    CRITICAL_DENSITY_MARGIN,
    LinkSpec,
    ScenarioError,
    ScenarioFields,
)

__all__ = ["validate"]


def validate(s: ScenarioFields) -> PathTable:
    """Check a scenario; return the path set of every OD pair, in demand order.

    Checks: headway bounds ordered; the critical density (paper eq. 1) stays at or below jam
    density for every autonomy fraction and headway in bounds; human-only critical density
    strictly below jam; CTM cells satisfy the CFL condition ``max(v, w) dt <= cell length``
    (w the backward wave speed at the largest reachable critical density); the paper
    link model uses one cell per link; every OD has a path; every path is connected; initial
    vehicles sit on links that some path uses.
    """
    if s.simulation.max_latency_factor < 1.0:
        raise ScenarioError(
            s.source, "simulation.max_latency_factor",
            f"must be >= 1 (the cap is a multiple of the free-flow time), got "
            f"{s.simulation.max_latency_factor:g}",
        )
    for i, lk in enumerate(s.links):
        _check_link(s, f"links[{i}]", lk)
    _check_explicit_paths(s)
    paths = scenario_paths(s)
    counts = np.bincount(paths.od, minlength=len(s.demand))
    if np.any(counts == 0):
        i = int(np.argmin(counts))
        d = s.demand[i]
        raise ScenarioError(
            s.source, f"demand[{i}]", f"no path from {d.origin!r} to {d.destination!r}"
        )
    L = len(s.links)
    path_of_link = np.repeat(np.arange(paths.num_paths), np.diff(paths.offsets))
    used = np.bincount(paths.links, minlength=L) > 0
    has_av = np.array([d.av_share > 0 for d in s.demand], dtype=bool)[paths.od][path_of_link]
    av_reachable = np.bincount(paths.links[has_av], minlength=L) > 0
    av_reachable |= np.array([lk.initial_av > 0 for lk in s.links], dtype=bool)
    if s.simulation.link_model == "ctm":
        for i, lk in enumerate(s.links):
            _check_backward_wave(s, f"links[{i}]", lk, bool(av_reachable[i]))
    for i, lk in enumerate(s.links):
        _check_initial_vehicles(s, f"links[{i}]", lk, bool(used[i]))
    return paths


def _check_link(s: ScenarioFields, where: str, lk: LinkSpec) -> None:
    """Headway bounds, critical densities against jam, cells and the forward CFL condition."""
    src, dt = s.source, s.simulation.dt_s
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


def _check_explicit_paths(s: ScenarioFields) -> None:
    """Explicit paths must be connected and go from origin to destination."""
    by_id = {lk.id: lk for lk in s.links}
    for i, d in enumerate(s.demand):
        if d.paths is None:
            continue
        for j, p in enumerate(d.paths):
            where = f"demand[{i}].paths[{j}]"
            if by_id[p[0]].from_node != d.origin:
                raise ScenarioError(s.source, where, f"does not start at origin {d.origin!r}")
            if by_id[p[-1]].to_node != d.destination:
                raise ScenarioError(
                    s.source, where, f"does not end at destination {d.destination!r}"
                )
            for a, b in zip(p[:-1], p[1:], strict=True):
                if by_id[a].to_node != by_id[b].from_node:
                    raise ScenarioError(
                        s.source, where, f"links {a!r} and {b!r} are not consecutive"
                    )
            if len(set(p)) != len(p):
                raise ScenarioError(s.source, where, "a path may not use a link twice")
            if any(by_id[x].to_node == d.destination for x in p[:-1]):
                # The state is per destination: vehicles leave where a link reaches it.
                raise ScenarioError(
                    s.source, where,
                    f"passes through its destination {d.destination!r} before its end",
                )


def _check_backward_wave(s: ScenarioFields, where: str, lk: LinkSpec, av_reachable: bool) -> None:
    """CTM: the congested branch needs the backward wave speed w = C / (jam - n_c) within the
    CFL bound too. w is largest at the largest critical density the link can reach: all AVs at
    the minimum headway (clamped below jam as in the kernel) if AVs can be on it, else the
    human-only value."""
    dt = s.simulation.dt_s
    cell_len = lk.length_m / lk.cells
    nc = lk.max_critical_density_vpm if av_reachable else lk.lanes / lk.human_headway_m
    nc = min(nc, lk.jam_density_vpm * (1 - CRITICAL_DENSITY_MARGIN))
    wave = lk.free_flow_speed_mps * nc / (lk.jam_density_vpm - nc)
    if wave * dt > cell_len * (1 + 1e-12):
        raise ScenarioError(
            s.source, f"{where}.cells",
            f"link {lk.id!r}: CFL condition broken for the backward wave: at its largest "
            f"critical density {nc:.4g} veh/m the wave speed is {wave:.4g} m/s, and "
            f"{wave:.4g} m/s * {dt:g} s = {wave * dt:.4g} m exceeds the cell length "
            f"{cell_len:g} m; use fewer cells, a smaller dt_s or a larger "
            "av_headway_min_m",
        )


def _check_initial_vehicles(s: ScenarioFields, where: str, lk: LinkSpec, used: bool) -> None:
    """Initial vehicles must sit on a link some path uses, within its storage."""
    if lk.initial_av + lk.initial_human > 0 and not used:
        raise ScenarioError(
            s.source, f"{where}.initial_av",
            f"link {lk.id!r} holds initial vehicles but no path uses it",
        )
    storage = lk.jam_density_vpm * lk.length_m
    if lk.initial_av + lk.initial_human > storage * (1 + 1e-12):
        raise ScenarioError(
            s.source, f"{where}.initial_av",
            f"link {lk.id!r}: {lk.initial_av + lk.initial_human:g} initial vehicles exceed "
            f"its storage jam_density * length = {storage:g} veh",
        )
