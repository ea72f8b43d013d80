"""Trip statistics and gridlock reports of one rollout member (docs/model.md, "Trips and
gridlock").

**Trip statistics** (:func:`trip_statistics`): the figures a microscopic simulator's analyzer
reports (trips, completed trips, mean trip time, mean delay), for a macroscopic model whose
vehicles are not individuals. They are read off two cumulative curves per destination d,
with time measured from the rollout's start (t = 0, the state it started from):

- arrivals ``A_d(t)``: the vehicles bound for d present at t = 0 (on links or queued; the
  *initial vehicles* ``I_d``) plus the demand bound for d that has joined the origin queues by
  t (``vehicles_entered_per_destination``): ``A_d(0) = I_d``;
- exits ``D_d(t)``: the vehicles that have reached d by t (``vehicles_exited_per_destination``).

Both are known at the step boundaries ``t_k = k dt`` and taken linear in between (a step's
arrivals and exits spread evenly over the step). Vehicles bound for the same destination are
served first in, first out: the n-th vehicle to reach d is the n-th of d's arrivals, the
initial vehicles first (as if they had all arrived at t = 0, ahead of the demand). A vehicle
at level n of the curves has trip time ``D_d^-1(n) - A_d^-1(n)`` [s]. Then, per destination:

- ``trips_veh``: demand that joined the origin queues during the rollout, ``A_d(T) - I_d``
  (initial vehicles are not trips: ``initial_vehicles_veh``);
- ``completed_trips_veh``: the trips that reached d, ``clip(D_d(T) - I_d, 0, trips)``
  (the initial vehicles leave first; ``initial_completed_veh`` counts them);
- total trip time of the completed trips: ``∫_{I_d}^{I_d + completed} (D_d^-1(n) - A_d^-1(n)) dn``
  [veh·s], the area between the two curves over those levels (trip time includes the wait in
  the origin queue, as in UXsim, whose trip time is arrival minus scheduled departure);
- free-flow time ``f_d`` [s]: the OD's shortest free-flow time over its path set
  (``Σ length / free-flow speed`` over the links of its fastest path, which is the first path
  of an enumerated path set), averaged over the OD pairs w of d weighted by their demand over
  the horizon ``Σ_t q_w(t) dt`` (every destination's mix, over the whole rollout);
- total delay: total trip time minus ``completed_d f_d`` [veh·s].

The network figures sum these over destinations: ``mean_trip_time_s`` = total trip time /
completed trips, ``mean_delay_s`` = total delay / completed trips (NaN without completed
trips). ``time_in_system_veh_s`` = ``Σ_d ∫_0^T (A_d - D_d) dt`` over every vehicle (initial,
completed or not), the same linear-in-step convention (TTT sums the end-of-step states
instead; the two differ by ``dt (N(T) - N(0)) / 2``).

``I_d`` is not stored in a rollout: it follows from conservation at the end,
``I_d = N_d(T) + Q_d(T) + D_d(T) - (A_d(T) - I_d)``, with ``N_d(T)`` and ``Q_d(T)`` the
vehicles bound for d on links and queued in the final state.

Checks (``tests/test_trips.py``): in free flow on one link (CTM or paper model, any number
of cells), the trip time is exactly the free-flow time and the delay 0; a point queue in
front of a CTM bottleneck adds its closed-form wait; counts are conserved.

**Gridlock** (:func:`gridlock_report`): a link is *stuck* while it holds more than 0.5 veh
and sends none (``link_stuck_s``, the time it has been so without interruption). A link
whose stuck time reaches ``threshold_s`` (default :data:`GRIDLOCK_THRESHOLD_S` = 600 s) is
reported as gridlocked: its id, the first time the threshold was reached, its vehicles then
and at the end. A congested link that still discharges resets its stuck time every step,
so this reports vehicles that cannot move at all, not slow traffic; 600 s (ten minutes, 120
steps at dt = 5 s) is far longer than any signal-free queue stays completely still, and
short enough to flag a lock-up well before the end of a one- or two-hour run. A rollout
without link series (``record_cells=False``) is reported from its final state only: the
links stuck for at least the threshold at the end, detected when their current stuck spell
reached it (``T - stuck_s + threshold_s``); spells that ended before the end are not seen.

A lock-up need not be exact: links at jam density that feed each other in a cycle can keep
leaking tiny flows (the CTM's flows decay towards zero without reaching it), so their stuck
time keeps resetting. The report therefore also lists the links *jammed at the end*: density
at least :data:`JAM_FRACTION` (99%) of jam density, which take (almost) no vehicles, and the
vehicles on them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from headway.core.arrays.params import Params
from headway.core.simulation.dynamics import Rollout
from headway.core.simulation.series import link_vehicles
from headway.core.simulation.state import FloatRecord

__all__ = [
    "GRIDLOCK_THRESHOLD_S", "JAM_FRACTION", "GridlockLink", "GridlockReport", "TripStatistics",
    "destination_free_flow_time_s", "gridlock_report", "initial_vehicles_per_destination",
    "od_free_flow_time_s", "trip_statistics", "trip_statistics_from_curves",
]

GRIDLOCK_THRESHOLD_S = 600.0
"""Default stuck time [s] from which a link is reported as gridlocked (module docstring)."""
JAM_FRACTION = 0.99
"""A link whose density is at least this fraction of jam density is *jammed* [0-1]."""


@dataclass(frozen=True)
class TripStatistics(FloatRecord):
    """Trip figures of one simulation (definitions: module docstring). Counts in veh, times
    in s; means are NaN when no trip completed."""

    trips_veh: float
    """Demand that joined the origin queues during the rollout [veh]."""
    completed_trips_veh: float
    """Trips that reached their destination by the end [veh]."""
    completed_share: float
    """completed / trips [0-1] (NaN without trips)."""
    mean_trip_time_s: float
    """Mean trip time of the completed trips, origin queue included [s]."""
    mean_free_flow_time_s: float
    """Mean free-flow time of the completed trips [s]."""
    mean_delay_s: float
    """Mean trip time minus free-flow time of the completed trips [s]."""
    total_trip_time_veh_s: float
    """Sum of the completed trips' times [veh·s] (UXsim's ``total_travel_time``)."""
    total_delay_veh_s: float
    """Sum of the completed trips' delays [veh·s]."""
    time_in_system_veh_s: float
    """Time every vehicle spent queued or on links during the rollout [veh·s]."""
    initial_vehicles_veh: float
    """Vehicles on links or queued at the start (not trips) [veh]."""
    initial_completed_veh: float
    """Of the initial vehicles, those that reached their destination [veh]."""

    def summary_fields(self) -> dict[str, float]:
        """The figures of a run's summary (``headway simulate``'s ``summary.json``): trips,
        completed trips and share, mean trip time [s and min], mean delay [s]."""
        return {
            "trips_veh": self.trips_veh,
            "completed_trips_veh": self.completed_trips_veh,
            "completed_share": self.completed_share,
            "mean_trip_time_s": self.mean_trip_time_s,
            "mean_trip_time_min": self.mean_trip_time_s / 60.0,
            "mean_delay_s": self.mean_delay_s,
        }


