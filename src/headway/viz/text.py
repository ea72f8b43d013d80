"""Text for people on a terminal or a pipe: the rich console that progress lines and tables
are printed to (rich is imported inside the function)."""

from __future__ import annotations

from typing import Any

__all__ = ["PIPE_WIDTH", "console"]

#: Columns of the console when the output is not a terminal (a pipe, a file, a CI log): rich
#: would otherwise assume 80 and cut progress lines short with "…".
PIPE_WIDTH = 160


def console(stderr: bool = False) -> Any:
    """A ``rich.console.Console`` on stdout (or stderr) that keeps lines whole when piped."""
    from rich.console import Console

    out = Console(stderr=stderr)
    return out if out.is_terminal else Console(stderr=stderr, width=PIPE_WIDTH)
