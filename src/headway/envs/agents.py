"""Per-link agents of AV-headway control (docs/control-agents.md, "Per-link agents"): one agent per
controlled link, each observing a fixed-size summary of its own link and its neighbours and
setting its own link's AV headway. The observation's size does not depend on the network, so
one policy (parameter sharing) serves every link of any network.

Observation of the agent of link l (float32, :data:`AGENT_FEATURES`, F = 16 entries, all in
[0, 1] except the demand entry, bounded by :func:`headway.envs.spaces.demand_high`). Every
entry is a ratio of like quantities that means the same on every network and time step: densities are
measured against the link's critical density, not its jam density, and neighbours are summarised
by means, maxima and shares, not counted (docs/control-agents.md, "Per-link agents", for why: both
made the siouxfalls policy fail on Anaheim). With ``n_l`` the link's density
``(N^a_l + N^h_l) / d_l`` [veh/m], ``n_c,l`` its critical density (paper eq. 1, clamped below
jam) that the next dynamics step would use with the headway held [veh/m], and
``n_c^h,l = b_l / β^h_l`` eq. 1's critical density with every vehicle at the human headway:

* own link: the congestion index ``q_l = n_l / (n_l + n_c,l)`` (0 empty, 1/2 at critical
  density, towards 1 in a jam) split into its AV and human parts,
  ``(N^a_l / d_l) / (n_l + n_c,l)`` and ``(N^h_l / d_l) / (n_l + n_c,l)``; the capacity gain of
  the headway held ``g_l = n_c,l / (n_c,l + n_c^h,l)`` (1/2 at the human headway, above it when
  the AVs drive closer); the headway held, as a fraction of the link's range
  ``(β_l − β_min,l) / (β_max,l − β_min,l)``;
* upstream links (those ending at l's from-node) and downstream links (starting at l's to-node):
  mean and max of ``q``, mean and max of ``g``, and the share of them above their critical
  density (``n > n_c``); all 0 without such links;
* the fraction of the horizon left ``(T − t) / T`` and the total demand now (times the
  episode's demand scale) over the nominal peak of the total demand.

Action of each agent: ``Box(-1, 1, (1,))``, mapped affinely to its link's bounds by
:func:`headway.envs.spaces.action_to_headway` (the single-agent mapping, one entry per link).

Rewards (``EnvConfig.agent_reward``): ``"global"`` gives every agent the single-agent reward,
``-cost / c`` of the interval (:mod:`headway.envs.batch`, TTT by default); ``"local"`` gives agent
a ``-V_a / c_local``, where ``V_a`` are the vehicle-hours on its link and its upstream and
downstream links during the interval, estimated by the trapezoid rule from the link vehicles at
the start and end of the interval [veh·s], and ``c_local`` is the mean over agents of that cost
per decision under the uniform headway on the nominal scenario.

:class:`AgentBatch` advances B episodes × A agents in one batched call per dynamics step; the
PettingZoo environment (:mod:`headway.envs.parallel_env`, B = 1) and the SB3 vector environment
of the shared policy (:class:`headway.envs.vec_env.AgentVecEnv`, rows = episodes × agents) are
adapters over it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from headway.control.evaluation import uniform_episode
from headway.core.arrays.days import Day
from headway.core.arrays.network import Network, readonly_array
from headway.core.arrays.params import Params
from headway.core.simulation.dynamics import step
from headway.core.simulation.series import link_vehicles
from headway.core.simulation.state import State
from headway.envs.batch import HeadwayBatch
from headway.envs.config import EnvConfig
from headway.envs.spaces import (
    action_to_headway,
    clip_action,
    controlled_indices,
    demand_high,
    layout,
)

__all__ = [
    "AGENT_FEATURES",
    "N_AGENT_FEATURES",
    "AgentBatch",
    "AgentLayout",
    "agent_layout",
    "link_critical_density_vpm",
    "observe_agents",
]

_SIDE = ("mean_congestion", "max_congestion", "mean_critical_gain", "max_critical_gain",
         "congested_share")
#: Names of the per-agent observation entries, in order (module doc).
AGENT_FEATURES: tuple[str, ...] = (
    "av_congestion", "human_congestion", "critical_gain", "headway_fraction",
    *(f"upstream_{s}" for s in _SIDE), *(f"downstream_{s}" for s in _SIDE),
    "time_left_fraction", "demand_over_peak",
)
#: F, the size of every agent's observation, whatever the network.
N_AGENT_FEATURES = len(AGENT_FEATURES)


@dataclass(frozen=True, eq=False)
class AgentLayout:
    """Index arrays of the agents of one (params, config) pair; read-only.

    Neighbour lists are padded to a common width with a mask (``*_idx`` (A, U), ``*_mask``).
    """

    controlled: np.ndarray
    """(A,) the agents' link indices, in agent order."""
    agent_ids: tuple[str, ...]
    """Agent names, ``link_<id>``."""
    lo_m: np.ndarray
    hi_m: np.ndarray
    up_idx: np.ndarray
    up_mask: np.ndarray
    down_idx: np.ndarray
    down_mask: np.ndarray
    nbhd_idx: np.ndarray
    """(A, N) the link itself and its upstream and downstream links (local reward)."""
    nbhd_mask: np.ndarray
    inv_length: np.ndarray
    """(L,) 1 / d_l [1/m]."""
    human_critical_vpm: np.ndarray
    """(L,) n_c^h,l = b_l / β^h_l, eq. 1's critical density at the human headway [veh/m]."""
    demand_total_vps: np.ndarray
    """(T + 1,) the total nominal demand at each step [veh/s]."""
    inv_peak_demand: float
    obs_high: np.ndarray

    @property
    def n_agents(self) -> int:
        return int(self.controlled.size)


