"""k shortest loopless paths (headway.core.scenarios.paths) against two independent references.

The order being tested: by cost, then by link indices. Costs are ranked exactly in fixed point
(``integer_costs``: each link cost rounded to 2**-60 of the network's total), which for the
random graphs here (costs multiples of 2**-20) is the exact sum of the float link costs.

- ``_brute_force``: every loopless path by depth-first search, sorted by (exact ``Fraction``
  sum of the link costs, link indices): the definition itself, for small graphs.
- ``_NxReference``: networkx's Yen (``shortest_simple_paths``) on a graph with one node per
  link (so parallel links stay distinct paths, as the path enumeration of earlier versions did);
  a node that may not be passed through is split into an exit-only and an entry-only copy.
  networkx ranks by float sums and ties arbitrarily, so it is asked for paths until the cost
  exceeds the k-th (plus 1e-9 relative), and those are ranked by (fixed-point cost, link
  indices). On TNTP data this matters: decimal minutes make paths whose float costs differ by
  1e-13 s, which float sums, exact sums and fixed point may order differently.

Costs are compared to 1e-9 (relative, at least 1e-9 s absolute); link sequences and their
order exactly.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import product
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from headway import load_scenario
from headway.assignment.tntp import read_tntp_network, read_tntp_trips
from headway.core.scenarios.paths import PathTable, integer_costs, k_shortest_paths

TNTP = Path(__file__).resolve().parent / "data" / "tntp"  # tests/data/tntp/SOURCE.md

Paths = list[tuple[float, tuple[int, ...]]]


def _cost(cost: np.ndarray, links: tuple[int, ...]) -> float:
    c = 0.0
    for e in links:
        c += float(cost[e])
    return c


def _ranked(cost: np.ndarray, paths: list[tuple[int, ...]], k: int, key: str) -> Paths:
    """The first k paths by (cost, link indices), with their float costs. ``key``: "exact"
    (Fraction sums of the float costs) or "fixed" (sums of ``integer_costs``)."""
    if key == "exact":
        ranked = sorted(paths, key=lambda p: (sum(Fraction(float(cost[e])) for e in p), p))
    else:
        q = [int(x) for x in integer_costs(cost)]
        ranked = sorted(paths, key=lambda p: (sum(q[e] for e in p), p))
    return [(_cost(cost, p), p) for p in ranked[:k]]


def _brute_force(lfrom: np.ndarray, lto: np.ndarray, cost: np.ndarray, no_through: np.ndarray,
                 o: int, d: int, k: int) -> Paths:
    if o == d:
        return []
    out: dict[int, list[int]] = {}
    for e in range(len(lfrom)):
        out.setdefault(int(lfrom[e]), []).append(e)
    found: list[tuple[int, ...]] = []

    def dfs(u: int, seen: set[int], links: tuple[int, ...]) -> None:
        for e in out.get(u, []):
            v = int(lto[e])
            if v in seen:
                continue
            if v == d:
                found.append(links + (e,))
            elif not no_through[v]:
                dfs(v, seen | {v}, links + (e,))

    dfs(o, {o}, ())
    return _ranked(cost, found, k, "exact")


class _NxReference:
    """networkx Yen on the split graph (one node per link; zones split in exit/entry copies)."""

    def __init__(self, lfrom: np.ndarray, lto: np.ndarray, cost: np.ndarray,
                 no_through: np.ndarray) -> None:
        self.cost = cost
        self.no_through = no_through
        self.graph = nx.DiGraph()
        for e in range(len(lfrom)):
            u, v = int(lfrom[e]), int(lto[e])
            tail = ("out", u) if no_through[u] else ("n", u)
            head = ("in", v) if no_through[v] else ("n", v)
            self.graph.add_edge(tail, ("l", e), weight=float(cost[e]))
            self.graph.add_edge(("l", e), head, weight=0.0)

    def paths(self, o: int, d: int, k: int) -> Paths:
        if o == d:
            return []
        src = ("out", o) if self.no_through[o] else ("n", o)
        dst = ("in", d) if self.no_through[d] else ("n", d)
        if src not in self.graph or dst not in self.graph:
            return []
        found: list[tuple[int, ...]] = []
        kth = np.inf
        try:
            for p in nx.shortest_simple_paths(self.graph, src, dst, weight="weight"):
                links = tuple(n[1] for n in p if n[0] == "l")
                c = _cost(self.cost, links)
                if len(found) >= k and c > kth * (1 + 1e-9):  # past the ties of the k-th
                    break
                found.append(links)
                if len(found) == k:
                    kth = c
        except nx.NetworkXNoPath:
            return []
        return _ranked(self.cost, found, k, "fixed")


def _od_paths(ps: PathTable, w: int) -> Paths:
    starts = ps.od_offsets
    return [(float(ps.cost_s[p]), tuple(int(x) for x in ps.path(p)))
            for p in range(starts[w], starts[w + 1])]


def _assert_same(got: Paths, want: Paths, where: str) -> None:
    assert [p for _, p in got] == [p for _, p in want], where
    for (cg, _), (cw, _) in zip(got, want, strict=True):
        assert abs(cg - cw) <= 1e-9 * max(1.0, abs(cw)), where


def _check_structure(ps: PathTable, lfrom: np.ndarray, lto: np.ndarray, cost: np.ndarray,
                     no_through: np.ndarray, origin: np.ndarray, dest: np.ndarray) -> None:
    """Every path is a loopless chain from its origin to its destination, interior nodes may
    be passed through, and its cost is the sum of its links'."""
    assert np.all(np.diff(ps.od) >= 0)
    for p in range(ps.num_paths):
        links = ps.path(p)
        w = ps.od[p]
        nodes = [int(origin[w])] + [int(lto[e]) for e in links]
        assert all(lfrom[e] == nodes[i] for i, e in enumerate(links))
        assert nodes[-1] == dest[w] and len(set(nodes)) == len(nodes)
        assert not any(no_through[n] for n in nodes[1:-1])
        assert ps.cost_s[p] == pytest.approx(float(cost[links].sum()), rel=1e-12, abs=1e-12)


