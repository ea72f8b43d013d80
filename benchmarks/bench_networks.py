"""headway against UXsim on UXsim's own benchmark networks (Sioux Falls, Chicago-Sketch), in one run.

    python benchmarks/bench_networks.py                       # both networks, best of 3
    python benchmarks/bench_networks.py --uxsim-python --json out.json
    python benchmarks/bench_networks.py --variations --json variations.json   # agreement analysis
    python benchmarks/bench_networks.py --variations --scenarios chicago-sketch \
        --only "demand in platoons" "UXsim Python, next link once"          # chosen rows only

What is timed, each run in its own process (so that load time and peak memory are that run's):

- **UXsim 1.15.1**, C++ mode (``--uxsim-python``: also its Python mode), in its private venv
  (``benchmarks/uxsim_env.py``; built from the shared CSVs as UXsim's own test and example do,
  ``benchmarks/uxsim_run.py``): load = ``World()`` + nodes, links, demand; sim =
  ``exec_simulation()`` (with UXsim's end-of-run analysis).
- **headway**, on the same input converted by ``benchmarks/uxsim_to_headway.py`` (all human,
  CTM with one cell per link, dt 5 s, 4 paths per OD, the file's demand): load =
  ``load_scenario`` (TOML and CSV tables, validation, path sets) + ``make_params``; sim =
  ``rollout(..., record_cells=False)``. ``import headway`` (and UXsim's ``import uxsim``) is
  reported apart, as ``import``. The numba cache is warm: a first, untimed run fills it (the
  timed runs report ``compiled`` = cache misses, which must be 0); the cold run (an empty
  ``NUMBA_CACHE_DIR``, so nothing of the shared cache is touched) is printed separately and
  its excess over the warm time is the compile time.
- One core each: ``NUMBA_NUM_THREADS``, ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and
  ``MKL_NUM_THREADS`` are 1 in every process (the CPU times printed beside the wall times show
  it). Timings are the best of ``--repeat`` (default 3) runs, UXsim and headway alternating;
  ``--nice`` (default 10) lowers their priority (the machine is shared); the 1-minute load
  average before each run is kept in the JSON.
- Peak memory: ``ru_maxrss`` of the run's own process [MiB].

headway's route choice (eqs. 6-7; the rule, fixed before any comparison): rationality
``mu = 0.1`` 1/s, the paper's value and the scenario default, and route shares updated every
``update_interval_steps = round(600 s / dt) = 120`` steps, which is UXsim's
``duo_update_time`` (600 s): both simulators revise routes equally often, and the exponent
``k mu l`` of one update is that of the paper's k per-step updates at the same latencies.
``--mu``, ``--update-interval`` and the other options change the base; ``--variations`` runs the
agreement analysis, one change at a time, each moving the figures of the agreement table
(trips, completed trips, mean trip time, mean delay, time in system): headway's inputs (route
choice, demand in whole platoons, cells per link, paths per OD), and on UXsim's side the
features headway does not have, switched off by ``benchmarks/uxsim_variant.py`` (random seed,
platoon size, no random draws, a platoon's next link drawn once per link).
headway's trip statistics are those of ``headway.core.simulation.trips`` (definitions there and in
``docs/model.md``); UXsim's come from its analyzer (``uxsim_run.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import uxsim_env  # noqa: E402  (the benchmark folder's own modules)
from uxsim_run import phase_record  # noqa: E402
from uxsim_to_headway import ConversionOptions, convert  # noqa: E402

SCENARIOS = ("siouxfalls", "chicago-sketch")
LABELS = {"siouxfalls": "Sioux Falls", "chicago-sketch": "Chicago-Sketch"}
#: UXsim's ``duo_update_time`` [s]: headway's route shares are updated as often.
UXSIM_ROUTE_UPDATE_S = 600.0
ONE_CORE = {k: "1" for k in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                             "MKL_NUM_THREADS")}


def base_options(dt_s: float = 5.0) -> ConversionOptions:
    """The comparison's headway settings (module docstring)."""
    return ConversionOptions(dt_s=dt_s, max_paths_per_od=4, mu_per_s=0.1, demand="file",
                             update_interval_steps=round(UXSIM_ROUTE_UPDATE_S / dt_s),
                             max_cells_per_link=1)


