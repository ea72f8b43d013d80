"""Run folders for the viewer tests, made from the current simulation.

``headway simulate --out`` will write these files itself; until then this helper writes them from
a :class:`headway.Rollout` in the run-folder format of ``docs/viewer.md``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from headway import Rollout, load_scenario, make_params, rollout
from headway.core.scenario import Scenario
from headway.rl.specs import controller_from_spec
from headway.viz.viewer import LinkSeries, NetworkSeries, write_run_folder


def series_from_rollout(result: Rollout) -> tuple[LinkSeries, NetworkSeries]:
    """Per-cell and network series of batch member 0 of a rollout."""
    p = result.params
    net = p.network
    T = p.horizon_steps
    steps = np.arange(T)
    av, hu = result.cell_av_veh[:, 0], result.cell_human_veh[:, 0]
    density = result.cell_density_vpm[:, 0]
    flow = result.cell_outflow_vps[:, 0]
    cell_link = np.asarray(net.cell_link)
    vf = np.asarray(net.link_free_flow_speed_mps)[cell_link]
    speed = np.divide(flow, density, out=np.broadcast_to(vf, density.shape).copy(),
                      where=density > 1e-9)
    total = av + hu
    share = np.divide(av, total, out=np.full_like(total, np.nan), where=total > 1e-9)
    links = LinkSeries(
        step=steps, time_s=steps * p.dt_s, av_veh=av, human_veh=hu, density_vpm=density,
        critical_density_vpm=result.cell_critical_density_vpm[:, 0], flow_vps=flow,
        speed_mps=np.minimum(speed, vf), latency_s=result.cell_latency_s[:, 0],
        av_headway_m=result.headway_m[:, 0][:, cell_link], av_share=share,
    )
    network = NetworkSeries(
        step=steps, time_s=steps * p.dt_s,
        ttt_so_far_veh_h=np.cumsum(result.ttt_veh_s[:, 0]) / 3600.0,
        vehicles_in_network=result.vehicles_in_network[:, 0],
        vehicles_queued=result.vehicles_queued[:, 0],
        vehicles_entered=result.vehicles_entered[:, 0],
        vehicles_exited=result.vehicles_exited[:, 0],
    )
    return links, network


def make_run(
    folder: Path, scenario: Scenario | str = "braess-paper", headway: str = "uniform",
    links_format: str = "csv",
) -> Path:
    """Simulate ``scenario`` under a ``headway simulate --headway`` spec (``uniform``,
    ``minimum``, ...) and write its run folder; returns the folder."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    params = make_params(sc)
    result = rollout(params, controller_from_spec(headway, params))
    links, network = series_from_rollout(result)
    summary = {"headway": headway, **result.summary().as_dict()}
    write_run_folder(folder, sc, summary, links, network, links_format=links_format)
    return folder


def without_coordinates(scenario: Scenario) -> Scenario:
    """The scenario with no node coordinates (the viewer lays such networks out itself)."""
    nodes = tuple(replace(n, x_m=None, y_m=None) for n in scenario.nodes)
    return scenario.with_changes(nodes=nodes)


def make_test_runs(root: Path) -> dict[str, Path]:
    """The run folders the viewer tests use: braess-paper under the uniform and the minimum
    headway (links.csv), braess-highway with CTM cells (links.parquet), two-route (another
    network) and braess-paper without node coordinates."""
    return {
        "uniform": make_run(root / "uniform", "braess-paper", "uniform"),
        "minimum": make_run(root / "minimum", "braess-paper", "minimum"),
        "highway": make_run(root / "highway", "braess-highway", "minimum", links_format="parquet"),
        "two_route": make_run(root / "two-route", "two-route", "uniform"),
        "bare": make_run(root / "bare", without_coordinates(load_scenario("braess-paper"))),
    }
