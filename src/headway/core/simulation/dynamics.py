"""Mixed-autonomy network dynamics: one pure, batched step (paper eqs. 1-8).

``step(state, headway_m, params) -> (state, output)`` advances B independent states by one time
step of ``params.dt_s`` seconds; ``advance`` takes n steps with the headway held, ``rollout`` a
whole horizon. Inputs are never mutated. Everything is SI: metres, seconds, vehicles. All three
run one compiled kernel (:func:`headway.core.engine.kernel.simulate_kernel`; what one step does
is in that module's docstring), with the states on the innermost axis (SIMD across states).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from headway.core.arrays.params import Params, as_params
from headway.core.engine import kernel as kn
from headway.core.engine import layout as lay
from headway.core.engine.kernel_cache import drop_stale_kernel_cache
from headway.core.scenarios.scenario import Scenario
from headway.core.simulation.state import (
    FloatRecord,
    IntervalTotals,
    Outputs,
    State,
    StepOutput,
    deferred,
)

__all__ = ["HeadwayPolicy", "ProgressCallback", "Rollout", "Summary", "advance", "initial_state",
           "rollout", "step"]

drop_stale_kernel_cache()  # before the kernel's first call loads its cache

# The kernel works on batch-last arrays (states on the last, contiguous axis); State and
# StepOutput show them batch-first, as views, so that no copy is made between steps.
_TO_KERNEL = {2: (1, 0), 3: (1, 2, 0)}
_FROM_KERNEL = {2: (1, 0), 3: (2, 0, 1)}


def _kernel_layout(a: np.ndarray) -> np.ndarray:
    """(B, ...) -> contiguous (..., B); no copy when ``a`` is a view made by this module."""
    return np.ascontiguousarray(a.transpose(_TO_KERNEL[a.ndim]))


def _batch_first(a: np.ndarray) -> np.ndarray:
    """(..., B) kernel array -> (B, ...) view."""
    return a.transpose(_FROM_KERNEL[a.ndim])


@dataclass(slots=True, eq=False)
class _KernelState(State):
    """A State made by the kernel, which also holds the batch-last arrays behind its views,
    so that the next call need not lay them out again (see ``_kernel_inputs``)."""

    kernel_arrays: tuple[np.ndarray, ...] = field(default=(), repr=False)
    """The views as made, then the (vehicles, queue, log_share, share, stuck_s) arrays."""


def _kernel_inputs(state: State) -> tuple[np.ndarray, ...]:
    """The state's (vehicles, queue, log_share, share, stuck_s) in the kernel's layout."""
    if type(state) is _KernelState:
        k = state.kernel_arrays
        # The arrays stand only while the state still holds the views they were made with,
        # and those are still views of them (a deep copy or a pickle copies each apart).
        if (state.vehicles is k[0] and state.queue is k[1] and state.log_share is k[2]
                and state.share is k[3] and state.stuck_s is k[4] and k[0].base is k[5]
                and k[1].base is k[6] and k[2].base is k[7] and k[3].base is k[8]
                and k[4].base is k[9]):
            return k[5:]
    return (_kernel_layout(state.vehicles), _kernel_layout(state.queue),
            _kernel_layout(state.log_share), _kernel_layout(state.share),
            _kernel_layout(state.stuck_s))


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
    return State(
        vehicles=_batch_first(params.initial_vehicles[:, :, None] * vs),
        queue=_batch_first(np.zeros((2, net.num_entries, B))),
        log_share=_batch_first(np.repeat(params.initial_log_share[:, :, None], B, axis=2)),
        share=_batch_first(np.repeat(np.exp(params.initial_log_share)[:, :, None], B, axis=2)),
        stuck_s=_batch_first(np.zeros((net.num_links, B))),
        step=np.zeros(B, dtype=np.int64),
        demand_scale=np.broadcast_to(np.asarray(demand_scale, dtype=float), (B,)).copy(),
    )


@dataclass(slots=True, eq=False)
class _KernelConstants:
    """The kernel's arguments that depend on the Params only, built once per Params."""

    fpar: np.ndarray
    ipar: np.ndarray
    demand: np.ndarray
    lanes: int
    """The widest lane block (:func:`headway.core.engine.layout.block_lanes`)."""
    sizes: tuple[int, ...]
    """(M, E, P, TE, K, L, olegs, T, W, R, max_in, max_out, max_t) for layout.work_size."""
    all_classes: bool
    per_thread: threading.local
    """``per_thread.workspace``: the kernel's flat workspace for one state (B = 1), which a
    call overwrites; reused by the calls of one thread, one per thread (made on its first
    call), so that calls from several threads never share one."""

    def workspace(self) -> np.ndarray:
        """This thread's workspace for one state (zeros when first made)."""
        ws: np.ndarray | None = getattr(self.per_thread, "workspace", None)
        if ws is None:
            ws = self.per_thread.workspace = np.zeros(lay.work_size(1, *self.sizes))
        return ws

    def __getstate__(self) -> dict[str, object]:
        """A copy or pickle (of the Params that keep these) holds no workspace."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "per_thread"}

    def __setstate__(self, state: dict[str, object]) -> None:
        for name, value in state.items():
            object.__setattr__(self, name, value)
        self.per_thread = threading.local()


#: The outputs that a call does not return: empty, so that the kernel neither sums nor
#: stores the totals (their batch axis is 0), and records no per-path series without
#: record_paths.
_NO_TOTALS, _NO_DEST_TOTALS, _NO_TRACE = np.empty((6, 0)), np.empty((2, 0, 0)), np.empty((0,) * 4)
#: The kernel allocates its work arrays for lane blocks (B > 1).
_NO_WORKSPACE = np.empty(0)
#: ``lanes_tag`` of the kernel (its length selects the compiled variant, see simulate_kernel).
_ONE_STATE, _LANE_BLOCKS = (0,), (0, 0)


def _kernel_constants(p: Params) -> _KernelConstants:
    """The kernel's parameter arguments, built once per Params, and the lane-block width."""
    cached: _KernelConstants | None = p.__dict__.get("_kernel_constants")
    if cached is None:
        net = p.network
        sizes = (net.num_slots, net.num_entries, net.num_paths, net.num_turn_entries,
                 net.num_cells, net.num_links, int(net.oleg_link.shape[0]), net.num_turns,
                 net.num_ods, net.num_destinations, *(int(x) for x in p.sizes[1:]))
        header = np.zeros(lay.P_HEADER, dtype=np.int64)
        header[[lay.P_CTM, lay.P_HORIZON, lay.P_UPDATE, lay.P_SAME_WEIGHTS]] = (
            p.link_model == "ctm", p.horizon_steps, p.update_interval_steps,
            p.same_split_weights)
        header[lay.P_HAS_CLASS:lay.P_HAS_CLASS + 2] = p.has_class
        header[[lay.P_K, lay.P_L, lay.P_W]] = net.num_cells, net.num_links, net.num_ods
        header[lay.P_R:lay.P_MAX_T + 1] = p.sizes
        cached = _KernelConstants(
            fpar=np.concatenate([[p.dt_s], p.mu_per_class, p.od_table.ravel(),
                                 p.cell_table.ravel(), p.link_table.ravel()]).astype(float),
            ipar=np.concatenate([header, p.index_offsets, p.index_flat]).astype(np.int64),
            demand=np.ascontiguousarray(p.demand_vps, dtype=float),
            lanes=lay.block_lanes(*sizes), sizes=sizes, all_classes=bool(p.has_class.all()),
            per_thread=threading.local(),
        )
        p.__dict__["_kernel_constants"] = cached  # a cache, not state: Params stays frozen
    return cached