# --------------------------------------------------------------------------- small cases


def test_parallel_links_and_ties_ordered_by_link_indices() -> None:
    # 0 -> 1 -> 3 by links 0+2 or 0+4 (parallel), 0 -> 1 -> 2 -> 3 (zero-cost link 5), 0 -> 2 -> 3.
    ps = k_shortest_paths(4, [0, 0, 1, 2, 1, 1], [1, 2, 3, 3, 3, 2], [1, 1, 1, 1, 1, 0],
                          [0, 3, 0], [3, 0, 2], 5)
    assert _od_paths(ps, 0) == [(2.0, (0, 2)), (2.0, (0, 4)), (2.0, (0, 5, 3)), (2.0, (1, 3))]
    assert _od_paths(ps, 1) == []  # no path back
    assert _od_paths(ps, 2) == [(1.0, (0, 5)), (1.0, (1,))]
    assert ps.num_ods == 3 and list(ps.od_offsets) == [0, 4, 4, 6]


def test_fewer_than_k_and_origin_equal_destination() -> None:
    ps = k_shortest_paths(3, [0, 1, 1], [1, 2, 1], [5.0, 2.0, 0.0], [0, 1, 2], [2, 1, 2], 3)
    assert _od_paths(ps, 0) == [(7.0, (0, 1))]  # the self-loop 1 -> 1 is not loopless
    assert ps.od_offsets[1] == ps.od_offsets[3]


def test_no_through_node_may_start_and_end_but_not_be_crossed() -> None:
    # 0 -> 1 -> 2 is short but 1 is a zone; 0 -> 3 -> 2 is the only admissible path.
    lf, lt, c = [0, 1, 0, 3, 1], [1, 2, 3, 2, 3], [1.0, 1.0, 5.0, 5.0, 1.0]
    nt = np.array([False, True, False, False])
    ps = k_shortest_paths(4, lf, lt, c, [0, 1, 0], [2, 2, 1], 4, no_through=nt)
    assert _od_paths(ps, 0) == [(10.0, (2, 3))]
    assert _od_paths(ps, 1) == [(1.0, (1,)), (6.0, (4, 3))]  # a zone may start a path
    assert _od_paths(ps, 2) == [(1.0, (0,))]  # ... and end one


