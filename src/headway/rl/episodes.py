"""One deterministic episode of a policy, through the environments' batched code path: the
evaluation of a training run (:mod:`headway.rl.run`) and the episode the twin policy gradient
plays (:mod:`headway.rl.twin_learning`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from headway.core.arrays.days import Day
from headway.core.arrays.params import Params
from headway.envs.agents import AgentBatch
from headway.envs.batch import HeadwayBatch
from headway.envs.config import EnvConfig

__all__ = ["EvalResult", "evaluate_policy", "mean_result"]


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
    kind: str = "central", day: tuple[Params, Day] | None = None,
) -> EvalResult:
    """Run ``act`` for one episode of the nominal scenario (no randomisation), or of ``day`` (a day
    of ``config.days``, :meth:`headway.core.arrays.days.DayVariation.seeded`), through the same
    batched code path as the environments: observations (1, D) -> actions (1, A) for a central
    policy, (A, F) agent observations -> (A, 1) actions for a shared one (the return is then the
    mean over agents). The observation bounds are the training environment's."""
    fixed = replace(config, demand_scale_range=None, vehicles_scale_range=None)
    shared = kind == "shared"
    batch = AgentBatch(params, fixed, 1) if shared else HeadwayBatch(params, fixed, 1)
    obs, _ = batch.reset([0], [np.random.default_rng(0)], [day])
    total = 0.0
    heads = []
    while True:
        if shared:
            action = act(obs[0]).reshape(1, -1)
        else:
            action = act(obs)
        obs, reward, terminated, infos = batch.step(action)
        total += float(np.mean(reward[0]))
        heads.append(infos[0]["headway_m"])
        if terminated[0]:
            break
    return EvalResult(
        ttt_veh_h=infos[0]["ttt_veh_h"], density_sum=infos[0]["density_sum"],
        episode_return=total, headway_m=np.array(heads),
    )


def mean_result(results: list[EvalResult]) -> EvalResult:
    """The mean of episodes' results (the first one's headways)."""
    if len(results) == 1:
        return results[0]
    return EvalResult(
        ttt_veh_h=float(np.mean([r.ttt_veh_h for r in results])),
        density_sum=float(np.mean([r.density_sum for r in results])),
        episode_return=float(np.mean([r.episode_return for r in results])),
        headway_m=results[0].headway_m)
