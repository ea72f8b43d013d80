"""One step of the dynamics as array expressions, for the differentiable twin (docs/model.md,
"One step, in order" and "The differentiable twin").

The same phases as the compiled kernel (:mod:`headway.core.engine.kernel`), each a function of
arrays with a leading batch axis B, written against a small backend (:class:`Ops`: gathers,
scatter-adds, selections), so that one text serves JAX (:mod:`headway.twin.jax_twin`) and PyTorch
(:mod:`headway.twin.torch_twin`). Every ``min``/``max`` of the kernel is a selection here with the
kernel's comparison (``b if b < a else a``): at a kink the derivative is the one of the branch the
kernel takes, except the headway clip (eq. 1's input), whose derivative at a bound is the interior
one (1), so that a projected gradient step can leave the bound. Divisions guarded by a selection
divide by a safe value in the branch not taken, so that no ``inf × 0`` reaches a gradient.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

__all__ = ["Carry", "Ops", "StepRecord", "route_update", "route_weights", "step"]

Array = Any

_TINY_VEH = 1e-12  # the kernel's _TINY: a cell with fewer vehicles counts as empty
_TINY_FLOW_VPS = 1e-300
#: Below this a denominator's square underflows (d(a/b)/db = -a/b² is then 0/0 or inf): a
#: ratio with a smaller denominator is held constant in the gradient, its value unchanged.
_TINY_DIVISOR = 1e-150
_LOG_SHARE_ZERO = -300.0
_SHARE_FLOOR = 5.148200222412013e-131  # exp(-300)
_STUCK_MIN_VEH = 0.5
_STUCK_MAX_SENT_VEH = 1e-6


class Ops(Protocol):
    """What the step needs of an array library (all along the last axis)."""

    inf: float

    def where(self, c: Array, a: Array, b: Array) -> Array: ...
    def exp(self, a: Array) -> Array: ...
    def log(self, a: Array) -> Array: ...
    def take(self, values: Array, ids: Array) -> Array: ...
    def seg_sum(self, values: Array, ids: Array, n: int) -> Array: ...
    def seg_max(self, values: Array, ids: Array, n: int) -> Array: ...
    def seg_min(self, values: Array, ids: Array, n: int) -> Array: ...
    def add_at(self, target: Array, ids: Array, values: Array) -> Array: ...
    def set_at(self, target: Array, ids: Array, values: Array) -> Array: ...
    def concat(self, arrays: list[Array], axis: int) -> Array: ...
    def stop(self, a: Array) -> Array: ...
    def ones_like(self, a: Array) -> Array: ...


class Carry(NamedTuple):
    """The state the twin carries from step to step (batch first)."""

    vehicles: Array
    """(B, 2, M) vehicles per slot and class [veh]."""
    queue: Array
    """(B, 2, E) origin queues [veh]."""
    log_share: Array
    """(B, 2, P) log route shares."""
    share: Array
    """(B, 2, P) route shares."""
    stuck_s: Array
    """(B, L) stuck time [s] (no gradient: a count)."""
    split: Array
    """(B, 2, TE) node split ratios, from the shares."""
    entry_share: Array
    """(B, 2, E) each origin entry's share of its OD's demand, from the shares."""


class StepRecord(NamedTuple):
    """What one step produced, as the kernel's outputs (batch first)."""

    ttt_veh_s: Array
    density_sum_vpm: Array
    vehicles_entered: Array
    vehicles_exited: Array
    vehicles_in_network: Array
    vehicles_queued: Array
    cell_vehicles: Array
    """(B, 2, K) vehicles per cell and class at the end of the step [veh]."""
    cell_critical_density_vpm: Array
    cell_outflow_vps: Array
    cell_latency_s: Array
    link_latency_s: Array
    """(B, L) link latency of the step (eq. 4 summed over cells) [s]."""
    link_sent_veh: Array
    """(B, L) vehicles each link sent during the step [veh]."""


def _min(o: Ops, a: Array, b: Array) -> Array:
    return o.where(b < a, b, a)


def _max(o: Ops, a: Array, b: Array) -> Array:
    return o.where(b > a, b, a)


def _safe(o: Ops, ok: Array, a: Array) -> Array:
    """``a`` where ``ok``, else 1: a denominator for the branch of a selection not taken."""
    return o.where(ok, a, o.ones_like(a))


