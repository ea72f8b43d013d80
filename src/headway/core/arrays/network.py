"""The compiled network of the destination-based core: read-only index arrays (docs/model.md).

State layout. Vehicles are stored per *slot* = (cell, destination) and class, not per path:

- Cells ``k = 0..K-1``: link ``l`` has ``cells[l]`` consecutive cells (one in the paper model).
- ``D_l``: the sorted set of destinations of the paths that use link ``l``. A (link,
  destination) pair is a *link-destination entry* ``g`` (G in all), numbered link by link.
- Slots of link ``l``: for each of its cells, one slot per destination of ``D_l``, contiguous:
  ``slot = link_slot_start[l] + cell_in_link * |D_l| + r``. So the slots of one cell are
  contiguous too (``cell_slot_start``), and the slot of the same destination one cell
  downstream is ``slot + |D_l|``. M slots in all.
- *Origin entries* ``e = (OD w, first link j)``: one point queue per entry and class. Entries
  are grouped by their first link into *origin legs* (all the entries that feed link ``j`` from
  its tail node): an origin leg is one incoming leg of the node model.
- *Turns* ``(leg -> link)``: consecutive links of some path (``l -> j``), and each origin leg
  into its first link. *Turn entries* ``te = (g, j)``: a link-destination entry ``g = (l, d)``
  and a next link ``j`` that some path of destination ``d`` takes after ``l``. A turn entry
  moves vehicles from the last-cell slot of ``(l, d)`` to the first-cell slot of ``(j, d)``.
- Paths (route choice, paper eqs. 5-7) stay per path: path -> link incidences (CSR) for the
  path latency, path -> turn-entry incidences (CSR) for the node split weights, and the origin
  entry of every path.
- Node model incidence, per node: incoming legs (links ending at the node, and the node's origin
  legs) and outgoing links (links starting at the node); turns grouped by node with the local
  row (leg) and column (outgoing link) of each. Vehicles whose link ends at their destination
  leave to the node's sink, which is unlimited.

Everything is built with vectorised numpy from a scenario and a path table, so that the path
enumerator is independent of it (:class:`headway.core.scenarios.paths.PathTable`). All arrays are
read-only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from headway.core.scenarios.paths import PathTable
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import ScenarioError

IntArray = np.ndarray
FloatArray = np.ndarray


def readonly_array(a: np.ndarray, dtype: type | None = None) -> np.ndarray:
    """A contiguous, read-only copy or view of ``a`` (compiled tables must not change)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    a.setflags(write=False)
    return a


def _starts(counts: np.ndarray) -> np.ndarray:
    """CSR row starts from row counts: (n + 1,) int64."""
    out = np.zeros(counts.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts, out=out[1:])
    return out


class _Length:
    """A size of the network: the length of one of its arrays, read on access (so it cannot
    disagree with the array)."""

    def __init__(self, array: str, doc: str) -> None:
        self.array = array
        self.__doc__ = doc

    @overload
    def __get__(self, obj: None, owner: type) -> _Length: ...
    @overload
    def __get__(self, obj: object, owner: type) -> int: ...
    def __get__(self, obj: object | None, owner: type) -> int | _Length:
        if obj is None:
            return self
        sized: Any = getattr(obj, self.array)
        return len(sized)


