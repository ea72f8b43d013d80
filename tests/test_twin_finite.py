"""The twin's derivatives stay finite where the forward value does not need a quotient: an empty
cell (flow 0, so eq. 4's N / f sits on the 1e-300 floor) and a turn whose sending flow is tiny
(R / S with S far below a vehicle). Before these guards, Anaheim's gradient at the minimum
headway had 36,899 NaN entries (docs/model.md, "Kinks"). Evaluated eagerly (no jit), where
XLA cannot reorder the arithmetic that hides the 0/0."""

from __future__ import annotations

import numpy as np
import pytest

jax = pytest.importorskip("jax")

import jax.numpy as jnp  # noqa: E402

from headway.core.arrays.params import make_params  # noqa: E402
from headway.core.scenarios.parse import load_scenario  # noqa: E402
from headway.twin import make_twin  # noqa: E402
from headway.twin import step as st  # noqa: E402


def _twin() -> tuple[object, object, object]:
    tw = make_twin(make_params(load_scenario("braess-paradox")))
    return tw, tw._ns(tw._arrays), tw._ops  # type: ignore[attr-defined]


def test_empty_cells_have_finite_derivatives() -> None:
    tw, t, o = _twin()
    K = t.cell_length_m.shape[0]
    agg = np.zeros((1, 2, K))
    agg[0, :, 0] = [3.0, 4.0]  # one occupied cell, the others empty
    hw = jnp.asarray(t.link_headway_min_m)[None]

    def cells(a: object) -> tuple[object, ...]:
        return st.cells(o, t, a, hw, t.dt_s, t.is_ctm)

    out, vjp = jax.vjp(cells, jnp.asarray(agg))
    assert all(np.isfinite(np.asarray(x)).all() for x in out)
    for i in range(len(out)):
        cot = [jnp.zeros_like(x) for x in out]
        cot[i] = jnp.ones_like(out[i])
        (g,) = vjp(tuple(cot))
        assert np.isfinite(np.asarray(g)).all(), i


@pytest.mark.parametrize("flow", [1e-200, 5e-324, 0.5])
def test_the_acceptance_of_a_tiny_flow_has_a_finite_derivative(flow: float) -> None:
    tw, t, o = _twin()
    n_turns = t.turn_leg.shape[0]
    turn_flow = np.full((1, n_turns), 2.0)
    turn_flow[0, 0] = flow
    receive = jnp.zeros((1, t.cell_length_m.shape[0]))  # every next cell full: R = 0

    def acc(f: object) -> object:
        return st.fifo_diverge(o, t, f, receive, t.num_legs)

    value, vjp = jax.vjp(acc, jnp.asarray(turn_flow))
    (g,) = vjp(jnp.ones_like(value))
    assert np.isfinite(np.asarray(g)).all()
    if flow >= 1e-300:  # (a subnormal S may be flushed to 0 by the CPU, and then S = R)
        # The value is min(1, R / S) = 0 on every leg with a turn (R = 0).
        legs = np.unique(np.asarray(t.turn_leg)[~np.asarray(t.turn_is_merge)])
        assert np.all(np.asarray(value)[0, legs] == 0.0)


def test_merge_nodes_with_a_tiny_sending_flow_have_finite_derivatives() -> None:
    tw = make_twin(make_params(load_scenario("siouxfalls")))
    t, o = tw._ns(tw._arrays), tw._ops  # type: ignore[attr-defined]
    assert t.num_merge_nodes > 0
    n_legs, n_turns = t.num_legs, t.turn_leg.shape[0]
    send = np.full((1, n_legs), 3.0)
    send[0, np.asarray(t.merge_leg)[::2]] = 1e-200  # every other merge leg nearly idle
    prio = jnp.full((1, n_legs), 0.5)
    turn = jnp.asarray(np.full((1, n_turns), 1.0) * send[:, np.asarray(t.turn_leg)])
    receive = jnp.full((1, t.cell_length_m.shape[0]), 0.5)  # scarce: every merge is short

    def acc(s: object, tf: object) -> object:
        return st.merge_nodes(o, t, s, prio, tf, receive, t.max_legs_per_node)

    value, vjp = jax.vjp(acc, jnp.asarray(send), turn)
    assert np.isfinite(np.asarray(value)).all()
    for g in vjp(jnp.ones_like(value)):
        assert np.isfinite(np.asarray(g)).all()