def _ratio(o: Ops, num: Array, den: Array, ok: Array) -> Array:
    """``num / den`` where ``ok`` (else ``num / 1``, for the branch of a selection not taken),
    the value of ``num / _safe(o, ok, den)``; where ``den`` is below :data:`_TINY_DIVISOR`
    the ratio passes no gradient (-num / den² would underflow to 0/0: issue 23's NaN on
    Anaheim)."""
    big = ok & (den > _TINY_DIVISOR)
    return o.where(big, num / _safe(o, big, den), o.stop(num / _safe(o, ok, den)))


def clip_headway(o: Ops, t: Any, headway_m: Array) -> Array:
    """Step 1: the AV headway per link [m], (B, L): controllable links clipped to their
    bounds, the others the human headway. The derivative at a bound is 1 (module docstring)."""
    h = o.where(headway_m < t.link_headway_min_m, t.link_headway_min_m + 0.0 * headway_m,
                headway_m)
    h = o.where(h > t.link_headway_max_m, t.link_headway_max_m + 0.0 * h, h)
    return o.where(t.link_controllable, h, t.link_human_headway_m + 0.0 * h)


def cell_aggregates(o: Ops, t: Any, vehicles: Array, K: int) -> Array:
    """(B, 2, K) vehicles per cell and class: the sums of its slots."""
    return o.seg_sum(vehicles, t.slot_cell, K)


def cells(o: Ops, t: Any, agg: Array, headway_link_m: Array, dt: float, is_ctm: bool
          ) -> tuple[Array, ...]:
    """Step 2, per cell: eq. 1 (clamped below jam), eq. 3, eq. 4, sending and receiving [veh
    per step]. Returns (critical density, latency, sending, receiving, 1 / vehicles)."""
    veh = agg[:, 0] + agg[:, 1]
    occupied = veh > _TINY_VEH
    inv_veh = o.where(occupied, 1.0 / _safe(o, occupied, veh), 0.0 * veh)
    length = t.cell_length_m
    density = veh * (1.0 / length)
    alpha = o.where(occupied, agg[:, 0] * inv_veh, t.cell_default_av_share + 0.0 * veh)
    hw = o.take(headway_link_m, t.cell_link)
    hh = t.cell_human_headway_m
    share = o.where(t.cell_platoon, alpha * alpha, alpha)  # capacity_model "platoon": α²
    crit = t.cell_lanes / (hh + share * (hw - hh))  # eq. 1
    crit = _min(o, crit, t.cell_max_critical_vpm + 0.0 * crit)
    v, jam = t.cell_free_flow_speed_mps, t.cell_jam_density_vpm
    wave = v * crit / (jam - crit)
    room = _max(o, jam - density, 0.0 * density)
    flow = _min(o, v * density, wave * room)  # eq. 3
    # Eq. 4 capped: min(N / f, max latency), the division only where it is below the cap (at
    # jam density f -> 0 and the derivative of N / f would reach the gradient as inf x 0).
    safe_flow = _max(o, flow, _TINY_FLOW_VPS + 0.0 * flow)
    capped = veh >= t.cell_max_latency_s * safe_flow
    # Divide only where the quotient is used (congested and below the cap, so the flow is far
    # above _TINY_FLOW_VPS): at an empty cell the flow is 0, safe_flow 1e-300, and -N / f² of
    # the unused branch would be 0/0, which the selection's derivative multiplies by 0: NaN.
    divide = (density > crit) & (veh < t.cell_max_latency_s * safe_flow)
    congested = o.where(capped, t.cell_max_latency_s + 0.0 * veh,
                        veh / o.where(divide, safe_flow, o.ones_like(safe_flow)))
    latency = o.where(density <= crit, length / v + 0.0 * veh, congested)
    send = _min(o, flow * dt, veh)
    receive = room * length
    if is_ctm:
        cap = v * crit
        send = _min(o, _min(o, v * density, cap) * dt, veh)
        receive = _min(o, _min(o, cap, (cap / (jam - crit)) * room) * dt, receive)
    return crit, latency, send, receive, inv_veh