@dataclass(frozen=True, eq=False)
class Network:
    """Index arrays of the destination-based core. Build with :meth:`build`.

    Sizes: N nodes, L links, K cells, R destinations, W OD pairs, P paths, G link-destination
    entries, M slots, E origin entries, O origin legs, Λ = L + O node legs, T turns, TE turn
    entries. Leg ``i < L`` is link ``i`` (its last cell); leg ``L + o`` is origin leg ``o``.
    """

    link_ids: tuple[str, ...]
    node_ids: tuple[str, ...]
    od_names: tuple[str, ...]
    # links (L,)
    link_length_m: FloatArray
    link_lanes: FloatArray
    link_free_flow_speed_mps: FloatArray
    link_jam_density_vpm: FloatArray
    link_human_headway_m: FloatArray
    link_av_headway_min_m: FloatArray
    link_av_headway_max_m: FloatArray
    link_controllable: np.ndarray
    link_cells: IntArray
    link_from: IntArray
    link_to: IntArray
    link_first_cell: IntArray
    """(L + 1,) first cell of each link, then K."""
    link_ld_start: IntArray
    """(L + 1,) first link-destination entry of each link; |D_l| = difference."""
    link_slot_start: IntArray
    """(L + 1,) first slot of each link."""
    # cells (K,)
    cell_link: IntArray
    cell_length_m: FloatArray
    cell_slot_start: IntArray
    """(K + 1,) first slot of each cell."""
    cell_default_av_share: FloatArray
    """AV share assumed on an empty cell: demand-weighted share of the ODs whose paths use it."""
    # destinations (R,) and OD pairs (W,)
    dest_node: IntArray
    od_origin: IntArray
    od_dest: IntArray
    """(W,) destination index (into ``dest_node``) of each OD."""
    od_path_start: IntArray
    """(W + 1,) first path of each OD, then P."""
    # link-destination entries (G,)
    ld_link: IntArray
    ld_dest: IntArray
    ld_exits: np.ndarray
    """True where the link ends at the destination: those vehicles leave to the sink."""
    ld_first_slot: IntArray
    ld_last_slot: IntArray
    ld_te_start: IntArray
    """(G + 1,) first turn entry of each link-destination entry (none when it exits)."""
    # slots (M,)
    slot_cell: IntArray
    slot_ld: IntArray
    # origin entries (E,) and origin legs (O,)
    entry_od: IntArray
    entry_link: IntArray
    entry_slot: IntArray
    """First-cell slot of (first link, destination) that the entry's vehicles enter."""
    oleg_link: IntArray
    """(O,) the first link that each origin leg feeds."""
    oleg_entry_start: IntArray
    """(O + 1,) first entry of each origin leg."""
    # turns (T,), grouped by node; turn entries (TE,), grouped by link-destination entry
    turn_leg: IntArray
    turn_link: IntArray
    turn_in_local: IntArray
    """Row of the turn's leg in its node's leg list."""
    turn_out_local: IntArray
    """Column of the turn's link in its node's outgoing-link list."""
    te_ld: IntArray
    te_turn: IntArray
    te_src_slot: IntArray
    te_dst_slot: IntArray
    # node model incidence
    node_leg_start: IntArray
    """(N + 1,) legs of each node in ``node_legs``."""
    node_legs: IntArray
    node_out_start: IntArray
    """(N + 1,) outgoing links of each node in ``node_out_links``."""
    node_out_links: IntArray
    node_turn_start: IntArray
    """(N + 1,) turns of each node (turns are sorted by node)."""
    node_out_cell: IntArray
    """First cell of each outgoing link, in ``node_out_links`` order (its receiving flow)."""
    node_merges: np.ndarray
    """(N,) whether some outgoing link of the node is fed by two or more legs."""
    # paths (P,)
    path_od: IntArray
    path_entry: IntArray
    path_link_start: IntArray
    path_links: IntArray
    path_te_start: IntArray
    path_te: IntArray
    """Turn entries of each path, in travel order (len(path) - 1 of them)."""

    # ------------------------------------------------------------------------------ sizes
    num_links = _Length("link_ids", "Links L [links].")
    num_nodes = _Length("node_ids", "Nodes [nodes].")
    num_cells = _Length("cell_link", "Cells K over all links [cells].")
    num_destinations = _Length("dest_node", "Destination nodes of the demand [nodes].")
    num_ods = _Length("od_names", "OD pairs W [pairs].")
    num_paths = _Length("path_od", "Paths over all OD pairs [paths].")
    num_slots = _Length("slot_cell", "State slots M, one per (cell, destination of its link) [slots].")
    num_entries = _Length("entry_od", "Origin entries E, one per (OD, first link of its paths) [entries].")

    @property
    def num_legs(self) -> int:
        """Node model legs Λ = L + O: every link, then every origin leg (the entries feeding one first link) [legs]."""
        return self.num_links + int(self.oleg_link.shape[0])

    num_turns = _Length("turn_leg", "Turns T (node leg -> next link) over all nodes [turns].")
    num_turn_entries = _Length(
        "te_ld", "Turn entries TE, one per link-destination entry and next link on its paths [entries].")

    @property
    def cell_index_in_link(self) -> IntArray:
        """(K,) position of each cell in its link, from 0 at the link's start."""
        return np.arange(self.num_cells) - self.link_first_cell[self.cell_link]

    def path_link_ids(self, p: int) -> tuple[str, ...]:
        """The link ids of path ``p`` in travel order."""
        a, b = self.path_link_start[p], self.path_link_start[p + 1]
        return tuple(self.link_ids[i] for i in self.path_links[a:b])

    def path_names(self) -> list[str]:
        """Readable path labels, e.g. ``"0-4-3"`` (link ids joined by dashes)."""
        return ["-".join(self.path_link_ids(p)) for p in range(self.num_paths)]

    # ------------------------------------------------------------------------------ build
    @classmethod
    def from_scenario(cls, s: Scenario) -> Network:
        """The network of a validated scenario, over the path sets its validation enumerated
        (``Scenario.paths``)."""
        return cls.build(s, s.paths)

    @classmethod
    def build(cls, s: Scenario, paths: PathTable) -> Network:
        """Compile the index arrays of a validated scenario and its path set.

        Raises:
            ScenarioError: an OD pair without a path, or a path that does not run from its
                origin to its destination, is not connected, or passes through its
                destination before its end (the destination-based state lets vehicles leave
                where their link reaches their destination).
        """
        L, W, P = len(s.links), len(s.demand), paths.num_paths
        nidx = {n.id: i for i, n in enumerate(s.nodes)}
        link_from = np.array([nidx[lk.from_node] for lk in s.links], dtype=np.int64)
        link_to = np.array([nidx[lk.to_node] for lk in s.links], dtype=np.int64)
        link_cells = np.array([lk.cells for lk in s.links], dtype=np.int64)
        link_first_cell = _starts(link_cells)
        cell_link = np.repeat(np.arange(L, dtype=np.int64), link_cells)
        length = np.array([lk.length_m for lk in s.links], dtype=float)

        od_origin = np.array([nidx[d.origin] for d in s.demand], dtype=np.int64)
        od_dest_node = np.array([nidx[d.destination] for d in s.demand], dtype=np.int64)
        dest_node, od_dest = np.unique(od_dest_node, return_inverse=True)
        R = dest_node.shape[0]
        od_dest = od_dest.astype(np.int64)

        path_od = np.asarray(paths.od, dtype=np.int64)
        path_link_start = np.asarray(paths.offsets, dtype=np.int64)
        path_links = np.asarray(paths.links, dtype=np.int64)
        path_len = np.diff(path_link_start)
        _check_paths(s, path_od, path_len, path_links, path_link_start, link_from, link_to,
                     od_origin, od_dest_node)

        # Path-link incidences.
        inc = _Incidences(
            path=np.repeat(np.arange(P, dtype=np.int64), path_len), link=path_links,
            last=np.zeros(path_links.shape[0], dtype=bool),
            first=np.zeros(path_links.shape[0], dtype=bool), ld=np.empty(0, dtype=np.int64))
        inc.last[path_link_start[1:] - 1] = True
        inc.first[path_link_start[:-1]] = True

        # Link-destination entries, sorted by link then destination.
        ld_key, inc_ld = np.unique(inc.link * R + od_dest[path_od][inc.path], return_inverse=True)
        inc.ld = inc_ld.astype(np.int64)
        ld_link, ld_dest = ld_key // R, ld_key % R
        ld_exits = link_to[ld_link] == dest_node[ld_dest]
        if np.any(ld_exits[inc.ld] & ~inc.last):
            p = int(inc.path[np.flatnonzero(ld_exits[inc.ld] & ~inc.last)[0]])
            ids = "-".join(s.links[i].id for i in path_links[path_link_start[p]:path_link_start[p + 1]])
            raise ScenarioError(s.source, f"demand[{int(path_od[p])}].paths",
                                f"path {ids} passes through its destination before its end")

        arrays: dict[str, np.ndarray] = {
            name: np.array([getattr(lk, attr) for lk in s.links], dtype=float)
            for name, attr in _LINK_FIELDS.items()}
        arrays.update(
            link_length_m=length, link_cells=link_cells, link_from=link_from, link_to=link_to,
            link_first_cell=link_first_cell, cell_link=cell_link,
            cell_length_m=length[cell_link] / link_cells[cell_link],
            link_controllable=np.array([lk.controllable for lk in s.links], dtype=bool),
            cell_default_av_share=_default_av_share(s, inc.link, path_od[inc.path], L, cell_link),
            dest_node=dest_node.astype(np.int64), od_origin=od_origin, od_dest=od_dest,
            od_path_start=_starts(np.bincount(path_od, minlength=W)),
            ld_link=ld_link, ld_dest=ld_dest, ld_exits=ld_exits,
            path_od=path_od, path_link_start=path_link_start, path_links=path_links,
            path_te_start=_starts(path_len - 1))
        _add_slot_and_entry_tables(arrays, inc, W)
        _add_node_tables(arrays, len(nidx))
        return cls(
            link_ids=tuple(lk.id for lk in s.links),
            node_ids=tuple(n.id for n in s.nodes),
            od_names=tuple(f"{d.origin}->{d.destination}" for d in s.demand),
            **{name: readonly_array(v) for name, v in arrays.items()},
        )


