"""Tune training settings (docs/control-network.md, "The quick budget" and "Why 4
episodes × 32 steps per row").

One PPO run per (variant, scenario, seed), and the deterministic policy's TTT [veh·h] on the
nominal scenario beside references: uniform, minimum, and either the CMA-ES schedule
(``--reference cmaes``: ``ScheduleOptimizer`` with ``--cma-budget`` evaluations, seed 0, as
``headway reproduce`` runs it) or the best constant headway per link (``--reference constant``:
``ConstantOptimizer`` with ``--constant-budget`` evaluations); and the share of that
reference's improvement over uniform the policy reaches [%]. The policy is evaluated as the
reproduction evaluates it (``best_model.zip``, one rollout of its controller).

``--base quick`` (default) starts from the central policy of ``headway reproduce --budget
quick`` (its timesteps, environments and learning-rate schedule); ``--base shared`` from the
default of ``headway train SCENARIO --policy shared``.

A variant is ``NAME:key=value,key=value``; keys are the run's (``timesteps``, ``n_envs``,
``agent_reward`` global or local), the preset's (``normalize_obs``, ``normalize_reward``) or
PPO's (``learning_rate``, ``lr_schedule``, ``n_steps``, ``batch_size``, ``n_epochs``,
``gamma``, ``gae_lambda``, ``ent_coef``, ``log_std_init``, ``clip_range``, ``net_arch`` as
``64x64``). Unset keys keep the base's value.

    python benchmarks/tune_training.py --variant "budget:" --variant "lstd:log_std_init=-1" \\
        [--base quick|shared] [--seeds 0,1,2,3,4] [--scenarios braess-paper,braess8-paper] \\
        [--reference cmaes|constant] [--eval-freq N] [--jobs 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from headway.experiments.budgets import BUDGETS, TABLE_SCENARIOS

_RUN_KEYS = ("timesteps", "n_envs", "agent_reward")
_PRESET_KEYS = ("normalize_obs", "normalize_reward")


def _value(text: str) -> Any:
    if text in ("true", "false"):
        return text == "true"
    if "x" in text and all(p.isdigit() for p in text.split("x")):
        return tuple(int(p) for p in text.split("x"))
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    """``NAME:k=v,k=v`` -> (name, settings)."""
    name, _, rest = text.partition(":")
    settings = {}
    for item in filter(None, rest.split(",")):
        k, _, v = item.partition("=")
        settings[k.strip()] = _value(v.strip())
    return name, settings


def config(base: str, scenario: str, seed: int, settings: dict[str, Any],
           eval_freq: int) -> Any:
    """The TrainConfig of one run: the base's, with ``settings`` applied."""
    from headway.envs.config import EnvConfig
    from headway.rl.config import TrainConfig

    env = EnvConfig(agent_reward=settings.get("agent_reward", "global"))
    if base == "quick":
        b = BUDGETS["quick"]
        ts = int(settings.get("timesteps", b.timesteps(scenario)))
        cfg = TrainConfig.create(scenario, "ppo", b.hp, timesteps=ts, seed=seed,
                                 eval_freq=eval_freq, checkpoint_freq=10 * ts,
                                 n_envs=settings.get("n_envs", b.n_envs),
                                 lr_schedule=settings.get("lr_schedule", b.lr_schedule), env=env)
    else:
        cfg = TrainConfig.create(scenario, "ppo", "fast", policy="shared", seed=seed,
                                 eval_freq=eval_freq, timesteps=settings.get("timesteps"),
                                 n_envs=settings.get("n_envs"),
                                 lr_schedule=settings.get("lr_schedule"), env=env)
        cfg = replace(cfg, checkpoint_freq=10 * cfg.timesteps)
    algo = {k: v for k, v in settings.items()
            if k not in (*_RUN_KEYS, *_PRESET_KEYS, "lr_schedule")}
    tp = replace(cfg.training, params=replace(cfg.training.params, **algo),
                 **{k: settings[k] for k in _PRESET_KEYS if k in settings})
    return replace(cfg, training=tp)


