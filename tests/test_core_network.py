"""The destination-based network's index arrays, against a plain-Python construction from the
same paths, on random and built-in scenarios; and the path sets it refuses."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_scenario
from hypothesis import HealthCheck, given, settings

from headway.core.arrays.network import Network
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.scenarios.paths import PathTable
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import ScenarioError


def _table(sc: Scenario, per_od: list[list[tuple[str | int, ...]]]) -> PathTable:
    """A path table from one list of paths (link ids or indices) per OD pair."""
    links = [int(x) if isinstance(x, int) else sc.link_index[x]
             for paths in per_od for p in paths for x in p]
    lengths = [len(p) for paths in per_od for p in paths]
    od = [w for w, paths in enumerate(per_od) for _ in paths]
    return PathTable(od=np.array(od, dtype=np.int64),
                     offsets=np.concatenate(([0], np.cumsum(lengths))).astype(np.int64),
                     links=np.array(links, dtype=np.int64), cost_s=np.zeros(len(od)),
                     num_ods=len(per_od))

def _check(sc: Scenario) -> None:
    pt = sc.paths
    net = Network.build(sc, pt)
    nidx = {n.id: i for i, n in enumerate(sc.nodes)}
    dests = sorted({nidx[d.destination] for d in sc.demand})
    assert list(net.dest_node) == dests
    paths = [tuple(int(x) for x in pt.links[pt.offsets[p]:pt.offsets[p + 1]])
             for p in range(pt.num_paths)]
    p_dest = [dests.index(nidx[sc.demand[int(w)].destination]) for w in pt.od]
    # D_l: sorted destinations of the paths using l; slots cell-major, then destination.
    for li, lk in enumerate(sc.links):
        d_l = sorted({p_dest[p] for p, path in enumerate(paths) if li in path})
        g = slice(net.link_ld_start[li], net.link_ld_start[li + 1])
        assert list(net.ld_dest[g]) == d_l
        assert all(net.ld_link[g] == li)
        base = net.link_slot_start[li]
        assert net.link_slot_start[li + 1] - base == lk.cells * len(d_l)
        for c in range(lk.cells):
            cell = net.link_first_cell[li] + c
            for r, _ in enumerate(d_l):
                s = base + c * len(d_l) + r
                assert net.slot_cell[s] == cell
                assert net.slot_ld[s] == net.link_ld_start[li] + r
        for r, d in enumerate(d_l):
            gg = net.link_ld_start[li] + r
            assert net.ld_exits[gg] == (nidx[lk.to_node] == dests[d])
            assert net.ld_first_slot[gg] == base + r
            assert net.ld_last_slot[gg] == base + (lk.cells - 1) * len(d_l) + r
    # Slots of a cell are contiguous.
    assert np.all(np.diff(net.cell_slot_start) >= 0)
    for k in range(net.num_cells):
        assert np.all(net.slot_cell[net.cell_slot_start[k]:net.cell_slot_start[k + 1]] == k)

    def ld(link: int, d: int) -> int:
        a, b = net.link_ld_start[link], net.link_ld_start[link + 1]
        return a + list(net.ld_dest[a:b]).index(d)

    # Turn entries: one per (link, destination, next link) along some path; each path's list.
    expect_te = sorted({(ld(path[i], p_dest[p]), path[i + 1])
                        for p, path in enumerate(paths) for i in range(len(path) - 1)})
    got_te = [(int(net.te_ld[t]), int(net.turn_link[net.te_turn[t]]))
              for t in range(net.num_turn_entries)]
    assert got_te == expect_te
    for t in range(net.num_turn_entries):
        g, nxt = got_te[t]
        assert net.turn_leg[net.te_turn[t]] == net.ld_link[g]
        assert net.te_src_slot[t] == net.ld_last_slot[g]
        assert net.te_dst_slot[t] == net.ld_first_slot[ld(nxt, net.ld_dest[g])]
        assert net.ld_te_start[g] <= t < net.ld_te_start[g + 1]
    for p, path in enumerate(paths):
        tes = net.path_te[net.path_te_start[p]:net.path_te_start[p + 1]]
        assert [got_te[t] for t in tes] == [(ld(path[i], p_dest[p]), path[i + 1])
                                            for i in range(len(path) - 1)]
    # Origin entries: (OD, first link), grouped by first link into origin legs.
    expect_e = sorted({(paths[p][0], int(pt.od[p])) for p in range(pt.num_paths)})
    got_e = list(zip(net.entry_link.tolist(), net.entry_od.tolist(), strict=True))
    assert got_e == expect_e
    for p in range(pt.num_paths):
        assert got_e[net.path_entry[p]] == (paths[p][0], int(pt.od[p]))
    for e, (j, w) in enumerate(got_e):
        assert net.entry_slot[e] == net.ld_first_slot[ld(j, dests.index(
            nidx[sc.demand[w].destination]))]
    assert list(net.oleg_link) == sorted({j for j, _ in got_e})
    for o, j in enumerate(net.oleg_link):
        assert all(net.entry_link[net.oleg_entry_start[o]:net.oleg_entry_start[o + 1]] == j)
    # Nodes: legs = used links ending there + origin legs there; outs = used links from there.
    used = {x for path in paths for x in path}
    L = len(sc.links)
    for n in range(len(sc.nodes)):
        legs = net.node_legs[net.node_leg_start[n]:net.node_leg_start[n + 1]]
        expect = {li for li in used if nidx[sc.links[li].to_node] == n} | {
            L + o for o, j in enumerate(net.oleg_link) if nidx[sc.links[j].from_node] == n}
        assert sorted(legs.tolist()) == sorted(expect)
        outs = net.node_out_links[net.node_out_start[n]:net.node_out_start[n + 1]]
        assert sorted(outs.tolist()) == sorted(
            li for li in used if nidx[sc.links[li].from_node] == n)
        for t in range(net.node_turn_start[n], net.node_turn_start[n + 1]):
            assert legs[net.turn_in_local[t]] == net.turn_leg[t]
            assert outs[net.turn_out_local[t]] == net.turn_link[t]


@pytest.mark.parametrize("name", ["braess-paper", "braess8-paper", "braess-paradox",
                                  "braess-highway", "two-route"])
def test_builtin_index_arrays(name: str) -> None:
    _check(load_scenario(name))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=random_scenario())
def test_random_index_arrays(sc: Scenario) -> None:
    _check(sc)


def test_braess_paper_layout() -> None:
    """One destination: one slot per link; the diverge at V has two turn entries."""
    net = Network.build(sc := load_scenario("braess-paper"), sc.paths)
    assert net.num_slots == 5 and net.num_destinations == 1
    assert net.num_entries == 2 and net.num_turn_entries == 4
    link0 = int(net.link_ld_start[0])
    nexts = net.turn_link[net.te_turn[net.ld_te_start[link0]:net.ld_te_start[link0 + 1]]]
    assert sorted(net.link_ids[i] for i in nexts) == ["2", "4"]


def test_a_path_through_its_destination_is_refused(minimal_dict) -> None:
    """The destination-based state lets vehicles leave where their link reaches their
    destination, so a path may not pass through it before its end."""
    minimal_dict["nodes"].append({"id": "E"})
    minimal_dict["links"] += [{"id": "ce", "from": "C", "to": "E", "length_m": 100.0,
                               "lanes": 1},
                              {"id": "ec", "from": "E", "to": "C", "length_m": 100.0,
                               "lanes": 1}]
    minimal_dict["demand"][0]["paths"] = [["ac"], ["ac", "ce", "ec"]]
    with pytest.raises(ScenarioError, match="passes through its destination") as err:
        parse_scenario(minimal_dict)
    assert err.value.field_name == "demand[0].paths[1]"
    # A path table built in code is checked by the network too.
    minimal_dict["demand"][0]["paths"] = [["ac"]]
    sc = parse_scenario(minimal_dict)
    with pytest.raises(ScenarioError, match="passes through its destination"):
        Network.build(sc, _table(sc, [[("ac",), ("ac", "ce", "ec")]]))


def test_path_tables_are_checked(minimal_dict) -> None:
    sc = parse_scenario(minimal_dict)
    lidx = sc.link_index
    with pytest.raises(ScenarioError, match="no path"):
        Network.build(sc, _table(sc, [[]]))
    with pytest.raises(ScenarioError, match="consecutive"):
        Network.build(sc, _table(sc, [[("ab", "ac")]]))
    ok = Network.build(sc, _table(sc, [[(lidx["ab"], lidx["bc"])]]))
    assert ok.path_names() == ["ab-bc"]
