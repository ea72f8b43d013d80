"""The phases of one step of the kernel (:func:`headway.core.engine.kernel.simulate_kernel`,
docs/model.md "One step, in order"), inlined into it, on lane blocks as there: the headways (1), the
new demand (3), the legs' and turns' sending (4), the vehicles' moves (6: the links' outflows, then
the inflows of cells, turns and exits, then the origins'), the stuck time and the end-of-step sums.
Also the kernel's constants, index arrays and work arrays as named tuples. The cells (2) are in
:mod:`headway.core.engine.equations`, the node model (5) in :mod:`headway.core.engine.node_model`,
route choice (7) in :mod:`headway.core.engine.route_choice`.

Every phase writes its results into the work arrays of :class:`Work` (rows, lanes) for the
``n`` lanes of the block; ``both`` says whether both classes are present, else ``c1`` is the
one that is (the absent class's rows keep their loaded values, zero).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from headway.core.engine import layout as lay
from headway.core.engine.ops import carve, fill_lanes, index_array, maximum, minimum, row_sum_lanes

__all__ = [
    "Constants", "Index", "Work", "clip_headways", "demand_into_queues", "index_arrays",
    "leg_sending", "link_inflows", "link_outflows", "origin_inflows", "route_choice_due",
    "step_totals", "stuck_time", "turn_sending", "unpack_constants", "work_arrays", "work_block",
]

# A link holding more than _STUCK_MIN_VEH [veh] at the start of a step that sends fewer than
# _STUCK_MAX_SENT_VEH [veh] during it is stuck for that step (``stuck_s`` grows by dt).
_STUCK_MIN_VEH = 0.5
_STUCK_MAX_SENT_VEH = 1e-6

Constants = namedtuple("Constants", [
    "dt", "mu", "od_f", "cell_f", "link_f", "K", "L", "W", "R", "max_in", "max_out", "max_t",
    "is_ctm", "horizon", "update_every", "has_class", "same_weights", "index_flat",
    "index_offsets",
])
"""The scenario's constants (:func:`unpack_constants`): dt [s], mu (AV, human) [1/s], the
per-OD, per-cell and per-link tables (``layout.F_*``, ``C_*``, ``L_*`` rows), the sizes and
flags, and the packed index arrays."""

Index = lay.KernelIndex
"""The kernel's index arrays, named as :data:`headway.core.engine.layout.INDEX_NAMES` (the
:class:`headway.core.arrays.network.Network` attributes they are built from, docs/model.md)."""

Work = namedtuple("Work", [
    "hw", "agg", "cell_o", "send", "receive", "inv_veh", "move", "qb", "stk", "split",
    "eshare", "share", "log_tmp", "flat_scratch", "od_sums", "path_lat", "link_lat",
    "leg_send", "leg_prio", "leg_ratio", "leg_acc", "link_sent", "turn_send", "n_turn",
    "n_work", "dest_step", "dest_sum", "base", "per_lane", "sum_lane", "scale_lane", "t_lane",
    "do_update", "row",
])
"""The work arrays of a lane block (:func:`work_arrays`), (rows, lanes) unless said: ``hw``
the applied headway per link [m]; ``agg`` (2, K, .) vehicles per class and cell at the start
of the step [veh]; ``cell_o`` (6, K, .) the per-cell outputs (``layout.O_*``); ``send``,
``receive`` per cell [veh per step]; ``inv_veh`` 1 / vehicles per cell; ``move`` the share of
its vehicles each cell sends; ``qb`` (2, E, .) origin queues [veh]; ``stk`` stuck time per
link [s]; ``split`` (2, TE, .) node split ratios; ``eshare`` (2, E, .) origin entry shares;
``path_lat``, ``link_lat`` latencies [s]; ``leg_*`` the node model's per-leg sending [veh],
priority, sending ratio and acceptance; ``link_sent`` vehicles each link sends [veh];
``turn_send`` per turn [veh]; ``dest_step``, ``dest_sum`` (2, R, .) vehicles entered and
exited per destination in the step and summed [veh]; ``per_lane``, ``sum_lane`` (6, .) the
step's metrics (``layout.M_*``) and their sums; ``t_lane`` each lane's step (int64);
``do_update`` 1.0 where route choice updates at the end of the step; the rest scratch."""


@njit(cache=True, inline="always")
def unpack_constants(fpar, ipar):
    """The scenario's constants (:data:`Constants`) from the kernel's two packed arrays (few
    arguments: numba checks every argument's type on each call). ``fpar``: dt [s], mu (AV,
    human) [1/s], then the per-OD, per-cell and per-link tables row by row (``layout.F_*``);
    ``ipar``: the sizes and flags (``layout.P_*``), then the offsets of the index arrays of
    ``layout.INDEX_NAMES`` and the concatenated arrays."""
    K, L, W = ipar[lay.P_K], ipar[lay.P_L], ipar[lay.P_W]
    f0 = lay.F_HEADER
    od_f = carve(fpar, f0, (4, W))
    f0 += 4 * W
    cell_f = carve(fpar, f0, (lay.C_ROWS, K))
    f0 += lay.C_ROWS * K
    link_f = carve(fpar, f0, (lay.L_ROWS, L))
    head = lay.P_HEADER
    return Constants(
        fpar[lay.F_DT], fpar[lay.F_MU:lay.F_MU + 2], od_f, cell_f, link_f, K, L, W,
        ipar[lay.P_R], ipar[lay.P_MAX_IN], ipar[lay.P_MAX_OUT], ipar[lay.P_MAX_T],
        ipar[lay.P_CTM] != 0, ipar[lay.P_HORIZON], ipar[lay.P_UPDATE],
        ipar[lay.P_HAS_CLASS:lay.P_HAS_CLASS + 2] != 0, ipar[lay.P_SAME_WEIGHTS] != 0,
        ipar[head + lay.N_INDEX + 1:], ipar[head:head + lay.N_INDEX + 1],
    )


@njit(cache=True, inline="always")
def index_arrays(fl, of):
    """The kernel's index arrays (:data:`Index`), views of the packed integers (see
    :func:`unpack_constants`), in the order of ``layout.INDEX_NAMES``."""
    ia = index_array
    return Index(
        ia(fl, of, 0), ia(fl, of, 1), ia(fl, of, 2), ia(fl, of, 3), ia(fl, of, 4), ia(fl, of, 5),
        ia(fl, of, 6), ia(fl, of, 7), ia(fl, of, 8), ia(fl, of, 9), ia(fl, of, 10),
        ia(fl, of, 11), ia(fl, of, 12), ia(fl, of, 13), ia(fl, of, 14), ia(fl, of, 15),
        ia(fl, of, 16), ia(fl, of, 17), ia(fl, of, 18), ia(fl, of, 19), ia(fl, of, 20),
        ia(fl, of, 21), ia(fl, of, 22), ia(fl, of, 23), ia(fl, of, 24), ia(fl, of, 25),
        ia(fl, of, 26), ia(fl, of, 27), ia(fl, of, 28), ia(fl, of, 29), ia(fl, of, 30),
        ia(fl, of, 31), ia(fl, of, 32), ia(fl, of, 33),
    )


@njit(cache=True, error_model="numpy", inline="always")
def demand_into_queues(demand, t_lane, horizon, scale_lane, base, entry_od, entry_dest, od_f,
                       eshare, q, entered, dest_step, both, c1, W, E, n):
    """New demand joins the origin queues: OD w, class c, into entry (w, first link j) in
    proportion to the entry share ``eshare``; ``q +=`` that (in place), ``entered`` and the
    per-destination arrivals ``dest_step[0]`` [veh] set. Both classes go through the same loops
    (an absent class adds zeros): one loop instead of two where it is cheap. A step without
    demand in any lane of the block (after the loading window) skips the entries: adding its
    zeros would change no number."""
    active = 0
    for w in range(W):
        for j in range(n):
            v = demand[minimum(t_lane[j], horizon), w] * scale_lane[j]
            base[w, j] = v
            active += v != 0.0
    entered[:n] = 0.0
    fill_lanes(dest_step[0], 0.0, n)
    fill_lanes(dest_step[1], 0.0, n)
    if active == 0:
        return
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
                q[0, e, j] = q[0, e, j] + a0
                q[1, e, j] = q[1, e, j] + a1
        else:
            cs = od_f[c1, w]
            for j in range(n):
                a1 = base[w, j] * cs * eshare[c1, e, j]
                entered[j] += a1
                dest_step[0, d, j] += a1
                q[c1, e, j] = q[c1, e, j] + a1


@njit(cache=True, error_model="numpy", inline="always")
def leg_sending(ix, L, wk, both, c1, n):
    """Step 4, the legs: the share of its vehicles each link sends (``leg_ratio``: S / N of its
    last cell), acceptance 1 to start with (links that no path uses send nothing), and each
    origin leg's sending: the queues of its entries, with ratio 1. A link's sending and
    priority are set where the node model reads them."""
    link_first_cell, oleg_entry = ix.link_first_cell, ix.oleg_entry_start
    send, inv_veh, qb = wk.send, wk.inv_veh, wk.qb
    leg_send, leg_ratio, leg_acc = wk.leg_send, wk.leg_ratio, wk.leg_acc
    for li in range(L):
        k = link_first_cell[li + 1] - 1
        for j in range(n):
            leg_ratio[li, j] = send[k, j] * inv_veh[k, j]
        for j in range(n):
            leg_acc[li, j] = 1.0  # links that no path uses send nothing
    for o in range(ix.oleg_link.shape[0]):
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


@njit(cache=True, error_model="numpy", inline="always")
def turn_sending(ix, xs, split, turn_send, both, c1, n):
    """Step 4, the turns: each turn's sending share of its link, ``Σ_d x[c, (l, d)]
    split[c, (l, d) -> j]`` over its turn entries [veh] (times the link's ratio S / N where the
    node model reads it)."""
    te_turn, te_src = ix.te_turn, ix.te_src_slot
    fill_lanes(turn_send, 0.0, n)
    for te in range(te_turn.shape[0]):
        t = te_turn[te]
        s = te_src[te]
        if both:
            for j in range(n):
                turn_send[t, j] += (xs[0, s, j] * split[0, te, j]
                                    + xs[1, s, j] * split[1, te, j])
        else:
            for j in range(n):
                turn_send[t, j] += xs[c1, s, j] * split[c1, te, j]


@njit(cache=True, error_model="numpy", inline="always")
def link_outflows(ix, L, wk, xs, xn, inv_dt, both, c1, n):
    """Step 6, what every slot sends (eq. 2's outflow), into ``xn = xs - outflow``: inside a
    link min(S_k, R_k+1) / N_k, at a link's end (S / N) a for the vehicles that turn and S / N
    for those that leave at their destination (the node's sink is not behind the FIFO of the
    turns, docs/model.md, "Node model": a full next link does not hold back vehicles that have
    arrived). Also ``move`` (the share each cell sends, read by :func:`link_inflows`),
    ``link_sent`` [veh] and the cells' outflows ``cell_o[O_FLOW]`` [veh/s]."""
    link_cell, cell_slot, link_ld, ld_exits = (ix.link_first_cell, ix.cell_slot_start,
                                               ix.link_ld_start, ix.ld_exits)
    send, receive, inv_veh, move, row = wk.send, wk.receive, wk.inv_veh, wk.move, wk.row
    leg_ratio, leg_acc, link_sent = wk.leg_ratio, wk.leg_acc, wk.link_sent
    cell_flow = wk.cell_o[lay.O_FLOW]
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


@njit(cache=True, error_model="numpy", inline="always")
def link_inflows(ix, L, wk, xs, xn, both, c1, n):
    """Step 6, the inflows, after every slot's outflow (:func:`link_outflows`) and in a fixed
    order: cell to cell inside links, then at each link's end the exits (into ``exited`` and
    the per-destination arrivals ``dest_step[1]`` [veh]) and the turns (``xn +=`` the turning
    vehicles times their class's split ratios)."""
    link_cell, cell_slot, link_ld = ix.link_first_cell, ix.cell_slot_start, ix.link_ld_start
    ld_exits, ld_dest, ld_te, te_dst = ix.ld_exits, ix.ld_dest, ix.ld_te_start, ix.te_dst_slot
    move, leg_ratio, split, dest_step = wk.move, wk.leg_ratio, wk.split, wk.dest_step
    exited = wk.per_lane[lay.M_OUT]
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


@njit(cache=True, error_model="numpy", inline="always")
def origin_inflows(ix, L, wk, xn, both, c1, n):
    """Step 6 at the origins: every origin entry sends ``queue × a`` of its leg into its first
    slot; the queues keep the rest (in place), summed into ``queued`` [veh]."""
    oleg_entry, entry_slot = ix.oleg_entry_start, ix.entry_slot
    qb, leg_acc = wk.qb, wk.leg_acc
    queued = wk.per_lane[lay.M_QUEUE]
    queued[:n] = 0.0
    for o in range(ix.oleg_link.shape[0]):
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


@njit(cache=True, inline="always")
def _stuck_after(stuck_s, held_veh, sent_veh, dt):
    """A link's stuck time after a step [s] (see :func:`stuck_time`)."""
    return stuck_s + dt if held_veh > _STUCK_MIN_VEH and sent_veh < _STUCK_MAX_SENT_VEH else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def stuck_time(agg, link_cell, link_sent, stk, row, dt, L, n):
    """Per link: ``stk += dt`` [s] while it held more than _STUCK_MIN_VEH at the start of the
    step (``agg``, per cell and class) and sent fewer than _STUCK_MAX_SENT_VEH (``link_sent``);
    else 0. ``row`` is a (lanes,) scratch row."""
    for li in range(L):
        first, last = link_cell[li], link_cell[li + 1] - 1
        if first == last:  # one cell: its vehicles read directly, in one pass
            for j in range(n):
                held = agg[0, first, j] + agg[1, first, j]
                stk[li, j] = _stuck_after(stk[li, j], held, link_sent[li, j], dt)
            continue
        for j in range(n):
            row[j] = agg[0, first, j] + agg[1, first, j]
        for k in range(first + 1, last + 1):
            for j in range(n):
                row[j] += agg[0, k, j] + agg[1, k, j]
        for j in range(n):
            stk[li, j] = _stuck_after(stk[li, j], row[j], link_sent[li, j], dt)


@njit(cache=True, error_model="numpy", inline="always")
def step_totals(ix, cell_f, K, R, wk, xn, dt, want_totals, both, c1, n):
    """The end of the step: the cell aggregates ``agg`` of the new state ``xn``, the vehicles in
    the network, eq. 8's density sum and the TTT [veh s] of the step (``per_lane``), and with
    ``want_totals`` their sums over the call's steps."""
    cell_slot, agg, per_lane = ix.cell_slot_start, wk.agg, wk.per_lane
    in_network, queued = per_lane[lay.M_NET], per_lane[lay.M_QUEUE]
    density_sum = per_lane[lay.M_DSUM]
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
        sum_lane, dest_step, dest_sum = wk.sum_lane, wk.dest_step, wk.dest_sum
        for r in range(6):
            for j in range(n):
                sum_lane[r, j] += per_lane[r, j]
        for c in range(2):
            for d in range(R):
                for j in range(n):
                    dest_sum[c, d, j] += dest_step[c, d, j]


@njit(cache=True, inline="always")
def work_block(work, pos, shape, carved, zero):
    """A work array of ``shape`` and the workspace position after it. ``carved``: the next
    block of the flat workspace ``work`` from ``pos`` (a view; the next block starts
    ``layout.CARVE_PAD`` further), which saves the allocations on every call where they are a
    large part of a call's cost (one state). Else allocated (zero-filled if ``zero``): fresh
    arrays, which the compiler knows do not overlap, so that it vectorises the loops over
    lane blocks without checks at run time."""
    if carved:
        size = 1
        for s in shape:
            size *= s
        return carve(work, pos, shape), pos + size + lay.CARVE_PAD
    return (np.zeros(shape) if zero else np.empty(shape)), pos


@njit(cache=True, inline="always")
def work_arrays(work, cst, ix, M, E, P, C, single, partial):
    """The state blocks ``xs``, ``xn`` (2, M, C) and ``lss``, ``lsn``, ``shs``, ``shn`` (2, P,
    C), which the kernel swaps between steps, and the other work arrays (:data:`Work`) of lane
    blocks of ``C`` lanes, in this order (:func:`work_block`; ``layout.work_size`` counts
    them). Some loops run over every lane of a block, also those beyond a partial last
    block's n: there they must read finite numbers, so with ``partial`` those arrays start at
    zero; in full blocks every lane is written before it is read (and tested so at B = 1,
    where nothing is zeroed)."""
    K, L, W, R = cst.K, cst.L, cst.W, cst.R
    TE, T = ix.te_turn.shape[0], ix.turn_leg.shape[0]
    Lg = L + ix.oleg_link.shape[0]
    pos = 0
    hw, pos = work_block(work, pos, (L, C), single, False)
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
    link_sent, pos = work_block(work, pos, (L, C), single, False)
    turn_send, pos = work_block(work, pos, (T, C), single, False)
    n_turn, pos = work_block(work, pos, (cst.max_t, C), single, partial)
    n_work, pos = work_block(work, pos, (2 * cst.max_in + 3 * cst.max_out + cst.max_t + 2, C),
                             single, False)
    dest_step, pos = work_block(work, pos, (2, R, C), single, False)
    dest_sum, pos = work_block(work, pos, (2, R, C), single, False)
    base, pos = work_block(work, pos, (W, C), single, False)
    per_lane, pos = work_block(work, pos, (6, C), single, False)
    sum_lane, pos = work_block(work, pos, (6, C), single, False)
    scale_lane, pos = work_block(work, pos, (C,), single, False)
    t_lane_f, pos = work_block(work, pos, (C,), single, False)
    do_update, pos = work_block(work, pos, (C,), single, False)
    row, pos = work_block(work, pos, (C,), single, False)
    if single and pos != work.shape[0]:
        raise ValueError("the workspace does not have layout.work_size(...) elements")
    wk = Work(hw, agg, cell_o, send, receive, inv_veh, move, qb, stk, split, eshare, share,
              log_tmp, flat_scratch, od_sums, path_lat, link_lat, legs[0], legs[1], legs[2],
              legs[3], link_sent, turn_send, n_turn, n_work, dest_step, dest_sum, base, per_lane,
              sum_lane, scale_lane, t_lane_f.view(np.int64), do_update, row)
    return xs, xn, lss, lsn, shs, shn, wk


@njit(cache=True, inline="always")
def clip_headways(hrow, link_f, link_controllable, hw, off, n):
    """Step 1: the AV headway per link [m] into ``hw``: a controllable link's from ``hrow``
    (B or 1, L), clipped to its bounds, the others the human headway."""
    for li in range(link_f.shape[1]):
        lo, hi = link_f[lay.L_HMIN, li], link_f[lay.L_HMAX, li]
        human = link_f[lay.L_HH, li]
        if link_controllable[li] == 0:
            hw[li, :n] = human
        elif hrow.shape[0] == 1:  # one headway for the whole batch
            hw[li, :n] = minimum(maximum(hrow[0, li], lo), hi)
        else:
            for j in range(n):
                hw[li, j] = minimum(maximum(hrow[off + np.uint64(j), li], lo), hi)


@njit(cache=True, inline="always")
def route_choice_due(t_lane, update_every, do_update, n):
    """Mark the lanes whose route choice updates at the end of this step (every
    ``update_every``-th step of each lane's clock ``t_lane``) in ``do_update``; their number."""
    any_update = 0
    for j in range(n):
        u = (t_lane[j] + 1) % update_every == 0
        do_update[j] = 1.0 if u else 0.0
        any_update += u
    return any_update


