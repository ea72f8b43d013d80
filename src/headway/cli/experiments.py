"""``headway paradox`` and ``headway reproduce``: the experiments."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from headway.cli.errors import fail
from headway.core.files import FolderInUseError, Interrupted, check_out_folder
from headway.viz import text

__all__ = ["paradox", "reproduce"]


def paradox(
    samples: Annotated[int, typer.Option(help="Random variants of braess-paper to simulate.")] = 3000,
    seed: Annotated[int, typer.Option(help="Random seed of the search.")] = 0,
    link_model: Annotated[str, typer.Option(help="paper | ctm")] = "paper",
    out: Annotated[Path, typer.Option(help="Write candidates.csv, search.json, the scenario.")] = Path(
        "runs/paradox"
    ),
    force: Annotated[bool, typer.Option(
        "--force", help="Replace the --out folder if it already holds files.")] = False,
) -> None:
    """Search variants of braess-paper where the minimum AV headway raises TTT above uniform.
    The --out folder is written whole or not at all; one that already holds files is refused
    unless --force replaces it."""
    from headway.experiments.paradox import SearchSpace, search, write_search_folder

    if samples < 1:
        raise fail(f"--samples must be >= 1, got {samples}")
    if link_model not in ("paper", "ctm"):
        raise fail(f"--link-model must be paper or ctm, got {link_model!r}")
    try:
        check_out_folder(out, force)
    except FolderInUseError as exc:
        raise fail(f"--out: {exc}") from None
    space = SearchSpace(link_model="ctm" if link_model == "ctm" else "paper")
    try:
        with text.StepProgress("paradox", "variants") as bar:
            result = search(samples, seed, space, progress=bar)
    except KeyboardInterrupt:
        raise Interrupted.nothing_written(out) from None
    best = result.best
    typer.echo(f"{samples} variants in {result.seconds:.1f} s ({result.invalid} invalid)")
    typer.echo(f"largest TTT increase of minimum over uniform: "
               f"{result.simplified_from.increase_pct:+.2f}%")
    typer.echo(f"after simplification: {best.increase_pct:+.2f}% (uniform "
               f"{best.ttt_uniform_veh_h:.2f} veh·h, minimum {best.ttt_minimum_veh_h:.2f} veh·h)")
    if write_search_folder(out, result, link_model, force):
        typer.echo(f"wrote candidates.csv, search.json, braess-paradox.toml to {out}")
    else:
        typer.echo(f"no variant where minimum is worse; wrote candidates.csv, search.json to {out}")


def reproduce(
    budget: Annotated[str, typer.Option(help="smoke | quick | paper")] = "quick",
    jobs: Annotated[int, typer.Option(
        help="Parallel worker processes; 0 = one per core.")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder (rerun to resume).")] = Path(
        "runs/reproduce"
    ),
    backend: Annotated[str, typer.Option(help="local | ray")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Start afresh: delete the --out folder first (its runs too).")] = False,
) -> None:
    """Reproduce the paper's results: Table 1, the mu and alpha sweeps, heat maps, report.
    Finished runs are kept in DIR/runs (rerun the same command to resume, also after Ctrl-C);
    a DIR that holds files of anything but a reproduction is refused unless --force."""
    import time

    from headway.core.engine.kernel_cache import kernel_is_cached
    from headway.experiments.execute import execute
    from headway.experiments.plan import Reproduction
    from headway.experiments.report import build_report
    from headway.experiments.runner import (
        default_jobs,
        prepare_reproduction_folder,
        result_path,
        run_all,
    )

    if backend not in ("local", "ray"):
        raise fail(f"--backend must be local or ray, got {backend!r}")
    if jobs < 0:
        raise fail(f"--jobs must be >= 0 (0 = one per core), got {jobs}")
    try:
        rep = Reproduction.create(budget, out)
    except ValueError as exc:
        raise fail(str(exc)) from None
    try:
        prepare_reproduction_folder(out, force)
    except FolderInUseError as exc:
        raise fail(f"--out: {exc}") from None
    n_jobs = jobs or default_jobs()
    command = "headway reproduce " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else (
        f"headway reproduce --budget {budget}")
    reused = len({s.run_id for s in rep.specs if result_path(out, s).is_file()})
    if reused < len(rep.specs) and not kernel_is_cached():
        typer.echo("reproduce: the first run after installing headway compiles the simulation "
                   "kernel (numba): a few minutes before the first runs finish, once, then "
                   "cached", err=True)
    t0 = time.perf_counter()
    with text.StepProgress(f"reproduce ({budget}, {n_jobs} jobs)", "runs",
                           show_after_s=0.0) as bar:

        def on_progress(done: int, total: int, spec: object, elapsed: float) -> None:
            bar.status = f"last: {getattr(spec, 'run_id', '')}" if spec is not None else ""
            bar(done, total)

        try:
            results = run_all(rep.specs, execute, out, n_jobs,
                              "ray" if backend == "ray" else "local", address, on_progress)
        except KeyboardInterrupt:
            kept = len({s.run_id for s in rep.specs if result_path(out, s).is_file()})
            raise Interrupted(
                f"{kept} of {len({s.run_id for s in rep.specs})} runs kept in {out / 'runs'}; "
                "the same command resumes from them") from None
    summary = build_report(rep.budget, out, rep.specs, results, command,
                           time.perf_counter() - t0, runs_reused=reused)
    for name, e in summary["table1"].items():
        typer.echo(f"{name:16s} uniform {e['uniform']:9.2f}  minimum {e['minimum']:9.2f}  "
                   f"CMA-ES {e['cmaes']:9.2f}  learned {e['learned_mean']:9.2f} veh·h")
    typer.echo(f"wrote {out / 'report.md'}, {out / 'report.html'}, {out / 'results.json'}")
    pages = summary.get("viewer_pages", {})
    if pages:
        typer.echo(f"run viewer pages: {', '.join(str(out / p) for p in pages.values())}")


#: click's UsageError (typer vendors click; BadParameter is its public subclass).