#: Network fields copied from every link's spec, by the LinkSpec attribute.
_LINK_FIELDS = {
    "link_lanes": "lanes", "link_free_flow_speed_mps": "free_flow_speed_mps",
    "link_jam_density_vpm": "jam_density_vpm", "link_human_headway_m": "human_headway_m",
    "link_av_headway_min_m": "av_headway_min_m", "link_av_headway_max_m": "av_headway_max_m",
}


@dataclass
class _Incidences:
    """Path-link incidences of :meth:`Network.build`, in path order: the path, the link, whether
    it is the path's first or last link, and its link-destination entry."""

    path: IntArray
    link: IntArray
    last: np.ndarray
    first: np.ndarray
    ld: IntArray


def _add_slot_and_entry_tables(
    a: dict[str, np.ndarray], inc: _Incidences, W: int
) -> None:
    """Slots, turn entries and origin entries of :meth:`Network.build` into ``a``."""
    L, K = a["link_cells"].shape[0], int(a["link_first_cell"][-1])
    link_cells, ld_link = a["link_cells"], a["ld_link"]
    link_nd = np.bincount(ld_link, minlength=L)
    link_ld_start = _starts(link_nd)

    # Slots: per link, cell-major then destination.
    link_slot_start = _starts(link_cells * link_nd)
    M = int(link_slot_start[-1])
    slot_link = np.repeat(np.arange(L, dtype=np.int64), link_cells * link_nd)
    local = np.arange(M, dtype=np.int64) - link_slot_start[slot_link]
    nd_of_slot = np.maximum(link_nd[slot_link], 1)
    slot_cell = a["link_first_cell"][slot_link] + local // nd_of_slot
    ld_first_slot = link_slot_start[ld_link] + (np.arange(ld_link.shape[0]) - link_ld_start[ld_link])
    ld_last_slot = ld_first_slot + (link_cells[ld_link] - 1) * link_nd[ld_link]

    # Turn entries (g, next link) from consecutive incidences.
    nxt = np.flatnonzero(~inc.last)
    te_key, path_te = np.unique(inc.ld[nxt] * L + inc.link[nxt + 1], return_inverse=True)
    path_te = path_te.astype(np.int64)
    te_ld = te_key // L
    te_dst_ld = np.empty(te_key.shape[0], dtype=np.int64)
    te_dst_ld[path_te] = inc.ld[nxt + 1]

    # Origin entries (first link j, OD w), grouped into origin legs by j.
    first = np.flatnonzero(inc.first)
    entry_key, path_entry = np.unique(inc.link[first] * W + a["path_od"], return_inverse=True)
    path_entry = path_entry.astype(np.int64)
    entry_link = entry_key // W
    entry_ld = np.empty(entry_key.shape[0], dtype=np.int64)
    entry_ld[path_entry] = inc.ld[first]
    oleg_link, entry_oleg = np.unique(entry_link, return_inverse=True)
    a.update(
        link_ld_start=link_ld_start, link_slot_start=link_slot_start,
        cell_slot_start=_starts(np.bincount(slot_cell, minlength=K)),
        slot_cell=slot_cell, slot_ld=link_ld_start[slot_link] + local % nd_of_slot,
        ld_first_slot=ld_first_slot, ld_last_slot=ld_last_slot,
        ld_te_start=_starts(np.bincount(te_ld, minlength=ld_link.shape[0])),
        te_ld=te_ld, te_next=te_key % L, te_src_slot=ld_last_slot[te_ld],
        te_dst_slot=ld_first_slot[te_dst_ld], path_te=path_te,
        entry_od=entry_key % W, entry_link=entry_link, entry_slot=ld_first_slot[entry_ld],
        path_entry=path_entry, oleg_link=oleg_link,
        oleg_entry_start=_starts(np.bincount(entry_oleg, minlength=oleg_link.shape[0])),
        link_nd=link_nd)


