"""Dynamics throughput: simulated state-steps per second, new against an older revision.

Run:
    .venv/bin/python benchmarks/bench_dynamics.py [--scenario braess-paper] [--seconds 2]
    .venv/bin/python benchmarks/bench_dynamics.py --against 0e19399      # new / old ratios
    .venv/bin/python benchmarks/bench_dynamics.py --batches --chicago DIR --siouxfalls DIR

Every measurement runs whole episodes (reset every horizon) through a public entry point, so
that wrapper costs are included:

- ``step``: one call per time step (what a per-step feedback loop pays);
- ``advance``: one call per control interval (``control_interval_steps``; the Gymnasium
  environments, the vector environment and the learned controllers);
- ``rollout``: one call per episode with a (T, L) headway schedule, without the per-cell
  series (the open-loop optimisers and the experiments); ``rollout+cells`` with them.

Each revision runs in its own worker process (``PYTHONPATH`` = that revision's ``src``): this
working tree's, and with ``--against REV`` the revision REV, exported with ``git archive`` into
a folder under the system's temporary directory (kept, so that its numba cache survives
between runs). The two workers measure in alternating windows of ``--seconds`` (new, old, old,
new, ...), so that a change in the machine's load hits both; each rate is the median of
``--windows`` windows, and the ratio column is new / old of those medians (with the range of the
per-window ratios). ``--processes N`` runs N workers per revision and gives each window to
every one of them in turn (each rate is then the median of N x ``--windows`` windows): one
process of a revision can run 10-15% slower or faster than another of the same revision for
its whole life (docs/benchmarks.md), which a single pair of processes would take for the
revisions' difference. Only the public API is used (``headway.load_scenario``, ``make_params``,
``initial_state``, ``step``, ``advance``, ``rollout``), which older revisions share.

``--chicago DIR`` and ``--siouxfalls DIR`` (folders written by
``benchmarks/uxsim_to_headway.py``; ``--siouxfalls builtin``: the built-in scenario) time whole episodes of those networks with
``record_cells=False``, each configuration in a fresh process: load time (``load_scenario`` +
``make_params``), the first call's extra cost (numba loading its cached machine code), the
simulation time, and the peak resident memory. Chicago-Sketch runs at B = 1 with route choice
every 12 steps and every step; Sioux Falls at B = 64 as converted (every step). The targets
are those of issue 9.

``--per-call`` splits the cost of a call into a part per step and a part per call: it times
``advance`` with 1, 10 and 100 steps per call (best of 9 repeats; one revision after the
other), so that per step = (t_100 - t_10) / 90 and per call = t_10 - 10 x per step; and one
``step`` call.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
APIS = ("step", "advance", "rollout", "rollout+cells")
TARGETS = {1: 20_000.0, 1024: 5_000_000.0}
CHICAGO_TARGET_S = 3.0  # route choice every 12 steps, B = 1
SIOUXFALLS_TARGET_EPISODES_PER_S = 10.0  # B = 64
MEMORY_TARGET_MIB = 4096.0


# --------------------------------------------------------------------------- worker side


def _episode_runner(params: Any, api: str, batch: int) -> Callable[[], None]:
    """A function that simulates one whole episode of ``batch`` states through ``api``."""
    import numpy as np

    import headway

    net = params.network
    T, ci = params.horizon_steps, params.control_interval_steps
    headway_m = np.broadcast_to(net.link_human_headway_m, (batch, net.num_links)).copy()
    schedule = np.broadcast_to(net.link_human_headway_m, (T, net.num_links)).copy()

    def by_step() -> None:
        state = headway.initial_state(params, batch)
        for _ in range(T):
            state, _ = headway.step(state, headway_m, params)

    def by_interval() -> None:
        state = headway.initial_state(params, batch)
        for k in range(0, T, ci):
            state, _, _ = headway.advance(state, headway_m, params, min(ci, T - k))

    def by_rollout(record_cells: bool) -> Callable[[], None]:
        return lambda: headway.rollout(params, schedule,
                                       state=headway.initial_state(params, batch),
                                       record_cells=record_cells)

    return {
        "step": by_step, "advance": by_interval, "rollout": by_rollout(False),
        "rollout+cells": by_rollout(True),
    }[api]


def _per_call(params: Any, batch: int) -> dict[str, float]:
    """Seconds per ``advance`` call of 1, 10 and 100 steps and per ``step`` call (best of 9)."""
    import numpy as np

    import headway

    net = params.network
    headway_m = np.broadcast_to(net.link_human_headway_m, (batch, net.num_links)).copy()
    state = headway.initial_state(params, batch)
    for _ in range(20):  # compile / warm up, and a state with vehicles on the links
        state, _ = headway.step(state, headway_m, params)
    out: dict[str, float] = {}
    for name, n in (("advance_1", 1), ("advance_10", 10), ("advance_100", 100), ("step", 0)):
        calls = max(5, int((4000 if batch == 1 else 40) / max(n, 1)))
        best = float("inf")
        for _ in range(9):
            t0 = time.perf_counter()
            for _ in range(calls):
                if n:
                    headway.advance(state, headway_m, params, n)
                else:
                    headway.step(state, headway_m, params)
            best = min(best, (time.perf_counter() - t0) / calls)
        out[name] = best
    return out


def _worker() -> None:
    """Serve measurement requests, one JSON object per line on stdin and stdout."""
    import headway

    params = None
    runners: dict[tuple[str, int], Callable[[], None]] = {}
    for line in sys.stdin:
        req = json.loads(line)
        if req["op"] == "load":
            params = headway.make_params(headway.load_scenario(req["scenario"]))
            net = params.network
            reply: dict[str, Any] = {
                "headway": headway.__file__, "links": net.num_links, "paths": net.num_paths,
                "horizon_steps": params.horizon_steps,
                "control_interval_steps": params.control_interval_steps,
            }
        elif req["op"] == "per_call":
            reply = _per_call(params, int(req["batch"]))
        elif req["op"] == "window":
            key = (req["api"], int(req["batch"]))
            if key not in runners:
                runners[key] = _episode_runner(params, *key)
                runners[key]()  # compile / warm up
            run = runners[key]
            episodes = 0
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < req["seconds"]:
                run()
                episodes += 1
            elapsed = time.perf_counter() - t0
            assert params is not None
            reply = {"rate": key[1] * params.horizon_steps * episodes / elapsed}
        else:
            return
        print(json.dumps(reply), flush=True)


def _network_worker(toml: str, batch: int, repeats: int) -> None:
    """Time one large-network configuration in this (fresh) process; print one JSON line."""
    import resource

    import numpy as np

    t0 = time.perf_counter()
    import headway

    t1 = time.perf_counter()
    scenario = headway.load_scenario(toml)
    t2 = time.perf_counter()
    params = headway.make_params(scenario)
    t3 = time.perf_counter()
    net = params.network
    headway_m = np.broadcast_to(net.link_human_headway_m, (batch, net.num_links)).copy()
    calls = []
    for _ in range(2):
        state = headway.initial_state(params, batch)
        s0 = time.perf_counter()
        headway.step(state, headway_m, params)
        calls.append(time.perf_counter() - s0)
    schedule = np.broadcast_to(net.link_human_headway_m, (params.horizon_steps, net.num_links))
    schedule = schedule.copy()
    sims = []
    ttt = 0.0
    for _ in range(repeats):
        state = headway.initial_state(params, batch)
        s0 = time.perf_counter()
        out = headway.rollout(params, schedule, state=state, record_cells=False)
        sims.append(time.perf_counter() - s0)
        ttt = float(out.ttt_veh_s[:, 0].sum() / 3600.0)
    print(json.dumps({
        "import_s": t1 - t0, "load_scenario_s": t2 - t1, "make_params_s": t3 - t2,
        "first_call_extra_s": calls[0] - calls[1], "simulation_s": sims,
        "ttt_veh_h": ttt, "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        / 1024, "links": net.num_links, "paths": net.num_paths, "slots": net.num_slots,
        "update_interval_steps": params.update_interval_steps, "batch": batch,
    }), flush=True)


# --------------------------------------------------------------------------- parent side


class Worker:
    """A measurement process running one revision's ``headway``."""

    def __init__(self, label: str, src: Path, scenario: str) -> None:
        self.label = label
        env = dict(os.environ, PYTHONPATH=str(src))
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--worker"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, text=True, env=env, cwd=tempfile.gettempdir(),
        )
        self.info = self.ask({"op": "load", "scenario": scenario})

    def ask(self, req: dict[str, Any]) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker {self.label} died (see its stderr above)")
        reply: dict[str, Any] = json.loads(line)
        return reply

    def window(self, api: str, batch: int, seconds: float) -> float:
        return float(self.ask({"op": "window", "api": api, "batch": batch,
                               "seconds": seconds})["rate"])

    def close(self) -> None:
        self.ask_quit()

    def ask_quit(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"op": "quit"}) + "\n")
        self.proc.stdin.flush()
        self.proc.wait(timeout=60)


