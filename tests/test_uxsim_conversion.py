"""The UXsim -> headway conversion options the network benchmark uses
(benchmarks/uxsim_to_headway.py, benchmarks/bench_networks.py): CFL-limited cells per link and
the route-choice update interval reach the scenario, which loads and validates."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_networks  # noqa: E402
import uxsim_to_headway as ux  # noqa: E402

from headway.core.scenarios.parse import load_scenario  # noqa: E402


def test_base_options_follow_the_stated_rule() -> None:
    """mu = 0.1 1/s and route shares updated every 600 s (UXsim's duo_update_time) / dt."""
    assert bench_networks.base_options(5.0).update_interval_steps == 120
    assert bench_networks.base_options(10.0).update_interval_steps == 60
    assert bench_networks.base_options().mu_per_s == 0.1
    assert bench_networks.base_options().max_cells_per_link == 1


def test_cfl_cells_on_sioux_falls(tmp_path: Path) -> None:
    opts = ux.ConversionOptions(max_cells_per_link=10, update_interval_steps=120)
    ux.convert("siouxfalls", tmp_path, "tables", opts)
    sc = load_scenario(tmp_path / "scenario.toml")  # validation checks the CFL condition
    assert sc.route_choice.update_interval_steps == 120
    raw = {lk.name: lk for lk in ux.read_siouxfalls(ux.DEFAULT_DATA / "siouxfalls").links}
    for link in sc.links:
        lk = raw[link.id]
        crit = lk.lanes / lk.human_headway_m
        wave = lk.free_flow_speed_mps * crit / (lk.kappa_vpm - crit)
        fastest = max(lk.free_flow_speed_mps, wave) * opts.dt_s
        assert 1 <= link.cells <= 10
        assert link.length_m / link.cells >= fastest  # CFL
        # As many cells as fit: one more would break the CFL condition (or exceed 10).
        assert link.cells == 10 or link.length_m / (link.cells + 1) < fastest


def test_invalid_conversion_options() -> None:
    with pytest.raises(ValueError):
        ux.ConversionOptions(max_cells_per_link=0)
    with pytest.raises(ValueError):
        ux.ConversionOptions(update_interval_steps=0)


def test_variation_selection_keeps_base_and_references() -> None:
    """--only NAME runs NAME, the base row and the rows its Δ columns refer to."""
    every = bench_networks.variations("chicago-sketch", 5.0)
    names = [v.name for v in bench_networks.selected(every, ["UXsim Python, next link once"])]
    assert names == ["base", "UXsim C++", "UXsim Python", "UXsim Python, next link once"]
    assert bench_networks.selected(every, None) == every
    with pytest.raises(ValueError, match="unknown variation"):
        bench_networks.selected(every, ["no such row"])