def _headway_batch(headway_m: np.ndarray, batch: int, links: int) -> np.ndarray:
    """(B, L), (L,) or scalar headways [m] -> contiguous (1, B or 1, L), held for every step
    (a batch axis of 1 serves every state)."""
    headway = np.asarray(headway_m, dtype=float)
    if headway.ndim != 2 or headway.shape[1] != links or headway.shape[0] not in (1, batch):
        headway = np.broadcast_to(headway, (1, links) if headway.ndim < 2 else (batch, links))
    return _read_only(np.ascontiguousarray(headway)[None])


def _read_only(headway: np.ndarray) -> np.ndarray:
    """``headway``, the kernel's headway argument, made read-only: an array this module made
    (a view or a copy), never the caller's own. Numba compiles a kernel variant per argument
    type, and read-only is part of the type: a held schedule (a broadcast, read-only) and a
    user's array would otherwise each cost a compilation of about a minute on a cold cache
    (CHANGELOG.md, "One compiled kernel per batch kind")."""
    headway.flags.writeable = False
    return headway


#: What a chunk's state is replaced by once taken (see ``_take_state``).
_NO_STATE = State(np.empty((0, 2, 0)), np.empty((0, 2, 0)), np.empty((0, 2, 0)),
                  np.empty((0, 2, 0)), np.empty((0, 0)), np.empty(0, dtype=np.int64), np.empty(0))