def od_free_flow_time_s(params: Params) -> np.ndarray:
    """(W,) shortest free-flow time of each OD pair over its path set [s]: the minimum over its
    paths of ``Σ length / free-flow speed`` of their links (the first path of an enumerated
    path set, which is sorted by free-flow time)."""
    net = params.network
    link_fft = net.link_length_m / net.link_free_flow_speed_mps
    path_fft = np.add.reduceat(link_fft[net.path_links], net.path_link_start[:-1])
    return np.minimum.reduceat(path_fft, net.od_path_start[:-1])


def destination_free_flow_time_s(params: Params) -> np.ndarray:
    """(R,) free-flow time of a trip to each destination [s]: :func:`od_free_flow_time_s`
    averaged over the destination's OD pairs, weighted by their demand over the horizon (the
    plain mean where the destination has no demand)."""
    net = params.network
    demand = params.demand_vps[: params.horizon_steps].sum(axis=0) * params.dt_s  # (W,)
    fft = od_free_flow_time_s(params)
    R = net.num_destinations
    num = np.bincount(net.od_dest, weights=demand * fft, minlength=R)
    den = np.bincount(net.od_dest, weights=demand, minlength=R)
    plain = np.bincount(net.od_dest, weights=fft, minlength=R) / np.bincount(net.od_dest, minlength=R)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), plain)


