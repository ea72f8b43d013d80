"""The whole SUMO cross-check of eq. 1 from one command (docs/capacity.md).

Creates the SUMO venv if needed (``sumo_env.py``), runs the capacity grid (``capacity.py``,
``--jobs`` SUMO processes at a time, two by default) and, beside it in one more process, the
string-stability runs (``stability.py``) and the dynamic check (``dynamic.py``); then the
tables and figures (``report.py``: ``OUT/tables.md`` and ``docs/img/capacity-*.png``), and
prints the wall time:

    PYTHONPATH=src nice -n 10 python benchmarks/sumo/run_all.py --out runs/sumo
    make -C benchmarks/sumo                                  # the same
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import resource
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import capacity  # noqa: E402  (the benchmark's own folder)
import dynamic  # noqa: E402
import report  # noqa: E402
import stability  # noqa: E402
import sumo_env  # noqa: E402


def _stability_and_dynamic(out: Path) -> None:
    """The string-stability runs, then the dynamic check (both write to ``out``)."""
    stability.run_all(out)
    dynamic.run(out)


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/sumo"))
    ap.add_argument("--img", type=Path, default=Path("docs/img"))
    ap.add_argument("--jobs", type=int, default=capacity.JOBS,
                    help="SUMO processes at a time in the capacity grid")
    args = ap.parse_args(argv)
    started = time.perf_counter()
    try:
        sumo_env.ensure_venv()
        with ThreadPoolExecutor(max_workers=1) as side:
            rest = side.submit(_stability_and_dynamic, args.out)
            capacity.run_grid(capacity.grid() + capacity.extra_points(), args.out,
                              samples_for=capacity.fd_points(), jobs=args.jobs)
            grid_s = time.perf_counter() - started
            rest.result()
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = report.main(["--runs", str(args.out), "--img", str(args.img)])
    (args.out / "tables.md").write_text(buf.getvalue(), encoding="utf-8")
    total = time.perf_counter() - started
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    own = resource.getrusage(resource.RUSAGE_SELF)
    cpu = child.ru_utime + child.ru_stime + own.ru_utime + own.ru_stime
    print(f"wrote {args.out / 'tables.md'} and {args.img}/capacity-*.png; grid "
          f"{grid_s / 60:.1f} min, total {total / 60:.1f} min wall, {cpu / 60:.1f} min CPU; "
          f"load average {os.getloadavg()[0]:.1f}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
