"""Run a UXsim benchmark scenario with one model feature changed (runs INSIDE benchmarks/.venv-uxsim).

The agreement analysis of ``benchmarks/bench_networks.py --variations`` attributes differences
between headway and UXsim to named model differences; some of them can only be switched off on
UXsim's side. This script builds the scenario exactly as ``uxsim_run.py`` does and prints the
same JSON object, with these changes (each alone or together):

- ``--world KEY=VALUE``: a ``World`` argument (e.g. ``hard_deterministic_mode=true``: no random
  draws, merges by priority and next links by the largest preference; ``no_cyclic_routing=true``;
  ``duo_update_time=300``). Values are read as JSON (``true``, ``300``, ``0.5``).
- ``--deltan N``: platoon size (also UXsim's time step, ``reaction_time x deltan``).
- ``--next-link-once`` (Python mode only): a platoon draws its next link once per link, when it
  first reaches the link's end, instead of again at every step while it waits there. UXsim 1.15.1
  calls ``Vehicle.route_next_link_choice`` at every step of a platoon that is at the end of its
  link (``Vehicle.update``), so a platoon held by a full next link draws again among all the
  outgoing links its destination's route preferences allow, and leaves by the first that has
  room. With the draw fixed, a blocked platoon keeps its direction and holds up its link (a
  FIFO diverge with fixed turning fractions, as in headway's node model).

    benchmarks/.venv-uxsim/bin/python benchmarks/uxsim_variant.py chicago-sketch --mode python --next-link-once
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import uxsim_run  # noqa: E402


def _world_option(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key, json.loads(value)


def fix_next_link_per_link(uxsim: Any) -> None:
    """Make a platoon's next-link draw once per link (module docstring)."""
    draw = uxsim.Vehicle.route_next_link_choice

    def once(veh: Any) -> None:
        if getattr(veh, "route_next_link", None) is not None and getattr(veh, "_drawn_on", None) is veh.link:
            return
        draw(veh)
        veh._drawn_on = veh.link

    uxsim.Vehicle.route_next_link_choice = once


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", choices=sorted(uxsim_run.SCENARIOS))
    parser.add_argument("--mode", choices=("cpp", "python"), default="cpp")
    parser.add_argument("--data", type=Path, default=uxsim_run.DEFAULT_DATA)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--world", type=_world_option, action="append", default=[],
                        metavar="KEY=VALUE")
    parser.add_argument("--deltan", type=int, default=None)
    parser.add_argument("--next-link-once", action="store_true")
    args = parser.parse_args(argv)
    if args.next_link_once and args.mode != "python":
        parser.error("--next-link-once changes UXsim's Python code: use --mode python")
    settings = uxsim_run.SCENARIOS[args.scenario]
    if args.deltan is not None:
        uxsim_run.SCENARIOS[args.scenario] = replace(settings, deltan=args.deltan)
    extra = dict(args.world)

    def world(uxsim: Any, s: Any, cpp: bool, seed: int | None) -> Any:
        # uxsim_run._world's call, with the extra World arguments.
        if args.next_link_once:
            fix_next_link_per_link(uxsim)
        return uxsim.World(name="", deltan=s.deltan, tmax=s.tmax_s, print_mode=0, save_mode=0,
                           show_mode=0, random_seed=seed, cpp=cpp, **extra)

    uxsim_run._world = world
    seed = args.seed if args.seed is not None else settings.random_seed
    result = uxsim_run.run(args.scenario, args.mode, args.data, seed)
    result["variant"] = {"world": extra, "deltan": args.deltan,
                         "next_link_once": args.next_link_once}
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
