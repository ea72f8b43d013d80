"""Static user-equilibrium assignment with the paper's exponential-weights route choice.

This is the "static mode" of the design notes: the route-choice update of paper eqs. 6–7,

    x_p(k+1) = x_p(k) exp(-mu ell_p(k)) / sum_{p' in P_w} x_p'(k) exp(-mu ell_p'(k)),

driven by static BPR link costs ``t_l = t0_l (1 + b_l (x_l / cap_l)^power_l)`` instead of the dynamic
network loading. Here ``x_p`` is the share of OD pair ``w``'s demand ``d_w`` [veh/h] on path ``p``
and ``ell_p = sum_{l in p} t_l`` the path cost (in the TNTP file's time unit, minutes). A fixed
point with every cheapest path in the path set is a Wardrop user equilibrium; convergence is
measured by the relative gap ``(TSTT - SPTT) / TSTT`` with ``TSTT = sum_l x_l t_l`` and
``SPTT = sum_w d_w * (shortest-path cost of w)``.

Algorithm (one iteration)
-------------------------
1. **Shortest paths.** One ``scipy.sparse.csgraph.dijkstra`` call from every origin at the current
   link costs gives ``pi_w`` (for SPTT and the gap) and predecessor trees. Zones (nodes numbered
   below ``<FIRST THRU NODE>``) may not be passed through: every link *into* a zone is redirected
   to a separate sink copy of that zone which has no outgoing link, so a path can end at a zone
   but never leave it again.
2. **Column generation.** For each OD pair whose cheapest path in its set costs more than
   ``pi_w``, the shortest path is traced from the predecessor tree (vectorised over OD pairs) and
   added to the set. It enters with share ``lambda * theta_w`` taken proportionally from the other
   paths; ``theta_w`` is the Newton step of the Beckmann potential along that shift (the "shift
   toward the shortest path" needed because eq. 6 can never give weight to a path whose weight is
   zero).
3. **Exponential weights (eqs. 6–7).** Log-shares are updated as
   ``log x_p <- log x_p - lambda * eta_w * (ell_p - min_P_w ell)`` and renormalised per OD with a
   log-sum-exp, i.e. eq. 6 with rationality ``mu_w = lambda * eta_w``. Subtracting the OD's minimum
   cost changes nothing after normalisation but keeps the exponents ``<= 0``.
4. **Step size.** The rationality of OD ``w`` in iteration ``k`` is
   ``mu_w = lambda_k * rho_w * eta_w`` [1/min]:

   * ``eta_w`` normalises the step by the OD's own cost scale and curvature: it is the Newton step
     of the Beckmann potential ``Phi(x) = sum_l int_0^{x_l} t_l(s) ds`` along the OD's
     exponential-weights direction, ``eta_w = d_w Var_w(ell) / sum_l t'_l (sum_{p in w}
     delta_lp v_p)^2`` with ``v_p = -d_w x_p (ell_p - mean_w ell)`` (the flow change per unit
     ``mu``), capped so that no share shrinks by more than ``exp(-50)`` in one step;
   * ``rho_w in (0, 1]`` damps it for the other OD pairs moving at the same time: it is the ratio
     of OD ``w``'s own curvature to the curvature along the joint move of all OD pairs, where the
     others push the same links the same way (a one-shot Jacobi correction);
   * ``lambda_k in (0, 1]`` is a global factor found by backtracking (halving) until the Armijo
     condition ``Phi(lambda) <= Phi(0) + 1e-4 * lambda * Phi'(0)`` holds. Each iteration starts
     from twice the last accepted ``lambda`` (capped at 1), so it adapts both ways.

   Potential differences are computed link by link with Simpson's rule on ``t`` — free of the
   cancellation that ``Phi(x') - Phi(x)`` would suffer near convergence — and a decrease smaller
   than the float64 round-off of that sum counts as a decrease, so the search does not stall at
   round-off level.

Why it converges (a sketch)
---------------------------
``d Phi / d x_p = ell_p`` (Beckmann), so on each OD's simplex eq. 6 is exactly an entropic
mirror-descent step on ``Phi`` with step ``mu_w / d_w``. Its directional derivative is
``-sum_w mu_w d_w Var_w(ell) <= 0`` (variance under the OD's current shares), zero only when every
used path of every OD has the same cost; the seeding move has derivative
``sum_w theta_w d_w (pi_w - mean_w ell) < 0`` because it moves flow to a strictly cheaper path.
The Armijo backtracking therefore decreases the convex, bounded-below ``Phi`` by a sufficient
amount every iteration; BPR costs are smooth on the bounded feasible set, so the accepted
``lambda`` stays bounded away from zero and the directional derivatives tend to zero: the used
paths of each OD equalise their costs. Eq. 6 never decreases the share of the OD's cheapest path
(its factor ``1 / sum_p x_p exp(-mu delta_p) >= 1``), and column generation keeps a cheapest path
in every set with positive share, so at a limit point the common cost of the used paths is the
shortest-path cost: a Wardrop equilibrium, relative gap 0. There are finitely many simple paths, so
column generation stops adding paths.

The adaptive ``mu_w`` is what makes it fast. With one fixed cost-normalised rationality
(``mu_w = c / pi_w``) eq. 6 converges sublinearly, because paths whose cost is just above the
minimum empty at a rate proportional to their excess cost; measured on SiouxFalls (``c = 1``,
same column generation) the gap is 5e-6 after 1000 iterations and 5e-8 after 10000, against
1e-6 after 100, 7e-9 after 200 and 1e-12 after 365 with the rule above (docs/assignment.md).

Paths whose share falls below ``exp(-40)`` are dropped from the set when it is rebuilt (their flow
is below 1e-17 of the OD demand). OD pairs with origin == destination carry no link flow and are
ignored (Chicago-Sketch has 378 of them).
"""


