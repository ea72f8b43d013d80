"""The constants of the differentiable twin, read from :class:`headway.core.arrays.params.Params`
with numpy only: the same per-cell, per-link and per-OD numbers as the compiled kernel, and the
index maps that turn the kernel's loops into gathers and scatter-adds (docs/model.md, "The
differentiable twin").

Everything here is SI: metres, seconds, vehicles. No JAX or torch is imported: the backends
(:mod:`headway.twin.jax_twin`, :mod:`headway.twin.torch_twin`) convert these arrays once.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from headway.core.arrays.network import Network
from headway.core.arrays.params import Params
from headway.core.engine import layout as lay
from headway.core.scenarios.spec import CRITICAL_DENSITY_MARGIN

__all__ = ["TwinTables", "twin_tables"]


@dataclass(frozen=True, eq=False)
class TwinTables:
    """Per-episode constants and index maps of the twin (sizes as in
    :class:`headway.core.arrays.network.Network`: K cells, L links, M slots, E origin entries,
    O origin legs, Λ = L + O legs, T turns, TE turn entries, W OD pairs, P paths,
    R destinations)."""

    dt_s: float
    """Time step [s]."""
    horizon_steps: int
    update_interval_steps: int
    is_ctm: bool
    num_legs: int
    max_legs_per_node: int
    """Passes of the node model: every pass fixes at least one leg of each node."""
    mu_per_class: np.ndarray
    """(2,) route-choice rationality (AV, human) [1/s]."""
    has_class: np.ndarray
    """(2,) bool: whether the class exists in the episode (route choice skips an absent one)."""
    same_route: bool
    """Both classes present with equal μ: their shares are equal at every step (they start
    uniform and see the same path latencies), so route choice is computed once."""
    same_split_weights: bool
    """The classes' split weights ω are proportional: equal shares give equal split ratios."""
    demand_vps: np.ndarray
    """(horizon_steps + 1, W) OD demand at the start of each step [veh/s]."""
    class_share: np.ndarray
    """(2, W) share of each OD's demand that is (AV, human)."""
    split_weight_veh: np.ndarray
    """(2, W) the split weights ω [veh]."""
    # cells (K,)
    cell_length_m: np.ndarray
    cell_free_flow_speed_mps: np.ndarray
    cell_jam_density_vpm: np.ndarray
    cell_lanes: np.ndarray
    cell_human_headway_m: np.ndarray
    cell_max_critical_vpm: np.ndarray
    """Critical density clamp (1 - CRITICAL_DENSITY_MARGIN) × jam [veh/m]."""
    cell_max_latency_s: np.ndarray
    cell_default_av_share: np.ndarray
    cell_inv_link_length_per_m: np.ndarray
    """1 / length of the cell's link [1/m] (eq. 8's link density)."""
    cell_platoon: np.ndarray
    """(K,) bool: the cell's link has ``capacity_model = "platoon"`` (eq. 1 with α² for α)."""
    cell_link: np.ndarray
    cell_next: np.ndarray
    """(K,) the next cell in the same link, or -1 for a link's last cell."""
    cell_next_index: np.ndarray
    """(K,) ``cell_next`` with 0 for a link's last cell (an index to gather, then ignore)."""
    # links (L,)
    link_headway_min_m: np.ndarray
    link_headway_max_m: np.ndarray
    link_human_headway_m: np.ndarray
    link_controllable: np.ndarray
    link_last_cell: np.ndarray
    # slots (M,)
    slot_cell: np.ndarray
    slot_in_last_cell: np.ndarray
    slot_exits: np.ndarray
    """True for a last-cell slot whose link ends at the slot's destination."""
    slot_link: np.ndarray
    slot_dest: np.ndarray
    inner_src: np.ndarray
    """Slots not in their link's last cell, and (``inner_dst``) the slot one cell downstream."""
    inner_dst: np.ndarray
    # turn entries (TE,)
    te_src: np.ndarray
    te_dst: np.ndarray
    te_turn: np.ndarray
    te_ld: np.ndarray
    te_split: np.ndarray
    """True where the turn entry's LD entry has two or more turn entries (a ratio to compute)."""
    num_ld: int
    # origin entries (E,) and legs
    entry_od: np.ndarray
    entry_dest: np.ndarray
    entry_slot: np.ndarray
    entry_oleg: np.ndarray
    entry_leg: np.ndarray
    """(E,) each entry's origin leg among all legs (after the L link legs)."""
    oleg_first_cell: np.ndarray
    # turns (T,)
    turn_leg: np.ndarray
    turn_out_cell: np.ndarray
    turn_is_merge: np.ndarray
    """True for the turns of nodes where some outgoing link has two or more legs."""
    # the node model's merge nodes: their legs, outgoing links and turns, numbered locally
    merge_leg: np.ndarray
    """Global leg index of each leg of a merge node."""
    merge_leg_node: np.ndarray
    merge_out_cell: np.ndarray
    merge_out_node: np.ndarray
    merge_turn: np.ndarray
    """Global turn index of each turn of a merge node, with its local leg and outgoing link."""
    merge_turn_leg: np.ndarray
    merge_turn_out: np.ndarray
    merge_turn_node: np.ndarray
    num_merge_nodes: int
    # paths (P,)
    path_od: np.ndarray
    path_entry: np.ndarray
    path_link_path: np.ndarray
    """Path of each path-link incidence, and (``path_link_link``) its link."""
    path_link_link: np.ndarray
    path_te_path: np.ndarray
    """Path of each path-turn-entry incidence on a split LD entry, and its turn entry."""
    path_te_te: np.ndarray
    num_ods: int
    num_dests: int
    initial_vehicles: np.ndarray
    """(2, M) initial vehicles per slot [veh]."""
    initial_log_share: np.ndarray
    """(2, P) initial log route shares."""

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array field, by name (what a backend converts)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)}