def run_one(base: str, scenario: str, seed: int, settings: dict[str, Any], workdir: str,
            eval_freq: int) -> dict[str, Any]:
    """Train one policy; its TTT as the reproduction evaluates it."""
    from headway.core.arrays.params import make_params
    from headway.core.scenarios.parse import load_scenario
    from headway.core.simulation.dynamics import rollout
    from headway.rl.policy import load_policy
    from headway.rl.run import train

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cfg = config(base, scenario, seed, settings, eval_freq)
    run_dir = Path(tempfile.mkdtemp(prefix=f"{scenario}-s{seed}-", dir=workdir)) / "run"
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    res = train(cfg, run_dir, progress=False)
    params = make_params(load_scenario(scenario))
    ttt = rollout(params, load_policy(run_dir, "best").controller(params)).summary()
    return {"scenario": scenario, "seed": seed, "ttt_veh_h": ttt.ttt_veh_h,
            "train_wall_s": time.perf_counter() - t0, "train_cpu_s": time.process_time() - cpu0,
            "steps_per_s": res.steps_per_s, "timesteps": res.timesteps_done,
            "run_dir": str(run_dir), "load": os.getloadavg()[0]}


def references(scenarios: list[str], kind: str, cma_budget: int,
               constant_budget: int) -> dict[str, dict[str, float]]:
    """Uniform, minimum and the reference (CMA-ES schedule or best constant) [veh·h]."""
    from headway.control.evaluation import baselines
    from headway.control.optimize import ConstantOptimizer, ScheduleOptimizer
    from headway.core.arrays.params import make_params
    from headway.core.scenarios.parse import load_scenario

    out = {}
    for name in scenarios:
        p = make_params(load_scenario(name))
        base = baselines(p)
        if kind == "cmaes":
            best = ScheduleOptimizer(budget=cma_budget, constant_budget=max(3, cma_budget // 10),
                                     seed=0).optimize(p).ttt_veh_h
        else:
            best = ConstantOptimizer(budget=constant_budget, seed=0).optimize(p).ttt_veh_h
        out[name] = {"uniform": base.uniform.ttt_veh_h, "minimum": base.minimum.ttt_veh_h,
                     "reference": best}
    return out


def share_pct(ttt: float, ref: dict[str, float]) -> float:
    """Share of the reference's improvement over uniform reached [%]."""
    gain = ref["uniform"] - ref["reference"]
    return 100.0 * (ref["uniform"] - ttt) / gain if gain > 0 else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", action="append", default=[])
    ap.add_argument("--base", choices=("quick", "shared"), default="quick")
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--scenarios", default=",".join(TABLE_SCENARIOS))
    ap.add_argument("--reference", choices=("cmaes", "constant"), default="cmaes")
    ap.add_argument("--cma-budget", type=int, default=BUDGETS["quick"].cma_budget)
    ap.add_argument("--constant-budget", type=int, default=1000)
    ap.add_argument("--eval-freq", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    names = args.scenarios.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    variants = [parse_variant(v) for v in (args.variant or ["base:"])]
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    refs = references(names, args.reference, args.cma_budget, args.constant_budget)
    label = (f"CMA-ES {args.cma_budget}" if args.reference == "cmaes"
             else f"best constant {args.constant_budget}")
    print(f"references ({time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f}):")
    for n, r in refs.items():
        print(f"  {n}: uniform {r['uniform']:.2f}, minimum {r['minimum']:.2f}, "
              f"{label} {r['reference']:.2f}")
    work = tempfile.mkdtemp(prefix="tune_training-")
    out: dict[str, Any] = {"args": vars(args) | {"json": str(args.json)}, "references": refs,
                           "variants": {}}
    print("| variant | " + " | ".join(f"{n} TTT, % of {label}" for n in names)
          + " | mean % | s per run | CPU s per run | load |")
    print("|---" * (len(names) + 5) + "|")
    ctx = get_context("spawn")
    for vname, settings in variants:
        jobs = [(n, s) for n in names for s in seeds]
        t = time.perf_counter()
        with ProcessPoolExecutor(args.jobs, mp_context=ctx) as pool:
            futs = [pool.submit(run_one, args.base, n, s, settings, work, args.eval_freq)
                    for n, s in jobs]
            rows = [f.result() for f in futs]
        cells, shares = [], []
        for n in names:
            ttts = [r["ttt_veh_h"] for r in rows if r["scenario"] == n]
            sh = [share_pct(x, refs[n]) for x in ttts]
            shares.append(float(np.mean(sh)))
            cells.append(f"{np.mean(ttts):.2f} ± {np.std(ttts):.2f}, {np.mean(sh):.0f}%")
        wall = float(np.mean([r["train_wall_s"] for r in rows]))
        cpu = float(np.mean([r["train_cpu_s"] for r in rows]))
        print(f"| {vname} | " + " | ".join(cells) + f" | {np.mean(shares):.1f} | {wall:.1f} "
              f"| {cpu:.1f} | {os.getloadavg()[0]:.1f} |", flush=True)
        out["variants"][vname] = {"settings": settings, "runs": rows,
                                  "wall_s": time.perf_counter() - t}
        if args.json is not None:
            args.json.write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
