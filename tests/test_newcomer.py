"""Issue 12, a newcomer's first hour: outputs that never mislead (clipped headways, run-folder
series that add up to the TTT, file permissions, the smoke report, evaluate's baselines, counts
that agree, figures beside the paper's) and the friction removed on the way to one's own
scenario (docs, ``scenarios show``, did-you-mean, named-link constants, help, progress, units).

Each test states what it guards; ``headway simulate`` run folders are checked in
``test_cli_simulate.py`` too."""

from __future__ import annotations

import json
import os
import re
import stat
import tomllib
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import minimal_scenario_dict, to_toml
from typer.testing import CliRunner, Result

from headway.cli.app import app
from headway.core.arrays.params import make_params
from headway.core.scenarios.builtins import builtin_names, builtin_path
from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.spec import ScenarioError
from headway.core.scenarios.write import scenario_to_files
from headway.experiments.budgets import BUDGETS, TABLE_SCENARIOS
from headway.experiments.plan import plan
from headway.experiments.report import build_report
from headway.rl.specs import controller_from_spec
from headway.viz.viewer import read_run_folder

REPO = Path(__file__).resolve().parents[1]
TNTP = Path(__file__).resolve().parent / "data" / "tntp"  # tests/data/tntp/SOURCE.md


def _run(*args: str) -> Result:
    return CliRunner().invoke(app, list(args))


def _warnings(res: Result) -> list[str]:
    return [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]


def _table(stdout: str) -> dict[str, list[str]]:
    """``headway evaluate``'s table: label -> the numbers of its row."""
    rows = {}
    for line in stdout.splitlines():
        m = re.match(r"^(.*?)\s{2,}(-?[\d.]+)\s+(-?[\d.]+)\s+(-?[\d.]+)\s+(-?[\d.]+)%\s+"
                     r"(-?[\d.]+)%\s+(-?[\d.]+)%$", line)
        if m:
            rows[m.group(1).strip()] = list(m.groups()[1:])
    return rows


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Result]]:
    """A 64-step PPO run of braess-paper by ``headway train`` under umask 027, its progress
    bar on (the runner's output is a pipe, not a terminal) with an evaluation to show."""
    pytest.importorskip("stable_baselines3")
    run = tmp_path_factory.mktemp("train") / "ppo"
    old = os.umask(0o027)
    try:
        res = _run("train", "braess-paper", "--timesteps", "64", "--n-envs", "2", "--eval-freq",
                   "32", "--out", str(run))
    finally:
        os.umask(old)
    assert res.exit_code == 0, res.output
    yield run, res


# ---------------------------------------------------------------------------- 1. clipping


def test_simulate_warns_when_a_headway_is_clipped_and_shows_the_applied_value() -> None:
    """The issue's case: 5 m on a network whose minimum is 18 m used to print "AV headway 5"
    and report the 18 m result."""
    res = _run("simulate", "braess-highway", "--headway", "5")
    assert res.exit_code == 0, res.output
    assert "AV headway 5 → 18 m," in res.stdout
    (warning,) = _warnings(res)
    assert "5 of 5 controllable link" in warning and "clipped by up to 13 m" in warning
    inside = _run("simulate", "braess-highway", "--headway", "30")
    assert inside.exit_code == 0 and inside.stderr == ""
    assert "AV headway 30," in inside.stdout


def test_evaluate_labels_clipped_rows_by_the_applied_headway() -> None:
    """``-c 0.5`` on braess-paper (minimum 1 m) used to show a row labelled 0.5, identical to
    minimum; a constant for a named link is labelled with that link."""
    res = _run("evaluate", "braess-paper", "-c", "0.5", "-c", "constant:0=0.5")
    assert res.exit_code == 0, res.output
    rows = _table(res.stdout)
    assert rows["0.5 → 1 m"][0] == rows["minimum (baseline)"][0]
    assert "constant:0=0.5 → 1 m on link 0" in rows
    assert len(_warnings(res)) == 2


def test_a_uniform_baseline_outside_the_av_range_is_labelled(tmp_path) -> None:
    """The uniform baseline asks for the human headway; where that lies above the AV range,
    its row says what was applied too."""
    d = minimal_scenario_dict()
    d["defaults"]["av_headway_max_m"] = 3.0  # the human headway is 4 m
    path = tmp_path / "s.toml"
    path.write_text(to_toml(d))
    res = _run("evaluate", str(path))
    assert res.exit_code == 0, res.output
    assert list(_table(res.stdout)) == ["uniform → 3 m (baseline)", "minimum (baseline)"]
    (warning,) = _warnings(res)
    assert warning.startswith("warning: uniform: ") and "3 of 3 controllable link" in warning


