"""Density maps that stay readable on big networks (thousands of links): every cell of every
link a straight line between its nodes' coordinates, coloured by density / jam density at a few
chosen times (a grid of maps, :func:`plot_density_map`) or over the whole horizon (an animated
GIF, :func:`animate_density_map`). matplotlib is imported inside the functions.

How a map is drawn (as the HTML run viewer draws it, docs/viewer.md):

- Node positions are the scenario's coordinates [m] (an importer projects longitude/latitude
  to metres); when a node has none, every node is laid out automatically
  (:func:`node_layout`) and the map says so and draws no scale bar.
- Each direction of a road is drawn on its right-hand side of the line between the nodes, so
  the two directions of a two-way road show side by side; parallel links sit next to each
  other. Line width grows with the number of lanes; a CTM link is drawn cell by cell, so a
  queue shows where it stands on the link.
- One ``LineCollection`` per map holds every cell (2,176 links of Chicago-Sketch draw in a
  fraction of a second); only its colour array changes between frames.
- Colours: density / jam density in percent, green (free flow) to red (jam), one colour bar
  with its unit; a km scale bar in the corner of each map.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from headway.core.scenarios.scenario import Scenario
from headway.core.simulation.dynamics import Rollout
from headway.core.simulation.series import cell_vehicles_around_steps
from headway.viz.plots import gif_palette, pyplot, save_gif, save_png

__all__ = [
    "AUTO_LAYOUT_NOTE",
    "DEFAULT_MAP_TIMES",
    "DensityFrames",
    "DensityMap",
    "MapLayout",
    "animate_density_map",
    "density_frames",
    "density_map_figure",
    "map_times_s",
    "node_layout",
    "plot_density_map",
]

#: Colour map of density / jam density: green free flow to red jam (as the heat maps).
CMAP = "RdYlGn_r"
#: Colour of the nodes (as the viewer's).
NODE_RGB = (0x2B, 0x4C, 0x7E)
#: ``--map-times`` default: a quarter, half, three quarters and the end of the horizon.
DEFAULT_MAP_TIMES = "0.25,0.5,0.75,1"
#: What the figure and the command say when the nodes had no coordinates.
AUTO_LAYOUT_NOTE = "nodes without coordinates: laid out automatically (no distance scale)"
COLOUR_LABEL = "density / jam density [%]"


# ----------------------------------------------------------------------------- inputs


@dataclass(frozen=True, eq=False)
class MapLayout:
    """Node positions of a drawing: ``xy_m`` (N, 2) [m] in scenario node order, and whether
    they were laid out automatically (``automatic``: some node had no coordinates)."""

    xy_m: np.ndarray
    automatic: bool


def node_layout(scenario: Scenario) -> MapLayout:
    """The scenario's node coordinates [m], or an automatic layout when any node lacks them:
    Kamada-Kawai up to 200 nodes (it is quadratic), else a spring layout (seed 0), scaled so
    that the mean link is drawn at its mean length."""
    nodes = scenario.nodes
    if all(n.x_m is not None and n.y_m is not None for n in nodes):
        return MapLayout(np.array([[n.x_m, n.y_m] for n in nodes], dtype=float), False)
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(n.id for n in nodes)
    g.add_edges_from((lk.from_node, lk.to_node) for lk in scenario.links)
    if len(nodes) <= 200 and nx.is_connected(g):
        pos = nx.kamada_kawai_layout(g)
    else:
        pos = nx.spring_layout(g, seed=0)
    xy = np.array([pos[n.id] for n in nodes], dtype=float)
    index = {n.id: i for i, n in enumerate(nodes)}
    ends = np.array([[index[lk.from_node], index[lk.to_node]] for lk in scenario.links])
    drawn = np.linalg.norm(xy[ends[:, 0]] - xy[ends[:, 1]], axis=1).mean()
    real = np.mean([lk.length_m for lk in scenario.links])
    return MapLayout(xy * (real / drawn if drawn > 0 else 1.0), True)


@dataclass(frozen=True, eq=False)
class DensityFrames:
    """Density / jam density of every cell at a sequence of times.

    Attributes:
        times_s: (F,) increasing simulated times [s].
        ratio: (F, C) density over jam density of each cell at those times [0-1], cells in
            scenario link order and, within a link, from its upstream end.
    """

    times_s: np.ndarray
    ratio: np.ndarray

    def __post_init__(self) -> None:
        t, r = np.asarray(self.times_s, dtype=float), np.asarray(self.ratio, dtype=float)
        if t.ndim != 1 or r.ndim != 2 or r.shape[0] != t.shape[0] or t.size == 0:
            raise ValueError(f"times_s (F,) and ratio (F, C) do not match: {t.shape}, {r.shape}")
        if np.any(np.diff(t) <= 0):
            raise ValueError("times_s must increase")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "ratio", r)

    def frame_at(self, time_s: float) -> int:
        """The index of the frame nearest to ``time_s`` [s] (the earlier one on a tie)."""
        i = int(np.searchsorted(self.times_s, time_s))
        if i == 0:
            return 0
        if i == self.times_s.size:
            return i - 1
        return i if self.times_s[i] - time_s < time_s - self.times_s[i - 1] else i - 1


def density_frames(result: Rollout, index: int = 0) -> DensityFrames:
    """The cell densities of batch member ``index`` of a rollout (recorded with
    ``record_cells=True``) at times 0, dt, ..., T·dt: the initial state, then the end of each
    step (the states whose sum is the TTT, docs/viewer.md)."""
    p = result.params
    cells = cell_vehicles_around_steps(result, index)
    veh = np.concatenate([cells.start[:1], cells.end]).sum(axis=1)  # (T + 1, K)
    times = np.arange(veh.shape[0]) * p.dt_s
    return DensityFrames(times, veh / (p.cell_jam_density_vpm * p.cell_length_m))


_TIME = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:e[-+]?[0-9]+)?)\s*(s|min|h)?\s*$", re.IGNORECASE)
_UNIT_S = {"s": 1.0, "min": 60.0, "h": 3600.0}


def map_times_s(spec: str, horizon_s: float) -> tuple[float, ...]:
    """Parse a comma-separated list of times: a bare number is a fraction of the horizon
    (``0.25,0.5,0.75,1``), a number with a unit a time [``s``, ``min``, ``h``]
    (``30min,1h,90min``). Returns the times [s].

    Raises:
        ValueError: an item that is neither, a fraction outside [0, 1], or a time past the
            horizon.
    """
    times = []
    for item in spec.split(","):
        m = _TIME.match(item)
        if m is None:
            raise ValueError(f"{item.strip()!r} is neither a fraction of the horizon (0.5) nor "
                             "a time with a unit (30min, 1h, 900s)")
        value, unit = float(m.group(1)), m.group(2)
        if unit is None:
            if value > 1.0:
                raise ValueError(f"{item.strip()!r}: a bare number is a fraction of the horizon "
                                 "(0 to 1); give a time with its unit, e.g. 30min")
            times.append(value * horizon_s)
            continue
        t = value * _UNIT_S[unit.lower()]
        if t > horizon_s * (1.0 + 1e-12):
            raise ValueError(f"{item.strip()!r} is past the horizon ({horizon_s / 60.0:g} min)")
        times.append(t)
    return tuple(times)


# ----------------------------------------------------------------------------- geometry


@dataclass(frozen=True, eq=False)
class _Geometry:
    """Every cell as a segment between its ends [m] before the side offset, and what the
    offset and width need: the right-hand unit normal, rank among parallel links, lanes."""

    start_m: np.ndarray  # (C, 2)
    end_m: np.ndarray  # (C, 2)
    right: np.ndarray  # (C, 2) unit normal to the right of travel (zero for a zero-length link)
    rank: np.ndarray  # (C,) rank of the cell's link among links with the same ends
    lanes: np.ndarray  # (C,)
    drawn_length_m: np.ndarray  # (L,) node-to-node distance of each link


def _geometry(scenario: Scenario, layout: MapLayout) -> _Geometry:
    index = {n.id: i for i, n in enumerate(scenario.nodes)}
    links = scenario.links
    a = layout.xy_m[[index[lk.from_node] for lk in links]]
    b = layout.xy_m[[index[lk.to_node] for lk in links]]
    seen: dict[tuple[str, str], int] = {}
    rank = np.empty(len(links))
    for li, lk in enumerate(links):
        key = (lk.from_node, lk.to_node)
        rank[li] = seen.get(key, 0)
        seen[key] = int(rank[li]) + 1
    d = b - a
    length = np.linalg.norm(d, axis=1)
    unit = np.divide(d, length[:, None], out=np.zeros_like(d), where=length[:, None] > 0)
    right = np.stack([unit[:, 1], -unit[:, 0]], axis=1)  # y points up: right of (x, y) is (y, -x)
    cells = np.array([lk.cells for lk in links])
    cell_link = np.repeat(np.arange(len(links)), cells)
    k = np.arange(cell_link.size) - np.concatenate([[0], np.cumsum(cells)[:-1]])[cell_link]
    f0, f1 = (k / cells[cell_link])[:, None], ((k + 1) / cells[cell_link])[:, None]
    start = a[cell_link] + d[cell_link] * f0
    end = a[cell_link] + d[cell_link] * f1
    lanes = np.array([lk.lanes for lk in links], dtype=float)
    return _Geometry(start, end, right[cell_link], rank[cell_link], lanes[cell_link], length)


@dataclass(frozen=True)
class _Grid:
    """Figure geometry [in]: panel size, columns and rows, and the data window [m]."""

    panel_w_in: float
    panel_h_in: float
    cols: int
    rows: int
    window_m: tuple[float, float, float, float]  # x0, x1, y0, y1

    @property
    def points_per_m(self) -> float:
        return self.panel_w_in * 72.0 / (self.window_m[1] - self.window_m[0])


_MARGIN_IN, _GAP_IN, _PANEL_TITLE_IN, _TITLE_IN, _NOTE_IN = 0.15, 0.25, 0.3, 0.45, 0.45
_CBAR_IN = 1.15  # colour bar and its labels, right of the maps


def _grid(layout: MapLayout, panels: int, links: int, panel_w_in: float | None) -> _Grid:
    # Big networks get bigger maps: 4 in up to ~500 links, 6.5 in from ~2,200.
    w = panel_w_in or float(np.clip(3.5 + links / 730.0, 4.0, 6.5))
    (x0, y0), (x1, y1) = layout.xy_m.min(axis=0), layout.xy_m.max(axis=0)
    span = max(x1 - x0, y1 - y0, 1.0)
    # A band below the network holds the scale bar.
    x0, x1, y0, y1 = x0 - 0.04 * span, x1 + 0.04 * span, y0 - 0.1 * span, y1 + 0.04 * span
    aspect = float(np.clip((y1 - y0) / (x1 - x0), 0.5, 1.6))
    # Widen the shorter side of the window so that a metre is as long across as up.
    if (y1 - y0) / (x1 - x0) < aspect:
        extra = aspect * (x1 - x0) - (y1 - y0)
        y0, y1 = y0 - extra / 2, y1 + extra / 2
    else:
        extra = (y1 - y0) / aspect - (x1 - x0)
        x0, x1 = x0 - extra / 2, x1 + extra / 2

    def shape_error(cols: int) -> float:
        # How far the whole figure is from a landscape page (width / height 1.4), and a
        # penalty per empty slot of the grid.
        rows = math.ceil(panels / cols)
        fig_w = cols * (w + _GAP_IN) + _CBAR_IN
        fig_h = rows * (w * aspect + _PANEL_TITLE_IN + _GAP_IN) + _TITLE_IN + _NOTE_IN
        return abs(math.log(fig_w / fig_h / 1.4)) + 0.4 * (rows * cols - panels)

    cols = min(range(1, panels + 1), key=shape_error)
    return _Grid(w, w * aspect, cols, math.ceil(panels / cols), (x0, x1, y0, y1))


def _segments(geom: _Geometry, grid: _Grid, dpi: float) -> tuple[np.ndarray, np.ndarray]:
    """(C, 2, 2) segments [m], offset to the right of travel, and (C,) line widths [pt]; lines
    at least a pixel wide and the two directions of a road 1.5 pixels apart at ``dpi``."""
    ppm = grid.points_per_m
    median_pt = float(np.median(geom.drawn_length_m)) * ppm if geom.drawn_length_m.size else 1.0
    base = float(np.clip(median_pt / 14.0, 0.5, 4.5))
    width = base * (0.45 + 0.55 * np.sqrt(geom.lanes / max(float(geom.lanes.max()), 1e-9)))
    width = np.maximum(width, 72.0 / dpi)  # at least a pixel
    gap = np.maximum(1.5 * 72.0 / dpi, 0.15 * width)
    off_m = (width / 2 + gap / 2 + geom.rank * (width + gap)) / ppm
    shift = geom.right * off_m[:, None]
    return np.stack([geom.start_m + shift, geom.end_m + shift], axis=1), width


def _nice_length_m(target_m: float) -> float:
    """The largest of 1, 2, 5 x 10^k at or below ``target_m``."""
    k = 10.0 ** math.floor(math.log10(max(target_m, 1e-9)))
    return max(m * k for m in (1.0, 2.0, 5.0) if m * k <= target_m * (1 + 1e-12))


def _scale_bar(ax: Any, grid: _Grid) -> None:
    """A bar of a round length [km] in the lower left corner of a map."""
    x0, x1, y0, y1 = grid.window_m
    length = _nice_length_m(0.22 * (x1 - x0))
    label = f"{length / 1000.0:g} km" if length >= 1000.0 else f"{length:g} m"
    left, base = x0 + 0.03 * (x1 - x0), y0 + 0.045 * (y1 - y0)
    ax.plot([left, left + length], [base, base], color="black", linewidth=2.0,
            solid_capstyle="butt", zorder=5)
    ax.annotate(label, (left + length / 2, base), xytext=(0, -3), textcoords="offset points",
                ha="center", va="top", fontsize=7, zorder=5)


def _time_label(time_s: float) -> str:
    minutes = time_s / 60.0
    return f"t = {minutes:.0f} min" if abs(minutes - round(minutes)) < 1e-9 else (
        f"t = {minutes:.1f} min")


# ----------------------------------------------------------------------------- figures


@dataclass(eq=False)
class DensityMap:
    """A drawn grid of density maps, for saving or inspection.

    Attributes:
        figure: the matplotlib figure.
        axes: one map per time.
        collections: each map's ``LineCollection`` of the cells (colour array: density / jam
            density [%] per cell, :data:`COLOUR_LABEL`).
        titles: each map's title text (its time).
        nodes: each map's node dots (and ids), drawn over the lines.
        frames: the frame of ``DensityFrames`` each map shows.
        notes: what to tell the user (e.g. :data:`AUTO_LAYOUT_NOTE`).
    """

    figure: Any
    axes: list[Any]
    collections: list[Any]
    titles: list[Any]
    nodes: list[list[Any]]
    frames: list[int]
    notes: tuple[str, ...]

    def show_frame(self, panel: int, frames: DensityFrames, frame: int) -> None:
        """Colour map ``panel`` by frame ``frame`` of ``frames`` and title it with its time."""
        self.collections[panel].set_array(100.0 * frames.ratio[frame])  # NaN: drawn grey
        self.titles[panel].set_text(_time_label(float(frames.times_s[frame])))
        self.frames[panel] = frame


def density_map_figure(
    scenario: Scenario, frames: DensityFrames, times_s: Sequence[float], title: str = "",
    panel_width_in: float | None = None, antialiased: bool = True, dpi: float = 150.0,
    colour_label: str = COLOUR_LABEL, cmap: str = CMAP,
) -> DensityMap:
    """Draw one map per time of ``times_s`` [s] (the frame nearest to each) in a grid, with
    one colour bar, a km scale bar per map and a note line (module docstring).

    Args:
        panel_width_in: width of one map [in]; default grows with the number of links.
        antialiased: smooth line edges (off for GIF frames: exact colours, smaller files).
        dpi: the resolution the figure will be saved at [1/in] (the gap between the two
            directions of a road is at least one pixel).
        colour_label, cmap: the colour bar's label and colour map, for another quantity in
            [0, 1] per cell in ``frames.ratio`` (shown in %; NaN cells are grey).
    """
    plt = pyplot()
    import matplotlib
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    colormap = matplotlib.colormaps[cmap].with_extremes(bad="0.8")

    if not times_s:
        raise ValueError("a density map needs at least one time")
    cells = sum(lk.cells for lk in scenario.links)
    if frames.ratio.shape[1] != cells:
        raise ValueError(f"the frames hold {frames.ratio.shape[1]} cells; the scenario has "
                         f"{cells}")
    layout = node_layout(scenario)
    geom = _geometry(scenario, layout)
    grid = _grid(layout, len(times_s), len(scenario.links), panel_width_in)
    segments, width = _segments(geom, grid, dpi)
    top = _MARGIN_IN + (_TITLE_IN if title else 0.0)
    fig_w = 2 * _MARGIN_IN + grid.cols * grid.panel_w_in + (grid.cols - 1) * _GAP_IN + _CBAR_IN
    fig_h = (top + grid.rows * (_PANEL_TITLE_IN + grid.panel_h_in)
             + (grid.rows - 1) * _GAP_IN + _NOTE_IN)
    fig = plt.figure(figsize=(fig_w, fig_h))
    norm = Normalize(0.0, 100.0)
    out = DensityMap(fig, [], [], [], [], [], ())
    few_nodes = len(scenario.nodes) <= 30
    # Few nodes: dots big enough for their ids; many: dots about a line wide.
    node_pt = max(10.0, 2.6 * float(np.median(width))) if few_nodes else (
        1.3 * float(np.median(width)))
    for i, t in enumerate(times_s):
        r, c = divmod(i, grid.cols)
        left = _MARGIN_IN + c * (grid.panel_w_in + _GAP_IN)
        bottom = fig_h - top - (r + 1) * (_PANEL_TITLE_IN + grid.panel_h_in) - r * _GAP_IN
        ax = fig.add_axes((left / fig_w, bottom / fig_h, grid.panel_w_in / fig_w,
                           grid.panel_h_in / fig_h))
        ax.set_xlim(grid.window_m[0], grid.window_m[1])
        ax.set_ylim(grid.window_m[2], grid.window_m[3])
        ax.set_xticks([])
        ax.set_yticks([])
        for spine in ax.spines.values():
            spine.set_color("0.75")
        lc = LineCollection(list(segments), linewidths=width, cmap=colormap, norm=norm,
                            capstyle="butt", antialiased=antialiased)
        ax.add_collection(lc)
        nodes = [ax.scatter(layout.xy_m[:, 0], layout.xy_m[:, 1], s=node_pt**2,
                            color=np.array(NODE_RGB) / 255.0, linewidths=0, zorder=3)]
        if few_nodes:
            nodes += [ax.annotate(n.id, (x, y), color="white", ha="center", va="center",
                                  fontsize=min(6.5, 0.6 * node_pt), zorder=4)
                      for n, (x, y) in zip(scenario.nodes, layout.xy_m, strict=True)]
        out.nodes.append(nodes)
        if not layout.automatic:
            _scale_bar(ax, grid)
        out.axes.append(ax)
        out.collections.append(lc)
        out.titles.append(ax.set_title("", fontsize=9))
        out.frames.append(0)
        out.show_frame(i, frames, frames.frame_at(float(t)))
    cax = fig.add_axes(((fig_w - _MARGIN_IN - _CBAR_IN + 0.3) / fig_w,
                        (fig_h - top - grid.panel_h_in - _PANEL_TITLE_IN) / fig_h,
                        0.15 / fig_w, grid.panel_h_in / fig_h))
    fig.colorbar(out.collections[0], cax=cax, label=colour_label)
    if title:
        fig.text(0.5, 1.0 - (_MARGIN_IN + 0.2) / fig_h, title, ha="center", va="center",
                 fontsize=11)
    notes = (AUTO_LAYOUT_NOTE,) if layout.automatic else ()
    foot = ["each direction of a road on its right-hand side; line width grows with lanes",
            *notes]
    fig.text(_MARGIN_IN / fig_w, (_NOTE_IN / 2) / fig_h, "\n".join(foot), fontsize=7,
             va="center", color="0.3")
    out.notes = notes
    return out


def plot_density_map(
    scenario: Scenario, frames: DensityFrames, path: Path | str, times_s: Sequence[float],
    title: str = "", dpi: int = 150, panel_width_in: float | None = None,
) -> DensityMap:
    """Write a PNG grid of density maps, one per time of ``times_s`` [s]
    (:func:`density_map_figure`), atomically. Returns what was drawn (the figure is closed)."""
    drawn = density_map_figure(scenario, frames, times_s, title, panel_width_in, dpi=dpi)
    save_png(drawn.figure, path, dpi=dpi)
    return drawn


def animate_density_map(
    scenario: Scenario, frames: DensityFrames, path: Path | str, max_frames: int = 60,
    fps: float = 8.0, title: str = "", dpi: int = 100, panel_width_in: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[DensityMap, int]:
    """Write an animated GIF of the density map over the whole horizon: ``max_frames`` frames
    evenly spread from the first to the last of ``frames`` (all of them if fewer), at ``fps``
    frames per second, one palette for every frame, atomically. ``progress(done, total)`` is
    called after each frame. Returns what was drawn and the file's size [bytes]."""
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    n = frames.times_s.size
    picks = [int(k) for k in np.unique(np.round(np.linspace(0, n - 1, min(max_frames, n))))]
    drawn = density_map_figure(scenario, frames, [float(frames.times_s[0])], title,
                               panel_width_in, antialiased=False, dpi=dpi)
    palette = gif_palette(CMAP, extra_rgb=[NODE_RGB])
    size = save_gif(drawn.figure, lambda k: drawn.show_frame(0, frames, k), picks, path,
                    fps=fps, palette_rgb=palette, dpi=dpi, progress=progress,
                    animated=[drawn.collections[0], *drawn.nodes[0], drawn.titles[0]])
    return drawn, size
