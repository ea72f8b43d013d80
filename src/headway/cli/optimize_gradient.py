"""``headway optimize SCENARIO --method gradient``: the best open-loop schedule by projected Adam
on the differentiable twin's exact gradients (docs/optimize.md, "Gradient").

Writes the same files as the CMA-ES optimiser (schedule.csv, best_constant.csv when the
constant start ran, optimize.json, convergence.png) and ``gradient_state.npz``, from which
``--resume`` goes on after Ctrl-C (the same schedule as a run that was never stopped).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import typer

from headway.cli.errors import fail, load_or_fail
from headway.control.evaluation import improvement_pct
from headway.control.gradient import GRADIENT_STARTS, GradientOptimizer, GradientState
from headway.control.optimize import HistoryRecord
from headway.control.reports import gradient_report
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
from headway.viz import text
from headway.viz.plots import plot_convergence

__all__ = ["STATE_FILE", "check_gradient_options", "optimize_by_gradient", "run_gradient"]

STATE_FILE = "gradient_state.npz"


def optimize_by_gradient(scenario: str, iterations: int, out: Path | None, seed: int,
                         objective: str, constant_budget: int, learning_rate: float, starts: str,
                         time_limit_s: float | None, resume: bool, json_out: bool,
                         force: bool) -> None:
    """``headway optimize SCENARIO --method gradient`` with its options checked (one
    ``error:`` line for a bad one), then :func:`run_gradient`."""
    names = check_gradient_options(iterations, learning_rate, starts, time_limit_s)
    if objective != "ttt":
        raise fail("--method gradient minimises TTT only (--objective ttt)")
    if constant_budget < 3:
        raise fail(f"--constant-budget must be at least 3, got {constant_budget}")
    sc, params = load_or_fail(scenario)
    if not params.network.link_controllable.any():
        raise fail(f"{scenario}: the scenario has no controllable link")
    out_dir = Path(out) if out is not None else Path("runs") / "optimize" / sc.name
    run_gradient(sc, params, out_dir, iterations, learning_rate, names, time_limit_s,
                 constant_budget, seed, resume, json_out, force)


def check_gradient_options(iterations: int, learning_rate: float, starts: str,
                           time_limit_s: float | None) -> tuple[str, ...]:
    """The starts named in ``starts`` (comma-separated); bad options fail with one line."""
    if iterations < 1:
        raise fail(f"--budget must be a positive number of gradient iterations, got {iterations}")
    if not (math.isfinite(learning_rate) and 0 < learning_rate <= 1):
        raise fail(f"--lr must be in (0, 1] (box units), got {learning_rate}")
    names = tuple(s.strip() for s in starts.split(",") if s.strip())
    if not names or any(s not in GRADIENT_STARTS for s in names):
        raise fail(f"--starts must be a comma-separated list of {', '.join(GRADIENT_STARTS)}, "
                   f"got {starts!r}")
    if time_limit_s is not None and not (math.isfinite(time_limit_s) and time_limit_s > 0):
        raise fail(f"--time-limit must be a positive number of seconds, got {time_limit_s}")
    return names


def run_gradient(sc: Scenario, params: Params, out_dir: Path, iterations: int,
                 learning_rate: float, starts: tuple[str, ...], time_limit_s: float | None,
                 constant_budget: int, seed: int, resume: bool, json_out: bool,
                 force: bool = False) -> None:
    """Run the gradient optimiser with progress on stderr and write its files.

    The folder rule of every command (docs/architecture.md): ``out_dir`` must be new or
    empty (``force`` replaces it), except with ``resume``, where it must hold this command's
    ``gradient_state.npz``. While the run goes on the folder holds only that state (what
    ``--resume`` needs, saved atomically every 10 iterations); the other files appear together
    at the end, the whole folder replaced in one rename.
    """
    state_path = out_dir / STATE_FILE
    saved = _saved_state(state_path, starts) if resume else None
    if not resume:
        try:
            check_out_folder(out_dir, force)
        except FolderInUseError as exc:
            raise fail(f"--out: {exc}") from None
    opt = GradientOptimizer(iterations=iterations, starts=starts, learning_rate=learning_rate,
                            constant_budget=constant_budget, time_limit_s=time_limit_s,
                            seed=seed)
    t0 = time.perf_counter()
    bar = text.StepProgress("gradient", "iterations", show_after_s=0.0,
                            waiting_note=None if saved is not None else
                            f"compiling the twin, evaluating {len(starts)} starts "
                            f"({', '.join(starts)})")

    def progress(rec: HistoryRecord) -> None:
        bar.status = f"best {rec.best_value:,.2f} veh·h"
        bar(min(rec.evaluations // len(starts), iterations), iterations)

    def checkpoint(state: GradientState) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        state.save(state_path)

    try:
        with bar:
            result = opt.optimize(params, progress=progress, resume=saved, checkpoint=checkpoint)
    except ValueError as exc:
        raise fail(str(exc)) from None
    except KeyboardInterrupt:  # while compiling or at the starts: no state to keep yet
        raise Interrupted.nothing_written(out_dir if out_dir.exists() else None) from None
    doc = gradient_report(result, sc.name, params, iterations, learning_rate, starts)
    doc["wall_seconds"] = time.perf_counter() - t0
    files = ["schedule.csv", "optimize.json", "convergence.png", STATE_FILE]
    if result.initial is not None:
        files.insert(1, "best_constant.csv")
    doc["files"] = files
    try:
        with staged_folder(out_dir, force=True) as tmp:
            shutil.copy2(state_path, tmp / STATE_FILE)
            atomic_write_text(tmp / "schedule.csv", schedule_to_csv(result.schedule_m, params))
            if result.initial is not None:
                atomic_write_text(tmp / "best_constant.csv",
                                  schedule_to_csv(result.initial.schedule_m, params))
            atomic_write_json(tmp / "optimize.json", doc)
            plot_convergence(result.curves(), tmp / "convergence.png", "best TTT [veh·h]",
                             {"uniform": doc["uniform_ttt_veh_h"],
                              "minimum": doc["minimum_ttt_veh_h"]},
                             title=f"{sc.name}: best open-loop schedule (gradient)")
    except OSError as exc:
        raise fail(f"--out {out_dir}: {exc.strerror or exc}") from None
    if json_out:
        typer.echo(json.dumps(json_ready(doc)))
    else:
        _print_summary(doc, sc.name, out_dir)
    if result.interrupted:
        typer.echo(f"interrupted: kept the best schedule so far ({result.ttt_veh_h:,.2f} veh·h) "
                   f"in {out_dir}; go on with the same command and --resume", err=True)
        raise typer.Exit(130)


def _saved_state(state_path: Path, starts: tuple[str, ...]) -> GradientState:
    """The state ``--resume`` goes on from; one ``error:`` line if it is missing or other."""
    if not state_path.is_file():
        raise fail(f"--resume: {state_path} does not exist (run without --resume first)")
    try:
        saved = GradientState.load(state_path)
    except (OSError, ValueError, KeyError) as exc:
        raise fail(f"--resume: {state_path} is not a gradient state ({exc})") from None
    if saved.starts != starts:
        raise fail(f"--resume: {state_path} was made with --starts "
                   f"{','.join(saved.starts)}, not {','.join(starts)}")
    return saved


def echo_ttt_rows(rows: list[tuple[str, float]], uniform_veh_h: float,
                  minimum_veh_h: float) -> None:
    """The summary table of ``headway optimize`` (either method): each row's TTT [veh·h] and
    its improvement over the uniform and the minimum headway [%]."""
    width = max(len(label) for label, _ in rows)
    typer.echo(f"  {'':{width}s} {'TTT [veh·h]':>12s} {'vs uniform':>11s} {'vs minimum':>11s}")
    for label, ttt in rows:
        typer.echo(f"  {label:{width}s} {ttt:12.3f} {improvement_pct(ttt, uniform_veh_h):10.2f}%"
                   f" {improvement_pct(ttt, minimum_veh_h):10.2f}%")


def _print_summary(doc: dict[str, Any], name: str, out_dir: Path) -> None:
    rows = [("uniform", doc["uniform_ttt_veh_h"]), ("minimum", doc["minimum_ttt_veh_h"])]
    if doc["best_constant_ttt_veh_h"] is not None:
        rows.append(("best constant", doc["best_constant_ttt_veh_h"]))
    rows.append(("gradient schedule", doc["best_ttt_veh_h"]))
    typer.echo(f"scenario {name}: {doc['decisions']} decisions, {doc['iterations']} gradient "
               f"iterations from {', '.join(doc['starts'])} in {doc['seconds']:.1f} s")
    echo_ttt_rows(rows, doc["uniform_ttt_veh_h"], doc["minimum_ttt_veh_h"])
    for d in doc["departures_from_minimum"][:5]:
        typer.echo(f"  link {d['link']}: {d['mean_above_minimum_m']:.2f} m above its minimum "
                   f"on average")
    typer.echo(f"  wrote {', '.join(doc['files'])} to {out_dir}")
