"""The compiled kernel of the destination-based core, and the node model (docs/model.md).

One numba kernel, :func:`simulate_kernel`, serves ``step``, ``advance`` and ``rollout``. State
arrays are batch-last (the states on the last, contiguous axis); the batch is processed in lane
blocks whose work arrays are (rows, lanes), so that every inner loop runs over the states of a
block and compiles to SIMD instructions, and a block stays in cache for all of its steps (the
design of docs/benchmarks.md). Each step's arithmetic is the same whether the step is taken
alone or fused with others, whatever the batch size or the state's position in it.

One step, in order (paper equations in brackets):

1. AV headway per link: controllable links clipped to their bounds, the others human.
2. Per cell, from the vehicles at the start of the step: AV fraction, critical density [eq. 1]
   clamped below jam, the fundamental diagram [eq. 3], latency [eq. 4], sending and receiving.
3. New demand joins the origin queues: OD w, class c, into entry (w, first link j) in
   proportion to ``Σ_{p of w starting with j} share[c, p]``.
4. Turn sending at every node: a link's sending S_l is split over its next links in proportion
   to its vehicles bound for each of them, ``Σ_d x[c, (l, d)] split[c, (l, d) -> j]``; the
   vehicles whose link ends at their destination go to the (unlimited) sink.
5. Node model [Tampère et al. 2011, :func:`node_model`] at every node: acceptance a_i per
   incoming leg (links and origin legs; an origin leg is all the origin entries that feed one
   first link, with that link's capacity as priority, so entries into the same link share its
   acceptance). At a node where no outgoing link has two legs, the model reduces to the FIFO
   diverge ``a_i = min(1, min_j R_j / S_ij)``, computed directly. Inside a link, cell k sends
   ``min(S_k, R_{k+1})``.
6. Vehicles move [eq. 2]: every slot of leg i sends ``x (S_i / N_i) a_i`` per class, split over
   its turn entries by its class's split ratios; origin entries send ``queue × a``.
7. Route choice [eqs. 5-7], at the end of every ``update_every``-th step: path latency = sum
   of its links' latencies (each the sum of its cells'), and per OD and class
   ``log x_p <- log x_p - k mu l_p - logsumexp``, with k = ``update_every`` (the exponent of
   k steps of the paper's per-step update, taken at once); the shares themselves are kept in
   the state beside the log shares. The node split ratios follow the shares: ``split[c, (l, d) -> j] = W[c, l -> j, d] / Σ_j' W[c, l -> j', d]`` with
   ``W[c, l -> j, d] = Σ_{paths p of d using l then j} ω[c, w(p)] share[c, p]``.

A class absent from the scenario (no demand and no initial vehicles) is skipped: its log
shares are not updated (they route no one) and its vehicles and queues (zero) are not touched.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from headway.core import ops

_TINY = 1e-12
_TINY_FLOW_VPS = 1e-300  # guards d n / f at jam density, where f = 0
_LOG_SHARE_ZERO = -300.0
_SHARE_FLOOR = 5.148200222412013e-131  # exp(-300): the smallest split weight of a path
# A link holding more than _STUCK_MIN_VEH [veh] at the start of a step that sends fewer than
# _STUCK_MAX_SENT_VEH [veh] during it is stuck for that step (``stuck_s`` grows by dt).
_STUCK_MIN_VEH = 0.5
_STUCK_MAX_SENT_VEH = 1e-6

# Rows of the packed per-cell parameter table.
C_LEN, C_V, C_JAM, C_LANES, C_HH, C_NCMAX, C_MAXLAT, C_ALPHA0, C_INVLINK = range(9)
# Rows of the per-link table.
L_HMIN, L_HMAX, L_HH, L_INVLEN = range(4)
# Rows of the per-OD table: class shares (AV, human), then split weights ω (AV, human) [veh].
# Rows of the per-step per-cell output table.
O_AV, O_HU, O_RHO, O_NC, O_FLOW, O_LAT = range(6)
# Columns of the per-step metrics table.
M_TTT, M_DSUM, M_IN, M_OUT, M_NET, M_QUEUE = range(6)
# Rows of the per-step per-link output table: AV and human vehicles at the end, stuck time.
K_AV, K_HU, K_STUCK = range(3)
# The packed index arrays (``Params.index_table``), in this order.
INDEX_NAMES = (
    "cell_link", "cell_slot_start", "link_first_cell", "link_ld_start", "link_controllable",
    "ld_dest", "ld_exits", "ld_te_start", "te_turn", "te_src_slot", "te_dst_slot",
    "entry_od", "entry_slot", "entry_dest", "oleg_link", "oleg_entry_start",
    "node_leg_start", "node_legs", "node_out_start", "node_out_cell", "node_turn_start",
    "node_merges",
    "turn_leg", "turn_in_local", "turn_out_local", "path_od", "path_entry", "path_link_start",
    "path_links", "path_te_start", "path_te", "od_path_start",
)
(
    I_CELL_LINK, I_CELL_SLOT, I_LINK_CELL, I_LINK_LD, I_LINK_CTRL, I_LD_DEST, I_LD_EXITS,
    I_LD_TE, I_TE_TURN, I_TE_SRC, I_TE_DST, I_ENTRY_OD, I_ENTRY_SLOT, I_ENTRY_DEST, I_OLEG_LINK,
    I_OLEG_ENTRY, I_NODE_LEG, I_NODE_LEGS, I_NODE_OUT, I_NODE_OUT_CELL, I_NODE_TURN,
    I_NODE_MERGES, I_TURN_LEG,
    I_TURN_IN, I_TURN_OUT, I_PATH_OD, I_PATH_ENTRY, I_PATH_LINK, I_PATH_LINKS, I_PATH_TE,
    I_PATH_TES, I_OD_PATH,
) = range(len(INDEX_NAMES))

# States per lane block (SIMD width of the inner loops); blocks of large networks are
# narrower so that a block's work arrays stay near BLOCK_BYTES (docs/benchmarks.md), but not
# narrower than MIN_LANES: on Sioux Falls at B = 64 (about 0.5 MB of work arrays per state),
# 32 lanes ran faster than 16 or 64 (runs of benchmarks/bench_core_next.py's episodes with the
# width overridden; the L3 cache holds such blocks).
LANES = 256
MIN_LANES = 32
BLOCK_BYTES = 2 * 1024 * 1024


# ------------------------------------------------------------------- the paper's equations


@njit(cache=True, inline="always")
def _min(a, b):
    """Python's ``min(a, b)`` (``b if b < a else a``, the same select numba's builtin makes),
    written out: the builtin is a call that keeps the loops around it from vectorising."""
    return b if b < a else a


@njit(cache=True, inline="always")
def _max(a, b):
    """Python's ``max(a, b)`` (``b if b > a else a``), written out (see :func:`_min`)."""
    return b if b > a else a


