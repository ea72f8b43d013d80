"""``headway optimize`` and ``headway evaluate``: open-loop references and controller comparison.

``--json`` prints pure JSON on stdout (progress, if any, goes to stderr).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from headway.cli.errors import fail, load_or_fail, option_message
from headway.cli.optimize_gradient import echo_ttt_rows, optimize_by_gradient
from headway.control.best_global import GlobalHeadwayOptimizer
from headway.control.evaluation import (
    Evaluation,
    evaluate_controllers,
    evaluate_on_days,
    improvement_pct,
)
from headway.control.optimize import HistoryRecord, OptimizeResult, ScheduleOptimizer
from headway.control.reports import optimize_report
from headway.core.arrays.days import (
    DEFAULT_ORIGIN_SCALE,
    DEFAULT_PEAK_SHIFT_S,
    TEST_SEED_START,
    DayVariation,
)
from headway.core.arrays.params import Params
from headway.core.files import (
    FolderInUseError,
    Interrupted,
    atomic_write_json,
    atomic_write_text,
    check_out_folder,
    json_ready,
    staged_folder,
)
from headway.core.scenarios.scenario import Scenario
from headway.core.simulation.schedule import schedule_to_csv
from headway.rl.specs import controller_from_spec
from headway.viz import text
from headway.viz.plots import plot_convergence

__all__ = ["evaluate", "evaluation_table", "optimize"]


# ---------------------------------------------------------------------------- optimize


def optimize(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or TOML path.")],
    budget: Annotated[
        int | None,
        typer.Option("--budget", help="CMA-ES evaluations (simulated episodes; default 3000), or "
                     "with --method gradient Adam iterations (default 200)."),
    ] = None,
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
    method: Annotated[
        str, typer.Option("--method", help="cma-es (sampling) or gradient (projected Adam on the "
                          "differentiable twin's exact gradients, docs/optimize.md).")
    ] = "cma-es",
    lr: Annotated[
        float, typer.Option("--lr", help="Gradient: first Adam step, in box units.")
    ] = 0.05,
    starts: Annotated[
        str, typer.Option("--starts", help="Gradient: comma-separated starts among minimum, "
                          "uniform, constant.")
    ] = "minimum,uniform,constant",
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="Gradient: stop after this many seconds.")
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Gradient: go on from DIR/gradient_state.npz.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Replace the --out folder if it already holds files.")
    ] = False,
) -> None:
    """Best open-loop AV-headway schedule by CMA-ES (started at the best constant per link) or
    by exact gradients (--method gradient).

    Writes DIR/schedule.csv (for `headway simulate --headway`), DIR/best_constant.csv,
    DIR/optimize.json and DIR/convergence.png: whole or not at all; a DIR that already holds
    files is refused unless --force replaces it.
    """
    if method not in ("cma-es", "gradient"):
        raise fail(f"--method must be cma-es or gradient, got {method!r}")
    if method == "gradient":
        optimize_by_gradient(scenario, 200 if budget is None else budget, out, seed, objective,
                             constant_budget, lr, starts, time_limit, resume, json_out, force)
        return
    if resume:
        raise fail("--resume goes with --method gradient")
    budget = 3000 if budget is None else budget
    try:
        opt = ScheduleOptimizer(budget=budget, objective=objective,  # type: ignore[arg-type]
                                popsize=popsize, sigma0=sigma, constant_budget=constant_budget,
                                seed=seed)
    except ValueError as exc:  # the optimiser checks its settings; name the option
        raise fail(option_message(exc, _OPTIONS)) from None
    sc, params = load_or_fail(scenario)
    if not params.network.link_controllable.any():
        raise fail(f"{scenario}: the scenario has no controllable link")
    out_dir = Path(out) if out is not None else Path("runs") / "optimize" / sc.name
    try:
        check_out_folder(out_dir, force)
    except FolderInUseError as exc:
        raise fail(f"--out: {exc}") from None
    t0 = time.perf_counter()
    try:
        best_global = GlobalHeadwayOptimizer(objective=opt.objective).optimize(params)
        result = _optimize_with_progress(opt, params, budget, constant_budget)
    except KeyboardInterrupt:  # before the search had a best schedule to keep
        raise Interrupted.nothing_written(out_dir) from None
    wall = time.perf_counter() - t0

    doc = optimize_report(result, sc.name, params, budget, best_global)
    doc["wall_seconds"] = wall
    doc["files"] = ["schedule.csv", "best_constant.csv", "best_global.csv", "optimize.json",
                    "convergence.png"]
    try:
        _write_optimize_folder(out_dir, force, doc, result, best_global, params, sc.name)
    except OSError as exc:
        raise fail(f"--out {out_dir}: {exc.strerror or exc}") from None
    _report(doc, result, params, sc.name, out_dir, json_out)


def _report(doc: dict[str, Any], result: OptimizeResult, params: Params, name: str,
            out_dir: Path, json_out: bool) -> None:
    """``doc`` as JSON or a summary on stdout; after Ctrl-C, what was kept (exit 130)."""
    if json_out:
        typer.echo(json.dumps(json_ready(doc)))
    else:
        _print_optimize_summary(doc, result, params, name, out_dir)
    if result.interrupted:
        typer.echo(f"interrupted: kept the best schedule so far ({result.evaluations} CMA-ES "
                   f"evaluations) in {out_dir}", err=True)
        raise typer.Exit(130)


#: The command's option for each setting of :class:`ScheduleOptimizer`.
_OPTIONS = {"budget": "--budget", "objective": "--objective", "seed": "--seed",
            "sigma0": "--sigma", "popsize": "--popsize", "constant_budget": "--constant-budget"}


def _write_optimize_folder(out_dir: Path, force: bool, doc: dict[str, Any],
                           result: OptimizeResult, best_global: OptimizeResult, params: Params,
                           name: str) -> None:
    """``out_dir``'s files (``doc["files"]``), whole or not at all (the run-folder rule)."""
    with staged_folder(out_dir, force) as tmp:
        atomic_write_text(tmp / "schedule.csv", schedule_to_csv(result.schedule_m, params))
        atomic_write_text(tmp / "best_global.csv", schedule_to_csv(best_global.schedule_m, params))
        if result.initial is not None:
            atomic_write_text(tmp / "best_constant.csv",
                              schedule_to_csv(result.initial.schedule_m, params))
        atomic_write_json(tmp / "optimize.json", doc)
        key = "ttt_veh_h" if result.objective == "ttt" else "density_sum"
        refs = {"uniform": doc[f"uniform_{key}"], "minimum": doc[f"minimum_{key}"]}
        unit = "TTT [veh·h]" if result.objective == "ttt" else "density sum [veh/m·steps]"
        plot_convergence(result.curves(), tmp / "convergence.png", f"best {unit}", refs,
                         title=f"{name}: best open-loop schedule (CMA-ES)")


