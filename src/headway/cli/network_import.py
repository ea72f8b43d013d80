"""``headway import``: convert TNTP or GMNS network files into a scenario folder.

A typer sub-app of the ``headway`` command. Errors in the input print one line ``error: <file>: line N: <field>: <reason>`` to stderr and exit
with code 2; nothing is written (the folder is built under a temporary name and renamed at the
end). Conversion choices are ``-o KEY=VALUE`` options of
:class:`headway.networks.ImportOptions`; ``headway import options`` lists them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

from headway.cli.errors import command_group, fail
from headway.core.files import FolderInUseError, check_out_folder
from headway.core.scenarios.write import DEFAULT_INLINE_LIMIT
from headway.networks import ImportOptions, ImportResult, write_scenario_dir
from headway.networks.autoscale import COMPLETED, with_auto_scale

__all__ = ["import_app"]

import_app = command_group(
    "import", "Convert TNTP or GMNS network files into a scenario folder (docs/networks.md).")

_OPTION_HELP = "Conversion option KEY=VALUE, repeatable; `headway import options` lists them."
Out = Annotated[Path, typer.Option(
    "--out", help="Folder to write (must not exist or be empty, unless --force).")]
Force = Annotated[bool, typer.Option(
    "--force", help="Replace the --out folder if it already holds files.")]
Settings = Annotated[list[str] | None, typer.Option("--option", "-o", help=_OPTION_HELP)]
DemandScale = Annotated[
    str | None, typer.Option(
        "--demand-scale",
        help="Factor on the file's demand, or auto: the largest at which >= --completed of the "
             "vehicles arrive within the horizon with no gridlocked link under the uniform "
             "headway (found by batched rollouts; docs/networks.md).")]
Completed = Annotated[
    float, typer.Option("--completed", min=0.0, max=1.0,
                        help="The share of vehicles --demand-scale auto asks to arrive [0-1].")]
InlineLimit = Annotated[
    int, typer.Option("--inline-limit", min=0,
                      help="Tables with more rows than this are written as CSV files.")
]


def _scale(text: str | None) -> float | None:
    """``--demand-scale``: ``None`` (the option as is), a number, or ``nan`` for ``auto``."""
    if text is None:
        return None
    if text.strip().lower() == "auto":
        return math.nan
    try:
        value = float(text)
    except ValueError:
        raise fail(f"--demand-scale: expected a number or auto, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise fail(f"--demand-scale: must be > 0 or auto, got {text!r}")
    return value


def _import(convert: Callable[[ImportOptions], ImportResult], settings: list[str] | None,
            out: Path, inline_limit: int, force: bool, demand_scale: str | None = None,
            completed: float = COMPLETED) -> None:
    """Options, conversion, writing, report; any input error becomes one ``error:`` line."""
    started = time.perf_counter()
    scale = _scale(demand_scale)
    try:
        try:  # before the conversion, which may run rollouts
            check_out_folder(out, force)
        except FolderInUseError as exc:
            raise fail(f"--out: {exc}") from None
        opts = ImportOptions().with_settings(settings or [])
        if scale is not None and not math.isnan(scale):
            opts = replace(opts, demand_scale=scale)
        result = convert(opts)
        if scale is not None and math.isnan(scale):
            result, _ = with_auto_scale(
                lambda s: convert(replace(opts, demand_scale=s)), result, completed,
                progress=lambda line: typer.echo(line, err=True))
        written = write_scenario_dir(result, out, inline_limit, force)
    except ValueError as exc:  # ScenarioError, NetworkFileError and the TNTP reader's errors
        raise fail(str(exc)) from None
    for line in result.summary_lines():
        typer.echo(line)
    typer.echo(f"wrote      {', '.join(written)} to {out} in {time.perf_counter() - started:.1f} s")


@import_app.command("tntp")
def tntp(
    net: Annotated[Path, typer.Argument(help="TNTP link file (*_net.tntp).")],
    trips: Annotated[Path, typer.Argument(help="TNTP trip table (*_trips.tntp).")],
    out: Out,
    nodes: Annotated[
        Path | None, typer.Option("--nodes", help="TNTP node coordinates (*_node.tntp).")
    ] = None,
    option: Settings = None,
    inline_limit: InlineLimit = DEFAULT_INLINE_LIMIT,
    demand_scale: DemandScale = None,
    completed: Completed = COMPLETED,
    force: Force = False,
) -> None:
    """Import a TNTP network (TransportationNetworks collection) and its hourly trip table."""
    from headway.networks import tntp_to_scenario

    _import(lambda o: tntp_to_scenario(net, trips, nodes, o), option, out, inline_limit, force,
            demand_scale, completed)


@import_app.command("gmns")
def gmns(
    folder: Annotated[Path, typer.Argument(help="Folder with node.csv, link.csv, demand.csv.")],
    out: Out,
    option: Settings = None,
    inline_limit: InlineLimit = DEFAULT_INLINE_LIMIT,
    demand_scale: DemandScale = None,
    completed: Completed = COMPLETED,
    force: Force = False,
) -> None:
    """Import a GMNS network (osm2gmns, Path4GMNS, DTALite) with its demand.csv."""
    from headway.networks import gmns_to_scenario

    _import(lambda o: gmns_to_scenario(folder, o), option, out, inline_limit, force,
            demand_scale, completed)


@import_app.command("options")
def options() -> None:
    """List every conversion option with its default and the default's source."""
    for line in ImportOptions().describe():
        typer.echo(line)
