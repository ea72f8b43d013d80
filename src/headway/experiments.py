"""Reproduce the paper's results section: Table 1, the sweeps over mu and alpha, heat maps.

``headway reproduce`` builds a list of independent runs (:class:`headway.runner.RunSpec`),
executes the unfinished ones in parallel processes (or on Ray), then writes the report from the
per-run JSON files (see :mod:`headway.report`). Kinds of run:

- ``baselines``: uniform (AV = human headway) and minimum headway, one rollout each;
- ``best_constant``: the best constant headway per link (:class:`headway.control.ConstantOptimizer`);
- ``cmaes``: the best open-loop schedule (:class:`headway.control.ScheduleOptimizer`);
- ``train``: a PPO policy (:func:`headway.train.train`), evaluated deterministically on the
  nominal scenario; one run per seed.

Scenario variants (mu, alpha) are written as TOML files under ``DIR/scenarios`` so that every
run, and every reader of the results, can load exactly what was simulated.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from headway.core.dynamics import Rollout, rollout
from headway.core.files import atomic_write_text
from headway.core.params import make_params
from headway.core.parse import load_scenario
from headway.core.scenario import Scenario
from headway.core.schedule import schedule_to_csv
from headway.core.write import scenario_to_toml
from headway.plots import link_density_ratio
from headway.runner import RunSpec

#: Scenarios of Table 1 (the paper's two networks and our Braess-like case).
TABLE_SCENARIOS: tuple[str, ...] = ("braess-paper", "braess8-paper", "braess-paradox")
#: The scenario of the sensitivity sweeps (the paper uses the classic Braess network).
SWEEP_SCENARIO = "braess-paper"

#: The paper's Table 1: policy improvement [%] vs (uniform, minimum) headway.
PAPER_TABLE1: dict[str, tuple[float, float]] = {
    "braess-paper": (4.03, 11.16),
    "braess8-paper": (2.80, 0.20),
}


@dataclass(frozen=True)
class Budget:
    """How much work a reproduction does.

    Attributes:
        name: ``smoke``, ``quick`` or ``paper``.
        seeds: training seeds per learned-policy entry.
        train_timesteps: PPO environment steps (decisions) per training run, per scenario;
            ``"*"`` is the default.
        hp: training preset (``fast`` or ``paper``).
        mu_values: rationality values of the mu sweep [1/s].
        alpha_values: AV shares of the alpha sweep [0-1].
        cma_budget: schedule evaluations of each CMA-ES run.
        constant_budget: evaluations of each best-constant search.
        gif_frames: frames of the animated density GIF.
    """

    name: str
    seeds: int
    train_timesteps: dict[str, int]
    hp: str
    mu_values: tuple[float, ...]
    alpha_values: tuple[float, ...]
    cma_budget: int
    constant_budget: int
    gif_frames: int
    eval_freq: int = 0
    n_envs: int | None = None
    lr_schedule: str | None = None
    """PPO learning-rate schedule, ``constant`` or ``linear``; None keeps the preset's."""
    notes: str = ""

    def timesteps(self, scenario: str) -> int:
        return self.train_timesteps.get(scenario, self.train_timesteps["*"])


MU_VALUES = (1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0)
ALPHA_VALUES = (0.1, 0.3, 0.5, 0.8, 1.0)

BUDGETS: dict[str, Budget] = {
    "smoke": Budget(
        name="smoke", seeds=1, train_timesteps={"*": 256}, hp="fast",
        mu_values=(1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0), alpha_values=ALPHA_VALUES,
        cma_budget=64, constant_budget=16, gif_frames=8, n_envs=8,
        notes="pipeline check only: policies are barely trained",
    ),
    "quick": Budget(
        name="quick", seeds=5, train_timesteps={"*": 30_000}, hp="fast",
        mu_values=(1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0), alpha_values=ALPHA_VALUES,
        cma_budget=1500, constant_budget=150, gif_frames=30, n_envs=16, lr_schedule="constant",
        # 16 environments and a constant learning rate: at 30k decisions these trained better
        # policies on all three Table 1 networks than the fast preset's 32 environments with a
        # linearly decaying rate (tuned for 300k decisions); figures in docs/benchmarks.md.
        notes="minutes-scale: 30k decisions per training run instead of the paper's 400k",
    ),
    "paper": Budget(
        name="paper", seeds=5,
        train_timesteps={"*": 4_000_000, "braess8-paper": 10_000_000},
        hp="paper", mu_values=MU_VALUES, alpha_values=ALPHA_VALUES, cma_budget=6000,
        constant_budget=300, gif_frames=60, eval_freq=50_000,
        notes=("the paper's step counts: 4M environment steps (Braess) and 10M (8-link) per "
               "training run with its PPO settings; about 2 h per Braess run at the 610 steps/s "
               "measured for --hp paper, so meant for --jobs on a large machine or --backend ray"),
    ),
}


def plan(budget: Budget) -> list[RunSpec]:
    """Every run of a reproduction, in a deterministic order."""
    specs: list[RunSpec] = []

    def entries(scenario: str, mu: float | None = None, alpha: float | None = None) -> None:
        ts = budget.timesteps(scenario)
        specs.append(RunSpec("baselines", scenario, 0, mu, alpha))
        specs.append(RunSpec("best_constant", scenario, 0, mu, alpha,
                             (("budget", budget.constant_budget),)))
        specs.append(RunSpec("cmaes", scenario, 0, mu, alpha, (("budget", budget.cma_budget),)))
        train_settings = {"hp": budget.hp, "timesteps": ts}
        if budget.eval_freq:
            train_settings["eval_freq"] = budget.eval_freq
        if budget.n_envs:
            train_settings["n_envs"] = budget.n_envs
        if budget.lr_schedule:
            train_settings["lr_schedule"] = budget.lr_schedule
        for seed in range(budget.seeds):
            specs.append(RunSpec("train", scenario, seed, mu, alpha,
                                 tuple(sorted(train_settings.items()))))

    for sc in TABLE_SCENARIOS:
        entries(sc)
    for mu in budget.mu_values:
        entries(SWEEP_SCENARIO, mu=mu)
    for alpha in budget.alpha_values:
        entries(SWEEP_SCENARIO, alpha=alpha)
    return specs


