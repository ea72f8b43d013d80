"""Tampère et al. (2011) general node model with capacity-proportional priorities (docs/model.md):
supply constraints, flow maximisation, conservation, FIFO per incoming leg and the invariance
principle, for a lane block of states at once (:func:`node_model_lanes`, used by the kernel) or
one node from Python (:func:`node_model`)."""

from __future__ import annotations

import numpy as np
from numba import njit

from headway.core.ops import fill_lanes, maximum, minimum

__all__ = ["node_model", "node_model_lanes"]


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
    fill_lanes(den[:n_out], 0.0, n)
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
