"""``headway import tntp|gmns``: the conversion rules against the files' own numbers, the four
TNTP networks of tests/data/tntp and a hand-written GMNS folder imported and loaded, and every
kind of bad file giving one ``error:`` line, exit code 2 and nothing written."""

from __future__ import annotations

import re
import shutil
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import headway
from headway import make_params, rollout
from headway.assignment.tntp import read_tntp_network, read_tntp_trips
from headway.cli.app import app
from headway.networks import (
    ImportOptions,
    ImportResult,
    gmns_to_scenario,
    tntp_to_scenario,
    write_scenario_dir,
)
from headway.networks.siouxfalls import DEMAND_SCALE, siouxfalls_toml

DATA = Path(__file__).resolve().parent / "data" / "tntp"  # tests/data/tntp/SOURCE.md
GMNS = Path(__file__).resolve().parent / "data" / "gmns_small"
MI, FT = 1609.344, 0.3048

NETWORKS = {
    # folder: (net, trips, nodes, extra -o settings, nodes, links, OD pairs, zone nodes)
    "SiouxFalls": ("SiouxFalls_net.tntp", "SiouxFalls_trips.tntp", "SiouxFalls_node.tntp", [],
                   24, 76, 528, 0),
    "Anaheim": ("Anaheim_net.tntp", "Anaheim_trips.tntp", None, [], 416, 914, 1406, 38),
    "Chicago-Sketch": ("ChicagoSketch_net.tntp", "ChicagoSketch_trips.tntp",
                       "ChicagoSketch_node.tntp", [], 933, 2950, 93_135, 0),
    # Braess-Example documents no units: its import needs the length unit; its capacities
    # (1 veh/h) and b (1e9) are abstract, so the connector repair is off.
    "Braess-Example": ("Braess_net.tntp", "Braess_trips.tntp", None,
                       ["length_unit=mi", "connectors=keep"],
                       4, 5, 1, 0),
}


def _run(*args: str | Path) -> tuple[int, str, str]:
    res = CliRunner().invoke(app, ["import", *map(str, args)])
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise res.exception
    return res.exit_code, res.stdout, res.stderr


def _count(result: ImportResult, prefix: str) -> int:
    """The count of the one adjustment whose description starts with ``prefix``."""
    (match,) = [a for a in result.adjustments if a.what.startswith(prefix)]
    return match.count


# ----------------------------------------------------------------------------- TNTP


def _import(folder: str, tmp_path: Path, *extra: str) -> tuple[Path, str]:
    net, trips, nodes, settings, *_ = NETWORKS[folder]
    args: list[str | Path] = ["tntp", DATA / folder / net, DATA / folder / trips,
                              "--out", tmp_path / "out"]
    if nodes:
        args += ["--nodes", DATA / folder / nodes]
    for s in [*settings, *extra]:
        args += ["-o", s]
    code, out, err = _run(*args)
    assert code == 0, err
    assert err == ""
    return tmp_path / "out", out


@pytest.mark.parametrize("folder", list(NETWORKS))
def test_tntp_networks_import_and_load(folder: str, tmp_path: Path) -> None:
    net_file, trips_file, _, _, n_nodes, n_links, n_od, n_zones = NETWORKS[folder]
    out_dir, printed = _import(folder, tmp_path)
    sc = headway.load_scenario(out_dir / "scenario.toml")
    assert (len(sc.nodes), len(sc.links), len(sc.demand)) == (n_nodes, n_links, n_od)
    assert sum(not n.through for n in sc.nodes) == n_zones
    assert f"OD pairs   {n_od:,}" in printed and f"links      {n_links:,}" in printed
    net = read_tntp_network(DATA / folder / net_file)
    trips = read_tntp_trips(DATA / folder / trips_file)
    # Eq. 1 at alpha = 0 gives back the file's capacity on every link: C = v * lanes / beta_h.
    cap = np.array([lk.free_flow_speed_mps * lk.lanes / lk.human_headway_m for lk in sc.links])
    np.testing.assert_allclose(cap * 3600.0, net.capacity, rtol=1e-12)
    # Demand: the file's hourly flows (intra-zonal ones dropped) for one hour.
    keep = trips.origin != trips.destination
    rates = np.array([d.rates_vps[0] for d in sc.demand])
    np.testing.assert_allclose(rates * 3600.0, trips.flow[keep], rtol=1e-12)
    assert all(d.times_s == (0.0, 3600.0, 3600.0) and d.rates_vps[2] == 0.0 for d in sc.demand)
    assert {d.av_share for d in sc.demand} == {0.5}
    dt = sc.simulation.dt_s
    for lk in sc.links:
        cell = lk.length_m / lk.cells
        assert lk.free_flow_speed_mps * dt <= cell * (1 + 1e-12)
        assert lk.av_headway_min_m * lk.jam_density_vpm >= lk.lanes  # >= the jam spacing
        assert lk.av_headway_min_m <= lk.human_headway_m <= lk.av_headway_max_m
    written = sorted(p.name for p in out_dir.iterdir())
    big = [t for t, n in (("demand.csv", n_od), ("links.csv", n_links), ("nodes.csv", n_nodes))
           if n > 200]
    assert written == sorted(["scenario.toml", *big])


