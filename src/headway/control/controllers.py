"""Controllers of the AV headway: one interface, :class:`Controller`.

Every controller implements ``reset(params, batch_size)`` before an episode, then
``headway_m(state, step) -> (B, L)`` AV headways [m] per step. A controller is also callable as
``controller(state, step)``, so it is the feedback callable that
:func:`headway.core.simulation.dynamics.rollout` accepts::

    ctrl = MinimumController()
    result = simulate(ctrl, params)          # resets, then rollout(params, ctrl, state)

Here: :class:`UniformController` (AV = human headway, the paper's baseline 1),
:class:`MinimumController` (``av_headway_min_m``, baseline 2), :class:`MaximumController`,
:class:`ConstantController` (one headway, or one per link), :class:`ScheduleController` (an
open-loop schedule, array or ``step,link,av_headway_m`` CSV) and :class:`FeedbackController`
(a per-link rule: shorter AV headways as the link's density nears critical). A learned policy is
:class:`headway.rl.policy.LearnedController`; :func:`headway.rl.specs.controller_from_spec`
parses the command-line specs of all of them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from headway.core.arrays.params import Params
from headway.core.simulation.schedule import read_schedule_csv
from headway.core.simulation.series import link_vehicles
from headway.core.simulation.state import State

__all__ = [
    "BaseController",
    "FEEDBACK_GAIN",
    "FEEDBACK_THRESHOLD",
    "ConstantController",
    "Controller",
    "FeedbackController",
    "MaximumController",
    "MinimumController",
    "ScheduleController",
    "UniformController",
]


@runtime_checkable
class Controller(Protocol):
    """What every controller implements. Use it as ``rollout``'s callable after ``reset``."""

    name: str

    def reset(self, params: Params, batch_size: int = 1) -> None:
        """Prepare an episode of ``batch_size`` parallel states of the scenario ``params``."""
        ...

    def headway_m(self, state: State, step: int) -> np.ndarray:
        """(B, L) AV headway per link [m] to apply during ``step`` (0-based)."""
        ...

    def __call__(self, state: State, step: int) -> np.ndarray:
        """Same as :meth:`headway_m` (the ``rollout`` callable signature)."""
        ...


class BaseController:
    """Shared plumbing: ``reset`` stores ``params_`` and ``batch_size_``; ``__call__`` delegates.

    Subclasses implement :meth:`headway_m` and may extend :meth:`reset` (call ``super()``).
    Returned arrays are new, C-contiguous, float64, shape (B, L) with B = ``state.batch_size``.
    Non-controllable links may hold any value: the dynamics uses the human headway there.
    """

    name: str = "controller"

    def reset(self, params: Params, batch_size: int = 1) -> None:
        if not isinstance(params, Params):
            raise TypeError(f"reset needs dynamics Params, got {type(params).__name__}")
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.params_ = params
        self.batch_size_ = int(batch_size)

    def headway_m(self, state: State, step: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, state: State, step: int) -> np.ndarray:
        return self.headway_m(state, step)

    def constant_headway_m(self) -> np.ndarray | None:
        """The (B, L) headways [m] this controller returns at every step whatever the state
        (after :meth:`reset`), or None when they depend on the state or the step. A constant
        controller then runs as one open-loop schedule (a few kernel calls, not one per step)."""
        return None

    def _params(self) -> Params:
        p = getattr(self, "params_", None)
        if p is None:
            raise RuntimeError(f"{type(self).__name__}: call reset(params, batch_size) first")
        return p

    @staticmethod
    def _tile(row_m: np.ndarray, batch_size: int) -> np.ndarray:
        return np.ascontiguousarray(np.broadcast_to(row_m, (batch_size, row_m.shape[-1])),
                                    dtype=float)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class _FixedRowController(BaseController):
    """A controller whose headway is one fixed (L,) row computed at reset."""

    def _row(self, params: Params) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self, params: Params, batch_size: int = 1) -> None:
        super().reset(params, batch_size)
        self.row_m_ = np.asarray(self._row(params), dtype=float).copy()

    def headway_m(self, state: State, step: int) -> np.ndarray:
        self._params()
        return self._tile(self.row_m_, state.batch_size)

    def constant_headway_m(self) -> np.ndarray | None:
        self._params()
        return self._tile(self.row_m_, self.batch_size_)


