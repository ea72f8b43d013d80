"""Gymnasium environments: AV-headway control of a mixed-autonomy network (paper section
"Learning to adjust the headway", DESIGN §2).

The environment is a thin adapter over :func:`headway.dynamics.step`. One decision (one
``env.step``) holds the chosen AV headways for ``control_interval_steps`` dynamics steps.

Observation (float32, shape ``(2 L + 1 + W,)``, all in ``[0, 1]`` except the demand entries,
which reach ``max(1, demand_scale_range[1])``):

* ``N^a_l / (d_l n̄_l)`` for every link l: AV vehicles on the link over the link's jam storage
  (AV density over jam density, dimensionless), L entries;
* ``N^h_l / (d_l n̄_l)``: the same for human-driven vehicles, L entries;
* ``(T - t) / T``: the fraction of the horizon remaining, 1 entry;
* ``d_w(t) s / max_t d_w(t)``: current demand of every OD pair w (times the episode's demand
  scale s) over the OD's nominal peak demand, W entries.

Action: ``Box(-1, 1, (A,))``, one entry per controlled link, mapped affinely to the link's
bounds, ``β^a_l = β_min + (a + 1) (β_max - β_min) / 2`` [m]. Links that are not controlled
keep the human headway (``β^a_l = β^h_l``, the paper's "uniform" baseline). Out-of-range
values are clipped and counted in ``info["action_clipped"]``; NaN or inf raises ``ValueError``.

Reward (paper eq. 8, restricted to one decision interval and scaled):

    r_k = -(1 / c) Σ_{t in interval k} cost(t),

with ``cost(t)`` either the TTT accrued in the step, ``(Σ_l N_l(t) + queued(t)) dt`` [veh·s]
(``reward="ttt"``, the default), or the paper's density sum ``Σ_l n_l(t)`` [veh/m]
(``reward="density_sum"``, eq. 8 literally). The scale ``c`` defaults to the cost of one
decision interval under the uniform headway on the nominal scenario (episode cost / number of
decisions), so a uniform-headway episode returns ``-n_decisions`` and every reward is O(1).

The single environment :class:`HeadwayEnv` and the batched SB3 vector environment
(:class:`headway.vec_env.HeadwayVecEnv`) share one code path, :class:`HeadwayBatch`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from headway.core.dynamics import advance, initial_state
from headway.core.network import Network, readonly_array
from headway.core.params import Params, make_params
from headway.core.parse import load_scenario
from headway.core.scenario import Scenario
from headway.core.state import State, StepOutput

RewardKind = Literal["ttt", "density_sum"]

__all__ = [
    "ENV_IDS",
    "EnvConfig",
    "HeadwayBatch",
    "HeadwayEnv",
    "action_space",
    "action_to_headway",
    "advance_interval",
    "clip_action",
    "headway_to_action",
    "make_env",
    "num_decisions",
    "observation_space",
    "observe",
    "reference_cost",
    "register_envs",
    "resolve_scenario",
]

#: Registered environment ids and their built-in scenario.
ENV_IDS: dict[str, str] = {
    "headway/Braess-v0": "braess-paper",
    "headway/Braess8-v0": "braess8-paper",
    "headway/TwoRoute-v0": "two-route",
    "headway/BraessHighway-v0": "braess-highway",
}


# ------------------------------------------------------------------------------ config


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
    """

    reward: RewardKind = "ttt"
    controlled_links: tuple[str, ...] | None = None
    demand_scale_range: tuple[float, float] | None = None
    vehicles_scale_range: tuple[float, float] | None = None
    reward_scale: float | None = None

    def __post_init__(self) -> None:
        if self.reward not in ("ttt", "density_sum"):
            raise ValueError(f"reward must be 'ttt' or 'density_sum', got {self.reward!r}")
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

    @property
    def randomised(self) -> bool:
        """Whether reset draws anything from the episode's generator."""
        return self.demand_scale_range is not None or self.vehicles_scale_range is not None

    def nominal(self) -> EnvConfig:
        """The same config without randomisation (for evaluation on the nominal scenario)."""
        return EnvConfig(self.reward, self.controlled_links, None, None, self.reward_scale)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown env options: {sorted(unknown)}")
        d = dict(data)
        for k in ("controlled_links", "demand_scale_range", "vehicles_scale_range"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)


