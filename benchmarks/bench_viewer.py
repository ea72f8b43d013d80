"""Viewer benchmark: a Chicago-Sketch-size run (2,176 links, 2,000 frames) in headless Chromium.

The network geometry (nodes, links, lengths, lanes, speeds) is Chicago-Sketch's; the scenario's
remaining link values (jam density, headways) and the whole time series are SYNTHETIC: no
simulation of Chicago runs here. Each link's density follows a smooth morning peak whose time
grows with the distance from the network's centre, speed and flow follow from a triangular
diagram, the AV headway changes every 10 steps, the AV share drifts slowly. Smooth series
compress well; ``--noise`` adds 5 % uniform noise per value to show the cost of series that do
not (a real run lies in between).

Prints: run-folder read time, page build time, page size, browser open time (navigation to the
first drawn frame, over ``--repeat`` cold loads), the drawing rate while playing at "every
screen refresh" (frames drawn per second, mean and max draw time per frame), and the full cost of
one frame including rasterisation (each draw followed by a pixel read, which waits for it).

    nice -n 10 python benchmarks/bench_viewer.py [--noise] [--bits 8|16] [--runs 2] [--keep DIR]

Needs pyarrow (links.parquet), playwright and /usr/bin/chromium.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from headway.core.scenarios.parse import parse_scenario
from headway.viz.viewer import (
    LinkSeries,
    NetworkSeries,
    ViewerOptions,
    build_viewer,
    read_run_folder,
    write_run_folder,
)
from headway.viz.viewer.browser import open_browser

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "uxsim" / "chicago-sketch"
if not DATA.is_dir():
    DATA = Path("/work/shared/data/uxsim/chicago-sketch")
FRAMES = 2000
DT_S = 5.0


def chicago_scenario() -> object:
    """Chicago-Sketch nodes and links (1 lane where the file gives none, as for 1,160 links);
    synthetic jam density and headways; one token OD."""
    with open(DATA / "nodes.csv", newline="") as fh:
        nodes = [{"id": r["name"], "x": float(r["x"]), "y": float(r["y"])} for r in csv.DictReader(fh)]
    with open(DATA / "links.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    links = [{"id": r["name"], "from": r["start_node"], "to": r["end_node"],
              "length_m": float(r["length"]), "lanes": float(r["number_of_lanes"] or 1),
              "free_flow_speed_mps": float(r["free_flow_speed"])} for r in rows]
    first = links[0]
    doc = {
        "name": "chicago-sketch-synthetic",
        "description": "Chicago-Sketch geometry with synthetic series (viewer benchmark)",
        "simulation": {"dt_s": DT_S, "horizon_steps": FRAMES, "link_model": "paper"},
        "defaults": {"jam_density_vpm_per_lane": 0.15, "human_headway_m": 25.0,
                     "av_headway_min_m": 10.0, "av_headway_max_m": 40.0},
        "nodes": nodes,
        "links": links,
        # Validation needs one OD; an explicit one-link path keeps it cheap.
        "demand": [{"origin": first["from"], "destination": first["to"], "av_share": 0.3,
                    "times_s": [0.0], "rates_vps": [0.1], "paths": [[first["id"]]]}],
    }
    return parse_scenario(doc, "chicago-sketch (benchmark)")


def synthetic_series(sc: object, noise: bool, seed: int = 0) -> tuple[LinkSeries, NetworkSeries]:
    rng = np.random.default_rng(seed)
    links = sc.links  # type: ignore[attr-defined]
    pos = {n.id: (n.x_m, n.y_m) for n in sc.nodes}  # type: ignore[attr-defined]
    mid = np.array([[(pos[lk.from_node][0] + pos[lk.to_node][0]) / 2,
                     (pos[lk.from_node][1] + pos[lk.to_node][1]) / 2] for lk in links])
    r = np.linalg.norm(mid - mid.mean(axis=0), axis=1)
    r /= r.max()
    t = np.arange(FRAMES)[:, None] / FRAMES
    peak_t = 0.25 + 0.45 * (1.0 - r)[None, :]  # the outskirts fill first, the centre later
    amp = rng.uniform(0.2, 0.95, size=len(links))[None, :]
    ratio = 0.03 + amp * np.exp(-(((t - peak_t) / 0.12) ** 2))
    if noise:
        ratio = ratio * rng.uniform(0.95, 1.05, size=ratio.shape)
    jam = np.array([lk.jam_density_vpm for lk in links])[None, :]
    vf = np.array([lk.free_flow_speed_mps for lk in links])[None, :]
    density = ratio * jam
    crit = np.array([lk.lanes / lk.human_headway_m for lk in links])[None, :]
    flow = np.minimum(vf * density, vf * crit * (jam - density) / (jam - crit))
    speed = flow / density
    steps = np.arange(FRAMES)
    headway = np.repeat(rng.uniform(10.0, 40.0, size=(FRAMES // 10 + 1, len(links))), 10, axis=0)
    share = np.clip(0.3 + 0.1 * np.sin(2 * np.pi * (t * 3 + r[None, :])), 0, 1)
    av = density * np.array([lk.length_m for lk in links])[None, :] * share
    hu = density * np.array([lk.length_m for lk in links])[None, :] - av
    series = LinkSeries(
        step=steps, time_s=steps * DT_S, av_veh=av, human_veh=hu, density_vpm=density,
        critical_density_vpm=np.broadcast_to(crit, density.shape).copy(), flow_vps=flow,
        speed_mps=speed, latency_s=np.array([lk.length_m for lk in links])[None, :] / speed,
        av_headway_m=headway[:FRAMES], av_share=share,
    )
    veh = (av + hu).sum(axis=1)
    network = NetworkSeries(
        step=steps, time_s=steps * DT_S, ttt_so_far_veh_h=np.cumsum(veh) * DT_S / 3600.0,
        vehicles_in_network=veh, vehicles_queued=0.1 * veh * np.sin(np.pi * t[:, 0]),
        vehicles_entered=np.full(FRAMES, 10.0), vehicles_exited=np.full(FRAMES, 10.0),
    )
    return series, network


def measure_browser(html_path: Path, repeat: int, play_s: float) -> dict[str, float]:
    """Cold loads (a fresh browser and profile each), then playback on the last one."""
    opens, perf_opens = [], []
    stats: dict[str, float] = {}
    for i in range(repeat):
        with open_browser(1400, 1000) as ctx:
            page = ctx.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e, errors=errors: errors.append(str(e)))
            t0 = time.perf_counter()
            page.goto(html_path.as_uri(), wait_until="load", timeout=60_000)
            page.evaluate("window.headwayViewer.ready")
            opens.append(time.perf_counter() - t0)
            perf_opens.append(page.evaluate("window.headwayViewer.readyMs") / 1000.0)
            if errors:
                raise SystemExit(f"page error: {errors[0]}")
            if i == repeat - 1:
                stats = page.evaluate(PLAY_JS, play_s * 1000)
    return {"open_s_median": statistics.median(opens), "open_s_max": max(opens),
            "ready_perf_s_median": statistics.median(perf_opens), **stats}


# Play at "every screen refresh" for ms milliseconds; count the frames drawn.
PLAY_JS = """async (ms) => {
  const v = window.headwayViewer;
  document.getElementById('hw-speed').value = '0';
  v.stats = {draws: 0, drawMs: 0, maxDrawMs: 0};
  const t0 = performance.now();
  v.setPlaying(true);
  await new Promise((r) => setTimeout(r, ms));
  v.setPlaying(false);
  const dt = (performance.now() - t0) / 1000;
  const n = 200, t1 = performance.now();
  for (let i = 0; i < n; i++) v.drawNow((i * 7) % v.times.length);
  return {fps: v.stats.draws / dt, mean_ms: v.stats.drawMs / v.stats.draws,
          max_ms: v.stats.maxDrawMs, frames: v.stats.draws,
          raster_ms: (performance.now() - t1) / n};
}"""


def print_browser(html_path: Path, repeat: int, play_s: float) -> None:
    """Open ``html_path`` ``repeat`` times cold, play it, and print the figures."""
    b = measure_browser(html_path, repeat, play_s)
    print(f"open (navigation -> first frame drawn), median of {repeat} cold loads "
          f"{b['open_s_median']:.2f} s (max {b['open_s_max']:.2f} s; page clock "
          f"{b['ready_perf_s_median']:.2f} s)")
    print(f"playing: {b['fps']:.1f} frames/s drawn over {play_s:g} s ({b['frames']} frames), "
          f"draw {b['mean_ms']:.1f} ms mean, {b['max_ms']:.1f} ms max")
    print(f"one frame drawn and rastered (pixels read back), mean of 200: {b['raster_ms']:.1f} ms "
          f"(= {1000 / b['raster_ms']:.0f} frames/s at most)")


def run_benchmark(args: argparse.Namespace, work: Path) -> None:
    sc = chicago_scenario()
    t_write = t_read = 0.0
    runs = []
    for i in range(args.runs):
        series, network = synthetic_series(sc, args.noise, seed=i)
        run_dir = work / f"run{i + 1}"
        t = time.perf_counter()
        write_run_folder(run_dir, sc, {"ttt_veh_h": float(network.ttt_so_far_veh_h[-1])},
                         series, network, links_format="parquet")
        t_write += time.perf_counter() - t
        t = time.perf_counter()
        runs.append(read_run_folder(run_dir))
        t_read += time.perf_counter() - t
    t = time.perf_counter()
    page = build_viewer(runs, ViewerOptions(bits=args.bits))
    t_build = time.perf_counter() - t
    html_path = work / "view.html"
    html_path.write_text(page.html, encoding="utf-8")
    size = html_path.stat().st_size
    links, cells = len(sc.links), series.density_vpm.shape[1]
    print(f"network: {links} links, {cells} cells, {len(sc.nodes)} nodes; {FRAMES} frames; "
          f"series synthetic ({'noisy' if args.noise else 'smooth'}); {args.runs} run(s)")
    print(f"write run folder(s) (parquet) {t_write:6.2f} s")
    print(f"read run folder(s)           {t_read:7.2f} s")
    print(f"build page                   {t_build:7.2f} s")
    print(f"page size                    {size / 1e6:7.2f} MB  ({html_path})")
    print_browser(html_path, args.repeat, args.play_s)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--noise", action="store_true", help="5 %% noise on every value")
    ap.add_argument("--bits", type=int, default=None, choices=(8, 16))
    ap.add_argument("--runs", type=int, default=1, choices=(1, 2), help="runs side by side")
    ap.add_argument("--repeat", type=int, default=3, help="cold page loads to time")
    ap.add_argument("--play-s", type=float, default=5.0, help="seconds of playback to time")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run folder and page here")
    ap.add_argument("--page", type=Path, default=None,
                    help="time this existing page (e.g. a real run's view.html) instead")
    args = ap.parse_args(argv)

    if args.page is not None:
        print(f"page {args.page}: {args.page.stat().st_size / 1e6:.2f} MB")
        print_browser(args.page.resolve(), args.repeat, args.play_s)
        return 0
    if args.keep is not None:
        run_benchmark(args, args.keep)
    else:
        with tempfile.TemporaryDirectory(prefix="bench-viewer-") as work:
            run_benchmark(args, Path(work))
    return 0


if __name__ == "__main__":
    sys.exit(main())
