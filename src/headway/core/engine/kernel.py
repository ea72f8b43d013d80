"""The compiled kernel of the destination-based core (docs/model.md): a driver,
:func:`simulate_kernel`, that runs one named phase per step of docs/model.md's "One step, in
order", each a numba function inlined into it (``inline="always"``: compiled as one unit with
the driver and its ``fastmath`` flags, at no cost per call).

The kernel serves ``step``, ``advance`` and ``rollout``. State arrays are batch-last (the states
on the last, contiguous axis); the batch is processed in lane blocks whose work arrays are (rows,
lanes), so that every inner loop runs over the states of a block and compiles to SIMD
instructions, and a block stays in cache for all of its steps (docs/benchmarks.md). Each step's
arithmetic is the same whether the step is taken alone or fused with others, whatever the batch
size or the state's position in it.

One step, in order (paper equations in brackets; where each phase is):

1. AV headway per link: controllable links clipped to their bounds, the others human
   (``phases.clip_headways``).
2. Per cell, from the vehicles at the start of the step: AV fraction, critical density [eq. 1]
   clamped below jam, the fundamental diagram [eq. 3], latency [eq. 4], sending and receiving
   (``equations.cell_flows_lanes``).
3. New demand joins the origin queues: OD w, class c, into entry (w, first link j) in
   proportion to ``Σ_{p of w starting with j} share[c, p]`` (``phases.demand_into_queues``).
4. Turn sending at every node: a link's sending S_l is split over its next links in proportion
   to its vehicles bound for each of them, ``Σ_d x[c, (l, d)] split[c, (l, d) -> j]``; the
   vehicles whose link ends at their destination go to the (unlimited) sink
   (``phases.leg_sending``, ``phases.turn_sending``).
5. Node model [Tampère et al. 2011] at every node: acceptance a_i per incoming leg (links and
   origin legs; an origin leg is all the origin entries that feed one first link, with that
   link's capacity as priority, so entries into the same link share its acceptance). At a node
   where no outgoing link has two legs, the model reduces to the FIFO diverge ``a_i = min(1,
   min_j R_j / S_ij)``, computed directly (``node_model.node_acceptance_lanes``). Inside a link,
   cell k sends ``min(S_k, R_{k+1})``.
6. Vehicles move [eq. 2]: every slot of leg i sends ``x (S_i / N_i) a_i`` per class, split over
   its turn entries by its class's split ratios, except the slots at their destination, which
   send ``x S_i / N_i`` to the sink (the sink is not behind the turns' FIFO); origin entries
   send ``queue × a`` (``phases.link_outflows``, ``link_inflows``, ``origin_inflows``).
   Then the stuck time and the end-of-step sums (``phases.stuck_time``, ``step_totals``).
7. Route choice [eqs. 5-7], at the end of every ``update_every``-th step: path latency = sum
   of its links' latencies (each the sum of its cells'), and per OD and class
   ``log x_p <- log x_p - k mu l_p - logsumexp``, with k = ``update_every`` (the exponent of
   k steps of the paper's per-step update, taken at once); the shares themselves are kept in
   the state beside the log shares (``route_choice.route_choice_step``). The node split
   ratios follow the shares (``route_choice.route_weights``):
   ``split[c, (l, d) -> j] = W[c, l -> j, d] / Σ_j' W[c, l -> j', d]`` with
   ``W[c, l -> j, d] = Σ_{paths p of d using l then j} ω[c, w(p)] share[c, p]``.

Most loops over a block's lanes write one row each, also where one loop could compute two:
at B = 1024 the fused loops that wrote two or three rows took up to twice as long. The cell
loop of step 2 is the exception: split, it was slower (CHANGELOG.md, "Kernel: loops
over lanes write one row each").

A class absent from the scenario (no demand and no initial vehicles) is skipped: its log
shares are not updated (they route no one) and its vehicles and queues (zero) are not touched.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from headway.core.engine import layout as lay
from headway.core.engine.equations import cell_flows_lanes
from headway.core.engine.node_model import node_acceptance_lanes
from headway.core.engine.ops import (
    copy_lanes,
    fill_lanes,
    load_lanes,
    row_sum_lanes,
    segment_sums_lanes,
    store_lanes,
    unowned,
)
from headway.core.engine.phases import (
    clip_headways,
    demand_into_queues,
    index_arrays,
    leg_sending,
    link_inflows,
    link_outflows,
    origin_inflows,
    route_choice_due,
    step_totals,
    stuck_time,
    turn_sending,
    unpack_constants,
    work_arrays,
)
from headway.core.engine.route_choice import route_choice_step, route_weights, same_classes

__all__ = ["simulate_kernel"]

KernelInputs = namedtuple("KernelInputs", ["x", "q", "ls", "sh", "stuck", "tstep", "dscale"])
"""The kernel's state arguments, batch-last (see :func:`simulate_kernel`)."""