def initial_vehicles_per_destination(result: Rollout, index: int = 0) -> np.ndarray:
    """(R,) vehicles bound for each destination at the rollout's start [veh], from
    conservation: in the final state (on links and queued) + exited - entered (clipped at 0
    against round-off)."""
    net = result.params.network
    fs = result.final_state
    R = net.num_destinations
    on_links = np.bincount(net.ld_dest[net.slot_ld], weights=fs.vehicles[index].sum(axis=0),
                           minlength=R)
    queued = np.bincount(net.od_dest[net.entry_od], weights=fs.queue[index].sum(axis=0),
                         minlength=R)
    entered = result.vehicles_entered_per_destination[:, index].sum(axis=0)
    exited = result.vehicles_exited_per_destination[:, index].sum(axis=0)
    return np.maximum(on_links + queued + exited - entered, 0.0)


def _cumulative(start: np.ndarray, flows: np.ndarray) -> np.ndarray:
    """(T + 1, R) nondecreasing cumulative curve from its start (R,) and per-step flows (T, R)."""
    out = np.empty((flows.shape[0] + 1, flows.shape[1]))
    out[0] = start
    np.cumsum(np.maximum(flows, 0.0), axis=0, out=out[1:])
    out[1:] += start
    return np.maximum.accumulate(out, axis=0)


def _inverse_integral(curve: np.ndarray, dt_s: float, level: float) -> float:
    """``∫_0^level C^-1(n) dn`` [veh·s] for a nondecreasing piecewise-linear curve C with values
    ``curve`` (T + 1,) at t = k dt, taking ``C^-1 = 0`` below ``C(0)``; ``level <= C(T)``.
    Integration by parts: ``level t* - ∫_0^t* C dt`` with ``C(t*) = level`` (any such t*:
    the expression does not depend on which, on a flat part of C)."""
    k = int(np.searchsorted(curve, level, side="left"))
    if k == 0:
        return 0.0
    k = min(k, curve.shape[0] - 1)
    c0, c1 = float(curve[k - 1]), float(curve[k])
    frac = min(max((level - c0) / (c1 - c0), 0.0), 1.0) if c1 > c0 else 1.0
    area_before = dt_s * float(np.sum(curve[: k - 1] + curve[1:k])) / 2.0
    c_star = c0 + frac * (c1 - c0)
    area = area_before + dt_s * frac * (c0 + c_star) / 2.0
    t_star = dt_s * (k - 1 + frac)
    return level * t_star - area


