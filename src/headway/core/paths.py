"""Path sets: the routes drivers of each OD pair choose among (paper eqs. 5-7).

:func:`enumerate_paths` runs once per scenario, when the :class:`headway.core.scenario.Scenario`
is built and validated; the scenario keeps the result (``Scenario.paths``) for the network.
"""

from __future__ import annotations

from itertools import islice

import networkx as nx

from headway.core.spec import DemandSpec, ScenarioFields

__all__ = ["PathSet", "enumerate_paths"]

#: The paths of one OD pair, each a tuple of link ids.
PathSet = tuple[tuple[str, ...], ...]


def _graph(s: ScenarioFields) -> nx.MultiDiGraph:
    g = nx.MultiDiGraph()
    g.add_nodes_from(n.id for n in s.nodes)
    for lk in s.links:
        g.add_edge(
            lk.from_node, lk.to_node, key=lk.id,
            free_flow_time_s=lk.length_m / lk.free_flow_speed_mps,
        )
    return g


def enumerate_paths(s: ScenarioFields, d: DemandSpec) -> list[tuple[str, ...]]:
    """Paths of one OD pair as tuples of link ids.

    Explicit ``paths`` are returned as given. With ``paths = "auto"``: all simple paths when
    there are at most ``route_choice.max_paths_per_od`` of them, otherwise that many shortest
    paths by free-flow time (Yen's algorithm via networkx). Parallel links give distinct paths.
    """
    if d.paths is not None:
        return [tuple(p) for p in d.paths]
    g = _graph(s)
    limit = s.route_choice.max_paths_per_od
    if d.origin not in g or d.destination not in g or not nx.has_path(g, d.origin, d.destination):
        return []
    simple = list(islice(nx.all_simple_edge_paths(g, d.origin, d.destination), limit + 1))
    if len(simple) <= limit:
        paths = [tuple(key for _, _, key in p) for p in simple]
    else:
        # k shortest simple paths (Yen, via networkx) on a graph with one extra node per link,
        # so that parallel links stay distinct paths.
        split = nx.DiGraph()
        for u, v, key, data in g.edges(keys=True, data=True):
            mid = ("link", key)
            split.add_edge(u, mid, weight=data["free_flow_time_s"])
            split.add_edge(mid, v, weight=0.0)
        gen = nx.shortest_simple_paths(split, d.origin, d.destination, weight="weight")
        paths = [
            tuple(n[1] for n in p if isinstance(n, tuple) and n[:1] == ("link",))
            for p in islice(gen, limit)
        ]
    # Deterministic order: by free-flow time, then by link ids.
    fft = {lk.id: lk.length_m / lk.free_flow_speed_mps for lk in s.links}
    return sorted(paths, key=lambda p: (sum(fft[x] for x in p), p))
