"""Time ``headway import tntp`` and the load of the imported scenario, per TNTP network.

The load (``headway.load_scenario`` of the written folder) includes reading the TOML and its CSV
tables, parsing, validation and the path sets (k shortest paths per OD pair,
``benchmarks/bench_paths.py`` times that step alone); ``make_params`` compiles the network
arrays the simulation runs on. Target (issue 9): the imported TNTP Chicago-Sketch (93,135 OD
pairs) is imported, loaded and compiled (import + load_scenario + make_params) in under 30 s.
Times are wall clock, CPU time of this process in brackets (the machine may be shared); the
numba cache is warm after the first load (the first repetition's excess is compilation).

    python benchmarks/bench_import.py [--data ../shared/data/tntp] [--repeat 3]
    python benchmarks/bench_import.py --networks Chicago-Sketch --repeat 2

``--collection DIR`` instead imports every network of a copy of the TransportationNetworks
collection (one folder per network, as its repository has them) and ``--gmns DIR`` every GMNS
folder under DIR (Path4GMNS's ``data/``), each with the default options (plus the units
:data:`UNITS` gives where the collection documents none and the inference refuses), at
``--demand-scale auto``, then simulates the scale found with every AV at the minimum headway and
at the human headway, and prints one row per network: size, the import's adjustments, the
scale, the share of vehicles that arrived within the horizon and the gridlocked links
(docs/networks.md, "The collection"):

    python benchmarks/bench_import.py --collection /path/to/TransportationNetworks --skip Berlin-Center
    python benchmarks/bench_import.py --gmns /path/to/Path4GMNS/data
    python benchmarks/bench_import.py --collection DIR --only Berlin-Center --scale 1   # no search
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tomllib
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import headway
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import parse_scenario
from headway.core.scenarios.tables import resolve_tables
from headway.networks import (
    ImportOptions,
    ImportResult,
    gmns_to_scenario,
    tntp_to_scenario,
    write_scenario_dir,
)

NETWORKS = [
    ("SiouxFalls", "SiouxFalls_net.tntp", "SiouxFalls_trips.tntp", "SiouxFalls_node.tntp", {}),
    ("Anaheim", "Anaheim_net.tntp", "Anaheim_trips.tntp", None, {}),
    ("Chicago-Sketch", "ChicagoSketch_net.tntp", "ChicagoSketch_trips.tntp",
     "ChicagoSketch_node.tntp", {}),
]


#: Units for the networks whose units neither the collection nor the inference settles
#: (the inference lists the plausible readings and refuses), and the reason for the choice.
UNITS: dict[str, tuple[list[str], str]] = {
    "Berlin-Mitte-Center": (["length_unit=ft", "time_unit=s"], "as inferred for Berlin-Center"),
    "Berlin-Mitte-Prenzlauerberg-Friedrichshain-Center": (["length_unit=ft", "time_unit=s"],
                                                          "as inferred for Berlin-Center"),
    "Berlin-Prenzlauerberg-Center": (["length_unit=ft", "time_unit=s"],
                                     "as inferred for Berlin-Center"),
    "Berlin-Tiergarten": (["length_unit=ft", "time_unit=s"], "as inferred for Berlin-Center"),
    "Braess-Example": (["length_unit=mi", "connectors=keep"], "abstract: no units"),
    "Hessen-Asymmetric": (["length_unit=km"], "a German network: speeds in km/h"),
    "Terrassa-Asymmetric": (["length_unit=km"], "a Spanish network: speeds in km/h"),
    "Winnipeg-Asymmetric": (["length_unit=km"], "a Canadian network: speeds in km/h"),
    "Sioux_Falls": (["length_unit=mi", "speed_unit=mph"], "Path4GMNS's units"),
    "Braess_Paradox": (["length_unit=mi", "speed_unit=mph"], "Path4GMNS's units"),
    "Two_Corridor": (["length_unit=mi", "speed_unit=mph"], "Path4GMNS's units"),
}


def _files(folder: Path) -> tuple[Path, Path, Path | None] | None:
    net = sorted(folder.glob("*_[nN]et.tntp"))
    trips = sorted(folder.glob("*_[tT]rips.tntp"))
    nodes = sorted(folder.glob("*_node.tntp"))
    if not net or not trips:
        return None
    return net[0], trips[0], nodes[0] if nodes else None


def _converter(folder: Path, files: tuple[Path, Path, Path | None] | None
               ) -> Callable[[ImportOptions], ImportResult]:
    if files is None:
        return lambda o: gmns_to_scenario(folder, o)
    net, trips, nodes = files
    return lambda o: tntp_to_scenario(net, trips, nodes, o)


def collection(folders: list[Path], gmns: bool, scale: float | None = None) -> None:
    """One row per network folder (module docstring)."""
    import numpy as np

    from headway.core.simulation.trips import gridlock_report
    from headway.networks.autoscale import with_auto_scale

    for folder in folders:
        files = None if gmns else _files(folder)
        if not gmns and files is None:
            continue
        settings, why = UNITS.get(folder.name, ([], ""))
        t0 = time.perf_counter()
        try:
            opts = ImportOptions().with_settings(settings)
            convert = _converter(folder, files)
            if scale is not None:
                opts = replace(opts, demand_scale=scale)
            first = convert(opts)
            if scale is None:
                result, found = with_auto_scale(
                    lambda s, o=opts, c=convert: c(replace(o, demand_scale=s)), first,
                    progress=lambda line: print("   ", line, flush=True))
                shown = found.scale
            else:
                result, shown = first, scale
        except ValueError as exc:
            print(f"{folder.name}: error: {exc}", flush=True)
            continue
        t1 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            write_scenario_dir(result, Path(tmp) / "s")
            sc = headway.load_scenario(Path(tmp) / "s" / "scenario.toml")
        params = make_params(sc)
        net_ = params.network
        both = np.stack([net_.link_av_headway_min_m, net_.link_human_headway_m])
        r = headway.rollout(params, np.broadcast_to(both, (params.horizon_steps, *both.shape)),
                            record_cells=False)
        shares = []
        for i in range(2):
            summ = r.summary(i)
            shares.append((summ.vehicles_exited / max(summ.vehicles_entered, 1e-12),
                           gridlock_report(r, index=i).count))
        t2 = time.perf_counter()
        changed = "; ".join(a.line() for a in result.adjustments) or "nothing"
        print(f"{folder.name}: {len(sc.nodes):,} nodes, {len(sc.links):,} links, "
              f"{len(sc.demand):,} OD pairs | options: {' '.join(settings) or 'defaults'}"
              f"{' (' + why + ')' if why else ''} | scale {shown:.4g} | minimum headway: "
              f"{shares[0][0]:.2%} arrived, {shares[0][1]} gridlocked links | uniform: "
              f"{shares[1][0]:.2%}, {shares[1][1]} gridlocked | import + auto scale "
              f"{t1 - t0:.0f} s, load + simulate {t2 - t1:.0f} s", flush=True)
        print(f"    changed: {changed}", flush=True)
        for n in result.notes:
            print(f"    note: {n}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared" / "data" / "tntp")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--networks", nargs="+", choices=[n[0] for n in NETWORKS],
                    default=[n[0] for n in NETWORKS])
    ap.add_argument("--collection", type=Path, default=None,
                    help="a copy of the TransportationNetworks collection (module docstring)")
    ap.add_argument("--gmns", type=Path, default=None, help="a folder of GMNS folders")
    ap.add_argument("--only", nargs="+", default=None, help="network folder names to run")
    ap.add_argument("--skip", nargs="+", default=[], help="network folder names to skip")
    ap.add_argument("--scale", type=float, default=None,
                    help="a fixed demand scale instead of --demand-scale auto")
    args = ap.parse_args()
    if args.collection is not None or args.gmns is not None:
        root = args.collection if args.collection is not None else args.gmns
        folders = sorted(d for d in root.iterdir() if d.is_dir() and d.name not in args.skip
                         and (args.only is None or d.name in args.only))
        collection(folders, gmns=args.collection is None, scale=args.scale)
        return
    with tempfile.TemporaryDirectory() as tmp:
        for folder, net, trips, nodes, opts in NETWORKS:
            if folder not in args.networks:
                continue
            d = args.data / folder
            t0, c0 = time.perf_counter(), time.process_time()
            result = tntp_to_scenario(d / net, d / trips, d / nodes if nodes else None,
                                      ImportOptions(**opts))
            t1, c1 = time.perf_counter(), time.process_time()
            out = Path(tmp) / folder
            write_scenario_dir(result, out)
            t2, c2 = time.perf_counter(), time.process_time()
            best = {"load": 1e9, "tables": 1e9, "parse": 1e9, "params": 1e9, "load_cpu": 1e9,
                    "params_cpu": 1e9}
            for _ in range(args.repeat):
                a, ca = time.perf_counter(), time.process_time()
                sc = headway.load_scenario(out / "scenario.toml")
                b, cb = time.perf_counter(), time.process_time()
                params = make_params(sc)
                b2, cb2 = time.perf_counter(), time.process_time()
                data = tomllib.loads((out / "scenario.toml").read_text(encoding="utf-8"))
                resolved, _ = resolve_tables(data, out, str(out / "scenario.toml"))
                c = time.perf_counter()
                parse_scenario(resolved, "x")
                e = time.perf_counter()
                new = {"load": b - a, "tables": c - b2, "parse": e - c, "params": b2 - b,
                       "load_cpu": cb - ca, "params_cpu": cb2 - cb}
                best = {k: min(best[k], new[k]) for k in best}
            total = (t1 - t0) + best["load"] + best["params"]
            total_cpu = (c1 - c0) + best["load_cpu"] + best["params_cpu"]
            print(f"{folder:15s} {len(sc.nodes):5d} nodes {len(sc.links):5d} links "
                  f"{len(sc.demand):6d} OD {params.network.num_paths:7d} paths | import "
                  f"{t1 - t0:5.2f} ({c1 - c0:5.2f}) s, write {t2 - t1:5.2f} ({c2 - c1:5.2f}) s | "
                  f"load {best['load']:5.2f} ({best['load_cpu']:5.2f}) s = TOML+CSV "
                  f"{best['tables']:5.2f} s + parse, validate, paths {best['parse']:5.2f} s |"
                  f" make_params {best['params']:5.2f} ({best['params_cpu']:5.2f}) s | import + "
                  f"load + make_params {total:5.2f} ({total_cpu:5.2f}) s (best of {args.repeat})",
                  flush=True)


if __name__ == "__main__":
    main()
