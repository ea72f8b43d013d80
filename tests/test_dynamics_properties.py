"""Property tests of the batched dynamics over random networks, scenarios and headways, and its
determinism, batch independence and purity (docs/model.md).

Invariants checked after every step (relative tolerance 1e-9 where round-off enters):
vehicles conserved (initial + entered == exited + in network + queued, also per path and
class), nothing negative, no cell above jam density, route shares summing to 1 per OD and class,
everything finite, flows within capacity, latencies between free-flow time and the cap,
applied headways within bounds, the step's metrics consistent with its new state.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    Case,
    headway_schedule_from_seed,
    random_scenario,
    scenario_cases,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from headway.core.dynamics import initial_state, rollout, step
from headway.core.params import Params, make_params
from headway.core.state import State, StepOutput

REL = 1e-9
PROPERTY_SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def _copy_state(s: State) -> State:
    return State(*(np.array(getattr(s, f), copy=True) for f in
                   ("vehicles", "queue", "log_share", "step", "demand_scale")))


def _assert_state_equal(a: State, b: State) -> None:
    for f in ("vehicles", "queue", "log_share", "step", "demand_scale"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and x.dtype == y.dtype, f
        assert x.tobytes() == y.tobytes(), f"State.{f} differs"


def _assert_outputs_equal(a: StepOutput, b: StepOutput) -> None:
    for f in StepOutput.__dataclass_fields__:
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape, f
        assert x.tobytes() == y.tobytes(), f"StepOutput.{f} differs"


def _cell_totals(p: Params, vehicles: np.ndarray) -> np.ndarray:
    """(B, K) vehicles per cell from (B, 2, S) slot vehicles (independent of the kernel)."""
    net = p.network
    out = np.zeros((vehicles.shape[0], net.num_cells))
    np.add.at(out, (slice(None), net.slot_cell), vehicles.sum(axis=1))
    return out


def _od_share_sums(p: Params, log_share: np.ndarray) -> np.ndarray:
    """(B, 2, W) sum of route shares over each OD's paths."""
    net = p.network
    shares = np.exp(log_share)
    out = np.zeros(shares.shape[:2] + (net.num_ods,))
    np.add.at(out, (slice(None), slice(None), net.path_od), shares)
    return out


def _path_totals(p: Params, state: State) -> np.ndarray:
    """(B, 2, P) vehicles of each path and class: on its slots plus in its origin queue."""
    net = p.network
    out = state.queue.copy()
    np.add.at(out, (slice(None), slice(None), net.slot_path), state.vehicles)
    return out


