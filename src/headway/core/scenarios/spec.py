"""The scenario's parts as plain frozen data: simulation settings, route choice, nodes, links,
demand; and :class:`ScenarioError`, the one error a bad scenario raises.

All quantities are SI: metres, seconds, vehicles. The file schema is in ``docs/scenarios.md``;
:mod:`headway.core.scenarios.parse` reads it, :mod:`headway.core.scenarios.validate` checks the
physics, :class:`headway.core.scenarios.scenario.Scenario` holds a validated whole.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

__all__ = [
    "CAPACITY_MODELS",
    "CRITICAL_DENSITY_MARGIN",
    "CapacityModel",
    "DemandSpec",
    "LinkModel",
    "LinkSpec",
    "NodeSpec",
    "RouteChoiceSpec",
    "ScenarioError",
    "ScenarioFields",
    "SimulationSpec",
    "unknown_name_reason",
]

LinkModel = Literal["paper", "ctm"]
#: A link's critical density: ``"mixed"`` paper eq. 1, ``"platoon"`` its platooning variant
#: (an AV keeps its headway only behind an AV; docs/model.md, docs/capacity.md).
CapacityModel = Literal["mixed", "platoon"]
CAPACITY_MODELS: tuple[CapacityModel, ...] = ("mixed", "platoon")

#: Margin below jam density at which the critical density is clamped [fraction of jam]: at
#: n_c = jam the congested branch of eq. 3 has no slope (docs/model.md).
CRITICAL_DENSITY_MARGIN = 1e-3


class ScenarioError(ValueError):
    """A scenario that cannot be used, with the file, the field and the reason."""

    def __init__(self, source: str, field_name: str, reason: str) -> None:
        self.source = source
        self.field_name = field_name
        self.reason = reason
        super().__init__(f"{source}: {field_name}: {reason}")


def unknown_name_reason(name: str, known: Iterable[str], what: str = "field") -> str:
    """The reason of an unknown field or column: the closest known name (``unknown field
    (did you mean 'length_m'?)``), or the known names when none is close."""
    names = sorted(known)
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    if close:
        return f"unknown {what} (did you mean {close[0]!r}?)"
    return f"unknown {what} (known: {', '.join(names)})"


@dataclass(frozen=True)
class SimulationSpec:
    """Time discretisation and the link model.

    Attributes:
        dt_s: simulation time step [s].
        horizon_steps: number of steps in an episode [steps].
        control_interval_steps: steps between two headway decisions [steps].
        link_model: ``"paper"`` (one cell per link, the paper's eq. 3 outflow) or ``"ctm"``
            (Daganzo's cell transmission model, any number of cells per link).
        max_latency_factor: link latency is capped at this multiple of its free-flow time
            [dimensionless], since eq. 4 diverges as the flow goes to zero at jam density.
    """

    dt_s: float = 1.0
    horizon_steps: int = 200
    control_interval_steps: int = 10
    link_model: LinkModel = "paper"
    max_latency_factor: float = 100.0


@dataclass(frozen=True)
class RouteChoiceSpec:
    """Rationality of the exponential-weights route choice (paper eqs. 6-7).

    Attributes:
        mu_human: rationality of human drivers, mu^h [1/s]; multiplies a path latency [s].
        mu_av: rationality of autonomous vehicles, mu^a [1/s].
        max_paths_per_od: with ``paths = "auto"``, the this-many shortest loopless paths by
            free-flow time (all of them when there are fewer).
        update_interval_steps: the route shares are updated at the end of every this-many
            steps [steps], with the exponent taken this many times (eqs. 6-7 applied k steps at
            once); 1 (the default) is the paper's update every step.
    """

    mu_human: float = 0.1
    mu_av: float = 0.1
    max_paths_per_od: int = 8
    update_interval_steps: int = 1


@dataclass(frozen=True)
class NodeSpec:
    """A network node; ``x_m``, ``y_m`` [m] only place it in drawings. ``through = False`` marks a
    zone (centroid) node: paths may start or end there but not pass through it."""

    id: str
    x_m: float | None = None
    y_m: float | None = None
    through: bool = True


@dataclass(frozen=True)
class LinkSpec:
    """One directed road segment.

    Attributes:
        id: link identifier, unique in the scenario.
        from_node, to_node: node ids.
        length_m: length d_l [m].
        lanes: number of lanes b_l [lanes]; may be fractional in theory, must be > 0.
        free_flow_speed_mps: free-flow speed v_l [m/s].
        jam_density_vpm: jam density of the whole link (all lanes) [veh/m].
        human_headway_m: human space headway beta^h_l [m].
        av_headway_min_m, av_headway_max_m: bounds of the AV headway control beta^a_l [m].
        controllable: whether a controller may change this link's AV headway.
        cells: number of CTM cells (1 for the paper model).
        initial_av, initial_human: vehicles on the link at time 0 [veh].
        capacity_model: the critical density: ``"mixed"`` (paper eq. 1, the default) or
            ``"platoon"`` (``b / (alpha^2 beta^a + (1 - alpha^2) beta^h)``, an AV keeps
            beta^a only behind an AV: cooperative AVs, docs/capacity.md).
    """

    id: str
    from_node: str
    to_node: str
    length_m: float
    lanes: float
    free_flow_speed_mps: float
    jam_density_vpm: float
    human_headway_m: float
    av_headway_min_m: float
    av_headway_max_m: float
    controllable: bool = True
    cells: int = 1
    initial_av: float = 0.0
    initial_human: float = 0.0
    capacity_model: CapacityModel = "mixed"

    @property
    def max_critical_density_vpm(self) -> float:
        """Largest critical density the link can reach: all AVs at the minimum headway [veh/m]
        (under either capacity model: both are eq. 1's at alpha = 0 and alpha = 1)."""
        return self.lanes / min(self.av_headway_min_m, self.human_headway_m)


@dataclass(frozen=True)
class DemandSpec:
    """Demand of one OD pair.

    Attributes:
        origin, destination: node ids.
        av_share: fraction alpha_w of the demand that is autonomous [0-1].
        times_s: breakpoints of the piecewise-linear demand profile [s], increasing.
        rates_vps: demand at each breakpoint [veh/s]; constant beyond the last breakpoint.
        paths: ``None`` for automatic enumeration, else explicit paths as lists of link ids.
    """

    origin: str
    destination: str
    av_share: float
    times_s: tuple[float, ...]
    rates_vps: tuple[float, ...]
    paths: tuple[tuple[str, ...], ...] | None = None

    def rate_vps(self, time_s: float) -> float:
        """Demand at ``time_s`` [veh/s]: linear between breakpoints, held outside them, and
        right-continuous where a time repeats (a step: ``times_s = [0, 3600, 3600]``,
        ``rates_vps = [r, r, 0]`` is ``r`` on [0, 3600) and 0 from 3600 s on), so a window
        releases exactly its rate times its length."""
        times, rates = self.times_s, self.rates_vps
        if time_s < times[0]:
            return rates[0]
        # The last breakpoint at or before time_s; past it the profile interpolates towards the
        # next one (strictly later, so the span is positive).
        i = len(times) - 1
        while times[i] > time_s:
            i -= 1
        if i == len(times) - 1:
            return rates[-1]
        frac = (time_s - times[i]) / (times[i + 1] - times[i])
        return rates[i] + frac * (rates[i + 1] - rates[i])


class ScenarioFields(Protocol):
    """What validation and path enumeration read from a scenario (a
    :class:`headway.core.scenarios.scenario.Scenario` has these fields)."""

    @property
    def source(self) -> str: ...
    @property
    def simulation(self) -> SimulationSpec: ...
    @property
    def route_choice(self) -> RouteChoiceSpec: ...
    @property
    def nodes(self) -> Sequence[NodeSpec]: ...
    @property
    def links(self) -> Sequence[LinkSpec]: ...
    @property
    def demand(self) -> Sequence[DemandSpec]: ...
