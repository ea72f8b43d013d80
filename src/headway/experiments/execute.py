"""Reproduce the paper's results section: Table 1, the sweeps over mu and alpha, heat maps.

``headway reproduce`` builds a list of independent runs (:mod:`headway.experiments.plan`),
executes the unfinished ones in parallel processes or on Ray (:mod:`headway.experiments.runner`)
with :func:`execute`, then writes the report from the per-run JSON files
(:mod:`headway.experiments.report`). Kinds of run:

- ``baselines``: uniform (AV = human headway) and minimum headway, in one batched rollout
  (:func:`headway.control.evaluation.baselines`);
- ``best_constant``: the best constant headway per link
  (:class:`headway.control.optimize.ConstantOptimizer`);
- ``cmaes``: the best open-loop schedule (:class:`headway.control.optimize.ScheduleOptimizer`);
- ``best_global``: the best single headway for all controllable links
  (:class:`headway.control.best_global.GlobalHeadwayOptimizer`, settings ``grid_points`` and
  ``refinements``, default its own);
- ``feedback``: the per-link feedback rule (:class:`headway.control.controllers.FeedbackController`,
  settings ``gain`` and ``threshold``, default the tuned ones);
- ``train``: a PPO policy (:func:`headway.rl.run.train`), evaluated deterministically on the
  nominal scenario; one run per seed; settings that name a
  :class:`headway.rl.presets.PPOHyperParams` field replace the preset's value;
- ``train_shared``: the same with one policy shared by every link's agent (``--policy shared``);
- ``train_twin``: a shared policy trained by the twin policy gradient (``--algo twin``,
  :mod:`headway.rl.twin_learning`), settings that name a
  :class:`headway.rl.presets.TwinHyperParams` field replacing the preset's (``iterations`` sets
  the run's length).

Scenario variants (mu, alpha) are written as TOML files under ``DIR/scenarios`` so that every
run, and every reader of the results, can load exactly what was simulated.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from headway.control.controllers import (
    FEEDBACK_GAIN,
    FEEDBACK_THRESHOLD,
    Controller,
    FeedbackController,
    ScheduleController,
)
from headway.control.evaluation import BASELINES, baselines, evaluate_on_days, simulate
from headway.core.arrays.days import TEST_SEED_START, DayVariation
from headway.core.arrays.params import Params, make_params
from headway.core.files import atomic_write_text
from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.write import scenario_to_toml
from headway.core.simulation.dynamics import Rollout, rollout
from headway.core.simulation.schedule import schedule_to_csv
from headway.core.simulation.series import link_density_ratio, run_series
from headway.experiments.runner import RunSpec
from headway.viz.viewer import write_run_folder

__all__ = ["execute", "scenario_of", "variant_path", "viewer_run_path"]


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


def viewer_run_path(out_dir: Path, spec: RunSpec, member: str = "") -> Path:
    """The run folder (``headway simulate --out`` format) that a run of a Table 1 network
    writes for the report's viewer pages: ``DIR/viewer/runs/<run_id>[/<member>]``."""
    path = out_dir / "viewer" / "runs" / spec.run_id
    return path / member if member else path


def _shows_in_viewer(spec: RunSpec) -> bool:
    """The runs the viewer pages show: the baselines and the first seed's policy of each
    network, not the sweep variants."""
    return spec.mu is None and spec.av_share is None and (
        spec.kind == "baselines" or (spec.kind == "train" and spec.seed == 0))


def _write_viewer_run(out_dir: Path, spec: RunSpec, sc: Scenario, result: Rollout,
                      index: int = 0, member: str = "") -> str:
    """Write batch member ``index`` of ``result`` as a run folder; return its path."""
    path = viewer_run_path(out_dir, spec, member)
    links, network = run_series(result, index)
    write_run_folder(path, sc, {"scenario": sc.name, "headway": member or spec.kind,
                                **result.summary(index).as_dict()}, links, network,
                     header_comment=f"written for {spec.run_id}")
    return str(path)


def _trace(result: Rollout, index: int = 0) -> dict[str, Any]:
    """What the report draws from batch member ``index`` of a rollout: headways per step, link
    density ratios."""
    return {
        "headway_m": result.headway_m[:, index].round(4).tolist(),
        "density_ratio": link_density_ratio(result, index).round(5).tolist(),
    }