def test_all_equal_grid_keeps_the_lexicographically_first_ties() -> None:
    # 4 x 4 grid, unit costs: 20 tied shortest paths corner to corner.
    idx = np.arange(16).reshape(4, 4)
    lf, lt = [], []
    for r, col in product(range(4), range(4)):
        for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            if 0 <= r + dr < 4 and 0 <= col + dc < 4:
                lf.append(idx[r, col])
                lt.append(idx[r + dr, col + dc])  # both directions: detours exist too
    lf_a, lt_a = np.array(lf), np.array(lt)
    cost = np.ones(len(lf))
    nt = np.zeros(16, bool)
    for k in (1, 5, 20, 21, 30):
        ps = k_shortest_paths(16, lf_a, lt_a, cost, [0], [15], k)
        _assert_same(_od_paths(ps, 0), _brute_force(lf_a, lt_a, cost, nt, 0, 15, k), f"k={k}")


def test_large_grid_ties_need_no_enumeration_of_all_ties() -> None:
    # 12 x 12 grid, unit costs, both directions: C(22, 11) = 705,432 tied shortest paths corner
    # to corner. The k first by link indices come from a lexicographic depth-first search over
    # shortest-path links (all shortest paths tie, so they are the k first paths overall).
    size = 12
    idx = np.arange(size * size).reshape(size, size)
    lf, lt = [], []
    for r, col in product(range(size), range(size)):
        for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            if 0 <= r + dr < size and 0 <= col + dc < size:
                lf.append(idx[r, col])
                lt.append(idx[r + dr, col + dc])
    target = size * size - 1
    to_target = {n: abs(n // size - (size - 1)) + abs(n % size - (size - 1))
                 for n in range(size * size)}
    want: list[tuple[int, ...]] = []

    def dfs(u: int, links: tuple[int, ...]) -> None:
        for e in range(len(lf)):  # links in index order
            if len(want) == 7:
                return
            if lf[e] == u and to_target[lt[e]] == to_target[u] - 1:
                if lt[e] == target:
                    want.append(links + (e,))
                else:
                    dfs(lt[e], links + (e,))

    dfs(0, ())
    ps = k_shortest_paths(size * size, lf, lt, np.ones(len(lf)), [0], [target], 7)
    assert [p for _, p in _od_paths(ps, 0)] == want
    assert np.all(ps.cost_s == 2 * (size - 1))


def test_zero_cost_cycles() -> None:
    # A two-way zero-cost ring 1-2-3-4 with costly links in and out: many tied loopless paths
    # that wind around the ring, and walks that would loop.
    lf = np.array([0, 1, 2, 3, 4, 2, 3, 4, 1, 3, 4, 1, 0])
    lt = np.array([1, 2, 3, 4, 1, 1, 2, 3, 4, 5, 5, 5, 3])
    cost = np.array([1.0, 0, 0, 0, 0, 0, 0, 0, 0, 2.0, 2.0, 2.0, 1.0])
    nt = np.zeros(6, bool)
    pairs = np.array([(o, d) for o in range(6) for d in range(6)])
    for k in range(1, 9):
        ps = k_shortest_paths(6, lf, lt, cost, pairs[:, 0], pairs[:, 1], k)
        for w, (o, d) in enumerate(pairs):
            _assert_same(_od_paths(ps, w), _brute_force(lf, lt, cost, nt, o, d, k), f"{o}->{d}")


def test_tied_pending_cell_is_solved_before_a_tied_path_after_it() -> None:
    # Shortest path q = links 0 2 3 4 (cost 4). Deviating at node 1 (link 2 forbidden), the
    # tree's first choice 1 -> 5 continues by the zero-cost link 7 back to node 1, so that cell
    # is pending, with bound 5 = its true least cost (0 1 8 9). Deviating at node 2 gives the
    # exact path 0 2 5 6, also cost 5 but larger by link indices: the pending cell must be
    # solved first.
    lf = [0, 1, 1, 2, 3, 2, 4, 5, 5, 6]
    lt = [1, 5, 2, 3, 9, 4, 9, 1, 6, 9]
    cost = [1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 1.0, 0.0, 1.0, 2.0]
    ps = k_shortest_paths(10, lf, lt, cost, [0], [9], 3)
    assert _od_paths(ps, 0) == [(4.0, (0, 2, 3, 4)), (5.0, (0, 1, 8, 9)), (5.0, (0, 2, 5, 6))]


def test_integer_costs_keep_order_and_equality() -> None:
    cost = np.array([0.0, 1e-300, 0.1, 0.2, 1234.5678, 1234.5678, 5e3, 2.0**-20])
    q = integer_costs(cost)
    assert q.sum() <= 2**60  # a sum of two path costs stays below 2**63
    assert q[0] == 0 and q[4] == q[5] and q[1] == 0  # far below the resolution
    assert np.all(np.diff(q[:7]) >= 0)  # order kept
    assert q[7] * 2**20 == q[6] // 5000  # multiples of 2**-20 are exact
    assert integer_costs(np.zeros(3)).tolist() == [0, 0, 0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"link_cost_s": [1.0, -1.0]}, "finite and >= 0"),
        ({"link_cost_s": [1.0, np.nan]}, "finite and >= 0"),
        ({"link_to": [1, 3]}, "link_to"),
        ({"od_origin": [-1]}, "od_origin"),
        ({"k": 0}, "k must be"),
        ({"no_through": np.zeros(2, bool)}, "no_through"),
        ({"no_through": np.zeros(3, int)}, "no_through"),
        ({"link_cost_s": [1.0]}, "same shape"),
    ],
)
def test_bad_input_is_rejected(kwargs: dict, message: str) -> None:
    args = {"num_nodes": 3, "link_from": [0, 1], "link_to": [1, 2], "link_cost_s": [1.0, 1.0],
            "od_origin": [0], "od_destination": [2], "k": 2} | kwargs
    with pytest.raises(ValueError, match=message):
        k_shortest_paths(**args)


