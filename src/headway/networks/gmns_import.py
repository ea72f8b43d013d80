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
from headway.networks.connectors import repair_links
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


def _units(folder: Path, o: ImportOptions, inferred: tuple[str, str] | None
           ) -> tuple[str, str, list[str]]:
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
    units: list[str] = []
    for option, col, default, what in ((o.length_unit, "long_length", "m", "lengths"),
                                       (o.speed_unit, "speed", "km/h", "free speeds")):
        if option != "auto":
            unit, why = option, "given"
        elif col in found:
            unit, why = found[col][0], f"config.csv {col}"
        elif col == "long_length" and inferred is not None:
            unit, why = inferred
        elif col == "speed" and units[0] == "mi":
            unit, why = "mph", "lengths in miles: the same unit system; no config.csv value"
        else:
            unit, why = default, "osm2gmns's unit; no config.csv value"
        units.append(unit)
        notes.append(f"{what} in {unit} ({why})")
    return units[0], units[1], notes


_CENTROID_MARKS = (("node_type", "centroid"), ("activity_type", "centroid node"))
_RAIL = {"rail", "light_rail", "tram", "subway", "monorail", "railway", "funicular"}
_ROAD_USES = {"auto", "all", "drive", "car", "vehicle"}


class _Nodes:
    """node.csv: ids, coordinates (file unit), and each zone's nodes as the file marks them."""

    def __init__(self, table: _Table) -> None:
        self.ids: list[str] = []
        self.index: dict[str, int] = {}
        xy = []
        self.members: dict[str, list[int]] = {}
        self.lines: dict[str, list[int]] = {}
        self.activity: dict[str, list[int]] = {}
        self.centroid: dict[str, list[int]] = {}
        for line, row in table.rows:
            nid = table.text(line, row, "node_id")
            if nid in self.index:
                raise table.fail(line, "node_id", f"duplicate node id {nid!r}")
            i = self.index[nid] = len(self.ids)
            self.ids.append(nid)
            xy.append([table.number(line, row, c, np.nan, sign="any")
                       for c in ("x_coord", "y_coord")])
            zone = row.get("zone_id", "")
            if zone.endswith(".0") and zone[:-2].isdigit():
                zone = zone[:-2]  # osm2gmns writes some ids as floats
            if zone:
                self.members.setdefault(zone, []).append(i)
                self.lines.setdefault(zone, []).append(line)
                if any(row.get(col, "").lower() == mark for col, mark in _CENTROID_MARKS):
                    self.centroid.setdefault(zone, []).append(i)
                act = row.get("activity_zone_id", "")
                if act.endswith(".0") and act[:-2].isdigit():
                    act = act[:-2]
                if act and act == zone:
                    self.activity.setdefault(zone, []).append(i)
        if not self.ids:
            raise build.NetworkFileError(table.source, "line 2", "no nodes")
        self.xy = np.array(xy, dtype=np.float64).reshape(-1, 2)


def _is_road(row: dict[str, str]) -> bool:
    kind = row.get("link_type_name", row.get("facility_type", "")).lower()
    uses = {u.strip().lower() for u in row.get("allowed_uses", "").replace(";", ",").split(",")
            if u.strip()}
    return kind not in _RAIL and (not uses or bool(uses & _ROAD_USES))


def _links(table: _Table, index: dict[str, int], o: ImportOptions
           ) -> tuple[dict[str, list[Any]], int, int]:
    """Links in the file's units (length, free_speed); undirected links doubled; rail links
    (link_type_name rail, tram, ...; allowed_uses without auto) dropped."""
    cols: dict[str, list[Any]] = {k: [] for k in ("id", "from", "to", "length", "speed", "cap",
                                                  "lanes")}
    seen: set[str] = set()
    reversed_links = dropped = 0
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
        if not _is_road(row):
            dropped += 1
            continue
        length = table.number(line, row, "length")
        speed = table.number(line, row, "free_speed")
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
                               ("speed", speed), ("cap", cap), ("lanes", lanes)):
                cols[key].append(value)
        reversed_links += directed in _FALSE
    if not cols["id"]:
        raise build.NetworkFileError(table.source, "line 2", "no links")
    return cols, reversed_links, dropped


