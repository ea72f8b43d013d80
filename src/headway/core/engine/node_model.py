"""Tampère et al. (2011) general node model with capacity-proportional priorities (docs/model.md):
supply constraints, flow maximisation, conservation, FIFO per incoming leg and the invariance
principle, for a lane block of states at once (:func:`node_model_lanes`, used by the kernel) or
one node from Python (:func:`node_model`)."""

from __future__ import annotations

import numpy as np
from numba import njit

from headway.core.engine import layout as lay
from headway.core.engine.ops import fill_lanes, maximum, minimum

__all__ = ["node_acceptance_lanes", "node_model", "node_model_lanes"]


@njit(cache=True, error_model="numpy", inline="always")
def node_acceptance_lanes(ix, cell_f, L, wk, n):
    """Step 5 of the kernel: the acceptance ``wk.leg_acc`` of every incoming leg at every node
    (links, then origin legs from row L: all the origin entries that feed one first link, with
    that link's capacity as priority, so entries into the same link share its acceptance),
    from the legs' sending and ratios and the turns' sending of step 4 and the receiving flows
    of step 2 (``ix``, ``wk``: the kernel's :class:`headway.core.engine.phases.Index` and
    ``Work``). At a node where no outgoing link has two legs the model reduces to the FIFO
    diverge (:func:`fifo_diverge_lanes`); elsewhere :func:`merge_nodes_lanes`. The nodes do
    not interact (each writes its own legs' rows), so the two kinds run one after the
    other."""
    fifo_diverge_lanes(ix, L, wk.leg_send, wk.turn_send, wk.leg_ratio, wk.receive, wk.leg_acc, n)
    merge_nodes_lanes(ix, cell_f, L, wk.cell_o, wk.send, wk.receive, wk.turn_send, wk.leg_send,
                      wk.leg_prio, wk.leg_ratio, wk.leg_acc, wk.n_turn, wk.n_work, n)


@njit(cache=True, error_model="numpy", inline="always")
def fifo_diverge_lanes(ix, L, leg_send, turn_send, leg_ratio, receiving, accept, n):
    """The node model at every node where no outgoing link has two legs: the legs do not
    interact, and it reduces to the FIFO diverge ``a_i = min(1, min_j R_j / S_ij)`` (``accept``
    starts at 1). A leg from row L on is an origin leg: one turn, all of its queue
    ``leg_send``; a link's turn sends ``turn_send`` times its ratio S / N ``leg_ratio``."""
    node_leg, node_out, node_turn = ix.node_leg_start, ix.node_out_start, ix.node_turn_start
    node_legs, node_out_cell, node_merges = ix.node_legs, ix.node_out_cell, ix.node_merges
    turn_in, turn_out = ix.turn_in_local, ix.turn_out_local
    for nd in range(node_leg.shape[0] - 1):
        a, b = node_leg[nd], node_leg[nd + 1]
        c0 = node_out[nd]
        n_o = node_out[nd + 1] - c0
        if a == b or n_o == 0 or node_merges[nd] != 0:  # no outgoing link, or a merge
            continue
        legs = node_legs[a:b]
        outs = node_out_cell[c0:c0 + n_o]
        for t in range(node_turn[nd], node_turn[nd + 1]):
            leg = legs[turn_in[t]]
            r = outs[turn_out[t]]
            if leg >= L:  # an origin leg: one turn, all of its queue
                for j in range(n):
                    st = leg_send[leg, j]
                    lim = receiving[r, j] / st if st > 0.0 else 1.0
                    accept[leg, j] = minimum(accept[leg, j], lim)
            else:
                for j in range(n):
                    st = turn_send[t, j] * leg_ratio[leg, j]
                    lim = receiving[r, j] / st if st > 0.0 else 1.0
                    accept[leg, j] = minimum(accept[leg, j], lim)


@njit(cache=True, error_model="numpy", inline="always")
def merge_nodes_lanes(ix, cell_f, L, cell_o, send, receive, turn_send, leg_send, leg_prio,
                      leg_ratio, leg_acc, n_turn, n_work, n):
    """The node model at every node where an outgoing link has two legs: the legs' sending
    (a link's: its last cell's S; an origin leg's: its queues, set in step 4) and priority
    (capacity v n_c of the leg's last cell, or of an origin leg's first link), the turns'
    sending, then :func:`node_model_lanes`."""
    node_leg, node_out, node_turn = ix.node_leg_start, ix.node_out_start, ix.node_turn_start
    node_legs, node_out_cell, node_merges = ix.node_legs, ix.node_out_cell, ix.node_merges
    turn_in, turn_out = ix.turn_in_local, ix.turn_out_local
    link_cell, oleg_link = ix.link_first_cell, ix.oleg_link
    for nd in range(node_leg.shape[0] - 1):
        a, b = node_leg[nd], node_leg[nd + 1]
        c0 = node_out[nd]
        n_o = node_out[nd + 1] - c0
        if a == b or n_o == 0 or node_merges[nd] == 0:  # no outgoing link, or a diverge
            continue
        t0 = node_turn[nd]
        n_t = node_turn[nd + 1] - t0
        legs = node_legs[a:b]
        outs = node_out_cell[c0:c0 + n_o]
        for leg in legs:  # sending (links) and priority (capacity) of the node's legs
            k = link_cell[leg + 1] - 1 if leg < L else link_cell[oleg_link[leg - L]]
            for j in range(n):  # an origin leg's sending: its queues, set in step 4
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
        node_model_lanes(b - a, n_o, n_t, legs, outs, turn_in, turn_out, t0, leg_send, n_turn,
                         receive, leg_prio, leg_acc, n_work, n)


@njit(cache=True, error_model="numpy", inline="always")
def _oriented_capacities(n_in, n_turns, legs, turn_in, t0, sending, priority, turn, active, cij,
                         n):
    """The legs that send (``active`` 1.0, else 0.0) and the oriented capacity ``C_ij = C_i
    S_ij / S_i`` of every turn (``cij``)."""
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


@njit(cache=True, error_model="numpy", inline="always")
def _supply_suffices(n_out, n_turns, turn_out, t0, turn, left, den, n):
    """Whether every outgoing link can take all that is sent to it in every lane (``den``:
    scratch rows for the demand per outgoing link)."""
    fill_lanes(den[:n_out], 0.0, n)
    for t in range(n_turns):
        o = turn_out[t0 + t]
        for j in range(n):
            den[o, j] += turn[t, j]
    short = 0.0
    for o in range(n_out):
        for j in range(n):
            short += 1.0 if den[o, j] > left[o, j] else 0.0
    return short == 0.0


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
    if _supply_suffices(n_out, n_turns, turn_out, t0, turn, left, den, n):
        return
    _oriented_capacities(n_in, n_turns, legs, turn_in, t0, sending, priority, turn, active, cij,
                         n)
    for _ in range(n_in):
        remaining = 0.0
        for i in range(n_in):
            for j in range(n):
                remaining += active[i, j]
        if remaining == 0.0:
            break
        fill_lanes(den[:n_out], 0.0, n)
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
                hat[j] = minimum(hat[j], f)
        for j in range(n):
            any_dc[j] = 0.0
        for i in range(n_in):
            leg = legs[i]
            for j in range(n):
                dc = active[i, j] > 0.0 and sending[leg, j] <= hat[j] * priority[leg, j]
                any_dc[j] = 1.0 if dc else any_dc[j]
        fill_lanes(uses[:n_in], 0.0, n)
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
                supply = minimum(maximum(hat[j] * priority[leg, j] / s, 0.0), 1.0)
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
