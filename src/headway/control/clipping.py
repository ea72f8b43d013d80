"""Headways asked for outside their bounds: the dynamics clips the AV headway of a controllable
link to ``[av_headway_min_m, av_headway_max_m]`` (docs/model.md), silently. :class:`ClipMonitor`
watches what a controller asks for during a simulation, and its :class:`Clipping` report says
on how many links, during how many steps and by how much the request was clipped, and labels
the controller by what was applied (``"5 → 18 m"``), so that no table shows a headway that was
not simulated.

A learned policy's request is its action before the clip to [-1, 1], mapped linearly onto the
link's range (:attr:`headway.rl.policy.LearnedController.requested_m_`): a policy whose raw
action leaves [-1, 1] asks for a headway beyond the bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headway.control.controllers import Controller
from headway.core.arrays.params import Params
from headway.core.simulation.state import State

__all__ = ["ClipMonitor", "Clipping", "constant_clipping", "format_m"]


def format_m(values_m: np.ndarray) -> str:
    """``"18 m"`` for one distinct value, ``"18–25 m"`` for a range [m] (3 significant
    digits)."""
    lo, hi = float(np.min(values_m)), float(np.max(values_m))
    text = f"{lo:.3g}" if f"{lo:.3g}" == f"{hi:.3g}" else f"{lo:.3g}–{hi:.3g}"
    return f"{text} m"


@dataclass(frozen=True)
class Clipping:
    """How a controller's requested AV headways were clipped during one simulation.

    Attributes:
        controller: the controller's name.
        controllable_links: controllable links of the scenario.
        links_clipped: ids of the controllable links whose request was outside their bounds
            at least once.
        max_clip_m: the largest distance from a request to the bound it was clipped to [m].
        steps_clipped: steps during which at least one request was clipped.
        steps: steps simulated.
        applied_m: when every step asked for the same headways (a constant controller), the
            headways applied on the links of ``links_clipped`` [m]; else ``None``.
        side: ``"below"`` (every clipped request was under ``av_headway_min_m``), ``"above"``
            (over ``av_headway_max_m``) or ``"both"``.
        saturating: the requests are a learned policy's raw actions mapped onto the range
            (:attr:`headway.rl.policy.LearnedController.requested_m_`): a policy that sits
            at a bound asks for a little beyond it (its action past -1 or 1), which SB3 and
            the dynamics clip; reported as a ``note:``, not a warning.
    """

    controller: str
    controllable_links: int
    links_clipped: tuple[str, ...]
    max_clip_m: float
    steps_clipped: int
    steps: int
    applied_m: tuple[float, ...] | None
    side: str = "both"
    saturating: bool = False

    @property
    def clipped(self) -> bool:
        """Whether any request was clipped."""
        return bool(self.links_clipped)

    def label(self) -> str:
        """The controller's name, with the applied headway when a request was clipped:
        ``"5 → 18 m"`` (constant), ``"model.zip (clipped)"`` (varying over time)."""
        if not self.clipped:
            return self.controller
        n = len(self.links_clipped)
        where = "" if n == self.controllable_links else (
            f" on link{'s' if n > 1 else ''} {_ids(self.links_clipped, 3)}")
        if self.applied_m is not None:
            return f"{self.controller} → {format_m(np.asarray(self.applied_m))}{where}"
        return f"{self.controller} (clipped{where})"

    def warning(self) -> str:
        """One line for stderr (empty when nothing was clipped): ``warning: ...``, or for a
        learned policy at a bound (:attr:`saturating`) ``note: ...``."""
        if not self.clipped:
            return ""
        where = (f"on {len(self.links_clipped)} of {self.controllable_links} controllable "
                 f"link(s) ({_ids(self.links_clipped)})")
        if self.saturating:
            bound = {"below": "its minimum AV headway (av_headway_min_m)",
                     "above": "its maximum AV headway (av_headway_max_m)"}.get(
                         self.side, "the bounds of the AV headway")
            when = ("at every step" if self.steps_clipped == self.steps
                    else f"during {self.steps_clipped} of {self.steps} steps")
            return (f"note: {self.controller}: the policy sits at {bound} {where} {when}: its "
                    f"action lies beyond [-1, 1] (by up to {self.max_clip_m:.3g} m in headway) "
                    "and the bound is applied")
        if self.applied_m is not None:
            return (f"warning: {self.controller}: AV headway outside [av_headway_min_m, "
                    f"av_headway_max_m] {where}; clipped by up to {self.max_clip_m:.3g} m, "
                    f"applied {format_m(np.asarray(self.applied_m))}")
        return (f"warning: {self.controller}: AV headway outside [av_headway_min_m, "
                f"av_headway_max_m] {where} during {self.steps_clipped} of {self.steps} steps; "
                f"clipped by up to {self.max_clip_m:.3g} m")


def constant_clipping(name: str, row_m: np.ndarray, params: Params) -> Clipping:
    """The :class:`Clipping` of an (L,) headway row held for the whole horizon [m] (e.g. a
    baseline simulated as a schedule), without simulating it."""
    row = np.asarray(row_m, dtype=float)
    monitor = ClipMonitor(_Row(name, row))
    monitor.reset(params)
    return monitor.report_of(row[None], params.horizon_steps)


def _ids(ids: tuple[str, ...], shown: int = 5) -> str:
    text = ", ".join(ids[:shown])
    return text + (f", ... {len(ids) - shown} more" if len(ids) > shown else "")


class ClipMonitor:
    """A controller that passes ``controller``'s headways on unchanged and records where they
    lie outside the bounds of the controllable links (:meth:`report`). Use it in its place::

        monitor = ClipMonitor(ctrl)
        result = simulate(monitor, params)
        print(monitor.report().warning())
    """

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.name = controller.name

    def reset(self, params: Params, batch_size: int = 1) -> None:
        self.controller.reset(params, batch_size)
        net = params.network
        self._ctrl = np.flatnonzero(net.link_controllable)
        self._lo = net.link_av_headway_min_m[self._ctrl]
        self._hi = net.link_av_headway_max_m[self._ctrl]
        self._ids = net.link_ids
        self._clipped = np.zeros(self._ctrl.size, dtype=bool)
        self._below = False
        self._above = False
        self._saturating = False
        self._max_clip_m = 0.0
        self._steps_clipped = 0
        self._steps = 0
        self._first: np.ndarray | None = None
        self._constant = True
        self._horizon_steps = params.horizon_steps

    def constant_headway_m(self) -> np.ndarray | None:
        """The wrapped controller's constant headways (``constant_headway_m``), recorded as held
        for the whole horizon; None if it has none (then it runs step by step)."""
        constant = getattr(self.controller, "constant_headway_m", None)
        headway = constant() if constant is not None else None
        if headway is not None:
            self._record(np.asarray(headway, dtype=float), self._horizon_steps)
        return headway

    def headway_m(self, state: State, step: int) -> np.ndarray:
        headway = self.controller.headway_m(state, step)
        requested = getattr(self.controller, "requested_m_", None)
        req = np.asarray(headway if requested is None else requested, dtype=float)
        self._saturating = requested is not None
        self._record(np.broadcast_to(req, headway.shape))
        return headway

    def _record(self, requested_m: np.ndarray, steps: int = 1) -> None:
        """Fold a (B, L) request held for ``steps`` steps into the counters."""
        req = requested_m[:, self._ctrl]
        clip = np.maximum(np.maximum(self._lo - req, req - self._hi), 0.0)  # (B, n)
        outside = clip > 0.0
        self._steps += steps
        if outside.any():
            self._below |= bool((req < self._lo).any())
            self._above |= bool((req > self._hi).any())
            self._clipped |= outside.any(axis=0)
            self._max_clip_m = max(self._max_clip_m, float(clip.max()))
            self._steps_clipped += steps
        if self._first is None:
            self._first = req.copy()
        elif self._constant and not np.array_equal(req, self._first):
            self._constant = False

    def report_of(self, requested_m: np.ndarray, steps: int) -> Clipping:
        """The report of a (B, L) request held for ``steps`` steps (after :meth:`reset`)."""
        self._record(requested_m, steps)
        return self.report()

    def __call__(self, state: State, step: int) -> np.ndarray:
        return self.headway_m(state, step)

    def report(self) -> Clipping:
        """What was clipped since the last :meth:`reset`."""
        applied = None
        if self._constant and self._first is not None and np.all(self._first == self._first[0]):
            row = np.clip(self._first[0], self._lo, self._hi)[self._clipped]
            applied = tuple(float(v) for v in row)
        return Clipping(
            controller=self.name, controllable_links=int(self._ctrl.size),
            links_clipped=tuple(self._ids[i] for i in self._ctrl[self._clipped]),
            max_clip_m=self._max_clip_m, steps_clipped=self._steps_clipped, steps=self._steps,
            applied_m=applied,
            side="both" if self._below == self._above else ("below" if self._below else "above"),
            saturating=self._saturating,
        )


class _Row:
    """A fixed (L,) headway row as the minimal controller :class:`ClipMonitor` wraps."""

    def __init__(self, name: str, row_m: np.ndarray) -> None:
        self.name = name
        self.row_m = row_m

    def reset(self, params: Params, batch_size: int = 1) -> None:
        pass

    def headway_m(self, state: State, step: int) -> np.ndarray:
        return np.broadcast_to(self.row_m, (state.batch_size, self.row_m.size)).copy()

    def __call__(self, state: State, step: int) -> np.ndarray:
        return self.headway_m(state, step)
