"""The built-in ``siouxfalls`` scenario: the Sioux Falls files of the TransportationNetworks
collection, shipped in ``headway/networks/data/SiouxFalls`` (their source and terms are in its
``SOURCE.md``), imported with the defaults of ``docs/networks.md``, AV share 0.5 and the demand
scale :data:`DEMAND_SCALE`.

Regenerate the shipped file after changing the importer or the scale::

    python -m headway.networks.siouxfalls [--scale X]

``benchmarks/calibrate_siouxfalls.py`` scans the scale.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from importlib import resources
from pathlib import Path

from headway.core.scenarios.write import scenario_files
from headway.networks.build import ImportResult
from headway.networks.options import ImportOptions
from headway.networks.tntp_import import tntp_to_scenario

__all__ = ["DEMAND_SCALE", "data_dir", "siouxfalls_result", "siouxfalls_toml"]

#: Factor on the TNTP trip table (360,600 veh/h): congested but not gridlocked under uniform
#: headway (see ``docs/networks.md``: how it was chosen, and with which dynamics core).
DEMAND_SCALE = 0.38


def data_dir() -> Path:
    """Folder of the shipped Sioux Falls TNTP files."""
    return Path(str(resources.files("headway.networks") / "data" / "SiouxFalls"))


def siouxfalls_result(scale: float = DEMAND_SCALE) -> ImportResult:
    """The shipped Sioux Falls files imported with the defaults, AV share 0.5, demand x scale."""
    d = data_dir()
    opts = ImportOptions(av_share=0.5, demand_scale=scale, name="siouxfalls")
    result = tntp_to_scenario(d / "SiouxFalls_net.tntp", d / "SiouxFalls_trips.tntp",
                              d / "SiouxFalls_node.tntp", opts)
    s = result.scenario
    description = (
        f"Sioux Falls (TNTP): {len(s.nodes)} nodes, {len(s.links)} links, {len(s.demand)} OD "
        f"pairs, trip table x {scale:g}, AV share 0.5, CTM dt {s.simulation.dt_s:g} s"
    )
    return replace(result, scenario=s.with_changes(description=description))


def siouxfalls_toml(scale: float = DEMAND_SCALE) -> str:
    """The text of the built-in (one self-contained TOML file)."""
    result = siouxfalls_result(scale)
    return scenario_files(result.scenario, math.inf, result.header_comment())[0]


def main() -> None:
    ap = argparse.ArgumentParser(description="Write the built-in siouxfalls scenario.")
    ap.add_argument("--scale", type=float, default=DEMAND_SCALE)
    ap.add_argument("--out", type=Path,
                    default=Path(str(resources.files("headway.core.scenarios") / "builtin" / "siouxfalls.toml")))
    args = ap.parse_args()
    args.out.write_text(siouxfalls_toml(args.scale), encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
