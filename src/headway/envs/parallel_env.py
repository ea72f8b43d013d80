"""The PettingZoo ``ParallelEnv`` of per-link AV-headway control: one agent per controlled link
(observation, action and rewards in :mod:`headway.envs.agents`; docs/control-agents.md). A thin
adapter over :class:`headway.envs.agents.AgentBatch` with one episode: all agents act in one
batched call. Imports PettingZoo (the ``rl`` extra); make it with :func:`headway.make_parallel_env`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import resolve_scenario
from headway.core.scenarios.scenario import Scenario
from headway.envs.agents import AGENT_FEATURES, AgentBatch, agent_layout
from headway.envs.config import AGENT_REWARDS, EnvConfig, env_config
from headway.envs.spaces import observation_space

__all__ = ["HeadwayParallelEnv"]


class HeadwayParallelEnv(ParallelEnv[str, np.ndarray, np.ndarray]):  # type: ignore[misc]
    """One episode of per-link headway control with one agent per controlled link.

    Agents are named ``link_<id>`` in the order of the controlled links. Every agent observes
    ``Box(0, high, (F,), float32)`` (F = 16, :data:`headway.envs.agents.AGENT_FEATURES`) and acts
    ``Box(-1, 1, (1,), float32)``. All agents terminate together at the horizon (never
    truncated). ``state()`` is the single-agent observation of the whole network
    (:func:`headway.envs.spaces.observe`), for centralised critics.

    Args:
        scenario: built-in name, TOML path or :class:`Scenario`.
        reward: ``"global"`` (default: the interval's scaled −TTT, shared) or ``"local"``
            (vehicle-hours on the link and its neighbours, scaled); sets
            ``EnvConfig.agent_reward``.
        config: the environment options as an :class:`EnvConfig` (then ``reward`` must not be
            given), or
        options: the other :class:`EnvConfig` fields as keywords.
        render_mode: must be None.
    """

    metadata: dict[str, Any] = {"name": "headway_parallel_v0", "render_modes": []}

    def __init__(self, scenario: str | Path | Scenario = "braess-paper", *,
                 reward: str | None = None, config: EnvConfig | None = None,
                 render_mode: str | None = None, **options: Any) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        if reward is not None:
            if reward not in AGENT_REWARDS:
                raise ValueError(f"reward must be 'global' or 'local', got {reward!r}")
            if config is not None:
                raise TypeError("give config= or reward=, not both")
            options["agent_reward"] = reward
        if "reward" in options:
            raise TypeError("the per-agent reward is reward='global'|'local'; the global cost "
                            "(ttt or density_sum) is set through config=EnvConfig(reward=...)")
        self.render_mode = render_mode
        self.scenario = resolve_scenario(scenario)
        self.config = env_config(config, options)
        self.params = make_params(self.scenario)
        self.batch = AgentBatch(self.params, self.config, 1)
        lay = agent_layout(self.params, self.config)
        self.possible_agents: list[str] = list(lay.agent_ids)
        self.agents: list[str] = []
        obs_space = spaces.Box(0.0, lay.obs_high.copy(), dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        # One space object per agent, returned as it is each time (PettingZoo's API test).
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = observation_space(self.params, self.config)
        self._rng: np.random.Generator | None = None

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the observation entries."""
        return AGENT_FEATURES

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` reseeds the episode generator (used only when
        randomisation is on). ``options`` are accepted and ignored (PettingZoo's API passes
        them through)."""
        if seed is not None or self._rng is None:
            self._rng, _ = seeding.np_random(seed)
        obs, infos = self.batch.reset([0], [self._rng])
        self.agents = list(self.possible_agents)
        return self._per_agent(obs[0]), self._infos(infos[0])

    def step(self, actions: dict[str, np.ndarray]) -> tuple[
            dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool],
            dict[str, dict[str, Any]]]:
        """Every live agent's headway for one decision interval.

        Raises:
            ValueError: an agent's action is missing, or an action is NaN, inf or misshapen.
            RuntimeError: the episode is over (or not started).
        """
        if not self.agents:
            raise RuntimeError("the episode is over (or not started): call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for agents {missing}")
        for a in self.agents:
            if np.size(actions[a]) != 1:
                raise ValueError(f"agent {a}: action has shape {np.shape(actions[a])}; "
                                 "expected (1,)")
        row = np.array([np.asarray(actions[a], dtype=float).reshape(-1)[0] for a in self.agents])
        obs, rewards, terminated, infos = self.batch.step(row[None])
        done = bool(terminated[0])
        out = (self._per_agent(obs[0]),
               {a: float(r) for a, r in zip(self.agents, rewards[0], strict=True)},
               dict.fromkeys(self.agents, done), dict.fromkeys(self.agents, False),
               self._infos(infos[0]))
        if done:
            self.agents = []
        return out

    def state(self) -> np.ndarray:
        """The whole network's observation (single-agent layout), shape ``state_space.shape``."""
        if self.batch.core.state is None:
            raise RuntimeError("call reset() first")
        return self.batch.core.observe(np.arange(1))[0]  # with the episode's day

    def render(self) -> None:
        """No rendering (use :mod:`headway.viz`)."""

    def close(self) -> None:
        """Nothing to release."""

    def _per_agent(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def _infos(self, info: dict[str, Any]) -> dict[str, dict[str, Any]]:
        return {a: dict(info, link=a[len("link_"):]) for a in self.possible_agents}
