"""Write the viewer: one self-contained HTML file showing one or two runs on the network map.

The page carries everything inline (script, style, data) and loads nothing else, so it opens
from ``file://`` without a network. Series are stored compactly: every stored quantity of every
cell is quantised to 8 or 16 bits over that cell's own range, delta-coded along time and gzipped
(the page inflates it with the browser's ``DecompressionStream``), then base64-encoded.
"""

from __future__ import annotations

import base64
import gzip
import html
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from headway.core.files import atomic_write_text
from headway.viz.network_map import node_layout

from .run_folder import RunFolder, RunFolderError, cell_layout, check_same_network

__all__ = ["MODES", "STORED", "ViewerOptions", "ViewerPage", "build_viewer", "node_positions_m",
           "write_viewer"]

#: LinkSeries fields stored in the page, in this order.
STORED: tuple[str, ...] = ("density_vpm", "speed_mps", "flow_vps", "av_headway_m", "av_share")

#: Samples (cells x frames x stored quantities) above which ``bits`` defaults to 8.
AUTO_16_BIT_MAX_SAMPLES = 1 << 22


@dataclass(frozen=True)
class Row:
    """One value shown for a cell: ``stored series x factor x per-cell factor`` in ``unit``."""

    key: str
    label: str
    unit: str
    stored: str
    factor: float = 1.0
    per_cell: str | None = None  # "inv_jam" (divide by jam density) or "length_m"


#: Values shown on hover, in display units (km, h, veh).
ROWS: tuple[Row, ...] = (
    Row("density_ratio", "density / jam", "", "density_vpm", per_cell="inv_jam"),
    Row("density", "density", "veh/km", "density_vpm", factor=1000.0),
    Row("vehicles", "vehicles", "veh", "density_vpm", per_cell="length_m"),
    Row("speed", "speed", "km/h", "speed_mps", factor=3.6),
    Row("flow", "flow", "veh/h", "flow_vps", factor=3600.0),
    Row("av_headway", "AV headway", "m", "av_headway_m"),
    Row("av_share", "AV share", "%", "av_share", factor=100.0),
)


@dataclass(frozen=True)
class Mode:
    """A quantity the links can be coloured by: a :data:`ROWS` key and its colour map."""

    row: str
    label: str
    cmap: str  # "traffic" (green-yellow-red), "traffic_r", "blues", "purples"


MODES: tuple[Mode, ...] = (
    Mode("density_ratio", "density / jam density", "traffic"),
    Mode("speed", "speed [km/h]", "traffic_r"),
    Mode("flow", "flow [veh/h]", "blues"),
    Mode("av_headway", "AV headway [m]", "purples"),
    Mode("av_share", "AV share [%]", "blues"),
)


@dataclass(frozen=True)
class ViewerOptions:
    """How to build the page.

    Attributes:
        bits: quantisation of the stored series, 8 or 16 bits per value; ``None`` = 16 up to
            :data:`AUTO_16_BIT_MAX_SAMPLES` samples per run, else 8.
        title: page title; default from the scenario and run names.
    """

    bits: int | None = None
    title: str | None = None

    def __post_init__(self) -> None:
        if self.bits not in (None, 8, 16):
            raise ValueError(f"bits must be 8 or 16, got {self.bits}")


@dataclass(frozen=True)
class ViewerPage:
    """A built page: its HTML text and the notes to tell the user (e.g. an automatic layout)."""

    html: str
    notes: tuple[str, ...]


# ----------------------------------------------------------------------------- geometry


def node_positions_m(run: RunFolder) -> tuple[np.ndarray, bool]:
    """(N, 2) node positions [m] in scenario node order, and whether they were laid out
    automatically (when any node lacks coordinates; :func:`headway.viz.network_map.node_layout`,
    the layout of the static maps too)."""
    layout = node_layout(run.scenario)
    return layout.xy_m, layout.automatic


# ----------------------------------------------------------------------------- encoding


