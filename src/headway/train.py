"""Training a headway policy with Stable-Baselines3 (paper section "Training details").

Presets (:func:`preset`):

* ``paper``: the paper's PPO settings (learning rate 2e-4, n_steps 2048, batch 64, clip 0.2,
  everything else SB3's defaults), one environment, no normalisation. For A2C, SAC and TD3,
  which the paper did not use, ``paper`` means SB3's defaults.
* ``fast`` (default): settings chosen for wall-clock time to a good policy on these
  environments (many batched environments, observation and reward normalisation, larger
  batches); ``docs/control.md`` records how they were measured.

A run directory holds ``config.json`` (the resolved configuration), ``model.zip`` (last model),
``best_model.zip`` (best periodic evaluation), ``normalization.json`` /
``best_normalization.json`` (the observation normalisation each model expects, ``null`` when
none: the policy sees ``clip((obs - obs_mean) / sqrt(obs_var + epsilon), ±clip_obs)``), SB3's
``vecnormalize.pkl`` / ``best_vecnormalize.pkl`` when normalisation is on, ``eval.csv`` (TTT of
the deterministic policy on the nominal scenario vs environment steps), ``evaluation.json``
(final figures vs the uniform and minimum-headway baselines) and ``checkpoints/``. Every file
is written atomically. :func:`load_policy` applies the normalisation for you.

Resume is exact for on-policy algorithms (PPO, A2C): checkpoints are taken at rollout
boundaries and hold the model and optimiser, the normalisation statistics, the batched
environment state, its generators and the Python, NumPy and torch generator states, so an
interrupted and resumed run reproduces the uninterrupted one (tests check the weights are
equal). Off-policy algorithms also save the replay buffer and resume the same way.

torch and SB3 are imported inside the functions that need them (``import headway`` stays
light); :func:`train` calls ``torch.set_num_threads`` (1 by default).
"""

from __future__ import annotations

import copy
import io
import json
import math
import pickle
import random
import shutil
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from headway.control import LearnedController, ObservationNormalizer
from headway.core.dynamics import rollout
from headway.core.files import atomic_write_bytes, atomic_write_json, atomic_write_text, csv_text
from headway.core.params import Params, make_params
from headway.env import (
    EnvConfig,
    HeadwayBatch,
    resolve_scenario,
)

Algo = Literal["ppo", "sac", "td3", "a2c"]
Preset = Literal["paper", "fast"]
ALGOS: tuple[str, ...] = ("ppo", "sac", "td3", "a2c")
PRESETS: tuple[str, ...] = ("paper", "fast")

__all__ = [
    "A2CHyperParams",
    "ALGOS",
    "EvalResult",
    "LearnedPolicy",
    "PPOHyperParams",
    "PRESETS",
    "SACHyperParams",
    "TD3HyperParams",
    "TrainConfig",
    "TrainResult",
    "TrainingPreset",
    "baselines",
    "evaluate_policy",
    "load_policy",
    "load_run_config",
    "normalization_dict",
    "preset",
    "train",
]


# ------------------------------------------------------------------------------ hyper-parameters