def resolve_scenario(scenario: str | Path | Scenario) -> Scenario:
    """A :class:`Scenario` from a scenario object, a built-in name or a TOML path."""
    if isinstance(scenario, Scenario):
        return scenario
    return load_scenario(scenario)


# ------------------------------------------------------------------------------ layout


@dataclass(frozen=True, eq=False)
class _Layout:
    """Arrays derived once from (params, config); read-only."""

    controlled: np.ndarray  # (A,) link indices
    lo_m: np.ndarray  # (A,)
    hi_m: np.ndarray  # (A,)
    base_headway_m: np.ndarray  # (L,) headway of links the agent does not control
    slot_order: np.ndarray  # slots sorted by link
    link_starts: np.ndarray  # start of each used link's run in slot_order
    used_links: np.ndarray
    inv_storage: np.ndarray  # (L,) 1 / (d_l * jam_l) [1/veh]
    demand_norm: np.ndarray  # (W,) 1 / nominal peak demand [s/veh]
    obs_low: np.ndarray
    obs_high: np.ndarray
    n_links: int
    n_ods: int


def _controlled_indices(net: Network, config: EnvConfig) -> np.ndarray:
    if config.controlled_links is None:
        idx = np.nonzero(net.link_controllable)[0]
        if idx.size == 0:
            raise ValueError("the scenario has no controllable link")
        return idx
    pos = {lid: i for i, lid in enumerate(net.link_ids)}
    out = []
    for lid in config.controlled_links:
        if lid not in pos:
            raise ValueError(
                f"controlled_links: unknown link {lid!r} (links: {list(net.link_ids)})"
            )
        if not net.link_controllable[pos[lid]]:
            raise ValueError(f"controlled_links: link {lid!r} is not controllable in the scenario")
        out.append(pos[lid])
    return np.array(out, dtype=np.int64)


@functools.lru_cache(maxsize=64)
def _layout(params: Params, config: EnvConfig) -> _Layout:
    # Params hashes by identity (eq=False), EnvConfig by value: one layout per pair.
    net = params.network
    L, W = net.num_links, net.num_ods
    ctrl = _controlled_indices(net, config)
    order = np.argsort(net.slot_link, kind="stable")
    used, starts = np.unique(net.slot_link[order], return_index=True)
    peak = params.demand_vps.max(axis=0) if params.demand_vps.size else np.zeros(W)
    demand_hi = max(1.0, config.demand_scale_range[1]) if config.demand_scale_range else 1.0
    high = np.concatenate([np.ones(2 * L + 1), np.full(W, demand_hi)]).astype(np.float32)

    ro = readonly_array
    return _Layout(
        controlled=ro(ctrl),
        lo_m=ro(net.link_av_headway_min_m[ctrl].astype(float)),
        hi_m=ro(net.link_av_headway_max_m[ctrl].astype(float)),
        base_headway_m=ro(net.link_human_headway_m.astype(float)),
        slot_order=ro(order),
        link_starts=ro(starts),
        used_links=ro(used),
        inv_storage=ro(1.0 / (net.link_length_m * net.link_jam_density_vpm)),
        demand_norm=ro(np.where(peak > 0, 1.0 / np.where(peak > 0, peak, 1.0), 0.0)),
        obs_low=ro(np.zeros_like(high)),
        obs_high=ro(high),
        n_links=L,
        n_ods=W,
    )


