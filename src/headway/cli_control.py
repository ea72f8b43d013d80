"""``headway optimize`` and ``headway evaluate``: open-loop references and controller comparison.

The lead registers :func:`optimize` and :func:`evaluate` on the main typer app. Bad input prints
one line ``error: ...`` on stderr and exits with code 2 (no traceback); ``--json`` prints pure
JSON on stdout (progress, if any, goes to stderr).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from headway.control import (
    OBJECTIVES,
    Evaluation,
    HistoryRecord,
    OptimizeResult,
    ScheduleOptimizer,
    evaluate_controllers,
    evaluate_schedules,
    improvement_pct,
    plot_convergence,
)
from headway.core.files import atomic_write_json, atomic_write_text
from headway.core.params import Params, make_params
from headway.core.parse import load_scenario
from headway.core.scenario import Scenario
from headway.core.schedule import schedule_to_csv
from headway.core.spec import ScenarioError

__all__ = ["evaluate", "evaluation_table", "optimize", "optimize_report"]


def _fail(message: str) -> typer.Exit:
    """Print one ``error: ...`` line to stderr; return the exit to raise (code 2)."""
    print(f"error: {message}", file=sys.stderr)
    return typer.Exit(2)


def _load(scenario: str) -> tuple[Scenario, Params]:
    try:
        sc = load_scenario(scenario)
        return sc, make_params(sc)
    except ScenarioError as exc:
        raise _fail(str(exc)) from None
    except (OSError, ValueError) as exc:
        raise _fail(f"{scenario}: {exc}") from None


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


# ---------------------------------------------------------------------------- optimize


def optimize_report(result: OptimizeResult, scenario: Scenario, params: Params,
                    budget: int) -> dict[str, Any]:
    """The ``optimize.json`` document: best, uniform, minimum and best-constant TTT [veh·h],
    improvements [%], evaluations, wall time [s], seed, settings and the convergence history."""
    net = params.network
    base = np.stack([net.link_human_headway_m, net.link_av_headway_min_m])
    (ttt_u, ttt_m), (ds_u, ds_m) = evaluate_schedules(params, base)
    init = result.initial
    const_ev = init.evaluations if init is not None else 0
    const_s = init.seconds if init is not None else 0.0
    doc: dict[str, Any] = {
        "scenario": scenario.name,
        "objective": result.objective,
        "method": "CMA-ES over one AV headway per controllable link per decision",
        "best_ttt_veh_h": result.ttt_veh_h,
        "best_density_sum": result.density_sum,
        "uniform_ttt_veh_h": float(ttt_u),
        "minimum_ttt_veh_h": float(ttt_m),
        "uniform_density_sum": float(ds_u),
        "minimum_density_sum": float(ds_m),
        "best_constant_ttt_veh_h": init.ttt_veh_h if init is not None else None,
        "best_constant_headway_m": (
            dict(zip(net.link_ids, init.constant_m.tolist(), strict=True))
            if init is not None else None
        ),
        "improvement_vs_uniform_pct": _num(improvement_pct(result.ttt_veh_h, ttt_u)),
        "improvement_vs_minimum_pct": _num(improvement_pct(result.ttt_veh_h, ttt_m)),
        "improvement_vs_best_constant_pct": (
            _num(improvement_pct(result.ttt_veh_h, init.ttt_veh_h)) if init is not None else None
        ),
        "start_objective": result.start_value,
        "best_objective": result.value,
        "evaluations": result.evaluations,
        "constant_evaluations": const_ev,
        "total_evaluations": result.evaluations + const_ev,
        "seconds": result.seconds + const_s,
        "cma_seconds": result.seconds,
        "evaluations_per_s": _num(result.evaluations_per_s),
        "seed": result.seed,
        "budget": budget,
        "interrupted": result.interrupted,
        "decisions": int(result.decisions_m.shape[0]),
        "control_interval_steps": params.control_interval_steps,
        "history": [[h.evaluations, h.best_value] for h in result.history],
    }
    return doc


def optimize(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or TOML path.")],
    budget: Annotated[
        int, typer.Option("--budget", help="CMA-ES evaluations (simulated episodes).")
    ] = 3000,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Output folder (default runs/optimize/<scenario>)."),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed.")] = 0,
    objective: Annotated[
        str, typer.Option("--objective", help="ttt (TTT, veh·h) or density_sum (paper eq. 8).")
    ] = "ttt",
    popsize: Annotated[int, typer.Option("--popsize", help="CMA-ES population.")] = 32,
    sigma: Annotated[
        float, typer.Option("--sigma", help="Initial CMA-ES step, in [-1, 1] box units.")
    ] = 0.25,
    constant_budget: Annotated[
        int, typer.Option("--constant-budget", help="Evaluations of the best-constant search.")
    ] = 300,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print optimize.json on stdout instead of a summary.")
    ] = False,
) -> None:
    """Best open-loop AV-headway schedule by CMA-ES (started at the best constant per link).

    Writes DIR/schedule.csv (for `headway simulate --headway`), DIR/best_constant.csv,
    DIR/optimize.json and DIR/convergence.png.
    """
    if objective not in OBJECTIVES:
        raise _fail(f"--objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if budget < 1:
        raise _fail(f"--budget must be a positive number of evaluations, got {budget}")
    if constant_budget < 3:
        raise _fail(f"--constant-budget must be at least 3, got {constant_budget}")
    if popsize < 2:
        raise _fail(f"--popsize must be at least 2, got {popsize}")
    if not (math.isfinite(sigma) and 0 < sigma <= 2):
        raise _fail(f"--sigma must be in (0, 2], got {sigma}")
    if seed < 0:
        raise _fail(f"--seed must be non-negative, got {seed}")
    sc, params = _load(scenario)
    out_dir = Path(out) if out is not None else Path("runs") / "optimize" / sc.name
    if out_dir.exists() and not out_dir.is_dir():
        raise _fail(f"--out {out_dir}: exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _fail(f"--out {out_dir}: {exc.strerror or exc}") from None

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    progress = Progress(
        TextColumn("[bold]{task.description:<14}"), BarColumn(),
        TextColumn("{task.completed:>6.0f}/{task.total:.0f} evals  best {task.fields[best]:.3f}"),
        TimeElapsedColumn(), console=console, transient=False,
    )
    t_const = progress.add_task("best constant", total=constant_budget, best=float("nan"))
    t_cma = progress.add_task("CMA-ES", total=budget, best=float("nan"), start=False)

    def on_constant(rec: HistoryRecord) -> None:
        progress.update(t_const, completed=rec.evaluations, best=rec.best_value)

    def on_cma(rec: HistoryRecord) -> None:
        if rec.stage == "start":
            progress.update(t_const, completed=constant_budget)
            progress.start_task(t_cma)
        progress.update(t_cma, completed=rec.evaluations, best=rec.best_value)

    opt = ScheduleOptimizer(budget=budget, objective=objective, popsize=popsize, sigma0=sigma,
                            constant_budget=constant_budget, seed=seed)
    t0 = time.perf_counter()
    with progress:
        result = opt.optimize(params, progress=on_cma, constant_progress=on_constant)
    wall = time.perf_counter() - t0

    doc = optimize_report(result, sc, params, budget)
    doc["wall_seconds"] = wall
    doc["files"] = ["schedule.csv", "best_constant.csv", "optimize.json", "convergence.png"]
    atomic_write_text(out_dir / "schedule.csv", schedule_to_csv(result.schedule_m, params))
    if result.initial is not None:
        atomic_write_text(out_dir / "best_constant.csv",
                          schedule_to_csv(result.initial.schedule_m, params))
    atomic_write_json(out_dir / "optimize.json", doc)
    key = "ttt_veh_h" if result.objective == "ttt" else "density_sum"
    refs = {"uniform": doc[f"uniform_{key}"], "minimum": doc[f"minimum_{key}"]}
    plot_convergence(result, out_dir / "convergence.png", refs,
                     title=f"{sc.name}: best open-loop schedule (CMA-ES)")

    if json_out:
        typer.echo(json.dumps(doc))
        return
    typer.echo(f"scenario {sc.name}: {doc['decisions']} decisions x "
               f"{int(np.count_nonzero(params.network.link_controllable))} controllable links, "
               f"objective {result.objective}")
    rows = [("uniform", doc["uniform_ttt_veh_h"]), ("minimum", doc["minimum_ttt_veh_h"])]
    if result.initial is not None:
        rows.append(("best constant", result.initial.ttt_veh_h))
    rows.append(("CMA-ES schedule", result.ttt_veh_h))
    typer.echo(f"  {'':16s} {'TTT [veh·h]':>12s} {'vs uniform':>11s} {'vs minimum':>11s}")
    for name, ttt in rows:
        typer.echo(f"  {name:16s} {ttt:12.3f} {improvement_pct(ttt, doc['uniform_ttt_veh_h']):10.2f}%"
                   f" {improvement_pct(ttt, doc['minimum_ttt_veh_h']):10.2f}%")
    typer.echo(f"  evaluations {doc['total_evaluations']} ({doc['constant_evaluations']} best "
               f"constant + {doc['evaluations']} CMA-ES) in {doc['seconds']:.1f} s "
               f"({doc['evaluations_per_s'] or float('nan'):.0f} CMA-ES evals/s), seed {seed}"
               + (" [interrupted: best so far]" if result.interrupted else ""))
    typer.echo(f"  wrote {', '.join(doc['files'])} to {out_dir}")


# ---------------------------------------------------------------------------- evaluate


def evaluation_table(rows: list[Evaluation]) -> str:
    """Plain-text table of :func:`headway.control.evaluate_controllers` rows; the last column is
    the gap to the best controller in the table [%] (0 for the best)."""
    best = min((r.ttt_veh_h for r in rows), default=math.nan)
    width = max([len("controller")] + [len(r.controller) for r in rows])
    head = (f"{'controller':<{width}s}  {'TTT [veh·h]':>12s}  {'density sum':>12s}  "
            f"{'vehicles left':>13s}  {'vs uniform':>10s}  {'vs minimum':>10s}  {'gap to best':>11s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        gap = 100.0 * (r.ttt_veh_h - best) / best if best else math.nan
        lines.append(
            f"{r.controller:<{width}s}  {r.ttt_veh_h:12.3f}  {r.density_sum:12.3f}  "
            f"{r.vehicles_left:13.1f}  {r.improvement_vs_uniform_pct:9.2f}%  "
            f"{r.improvement_vs_minimum_pct:9.2f}%  {gap:10.2f}%"
        )
    return "\n".join(lines)


def evaluate(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or TOML path.")],
    controller: Annotated[
        list[str] | None,
        typer.Option(
            "--controller", "-c",
            help="uniform | minimum | maximum | constant:<m>[,<m>...] | <m> | schedule.csv | "
                 "DIR/model.zip (repeatable; default: uniform and minimum).",
        ),
    ] = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print a JSON list instead of the table.")
    ] = False,
) -> None:
    """Compare controllers on a scenario: TTT, density sum, vehicles left, % vs the baselines.

    Improvements are 100 (baseline - TTT) / baseline: positive means fewer veh·h than the
    baseline. Pass the optimiser's schedule.csv to see how close a policy gets to that bound.
    """
    sc, params = _load(scenario)
    specs = list(controller) if controller else ["uniform", "minimum"]
    try:
        rows = evaluate_controllers(params, specs)
    except ImportError as exc:
        raise _fail(f"a learned controller needs stable-baselines3 (the rl extra): {exc}") from None
    except (ValueError, TypeError) as exc:
        raise _fail(str(exc)) from None
    if json_out:
        typer.echo(json.dumps([r.as_json() for r in rows]))
        return
    typer.echo(f"scenario {sc.name}: {params.horizon_steps} steps of {params.dt_s:g} s; "
               "improvement = 100 (baseline - TTT) / baseline")
    typer.echo(evaluation_table(rows))