# --------------------------------------------------------------------------- random multigraphs


@st.composite
def _multigraphs(draw: st.DrawFn) -> tuple:
    n = draw(st.integers(2, 8))
    m = draw(st.integers(0, 26))
    node = st.integers(0, n - 1)
    lfrom = np.array(draw(st.lists(node, min_size=m, max_size=m)), dtype=np.int64)
    lto = np.array(draw(st.lists(node, min_size=m, max_size=m)), dtype=np.int64)
    tie_costs = st.sampled_from([0.0, 0.5, 1.0, 1.0, 2.0, 3.0])
    # Multiples of 2**-20: exact in float sums too, so networkx's float ranking agrees.
    any_costs = st.one_of(st.just(0.0), st.floats(0.0, 100.0).map(lambda x: round(x * 2**20) / 2**20))
    costs = draw(st.lists(draw(st.sampled_from([tie_costs, any_costs])), min_size=m, max_size=m))
    no_through = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    k = draw(st.integers(1, 6))
    return n, lfrom, lto, np.array(costs, dtype=np.float64), no_through, k


@settings(max_examples=600, deadline=None)
@given(_multigraphs())
def test_random_multigraphs_match_brute_force_and_networkx(case: tuple) -> None:
    n, lfrom, lto, cost, no_through, k = case
    pairs = np.array([(o, d) for o in range(n) for d in range(n)], dtype=np.int64)
    ps = k_shortest_paths(n, lfrom, lto, cost, pairs[:, 0], pairs[:, 1], k, no_through)
    _check_structure(ps, lfrom, lto, cost, no_through, pairs[:, 0], pairs[:, 1])
    ref = _NxReference(lfrom, lto, cost, no_through)
    for w, (o, d) in enumerate(pairs):
        got = _od_paths(ps, w)
        _assert_same(got, _brute_force(lfrom, lto, cost, no_through, o, d, k), f"brute {o}->{d}")
        _assert_same(got, ref.paths(int(o), int(d), k), f"networkx {o}->{d}")


