"""One dynamic check: braess-highway's bottleneck link in SUMO against the CTM (docs/capacity.md).

braess-highway's route choice sends 99.9% of its O -> D demand onto link 0 (O -> V: 4 km,
3 lanes, 30 m/s; ``headway simulate braess-highway`` and the outflows of links 0 and 1 in its
links.csv), whose capacity is below the 4 veh/s peak: link 0 is the bottleneck and the
vehicles it cannot take wait at the origin. This script runs link 0 alone with the scenario's
whole O -> D demand profile (AV share 0.5) under the uniform headway (AVs at the human 45 m)
and the minimum (18 m):

- **CTM**: headway's own model on a one-link scenario cut from braess-highway (its link 0,
  cells, dt and demand unchanged, destination V); queue = the origin queue [veh], discharge =
  the last cell's outflow [veh/h].
- **SUMO**: a 3-lane road of 8 edges of 500 m (the CTM's cells) behind a 500 m loading edge,
  the same demand as one flow per minute at the profile's mean rate in that minute, random
  mix; humans Krauss, AVs CACC. Vehicles are inserted anywhere free on the loading edge
  (``departPos="random_free"``) at the highest safe speed, so that the road, not SUMO's
  insertion, limits what enters: inserted at the road's start (``departPos="base"``), SUMO
  gets fewer vehicles into the three lanes than they carry (``--insertion`` prints both).
  A space headway beta of the scenario is a spacing ``v tau + minGap + length`` in SUMO, so
  humans get tau = (45 - 7.5) / 30 = 1.25 s and AVs (45 - 7.5) / 30 = 1.25 s (uniform) or
  (18 - 7.5) / 30 = 0.35 s (minimum): in equilibrium every SUMO vehicle keeps the spacing
  eq. 1 gives it. Queue = the vehicles waiting for insertion (summary output), discharge = the
  vehicles leaving link 0's last edge per minute (edgeData).

    python benchmarks/sumo/dynamic.py --out runs/sumo      # writes runs/sumo/dynamic.csv
    python benchmarks/sumo/dynamic.py --insertion          # SUMO's insertion capacity
    python benchmarks/sumo/dynamic.py --ctm-platoon        # the CTM with capacity_model "platoon"
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import time
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import capacity  # noqa: E402  (the benchmark's own folder)
import sumo_env  # noqa: E402

from headway.core.arrays.params import make_params  # noqa: E402
from headway.core.scenarios.builtins import builtin_path  # noqa: E402
from headway.core.scenarios.parse import parse_scenario  # noqa: E402
from headway.core.simulation.dynamics import rollout  # noqa: E402

SCENARIO = "braess-highway"
LINK = "0"
MINUTE_S = 60.0
HEADWAYS_M = {"uniform": 45.0, "minimum": 18.0}
STEP_S = 0.1


def corridor_data() -> dict[str, Any]:
    """braess-highway cut to its link 0 and the O -> V demand (the scenario's O -> D profile)."""
    data = tomllib.loads(builtin_path(SCENARIO).read_text(encoding="utf-8"))
    link = next(lk for lk in data["links"] if lk["id"] == LINK)
    data["name"] = f"{SCENARIO}-link-{LINK}"
    data["nodes"] = [n for n in data["nodes"] if n["id"] in (link["from"], link["to"])]
    data["links"] = [link]
    data["demand"] = [dict(d, destination=link["to"]) for d in data["demand"]]
    return data


def ctm_series(headway_m: float, capacity_model: str = "mixed") -> dict[str, np.ndarray]:
    """Per-step time [s], origin queue [veh] and the link's discharge [veh/h] in the CTM, the
    link with ``capacity_model`` ("mixed": eq. 1, as braess-highway; or "platoon")."""
    data = corridor_data()
    data["links"][0]["capacity_model"] = capacity_model
    params = make_params(parse_scenario(data, f"<{SCENARIO} link {LINK}>"))
    res = rollout(params, np.full(params.network.num_links, headway_m))
    dt = float(params.dt_s)
    steps = res.vehicles_queued.shape[0]
    return {"time_s": dt * np.arange(1, steps + 1), "queue_veh": res.vehicles_queued[:, 0],
            "discharge_vph": 3600.0 * res.cell_outflow_vps[:, 0, -1]}


def demand_per_minute() -> tuple[np.ndarray, float]:
    """The O -> D demand as mean rates [veh/s] per minute, and the AV share."""
    data = corridor_data()
    (dem,) = data["demand"]
    horizon = float(data["simulation"]["dt_s"]) * int(data["simulation"]["horizon_steps"])
    edges = np.arange(0.0, horizon + MINUTE_S, MINUTE_S)
    fine = np.linspace(0.0, horizon, int(horizon) * 10 + 1)
    rate = np.interp(fine, dem["times_s"], dem["rates_vps"], right=0.0)
    means = np.array([rate[(fine >= a) & (fine < b)].mean() for a, b in zip(edges[:-1], edges[1:],
                                                                           strict=True)])
    return means, float(dem["av_share"])


def spacing_to_tau_s(beta_m: float) -> float:
    """SUMO time gap [s] whose equilibrium spacing v tau + minGap + length is ``beta_m``."""
    return (beta_m - capacity.MIN_GAP_M - capacity.LENGTH_M) / capacity.SPEED_MPS


def sumo_series(headway_m: float, work: Path, human_m: float = 45.0) -> dict[str, np.ndarray]:
    """Per-minute time [s], insertion backlog [veh] and discharge [veh/h] in SUMO."""
    data = corridor_data()
    link = data["links"][0]
    lanes, cells = int(link["lanes"]), int(link["cells"])
    horizon = float(data["simulation"]["dt_s"]) * int(data["simulation"]["horizon_steps"])
    # e0: the loading edge, e1..e{cells}: link 0, then one exit edge.
    net, edges = capacity.build_road(work, lanes, cells + 2, float(link["length_m"]) / cells)
    rates, alpha = demand_per_minute()
    routes = ET.Element("routes")
    capacity.add_vtypes(routes, "cacc", spacing_to_tau_s(headway_m), alpha,
                        human_tau_s=spacing_to_tau_s(human_m))
    ET.SubElement(routes, "route", id="r", edges=" ".join(edges))
    for i, q in enumerate(rates):
        if q > 0.0:
            ET.SubElement(routes, "flow", id=f"m{i}", type="mix", route="r",
                          begin=f"{i * MINUTE_S}", end=f"{(i + 1) * MINUTE_S}",
                          vehsPerHour=f"{3600.0 * q:.6f}", departLane="free",
                          departPos="random_free", departSpeed="max")
    add = ET.Element("additional")
    ET.SubElement(add, "edgeData", id="cells", period=f"{MINUTE_S}", file="edges.xml")
    rou, addf = work / "corridor.rou.xml", work / "corridor.add.xml"
    ET.ElementTree(routes).write(rou)
    ET.ElementTree(add).write(addf)
    cmd = [str(sumo_env.binary("sumo")), "-n", str(net), "-r", str(rou), "-a", str(addf),
           "--step-length", f"{STEP_S}", "--end", f"{horizon}", "--seed", "1",
           "--summary-output", "summary.xml", "--no-step-log", "true", "--no-warnings", "true",
           "--time-to-teleport", "-1", "--collision.action", "warn"]
    res = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"sumo failed:\n{res.stderr.strip()}")
    waiting = {float(s.get("time", "0")): float(s.get("waiting", "0"))
               for s in ET.parse(work / "summary.xml").getroot().iter("step")}
    times = np.arange(MINUTE_S, horizon + 0.5 * MINUTE_S, MINUTE_S)
    left = np.zeros(len(times))
    for interval in ET.parse(work / "edges.xml").getroot().iter("interval"):
        i = int(round(float(interval.get("begin", "0")) / MINUTE_S))
        for e in interval.iter("edge"):
            if e.get("id") == edges[-2] and i < len(left):
                left[i] = float(e.get("left", "0"))
    queue = np.array([waiting.get(round(t - STEP_S, 1), waiting.get(t, 0.0)) for t in times])
    return {"time_s": times, "queue_veh": queue, "discharge_vph": left * 3600.0 / MINUTE_S}


