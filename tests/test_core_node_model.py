"""The general node model of the destination-based core (Tampère et al. 2011).

Checked against the paper's four-leg worked example, closed forms for a merge and a diverge,
and the model's requirements on random nodes: non-negative flows, conservation, supply and
demand constraints, FIFO per incoming leg, flow maximisation, the invariance principle.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from headway.core.engine.node_model import node_model

TOL = 1e-9


def test_tampere_2011_worked_example() -> None:
    """Tampère et al. (2011), the four-leg intersection: capacities and receiving flows
    1000, 2000, 1000, 2000 veh/h; legs 1 and 3 are unconstrained, leg 2 gets
    a = 0.68483412 and leg 4 a = 0.80568720."""
    cap = np.array([1000.0, 2000.0, 1000.0, 2000.0])
    turn = np.array([
        [0.0, 50.0, 150.0, 300.0],
        [100.0, 0.0, 300.0, 1600.0],
        [100.0, 100.0, 0.0, 600.0],
        [100.0, 800.0, 800.0, 0.0],
    ])
    a = node_model(turn.sum(axis=1), turn, cap.copy(), cap)
    np.testing.assert_allclose(a, [1.0, 0.68483412, 1.0, 0.80568720], atol=1e-6)
    # Link 3 is the binding outgoing link (its supply is used up); legs 2 and 4, which it
    # holds back, get flows in proportion to their capacities.
    q = a[:, None] * turn
    np.testing.assert_allclose(q.sum(axis=0)[2], 1000.0, rtol=1e-12)
    assert np.all(q.sum(axis=0) <= cap * (1 + 1e-12))
    np.testing.assert_allclose(q[1].sum() / cap[1], q[3].sum() / cap[3], rtol=1e-12)


def test_merge_shares_supply_in_proportion_to_capacity() -> None:
    """Two congested legs into one link of supply R: q_i = R C_i / (C_1 + C_2)."""
    cap = np.array([1.0, 3.0])
    send = np.array([5.0, 5.0])
    a = node_model(send, send[:, None].copy(), np.array([4.0]), cap)
    np.testing.assert_allclose(a * send, [1.0, 3.0], rtol=1e-14)


def test_merge_leaves_unused_priority_to_the_other_leg() -> None:
    """A leg that sends less than its priority share is served fully; the other leg gets
    the rest of the supply (flow maximisation)."""
    cap = np.array([1.0, 1.0])
    send = np.array([0.5, 10.0])
    a = node_model(send, send[:, None].copy(), np.array([4.0]), cap)
    np.testing.assert_allclose(a * send, [0.5, 3.5], rtol=1e-14)


def test_diverge_is_held_back_by_its_most_restrictive_exit() -> None:
    """One leg, two exits: a = min(1, R_j / S_ij) over its exits (FIFO); the sink part of
    its sending is held back too."""
    send = np.array([10.0])
    turn = np.array([[4.0, 5.0]])  # 1 veh to the sink
    a = node_model(send, turn, np.array([2.0, 100.0]), np.array([1.0]))
    np.testing.assert_allclose(a, [0.5], rtol=1e-15)
    a = node_model(send, turn, np.array([np.inf, 0.0]), np.array([1.0]))
    np.testing.assert_array_equal(a, [0.0])


def test_a_leg_to_the_sink_only_is_always_served() -> None:
    a = node_model(np.array([3.0, 2.0]), np.array([[0.0], [2.0]]), np.array([0.5]),
                   np.array([1.0, 1.0]))
    np.testing.assert_allclose(a, [1.0, 0.25], rtol=1e-15)


def test_tiny_sending_stays_finite() -> None:
    """Denormal sending flows (and zero turns beside them) give finite factors."""
    tiny = 5e-324
    a = node_model(np.array([tiny, 1.0]), np.array([[tiny, 0.0], [0.0, 0.5]]),
                   np.array([0.0, 0.25]), np.array([1.0, 1.0]))
    np.testing.assert_array_equal(a, [0.0, 0.5])


@st.composite
def random_nodes(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A node with 1-6 incoming legs and 1-5 outgoing links: sparse turn sending (zeros
    included), a part of some legs to the sink, receiving flows from 0 (blocked) to
    unlimited, priorities > 0."""
    n_in = draw(st.integers(1, 6))
    n_out = draw(st.integers(1, 5))
    flow = st.one_of(st.just(0.0), st.floats(0.0, 100.0), st.floats(0.0, 1e-3))
    turn = np.array([[draw(flow) for _ in range(n_out)] for _ in range(n_in)])
    sink = np.array([draw(st.one_of(st.just(0.0), st.floats(0.0, 50.0))) for _ in range(n_in)])
    receiving = np.array([draw(st.one_of(st.just(0.0), st.just(np.inf), st.floats(0.0, 200.0)))
                          for _ in range(n_out)])
    priority = np.array([draw(st.floats(0.01, 10.0)) for _ in range(n_in)])
    return turn.sum(axis=1) + sink, turn, receiving, priority


