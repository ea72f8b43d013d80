"""The CLI's one error path: bad input prints one line ``error: ...`` on stderr and exits with
status 2, without a traceback and before any file is written.

Commands raise ``fail(message)``, a :class:`CliError`: a usage error (typer's public
``BadParameter``, a subclass of the ``UsageError`` of the click that typer bundles).
:class:`ErrorReportingGroup`, the class of the ``headway`` app, reports it, click's own usage
errors (unknown option, missing value) and Ctrl-C the same way, whether the app runs as the
console script, as ``app()`` or under a test runner.
"""

from __future__ import annotations

import sys
from typing import Any

import typer
from typer.core import TyperGroup

from headway.core.params import Params, make_params
from headway.core.parse import load_scenario
from headway.core.scenario import Scenario
from headway.core.spec import ScenarioError

__all__ = ["CliError", "ErrorReportingGroup", "fail", "load_or_fail"]


class CliError(typer.BadParameter):
    """Bad input from the user (exit status 2); the message is shown as it is."""

    def format_message(self) -> str:
        return self.message


def fail(message: str) -> CliError:
    """The error to raise for bad input: ``raise fail("--budget must be positive")``."""
    return CliError(message)


def load_or_fail(scenario: str) -> tuple[Scenario, Params]:
    """The scenario ``scenario`` (built-in name or TOML path) and its parameters; a scenario that
    cannot be used fails with its :class:`ScenarioError` message (file, field, reason)."""
    try:
        sc = load_scenario(scenario)
        return sc, make_params(sc)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    except (OSError, ValueError) as exc:
        raise fail(f"{scenario}: {exc}") from None


class ErrorReportingGroup(TyperGroup):
    """The app's command group: runs a command and turns its errors into one stderr line and
    an exit status (2 for usage errors, 130 after Ctrl-C)."""

    def main(self, args: Any = None, prog_name: str | None = None,  # type: ignore[override]
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) else 0
        except typer.TyperException as exc:  # every error of typer's click, and CliError
            typer.echo(f"error: {exc.format_message()}", err=True)
            code = exc.exit_code
        except (typer.Abort, KeyboardInterrupt):
            typer.echo("aborted", err=True)
            code = 130
        if standalone_mode:
            sys.exit(code)
        return code
