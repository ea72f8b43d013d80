"""The kernel's lane operations (``headway.core.engine.ops``) against numpy references: scatter and
segment reductions exactly, the vectorisable exp and log to within 1 ulp of libm."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from headway.core.engine import ops


# The kernel inlines these functions and compiles them with fused multiply-adds; check that
# flavour as well as the plain one that a Python call gets.
@njit(fastmath={"contract"})
def _exp_fma(x, out, scratch, n):
    ops.exp_lanes(x, out, scratch, n)


@njit(fastmath={"contract"})
def _log_fma(x, out, scratch, n):
    ops.log_lanes(x, out, scratch, n)


def _ulps(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(got - ref) / np.spacing(np.abs(ref))


@pytest.mark.parametrize("exp_lanes", [ops.exp_lanes, _exp_fma], ids=["plain", "fma"])
def test_exp_lanes_within_one_ulp(exp_lanes) -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-708.0, 0.0, 20_000), rng.uniform(-1.0, 1.0, 5_000),
                        rng.uniform(0.0, 700.0, 5_000), [0.0, -0.5 * np.log(2.0), 1.0]])
    out, scratch = np.empty_like(x), np.empty_like(x)
    exp_lanes(x, out, scratch, x.size)
    assert _ulps(out, np.exp(x)).max() <= 1.0
    assert out[-3] == 1.0


def test_exp_lanes_far_below_range_returns_the_floor_not_garbage() -> None:
    x = np.array([-709.0, -1e4, -1e300])
    out = np.empty(3)
    ops.exp_lanes(x, out, np.empty(3), 3)
    np.testing.assert_allclose(out, np.exp(-708.0), rtol=1e-15)


def test_exp_lanes_only_touches_the_first_n() -> None:
    x = np.zeros(8)
    out = np.full(8, -1.0)
    ops.exp_lanes(x, out, np.empty(8), 5)
    np.testing.assert_array_equal(out, [1, 1, 1, 1, 1, -1, -1, -1])


@pytest.mark.parametrize("log_lanes", [ops.log_lanes, _log_fma], ids=["plain", "fma"])
def test_log_lanes_within_one_ulp(log_lanes) -> None:
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(1.0, 64.0, 20_000), np.exp(rng.uniform(-700, 700, 10_000)),
                        [1.0, 2.0, np.sqrt(2.0), np.nextafter(np.sqrt(2.0), 0), 1e-307]])
    out, scratch = np.empty_like(x), np.empty_like(x)
    log_lanes(x, out, scratch, x.size)
    ref = np.log(x)
    nonzero = ref != 0.0
    assert _ulps(out[nonzero], ref[nonzero]).max() <= 1.0
    assert out[x == 1.0][0] == 0.0


def test_segment_sums_lanes_at_an_offset_are_the_same_sums() -> None:
    rng = np.random.default_rng(3)
    src = rng.random((9, 6))
    starts = np.array([0, 2, 3, 7, 9])
    ref = np.empty((4, 6))
    ops.segment_sums_lanes(src, starts, ref, 6)
    dst = np.full((4, 20), -1.0)
    ops.segment_sums_lanes(src, starts, dst, 5, np.uint64(11))
    assert np.array_equal(dst[:, 11:16], ref[:, :5])  # the same additions, bit for bit
    assert (dst[:, :11] == -1.0).all() and (dst[:, 16:] == -1.0).all()


def test_row_sum_lanes_adds_the_rows_in_order_and_gives_zero_for_no_rows() -> None:
    rng = np.random.default_rng(4)
    src = rng.random((7, 6)) * 10.0 ** rng.integers(-8, 8, (7, 1))
    dst = np.full(6, -1.0)
    ops.row_sum_lanes(src, 2, 6, dst, 5)
    ref = ((src[2] + src[3]) + src[4]) + src[5]
    assert np.array_equal(dst[:5], ref[:5])  # left to right, bit for bit
    assert dst[5] == -1.0  # lanes beyond n untouched
    ops.row_sum_lanes(src, 3, 4, dst, 6)
    assert np.array_equal(dst, src[3])
    ops.row_sum_lanes(src, 3, 3, dst, 4)
    assert np.array_equal(dst, [0.0, 0.0, 0.0, 0.0, src[3, 4], src[3, 5]])


@njit
def _sum_of_unowned_views(a):
    b = ops.unowned(a)
    total = 0.0
    for r in range(b.shape[0]):
        row = b[r]  # a view of an array without an owner: not reference counted
        row[0] += 1.0
        total += row.sum()
    return total


def test_unowned_is_the_same_memory_and_leaves_the_owner_alone() -> None:
    import sys

    a = np.arange(12.0).reshape(3, 4)
    before = sys.getrefcount(a)
    total = _sum_of_unowned_views(a)
    assert total == 66.0 + 3.0
    assert np.array_equal(a[:, 0], [1.0, 5.0, 9.0])  # written through the unowned views
    assert sys.getrefcount(a) == before  # no reference taken or dropped
    for _ in range(1000):  # and none leaked or freed twice over many calls
        _sum_of_unowned_views(a)
    assert sys.getrefcount(a) == before and a[0, 0] == 1001.0


@njit
def _carved_blocks(flat, start):
    a = ops.carve(flat, start, (2, 3))  # elements start .. start + 5, C order
    b = ops.carve(flat, start + 6, (4,))
    c = ops.carve(a, 3, (3,))  # from a C-ordered 2-D array: its second row
    a[1, 2] = -1.0  # written through to flat
    return a.sum(), b.sum(), c.sum(), a.strides[0], a.strides[1]


def test_carve_is_the_reshaped_slice_on_the_same_memory() -> None:
    import sys

    flat = np.arange(20.0)
    ref = flat.copy()
    before = sys.getrefcount(flat)
    a_sum, b_sum, c_sum, s0, s1 = _carved_blocks(flat, 5)
    assert a_sum == ref[5:11].sum() - ref[10] - 1.0
    assert b_sum == ref[11:15].sum()
    assert c_sum == ref[8] + ref[9] - 1.0  # the same memory as a's second row, written
    assert (s0, s1) == (24, 8)
    assert flat[10] == -1.0 and np.array_equal(np.delete(flat, 10), np.delete(ref, 10))
    assert sys.getrefcount(flat) == before  # no owner taken or dropped
    for _ in range(1000):
        _carved_blocks(flat, 5)
    assert sys.getrefcount(flat) == before
