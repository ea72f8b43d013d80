"""Mixed-autonomy network dynamics: one pure, batched step (paper eqs. 1-7, DESIGN §1).

``step(state, headway_m, params) -> (state, output)`` advances B independent states by one time
step of ``params.dt_s`` seconds; ``advance`` takes n steps with the headway held, ``rollout`` a
whole horizon. Inputs are never mutated. Everything is SI: metres, seconds, vehicles. All three
run one compiled kernel, ``_simulate_kernel``, which serves single simulations, the Gymnasium
environments, the batched vector environment, the open-loop optimiser and the experiments. It
keeps the states on the innermost axis (SIMD across states; docs/benchmarks.md).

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
_TINY_FLOW_VPS = 1e-300  # guards d n / f at jam density, where f = 0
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
        return State(*(getattr(self, f)[index] for f in _STATE_FIELDS))


_STATE_FIELDS = ("vehicles", "queue", "log_share", "step", "demand_scale")


def _per_state_sum(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).reshape(a.shape[0], -1).sum(axis=1)


@dataclass(slots=True, eq=False)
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
    C (n_jam - n) / (n_jam - n_c) from n_c to jam (C = v n_c), 0 beyond jam.

    Written as min(v n, w (n_jam - n)^+) with the backward wave speed w = C / (n_jam - n_c):
    the two branches meet at n_c, and the branch-free form lets the kernel run SIMD over states.
    """
    wave_speed_mps = free_flow_speed_mps * critical_vpm / (jam_vpm - critical_vpm)
    return min(free_flow_speed_mps * density_vpm, wave_speed_mps * max(jam_vpm - density_vpm, 0.0))


@njit(cache=True, error_model="numpy")
def link_latency_s(
    length_m: float, density_vpm: float, critical_vpm: float, jam_vpm: float,
    free_flow_speed_mps: float, max_latency_s: float,
) -> float:
    """Paper eq. 4: d / v in free flow, else d n / f(n) (equal to the paper's closed form
    d (n_jam / f + (n_c - n_jam) / (v n_c)) on the congested branch), capped at
    ``max_latency_s`` because it diverges as f -> 0 at jam density [s]."""
    flow = fundamental_flow_vps(density_vpm, critical_vpm, jam_vpm, free_flow_speed_mps)
    return _latency_given_flow_s(length_m * density_vpm, density_vpm, critical_vpm, flow,
                                 length_m / free_flow_speed_mps, max_latency_s)


@njit(cache=True, error_model="numpy", inline="always")
def _latency_given_flow_s(
    vehicles: float, density_vpm: float, critical_vpm: float, flow_vps: float,
    free_flow_time_s: float, max_latency_s: float,
) -> float:
    """Eq. 4 with the flow f(n) at hand: N / f on the congested branch, capped [s]."""
    congested = min(vehicles / max(flow_vps, _TINY_FLOW_VPS), max_latency_s)
    return free_flow_time_s if density_vpm <= critical_vpm else congested


