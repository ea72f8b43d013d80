"""The ``headway`` command line.

Errors in the user's input (a scenario, a schedule, an option) print one line ``error: ...`` to
stderr and exit with code 2, without a traceback and without writing any file.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from headway.cli_assign import assign
from headway.cli_control import evaluate, optimize
from headway.cli_train import train
from headway.control import controller_from_spec
from headway.core.builtins import builtin_descriptions
from headway.core.dynamics import Rollout, rollout
from headway.core.files import atomic_write_json, atomic_write_text, csv_text
from headway.core.params import make_params
from headway.core.parse import load_scenario
from headway.core.spec import ScenarioError

app = typer.Typer(
    name="headway",
    help="Mixed-autonomy traffic networks: simulate, assign, optimise and learn AV headways.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("assign", help="Static user-equilibrium assignment of a TNTP network.")(assign)
app.command("optimize")(optimize)
app.command("evaluate")(evaluate)
app.command("train")(train)


def fail(message: str) -> typer.Exit:
    """Print ``error: message`` on stderr; return the exit to raise (code 2)."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


@app.command("scenarios")
def scenarios() -> None:
    """List the built-in scenarios with a one-line description."""
    for name, desc in builtin_descriptions().items():
        typer.echo(f"{name:16s} {desc}")


def links_csv(result: Rollout, index: int = 0) -> str:
    """Long-format per-step, per-cell series (the ``links.csv`` of ``headway simulate``)."""
    p = result.params
    net = p.network
    T, K = p.horizon_steps, net.num_cells
    cols = {
        "av_veh": result.cell_av_veh[:, index],
        "human_veh": result.cell_human_veh[:, index],
        "density_vpm": result.cell_density_vpm[:, index],
        "critical_density_vpm": result.cell_critical_density_vpm[:, index],
        "flow_vps": result.cell_outflow_vps[:, index],
        "latency_s": result.cell_latency_s[:, index],
    }
    steps = np.repeat(np.arange(T), K)
    cells = np.tile(np.arange(K), T)
    # Link ids are free text: quote them as the csv module would.
    quoted = [csv_text([lid], []).rstrip("\n") for lid in net.link_ids]
    link_names = np.array(quoted, dtype=object)[net.cell_link][cells]
    cell_in_link = net.cell_index_in_link[cells]
    lines = ["step,time_s,link,cell," + ",".join(cols)]
    flat = [c.reshape(-1) for c in cols.values()]
    for r in range(T * K):
        vals = ",".join(f"{c[r]:.10g}" for c in flat)
        lines.append(f"{steps[r]},{steps[r] * p.dt_s:g},{link_names[r]},{cell_in_link[r]},{vals}")
    return "\n".join(lines) + "\n"