def test_tntp_units_per_network() -> None:
    sf = tntp_to_scenario(DATA / "SiouxFalls/SiouxFalls_net.tntp",
                          DATA / "SiouxFalls/SiouxFalls_trips.tntp").scenario
    link = sf.links[sf.link_index["1-2"]]  # 6 (miles), 6 (minutes)
    assert link.length_m == pytest.approx(6 * MI)
    assert link.free_flow_speed_mps == pytest.approx(MI / 60.0)  # 60 mph
    assert round(25900.20064 / 1900) == link.lanes == 14
    ana = tntp_to_scenario(DATA / "Anaheim/Anaheim_net.tntp", DATA / "Anaheim/Anaheim_trips.tntp")
    link = ana.scenario.links[ana.scenario.link_index["1-117"]]  # 5280 ft in 1.090458488 min
    assert link.length_m == pytest.approx(5280 * FT)
    assert link.free_flow_speed_mps == pytest.approx(5280 * FT / (1.090458488 * 60))
    assert any("lengths in ft (the file's <ORIGINAL HEADER>)" in n for n in ana.notes)
    assert ana.scenario.simulation.dt_s == 3.2  # its shortest link takes 3.27 s
    zones = [n.id for n in ana.scenario.nodes if not n.through]
    assert zones == [str(i) for i in range(1, 39)]
    chi = tntp_to_scenario(DATA / "Chicago-Sketch/ChicagoSketch_net.tntp",
                           DATA / "Chicago-Sketch/ChicagoSketch_trips.tntp",
                           DATA / "Chicago-Sketch/ChicagoSketch_node.tntp")
    link = chi.scenario.links[chi.scenario.link_index["388-390"]]  # 12.0468 mi in 11.09 min
    assert link.length_m == pytest.approx(12.0468 * MI)
    assert link.free_flow_speed_mps == pytest.approx(12.0468 * MI / (11.09 * 60))
    node = chi.scenario.nodes[0]  # 690309, 1976022 (Illinois State Plane, feet)
    assert (node.x_m, node.y_m) == pytest.approx((690309 * FT, 1976022 * FT))
    # 774 zero-time connectors take one step; 378 intra-zonal OD pairs are dropped.
    assert _count(chi, "OD pairs dropped: origin = destination") == 378
    assert _count(chi, "links: free-flow time per cell below dt = 5 s") == 774
    connector = chi.scenario.links[0]
    assert connector.length_m / connector.free_flow_speed_mps == pytest.approx(5.0)


def test_zone_rule_overrides_and_path_check(tmp_path: Path) -> None:
    chi = DATA / "Chicago-Sketch"
    r = tntp_to_scenario(chi / "ChicagoSketch_net.tntp", chi / "ChicagoSketch_trips.tntp",
                         options=ImportOptions(first_thru_node=388))
    assert sum(not n.through for n in r.scenario.nodes) == 387
    assert len(r.scenario.demand) == 93_135  # every zone still reaches every other zone


def test_siouxfalls_import_simulates_end_to_end(tmp_path: Path) -> None:
    """Import -> write -> load (real path enumeration) -> simulate: vehicles are conserved and
    stay non-negative."""
    out_dir, _ = _import("SiouxFalls", tmp_path, "demand_scale=0.1", "horizon_s=1800")
    sc = headway.load_scenario(out_dir / "scenario.toml")
    p = make_params(sc)
    sim = rollout(p, np.asarray(p.network.link_human_headway_m))
    s = sim.summary()
    assert s.vehicles_entered > 0 and s.vehicles_exited > 0
    assert s.vehicles_entered == pytest.approx(
        s.vehicles_exited + s.vehicles_in_network, rel=1e-9)
    assert np.all(sim.cell_av_veh >= -1e-9) and np.all(sim.cell_human_veh >= -1e-9)