# ----------------------------------------------------------------------------- execution


def scenario_of(spec: RunSpec) -> Scenario:
    """The scenario a run simulates (with its mu / alpha override)."""
    sc = load_scenario(spec.scenario)
    if spec.mu is not None:
        sc = sc.with_mu(spec.mu)
    if spec.av_share is not None:
        sc = sc.with_av_share(spec.av_share)
    return sc


def variant_path(out_dir: Path, spec: RunSpec) -> Path:
    """Where the run's scenario file is written (a built-in name is used as is)."""
    if spec.mu is None and spec.av_share is None:
        return Path(spec.scenario)
    tag = f"mu{spec.mu:g}" if spec.mu is not None else f"alpha{spec.av_share:g}"
    return out_dir / "scenarios" / f"{Path(spec.scenario).stem}-{tag}.toml"


def _trace(result: Rollout) -> dict[str, Any]:
    """What the report draws from a rollout: headways per step, link density ratios."""
    return {
        "headway_m": result.headway_m[:, 0].round(4).tolist(),
        "density_ratio": link_density_ratio(result).round(5).tolist(),
    }


def execute(spec: RunSpec, out_dir_text: str) -> dict[str, Any]:
    """Run one spec (in a worker process); return its JSON-ready result."""
    out_dir = Path(out_dir_text)
    sc = scenario_of(spec)
    params = make_params(sc)
    net = params.network
    if spec.kind == "baselines":
        out: dict[str, Any] = {}
        for name, head in (("uniform", net.link_human_headway_m),
                           ("minimum", net.link_av_headway_min_m)):
            r = rollout(params, head)
            out[name] = {**r.summary().as_dict(), **_trace(r)}
        return out
    if spec.kind in ("best_constant", "cmaes"):
        from headway.control import ConstantOptimizer, ScheduleOptimizer

        budget = int(spec.setting("budget"))
        if spec.kind == "best_constant":
            res = ConstantOptimizer(budget=budget, seed=spec.seed).optimize(params)
        else:
            res = ScheduleOptimizer(
                budget=budget, constant_budget=max(3, budget // 10), seed=spec.seed
            ).optimize(params)
        sched_path = out_dir / "schedules" / f"{spec.run_id}.csv"
        atomic_write_text(sched_path, schedule_to_csv(res.schedule_m, params))
        r = rollout(params, res.schedule_m)
        return {
            "ttt_veh_h": res.ttt_veh_h, "density_sum": res.density_sum,
            "evaluations": res.evaluations + (res.initial.evaluations if res.initial else 0),
            "optimizer_seconds": res.seconds, "schedule_csv": str(sched_path),
            "resimulated_ttt_veh_h": r.summary().ttt_veh_h, **_trace(r),
        }
    if spec.kind == "train":
        return _execute_train(spec, sc, out_dir)
    raise ValueError(f"unknown run kind {spec.kind!r}")


def _execute_train(spec: RunSpec, sc: Scenario, out_dir: Path) -> dict[str, Any]:
    import shutil

    from headway.train import TrainConfig, load_policy, train

    scenario_ref = variant_path(out_dir, spec)
    if scenario_ref != Path(spec.scenario):
        atomic_write_text(scenario_ref, scenario_to_toml(sc, f"variant written for {spec.run_id}"))
    run_dir = out_dir / "models" / spec.run_id
    if run_dir.exists():
        shutil.rmtree(run_dir)  # an unfinished earlier attempt: its result file was not written
    budget_ts = int(spec.setting("timesteps"))
    cfg = TrainConfig.create(
        str(scenario_ref), "ppo", str(spec.setting("hp")), timesteps=budget_ts,
        seed=spec.seed, eval_freq=int(spec.setting("eval_freq", 0) or 0),
        checkpoint_freq=max(budget_ts, 1),
        **({"n_envs": int(spec.setting("n_envs"))} if spec.setting("n_envs") else {}),
        lr_schedule=spec.setting("lr_schedule"),
    )
    result = train(cfg, run_dir, progress=False)
    params = make_params(sc)
    policy = load_policy(run_dir, "best")
    r = rollout(params, policy.controller(params))
    return {
        "ttt_veh_h": r.summary().ttt_veh_h, "density_sum": r.summary().density_sum,
        "train_steps_per_s": result.steps_per_s, "train_wall_s": result.wall_s,
        "timesteps": result.timesteps_done, "model_dir": str(run_dir), **_trace(r),
    }


@dataclass
class Reproduction:
    """Everything ``headway reproduce`` needs: the budget, the output folder, the runs."""

    budget: Budget
    out_dir: Path
    specs: list[RunSpec] = field(default_factory=list)

    @classmethod
    def create(cls, budget: str, out_dir: Path) -> Reproduction:
        if budget not in BUDGETS:
            raise ValueError(f"budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
        b = BUDGETS[budget]
        return cls(b, out_dir, plan(b))


def default_jobs() -> int:
    """Worker processes: one per core."""
    return max(1, os.cpu_count() or 1)


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation; NaN for an empty list."""
    if not values:
        return float("nan"), float("nan")
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std())
