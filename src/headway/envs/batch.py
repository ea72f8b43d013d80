"""B episodes of headway control advanced together: :class:`HeadwayBatch`, the single code path
of :class:`headway.envs.gym_env.HeadwayEnv` (B = 1) and
:class:`headway.envs.vec_env.HeadwayVecEnv` (B = n_envs). One decision (one ``step``) holds the
chosen AV headways for ``control_interval_steps`` dynamics steps, in one
:func:`headway.core.simulation.dynamics.advance` call.

Reward (paper eq. 8, restricted to one decision interval and scaled):

    r_k = -(1 / c) Σ_{t in interval k} cost(t),

with ``cost(t)`` either the TTT accrued in the step, ``(Σ_l N_l(t) + queued(t)) dt`` [veh·s]
(``reward="ttt"``, the default), or the paper's density sum ``Σ_l n_l(t)`` [veh/m]
(``reward="density_sum"``, eq. 8 literally). The scale ``c`` defaults to the cost of one
decision interval under the uniform headway on the nominal scenario (episode cost / number of
decisions), so a uniform-headway episode returns ``-n_decisions`` and every reward is O(1).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from headway.control.evaluation import uniform_episode
from headway.core.arrays.days import Day, day_params
from headway.core.arrays.params import Params
from headway.core.simulation.dynamics import advance, initial_state
from headway.core.simulation.state import STATE_FIELDS, State, StepOutput
from headway.envs.config import EnvConfig, RewardKind
from headway.envs.spaces import action_to_headway, clip_action, layout, observe

__all__ = ["HeadwayBatch", "advance_interval", "reference_cost"]


def reference_cost(params: Params, config: EnvConfig) -> float:
    """Reward scale c: the explicit ``config.reward_scale``, else the cost per decision of the
    uniform headway (``β^a = β^h`` on every link) on the nominal scenario [veh·s or veh/m]."""
    if config.reward_scale is not None:
        return config.reward_scale
    nominal = params.nominal if params.nominal is not None else params
    return _uniform_cost_per_decision(nominal, config.reward)


def _uniform_cost_per_decision(params: Params, reward: RewardKind) -> float:
    """The cost per decision of the uniform headway on the nominal scenario [veh·s or veh/m],
    kept on the Params (one per reward kind)."""
    return params.cached(("envs.uniform_cost", reward),
                         lambda: _simulate_uniform_cost(params, reward))


def _simulate_uniform_cost(params: Params, reward: RewardKind) -> float:
    """:func:`_uniform_cost_per_decision`, simulated."""
    _, _, _, totals = next(uniform_episode(params))  # the whole horizon in one call
    total = float((totals.ttt_veh_s if reward == "ttt" else totals.density_sum_vpm)[0])
    c = total / params.num_decisions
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
    parts = [
        (g, _advance_group(state.take(g), headway_m[g], params, int(n_steps[g[0]]), reward))
        for g in groups
    ]
    return _merge(state, parts)


_Advanced = tuple[State, np.ndarray, np.ndarray, np.ndarray, StepOutput]


def _merge(state: State, parts: list[tuple[np.ndarray, _Advanced]]) -> _Advanced:
    """The results of sub-batches (their member indices and :func:`advance_interval`'s
    outputs) as one batch of ``state``'s size."""
    B = state.batch_size
    new = {f: np.empty_like(getattr(state, f)) for f in STATE_FIELDS}
    cost, ttt, dsum = np.empty(B), np.empty(B), np.empty(B)
    last_fields: dict[str, np.ndarray] = {}
    for g, (s, c, t, d, out) in parts:
        for f in STATE_FIELDS:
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
    """``n`` dynamics steps with the headway held: one
    :func:`headway.core.simulation.dynamics.advance` call (the step kernel with reused buffers, no
    per-step Python objects)."""
    state, totals, last = advance(state, np.ascontiguousarray(headway_m, dtype=float), params, n)
    ttt, dsum = totals.ttt_veh_s, totals.density_sum_vpm
    cost = ttt if reward == "ttt" else dsum
    return state, cost.copy(), ttt, dsum, last


