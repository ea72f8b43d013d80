"""Time ``headway import tntp`` and the load of the imported scenario, per TNTP network.

The load (``headway.load_scenario`` of the written folder) includes reading the TOML and its CSV
tables, parsing, validation and the path sets (k shortest paths per OD pair,
``benchmarks/bench_paths.py`` times that step alone). Target (issue 9): the imported TNTP
Chicago-Sketch (93,135 OD pairs) loads in under 30 s.

    python benchmarks/bench_import.py [--data ../shared/data/tntp] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tomllib
from pathlib import Path

import headway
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
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for folder, net, trips, nodes, opts in NETWORKS:
            d = args.data / folder
            t0 = time.perf_counter()
            result = tntp_to_scenario(d / net, d / trips, d / nodes if nodes else None,
                                      ImportOptions(**opts))
            t1 = time.perf_counter()
            out = Path(tmp) / folder
            write_scenario_dir(result, out)
            t2 = time.perf_counter()
            best = {"load": 1e9, "tables": 1e9, "parse": 1e9}
            for _ in range(args.repeat):
                a = time.perf_counter()
                sc = headway.load_scenario(out / "scenario.toml")
                b = time.perf_counter()
                data = tomllib.loads((out / "scenario.toml").read_text(encoding="utf-8"))
                resolved, _ = resolve_tables(data, out, str(out / "scenario.toml"))
                c = time.perf_counter()
                parse_scenario(resolved, "x")
                e = time.perf_counter()
                best = {"load": min(best["load"], b - a), "tables": min(best["tables"], c - b),
                        "parse": min(best["parse"], e - c)}
            print(f"{folder:15s} {len(sc.nodes):5d} nodes {len(sc.links):5d} links "
                  f"{len(sc.demand):6d} OD | import {t1 - t0:5.2f} s, write {t2 - t1:5.2f} s | "
                  f"load {best['load']:5.2f} s = TOML+CSV {best['tables']:5.2f} s + parse and "
                  f"validate {best['parse']:5.2f} s (best of {args.repeat})", flush=True)


if __name__ == "__main__":
    main()