KernelOutputs = namedtuple("KernelOutputs", [
    "x", "q", "ls", "sh", "stuck", "totals", "dest_totals", "metrics", "dest_metrics",
    "headway_applied", "cell_out", "link_out", "path_lat", "ls_trace",
])
"""The kernel's output arguments (see :func:`simulate_kernel`)."""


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
    once, known at compile time; work arrays cut from the flat workspace ``work``, size
    :func:`headway.core.engine.layout.work_size`, which the call overwrites: one per thread), 2 for
    lane blocks of up to ``max_lanes`` states (:func:`headway.core.engine.layout.block_lanes`; work
    arrays allocated by the call). ``fpar`` and ``ipar``: the scenario's constants
    (:func:`headway.core.engine.phases.unpack_constants`).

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
    inp = KernelInputs(unowned(x), unowned(q), unowned(ls), unowned(sh), unowned(stuck),
                       unowned(tstep), unowned(dscale))
    out = KernelOutputs(unowned(x_new), unowned(q_new), unowned(ls_new), unowned(sh_new),
                        unowned(stuck_new), unowned(totals), unowned(dest_totals), unowned(metrics),
                        unowned(dest_metrics), unowned(headway_applied), unowned(cell_out),
                        unowned(link_out), unowned(path_lat_out), unowned(ls_trace))
    headway, demand = unowned(headway), unowned(demand)
    cst = unpack_constants(unowned(fpar), unowned(ipar))
    ix = index_arrays(cst.index_flat, cst.index_offsets)
    B = x.shape[2]
    C = 1 if single else max(min(B, max_lanes), 1)
    xs, xn, lss, lsn, shs, shn, wk = work_arrays(unowned(work), cst, ix, x.shape[1], q.shape[1],
                                                 ls.shape[1], C, single, B % C != 0)
    L, dt, has_class, t_lane = cst.L, cst.dt, cst.has_class, wk.t_lane
    # With one class absent the hot loops run over the other class only (c1); the absent
    # class's rows keep their loaded values (zero: checked by the caller).
    both = has_class[0] and has_class[1]
    c1 = 0 if (has_class[0] and not has_class[1]) else 1
    want_totals = totals.shape[1] != 0  # else (6, 0): the caller does not return them
    rec_paths = ls_trace.shape[0] != 0  # the per-path series of every step (see the docstring)
    for b0 in range(0, B, C):
        n = 1 if single else min(C, B - b0)
        # Unsigned batch offsets: numba then skips its negative-index wraparound, which
        # would otherwise keep these loops from vectorising.
        off = np.uint64(b0)
        load_block(inp, off, cst, ix, wk, xs, xn, lss, shs, both, c1, n)
        for i in range(n_steps):
            if i < headway.shape[0]:
                clip_headways(headway[i], cst.link_f, ix.link_controllable, wk.hw, off, n)
            any_update = route_choice_due(t_lane, cst.update_every, wk.do_update, n)
            last_step = i == n_steps - 1
            cell_flows_lanes(cst.cell_f, ix.cell_link, wk.hw, wk.agg, wk.cell_o, wk.inv_veh,
                             wk.send, wk.receive, dt, cst.is_ctm, n)
            demand_into_queues(demand, t_lane, cst.horizon, wk.scale_lane, wk.base,
                               ix.entry_od, ix.entry_dest, cst.od_f, wk.eshare, wk.qb,
                               wk.per_lane[lay.M_IN], wk.dest_step, both, c1, cst.W,
                               q.shape[1], n)
            leg_sending(ix, L, wk, both, c1, n)
            turn_sending(ix, xs, wk.split, wk.turn_send, both, c1, n)
            node_acceptance_lanes(ix, cst.cell_f, L, wk, n)
            link_outflows(ix, L, wk, xs, xn, 1.0 / dt, both, c1, n)
            link_inflows(ix, L, wk, xs, xn, both, c1, n)
            origin_inflows(ix, L, wk, xn, both, c1, n)
            stuck_time(wk.agg, ix.link_first_cell, wk.link_sent, wk.stk, wk.row, dt, L, n)
            step_totals(ix, cst.cell_f, cst.K, cst.R, wk, xn, dt, want_totals, both, c1, n)
            # The link latencies only for a route choice update, recorded path latencies, the
            # last step.
            paths = rec_paths or last_step
            same = route_choice_step(cst, ix, wk, lss, lsn, shs, shn, any_update,
                                     any_update > 0 or paths, paths, n)
            record_step(out, i, last_step, record_cells, rec_paths, cst.cell_f, ix, wk, lss,
                        off, n)
            xs, xn = xn, xs
            if any_update > 0:  # else the shares are unchanged: lss and shs hold them
                lss, lsn = lsn, lss
                shs, shn = shn, shs
            for j in range(n):
                t_lane[j] += 1
            if any_update > 0 and not last_step:
                # ``same`` still holds: equal inputs gave equal new shares.
                route_weights(shs, has_class, same, cst.same_weights, cst.od_f, ix, wk.split,
                              wk.eshare, wk.row, False, n)
        store_block(out, off, wk, xs, lss, shs, want_totals, n)