def _optimize_with_progress(opt: ScheduleOptimizer, params: Params, budget: int,
                            constant_budget: int) -> OptimizeResult:
    """Run the optimiser with its two stages' progress on stderr (best constant, CMA-ES)."""
    const = text.StepProgress("best constant", "evals", show_after_s=0.0)
    cma = text.StepProgress("CMA-ES", "evals", show_after_s=0.0)  # its clock restarts below
    used = [0]

    def on_constant(rec: HistoryRecord) -> None:
        used[0] = rec.evaluations
        const.status = f"best {rec.best_value:.3f}"
        const(rec.evaluations, constant_budget)

    def on_cma(rec: HistoryRecord) -> None:
        if rec.stage == "start":
            # The search may stop before its budget (no improvement left): show what it used.
            const(used[0], used[0])
            const.close()
            cma.restart()
        cma.status = f"best {rec.best_value:.3f}"
        cma(min(rec.evaluations, budget), budget)

    with const, cma:
        result = opt.optimize(params, progress=on_cma, constant_progress=on_constant)
        # CMA-ES may stop early too (no restart left): the count ends at what it used.
        cma(result.evaluations, result.evaluations)
    return result


def _print_optimize_summary(doc: dict[str, Any], result: OptimizeResult, params: Params,
                            name: str, out_dir: Path) -> None:
    typer.echo(f"scenario {name}: {doc['decisions']} decisions x "
               f"{int(np.count_nonzero(params.network.link_controllable))} controllable links, "
               f"objective {result.objective}")
    rows = [("uniform", doc["uniform_ttt_veh_h"]), ("minimum", doc["minimum_ttt_veh_h"])]
    if "best_global_ttt_veh_h" in doc:
        rows.append((f"best global ({doc['best_global_common_headway_m']:.3g} m)",
                     doc["best_global_ttt_veh_h"]))
    if result.initial is not None:
        rows.append(("best constant", result.initial.ttt_veh_h))
    rows.append(("CMA-ES schedule", result.ttt_veh_h))
    echo_ttt_rows(rows, doc["uniform_ttt_veh_h"], doc["minimum_ttt_veh_h"])
    also = (f"; best global: {doc['best_global_evaluations']} more"
            if "best_global_evaluations" in doc else "")
    typer.echo(f"  evaluations {doc['evaluations']} ({doc['constant_evaluations']} best "
               f"constant + {doc['search_evaluations']} CMA-ES{also}) in {doc['seconds']:.1f} s "
               f"({doc['search_evaluations_per_s'] or float('nan'):.0f} CMA-ES evals/s), "
               f"seed {result.seed}" + (" [interrupted: best so far]" if result.interrupted else ""))
    typer.echo(f"  wrote {', '.join(doc['files'])} to {out_dir}")


