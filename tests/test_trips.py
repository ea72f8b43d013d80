"""Trip statistics and gridlock reports (headway.core.simulation.trips, docs/model.md "Trips and
gridlock"): closed forms on one link in free flow and behind a bottleneck, demand-weighted
free-flow times, FIFO per destination with initial vehicles, conservation of counts, and
gridlock on a jammed paper-model link."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.simulation.dynamics import initial_state, rollout
from headway.core.simulation.trips import (
    GRIDLOCK_THRESHOLD_S,
    destination_free_flow_time_s,
    gridlock_report,
    initial_vehicles_per_destination,
    trip_statistics,
    trip_statistics_from_curves,
)

V = 20.0  # free-flow speed [m/s]
HEADWAY = 10.0  # human headway [m]: n_c = 0.1 veh/m per lane, capacity 2 veh/s per lane


def _scenario(links: list[dict[str, Any]], demand: list[dict[str, Any]], *, dt: float,
              horizon: int, model: str = "ctm") -> Any:
    nodes = sorted({lk["from"] for lk in links} | {lk["to"] for lk in links})
    return parse_scenario({
        "name": "trips",
        "simulation": {"dt_s": dt, "horizon_steps": horizon, "link_model": model},
        "route_choice": {"mu_human": 0.0, "mu_av": 0.0},
        "defaults": {"free_flow_speed_mps": V, "human_headway_m": HEADWAY,
                     "av_headway_min_m": HEADWAY, "av_headway_max_m": HEADWAY,
                     "jam_density_vpm_per_lane": 0.25, "lanes": 1},
        "nodes": [{"id": n} for n in nodes],
        "links": links,
        "demand": demand,
    })


def _pulse(origin: str, destination: str, rate_vps: float, until_s: float, dt: float) -> dict:
    """``rate_vps`` at the steps starting before ``until_s``, then nothing."""
    return {"origin": origin, "destination": destination, "av_share": 0.0,
            "times_s": [0.0, until_s - dt, until_s], "rates_vps": [rate_vps, rate_vps, 0.0]}


def _run(scenario: Any, record_cells: bool = True) -> Any:
    p = make_params(scenario)
    return rollout(p, np.full(p.network.num_links, HEADWAY), record_cells=record_cells)


# ----------------------------------------------------------------- hand-made curves


def test_curves_one_step_shift_gives_one_step_trips() -> None:
    """10 vehicles arrive during step 0 and leave during step 1: each takes exactly dt."""
    s = trip_statistics_from_curves(2.0, np.array([[10.0], [0.0]]), np.array([[0.0], [10.0]]),
                                    np.zeros(1), np.array([0.5]))
    assert (s.trips_veh, s.completed_trips_veh, s.completed_share) == (10.0, 10.0, 1.0)
    assert s.mean_trip_time_s == pytest.approx(2.0, rel=1e-14)
    assert s.mean_delay_s == pytest.approx(1.5, rel=1e-14)
    assert s.time_in_system_veh_s == pytest.approx(20.0, rel=1e-14)


def test_curves_initial_vehicles_leave_first() -> None:
    """FIFO per destination with the initial vehicles ahead of the demand: 4 initial vehicles
    leave in step 0; the 6 arrivals of step 0 leave in step 2, so each demand trip takes 2 dt
    and the initial vehicles are not trips. If only 3 leave, over the whole of step 2, the
    vehicle at level 4 + m (arrived at m / 6) leaves at 2 + m / 3: mean 2 + 1.5 / 6."""
    entered = np.array([[6.0], [0.0], [0.0]])
    s = trip_statistics_from_curves(1.0, entered, np.array([[4.0], [0.0], [6.0]]),
                                    np.array([4.0]), np.array([1.0]))
    assert (s.trips_veh, s.completed_trips_veh) == (6.0, 6.0)
    assert (s.initial_vehicles_veh, s.initial_completed_veh) == (4.0, 4.0)
    assert s.mean_trip_time_s == pytest.approx(2.0, rel=1e-14)
    part = trip_statistics_from_curves(1.0, entered, np.array([[4.0], [0.0], [3.0]]),
                                       np.array([4.0]), np.array([1.0]))
    assert part.completed_trips_veh == 3.0 and part.completed_share == 0.5
    assert part.mean_trip_time_s == pytest.approx(2.25, rel=1e-14)
    # Only 2 of the 4 initial vehicles leave: no trip is completed.
    none = trip_statistics_from_curves(1.0, entered, np.array([[2.0], [0.0], [0.0]]),
                                       np.array([4.0]), np.array([1.0]))
    assert none.completed_trips_veh == 0.0 and none.initial_completed_veh == 2.0
    assert math.isnan(none.mean_trip_time_s) and math.isnan(none.mean_delay_s)


def test_curves_reject_inconsistent_shapes() -> None:
    with pytest.raises(ValueError, match="inconsistent shapes"):
        trip_statistics_from_curves(1.0, np.zeros((3, 2)), np.zeros((3, 1)), np.zeros(2),
                                    np.zeros(2))


# ------------------------------------------------------------------- closed forms


@pytest.mark.parametrize(("model", "cells", "dt"), [("ctm", 1, 5.0), ("ctm", 4, 5.0),
                                                   ("paper", 1, 2.0)])
def test_free_flow_trip_time_is_the_free_flow_time(model: str, cells: int, dt: float) -> None:
    """One 1 km link in free flow: every cell passes on a fixed fraction v dt / length of its
    vehicles per step, so a vehicle spends dt / fraction = length / v there on average: the
    mean trip time is L / v = 50 s exactly (once all have left) and the delay 0."""
    sc = _scenario([{"id": "ab", "from": "A", "to": "B", "length_m": 1000.0, "cells": cells}],
                   [_pulse("A", "B", 0.5, 300.0, dt)], dt=dt, horizon=int(3000 / dt), model=model)
    s = trip_statistics(_run(sc))
    assert s.trips_veh == pytest.approx(150.0, rel=1e-12)
    assert s.completed_trips_veh == pytest.approx(150.0, rel=1e-12)
    assert s.mean_free_flow_time_s == 50.0
    assert s.mean_trip_time_s == pytest.approx(50.0, rel=1e-9)
    assert abs(s.mean_delay_s) < 1e-7
    assert s.initial_vehicles_veh == 0.0


def test_bottleneck_queue_adds_the_point_queue_wait() -> None:
    """Demand q = 4 veh/s for t1 = 500 s into a 1-lane CTM link of capacity C = 2 veh/s: the
    link takes C, stays in free flow (n -> n_c from below), and a point queue grows at
    q - C at the origin. The n-th vehicle arrives at n / q and enters at n / C, so the mean
    wait is (q - C) t1 / (2 C) = 250 s; with the link's L / v = 50 s the mean trip time is
    300 s and the mean delay 250 s."""
    sc = _scenario([{"id": "ab", "from": "A", "to": "B", "length_m": 1000.0}],
                   [_pulse("A", "B", 4.0, 500.0, 5.0)], dt=5.0, horizon=700)
    r = _run(sc)
    assert r.vehicles_queued[99, 0] == pytest.approx(1000.0, rel=1e-12)  # (q - C) t1
    s = trip_statistics(r)
    assert s.trips_veh == pytest.approx(2000.0, rel=1e-12)
    assert s.completed_share == pytest.approx(1.0, rel=1e-12)
    assert s.mean_trip_time_s == pytest.approx(300.0, rel=1e-9)
    assert s.mean_delay_s == pytest.approx(250.0, rel=1e-9)
    assert s.total_delay_veh_s == pytest.approx(2000.0 * 250.0, rel=1e-9)
    # Every vehicle has left: its time in system is its trip time.
    assert s.time_in_system_veh_s == pytest.approx(s.total_trip_time_veh_s, rel=1e-9)
    # The same run cut at 1000 s: the queue has just emptied (all 2000 entered by 1000 s);
    # the completed trips are the earliest, which waited less.
    cut = _scenario([{"id": "ab", "from": "A", "to": "B", "length_m": 1000.0}],
                    [_pulse("A", "B", 4.0, 500.0, 5.0)], dt=5.0, horizon=200)
    c = trip_statistics(_run(cut))
    assert 0.9 < c.completed_share < 1.0
    assert c.mean_delay_s < 250.0


def test_free_flow_time_is_demand_weighted_per_destination() -> None:
    """Two origins into one destination over links of 1 and 2 km, demands 1 and 0.5 veh/s:
    a trip to D takes (1 x 50 + 0.5 x 100) / 1.5 s in free flow on average, which is both
    the mean trip time and the mean free-flow time (delay 0), although FIFO per destination
    pairs exits and arrivals of different origins."""
    sc = _scenario([{"id": "1", "from": "O1", "to": "D", "length_m": 1000.0},
                    {"id": "2", "from": "O2", "to": "D", "length_m": 2000.0}],
                   [_pulse("O1", "D", 1.0, 200.0, 5.0), _pulse("O2", "D", 0.5, 200.0, 5.0)],
                   dt=5.0, horizon=800)
    p = make_params(sc)
    expected = (1.0 * 50.0 + 0.5 * 100.0) / 1.5
    np.testing.assert_allclose(destination_free_flow_time_s(p), [expected], rtol=1e-14)
    s = trip_statistics(_run(sc))
    assert s.mean_trip_time_s == pytest.approx(expected, rel=1e-9)
    assert abs(s.mean_delay_s) < 1e-7


def test_free_flow_time_is_the_fastest_path_of_the_od() -> None:
    """A shortcut and a detour: the OD's free-flow time is the shortcut's, whatever the shares."""
    sc = _scenario([{"id": "s", "from": "A", "to": "B", "length_m": 1000.0},
                    {"id": "d1", "from": "A", "to": "C", "length_m": 1000.0},
                    {"id": "d2", "from": "C", "to": "B", "length_m": 1000.0}],
                   [_pulse("A", "B", 0.2, 100.0, 5.0)], dt=5.0, horizon=400)
    np.testing.assert_allclose(destination_free_flow_time_s(make_params(sc)), [50.0])
    s = trip_statistics(_run(sc))
    # Uniform shares: half the vehicles take the 100 s detour in free flow.
    assert s.mean_trip_time_s == pytest.approx(75.0, rel=1e-9)
    assert s.mean_delay_s == pytest.approx(25.0, rel=1e-9)


def test_counts_are_conserved_with_initial_vehicles() -> None:
    """braess-paradox (initial vehicles, congested): trips + initial = completed + initial
    completed + in network + queued, the initial vehicles recovered per destination are the initial state's, and the trip figures
    do not depend on whether cells were recorded."""
    sc = load_scenario("braess-paradox")
    p = make_params(sc)
    r = rollout(p, np.full(p.network.num_links, 3.0))
    s = trip_statistics(r)
    assert s.trips_veh == pytest.approx(float(r.vehicles_entered[:, 0].sum()), rel=1e-12)
    left = float(r.vehicles_in_network[-1, 0] + r.vehicles_queued[-1, 0])
    np.testing.assert_allclose(s.trips_veh + s.initial_vehicles_veh,
                               s.completed_trips_veh + s.initial_completed_veh + left, rtol=1e-10)
    assert s.initial_vehicles_veh == pytest.approx(float(r.vehicles_initial[0]), rel=1e-10)
    st = initial_state(p)
    net = p.network
    per_dest = np.bincount(net.ld_dest[net.slot_ld], weights=st.vehicles[0].sum(axis=0),
                           minlength=net.num_destinations)
    np.testing.assert_allclose(initial_vehicles_per_destination(r), per_dest, rtol=1e-9,
                               atol=1e-9)
    assert 0.0 < s.completed_trips_veh < s.trips_veh
    assert s.mean_delay_s > 0.0
    r2 = rollout(p, np.full(p.network.num_links, 3.0), record_cells=False)
    assert trip_statistics(r2) == s


def test_batch_members_are_reported_separately() -> None:
    """Two states with demand scales 1 and 2 on the bottleneck: member 1 has twice the trips."""
    sc = _scenario([{"id": "ab", "from": "A", "to": "B", "length_m": 1000.0}],
                   [_pulse("A", "B", 1.0, 500.0, 5.0)], dt=5.0, horizon=400)
    p = make_params(sc)
    st = initial_state(p, 2, demand_scale=np.array([1.0, 3.0]))
    r = rollout(p, np.full(1, HEADWAY), state=st)
    a, b = trip_statistics(r, 0), trip_statistics(r, 1)
    assert b.trips_veh == pytest.approx(3.0 * a.trips_veh, rel=1e-12)
    assert a.mean_delay_s == pytest.approx(0.0, abs=1e-7)  # 1 veh/s < C: free flow
    # 3 veh/s > C = 2 veh/s: the point-queue wait (q - C) t1 / (2 C) = 125 s.
    assert b.mean_delay_s == pytest.approx((3.0 - 2.0) * 500.0 / (2 * 2.0), rel=1e-9)


# ------------------------------------------------------------------------- gridlock


def _jam(blocked: bool, horizon: int, record_cells: bool = True) -> Any:
    """Paper model: O -> V -> X, the second link initially at jam density when ``blocked``
    (eq. 3 gives it zero outflow, so it never discharges), demand 0.5 veh/s into the first."""
    links = [{"id": "ov", "from": "O", "to": "V", "length_m": 400.0},
             {"id": "vx", "from": "V", "to": "X", "length_m": 400.0,
              "initial_human": 100.0 if blocked else 0.0}]  # jam 0.25 veh/m x 400 m
    demand = [{"origin": "O", "destination": "X", "av_share": 0.0, "times_s": [0.0],
               "rates_vps": [0.5]}]
    return _run(_scenario(links, demand, dt=5.0, horizon=horizon, model="paper"), record_cells)


def test_jammed_paper_link_is_reported_as_gridlock() -> None:
    """The jammed link is stuck from the first step: reported at 600 s with its 100 veh. The
    link behind it fills (it can send nothing) and is reported later, when it has held
    more than 0.5 veh for 600 s without sending."""
    r = _jam(True, 240)
    g = gridlock_report(r)
    assert g.source == "series" and g.threshold_s == GRIDLOCK_THRESHOLD_S
    assert set(g.link_ids) == {"ov", "vx"}
    vx = g.links[g.link_ids.index("vx")]
    assert vx.first_detected_s == pytest.approx(600.0, rel=1e-12)
    assert vx.vehicles_at_detection_veh == pytest.approx(100.0, rel=1e-12)
    assert vx.stuck_at_end_s == pytest.approx(1200.0, rel=1e-12)
    ov = g.links[g.link_ids.index("ov")]
    assert 600.0 < ov.first_detected_s <= 1200.0
    assert g.first_detected_s == 600.0
    assert g.vehicles_at_end_veh == pytest.approx(100.0 + ov.vehicles_at_end_veh, rel=1e-12)
    assert math.isclose(trip_statistics(r).completed_trips_veh, 0.0)
    # The jammed link is at jam density at the end; the one behind it fills to jam too.
    assert "vx" in g.jammed_at_end
    jammed = g.jammed_at_end
    assert g.vehicles_jammed_at_end_veh == pytest.approx(
        sum(x.vehicles_at_end_veh for x in g.links if x.link_id in jammed), rel=1e-12)
    # A higher threshold than the run: nothing.
    assert gridlock_report(r, threshold_s=1500.0).count == 0
    # The end-of-run report from the final state finds the same links and detection times.
    f = gridlock_report(_jam(True, 240, record_cells=False))
    assert f.source == "final_state" and set(f.link_ids) == {"ov", "vx"}
    for link in g.links:
        other = f.links[f.link_ids.index(link.link_id)]
        assert other.first_detected_s == pytest.approx(link.first_detected_s, rel=1e-12)
        assert other.vehicles_at_end_veh == pytest.approx(link.vehicles_at_end_veh, rel=1e-12)
        assert math.isnan(other.vehicles_at_detection_veh)


def test_free_flow_is_not_gridlock() -> None:
    for record in (True, False):
        g = gridlock_report(_jam(False, 240, record_cells=record))
        assert g.count == 0 and math.isnan(g.first_detected_s) and g.vehicles_at_end_veh == 0.0
        assert g.jammed_at_end == () and g.vehicles_jammed_at_end_veh == 0.0
    with pytest.raises(ValueError, match="threshold_s"):
        gridlock_report(_jam(False, 10), threshold_s=0.0)


def test_ring_spillback_gridlock_is_reported() -> None:
    """Four 500 m CTM links in a ring A -> B -> C -> D -> A, each node sending 1.5 veh/s for
    30 min to the node three links ahead (above the 2 veh/s capacity once through traffic
    joins). The vehicles that reach their destination leave (the sink is not behind the FIFO),
    so every link ends up full of vehicles that must enter the next, full, link. The ring
    locks up at jam density (0.25 veh/m x 500 m = 125 veh per link), every link is reported
    as gridlocked and jammed, and almost no trip completes; the report's warning names them."""
    nodes = ["A", "B", "C", "D"]
    links = [{"id": f"{a}{b}", "from": a, "to": b, "length_m": 500.0}
             for a, b in zip(nodes, nodes[1:] + nodes[:1], strict=True)]
    demand = [_pulse(a, nodes[(i + 3) % 4], 1.5, 1800.0, 5.0) for i, a in enumerate(nodes)]
    r = _run(_scenario(links, demand, dt=5.0, horizon=720))
    g = gridlock_report(r)
    assert sorted(g.link_ids) == ["AB", "BC", "CD", "DA"]
    assert sorted(g.jammed_at_end) == ["AB", "BC", "CD", "DA"]
    assert g.vehicles_at_end_veh == pytest.approx(4 * 125.0, rel=1e-9)
    assert all(x.stuck_at_end_s > 0 for x in g.links)
    s = trip_statistics(r)
    assert s.completed_share < 0.05
    assert r.vehicles_queued[-1, 0] + g.vehicles_at_end_veh == pytest.approx(
        s.trips_veh - s.completed_trips_veh, rel=1e-9)
    text = g.warning()
    assert text.startswith("warning: gridlock: 4 link(s)") and "500.0 veh on them" in text
    assert all(f"{x} (125.0 veh)" in text for x in ("AB", "BC", "CD", "DA"))
    assert gridlock_report(_jam(False, 240)).warning() == ""
