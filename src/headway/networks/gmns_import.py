"""``headway import gmns``: a GMNS folder (``node.csv``, ``link.csv``, ``demand.csv``, optional
``config.csv``), as written by osm2gmns, Path4GMNS and DTALite, to a scenario.

Columns read (GMNS specification, ``docs/networks.md``); other columns are ignored:

* ``node.csv``: ``node_id``; optional ``x_coord``, ``y_coord``, ``zone_id``.
* ``link.csv``: ``link_id``, ``from_node_id``, ``to_node_id``, ``length`` (``long_length`` unit),
  ``free_speed`` (``speed`` unit); optional ``lanes`` (empty: 1), ``capacity`` (per lane per
  hour; empty: ``capacity_per_lane_vph``), ``directed`` (false: a link each way).
* ``demand.csv``: ``o_zone_id``, ``d_zone_id``, ``volume`` (vehicles per hour, Path4GMNS's
  one-hour demand period). Zones are the nodes' ``zone_id`` (one node per zone); without a
  ``zone_id`` column, zone ids are node ids. Repeated OD rows are added up, as Path4GMNS does.
* ``config.csv``: ``long_length`` and ``speed`` units, when present.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from headway.networks import build
from headway.networks.options import FLOW_UNITS_VPS, LENGTH_UNITS_M, SPEED_UNITS_MPS, ImportOptions

__all__ = ["gmns_to_scenario"]

_LENGTH_NAMES = {"m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
                 "km": "km", "kilometer": "km", "kilometers": "km", "kilometre": "km",
                 "mi": "mi", "mile": "mi", "miles": "mi", "ft": "ft", "foot": "ft", "feet": "ft"}
_SPEED_NAMES = {"mph": "mph", "mi/h": "mph", "mile/h": "mph", "kph": "km/h", "kmh": "km/h",
                "km/h": "km/h", "kmph": "km/h", "m/s": "m/s", "mps": "m/s"}
_TRUE, _FALSE = {"1", "true", "t", "yes"}, {"0", "false", "f", "no"}


class _Table:
    """A CSV file's rows as ``(line, {column: text})``, with typed accessors whose errors name
    the file, the line and the column."""

    def __init__(self, path: Path, required: tuple[str, ...]) -> None:
        self.source = str(path)
        try:
            text = path.read_text(encoding="utf-8-sig")  # Path4GMNS files start with a BOM
        except FileNotFoundError:
            raise build.NetworkFileError(self.source, "file", "no such file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise build.NetworkFileError(self.source, "file", f"cannot read: {exc}") from None
        reader = csv.reader(io.StringIO(text))
        self.header = [h.strip() for h in next(reader, [])]
        for col in required:
            if col not in self.header:
                raise build.NetworkFileError(self.source, f"line 1: {col}", "missing column")
        self.rows: list[tuple[int, dict[str, str]]] = []
        for cells in reader:
            if not any(c.strip() for c in cells):
                continue
            if len(cells) != len(self.header):
                raise build.NetworkFileError(self.source, f"line {reader.line_num}",
                                       f"has {len(cells)} cells, the header has {len(self.header)}")
            self.rows.append((reader.line_num, {h: c.strip() for h, c in zip(
                self.header, cells, strict=True)}))

    def fail(self, line: int, col: str, reason: str) -> build.NetworkFileError:
        return build.NetworkFileError(self.source, f"line {line}: {col}", reason)

    def text(self, line: int, row: dict[str, str], col: str) -> str:
        value = row.get(col, "")
        if not value:
            raise self.fail(line, col, "empty, a value is required")
        return value

    def number(self, line: int, row: dict[str, str], col: str, default: float | None = None,
               *, sign: str = "> 0") -> float:
        """The cell as a finite number with ``sign`` ``"> 0"``, ``">= 0"`` or ``"any"``;
        ``default`` for an empty cell (``None``: required)."""
        value = row.get(col, "")
        if not value and default is not None:
            return default
        try:
            x = float(self.text(line, row, col))
        except ValueError:
            raise self.fail(line, col, f"expected a number, got {value!r}") from None
        bad = {"> 0": x <= 0, ">= 0": x < 0, "any": False}[sign]
        if not np.isfinite(x) or bad:
            raise self.fail(line, col, f"must be finite{'' if sign == 'any' else ' and ' + sign}"
                            f", got {value}")
        return x


def _units(folder: Path, o: ImportOptions) -> tuple[str, str, list[str]]:
    found: dict[str, tuple[str, int]] = {}
    path = folder / "config.csv"
    if path.exists():
        config = _Table(path, ())
        for line, row in config.rows[:1]:
            for col, names in (("long_length", _LENGTH_NAMES), ("speed", _SPEED_NAMES)):
                if row.get(col):
                    unit = names.get(row[col].lower())
                    if unit is None:
                        raise config.fail(line, col, f"unknown unit {row[col]!r} (pass "
                                          f"-o {'length' if col == 'long_length' else 'speed'}"
                                          "_unit=...)")
                    found[col] = (unit, line)
    notes = []
    units = []
    for option, col, default, what in ((o.length_unit, "long_length", "m", "lengths"),
                                       (o.speed_unit, "speed", "km/h", "free speeds")):
        if option != "auto":
            unit, why = option, "given"
        elif col in found:
            unit, why = found[col][0], f"config.csv {col}"
        else:
            unit, why = default, "osm2gmns's unit; no config.csv value"
        units.append(unit)
        notes.append(f"{what} in {unit} ({why})")
    return units[0], units[1], notes


def _nodes(table: _Table, o: ImportOptions) -> tuple[list[str], np.ndarray, dict[str, int],
                                                     np.ndarray]:
    ids: list[str] = []
    index: dict[str, int] = {}
    xy = []
    zone_of: dict[str, int] = {}
    zone_line: dict[str, int] = {}
    for line, row in table.rows:
        nid = table.text(line, row, "node_id")
        if nid in index:
            raise table.fail(line, "node_id", f"duplicate node id {nid!r}")
        index[nid] = len(ids)
        ids.append(nid)
        xy.append([table.number(line, row, c, np.nan, sign="any") for c in ("x_coord", "y_coord")])
        zone = row.get("zone_id", "")
        if zone:
            if zone in zone_of:
                raise table.fail(line, "zone_id", (
                    f"zone {zone!r} is also node {ids[zone_of[zone]]!r}'s (line "
                    f"{zone_line[zone]}); headway needs one node per zone"))
            zone_of[zone], zone_line[zone] = index[nid], line
    if not ids:
        raise build.NetworkFileError(table.source, "line 2", "no nodes")
    through = np.ones(len(ids), dtype=bool)
    if not o.zone_nodes_through:
        through[list(zone_of.values())] = False
    return ids, np.array(xy, dtype=np.float64).reshape(-1, 2), zone_of or index, through


def _links(table: _Table, index: dict[str, int], length_m: float, speed_mps: float,
           o: ImportOptions) -> tuple[dict[str, list[Any]], int]:
    cols: dict[str, list[Any]] = {k: [] for k in ("id", "from", "to", "length", "fft", "cap", "lanes")}
    seen: set[str] = set()
    reversed_links = 0
    for line, row in table.rows:
        lid = table.text(line, row, "link_id")
        ends = []
        for col in ("from_node_id", "to_node_id"):
            nid = table.text(line, row, col)
            if nid not in index:
                raise table.fail(line, col, f"unknown node {nid!r} (not in node.csv)")
            ends.append(index[nid])
        if ends[0] == ends[1]:
            raise table.fail(line, "to_node_id", "a link cannot start and end at the same node")
        length = table.number(line, row, "length") * length_m
        fft = length / (table.number(line, row, "free_speed") * speed_mps)
        lanes = table.number(line, row, "lanes", 1.0)
        cap = table.number(line, row, "capacity", o.capacity_per_lane_vph) * lanes
        directed = row.get("directed", "").lower()
        if directed and directed not in _TRUE | _FALSE:
            raise table.fail(line, "directed", f"expected true or false, got {row['directed']!r}")
        for rid, (a, b) in [(lid, ends)] + ([(f"{lid}-rev", ends[::-1])] if directed in _FALSE
                                             else []):
            if rid in seen:
                raise table.fail(line, "link_id", f"duplicate link id {rid!r}")
            seen.add(rid)
            for key, value in (("id", rid), ("from", a), ("to", b), ("length", length),
                               ("fft", fft), ("cap", cap), ("lanes", lanes)):
                cols[key].append(value)
        reversed_links += directed in _FALSE
    if not cols["id"]:
        raise build.NetworkFileError(table.source, "line 2", "no links")
    return cols, reversed_links


def _demand(table: _Table, zones: dict[str, int]) -> tuple[dict[tuple[int, int], float], int]:
    flows: dict[tuple[int, int], float] = {}
    merged = 0
    for line, row in table.rows:
        ends = []
        for col in ("o_zone_id", "d_zone_id"):
            zone = table.text(line, row, col)
            if zone not in zones:
                raise table.fail(line, col, f"unknown zone {zone!r} (no node.csv zone_id or "
                                 "node_id has it)")
            ends.append(zones[zone])
        volume = table.number(line, row, "volume", sign=">= 0")
        key = (ends[0], ends[1])
        merged += key in flows
        flows[key] = flows.get(key, 0.0) + volume
    return flows, merged


def gmns_to_scenario(folder: str | Path, options: ImportOptions | None = None) -> build.ImportResult:
    """Convert a GMNS folder into a scenario.

    Raises:
        build.NetworkFileError: a missing file or column, a malformed value, an unknown node or zone,
            a duplicate id: naming the file, the line and the column.
    """
    o = options or ImportOptions()
    folder = Path(folder)
    if not folder.is_dir():
        raise build.NetworkFileError(str(folder), "folder", "no such folder")
    length_unit, speed_unit, notes = _units(folder, o)
    node_table = _Table(folder / "node.csv", ("node_id",))
    link_table = _Table(folder / "link.csv", ("link_id", "from_node_id", "to_node_id", "length",
                                              "free_speed"))
    demand_table = _Table(folder / "demand.csv", ("o_zone_id", "d_zone_id", "volume"))
    ids, raw_xy, zones, through = _nodes(node_table, o)
    index = {nid: i for i, nid in enumerate(ids)}
    links, reversed_links = _links(link_table, index, LENGTH_UNITS_M[length_unit],
                                   SPEED_UNITS_MPS[speed_unit], o)
    flows, merged = _demand(demand_table, zones)
    unit, why = build.coordinate_unit(raw_xy, o.coordinate_unit, None, length_unit)
    adjustments = []
    if reversed_links:
        adjustments.append(build.Adjustment(reversed_links, "links added: the reverse direction of "
                                      "undirected links (id + '-rev')"))
    if merged:
        adjustments.append(build.Adjustment(merged, "demand rows added to an earlier row of the same "
                                      "OD pair"))
    flow = FLOW_UNITS_VPS[o.flow_unit]
    od = np.array(list(flows), dtype=np.int64).reshape(-1, 2)
    raw = build.RawNetwork(
        name=folder.resolve().name or "gmns",
        command="headway import gmns",
        inputs=("node.csv", "link.csv", "demand.csv")
        + (("config.csv",) if (folder / "config.csv").exists() else ()),
        node_ids=tuple(ids),
        node_xy_m=build.coordinates_m(raw_xy, unit),
        node_through=through,
        link_ids=tuple(links["id"]),
        link_from=np.array(links["from"], dtype=np.int64),
        link_to=np.array(links["to"], dtype=np.int64),
        length_m=np.array(links["length"]),
        free_flow_time_s=np.array(links["fft"]),
        capacity_vps=np.array(links["cap"]) * flow,
        lanes=np.array(links["lanes"]),
        od_origin=od[:, 0],
        od_destination=od[:, 1],
        od_flow_vps=np.array(list(flows.values()), dtype=np.float64) * flow,
        notes=(*notes, why),
        adjustments=tuple(adjustments),
    )
    return build.build_scenario(raw, o)
