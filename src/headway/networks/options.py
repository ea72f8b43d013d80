"""Conversion options of ``headway import``: every choice that turns a TNTP or GMNS file into a
scenario, with its default and the source of that default (``docs/networks.md``).

An option's documentation lives in its field's metadata (``doc``: meaning and unit; ``source``:
why this default), so the CLI help, ``headway import options`` and the header comment of every
imported scenario print the same text.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Iterable
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

from headway.assignment.units import TIME_UNITS_S

__all__ = [
    "FLOW_UNITS_VPS",
    "LENGTH_UNITS_M",
    "SPEED_UNITS_MPS",
    "TIME_UNITS_S",
    "ImportOptions",
    "unit_factor",
]

#: Metres per length unit.
LENGTH_UNITS_M: dict[str, float] = {"m": 1.0, "km": 1000.0, "ft": 0.3048, "mi": 1609.344}
#: Metres per second per speed unit.
SPEED_UNITS_MPS: dict[str, float] = {
    "m/s": 1.0, "km/h": 1000.0 / 3600.0, "mph": 1609.344 / 3600.0, "ft/min": 0.3048 / 60.0,
}
#: Vehicles per second per flow unit (capacities and trip tables).
FLOW_UNITS_VPS: dict[str, float] = {"veh/h": 1.0 / 3600.0, "veh/min": 1.0 / 60.0, "veh/s": 1.0}

_AUTO = "auto"


def unit_factor(table: dict[str, float], unit: str, what: str) -> float:
    """SI factor of ``unit`` in ``table``; ``ValueError`` naming ``what`` for an unknown unit."""
    if unit not in table:
        raise ValueError(f"{what}: unknown unit {unit!r} (known: {', '.join(table)})")
    return table[unit]


def _opt(default: Any, doc: str, source: str) -> Any:
    return field(default=default, metadata={"doc": doc, "source": source})


@dataclass(frozen=True)
class ImportOptions:
    """How ``headway import`` converts a network file into a scenario (``docs/networks.md``).

    Every field has a default with its source; :meth:`describe` prints them. The physics follows
    the paper: the human headway is chosen so that eq. 1 at autonomy fraction 0 gives the file's
    capacity, ``C = v * lanes / beta^h``, i.e. ``beta^h = lanes * v / C``.
    """

    length_unit: str = _opt(
        _AUTO,
        "unit of link lengths: m, km, ft, mi or auto",
        "auto: TNTP: the unit the file's <ORIGINAL HEADER> names (Anaheim 'Length (ft)', "
        "Chicago-Sketch 'length (miles)'), else the network's README in the TransportationNetworks "
        "collection (SiouxFalls: mi, see docs/networks.md), else inferred from the file's speeds "
        "(docs/networks.md, Units); GMNS: config.csv long_length, else inferred from the node "
        "coordinates, else m (osm2gmns writes metres)",
    )
    time_unit: str = _opt(
        _AUTO,
        "unit of TNTP free-flow times: s, min, h or auto",
        "auto: the unit the file's <ORIGINAL HEADER> names, else the network's README, else "
        "inferred from the file's speeds (docs/networks.md, Units; the collection's READMEs give "
        "minutes for Anaheim and Chicago-Sketch)",
    )
    speed_unit: str = _opt(
        _AUTO,
        "unit of GMNS free_speed: m/s, km/h, mph, ft/min or auto",
        "auto: config.csv speed, else mph when the lengths are in miles, else km/h (osm2gmns); "
        "Path4GMNS files use mph",
    )
    flow_unit: str = _opt(
        "veh/h",
        "unit of capacities and of the trip table: veh/h, veh/min or veh/s",
        "TNTP capacities and trips are hourly; GMNS capacity is per hour and lane",
    )
    coordinate_unit: str = _opt(
        _AUTO,
        "unit of node coordinates: deg (longitude, latitude), m, km, ft, mi or auto",
        "auto: deg when every x is in [-180, 180] and y in [-90, 90], else the collection's "
        "README (ChicagoSketch_node.tntp: feet), else the length unit",
    )
    capacity_per_lane_vph: float = _opt(
        1900.0,
        "TNTP: lanes = round(capacity / this), at least 1 [veh/h/lane]; GMNS: capacity of a "
        "link whose capacity cell is empty",
        "HCM base saturation flow rate, 1,900 pc/h/ln (Highway Capacity Manual, 6th ed., ch. 19)",
    )
    jam_density_vpm_per_lane: float = _opt(
        0.2,
        "jam density per lane [veh/m]",
        "UXsim's default jam density, 0.2 veh/m (5 m per stopped vehicle)",
    )
    max_human_critical_fraction: float = _opt(
        0.5,
        "largest human critical density C/v as a fraction of jam density; links above get more "
        "lanes (capacity kept) [0-0.5]",
        "ours: at most half of jam keeps the backward wave no faster than free flow, so the CFL "
        "bound of dt is the free-flow one; eq. 1 needs C/v < jam",
    )
    av_headway_min_factor: float = _opt(
        0.4,
        "AV minimum headway as a fraction of the human headway",
        "0.6 s CACC time gap against a 1.5 s human gap (Shladover et al., TRR 2012), as in the "
        "braess-highway built-in; raised where the jam spacing or the CFL condition needs it",
    )
    av_headway_max_factor: float = _opt(
        4.0 / 3.0,
        "AV maximum headway as a multiple of the human headway",
        "a 2 s time gap against a 1.5 s human gap, as in the braess-highway built-in",
    )
    av_share: float = _opt(0.5, "AV share of every OD pair [0-1]",
                           "half autonomous: the built-in siouxfalls of docs/networks.md")
    demand_profile: Literal["constant", "triangle"] = _opt(
        "constant",
        "time shape of each OD's demand over the loading window: constant, or triangle (0 at "
        "both ends, twice the mean in the middle; same vehicles)",
        "a trip table is one flow per OD; constant adds no assumption",
    )
    loading_window_s: float = _opt(
        3600.0, "demand enters during [0, this) [s]",
        "TNTP trip tables are hourly flows (SiouxFalls README: 'approximate hourly flows')",
    )
    demand_scale: float = _opt(1.0, "factor on every OD flow [dimensionless]", "the file as is")
    horizon_s: float | None = _opt(
        None, "episode length [s]; none = twice the loading window",
        "time for the last vehicles to arrive; UXsim's Sioux Falls test runs 7,200 s",
    )
    dt_s: float | None = _opt(
        None,
        "time step [s]; none = from the CFL condition: the shortest free-flow time of a cell, "
        "at most max_dt_s, floored to 0.1 s, ignoring cells faster than min_dt_s",
        "CTM needs v dt <= cell length",
    )
    max_dt_s: float = _opt(
        5.0, "largest time step [s]",
        "UXsim's default step (reaction time 1 s x platoon size 5) and braess-highway's dt",
    )
    min_dt_s: float = _opt(
        1.0,
        "cells whose free-flow time is below this do not set dt; they are slowed to cell "
        "length / dt (zero-time connectors) [s]",
        "ours: a TNTP free-flow time of 0 (Chicago-Sketch connectors) cannot set a time step",
    )
    cells_per_link: int = _opt(
        1, "CTM cells per link, at most; a link gets fewer if its cells would be shorter than "
        "v dt", "the UXsim comparison runs (docs/networks.md): the coarsest the CFL condition allows")
    link_model: Literal["ctm", "paper"] = _opt(
        "ctm", "link model: ctm or paper",
        "the paper model gridlocks for good under overload (docs/scenarios.md)",
    )
    control_interval_s: float = _opt(300.0, "time between two headway decisions [s]",
                                     "braess-highway: a decision every 5 minutes")
    mu_per_s: float = _opt(
        0.005, "route-choice rationality mu^a = mu^h of eqs. 6-7 [1/s]",
        "braess-highway's value (our choice, not measured)",
    )
    max_paths_per_od: int = _opt(4, "paths per OD pair (k shortest by free-flow time)",
                                 "the UXsim comparison runs (docs/networks.md)")
    first_thru_node: int | None = _opt(
        None,
        "TNTP: nodes numbered below this are zones that paths may not pass through "
        "(through = false); none = the file's <FIRST THRU NODE>",
        "the collection's README",
    )
    zone_nodes_through: bool = _opt(
        True, "GMNS: whether paths may pass through nodes that carry a zone_id",
        "GMNS has no such flag; Path4GMNS's Sioux Falls makes every node a zone",
    )
    connectors: Literal["repair", "keep"] = _opt(
        "repair",
        "links the static model treats as uncongested or whose numbers are placeholders (b = 0, "
        "capacity <= placeholder_capacity_low_vph or >= placeholder_capacity_high_vph, length 0): "
        "repair (capacity, length and time by the connector rule of docs/networks.md) or keep",
        "ours: a static model never congests such a link, the dynamic model takes its capacity "
        "literally (1 veh/h passes one car an hour)",
    )
    placeholder_capacity_low_vph: float = _opt(
        1.0, "capacities at or below this are placeholders [veh/h]",
        "Barcelona and Winnipeg of the collection give every link capacity 1",
    )
    placeholder_capacity_high_vph: float = _opt(
        99_999.0, "capacities at or above this are placeholders [veh/h]",
        "the collection's Berlin networks give zone connectors 999,999, Terrassa 1,499,990",
    )
    placeholder_b_reference: float = _opt(
        0.15,
        "when every link's capacity is a placeholder, capacity = (this / b)^(1/power) for links "
        "with b > 0 (b of the file is then b / capacity^power) [dimensionless]",
        "Winnipeg README: capacity 'arbitrarily set to 1, while the B value is in fact "
        "B/capacity^power'; 0.15 is the BPR b of the collection's other networks",
    )
    connector_speed_kph: float = _opt(
        50.0, "free-flow speed of a connector whose file length or time is 0 [km/h]",
        "ours: an urban speed limit",
    )
    connector_length_m: float = _opt(
        100.0, "length of a connector whose file length and time are both 0 [m]",
        "ours: one short block; long enough to store the vehicles the connector carries per step",
    )
    gmns_zone_connectors: Literal["activity", "all", "error"] = _opt(
        "activity",
        "GMNS: a zone_id on several nodes gets a centroid node with connectors both ways to its "
        "activity nodes (activity_zone_id, if the file marks any for that zone) or to all its "
        "nodes (all); error refuses such files. A node marked as the zone's centroid "
        "(node_type centroid, activity_type 'centroid node') that has links is the zone itself",
        "osm2gmns assigns every node of an area its zone_id and writes one centroid node per zone",
    )
    unknown_zones: Literal["drop", "error"] = _opt(
        "drop", "GMNS: demand rows naming a zone that no node has: drop (counted) or error",
        "Path4GMNS's Lima sample has demand for zones its node.csv does not list",
    )
    name: str | None = _opt(None, "scenario name; none = from the file names", "")

    def __post_init__(self) -> None:
        self._check_units()
        positive = ("capacity_per_lane_vph", "jam_density_vpm_per_lane", "av_headway_min_factor",
                    "loading_window_s", "demand_scale", "max_dt_s", "min_dt_s",
                    "control_interval_s", "placeholder_capacity_low_vph",
                    "placeholder_capacity_high_vph", "placeholder_b_reference",
                    "connector_speed_kph", "connector_length_m")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        for name in ("horizon_s", "dt_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be > 0 or none, got {value!r}")
        if not 0.0 < self.max_human_critical_fraction <= 0.5:
            raise ValueError("max_human_critical_fraction: must be in (0, 0.5], got "
                             f"{self.max_human_critical_fraction!r}")
        if not self.av_headway_max_factor >= 1.0 >= self.av_headway_min_factor:
            raise ValueError("av_headway_min_factor <= 1 <= av_headway_max_factor is needed, got "
                             f"{self.av_headway_min_factor!r} and {self.av_headway_max_factor!r}")
        if not 0.0 <= self.av_share <= 1.0:
            raise ValueError(f"av_share: must be in [0, 1], got {self.av_share!r}")
        if self.placeholder_capacity_low_vph >= self.placeholder_capacity_high_vph:
            raise ValueError("placeholder_capacity_low_vph must be below "
                             "placeholder_capacity_high_vph")
        if self.min_dt_s > self.max_dt_s:
            raise ValueError(f"min_dt_s = {self.min_dt_s} exceeds max_dt_s = {self.max_dt_s}")
        for name, allowed in (("demand_profile", ("constant", "triangle")),
                              ("link_model", ("ctm", "paper")),
                              ("connectors", ("repair", "keep")),
                              ("unknown_zones", ("drop", "error")),
                              ("gmns_zone_connectors", ("activity", "all", "error"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, name)!r}")
        for name in ("cells_per_link", "max_paths_per_od"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")
        if self.link_model == "paper" and self.cells_per_link != 1:
            raise ValueError("cells_per_link: the paper link model has one cell per link")
        if self.first_thru_node is not None and self.first_thru_node < 1:
            raise ValueError(f"first_thru_node: must be >= 1, got {self.first_thru_node!r}")

    def _check_units(self) -> None:
        for name, table in (("length_unit", LENGTH_UNITS_M), ("time_unit", TIME_UNITS_S),
                            ("speed_unit", SPEED_UNITS_MPS),
                            ("coordinate_unit", {**LENGTH_UNITS_M, "deg": 0.0})):
            if getattr(self, name) != _AUTO:
                unit_factor(table, getattr(self, name), name)
        unit_factor(FLOW_UNITS_VPS, self.flow_unit, "flow_unit")

    @property
    def horizon_or_default_s(self) -> float:
        """The episode length [s]: ``horizon_s``, or twice the loading window."""
        return self.horizon_s if self.horizon_s is not None else 2.0 * self.loading_window_s

    def with_settings(self, settings: Iterable[str]) -> ImportOptions:
        """A copy with ``KEY=VALUE`` settings applied (the CLI's ``-o``), values parsed by the
        field's type (``none`` for an optional field)."""
        known = {f.name: f for f in fields(self)}
        hints = typing.get_type_hints(type(self))
        changes: dict[str, Any] = {}
        for item in settings:
            key, sep, text = item.partition("=")
            key = key.strip().replace("-", "_")
            if not sep or key not in known:
                raise ValueError(f"-o {item!r}: expected KEY=VALUE with KEY one of "
                                 f"{', '.join(known)}")
            changes[key] = _parse_value(key, text.strip(), hints[key])
        return replace(self, **changes)

    def describe(self) -> list[str]:
        """One line per option: ``name = value  # meaning; default's source``."""
        out = []
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None or isinstance(value, bool):
                shown = {None: "none", True: "true", False: "false"}[value]
            else:
                shown = f"{value:g}" if isinstance(value, float) else str(value)
            src = f.metadata["source"]
            out.append(f"{f.name} = {shown}  # {f.metadata['doc']}" + (f"; {src}" if src else ""))
        return out


def _parse_value(key: str, text: str, hint: Any) -> Any:
    optional = type(None) in typing.get_args(hint)
    if optional and text.lower() == "none":
        return None
    base = next(a for a in typing.get_args(hint) if a is not type(None)) if optional else hint
    kinds = {bool: "true or false", int: "an integer", float: "a number"}
    try:
        if base is bool:
            if text.lower() not in ("true", "false"):
                raise ValueError(text)
            return text.lower() == "true"
        if base in (int, float):
            return base(text)
    except ValueError:
        raise ValueError(f"-o {key}={text}: expected {kinds[base]}") from None
    return text  # str and Literal options; __post_init__ checks the value
