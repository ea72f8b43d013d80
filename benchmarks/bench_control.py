"""Network-scale control: training throughput of the shared and central policies, and a table of
``headway evaluate`` results (docs/control-agents.md, "Per-link agents";
docs/benchmarks-training.md).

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
- ``targets`` (issue 10's targets; not in the default ``--only``): the shared policy of the
  default ``headway train siouxfalls --policy shared`` (trained here, or ``--model DIR`` of such a
  run; its ``best_model.zip``, the best of the run's evaluations, with the last ``model.zip``
  shown beside it) against uniform, minimum, best-global, best-constant and feedback on
  siouxfalls, the share of best-constant's improvement over uniform it reaches, its training
  wall time and agent-decisions/s inside ``learn``; then the same model file, unchanged, on
  Anaheim imported with ``headway import tntp``'s default conversion (``--anaheim DIR`` of the TNTP files,
  default ``../shared/data/tntp/Anaheim``) against uniform and minimum.

    python benchmarks/bench_control.py [--timesteps 60000] [--scenarios braess-paper,braess8-paper]
                                       [--only env,train,evaluate,targets] [--json out.json]
                                       [--workdir DIR] [--model DIR] [--anaheim DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from headway.control.evaluation import evaluate_controllers
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario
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


#: Issue 10's targets for the siouxfalls shared policy.
TARGET_SHARE_PCT = 90.0
TARGET_TRAIN_S = 15 * 60.0


def _train_default_shared(workdir: Path) -> Path:
    """``headway train siouxfalls --policy shared`` with its defaults, into ``workdir``."""
    from headway.rl.config import TrainConfig
    from headway.rl.run import train

    out = workdir / "siouxfalls-shared"
    train(TrainConfig.create("siouxfalls", "ppo", "fast", policy="shared"), out, progress=False)
    return out


def _import_anaheim(tntp_dir: Path, workdir: Path) -> Path:
    """``headway import tntp`` of Anaheim with the default conversion; the scenario file."""
    from headway.cli.app import main as cli

    out = workdir / "anaheim"
    if not (out / "scenario.toml").is_file():
        code = cli(["import", "tntp", str(tntp_dir / "Anaheim_net.tntp"),
                    str(tntp_dir / "Anaheim_trips.tntp"), "--out", str(out)])
        if code != 0:
            raise SystemExit(f"headway import tntp failed ({code})")
    return out / "scenario.toml"


def _evaluate(scenario: str, specs: list[tuple[str, str]]) -> dict[str, float]:
    params = make_params(load_scenario(scenario))
    ctrls = [controller_from_spec(s, params) for _, s in specs]
    evals = evaluate_controllers(params, ctrls)
    return {label: ev.ttt_veh_h for (label, _), ev in zip(specs, evals, strict=True)}


def bench_targets(model_dir: Path | None, anaheim: Path, workdir: Path) -> dict[str, Any]:
    """Issue 10's targets (module doc, ``targets``); prints each with whether it is met."""
    t0 = time.perf_counter()
    run = model_dir or _train_default_shared(workdir)
    ev = json.loads((run / "evaluation.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    # The policy the run selects (best_model.zip: the best of its evaluations on the nominal
    # scenario, the one `headway reproduce` and `load_policy` use), and its last model.
    model = str(run / "best_model.zip")
    rows = list(csv.DictReader((run / "eval.csv").open()))
    best_row = min(rows, key=lambda r: float(r["ttt_veh_h"]))
    print(f"  policy {model}: {ev['timesteps']} decisions, {cfg['training']['n_envs']} "
          f"episode(s), training {ev['wall_s']:.0f} s, {ev['agent_decisions_per_s']:.0f} "
          f"agent-decisions/s in learn (load {_load()}); best of {len(rows)} evaluations at "
          f"{best_row['timesteps']} decisions")
    ttt = _evaluate("siouxfalls", [(s, s) for s in SPECS] + [
        ("shared", model), ("shared (last)", str(run / "model.zip"))])
    for k, v in ttt.items():
        print(f"  siouxfalls {k:14s} {v:12.2f} veh·h")
    gain = ttt["uniform"] - ttt["best-constant"]
    share = 100.0 * (ttt["uniform"] - ttt["shared"]) / gain if gain > 0 else float("nan")
    beaten = {k: ttt["shared"] < ttt[k] for k in ("uniform", "minimum", "best-global",
                                                   "feedback")}
    print(f"  shared beats {', '.join(k for k, b in beaten.items() if b) or 'none'}; "
          f"misses {', '.join(k for k, b in beaten.items() if not b) or 'none'}")
    print(f"  share of best-constant's improvement over uniform: {share:.1f}% (target >= "
          f"{TARGET_SHARE_PCT:.0f}%: {'met' if share >= TARGET_SHARE_PCT else 'missed'})")
    print(f"  training {ev['wall_s']:.0f} s (target <= {TARGET_TRAIN_S:.0f} s: "
          f"{'met' if ev['wall_s'] <= TARGET_TRAIN_S else 'missed'})")
    scen = _import_anaheim(anaheim, workdir)
    ana = _evaluate(str(scen), [("uniform", "uniform"), ("minimum", "minimum"),
                                ("shared (siouxfalls)", model),
                                ("shared (siouxfalls, last)", str(run / "model.zip"))])
    for k, v in ana.items():
        print(f"  Anaheim {k:20s} {v:12.2f} veh·h")
    print(f"  transfer beats uniform: {'yes' if ana['shared (siouxfalls)'] < ana['uniform'] else 'no'}")
    return {"model": model, "best_at_timesteps": int(best_row["timesteps"]),
            "train_wall_s": ev["wall_s"], "timesteps": ev["timesteps"],
            "agent_decisions_per_s": ev["agent_decisions_per_s"], "siouxfalls": ttt,
            "share_of_best_constant_pct": share, "beats": beaten, "anaheim": ana,
            "anaheim_scenario": str(scen), "bench_s": time.perf_counter() - t0, "load": _load()}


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
    ap.add_argument("--model", type=Path, default=None,
                    help="targets: a finished `headway train siouxfalls --policy shared` run")
    ap.add_argument("--anaheim", type=Path,
                    default=Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "tntp"
                    / "Anaheim")
    args = ap.parse_args()
    names = args.scenarios.split(",")
    only = set(args.only.split(","))
    import torch

    torch.set_num_threads(1)
    out: dict[str, Any] = {"command": "benchmarks/bench_control.py", "args": vars(args) | {
        "json": str(args.json), "workdir": str(args.workdir), "model": str(args.model),
        "anaheim": str(args.anaheim)}}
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
    if "targets" in only:
        print("## targets: siouxfalls shared policy, transfer to Anaheim")
        out["targets"] = bench_targets(args.model, args.anaheim, work)
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
