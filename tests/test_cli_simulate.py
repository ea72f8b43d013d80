"""``headway scenarios`` and ``headway simulate`` end to end (typer's CliRunner): the files written
and their contents, agreement with :func:`headway.core.simulation.dynamics.rollout`, and user errors
reported as one ``error: ...`` line on stderr with exit code 2, no traceback, nothing written."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import minimal_scenario_dict, to_toml
from typer.testing import CliRunner

from headway.cli.app import app
from headway.core.arrays.params import make_params
from headway.core.scenarios.builtins import builtin_names
from headway.core.scenarios.parse import load_scenario
from headway.core.simulation.dynamics import rollout
from headway.core.simulation.schedule import read_schedule_csv, schedule_to_csv
from headway.core.simulation.trips import trip_statistics

TOTALS_KEYS = {"ttt_veh_h", "density_sum", "vehicles_initial", "vehicles_entered",
               "vehicles_exited", "vehicles_in_network", "vehicles_queued"}
TRIP_KEYS = {"trips_veh", "completed_trips_veh", "completed_share", "mean_trip_time_s",
             "mean_trip_time_min", "mean_delay_s"}
SUMMARY_KEYS = TOTALS_KEYS | TRIP_KEYS | {"scenario", "headway", "gridlock"}
LINKS_COLUMNS = ["step", "time_s", "link", "cell", "av_veh", "human_veh", "density_vpm",
                 "critical_density_vpm", "flow_vps", "speed_mps", "latency_s", "av_headway_m",
                 "av_share"]


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def _invoke(runner: CliRunner, *args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_scenarios_lists_builtins(runner) -> None:
    res = _invoke(runner, "scenarios")
    assert res.exit_code == 0, res.output
    lines = res.stdout.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == builtin_names()
    two = next(ln for ln in lines if ln.startswith("two-route"))
    assert "two parallel routes" in two


def test_simulate_two_route_writes_outputs(runner, tmp_path) -> None:
    out = tmp_path / "run" / "uniform"
    res = _invoke(runner, "simulate", "two-route", "--out", str(out), "--plot")
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    assert "total travel time" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == [
        "heatmap.png", "links.csv", "network.csv", "scenario.toml", "summary.json"]
    # summary.json: the totals, equal to rollout's summary (uniform headway), and what ran.
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == SUMMARY_KEYS
    assert summary["scenario"] == "two-route" and summary["headway"] == "uniform"
    sc = load_scenario("two-route")
    p = make_params(sc)
    r = rollout(p, p.network.link_human_headway_m)
    expect = r.summary(0).as_dict()
    assert {k: summary[k] for k in TOTALS_KEYS} == pytest.approx(expect, rel=1e-12, abs=1e-12)
    assert summary["vehicles_entered"] > 0 and summary["ttt_veh_h"] > 0
    # Trip statistics: those of headway.core.simulation.trips on the same rollout; no gridlock.
    trips = trip_statistics(r).summary_fields()
    assert {k: summary[k] for k in TRIP_KEYS} == pytest.approx(trips, rel=1e-12)
    assert summary["mean_trip_time_min"] == pytest.approx(summary["mean_trip_time_s"] / 60.0)
    assert summary["gridlock"]["count"] == 0 and summary["gridlock"]["links"] == []
    assert f"{trips['mean_trip_time_s']:12.1f} s" in res.stdout
    # scenario.toml: exactly what was simulated.
    assert load_scenario(out / "scenario.toml").links == sc.links
    # links.csv: long format, T x K rows, the documented columns, values of the rollout:
    # vehicles at the end of each step (the start of the next, the final state for the last),
    # the flow, critical density and latency of the step.
    with (out / "links.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    with (out / "links.csv").open(newline="") as fh:
        header = next(csv.reader(fh))
    assert header == LINKS_COLUMNS
    T, K = p.horizon_steps, p.network.num_cells
    assert len(rows) == T * K
    steps = np.array([int(rw["step"]) for rw in rows])
    np.testing.assert_array_equal(steps, np.repeat(np.arange(T), K))
    np.testing.assert_allclose([float(rw["time_s"]) for rw in rows], (steps + 1) * p.dt_s)
    assert [rw["link"] for rw in rows[:K]] == list(p.network.link_ids)
    assert {rw["cell"] for rw in rows} == {"0"}
    # The core records every cell at the end of its step, as links.csv does.
    for col, arr in (("av_veh", r.cell_av_veh[:, 0]), ("density_vpm", r.cell_density_vpm[:, 0]),
                     ("critical_density_vpm", r.cell_critical_density_vpm[:, 0]),
                     ("flow_vps", r.cell_outflow_vps[:, 0]), ("latency_s", r.cell_latency_s[:, 0])):
        got = np.array([float(rw[col]) for rw in rows]).reshape(T, K)
        np.testing.assert_allclose(got, arr, rtol=1e-9, atol=1e-300, err_msg=col)
    # heatmap.png: a PNG file.
    assert (out / "heatmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # No temporary files left behind by the atomic writes.
    assert not [q for q in out.iterdir() if q.name.startswith(".")]


@pytest.mark.parametrize("scenario", ["braess-paper", "braess-highway"])
def test_the_series_sums_to_the_summarys_ttt(runner, tmp_path, scenario) -> None:
    """links.csv and network.csv hold the states TTT sums (the end of every step):
    sum over rows of (av_veh + human_veh) dt, plus sum of vehicles_queued dt, is the TTT of
    summary.json. (links.csv used to hold the start of every step: 703.07 against 704.78
    veh·h on braess-paper.)"""
    out = tmp_path / "o"
    res = _invoke(runner, "simulate", scenario, "--headway", "minimum", "--out", str(out))
    assert res.exit_code == 0, res.output
    dt = load_scenario(scenario).simulation.dt_s
    with (out / "links.csv").open(newline="") as fh:
        on_links = sum(float(r["av_veh"]) + float(r["human_veh"]) for r in csv.DictReader(fh))
    with (out / "network.csv").open(newline="") as fh:
        net = list(csv.DictReader(fh))
    queued = sum(float(r["vehicles_queued"]) for r in net)
    ttt = json.loads((out / "summary.json").read_text())["ttt_veh_h"]
    assert (on_links + queued) * dt / 3600.0 == pytest.approx(ttt, rel=1e-8)
    assert float(net[-1]["ttt_so_far_veh_h"]) == pytest.approx(ttt, rel=1e-9)
    # The rows of a step sum to that step's vehicles in the network.
    with (out / "links.csv").open(newline="") as fh:
        per_step = np.zeros(len(net))
        for r in csv.DictReader(fh):
            per_step[int(r["step"])] += float(r["av_veh"]) + float(r["human_veh"])
    np.testing.assert_allclose(per_step, [float(r["vehicles_in_network"]) for r in net],
                               rtol=1e-8, atol=1e-6)


def test_simulate_ctm_builtin_cells_in_links_csv(runner, tmp_path) -> None:
    """A CTM scenario: one row per cell, cell index within its link."""
    src = tmp_path / "ctm.toml"
    doc = minimal_scenario_dict()
    doc["simulation"].update(link_model="ctm", dt_s=5.0, horizon_steps=7)
    doc["defaults"]["av_headway_min_m"] = 4.0  # n_c <= jam / 2: backward waves no faster than v
    doc["links"][0]["cells"] = 3
    doc["links"][2]["cells"] = 2
    src.write_text(to_toml(doc), encoding="utf-8")
    out = tmp_path / "o"
    res = _invoke(runner, "simulate", str(src), "--out", str(out), "--headway", "minimum")
    assert res.exit_code == 0, res.output
    assert not (out / "heatmap.png").exists()
    rows = list(csv.DictReader(io.StringIO((out / "links.csv").read_text())))
    assert len(rows) == 7 * 6
    assert [(rw["link"], rw["cell"]) for rw in rows[:6]] == [
        ("ab", "0"), ("ab", "1"), ("ab", "2"), ("bc", "0"), ("ac", "0"), ("ac", "1")]
    assert [float(rw["time_s"]) for rw in rows[::6]] == [5.0 * (k + 1) for k in range(7)]


@pytest.mark.parametrize("spec", ["minimum", "2.5", "schedule"])
def test_simulate_headway_options_match_rollout(runner, tmp_path, spec) -> None:
    sc = load_scenario("two-route")
    p = make_params(sc)
    net = p.network
    T = p.horizon_steps
    if spec == "minimum":
        sched = np.broadcast_to(net.link_av_headway_min_m, (T, net.num_links))
        arg = spec
    elif spec == "2.5":
        sched = np.full((T, net.num_links), 2.5)
        arg = spec
    else:
        rng = np.random.default_rng(0)
        sched = np.repeat(rng.uniform(1.0, 9.0, (T // 10 + 1, net.num_links)), 10, axis=0)[:T]
        path = tmp_path / "sched.csv"
        path.write_text(schedule_to_csv(sched, p), encoding="utf-8")
        np.testing.assert_array_equal(read_schedule_csv(path, p), sched)
        arg = str(path)
    out = tmp_path / "o"
    res = _invoke(runner, "simulate", "two-route", "--headway", arg, "--out", str(out))
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert {k: summary[k] for k in TOTALS_KEYS} == pytest.approx(
        rollout(p, sched).summary().as_dict(), rel=1e-12, abs=1e-12)


def test_links_csv_quotes_link_ids(runner, tmp_path) -> None:
    """links.csv is CSV: a link id with a comma or a quote (any TOML string is a valid id) is
    quoted, so that every row parses to the 13 columns."""
    doc = minimal_scenario_dict()
    doc["simulation"]["horizon_steps"] = 3
    doc["links"][0]["id"] = "A,B"
    doc["links"][2]["id"] = 'the "direct" road'
    src = tmp_path / "ids.toml"
    src.write_text(to_toml(doc), encoding="utf-8")
    out = tmp_path / "o"
    res = _invoke(runner, "simulate", str(src), "--out", str(out))
    assert res.exit_code == 0, res.output
    with (out / "links.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == LINKS_COLUMNS
    assert all(len(rw) == len(LINKS_COLUMNS) for rw in rows), [rw for rw in rows if len(rw) != 13]
    assert [rw[2] for rw in rows[1:4]] == ["A,B", "bc", 'the "direct" road']


def test_simulate_without_out_writes_nothing(runner, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    res = _invoke(runner, "simulate", "two-route")
    assert res.exit_code == 0, res.output
    assert "total travel time" in res.stdout
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- user errors


def _bad_scenarios() -> list:
    """(id, document mutation, expected field) for scenario files that fail validation."""

    def unknown_node(d):
        d["links"][1]["from"] = "Z"

    def zero_lanes(d):
        d["links"][2]["lanes"] = 0

    def negative_length(d):
        d["links"][0]["length_m"] = -10.0

    def zero_speed(d):
        d["links"][1]["free_flow_speed_mps"] = 0.0

    def no_path(d):
        d["demand"][0].update(origin="C", destination="A")

    def unequal(d):
        d["demand"][0]["rates_vps"] = [1.0]

    def nc_jam(d):
        d["links"][1]["av_headway_min_m"] = 1.0

    def cfl(d):
        d["simulation"].update(link_model="ctm", dt_s=2.0)
        d["links"][0]["cells"] = 60

    return [
        pytest.param(unknown_node, "links[1].from", id="unknown-node"),
        pytest.param(zero_lanes, "links[2].lanes", id="zero-lanes"),
        pytest.param(negative_length, "links[0].length_m", id="negative-length"),
        pytest.param(zero_speed, "links[1].free_flow_speed_mps", id="zero-speed"),
        pytest.param(no_path, "demand[0]", id="no-path"),
        pytest.param(unequal, "demand[0].rates_vps", id="unequal-times-rates"),
        pytest.param(nc_jam, "links[1].av_headway_min_m", id="critical-density"),
        pytest.param(cfl, "links[0].cells", id="cfl"),
    ]


def _assert_user_error(res, *parts: str) -> str:
    assert res.exit_code == 2, (res.exit_code, res.output)
    assert "Traceback" not in res.output and "Traceback" not in res.stderr
    assert res.stdout == ""
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    line = lines[0]
    assert line.startswith("error: ")
    for part in parts:
        assert part in line, (part, line)
    return line


@pytest.mark.parametrize(("mutate", "field"), _bad_scenarios())
@pytest.mark.parametrize("plot", [False, True])
def test_simulate_invalid_scenario(runner, tmp_path, mutate, field, plot) -> None:
    doc = minimal_scenario_dict()
    mutate(doc)
    src = tmp_path / "bad.toml"
    src.write_text(to_toml(doc), encoding="utf-8")
    out = tmp_path / "out"
    args = ["simulate", str(src), "--out", str(out)] + (["--plot"] if plot else [])
    res = runner.invoke(app, args)
    assert res.exception is None or isinstance(res.exception, SystemExit)
    line = _assert_user_error(res, f"error: {src}: {field}: ")
    assert len(line) > len(f"error: {src}: {field}: ")  # a reason follows
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "parts"),
    [
        (["simulate", "no-such-scenario"], ["no-such-scenario", "file", "two-route"]),
        (["simulate", "two-route", "--headway", "fast"], ["--headway", "'fast'"]),
        (["simulate", "two-route", "--headway", "-3"], ["positive"]),
        (["simulate", "two-route", "--headway", "0"], ["positive"]),
        (["simulate", "two-route", "--headway", "nan"], ["positive"]),
        (["simulate", "two-route", "--plot"], ["--plot", "--out"]),
    ],
    ids=["unknown-scenario", "bad-headway", "negative-headway", "zero-headway", "nan-headway",
         "plot-without-out"],
)
def test_simulate_option_errors(runner, tmp_path, args, parts) -> None:
    out = tmp_path / "out"
    full = args if "--plot" in args else [*args, "--out", str(out)]
    res = runner.invoke(app, full)
    _assert_user_error(res, *parts)
    assert not out.exists()


@pytest.mark.parametrize(
    ("content", "part"),
    [
        ("step,link,av_headway_m\n0,nope,3.0\n", "unknown link 'nope'"),
        ("step,link,av_headway_m\n9999,fast,3.0\n", "outside the horizon"),
        ("step,link,av_headway_m\n0,fast,abc\n", "line 2"),
        ("step,link,av_headway_m\n0,fast,-1\n", "positive"),
        ("step,link,av_headway_m\n0,fast,inf\n", "positive"),
        ("step,headway\n0,3\n", "header"),
    ],
    ids=["unknown-link", "step-outside", "not-a-number", "negative", "inf", "header"],
)
def test_simulate_bad_schedule_csv(runner, tmp_path, content, part) -> None:
    path = tmp_path / "s.csv"
    path.write_text(content, encoding="utf-8")
    out = tmp_path / "out"
    res = runner.invoke(app, ["simulate", "two-route", "--headway", str(path), "--out",
                              str(out)])
    _assert_user_error(res, str(path), part)
    assert not out.exists()


def test_simulate_bad_toml_syntax(runner, tmp_path) -> None:
    src = tmp_path / "broken.toml"
    src.write_text("name = \n", encoding="utf-8")
    out = tmp_path / "out"
    res = runner.invoke(app, ["simulate", str(src), "--out", str(out)])
    _assert_user_error(res, f"error: {src}: toml: ")
    assert not out.exists()


def test_simulate_non_utf8_inputs(runner, tmp_path) -> None:
    """Input files that are not UTF-8 text are user errors (exit 2, one line), for the scenario
    and for the schedule CSV."""
    src = tmp_path / "latin1.toml"
    src.write_bytes('name = "Stra\xdfe"\n'.encode("latin-1"))
    out = tmp_path / "out"
    res = runner.invoke(app, ["simulate", str(src), "--out", str(out)])
    _assert_user_error(res, str(src))
    sched = tmp_path / "latin1.csv"
    sched.write_bytes("step,link,av_headway_m\n0,fast,3\xdf\n".encode("latin-1"))
    res = runner.invoke(app, ["simulate", "two-route", "--headway", str(sched), "--out",
                              str(out)])
    _assert_user_error(res, str(sched))
    assert not out.exists()


def test_simulate_out_is_an_existing_file(runner, tmp_path) -> None:
    """--out naming an existing file (not a directory) is an option error: exit 2, one line on
    stderr, no traceback, and the file is left alone."""
    target = tmp_path / "results"
    target.write_text("keep me", encoding="utf-8")
    res = runner.invoke(app, ["simulate", "two-route", "--out", str(target)])
    assert res.exit_code == 2, (res.exit_code, res.output, repr(res.exception))
    assert "Traceback" not in res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert target.read_text(encoding="utf-8") == "keep me"


def test_simulate_directory_as_scenario(runner, tmp_path) -> None:
    """A path that exists but is not a readable file is a user error, not a traceback."""
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    out = tmp_path / "out"
    res = runner.invoke(app, ["simulate", str(folder), "--out", str(out)])
    _assert_user_error(res, str(folder), "file")
    assert not out.exists()


def test_console_script_is_declared() -> None:
    """The ``headway`` console script points at a callable in headway.cli.app."""
    import importlib
    import tomllib

    meta = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    module, _, attr = meta["project"]["scripts"]["headway"].partition(":")
    assert module == "headway.cli.app"
    assert callable(getattr(importlib.import_module(module), attr))


def _one_link_doc(length_m: float, rate_vps: float, horizon: int, **link: object) -> dict:
    """All-human CTM, one link A -> B of one lane (capacity 2 veh/s at 20 m/s and 10 m
    headway), constant demand ``rate_vps`` during the first 100 s."""
    return {
        "name": "one-link",
        "simulation": {"dt_s": 5.0, "horizon_steps": horizon, "link_model": "ctm"},
        "route_choice": {"mu_human": 0.0, "mu_av": 0.0},
        "defaults": {"free_flow_speed_mps": 20.0, "human_headway_m": 10.0,
                     "av_headway_min_m": 10.0, "av_headway_max_m": 10.0,
                     "jam_density_vpm_per_lane": 0.25, "lanes": 1},
        "nodes": [{"id": "A"}, {"id": "B"}],
        "links": [{"id": "ab", "from": "A", "to": "B", "length_m": length_m, **link}],
        "demand": [{"origin": "A", "destination": "B", "av_share": 0.0,
                    "times_s": [0.0, 100.0, 100.0], "rates_vps": [rate_vps, rate_vps, 0.0]}],
    }


def test_simulate_reports_closed_form_trips(runner, tmp_path) -> None:
    """One 1 km link at 20 m/s, 1 veh/s for 100 s (below capacity): 100 trips, all completed
    by 2000 s, each taking L / v = 50 s (docs/model.md, Trips and gridlock), delay 0."""
    path = tmp_path / "one.toml"
    path.write_text(to_toml(_one_link_doc(1000.0, 1.0, 400)), encoding="utf-8")
    out = tmp_path / "o"
    res = _invoke(runner, "simulate", str(path), "--out", str(out))
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trips_veh"] == pytest.approx(100.0, rel=1e-12)
    assert summary["completed_trips_veh"] == pytest.approx(100.0, rel=1e-12)
    assert summary["mean_trip_time_s"] == pytest.approx(50.0, rel=1e-9)
    assert summary["mean_trip_time_min"] == pytest.approx(50.0 / 60.0, rel=1e-9)
    assert abs(summary["mean_delay_s"]) < 1e-6
    assert "mean trip time              50.0 s (0.8 min)" in res.stdout
    assert "completed trips            100.0 veh (100.0%)" in res.stdout


def test_simulate_warns_about_gridlock(runner, tmp_path) -> None:
    """One link that starts at jam density in the paper model, which sends nothing at jam
    density (eq. 3): it is stuck from the first step and reported once it has been so for
    --gridlock-after seconds, on stderr (naming the link and its vehicles) and in
    summary.json; the demand queued behind it never completes."""
    doc = _one_link_doc(400.0, 0.5, 120, initial_human=100.0)  # jam: 0.25 veh/m x 400 m
    doc["simulation"]["link_model"] = "paper"
    path = tmp_path / "jam.toml"
    path.write_text(to_toml(doc), encoding="utf-8")
    out = tmp_path / "o"
    res = _invoke(runner, "simulate", str(path), "--out", str(out), "--gridlock-after", "300")
    assert res.exit_code == 0, res.output
    assert res.stderr.startswith("warning: gridlock: 1 link(s)")
    assert "ab (100.0 veh)" in res.stderr and "300 s or more, first at 300 s" in res.stderr
    summary = json.loads((out / "summary.json").read_text())
    g = summary["gridlock"]
    assert g["count"] == 1 and g["threshold_s"] == 300.0 and g["first_detected_s"] == 300.0
    assert [x["link_id"] for x in g["links"]] == ["ab"]
    assert g["vehicles_at_end_veh"] == pytest.approx(100.0, rel=1e-12)
    assert g["jammed_links_at_end"] == 1
    assert summary["completed_trips_veh"] == 0.0 and summary["mean_trip_time_s"] is None
    assert ["gridlocked", "links", "1"] in [ln.split() for ln in res.stdout.splitlines()]
    # Without it: no warning at the default threshold (600 s) on a shorter run.
    short = _invoke(runner, "simulate", str(path), "--gridlock-after", "1000")
    assert short.exit_code == 0 and short.stderr == ""
    bad = runner.invoke(app, ["simulate", str(path), "--gridlock-after", "0"])
    assert bad.exit_code == 2 and "--gridlock-after" in bad.stderr
