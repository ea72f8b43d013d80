"""Gymnasium registration of the built-in environments (done on ``import headway``), and the
factory of the PettingZoo environment (which imports PettingZoo only when called)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym

from headway.core.scenarios.scenario import Scenario

if TYPE_CHECKING:
    from headway.envs.parallel_env import HeadwayParallelEnv

__all__ = ["ENV_IDS", "make_parallel_env", "register_envs"]

#: Registered environment ids and their built-in scenario.
ENV_IDS: dict[str, str] = {
    "headway/Braess-v0": "braess-paper",
    "headway/Braess8-v0": "braess8-paper",
    "headway/TwoRoute-v0": "two-route",
    "headway/BraessHighway-v0": "braess-highway",
}


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (idempotent: existing ids are left alone)."""
    for env_id, name in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="headway.envs.gym_env:HeadwayEnv",
                         kwargs={"scenario": name})


def make_parallel_env(scenario: str | Path | Scenario = "braess-paper",
                      **options: Any) -> HeadwayParallelEnv:
    """A PettingZoo ``ParallelEnv`` with one agent per controlled link
    (:class:`headway.envs.parallel_env.HeadwayParallelEnv`; needs ``pettingzoo``, the ``rl``
    extra). ``options``: ``reward="global"|"local"``, ``config=`` or the other
    :class:`~headway.envs.config.EnvConfig` fields."""
    from headway.envs.parallel_env import HeadwayParallelEnv

    return HeadwayParallelEnv(scenario, **options)
