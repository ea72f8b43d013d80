"""Run folders: what ``headway simulate SCENARIO --out DIR`` writes, read back for the viewer.

A run folder holds (``docs/viewer.md``):

- ``summary.json``: the run's totals (a JSON object).
- ``scenario.toml`` (with its CSV tables, if any): exactly the scenario that was simulated.
- ``links.csv`` or ``links.parquet``: one row per recorded step and cell, columns
  :data:`LINK_COLUMNS` (vehicles at the end of the step; flows during it; timing of every
  column: :mod:`headway.core.simulation.series`). Large runs may record every n-th step only.
- ``network.csv``: one row per step, columns :data:`NETWORK_COLUMNS`.

The series come from a rollout through :func:`headway.core.simulation.series.run_series`.

All quantities are SI (m, s, veh), except TTT in veh·h as its column name says.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from headway.core.files import atomic_write_bytes, atomic_write_json, atomic_write_text
from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import ScenarioError
from headway.core.scenarios.write import DEFAULT_INLINE_LIMIT, scenario_to_files
from headway.core.simulation.series import LINK_COLUMNS, NETWORK_COLUMNS, LinkSeries, NetworkSeries

__all__ = [
    "CSV_MAX_ROWS",
    "LINK_COLUMNS",
    "NETWORK_COLUMNS",
    "LinkSeries",
    "NetworkSeries",
    "RunFolder",
    "RunFolderError",
    "check_same_network",
    "links_format_for",
    "read_run_folder",
    "write_run_folder",
]


class RunFolderError(ValueError):
    """A folder that is not a readable run; the message names the file and the reason."""


_INT_COLUMNS = frozenset({"step", "cell"})
_TEXT_COLUMNS = frozenset({"link"})


@dataclass(frozen=True, eq=False)
class RunFolder:
    """One run read from its folder."""

    path: Path
    scenario: Scenario
    summary: dict[str, Any]
    links: LinkSeries
    network: NetworkSeries

    @property
    def label(self) -> str:
        """A short name for the run: its folder's name."""
        return self.path.resolve().name or str(self.path)

    @property
    def cell_link(self) -> np.ndarray:
        """(C,) link index of every cell."""
        return cell_layout(self.scenario)[0]

    @property
    def cell_in_link(self) -> np.ndarray:
        """(C,) index of every cell within its link (0 = upstream end)."""
        return cell_layout(self.scenario)[1]


def cell_layout(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(cell_link, cell_in_link) arrays (C,) of a scenario's cells, in link order."""
    cells = np.array([lk.cells for lk in scenario.links], dtype=np.int64)
    cell_link = np.repeat(np.arange(cells.size), cells)
    starts = np.concatenate([[0], np.cumsum(cells)[:-1]])
    return cell_link, np.arange(cell_link.size) - starts[cell_link]


# ----------------------------------------------------------------------------- reading


def read_run_folder(path: Path | str) -> RunFolder:
    """Read a run folder (see the module docstring).

    Raises:
        RunFolderError: not a folder, a missing file, a malformed table or one that does not
            match the scenario (unknown link, cell out of range, a missing or repeated row).
    """
    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path}: not a run folder (no such directory)")
    links_file = path / "links.parquet"
    if not links_file.is_file():
        links_file = path / "links.csv"
    missing = [n for n in ("summary.json", "scenario.toml", "network.csv") if not (path / n).is_file()]
    if not links_file.is_file():
        missing.append("links.csv or links.parquet")
    if missing:
        raise RunFolderError(
            f"{path}: not a run folder: no {', '.join(missing)} "
            "(`headway simulate SCENARIO --out DIR` writes one)"
        )
    try:
        scenario = load_scenario(path / "scenario.toml")
    except ScenarioError as exc:
        raise RunFolderError(str(exc)) from None
    summary = _read_summary(path / "summary.json")
    links = _link_series(links_file, _read_table(links_file, LINK_COLUMNS), scenario)
    network = _network_series(path / "network.csv", _read_table(path / "network.csv", NETWORK_COLUMNS))
    return RunFolder(path=path, scenario=scenario, summary=summary, links=links, network=network)


