"""The differentiable twin in JAX: the phases of :mod:`headway.twin.step` scanned over an
episode (``lax.scan``), compiled (``jax.jit``), in float64, with reverse-mode gradients whose
memory is bounded by checkpointing blocks of steps (``jax.checkpoint``: about √T blocks of √T
steps; each block's forward runs twice, once more in the backward pass).

Importing this module turns on JAX's float64 (``jax_enable_x64``): the contract with the
compiled kernel (docs/model.md, "The differentiable twin") holds in float64 only.
"""

from __future__ import annotations

import hashlib
import math
import os
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from headway.twin import step as st
from headway.twin.tables import TwinTables

jax.config.update("jax_enable_x64", True)  # type: ignore[no-untyped-call]


def _use_persistent_cache() -> None:
    """Keep compiled twins on disk (a network's value and gradient compile in minutes on a
    2-core machine; loading one takes seconds): in ``$HEADWAY_JAX_CACHE``, default
    ``~/.cache/headway/jax`` (``$XDG_CACHE_HOME`` honoured); ``HEADWAY_JAX_CACHE=off`` turns
    it off, and a cache folder the user set for JAX is left alone."""
    folder = os.environ.get("HEADWAY_JAX_CACHE")
    if folder is not None and folder.strip().lower() in ("", "off", "0", "no"):
        return
    if jax.config.jax_compilation_cache_dir:  # type: ignore[attr-defined]
        return
    if folder is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        folder = os.path.join(base, "headway", "jax")
    jax.config.update("jax_compilation_cache_dir", folder)  # type: ignore[no-untyped-call]
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)  # type: ignore[no-untyped-call]


_use_persistent_cache()

__all__ = ["JaxTwin"]


_UNROLL_WIDTH = 8  # up to this many entries per position: one gather per entry, fused


class _Segments:
    """An index array ``ids`` (m,) into ``n`` positions, as gather tables. XLA runs a scatter
    on the CPU one element at a time, about a thousand times slower than a gather of the same
    size, so every reduction of the twin is made of gathers: the positions are grouped by how
    many entries they have (buckets of widths 1, 2, 4, ...: padding at most doubles the
    work), each bucket's entries listed in index order and padded with ``m``, a sentinel that
    points at an appended fill value."""

    def __init__(self, ids: np.ndarray, n: int) -> None:
        ids = np.asarray(ids, dtype=np.int64).ravel()
        m = ids.shape[0]
        if m and (ids.min() < 0 or ids.max() >= n):
            raise ValueError(f"segment ids outside [0, {n})")
        counts = np.bincount(ids, minlength=n)
        order = np.argsort(ids, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        widths = 1 << np.ceil(np.log2(np.maximum(counts, 1))).astype(np.int64)
        # numpy, not JAX: each trace embeds them as its own constants
        self.m, self.n, self.ids = m, n, ids
        self.buckets: list[np.ndarray] = []
        positions = []
        for w in np.unique(widths):
            pos = np.flatnonzero(widths == w)
            members = np.full((pos.shape[0], int(w)), m, dtype=np.int64)
            for r in range(int(w)):
                has = counts[pos] > r
                members[has, r] = order[starts[pos[has]] + r]
            self.buckets.append(members)
            positions.append(pos)
        concat = np.concatenate(positions) if positions else np.zeros(0, np.int64)
        self.inverse = None if np.array_equal(concat, np.arange(n)) else np.argsort(concat)

    def _padded(self, values: Any, fill: float) -> Any:
        pad = jnp.full(values.shape[:-1] + (1,), fill, values.dtype)
        return jnp.concatenate([values, pad], axis=-1)

    def _ordered(self, parts: list[Any], values: Any, dtype: Any = None) -> Any:
        if not parts:  # no positions
            return jnp.zeros(values.shape[:-1] + (0,), dtype or values.dtype)
        out = parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=-1)
        return out if self.inverse is None else out[..., self.inverse]

    def sum(self, values: Any) -> Any:
        """(..., n): the sum of each position's entries of ``values`` (..., m), in order."""
        v = self._padded(values, 0.0)
        parts = []
        for members in self.buckets:
            if members.shape[1] <= _UNROLL_WIDTH:
                acc = v[..., members[:, 0]]
                for r in range(1, members.shape[1]):
                    acc = acc + v[..., members[:, r]]
            else:
                acc = v[..., members].sum(axis=-1)
            parts.append(acc)
        return self._ordered(parts, values)

    def extremum(self, values: Any, how: str) -> tuple[Any, Any]:
        """(..., n) each position's min (``how="min"``) or max, and the entry it came from
        (the first in index order among equals; ``m`` for a position without entries)."""
        lower = how == "min"
        v = self._padded(values, math.inf if lower else -math.inf)
        best_parts, win_parts = [], []
        for members in self.buckets:
            if members.shape[1] <= _UNROLL_WIDTH:
                best = v[..., members[:, 0]]
                win = jnp.broadcast_to(members[:, 0], best.shape)
                for r in range(1, members.shape[1]):
                    c = v[..., members[:, r]]
                    better = c < best if lower else c > best
                    best = jnp.where(better, c, best)
                    win = jnp.where(better, members[:, r], win)
            else:
                cand = v[..., members]
                pos = (jnp.argmin if lower else jnp.argmax)(cand, axis=-1)
                best = jnp.take_along_axis(cand, pos[..., None], axis=-1)[..., 0]
                win = jnp.asarray(members)[jnp.arange(members.shape[0]), pos]
            best_parts.append(best)
            win_parts.append(win)
        return (self._ordered(best_parts, values),
                self._ordered(win_parts, values, jnp.int64))


