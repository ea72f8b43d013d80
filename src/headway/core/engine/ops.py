"""The index operations and vector maths of the dynamics kernel.

The compiled kernel in :mod:`headway.core.engine.kernel` works on *lane blocks*: 2-D arrays of shape
``(rows, lanes)`` whose rows are network elements (cells, slots, paths) and whose columns are
independent states of the batch. The operations on whole blocks that its phases share are here,
each an inner loop over the lanes that the compiler turns into SIMD instructions: filling,
copying, loading and storing blocks, row and segment sums, the exponential and logarithm of
route choice (libm's do not vectorise), ``min`` and ``max`` written out, and the views without
an owner (:func:`unowned`, :func:`carve`). The phases' own scatter-adds (turns into slots, exits
into destinations) are loops in their modules. The functions are compiled with numba; called
from Python they run as ordinary functions. ``n`` is the number of lanes in use (the last block
of a batch may be partial).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

_LOG2E = 1.4426950408889634
# ln 2 split in a high part with trailing zero bits (exact products with small integers) and
# the rest, for the Cody-Waite range reduction of exp.
_LN2_HI = 0.6931471803691238
_LN2_LO = 1.9082149292705877e-10
# 1.5 * 2**52: adding it rounds a double to an integer held in the low mantissa bits.
_ROUND_SHIFT = 6755399441055744.0
_ROUND_SHIFT_BITS = 0x4338000000000000
_NO_OFFSET = np.uint64(0)
_EXP_MIN_ARG = -708.0  # exp below this is under 1e-307: returned as exp(-708) (see exp_lanes)
_INV_FACTORIAL = tuple(1.0 / math.factorial(i) for i in range(14))
(_F2, _F3, _F4, _F5, _F6, _F7, _F8, _F9, _F10, _F11, _F12, _F13) = _INV_FACTORIAL[2:]
# log: mantissa and exponent bits of a double, and the atanh series 1 / (2 i + 1).
_MANTISSA_MASK = 0x000FFFFFFFFFFFFF
_ONE_BITS = 0x3FF0000000000000
_TWO52_BITS = 0x4330000000000000  # 2**52: OR-ing a small integer in gives 2**52 + it, exactly
_TWO52_PLUS_BIAS = 4503599627370496.0 + 1023.0
_SQRT2 = 1.4142135623730951
(_A1, _A2, _A3, _A4, _A5, _A6, _A7, _A8, _A9, _A10) = tuple(1.0 / (2 * i + 1) for i in range(1, 11))


@intrinsic
def _without_owner(typingctx, array):  # type: ignore[no-untyped-def]  # numba's protocol
    """``array`` with its meminfo and parent set to null (see :func:`unowned`)."""
    if not isinstance(array, types.Array):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        out = context.make_array(array)(context, builder, value=args[0])
        out.meminfo = cgutils.get_null_value(out.meminfo.type)  # type: ignore[no-untyped-call]
        out.parent = cgutils.get_null_value(out.parent.type)  # type: ignore[no-untyped-call]
        return out._getvalue()

    return array(array), codegen


@njit(cache=True, inline="always")
def unowned(array: np.ndarray) -> np.ndarray:
    """The same array without its owner, for use inside one compiled call while the original
    stays alive.

    Every view, slice and array argument of an inlined function is otherwise reference
    counted: an atomic increment and decrement, through a call, on each. In the one-state kernel
    those were about half of a step's time (CHANGELOG.md, "No reference counting"); on an
    array without an owner they stop at a null check. Only for arrays that outlive the call
    (arguments, and views of them): an unowned array must not be returned or stored beyond it,
    and this is for compiled code only (returned to Python, nothing would keep its memory alive)."""
    return _without_owner(array)  # type: ignore[call-arg]  # typingctx is numba's


@intrinsic
def _carved_block(typingctx, flat, start, shape):  # type: ignore[no-untyped-def]  # numba's protocol
    """A C-ordered array of ``shape`` on ``flat``'s data from element ``start``, without an
    owner (see :func:`carve`)."""
    if not (isinstance(flat, types.Array) and flat.layout == "C"
            and isinstance(start, types.Integer) and isinstance(shape, types.BaseTuple)):
        return None
    dim_types = tuple(shape.types)  # type: ignore[attr-defined]  # UniTuple and Tuple have it
    if not all(isinstance(s, types.Integer) for s in dim_types):
        return None
    ndim = len(dim_types)
    result = types.Array(flat.dtype, ndim, "C")

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        flat_v, start_v, shape_v = args
        src = context.make_array(flat)(context, builder, value=flat_v)
        out = context.make_array(result)(context, builder)
        intp = context.get_value_type(types.intp)
        dims = [context.cast(builder, builder.extract_value(shape_v, i), dim_types[i], types.intp)
                for i in range(ndim)]
        item = context.get_abi_sizeof(context.get_data_type(flat.dtype))
        strides = [intp(item)] * ndim
        for i in range(ndim - 2, -1, -1):
            strides[i] = builder.mul(strides[i + 1], dims[i + 1])
        start_i = context.cast(builder, start_v, start, types.intp)
        context.populate_array(out, data=builder.gep(src.data, [start_i]), shape=dims,
                               strides=strides, itemsize=intp(item), meminfo=None)
        return out._getvalue()

    return result(flat, start, shape), codegen


@njit(cache=True, inline="always")
def carve(flat: np.ndarray, start: int, shape: tuple[int, ...]) -> np.ndarray:
    """``flat.ravel()[start:start + prod(shape)].reshape(shape)`` for a C-contiguous ``flat``,
    without the slice's bounds checks and the reshape's call into numba's C helper, and
    without an owner (as :func:`unowned`: for compiled code only, while ``flat`` stays alive).
    The kernel cuts its 37 work arrays and its constant tables this way on every call: through
    reshape they cost about 1 us per call at B = 1 (CHANGELOG.md, "Per-call savings"). The
    caller keeps the blocks inside ``flat``."""
    return _carved_block(flat, start, shape)  # type: ignore[call-arg]  # typingctx is numba's


@njit(cache=True, inline="always")
def exp_lanes(x: np.ndarray, out: np.ndarray, scratch: np.ndarray, n: int) -> None:
    """``out[:n] = exp(x[:n])`` for 1-D contiguous rows, vectorisable (libm's exp is not).

    Cody-Waite reduction x = k ln 2 + r, |r| <= ln 2 / 2, then the degree-13 Taylor polynomial
    of e^r (truncation error below 2e-16 relative) and 2^k added to the exponent bits. Accurate
    to about 1 ulp; arguments above 709 overflow as in libm, arguments below -708 return
    exp(-708) ~ 3e-308 instead of a denormal or 0 (callers only use it for terms that are
    negligible next to 1, or guard it). ``scratch`` is a caller-owned row of the same length.
    """
    for j in range(n):
        v = max(x[j], _EXP_MIN_ARG)
        shifted = v * _LOG2E + _ROUND_SHIFT
        k = shifted - _ROUND_SHIFT
        r = (v - k * _LN2_HI) - k * _LN2_LO
        p = _F13
        p = p * r + _F12
        p = p * r + _F11
        p = p * r + _F10
        p = p * r + _F9
        p = p * r + _F8
        p = p * r + _F7
        p = p * r + _F6
        p = p * r + _F5
        p = p * r + _F4
        p = p * r + _F3
        p = p * r + _F2
        p = p * r + 1.0
        out[j] = p * r + 1.0
        scratch[j] = shifted
    out_bits = out.view(np.int64)
    k_bits = scratch.view(np.int64)
    for j in range(n):
        out_bits[j] += (k_bits[j] - _ROUND_SHIFT_BITS) << 52


@njit(cache=True, inline="always")
def log_lanes(x: np.ndarray, out: np.ndarray, scratch: np.ndarray, n: int) -> None:
    """``out[:n] = log(x[:n])`` for positive, normal, finite x in 1-D contiguous rows,
    vectorisable (libm's log is not).

    x = (1 + f) 2^e with 1 + f in [sqrt(1/2), sqrt(2)); log(1 + f) = f - f^2/2 + s (f^2/2 + R)
    with s = f / (2 + f) and R the atanh series 2 (s^2/3 + s^4/5 + ...) to s^20 (the
    arrangement of fdlibm's log, which keeps the exact f apart from the rounded terms).
    Within 1 ulp. ``out`` must not be ``x``; ``scratch`` is a caller-owned row.
    """
    x_bits = x.view(np.int64)
    mantissa_bits = out.view(np.int64)
    exponent_bits = scratch.view(np.int64)
    for j in range(n):
        bits = x_bits[j]
        mantissa_bits[j] = (bits & _MANTISSA_MASK) | _ONE_BITS  # m in [1, 2)
        exponent_bits[j] = (bits >> 52) | _TWO52_BITS  # 2^52 + biased exponent
    for j in range(n):
        m = out[j]
        e = scratch[j] - _TWO52_PLUS_BIAS
        big = m > _SQRT2
        m = 0.5 * m if big else m
        e = e + 1.0 if big else e
        f = m - 1.0  # exact
        s = f / (2.0 + f)
        z = s * s
        r = _A10
        r = r * z + _A9
        r = r * z + _A8
        r = r * z + _A7
        r = r * z + _A6
        r = r * z + _A5
        r = r * z + _A4
        r = r * z + _A3
        r = r * z + _A2
        r = r * z + _A1
        r = 2.0 * z * r
        half_f2 = 0.5 * f * f
        out[j] = e * _LN2_HI - ((half_f2 - (s * (half_f2 + r) + e * _LN2_LO)) - f)


@njit(cache=True, inline="always")
def minimum(a: float, b: float) -> float:
    """Python's ``min(a, b)`` (``b if b < a else a``, the same select numba's builtin makes),
    written out: the builtin is a call that keeps the loops around it from vectorising."""
    return b if b < a else a


@njit(cache=True, inline="always")
def maximum(a: float, b: float) -> float:
    """Python's ``max(a, b)`` (``b if b > a else a``), written out (see :func:`minimum`)."""
    return b if b > a else a


@njit(cache=True, inline="always")
def fill_lanes(a: np.ndarray, value: float, n: int) -> None:
    """``a[:, :n] = value`` for a (rows, lanes) block, as a loop that vectorises (numba's
    slice assignment does not)."""
    for r in range(a.shape[0]):
        for j in range(n):
            a[r, j] = value


@njit(cache=True, inline="always")
def copy_lanes(src: np.ndarray, dst: np.ndarray, n: int) -> None:
    """``dst[:, :n] = src[:, :n]`` for (rows, lanes) blocks (see :func:`fill_lanes`)."""
    for r in range(src.shape[0]):
        for j in range(n):
            dst[r, j] = src[r, j]


@njit(cache=True, inline="always")
def row_sum_lanes(src: np.ndarray, a: int, b: int, dst: np.ndarray, n: int) -> None:
    """``dst[:n] = Σ src[a:b, :n]`` per lane, summed in row order (0 for an empty range)."""
    if b == a:
        for j in range(n):
            dst[j] = 0.0
        return
    for j in range(n):
        dst[j] = src[a, j]
    for k in range(a + 1, b):
        for j in range(n):
            dst[j] += src[k, j]


@njit(cache=True, inline="always")
def segment_sums_lanes(
    src: np.ndarray, starts: np.ndarray, out: np.ndarray, n: int, off: np.uint64 = _NO_OFFSET
) -> None:
    """``out[r, off:off + n] = Σ src[starts[r]:starts[r + 1], :n]`` per lane, for non-empty
    segments; ``off`` (unsigned, see :func:`load_lanes`) places the sums in a batch-last array."""
    for r in range(starts.shape[0] - 1):
        a, b = starts[r], starts[r + 1]
        for j in range(n):
            out[r, off + np.uint64(j)] = src[a, j]
        for k in range(a + 1, b):
            for j in range(n):
                out[r, off + np.uint64(j)] += src[k, j]


@njit(cache=True, inline="always")
def load_lanes(src: np.ndarray, dst: np.ndarray, off: np.uint64, n: int) -> None:
    """``dst[:, :n] = src[:, off:off + n]``: a lane block's rows from batch-last (rows, B) arrays.
    ``off`` is unsigned (``np.uint64``): numba then skips its negative-index wraparound, which
    would otherwise keep the loop from vectorising."""
    for r in range(dst.shape[0]):
        for j in range(n):
            dst[r, j] = src[r, off + np.uint64(j)]


@njit(cache=True, inline="always")
def store_lanes(src: np.ndarray, dst: np.ndarray, off: np.uint64, n: int) -> None:
    """``dst[:, off:off + n] = src[:, :n]``: a lane block's rows into batch-last arrays (see
    :func:`load_lanes`)."""
    for r in range(src.shape[0]):
        for j in range(n):
            dst[r, off + np.uint64(j)] = src[r, j]


@njit(cache=True, inline="always")
def index_array(flat: np.ndarray, offsets: np.ndarray, i: int) -> np.ndarray:
    """Index array ``i`` of a packed table (``flat[offsets[i]:offsets[i + 1]]``, a view): a
    slice per use instead of a list of them, which the kernel would build on every call."""
    return flat[offsets[i]:offsets[i + 1]]