def trip_statistics_from_curves(
    dt_s: float, entered_veh: np.ndarray, exited_veh: np.ndarray, initial_veh: np.ndarray,
    free_flow_time_s: np.ndarray,
) -> TripStatistics:
    """Trip statistics from per-destination flows (definitions: module docstring).

    Args:
        dt_s: step length [s].
        entered_veh: (T, R) demand that joined the origin queues in each step [veh].
        exited_veh: (T, R) vehicles that reached each destination in each step [veh].
        initial_veh: (R,) vehicles bound for each destination at t = 0 [veh].
        free_flow_time_s: (R,) free-flow time of a trip to each destination [s].
    """
    entered = np.asarray(entered_veh, dtype=float)
    exited = np.asarray(exited_veh, dtype=float)
    initial = np.asarray(initial_veh, dtype=float)
    fft = np.asarray(free_flow_time_s, dtype=float)
    if entered.ndim != 2 or exited.shape != entered.shape or initial.shape != entered.shape[1:] \
            or fft.shape != initial.shape:
        raise ValueError(f"inconsistent shapes: entered {entered.shape}, exited {exited.shape}, "
                         f"initial {initial.shape}, free flow {fft.shape}")
    arrivals = _cumulative(initial, entered)
    exits = _cumulative(np.zeros_like(initial), exited)
    trips = arrivals[-1] - arrivals[0]
    done_all = np.minimum(exits[-1], arrivals[-1])
    completed = np.clip(done_all - initial, 0.0, trips)
    initial_done = np.minimum(done_all, initial)
    total_tt = np.zeros(initial.shape[0])
    for d in np.flatnonzero(completed > 0):
        lo, hi = float(initial[d]), float(initial[d] + completed[d])
        a, x = arrivals[:, d], exits[:, d]
        total_tt[d] = ((_inverse_integral(x, dt_s, hi) - _inverse_integral(x, dt_s, lo))
                       - (_inverse_integral(a, dt_s, hi) - _inverse_integral(a, dt_s, lo)))
    in_system = dt_s * float(np.sum((arrivals[:-1] + arrivals[1:] - exits[:-1] - exits[1:]) / 2.0))
    n_trips, n_done = float(trips.sum()), float(completed.sum())
    tt, ff = float(total_tt.sum()), float((completed * fft).sum())
    nan = float("nan")
    return TripStatistics(
        trips_veh=n_trips,
        completed_trips_veh=n_done,
        completed_share=n_done / n_trips if n_trips > 0 else nan,
        mean_trip_time_s=tt / n_done if n_done > 0 else nan,
        mean_free_flow_time_s=ff / n_done if n_done > 0 else nan,
        mean_delay_s=(tt - ff) / n_done if n_done > 0 else nan,
        total_trip_time_veh_s=tt,
        total_delay_veh_s=tt - ff,
        time_in_system_veh_s=in_system,
        initial_vehicles_veh=float(initial.sum()),
        initial_completed_veh=float(initial_done.sum()),
    )


def trip_statistics(result: Rollout, index: int = 0) -> TripStatistics:
    """Trip statistics of batch member ``index`` of a rollout (module docstring). Works with
    or without recorded cell series (the per-destination flows are always kept)."""
    return trip_statistics_from_curves(
        result.params.dt_s,
        result.vehicles_entered_per_destination[:, index],
        result.vehicles_exited_per_destination[:, index],
        initial_vehicles_per_destination(result, index),
        destination_free_flow_time_s(result.params),
    )


# ------------------------------------------------------------------------------ gridlock


@dataclass(frozen=True)
class GridlockLink:
    """One gridlocked link (stuck for at least the threshold)."""

    link_id: str
    first_detected_s: float
    """Time from the rollout's start at which its stuck time first reached the threshold [s]."""
    vehicles_at_detection_veh: float
    """Vehicles on it at the end of that step [veh] (NaN from a final state only)."""
    vehicles_at_end_veh: float
    """Vehicles on it at the end of the rollout [veh]."""
    stuck_at_end_s: float
    """Its stuck time at the end of the rollout [s] (0 if it moves again)."""


