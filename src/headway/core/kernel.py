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
5. Node model [Tampère et al. 2011, :mod:`headway.core.node_model`] at every node: acceptance
   a_i per incoming leg (links and origin legs; an origin leg is all the origin entries that
   feed one first link, with that link's capacity as priority, so entries into the same link
   share its acceptance). At a node where no outgoing link has two legs, the model reduces to
   the FIFO diverge ``a_i = min(1, min_j R_j / S_ij)``, computed directly. Inside a link, cell
   k sends ``min(S_k, R_{k+1})``.
6. Vehicles move [eq. 2]: every slot of leg i sends ``x (S_i / N_i) a_i`` per class, split over
   its turn entries by its class's split ratios, except the slots at their destination, which
   send ``x S_i / N_i`` to the sink (the sink is not behind the turns' FIFO); origin entries
   send ``queue × a``.
7. Route choice [eqs. 5-7], at the end of every ``update_every``-th step: path latency = sum
   of its links' latencies (each the sum of its cells'), and per OD and class
   ``log x_p <- log x_p - k mu l_p - logsumexp``, with k = ``update_every`` (the exponent of
   k steps of the paper's per-step update, taken at once); the shares themselves are kept in
   the state beside the log shares. The node split ratios follow the shares:
   ``split[c, (l, d) -> j] = W[c, l -> j, d] / Σ_j' W[c, l -> j', d]`` with
   ``W[c, l -> j, d] = Σ_{paths p of d using l then j} ω[c, w(p)] share[c, p]``.