# ---------------------------------------------------------------------------- evaluate


#: The defaults of ``evaluate --origin-scale`` and ``--peak-shift``: DayVariation's.
_ORIGIN_SCALE_TEXT = ",".join(f"{x:g}" for x in DEFAULT_ORIGIN_SCALE)
_PEAK_SHIFT_TEXT = ",".join(f"{x:g}" for x in DEFAULT_PEAK_SHIFT_S)


def evaluation_table(rows: list[Evaluation]) -> str:
    """Plain-text table of :func:`headway.control.evaluation.evaluate_controllers` rows, each
    labelled by :attr:`Evaluation.label` (the applied headway when a request was clipped,
    ``(baseline)`` for a baseline); the last column is the gap to the best row of the table [%]
    (0 for the best)."""
    best = min((r.ttt_veh_h for r in rows), default=math.nan)
    width = max([len("controller")] + [len(r.label) for r in rows])
    head = (f"{'controller':<{width}s}  {'TTT [veh·h]':>12s}  {'density sum':>12s}  "
            f"{'vehicles left':>13s}  {'vs uniform':>10s}  {'vs minimum':>10s}  {'gap to best':>11s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        # -improvement over the best (+ 0.0: the best row shows 0.00, not -0.00).
        gap = -improvement_pct(r.ttt_veh_h, best) + 0.0
        lines.append(
            f"{r.label:<{width}s}  {r.ttt_veh_h:12.3f}  {r.density_sum:12.3f}  "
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
            help="uniform | minimum | maximum | constant:<m>[,<m>...] | <m> | best-global | "
                 "best-constant | feedback[:<gain>[,<threshold>]] | schedule.csv | "
                 "DIR/model.zip (repeatable; the uniform and minimum baselines are always "
                 "shown).",
        ),
    ] = None,
    from_dir: Annotated[
        Path | None,
        typer.Option("--from", help="A `headway optimize` folder: best-global and best-constant "
                                    "are read from it instead of searched."),
    ] = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print a JSON list instead of the table.")
    ] = False,
    days: Annotated[
        int, typer.Option("--days", help="Evaluate on this many seeded days that differ "
                                         "(demand per origin, peak shift; docs/control.md) "
                                         "instead of the nominal day: mean ± std.")
    ] = 0,
    day_seed: Annotated[
        int, typer.Option("--day-seed", help="Seed of the first day (day j: this + j); the "
                                             "default is a training run's first test day.")
    ] = TEST_SEED_START,
    origin_scale: Annotated[
        str, typer.Option("--origin-scale", help="LOW,HIGH of each origin's demand factor, "
                                                 "or none.")
    ] = _ORIGIN_SCALE_TEXT,
    peak_shift: Annotated[
        str, typer.Option("--peak-shift", help="LOW,HIGH of the peak shift [s] (write "
                                               "--peak-shift=-900,900), or none.")
    ] = _PEAK_SHIFT_TEXT,
) -> None:
    """Compare controllers on a scenario: TTT, density sum, vehicles left, % vs the baselines.

    The uniform and minimum baselines are always rows of the table, and the gap to best is
    taken over every row. Improvements are 100 (baseline - TTT) / baseline: positive means
    fewer veh·h than the baseline. A headway clipped to a link's bounds is warned about on
    stderr and its row shows the applied value ("0.5 → 1 m"). Pass the optimiser's schedule.csv to see how close a policy gets to that bound.
    best-global and best-constant run their search (or read --from DIR); a shared policy's
    model.zip runs on any scenario.
    """
    sc, params = load_or_fail(scenario)
    specs = list(controller) if controller else []
    if from_dir is not None:
        _check_from_dir(from_dir, sc.name)
    if days:
        variation = _day_variation(days, origin_scale, peak_shift)
        _evaluate_days(sc, params, specs, from_dir, variation,
                       list(range(day_seed, day_seed + days)), json_out)
        return
    try:
        rows = evaluate_controllers(
            params, [controller_from_spec(s, params, from_dir) for s in specs],
            with_baselines=True)
    except ImportError as exc:
        raise fail(f"a learned controller needs stable-baselines3 (the rl extra): {exc}") from None
    except (ValueError, TypeError) as exc:
        raise fail(str(exc)) from None
    for r in rows:
        if r.clipping is not None and r.clipping.clipped:
            typer.echo(r.clipping.warning(), err=True)
    if json_out:
        typer.echo(json.dumps([r.as_json() for r in rows]))
        return
    typer.echo(f"scenario {sc.name}: {params.horizon_steps} steps of {params.dt_s:g} s; "
               "improvement = 100 (baseline - TTT) / baseline; the uniform and minimum "
               "baselines are always shown")
    typer.echo(evaluation_table(rows))


