"""Mixed-autonomy network dynamics: one pure, batched step (paper eqs. 1-7, DESIGN §1).

``step(state, headway_m, params) -> (state, output)`` advances B independent states by one time
step of ``params.dt_s`` seconds. Inputs are never mutated. Everything is SI: metres, seconds,
vehicles. The same function serves single simulations, the Gymnasium environments, the batched
vector environment, the open-loop optimiser and the experiments.

Class axis: index 0 is autonomous vehicles (AV), index 1 human-driven vehicles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numba import njit

from headway import ops
from headway.network import Network, readonly_array
from headway.scenario import CRITICAL_DENSITY_MARGIN, Scenario

AV, HUMAN = 0, 1
_TINY = 1e-12
_LOG_SHARE_ZERO = -300.0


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
        return self.dt_s * self.horizon_steps


@dataclass(frozen=True, eq=False)
class State:
    """Batched simulation state (leading axis B). Immutable by convention: never written to.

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

    def total_vehicles(self) -> np.ndarray:
        """(B,) vehicles on links plus queued [veh]."""
        return self.vehicles.sum(axis=(1, 2)) + self.queue.sum(axis=(1, 2))

    def take(self, index: np.ndarray | slice) -> State:
        """The sub-batch ``index`` of this state."""
        return State(*(getattr(self, f)[index] for f in _STATE_FIELDS))


_STATE_FIELDS = ("vehicles", "queue", "log_share", "step", "demand_scale")


