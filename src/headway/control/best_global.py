"""The best single AV headway for all controllable links (``-c best-global``): a
one-dimensional search, each link's value clipped to its own bounds, every grid one batched
rollout (docs/optimize.md). Units: headways [m], TTT [veh·h], time [s].
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from headway.control.evaluation import evaluate_schedules
from headway.control.optimize import (
    OBJECTIVES,
    HistoryRecord,
    Objective,
    OptimizeResult,
    ProgressCallback,
)
from headway.core.arrays.params import Params, as_params
from headway.core.scenarios.scenario import Scenario

__all__ = ["GlobalHeadwayOptimizer", "search_1d"]


def search_1d(f: Callable[[np.ndarray], np.ndarray], lo: float, hi: float, grid_points: int,
              refinements: int, extra: np.ndarray | None = None,
              progress: Callable[[np.ndarray, np.ndarray], None] | None = None,
              ) -> tuple[float, float, int]:
    """Minimise a one-dimensional function by successive grids: ``grid_points`` values spanning
    ``[lo, hi]`` (plus ``extra`` candidates), then ``refinements`` times the same number of
    values between the neighbours of the best so far. Each grid is one call of ``f`` ((N,)
    values -> (N,) objective). Ties go to the smallest value.

    Returns:
        ``(x_best, f_best, evaluations)``.
    """
    xs = np.linspace(lo, hi, grid_points)
    if extra is not None:
        xs = np.unique(np.concatenate([xs, np.clip(extra, lo, hi)]))
    step = (hi - lo) / (grid_points - 1) if grid_points > 1 else 0.0
    best_x, best_f, evaluations = math.nan, math.inf, 0
    for _ in range(refinements + 1):
        fx = np.asarray(f(xs), dtype=float)
        fx = np.where(np.isfinite(fx), fx, math.inf)
        evaluations += xs.size
        if progress is not None:
            progress(xs, fx)
        i = int(np.argmin(fx))  # first minimum: xs is sorted, so the smallest value wins ties
        if fx[i] < best_f or (fx[i] == best_f and xs[i] < best_x):
            best_x, best_f = float(xs[i]), float(fx[i])
        if step <= 0:
            break
        xs = np.linspace(max(lo, best_x - step), min(hi, best_x + step), grid_points)
        step = 2.0 * step / (grid_points - 1)
    return best_x, best_f, evaluations


@dataclass(frozen=True)
class GlobalHeadwayOptimizer:
    """The best single AV headway h for all controllable links: link l applies
    ``clip(h, β_min,l, β_max,l)`` [m] for the whole episode.

    Method (:func:`search_1d`): ``grid_points`` values of h spanning the smallest minimum to the
    largest maximum over the controllable links, plus the human headways (so that the uniform
    baseline is a candidate when the links share one human headway), then ``refinements``
    finer grids around the best; each grid is one batched rollout. The smallest minimum is a
    candidate, so the result is never worse than the minimum-headway baseline.

    Args:
        grid_points: values per grid, >= 3.
        refinements: finer grids after the first, >= 0.
        objective: ``"ttt"`` (TTT [veh·h]) or ``"density_sum"`` (paper eq. 8).
    """

    grid_points: int = 17
    refinements: int = 3
    objective: Objective = "ttt"

    def __post_init__(self) -> None:
        if isinstance(self.grid_points, bool) or not isinstance(self.grid_points, int) or \
                self.grid_points < 3:
            raise ValueError(f"grid_points must be an integer >= 3, got {self.grid_points!r}")
        if isinstance(self.refinements, bool) or not isinstance(self.refinements, int) or \
                self.refinements < 0:
            raise ValueError(f"refinements must be an integer >= 0, got {self.refinements!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got "
                             f"{self.objective!r}")

    def rows_m(self, params: Params, headway_m: np.ndarray) -> np.ndarray:
        """(N,) common headways [m] -> (N, L) what each link applies [m] (non-controllable
        links: the human headway, which the dynamics uses there anyway)."""
        net = params.network
        h = np.asarray(headway_m, dtype=float)[:, None]
        rows = np.clip(h, net.link_av_headway_min_m, net.link_av_headway_max_m)
        return np.where(net.link_controllable, rows, net.link_human_headway_m)

    def optimize(self, scenario_or_params: Scenario | Params,
                 progress: ProgressCallback | None = None) -> OptimizeResult:
        """Search; ``result.common_headway_m`` is h [m], ``result.constant_m`` the (L,) applied
        headways [m].

        Raises:
            ValueError: the scenario has no controllable link.
        """
        p = as_params(scenario_or_params)
        net = p.network
        ctrl = np.asarray(net.link_controllable, dtype=bool)
        if not ctrl.any():
            raise ValueError("the scenario has no controllable link")
        t0 = time.perf_counter()
        lo = float(net.link_av_headway_min_m[ctrl].min())
        hi = float(net.link_av_headway_max_m[ctrl].max())
        history: list[HistoryRecord] = []
        metrics: dict[float, tuple[float, float]] = {}

        def objective(xs: np.ndarray) -> np.ndarray:
            ttt, dsum = evaluate_schedules(p, self.rows_m(p, xs))
            metrics.update({float(x): (float(a), float(b)) for x, a, b in zip(xs, ttt, dsum,
                                                                                strict=True)})
            return ttt if self.objective == "ttt" else dsum

        def on_grid(xs: np.ndarray, fx: np.ndarray) -> None:
            prev = history[-1].evaluations if history else 0
            best = min(float(fx.min()), history[-1].best_value if history else math.inf)
            rec = HistoryRecord(prev + xs.size, best, float(fx.min()), float(np.median(fx)),
                                math.nan, "grid")
            history.append(rec)
            if progress is not None:
                progress(rec)

        h, value, evaluations = search_1d(objective, lo, hi, self.grid_points, self.refinements,
                                          np.unique(net.link_human_headway_m[ctrl]), on_grid)
        dec = self.rows_m(p, np.array([h]))
        dec.setflags(write=False)
        sched = np.ascontiguousarray(np.broadcast_to(dec, (p.horizon_steps, net.num_links)))
        sched.setflags(write=False)
        ttt, dsum = metrics[h]
        return OptimizeResult(
            method="global", objective=self.objective, decisions_m=dec, schedule_m=sched,
            value=value, ttt_veh_h=ttt, density_sum=dsum, start_value=history[0].batch_best,
            evaluations=evaluations, seconds=time.perf_counter() - t0, seed=0,
            history=tuple(history), common_headway_m=h,
        )
