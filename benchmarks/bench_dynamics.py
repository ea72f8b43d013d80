"""Dynamics throughput: simulated state-steps per second on braess-paper, and peak memory.

Run:  .venv/bin/python benchmarks/bench_dynamics.py [--scenario braess-paper] [--seconds 5]

Each measurement runs whole episodes (reset every horizon) through the public
``headway.step`` so that wrapper costs are included. Targets (issue 2): B = 1 at least
20,000 steps/s; B = 1024 at least 5,000,000 state-steps/s. The authors' environment does
about 9,000 simulated steps/s on this machine (figure from the issue).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
import tracemalloc

import numpy as np

from headway import initial_state, load_scenario, make_params, step

TARGETS = {1: 20_000.0, 1024: 5_000_000.0}
AUTHORS_STEPS_PER_S = 9_000.0


def measure(params, batch: int, seconds: float) -> tuple[float, int]:
    """State-steps per second for ``batch`` states over about ``seconds`` of wall time."""
    net = params.network
    headway = np.broadcast_to(net.link_human_headway_m, (batch, net.num_links)).copy()
    state = initial_state(params, batch)
    step(state, headway, params)  # compile / warm up
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        state = initial_state(params, batch)
        for _ in range(params.horizon_steps):
            state, _ = step(state, headway, params)
        steps += params.horizon_steps
    elapsed = time.perf_counter() - t0
    return batch * steps / elapsed, steps


def peak_memory_mib(params, batch: int) -> float:
    """Peak Python-heap allocation of one episode at this batch size [MiB] (tracemalloc)."""
    net = params.network
    headway = np.broadcast_to(net.link_human_headway_m, (batch, net.num_links)).copy()
    tracemalloc.start()
    state = initial_state(params, batch)
    for _ in range(params.horizon_steps):
        state, _ = step(state, headway, params)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="braess-paper")
    ap.add_argument("--seconds", type=float, default=5.0, help="wall time per measurement [s]")
    args = ap.parse_args()
    params = make_params(load_scenario(args.scenario))
    print(f"scenario {args.scenario}: {params.network.num_links} links, "
          f"{params.network.num_paths} paths, {params.network.num_slots} slots")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'B':>6} {'state-steps/s':>15} {'target':>12} {'ratio':>7} {'vs authors':>11} "
          f"{'peak heap MiB':>14}")
    for batch in (1, 16, 256, 1024, 4096):
        rate, _ = measure(params, batch, args.seconds)
        mem = peak_memory_mib(params, batch)
        target = TARGETS.get(batch)
        ratio = f"{rate / target:7.2f}" if target else f"{'':7s}"
        tgt = f"{target:12,.0f}" if target else f"{'':12s}"
        print(f"{batch:6d} {rate:15,.0f} {tgt} {ratio} {rate / AUTHORS_STEPS_PER_S:10.1f}x "
              f"{mem:14.2f}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {rss:.0f} MiB")


if __name__ == "__main__":
    main()