def _read_summary(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def _read_table(path: Path, columns: Sequence[str]) -> dict[str, Any]:
    """The named columns of a CSV or Parquet table, numbers as float64 (int64 for ``step`` and
    ``cell``); the text column ``link`` as a pair (distinct values, (rows,) index into them).
    Extra columns are ignored."""
    if path.suffix == ".parquet":
        raw = _read_parquet(path, columns)
    else:
        raw = _read_csv(path, columns)
    out: dict[str, Any] = {}
    for name in columns:
        values = raw[name]
        if name in _TEXT_COLUMNS:
            out[name] = values if isinstance(values, tuple) else _distinct(values)
            continue
        arr = _numbers(path, name, values)
        if name in _INT_COLUMNS:
            if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr) | (arr != np.round(arr)))[0])
                raise RunFolderError(f"{path}: row {bad + 1}: {name} must be an integer")
            arr = arr.astype(np.int64)
        elif np.any(np.isinf(arr)):
            bad = int(np.flatnonzero(np.isinf(arr))[0])
            raise RunFolderError(f"{path}: row {bad + 1}: {name} is infinite")
        out[name] = arr
    return out


def _distinct(values: Sequence[str]) -> tuple[list[str], np.ndarray]:
    names, inverse = np.unique(np.asarray(values, dtype=object).astype(str), return_inverse=True)
    return [str(n) for n in names], inverse.reshape(-1)


def _numbers(path: Path, name: str, values: Any) -> np.ndarray:
    try:
        return np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        pass
    for i, v in enumerate(values):  # find the first bad value to name its row
        try:
            float(v)
        except (TypeError, ValueError):
            raise RunFolderError(f"{path}: row {i + 1}: {name}: not a number: {v!r}") from None
    raise RunFolderError(f"{path}: column {name}: not numbers")  # pragma: no cover


