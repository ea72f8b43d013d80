"""The differentiable twin and the gradient optimiser, measured in one run
(docs/benchmarks-training.md, "The differentiable twin"; docs/optimize.md, "Gradient").

Run (each part on its own, or several):

    .venv/bin/python benchmarks/bench_gradient.py --backends            # JAX against PyTorch
    .venv/bin/python benchmarks/bench_gradient.py --cost                # value+grad / kernel
    .venv/bin/python benchmarks/bench_gradient.py --optimize 1800 --iterations 150 \\
        --starts minimum,constant --cma-budgets 3000,12000
    .venv/bin/python benchmarks/bench_gradient.py --paper 300 --cma-budgets 6000
    .venv/bin/python benchmarks/bench_gradient.py --network /tmp/anaheim/scenario.toml \\
        --network-optimize 1800

- ``--backends``: on ``--scenario`` (default siouxfalls), each framework in its own process
  (peak memory is per process): compile, forward, forward + gradient [s], peak RSS [MiB].
- ``--cost``: one value + gradient of the JAX twin against one forward rollout of the compiled
  kernel (B = 1, ``record_cells=False``), alternated, median of ``--repeat``: the ratio.
- ``--optimize S``: the gradient optimiser on ``--scenario`` (``--iterations``, at most S
  seconds), then CMA-ES (``ScheduleOptimizer``) at each of ``--cma-budgets``; TTT, gain over
  the minimum headway, wall time, the gradient run's best at each CMA-ES run's wall time, and
  the links where the gradient schedule departs from the minimum.
- ``--paper N``: N gradient iterations against CMA-ES on braess-paper, braess8-paper and
  braess-paradox.
- ``--network PATH``: an imported scenario (``headway import tntp ...``): the contract (TTT of
  the twin against the kernel at the uniform, minimum and a random schedule), one value +
  gradient's time and peak memory, and with ``--network-optimize S`` a gradient schedule in S
  seconds against the minimum headway.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from headway import load_scenario, make_params, rollout
from headway.control.evaluation import baselines, evaluate_schedules, improvement_pct


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _schedule(p, kind: str, seed: int = 0) -> np.ndarray:
    net = p.network
    T, L = p.horizon_steps, net.num_links
    lo, hi = np.asarray(net.link_av_headway_min_m), np.asarray(net.link_av_headway_max_m)
    if kind == "minimum":
        return np.broadcast_to(lo, (T, L)).copy()
    if kind == "uniform":
        return np.broadcast_to(net.link_human_headway_m, (T, L)).copy()
    return lo + (hi - lo) * np.random.default_rng(seed).random((T, L))


def _one_backend(scenario: str, backend: str, repeat: int) -> dict[str, float]:
    """Run in a child process: time and memory of one framework."""
    if backend == "torch":
        import torch

        torch.set_num_threads(1)
    from headway.twin import make_twin

    p = make_params(load_scenario(scenario))
    s = _schedule(p, "random")
    t0 = time.perf_counter()
    twin = make_twin(p, backend)  # type: ignore[arg-type]
    v = twin.ttt_veh_h(s)
    np.asarray(v)
    first_fwd = time.perf_counter() - t0
    t0 = time.perf_counter()
    _, g = twin.ttt_and_grad(s)
    np.asarray(g)
    first_grad = time.perf_counter() - t0
    fwd, grad = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        np.asarray(twin.ttt_veh_h(s))
        fwd.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        np.asarray(twin.ttt_and_grad(s)[1])
        grad.append(time.perf_counter() - t0)
    return {"first_forward_s": first_fwd, "first_grad_s": first_grad,
            "forward_s": statistics.median(fwd), "forward_grad_s": statistics.median(grad),
            "ttt_veh_h": float(np.asarray(v)[0]), "peak_mib": _peak_mib()}


def backends(args: argparse.Namespace) -> None:
    print(f"## JAX against PyTorch on {args.scenario} (one process each, B = 1, float64)")
    rows = {}
    for backend in ("jax", "torch"):
        out = subprocess.run([sys.executable, __file__, "--child", backend, "--scenario",
                              args.scenario, "--repeat", str(args.repeat)],
                             capture_output=True, text=True, check=True)
        rows[backend] = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"{'backend':8s} {'compile+fwd s':>14s} {'fwd s':>8s} {'fwd+grad s':>11s} "
          f"{'peak MiB':>9s} {'TTT veh·h':>12s}")
    for name, r in rows.items():
        print(f"{name:8s} {r['first_forward_s']:14.2f} {r['forward_s']:8.3f} "
              f"{r['forward_grad_s']:11.3f} {r['peak_mib']:9.0f} {r['ttt_veh_h']:12.4f}")
    j, t = rows["jax"], rows["torch"]
    print(f"torch / jax: forward {t['forward_s'] / j['forward_s']:.1f}x, forward + gradient "
          f"{t['forward_grad_s'] / j['forward_grad_s']:.1f}x")


def cost(args: argparse.Namespace) -> None:
    from headway.twin import make_twin

    p = make_params(load_scenario(args.scenario))
    s = _schedule(p, "random")
    twin = make_twin(p)
    np.asarray(twin.ttt_and_grad(s)[1])  # compile
    rollout(p, s, record_cells=False)  # numba cache / compile
    kern, vg = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        rollout(p, s, record_cells=False)
        kern.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        np.asarray(twin.ttt_and_grad(s)[1])
        vg.append(time.perf_counter() - t0)
    k, g = statistics.median(kern), statistics.median(vg)
    print(f"## cost on {args.scenario}: kernel rollout {k:.3f} s, twin value + gradient "
          f"{g:.3f} s: {g / k:.1f}x one forward rollout (median of {args.repeat}, alternated; "
          f"finite differences would cost {p.num_decisions * int(p.network.num_links) + 1} "
          f"rollouts for the per-decision gradient)")


def _gradient_run(p, seconds: float | None, iterations: int, starts: tuple[str, ...],
                  lr: float):
    """The gradient optimiser's result, its wall time [s] and its trace: (seconds since the
    start, best TTT so far [veh·h]) after every iteration (the compile and the starts
    included in the seconds)."""
    from headway.control.gradient import GradientOptimizer

    opt = GradientOptimizer(iterations=iterations, starts=starts, learning_rate=lr,
                            time_limit_s=seconds)
    trace: list[tuple[float, float]] = []
    t0 = time.perf_counter()
    res = opt.optimize(p, progress=lambda rec: trace.append(
        (time.perf_counter() - t0, rec.best_value)))
    return res, time.perf_counter() - t0, trace


def _best_at(trace: list[tuple[float, float]], seconds: float) -> float:
    """The best TTT [veh·h] the trace had reached ``seconds`` after its start (NaN before)."""
    done = [v for t, v in trace if t <= seconds]
    return min(done) if done else float("nan")


def optimize(args: argparse.Namespace) -> None:
    from headway.control.optimize import ScheduleOptimizer

    p = make_params(load_scenario(args.scenario))
    base = baselines(p)
    tm = base.minimum.ttt_veh_h
    print(f"## {args.scenario}: gradient ({args.iterations} iterations, at most "
          f"{args.optimize:.0f} s, starts {args.starts}, lr {args.lr}) against CMA-ES "
          f"(minimum headway {tm:,.2f} veh·h, uniform {base.uniform.ttt_veh_h:,.2f})", flush=True)
    starts = tuple(args.starts.split(","))
    res, wall, trace = _gradient_run(p, args.optimize, args.iterations, starts, args.lr)
    iters = sum(h.stage == "gradient" for h in res.history)
    first = trace[0][0] if trace else float("nan")
    print(f"gradient   {res.ttt_veh_h:12,.2f} veh·h  {improvement_pct(res.ttt_veh_h, tm):6.2f}% "
          f"below minimum  {iters} iterations x {len(starts)} starts, {wall:.0f} s (the first "
          f"iteration done at {first:.0f} s: compile and starts)", flush=True)
    for t, v in trace[:: max(1, len(trace) // 8)]:
        print(f"  at {t:6.0f} s: best {v:,.2f} veh·h")
    _departures(p, res)
    for b in [int(x) for x in args.cma_budgets.split(",") if x]:
        t0 = time.perf_counter()
        cm = ScheduleOptimizer(budget=b).optimize(p)
        w = time.perf_counter() - t0
        at = _best_at(trace, w)
        print(f"CMA-ES {b:>6d} {cm.ttt_veh_h:12,.2f} veh·h  {improvement_pct(cm.ttt_veh_h, tm):6.2f}% "
              f"below minimum  {w:.0f} s; the gradient run at {w:.0f} s: {at:,.2f} "
              f"({at - cm.ttt_veh_h:+.2f}); at its end: {res.ttt_veh_h - cm.ttt_veh_h:+.2f}",
              flush=True)


def _departures(p, res) -> None:
    net = p.network
    lo = np.asarray(net.link_av_headway_min_m)
    span = np.asarray(net.link_av_headway_max_m) - lo
    above = (res.decisions_m - lo) / np.where(span > 0, span, 1.0)  # (D, L) share of range
    mean = above.mean(axis=0)
    minutes = np.arange(above.shape[0]) * p.control_interval_steps * p.dt_s / 60.0
    print(f"  departs from the minimum (> 10% of its range) on {int((mean > 0.1).sum())} of "
          f"{int((span > 0).sum())} links; the largest:")
    for i in np.argsort(-mean)[:5]:
        on = minutes[above[:, i] > 0.1]
        when = f"{on.min():.0f}-{on.max() + p.control_interval_steps * p.dt_s / 60:.0f} min" \
            if on.size else "never above 10%"
        print(f"  link {net.link_ids[i]:>8s}: mean {100 * mean[i]:5.1f}% of its range above "
              f"the minimum, above 10% in {on.size} of {above.shape[0]} decisions ({when})")


def paper(args: argparse.Namespace) -> None:
    from headway.control.optimize import ScheduleOptimizer

    print(f"## paper networks: gradient ({args.paper} iterations, starts {args.starts}) against "
          f"CMA-ES")
    for name in ("braess-paper", "braess8-paper", "braess-paradox"):
        p = make_params(load_scenario(name))
        tm = baselines(p).minimum.ttt_veh_h
        res, wall, _ = _gradient_run(p, None, args.paper, tuple(args.starts.split(",")), args.lr)
        line = f"{name:15s} minimum {tm:9.3f}  gradient {res.ttt_veh_h:9.3f} ({wall:.0f} s)"
        for b in [int(x) for x in args.cma_budgets.split(",") if x]:
            t0 = time.perf_counter()
            cm = ScheduleOptimizer(budget=b).optimize(p)
            line += (f"  CMA-ES {b}: {cm.ttt_veh_h:9.3f} ({time.perf_counter() - t0:.0f} s, "
                     f"gradient - CMA-ES {res.ttt_veh_h - cm.ttt_veh_h:+.3f})")
        print(line, flush=True)


def network(args: argparse.Namespace) -> None:
    from headway.twin import make_twin

    t0 = time.perf_counter()
    p = make_params(load_scenario(args.network))
    net = p.network
    print(f"## {args.network}: {net.num_links} links, {net.num_paths} paths, {net.num_slots} "
          f"slots, {p.horizon_steps} steps (load {time.perf_counter() - t0:.1f} s)")
    twin = make_twin(p)
    for kind in ("uniform", "minimum", "random"):
        s = _schedule(p, kind)
        t0 = time.perf_counter()
        v = float(np.asarray(twin.ttt_veh_h(s))[0])
        tw = time.perf_counter() - t0
        ref = float(evaluate_schedules(p, s[None])[0][0])
        print(f"  {kind:8s} kernel {ref:14,.4f} twin {v:14,.4f} veh·h  relative difference "
              f"{abs(v - ref) / ref:.1e}  (twin forward {tw:.1f} s)", flush=True)
    s = _schedule(p, "minimum")
    for label in ("first (compile)", "second"):
        t0 = time.perf_counter()
        np.asarray(twin.ttt_and_grad(s)[1])
        print(f"  value + gradient, {label}: {time.perf_counter() - t0:.1f} s, peak RSS "
              f"{_peak_mib():,.0f} MiB", flush=True)
    if args.network_optimize:
        tm = baselines(p).minimum.ttt_veh_h
        res, wall, _ = _gradient_run(p, args.network_optimize, args.iterations, ("minimum",),
                                     args.lr)
        iters = sum(h.stage == "gradient" for h in res.history)
        print(f"  gradient from the minimum for {args.network_optimize:.0f} s: "
              f"{res.ttt_veh_h:,.2f} veh·h against minimum {tm:,.2f} "
              f"({improvement_pct(res.ttt_veh_h, tm):.2f}% below), {iters} iterations, "
              f"{wall:.0f} s")
        _departures(p, res)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="siouxfalls")
    ap.add_argument("--backends", action="store_true")
    ap.add_argument("--cost", action="store_true")
    ap.add_argument("--optimize", type=float, default=0.0, metavar="SECONDS")
    ap.add_argument("--paper", type=int, default=0, metavar="ITERATIONS")
    ap.add_argument("--cma-budgets", default="", help="comma-separated CMA-ES budgets")
    ap.add_argument("--starts", default="minimum,uniform,constant")
    ap.add_argument("--lr", type=float, default=0.05)
    ap.add_argument("--iterations", type=int, default=150,
                    help="gradient iterations of --optimize and --network-optimize (the "
                         "learning rate's cosine decay spans them)")
    ap.add_argument("--network", default="")
    ap.add_argument("--network-optimize", type=float, default=0.0, metavar="SECONDS")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--child", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_one_backend(args.scenario, args.child, args.repeat)))
        return
    load = os.getloadavg()[0]
    print(f"# {platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
          f"load average {load:.2f} at the start")
    if args.backends:
        backends(args)
    if args.cost:
        cost(args)
    if args.optimize:
        optimize(args)
    if args.paper:
        paper(args)
    if args.network:
        network(args)
    print(f"# load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