def num_decisions(params: Params) -> int:
    """Decisions per episode: ``ceil(T / control_interval_steps)`` (the last may be shorter)."""
    return -(-params.horizon_steps // params.control_interval_steps)


def observation_space(params: Params, config: EnvConfig) -> spaces.Box:
    """The observation space: ``Box(0, high, (2 L + 1 + W,), float32)`` (see module doc)."""
    lay = _layout(params, config)
    return spaces.Box(low=lay.obs_low.copy(), high=lay.obs_high.copy(), dtype=np.float32)


def action_space(params: Params, config: EnvConfig) -> spaces.Box:
    """The action space: ``Box(-1, 1, (A,), float32)``, A = number of controlled links."""
    n = int(_layout(params, config).controlled.size)
    return spaces.Box(low=-1.0, high=1.0, shape=(n,), dtype=np.float32)


def observe(state: State, params: Params, config: EnvConfig) -> np.ndarray:
    """Observation of every member of a batched state (pure function).

    Args:
        state: batched dynamics state (B leading).
        params: the scenario's compiled parameters.
        config: the environment options (only ``controlled_links`` and
            ``demand_scale_range``, which sets the upper bound of the demand entries, matter).

    Returns:
        (B, 2 L + 1 + W) float32: AV and human link vehicles over link jam storage [-],
        fraction of the horizon remaining [-], current OD demand over its nominal peak [-]
        (module doc). Values are clipped to the observation space (round-off only).
    """
    lay = _layout(params, config)
    B = state.batch_size
    L, W = lay.n_links, lay.n_ods
    T = params.horizon_steps
    obs = np.zeros((B, 2 * L + 1 + W))
    if lay.used_links.size:
        # Per-link sums by a fixed-order reduction: bit-identical for any batch size.
        link_veh = np.add.reduceat(state.vehicles[:, :, lay.slot_order], lay.link_starts, axis=2)
        dens = np.zeros((B, 2, L))
        dens[:, :, lay.used_links] = link_veh
        obs[:, : 2 * L] = (dens * lay.inv_storage).reshape(B, 2 * L)
    t = np.minimum(state.step, T)
    obs[:, 2 * L] = (T - t) / T
    obs[:, 2 * L + 1:] = params.demand_vps[t] * state.demand_scale[:, None] * lay.demand_norm
    np.clip(obs, lay.obs_low.astype(float), lay.obs_high.astype(float), out=obs)
    return obs.astype(np.float32)


def clip_action(action: np.ndarray, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """Check and clip a batch of actions to ``[-1, 1]``.

    Args:
        action: (B, A) or (A,) actions.
        n_actions: A, the expected number of action components.

    Returns:
        ``(clipped, n_clipped)``: (B, A) float64 actions in [-1, 1] and (B,) the number of
        components that were outside it.

    Raises:
        ValueError: wrong shape, or any NaN or inf component.
    """
    a = np.asarray(action, dtype=float)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != n_actions:
        raise ValueError(
            f"action has shape {np.shape(action)}; expected ({n_actions},) or (B, {n_actions})"
        )
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(
            f"action contains NaN or inf (member {bad[0]}, component {bad[1]}: "
            f"{a[bad[0], bad[1]]}); actions must be finite numbers in [-1, 1]"
        )
    n_clipped = np.count_nonzero((a < -1.0) | (a > 1.0), axis=1)
    return np.clip(a, -1.0, 1.0), n_clipped


def action_to_headway(action: np.ndarray, params: Params, config: EnvConfig) -> np.ndarray:
    """Map actions to AV headways on every link (pure function).

    ``β^a_l = β_min,l + (a_l + 1)(β_max,l - β_min,l) / 2`` on controlled links, ``β^h_l`` on the
    others [m].

    Args:
        action: (B, A) or (A,) actions; clipped to [-1, 1].

    Returns:
        (B, L) AV headway per link [m].

    Raises:
        ValueError: wrong shape, NaN or inf.
    """
    lay = _layout(params, config)
    a, _ = clip_action(action, lay.controlled.size)
    head = np.repeat(lay.base_headway_m[None], a.shape[0], axis=0)
    head[:, lay.controlled] = lay.lo_m + (a + 1.0) * 0.5 * (lay.hi_m - lay.lo_m)
    return head


def headway_to_action(headway_m: np.ndarray, params: Params, config: EnvConfig) -> np.ndarray:
    """Inverse of :func:`action_to_headway` on the controlled links.

    Args:
        headway_m: (B, L) or (L,) AV headway per link [m].

    Returns:
        (B, A) float32 actions, clipped to [-1, 1].
    """
    lay = _layout(params, config)
    h = np.atleast_2d(np.asarray(headway_m, dtype=float))[:, lay.controlled]
    span = np.where(lay.hi_m > lay.lo_m, lay.hi_m - lay.lo_m, 1.0)
    return np.clip(2.0 * (h - lay.lo_m) / span - 1.0, -1.0, 1.0).astype(np.float32)


def _interval_cost(out: StepOutput, reward: RewardKind) -> np.ndarray:
    return out.ttt_veh_s if reward == "ttt" else out.density_sum_vpm


def reference_cost(params: Params, config: EnvConfig) -> float:
    """Reward scale c: the explicit ``config.reward_scale``, else the cost per decision of the
    uniform headway (``β^a = β^h`` on every link) on the nominal scenario [veh·s or veh/m]."""
    if config.reward_scale is not None:
        return config.reward_scale
    return _uniform_cost_per_decision(params, config.reward)


@functools.lru_cache(maxsize=64)
def _uniform_cost_per_decision(params: Params, reward: RewardKind) -> float:
    s = initial_state(params, 1)
    head = params.network.link_human_headway_m[None].astype(float)
    _, totals, _ = advance(s, head, params, params.horizon_steps)
    total = float((totals.ttt_veh_s if reward == "ttt" else totals.density_sum_vpm)[0])
    c = total / num_decisions(params)
    return c if c > 0 else 1.0


# ------------------------------------------------------------------------------ batch core


def advance_interval(
    state: State, headway_m: np.ndarray, params: Params, reward: RewardKind = "ttt"
) -> tuple[State, np.ndarray, np.ndarray, np.ndarray, StepOutput]:
    """Hold ``headway_m`` for one decision interval (pure function).

    Every member runs ``min(control_interval_steps, T - step)`` dynamics steps; members at the
    same step (the usual case: one batched call per dynamics step) are advanced together.

    Args:
        state: batched state, no member past the horizon.
        headway_m: (B, L) AV headways [m].

    Returns:
        ``(state, cost, ttt_veh_s, density_sum, last_output)``: the new state, (B,) the reward
        cost, the TTT [veh·s] and the density sum [veh/m] accrued in the interval, and the
        output of the last dynamics step of every member (a (B,)-batched :class:`StepOutput`).
    """
    T, ci = params.horizon_steps, params.control_interval_steps
    n_steps = np.minimum(ci, T - state.step)
    if np.any(n_steps <= 0):
        raise RuntimeError("a member of the batch is at the end of its episode; reset it first")
    if np.all(n_steps == n_steps[0]):
        groups = [np.arange(state.batch_size)]
    else:
        groups = [np.nonzero(n_steps == n)[0] for n in np.unique(n_steps)]
    if len(groups) == 1:
        return _advance_group(state, headway_m, params, int(n_steps[0]), reward)
    B = state.batch_size
    parts = [
        (g, _advance_group(state.take(g), headway_m[g], params, int(n_steps[g[0]]), reward))
        for g in groups
    ]
    fields = ("vehicles", "queue", "log_share", "step", "demand_scale")
    new = {f: np.empty_like(getattr(state, f)) for f in fields}
    cost, ttt, dsum = np.empty(B), np.empty(B), np.empty(B)
    last_fields: dict[str, np.ndarray] = {}
    for g, (s, c, t, d, out) in parts:
        for f in fields:
            new[f][g] = getattr(s, f)
        cost[g], ttt[g], dsum[g] = c, t, d
        for f in StepOutput.__dataclass_fields__:
            v = getattr(out, f)
            if f not in last_fields:
                last_fields[f] = np.empty((B, *v.shape[1:]), dtype=v.dtype)
            last_fields[f][g] = v
    return State(**new), cost, ttt, dsum, StepOutput(**last_fields)


def _advance_group(
    state: State, headway_m: np.ndarray, params: Params, n: int, reward: RewardKind
) -> tuple[State, np.ndarray, np.ndarray, np.ndarray, StepOutput]:
    """``n`` dynamics steps with the headway held: one :func:`headway.dynamics.advance` call
    (the step kernel with reused buffers, no per-step Python objects)."""
    state, totals, last = advance(state, np.ascontiguousarray(headway_m, dtype=float), params, n)
    ttt, dsum = totals.ttt_veh_s, totals.density_sum_vpm
    cost = ttt if reward == "ttt" else dsum
    return state, cost.copy(), ttt, dsum, last


class HeadwayBatch:
    """B episodes advanced together: the single code path of :class:`HeadwayEnv` (B = 1) and
    :class:`headway.vec_env.HeadwayVecEnv` (B = n_envs).

    Holds the batched dynamics state and the per-episode accumulators; draws nothing itself
    (reset takes the members' generators). Every dynamics step is one batched call.

    Args:
        params: the scenario's compiled parameters.
        config: environment options.
        batch_size: B, the number of episodes.
    """

    def __init__(self, params: Params, config: EnvConfig, batch_size: int) -> None:
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.params = params
        self.config = config
        self.batch_size = int(batch_size)
        lay = _layout(params, config)  # validates controlled_links against the network
        self.n_actions = int(lay.controlled.size)
        self.n_decisions = num_decisions(params)
        self.state: State | None = None
        self._scale: float | None = None
        B = self.batch_size
        self.ttt_veh_s = np.zeros(B)
        self.density_sum = np.zeros(B)
        self.clipped_total = np.zeros(B, dtype=np.int64)
        self.vehicles_scale = np.ones(B)
        self.headway_m = np.repeat(lay.base_headway_m[None], B, axis=0)

    @property
    def reward_scale(self) -> float:
        """The reward scale c (computed on first use; see :func:`reference_cost`)."""
        if self._scale is None:
            self._scale = reference_cost(self.params, self.config)
        return self._scale

    def reset(
        self, members: np.ndarray | Sequence[int], rngs: Sequence[np.random.Generator]
    ) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Start new episodes for ``members`` (other members are untouched).

        Args:
            members: indices into the batch.
            rngs: one generator per member; with randomisation on, each draws the demand scale
                then the initial-vehicles scale (uniform in the configured ranges).

        Returns:
            (len(members), D) observations and one info dict per member.
        """
        idx = np.asarray(members, dtype=np.int64)
        if len(rngs) != idx.size:
            raise ValueError("one generator per reset member is needed")
        cfg = self.config
        dscale = np.ones(idx.size)
        vscale = np.ones(idx.size)
        for j, rng in enumerate(rngs):
            if cfg.demand_scale_range is not None:
                dscale[j] = rng.uniform(*cfg.demand_scale_range)
            if cfg.vehicles_scale_range is not None:
                vscale[j] = rng.uniform(*cfg.vehicles_scale_range)
        fresh = initial_state(self.params, idx.size, demand_scale=dscale, vehicles_scale=vscale)
        _ = self.reward_scale
        if idx.size == self.batch_size and np.array_equal(idx, np.arange(self.batch_size)):
            self.state = fresh
        else:
            base = self.state
            if base is None:
                base = initial_state(self.params, self.batch_size)
            self.state = _splice(base, idx, fresh)
        self.ttt_veh_s[idx] = 0.0
        self.density_sum[idx] = 0.0
        self.clipped_total[idx] = 0
        self.vehicles_scale[idx] = vscale
        self.headway_m[idx] = _layout(self.params, cfg).base_headway_m
        obs = observe(self.state.take(idx), self.params, cfg)
        queued = np.zeros(idx.size)
        in_net = fresh.vehicles_in_network()
        infos = [self._info(int(i), float(queued[j]), float(in_net[j]), 0, 0.0)
                 for j, i in enumerate(idx)]
        return obs, infos

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """One decision for every member.

        Args:
            action: (B, A) actions in [-1, 1] (out-of-range values are clipped and counted).

        Returns:
            ``(obs, reward, terminated, infos)``: (B, D) float32, (B,) float64 rewards
            ``-cost / c``, (B,) bool (the horizon is reached), B info dicts.

        Raises:
            ValueError: NaN or inf in the action, or a wrong shape (the state is unchanged).
            RuntimeError: before the first reset, or for a member whose episode is over.
        """
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a, n_clipped = clip_action(action, self.n_actions)
        if a.shape[0] != self.batch_size:
            raise ValueError(f"action batch has {a.shape[0]} rows; expected {self.batch_size}")
        head = action_to_headway(a, self.params, self.config)
        state, cost, ttt, dsum, last = advance_interval(
            self.state, head, self.params, self.config.reward
        )
        self.state = state
        self.ttt_veh_s += ttt
        self.density_sum += dsum
        self.clipped_total += n_clipped
        self.headway_m = last.headway_applied_m
        reward = -cost / self.reward_scale
        terminated = state.step >= self.params.horizon_steps
        obs = observe(state, self.params, self.config)
        infos = [
            self._info(
                b, float(last.vehicles_queued[b]), float(last.vehicles_in_network[b]),
                int(n_clipped[b]), float(ttt[b]) / 3600.0,
            )
            for b in range(self.batch_size)
        ]
        return obs, reward, terminated, infos

    def _info(
        self, b: int, queued: float, in_net: float, clipped: int, interval_ttt_veh_h: float
    ) -> dict[str, Any]:
        assert self.state is not None
        return {
            "ttt_veh_h": float(self.ttt_veh_s[b]) / 3600.0,
            "density_sum": float(self.density_sum[b]),
            "interval_ttt_veh_h": interval_ttt_veh_h,
            "vehicles_queued": queued,
            "vehicles_in_network": in_net,
            "headway_m": self.headway_m[b].copy(),
            "action_clipped": clipped,
            "action_clipped_total": int(self.clipped_total[b]),
            "step": int(self.state.step[b]),
            "demand_scale": float(self.state.demand_scale[b]),
            "vehicles_scale": float(self.vehicles_scale[b]),
        }

    # Snapshots for exact checkpoint/resume.
    def get_snapshot(self) -> dict[str, Any]:
        """Picklable copy of everything that evolves (state and accumulators)."""
        return {
            "state": None if self.state is None else {
                f: getattr(self.state, f).copy()
                for f in ("vehicles", "queue", "log_share", "step", "demand_scale")
            },
            "ttt_veh_s": self.ttt_veh_s.copy(),
            "density_sum": self.density_sum.copy(),
            "clipped_total": self.clipped_total.copy(),
            "vehicles_scale": self.vehicles_scale.copy(),
            "headway_m": self.headway_m.copy(),
        }

    def set_snapshot(self, snap: dict[str, Any]) -> None:
        """Restore a :meth:`get_snapshot` result."""
        st = snap["state"]
        self.state = None if st is None else State(**{k: v.copy() for k, v in st.items()})
        for k in ("ttt_veh_s", "density_sum", "clipped_total", "vehicles_scale", "headway_m"):
            setattr(self, k, snap[k].copy())


def _splice(full: State, idx: np.ndarray, part: State) -> State:
    fields = ("vehicles", "queue", "log_share", "step", "demand_scale")
    new = {}
    for f in fields:
        arr = getattr(full, f).copy()
        arr[idx] = getattr(part, f)
        new[f] = arr
    return State(**new)


# ------------------------------------------------------------------------------ gym env


class HeadwayEnv(gym.Env[np.ndarray, np.ndarray]):
    """One episode of AV-headway control (module doc: observation, action, reward, info).

    Args:
        scenario: a built-in scenario name, a TOML path or a :class:`Scenario`.
        reward, controlled_links, demand_scale_range, vehicles_scale_range, reward_scale: see
            :class:`EnvConfig`.
        render_mode: must be ``None`` (no rendering; use :mod:`headway.plots`).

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
        reward: RewardKind = "ttt",
        controlled_links: Sequence[str] | None = None,
        demand_scale_range: Sequence[float] | None = None,
        vehicles_scale_range: Sequence[float] | None = None,
        reward_scale: float | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.render_mode = render_mode
        self.scenario = resolve_scenario(scenario)
        self.config = EnvConfig(
            reward=reward,
            controlled_links=None if controlled_links is None else tuple(controlled_links),
            demand_scale_range=None if demand_scale_range is None else tuple(demand_scale_range),
            vehicles_scale_range=(
                None if vehicles_scale_range is None else tuple(vehicles_scale_range)
            ),
            reward_scale=reward_scale,
        )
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

    ``options`` are the keyword arguments of :class:`HeadwayEnv` (``reward``,
    ``controlled_links``, ``demand_scale_range``, ``vehicles_scale_range``, ``reward_scale``).
    """
    return HeadwayEnv(scenario_or_path, **options)


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (idempotent: existing ids are left alone)."""
    for env_id, name in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="headway.env:HeadwayEnv", kwargs={"scenario": name})