@njit(cache=True, inline="always")
def _fill(a, value, n):
    """``a[:, :n] = value`` for a (rows, lanes) block, as a loop that vectorises (numba's
    slice assignment does not)."""
    for r in range(a.shape[0]):
        for j in range(n):
            a[r, j] = value


@njit(cache=True, inline="always")
def _copy(src, dst, n):
    """``dst[:, :n] = src[:, :n]`` for (rows, lanes) blocks (see :func:`_fill`)."""
    for r in range(src.shape[0]):
        for j in range(n):
            dst[r, j] = src[r, j]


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
    """Paper eq. 3, the triangular fundamental diagram f(n) [veh/s], written branch-free as
    min(v n, w (n_jam - n)^+) with the backward wave speed w = v n_c / (n_jam - n_c)."""
    wave_speed_mps = free_flow_speed_mps * critical_vpm / (jam_vpm - critical_vpm)
    return _min(free_flow_speed_mps * density_vpm,
                wave_speed_mps * _max(jam_vpm - density_vpm, 0.0))


@njit(cache=True, error_model="numpy", inline="always")
def latency_given_flow_s(
    vehicles: float, density_vpm: float, critical_vpm: float, flow_vps: float,
    free_flow_time_s: float, max_latency_s: float,
) -> float:
    """Paper eq. 4 with the flow f(n) at hand: d / v in free flow, else N / f (equal to the
    paper's d (n_jam / f + (n_c - n_jam) / (v n_c))), capped at ``max_latency_s`` [s]."""
    congested = _min(vehicles / _max(flow_vps, _TINY_FLOW_VPS), max_latency_s)
    return free_flow_time_s if density_vpm <= critical_vpm else congested


@njit(cache=True, error_model="numpy")
def link_latency_s(
    length_m: float, density_vpm: float, critical_vpm: float, jam_vpm: float,
    free_flow_speed_mps: float, max_latency_s: float,
) -> float:
    """Paper eq. 4 from the density: d / v in free flow, else d n / f(n), capped at
    ``max_latency_s`` because it diverges as f -> 0 at jam density [s] (the kernel's
    :func:`latency_given_flow_s` with f from :func:`fundamental_flow_vps`)."""
    flow = fundamental_flow_vps(density_vpm, critical_vpm, jam_vpm, free_flow_speed_mps)
    return latency_given_flow_s(length_m * density_vpm, density_vpm, critical_vpm, flow,
                                length_m / free_flow_speed_mps, max_latency_s)


# ---------------------------------------------------------------------------- node model


@njit(cache=True, error_model="numpy", inline="always")
def node_model_lanes(
    n_in: int, n_out: int, n_turns: int, legs: np.ndarray, outs: np.ndarray,
    turn_in: np.ndarray, turn_out: np.ndarray, t0: int, sending: np.ndarray,
    turn: np.ndarray, receiving: np.ndarray, priority: np.ndarray, accept: np.ndarray,
    work: np.ndarray, n: int,
) -> None:
    """Tampère et al. (2011) general node model for ``n`` lanes at once (see
    :func:`node_model`), on a sparse list of turns.

    The node's legs are rows ``legs[0:n_in]`` of ``sending``, ``priority`` and ``accept``
    (rows, lanes); its outgoing links rows ``outs[0:n_out]`` of ``receiving``. Turn ``t``
    (``0 <= t < n_turns``) goes from local leg ``turn_in[t0 + t]`` to local outgoing link
    ``turn_out[t0 + t]`` with turn sending ``turn[t]``. Writes ``accept`` of the legs.
    ``work`` is a caller-owned (2 n_in + 3 n_out + n_turns + 2, lanes) scratch block.

    Each pass finds the most restrictive outgoing link j* (smallest ``R~_j / Σ_{i in U_j}
    C_ij`` over the undetermined legs U_j sending to j, with oriented capacities ``C_ij =
    C_i S_ij / S_i``) and its factor â. Undetermined legs with ``S_i <= â C_i`` are
    demand-constrained: fully served. If there are none, the legs of U_j* are
    supply-constrained: ``a_i = â C_i / S_i``. Determined legs' flows are taken off the
    receiving capacities R~. Every pass determines at least one leg, so n_in passes suffice;
    they stop early when no lane has an undetermined leg (a pass without one changes nothing,
    so a lane's result never depends on the others).
    """
    active = work[0:n_in]
    uses = work[n_in:2 * n_in]
    left = work[2 * n_in:2 * n_in + n_out]
    factor = work[2 * n_in + n_out:2 * n_in + 2 * n_out]
    den = work[2 * n_in + 2 * n_out:2 * n_in + 3 * n_out]
    base = 2 * n_in + 3 * n_out
    cij = work[base:base + n_turns]
    hat = work[base + n_turns]
    any_dc = work[base + n_turns + 1]
    for i in range(n_in):
        leg = legs[i]
        for j in range(n):
            accept[leg, j] = 1.0
    for o in range(n_out):
        r = outs[o]
        for j in range(n):
            left[o, j] = receiving[r, j]
    # Shortcut: where every outgoing link can take all that is sent to it, the passes below
    # serve every leg fully (a leg is only held back by a link whose demand exceeds its
    # supply), so a = 1 is their exact result.
    _fill(den[:n_out], 0.0, n)
    for t in range(n_turns):
        o = turn_out[t0 + t]
        for j in range(n):
            den[o, j] += turn[t, j]
    short = 0.0
    for o in range(n_out):
        for j in range(n):
            short += 1.0 if den[o, j] > left[o, j] else 0.0
    if short == 0.0:
        return
    for i in range(n_in):
        leg = legs[i]
        for j in range(n):
            active[i, j] = 1.0 if sending[leg, j] > 0.0 else 0.0
    for t in range(n_turns):
        leg = legs[turn_in[t0 + t]]
        for j in range(n):
            # C_ij = C_i (S_ij / S_i), finite even for a denormal S_i (S_ij <= S_i).
            s = sending[leg, j]
            cij[t, j] = priority[leg, j] * (turn[t, j] / s) if s > 0.0 else 0.0
    for _ in range(n_in):
        remaining = 0.0
        for i in range(n_in):
            for j in range(n):
                remaining += active[i, j]
        if remaining == 0.0:
            break
        _fill(den[:n_out], 0.0, n)
        for t in range(n_turns):
            i, o = turn_in[t0 + t], turn_out[t0 + t]
            for j in range(n):
                den[o, j] += active[i, j] * cij[t, j]
        for j in range(n):
            hat[j] = np.inf
        for o in range(n_out):
            for j in range(n):
                f = left[o, j] / den[o, j] if den[o, j] > 0.0 else np.inf
                factor[o, j] = f
                hat[j] = _min(hat[j], f)
        for j in range(n):
            any_dc[j] = 0.0
        for i in range(n_in):
            leg = legs[i]
            for j in range(n):
                dc = active[i, j] > 0.0 and sending[leg, j] <= hat[j] * priority[leg, j]
                any_dc[j] = 1.0 if dc else any_dc[j]
        _fill(uses[:n_in], 0.0, n)
        for t in range(n_turns):
            i, o = turn_in[t0 + t], turn_out[t0 + t]
            for j in range(n):
                hit = turn[t, j] > 0.0 and factor[o, j] <= hat[j]
                uses[i, j] = 1.0 if hit else uses[i, j]
        for i in range(n_in):
            leg = legs[i]
            for j in range(n):
                act = active[i, j] > 0.0
                s = sending[leg, j]
                dc = act and s <= hat[j] * priority[leg, j]
                fix = dc if any_dc[j] > 0.0 else (act and uses[i, j] > 0.0)
                supply = _min(_max(hat[j] * priority[leg, j] / s, 0.0), 1.0)
                a = 1.0 if dc else supply
                accept[leg, j] = a if fix else accept[leg, j]
                active[i, j] = 0.0 if fix else active[i, j]
                uses[i, j] = a if fix else 0.0  # reused: the share of S_ij served now
        for t in range(n_turns):
            i, o = turn_in[t0 + t], turn_out[t0 + t]
            for j in range(n):
                left[o, j] -= uses[i, j] * turn[t, j]


