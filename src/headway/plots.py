"""Figures. matplotlib is imported inside each function (Agg backend), never at package import.

Every figure is written atomically (rendered to memory, then temp file + rename).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from headway.dynamics import Rollout
from headway.io import atomic_write_bytes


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


def heatmap_axes(ax: Any, result: Rollout, index: int = 0, title: str = "") -> Any:
    """Draw the paper-style density heat map (links x time, green free flow to red jam)."""
    ratio = link_density_ratio(result, index)
    p = result.params
    T = ratio.shape[1]
    extent = (0.0, T * p.dt_s / 60.0, ratio.shape[0] - 0.5, -0.5)
    im = ax.imshow(
        ratio, aspect="auto", cmap="RdYlGn_r", vmin=0.0, vmax=1.0, extent=extent,
        interpolation="nearest",
    )
    ax.set_yticks(range(p.network.num_links))
    ax.set_yticklabels([f"link {lid}" for lid in p.network.link_ids])
    ax.set_xlabel("time [min]")
    if title:
        ax.set_title(title)
    return im


def plot_heatmap(result: Rollout, path: Path | str, title: str = "", index: int = 0) -> None:
    """Write a density heat map PNG: link density / jam density over time."""
    plt = _pyplot()
    n_links = result.params.network.num_links
    fig, ax = plt.subplots(figsize=(8, 0.45 * n_links + 1.6))
    im = heatmap_axes(ax, result, index, title)
    fig.colorbar(im, ax=ax, label="density / jam density")
    _save(fig, path)


def plot_heatmap_comparison(
    results: Sequence[Rollout], labels: Sequence[str], path: Path | str, title: str = ""
) -> None:
    """Stack several heat maps (e.g. constant vs learned headway, the paper's Fig. 5)."""
    plt = _pyplot()
    n_links = results[0].params.network.num_links
    fig, axes = plt.subplots(
        len(results), 1, figsize=(8, (0.45 * n_links + 1.2) * len(results)), squeeze=False,
        sharex=True,
    )
    im = None
    for ax, res, label in zip(axes[:, 0], results, labels, strict=True):
        im = heatmap_axes(ax, res, 0, label)
    fig.colorbar(im, ax=axes[:, 0].tolist(), label="density / jam density")
    if title:
        fig.suptitle(title)
    _save(fig, path)


def plot_headways(result: Rollout, path: Path | str, title: str = "", index: int = 0) -> None:
    """AV headway [m] applied per link over time."""
    plt = _pyplot()
    p = result.params
    t_min = np.arange(p.horizon_steps) * p.dt_s / 60.0
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for li, lid in enumerate(p.network.link_ids):
        ax.step(t_min, result.headway_m[:, index, li], where="post", label=f"link {lid}")
    ax.set_xlabel("time [min]")
    ax.set_ylabel("AV headway [m]")
    ax.legend(ncol=4, fontsize=8)
    if title:
        ax.set_title(title)
    _save(fig, path)