def demand(o: Ops, t: Any, queue: Array, entry_share: Array, demand_row_vps: Array,
           demand_scale: Array, dt: float) -> tuple[Array, Array, Array]:
    """Step 3: the step's demand joins the origin queues in proportion to the entry shares.
    Returns (queues, vehicles entered (B,), entered per destination (B, R)) [veh]."""
    base = demand_row_vps[None, :] * (demand_scale[:, None] * dt)  # (B, W)
    per_entry = o.take(base, t.entry_od)  # (B, E)
    arrive = per_entry[:, None, :] * t.class_share[:, t.entry_od][None] * entry_share
    both = arrive[:, 0] + arrive[:, 1]
    return (queue + arrive, both.sum(axis=-1), o.seg_sum(both, t.entry_dest, t.num_dests))


def fifo_diverge(o: Ops, t: Any, turn_flow: Array, receive: Array, num_legs: int) -> Array:
    """Step 5 at nodes where no outgoing link has two legs: ``a_i = min(1, min_j R_j / S_ij)``
    per leg, (B, Λ) (merge nodes' turns are left out: their legs get 1 here)."""
    r = o.take(receive, t.turn_out_cell)
    # min(1, R / S) per turn: below 1 only where S > R (>= 0); elsewhere 1 without a division
    # (the same acceptance as min(1, min_j R_j / S_ij)).
    below = turn_flow > r
    lim = o.where(below, _ratio(o, r, turn_flow, below), o.ones_like(r))
    lim = o.where(t.turn_is_merge, o.ones_like(lim), lim)
    acc = o.seg_min(lim, t.turn_leg, num_legs)
    return _min(o, o.ones_like(acc), acc)


def merge_nodes(o: Ops, t: Any, leg_send: Array, leg_prio: Array, turn_flow: Array,
                receive: Array, passes: int) -> Array:
    """Step 5 at merge nodes: the Tampère et al. (2011) node model
    (:func:`headway.core.engine.node_model.node_model_lanes`), every merge node at once. Returns the
    acceptance (B, legs of merge nodes)."""
    S = o.take(leg_send, t.merge_leg)
    prio = o.take(leg_prio, t.merge_leg)
    turn = o.take(turn_flow, t.merge_turn)
    left = o.take(receive, t.merge_out_cell)
    n_legs, n_outs, n_nodes = S.shape[1], left.shape[1], t.num_merge_nodes
    demand_o = o.seg_sum(turn, t.merge_turn_out, n_outs)
    short = o.seg_max(o.where(demand_o > left, o.ones_like(left), 0.0 * left),
                      t.merge_out_node, n_nodes)
    s_pos = S > 0.0
    s_t = o.take(S, t.merge_turn_leg)
    cij = o.where(s_t > 0.0, o.take(prio, t.merge_turn_leg) * _ratio(o, turn, s_t, s_t > 0.0),
                  0.0 * turn)
    active = o.where(s_pos, o.ones_like(S), 0.0 * S)
    accept = o.ones_like(S)
    for _ in range(passes):
        den = o.seg_sum(o.take(active, t.merge_turn_leg) * cij, t.merge_turn_out, n_outs)
        d_pos = den > 0.0
        factor = o.where(d_pos, _ratio(o, left, den, d_pos), o.inf + 0.0 * den)
        hat = o.seg_min(factor, t.merge_out_node, n_nodes)  # (B, nodes)
        hat_leg = o.take(hat, t.merge_leg_node)
        act = active > 0.0
        dc = act & (S <= hat_leg * prio)
        any_dc = o.seg_max(o.where(dc, o.ones_like(S), 0.0 * S), t.merge_leg_node, n_nodes)
        hit = (turn > 0.0) & (o.take(factor, t.merge_turn_out) <= o.take(hat, t.merge_turn_node))
        uses = o.seg_max(o.where(hit, o.ones_like(turn), 0.0 * turn), t.merge_turn_leg, n_legs)
        fix = o.where(o.take(any_dc, t.merge_leg_node) > 0.0, dc, act & (uses > 0.0))
        finite = hat_leg < o.inf
        hat_safe = _safe(o, finite, hat_leg)
        supply = _min(o, _max(o, _ratio(o, hat_safe * prio, S, s_pos), 0.0 * S),
                      o.ones_like(S))
        supply = o.where(finite, supply, o.ones_like(S))
        a = o.where(dc, o.ones_like(S), supply)
        accept = o.where(fix, a, accept)
        active = o.where(fix, 0.0 * active, active)
        served = o.where(fix, a, 0.0 * a)
        left = left - o.seg_sum(o.take(served, t.merge_turn_leg) * turn, t.merge_turn_out, n_outs)
    return o.where(o.take(short, t.merge_leg_node) > 0.0, accept, o.ones_like(accept))


