"""String stability of SUMO's ACC and CACC at a given time gap (docs/capacity.md).

A platoon of ``N`` AVs starts in equilibrium on a straight one-lane road: every vehicle at
30 m/s, spaced ``v tau + minGap + length`` apart (eq. 1's spacing; ``insertionChecks="none"``,
as SUMO's CACC would otherwise refuse to insert at its own set gap). At 20 s a variable speed
sign makes the leader slow to 25 m/s for 5 s, then lets it go back to 30 m/s. From SUMO's fcd output
(every vehicle's speed every second) this prints each vehicle's lowest speed: a string-stable
platoon damps the dip down the string, a string-unstable one amplifies it (until vehicles
brake to a stop). It also gives the flow the platoon carries past a loop at 7.5 km.

    python benchmarks/sumo/stability.py --model acc --tau 0.6
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import capacity  # noqa: E402  (the benchmark's own folder)
import sumo_env  # noqa: E402

N_VEHICLES = 60
SEGMENTS = 40  # 10 km of 250 m edges
DIP_SPEED_MPS = 25.0
DIP_START_S, DIP_END_S = 20.0, 25.0
LOOP_EDGE = 30


def run(model: str, tau_s: float, work: Path) -> dict[str, float | list[float]]:
    """Lowest speed [m/s] of each vehicle, leader first, and the flow [veh/h] past 7.5 km."""
    net, edges = capacity.build_road(work, 1, SEGMENTS)
    spacing = capacity.spacing_m(tau_s)
    lead_x = spacing * N_VEHICLES + 10.0
    routes = ET.Element("routes")
    capacity.add_vtypes(routes, model, tau_s, 1.0)
    for i in range(N_VEHICLES):  # leader first; departure order = position order
        x = lead_x - i * spacing
        e = int(x // capacity.SEGMENT_M)
        ET.SubElement(routes, "route", id=f"r{i}", edges=" ".join(edges[e:]))
        ET.SubElement(routes, "vehicle", id=f"v{i:03d}", type="av", route=f"r{i}",
                      depart="0", departPos=f"{x - e * capacity.SEGMENT_M:.2f}",
                      departSpeed=f"{capacity.SPEED_MPS}", insertionChecks="none")
    lead_edge = int((lead_x + capacity.SPEED_MPS * DIP_START_S) // capacity.SEGMENT_M)
    add = ET.Element("additional")
    lanes = " ".join(f"{edges[k]}_0" for k in range(lead_edge, lead_edge + 4))
    vss = ET.SubElement(add, "variableSpeedSign", id="dip", lanes=lanes)
    ET.SubElement(vss, "step", time="0", speed=f"{capacity.SPEED_MPS}")
    ET.SubElement(vss, "step", time=f"{DIP_START_S}", speed=f"{DIP_SPEED_MPS}")
    ET.SubElement(vss, "step", time=f"{DIP_END_S}", speed=f"{capacity.SPEED_MPS}")
    ET.SubElement(add, "instantInductionLoop", id="loop", lane=f"{edges[LOOP_EDGE]}_0", pos="0",
                  file="loops.xml")
    rou, addf = work / "platoon.rou.xml", work / "platoon.add.xml"
    ET.ElementTree(routes).write(rou)
    ET.ElementTree(add).write(addf)
    cmd = [str(sumo_env.binary("sumo")), "-n", str(net), "-r", str(rou), "-a", str(addf),
           "--step-length", f"{capacity.STEP_S}", "--end", "400", "--no-step-log", "true",
           "--no-warnings", "true", "--fcd-output", "fcd.xml", "--device.fcd.period", "1",
           "--collision.action", "warn", "--time-to-teleport", "-1"]
    res = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"sumo failed:\n{res.stderr.strip()}")
    low: dict[str, float] = {}
    for ts in ET.parse(work / "fcd.xml").getroot().iter("timestep"):
        if float(ts.get("time", "0")) < DIP_START_S:
            continue
        for v in ts.iter("vehicle"):
            vid, s = v.get("id", ""), float(v.get("speed", "0"))
            low[vid] = min(low.get(vid, s), s)
    times = sorted(float(el.get("time", "0"))
                   for el in ET.parse(work / "loops.xml").getroot().iter("instantOut")
                   if el.get("state") == "enter")
    flow = 3600.0 * (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
    return {"lowest_mps": [low[k] for k in sorted(low)], "flow_vph": flow}


def run_all(out: Path) -> None:
    """Both AV models at every time gap of the grid; write ``out/stability.csv``."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="headway-sumo-stab-") as tmp:
        for model in capacity.MODELS:
            for tau in capacity.TAUS:
                work = Path(tmp) / f"{model}-{tau:g}"
                work.mkdir()
                res = run(model, tau, work)
                low = res["lowest_mps"]
                assert isinstance(low, list)
                rows.append({"model": model, "tau_s": tau, "lowest_2_mps": low[1],
                             "lowest_10_mps": low[9], "lowest_20_mps": low[19],
                             "lowest_40_mps": low[39], "lowest_60_mps": low[-1],
                             "flow_vph": res["flow_vph"],
                             "eq1_vph": capacity.eq1_capacity_vph(1, 1.0, tau)})
                print(f"stability {model} {tau:g} s: vehicle 60 lowest {low[-1]:.2f} m/s",
                      file=sys.stderr, flush=True)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "stability.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", choices=capacity.MODELS, default="acc")
    ap.add_argument("--tau", type=float, default=0.6, help="AV time gap [s]")
    args = ap.parse_args(argv)
    if args.tau <= 0.0:
        print(f"error: --tau {args.tau} s must be positive", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="headway-sumo-stab-") as tmp:
        try:
            sumo_env.ensure_venv()
            out = run(args.model, args.tau, Path(tmp))
        except RuntimeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    low = out["lowest_mps"]
    assert isinstance(low, list)
    picks = [0, 1, 4, 9, 19, 39, N_VEHICLES - 1]
    print(f"{args.model.upper()} tau {args.tau:g} s: lowest speed of vehicle "
          + ", ".join(f"{i + 1}: {low[i]:.2f}" for i in picks if i < len(low))
          + f" m/s; flow past 7.5 km {out['flow_vph']:,.0f} veh/h "
          f"(eq. 1: {capacity.eq1_capacity_vph(1, 1.0, args.tau):,.0f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