def quantise(values: np.ndarray, bits: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quantise (F, C) values per cell: codes (C, F) in 0..2^bits-2 over the cell's [lo, hi];
    the top code 2^bits-1 marks NaN. Returns (codes, lo, hi); a value is
    ``lo + code * (hi - lo) / (2^bits - 2)``."""
    top = (1 << bits) - 2
    v = np.asarray(values, dtype=np.float64).T
    finite = np.isfinite(v)
    any_finite = finite.any(axis=1)
    lo = np.where(any_finite, np.min(np.where(finite, v, np.inf), axis=1), 0.0)
    hi = np.where(any_finite, np.max(np.where(finite, v, -np.inf), axis=1), 0.0)
    # The page dequantises with float32 bounds: quantise against those same bounds.
    lo, hi = lo.astype(np.float32).astype(np.float64), hi.astype(np.float32).astype(np.float64)
    span = hi - lo
    scale = np.divide(top, span, out=np.zeros_like(span), where=span > 0)
    codes = np.rint(np.clip((np.where(finite, v, lo[:, None]) - lo[:, None]) * scale[:, None],
                            0, top))
    codes = np.where(finite, codes, top + 1)
    dtype = np.uint8 if bits == 8 else np.uint16
    return codes.astype(dtype), lo, hi


def delta_code(codes: np.ndarray) -> np.ndarray:
    """Differences along the last axis modulo the dtype's range (first value kept): smooth series
    become runs of small numbers, which gzip packs well. The page undoes it by a running sum."""
    out = codes.copy()
    out[..., 1:] = codes[..., 1:] - codes[..., :-1]  # unsigned arithmetic wraps around
    return out


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _rounded(values: np.ndarray, digits: int = 7) -> list[float | None]:
    return [None if not np.isfinite(x) else float(f"{x:.{digits}g}") for x in np.asarray(values)]


def _json_safe(obj: Any) -> Any:
    """``obj`` with NaN and infinities as ``None`` (JSON has neither)."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _labels(runs: Sequence[RunFolder]) -> list[str]:
    """The runs' folder names, numbered when they are equal."""
    labels = [r.label for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{x} ({i + 1})" for i, x in enumerate(labels)]
    return labels


def _run_payload(run: RunFolder, label: str, bits: int, index: int) -> tuple[dict[str, Any], str]:
    series = run.links
    codes, los, his = [], [], []
    for name in STORED:
        c, lo, hi = quantise(getattr(series, name), bits)
        codes.append(delta_code(c))
        los.append(lo)
        his.append(hi)
    blob = np.stack(codes).astype("<u1" if bits == 8 else "<u2").tobytes()
    packed = gzip.compress(blob, compresslevel=6, mtime=0)
    net = run.network
    meta = {
        "label": label,
        "summary": _json_safe(run.summary),
        "frames": series.num_frames,
        "step": series.step.tolist(),
        "time_s": _rounded(series.time_s, 10),
        "bits": bits,
        "blob": f"hw-run-{index}",
        "raw_bytes": len(blob),
        "lo": _b64(np.stack(los).astype("<f4").tobytes()),
        "hi": _b64(np.stack(his).astype("<f4").tobytes()),
        "network": {
            "time_s": _rounded(net.time_s, 10),
            "ttt_veh_h": _rounded(net.ttt_so_far_veh_h),
            "queued_veh": _rounded(net.vehicles_queued),
            "in_network_veh": _rounded(net.vehicles_in_network),
        },
    }
    return meta, _b64(packed)


def _legend_range(runs: Sequence[RunFolder], row: Row) -> tuple[float, float]:
    links = runs[0].scenario.links
    if row.key == "density_ratio":
        return 0.0, 1.0
    if row.key == "av_share":
        return 0.0, 100.0
    if row.key == "speed":
        return 0.0, max(lk.free_flow_speed_mps for lk in links) * row.factor
    if row.key == "av_headway":
        return min(lk.av_headway_min_m for lk in links), max(lk.av_headway_max_m for lk in links)
    peak = max(float(np.nanmax(getattr(r.links, row.stored), initial=0.0)) for r in runs)
    return 0.0, _nice_ceiling(peak * row.factor)


def _nice_ceiling(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k at or above ``x`` (a round legend end)."""
    if x <= 0:
        return 1.0
    k = np.floor(np.log10(x))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10**k >= x * (1 - 1e-12):
            return float(m * 10**k)
    return float(10 ** (k + 1))  # pragma: no cover


def _page_meta(runs: Sequence[RunFolder], bits: int, title: str) -> tuple[dict[str, Any], list[str], bool]:
    first = runs[0]
    sc = first.scenario
    xy, auto = node_positions_m(first)
    node_index = {n.id: i for i, n in enumerate(sc.nodes)}
    cell_link, cell_in_link = cell_layout(sc)
    cell_len = np.array([lk.length_m / lk.cells for lk in sc.links])[cell_link]
    jam = np.array([lk.jam_density_vpm for lk in sc.links])[cell_link]
    rows_by_key = {r.key: r for r in ROWS}
    payloads = [_run_payload(r, label, bits, i)
                for i, (r, label) in enumerate(zip(runs, _labels(runs), strict=True))]
    meta = {
        "version": 1,
        "title": title,
        "scenario": sc.name,
        "layout_auto": auto,
        "nodes": {"id": [n.id for n in sc.nodes], "x_m": _rounded(xy[:, 0], 9),
                  "y_m": _rounded(xy[:, 1], 9)},
        "links": {
            "id": [lk.id for lk in sc.links],
            "from": [node_index[lk.from_node] for lk in sc.links],
            "to": [node_index[lk.to_node] for lk in sc.links],
            "lanes": [lk.lanes for lk in sc.links],
            "length_m": [lk.length_m for lk in sc.links],
            "cells": [lk.cells for lk in sc.links],
        },
        "cells": {"inv_jam": _rounded(1.0 / jam, 9), "length_m": _rounded(cell_len, 9),
                  "link": cell_link.tolist(), "index": cell_in_link.tolist()},
        "stored": list(STORED),
        "rows": [{"key": r.key, "label": r.label, "unit": r.unit, "stored": STORED.index(r.stored),
                  "factor": r.factor, "per_cell": r.per_cell} for r in ROWS],
        "modes": [{"row": m.row, "label": m.label, "cmap": m.cmap,
                   "range": list(_legend_range(runs, rows_by_key[m.row]))} for m in MODES],
        "runs": [p[0] for p in payloads],
    }
    return meta, [p[1] for p in payloads], auto


# ----------------------------------------------------------------------------- the page


def _asset(name: str) -> str:
    return (resources.files(__package__) / "assets" / name).read_text(encoding="utf-8")


def _json_for_script(obj: Any) -> str:
    # "<" escaped so that no string in the data can close the <script> element.
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def build_viewer(runs: Sequence[RunFolder], options: ViewerOptions | None = None) -> ViewerPage:
    """The viewer page for one run, or two runs of the same network side by side.

    Raises:
        RunFolderError: no run, more than two, or two runs of different networks.
    """
    options = options or ViewerOptions()
    if not 1 <= len(runs) <= 2:
        raise RunFolderError(f"the viewer shows one or two runs, got {len(runs)}")
    if len(runs) == 2:
        check_same_network(runs[0], runs[1])
    samples = max(r.links.density_vpm.size for r in runs) * len(STORED)
    bits = options.bits or (16 if samples <= AUTO_16_BIT_MAX_SAMPLES else 8)
    title = options.title or (f"{runs[0].scenario.name}: " + " vs ".join(_labels(runs)))
    meta, blobs, auto = _page_meta(runs, bits, title)
    notes = []
    if auto:
        notes.append(f"{runs[0].path / 'scenario.toml'}: nodes without coordinates; "
                     "laid out automatically")
    data = [f'<script type="application/json" id="hw-meta">{_json_for_script(meta)}</script>']
    data += [f'<script type="application/octet-stream" id="hw-run-{i}">{b}</script>'
             for i, b in enumerate(blobs)]
    parts = {
        "TITLE": html.escape(title),
        "STYLE": _asset("viewer.css"),
        "SCRIPT": _asset("viewer.js").replace("</script", "<\\/script"),
        "DATA": "\n".join(data),
    }
    # One pass, so that text inserted for one marker is never scanned for another.
    page = re.sub(r"\{\{(TITLE|STYLE|SCRIPT|DATA)\}\}", lambda m: parts[m.group(1)],
                  _asset("viewer.html"))
    return ViewerPage(html=page, notes=tuple(notes))


def write_viewer(
    runs: Sequence[RunFolder], out: Path | str, options: ViewerOptions | None = None
) -> ViewerPage:
    """Build the page (:func:`build_viewer`) and write it to ``out`` atomically."""
    page = build_viewer(runs, options)
    atomic_write_text(out, page.html)
    return page