def test_builtin_siouxfalls_is_what_the_generator_writes() -> None:
    from importlib import resources

    path = Path(str(resources.files("headway.core.scenarios") / "builtin" / "siouxfalls.toml"))
    assert path.read_text(encoding="utf-8") == siouxfalls_toml(DEMAND_SCALE)
    assert "siouxfalls" in headway.builtin_names()
    text = path.read_text(encoding="utf-8")
    assert f"demand_scale = {DEMAND_SCALE:g}" in text and "av_share = 0.5" in text


# ----------------------------------------------------------------------------- conversion rules


def _tiny_tntp(tmp_path: Path, rows: list[str], header_length: str = "Length (m)") -> Path:
    net = tmp_path / "tiny_net.tntp"
    net.write_text(
        f"<NUMBER OF ZONES> 2\n<NUMBER OF NODES> 3\n<FIRST THRU NODE> 3\n"
        f"<NUMBER OF LINKS> {len(rows)}\n<ORIGINAL HEADER>~\tInit\tTerm\tCapacity\t{header_length}"
        "\tFree Flow Time (min)\t;\n<END OF METADATA>\n\n"
        + "".join(f"\t{r}\t0.15\t4\t0\t0\t1\t;\n" for r in rows))
    trips = tmp_path / "tiny_trips.tntp"
    trips.write_text("<NUMBER OF ZONES> 2\n<END OF METADATA>\nOrigin 1\n 2 : 1800.0;\n"
                     "Origin 2\n 1 : 0.0;\n")
    return net


def test_adjustment_rules_are_applied_counted_and_valid(tmp_path: Path) -> None:
    # 1->3: 1000 m in 1 min (16.7 m/s), 3800 veh/h: 2 lanes, n_c = C/v = 0.063 veh/m, fine.
    # 3->2: 100 m in 0 min: a zero-time connector, slowed to take one step.
    # 1->2: 300 m in 5 min (1 m/s) at 1900 veh/h: 1 lane by capacity, but C/v = 0.53 veh/m
    #       > 0.5 x 0.2 veh/m: lanes raised to ceil(0.53 / 0.1) = 6.
    net = _tiny_tntp(tmp_path, ["1\t3\t3800\t1000\t1", "3\t2\t3800\t100\t0",
                                "1\t2\t1900\t300\t5"])
    r = tntp_to_scenario(net, tmp_path / "tiny_trips.tntp")
    sc = r.scenario
    a, b, c = sc.links
    assert sc.simulation.dt_s == 5.0
    assert (a.lanes, b.lanes, c.lanes) == (2.0, 2.0, 6.0)
    assert b.free_flow_speed_mps == pytest.approx(100 / 5.0)
    assert c.human_headway_m == pytest.approx(6 * 1.0 / (1900 / 3600))
    # CFL for the backward wave at the all-AV critical density bounds the minimum headway of
    # the slow link: beta_min >= (cell + v dt) / (cell kappa) = 305 / 60 m, above 0.4 x 11.4 m.
    assert c.av_headway_min_m == pytest.approx(305 / 60, rel=1e-6)
    assert a.av_headway_min_m == pytest.approx(0.4 * a.human_headway_m)
    assert b.av_headway_min_m == pytest.approx(0.4 * b.human_headway_m)
    assert len(r.adjustments) == 3
    assert _count(r, "links: free-flow time per cell below dt = 5 s") == 1
    assert _count(r, "links: human critical density C/v above 0.5 x jam density") == 1
    assert _count(r, "links: AV minimum headway 0.4 x human raised to the CFL bound") == 1
    assert [n.through for n in sc.nodes] == [False, False, True]
    out = tmp_path / "out"
    write_scenario_dir(r, out)
    again = headway.load_scenario(out / "scenario.toml")  # validates, with real path sets
    assert again.links == sc.links and again.demand == sc.demand


def test_cells_dt_profile_and_horizon_options(tmp_path: Path) -> None:
    net = _tiny_tntp(tmp_path, ["1\t3\t3800\t1000\t1", "3\t2\t3800\t2000\t2"])
    o = ImportOptions(cells_per_link=4, dt_s=20.0, demand_profile="triangle",
                      loading_window_s=1800.0, demand_scale=2.0, horizon_s=4000.0)
    sc = tntp_to_scenario(net, tmp_path / "tiny_trips.tntp", options=o).scenario
    assert [lk.cells for lk in sc.links] == [3, 4]  # at most 4, each cell >= v dt
    assert sc.simulation.horizon_steps == 200 and sc.simulation.control_interval_steps == 15
    d = sc.demand[0]
    assert d.times_s == (0.0, 900.0, 1800.0)
    assert d.rates_vps == pytest.approx((0.0, 2 * 2 * 1800 / 3600, 0.0))
    # Triangle: the same vehicles as a constant rate over the window.
    assert 0.5 * 1800.0 * d.rates_vps[1] == pytest.approx(2.0 * 1800 / 3600 * 1800.0)


