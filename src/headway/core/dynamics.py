"""Mixed-autonomy network dynamics: one pure, batched step (paper eqs. 1-7; docs/model.md).

``step(state, headway_m, params) -> (state, output)`` advances B independent states by one time
step of ``params.dt_s`` seconds; ``advance`` takes n steps with the headway held, ``rollout`` a
whole horizon. Inputs are never mutated. Everything is SI: metres, seconds, vehicles. All three
run one compiled kernel (:mod:`headway.core.kernel`), which serves single simulations, the
Gymnasium environments, the batched vector environment, the open-loop optimiser and the
experiments. It keeps the states on the innermost axis (SIMD across states; docs/benchmarks.md).

Class axis: index 0 is autonomous vehicles (AV), index 1 human-driven vehicles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from headway.core.kernel import (
    _M_DSUM,
    _M_IN,
    _M_NET,
    _M_OUT,
    _M_QUEUE,
    _M_TTT,
    _O_AV,
    _O_FLOW,
    _O_HU,
    _O_LAT,
    _O_NC,
    _O_RHO,
    _simulate_kernel,
)
from headway.core.params import Params, as_params
from headway.core.scenario import Scenario
from headway.core.state import IntervalTotals, Outputs, State, StepOutput

__all__ = [
    "HeadwayPolicy",
    "Rollout",
    "Summary",
    "advance",
    "initial_state",
    "rollout",
    "step",
]


def _kernel_constants(p: Params) -> tuple[Any, ...]:
    """The kernel's parameter arguments, built once per Params (numba dispatch checks every
    argument's type, so fewer Python look-ups per call matter at B = 1)."""
    cached = p.__dict__.get("_kernel_constants")
    if cached is None:
        net = p.network
        cached = (
            p.dt_s, p.link_model == "ctm", p.horizon_steps, p.mu_per_class, p.demand_vps,
            p.class_share_per_path, p.cell_table, net.cell_link, p.link_table,
            net.link_controllable, net.slot_cell, net.slot_path, net.slot_next_cell,
            net.slot_src, p.slot_inv_link_length_per_m, net.path_od, net.path_first_cell,
            net.path_last_slot, p.od_start_ext,
        )
        p.__dict__["_kernel_constants"] = cached  # a cache, not state: Params stays frozen
    return cached


# The kernel works on batch-last arrays (states on the last, contiguous axis: SIMD across
# states); State and StepOutput show them batch-first, as views, so that no copy is made
# when one step's output feeds the next.
_TO_KERNEL = {2: (1, 0), 3: (1, 2, 0)}
_FROM_KERNEL = {2: (1, 0), 3: (2, 0, 1)}


def _kernel_layout(a: np.ndarray) -> np.ndarray:
    """(B, ...) -> contiguous (..., B); no copy when ``a`` is a view made by this module."""
    return np.ascontiguousarray(a.transpose(_TO_KERNEL[a.ndim]))


def _batch_first(a: np.ndarray) -> np.ndarray:
    """(..., B) kernel array -> (B, ...) view."""
    return a.transpose(_FROM_KERNEL[a.ndim])


def _headway_batch(headway_m: np.ndarray, batch: int, links: int) -> np.ndarray:
    """(B, L), (L,) or scalar headways [m] -> contiguous (1, B or 1, L), held for every step
    (a batch axis of 1 serves every state)."""
    headway = np.asarray(headway_m, dtype=float)
    if headway.ndim != 2 or headway.shape[1] != links or headway.shape[0] not in (1, batch):
        # np.broadcast_to costs microseconds: only when the shape needs it.
        headway = np.broadcast_to(headway, (1, links) if headway.ndim < 2 else (batch, links))
    return np.ascontiguousarray(headway)[None]


@dataclass(slots=True, eq=False)
class _KernelRun:
    """What one kernel call produced; arrays are batch-last as the kernel wrote them."""

    state: State
    totals: np.ndarray
    """(6, B) metrics summed over the steps."""
    metrics: np.ndarray
    """(R, 6, B): every step's, or the last step's (R = 1)."""
    cell_out: np.ndarray
    path_lat: np.ndarray
    headway_applied: np.ndarray
    ls_trace: np.ndarray

    def output(self) -> StepOutput:
        """The last step as a :class:`StepOutput` of batch-first views."""
        m, c = self.metrics[-1], self.cell_out[-1]
        return StepOutput(
            ttt_veh_s=m[_M_TTT],
            density_sum_vpm=m[_M_DSUM],
            vehicles_entered=m[_M_IN],
            vehicles_exited=m[_M_OUT],
            vehicles_in_network=m[_M_NET],
            vehicles_queued=m[_M_QUEUE],
            cell_av_veh=c[_O_AV].T,
            cell_human_veh=c[_O_HU].T,
            cell_density_vpm=c[_O_RHO].T,
            cell_critical_density_vpm=c[_O_NC].T,
            cell_outflow_vps=c[_O_FLOW].T,
            cell_latency_s=c[_O_LAT].T,
            path_latency_s=self.path_lat[-1].T,
            headway_applied_m=self.headway_applied[-1].T,
        )