def step(o: Ops, t: Any, carry: Carry, headway_m: Array, demand_row_vps: Array,
         demand_scale: Array) -> tuple[Carry, StepRecord]:
    """One step of the dynamics (docs/model.md, "One step, in order") before route choice:
    the new carry (shares unchanged) and the step's record. ``headway_m`` (B, L) [m]."""
    dt, is_ctm = t.dt_s, t.is_ctm
    K, L = t.cell_length_m.shape[0], t.link_last_cell.shape[0]
    x, q = carry.vehicles, carry.queue
    hw = clip_headway(o, t, headway_m)
    agg = cell_aggregates(o, t, x, K)
    crit, latency, send, receive, inv_veh = cells(o, t, agg, hw, dt, is_ctm)
    q, entered, _ = demand(o, t, q, carry.entry_share, demand_row_vps, demand_scale, dt)
    # Step 4: legs' sending, priority and ratio; vehicles bound for each turn.
    last = t.link_last_cell
    send_last = o.take(send, last)
    ratio = send_last * o.take(inv_veh, last)  # (B, L)
    oleg_send = o.seg_sum(q[:, 0] + q[:, 1], t.entry_oleg, t.oleg_first_cell.shape[0])
    leg_send = o.concat([send_last, oleg_send], -1)
    cap = t.cell_free_flow_speed_mps * crit
    leg_prio = o.concat([o.take(cap, last), o.take(cap, t.oleg_first_cell)], -1)
    leg_ratio = o.concat([ratio, o.ones_like(oleg_send)], -1)
    src = o.take(x, t.te_src) * carry.split
    turn_veh = o.seg_sum(src[:, 0] + src[:, 1], t.te_turn, t.turn_leg.shape[0])
    is_oleg = t.turn_leg >= L
    turn_flow = o.where(is_oleg, o.take(leg_send, t.turn_leg),
                        turn_veh * o.take(leg_ratio, t.turn_leg))
    # Step 5: node model.
    acc = fifo_diverge(o, t, turn_flow, receive, t.num_legs)
    if t.num_merge_nodes:
        acc_m = merge_nodes(o, t, leg_send, leg_prio, turn_flow, receive, t.max_legs_per_node)
        acc = o.set_at(acc, t.merge_leg, acc_m)
    # Step 6: vehicles move (eq. 2).
    inner = _min(o, send, o.take(receive, t.cell_next_index))  # (B, K): used where the cell has a next
    move = inner * inv_veh
    turning = ratio * acc[:, :L]
    slot_link = t.slot_link
    frac = o.where(t.slot_in_last_cell,
                   o.where(t.slot_exits, o.take(ratio, slot_link), o.take(turning, slot_link)),
                   o.take(move, t.slot_cell))  # (B, M)
    out = x * frac[:, None, :]
    exit_out = o.where(t.slot_exits, out[:, 0] + out[:, 1], 0.0 * frac)
    exit_link = o.seg_sum(exit_out, slot_link, L)
    a_link = acc[:, :L]
    link_sent = send_last * a_link + exit_link * (1.0 - a_link)
    cell_flow = o.where(t.cell_next >= 0, inner, 0.0 * inner)
    cell_flow = o.set_at(cell_flow, last, link_sent) * (1.0 / dt)
    xn = x - out
    xn = o.add_at(xn, t.inner_dst, o.take(out, t.inner_src))
    xn = o.add_at(xn, t.te_dst, o.take(out, t.te_src) * carry.split)
    q_out = q * o.take(acc, t.entry_leg)[:, None, :]
    q_left = q - q_out
    xn = o.add_at(xn, t.entry_slot, q_out)
    exited = exit_out.sum(axis=-1)
    # End of the step: stuck time (no gradient), cell totals, TTT and eq. 8's density sum.
    held = o.seg_sum(agg[:, 0] + agg[:, 1], t.cell_link, L)
    stuck = o.stop(o.where((held > _STUCK_MIN_VEH) & (link_sent < _STUCK_MAX_SENT_VEH),
                           carry.stuck_s + dt, 0.0 * carry.stuck_s))
    agg_new = cell_aggregates(o, t, xn, K)
    veh_new = agg_new[:, 0] + agg_new[:, 1]
    in_network = veh_new.sum(axis=-1)
    queued = (q_left[:, 0] + q_left[:, 1]).sum(axis=-1)
    link_lat = o.seg_sum(latency, t.cell_link, L)
    record = StepRecord(
        ttt_veh_s=(in_network + queued) * dt,
        density_sum_vpm=(veh_new * t.cell_inv_link_length_per_m).sum(axis=-1),
        vehicles_entered=entered,
        vehicles_exited=exited,
        vehicles_in_network=in_network,
        vehicles_queued=queued,
        cell_vehicles=agg_new,
        cell_critical_density_vpm=crit,
        cell_outflow_vps=cell_flow,
        cell_latency_s=latency,
        link_latency_s=link_lat,
        link_sent_veh=link_sent,
    )
    return carry._replace(vehicles=xn, queue=q_left, stuck_s=stuck), record


