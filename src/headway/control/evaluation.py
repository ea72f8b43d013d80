"""Simulating controllers and schedules, and comparing them with the paper's two baselines.

One baselines function (:func:`baselines`: uniform and minimum headway in one batched rollout),
one uniform-headway episode for the costs that scale rewards (:func:`uniform_episode`),
one improvement formula (:func:`improvement_pct`), used by every command, the training run and
the report. Units: TTT [veh·h], density sum [veh/m · steps] (paper eq. 8).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from headway.control.clipping import ClipMonitor, Clipping, constant_clipping
from headway.control.controllers import Controller, MinimumController, UniformController
from headway.core.arrays.days import Day, DayVariation
from headway.core.arrays.params import Params, as_params
from headway.core.files import json_ready
from headway.core.scenarios.scenario import Scenario
from headway.core.simulation.dynamics import (
    ProgressCallback,
    Rollout,
    Summary,
    advance,
    initial_state,
    rollout,
)
from headway.core.simulation.state import IntervalTotals, State

__all__ = [
    "BASELINES",
    "MAX_BATCH",
    "Baselines",
    "DaysEvaluation",
    "Evaluation",
    "baselines",
    "evaluate_controllers",
    "evaluate_on_days",
    "evaluate_schedules",
    "expand_decisions",
    "improvement_pct",
    "simulate",
    "simulate_with_clipping",
    "uniform_episode",
    "uniform_headway_m",
]

#: Candidates per batched rollout at most (bounds memory on long horizons).
MAX_BATCH = 256
#: The paper's baselines, in batch order: AV headway = human headway (``uniform``), and every
#: controllable link at its minimum AV headway (``minimum``).
BASELINES: tuple[str, str] = ("uniform", "minimum")


def improvement_pct(value: float, baseline: float) -> float:
    """Relative improvement of ``value`` over ``baseline`` [%]: 100 (baseline - value) / baseline;
    positive when ``value`` is lower (better). NaN if the baseline is 0 or not finite."""
    if baseline == 0 or not math.isfinite(baseline):
        return float("nan")
    return 100.0 * (baseline - value) / baseline


@dataclass(frozen=True, eq=False)
class Baselines:
    """The two baselines of :data:`BASELINES`, simulated together (batch member 0: uniform,
    1: minimum)."""

    result: Rollout

    def summary(self, name: str) -> Summary:
        """Episode totals of baseline ``name`` (``"uniform"`` or ``"minimum"``)."""
        return self.result.summary(BASELINES.index(name))

    @property
    def uniform(self) -> Summary:
        return self.summary("uniform")

    @property
    def minimum(self) -> Summary:
        return self.summary("minimum")

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{"uniform": {"ttt_veh_h", "density_sum"}, "minimum": {...}}`` (JSON-ready)."""
        return {name: {"ttt_veh_h": s.ttt_veh_h, "density_sum": s.density_sum}
                for name, s in ((n, self.summary(n)) for n in BASELINES)}


def baselines(scenario_or_params: Scenario | Params, record_cells: bool = False) -> Baselines:
    """Simulate the uniform and the minimum headway in one batched rollout (B = 2)."""
    p = as_params(scenario_or_params)
    rows = _baseline_rows(p)
    schedule = np.broadcast_to(rows, (p.horizon_steps, *rows.shape))  # (T, 2, L)
    return Baselines(rollout(p, schedule, record_cells=record_cells))


def _baseline_rows(p: Params) -> np.ndarray:
    """(2, L) AV headways of the baselines, in :data:`BASELINES` order [m]."""
    return np.stack([uniform_headway_m(p), p.network.link_av_headway_min_m])


def uniform_headway_m(p: Params) -> np.ndarray:
    """(L,) the uniform baseline's AV headway [m]: the human headway on every link
    (``β^a = β^h``), so AVs change no link's capacity (paper eq. 1)."""
    return np.asarray(p.network.link_human_headway_m, dtype=float)


def uniform_episode(p: Params, chunk_steps: int | None = None
                    ) -> Iterator[tuple[State, State, int, IntervalTotals]]:
    """One episode of the uniform headway on the nominal scenario (one state), in calls of
    ``chunk_steps`` steps (None: the whole horizon in one call; the last chunk may be
    shorter): yields ``(state at the chunk's start, state at its end, its steps, its
    totals)``. The reward scales of the environments are costs of this episode
    (``headway.envs.batch.reference_cost``, ``headway.envs.agents``)."""
    state = initial_state(p, 1)
    head = uniform_headway_m(p)[None]
    T = p.horizon_steps
    chunk = T if chunk_steps is None else chunk_steps
    done = 0
    while done < T:
        n = min(chunk, T - done)
        new, totals, _ = advance(state, head, p, n)
        yield state, new, n, totals
        state, done = new, done + n