def test_a_learned_policy_asking_outside_its_range_is_reported(tiny_run, tmp_path) -> None:
    """A policy whose raw action leaves [-1, 1] asks for a headway beyond the bounds: SB3 and
    the action map clip it silently; the command warns and labels the row."""
    import torch
    from stable_baselines3 import PPO

    model = PPO.load(tiny_run[0] / "model.zip", device="cpu")
    with torch.no_grad():  # every action -3: 1 + (-3 + 1) / 2 x (10 - 1) = -8 m on every link
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.fill_(-3.0)
    path = tmp_path / "model.zip"
    model.save(path)
    res = _run("evaluate", "braess-paper", "-c", str(path))
    assert res.exit_code == 0, res.output
    rows = _table(res.stdout)  # the policy asks for the same every step: a constant
    assert rows[f"{path} → 1 m"][0] == rows["minimum (baseline)"][0]
    assert _warnings(res) == []  # a policy at its bound: a note (issue 28), not a warning
    (note,) = [ln for ln in res.stderr.splitlines() if ln.startswith("note:")]
    assert "5 of 5 controllable link" in note and "by up to 9 m" in note


def test_a_schedule_clipped_at_some_steps_is_reported(tmp_path) -> None:
    from headway.core.simulation.schedule import schedule_to_csv

    p = make_params(load_scenario("braess-paper"))
    sched = np.full((p.horizon_steps, p.network.num_links), 3.0)
    sched[50:80, 2] = 0.25  # link 2's minimum is 1 m
    path = tmp_path / "s.csv"
    path.write_text(schedule_to_csv(sched, p))
    res = _run("simulate", "braess-paper", "--headway", str(path))
    assert res.exit_code == 0, res.output
    assert f"AV headway {path} (clipped on link 2)," in res.stdout
    (warning,) = _warnings(res)
    assert "1 of 5 controllable link(s) (2) during 30 of 200 steps" in warning
    assert "clipped by up to 0.75 m" in warning


# ----------------------------------------------------------------------- 2. run folders


def test_simulate_writes_a_run_folder_that_headway_view_reads(tmp_path) -> None:
    out = tmp_path / "run"
    res = _run("simulate", "two-route", "--headway", "minimum", "--out", str(out), "--html")
    assert res.exit_code == 0, res.output
    assert {"summary.json", "scenario.toml", "links.csv", "network.csv", "view.html"} == {
        p.name for p in out.iterdir()}
    assert (out / "view.html").read_text().startswith("<!doctype html>")
    run = read_run_folder(out)
    assert run.summary["headway"] == "minimum"
    assert run.network.ttt_so_far_veh_h[-1] == pytest.approx(run.summary["ttt_veh_h"])
    page = tmp_path / "page.html"
    assert _run("view", str(out), "--out", str(page)).exit_code == 0 and page.is_file()


def test_record_every_and_parquet(tmp_path) -> None:
    out = tmp_path / "hw"
    res = _run("simulate", "braess-highway", "--out", str(out), "--record-every", "100",
               "--links-format", "parquet")
    assert res.exit_code == 0, res.output
    assert (out / "links.parquet").is_file() and not (out / "links.csv").exists()
    run = read_run_folder(out)
    T = load_scenario("braess-highway").simulation.horizon_steps
    assert run.links.step.tolist() == [*range(99, T, 100), T - 1]
    np.testing.assert_allclose(run.links.time_s, (run.links.step + 1) * 5.0)
    assert run.network.step.size == T  # network.csv keeps every step
    from headway.viz.viewer import links_format_for

    assert links_format_for(250_000) == "csv" and links_format_for(250_001) == "parquet"


def test_large_tables_of_the_scenario_sit_beside_scenario_toml(tmp_path) -> None:
    """Sioux Falls' 528 OD pairs become scenario-demand.csv (links.csv is the series)."""
    sc = load_scenario("siouxfalls")
    short = sc.with_changes(simulation=replace(sc.simulation, horizon_steps=12))
    scenario_to_files(short, tmp_path / "sf")
    out = tmp_path / "run"
    res = _run("simulate", str(tmp_path / "sf" / "scenario.toml"), "--out", str(out))
    assert res.exit_code == 0, res.output
    assert (out / "scenario-demand.csv").is_file()
    assert 'demand = { file = "scenario-demand.csv" }' in (out / "scenario.toml").read_text()
    assert load_scenario(out / "scenario.toml").demand == short.demand
    assert read_run_folder(out).links.num_frames == 12


