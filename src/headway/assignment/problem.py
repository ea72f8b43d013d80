"""The pieces of the static assignment (:mod:`headway.assignment.equilibrium`): BPR link costs,
the shortest-path graph with zone sinks, the OD path sets and the validated problem."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from headway.assignment.tntp import TntpNetwork, TntpTrips

__all__ = ["Graph", "PathSet", "Problem", "relative_gap", "segment_logsumexp", "segment_min"]

#: Paths with log-share below this are dropped when the path set is rebuilt.
PRUNE_LOG_SHARE = -40.0


def relative_gap(tstt: float, sptt: float) -> float:
    """``(TSTT - SPTT) / TSTT``; 0 when TSTT is 0 (every path costs nothing)."""
    return 0.0 if tstt <= 0.0 else (tstt - sptt) / tstt



class Graph:
    """Shortest-path graph with zone sink copies, and the link lookup used to trace paths."""

    def __init__(self, network: TntpNetwork) -> None:
        n = network.num_nodes
        tail = network.init_node - 1
        head = network.term_node - 1
        num_zone_nodes = max(network.first_thru_node - 1, 0)
        # Links into zone z end at the sink copy n + z, which has no outgoing links: no path can
        # pass through a zone, but any path can end at one.
        into_zone = head < num_zone_nodes
        head = np.where(into_zone, n + head, head)
        self.num_nodes = n + num_zone_nodes
        self.num_zone_nodes = num_zone_nodes
        self.n_orig = n
        keys = tail * self.num_nodes + head
        uniq, inverse = np.unique(keys, return_inverse=True)
        self.pair_keys = uniq
        self.link_pair = inverse  # link -> index of its (tail, head) pair
        self.has_parallel = uniq.shape[0] < keys.shape[0]
        self.pair_link = np.empty(uniq.shape[0], dtype=np.int64)
        self.pair_link[inverse] = np.arange(keys.shape[0])  # valid when there are no parallels
        rows = uniq // self.num_nodes
        indptr = np.searchsorted(rows, np.arange(self.num_nodes + 1)).astype(np.int32)
        indices = (uniq % self.num_nodes).astype(np.int32)
        # csgraph treats explicitly stored zeros of a sparse matrix as edges, so zero-cost links
        # (Chicago-Sketch connectors) stay in the graph.
        self._indptr = indptr
        self._indices = indices

    def node_index(self, node_id: np.ndarray, *, as_destination: bool) -> np.ndarray:
        """0-based graph index of 1-based node ids; destinations that are zones use the sink."""
        idx = node_id - 1
        if as_destination:
            idx = np.where(idx < self.num_zone_nodes, self.n_orig + idx, idx)
        return idx

    def shortest(
        self, link_cost: np.ndarray, sources: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distances and predecessors from each source at the given link costs."""
        if self.has_parallel:
            # Keep the cheapest of parallel links: sort by (pair, cost), first of each pair wins.
            order = np.lexsort((link_cost, self.link_pair))
            first = np.ones(order.shape[0], dtype=bool)
            first[1:] = self.link_pair[order[1:]] != self.link_pair[order[:-1]]
            self.pair_link = order[first]
        data = link_cost[self.pair_link]
        graph = sp.csr_matrix(
            (data, self._indices, self._indptr), shape=(self.num_nodes, self.num_nodes)
        )
        dist, pred = dijkstra(graph, directed=True, indices=sources, return_predecessors=True)
        return dist, pred

    def trace(
        self, pred: np.ndarray, rows: np.ndarray, sources: np.ndarray, targets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Trace paths in the predecessor trees, all at once.

        Returns ``(which, link)``: incidence entries, ``which[i]`` indexing ``targets``.
        """
        cur = targets.copy()
        which_parts: list[np.ndarray] = []
        link_parts: list[np.ndarray] = []
        active = np.flatnonzero(cur != sources)
        while active.size:
            prev = pred[rows[active], cur[active]].astype(np.int64)
            if np.any(prev < 0):
                raise RuntimeError("broken predecessor tree (unreachable destination)")
            pair = np.searchsorted(self.pair_keys, prev * self.num_nodes + cur[active])
            which_parts.append(active)
            link_parts.append(self.pair_link[pair])
            cur[active] = prev
            active = active[prev != sources[active]]
        if not which_parts:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        return np.concatenate(which_parts), np.concatenate(link_parts)


def segment_logsumexp(values: np.ndarray, group: np.ndarray, num_groups: int) -> np.ndarray:
    """Per-group ``log(sum(exp(values)))``, stabilised by the group maximum."""
    top = np.full(num_groups, -np.inf)
    np.maximum.at(top, group, values)
    top = np.where(np.isfinite(top), top, 0.0)
    total = np.bincount(group, weights=np.exp(values - top[group]), minlength=num_groups)
    with np.errstate(divide="ignore"):
        return top + np.log(total)


def segment_min(values: np.ndarray, group: np.ndarray, num_groups: int) -> np.ndarray:
    out = np.full(num_groups, np.inf)
    np.minimum.at(out, group, values)
    return out


class PathSet:
    """All OD path sets: path -> OD, log-shares, and the path-link incidence (scipy.sparse).

    Incidence entries ``(ent_path, ent_link)`` are kept sorted by path, so the CSR matrix is built
    without a sort. The per-OD Newton curvature needs each OD's link-flow change, i.e. path
    changes summed within (OD, link) groups; the entries' (OD, link) keys are kept in sorted order
    too (``_order``, ``_sorted_key``) and merged with each iteration's new entries in linear time,
    instead of sorting all entries again (that sort dominated on Chicago-Sketch).
    """

    def __init__(self, num_links: int, num_od: int) -> None:
        self.num_links = num_links
        self.num_od = num_od
        self.path_od = np.empty(0, np.int64)
        self.log_share = np.empty(0, np.float64)
        self.ent_path = np.empty(0, np.int64)
        self.ent_link = np.empty(0, np.int64)
        self._order = np.empty(0, np.int64)  # entry ids in increasing (OD, link) key order
        self._sorted_key = np.empty(0, np.int64)

    @property
    def num_paths(self) -> int:
        return int(self.path_od.shape[0])

    def add(
        self, od: np.ndarray, log_share: np.ndarray, which: np.ndarray, link: np.ndarray
    ) -> None:
        """Append paths (``which`` indexes ``od``), prune negligible ones, rebuild the matrices."""
        keep = self.log_share >= PRUNE_LOG_SHARE
        if not keep.all():
            new_id = np.cumsum(keep) - 1
            ent_keep = keep[self.ent_path]
            new_ent_id = np.cumsum(ent_keep) - 1
            kept_sorted = ent_keep[self._order]
            self._order = new_ent_id[self._order[kept_sorted]]
            self._sorted_key = self._sorted_key[kept_sorted]
            self.ent_path = new_id[self.ent_path[ent_keep]]
            self.ent_link = self.ent_link[ent_keep]
            self.path_od = self.path_od[keep]
            self.log_share = self.log_share[keep]
        base_path, base_ent = self.num_paths, self.ent_path.shape[0]
        by_path = np.argsort(which, kind="stable")
        which, link = which[by_path], link[by_path]
        self.path_od = np.concatenate([self.path_od, od])
        self.log_share = np.concatenate([self.log_share, log_share])
        self.ent_path = np.concatenate([self.ent_path, base_path + which])
        self.ent_link = np.concatenate([self.ent_link, link])

        counts = np.bincount(self.ent_path, minlength=self.num_paths)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        ones = np.ones(self.ent_path.shape[0])
        shape = (self.num_paths, self.num_links)
        self.incidence = sp.csr_matrix((ones, self.ent_link, indptr), shape=shape)
        self.incidence_t = self.incidence.T.tocsr()

        new_key = od[which] * self.num_links + link
        by_key = np.argsort(new_key, kind="stable")
        at = np.searchsorted(self._sorted_key, new_key[by_key], side="right")
        self._sorted_key = np.insert(self._sorted_key, at, new_key[by_key])
        self._order = np.insert(self._order, at, base_ent + by_key)
        starts = np.empty(self._sorted_key.shape[0], dtype=bool)
        starts[:1] = True
        starts[1:] = self._sorted_key[1:] != self._sorted_key[:-1]
        self.ent_group = np.empty(self._order.shape[0], dtype=np.int64)
        self.ent_group[self._order] = np.cumsum(starts) - 1
        group_key = self._sorted_key[starts]
        self.group_od = group_key // self.num_links
        self.group_link = group_key % self.num_links

    def od_link_change(self, path_change: np.ndarray) -> np.ndarray:
        """Per (OD, link) group: ``sum_{p in w} delta_lp path_change_p`` (see ``group_*``)."""
        return np.bincount(
            self.ent_group, weights=path_change[self.ent_path], minlength=self.group_od.shape[0]
        )

    def od_link_quadratic(self, path_change: np.ndarray, link_weight: np.ndarray) -> np.ndarray:
        """Per OD: ``sum_l link_weight_l (sum_{p in w} delta_lp path_change_p)^2``."""
        per_group = self.od_link_change(path_change)
        return np.bincount(
            self.group_od,
            weights=link_weight[self.group_link] * per_group**2,
            minlength=self.num_od,
        )


class Problem:
    """The validated instance: BPR parameters, OD demand, shortest-path graph and OD endpoints."""

    def __init__(self, network: TntpNetwork, trips: TntpTrips) -> None:
        for name, ids in (("origin", trips.origin), ("destination", trips.destination)):
            bad = (ids < 1) | (ids > network.num_nodes)
            if bad.any():
                raise ValueError(
                    f"{trips.path}: {name} {int(ids[bad][0])} is not a node of {network.path} "
                    f"(1..{network.num_nodes})"
                )
        self.network = network
        self.num_links = network.num_links
        real = trips.origin != trips.destination  # intra-zonal trips use no link
        self.demand = trips.flow[real].astype(np.float64)  # [veh/h]
        self.od_origin = trips.origin[real]
        self.od_dest = trips.destination[real]
        self.num_od = int(self.demand.shape[0])
        self.graph = Graph(network)
        sources = self.graph.node_index(self.od_origin, as_destination=False)
        self.sources, self.od_row = np.unique(sources, return_inverse=True)
        self.od_source = self.sources[self.od_row]
        self.od_target = self.graph.node_index(self.od_dest, as_destination=True)

    def cost(self, x: np.ndarray) -> np.ndarray:
        """BPR link times [min] at link flows ``x`` [veh/h]."""
        return self.network.link_cost(x)

    def slope(self, x: np.ndarray) -> np.ndarray:
        """BPR ``dt/dx`` [min per veh/h] at link flows ``x``."""
        # power < 1 at zero flow gives inf: the step cap (_MAX_EXPONENT) takes over there.
        return self.network.link_cost_slope(x)

    def shortest(self, link_cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shortest-path cost per OD [min] and the predecessor trees (one row per origin)."""
        dist, pred = self.graph.shortest(link_cost, self.sources)
        pi = dist[self.od_row, self.od_target]
        if not np.all(np.isfinite(pi)):
            w = int(np.flatnonzero(~np.isfinite(pi))[0])
            raise ValueError(
                f"{self.network.path}: no path from node {int(self.od_origin[w])} to node "
                f"{int(self.od_dest[w])} (zones may not be passed through)"
            )
        return pi, pred

    def trace(self, pred: np.ndarray, ods: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Incidence entries ``(which, link)`` of the shortest paths of OD pairs ``ods``."""
        return self.graph.trace(
            pred, self.od_row[ods], self.od_source[ods], self.od_target[ods]
        )


class SystemOptimumProblem(Problem):
    """The same instance with marginal link costs ``t(x) + x t'(x)`` [min]: a user
    equilibrium under them is the system optimum (minimum ``TSTT = Σ_l x_l t_l(x_l)``), since
    their Beckmann potential ``∫ (t + s t') ds`` is ``x t(x)``, TSTT itself."""

    def cost(self, x: np.ndarray) -> np.ndarray:
        return self.network.link_cost(x) + x * self.network.link_cost_slope(x)

    def slope(self, x: np.ndarray) -> np.ndarray:
        """``d/dx (t + x t') = 2 t' + x t''`` [min per veh/h]."""
        net = self.network
        xs = np.asarray(x, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            second = (net.free_flow_time * net.b * net.power * (net.power - 1.0)
                      * (xs / net.capacity) ** (net.power - 2.0) / net.capacity**2)
        second = np.where(np.isfinite(second), second, 0.0)
        return 2.0 * net.link_cost_slope(xs) + xs * second