def check_step_invariants(p: Params, before: State, sched: np.ndarray, after: State,
                          out: StepOutput) -> None:
    """Every invariant that a single step must keep (see the module docstring)."""
    net = p.network
    B = before.batch_size
    P, L = net.num_paths, net.num_links
    # Shapes.
    assert after.vehicles.shape == (B, 2, net.num_slots)
    assert after.queue.shape == after.log_share.shape == (B, 2, P)
    np.testing.assert_array_equal(after.step, before.step + 1)
    # Finite everywhere.
    for name in ("vehicles", "queue", "log_share"):
        assert np.all(np.isfinite(getattr(after, name))), f"State.{name} not finite"
    for name in StepOutput.__dataclass_fields__:
        assert np.all(np.isfinite(getattr(out, name))), f"StepOutput.{name} not finite"
    # Nothing negative (exactly: outflows are fractions <= 1 of what is there).
    assert np.all(after.vehicles >= 0.0), after.vehicles.min()
    assert np.all(after.queue >= 0.0), after.queue.min()
    for name in ("cell_av_veh", "cell_human_veh", "cell_density_vpm", "cell_outflow_vps",
                 "vehicles_entered", "vehicles_exited", "vehicles_in_network",
                 "vehicles_queued", "ttt_veh_s", "density_sum_vpm"):
        assert np.all(getattr(out, name) >= 0.0), name
    # No density above jam, in the new state and in the reported start-of-step densities.
    cell_len = p.cell_length_m
    jam = p.cell_jam_density_vpm
    rho_after = _cell_totals(p, after.vehicles) / cell_len
    assert np.all(rho_after <= jam * (1 + REL)), (rho_after / jam).max()
    assert np.all(out.cell_density_vpm <= jam * (1 + REL))
    # Route shares: a distribution over each OD's paths, per class.
    np.testing.assert_allclose(_od_share_sums(p, after.log_share), 1.0, rtol=REL, atol=0)
    assert np.all(after.log_share <= REL)
    # Conservation over the step: before + entered == after + exited.
    total_before = before.total_vehicles()
    total_after = after.total_vehicles()
    scale = np.maximum(total_before + out.vehicles_entered, 1.0)
    np.testing.assert_allclose(
        (total_before + out.vehicles_entered - out.vehicles_exited - total_after) / scale,
        0.0, atol=REL,
    )
    # Metrics agree with the new state.
    np.testing.assert_allclose(out.vehicles_in_network, after.vehicles.sum(axis=(1, 2)),
                               rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.vehicles_queued, after.queue.sum(axis=(1, 2)),
                               rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.ttt_veh_s, (out.vehicles_in_network + out.vehicles_queued)
                               * p.dt_s, rtol=REL, atol=1e-12)
    link_veh = np.zeros((B, L))
    np.add.at(link_veh, (slice(None), net.slot_link), after.vehicles.sum(axis=1))
    np.testing.assert_allclose(out.density_sum_vpm, (link_veh / net.link_length_m).sum(axis=1),
                               rtol=REL, atol=1e-12)
    # Start-of-step cell aggregates agree with the old state.
    cells_before = _cell_totals(p, before.vehicles)
    np.testing.assert_allclose(out.cell_av_veh + out.cell_human_veh, cells_before,
                               rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.cell_density_vpm, cells_before / cell_len, rtol=REL,
                               atol=1e-15)
    # The demand of the step enters, all of it (shares sum to 1), at the step's rate.
    t = np.minimum(before.step, p.horizon_steps)
    demand = p.demand_vps[t].sum(axis=1) * before.demand_scale * p.dt_s
    np.testing.assert_allclose(out.vehicles_entered, demand, rtol=REL, atol=1e-12)
    # Per path and class: vehicles keep their path and class; what leaves a path is an exit,
    # bounded by what sat on its last slot.
    share = np.exp(before.log_share)
    arrive = (p.demand_vps[t][:, net.path_od] * before.demand_scale[:, None] * p.dt_s)[
        :, None, :] * p.class_share_per_path[None] * share
    exited_pc = _path_totals(p, before) + arrive - _path_totals(p, after)
    tol = REL * np.maximum(_path_totals(p, before) + arrive, 1.0)
    assert np.all(exited_pc >= -tol), exited_pc.min()
    last = before.vehicles[:, :, net.path_last_slot]
    assert np.all(exited_pc <= last + tol)
    np.testing.assert_allclose(exited_pc.sum(axis=(1, 2)), out.vehicles_exited,
                               rtol=1e-8, atol=1e-9 * scale.max())
    # Headways: controllable links clipped to their bounds, the others at the human headway.
    lo, hi = net.link_av_headway_min_m, net.link_av_headway_max_m
    expect = np.where(net.link_controllable, np.clip(sched, lo, hi), net.link_human_headway_m)
    np.testing.assert_array_equal(out.headway_applied_m, expect)
    # Critical density: positive, at most the clamp below jam; eq. 1 at the cell's AV share.
    nc = out.cell_critical_density_vpm
    assert np.all(nc > 0.0)
    assert np.all(nc <= p.cell_critical_density_cap_vpm)
    assert np.all(nc < jam)
    n = out.cell_av_veh + out.cell_human_veh
    alpha = np.where(n > 1e-12, out.cell_av_veh / np.where(n > 1e-12, n, 1.0),
                     net.cell_default_av_share)
    beta = alpha * out.headway_applied_m[:, net.cell_link] + (1 - alpha) * p.cell_human_headway_m
    np.testing.assert_allclose(
        nc, np.minimum(p.cell_lanes / beta, p.cell_critical_density_cap_vpm), rtol=1e-9
    )
    # Flows within capacity v n_c and within what the cell holds.
    v = p.cell_free_flow_speed_mps
    assert np.all(out.cell_outflow_vps <= v * nc * (1 + REL))
    assert np.all(out.cell_outflow_vps * p.dt_s <= n * (1 + REL) + 1e-12)
    # Latency between the free-flow time and the cap; path latency = sum over its cells.
    fft = p.cell_free_flow_time_s
    assert np.all(out.cell_latency_s >= fft * (1 - REL))
    assert np.all(out.cell_latency_s <= np.maximum(p.cell_max_latency_s, fft) * (1 + REL))
    path_sum = np.zeros_like(out.path_latency_s)
    np.add.at(path_sum, (slice(None), net.slot_path), out.cell_latency_s[:, net.slot_cell])
    np.testing.assert_allclose(out.path_latency_s, path_sum, rtol=1e-12)


