"""Cold compile time of the simulation kernel: what a new user pays on the first ``make demo``.

Run:
    .venv/bin/python benchmarks/bench_compile.py [--src DIR] [--repeat 1]

Each run is a fresh process with ``NUMBA_CACHE_DIR`` set to an empty temporary folder, so that
numba finds no cached machine code and compiles everything: ``import headway``, then the first
``step`` at B = 1 (the one-state variant of the kernel) and the first at B = 2 (the lane-block
variant) on braess-paper, each timed in wall-clock and in CPU seconds of the process (the
CPU time depends much less on the machine's load). ``--src`` is the ``src`` folder to run (default this
working tree's; another revision's from ``git archive REV | tar -x -C DIR``): alternate the two
on a loaded machine. Prints one line per run, and the median of each column.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

_WORKER = """
import json, time
clock = (time.perf_counter, time.process_time)
t0 = [c() for c in clock]
import numpy as np
import headway
t1 = [c() for c in clock]
p = headway.make_params(headway.load_scenario("braess-paper"))
h = p.network.link_human_headway_m
headway.step(headway.initial_state(p, 1), h, p)
t2 = [c() for c in clock]
headway.step(headway.initial_state(p, 2), np.broadcast_to(h, (2, h.shape[0])), p)
t3 = [c() for c in clock]
out = {}
for k, (a, b) in {"import": (t0, t1), "one_state": (t1, t2), "lane_blocks": (t2, t3)}.items():
    out[k + "_s"] = b[0] - a[0]
    out[k + "_cpu_s"] = b[1] - a[1]
print(json.dumps(out))
"""


def run_once(src: Path) -> dict[str, float]:
    """One cold run: the seconds of each phase."""
    with tempfile.TemporaryDirectory(prefix="headway-cold-") as cache:
        env = {**os.environ, "PYTHONPATH": str(src), "NUMBA_CACHE_DIR": cache}
        res = subprocess.run([sys.executable, "-c", _WORKER], env=env, capture_output=True,
                             text=True, check=True)
    out: dict[str, float] = json.loads(res.stdout.strip().splitlines()[-1])
    out["total_s"] = sum(v for k, v in out.items() if not k.endswith("_cpu_s"))
    out["total_cpu_s"] = sum(v for k, v in out.items() if k.endswith("_cpu_s"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--src", type=Path, default=REPO / "src", help="the src folder to run")
    ap.add_argument("--repeat", type=int, default=1, help="cold runs (each a fresh process)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        print("error: --repeat must be at least 1", file=sys.stderr)
        return 2
    runs = []
    for i in range(args.repeat):
        r = run_once(args.src.resolve())
        runs.append(r)
        print(f"run {i + 1}: " + ", ".join(f"{k} {v:.1f}" for k, v in r.items()), flush=True)
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    print("median: " + ", ".join(f"{k} {v:.1f}" for k, v in med.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
