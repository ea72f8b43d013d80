"""Training benchmark: throughput of ``--hp paper`` vs ``--hp fast`` and time to a good policy.

Usage::

    .venv/bin/python benchmarks/bench_training.py                 # everything (~30-45 min)
    .venv/bin/python benchmarks/bench_training.py --only throughput
    .venv/bin/python benchmarks/bench_training.py --only policy --seeds 0 1 2
    .venv/bin/python benchmarks/bench_training.py --json results.json

Sections (each prints a table; ``--json`` saves every figure):

1. ``env``: environment steps (decisions) per second without learning, single
   :class:`headway.envs.gym_env.HeadwayEnv` and the batched :class:`headway.envs.vec_env.HeadwayVecEnv`.
2. ``throughput``: environment steps per second inside SB3's ``learn`` (evaluation and
   checkpoints excluded) for the ``paper`` and ``fast`` presets, beside the 430 steps/s the
   authors' environment runs PPO at on this machine (docs/benchmarks-training.md).
3. ``policy``: the default ``headway train SCENARIO`` (PPO, ``fast``, default timesteps) per
   seed: final and best TTT against the uniform and minimum-headway baselines and the CMA-ES
   open-loop schedule (``headway.control.optimize.ScheduleOptimizer``),
   wall-clock time to 90% of the CMA-ES improvement over uniform, and to within 0.1% of the
   minimum-headway TTT.
4. ``paper``: the ``paper`` preset for the same wall-clock as a default ``fast`` run
   (what the fast settings buy and what they cost in final quality).

The machine is shared: every row records the 1-minute load average while it ran.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from headway.control.evaluation import baselines
from headway.control.optimize import ScheduleOptimizer
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario
from headway.envs.gym_env import HeadwayEnv
from headway.rl.config import TrainConfig
from headway.rl.presets import preset
from headway.rl.run import train as train_run

AUTHORS_STEPS_PER_S = 430.0
console = Console(width=170)


def _load() -> float:
    return round(os.getloadavg()[0], 2)


# ------------------------------------------------------------------------------ 1. env


def bench_env(scenarios: list[str], seconds: float = 2.0) -> list[dict[str, Any]]:
    """Decisions per second of the single env and of the batched vector env (no learning)."""
    from headway.envs.vec_env import HeadwayVecEnv

    rows = []
    for sc in scenarios:
        env = HeadwayEnv(sc)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        acts = rng.uniform(-1, 1, (256, env.action_space.shape[0])).astype(np.float32)
        n, t0, load0 = 0, time.perf_counter(), _load()
        while time.perf_counter() - t0 < seconds:
            _, _, term, _, _ = env.step(acts[n % 256])
            n += 1
            if term:
                env.reset()
        single = n / (time.perf_counter() - t0)
        row = {"scenario": sc, "single_env_steps_per_s": single, "load": load0}
        for N in (16, 64):
            vec = HeadwayVecEnv(sc, N)
            vec.seed(0)
            vec.reset()
            a = rng.uniform(-1, 1, (N, env.action_space.shape[0])).astype(np.float32)
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                vec.step(a)
                n += 1
            row[f"vec{N}_steps_per_s"] = n * N / (time.perf_counter() - t0)
        rows.append(row)
    t = Table(title="Environment steps (decisions) per second, no learning")
    for c in ("scenario", "single env", "VecEnv N=16", "VecEnv N=64", "load"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(r["scenario"], f"{r['single_env_steps_per_s']:,.0f}",
                  f"{r['vec16_steps_per_s']:,.0f}", f"{r['vec64_steps_per_s']:,.0f}",
                  f"{r['load']:.1f}")
    console.print(t)
    return rows


# ------------------------------------------------------------------------------ 2. throughput


def bench_throughput(scenarios: list[str], workdir: Path, rollouts: int = 10,
                     fast_rollouts: int = 30) -> list[dict[str, Any]]:
    """Steps per second inside ``learn`` for the paper and fast PPO presets."""
    rows = []
    for sc in scenarios:
        for hp, k in (("paper", rollouts), ("fast", fast_rollouts)):
            tp = preset("ppo", hp)
            steps = k * tp.params.rollout_steps(tp.n_envs)
            cfg = TrainConfig.create(sc, "ppo", hp, timesteps=steps, eval_freq=0,
                                        checkpoint_freq=0)
            load0 = _load()
            res = train_run(cfg, workdir / f"tp-{sc}-{hp}", progress=False)
            rows.append({"scenario": sc, "hp": hp, "n_envs": tp.n_envs, "timesteps": steps,
                         "steps_per_s": res.steps_per_s, "load": max(load0, _load())})
    t = Table(title=f"PPO training throughput inside learn (authors' env: "
                    f"{AUTHORS_STEPS_PER_S:.0f} steps/s)")
    for c in ("scenario", "hp", "envs", "steps", "steps/s", "x authors'", "load"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(r["scenario"], r["hp"], str(r["n_envs"]), f"{r['timesteps']:,}",
                  f"{r['steps_per_s']:,.0f}", f"{r['steps_per_s'] / AUTHORS_STEPS_PER_S:.1f}",
                  f"{r['load']:.1f}")
    console.print(t)
    return rows


# ------------------------------------------------------------------------------ 3. policy


def references(scenario: str, cma_budget: int) -> dict[str, Any]:
    """Uniform, minimum and the CMA-ES schedule's TTT."""
    params = make_params(load_scenario(scenario))
    ref: dict[str, Any] = {k: v["ttt_veh_h"] for k, v in baselines(params).as_dict().items()}
    t0 = time.perf_counter()
    res = ScheduleOptimizer(budget=cma_budget, seed=0).optimize(params)
    ref["cma_es"] = float(res.ttt_veh_h)
    ref["cma_evaluations"] = int(res.evaluations)
    ref["cma_s"] = time.perf_counter() - t0
    return ref