@dataclass(frozen=True)
class GridlockReport:
    """Links whose stuck time reached ``threshold_s`` (module docstring)."""

    threshold_s: float
    links: tuple[GridlockLink, ...]
    source: Literal["series", "final_state"]
    """``"series"``: from every step's link stuck times; ``"final_state"``: the end only."""
    jammed_at_end: tuple[str, ...] = ()
    """Ids of the links at or above JAM_FRACTION of jam density at the end."""
    vehicles_jammed_at_end_veh: float = 0.0
    """Vehicles on those links at the end [veh]."""

    @property
    def count(self) -> int:
        """Number of gridlocked links."""
        return len(self.links)

    @property
    def link_ids(self) -> tuple[str, ...]:
        return tuple(g.link_id for g in self.links)

    @property
    def vehicles_at_end_veh(self) -> float:
        """Vehicles on the reported links at the end [veh]."""
        return float(sum(g.vehicles_at_end_veh for g in self.links))

    @property
    def first_detected_s(self) -> float:
        """Earliest detection [s] (NaN when nothing is gridlocked)."""
        return min((g.first_detected_s for g in self.links), default=float("nan"))

    def as_dict(self) -> dict[str, object]:
        return {
            "threshold_s": self.threshold_s, "source": self.source, "count": self.count,
            "vehicles_at_end_veh": self.vehicles_at_end_veh,
            "first_detected_s": self.first_detected_s,
            "links": [g.__dict__.copy() for g in self.links],
            "jammed_links_at_end": len(self.jammed_at_end),
            "vehicles_jammed_at_end_veh": self.vehicles_jammed_at_end_veh,
        }

    def warning(self, shown: int = 5) -> str:
        """One line for stderr naming the gridlocked links, the most loaded first, with their
        vehicles at the end (empty when nothing is gridlocked)."""
        if not self.links:
            return ""
        worst = sorted(self.links, key=lambda g: (-g.vehicles_at_end_veh, g.link_id))
        names = ", ".join(f"{g.link_id} ({g.vehicles_at_end_veh:,.1f} veh)" for g in worst[:shown])
        more = f" and {len(worst) - shown} more" if len(worst) > shown else ""
        return (f"warning: gridlock: {self.count} link(s) held vehicles that could not move for "
                f"{self.threshold_s:g} s or more, first at {self.first_detected_s:,.0f} s: "
                f"{names}{more}; {self.vehicles_at_end_veh:,.1f} veh on them at the end")


def gridlock_report(
    result: Rollout, index: int = 0, threshold_s: float = GRIDLOCK_THRESHOLD_S
) -> GridlockReport:
    """The gridlocked links of batch member ``index`` (module docstring): from the per-step
    link series when the rollout recorded them, else from its final state."""
    if threshold_s <= 0:
        raise ValueError(f"threshold_s must be > 0, got {threshold_s}")
    p = result.params
    net = p.network
    dt = p.dt_s
    fs = result.final_state.take(slice(index, index + 1))
    end_veh = link_vehicles(fs, p)[0].sum(axis=0)  # (L,)
    end_stuck = np.asarray(fs.stuck_s[0], dtype=float)
    jammed = np.flatnonzero(end_veh >= JAM_FRACTION * net.link_jam_density_vpm * net.link_length_m)
    jam = (tuple(net.link_ids[i] for i in jammed), float(end_veh[jammed].sum()))
    T = result.ttt_veh_s.shape[0]
    tol = 1e-9 * dt  # stuck times are sums of dt
    found: list[GridlockLink] = []
    if result.link_stuck_s.shape[-1] == net.num_links:
        stuck = result.link_stuck_s[:, index]  # (T, L)
        veh = result.link_vehicles[:, index].sum(axis=1)  # (T, L)
        hit = stuck >= threshold_s - tol
        for link in np.flatnonzero(hit.any(axis=0)):
            k = int(np.argmax(hit[:, link]))
            found.append(GridlockLink(net.link_ids[link], (k + 1) * dt, float(veh[k, link]),
                                      float(end_veh[link]), float(end_stuck[link])))
        return GridlockReport(float(threshold_s), tuple(found), "series", *jam)
    for link in np.flatnonzero(end_stuck >= threshold_s - tol):
        found.append(GridlockLink(net.link_ids[link], T * dt - float(end_stuck[link]) + threshold_s,
                                  float("nan"), float(end_veh[link]), float(end_stuck[link])))
    return GridlockReport(float(threshold_s), tuple(found), "final_state", *jam)
