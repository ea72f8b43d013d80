"""Per-link and per-cell quantities: the vehicles on each link of a batched state
(:func:`link_vehicles`, what the controllers and the per-link agents read), and the series
computed from a :class:`headway.core.simulation.dynamics.Rollout`: the run-folder tables of
``headway simulate --out`` (:func:`run_series`: ``links.csv`` / ``links.parquet`` and
``network.csv``, ``docs/viewer.md``) and the density ratios of the heat maps.

Timing (one convention for every series here): row ``step = t`` describes step t, which runs
from ``t·dt`` to ``time_s = (t + 1)·dt``. Vehicles, densities and the AV share are the state at
the END of the step, the states whose sum over steps is the TTT (paper eq. 8 sums t = 1..T);
flows and speeds are what moved DURING the step; the critical density (eq. 1), the latency
(eq. 4) and the AV headway are those that set the step's flows. Every timing-dependent read of
the rollout's cells goes through :func:`cell_vehicles_around_steps`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from headway.core.arrays.params import Params
from headway.core.simulation.dynamics import Rollout
from headway.core.simulation.state import State

__all__ = [
    "LINK_COLUMNS",
    "NETWORK_COLUMNS",
    "CellVehicles",
    "LinkSeries",
    "NetworkSeries",
    "cell_density_ratio",
    "cell_vehicles",
    "cell_vehicles_around_steps",
    "link_density_ratio",
    "link_vehicles",
    "run_series",
]


def _sum_runs(vehicles: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """(B, 2, size): sums of (B, 2, M) slot vehicles over contiguous runs of slots
    (``starts``, (size + 1,)), in a fixed order whatever the batch size; empty runs hold 0."""
    out = np.zeros((vehicles.shape[0], 2, size))
    used = np.flatnonzero(np.diff(starts) > 0)
    if used.size:
        out[:, :, used] = np.add.reduceat(vehicles, starts[used], axis=2)
    return out


def link_vehicles(state: State, params: Params) -> np.ndarray:
    """(B, 2, L) vehicles on each link per class [veh] (class 0 AV, 1 human): the sum over the
    link's (cell, destination) slots of a batched state. A link's slots are contiguous, so this
    is one fixed-order reduction per link: every batch member's value is bit-identical
    whatever the batch size. Links that no path uses hold 0."""
    net = params.network
    return _sum_runs(state.vehicles, net.link_slot_start, net.num_links)


def cell_vehicles(state: State, params: Params) -> np.ndarray:
    """(B, 2, K) vehicles in each cell per class [veh] of a batched state (a cell's slots are
    contiguous; cells no path uses hold 0)."""
    net = params.network
    return _sum_runs(state.vehicles, net.cell_slot_start, net.num_cells)


@dataclass(frozen=True, eq=False)
class CellVehicles:
    """Vehicles per step, class and cell of one batch member, arrays (T, 2, K) [veh]
    (class 0 AV, 1 human)."""

    start: np.ndarray
    """At the start of each step: the state the step's flows were computed from."""
    end: np.ndarray
    """At the end of each step: the states whose sum over the steps x dt is the TTT."""


def cell_vehicles_around_steps(result: Rollout, index: int = 0) -> CellVehicles:
    """The vehicles of batch member ``index`` in every cell at the start and at the end of
    every step: the one place where the series of this module read the rollout's per-cell
    vehicles, so that they follow the recording convention of the dynamics core.

    The core records each step's cells at its END (``Rollout.cell_av_veh[t]``); the start of
    step t is the end of step t - 1, and that of step 0 the rollout's initial state.
    """
    end = np.stack([result.cell_av_veh[:, index], result.cell_human_veh[:, index]], axis=1)
    first = cell_vehicles(result.initial_state.take(slice(index, index + 1)), result.params)
    start = np.concatenate([first, end[:-1]], axis=0)
    return CellVehicles(start=start, end=end)


def cell_density_ratio(result: Rollout, index: int = 0) -> np.ndarray:
    """(K, T) cell density over jam density [0-1] of batch member ``index`` at the end of each
    step (cells in link order, upstream first): the per-cell heat map of a CTM run."""
    p = result.params
    veh = cell_vehicles_around_steps(result, index).end.sum(axis=1)  # (T, K)
    return (veh / (p.cell_jam_density_vpm * p.cell_length_m)).T


def link_density_ratio(result: Rollout, index: int = 0) -> np.ndarray:
    """(L, T) link density over jam density [0-1] of batch member ``index`` at the end of each
    step, from cell totals."""
    net = result.params.network
    veh = cell_vehicles_around_steps(result, index).end.sum(axis=1)  # (T, K)
    link_veh = np.zeros((veh.shape[0], net.num_links))
    np.add.at(link_veh, (slice(None), net.cell_link), veh)  # type: ignore[arg-type]  # numpy stubs
    return (link_veh / (net.link_jam_density_vpm * net.link_length_m)).T


# ------------------------------------------------------------------------- run-folder series


