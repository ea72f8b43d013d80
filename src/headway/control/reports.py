"""The ``optimize.json`` documents of the open-loop optimisers (docs/optimize.md): one function
per method, the same record keys in both.

Every record headway writes about an optimiser run counts the same way: ``evaluations`` is
every simulated episode of the run (the best-constant start's included) and ``seconds`` its
whole wall time [s]; ``constant_evaluations`` / ``constant_seconds`` are the best-constant
start's share and ``search_evaluations`` / ``search_seconds`` the main stage's (CMA-ES or the
gradient iterations). TTT in veh·h, headways in m.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from headway.control.evaluation import baselines, improvement_pct
from headway.control.optimize import OptimizeResult
from headway.core.arrays.params import Params

__all__ = ["departures_from_minimum", "gradient_report", "optimize_report", "run_counts"]


def run_counts(result: OptimizeResult) -> dict[str, Any]:
    """The evaluations and wall time [s] of a run, whole and per stage (module docstring)."""
    init = result.initial
    return {
        "evaluations": result.total_evaluations,
        "seconds": result.total_seconds,
        "constant_evaluations": init.total_evaluations if init is not None else 0,
        "constant_seconds": init.total_seconds if init is not None else 0.0,
        "search_evaluations": result.evaluations,
        "search_seconds": result.seconds,
    }


def _common(result: OptimizeResult, scenario_name: str, params: Params) -> dict[str, Any]:
    """The keys both methods' documents share: TTT of the best, the baselines and the best
    constant [veh·h], improvements [%], counts, seed and the convergence history."""
    base = baselines(params)
    ttt_u, ttt_m = base.uniform.ttt_veh_h, base.minimum.ttt_veh_h
    init = result.initial
    return {
        "scenario": scenario_name,
        "objective": result.objective,
        "best_ttt_veh_h": result.ttt_veh_h,
        "best_density_sum": result.density_sum,
        "uniform_ttt_veh_h": ttt_u,
        "minimum_ttt_veh_h": ttt_m,
        "uniform_density_sum": base.uniform.density_sum,
        "minimum_density_sum": base.minimum.density_sum,
        "best_constant_ttt_veh_h": init.ttt_veh_h if init is not None else None,
        "improvement_vs_uniform_pct": improvement_pct(result.ttt_veh_h, ttt_u),
        "improvement_vs_minimum_pct": improvement_pct(result.ttt_veh_h, ttt_m),
        "start_objective": result.start_value,
        **run_counts(result),
        "seed": result.seed,
        "interrupted": result.interrupted,
        "decisions": int(result.decisions_m.shape[0]),
        "control_interval_steps": params.control_interval_steps,
        "history": [[h.evaluations, h.best_value] for h in result.history],
    }


def optimize_report(result: OptimizeResult, scenario_name: str, params: Params, budget: int,
                    best_global: OptimizeResult | None = None) -> dict[str, Any]:
    """The ``optimize.json`` document of a CMA-ES run: :func:`_common`'s keys, the best
    constant per link [m] and its improvement, the budget, the CMA-ES rate [evaluations/s],
    its path diagnostics and (if given) the best global headway's figures."""
    net = params.network
    init = result.initial
    doc = _common(result, scenario_name, params)
    doc |= {
        "method": "CMA-ES over one AV headway per controllable link per decision",
        "best_objective": result.value,
        "best_constant_headway_m": (dict(zip(net.link_ids, init.constant_m.tolist(), strict=True))
                                    if init is not None else None),
        "improvement_vs_best_constant_pct": (
            improvement_pct(result.ttt_veh_h, init.ttt_veh_h) if init is not None else None),
        "search_evaluations_per_s": result.evaluations_per_s,
        "budget": budget,
        "cma_path_diagnostics": result.cma_diagnostics + (
            init.cma_diagnostics if init is not None else 0),
    }
    if best_global is not None:
        doc["best_global_ttt_veh_h"] = best_global.ttt_veh_h
        doc["best_global_common_headway_m"] = best_global.common_headway_m
        doc["best_global_headway_m"] = dict(zip(net.link_ids, best_global.constant_m.tolist(),
                                                strict=True))
        doc["best_global_evaluations"] = best_global.evaluations
    return doc


def gradient_report(result: OptimizeResult, scenario_name: str, params: Params, iterations: int,
                    learning_rate: float, starts: tuple[str, ...]) -> dict[str, Any]:
    """The ``optimize.json`` document of a gradient run: :func:`_common`'s keys, the
    iterations, the Adam settings and :func:`departures_from_minimum`."""
    doc = _common(result, scenario_name, params)
    doc |= {
        "method": "gradient: projected Adam on the differentiable twin's exact gradients",
        "iterations": sum(h.stage == "gradient" for h in result.history),
        "budget": iterations,
        "learning_rate": learning_rate,
        "starts": list(starts),
        "departures_from_minimum": departures_from_minimum(result, params),
    }
    return doc


def departures_from_minimum(result: OptimizeResult, params: Params,
                            top: int = 10) -> list[dict[str, Any]]:
    """The links whose schedule departs most from their minimum headway: link id, mean
    departure over the horizon [m], the decisions (start times [min]) where it is above 10%
    of the link's range."""
    net = params.network
    lo = np.asarray(net.link_av_headway_min_m)
    span = np.asarray(net.link_av_headway_max_m) - lo
    ctrl = np.asarray(net.link_controllable, dtype=bool) & (span > 0)
    above = np.where(ctrl, result.decisions_m - lo, 0.0)  # (D, L)
    mean = above.mean(axis=0)
    order = [int(i) for i in np.argsort(-mean) if mean[i] > 0][:top]
    minutes = np.arange(result.decisions_m.shape[0]) * params.control_interval_steps * params.dt_s
    out = []
    for i in order:
        when = minutes[above[:, i] > 0.1 * span[i]] / 60.0
        out.append({"link": net.link_ids[i], "mean_above_minimum_m": float(mean[i]),
                    "decision_starts_min": [float(x) for x in when]})
    return out