@njit(cache=True, error_model="numpy", inline="always")
def load_block(inp, off, cst, ix, wk, xs, xn, lss, shs, both, c1, n):
    """A lane block's start: its states from the batch-last inputs ``inp`` into the work arrays,
    its clocks and demand scales, the sums zeroed, the cell aggregates of the loaded state
    (summed as at the end of a step: later steps reuse the previous step's end), and the
    origin entry shares and split ratios of its route shares."""
    for c in range(2):
        load_lanes(inp.x[c], xs[c], off, n)
        load_lanes(inp.q[c], wk.qb[c], off, n)
        load_lanes(inp.ls[c], lss[c], off, n)
        load_lanes(inp.sh[c], shs[c], off, n)
    if not both:
        c0 = 1 - c1
        copy_lanes(xs[c0], xn[c0], n)
    load_lanes(inp.stuck, wk.stk, off, n)
    t_lane, scale_lane, tstep, dscale, dt = wk.t_lane, wk.scale_lane, inp.tstep, inp.dscale, cst.dt
    for j in range(n):
        bj = off + np.uint64(j)
        t_lane[j] = tstep[bj]
        scale_lane[j] = dscale[bj] * dt
    fill_lanes(wk.sum_lane, 0.0, n)
    fill_lanes(wk.dest_sum[0], 0.0, n)
    fill_lanes(wk.dest_sum[1], 0.0, n)
    cell_slot, agg = ix.cell_slot_start, wk.agg
    for c in range(2):
        for k in range(cst.K):
            row_sum_lanes(xs[c], cell_slot[k], cell_slot[k + 1], agg[c, k], n)
    same = same_classes(shs, cst.has_class, cst.mu, n)
    route_weights(shs, cst.has_class, same, cst.same_weights, cst.od_f, ix, wk.split, wk.eshare,
                  wk.row, True, n)


@njit(cache=True, error_model="numpy", inline="always")
def record_step(out, i, last_step, record_cells, rec_paths, cell_f, ix, wk, lss, off, n):
    """Step ``i``'s outputs into ``out``: its metrics, per-destination flows and applied
    headways (every step, or the last one's only), its cell and link rows (every step with
    ``record_cells``, else the last), its path latencies and the log shares of its demand
    (every step with ``rec_paths``, else the last step's latencies)."""
    rec = i if out.metrics.shape[0] > 1 else 0
    if rec == i or last_step:
        store_lanes(wk.per_lane, out.metrics[rec], off, n)
        store_lanes(wk.dest_step[0], out.dest_metrics[rec, 0], off, n)
        store_lanes(wk.dest_step[1], out.dest_metrics[rec, 1], off, n)
        store_lanes(wk.hw, out.headway_applied[rec], off, n)
    rec = i if record_cells else 0
    if record_cells or last_step:
        # The vehicles and densities only where stored, written straight into the outputs:
        # no copy through a work array (CHANGELOG.md, "No reference counting").
        cells_rec, links_rec, agg = out.cell_out[rec], out.link_out[rec], wk.agg
        store_lanes(agg[0], cells_rec[lay.O_AV], off, n)
        store_lanes(agg[1], cells_rec[lay.O_HU], off, n)
        density_rec = cells_rec[lay.O_RHO]
        for k in range(cell_f.shape[1]):
            length = cell_f[lay.C_LEN, k]
            for j in range(n):
                density_rec[k, off + np.uint64(j)] = (agg[0, k, j] + agg[1, k, j]) / length
        for r in (lay.O_NC, lay.O_FLOW, lay.O_LAT):
            store_lanes(wk.cell_o[r], cells_rec[r], off, n)
        if links_rec.shape[0] == 3:  # else one cell per link: the cells' rows serve
            segment_sums_lanes(agg[0], ix.link_first_cell, links_rec[lay.K_AV], n, off)
            segment_sums_lanes(agg[1], ix.link_first_cell, links_rec[lay.K_HU], n, off)
        store_lanes(wk.stk, links_rec[links_rec.shape[0] - 1], off, n)  # K_STUCK or 0
    if rec_paths or last_step:
        store_lanes(wk.path_lat, out.path_lat[i if rec_paths else 0], off, n)
    if rec_paths:
        store_lanes(lss[0], out.ls_trace[i, 0], off, n)
        store_lanes(lss[1], out.ls_trace[i, 1], off, n)


@njit(cache=True, error_model="numpy", inline="always")
def store_block(out, off, wk, xs, lss, shs, want_totals, n):
    """A lane block's end: its state after the last step (in ``xs``, the queues, ``lss``,
    ``shs``, the stuck times) and, with ``want_totals``, its sums into ``out``."""
    for c in range(2):
        store_lanes(xs[c], out.x[c], off, n)
        store_lanes(wk.qb[c], out.q[c], off, n)
        store_lanes(lss[c], out.ls[c], off, n)
        store_lanes(shs[c], out.sh[c], off, n)
    store_lanes(wk.stk, out.stuck, off, n)
    if want_totals:
        store_lanes(wk.sum_lane, out.totals, off, n)
        store_lanes(wk.dest_sum[0], out.dest_totals[0], off, n)
        store_lanes(wk.dest_sum[1], out.dest_totals[1], off, n)