from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from headway.assignment.problem import (
    PathSet,
    Problem,
    SystemOptimumProblem,
    relative_gap,
    segment_logsumexp,
    segment_min,
)
from headway.assignment.tntp import TntpNetwork, TntpTrips

__all__ = [
    "AssignmentResult",
    "IterationRecord",
    "relative_gap",
    "system_optimum",
    "user_equilibrium",
]
# Armijo constant and backtracking limits for the global step factor lambda.
_ARMIJO_C = 1e-4
_MAX_BACKTRACKS = 40
_EPS = float(np.finfo(np.float64).eps)
# No share may shrink by more than exp(-_MAX_EXPONENT) in one exponential-weights step; this only
# binds where links are (nearly) flow independent and the Newton step is unbounded.
_MAX_EXPONENT = 50.0
# Largest share a new shortest path can take from the others in one iteration (before lambda).
_MAX_SEED = 0.5
# A shortest path is "new" if it is cheaper than every path in the set by this relative margin.
_NEW_PATH_RTOL = 1e-12


@dataclass(frozen=True)
class IterationRecord:
    """Convergence state after an iteration (iteration 0 = all-or-nothing at free-flow costs).

    Attributes:
        iteration: number of route-choice updates performed so far.
        elapsed_s: wall-clock seconds since the solver started (setup included).
        relative_gap: ``(TSTT - SPTT) / TSTT`` at this state (dimensionless).
        tstt: total system travel time ``sum_l x_l t_l`` [veh/h x time unit, i.e. veh·min per
            hour of demand for minute costs].
        num_paths: paths in all OD path sets.
        step: the accepted global step factor ``lambda`` of the update that produced this state
            (0 for iteration 0).
    """

    iteration: int
    elapsed_s: float
    relative_gap: float
    tstt: float
    num_paths: int
    step: float


@dataclass(frozen=True, eq=False)
class AssignmentResult:
    """Outcome of :func:`user_equilibrium`.

    Attributes:
        link_flow: equilibrium flow per link [veh/h], in the network file's link order.
        link_cost: BPR travel time per link at ``link_flow`` [network file's time unit, minutes].
        iterations: route-choice updates performed.
        relative_gap: final ``(TSTT - SPTT) / TSTT``.
        tstt: final total system travel time ``sum_l x_l t_l`` [veh/h x time unit]; divide by 60
            for veh·h when costs are in minutes.
        sptt: ``sum_w d_w pi_w`` at the final costs [veh/h x time unit].
        converged: ``relative_gap <= gap`` was reached (rather than a time or iteration limit).
        history: one record per iteration, starting with iteration 0.
        elapsed_s: wall-clock seconds, setup included.
        num_paths: paths in all OD path sets at the end.
    """

    link_flow: np.ndarray
    link_cost: np.ndarray
    iterations: int
    relative_gap: float
    tstt: float
    sptt: float
    converged: bool
    history: tuple[IterationRecord, ...]
    elapsed_s: float
    num_paths: int