def twin_tables(params: Params) -> TwinTables:
    """The twin's constants for ``params`` (the kernel's, unpacked into named arrays)."""
    net = params.network
    return TwinTables(
        dt_s=float(params.dt_s),
        horizon_steps=int(params.horizon_steps),
        update_interval_steps=int(params.update_interval_steps),
        is_ctm=params.link_model == "ctm",
        num_legs=net.num_legs,
        mu_per_class=np.asarray(params.mu_per_class, dtype=float),
        has_class=np.asarray(params.has_class, dtype=bool),
        same_route=bool(params.has_class.all() and params.mu_per_class[0] == params.mu_per_class[1]
                        and np.array_equal(params.initial_log_share[0],
                                           params.initial_log_share[1])),
        same_split_weights=bool(params.same_split_weights),
        demand_vps=np.asarray(params.demand_vps, dtype=float),
        class_share=np.asarray(params.class_share_per_od, dtype=float),
        split_weight_veh=np.asarray(params.split_weight_veh, dtype=float),
        num_ods=net.num_ods,
        num_dests=net.num_destinations,
        initial_vehicles=np.asarray(params.initial_vehicles, dtype=float),
        initial_log_share=np.asarray(params.initial_log_share, dtype=float),
        **_cell_tables(params),
        **_node_tables(net),
        **_path_tables(net),
    )


def _cell_tables(params: Params) -> dict[str, Any]:
    """The per-cell, per-link, per-slot and per-turn-entry fields of :class:`TwinTables`."""
    net = params.network
    K = net.num_cells
    first = np.asarray(net.link_first_cell)
    last_cell = first[1:] - 1
    cell_link = np.asarray(net.cell_link)
    cell_next = np.arange(K) + 1
    cell_next[last_cell] = -1
    slot_cell = np.asarray(net.slot_cell)
    slot_ld = np.asarray(net.slot_ld)
    slot_link = cell_link[slot_cell]
    in_last = cell_next[slot_cell] < 0
    nd = np.diff(net.link_ld_start)
    inner_src = np.flatnonzero(~in_last)
    inner_dst = inner_src + nd[slot_link[inner_src]]
    te_per_ld = np.diff(net.ld_te_start)
    te_ld = np.repeat(np.arange(te_per_ld.shape[0]), te_per_ld)
    # origin legs of the entries (entries are grouped by leg)
    entry_oleg = np.repeat(np.arange(net.oleg_link.shape[0]), np.diff(net.oleg_entry_start))
    # path -> split turn entries (the kernel's path_split_te: only LD entries with >= 2 TEs)
    te_split = np.repeat(te_per_ld >= 2, te_per_ld)
    v = np.asarray(net.link_free_flow_speed_mps)[cell_link]
    jam = np.asarray(net.link_jam_density_vpm)[cell_link]
    i64 = np.int64
    return dict(
        cell_length_m=np.asarray(net.cell_length_m, dtype=float),
        cell_free_flow_speed_mps=v,
        cell_jam_density_vpm=jam,
        cell_lanes=np.asarray(net.link_lanes, dtype=float)[cell_link],
        cell_human_headway_m=np.asarray(net.link_human_headway_m, dtype=float)[cell_link],
        cell_max_critical_vpm=jam * (1.0 - CRITICAL_DENSITY_MARGIN),
        cell_max_latency_s=np.asarray(params.cell_max_latency_s, dtype=float),
        cell_default_av_share=np.asarray(net.cell_default_av_share, dtype=float),
        cell_inv_link_length_per_m=1.0 / np.asarray(net.link_length_m)[cell_link],
        cell_platoon=np.asarray(params.cell_table[lay.C_PLATOON]) != 0.0,
        cell_link=cell_link.astype(i64),
        cell_next=cell_next.astype(i64),
        cell_next_index=np.where(cell_next >= 0, cell_next, 0).astype(i64),
        link_headway_min_m=np.asarray(net.link_av_headway_min_m, dtype=float),
        link_headway_max_m=np.asarray(net.link_av_headway_max_m, dtype=float),
        link_human_headway_m=np.asarray(net.link_human_headway_m, dtype=float),
        link_controllable=np.asarray(net.link_controllable, dtype=bool),
        link_last_cell=last_cell.astype(i64),
        slot_cell=slot_cell.astype(i64),
        slot_in_last_cell=in_last,
        slot_exits=in_last & np.asarray(net.ld_exits, dtype=bool)[slot_ld],
        slot_link=slot_link.astype(i64),
        slot_dest=np.asarray(net.ld_dest)[slot_ld].astype(i64),
        inner_src=inner_src.astype(i64),
        inner_dst=inner_dst.astype(i64),
        te_src=np.asarray(net.te_src_slot, dtype=i64),
        te_dst=np.asarray(net.te_dst_slot, dtype=i64),
        te_turn=np.asarray(net.te_turn, dtype=i64),
        te_ld=te_ld.astype(i64),
        te_split=te_split,
        num_ld=int(te_per_ld.shape[0]),
        entry_od=np.asarray(net.entry_od, dtype=i64),
        entry_dest=np.asarray(net.od_dest, dtype=i64)[net.entry_od],
        entry_slot=np.asarray(net.entry_slot, dtype=i64),
        entry_oleg=entry_oleg.astype(i64),
        entry_leg=(net.num_links + entry_oleg).astype(i64),
        oleg_first_cell=first[net.oleg_link].astype(i64),
    )