# ------------------------------------------------------------------- the headway worker


def _numba_cache_misses() -> int:
    """Cache misses (compilations) of every numba function headway has loaded."""
    from numba.core.registry import CPUDispatcher

    seen: set[int] = set()
    misses = 0
    for name, mod in list(sys.modules.items()):
        if not name.startswith("headway"):
            continue
        for obj in vars(mod).values():
            if isinstance(obj, CPUDispatcher) and id(obj) not in seen:
                seen.add(id(obj))
                misses += sum(obj.stats.cache_misses.values())
    return misses


def _git_commit(path: Path) -> str | None:
    res = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True,
                         text=True, check=False)
    return res.stdout.strip() or None


def headway_worker(folder: Path) -> dict[str, Any]:
    """Load and simulate the scenario in ``folder`` in this process; the run's figures."""
    load_avg = os.getloadavg()
    ti = time.perf_counter()
    import headway
    from headway.core.arrays.params import make_params
    from headway.core.scenarios.parse import load_scenario
    from headway.core.simulation.dynamics import rollout
    from headway.core.simulation.trips import gridlock_report, trip_statistics

    t0, c0 = time.perf_counter(), time.process_time()
    scenario = load_scenario(folder / "scenario.toml")
    params = make_params(scenario)
    t1, c1 = time.perf_counter(), time.process_time()
    result = rollout(params, params.network.link_human_headway_m, record_cells=False)
    t2, c2 = time.perf_counter(), time.process_time()
    trips = trip_statistics(result)
    grid = gridlock_report(result)
    t3 = time.perf_counter()
    net = params.network
    return {
        "simulator": "headway",
        "headway_commit": _git_commit(Path(headway.__file__).parent),
        "scenario_dir": str(folder),
        **phase_record(load_avg, (ti, t0, t1, t2, t3), (c0, c1, c2)),
        "compiled": _numba_cache_misses(),
        "sizes": {"links": net.num_links, "cells": net.num_cells, "ods": net.num_ods,
                  "paths": net.num_paths, "destinations": net.num_destinations,
                  "slots": net.num_slots, "steps": params.horizon_steps},
        "trips_veh": trips.trips_veh,
        "completed_trips_veh": trips.completed_trips_veh,
        "mean_trip_time_s": trips.mean_trip_time_s,
        "mean_delay_s": trips.mean_delay_s,
        "time_in_system_veh_s": trips.time_in_system_veh_s,
        "ttt_veh_h": float(result.ttt_veh_s[:, 0].sum() / 3600.0),
        "vehicles_in_network_at_end": float(result.vehicles_in_network[-1, 0]),
        "vehicles_queued_at_end": float(result.vehicles_queued[-1, 0]),
        "gridlock": grid.as_dict(),
    }


def run_headway(folder: Path, *, nice: int, cache_dir: Path | None = None) -> dict[str, Any]:
    """``headway_worker(folder)`` in a fresh process (``cache_dir``: its own numba cache)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(folder)]
    env = dict(os.environ, **ONE_CORE)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    return uxsim_env.run_json(cmd, nice, env)


def convert_to(scenario: str, folder: Path, opts: ConversionOptions) -> Path:
    """The headway scenario of ``scenario`` under ``opts``, written into ``folder``."""
    convert(scenario, folder, "tables", opts)
    return folder


# -------------------------------------------------------------------------- reporting


def _best(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Best (smallest) load, sim and load + sim over repeated runs [s]; largest peak RSS."""
    return {
        "load_s": min(r["load_s"] for r in runs),
        "simulation_s": min(r["simulation_s"] for r in runs),
        "total_s": min(r["load_s"] + r["simulation_s"] for r in runs),
        "load_cpu_s": min(r["load_cpu_s"] for r in runs),
        "simulation_cpu_s": min(r["simulation_cpu_s"] for r in runs),
        "import_s": min(r["import_s"] for r in runs),
        "peak_rss_mib": max(r["peak_rss_mib"] for r in runs),
        "load_average_1min": [r["load_average_1_5_15"][0] for r in runs],
    }


