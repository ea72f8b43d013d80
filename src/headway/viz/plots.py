"""Figures: heat maps, headways, demand, sweeps and optimiser convergence, and the two writers
of every figure, :func:`save_png` and :func:`save_gif`. matplotlib is imported inside each
function (Agg backend), never at package import.

Every figure is rendered to memory and written with :func:`headway.core.files.atomic_write_bytes`.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from headway.core.arrays.params import Params
from headway.core.files import atomic_write_bytes
from headway.core.simulation.dynamics import Rollout
from headway.core.simulation.series import cell_density_ratio, link_density_ratio

#: Rows of a heat map that get a label each; beyond, every n-th row is labelled and the rows
#: get thinner, so that a large network's figure stays a page high.
_MAX_ROW_LABELS = 40


def pyplot() -> Any:
    """matplotlib.pyplot with the Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig: Any, path: Path | str, dpi: int = 120) -> None:
    """Render ``fig`` as PNG in memory, write it atomically, close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    pyplot().close(fig)


def gif_palette(cmap: str, levels: int = 175, greys: int = 80,
                extra_rgb: Sequence[tuple[int, int, int]] = ()) -> np.ndarray:
    """(n, 3) uint8 GIF palette (n <= 256): ``levels`` colours of the colour map ``cmap``,
    ``greys`` greys from black to white (text, frames, antialiased edges) and ``extra_rgb``.
    One palette for every frame keeps a value's colour the same in all of them."""
    import matplotlib

    ramp = matplotlib.colormaps[cmap](np.linspace(0.0, 1.0, levels))[:, :3]
    grey = np.repeat(np.linspace(0.0, 1.0, greys)[:, None], 3, axis=1)
    rgb = np.concatenate([np.round(np.vstack([ramp, grey]) * 255.0),
                          np.asarray(extra_rgb, dtype=float).reshape(-1, 3)])
    if rgb.shape[0] > 256:
        raise ValueError(f"a GIF palette holds at most 256 colours, got {rgb.shape[0]}")
    return rgb.astype(np.uint8)


def save_gif(
    fig: Any, draw: Callable[[int], None], frames: Sequence[int], path: Path | str,
    fps: float = 8.0, palette_rgb: np.ndarray | None = None, dpi: int = 100,
    progress: Callable[[int, int], None] | None = None, animated: Sequence[Any] = (),
) -> int:
    """Render an animated GIF in memory and write it atomically (honouring the umask), then
    close ``fig``. Each frame is ``draw(k)`` for k in ``frames``, then a redraw of the canvas.

    Args:
        fps: frames per second [1/s] (GIF stores whole hundredths of a second per frame).
        palette_rgb: (n, 3) uint8 colours every frame is mapped to (:func:`gif_palette`);
            default an adaptive palette per frame.
        progress: called as ``progress(frames_done, frames_total)`` after each frame.
        animated: if given, the only artists ``draw`` changes: the rest of the figure is
            drawn once and each frame redraws just these over it (several times faster).

    Returns:
        The size of the file written [bytes].
    """
    from PIL import Image

    fig.set_dpi(dpi)
    pal = None
    if palette_rgb is not None:
        pal = Image.new("P", (1, 1))
        flat = np.zeros((256, 3), dtype=np.uint8)
        flat[: len(palette_rgb)] = palette_rgb
        flat[len(palette_rgb):] = palette_rgb[-1]  # pad with a used colour, never picked alone
        pal.putpalette(flat.ravel().tolist())
    canvas = fig.canvas
    background = None
    if animated:
        for artist in animated:
            artist.set_animated(True)  # left out of a full draw
        canvas.draw()
        background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for i, k in enumerate(frames):
        draw(k)
        if background is None:
            canvas.draw()
        else:
            canvas.restore_region(background)
            for artist in animated:
                fig.draw_artist(artist)
        rgb = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3])
        images.append(rgb.quantize(palette=pal, dither=Image.Dither.NONE) if pal is not None
                      else rgb.quantize(256, dither=Image.Dither.NONE))
        if progress is not None:
            progress(i + 1, len(frames))
    pyplot().close(fig)
    if not images:
        raise ValueError("an animation needs at least one frame")
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], loop=0,
                   duration=max(20, round(1000.0 / fps / 10.0) * 10))
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    return len(data)