def _read_csv(path: Path, columns: Sequence[str]) -> dict[str, list[str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path}: not readable UTF-8 text ({exc})") from None
    rows = csv.reader(io.StringIO(text))
    header = next(rows, None)
    if header is None:
        raise RunFolderError(f"{path}: empty file")
    absent = [c for c in columns if c not in header]
    if absent:
        raise RunFolderError(f"{path}: no column {', '.join(absent)} (header: {','.join(header)})")
    body = list(rows)
    if not body:
        raise RunFolderError(f"{path}: no rows")
    width = len(header)
    for i, r in enumerate(body):
        if len(r) != width:
            raise RunFolderError(f"{path}: line {i + 2}: {len(r)} fields, the header has {width}")
    cols = list(zip(*body, strict=True))
    return {c: list(cols[header.index(c)]) for c in columns}


def _read_parquet(path: Path, columns: Sequence[str]) -> dict[str, Any]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise RunFolderError(
            f"{path}: reading Parquet needs the pyarrow package (pip install pyarrow)"
        ) from None
    try:
        schema = pq.read_schema(path)
        absent = [c for c in columns if c not in schema.names]
        if absent:
            raise RunFolderError(f"{path}: no column {', '.join(absent)}")
        table = pq.read_table(path, columns=list(columns))
    except RunFolderError:
        raise
    except Exception as exc:  # pyarrow raises several types for a corrupt file
        raise RunFolderError(f"{path}: not a readable Parquet file ({exc})") from None
    if table.num_rows == 0:
        raise RunFolderError(f"{path}: no rows")
    out: dict[str, Any] = {}
    for c in columns:
        col = table.column(c).combine_chunks()
        if c in _TEXT_COLUMNS:
            # Dictionary-encoded in Arrow: distinct ids and row indices without Python strings.
            enc = col.cast("string").dictionary_encode()
            out[c] = ([str(v) for v in enc.dictionary.to_pylist()],
                      enc.indices.to_numpy(zero_copy_only=False).astype(np.int64))
        else:
            out[c] = col.to_numpy(zero_copy_only=False)
    return out


def _link_series(path: Path, t: dict[str, Any], scenario: Scenario) -> LinkSeries:
    link_index = {lk.id: i for i, lk in enumerate(scenario.links)}
    cells = np.array([lk.cells for lk in scenario.links], dtype=np.int64)
    base = np.concatenate([[0], np.cumsum(cells)[:-1]])
    names, inverse = t["link"]
    lookup = np.array([link_index.get(n, -1) for n in names], dtype=np.int64)
    if np.any(lookup < 0):
        k = int(np.flatnonzero(lookup < 0)[0])
        row = int(np.flatnonzero(inverse == k)[0])
        raise RunFolderError(f"{path}: row {row + 1}: link {names[k]!r} is not in scenario.toml")
    li = lookup[inverse]
    cell = t["cell"]
    out_of_range = (cell < 0) | (cell >= cells[li])
    if np.any(out_of_range):
        row = int(np.flatnonzero(out_of_range)[0])
        raise RunFolderError(
            f"{path}: row {row + 1}: link {names[inverse[row]]!r} has {cells[li[row]]} cell(s), "
            f"got cell {cell[row]}"
        )
    col = base[li] + cell
    steps, frame = np.unique(t["step"], return_inverse=True)
    F, C = steps.size, int(cells.sum())
    count = np.zeros((F, C), dtype=np.int64)
    np.add.at(count, (frame, col), 1)
    if np.any(count != 1):
        f, c = (int(v[0]) for v in np.nonzero(count != 1))
        lid = scenario.links[int(np.searchsorted(base, c, side="right") - 1)].id
        what = "no row" if count[f, c] == 0 else f"{count[f, c]} rows"
        raise RunFolderError(
            f"{path}: {what} for step {steps[f]}, link {lid!r}, cell {c - base[link_index[lid]]} "
            "(every recorded step needs one row per cell)"
        )
    time_s = np.empty(F)
    time_s[frame] = t["time_s"]
    values = {}
    for field_ in fields(LinkSeries):
        if field_.name in ("step", "time_s"):
            continue
        grid = np.empty((F, C))
        grid[frame, col] = t[field_.name]
        values[field_.name] = grid
    return LinkSeries(step=steps, time_s=time_s, **values)


def _network_series(path: Path, t: dict[str, np.ndarray]) -> NetworkSeries:
    order = np.argsort(t["step"], kind="stable")
    if np.any(np.diff(t["step"][order]) == 0):
        raise RunFolderError(f"{path}: a step appears twice")
    return NetworkSeries(**{name: t[name][order] for name in NETWORK_COLUMNS})


def check_same_network(a: RunFolder, b: RunFolder) -> None:
    """Raise :class:`RunFolderError` unless the two runs have the same nodes and links (ids,
    ends, cells), so that their maps can be compared link by link."""
    la, lb = a.scenario.links, b.scenario.links
    where = f"{b.path} and {a.path} are runs of different networks"
    if len(la) != len(lb):
        raise RunFolderError(f"{where}: {len(lb)} links against {len(la)}")
    for x, y in zip(la, lb, strict=True):
        if (x.id, x.from_node, x.to_node, x.cells) != (y.id, y.from_node, y.to_node, y.cells):
            raise RunFolderError(
                f"{where}: link {y.id!r} {y.from_node}->{y.to_node} ({y.cells} cells) against "
                f"link {x.id!r} {x.from_node}->{x.to_node} ({x.cells} cells)"
            )
    if sorted(n.id for n in a.scenario.nodes) != sorted(n.id for n in b.scenario.nodes):
        raise RunFolderError(f"{where}: their node ids differ")


# ----------------------------------------------------------------------------- writing


#: ``links_format="auto"`` writes ``links.csv`` up to this many rows (recorded steps x cells),
#: ``links.parquet`` above: about 28 MB of CSV, written in about 4 s (docs/viewer.md).
CSV_MAX_ROWS = 250_000
#: Prefix of the scenario's CSV tables in a run folder (``links.csv`` is the series).
SCENARIO_TABLE_PREFIX = "scenario-"


def links_format_for(rows: int, links_format: str = "auto") -> str:
    """``"csv"`` or ``"parquet"``: ``links_format`` itself, or for ``"auto"`` CSV up to
    :data:`CSV_MAX_ROWS` rows."""
    if links_format == "auto":
        return "csv" if rows <= CSV_MAX_ROWS else "parquet"
    if links_format not in ("csv", "parquet"):
        raise ValueError(f"links_format must be auto, csv or parquet, got {links_format!r}")
    return links_format


def write_run_folder(
    path: Path | str, scenario: Scenario, summary: dict[str, Any], links: LinkSeries,
    network: NetworkSeries, links_format: str = "auto", header_comment: str = "",
) -> list[str]:
    """Write a run folder that :func:`read_run_folder` reads back; return the names of the
    files written.

    ``scenario.toml`` keeps tables of more than 200 rows as CSV beside it
    (``scenario-links.csv``, ...; :func:`headway.core.scenarios.write.scenario_to_files`).

    Args:
        links_format: ``"csv"`` (``links.csv``), ``"parquet"`` (``links.parquet``, needs
            pyarrow) or ``"auto"`` (:func:`links_format_for`).
    """
    path = Path(path)
    cell_link, cell_in_link = cell_layout(scenario)
    F, C = links.num_frames, cell_link.size
    links_format = links_format_for(F * C, links_format)
    if links.density_vpm.shape != (F, C):
        raise ValueError(f"link series have shape {links.density_vpm.shape}, expected ({F}, {C})")
    ids = np.array([lk.id for lk in scenario.links], dtype=object)
    table: dict[str, np.ndarray] = {
        "step": np.repeat(links.step, C), "time_s": np.repeat(links.time_s, C),
        "link": np.tile(ids[cell_link], F), "cell": np.tile(cell_in_link, F),
    }
    for name in LINK_COLUMNS[4:]:
        table[name] = getattr(links, name).reshape(-1)
    written = [p.name for p in scenario_to_files(
        scenario, path, DEFAULT_INLINE_LIMIT, header_comment, table_prefix=SCENARIO_TABLE_PREFIX)]
    for stale in ("nodes", "links", "demand"):
        name = f"{SCENARIO_TABLE_PREFIX}{stale}.csv"
        if name not in written:
            (path / name).unlink(missing_ok=True)
    atomic_write_json(path / "summary.json", summary)
    atomic_write_text(path / "network.csv", _csv(
        {name: getattr(network, name) for name in NETWORK_COLUMNS}))
    if links_format == "csv":
        atomic_write_text(path / "links.csv", _csv(table))
        (path / "links.parquet").unlink(missing_ok=True)
    else:
        atomic_write_bytes(path / "links.parquet", _parquet_bytes(table))
        (path / "links.csv").unlink(missing_ok=True)
    return [*written, "summary.json", "network.csv", f"links.{links_format}"]


def _cell_text(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, np.integer | int):
        return str(int(v))
    x = float(v)
    return "nan" if math.isnan(x) else f"{x:.10g}"


def _column_text(column: np.ndarray) -> list[str]:
    """A column's cells as :func:`_cell_text` writes them, by the column's dtype: one format
    per column instead of a type test per cell (a Chicago-Sketch links.csv has about a million
    cells). ``.10g`` writes NaN as ``nan``, as ``_cell_text`` does."""
    c = np.asarray(column)
    if c.dtype.kind == "f":
        return list(map("{:.10g}".format, c.tolist()))
    if c.dtype.kind in "iub":
        return [str(int(v)) for v in c.tolist()]
    return [_cell_text(v) for v in c.tolist()]


def _csv(table: dict[str, np.ndarray]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(table)
    cols = [_column_text(c) for c in table.values()]
    w.writerows(zip(*cols, strict=True))
    return buf.getvalue()


def _parquet_bytes(table: dict[str, np.ndarray]) -> bytes:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise RunFolderError("writing links.parquet needs the pyarrow package") from None
    arrays = {k: pa.array(v.tolist() if k in _TEXT_COLUMNS else v) for k, v in table.items()}
    buf = io.BytesIO()
    pq.write_table(pa.table(arrays), buf, compression="zstd")
    return buf.getvalue()