@dataclass(frozen=True, eq=False)
class StepOutput:
    """What one step produced. Per-state metrics have shape (B,), per-cell (B, K).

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
    vehicles_queued: np.ndarray
    cell_av_veh: np.ndarray
    cell_human_veh: np.ndarray
    cell_density_vpm: np.ndarray
    cell_critical_density_vpm: np.ndarray
    cell_outflow_vps: np.ndarray
    """(B, K) flow leaving the cell during the step [veh/s]."""
    cell_latency_s: np.ndarray
    """(B, K) cell latency, paper eq. 4 [s]."""
    path_latency_s: np.ndarray
    """(B, P) path latency, paper eq. 5 [s]."""
    headway_applied_m: np.ndarray
    """(B, L) AV headway actually applied after clipping [m]."""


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
    slots_per_cell = net.slot_to_cell.sum(axis=0)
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
        vehicles=params.initial_vehicles[None] * vs[:, None, None],
        queue=np.zeros((B, 2, net.num_paths)),
        log_share=np.repeat(params.initial_log_share[None], B, axis=0),
        step=np.zeros(B, dtype=np.int64),
        demand_scale=np.broadcast_to(np.asarray(demand_scale, dtype=float), (B,)).copy(),
    )


@njit(cache=True, error_model="numpy")
def critical_density_vpm(
    lanes: float, av_fraction: float, av_headway_m: float, human_headway_m: float
) -> float:
    """Paper eq. 1: n_c = b / (alpha beta^a + (1 - alpha) beta^h) [veh/m] (unclamped)."""
    return lanes / (human_headway_m + av_fraction * (av_headway_m - human_headway_m))


@njit(cache=True, error_model="numpy")
def fundamental_flow_vps(
    density_vpm: float, critical_vpm: float, jam_vpm: float, free_flow_speed_mps: float
) -> float:
    """Paper eq. 3, the triangular fundamental diagram f(n) [veh/s]: v n up to n_c,
    C (n_jam - n) / (n_jam - n_c) from n_c to jam (C = v n_c), 0 beyond jam."""
    if density_vpm <= critical_vpm:
        return free_flow_speed_mps * density_vpm
    if density_vpm >= jam_vpm:
        return 0.0
    return free_flow_speed_mps * critical_vpm * (jam_vpm - density_vpm) / (jam_vpm - critical_vpm)


@njit(cache=True, error_model="numpy")
def link_latency_s(
    length_m: float, density_vpm: float, critical_vpm: float, jam_vpm: float,
    free_flow_speed_mps: float, max_latency_s: float,
) -> float:
    """Paper eq. 4: d / v in free flow, else d n / f(n) (equal to the paper's closed form
    d (n_jam / f + (n_c - n_jam) / (v n_c)) on the congested branch), capped at
    ``max_latency_s`` because it diverges as f -> 0 at jam density [s]."""
    if density_vpm <= critical_vpm:
        return length_m / free_flow_speed_mps
    flow = fundamental_flow_vps(density_vpm, critical_vpm, jam_vpm, free_flow_speed_mps)
    if flow * max_latency_s <= length_m * density_vpm:
        return max_latency_s
    return length_m * density_vpm / flow


# Rows of the packed per-cell parameter table (one numba argument instead of many).
_C_LEN, _C_V, _C_JAM, _C_LANES, _C_HH, _C_NCMAX, _C_MAXLAT, _C_ALPHA0 = range(8)
# Rows of the per-step per-cell output table.
_O_AV, _O_HU, _O_RHO, _O_NC, _O_FLOW, _O_LAT = range(6)
# Columns of the per-step metrics table.
_M_TTT, _M_DSUM, _M_IN, _M_OUT, _M_NET, _M_QUEUE = range(6)


@njit(cache=True, error_model="numpy")
def _step_kernel(
    x, q, ls, tstep, dscale, headway, dt, is_ctm, horizon, mu, demand, class_share,
    cell_f, cell_link, link_f, link_ctrl, slot_cell, slot_path, slot_next_cell, slot_src,
    slot_inv_link_len, path_od, path_first_cell, path_last_slot, od_start,
    x_new, q_new, ls_new, metrics, cell_out, path_lat, headway_applied,
):
    S = x.shape[2]
    P = q.shape[2]
    K = cell_f.shape[1]
    L = link_f.shape[1]
    av = np.empty(K)
    hu = np.empty(K)
    send = np.empty(K)
    receive = np.empty(K)
    latency = np.empty(K)
    leave = np.empty(K)
    wanted = np.empty(K)
    accept = np.empty(K + 1)
    fifo = np.empty(K)
    request = np.empty((2, S))
    request_total = np.empty(S)
    queue_total = np.empty(P)
    outflow = np.empty((2, S))
    qout = np.empty((2, P))
    log_tmp = np.empty(P)
    lat_p = np.empty(P)
    share = np.empty(P)
    same_mu = mu[0] == mu[1]
    for b in range(x.shape[0]):
        # AV headway applied: controllable links clipped, others at the human headway.
        for li in range(L):
            h = headway[b, li]
            if link_ctrl[li]:
                h = min(max(h, link_f[0, li]), link_f[1, li])
            else:
                h = link_f[2, li]
            headway_applied[b, li] = h
        # 1. Cell aggregates.
        av[:] = 0.0
        hu[:] = 0.0
        ops.scatter_add(x[b, 0], slot_cell, av)
        ops.scatter_add(x[b, 1], slot_cell, hu)
        for k in range(K):
            length = cell_f[_C_LEN, k]
            v = cell_f[_C_V, k]
            jam = cell_f[_C_JAM, k]
            n = av[k] + hu[k]
            rho = n / length
            alpha = av[k] / n if n > _TINY else cell_f[_C_ALPHA0, k]
            # 2. Critical density (eq. 1), clamped below jam; capacity; diagram (eq. 3).
            nc = min(
                critical_density_vpm(cell_f[_C_LANES, k], alpha,
                                     headway_applied[b, cell_link[k]], cell_f[_C_HH, k]),
                cell_f[_C_NCMAX, k],
            )
            cap = v * nc
            room = max(jam - rho, 0.0) * length
            fd = fundamental_flow_vps(rho, nc, jam, v)
            # 3. Sending and receiving [veh per step].
            if is_ctm:
                send[k] = min(min(v * rho, cap) * dt, n)
                wave = cap / (jam - nc)
                receive[k] = min(min(cap, wave * max(jam - rho, 0.0)) * dt, room)
            else:
                send[k] = min(fd * dt, n)
                receive[k] = room
            # 4. Latency (eq. 4).
            latency[k] = link_latency_s(length, rho, nc, jam, v, cell_f[_C_MAXLAT, k])
            leave[k] = send[k] / n if n > _TINY else 0.0
            cell_out[b, _O_AV, k] = av[k]
            cell_out[b, _O_HU, k] = hu[k]
            cell_out[b, _O_RHO, k] = rho
            cell_out[b, _O_NC, k] = nc
            cell_out[b, _O_LAT, k] = latency[k]
        # Path latency (eq. 5): sum of the latencies of the cells a path crosses.
        lat_p[:] = 0.0
        for s in range(S):
            lat_p[slot_path[s]] += latency[slot_cell[s]]
        # 5. New demand joins the origin queues with the current route shares.
        t = min(tstep[b], horizon)
        # Both classes share their route weights when their rationality and history agree
        # (the common case): then one set of exponentials serves both.
        same_classes = same_mu
        if same_classes:
            for p in range(P):
                if ls[b, 0, p] != ls[b, 1, p]:
                    same_classes = False
                    break
        entered = 0.0
        for p in range(P):
            base = demand[t, path_od[p]] * dscale[b] * dt
            qt = 0.0
            for c in range(2):
                arrive = 0.0
                # A share below e^-300 carries no vehicles; skipping it keeps denormal
                # numbers (100x slower arithmetic) out of the state.
                if base > 0.0 and ls[b, c, p] > _LOG_SHARE_ZERO:
                    if c == 0 or not same_classes:
                        share[p] = np.exp(ls[b, c, p])
                    arrive = base * class_share[c, p] * share[p]
                entered += arrive
                q_new[b, c, p] = q[b, c, p] + arrive
                qt += q_new[b, c, p]
            queue_total[p] = qt
            path_lat[b, p] = lat_p[p]
        # 6. Node model: proportional merge, FIFO diverge, origin point queues.
        for s in range(S):
            f = leave[slot_cell[s]]
            request[0, s] = x[b, 0, s] * f
            request[1, s] = x[b, 1, s] * f
            request_total[s] = request[0, s] + request[1, s]
        wanted[:] = 0.0
        ops.scatter_add(request_total, slot_next_cell, wanted)
        ops.scatter_add(queue_total, path_first_cell, wanted)
        for k in range(K):
            accept[k] = min(1.0, receive[k] / max(wanted[k], _TINY))
        accept[K] = 1.0
        fifo[:] = 1.0
        for s in range(S):
            if request_total[s] > 0.0:
                a = accept[slot_next_cell[s]]
                if a < fifo[slot_cell[s]]:
                    fifo[slot_cell[s]] = a
        for k in range(K):
            cell_out[b, _O_FLOW, k] = send[k] * fifo[k] / dt
        for s in range(S):
            f = fifo[slot_cell[s]]
            outflow[0, s] = request[0, s] * f
            outflow[1, s] = request[1, s] * f
        queued = 0.0
        for p in range(P):
            a = accept[path_first_cell[p]]
            for c in range(2):
                qout[c, p] = q_new[b, c, p] * a
                q_new[b, c, p] -= qout[c, p]
                queued += q_new[b, c, p]
        in_network = 0.0
        density_sum = 0.0
        for s in range(S):
            src = slot_src[s]
            slot_total = 0.0
            for c in range(2):
                inflow = outflow[c, src] if src < S else qout[c, src - S]
                val = x[b, c, s] - outflow[c, s] + inflow
                x_new[b, c, s] = val
                slot_total += val
            in_network += slot_total
            density_sum += slot_total * slot_inv_link_len[s]
        exited = 0.0
        for p in range(P):
            exited += outflow[0, path_last_slot[p]] + outflow[1, path_last_slot[p]]
        # 7. Route choice (eqs. 6-7) in log space, normalised per OD and class.
        for c in range(2):
            if c == 1 and same_classes:
                ls_new[b, 1, :] = ls_new[b, 0, :]
                break
            for p in range(P):
                log_tmp[p] = ls[b, c, p] - mu[c] * lat_p[p]
            ops.segment_log_normalise(log_tmp, od_start, ls_new[b, c])
        metrics[b, _M_TTT] = (in_network + queued) * dt
        metrics[b, _M_DSUM] = density_sum
        metrics[b, _M_IN] = entered
        metrics[b, _M_OUT] = exited
        metrics[b, _M_NET] = in_network
        metrics[b, _M_QUEUE] = queued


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


def _headway_batch(headway_m: np.ndarray, batch: int, links: int) -> np.ndarray:
    headway = np.asarray(headway_m, dtype=float)
    if headway.shape != (batch, links):
        headway = np.ascontiguousarray(np.broadcast_to(headway, (batch, links)))
    return headway


def _output(metrics: np.ndarray, cell_out: np.ndarray, path_lat: np.ndarray,
            applied: np.ndarray) -> StepOutput:
    return StepOutput(
        ttt_veh_s=metrics[:, _M_TTT],
        density_sum_vpm=metrics[:, _M_DSUM],
        vehicles_entered=metrics[:, _M_IN],
        vehicles_exited=metrics[:, _M_OUT],
        vehicles_in_network=metrics[:, _M_NET],
        vehicles_queued=metrics[:, _M_QUEUE],
        cell_av_veh=cell_out[:, _O_AV],
        cell_human_veh=cell_out[:, _O_HU],
        cell_density_vpm=cell_out[:, _O_RHO],
        cell_critical_density_vpm=cell_out[:, _O_NC],
        cell_outflow_vps=cell_out[:, _O_FLOW],
        cell_latency_s=cell_out[:, _O_LAT],
        path_latency_s=path_lat,
        headway_applied_m=applied,
    )


def _buffers(state: State, params: Params) -> tuple[np.ndarray, ...]:
    B = state.batch_size
    net = params.network
    return (
        np.empty_like(state.vehicles), np.empty_like(state.queue),
        np.empty_like(state.log_share), np.empty((B, 6)), np.empty((B, 6, net.num_cells)),
        np.empty((B, net.num_paths)), np.empty((B, net.num_links)),
    )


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
        the new state shares with the old.
    """
    headway = _headway_batch(headway_m, state.batch_size, params.network.num_links)
    x_new, q_new, ls_new, metrics, cell_out, path_lat, applied = _buffers(state, params)
    _step_kernel(
        state.vehicles, state.queue, state.log_share, state.step, state.demand_scale, headway,
        *_kernel_constants(params),
        x_new, q_new, ls_new, metrics, cell_out, path_lat, applied,
    )
    new_state = State(x_new, q_new, ls_new, state.step + 1, state.demand_scale)
    return new_state, _output(metrics, cell_out, path_lat, applied)