class UniformController(_FixedRowController):
    """Paper baseline 1: the AV headway equals the human headway on every link [m]."""

    name = "uniform"

    def _row(self, params: Params) -> np.ndarray:
        return params.network.link_human_headway_m


class MinimumController(_FixedRowController):
    """Paper baseline 2: every controllable link at its minimum AV headway ``av_headway_min_m``."""

    name = "minimum"

    def _row(self, params: Params) -> np.ndarray:
        return params.network.link_av_headway_min_m


class MaximumController(_FixedRowController):
    """Every controllable link at its maximum AV headway ``av_headway_max_m`` [m]."""

    name = "maximum"

    def _row(self, params: Params) -> np.ndarray:
        return params.network.link_av_headway_max_m


class ConstantController(_FixedRowController):
    """A constant AV headway: one value for all links, one per link, or values for named links
    (the others keep the human headway, as under the uniform baseline) [m].

    Values outside a link's ``[av_headway_min_m, av_headway_max_m]`` are clipped by the dynamics.

    Args:
        headway_m: a positive scalar, an (L,) array in the scenario's link order, or a mapping
            link id -> headway [m].
        name: label for tables; default ``constant:<values>``.
    """

    def __init__(self, headway_m: float | Sequence[float] | np.ndarray | Mapping[str, float],
                 name: str | None = None) -> None:
        self.by_link_m: dict[str, float] | None = None
        if isinstance(headway_m, Mapping):
            self.by_link_m = {str(k): float(v) for k, v in headway_m.items()}
            h = np.array(list(self.by_link_m.values()), dtype=float)
        else:
            h = np.atleast_1d(np.asarray(headway_m, dtype=float))
        if h.ndim != 1 or h.size == 0:
            raise ValueError(f"constant headway must be a scalar or a 1-D array, got shape {h.shape}")
        if not np.all(np.isfinite(h)) or np.any(h <= 0):
            raise ValueError(f"constant headway must be positive and finite [m], got {h.tolist()}")
        self.headway_values_m = h
        default = ",".join(f"{k}={v:g}" for k, v in self.by_link_m.items()) if (
            self.by_link_m is not None) else ",".join(f"{v:g}" for v in h)
        self.name = name if name is not None else "constant:" + default

    def _row(self, params: Params) -> np.ndarray:
        net = params.network
        L = net.num_links
        h = self.headway_values_m
        if self.by_link_m is not None:
            index = {lid: i for i, lid in enumerate(net.link_ids)}
            unknown = [lid for lid in self.by_link_m if lid not in index]
            if unknown:
                raise ValueError(f"{self.name}: unknown link {unknown[0]!r} (links: "
                                 f"{', '.join(net.link_ids[:20])}{', ...' if L > 20 else ''})")
            row = np.array(net.link_human_headway_m, dtype=float)
            for lid, value in self.by_link_m.items():
                row[index[lid]] = value
            return row
        if h.size == 1:
            return np.full(L, float(h[0]))
        if h.size != L:
            raise ValueError(f"{self.name}: {h.size} headways given for a network of {L} links")
        return h


class ScheduleController(BaseController):
    """An open-loop schedule: a (T, L) array of AV headways per step [m], or a schedule CSV.

    The CSV (``step,link,av_headway_m``, see :mod:`headway.core.simulation.schedule`) is read at
    :meth:`reset`, when the scenario is known. Past the schedule's last row the last row is held.

    Args:
        schedule: (T, L) array [m] with T = the scenario's horizon, or a CSV path.
        name: label for tables; default the file name, or ``schedule``.
    """

    def __init__(self, schedule: np.ndarray | str | Path, name: str | None = None) -> None:
        self.path: Path | None
        self.schedule_m: np.ndarray | None
        if isinstance(schedule, str | Path):
            self.path = Path(schedule)
            self.schedule_m = None
            default = str(schedule)
        else:
            arr = np.asarray(schedule, dtype=float)
            if arr.ndim != 2 or arr.shape[0] == 0:
                raise ValueError(f"a schedule must have shape (T, L), got {arr.shape}")
            if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                raise ValueError("a schedule must hold positive, finite headways [m]")
            self.path = None
            self.schedule_m = arr.copy()
            default = "schedule"
        self.name = name if name is not None else default

    def reset(self, params: Params, batch_size: int = 1) -> None:
        super().reset(params, batch_size)
        if self.path is not None:
            sched = read_schedule_csv(self.path, params)
        else:
            assert self.schedule_m is not None  # one of the two is set by the constructor
            sched = self.schedule_m
        T, L = params.horizon_steps, params.network.num_links
        if sched.shape != (T, L):
            raise ValueError(f"{self.name}: schedule has shape {sched.shape}; the scenario needs "
                             f"(T={T}, L={L})")
        self.schedule_m_ = np.ascontiguousarray(sched, dtype=float)

    def headway_m(self, state: State, step: int) -> np.ndarray:
        self._params()
        k = min(max(int(step), 0), self.schedule_m_.shape[0] - 1)
        return self._tile(self.schedule_m_[k], state.batch_size)