@dataclass(frozen=True, eq=False)
class _Move:
    """One iteration's update, as a function of the global step factor ``lam`` (module doc).

    Attributes:
        log_share: log path shares before the move (``-inf`` for paths just added).
        excess: ``ell_p - min_{P_w} ell`` per path [min].
        eta: per-OD exponential-weights step ``eta_w`` (Newton step times ``rho_w``) [1/min].
        theta: per-OD share given to the new shortest path at ``lam = 1`` (0 if none).
        slope: ``d Phi / d lam`` at ``lam = 0`` [veh/h x min]; negative away from equilibrium.
    """

    log_share: np.ndarray
    excess: np.ndarray
    eta: np.ndarray
    theta: np.ndarray
    slope: float


def _plan_move(
    prob: Problem, paths: PathSet, x: np.ndarray, path_cost: np.ndarray, pi: np.ndarray,
    has_new: bool,
) -> _Move:
    """Per-OD step sizes ``eta_w`` (Newton x coupling damping) and seeds ``theta_w``."""
    num_od, demand = prob.num_od, prob.demand
    od = paths.path_od
    is_new = ~np.isfinite(paths.log_share)  # paths added this iteration have share 0
    share = np.exp(paths.log_share)
    slope = prob.slope(x)

    # Exponential-weights direction dx_p/d eta_w = -d_w x_p (delta_p - mean_w delta) and the
    # Newton step along it, eta_w = d_w Var_w / (sum_l t'_l (OD w's link change)^2).
    min_cost = segment_min(path_cost, od, num_od)
    excess = path_cost - min_cost[od]
    mean_excess = np.bincount(od, weights=share * excess, minlength=num_od)
    centred = np.where(is_new, 0.0, excess - mean_excess[od])
    var = np.bincount(od, weights=share * centred**2, minlength=num_od)
    own_dir = -demand[od] * share * centred  # [veh/h per 1/min]
    own_link_change = paths.od_link_change(own_dir)
    curv = np.bincount(
        paths.group_od, weights=slope[paths.group_link] * own_link_change**2, minlength=num_od
    )
    max_excess = np.zeros(num_od)
    np.maximum.at(max_excess, od, np.where(is_new, 0.0, excess))
    with np.errstate(divide="ignore", invalid="ignore"):
        eta = demand * var / curv
        eta_cap = _MAX_EXPONENT / max_excess
    eta = np.where(np.isfinite(eta) & (curv > 0), np.minimum(eta, eta_cap), eta_cap)
    eta = np.where(var > 0, eta, 0.0)

    # Coupling damping rho_w in (0, 1]: eta_w is Newton for OD w alone, but all ODs move at once
    # and on a shared link the others' changes add to w's. rho_w rescales w's step by (own
    # curvature) / (curvature along the joint move) where the others push the same way; where
    # they push against w's move it stays 1. Without it the global lam has to shrink to the
    # most crowded link's needs and convergence slows several-fold (module doc).
    joint_link_change = np.bincount(
        paths.group_link, weights=eta[paths.group_od] * own_link_change, minlength=prob.num_links
    )
    joint_curv = np.bincount(
        paths.group_od,
        weights=slope[paths.group_link] * own_link_change * joint_link_change[paths.group_link],
        minlength=num_od,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = eta * curv / joint_curv
    eta = eta * np.where(np.isfinite(rho) & (joint_curv > 0), np.minimum(rho, 1.0), 1.0)
    d_phi = float(np.sum(-eta * demand * var))

    # Seeds: Newton step theta_w of the shift of OD demand toward its new shortest path.
    theta = np.zeros(num_od)
    if has_new:
        gets_new = np.zeros(num_od, dtype=bool)
        gets_new[od[is_new]] = True
        seed_curv = paths.od_link_quadratic(np.where(is_new, 1.0, -share), slope) * demand**2
        mean_cost = np.bincount(od, weights=share * path_cost, minlength=num_od)
        with np.errstate(divide="ignore", invalid="ignore"):
            th = demand * (mean_cost - pi) / seed_curv
        th = np.clip(np.where(np.isfinite(th), th, _MAX_SEED), 0.0, _MAX_SEED)
        theta = np.where(gets_new, th, 0.0)
        d_phi += float(np.sum(demand * theta * (pi - mean_cost)))
    return _Move(log_share=paths.log_share, excess=excess, eta=eta, theta=theta, slope=d_phi)


def _moved_log_share(move: _Move, od: np.ndarray, num_od: int, lam: float) -> np.ndarray:
    """Log-shares after the move with factor ``lam``: seeding, then eq. 6, then normalisation."""
    is_new = ~np.isfinite(move.log_share)
    # Seeding: new paths take lam*theta_w of the OD's demand from the others in proportion ...
    ls = move.log_share + np.log1p(-lam * move.theta[od])
    ls[is_new] = np.log(lam * move.theta[od[is_new]])
    # ... then eq. 6 with mu_w = lam * eta_w, costs measured from the OD's cheapest path.
    ls = ls - lam * move.eta[od] * move.excess
    return ls - segment_logsumexp(ls, od, num_od)[od]


def _flows(paths: PathSet, demand: np.ndarray, log_share: np.ndarray) -> np.ndarray:
    """Link flows [veh/h] of the path shares ``exp(log_share)``."""
    return paths.incidence_t @ (demand[paths.path_od] * np.exp(log_share))


def _line_search(
    prob: Problem, paths: PathSet, move: _Move, x: np.ndarray, link_cost: np.ndarray,
    tstt: float, lam: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Armijo backtracking on the global step factor ``lam`` (halved until the potential
    decreases enough); returns ``(log_share, flows, costs, lam)``, or None when no step
    decreases it in floating point."""
    for _ in range(_MAX_BACKTRACKS):
        log_share = _moved_log_share(move, paths.path_od, prob.num_od, lam)
        x_new = _flows(paths, prob.demand, log_share)
        t_new = prob.cost(x_new)
        # Phi(x_new) - Phi(x) link by link with Simpson's rule: no cancellation of two
        # large potentials, and exact for BPR powers up to 3.
        terms = (x_new - x) * (link_cost + 4.0 * prob.cost(0.5 * (x + x_new)) + t_new) / 6.0
        d_phi = float(np.sum(terms))
        # Near equilibrium the terms cancel below what float64 resolves; a decrease hidden
        # in that round-off must not stall the search.
        noise = 64.0 * _EPS * (float(np.sum(np.abs(terms))) + tstt)
        if d_phi <= _ARMIJO_C * lam * move.slope + noise:
            return log_share, x_new, t_new, lam
        lam *= 0.5
    return None


def _add_shortest_paths(
    prob: Problem, paths: PathSet, link_cost: np.ndarray, pi: np.ndarray, pred: np.ndarray
) -> bool:
    """Column generation: add each OD's shortest path where it beats every path in its set
    (with share 0); return whether any was added."""
    path_cost = paths.incidence @ link_cost
    best_in_set = segment_min(path_cost, paths.path_od, prob.num_od)
    needs = np.flatnonzero(best_in_set - pi > _NEW_PATH_RTOL * np.maximum(np.abs(pi), 1e-300))
    if needs.size:
        paths.add(needs, np.full(needs.size, -np.inf), *prob.trace(pred, needs))
    return bool(needs.size)


def user_equilibrium(
    network: TntpNetwork,
    trips: TntpTrips,
    *,
    gap: float = 1e-4,
    max_seconds: float = 600.0,
    max_iterations: int = 100_000,
    progress: Callable[[IterationRecord], None] | None = None,
    system: bool = False,
) -> AssignmentResult:
    """Static user equilibrium by the exponential-weights route choice of paper eqs. 6–7
    (``system=True``: the system optimum, the equilibrium under marginal costs; see
    :func:`system_optimum`).

    See the module docstring for the algorithm, the step-size rule and why it converges.

    Args:
        network: links with BPR parameters (capacity [veh/h], free-flow time [min]).
        trips: OD demand [veh/h]; pairs with origin == destination are ignored.
        gap: stop when the relative gap ``(TSTT - SPTT)/TSTT`` is at or below this.
        max_seconds: stop after this much wall-clock time [s] (checked once per iteration).
        max_iterations: stop after this many route-choice updates.
        progress: called with an :class:`IterationRecord` for the initial all-or-nothing state
            and after every iteration.

    Returns:
        The final state; ``converged`` tells whether ``gap`` was reached. Besides the three
        limits, the solver also stops when no step can decrease the Beckmann potential any
        further in float64 (round-off level, far below any practical gap).

    Raises:
        ValueError: a bad argument, a trip node outside the network, or an unreachable
            destination.
    """
    start = time.perf_counter()
    if not gap >= 0:
        raise ValueError(f"gap must be >= 0, got {gap}")
    prob = SystemOptimumProblem(network, trips) if system else Problem(network, trips)
    paths = PathSet(prob.num_links, prob.num_od)
    demand, num_od = prob.demand, prob.num_od

    # Iteration 0: all-or-nothing at free-flow costs, one path per OD with share 1.
    _, pred = prob.shortest(prob.cost(np.zeros(prob.num_links)))
    all_od = np.arange(num_od)
    paths.add(all_od, np.zeros(num_od), *prob.trace(pred, all_od))
    x = _flows(paths, demand, paths.log_share)
    link_cost = prob.cost(x)

    history: list[IterationRecord] = []
    iteration = 0
    step = 0.0
    last_step = 1.0
    while True:
        pi, pred = prob.shortest(link_cost)
        tstt = float(x @ link_cost)
        sptt = float(demand @ pi)
        record = IterationRecord(iteration=iteration, elapsed_s=time.perf_counter() - start,
                                 relative_gap=relative_gap(tstt, sptt), tstt=tstt,
                                 num_paths=paths.num_paths, step=step)
        history.append(record)
        if progress is not None:
            progress(record)
        if (record.relative_gap <= gap or iteration >= max_iterations
                or record.elapsed_s >= max_seconds):
            break

        has_new = _add_shortest_paths(prob, paths, link_cost, pi, pred)
        move = _plan_move(prob, paths, x, paths.incidence @ link_cost, pi, has_new=has_new)
        if not move.slope < 0:
            break  # no descent direction left: converged to round-off

        accepted = _line_search(prob, paths, move, x, link_cost, tstt, min(1.0, 2.0 * last_step))
        if accepted is None:
            break  # the potential cannot be decreased any further in floating point
        log_share, x_new, t_new, lam = accepted
        paths.log_share = log_share
        x, link_cost = x_new, t_new
        step = last_step = lam
        iteration += 1

    final = history[-1]
    if system:  # report the real link times and TSTT, not the marginal ones
        link_cost = network.link_cost(x)
    return AssignmentResult(
        link_flow=x,
        link_cost=link_cost,
        iterations=iteration,
        relative_gap=final.relative_gap,
        tstt=float(x @ link_cost) if system else final.tstt,
        sptt=sptt,
        converged=final.relative_gap <= gap,
        history=tuple(history),
        elapsed_s=time.perf_counter() - start,
        num_paths=paths.num_paths,
    )


def system_optimum(
    network: TntpNetwork,
    trips: TntpTrips,
    *,
    gap: float = 1e-4,
    max_seconds: float = 600.0,
    max_iterations: int = 100_000,
    progress: Callable[[IterationRecord], None] | None = None,
) -> AssignmentResult:
    """Static system optimum: the link flows of least total travel time ``TSTT = Σ_l x_l
    t_l(x_l)``, found as the user equilibrium under the marginal costs ``t + x t'`` (every
    used path of an OD has the same, least marginal cost). The result's ``link_cost`` and
    ``tstt`` are the real BPR times and TSTT; ``relative_gap`` and the history are those of
    the marginal-cost equilibrium. Arguments as :func:`user_equilibrium`."""
    return user_equilibrium(network, trips, gap=gap, max_seconds=max_seconds,
                            max_iterations=max_iterations, progress=progress, system=True)
