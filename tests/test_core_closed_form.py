"""Closed-form checks of the destination-based core: free-flow travel time on one link, the
discharge of a CTM bottleneck at capacity, a diverge held back by its blocked exit (FIFO),
a merge sharing supply in proportion to capacity (Tampère et al. 2011), and node split ratios
that follow the current route shares (docs/model.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.simulation.dynamics import initial_state, rollout, step
from headway.core.simulation.state import State

V = 20.0  # free-flow speed [m/s]


def _doc(links: list[dict[str, Any]], demand: list[dict[str, Any]], *, dt: float,
         horizon: int, model: str = "ctm", mu: float = 0.0) -> dict[str, Any]:
    nodes = sorted({lk["from"] for lk in links} | {lk["to"] for lk in links})
    return {
        "name": "closed-form",
        "simulation": {"dt_s": dt, "horizon_steps": horizon, "link_model": model},
        "route_choice": {"mu_human": mu, "mu_av": mu},
        "defaults": {"free_flow_speed_mps": V, "human_headway_m": 10.0,
                     "av_headway_min_m": 10.0, "av_headway_max_m": 10.0,
                     "jam_density_vpm_per_lane": 0.25, "lanes": 1},
        "nodes": [{"id": n} for n in nodes],
        "links": links,
        "demand": demand,
    }


def _human(origin: str, destination: str, times: list[float], rates: list[float]) -> dict:
    return {"origin": origin, "destination": destination, "av_share": 0.0, "times_s": times,
            "rates_vps": rates}


def _link_slots(p, link: int) -> slice:
    return slice(int(p.network.link_slot_start[link]), int(p.network.link_slot_start[link + 1]))


def test_free_flow_travel_time_ctm_courant_one() -> None:
    """A pulse of vehicles on a 4-cell CTM link with v dt = cell length moves one cell per step
    and leaves after exactly L / v = 4 steps."""
    doc = _doc([{"id": "ab", "from": "A", "to": "B", "length_m": 400.0, "cells": 4}],
               [_human("A", "B", [0.0, 5.0], [0.05, 0.0])], dt=5.0, horizon=8)
    r = rollout(make_params(parse_scenario(doc)), np.array([10.0]))
    exits = r.vehicles_exited[:, 0]
    np.testing.assert_allclose(exits[4], 0.25, rtol=1e-12)
    assert np.all(exits[[0, 1, 2, 3, 5, 6, 7]] == 0.0)
    # One cell per step: the pulse sits in cell k at the end of step k.
    for k in range(4):
        np.testing.assert_allclose(r.cell_human_veh[k, 0, k], 0.25, rtol=1e-12)
    np.testing.assert_allclose(r.vehicles_exited_per_destination[4, 0], [0.25], rtol=1e-12)


def test_free_flow_paper_model_empties_geometrically() -> None:
    """Paper model, one link in free flow: a fraction v dt / L of its vehicles leaves per step,
    so N_k = N_0 (1 - v dt / L)^k (mean time on the link L / v)."""
    doc = _doc([{"id": "ab", "from": "A", "to": "B", "length_m": 1000.0, "initial_human": 50.0}],
               [_human("A", "B", [0.0], [0.0])], dt=2.0, horizon=20, model="paper")
    r = rollout(make_params(parse_scenario(doc)), np.array([10.0]))
    keep = 1.0 - V * 2.0 / 1000.0
    np.testing.assert_allclose(r.vehicles_in_network[:, 0], 50.0 * keep ** np.arange(1, 21),
                               rtol=1e-12)


def test_ctm_bottleneck_discharges_at_its_capacity() -> None:
    """Two lanes into one: with demand above the bottleneck's capacity C_b = v n_c (eq. 1:
    n_c = 1 / 10 m), a queue forms upstream and the bottleneck takes and discharges exactly C_b."""
    doc = _doc([
        {"id": "a", "from": "O", "to": "M", "length_m": 1000.0, "cells": 10, "lanes": 2},
        {"id": "b", "from": "M", "to": "D", "length_m": 1000.0, "cells": 10},
    ], [_human("O", "D", [0.0], [3.0])], dt=5.0, horizon=60)
    p = make_params(parse_scenario(doc))
    r = rollout(p, np.array([10.0, 10.0]))
    capacity = V * 1.0 / 10.0  # 2 veh/s
    last_a = int(p.network.link_first_cell[1]) - 1
    # The first vehicles reach the node at step 10, the destination at step 20.
    np.testing.assert_allclose(r.cell_outflow_vps[10:, 0, last_a], capacity, rtol=1e-12)
    np.testing.assert_allclose(r.vehicles_exited[20:, 0], capacity * 5.0, rtol=1e-9)
    # The bottleneck link stays in free flow below its critical density.
    b_cells = slice(int(p.network.link_first_cell[1]), int(p.network.link_first_cell[2]))
    assert np.all(r.cell_density_vpm[:, 0, b_cells] <= 0.1 * (1 + 1e-12))
    # Vehicles pile up upstream at demand minus capacity (before the queue reaches the origin).
    in_a = r.link_vehicles[:, 0, 1, 0]
    np.testing.assert_allclose(np.diff(in_a[12:30]), (3.0 - capacity) * 5.0, rtol=1e-9)


def _diverge(blocked: bool) -> tuple[Any, Any]:
    links = [
        {"id": "ov", "from": "O", "to": "V", "length_m": 400.0, "initial_human": 40.0},
        {"id": "vx", "from": "V", "to": "X", "length_m": 400.0,
         "initial_human": 100.0 if blocked else 0.0},  # 100 veh = jam x length, exactly
        {"id": "vy", "from": "V", "to": "Y", "length_m": 400.0},
    ]
    demand = [_human("O", "X", [0.0], [0.5]), _human("O", "Y", [0.0], [0.5])]
    p = make_params(parse_scenario(_doc(links, demand, dt=1.0, horizon=30, model="paper")))
    return p, rollout(p, np.full(3, 10.0))


def test_diverge_with_a_blocked_exit_holds_the_whole_link() -> None:
    """Paper model: a jammed link never discharges (eq. 3 gives f = 0 at jam), so it receives
    nothing; by FIFO the link feeding it sends nothing either, also not its vehicles bound
    for the free exit, which therefore never see a vehicle. Both links count as stuck."""
    p, r = _diverge(blocked=True)
    np.testing.assert_array_equal(r.cell_outflow_vps[:, 0, [0, 1]], 0.0)
    np.testing.assert_array_equal(r.link_vehicles[:, 0, 1, 2], 0.0)
    np.testing.assert_array_equal(r.vehicles_exited[:, 0], 0.0)
    np.testing.assert_allclose(r.link_stuck_s[:, 0, 0], np.arange(1, 31) * 1.0, rtol=1e-15)
    np.testing.assert_allclose(r.link_stuck_s[:, 0, 1], np.arange(1, 31) * 1.0, rtol=1e-15)
    # Without the jam the same link discharges to both exits.
    p, r = _diverge(blocked=False)
    assert r.cell_outflow_vps[0, 0, 0] > 1.0
    assert r.link_vehicles[0, 0, 1, 2] > 0.5
    np.testing.assert_array_equal(r.link_stuck_s[:, 0, 0], 0.0)


def test_vehicles_at_their_destination_leave_past_a_blocked_turn() -> None:
    """The node's sink is not behind the FIFO of the turns (docs/model.md): on link ov, the
    vehicles bound for V leave at the link's sending rate S / N while the ones bound for the
    jammed link vx wait; vx receives nothing; ov is not stuck while it still sends."""
    links = [
        {"id": "ov", "from": "O", "to": "V", "length_m": 400.0, "initial_human": 40.0},
        {"id": "vx", "from": "V", "to": "X", "length_m": 400.0, "initial_human": 100.0},
    ]
    demand = [_human("O", "V", [0.0], [0.0]), _human("O", "X", [0.0], [0.0])]
    p = make_params(parse_scenario(_doc(links, demand, dt=1.0, horizon=5, model="paper")))
    r = rollout(p, np.full(2, 10.0))
    net = p.network
    x0 = p.initial_vehicles[1]  # human vehicles per slot
    g_v = [g for g in range(int(net.link_ld_start[0]), int(net.link_ld_start[1]))
           if net.ld_exits[g]]
    assert len(g_v) == 1
    s_v, s_x = int(net.ld_first_slot[g_v[0]]), int(net.ld_first_slot[1 - g_v[0]])
    n0 = x0[s_v] + x0[s_x]
    assert n0 == pytest.approx(40.0) and x0[s_v] > 0.0 and x0[s_x] > 0.0
    # Paper model, eq. 3 at n = 40 / 400 = n_c = 0.1 veh/m: f = v n = 2 veh/s, S = 2 veh.
    ratio = 2.0 * 1.0 / n0
    exits = r.vehicles_exited[:, 0]
    np.testing.assert_allclose(exits[0], x0[s_v] * ratio, rtol=1e-12)
    assert np.all(exits > 0.0)
    np.testing.assert_allclose(r.vehicles_exited.sum(), x0[s_v] * (1 - (1 - ratio) ** 5),
                               rtol=1e-9)
    # The vehicles bound for X do not move, and vx holds its 100 veh.
    np.testing.assert_allclose(r.link_vehicles[:, 0, 1, 0], x0[s_x] + x0[s_v] * (1 - ratio) ** np.arange(1, 6),
                               rtol=1e-12)
    np.testing.assert_allclose(r.link_vehicles[:, 0, 1, 1], 100.0, rtol=1e-15)
    np.testing.assert_allclose(r.cell_outflow_vps[0, 0, 0], x0[s_v] * ratio, rtol=1e-12)
    np.testing.assert_array_equal(r.link_stuck_s[:, 0, 0], 0.0)


def test_merge_shares_supply_in_proportion_to_capacity() -> None:
    """CTM merge: a (1 lane, congested: sends C_a = 2 veh/s) and b (2 lanes, free flow: sends
    v n = 3 of its C_b = 4 veh/s) into m, which receives R = w (jam - n) = 3 veh/s. Tampère's
    node model gives each leg R C_i / (C_a + C_b) = 1 and 2 veh/s (a demand-proportional merge
    would give 1.2 and 1.8)."""
    links = [
        {"id": "a", "from": "O1", "to": "M", "length_m": 100.0, "initial_human": 15.0},
        {"id": "b", "from": "O2", "to": "M", "length_m": 100.0, "lanes": 2,
         "initial_human": 15.0},
        {"id": "m", "from": "M", "to": "D", "length_m": 100.0, "lanes": 2,
         "initial_human": 27.5},
    ]
    demand = [_human("O1", "D", [0.0], [0.0]), _human("O2", "D", [0.0], [0.0])]
    p = make_params(parse_scenario(_doc(links, demand, dt=1.0, horizon=3)))
    s, out = step(initial_state(p), np.full(3, 10.0), p)
    wave = V * 0.2 / (0.5 - 0.2)  # backward wave speed of m [m/s]
    supply = wave * (0.5 - 0.275)  # 3 veh/s
    np.testing.assert_allclose(out.cell_outflow_vps[0, :2], [supply / 3, 2 * supply / 3],
                               rtol=1e-12)


def test_node_splits_follow_the_current_route_shares(braess_paper) -> None:
    """At V of braess-paper, vehicles leaving link 0 split between link 2 (path 0-2) and link 4
    (path 0-4-3) in proportion to the current shares of those paths, per class (one OD: the
    split weights ω cancel)."""
    p = make_params(braess_paper)
    s0 = initial_state(p)
    shares = np.array([[0.5, 0.2, 0.3], [0.1, 0.6, 0.3]])  # (AV, human) x paths 0-2, 1-3, 0-4-3
    assert p.network.path_names() == ["0-2", "1-3", "0-4-3"]
    s0 = State(s0.vehicles, s0.queue, np.log(shares)[None], shares[None], s0.stuck_s,
               s0.step, s0.demand_scale)
    s1, out = step(s0, np.full(5, 3.0), p)
    inflow = []
    for link in (2, 4):
        sl = _link_slots(p, link)
        before, after = s0.vehicles[0, :, sl].sum(axis=1), s1.vehicles[0, :, sl].sum(axis=1)
        k = int(p.network.link_first_cell[link])
        left = before * out.cell_outflow_vps[0, k] * p.dt_s / before.sum()
        inflow.append(after - before + left)
    ratio = inflow[0] / inflow[1]
    np.testing.assert_allclose(ratio, shares[:, 0] / shares[:, 2], rtol=1e-9)


@pytest.mark.parametrize("name", ["braess-paper", "braess8-paper", "braess-paradox",
                                  "braess-highway", "two-route"])
def test_builtins_conserve_vehicles(name: str) -> None:
    sc = load_scenario(name)
    p = make_params(sc)
    r = rollout(p, np.array([lk.human_headway_m for lk in sc.links]))
    sm = r.summary()
    total = sm.vehicles_initial + sm.vehicles_entered
    left = sm.vehicles_exited + sm.vehicles_in_network + sm.vehicles_queued
    assert abs(total - left) <= 1e-9 * total