def _length_from_coordinates(raw_xy: np.ndarray, unit: str, frm: np.ndarray, to: np.ndarray,
                             length: np.ndarray) -> tuple[str, str] | None:
    """The length unit whose lengths are 0.9 to 2 times the straight line between the link's
    ends (median over links), when the coordinates are longitude/latitude and one unit does."""
    if unit != "deg":
        return None
    xy = build.coordinates_m(raw_xy, "deg")
    straight = np.hypot(*(xy[frm] - xy[to]).T)
    ok = np.isfinite(straight) & (straight > 1.0)
    if ok.sum() < 3:
        return None
    ratio = float(np.median(length[ok] / straight[ok]))
    fits = [u for u, f in LENGTH_UNITS_M.items() if 0.9 <= ratio * f <= 2.0]
    if len(fits) != 1:
        return None
    return fits[0], (f"inferred: with lengths in {fits[0]} a link is {ratio * LENGTH_UNITS_M[fits[0]]:.2f}"
                     f" x the straight line between its nodes' coordinates (median of "
                     f"{int(ok.sum()):,} links); no other unit gives 0.9-2")


def _zones(nodes: _Nodes, links: dict[str, list[Any]], table: _Table, o: ImportOptions
           ) -> tuple[dict[str, int], list[tuple[str, int, float, float]],
                      list[tuple[int, int]], list[build.Adjustment]]:
    """Each zone's node; the centroids to add (id, reused node or -1, x, y) and the connectors
    (centroid slot, node) of zones on several nodes (``gmns_zone_connectors``)."""
    linked = np.zeros(len(nodes.ids), dtype=bool)
    linked[links["from"]] = True
    linked[links["to"]] = True
    zone_node: dict[str, int] = {}
    centroids: list[tuple[str, int, float, float]] = []
    connectors: list[tuple[int, int]] = []
    by_activity = 0
    taken = set(nodes.ids)
    for zone, members in nodes.members.items():
        marked = nodes.centroid.get(zone, [])
        if len(members) == 1:
            zone_node[zone] = members[0]
            continue
        with_links = [i for i in marked if linked[i]]
        if with_links:
            zone_node[zone] = with_links[0]
            continue
        if o.gmns_zone_connectors == "error":
            raise table.fail(nodes.lines[zone][1], "zone_id", (
                f"zone {zone!r} is also node {nodes.ids[members[0]]!r}'s (line "
                f"{nodes.lines[zone][0]}); headway needs one node per zone (or "
                "-o gmns_zone_connectors=activity)"))
        act = [i for i in nodes.activity.get(zone, []) if linked[i] and i not in marked]
        use = act if (o.gmns_zone_connectors == "activity" and act) else [
            i for i in members if linked[i] and i not in marked]
        by_activity += use is act
        if marked:
            reuse, cid = marked[0], nodes.ids[marked[0]]
            x, y = nodes.xy[reuse]
        else:
            cid = f"zone-{zone}"
            while cid in taken:
                cid += "_"
            taken.add(cid)
            reuse = -1
            x, y = np.nanmean(nodes.xy[use], axis=0) if use else (np.nan, np.nan)
        slot = len(centroids)
        centroids.append((cid, reuse, float(x), float(y)))
        connectors += [(slot, i) for i in use]
        zone_node[zone] = -1 - slot  # resolved once the centroids have indices
    adjustments = []
    if centroids:
        adjustments.append(build.Adjustment(len(centroids), (
            f"zones on several nodes got a centroid (through = false) with connectors both ways "
            f"to their activity nodes ({by_activity} zones) or to all their nodes with links "
            f"({len(centroids) - by_activity}): {2 * len(connectors):,} connector links, "
            "capacity and length by the connector rule")))
    if not nodes.members:
        zone_node = dict(nodes.index)
    return zone_node, centroids, connectors, adjustments


