"""``headway import ... --demand-scale auto``: the largest demand scale at which the imported
network is congested but not gridlocked under the uniform headway (``docs/networks.md``,
"Demand that fits the dynamic model").

A trip table made for a static assignment often asks more of a network than a dynamic model can
carry in its horizon (the built-in ``siouxfalls`` runs at 0.38 of its file). The search runs the
imported scenario with every AV at the human headway (``uniform``) and several demand scales at
once, one batch member each (``initial_state(..., demand_scale=...)``, a batched rollout), and calls
a scale *feasible* when the share of the vehicles that entered and arrive within the horizon is at
least ``completed`` times the share at free flow (scale ``base`` x 1e-3, run as an extra batch
member of the first rollout: a trip that starts late in the loading window may not arrive by the
horizon even on empty roads) and no link is gridlocked
(:func:`headway.core.simulation.trips.gridlock_report`). It brackets the largest feasible scale by
steps of 4x from the file's demand, then narrows the bracket with ``batch`` geometric points per
rollout until its ends differ by less than ``tolerance``; the result is the bracket's feasible end,
rounded down to three significant digits.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from headway.core.arrays.params import Params, make_params
from headway.core.scenarios.parse import load_scenario
from headway.core.simulation.dynamics import initial_state, rollout
from headway.core.simulation.trips import gridlock_report
from headway.networks.build import ImportResult, write_scenario_dir

__all__ = ["AutoScale", "ScaleTrial", "find_demand_scale", "with_auto_scale"]

#: Default share of the entered vehicles that must arrive within the horizon [0-1].
COMPLETED = 0.99
#: Default relative width of the final bracket [dimensionless].
TOLERANCE = 0.05
#: Bracketing step [dimensionless].
_STEP = 4.0
#: Factor on the starting scale of the free-flow reference run.
_FREE_FLOW = 1e-3
#: Largest and smallest factor on the file's demand the search tries.
_MAX_FACTOR, _MIN_FACTOR = 1e6, 1e-6


@dataclass(frozen=True)
class ScaleTrial:
    """One demand scale simulated under the uniform headway."""

    scale: float
    """Factor on the file's demand [dimensionless]."""
    completed_share: float
    """Vehicles arrived / vehicles entered within the horizon [0-1]."""
    gridlocked_links: int
    """Links stuck for the gridlock threshold at the end."""
    time_per_vehicle_s: float
    """Total travel time / vehicles entered [s]."""

    def feasible(self, completed: float, reference: float = 1.0) -> bool:
        """At least ``completed`` x ``reference`` arrived and nothing gridlocked."""
        return self.completed_share >= completed * reference and self.gridlocked_links == 0


@dataclass(frozen=True)
class AutoScale:
    """The scale found and how."""

    scale: float
    """The largest feasible scale found [dimensionless], 0 when none is."""
    completed: float
    """The criterion's share [0-1]."""
    trials: tuple[ScaleTrial, ...]
    """Every scale simulated, in order."""
    rollouts: int
    """Batched rollouts run."""
    reference_share: float = 1.0
    """Share of the vehicles that arrive at free flow (scale x 1e-3) [0-1]."""

    def feasible(self, trial: ScaleTrial) -> bool:
        """Whether ``trial`` meets this search's criterion."""
        return trial.feasible(self.completed, self.reference_share)

    def best(self) -> ScaleTrial | None:
        """The trial at :attr:`scale`."""
        return next((t for t in self.trials if t.scale == self.scale), None)

    def note(self) -> str:
        """One line for the import report and the scenario's header comment."""
        best = self.best()
        free = min(self.trials, key=lambda t: t.scale)
        crit = (f"the largest scale at which >= {self.completed:.1%} of the vehicles arrive "
                "within the horizon with no gridlocked link, every AV at the human headway")
        if self.reference_share < 1.0 - 1e-9:
            crit += (f" ({self.completed:.1%} of the {self.reference_share:.2%} that arrive at "
                     "free flow)")
        if best is None:
            return f"demand_scale auto: no scale down to {free.scale:g} meets {crit}"
        congestion = (f", {best.time_per_vehicle_s / free.time_per_vehicle_s:.2f} x the time "
                      f"per vehicle at scale {free.scale:.3g}") if free.time_per_vehicle_s > 0 else ""
        return (f"demand_scale = {self.scale:.4g} found by --demand-scale auto: {crit} (bisection "
                f"over {len(self.trials)} scales in {self.rollouts} batched rollouts; "
                f"{best.completed_share:.2%} arrived{congestion})")


