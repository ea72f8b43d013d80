"""The box of the CMA-ES schedule search: does the bounds handling matter at siouxfalls' size?

Run:  .venv/bin/python benchmarks/bench_cma_bounds.py [--scenario siouxfalls] [--budget 1500]
                                                      [--constant-budget 60]
                                                      [--handlers transform,penalty,none]

:class:`headway.control.optimize.ScheduleOptimizer` searches z in [-1, 1]^n (n = decisions x
controllable links: 24 x 76 = 1,824 on siouxfalls) through ``cma``'s ``BoundTransform``
(``transform``, the default). This script runs the same search (same seed, budget and start,
the best constant of ``--constant-budget`` evaluations) with ``cma``'s ``BoundPenalty``
(``penalty``) and with no bounds in ``cma`` at all (``none``: candidates outside the box are
clipped to it when simulated, as ``ScheduleOptimizer`` does anyway), and prints for each the best
TTT [veh·h], the wall time, how often ``cma`` gave its path diagnostic ("elements of z2[k] are
larger than 55", ``OptimizeResult.cma_diagnostics``), and where the best schedule sits in the
box (shares of its coordinates within 2.5% of the lower and upper bounds).

The handler is swapped by wrapping ``cma.CMAEvolutionStrategy.__init__`` in this process only
(``ScheduleOptimizer`` has no option for it).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from headway import load_scenario, make_params
from headway.control.optimize import ScheduleOptimizer

HANDLERS = ("transform", "penalty", "none")


def _use_handler(handler: str) -> None:
    import cma

    original = cma.CMAEvolutionStrategy.__init__
    if getattr(original, "_bench_handler", None) is not None:
        original = original._bench_original  # type: ignore[attr-defined]

    def init(self: Any, x0: Any, sigma0: float, opts: dict[str, Any] | None = None) -> None:
        opts = dict(opts or {})
        if handler == "none":
            opts.pop("bounds", None)
        elif handler == "penalty":
            opts["BoundaryHandler"] = cma.BoundPenalty
        original(self, x0, sigma0, opts)

    init._bench_handler = handler  # type: ignore[attr-defined]
    init._bench_original = original  # type: ignore[attr-defined]
    cma.CMAEvolutionStrategy.__init__ = init  # type: ignore[method-assign]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="siouxfalls")
    ap.add_argument("--budget", type=int, default=1500)
    ap.add_argument("--constant-budget", type=int, default=60)
    ap.add_argument("--handlers", default=",".join(HANDLERS))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    params = make_params(load_scenario(args.scenario))
    net = params.network
    free = np.flatnonzero(net.link_controllable
                          & (net.link_av_headway_max_m > net.link_av_headway_min_m))
    lo, hi = net.link_av_headway_min_m[free], net.link_av_headway_max_m[free]
    print(f"{args.scenario}: budget {args.budget}, best-constant start of "
          f"{args.constant_budget} evaluations, seed {args.seed}")
    print(f"{'handler':10s} {'best TTT [veh·h]':>16s} {'start':>10s} {'wall [s]':>9s} "
          f"{'diagnostics':>11s} {'z<-0.95':>8s} {'z>0.95':>7s}")
    for handler in args.handlers.split(","):
        if handler not in HANDLERS:
            raise SystemExit(f"unknown handler {handler!r} (choose from {', '.join(HANDLERS)})")
        _use_handler(handler)
        t0 = time.perf_counter()
        r = ScheduleOptimizer(budget=args.budget, constant_budget=args.constant_budget,
                              seed=args.seed).optimize(params)
        wall = time.perf_counter() - t0
        z = 2.0 * (r.decisions_m[:, free] - lo) / (hi - lo) - 1.0
        diag = r.cma_diagnostics + (r.initial.cma_diagnostics if r.initial else 0)
        print(f"{handler:10s} {r.ttt_veh_h:16.2f} {r.start_value:10.2f} {wall:9.1f} "
              f"{diag:11d} {np.mean(z < -0.95):8.3f} {np.mean(z > 0.95):7.3f}", flush=True)


if __name__ == "__main__":
    main()
