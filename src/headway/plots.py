"""Figures. matplotlib is imported inside each function (Agg backend), never at package import.

Every figure is written atomically (rendered to memory, then temp file + rename).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from headway.core.dynamics import Rollout
from headway.core.files import atomic_write_bytes


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path | str, dpi: int = 120) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    _pyplot().close(fig)


def link_density_ratio(result: Rollout, index: int = 0) -> np.ndarray:
    """(L, T) link density over jam density [0-1] of batch member ``index``, from cell totals."""
    net = result.params.network
    veh = result.cell_av_veh[:, index] + result.cell_human_veh[:, index]  # (T, K)
    link_veh = np.zeros((veh.shape[0], net.num_links))
    np.add.at(link_veh, (slice(None), net.cell_link), veh)
    return (link_veh / (net.link_jam_density_vpm * net.link_length_m)).T


def heatmap_axes(
    ax: Any, ratio: np.ndarray, link_ids: Sequence[str], dt_s: float, title: str = ""
) -> Any:
    """Draw the paper-style density heat map of ``ratio`` (L, T) = link density / jam density:
    links x time, green free flow to red jam."""
    T = ratio.shape[1]
    extent = (0.0, T * dt_s / 60.0, ratio.shape[0] - 0.5, -0.5)
    im = ax.imshow(
        ratio, aspect="auto", cmap="RdYlGn_r", vmin=0.0, vmax=1.0, extent=extent,
        interpolation="nearest",
    )
    ax.set_yticks(range(len(link_ids)))
    ax.set_yticklabels([f"link {lid}" for lid in link_ids])
    ax.set_xlabel("time [min]")
    if title:
        ax.set_title(title)
    return im


def plot_heatmap(result: Rollout, path: Path | str, title: str = "", index: int = 0) -> None:
    """Write a density heat map PNG: link density / jam density over time."""
    p = result.params
    plot_heatmaps([link_density_ratio(result, index)], [title], p.network.link_ids, p.dt_s, path)


def plot_heatmaps(
    ratios: Sequence[np.ndarray], labels: Sequence[str], link_ids: Sequence[str], dt_s: float,
    path: Path | str, title: str = "",
) -> None:
    """Stack heat maps of (L, T) density ratios (e.g. constant vs learned headway, the
    paper's Fig. 5) with one colour bar."""
    plt = _pyplot()
    n_links = len(link_ids)
    fig, axes = plt.subplots(
        len(ratios), 1, figsize=(8, (0.45 * n_links + 1.2) * len(ratios)), squeeze=False,
        sharex=True,
    )
    im = None
    for ax, ratio, label in zip(axes[:, 0], ratios, labels, strict=True):
        im = heatmap_axes(ax, np.asarray(ratio), link_ids, dt_s, label)
    fig.colorbar(im, ax=axes[:, 0].tolist(), label="density / jam density")
    if title:
        fig.suptitle(title)
    _save(fig, path)


def plot_headways(
    headway_m: np.ndarray, link_ids: Sequence[str], dt_s: float, path: Path | str,
    title: str = "",
) -> None:
    """AV headway [m] applied per link over time, from a (T, L) array."""
    plt = _pyplot()
    h = np.asarray(headway_m)
    t_min = np.arange(h.shape[0]) * dt_s / 60.0
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for li, lid in enumerate(link_ids):
        ax.step(t_min, h[:, li], where="post", label=f"link {lid}")
    ax.set_xlabel("time [min]")
    ax.set_ylabel("AV headway [m]")
    ax.legend(ncol=4, fontsize=8)
    if title:
        ax.set_title(title)
    _save(fig, path)


def plot_demand(params: Any, path: Path | str, title: str = "") -> None:
    """Demand profile of every OD pair [veh/s] over time [min] (the paper's Fig. 4)."""
    plt = _pyplot()
    t_min = np.arange(params.horizon_steps + 1) * params.dt_s / 60.0
    fig, ax = plt.subplots(figsize=(6, 3))
    for w, name in enumerate(params.network.od_names):
        ax.plot(t_min, params.demand_vps[:, w], label=name)
    ax.set_xlabel("time [min]")
    ax.set_ylabel("demand [veh/s]")
    ax.legend(fontsize=8)
    ax.set_title(title or "demand")
    _save(fig, path)


def _node_positions(scenario: Any) -> dict[str, tuple[float, float]]:
    """Node coordinates [km]: from the scenario, else a spring layout."""
    if all(n.x_m is not None and n.y_m is not None for n in scenario.nodes):
        return {n.id: (n.x_m / 1000.0, n.y_m / 1000.0) for n in scenario.nodes}
    import networkx as nx

    g = nx.DiGraph()
    g.add_edges_from((lk.from_node, lk.to_node) for lk in scenario.links)
    pos = nx.spring_layout(g, seed=0)
    return {k: (float(v[0]), float(v[1])) for k, v in pos.items()}


def draw_network_axes(
    ax: Any, scenario: Any, link_values: np.ndarray | None = None, cmap: str = "RdYlGn_r",
) -> list[Any]:
    """Draw nodes and links (curved so that opposite and parallel links stay apart), coloured by
    ``link_values`` in [0, 1] if given (e.g. density / jam density). Returns the link arrows."""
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
        (x0, y0), (x1, y1) = pos[lk.from_node], pos[lk.to_node]
        ax.annotate(
            lk.id, ((x0 + x1) / 2, (y0 + y1) / 2), fontsize=9, ha="center", va="center",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
        )
    for nid, (x, y) in pos.items():
        ax.plot(x, y, "o", ms=16, color="#2b4c7e")
        ax.annotate(nid, (x, y), color="white", ha="center", va="center", fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.15)
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    return arrows


def plot_network(scenario: Any, network: Any, path: Path | str) -> None:
    """The network drawing with its links, and its paths listed beside it."""
    plt = _pyplot()
    fig, (ax, ax_text) = plt.subplots(1, 2, figsize=(9, 4), width_ratios=[3, 1])
    draw_network_axes(ax, scenario)
    ax.set_title(scenario.name)
    ax_text.axis("off")
    lines = ["paths (link ids):"] + [f"  {i}: {n}" for i, n in enumerate(network.path_names())]
    ax_text.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=9)
    _save(fig, path)


