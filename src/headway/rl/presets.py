"""Hyper-parameters of the Stable-Baselines3 algorithms and the named presets (:func:`preset`).

Presets:

* ``paper``: the paper's PPO settings (learning rate 2e-4, n_steps 2048, batch 64, clip 0.2,
  everything else SB3's defaults), one environment, no normalisation. For A2C, SAC and TD3,
  which the paper did not use, ``paper`` means SB3's defaults.
* ``fast`` (default): settings chosen for wall-clock time to a good policy on these
  environments (many batched environments, observation and reward normalisation, larger
  batches); ``docs/control-training.md`` records how they were measured.

``twin`` is not an SB3 algorithm: the policy (an SB3 PPO policy, so that it is saved, loaded
and evaluated like any other) is trained by the exact gradient of TTT through the
differentiable twin (:mod:`headway.rl.twin_learning`); it has only the ``fast`` preset.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Literal, cast

from headway.core.files import json_ready

__all__ = [
    "ALGOS",
    "PRESETS",
    "A2CHyperParams",
    "AlgoHyperParams",
    "PPOHyperParams",
    "SACHyperParams",
    "TD3HyperParams",
    "TrainingPreset",
    "TwinHyperParams",
    "preset",
]

Algo = Literal["ppo", "sac", "td3", "a2c", "twin"]
Preset = Literal["paper", "fast"]
ALGOS: tuple[str, ...] = ("ppo", "sac", "td3", "a2c", "twin")
PRESETS: tuple[str, ...] = ("paper", "fast")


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
class _SB3Arguments:
    """What the hyper-parameter classes share: validation on construction, the SB3 keyword
    arguments (fields named as SB3 names them), the environment steps per update, and the
    fields every algorithm has (SB3's defaults; a subclass overrides the ones it changes)."""

    POSITIVE: ClassVar[tuple[str, ...]]
    """Fields that must be positive numbers."""
    UNIT: ClassVar[tuple[str, ...]] = ("gamma", "tau")
    """Fields in [0, 1]."""
    POLICY: ClassVar[tuple[str, ...]] = ("net_arch",)
    """Fields that go to SB3's ``policy_kwargs``."""
    PER_UPDATE: ClassVar[str] = "train_freq"
    """The field that, times the number of environments, gives the steps per update."""
    learning_rate: float = 3e-4
    """Adam step size at the start of the run [-]."""
    lr_schedule: Literal["constant", "linear"] = "constant"
    """``"constant"``, or ``"linear"`` (decay to 0 over the run)."""
    gamma: float = 0.99
    """Discount factor per decision [-]."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the policy and value (or critic) networks [units]."""

    def __post_init__(self) -> None:
        _check_positive(self, *self.POSITIVE)
        _check_unit(self, *self.UNIT)
        object.__setattr__(self, "net_arch", tuple(int(x) for x in self.net_arch))

    def sb3_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the SB3 algorithm (TD3's action noise object is made by the
        training run from ``action_noise_sigma``)."""
        kwargs = {f.name: getattr(self, f.name) for f in fields(cast(Any, self))
                  if f.name not in _NOT_SB3}
        kwargs["learning_rate"] = _lr(self.learning_rate, self.lr_schedule)
        policy = {name: getattr(self, name) for name in self.POLICY}
        kwargs["policy_kwargs"] = {**policy, "net_arch": list(self.net_arch)}
        return kwargs

    def rollout_steps(self, n_envs: int) -> int:
        """Environment steps per update."""
        return int(getattr(self, self.PER_UPDATE)) * n_envs


#: Fields that are not SB3 arguments of the same name.
_NOT_SB3 = frozenset({"lr_schedule", "net_arch", "log_std_init", "action_noise_sigma",
                      "initial_action", "iterations", "schedule_iterations", "imitation_steps",
                      "imitation_learning_rate", "open_loop_base",
                      "base_learning_rate"})


@dataclass(frozen=True)
class _OnPolicyArguments(_SB3Arguments):
    """Arguments SB3's on-policy algorithms (PPO, A2C) share (SB3's ``OnPolicyAlgorithm``)."""

    UNIT: ClassVar[tuple[str, ...]] = ("gamma", "gae_lambda")
    PER_UPDATE: ClassVar[str] = "n_steps"
    POLICY: ClassVar[tuple[str, ...]] = ("net_arch", "log_std_init")

    n_steps: int = 2048
    """Environment steps (decisions) per environment between two updates [steps]."""
    gae_lambda: float = 0.95
    """GAE bias-variance trade-off (1 is the Monte-Carlo return) [-]."""
    ent_coef: float = 0.0
    """Weight of the policy's entropy bonus in the loss [-]."""
    vf_coef: float = 0.5
    """Weight of the value loss in the loss [-]."""
    max_grad_norm: float = 0.5
    """Gradients are clipped to this global norm [-]."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy, in action units [-]."""
    initial_action: float | None = None
    """Initial mean of the Gaussian policy's action [-1, 1 = the headway bounds]: the bias of the
    policy's last layer, whose weights SB3 initialises near 0 (None: SB3's 0, the middle of the
    headway range). The shared policy's fast default is -1, the minimum headway
    (docs/control-network.md, "Network-scale targets")."""

    def __post_init__(self) -> None:
        super().__post_init__()
        v = self.initial_action
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not -1.0 <= v <= 1.0):
            raise ValueError(f"{type(self).__name__}.initial_action must be None or in [-1, 1], "
                             f"got {v!r}")


