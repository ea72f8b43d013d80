"""``headway import tntp``: a network of the TransportationNetworks collection (TNTP text format,
read by :mod:`headway.assignment.tntp`) to a scenario, by the rules of :mod:`headway.networks.build`.

Units (``docs/networks.md`` has the table per network): lengths and free-flow times in the
unit the file's ``<ORIGINAL HEADER>`` names, else the one the network's README in the collection
gives, else inferred from the file's speeds (:mod:`headway.networks.infer_units`), else the
``length_unit`` / ``time_unit`` options are required; capacities and trips in veh/h. Zone
connectors and placeholder capacities are repaired by :mod:`headway.networks.connectors`. Nodes numbered below ``<FIRST THRU
NODE>`` become zone nodes (``through = false``). Link ids are ``"tail-head"`` (``"tail-head~2"``
for a second parallel link).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from headway.assignment.tntp import TntpNetwork, read_tntp_network, read_tntp_trips
from headway.assignment.units import (
    KNOWN_COORDINATE_UNITS,
    KNOWN_LENGTH_UNITS,
    KNOWN_TIME_UNITS,
    header_unit,
    tntp_time_unit,
)
from headway.networks.build import (
    Adjustment,
    ImportResult,
    NetworkFileError,
    RawNetwork,
    build_scenario,
    coordinate_unit,
    coordinates_m,
)
from headway.networks.connectors import capacity_from_b, placeholder_mask, repair_links
from headway.networks.infer_units import UnitsUnclear, infer_units
from headway.networks.options import FLOW_UNITS_VPS, LENGTH_UNITS_M, TIME_UNITS_S, ImportOptions

__all__ = ["read_tntp_nodes", "tntp_time_unit", "tntp_to_scenario", "tntp_units"]


def _documented_length_unit(net: TntpNetwork, option: str) -> tuple[str, str] | None:
    if option != "auto":
        return option, f"lengths in {option} (length_unit given)"
    if (found := header_unit(net, ("length",))) is not None:
        return found, f"lengths in {found} (the file's <ORIGINAL HEADER>)"
    if net.path.name.lower() in KNOWN_LENGTH_UNITS:
        unit, why = KNOWN_LENGTH_UNITS[net.path.name.lower()]
        return unit, f"lengths in {unit} ({why})"
    return None


def _documented_time_unit(net: TntpNetwork, option: str) -> tuple[str, str] | None:
    if option != "auto" or header_unit(net, _TIME_KEYS) is not None \
            or net.path.name.lower() in KNOWN_TIME_UNITS:
        return tntp_time_unit(net, option)
    return None


_TIME_KEYS = ("free flow time", "fftt", "free_flow_time")


def tntp_units(net: TntpNetwork, options: ImportOptions, evidence: np.ndarray | None = None,
               times: np.ndarray | None = None, time_known: tuple[str, str] | None = None
               ) -> tuple[str, str, list[str]]:
    """The (length unit, time unit, notes) of ``net``: the option unless ``auto``, else the
    unit its ``<ORIGINAL HEADER>`` names, else the collection's README for that file, else
    inferred from the file's speeds over the ``evidence`` links
    (:mod:`headway.networks.infer_units`). ``times`` replaces the file's free-flow times
    (in the unit ``time_known`` gives, with its reason) when they were derived.

    Raises:
        NetworkFileError: the units are neither documented nor inferable (none or several
            readings give plausible speeds); the message lists the readings.
    """
    length = _documented_length_unit(net, options.length_unit)
    time = _documented_time_unit(net, options.time_unit) if time_known is None else time_known
    time_values = net.free_flow_time if times is None else times
    if length is not None and time is not None:
        return length[0], time[0], [length[1], time[1]]
    ev = np.ones(net.num_links, dtype=bool) if evidence is None else evidence
    try:
        lu, tu, why = infer_units(net.length, time_values, ev,
                                  None if length is None else length[0],
                                  None if time is None else time[0])
    except UnitsUnclear as exc:
        missing = " ".join(f"-o {k}_unit=..." for k, v in (("length", length), ("time", time))
                           if v is None)
        raise NetworkFileError(
            str(net.path), "length" if length is None else "free_flow_time",
            f"unit unknown: the file's header names none and the collection documents none; "
            f"{exc}; pass {missing}") from None
    notes = [length[1] if length is not None else f"lengths in {lu} ({why})",
             time[1] if time is not None else f"free-flow times in {tu} ({why})"]
    return lu, tu, notes


def _times(net: TntpNetwork, o: ImportOptions) -> tuple[np.ndarray, tuple[str, str] | None, str]:
    """The free-flow times to use: the file's, or, when every link has the same one and a speed
    (the collection's Hessen, Terrassa and Winnipeg asymmetric networks: 0.75 on every link),
    length / speed, in hours when the speed is in length units per hour."""
    t = net.free_flow_time
    if (net.num_links < 2 or o.connectors == "keep" or np.ptp(t) > 0
            or not (net.speed > 0).all()):
        return t, None, ""
    derived = net.length / net.speed
    unit = o.time_unit if o.time_unit != "auto" else "h"
    why = "time_unit given" if o.time_unit != "auto" else "the speed column read as length per hour"
    return derived, (unit, f"free-flow times in {unit} ({why})"), (
        f"every link has the free-flow time {t[0]:g} (a placeholder) and a speed: free-flow "
        "times are length / speed")


def read_tntp_nodes(path: str | Path, num_nodes: int) -> tuple[np.ndarray, list[int]]:
    """Read a TNTP node file (``Node X Y ;`` rows): an (N, 2) array of coordinates in the file's
    unit (NaN for nodes it does not list) and the line number of each listed node.

    Raises:
        NetworkFileError: naming the file, line and field of a malformed row.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise NetworkFileError(str(path), "file", f"cannot read: {exc.strerror or exc}") from None
    xy = np.full((num_nodes, 2), np.nan)
    seen: dict[int, int] = {}
    for i, raw in enumerate(lines):
        fields = raw.split("~", 1)[0].replace(";", " ").split()
        if not fields or (not seen and _number(fields[0]) is None):
            continue  # blank line or the header row
        where = f"line {i + 1}"
        if len(fields) < 3:
            raise NetworkFileError(str(path), where, f"expected node x y, got {raw.strip()!r}")
        numbers = [_number(text) for text in fields[:3]]
        for name, text, value in zip(("node", "x", "y"), fields, numbers, strict=False):
            if value is None:
                raise NetworkFileError(str(path), f"{where}: {name}",
                                       f"non-numeric value {text!r}")
        node, x, y = (float(v) for v in numbers)  # type: ignore[arg-type]
        if node != int(node) or not 1 <= node <= num_nodes:
            raise NetworkFileError(str(path), f"{where}: node",
                                   f"unknown node {fields[0]} (the network has 1..{num_nodes})")
        if int(node) in seen:
            raise NetworkFileError(str(path), f"{where}: node",
                                   f"duplicate node {int(node)} (also on line {seen[int(node)]})")
        seen[int(node)] = i + 1
        xy[int(node) - 1] = (x, y)
    return xy, sorted(seen.values())


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _link_ids(tail: np.ndarray, head: np.ndarray) -> tuple[str, ...]:
    ids: list[str] = []
    count: dict[tuple[int, int], int] = {}
    for a, b in zip(tail.tolist(), head.tolist(), strict=True):
        k = count[(a, b)] = count.get((a, b), 0) + 1
        ids.append(f"{a}-{b}" if k == 1 else f"{a}-{b}~{k}")
    return tuple(ids)


def _zone_note(first_thru: int, given: bool) -> str:
    why = "first_thru_node given" if given else "the file's <FIRST THRU NODE>"
    if first_thru <= 1:
        return f"zones: every node may be passed through ({why} is {first_thru})"
    return f"zones: nodes 1..{first_thru - 1} may not be passed through ({why} is {first_thru})"


def tntp_to_scenario(
    net_path: str | Path,
    trips_path: str | Path,
    nodes_path: str | Path | None = None,
    options: ImportOptions | None = None,
) -> ImportResult:
    """Convert TNTP network, trip and (optional) node files into a scenario.

    Raises:
        ValueError: a missing or malformed file, with the file, the line and the field (the
            reader's ``file:line: field: reason``, or :class:`NetworkFileError`).
    """
    o = options or ImportOptions()
    net = read_tntp_network(net_path)
    trips = read_tntp_trips(trips_path)
    flow = FLOW_UNITS_VPS[o.flow_unit]
    cap_vph = net.capacity * flow * 3600.0
    adjustments: list[Adjustment] = []
    repair = o.connectors == "repair"
    if repair:
        cap_vph, recovered = capacity_from_b(cap_vph, net.b, net.power, o)
        if recovered:
            adjustments.append(Adjustment(recovered, (
                "links: capacity (1 on every link of the file) recovered from b = "
                f"{o.placeholder_b_reference:g} / capacity^power")))
        placeholder, reasons = placeholder_mask(cap_vph, net.b, o)
    else:
        placeholder, reasons = np.zeros(net.num_links, dtype=bool), []
    fft_file, time_known, time_note = _times(net, o)
    length_unit, time_unit, notes = tntp_units(net, o, ~placeholder, fft_file, time_known)
    notes += [time_note] if time_note else []
    lines = net.line if net.line is not None else np.arange(1, net.num_links + 1)
    # With derived times a link of length 0 has time 0: the length-0 rule gives it both.
    bad = (net.length < 0) | ((net.length == 0) & (fft_file <= 0) & ~placeholder
                              & (time_known is None))
    for i in np.flatnonzero(bad).tolist()[:1]:
        raise NetworkFileError(str(net.path), f"line {lines[i]}: length",
                               f"must be > 0, got {net.length[i]:g} (a link that is not a "
                               "placeholder needs a length or a free-flow time)")
    link_ids = _link_ids(net.init_node, net.term_node)
    zero_real = np.flatnonzero((net.length == 0) & ~placeholder)
    if zero_real.size:
        notes.append(f"{zero_real.size:,} links that are not placeholders have length 0: "
                     + ", ".join(f"{link_ids[i]} (line {lines[i]})" for i in zero_real[:5])
                     + (" and more" if zero_real.size > 5 else "") + "; set by the length-0 rule")
    if trips.num_zones > net.num_nodes:
        raise NetworkFileError(
            str(trips.path), "<NUMBER OF ZONES>",
            f"{trips.num_zones} zones, but the network {net.path.name} has {net.num_nodes} nodes")
    first_thru = o.first_thru_node if o.first_thru_node is not None else net.first_thru_node
    node_numbers = np.arange(1, net.num_nodes + 1)
    inputs = [net.path.name, trips.path.name]
    if nodes_path is not None:
        raw_xy, _ = read_tntp_nodes(nodes_path, net.num_nodes)
        unit, why = coordinate_unit(raw_xy, o.coordinate_unit,
                                    KNOWN_COORDINATE_UNITS.get(Path(nodes_path).name.lower()),
                                    length_unit)
        xy = coordinates_m(raw_xy, unit)
        notes.append(why)
        inputs.append(Path(nodes_path).name)
    else:
        xy = np.full((net.num_nodes, 2), np.nan)
    length_m = net.length * LENGTH_UNITS_M[length_unit]
    fft_s = fft_file * TIME_UNITS_S[time_unit]
    cap_vps = cap_vph / 3600.0
    if placeholder.any() or (length_m <= 0).any():
        adjustments += [Adjustment(n, f"links found as placeholders: {why}") for n, why in reasons]
        fixed = repair_links(net.num_nodes, net.init_node - 1, net.term_node - 1, length_m, fft_s,
                             cap_vps, placeholder, o)
        length_m, fft_s, cap_vps = fixed.length_m, fixed.free_flow_time_s, fixed.capacity_vps
        adjustments += [Adjustment(n, why) for n, why in fixed.changes]
    name = re.sub(r"_net$", "", net.path.stem, flags=re.IGNORECASE) or net.path.stem
    raw = RawNetwork(
        name=name,
        command="headway import tntp",
        inputs=tuple(inputs),
        node_ids=tuple(str(n) for n in node_numbers.tolist()),
        node_xy_m=xy,
        node_through=node_numbers >= first_thru,
        link_ids=link_ids,
        link_from=net.init_node - 1,
        link_to=net.term_node - 1,
        length_m=length_m,
        free_flow_time_s=fft_s,
        capacity_vps=cap_vps,
        lanes=None,
        od_origin=trips.origin - 1,
        od_destination=trips.destination - 1,
        od_flow_vps=trips.flow * flow,
        notes=(*notes, _zone_note(first_thru, o.first_thru_node is not None)),
        adjustments=tuple(adjustments),
        link_placeholder=placeholder,
    )
    return build_scenario(raw, o)
