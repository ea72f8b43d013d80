"""Queue-discharge capacity of mixed human/AV traffic in SUMO against eq. 1 (docs/capacity.md).

A straight road of ``lanes`` lanes at 30 m/s: 3 km upstream of a traffic light, 3 km
downstream, cut into 250 m edges (one edgeData measurement section each). Vehicles enter at
2,400 veh/h per lane while the light is red (``RED_S``: 300 s on one lane, 150 s on two, 200
vehicles in all, i.e. 100 a lane on two lanes); the queue they form is released at once and
measured as it discharges:

- **queue-discharge flow** [veh/h]: instant induction loops 1 km past the stop line on every
  lane; the crossings of all vehicles (every one entered before the green and joined the
  queue before the start wave reached its tail), the first ``SKIP_FIRST`` per lane (start-up)
  and the last ``SKIP_LAST`` per lane left out: (n - 1) / (t_last - t_first) over all lanes;
- **flow against density**: every 250 m section every 30 s, edgeData's density [veh/km] and
  space-mean speed [m/s], flow = density x speed (Edie's definitions);
- the realised mix at the loop: AV fraction and the share of vehicles that are AVs following an
  AV on the same lane, with which both macroscopic models are also evaluated exactly for the
  measured sample (so sampling noise of the random mix is not counted as model error).

Vehicle types (SUMO 1.28 defaults except where named): length 5 m, minGap 2.5 m,
speedFactor 1 with speedDev 0 (every vehicle wants exactly 30 m/s); humans Krauss with tau 1.5 s
and sigma 0 (or ``--sigma``); AVs ``ACC`` or ``CACC`` with tau = the AV time gap; a CACC vehicle
behind a non-CACC leader switches to SUMO's ACC mode with ``tauCACCToACC`` = the human 1.5 s,
which is the premise of the platoon variant (an AV keeps its short gap only behind an AV).
Step 0.1 s (the ACC/CACC models are calibrated for it), random mix by a vTypeDistribution.

The headway of eq. 1 is a space headway beta [m]; at speed v a SUMO vehicle with time gap tau
keeps a spacing ``beta = v tau + minGap + length`` (Krauss: gap = v tau in equilibrium; ACC/CACC
gap control: the same), which is the mapping used here.

    python benchmarks/sumo/capacity.py --out runs/sumo           # the whole grid, CSV
    python benchmarks/sumo/capacity.py --alpha 0.5 --tau 0.6 --model acc --lanes 1
    python benchmarks/sumo/capacity.py --alpha 1 --tau 1.5 --model acc --lanes 1 --red 150
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sumo_env  # noqa: E402  (the benchmark's own folder)

SPEED_MPS = 30.0
LENGTH_M = 5.0
MIN_GAP_M = 2.5
HUMAN_TAU_S = 1.5
SEGMENT_M = 250.0
UPSTREAM_SEGMENTS = 12
DOWNSTREAM_SEGMENTS = 12
#: Red phase [s] by lane count: 300 s on one lane, 150 s on two (200 queued vehicles in all:
#: 100 a lane on two lanes, which makes the start-up weigh more there, docs/capacity.md).
RED_S = {1: 300.0, 2: 150.0}
ENTRY_VPH_PER_LANE = 2400.0
LOOP_DOWNSTREAM_M = 1000.0
STEP_S = 0.1
END_S = 1500.0
SKIP_FIRST = 10
SKIP_LAST = 5
EDGE_DATA_PERIOD_S = 30.0
MODELS = ("acc", "cacc")
ALPHAS = tuple(round(0.1 * i, 1) for i in range(11))
#: AV time gaps [s]: 0.6 s to 2 s, the AV headway bounds of braess-highway (18-60 m at 30 m/s)
#: and siouxfalls (0.4 to 1.33 times the human headway) as time gaps.
TAUS = (0.6, 1.0, 1.5, 2.0)
LANES = (1, 2)
#: SUMO processes at a time (the machine's two cores; every run is independent and seeded).
JOBS = min(2, os.cpu_count() or 1)


def spacing_m(tau_s: float, speed_mps: float = SPEED_MPS) -> float:
    """Equilibrium spacing [m] of a SUMO vehicle with time gap ``tau_s`` at ``speed_mps``:
    the space headway beta of eq. 1 (v tau + minGap + length)."""
    return speed_mps * tau_s + MIN_GAP_M + LENGTH_M


def eq1_capacity_vph(lanes: int, alpha: float, tau_av_s: float) -> float:
    """Eq. 1 capacity v n_c [veh/h]: n_c = b / (alpha beta^a + (1 - alpha) beta^h)."""
    beta = alpha * spacing_m(tau_av_s) + (1.0 - alpha) * spacing_m(HUMAN_TAU_S)
    return 3600.0 * SPEED_MPS * lanes / beta


def platoon_capacity_vph(lanes: int, alpha: float, tau_av_s: float) -> float:
    """Platoon-variant capacity [veh/h] under random order: an AV keeps beta^a only behind an
    AV (probability alpha), so n_c = b / (alpha^2 beta^a + (1 - alpha^2) beta^h)."""
    a2 = alpha * alpha
    beta = a2 * spacing_m(tau_av_s) + (1.0 - a2) * spacing_m(HUMAN_TAU_S)
    return 3600.0 * SPEED_MPS * lanes / beta


@dataclass(frozen=True)
class Point:
    """One grid point: AV model, AV time gap [s], AV share, lanes, human sigma, seed."""

    model: str
    tau_s: float
    alpha: float
    lanes: int
    sigma: float = 0.0
    seed: int = 1


@dataclass
class Result:
    """What one SUMO run measured (flows in veh/h, densities in veh/km, speeds in m/s)."""

    model: str
    tau_s: float
    alpha: float
    lanes: int
    sigma: float
    seed: int
    crossed_veh: int
    measured_veh: int
    realised_alpha: float
    realised_av_after_av: float
    discharge_vph: float
    loop_speed_mps: float
    loop_speed_min_mps: float
    flow_30s_min_vph: float
    flow_30s_max_vph: float
    detector_max_vph: float
    detector_density_vpkm: float
    eq1_vph: float
    platoon_vph: float
    eq1_sample_vph: float
    platoon_sample_vph: float
    wall_s: float
    lane_changes: int = 0
    """Lane changes after the green on the edges past the light (SUMO's lanechange output)."""


def build_road(folder: Path, lanes: int, segments: int, segment_m: float = SEGMENT_M,
               light_after: int | None = None, speed_mps: float = SPEED_MPS
               ) -> tuple[Path, list[str]]:
    """Write and netconvert a straight road of ``segments`` edges ``e0 ...`` of ``segment_m``
    [m] and ``lanes`` lanes, with a traffic light at the end of edge ``light_after`` (its node
    is ``n{light_after + 1}``) when given; return (net file, edge ids in order)."""
    nodes = ET.Element("nodes")
    for i in range(segments + 1):
        kind = "traffic_light" if light_after is not None and i == light_after + 1 else "priority"
        ET.SubElement(nodes, "node", id=f"n{i}", x=f"{i * segment_m:.1f}", y="0", type=kind)
    edges = ET.Element("edges")
    ids = [f"e{i}" for i in range(segments)]
    for i, eid in enumerate(ids):
        ET.SubElement(edges, "edge", id=eid, attrib={"from": f"n{i}", "to": f"n{i + 1}"},
                      numLanes=str(lanes), speed=f"{speed_mps}")
    nod, edg, net = folder / "road.nod.xml", folder / "road.edg.xml", folder / "road.net.xml"
    ET.ElementTree(nodes).write(nod)
    ET.ElementTree(edges).write(edg)
    subprocess.run([str(sumo_env.binary("netconvert")), "--node-files", str(nod),
                    "--edge-files", str(edg), "--output-file", str(net),
                    "--no-turnarounds", "true", "--no-internal-links", "true",
                    "--junctions.corner-detail", "0", "--offset.disable-normalization", "true",
                    "--no-warnings", "true"],
                   check=True, capture_output=True, text=True)
    return net, ids


def build_network(folder: Path, lanes: int) -> tuple[Path, list[str], str]:
    """The capacity road: 3 km, a light, 3 km; return (net file, edge ids, light id)."""
    net, ids = build_road(folder, lanes, UPSTREAM_SEGMENTS + DOWNSTREAM_SEGMENTS,
                          light_after=UPSTREAM_SEGMENTS - 1)
    return net, ids, f"n{UPSTREAM_SEGMENTS}"


def add_vtypes(root: ET.Element, model: str, av_tau_s: float, alpha: float,
               human_tau_s: float = HUMAN_TAU_S, sigma: float = 0.0) -> None:
    """The vehicle types ``human`` (Krauss) and ``av`` (``model`` ACC or CACC, a CACC vehicle
    switching to ACC at ``human_tau_s`` behind a non-CACC leader) and the random mix ``mix``
    with AV share ``alpha``."""
    common = dict(length=f"{LENGTH_M}", minGap=f"{MIN_GAP_M}", speedFactor="1", speedDev="0",
                  maxSpeed=f"{SPEED_MPS}")
    ET.SubElement(root, "vType", id="human", carFollowModel="Krauss", tau=f"{human_tau_s}",
                  sigma=f"{sigma}", color="0.6,0.6,0.6", **common)
    av = dict(common, tau=f"{av_tau_s}", color="1,0,0")
    if model == "cacc":
        av["tauCACCToACC"] = f"{human_tau_s}"
    ET.SubElement(root, "vType", id="av", carFollowModel=model.upper(), **av)
    dist = ET.SubElement(root, "vTypeDistribution", id="mix")
    if alpha < 1.0:
        ET.SubElement(dist, "vType", refId="human", probability=f"{1.0 - alpha}")
    if alpha > 0.0:
        ET.SubElement(dist, "vType", refId="av", probability=f"{alpha}")


def write_inputs(folder: Path, point: Point, edges: Sequence[str], light: str
                 ) -> tuple[Path, Path]:
    """Routes (types, the entering flow) and additionals (light program, loops, edgeData)."""
    routes = ET.Element("routes")
    add_vtypes(routes, point.model, point.tau_s, point.alpha, sigma=point.sigma)
    ET.SubElement(routes, "route", id="r", edges=" ".join(edges))
    ET.SubElement(routes, "flow", id="f", type="mix", route="r", begin="0", end=f"{RED_S[point.lanes]}",
                  vehsPerHour=f"{ENTRY_VPH_PER_LANE * point.lanes}", departLane="free",
                  departSpeed="max")
    add = ET.Element("additional")
    tl = ET.SubElement(add, "tlLogic", id=light, type="static", programID="red_then_green",
                       offset="0")
    ET.SubElement(tl, "phase", duration=f"{RED_S[point.lanes]}", state="r" * point.lanes)
    ET.SubElement(tl, "phase", duration=f"{10 * END_S}", state="G" * point.lanes)
    loop_edge = int(LOOP_DOWNSTREAM_M // SEGMENT_M)
    pos = LOOP_DOWNSTREAM_M - loop_edge * SEGMENT_M
    for lane in range(point.lanes):
        ET.SubElement(add, "instantInductionLoop", id=f"loop_{lane}",
                      lane=f"e{UPSTREAM_SEGMENTS + loop_edge}_{lane}", pos=f"{pos:.1f}",
                      file="loops.xml")
    ET.SubElement(add, "edgeData", id="sections", period=f"{EDGE_DATA_PERIOD_S}",
                  file="edges.xml", excludeEmpty="true")
    rou, addf = folder / "road.rou.xml", folder / "road.add.xml"
    ET.ElementTree(routes).write(rou)
    ET.ElementTree(add).write(addf)
    return rou, addf


def _crossings_with_ids(path: Path) -> list[tuple[float, int, str, float, str]]:
    """(time, lane, vehicle type, speed, id) of every vehicle entering a loop, in time order."""
    out = []
    for el in ET.parse(path).getroot().iter("instantOut"):
        if el.get("state") == "enter":
            out.append((float(el.get("time", "0")), int(el.get("id", "loop_0").split("_")[1]),
                        el.get("type", ""), float(el.get("speed", "0")), el.get("vehID", "")))
    out.sort()
    return out


def edge_samples(path: Path, lanes: int) -> list[tuple[str, float, float, float]]:
    """(edge, interval begin [s], density [veh/km/lane], flow [veh/h/lane]) per section and
    interval, from edgeData's density and space-mean speed."""
    out = []
    for interval in ET.parse(path).getroot().iter("interval"):
        begin = float(interval.get("begin", "0"))
        for e in interval.iter("edge"):
            k = float(e.get("density", "0")) / lanes
            u = float(e.get("speed", "0"))
            out.append((e.get("id", ""), begin, k, k * u * 3.6))
    return out


def measure(folder: Path, point: Point) -> dict[str, float]:
    """Discharge flow and the realised mix from the loops of one finished run."""
    rows = _crossings_with_ids(folder / "loops.xml")
    keep: list[tuple[float, int, str, float, str]] = []
    av_after_av = 0
    for lane in range(point.lanes):
        lane_rows = [r for r in rows if r[1] == lane]
        for i in range(SKIP_FIRST, len(lane_rows) - SKIP_LAST):
            keep.append(lane_rows[i])
            av_after_av += lane_rows[i][2] == "av" and lane_rows[i - 1][2] == "av"
    keep.sort()
    if len(keep) < 20:
        raise RuntimeError(f"{point}: only {len(keep)} vehicles measured")
    times = [r[0] for r in keep]
    n = len(keep)
    discharge = 3600.0 * (n - 1) / (times[-1] - times[0])
    n_av = sum(r[2] == "av" for r in keep)
    # Exact predictions for the measured sample: mean spacing over its vehicles.
    beta_h, beta_a = spacing_m(HUMAN_TAU_S), spacing_m(point.tau_s)
    eq1_beta = (n_av * beta_a + (n - n_av) * beta_h) / n
    pl_beta = (av_after_av * beta_a + (n - av_after_av) * beta_h) / n
    # 30 s flows at the loop while the platoon passes: the oscillation of string instability.
    flows = []
    t0 = times[0]
    while t0 + 30.0 <= times[-1]:
        flows.append(120.0 * sum(t0 <= t < t0 + 30.0 for t in times))
        t0 += 30.0
    speeds = [r[3] for r in keep]
    return dict(crossed_veh=len(rows), measured_veh=n, realised_alpha=n_av / n,
                realised_av_after_av=av_after_av / n, discharge_vph=discharge,
                loop_speed_mps=sum(speeds) / n, loop_speed_min_mps=min(speeds),
                flow_30s_min_vph=min(flows, default=discharge),
                flow_30s_max_vph=max(flows, default=discharge),
                eq1_sample_vph=3600.0 * SPEED_MPS * point.lanes / eq1_beta,
                platoon_sample_vph=3600.0 * SPEED_MPS * point.lanes / pl_beta)


def run_point(point: Point, work: Path, keep_edges: bool = False,
              network: tuple[Path, list[str], str] | None = None
              ) -> tuple[Result, list[tuple[str, float, float, float]]]:
    """Build (unless ``network``, :func:`build_network`'s result for the point's lane count,
    is given), run SUMO headless and measure one grid point (``work`` is a scratch folder)."""
    started = time.perf_counter()
    work.mkdir(parents=True, exist_ok=True)
    net, edges, light = network if network is not None else build_network(work, point.lanes)
    rou, add = write_inputs(work, point, edges, light)
    cmd = [str(sumo_env.binary("sumo")), "-n", str(net), "-r", str(rou), "-a", str(add),
           "--step-length", f"{STEP_S}", "--end", f"{END_S}", "--seed", str(point.seed),
           "--no-step-log", "true",
           "--no-warnings", "true", "--collision.action", "warn",
           "--time-to-teleport", "-1", "--lanechange-output", "lanechanges.xml"]
    res = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"sumo failed for {point}:\n{res.stderr.strip()}")
    m = measure(work, point)
    changes = sum(float(c.get("time", "0")) > RED_S[point.lanes]
                  and int(c.get("from", "e0_0").split("_")[0][1:]) >= UPSTREAM_SEGMENTS
                  for c in ET.parse(work / "lanechanges.xml").getroot().iter("change"))
    samples = edge_samples(work / "edges.xml", point.lanes)
    downstream = [(k, q) for e, _, k, q in samples
                  if int(e[1:]) > UPSTREAM_SEGMENTS]  # past the first edge after the light
    k_max, q_max = max(downstream, key=lambda kq: kq[1])
    m["detector_max_vph"] = q_max * point.lanes
    m["detector_density_vpkm"] = k_max * point.lanes
    result = Result(model=point.model, tau_s=point.tau_s, alpha=point.alpha, lanes=point.lanes,
                    sigma=point.sigma, seed=point.seed,
                    eq1_vph=eq1_capacity_vph(point.lanes, point.alpha, point.tau_s),
                    platoon_vph=platoon_capacity_vph(point.lanes, point.alpha, point.tau_s),
                    wall_s=time.perf_counter() - started, lane_changes=changes,
                    **m)  # type: ignore[arg-type]
    return result, samples if keep_edges else []


def grid(lanes: Iterable[int] = LANES) -> list[Point]:
    """The comparison grid: alpha 0..1 by 0.1, every AV time gap, ACC and CACC; alpha = 0
    (all human) once per lane count."""
    points = []
    for b in lanes:
        points.append(Point("acc", HUMAN_TAU_S, 0.0, b))
        for model in MODELS:
            for tau in TAUS:
                points += [Point(model, tau, a, b) for a in ALPHAS if a > 0.0]
    return points


def extra_points() -> list[Point]:
    """All-human runs with SUMO's default driver imperfection (Krauss sigma 0.5)."""
    return [Point("acc", HUMAN_TAU_S, 0.0, b, sigma=0.5) for b in LANES]


def fd_points() -> list[Point]:
    """The points whose section measurements go to ``fd_samples.csv`` (the flow-density
    figure): one lane, AV time gap 0.6 s, alpha 0, 0.5 and 1, ACC and CACC."""
    return [Point("acc", HUMAN_TAU_S, 0.0, 1)] + [
        Point(m, 0.6, a, 1) for m in MODELS for a in (0.5, 1.0)]


def append_csv(path: Path, row: Result) -> None:
    """Append one grid point's row (the header first when the file is new)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(asdict(row)))
        if new:
            w.writeheader()
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v)
                    for k, v in asdict(row).items()})


def run_grid(points: Sequence[Point], out: Path, samples_for: Iterable[Point] = (),
             jobs: int = JOBS) -> list[Result]:
    """Run every point, ``jobs`` SUMO processes at a time (one network per lane count, built
    once), printing progress; write ``out/capacity.csv`` (rows in the order of ``points``)
    and, for the points in ``samples_for``, ``out/fd_samples.csv``."""
    wanted = set(samples_for)
    results: list[Result] = []
    fd_rows: list[tuple[str, float, int, str, float, float, float, float]] = []
    started = time.perf_counter()
    table = out / "capacity.csv"
    table.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="headway-sumo-") as tmp, \
            ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        nets = {}
        for b in sorted({p.lanes for p in points}):
            (Path(tmp) / f"net{b}").mkdir()
            nets[b] = build_network(Path(tmp) / f"net{b}", b)
        futures = [pool.submit(run_point, p, Path(tmp) / f"p{i}", p in wanted, nets[p.lanes])
                   for i, p in enumerate(points)]
        for i, (p, fut) in enumerate(zip(points, futures, strict=True)):
            try:
                r, samples = fut.result()
            except BaseException:
                pool.shutdown(cancel_futures=True)
                raise
            results.append(r)
            append_csv(table, r)
            fd_rows += [(p.model, p.tau_s, p.lanes, e, p.alpha, t, k, q)
                        for e, t, k, q in samples]
            print(f"[{i + 1}/{len(points)}] {p.model} tau {p.tau_s:g} s alpha {p.alpha:g} "
                  f"lanes {p.lanes}: discharge {r.discharge_vph:,.0f} veh/h "
                  f"(eq. 1 {r.eq1_vph:,.0f}, platoon {r.platoon_vph:,.0f}) "
                  f"{r.wall_s:.1f} s, {time.perf_counter() - started:.0f} s elapsed",
                  file=sys.stderr, flush=True)
    if fd_rows:
        with (out / "fd_samples.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["model", "tau_s", "lanes", "edge", "alpha", "begin_s",
                        "density_vpkm_per_lane", "flow_vph_per_lane"])
            w.writerows(fd_rows)
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: the whole grid, or one point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/sumo"))
    ap.add_argument("--alpha", type=float)
    ap.add_argument("--tau", type=float, help="AV time gap [s]")
    ap.add_argument("--model", choices=MODELS)
    ap.add_argument("--lanes", type=int, choices=LANES)
    ap.add_argument("--sigma", type=float, default=0.0, help="human Krauss sigma")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=JOBS, help="SUMO processes at a time")
    ap.add_argument("--red", type=float,
                    help="red phase [s] for one point (default RED_S: 300 on one lane, 150 on two)")
    args = ap.parse_args(argv)
    if args.red is not None:
        if args.alpha is None or args.red <= 0.0:
            print("error: --red takes a positive time [s], for one point", file=sys.stderr)
            return 2
        RED_S[args.lanes] = args.red
    single = [args.alpha, args.tau, args.model, args.lanes]
    if any(v is not None for v in single) and not all(v is not None for v in single):
        print("error: give all of --alpha --tau --model --lanes for one point, or none",
              file=sys.stderr)
        return 2
    if args.alpha is not None and not 0.0 <= args.alpha <= 1.0:
        print(f"error: --alpha {args.alpha} is not in [0, 1]", file=sys.stderr)
        return 2
    if args.tau is not None and args.tau <= 0.0:
        print(f"error: --tau {args.tau} s must be positive", file=sys.stderr)
        return 2
    try:
        sumo_env.ensure_venv()
        if args.alpha is not None:
            points = [Point(args.model, args.tau, args.alpha, args.lanes, args.sigma, args.seed)]
        else:
            points = grid() + extra_points()
        results = run_grid(points, args.out, samples_for=fd_points(), jobs=args.jobs)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for r in results[:1] if len(results) == 1 else []:
        print(asdict(r))
    print(f"wrote {args.out / 'capacity.csv'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