def test_import_options_validate_and_describe() -> None:
    o = ImportOptions()
    assert len(o.describe()) == len(fields(o))
    assert all(" = " in ln and "  # " in ln for ln in o.describe())
    assert o.horizon_or_default_s == 7200.0
    changed = o.with_settings(["dt_s=2.5", "horizon-s=none", "zone_nodes_through=false",
                               "length_unit=ft", "max_paths_per_od=6"])
    assert (changed.dt_s, changed.horizon_s, changed.zone_nodes_through, changed.length_unit,
            changed.max_paths_per_od) == (2.5, None, False, "ft", 6)
    for bad, message in [
        (["length_unit=yards"], "unknown unit"), (["av_share=1.5"], "av_share"),
        (["dt_s=-1"], "dt_s"), (["max_paths_per_od=1.5"], "an integer"),
        (["cells_per_link=2", "link_model=paper"], "paper"), (["speed"], "KEY=VALUE"),
        (["nope=1"], "KEY one of"), (["max_human_critical_fraction=0.9"], "(0, 0.5]"),
        (["av_headway_min_factor=1.2"], "av_headway_min_factor"),
    ]:
        with pytest.raises(ValueError, match=re.escape(message)):
            o.with_settings(bad)


# ----------------------------------------------------------------------------- GMNS


def test_gmns_fixture_imports_and_loads(tmp_path: Path) -> None:
    code, out, err = _run("gmns", GMNS, "--out", tmp_path / "g")
    assert code == 0, err
    sc = headway.load_scenario(tmp_path / "g" / "scenario.toml")
    assert (len(sc.nodes), len(sc.links), len(sc.demand)) == (5, 6, 1)
    main = sc.links[sc.link_index["1"]]
    assert main.length_m == 464.12 and main.lanes == 2.0
    assert main.free_flow_speed_mps == pytest.approx(60 / 3.6)  # km/h
    # GMNS capacity is per lane: eq. 1 gives back 2 x 1800 veh/h.
    assert main.free_flow_speed_mps * main.lanes / main.human_headway_m * 3600 == pytest.approx(
        3600.0)
    side = sc.links[sc.link_index["4-rev"]]  # the undirected link's other direction
    assert (side.from_node, side.to_node) == ("3", "2")
    # Empty capacity: capacity_per_lane_vph.
    assert side.free_flow_speed_mps / side.human_headway_m * 3600 == pytest.approx(1900.0)
    d = sc.demand[0]
    assert (d.origin, d.destination, d.rates_vps[0]) == ("1", "5", pytest.approx(1500 / 3600))
    assert "1 OD pairs dropped: no path" in out and "1 links added" in out
    # Node 2 is 0.005 degrees of longitude east of node 1 at latitude 33.42: about 464 m.
    n1, n2 = sc.nodes[0], sc.nodes[1]
    assert n2.x_m - n1.x_m == pytest.approx(464.0, rel=2e-3)


def test_gmns_config_units_and_zone_options(tmp_path: Path) -> None:
    folder = tmp_path / "g"
    shutil.copytree(GMNS, folder)
    (folder / "config.csv").write_text("dataset_name,long_length,speed\nx,mile,mph\n")
    r = gmns_to_scenario(folder, ImportOptions(zone_nodes_through=False))
    link = r.scenario.links[0]
    assert link.length_m == pytest.approx(464.12 * MI)
    assert link.free_flow_speed_mps == pytest.approx(60 * MI / 3600)
    assert [n.through for n in r.scenario.nodes] == [False, True, True, True, False]
    assert "lengths in mi (config.csv long_length)" in r.notes


# ----------------------------------------------------------------------------- errors


def _tntp_args(tmp_path: Path, net: str, trips: str | None = None) -> list[str | Path]:
    (tmp_path / "bad_net.tntp").write_text(net)
    (tmp_path / "bad_trips.tntp").write_text(
        trips or "<NUMBER OF ZONES> 2\n<END OF METADATA>\nOrigin 1\n 2 : 5.0;\n")
    return ["tntp", tmp_path / "bad_net.tntp", tmp_path / "bad_trips.tntp"]


