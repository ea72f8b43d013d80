"""Options of the control problem that do not belong to the scenario: :class:`EnvConfig`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

from headway.core.arrays.days import DayVariation, day_variation
from headway.core.files import json_ready

__all__ = ["AGENT_REWARDS", "AgentReward", "EnvConfig", "RewardKind", "env_config"]

RewardKind = Literal["ttt", "density_sum"]
AgentReward = Literal["global", "local"]
#: Rewards of the per-link agents (:mod:`headway.envs.agents`).
AGENT_REWARDS: tuple[str, ...] = ("global", "local")


def _range(name: str, value: Sequence[float] | None) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0.0 or hi < lo:
        raise ValueError(f"{name} must satisfy 0 < low <= high < inf, got ({lo}, {hi})")
    return (lo, hi)


@dataclass(frozen=True)
class EnvConfig:
    """Options of the control problem that do not belong to the scenario.

    Attributes:
        reward: ``"ttt"`` (TTT over the interval incl. origin queues [veh·s]) or
            ``"density_sum"`` (paper eq. 8: sum over steps and links of link density [veh/m]).
        controlled_links: ids of the links the agent controls, in action order; ``None`` means
            every link the scenario marks controllable, in scenario order.
        demand_scale_range: if set, each episode's demand profile is multiplied by a factor
            drawn uniformly from ``(low, high)`` [dimensionless] with the episode's seeded
            generator; ``None`` (default) keeps the nominal demand.
        vehicles_scale_range: the same for the initial vehicles on every link.
        reward_scale: the scale c of the reward [veh·s or veh/m per decision]; ``None``
            (default) uses the uniform-headway cost per decision on the nominal scenario.
        agent_reward: the reward of each per-link agent of the multi-agent environments
            (:mod:`headway.envs.agents`): ``"global"`` (default: every agent gets the reward
            above) or ``"local"`` (the vehicle-hours on the agent's link and its neighbours,
            scaled). The single-agent environments ignore it.
        days: if set, every reset draws a day (:class:`headway.core.arrays.days.DayVariation`:
            demand per origin, the peak shifted) with the episode's seeded generator, after
            the two scales above; ``None`` (default) keeps the nominal day, bit for bit. A
            mapping of its fields is accepted (``{"origin_scale": [0.8, 1.2],
            "peak_shift_s": [-900, 900]}``; ``{}`` gives its documented defaults).
    """

    reward: RewardKind = "ttt"
    controlled_links: tuple[str, ...] | None = None
    demand_scale_range: tuple[float, float] | None = None
    vehicles_scale_range: tuple[float, float] | None = None
    reward_scale: float | None = None
    agent_reward: AgentReward = "global"
    days: DayVariation | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "days", day_variation(self.days))
        if self.reward not in ("ttt", "density_sum"):
            raise ValueError(f"reward must be 'ttt' or 'density_sum', got {self.reward!r}")
        if self.agent_reward not in AGENT_REWARDS:
            raise ValueError(f"agent_reward must be 'global' or 'local', got {self.agent_reward!r}")
        if self.controlled_links is not None:
            if isinstance(self.controlled_links, str):
                raise ValueError("controlled_links must be a sequence of link ids, not a string")
            links = tuple(str(x) for x in self.controlled_links)
            if not links:
                raise ValueError("controlled_links must name at least one link")
            if len(set(links)) != len(links):
                raise ValueError(f"controlled_links has duplicates: {links}")
            object.__setattr__(self, "controlled_links", links)
        object.__setattr__(
            self, "demand_scale_range", _range("demand_scale_range", self.demand_scale_range)
        )
        object.__setattr__(
            self, "vehicles_scale_range", _range("vehicles_scale_range", self.vehicles_scale_range)
        )
        if self.reward_scale is not None:
            c = float(self.reward_scale)
            if not math.isfinite(c) or c <= 0.0:
                raise ValueError(f"reward_scale must be a positive number, got {self.reward_scale}")
            object.__setattr__(self, "reward_scale", c)

    def nominal(self) -> EnvConfig:
        """The same config without randomisation (for evaluation on the nominal scenario)."""
        return replace(self, demand_scale_range=None, vehicles_scale_range=None, days=None)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        return json_ready(asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown env options: {sorted(unknown)}")
        return cls(**data)


def env_config(config: EnvConfig | None = None, options: dict[str, Any] | None = None) -> EnvConfig:
    """The environment options: ``config``, or an :class:`EnvConfig` built from ``options``
    (its field names as keywords; sequences are accepted where it holds tuples). The one
    keyword-to-config conversion of the environments.

    Raises:
        TypeError: an unknown option, or both a config and options.
        ValueError: an invalid option value.
    """
    if config is not None:
        if options:
            raise TypeError(f"give config= or the options {sorted(options)}, not both")
        if not isinstance(config, EnvConfig):
            raise TypeError(f"config must be an EnvConfig, got {type(config).__name__}")
        return config
    unknown = sorted(set(options or {}) - set(EnvConfig.__dataclass_fields__))
    if unknown:
        raise TypeError(f"unknown environment options {unknown} (known: "
                        f"{', '.join(EnvConfig.__dataclass_fields__)})")
    return EnvConfig(**(options or {}))
