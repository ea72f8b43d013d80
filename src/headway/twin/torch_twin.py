"""The differentiable twin in PyTorch: the same phases (:mod:`headway.twin.step`) run eagerly,
one step after another, in float64, with autograd's reverse mode through blocks of steps
recomputed in the backward pass (``torch.utils.checkpoint``) to bound memory.

It exists to measure the two frameworks on the same text (docs/benchmarks-training.md,
"The differentiable twin") and for users whose policies are torch modules;
:mod:`headway.twin.jax_twin` is the default.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint

from headway.twin import step as st
from headway.twin.tables import TwinTables

__all__ = ["TorchTwin"]


class _TorchOps:
    """:class:`headway.twin.step.Ops` for torch (scatters along the last axis)."""

    inf = math.inf

    @staticmethod
    def where(c: Any, a: Any, b: Any) -> Any:
        return torch.where(c, a, b)

    @staticmethod
    def exp(a: Any) -> Any:
        return torch.exp(a)

    @staticmethod
    def log(a: Any) -> Any:
        return torch.log(a)

    @staticmethod
    def ones_like(a: Any) -> Any:
        return torch.ones_like(a)

    @staticmethod
    def stop(a: Any) -> Any:
        return a.detach()

    @staticmethod
    def take(values: Any, ids: Any) -> Any:
        return values[..., ids]

    @staticmethod
    def seg_sum(values: Any, ids: Any, n: int) -> Any:
        out = torch.zeros(values.shape[:-1] + (n,), dtype=values.dtype)
        return out.index_add(-1, ids, values)

    @staticmethod
    def _reduce(values: Any, ids: Any, n: int, how: str, fill: float) -> Any:
        out = torch.full(values.shape[:-1] + (n,), fill, dtype=values.dtype)
        return out.scatter_reduce(-1, ids.expand(values.shape), values, how, include_self=True)

    def seg_max(self, values: Any, ids: Any, n: int) -> Any:
        return self._reduce(values, ids, n, "amax", -math.inf)

    def seg_min(self, values: Any, ids: Any, n: int) -> Any:
        return self._reduce(values, ids, n, "amin", math.inf)

    @staticmethod
    def add_at(target: Any, ids: Any, values: Any) -> Any:
        return target.index_add(-1, ids, values)

    @staticmethod
    def set_at(target: Any, ids: Any, values: Any) -> Any:
        return target.index_copy(-1, ids, values)

    @staticmethod
    def concat(arrays: list[Any], axis: int) -> Any:
        return torch.cat(arrays, dim=axis)


_OPS = _TorchOps()


class TorchTwin:
    """The twin of one scenario's dynamics in PyTorch (float64, CPU). Methods take per-step
    headways (B, T, L) [m]; results are numpy arrays."""

    def __init__(self, tables: TwinTables, block_steps: int | None = None) -> None:
        self.tables = tables
        arrays = tables.arrays()
        ns = {k: torch.as_tensor(np.array(v)) for k, v in arrays.items()}  # writable copies
        statics = {k: getattr(tables, k) for k in tables.__dataclass_fields__ if k not in arrays}
        self._t = SimpleNamespace(**ns, **statics)
        self.block_steps = block_steps or max(1, math.isqrt(tables.horizon_steps))

    def _initial(self, B: int) -> st.Carry:
        t = self._t
        x = t.initial_vehicles.expand((B,) + tuple(t.initial_vehicles.shape))
        ls = t.initial_log_share.expand((B,) + tuple(t.initial_log_share.shape))
        sh = torch.exp(ls)
        split, eshare = st.route_weights(_OPS, t, sh)
        E, L = t.entry_od.shape[0], t.link_last_cell.shape[0]
        return st.Carry(vehicles=x, queue=torch.zeros(B, 2, E, dtype=torch.float64),
                        log_share=ls, share=sh,
                        stuck_s=torch.zeros(B, L, dtype=torch.float64), split=split,
                        entry_share=eshare)

    def _steps(self, k0: int, k1: int, hw: Any, scale: Any, *carry: Any) -> tuple[Any, ...]:
        """Steps k0..k1-1 from ``carry``; returns the new carry's tensors, then TTT [veh·s]."""
        t = self._t
        c = st.Carry(*carry)
        ttt = torch.zeros(hw.shape[0], dtype=torch.float64)
        for k in range(k0, k1):
            row = t.demand_vps[min(k, t.horizon_steps)]
            c, rec = st.step(_OPS, t, c, hw[:, k], row, scale)
            if (k + 1) % t.update_interval_steps == 0:
                c = st.route_update(_OPS, t, c, rec.link_latency_s)
            ttt = ttt + rec.ttt_veh_s
        return (*c, ttt)

    def _episode(self, hw: Any, scale: Any, grad: bool) -> Any:
        T = self.tables.horizon_steps
        carry: tuple[Any, ...] = tuple(self._initial(hw.shape[0]))
        total = torch.zeros(hw.shape[0], dtype=torch.float64)
        for k0 in range(0, T, self.block_steps):
            k1 = min(T, k0 + self.block_steps)
            if grad:
                out = checkpoint(self._steps, k0, k1, hw, scale, *carry, use_reentrant=False)
            else:
                out = self._steps(k0, k1, hw, scale, *carry)
            carry, total = out[:-1], total + out[-1]
        return total / 3600.0

    def _inputs(self, headway_m: Any, demand_scale: Any | None) -> tuple[Any, Any]:
        h = torch.as_tensor(np.asarray(headway_m, dtype=float))
        if h.ndim == 2:
            h = h[None]
        scale = torch.ones(h.shape[0], dtype=torch.float64) if demand_scale is None else (
            torch.as_tensor(np.broadcast_to(np.asarray(demand_scale, float), (h.shape[0],))))
        return h, scale

    def ttt_veh_h(self, headway_m: Any, demand_scale: Any | None = None) -> np.ndarray:
        """(B,) TTT [veh·h] of per-step headways (B, T, L) or (T, L) [m]."""
        h, scale = self._inputs(headway_m, demand_scale)
        with torch.no_grad():
            return self._episode(h, scale, grad=False).numpy()

    def ttt_and_grad(self, headway_m: Any, demand_scale: Any | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """(B,) TTT [veh·h] and its gradient (B, T, L) [veh·h/m]."""
        h, scale = self._inputs(headway_m, demand_scale)
        h.requires_grad_(True)
        ttt = self._episode(h, scale, grad=True)
        ttt.sum().backward()
        assert h.grad is not None
        return ttt.detach().numpy(), h.grad.numpy()
