"""The configuration of a training run (``config.json``): :class:`TrainConfig`."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

from headway.core.arrays.days import TEST_SEED_START
from headway.core.arrays.params import Params, make_params
from headway.core.scenarios.parse import resolve_scenario
from headway.envs.agents import AGENT_FEATURES
from headway.envs.config import EnvConfig
from headway.envs.spaces import controlled_indices
from headway.rl.presets import PPOHyperParams, TrainingPreset, preset

__all__ = [
    "DEFAULT_TEST_SEEDS",
    "DEFAULT_VALIDATION_SEEDS",
    "POLICY_KINDS",
    "TrainConfig",
    "load_run_config",
    "shared_episodes",
    "twin_steps_per_iteration",
]

#: Kinds of policy: ``central`` (one MLP over the whole network's observation, one action per
#: controlled link) and ``shared`` (one small network applied to every link's agent).
POLICY_KINDS: tuple[str, ...] = ("central", "shared")
#: Keys of ``config.json`` derived from the others (written by the run, not read back).
_DERIVED_KEYS = ("observation_size", "agent_features")
#: Shared policy defaults: at least this many episodes per batch, and this many PPO steps per
#: row between updates. On siouxfalls (76 agents) one episode x 64 steps reached 59% of the
#: best constant headway's improvement in 300k decisions, 4 episodes x 32 steps 98%, in a
#: seventh of the wall time (docs/control-network.md, "Why 4 episodes × 32 steps per row").
SHARED_MIN_EPISODES = 4
SHARED_N_STEPS = 32
#: Shared policy default: the initial mean action, -1 = the minimum headway on every link
#: (within 0.02% of the best-global baseline on siouxfalls, 2.4% above the best constant per
#: link); PPO learns where to deviate from it. From the middle of the range (SB3's 0), the siouxfalls policy ended far
#: from the minimum on the links where a longer headway costs most (docs/control-network.md,
#: "Network-scale targets").
SHARED_INITIAL_ACTION = -1.0
#: Day seeds (:mod:`headway.core.arrays.days`) of a run with ``env.days``, when none are given: the
#: validation episodes that choose ``best_model.zip`` and the held-out test episodes of
#: ``evaluation.json``. Far from the training episodes' seeds (``seed + i``, i < the rows of
#: the vector env), which :func:`headway.rl.run.train` checks.
DEFAULT_VALIDATION_SEEDS: tuple[int, ...] = (1_000_000, 1_000_001, 1_000_002)
DEFAULT_TEST_SEEDS: tuple[int, ...] = tuple(range(TEST_SEED_START, TEST_SEED_START + 10))


def _seeds(name: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        raise ValueError(f"{name} must be a list of day seeds, got {value!r}")
    out = tuple(value)
    if any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in out):
        raise ValueError(f"{name} must be non-negative integers, got {list(out)}")
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has repeated seeds: {list(out)}")
    return out


def _agents(scenario: str, env: EnvConfig) -> int:
    """Controlled links of ``scenario``: the rows one episode gives a shared policy."""
    params = make_params(resolve_scenario(scenario))
    return int(controlled_indices(params.network, env).size)


def twin_steps_per_iteration(scenario: str | Params, env: EnvConfig, policy: str) -> int:
    """Environment steps one gradient step of the twin policy gradient counts: one nominal
    episode, its decisions x the controlled links for a shared policy (SB3's count of agent
    decisions), its decisions for a central one. ``scenario``: a name or TOML path (compiled
    here) or the compiled parameters."""
    params = scenario if isinstance(scenario, Params) else make_params(resolve_scenario(scenario))
    agents = int(controlled_indices(params.network, env).size) if policy == "shared" else 1
    return int(params.num_decisions) * agents


def shared_episodes(scenario: str, env: EnvConfig, rows: int, agents: int | None = None) -> int:
    """Episodes of a shared-policy batch whose agents give about ``rows`` rows:
    ``ceil(rows / agents)``, at least :data:`SHARED_MIN_EPISODES` (``agents``: the scenario's
    controlled links, counted here when not given)."""
    if agents is None:
        agents = _agents(scenario, env)
    return max(SHARED_MIN_EPISODES, -(-int(rows) // agents))


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (written to ``config.json``).

    Attributes:
        scenario: built-in scenario name or TOML path (as given).
        algo: algorithm.
        hp: preset name (``paper``/``fast``); ``training`` holds the resolved values.
        timesteps: total environment steps (decisions) [steps]; default (None) the preset's.
            The config holds one number: ``training.timesteps`` is set to it.
        seed: seed of the model, the environments (member i gets ``seed + i``) and the RNGs.
        eval_freq: evaluate the deterministic policy on the selection episodes every this many
            environment steps (at the next rollout boundary; 0 = only at the end).
        checkpoint_freq: write a checkpoint every this many steps (at a rollout boundary).
        tensorboard: write TensorBoard logs to ``DIR/tensorboard``.
        torch_threads: ``torch.set_num_threads`` value.
        env: environment options.
        policy: ``central`` (default: one MLP over the network, one action per controlled link)
            or ``shared`` (one network applied to every link's agent, :mod:`headway.envs.agents`;
            ``training.n_envs`` is then the number of episodes, each giving one row per agent,
            and ``timesteps`` counts agent decisions).
        training: the preset's settings; default (None) the preset named by ``algo`` and
            ``hp``. When given (e.g. with ``n_envs`` changed, by :meth:`create`), it must be a
            setting of that algorithm and preset: a config never says one preset and holds
            another's values.
        validation_seeds: day seeds (:meth:`headway.core.arrays.days.DayVariation.seeded` with
            ``env.days``) of the validation episodes: ``best_model.zip`` is the policy of the
            lowest mean TTT over them. Empty (the default without ``env.days``): the nominal
            day, which is then also the episode the run reports.
        test_seeds: day seeds of the held-out test episodes on which ``evaluation.json``
            reports the final and the best policy (mean and spread); none of them may be a
            validation seed. Both need ``env.days``; :meth:`create` gives a run with days
            :data:`DEFAULT_VALIDATION_SEEDS` and :data:`DEFAULT_TEST_SEEDS`.

    Raises:
        ValueError: an unknown algorithm or preset, a ``training`` setting of another
            algorithm or preset, or an invalid number.
    """

    scenario: str
    algo: str = "ppo"
    hp: str = "fast"
    timesteps: int = None  # type: ignore[assignment]  # None: the preset's
    seed: int = 0
    eval_freq: int = 10_000
    checkpoint_freq: int = 50_000
    tensorboard: bool = False
    torch_threads: int = 1
    env: EnvConfig = field(default_factory=EnvConfig)
    training: TrainingPreset = None  # type: ignore[assignment]  # None: resolved from algo, hp
    policy: str = "central"
    validation_seeds: tuple[int, ...] = ()
    test_seeds: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("validation_seeds", "test_seeds"):
            object.__setattr__(self, name, _seeds(name, getattr(self, name)))
        if (self.validation_seeds or self.test_seeds) and self.env.days is None:
            raise ValueError("validation_seeds and test_seeds name days of env.days; without "
                             "env days every episode is the nominal day")
        both = sorted(set(self.validation_seeds) & set(self.test_seeds))
        if both:
            raise ValueError(f"test_seeds must be held out: {both} are validation seeds too")
        if self.policy not in POLICY_KINDS:
            raise ValueError(f"unknown policy kind {self.policy!r} (choose central or shared)")
        if self.training is None:
            object.__setattr__(self, "training", preset(self.algo, self.hp))  # validates both
        elif (self.training.algo, self.training.name) != (self.algo, self.hp):
            raise ValueError(
                f"training holds the {self.training.algo}/{self.training.name} preset's "
                f"settings but the config says algo={self.algo!r}, hp={self.hp!r}"
            )
        if self.timesteps is None and self.algo == "twin":
            per = twin_steps_per_iteration(self.scenario, self.env, self.policy)
            object.__setattr__(self, "timesteps", self.training.params.iterations * per)
        if self.timesteps is None:
            object.__setattr__(self, "timesteps", self.training.timesteps)
        for name in ("timesteps", "torch_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.training.timesteps != self.timesteps:
            # One number of steps: the run's (the preset's is only the default of create).
            object.__setattr__(self, "training", replace(self.training, timesteps=self.timesteps))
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
        lr_schedule: Literal["constant", "linear"] | None = None, policy: str = "central",
        **kwargs: Any,
    ) -> TrainConfig:
        """A config from a preset, with ``timesteps``, ``n_envs`` and the learning-rate
        schedule defaulting to the preset's. For ``policy="shared"`` the default ``n_envs`` is
        the number of episodes whose agents give about the preset's number of rows
        (:func:`shared_episodes`: ceil(preset n_envs / agents), at least
        :data:`SHARED_MIN_EPISODES`), a ``fast`` PPO run takes :data:`SHARED_N_STEPS`
        steps per row between updates and starts at :data:`SHARED_INITIAL_ACTION`, and
        a shared PPO run's ``eval_freq`` defaults to one rollout (rows x steps per row)."""
        tp = preset(algo, hp)
        env = kwargs.get("env", EnvConfig())
        if algo == "twin":
            if n_envs not in (None, 1):
                raise ValueError("the twin policy gradient takes one nominal episode per "
                                 f"gradient step (n_envs 1), not {n_envs}")
            if lr_schedule is not None:
                tp = replace(tp, params=replace(tp.params, lr_schedule=lr_schedule))
            per_step = twin_steps_per_iteration(scenario, env, policy)
            kwargs.setdefault("eval_freq", per_step)  # every step: best_model.zip is the best
            if timesteps is None:
                timesteps = tp.params.iterations * per_step  # type: ignore[union-attr]
            if env.days is not None:
                kwargs.setdefault("validation_seeds", DEFAULT_VALIDATION_SEEDS)
                kwargs.setdefault("test_seeds", DEFAULT_TEST_SEEDS)
            return cls(scenario=str(scenario), algo=algo, hp=hp, timesteps=int(timesteps),
                       training=replace(tp, timesteps=int(timesteps)), policy=policy, **kwargs)
        # Rows one episode gives: its agents for a shared policy (the scenario is compiled once).
        agents = _agents(scenario, env) if policy == "shared" else 1
        if policy == "shared" and n_envs is None:
            n_envs = shared_episodes(scenario, env, tp.n_envs, agents)
        if policy == "shared" and hp == "fast" and isinstance(tp.params, PPOHyperParams):
            tp = replace(tp, params=replace(tp.params, n_steps=SHARED_N_STEPS,
                                            initial_action=SHARED_INITIAL_ACTION))
        if lr_schedule is not None:
            tp = replace(tp, params=replace(tp.params, lr_schedule=lr_schedule))
        if n_envs is not None:
            tp = replace(tp, n_envs=int(n_envs))
            p = tp.params
            # Rows per step: environments, or episodes x agents for a shared policy.
            rows = tp.n_envs * agents
            if isinstance(p, PPOHyperParams) and p.batch_size > p.n_steps * rows:
                # Fewer rows than the preset's: one minibatch per rollout at most.
                tp = replace(tp, params=replace(p, batch_size=p.n_steps * rows))
        if env.days is not None:
            kwargs.setdefault("validation_seeds", DEFAULT_VALIDATION_SEEDS)
            kwargs.setdefault("test_seeds", DEFAULT_TEST_SEEDS)
        if policy == "shared" and isinstance(tp.params, PPOHyperParams) and (
                "eval_freq" not in kwargs):
            # Evaluate after every rollout, so best_model.zip is the best policy the run passed
            # through (one nominal episode per update).
            kwargs["eval_freq"] = tp.params.rollout_steps(tp.n_envs * agents)
        return cls(scenario=str(scenario), algo=algo, hp=hp,
                   timesteps=int(timesteps if timesteps is not None else tp.timesteps),
                   training=tp, policy=policy, **kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The ``config.json`` document; ``timesteps`` appears once, at the top level (the
        ``training`` entry leaves out the preset's default)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["env"] = self.env.to_dict()
        d["training"] = {k: v for k, v in self.training.to_dict().items() if k != "timesteps"}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict` (the keys a run derives, ``observation_size`` and a
        shared run's ``agent_features``, are skipped, the latter once checked against this
        version's :data:`headway.envs.agents.AGENT_FEATURES`; a config without ``policy`` is a central one; an older config's
        ``training.timesteps`` gives way to the run's ``timesteps``)."""
        features = d.get("agent_features")
        if features is not None and tuple(features) != AGENT_FEATURES:
            raise ValueError("the run's agents observed other entries than this version's "
                             f"(agent_features {features}, not {list(AGENT_FEATURES)}); "
                             "start a new run")
        d = {k: v for k, v in d.items() if k not in _DERIVED_KEYS}
        d["env"] = EnvConfig.from_dict(d.get("env", {}))
        d["training"] = TrainingPreset.from_dict(
            {"timesteps": d.get("timesteps", 1), **d["training"]})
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