def _run_kernel(
    state: State, headway: np.ndarray, params: Params, n_steps: int,
    record_steps: bool = False, record_cells: bool = False,
) -> _KernelRun:
    """Run ``n_steps`` steps. ``headway`` is (1 or n_steps, B or 1, L), C-contiguous.
    ``record_steps`` keeps every step's metrics and headways (else the last step's),
    ``record_cells`` every step's cell and path outputs and log shares."""
    B = state.batch_size
    net = params.network
    S, P, K, L = net.num_slots, net.num_paths, net.num_cells, net.num_links
    R = n_steps if record_steps else 1
    Rc = n_steps if record_cells else 1
    x_new, q_new, ls_new = (np.empty((2, S, B)), np.empty((2, P, B)), np.empty((2, P, B)))
    run = _KernelRun(
        State(_batch_first(x_new), _batch_first(q_new), _batch_first(ls_new),
              state.step + n_steps, state.demand_scale),
        totals=np.empty((6, B)), metrics=np.empty((R, 6, B)),
        cell_out=np.empty((Rc, 6, K, B)), path_lat=np.empty((Rc, P, B)),
        headway_applied=np.empty((R, L, B)),
        ls_trace=np.empty((n_steps if record_cells else 0, 2, P, B)),
    )
    _simulate_kernel(  # type: ignore[call-arg]  # numba types a Dispatcher's call without arguments
        _kernel_layout(state.vehicles), _kernel_layout(state.queue),
        _kernel_layout(state.log_share), state.step, state.demand_scale, headway, n_steps,
        record_cells, *_kernel_constants(params), x_new, q_new, ls_new, run.totals,
        run.metrics, run.cell_out, run.path_lat, run.headway_applied, run.ls_trace,
    )
    return run


def step(state: State, headway_m: np.ndarray, params: Params) -> tuple[State, StepOutput]:
    """Advance every state of the batch by one time step.

    Args:
        state: batched state (B leading).
        headway_m: (B, L) or (L,) AV headway per link [m] (controllable links are clipped to
            their bounds; non-controllable links use the human headway: their AVs are not
            controlled).
        params: the scenario's parameters.

    Returns:
        The new state and the step's outputs. Sequence within the step: link aggregates and the
        fundamental diagram from the current state (eqs. 1, 3), latencies (eqs. 4-5), new
        demand joins the origin queues with the current route shares, flows are moved with the
        FIFO node model (eq. 2), then the route shares are updated (eqs. 6-7). Inputs are not
        modified; every output array is new, except ``demand_scale``, an episode constant that
        the new state shares with the old. Batched arrays are batch-first views of batch-last
        storage (not C-contiguous for B > 1).
    """
    headway = _headway_batch(headway_m, state.batch_size, params.network.num_links)
    run = _run_kernel(state, headway, params, 1)
    return run.state, run.output()