@njit(cache=True, error_model="numpy")
def node_model(
    sending: np.ndarray, turn_sending: np.ndarray, receiving: np.ndarray, priority: np.ndarray
) -> np.ndarray:
    """Tampère et al. (2011) general node model with capacity-proportional priorities.

    Args (float64 arrays, any consistent unit of flow):
        sending: (I,) sending flow S_i of each incoming leg.
        turn_sending: (I, J) turn sending S_ij to each outgoing link; ``S_i - Σ_j S_ij`` goes
            to the node's sink (unlimited supply).
        receiving: (J,) receiving flow R_j of each outgoing link (``inf`` for unlimited).
        priority: (I,) priority C_i of each leg (its capacity), > 0.

    Returns:
        (I,) acceptance factors a_i in [0, 1]: leg i sends ``a_i S_ij`` to every j (FIFO per
        leg). The flows are non-negative, conserve vehicles, respect supply (``Σ_i a_i S_ij
        <= R_j``) and demand, and are maximal: a leg is either fully served or held back by an
        outgoing link whose supply is used up; they satisfy the invariance principle.
    """
    n_in, n_out = turn_sending.shape
    nt = n_in * n_out
    s = np.empty((n_in, 1))
    p = np.empty((n_in, 1))
    t = np.empty((nt, 1))
    t_in = np.empty(nt, np.int64)
    t_out = np.empty(nt, np.int64)
    r = np.empty((n_out, 1))
    for i in range(n_in):
        s[i, 0] = sending[i]
        p[i, 0] = priority[i]
        for o in range(n_out):
            t[i * n_out + o, 0] = turn_sending[i, o]
            t_in[i * n_out + o] = i
            t_out[i * n_out + o] = o
    for o in range(n_out):
        r[o, 0] = receiving[o]
    acc = np.empty((n_in, 1))
    work = np.empty((2 * n_in + 3 * n_out + nt + 2, 1))
    node_model_lanes(n_in, n_out, nt, np.arange(n_in), np.arange(n_out), t_in, t_out, 0, s, t,
                     r, p, acc, work, 1)
    return acc[:, 0].copy()


# ---------------------------------------------------------------------- route choice parts


@njit(cache=True, error_model="numpy", inline="always")
def _route_weights(sh, has_class, same, same_weights, od_f, idx, split, eshare, row, n):
    """From the route shares ``sh`` (2, P, lanes): ``eshare`` (2, E, .), the share of each
    origin entry in its OD's demand, and ``split`` (2, TE, .), the node split ratios. With
    ``same`` (both classes' shares equal), the AV entry shares serve the humans too; if also
    ``same_weights`` (the classes' split weights ω are proportional: the same ratios in exact
    arithmetic), so do the AV splits (the same numbers, computed once).

    A share of 0 (below e^-300: see :func:`_route_update`) carries no demand; as a split
    weight it counts as e^-300, which keeps every LD entry's weights positive normal numbers.
    """
    path_od, path_entry = idx[I_PATH_OD], idx[I_PATH_ENTRY]
    path_te_start, path_te = idx[I_PATH_TE], idx[I_PATH_TES]
    ld_te = idx[I_LD_TE]
    P = path_od.shape[0]
    G = ld_te.shape[0] - 1
    for c in range(2):
        if not has_class[c]:
            continue
        sp = split[c]
        reuse = same and c == 1
        if reuse and same_weights:
            _copy(split[0], sp, n)
            _copy(eshare[0], eshare[1], n)
            continue
        _fill(sp, 0.0, n)
        if reuse:
            _copy(eshare[0], eshare[1], n)
        else:
            _fill(eshare[c], 0.0, n)
        es = eshare[c]
        shc = sh[c]
        for p in range(P):
            e = path_entry[p]
            wgt = od_f[2 + c, path_od[p]]
            if not reuse:
                for j in range(n):
                    es[e, j] += shc[p, j]
            for j in range(n):
                row[j] = wgt * _max(shc[p, j], _SHARE_FLOOR)
            for k in range(path_te_start[p], path_te_start[p + 1]):
                te = path_te[k]
                for j in range(n):
                    sp[te, j] += row[j]
        for g in range(G):
            a, b = ld_te[g], ld_te[g + 1]
            if b - a == 1:
                sp[a, :n] = 1.0
                continue
            if b == a:
                continue
            for j in range(n):
                row[j] = sp[a, j]
            for te in range(a + 1, b):
                for j in range(n):
                    row[j] += sp[te, j]
            for j in range(n):
                row[j] = 1.0 / row[j]
            for te in range(a, b):
                for j in range(n):
                    sp[te, j] *= row[j]


