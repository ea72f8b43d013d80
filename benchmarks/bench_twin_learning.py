"""The twin policy gradient (``headway train --algo twin``) against its targets, measured in one
run (docs/control-twin.md, "The twin policy gradient"; issue 24's targets):

- ``train``: for every variant and training seed, one run of ``headway train SCENARIO --policy
  shared --algo twin`` through the Python API (``default``: the preset, with its open-loop
  base; ``network``: without the base, the network alone; ``cold``: no warm start and no base,
  150 policy-gradient steps at a constant learning rate of 3e-3), its wall time, the warm
  start's figures (its schedule's TTT, the fit, and the run's first evaluation: the imitated
  network, or with the base the schedule itself), the nominal-day TTT of ``best_model.zip``
  (and, with a base, of its network alone, as on any other network) and of the last model, and
  where it lies between the minimum headway and ``--bound`` (the best open-loop schedule known,
  benchmarks/bench_gradient.py: 100% = the bound);
- ``days``: each run's ``best_model.zip`` on the held-out test days (the default test seeds of a
  training run, 2 000 000 + i), with the minimum headway and the run's own warm-start schedule
  played open-loop on the same days;
- ``transfer``: the same model file on another network (``--transfer SCENARIO``, e.g. Anaheim
  imported by ``headway import tntp``) against its minimum and uniform headways.

Runs go side by side in ``--jobs`` processes (spawned: JAX does not survive a fork).

    python benchmarks/bench_twin_learning.py [--scenario siouxfalls] [--seeds 0,1,2]
        [--variants default] [--jobs 2] [--days 10] [--bound 22521.87]
        [--transfer /tmp/anaheim/scenario.toml] [--workdir DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

#: Variants: overrides of the twin preset's TwinHyperParams (and the number of steps).
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "network": {"open_loop_base": False},
    "cold": {"schedule_iterations": 0, "learning_rate": 3e-3, "lr_schedule": "constant",
             "iterations": 150, "open_loop_base": False},
}


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def _config(scenario: str, variant: str, seed: int, days: bool) -> Any:
    from headway.envs.config import env_config
    from headway.rl.config import TrainConfig, twin_steps_per_iteration

    env = env_config(options={"days": {}} if days else {})
    over = dict(VARIANTS[variant])
    iterations = over.pop("iterations", None)
    per = twin_steps_per_iteration(scenario, env, "shared")
    cfg = TrainConfig.create(scenario, "twin", policy="shared", seed=seed, env=env)
    hp = replace(cfg.training.params, **over)
    steps = (hp.iterations if iterations is None else iterations) * per
    return replace(cfg, timesteps=steps, training=replace(cfg.training, params=hp,
                                                            timesteps=steps))


def _one(scenario: str, variant: str, seed: int, workdir: str, n_days: int,
         transfer: str | None) -> dict[str, Any]:
    """Train one run, then score it (runs in a worker process)."""
    import torch

    torch.set_num_threads(1)
    from headway.control.evaluation import evaluate_controllers, evaluate_on_days
    from headway.core.arrays.days import DayVariation
    from headway.core.arrays.params import make_params
    from headway.core.scenarios.parse import load_scenario
    from headway.core.simulation.dynamics import rollout
    from headway.rl.config import DEFAULT_TEST_SEEDS
    from headway.rl.policy import load_policy
    from headway.rl.run import train
    from headway.rl.specs import controller_from_spec

    run_dir = Path(workdir) / f"{Path(scenario).stem}-{variant}-s{seed}"
    cfg = _config(scenario, variant, seed, days=False)
    t0 = time.perf_counter()
    res = train(cfg, run_dir, progress=False)
    wall = time.perf_counter() - t0
    rows = [line.split(",") for line in (run_dir / "eval.csv").read_text().splitlines()[1:]]
    first = float(rows[0][2])
    out: dict[str, Any] = {
        "variant": variant, "seed": seed, "wall_s": wall, "load_end": _load(),
        "best_ttt_veh_h": res.best_ttt_veh_h, "last_ttt_veh_h": res.final.ttt_veh_h,
        "first_ttt_veh_h": first, "minimum_ttt_veh_h": res.baselines["minimum"]["ttt_veh_h"],
        "uniform_ttt_veh_h": res.baselines["uniform"]["ttt_veh_h"],
        "warm_start": json.loads((run_dir / "evaluation.json").read_text()).get(
            "twin_warm_start", {}), "run_dir": str(run_dir)}
    params = make_params(load_scenario(scenario))
    best = load_policy(run_dir)
    if best.base is not None:  # the network alone, as it acts on every other network
        alone = rollout(params, replace(best, base=None).controller(params))
        out["network_alone_ttt_veh_h"] = alone.summary().ttt_veh_h
    if n_days:
        seeds = DEFAULT_TEST_SEEDS[:n_days]
        specs = {"policy": str(run_dir)}
        if (run_dir / "warm_start_schedule.csv").is_file():
            specs["open_loop_warm_start"] = str(run_dir / "warm_start_schedule.csv")
        rows_d, _ = evaluate_on_days(params, [controller_from_spec(s, params)
                                              for s in specs.values()], DayVariation(), seeds)
        by_name = {"uniform": rows_d[0], "minimum": rows_d[1],
                   **dict(zip(specs, rows_d[2:], strict=True))}
        out["days"] = {"seeds": list(seeds),
                       **{k: r.ttt_veh_h.tolist() for k, r in by_name.items()}}
    if transfer:
        tp = make_params(load_scenario(transfer))
        ctrls = [controller_from_spec(s, tp) for s in (str(run_dir), "minimum", "uniform")]
        table = evaluate_controllers(tp, ctrls)
        out["transfer"] = {"scenario": transfer, **{
            name: float(row.ttt_veh_h) for name, row in zip(("policy", "minimum", "uniform"),
                                                            table, strict=True)}}
    return out


def _share(ttt: float, minimum: float, bound: float) -> float:
    """Where ``ttt`` lies from the minimum (0%) to the bound (100%)."""
    return 100.0 * (minimum - ttt) / (minimum - bound)


def _report(results: list[dict[str, Any]], bound: float) -> None:
    for variant in dict.fromkeys(r["variant"] for r in results):
        rs = [r for r in results if r["variant"] == variant]
        best = np.array([r["best_ttt_veh_h"] for r in rs])
        last = np.array([r["last_ttt_veh_h"] for r in rs])
        m = rs[0]["minimum_ttt_veh_h"]
        walls = [r["wall_s"] for r in rs]
        sd = best.std(ddof=1) if best.size > 1 else 0.0
        print(f"{variant:8s} {len(rs)} seeds: best_model {best.mean():,.2f} ± {sd:,.2f} veh·h "
              f"({_share(best.mean(), m, bound):.0f}% of the way from the minimum "
              f"{m:,.2f} to the bound {bound:,.2f}); last model {last.mean():,.2f}; "
              f"training {min(walls):.0f}-{max(walls):.0f} s")
        for r in rs:
            w = r["warm_start"]
            ws = (f"; warm start: schedule {w['schedule_ttt_veh_h']:,.2f} in "
                  f"{w['schedule_seconds']:.0f} s, fit MSE {w['imitation_mse']:.4f} of variance "
                  f"{w['imitation_target_variance']:.4f}, first evaluation "
                  f"{r['first_ttt_veh_h']:,.2f}") if w else ""
            if "network_alone_ttt_veh_h" in r:
                ws += f"; best_model's network alone {r['network_alone_ttt_veh_h']:,.2f}"
            print(f"  seed {r['seed']}: best {r['best_ttt_veh_h']:,.2f} "
                  f"({_share(r['best_ttt_veh_h'], m, bound):.0f}%), last "
                  f"{r['last_ttt_veh_h']:,.2f}, {r['wall_s']:.0f} s{ws}")
            if "days" in r:
                d = r["days"]
                parts = [f"{k} {np.mean(v):,.2f} ± {np.std(v, ddof=1):,.2f}"
                         for k, v in d.items() if k != "seeds"]
                wins = sum(a < b for a, b in zip(d["policy"], d["minimum"], strict=True))
                print(f"    {len(d['seeds'])} test days (seeds {d['seeds'][0]}-"
                      f"{d['seeds'][-1]}): " + "; ".join(parts) +
                      f"; policy below the minimum on {wins} of {len(d['seeds'])} days")
            if "transfer" in r:
                t = r["transfer"]
                above = 100 * (t["policy"] - t["minimum"]) / t["minimum"]
                print(f"    transfer to {t['scenario']}: policy {t['policy']:,.2f}, minimum "
                      f"{t['minimum']:,.2f} (policy {abs(above):.2f}% "
                      f"{'above' if above > 0 else 'below'} it), uniform {t['uniform']:,.2f} "
                      "veh·h")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="siouxfalls")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", default="default", help=f"of {', '.join(VARIANTS)}")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--days", type=int, default=10, help="held-out test days (0: none)")
    ap.add_argument("--bound", type=float, default=22_521.87,
                    help="the best open-loop TTT known [veh·h] (siouxfalls: CMA-ES at 12,000 "
                         "evaluations, docs/optimize.md)")
    ap.add_argument("--transfer", default=None, help="a scenario to run the policies on unchanged")
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant {unknown[0]!r} (choose from {', '.join(VARIANTS)})")
    seeds = [int(s) for s in args.seeds.split(",")]
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-twin-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"# {os.uname().machine}, {os.cpu_count()} CPUs, load average {_load()} at the start; "
          f"{args.scenario}, variants {variants}, seeds {seeds}, {args.jobs} jobs, runs in {work}",
          flush=True)
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
        futures = [pool.submit(_one, args.scenario, v, s, str(work), args.days, args.transfer)
                   for v in variants for s in seeds]
        results = []
        for f in futures:
            results.append(f.result())
            r = results[-1]
            print(f"done: {r['variant']} seed {r['seed']}: best {r['best_ttt_veh_h']:,.2f} veh·h "
                  f"in {r['wall_s']:.0f} s ({time.perf_counter() - t0:.0f} s since the start, "
                  f"load {_load()})", flush=True)
    _report(results, args.bound)
    if args.json:
        args.json.write_text(json.dumps({"bound_veh_h": args.bound, "results": results},
                                        indent=1))


if __name__ == "__main__":
    main()
