"""Closed-form checks of the physics: the paper's capacity formula (eq. 1) against hand values,
the fundamental diagram (eq. 3) and the latency (eq. 4), one step of the paper model computed by
hand, route choice (eqs. 6-7), and a CTM bottleneck against LWR kinematic-wave theory.

(The Braess-example equilibrium is in tests/test_tntp_assignment.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from headway.core.arrays.params import make_params
from headway.core.engine.equations import (
    critical_density_link_vpm,
    critical_density_platoon_vpm,
    critical_density_vpm,
    fundamental_flow_vps,
    link_latency_s,
)
from headway.core.scenarios.parse import parse_scenario
from headway.core.scenarios.spec import CRITICAL_DENSITY_MARGIN
from headway.core.simulation.dynamics import initial_state, rollout, step
from headway.core.simulation.series import link_vehicles

# ------------------------------------------------------------------- eq. 1: capacity formula


@pytest.mark.parametrize(
    ("lanes", "alpha", "beta_a", "beta_h", "expected"),
    [
        # braess-paper links 0 and 3 at the paper's AV share 0.8 and the minimum headway
        # (docs/model.md: 2.86 veh/m): 4 / (0.8 * 1 + 0.2 * 3) = 4 / 1.4.
        (4.0, 0.8, 1.0, 3.0, 4.0 / 1.4),
        # ... all-AV at 1 m: the degenerate point n_c = jam = 4 veh/m.
        (4.0, 1.0, 1.0, 3.0, 4.0),
        # Human-only: the AV headway does not matter, 2 / 3.
        (2.0, 0.0, 10.0, 3.0, 2.0 / 3.0),
        # braess-paper link 4 at the maximum headway: 10 / (8 + 0.6).
        (10.0, 0.8, 10.0, 3.0, 10.0 / 8.6),
        (2.0, 0.5, 2.0, 4.0, 2.0 / 3.0),
        (3.0, 0.25, 1.0, 5.0, 0.75),
        (1.0, 0.5, 3.0, 3.0, 1.0 / 3.0),
    ],
)
def test_critical_density_hand_values(lanes, alpha, beta_a, beta_h, expected) -> None:
    assert critical_density_vpm(lanes, alpha, beta_a, beta_h) == pytest.approx(expected, rel=1e-14)


@settings(max_examples=200, deadline=None)
@given(
    lanes=st.floats(0.5, 10.0), alpha=st.floats(0.0, 1.0), beta_a=st.floats(0.5, 20.0),
    beta_h=st.floats(0.5, 20.0),
)
def test_critical_density_is_eq1(lanes, alpha, beta_a, beta_h) -> None:
    """n_c = b / (alpha beta^a + (1 - alpha) beta^h), between the all-human and all-AV values,
    and decreasing in the AV headway when AVs are present."""
    nc = critical_density_vpm(lanes, alpha, beta_a, beta_h)
    assert nc == pytest.approx(lanes / (alpha * beta_a + (1 - alpha) * beta_h), rel=1e-12)
    lo, hi = sorted((lanes / beta_a, lanes / beta_h))
    assert lo * (1 - 1e-12) <= nc <= hi * (1 + 1e-12)
    if alpha > 0.01:
        assert critical_density_vpm(lanes, alpha, beta_a * 1.1, beta_h) < nc


@pytest.mark.parametrize(
    ("lanes", "alpha", "beta_a", "beta_h", "expected"),
    [
        # braess-highway's bounds, half AVs: 1 / (0.25 * 18 + 0.75 * 45) = 1 / 38.25.
        (1.0, 0.5, 18.0, 45.0, 1.0 / 38.25),
        # 3 lanes, 80 % AVs at 25.5 m (0.6 s at 30 m/s plus 7.5 m) against 52.5 m:
        # 3 / (0.64 * 25.5 + 0.36 * 52.5) = 3 / 35.22.
        (3.0, 0.8, 25.5, 52.5, 3.0 / 35.22),
        (2.0, 0.0, 18.0, 45.0, 2.0 / 45.0),
        (2.0, 1.0, 18.0, 45.0, 2.0 / 18.0),
    ],
)
def test_platoon_critical_density_hand_values(lanes, alpha, beta_a, beta_h, expected) -> None:
    got = critical_density_platoon_vpm(lanes, alpha, beta_a, beta_h)
    assert got == pytest.approx(expected, rel=1e-14)


@settings(max_examples=200, deadline=None)
@given(
    lanes=st.floats(0.5, 10.0), alpha=st.floats(0.0, 1.0), beta_a=st.floats(0.5, 20.0),
    beta_h=st.floats(0.5, 20.0),
)
def test_platoon_critical_density_is_eq1_at_the_av_after_av_share(lanes, alpha, beta_a,
                                                                  beta_h) -> None:
    """The platoon variant is eq. 1 with the AV share replaced by the share alpha^2 of
    vehicles that are AVs behind an AV; it lies between the all-human value and eq. 1."""
    got = critical_density_platoon_vpm(lanes, alpha, beta_a, beta_h)
    assert got == pytest.approx(critical_density_vpm(lanes, alpha * alpha, beta_a, beta_h),
                                rel=1e-12)
    lo, hi = sorted((lanes / beta_h, critical_density_vpm(lanes, alpha, beta_a, beta_h)))
    assert lo * (1 - 1e-12) <= got <= hi * (1 + 1e-12)


def test_platoon_critical_density_is_the_mean_spacing_of_a_random_queue() -> None:
    """Derivation check: in a random order of vehicles (each an AV with probability alpha),
    an AV behind an AV at spacing beta^a and every other vehicle at beta^h, the mean spacing
    of a long queue tends to b / n_c of the variant (and not to eq. 1's)."""
    rng = np.random.default_rng(7)
    alpha, beta_a, beta_h, n = 0.6, 25.5, 52.5, 400_000
    av = rng.random(n) < alpha
    spacing = np.where(av[1:] & av[:-1], beta_a, beta_h)
    mean = float(spacing.mean())
    assert 1.0 / mean == pytest.approx(critical_density_platoon_vpm(1.0, alpha, beta_a, beta_h),
                                       rel=2e-3)
    assert 1.0 / mean < 0.9 * critical_density_vpm(1.0, alpha, beta_a, beta_h)


def test_link_critical_density_selects_the_model() -> None:
    """critical_density_link_vpm is eq. 1 for a "mixed" link (platoon = 0) and the platoon
    variant for a "platoon" link (platoon = 1), to the last bit."""
    for args in ((2.0, 0.3, 20.0, 50.0), (3.0, 0.75, 18.0, 45.0), (1.0, 1.0, 25.5, 52.5)):
        assert critical_density_link_vpm(0.0, *args) == critical_density_vpm(*args)
        assert critical_density_link_vpm(1.0, *args) == critical_density_platoon_vpm(*args)


@pytest.mark.parametrize("model", ["paper", "ctm"])
def test_platoon_capacity_model_in_the_dynamics(model) -> None:
    """Two links in series with AV share 0.6 at an applied AV headway of 20 m (human 50 m,
    2 lanes): the "platoon" link gets n_c = 2 / (0.36 * 20 + 0.64 * 50) = 2 / 39.2, the
    "mixed" one downstream eq. 1's n_c = 2 / (0.6 * 20 + 0.4 * 50) = 1 / 16 (larger, so it
    takes all the first sends); each at its critical density discharges at capacity v n_c;
    without the field a link is "mixed", bit for bit."""
    v, length, cells = 20.0, 2000.0, 1 if model == "paper" else 2
    nc_mixed, nc_platoon = 2.0 / (0.6 * 20.0 + 0.4 * 50.0), 2.0 / (0.36 * 20.0 + 0.64 * 50.0)
    links = [dict(length_m=length, lanes=2, jam_density_vpm=0.3, human_headway_m=50.0,
                  initial_av=0.6 * nc * length, initial_human=0.4 * nc * length, cells=cells,
                  capacity_model=cm)
             for nc, cm in ((nc_platoon, "platoon"), (nc_mixed, "mixed"))]
    data = _line_scenario(model, dt=1.0, links=links, rate=0.0)
    p = make_params(parse_scenario(data, "<platoon>"))
    _, out = step(initial_state(p, 1), np.full(2, 20.0), p)
    crit = out.cell_critical_density_vpm[0]
    np.testing.assert_allclose(crit[:cells], nc_platoon, rtol=1e-14)
    np.testing.assert_allclose(crit[cells:], nc_mixed, rtol=1e-14)
    np.testing.assert_allclose(out.cell_outflow_vps[0, [cells - 1, -1]],
                               [v * nc_platoon, v * nc_mixed], rtol=1e-12)
    del data["links"][1]["capacity_model"]
    p_default = make_params(parse_scenario(data, "<platoon>"))
    _, out_default = step(initial_state(p_default, 1), np.full(2, 20.0), p_default)
    assert np.array_equal(out_default.cell_critical_density_vpm, out.cell_critical_density_vpm)


def test_critical_density_and_capacity_in_the_dynamics(braess_paper) -> None:
    """The kernel applies eq. 1 with each link's AV fraction and the applied headway, and clamps
    the degenerate all-AV case below jam density; capacity C = v n_c."""
    p = make_params(braess_paper)
    lanes = np.array([4.0, 2.0, 2.0, 4.0, 10.0])
    s0 = initial_state(p, 3)
    h = np.array([[1.0] * 5, [3.0] * 5, [10.0] * 5])
    _, out = step(s0, h, p)
    # Initial vehicles are 80 % AV on every link.
    for row, beta_a in enumerate((1.0, 3.0, 10.0)):
        expect = lanes / (0.8 * beta_a + 0.2 * 3.0)
        np.testing.assert_allclose(out.cell_critical_density_vpm[row], expect, rtol=1e-13)
    assert out.cell_critical_density_vpm[0, 0] == pytest.approx(2.857142857142857)
    # All-AV at the minimum headway: links 0 and 3 reach n_c = jam = 4, link 4 n_c = jam = 10:
    # clamped to (1 - margin) jam; links 1 and 2 give 2 / 1 = 2 < 4.
    all_av = braess_paper.with_av_share(1.0)
    p1 = make_params(all_av)
    _, out1 = step(initial_state(p1, 1), np.ones(5), p1)
    cap = 1.0 - CRITICAL_DENSITY_MARGIN
    np.testing.assert_allclose(
        out1.cell_critical_density_vpm[0], [4.0 * cap, 2.0, 2.0, 4.0 * cap, 10.0 * cap],
        rtol=1e-13,
    )
    assert np.all(np.isfinite(out1.cell_latency_s))


# ----------------------------------------------------- eq. 3: the fundamental diagram, eq. 4


@settings(max_examples=200, deadline=None)
@given(
    nc=st.floats(0.01, 5.0), jam_factor=st.floats(1.01, 10.0), v=st.floats(1.0, 50.0),
    frac=st.floats(0.0, 1.0),
)
def test_fundamental_diagram(nc, jam_factor, v, frac) -> None:
    """Eq. 3: v n below n_c, C (jam - n)/(jam - n_c) above, 0 at and beyond jam; the capacity
    C = v n_c is reached at the critical density and is the maximum flow."""
    jam = nc * jam_factor
    cap = v * nc
    assert fundamental_flow_vps(nc, nc, jam, v) == pytest.approx(cap, rel=1e-14)
    below = nc * frac
    assert fundamental_flow_vps(below, nc, jam, v) == pytest.approx(v * below, rel=1e-14)
    above = nc + (jam - nc) * frac
    expect = cap * (jam - above) / (jam - nc)
    assert fundamental_flow_vps(above, nc, jam, v) == pytest.approx(expect, rel=1e-12, abs=1e-12)
    # Continuity at n_c and at jam; the maximum is the capacity.
    eps = nc * 1e-9
    assert fundamental_flow_vps(nc + eps, nc, jam, v) == pytest.approx(cap, rel=1e-6)
    assert fundamental_flow_vps(jam, nc, jam, v) == 0.0
    assert fundamental_flow_vps(jam * 1.5, nc, jam, v) == 0.0
    grid = np.linspace(0.0, jam, 257)
    flows = [fundamental_flow_vps(x, nc, jam, v) for x in grid]
    assert max(flows) <= cap * (1 + 1e-12)
    assert min(flows) >= 0.0


def test_fundamental_diagram_hand_values() -> None:
    # braess-paper link 0 at uniform headway: n_c = 4/3, C = 40 veh/s, jam 4.
    assert fundamental_flow_vps(0.5, 4 / 3, 4.0, 30.0) == pytest.approx(15.0)
    assert fundamental_flow_vps(4 / 3, 4 / 3, 4.0, 30.0) == pytest.approx(40.0)
    assert fundamental_flow_vps(2.0, 4 / 3, 4.0, 30.0) == pytest.approx(40.0 * 2.0 / (8 / 3))
    assert fundamental_flow_vps(4.0, 4 / 3, 4.0, 30.0) == 0.0


@settings(max_examples=200, deadline=None)
@given(
    length=st.floats(10.0, 5000.0), nc=st.floats(0.01, 5.0), jam_factor=st.floats(1.01, 10.0),
    v=st.floats(1.0, 50.0), frac=st.floats(0.0, 1.0), cap_factor=st.floats(1.0, 1000.0),
)
def test_latency(length, nc, jam_factor, v, frac, cap_factor) -> None:
    """Eq. 4: the free-flow time d/v up to the critical density; above it the paper's closed form
    d (jam/f + (n_c - jam)/(v n_c)) = d n / f, capped at the maximum latency."""
    jam = nc * jam_factor
    fft = length / v
    max_lat = fft * cap_factor
    below = nc * frac
    assert link_latency_s(length, below, nc, jam, v, max_lat) == pytest.approx(fft, rel=1e-14)
    assert link_latency_s(length, nc, nc, jam, v, max_lat) == pytest.approx(fft, rel=1e-14)
    above = nc + (jam - nc) * frac * 0.999
    if above > nc:
        f = fundamental_flow_vps(above, nc, jam, v)
        paper = length * (jam / f + (nc - jam) / (v * nc))
        got = link_latency_s(length, above, nc, jam, v, max_lat)
        assert got == pytest.approx(min(paper, max_lat), rel=1e-9)
        assert got >= fft * (1 - 1e-12)
    assert link_latency_s(length, jam, nc, jam, v, max_lat) == max_lat
    assert link_latency_s(length, 2 * jam, nc, jam, v, max_lat) == max_lat
    # Non-decreasing in density.
    grid = np.linspace(0.0, jam, 101)
    lat = [link_latency_s(length, x, nc, jam, v, max_lat) for x in grid]
    assert all(b >= a * (1 - 1e-12) for a, b in zip(lat, lat[1:], strict=False))


def test_latency_hand_values() -> None:
    # braess-paper link 0, uniform headway: n_c = 4/3, jam 4, v 30, d 4000.
    assert link_latency_s(4000.0, 0.5, 4 / 3, 4.0, 30.0, 1e6) == pytest.approx(4000 / 30)
    # n = 2: f = 40 * 2 / (8/3) = 30 veh/s; latency = 4000 * 2 / 30 = 266.67 s.
    assert link_latency_s(4000.0, 2.0, 4 / 3, 4.0, 30.0, 1e6) == pytest.approx(800 / 3)
    assert link_latency_s(4000.0, 2.0, 4 / 3, 4.0, 30.0, 200.0) == 200.0


# -------------------------------------------------- one step of the paper model, by hand


def test_paper_model_one_step_by_hand(braess_paper) -> None:
    """braess-paper, uniform 3 m headway: every link is in free flow and sends v n dt; at node V
    link 0's outflow splits by the current route shares (uniform at the start: half to link 2,
    half to link 4); demand is 0 at step 0."""
    p = make_params(braess_paper)
    s0 = initial_state(p, 1)
    s1, out = step(s0, np.full(5, 3.0), p)
    # Start of the step: n = N / d = 0.5, 0.25, 0.45, 0.3, 0.2 veh/m, all below n_c = lanes / 3,
    # so each link sends v n [veh/s].
    np.testing.assert_allclose(out.cell_outflow_vps[0], [15.0, 7.5, 13.5, 9.0, 6.0], rtol=1e-13)
    link_veh = link_vehicles(s1, p)[0].sum(axis=0)
    # Link 0 sends 7.5 to link 2 and 7.5 to link 4; link 4 sends 6 and link 1 sends 7.5 to
    # link 3; links 2 and 3 exit 13.5 + 9.
    np.testing.assert_allclose(link_veh, [1985.0, 992.5, 1794.0, 1204.5, 201.5], rtol=1e-13)
    # Densities are reported at the end of the step (the states TTT sums).
    np.testing.assert_allclose(out.cell_density_vpm[0], link_veh / p.network.link_length_m,
                               rtol=1e-14)
    assert out.vehicles_exited[0] == pytest.approx(22.5, rel=1e-13)
    assert out.vehicles_entered[0] == 0.0
    assert out.ttt_veh_s[0] == pytest.approx(6177.5, rel=1e-13)
    assert out.density_sum_vpm[0] == pytest.approx(
        1985 / 4000 + 992.5 / 4000 + 1794 / 4000 + 1204.5 / 4000 + 201.5 / 1000, rel=1e-13
    )
    # Class split: 80 % of every flow is AV.
    av_veh = link_vehicles(s1, p)[0, 0]
    np.testing.assert_allclose(av_veh, 0.8 * link_veh, rtol=1e-13)
    # Latency: free-flow times; paths 0-2, 1-3, 0-4-3.
    fft = np.array([4000, 4000, 4000, 4000, 1000]) / 30.0
    np.testing.assert_allclose(out.cell_latency_s[0], fft, rtol=1e-14)
    np.testing.assert_allclose(out.path_latency_s[0], [fft[0] + fft[2], fft[1] + fft[3],
                                                       fft[0] + fft[4] + fft[3]], rtol=1e-14)
    # The next step's demand: 250 veh/s * 1/50 at t = 1 s, split by the updated shares.
    s2, out2 = step(s1, np.full(5, 3.0), p)
    assert out2.vehicles_entered[0] == pytest.approx(5.0, rel=1e-13)
    # The paper model's first links have room for all of it: the origin queue empties.
    np.testing.assert_allclose(s2.queue, 0.0, atol=1e-12)
    assert s2.total_vehicles()[0] == pytest.approx(6177.5 + 5.0 - out2.vehicles_exited[0])


def test_paper_model_congested_link_sends_eq3_and_respects_storage() -> None:
    """A congested link sends f(n) dt of eq. 3 (less than capacity); a nearly full downstream link
    accepts only its storage left, (jam - n) d."""
    data = _line_scenario(
        "paper", dt=1.0,
        links=[
            dict(length_m=1000.0, lanes=2, jam_density_vpm=0.4, human_headway_m=10.0,
                 initial_human=300.0),                      # n = 0.3 > n_c = 0.2
            dict(length_m=500.0, lanes=2, jam_density_vpm=0.4, human_headway_m=10.0,
                 initial_human=195.0),                      # room 5 veh
        ],
        rate=0.0,
    )
    sc = parse_scenario(data, "<congested>")
    p = make_params(sc)
    s1, out = step(initial_state(p, 1), np.full(2, 10.0), p)
    v, nc, jam = 20.0, 0.2, 0.4
    f_up = v * nc * (jam - 0.3) / (jam - nc)  # 2 veh/s
    f_down = v * nc * (jam - 0.39) / (jam - nc)  # 0.2 veh/s
    # The downstream link has room 5 >= 2: all of link 0's 2 veh enter; it sends f(0.39).
    np.testing.assert_allclose(out.cell_outflow_vps[0], [f_up, f_down], rtol=1e-12)
    # End-of-step densities: (300 - 2) / 1000 and (195 + 2 - 0.2) / 500.
    np.testing.assert_allclose(out.cell_density_vpm[0], [0.298, 0.3936], rtol=1e-12)
    # Now fill the downstream link so that it has room for 1 vehicle only.
    data["links"][1]["initial_human"] = 199.0
    p = make_params(parse_scenario(data, "<congested>"))
    s1, out = step(initial_state(p, 1), np.full(2, 10.0), p)
    room = (jam - 199.0 / 500.0) * 500.0  # 1 veh
    np.testing.assert_allclose(out.cell_outflow_vps[0, 0], room, rtol=1e-9)
    link_veh = link_vehicles(s1, p)[0].sum(axis=0)
    assert link_veh[1] <= jam * 500.0 * (1 + 1e-12)


@pytest.mark.parametrize("model", ["paper", "ctm"])
def test_capacity_reached_at_critical_density(model) -> None:
    """A link at exactly the critical density with free space downstream discharges at the
    capacity C = v n_c = v b / beta^h (human-only)."""
    lanes, h, v, length = 2.0, 25.0, 25.0, 2500.0
    nc = lanes / h  # 0.08 veh/m
    data = _line_scenario(
        model, dt=1.0,
        links=[dict(length_m=length, lanes=lanes, jam_density_vpm=0.3, human_headway_m=h,
                    initial_human=nc * length, cells=1 if model == "paper" else 2,
                    free_flow_speed_mps=v)],
        rate=0.0,
    )
    p = make_params(parse_scenario(data, "<capacity>"))
    _, out = step(initial_state(p, 1), np.full(1, h), p)
    np.testing.assert_allclose(out.cell_critical_density_vpm[0], nc, rtol=1e-14)
    np.testing.assert_allclose(out.cell_outflow_vps[0], v * nc, rtol=1e-12)  # 2 veh/s


def test_route_choice_eqs_6_7(braess_paper) -> None:
    """x_p(t+1) = x_p(t) exp(-mu l_p) / sum_p' x_p'(t) exp(-mu l_p'), per class with its mu."""
    sc = braess_paper.with_changes(
        route_choice=type(braess_paper.route_choice)(mu_human=0.02, mu_av=0.3)
    )
    p = make_params(sc)
    state = initial_state(p, 1)
    for _ in range(3):
        x = np.exp(state.log_share[0])
        new, out = step(state, np.full(5, 2.0), p)
        lat = out.path_latency_s[0]
        for c, mu in ((0, 0.3), (1, 0.02)):
            w = x[c] * np.exp(-mu * lat)
            np.testing.assert_allclose(np.exp(new.log_share[0, c]), w / w.sum(), rtol=1e-12)
        state = new
    # mu = 0: shares never move.
    p0 = make_params(braess_paper.with_mu(0.0))
    r = rollout(p0, np.full(5, 3.0))
    np.testing.assert_allclose(r.path_share[:, 0], 1.0 / 3.0, rtol=1e-13)


# ------------------------------------------------------------- CTM bottleneck vs LWR theory


def _line_scenario(model: str, dt: float, links: list[dict], rate: float,
                   horizon: int = 10) -> dict:
    """Links in series n0 -> n1 -> ... with one OD from n0 to the last node, human-only."""
    base = dict(free_flow_speed_mps=20.0, av_headway_min_m=10.0, av_headway_max_m=60.0)
    lks = [
        {"id": f"l{i}", "from": f"n{i}", "to": f"n{i + 1}", **base, **lk}
        for i, lk in enumerate(links)
    ]
    return {
        "name": "line",
        "simulation": {"dt_s": dt, "horizon_steps": horizon, "link_model": model},
        "route_choice": {"mu_human": 0.1, "mu_av": 0.1},
        "nodes": [{"id": f"n{i}"} for i in range(len(links) + 1)],
        "links": lks,
        "demand": [{"origin": "n0", "destination": f"n{len(links)}", "av_share": 0.0,
                    "times_s": [0.0], "rates_vps": [rate]}],
    }


# Upstream link U: 2 lanes, 3000 m in 60 cells of 50 m; downstream D: 1 lane, 500 m in 10 cells.
# v = 25 m/s everywhere, dt = 2 s (Courant number 1), human headway 50 m, jam 0.15 veh/m/lane.
V, DT, H = 25.0, 2.0, 50.0
LEN_U, CELLS_U, LANES_U, JAM_U = 3000.0, 60, 2.0, 0.30
LEN_D, CELLS_D, LANES_D, JAM_D = 500.0, 10, 1.0, 0.15
Q_IN = 0.8  # veh/s: above C_d = 0.5, below C_u = 1.0
NC_U, NC_D = LANES_U / H, LANES_D / H
C_U, C_D = V * NC_U, V * NC_D
W_U = C_U / (JAM_U - NC_U)  # backward wave speed of U [m/s]
RHO_UP = Q_IN / V  # free-flow density of the arriving flow
RHO_CONG = JAM_U - C_D / W_U  # congested branch of U's diagram where flow = C_d
SHOCK = (Q_IN - C_D) / (RHO_UP - RHO_CONG)  # [m/s], negative: moves upstream
HORIZON = 600  # 1200 s; the shock would reach U's upstream end after ~1380 s


@pytest.fixture(scope="module")
def bottleneck():
    data = _line_scenario(
        "ctm", DT,
        links=[
            dict(length_m=LEN_U, lanes=LANES_U, jam_density_vpm=JAM_U, human_headway_m=H,
                 cells=CELLS_U, free_flow_speed_mps=V, initial_human=RHO_UP * LEN_U),
            dict(length_m=LEN_D, lanes=LANES_D, jam_density_vpm=JAM_D, human_headway_m=H,
                 cells=CELLS_D, free_flow_speed_mps=V),
        ],
        rate=Q_IN, horizon=HORIZON,
    )
    sc = parse_scenario(data, "<bottleneck>")
    p = make_params(sc)
    # The AV headway is irrelevant (no AVs); give it a value outside the bounds anyway.
    return p, rollout(p, np.full(2, 1000.0))


def test_bottleneck_setup_matches_theory(bottleneck) -> None:
    p, r = bottleneck
    assert RHO_CONG == pytest.approx(0.17)
    assert SHOCK == pytest.approx(-0.3 / 0.138)
    np.testing.assert_allclose(r.cell_critical_density_vpm[:, 0, :CELLS_U], NC_U, rtol=1e-14)
    np.testing.assert_allclose(r.cell_critical_density_vpm[:, 0, CELLS_U:], NC_D, rtol=1e-14)
    # The origin queue stays empty: all the demand enters U.
    np.testing.assert_allclose(r.vehicles_queued[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(r.vehicles_entered[:, 0], Q_IN * DT, rtol=1e-12)


def test_bottleneck_queue_growth_rate(bottleneck) -> None:
    """LWR: the vehicles stored on U grow at q_in - C_d; U discharges at C_d; D stays in free
    flow at its critical density and passes C_d to the sink."""
    p, r = bottleneck
    cell_veh = r.cell_av_veh[:, 0] + r.cell_human_veh[:, 0]  # (T, K), start of each step
    n_u = cell_veh[:, :CELLS_U].sum(axis=1)
    t = np.arange(HORIZON) * DT
    window = (t >= 100.0) & (t <= 1100.0)
    slope = np.polyfit(t[window], n_u[window], 1)[0]
    # Exact in the CTM once the bottleneck is active: inflow q_in, outflow C_d.
    assert slope == pytest.approx(Q_IN - C_D, rel=1e-6)
    np.testing.assert_allclose(np.diff(n_u[window]), (Q_IN - C_D) * DT, rtol=1e-6)
    # U's last cell discharges at the bottleneck capacity.
    np.testing.assert_allclose(r.cell_outflow_vps[window, 0, CELLS_U - 1], C_D, rtol=1e-9)
    # D in free flow: density at most n_c,d everywhere, every step; it discharges C_d.
    rho_d = r.cell_density_vpm[:, 0, CELLS_U:]
    assert np.all(rho_d <= NC_D * (1 + 1e-9))
    np.testing.assert_allclose(rho_d[window], NC_D, rtol=1e-9)
    np.testing.assert_allclose(r.vehicles_exited[window, 0], C_D * DT, rtol=1e-9)
    np.testing.assert_allclose(r.cell_latency_s[:, 0, CELLS_U:], LEN_D / CELLS_D / V, rtol=1e-12)


def _shock_position(rho_u_cells: np.ndarray) -> float:
    """Where the density crosses the midpoint between the two LWR states, upstream-most
    crossing, by linear interpolation between cell centres [m from U's start]."""
    mid = 0.5 * (RHO_UP + RHO_CONG)
    dx = LEN_U / CELLS_U
    idx = np.nonzero(rho_u_cells > mid)[0]
    i = int(idx[0])
    assert i > 0, "the queue reached the upstream end"
    a, b = rho_u_cells[i - 1], rho_u_cells[i]
    return (i - 1 + 0.5 + (mid - a) / (b - a)) * dx


def test_bottleneck_shock_speed_and_states(bottleneck) -> None:
    """LWR: behind the bottleneck the upstream link holds the congested state rho_c =
    jam - C_d / w, ahead of it the arriving state q_in / v; the back of the queue moves upstream
    at s = (q_in - C_d) / (rho_u - rho_c). Tolerances: the CTM smears the shock over a few cells
    (first-order numerical diffusion) into a profile of fixed shape that travels with it, so its
    position stays within 2 cells of theory and its speed, fitted over 1000 s (~43 cells), within
    1 %."""
    p, r = bottleneck
    rho = r.cell_density_vpm[:, 0, :CELLS_U]
    t = np.arange(HORIZON) * DT
    window = np.nonzero((t >= 100.0) & (t <= 1100.0))[0]
    xs = np.array([_shock_position(rho[k]) for k in window])
    speed, x0 = np.polyfit(t[window], xs, 1)
    assert speed == pytest.approx(SHOCK, rel=0.01)
    # The shock starts at the bottleneck (U was filled with the arriving state at t = 0).
    assert x0 == pytest.approx(LEN_U, abs=3 * LEN_U / CELLS_U)
    # Position against theory at every step of the window: within 2 cells.
    np.testing.assert_allclose(xs, LEN_U + SHOCK * t[window], atol=2 * LEN_U / CELLS_U)
    dx = LEN_U / CELLS_U
    centres = (np.arange(CELLS_U) + 0.5) * dx
    for k, xk in zip(window[::25], xs[::25], strict=True):
        ahead = centres < xk - 3 * dx
        behind = centres > xk + 3 * dx
        # Arriving free-flow state: exact (Courant 1 carries it without diffusion).
        np.testing.assert_allclose(rho[k, ahead], RHO_UP, rtol=1e-9)
        # Congested state behind the shock: within 1 %.
        np.testing.assert_allclose(rho[k, behind], RHO_CONG, rtol=0.01)
        # A sharp front: at most 6 cells strictly between the two states.
        between = (rho[k] > RHO_UP * 1.05) & (rho[k] < RHO_CONG * 0.95)
        assert between.sum() <= 6
        # Congested cells carry the bottleneck flow C_d (receiving w (jam - rho) = C_d).
        np.testing.assert_allclose(r.cell_outflow_vps[k, 0, :CELLS_U][behind], C_D, rtol=0.02)


def test_bottleneck_with_fast_backward_wave() -> None:
    """The same LWR checks when the backward wave is faster than free flow (n_c > jam / 2):
    U has 2 lanes, jam 0.3 veh/m and n_c = 2 / 8 m = 0.25 veh/m, so w = 125 m/s; dt = 0.4 s makes
    w dt = 50 m = the cell length. (With dt = 2 s, where only v dt = 50 m satisfies CFL, the CTM
    gives a congested density 0.2375 instead of 0.2875 and a shock at -25 m/s instead of -19.1:
    see test_scenario.py::test_cfl_includes_backward_wave_speed.)"""
    v, dt, lanes_u, jam_u, h_u = 25.0, 0.4, 2.0, 0.3, 8.0
    lanes_d, jam_d, h_d = 1.0, 0.15, 16.0
    nc_u, c_d = lanes_u / h_u, v * lanes_d / h_d
    w = v * nc_u / (jam_u - nc_u)
    q_in = 4.0
    rho_up, rho_cong = q_in / v, jam_u - c_d / w
    shock = (q_in - c_d) / (rho_up - rho_cong)
    assert (w, rho_cong) == (pytest.approx(125.0), pytest.approx(0.2875))
    data = _line_scenario(
        "ctm", dt,
        links=[
            dict(length_m=3000.0, lanes=lanes_u, jam_density_vpm=jam_u, human_headway_m=h_u,
                 cells=60, free_flow_speed_mps=v, initial_human=rho_up * 3000.0,
                 av_headway_min_m=8.0),
            dict(length_m=500.0, lanes=lanes_d, jam_density_vpm=jam_d, human_headway_m=h_d,
                 cells=10, free_flow_speed_mps=v, av_headway_min_m=8.0),
        ],
        rate=q_in, horizon=250,
    )
    p = make_params(parse_scenario(data, "<fast wave>"))
    r = rollout(p, np.full(2, 8.0))
    rho = r.cell_density_vpm[:, 0, :60]
    mid = 0.5 * (rho_up + rho_cong)
    t = np.arange(250) * dt
    window = np.nonzero((t >= 10.0) & (t <= 90.0))[0]
    xs = []
    for k in window:
        i = int(np.nonzero(rho[k] > mid)[0][0])
        a, b = rho[k, i - 1], rho[k, i]
        xs.append((i - 0.5 + (mid - a) / (b - a)) * 50.0)
    assert np.polyfit(t[window], xs, 1)[0] == pytest.approx(shock, rel=0.01)
    k = int(window[-1])
    np.testing.assert_allclose(rho[k, -10:], rho_cong, rtol=0.01)
    np.testing.assert_allclose(rho[k, :10], rho_up, rtol=1e-9)
    assert np.all(r.cell_density_vpm[:, 0, 60:] <= lanes_d / h_d * (1 + 1e-9))


def test_ctm_free_flow_platoon_moves_one_cell_per_step() -> None:
    """Free flow at Courant number 1: a platoon below critical density moves exactly one cell
    per step (v dt = cell length), undistorted, and its latency is the free-flow time."""
    data = _line_scenario(
        "ctm", 2.0,
        links=[dict(length_m=1000.0, lanes=2.0, jam_density_vpm=0.3, human_headway_m=50.0,
                    cells=20, free_flow_speed_mps=25.0, initial_human=10.0)],
        rate=0.0, horizon=25,
    )
    sc = parse_scenario(data, "<platoon>")
    p = make_params(sc)
    r = rollout(p, np.full(1, 50.0))
    veh = r.cell_av_veh[:, 0] + r.cell_human_veh[:, 0]
    # 10 veh spread over 20 cells: 0.5 veh each; at the end of step k (k + 1 steps) the first
    # k + 1 cells are empty.
    for k in range(20):
        expect = np.where(np.arange(20) >= k + 1, 0.5, 0.0)
        np.testing.assert_allclose(veh[k], expect, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r.vehicles_exited[:20, 0], 0.5, rtol=1e-12)
    assert r.summary().vehicles_exited == pytest.approx(10.0, rel=1e-12)
    assert math.isclose(r.cell_latency_s[0, 0, 0], 50.0 / 25.0)
