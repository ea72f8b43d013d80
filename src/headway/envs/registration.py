"""Gymnasium registration of the built-in environments (done on ``import headway``)."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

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
