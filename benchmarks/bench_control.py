"""Network-scale control: training throughput of the shared and central policies, and a table of
``headway evaluate`` results (docs/control.md, "Per-link agents"; docs/benchmarks.md).

Sections:

- ``env``: decisions per second of the two vector envs alone (random actions): the central
  ``HeadwayVecEnv`` (32 episodes; one decision sets every controlled link) and the shared
  ``AgentVecEnv`` (ceil(32 / agents) episodes, one row per agent); both as environment steps
  and as agent decisions (link headways set) per second.
- ``train``: PPO ``--hp fast`` inside ``learn`` (evaluation and checkpoints excluded), central
  and shared, ``--timesteps`` each; the same two rates.
- ``evaluate``: TTT of uniform, minimum, best-global, best-constant, feedback, and the policies
  of ``train`` on their own network and transferred to the other networks (a shared policy's
  model.zip runs anywhere; a central one only on its own network). Short training: these
  policies show the pipeline, not the learning quality.

    python benchmarks/bench_control.py [--timesteps 60000] [--scenarios braess-paper,braess8-paper]
                                       [--only env,train,evaluate] [--json out.json] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from headway.control.evaluation import evaluate_controllers
from headway.core.params import make_params
from headway.core.parse import load_scenario
from headway.rl.specs import controller_from_spec

SPECS = ("uniform", "minimum", "best-global", "best-constant", "feedback")


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def bench_env(names: list[str], seconds: float = 3.0) -> list[dict[str, Any]]:
    from headway.envs.vec_env import AgentVecEnv, HeadwayVecEnv

    rows = []
    for name in names:
        for kind in ("central", "shared"):
            if kind == "central":
                venv: Any = HeadwayVecEnv(name, 32)
                links = venv.action_space.shape[0]
            else:
                A = int(make_params(load_scenario(name)).network.link_controllable.sum())
                venv = AgentVecEnv(name, math.ceil(32 / A))
                links = 1
            venv.seed(0)
            venv.reset()
            rng = np.random.default_rng(0)
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                venv.step(rng.uniform(-1, 1, (venv.num_envs, *venv.action_space.shape)))
                n += venv.num_envs
            rate = n / (time.perf_counter() - t0)
            rows.append({"scenario": name, "policy": kind, "rows": venv.num_envs,
                         "env_steps_per_s": rate, "agent_decisions_per_s": rate * links,
                         "load": _load()})
    return rows


def bench_train(names: list[str], timesteps: int, workdir: Path) -> list[dict[str, Any]]:
    from headway.rl.config import TrainConfig
    from headway.rl.run import train

    rows = []
    for name in names:
        for kind in ("central", "shared"):
            cfg = TrainConfig.create(name, "ppo", "fast", timesteps=timesteps, eval_freq=0,
                                     checkpoint_freq=10 * timesteps, policy=kind)
            out = workdir / f"{name}-{kind}"
            res = train(cfg, out, progress=False)
            ev = json.loads((out / "evaluation.json").read_text())
            rows.append({"scenario": name, "policy": kind, "episodes": cfg.training.n_envs,
                         "timesteps": res.timesteps_done, "steps_per_s": res.steps_per_s,
                         "agent_decisions_per_s": ev["agent_decisions_per_s"],
                         "final_ttt_veh_h": res.final.ttt_veh_h, "wall_s": res.wall_s,
                         "model": str(out / "model.zip"), "load": _load()})
    return rows


def bench_evaluate(names: list[str], trained: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for name in names:
        params = make_params(load_scenario(name))
        specs: list[tuple[str, str]] = [(s, s) for s in SPECS]
        for t in trained:
            if t["policy"] == "shared" or t["scenario"] == name:
                specs.append((f"{t['policy']} policy trained on {t['scenario']}", t["model"]))
        t0 = time.perf_counter()
        ctrls = [controller_from_spec(s, params) for _, s in specs]
        evals = evaluate_controllers(params, ctrls)
        for (label, _), ev in zip(specs, evals, strict=True):
            rows.append({"scenario": name, "controller": label, "name": ev.controller,
                         "ttt_veh_h": ev.ttt_veh_h,
                         "vs_uniform_pct": ev.improvement_vs_uniform_pct,
                         "vs_minimum_pct": ev.improvement_vs_minimum_pct})
        print(f"  ({name}: {time.perf_counter() - t0:.1f} s)")
    return rows


def _table(rows: list[dict[str, Any]], cols: list[str]) -> None:
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        cells = [f"{r[c]:,.2f}" if isinstance(r[c], float) else str(r[c]) for c in cols]
        print("| " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="braess-paper,braess8-paper")
    ap.add_argument("--timesteps", type=int, default=60_000)
    ap.add_argument("--only", default="env,train,evaluate")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--workdir", type=Path, default=None)
    args = ap.parse_args()
    names = args.scenarios.split(",")
    only = set(args.only.split(","))
    import torch

    torch.set_num_threads(1)
    out: dict[str, Any] = {"command": "benchmarks/bench_control.py", "args": vars(args) | {
        "json": str(args.json), "workdir": str(args.workdir)}}
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench_control-"))
    if "env" in only:
        print("## environment alone (random actions)")
        out["env"] = bench_env(names)
        _table(out["env"], ["scenario", "policy", "rows", "env_steps_per_s",
                            "agent_decisions_per_s", "load"])
    trained: list[dict[str, Any]] = []
    if "train" in only:
        print(f"## PPO --hp fast inside learn, {args.timesteps} steps each")
        trained = out["train"] = bench_train(names, args.timesteps, work)
        _table(trained, ["scenario", "policy", "episodes", "timesteps", "steps_per_s",
                         "agent_decisions_per_s", "final_ttt_veh_h", "wall_s", "load"])
    if "evaluate" in only:
        print("## headway evaluate")
        out["evaluate"] = bench_evaluate(names, trained)
        _table(out["evaluate"], ["scenario", "controller", "name", "ttt_veh_h",
                                 "vs_uniform_pct", "vs_minimum_pct"])
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
