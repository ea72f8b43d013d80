"""Observation and action of the headway-control problem, as pure functions of (state, params,
config): what the environments, the learned controller and the experiments share.

Observation (float32, shape ``(2 L + 1 + W,)``, all in ``[0, 1]`` except the demand entries,
which reach ``max(1, demand_scale_range[1])``, times the largest day's ratio with
``days``: :func:`demand_high`):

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from headway.core.arrays.network import Network, readonly_array
from headway.core.arrays.params import Params
from headway.core.simulation.series import link_vehicles
from headway.core.simulation.state import State
from headway.envs.config import EnvConfig

__all__ = [
    "action_space",
    "action_to_headway",
    "clip_action",
    "controlled_indices",
    "headway_to_action",
    "observation_space",
    "observe",
]


@dataclass(frozen=True, eq=False)
class _Layout:
    """Arrays derived once from (params, config); read-only."""

    controlled: np.ndarray  # (A,) link indices
    lo_m: np.ndarray  # (A,)
    hi_m: np.ndarray  # (A,)
    base_headway_m: np.ndarray  # (L,) headway of links the agent does not control
    inv_storage: np.ndarray  # (L,) 1 / (d_l * jam_l) [1/veh]
    demand_norm: np.ndarray  # (W,) 1 / nominal peak demand [s/veh]
    obs_low: np.ndarray
    obs_high: np.ndarray
    n_links: int
    n_ods: int


def controlled_indices(net: Network, config: EnvConfig) -> np.ndarray:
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


def demand_high(params: Params, config: EnvConfig) -> float:
    """The upper bound of an observed demand over its nominal peak [-]: the largest demand
    scale (at least 1) times, with ``config.days``, the largest day's ratio
    (:meth:`headway.core.arrays.days.DayVariation.demand_bound`)."""
    hi = max(1.0, config.demand_scale_range[1]) if config.demand_scale_range else 1.0
    return hi * config.days.demand_bound(params) if config.days is not None else hi


def layout(params: Params, config: EnvConfig) -> _Layout:
    """The observation and action layout of a scenario and options, kept on the Params (one per
    EnvConfig, which compares by value: :meth:`headway.core.arrays.params.Params.cached`); a day's
    Params (:mod:`headway.core.arrays.days`) has its nominal day's (normalised by the nominal
    demand)."""
    nominal = params.nominal if params.nominal is not None else params
    return nominal.cached(("envs.layout", config), lambda: _make_layout(nominal, config))


def _make_layout(params: Params, config: EnvConfig) -> _Layout:
    net = params.network
    L, W = net.num_links, net.num_ods
    ctrl = controlled_indices(net, config)
    peak = params.demand_vps.max(axis=0) if params.demand_vps.size else np.zeros(W)
    high = np.concatenate([np.ones(2 * L + 1), np.full(W, demand_high(params, config))]
                          ).astype(np.float32)

    ro = readonly_array
    return _Layout(
        controlled=ro(ctrl),
        lo_m=ro(net.link_av_headway_min_m[ctrl].astype(float)),
        hi_m=ro(net.link_av_headway_max_m[ctrl].astype(float)),
        base_headway_m=ro(net.link_human_headway_m.astype(float)),
        inv_storage=ro(1.0 / (net.link_length_m * net.link_jam_density_vpm)),
        demand_norm=ro(np.where(peak > 0, 1.0 / np.where(peak > 0, peak, 1.0), 0.0)),
        obs_low=ro(np.zeros_like(high)),
        obs_high=ro(high),
        n_links=L,
        n_ods=W,
    )



def observation_space(params: Params, config: EnvConfig) -> spaces.Box:
    """The observation space: ``Box(0, high, (2 L + 1 + W,), float32)`` (see module doc)."""
    lay = layout(params, config)
    return spaces.Box(low=lay.obs_low.copy(), high=lay.obs_high.copy(), dtype=np.float32)


def action_space(params: Params, config: EnvConfig) -> spaces.Box:
    """The action space: ``Box(-1, 1, (A,), float32)``, A = number of controlled links."""
    n = int(layout(params, config).controlled.size)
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
    lay = layout(params, config)
    B = state.batch_size
    L, W = lay.n_links, lay.n_ods
    T = params.horizon_steps
    obs = np.zeros((B, 2 * L + 1 + W))
    obs[:, : 2 * L] = (link_vehicles(state, params) * lay.inv_storage).reshape(B, 2 * L)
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


def action_to_headway(action: np.ndarray, params: Params, config: EnvConfig,
                      clip: bool = True) -> np.ndarray:
    """Map actions to AV headways on every link (pure function).

    ``β^a_l = β_min,l + (a_l + 1)(β_max,l - β_min,l) / 2`` on controlled links, ``β^h_l`` on the
    others [m].

    Args:
        action: (B, A) or (A,) actions; clipped to [-1, 1] (unless ``clip`` is False: then an
            action outside [-1, 1] maps to a headway outside the bounds, the headway the policy
            asked for).

    Returns:
        (B, L) AV headway per link [m].

    Raises:
        ValueError: wrong shape, NaN or inf.
    """
    lay = layout(params, config)
    a, _ = clip_action(action, lay.controlled.size)
    if not clip:
        a = np.asarray(action, dtype=float).reshape(a.shape)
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
    lay = layout(params, config)
    h = np.atleast_2d(np.asarray(headway_m, dtype=float))[:, lay.controlled]
    span = np.where(lay.hi_m > lay.lo_m, lay.hi_m - lay.lo_m, 1.0)
    return np.clip(2.0 * (h - lay.lo_m) / span - 1.0, -1.0, 1.0).astype(np.float32)

