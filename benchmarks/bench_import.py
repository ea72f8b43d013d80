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
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tomllib
from pathlib import Path

import headway
from headway.core.params import make_params
from headway.core.parse import parse_scenario
from headway.core.tables import resolve_tables
from headway.networks import ImportOptions, tntp_to_scenario, write_scenario_dir

NETWORKS = [
    ("SiouxFalls", "SiouxFalls_net.tntp", "SiouxFalls_trips.tntp", "SiouxFalls_node.tntp", {}),
    ("Anaheim", "Anaheim_net.tntp", "Anaheim_trips.tntp", None, {}),
    ("Chicago-Sketch", "ChicagoSketch_net.tntp", "ChicagoSketch_trips.tntp",
     "ChicagoSketch_node.tntp", {}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared" / "data" / "tntp")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--networks", nargs="+", choices=[n[0] for n in NETWORKS],
                    default=[n[0] for n in NETWORKS])
    args = ap.parse_args()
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
