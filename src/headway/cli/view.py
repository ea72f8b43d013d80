"""``headway view RUN [RUN2] [--out FILE.html]``: the interactive run viewer (``docs/viewer.md``).

Errors (a folder that is not a run, two runs of different networks, a malformed table) print
one ``error: ...`` line and exit with 2 (:mod:`headway.cli.errors`).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from headway.cli.errors import fail
from headway.viz.viewer import RunFolderError, ViewerOptions, read_run_folder, write_viewer

__all__ = ["view"]


def view(
    run: Annotated[Path, typer.Argument(help="Run folder written by `headway simulate --out`.")],
    run2: Annotated[
        Path | None, typer.Argument(help="A second run of the same network, shown beside it.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="HTML file to write; default RUN/view.html.")
    ] = None,
    bits: Annotated[
        int | None, typer.Option(help="Bits per stored value, 8 or 16 (default: by size).")
    ] = None,
) -> None:
    """Write one self-contained HTML page that plays a run (or two side by side) on the map."""
    try:
        options = ViewerOptions(bits=bits)
    except ValueError as exc:
        raise fail(f"--bits: {exc}") from None
    target = out if out is not None else run / "view.html"
    if target.exists() and target.is_dir():
        raise fail(f"--out: {target} is a directory")
    try:
        runs = [read_run_folder(run)] + ([read_run_folder(run2)] if run2 is not None else [])
        page = write_viewer(runs, target, options)
    except RunFolderError as exc:
        raise fail(str(exc)) from None
    for note in page.notes:
        print(f"note: {note}", file=sys.stderr)
    size_mb = len(page.html.encode("utf-8")) / 1e6
    typer.echo(f"wrote {target} ({size_mb:.1f} MB)")
