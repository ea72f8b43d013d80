"""``headway simulate``, ``headway scenarios`` and ``headway scenarios show NAME``."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated

import typer

from headway.cli.errors import command_group, fail, load_or_fail
from headway.control.evaluation import simulate_with_clipping
from headway.core.files import FolderInUseError, Interrupted, check_out_folder, staged_folder
from headway.core.scenarios.builtins import builtin_descriptions, builtin_names, builtin_path
from headway.core.scenarios.parse import unknown_scenario_reason
from headway.core.scenarios.scenario import Scenario
from headway.core.simulation.dynamics import Rollout
from headway.core.simulation.series import run_series
from headway.core.simulation.trips import GRIDLOCK_THRESHOLD_S, gridlock_report, trip_statistics
from headway.rl.specs import SPEC_HELP, controller_from_spec
from headway.viz.network_map import (
    DEFAULT_MAP_TIMES,
    animate_density_map,
    density_frames,
    map_times_s,
    plot_density_map,
)
from headway.viz.text import StepProgress
from headway.viz.viewer import RunFolderError, read_run_folder, write_run_folder, write_viewer

#: Shown when a simulation's first steps take long: numba compiles the kernel on its first use
#: after an install (a cold `headway simulate braess-paper` did its first step after 74.9 s,
#: docs/viewer.md), then loads it from its cache.
COMPILING_NOTE = ("no step done yet: the first run after installing headway compiles the "
                  "simulation kernel (numba; about a minute, once, then cached)")

__all__ = ["scenarios_app", "simulate"]

scenarios_app = command_group(
    None, "List the built-in scenarios; `headway scenarios show NAME` prints one's TOML.",
    invoke_without_command=True, no_args_is_help=False)


@scenarios_app.callback()
def scenarios(ctx: typer.Context) -> None:
    """List the built-in scenarios with a one-line description
    (`headway scenarios show NAME` prints one's TOML, to start your own from)."""
    if ctx.invoked_subcommand is None:
        for name, desc in builtin_descriptions().items():
            typer.echo(f"{name:16s} {desc}")


@scenarios_app.command("show")
def show(name: Annotated[str, typer.Argument(help="A built-in scenario's name.")]) -> None:
    """Print a built-in scenario's TOML file (save it, edit it, simulate it:
    `headway scenarios show braess-paper > my.toml`)."""
    if name not in builtin_names():
        raise fail(f"{name}: {unknown_scenario_reason(name)}")
    typer.echo(builtin_path(name).read_text(encoding="utf-8"), nl=False)


def simulate(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or TOML path.")],
    headway: Annotated[str, typer.Option(help=SPEC_HELP + ".")] = "uniform",
    out: Annotated[Path | None, typer.Option(
        help="Run folder to write: summary.json, scenario.toml, links.csv (links.parquet "
             "above 250,000 rows), network.csv (docs/viewer.md).")] = None,
    record_every: Annotated[int, typer.Option(
        help="Keep every N-th step in links.csv / links.parquet.")] = 1,
    links_format: Annotated[str, typer.Option(
        help="auto (CSV up to 250,000 rows, else Parquet) | csv | parquet.")] = "auto",
    plot: Annotated[bool, typer.Option(
        "--plot", help="Also write DIR/heatmap.png (and heatmap-cells.png for CTM cells).")
    ] = False,
    html: Annotated[bool, typer.Option(
        "--html", help="Also write DIR/view.html, the run viewer (headway view).")] = False,
    map_png: Annotated[bool, typer.Option(
        "--map", help="Also write DIR/map.png: link density / jam density on the network map "
                      "at the --map-times.")] = False,
    map_times: Annotated[str, typer.Option(
        help="Times of the --map panels: fractions of the horizon (0.25,0.5) or times with a "
             "unit (30min,1h,900s).")] = DEFAULT_MAP_TIMES,
    gif: Annotated[bool, typer.Option(
        "--gif", help="Also write DIR/map.gif: the density map over the whole horizon.")
    ] = False,
    gif_frames: Annotated[int, typer.Option(
        help="Frames of the --gif, evenly spread over the horizon (8 per second).")] = 60,
    gridlock_after: Annotated[float, typer.Option(
        help="Report a link as gridlocked once it has held vehicles that could not move for "
             "this long [s] (docs/model.md, Trips and gridlock).")] = GRIDLOCK_THRESHOLD_S,
    force: Annotated[bool, typer.Option(
        "--force", help="Replace the --out folder if it already holds files.")] = False,
) -> None:
    """Simulate a scenario under a headway schedule; print TTT, vehicle counts and trip
    statistics (trips, completed trips, mean trip time and delay).

    A requested AV headway outside a link's bounds is clipped by the dynamics: the command
    warns on stderr and shows the applied value ("5 → 18 m"). A run expected to take more than
    a few seconds shows its progress on stderr. Links whose vehicles could not move for
    --gridlock-after seconds are named in a warning on stderr and in summary.json
    ("gridlock"). The --out folder is written whole or not at all (also after Ctrl-C); one that
    already holds files is refused unless --force replaces it."""
    sc, params = load_or_fail(scenario)
    try:
        controller = controller_from_spec(headway, params)
    except ValueError as exc:  # includes ScheduleError from a bad schedule CSV
        raise fail(f"--headway: {exc}") from None
    for flag, given in (("--plot", plot), ("--html", html), ("--map", map_png), ("--gif", gif)):
        if given and out is None:
            raise fail(f"{flag} needs --out DIR to write into")
    try:
        panel_times_s = map_times_s(map_times, params.horizon_s)
    except ValueError as exc:
        raise fail(f"--map-times: {exc}") from None
    if gif_frames < 1:
        raise fail(f"--gif-frames must be a positive number of frames, got {gif_frames}")
    if links_format not in ("auto", "csv", "parquet"):
        raise fail(f"--links-format must be auto, csv or parquet, got {links_format!r}")
    if not gridlock_after > 0:
        raise fail(f"--gridlock-after must be a positive time in seconds, got {gridlock_after:g}")
    if record_every < 1:
        raise fail(f"--record-every must be a positive number of steps, got {record_every}")
    if out is not None:
        try:
            check_out_folder(out, force)
        except FolderInUseError as exc:
            raise fail(f"--out: {exc}") from None
    try:
        with StepProgress("simulate", "steps", waiting_note=COMPILING_NOTE) as progress:
            # No per-path series: nothing below reads them, and on a large network they are
            # most of a recorded run's memory (docs/benchmarks-networks.md).
            result, clipping = simulate_with_clipping(controller, params, progress=progress,
                                                      record_paths=False)
    except KeyboardInterrupt:
        raise Interrupted.nothing_written(out) from None
    if clipping.clipped:
        typer.echo(clipping.warning(), err=True)
    label = clipping.label()
    trips = trip_statistics(result)
    gridlock = gridlock_report(result, threshold_s=gridlock_after)
    if gridlock.count:
        typer.echo(gridlock.warning(), err=True)
    totals = result.summary().as_dict()
    summary: dict[str, object] = {**totals, **trips.summary_fields(),
                                  "gridlock": gridlock.as_dict()}
    typer.echo(f"scenario {sc.name}, AV headway {label}, {params.horizon_steps} steps of "
               f"{params.dt_s:g} s ({params.horizon_s / 3600.0:.2f} h)")
    _echo_totals(totals)
    _echo_trips(trips.summary_fields(), gridlock.count)
    if out is None:
        return
    written = _write_folder(out, force, sc, result, {"scenario": sc.name, "headway": label,
                                                      **summary},
                            record_every, links_format,
                            f"simulated by: headway simulate {scenario} --headway {headway}",
                            f"{sc.name}: AV headway {label}", plot, html,
                            panel_times_s if map_png else None, gif_frames if gif else 0)
    typer.echo(f"  wrote {', '.join(written)} to {out}")


def _write_folder(out: Path, force: bool, sc: Scenario, result: Rollout,
                  summary: dict[str, object], record_every: int, links_format: str,
                  header_comment: str, title: str, plot: bool, html: bool,
                  panel_times_s: tuple[float, ...] | None, gif_frames: int) -> list[str]:
    """The run folder ``out``, whole or not at all (:func:`headway.core.files.staged_folder`):
    the series, the heat maps, maps and viewer page asked for. Returns the names written."""
    with staged_folder(out, force) as tmp:
        links, network = run_series(result, record_every=record_every)
        written = write_run_folder(tmp, sc, summary, links, network, links_format,
                                   header_comment=header_comment)
        if plot:
            written += _write_heatmaps(result, tmp, title)
        if panel_times_s is not None or gif_frames:
            written += _write_maps(sc, result, tmp, title, panel_times_s, gif_frames)
        if html:
            try:
                run = dataclasses.replace(read_run_folder(tmp), path=out)
            except RunFolderError as exc:  # pragma: no cover - the folder was just written
                raise fail(str(exc)) from None
            write_viewer([run], tmp / "view.html")
            written.append("view.html")
    return written


def _echo_totals(totals: dict[str, float]) -> None:
    """The totals of the printed summary, each with its unit."""
    typer.echo(f"  total travel time   {totals['ttt_veh_h']:12.2f} veh·h")
    typer.echo(f"  density sum (eq. 8) {totals['density_sum']:12.2f} veh/m·steps")
    typer.echo(f"  vehicles initial    {totals['vehicles_initial']:12.1f} veh")
    typer.echo(f"  vehicles entered    {totals['vehicles_entered']:12.1f} veh")
    typer.echo(f"  vehicles exited     {totals['vehicles_exited']:12.1f} veh")
    typer.echo(f"  still in network    {totals['vehicles_in_network']:12.1f} veh")
    typer.echo(f"  queued at origins   {totals['vehicles_queued']:12.1f} veh")


def _write_heatmaps(result: Rollout, out: Path, title: str) -> list[str]:
    """``--plot``: the per-link heat map, and for a CTM run the per-cell one."""
    from headway.viz.plots import plot_cell_heatmap, plot_heatmap

    plot_heatmap(result, out / "heatmap.png", title)
    written = ["heatmap.png"]
    if result.params.network.num_cells > result.params.network.num_links:
        plot_cell_heatmap(result, out / "heatmap-cells.png", f"{title}, per cell")
        written.append("heatmap-cells.png")
    return written


def _echo_trips(fields: dict[str, float], gridlocked_links: int) -> None:
    """The trip lines of the printed summary (NaN means: no trip completed)."""
    share = fields["completed_share"]
    typer.echo(f"  trips               {fields['trips_veh']:12.1f} veh")
    typer.echo(f"  completed trips     {fields['completed_trips_veh']:12.1f} veh"
               + ("" if math.isnan(share) else f" ({100.0 * share:.1f}%)"))
    if math.isnan(fields["mean_trip_time_s"]):
        typer.echo("  mean trip time               - (no trip completed)")
    else:
        typer.echo(f"  mean trip time      {fields['mean_trip_time_s']:12.1f} s"
                   f" ({fields['mean_trip_time_min']:.1f} min)")
        typer.echo(f"  mean delay          {fields['mean_delay_s']:12.1f} s")
    typer.echo(f"  gridlocked links    {gridlocked_links:12d}")


def _write_maps(sc: Scenario, result: Rollout, out: Path, title: str,
                panel_times_s: tuple[float, ...] | None, gif_frames: int) -> list[str]:
    """DIR/map.png at ``panel_times_s`` (if given) and DIR/map.gif of ``gif_frames`` frames
    (if > 0); notes (an automatic layout) on stderr. Returns the names written."""
    frames = density_frames(result)
    written: list[str] = []
    notes: set[str] = set()
    if panel_times_s is not None:
        notes.update(plot_density_map(sc, frames, out / "map.png", panel_times_s, title).notes)
        written.append("map.png")
    if gif_frames:
        with StepProgress("map.gif", "frames") as progress:
            drawn, _ = animate_density_map(sc, frames, out / "map.gif", gif_frames,
                                           title=title, progress=progress)
        notes.update(drawn.notes)
        written.append("map.gif")
    for note in sorted(notes):
        typer.echo(f"note: {note}", err=True)
    return written
