"""The ``headway`` command line: the typer app, its commands (one module per group) and the
console entry point.

Errors in the user's input (a scenario, a schedule, an option) print one line ``error: ...`` to
stderr and exit with code 2, without a traceback and without writing any file
(:mod:`headway.cli.errors`).
"""

from __future__ import annotations

import sys

import typer

from headway.cli.assign import assign
from headway.cli.control import evaluate, optimize
from headway.cli.errors import ErrorReportingGroup, command_group
from headway.cli.experiments import paradox, reproduce
from headway.cli.network_import import import_app
from headway.cli.simulate import scenarios_app, simulate
from headway.cli.train import train
from headway.cli.view import view

__all__ = ["app", "console", "main"]

app = command_group(
    "headway", "Mixed-autonomy traffic networks: simulate, assign, optimise and learn AV headways.",
    cls=ErrorReportingGroup)
app.command("simulate")(simulate)
app.command("assign", help="Static user-equilibrium assignment of a TNTP network.")(assign)
app.command("optimize")(optimize)
app.command("evaluate")(evaluate)
app.command("train")(train)
app.command("paradox")(paradox)
app.command("reproduce")(reproduce)
app.command("view")(view)
app.add_typer(import_app, name="import")
app.add_typer(scenarios_app, name="scenarios")


def main(argv: list[str] | None = None) -> int:
    """Console entry point: run the app on ``argv`` (default ``sys.argv[1:]``) and return its
    exit status; errors are reported as one ``error: ...`` line (:mod:`headway.cli.errors`)."""
    command = typer.main.get_command(app)
    return int(command.main(args=argv, prog_name="headway", standalone_mode=False))


def console() -> None:  # pragma: no cover - the installed `headway` script
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
