"""Run one UXsim benchmark scenario and print one JSON object (runs INSIDE benchmarks/.venv-uxsim).

UXsim is never a dependency of headway: this script is started by ``benchmarks/uxsim_env.py``
with the private venv's interpreter, one process per (scenario, mode), so that the peak
resident memory it reports belongs to that run alone.

    benchmarks/.venv-uxsim/bin/python benchmarks/uxsim_run.py siouxfalls --mode cpp

The World is built from the shared CSVs exactly as UXsim 1.15.1's own files do:

- ``siouxfalls``: ``tests/test_verification_sioux_falls.py::test_sioux_falls`` (and its C++
  twin in ``tests/test_cpp_mode.py``): ``World(deltan=5, tmax=7200, random_seed=None)``, every
  other World argument at its default, then ``W.load_scenario_from_csv(nodes, links, demand)``
  on the same three CSV files (copied unchanged from UXsim's ``dat/``). The test passes
  ``random_seed=None``; this script uses seed 0 (``--seed``) so a run can be repeated.
- ``chicago-sketch``: ``demos_and_examples/example_23en_huge_scale_simlation_at_Chicago.py``:
  ``World(deltan=30, tmax=10000, random_seed=42)``, defaults otherwise, then
  ``W.load_scenario("dat/chicago_sketch.uxsim_scenario")``. That pickle holds only
  ``addNode(name, x, y)``, ``addLink(name, start_node, end_node, length, free_flow_speed,
  [number_of_lanes], capacity_out, capacity_in)`` and ``adddemand(orig, dest, t_start, t_end,
  flow=-1, volume)`` keyword sets; the CSVs are those keyword sets written out, and this script
  makes the same calls from them (``load_scenario`` itself raises NotImplementedError in C++
  mode, so calling the same methods is the only way to give both modes the same input). An
  empty ``number_of_lanes`` is the keyword absent (UXsim's default 1).

The defaults that apply (``uxsim.World.__init__``, identical in ``uxsim_cpp_wrapper.CppWorld``):
``reaction_time=1`` s, ``duo_update_time=600`` s, ``duo_update_weight=0.5``, ``duo_noise=0.01``,
``route_choice_principle="homogeneous_DUO"``, ``route_choice_update_gradual=False``,
``instantaneous_TT_timestep_interval=5``, ``no_cyclic_routing=False``,
``adjust_node_capacity=False``, ``hard_deterministic_mode=False``,
``vehicle_logging_timestep_interval=1``; links default to ``jam_density=0.2`` veh/m for the
whole link (not per lane) and ``merge_priority=1``. They are printed under ``settings``.

Reported fields (one JSON object on stdout):

- ``import_s``: ``import uxsim`` (numpy, pandas, matplotlib, scipy...) [s], not in ``load_s``.
- ``load_s``: World() plus building nodes, links and demand (vehicle platoons are created
  here) [s]; ``simulation_s``: ``W.exec_simulation()`` [s], which includes UXsim's own
  end-of-run work (``simulation_terminated``: ``analyzer.basic_analysis()``, and in C++ mode
  the copy of the logs to Python); ``load_cpu_s``, ``simulation_cpu_s``: the same phases in
  CPU time of this process (``time.process_time``; less sensitive to a shared machine);
  ``extra_stats_s``: this script's extra statistics [s].
- ``peak_rss_mib``: peak resident set size of this process (``ru_maxrss``) [MiB].
- From ``W.analyzer`` after ``basic_analysis()`` (``analyzer.py``):
  ``trips_veh`` = ``trip_all`` (sum of ``od_to_pandas()["total_trips"]``: vehicles generated,
  ``deltan`` per platoon); ``completed_trips_veh`` = ``trip_completed`` (vehicles with
  ``travel_time != -1``: reached their destination before the end);
  ``mean_trip_time_s`` = ``average_travel_time`` (over completed trips; a trip's time is
  arrival minus its scheduled departure, so time waiting at the origin counts);
  ``mean_delay_s`` = ``average_delay`` (over completed trips: trip time minus the OD's
  free-flow time, Floyd-Warshall on length / u);
  ``total_travel_time_veh_s`` = ``total_travel_time`` (sum of the completed trips' times only);
  ``total_delay_veh_s`` = ``total_delay``.
- Extra, computed here from the vehicles (``deltan`` veh each), for comparison with headway:
  ``demand_in_file_veh`` (sum of the CSV's rate x window, before UXsim rounds the demand into
  platoons), ``vehicles_running_at_end``, ``vehicles_waiting_at_end`` (generated, not yet on a
  link), ``vehicles_aborted``, and ``time_in_system_veh_s``: sum over ALL generated vehicles of
  (arrival, or the end of the run, minus scheduled departure) [veh*s], the quantity headway's
  TTT measures (vehicles on links plus queued at origins, integrated over the horizon).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import sys
import time
from dataclasses import asdict, dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

#: Folder of the shared scenario CSVs: ``<repo>/../shared/data/uxsim`` (the CI layout).
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "uxsim"


@dataclass(frozen=True)
class UxsimSettings:
    """The World arguments one of UXsim's own files uses for a scenario.

    Attributes:
        deltan: platoon size [veh]; also the time step is reaction_time * deltan [s].
        tmax_s: simulated duration [s].
        random_seed: seed of UXsim's generator (node and route-choice draws).
        source: the UXsim file these values come from.
    """

    deltan: int
    tmax_s: float
    random_seed: int | None
    source: str


SCENARIOS: dict[str, UxsimSettings] = {
    "siouxfalls": UxsimSettings(
        5, 7200.0, 0, "tests/test_verification_sioux_falls.py (seed None there; 0 here)"
    ),
    "chicago-sketch": UxsimSettings(
        30, 10000.0, 42, "demos_and_examples/example_23en_huge_scale_simlation_at_Chicago.py"
    ),
}


def _world(uxsim: Any, settings: UxsimSettings, cpp: bool, seed: int | None) -> Any:
    return uxsim.World(
        name="", deltan=settings.deltan, tmax=settings.tmax_s,
        print_mode=0, save_mode=0, show_mode=0, random_seed=seed, cpp=cpp,
    )


def _build_siouxfalls(world: Any, folder: Path) -> float:
    """UXsim's own CSV loader, as its verification test calls it. Returns the file's demand [veh]."""
    world.load_scenario_from_csv(
        str(folder / "siouxfalls_nodes.csv"), str(folder / "siouxfalls_links.csv"),
        str(folder / "siouxfalls_demand.csv"),
    )
    with open(folder / "siouxfalls_demand.csv", newline="") as f:
        return sum(float(r["q"]) * (float(r["end_t"]) - float(r["start_t"]))
                   for r in csv.DictReader(f))


def _build_chicago(world: Any, folder: Path) -> float:
    """The calls ``load_scenario`` makes from the pickled scenario. Returns the file's demand [veh]."""
    with open(folder / "nodes.csv", newline="") as f:
        for r in csv.DictReader(f):
            world.addNode(name=r["name"], x=float(r["x"]), y=float(r["y"]))
    with open(folder / "links.csv", newline="") as f:
        for r in csv.DictReader(f):
            kw: dict[str, Any] = {}
            if r["number_of_lanes"]:
                kw["number_of_lanes"] = int(r["number_of_lanes"])
            world.addLink(
                name=r["name"], start_node=r["start_node"], end_node=r["end_node"],
                length=float(r["length"]), free_flow_speed=float(r["free_flow_speed"]),
                capacity_out=float(r["capacity_out"]), capacity_in=float(r["capacity_in"]), **kw,
            )
    total = 0.0
    with open(folder / "demand.csv", newline="") as f:
        for r in csv.DictReader(f):
            t0, t1, flow, vol = (float(r[k]) for k in ("t_start", "t_end", "flow", "volume"))
            world.adddemand(r["orig"], r["dest"], t0, t1, flow=flow, volume=vol)
            total += vol if vol > 0 else flow * (t1 - t0)
    return total


