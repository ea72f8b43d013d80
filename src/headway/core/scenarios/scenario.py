"""A complete scenario: the parts of :mod:`headway.core.scenarios.spec`, validated on construction,
with the path set of every OD pair (enumerated once, by the validation).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from headway.core.scenarios.paths import PathTable
from headway.core.scenarios.spec import (
    DemandSpec,
    LinkSpec,
    NodeSpec,
    RouteChoiceSpec,
    SimulationSpec,
)
from headway.core.scenarios.validate import validate

__all__ = ["Scenario"]


@dataclass(frozen=True)
class Scenario:
    """A complete, validated scenario. Build it with :func:`headway.load_scenario` or
    :func:`headway.core.scenarios.parse.parse_scenario`; constructing one directly validates it too.

    Raises:
        ScenarioError: from the constructor, naming ``source``, the field and the reason.
    """

    name: str
    description: str
    simulation: SimulationSpec
    route_choice: RouteChoiceSpec
    nodes: tuple[NodeSpec, ...]
    links: tuple[LinkSpec, ...]
    demand: tuple[DemandSpec, ...]
    source: str = "<memory>"
    link_index: dict[str, int] = field(init=False, compare=False, repr=False)
    """Link id -> position in ``links``."""
    paths: PathTable = field(init=False, compare=False, repr=False)
    """The path set of every OD pair, in ``demand`` order (link indices; docs/scenarios.md)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "paths", validate(self))
        object.__setattr__(self, "link_index", {lk.id: i for i, lk in enumerate(self.links)})

    def path_ids(self, w: int) -> list[tuple[str, ...]]:
        """The paths of OD pair ``w`` (demand order) as tuples of link ids."""
        return [tuple(self.links[int(i)].id for i in self.paths.path(p))
                for p in self.paths.od_paths(w)]

    @property
    def horizon_s(self) -> float:
        """Episode length [s]."""
        return self.simulation.dt_s * self.simulation.horizon_steps

    def with_changes(self, **changes: Any) -> Scenario:
        """A validated copy with top-level fields replaced (e.g. ``route_choice=...``)."""
        return replace(self, **changes)

    def with_mu(self, mu: float) -> Scenario:
        """A copy with mu^a = mu^h = ``mu`` [1/s]."""
        rc = replace(self.route_choice, mu_human=mu, mu_av=mu)
        return self.with_changes(route_choice=rc)

    def with_av_share(self, av_share: float) -> Scenario:
        """A copy where every OD and every link's initial vehicles have AV share ``av_share``.

        The total number of vehicles is kept, only its split between classes changes (as in
        the paper's sensitivity study to alpha_{O-D}).
        """
        demand = tuple(replace(d, av_share=av_share) for d in self.demand)
        links = tuple(
            replace(
                lk,
                initial_av=(lk.initial_av + lk.initial_human) * av_share,
                initial_human=(lk.initial_av + lk.initial_human) * (1.0 - av_share),
            )
            for lk in self.links
        )
        return self.with_changes(demand=demand, links=links)