def _demand(table: _Table, zones: dict[str, int], o: ImportOptions
            ) -> tuple[dict[tuple[int, int], float], int, list[tuple[int, str]]]:
    """OD flows by (origin, destination) node; rows merged; rows naming an unknown zone
    (line, zone), dropped unless ``unknown_zones = error``."""
    flows: dict[tuple[int, int], float] = {}
    merged = 0
    unknown: list[tuple[int, str]] = []
    for line, row in table.rows:
        ends = []
        for col in ("o_zone_id", "d_zone_id"):
            zone = table.text(line, row, col)
            if zone not in zones and zone.endswith(".0"):
                zone = zone[:-2]
            if zone not in zones:
                if o.unknown_zones == "error":
                    raise table.fail(line, col, f"unknown zone {zone!r} (no node.csv zone_id or "
                                     "node_id has it)")
                unknown.append((line, zone))
                break
            ends.append(zones[zone])
        volume = table.number(line, row, "volume", 0.0, sign=">= 0")
        if len(ends) < 2:
            continue
        key = (ends[0], ends[1])
        merged += key in flows
        flows[key] = flows.get(key, 0.0) + volume
    return flows, merged, unknown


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
    node_table = _Table(folder / "node.csv", ("node_id",))
    link_table = _Table(folder / "link.csv", ("link_id", "from_node_id", "to_node_id", "length",
                                              "free_speed"))
    demand_table = _Table(folder / "demand.csv", ("o_zone_id", "d_zone_id", "volume"))
    nodes = _Nodes(node_table)
    links, reversed_links, dropped = _links(link_table, nodes.index, o)
    frm, to = np.array(links["from"], dtype=np.int64), np.array(links["to"], dtype=np.int64)
    length_file = np.array(links["length"], dtype=np.float64)
    coord_unit, coord_why = build.coordinate_unit(nodes.xy, o.coordinate_unit, None, "m")
    inferred = (_length_from_coordinates(nodes.xy, coord_unit, frm, to, length_file)
                if o.length_unit == "auto" else None)
    length_unit, speed_unit, notes = _units(folder, o, inferred)
    if coord_unit != "deg" and o.coordinate_unit == "auto":
        coord_unit, coord_why = build.coordinate_unit(nodes.xy, "auto", None, length_unit)
    zone_node, centroids, connectors, adjustments = _zones(nodes, links, node_table, o)
    if reversed_links:
        adjustments.append(build.Adjustment(reversed_links, "links added: the reverse direction of "
                                            "undirected links (id + '-rev')"))
    if dropped:
        adjustments.append(build.Adjustment(dropped, "links dropped: rail or not open to cars "
                                            "(link_type_name, allowed_uses)"))
    ids, xy, slot_index = _with_centroids(nodes, centroids)
    through = np.ones(len(ids), dtype=bool)
    zones = {z: (n if n >= 0 else slot_index[-1 - n]) for z, n in zone_node.items()}
    if not o.zone_nodes_through and nodes.members:
        through[list(zones.values())] = False
    through[slot_index] = False
    flows, merged, unknown = _demand(demand_table, zones, o)
    adjustments += _demand_adjustments(unknown, merged)
    lf, sf = LENGTH_UNITS_M[length_unit], SPEED_UNITS_MPS[speed_unit]
    flow = FLOW_UNITS_VPS[o.flow_unit]
    length_m = length_file * lf
    fft = length_m / (np.array(links["speed"]) * sf)
    cap = np.array(links["cap"]) * flow
    lanes = np.array(links["lanes"], dtype=np.float64)
    link_ids = list(links["id"])
    n_conn = len(connectors)
    placeholder = np.zeros(len(link_ids) + 2 * n_conn, dtype=bool)
    if n_conn:
        c_node = np.array([slot_index[s] for s, _ in connectors], dtype=np.int64)
        m_node = np.array([i for _, i in connectors], dtype=np.int64)
        frm = np.concatenate([frm, c_node, m_node])
        to = np.concatenate([to, m_node, c_node])
        link_ids += [f"{ids[c]}>{ids[m]}" for c, m in zip(c_node, m_node, strict=True)]
        link_ids += [f"{ids[m]}>{ids[c]}" for c, m in zip(c_node, m_node, strict=True)]
        zeros = np.zeros(2 * n_conn)
        length_m = np.concatenate([length_m, zeros])
        fft = np.concatenate([fft, zeros])
        cap = np.concatenate([cap, zeros])
        lanes = np.concatenate([lanes, np.ones(2 * n_conn)])
        placeholder[-2 * n_conn:] = True
        fixed = repair_links(len(ids), frm, to, length_m, fft, cap, placeholder, o)
        length_m, fft, cap = fixed.length_m, fixed.free_flow_time_s, fixed.capacity_vps
        adjustments += [build.Adjustment(n, why) for n, why in fixed.changes]
        lanes[placeholder] = np.maximum(1.0, np.floor(cap[placeholder] * 3600.0
                                                      / o.capacity_per_lane_vph + 0.5))
    if not len(link_ids) == len(set(link_ids)):
        raise build.NetworkFileError(link_table.source, "link_id",
                                     "a connector id (centroid>node) clashes with a link id")
    od = np.array(list(flows), dtype=np.int64).reshape(-1, 2)
    raw = build.RawNetwork(
        name=folder.resolve().name or "gmns",
        command="headway import gmns",
        inputs=("node.csv", "link.csv", "demand.csv")
        + (("config.csv",) if (folder / "config.csv").exists() else ()),
        node_ids=tuple(ids),
        node_xy_m=build.coordinates_m(xy, coord_unit),
        node_through=through,
        link_ids=tuple(link_ids),
        link_from=frm,
        link_to=to,
        length_m=length_m,
        free_flow_time_s=fft,
        capacity_vps=cap,
        lanes=lanes,
        od_origin=od[:, 0],
        od_destination=od[:, 1],
        od_flow_vps=np.array(list(flows.values()), dtype=np.float64) * flow,
        notes=(*notes, coord_why),
        adjustments=tuple(adjustments),
        link_placeholder=placeholder,
    )
    return build.build_scenario(raw, o)