@app.command("simulate")
def simulate(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or TOML path.")],
    headway: Annotated[
        str, typer.Option(
            help="uniform | minimum | <metres> | schedule.csv (step,link,av_headway_m) | model.zip"
        )
    ] = "uniform",
    out: Annotated[Path | None, typer.Option(help="Write summary.json, links.csv here.")] = None,
    plot: Annotated[bool, typer.Option(help="Also write DIR/heatmap.png.")] = False,
) -> None:
    """Simulate a scenario under a headway schedule; print TTT and vehicle counts."""
    try:
        sc = load_scenario(scenario)
        params = make_params(sc)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    try:
        controller = controller_from_spec(headway, params)
    except ValueError as exc:  # includes ScheduleError from a bad schedule CSV
        raise fail(f"--headway: {exc}") from None
    if plot and out is None:
        raise fail("--plot needs --out DIR to write heatmap.png into")
    if out is not None and out.exists() and not out.is_dir():
        raise fail(f"--out: {out} exists and is not a directory")
    result = rollout(params, controller)
    label = controller.name
    summary = result.summary().as_dict()
    typer.echo(f"scenario {sc.name}, AV headway {label}, {params.horizon_steps} steps of "
               f"{params.dt_s:g} s ({params.horizon_s / 3600.0:.2f} h)")
    typer.echo(f"  total travel time   {summary['ttt_veh_h']:12.2f} veh·h")
    typer.echo(f"  density sum (eq. 8) {summary['density_sum']:12.2f} veh/m·steps")
    typer.echo(f"  vehicles initial    {summary['vehicles_initial']:12.1f} veh")
    typer.echo(f"  vehicles entered    {summary['vehicles_entered']:12.1f} veh")
    typer.echo(f"  vehicles exited     {summary['vehicles_exited']:12.1f} veh")
    typer.echo(f"  still in network    {summary['vehicles_in_network']:12.1f} veh")
    typer.echo(f"  queued at origins   {summary['vehicles_queued']:12.1f} veh")
    if out is not None:
        atomic_write_json(out / "summary.json", summary)
        atomic_write_text(out / "links.csv", links_csv(result))
        written = ["summary.json", "links.csv"]
        if plot:
            from headway.plots import plot_heatmap

            plot_heatmap(result, out / "heatmap.png", f"{sc.name}: AV headway {label}")
            written.append("heatmap.png")
        typer.echo(f"  wrote {', '.join(written)} to {out}")


@app.command("paradox")
def paradox(
    samples: Annotated[int, typer.Option(help="Random variants of braess-paper to simulate.")] = 3000,
    seed: Annotated[int, typer.Option(help="Random seed of the search.")] = 0,
    link_model: Annotated[str, typer.Option(help="paper | ctm")] = "paper",
    out: Annotated[Path, typer.Option(help="Write candidates.csv, search.json, the scenario.")] = Path(
        "runs/paradox"
    ),
) -> None:
    """Search variants of braess-paper where the minimum AV headway raises TTT above uniform."""
    from rich.progress import Progress

    from headway.core.write import scenario_to_toml
    from headway.paradox import SearchSpace, build_scenario, search

    if samples < 1:
        raise fail(f"--samples must be >= 1, got {samples}")
    if link_model not in ("paper", "ctm"):
        raise fail(f"--link-model must be paper or ctm, got {link_model!r}")
    space = SearchSpace(link_model=link_model)
    with Progress(transient=True) as bar:
        task = bar.add_task("simulating variants", total=samples)
        result = search(samples, seed, space, progress=lambda i, n: bar.update(task, completed=i))
    base = load_scenario("braess-paper")
    best = result.best
    typer.echo(f"{samples} variants in {result.seconds:.1f} s ({result.invalid} invalid)")
    typer.echo(f"largest TTT increase of minimum over uniform: "
               f"{result.simplified_from.increase_pct:+.2f}%")
    typer.echo(f"after simplification: {best.increase_pct:+.2f}% (uniform "
               f"{best.ttt_uniform_veh_h:.2f} veh·h, minimum {best.ttt_minimum_veh_h:.2f} veh·h)")
    rows = [
        [f"{c.increase_pct:.4f}", f"{c.ttt_uniform_veh_h:.4f}", f"{c.ttt_minimum_veh_h:.4f}",
         " ".join(f"{x:g}" for x in c.variant.lanes),
         " ".join(f"{x:g}" for x in c.variant.lengths_m), c.variant.demand_scale,
         f"{c.variant.mu:.5g}", c.variant.initial_load]
        for c in result.ranked
    ]
    atomic_write_text(out / "candidates.csv", csv_text(
        ["increase_pct", "ttt_uniform_veh_h", "ttt_minimum_veh_h", "lanes", "lengths_m",
         "demand_scale", "mu", "initial_load"], rows))
    atomic_write_json(out / "search.json", {
        "samples": samples, "seed": seed, "link_model": link_model, "seconds": result.seconds,
        "invalid": result.invalid, "best_raw": result.simplified_from.as_dict(),
        "best": best.as_dict(),
    })
    if best.increase_pct > 0:
        sc = build_scenario(base, best.variant, space, "braess-paradox")
        sc = sc.with_changes(description=(
            "Braess-like loss: the minimum AV headway raises TTT above uniform "
            "(found by `headway paradox`)"))
        note = (f"Found by: headway paradox --samples {samples} --seed {seed} "
                f"--link-model {link_model}\nTTT uniform {best.ttt_uniform_veh_h:.2f} veh·h, "
                f"minimum {best.ttt_minimum_veh_h:.2f} veh·h ({best.increase_pct:+.2f}%).\n"
                "See docs/paradox.md for the search and the mechanism.")
        atomic_write_text(out / "braess-paradox.toml", scenario_to_toml(sc, note))
        typer.echo(f"wrote candidates.csv, search.json, braess-paradox.toml to {out}")
    else:
        typer.echo(f"no variant where minimum is worse; wrote candidates.csv, search.json to {out}")