@njit(cache=True, inline="always")
def _same_classes(a, has_class, mu, n):
    """Whether both classes are present with the same rationality and the same rows of ``a``
    (log shares or shares, (2, P, lanes)) in every lane of the block: then their route-choice
    numbers are the same, computed once."""
    if not (has_class[0] and has_class[1]) or mu[0] != mu[1]:
        return False
    differ = 0
    for p in range(a.shape[1]):
        for j in range(n):
            differ += a[0, p, j] != a[1, p, j]
    return differ == 0


@njit(cache=True, error_model="numpy", inline="always")
def _route_update(lss_c, lsn_c, shs_c, shn_c, link_lat, path_link_start, path_links, m,
                  od_path, path_od, do_update, x, term, peak, total, log_total, scratch, n):
    """Paper eqs. 5-7 for one class in log space, per OD: ``lsn = x - logsumexp_OD(x)`` with
    ``x = lss - m l_p`` (m = mu times the update interval, l_p the sum of the path's link
    latencies ``link_lat``, eq. 5), and the shares ``shn = exp(x - max) / Σ exp(x - max)``
    from the same exponentials (0 where ``lsn`` is below -300: such a share carries less than
    1e-130 of the demand, and keeping it out keeps denormal numbers out of the state), in
    lanes where ``do_update``; the others keep ``lss`` and ``shs``.

    One pass per OD computes the path latencies, x and the OD's maximum while its rows are in
    cache; the exponentials and logarithms then run as flat loops over whole (rows, lanes)
    blocks, also over lanes beyond ``n`` (which hold finite values of an earlier block): one
    long SIMD loop instead of many short ones."""
    P, C = x.shape
    W = od_path.shape[0] - 1
    for w in range(W):
        a, b = od_path[w], od_path[w + 1]
        for p in range(a, b):
            k0, k1 = path_link_start[p], path_link_start[p + 1]
            first = path_links[k0]
            for j in range(C):
                x[p, j] = link_lat[first, j]
            for k in range(k0 + 1, k1):
                li = path_links[k]
                for j in range(C):
                    x[p, j] += link_lat[li, j]
            if p == a:
                for j in range(C):
                    v = lss_c[p, j] - m * x[p, j]
                    x[p, j] = v
                    peak[w, j] = v
            else:
                for j in range(C):
                    v = lss_c[p, j] - m * x[p, j]
                    x[p, j] = v
                    peak[w, j] = _max(peak[w, j], v)
        for p in range(a, b):
            for j in range(C):
                term[p, j] = x[p, j] - peak[w, j]
    term_flat = term.reshape(P * C)
    ops.exp_lanes(term_flat, term_flat, scratch, P * C)
    _segment_sums(term, od_path, total, C)
    # total is in [1, paths of the OD]: the maximum contributes exactly 1.
    ops.log_lanes(total.reshape(W * C), log_total.reshape(W * C), scratch, W * C)
    for w in range(W):
        for j in range(C):
            peak[w, j] += log_total[w, j]
            total[w, j] = 1.0 / total[w, j]
    for p in range(P):
        w = path_od[p]
        for j in range(n):
            up = do_update[j] > 0.0
            ls_new = x[p, j] - peak[w, j]
            share = term[p, j] * total[w, j] if ls_new > _LOG_SHARE_ZERO else 0.0
            lsn_c[p, j] = ls_new if up else lss_c[p, j]
            shn_c[p, j] = share if up else shs_c[p, j]


@njit(cache=True, inline="always")
def _segment_sums(src, starts, out, n):
    """``out[r] = Σ src[starts[r]:starts[r + 1]]`` per lane, for non-empty segments."""
    for r in range(starts.shape[0] - 1):
        a, b = starts[r], starts[r + 1]
        for j in range(n):
            out[r, j] = src[a, j]
        for k in range(a + 1, b):
            for j in range(n):
                out[r, j] += src[k, j]


@njit(cache=True, error_model="numpy", inline="always")
def _path_latency(link_lat, path_link_start, path_links, path_lat, n):
    """Paper eq. 5: path latency = sum of its links' latencies (each the sum of its cells')."""
    for p in range(path_link_start.shape[0] - 1):
        a, b = path_link_start[p], path_link_start[p + 1]
        for j in range(n):
            path_lat[p, j] = link_lat[path_links[a], j]
        for k in range(a + 1, b):
            li = path_links[k]
            for j in range(n):
                path_lat[p, j] += link_lat[li, j]


# -------------------------------------------------------------------------------- kernel