@dataclass(frozen=True)
class PPOHyperParams(_OnPolicyArguments):
    """Stable-Baselines3 PPO arguments (same names and meanings; SB3 defaults)."""

    POSITIVE: ClassVar[tuple[str, ...]] = (
        "learning_rate", "n_steps", "batch_size", "n_epochs", "clip_range", "max_grad_norm")

    batch_size: int = 64
    n_epochs: int = 10
    clip_range: float = 0.2


@dataclass(frozen=True)
class A2CHyperParams(_OnPolicyArguments):
    """Stable-Baselines3 A2C arguments (SB3 defaults)."""

    POSITIVE: ClassVar[tuple[str, ...]] = ("learning_rate", "n_steps", "max_grad_norm")

    learning_rate: float = 7e-4
    n_steps: int = 5
    gae_lambda: float = 1.0
    use_rms_prop: bool = True
    normalize_advantage: bool = False


@dataclass(frozen=True)
class _OffPolicyArguments(_SB3Arguments):
    """Arguments SB3's off-policy algorithms (SAC, TD3) share (SB3's ``OffPolicyAlgorithm``)."""

    buffer_size: int = 1_000_000
    """Replay buffer capacity [transitions]."""
    learning_starts: int = 100
    """Environment steps before learning starts [steps]."""
    batch_size: int = 256
    """Transitions per gradient step."""
    tau: float = 0.005
    """Soft target-network update coefficient [-]."""
    train_freq: int = 1
    """Environment steps per environment between two learning phases [steps]."""
    gradient_steps: int = 1
    """Gradient steps per learning phase."""


@dataclass(frozen=True)
class SACHyperParams(_OffPolicyArguments):
    """Stable-Baselines3 SAC arguments (SB3 defaults; ``ent_coef`` "auto" or a number)."""

    POSITIVE: ClassVar[tuple[str, ...]] = ("learning_rate", "buffer_size", "batch_size",
                                           "train_freq")

    ent_coef: str | float = "auto"
    net_arch: tuple[int, ...] = (256, 256)


@dataclass(frozen=True)
class TD3HyperParams(_OffPolicyArguments):
    """Stable-Baselines3 TD3 arguments (SB3 defaults) plus Gaussian exploration noise of
    standard deviation ``action_noise_sigma`` (in action units; 0 = none, SB3's default)."""

    POSITIVE: ClassVar[tuple[str, ...]] = ("learning_rate", "buffer_size", "batch_size",
                                           "train_freq", "policy_delay")

    learning_rate: float = 1e-3
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    action_noise_sigma: float = 0.0
    net_arch: tuple[int, ...] = (400, 300)