def simulate(controller: Controller, scenario_or_params: Scenario | Params,
             batch_size: int = 1, record_cells: bool = True,
             progress: ProgressCallback | None = None,
             record_paths: bool | None = None) -> Rollout:
    """Reset ``controller`` and simulate the scenario's horizon with it as the feedback callable
    (``progress``, ``record_cells``, ``record_paths``:
    :func:`headway.core.simulation.dynamics.rollout`). A controller whose headways are constant
    (``constant_headway_m``) runs as the same open-loop schedule instead: the same result, without
    one kernel call per step."""
    p = as_params(scenario_or_params)
    controller.reset(p, batch_size)
    state = initial_state(p, batch_size)
    constant = getattr(controller, "constant_headway_m", None)
    headway = constant() if constant is not None else None
    if headway is not None:
        schedule = np.broadcast_to(headway, (p.horizon_steps, *np.shape(headway)))
        return rollout(p, schedule, state=state, record_cells=record_cells, progress=progress,
                       record_paths=record_paths)
    return rollout(p, controller, state=state, record_cells=record_cells, progress=progress,
                   record_paths=record_paths)


def simulate_with_clipping(controller: Controller, scenario_or_params: Scenario | Params,
                           record_cells: bool = True, progress: ProgressCallback | None = None,
                           record_paths: bool | None = None) -> tuple[Rollout, Clipping]:
    """:func:`simulate` (one state), and how the controller's requested headways were clipped
    to the links' bounds (:class:`headway.control.clipping.Clipping`)."""
    monitor = ClipMonitor(controller)
    result = simulate(monitor, scenario_or_params, record_cells=record_cells, progress=progress,
                      record_paths=record_paths)
    return result, monitor.report()


def expand_decisions(decisions_m: np.ndarray, params: Params) -> np.ndarray:
    """(..., D, L) one headway per decision [m] -> (..., T, L) per step: each decision is held for
    ``params.control_interval_steps`` steps (the last one is cut at the horizon)."""
    d = np.asarray(decisions_m, dtype=float)
    D = params.num_decisions
    if d.ndim < 2 or d.shape[-2] != D or d.shape[-1] != params.network.num_links:
        raise ValueError(f"decisions must have shape (..., D={D}, L={params.network.num_links}), "
                         f"got {d.shape}")
    per_step = np.repeat(d, params.control_interval_steps, axis=-2)
    return per_step[..., : params.horizon_steps, :]


