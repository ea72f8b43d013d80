"""Per-link quantities: the vehicles on each link of a batched state (:func:`link_vehicles`,
what the controllers and the per-link agents read), and the series computed from a
:class:`headway.core.dynamics.Rollout` (the ``links.csv`` table of ``headway simulate``, the
link density ratios of the heat maps)."""

from __future__ import annotations

import numpy as np

from headway.core.dynamics import Rollout
from headway.core.files import csv_text
from headway.core.params import Params
from headway.core.state import State

__all__ = ["link_density_ratio", "link_vehicles", "links_csv"]


def link_vehicles(state: State, params: Params) -> np.ndarray:
    """(B, 2, L) vehicles on each link per class [veh] (class 0 AV, 1 human): the sum over the
    link's (cell, destination) slots of a batched state. A link's slots are contiguous, so this
    is one fixed-order reduction per link: every batch member's value is bit-identical
    whatever the batch size. Links that no path uses hold 0."""
    net = params.network
    starts = net.link_slot_start
    out = np.zeros((state.batch_size, 2, net.num_links))
    used = np.flatnonzero(np.diff(starts) > 0)
    if used.size:
        out[:, :, used] = np.add.reduceat(state.vehicles, starts[used], axis=2)
    return out


def link_density_ratio(result: Rollout, index: int = 0) -> np.ndarray:
    """(L, T) link density over jam density [0-1] of batch member ``index``, from cell totals."""
    net = result.params.network
    veh = result.cell_av_veh[:, index] + result.cell_human_veh[:, index]  # (T, K)
    link_veh = np.zeros((veh.shape[0], net.num_links))
    np.add.at(link_veh, (slice(None), net.cell_link), veh)  # type: ignore[arg-type]  # numpy stubs
    return (link_veh / (net.link_jam_density_vpm * net.link_length_m)).T


def links_csv(result: Rollout, index: int = 0) -> str:
    """Long-format per-step, per-cell series of batch member ``index`` (the ``links.csv`` of
    ``headway simulate``): ``step,time_s,link,cell`` then the cell series of the rollout
    (vehicles [veh], densities [veh/m], outflow [veh/s], latency [s])."""
    p = result.params
    net = p.network
    T, K = p.horizon_steps, net.num_cells
    cols = {
        "av_veh": result.cell_av_veh[:, index],
        "human_veh": result.cell_human_veh[:, index],
        "density_vpm": result.cell_density_vpm[:, index],
        "critical_density_vpm": result.cell_critical_density_vpm[:, index],
        "flow_vps": result.cell_outflow_vps[:, index],
        "latency_s": result.cell_latency_s[:, index],
    }
    steps = np.repeat(np.arange(T), K)
    cells = np.tile(np.arange(K), T)
    # Link ids are free text: quote them as the csv module would.
    quoted = [csv_text([lid], []).rstrip("\n") for lid in net.link_ids]
    link_names = np.array(quoted, dtype=object)[net.cell_link][cells]
    cell_in_link = net.cell_index_in_link[cells]
    lines = ["step,time_s,link,cell," + ",".join(cols)]
    flat = [c.reshape(-1) for c in cols.values()]
    for r in range(T * K):
        vals = ",".join(f"{c[r]:.10g}" for c in flat)
        lines.append(f"{steps[r]},{steps[r] * p.dt_s:g},{link_names[r]},{cell_in_link[r]},{vals}")
    return "\n".join(lines) + "\n"