_NET = ("<NUMBER OF ZONES> 2\n<NUMBER OF NODES> 3\n<FIRST THRU NODE> 1\n<NUMBER OF LINKS> 2\n"
        "<ORIGINAL HEADER>~\tInit\tTerm\tCapacity\tLength (ft)\t;\n<END OF METADATA>\n"
        "\t1\t3\t1000\t500\t1\t0.15\t4\t0\t0\t1\t;\n\t3\t2\t1000\t500\t1\t0.15\t4\t0\t0\t1\t;\n")

_TNTP_ERRORS = [
    (_NET.replace("\t3\t2\t1000\t500", "\t3\t2\tabc\t500"), None,
     r"bad_net\.tntp:8: capacity: non-numeric value 'abc'"),
    (_NET.replace("\t3\t2\t1000", "\t3\t9\t1000"), None,
     r"bad_net\.tntp:8: term_node: unknown node 9"),
    (_NET.replace("\t3\t2\t1000", "\t3\t2\t0"), None, r"bad_net\.tntp:8: capacity must be "
                                                      "positive"),
    (_NET.replace("\t3\t2\t1000\t500\t1", "\t3\t2\t1000\t0\t0"), None,
     r"bad_net\.tntp: line 8: length: must be > 0"),
    # Lengths 10 and times 0.25: km and h (40 km/h, 10 km links) and mi and h (64 km/h) are
    # both plausible readings, so the import refuses to guess.
    (_NET.replace("Length (ft)", "Length").replace("1000\t500\t1\t", "1000\t10\t0.25\t"),
     None, r"bad_net\.tntp: length: unit unknown.*2 readings.*km and h: median 40 km/h.*mi and "
           r"h: median 64 km/h.*-o length_unit=\.\.\. -o time_unit=\.\.\."),
    (_NET, "<NUMBER OF ZONES> 2\n<END OF METADATA>\nOrigin 1\n 2 : lots;\n",
     r"bad_trips\.tntp:4: demand is not a number"),
    (_NET, "<NUMBER OF ZONES> 5\n<END OF METADATA>\nOrigin 1\n 2 : 1;\n",
     r"bad_trips\.tntp: <NUMBER OF ZONES>: 5 zones, but the network"),
]


