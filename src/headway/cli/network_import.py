"""``headway import``: convert TNTP or GMNS network files into a scenario folder.

A typer sub-app of the ``headway`` command. Errors in the input print one line ``error: <file>: line N: <field>: <reason>`` to stderr and exit
with code 2; nothing is written (the folder is built under a temporary name and renamed at the
end). Conversion choices are ``-o KEY=VALUE`` options of
:class:`headway.networks.ImportOptions`; ``headway import options`` lists them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from headway.cli.errors import command_group, fail
from headway.core.write import DEFAULT_INLINE_LIMIT
from headway.networks import ImportOptions, ImportResult, write_scenario_dir

__all__ = ["import_app"]

import_app = command_group(
    "import", "Convert TNTP or GMNS network files into a scenario folder (docs/networks.md).")

_OPTION_HELP = "Conversion option KEY=VALUE, repeatable; `headway import options` lists them."
Out = Annotated[Path, typer.Option(
    "--out", help="Folder to write (must not exist or be empty, unless --force).")]
Force = Annotated[bool, typer.Option(
    "--force", help="Replace the --out folder if it already holds files.")]
Settings = Annotated[list[str] | None, typer.Option("--option", "-o", help=_OPTION_HELP)]
InlineLimit = Annotated[
    int, typer.Option("--inline-limit", min=0,
                      help="Tables with more rows than this are written as CSV files.")
]


def _import(convert: Callable[[ImportOptions], ImportResult], settings: list[str] | None,
            out: Path, inline_limit: int, force: bool) -> None:
    """Options, conversion, writing, report; any input error becomes one ``error:`` line."""
    started = time.perf_counter()
    try:
        result = convert(ImportOptions().with_settings(settings or []))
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
    force: Force = False,
) -> None:
    """Import a TNTP network (TransportationNetworks collection) and its hourly trip table."""
    from headway.networks import tntp_to_scenario

    _import(lambda o: tntp_to_scenario(net, trips, nodes, o), option, out, inline_limit, force)


@import_app.command("gmns")
def gmns(
    folder: Annotated[Path, typer.Argument(help="Folder with node.csv, link.csv, demand.csv.")],
    out: Out,
    option: Settings = None,
    inline_limit: InlineLimit = DEFAULT_INLINE_LIMIT,
    force: Force = False,
) -> None:
    """Import a GMNS network (osm2gmns, Path4GMNS, DTALite) with its demand.csv."""
    from headway.networks import gmns_to_scenario

    _import(lambda o: gmns_to_scenario(folder, o), option, out, inline_limit, force)


@import_app.command("options")
def options() -> None:
    """List every conversion option with its default and the default's source."""
    for line in ImportOptions().describe():
        typer.echo(line)
