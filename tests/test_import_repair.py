"""Connectors and placeholders, units read from a file's speeds, the links reported as looking
wrong, and ``--demand-scale auto``, on small TNTP files written here in the layouts of the
collection's networks (Berlin's zero-length 999,999 connectors, Winnipeg's capacity 1)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import headway
from headway import make_params, rollout
from headway.cli.app import app
from headway.networks import ImportOptions, tntp_to_scenario, write_scenario_dir
from headway.networks.autoscale import find_demand_scale
from headway.networks.infer_units import UnitsUnclear, infer_units

_HEAD = ("<NUMBER OF ZONES> 2\n<NUMBER OF NODES> 4\n<FIRST THRU NODE> 3\n<NUMBER OF LINKS> {n}\n"
         "<ORIGINAL HEADER>~\tInit\tTerm\tCapacity\tLength\tFree Flow Time\t;\n"
         "<END OF METADATA>\n")


def _net(tmp_path: Path, rows: list[tuple[int, int, float, float, float, float, float]],
         trips: float = 1000.0) -> tuple[Path, Path]:
    body = "".join(f"\t{a}\t{b}\t{c}\t{length}\t{t}\t{bb}\t{p}\t0\t0\t1\t;\n"
                   for a, b, c, length, t, bb, p in rows)
    (tmp_path / "x_net.tntp").write_text(_HEAD.format(n=len(rows)) + body)
    (tmp_path / "x_trips.tntp").write_text(
        f"<NUMBER OF ZONES> 2\n<END OF METADATA>\nOrigin 1\n 2 : {trips};\n")
    return tmp_path / "x_net.tntp", tmp_path / "x_trips.tntp"


# Berlin's layout: zones 1 and 2 hang on connectors of capacity 999,999, length 0, time 0,
# b 0; the road 3 -> 4 is 414 (ft) in 12.67 (s), 2,800 veh/h, as berlin-center_net.tntp's rows.
_BERLIN = [(1, 3, 999999, 0, 0, 0, 4), (3, 1, 999999, 0, 0, 0, 4),
           (3, 4, 2800, 414, 12.67, 1, 4), (4, 3, 2800, 414, 12.67, 1, 4),
           (2, 4, 999999, 0, 0, 0, 4), (4, 2, 999999, 0, 0, 0, 4)]


def _cap_vph(lk: headway.core.scenarios.spec.LinkSpec) -> float:
    return lk.free_flow_speed_mps * lk.lanes / lk.human_headway_m * 3600.0


def test_zero_length_placeholder_connectors_become_links_that_carry(tmp_path: Path) -> None:
    net, trips = _net(tmp_path, _BERLIN)
    r = tntp_to_scenario(net, trips, options=ImportOptions(length_unit="ft", time_unit="s"))
    sc = r.scenario
    conn = sc.links[sc.link_index["1-3"]]
    road = sc.links[sc.link_index["3-4"]]
    # Rule 1: the capacity out of node 3 over real links (2,800 veh/h); rule 2: 100 m.
    assert _cap_vph(conn) == pytest.approx(2800.0)
    assert conn.length_m == 100.0
    assert _cap_vph(road) == pytest.approx(2800.0)
    assert road.length_m == pytest.approx(414 * 0.3048)
    (found,) = [a for a in r.adjustments if a.what.startswith("links found as placeholders")]
    assert found.count == 4 and "b = 0" in found.what
    assert any(a.count == 4 and a.what.startswith("links: length 0 and free-flow time 0 set to 100 m")
               for a in r.adjustments)
    write_scenario_dir(r, tmp_path / "s")
    p = make_params(headway.load_scenario(tmp_path / "s" / "scenario.toml"))
    s = rollout(p, np.asarray(p.network.link_human_headway_m), record_cells=False).summary()
    assert s.vehicles_exited / s.vehicles_entered > 0.99  # 1,000 veh/h through 2,800 veh/h


def test_keep_leaves_the_placeholders_and_refuses_zero_lengths(tmp_path: Path) -> None:
    net, trips = _net(tmp_path, _BERLIN)
    with pytest.raises(ValueError, match=r"x_net\.tntp: line 7: length: must be > 0, got 0"):
        tntp_to_scenario(net, trips, options=ImportOptions(length_unit="ft", time_unit="s",
                                                           connectors="keep"))


def test_capacity_one_everywhere_is_recovered_from_b(tmp_path: Path) -> None:
    # Winnipeg's layout: capacity 1 on every link, b = 0.15 / C^power; connectors b = 0.
    rows = [(1, 3, 1, 0.5, 0.5, 0.0, 0), (3, 4, 1, 0.78, 0.78, 0.15 / 2000.0 ** 4, 4),
            (4, 3, 1, 0.78, 0.78, 0.15 / 1500.0 ** 4.2, 4.2), (4, 2, 1, 0.5, 0.5, 0.0, 0)]
    net, trips = _net(tmp_path, rows)
    r = tntp_to_scenario(net, trips)
    sc = r.scenario
    assert _cap_vph(sc.links[sc.link_index["3-4"]]) == pytest.approx(2000.0)
    assert _cap_vph(sc.links[sc.link_index["4-3"]]) == pytest.approx(1500.0)
    # Connector 4 -> 2: the capacity into node 4 over real links; 1 -> 3: out of node 3.
    assert _cap_vph(sc.links[sc.link_index["4-2"]]) == pytest.approx(2000.0)
    assert _cap_vph(sc.links[sc.link_index["1-3"]]) == pytest.approx(2000.0)
    assert any(a.count == 2 and "recovered from b" in a.what for a in r.adjustments)
    # Lengths equal the times: read as miles and minutes (60 mph).
    assert any("lengths in mi (lengths equal the free-flow times" in n for n in r.notes)
    assert sc.links[sc.link_index["3-4"]].free_flow_speed_mps == pytest.approx(1609.344 / 60)


def test_units_inferred_from_speeds_with_their_evidence() -> None:
    ok = np.ones(4, dtype=bool)
    # Berlin-Center's ratio, about 37 length units per time unit: ft and s (41 km/h, 84 m
    # links) is the only reading with plausible speeds and lengths (m and s: 133 km/h; km and
    # h, mi and h: links of hundreds of kilometres).
    length = np.array([414.0, 200.0, 300.0, 250.0])
    time = np.array([11.0, 5.4, 8.1, 6.8])
    lu, tu, note = infer_units(length, time, ok, None, None)
    assert (lu, tu) == ("ft", "s")
    assert re.search(r"median \d+ km/h, 95% below \d+ km/h, median length \d+ m", note)
    # Known length unit: only the time unit is read.
    assert infer_units(length, time / 60.0, ok, "ft", None)[:2] == ("ft", "min")
    # km and h against mi and h: both plausible, refused with both listed.
    with pytest.raises(UnitsUnclear, match=r"2 readings.*km and h: median 40 km/h.*mi and h"):
        infer_units(np.full(4, 10.0), np.full(4, 0.25), ok, None, None)
    # Nothing plausible: the nearest reading, flagged.
    lu, tu, note = infer_units(np.full(4, 1.0), np.full(4, 1e-6), ok, "m", None)
    assert note.startswith("WARNING: no reading of the units gives plausible speeds")
    # Placeholders are not evidence: the zero-time rows would make every reading infinite.
    mask = np.array([True, True, True, True, False])
    lu, tu, _ = infer_units(np.append(length, 5.0), np.append(time, 1e-9), mask, None, None)
    assert (lu, tu) == ("ft", "s")


def test_links_that_look_wrong_are_named(tmp_path: Path) -> None:
    rows = [(1, 3, 4000, 1.0, 1.0, 0.15, 4), (3, 4, 100, 1.0, 1.0, 0.15, 4),
            (4, 2, 4000, 1.0, 1.0, 0.15, 4), (3, 2, 4000, 10.0, 1.0, 0.15, 4)]
    net, trips = _net(tmp_path, rows)
    r = tntp_to_scenario(net, trips, options=ImportOptions(length_unit="mi", time_unit="min"))
    low = [n for n in r.notes if "capacity below 0.1" in n]
    fast = [n for n in r.notes if "free-flow speed above 200 km/h" in n]
    assert len(low) == 1 and "3-4 (100 against 4,000 veh/h)" in low[0]
    assert len(fast) == 1 and "3-2 (966 km/h)" in fast[0]


def _bottleneck(tmp_path: Path) -> tuple[Path, Path]:
    # One road of 1,800 veh/h (1 lane of 0.2 veh/m) between two zones, 3,600 veh/h demanded.
    rows = [(1, 3, 3800, 0.5, 0.5, 0.15, 4), (3, 4, 1800, 2.0, 2.0, 0.15, 4),
            (4, 2, 3800, 0.5, 0.5, 0.15, 4)]
    return _net(tmp_path, rows, trips=3600.0)


def test_auto_scale_is_the_largest_feasible_scale(tmp_path: Path) -> None:
    net, trips = _bottleneck(tmp_path)
    o = ImportOptions(length_unit="mi", time_unit="min")
    found = find_demand_scale(tntp_to_scenario(net, trips, options=o), completed=0.99)
    # The road passes 1,800 veh/h for 2 h: about 3,600 of the 3,600 s x rate vehicles, less
    # the trip time; the scale found must be feasible and 10% more must not be.
    assert 0.2 < found.scale < 1.0
    best = found.best()
    assert best is not None and found.feasible(best)
    assert found.reference_share == pytest.approx(1.0)  # every trip arrives at free flow
    assert any(t.scale > found.scale and not found.feasible(t) and t.scale < 1.1 * found.scale
               for t in found.trials)
    assert found.rollouts <= 6
    for scale, ok in ((found.scale, True), (1.1 * found.scale, False)):
        r = tntp_to_scenario(net, trips, options=o.with_settings([f"demand_scale={scale}"]))
        write_scenario_dir(r, tmp_path / f"s{scale}")
        p = make_params(headway.load_scenario(tmp_path / f"s{scale}" / "scenario.toml"))
        s = rollout(p, np.asarray(p.network.link_human_headway_m), record_cells=False).summary()
        assert (s.vehicles_exited / s.vehicles_entered >= 0.99) is ok, scale


def test_cli_demand_scale_auto_records_the_scale_and_criterion(tmp_path: Path) -> None:
    net, trips = _bottleneck(tmp_path)
    args = ["import", "tntp", str(net), str(trips), "--out", str(tmp_path / "o"), "-o",
            "length_unit=mi", "-o", "time_unit=min", "--demand-scale", "auto"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.stderr
    assert "auto scale: rollout 1:" in res.stderr
    text = (tmp_path / "o" / "scenario.toml").read_text()
    m = re.search(r"#   demand_scale = ([0-9.e-]+)  #", text)
    assert m is not None and 0.2 < float(m.group(1)) < 1.0
    assert "found by --demand-scale auto: the largest scale at which >= 99.0% of the vehicles " \
           "arrive" in text
    assert "demand     " in res.stdout and "veh/h from 1 origins" in res.stdout
    bad = CliRunner().invoke(app, [*args[:-1], "lots"])
    assert bad.exit_code == 2 and "--demand-scale: expected a number or auto" in bad.stderr
    assert not (tmp_path / "o2").exists()


def test_one_free_flow_time_on_every_link_is_replaced_by_length_over_speed(
        tmp_path: Path) -> None:
    # The asymmetric networks' layout (Hessen, Terrassa, Winnipeg): 0.75 on every link, the
    # speed column holds the speed; lengths in km.
    rows = [(1, 3, 2000, 0.5, 50), (3, 4, 2000, 1.2, 80), (4, 2, 2000, 0.4, 50)]
    body = "".join(f"\t{a}\t{b}\t{c}\t{length}\t0.75\t0.15\t4\t{v}\t0\t1\t;\n"
                   for a, b, c, length, v in rows)
    (tmp_path / "x_net.tntp").write_text(_HEAD.format(n=3) + body)
    (tmp_path / "x_trips.tntp").write_text("<NUMBER OF ZONES> 2\n<END OF METADATA>\nOrigin 1\n"
                                           " 2 : 100;\n")
    r = tntp_to_scenario(tmp_path / "x_net.tntp", tmp_path / "x_trips.tntp",
                         options=ImportOptions(length_unit="km"))
    lk = r.scenario.links[r.scenario.link_index["3-4"]]
    assert lk.free_flow_speed_mps == pytest.approx(80 / 3.6)
    assert any("every link has the free-flow time 0.75 (a placeholder)" in n for n in r.notes)
    assert any(n == "free-flow times in h (the speed column read as length per hour)"
               for n in r.notes)
    # Without the length unit, km and h (53 km/h) and mi and h (85 km/h) are both plausible.
    with pytest.raises(ValueError, match=r"2 readings.*km and h.*mi and h"):
        tntp_to_scenario(tmp_path / "x_net.tntp", tmp_path / "x_trips.tntp")