#: What a joined chunk's array is replaced by (see ``rollout``).
_DROPPED = np.empty(0)


def _take_state(run: _KernelRun) -> State:
    """The run's final state, no longer held by the run: a rollout keeps its chunks' series
    until it joins them, not every chunk's state (one per step under feedback control, 1.5 MB
    each on Chicago-Sketch)."""
    state, run.state = run.state, _NO_STATE
    return state


@dataclass(slots=True, eq=False)
class _KernelRun:
    """What one kernel call produced; arrays are batch-last as the kernel wrote them."""

    state: State
    totals: np.ndarray
    dest_totals: np.ndarray
    metrics: np.ndarray
    dest_metrics: np.ndarray
    headway_applied: np.ndarray
    cell_out: np.ndarray
    link_out: np.ndarray
    path_lat: np.ndarray
    ls_trace: np.ndarray

    def output(self) -> StepOutput:
        """The last step as a :class:`StepOutput` of batch-first views, made when read."""
        return _step_output((self.metrics, self.dest_metrics, self.cell_out, self.link_out,
                             self.path_lat, self.headway_applied))


def _vehicle_rows(link_out: np.ndarray, cell_out: np.ndarray) -> np.ndarray:
    """(R, 2, L, B) vehicles per class and link of recorded steps: the link rows of
    ``link_out`` (R, 3, L, B), or with one cell per link ((R, 1, L, B): stuck time only) the
    cells' AV and human rows, which are the links'."""
    return link_out[:, :2] if link_out.shape[1] == 3 else cell_out[:, lay.O_AV:lay.O_HU + 1]


_CELL_FIELDS = {
    "cell_av_veh": lay.O_AV, "cell_human_veh": lay.O_HU, "cell_density_vpm": lay.O_RHO,
    "cell_critical_density_vpm": lay.O_NC, "cell_outflow_vps": lay.O_FLOW,
    "cell_latency_s": lay.O_LAT,
}


def _row(part: int, row: int, last: bool = True) -> Callable[[tuple[np.ndarray, ...]], np.ndarray]:
    """Row ``row`` of source array ``part`` (of the last recorded step if ``last``), batch-first
    (a (B,) row, or the transposed (n, B) one)."""
    if last:
        return lambda src: src[part][-1, row].T
    return lambda src: src[part][row].T


# StepOutput from (metrics, dest_metrics, cell_out, link_out, path_lat, headway_applied) and
# IntervalTotals from (totals, dest_totals), as the kernel wrote them.
_METRIC_ROWS = {"ttt_veh_s": lay.M_TTT, "density_sum_vpm": lay.M_DSUM,
                "vehicles_entered": lay.M_IN, "vehicles_exited": lay.M_OUT}