def _with_centroids(nodes: _Nodes, centroids: list[tuple[str, int, float, float]]
                    ) -> tuple[list[str], np.ndarray, list[int]]:
    """The node ids and coordinates with the zone centroids that are not a node added after
    the nodes, and the node index of each centroid (``(id, reused node or -1, x, y)``)."""
    ids = list(nodes.ids)
    xy = nodes.xy
    slot_index: list[int] = []
    extra_xy: list[tuple[float, float]] = []
    for _cid, reuse, x, y in centroids:
        if reuse >= 0:
            slot_index.append(reuse)
        else:
            slot_index.append(len(ids) + len(extra_xy))
            extra_xy.append((x, y))
    ids += [c[0] for c in centroids if c[1] < 0]
    if extra_xy:
        xy = np.vstack([xy, np.array(extra_xy)])
    return ids, xy, slot_index


def _demand_adjustments(unknown: list[tuple[int, str]], merged: int) -> list[build.Adjustment]:
    """The notes on demand rows dropped (a zone no node has: ``(line, zone)``) or merged."""
    out = []
    if unknown:
        out.append(build.Adjustment(len(unknown), (
            "demand rows dropped: a zone no node.csv zone_id or node_id has ("
            + ", ".join(f"line {ln}: {z!r}" for ln, z in unknown[:3])
            + (" ..." if len(unknown) > 3 else "") + "; -o unknown_zones=error refuses them)")))
    if merged:
        out.append(build.Adjustment(merged, "demand rows added to an earlier row of the "
                                    "same OD pair"))
    return out
