"""Property tests of the destination-based core over random networks, scenarios and headways:
invariants after every step, determinism and batch independence (bit for bit), the
route-choice interval, the skipped absent class, and agreement with the path-slot core where
every link carries one path.

Invariants checked after every step (relative tolerance 1e-9 where round-off enters):
vehicles conserved in total and per destination (initial + entered == exited + in network +
queued), nothing negative, no cell above jam density, route shares summing to 1 per OD and
class, everything finite, flows within capacity, latencies between the free-flow time and the
cap, applied headways within bounds, the step's outputs consistent with its states.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest
from conftest import (
    PROPERTY_SETTINGS,
    REL,
    Case,
    assert_state_equal,
    copy_state,
    headway_schedule_from_seed,
    random_scenario,
    scenario_cases,
    scenario_dicts,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import headway.core.simulation.dynamics as dyn
from headway.core.arrays.params import Params, demand_table_vps, make_params
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import CRITICAL_DENSITY_MARGIN
from headway.core.simulation.dynamics import advance, initial_state, rollout, step
from headway.core.simulation.series import link_vehicles
from headway.core.simulation.state import STATE_FIELDS, State, StepOutput


def _every(sc: Scenario, k: int) -> Scenario:
    """``sc`` with the route shares updated every ``k`` steps."""
    return sc.with_changes(route_choice=replace(sc.route_choice, update_interval_steps=k))



def _assert_outputs_equal(a: StepOutput, b: StepOutput) -> None:
    for f in StepOutput.__dataclass_fields__:
        x, y = np.ascontiguousarray(getattr(a, f)), np.ascontiguousarray(getattr(b, f))
        assert x.shape == y.shape, f
        assert x.tobytes() == y.tobytes(), f"StepOutput.{f} differs"


def _cell_totals(p: Params, vehicles: np.ndarray) -> np.ndarray:
    """(B, 2, K) vehicles per cell and class from (B, 2, M) slots (independent of the kernel)."""
    out = np.zeros(vehicles.shape[:2] + (p.network.num_cells,))
    np.add.at(out, (slice(None), slice(None), p.network.slot_cell), vehicles)
    return out


def _per_destination(p: Params, state: State) -> np.ndarray:
    """(B, R) vehicles bound for each destination: on slots plus queued."""
    net = p.network
    out = np.zeros((state.batch_size, net.num_destinations))
    np.add.at(out, (slice(None), net.ld_dest[net.slot_ld]), state.vehicles.sum(axis=1))
    np.add.at(out, (slice(None), net.od_dest[net.entry_od]), state.queue.sum(axis=1))
    return out


def _od_share_sums(p: Params, log_share: np.ndarray) -> np.ndarray:
    net = p.network
    out = np.zeros(log_share.shape[:2] + (net.num_ods,))
    np.add.at(out, (slice(None), slice(None), net.path_od), np.exp(log_share))
    return out


def check_step_invariants(p: Params, before: State, sched: np.ndarray, after: State,
                          out: StepOutput) -> None:
    """Every invariant that a single step must keep (see the module docstring)."""
    net = p.network
    B = before.batch_size
    L = net.num_links
    assert after.vehicles.shape == (B, 2, net.num_slots)
    assert after.queue.shape == (B, 2, net.num_entries)
    assert after.log_share.shape == (B, 2, net.num_paths)
    assert after.stuck_s.shape == (B, L)
    np.testing.assert_array_equal(after.step, before.step + 1)
    for name in STATE_FIELDS:
        assert np.all(np.isfinite(getattr(after, name))), f"State.{name} not finite"
    for name in StepOutput.__dataclass_fields__:
        assert np.all(np.isfinite(getattr(out, name))), f"StepOutput.{name} not finite"
    assert np.all(after.vehicles >= 0.0), after.vehicles.min()
    assert np.all(after.queue >= 0.0), after.queue.min()
    for name in ("cell_av_veh", "cell_human_veh", "cell_density_vpm", "cell_outflow_vps",
                 "vehicles_entered", "vehicles_exited", "vehicles_in_network",
                 "vehicles_queued", "ttt_veh_s", "density_sum_vpm", "link_vehicles",
                 "link_stuck_s", "vehicles_entered_per_destination",
                 "vehicles_exited_per_destination"):
        assert np.all(getattr(out, name) >= 0.0), name
    # No density above jam.
    jam = p.cell_jam_density_vpm
    cells_after = _cell_totals(p, after.vehicles)
    rho_after = cells_after.sum(axis=1) / p.cell_length_m
    assert np.all(rho_after <= jam * (1 + REL)), (rho_after / jam).max()
    # Route shares: a distribution over each OD's paths, per class, kept in log space and as
    # shares (0 below e^-300) for the classes the scenario has. (The log shares carry an
    # absolute round-off of about 1e-16 times the size of mu x latency, hence REL.)
    np.testing.assert_allclose(_od_share_sums(p, after.log_share), 1.0, rtol=REL, atol=0)
    for c in np.flatnonzero(p.has_class):
        ls = after.log_share[:, c]
        np.testing.assert_allclose(after.share[:, c], np.where(ls > -300, np.exp(ls), 0.0),
                                   rtol=REL, atol=1e-300)
    # Conservation over the step, in total and per destination.
    total_before = before.total_vehicles()
    scale = np.maximum(total_before + out.vehicles_entered, 1.0)
    np.testing.assert_allclose(
        (total_before + out.vehicles_entered - out.vehicles_exited - after.total_vehicles())
        / scale, 0.0, atol=REL)
    dest_gap = (_per_destination(p, before) + out.vehicles_entered_per_destination
                - out.vehicles_exited_per_destination - _per_destination(p, after))
    np.testing.assert_allclose(dest_gap / scale[:, None], 0.0, atol=REL)
    np.testing.assert_allclose(out.vehicles_entered_per_destination.sum(axis=1),
                               out.vehicles_entered, rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.vehicles_exited_per_destination.sum(axis=1),
                               out.vehicles_exited, rtol=REL, atol=1e-12)
    # Outputs at the end of the step agree with the new state.
    np.testing.assert_allclose(out.vehicles_in_network, after.vehicles.sum(axis=(1, 2)),
                               rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.vehicles_queued, after.queue.sum(axis=(1, 2)),
                               rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.ttt_veh_s, (out.vehicles_in_network + out.vehicles_queued)
                               * p.dt_s, rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.cell_av_veh, cells_after[:, 0], rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.cell_human_veh, cells_after[:, 1], rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.cell_density_vpm, rho_after, rtol=REL, atol=1e-15)
    link_veh = link_vehicles(after, p)
    np.testing.assert_allclose(out.link_vehicles, link_veh, rtol=REL, atol=1e-12)
    np.testing.assert_allclose(out.density_sum_vpm,
                               (link_veh.sum(axis=1) / net.link_length_m).sum(axis=1),
                               rtol=REL, atol=1e-12)
    np.testing.assert_array_equal(out.link_stuck_s, after.stuck_s)
    stuck_grew = np.isclose(after.stuck_s, before.stuck_s + p.dt_s, rtol=1e-12)
    assert np.all(stuck_grew | (after.stuck_s == 0.0))
    # The demand of the step enters, all of it, at the step's rate.
    t = np.minimum(before.step, p.horizon_steps)
    demand = p.demand_vps[t].sum(axis=1) * before.demand_scale * p.dt_s
    np.testing.assert_allclose(out.vehicles_entered, demand, rtol=REL, atol=1e-12)
    # Headways: controllable links clipped to their bounds, the others at the human headway.
    lo, hi = net.link_av_headway_min_m, net.link_av_headway_max_m
    expect = np.where(net.link_controllable, np.clip(sched, lo, hi), net.link_human_headway_m)
    np.testing.assert_array_equal(out.headway_applied_m, expect)
    # Critical density: eq. 1 at the AV share of the start state, clamped below jam.
    cells_before = _cell_totals(p, before.vehicles)
    n = cells_before.sum(axis=1)
    nc = out.cell_critical_density_vpm
    alpha = np.where(n > 1e-12, cells_before[:, 0] / np.where(n > 1e-12, n, 1.0),
                     net.cell_default_av_share)
    human_h = net.link_human_headway_m[net.cell_link]
    beta = alpha * out.headway_applied_m[:, net.cell_link] + (1 - alpha) * human_h
    cap = jam * (1 - CRITICAL_DENSITY_MARGIN)
    np.testing.assert_allclose(nc, np.minimum(net.link_lanes[net.cell_link] / beta, cap),
                               rtol=1e-9)
    assert np.all(nc < jam)
    # Flows within capacity v n_c and within what the cell held.
    v = p.cell_free_flow_speed_mps
    assert np.all(out.cell_outflow_vps <= v * nc * (1 + REL))
    assert np.all(out.cell_outflow_vps * p.dt_s <= n * (1 + REL) + 1e-12)
    # Latency between the free-flow time and the cap; path latency = sum over its links' cells.
    fft = p.cell_free_flow_time_s
    assert np.all(out.cell_latency_s >= fft * (1 - REL))
    assert np.all(out.cell_latency_s <= np.maximum(p.cell_max_latency_s, fft) * (1 + REL))
    link_lat = np.zeros((B, L))
    np.add.at(link_lat, (slice(None), net.cell_link), out.cell_latency_s)
    inc_path = np.repeat(np.arange(net.num_paths), np.diff(net.path_link_start))
    path_sum = np.zeros_like(out.path_latency_s)
    np.add.at(path_sum, (slice(None), inc_path), link_lat[:, net.path_links])
    np.testing.assert_allclose(out.path_latency_s, path_sum, rtol=1e-12)


def _run_case(case: Case, update_interval_steps: int = 1) -> None:
    p = make_params(_every(case.scenario, update_interval_steps))
    sched = case.schedule
    state = initial_state(p, sched.shape[1], demand_scale=case.demand_scale,
                          vehicles_scale=case.vehicles_scale)
    initial = state.total_vehicles()
    np.testing.assert_allclose(
        initial, case.vehicles_scale * sum(lk.initial_av + lk.initial_human
                                           for lk in case.scenario.links), rtol=1e-12,
        atol=1e-300)
    entered = np.zeros_like(initial)
    exited = np.zeros_like(initial)
    for k in range(p.horizon_steps):
        before = copy_state(state)
        h = np.array(sched[k], copy=True)
        new, out = step(state, h, p)
        assert_state_equal(state, before)  # step never mutates its inputs
        np.testing.assert_array_equal(h, sched[k])
        check_step_invariants(p, state, sched[k], new, out)
        entered += out.vehicles_entered
        exited += out.vehicles_exited
        lhs = initial + entered
        rhs = exited + out.vehicles_in_network + out.vehicles_queued
        np.testing.assert_allclose((lhs - rhs) / np.maximum(lhs, 1.0), 0.0, atol=REL)
        state = new


@PROPERTY_SETTINGS
@given(case=scenario_cases(link_models=("paper",)))
def test_invariants_random_paper_scenarios(case: Case) -> None:
    _run_case(case)


@PROPERTY_SETTINGS
@given(case=scenario_cases(link_models=("ctm",)))
def test_invariants_random_ctm_scenarios(case: Case) -> None:
    _run_case(case)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=scenario_cases(), k=st.integers(2, 5))
def test_invariants_with_a_route_choice_interval(case: Case, k: int) -> None:
    _run_case(case, update_interval_steps=k)


# ------------------------------------------------------------------- determinism, batching


def _rollout_bits(p: Params, sched: np.ndarray, state: State | None = None) -> list[bytes]:
    r = rollout(p, sched, state=state)
    fields = [f.name for f in dataclasses.fields(r) if f.name not in ("params", "initial_state", "final_state")]
    out = [np.ascontiguousarray(getattr(r, f)).tobytes() for f in fields]
    return out + [np.ascontiguousarray(getattr(r.final_state, f)).tobytes()
                  for f in STATE_FIELDS]


def _member(r: dyn.Rollout, b: int) -> list[bytes]:
    out = []
    for f in dataclasses.fields(r):
        if f.name in ("params", "initial_state", "final_state"):
            continue
        a = getattr(r, f.name)
        out.append(np.ascontiguousarray(a[b] if f.name == "vehicles_initial" else a[:, b])
                   .tobytes())
    return out + [np.ascontiguousarray(getattr(r.final_state, f)[b]).tobytes()
                  for f in STATE_FIELDS]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=random_scenario(), seed=st.integers(0, 2**32 - 1), k=st.integers(1, 3))
def test_members_are_bit_identical_alone_or_batched(sc, seed, k) -> None:
    """A batch member's whole rollout is the same, bit for bit, alone (B = 1) or at any
    position of a batch, whatever the lane-block width."""
    p = make_params(_every(sc, k))
    B = 5
    sched = headway_schedule_from_seed(sc, B, seed)
    rng = np.random.default_rng(seed)
    state = initial_state(p, B, demand_scale=rng.uniform(0, 2, B),
                          vehicles_scale=rng.uniform(0, 1, B))
    batched = {lanes: rollout(p, sched, state=state, lanes_per_block=lanes)
               for lanes in (None, 2, 3)}
    for b in range(B):
        alone = rollout(p, sched[:, b:b + 1], state=state.take(slice(b, b + 1)))
        ref = _member(alone, 0)
        for r in batched.values():
            assert _member(r, b) == ref


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=random_scenario(), seed=st.integers(0, 2**32 - 1), k=st.integers(1, 4),
       n=st.integers(1, 7))
def test_advance_equals_repeated_steps(sc, seed, k, n) -> None:
    """advance(n) is n calls of step, bit for bit (state and last output), for any route-choice
    interval and starting step."""
    p = make_params(_every(sc, k))
    B = 3
    h = headway_schedule_from_seed(sc, B, seed)[0]
    s0 = initial_state(p, B)
    s0, _ = step(s0, h, p)  # start off step 0
    adv, totals, last = advance(s0, h, p, n)
    s = s0
    ttt = np.zeros(B)
    exits_d = np.zeros((B, p.network.num_destinations))
    for _ in range(n):
        s, out = step(s, h, p)
        ttt += out.ttt_veh_s
        exits_d += out.vehicles_exited_per_destination
    assert_state_equal(adv, s)
    _assert_outputs_equal(last, out)
    np.testing.assert_allclose(totals.ttt_veh_s, ttt, rtol=1e-13)
    np.testing.assert_allclose(totals.vehicles_exited_per_destination, exits_d, rtol=1e-13,
                               atol=1e-300)


def test_advance_over_several_lane_blocks_equals_member_steps(braess_paper) -> None:
    p = make_params(braess_paper)
    B = 37
    rng = np.random.default_rng(3)
    h = rng.uniform(1.0, 10.0, size=(B, 5))
    s0 = initial_state(p, B, demand_scale=rng.uniform(0.5, 1.5, B))
    adv, _, _ = advance(s0, h, p, 30, lanes_per_block=16)
    for b in (0, 15, 16, 36):
        s = s0.take(slice(b, b + 1))
        for _ in range(30):
            s, _ = step(s, h[b:b + 1], p)
        assert_state_equal(adv.take(slice(b, b + 1)), s)


def test_rollout_of_a_schedule_equals_the_feedback_path(braess_paper) -> None:
    p = make_params(braess_paper)
    sched = headway_schedule_from_seed(braess_paper, 3, 7)
    a = _rollout_bits(p, sched)
    b = _rollout_bits(p, lambda state, k: sched[k], state=initial_state(p, 3))
    assert a == b


def test_step_does_not_mutate_or_alias_inputs(braess_paper) -> None:
    p = make_params(braess_paper)
    s0 = initial_state(p, 2)
    keep = copy_state(s0)
    h = np.full((2, 5), 3.0)
    s1, _ = step(s0, h, p)
    assert_state_equal(s0, keep)
    for f in ("vehicles", "queue", "log_share", "share", "stuck_s"):
        assert not np.shares_memory(getattr(s0, f), getattr(s1, f)), f


@pytest.mark.parametrize("duplicate", [copy.deepcopy, lambda s: pickle.loads(pickle.dumps(s))])
@pytest.mark.parametrize("B", [1, 3])
def test_a_copied_returned_state_steps_from_its_own_values(braess_paper, duplicate, B) -> None:
    """A returned state keeps its kernel-layout arrays beside its views (dynamics._KernelState);
    a copy of it, changed, must step from the changed values, like a plain State."""
    p = make_params(braess_paper)
    h = np.full((B, 5), 3.0)
    s1, _ = step(initial_state(p, B), h, p)
    changed = duplicate(s1)
    changed.vehicles[:] = 0.5
    changed.share[:, 1] = changed.share[:, 0]
    got, _ = step(changed, h, p)
    want, _ = step(copy_state(changed), h, p)
    assert_state_equal(got, want)
    s1.stuck_s.fill(7.0)  # in place on the returned state itself: the same memory
    got, _ = step(s1, h, p)
    want, _ = step(copy_state(s1), h, p)
    assert_state_equal(got, want)


def test_one_state_results_do_not_depend_on_the_reused_workspace(braess_paper) -> None:
    """At B = 1 the kernel cuts its work arrays from a workspace kept per Params and thread, not cleared
    between calls (its ``zero`` blocks included): every block must be written before it is
    read. With the workspace poisoned (NaN, then huge numbers) before each call, a step chain
    and a rollout with per-cell series give the same numbers bit for bit."""
    p = make_params(braess_paper)
    rng = np.random.default_rng(1)
    net = p.network
    hs = rng.uniform(net.link_av_headway_min_m, net.link_av_headway_max_m, (12, 5))

    def run(poison: float | None) -> list[np.ndarray]:
        got: list[np.ndarray] = []
        s = initial_state(p, 1)
        for h in hs:
            if poison is not None:
                dyn._kernel_constants(p).workspace().fill(poison)
            s, out = step(s, h[None], p)
            got += [np.array(out.ttt_veh_s), np.array(out.cell_outflow_vps), np.array(s.share)]
        if poison is not None:
            dyn._kernel_constants(p).workspace().fill(poison)
        r = rollout(p, hs[0], record_cells=True)
        return got + [np.array(r.ttt_veh_s), np.array(r.path_share), np.array(r.cell_latency_s)]

    clean = run(None)
    for poison in (np.nan, 1e300):
        for a, b in zip(clean, run(poison), strict=True):
            np.testing.assert_array_equal(a, b)


def test_calls_from_several_threads_give_the_results_of_one(braess_paper) -> None:
    """Each thread has its own one-state workspace (the kernel overwrites it): step chains
    run at once from four threads on the same Params give each thread's own numbers, bit for
    bit the same as the chain run alone."""
    p = make_params(braess_paper)
    net = p.network
    rng = np.random.default_rng(5)
    chains = [rng.uniform(net.link_av_headway_min_m, net.link_av_headway_max_m, (40, 5))
              for _ in range(4)]

    def run(hs: np.ndarray) -> list[bytes]:
        s = initial_state(p, 1)
        got = []
        for h in hs:
            s, out = step(s, h[None], p)
            got += [s.vehicles.tobytes(), out.cell_latency_s.tobytes()]
        return got

    alone = [run(hs) for hs in chains]
    with ThreadPoolExecutor(max_workers=4) as pool:
        together = list(pool.map(run, chains))
    assert together == alone
    workspaces = set()
    with ThreadPoolExecutor(max_workers=2) as pool:
        workspaces |= set(pool.map(lambda _: dyn._kernel_constants(p).workspace().ctypes.data,
                                   range(2)))
    assert dyn._kernel_constants(p).workspace().ctypes.data not in workspaces


def test_params_copy_and_pickle_after_a_call_without_the_workspace(braess_paper) -> None:
    """The per-thread workspace kept on a Params does not travel with its copies: a pickled or
    deep-copied Params makes its own and gives the same numbers."""
    p = make_params(braess_paper)
    h = p.network.link_human_headway_m
    want, _ = step(initial_state(p, 1), h, p)
    for q in (pickle.loads(pickle.dumps(p)), copy.deepcopy(p)):
        got, _ = step(initial_state(q, 1), h, q)
        assert_state_equal(got, want)
        assert (dyn._kernel_constants(q).workspace().ctypes.data
                != dyn._kernel_constants(p).workspace().ctypes.data)


def test_lanes_per_block_must_be_a_positive_integer(braess_paper) -> None:
    p = make_params(braess_paper)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="lanes_per_block must be a positive integer"):
            rollout(p, p.network.link_human_headway_m, lanes_per_block=bad)


# ------------------------------------------------------------------------------ semantics


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=random_scenario(), seed=st.integers(0, 2**32 - 1), k=st.integers(1, 4))
def test_route_shares_follow_eqs_6_7_every_k_steps(sc, seed, k) -> None:
    """With update interval k, the log shares change only at the end of steps t with
    (t + 1) % k == 0, to log(x exp(-k mu l) / sum) per OD and class (eqs. 6-7) with the
    path latencies l of that step."""
    p = make_params(_every(sc, k))
    net = p.network
    h = headway_schedule_from_seed(sc, 2, seed)
    s = initial_state(p, 2)
    for t in range(p.horizon_steps):
        new, out = step(s, h[t], p)
        if (t + 1) % k:
            np.testing.assert_array_equal(new.log_share, s.log_share)
        else:
            for c in range(2):
                x = s.log_share[:, c] - k * p.mu_per_class[c] * out.path_latency_s
                expect = np.empty_like(x)
                for w in range(net.num_ods):
                    a, b = net.od_path_start[w], net.od_path_start[w + 1]
                    m = x[:, a:b].max(axis=1, keepdims=True)
                    expect[:, a:b] = x[:, a:b] - m - np.log(
                        np.exp(x[:, a:b] - m).sum(axis=1, keepdims=True))
                if p.has_class[c]:
                    # Log shares are differences of exponents as large as mu times a capped
                    # latency (e.g. 5/s x 3,270 s): round-off scales with their magnitude.
                    scale = max(1.0, float(np.abs(x).max()))
                    np.testing.assert_allclose(new.log_share[:, c], expect, rtol=1e-12,
                                               atol=1e-12 * scale)
        s = new


def test_an_absent_class_is_skipped_without_changing_results() -> None:
    """An all-human scenario gives the same bits with the AV class skipped or simulated
    (except the skipped class's own route shares, which are not updated: they route no one)."""
    sc = load_scenario("braess-paper").with_av_share(0.0)
    p = make_params(sc)
    assert list(p.has_class) == [False, True]
    both = dataclasses.replace(p, has_class=np.array([True, True]))
    sched = headway_schedule_from_seed(sc, 2, 1)
    a, b = rollout(p, sched), rollout(both, sched)
    for f in dataclasses.fields(a):
        if f.name in ("params", "initial_state", "final_state"):
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "path_share":
            x, y = x[:, :, 1], y[:, :, 1]
        assert np.ascontiguousarray(x).tobytes() == np.ascontiguousarray(y).tobytes(), f.name
    b_state = b.final_state
    b_state.log_share[:, 0] = a.final_state.log_share[:, 0]
    b_state.share[:, 0] = a.final_state.share[:, 0]
    assert_state_equal(a.final_state, b_state)


def test_initial_vehicles_split_by_static_path_weights() -> None:
    """A link shared by two ODs with different destinations holds their initial vehicles in
    proportion to each OD's class demand over its number of paths."""
    doc = {
        "name": "shared", "simulation": {"dt_s": 1.0, "horizon_steps": 10},
        "route_choice": {"mu_human": 0.0, "mu_av": 0.0},
        "defaults": {"free_flow_speed_mps": 10.0, "human_headway_m": 5.0,
                     "av_headway_min_m": 5.0, "av_headway_max_m": 5.0,
                     "jam_density_vpm_per_lane": 0.25, "length_m": 1000.0, "lanes": 1},
        "nodes": [{"id": n} for n in "ABCD"],
        "links": [{"id": "ab", "from": "A", "to": "B", "initial_av": 30.0,
                   "initial_human": 60.0},
                  {"id": "bc", "from": "B", "to": "C"}, {"id": "bd", "from": "B", "to": "D"},
                  {"id": "bd2", "from": "B", "to": "D", "length_m": 1200.0}],
        "demand": [
            {"origin": "A", "destination": "C", "av_share": 0.5, "times_s": [0.0],
             "rates_vps": [1.0]},
            {"origin": "A", "destination": "D", "av_share": 0.25, "times_s": [0.0],
             "rates_vps": [3.0]},
        ],
    }
    p = make_params(parse_scenario(doc))
    net = p.network
    ab = net.link_slot_start[0]
    assert net.link_slot_start[1] - ab == 2  # destinations C and D
    # Class demand over the horizon: AV 5 / 7.5, human 5 / 22.5 veh; D has two paths.
    w_av = np.array([5.0, 2 * (7.5 / 2)])  # both D paths use ab: 2 x (7.5 / 2)
    w_hu = np.array([5.0, 22.5])
    np.testing.assert_allclose(p.initial_vehicles[0, ab:ab + 2], 30.0 * w_av / w_av.sum(),
                               rtol=1e-9)
    np.testing.assert_allclose(p.initial_vehicles[1, ab:ab + 2], 60.0 * w_hu / w_hu.sum(),
                               rtol=1e-9)


@settings(max_examples=100, deadline=None)
@given(doc=scenario_dicts())
def test_demand_table_is_rate_vps(doc) -> None:
    """The vectorised demand table is DemandSpec.rate_vps at every step start, bit for bit."""
    sc = parse_scenario(doc)
    times = np.arange(sc.simulation.horizon_steps + 1) * sc.simulation.dt_s
    times = np.concatenate([times, [t for d in sc.demand for t in d.times_s]])
    table = demand_table_vps(sc, np.sort(times))
    for w, d in enumerate(sc.demand):
        expect = [d.rate_vps(float(t)) for t in np.sort(times)]
        assert table[:, w].tolist() == expect


# -------------------------------------------------------- agreement with the path-slot core


#: TTT [veh·h] of two-route under the path-slot core this one replaced (commit 0e19399, the
#: same schedules): on two-route every link carries one path, so the destination-based state is
#: the path-slot state and both node models reduce to min(1, R / S) per origin.
PATH_SLOT_TTT_VEH_H = {"uniform": 3.5094537620671953, "minimum": 2.226164391046934,
                       "10": 4.109021246350291}


@pytest.mark.parametrize("headway", ["uniform", "minimum", "10"])
def test_one_path_per_link_matches_the_path_slot_core(two_route, headway) -> None:
    """Where every link carries one path, the destination-based core gives the path-slot
    core's TTT to round-off (the node model computes (R / C) C / S instead of R / S)."""
    L = len(two_route.links)
    sched = {
        "uniform": np.array([lk.human_headway_m for lk in two_route.links]),
        "minimum": np.array([lk.av_headway_min_m for lk in two_route.links]),
        "10": np.full(L, 10.0),
    }[headway]
    a = rollout(make_params(two_route), sched)
    assert a.summary().ttt_veh_h == pytest.approx(PATH_SLOT_TTT_VEH_H[headway], rel=1e-9)


def test_rollout_takes_one_number_for_every_link_and_step(braess_paper) -> None:
    """A scalar schedule is that headway on every link at every step; Summary.as_dict gives
    every total as a float."""
    p = make_params(braess_paper)
    one = rollout(p, 3.0, record_cells=False)
    per_link = rollout(p, np.full(p.network.num_links, 3.0), record_cells=False)
    assert np.array_equal(one.ttt_veh_s, per_link.ttt_veh_s)
    totals = one.summary().as_dict()
    assert list(totals) == ["ttt_veh_h", "density_sum", "vehicles_initial", "vehicles_entered",
                            "vehicles_exited", "vehicles_in_network", "vehicles_queued"]
    assert all(isinstance(v, float) for v in totals.values())


def test_a_schedule_constant_in_time_equals_the_same_headways_per_step(braess_paper) -> None:
    """A (L,) schedule is held by the kernel for every step; the same headways written out
    as a (T, L) array, taken step by step, give the same rollout bit for bit, also where they
    are clipped to the link bounds, alone (B = 1, the one-lane kernel) and batched."""
    p = make_params(braess_paper)
    h = np.linspace(0.5, 40.0, p.network.num_links)  # below, inside and above the bounds
    per_step = np.tile(h, (p.horizon_steps, 1))
    assert _rollout_bits(p, h) == _rollout_bits(p, per_step)
    batch = np.repeat(per_step[:, None, :], 3, axis=1)
    assert _rollout_bits(p, h, state=initial_state(p, 3)) == _rollout_bits(p, batch)


def test_the_kernel_gets_a_read_only_headway_whatever_the_callers_array(braess_paper) -> None:
    """Headways from a writable array, a read-only one and a held (broadcast) schedule reach
    the kernel with one type: numba compiles a variant per argument type, a minute each on a
    cold cache. The caller's array stays writable."""
    from headway.core.engine import kernel

    p = make_params(braess_paper)
    L = p.network.num_links
    writable = np.full((3, L), 10.0)
    frozen = np.full((3, L), 10.0)
    frozen.flags.writeable = False
    s = initial_state(p, 3)
    step(s, writable, p)
    advance(s, frozen, p, 2)
    rollout(p, np.full((p.horizon_steps, L), 10.0), state=s, record_cells=False)
    rollout(p, 10.0, state=s, record_cells=False)
    assert writable.flags.writeable
    seen = {str(sig[7]) for sig in kernel.simulate_kernel.signatures}
    assert seen == {"readonly array(float64, 3d, C)"}


def test_a_changed_inlined_module_drops_the_kernels_cached_code(tmp_path, monkeypatch) -> None:
    """numba keys the kernel's cache on core/engine/kernel.py alone; kernel_cache deletes the cached
    machine code when a module the kernel inlines changed, and only then."""
    from headway.core.engine import kernel_cache

    cached = [tmp_path / "kernel.simulate_kernel-73.py311.nbi",
              tmp_path / "kernel.simulate_kernel-73.py311.1.nbc"]
    other = tmp_path / "kernel.node_model-259.py311.nbi"
    for path in (*cached, other):
        path.write_bytes(b"machine code")
    assert kernel_cache.drop_stale_kernel_cache(tmp_path) == 2  # no stamp yet: stale
    assert not any(p.exists() for p in cached) and other.exists()
    for path in cached:
        path.write_bytes(b"machine code")
    assert kernel_cache.drop_stale_kernel_cache(tmp_path) == 0  # the same sources: kept
    assert all(p.exists() for p in cached)
    monkeypatch.setattr(kernel_cache, "_sources_digest", lambda: "an edited ops.py")
    assert kernel_cache.drop_stale_kernel_cache(tmp_path) == 2
    assert not any(p.exists() for p in cached)


def test_kernel_is_cached_reads_the_cache_folder(tmp_path, braess_paper) -> None:
    from headway.core.engine import kernel_cache

    p = make_params(braess_paper)
    step(initial_state(p, 1), p.network.link_human_headway_m[None], p)  # compiled or loaded
    assert not kernel_cache.kernel_is_cached(tmp_path)
    (tmp_path / "kernel.simulate_kernel-77.py311.nbi").write_bytes(b"index only")
    assert not kernel_cache.kernel_is_cached(tmp_path)
    (tmp_path / "kernel.simulate_kernel-77.py311.1.nbc").write_bytes(b"machine code")
    assert kernel_cache.kernel_is_cached(tmp_path)
    assert kernel_cache.kernel_is_cached()  # the kernel's own folder, after the call above


@pytest.mark.parametrize("batch", [1, 3])
def test_the_path_series_are_recorded_apart_from_the_cell_series(braess_paper, batch) -> None:
    """``record_paths`` keeps or drops the per-path series alone: every other series is the
    same bit for bit, and the path series recorded without the cell ones are those recorded
    with them (the step-by-step path of a feedback callable included)."""
    p = make_params(braess_paper)
    rng = np.random.default_rng(7)
    sched = rng.uniform(2.0, 30.0, (p.horizon_steps, batch, p.network.num_links))
    state = initial_state(p, batch)
    full = rollout(p, sched, state=state)
    no_paths = rollout(p, sched, state=state, record_paths=False)
    only_paths = rollout(p, sched, state=state, record_cells=False, record_paths=True)
    T, P = p.horizon_steps, p.network.num_paths
    assert full.path_share.shape == (T, batch, 2, P)
    assert no_paths.path_share.shape == (T, batch, 2, 0)
    assert no_paths.path_latency_s.shape == (T, batch, 0)
    for f in ("cell_density_vpm", "link_vehicles", "link_stuck_s", "ttt_veh_s", "headway_m"):
        assert np.array_equal(getattr(full, f), getattr(no_paths, f)), f
    assert only_paths.cell_density_vpm.shape == (T, batch, 0)
    assert np.array_equal(only_paths.path_share, full.path_share)
    assert np.array_equal(only_paths.path_latency_s, full.path_latency_s)
    by_step = rollout(p, lambda s, k: sched[k], state=state, record_paths=False)
    assert np.array_equal(by_step.cell_density_vpm, full.cell_density_vpm)
    assert by_step.path_share.shape == (T, batch, 2, 0)


@pytest.mark.parametrize("batch", [1, 3])
def test_step_outputs_made_when_read_are_the_rollouts_rows(braess_paper, batch) -> None:
    """``step`` and ``advance`` return outputs whose fields are made when first read
    (state.deferred): read after later calls, in any order, each is the rollout's row of its
    step bit for bit, and the interval totals are the rollout's sums. Such an output reads,
    assigns, replaces, copies and pickles like the plain dataclass."""
    p = make_params(braess_paper)
    rng = np.random.default_rng(3)
    n = 6
    sched = rng.uniform(2.0, 30.0, (n, batch, p.network.num_links))
    s = initial_state(p, batch)
    outs = []
    for h in sched:
        s, out = step(s, h, p)
        outs.append(out)
    _, totals, last = advance(initial_state(p, batch), sched[0], p, n)
    r = rollout(p, np.concatenate([sched, np.repeat(sched[-1:], p.horizon_steps - n, 0)]),
                state=initial_state(p, batch))
    held = rollout(p, np.repeat(sched[:1], p.horizon_steps, 0), state=initial_state(p, batch))
    names = list(StepOutput.__dataclass_fields__)
    for k in rng.permutation(n):
        for f in rng.permutation(names):
            want = getattr(r, "headway_m" if f == "headway_applied_m" else f)[k]
            assert np.array_equal(getattr(outs[k], f), want), (k, f)
    for f in names:
        want = getattr(held, "headway_m" if f == "headway_applied_m" else f)[n - 1]
        assert np.array_equal(getattr(last, f), want), f
    for f in ("ttt_veh_s", "density_sum_vpm", "vehicles_entered", "vehicles_exited"):
        np.testing.assert_allclose(getattr(totals, f), getattr(held, f)[:n].sum(axis=0),
                                   rtol=1e-13, err_msg=f)
    out = outs[0]
    assert isinstance(out, StepOutput) and repr(out).startswith("StepOutput(ttt_veh_s=")
    assert out.cell_density_vpm is out.cell_density_vpm
    mine = np.full(batch, 5.0)
    out.ttt_veh_s = mine
    assert out.ttt_veh_s is mine
    other = dataclasses.replace(out, vehicles_queued=mine)
    assert other.vehicles_queued is mine and other.ttt_veh_s is mine
    for duplicate in (copy.copy, copy.deepcopy, lambda o: pickle.loads(pickle.dumps(o))):
        twin = duplicate(out)
        assert type(twin) is StepOutput
        for f in names:
            assert np.array_equal(getattr(twin, f), getattr(out, f)), f