_step_output = deferred(StepOutput, {
    **{name: _row(0, r) for name, r in _METRIC_ROWS.items()},
    "vehicles_in_network": _row(0, lay.M_NET), "vehicles_queued": _row(0, lay.M_QUEUE),
    "vehicles_entered_per_destination": _row(1, 0), "vehicles_exited_per_destination": _row(1, 1),
    **{name: _row(2, r) for name, r in _CELL_FIELDS.items()},
    "link_vehicles": lambda src: _vehicle_rows(src[3], src[2])[-1].transpose(2, 0, 1),
    "link_stuck_s": _row(3, -1),
    "path_latency_s": lambda src: src[4][-1].T,
    "headway_applied_m": lambda src: src[5][-1].T,
})
_interval_totals = deferred(IntervalTotals, {
    **{name: _row(0, r, last=False) for name, r in _METRIC_ROWS.items()},
    "vehicles_entered_per_destination": _row(1, 0, last=False),
    "vehicles_exited_per_destination": _row(1, 1, last=False),
})


def _run_kernel(
    state: State, headway: np.ndarray, params: Params, n_steps: int,
    record_steps: bool = False, record_cells: bool = False, totals: bool = False,
    record_paths: bool = False, lanes_per_block: int | None = None,
) -> _KernelRun:
    """Run ``n_steps`` steps. ``headway`` is (1 or n_steps, B or 1, L), C-contiguous.
    ``record_steps`` keeps every step's metrics and headways (else the last step's),
    ``record_cells`` every step's cell and link outputs, ``record_paths`` every step's path
    latencies and log shares; ``totals`` the sums over the steps (else the kernel does not
    compute them); ``lanes_per_block`` the widest lane block (default the Params' own)."""
    B = state.vehicles.shape[0]
    k = _kernel_constants(params)
    if not k.all_classes:
        absent = ~params.has_class
        if state.vehicles[:, absent].any() or state.queue[:, absent].any():
            raise ValueError("the state holds vehicles of a class that the scenario does not "
                             "have (no demand and no initial vehicles of it)")
    # From the sizes read once per Params (the Network's sizes are properties).
    M, E, P, _, K, L, _, _, _, R = k.sizes[:10]
    Rm = n_steps if record_steps else 1
    Rc = n_steps if record_cells else 1
    x_new, q_new, ls_new = np.empty((2, M, B)), np.empty((2, E, B)), np.empty((2, P, B))
    sh_new, stuck_new = np.empty((2, P, B)), np.empty((L, B))
    # _batch_first, written out: its call and lookup cost more than the transposes at B = 1.
    views = (x_new.transpose(2, 0, 1), q_new.transpose(2, 0, 1), ls_new.transpose(2, 0, 1),
             sh_new.transpose(2, 0, 1), stuck_new.T)
    run = _KernelRun(
        _KernelState(*views, state.step + n_steps, state.demand_scale,
                     (*views, x_new, q_new, ls_new, sh_new, stuck_new)),
        totals=np.empty((6, B)) if totals else _NO_TOTALS,
        dest_totals=np.empty((2, R, B)) if totals else _NO_DEST_TOTALS,
        metrics=np.empty((Rm, 6, B)), dest_metrics=np.empty((Rm, 2, R, B)),
        headway_applied=np.empty((Rm, L, B)),
        # With one cell per link, a link's vehicles are its cell's: only stuck_s is recorded.
        cell_out=np.empty((Rc, 6, K, B)), link_out=np.empty((Rc, 3 if K > L else 1, L, B)),
        path_lat=np.empty((n_steps if record_paths else 1, P, B)),
        ls_trace=np.empty((n_steps, 2, P, B)) if record_paths else _NO_TRACE,
    )
    one = B == 1
    kn.simulate_kernel(  # type: ignore[call-arg]  # numba types a Dispatcher's call without arguments
        *_kernel_inputs(state), state.step,
        state.demand_scale, headway, n_steps, record_cells, _ONE_STATE if one else _LANE_BLOCKS,
        lanes_per_block or k.lanes, k.fpar, k.ipar, k.demand,
        k.workspace() if one else _NO_WORKSPACE,
        x_new, q_new, ls_new, sh_new, stuck_new, run.totals, run.dest_totals, run.metrics,
        run.dest_metrics, run.headway_applied, run.cell_out, run.link_out, run.path_lat,
        run.ls_trace,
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
        The new state and the step's outputs (sequence within the step: see
        :mod:`headway.core.engine.kernel`). Inputs are not modified; every output array is new,
        except ``demand_scale``, an episode constant that the new state shares with the old.
        Batched arrays are batch-first views of batch-last storage.
    """
    headway = _headway_batch(headway_m, state.batch_size, params.network.num_links)
    run = _run_kernel(state, headway, params, 1)
    return run.state, run.output()


def advance(
    state: State, headway_m: np.ndarray, params: Params, n_steps: int, *,
    lanes_per_block: int | None = None,
) -> tuple[State, IntervalTotals, StepOutput]:
    """``n_steps`` steps with the headway held (one control interval), in one kernel call:
    bit-identical to ``n_steps`` calls of :func:`step`, without their per-step Python costs.
    ``lanes_per_block``: the widest lane block [states] the kernel runs at once (default: its
    choice for the network; results do not depend on it, bit for bit).

    Returns:
        The state after the last step, the totals over the steps, and the last step's output.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    headway = _headway_batch(headway_m, state.batch_size, params.network.num_links)
    run = _run_kernel(state, headway, params, int(n_steps), totals=True,
                      lanes_per_block=_lanes_per_block(lanes_per_block))
    return run.state, _interval_totals((run.totals, run.dest_totals)), run.output()


