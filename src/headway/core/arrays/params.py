"""Episode constants of the destination-based core: :class:`Params` and :func:`make_params`.

Choices the paper leaves open (docs/model.md), made here:

- **Split weights ω.** The node split ratios weight each path's share by a fixed weight of its
  OD pair (vehicles of different origins heading to the same destination mix on a link). We
  use the OD's demand *of the class* over the horizon [veh], ``ω[c, w] = Σ_t q_w(t) dt ×
  share_c(w) + δ`` with ``δ = 1e-9`` veh: the AV split on a link then follows the ODs whose AVs
  are on it (an all-human OD's AV shares, which evolve without carrying anyone, do not count),
  and ``δ`` keeps the ratios defined where every OD through a link has no demand of that
  class (then each path counts equally; the link can still hold initial vehicles).
- **Initial vehicles.** A link's initial vehicles of class c are split over its destinations
  in proportion to ``Σ_{paths p of d using l} ω[c, w(p)] / |P_w|`` (the static weights: the
  initial route shares are uniform) and evenly over its cells.
- **Route-choice interval.** ``update_interval_steps = k`` updates the route shares at the end
  of every k-th step with the exponent ``k μ ℓ`` (eqs. 6-7 taken k steps at once); k = 1 is
  the paper.
- **Absent classes.** A class with no demand and no initial vehicles is skipped by the kernel.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, cast

import numpy as np
from numba import njit

from headway.core.arrays.network import Network, readonly_array
from headway.core.engine import layout as lay
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import CRITICAL_DENSITY_MARGIN

__all__ = [
    "SPLIT_WEIGHT_FLOOR_VEH", "Params", "as_params", "demand_table_vps", "initial_vehicles_by_weight",
    "make_params",
]

_T = TypeVar("_T")

SPLIT_WEIGHT_FLOOR_VEH = 1e-9
"""δ in the split weights ω [veh] (module docstring)."""


@dataclass(frozen=True, eq=False)
class Params:
    """Everything constant during an episode. Build with :func:`make_params`.

    Per-cell arrays have shape (K,), per-link (L,), per-OD (W,), per-path (P,), per-slot (M,).
    """

    network: Network
    dt_s: float
    """Time step [s]."""
    horizon_steps: int
    control_interval_steps: int
    update_interval_steps: int
    """Route shares are updated at the end of every this-many steps (1 = the paper)."""
    link_model: Literal["paper", "ctm"]
    mu_per_class: np.ndarray
    """(2,) route-choice rationality [1/s] of (AV, human), paper eqs. 6-7."""
    demand_vps: np.ndarray
    """(horizon_steps + 1, W) OD demand at the start of each step [veh/s]."""
    class_share_per_od: np.ndarray
    """(2, W) share of the OD's demand that is (AV, human) [0-1]."""
    split_weight_veh: np.ndarray
    """(2, W) ω: the weight of an OD's path shares in the node split ratios [veh]."""
    has_class: np.ndarray
    """(2,) whether (AV, human) vehicles can exist in the episode; an absent class is skipped."""
    same_split_weights: bool
    """Whether ω of the two classes are proportional (to 1e-12), so that equal route shares give
    both classes the same split ratios (then computed once; e.g. a single OD pair)."""
    cell_length_m: np.ndarray
    cell_free_flow_speed_mps: np.ndarray
    cell_jam_density_vpm: np.ndarray
    cell_free_flow_time_s: np.ndarray
    cell_max_latency_s: np.ndarray
    initial_vehicles: np.ndarray
    """(2, M) initial vehicles per slot [veh]."""
    initial_log_share: np.ndarray
    """(2, P) initial log route shares (uniform over each OD's paths)."""
    cell_table: np.ndarray
    """(10, K) the per-cell constants packed for the kernel (rows ``layout.C_*``; C_PLATOON is
    1.0 on cells of a ``capacity_model = "platoon"`` link)."""
    link_table: np.ndarray
    """(4, L) AV headway min, max, human headway [m], 1 / length [1/m]."""
    od_table: np.ndarray
    """(4, W) class shares (AV, human), split weights ω (AV, human)."""
    index_flat: np.ndarray
    """The network's index arrays of ``layout.INDEX_NAMES``, concatenated (int64); the kernel
    reads them as the fields of ``phases.Index``."""
    index_offsets: np.ndarray
    """(len(INDEX_NAMES) + 1,) where each index array starts in ``index_flat``."""
    sizes: np.ndarray
    """(4,) destinations; most legs, outgoing links and turns at one node."""
    nominal: Params | None = None
    """For a day's Params (:mod:`headway.core.arrays.days`), the nominal Params it was drawn from
    (its observations are normalised and its rewards scaled by the nominal day); ``None`` for the
    nominal Params that :func:`make_params` builds."""

    def cached(self, key: Hashable, make: Callable[[], _T]) -> _T:
        """The value ``make()`` derived from these parameters, computed on the first call with
        ``key`` and kept on them (a Params is constant, so it holds as long as they live):
        caches live on the object they describe, not in a global cache keyed on its identity
        that would keep it alive. Copies and pickles carry what is kept."""
        store: dict[Hashable, Any] = self.__dict__.setdefault("_derived", {})
        if key not in store:
            store[key] = make()
        return cast(_T, store[key])

    @property
    def horizon_s(self) -> float:
        """Episode length [s]."""
        return self.dt_s * self.horizon_steps

    @property
    def num_decisions(self) -> int:
        """Headway decisions per episode: ``ceil(horizon_steps / control_interval_steps)``
        (the last one may hold for fewer steps)."""
        return -(-self.horizon_steps // self.control_interval_steps)


def demand_table_vps(scenario: Scenario, times_s: np.ndarray) -> np.ndarray:
    """(len(times_s), W) demand of every OD [veh/s]: :meth:`DemandSpec.rate_vps` (linear
    between breakpoints, held outside them, right-continuous at a repeated time), compiled,
    with the same floating-point operations."""
    counts = np.array([len(d.times_s) for d in scenario.demand], dtype=np.int64)
    start = np.zeros(counts.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    times = np.fromiter((x for d in scenario.demand for x in d.times_s), float, int(start[-1]))
    rates = np.fromiter((x for d in scenario.demand for x in d.rates_vps), float, int(start[-1]))
    return _piecewise_linear(np.asarray(times_s, dtype=float), times, rates, start)


@njit(cache=True)
def _piecewise_linear(
    t: np.ndarray, times: np.ndarray, rates: np.ndarray, start: np.ndarray
) -> np.ndarray:
    """Per OD w (breakpoints ``times[start[w]:start[w + 1]]``), :meth:`DemandSpec.rate_vps` at
    the increasing times ``t``: from the last breakpoint i with times[i] <= t towards the next
    (right-continuous at a repeated time). Row by row, so that the (T, W) table is written in
    memory order (a big network's table is over 100 MB)."""
    W = start.shape[0] - 1
    out = np.empty((t.shape[0], W))
    last = start[:W].copy()  # per OD, the last breakpoint passed so far
    for k in range(t.shape[0]):
        tk = t[k]
        row = out[k]
        for w in range(W):
            a, b = start[w], start[w + 1]
            if tk < times[a]:
                row[w] = rates[a]
                continue
            i = last[w]
            while i + 1 < b and times[i + 1] <= tk:
                i += 1
            last[w] = i
            if i == b - 1:
                row[w] = rates[b - 1]
                continue
            frac = (tk - times[i]) / (times[i + 1] - times[i])
            row[w] = rates[i] + frac * (rates[i + 1] - rates[i])
    return out


def make_params(scenario: Scenario, network: Network | None = None) -> Params:
    """Compile a validated scenario into the core's parameters.

    Args:
        scenario: the scenario.
        network: a network already built from ``scenario`` (default: built here from the
            scenario's path sets).
    """
    if network is None:
        network = Network.from_scenario(scenario)
    net = network
    sim = scenario.simulation
    k = scenario.route_choice.update_interval_steps
    T = sim.horizon_steps
    demand = demand_table_vps(scenario, np.arange(T + 1) * sim.dt_s)
    od_av = np.array([d.av_share for d in scenario.demand], dtype=float)
    class_share = np.stack([od_av, 1.0 - od_av])
    class_demand = class_share * (demand[:T].sum(axis=0) * sim.dt_s)
    weight = class_demand + SPLIT_WEIGHT_FLOOR_VEH
    link_initial = np.array(
        [[lk.initial_av for lk in scenario.links], [lk.initial_human for lk in scenario.links]],
        dtype=float,
    )
    has_class = (class_demand.sum(axis=1) > 0) | (link_initial.sum(axis=1) > 0)
    ratio = weight[1] / weight[0]
    same_weights = bool(has_class.all() and np.allclose(ratio, ratio[0], rtol=1e-12, atol=0))

    initial = initial_vehicles_by_weight(net, weight, link_initial)
    n_paths = np.diff(net.od_path_start)
    log_share = -np.log(n_paths.astype(float))[net.path_od]

    cl = net.cell_link
    v = net.link_free_flow_speed_mps[cl]
    length = net.cell_length_m
    jam = net.link_jam_density_vpm[cl]
    fft = length / v
    platoon = np.array([lk.capacity_model == "platoon" for lk in scenario.links], dtype=float)
    cell_table = np.stack([
        length, v, jam, net.link_lanes[cl], net.link_human_headway_m[cl],
        jam * (1.0 - CRITICAL_DENSITY_MARGIN), fft * sim.max_latency_factor,
        net.cell_default_av_share, 1.0 / net.link_length_m[cl], platoon[cl],
    ])
    link_table = np.stack([
        net.link_av_headway_min_m, net.link_av_headway_max_m, net.link_human_headway_m,
        1.0 / net.link_length_m,
    ])
    flat, offsets = _pack_indices(net)
    legs_per_node = np.diff(net.node_leg_start)
    outs_per_node = np.diff(net.node_out_start)
    turns_per_node = np.diff(net.node_turn_start)
    sizes = np.array([
        net.num_destinations,
        max(int(legs_per_node.max(initial=0)), 1),
        max(int(outs_per_node.max(initial=0)), 1),
        max(int(turns_per_node.max(initial=0)), 1),
    ], dtype=np.int64)
    ro = readonly_array
    return Params(
        network=net,
        dt_s=sim.dt_s,
        horizon_steps=T,
        control_interval_steps=sim.control_interval_steps,
        update_interval_steps=k,
        link_model=sim.link_model,
        mu_per_class=ro(np.array([scenario.route_choice.mu_av, scenario.route_choice.mu_human],
                                 dtype=float)),
        demand_vps=ro(demand),
        class_share_per_od=ro(class_share),
        split_weight_veh=ro(weight),
        has_class=ro(has_class),
        same_split_weights=same_weights,
        cell_length_m=ro(length),
        cell_free_flow_speed_mps=ro(v),
        cell_jam_density_vpm=ro(jam),
        cell_free_flow_time_s=ro(fft),
        cell_max_latency_s=ro(fft * sim.max_latency_factor),
        initial_vehicles=ro(initial),
        initial_log_share=ro(np.stack([log_share, log_share])),
        cell_table=ro(cell_table, float),
        link_table=ro(link_table, float),
        od_table=ro(np.concatenate([class_share, weight]), float),
        index_flat=ro(flat),
        index_offsets=ro(offsets),
        sizes=ro(sizes),
    )


def initial_vehicles_by_weight(net: Network, weight: np.ndarray, link_initial: np.ndarray
                               ) -> np.ndarray:
    """(2, M): each link's initial vehicles over its destinations by the static path weights
    (module docstring), evenly over its cells."""
    P = net.num_paths
    lengths = np.diff(net.path_link_start)
    inc_path = np.repeat(np.arange(P), lengths)
    n_paths = np.diff(net.od_path_start).astype(float)
    # LD entry of every path-link incidence: (link, destination of the path's OD).
    inc_link = net.path_links
    inc_dest = net.od_dest[net.path_od[inc_path]]
    ld_of = _ld_index(net, inc_link, inc_dest)
    out = np.zeros((2, net.num_slots))
    slot_link = net.cell_link[net.slot_cell]
    for c in range(2):
        per_path = weight[c][net.path_od] / n_paths[net.path_od]
        g_w = np.bincount(ld_of, weights=per_path[inc_path], minlength=net.ld_link.shape[0])
        link_w = np.bincount(net.ld_link, weights=g_w, minlength=net.num_links)
        frac = g_w / np.where(link_w[net.ld_link] > 0, link_w[net.ld_link], 1.0)
        out[c] = (link_initial[c][slot_link] * frac[net.slot_ld]
                  / net.link_cells[slot_link])
    return out


def _ld_index(net: Network, links: np.ndarray, dests: np.ndarray) -> np.ndarray:
    """Link-destination entry of each (link, destination) pair (which must exist)."""
    R = max(net.num_destinations, 1)
    keys = net.ld_link * R + net.ld_dest  # sorted: entries are numbered link by link
    return np.searchsorted(keys, links * R + dests)


def _pack_indices(net: Network) -> tuple[np.ndarray, np.ndarray]:
    """The index arrays of ``layout.INDEX_NAMES`` as one flat int64 array and offsets (one
    kernel argument instead of thirty: numba checks every argument's type on each call)."""
    # Route choice sets the split ratios only at LD entries with two or more turn entries
    # (route_choice.route_weights); a turn entry that is its LD entry's only one keeps ratio 1.
    te_per_ld = np.diff(net.ld_te_start)
    te_is_split = np.repeat(te_per_ld >= 2, te_per_ld)
    keep = te_is_split[net.path_te]
    path_of_te = np.repeat(np.arange(net.num_paths), np.diff(net.path_te_start))
    split_te_per_path = np.bincount(path_of_te[keep], minlength=net.num_paths)
    extra = {
        "path_split_te_start": np.concatenate([[0], np.cumsum(split_te_per_path)]),
        "path_split_te": net.path_te[keep],
        "split_ld": np.flatnonzero(te_per_ld >= 2),
        "te_unsplit": np.flatnonzero(~te_is_split),
        "link_controllable": net.link_controllable.astype(np.int64),
        "ld_exits": net.ld_exits.astype(np.int64),
        "entry_dest": net.od_dest[net.entry_od],
        "node_merges": net.node_merges.astype(np.int64),
    }
    parts = [np.asarray(extra[n] if n in extra else getattr(net, n), dtype=np.int64)
             for n in lay.INDEX_NAMES]
    offsets = np.zeros(len(parts) + 1, dtype=np.int64)
    np.cumsum([p.shape[0] for p in parts], out=offsets[1:])
    return np.concatenate(parts), offsets


def as_params(scenario_or_params: Scenario | Params) -> Params:
    """``scenario_or_params`` compiled (a :class:`Params` is returned as it is)."""
    if isinstance(scenario_or_params, Params):
        return scenario_or_params
    if isinstance(scenario_or_params, Scenario):
        return make_params(scenario_or_params)
    raise TypeError(f"expected a Scenario or Params, got {type(scenario_or_params).__name__}")
