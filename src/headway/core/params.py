"""Everything constant during an episode, compiled once from a scenario: :class:`Params`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from headway.core.network import Network, readonly_array
from headway.core.scenario import Scenario
from headway.core.spec import CRITICAL_DENSITY_MARGIN

__all__ = ["Params", "as_params", "make_params"]


@dataclass(frozen=True, eq=False)
class Params:
    """Everything constant during an episode. Build with :func:`make_params`.

    Per-cell arrays have shape (K,), per-path (P,), per-link (L,).
    """

    network: Network
    dt_s: float
    """Time step [s]."""
    horizon_steps: int
    control_interval_steps: int
    link_model: Literal["paper", "ctm"]
    mu_per_class: np.ndarray
    """(2,) route-choice rationality [1/s] of (AV, human), paper eqs. 6-7."""
    demand_vps: np.ndarray
    """(horizon_steps + 1, W) OD demand at the start of each step [veh/s]."""
    class_share_per_path: np.ndarray
    """(2, P) share of the path's OD demand that is (AV, human)."""
    cell_length_m: np.ndarray
    cell_free_flow_speed_mps: np.ndarray
    cell_jam_density_vpm: np.ndarray
    cell_lanes: np.ndarray
    cell_human_headway_m: np.ndarray
    cell_critical_density_cap_vpm: np.ndarray
    """Critical density is clamped to (1 - CRITICAL_DENSITY_MARGIN) x jam density [veh/m]."""
    cell_free_flow_time_s: np.ndarray
    cell_max_latency_s: np.ndarray
    slot_inv_link_length_per_m: np.ndarray
    """(S,) 1 / length of the slot's link [1/m]: turns slot vehicles into the link-density sum."""
    initial_vehicles: np.ndarray
    """(2, S) initial vehicles per slot [veh]."""
    initial_log_share: np.ndarray
    """(2, P) initial log route shares (uniform over each OD's paths)."""
    cell_table: np.ndarray
    """(8, K) the per-cell constants above packed for the compiled kernel."""
    link_table: np.ndarray
    """(3, L) rows: AV headway min, max, human headway [m]."""
    od_start_ext: np.ndarray
    """(W + 1,) first path of each OD, then P."""

    @property
    def horizon_s(self) -> float:
        """Episode length [s]."""
        return self.dt_s * self.horizon_steps

    @property
    def num_decisions(self) -> int:
        """Headway decisions per episode: ``ceil(horizon_steps / control_interval_steps)``
        (the last one may hold for fewer steps)."""
        return -(-self.horizon_steps // self.control_interval_steps)



def make_params(scenario: Scenario, network: Network | None = None) -> Params:
    """Compile a validated scenario into dynamics parameters."""
    net = network if network is not None else Network.from_scenario(scenario)
    sim = scenario.simulation
    cl = net.cell_link
    T = sim.horizon_steps
    times = np.arange(T + 1) * sim.dt_s
    demand = np.array([[d.rate_vps(float(t)) for d in scenario.demand] for t in times])
    od_share = net.od_av_share
    class_share = np.stack([od_share, 1.0 - od_share])[:, net.path_od]
    v = net.link_free_flow_speed_mps[cl]
    length = net.cell_length_m
    fft = length / v
    # Initial vehicles: each link's vehicles spread evenly over its cells and over the paths
    # that use it (the scenario gives link totals, not path composition).
    link_initial = np.array(
        [[lk.initial_av for lk in scenario.links], [lk.initial_human for lk in scenario.links]]
    )
    slots_per_cell = np.bincount(net.slot_cell, minlength=net.num_cells)
    per_slot = (
        link_initial[:, net.slot_link]
        / net.link_cells[net.slot_link]
        / slots_per_cell[net.slot_cell]
    )
    log_share = np.zeros(net.num_paths)
    for w in range(net.num_ods):
        members = net.path_od == w
        log_share[members] = -np.log(members.sum())
    ro = _readonly
    jam = net.link_jam_density_vpm[cl]
    cell_table = np.stack([
        length, v, jam, net.link_lanes[cl], net.link_human_headway_m[cl],
        jam * (1.0 - CRITICAL_DENSITY_MARGIN), fft * sim.max_latency_factor,
        net.cell_default_av_share,
    ])
    link_table = np.stack([
        net.link_av_headway_min_m, net.link_av_headway_max_m, net.link_human_headway_m
    ])
    od_start_ext = readonly_array(np.append(net.od_path_start, net.num_paths), np.int64)
    return Params(
        network=net,
        dt_s=sim.dt_s,
        horizon_steps=T,
        control_interval_steps=sim.control_interval_steps,
        link_model=sim.link_model,
        mu_per_class=ro(np.array([scenario.route_choice.mu_av, scenario.route_choice.mu_human])),
        demand_vps=ro(demand),
        class_share_per_path=ro(class_share),
        cell_length_m=ro(length.copy()),
        cell_free_flow_speed_mps=ro(v),
        cell_jam_density_vpm=ro(net.link_jam_density_vpm[cl] / 1.0),
        cell_lanes=ro(net.link_lanes[cl] / 1.0),
        cell_human_headway_m=ro(net.link_human_headway_m[cl] / 1.0),
        cell_critical_density_cap_vpm=ro(
            net.link_jam_density_vpm[cl] * (1.0 - CRITICAL_DENSITY_MARGIN)
        ),
        cell_free_flow_time_s=ro(fft),
        cell_max_latency_s=ro(fft * sim.max_latency_factor),
        slot_inv_link_length_per_m=ro(1.0 / net.link_length_m[net.slot_link]),
        initial_vehicles=ro(per_slot),
        initial_log_share=ro(np.stack([log_share, log_share])),
        cell_table=ro(cell_table),
        link_table=ro(link_table),
        od_start_ext=od_start_ext,
    )


def _readonly(a: np.ndarray) -> np.ndarray:
    return readonly_array(a, float)


def as_params(scenario_or_params: Scenario | Params) -> Params:
    """``scenario_or_params`` compiled with :func:`make_params`, or as it is if already compiled."""
    if isinstance(scenario_or_params, Params):
        return scenario_or_params
    if isinstance(scenario_or_params, Scenario):
        return make_params(scenario_or_params)
    raise TypeError(f"expected a Scenario or Params, got {type(scenario_or_params).__name__}")
