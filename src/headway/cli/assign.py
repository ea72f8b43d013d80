"""``headway assign``: static user equilibrium of a TNTP network
(:mod:`headway.assignment.equilibrium`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from headway.assignment.equilibrium import (
    AssignmentResult,
    IterationRecord,
    system_optimum,
    user_equilibrium,
)
from headway.assignment.tntp import TntpNetwork, read_tntp_network, read_tntp_trips
from headway.assignment.units import TIME_UNITS_S, tntp_time_unit
from headway.cli.errors import fail
from headway.core.files import atomic_write_text
from headway.viz import text

__all__ = ["assign", "write_flows_csv"]

def write_flows_csv(path: Path, network: TntpNetwork, result: AssignmentResult) -> None:
    """Write ``from,to,volume,cost`` (veh/h, and the network's time unit,
    :func:`headway.assignment.units.tntp_time_unit`) atomically; ``repr`` of a float
    round-trips exactly, so the CSV loses nothing."""
    rows = zip(network.init_node.tolist(), network.term_node.tolist(),
               result.link_flow.tolist(), result.link_cost.tolist(), strict=True)
    atomic_write_text(path, "from,to,volume,cost\n"
                      + "".join(f"{a},{b},{v!r},{c!r}\n" for a, b, v, c in rows))


def assign(
    net: Annotated[Path, typer.Argument(help="TNTP link file (*_net.tntp).")],
    trips: Annotated[Path, typer.Argument(help="TNTP demand file (*_trips.tntp).")],
    gap: Annotated[
        float, typer.Option("--gap", min=0.0, help="Stop at this relative gap (TSTT-SPTT)/TSTT.")
    ] = 1e-4,
    max_seconds: Annotated[
        float, typer.Option("--max-seconds", min=0.0, help="Wall-clock limit, in seconds.")
    ] = 600,
    out: Annotated[
        Path | None, typer.Option(
            "--out", help="Write link flows as CSV from,to,volume,cost (veh/h, the file's time "
                          "unit).")
    ] = None,
    system: Annotated[
        bool, typer.Option("--system-optimum/--no-system-optimum",
                           help="Also the system optimum (least TSTT) and UE / SO.")
    ] = True,
) -> None:
    """Static user equilibrium (BPR costs) by the paper's exponential-weights route choice,
    and the system optimum beside it (the routing inefficiency before any control)."""
    try:
        network = read_tntp_network(net)
        demand = read_tntp_trips(trips)
    except ValueError as exc:
        raise fail(str(exc)) from None
    if out is not None and not Path(out).parent.is_dir():
        raise fail(f"{out}: output directory does not exist")

    progress = text.StepProgress("assign", "% of the log gap")
    first_gap: list[float] = []

    def on_iteration(rec: IterationRecord) -> None:
        # Progress in log(gap) from the first gap to the target, in percent.
        if not first_gap:
            first_gap.append(max(rec.relative_gap, gap * 10.0, 1e-300))
        done = 1.0
        if rec.relative_gap > gap > 0:
            done = math.log(first_gap[0] / rec.relative_gap) / math.log(first_gap[0] / gap)
        progress.status = f"iteration {rec.iteration}, relative gap {rec.relative_gap:.3e}"
        progress(int(100 * min(max(done, 0.0), 1.0)), 100)

    try:
        with progress:
            result = user_equilibrium(
                network, demand, gap=gap, max_seconds=max_seconds, progress=on_iteration
            )
    except ValueError as exc:  # e.g. a destination that cannot be reached
        raise fail(str(exc)) from None

    if not np.all(np.isfinite(result.link_flow)):  # defensive: never report NaN as a result
        raise fail(f"{net}: assignment produced non-finite flows")

    status = "reached" if result.converged else "NOT reached: time or iteration limit, or round-off"
    # TSTT = sum_l x_l [veh/h] * t_l [unit] is veh·unit per hour of demand, shown in veh·h.
    unit, why = tntp_time_unit(network)
    tstt_unit = result.tstt
    print(f"network: {net.name} ({network.num_links} links, {demand.num_pairs} OD pairs)")
    print(f"iterations: {result.iterations}")
    print(f"relative gap: {result.relative_gap:.6e} (target {gap:g} {status})")
    print(
        f"total system travel time: {tstt_unit * TIME_UNITS_S[unit] / 3600.0:,.4f} veh·h "
        f"({tstt_unit:,.2f} veh·{unit})"
    )
    print(f"  = sum over links of flow [veh/h] x time [{unit}], i.e. one hour of demand; "
          f"{why}")
    print(f"paths: {result.num_paths}   elapsed: {result.elapsed_s:.2f} s")
    if system:
        try:
            so = system_optimum(network, demand, gap=gap, max_seconds=max_seconds)
        except ValueError as exc:
            raise fail(str(exc)) from None
        so_h = so.tstt * TIME_UNITS_S[unit] / 3600.0
        ue_h = tstt_unit * TIME_UNITS_S[unit] / 3600.0
        print(f"system optimum: {so_h:,.4f} veh·h (marginal-cost gap {so.relative_gap:.2e}, "
              f"{so.iterations} iterations, {so.elapsed_s:.2f} s); user equilibrium / system "
              f"optimum = {ue_h / so_h:.4f} ({100 * (ue_h - so_h) / ue_h:.2f}% of the UE's TSTT "
              f"is lost to selfish routing)")
    if out is not None:
        try:
            write_flows_csv(Path(out), network, result)
        except OSError as exc:
            raise fail(f"{out}: cannot write: {exc.strerror or exc}") from None
        print(f"link flows written to {out}")