def test_run_folder_columns_are_documented_with_their_timing() -> None:
    from headway.core.simulation.series import LINK_COLUMNS, NETWORK_COLUMNS

    doc = (REPO / "docs" / "viewer.md").read_text()
    for col in (*LINK_COLUMNS, *NETWORK_COLUMNS):
        assert f"`{col}`" in doc, col
    assert "end** of the step" in doc and "**during** the step" in doc


# ---------------------------------------------------------------------- 3. permissions


def test_every_output_honours_the_umask(tmp_path, tiny_run) -> None:
    """Results, figures (PNG, GIF), pages (HTML) and training runs get the mode any new file
    gets under the umask (027 here: rw-r-----, folders rwxr-x---), so colleagues in the group
    can read them."""
    from headway.viz.maps import animate_densities

    old = os.umask(0o027)
    try:
        assert _run("simulate", "braess-highway", "--out", str(tmp_path / "sim"), "--plot",
                    "--html", "--record-every", "20").exit_code == 0
        sc = load_scenario("two-route")
        animate_densities(sc, np.full((len(sc.links), 3), 0.5), 1.0, tmp_path / "gif" / "d.gif",
                          frames=3)
    finally:
        os.umask(old)
    files = [p for root in (tmp_path, tiny_run[0]) for p in root.rglob("*")]
    names = {p.name for p in files}
    assert {"heatmap.png", "heatmap-cells.png", "view.html", "d.gif", "model.zip",
            "config.json"} <= names
    for p in files:
        want = 0o750 if p.is_dir() else 0o640
        assert stat.S_IMODE(p.stat().st_mode) == want, (p, oct(p.stat().st_mode))


# --------------------------------------------------------------------- 4. smoke report


_PARAMS: dict[str, Any] = {}


def _fake_results(budget_name: str, folders: dict[str, dict[str, str]] | None = None
                  ) -> tuple[list, dict]:
    """Results of every run of a budget, with made-up numbers (the report only reads them)."""
    budget = BUDGETS[budget_name]
    specs = plan(budget)
    results = {}
    for i, s in enumerate(specs):
        if s.scenario not in _PARAMS:
            _PARAMS[s.scenario] = make_params(load_scenario(s.scenario))
        net = _PARAMS[s.scenario].network
        trace = {"density_ratio": np.zeros((net.num_links, 4)).tolist(),
                 "headway_m": np.ones((4, net.num_links)).tolist()}
        r: dict[str, Any] = {"wall_s": 6.0}
        if s.kind == "baselines":
            r |= {name: {"ttt_veh_h": ttt, **trace} for name, ttt in (("uniform", 100.0),
                                                                    ("minimum", 99.0))}
            if folders and s.scenario in folders and s.mu is None and s.av_share is None:
                for name in ("uniform", "minimum"):
                    r[name]["run_folder"] = folders[s.scenario][name]
        elif s.kind in ("train", "train_shared"):
            r |= {"ttt_veh_h": 98.0 + 0.1 * s.seed + 0.01 * i, "timesteps": 512, **trace}
        elif s.kind == "cmaes":
            r |= {"ttt_veh_h": 97.0, "evaluations": budget.cma_budget + 6,
                  "constant_evaluations": 6, **trace}
        else:
            r |= {"ttt_veh_h": 98.5, "evaluations": 16, **trace}
        results[s.run_id] = {"spec": s.as_dict(), **r}
    return specs, results


def test_the_smoke_report_draws_no_conclusions(tmp_path) -> None:
    specs, results = _fake_results("smoke")
    build_report(BUDGETS["smoke"], tmp_path, specs, results, "test", 3.0,
                 runs_reused=len(results))
    text = (tmp_path / "report.md").read_text()
    assert text.count("too small to conclude") == 1
    for verdict in ("agrees", "disagrees", "of its improvement", "Why we differ"):
        assert verdict not in text, verdict
    assert "±" not in text  # one seed: no spread
    assert "one seed per entry (no spread to show)" in text
    # Each optimiser's budget and the training budget actually used.
    assert "CMA-ES schedule 64 evaluations (+ 6 for its best-constant start) (budget 64)" in text
    assert "best constant per link 16 evaluations (budget 16)" in text
    assert ("budget 256 decisions per run (the network row's shared policy 1,216; its best "
            "constant search 4 evaluations); the runs trained 512") in text
    # The time the results took, beside this invocation's own.
    minutes = 6.0 * len(results) / 60
    assert (f"Compute: {minutes:.1f} min, summed over the {len(results)} runs" in text
            and "this invocation took 0.1 min" in text
            and f"read {len(results)} finished run(s)" in text)