# ------------------------------------------------------------------------------ rollouts


@dataclass(frozen=True)
class Summary(FloatRecord):
    """Episode totals of one simulation."""

    ttt_veh_h: float
    """Total travel time, paper eq. 8's objective: vehicle-hours on links and in origin
    queues over the horizon [veh·h]."""
    density_sum: float
    """Paper eq. 8: sum over steps and links of link density [veh/m · steps]."""
    vehicles_initial: float
    """On links or queued at the start [veh]."""
    vehicles_entered: float
    """Released by the demand over the horizon [veh]."""
    vehicles_exited: float
    """Arrived at their destination [veh]."""
    vehicles_in_network: float
    """On links at the end [veh]."""
    vehicles_queued: float
    """In origin queues at the end [veh]."""


@dataclass(slots=True, eq=False)
class Rollout(Outputs):
    """Per-step series of a batch of simulations: every field of :class:`Outputs` with a
    leading (T,) axis of steps, e.g. ``ttt_veh_s`` (T, B), ``cell_density_vpm`` (T, B, K),
    ``link_vehicles`` (T, B, 2, L); the per-cell and per-link series are empty (size 0 on their
    last axis) when the rollout did not record cells, the per-path ones (``path_share``,
    ``path_latency_s``) when it did not record paths. Read-only by convention."""

    params: Params
    headway_m: np.ndarray
    """(T, B, L) AV headway applied [m]."""
    path_share: np.ndarray
    """(T, B, 2, P) route shares used for the demand of each step [0-1]."""
    vehicles_initial: np.ndarray
    """(B,) vehicles on links and queued at the start [veh]."""
    initial_state: State
    """The state the rollout started from."""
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

ProgressCallback = Callable[[int, int], None]
"""``progress(steps_done, steps_total)``, called by :func:`rollout` after each chunk of steps."""

#: Progress reports per rollout by default (the chunks of kernel calls of an array schedule).
PROGRESS_CHUNKS = 100


def _schedule(headway_schedule: np.ndarray, T: int, L: int) -> np.ndarray:
    sched = np.asarray(headway_schedule, dtype=float)
    if sched.ndim == 0:  # one headway for every link and step
        sched = np.broadcast_to(sched, (T, 1, L))
    elif sched.ndim == 1:
        sched = np.broadcast_to(sched, (T, 1, L))
    elif sched.ndim == 2:
        sched = sched[:, None, :]
    if sched.shape[0] != T or sched.shape[2] != L:
        raise ValueError(f"headway schedule has shape {sched.shape}; expected (T={T}, B, L={L})")
    if not np.all(np.isfinite(sched)):
        raise ValueError("headway schedule contains NaN or inf")
    return sched


