"""The dynamics' batched values: :class:`State` (what evolves), :class:`StepOutput` (what one
step produced) and :class:`IntervalTotals` (sums over several steps). Leading axis B: the batch.

Class axis: index 0 is autonomous vehicles (AV), index 1 human-driven vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["STATE_FIELDS", "IntervalTotals", "Outputs", "State", "StepOutput"]


@dataclass(slots=True, eq=False)
class State:
    """Batched simulation state (leading axis B). Immutable by convention: never written to.

    State, StepOutput and IntervalTotals are slotted, not frozen, dataclasses: a frozen
    dataclass's constructor costs about 7x more, paid on every step at B = 1.

    Attributes:
        vehicles: (B, 2, S) vehicles per path slot and class [veh].
        queue: (B, 2, P) origin point-queue per path and class [veh].
        log_share: (B, 2, P) log route shares for new demand, normalised per OD (eqs. 6-7).
        step: (B,) integer step index since the episode start.
        demand_scale: (B,) multiplier of the scenario demand [dimensionless].
    """

    vehicles: np.ndarray
    queue: np.ndarray
    log_share: np.ndarray
    step: np.ndarray
    demand_scale: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.vehicles.shape[0])

    def vehicles_in_network(self) -> np.ndarray:
        """(B,) vehicles on links [veh], summed in the same order whatever the batch size
        or memory layout (numpy's sum order follows the layout)."""
        return _per_state_sum(self.vehicles)

    def total_vehicles(self) -> np.ndarray:
        """(B,) vehicles on links plus queued [veh]."""
        return self.vehicles_in_network() + _per_state_sum(self.queue)

    def take(self, index: np.ndarray | slice) -> State:
        """The sub-batch ``index`` of this state."""
        return State(*(getattr(self, f)[index] for f in STATE_FIELDS))


STATE_FIELDS = ("vehicles", "queue", "log_share", "step", "demand_scale")


def _per_state_sum(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).reshape(a.shape[0], -1).sum(axis=1)


@dataclass(slots=True, eq=False)
class Outputs:
    """The quantities a simulation step produces: per-state metrics of shape (B,), per-cell
    (B, K), per-path (B, P). A :class:`StepOutput` holds one step's; a
    :class:`headway.core.dynamics.Rollout` the series of every step, with a leading (T,) axis.

    Cell quantities describe the state at the start of the step, from which the flows were
    computed; the metrics ``vehicles_in_network``, ``vehicles_queued`` and ``ttt_veh_s`` the
    state at its end (paper eq. 8 sums t = 1..T).
    """

    ttt_veh_s: np.ndarray
    """(B,) vehicles in the network and queued at the end of the step x dt [veh·s]."""
    density_sum_vpm: np.ndarray
    """(B,) sum over links of link density at the end of the step [veh/m] (paper eq. 8)."""
    vehicles_entered: np.ndarray
    """(B,) demand that arrived at the origins during the step [veh]."""
    vehicles_exited: np.ndarray
    """(B,) vehicles that reached their destination during the step [veh]."""
    vehicles_in_network: np.ndarray
    """(B,) vehicles on links at the end of the step [veh]."""
    vehicles_queued: np.ndarray
    """(B,) vehicles waiting at the origins at the end of the step [veh]."""
    cell_av_veh: np.ndarray
    """(B, K) AVs in the cell [veh]."""
    cell_human_veh: np.ndarray
    """(B, K) human-driven vehicles in the cell [veh]."""
    cell_density_vpm: np.ndarray
    """(B, K) density [veh/m]."""
    cell_critical_density_vpm: np.ndarray
    """(B, K) critical density, paper eq. 1 (clamped below jam) [veh/m]."""
    cell_outflow_vps: np.ndarray
    """(B, K) flow leaving the cell during the step [veh/s]."""
    cell_latency_s: np.ndarray
    """(B, K) cell latency, paper eq. 4 [s]."""
    path_latency_s: np.ndarray
    """(B, P) path latency, paper eq. 5 [s]."""


@dataclass(slots=True, eq=False)
class StepOutput(Outputs):
    """What one step produced (:class:`Outputs`), and the headways it applied."""

    headway_applied_m: np.ndarray
    """(B, L) AV headway actually applied after clipping [m]."""


@dataclass(slots=True, eq=False)
class IntervalTotals:
    """Sums over the steps of :func:`advance`, each (B,)."""

    ttt_veh_s: np.ndarray
    """Vehicles in the network and queued, summed over the steps x dt [veh·s]."""
    density_sum_vpm: np.ndarray
    """Paper eq. 8 over the steps: sum of link densities [veh/m · steps]."""
    vehicles_entered: np.ndarray
    vehicles_exited: np.ndarray