def _trials(params: Params, scales: list[float], base: float) -> list[ScaleTrial]:
    state = initial_state(params, len(scales), demand_scale=np.array(scales) / base)
    r = rollout(params, np.asarray(params.network.link_human_headway_m), state=state,
                record_cells=False)
    out = []
    for i, s in enumerate(scales):
        summ = r.summary(i)
        entered = summ.vehicles_entered
        share = summ.vehicles_exited / entered if entered > 0 else 1.0
        out.append(ScaleTrial(s, share, gridlock_report(r, index=i).count,
                              3600.0 * summ.ttt_veh_h / entered if entered > 0 else 0.0))
    return out


def find_demand_scale(
    result: ImportResult, completed: float = COMPLETED, batch: int = 4,
    tolerance: float = TOLERANCE, progress: Callable[[str], None] | None = None,
) -> AutoScale:
    """The largest feasible demand scale of ``result`` (module docstring); scales are factors
    on the file's demand (the import's own ``demand_scale`` is the starting point)."""
    if not 0.0 < completed <= 1.0:
        raise ValueError(f"completed: must be in (0, 1], got {completed!r}")
    if batch < 1 or tolerance <= 0:
        raise ValueError("batch must be >= 1 and tolerance > 0")
    base = result.options.demand_scale
    with tempfile.TemporaryDirectory() as tmp:
        write_scenario_dir(result, Path(tmp) / "s")
        params = make_params(load_scenario(Path(tmp) / "s" / "scenario.toml"))
    trials: list[ScaleTrial] = []
    rollouts = 0

    def run(scales: list[float]) -> list[ScaleTrial]:
        nonlocal rollouts
        t0 = time.perf_counter()
        got = _trials(params, scales, base)
        rollouts += 1
        trials.extend(got)
        if progress is not None:
            progress(f"auto scale: rollout {rollouts}: " + ", ".join(
                f"{t.scale:.4g} -> {t.completed_share:.1%}"
                + (f" ({t.gridlocked_links} gridlocked)" if t.gridlocked_links else "")
                for t in got) + f" ({time.perf_counter() - t0:.1f} s)")
        return got

    lo, hi = 0.0, math.inf  # feasible, infeasible
    exponents = list(range(-(batch // 2), batch - batch // 2))
    reference = -1.0
    while hi == math.inf or lo == 0.0:
        scales = [base * _STEP ** k for k in exponents]
        if reference < 0:
            free, *got = run([base * _FREE_FLOW, *scales])
            reference = free.completed_share
        else:
            got = run(scales)
        ok = [t.scale for t in got if t.feasible(completed, reference)]
        bad = [t.scale for t in got if not t.feasible(completed, reference)]
        if ok:
            lo = max(lo, max(ok))
        if bad:
            hi = min(hi, min(s for s in bad if s > lo) if any(s > lo for s in bad) else hi)
        if hi < math.inf and lo > 0.0:
            break
        step = batch if not bad else -batch
        exponents = [k + step for k in exponents]
        if not _MIN_FACTOR <= _STEP ** exponents[0] <= _MAX_FACTOR:
            break
    if lo == 0.0:
        return AutoScale(0.0, completed, tuple(trials), rollouts, reference)
    while hi < math.inf and hi / lo > 1.0 + tolerance:
        ratio = hi / lo
        scales = [lo * ratio ** ((k + 1) / (batch + 1)) for k in range(batch)]
        got = run(scales)
        for t in got:
            if t.feasible(completed, reference):
                lo = max(lo, t.scale)
            elif t.scale > lo:
                hi = min(hi, t.scale)
    shown = _round_down(lo)
    trials = [replace(t, scale=shown) if t.scale == lo else t for t in trials]
    return AutoScale(shown, completed, tuple(trials), rollouts, reference)


def _round_down(x: float) -> float:
    """``x`` rounded down to three significant digits (a scale a person can read; below the
    feasible end of the bracket, so still feasible up to the rounding)."""
    unit = 10.0 ** (math.floor(math.log10(x)) - 2)
    return math.floor(x / unit + 1e-9) * unit


def with_auto_scale(convert: Callable[[float], ImportResult], first: ImportResult,
                    completed: float = COMPLETED,
                    progress: Callable[[str], None] | None = None) -> tuple[ImportResult, AutoScale]:
    """``first`` (imported at its options' scale) re-imported by ``convert(scale)`` at the scale
    :func:`find_demand_scale` finds, with the search's note added to its notes."""
    found = find_demand_scale(first, completed=completed, progress=progress)
    if found.scale == 0.0:
        return replace(first, notes=(*first.notes, found.note())), found
    again = convert(found.scale)
    return replace(again, notes=(*again.notes, found.note())), found
