"""A batched Stable-Baselines3 ``VecEnv``: N episodes advanced by one batched dynamics call
per time step (no Python loop over environments).

Semantics are those of SB3's ``DummyVecEnv`` over N :class:`headway.envs.gym_env.HeadwayEnv`: the same
observations, rewards (float32), dones and infos, step for step; a finished episode is reset at
once, its last observation is kept in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]`` is ``False`` (episodes end at the horizon, they are never
truncated). ``seed(s)`` seeds member i with ``s + i`` at the next ``reset()``; without a seed a
member keeps its generator (or draws one from OS entropy), exactly as ``gymnasium.Env.reset``.

:class:`AgentVecEnv` is the vector env of the shared per-link policy: every row is one agent of
one episode (rows = episodes x agents, row ``e * A + a`` is agent a of episode e), all advanced
by one batched call per time step (:class:`headway.envs.agents.AgentBatch`).

Imports Stable-Baselines3: import this module only where SB3 is wanted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import resolve_scenario
from headway.core.scenarios.scenario import Scenario
from headway.envs.agents import N_AGENT_FEATURES, AgentBatch
from headway.envs.batch import HeadwayBatch
from headway.envs.config import EnvConfig, env_config
from headway.envs.spaces import action_space, observation_space

__all__ = ["AgentVecEnv", "HeadwayVecEnv", "make_vec_env"]


class _SharedVecEnv(VecEnv):
    """What the batched vector envs share: member generators, and attributes and methods that
    act on this one object (the members share the scenario and the options)."""

    _rngs: list[np.random.Generator | None]
    _actions: np.ndarray | None
    batch: HeadwayBatch | AgentBatch

    def _rng(self, i: int, seed: int | None) -> np.random.Generator:
        if seed is not None:
            self._rngs[i], _ = seeding.np_random(seed)
        elif self._rngs[i] is None:
            self._rngs[i], _ = seeding.np_random(None)
        rng = self._rngs[i]
        assert rng is not None
        return rng

    def _check_no_options(self) -> None:
        for i, opt in enumerate(self._options):
            if opt:
                raise ValueError(f"reset options are not supported (member {i}: {sorted(opt)})")

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def close(self) -> None:
        """Nothing to release."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of this (shared) environment, once per index."""
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute; only all members at once (they share it)."""
        if len(list(self._get_indices(indices))) != self.num_envs:
            raise ValueError(f"{type(self).__name__} members share their attributes: set them "
                             "for all")
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of this environment once per index."""
        fn = getattr(self, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """Members are never wrapped by gymnasium wrappers."""
        return [False for _ in self._get_indices(indices)]

    # -------------------------------------------------------------------- checkpoints

    def get_snapshot(self) -> dict[str, Any]:
        """Picklable copy of the evolving state: the batched episodes and their generators."""
        return {"batch": self.batch.get_snapshot(),
                "rngs": [None if r is None else r.bit_generator.state for r in self._rngs]}

    def set_snapshot(self, snap: dict[str, Any]) -> None:
        """Restore a :meth:`get_snapshot` result."""
        self.batch.set_snapshot(snap["batch"])
        rngs: list[np.random.Generator | None] = []
        for st in snap["rngs"]:
            if st is None:
                rngs.append(None)
            else:
                g, _ = seeding.np_random(0)
                g.bit_generator.state = st
                rngs.append(g)
        self._rngs = rngs


class HeadwayVecEnv(_SharedVecEnv):
    """N headway-control episodes in one batched state.

    Args:
        scenario: built-in name, TOML path or :class:`Scenario`.
        n_envs: N, the number of episodes run side by side.
        config, options: the environment options, as for
            :class:`headway.envs.gym_env.HeadwayEnv`.

    ``get_attr``/``set_attr`` act on this object's attributes (the N members share the
    scenario and the options); ``env_method`` calls a method of this object once per index.
    """

    batch: HeadwayBatch

    def __init__(
        self,
        scenario: str | Path | Scenario = "braess-paper",
        n_envs: int = 8,
        *,
        config: EnvConfig | None = None,
        **options: Any,
    ) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        config = env_config(config, options)
        self.scenario = resolve_scenario(scenario)
        self.config = config
        self.params = make_params(self.scenario)
        self.batch = HeadwayBatch(self.params, config, int(n_envs))
        self.render_mode: str | None = None
        self._rngs: list[np.random.Generator | None] = [None] * int(n_envs)
        self._actions: np.ndarray | None = None
        super().__init__(
            int(n_envs), observation_space(self.params, config), action_space(self.params, config)
        )
        self.metadata = {"render_modes": []}

    # -------------------------------------------------------------------- VecEnv API

    def reset(self) -> VecEnvObs:
        """Reset every member (with the seeds set by :meth:`seed`, used once)."""
        self._check_no_options()
        rngs = [self._rng(i, s) for i, s in enumerate(self._seeds)]
        obs, infos = self.batch.reset(np.arange(self.num_envs), rngs)
        self.reset_infos = infos
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_async() must be called before step_wait()")
        actions, self._actions = self._actions, None
        if self.batch.state is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, infos = self.batch.step(actions)
        dones = terminated.copy()
        for i in range(self.num_envs):
            infos[i]["TimeLimit.truncated"] = False
        done_idx = np.nonzero(dones)[0]
        if done_idx.size:
            for i in done_idx.tolist():
                infos[i]["terminal_observation"] = obs[i].copy()
            new_obs, reset_infos = self.batch.reset(
                done_idx, [self._rng(int(i), None) for i in done_idx]
            )
            obs[done_idx] = new_obs
            for j, i in enumerate(done_idx.tolist()):
                self.reset_infos[i] = reset_infos[j]
        return obs, reward.astype(np.float32), dones, infos


class AgentVecEnv(_SharedVecEnv):
    """The shared policy's vector env: rows = E episodes x A agents of one scenario.

    Row ``e * A + a`` is agent a (the a-th controlled link) of episode e; its observation is the
    agent's (F,) observation (:mod:`headway.envs.agents`), its action the (1,) action of its
    link, its reward the agent's. All rows of an episode end together at the horizon; the
    episode is then reset at once (DummyVecEnv's semantics per row:
    ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"] = False``). Each
    row's info is a copy of its episode's, with ``link`` (the link id) added. ``seed(s)`` gives
    episode e the seed ``s + e * A`` (its first row's) at the next ``reset()``.

    Args:
        scenario: built-in name, TOML path or :class:`Scenario`.
        n_episodes: E, the episodes run side by side.
        config, options: the environment options (``agent_reward`` picks the reward).
    """

    batch: AgentBatch

    def __init__(self, scenario: str | Path | Scenario = "braess-paper", n_episodes: int = 8,
                 *, config: EnvConfig | None = None, **options: Any) -> None:
        if isinstance(n_episodes, bool) or not isinstance(n_episodes, int | np.integer) \
                or n_episodes < 1:
            raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
        self.config = env_config(config, options)
        self.scenario = resolve_scenario(scenario)
        self.params = make_params(self.scenario)
        self.batch = AgentBatch(self.params, self.config, int(n_episodes))
        self.n_episodes = int(n_episodes)
        self.n_agents = self.batch.n_agents
        self.render_mode: str | None = None
        self._rngs = [None] * self.n_episodes
        self._actions: np.ndarray | None = None
        high = self.batch.layout.obs_high.copy()
        super().__init__(self.n_episodes * self.n_agents,
                         gym.spaces.Box(0.0, high, (N_AGENT_FEATURES,), dtype=np.float32),
                         gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32))
        self.metadata = {"render_modes": []}
        self._links = [a[len("link_"):] for a in self.batch.layout.agent_ids]

    def reset(self) -> VecEnvObs:
        """Reset every episode (with the seeds set by :meth:`seed`, used once)."""
        self._check_no_options()
        A = self.n_agents
        rngs = [self._rng(e, self._seeds[e * A]) for e in range(self.n_episodes)]
        obs, infos = self.batch.reset(np.arange(self.n_episodes), rngs)
        self.reset_infos = self._row_infos(infos, False)
        self._reset_seeds()
        self._reset_options()
        return obs.reshape(self.num_envs, N_AGENT_FEATURES)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_async() must be called before step_wait()")
        actions, self._actions = self._actions, None
        if self.batch.core.state is None:
            raise RuntimeError("call reset() before step()")
        if actions.size != self.num_envs:
            raise ValueError(f"actions have shape {actions.shape}; expected ({self.num_envs}, 1)")
        E, A, F = self.n_episodes, self.n_agents, N_AGENT_FEATURES
        obs, reward, terminated, ep_infos = self.batch.step(actions.reshape(E, A))
        infos = self._row_infos(ep_infos, True)
        done_eps = np.flatnonzero(terminated)
        if done_eps.size:
            for e in done_eps.tolist():
                for a in range(A):
                    infos[e * A + a]["terminal_observation"] = obs[e, a].copy()
            new_obs, reset_infos = self.batch.reset(
                done_eps, [self._rng(int(e), None) for e in done_eps])
            obs[done_eps] = new_obs
            rows = self._row_infos(reset_infos, False)
            for j, e in enumerate(done_eps.tolist()):
                self.reset_infos[e * A:(e + 1) * A] = rows[j * A:(j + 1) * A]
        dones = np.repeat(terminated, A)
        return (obs.reshape(E * A, F), reward.reshape(E * A).astype(np.float32), dones, infos)

    def _row_infos(self, episode_infos: list[dict[str, Any]], stepped: bool
                   ) -> list[dict[str, Any]]:
        extra = {"TimeLimit.truncated": False} if stepped else {}
        return [dict(info, link=link, **extra) for info in episode_infos for link in self._links]



def make_vec_env(
    scenario: str | Path | Scenario, n_envs: int = 8, seed: int | None = None, **options: Any
) -> HeadwayVecEnv:
    """A :class:`HeadwayVecEnv`, seeded with ``seed + i`` per member when ``seed`` is given
    (takes effect at the first ``reset()``)."""
    env = HeadwayVecEnv(scenario, n_envs, **options)
    if seed is not None:
        env.seed(seed)
    return env