Most loops over a block's lanes write one row each, also where one loop could compute two:
at B = 1024 the fused loops that wrote two or three rows took up to twice as long. The cell
loop of step 2 is the exception: split, it was slower (docs/benchmarks.md, "loops that write
one row").

A class absent from the scenario (no demand and no initial vehicles) is skipped: its log
shares are not updated (they route no one) and its vehicles and queues (zero) are not touched.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from headway.core import layout as lay
from headway.core.equations import (
    critical_density_link_vpm,
    fundamental_flow_vps,
    latency_given_flow_s,
)
from headway.core.node_model import node_model_lanes
from headway.core.ops import (
    copy_lanes,
    fill_lanes,
    index_array,
    load_lanes,
    maximum,
    minimum,
    row_sum_lanes,
    segment_sums_lanes,
    store_lanes,
    unowned,
)
from headway.core.route_choice import path_latency, route_update, route_weights, same_classes
from headway.core.step_parts import (
    demand_into_queues,
    index_arrays,
    stuck_time,
    unpack_constants,
    work_block,
)

__all__ = ["simulate_kernel"]

_TINY = 1e-12


# One function (exempt from the 100-line rule, docs/architecture.md): numba compiles it and the
# functions it inlines as one unit, so its lane loops vectorise and a block stays in cache.
@njit(cache=True, error_model="numpy", fastmath={"contract"})
def simulate_kernel(
    x, q, ls, sh, stuck, tstep, dscale, headway, n_steps, record_cells, lanes_tag, max_lanes,
    fpar, ipar, demand, work,
    x_new, q_new, ls_new, sh_new, stuck_new, totals, dest_totals, metrics, dest_metrics,
    headway_applied, cell_out, link_out, path_lat_out, ls_trace,
):
    """``n_steps`` steps for every state (module docstring). Batch-last arrays: ``x`` (2, M, B),
    ``q`` (2, E, B), ``ls`` and ``sh`` (2, P, B), ``stuck`` (L, B).

    ``headway`` is (H, B or 1, L): H = 1 holds it for all steps, H = n_steps gives each step
    its own; a batch axis of 1 applies it to every state. The length of the tuple
    ``lanes_tag`` selects a compiled variant: 1 for one state (B = 1: every lane loop runs
    once, known at compile time; work arrays cut from the reused flat workspace ``work``,
    size :func:`headway.core.layout.work_size`), 2 for lane blocks of up to ``max_lanes``
    states (:func:`headway.core.layout.block_lanes`). ``fpar`` and ``ipar``: the scenario's
    constants (:func:`headway.core.step_parts.unpack_constants`).

    Outputs: the final state; ``totals`` (6, B), ``dest_totals`` (2, R, B) summed over the steps
    (or (6, 0), (2, 0, 0): not computed); ``metrics`` (Rm, 6, B), ``dest_metrics`` (Rm, 2, R, B),
    ``headway_applied`` (Rm, L, B), Rm = n_steps or 1 (the last step); ``cell_out`` (Rc, 6, K, B),
    ``link_out`` (Rc, 3 or 1 (stuck only: one cell per link), L, B), Rc = n_steps if
    ``record_cells`` else 1; ``path_lat_out`` (n_steps, P, B), ``ls_trace`` (n_steps, 2, P, B),
    the log shares of each step's demand (or (1, P, B), (0, ...): the last step's latency only).
    """
    single = len(lanes_tag) == 1
    # The arguments outlive the call: without their owners, the views made of them below and in
    # the inlined functions are not reference counted (ops.unowned).
    x, q, ls, sh, stuck = unowned(x), unowned(q), unowned(ls), unowned(sh), unowned(stuck)
    tstep, dscale, headway = unowned(tstep), unowned(dscale), unowned(headway)
    fpar, ipar, demand, work = unowned(fpar), unowned(ipar), unowned(demand), unowned(work)
    x_new, q_new, ls_new, sh_new = unowned(x_new), unowned(q_new), unowned(ls_new), unowned(sh_new)
    stuck_new, totals, dest_totals = unowned(stuck_new), unowned(totals), unowned(dest_totals)
    metrics, dest_metrics = unowned(metrics), unowned(dest_metrics)
    headway_applied, cell_out = unowned(headway_applied), unowned(cell_out)
    link_out, path_lat_out, ls_trace = unowned(link_out), unowned(path_lat_out), unowned(ls_trace)
    (dt, mu, od_f, cell_f, link_f, K, L, W, R, max_in, max_out, max_t, is_ctm, horizon,
     update_every, has_class, same_weights, fl, of) = unpack_constants(fpar, ipar)
    (cell_link, cell_slot, link_cell, link_ld, link_ctrl, ld_dest, ld_exits, ld_te, te_turn,
     te_src, te_dst, entry_od, entry_slot, entry_dest, oleg_link, oleg_entry, node_leg, node_legs,
     node_out, node_out_cell, node_turn, node_merges, turn_in, turn_out, od_path, path_od,
     path_link_start, path_links) = index_arrays(fl, of)
    B = x.shape[2]
    M = x.shape[1]
    E = q.shape[1]
    P = ls.shape[1]
    TE = te_turn.shape[0]
    n_olegs = oleg_link.shape[0]
    T = index_array(fl, of, lay.I_TURN_LEG).shape[0]
    N = node_leg.shape[0] - 1
    Lg = L + n_olegs
    C = 1 if single else max(min(B, max_lanes), 1)
    # Some loops run over every lane of a block, also those beyond a partial last block's n:
    # there they must read finite numbers, so those work arrays start at zero; in full blocks
    # every lane is written before it is read (and tested so at B = 1, where nothing is zeroed).
    partial = B % C != 0
    pos = 0
    hw, pos = work_block(work, pos, (L, C), single, False)
    # agg: vehicles per cell and class at the start of the step; link_sent: vehicles each link
    # sends in the step [veh].
    agg, pos = work_block(work, pos, (2, K, C), single, False)
    cell_o, pos = work_block(work, pos, (6, K, C), single, partial)
    send, pos = work_block(work, pos, (K, C), single, False)
    receive, pos = work_block(work, pos, (K, C), single, False)
    inv_veh, pos = work_block(work, pos, (K, C), single, False)
    move, pos = work_block(work, pos, (K, C), single, False)
    xs, pos = work_block(work, pos, (2, M, C), single, False)
    xn, pos = work_block(work, pos, (2, M, C), single, False)
    qb, pos = work_block(work, pos, (2, E, C), single, False)  # origin queues, in place
    lss, pos = work_block(work, pos, (2, P, C), single, partial)
    lsn, pos = work_block(work, pos, (2, P, C), single, partial)
    shs, pos = work_block(work, pos, (2, P, C), single, partial)
    shn, pos = work_block(work, pos, (2, P, C), single, partial)
    stk, pos = work_block(work, pos, (L, C), single, False)
    split, pos = work_block(work, pos, (2, TE, C), single, partial)
    eshare, pos = work_block(work, pos, (2, E, C), single, partial)
    share, pos = work_block(work, pos, (P, C), single, partial)
    log_tmp, pos = work_block(work, pos, (P, C), single, partial)
    flat_scratch, pos = work_block(work, pos, (max(P, W) * C,), single, partial)
    od_sums, pos = work_block(work, pos, (3, W, C), single, partial)  # route choice, per OD
    path_lat, pos = work_block(work, pos, (P, C), single, partial)
    link_lat, pos = work_block(work, pos, (L, C), single, partial)
    legs, pos = work_block(work, pos, (4, Lg, C), single, False)  # node model, per leg
    leg_send, leg_prio, leg_ratio, leg_acc = legs[0], legs[1], legs[2], legs[3]
    link_sent, pos = work_block(work, pos, (L, C), single, False)
    turn_send, pos = work_block(work, pos, (T, C), single, False)
    n_turn, pos = work_block(work, pos, (max_t, C), single, partial)
    n_work, pos = work_block(work, pos, (2 * max_in + 3 * max_out + max_t + 2, C), single, False)
    dest_step, pos = work_block(work, pos, (2, R, C), single, False)
    dest_sum, pos = work_block(work, pos, (2, R, C), single, False)
    base, pos = work_block(work, pos, (W, C), single, False)
    per_lane, pos = work_block(work, pos, (6, C), single, False)
    sum_lane, pos = work_block(work, pos, (6, C), single, False)
    scale_lane, pos = work_block(work, pos, (C,), single, False)
    t_lane_f, pos = work_block(work, pos, (C,), single, False)
    t_lane = t_lane_f.view(np.int64)
    do_update, pos = work_block(work, pos, (C,), single, False)
    row, pos = work_block(work, pos, (C,), single, False)
    if single and pos != work.shape[0]:
        raise ValueError("the workspace does not have layout.work_size(...) elements")
    inv_dt = 1.0 / dt
    # With one class absent the hot loops run over the other class only (c1); the absent
    # class's rows keep their loaded values (zero: checked by the caller).
    both = has_class[0] and has_class[1]
    c1 = 0 if (has_class[0] and not has_class[1]) else 1
    entered, exited = per_lane[lay.M_IN], per_lane[lay.M_OUT]
    in_network, queued = per_lane[lay.M_NET], per_lane[lay.M_QUEUE]
    density_sum = per_lane[lay.M_DSUM]
    want_totals = totals.shape[1] != 0  # else (6, 0): the caller does not return them
    rec_paths = ls_trace.shape[0] != 0  # the per-path series of every step (see the docstring)
    for b0 in range(0, B, C):
        n = 1 if single else min(C, B - b0)
        # Unsigned batch offsets: numba then skips its negative-index wraparound, which
        # would otherwise keep these loops from vectorising.
        off = np.uint64(b0)
        for c in range(2):
            load_lanes(x[c], xs[c], off, n)
            load_lanes(q[c], qb[c], off, n)
            load_lanes(ls[c], lss[c], off, n)
            load_lanes(sh[c], shs[c], off, n)
        if not both:
            c0 = 1 - c1
            copy_lanes(xs[c0], xn[c0], n)
        load_lanes(stuck, stk, off, n)
        for j in range(n):
            bj = off + np.uint64(j)
            t_lane[j] = tstep[bj]
            scale_lane[j] = dscale[bj] * dt
        fill_lanes(sum_lane, 0.0, n)
        fill_lanes(dest_sum[0], 0.0, n)
        fill_lanes(dest_sum[1], 0.0, n)
        # Cell aggregates of the loaded state, summed as at the end of a step; later steps
        # reuse the previous step's end.
        for c in range(2):
            for k in range(K):
                row_sum_lanes(xs[c], cell_slot[k], cell_slot[k + 1], agg[c, k], n)
        same = same_classes(shs, has_class, mu, n)
        route_weights(shs, has_class, same, same_weights, od_f, fl, of, split, eshare, row, True,
                      n)
        for i in range(n_steps):
            if i < headway.shape[0]:
                hrow = headway[i]
                for li in range(L):
                    lo, hi = link_f[lay.L_HMIN, li], link_f[lay.L_HMAX, li]
                    human = link_f[lay.L_HH, li]
                    if link_ctrl[li] == 0:
                        hw[li, :n] = human
                    elif hrow.shape[0] == 1:  # one headway for the whole batch
                        hw[li, :n] = minimum(maximum(hrow[0, li], lo), hi)
                    else:
                        for j in range(n):
                            hw[li, j] = minimum(maximum(hrow[off + np.uint64(j), li], lo), hi)
            # 2. Cells: eqs. 1, 3, 4; sending and receiving [veh per step]. The link latencies
            # are only summed for a route choice update, recorded path latencies, the last step.
            any_update = 0
            for j in range(n):
                u = (t_lane[j] + 1) % update_every == 0
                do_update[j] = 1.0 if u else 0.0
                any_update += u
            last_step = i == n_steps - 1
            need_lat = any_update > 0 or rec_paths or last_step
            for k in range(K):
                length = cell_f[lay.C_LEN, k]
                v = cell_f[lay.C_V, k]
                jam = cell_f[lay.C_JAM, k]
                lanes = cell_f[lay.C_LANES, k]
                human_h = cell_f[lay.C_HH, k]
                nc_max = cell_f[lay.C_NCMAX, k]
                alpha0 = cell_f[lay.C_ALPHA0, k]
                platoon = cell_f[lay.C_PLATOON, k]  # the link's capacity_model: 1 = "platoon"
                max_lat = cell_f[lay.C_MAXLAT, k]
                link = cell_link[k]
                free_time = length / v
                inv_length = 1.0 / length
                # One loop computes eq. 1 and 3 as calls: critical_density_link_vpm and
                # fundamental_flow_vps are compiled on their own, without the kernel's
                # contraction of products and sums into fused operations, so that every state
                # gets the same rounding as a call from Python.
                for j in range(n):
                    veh = agg[0, k, j] + agg[1, k, j]
                    occupied = veh > _TINY
                    iv = 1.0 / veh if occupied else 0.0
                    density = veh * inv_length
                    alpha = agg[0, k, j] * iv if occupied else alpha0
                    crit = minimum(critical_density_link_vpm(platoon, lanes, alpha, hw[link, j],
                                                             human_h), nc_max)
                    flow = fundamental_flow_vps(density, crit, jam, v)
                    # On every step: a branch here would keep the loop from vectorising.
                    cell_o[lay.O_LAT, k, j] = latency_given_flow_s(veh, density, crit, flow,
                                                               free_time, max_lat)
                    cell_o[lay.O_NC, k, j] = crit
                    inv_veh[k, j] = iv
                    send[k, j] = minimum(flow * dt, veh)
                    receive[k, j] = maximum(jam - density, 0.0) * length
                if is_ctm:
                    for j in range(n):
                        veh = agg[0, k, j] + agg[1, k, j]
                        density = veh * inv_length
                        crit = cell_o[lay.O_NC, k, j]
                        cap = v * crit
                        send[k, j] = minimum(minimum(v * density, cap) * dt, veh)
                        wave = cap / (jam - crit)
                        receive[k, j] = minimum(
                            minimum(cap, wave * maximum(jam - density, 0.0)) * dt, receive[k, j])
            # 3. New demand joins the origin queues.
            demand_into_queues(demand, t_lane, horizon, scale_lane, base, entry_od, entry_dest,
                               od_f, eshare, qb, entered, dest_step, both, c1, W, E, n)
            # 4. Legs: the share of its vehicles a link sends (its sending, and its priority,
            # are set below where the node model reads them), vehicles bound for each turn.
            for li in range(L):
                k = link_cell[li + 1] - 1
                for j in range(n):
                    leg_ratio[li, j] = send[k, j] * inv_veh[k, j]
                for j in range(n):
                    leg_acc[li, j] = 1.0  # links that no path uses send nothing
            for o in range(n_olegs):
                sent = leg_send[L + o]
                for j in range(n):
                    sent[j] = 0.0
                    leg_ratio[L + o, j] = 1.0
                    leg_acc[L + o, j] = 1.0
                for e in range(oleg_entry[o], oleg_entry[o + 1]):
                    if both:
                        for j in range(n):
                            sent[j] += qb[0, e, j] + qb[1, e, j]
                    else:
                        for j in range(n):
                            sent[j] += qb[c1, e, j]
            fill_lanes(turn_send, 0.0, n)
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
                                leg_acc[leg, j] = minimum(leg_acc[leg, j], lim)
                        else:
                            for j in range(n):
                                st = turn_send[t, j] * leg_ratio[leg, j]
                                lim = receive[r, j] / st if st > 0.0 else 1.0
                                leg_acc[leg, j] = minimum(leg_acc[leg, j], lim)
                    continue
                for leg in legs:  # sending (links) and priority (capacity) of the node's legs
                    k = link_cell[leg + 1] - 1 if leg < L else link_cell[oleg_link[leg - L]]
                    for j in range(n):  # an origin leg's sending: its queues, set above
                        leg_prio[leg, j] = cell_f[lay.C_V, k] * cell_o[lay.O_NC, k, j]
                        leg_send[leg, j] = send[k, j] if leg < L else leg_send[leg, j]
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
            # inside a link min(S_k, R_k+1) / N_k, at a link's end (S / N) a for the vehicles
            # that turn and S / N for those that leave at their destination: the node's sink
            # is not behind the FIFO of the turns (docs/model.md, "Node model"), so a full next
            # link does not hold back vehicles that have arrived.
            # Every slot's outflow (here) comes before the inflows (below, in a fixed order: cell
            # to cell inside links, turns and exits, origins).
            cell_flow = cell_o[lay.O_FLOW]
            for li in range(L):
                first, last = link_cell[li], link_cell[li + 1] - 1
                g0 = link_ld[li]
                nd_l = link_ld[li + 1] - g0
                for k in range(first, last):
                    for j in range(n):
                        f = minimum(send[k, j], receive[k + 1, j])
                        cell_flow[k, j] = f * inv_dt
                        move[k, j] = f * inv_veh[k, j]
                    mk = move[k]
                    for s in range(cell_slot[k], cell_slot[k] + nd_l):
                        if both:
                            for j in range(n):
                                xn[0, s, j] = xs[0, s, j] - xs[0, s, j] * mk[j]
                                xn[1, s, j] = xs[1, s, j] - xs[1, s, j] * mk[j]
                        else:
                            for j in range(n):
                                xn[c1, s, j] = xs[c1, s, j] - xs[c1, s, j] * mk[j]
                for j in range(n):
                    move[last, j] = leg_ratio[li, j] * leg_acc[li, j]
                    row[j] = 0.0
                # The link's exit sending E: with it the link sends a S + (1 - a) E. A slot at
                # its destination sends its link's S / N, the others (S / N) a.
                s0 = cell_slot[last]
                ratio, turning = leg_ratio[li], move[last]
                for r in range(nd_l):
                    s = s0 + r
                    exits = ld_exits[g0 + r] != 0
                    frac = ratio if exits else turning
                    if both:
                        if exits:
                            for j in range(n):
                                row[j] += (xs[0, s, j] + xs[1, s, j]) * ratio[j]
                        for c in range(2):
                            for j in range(n):
                                xn[c, s, j] = xs[c, s, j] - xs[c, s, j] * frac[j]
                    else:
                        if exits:
                            for j in range(n):
                                row[j] += xs[c1, s, j] * ratio[j]
                        for j in range(n):
                            xn[c1, s, j] = xs[c1, s, j] - xs[c1, s, j] * frac[j]
                for j in range(n):
                    a = leg_acc[li, j]
                    link_sent[li, j] = send[last, j] * a + row[j] * (1.0 - a)
                for j in range(n):
                    cell_flow[last, j] = link_sent[li, j] * inv_dt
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
                            ratio, arrived = leg_ratio[li], dest_step[1, d]
                            for j in range(n):
                                exited[j] += xs[0, s, j] * ratio[j] + xs[1, s, j] * ratio[j]
                            for j in range(n):
                                arrived[j] += xs[0, s, j] * ratio[j] + xs[1, s, j] * ratio[j]
                        else:
                            for j in range(n):
                                out = xs[c1, s, j] * leg_ratio[li, j]
                                exited[j] += out
                                dest_step[1, d, j] += out
                        continue
                    for te in range(ld_te[g], ld_te[g + 1]):
                        dst = te_dst[te]
                        if both:
                            for c in range(2):
                                for j in range(n):
                                    xn[c, dst, j] += (xs[c, s, j] * move[last, j]) * split[c, te, j]
                        else:
                            for j in range(n):
                                xn[c1, dst, j] += ((xs[c1, s, j] * move[last, j])
                                                   * split[c1, te, j])
            queued[:n] = 0.0
            for o in range(n_olegs):
                for e in range(oleg_entry[o], oleg_entry[o + 1]):
                    # A queue empty in every lane (most of them, most of the time) sends
                    # nothing: skipping it changes no number (queues are never negative).
                    waiting = 0
                    for j in range(n):
                        waiting += qb[0, e, j] + qb[1, e, j] != 0.0
                    if waiting == 0:
                        continue
                    dst = entry_slot[e]
                    if both:
                        for j in range(n):
                            acc = leg_acc[L + o, j]
                            out0 = qb[0, e, j] * acc
                            out1 = qb[1, e, j] * acc
                            left0 = qb[0, e, j] - out0
                            left1 = qb[1, e, j] - out1
                            qb[0, e, j] = left0
                            qb[1, e, j] = left1
                            queued[j] += left0 + left1
                            xn[0, dst, j] += out0
                            xn[1, dst, j] += out1
                    else:
                        for j in range(n):
                            out1 = qb[c1, e, j] * leg_acc[L + o, j]
                            left1 = qb[c1, e, j] - out1
                            qb[c1, e, j] = left1
                            queued[j] += left1
                            xn[c1, dst, j] += out1
            # End of the step. Stuck time, from the vehicles at the start of the step.
            stuck_time(agg, link_cell, link_sent, stk, row, dt, L, n)
            # Cell aggregates of the new state, vehicles in the network, eq. 8's density sum.
            in_network[:n] = 0.0
            density_sum[:n] = 0.0
            for k in range(K):
                s0, s1 = cell_slot[k], cell_slot[k + 1]
                if s1 == s0:  # no slots: its sums stay 0, as set at the call's start
                    continue
                inv_len = cell_f[lay.C_INVLINK, k]
                if both:
                    row_sum_lanes(xn[0], s0, s1, agg[0, k], n)
                    row_sum_lanes(xn[1], s0, s1, agg[1, k], n)
                    for j in range(n):
                        in_network[j] += agg[0, k, j] + agg[1, k, j]
                    for j in range(n):
                        density_sum[j] += (agg[0, k, j] + agg[1, k, j]) * inv_len
                else:  # the absent class's row stays as loaded (zero)
                    row_sum_lanes(xn[c1], s0, s1, agg[c1, k], n)
                    for j in range(n):
                        in_network[j] += agg[c1, k, j]
                        density_sum[j] += agg[c1, k, j] * inv_len
            for j in range(n):
                per_lane[lay.M_TTT, j] = (in_network[j] + queued[j]) * dt
            if want_totals:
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
                segment_sums_lanes(cell_o[lay.O_LAT], link_cell, link_lat, C)
            if rec_paths or last_step:
                path_latency(link_lat, path_link_start, path_links, path_lat, n)
            if any_update > 0:
                same = same_classes(lss, has_class, mu, n)
                for c in range(2):
                    if not has_class[c]:
                        copy_lanes(lss[c], lsn[c], n)
                        copy_lanes(shs[c], shn[c], n)
                        continue
                    if same and c == 1:  # the same inputs: the same numbers
                        copy_lanes(lsn[0], lsn[1], n)
                        copy_lanes(shn[0], shn[1], n)
                        continue
                    route_update(lss[c], lsn[c], shs[c], shn[c], link_lat, path_link_start,
                                  path_links, mu[c] * update_every, od_path, path_od,
                                  do_update, log_tmp, share, od_sums[0], od_sums[1], od_sums[2],
                                  flat_scratch, n)
            # Record the step.
            rec = i if metrics.shape[0] > 1 else 0
            if rec == i or last_step:
                store_lanes(per_lane, metrics[rec], off, n)
                store_lanes(dest_step[0], dest_metrics[rec, 0], off, n)
                store_lanes(dest_step[1], dest_metrics[rec, 1], off, n)
                store_lanes(hw, headway_applied[rec], off, n)
            rec = i if record_cells else 0
            if record_cells or last_step:
                # The vehicles and densities only where stored, written straight into the
                # outputs: no copy through a work array (docs/benchmarks.md).
                cells_rec, links_rec = cell_out[rec], link_out[rec]
                store_lanes(agg[0], cells_rec[lay.O_AV], off, n)
                store_lanes(agg[1], cells_rec[lay.O_HU], off, n)
                density_rec = cells_rec[lay.O_RHO]
                for k in range(K):
                    length = cell_f[lay.C_LEN, k]
                    for j in range(n):
                        density_rec[k, off + np.uint64(j)] = (agg[0, k, j] + agg[1, k, j]) / length
                for r in (lay.O_NC, lay.O_FLOW, lay.O_LAT):
                    store_lanes(cell_o[r], cells_rec[r], off, n)
                if links_rec.shape[0] == 3:  # else one cell per link: the cells' rows serve
                    segment_sums_lanes(agg[0], link_cell, links_rec[lay.K_AV], n, off)
                    segment_sums_lanes(agg[1], link_cell, links_rec[lay.K_HU], n, off)
                store_lanes(stk, links_rec[links_rec.shape[0] - 1], off, n)  # K_STUCK or 0
            if rec_paths or last_step:
                store_lanes(path_lat, path_lat_out[i if rec_paths else 0], off, n)
            if rec_paths:
                store_lanes(lss[0], ls_trace[i, 0], off, n)
                store_lanes(lss[1], ls_trace[i, 1], off, n)
            xs, xn = xn, xs
            if any_update > 0:  # else the shares are unchanged: lss and shs hold them
                lss, lsn = lsn, lss
                shs, shn = shn, shs
            for j in range(n):
                t_lane[j] += 1
            if any_update > 0 and not last_step:
                # ``same`` still holds: equal inputs gave equal new shares.
                route_weights(shs, has_class, same, same_weights, od_f, fl, of, split, eshare, row,
                              False, n)
        # Store the block's state after the last step (now in xs, qb, lss, shs) and its totals.
        for c in range(2):
            store_lanes(xs[c], x_new[c], off, n)
            store_lanes(qb[c], q_new[c], off, n)
            store_lanes(lss[c], ls_new[c], off, n)
            store_lanes(shs[c], sh_new[c], off, n)
        store_lanes(stk, stuck_new, off, n)
        if want_totals:
            store_lanes(sum_lane, totals, off, n)
            store_lanes(dest_sum[0], dest_totals[0], off, n)
            store_lanes(dest_sum[1], dest_totals[1], off, n)