def test_a_conclusive_budget_keeps_its_spreads_and_verdicts(tmp_path) -> None:
    specs, results = _fake_results("quick")
    build_report(BUDGETS["quick"], tmp_path, specs, results, "test", 3.0)
    text = (tmp_path / "report.md").read_text()
    assert "too small to conclude" not in text
    assert "±" in text and ("agrees" in text or "disagrees" in text)


def test_report_links_a_viewer_page_per_network(tmp_path) -> None:
    folders = {}
    for name in TABLE_SCENARIOS:
        folders[name] = {}
        for h in ("uniform", "minimum"):
            d = tmp_path / "folders" / name / h
            assert _run("simulate", name, "--headway", h, "--out", str(d)).exit_code == 0
            folders[name][h] = str(d)
    specs, results = _fake_results("smoke", folders)
    out = tmp_path / "rep"
    summary = build_report(BUDGETS["smoke"], out, specs, results, "test", 1.0)
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    for name in TABLE_SCENARIOS:
        page = out / "viewer" / f"{name}.html"
        assert page.read_text().startswith("<!doctype html>")
        assert f'href="viewer/{name}.html"' in html and f"(viewer/{name}.html)" in md
        assert summary["viewer_pages"][name] == f"viewer/{name}.html"


# -------------------------------------------------------------- 5. evaluate's baselines


def test_evaluate_always_shows_the_baselines_and_the_gap_over_every_row() -> None:
    """``evaluate -c X`` used to print one row with "gap to best 0.00%" although minimum
    beats it."""
    res = _run("evaluate", "braess-paper", "-c", "3")
    assert res.exit_code == 0, res.output
    rows = _table(res.stdout)
    assert list(rows) == ["uniform (baseline)", "minimum (baseline)", "3"]
    assert float(rows["minimum (baseline)"][-1]) == 0.0
    assert float(rows["3"][-1]) > 0.0  # 3 m is the human headway: uniform, worse than minimum
    doc = json.loads(_run("evaluate", "braess-paper", "-c", "3", "--json").stdout)
    assert [(r["controller"], r["baseline"]) for r in doc] == [
        ("uniform", True), ("minimum", True), ("3", False)]


# ------------------------------------------------------------------- 6. counts that agree


def test_optimize_progress_counts_what_the_search_used(tmp_path) -> None:
    """The best-constant search stops when nothing improves: its bar used to read 300/300
    beside a summary of 218."""
    res = _run("optimize", "braess-paper", "--budget", "24", "--popsize", "8", "--out",
               str(tmp_path / "opt"))
    assert res.exit_code == 0, res.output
    used = json.loads((tmp_path / "opt" / "optimize.json").read_text())["constant_evaluations"]
    assert used < 300
    bar = next(ln for ln in res.stderr.splitlines() if ln.startswith("best constant: done"))
    assert bar.startswith(f"best constant: done, {used} evals in")
    assert f"({used} best constant + 24 CMA-ES" in res.stdout


def test_config_json_holds_one_number_of_steps(tiny_run) -> None:
    doc = json.loads((tiny_run[0] / "config.json").read_text())
    assert doc["timesteps"] == 64 and "timesteps" not in doc["training"]


# --------------------------------------------------------- 7. figures and the paper's axes


def test_heat_maps_of_the_paper_networks_show_the_papers_time(tmp_path, monkeypatch) -> None:
    """braess-paper runs 200 s where the paper shows 200 minutes (time rescaled by 60): the
    report says so and each heat map carries the paper's time axis."""
    from headway.viz import plots

    drawn = []
    monkeypatch.setattr(plots, "save_png", lambda fig, path, dpi=120: drawn.append(fig))
    plots.plot_heatmaps([np.zeros((5, 200))], ["x"], list("01234"), 1.0, tmp_path / "h.png",
                        paper_time_factor=60.0)
    fig = drawn[0]
    fig.canvas.draw()
    (top,) = fig.axes[0].child_axes
    assert "the paper's time [min]" in top.get_xlabel()
    assert fig.axes[0].get_xlim() == pytest.approx((0.0, 200 / 60))  # ours: 200 s = 3.33 min
    assert top.get_xlim() == pytest.approx((0.0, 200.0))  # the paper's: 200 min
    specs, results = _fake_results("smoke")
    monkeypatch.undo()
    build_report(BUDGETS["smoke"], tmp_path / "rep", specs, results, "test", 1.0)
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "time rescaled by 60" in text and "our 200 s = 3.3 min" in text