@app.command("reproduce")
def reproduce(
    budget: Annotated[str, typer.Option(help="smoke | quick | paper")] = "quick",
    jobs: Annotated[int, typer.Option(help="Parallel worker processes.")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder (rerun to resume).")] = Path(
        "runs/reproduce"
    ),
    backend: Annotated[str, typer.Option(help="local | ray")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
) -> None:
    """Reproduce the paper's results: Table 1, the mu and alpha sweeps, heat maps, report."""
    import time

    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from headway.experiments import Reproduction, default_jobs, execute
    from headway.report import build_report
    from headway.runner import run_all

    if backend not in ("local", "ray"):
        raise fail(f"--backend must be local or ray, got {backend!r}")
    if jobs < 0:
        raise fail(f"--jobs must be >= 0 (0 = one per core), got {jobs}")
    try:
        rep = Reproduction.create(budget, out)
    except ValueError as exc:
        raise fail(str(exc)) from None
    n_jobs = jobs or default_jobs()
    command = "headway reproduce " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else (
        f"headway reproduce --budget {budget}")
    t0 = time.perf_counter()
    with Progress(
        TextColumn("[bold]reproduce[/bold] {task.description}"), BarColumn(),
        TextColumn("{task.completed}/{task.total} runs"), TimeRemainingColumn(),
    ) as bar:
        task = bar.add_task(f"({budget}, {n_jobs} jobs)", total=len(rep.specs))

        def on_progress(done: int, total: int, spec: object, elapsed: float) -> None:
            bar.update(task, completed=done)

        results = run_all(rep.specs, execute, out, n_jobs, backend, address, on_progress)
    summary = build_report(rep.budget, out, rep.specs, results, command,
                           time.perf_counter() - t0)
    for name, e in summary["table1"].items():
        typer.echo(f"{name:16s} uniform {e['uniform']:9.2f}  minimum {e['minimum']:9.2f}  "
                   f"CMA-ES {e['cmaes']:9.2f}  learned {e['learned_mean']:9.2f} veh·h")
    typer.echo(f"wrote {out / 'report.md'}, {out / 'report.html'}, {out / 'results.json'}")


#: click's UsageError (typer vendors click; BadParameter is its public subclass).
UsageError: type[Exception] = typer.BadParameter.__mro__[1]


def main(argv: list[str] | None = None) -> int:
    """Console entry point: like ``app()``, but a malformed command line (unknown option,
    missing or ill-typed value) prints one ``error: ...`` line too, and exits with code 2."""
    command = typer.main.get_command(app)
    try:
        code = command.main(args=argv, prog_name="headway", standalone_mode=False)
    except UsageError as exc:
        typer.echo(f"error: {exc.format_message()}", err=True)  # type: ignore[attr-defined]
        return 2
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("aborted", err=True)
        return 130
    return code if isinstance(code, int) else 0


def _console() -> None:  # pragma: no cover - the installed `headway` script
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