def advance(
    state: State, headway_m: np.ndarray, params: Params, n_steps: int
) -> tuple[State, IntervalTotals, StepOutput]:
    """``n_steps`` steps with the headway held (one control interval), in one kernel call:
    bit-identical to ``n_steps`` calls of :func:`step`, without their per-step Python costs.

    Returns:
        The state after the last step, the totals over the steps, and the last step's output.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    headway = _headway_batch(headway_m, state.batch_size, params.network.num_links)
    run = _run_kernel(state, headway, params, int(n_steps))
    t = run.totals
    return (
        run.state,
        IntervalTotals(t[_M_TTT], t[_M_DSUM], t[_M_IN], t[_M_OUT]),
        run.output(),
    )


# ------------------------------------------------------------------------------ rollouts


@dataclass(frozen=True)
class Summary:
    """Episode totals of one simulation (units in the names)."""

    ttt_veh_h: float
    density_sum: float
    """Paper eq. 8: sum over steps and links of link density [veh/m · steps]."""
    vehicles_initial: float
    vehicles_entered: float
    vehicles_exited: float
    vehicles_in_network: float
    vehicles_queued: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(slots=True, eq=False)
class Rollout(Outputs):
    """Per-step series of a batch of simulations: every field of :class:`Outputs` with a
    leading (T,) axis of steps, e.g. ``ttt_veh_s`` (T, B), ``cell_density_vpm`` (T, B, K);
    the per-cell and per-path series are empty (size 0 on their last axis) when the rollout
    did not record cells. Read-only by convention."""

    params: Params
    headway_m: np.ndarray
    """(T, B, L) AV headway applied [m]."""
    path_share: np.ndarray
    """(T, B, 2, P) route shares used for the demand of each step [0-1]."""
    vehicles_initial: np.ndarray
    """(B,) vehicles on links and queued at the start [veh]."""
    final_state: State

    def summary(self, index: int = 0) -> Summary:
        """Totals of batch member ``index``."""
        return Summary(
            ttt_veh_h=float(self.ttt_veh_s[:, index].sum() / 3600.0),
            density_sum=float(self.density_sum_vpm[:, index].sum()),
            vehicles_initial=float(self.vehicles_initial[index]),
            vehicles_entered=float(self.vehicles_entered[:, index].sum()),
            vehicles_exited=float(self.vehicles_exited[:, index].sum()),
            vehicles_in_network=float(self.vehicles_in_network[-1, index]),
            vehicles_queued=float(self.vehicles_queued[-1, index]),
        )


HeadwayPolicy = Callable[[State, int], np.ndarray]


def rollout(
    scenario_or_params: Scenario | Params,
    headway_schedule: np.ndarray | HeadwayPolicy,
    state: State | None = None,
    record_cells: bool = True,
) -> Rollout:
    """Simulate a whole horizon.

    Args:
        scenario_or_params: the scenario (compiled here) or compiled parameters.
        headway_schedule: AV headways [m] as an array of shape (L,), (T, L) or (T, B, L) held for
            one step each, or a callable ``(state, step) -> (B, L)`` (a feedback controller).
        state: initial batched state; default the scenario's initial state with B from the
            schedule (1 for a callable).
        record_cells: keep per-cell series (set False for fast batched evaluation).
    """
    p = as_params(scenario_or_params)
    T, L = p.horizon_steps, p.network.num_links
    if callable(headway_schedule):
        B = state.batch_size if state is not None else 1
    else:
        sched = np.asarray(headway_schedule, dtype=float)
        if sched.ndim == 1:
            sched = np.broadcast_to(sched, (T, 1, L))
        elif sched.ndim == 2:
            sched = sched[:, None, :]
        if sched.shape[0] != T or sched.shape[2] != L:
            raise ValueError(
                f"headway schedule has shape {sched.shape}; expected (T={T}, B, L={L})"
            )
        if not np.all(np.isfinite(sched)):
            raise ValueError("headway schedule contains NaN or inf")
        B = state.batch_size if state is not None else sched.shape[1]
        if sched.shape[1] not in (1, B):
            raise ValueError(f"headway schedule has batch size {sched.shape[1]}; state has {B}")

    if state is None:
        state = initial_state(p, B)
    s0 = state
    if callable(headway_schedule):
        # A feedback controller sees every state: one kernel call per step.
        runs = []
        for k in range(T):
            head = _headway_batch(headway_schedule(state, k), state.batch_size, L)
            runs.append(_run_kernel(state, head, p, 1, True, record_cells))
            state = runs[-1].state
    else:
        runs = [_run_kernel(state, np.ascontiguousarray(sched), p, T, True, record_cells)]
        state = runs[0].state

    def series(field: str) -> np.ndarray:
        parts = [getattr(r, field) for r in runs]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    metrics, applied = series("metrics"), series("headway_applied")  # (T, 6, B), (T, L, B)
    cells: dict[str, np.ndarray] = {}
    if record_cells:
        cell_out = series("cell_out")  # (T, 6, K, B)
        for name, row in _CELL_FIELDS.items():
            cells[name] = cell_out[:, row].transpose(0, 2, 1)
        cells["path_latency_s"] = series("path_lat").transpose(0, 2, 1)
        path_share = np.exp(series("ls_trace")).transpose(0, 3, 1, 2)
    else:
        empty = np.zeros((T, B, 0))
        cells = {name: empty for name in (*_CELL_FIELDS, "path_latency_s")}
        path_share = np.zeros((T, B, 2, 0))
    return Rollout(
        params=p,
        headway_m=applied.transpose(0, 2, 1),
        ttt_veh_s=metrics[:, _M_TTT],
        density_sum_vpm=metrics[:, _M_DSUM],
        vehicles_entered=metrics[:, _M_IN],
        vehicles_exited=metrics[:, _M_OUT],
        vehicles_in_network=metrics[:, _M_NET],
        vehicles_queued=metrics[:, _M_QUEUE],
        path_share=path_share,
        vehicles_initial=s0.total_vehicles(),
        final_state=state,
        **cells,
    )


_CELL_FIELDS = {
    "cell_av_veh": _O_AV, "cell_human_veh": _O_HU, "cell_density_vpm": _O_RHO,
    "cell_critical_density_vpm": _O_NC, "cell_outflow_vps": _O_FLOW, "cell_latency_s": _O_LAT,
}



def initial_state(
    params: Params, batch_size: int = 1, demand_scale: np.ndarray | float = 1.0,
    vehicles_scale: np.ndarray | float = 1.0,
) -> State:
    """The scenario's initial state, repeated ``batch_size`` times.

    Args:
        demand_scale: (B,) or scalar multiplier of the demand profile.
        vehicles_scale: (B,) or scalar multiplier of the initial vehicles.
    """
    B = batch_size
    net = params.network
    vs = np.broadcast_to(np.asarray(vehicles_scale, dtype=float), (B,))
    # Batch-last storage shown batch-first, as step() makes its states (no copy at step 1).
    return State(
        vehicles=_batch_first(params.initial_vehicles[:, :, None] * vs),
        queue=_batch_first(np.zeros((2, net.num_paths, B))),
        log_share=_batch_first(np.repeat(params.initial_log_share[:, :, None], B, axis=2)),
        step=np.zeros(B, dtype=np.int64),
        demand_scale=np.broadcast_to(np.asarray(demand_scale, dtype=float), (B,)).copy(),
    )