def test_ctm_runs_get_a_per_cell_heat_map(tmp_path) -> None:
    from headway.control.controllers import MinimumController
    from headway.control.evaluation import simulate
    from headway.core.simulation.series import cell_density_ratio, link_density_ratio

    out = tmp_path / "hw"
    res = _run("simulate", "braess-highway", "--out", str(out), "--plot", "--record-every", "50")
    assert res.exit_code == 0 and (out / "heatmap-cells.png").is_file()
    p = make_params(load_scenario("braess-highway"))
    r = simulate(MinimumController(), p)
    cells, links = cell_density_ratio(r), link_density_ratio(r)
    net = p.network
    assert cells.shape == (net.num_cells, p.horizon_steps)
    for li in range(net.num_links):  # equal cells: a link's ratio is the mean of its cells'
        np.testing.assert_allclose(links[li], cells[net.cell_link == li].mean(axis=0),
                                   rtol=1e-12, atol=1e-15)
    assert np.ptp(cells[net.cell_link == 0], axis=0).max() > 0.05  # cells differ within a link


# ------------------------------------------------------------------------------- docs


def _scenarios_doc() -> str:
    return (REPO / "docs" / "scenarios.md").read_text()


def test_scenarios_doc_lists_every_builtin() -> None:
    table = _scenarios_doc().split("## Built-in scenarios", 1)[1].split("\n## ", 1)[0]
    assert sorted(re.findall(r"^\| `([\w-]+)` \|", table, re.M)) == builtin_names()


def test_the_worked_example_of_scenarios_doc_runs(tmp_path) -> None:
    """"Writing your own scenario": a TOML that loads and runs as the text says, β explained
    as a spacing, and the paper model's gridlock with a pointer to ctm."""
    doc = _scenarios_doc()
    section = doc.split("## Writing your own scenario", 1)[1]
    toml_text = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    path = tmp_path / "corridor.toml"
    path.write_text(toml_text)
    sc = load_scenario(path)
    assert sc.simulation.link_model == "ctm" and len(sc.links) == 3
    for lk in sc.links:  # realistic SI values: speeds and spacings of real roads
        assert 10 <= lk.free_flow_speed_mps <= 40 and 20 <= lk.human_headway_m <= 80
    res = _run("evaluate", str(path), "-c", "10")
    assert res.exit_code == 0 and "10 → 20–30 m" in res.stdout and len(_warnings(res)) == 1
    for phrase in ("space headway", "β^h = v / C", "gridlocks for good", 'link_model = "ctm"',
                   "headway scenarios show"):
        assert phrase in doc, phrase


def test_fractional_lanes_are_accepted_and_documented(tmp_path) -> None:
    """Decision: accepted. Lanes enter the model only through eq. 1 (n_c = b / β) and the jam
    density per lane, so an effective, fractional number of lanes is meaningful."""
    d = minimal_scenario_dict()
    d["links"][0]["lanes"] = 2.5
    d["demand"][0]["av_share"] = 0.0  # humans only: n_c = lanes / human_headway_m
    path = tmp_path / "f.toml"
    path.write_text(to_toml(d))
    p = make_params(load_scenario(path))
    res = controller_from_spec("uniform", p)
    from headway.control.evaluation import simulate

    r = simulate(res, p)
    assert r.cell_critical_density_vpm[0, 0, 0] == pytest.approx(2.5 / 4.0)
    assert "may be fractional" in _scenarios_doc()


