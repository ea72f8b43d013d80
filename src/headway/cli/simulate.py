"""``headway simulate`` and ``headway scenarios``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from headway.cli.errors import fail, load_or_fail
from headway.core.builtins import builtin_descriptions
from headway.core.dynamics import rollout
from headway.core.files import atomic_write_json, atomic_write_text
from headway.core.series import links_csv
from headway.rl.specs import controller_from_spec

__all__ = ["scenarios", "simulate"]


def scenarios() -> None:
    """List the built-in scenarios with a one-line description."""
    for name, desc in builtin_descriptions().items():
        typer.echo(f"{name:16s} {desc}")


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
    sc, params = load_or_fail(scenario)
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
            from headway.viz.plots import plot_heatmap

            plot_heatmap(result, out / "heatmap.png", f"{sc.name}: AV headway {label}")
            written.append("heatmap.png")
        typer.echo(f"  wrote {', '.join(written)} to {out}")
