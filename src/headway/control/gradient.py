"""The best open-loop schedule by exact gradients: projected Adam over one AV headway per
controllable link per decision, with the value and gradient of TTT from the differentiable
twin of the dynamics (:mod:`headway.twin`, docs/optimize.md "Gradient").

Several starts (the minimum headway, the uniform headway, the best constant per link) are
optimised at once: they are the batch of one twin call per iteration. The best schedule found
is simulated again by the compiled kernel, whose TTT is the one reported.

Units: headways [m], TTT [veh·h], gradients [veh·h/m], time [s].
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from headway.control.evaluation import evaluate_schedules, expand_decisions
from headway.control.optimize import ConstantOptimizer, HistoryRecord, OptimizeResult
from headway.core.arrays.params import Params, as_params
from headway.core.scenarios.scenario import Scenario

__all__ = ["GRADIENT_STARTS", "GradientOptimizer", "GradientState", "decision_gradient"]

#: Starting schedules the optimiser knows: every link at its minimum headway, at the human
#: (uniform) headway clipped to its bounds, and the best constant per link (a search first).
GRADIENT_STARTS: tuple[str, ...] = ("minimum", "uniform", "constant")

ProgressCallback = Callable[[HistoryRecord], None]


def decision_gradient(grad_steps: np.ndarray, params: Params) -> np.ndarray:
    """(..., T, L) gradient per step -> (..., D, L) per decision: the sum over the steps each
    decision holds (the chain rule of :func:`headway.control.evaluation.expand_decisions`)."""
    g = np.asarray(grad_steps, dtype=float)
    T, n = params.horizon_steps, params.control_interval_steps
    D = params.num_decisions
    pad = D * n - T
    if pad:
        g = np.concatenate([g, np.zeros(g.shape[:-2] + (pad, g.shape[-1]))], axis=-2)
    return g.reshape(g.shape[:-2] + (D, n, g.shape[-1])).sum(axis=-2)


@dataclass
class GradientState:
    """Everything a run needs to go on where it stopped (``--resume``): the Adam moments and
    parameters of every start, the best so far and the history. Saved as one ``.npz``."""

    starts: tuple[str, ...]
    z: np.ndarray
    """(S, D, n) parameters in [0, 1]: headway = lo + z (hi - lo) on the n free links."""
    m: np.ndarray
    v: np.ndarray
    iteration: int
    best_value: float
    best_z: np.ndarray
    start_values: np.ndarray
    """(S,) TTT of each start [veh·h]."""
    history: list[HistoryRecord] = field(default_factory=list)
    constant_ttt_veh_h: float = math.nan
    constant_m: np.ndarray | None = None
    seconds: float = 0.0

    def save(self, path: Path) -> None:
        """Write atomically (a temporary sibling, then a rename)."""
        tmp = path.with_name(path.name + ".tmp.npz")
        hist = np.array([[h.evaluations, h.best_value, h.batch_best, h.batch_median,
                          h.stage == "final"] for h in self.history], dtype=float).reshape(-1, 5)
        np.savez(tmp, starts=np.array(self.starts), z=self.z, m=self.m, v=self.v,
                 iteration=self.iteration, best_value=self.best_value, best_z=self.best_z,
                 start_values=self.start_values, history=hist,
                 constant_ttt_veh_h=self.constant_ttt_veh_h,
                 constant_m=(self.constant_m if self.constant_m is not None
                             else np.zeros(0)), seconds=self.seconds)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> GradientState:
        with np.load(path) as f:
            hist = [HistoryRecord(int(r[0]), float(r[1]), float(r[2]), float(r[3]), math.nan,
                                  "final" if r[4] else "gradient") for r in f["history"]]
            const = f["constant_m"]
            return cls(starts=tuple(str(s) for s in f["starts"]), z=f["z"].copy(),
                       m=f["m"].copy(), v=f["v"].copy(), iteration=int(f["iteration"]),
                       best_value=float(f["best_value"]), best_z=f["best_z"].copy(),
                       start_values=f["start_values"].copy(), history=hist,
                       constant_ttt_veh_h=float(f["constant_ttt_veh_h"]),
                       constant_m=const.copy() if const.size else None,
                       seconds=float(f["seconds"]))


@dataclass(frozen=True)
class GradientOptimizer:
    """Projected Adam over the schedule z in [0, 1]^(D x n) (D decisions, n controllable links
    with a non-empty headway range; headway = lo + z (hi - lo)), one Adam per start, all
    starts in one batched value-and-gradient call of the twin per iteration. The step size
    decays from ``learning_rate`` to a tenth of it (cosine) over ``iterations``; after each
    step z is projected back into the box.

    Args:
        iterations: Adam steps (each one value + gradient of every start).
        starts: names from :data:`GRADIENT_STARTS`.
        learning_rate: first step size, in box units (0.05 = 5% of a link's range).
        constant_budget: evaluations of the best-constant search (start ``constant``).
        time_limit_s: stop after this wall time [s] (None: no limit).
        seed: seed of the best-constant search (the rest is deterministic).
    """

    iterations: int = 200
    starts: tuple[str, ...] = GRADIENT_STARTS
    learning_rate: float = 0.05
    constant_budget: int = 300
    time_limit_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        it = self.iterations
        if isinstance(it, bool) or not isinstance(it, int | np.integer) or it < 1:
            raise ValueError(f"iterations must be a positive integer, got {it!r}")
        if not self.starts:
            raise ValueError("starts must name at least one start")
        bad = [s for s in self.starts if s not in GRADIENT_STARTS]
        if bad:
            raise ValueError(f"unknown start {bad[0]!r}; expected one of "
                             f"{', '.join(GRADIENT_STARTS)}")
        lr = self.learning_rate
        if not (isinstance(lr, int | float) and math.isfinite(lr) and 0 < lr <= 1):
            raise ValueError(f"learning_rate must be in (0, 1], got {lr!r}")
        if not isinstance(self.constant_budget, int) or self.constant_budget < 3:
            raise ValueError(f"constant_budget must be an integer >= 3, got "
                             f"{self.constant_budget!r}")
        tl = self.time_limit_s
        if tl is not None and not (isinstance(tl, int | float) and tl > 0):
            raise ValueError(f"time_limit_s must be positive or None, got {tl!r}")
        object.__setattr__(self, "iterations", int(it))
        object.__setattr__(self, "starts", tuple(self.starts))

    def optimize(self, scenario_or_params: Scenario | Params,
                 progress: ProgressCallback | None = None,
                 resume: GradientState | None = None,
                 checkpoint: Callable[[GradientState], None] | None = None,
                 checkpoint_every: int = 10, twin: Any | None = None) -> OptimizeResult:
        """Run; return the best schedule (``result.schedule_m`` (T, L) [m]) with the kernel's
        TTT of it. Ctrl-C stops after the current iteration's bookkeeping with the best so far
        (``result.interrupted``).

        Args:
            progress: called after every iteration.
            resume: a state saved by an earlier run of the same settings: go on from it.
            checkpoint: called with the state every ``checkpoint_every`` iterations and at
                the end (e.g. :meth:`GradientState.save`).
            twin: the scenario's twin (:func:`headway.twin.make_twin`), if the caller has
                one already (its compiled functions are reused); default a new one.
        """
        from headway.twin import make_twin  # imported here: JAX only when this runs

        p = as_params(scenario_or_params)
        box = _Box(p)
        if box.n == 0:
            raise ValueError("the scenario has no controllable link with a headway range")
        t0 = time.perf_counter()
        twin = twin if twin is not None else make_twin(p)
        state = resume if resume is not None else self._start(p, box, twin)
        if state.starts != self.starts:
            raise ValueError(f"the saved run has starts {state.starts}, not {self.starts}")
        elapsed0 = state.seconds
        beta1, beta2, eps = 0.9, 0.999, 1e-8
        interrupted = False
        try:
            while state.iteration < self.iterations:
                spent = elapsed0 + time.perf_counter() - t0
                if self.time_limit_s is not None and spent >= self.time_limit_s:
                    break
                dec = box.decisions(state.z)
                values, grad = twin.ttt_and_grad(expand_decisions(dec, p))
                values = np.asarray(values)
                g = decision_gradient(np.asarray(grad), p)[:, :, box.free] * box.span
                self._track(state, values, p)
                k = state.iteration + 1
                state.m = beta1 * state.m + (1 - beta1) * g
                state.v = beta2 * state.v + (1 - beta2) * g * g
                m_hat = state.m / (1 - beta1 ** k)
                v_hat = state.v / (1 - beta2 ** k)
                frac = state.iteration / max(self.iterations - 1, 1)
                lr = self.learning_rate * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac)))
                state.z = np.clip(state.z - lr * m_hat / (np.sqrt(v_hat) + eps), 0.0, 1.0)
                state.iteration = k
                state.seconds = elapsed0 + time.perf_counter() - t0
                if progress is not None:
                    progress(state.history[-1])
                if checkpoint is not None and k % checkpoint_every == 0:
                    checkpoint(state)
            final = bool(state.history) and state.history[-1].stage == "final"
            if state.iteration >= self.iterations and not final:
                # The last step's point has not been evaluated yet.
                values = np.asarray(twin.ttt_veh_h(expand_decisions(box.decisions(state.z), p)))
                self._track(state, values, p, stage="final")
        except KeyboardInterrupt:
            interrupted = True
        state.seconds = elapsed0 + time.perf_counter() - t0
        if checkpoint is not None:
            checkpoint(state)
        return self._result(p, box, state, interrupted)

    # ------------------------------------------------------------------ internals
    def _start(self, p: Params, box: _Box, twin: Any) -> GradientState:
        net = p.network
        rows = []
        const_ttt, const_m = math.nan, None
        for name in self.starts:
            if name == "minimum":
                rows.append(box.lo)
            elif name == "uniform":
                rows.append(np.clip(np.asarray(net.link_human_headway_m), box.lo, box.hi))
            else:
                res = ConstantOptimizer(self.constant_budget, "ttt", seed=self.seed).optimize(p)
                const_ttt, const_m = res.ttt_veh_h, res.constant_m.copy()
                rows.append(res.constant_m)
        z = np.stack([box.to_z(r) for r in rows])  # (S, n)
        z = np.repeat(z[:, None, :], p.num_decisions, axis=1)
        zeros = np.zeros_like(z)
        return GradientState(starts=self.starts, z=z, m=zeros.copy(), v=zeros.copy(),
                             iteration=0, best_value=math.inf, best_z=z[0].copy(),
                             start_values=np.full(len(self.starts), math.nan),
                             constant_ttt_veh_h=const_ttt, constant_m=const_m)

    @staticmethod
    def _track(state: GradientState, values: np.ndarray, p: Params,
               stage: str = "gradient") -> None:
        """Record an evaluation of every start (``stage`` "gradient" for an iteration's,
        "final" for the point after the last step)."""
        if state.iteration == 0 and stage == "gradient":
            state.start_values = values.copy()
        i = int(np.argmin(values))
        if values[i] < state.best_value:
            state.best_value = float(values[i])
            state.best_z = state.z[i].copy()
        evaluations = (len(state.history) + 1) * values.shape[0]
        state.history.append(HistoryRecord(evaluations, state.best_value, float(values[i]),
                                           float(np.median(values)), math.nan, stage))

    def _result(self, p: Params, box: _Box, state: GradientState,
                interrupted: bool) -> OptimizeResult:
        dec = box.decisions(state.best_z[None])[0]
        sched = np.ascontiguousarray(expand_decisions(dec, p))
        ttt, dsum = evaluate_schedules(p, sched[None])  # the compiled kernel's figures
        dec.setflags(write=False)
        sched.setflags(write=False)
        initial = None
        if state.constant_m is not None:
            c = np.broadcast_to(state.constant_m, dec.shape).copy()
            c.setflags(write=False)
            initial = OptimizeResult(
                method="constant", objective="ttt", decisions_m=c,
                schedule_m=expand_decisions(c, p), value=state.constant_ttt_veh_h,
                ttt_veh_h=state.constant_ttt_veh_h, density_sum=math.nan,
                start_value=math.nan, evaluations=self.constant_budget, seconds=0.0,
                seed=self.seed)
        return OptimizeResult(
            method="gradient", objective="ttt", decisions_m=dec, schedule_m=sched,
            value=float(ttt[0]), ttt_veh_h=float(ttt[0]), density_sum=float(dsum[0]),
            start_value=float(np.nanmin(state.start_values)),
            evaluations=state.history[-1].evaluations if state.history else 0,
            seconds=state.seconds, seed=self.seed, history=tuple(state.history),
            interrupted=interrupted, initial=initial)


class _Box:
    """The free links (controllable, ``max > min``) and the map z in [0, 1] -> headway [m]."""

    def __init__(self, p: Params) -> None:
        net = p.network
        self.p = p
        self.lo = np.asarray(net.link_av_headway_min_m, dtype=float)
        self.hi = np.asarray(net.link_av_headway_max_m, dtype=float)
        ctrl = np.asarray(net.link_controllable, dtype=bool)
        self.free = np.flatnonzero(ctrl & (self.hi > self.lo))
        self.n = int(self.free.size)
        self.span = (self.hi - self.lo)[self.free]
        self.base = np.where(ctrl, self.lo, net.link_human_headway_m).astype(float)

    def to_z(self, headway_m: np.ndarray) -> np.ndarray:
        h = np.asarray(headway_m, dtype=float)[self.free]
        return np.clip((h - self.lo[self.free]) / self.span, 0.0, 1.0)

    def decisions(self, z: np.ndarray) -> np.ndarray:
        """(S, D, n) -> (S, D, L) headways [m]."""
        out = np.broadcast_to(self.base, z.shape[:2] + (self.base.size,)).copy()
        out[:, :, self.free] = self.lo[self.free] + z * self.span
        return out
