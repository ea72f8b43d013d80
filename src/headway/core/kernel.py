"""The compiled simulation kernel (paper eqs. 1-7) and the scalar model functions it inlines.

:func:`_simulate_kernel` is the one loop nest that moves every state of the batch through
``n_steps`` steps; :mod:`headway.core.dynamics` calls it for ``step``, ``advance`` and
``rollout``. Index operations and vector maths live in :mod:`headway.core.ops`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from headway.core import ops

__all__ = [
    "BLOCK_BYTES",
    "LANES",
    "MIN_LANES",
    "critical_density_vpm",
    "fundamental_flow_vps",
    "link_latency_s",
]

_TINY = 1e-12
_TINY_FLOW_VPS = 1e-300  # guards d n / f at jam density, where f = 0
_LOG_SHARE_ZERO = -300.0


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

    Why one function of 300 lines (exempt from the 100-line rule, docs/architecture.md):
    numba compiles it as one unit together with the scalar model functions it calls, so the loops over a block's lanes vectorise and the block's work
    arrays, allocated once, stay in registers and cache for all its steps. Split into
    separately compiled stages, every stage would reload the block's arrays from memory and
    pay a call per step and block.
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
                    # and receives up to the free storage (docs/model.md).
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
