"""``headway import tntp``: a network of the TransportationNetworks collection (TNTP text format,
read by :mod:`headway.assignment.tntp`) to a scenario, by the rules of :mod:`headway.networks.build`.

Units (``docs/networks.md`` has the table per network): lengths in the unit the file's
``<ORIGINAL HEADER>`` names, else the one the network's README in the collection gives, else the
``length_unit`` option is required; free-flow times in the header's unit, else minutes (the
collection's convention); capacities and trips in veh/h. Nodes numbered below ``<FIRST THRU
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
    header_unit,
    tntp_time_unit,
)
from headway.networks.build import (
    ImportResult,
    NetworkFileError,
    RawNetwork,
    build_scenario,
    coordinate_unit,
    coordinates_m,
)
from headway.networks.options import FLOW_UNITS_VPS, LENGTH_UNITS_M, TIME_UNITS_S, ImportOptions

__all__ = ["read_tntp_nodes", "tntp_length_unit", "tntp_time_unit", "tntp_to_scenario"]


def tntp_length_unit(net: TntpNetwork, option: str = "auto") -> tuple[str, str]:
    """The length unit of ``net`` and why: ``option`` unless ``auto``, else the unit its
    ``<ORIGINAL HEADER>`` names, else the collection's README for that file.

    Raises:
        NetworkFileError: ``auto`` and neither the header nor the README gives a unit.
    """
    if option != "auto":
        return option, f"lengths in {option} (length_unit given)"
    if (found := header_unit(net, ("length",))) is not None:
        return found, f"lengths in {found} (the file's <ORIGINAL HEADER>)"
    if net.path.name.lower() in KNOWN_LENGTH_UNITS:
        unit, why = KNOWN_LENGTH_UNITS[net.path.name.lower()]
        return unit, f"lengths in {unit} ({why})"
    raise NetworkFileError(
        str(net.path), "length",
        "unit unknown: the file's header names none and the collection documents none for this "
        "file; pass -o length_unit=mi|ft|km|m",
    )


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
    length_unit, length_note = tntp_length_unit(net, o.length_unit)
    time_unit, time_note = tntp_time_unit(net, o.time_unit)
    notes = [length_note, time_note]
    lines = net.line if net.line is not None else np.arange(1, net.num_links + 1)
    for i in np.flatnonzero(net.length <= 0).tolist()[:1]:
        raise NetworkFileError(str(net.path), f"line {lines[i]}: length",
                               f"must be > 0, got {net.length[i]:g}")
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
    flow = FLOW_UNITS_VPS[o.flow_unit]
    name = re.sub(r"_net$", "", net.path.stem, flags=re.IGNORECASE) or net.path.stem
    raw = RawNetwork(
        name=name,
        command="headway import tntp",
        inputs=tuple(inputs),
        node_ids=tuple(str(n) for n in node_numbers.tolist()),
        node_xy_m=xy,
        node_through=node_numbers >= first_thru,
        link_ids=_link_ids(net.init_node, net.term_node),
        link_from=net.init_node - 1,
        link_to=net.term_node - 1,
        length_m=net.length * LENGTH_UNITS_M[length_unit],
        free_flow_time_s=net.free_flow_time * TIME_UNITS_S[time_unit],
        capacity_vps=net.capacity * flow,
        lanes=None,
        od_origin=trips.origin - 1,
        od_destination=trips.destination - 1,
        od_flow_vps=trips.flow * flow,
        notes=(*notes, _zone_note(first_thru, o.first_thru_node is not None)),
    )
    return build_scenario(raw, o)
