"""Where and why headway's run of a converted UXsim scenario locks up (the agreement analysis of
``benchmarks/bench_networks.py``, docs/benchmarks-networks.md "Real networks"; the lock-up it
found: CHANGELOG.md, "The sink outside the FIFO of the turns").

    python benchmarks/diagnose_gridlock.py chicago-sketch                  # the benchmark's base
    python benchmarks/diagnose_gridlock.py chicago-sketch --demand uxsim-platoons

Converts the scenario with the benchmark's base options (changed by the flags), simulates it
(``record_cells=False``) and prints, at the end of the run:

- the gridlocked links (stuck for at least 600 s, ``headway.core.simulation.trips.gridlock_report``)
  and the links at jam density (>= 99%);
- cycles: the strongly connected components of the graph "link i -> link j" over the jammed
  or gridlocked links, with j downstream of i (a closed ring of full links cannot drain: each
  waits for the next, the classic spillback gridlock of a FIFO node model);
- FIFO blocking: of the gridlocked links, how many have a downstream link that is NOT jammed
  (their vehicles for it are held behind the head bound for a full link: FIFO per incoming
  leg), and how many vehicles bound for those free exits they hold;
- where the vehicles are: on gridlocked links, on other jammed links, elsewhere, queued.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_networks import SCENARIOS, base_options  # noqa: E402
from uxsim_to_headway import convert  # noqa: E402

from headway.core.arrays.params import make_params  # noqa: E402
from headway.core.scenarios.parse import load_scenario  # noqa: E402
from headway.core.simulation.dynamics import rollout  # noqa: E402
from headway.core.simulation.series import link_vehicles  # noqa: E402
from headway.core.simulation.trips import JAM_FRACTION, gridlock_report, trip_statistics  # noqa: E402


def diagnose(folder: Path) -> dict[str, object]:
    """The figures listed in the module docstring, for the scenario in ``folder``."""
    p = make_params(load_scenario(folder / "scenario.toml"))
    net = p.network
    r = rollout(p, net.link_human_headway_m, record_cells=False)
    g = gridlock_report(r)
    fs = r.final_state
    veh = link_vehicles(fs, p)[0].sum(axis=0)  # (L,)
    jam = veh >= JAM_FRACTION * net.link_jam_density_vpm * net.link_length_m
    stuck = np.zeros(net.num_links, dtype=bool)
    stuck[[net.link_ids.index(x) for x in g.link_ids]] = True
    full = jam | stuck
    # Edges i -> j between full links, j leaving the node i enters.
    src, dst = [], []
    for i in np.flatnonzero(full):
        for j in np.flatnonzero(full & (net.link_from == net.link_to[i])):
            src.append(i)
            dst.append(j)
    L = net.num_links
    graph = csr_matrix((np.ones(len(src)), (src, dst)), shape=(L, L))
    _, label = connected_components(graph, directed=True, connection="strong")
    sizes = np.bincount(label[full], minlength=label.max() + 1)
    cyclic = np.isin(label, np.flatnonzero(sizes >= 2)) & full
    # Vehicles per (link, destination) at the end, to see what a gridlocked link holds.
    ld_veh = np.bincount(net.slot_ld, weights=fs.vehicles[0].sum(axis=0),
                         minlength=net.ld_link.shape[0])
    fifo_links, held_for_free = 0, 0.0
    for i in np.flatnonzero(stuck):
        outs = np.flatnonzero(net.link_from == net.link_to[i])
        if outs.size and not jam[outs].all():
            fifo_links += 1
        # Vehicles on i whose destination is reachable by a non-jammed next link, or that
        # exit here: an approximation (destinations served by a free next link).
        for ld in range(net.link_ld_start[i], net.link_ld_start[i + 1]):
            if net.ld_exits[ld]:
                held_for_free += ld_veh[ld]
    trips = trip_statistics(r)
    return {
        "links": L, "gridlocked_links": g.count, "jammed_links": int(jam.sum()),
        "vehicles_on_gridlocked_veh": g.vehicles_at_end_veh,
        "vehicles_on_jammed_veh": float(veh[jam].sum()),
        "vehicles_on_links_veh": float(veh.sum()),
        "vehicles_queued_veh": float(fs.queue[0].sum()),
        "full_links_in_cycles": int(cyclic.sum()),
        "largest_cycle_component_links": int(sizes.max()) if sizes.size else 0,
        "vehicles_on_cyclic_links_veh": float(veh[cyclic].sum()),
        "gridlocked_links_with_a_free_next_link": fifo_links,
        "vehicles_on_gridlocked_links_that_exit_there_veh": float(held_for_free),
        "first_gridlock_s": g.first_detected_s,
        "completed_share": trips.completed_share,
        "mean_trip_time_s": trips.mean_trip_time_s,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", choices=SCENARIOS)
    ap.add_argument("--demand", choices=("file", "uxsim-platoons"), default="file")
    ap.add_argument("--update-interval", type=int, help="steps (default 600 s / dt)")
    ap.add_argument("--max-paths-per-od", type=int, default=4)
    ap.add_argument("--max-cells-per-link", type=int, default=1)
    args = ap.parse_args(argv)
    opts = replace(base_options(), demand=args.demand, max_paths_per_od=args.max_paths_per_od,
                   max_cells_per_link=args.max_cells_per_link)
    if args.update_interval is not None:
        opts = replace(opts, update_interval_steps=args.update_interval)
    with tempfile.TemporaryDirectory(prefix="gridlock-") as tmp:
        folder = Path(tmp)
        convert(args.scenario, folder, "tables", opts)
        out = diagnose(folder)
    print(json.dumps({"options": opts.__dict__, **out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
