"""Parts of the kernel, inlined into :func:`headway.core.kernel.simulate_kernel`: two parts of one
step (3 and the stuck time of its module docstring; lane blocks as there), the unpacking of
its constants and its work arrays."""

from __future__ import annotations

import numpy as np
from numba import njit

from headway.core import layout as lay
from headway.core.ops import carve, fill_lanes, index_array, minimum

__all__ = ["demand_into_queues", "index_arrays", "stuck_time", "unpack_constants", "work_block"]

# A link holding more than _STUCK_MIN_VEH [veh] at the start of a step that sends fewer than
# _STUCK_MAX_SENT_VEH [veh] during it is stuck for that step (``stuck_s`` grows by dt).
_STUCK_MIN_VEH = 0.5
_STUCK_MAX_SENT_VEH = 1e-6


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


@njit(cache=True, inline="always")
def unpack_constants(fpar, ipar):
    """The scenario's constants from the kernel's two packed arrays (few arguments: numba
    checks every argument's type on each call). ``fpar``: dt [s], mu (AV, human) [1/s], then
    the per-OD, per-cell and per-link tables row by row (``layout.F_*``); ``ipar``: the sizes
    and flags (``layout.P_*``), then the offsets of the index arrays of
    ``layout.INDEX_NAMES`` and the concatenated arrays."""
    K, L, W = ipar[lay.P_K], ipar[lay.P_L], ipar[lay.P_W]
    f0 = lay.F_HEADER
    od_f = carve(fpar, f0, (4, W))
    f0 += 4 * W
    cell_f = carve(fpar, f0, (lay.C_ROWS, K))
    f0 += lay.C_ROWS * K
    link_f = carve(fpar, f0, (lay.L_ROWS, L))
    head = lay.P_HEADER
    return (
        fpar[lay.F_DT], fpar[lay.F_MU:lay.F_MU + 2], od_f, cell_f, link_f, K, L, W,
        ipar[lay.P_R], ipar[lay.P_MAX_IN], ipar[lay.P_MAX_OUT], ipar[lay.P_MAX_T],
        ipar[lay.P_CTM] != 0, ipar[lay.P_HORIZON], ipar[lay.P_UPDATE],
        ipar[lay.P_HAS_CLASS:lay.P_HAS_CLASS + 2] != 0, ipar[lay.P_SAME_WEIGHTS] != 0,
        ipar[head + lay.N_INDEX + 1:], ipar[head:head + lay.N_INDEX + 1],
    )


@njit(cache=True, inline="always")
def index_arrays(fl, of):
    """The kernel's index arrays, views of the packed integers (see :func:`unpack_constants`),
    in the order that :func:`headway.core.kernel.simulate_kernel` unpacks them: cell_link,
    cell_slot, link_cell, ... (``layout.I_*``; the names there)."""
    return (
        index_array(fl, of, lay.I_CELL_LINK),
        index_array(fl, of, lay.I_CELL_SLOT),
        index_array(fl, of, lay.I_LINK_CELL),
        index_array(fl, of, lay.I_LINK_LD),
        index_array(fl, of, lay.I_LINK_CTRL),
        index_array(fl, of, lay.I_LD_DEST),
        index_array(fl, of, lay.I_LD_EXITS),
        index_array(fl, of, lay.I_LD_TE),
        index_array(fl, of, lay.I_TE_TURN),
        index_array(fl, of, lay.I_TE_SRC),
        index_array(fl, of, lay.I_TE_DST),
        index_array(fl, of, lay.I_ENTRY_OD),
        index_array(fl, of, lay.I_ENTRY_SLOT),
        index_array(fl, of, lay.I_ENTRY_DEST),
        index_array(fl, of, lay.I_OLEG_LINK),
        index_array(fl, of, lay.I_OLEG_ENTRY),
        index_array(fl, of, lay.I_NODE_LEG),
        index_array(fl, of, lay.I_NODE_LEGS),
        index_array(fl, of, lay.I_NODE_OUT),
        index_array(fl, of, lay.I_NODE_OUT_CELL),
        index_array(fl, of, lay.I_NODE_TURN),
        index_array(fl, of, lay.I_NODE_MERGES),
        index_array(fl, of, lay.I_TURN_IN),
        index_array(fl, of, lay.I_TURN_OUT),
        index_array(fl, of, lay.I_OD_PATH),
        index_array(fl, of, lay.I_PATH_OD),
        index_array(fl, of, lay.I_PATH_LINK),
        index_array(fl, of, lay.I_PATH_LINKS),
    )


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