def _spread(values: Any, ids: np.ndarray) -> Any:
    """``values[..., ids]``. Where the result is much longer than ``values``, the values are
    materialised first: XLA would otherwise fuse their computation into the gather and
    repeat it for every output element (measured: 50 operations for each of a path's links,
    on every link of every path, the slowest operation of the backward pass)."""
    if ids.shape[0] > 2 * values.shape[-1]:
        values = jax.lax.optimization_barrier(values)  # type: ignore[no-untyped-call]
    return values[..., ids]


class _JaxOps:
    """:class:`headway.twin.step.Ops` for jax.numpy, along the last axis, without scatters.

    Index arrays must be concrete (the twin's tables, closed over by the compiled function):
    each gets its gather tables once, at trace time. Every gather carries a custom derivative
    whose transpose is again a gather (:class:`_Segments`), not the scatter-add JAX would
    emit. At a tie of a segment min or max the derivative goes to the first entry in index
    order, as in the kernel's sequential ``b if b < a else a``."""

    inf = math.inf

    def __init__(self) -> None:
        self._segments: dict[tuple[bytes, int], _Segments] = {}
        self._takes: dict[tuple[bytes, int], Any] = {}
        self._sums: dict[tuple[bytes, int], Any] = {}
        self._extrema: dict[tuple[bytes, int, str], Any] = {}

    @staticmethod
    def _key(ids: Any, n: int) -> tuple[bytes, int]:
        if isinstance(ids, jax.core.Tracer):
            raise TypeError("the twin's index arrays must be concrete, not traced")
        arr = np.ascontiguousarray(np.asarray(ids, dtype=np.int64))
        return hashlib.blake2b(arr.tobytes(), digest_size=16).digest() + bytes(
            str(arr.shape), "ascii"), n

    def _seg(self, ids: Any, n: int) -> _Segments:
        key = self._key(ids, n)
        if key not in self._segments:
            self._segments[key] = _Segments(np.asarray(ids), n)
        return self._segments[key]

    @staticmethod
    def where(c: Any, a: Any, b: Any) -> Any:
        return jnp.where(c, a, b)

    @staticmethod
    def exp(a: Any) -> Any:
        return jnp.exp(a)

    @staticmethod
    def log(a: Any) -> Any:
        return jnp.log(a)

    @staticmethod
    def ones_like(a: Any) -> Any:
        return jnp.ones_like(a)

    @staticmethod
    def stop(a: Any) -> Any:
        return jax.lax.stop_gradient(a)

    def take(self, values: Any, ids: Any) -> Any:
        """``values[..., ids]``; its derivative is a segment sum by gathers."""
        n = int(values.shape[-1])
        key = self._key(ids, n)
        if key not in self._takes:
            seg = self._seg(ids, n)

            @jax.custom_vjp
            def take(v: Any) -> Any:
                return _spread(v, seg.ids)

            def fwd(v: Any) -> tuple[Any, None]:
                return _spread(v, seg.ids), None

            def bwd(_: None, g: Any) -> tuple[Any]:
                return (seg.sum(g),)

            take.defvjp(fwd, bwd)
            self._takes[key] = take
        return self._takes[key](values)

    def seg_sum(self, values: Any, ids: Any, n: int) -> Any:
        key = self._key(ids, n)
        if key not in self._sums:
            seg = self._seg(ids, n)

            @jax.custom_vjp
            def seg_sum(v: Any) -> Any:
                return seg.sum(v)

            def fwd(v: Any) -> tuple[Any, None]:
                return seg.sum(v), None

            def bwd(_: None, g: Any) -> tuple[Any]:
                return (_spread(g, seg.ids),)

            seg_sum.defvjp(fwd, bwd)
            self._sums[key] = seg_sum
        return self._sums[key](values)

    def _extremum(self, values: Any, ids: Any, n: int, how: str) -> Any:
        key = self._key(ids, n) + (how,)
        if key not in self._extrema:
            seg = self._seg(ids, n)

            @jax.custom_vjp
            def extremum(v: Any) -> Any:
                return seg.extremum(v, how)[0]

            def fwd(v: Any) -> tuple[Any, Any]:
                return seg.extremum(v, how)  # the value, and its entry for the derivative

            def bwd(winner: Any, g: Any) -> tuple[Any]:
                mine = winner[..., seg.ids] == np.arange(seg.m)
                return (jnp.where(mine, _spread(g, seg.ids), 0.0),)

            extremum.defvjp(fwd, bwd)
            self._extrema[key] = extremum
        return self._extrema[key](values)

    def seg_max(self, values: Any, ids: Any, n: int) -> Any:
        return self._extremum(values, ids, n, "max")

    def seg_min(self, values: Any, ids: Any, n: int) -> Any:
        return self._extremum(values, ids, n, "min")

    def add_at(self, target: Any, ids: Any, values: Any) -> Any:
        return target + self.seg_sum(values, ids, int(target.shape[-1]))

    def set_at(self, target: Any, ids: Any, values: Any) -> Any:
        """``target`` with ``target[..., ids] = values`` (ids distinct), by a gather."""
        idx = np.asarray(ids, dtype=np.int64)
        n = int(target.shape[-1])
        src = np.full(n, idx.shape[0], dtype=np.int64)
        src[idx] = np.arange(idx.shape[0])
        pad = jnp.zeros(values.shape[:-1] + (1,), values.dtype)
        placed = self.take(jnp.concatenate([values, pad], axis=-1), src)
        return jnp.where(src < idx.shape[0], placed, target)

    @staticmethod
    def concat(arrays: list[Any], axis: int) -> Any:
        return jnp.concatenate(arrays, axis=axis)


