"""The value of feedback on days that differ (issue 24's "gap to a schedule re-optimised for each
day"), measured in one run: a trained policy (``--run``, a ``headway train`` run folder) on
held-out test days (seeds 2 000 000 + i, :class:`headway.core.arrays.days.DayVariation`'s defaults:
demand per origin x U(0.8, 1.2), the peak shifted by U(-15, +15) min), beside

- the minimum and uniform headways,
- the policy's own nominal-day headways played open-loop, every day the same (the policy
  without its feedback: the difference is what reacting to the day is worth),
- ``--schedule`` (e.g. the run's ``warm_start_schedule.csv``) played open-loop, every day the
  same,
- a schedule re-optimised for each day: the open-loop gradient optimiser
  (:class:`headway.control.gradient.GradientOptimizer`, ``--iterations`` from the minimum
  headway) on that day's own dynamics, which knows the day in advance. It is not the day's
  optimum (the optimiser stops after ``--iterations``), so the gap it shows is a lower bound on
  what knowing the day is worth.

Every TTT is the compiled kernel's [veh·h].

    python benchmarks/bench_day_reoptimised.py --scenario siouxfalls --run RUN_DIR \\
        [--schedule RUN_DIR/warm_start_schedule.csv] [--days 3] [--iterations 100]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="siouxfalls")
    ap.add_argument("--run", required=True, help="a headway train run folder")
    ap.add_argument("--schedule", help="a headway schedule CSV to play open-loop every day")
    ap.add_argument("--days", type=int, default=3, help="test days (seeds 2,000,000 + i)")
    ap.add_argument("--iterations", type=int, default=100,
                    help="gradient iterations of each day's re-optimised schedule")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    if args.days < 1 or args.iterations < 1:
        ap.error("--days and --iterations must be positive")
    import torch

    torch.set_num_threads(1)
    from headway.control.evaluation import evaluate_on_days
    from headway.control.gradient import GradientOptimizer
    from headway.core.arrays.days import TEST_SEED_START, DayVariation
    from headway.core.arrays.params import make_params
    from headway.core.scenarios.parse import load_scenario
    from headway.core.simulation.dynamics import rollout
    from headway.core.simulation.schedule import schedule_to_csv
    from headway.rl.specs import controller_from_spec

    print(f"# x86_64, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the "
          f"start; {args.scenario}, policy {args.run}, {args.days} test days, re-optimised by "
          f"{args.iterations} gradient iterations from the minimum", flush=True)
    params = make_params(load_scenario(args.scenario))
    seeds = [TEST_SEED_START + i for i in range(args.days)]
    nominal = rollout(params, controller_from_spec(args.run, params))
    own = Path(args.json or "bench_day_reoptimised.json").with_suffix(".policy_schedule.csv")
    own.write_text(schedule_to_csv(nominal.headway_m[:, 0, :], params), encoding="utf-8")
    print(f"the policy on the nominal day: {nominal.summary().ttt_veh_h:,.2f} veh·h; its "
          f"headways as a schedule: {own}", flush=True)
    specs = {"policy": args.run, "policy's nominal schedule": str(own),
             **({"schedule": args.schedule} if args.schedule else {})}
    rows, _ = evaluate_on_days(params, [controller_from_spec(s, params) for s in specs.values()],
                               DayVariation(), seeds)
    table = {"uniform": rows[0].ttt_veh_h, "minimum": rows[1].ttt_veh_h,
             **{k: r.ttt_veh_h for k, r in zip(specs, rows[2:], strict=True)}}
    reopt = []
    for seed, (day_p, _) in zip(seeds, DayVariation().seeded(params, seeds), strict=True):
        t0 = time.perf_counter()
        found = GradientOptimizer(iterations=args.iterations, starts=("minimum",)).optimize(day_p)
        reopt.append(found.ttt_veh_h)
        print(f"day {seed}: re-optimised {found.ttt_veh_h:,.2f} veh·h in "
              f"{time.perf_counter() - t0:.0f} s; policy {table['policy'][len(reopt) - 1]:,.2f}, "
              f"minimum {table['minimum'][len(reopt) - 1]:,.2f}", flush=True)
    table["re-optimised per day"] = np.array(reopt)
    print("\n| day seed | " + " | ".join(table) + " |")
    print("|---" * (len(table) + 1) + "|")
    for j, seed in enumerate(seeds):
        print(f"| {seed} | " + " | ".join(f"{v[j]:,.2f}" for v in table.values()) + " |")
    print("| mean | " + " | ".join(f"{v.mean():,.2f}" for v in table.values()) + " |")
    gap = table["policy"] - table["re-optimised per day"]
    print(f"\npolicy minus the re-optimised schedule: {gap.mean():,.2f} veh·h on average "
          f"({100 * gap.mean() / table['re-optimised per day'].mean():.2f}%), per day "
          + ", ".join(f"{g:,.2f}" for g in gap))
    for name in ("policy's nominal schedule", "schedule"):
        if name in table:
            fb = table[name] - table["policy"]
            print(f"{name} open-loop minus the policy: {fb.mean():,.2f} veh·h on average, per "
                  "day " + ", ".join(f"{g:,.2f}" for g in fb))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"seeds": seeds, "iterations": args.iterations,
             **{k: v.tolist() for k, v in table.items()}}, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
