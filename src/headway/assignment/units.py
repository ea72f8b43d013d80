"""Units of the networks of the TNTP collection, per network: what the file's
``<ORIGINAL HEADER>`` names, else what the network's README in the collection says
(``docs/networks.md`` has the table). Read by ``headway assign`` (its TSTT in veh·h) and by the
TNTP importer (:mod:`headway.networks.tntp_import`), so both state the same unit.
"""

from __future__ import annotations

import re

from headway.assignment.tntp import TntpNetwork

__all__ = ["KNOWN_COORDINATE_UNITS", "KNOWN_LENGTH_UNITS", "KNOWN_TIME_UNITS", "TIME_UNITS_S",
           "header_unit", "tntp_time_unit"]

#: Seconds per time unit.
TIME_UNITS_S: dict[str, float] = {"s": 1.0, "min": 60.0, "h": 3600.0}

#: Length units the collection's READMEs give, for files whose header names none (lower-case
#: file name -> unit, where it is documented).
KNOWN_LENGTH_UNITS: dict[str, tuple[str, str]] = {
    "siouxfalls_net.tntp": (
        "mi", "SiouxFalls README: lengths are set equal to the free-flow times, no unit given; "
        "read as miles with times in minutes they give 60 mph"),
    "anaheim_net.tntp": ("ft", "Anaheim README: Distance: feet"),
    "chicagosketch_net.tntp": ("mi", "Chicago-Sketch README: Distance: miles"),
    "ema_net.tntp": ("mi", "Eastern-Massachusetts README: Distance: miles"),
}
#: Free-flow time units the collection's READMEs give, for files whose header names none.
KNOWN_TIME_UNITS: dict[str, tuple[str, str]] = {
    "siouxfalls_net.tntp": (
        "min", "SiouxFalls README: units of 0.01 hours, 'often viewed as if they were minutes'"),
    "braess_net.tntp": (
        "min", "Braess-Example README gives no unit: its times are abstract; read as minutes"),
    "ema_net.tntp": ("h", "Eastern-Massachusetts README: Time: hours"),
}
#: Coordinate units the collection's READMEs give for node files.
KNOWN_COORDINATE_UNITS: dict[str, tuple[str, str]] = {
    "chicagosketch_node.tntp": ("ft", "Chicago-Sketch README: Illinois State Plane, feet"),
}
_HEADER_UNITS = {
    "ft": "ft", "feet": "ft", "foot": "ft", "mi": "mi", "mile": "mi", "miles": "mi",
    "km": "km", "kilometers": "km", "kilometres": "km", "m": "m", "meters": "m", "metres": "m",
    "min": "min", "mins": "min", "minutes": "min", "h": "h", "hr": "h", "hours": "h",
    "s": "s", "sec": "s", "seconds": "s",
}


def header_unit(net: TntpNetwork, keywords: tuple[str, ...]) -> str | None:
    """The unit in parentheses after a column name of ``<ORIGINAL HEADER>`` (``Length (ft)``)."""
    for column in re.split(r"[\t~;]", net.metadata.get("ORIGINAL HEADER", "")):
        col = column.strip().lower()
        if any(k in col for k in keywords):
            m = re.search(r"\(([^)]*)\)", col)
            if m and m.group(1).strip() in _HEADER_UNITS:
                return _HEADER_UNITS[m.group(1).strip()]
    return None


def tntp_time_unit(net: TntpNetwork, option: str = "auto") -> tuple[str, str]:
    """The free-flow time unit of ``net`` and why: ``option`` unless ``auto``, else the unit its
    ``<ORIGINAL HEADER>`` names, else what the collection's README says for that file, else
    minutes (the collection's convention)."""
    if option != "auto":
        return option, f"free-flow times in {option} (time_unit given)"
    if (found := header_unit(net, ("free flow time", "fftt", "free_flow_time"))) is not None:
        return found, f"free-flow times in {found} (the file's <ORIGINAL HEADER>)"
    if net.path.name.lower() in KNOWN_TIME_UNITS:
        unit, why = KNOWN_TIME_UNITS[net.path.name.lower()]
        return unit, f"free-flow times in {unit} ({why})"
    return "min", "free-flow times in min (the collection's convention; the file names no unit)"