def heatmap_axes(
    ax: Any, ratio: np.ndarray, link_ids: Sequence[str], dt_s: float, title: str = "",
    paper_time_factor: float | None = None, row_labels: Sequence[str] | None = None,
) -> Any:
    """Draw the paper-style density heat map of ``ratio`` (rows, T) = density / jam density at
    the end of each step: links (or cells) x time, green free flow to red jam.

    Args:
        paper_time_factor: if given, a second time axis on top in the paper's minutes, this
            factor times ours (``braess-paper`` is the paper's system with time rescaled by 60,
            docs/model.md).
        row_labels: labels of the rows; default ``link <id>``.
    """
    T = ratio.shape[1]
    extent = (0.0, T * dt_s / 60.0, ratio.shape[0] - 0.5, -0.5)
    im = ax.imshow(
        ratio, aspect="auto", cmap="RdYlGn_r", vmin=0.0, vmax=1.0, extent=extent,
        interpolation="nearest",
    )
    labels = list(row_labels) if row_labels is not None else [f"link {lid}" for lid in link_ids]
    every = -(-len(labels) // _MAX_ROW_LABELS)  # past that many rows, label every n-th
    ax.set_yticks(range(0, len(labels), every))
    ax.set_yticklabels(labels[::every])
    ax.set_xlabel("time [min]")
    if paper_time_factor is not None:
        k = float(paper_time_factor)
        top = ax.secondary_xaxis("top", functions=(lambda t: t * k, lambda t: t / k))
        top.set_xlabel(f"the paper's time [min] = ours × {k:g} (time rescaled, docs/model.md)",
                       fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return im


def plot_heatmap(result: Rollout, path: Path | str, title: str = "", index: int = 0,
                 paper_time_factor: float | None = None) -> None:
    """Write a density heat map PNG: link density / jam density over time."""
    p = result.params
    plot_heatmaps([link_density_ratio(result, index)], [title], p.network.link_ids, p.dt_s, path,
                  paper_time_factor=paper_time_factor)


def plot_cell_heatmap(result: Rollout, path: Path | str, title: str = "",
                      index: int = 0) -> None:
    """Write a per-cell density heat map PNG (one row per cell, upstream cell first within
    each link): under CTM a queue spilling back cell by cell shows, where the per-link map
    averages it away."""
    net = result.params.network
    labels = [f"link {net.link_ids[li]} cell {c}"
              for li, c in zip(net.cell_link, net.cell_index_in_link, strict=True)]
    plot_heatmaps([cell_density_ratio(result, index)], [title], net.link_ids,
                  result.params.dt_s, path, row_labels=labels)


def plot_heatmaps(
    ratios: Sequence[np.ndarray], labels: Sequence[str], link_ids: Sequence[str], dt_s: float,
    path: Path | str, title: str = "", paper_time_factor: float | None = None,
    row_labels: Sequence[str] | None = None,
) -> None:
    """Stack heat maps of (rows, T) density ratios (e.g. constant vs learned headway, the
    paper's Fig. 5) with one colour bar (arguments: :func:`heatmap_axes`)."""
    plt = pyplot()
    n_rows = len(row_labels) if row_labels is not None else len(link_ids)
    extra = 0.6 if paper_time_factor is not None else 0.0
    rows_in = min(0.45 * n_rows, 0.45 * _MAX_ROW_LABELS)  # big networks: thinner rows
    fig, axes = plt.subplots(
        len(ratios), 1, figsize=(8, (rows_in + 1.2 + extra) * len(ratios)), squeeze=False,
        sharex=True, layout="constrained",
    )
    im = None
    for i, (ax, ratio, label) in enumerate(zip(axes[:, 0], ratios, labels, strict=True)):
        im = heatmap_axes(ax, np.asarray(ratio), link_ids, dt_s, label, paper_time_factor,
                          row_labels)
        if i < len(ratios) - 1:
            ax.set_xlabel("")  # one time axis at the bottom
    fig.colorbar(im, ax=axes[:, 0].tolist(), label="density / jam density")
    if title:
        fig.suptitle(title)
    save_png(fig, path)


def plot_headways(
    headway_m: np.ndarray, link_ids: Sequence[str], dt_s: float, path: Path | str,
    title: str = "",
) -> None:
    """AV headway [m] applied per link over time, from a (T, L) array."""
    plt = pyplot()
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
    save_png(fig, path)


def plot_demand(params: Params, path: Path | str, title: str = "") -> None:
    """Demand profile of every OD pair [veh/s] over time [min] (the paper's Fig. 4)."""
    plt = pyplot()
    t_min = np.arange(params.horizon_steps + 1) * params.dt_s / 60.0
    fig, ax = plt.subplots(figsize=(6, 3))
    for w, name in enumerate(params.network.od_names):
        ax.plot(t_min, params.demand_vps[:, w], label=name)
    ax.set_xlabel("time [min]")
    ax.set_ylabel("demand [veh/s]")
    ax.legend(fontsize=8)
    ax.set_title(title or "demand")
    save_png(fig, path)


def plot_sweep(
    x: Sequence[float], learned_mean: Sequence[float], learned_std: Sequence[float],
    baselines: dict[str, Sequence[float]], path: Path | str, xlabel: str, title: str,
    logx: bool = False, extra: dict[str, Sequence[float]] | None = None,
    seeds: Sequence[int] = (),
) -> None:
    """TTT [veh·h] against a swept parameter: learned policy mean ± std, baselines dashed.
    ``seeds`` is the number of seeds behind each point, as the results hold them: the legend
    states it (a range when the points differ); no error bars when every point has one."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    mean, std = np.asarray(learned_mean), np.asarray(learned_std)
    lo, hi = (min(seeds), max(seeds)) if len(seeds) else (1, 1)
    if hi < 2:
        ax.plot(x, mean, marker="o", label="learned policy (one seed)")
    else:
        count = f"{lo}" if lo == hi else f"{lo}–{hi}"
        ax.errorbar(x, mean, yerr=std, marker="o", capsize=3,
                    label=f"learned policy (mean ± std over {count} seeds)")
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
    save_png(fig, path)


def plot_convergence(curves: Sequence[tuple[str, np.ndarray, np.ndarray]], path: Path | str,
                     ylabel: str, references: dict[str, float] | None = None,
                     title: str = "") -> None:
    """Best objective so far vs evaluations, one step curve per ``(label, evaluations, best)``
    (e.g. :meth:`headway.control.optimize.OptimizeResult.curves`), reference values dashed."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, ev, best in curves:
        ax.step(ev, best, where="post", label=label)
    styles = ["--", ":", "-."]
    for i, (name, value) in enumerate((references or {}).items()):
        if math.isfinite(value):
            ax.axhline(value, linestyle=styles[i % len(styles)], color=f"C{i + 2}",
                       label=f"{name} {value:.2f}")
    ax.set_xlabel("evaluations (simulated episodes)")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_png(fig, path)
