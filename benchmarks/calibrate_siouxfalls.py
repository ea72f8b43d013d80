"""Scan the demand scale of the built-in ``siouxfalls`` scenario under uniform headway.

For each scale it imports the shipped Sioux Falls TNTP files with the import defaults (AV share
0.5, docs/networks.md), simulates the whole horizon with every AV at the human headway
(``uniform``), and prints the total travel time, the completed trips, the vehicles still in the
network or queued at the end ("stuck"), and the mean time per completed trip against its
free-flow value (from the smallest scale, where nothing is congested).

The built-in's scale is the largest one of the scan that is congested (travel time per vehicle at
least 1.3 x free flow) but not gridlocked (at least 99.9% of the vehicles that entered arrive
within the horizon, which is twice the loading window).

    python benchmarks/calibrate_siouxfalls.py [--scales 0.02,0.05,0.1,0.2,0.3] [--out FILE]

``--out`` writes the CSV of the table. Uses the public API only (import, load, simulate), so it
runs unchanged on any dynamics core.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from headway import load_scenario, make_params, rollout
from headway.networks import write_scenario_dir
from headway.networks.siouxfalls import siouxfalls_result

CONGESTED_RATIO = 1.3
COMPLETED_FRACTION = 0.999


def run(scale: float, folder: Path) -> dict[str, float]:
    """Import at ``scale``, load the written folder, simulate under uniform headway."""
    result = siouxfalls_result(scale)
    out = folder / f"scale-{scale:g}"
    write_scenario_dir(result, out)
    t0 = time.perf_counter()
    scenario = load_scenario(out / "scenario.toml")
    params = make_params(scenario)
    t1 = time.perf_counter()
    sim = rollout(params, np.asarray(params.network.link_human_headway_m), record_cells=False)
    t2 = time.perf_counter()
    s = sim.summary()
    demand = result.vehicles
    return {
        "scale": scale,
        "vehicles": demand,
        "ttt_veh_h": s.ttt_veh_h,
        "entered": s.vehicles_entered,
        "completed": s.vehicles_exited,
        "completed_pct": 100.0 * s.vehicles_exited / s.vehicles_entered,
        "stuck": s.vehicles_in_network + s.vehicles_queued,
        "ttt_per_vehicle_s": 3600.0 * s.ttt_veh_h / demand,
        "load_s": t1 - t0,
        "sim_s": t2 - t1,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="0.02,0.05,0.1,0.15,0.2,0.3,0.5")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    scales = sorted(float(x) for x in args.scales.split(","))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scale in scales:
            rows.append(run(scale, Path(tmp)))
            r = rows[-1]
            print(f"scale {scale:6.3f}: {r['vehicles']:9.0f} veh demanded, {r['entered']:9.0f} "
                  f"entered  TTT {r['ttt_veh_h']:10.1f} veh·h  "
                  f"completed {r['completed']:9.0f} ({r['completed_pct']:6.2f}%)  stuck "
                  f"{r['stuck']:8.0f}  TTT/veh {r['ttt_per_vehicle_s']:7.0f} s  "
                  f"(load {r['load_s']:.1f} s, sim {r['sim_s']:.1f} s)", flush=True)
    free = rows[0]["ttt_per_vehicle_s"]
    ok = [r for r in rows if r["completed_pct"] >= 100 * COMPLETED_FRACTION
          and r["ttt_per_vehicle_s"] >= CONGESTED_RATIO * free]
    print(f"free-flow reference: {free:.0f} s per vehicle (scale {rows[0]['scale']:g})")
    if ok:
        print(f"largest congested, not gridlocked scale: {ok[-1]['scale']:g}")
    else:
        print("no scale of the scan is both congested and not gridlocked")
    if args.out is not None:
        cols = list(rows[0])
        args.out.write_text(",".join(cols) + "\n" + "".join(
            ",".join(f"{r[c]:.6g}" for c in cols) + "\n" for r in rows))


if __name__ == "__main__":
    main()