def _node_tables(net: Network) -> dict[str, Any]:
    """The per-turn and per-merge-node fields of :class:`TwinTables` (node model, step 5)."""
    n_nodes = net.node_leg_start.shape[0] - 1
    turn_node = np.repeat(np.arange(n_nodes), np.diff(net.node_turn_start))
    turn_leg = net.node_legs[net.node_leg_start[turn_node] + net.turn_in_local]
    turn_out_cell = net.node_out_cell[net.node_out_start[turn_node] + net.turn_out_local]
    merges = np.asarray(net.node_merges, dtype=bool)
    turn_is_merge = merges[turn_node]
    merge_nodes = np.flatnonzero(merges)
    node_local = np.full(n_nodes, -1)
    node_local[merge_nodes] = np.arange(merge_nodes.shape[0])
    leg_counts = np.diff(net.node_leg_start)[merge_nodes]
    out_counts = np.diff(net.node_out_start)[merge_nodes]
    merge_leg = np.concatenate([net.node_legs[net.node_leg_start[n]:net.node_leg_start[n + 1]]
                                for n in merge_nodes] or [np.zeros(0, np.int64)])
    merge_out_cell = np.concatenate(
        [net.node_out_cell[net.node_out_start[n]:net.node_out_start[n + 1]]
         for n in merge_nodes] or [np.zeros(0, np.int64)])
    leg_base = np.concatenate([[0], np.cumsum(leg_counts)])
    out_base = np.concatenate([[0], np.cumsum(out_counts)])
    merge_turn = np.flatnonzero(turn_is_merge)
    mt_node = node_local[turn_node[merge_turn]]
    i64 = np.int64
    return dict(
        max_legs_per_node=int(leg_counts.max(initial=1)),
        turn_leg=turn_leg.astype(i64),
        turn_out_cell=turn_out_cell.astype(i64),
        turn_is_merge=turn_is_merge,
        merge_leg=merge_leg.astype(i64),
        merge_leg_node=np.repeat(np.arange(merge_nodes.shape[0]), leg_counts).astype(i64),
        merge_out_cell=merge_out_cell.astype(i64),
        merge_out_node=np.repeat(np.arange(merge_nodes.shape[0]), out_counts).astype(i64),
        merge_turn=merge_turn.astype(i64),
        merge_turn_leg=(leg_base[mt_node] + net.turn_in_local[merge_turn]).astype(i64),
        merge_turn_out=(out_base[mt_node] + net.turn_out_local[merge_turn]).astype(i64),
        merge_turn_node=mt_node.astype(i64),
        num_merge_nodes=int(merge_nodes.shape[0]),
    )


def _path_tables(net: Network) -> dict[str, Any]:
    """The per-path fields of :class:`TwinTables` (route choice, step 7)."""
    te_per_ld = np.diff(net.ld_te_start)
    te_split = np.repeat(te_per_ld >= 2, te_per_ld)
    path_lengths = np.diff(net.path_link_start)
    path_te_path = np.repeat(np.arange(net.num_paths), np.diff(net.path_te_start))
    keep = te_split[net.path_te]
    i64 = np.int64
    return dict(
        path_od=np.asarray(net.path_od, dtype=i64),
        path_entry=np.asarray(net.path_entry, dtype=i64),
        path_link_path=np.repeat(np.arange(net.num_paths), path_lengths).astype(i64),
        path_link_link=np.asarray(net.path_links, dtype=i64),
        path_te_path=path_te_path[keep].astype(i64),
        path_te_te=np.asarray(net.path_te)[keep].astype(i64),
    )
