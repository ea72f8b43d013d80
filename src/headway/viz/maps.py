"""Network drawings: nodes and links, coloured by a per-link value, and their animation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from headway.core.arrays.network import Network
from headway.core.arrays.params import Params
from headway.core.scenarios.scenario import Scenario
from headway.viz.network_map import node_layout
from headway.viz.plots import pyplot, save_gif, save_png

__all__ = ["animate_densities", "draw_network_axes", "plot_headway_map", "plot_network"]


def _node_positions(scenario: Scenario) -> dict[str, tuple[float, float]]:
    """Node coordinates [km]: from the scenario, else laid out automatically
    (:func:`headway.viz.network_map.node_layout`)."""
    xy_km = node_layout(scenario).xy_m / 1000.0
    return {n.id: (float(x), float(y)) for n, (x, y) in zip(scenario.nodes, xy_km, strict=True)}


def draw_network_axes(
    ax: Any, scenario: Scenario, link_values: np.ndarray | None = None, cmap: str = "RdYlGn_r",
    labels: bool = True,
) -> list[Any]:
    """Draw nodes and links (curved so that opposite and parallel links stay apart), coloured by
    ``link_values`` in [0, 1] if given (e.g. density / jam density), with link and node ids if
    ``labels``. Returns the link arrows."""
    import matplotlib
    from matplotlib.patches import FancyArrowPatch

    pos = _node_positions(scenario)
    colormap = matplotlib.colormaps[cmap]
    seen: dict[tuple[str, str], int] = {}
    arrows = []
    for li, lk in enumerate(scenario.links):
        key = (lk.from_node, lk.to_node)
        rank = seen.get(key, 0)
        seen[key] = rank + 1
        colour = "0.3" if link_values is None else colormap(float(np.clip(link_values[li], 0, 1)))
        arrow = FancyArrowPatch(
            pos[lk.from_node], pos[lk.to_node], arrowstyle="-|>", mutation_scale=14,
            connectionstyle=f"arc3,rad={0.08 + 0.15 * rank}", color=colour,
            linewidth=1.0 + 0.8 * lk.lanes ** 0.5, shrinkA=9, shrinkB=9,
        )
        ax.add_patch(arrow)
        arrows.append(arrow)
        if not labels:
            continue
        (x0, y0), (x1, y1) = pos[lk.from_node], pos[lk.to_node]
        ax.annotate(
            lk.id, ((x0 + x1) / 2, (y0 + y1) / 2), fontsize=9, ha="center", va="center",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
        )
    for nid, (x, y) in pos.items():
        ax.plot(x, y, "o", ms=16 if labels else 4, color="#2b4c7e")
        if labels:
            ax.annotate(nid, (x, y), color="white", ha="center", va="center", fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.15)
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    return arrows


def plot_network(scenario: Scenario, network: Network, path: Path | str) -> None:
    """The network drawing with its links, and its paths listed beside it."""
    plt = pyplot()
    fig, (ax, ax_text) = plt.subplots(1, 2, figsize=(9, 4), width_ratios=[3, 1])
    draw_network_axes(ax, scenario)
    ax.set_title(scenario.name)
    ax_text.axis("off")
    lines = ["paths (link ids):"] + [f"  {i}: {n}" for i, n in enumerate(network.path_names())]
    ax_text.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=9)
    save_png(fig, path)


def animate_densities(
    scenario: Scenario, ratio: np.ndarray, dt_s: float, path: Path | str, frames: int = 40,
) -> None:
    """Animated GIF of link density / jam density, ``ratio`` (L, T), on the network drawing
    (small networks: labelled, curved links; big ones: :mod:`headway.viz.network_map`)."""
    plt = pyplot()
    import matplotlib

    ratio = np.asarray(ratio)
    T = ratio.shape[1]
    picks = np.unique(np.linspace(0, T - 1, min(frames, T)).astype(int))
    colormap = matplotlib.colormaps["RdYlGn_r"]
    fig, ax = plt.subplots(figsize=(6, 4))
    arrows = draw_network_axes(ax, scenario, ratio[:, 0])
    fig.colorbar(
        matplotlib.cm.ScalarMappable(cmap=colormap), ax=ax, label="density / jam density"
    )

    def draw(k: int) -> None:
        # Only colours change between frames; redrawing the patches would cost 10x more.
        for arrow, value in zip(arrows, ratio[:, k], strict=True):
            arrow.set_color(colormap(float(np.clip(value, 0.0, 1.0))))
        minutes = k * dt_s / 60.0
        ax.set_title(f"{scenario.name}: t = {minutes:.1f} min")

    save_gif(fig, draw, [int(k) for k in picks], path, fps=6.0)


def plot_headway_map(
    scenario: Scenario, params: Params, headway_m: np.ndarray, path: Path | str,
    times_s: list[float] | None = None, panels: int = 4, title: str | None = None,
) -> None:
    """The AV headway on the network map at a few times (the drawing of
    :func:`headway.viz.network_map.density_map_figure`): one map per time, each controllable
    link coloured by where its headway lies in its range, ``(β − β_min) / (β_max − β_min)``
    (0 = minimum, 1 = maximum); other links grey.

    Args:
        headway_m: (T, L) AV headway applied per step [m] (e.g. ``Rollout.headway_m[:, 0]``);
            or (D, L) one row per decision, taken as held for ``control_interval_steps``.
        times_s: the times to draw [s]; default ``panels`` times spread over the horizon.
    """
    from headway.viz.network_map import DensityFrames, density_map_figure

    net = params.network
    h = np.asarray(headway_m, dtype=float)
    step_s = params.dt_s if h.shape[0] == params.horizon_steps else (
        params.dt_s * params.control_interval_steps)
    if times_s is None:
        times_s = list(np.linspace(0.0, (h.shape[0] - 1) * step_s, panels))
    span = np.where(net.link_av_headway_max_m > net.link_av_headway_min_m,
                    net.link_av_headway_max_m - net.link_av_headway_min_m, 1.0)
    frac = np.clip((h - net.link_av_headway_min_m) / span, 0.0, 1.0)  # (rows, L)
    frac[:, ~np.asarray(net.link_controllable)] = np.nan
    # One value per cell: a link's headway on each of its cells.
    frames = DensityFrames(np.arange(h.shape[0]) * step_s, frac[:, net.cell_link])
    drawn = density_map_figure(scenario, frames, times_s, title or "",
                               colour_label="AV headway in its range [%]\n(0 = minimum, "
                                            "100 = maximum; grey: not controlled)",
                               cmap="viridis")
    save_png(drawn.figure, path)