def animate_densities(
    scenario: Any, ratio: np.ndarray, dt_s: float, path: Path | str, frames: int = 40,
) -> None:
    """Animated GIF of link density / jam density, ``ratio`` (L, T), on the network drawing."""
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter

    ratio = np.asarray(ratio)
    T = ratio.shape[1]
    picks = np.unique(np.linspace(0, T - 1, min(frames, T)).astype(int))
    import matplotlib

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

    anim = FuncAnimation(fig, draw, frames=list(picks), interval=150)
    tmp = Path(path).with_suffix(".tmp.gif")
    anim.save(tmp, writer=PillowWriter(fps=6))
    plt.close(fig)
    tmp.replace(path)


def plot_sweep(
    x: Sequence[float], learned_mean: Sequence[float], learned_std: Sequence[float],
    baselines: dict[str, Sequence[float]], path: Path | str, xlabel: str, title: str,
    logx: bool = False, extra: dict[str, Sequence[float]] | None = None,
) -> None:
    """TTT [veh·h] against a swept parameter: learned policy mean ± std, baselines dashed."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    mean, std = np.asarray(learned_mean), np.asarray(learned_std)
    ax.errorbar(x, mean, yerr=std, marker="o", capsize=3, label="learned policy (mean ± std)")
    for name, ys in baselines.items():
        ax.plot(x, ys, "--", marker=".", label=name)
    for name, ys in (extra or {}).items():
        ax.plot(x, ys, ":", marker="x", label=name)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("TTT [veh·h]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    _save(fig, path)
