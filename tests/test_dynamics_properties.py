"""Property tests of the batched dynamics over random networks, scenarios and headways, and its
determinism, batch independence and purity (docs/model.md).

The per-step invariants (conservation, non-negativity, jam density, finite values, share
sums) are checked in tests/test_core_dynamics.py; this file checks rollouts against steps,
determinism, batch independence and the initial state.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    REL,
    Case,
    assert_state_equal,
    headway_schedule_from_seed,
    random_scenario,
    scenario_cases,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from headway.core.arrays.params import Params, make_params
from headway.core.simulation.dynamics import initial_state, rollout, step
from headway.core.simulation.series import link_vehicles
from headway.core.simulation.state import State, StepOutput


def _assert_outputs_equal(a: StepOutput, b: StepOutput) -> None:
    for f in StepOutput.__dataclass_fields__:
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape, f
        assert x.tobytes() == y.tobytes(), f"StepOutput.{f} differs"


def _od_share_sums(p: Params, log_share: np.ndarray) -> np.ndarray:
    """(B, 2, W) sum of route shares over each OD's paths."""
    net = p.network
    shares = np.exp(log_share)
    out = np.zeros(shares.shape[:2] + (net.num_ods,))
    np.add.at(out, (slice(None), slice(None), net.path_od), shares)
    return out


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
    assert_state_equal(r.final_state, state)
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
    assert_state_equal(a.final_state, b.final_state)


@pytest.mark.parametrize("name", ["braess-paper", "braess-highway", "two-route"])
def test_determinism_builtin(name: str) -> None:
    from headway.core.scenarios.parse import load_scenario

    p = make_params(load_scenario(name))
    sched = np.linspace(p.network.link_av_headway_min_m, p.network.link_av_headway_max_m,
                        p.horizon_steps)
    a = rollout(p, sched, record_cells=False)
    b = rollout(p, sched, record_cells=False)
    assert a.ttt_veh_s.tobytes() == b.ttt_veh_s.tobytes()
    assert_state_equal(a.final_state, b.final_state)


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
        assert_state_equal(new.take(slice(i, i + 1)), new_i)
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
    from headway.core.scenarios.parse import load_scenario

    rng = np.random.default_rng(3)
    for name, B in (("braess-paper", 300), ("braess-highway", 256)):
        p = make_params(load_scenario(name))
        state, h = _evolved_batch(p, B, 7)
        members = sorted({0, B - 1, *rng.choice(B, 20, replace=False).tolist()})
        _check_batch_independence(p, state, h, members)


def test_initial_state_conserves_scenario_vehicles(braess_paper) -> None:
    """The initial state holds each link's initial AVs and humans, split over cells and
    destinations."""
    p = make_params(braess_paper)
    s = initial_state(p, 3, vehicles_scale=np.array([1.0, 0.5, 0.0]))
    per_link = link_vehicles(s, p)
    expect = np.array([[lk.initial_av for lk in braess_paper.links],
                       [lk.initial_human for lk in braess_paper.links]])
    np.testing.assert_allclose(per_link[0], expect, rtol=1e-12)
    np.testing.assert_allclose(per_link[1], 0.5 * expect, rtol=1e-12)
    np.testing.assert_array_equal(per_link[2], 0.0)
    np.testing.assert_array_equal(s.queue, 0.0)
    np.testing.assert_allclose(_od_share_sums(p, s.log_share), 1.0, rtol=1e-12)
