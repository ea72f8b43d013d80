"""The JAX twin's reductions by gathers (``headway.twin.jax_twin._JaxOps``): the same values
and derivatives as the scatters they replace, on segments of every size, empty ones included."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from headway.twin.jax_twin import _JaxOps

N = 12
# position 0 empty, 1 one entry, 2 three, 3 twenty (wider than the unrolled buckets), ...
SIZES = [0, 1, 3, 20, 2, 0, 5, 8, 9, 1, 16, 4]


def _ids(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ids = np.repeat(np.arange(N), SIZES)
    return ids[rng.permutation(ids.shape[0])]


def _values(m: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((3, 2, m))


def test_segment_sum_min_max_match_numpy() -> None:
    ops, ids = _JaxOps(), _ids()
    v = _values(ids.shape[0])
    want = np.zeros((3, 2, N))
    np.add.at(want, (slice(None), slice(None), ids), v)
    np.testing.assert_allclose(np.asarray(ops.seg_sum(v, ids, N)), want, rtol=1e-13, atol=1e-13)
    lo = np.full((3, 2, N), np.inf)
    hi = np.full((3, 2, N), -np.inf)
    for i, j in enumerate(ids):
        lo[..., j] = np.minimum(lo[..., j], v[..., i])
        hi[..., j] = np.maximum(hi[..., j], v[..., i])
    np.testing.assert_array_equal(np.asarray(ops.seg_min(v, ids, N)), lo)
    np.testing.assert_array_equal(np.asarray(ops.seg_max(v, ids, N)), hi)


def test_take_add_at_set_at_match_numpy() -> None:
    ops, ids = _JaxOps(), _ids()
    a = _values(N)
    np.testing.assert_array_equal(np.asarray(ops.take(a, ids)), a[..., ids])
    v = _values(ids.shape[0], seed=2)
    want = a.copy()
    np.add.at(want, (slice(None), slice(None), ids), v)
    np.testing.assert_allclose(np.asarray(ops.add_at(a, ids, v)), want, rtol=1e-13, atol=1e-13)
    where = np.array([7, 2, 11, 0])
    vals = _values(4, seed=3)
    want = a.copy()
    want[..., where] = vals
    np.testing.assert_array_equal(np.asarray(ops.set_at(a, where, vals)), want)


def _vjp(f, x: np.ndarray, g: np.ndarray) -> np.ndarray:
    _, back = jax.vjp(f, jnp.asarray(x))
    return np.asarray(back(jnp.asarray(g))[0])


def test_derivatives_match_the_scatters() -> None:
    """Each custom derivative against JAX's own derivative of the scatter or gather."""
    ops, ids = _JaxOps(), _ids()
    m = ids.shape[0]
    v, gn, gm = _values(m), _values(N, seed=4), _values(m, seed=5)
    scatter_sum = lambda x: jnp.zeros((3, 2, N)).at[..., ids].add(x)  # noqa: E731
    np.testing.assert_allclose(_vjp(lambda x: ops.seg_sum(x, ids, N), v, gn),
                               _vjp(scatter_sum, v, gn), rtol=1e-13)
    a = _values(N, seed=6)
    np.testing.assert_allclose(_vjp(lambda x: ops.take(x, ids), a, gm),
                               _vjp(lambda x: x[..., ids], a, gm), rtol=1e-13, atol=1e-13)
    # distinct values: the segment minimum's derivative goes to its one minimal entry
    np.testing.assert_allclose(
        _vjp(lambda x: ops.seg_min(x, ids, N), v, gn),
        _vjp(lambda x: jnp.full((3, 2, N), jnp.inf).at[..., ids].min(x), v, gn), rtol=1e-13)
    where = np.array([7, 2, 11, 0])
    vals = _values(4, seed=3)
    np.testing.assert_allclose(_vjp(lambda x: ops.set_at(jnp.asarray(a), where, x), vals, gn),
                               _vjp(lambda x: jnp.asarray(a).at[..., where].set(x), vals, gn))


def test_a_tie_gives_the_derivative_to_the_first_entry() -> None:
    """As the kernel's sequential ``b if b < a else a``: among equal minima the first in index
    order carries the derivative, in the unrolled and in the wide buckets alike."""
    ops, ids = _JaxOps(), _ids()
    v = np.ones((1, 1, ids.shape[0]))
    g = np.ones((1, 1, N))
    d = _vjp(lambda x: ops.seg_min(x, ids, N), v, g)[0, 0]
    for j in range(N):
        members = np.flatnonzero(ids == j)
        if members.size:
            assert d[members[0]] == 1.0
            assert np.all(d[members[1:]] == 0.0)


def test_works_inside_jit_and_refuses_traced_indices() -> None:
    ops, ids = _JaxOps(), _ids()
    v = _values(ids.shape[0])
    f = jax.jit(lambda x: ops.seg_sum(x, ids, N))
    np.testing.assert_allclose(np.asarray(f(v)), np.asarray(ops.seg_sum(v, ids, N)), rtol=1e-14)
    with pytest.raises(TypeError, match="concrete"):
        jax.jit(lambda x, i: ops.seg_sum(x, i, N))(v, ids)