@dataclass(frozen=True)
class TwinHyperParams(PPOHyperParams):
    """The twin policy gradient (:mod:`headway.rl.twin_learning`): a warm start (the open-loop
    gradient schedule, and the policy fitted to it), then Adam on the policy network with the
    exact gradient of TTT through the differentiable twin, one nominal episode per step. The
    policy is an SB3 PPO policy (the fields of :class:`PPOHyperParams` build it; of them only
    ``learning_rate``, ``lr_schedule``, ``net_arch`` and ``initial_action`` matter).

    ``iterations`` is the default length of a run in gradient steps: a run's ``timesteps`` is
    then ``iterations`` x decisions x agents (a shared policy; x 1 agent for a central one).
    """

    POSITIVE: ClassVar[tuple[str, ...]] = ("learning_rate", "iterations",
                                           "imitation_learning_rate", "base_learning_rate")

    learning_rate: float = 1e-3
    lr_schedule: Literal["constant", "linear"] = "linear"
    n_steps: int = 2  # the PPO container's (SB3 wants a minibatch of at least 2); unused
    batch_size: int = 2
    n_epochs: int = 1
    iterations: int = 100
    """Policy-gradient steps of a run with the default ``timesteps`` [steps]."""
    schedule_iterations: int = 60
    """Warm start: iterations of the open-loop gradient optimiser from the minimum headway
    (:class:`headway.control.gradient.GradientOptimizer`) whose schedule the policy is first
    fitted to; 0 = no warm start (the policy starts at ``initial_action``)."""
    imitation_steps: int = 6000
    """Warm start: full-batch Adam steps of the policy's mean action towards the schedule's
    actions, on the observations of the schedule's own episode [steps]."""
    imitation_learning_rate: float = 1e-3
    """Warm start: Adam step size of the fit [-]."""
    open_loop_base: bool = True
    """A shared policy gets an open-loop base (docs/control-twin.md, "The open-loop base"): an
    offset per agent and decision, started at what the fit left out of the schedule and
    trained by the same gradient, used on the training network only."""
    base_learning_rate: float = 0.1
    """Adam step size of the open-loop base [action units; 0.1 is the open-loop gradient
    optimiser's 0.05 of a link's range], decaying as ``lr_schedule`` says."""
    initial_action: float | None = -1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("schedule_iterations", "imitation_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"TwinHyperParams.{name} must be a non-negative integer, "
                                 f"got {v!r}")
        if not isinstance(self.open_loop_base, bool):
            raise ValueError(f"TwinHyperParams.open_loop_base must be true or false, got "
                             f"{self.open_loop_base!r}")


AlgoHyperParams = (PPOHyperParams | A2CHyperParams | SACHyperParams | TD3HyperParams
                   | TwinHyperParams)
_HP_CLASSES: dict[str, type] = {
    "ppo": PPOHyperParams, "a2c": A2CHyperParams, "sac": SACHyperParams, "td3": TD3HyperParams,
    "twin": TwinHyperParams,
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
        """JSON-ready dict (the ``training`` entry of ``config.json``)."""
        return json_ready(asdict(self))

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




def preset(algo: str = "ppo", name: str = "fast") -> TrainingPreset:
    """The ``paper`` or ``fast`` hyper-parameters of an algorithm (module doc).

    ``fast`` PPO was chosen by measuring, on braess-paper and braess-highway, the wall-clock
    time to 90% of the best known improvement over uniform and the final TTT after the
    default budget (``docs/control-training.md`` has the sweep): 32 batched environments x 64
    steps per update (2048 samples), minibatches of 256, 10 epochs, learning rate 1e-3 decaying
    linearly to 0 (a constant rate let the last model collapse on braess-highway), observation
    and reward normalisation (without observation normalisation PPO stops at the minimum headway
    on braess-highway), 300 000 steps.

    Raises:
        ValueError: unknown algorithm or preset.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r} (choose from {', '.join(ALGOS)})")
    if name not in PRESETS:
        raise ValueError(f"unknown hyper-parameter preset {name!r} (choose paper or fast)")
    if algo == "twin":
        if name != "fast":
            raise ValueError("the twin policy gradient has only the 'fast' preset (the paper "
                             "trains with PPO)")
        # 1 episode, no normalisation (the agents' entries are ratios in [0, 1]); timesteps is
        # set per scenario by TrainConfig.create (TwinHyperParams.iterations).
        return TrainingPreset("twin", "fast", 1, False, False, 1, TwinHyperParams())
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

