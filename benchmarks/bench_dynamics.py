"""Dynamics throughput: simulated state-steps per second on braess-paper, and peak memory.

Run:  .venv/bin/python benchmarks/bench_dynamics.py [--scenario braess-paper] [--seconds 2]

Every measurement runs whole episodes (reset every horizon) through a public entry point, so
that wrapper costs are included:

- ``step``: one call per time step (what a per-step feedback loop pays);
- ``advance``: one call per control interval (``control_interval_steps``; the Gymnasium
  environments, the vector environment and the learned controllers);
- ``rollout``: one call per episode with a (T, L) headway schedule, without and with the
  per-cell series (the open-loop optimisers and the experiments).

Each rate is the median of three windows of ``--seconds`` each; the spread (min-max) is
printed beside it. Targets (issue 2): B = 1 at least 20,000 steps/s; B = 1024 at least
5,000,000 state-steps/s. The authors' environment does about 9,000 simulated steps/s on this
machine (figure from the issue).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

from headway import initial_state, load_scenario, make_params, rollout, step
from headway.core.dynamics import advance
from headway.core.params import Params

TARGETS = {1: 20_000.0, 1024: 5_000_000.0}
AUTHORS_STEPS_PER_S = 9_000.0


def _episode_runner(params: Params, api: str, batch: int) -> Callable[[], None]:
    """A function that simulates one whole episode of ``batch`` states through ``api``."""
    net = params.network
    T, ci = params.horizon_steps, params.control_interval_steps
    headway = np.broadcast_to(net.link_human_headway_m, (batch, net.num_links)).copy()
    schedule = np.broadcast_to(net.link_human_headway_m, (T, net.num_links))

    def by_step() -> None:
        state = initial_state(params, batch)
        for _ in range(T):
            state, _ = step(state, headway, params)

    def by_interval() -> None:
        state = initial_state(params, batch)
        for k in range(0, T, ci):
            state, _, _ = advance(state, headway, params, min(ci, T - k))

    def by_rollout(record_cells: bool) -> Callable[[], None]:
        return lambda: rollout(params, schedule, state=initial_state(params, batch),
                               record_cells=record_cells)

    return {
        "step": by_step, "advance": by_interval, "rollout": by_rollout(False),
        "rollout+cells": by_rollout(True),
    }[api]


def measure(params: Params, api: str, batch: int, seconds: float) -> list[float]:
    """State-steps per second in three windows of about ``seconds`` each."""
    run = _episode_runner(params, api, batch)
    run()  # compile / warm up
    rates = []
    for _ in range(3):
        episodes = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            run()
            episodes += 1
        rates.append(batch * params.horizon_steps * episodes / (time.perf_counter() - t0))
    return rates


def peak_memory_mib(params: Params, api: str, batch: int) -> float:
    """Peak Python-heap allocation of one episode [MiB] (tracemalloc)."""
    run = _episode_runner(params, api, batch)
    run()
    tracemalloc.start()
    run()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def step_call_breakdown(params: Params, batch: int) -> tuple[float, float]:
    """(one ``step`` call, the kernel alone with reused buffers) [µs], best of 5 x 200."""
    from headway.core import dynamics

    net = params.network
    state = initial_state(params, batch)
    headway = np.broadcast_to(net.link_human_headway_m, (batch, net.num_links)).copy()
    state, _ = step(state, headway, params)
    held = dynamics._headway_batch(headway, batch, net.num_links)
    run = dynamics._run_kernel(state, held, params, 1)
    layouts = [dynamics._kernel_layout(a) for a in (state.vehicles, state.queue,
                                                    state.log_share)]
    outputs = (np.empty_like(layouts[0]), np.empty_like(layouts[1]), np.empty_like(layouts[2]),
               run.totals, run.metrics, run.cell_out, run.path_lat, run.headway_applied,
               run.ls_trace)
    consts = dynamics._kernel_constants(params)

    def best(fn: Callable[[], object]) -> float:
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(200):
                fn()
            times.append((time.perf_counter() - t0) / 200 * 1e6)
        return min(times)

    return best(lambda: step(state, headway, params)), best(lambda: dynamics._simulate_kernel(
        *layouts, state.step, state.demand_scale, held, 1, False, *consts, *outputs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="braess-paper")
    ap.add_argument("--seconds", type=float, default=2.0, help="wall time per window [s]")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256, 1024, 4096])
    args = ap.parse_args()
    params = make_params(load_scenario(args.scenario))
    net = params.network
    print(f"scenario {args.scenario}: {net.num_links} links, {net.num_paths} paths, "
          f"{net.num_slots} slots, {params.horizon_steps} steps per episode, control interval "
          f"{params.control_interval_steps} steps")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'API':>14} {'B':>5} {'state-steps/s':>14} {'spread (min-max)':>23} {'target':>10} "
          f"{'ratio':>6} {'vs authors':>10} {'peak heap MiB':>13}")
    for api in ("step", "advance", "rollout", "rollout+cells"):
        batches = args.batches if api in ("step", "advance") else [b for b in args.batches
                                                                  if b in TARGETS]
        for batch in batches:
            rates = measure(params, api, batch, args.seconds)
            rate = statistics.median(rates)
            mem = peak_memory_mib(params, api, batch)
            target = TARGETS.get(batch)
            ratio = f"{rate / target:6.2f}" if target else f"{'':6s}"
            tgt = f"{target:10,.0f}" if target else f"{'':10s}"
            spread = f"{min(rates):,.0f}-{max(rates):,.0f}"
            print(f"{api:>14} {batch:5d} {rate:14,.0f} {spread:>23} {tgt} {ratio} "
                  f"{rate / AUTHORS_STEPS_PER_S:9.1f}x {mem:13.2f}")
    total_us, kernel_us = step_call_breakdown(params, 1024)
    print(f"one step() call at B = 1024: {total_us:.0f} µs; the kernel alone with reused "
          f"buffers: {kernel_us:.0f} µs")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {rss:.0f} MiB; "
          f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