def _run_case(case: Case) -> None:
    p = make_params(case.scenario)
    sched = case.schedule
    state = initial_state(p, sched.shape[1], demand_scale=case.demand_scale,
                          vehicles_scale=case.vehicles_scale)
    initial = state.total_vehicles()
    entered = np.zeros_like(initial)
    exited = np.zeros_like(initial)
    np.testing.assert_allclose(_od_share_sums(p, state.log_share), 1.0, rtol=REL)
    for k in range(p.horizon_steps):
        before = _copy_state(state)
        h = np.array(sched[k], copy=True)
        new, out = step(state, h, p)
        # step never mutates its inputs.
        _assert_state_equal(state, before)
        np.testing.assert_array_equal(h, sched[k])
        check_step_invariants(p, state, sched[k], new, out)
        entered += out.vehicles_entered
        exited += out.vehicles_exited
        # Cumulative conservation: initial + entered == exited + in network + queued.
        lhs = initial + entered
        rhs = exited + out.vehicles_in_network + out.vehicles_queued
        np.testing.assert_allclose((lhs - rhs) / np.maximum(lhs, 1.0), 0.0, atol=REL)
        state = new


@PROPERTY_SETTINGS
@given(case=scenario_cases())
def test_invariants_random_scenarios(case: Case) -> None:
    _run_case(case)


@PROPERTY_SETTINGS
@given(case=scenario_cases(link_models=("ctm",), max_horizon=25))
def test_invariants_random_ctm_scenarios(case: Case) -> None:
    _run_case(case)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=random_scenario(), seed=st.integers(0, 2**32 - 1))
def test_rollout_matches_steps_and_is_consistent(sc, seed) -> None:
    """rollout's series are the step outputs; its shares are per-OD distributions; its summary
    totals are the sums of its series and conserve vehicles."""
    p = make_params(sc)
    sched = headway_schedule_from_seed(sc, 3, seed)
    r = rollout(p, sched)
    T, B = p.horizon_steps, 3
    assert r.ttt_veh_s.shape == (T, B)
    assert r.cell_density_vpm.shape == (T, B, p.network.num_cells)
    assert r.path_share.shape == (T, B, 2, p.network.num_paths)
    state = initial_state(p, B)
    for k in range(T):
        np.testing.assert_array_equal(r.path_share[k], np.exp(state.log_share))
        state, out = step(state, sched[k], p)
        for f in StepOutput.__dataclass_fields__:
            got = r.headway_m[k] if f == "headway_applied_m" else getattr(r, f)[k]
            assert got.tobytes() == getattr(out, f).tobytes(), f
    _assert_state_equal(r.final_state, state)
    net = p.network
    sums = np.zeros((T, B, 2, net.num_ods))
    np.add.at(sums, (slice(None), slice(None), slice(None), net.path_od), r.path_share)
    np.testing.assert_allclose(sums, 1.0, rtol=REL)
    for i in range(B):
        s = r.summary(i).as_dict()
        assert set(s) == {"ttt_veh_h", "density_sum", "vehicles_initial", "vehicles_entered",
                          "vehicles_exited", "vehicles_in_network", "vehicles_queued"}
        assert all(np.isfinite(v) for v in s.values())
        assert s["ttt_veh_h"] == pytest.approx(r.ttt_veh_s[:, i].sum() / 3600.0, rel=1e-12)
        assert s["density_sum"] == pytest.approx(r.density_sum_vpm[:, i].sum(), rel=1e-12)
        lhs = s["vehicles_initial"] + s["vehicles_entered"]
        rhs = s["vehicles_exited"] + s["vehicles_in_network"] + s["vehicles_queued"]
        assert lhs == pytest.approx(rhs, rel=REL, abs=1e-9)
    # Without cell recording the totals are the same.
    r2 = rollout(p, sched, record_cells=False)
    for i in range(B):
        assert r2.summary(i) == r.summary(i)