def insertion_vph(depart_pos: str, work: Path, seconds: float = 400.0,
                  demand_vph: float = 14400.0) -> float:
    """Vehicles per hour SUMO inserts into link 0's road (uniform headway mix) against
    ``demand_vph`` when they depart at ``depart_pos`` of its first edge."""
    link = corridor_data()["links"][0]
    lanes, cells = int(link["lanes"]), int(link["cells"])
    net, edges = capacity.build_road(work, lanes, cells, float(link["length_m"]) / cells)
    routes = ET.Element("routes")
    tau = spacing_to_tau_s(HEADWAYS_M["uniform"])
    capacity.add_vtypes(routes, "cacc", tau, 0.5, human_tau_s=tau)
    ET.SubElement(routes, "route", id="r", edges=" ".join(edges))
    ET.SubElement(routes, "flow", id="f", type="mix", route="r", begin="0", end=f"{seconds}",
                  vehsPerHour=f"{demand_vph}", departLane="free", departPos=depart_pos,
                  departSpeed="max")
    rou = work / "insertion.rou.xml"
    ET.ElementTree(routes).write(rou)
    cmd = [str(sumo_env.binary("sumo")), "-n", str(net), "-r", str(rou), "--step-length",
           f"{STEP_S}", "--end", f"{seconds}", "--no-step-log", "true", "--no-warnings", "true",
           "--tripinfo-output", "tripinfo.xml", "--tripinfo-output.write-unfinished", "true"]
    res = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"sumo failed:\n{res.stderr.strip()}")
    inserted = sum(float(t.get("depart", "-1")) >= 0.0
                   for t in ET.parse(work / "tripinfo.xml").getroot().iter("tripinfo"))
    return 3600.0 * inserted / seconds


