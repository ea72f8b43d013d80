"""The Gymnasium environment of AV-headway control (paper section "Learning to adjust the
headway"; docs/control.md): a thin adapter over :class:`headway.envs.batch.HeadwayBatch`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import resolve_scenario
from headway.core.scenarios.scenario import Scenario
from headway.envs.batch import HeadwayBatch
from headway.envs.config import EnvConfig, env_config
from headway.envs.spaces import action_space, observation_space

__all__ = ["HeadwayEnv", "make_env"]


class HeadwayEnv(gym.Env[np.ndarray, np.ndarray]):
    """One episode of AV-headway control (module doc: observation, action, reward, info).

    Args:
        scenario: a built-in scenario name, a TOML path or a :class:`Scenario`.
        config: the environment options as an :class:`EnvConfig`, or
        options: the same as keywords (``reward``, ``controlled_links``,
            ``demand_scale_range``, ``vehicles_scale_range``, ``reward_scale``).
        render_mode: must be ``None`` (no rendering; use :mod:`headway.viz.plots`).

    ``info`` of ``reset`` and ``step``: ``ttt_veh_h`` (TTT so far [veh·h]), ``density_sum``
    (eq. 8 so far [veh/m]), ``interval_ttt_veh_h``, ``vehicles_queued``, ``vehicles_in_network``
    [veh], ``headway_m`` ((L,) AV headway applied over the interval [m]), ``action_clipped``
    (components clipped in this step), ``action_clipped_total`` (in this episode), ``step``
    (dynamics step index), ``demand_scale``, ``vehicles_scale``.

    The episode terminates (``terminated=True``) when the horizon is reached; it never
    truncates. Time remaining is part of the observation, so the problem is Markov.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        scenario: str | Path | Scenario = "braess-paper",
        *,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.render_mode = render_mode
        self.scenario = resolve_scenario(scenario)
        self.config = env_config(config, options)
        self.params = make_params(self.scenario)
        self._batch = HeadwayBatch(self.params, self.config, 1)
        self.observation_space = observation_space(self.params, self.config)
        self.action_space = action_space(self.params, self.config)
        self._done = True

    @property
    def batch(self) -> HeadwayBatch:
        """The underlying one-member batch."""
        return self._batch

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode. ``seed`` reseeds the episode generator (used only when
        randomisation is on); ``options`` is accepted and must be empty or None."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset options are not supported, got {sorted(options)}")
        obs, infos = self._batch.reset([0], [self.np_random])
        self._done = False
        return obs[0], infos[0]

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the headways given by ``action`` for one decision interval."""
        if self._done:
            raise RuntimeError("the episode is over (or not started): call reset()")
        obs, reward, terminated, infos = self._batch.step(np.asarray(action)[None])
        self._done = bool(terminated[0])
        return obs[0], float(reward[0]), bool(terminated[0]), False, infos[0]


def make_env(scenario_or_path: str | Path | Scenario, **options: Any) -> HeadwayEnv:
    """A :class:`HeadwayEnv` for any scenario (built-in name, TOML path or object).

    ``options`` are the keyword arguments of :class:`HeadwayEnv` (``config=`` or the
    :class:`EnvConfig` fields).
    """
    return HeadwayEnv(scenario_or_path, **options)