# Rows of the packed per-cell parameter table (one numba argument instead of many).
_C_LEN, _C_V, _C_JAM, _C_LANES, _C_HH, _C_NCMAX, _C_MAXLAT, _C_ALPHA0 = range(8)
# Rows of the per-step per-cell output table.
_O_AV, _O_HU, _O_RHO, _O_NC, _O_FLOW, _O_LAT = range(6)
# Columns of the per-step metrics table.
_M_TTT, _M_DSUM, _M_IN, _M_OUT, _M_NET, _M_QUEUE = range(6)
# States per lane block: the kernel's inner loops run over up to this many states (SIMD).
# Long rows amortise each loop's set-up: on braess-paper 256 lanes ran 1.2x faster than 32
# (benchmarks/bench_dynamics.py). Large networks get fewer lanes, so that a block's work
# arrays stay within about BLOCK_BYTES (L2-sized).
LANES = 256
MIN_LANES = 16
BLOCK_BYTES = 512 * 1024


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _simulate_kernel(
    x, q, ls, tstep, dscale, headway, n_steps, record_cells, dt, is_ctm, horizon, mu, demand,
    class_share, cell_f, cell_link, link_f, link_ctrl, slot_cell, slot_path, slot_next_cell,
    slot_src, slot_inv_link_len, path_od, path_first_cell, path_last_slot, od_start,
    x_new, q_new, ls_new, totals, metrics, cell_out, path_lat, headway_applied, ls_trace,
):
    """``n_steps`` steps for every state. The state arrays are batch-last (the states on the
    last, contiguous axis): ``x`` (2, S, B), ``q`` and ``ls`` (2, P, B).

    ``headway`` is (H, B or 1, L): H = 1 holds it for all steps, H = n_steps gives each step
    its own; a batch axis of 1 applies it to every state.

    Outputs: the final state (batch-last); ``totals`` (6, B), the metrics summed over the
    steps; ``metrics`` (R, 6, B) and ``headway_applied`` (R, L, B), with R = n_steps (every
    step) or 1 (the last step); ``cell_out`` (., 6, K, B) and ``path_lat`` (., P, B), for every
    step if ``record_cells`` else for the last; with ``record_cells``, ``ls_trace``
    (n_steps, 2, P, B), the log shares that each step's demand used.

    The batch is processed in lane blocks of up to LANES states, whose work arrays are
    (rows, lanes): every inner loop runs over the states of a block (SIMD), and a block stays
    in cache for all its steps. Each step's arithmetic is the same whether it is taken alone or
    within n_steps, so ``advance`` equals repeated ``step`` bit for bit.
    """
    B = x.shape[2]
    S = x.shape[1]
    P = q.shape[1]
    K = cell_f.shape[1]
    L = link_f.shape[1]
    W = demand.shape[1]
    rows = L + 12 * K + 7 * S + 15 * P + W + 20  # rows of the work arrays below
    C = min(B, LANES, max(MIN_LANES, BLOCK_BYTES // (8 * rows)))
    hw = np.empty((L, C))
    cell_o = np.empty((6, K, C))
    av, hu, rho, nc, lat = cell_o[_O_AV], cell_o[_O_HU], cell_o[_O_RHO], cell_o[_O_NC], cell_o[
        _O_LAT]
    cell_flow = cell_o[_O_FLOW]
    send = np.empty((K, C))
    receive = np.empty((K, C))
    leave = np.empty((K, C))
    fifo = np.empty((K, C))
    wanted = np.empty((K + 1, C))  # row K: the sink
    accept = np.empty((K + 1, C))
    # The block's state, double-buffered: a step reads xs, qs, lss and writes xn, qn, lsn.
    xs = np.empty((2, S, C))
    xn = np.empty((2, S, C))
    qs = np.empty((2, P, C))
    qn = np.empty((2, P, C))
    lss = np.empty((2, P, C))
    lsn = np.empty((2, P, C))
    request_total = np.empty((S, C))
    outflow = np.empty((2, S, C))
    qout = np.empty((2, P, C))
    queue_total = np.empty((P, C))
    lat_p = np.empty((P, C))
    share = np.empty((2, P, C))
    log_tmp = np.empty((P, C))
    per_lane = np.empty((6, C))  # the step's metrics
    sum_lane = np.empty((6, C))  # summed over the steps
    base = np.empty((W, C))  # demand per OD this step [veh]
    scale_lane = np.empty(C)
    t_lane = np.empty(C, np.int64)
    tmp = np.empty((4, C))
    same_mu = mu[0] == mu[1]
    inv_dt = 1.0 / dt
    entered, exited = per_lane[_M_IN], per_lane[_M_OUT]
    in_network, queued, density_sum = per_lane[_M_NET], per_lane[_M_QUEUE], per_lane[_M_DSUM]
    for b0 in range(0, B, C):
        n = min(C, B - b0)
        # Unsigned batch offsets: numba then skips its negative-index wraparound, which
        # would otherwise keep these loops from vectorising (3x slower here).
        off = np.uint64(b0)
        # Load the block's state.
        for c in range(2):
            for s in range(S):
                for j in range(n):
                    xs[c, s, j] = x[c, s, off + np.uint64(j)]
            for p in range(P):
                for j in range(n):
                    qs[c, p, j] = q[c, p, off + np.uint64(j)]
                    lss[c, p, j] = ls[c, p, off + np.uint64(j)]
        for j in range(n):
            bj = off + np.uint64(j)
            t_lane[j] = tstep[bj]
            scale_lane[j] = dscale[bj] * dt
        sum_lane[:, :n] = 0.0
        for i in range(n_steps):
            if i < headway.shape[0]:
                # AV headway applied: controllable links clipped, the others human.
                hrow = headway[i]
                for li in range(L):
                    lo, hi, human = link_f[0, li], link_f[1, li], link_f[2, li]
                    if not link_ctrl[li]:
                        hw[li, :n] = human
                    elif hrow.shape[0] == 1:  # one headway for the whole batch
                        hw[li, :n] = min(max(hrow[0, li], lo), hi)
                    else:
                        for j in range(n):
                            hw[li, j] = min(max(hrow[off + np.uint64(j), li], lo), hi)
            # 1. Cell aggregates.
            av[:, :n] = 0.0
            hu[:, :n] = 0.0
            ops.scatter_add_lanes(xs[0], slot_cell, av, n)
            ops.scatter_add_lanes(xs[1], slot_cell, hu, n)
            for k in range(K):
                length = cell_f[_C_LEN, k]
                v = cell_f[_C_V, k]
                jam = cell_f[_C_JAM, k]
                lanes = cell_f[_C_LANES, k]
                human_h = cell_f[_C_HH, k]
                nc_max = cell_f[_C_NCMAX, k]
                alpha0 = cell_f[_C_ALPHA0, k]
                max_lat = cell_f[_C_MAXLAT, k]
                link = cell_link[k]
                free_time = length / v
                inv_length = 1.0 / length
                for j in range(n):
                    veh = av[k, j] + hu[k, j]
                    occupied = veh > _TINY
                    inv_veh = 1.0 / veh if occupied else 0.0
                    density = veh * inv_length
                    alpha = av[k, j] * inv_veh if occupied else alpha0
                    # 2. Critical density (eq. 1), clamped below jam; diagram (eq. 3).
                    crit = min(critical_density_vpm(lanes, alpha, hw[link, j], human_h), nc_max)
                    flow = fundamental_flow_vps(density, crit, jam, v)
                    # 4. Latency (eq. 4).
                    lat[k, j] = _latency_given_flow_s(veh, density, crit, flow, free_time,
                                                      max_lat)
                    rho[k, j] = density
                    nc[k, j] = crit
                    # 3. Sending and receiving [veh per step]: the paper model sends f(n) dt
                    # and receives up to the free storage (DESIGN §1).
                    out = min(flow * dt, veh)
                    send[k, j] = out
                    receive[k, j] = max(jam - density, 0.0) * length
                    leave[k, j] = out * inv_veh
                if is_ctm:
                    # CTM: send min(demand, capacity), receive min(capacity, supply).
                    for j in range(n):
                        veh = av[k, j] + hu[k, j]
                        density = rho[k, j]
                        cap = v * nc[k, j]
                        out = min(min(v * density, cap) * dt, veh)
                        send[k, j] = out
                        wave = cap / (jam - nc[k, j])
                        receive[k, j] = min(min(cap, wave * max(jam - density, 0.0)) * dt,
                                            receive[k, j])
                        leave[k, j] = out / veh if veh > _TINY else 0.0
            # Path latency (eq. 5): sum of the latencies of the cells a path crosses.
            lat_p[:, :n] = 0.0
            ops.gather_scatter_add_lanes(lat, slot_cell, slot_path, lat_p, n)
            # 5. New demand joins the origin queues with the current route shares. Both
            # classes share their route weights when their rationality and history agree
            # (the common case): then one set of exponentials serves both.
            differ = 0
            if same_mu:
                for p in range(P):
                    for j in range(n):
                        differ += lss[0, p, j] != lss[1, p, j]
            same_classes = same_mu and differ == 0
            for c in range(1 if same_classes else 2):
                for p in range(P):
                    ops.exp_lanes(lss[c, p], share[c, p], tmp[0], n)
            entered[:n] = 0.0
            for w in range(W):
                for j in range(n):
                    base[w, j] = demand[min(t_lane[j], horizon), w] * scale_lane[j]
            for p in range(P):
                od = path_od[p]
                queue_total[p, :n] = 0.0
                for c in range(2):
                    cs = class_share[c, p]
                    sc = 0 if same_classes else c
                    for j in range(n):
                        # A share below e^-300 carries no vehicles: keeping it out keeps
                        # denormal numbers (100x slower arithmetic) out of the state.
                        arrive = base[od, j] * cs * share[sc, p, j] if (
                            lss[c, p, j] > _LOG_SHARE_ZERO) else 0.0
                        entered[j] += arrive
                        val = qs[c, p, j] + arrive
                        qn[c, p, j] = val
                        queue_total[p, j] += val
            # 6. Node model: proportional merge, FIFO diverge, origin point queues.
            for s in range(S):
                k = slot_cell[s]
                for j in range(n):
                    request_total[s, j] = (xs[0, s, j] + xs[1, s, j]) * leave[k, j]
            wanted[:, :n] = 0.0
            ops.scatter_add_lanes(request_total, slot_next_cell, wanted, n)
            ops.scatter_add_lanes(queue_total, path_first_cell, wanted, n)
            for k in range(K):
                for j in range(n):
                    accept[k, j] = min(1.0, receive[k, j] / max(wanted[k, j], _TINY))
            accept[K, :n] = 1.0
            fifo[:, :n] = 1.0
            for s in range(S):
                k, nk = slot_cell[s], slot_next_cell[s]
                for j in range(n):
                    a = accept[nk, j] if request_total[s, j] > 0.0 else 1.0
                    fifo[k, j] = min(fifo[k, j], a)
            # A cell's vehicles move out in proportion: each slot sends the fraction `move`.
            move = leave
            for k in range(K):
                for j in range(n):
                    cell_flow[k, j] = send[k, j] * fifo[k, j] * inv_dt
                    move[k, j] = leave[k, j] * fifo[k, j]
            for s in range(S):
                k = slot_cell[s]
                for j in range(n):
                    outflow[0, s, j] = xs[0, s, j] * move[k, j]
                    outflow[1, s, j] = xs[1, s, j] * move[k, j]
            queued[:n] = 0.0
            for p in range(P):
                k = path_first_cell[p]
                for c in range(2):
                    for j in range(n):
                        out = qn[c, p, j] * accept[k, j]
                        qout[c, p, j] = out
                        left = qn[c, p, j] - out
                        qn[c, p, j] = left
                        queued[j] += left
            in_network[:n] = 0.0
            density_sum[:n] = 0.0
            for s in range(S):
                src = slot_src[s]
                inflow = outflow if src < S else qout
                r = src if src < S else src - S
                inv_len = slot_inv_link_len[s]
                for j in range(n):
                    v0 = xs[0, s, j] - outflow[0, s, j] + inflow[0, r, j]
                    v1 = xs[1, s, j] - outflow[1, s, j] + inflow[1, r, j]
                    xn[0, s, j] = v0
                    xn[1, s, j] = v1
                    in_network[j] += v0 + v1
                    density_sum[j] += (v0 + v1) * inv_len
            exited[:n] = 0.0
            for p in range(P):
                last = path_last_slot[p]
                for j in range(n):
                    exited[j] += outflow[0, last, j] + outflow[1, last, j]
            # 7. Route choice (eqs. 6-7) in log space, normalised per OD and class.
            for c in range(1 if same_classes else 2):
                m = mu[c]
                for p in range(P):
                    for j in range(n):
                        log_tmp[p, j] = lss[c, p, j] - m * lat_p[p, j]
                ops.segment_log_normalise_lanes(log_tmp, od_start, lsn[c], tmp, n)
            if same_classes:
                lsn[1, :, :n] = lsn[0, :, :n]
            for j in range(n):
                per_lane[_M_TTT, j] = (in_network[j] + queued[j]) * dt
            for r in range(6):
                for j in range(n):
                    sum_lane[r, j] += per_lane[r, j]
            # Record the step: its metrics always (or the last step's), the rest if asked.
            rec = i if metrics.shape[0] > 1 else 0
            if rec == i or i == n_steps - 1:
                for r in range(6):
                    for j in range(n):
                        metrics[rec, r, off + np.uint64(j)] = per_lane[r, j]
                for li in range(L):
                    for j in range(n):
                        headway_applied[rec, li, off + np.uint64(j)] = hw[li, j]
            rec = i if record_cells else 0
            if record_cells or i == n_steps - 1:
                for r in range(6):
                    for k in range(K):
                        for j in range(n):
                            cell_out[rec, r, k, off + np.uint64(j)] = cell_o[r, k, j]
                for p in range(P):
                    for j in range(n):
                        path_lat[rec, p, off + np.uint64(j)] = lat_p[p, j]
            if record_cells:
                for c in range(2):
                    for p in range(P):
                        for j in range(n):
                            ls_trace[i, c, p, off + np.uint64(j)] = lss[c, p, j]
            xs, xn = xn, xs
            qs, qn = qn, qs
            lss, lsn = lsn, lss
            for j in range(n):
                t_lane[j] += 1
        # Store the block's state after the last step (now in xs, qs, lss) and its totals.
        for c in range(2):
            for s in range(S):
                for j in range(n):
                    x_new[c, s, off + np.uint64(j)] = xs[c, s, j]
            for p in range(P):
                for j in range(n):
                    q_new[c, p, off + np.uint64(j)] = qs[c, p, j]
                    ls_new[c, p, off + np.uint64(j)] = lss[c, p, j]
        for r in range(6):
            for j in range(n):
                totals[r, off + np.uint64(j)] = sum_lane[r, j]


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
    _simulate_kernel(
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


@dataclass(slots=True, eq=False)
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


def with_demand_scale(state: State, scale: np.ndarray | float) -> State:
    """A copy of ``state`` with another demand multiplier."""
    return replace(
        state, demand_scale=np.broadcast_to(np.asarray(scale, float), state.step.shape).copy()
    )
