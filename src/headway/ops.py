"""The index operations of the dynamics kernel, in one place.

The compiled kernel in :mod:`headway.dynamics` does every scatter-add, segment reduction and
gather over the network's index arrays through these few functions, so that another backend
(JAX's ``segment_sum``, CuPy) only has to re-implement this module. They work on one state's
1-D arrays and are compiled with numba; called from Python they run as ordinary functions.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def scatter_add(values: np.ndarray, index: np.ndarray, out: np.ndarray) -> None:
    """``out[index[i]] += values[i]`` for every i; entries with ``index[i] >= len(out)`` (the
    sink) are dropped. ``out`` is a scratch array owned by the caller."""
    n_out = out.shape[0]
    for i in range(values.shape[0]):
        j = index[i]
        if j < n_out:
            out[j] += values[i]


@njit(cache=True, inline="always")
def scatter_min(values: np.ndarray, index: np.ndarray, out: np.ndarray) -> None:
    """``out[index[i]] = min(out[index[i]], values[i])``; indices past the end are dropped."""
    n_out = out.shape[0]
    for i in range(values.shape[0]):
        j = index[i]
        if j < n_out and values[i] < out[j]:
            out[j] = values[i]


@njit(cache=True, inline="always")
def segment_log_normalise(x: np.ndarray, starts: np.ndarray, out: np.ndarray) -> None:
    """``out = x - logsumexp(x over its segment)`` for contiguous segments
    ``[starts[w], starts[w + 1])``. Subtracting the segment maximum first keeps it finite."""
    for w in range(starts.shape[0] - 1):
        a, b = starts[w], starts[w + 1]
        peak = x[a]
        for i in range(a + 1, b):
            if x[i] > peak:
                peak = x[i]
        total = 0.0
        for i in range(a, b):
            total += np.exp(x[i] - peak)
        lse = peak + np.log(total)
        for i in range(a, b):
            out[i] = x[i] - lse