def _day_variation(days: int, origin_scale: str, peak_shift: str) -> DayVariation:
    """The ``--days`` options as a :class:`DayVariation` (``fail`` on bad values)."""
    if days < 0:
        raise fail(f"--days must be a positive number of days, got {days}")

    def pair(name: str, text_value: str) -> tuple[float, float] | None:
        if text_value.strip().lower() == "none":
            return None
        parts = text_value.split(",")
        try:
            lo, hi = (float(x) for x in parts)
        except ValueError:
            raise fail(f"{name} must be LOW,HIGH (two numbers) or none, got {text_value!r}"
                       ) from None
        return (lo, hi)

    try:
        return DayVariation(pair("--origin-scale", origin_scale),
                            pair("--peak-shift", peak_shift))
    except ValueError as exc:
        raise fail(str(exc)) from None


def _evaluate_days(sc: Scenario, params: Params, specs: list[str], from_dir: Path | None,
                   variation: DayVariation, seeds: list[int], json_out: bool) -> None:
    """``headway evaluate --days N``: every controller and the baselines on each seeded day;
    the table of means ± standard deviations (or ``--json``: per-day values and the days)."""
    try:
        rows, drawn = evaluate_on_days(
            params, [controller_from_spec(s, params, from_dir) for s in specs], variation, seeds)
    except ImportError as exc:
        raise fail(f"a learned controller needs stable-baselines3 (the rl extra): {exc}") from None
    except (ValueError, TypeError) as exc:
        raise fail(str(exc)) from None
    for r in rows:
        if r.clipping is not None:
            typer.echo(r.clipping.warning(), err=True)
    if json_out:
        typer.echo(json.dumps({"scenario": sc.name, "seeds": seeds,
                               "days": variation.to_dict(),
                               "drawn": [d.as_dict() for d in drawn],
                               "controllers": [r.as_json() for r in rows]}))
        return
    typer.echo(f"scenario {sc.name}: {len(seeds)} days (seeds {seeds[0]}..{seeds[-1]}; origin "
               f"scale {variation.origin_scale}, peak shift {variation.peak_shift_s} s); "
               "TTT mean ± std over the days; improvements per day, averaged")
    width = max([len("controller")] + [len(r.label) for r in rows])
    head = (f"{'controller':<{width}s}  {'TTT mean [veh·h]':>16s}  {'std':>9s}  "
            f"{'vs uniform':>10s}  {'vs minimum':>10s}")
    typer.echo(head + "\n" + "-" * len(head))
    for r in rows:
        typer.echo(f"{r.label:<{width}s}  {r.ttt_mean_veh_h:16.3f}  {r.ttt_std_veh_h:9.3f}  "
                   f"{r.improvement_vs_uniform_pct.mean():9.2f}%  "
                   f"{r.improvement_vs_minimum_pct.mean():9.2f}%")


def _check_from_dir(folder: Path, scenario_name: str) -> None:
    """``--from DIR`` must be a folder, and, if its optimize.json names a scenario, this one."""
    if not folder.is_dir():
        raise fail(f"--from {folder}: not a folder (give the --out folder of headway optimize)")
    doc = folder / "optimize.json"
    if doc.is_file():
        try:
            saved = json.loads(doc.read_text(encoding="utf-8")).get("scenario")
        except (OSError, ValueError, AttributeError):
            raise fail(f"--from {folder}: optimize.json is not readable JSON") from None
        if saved is not None and saved != scenario_name:
            raise fail(f"--from {folder} was optimised for scenario {saved!r}, not "
                       f"{scenario_name!r}")
