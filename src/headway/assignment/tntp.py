"""Reader for the TNTP text formats of the "Transportation Networks for Research" collection.

Three files describe a static assignment instance:

* ``*_net.tntp`` — one row per directed link: ``init_node term_node capacity length
  free_flow_time b power speed toll link_type ;`` with the BPR link cost
  ``t = free_flow_time * (1 + b * (x / capacity) ** power)``.
* ``*_trips.tntp`` — the origin-destination demand: ``Origin o`` blocks of ``d : flow;`` entries.
* ``*_flow.tntp`` — a published solution: ``From To Volume Cost`` rows, tab separated.

Units are whatever the file uses; the collection's convention is capacity and demand in veh/h
and free-flow time in minutes, but each network documents its own (SiouxFalls' README gives its
times in 0.01 hours; lengths are miles for Chicago-Sketch, feet for Anaheim):
:mod:`headway.assignment.units` says which unit applies to which network. Nothing here converts
units.

Format details handled (see ``data/tntp/SOURCE.md``):

* ``<TAG> value`` metadata lines up to ``<END OF METADATA>``;
* ``~`` starts a comment that runs to the end of the line;
* link rows end with ``;``, which may be glued to the last field (the last row of
  ``Braess_net.tntp`` reads ``...	1;``);
* trip entries with zero demand are skipped.

Malformed input raises :class:`ValueError` whose message starts with ``<file>:<line>:``.
Node ids are kept 1-based, as in the files.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

__all__ = [
    "TntpFlows",
    "TntpNetwork",
    "TntpTrips",
    "read_tntp_flows",
    "read_tntp_network",
    "read_tntp_trips",
]

_END_OF_METADATA = "<END OF METADATA>"
_TAG = re.compile(r"^\s*<([^>]+)>(.*)$")
_TRIP_ENTRY = re.compile(r"^\s*(\d+)\s*:\s*(\S+)\s*$")
_ORIGIN = re.compile(r"^\s*Origin\s+(\S+)\s*$", re.IGNORECASE)


def _frozen(a: np.ndarray) -> np.ndarray:
    """Return ``a`` marked read-only, so the frozen dataclasses are immutable all the way down."""
    a.setflags(write=False)
    return a


def _fail(path: Path, lineno: int, reason: str) -> ValueError:
    return ValueError(f"{path}:{lineno}: {reason}")


def _read_lines(path: Path) -> list[str]:
    try:
        return Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:  # missing file, directory, permissions: the caller sees one ValueError
        raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from exc


def _split_metadata(path: Path, lines: list[str]) -> tuple[dict[str, str], int]:
    """Parse ``<TAG> value`` lines; return the tags and the index of the first body line."""
    meta: dict[str, str] = {}
    for i, raw in enumerate(lines):
        if raw.strip().upper().startswith(_END_OF_METADATA):
            return meta, i + 1
        stripped = raw.strip()
        if not stripped or stripped.startswith("~"):
            continue
        m = _TAG.match(raw)
        if m is None:
            raise _fail(path, i + 1, f"expected a <TAG> metadata line, got {stripped[:60]!r}")
        # Values are kept verbatim apart from surrounding whitespace: <ORIGINAL HEADER> contains '~'.
        meta[m.group(1).strip().upper()] = m.group(2).strip()
    raise _fail(path, len(lines), f"no {_END_OF_METADATA} line")


def _meta_int(path: Path, meta: Mapping[str, str], tag: str, *, required: bool) -> int | None:
    if tag not in meta:
        if required:
            raise ValueError(f"{path}: missing metadata tag <{tag}>")
        return None
    try:
        return int(float(meta[tag].split()[0]))
    except (ValueError, IndexError):
        raise ValueError(f"{path}: metadata <{tag}> is not a number: {meta[tag]!r}") from None


#: Column names of a link row, in the collection's standard order (its README).
_NET_FIELDS = ("init_node", "term_node", "capacity", "length", "free_flow_time", "b", "power",
               "speed", "toll", "link_type")


def _strip_comment(line: str) -> str:
    return line.split("~", 1)[0].strip()


@dataclass(frozen=True, eq=False)
class TntpNetwork:
    """A TNTP link file (``*_net.tntp``). One array entry per link, in file order.

    Attributes:
        path: the file read.
        num_zones: ``<NUMBER OF ZONES>``; zones are nodes ``1..num_zones``.
        num_nodes: ``<NUMBER OF NODES>``; node ids run ``1..num_nodes``.
        first_thru_node: ``<FIRST THRU NODE>``; nodes with a smaller id are zones that a path may
            start or end at but never pass through. ``1`` means every node may be passed through.
        init_node: tail node id of each link (1-based, int64).
        term_node: head node id of each link (1-based, int64).
        capacity: BPR capacity [veh/h].
        length: link length, in the file's unit (miles for SiouxFalls/Chicago-Sketch, feet for
            Anaheim).
        free_flow_time: BPR free-flow travel time t0, in the file's time unit: **minutes** for
            SiouxFalls, Anaheim and Chicago-Sketch; an abstract unit for Braess-Example.
        b: BPR coefficient (dimensionless).
        power: BPR exponent (dimensionless).
        speed: speed limit column, in the file's unit (often 0 = unknown).
        toll: toll column, in the file's unit (not used by the assignment).
        link_type: link type column (int64).
        metadata: every ``<TAG> value`` pair of the header, tags upper-cased.
        line: 1-based line number of each link row in the file (int64), for error messages.
    """

    path: Path
    num_zones: int
    num_nodes: int
    first_thru_node: int
    init_node: np.ndarray
    term_node: np.ndarray
    capacity: np.ndarray
    length: np.ndarray
    free_flow_time: np.ndarray
    b: np.ndarray
    power: np.ndarray
    speed: np.ndarray
    toll: np.ndarray
    link_type: np.ndarray
    metadata: Mapping[str, str]
    line: np.ndarray | None = None

    @property
    def num_links(self) -> int:
        """Number of directed links."""
        return int(self.init_node.shape[0])

    def link_cost(self, flow_veh_per_h: np.ndarray) -> np.ndarray:
        """BPR travel time ``t0 (1 + b (x/cap)^power)`` per link, in the file's time unit."""
        x = np.asarray(flow_veh_per_h, dtype=np.float64)
        return self.free_flow_time * (1.0 + self.b * (x / self.capacity) ** self.power)

    def link_cost_slope(self, flow_veh_per_h: np.ndarray) -> np.ndarray:
        """``dt/dx = t0 b power (x/cap)^(power-1) / cap`` [time unit per veh/h]; 0 where
        undefined (power < 1 at zero flow)."""
        x = np.asarray(flow_veh_per_h, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = self.free_flow_time * self.b * self.power * (x / self.capacity) ** (self.power - 1.0)
            d = d / self.capacity
        return np.where(np.isfinite(d), d, 0.0)


@dataclass(frozen=True, eq=False)
class TntpTrips:
    """A TNTP demand file (``*_trips.tntp``): the OD pairs with positive demand, in file order.

    Attributes:
        path: the file read.
        num_zones: ``<NUMBER OF ZONES>``.
        origin: origin node id per OD pair (1-based, int64).
        destination: destination node id per OD pair (1-based, int64).
        flow: demand per OD pair [veh/h]; strictly positive (zero entries are skipped).
        metadata: every ``<TAG> value`` pair of the header, tags upper-cased.
    """

    path: Path
    num_zones: int
    origin: np.ndarray
    destination: np.ndarray
    flow: np.ndarray
    metadata: Mapping[str, str]

    @property
    def num_pairs(self) -> int:
        """Number of OD pairs with positive demand."""
        return int(self.origin.shape[0])

    @property
    def total_flow(self) -> float:
        """Total demand [veh/h]."""
        return float(self.flow.sum())


@dataclass(frozen=True, eq=False)
class TntpFlows:
    """A TNTP link-flow solution file (``*_flow.tntp``), one row per link in file order.

    Attributes:
        path: the file read.
        init_node: tail node id (1-based, int64).
        term_node: head node id (1-based, int64).
        volume: link flow [veh/h].
        cost: link travel time at that flow, in the network file's time unit (minutes).
    """

    path: Path
    init_node: np.ndarray
    term_node: np.ndarray
    volume: np.ndarray
    cost: np.ndarray


def read_tntp_network(path: str | Path) -> TntpNetwork:
    """Read a TNTP ``*_net.tntp`` link file.

    Raises:
        ValueError: the file is missing or malformed; the message names the file and line.
    """
    path = Path(path)
    lines = _read_lines(path)
    meta, start = _split_metadata(path, lines)
    num_zones = _meta_int(path, meta, "NUMBER OF ZONES", required=True)
    num_nodes = _meta_int(path, meta, "NUMBER OF NODES", required=True)
    first_thru = _meta_int(path, meta, "FIRST THRU NODE", required=True)
    num_links = _meta_int(path, meta, "NUMBER OF LINKS", required=True)
    assert num_zones is not None and num_nodes is not None  # required=True
    assert first_thru is not None and num_links is not None

    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for i in range(start, len(lines)):
        body = _strip_comment(lines[i])
        if not body:
            continue
        if not body.endswith(";"):
            raise _fail(path, i + 1, "link row does not end with ';'")
        fields = body[:-1].split()
        if len(fields) < 7:
            raise _fail(path, i + 1, f"expected at least 7 fields, got {len(fields)}")
        if len(fields) > 10:
            raise _fail(path, i + 1, f"expected at most 10 fields, got {len(fields)}")
        values = []
        for name, text in zip(_NET_FIELDS, fields, strict=False):
            try:
                values.append(float(text))
            except ValueError:
                raise _fail(path, i + 1, f"{name}: non-numeric value {text!r}") from None
        values += [0.0] * (10 - len(values))  # speed, toll, type are optional
        a, b_node = values[0], values[1]
        if a != int(a) or b_node != int(b_node):
            raise _fail(path, i + 1, "node ids must be integers")
        for name, node in (("init_node", a), ("term_node", b_node)):
            if not 1 <= node <= num_nodes:
                raise _fail(path, i + 1, f"{name}: unknown node {node:g} (outside 1..{num_nodes})")
        if not all(np.isfinite(values)):
            raise _fail(path, i + 1, "non-finite value")
        if values[2] <= 0:
            raise _fail(path, i + 1, f"capacity must be positive, got {values[2]}")
        if values[4] < 0 or values[5] < 0 or values[6] < 0:
            raise _fail(path, i + 1, "free_flow_time, b and power must be non-negative")
        rows.append(values)
        line_numbers.append(i + 1)

    if len(rows) != num_links:
        raise ValueError(f"{path}: <NUMBER OF LINKS> is {num_links} but {len(rows)} link rows read")
    arr = np.array(rows, dtype=np.float64).reshape(-1, 10)
    return TntpNetwork(
        path=path,
        num_zones=num_zones,
        num_nodes=num_nodes,
        first_thru_node=first_thru,
        init_node=_frozen(arr[:, 0].astype(np.int64)),
        term_node=_frozen(arr[:, 1].astype(np.int64)),
        capacity=_frozen(arr[:, 2].copy()),
        length=_frozen(arr[:, 3].copy()),
        free_flow_time=_frozen(arr[:, 4].copy()),
        b=_frozen(arr[:, 5].copy()),
        power=_frozen(arr[:, 6].copy()),
        speed=_frozen(arr[:, 7].copy()),
        toll=_frozen(arr[:, 8].copy()),
        link_type=_frozen(arr[:, 9].astype(np.int64)),
        metadata=MappingProxyType(meta),
        line=_frozen(np.array(line_numbers, dtype=np.int64)),
    )


def read_tntp_trips(path: str | Path) -> TntpTrips:
    """Read a TNTP ``*_trips.tntp`` demand file; entries with zero demand are skipped.

    Raises:
        ValueError: the file is missing or malformed (an entry before any ``Origin`` line, a
            non-numeric or negative demand, a duplicated OD pair, a zone outside
            ``1..<NUMBER OF ZONES>``); the message names the file and line.
    """
    path = Path(path)
    lines = _read_lines(path)
    meta, start = _split_metadata(path, lines)
    num_zones = _meta_int(path, meta, "NUMBER OF ZONES", required=True)
    assert num_zones is not None

    origins: list[int] = []
    dests: list[int] = []
    flows: list[float] = []
    seen: set[tuple[int, int]] = set()
    origin: int | None = None
    for i in range(start, len(lines)):
        body = _strip_comment(lines[i])
        if not body:
            continue
        m = _ORIGIN.match(body)
        if m is not None:
            try:
                origin = int(m.group(1))
            except ValueError:
                raise _fail(path, i + 1, f"origin is not an integer: {m.group(1)!r}") from None
            if not 1 <= origin <= num_zones:
                raise _fail(path, i + 1, f"origin {origin} outside 1..{num_zones}")
            continue
        if origin is None:
            raise _fail(path, i + 1, "demand entry before the first 'Origin' line")
        for chunk in body.split(";"):
            if not chunk.strip():
                continue
            e = _TRIP_ENTRY.match(chunk)
            if e is None:
                raise _fail(path, i + 1, f"expected 'dest : flow;', got {chunk.strip()[:40]!r}")
            dest = int(e.group(1))
            try:
                flow = float(e.group(2))
            except ValueError:
                raise _fail(path, i + 1, f"demand is not a number: {e.group(2)!r}") from None
            if not np.isfinite(flow) or flow < 0:
                raise _fail(path, i + 1, f"demand must be finite and >= 0, got {e.group(2)}")
            if not 1 <= dest <= num_zones:
                raise _fail(path, i + 1, f"destination {dest} outside 1..{num_zones}")
            if (origin, dest) in seen:
                raise _fail(path, i + 1, f"OD pair ({origin}, {dest}) appears twice")
            seen.add((origin, dest))
            if flow == 0.0:
                continue
            origins.append(origin)
            dests.append(dest)
            flows.append(flow)

    return TntpTrips(
        path=path,
        num_zones=num_zones,
        origin=_frozen(np.array(origins, dtype=np.int64)),
        destination=_frozen(np.array(dests, dtype=np.int64)),
        flow=_frozen(np.array(flows, dtype=np.float64)),
        metadata=MappingProxyType(meta),
    )


def read_tntp_flows(path: str | Path) -> TntpFlows:
    """Read a TNTP ``*_flow.tntp`` solution (``From To Volume Cost``; a header line is optional).

    Raises:
        ValueError: the file is missing or malformed; the message names the file and line.
    """
    path = Path(path)
    lines = _read_lines(path)
    rows: list[tuple[float, float, float, float]] = []
    for i, raw in enumerate(lines):
        body = _strip_comment(raw).rstrip(";").strip()
        if not body:
            continue
        fields = body.replace(",", " ").split()
        if not rows and fields and fields[0].lower() == "from":
            continue  # the header line
        if len(fields) != 4:
            raise _fail(path, i + 1, f"expected 4 fields (from to volume cost), got {len(fields)}")
        try:
            a, b, v, c = (float(f) for f in fields)
        except ValueError:
            raise _fail(path, i + 1, f"non-numeric field in {body[:60]!r}") from None
        if a != int(a) or b != int(b):
            raise _fail(path, i + 1, "node ids must be integers")
        rows.append((a, b, v, c))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return TntpFlows(
        path=path,
        init_node=_frozen(arr[:, 0].astype(np.int64)),
        term_node=_frozen(arr[:, 1].astype(np.int64)),
        volume=_frozen(arr[:, 2].copy()),
        cost=_frozen(arr[:, 3].copy()),
    )