def test_assignment_doc_names_registered_commands_and_repository_paths() -> None:
    import typer

    doc = (REPO / "docs" / "assignment.md").read_text()
    assert ".venv/" not in doc and "/work/" not in doc
    commands = set(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    for name in re.findall(r"`headway (\w+)", doc):
        assert name in commands, name


# ------------------------------------------------------------------------ CLI friction


def test_scenarios_show_prints_a_builtins_toml() -> None:
    res = _run("scenarios", "show", "braess-paper")
    assert res.exit_code == 0
    assert res.stdout == builtin_path("braess-paper").read_text()
    assert tomllib.loads(res.stdout)["name"] == "braess-paper"
    bad = _run("scenarios", "show", "nope")
    assert bad.exit_code == 2 and bad.stderr.startswith("error: ") and "two-route" in bad.stderr


def test_unknown_fields_and_columns_suggest_the_closest_name(tmp_path) -> None:
    d = minimal_scenario_dict()
    d["links"][0]["lenght_m"] = d["links"][0].pop("length_m")
    (tmp_path / "a.toml").write_text(to_toml(d))
    with pytest.raises(ScenarioError, match=r"links\[0\]\.lenght_m: unknown field \(did you "
                                            r"mean 'length_m'\?\)"):
        load_scenario(tmp_path / "a.toml")
    d = minimal_scenario_dict()
    links = d.pop("links")
    (tmp_path / "links.csv").write_text("id,from,to,length_m,lane\n" + "".join(
        f"{lk['id']},{lk['from']},{lk['to']},{lk['length_m']},{lk['lanes']}\n" for lk in links))
    text = to_toml(d).replace('name = "minimal"', 'name = "minimal"\nlinks = { file = "links.csv" }')
    (tmp_path / "b.toml").write_text(text)
    with pytest.raises(ScenarioError, match=r"line 1: lane: unknown column \(did you mean "
                                            r"'lanes'\?\)"):
        load_scenario(tmp_path / "b.toml")


def test_constant_headways_may_name_links() -> None:
    p = make_params(load_scenario("braess-paper"))
    ctrl = controller_from_spec("constant:0=2.5,4=1", p)
    want = np.array(p.network.link_human_headway_m)
    want[0], want[4] = 2.5, 1.0
    np.testing.assert_array_equal(ctrl.row_m_, want)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="unknown link '9'"):
        controller_from_spec("constant:9=1", p)
    with pytest.raises(ValueError, match="named twice"):
        controller_from_spec("constant:0=1,0=2", p)


def _help_text(*args: str) -> str:
    res = _run(*args, "--help")
    assert res.exit_code == 0, res.output
    return " ".join(res.stdout.replace("│", " ").split())


def test_reproduce_help_says_what_jobs_0_means() -> None:
    assert "0 = one per core" in _help_text("reproduce")


def test_help_never_tags_a_flag_bool() -> None:
    import typer

    root = typer.main.get_command(app)
    paths = [[]] + [[name] for name in root.commands]  # type: ignore[attr-defined]
    paths += [[g, sub] for g, cmd in root.commands.items()  # type: ignore[attr-defined]
              for sub in getattr(cmd, "commands", {})]
    for path in paths:
        assert "<bool>" not in _help_text(*path), path


def test_progress_lines_stay_whole_when_piped(tiny_run, tmp_path) -> None:
    res = _run("optimize", "braess-paper", "--budget", "8", "--popsize", "4", "--out",
               str(tmp_path / "o"))
    for out in (res.stderr, tiny_run[1].stdout, tiny_run[1].stderr):
        assert "…" not in out, out
    assert any(ln.startswith("train ppo/fast") for ln in tiny_run[1].stderr.splitlines())


def test_train_refuses_a_folder_that_is_not_a_training_run(tmp_path) -> None:
    out = tmp_path / "sim"
    assert _run("simulate", "two-route", "--out", str(out)).exit_code == 0
    before = sorted(p.name for p in out.iterdir())
    res = _run("train", "two-route", "--timesteps", "64", "--out", str(out))
    assert res.exit_code == 2
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error: ") and "holds no training run" in line
    assert sorted(p.name for p in out.iterdir()) == before


@pytest.mark.parametrize("network, reason", [
    ("SiouxFalls/SiouxFalls", "SiouxFalls README: units of 0.01 hours"),
    ("Anaheim/Anaheim", "the file's <ORIGINAL HEADER>"),
    ("Braess-Example/Braess", "its times are abstract"),
])
def test_assign_states_each_networks_time_unit(network: str, reason: str) -> None:
    res = _run("assign", str(TNTP / f"{network}_net.tntp"), str(TNTP / f"{network}_trips.tntp"))
    assert res.exit_code == 0, res.output
    text = " ".join(res.stdout.split())
    assert reason in text and "TNTP link times are minutes" not in text
    ttt_h, ttt_min = re.search(r"travel time: ([\d,.]+) veh·h \(([\d,.]+) veh·min\)", text).groups()
    assert float(ttt_h.replace(",", "")) == pytest.approx(float(ttt_min.replace(",", "")) / 60,
                                                          abs=2e-4)  # as rounded

