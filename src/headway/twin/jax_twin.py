"""The differentiable twin in JAX: the phases of :mod:`headway.twin.step` scanned over an
episode (``lax.scan``), compiled (``jax.jit``), in float64, with reverse-mode gradients whose
memory is bounded by checkpointing blocks of steps (``jax.checkpoint``: about √T blocks of √T
steps; each block's forward runs twice, once more in the backward pass).

Importing this module turns on JAX's float64 (``jax_enable_x64``): the contract with the
compiled kernel (docs/model.md, "The differentiable twin") holds in float64 only.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from headway.twin import step as st
from headway.twin.tables import TwinTables

jax.config.update("jax_enable_x64", True)  # type: ignore[no-untyped-call]

__all__ = ["JaxTwin"]


class _JaxOps:
    """:class:`headway.twin.step.Ops` for jax.numpy (scatters along the last axis)."""

    inf = math.inf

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

    @staticmethod
    def seg_sum(values: Any, ids: Any, n: int) -> Any:
        return jnp.zeros(values.shape[:-1] + (n,), values.dtype).at[..., ids].add(values)

    @staticmethod
    def seg_max(values: Any, ids: Any, n: int) -> Any:
        return jnp.full(values.shape[:-1] + (n,), -jnp.inf, values.dtype).at[..., ids].max(values)

    @staticmethod
    def seg_min(values: Any, ids: Any, n: int) -> Any:
        return jnp.full(values.shape[:-1] + (n,), jnp.inf, values.dtype).at[..., ids].min(values)

    @staticmethod
    def add_at(target: Any, ids: Any, values: Any) -> Any:
        return target.at[..., ids].add(values)

    @staticmethod
    def set_at(target: Any, ids: Any, values: Any) -> Any:
        return target.at[..., ids].set(values)

    @staticmethod
    def concat(arrays: list[Any], axis: int) -> Any:
        return jnp.concatenate(arrays, axis=axis)


_OPS = _JaxOps()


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
        self._statics = {k: getattr(tables, k) for k in tables.__dataclass_fields__
                         if k not in arrays}
        T = tables.horizon_steps
        self.block_steps = block_steps or _block_steps(T)
        self._value = jax.jit(self._episode_ttt)
        self._value_grad = jax.jit(jax.value_and_grad(self._total_ttt, argnums=0, has_aux=True))
        self._records = jax.jit(self._episode_records)

    # ------------------------------------------------------------------ pure functions
    def _ns(self, arrays: dict[str, Any]) -> SimpleNamespace:
        return SimpleNamespace(**arrays, **self._statics)

    def _initial(self, t: SimpleNamespace, B: int) -> st.Carry:
        x = jnp.broadcast_to(t.initial_vehicles, (B,) + t.initial_vehicles.shape)
        ls = jnp.broadcast_to(t.initial_log_share, (B,) + t.initial_log_share.shape)
        sh = jnp.exp(ls)
        E, L = t.entry_od.shape[0], t.link_last_cell.shape[0]
        split, eshare = st.route_weights(_OPS, t, sh)
        return st.Carry(vehicles=x, queue=jnp.zeros((B, 2, E)), log_share=ls, share=sh,
                        stuck_s=jnp.zeros((B, L)), split=split, entry_share=eshare)

    def _one_step(self, t: SimpleNamespace, carry: st.Carry, hw: Any, k: Any, valid: Any,
                  demand_scale: Any) -> tuple[st.Carry, st.StepRecord]:
        """One step and, at the end of every update interval, route choice. ``valid`` is
        None, or False for the padding steps after the horizon (the carry is kept)."""
        row = t.demand_vps[jnp.minimum(k, t.horizon_steps)]
        new, rec = st.step(_OPS, t, carry, hw, row, demand_scale)
        update = (k + 1) % t.update_interval_steps == 0
        if valid is not None:
            update = update & valid
        if t.update_interval_steps == 1 and valid is None:
            new = st.route_update(_OPS, t, new, rec.link_latency_s)
        else:
            new = jax.lax.cond(update, lambda c: st.route_update(_OPS, t, c, rec.link_latency_s),
                               lambda c: c, new)
        if valid is not None:
            new = jax.tree_util.tree_map(lambda a, b: jnp.where(valid, a, b), new, carry)
        return new, rec

    def _episode_ttt(self, headway_m: Any, demand_scale: Any, arrays: dict[str, Any]) -> Any:
        """(B,) TTT [veh·h] of each member, through checkpointed blocks of steps."""
        t = self._ns(arrays)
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

    def _total_ttt(self, headway_m: Any, demand_scale: Any, arrays: dict[str, Any]
                   ) -> tuple[Any, Any]:
        per_member = self._episode_ttt(headway_m, demand_scale, arrays)
        return per_member.sum(), per_member

    def _episode_records(self, headway_m: Any, demand_scale: Any, arrays: dict[str, Any]
                         ) -> st.StepRecord:
        t = self._ns(arrays)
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
        return self._value(h, scale, self._arrays)

    def ttt_and_grad(self, headway_m: Any, demand_scale: Any | None = None
                     ) -> tuple[Any, Any]:
        """(B,) TTT [veh·h] and its gradient with respect to the per-step headways,
        (B, T, L) [veh·h/m]."""
        h, scale = self._inputs(headway_m, demand_scale)
        (_, per_member), grad = self._value_grad(h, scale, self._arrays)
        return per_member, grad

    def records(self, headway_m: Any, demand_scale: Any | None = None) -> dict[str, np.ndarray]:
        """Every step's record (:class:`headway.twin.step.StepRecord`), each (T, B, ...),
        as numpy arrays."""
        h, scale = self._inputs(headway_m, demand_scale)
        recs = self._records(h, scale, self._arrays)
        return {k: np.asarray(v) for k, v in recs._asdict().items()}