def export_revision(rev: str) -> Path:
    """``src`` of revision ``rev``, exported once into the temporary directory (reused)."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                         check=True, capture_output=True, text=True).stdout.strip()
    dest = Path(tempfile.gettempdir()) / f"headway-bench-{sha[:12]}"
    if not (dest / "src" / "headway").is_dir():
        tmp = Path(tempfile.mkdtemp(prefix="headway-bench-export-"))
        archive = subprocess.run(["git", "-C", str(REPO), "archive", sha, "src"], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
        if dest.exists():
            shutil.rmtree(dest)
        tmp.rename(dest)
    return dest / "src"


def _load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def bench_throughput(args: argparse.Namespace) -> None:
    sources = [("new", REPO / "src")]
    if args.against:
        sources.append((f"old ({args.against})", export_revision(args.against)))
    # groups[r][k]: revision r's k-th worker process.
    groups = [[Worker(label if args.processes == 1 else f"{label} #{k + 1}", src, args.scenario)
               for k in range(args.processes)] for label, src in sources]
    workers = [g[0] for g in groups]  # the per-call split asks the first of each revision
    info = workers[0].info
    print(f"scenario {args.scenario}: {info['links']} links, {info['paths']} paths, "
          f"{info['horizon_steps']} steps per episode, control interval "
          f"{info['control_interval_steps']} steps; {args.processes} worker process(es) per "
          f"revision")
    for g in groups:
        for w in g:
            print(f"  {w.label}: {w.info['headway']}")
    cols = f"{'API':>14} {'B':>5} {'new state-steps/s':>18} {'spread':>21}"
    if args.against:
        cols += f" {'old state-steps/s':>18} {'spread':>21} {'new/old':>7} {'per window':>13}"
    print(cols + f" {'target ratio':>12}")
    for api in args.apis:
        for batch in args.batches:
            rates: list[list[float]] = [[] for _ in groups]
            for k in range(args.windows):
                for proc in range(args.processes):
                    turn = k * args.processes + proc
                    order = range(len(groups)) if turn % 2 == 0 else reversed(range(len(groups)))
                    for i in order:
                        rates[i].append(groups[i][proc].window(api, batch, args.seconds))
            med = [statistics.median(r) for r in rates]
            line = (f"{api:>14} {batch:5d} {med[0]:18,.0f} "
                    f"{f'{min(rates[0]):,.0f}-{max(rates[0]):,.0f}':>21}")
            if args.against:
                per = [a / b for a, b in zip(rates[0], rates[1], strict=True)]
                line += (f" {med[1]:18,.0f} {f'{min(rates[1]):,.0f}-{max(rates[1]):,.0f}':>21}"
                         f" {med[0] / med[1]:7.2f} {f'{min(per):.2f}-{max(per):.2f}':>13}")
            target = TARGETS.get(batch)
            line += f" {med[0] / target:12.2f}" if target else f" {'':12s}"
            print(line, flush=True)
    if args.per_call:
        print(f"\n{'revision':>20} {'B':>5} {'per step us':>12} {'per call us':>12} "
              f"{'advance(10) us':>15} {'step() us':>10}")
        for batch in args.batches:
            for w in workers:
                t = w.ask({"op": "per_call", "batch": batch})
                per_step = (t["advance_100"] - t["advance_10"]) / 90
                fixed = t["advance_10"] - 10 * per_step
                print(f"{w.label:>20} {batch:5d} {per_step * 1e6:12.3f} {fixed * 1e6:12.2f} "
                      f"{t['advance_10'] * 1e6:15.2f} {t['step'] * 1e6:10.2f}", flush=True)
    for g in groups:
        for w in g:
            w.close()


def _with_update_interval(toml: Path, k: int, tmp: Path) -> Path:
    """A copy of a converted scenario folder with ``route_choice.update_interval_steps = k``."""
    dest = tmp / f"{toml.parent.name}-k{k}"
    shutil.copytree(toml.parent, dest)
    text = (dest / toml.name).read_text()
    # Replace the interval the converted scenario sets, or add it to its [route_choice] table.
    text, found = re.subn(r"(?m)^update_interval_steps\s*=.*$", f"update_interval_steps = {k}",
                          text)
    if not found:
        text = text.replace("[route_choice]\n", f"[route_choice]\nupdate_interval_steps = {k}\n",
                            1)
    (dest / toml.name).write_text(text)
    return dest / toml.name


def _run_network(label: str, toml: Path, batch: int, repeats: int, src: Path) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, __file__, "--network-worker", str(toml), str(batch),
                          str(repeats)], env=env, check=True, capture_output=True, text=True,
                         cwd=tempfile.gettempdir())
    res: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    res["label"] = label
    return res


def bench_networks(args: argparse.Namespace) -> None:
    configs: list[tuple[str, Path, int, int | None, str]] = []
    if args.chicago:
        toml = Path(args.chicago) / "scenario.toml"
        configs += [("chicago-sketch, route choice every 12 steps", toml, 1, 12,
                     f"simulation <= {CHICAGO_TARGET_S} s"),
                    ("chicago-sketch, route choice every step", toml, 1, 1, "as fast as possible")]
    if args.siouxfalls:
        toml = (Path(args.siouxfalls) / "scenario.toml" if args.siouxfalls != "builtin"
                else REPO / "src" / "headway" / "core" / "scenarios" / "builtin" / "siouxfalls.toml")
        configs.append(("siouxfalls, route choice every step", toml, 64, None,
                        f">= {SIOUXFALLS_TARGET_EPISODES_PER_S} episodes/s"))
    srcs = [("new", REPO / "src")]
    if args.network_against:
        srcs.append((f"old ({args.network_against})", export_revision(args.network_against)))
    print(f"\n{'network':>46} {'rev':>18} {'B':>3} {'load s':>7} {'1st call s':>10} "
          f"{'sim s (min)':>11} {'episodes/s':>10} {'peak MiB':>8} {'TTT veh.h':>12}  target")
    with tempfile.TemporaryDirectory() as tmp:
        for label, toml, batch, k, target in configs:
            scenario = toml if k is None else _with_update_interval(toml, k, Path(tmp))
            for rev, src in srcs:
                r = _run_network(label, scenario, batch, args.repeats, src)
                sim = min(r["simulation_s"])
                load = r["load_scenario_s"] + r["make_params_s"]
                print(f"{label:>46} {rev:>18} {batch:3d} {load:7.2f} "
                      f"{r['first_call_extra_s']:10.2f} {sim:11.2f} {batch / sim:10.2f} "
                      f"{r['peak_rss_mib']:8.0f} {r['ttt_veh_h']:12.6f}  {target}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--network-worker", nargs=3, metavar=("TOML", "B", "REPEATS"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--scenario", default="braess-paper")
    ap.add_argument("--seconds", type=float, default=2.0, help="wall time per window [s]")
    ap.add_argument("--windows", type=int, default=3,
                    help="windows per worker process and row")
    ap.add_argument("--processes", type=int, default=2,
                    help="worker processes per revision (see above)")
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 1024])
    ap.add_argument("--apis", nargs="+", choices=APIS, default=list(APIS))
    ap.add_argument("--against", metavar="REV", help="also measure this git revision")
    ap.add_argument("--chicago", metavar="DIR", help="converted chicago-sketch folder")
    ap.add_argument("--siouxfalls", metavar="DIR",
                    help="converted siouxfalls folder, or 'builtin' for the built-in scenario")
    ap.add_argument("--network-against", metavar="REV",
                    help="also time the networks on this revision (one that can load them)")
    ap.add_argument("--repeats", type=int, default=3, help="episodes per network configuration")
    ap.add_argument("--per-call", action="store_true",
                    help="also split a call's cost into per step and per call (see above)")
    args = ap.parse_args()
    if args.processes < 1 or args.windows < 1:
        ap.error("--processes and --windows must be at least 1")
    if args.worker:
        _worker()
        return
    if args.network_worker:
        toml, batch, repeats = args.network_worker
        _network_worker(toml, int(batch), int(repeats))
        return
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}; load average {_load()} at the start")
    if args.batches:
        bench_throughput(args)
    if args.chicago or args.siouxfalls:
        bench_networks(args)
    print(f"load average {_load()} at the end")


if __name__ == "__main__":
    main()