def _check_positive(obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        bad = isinstance(v, bool) or not isinstance(v, int | float)
        if bad or not v > 0 or not math.isfinite(v):
            raise ValueError(f"{type(obj).__name__}.{n} must be a positive number, got {v!r}")


def _check_unit(obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
            raise ValueError(f"{type(obj).__name__}.{n} must be in [0, 1], got {v!r}")


def _lr(value: float, schedule: str) -> float | Callable[[float], float]:
    if schedule == "constant":
        return value
    if schedule == "linear":
        # SB3 passes progress_remaining, 1 -> 0.
        return _LinearSchedule(value)
    raise ValueError(f"lr_schedule must be 'constant' or 'linear', got {schedule!r}")


@dataclass(frozen=True)
class _LinearSchedule:
    """Learning rate decaying linearly to 0 over the run (picklable, unlike a lambda)."""

    start: float

    def __call__(self, progress_remaining: float) -> float:
        return self.start * progress_remaining


@dataclass(frozen=True)
class PPOHyperParams:
    """Stable-Baselines3 PPO arguments (same names and meanings; SB3 defaults).

    ``net_arch`` is the hidden layers of both the policy and the value network;
    ``log_std_init`` the initial log standard deviation of the Gaussian policy;
    ``lr_schedule`` is ``"constant"`` or ``"linear"`` (decay to 0 over the run).
    """

    learning_rate: float = 3e-4
    lr_schedule: Literal["constant", "linear"] = "constant"
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0

    def __post_init__(self) -> None:
        _check_positive(self, "learning_rate", "n_steps", "batch_size", "n_epochs", "clip_range",
                        "max_grad_norm")
        _check_unit(self, "gamma", "gae_lambda")
        object.__setattr__(self, "net_arch", tuple(int(x) for x in self.net_arch))

    def sb3_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``stable_baselines3.PPO``."""
        return {
            "learning_rate": _lr(self.learning_rate, self.lr_schedule),
            "n_steps": self.n_steps, "batch_size": self.batch_size, "n_epochs": self.n_epochs,
            "gamma": self.gamma, "gae_lambda": self.gae_lambda, "clip_range": self.clip_range,
            "ent_coef": self.ent_coef, "vf_coef": self.vf_coef,
            "max_grad_norm": self.max_grad_norm,
            "policy_kwargs": {"net_arch": list(self.net_arch), "log_std_init": self.log_std_init},
        }

    def rollout_steps(self, n_envs: int) -> int:
        """Environment steps per update."""
        return self.n_steps * n_envs


@dataclass(frozen=True)
class A2CHyperParams:
    """Stable-Baselines3 A2C arguments (SB3 defaults)."""

    learning_rate: float = 7e-4
    lr_schedule: Literal["constant", "linear"] = "constant"
    n_steps: int = 5
    gamma: float = 0.99
    gae_lambda: float = 1.0
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    use_rms_prop: bool = True
    normalize_advantage: bool = False
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0

    def __post_init__(self) -> None:
        _check_positive(self, "learning_rate", "n_steps", "max_grad_norm")
        _check_unit(self, "gamma", "gae_lambda")
        object.__setattr__(self, "net_arch", tuple(int(x) for x in self.net_arch))

    def sb3_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``stable_baselines3.A2C``."""
        return {
            "learning_rate": _lr(self.learning_rate, self.lr_schedule),
            "n_steps": self.n_steps, "gamma": self.gamma, "gae_lambda": self.gae_lambda,
            "ent_coef": self.ent_coef, "vf_coef": self.vf_coef,
            "max_grad_norm": self.max_grad_norm, "use_rms_prop": self.use_rms_prop,
            "normalize_advantage": self.normalize_advantage,
            "policy_kwargs": {"net_arch": list(self.net_arch), "log_std_init": self.log_std_init},
        }

    def rollout_steps(self, n_envs: int) -> int:
        return self.n_steps * n_envs


@dataclass(frozen=True)
class SACHyperParams:
    """Stable-Baselines3 SAC arguments (SB3 defaults; ``ent_coef`` "auto" or a number)."""

    learning_rate: float = 3e-4
    lr_schedule: Literal["constant", "linear"] = "constant"
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    gradient_steps: int = 1
    ent_coef: str | float = "auto"
    net_arch: tuple[int, ...] = (256, 256)

    def __post_init__(self) -> None:
        _check_positive(self, "learning_rate", "buffer_size", "batch_size", "train_freq")
        _check_unit(self, "gamma", "tau")
        object.__setattr__(self, "net_arch", tuple(int(x) for x in self.net_arch))

    def sb3_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``stable_baselines3.SAC``."""
        return {
            "learning_rate": _lr(self.learning_rate, self.lr_schedule),
            "buffer_size": self.buffer_size, "learning_starts": self.learning_starts,
            "batch_size": self.batch_size, "tau": self.tau, "gamma": self.gamma,
            "train_freq": self.train_freq, "gradient_steps": self.gradient_steps,
            "ent_coef": self.ent_coef, "policy_kwargs": {"net_arch": list(self.net_arch)},
        }

    def rollout_steps(self, n_envs: int) -> int:
        return self.train_freq * n_envs


@dataclass(frozen=True)
class TD3HyperParams:
    """Stable-Baselines3 TD3 arguments (SB3 defaults) plus Gaussian exploration noise of
    standard deviation ``action_noise_sigma`` (in action units; 0 = none, SB3's default)."""

    learning_rate: float = 1e-3
    lr_schedule: Literal["constant", "linear"] = "constant"
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    gradient_steps: int = 1
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    action_noise_sigma: float = 0.0
    net_arch: tuple[int, ...] = (400, 300)

    def __post_init__(self) -> None:
        _check_positive(self, "learning_rate", "buffer_size", "batch_size", "train_freq",
                        "policy_delay")
        _check_unit(self, "gamma", "tau")
        object.__setattr__(self, "net_arch", tuple(int(x) for x in self.net_arch))

    def sb3_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``stable_baselines3.TD3`` (without the action noise object)."""
        return {
            "learning_rate": _lr(self.learning_rate, self.lr_schedule),
            "buffer_size": self.buffer_size, "learning_starts": self.learning_starts,
            "batch_size": self.batch_size, "tau": self.tau, "gamma": self.gamma,
            "train_freq": self.train_freq, "gradient_steps": self.gradient_steps,
            "policy_delay": self.policy_delay, "target_policy_noise": self.target_policy_noise,
            "target_noise_clip": self.target_noise_clip,
            "policy_kwargs": {"net_arch": list(self.net_arch)},
        }

    def rollout_steps(self, n_envs: int) -> int:
        return self.train_freq * n_envs


AlgoHyperParams = PPOHyperParams | A2CHyperParams | SACHyperParams | TD3HyperParams
_HP_CLASSES: dict[str, type] = {
    "ppo": PPOHyperParams, "a2c": A2CHyperParams, "sac": SACHyperParams, "td3": TD3HyperParams,
}


@dataclass(frozen=True)
class TrainingPreset:
    """A complete hyper-parameter setting.

    Attributes:
        algo: ``ppo``, ``a2c``, ``sac`` or ``td3``.
        name: ``paper`` or ``fast``.
        n_envs: environments run side by side in the batched vector env.
        normalize_obs, normalize_reward: wrap the env in SB3's ``VecNormalize``.
        timesteps: default total environment steps (decisions) of a run.
        params: the algorithm's arguments.
    """

    algo: str
    name: str
    n_envs: int
    normalize_obs: bool
    normalize_reward: bool
    timesteps: int
    params: AlgoHyperParams

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["params"] = _jsonable(asdict(self.params))
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingPreset:
        algo = d["algo"]
        hp_cls = _HP_CLASSES[algo]
        p = dict(d["params"])
        if "net_arch" in p:
            p["net_arch"] = tuple(p["net_arch"])
        return cls(
            algo=algo, name=d["name"], n_envs=int(d["n_envs"]),
            normalize_obs=bool(d["normalize_obs"]), normalize_reward=bool(d["normalize_reward"]),
            timesteps=int(d["timesteps"]), params=hp_cls(**p),
        )


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def preset(algo: str = "ppo", name: str = "fast") -> TrainingPreset:
    """The ``paper`` or ``fast`` hyper-parameters of an algorithm (module doc).

    ``fast`` PPO was chosen by measuring, on braess-paper and braess-highway, the wall-clock
    time to 90% of the best known improvement over uniform and the final TTT after the
    default budget (``docs/control.md`` has the sweep): 32 batched environments x 64 steps per
    update (2048 samples), minibatches of 256, 10 epochs, learning rate 1e-3 decaying linearly
    to 0 (a constant rate let the last model collapse on braess-highway), observation and
    reward normalisation (without observation normalisation PPO stops at the minimum headway
    on braess-highway), 300 000 steps.

    Raises:
        ValueError: unknown algorithm or preset.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r} (choose from {', '.join(ALGOS)})")
    if name not in PRESETS:
        raise ValueError(f"unknown hyper-parameter preset {name!r} (choose paper or fast)")
    if name == "paper":
        params: AlgoHyperParams
        if algo == "ppo":
            params = PPOHyperParams(learning_rate=2e-4, n_steps=2048, batch_size=64,
                                    clip_range=0.2)
        else:
            params = _HP_CLASSES[algo]()
        return TrainingPreset(algo, "paper", 1, False, False, 4_000_000, params)
    if algo == "ppo":
        params = PPOHyperParams(
            learning_rate=1e-3, lr_schedule="linear", n_steps=64, batch_size=256, n_epochs=10,
            gamma=0.99, gae_lambda=0.95, clip_range=0.2, net_arch=(64, 64), log_std_init=0.0,
        )
        return TrainingPreset("ppo", "fast", 32, True, True, 300_000, params)
    if algo == "a2c":
        params = A2CHyperParams(learning_rate=1e-3, n_steps=8, gae_lambda=0.95,
                                normalize_advantage=True)
        return TrainingPreset("a2c", "fast", 16, True, True, 300_000, params)
    if algo == "sac":
        params = SACHyperParams(buffer_size=100_000, learning_starts=1000, batch_size=256,
                                train_freq=1, gradient_steps=1, net_arch=(64, 64))
        return TrainingPreset("sac", "fast", 8, True, False, 60_000, params)
    params = TD3HyperParams(buffer_size=100_000, learning_starts=1000, batch_size=256,
                            action_noise_sigma=0.2, net_arch=(64, 64))
    return TrainingPreset("td3", "fast", 8, True, False, 60_000, params)


# ------------------------------------------------------------------------------ run config


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (written to ``config.json``).

    Attributes:
        scenario: built-in scenario name or TOML path (as given).
        algo: algorithm.
        hp: preset name (``paper``/``fast``); ``training`` holds the resolved values.
        timesteps: total environment steps (decisions) [steps].
        seed: seed of the model, the environments (member i gets ``seed + i``) and the RNGs.
        eval_freq: evaluate the deterministic policy on the nominal scenario every this many
            environment steps (at the next rollout boundary; 0 = only at the end).
        checkpoint_freq: write a checkpoint every this many steps (at a rollout boundary).
        tensorboard: write TensorBoard logs to ``DIR/tensorboard``.
        torch_threads: ``torch.set_num_threads`` value.
        env: environment options.
        training: the resolved preset (``n_envs`` may differ from the preset's default).
    """

    scenario: str
    algo: str = "ppo"
    hp: str = "fast"
    timesteps: int = 300_000
    seed: int = 0
    eval_freq: int = 10_000
    checkpoint_freq: int = 50_000
    tensorboard: bool = False
    torch_threads: int = 1
    env: EnvConfig = field(default_factory=EnvConfig)
    training: TrainingPreset = field(default_factory=preset)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algorithm {self.algo!r} (choose from {', '.join(ALGOS)})")
        if self.training.algo != self.algo:
            raise ValueError("training preset is for another algorithm")
        for name in ("timesteps", "torch_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("eval_freq", "checkpoint_freq", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if self.training.n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {self.training.n_envs}")

    @classmethod
    def create(
        cls, scenario: str, algo: str = "ppo", hp: str = "fast", *,
        timesteps: int | None = None, n_envs: int | None = None,
        lr_schedule: Literal["constant", "linear"] | None = None, **kwargs: Any,
    ) -> TrainConfig:
        """A config from a preset, with ``timesteps``, ``n_envs`` and the learning-rate
        schedule defaulting to the preset's."""
        tp = preset(algo, hp)
        if lr_schedule is not None:
            tp = replace(tp, params=replace(tp.params, lr_schedule=lr_schedule))
        if n_envs is not None:
            tp = replace(tp, n_envs=int(n_envs))
            p = tp.params
            if isinstance(p, PPOHyperParams) and p.batch_size > p.n_steps * tp.n_envs:
                # Fewer environments than the preset's: one minibatch per rollout at most.
                tp = replace(tp, params=replace(p, batch_size=p.n_steps * tp.n_envs))
        return cls(scenario=str(scenario), algo=algo, hp=hp,
                   timesteps=int(timesteps if timesteps is not None else tp.timesteps),
                   training=tp, **kwargs)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["env"] = self.env.to_dict()
        d["training"] = self.training.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        d["env"] = EnvConfig.from_dict(d.get("env", {}))
        d["training"] = TrainingPreset.from_dict(d["training"])
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown config keys: {sorted(unknown)}")
        return cls(**d)


def load_run_config(run_dir: Path | str) -> TrainConfig:
    """The :class:`TrainConfig` stored in ``run_dir/config.json``."""
    path = Path(run_dir) / "config.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file (not a training run directory)") from None
    return TrainConfig.from_dict(data)


# ------------------------------------------------------------------------------ evaluation


@dataclass(frozen=True)
class EvalResult:
    """One deterministic episode on the nominal scenario.

    Attributes:
        ttt_veh_h: total travel time incl. origin queues [veh·h].
        density_sum: paper eq. 8, sum over steps and links of density [veh/m].
        episode_return: sum of the (scaled) rewards [-].
        headway_m: (n_decisions, L) AV headway applied per decision [m].
    """

    ttt_veh_h: float
    density_sum: float
    episode_return: float
    headway_m: np.ndarray

    def as_dict(self) -> dict[str, Any]:
        return {
            "ttt_veh_h": self.ttt_veh_h, "density_sum": self.density_sum,
            "episode_return": self.episode_return, "headway_m": self.headway_m.tolist(),
        }


def evaluate_policy(
    act: Callable[[np.ndarray], np.ndarray], params: Params, config: EnvConfig,
) -> EvalResult:
    """Run ``act`` (observations (1, D) -> actions (1, A)) for one episode of the nominal
    scenario (no randomisation) through the same batched code path as the environments."""
    batch = HeadwayBatch(params, config.nominal(), 1)
    obs, _ = batch.reset([0], [np.random.default_rng(0)])
    total = 0.0
    heads = []
    while True:
        obs, reward, terminated, infos = batch.step(act(obs))
        total += float(reward[0])
        heads.append(infos[0]["headway_m"])
        if terminated[0]:
            break
    return EvalResult(
        ttt_veh_h=infos[0]["ttt_veh_h"], density_sum=infos[0]["density_sum"],
        episode_return=total, headway_m=np.array(heads),
    )


def baselines(params: Params) -> dict[str, dict[str, float]]:
    """The paper's two baselines on the nominal scenario: ``uniform`` (β^a = β^h on every
    link) and ``minimum`` (β^a = β_min on every controllable link); TTT [veh·h] and density
    sum [veh/m] (eq. 8)."""
    net = params.network
    out = {}
    heads = {"uniform": net.link_human_headway_m, "minimum": net.link_av_headway_min_m}
    for name, head in heads.items():
        s = rollout(params, np.asarray(head, dtype=float), record_cells=False).summary()
        out[name] = {"ttt_veh_h": s.ttt_veh_h, "density_sum": s.density_sum}
    return out


def _normalizer_of(vec_normalize: Any | None) -> ObservationNormalizer | None:
    return ObservationNormalizer.from_vec_normalize(vec_normalize)


def normalization_dict(vec_normalize: Any | None) -> dict[str, Any] | None:
    """The observation normalisation of a ``VecNormalize`` as plain data (``None`` when
    observations are not normalised): the policy sees
    ``clip((obs - obs_mean) / sqrt(obs_var + epsilon), -clip_obs, clip_obs)``."""
    norm = _normalizer_of(vec_normalize)
    if norm is None:
        return None
    rms = vec_normalize.obs_rms
    return {"obs_mean": rms.mean.tolist(), "obs_var": rms.var.tolist(),
            "epsilon": float(vec_normalize.epsilon), "clip_obs": float(vec_normalize.clip_obs)}


def _normalizer_from_dict(d: dict[str, Any] | None) -> ObservationNormalizer | None:
    if d is None:
        return None
    return ObservationNormalizer.from_stats(d["obs_mean"], d["obs_var"], d["epsilon"],
                                            d["clip_obs"])


class LearnedPolicy:
    """A trained policy with its observation normalisation, usable without SB3 wrappers.

    Build with :func:`load_policy`. ``act(obs)`` maps (B, D) observations (as produced by
    :func:`headway.env.observe`) to (B, A) deterministic actions in [-1, 1];
    ``controller(params)`` returns a feedback controller ``(state, step) -> (B, L)`` AV
    headways [m] for :func:`headway.dynamics.rollout`, deciding every
    ``control_interval_steps`` steps and holding the headway in between, like the env.
    """

    def __init__(self, model: Any, normalizer: ObservationNormalizer | None,
                 config: TrainConfig) -> None:
        self.model = model
        self.normalizer = normalizer
        self.config = config
        self.env_config = config.env

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(B, D) observations -> (B, A) actions (deterministic)."""
        o = np.asarray(obs, dtype=np.float32)
        if self.normalizer is not None:
            o = self.normalizer(o)
        action, _ = self.model.predict(o, deterministic=True)
        return np.asarray(action, dtype=float).reshape(o.shape[0], -1)

    def controller(self, params: Params) -> LearnedController:
        """A feedback controller for :func:`headway.dynamics.rollout` (decides at steps that
        are multiples of the control interval, holds the headways in between), reset for
        ``params``."""
        ctrl = LearnedController.from_model(self.model, self.normalizer, self.env_config)
        ctrl.reset(params)
        return ctrl


def load_policy(run_dir: Path | str, which: Literal["best", "last"] = "best") -> LearnedPolicy:
    """Load the best (``best_model.zip``) or last (``model.zip``) policy of a run directory.

    Raises:
        FileNotFoundError: the directory does not hold that model.
    """
    run = Path(run_dir)
    cfg = load_run_config(run)
    name = "best_model.zip" if which == "best" else "model.zip"
    if not (run / name).exists():
        raise FileNotFoundError(f"{run / name}: no such file")
    cls = _algo_class(cfg.algo)
    model = cls.load(run / name, device="cpu")
    norm_path = run / _NORM_FILES[name]
    norm = None
    if norm_path.exists():
        norm = _normalizer_from_dict(json.loads(norm_path.read_text(encoding="utf-8")))
    return LearnedPolicy(model, norm, cfg)


#: Observation normalisation written beside each model (JSON; ``null`` when not normalised).
_NORM_FILES = {"model.zip": "normalization.json", "best_model.zip": "best_normalization.json"}


# ------------------------------------------------------------------------------ training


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
    """Environment steps per second inside ``learn``, excluding evaluation and checkpoints."""
    wall_s: float


def _algo_class(algo: str) -> Any:
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "a2c": sb3.A2C, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


def _model_bytes(model: Any) -> bytes:
    buf = io.BytesIO()
    model.save(buf)
    return buf.getvalue()


def _save_model(run_dir: Path, name: str, model: Any, vecnorm: Any | None) -> None:
    """``name`` (model.zip or best_model.zip), its normalisation JSON and, when the env is
    normalised, SB3's ``VecNormalize`` pickle (``vecnormalize.pkl``/``best_vecnormalize.pkl``)."""
    atomic_write_json(run_dir / _NORM_FILES[name], normalization_dict(vecnorm))
    if vecnorm is not None:
        prefix = "best_" if name.startswith("best") else ""
        atomic_write_bytes(run_dir / f"{prefix}vecnormalize.pkl", pickle.dumps(vecnorm))
    atomic_write_bytes(run_dir / name, _model_bytes(model))


_EVAL_HEADER = ("timesteps", "wall_s", "ttt_veh_h", "density_sum", "episode_return",
                "vs_uniform_pct", "vs_minimum_pct")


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
        self.base = baselines(self.params)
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
        self.bar: Any = None
        self.task: Any = None

    # ---------------------------------------------------------------- build

    def build_env(self) -> Any:
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from headway.vec_env import HeadwayVecEnv

        tp = self.cfg.training
        self.venv = HeadwayVecEnv(self.scenario, tp.n_envs, config=self.cfg.env)
        self.monitor = VecMonitor(self.venv)
        env: Any = self.monitor
        if tp.normalize_obs or tp.normalize_reward:
            gamma = getattr(tp.params, "gamma", 0.99)
            self.vecnorm = VecNormalize(env, norm_obs=tp.normalize_obs,
                                        norm_reward=tp.normalize_reward, gamma=gamma)
            env = self.vecnorm
        return env

    def new_model(self, env: Any) -> Any:
        cls = _algo_class(self.cfg.algo)
        kwargs = self.cfg.training.params.sb3_kwargs()
        if self.cfg.algo == "td3":
            sigma = self.cfg.training.params.action_noise_sigma  # type: ignore[union-attr]
            if sigma > 0:
                from stable_baselines3.common.noise import NormalActionNoise

                n = env.action_space.shape[0]
                kwargs["action_noise"] = NormalActionNoise(np.zeros(n), sigma * np.ones(n))
        tb = str(self.dir / "tensorboard") if self.cfg.tensorboard else None
        return cls("MlpPolicy", env, seed=self.cfg.seed, verbose=0, device="cpu",
                   tensorboard_log=tb, **kwargs)

    # ---------------------------------------------------------------- bookkeeping

    def wall(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    def act_fn(self) -> Callable[[np.ndarray], np.ndarray]:
        norm = _normalizer_of(self.vecnorm)
        policy = self.model.policy

        def act(obs: np.ndarray) -> np.ndarray:
            o = norm(obs) if norm is not None else obs
            a, _ = policy.predict(o, deterministic=True)
            return np.asarray(a, dtype=float)

        return act

    def evaluate(self) -> EvalResult:
        t = time.perf_counter()
        res = evaluate_policy(self.act_fn(), self.params, self.cfg.env)
        steps = int(self.model.num_timesteps)
        u = self.base["uniform"]["ttt_veh_h"]
        m = self.base["minimum"]["ttt_veh_h"]
        self.eval_rows.append((
            steps, round(self.wall(), 3), res.ttt_veh_h, res.density_sum, res.episode_return,
            100.0 * (u - res.ttt_veh_h) / u, 100.0 * (m - res.ttt_veh_h) / m,
        ))
        atomic_write_text(self.dir / "eval.csv", csv_text(_EVAL_HEADER, self.eval_rows))
        if res.ttt_veh_h < self.best_ttt:
            self.best_ttt = res.ttt_veh_h
            _save_model(self.dir, "best_model.zip", self.model, self.vecnorm)
        if self.cfg.tensorboard:
            self.model.logger.record("eval/ttt_veh_h", res.ttt_veh_h)
        self.last_eval = steps
        self.eval_s += time.perf_counter() - t
        self._update_bar(force=True)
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
        self._update_bar()

    def should_stop(self) -> bool:
        if self.stop_at is not None and self.model.num_timesteps >= self.stop_at:
            self.stop.requested = True
        return self.stop.requested

    # ---------------------------------------------------------------- snapshots

    def take_snapshot(self) -> dict[str, Any]:
        import torch

        m = self.model
        snap: dict[str, Any] = {
            "num_timesteps": int(m.num_timesteps),
            "_episode_num": m._episode_num,
            "_n_updates": getattr(m, "_n_updates", 0),
            "_current_progress_remaining": m._current_progress_remaining,
            "_last_obs": copy.deepcopy(m._last_obs),
            "_last_episode_starts": copy.deepcopy(m._last_episode_starts),
            "_last_original_obs": copy.deepcopy(getattr(m, "_last_original_obs", None)),
            "ep_info_buffer": copy.deepcopy(m.ep_info_buffer),
            "ep_success_buffer": copy.deepcopy(m.ep_success_buffer),
            "rng_python": random.getstate(),
            "rng_numpy": np.random.get_state(),
            "rng_torch": torch.get_rng_state(),
            "rng_action_space": copy.deepcopy(m.action_space.np_random.bit_generator.state),
            "env": self.venv.get_snapshot(),
            "monitor": {
                "episode_returns": self.monitor.episode_returns.copy(),
                "episode_lengths": self.monitor.episode_lengths.copy(),
                "episode_count": self.monitor.episode_count,
            },
            "vecnorm": None,
            "eval_rows": list(self.eval_rows),
            "best_ttt": self.best_ttt,
            "last_eval": self.last_eval,
            "wall_s": self.wall(),
        }
        if self.vecnorm is not None:
            v = self.vecnorm
            snap["vecnorm"] = {
                "obs_rms": copy.deepcopy(getattr(v, "obs_rms", None)),
                "ret_rms": copy.deepcopy(getattr(v, "ret_rms", None)),
                "returns": v.returns.copy(), "old_obs": copy.deepcopy(v.old_obs),
                "old_reward": copy.deepcopy(v.old_reward),
            }
        return snap

    def restore_snapshot(self, snap: dict[str, Any]) -> None:
        import torch

        m = self.model
        for k in ("num_timesteps", "_episode_num", "_current_progress_remaining", "_last_obs",
                  "_last_episode_starts", "ep_info_buffer", "ep_success_buffer"):
            setattr(m, k, copy.deepcopy(snap[k]))
        if hasattr(m, "_n_updates"):
            m._n_updates = snap["_n_updates"]
        if snap["_last_original_obs"] is not None:
            m._last_original_obs = copy.deepcopy(snap["_last_original_obs"])
        random.setstate(snap["rng_python"])
        np.random.set_state(snap["rng_numpy"])
        torch.set_rng_state(snap["rng_torch"])
        m.action_space.np_random.bit_generator.state = copy.deepcopy(snap["rng_action_space"])
        self.venv.set_snapshot(snap["env"])
        self.venv._reset_seeds()
        mon = snap["monitor"]
        self.monitor.episode_returns = mon["episode_returns"].copy()
        self.monitor.episode_lengths = mon["episode_lengths"].copy()
        self.monitor.episode_count = mon["episode_count"]
        if self.vecnorm is not None and snap["vecnorm"] is not None:
            v, s = self.vecnorm, snap["vecnorm"]
            for k in ("obs_rms", "ret_rms"):
                if s[k] is not None:
                    setattr(v, k, copy.deepcopy(s[k]))
            v.returns = s["returns"].copy()
            v.old_obs, v.old_reward = copy.deepcopy(s["old_obs"]), copy.deepcopy(s["old_reward"])
        self.eval_rows = list(snap["eval_rows"])
        self.best_ttt = snap["best_ttt"]
        self.last_eval = snap["last_eval"]

    def write_checkpoint(self, snap: dict[str, Any]) -> None:
        """Write a checkpoint of ``snap`` (the model must be in the snapshot's state)."""
        t = time.perf_counter()
        steps = snap["num_timesteps"]
        root = self.dir / "checkpoints"
        target = root / f"step-{steps:012d}"
        if target.exists():
            shutil.rmtree(target)
        target.mkdir(parents=True)
        self.model.save(target / "model.zip")
        if self.vecnorm is not None:
            (target / "vecnormalize.pkl").write_bytes(pickle.dumps(self.vecnorm))
        if hasattr(self.model, "replay_buffer") and self.model.replay_buffer is not None:
            self.model.save_replay_buffer(target / "replay_buffer.pkl")
        (target / "train_state.pkl").write_bytes(pickle.dumps(snap))
        atomic_write_json(root / "latest.json", {"path": target.name, "timesteps": steps})
        for old in root.glob("step-*"):
            if old.name != target.name:
                shutil.rmtree(old, ignore_errors=True)
        self.last_ckpt = steps
        self.ckpt_s += time.perf_counter() - t

    # ---------------------------------------------------------------- progress

    def start_bar(self) -> None:
        if not self.progress_on:
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]} steps/s"), TimeElapsedColumn(),
            TimeRemainingColumn(), TextColumn("{task.fields[eval]}"),
            refresh_per_second=4,
        )
        self.bar.start()
        self.task = self.bar.add_task(
            f"train {self.cfg.algo}/{self.cfg.hp}", total=self.cfg.timesteps,
            completed=int(self.model.num_timesteps), rate="-", eval="",
        )
        self._bar_t = time.perf_counter()

    def _update_bar(self, force: bool = False) -> None:
        if self.bar is None:
            return
        now = time.perf_counter()
        if not force and now - self._bar_t < 0.25:
            return
        self._bar_t = now
        steps = int(self.model.num_timesteps)
        rate = (steps - self.steps_at_start) / max(now - self.t0, 1e-9)
        ev = ""
        if self.eval_rows:
            last = self.eval_rows[-1]
            u = self.base["uniform"]["ttt_veh_h"]
            m = self.base["minimum"]["ttt_veh_h"]
            ev = f"TTT {last[2]:.2f} veh·h (best {self.best_ttt:.2f}, uniform {u:.2f}, min {m:.2f})"
        self.bar.update(self.task, completed=min(steps, self.cfg.timesteps), rate=f"{rate:,.0f}",
                        eval=ev)

    def stop_bar(self) -> None:
        if self.bar is not None:
            self._update_bar(force=True)
            self.bar.stop()
            self.bar = None