# --------------------------------------------------------------------------- built-in scenarios


@pytest.mark.parametrize(
    "name", ["braess-paper", "braess8-paper", "two-route", "braess-paradox", "braess-highway"]
)
def test_builtin_scenarios_match_networkx(name: str) -> None:
    s = load_scenario(name)
    node = {nd.id: i for i, nd in enumerate(s.nodes)}
    lfrom = np.array([node[lk.from_node] for lk in s.links])
    lto = np.array([node[lk.to_node] for lk in s.links])
    cost = np.array([lk.length_m / lk.free_flow_speed_mps for lk in s.links])
    origin = np.array([node[d.origin] for d in s.demand])
    dest = np.array([node[d.destination] for d in s.demand])
    nt = np.zeros(len(s.nodes), bool)
    ref = _NxReference(lfrom, lto, cost, nt)
    for k in sorted({1, 2, 3, 8, s.route_choice.max_paths_per_od}):
        ps = k_shortest_paths(len(s.nodes), lfrom, lto, cost, origin, dest, k)
        assert ps.num_paths > 0
        for w in range(len(origin)):
            want = ref.paths(int(origin[w]), int(dest[w]), k)
            _assert_same(_od_paths(ps, w), want, f"{name} k={k} od={w}")
            brute = _brute_force(lfrom, lto, cost, nt, int(origin[w]), int(dest[w]), k)
            _assert_same(_od_paths(ps, w), brute, f"{name} k={k} od={w}")


# --------------------------------------------------------------------------- TNTP networks


def _tntp(folder: str, stem: str, zones_blocked: bool) -> tuple:
    """Arrays of a TNTP network: 0-based nodes, free-flow time [min] -> [s], OD pairs with
    demand; zones are not passed through (nodes below <FIRST THRU NODE>, or all zones)."""
    net = read_tntp_network(TNTP / folder / f"{stem}_net.tntp")
    trips = read_tntp_trips(TNTP / folder / f"{stem}_trips.tntp")
    ids = np.arange(1, net.num_nodes + 1)
    limit = net.num_zones + 1 if zones_blocked else net.first_thru_node
    return (net.num_nodes, net.init_node - 1, net.term_node - 1, net.free_flow_time * 60.0,
            trips.origin - 1, trips.destination - 1, ids < limit)


def _compare_tntp(case: tuple, pick: np.ndarray, ks: tuple[int, ...]) -> None:
    n, lfrom, lto, cost, origin, dest, nt = case
    origin, dest = origin[pick], dest[pick]
    ref = _NxReference(lfrom, lto, cost, nt)
    kmax = max(ks)
    want = [ref.paths(int(o), int(d), kmax) for o, d in zip(origin, dest, strict=True)]
    for k in ks:
        ps = k_shortest_paths(n, lfrom, lto, cost, origin, dest, k, no_through=nt)
        _check_structure(ps, lfrom, lto, cost, nt, origin, dest)
        for w in range(len(origin)):
            # The first k of the sorted kmax list are the first k of all paths.
            _assert_same(_od_paths(ps, w), want[w][:k], f"k={k} {origin[w]}->{dest[w]}")


def test_sioux_falls_all_od_pairs_match_networkx() -> None:
    case = _tntp("SiouxFalls", "SiouxFalls", zones_blocked=False)
    _compare_tntp(case, np.arange(len(case[4])), (4, 8))


@pytest.mark.parametrize(("folder", "stem"), [("Anaheim", "Anaheim"),
                                              ("Chicago-Sketch", "ChicagoSketch")])
def test_large_tntp_sample_matches_networkx(folder: str, stem: str) -> None:
    # Chicago-Sketch's file says <FIRST THRU NODE> 1, but its zones 1-387 are centroids
    # (connectors only); blocking them is the case a scenario import needs.
    case = _tntp(folder, stem, zones_blocked=True)
    pick = np.random.default_rng(20240611).choice(len(case[4]), size=200, replace=False)
    _compare_tntp(case, pick, (4,))