#: Default gain K and activation threshold r0 of :class:`FeedbackController`, tuned once on the
#: paper networks (``benchmarks/tune_feedback.py``; docs/control-agents.md records the result).
FEEDBACK_GAIN = 0.5
FEEDBACK_THRESHOLD = 0.5


class FeedbackController(BaseController):
    """A per-link feedback rule: the AV headway shortens from the human headway toward the
    minimum as the link's density approaches critical.

    On every controllable link l, at every decision step (each ``control_interval_steps``
    steps, held in between, as a learned policy acts)::

        r_l = n_l / n_c^h,l                 n_l = (N^a_l + N^h_l) / d_l,  n_c^h,l = b_l / β^h_l
        β_l = clip(β^h_l − K (β^h_l − β_min,l) (r_l − r0) / (1 − r0),  β_min,l,  β^h_l)   [m]

    ``n_c^h`` is the critical density of paper eq. 1 with every vehicle at the human headway
    (the uniform baseline's capacity, independent of the AV share), so below ``r0`` of it the
    AVs keep the human headway (the uniform baseline), and at K = 1 they reach the minimum
    headway when the link is at that critical density. K = 0 is the uniform baseline; a large
    K approaches bang-bang switching to the minimum headway once ``r0`` is passed.

    Args:
        gain: K >= 0 [-].
        threshold: r0 in [0, 1) [-].
        name: label for tables; default ``feedback`` (with the settings if not the defaults).
    """

    def __init__(self, gain: float = FEEDBACK_GAIN, threshold: float = FEEDBACK_THRESHOLD,
                 name: str | None = None) -> None:
        if not (isinstance(gain, int | float) and np.isfinite(gain) and gain >= 0):
            raise ValueError(f"feedback gain must be a finite number >= 0, got {gain!r}")
        if not (isinstance(threshold, int | float) and 0.0 <= threshold < 1.0):
            raise ValueError(f"feedback threshold must be in [0, 1), got {threshold!r}")
        self.gain = float(gain)
        self.threshold = float(threshold)
        default = (gain, threshold) == (FEEDBACK_GAIN, FEEDBACK_THRESHOLD)
        self.name = name if name is not None else (
            "feedback" if default else f"feedback:{self.gain:g},{self.threshold:g}")

    def reset(self, params: Params, batch_size: int = 1) -> None:
        super().reset(params, batch_size)
        net = params.network
        self.critical_vpm_ = net.link_lanes / net.link_human_headway_m
        self.human_m_ = np.asarray(net.link_human_headway_m, dtype=float)
        self.min_m_ = np.asarray(net.link_av_headway_min_m, dtype=float)
        self.held_m_: np.ndarray | None = None

    def rule_m(self, density_ratio: np.ndarray) -> np.ndarray:
        """(B, L) AV headway [m] of the rule for (B, L) ratios ``r = n / n_c^h`` (class doc)."""
        h, lo = self.human_m_, self.min_m_
        drop = self.gain * (h - lo) * (density_ratio - self.threshold) / (1.0 - self.threshold)
        return np.clip(h - drop, np.minimum(lo, h), np.maximum(lo, h))

    def headway_m(self, state: State, step: int) -> np.ndarray:
        p = self._params()
        held = self.held_m_
        if held is None or held.shape[0] != state.batch_size or \
                int(step) % p.control_interval_steps == 0:
            density = link_vehicles(state, p).sum(axis=1) / p.network.link_length_m
            held = np.ascontiguousarray(self.rule_m(density / self.critical_vpm_))
            self.held_m_ = held
        return held.copy()