@dataclass(frozen=True, eq=False)
class IntervalTotals:
    """Sums over the steps of :func:`advance`, each (B,)."""

    ttt_veh_s: np.ndarray
    """Vehicles in the network and queued, summed over the steps x dt [veh·s]."""
    density_sum_vpm: np.ndarray
    """Paper eq. 8 over the steps: sum of link densities [veh/m · steps]."""
    vehicles_entered: np.ndarray
    vehicles_exited: np.ndarray


def advance(
    state: State, headway_m: np.ndarray, params: Params, n_steps: int
) -> tuple[State, IntervalTotals, StepOutput]:
    """``n_steps`` calls of :func:`step` with the headway held (one control interval), without
    the per-step Python objects: the same kernel, with two state buffers swapped in place.

    Returns:
        The state after the last step, the totals over the steps, and the last step's output.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    B = state.batch_size
    headway = _headway_batch(headway_m, B, params.network.num_links)
    consts = _kernel_constants(params)
    bufs = [_buffers(state, params)[:3], _buffers(state, params)[:3]]
    _, _, _, metrics, cell_out, path_lat, applied = _buffers(state, params)
    x, q, ls, t = state.vehicles, state.queue, state.log_share, state.step
    totals = np.zeros((B, 6))
    for i in range(n_steps):
        xo, qo, lso = bufs[i % 2]
        _step_kernel(x, q, ls, t, state.demand_scale, headway, *consts,
                     xo, qo, lso, metrics, cell_out, path_lat, applied)
        totals += metrics
        x, q, ls, t = xo, qo, lso, t + 1
    new_state = State(x, q, ls, t, state.demand_scale)
    return (
        new_state,
        IntervalTotals(totals[:, _M_TTT], totals[:, _M_DSUM], totals[:, _M_IN], totals[:, _M_OUT]),
        _output(metrics, cell_out, path_lat, applied),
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


@dataclass(frozen=True, eq=False)
class Rollout:
    """Per-step series of a batch of simulations. Arrays are (T, B, ...) with T steps."""

    params: Params
    headway_m: np.ndarray
    """(T, B, L) AV headway applied [m]."""
    ttt_veh_s: np.ndarray
    density_sum_vpm: np.ndarray
    vehicles_entered: np.ndarray
    vehicles_exited: np.ndarray
    vehicles_in_network: np.ndarray
    vehicles_queued: np.ndarray
    cell_av_veh: np.ndarray
    cell_human_veh: np.ndarray
    cell_density_vpm: np.ndarray
    cell_critical_density_vpm: np.ndarray
    cell_outflow_vps: np.ndarray
    cell_latency_s: np.ndarray
    path_latency_s: np.ndarray
    path_share: np.ndarray
    """(T, B, 2, P) route shares used for the demand of each step [0-1]."""
    vehicles_initial: np.ndarray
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
    p = scenario_or_params if isinstance(scenario_or_params, Params) else make_params(
        scenario_or_params
    )
    T, L = p.horizon_steps, p.network.num_links
    if callable(headway_schedule):
        policy = headway_schedule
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
        sched = np.broadcast_to(sched, (T, B, L))

        def policy(_s: State, k: int) -> np.ndarray:
            return sched[k]

    if state is None:
        state = initial_state(p, B)
    s0 = state
    records: dict[str, list[np.ndarray]] = {}
    keys = [
        f for f in StepOutput.__dataclass_fields__
        if f != "headway_applied_m" and (record_cells or not f.startswith(("cell_", "path_")))
    ]
    heads, shares = [], []
    for k in range(T):
        if record_cells:
            shares.append(np.exp(state.log_share))
        state, out = step(state, policy(state, k), p)
        heads.append(out.headway_applied_m)
        for key in keys:
            records.setdefault(key, []).append(getattr(out, key))
    empty = np.zeros((T, B, 0))
    stacked = {
        key: (np.stack(records[key]) if key in records else empty)
        for key in StepOutput.__dataclass_fields__ if key != "headway_applied_m"
    }
    return Rollout(
        params=p,
        headway_m=np.stack(heads),
        path_share=np.stack(shares) if shares else np.zeros((T, B, 2, 0)),
        vehicles_initial=s0.total_vehicles(),
        final_state=state,
        **stacked,
    )


def with_demand_scale(state: State, scale: np.ndarray | float) -> State:
    """A copy of ``state`` with another demand multiplier."""
    return replace(
        state, demand_scale=np.broadcast_to(np.asarray(scale, float), state.step.shape).copy()
    )