def agreement(run: dict[str, Any]) -> dict[str, float]:
    """The figures of the agreement table from one run's JSON (either simulator)."""
    trips, done = run["trips_veh"], run["completed_trips_veh"]
    return {
        "trips_veh": trips,
        "completed_trips_veh": done,
        "completed_share": done / trips if trips else math.nan,
        "mean_trip_time_s": run["mean_trip_time_s"],
        "mean_delay_s": run["mean_delay_s"],
        "time_in_system_veh_h": run["time_in_system_veh_s"] / 3600.0,
        "time_in_system_per_trip_s": run["time_in_system_veh_s"] / trips if trips else math.nan,
    }


def _fmt(x: float, digits: int = 0) -> str:
    return "nan" if isinstance(x, float) and math.isnan(x) else f"{x:,.{digits}f}"


def print_timing(scenario: str, rows: dict[str, dict[str, float]], cold: dict[str, Any] | None,
                 repeat: int) -> None:
    print(f"\n{LABELS[scenario]}: time [s] (best of {repeat}; CPU in brackets), peak RSS [MiB]")
    print(f"  {'':22s} {'load':>14s} {'sim':>14s} {'total':>7s} {'vs C++':>7s} {'RSS':>6s}"
          f"  {'import':>6s}  load avg")
    ref = rows["uxsim_cpp"]["total_s"]
    for name, b in rows.items():
        label = {"uxsim_cpp": "UXsim 1.15.1 C++", "uxsim_python": "UXsim 1.15.1 Python",
                 "headway": "headway"}[name]
        loads = ", ".join(f"{x:.1f}" for x in b["load_average_1min"])
        print(f"  {label:22s} {b['load_s']:6.2f} ({b['load_cpu_s']:5.2f})"
              f" {b['simulation_s']:6.2f} ({b['simulation_cpu_s']:5.2f}) {b['total_s']:7.2f}"
              f" {b['total_s'] / ref:6.2f}x {b['peak_rss_mib']:6.0f}  {b['import_s']:6.2f}  {loads}")
    if cold is not None:
        warm = rows["headway"]
        print(f"  headway, cold numba cache: load {cold['load_s']:.2f} ({cold['load_cpu_s']:.2f})"
              f" s + sim {cold['simulation_s']:.2f} ({cold['simulation_cpu_s']:.2f}) s: compile ~ "
              f"{cold['load_s'] + cold['simulation_s'] - warm['total_s']:.1f} s "
              f"({cold['compiled']} functions compiled)")


AGREEMENT_ROWS = (
    ("trips_veh", "trips [veh]", 0),
    ("completed_trips_veh", "completed trips [veh]", 0),
    ("completed_share", "completed share [%]", 1),
    ("mean_trip_time_s", "mean trip time [s]", 0),
    ("mean_delay_s", "mean delay [s]", 0),
    ("time_in_system_veh_h", "time in system [veh·h]", 0),
    ("time_in_system_per_trip_s", "time in system / trip [s]", 0),
)


def print_agreement(scenario: str, columns: dict[str, dict[str, float]]) -> None:
    print(f"\n{LABELS[scenario]}: agreement")
    print(f"  {'':28s}" + "".join(f"{name:>16s}" for name in columns))
    for key, label, digits in AGREEMENT_ROWS:
        scale = 100.0 if key == "completed_share" else 1.0
        print(f"  {label:28s}" + "".join(f"{_fmt(c[key] * scale, digits):>16s}"
                                        for c in columns.values()))


# ------------------------------------------------------------------------- variations


@dataclass(frozen=True)
class Variation:
    """One controlled change: of headway's input (``changes`` of ConversionOptions), or a
    UXsim run (``uxsim``: ``uxsim_variant.py`` options), and the model difference it probes.
    ``ref``: the row its Δ columns compare with."""

    name: str
    probes: str
    changes: tuple[tuple[str, Any], ...] = ()
    uxsim: tuple[tuple[str, Any], ...] | None = None
    ref: str = "base"


