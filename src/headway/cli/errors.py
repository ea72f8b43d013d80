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

from headway.core.arrays.params import Params, make_params
from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import ScenarioError

__all__ = ["CliError", "ErrorReportingGroup", "command_group", "fail", "load_or_fail",
           "option_message"]


class CliError(typer.BadParameter):
    """Bad input from the user (exit status 2); the message is shown as it is."""

    def format_message(self) -> str:
        return self.message


def fail(message: str) -> CliError:
    """The error to raise for bad input: ``raise fail("--budget must be positive")``."""
    return CliError(message)


def option_message(exc: ValueError, options: dict[str, str]) -> str:
    """A library's ``ValueError`` about a setting (``"sigma0 must be ..."``) worded for the
    command line: the setting's name replaced by its option (``"--sigma must be ..."``)."""
    message = str(exc)
    name, _, rest = message.partition(" ")
    return f"{options[name]} {rest}" if name in options else message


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
    an exit status (2 for usage errors, 130 after Ctrl-C: a line ``interrupted``, with what
    was kept when the command says, e.g. :class:`headway.core.files.Interrupted`)."""

    def invoke(self, ctx: Any) -> Any:
        # Here, not in main: typer turns Ctrl-C into a silent exit status 130 before main
        # sees it.
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as exc:
            typer.echo(f"interrupted: {exc}" if str(exc) else "interrupted", err=True)
            raise typer.Exit(130) from None

    def main(self, args: Any = None, prog_name: str | None = None,  # type: ignore[override]
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        _tidy_help(self)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) else 0
        except typer.TyperException as exc:  # every error of typer's click, and CliError
            typer.echo(f"error: {exc.format_message()}", err=True)
            code = exc.exit_code
        except (typer.Abort, KeyboardInterrupt):
            typer.echo("interrupted", err=True)
            code = 130
        if standalone_mode:
            sys.exit(code)
        return code


def _tidy_help(command: Any) -> None:
    """What ``--help`` shows, made plain: on/off flags without a type tag (typer's help would
    print ``--plot <bool>``, although a flag takes no value), and each paragraph of a command's
    docstring as one paragraph (typer's rich help would keep the docstring's line breaks).
    ``command`` is a command or a group of typer's click (parameters with ``is_flag``, groups
    with ``commands``)."""
    if command.help:
        paragraphs = command.help.strip().split("\n\n")
        command.help = "\n\n".join(" ".join(p.split()) for p in paragraphs)
    help_option = command.get_help_option(typer.Context(command))
    for param in [*command.params, *([help_option] if help_option is not None else [])]:
        if getattr(param, "is_flag", False):
            param.metavar = ""
    for sub in getattr(command, "commands", {}).values():
        _tidy_help(sub)


def command_group(name: str | None, help: str, **settings: Any) -> typer.Typer:
    """A typer command group with the house settings: no shell-completion commands and plain
    tracebacks (errors reach the user as one ``error:`` line from :class:`ErrorReportingGroup`
    at the top), help when called without a command unless ``settings`` say otherwise."""
    settings.setdefault("no_args_is_help", True)
    return typer.Typer(name=name, help=help, add_completion=False,
                       pretty_exceptions_enable=False, **settings)