def route_update(o: Ops, t: Any, carry: Carry, link_latency_s: Array) -> Carry:
    """Step 7, eqs. 5-7 in log space per OD and class, with the exponent ``k μ ℓ_p`` (k the
    update interval), then the split ratios and entry shares that follow. With
    ``t.same_route`` (both classes present, equal μ: their shares start equal and see the same
    path latencies, so they stay equal) one class is computed and serves both."""
    path_lat = o.seg_sum(o.take(link_latency_s, t.path_link_link), t.path_link_path,
                         t.path_od.shape[0])  # eq. 5, (B, P)
    n_cls = 1 if t.same_route else 2
    mu = t.mu_per_class[:n_cls] * t.update_interval_steps
    log_share = carry.log_share[:, :n_cls]
    xp = log_share - mu[None, :, None] * path_lat[:, None, :]
    peak = o.stop(o.seg_max(xp, t.path_od, t.num_ods))  # no derivative: it cancels
    term = o.exp(xp - o.take(peak, t.path_od))
    total = o.seg_sum(term, t.path_od, t.num_ods)
    lsn = xp - o.take(peak + o.log(total), t.path_od)
    shn = o.where(lsn > _LOG_SHARE_ZERO, term * o.take(1.0 / total, t.path_od), 0.0 * term)
    if t.same_route:
        ls, sh = o.concat([lsn, lsn], 1), o.concat([shn, shn], 1)
    else:
        present = t.has_class[None, :, None]
        ls = o.where(present, lsn, carry.log_share)
        sh = o.where(present, shn, carry.share)
    split, eshare = route_weights(o, t, sh)
    return carry._replace(log_share=ls, share=sh, split=split, entry_share=eshare)


def route_weights(o: Ops, t: Any, share: Array) -> tuple[Array, Array]:
    """The node split ratios (B, 2, TE) and origin entry shares (B, 2, E) from the route
    shares (docs/model.md, "Split ratios at nodes"); computed once for both classes where
    their shares are equal and their split weights ω proportional (the same ratios)."""
    E, TE = t.entry_od.shape[0], t.te_src.shape[0]
    one = t.same_route and t.same_split_weights
    sh = share[:, :1] if one else share
    eshare = o.seg_sum(share[:, :1] if t.same_route else share, t.path_entry, E)
    weight = t.split_weight_veh[:sh.shape[1], t.path_od][None] * _max(
        o, sh, _SHARE_FLOOR + 0.0 * sh)  # (B, classes, P)
    w_te = o.seg_sum(o.take(weight, t.path_te_path), t.path_te_te, TE)
    ld_sum = o.seg_sum(w_te, t.te_ld, t.num_ld)
    ld_te = o.take(ld_sum, t.te_ld)
    ok = t.te_split & (ld_te > 0.0)
    split = o.where(ok, w_te * (1.0 / _safe(o, ok, ld_te)), o.ones_like(w_te))
    if one:
        split = o.concat([split, split], 1)
    if t.same_route:
        eshare = o.concat([eshare, eshare], 1)
    return split, eshare