def variations(scenario: str, dt_s: float) -> list[Variation]:
    """The agreement analysis: one change at a time from the base (module docstring)."""
    k = round(UXSIM_ROUTE_UPDATE_S / dt_s)
    ux = "UXsim C++"
    # Smaller platoons: 1 veh (1 s steps) on Sioux Falls; 10 veh on Chicago-Sketch, without
    # vehicle logging (platoons of 5 took more than 20 GB; logging off leaves the base run's
    # figures unchanged, checked), which needs no more than 2.5 GB.
    chicago = scenario == "chicago-sketch"
    platoon: tuple[tuple[str, Any], ...] = (
        (("deltan", 10), ("world", ("vehicle_logging_timestep_interval=-1",))) if chicago
        else (("deltan", 1),))
    return [
        Variation("base", f"mu 0.1 1/s, update every {k} steps, file demand, 1 cell, 4 paths"),
        Variation("update every step", "route choice: the paper's per-step update",
                  (("update_interval_steps", 1),)),
        Variation("mu 0.01", "route choice: 10x less rational", (("mu_per_s", 0.01),)),
        Variation("mu 1", "route choice: 10x more rational", (("mu_per_s", 1.0),)),
        Variation("mu 0 (fixed uniform shares)", "route choice: none (shares stay 1/4)",
                  (("mu_per_s", 0.0),)),
        Variation("1 path per OD", "route choice: shortest free-flow path only",
                  (("max_paths_per_od", 1),)),
        Variation("8 paths per OD", "route choice: a larger path set",
                  (("max_paths_per_od", 8),)),
        Variation("demand in platoons", "platoons: UXsim's generated totals per OD",
                  (("demand", "uxsim-platoons"),)),
        Variation("up to 10 cells per link", "link dynamics: CTM discretisation",
                  (("max_cells_per_link", 10),)),
        Variation(ux, "UXsim as in the timings (C++, its scenario's seed)", uxsim=(), ref=ux),
        Variation("UXsim C++ seed 1", "UXsim's randomness", uxsim=(("seed", 1),), ref=ux),
        Variation("UXsim C++ seed 2", "UXsim's randomness", uxsim=(("seed", 2),), ref=ux),
        Variation(f"UXsim C++ platoons of {10 if chicago else 1}",
                  "platoon size and UXsim's time step", uxsim=platoon, ref=ux),
        Variation("UXsim C++ deterministic", "no random merges or next-link draws "
                  "(hard_deterministic_mode)",
                  uxsim=(("world", ("hard_deterministic_mode=true",)),), ref=ux),
        Variation("UXsim Python", "UXsim's Python engine", uxsim=(("mode", "python"),), ref=ux),
        Variation("UXsim Python, next link once", "node: a blocked platoon keeps its next link",
                  uxsim=(("mode", "python"), ("next_link_once", True)), ref="UXsim Python"),
        # Not one at a time: the headway changes that moved the figures towards UXsim, together.
        Variation("platoons + every step", "combined", (("demand", "uxsim-platoons"),
                                                        ("update_interval_steps", 1))),
        Variation("platoons + every step + 10 cells", "combined",
                  (("demand", "uxsim-platoons"), ("update_interval_steps", 1),
                   ("max_cells_per_link", 10))),
    ]


def run_uxsim_variant(scenario: str, options: dict[str, Any], nice: int) -> dict[str, Any]:
    """``uxsim_variant.py`` in UXsim's venv with ``options`` (mode, seed, deltan, world,
    next_link_once); its JSON object."""
    cmd = [str(uxsim_env.venv_python()), str(HERE / "uxsim_variant.py"), scenario,
           "--mode", options.get("mode", "cpp")]
    if "seed" in options:
        cmd += ["--seed", str(options["seed"])]
    if "deltan" in options:
        cmd += ["--deltan", str(options["deltan"])]
    for item in options.get("world", ()):
        cmd += ["--world", item]
    if options.get("next_link_once"):
        cmd.append("--next-link-once")
    return uxsim_env.run_json(cmd, nice)


_VAR_HEADER = (f"  {'variation':32s} {'trips':>10s} {'completed':>10s} {'share %':>8s}"
               f" {'Δ share':>8s} {'trip s':>7s} {'Δ trip':>7s} {'delay s':>8s}"
               f" {'TIS veh·h':>10s} {'Δ TIS %':>8s} {'sim s':>6s}")