def _padded(lists: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    width = max([1, *(len(x) for x in lists)])
    idx = np.zeros((len(lists), width), dtype=np.int64)
    mask = np.zeros((len(lists), width), dtype=bool)
    for a, links in enumerate(lists):
        idx[a, : len(links)] = links
        mask[a, : len(links)] = True
    return readonly_array(idx), readonly_array(mask)


def _neighbours(net: Network, ctrl: np.ndarray) -> tuple[list[list[int]], list[list[int]]]:
    """Upstream (ending at the from-node) and downstream (starting at the to-node) links of
    every controlled link, in link order."""
    up, down = [], []
    for li in ctrl.tolist():
        up.append([j for j in np.flatnonzero(net.link_to == net.link_from[li]).tolist()
                   if j != li])
        down.append([j for j in np.flatnonzero(net.link_from == net.link_to[li]).tolist()
                     if j != li])
    return up, down


def agent_layout(params: Params, config: EnvConfig) -> AgentLayout:
    """The :class:`AgentLayout` of a scenario and options, kept on the Params (one per
    EnvConfig: :meth:`headway.core.arrays.params.Params.cached`); a day's Params
    (:mod:`headway.core.arrays.days`) has its nominal day's.

    Raises:
        ValueError: the scenario has no controllable link, or ``controlled_links`` is invalid.
    """
    nominal = params.nominal if params.nominal is not None else params
    return nominal.cached(("envs.agent_layout", config),
                          lambda: _make_agent_layout(nominal, config))


def _make_agent_layout(params: Params, config: EnvConfig) -> AgentLayout:
    net = params.network
    ctrl = controlled_indices(net, config)
    up, down = _neighbours(net, ctrl)
    nbhd = [[li, *u, *d] for li, u, d in zip(ctrl.tolist(), up, down, strict=True)]
    total = params.demand_vps.sum(axis=1) if params.demand_vps.size else np.zeros(
        params.horizon_steps + 1)
    peak = float(total.max()) if total.size else 0.0
    high = np.ones(N_AGENT_FEATURES, dtype=np.float32)
    high[-1] = demand_high(params, config)
    up_idx, up_mask = _padded(up)
    down_idx, down_mask = _padded(down)
    nb_idx, nb_mask = _padded(nbhd)
    ro = readonly_array
    return AgentLayout(
        controlled=ro(ctrl),
        agent_ids=tuple(f"link_{net.link_ids[li]}" for li in ctrl.tolist()),
        lo_m=ro(net.link_av_headway_min_m[ctrl].astype(float)),
        hi_m=ro(net.link_av_headway_max_m[ctrl].astype(float)),
        up_idx=up_idx, up_mask=up_mask, down_idx=down_idx, down_mask=down_mask,
        nbhd_idx=nb_idx, nbhd_mask=nb_mask,
        inv_length=ro(1.0 / net.link_length_m),
        human_critical_vpm=ro(net.link_lanes / net.link_human_headway_m),
        demand_total_vps=ro(total),
        inv_peak_demand=1.0 / peak if peak > 0 else 0.0, obs_high=ro(high),
    )


def link_critical_density_vpm(state: State, headway_m: np.ndarray, params: Params) -> np.ndarray:
    """(B, L) critical density of every link [veh/m] (paper eq. 1, clamped below jam) that the
    next dynamics step would use with ``headway_m`` (B, L) [m] held: one probe step of the
    dynamics from ``state`` (discarded; ``state`` is not changed), its cell critical densities
    averaged over each link's cells weighted by cell length."""
    order, starts, weight = params.cached("envs.link_cells", lambda: _link_cells(params.network))
    _, out = step(state, headway_m, params)
    return np.add.reduceat(out.cell_critical_density_vpm[:, order] * weight, starts, axis=1)


def _link_cells(network: Network) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells sorted by link, the start of each link's run, and each cell's length over its
    link's length (in that order)."""
    order = np.argsort(network.cell_link, kind="stable")
    _, starts = np.unique(network.cell_link[order], return_index=True)
    weight = (network.cell_length_m / network.link_length_m[network.cell_link])[order]
    return readonly_array(order), readonly_array(starts), readonly_array(weight)


def _side(values: np.ndarray, idx: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and max over each agent's neighbours of (B, L) link values -> two (B, A); 0 for an
    agent without neighbours."""
    v = values[:, idx]  # (B, A, U)
    count = mask.sum(axis=1)
    mean = np.where(mask, v, 0.0).sum(axis=2) / np.maximum(count, 1)
    top = np.where(mask, v, -np.inf).max(axis=2)
    return mean, np.where(count > 0, top, 0.0)


def observe_agents(state: State, params: Params, config: EnvConfig,
                   headway_m: np.ndarray) -> np.ndarray:
    """Every agent's observation (pure function; module doc for the entries).

    Args:
        state: batched dynamics state (B leading).
        params: the scenario's compiled parameters.
        config: the environment options (``controlled_links`` and ``demand_scale_range``
            matter).
        headway_m: (B, L) the AV headway held on every link [m] (the human headway at the start
            of an episode).

    Returns:
        (B, A, F) float32, clipped to the observation bounds (round-off only).
    """
    lay = agent_layout(params, config)
    B = state.batch_size
    head = np.broadcast_to(np.asarray(headway_m, dtype=float), (B, params.network.num_links))
    veh = link_vehicles(state, params) * lay.inv_length  # (B, 2, L) class densities [veh/m]
    dens = veh.sum(axis=1)  # (B, L) n [veh/m]
    crit = link_critical_density_vpm(state, np.ascontiguousarray(head), params)  # n_c [veh/m]
    q = dens / (dens + crit)  # n_c > 0: eq. 1 with a finite headway
    gain = crit / (crit + lay.human_critical_vpm)
    congested = (dens > crit).astype(float)
    c = lay.controlled
    span = np.where(lay.hi_m > lay.lo_m, lay.hi_m - lay.lo_m, 1.0)
    obs = np.empty((B, lay.n_agents, N_AGENT_FEATURES))
    obs[:, :, 0] = veh[:, 0, c] / (dens[:, c] + crit[:, c])
    obs[:, :, 1] = veh[:, 1, c] / (dens[:, c] + crit[:, c])
    obs[:, :, 2] = gain[:, c]
    obs[:, :, 3] = (head[:, c] - lay.lo_m) / span
    for base, idx, mask in ((4, lay.up_idx, lay.up_mask), (9, lay.down_idx, lay.down_mask)):
        obs[:, :, base], obs[:, :, base + 1] = _side(q, idx, mask)
        obs[:, :, base + 2], obs[:, :, base + 3] = _side(gain, idx, mask)
        obs[:, :, base + 4] = _side(congested, idx, mask)[0]
    T = params.horizon_steps
    t = np.minimum(state.step, T)
    obs[:, :, 14] = ((T - t) / T)[:, None]
    # A day's demand is its own (:mod:`headway.core.arrays.days`), over the nominal peak.
    total = lay.demand_total_vps[t] if params.nominal is None else params.demand_vps[t].sum(axis=1)
    obs[:, :, 15] = (total * state.demand_scale * lay.inv_peak_demand)[:, None]
    np.clip(obs, 0.0, lay.obs_high.astype(float), out=obs)
    return obs.astype(np.float32)


def _local_cost(lay: AgentLayout, start_veh: np.ndarray, end_veh: np.ndarray,
                seconds: np.ndarray) -> np.ndarray:
    """(B, A) vehicle-seconds on each agent's link and neighbours over an interval of
    ``seconds`` (B,), by the trapezoid rule on the (B, L) link vehicles at its ends [veh·s]."""
    mid = 0.5 * (start_veh + end_veh)
    return np.where(lay.nbhd_mask, mid[:, lay.nbhd_idx], 0.0).sum(axis=2) * seconds[:, None]


def _uniform_local_cost_per_decision(params: Params, config: EnvConfig) -> float:
    """c_local: the mean over agents of the local cost per decision under the uniform headway
    on the nominal scenario [veh·s], kept on the Params (one per EnvConfig)."""
    return params.cached(("envs.uniform_local_cost", config),
                         lambda: _simulate_uniform_local_cost(params, config))


def _simulate_uniform_local_cost(params: Params, config: EnvConfig) -> float:
    """:func:`_uniform_local_cost_per_decision`, simulated."""
    lay = agent_layout(params, config)
    total = np.zeros((1, lay.n_agents))
    for start, end, n, _ in uniform_episode(params, params.control_interval_steps):
        total += _local_cost(lay, link_vehicles(start, params).sum(axis=1),
                             link_vehicles(end, params).sum(axis=1), np.array([n * params.dt_s]))
    c = float(total.mean()) / params.num_decisions
    return c if c > 0 else 1.0


class AgentBatch:
    """B episodes of A per-link agents advanced together (one batched call per dynamics step):
    the single code path of the PettingZoo environment and the shared-policy vector env.

    Wraps a :class:`headway.envs.batch.HeadwayBatch` (the episode state, the global reward,
    the info dicts) and adds the per-agent observations and rewards.

    Args:
        params: the scenario's compiled parameters.
        config: environment options (``agent_reward`` picks the reward).
        n_episodes: B.
    """

    def __init__(self, params: Params, config: EnvConfig, n_episodes: int) -> None:
        self.layout = agent_layout(params, config)  # validates the controlled links
        self.core = HeadwayBatch(params, config, n_episodes)
        self.params = params
        self.config = config
        self.n_episodes = self.core.batch_size
        self.n_agents = self.layout.n_agents
        base = layout(params, config).base_headway_m
        self.held_m = np.repeat(base[None], self.n_episodes, axis=0)
        self.link_veh = np.zeros((self.n_episodes, params.network.num_links))
        self._local_scale: float | None = None

    @property
    def local_scale(self) -> float:
        """c_local of the local reward [veh·s] (module doc)."""
        if self._local_scale is None:
            self._local_scale = _uniform_local_cost_per_decision(self.params, self.config)
        return self._local_scale

    def reset(self, members: np.ndarray | Sequence[int], rngs: Sequence[np.random.Generator],
              days: Sequence[tuple[Params, Day] | None] | None = None,
              ) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """New episodes for ``members`` (generators and days as for
        :meth:`HeadwayBatch.reset`).

        Returns:
            (n, A, F) observations and one info dict per member episode.
        """
        idx = np.asarray(members, dtype=np.int64)
        _, infos = self.core.reset(idx, rngs, days)
        assert self.core.state is not None
        self.held_m[idx] = layout(self.params, self.config).base_headway_m
        sub = self.core.state.take(idx)
        self.link_veh[idx] = link_vehicles(sub, self.params).sum(axis=1)
        if self.config.agent_reward == "local":
            _ = self.local_scale
        return self._observe(idx), infos

    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """One decision of every agent of every episode.

        Args:
            actions: (B, A) actions in [-1, 1] (out-of-range values are clipped and counted).

        Returns:
            ``(obs, rewards, terminated, infos)``: (B, A, F) float32, (B, A) float64, (B,) bool,
            B info dicts (those of :class:`HeadwayBatch`).

        Raises:
            ValueError: NaN or inf, or a wrong shape (the state is unchanged).
        """
        state = self.core.state
        if state is None:
            raise RuntimeError("call reset() before step()")
        a, _ = clip_action(actions, self.n_agents)
        before = state.step.copy()
        _, reward, terminated, infos = self.core.step(actions)
        new = self.core.state
        assert new is not None
        self.held_m = action_to_headway(a, self.params, self.config)
        end_veh = link_vehicles(new, self.params).sum(axis=1)
        if self.config.agent_reward == "local":
            seconds = (new.step - before) * self.params.dt_s
            cost = _local_cost(self.layout, self.link_veh, end_veh, seconds.astype(float))
            rewards = -cost / self.local_scale
        else:
            rewards = np.repeat(reward[:, None], self.n_agents, axis=1)
        self.link_veh = end_veh
        obs = self._observe(np.arange(self.n_episodes))
        return obs, rewards, terminated, infos

    def _observe(self, members: np.ndarray) -> np.ndarray:
        """(len(members), A, F) the agents' observations, each episode with its day's demand
        (:meth:`HeadwayBatch.day_groups`)."""
        state = self.core.state
        assert state is not None
        sub, held = state.take(members), self.held_m[members]
        groups = self.core.day_groups(members)
        if len(groups) == 1:
            return observe_agents(sub, groups[0][0], self.config, held)
        obs = np.empty((len(members), self.n_agents, N_AGENT_FEATURES), dtype=np.float32)
        for p, pos in groups:
            obs[pos] = observe_agents(sub.take(pos), p, self.config, held[pos])
        return obs

    def get_snapshot(self) -> dict[str, Any]:
        """Picklable copy of everything that evolves."""
        return {"core": self.core.get_snapshot(), "held_m": self.held_m.copy(),
                "link_veh": self.link_veh.copy()}

    def set_snapshot(self, snap: dict[str, Any]) -> None:
        """Restore a :meth:`get_snapshot` result."""
        self.core.set_snapshot(snap["core"])
        self.held_m = snap["held_m"].copy()
        self.link_veh = snap["link_veh"].copy()
