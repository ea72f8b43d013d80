"""Benchmark of the k-shortest-path enumeration (headway.core.scenarios.paths).

Times, on one core:
- numba compilation (a fresh cache folder) and loading the compiled cache, each in a new process;
- k = 4 paths per OD pair, compiled code warm, on UXsim's Chicago-Sketch (cost = length /
  free-flow speed), TNTP Chicago-Sketch (zones 1-387 not passed through), TNTP Sioux Falls;
- networkx's Yen (``shortest_simple_paths``, one call per OD pair, on the one-node-per-link
  graph the path enumeration of earlier versions used) on Sioux Falls, for the speed-up.

Run: ``nice -n 10 python benchmarks/bench_paths.py [--repeat 3] [--data ../shared/data]``.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from itertools import islice
from pathlib import Path

import networkx as nx
import numpy as np

from headway.assignment.tntp import read_tntp_network, read_tntp_trips
from headway.core.scenarios.paths import k_shortest_paths

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

_FIRST_CALL = """
import time
t0 = time.perf_counter()
from headway.core.scenarios.paths import k_shortest_paths
t1 = time.perf_counter()
k_shortest_paths(3, [0, 1, 0], [1, 2, 2], [1.0, 1.0, 3.0], [0], [2], 2)
t2 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f}")
"""


def first_call_s(cache_dir: str) -> tuple[float, float]:
    """(import [s], first call [s]) in a new process using ``cache_dir`` as numba's cache."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1])


def uxsim_chicago(data: Path) -> tuple:
    folder = data / "uxsim" / "chicago-sketch"
    with open(folder / "nodes.csv", newline="") as f:
        index = {row["name"]: i for i, row in enumerate(csv.DictReader(f))}
    with open(folder / "links.csv", newline="") as f:
        links = list(csv.DictReader(f))
    with open(folder / "demand.csv", newline="") as f:
        demand = list(csv.DictReader(f))
    lfrom = np.array([index[r["start_node"]] for r in links])
    lto = np.array([index[r["end_node"]] for r in links])
    cost = np.array([float(r["length"]) / float(r["free_flow_speed"]) for r in links])
    origin = np.array([index[r["orig"]] for r in demand])
    dest = np.array([index[r["dest"]] for r in demand])
    return len(index), lfrom, lto, cost, origin, dest, None


def tntp(data: Path, folder: str, stem: str, block_zones: bool) -> tuple:
    net = read_tntp_network(data / "tntp" / folder / f"{stem}_net.tntp")
    trips = read_tntp_trips(data / "tntp" / folder / f"{stem}_trips.tntp")
    nt = np.arange(1, net.num_nodes + 1) <= net.num_zones if block_zones else None
    return (net.num_nodes, net.init_node - 1, net.term_node - 1, net.free_flow_time * 60.0,
            trips.origin - 1, trips.destination - 1, nt)


def time_kpaths(case: tuple, k: int, repeat: int) -> tuple[float, float, int]:
    """(min [s], median [s], number of paths) over ``repeat`` warm runs."""
    n, lfrom, lto, cost, origin, dest, nt = case
    times = []
    paths = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        ps = k_shortest_paths(n, lfrom, lto, cost, origin, dest, k, no_through=nt)
        times.append(time.perf_counter() - t0)
        paths = ps.num_paths
    return min(times), statistics.median(times), paths


def time_networkx(case: tuple, k: int) -> float:
    """networkx Yen, one call per OD pair (no zones: Sioux Falls has none)."""
    n, lfrom, lto, cost, origin, dest, _ = case
    t0 = time.perf_counter()
    split = nx.DiGraph()
    for e in range(len(lfrom)):
        split.add_edge(int(lfrom[e]), ("l", e), weight=float(cost[e]))
        split.add_edge(("l", e), int(lto[e]), weight=0.0)
    for o, d in zip(origin, dest, strict=True):
        list(islice(nx.shortest_simple_paths(split, int(o), int(d), weight="weight"), k))
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--k", type=int, default=4)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as cache:
        imp, compile_s = first_call_s(cache)
        imp2, load_s = first_call_s(cache)
    print(f"numba compile (fresh cache): {compile_s:.2f} s   import {imp:.2f} s")
    print(f"numba cache load (new process): {load_s:.2f} s   import {imp2:.2f} s")

    k_shortest_paths(3, [0, 1], [1, 2], [1.0, 1.0], [0], [2], 1)  # load the cache here
    cases = {
        "UXsim Chicago-Sketch": uxsim_chicago(args.data),
        "TNTP Chicago-Sketch (zones blocked)": tntp(args.data, "Chicago-Sketch",
                                                    "ChicagoSketch", True),
        "TNTP Sioux Falls": tntp(args.data, "SiouxFalls", "SiouxFalls", False),
    }
    print(f"\nk = {args.k}, warm, {args.repeat} runs")
    print(f"{'network':38s} {'nodes':>6s} {'links':>6s} {'OD':>7s} {'paths':>8s} "
          f"{'min s':>8s} {'median s':>9s} {'us/OD':>7s}")
    results = {}
    for name, case in cases.items():
        best, med, paths = time_kpaths(case, args.k, args.repeat)
        results[name] = best
        n_od = len(case[4])
        print(f"{name:38s} {case[0]:6d} {len(case[1]):6d} {n_od:7d} {paths:8d} "
              f"{best:8.3f} {med:9.3f} {1e6 * best / n_od:7.1f}")

    nx_s = time_networkx(cases["TNTP Sioux Falls"], args.k)
    ours = results["TNTP Sioux Falls"]
    print(f"\nnetworkx Yen per OD on Sioux Falls: {nx_s:.2f} s; kpaths {ours:.4f} s; "
          f"speed-up {nx_s / ours:.0f}x")


if __name__ == "__main__":
    main()