def block_lanes(M: int, E: int, P: int, TE: int, K: int, L: int, n_olegs: int, T: int, W: int,
                R: int, max_in: int, max_out: int, max_t: int) -> int:
    """The widest lane block for a network of these sizes: LANES, or fewer (at least
    MIN_LANES) so that a block's work arrays stay near BLOCK_BYTES."""
    rows = (4 * M + 6 * E + 8 * P + 2 * TE + 13 * K + 4 * (L + n_olegs) + T + 6 * L + 4 * W + 4 * R
            + 6 * max_in + 4 * max_out + 2 * max_t + 16)
    return min(LANES, max(MIN_LANES, BLOCK_BYTES // (8 * rows)))



@njit(cache=True, error_model="numpy", fastmath={"contract"})
def simulate_kernel(
    x, q, ls, sh, stuck, tstep, dscale, headway, n_steps, record_cells,
    dt, is_ctm, horizon, update_every, mu, has_class, same_weights, demand, od_f, cell_f, link_f,
    idx_flat, idx_off, sizes, max_lanes,
    x_new, q_new, ls_new, sh_new, stuck_new, totals, dest_totals, metrics, dest_metrics,
    headway_applied, cell_out, link_out, path_lat_out, ls_trace,
):
    """``n_steps`` steps for every state (module docstring). Batch-last arrays: ``x`` (2, M, B),
    ``q`` (2, E, B), ``ls`` and ``sh`` (2, P, B), ``stuck`` (L, B).

    ``headway`` is (H, B or 1, L): H = 1 holds it for all steps, H = n_steps gives each step
    its own; a batch axis of 1 applies it to every state. ``idx_flat``/``idx_off`` pack the
    index arrays named in INDEX_NAMES; ``sizes`` = (R destinations; most legs, outgoing links
    and turns at one node); ``max_lanes`` is the widest lane block (:func:`block_lanes`).

    Outputs: the final state; ``totals`` (6, B) and ``dest_totals`` (2, R, B) summed over the
    steps; ``metrics`` (Rm, 6, B), ``dest_metrics`` (Rm, 2, R, B) and ``headway_applied``
    (Rm, L, B) with Rm = n_steps or 1 (the last step); ``cell_out`` (Rc, 6, K, B),
    ``link_out`` (Rc, 3, L, B), ``path_lat_out`` (Rc, P, B) with Rc = n_steps if
    ``record_cells`` else 1; with ``record_cells``, ``ls_trace`` (n_steps, 2, P, B), the log
    shares that each step's demand used.
    """
    idx = [idx_flat[idx_off[i]:idx_off[i + 1]] for i in range(idx_off.shape[0] - 1)]
    cell_link, cell_slot, link_cell, link_ld = (
        idx[I_CELL_LINK], idx[I_CELL_SLOT], idx[I_LINK_CELL], idx[I_LINK_LD])
    link_ctrl, ld_dest, ld_exits, ld_te = (
        idx[I_LINK_CTRL], idx[I_LD_DEST], idx[I_LD_EXITS], idx[I_LD_TE])
    te_turn, te_src, te_dst = idx[I_TE_TURN], idx[I_TE_SRC], idx[I_TE_DST]
    entry_od, entry_slot, entry_dest = idx[I_ENTRY_OD], idx[I_ENTRY_SLOT], idx[I_ENTRY_DEST]
    oleg_link, oleg_entry = idx[I_OLEG_LINK], idx[I_OLEG_ENTRY]
    node_leg, node_legs, node_out, node_out_cell, node_turn, node_merges = (
        idx[I_NODE_LEG], idx[I_NODE_LEGS], idx[I_NODE_OUT], idx[I_NODE_OUT_CELL],
        idx[I_NODE_TURN], idx[I_NODE_MERGES])
    turn_in, turn_out = idx[I_TURN_IN], idx[I_TURN_OUT]
    od_path, path_od = idx[I_OD_PATH], idx[I_PATH_OD]
    path_link_start, path_links = idx[I_PATH_LINK], idx[I_PATH_LINKS]
    B = x.shape[2]
    M = x.shape[1]
    E = q.shape[1]
    P = ls.shape[1]
    K = cell_f.shape[1]
    L = link_f.shape[1]
    W = demand.shape[1]
    TE = te_turn.shape[0]
    n_olegs = oleg_link.shape[0]
    T = idx[I_TURN_LEG].shape[0]
    N = node_leg.shape[0] - 1
    R, max_in, max_out, max_t = sizes[0], sizes[1], sizes[2], sizes[3]
    Lg = L + n_olegs
    C = max(min(B, max_lanes), 1)
    hw = np.empty((L, C))
    agg = np.empty((2, K, C))  # vehicles per cell and class at the start of the step
    cell_o = np.zeros((6, K, C))
    send = np.empty((K, C))
    receive = np.empty((K, C))
    inv_veh = np.empty((K, C))
    move = np.empty((K, C))
    xs = np.empty((2, M, C))
    xn = np.empty((2, M, C))
    qs = np.empty((2, E, C))
    qn = np.empty((2, E, C))
    lss = np.zeros((2, P, C))
    lsn = np.zeros((2, P, C))
    shs = np.zeros((2, P, C))
    shn = np.zeros((2, P, C))
    stk = np.empty((L, C))
    split = np.zeros((2, TE, C))
    eshare = np.zeros((2, E, C))
    share = np.zeros((P, C))
    log_tmp = np.zeros((P, C))
    flat_scratch = np.zeros(max(P, W) * C)
    peak = np.zeros((W, C))
    total = np.zeros((W, C))
    log_total = np.zeros((W, C))
    path_lat = np.zeros((P, C))
    link_lat = np.zeros((L, C))
    leg_send = np.empty((Lg, C))
    leg_prio = np.empty((Lg, C))
    leg_ratio = np.empty((Lg, C))
    leg_acc = np.empty((Lg, C))
    turn_send = np.empty((T, C))
    n_turn = np.zeros((max_t, C))
    n_work = np.empty((2 * max_in + 3 * max_out + max_t + 2, C))
    link_veh = np.empty((3, L, C))
    dest_step = np.empty((2, R, C))
    dest_sum = np.empty((2, R, C))
    base = np.empty((W, C))
    per_lane = np.empty((6, C))
    sum_lane = np.empty((6, C))
    scale_lane = np.empty(C)
    t_lane = np.empty(C, np.int64)
    do_update = np.empty(C)
    row = np.empty(C)
    inv_dt = 1.0 / dt
    # With one class absent the hot loops run over the other class only (c1); the absent
    # class's rows keep their loaded values (zero: checked by the caller).
    both = has_class[0] and has_class[1]
    c1 = 0 if (has_class[0] and not has_class[1]) else 1
    entered, exited = per_lane[M_IN], per_lane[M_OUT]
    in_network, queued, density_sum = per_lane[M_NET], per_lane[M_QUEUE], per_lane[M_DSUM]
    for b0 in range(0, B, C):
        n = min(C, B - b0)
        # Unsigned batch offsets: numba then skips its negative-index wraparound, which
        # would otherwise keep these loops from vectorising.
        off = np.uint64(b0)
        for c in range(2):
            for s in range(M):
                for j in range(n):
                    xs[c, s, j] = x[c, s, off + np.uint64(j)]
            for e in range(E):
                for j in range(n):
                    qs[c, e, j] = q[c, e, off + np.uint64(j)]
            for p in range(P):
                for j in range(n):
                    lss[c, p, j] = ls[c, p, off + np.uint64(j)]
                    shs[c, p, j] = sh[c, p, off + np.uint64(j)]
        if not both:
            c0 = 1 - c1
            _copy(xs[c0], xn[c0], n)
            _copy(qs[c0], qn[c0], n)
        for li in range(L):
            for j in range(n):
                stk[li, j] = stuck[li, off + np.uint64(j)]
        for j in range(n):
            bj = off + np.uint64(j)
            t_lane[j] = tstep[bj]
            scale_lane[j] = dscale[bj] * dt
        _fill(sum_lane, 0.0, n)
        _fill(dest_sum[0], 0.0, n)
        _fill(dest_sum[1], 0.0, n)
        # Cell aggregates of the loaded state; later steps reuse the previous step's end.
        for c in range(2):
            for k in range(K):
                for j in range(n):
                    agg[c, k, j] = 0.0
                for s in range(cell_slot[k], cell_slot[k + 1]):
                    for j in range(n):
                        agg[c, k, j] += xs[c, s, j]
        same = _same_classes(shs, has_class, mu, n)
        _route_weights(shs, has_class, same, same_weights, od_f, idx, split, eshare, row, n)
        for i in range(n_steps):
            if i < headway.shape[0]:
                hrow = headway[i]
                for li in range(L):
                    lo, hi, human = link_f[L_HMIN, li], link_f[L_HMAX, li], link_f[L_HH, li]
                    if link_ctrl[li] == 0:
                        hw[li, :n] = human
                    elif hrow.shape[0] == 1:  # one headway for the whole batch
                        hw[li, :n] = _min(_max(hrow[0, li], lo), hi)
                    else:
                        for j in range(n):
                            hw[li, j] = _min(_max(hrow[off + np.uint64(j), li], lo), hi)
            # 2. Cells: eqs. 1, 3, 4; sending and receiving [veh per step]. The latency is
            # only needed by a route-choice update, a recorded step and the last step.
            any_update = 0
            for j in range(n):
                u = (t_lane[j] + 1) % update_every == 0
                do_update[j] = 1.0 if u else 0.0
                any_update += u
            last_step = i == n_steps - 1
            need_lat = any_update > 0 or record_cells or last_step
            for k in range(K):
                length = cell_f[C_LEN, k]
                v = cell_f[C_V, k]
                jam = cell_f[C_JAM, k]
                lanes = cell_f[C_LANES, k]
                human_h = cell_f[C_HH, k]
                nc_max = cell_f[C_NCMAX, k]
                alpha0 = cell_f[C_ALPHA0, k]
                max_lat = cell_f[C_MAXLAT, k]
                link = cell_link[k]
                free_time = length / v
                inv_length = 1.0 / length
                # One loop computes eq. 1 and 3 as calls: critical_density_vpm and
                # fundamental_flow_vps are compiled on their own, without the kernel's
                # contraction of products and sums into fused operations, so that every state
                # gets the same rounding as a call from Python.
                for j in range(n):
                    veh = agg[0, k, j] + agg[1, k, j]
                    occupied = veh > _TINY
                    iv = 1.0 / veh if occupied else 0.0
                    density = veh * inv_length
                    alpha = agg[0, k, j] * iv if occupied else alpha0
                    crit = _min(critical_density_vpm(lanes, alpha, hw[link, j], human_h), nc_max)
                    flow = fundamental_flow_vps(density, crit, jam, v)
                    if need_lat:
                        cell_o[O_LAT, k, j] = latency_given_flow_s(veh, density, crit, flow,
                                                                   free_time, max_lat)
                    cell_o[O_NC, k, j] = crit
                    inv_veh[k, j] = iv
                    send[k, j] = _min(flow * dt, veh)
                    receive[k, j] = _max(jam - density, 0.0) * length
                if is_ctm:
                    for j in range(n):
                        veh = agg[0, k, j] + agg[1, k, j]
                        density = veh * inv_length
                        crit = cell_o[O_NC, k, j]
                        cap = v * crit
                        send[k, j] = _min(_min(v * density, cap) * dt, veh)
                        wave = cap / (jam - crit)
                        receive[k, j] = _min(_min(cap, wave * _max(jam - density, 0.0)) * dt,
                                             receive[k, j])
            # 3. New demand joins the origin queues. Both classes go through the same loops
            # (an absent class adds zeros): one loop instead of two where it is cheap.
            for w in range(W):
                for j in range(n):
                    base[w, j] = demand[_min(t_lane[j], horizon), w] * scale_lane[j]
            entered[:n] = 0.0
            _fill(dest_step[0], 0.0, n)
            _fill(dest_step[1], 0.0, n)
            for e in range(E):
                w = entry_od[e]
                d = entry_dest[e]
                if both:
                    cs0, cs1 = od_f[0, w], od_f[1, w]
                    for j in range(n):
                        a0 = base[w, j] * cs0 * eshare[0, e, j]
                        a1 = base[w, j] * cs1 * eshare[1, e, j]
                        entered[j] += a0 + a1
                        dest_step[0, d, j] += a0 + a1
                        qn[0, e, j] = qs[0, e, j] + a0
                        qn[1, e, j] = qs[1, e, j] + a1
                else:
                    cs = od_f[c1, w]
                    for j in range(n):
                        a1 = base[w, j] * cs * eshare[c1, e, j]
                        entered[j] += a1
                        dest_step[0, d, j] += a1
                        qn[c1, e, j] = qs[c1, e, j] + a1
            # 4. Legs: sending, priority (capacity), vehicles bound for each turn.
            for li in range(L):
                k = link_cell[li + 1] - 1
                v = cell_f[C_V, k]
                for j in range(n):
                    leg_send[li, j] = send[k, j]
                    leg_prio[li, j] = v * cell_o[O_NC, k, j]
                    leg_ratio[li, j] = send[k, j] * inv_veh[k, j]
                    leg_acc[li, j] = 1.0  # links that no path uses send nothing
            for o in range(n_olegs):
                k = link_cell[oleg_link[o]]
                v = cell_f[C_V, k]
                for j in range(n):
                    row[j] = 0.0
                for e in range(oleg_entry[o], oleg_entry[o + 1]):
                    if both:
                        for j in range(n):
                            row[j] += qn[0, e, j] + qn[1, e, j]
                    else:
                        for j in range(n):
                            row[j] += qn[c1, e, j]
                for j in range(n):
                    leg_send[L + o, j] = row[j]
                    leg_prio[L + o, j] = v * cell_o[O_NC, k, j]
                    leg_ratio[L + o, j] = 1.0
                    leg_acc[L + o, j] = 1.0
            _fill(turn_send, 0.0, n)
            for te in range(TE):
                t = te_turn[te]
                s = te_src[te]
                if both:
                    for j in range(n):
                        turn_send[t, j] += (xs[0, s, j] * split[0, te, j]
                                            + xs[1, s, j] * split[1, te, j])
                else:
                    for j in range(n):
                        turn_send[t, j] += xs[c1, s, j] * split[c1, te, j]
            # 5. Node model at every node.
            for nd in range(N):
                a, b = node_leg[nd], node_leg[nd + 1]
                c0 = node_out[nd]
                n_o = node_out[nd + 1] - c0
                if a == b or n_o == 0:  # no outgoing link: every leg ends at a destination
                    continue
                t0 = node_turn[nd]
                n_t = node_turn[nd + 1] - t0
                legs = node_legs[a:b]
                outs = node_out_cell[c0:c0 + n_o]
                if node_merges[nd] == 0:
                    # No outgoing link has two legs: the legs do not interact, and the model
                    # reduces to a_i = min(1, min_j R_j / S_ij) (FIFO diverges).
                    for t in range(t0, t0 + n_t):
                        leg = legs[turn_in[t]]
                        r = outs[turn_out[t]]
                        if leg >= L:  # an origin leg: one turn, all of its queue
                            for j in range(n):
                                st = leg_send[leg, j]
                                lim = receive[r, j] / st if st > 0.0 else 1.0
                                leg_acc[leg, j] = _min(leg_acc[leg, j], lim)
                        else:
                            for j in range(n):
                                st = turn_send[t, j] * leg_ratio[leg, j]
                                lim = receive[r, j] / st if st > 0.0 else 1.0
                                leg_acc[leg, j] = _min(leg_acc[leg, j], lim)
                    continue
                for t in range(t0, t0 + n_t):
                    leg = legs[turn_in[t]]
                    if leg >= L:  # an origin leg: one turn, all of its queue
                        for j in range(n):
                            n_turn[t - t0, j] = leg_send[leg, j]
                    else:
                        for j in range(n):
                            n_turn[t - t0, j] = turn_send[t, j] * leg_ratio[leg, j]
                node_model_lanes(b - a, n_o, n_t, legs, outs, turn_in, turn_out, t0, leg_send,
                                 n_turn, receive, leg_prio, leg_acc, n_work, n)
            # 6. Vehicles move (eq. 2). The fraction of its vehicles that each cell sends:
            # inside a link min(S_k, R_k+1) / N_k, at a link's end (S / N) a.
            cell_flow = cell_o[O_FLOW]
            for li in range(L):
                first, last = link_cell[li], link_cell[li + 1] - 1
                for k in range(first, last):
                    for j in range(n):
                        f = _min(send[k, j], receive[k + 1, j])
                        cell_flow[k, j] = f * inv_dt
                        move[k, j] = f * inv_veh[k, j]
                for j in range(n):
                    cell_flow[last, j] = send[last, j] * leg_acc[li, j] * inv_dt
                    move[last, j] = leg_ratio[li, j] * leg_acc[li, j]
            # Every slot's outflow first, then the inflows in a fixed order (cell to cell inside
            # links, turns and exits, origins).
            for li in range(L):
                nd_l = link_ld[li + 1] - link_ld[li]
                for k in range(link_cell[li], link_cell[li + 1]):
                    for s in range(cell_slot[k], cell_slot[k] + nd_l):
                        if both:
                            for j in range(n):
                                xn[0, s, j] = xs[0, s, j] - xs[0, s, j] * move[k, j]
                                xn[1, s, j] = xs[1, s, j] - xs[1, s, j] * move[k, j]
                        else:
                            for j in range(n):
                                xn[c1, s, j] = xs[c1, s, j] - xs[c1, s, j] * move[k, j]
            exited[:n] = 0.0
            for li in range(L):
                first, last = link_cell[li], link_cell[li + 1] - 1
                nd_l = link_ld[li + 1] - link_ld[li]
                for k in range(first, last):
                    for s in range(cell_slot[k], cell_slot[k] + nd_l):
                        if both:
                            for j in range(n):
                                xn[0, s + nd_l, j] += xs[0, s, j] * move[k, j]
                                xn[1, s + nd_l, j] += xs[1, s, j] * move[k, j]
                        else:
                            for j in range(n):
                                xn[c1, s + nd_l, j] += xs[c1, s, j] * move[k, j]
                g0 = link_ld[li]
                s0 = cell_slot[last]
                for r in range(nd_l):
                    g = g0 + r
                    s = s0 + r
                    if ld_exits[g]:
                        d = ld_dest[g]
                        if both:
                            for j in range(n):
                                out = xs[0, s, j] * move[last, j] + xs[1, s, j] * move[last, j]
                                exited[j] += out
                                dest_step[1, d, j] += out
                        else:
                            for j in range(n):
                                out = xs[c1, s, j] * move[last, j]
                                exited[j] += out
                                dest_step[1, d, j] += out
                        continue
                    for te in range(ld_te[g], ld_te[g + 1]):
                        dst = te_dst[te]
                        if both:
                            for j in range(n):
                                xn[0, dst, j] += (xs[0, s, j] * move[last, j]) * split[0, te, j]
                                xn[1, dst, j] += (xs[1, s, j] * move[last, j]) * split[1, te, j]
                        else:
                            for j in range(n):
                                xn[c1, dst, j] += ((xs[c1, s, j] * move[last, j])
                                                   * split[c1, te, j])
            queued[:n] = 0.0
            for o in range(n_olegs):
                for e in range(oleg_entry[o], oleg_entry[o + 1]):
                    dst = entry_slot[e]
                    if both:
                        for j in range(n):
                            acc = leg_acc[L + o, j]
                            out0 = qn[0, e, j] * acc
                            out1 = qn[1, e, j] * acc
                            left0 = qn[0, e, j] - out0
                            left1 = qn[1, e, j] - out1
                            qn[0, e, j] = left0
                            qn[1, e, j] = left1
                            queued[j] += left0 + left1
                            xn[0, dst, j] += out0
                            xn[1, dst, j] += out1
                    else:
                        for j in range(n):
                            out1 = qn[c1, e, j] * leg_acc[L + o, j]
                            left1 = qn[c1, e, j] - out1
                            qn[c1, e, j] = left1
                            queued[j] += left1
                            xn[c1, dst, j] += out1
            # End of the step. Stuck time, from the vehicles at the start of the step.
            for li in range(L):
                first, last = link_cell[li], link_cell[li + 1] - 1
                for j in range(n):
                    row[j] = agg[0, first, j] + agg[1, first, j]
                for k in range(first + 1, last + 1):
                    for j in range(n):
                        row[j] += agg[0, k, j] + agg[1, k, j]
                for j in range(n):
                    sent = send[last, j] * leg_acc[li, j]
                    stuck_now = row[j] > _STUCK_MIN_VEH and sent < _STUCK_MAX_SENT_VEH
                    stk[li, j] = stk[li, j] + dt if stuck_now else 0.0
            # Cell aggregates of the new state, vehicles in the network, eq. 8's density sum.
            in_network[:n] = 0.0
            density_sum[:n] = 0.0
            for k in range(K):
                s0, s1 = cell_slot[k], cell_slot[k + 1]
                inv_len = cell_f[C_INVLINK, k]
                if s1 == s0:
                    for j in range(n):
                        agg[0, k, j] = 0.0
                        agg[1, k, j] = 0.0
                    continue
                if both:
                    for j in range(n):
                        agg[0, k, j] = xn[0, s0, j]
                        agg[1, k, j] = xn[1, s0, j]
                    for s in range(s0 + 1, s1):
                        for j in range(n):
                            agg[0, k, j] += xn[0, s, j]
                            agg[1, k, j] += xn[1, s, j]
                    for j in range(n):
                        tot = agg[0, k, j] + agg[1, k, j]
                        in_network[j] += tot
                        density_sum[j] += tot * inv_len
                else:  # the absent class's row stays as loaded (zero)
                    for j in range(n):
                        agg[c1, k, j] = xn[c1, s0, j]
                    for s in range(s0 + 1, s1):
                        for j in range(n):
                            agg[c1, k, j] += xn[c1, s, j]
                    for j in range(n):
                        in_network[j] += agg[c1, k, j]
                        density_sum[j] += agg[c1, k, j] * inv_len
            for j in range(n):
                per_lane[M_TTT, j] = (in_network[j] + queued[j]) * dt
            for r in range(6):
                for j in range(n):
                    sum_lane[r, j] += per_lane[r, j]
            for c in range(2):
                for d in range(R):
                    for j in range(n):
                        dest_sum[c, d, j] += dest_step[c, d, j]
            # 7. Route choice (eqs. 5-7), every update_every steps.
            if need_lat:
                # A link's latency: the sum of its cells' (eq. 4); all lanes, see _route_update.
                _segment_sums(cell_o[O_LAT], link_cell, link_lat, C)
            if record_cells or last_step:
                _path_latency(link_lat, path_link_start, path_links, path_lat, n)
            if any_update > 0:
                same = _same_classes(lss, has_class, mu, n)
                for c in range(2):
                    if not has_class[c]:
                        _copy(lss[c], lsn[c], n)
                        _copy(shs[c], shn[c], n)
                        continue
                    if same and c == 1:  # the same inputs: the same numbers
                        _copy(lsn[0], lsn[1], n)
                        _copy(shn[0], shn[1], n)
                        continue
                    _route_update(lss[c], lsn[c], shs[c], shn[c], link_lat, path_link_start,
                                  path_links, mu[c] * update_every, od_path, path_od,
                                  do_update, log_tmp, share, peak, total, log_total,
                                  flat_scratch, n)
            else:
                for c in range(2):
                    _copy(lss[c], lsn[c], n)
                    _copy(shs[c], shn[c], n)
            # Record the step.
            for k in range(K):
                for j in range(n):
                    cell_o[O_AV, k, j] = agg[0, k, j]
                    cell_o[O_HU, k, j] = agg[1, k, j]
                    cell_o[O_RHO, k, j] = (agg[0, k, j] + agg[1, k, j]) / cell_f[C_LEN, k]
            rec = i if metrics.shape[0] > 1 else 0
            if rec == i or last_step:
                for r in range(6):
                    for j in range(n):
                        metrics[rec, r, off + np.uint64(j)] = per_lane[r, j]
                for c in range(2):
                    for d in range(R):
                        for j in range(n):
                            dest_metrics[rec, c, d, off + np.uint64(j)] = dest_step[c, d, j]
                for li in range(L):
                    for j in range(n):
                        headway_applied[rec, li, off + np.uint64(j)] = hw[li, j]
            rec = i if record_cells else 0
            if record_cells or last_step:
                _segment_sums(agg[0], link_cell, link_veh[K_AV], n)
                _segment_sums(agg[1], link_cell, link_veh[K_HU], n)
                _copy(stk, link_veh[K_STUCK], n)
                for r in range(6):
                    for k in range(K):
                        for j in range(n):
                            cell_out[rec, r, k, off + np.uint64(j)] = cell_o[r, k, j]
                for r in range(3):
                    for li in range(L):
                        for j in range(n):
                            link_out[rec, r, li, off + np.uint64(j)] = link_veh[r, li, j]
                for p in range(P):
                    for j in range(n):
                        path_lat_out[rec, p, off + np.uint64(j)] = path_lat[p, j]
            if record_cells:
                for c in range(2):
                    for p in range(P):
                        for j in range(n):
                            ls_trace[i, c, p, off + np.uint64(j)] = lss[c, p, j]
            xs, xn = xn, xs
            qs, qn = qn, qs
            lss, lsn = lsn, lss
            shs, shn = shn, shs
            for j in range(n):
                t_lane[j] += 1
            if any_update > 0 and not last_step:
                # ``same`` still holds: equal inputs gave equal new shares.
                _route_weights(shs, has_class, same, same_weights, od_f, idx, split, eshare, row,
                               n)
        # Store the block's state after the last step (now in xs, qs, lss, shs) and its totals.
        for c in range(2):
            for s in range(M):
                for j in range(n):
                    x_new[c, s, off + np.uint64(j)] = xs[c, s, j]
            for e in range(E):
                for j in range(n):
                    q_new[c, e, off + np.uint64(j)] = qs[c, e, j]
            for p in range(P):
                for j in range(n):
                    ls_new[c, p, off + np.uint64(j)] = lss[c, p, j]
                    sh_new[c, p, off + np.uint64(j)] = shs[c, p, j]
        for li in range(L):
            for j in range(n):
                stuck_new[li, off + np.uint64(j)] = stk[li, j]
        for r in range(6):
            for j in range(n):
                totals[r, off + np.uint64(j)] = sum_lane[r, j]
        for c in range(2):
            for d in range(R):
                for j in range(n):
                    dest_totals[c, d, off + np.uint64(j)] = dest_sum[c, d, j]
