"""Scan the demand scale of any scenario under uniform headway (the rule of
``benchmarks/calibrate_siouxfalls.py``, applied to an imported network such as Anaheim).

All scales are simulated in one batched rollout: batch member i starts from the scenario's
initial state with its demand profile multiplied by scale i (``initial_state(...,
demand_scale=)``), every AV at the human headway. For each scale it prints the TTT, the vehicles
that entered and arrived, those still in the network or queued at the end, and the time per
vehicle against the smallest scale's (free flow). The chosen scale is the largest one that is
congested (at least 1.3 x the free-flow time per vehicle) and not gridlocked (at least 99.9% of
the vehicles that entered arrive within the horizon), as for the built-in siouxfalls.

    python benchmarks/calibrate_demand.py SCENARIO [--scales 0.02,0.1,0.2,0.3,0.5,0.7,1]

Import the network at the chosen scale with ``headway import tntp ... --demand-scale X``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from headway import initial_state, load_scenario, make_params, rollout

CONGESTED_RATIO = 1.3
COMPLETED_FRACTION = 0.999


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--scales", default="0.02,0.1,0.2,0.3,0.5,0.7,1")
    args = ap.parse_args()
    scales = np.array(sorted(float(x) for x in args.scales.split(",")))
    params = make_params(load_scenario(args.scenario))
    head = np.asarray(params.network.link_human_headway_m, dtype=float)
    t0 = time.perf_counter()
    state = initial_state(params, scales.size, demand_scale=scales)
    sim = rollout(params, head, state=state,
                  record_cells=False)
    print(f"{scales.size} scales in one rollout: {time.perf_counter() - t0:.1f} s "
          f"(load {os.getloadavg()[0]:.1f})")
    rows = []
    for i, scale in enumerate(scales):
        s = sim.summary(i)
        per_vehicle = 3600.0 * s.ttt_veh_h / max(s.vehicles_entered, 1e-9)
        rows.append((scale, s, per_vehicle, 100.0 * s.vehicles_exited / s.vehicles_entered))
    free = rows[0][2]
    for scale, s, per_vehicle, done in rows:
        print(f"scale {scale:6.3f}: entered {s.vehicles_entered:9.0f}  TTT {s.ttt_veh_h:10.1f} "
              f"veh·h  arrived {s.vehicles_exited:9.0f} ({done:6.2f}%)  stuck "
              f"{s.vehicles_in_network + s.vehicles_queued:8.0f}  TTT/veh {per_vehicle:6.0f} s "
              f"({per_vehicle / free:4.2f} x free flow)")
    ok = [r for r in rows if r[3] >= 100 * COMPLETED_FRACTION and r[2] >= CONGESTED_RATIO * free]
    print(f"free-flow reference: {free:.0f} s per vehicle (scale {rows[0][0]:g})")
    if ok:
        print(f"largest congested, not gridlocked scale: {ok[-1][0]:g}")
    else:
        print("no scale of the scan is both congested and not gridlocked")


if __name__ == "__main__":
    main()
