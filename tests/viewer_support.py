"""Run folders for the viewer tests, written by ``headway simulate --out`` itself."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from headway.cli.app import main
from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.write import scenario_to_toml


def make_run(folder: Path, scenario: str | Path = "braess-paper", headway: str = "uniform",
             links_format: str = "auto", *extra: str) -> Path:
    """``headway simulate SCENARIO --headway HEADWAY --out FOLDER``; returns the folder."""
    code = main(["simulate", str(scenario), "--headway", headway, "--out", str(folder),
                 "--links-format", links_format, *extra])
    assert code == 0, f"headway simulate {scenario} failed"
    return folder


def without_coordinates(scenario: Scenario) -> Scenario:
    """The scenario with no node coordinates (the viewer lays such networks out itself)."""
    nodes = tuple(replace(n, x_m=None, y_m=None) for n in scenario.nodes)
    return scenario.with_changes(nodes=nodes)


def make_test_runs(root: Path) -> dict[str, Path]:
    """The run folders the viewer tests use: braess-paper under the uniform and the minimum
    headway (links.csv), braess-highway with CTM cells (links.parquet), two-route (another
    network) and braess-paper without node coordinates."""
    root.mkdir(parents=True, exist_ok=True)
    bare = root / "braess-paper-bare.toml"
    bare.write_text(scenario_to_toml(without_coordinates(load_scenario("braess-paper"))),
                    encoding="utf-8")
    return {
        "uniform": make_run(root / "uniform", "braess-paper", "uniform"),
        "minimum": make_run(root / "minimum", "braess-paper", "minimum"),
        "highway": make_run(root / "highway", "braess-highway", "minimum", "parquet"),
        "two_route": make_run(root / "two-route", "two-route", "uniform"),
        "bare": make_run(root / "bare", bare),
    }