class HeadwayBatch:
    """B episodes advanced together: the single code path of :class:`HeadwayEnv` (B = 1) and
    :class:`headway.envs.vec_env.HeadwayVecEnv` (B = n_envs).

    Holds the batched dynamics state and the per-episode accumulators; draws nothing itself
    (reset takes the members' generators). Every dynamics step is one batched call; with
    ``config.days``, one call per group of members that share a day (each member's day is its
    own :class:`Params`, :mod:`headway.core.arrays.days`).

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
        lay = layout(params, config)  # validates controlled_links against the network
        self.n_actions = int(lay.controlled.size)
        self.n_decisions = params.num_decisions
        self.state: State | None = None
        self._scale: float | None = None
        B = self.batch_size
        self.ttt_veh_s = np.zeros(B)
        self.density_sum = np.zeros(B)
        self.clipped_total = np.zeros(B, dtype=np.int64)
        self.vehicles_scale = np.ones(B)
        self.headway_m = np.repeat(lay.base_headway_m[None], B, axis=0)
        self.days: list[Day | None] = [None] * B
        """Each member's day (``None``: the nominal day)."""
        self.member_params: list[Params] = [params] * B
        """Each member's Params: its day's, or ``params``."""

    @property
    def reward_scale(self) -> float:
        """The reward scale c (computed on first use; see :func:`reference_cost`)."""
        if self._scale is None:
            self._scale = reference_cost(self.params, self.config)
        return self._scale

    def reset(
        self, members: np.ndarray | Sequence[int], rngs: Sequence[np.random.Generator],
        days: Sequence[tuple[Params, Day] | None] | None = None,
    ) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Start new episodes for ``members`` (other members are untouched).

        Args:
            members: indices into the batch.
            rngs: one generator per member; with randomisation on, each draws the demand scale
                then the initial-vehicles scale (uniform in the configured ranges), then the
                day (``config.days``: :meth:`headway.core.arrays.days.DayVariation.draw`).
            days: if given, each member's day (its Params and :class:`Day`, from
                :meth:`headway.core.arrays.days.DayVariation.seeded`; ``None`` the nominal day),
                instead of drawing one (evaluation on stated days).

        Returns:
            (len(members), D) observations and one info dict per member.
        """
        idx = np.asarray(members, dtype=np.int64)
        if len(rngs) != idx.size or (days is not None and len(days) != idx.size):
            raise ValueError("one generator (and, if given, one day) per reset member is needed")
        cfg = self.config
        dscale = np.ones(idx.size)
        vscale = np.ones(idx.size)
        for j, rng in enumerate(rngs):
            if cfg.demand_scale_range is not None:
                dscale[j] = rng.uniform(*cfg.demand_scale_range)
            if cfg.vehicles_scale_range is not None:
                vscale[j] = rng.uniform(*cfg.vehicles_scale_range)
            i = int(idx[j])
            if days is not None:
                given = days[j]
                self.member_params[i], self.days[i] = (self.params, None) if given is None \
                    else given
            elif cfg.days is not None:
                self.member_params[i], self.days[i] = cfg.days.sample(self.params, rng)
        fresh = initial_state(self.params, idx.size, demand_scale=dscale, vehicles_scale=vscale)
        if self.params.initial_vehicles.any():
            for j, i in enumerate(idx.tolist()):  # a day splits them by its own weights
                if self.member_params[i] is not self.params:
                    fresh.vehicles[j] = self.member_params[i].initial_vehicles * vscale[j]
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
        self.headway_m[idx] = layout(self.params, cfg).base_headway_m
        obs = self.observe(idx)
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
        state, cost, ttt, dsum, last = self._advance(head)
        self.state = state
        self.ttt_veh_s += ttt
        self.density_sum += dsum
        self.clipped_total += n_clipped
        self.headway_m = last.headway_applied_m
        reward = -cost / self.reward_scale
        terminated = state.step >= self.params.horizon_steps
        obs = self.observe(np.arange(self.batch_size))
        infos = [
            self._info(
                b, float(last.vehicles_queued[b]), float(last.vehicles_in_network[b]),
                int(n_clipped[b]), float(ttt[b]) / 3600.0,
            )
            for b in range(self.batch_size)
        ]
        return obs, reward, terminated, infos

    def day_groups(self, members: np.ndarray) -> list[tuple[Params, np.ndarray]]:
        """``members`` grouped by day: (the day's Params, positions in ``members``) per group;
        one group of ``self.params`` when no member has a day of its own."""
        ps = [self.member_params[int(i)] for i in members]
        if all(p is self.params for p in ps):
            return [(self.params, np.arange(len(ps)))]
        firsts: dict[int, int] = {}
        for j, p in enumerate(ps):
            firsts.setdefault(id(p), j)
        return [(ps[j], np.array([k for k, p in enumerate(ps) if p is ps[j]], dtype=np.int64))
                for j in firsts.values()]

    def observe(self, members: np.ndarray) -> np.ndarray:
        """(len(members), D) observations of ``members`` (each with its day's demand)."""
        assert self.state is not None
        sub = self.state.take(members)
        groups = self.day_groups(members)
        if len(groups) == 1:
            return observe(sub, groups[0][0], self.config)
        obs = np.empty((len(members), self.n_obs), dtype=np.float32)
        for p, pos in groups:
            obs[pos] = observe(sub.take(pos), p, self.config)
        return obs

    @property
    def n_obs(self) -> int:
        """D, the size of one observation."""
        lay = layout(self.params, self.config)
        return 2 * lay.n_links + 1 + lay.n_ods

    def _advance(self, head: np.ndarray) -> tuple[State, np.ndarray, np.ndarray, np.ndarray,
                                                  StepOutput]:
        """:func:`advance_interval` of every member with its day's Params."""
        assert self.state is not None
        groups = self.day_groups(np.arange(self.batch_size))
        if len(groups) == 1:
            return advance_interval(self.state, head, groups[0][0], self.config.reward)
        return _merge(self.state, [
            (pos, advance_interval(self.state.take(pos), head[pos], p, self.config.reward))
            for p, pos in groups])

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
            **({} if (day := self.days[b]) is None else day.as_dict()),
        }

    # Snapshots for exact checkpoint/resume.
    def get_snapshot(self) -> dict[str, Any]:
        """Picklable copy of everything that evolves (state and accumulators)."""
        return {
            "state": None if self.state is None else {
                f: getattr(self.state, f).copy()
                for f in STATE_FIELDS
            },
            "ttt_veh_s": self.ttt_veh_s.copy(),
            "density_sum": self.density_sum.copy(),
            "clipped_total": self.clipped_total.copy(),
            "vehicles_scale": self.vehicles_scale.copy(),
            "headway_m": self.headway_m.copy(),
            "days": [None if d is None else (d.od_factor.copy(), d.shift_steps, d.shift_s)
                     for d in self.days],
        }

    def set_snapshot(self, snap: dict[str, Any]) -> None:
        """Restore a :meth:`get_snapshot` result."""
        st = snap["state"]
        self.state = None if st is None else State(**{k: v.copy() for k, v in st.items()})
        for k in ("ttt_veh_s", "density_sum", "clipped_total", "vehicles_scale", "headway_m"):
            setattr(self, k, snap[k].copy())
        self.days = [None if d is None else Day(d[0].copy(), int(d[1]), float(d[2]))
                     for d in snap.get("days", [None] * self.batch_size)]
        self.member_params = [self.params if d is None else day_params(self.params, d)
                              for d in self.days]


def _splice(full: State, idx: np.ndarray, part: State) -> State:
    new = {}
    for f in STATE_FIELDS:
        arr = getattr(full, f).copy()
        arr[idx] = getattr(part, f)
        new[f] = arr
    return State(**new)

