"""Open-loop reference optimisers: the bounds a control engineer asks for.

- :class:`ConstantOptimizer`: the best constant headway per link (grid, coordinate search, then
  CMA-ES over the L controllable links; every candidate set is one batched rollout).
- :class:`ScheduleOptimizer`: the best open-loop schedule, one headway per controllable link per
  decision (a decision holds for ``params.control_interval_steps`` steps), by CMA-ES (``cma``)
  started at the best constant, each population evaluated in ONE batched rollout. On a
  deterministic scenario no feedback policy can beat the best open-loop schedule, so it bounds
  what a learned policy can reach (docs/optimize.md).

Units: headways [m], TTT [veh·h], density sum [veh/m · steps] (paper eq. 8), time [s].
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from headway.control.evaluation import evaluate_schedules, expand_decisions
from headway.core.arrays.params import Params, as_params
from headway.core.scenarios.scenario import Scenario

__all__ = [
    "OBJECTIVES",
    "ConstantOptimizer",
    "HistoryRecord",
    "Objective",
    "OptimizeResult",
    "ProgressCallback",
    "ScheduleOptimizer",
]

Objective = Literal["ttt", "density_sum"]
#: Objectives an optimiser can minimise: TTT [veh·h] or the paper's eq. 8 density sum.
OBJECTIVES: tuple[str, ...] = ("ttt", "density_sum")


@dataclass(frozen=True)
class HistoryRecord:
    """Progress of an optimiser after one batch of candidates (one CMA-ES generation).

    Attributes:
        evaluations: candidates simulated so far.
        best_value: best objective value so far (TTT [veh·h] or density sum).
        batch_best: best value in this batch.
        batch_median: median value in this batch.
        sigma: CMA-ES step size in the [-1, 1] parameter space (NaN outside CMA-ES).
        stage: ``start``, ``grid``, ``coordinate`` or ``cma-es``.
        restart: CMA-ES restart index (0 for the first run).
    """

    evaluations: int
    best_value: float
    batch_best: float
    batch_median: float
    sigma: float
    stage: str
    restart: int = 0


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    """The best open-loop headway found, and how it was found.

    Attributes:
        method: ``"constant"`` (one headway per link) or ``"cma-es"`` (a schedule).
        objective: ``"ttt"`` or ``"density_sum"``.
        decisions_m: (D, L) AV headway per decision [m], already clipped to the link bounds;
            non-controllable links hold the human headway (the dynamics ignores them anyway).
        schedule_m: (T, L) the same per step [m] (what ``schedule.csv`` holds).
        value: objective value of the best (TTT [veh·h] or density sum [veh/m · steps]).
        ttt_veh_h, density_sum: both metrics of the best.
        start_value: objective value of the starting point.
        evaluations: simulations this stage used (each one episode of the scenario); with the
            earlier stage's: :attr:`total_evaluations`.
        seconds: wall time of this stage [s]; with the earlier stage's: :attr:`total_seconds`.
        seed: random seed.
        history: progress, one record per batch.
        interrupted: stopped early by Ctrl-C (the best so far is kept).
        initial: for ``cma-es`` started from a best-constant search, that search's result.
        cma_diagnostics: how often ``cma`` warned that its evolution path left the range it
            expects of a normal sample ("elements of z2[k] are larger than 55"): counted here,
            not shown (docs/optimize.md, "Best schedule", its "Bounds").
        common_headway_m: for ``method="global"``
            (:class:`headway.control.best_global.GlobalHeadwayOptimizer`), the single headway
            searched over [m] (``decisions_m`` holds what each link applies: it clipped to the
            link's bounds).
    """

    method: str
    objective: str
    decisions_m: np.ndarray
    schedule_m: np.ndarray
    value: float
    ttt_veh_h: float
    density_sum: float
    start_value: float
    evaluations: int
    seconds: float
    seed: int
    history: tuple[HistoryRecord, ...] = field(default=())
    interrupted: bool = False
    initial: OptimizeResult | None = None
    common_headway_m: float = math.nan
    cma_diagnostics: int = 0

    @property
    def constant_m(self) -> np.ndarray:
        """(L,) the first decision: for ``method="constant"``, the headway of every step [m]."""
        return self.decisions_m[0]

    @property
    def evaluations_per_s(self) -> float:
        """This stage's evaluations per second of its wall time."""
        return self.evaluations / self.seconds if self.seconds > 0 else float("nan")

    @property
    def total_evaluations(self) -> int:
        """Simulations of the whole search: this stage's and the best-constant start's."""
        return self.evaluations + (self.initial.total_evaluations if self.initial else 0)

    @property
    def total_seconds(self) -> float:
        """Wall time of the whole search [s]: this stage's and the best-constant start's."""
        return self.seconds + (self.initial.total_seconds if self.initial else 0.0)

    def curves(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Convergence curves, one per stage (the best-constant search first when there was
        one): ``(label, evaluations so far, best value so far)``, the evaluations counted from
        the start of the first stage."""
        out = []
        offset = 0
        stages = ((self.initial, "best constant search"),
                  (self, "CMA-ES schedule" if self.method == "cma-es" else "best constant"))
        for res, label in stages:
            if res is None or not res.history:
                continue
            ev = np.array([offset] + [h.evaluations + offset for h in res.history])
            best = np.array([res.history[0].best_value] + [h.best_value for h in res.history])
            out.append((label, ev, best))
            offset = int(ev[-1])
        return out


ProgressCallback = Callable[[HistoryRecord], None]


class _Search:
    """Book-keeping shared by the optimisers: the box, evaluations, best so far, history.

    A candidate is ``z`` in [-1, 1]^(D x n) over the n "free" links (controllable, with
    ``av_headway_max_m > av_headway_min_m``): headway = lo + (z + 1) / 2 (hi - lo).
    """

    def __init__(self, params: Params, n_decisions: int, objective: str,
                 progress: ProgressCallback | None) -> None:
        net = params.network
        self.params = params
        self.lo = np.asarray(net.link_av_headway_min_m, dtype=float)
        self.hi = np.asarray(net.link_av_headway_max_m, dtype=float)
        ctrl = np.asarray(net.link_controllable, dtype=bool)
        self.free = np.flatnonzero(ctrl & (self.hi > self.lo))
        # Fixed links: controllable with an empty range -> its bound; others -> human headway.
        self.base = np.where(ctrl, self.lo, net.link_human_headway_m).astype(float)
        self.D = n_decisions
        self.n = self.D * self.free.size
        self.objective = objective
        self.progress = progress
        self.evaluations = 0
        self.best_value = math.inf
        self.best_z: np.ndarray | None = None
        self.best_metrics = (math.nan, math.nan)
        self.history: list[HistoryRecord] = []
        self.cma_diagnostics = 0

    def decisions(self, z: np.ndarray) -> np.ndarray:
        """(N, n) -> (N, D, L) headways [m]."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        z = np.clip(z.reshape(z.shape[0], self.D, self.free.size), -1.0, 1.0)
        out = np.broadcast_to(self.base, (z.shape[0], self.D, self.base.size)).copy()
        lo, hi = self.lo[self.free], self.hi[self.free]
        out[:, :, self.free] = lo + 0.5 * (z + 1.0) * (hi - lo)
        return out

    def per_step(self, decisions_m: np.ndarray) -> np.ndarray:
        """(N, D, L) -> (N, T, L): a single decision is held for the whole horizon."""
        if self.D == 1:
            T = self.params.horizon_steps
            return np.broadcast_to(decisions_m, (decisions_m.shape[0], T, decisions_m.shape[2]))
        return expand_decisions(decisions_m, self.params)

    def to_z(self, headway_m: np.ndarray) -> np.ndarray:
        """(L,) or (D, L) headways [m] -> (n,) parameters in [-1, 1] (clipped to the box)."""
        h = np.asarray(headway_m, dtype=float)
        if h.ndim == 2 and h.shape[0] == 1:
            h = h[0]
        if h.ndim == 1:
            h = np.broadcast_to(h, (self.D, h.size))
        if h.shape != (self.D, self.base.size):
            raise ValueError(f"initial headway must have shape (L,) or (D={self.D}, "
                             f"L={self.base.size}), got {h.shape}")
        lo, hi = self.lo[self.free], self.hi[self.free]
        z = 2.0 * (h[:, self.free] - lo) / (hi - lo) - 1.0
        return np.clip(z, -1.0, 1.0).reshape(-1)

    def evaluate(self, z: np.ndarray, stage: str, sigma: float = math.nan,
                 restart: int = 0) -> np.ndarray:
        """Simulate the candidates (one batched rollout); update the best; return the values."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        if z.shape[1] != self.n:
            raise ValueError(f"candidates must have {self.n} parameters, got {z.shape[1]}")
        sched = self.per_step(self.decisions(z))
        ttt, dsum = evaluate_schedules(self.params, sched)
        values = ttt if self.objective == "ttt" else dsum
        values = np.where(np.isfinite(values), values, math.inf)
        self.evaluations += z.shape[0]
        i = int(np.argmin(values))
        if values[i] < self.best_value:
            self.best_value = float(values[i])
            self.best_z = np.clip(z[i], -1.0, 1.0).copy()
            self.best_metrics = (float(ttt[i]), float(dsum[i]))
        rec = HistoryRecord(self.evaluations, self.best_value, float(values[i]),
                            float(np.median(values)), float(sigma), stage, restart)
        self.history.append(rec)
        if self.progress is not None:
            self.progress(rec)
        return values

    def result(self, method: str, start_value: float, t0: float, seed: int,
               interrupted: bool, initial: OptimizeResult | None = None) -> OptimizeResult:
        assert self.best_z is not None
        dec = self.decisions(self.best_z)[0]
        dec.setflags(write=False)
        sched = np.ascontiguousarray(self.per_step(dec[None])[0])
        sched.setflags(write=False)
        return OptimizeResult(
            method=method, objective=self.objective, decisions_m=dec, schedule_m=sched,
            value=self.best_value, ttt_veh_h=self.best_metrics[0],
            density_sum=self.best_metrics[1], start_value=start_value,
            evaluations=self.evaluations, seconds=time.perf_counter() - t0, seed=seed,
            history=tuple(self.history), interrupted=interrupted, initial=initial,
            cma_diagnostics=self.cma_diagnostics,
        )

    def _pass_on(self, caught: list[warnings.WarningMessage]) -> None:
        """Count cma's path diagnostics; any other warning is shown as it came."""
        for w in caught:
            if _is_path_diagnostic(w):
                self.cma_diagnostics += 1
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)

    def cma(self, x0: np.ndarray, sigma0: float, budget: int, seed: int,
            popsize: int | None, max_restarts: int, diagonal: bool = False) -> None:
        """CMA-ES in [-1, 1]^n from ``x0`` until ``budget`` more evaluations are used; restarts
        (population doubled, IPOP) when CMA-ES stops early. Candidates are ``es.ask()``ed in
        the box (``cma``'s BoundTransform), each population is one batched rollout."""
        import cma  # imported here: only the optimisers need it

        if self.n < 2 or budget <= 0:  # cma does not do 1-D; the grid covers it
            return
        stop_at = self.evaluations + budget
        rng = np.random.default_rng(seed)
        lam = popsize
        mean = np.asarray(x0, dtype=float)
        for restart in range(max_restarts + 1):
            remaining = stop_at - self.evaluations
            if remaining <= 1:
                break
            opts: dict[str, Any] = {
                "bounds": [-1.0, 1.0],
                "randn": lambda *size: rng.standard_normal(size),
                "seed": np.nan,  # randomness only from rng above, not numpy's global state
                "verbose": -9,
                "verb_log": 0,
                "verb_disp": 0,
                "maxfevals": remaining,
                "tolflatfitness": 3,
            }
            if diagonal:  # separable CMA-ES: O(n) per sample, learns faster in high dimension
                opts["CMA_diagonal"] = True
            if lam is not None:
                opts["popsize"] = int(lam)
            es = cma.CMAEvolutionStrategy(mean, sigma0, opts)
            lam = int(es.popsize)
            while not es.stop() and self.evaluations < stop_at:
                X = np.asarray(es.ask())
                X = X[: max(stop_at - self.evaluations, 0)]
                if X.shape[0] < es.popsize:  # budget ends mid-generation: evaluate, don't tell
                    self.evaluate(X, "cma-es", es.sigma, restart)
                    break
                values = self.evaluate(X, "cma-es", es.sigma, restart)
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    es.tell(list(X), values.tolist())
                self._pass_on(caught)
            if self.evaluations >= stop_at:
                break
            if all(r.batch_best == r.batch_median for r in self.history[-3:]):
                break  # flat objective: the headway does not matter here
            lam *= 2
            mean = self.best_z.copy() if self.best_z is not None else mean


def _is_path_diagnostic(w: warnings.WarningMessage) -> bool:
    """cma's note that an element of its evolution path is beyond 7 (as a normal sample would
    not be): it grows on the coordinates the search keeps pushing into a bound
    (docs/optimize.md, "Best schedule", its "Bounds")."""
    return issubclass(w.category, UserWarning) and "elements of z2[k] are larger than" in str(
        w.message)


def _check_common(opt: ConstantOptimizer | ScheduleOptimizer) -> None:
    """Check the settings both optimisers have, and store numbers as plain Python numbers
    (``popsize=None``: cma's default)."""
    budget, seed, sigma0, popsize = opt.budget, opt.seed, opt.sigma0, opt.popsize
    if isinstance(budget, bool) or not isinstance(budget, int | np.integer) or budget < 1:
        raise ValueError(f"budget must be a positive integer (evaluations), got {budget!r}")
    if opt.objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got "
                         f"{opt.objective!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not (isinstance(sigma0, int | float) and 0 < sigma0 <= 2):
        raise ValueError(f"sigma0 must be in (0, 2], got {sigma0!r}")
    if popsize is not None and (not isinstance(popsize, int) or popsize < 2):
        raise ValueError(f"popsize must be an integer >= 2, got {popsize!r}")
    for name, value in (("budget", int(budget)), ("seed", int(seed)), ("sigma0", float(sigma0))):
        object.__setattr__(opt, name, value)


def _sweep_values(grid: np.ndarray, current: float, per_link: int) -> np.ndarray:
    """The values one link tries in a coordinate sweep: every grid value but its current one,
    or, when the budget left cannot give every link all of them (``per_link`` = evaluations
    left // links), ``per_link`` of them spread evenly over the grid, so that every link is
    tried (a sweep cut short would leave the links at the end of the list untried). With no
    room for one value per link, all of them (the sweep is then cut at the budget)."""
    others = grid[grid != current]
    if per_link < 1 or per_link >= others.size:
        return others
    return others[np.round(np.linspace(0, others.size - 1, per_link)).astype(np.int64)]


@dataclass(frozen=True)
class ConstantOptimizer:
    """The best constant AV headway per controllable link (one value per link for the episode).

    Method, within ``budget`` evaluations, each stage one batched rollout: (1) the uniform,
    minimum and maximum headways and a grid of ``grid_points`` common values (every link at the
    same fraction of its range); (2) coordinate sweeps: every single-link change to one of
    ``grid_points`` values (fewer, spread over the range, when the budget left cannot pay for
    all of them on every link), plus the combination of each link's best change, repeated
    while it improves; (3) CMA-ES over the n links in [-1, 1]^n, from the best, with what is left.
    The result is never worse than the uniform or the minimum headway (both are candidates).

    Args:
        budget: simulations allowed [evaluations], >= 3.
        objective: ``"ttt"`` (TTT [veh·h]) or ``"density_sum"`` (paper eq. 8).
        grid_points: values per link in the grid and the sweeps, >= 2.
        sigma0: initial CMA-ES step in [-1, 1] units.
        popsize: CMA-ES population (16: a batch big enough to amortise the rollout overhead).
        seed: random seed of CMA-ES.
    """

    budget: int = 300
    objective: Objective = "ttt"
    grid_points: int = 10
    sigma0: float = 0.2
    popsize: int = 16
    seed: int = 0

    def __post_init__(self) -> None:
        _check_common(self)
        if self.budget < 3:
            raise ValueError(f"budget must be >= 3 (uniform, minimum, maximum), got {self.budget}")
        if not isinstance(self.grid_points, int) or self.grid_points < 2:
            raise ValueError(f"grid_points must be an integer >= 2, got {self.grid_points!r}")

    def optimize(self, scenario_or_params: Scenario | Params,
                 progress: ProgressCallback | None = None) -> OptimizeResult:
        """Search; return the best constant (``result.constant_m``, [m]) with its metrics."""
        p = as_params(scenario_or_params)
        t0 = time.perf_counter()
        s = _Search(p, 1, self.objective, progress)
        net = p.network
        n = s.free.size
        interrupted = False
        start_value = math.nan
        try:
            # (1) baselines and the common grid.
            starts = [s.to_z(net.link_human_headway_m), s.to_z(s.lo), s.to_z(s.hi)]
            grid = np.linspace(-1.0, 1.0, self.grid_points)
            cand = np.array(starts + [np.full(n, g) for g in grid])[: self.budget if n else 1]
            values = s.evaluate(cand, "grid")
            start_value = float(values[0])
            # (2) coordinate sweeps from the best.
            while n > 0 and s.evaluations < self.budget:
                assert s.best_z is not None  # the grid set it
                z0 = s.best_z.copy()
                before = s.best_value
                room = self.budget - s.evaluations
                trial, owner = [], []
                for j in range(n):
                    for g in _sweep_values(grid, z0[j], room // n):
                        z = z0.copy()
                        z[j] = g
                        trial.append(z)
                        owner.append(j)
                trial_z = np.array(trial)[:room]
                owners = np.array(owner)[:room]
                vals = s.evaluate(trial_z, "coordinate")
                # Each link's best single change, all combined: one more candidate.
                if n > 1 and s.evaluations < self.budget:
                    combo = z0.copy()
                    for j in range(n):
                        mine = np.flatnonzero(owners == j)
                        if mine.size:
                            k = mine[int(np.argmin(vals[mine]))]
                            if vals[k] < before:
                                combo[j] = trial_z[k, j]
                    if not np.array_equal(combo, z0):
                        s.evaluate(combo[None], "coordinate")
                if s.best_value >= before:
                    break
            # (3) CMA-ES polish over the n links.
            if n >= 2 and s.evaluations < self.budget and s.best_z is not None:
                s.cma(s.best_z, self.sigma0, self.budget - s.evaluations, self.seed,
                      self.popsize, 2)
        except KeyboardInterrupt:
            interrupted = True
            if s.best_z is None:
                raise
        return s.result("constant", start_value, t0, self.seed, interrupted)


@dataclass(frozen=True)
class ScheduleOptimizer:
    """The best open-loop schedule by CMA-ES: one AV headway per controllable link per decision.

    Parameterisation: z in [-1, 1]^(D x n) (D decisions, n controllable links with a non-empty
    range), headway = lo + (z + 1) / 2 (hi - lo); ``cma``'s BoundTransform keeps every candidate
    in the box. The initial mean is the best constant per link (a :class:`ConstantOptimizer` run
    with ``constant_budget``, unless ``initial_m`` is given); the starting point is evaluated
    first, so the result is never worse than it. Each population is simulated in ONE batched
    rollout (``record_cells=False``). When CMA-ES stops before the budget it restarts from the
    best with a doubled population (IPOP), at most ``max_restarts`` times.

    Args:
        budget: schedule simulations allowed for CMA-ES [evaluations] (the best-constant
            search's are counted separately, in ``result.initial.evaluations``).
        objective: ``"ttt"`` (TTT [veh·h]) or ``"density_sum"`` (paper eq. 8).
        popsize: CMA-ES population (None: cma's default 4 + 3 ln(D n); 32 measured as good and
            cheap: a bigger batch amortises the per-step Python overhead of a rollout).
        sigma0: initial step in [-1, 1] units (0.25 = 12.5% of each link's range).
        diagonal: separable (diagonal-covariance) CMA-ES. With D n ~ 100-160 parameters and a
            few thousand evaluations a full covariance is never learnt; the diagonal variant
            reached better schedules on braess8-paper and costs 3x less per generation.
        constant_budget: evaluations of the best-constant search that gives the initial mean.
        max_restarts: CMA-ES restarts allowed.
        seed: random seed (CMA-ES sampling and the best-constant search).
    """

    budget: int = 3000
    objective: Objective = "ttt"
    popsize: int | None = 32
    sigma0: float = 0.25
    diagonal: bool = True
    constant_budget: int = 300
    max_restarts: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        _check_common(self)
        if not isinstance(self.constant_budget, int) or self.constant_budget < 3:
            raise ValueError(
                f"constant_budget must be an integer >= 3, got {self.constant_budget!r}")
        if not isinstance(self.max_restarts, int) or self.max_restarts < 0:
            raise ValueError(f"max_restarts must be an integer >= 0, got {self.max_restarts!r}")

    def optimize(self, scenario_or_params: Scenario | Params,
                 initial_m: np.ndarray | None = None,
                 progress: ProgressCallback | None = None,
                 constant_progress: ProgressCallback | None = None) -> OptimizeResult:
        """Search; return the best schedule (``result.schedule_m`` (T, L) [m]) with its metrics.

        Args:
            initial_m: starting headways, (L,) constant or (D, L) per decision [m]; default the
                best constant per link.
            progress: called after each CMA-ES generation.
            constant_progress: called during the best-constant search.
        """
        p = as_params(scenario_or_params)
        t0 = time.perf_counter()
        initial = None
        if initial_m is None:
            initial = ConstantOptimizer(self.constant_budget, self.objective,
                                        seed=self.seed).optimize(p, constant_progress)
            initial_m = initial.decisions_m
            t0 = time.perf_counter()
        stopped = initial is not None and initial.interrupted
        s = _Search(p, p.num_decisions, self.objective, progress)
        x0 = s.to_z(initial_m)
        interrupted = False
        start_value = math.nan
        try:
            start_value = float(s.evaluate(x0[None], "start")[0])
            if s.n >= 2 and self.budget > 1 and not stopped:
                s.cma(x0, self.sigma0, self.budget - 1, self.seed, self.popsize,
                      self.max_restarts, self.diagonal)
        except KeyboardInterrupt:
            interrupted = True
            if s.best_z is None:
                raise
        return s.result("cma-es", start_value, t0, self.seed, interrupted or stopped, initial)



