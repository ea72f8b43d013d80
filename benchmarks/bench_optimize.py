"""Open-loop references per scenario: uniform, minimum, best constant, CMA-ES at a few budgets.

Run:  .venv/bin/python benchmarks/bench_optimize.py [--scenarios braess-paper,two-route]
                                                    [--budgets 500,2000,5000] [--seeds 0]

For each scenario it prints TTT [veh·h] of the uniform headway (AV = human), the minimum
headway, the best constant headway per link (:class:`headway.control.optimize.ConstantOptimizer`, 300
evaluations) and the best open-loop schedule (:class:`headway.control.optimize.ScheduleOptimizer`,
CMA-ES started at that best constant; one independent run per budget and seed), with the
improvement over both baselines, the evaluations, the wall time and the evaluations per second.
All timings are from this one run on this machine (CPU count printed in the header).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from headway import builtin_names, load_scenario, make_params
from headway.control.evaluation import evaluate_schedules
from headway.control.evaluation import improvement_pct as imp
from headway.control.optimize import ConstantOptimizer, ScheduleOptimizer

DEFAULT_SCENARIOS = ("braess-paper", "braess8-paper", "two-route", "braess-highway",
                     "braess-paradox")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    ap.add_argument("--budgets", default="500,2000,5000", help="CMA-ES evaluations per run")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--constant-budget", type=int, default=300)
    args = ap.parse_args()
    names = [s for s in args.scenarios.split(",") if s]
    known = set(builtin_names())
    names = [n for n in names if n in known or os.path.exists(n)]
    budgets = [int(b) for b in args.budgets.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}; seeds {seeds}; best-constant budget "
          f"{args.constant_budget}")
    # Warm up numba (cache load / compile) and the cma import outside the timings.
    import cma  # noqa: F401  (its import takes about a second)

    ConstantOptimizer(budget=20).optimize(make_params(load_scenario("two-route")))
    head = (f"{'scenario':15s} {'method':22s} {'seed':>4s} {'TTT [veh·h]':>12s} "
            f"{'vs unif %':>9s} {'vs min %':>9s} {'evals':>6s} {'wall s':>7s} {'evals/s':>8s}")
    print(head)
    print("-" * len(head))
    for name in names:
        p = make_params(load_scenario(name))
        net = p.network
        t0 = time.perf_counter()
        (tu, tm), _ = evaluate_schedules(
            p, np.stack([net.link_human_headway_m, net.link_av_headway_min_m]))
        t_base = time.perf_counter() - t0

        def row(method: str, seed: str, ttt: float, evals: int, wall: float | None,
                _name: str = name, _tu: float = tu, _tm: float = tm) -> None:
            if wall is None:  # a baseline: one simulation, no search
                timing = f"{'-':>7s} {'-':>8s}"
            else:
                timing = f"{wall:7.2f} {evals / wall if wall > 0 else float('nan'):8.0f}"
            print(f"{_name:15s} {method:22s} {seed:>4s} {ttt:12.3f} {imp(ttt, _tu):9.2f} "
                  f"{imp(ttt, _tm):9.2f} {evals:6d} {timing}", flush=True)

        row("uniform", "-", tu, 1, None)
        row("minimum", "-", tm, 1, None)
        print(f"{'':15s} ({t_base * 1e3:.0f} ms for both baselines in one batched rollout)")
        for seed in seeds:
            const = ConstantOptimizer(budget=args.constant_budget, seed=seed).optimize(p)
            row("best constant", str(seed), const.ttt_veh_h, const.evaluations, const.seconds)
            for b in budgets:
                r = ScheduleOptimizer(budget=b, seed=seed).optimize(p, initial_m=const.decisions_m)
                flag = "*" if r.interrupted else ""
                row(f"CMA-ES schedule {b}{flag}", str(seed), r.ttt_veh_h, r.evaluations,
                    r.seconds)
        print()


if __name__ == "__main__":
    main()