# ------------------------------------------------------------------ determinism and purity


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=scenario_cases(max_batch=3))
def test_determinism_bitwise(case: Case) -> None:
    """Same inputs, bitwise-identical outputs: twice the same rollout, and a fresh compile."""
    def run():
        p = make_params(case.scenario)
        s0 = initial_state(p, case.schedule.shape[1], demand_scale=case.demand_scale,
                           vehicles_scale=case.vehicles_scale)
        return rollout(p, case.schedule, state=s0)

    a, b = run(), run()
    for f in ("headway_m", "path_share", "vehicles_initial", *(
            f for f in StepOutput.__dataclass_fields__ if f != "headway_applied_m")):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    _assert_state_equal(a.final_state, b.final_state)


@pytest.mark.parametrize("name", ["braess-paper", "braess-highway", "two-route"])
def test_determinism_builtin(name: str) -> None:
    from headway.core.parse import load_scenario

    p = make_params(load_scenario(name))
    sched = np.linspace(p.network.link_av_headway_min_m, p.network.link_av_headway_max_m,
                        p.horizon_steps)
    a = rollout(p, sched, record_cells=False)
    b = rollout(p, sched, record_cells=False)
    assert a.ttt_veh_s.tobytes() == b.ttt_veh_s.tobytes()
    _assert_state_equal(a.final_state, b.final_state)


def _evolved_batch(p: Params, B: int, seed: int) -> tuple[State, np.ndarray]:
    """A batch of B different mid-episode states and a (B, L) headway for the next step."""
    rng = np.random.default_rng(seed)
    L = p.network.num_links
    lo, hi = p.network.link_av_headway_min_m, p.network.link_av_headway_max_m
    state = initial_state(p, B, demand_scale=rng.uniform(0.0, 2.0, B),
                          vehicles_scale=rng.uniform(0.0, 1.0, B))
    for _ in range(min(5, p.horizon_steps)):
        state, _ = step(state, rng.uniform(0.5 * lo, 1.5 * hi, (B, L)), p)
    return state, rng.uniform(0.5 * lo, 1.5 * hi, (B, L))


def _check_batch_independence(p: Params, state: State, h: np.ndarray, members) -> None:
    new, out = step(state, h, p)
    for i in members:
        sub = state.take(slice(i, i + 1))
        new_i, out_i = step(sub, h[i:i + 1], p)
        _assert_state_equal(new.take(slice(i, i + 1)), new_i)
        for f in StepOutput.__dataclass_fields__:
            assert getattr(out, f)[i:i + 1].tobytes() == getattr(out_i, f).tobytes(), (i, f)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=random_scenario(), seed=st.integers(0, 2**32 - 1))
def test_batch_independence_serial(sc, seed) -> None:
    """Member i of a batched step equals the single-state step with the same inputs."""
    p = make_params(sc)
    state, h = _evolved_batch(p, 5, seed)
    _check_batch_independence(p, state, h, range(5))


def test_batch_independence_large_batch() -> None:
    """In a large batch every member still equals its own single-state step, bitwise."""
    from headway.core.parse import load_scenario

    rng = np.random.default_rng(3)
    for name, B in (("braess-paper", 300), ("braess-highway", 256)):
        p = make_params(load_scenario(name))
        state, h = _evolved_batch(p, B, 7)
        members = sorted({0, B - 1, *rng.choice(B, 20, replace=False).tolist()})
        _check_batch_independence(p, state, h, members)


