"""``headway train``: train a headway policy with Stable-Baselines3 (:mod:`headway.rl.run`).

torch and SB3 are imported only once training starts, so ``headway --help`` stays fast.

Exit status: 0 when the run completes, 130 after Ctrl-C (a checkpoint is saved; continue with
``--resume DIR``), 2 on bad input (one ``error: ...`` line on stderr, no traceback).
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from headway.cli.errors import fail, load_or_fail
from headway.control.evaluation import improvement_pct
from headway.core.files import check_out_folder
from headway.envs.config import AGENT_REWARDS, env_config
from headway.envs.spaces import controlled_indices
from headway.rl.config import POLICY_KINDS, TrainConfig, load_run_config
from headway.rl.presets import ALGOS, PRESETS
from headway.viz import text

__all__ = ["train"]


def _pair(name: str, text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise fail(f"{name} must be LOW,HIGH (two numbers), got {text!r}") from None
    return (lo, hi)


def _default_out(scenario: str, algo: str, hp: str, seed: int, policy: str) -> Path:
    stem = Path(scenario).stem if scenario.endswith(".toml") else scenario
    kind = "" if policy == "central" else f"-{policy}"
    return Path("runs") / f"{stem}{kind}-{algo}-{hp}-s{seed}"


#: Help of each option of ``headway train`` (defaults in brackets: the options default to None,
#: meaning "the preset's" or "the run's" value).
_HELP = {
    "--algo": "ppo | sac | td3 | a2c | twin (the policy trained by the exact gradient of TTT "
              "through the differentiable twin, docs/control-twin.md)  \\[default: ppo]",
    "--timesteps": "Total environment steps (decisions) \\[default: the preset's: fast 300000 "
                   "for PPO, paper 4000000; twin: 100 gradient steps x decisions x agents].",
    "--n-envs": "Batched environments (episodes) \\[default: preset's, fast 32; shared: "
                "max(4, ceil(32 / agents))].",
    "--policy": "central (one MLP over the network) | shared (one network for every link's "
                "agent; runs on other networks) \\[default: central].",
    "--seed": "Random seed \\[default: 0].",
    "--hp": "Hyper-parameters: fast (tuned for wall-clock) or paper (the paper's PPO settings) "
            " \\[default: fast]",
    "--out": "Run directory \\[default: runs/SCENARIO-ALGO-HP-sSEED].",
    "--resume": "Continue the run in this directory from its last checkpoint (a larger "
                "--timesteps trains longer).",
    "--eval-freq": "Evaluate on the selection episodes (the nominal day, or with --days the "
                   "validation days) every N steps \\[default: 10000; shared PPO: one rollout; "
                   "0 = only at the end].",
    "--checkpoint-freq": "Checkpoint every N steps \\[default: 50000].",
    "--reward": "ttt | density_sum; with --policy shared also global (the TTT reward shared "
                "by all agents) | local (vehicle-hours on the link and its neighbours)  "
                "\\[default: ttt = global]",
    "--controlled-links": "Comma-separated link ids the agent controls \\[default: every "
                          "controllable link].",
    "--demand-scale-range": "LOW,HIGH: randomise the demand scale per episode (seeded) "
                            "\\[default: off].",
    "--vehicles-scale-range": "LOW,HIGH: randomise the initial vehicles per episode (seeded) "
                              "\\[default: off].",
    "--days": "Train on days that differ (demand per origin 0.8-1.2, peak shifted by up to "
              "15 min; seeded), choose best_model.zip on 3 validation days and report 10 "
              "held-out test days (docs/control.md) \\[default: the nominal day].",
}


def _opt(flag: str) -> Any:
    return typer.Option(flag, help=_HELP[flag])


def train(
    scenario: Annotated[str | None, typer.Argument(
        help="Built-in scenario name or TOML file (omit with --resume).")] = None,
    algo: Annotated[str | None, _opt("--algo")] = None,
    policy: Annotated[str | None, _opt("--policy")] = None,
    timesteps: Annotated[int | None, _opt("--timesteps")] = None,
    n_envs: Annotated[int | None, _opt("--n-envs")] = None,
    seed: Annotated[int | None, _opt("--seed")] = None,
    hp: Annotated[str | None, _opt("--hp")] = None,
    out: Annotated[Path | None, _opt("--out")] = None,
    resume: Annotated[Path | None, _opt("--resume")] = None,
    eval_freq: Annotated[int | None, _opt("--eval-freq")] = None,
    checkpoint_freq: Annotated[int | None, _opt("--checkpoint-freq")] = None,
    reward: Annotated[str | None, _opt("--reward")] = None,
    controlled_links: Annotated[str | None, _opt("--controlled-links")] = None,
    demand_scale_range: Annotated[str | None, _opt("--demand-scale-range")] = None,
    vehicles_scale_range: Annotated[str | None, _opt("--vehicles-scale-range")] = None,
    days: Annotated[bool, typer.Option("--days", help=_HELP["--days"])] = False,
    tensorboard: Annotated[bool, typer.Option(
        "--tensorboard/--no-tensorboard", help="Write TensorBoard logs.")] = False,
    progress: Annotated[bool, typer.Option(
        "--progress/--no-progress", help="Show a progress bar.")] = True,
    force: Annotated[bool, typer.Option(
        "--force", help="Start afresh in an --out folder that already holds files (they are "
                        "deleted first).")] = False,
) -> None:
    """Train a policy that sets the AV headway (PPO by default), evaluating it periodically
    on the nominal scenario. Writes DIR/model.zip, config.json, eval.csv and evaluation.json.
    --policy shared trains one network applied to every controlled link (agents as rows of the
    batch); its model.zip runs on other networks (headway evaluate OTHER -c DIR/model.zip)."""
    from headway.rl.run import train as run_training

    console = text.console()
    if policy is not None and policy not in POLICY_KINDS:
        raise fail(f"unknown --policy {policy!r} (choose central or shared)")
    agent_reward = None
    if reward in AGENT_REWARDS:
        if resume is None and (policy or "central") != "shared":
            raise fail(f"--reward {reward} is a per-agent reward: use it with --policy shared")
        agent_reward, reward = reward, None
    env_given: dict[str, Any] = {
        "agent_reward": agent_reward,
        "reward": reward,
        "controlled_links": (
            None if controlled_links is None
            else tuple(x.strip() for x in controlled_links.split(",") if x.strip())
        ),
        "demand_scale_range": _pair("--demand-scale-range", demand_scale_range),
        "vehicles_scale_range": _pair("--vehicles-scale-range", vehicles_scale_range),
        "days": {} if days else None,
    }
    try:
        if resume is not None:
            if out is not None and Path(out) != Path(resume):
                raise fail("give either --out or --resume, not both")
            if force:
                raise fail("--force starts a new run; it does not go with --resume")
            fixed = {"scenario": scenario, "--algo": algo, "--hp": hp, "--seed": seed,
                     "--n-envs": n_envs, "--reward": reward, "--policy": policy}
            cfg = _resumed_config(resume, fixed, env_given, timesteps, eval_freq,
                                  checkpoint_freq, tensorboard)
            run_dir = Path(resume)
        else:
            if scenario is None:
                raise fail("give a SCENARIO (built-in name or TOML file), or --resume DIR")
            cfg = _new_config(scenario, algo or "ppo", hp or "fast", timesteps, n_envs, seed,
                              eval_freq, checkpoint_freq, tensorboard, env_given,
                              policy or "central")
            run_dir = Path(out) if out is not None else _default_out(scenario, cfg.algo, cfg.hp,
                                                                      cfg.seed, cfg.policy)
            from headway.rl.run import check_run_dir

            try:
                if force:
                    check_out_folder(run_dir, force)  # a folder (or nothing), not a file
                    if run_dir.is_dir():
                        shutil.rmtree(run_dir)
                check_run_dir(run_dir, resume=False)
            except FileExistsError as exc:
                raise fail(str(exc)) from None
        console.print(
            f"[bold]headway train[/] {cfg.scenario}: {cfg.policy} {cfg.algo}/{cfg.hp}, "
            f"{cfg.timesteps:,} steps, {cfg.training.n_envs} envs, seed {cfg.seed} -> {run_dir}"
        )
        try:
            result = run_training(cfg, run_dir, resume=resume is not None, progress=progress)
        except (FileExistsError, FileNotFoundError) as exc:
            raise fail(str(exc)) from None
    except KeyboardInterrupt:
        # A second Ctrl-C while saving: leave without a traceback.
        typer.echo("error: interrupted twice; the last checkpoint is kept", err=True)
        raise typer.Exit(130) from None
    _report(console, result)
    if result.interrupted:
        # soft_wrap: the command stays on one line, to be copied whole, however long its path
        console.print(
            f"[yellow]interrupted[/] at {result.timesteps_done:,} steps; checkpoint saved. "
            f"Continue with: headway train --resume {run_dir}", soft_wrap=True
        )
        raise typer.Exit(130)


def _resumed_config(
    resume: Path, fixed: dict[str, Any], env_given: dict[str, Any], timesteps: int | None,
    eval_freq: int | None, checkpoint_freq: int | None, tensorboard: bool,
) -> TrainConfig:
    """The run's saved config, with the options that may change on resume applied; an option
    that would change the run itself is refused."""
    try:
        cfg = load_run_config(resume)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        raise fail(f"cannot resume from {resume}: {exc}") from None
    saved = {"scenario": cfg.scenario, "--algo": cfg.algo, "--hp": cfg.hp, "--seed": cfg.seed,
             "--n-envs": cfg.training.n_envs, "--reward": cfg.env.reward,
             "--policy": cfg.policy}
    for name, given in fixed.items():
        if given is not None and given != saved[name]:
            raise fail(f"{name} {given!r} differs from the run's {saved[name]!r} "
                       f"(see {Path(resume) / 'config.json'})")
    if any(v is not None for k, v in env_given.items() if k not in ("reward", "agent_reward")) \
            or env_given.get("agent_reward") not in (None, cfg.env.agent_reward):
        raise fail("environment options cannot change on --resume")
    if timesteps is not None:
        if timesteps < cfg.timesteps:
            raise fail(f"--timesteps {timesteps} is below the run's {cfg.timesteps}")
        cfg = replace(cfg, timesteps=timesteps)
    if eval_freq is not None:
        cfg = replace(cfg, eval_freq=eval_freq)
    if checkpoint_freq is not None:
        cfg = replace(cfg, checkpoint_freq=checkpoint_freq)
    if tensorboard:
        cfg = replace(cfg, tensorboard=True)
    return cfg


def _new_config(
    scenario: str, algo: str, hp: str, timesteps: int | None, n_envs: int | None,
    seed: int | None, eval_freq: int | None, checkpoint_freq: int | None, tensorboard: bool,
    env_given: dict[str, Any], policy: str,
) -> TrainConfig:
    """The config of a new run, every option checked (against the scenario too)."""
    _, params = load_or_fail(scenario)
    if not params.network.link_controllable.any():
        raise fail(f"{scenario}: the scenario has no controllable link")
    if algo not in ALGOS:
        raise fail(f"unknown --algo {algo!r} (choose from {', '.join(ALGOS)})")
    if hp not in PRESETS:
        raise fail(f"unknown --hp {hp!r} (choose paper or fast)")
    for name, val in (("--timesteps", timesteps), ("--n-envs", n_envs)):
        if val is not None and val < 1:
            raise fail(f"{name} must be a positive integer, got {val}")
    for name, val in (("--seed", seed), ("--eval-freq", eval_freq),
                      ("--checkpoint-freq", checkpoint_freq)):
        if val is not None and val < 0:
            raise fail(f"{name} must be >= 0, got {val}")
    try:
        env_cfg = env_config(options={k: v for k, v in env_given.items() if v is not None})
        kwargs: dict[str, Any] = {k: v for k, v in (("eval_freq", eval_freq),
                                                    ("checkpoint_freq", checkpoint_freq))
                                  if v is not None}
        # Check the env options against the scenario now (link ids etc.).
        controlled_indices(params.network, env_cfg)
        if algo == "twin" and (env_cfg.reward != "ttt" or env_cfg.agent_reward != "global"):
            raise fail("--algo twin minimises the total travel time itself (its gradient "
                       "through the twin); it takes no --reward")
        if algo == "twin" and (env_cfg.demand_scale_range or env_cfg.vehicles_scale_range):
            raise fail("--algo twin trains on the nominal day; --demand-scale-range and "
                       "--vehicles-scale-range randomise training episodes it does not play")
        if env_cfg.days is not None:  # every day of the variation fits the episode
            env_cfg.days.demand_bound(params)
        cfg = TrainConfig.create(
            scenario, algo, hp, timesteps=timesteps, n_envs=n_envs, seed=seed or 0,
            tensorboard=tensorboard, env=env_cfg, policy=policy, **kwargs,
        )
    except ValueError as exc:
        raise fail(str(exc)) from None
    return cfg


def _report(console: Console, result: object) -> None:
    from headway.rl.run import TrainResult

    assert isinstance(result, TrainResult)
    u = result.baselines["uniform"]["ttt_veh_h"]
    m = result.baselines["minimum"]["ttt_veh_h"]
    table = Table(title=f"{result.run_dir} ({result.timesteps_done:,} steps, "
                        f"{result.wall_s:.0f} s, {result.steps_per_s:,.0f} steps/s)")
    table.add_column("policy")
    table.add_column("TTT [veh·h]", justify="right")
    table.add_column("vs uniform", justify="right")
    table.add_column("vs minimum", justify="right")
    for name, ttt in (("learned (last)", result.final.ttt_veh_h),
                      ("learned (best eval)", result.best_ttt_veh_h),
                      ("uniform headway", u), ("minimum headway", m)):
        if name == "learned (best eval)" and result.test:
            continue  # the mean of validation days, not comparable with the nominal day
        table.add_row(name, f"{ttt:.2f}", f"{result.vs_baseline_pct(ttt, 'uniform'):+.2f}%",
                      f"{result.vs_baseline_pct(ttt, 'minimum'):+.2f}%")
    test = result.test
    for name in ("final", "best", "uniform", "minimum") if test else ():
        ttt = test[name]["ttt_veh_h_mean"]
        table.add_row(f"{name}, {len(test['seeds'])} test days (mean ± std)",
                      f"{ttt:.2f} ± {test[name]['ttt_veh_h_std']:.2f}",
                      f"{improvement_pct(ttt, test['uniform']['ttt_veh_h_mean']):+.2f}%",
                      f"{improvement_pct(ttt, test['minimum']['ttt_veh_h_mean']):+.2f}%")
    console.print(table)