def _check_failed(args: list[str | Path], tmp_path: Path, pattern: str) -> None:
    before = sorted(p.name for p in tmp_path.iterdir())
    code, out, err = _run(*args, "--out", tmp_path / "out")
    assert code == 2, (out, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert re.search(pattern, lines[0]), lines[0]
    assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no temp left


@pytest.mark.parametrize(("net", "trips", "pattern"), _TNTP_ERRORS)
def test_tntp_errors_one_line_exit_2_nothing_written(tmp_path: Path, net: str,
                                                     trips: str | None, pattern: str) -> None:
    _check_failed(_tntp_args(tmp_path, net, trips), tmp_path, pattern)


def test_tntp_missing_files_and_bad_node_file(tmp_path: Path) -> None:
    args = _tntp_args(tmp_path, _NET)
    _check_failed(["tntp", tmp_path / "none_net.tntp", args[2]], tmp_path,
                  r"none_net\.tntp: cannot read")
    _check_failed(["tntp", args[1], tmp_path / "none_trips.tntp"], tmp_path,
                  r"none_trips\.tntp: cannot read")
    nodes = tmp_path / "bad_node.tntp"
    for body, pattern in [("node x y ;\n1 0 0 ;\n1 5 5 ;\n", r"line 3: node: duplicate node 1"),
                          ("node x y ;\n1 0 zero ;\n", r"line 2: y: non-numeric value 'zero'"),
                          ("node x y ;\n7 0 0 ;\n", r"line 2: node: unknown node 7")]:
        nodes.write_text(body)
        _check_failed([*args, "--nodes", nodes], tmp_path, r"bad_node\.tntp: " + pattern)


def _gmns_case(tmp_path: Path, file: str, old: str, new: str) -> Path:
    folder = tmp_path / "g"
    if folder.exists():
        shutil.rmtree(folder)
    shutil.copytree(GMNS, folder)
    path = folder / file
    if old == "<delete>":
        path.unlink()
    else:
        text = path.read_text()
        assert old in text, old
        path.write_text(text.replace(old, new, 1))
    return folder


_GMNS_ERRORS = [
    ("demand.csv", "<delete>", "", r"demand\.csv: file: no such file"),
    ("link.csv", ",free_speed,", ",speed_kmh,", r"link\.csv: line 1: free_speed: missing column"),
    ("link.csv", ",464.12,primary", ",far,primary",
     r"link\.csv: line 2: length: expected a number, got 'far'"),
    ("link.csv", "9001,2,4,", "9001,2,44,", r"link\.csv: line 3: to_node_id: unknown node '44'"),
    ("link.csv", "\n5,Cut Ln", "\n1,Cut Ln", r"link\.csv: line 6: link_id: duplicate link id '1'"),
    ("link.csv", "60,2,1800,auto", "60,2,0,auto", r"link\.csv: line 2: capacity: must be "
                                                   r"finite and > 0, got 0"),
    ("link.csv", "9003,3,4,1,", "9003,3,4,maybe,",
     r"link\.csv: line 6: directed: expected true or false"),
    ("node.csv", ",3,103,", ",2,103,", r"node\.csv: line 4: node_id: duplicate node id '2'"),
    # Several nodes of one zone get a centroid unless -o gmns_zone_connectors=error (the
    # multi-node zones themselves: tests/test_import_zones.py).
    ("node.csv", ",,,200,", ",,,100,", r"node\.csv: line 6: zone_id: zone '100' is also node "
                                       r"'1'.s \(line 2\); headway needs one node per zone"),
    ("demand.csv", "100,200,1500", "100,300,1500",
     r"demand\.csv: line 2: d_zone_id: unknown zone '300'"),
    ("demand.csv", "100,200,1500", "100,200,-5", r"demand\.csv: line 2: volume: must be finite "
                                                 r"and >= 0"),
]


@pytest.mark.parametrize(("file", "old", "new", "pattern"), _GMNS_ERRORS)
def test_gmns_errors_one_line_exit_2_nothing_written(tmp_path: Path, file: str, old: str,
                                                     new: str, pattern: str) -> None:
    folder = _gmns_case(tmp_path, file, old, new)
    strict = ["-o", "gmns_zone_connectors=error", "-o", "unknown_zones=error"]
    _check_failed(["gmns", folder, *strict], tmp_path, pattern)


def test_gmns_bad_config_unit_and_out_folder_rules(tmp_path: Path) -> None:
    folder = _gmns_case(tmp_path, "demand.csv", "o_zone_id", "o_zone_id")
    (folder / "config.csv").write_text("long_length,speed\nfurlong,mph\n")
    _check_failed(["gmns", folder], tmp_path,
                  r"config\.csv: line 2: long_length: unknown unit 'furlong'")
    (folder / "config.csv").unlink()
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code, _, err = _run("gmns", folder, "--out", out)
    assert code == 2 and err.startswith("error: --out:") and "already holds files" in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    (out / "keep.txt").unlink()  # an empty folder is replaced
    code, _, err = _run("gmns", folder, "--out", out, "-o", "av_share=2")
    assert code == 2 and "av_share: must be in [0, 1]" in err
    code, out_text, err = _run("gmns", folder, "--out", out)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["scenario.toml"]


def test_written_files_honour_the_umask(tmp_path: Path) -> None:
    import os

    old = os.umask(0o027)
    try:
        r = gmns_to_scenario(GMNS)
        write_scenario_dir(r, tmp_path / "o", inline_limit=0)
    finally:
        os.umask(old)
    assert (tmp_path / "o").stat().st_mode & 0o777 == 0o750
    assert {p.stat().st_mode & 0o777 for p in (tmp_path / "o").iterdir()} == {0o640}


def test_header_comment_lists_every_option_and_adjustment(tmp_path: Path) -> None:
    code, _, err = _run("gmns", GMNS, "--out", tmp_path / "g", "-o", "demand_scale=0.5")
    assert code == 0, err
    text = (tmp_path / "g" / "scenario.toml").read_text()
    header = [ln for ln in text.splitlines() if ln.startswith("#")]
    for f in fields(ImportOptions):
        assert any(ln.startswith(f"#   {f.name} = ") for ln in header), f.name
    assert "#   demand_scale = 0.5  # " in text
    assert any("1 links added" in ln for ln in header)
    assert headway.load_scenario(tmp_path / "g" / "scenario.toml").demand[0].rates_vps[0] == (
        0.5 * 1500 / 3600)



def test_every_option_is_documented() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "networks.md").read_text()
    for f in fields(ImportOptions):
        assert f"| `{f.name}` |" in doc, f.name