def polish_learned(scenario: str, rows: list[dict[str, Any]], budget: int) -> dict[str, Any]:
    """CMA-ES started from the best learned schedule (the default start, the best constant,
    can sit on a plateau that hides better schedules): a better estimate of the bound."""
    best = min(rows, key=lambda r: r["final_ttt"])
    params = make_params(load_scenario(scenario))
    res = ScheduleOptimizer(budget=budget, seed=0).optimize(
        params, initial_m=np.array(best["final_headway_m"]))
    return {"cma_from_learned": float(res.ttt_veh_h), "cma_from_learned_start": best["final_ttt"]}


def _first(rows: list[dict[str, str]], threshold: float) -> tuple[float | None, int | None]:
    for r in rows:
        if float(r["ttt_veh_h"]) <= threshold:
            return float(r["wall_s"]), int(r["timesteps"])
    return None, None


def run_policy(scenario: str, seed: int, ref: dict[str, Any], workdir: Path, hp: str = "fast",
               timesteps: int | None = None, eval_freq: int = 5120) -> dict[str, Any]:
    """One default training run; times to the targets from its eval.csv."""
    cfg = TrainConfig.create(scenario, "ppo", hp, timesteps=timesteps, seed=seed,
                                eval_freq=eval_freq)
    run = workdir / f"pol-{scenario}-{hp}-s{seed}"
    load0 = _load()
    t0 = time.perf_counter()
    res = train_run(cfg, run, progress=False)
    wall = time.perf_counter() - t0
    with open(run / "eval.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    u, m = ref["uniform"], ref["minimum"]
    best_ref = ref["cma_es"] if ref.get("cma_es") is not None else min(u, m)
    target = u - 0.9 * (u - best_ref)
    t90, s90 = _first(rows, target)
    t_min, s_min = _first(rows, m * 1.001)
    final = res.final.ttt_veh_h
    return {
        "scenario": scenario, "seed": seed, "hp": hp, "timesteps": res.timesteps_done,
        "final_ttt": final, "best_ttt": res.best_ttt_veh_h,
        "final_vs_uniform_pct": 100 * (u - final) / u,
        "final_vs_minimum_pct": 100 * (m - final) / m,
        "share_of_best_improvement_pct": 100 * (u - final) / (u - best_ref)
        if u != best_ref else None,
        "target_ttt": target, "t_to_target_s": t90, "steps_to_target": s90,
        "t_to_min_0p1_s": t_min, "steps_to_min_0p1": s_min,
        "train_wall_s": res.wall_s, "process_wall_s": wall, "steps_per_s": res.steps_per_s,
        "load": max(load0, _load()),
        "final_headway_m": res.final.headway_m.tolist(),
    }


def bench_policy(scenarios: list[str], seeds: list[int], workdir: Path, cma_budget: int,
                 timesteps: int | None = None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    refs, rows = {}, []
    for sc in scenarios:
        refs[sc] = references(sc, cma_budget)
        for s in seeds:
            rows.append(run_policy(sc, s, refs[sc], workdir, timesteps=timesteps))
            console.print(f"  {sc} seed {s}: final {rows[-1]['final_ttt']:.2f} veh·h in "
                          f"{rows[-1]['train_wall_s']:.0f} s", highlight=False)
        refs[sc].update(polish_learned(sc, [r for r in rows if r["scenario"] == sc],
                                       cma_budget))
    t = Table(title="Default `headway train SCENARIO` (PPO, --hp fast): references [veh·h]")
    for c in ("scenario", "uniform", "minimum", "CMA-ES schedule", "90% target",
              "CMA-ES from learned"):
        t.add_column(c, justify="right")
    for sc, r in refs.items():
        best = r["cma_es"] if r.get("cma_es") is not None else min(r["uniform"], r["minimum"])
        cma = f"{r['cma_es']:.2f}" if r.get("cma_es") is not None else "n/a"
        pol = r.get("cma_from_learned")
        t.add_row(sc, f"{r['uniform']:.2f}", f"{r['minimum']:.2f}", cma,
                  f"{r['uniform'] - 0.9 * (r['uniform'] - best):.2f}",
                  f"{pol:.2f}" if pol is not None else "n/a")
    console.print(t)
    t = Table(title="Learned policy per seed (TTT of the last model, deterministic, nominal)")
    for c in ("scenario", "seed", "steps", "final TTT", "vs uniform", "vs minimum",
              "% of best impr.", "t to 90% [s]", "t to min+0.1% [s]", "train [s]", "load"):
        t.add_column(c, justify="right")
    for r in rows:
        share = r["share_of_best_improvement_pct"]
        t.add_row(
            r["scenario"], str(r["seed"]), f"{r['timesteps']:,}", f"{r['final_ttt']:.2f}",
            f"{r['final_vs_uniform_pct']:+.2f}%", f"{r['final_vs_minimum_pct']:+.2f}%",
            f"{share:.1f}" if share is not None else "n/a",
            f"{r['t_to_target_s']:.0f}" if r["t_to_target_s"] is not None else "never",
            f"{r['t_to_min_0p1_s']:.0f}" if r["t_to_min_0p1_s"] is not None else "never",
            f"{r['train_wall_s']:.0f}", f"{r['load']:.1f}",
        )
    console.print(t)
    return refs, rows


# ------------------------------------------------------------------------------ 4. paper preset


def bench_paper_equal_time(scenarios: list[str], seconds: float, workdir: Path,
                           refs: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper preset for about ``seconds`` of training (timesteps from its throughput)."""
    rows = []
    for sc in scenarios:
        ref = refs.get(sc) or references(sc, 0)
        probe = TrainConfig.create(sc, "ppo", "paper", timesteps=4096, eval_freq=0,
                                      checkpoint_freq=0)
        sps = train_run(probe, workdir / f"probe-{sc}", progress=False).steps_per_s
        steps = int(max(1, sps * seconds // 2048) * 2048)
        rows.append(run_policy(sc, 0, ref, workdir, hp="paper", timesteps=steps,
                               eval_freq=10240))
    t = Table(title=f"--hp paper for ~{seconds:.0f} s of training (seed 0)")
    for c in ("scenario", "steps", "final TTT", "best TTT", "vs uniform", "vs minimum",
              "t to 90% [s]", "train [s]", "load"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(r["scenario"], f"{r['timesteps']:,}", f"{r['final_ttt']:.2f}",
                  f"{r['best_ttt']:.2f}", f"{r['final_vs_uniform_pct']:+.2f}%",
                  f"{r['final_vs_minimum_pct']:+.2f}%",
                  f"{r['t_to_target_s']:.0f}" if r["t_to_target_s"] is not None else "never",
                  f"{r['train_wall_s']:.0f}", f"{r['load']:.1f}")
    console.print(t)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=["env", "throughput", "policy", "paper"], nargs="*")
    ap.add_argument("--scenarios", nargs="*", default=["braess-paper", "braess-highway"])
    ap.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    ap.add_argument("--cma-budget", type=int, default=3000)
    ap.add_argument("--paper-seconds", type=float, default=300.0)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--workdir", type=Path, default=None, help="keep the runs here")
    ap.add_argument("--quick", action="store_true", help="tiny sizes: check the script runs")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    parts = set(args.only or ["env", "throughput", "policy", "paper"])
    tmp = None
    if args.workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_training_")
        workdir = Path(tmp.name)
    else:
        workdir = args.workdir
        workdir.mkdir(parents=True, exist_ok=True)
    out: dict[str, Any] = {"started": time.strftime("%Y-%m-%d %H:%M:%S"),
                           "cpus": os.cpu_count(), "load_at_start": _load(),
                           "python": sys.version.split()[0]}
    console.print(f"[bold]bench_training[/] on {os.cpu_count()} CPUs, load {out['load_at_start']}")
    refs: dict[str, Any] = {}
    if "env" in parts:
        out["env"] = bench_env(args.scenarios)
    if args.quick:
        args.cma_budget, args.paper_seconds, args.seeds = 64, 5.0, args.seeds[:1]
    if "throughput" in parts:
        out["throughput"] = (bench_throughput(args.scenarios, workdir, 1, 2) if args.quick
                             else bench_throughput(args.scenarios, workdir))
    if "policy" in parts:
        refs, out["policy"] = bench_policy(args.scenarios, args.seeds, workdir, args.cma_budget,
                                           timesteps=8192 if args.quick else None)
        out["references"] = refs
    if "paper" in parts:
        out["paper_equal_time"] = bench_paper_equal_time(
            args.scenarios, args.paper_seconds, workdir, refs)
    out["load_at_end"] = _load()
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        console.print(f"results written to {args.json}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
