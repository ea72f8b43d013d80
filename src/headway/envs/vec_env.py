"""A batched Stable-Baselines3 ``VecEnv``: N episodes advanced by one batched dynamics call
per time step (no Python loop over environments).

Semantics are those of SB3's ``DummyVecEnv`` over N :class:`headway.envs.gym_env.HeadwayEnv`: the same
observations, rewards (float32), dones and infos, step for step; a finished episode is reset at
once, its last observation is kept in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]`` is ``False`` (episodes end at the horizon, they are never
truncated). ``seed(s)`` seeds member i with ``s + i`` at the next ``reset()``; without a seed a
member keeps its generator (or draws one from OS entropy), exactly as ``gymnasium.Env.reset``.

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

from headway.core.params import make_params
from headway.core.parse import resolve_scenario
from headway.core.scenario import Scenario
from headway.envs.batch import HeadwayBatch
from headway.envs.config import EnvConfig, env_config
from headway.envs.spaces import action_space, observation_space

__all__ = ["HeadwayVecEnv", "make_vec_env"]


class HeadwayVecEnv(VecEnv):
    """N headway-control episodes in one batched state.

    Args:
        scenario: built-in name, TOML path or :class:`Scenario`.
        n_envs: N, the number of episodes run side by side.
        config, options: the environment options, as for
            :class:`headway.envs.gym_env.HeadwayEnv`.

    ``get_attr``/``set_attr`` act on this object's attributes (the N members share the
    scenario and the options); ``env_method`` calls a method of this object once per index.
    """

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

    # -------------------------------------------------------------------- seeding helpers

    def _rng(self, i: int, seed: int | None) -> np.random.Generator:
        if seed is not None:
            self._rngs[i], _ = seeding.np_random(seed)
        elif self._rngs[i] is None:
            self._rngs[i], _ = seeding.np_random(None)
        rng = self._rngs[i]
        assert rng is not None
        return rng

    # -------------------------------------------------------------------- VecEnv API

    def reset(self) -> VecEnvObs:
        """Reset every member (with the seeds set by :meth:`seed`, used once)."""
        for i, opt in enumerate(self._options):
            if opt:
                raise ValueError(f"reset options are not supported (member {i}: {sorted(opt)})")
        rngs = [self._rng(i, s) for i, s in enumerate(self._seeds)]
        obs, infos = self.batch.reset(np.arange(self.num_envs), rngs)
        self.reset_infos = infos
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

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

    def close(self) -> None:
        """Nothing to release."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of this (shared) environment, once per index."""
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute; only all members at once (they share it)."""
        if len(list(self._get_indices(indices))) != self.num_envs:
            raise ValueError("HeadwayVecEnv members share their attributes: set them for all")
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
        """Picklable copy of the evolving state: batch state and member generators."""
        return {
            "batch": self.batch.get_snapshot(),
            "rngs": [None if r is None else r.bit_generator.state for r in self._rngs],
        }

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


def make_vec_env(
    scenario: str | Path | Scenario, n_envs: int = 8, seed: int | None = None, **options: Any
) -> HeadwayVecEnv:
    """A :class:`HeadwayVecEnv`, seeded with ``seed + i`` per member when ``seed`` is given
    (takes effect at the first ``reset()``)."""
    env = HeadwayVecEnv(scenario, n_envs, **options)
    if seed is not None:
        env.seed(seed)
    return env