def _vehicle_stats(world: Any) -> dict[str, float]:
    """Counts at the end of the run and the time in system of all vehicles [veh, veh*s]."""
    dn = world.DELTAN
    end_s = world.TSIZE * world.DELTAT
    running = waiting = aborted = 0
    in_system = 0.0
    for veh in world.VEHICLES.values():
        state = veh.state
        if state == "end":
            in_system += veh.travel_time * dn
            continue
        if state == "abort":
            aborted += dn
            continue
        if state == "run":
            running += dn
        else:  # "home" or "wait": generated, not yet on a link
            waiting += dn
        in_system += max(end_s - veh.departure_time * world.DELTAT, 0.0) * dn
    return {
        "vehicles_running_at_end": float(running),
        "vehicles_waiting_at_end": float(waiting),
        "vehicles_aborted": float(aborted),
        "time_in_system_veh_s": in_system,
    }


def _settings_record(world: Any, settings: UxsimSettings, seed: int | None) -> dict[str, Any]:
    out: dict[str, Any] = asdict(settings)
    out["random_seed"] = seed
    for key in ("DELTAN", "TMAX", "TSIZE", "DELTAT", "REACTION_TIME", "DUO_UPDATE_TIME",
                "DUO_UPDATE_WEIGHT", "DUO_NOISE", "DELTAT_ROUTE", "route_choice_principle",
                "route_choice_update_gradual", "instantaneous_TT_timestep_interval",
                "no_cyclic_routing", "adjust_node_capacity", "hard_deterministic_mode",
                "vehicle_logging_timestep_interval"):
        value = getattr(world, key)
        out[key] = value if isinstance(value, bool | int | float | str) else float(value)
    out["links"] = len(world.LINKS)
    out["nodes"] = len(world.NODES)
    out["platoons"] = len(world.VEHICLES)
    return out