def _prepare_dir(run_dir: Path, resume: bool) -> None:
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
            f"{run_dir} already holds a training run; use --resume {run_dir} or another --out"
        )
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
        FileExistsError, FileNotFoundError: see ``_prepare_dir``.
    """
    import torch

    torch.set_num_threads(config.torch_threads)
    run_dir = Path(run_dir)
    _prepare_dir(run_dir, resume)
    with _Stop() as stop:
        run = _Run(config, run_dir, progress, stop_at_timesteps, stop)
        atomic_write_json(run_dir / "config.json", config.to_dict())
        env = run.build_env()
        cls = _algo_class(config.algo)
        if resume:
            latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text("utf-8"))
            ck = run_dir / "checkpoints" / latest["path"]
            snap = pickle.loads((ck / "train_state.pkl").read_bytes())
            tb = str(run_dir / "tensorboard") if config.tensorboard else None
            run.model = cls.load(ck / "model.zip", env=env, device="cpu", force_reset=False,
                                 tensorboard_log=tb)
            if (ck / "replay_buffer.pkl").exists():
                run.model.load_replay_buffer(ck / "replay_buffer.pkl")
            run.restore_snapshot(snap)
            run.elapsed_before = float(snap["wall_s"])
            run.last_ckpt = int(snap["num_timesteps"])
        else:
            run.model = run.new_model(env)
        model = run.model
        run.steps_at_start = int(model.num_timesteps)
        run.t0 = time.perf_counter()
        remaining = config.timesteps - int(model.num_timesteps)
        run.start_bar()
        t_learn = time.perf_counter()
        try:
            if remaining > 0:
                model.learn(
                    remaining, callback=_make_callback(run), reset_num_timesteps=not resume,
                    tb_log_name=f"{config.algo}", progress_bar=False,
                )
        finally:
            run.stop_bar()
        learn_s = time.perf_counter() - t_learn
        interrupted = stop.requested and int(model.num_timesteps) < config.timesteps
        if interrupted and run.snapshot is not None:
            # Go back to the last rollout boundary: the partial rollout is discarded, and the
            # checkpoint is exactly the state an uninterrupted run passed through.
            run.restore_snapshot(run.snapshot)
            run.write_checkpoint(run.snapshot)
        else:
            if run.cfg.eval_freq == 0 or run.last_eval != int(model.num_timesteps):
                run.evaluate()
            snap = run.take_snapshot()
            run.write_checkpoint(snap)
        steps_done = int(model.num_timesteps)
        session_steps = steps_done - run.steps_at_start
        busy = learn_s - run.eval_s - run.ckpt_s
        steps_per_s = session_steps / busy if busy > 0 and session_steps > 0 else float("nan")
        _save_model(run_dir, "model.zip", model, run.vecnorm)
        if not (run_dir / "best_model.zip").exists():
            _save_model(run_dir, "best_model.zip", model, run.vecnorm)
        final = evaluate_policy(run.act_fn(), run.params, config.env)
        u = run.base["uniform"]["ttt_veh_h"]
        m = run.base["minimum"]["ttt_veh_h"]
        result = TrainResult(
            run_dir=run_dir, timesteps_done=steps_done, interrupted=interrupted, final=final,
            best_ttt_veh_h=min(run.best_ttt, final.ttt_veh_h), baselines=run.base,
            steps_per_s=steps_per_s, wall_s=run.wall(),
        )
        atomic_write_json(run_dir / "evaluation.json", {
            "scenario": config.scenario,
            "algo": config.algo,
            "hp": config.hp,
            "timesteps": steps_done,
            "timesteps_target": config.timesteps,
            "interrupted": interrupted,
            "wall_s": result.wall_s,
            "session_learn_s": learn_s,
            "session_eval_s": run.eval_s,
            "session_checkpoint_s": run.ckpt_s,
            "steps_per_s": steps_per_s if math.isfinite(steps_per_s) else None,
            "final": final.as_dict(),
            "best_ttt_veh_h": result.best_ttt_veh_h,
            "baselines": run.base,
            "final_vs_uniform_pct": 100.0 * (u - final.ttt_veh_h) / u,
            "final_vs_minimum_pct": 100.0 * (m - final.ttt_veh_h) / m,
        })
        return result