def rollout(
    scenario_or_params: Scenario | Params,
    headway_schedule: np.ndarray | HeadwayPolicy,
    state: State | None = None,
    record_cells: bool = True,
    progress: ProgressCallback | None = None,
    progress_every_steps: int | None = None,
    record_paths: bool | None = None,
    *,
    lanes_per_block: int | None = None,
) -> Rollout:
    """Simulate a whole horizon.

    Args:
        scenario_or_params: the scenario (compiled here) or compiled parameters.
        headway_schedule: AV headways [m]: a number for every link and step, an array of shape
            (L,), (T, L) or (T, B, L) held for one step each,
            or a callable ``(state, step) -> (B, L)`` (a feedback controller).
        state: initial batched state; default the scenario's initial state with B from the
            schedule (1 for a callable).
        record_cells: keep per-cell, per-link and per-path series (set False for fast batched
            evaluation; per-step metrics and per-destination flows are always kept).
        record_paths: keep the per-path series (``path_share``, ``path_latency_s``); default
            ``record_cells``. False with ``record_cells``: the cell and link series only, which
            on a large network is most of the memory saved (Chicago-Sketch: 33,624 paths, 1.5
            GiB of path series over 2,000 steps, against 0.3 GiB of cell and link series).
        progress: if given, called as ``progress(steps_done, T)`` after every
            ``progress_every_steps`` steps (default T / 100, rounded up) and after the last.
            An array schedule then runs as consecutive kernel calls of that many steps, as
            :func:`advance` does, which is bit-identical to the one call made without
            ``progress``.
        lanes_per_block: the widest lane block [states] the kernel runs at once (default: its
            choice for the network; results do not depend on it, bit for bit).
    """
    p = as_params(scenario_or_params)
    T, L = p.horizon_steps, p.network.num_links
    paths = record_cells if record_paths is None else bool(record_paths)
    if callable(headway_schedule):
        B = state.batch_size if state is not None else 1
    else:
        sched = _schedule(headway_schedule, T, L)
        B = state.batch_size if state is not None else sched.shape[1]
        if sched.shape[1] not in (1, B):
            raise ValueError(f"headway schedule has batch size {sched.shape[1]}; state has {B}")
    if state is None:
        state = initial_state(p, B)
    chunk = T if progress is None else _progress_chunk(T, progress_every_steps)
    record = {"record_steps": True, "record_cells": record_cells, "record_paths": paths,
              "lanes_per_block": _lanes_per_block(lanes_per_block)}
    if callable(headway_schedule):
        runs, final = _run_policy(state, headway_schedule, p, chunk, progress, record)
    else:
        runs, final = _run_schedule(state, sched, p, chunk, progress, record)
    return _joined_rollout(p, runs, state, final, record_cells, paths)


def _lanes_per_block(lanes: int | None) -> int | None:
    """``lanes`` checked: None or a positive integer."""
    if lanes is not None and (isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1):
        raise ValueError(f"lanes_per_block must be a positive integer, got {lanes!r}")
    return lanes


def _run_policy(
    state: State, policy: HeadwayPolicy, p: Params, chunk: int,
    progress: ProgressCallback | None, record: dict[str, Any],
) -> tuple[list[_KernelRun], State]:
    """A feedback controller's rollout: it sees every state, so one kernel call per step."""
    T, L = p.horizon_steps, p.network.num_links
    runs = []
    for k in range(T):
        head = _headway_batch(policy(state, k), state.batch_size, L)
        runs.append(_run_kernel(state, head, p, 1, **record))
        state = _take_state(runs[-1])
        if progress is not None and ((k + 1) % chunk == 0 or k + 1 == T):
            progress(k + 1, T)
    return runs, state