def selected(all_variations: list[Variation], only: Iterable[str] | None) -> list[Variation]:
    """The variations named in ``only`` (all when None), with the rows their Δ columns refer
    to; an unknown name raises ValueError listing the known ones."""
    if only is None:
        return all_variations
    names = {v.name for v in all_variations}
    unknown = sorted(set(only) - names)
    if unknown:
        raise ValueError(f"unknown variation(s) {unknown}; known: {sorted(names)}")
    keep = set(only)
    keep |= {v.ref for v in all_variations if v.name in keep}
    keep |= {v.ref for v in all_variations if v.name in keep}  # a ref's own ref
    return [v for v in all_variations if v.name in keep or v.name == "base"]


def run_variations(scenarios: Iterable[str], base: ConversionOptions, tmp: Path,
                   nice: int, only: Iterable[str] | None = None,
                   ) -> dict[str, list[dict[str, Any]]]:
    """Run every variation (or those in ``only``) once per scenario; print and return the
    tables."""
    out: dict[str, list[dict[str, Any]]] = {}
    for scenario in scenarios:
        rows: list[dict[str, Any]] = []
        figs: dict[str, dict[str, float]] = {}
        print(f"\n{LABELS[scenario]}: agreement analysis (one change at a time; Δ vs the row"
              " named in 'ref')")
        print(_VAR_HEADER)
        for v in selected(variations(scenario, base.dt_s), only):
            try:
                if v.uxsim is not None:
                    run = run_uxsim_variant(scenario, dict(v.uxsim), nice)
                else:
                    opts = replace(base, **dict(v.changes))
                    run = run_headway(
                        convert_to(scenario, tmp / f"{scenario}-{len(rows)}", opts), nice=nice)
            except RuntimeError as exc:
                print(f"  {v.name:32s} FAILED: {str(exc).splitlines()[0]}", flush=True)
                rows.append({"variation": v.name, "failed": str(exc)})
                continue
            fig = figs[v.name] = agreement(run)
            ref = figs[v.ref]
            rows.append({"variation": v.name, "probes": v.probes, "ref": v.ref,
                         "changes": dict(v.changes), "uxsim": dict(v.uxsim or ()), **fig,
                         "simulation_s": run["simulation_s"],
                         "load_average_1min": run["load_average_1_5_15"][0],
                         "gridlock": run.get("gridlock"),
                         "vehicles_in_network_at_end": run.get(
                             "vehicles_in_network_at_end", run.get("vehicles_running_at_end"))})
            print(f"  {v.name:32s} {fig['trips_veh']:10,.0f} {fig['completed_trips_veh']:10,.0f}"
                  f" {100 * fig['completed_share']:8.1f}"
                  f" {100 * (fig['completed_share'] - ref['completed_share']):+8.1f}"
                  f" {fig['mean_trip_time_s']:7.0f}"
                  f" {fig['mean_trip_time_s'] - ref['mean_trip_time_s']:+7.0f}"
                  f" {fig['mean_delay_s']:8.0f} {fig['time_in_system_veh_h']:10,.0f}"
                  f" {100 * (fig['time_in_system_veh_h'] / ref['time_in_system_veh_h'] - 1):+8.1f}"
                  f" {run['simulation_s']:6.2f}", flush=True)
        out[scenario] = rows
    return out


# -------------------------------------------------------------------------------- main