def _add_node_tables(a: dict[str, np.ndarray], N: int) -> None:
    """Node legs, outgoing links and turns of :meth:`Network.build` into ``a`` (it removes the
    working arrays ``te_next`` and ``link_nd`` that are no Network fields)."""
    link_from, link_to, oleg_link = a["link_from"], a["link_to"], a["oleg_link"]
    L, n_olegs = link_from.shape[0], oleg_link.shape[0]
    te_next, link_nd = a.pop("te_next"), a.pop("link_nd")

    # Node legs: used links (at their head node) and origin legs (at their tail node).
    used = link_nd > 0
    legs = np.concatenate([np.flatnonzero(used), L + np.arange(n_olegs, dtype=np.int64)])
    leg_node_all = np.concatenate([link_to, link_from[oleg_link]])
    node_legs = legs[np.argsort(leg_node_all[legs], kind="stable")]
    node_leg_start = _starts(np.bincount(leg_node_all[node_legs], minlength=N))
    leg_local = np.full(L + n_olegs, -1, dtype=np.int64)
    leg_local[node_legs] = np.arange(node_legs.shape[0]) - node_leg_start[
        leg_node_all[node_legs]]
    outs = np.flatnonzero(used)
    outs = outs[np.argsort(link_from[outs], kind="stable")]
    node_out_start = _starts(np.bincount(link_from[outs], minlength=N))
    out_local = np.full(L, -1, dtype=np.int64)
    out_local[outs] = np.arange(outs.shape[0]) - node_out_start[link_from[outs]]

    # Turns: link turns (l -> j) from the turn entries, then origin-leg turns; by node.
    link_turn_key, te_turn_link = np.unique(a["ld_link"][a["te_ld"]] * L + te_next,
                                            return_inverse=True)
    t_leg = np.concatenate([link_turn_key // L, L + np.arange(n_olegs, dtype=np.int64)])
    t_link = np.concatenate([link_turn_key % L, oleg_link])
    t_order = np.lexsort((out_local[t_link], leg_local[t_leg], link_from[t_link]))
    rank = np.empty_like(t_order)
    rank[t_order] = np.arange(t_order.shape[0])
    turn_leg, turn_link = t_leg[t_order], t_link[t_order]
    feeders = np.bincount(turn_link, minlength=L)  # legs feeding each link
    node_merges = np.zeros(N, dtype=bool)
    node_merges[link_from[feeders > 1]] = True
    a.update(
        turn_leg=turn_leg, turn_link=turn_link, turn_in_local=leg_local[turn_leg],
        turn_out_local=out_local[turn_link], te_turn=rank[te_turn_link],
        node_leg_start=node_leg_start, node_legs=node_legs, node_out_start=node_out_start,
        node_out_links=outs, node_turn_start=_starts(np.bincount(link_from[turn_link], minlength=N)),
        node_out_cell=a["link_first_cell"][outs], node_merges=node_merges)


def _check_paths(
    s: Scenario, path_od: IntArray, path_len: IntArray, links: IntArray, start: IntArray,
    link_from: IntArray, link_to: IntArray, od_origin: IntArray, od_dest_node: IntArray,
) -> None:
    """Raise :class:`ScenarioError` for a path set the core cannot use (vectorised)."""
    W = len(s.demand)
    if path_od.shape[0] and np.any(np.diff(path_od) < 0):
        raise ValueError("PathTable.od must be non-decreasing (an OD's paths contiguous)")
    if np.any(path_len < 1):
        raise ValueError("PathTable: every path needs at least one link")
    counts = np.bincount(path_od, minlength=W)
    if np.any(counts == 0):
        w = int(np.flatnonzero(counts == 0)[0])
        d = s.demand[w]
        raise ScenarioError(s.source, f"demand[{w}]",
                            f"no path from {d.origin!r} to {d.destination!r}")
    bad = np.flatnonzero(
        (link_from[links[start[:-1]]] != od_origin[path_od])
        | (link_to[links[start[1:] - 1]] != od_dest_node[path_od])
    )
    within = np.ones(links.shape[0], dtype=bool)
    within[start[1:] - 1] = False
    idx = np.flatnonzero(within)
    broken = idx[link_to[links[idx]] != link_from[links[idx + 1]]]
    if broken.shape[0]:
        bad = np.union1d(bad, np.searchsorted(start, broken, side="right") - 1)
    if bad.shape[0]:
        p = int(bad[0])
        raise ScenarioError(
            s.source, f"demand[{int(path_od[p])}].paths",
            f"path {'-'.join(s.links[i].id for i in links[start[p]:start[p + 1]])} does not "
            "run from the OD's origin to its destination along consecutive links",
        )


def _default_av_share(
    s: Scenario, inc_link: IntArray, inc_od: IntArray, L: int, cell_link: IntArray
) -> FloatArray:
    """Per cell: the AV share of the ODs whose paths use the cell's link, weighted by the OD's
    demand (sum of its rate breakpoints, as the path-slot core) and counted once per path;
    the network-wide share where no path uses the link (docs/model.md, deviation 7)."""
    od_share = np.array([d.av_share for d in s.demand], dtype=float)
    od_weight = np.array([max(sum(d.rates_vps), 1e-12) for d in s.demand], dtype=float)
    num = np.zeros(L)
    den = np.zeros(L)
    np.add.at(num, inc_link, od_weight[inc_od] * od_share[inc_od])
    np.add.at(den, inc_link, od_weight[inc_od])
    fallback = float(np.average(od_share, weights=od_weight))
    per_link = np.where(den > 0, num / np.maximum(den, 1e-300), fallback)
    return per_link[cell_link]