def _run_schedule(
    state: State, sched: np.ndarray, p: Params, chunk: int,
    progress: ProgressCallback | None, record: dict[str, Any],
) -> tuple[list[_KernelRun], State]:
    """A (T, B or 1, L) schedule's rollout, in kernel calls of ``chunk`` steps."""
    T = p.horizon_steps
    # A schedule constant in time (a number or one headway per link) goes to the kernel as
    # one row that it holds for every step, not as a (T, B, L) copy clipped again each step.
    held = np.ascontiguousarray(sched[:1]) if sched.strides[0] == 0 else None
    runs = []
    for lo in range(0, T, chunk):
        n = min(chunk, T - lo)
        # A slice is a new view: the caller's array keeps its flags.
        part = _read_only(held if held is not None else np.ascontiguousarray(sched[lo:lo + n]))
        runs.append(_run_kernel(state, part, p, n, **record))
        state = _take_state(runs[-1])
        if progress is not None:
            progress(lo + n, T)
    return runs, state


def _joined_rollout(
    p: Params, runs: list[_KernelRun], s0: State, final: State, record_cells: bool,
    paths: bool,
) -> Rollout:
    """The :class:`Rollout` of the kernel calls ``runs`` from ``s0`` to ``final``, their series
    joined along time."""
    T = p.horizon_steps
    B = s0.batch_size

    def series(field: str) -> np.ndarray:
        # Each chunk's array is dropped once joined, so a recorded run of a big network (path
        # shares of Chicago-Sketch: 1 GiB) is held about once, not twice.
        parts = [getattr(r, field) for r in runs]
        for r in runs:
            setattr(r, field, _DROPPED)
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    metrics, applied = series("metrics"), series("headway_applied")  # (T, 6, B), (T, L, B)
    dest = series("dest_metrics")  # (T, 2, R, B)
    cells: dict[str, np.ndarray] = {}
    if record_cells:
        cell_out = series("cell_out")  # (T, 6, K, B)
        for name, row in _CELL_FIELDS.items():
            cells[name] = cell_out[:, row].transpose(0, 2, 1)
        link_out = series("link_out")  # (T, 3, L, B), or (T, 1, L, B) (see _run_kernel)
        cells["link_vehicles"] = _vehicle_rows(link_out, cell_out).transpose(0, 3, 1, 2)
        cells["link_stuck_s"] = link_out[:, -1].transpose(0, 2, 1)
    else:
        empty = np.zeros((T, B, 0))
        cells = {name: empty for name in (*_CELL_FIELDS, "link_stuck_s")}
        cells["link_vehicles"] = np.zeros((T, B, 2, 0))
    if paths:
        cells["path_latency_s"] = series("path_lat").transpose(0, 2, 1)
        log_share = series("ls_trace")
        path_share = np.exp(log_share, out=log_share).transpose(0, 3, 1, 2)
    else:
        cells["path_latency_s"] = np.zeros((T, B, 0))
        path_share = np.zeros((T, B, 2, 0))
    return Rollout(
        params=p,
        headway_m=applied.transpose(0, 2, 1),
        ttt_veh_s=metrics[:, lay.M_TTT],
        density_sum_vpm=metrics[:, lay.M_DSUM],
        vehicles_entered=metrics[:, lay.M_IN],
        vehicles_exited=metrics[:, lay.M_OUT],
        vehicles_in_network=metrics[:, lay.M_NET],
        vehicles_queued=metrics[:, lay.M_QUEUE],
        vehicles_entered_per_destination=dest[:, 0].transpose(0, 2, 1),
        vehicles_exited_per_destination=dest[:, 1].transpose(0, 2, 1),
        path_share=path_share,
        vehicles_initial=s0.total_vehicles(),
        initial_state=s0,
        final_state=final,
        **cells,
    )


def _progress_chunk(T: int, every_steps: int | None) -> int:
    """Steps between two progress reports."""
    if every_steps is None:
        return max(1, -(-T // PROGRESS_CHUNKS))
    if isinstance(every_steps, bool) or not isinstance(every_steps, int) or every_steps < 1:
        raise ValueError(f"progress_every_steps must be a positive integer, got {every_steps!r}")
    return every_steps