@dataclass(frozen=True, eq=False)
class LinkSeries:
    """Per-cell series of a run (``links.csv``): arrays (F, C) for F recorded steps and C
    cells, the cells in scenario link order and, within a link, from its upstream end (cell 0)
    downstream. Timing: the module docstring."""

    step: np.ndarray
    """(F,) recorded step numbers t, increasing (0-based)."""
    time_s: np.ndarray
    """(F,) simulated time at the end of the step, (t + 1)·dt [s]."""
    av_veh: np.ndarray
    """Autonomous vehicles in the cell at the end of the step [veh]."""
    human_veh: np.ndarray
    """Human-driven vehicles in the cell at the end of the step [veh]."""
    density_vpm: np.ndarray
    """Density of all lanes at the end of the step, (av_veh + human_veh) / cell length
    [veh/m]."""
    critical_density_vpm: np.ndarray
    """Critical density (paper eq. 1, clamped below jam) that set the step's flows [veh/m]."""
    flow_vps: np.ndarray
    """Flow out of the cell during the step [veh/s]."""
    speed_mps: np.ndarray
    """Mean speed during the step: flow_vps / the density at the start of the step (the
    free-flow speed in a cell that was empty) [m/s]."""
    latency_s: np.ndarray
    """Cell latency (paper eq. 4) that set the step's route choice [s]."""
    av_headway_m: np.ndarray
    """AV space headway applied on the cell's link during the step [m]."""
    av_share: np.ndarray
    """AV fraction of the vehicles in the cell at the end of the step [0-1]; NaN where the
    cell is empty."""

    @property
    def num_frames(self) -> int:
        """F, the number of recorded steps."""
        return int(self.step.shape[0])


@dataclass(frozen=True, eq=False)
class NetworkSeries:
    """Network totals per step (``network.csv``), arrays (T,). Timing: the module docstring."""

    step: np.ndarray
    """Step numbers t, increasing (0-based)."""
    time_s: np.ndarray
    """Simulated time at the end of the step, (t + 1)·dt [s]."""
    ttt_so_far_veh_h: np.ndarray
    """Total travel time accumulated up to the end of this step [veh·h]."""
    vehicles_in_network: np.ndarray
    """Vehicles on links at the end of the step [veh]."""
    vehicles_queued: np.ndarray
    """Vehicles waiting at origins at the end of the step [veh]."""
    vehicles_entered: np.ndarray
    """Vehicles that arrived at their origin (joined its queue) during the step [veh]."""
    vehicles_exited: np.ndarray
    """Vehicles that reached their destination during the step [veh]."""


#: Columns of ``links.csv`` / ``links.parquet`` (``link`` is text, ``step``/``cell`` integers).
LINK_COLUMNS: tuple[str, ...] = ("step", "time_s", "link", "cell") + tuple(
    f.name for f in fields(LinkSeries) if f.name not in ("step", "time_s")
)
#: Columns of ``network.csv``.
NETWORK_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(NetworkSeries))


def run_series(result: Rollout, index: int = 0,
               record_every: int = 1) -> tuple[LinkSeries, NetworkSeries]:
    """The run-folder series of batch member ``index`` of a rollout (``record_cells=True``).

    Args:
        record_every: keep every n-th step in the per-cell series (steps n − 1, 2n − 1, ...,
            and always the last step); the network series keeps every step.
    """
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise ValueError(f"record_every must be a positive integer, got {record_every!r}")
    p = result.params
    net = p.network
    T = p.horizon_steps
    if result.cell_av_veh.shape[-1] != net.num_cells:
        raise ValueError("the rollout did not record cells (record_cells=False)")
    steps = np.arange(T)
    kept = np.unique(np.append(np.arange(record_every - 1, T, record_every), T - 1))
    cells = cell_vehicles_around_steps(result, index)
    av, hu = cells.end[kept, 0], cells.end[kept, 1]
    total = av + hu
    start_density = cells.start[kept].sum(axis=1) / p.cell_length_m
    flow = result.cell_outflow_vps[kept, index]
    speed = np.divide(flow, start_density, out=np.broadcast_to(
        p.cell_free_flow_speed_mps, flow.shape).copy(), where=start_density > 1e-12)
    links = LinkSeries(
        step=kept, time_s=(kept + 1) * p.dt_s, av_veh=av, human_veh=hu,
        density_vpm=total / p.cell_length_m,
        critical_density_vpm=result.cell_critical_density_vpm[kept, index], flow_vps=flow,
        # Round-off can put flow / density a hair above the free-flow speed.
        speed_mps=np.minimum(speed, p.cell_free_flow_speed_mps),
        latency_s=result.cell_latency_s[kept, index],
        av_headway_m=result.headway_m[kept, index][:, net.cell_link],
        av_share=np.divide(av, total, out=np.full_like(total, np.nan), where=total > 1e-12),
    )
    network = NetworkSeries(
        step=steps, time_s=(steps + 1) * p.dt_s,
        ttt_so_far_veh_h=np.cumsum(result.ttt_veh_s[:, index]) / 3600.0,
        vehicles_in_network=result.vehicles_in_network[:, index],
        vehicles_queued=result.vehicles_queued[:, index],
        vehicles_entered=result.vehicles_entered[:, index],
        vehicles_exited=result.vehicles_exited[:, index],
    )
    return links, network