def execute(spec: RunSpec, out_dir_text: str) -> dict[str, Any]:
    """Run one spec (in a worker process); return its JSON-ready result."""
    out_dir = Path(out_dir_text)
    sc = scenario_of(spec)
    params = make_params(sc)
    if spec.kind == "baselines":
        base = baselines(params, record_cells=True)
        out = {name: {**base.summary(name).as_dict(), **_trace(base.result, i)}
               for i, name in enumerate(BASELINES)}
        if _shows_in_viewer(spec):
            for i, name in enumerate(BASELINES):
                out[name]["run_folder"] = _write_viewer_run(out_dir, spec, sc, base.result, i,
                                                            name)
        return out
    if spec.kind in ("best_constant", "cmaes", "gradient"):
        from headway.control.gradient import GradientOptimizer
        from headway.control.optimize import ConstantOptimizer, ScheduleOptimizer
        from headway.control.reports import run_counts

        if spec.kind == "gradient":
            res = GradientOptimizer(
                iterations=int(spec.setting("iterations")), starts=("minimum", "constant"),
                constant_budget=max(3, int(spec.setting("constant_budget"))), seed=spec.seed,
            ).optimize(params)
        elif spec.kind == "best_constant":
            res = ConstantOptimizer(budget=int(spec.setting("budget")),
                                    seed=spec.seed).optimize(params)
        else:
            budget = int(spec.setting("budget"))
            res = ScheduleOptimizer(
                budget=budget, constant_budget=max(3, budget // 10), seed=spec.seed
            ).optimize(params)
        sched_path = out_dir / "schedules" / f"{spec.run_id}.csv"
        atomic_write_text(sched_path, schedule_to_csv(res.schedule_m, params))
        r = rollout(params, res.schedule_m)
        return {
            **_on_test_days(spec, params, ScheduleController(res.schedule_m, spec.kind)),
            "ttt_veh_h": res.ttt_veh_h, "density_sum": res.density_sum,
            **run_counts(res), "schedule_csv": str(sched_path),
            "resimulated_ttt_veh_h": r.summary().ttt_veh_h, **_trace(r),
        }
    if spec.kind == "best_global":
        from headway.control.best_global import GlobalHeadwayOptimizer
        from headway.control.reports import run_counts

        d = GlobalHeadwayOptimizer()
        g = GlobalHeadwayOptimizer(int(spec.setting("grid_points", d.grid_points)),
                                   int(spec.setting("refinements", d.refinements))
                                   ).optimize(params)
        r = rollout(params, g.schedule_m)
        return {"ttt_veh_h": g.ttt_veh_h, "density_sum": g.density_sum,
                "common_headway_m": g.common_headway_m, **run_counts(g),
                "resimulated_ttt_veh_h": r.summary().ttt_veh_h,
                **_trace(r)}
    if spec.kind == "feedback":
        ctrl = FeedbackController(float(spec.setting("gain", FEEDBACK_GAIN)),
                                  float(spec.setting("threshold", FEEDBACK_THRESHOLD)))
        r = simulate(ctrl, params)
        return {"ttt_veh_h": r.summary().ttt_veh_h, "density_sum": r.summary().density_sum,
                "gain": ctrl.gain, "threshold": ctrl.threshold, **_trace(r)}
    if spec.kind in ("train", "train_shared", "train_twin"):
        return _execute_train(spec, sc, out_dir)
    raise ValueError(f"unknown run kind {spec.kind!r}")


def _execute_train(spec: RunSpec, sc: Scenario, out_dir: Path) -> dict[str, Any]:
    from dataclasses import fields, replace

    from headway.rl.config import TrainConfig
    from headway.rl.policy import load_policy
    from headway.rl.presets import PPOHyperParams
    from headway.rl.run import train

    scenario_ref = variant_path(out_dir, spec)
    if scenario_ref != Path(spec.scenario):
        atomic_write_text(scenario_ref, scenario_to_toml(sc, f"variant written for {spec.run_id}"))
    run_dir = out_dir / "models" / spec.run_id
    if run_dir.exists():
        shutil.rmtree(run_dir)  # an unfinished earlier attempt: its result file was not written
    if spec.kind == "train_twin":
        cfg = _twin_config(spec, scenario_ref)
    else:
        budget_ts = int(spec.setting("timesteps"))
        shared = spec.kind == "train_shared"
        # A budget's eval_freq, else none (0) for a central run; a shared run without one keeps
        # the shared default of `headway train` (an evaluation per rollout), whose best policy
        # is used.
        ev = spec.setting("eval_freq")
        eval_kw = {} if ev is None and shared else {"eval_freq": int(ev or 0)}
        cfg = TrainConfig.create(
            str(scenario_ref), "ppo", str(spec.setting("hp")), timesteps=budget_ts,
            seed=spec.seed, **eval_kw, checkpoint_freq=max(budget_ts, 1),
            **({"n_envs": int(spec.setting("n_envs"))}
               if spec.setting("n_envs") and spec.kind == "train" else {}),
            lr_schedule=spec.setting("lr_schedule"),
            policy="shared" if shared else "central",
        )
        ppo = {f.name: spec.setting(f.name) for f in fields(PPOHyperParams)
               if spec.setting(f.name) is not None}
        if ppo:  # the budget's PPO arguments (Budget.ppo) replace the preset's
            cfg = replace(cfg, training=replace(cfg.training,
                                                params=replace(cfg.training.params, **ppo)))
    result = train(cfg, run_dir, progress=False)
    params = make_params(sc)
    policy = load_policy(run_dir, "best")
    r = rollout(params, policy.controller(params))
    folder = {"run_folder": _write_viewer_run(out_dir, spec, sc, r, member="learned")} if (
        _shows_in_viewer(spec)) else {}
    return {
        **_on_test_days(spec, params, policy.controller(params)),
        "ttt_veh_h": r.summary().ttt_veh_h, "density_sum": r.summary().density_sum,
        "train_steps_per_s": result.steps_per_s, "train_wall_s": result.wall_s,
        "timesteps": result.timesteps_done, "timesteps_target": cfg.timesteps,
        "model_dir": str(run_dir), "policy": cfg.policy, **_selection(run_dir), **folder,
        **_trace(r),
    }


def _twin_config(spec: RunSpec, scenario_ref: Path) -> Any:
    """The :class:`headway.rl.config.TrainConfig` of a ``train_twin`` run: ``headway train
    SCENARIO --policy shared --algo twin`` with the spec's TwinHyperParams settings."""
    from dataclasses import fields, replace

    from headway.rl.config import TrainConfig, twin_steps_per_iteration
    from headway.rl.presets import TwinHyperParams

    cfg = TrainConfig.create(str(scenario_ref), "twin", "fast", policy="shared", seed=spec.seed)
    hp = {f.name: spec.setting(f.name) for f in fields(TwinHyperParams)
          if spec.setting(f.name) is not None}
    params = replace(cfg.training.params, **hp)
    assert isinstance(params, TwinHyperParams)
    steps = params.iterations * twin_steps_per_iteration(str(scenario_ref), cfg.env, "shared")
    return replace(cfg, timesteps=steps, checkpoint_freq=steps,
                   training=replace(cfg.training, params=params, timesteps=steps))


def _on_test_days(spec: RunSpec, params: Params, controller: Controller) -> dict[str, Any]:
    """``test_days``: the controller and the baselines on the run's held-out days (the
    ``days`` setting; :class:`DayVariation`'s defaults, seeds ``TEST_SEED_START + j``):
    TTT per day [veh·h], mean and standard deviation; ``{}`` without the setting."""
    n = int(spec.setting("days", 0) or 0)
    if n <= 0:
        return {}
    variation = DayVariation()
    seeds = list(range(TEST_SEED_START, TEST_SEED_START + n))
    rows, drawn = evaluate_on_days(params, [controller], variation, seeds)
    out: dict[str, Any] = {"seeds": seeds, "variation": variation.to_dict(),
                           "drawn": [d.as_dict() for d in drawn]}
    for name, row in zip((*BASELINES, "controller"), rows, strict=True):
        out[name] = {"ttt_veh_h": row.ttt_veh_h.tolist(), "ttt_veh_h_mean": row.ttt_mean_veh_h,
                     "ttt_veh_h_std": row.ttt_std_veh_h}
    return {"test_days": out}


def _selection(run_dir: Path) -> dict[str, Any]:
    """How the scored policy (``best_model.zip``) was chosen, from the run's ``eval.csv``:
    ``selection_evaluations`` (deterministic episodes on the nominal scenario, the episode it is then
    scored on) and ``selected_at_timesteps``, the steps trained when the best of them was
    taken (0: the untrained policy)."""
    import csv

    path = run_dir / "eval.csv"
    if not path.is_file():
        return {}
    with open(path, encoding="utf-8") as fh:
        rows = [(int(r["timesteps"]), float(r["ttt_veh_h"])) for r in csv.DictReader(fh)]
    if not rows:
        return {}
    best = min(range(len(rows)), key=lambda i: (rows[i][1], i))  # the first of equal ones
    return {"selection_evaluations": len(rows), "selected_at_timesteps": rows[best][0]}

