"""The dynamics' batched values: :class:`State` (what evolves), :class:`StepOutput` (what one
step produced) and :class:`IntervalTotals` (sums over several steps). Leading axis B: the batch.

State, StepOutput and IntervalTotals are slotted, not frozen, dataclasses: a frozen
dataclass's constructor costs about 7x more, paid on every step at B = 1. The dynamics return
their outputs as :func:`deferred` subclasses, whose fields are made when first read. Class
axis: index 0 is autonomous vehicles (AV), index 1 human-driven vehicles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, TypeVar, cast

import numpy as np

__all__ = ["AV", "HUMAN", "STATE_FIELDS", "FloatRecord", "IntervalTotals", "Outputs", "State",
           "StepOutput", "deferred"]

class FloatRecord:
    """Mixin of a dataclass of numbers (totals, statistics): :meth:`as_dict` for JSON."""

    def as_dict(self) -> dict[str, float]:
        """Every field as a float, in field order."""
        return {f.name: float(getattr(self, f.name)) for f in fields(cast(Any, self))}


AV, HUMAN = 0, 1
STATE_FIELDS = ("vehicles", "queue", "log_share", "share", "stuck_s", "step", "demand_scale")


def _per_state_sum(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).reshape(a.shape[0], -1).sum(axis=1)


@dataclass(slots=True, eq=False)
class State:
    """Batched simulation state (leading axis B). Immutable by convention: never written to.

    Attributes:
        vehicles: (B, 2, M) vehicles per slot (cell, destination) and class [veh].
        queue: (B, 2, E) origin point queue per origin entry (OD, first link) and class [veh].
        log_share: (B, 2, P) log route shares, normalised per OD and class (eqs. 6-7).
        share: (B, 2, P) the route shares themselves, exp(log_share) as the last update
            computed them (0 below e^-300), which the demand and the node splits use: kept
            beside the log shares so that each update computes its exponentials once.
        stuck_s: (B, L) how long each link has held more than 0.5 veh without sending any [s].
        step: (B,) integer step index since the episode start.
        demand_scale: (B,) multiplier of the scenario demand [dimensionless].
    """

    vehicles: np.ndarray
    queue: np.ndarray
    log_share: np.ndarray
    share: np.ndarray
    stuck_s: np.ndarray
    step: np.ndarray
    demand_scale: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.vehicles.shape[0])

    def vehicles_in_network(self) -> np.ndarray:
        """(B,) vehicles on links [veh], summed in the same order whatever the batch size
        or memory layout (numpy's sum order follows the layout)."""
        return _per_state_sum(self.vehicles)

    def total_vehicles(self) -> np.ndarray:
        """(B,) vehicles on links plus queued [veh]."""
        return self.vehicles_in_network() + _per_state_sum(self.queue)

    def take(self, index: np.ndarray | slice) -> State:
        """The sub-batch ``index`` of this state."""
        return State(*(getattr(self, f)[index] for f in STATE_FIELDS))


@dataclass(slots=True, eq=False)
class Outputs:
    """The quantities a simulation step produces: per-state metrics of shape (B,), per-cell (B, K),
    per-link (B, L), per-destination (B, R), per-path (B, P). A :class:`StepOutput` holds one
    step's; a :class:`headway.core.simulation.dynamics.Rollout` the series of every step, with a
    leading (T,) axis.

    Vehicles, densities and the metrics ``vehicles_in_network``, ``vehicles_queued`` and
    ``ttt_veh_s`` describe the state at the END of the step (the states that TTT sums, paper
    eq. 8 sums t = 1..T); flows are those during the step; critical density and latency are
    those that set the step's flows (computed from the state at its start).
    """

    ttt_veh_s: np.ndarray
    """(B,) vehicles in the network and queued at the end of the step x dt [veh·s]."""
    density_sum_vpm: np.ndarray
    """(B,) sum over links of link density at the end of the step [veh/m] (paper eq. 8)."""
    vehicles_entered: np.ndarray
    """(B,) demand that arrived at the origins during the step [veh]."""
    vehicles_exited: np.ndarray
    """(B,) vehicles that reached their destination during the step [veh]."""
    vehicles_in_network: np.ndarray
    """(B,) vehicles on links at the end of the step [veh]."""
    vehicles_queued: np.ndarray
    """(B,) vehicles waiting at the origins at the end of the step [veh]."""
    vehicles_entered_per_destination: np.ndarray
    """(B, R) demand that arrived at the origins during the step, by destination [veh]."""
    vehicles_exited_per_destination: np.ndarray
    """(B, R) vehicles that reached each destination during the step [veh]."""
    cell_av_veh: np.ndarray
    """(B, K) AVs in the cell at the end of the step [veh]."""
    cell_human_veh: np.ndarray
    """(B, K) human-driven vehicles in the cell at the end of the step [veh]."""
    cell_density_vpm: np.ndarray
    """(B, K) density at the end of the step [veh/m]."""
    cell_critical_density_vpm: np.ndarray
    """(B, K) critical density that set the step's flows, paper eq. 1 (clamped below jam)
    [veh/m]."""
    cell_outflow_vps: np.ndarray
    """(B, K) flow leaving the cell during the step [veh/s]."""
    cell_latency_s: np.ndarray
    """(B, K) cell latency, paper eq. 4 [s]."""
    link_vehicles: np.ndarray
    """(B, 2, L) vehicles per link and class (AV, human) at the end of the step [veh]."""
    link_stuck_s: np.ndarray
    """(B, L) how long the link has held > 0.5 veh without sending any, at the end [s]."""
    path_latency_s: np.ndarray
    """(B, P) path latency, paper eq. 5 [s]."""


@dataclass(slots=True, eq=False)
class StepOutput(Outputs):
    """What one step produced (:class:`Outputs`), and the headways it applied."""

    headway_applied_m: np.ndarray
    """(B, L) AV headway actually applied after clipping [m]."""


@dataclass(slots=True, eq=False)
class IntervalTotals:
    """Sums over the steps of :func:`advance`, each (B,) unless noted."""

    ttt_veh_s: np.ndarray
    """Vehicles in the network and queued, summed over the steps x dt [veh·s]."""
    density_sum_vpm: np.ndarray
    """Paper eq. 8 over the steps: sum of link densities [veh/m · steps]."""
    vehicles_entered: np.ndarray
    """Demand that arrived at the origins during the steps [veh]."""
    vehicles_exited: np.ndarray
    """Vehicles that reached their destination during the steps [veh]."""
    vehicles_entered_per_destination: np.ndarray
    """(B, R) demand that arrived, by destination [veh]."""
    vehicles_exited_per_destination: np.ndarray
    """(B, R) vehicles that arrived, by destination [veh]."""


_Record = TypeVar("_Record")


def deferred(
    record: type[_Record], makers: dict[str, Callable[[tuple[np.ndarray, ...]], np.ndarray]],
) -> Callable[[tuple[np.ndarray, ...]], _Record]:
    """A constructor of ``record`` (a slotted dataclass of arrays) from source arrays ``src``
    whose fields are made by ``makers[name](src)`` when first read, then kept.

    Making every field of a :class:`StepOutput` (18 views of the kernel's arrays) cost about
    4 µs per call, a quarter of a ``step`` at B = 1 (CHANGELOG.md, "Outputs made when read"),
    and most callers read a few. The object is an instance of a subclass of ``record``: fields,
    assignment, ``dataclasses.replace`` and ``repr`` work as on ``record``, and a pickle or copy
    is a plain ``record`` with every field made.
    """
    names = tuple(f.name for f in fields(cast(Any, record)))
    if set(names) != set(makers):
        raise ValueError(f"makers must name exactly the fields of {record.__name__}")
    empty = [None] * len(names)

    def accessor(index: int, make: Callable[[tuple[np.ndarray, ...]], np.ndarray]) -> property:
        def get(self: Any) -> np.ndarray:
            value = self._values[index]
            if value is None:
                value = self._values[index] = make(self._src)
            return value

        def set_(self: Any, value: np.ndarray) -> None:
            self._values[index] = value

        return property(get, set_)

    def init(self: Any, *args: Any, **kwargs: Any) -> None:  # every field given, as on record
        self._src, self._values = (), empty.copy()
        cast(Any, record).__init__(self, *args, **kwargs)

    def reduce(self: Any) -> tuple[Any, tuple[np.ndarray, ...]]:
        return record, tuple(getattr(self, n) for n in names)

    def repr_(self: Any) -> str:
        return record.__qualname__ + cast(Any, record).__repr__(self)[len(type(self).__qualname__):]

    namespace: dict[str, Any] = {
        "__slots__": ("_src", "_values"), "__init__": init, "__reduce__": reduce,
        "__repr__": repr_, "__doc__": record.__doc__,
        **{name: accessor(i, makers[name]) for i, name in enumerate(names)},
    }
    cls: Any = type(f"Deferred{record.__name__}", (record,), namespace)

    def construct(src: tuple[np.ndarray, ...]) -> _Record:
        obj = cls.__new__(cls)
        obj._src, obj._values = src, empty.copy()
        return cast(_Record, obj)

    return construct