def ctm_minute(ctm: dict[str, np.ndarray], t: float) -> tuple[float, float]:
    """The CTM's origin queue [veh] at minute mark ``t`` [s] and its mean discharge [veh/h]
    over the minute before it (the sampling of SUMO's series)."""
    window = (ctm["time_s"] > t - MINUTE_S) & (ctm["time_s"] <= t)
    k = min(int(np.searchsorted(ctm["time_s"], t)), len(ctm["queue_veh"]) - 1)
    return float(ctm["queue_veh"][k]), float(ctm["discharge_vph"][window].mean())


def run(out: Path) -> list[dict[str, float | str]]:
    """Both headways in both simulators; write ``out/dynamic.csv`` (one row per minute)."""
    rows: list[dict[str, float | str]] = []
    with tempfile.TemporaryDirectory(prefix="headway-sumo-dyn-") as tmp:
        for name, h in HEADWAYS_M.items():
            started = time.perf_counter()
            ctm = ctm_series(h)
            work = Path(tmp) / name
            work.mkdir()
            sim = sumo_series(h, work)
            for i, t in enumerate(sim["time_s"]):
                q, d = ctm_minute(ctm, float(t))
                rows.append({"headway": name, "time_s": float(t),
                             "sumo_queue_veh": float(sim["queue_veh"][i]),
                             "sumo_discharge_vph": float(sim["discharge_vph"][i]),
                             "ctm_queue_veh": q, "ctm_discharge_vph": d})
            print(f"dynamic {name} ({h:g} m): SUMO peak queue "
                  f"{sim['queue_veh'].max():,.0f} veh, CTM {ctm['queue_veh'].max():,.0f} veh; "
                  f"{time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "dynamic.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return rows


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/sumo"))
    ap.add_argument("--insertion", action="store_true",
                    help="print SUMO's insertion capacity at the road's start and anywhere free")
    ap.add_argument("--ctm-platoon", action="store_true",
                    help="print the CTM's queue and discharge with the link's capacity_model "
                         "'platoon' (no SUMO)")
    args = ap.parse_args(argv)
    if args.ctm_platoon:
        for name, h in HEADWAYS_M.items():  # per minute, as dynamic.csv and report.py
            ctm = ctm_series(h, "platoon")
            marks = np.arange(MINUTE_S, ctm["time_s"][-1] + 0.5 * MINUTE_S, MINUTE_S)
            q, d = np.array([ctm_minute(ctm, float(t)) for t in marks]).T
            print(f"CTM, capacity_model platoon, {name} ({h:g} m): peak queue {q.max():,.0f} veh, "
                  f"queued time {q.sum() * MINUTE_S / 3600.0:,.1f} veh·h, discharge while "
                  f"queued {d[q > 1.0].mean():,.0f} veh/h")
        return 0
    try:
        sumo_env.ensure_venv()
        if args.insertion:
            for pos in ("base", "random_free"):
                with tempfile.TemporaryDirectory(prefix="headway-sumo-ins-") as tmp:
                    print(f"departPos={pos}: {insertion_vph(pos, Path(tmp)):,.0f} veh/h "
                          "inserted against 14,400 veh/h into 3 lanes that carry 7,200")
            return 0
        run(args.out)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / 'dynamic.csv'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