def evaluate_schedules(params: Params, schedules_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Simulate N open-loop schedules in batched rollouts (``record_cells=False``).

    Args:
        schedules_m: (N, T, L) per-step schedules or (N, L) constant headways [m].

    Returns:
        (TTT [veh·h], density sum [veh/m · steps]), each (N,). Each value is summed exactly as
        :meth:`headway.core.simulation.dynamics.Rollout.summary` sums it, so a re-simulation
        reproduces it.
    """
    s = np.asarray(schedules_m, dtype=float)
    T, L = params.horizon_steps, params.network.num_links
    if s.ndim == 2:
        s = np.broadcast_to(s[:, None, :], (s.shape[0], T, L))
    if s.ndim != 3 or s.shape[1:] != (T, L):
        raise ValueError(f"schedules must have shape (N, T={T}, L={L}) or (N, L), got {s.shape}")
    N = s.shape[0]
    ttt = np.empty(N)
    dsum = np.empty(N)
    for lo in range(0, N, MAX_BATCH):
        chunk = np.ascontiguousarray(np.swapaxes(s[lo:lo + MAX_BATCH], 0, 1))  # (T, n, L)
        r = rollout(params, chunk, record_cells=False)
        for i in range(chunk.shape[1]):
            ttt[lo + i] = r.ttt_veh_s[:, i].sum() / 3600.0
            dsum[lo + i] = r.density_sum_vpm[:, i].sum()
    return ttt, dsum


@dataclass(frozen=True)
class Evaluation:
    """One controller's episode totals on a scenario, and its improvement over the baselines."""

    controller: str
    ttt_veh_h: float
    density_sum: float
    """Paper eq. 8 [veh/m · steps]."""
    vehicles_left: float
    """Vehicles still in the network or queued at the origins at the horizon [veh]."""
    improvement_vs_uniform_pct: float
    improvement_vs_minimum_pct: float
    baseline: bool = False
    """One of the paper's baselines (:data:`BASELINES`)."""
    clipping: Clipping | None = None
    """How its requested headways were clipped to the links' bounds (None: not watched)."""

    @property
    def label(self) -> str:
        """The row's label: the name with the applied headway if a request was clipped
        (``"0.5 → 1 m"``), marked ``(baseline)`` for a baseline."""
        text = self.clipping.label() if self.clipping is not None else self.controller
        return f"{text} (baseline)" if self.baseline else text

    def as_json(self) -> dict[str, Any]:
        """The ``headway evaluate --json`` object (non-finite numbers become null)."""
        fields = ("controller", "label", "baseline", "ttt_veh_h", "density_sum",
                  "improvement_vs_uniform_pct", "improvement_vs_minimum_pct")
        doc = {f: getattr(self, f) for f in fields}
        doc["clipped_links"] = list(self.clipping.links_clipped) if self.clipping else []
        return json_ready(doc)


def evaluate_controllers(
    scenario_or_params: Scenario | Params, controllers: Sequence[Controller],
    with_baselines: bool = False,
) -> list[Evaluation]:
    """Simulate each controller once on the scenario and compare its TTT with the uniform and
    minimum-headway baselines (always simulated). Controllers from command-line specs:
    :func:`headway.rl.specs.controller_from_spec`.

    Args:
        with_baselines: put the two baselines first, as rows marked ``baseline`` (a given
            uniform or minimum controller is then not repeated).

    Returns:
        One row per controller, in order (after the baselines), each with its
        :class:`headway.control.clipping.Clipping`.
    """
    p = as_params(scenario_or_params)
    base = baselines(p)
    rows = []
    if with_baselines:
        requested = _baseline_rows(p)
        rows = [_row(name, base.summary(name), base, constant_clipping(name, requested[i], p),
                     baseline=True) for i, name in enumerate(BASELINES)]
        controllers = [c for c in controllers
                       if type(c) not in (UniformController, MinimumController)]
    for ctrl in controllers:
        result, clipping = simulate_with_clipping(ctrl, p, record_cells=False)
        rows.append(_row(ctrl.name, result.summary(0), base, clipping))
    return rows


def _row(name: str, s: Summary, base: Baselines, clipping: Clipping | None,
         baseline: bool = False) -> Evaluation:
    return Evaluation(
        controller=name,
        ttt_veh_h=s.ttt_veh_h,
        density_sum=s.density_sum,
        vehicles_left=s.vehicles_in_network + s.vehicles_queued,
        improvement_vs_uniform_pct=improvement_pct(s.ttt_veh_h, base.uniform.ttt_veh_h),
        improvement_vs_minimum_pct=improvement_pct(s.ttt_veh_h, base.minimum.ttt_veh_h),
        baseline=baseline, clipping=clipping,
    )


@dataclass(frozen=True)
class DaysEvaluation:
    """One controller on N days (:mod:`headway.core.arrays.days`): its totals per day and their mean
    and spread. The improvements are per day (each day's own baselines), then averaged."""

    controller: str
    label: str
    """The first day's row label (:attr:`Evaluation.label`)."""
    baseline: bool
    ttt_veh_h: np.ndarray
    """(N,) TTT on each day [veh·h]."""
    improvement_vs_uniform_pct: np.ndarray
    improvement_vs_minimum_pct: np.ndarray
    clipping: Clipping | None = None
    """The first day's clipping report whose request was clipped, if any."""

    @property
    def ttt_mean_veh_h(self) -> float:
        """Mean TTT over the days [veh·h]."""
        return float(self.ttt_veh_h.mean())

    @property
    def ttt_std_veh_h(self) -> float:
        """Sample standard deviation of the TTT over the days [veh·h] (0 for one day)."""
        return float(self.ttt_veh_h.std(ddof=1)) if self.ttt_veh_h.size > 1 else 0.0

    def as_json(self) -> dict[str, Any]:
        """JSON-ready: per-day values, means and the standard deviation."""
        return json_ready({
            "controller": self.controller, "label": self.label, "baseline": self.baseline,
            "ttt_veh_h": self.ttt_veh_h.tolist(), "ttt_veh_h_mean": self.ttt_mean_veh_h,
            "ttt_veh_h_std": self.ttt_std_veh_h,
            "improvement_vs_uniform_pct_mean": float(self.improvement_vs_uniform_pct.mean()),
            "improvement_vs_minimum_pct_mean": float(self.improvement_vs_minimum_pct.mean()),
            "clipped_links": list(self.clipping.links_clipped) if self.clipping else [],
        })


def evaluate_on_days(
    params: Params, controllers: Sequence[Controller], variation: DayVariation,
    seeds: Sequence[int],
) -> tuple[list[DaysEvaluation], list[Day]]:
    """:func:`evaluate_controllers` (with the baselines first) on each day of ``seeds``
    (:meth:`headway.core.arrays.days.DayVariation.seeded` of the nominal ``params``). An open-loop
    controller plays the same schedule every day; a closed-loop one sees each day's state.

    Returns:
        One row per controller (the two baselines first) and the days, in seed order.

    Raises:
        ValueError: no seeds.
    """
    if not seeds:
        raise ValueError("evaluate_on_days needs at least one day seed")
    days = variation.seeded(params, seeds)
    per_day = [evaluate_controllers(p, controllers, with_baselines=True) for p, _ in days]
    out = []
    for j, first in enumerate(per_day[0]):
        rows = [d[j] for d in per_day]
        clipped = next((r.clipping for r in rows
                        if r.clipping is not None and r.clipping.clipped), None)
        out.append(DaysEvaluation(
            controller=first.controller, label=first.label, baseline=first.baseline,
            ttt_veh_h=np.array([r.ttt_veh_h for r in rows]),
            improvement_vs_uniform_pct=np.array([r.improvement_vs_uniform_pct for r in rows]),
            improvement_vs_minimum_pct=np.array([r.improvement_vs_minimum_pct for r in rows]),
            clipping=clipped))
    return out, [d for _, d in days]