def _uptime() -> str:
    res = subprocess.run(["uptime"], capture_output=True, text=True, check=False)
    return res.stdout.strip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", nargs="+", choices=SCENARIOS, default=list(SCENARIOS))
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per simulator (best of)")
    ap.add_argument("--nice", type=int, default=10)
    ap.add_argument("--uxsim-python", action="store_true", help="also time UXsim's Python mode")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold-cache headway run")
    ap.add_argument("--variations", action="store_true",
                    help="run the agreement analysis instead of the timings")
    ap.add_argument("--only", nargs="+", metavar="NAME",
                    help="--variations: run only these (and the base and reference rows)")
    ap.add_argument("--json", type=Path, help="write every run's figures here")
    ap.add_argument("--dt", type=float, default=5.0, help="headway time step [s]")
    ap.add_argument("--mu", type=float, help="route-choice rationality [1/s] (default 0.1)")
    ap.add_argument("--update-interval", type=int,
                    help="route-choice update interval [steps] (default 600 s / dt)")
    ap.add_argument("--demand", choices=("file", "uxsim-platoons"))
    ap.add_argument("--max-cells-per-link", type=int)
    ap.add_argument("--max-paths-per-od", type=int)
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(headway_worker(args.worker)))
        return 0

    os.environ.update(ONE_CORE)  # UXsim's processes inherit it
    base = base_options(args.dt)
    overrides = {"mu_per_s": args.mu, "update_interval_steps": args.update_interval,
                 "demand": args.demand, "max_cells_per_link": args.max_cells_per_link,
                 "max_paths_per_od": args.max_paths_per_od}
    base = replace(base, **{k: v for k, v in overrides.items() if v is not None})
    report: dict[str, Any] = {"uptime_start": _uptime(), "headway_options": asdict(base),
                              "argv": sys.argv[1:], "uxsim_version": uxsim_env.UXSIM_VERSION}
    print(report["uptime_start"])
    print(f"headway options: {asdict(base)}")
    uxsim_env.ensure_venv()
    with tempfile.TemporaryDirectory(prefix="bench-networks-") as tmp_name:
        tmp = Path(tmp_name)
        folders = {s: convert_to(s, tmp / s, base) for s in args.scenarios}
        # Fill the numba cache (untimed): the timed runs must not compile.
        run_headway(folders[args.scenarios[0]], nice=args.nice)
        if args.variations:
            report["variations"] = run_variations(args.scenarios, base, tmp, args.nice,
                                                  args.only)
        else:
            report.update(timings(args, folders, tmp))
    report["uptime_end"] = _uptime()
    print(report["uptime_end"])
    if args.json:
        args.json.write_text(json.dumps(report, indent=1), encoding="utf-8")
    return 0


def timings(args: argparse.Namespace, folders: dict[str, Path], tmp: Path) -> dict[str, Any]:
    """The timed runs (UXsim and headway alternating), their tables and the cold run."""
    modes = ["cpp", "python"] if args.uxsim_python else ["cpp"]
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {
        s: {**{f"uxsim_{m}": [] for m in modes}, "headway": []} for s in args.scenarios}
    cold = None
    if not args.no_cold:
        cold = run_headway(folders[args.scenarios[0]], nice=args.nice, cache_dir=tmp / "cold-cache")
    for rep in range(args.repeat):
        for s in args.scenarios:
            for m in modes:
                runs[s][f"uxsim_{m}"].append(uxsim_env.run_uxsim(s, m, nice=args.nice))
            runs[s]["headway"].append(run_headway(folders[s], nice=args.nice))
            print(f"run {rep + 1}/{args.repeat} {s}: done", flush=True)
    summary: dict[str, Any] = {}
    for s in args.scenarios:
        compiled = [r["compiled"] for r in runs[s]["headway"]]
        if any(compiled):
            print(f"WARNING: {s}: headway compiled in a timed run ({compiled} functions)")
        best = {name: _best(rs) for name, rs in runs[s].items()}
        print_timing(s, best, cold if s == args.scenarios[0] else None, args.repeat)
        columns = {"UXsim C++": agreement(runs[s]["uxsim_cpp"][0]),
                   "headway": agreement(runs[s]["headway"][0])}
        if args.uxsim_python:
            columns["UXsim Python"] = agreement(runs[s]["uxsim_python"][0])
        print_agreement(s, columns)
        grid = runs[s]["headway"][0]["gridlock"]
        print(f"  headway at the end: {runs[s]['headway'][0]['vehicles_in_network_at_end']:,.0f}"
              f" veh on links, {runs[s]['headway'][0]['vehicles_queued_at_end']:,.0f} queued;"
              f" gridlocked links (stuck >= {grid['threshold_s']:g} s): {grid['count']}"
              f" holding {grid['vehicles_at_end_veh']:,.0f} veh")
        summary[s] = {"best": best, "agreement": columns,
                      "ratio_headway_over_uxsim_cpp": best["headway"]["total_s"]
                      / best["uxsim_cpp"]["total_s"]}
    return {"runs": runs, "cold_headway": cold, "summary": summary}


if __name__ == "__main__":
    sys.exit(main())