def _flows(send, turn, receiving, priority):
    a = node_model(send, turn, receiving, priority)
    return a, a[:, None] * turn


@settings(max_examples=400, deadline=None)
@given(node=random_nodes())
def test_node_model_requirements(node) -> None:
    """Tampère et al. (2011)'s requirements, on random nodes."""
    send, turn, receiving, priority = node
    a, q = _flows(send, turn, receiving, priority)
    # Acceptance factors in [0, 1]: non-negative flows, at most the demand (per turn, so the
    # leg's flow is at most its sending); one factor per leg (FIFO: every turn of a leg,
    # the sink included, is served in the same proportion; conservation: what a leg sends
    # is what its turns and sink receive).
    assert np.all(np.isfinite(a))
    assert np.all(a >= 0.0) and np.all(a <= 1.0)
    assert np.all(q >= 0.0) and np.all(q <= turn)
    # Supply constraints.
    inflow = q.sum(axis=0)
    assert np.all(inflow <= receiving * (1 + TOL) + 1e-12)
    # Flow maximisation: a leg is either fully served or it sends to an outgoing link whose
    # supply is used up.
    full = inflow >= receiving * (1 - TOL) - 1e-12
    for i in range(send.shape[0]):
        if send[i] > 0 and a[i] < 1 - TOL:
            assert np.any((turn[i] > 0) & full), (i, a, inflow, receiving)


@settings(max_examples=300, deadline=None)
@given(node=random_nodes(), factor=st.floats(1.0, 10.0))
def test_node_model_invariance_principle(node, factor) -> None:
    """A supply-constrained leg's flows do not change when its demand is raised, or lowered
    to just above its flow (Tampère et al. 2011, invariance principle): every flow stays the
    same. (Exactly at its flow the leg sits on the boundary between supply- and
    demand-constrained, where round-off decides.)"""
    send, turn, receiving, priority = node
    # Scaling a denormal turn flow underflows it to 0 (a different node): keep them out.
    sink = send - turn.sum(axis=1)
    turn = np.where(turn < 1e-200, 0.0, turn)
    send = turn.sum(axis=1) + sink
    a, q = _flows(send, turn, receiving, priority)
    constrained = (send > 0) & (a < 1 - 1e-6)
    if not constrained.any():
        return
    for scale in (factor, None):
        s2, t2 = send.copy(), turn.copy()
        for i in np.flatnonzero(constrained):
            k = scale if scale is not None else a[i] * (1 + 1e-3)  # None: near its flow
            s2[i] *= k
            t2[i] *= k
        _, q2 = _flows(s2, t2, receiving, priority)
        np.testing.assert_allclose(q2, q, rtol=1e-7, atol=1e-9 * max(1.0, q.max()))


@pytest.mark.parametrize("n_in", [1, 3, 6])
def test_node_model_is_independent_of_leg_order(n_in: int) -> None:
    """Permuting the legs permutes the acceptance factors (no leg order in the model)."""
    rng = np.random.default_rng(n_in)
    turn = rng.uniform(0, 10, size=(n_in, 3)) * (rng.uniform(size=(n_in, 3)) > 0.3)
    send = turn.sum(axis=1) + rng.uniform(0, 2, size=n_in)
    recv = rng.uniform(0, 15, size=3)
    prio = rng.uniform(0.5, 2, size=n_in)
    a = node_model(send, turn, recv, prio)
    perm = rng.permutation(n_in)
    b = node_model(send[perm], turn[perm].copy(), recv, prio[perm])
    np.testing.assert_allclose(b, a[perm], rtol=1e-12)