def _block_steps(T: int) -> int:
    """Steps per checkpointed block: a divisor of T near √T (no padded steps), else √T."""
    root = max(1, math.isqrt(T))
    for d in sorted(range(max(1, root // 2), 2 * root + 1), key=lambda d: abs(d - root)):
        if T % d == 0:
            return d
    return root


class JaxTwin:
    """The twin of one scenario's dynamics in JAX (build through
    :func:`headway.twin.make_twin`). Methods take per-step headways (B, T, L) [m] as numpy
    or JAX arrays; results are JAX arrays."""

    def __init__(self, tables: TwinTables, block_steps: int | None = None) -> None:
        self.tables = tables
        arrays = tables.arrays()
        self._arrays = {k: jnp.asarray(v) for k, v in arrays.items()}
        self._ops = _JaxOps()
        self._statics = {k: getattr(tables, k) for k in tables.__dataclass_fields__
                         if k not in arrays}
        T = tables.horizon_steps
        self.block_steps = block_steps or _block_steps(T)
        self._value = jax.jit(self._episode_ttt)
        self._value_grad = jax.jit(jax.value_and_grad(self._total_ttt, argnums=0, has_aux=True))
        self._records = jax.jit(self._episode_records)

    # ------------------------------------------------------------------ pure functions
    def _ns(self, arrays: dict[str, Any]) -> SimpleNamespace:
        # The tables are closed over, not arguments: concrete at trace time, so that
        # _JaxOps builds each index array's gather tables once.
        return SimpleNamespace(**arrays, **self._statics)

    def _initial(self, t: SimpleNamespace, B: int) -> st.Carry:
        x = jnp.broadcast_to(t.initial_vehicles, (B,) + t.initial_vehicles.shape)
        ls = jnp.broadcast_to(t.initial_log_share, (B,) + t.initial_log_share.shape)
        sh = jnp.exp(ls)
        E, L = t.entry_od.shape[0], t.link_last_cell.shape[0]
        split, eshare = st.route_weights(self._ops, t, sh)
        return st.Carry(vehicles=x, queue=jnp.zeros((B, 2, E)), log_share=ls, share=sh,
                        stuck_s=jnp.zeros((B, L)), split=split, entry_share=eshare)

    def _one_step(self, t: SimpleNamespace, carry: st.Carry, hw: Any, k: Any, valid: Any,
                  demand_scale: Any) -> tuple[st.Carry, st.StepRecord]:
        """One step and, at the end of every update interval, route choice. ``valid`` is
        None, or False for the padding steps after the horizon (the carry is kept)."""
        row = t.demand_vps[jnp.minimum(k, t.horizon_steps)]
        new, rec = st.step(self._ops, t, carry, hw, row, demand_scale)
        update = (k + 1) % t.update_interval_steps == 0
        if valid is not None:
            update = update & valid
        if t.update_interval_steps == 1 and valid is None:
            new = st.route_update(self._ops, t, new, rec.link_latency_s)
        else:
            new = jax.lax.cond(update, lambda c: st.route_update(self._ops, t, c, rec.link_latency_s),
                               lambda c: c, new)
        if valid is not None:
            new = jax.tree_util.tree_map(lambda a, b: jnp.where(valid, a, b), new, carry)
        return new, rec

    def _episode_ttt(self, headway_m: Any, demand_scale: Any) -> Any:
        """(B,) TTT [veh·h] of each member, through checkpointed blocks of steps."""
        t = self._ns(self._arrays)
        B, T = headway_m.shape[0], headway_m.shape[1]
        n = self.block_steps
        blocks = -(-T // n)
        pad = blocks * n - T
        hw = jnp.moveaxis(headway_m, 1, 0)  # (T, B, L)
        hw = jnp.concatenate([hw, jnp.repeat(hw[-1:], pad, axis=0)]) if pad else hw
        ks = jnp.arange(blocks * n)
        valid = ks < T
        xs = (hw.reshape(blocks, n, *hw.shape[1:]), ks.reshape(blocks, n),
              valid.reshape(blocks, n))

        @jax.checkpoint
        def block(carry: st.Carry, inp: tuple[Any, ...]) -> tuple[st.Carry, Any]:
            def body(c: st.Carry, one: tuple[Any, ...]) -> tuple[st.Carry, Any]:
                h, k, v = one
                c2, rec = self._one_step(t, c, h, k, v if pad else None, demand_scale)
                return c2, jnp.where(v, rec.ttt_veh_s, 0.0) if pad else rec.ttt_veh_s
            c_out, ttt = jax.lax.scan(body, carry, inp)
            return c_out, ttt.sum(axis=0)

        _, per_block = jax.lax.scan(block, self._initial(t, B), xs)
        return per_block.sum(axis=0) / 3600.0

    def _total_ttt(self, headway_m: Any, demand_scale: Any) -> tuple[Any, Any]:
        per_member = self._episode_ttt(headway_m, demand_scale)
        return per_member.sum(), per_member

    def _episode_records(self, headway_m: Any, demand_scale: Any) -> st.StepRecord:
        t = self._ns(self._arrays)
        B, T = headway_m.shape[0], headway_m.shape[1]

        def body(c: st.Carry, one: tuple[Any, ...]) -> tuple[st.Carry, st.StepRecord]:
            h, k = one
            return self._one_step(t, c, h, k, None, demand_scale)

        _, recs = jax.lax.scan(body, self._initial(t, B),
                               (jnp.moveaxis(headway_m, 1, 0), jnp.arange(T)))
        return recs

    # ------------------------------------------------------------------ public methods
    def _inputs(self, headway_m: Any, demand_scale: Any | None) -> tuple[Any, Any]:
        h = jnp.asarray(headway_m, dtype=jnp.float64)
        if h.ndim == 2:
            h = h[None]
        B = h.shape[0]
        scale = jnp.ones(B) if demand_scale is None else jnp.broadcast_to(
            jnp.asarray(demand_scale, dtype=jnp.float64), (B,))
        return h, scale

    def ttt_veh_h(self, headway_m: Any, demand_scale: Any | None = None) -> Any:
        """(B,) TTT [veh·h] of per-step headways (B, T, L) or (T, L) [m]."""
        h, scale = self._inputs(headway_m, demand_scale)
        return self._value(h, scale)

    def ttt_and_grad(self, headway_m: Any, demand_scale: Any | None = None
                     ) -> tuple[Any, Any]:
        """(B,) TTT [veh·h] and its gradient with respect to the per-step headways,
        (B, T, L) [veh·h/m]."""
        h, scale = self._inputs(headway_m, demand_scale)
        (_, per_member), grad = self._value_grad(h, scale)
        return per_member, grad

    def records(self, headway_m: Any, demand_scale: Any | None = None) -> dict[str, np.ndarray]:
        """Every step's record (:class:`headway.twin.step.StepRecord`), each (T, B, ...),
        as numpy arrays."""
        h, scale = self._inputs(headway_m, demand_scale)
        recs = self._records(h, scale)
        return {k: np.asarray(v) for k, v in recs._asdict().items()}