def phase_record(load_avg: tuple[float, float, float], wall_s: tuple[float, ...],
                 cpu_s: tuple[float, float, float]) -> dict[str, Any]:
    """The timing fields of a worker's JSON (this script's and ``bench_networks.py``'s):
    ``wall_s`` = perf_counter before the import, before load, after load, after the
    simulation, after the statistics; ``cpu_s`` = process_time before load, after load,
    after the simulation."""
    ti, t0, t1, t2, t3 = wall_s
    c0, c1, c2 = cpu_s
    return {
        "import_s": t0 - ti,
        "load_s": t1 - t0,
        "simulation_s": t2 - t1,
        "load_cpu_s": c1 - c0,
        "simulation_cpu_s": c2 - c1,
        "extra_stats_s": t3 - t2,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "load_average_1_5_15": list(load_avg),
    }


def run(scenario: str, mode: str, data: Path, seed: int | None) -> dict[str, Any]:
    """Build, simulate and measure one scenario in one mode (``"cpp"`` or ``"python"``)."""
    settings = SCENARIOS[scenario]
    build = _build_siouxfalls if scenario == "siouxfalls" else _build_chicago
    load_avg = os.getloadavg()
    ti = time.perf_counter()
    import uxsim  # the venv's UXsim; imported here so --help works anywhere

    t0, c0 = time.perf_counter(), time.process_time()
    world = _world(uxsim, settings, mode == "cpp", seed)
    demand_in_file = build(world, data / scenario)
    t1, c1 = time.perf_counter(), time.process_time()
    world.exec_simulation()
    t2, c2 = time.perf_counter(), time.process_time()
    an = world.analyzer
    stats = _vehicle_stats(world)
    t3 = time.perf_counter()
    return {
        "simulator": "uxsim",
        "uxsim_version": version("uxsim"),
        "scenario": scenario,
        "mode": mode,
        "cpp_world": type(world).__name__,
        **phase_record(load_avg, (ti, t0, t1, t2, t3), (c0, c1, c2)),
        "trips_veh": float(an.trip_all),
        "completed_trips_veh": float(an.trip_completed),
        "mean_trip_time_s": float(an.average_travel_time),
        "mean_delay_s": float(an.average_delay),
        "total_travel_time_veh_s": float(an.total_travel_time),
        "total_delay_veh_s": float(an.total_delay),
        "demand_in_file_veh": demand_in_file,
        **stats,
        "settings": _settings_record(world, settings, seed),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", choices=sorted(SCENARIOS))
    parser.add_argument("--mode", choices=("cpp", "python"), default="cpp")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA,
                        help="folder holding siouxfalls/ and chicago-sketch/ (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=None,
                        help="UXsim random seed (default: the scenario's, see SCENARIOS)")
    args = parser.parse_args(argv)
    seed = args.seed if args.seed is not None else SCENARIOS[args.scenario].random_seed
    result = run(args.scenario, args.mode, args.data, seed)
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
