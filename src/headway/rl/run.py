"""Training a headway policy with Stable-Baselines3 (paper section "Training details"):
:func:`train`. ``algo="twin"`` trains the same kind of policy by the exact gradient of TTT
through the differentiable twin instead (:mod:`headway.rl.twin_learning`), in the same run
folder, checkpoints and resume.

A run folder holds ``config.json`` (the resolved configuration), the policies in the format of
:mod:`headway.rl.policy` (``model.zip`` and ``best_model.zip`` with their normalisation files),
``eval.csv`` (mean TTT of the deterministic policy on the selection episodes vs environment
steps: the validation days of ``TrainConfig.validation_seeds``, else the nominal day; the
best row's policy is ``best_model.zip``), ``evaluation.json`` (final figures on the nominal
day vs the uniform and minimum-headway baselines, how the best policy was chosen, and, with
``test_seeds``, the final and best policies and the baselines on the held-out test days) and
``checkpoints/`` (:mod:`headway.rl.checkpoints`). Every file is written atomically.

Resume is exact for on-policy algorithms (PPO, A2C): checkpoints are taken at rollout
boundaries, so an interrupted and resumed run reproduces the uninterrupted one (tests check the
weights are equal). Off-policy algorithms also save the replay buffer and resume the same way.

torch and SB3 are imported inside the functions that need them (``import headway`` stays
light); :func:`train` calls ``torch.set_num_threads`` (1 by default).
"""

from __future__ import annotations

import copy
import math
import signal
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from headway.control.evaluation import baselines, improvement_pct
from headway.core.arrays.days import Day
from headway.core.arrays.params import Params, make_params
from headway.core.files import atomic_write_json, atomic_write_text, csv_text
from headway.core.scenarios.parse import resolve_scenario
from headway.envs.agents import AGENT_FEATURES, N_AGENT_FEATURES
from headway.envs.spaces import observation_space
from headway.rl.checkpoints import read_latest, restore_learner, snapshot_learner, write_checkpoint
from headway.rl.config import TrainConfig
from headway.rl.episodes import EvalResult, evaluate_policy, mean_result
from headway.rl.policy import (
    LearnedPolicy,
    ObservationNormalizer,
    OpenLoopBase,
    algo_class,
    load_policy,
    save_policy,
)
from headway.viz import text

__all__ = ["EvalResult", "TrainResult", "check_run_dir", "evaluate_policy", "train"]

_EVAL_HEADER = ("timesteps", "wall_s", "ttt_veh_h", "density_sum", "episode_return",
                "vs_uniform_pct", "vs_minimum_pct")


@dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`train` (also in ``evaluation.json``)."""

    run_dir: Path
    timesteps_done: int
    interrupted: bool
    final: EvalResult
    best_ttt_veh_h: float
    baselines: dict[str, dict[str, float]]
    steps_per_s: float
    """Environment steps per second inside ``learn``, excluding evaluation and checkpoints (for
    a shared policy a step is one agent's decision)."""
    wall_s: float
    test: dict[str, Any] = field(default_factory=dict)
    """``evaluation.json``'s ``test`` (the held-out test days; empty without them)."""

    def vs_baseline_pct(self, ttt_veh_h: float, baseline: str) -> float:
        """Improvement of ``ttt_veh_h`` over baseline ``uniform`` or ``minimum`` [%]."""
        return improvement_pct(ttt_veh_h, self.baselines[baseline]["ttt_veh_h"])


class _Stop:
    """SIGINT flag: the first Ctrl-C asks the run to save and stop; a second one aborts."""

    def __init__(self) -> None:
        self.requested = False
        self._old: Any = None

    def __enter__(self) -> _Stop:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def _make_callback(run: _Run) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class RunCallback(BaseCallback):
        """Progress, periodic evaluation, snapshots, checkpoints and the stop flag."""

        def _on_training_start(self) -> None:
            run.on_rollout_boundary()

        def _on_rollout_start(self) -> None:
            run.on_rollout_boundary()

        def _on_step(self) -> bool:
            run.on_step()
            return not run.should_stop()

    return RunCallback()


class _ProgressBar:
    """The progress of a run (steps; rate and last evaluation as its status), through the one
    progress display, :class:`headway.viz.text.StepProgress`."""

    def __init__(self, run: _Run) -> None:
        self.run = run
        cfg = run.cfg
        self.bar = text.StepProgress(f"train {cfg.algo}/{cfg.hp}", "steps", show_after_s=0.0)
        self._t = -math.inf

    def update(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._t < 0.25:
            return
        self._t = now
        run = self.run
        steps = int(run.model.num_timesteps)
        rate = (steps - run.steps_at_start) / max(now - run.t0, 1e-9)
        status = f"{rate:,.0f} steps/s"
        if run.eval_rows:
            u, m = (run.base[b]["ttt_veh_h"] for b in ("uniform", "minimum"))
            status += (f"; TTT {run.eval_rows[-1][2]:.2f} veh·h (best {run.best_ttt:.2f}; "
                       f"uniform {u:.2f}, minimum {m:.2f})")
        self.bar.status = status
        # PPO trains whole rollouts: the count may pass the budget; show the steps done.
        self.bar(min(steps, run.cfg.timesteps), run.cfg.timesteps)

    def stop(self) -> None:
        self.update(force=True)
        self.bar.close()


class _Run:
    """State of one training session (see :func:`train`)."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, progress: bool,
                 stop_at: int | None, stop: _Stop) -> None:
        self.cfg = cfg
        self.dir = run_dir
        self.progress_on = progress
        self.stop_at = stop_at
        self.stop = stop
        self.scenario = resolve_scenario(cfg.scenario)
        self.params = make_params(self.scenario)
        self.base = baselines(self.params).as_dict()
        days = cfg.env.days
        #: The selection episodes (validation days, or the nominal day) and the test days.
        self.validation: list[tuple[Params, Day] | None] = (
            list(days.seeded(self.params, cfg.validation_seeds))
            if days is not None and cfg.validation_seeds else [None])
        self.test = days.seeded(self.params, cfg.test_seeds) if days is not None else []
        self.model: Any = None
        self.venv: Any = None  # HeadwayVecEnv
        self.monitor: Any = None  # VecMonitor
        self.vecnorm: Any = None  # VecNormalize or None
        self.eval_rows: list[tuple[Any, ...]] = []
        self.best_ttt = math.inf
        self.last_eval = -1
        self.last_ckpt = 0
        self.snapshot: dict[str, Any] | None = None
        self.elapsed_before = 0.0  # wall time of earlier sessions [s]
        self.t0 = time.perf_counter()
        self.eval_s = 0.0
        self.ckpt_s = 0.0
        self.steps_at_start = 0
        self.bar: _ProgressBar | None = None
        #: The twin policy gradient's warm start, once done (:mod:`headway.rl.twin_learning`;
        #: in ``evaluation.json`` and the checkpoints, so a resumed run does not repeat it).
        self.twin_warm_start: dict[str, Any] = {}
        #: The twin policy gradient's open-loop base and its Adam state
        #: (:class:`headway.rl.twin_learning.BaseLearner`), None without one.
        self.twin_base: Any | None = None

    # ---------------------------------------------------------------- build

    def build_env(self) -> Any:
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from headway.envs.vec_env import HeadwayVecEnv

        tp = self.cfg.training
        if self.cfg.policy == "shared":
            from headway.envs.vec_env import AgentVecEnv

            self.venv = AgentVecEnv(self.scenario, tp.n_envs, config=self.cfg.env)
        else:
            self.venv = HeadwayVecEnv(self.scenario, tp.n_envs, config=self.cfg.env)
        _check_held_out(self.cfg, int(self.venv.num_envs))
        self.monitor = VecMonitor(self.venv)
        env: Any = self.monitor
        if tp.normalize_obs or tp.normalize_reward:
            gamma = getattr(tp.params, "gamma", 0.99)
            self.vecnorm = VecNormalize(env, norm_obs=tp.normalize_obs,
                                        norm_reward=tp.normalize_reward, gamma=gamma)
            env = self.vecnorm
        return env

    def new_model(self, env: Any) -> Any:
        kwargs = self.cfg.training.params.sb3_kwargs()
        if self.cfg.algo == "td3":
            sigma = self.cfg.training.params.action_noise_sigma  # type: ignore[union-attr]
            if sigma > 0:
                from stable_baselines3.common.noise import NormalActionNoise

                n = env.action_space.shape[0]
                kwargs["action_noise"] = NormalActionNoise(np.zeros(n), sigma * np.ones(n))
        with warnings.catch_warnings():
            # SB3's advice when the rollout is not a multiple of the minibatch: the last
            # minibatch of each epoch is smaller. The presets' settings are chosen (and
            # measured, docs/control-training.md) as they are; not a fault to show users.
            warnings.filterwarnings("ignore", message="You have specified a mini-batch size",
                                    category=UserWarning)
            model = algo_class(self.cfg.algo)("MlpPolicy", env, seed=self.cfg.seed, verbose=0,
                                              device="cpu",
                                              tensorboard_log=self.tensorboard_dir(), **kwargs)
        start = getattr(self.cfg.training.params, "initial_action", None)
        if start is not None:
            import torch

            # The Gaussian's mean is action_net(features); its weights start near 0 (SB3's
            # orthogonal init, gain 0.01), so the bias sets the initial action of every input.
            with torch.no_grad():
                model.policy.action_net.bias.fill_(float(start))
        return model

    def resume_model(self, env: Any) -> Any:
        """The model of the latest checkpoint, with the learner restored to its snapshot."""
        folder, snap = read_latest(self.dir)
        # The learning rate comes from the config (the same value the checkpoint pickled), so
        # that checkpoints whose schedule was pickled from a since-moved module still resume.
        lr = self.cfg.training.params.sb3_kwargs()["learning_rate"]
        self.model = algo_class(self.cfg.algo).load(
            folder / "model.zip", env=env, device="cpu", force_reset=False,
            tensorboard_log=self.tensorboard_dir(),
            custom_objects={"learning_rate": lr, "lr_schedule": lr},
        )
        if (folder / "replay_buffer.pkl").exists():
            self.model.load_replay_buffer(folder / "replay_buffer.pkl")
        self.restore_snapshot(snap)
        self.elapsed_before = float(snap["wall_s"])
        self.last_ckpt = int(snap["num_timesteps"])
        return self.model

    def tensorboard_dir(self) -> str | None:
        return str(self.dir / "tensorboard") if self.cfg.tensorboard else None

    # ---------------------------------------------------------------- bookkeeping

    def wall(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    def open_loop_base(self) -> OpenLoopBase | None:
        """The policy's open-loop base as it is now (a twin run's, :mod:`headway.rl.policy`)."""
        return None if self.twin_base is None else self.twin_base.base()

    def policy(self) -> LearnedPolicy:
        """The model as it is now, with the current normalisation statistics and open-loop
        base, on the run's network."""
        return LearnedPolicy(self.model, ObservationNormalizer.from_vec_normalize(self.vecnorm),
                             self.cfg.env, self.cfg.algo.upper(), self.dir, self.cfg.policy,
                             base=self.open_loop_base()).for_network(self.params)

    def evaluate(self, played: EvalResult | None = None) -> EvalResult:
        """The policy's mean over the selection episodes (``eval.csv``; the best so far is
        ``best_model.zip``); ``played``: the current policy's nominal episode, already played
        (the twin policy gradient's), when the nominal day is the selection episode."""
        t = time.perf_counter()
        act = self.policy().act
        res = played if played is not None else mean_result([
            evaluate_policy(act, self.params, self.cfg.env, self.cfg.policy, d)
            for d in self.validation])
        steps = int(self.model.num_timesteps)
        self.eval_rows.append((
            steps, round(self.wall(), 3), res.ttt_veh_h, res.density_sum, res.episode_return,
            improvement_pct(res.ttt_veh_h, self.base["uniform"]["ttt_veh_h"]),
            improvement_pct(res.ttt_veh_h, self.base["minimum"]["ttt_veh_h"]),
        ))
        atomic_write_text(self.dir / "eval.csv", csv_text(_EVAL_HEADER, self.eval_rows))
        if res.ttt_veh_h < self.best_ttt:
            self.best_ttt = res.ttt_veh_h
            save_policy(self.dir / "best_model.zip", self.model, self.vecnorm,
                        self.open_loop_base())
        if self.cfg.tensorboard:
            self.model.logger.record("eval/ttt_veh_h", res.ttt_veh_h)
        self.last_eval = steps
        self.eval_s += time.perf_counter() - t
        if self.bar is not None:
            self.bar.update(force=True)
        return res

    def on_rollout_boundary(self) -> None:
        steps = int(self.model.num_timesteps)
        f = self.cfg.eval_freq
        if f > 0 and (self.last_eval < 0 or steps - self.last_eval >= f):
            self.evaluate()
        self.snapshot = self.take_snapshot()
        if self.cfg.checkpoint_freq > 0 and steps - self.last_ckpt >= self.cfg.checkpoint_freq:
            self.write_checkpoint(self.snapshot)

    def on_step(self) -> None:
        if self.bar is not None:
            self.bar.update()

    def should_stop(self) -> bool:
        if self.stop_at is not None and self.model.num_timesteps >= self.stop_at:
            self.stop.requested = True
        return self.stop.requested

    # ---------------------------------------------------------------- snapshots

    def take_snapshot(self) -> dict[str, Any]:
        snap = snapshot_learner(self.model, self.venv, self.monitor, self.vecnorm)
        snap.update({"eval_rows": list(self.eval_rows), "best_ttt": self.best_ttt,
                     "last_eval": self.last_eval, "wall_s": self.wall(),
                     "twin_warm_start": dict(self.twin_warm_start),
                     "twin_base": copy.deepcopy(self.twin_base)})
        return snap

    def restore_snapshot(self, snap: dict[str, Any]) -> None:
        restore_learner(snap, self.model, self.venv, self.monitor, self.vecnorm)
        self.eval_rows = list(snap["eval_rows"])
        self.best_ttt = snap["best_ttt"]
        self.last_eval = snap["last_eval"]
        self.twin_warm_start = dict(snap.get("twin_warm_start", {}))
        self.twin_base = copy.deepcopy(snap.get("twin_base"))

    def write_checkpoint(self, snap: dict[str, Any]) -> None:
        t = time.perf_counter()
        write_checkpoint(self.dir, snap, self.model)
        self.last_ckpt = snap["num_timesteps"]
        self.ckpt_s += time.perf_counter() - t

    # ---------------------------------------------------------------- the session

    def learn(self, resume: bool) -> float:
        """Train up to the configured steps (or a stop request); return the seconds spent."""
        model = self.model
        self.steps_at_start = int(model.num_timesteps)
        self.t0 = time.perf_counter()
        remaining = self.cfg.timesteps - int(model.num_timesteps)
        if self.progress_on:
            self.bar = _ProgressBar(self)
        t_learn = time.perf_counter()
        try:
            if remaining > 0 and self.cfg.algo == "twin":
                from headway.rl.twin_learning import learn_by_twin

                learn_by_twin(self)
            elif remaining > 0:
                model.learn(
                    remaining, callback=_make_callback(self), reset_num_timesteps=not resume,
                    tb_log_name=f"{self.cfg.algo}", progress_bar=False,
                )
        finally:
            if self.bar is not None:
                self.bar.stop()
                self.bar = None
        return time.perf_counter() - t_learn

    def finish(self, learn_s: float) -> TrainResult:
        """Final checkpoint, policies, evaluation and ``evaluation.json``."""
        cfg, model = self.cfg, self.model
        interrupted = self.stop.requested and int(model.num_timesteps) < cfg.timesteps
        if interrupted and self.snapshot is not None:
            # Go back to the last rollout boundary: the partial rollout is discarded, and the
            # checkpoint is exactly the state an uninterrupted run passed through.
            self.restore_snapshot(self.snapshot)
            self.write_checkpoint(self.snapshot)
        else:
            if cfg.eval_freq == 0 or self.last_eval != int(model.num_timesteps):
                self.evaluate()
            self.write_checkpoint(self.take_snapshot())
        steps_done = int(model.num_timesteps)
        session_steps = steps_done - self.steps_at_start
        busy = learn_s - self.eval_s - self.ckpt_s
        steps_per_s = session_steps / busy if busy > 0 and session_steps > 0 else float("nan")
        save_policy(self.dir / "model.zip", model, self.vecnorm, self.open_loop_base())
        if not (self.dir / "best_model.zip").exists():
            save_policy(self.dir / "best_model.zip", model, self.vecnorm, self.open_loop_base())
        final = evaluate_policy(self.policy().act, self.params, cfg.env, cfg.policy)
        result = TrainResult(
            run_dir=self.dir, timesteps_done=steps_done, interrupted=interrupted, final=final,
            # The best selection score: on validation days, not comparable with the nominal
            # day's final figure.
            best_ttt_veh_h=self.best_ttt if cfg.validation_seeds and math.isfinite(
                self.best_ttt) else min(self.best_ttt, final.ttt_veh_h),
            baselines=self.base,
            steps_per_s=steps_per_s, wall_s=self.wall(),
        )
        test = _test_days(self, {"final": self.policy().act, "best": load_policy(
            self.dir / "best_model.zip", device="cpu").for_network(self.params).act})
        result = replace(result, test=test.get("test", {}))
        atomic_write_json(self.dir / "evaluation.json", {
            "scenario": cfg.scenario, "algo": cfg.algo, "hp": cfg.hp,
            "timesteps": steps_done, "timesteps_target": cfg.timesteps,
            "interrupted": interrupted, "wall_s": result.wall_s, "session_learn_s": learn_s,
            "session_eval_s": self.eval_s, "session_checkpoint_s": self.ckpt_s,
            "steps_per_s": steps_per_s, "policy": cfg.policy,
            "agent_decisions_per_s": steps_per_s * (
                1 if cfg.policy == "shared" else self.venv.action_space.shape[0]),
            "final": final.as_dict(),
            "best_ttt_veh_h": result.best_ttt_veh_h, "baselines": self.base,
            "final_vs_uniform_pct": result.vs_baseline_pct(final.ttt_veh_h, "uniform"),
            "final_vs_minimum_pct": result.vs_baseline_pct(final.ttt_veh_h, "minimum"),
            "selection": {
                "episodes": "validation days" if cfg.validation_seeds else
                "the nominal day (also the episode of final and best_ttt_veh_h)",
                "seeds": list(cfg.validation_seeds)},
            **({"twin_warm_start": self.twin_warm_start} if self.twin_warm_start else {}),
            **test,
        })
        return result


def _check_held_out(cfg: TrainConfig, rows: int) -> None:
    """The validation and test days must not be days a training episode starts from: the
    vector env's rows are seeded ``seed + i`` (i < rows), and a day seed is a generator seed."""
    train_seeds = set(range(cfg.seed, cfg.seed + rows))
    clash = sorted(train_seeds & set(cfg.validation_seeds + cfg.test_seeds))
    if clash:
        raise ValueError(f"day seeds {clash} are also training seeds (seed {cfg.seed} + row, "
                         f"{rows} rows); choose validation_seeds and test_seeds outside "
                         f"[{cfg.seed}, {cfg.seed + rows})")


def _test_days(run: _Run, policies: dict[str, Callable[[np.ndarray], np.ndarray]]
               ) -> dict[str, Any]:
    """``evaluation.json``'s ``test``: each policy and the baselines on every held-out test
    day (TTT [veh·h]), their mean and standard deviation, and the seeds."""
    if not run.test:
        return {}
    cfg = run.cfg
    out: dict[str, Any] = {"seeds": list(cfg.test_seeds), "days": [d.as_dict() for _, d in run.test]}
    per: dict[str, list[float]] = {name: [] for name in (*policies, "uniform", "minimum")}
    for day in run.test:
        for name, act in policies.items():
            per[name].append(evaluate_policy(act, run.params, cfg.env, cfg.policy, day).ttt_veh_h)
        base = baselines(day[0]).as_dict()
        per["uniform"].append(base["uniform"]["ttt_veh_h"])
        per["minimum"].append(base["minimum"]["ttt_veh_h"])
    for name, values in per.items():
        v = np.array(values)
        out[name] = {"ttt_veh_h": v.tolist(), "ttt_veh_h_mean": float(v.mean()),
                     "ttt_veh_h_std": float(v.std(ddof=1)) if v.size > 1 else 0.0}
    for name in policies:
        out[name]["vs_minimum_pct_mean"] = float(np.mean([
            improvement_pct(a, b) for a, b in zip(per[name], per["minimum"], strict=True)]))
    return {"test": out}


def check_run_dir(run_dir: Path, resume: bool) -> None:
    """Raise unless ``run_dir`` can take the run: on resume, a run with a checkpoint; else a
    new or empty folder.

    Raises:
        FileNotFoundError: resume from a folder without a run or a checkpoint.
        FileExistsError: a new run into a folder holding a run, or any other files (e.g. a
            ``headway simulate`` run folder, which training would mix its files into).
    """
    if resume:
        if not (run_dir / "config.json").exists():
            raise FileNotFoundError(f"{run_dir}: not a training run directory (no config.json)")
        if not (run_dir / "checkpoints" / "latest.json").exists():
            raise FileNotFoundError(f"{run_dir}: no checkpoint to resume from")
        return
    if run_dir.exists() and any(
        (run_dir / n).exists() for n in ("config.json", "model.zip", "checkpoints")
    ):
        raise FileExistsError(
            f"{run_dir} already holds a training run; use --resume {run_dir}, another --out, "
            "or --force to start afresh"
        )
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise FileExistsError(
            f"{run_dir} is not an empty folder and holds no training run; give a new or empty "
            "--out folder, or --force to replace it"
        )


def _prepare_dir(run_dir: Path, resume: bool) -> None:
    check_run_dir(run_dir, resume)
    run_dir.mkdir(parents=True, exist_ok=True)


def train(
    config: TrainConfig,
    run_dir: Path | str,
    *,
    resume: bool = False,
    progress: bool = True,
    stop_at_timesteps: int | None = None,
) -> TrainResult:
    """Train (or resume) a policy and write the run directory (module doc).

    Args:
        config: the run configuration (on resume: the one in ``run_dir/config.json``, whose
            ``timesteps`` may have been raised to train longer).
        run_dir: output directory; must not hold a run unless ``resume``.
        resume: continue from ``run_dir/checkpoints/latest.json``.
        progress: show a rich progress bar.
        stop_at_timesteps: behave as if Ctrl-C were pressed once this many steps are done
            (for tests; the run saves a checkpoint and can be resumed).

    Returns:
        The final evaluation and bookkeeping; ``interrupted`` is True after Ctrl-C.

    Raises:
        FileExistsError, FileNotFoundError: see :func:`check_run_dir`.
    """
    import torch

    torch.set_num_threads(config.torch_threads)
    run_dir = Path(run_dir)
    _prepare_dir(run_dir, resume)
    with _Stop() as stop:
        run = _Run(config, run_dir, progress, stop_at_timesteps, stop)
        obs_size = (N_AGENT_FEATURES if config.policy == "shared" else
                    int(observation_space(run.params, config.env).shape[0]))
        features = {"agent_features": list(AGENT_FEATURES)} if config.policy == "shared" else {}
        atomic_write_json(run_dir / "config.json",
                          {**config.to_dict(), "observation_size": obs_size, **features})
        env = run.build_env()
        run.model = run.resume_model(env) if resume else run.new_model(env)
        learn_s = run.learn(resume)
        return run.finish(learn_s)
