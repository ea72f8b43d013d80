"""TNTP reader, static user-equilibrium assignment and the ``assign`` command."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import typer
from scipy.sparse.csgraph import dijkstra
from typer.testing import CliRunner

from headway.assignment.equilibrium import AssignmentResult, user_equilibrium
from headway.assignment.tntp import (
    TntpNetwork,
    TntpTrips,
    read_tntp_flows,
    read_tntp_network,
    read_tntp_trips,
)
from headway.cli.app import app as headway_app

DATA = Path(__file__).resolve().parent / "data" / "tntp"  # tests/data/tntp/SOURCE.md
BRAESS_NET = DATA / "Braess-Example" / "Braess_net.tntp"
BRAESS_TRIPS = DATA / "Braess-Example" / "Braess_trips.tntp"
SF = DATA / "SiouxFalls"
ANAHEIM = DATA / "Anaheim"

# --------------------------------------------------------------------------- reader


@pytest.mark.parametrize(
    ("net", "trips", "zones", "nodes", "links", "first_thru", "pairs", "total"),
    [
        ("Braess-Example/Braess_net.tntp", "Braess-Example/Braess_trips.tntp",
         2, 4, 5, 1, 1, 6.0),
        ("SiouxFalls/SiouxFalls_net.tntp", "SiouxFalls/SiouxFalls_trips.tntp",
         24, 24, 76, 1, 528, 360_600.0),
        ("Anaheim/Anaheim_net.tntp", "Anaheim/Anaheim_trips.tntp",
         38, 416, 914, 39, 1406, 104_694.4),
        ("Chicago-Sketch/ChicagoSketch_net.tntp", "Chicago-Sketch/ChicagoSketch_trips.tntp",
         387, 933, 2950, 1, 93_513, 1_260_907.44),
    ],
)
def test_reader_counts_match_source_table(
    net: str, trips: str, zones: int, nodes: int, links: int, first_thru: int, pairs: int,
    total: float,
) -> None:
    n = read_tntp_network(DATA / net)
    t = read_tntp_trips(DATA / trips)
    assert (n.num_zones, n.num_nodes, n.num_links, n.first_thru_node) == (
        zones, nodes, links, first_thru
    )
    assert t.num_pairs == pairs
    assert t.total_flow == pytest.approx(total, rel=1e-9)
    assert float(t.metadata["TOTAL OD FLOW"]) == pytest.approx(total, rel=1e-9)
    assert np.all(t.flow > 0)  # zero-demand entries are skipped
    assert n.init_node.min() >= 1 and n.term_node.max() <= nodes
    for arr in (n.capacity, n.free_flow_time, t.flow):
        assert not arr.flags.writeable


def test_braess_reader_fields_including_glued_semicolon() -> None:
    n = read_tntp_network(BRAESS_NET)
    np.testing.assert_array_equal(n.init_node, [1, 1, 3, 3, 4])
    np.testing.assert_array_equal(n.term_node, [3, 4, 2, 4, 2])
    np.testing.assert_allclose(n.free_flow_time, [1e-8, 50, 50, 10, 1e-8])
    np.testing.assert_allclose(n.b, [1e9, 0.02, 0.02, 0.1, 1e9])
    np.testing.assert_array_equal(n.power, [1, 1, 1, 1, 1])
    # The last row ends "...\t1;" (no tab before ';'): its link_type must still be 1.
    np.testing.assert_array_equal(n.link_type, [1, 1, 1, 1, 1])
    t = read_tntp_trips(BRAESS_TRIPS)
    # "1 : 0.0;" is skipped, "2 : 6.0;" kept.
    assert (t.origin.tolist(), t.destination.tolist(), t.flow.tolist()) == ([1], [2], [6.0])


def test_siouxfalls_reader_values_and_flow_file() -> None:
    n = read_tntp_network(SF / "SiouxFalls_net.tntp")
    assert (n.init_node[0], n.term_node[0]) == (1, 2)
    assert n.capacity[0] == pytest.approx(25900.20064)
    assert n.free_flow_time[0] == 6.0
    t = read_tntp_trips(SF / "SiouxFalls_trips.tntp")
    assert not np.any(t.origin == t.destination)  # the "i : 0.0" diagonal is skipped
    od = dict(zip(zip(t.origin.tolist(), t.destination.tolist(), strict=True),
                  t.flow.tolist(), strict=True))
    assert od[(1, 10)] == 1300.0 and od[(2, 1)] == 100.0
    assert (2, 18) not in od  # zero entry in origin 2's block
    f = read_tntp_flows(SF / "SiouxFalls_flow.tntp")
    assert len(f.volume) == 76
    np.testing.assert_array_equal(f.init_node, n.init_node)
    np.testing.assert_array_equal(f.term_node, n.term_node)
    assert f.volume[0] == pytest.approx(4494.6576464564205)
    # The published costs are the BPR costs of the published flows.
    np.testing.assert_allclose(n.link_cost(f.volume), f.cost, rtol=1e-12)


_NET_HEADER = (
    "<NUMBER OF ZONES> 2\n<NUMBER OF NODES> 3\n<FIRST THRU NODE> 1\n<NUMBER OF LINKS> 2\n"
    "<END OF METADATA>\n\n~ init term cap len fft b power speed toll type ;\n"
)


@pytest.mark.parametrize(
    ("body", "line", "reason"),
    [
        ("\t1\t2\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n\t2\t3\t1\t1\tabc\t0.15\t4\t0\t0\t1\t;\n",
         9, "non-numeric"),
        ("\t1\t2\t1\t1\t1\t0.15\t4\t0\t0\t1\n\t2\t3\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n",
         8, "';'"),
        ("\t1\t2\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n\t2\t9\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n",
         9, "outside"),
        ("\t1\t2\t0\t1\t1\t0.15\t4\t0\t0\t1\t;\n\t2\t3\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n",
         8, "capacity"),
        ("\t1\t2\t1\t1\t1\t;\n\t2\t3\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n", 8, "at least 7"),
    ],
)
def test_malformed_network_names_file_and_line(
    tmp_path: Path, body: str, line: int, reason: str
) -> None:
    p = tmp_path / "bad_net.tntp"
    p.write_text(_NET_HEADER + body)
    with pytest.raises(ValueError, match=rf"bad_net\.tntp:{line}: .*{reason}"):
        read_tntp_network(p)


def test_malformed_network_headers(tmp_path: Path) -> None:
    p = tmp_path / "net.tntp"
    p.write_text(_NET_HEADER.replace("<END OF METADATA>\n", ""))
    with pytest.raises(ValueError, match="END OF METADATA"):
        read_tntp_network(p)
    p.write_text(_NET_HEADER + "\t1\t2\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n")
    with pytest.raises(ValueError, match=r"net\.tntp: <NUMBER OF LINKS> is 2 but 1"):
        read_tntp_network(p)
    p.write_text(_NET_HEADER.replace("<NUMBER OF NODES> 3\n", ""))
    with pytest.raises(ValueError, match="NUMBER OF NODES"):
        read_tntp_network(p)
    with pytest.raises(ValueError, match=r"missing\.tntp: cannot read"):
        read_tntp_network(tmp_path / "missing.tntp")


@pytest.mark.parametrize(
    ("body", "line", "reason"),
    [
        ("    2 :   5.0;\n", 4, "before the first 'Origin'"),
        ("Origin 1\n    2 :   5.0;   2 : x;\n", 5, "not a number"),
        ("Origin 1\n    2    5.0;\n", 5, "dest : flow"),
        ("Origin 1\n    2 :  -1.0;\n", 5, ">= 0"),
        ("Origin 1\n    2 :   1.0;\nOrigin 1\n  2 : 3.0;\n", 7, "twice"),
        ("Origin 1\n    3 :   1.0;\n", 5, "outside"),
    ],
)
def test_malformed_trips_names_file_and_line(
    tmp_path: Path, body: str, line: int, reason: str
) -> None:
    p = tmp_path / "bad_trips.tntp"
    p.write_text("<NUMBER OF ZONES> 2\n<END OF METADATA>\n\n" + body)
    with pytest.raises(ValueError, match=rf"bad_trips\.tntp:{line}: .*{reason}"):
        read_tntp_trips(p)


def test_malformed_flow_file(tmp_path: Path) -> None:
    p = tmp_path / "flow.tntp"
    p.write_text("From \tTo \tVolume \tCost \n1 \t2 \t3.5 \t1.0 \n2 \t1 \t3.5 \n")
    with pytest.raises(ValueError, match=r"flow\.tntp:3: expected 4 fields"):
        read_tntp_flows(p)


# --------------------------------------------------------------------------- assignment


def _independent_check(net: TntpNetwork, trips: TntpTrips, res: AssignmentResult) -> float:
    """Recompute costs, TSTT, SPTT and the gap from the link flows alone (no solver internals),
    check flow conservation, and return the gap. Only valid when no node is a zone-only node
    (first thru node 1), which holds for Braess and SiouxFalls."""
    assert net.first_thru_node == 1
    x = res.link_flow
    assert np.all(np.isfinite(x)) and np.all(x >= -1e-9)
    cost = net.free_flow_time * (1 + net.b * (x / net.capacity) ** net.power)
    np.testing.assert_allclose(res.link_cost, cost, rtol=1e-12)
    n = net.num_nodes
    g = sp.csr_matrix((cost, (net.init_node - 1, net.term_node - 1)), shape=(n, n))
    dist = dijkstra(g, indices=np.arange(n))
    sptt = float(np.sum(trips.flow * dist[trips.origin - 1, trips.destination - 1]))
    tstt = float(x @ cost)
    assert res.tstt == pytest.approx(tstt, rel=1e-12)
    # Conservation: net outflow of each node = demand it produces - demand it attracts.
    net_out = np.bincount(net.init_node - 1, x, n) - np.bincount(net.term_node - 1, x, n)
    supply = np.bincount(trips.origin - 1, trips.flow, n) - np.bincount(
        trips.destination - 1, trips.flow, n
    )
    np.testing.assert_allclose(net_out, supply, atol=1e-7 * trips.total_flow)
    return (tstt - sptt) / tstt


def _braess_closed_form(net: TntpNetwork, demand: float) -> tuple[np.ndarray, float]:
    """Equilibrium of the Braess file, by hand: power 1, so t_l = a_l + c_l x_l with
    a_l = t0_l and c_l = t0_l b_l / cap_l. Paths A = 1-3-2 (links 0, 2), B = 1-4-2 (links 1, 4),
    C = 1-3-4-2 (links 0, 3, 4). With all three used, equal path costs and the demand give a
    linear system in the path flows (fA, fB, fC)."""
    assert np.all(net.power == 1)
    a = net.free_flow_time
    c = net.free_flow_time * net.b / net.capacity
    links = {"A": [0, 2], "B": [1, 4], "C": [0, 3, 4]}
    names = ["A", "B", "C"]
    # Path cost L_p = sum_{l in p} (a_l + c_l * sum_{q uses l} f_q) = k_p + sum_q M[p, q] f_q.
    k = np.array([a[links[p]].sum() for p in names])
    m = np.array([[sum(c[lk] for lk in links[p] if lk in links[q]) for q in names]
                  for p in names])
    # Rows: L_A - L_B = 0, L_A - L_C = 0, fA + fB + fC = demand.
    lhs = np.array([m[0] - m[1], m[0] - m[2], [1.0, 1.0, 1.0]])
    rhs = np.array([k[1] - k[0], k[2] - k[0], demand])
    f = np.linalg.solve(lhs, rhs)
    assert np.all(f > 0)  # all three paths used: the assumption behind the system holds
    x = np.array([f[0] + f[2], f[1], f[0], f[2], f[1] + f[2]])
    return x, float(k[0] + m[0] @ f)


def test_braess_reaches_closed_form_equilibrium() -> None:
    net, trips = read_tntp_network(BRAESS_NET), read_tntp_trips(BRAESS_TRIPS)
    x_star, cost_star = _braess_closed_form(net, trips.total_flow)
    # The closed form is the textbook Braess answer: 2 vehicles per path, 92 per trip (up to the
    # 1e-8 free-flow times in the file).
    np.testing.assert_allclose(x_star, [4, 2, 2, 2, 4], atol=1e-6)
    assert cost_star == pytest.approx(92.0, abs=1e-6)

    res = user_equilibrium(net, trips, gap=1e-10, max_seconds=30)
    assert res.converged and res.relative_gap <= 1e-10
    assert res.num_paths == 3  # column generation found all three routes
    np.testing.assert_allclose(res.link_flow, x_star, rtol=1e-7)
    np.testing.assert_allclose(res.link_cost, [40, 52, 52, 12, 40], atol=1e-5)
    assert res.tstt == pytest.approx(6 * cost_star, rel=1e-9)
    assert _independent_check(net, trips, res) <= 1e-9

    # The paradox itself: without the 3->4 link, 3 vehicles take each route at 83 < 92.
    keep = np.array([0, 1, 2, 4])
    fields = ("init_node", "term_node", "capacity", "length", "free_flow_time", "b", "power",
              "speed", "toll", "link_type")
    without = dataclasses.replace(net, **{f: getattr(net, f)[keep] for f in fields})
    res4 = user_equilibrium(without, trips, gap=1e-10)
    np.testing.assert_allclose(res4.link_flow, [3, 3, 3, 3], rtol=1e-7)
    assert res4.tstt / 6 == pytest.approx(83.0, abs=1e-6)


@pytest.fixture(scope="module")
def siouxfalls() -> tuple[TntpNetwork, TntpTrips]:
    return read_tntp_network(SF / "SiouxFalls_net.tntp"), read_tntp_trips(
        SF / "SiouxFalls_trips.tntp"
    )


def test_siouxfalls_reaches_1e4_gap_within_60s(siouxfalls: tuple[TntpNetwork, TntpTrips]) -> None:
    net, trips = siouxfalls
    records = []
    res = user_equilibrium(net, trips, gap=1e-4, max_seconds=60, progress=records.append)
    assert res.converged
    assert res.relative_gap <= 1e-4
    assert res.elapsed_s < 60
    assert records == list(res.history) and len(records) == res.iterations + 1
    assert records[0].relative_gap > 0.5  # all-or-nothing start is far from equilibrium
    # The gap the solver reports is the gap recomputed independently from its link flows.
    gap = _independent_check(net, trips, res)
    assert gap == pytest.approx(res.relative_gap, rel=1e-6, abs=1e-12)
    assert gap <= 1e-4


def test_siouxfalls_flows_match_published_equilibrium(
    siouxfalls: tuple[TntpNetwork, TntpTrips],
) -> None:
    net, trips = siouxfalls
    ref = read_tntp_flows(SF / "SiouxFalls_flow.tntp")
    substantial = ref.volume > 0.01 * ref.volume.max()
    assert substantial.sum() == 76
    for target, tol in ((1e-4, 2e-2), (1e-8, 1e-5)):
        res = user_equilibrium(net, trips, gap=target, max_seconds=60)
        assert res.converged
        rel = np.abs(res.link_flow - ref.volume)[substantial] / ref.volume[substantial]
        assert rel.max() < tol, (target, rel.max())
        assert res.tstt == pytest.approx(float(ref.volume @ ref.cost), rel=10 * target)


def test_anaheim_respects_zones_and_matches_published_flows() -> None:
    net = read_tntp_network(ANAHEIM / "Anaheim_net.tntp")
    trips = read_tntp_trips(ANAHEIM / "Anaheim_trips.tntp")
    ref = read_tntp_flows(ANAHEIM / "Anaheim_flow.tntp")
    substantial = ref.volume > 0.01 * ref.volume.max()
    res = user_equilibrium(net, trips, gap=1e-10, max_seconds=60)
    assert res.converged
    rel = np.abs(res.link_flow - ref.volume)[substantial] / ref.volume[substantial]
    assert rel.max() < 2e-3
    # Letting paths pass through zones (first thru node 1) gives a different equilibrium, so the
    # match above depends on the zone rule being enforced.
    loose = user_equilibrium(dataclasses.replace(net, first_thru_node=1), trips, gap=1e-6)
    assert loose.tstt < 0.95 * res.tstt


def _write_zone_case(tmp_path: Path, first_thru: int) -> tuple[Path, Path]:
    # Zones 1, 2, 3; thru nodes 4, 5. Trip 1 -> 3. Through zone 2 the route 1-4-2-5-3 costs 22;
    # the legal route 1-4-5-3 costs 120. Costs are flow independent (b = 0).
    rows = [(1, 4, 10), (4, 5, 100), (5, 3, 10), (4, 2, 1), (2, 5, 1)]
    net = tmp_path / "zones_net.tntp"
    net.write_text(
        f"<NUMBER OF ZONES> 3\n<NUMBER OF NODES> 5\n<FIRST THRU NODE> {first_thru}\n"
        "<NUMBER OF LINKS> 5\n<END OF METADATA>\n"
        + "".join(f"\t{a}\t{b}\t100\t1\t{t}\t0\t4\t0\t0\t1\t;\n" for a, b, t in rows)
    )
    trips = tmp_path / "zones_trips.tntp"
    trips.write_text("<NUMBER OF ZONES> 3\n<END OF METADATA>\nOrigin 1\n  3 : 7.0;\n")
    return net, trips


@pytest.mark.parametrize(("first_thru", "expected"), [(4, [7, 7, 7, 0, 0]), (1, [7, 0, 7, 7, 7])])
def test_zones_are_not_passed_through(
    tmp_path: Path, first_thru: int, expected: list[float]
) -> None:
    net_path, trips_path = _write_zone_case(tmp_path, first_thru)
    res = user_equilibrium(read_tntp_network(net_path), read_tntp_trips(trips_path), gap=1e-12)
    np.testing.assert_allclose(res.link_flow, expected, atol=1e-9)
    assert res.relative_gap <= 1e-12


def test_unreachable_destination_is_a_value_error(tmp_path: Path) -> None:
    net = tmp_path / "n.tntp"
    net.write_text(
        "<NUMBER OF ZONES> 2\n<NUMBER OF NODES> 3\n<FIRST THRU NODE> 1\n<NUMBER OF LINKS> 1\n"
        "<END OF METADATA>\n\t1\t3\t1\t1\t1\t0.15\t4\t0\t0\t1\t;\n"
    )
    trips = tmp_path / "t.tntp"
    trips.write_text("<NUMBER OF ZONES> 2\n<END OF METADATA>\nOrigin 1\n 2 : 1.0;\n")
    with pytest.raises(ValueError, match="no path from node 1 to node 2"):
        user_equilibrium(read_tntp_network(net), read_tntp_trips(trips))


def test_limits_stop_the_solver(siouxfalls: tuple[TntpNetwork, TntpTrips]) -> None:
    net, trips = siouxfalls
    res = user_equilibrium(net, trips, gap=0.0, max_iterations=3)
    assert res.iterations == 3 and not res.converged and len(res.history) == 4
    res = user_equilibrium(net, trips, gap=0.0, max_seconds=0.0)
    assert res.iterations == 0 and not res.converged


# --------------------------------------------------------------------------- CLI


@pytest.fixture()
def app() -> typer.Typer:
    return headway_app


def test_cli_writes_csv(app: typer.Typer, tmp_path: Path) -> None:
    out = tmp_path / "flows.csv"
    result = CliRunner().invoke(
        app, ["assign", str(BRAESS_NET), str(BRAESS_TRIPS), "--gap", "1e-9", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert "iterations:" in result.stdout
    assert "relative gap:" in result.stdout
    # TSTT = 552 veh·min (6 vehicles x 92) = 9.2 veh·h.
    assert "9.2000 veh·h" in result.stdout and "552.00 veh·min" in result.stdout
    lines = out.read_text().splitlines()
    assert lines[0] == "from,to,volume,cost"
    rows = [line.split(",") for line in lines[1:]]
    assert [(int(r[0]), int(r[1])) for r in rows] == [(1, 3), (1, 4), (3, 2), (3, 4), (4, 2)]
    np.testing.assert_allclose([float(r[2]) for r in rows], [4, 2, 2, 2, 4], atol=1e-6)
    np.testing.assert_allclose([float(r[3]) for r in rows], [40, 52, 52, 12, 40], atol=1e-5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flows.csv"]  # no temp file left


def test_cli_missing_file_exits_2_without_traceback(app: typer.Typer, tmp_path: Path) -> None:
    missing = tmp_path / "nope_net.tntp"
    result = CliRunner().invoke(app, ["assign", str(missing), str(BRAESS_TRIPS)])
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        f"error: {missing}: cannot read: No such file or directory"
    ]
    assert "Traceback" not in result.output
    assert result.stdout == ""


def test_cli_malformed_file_exits_2(app: typer.Typer, tmp_path: Path) -> None:
    bad = tmp_path / "bad_trips.tntp"
    bad.write_text("<NUMBER OF ZONES> 2\n<END OF METADATA>\nOrigin 1\n 2 : lots;\n")
    out = tmp_path / "flows.csv"
    result = CliRunner().invoke(app, ["assign", str(BRAESS_NET), str(bad), "--out", str(out)])
    assert result.exit_code == 2
    assert result.stderr.startswith(f"error: {bad}:4: ")
    assert "Traceback" not in result.output
    assert not out.exists()
    result = CliRunner().invoke(
        app, ["assign", str(BRAESS_NET), str(BRAESS_TRIPS), "--out", str(tmp_path / "no" / "f.csv")]
    )
    assert result.exit_code == 2 and result.stderr.startswith("error: ")


def test_braess_system_optimum_is_the_closed_form() -> None:
    """The system optimum of Braess's example leaves the middle link (3->4) empty, 3 vehicles per outer
    route at 83 each (TSTT 498 against the equilibrium's 552: 4/3 would be linear costs' worst
    case); its marginal costs are equal on the used routes."""
    from headway.assignment.equilibrium import system_optimum

    net, trips = read_tntp_network(BRAESS_NET), read_tntp_trips(BRAESS_TRIPS)
    so = system_optimum(net, trips, gap=1e-10, max_seconds=30)
    np.testing.assert_allclose(so.link_flow, [3, 3, 3, 0, 3], atol=1e-4)  # link 3: 3->4
    assert so.tstt == pytest.approx(498.0, rel=1e-6)
    np.testing.assert_allclose(so.link_cost, net.link_cost(so.link_flow), rtol=1e-12)
    ue = user_equilibrium(net, trips, gap=1e-10, max_seconds=30)
    assert ue.tstt == pytest.approx(552.0, rel=1e-9)


def test_siouxfalls_system_optimum_is_below_equilibrium_and_optimal(
        siouxfalls: tuple[TntpNetwork, TntpTrips]) -> None:
    """SO TSTT below UE's; and no feasible direction toward the UE flows lowers TSTT (first-
    order optimality along the segment between them)."""
    from headway.assignment.equilibrium import system_optimum

    net, trips = siouxfalls
    so = system_optimum(net, trips, gap=1e-6, max_seconds=60)
    ue = user_equilibrium(net, trips, gap=1e-6, max_seconds=60)
    assert so.tstt < ue.tstt
    marginal = net.link_cost(so.link_flow) + so.link_flow * net.link_cost_slope(so.link_flow)
    # d TSTT along x_so -> x_ue, relative to TSTT: non-negative up to the solver's gap
    assert float(marginal @ (ue.link_flow - so.link_flow)) >= -1e-5 * so.tstt