def test_advance_over_several_lane_blocks_equals_member_steps() -> None:
    """advance() over a batch of several lane blocks (and a partial one) equals, member by
    member and bit for bit, the single-state step loop: the SIMD lanes and the scalar tail,
    and the steps fused in one kernel call, compute the same numbers."""
    from headway.core.dynamics import advance
    from headway.core.kernel import LANES
    from headway.core.parse import load_scenario

    p = make_params(load_scenario("braess-highway"))
    B = 2 * LANES + 5
    state, h = _evolved_batch(p, B, 5)
    n = p.control_interval_steps
    new, totals, last = advance(state, h, p, n)
    for i in (0, 1, LANES - 1, LANES, 2 * LANES, B - 1):
        s_i = state.take(slice(i, i + 1))
        ttt = 0.0
        for _ in range(n):
            s_i, out_i = step(s_i, h[i:i + 1], p)
            ttt += out_i.ttt_veh_s[0]
        _assert_state_equal(new.take(slice(i, i + 1)), s_i)
        assert totals.ttt_veh_s[i] == ttt
        for f in StepOutput.__dataclass_fields__:
            assert getattr(last, f)[i:i + 1].tobytes() == getattr(out_i, f).tobytes(), (i, f)


def test_rollout_of_a_schedule_equals_the_feedback_path(braess_paper) -> None:
    """A headway schedule runs as one kernel call; the same schedule given as a callable runs
    step by step: both give the same series, bit for bit."""
    p = make_params(braess_paper)
    sched = headway_schedule_from_seed(braess_paper, 4, 9)
    a = rollout(p, sched)
    b = rollout(p, lambda _s, k: sched[k], state=initial_state(p, 4))
    for f in ("headway_m", "path_share", "vehicles_initial", *(
            f for f in StepOutput.__dataclass_fields__ if f != "headway_applied_m")):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    _assert_state_equal(a.final_state, b.final_state)


def test_step_does_not_mutate_or_alias_inputs(braess_paper) -> None:
    p = make_params(braess_paper)
    state, h = _evolved_batch(p, 4, 11)
    # Writeable copies, so that a mutation would not be stopped by a read-only flag.
    state = _copy_state(state)
    snapshot = _copy_state(state)
    h_copy = h.copy()
    params_before = {k: np.array(getattr(p, k), copy=True) for k in (
        "demand_vps", "cell_table", "link_table", "initial_vehicles", "class_share_per_path")}
    new, out = step(state, h, p)
    _assert_state_equal(state, snapshot)
    np.testing.assert_array_equal(h, h_copy)
    for k, v in params_before.items():
        np.testing.assert_array_equal(getattr(p, k), v)
    # The state that the step computes is in new arrays (demand_scale is carried over).
    for f in ("vehicles", "queue", "log_share", "step"):
        assert not np.shares_memory(getattr(new, f), getattr(state, f)), f
    assert not np.shares_memory(out.headway_applied_m, h)
    # A 1-D (L,) headway is broadcast to every member.
    new_b, _ = step(state, h[0], p)
    new_full, _ = step(state, np.repeat(h[:1], 4, axis=0), p)
    _assert_state_equal(new_b, new_full)


def test_initial_state_conserves_scenario_vehicles(braess_paper) -> None:
    """The initial state holds each link's initial AVs and humans, split over cells and paths."""
    p = make_params(braess_paper)
    s = initial_state(p, 3, vehicles_scale=np.array([1.0, 0.5, 0.0]))
    net = p.network
    per_link = np.zeros((3, 2, net.num_links))
    np.add.at(per_link, (slice(None), slice(None), net.slot_link), s.vehicles)
    expect = np.array([[lk.initial_av for lk in braess_paper.links],
                       [lk.initial_human for lk in braess_paper.links]])
    np.testing.assert_allclose(per_link[0], expect, rtol=1e-12)
    np.testing.assert_allclose(per_link[1], 0.5 * expect, rtol=1e-12)
    np.testing.assert_array_equal(per_link[2], 0.0)
    np.testing.assert_array_equal(s.queue, 0.0)
    np.testing.assert_allclose(_od_share_sums(p, s.log_share), 1.0, rtol=1e-12)
