"""The reproduction pipeline: runner (parallel, resumable, Ray), paradox search, report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from headway.cli.app import main
from headway.core.scenarios.parse import load_scenario
from headway.experiments.budgets import BUDGETS, NETWORK_SCENARIOS, TABLE_SCENARIOS
from headway.experiments.execute import execute
from headway.experiments.paradox import (
    SearchSpace,
    Variant,
    base_variant,
    build_scenario,
    search,
    simplify,
)
from headway.experiments.plan import plan
from headway.experiments.runner import RunSpec, load_result, result_path, run_all


def _baseline_specs() -> list[RunSpec]:
    return [RunSpec("baselines", "two-route", 0, mu=mu) for mu in (0.01, 0.05, 0.2)]


def test_run_ids_are_stable_and_distinct() -> None:
    specs = plan(BUDGETS["quick"])
    ids = [s.run_id for s in specs]
    assert len(ids) == len(set(ids)), "two runs would share a result file"
    assert RunSpec("train", "braess-paper", 3, mu=0.1).run_id == "train-braess-paper-mu0.1-seed3"


def test_plan_covers_the_paper_experiments() -> None:
    b = BUDGETS["quick"]
    specs = plan(b)
    mus = {s.mu for s in specs if s.mu is not None}
    alphas = {s.av_share for s in specs if s.av_share is not None}
    assert len(mus) >= 6 and min(mus) <= 1e-3 and max(mus) >= 1.0
    assert len(alphas) >= 5 and min(alphas) <= 0.1 and max(alphas) >= 1.0
    for sc in TABLE_SCENARIOS:
        kinds = [s.kind for s in specs if s.scenario == sc and s.mu is None and s.av_share is None]
        assert kinds.count("train") == b.seeds
        assert {"baselines", "best_constant", "cmaes"} <= set(kinds)
    assert BUDGETS["paper"].seeds == 5


def test_runner_writes_each_result_and_skips_finished_runs(tmp_path: Path) -> None:
    specs = _baseline_specs()
    calls: list[str] = []
    seen: list[int] = []

    def progress(done: int, total: int, spec: object, elapsed: float) -> None:
        seen.append(done)
        if spec is not None:
            calls.append(spec.run_id)  # type: ignore[attr-defined]

    first = run_all(specs, execute, tmp_path, jobs=1, progress=progress)
    assert sorted(calls) == sorted(s.run_id for s in specs)
    assert seen[-1] == len(specs)
    for s in specs:
        on_disk = load_result(tmp_path, s)
        assert on_disk is not None and on_disk["spec"]["run_id"] == s.run_id
        assert on_disk["uniform"]["ttt_veh_h"] == first[s.run_id]["uniform"]["ttt_veh_h"]
    # An "interrupted" sweep: one result missing. Only that run executes again.
    result_path(tmp_path, specs[1]).unlink()
    calls.clear()
    again = run_all(specs, execute, tmp_path, jobs=1, progress=progress)
    assert calls == [specs[1].run_id]
    assert again[specs[1].run_id]["uniform"] == first[specs[1].run_id]["uniform"]


def test_runner_parallel_processes_give_the_same_results(tmp_path: Path) -> None:
    specs = _baseline_specs()
    serial = run_all(specs, execute, tmp_path / "serial", jobs=1)
    parallel = run_all(specs, execute, tmp_path / "parallel", jobs=2)
    for s in specs:
        assert parallel[s.run_id]["minimum"]["ttt_veh_h"] == serial[s.run_id]["minimum"]["ttt_veh_h"]
    # Different mu must give different results (the runs really are different).
    ttts = {serial[s.run_id]["uniform"]["ttt_veh_h"] for s in specs}
    assert len(ttts) == len(specs)


def test_runner_ray_backend_with_a_local_instance(tmp_path: Path) -> None:
    specs = _baseline_specs()[:2]
    local = run_all(specs, execute, tmp_path / "local", jobs=1)
    remote = run_all(specs, execute, tmp_path / "ray", jobs=2, backend="ray")
    for s in specs:
        assert remote[s.run_id]["uniform"]["ttt_veh_h"] == local[s.run_id]["uniform"]["ttt_veh_h"]
        assert result_path(tmp_path / "ray", s).exists()


def test_runner_rejects_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="jobs"):
        run_all(_baseline_specs(), execute, tmp_path, jobs=0)
    with pytest.raises(ValueError, match="backend"):
        run_all(_baseline_specs(), execute, tmp_path, jobs=1, backend="slurm")  # type: ignore[arg-type]


def test_optimiser_runs_write_a_schedule_that_resimulates(tmp_path: Path) -> None:
    spec = RunSpec("cmaes", "braess-paradox", 0, settings=(("budget", 40),))
    out = execute(spec, str(tmp_path))
    assert Path(out["schedule_csv"]).exists()
    assert out["resimulated_ttt_veh_h"] == pytest.approx(out["ttt_veh_h"], rel=1e-12)
    base = execute(RunSpec("baselines", "braess-paradox"), str(tmp_path))
    assert out["ttt_veh_h"] <= base["uniform"]["ttt_veh_h"] + 1e-9


def test_train_runs_apply_the_budgets_environment_count_and_lr_schedule(tmp_path: Path) -> None:
    """A budget's n_envs and lr_schedule reach the trained model's config (the quick budget
    sets both)."""
    quick = [s for s in plan(BUDGETS["quick"]) if s.kind == "train"]
    assert all(s.setting("n_envs") == 16 and s.setting("lr_schedule") == "constant"
               for s in quick)
    spec = RunSpec("train", "two-route", 0, settings=(
        ("hp", "fast"), ("lr_schedule", "constant"), ("n_envs", 2), ("timesteps", 128)))
    out = execute(spec, str(tmp_path))
    cfg = json.loads((Path(out["model_dir"]) / "config.json").read_text())
    assert cfg["training"]["n_envs"] == 2
    assert cfg["training"]["params"]["lr_schedule"] == "constant"
    assert cfg["hp"] == "fast"  # the fast preset's schedule is linear: the setting overrides it


def test_a_twin_run_trains_the_twin_policy_gradient_and_scores_its_best_model(
        tmp_path: Path) -> None:
    """A ``train_twin`` run (the network row's twin policy) is ``headway train --policy shared
    --algo twin`` with the run's TwinHyperParams settings; its TTT is its best_model.zip's (open-
    loop base included)."""
    pytest.importorskip("jax")
    spec = RunSpec("train_twin", "braess-paradox", 0, settings=(
        ("imitation_steps", 20), ("iterations", 3), ("schedule_iterations", 3)))
    out = execute(spec, str(tmp_path))
    run = Path(out["model_dir"])
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["algo"] == "twin" and cfg["policy"] == "shared"
    assert cfg["training"]["params"]["schedule_iterations"] == 3
    assert out["timesteps"] == out["timesteps_target"] == cfg["timesteps"]
    assert (run / "best_open_loop_base.json").is_file()
    rows = (run / "eval.csv").read_text().splitlines()[1:]
    assert out["ttt_veh_h"] == pytest.approx(min(float(r.split(",")[2]) for r in rows),
                                             rel=1e-9)
    assert out["selection_evaluations"] == len(rows) == 4  # one per step, and the final one
    assert "test_days" not in out  # no days setting


def test_the_network_row_reports_the_twin_policy(tmp_path: Path) -> None:
    from test_newcomer import _fake_results

    from headway.experiments.report import build_report

    specs, results = _fake_results("quick")
    twin = [r for r in results.values() if r["spec"]["kind"] == "train_twin"]
    assert len(twin) == BUDGETS["quick"].network.twin_seeds * len(NETWORK_SCENARIOS)
    for r in twin:
        r["ttt_veh_h"] = 97.5 + 0.5 * int(r["spec"]["seed"])  # 97.5, 98.0, ...
    want = [97.5 + 0.5 * s for s in range(BUDGETS["quick"].network.twin_seeds)]
    summary = build_report(BUDGETS["quick"], tmp_path, specs, results, "test", 3.0)
    md = (tmp_path / "report.md").read_text()
    assert "| shared policy (twin) | twin: % of the way to the bound |" in md
    for name in NETWORK_SCENARIOS:
        e = summary["network"][name]
        assert sorted(e["twin"]) == want and e["twin_mean"] == pytest.approx(np.mean(want))
        room = e["minimum"] - e["bound"]
        assert e["twin_way_to_bound_pct"] == pytest.approx(
            100 * (e["minimum"] - np.mean(want)) / room)
        assert f"**{name}, twin policy gradient.** The shared policy" in md


def test_train_runs_apply_the_budgets_ppo_arguments(tmp_path: Path) -> None:
    """PPO arguments in a run's settings (Budget.ppo, NetworkBudget.n_steps) replace the
    preset's in the trained model's config; the others keep the preset's."""
    spec = RunSpec("train_shared", "two-route", 0, settings=(
        ("hp", "fast"), ("n_steps", 4), ("timesteps", 8)))
    out = execute(spec, str(tmp_path))
    cfg = json.loads((Path(out["model_dir"]) / "config.json").read_text())
    assert cfg["policy"] == "shared" and cfg["training"]["params"]["n_steps"] == 4
    from headway.rl.presets import preset

    assert cfg["training"]["params"]["learning_rate"] == preset("ppo", "fast").params.learning_rate


def test_plan_sweeps_and_network_row_follow_the_budget() -> None:
    b = BUDGETS["quick"]
    specs = plan(b)
    sweep = [s for s in specs if s.kind == "train" and (s.mu is not None or s.av_share is not None)]
    table = [s for s in specs if s.kind == "train" and s.mu is None and s.av_share is None]
    assert b.sweep_seeds is not None and b.sweep_timesteps is not None
    assert {s.seed for s in sweep} == set(range(b.sweep_seeds))
    assert {s.setting("timesteps") for s in sweep} == {b.sweep_timesteps}
    assert {s.setting("timesteps") for s in table} == {b.timesteps(n) for n in TABLE_SCENARIOS}
    assert {s.setting("eval_freq") for s in table + sweep} == {b.eval_freq}
    for sc in NETWORK_SCENARIOS:
        mine = [s for s in specs if s.scenario == sc]
        shared = [s for s in mine if s.kind == "train_shared"]
        assert len(shared) == b.network.seeds
        assert {s.setting("timesteps") for s in shared} == {b.network.timesteps}
        twin = [s for s in mine if s.kind == "train_twin"]
        assert sorted(s.seed for s in twin) == list(range(b.network.twin_seeds)) and twin
        assert {s.setting("days") for s in twin} == {b.network.test_days}
        assert {"baselines", "best_global", "feedback", "best_constant"} <= {s.kind for s in mine}
        assert "train" not in {s.kind for s in mine}
        # the open-loop bounds the shared policy is measured against
        [grad] = [s for s in mine if s.kind == "gradient"]
        [cma] = [s for s in mine if s.kind == "cmaes"]
        assert grad.setting("iterations") == b.network.gradient_iterations > 0
        assert cma.setting("budget") == b.network.cma_budget > 0
    smoke = [s for s in plan(BUDGETS["smoke"]) if s.kind == "best_global"
             and s.scenario in NETWORK_SCENARIOS]
    assert [s.setting("grid_points") for s in smoke] == [3]


@pytest.mark.parametrize("bad", [{"seeds": 0}, {"timesteps": 1.5}, {"constant_budget": True},
                                 {"n_steps": 0}, {"gradient_iterations": -1},
                                 {"cma_budget": 2.5}])
def test_network_budget_rejects_bad_numbers(bad: dict) -> None:
    from headway.experiments.budgets import NetworkBudget

    args = {"seeds": 1, "timesteps": 8, "constant_budget": 4, **bad}
    with pytest.raises(ValueError, match=next(iter(bad))):
        NetworkBudget(**args)


# --------------------------------------------------------------------------- paradox


def test_braess_paradox_builtin_shows_the_loss() -> None:
    from headway import make_params, rollout

    p = make_params(load_scenario("braess-paradox"))
    net = p.network
    uniform = rollout(p, net.link_human_headway_m).summary().ttt_veh_h
    minimum = rollout(p, net.link_av_headway_min_m).summary().ttt_veh_h
    assert minimum > 1.2 * uniform  # documented: +45%


def test_base_variant_reproduces_the_base_scenario() -> None:
    """The base variant rebuilds braess-paper: the same links, demand, route choice and
    simulation settings, so the same TTT under both baselines."""
    from headway.control.evaluation import baselines

    base = load_scenario("braess-paper")
    rebuilt = build_scenario(base, base_variant(base), SearchSpace())
    assert rebuilt.links == base.links and rebuilt.demand == base.demand
    assert rebuilt.route_choice == base.route_choice and rebuilt.simulation == base.simulation
    assert rebuilt.paths == base.paths
    a, b = baselines(base), baselines(rebuilt)
    for name in ("uniform", "minimum"):
        assert a.summary(name) == b.summary(name), name
    # A variant that differs does change the scenario (the comparison above can fail).
    other = build_scenario(base, Variant(**{**base_variant(base).__dict__, "demand_scale": 0.5}),
                           SearchSpace())
    assert baselines(other).uniform != a.uniform


def test_search_is_deterministic_and_simplification_keeps_the_loss() -> None:
    r1 = search(samples=40, seed=3)
    r2 = search(samples=40, seed=3)
    assert [c.increase_pct for c in r1.ranked] == [c.increase_pct for c in r2.ranked]
    assert r1.ranked == sorted(r1.ranked, key=lambda c: -c.increase_pct)
    if r1.simplified_from.increase_pct > 0:
        assert r1.best.increase_pct >= 0.8 * r1.simplified_from.increase_pct - 1e-9


def test_simplify_reverts_irrelevant_changes() -> None:
    base = load_scenario("braess-paper")
    space = SearchSpace()
    known = Variant(lanes=(10.0, 2.0, 10.0, 4.0, 10.0), lengths_m=(500.0, 500.0, 1000.0, 500.0,
                    1000.0), demand_scale=0.5, mu=0.1, initial_load=1.0)
    from headway.experiments.paradox import evaluate_variant

    c = evaluate_variant(base, known, space)
    assert c.increase_pct > 20
    s = simplify(base, c, space)
    assert s.increase_pct >= 0.8 * c.increase_pct
    changed = sum(a != b for a, b in zip(s.variant.lanes, base_variant(base).lanes, strict=True))
    assert changed <= sum(a != b for a, b in zip(known.lanes, base_variant(base).lanes,
                                                 strict=True))


# ---------------------------------------------------------------------- end to end


def test_reproduce_smoke_end_to_end_and_resume(tmp_path: Path, capsys: pytest.CaptureFixture,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from headway.core.engine import kernel_cache

    out = tmp_path / "rep"
    monkeypatch.setattr(kernel_cache, "kernel_is_cached", lambda: False)  # as on a fresh install
    assert main(["reproduce", "--budget", "smoke", "--jobs", "2", "--out", str(out)]) == 0
    assert "compiles the simulation kernel" in capsys.readouterr().err
    for name in ("report.md", "report.html", "results.json"):
        assert (out / name).stat().st_size > 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["table1"]) == set(TABLE_SCENARIOS)
    for name, e in results["table1"].items():
        assert len(e["learned"]) == BUDGETS["smoke"].seeds, name
        # The CMA-ES bound is never worse than the best constant, which is never worse than
        # either paper baseline (both are among its candidates).
        assert e["cmaes"] <= e["best_constant"] + 1e-9
        assert e["best_constant"] <= min(e["uniform"], e["minimum"]) + 1e-9
    assert len(results["mu_sweep"]) >= 6 and len(results["alpha_sweep"]) >= 5
    assert set(results["network"]) == set(NETWORK_SCENARIOS)
    for name, e in results["network"].items():  # the network row: baselines and shared policy
        assert len(e["shared"]) == BUDGETS["smoke"].network.seeds, name
        assert e["best_global"] <= min(e["uniform"], e["minimum"]) + 1e-9
        assert e["best_constant"] <= min(e["uniform"], e["minimum"]) + 1e-9
        assert np.isfinite([e["feedback"], e["shared_mean"]]).all()
    figures = {p.name for p in (out / "figures").iterdir()}
    for sc in TABLE_SCENARIOS:
        assert {f"heatmap-{sc}.png", f"headways-{sc}.png", f"network-{sc}.png"} <= figures
    assert {"mu_sweep.png", "alpha_sweep.png", "demand.png", "densities-braess-paper.gif"} <= figures
    md = (out / "report.md").read_text()
    assert "4.03" in md and "11.16" in md  # the paper's numbers beside ours
    assert "**Network row**" in md
    assert {f"headway-map-{sc}.png" for sc in NETWORK_SCENARIOS} <= figures
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "<img src=\"figures/" not in html
    for sc in TABLE_SCENARIOS:  # a run viewer page per network, linked from the report
        assert (out / "viewer" / f"{sc}.html").read_text().startswith("<!doctype html>")
        assert f'href="viewer/{sc}.html"' in html
    n_runs = len(list((out / "runs").glob("*.json")))
    assert n_runs == len(plan(BUDGETS["smoke"]))
    # The network row's policy and the bounds' nominal schedules on held-out days.
    days = BUDGETS["smoke"].network.test_days
    for spec in plan(BUDGETS["smoke"]):
        if spec.scenario in NETWORK_SCENARIOS and spec.kind in ("train_shared", "gradient",
                                                                "cmaes"):
            doc = json.loads((out / "runs" / f"{spec.run_id}.json").read_text())["test_days"]
            assert doc["seeds"] == list(range(2_000_000, 2_000_000 + days)), spec.run_id
            for name in ("uniform", "minimum", "controller"):
                assert len(doc[name]["ttt_veh_h"]) == days
                assert doc[name]["ttt_veh_h_mean"] == pytest.approx(
                    np.mean(doc[name]["ttt_veh_h"]))
    # Rerunning resumes: nothing is recomputed, the table is identical.
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert main(["reproduce", "--budget", "smoke", "--jobs", "2", "--out", str(out)]) == 0
    assert "compiles" not in capsys.readouterr().err  # nothing to run, nothing to compile
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")} == stamps
    again = json.loads((out / "results.json").read_text())
    assert again["runs_reused"] == n_runs and again["compute_s"] == pytest.approx(
        results["compute_s"])
    assert f"read {n_runs} finished run(s) from an earlier one" in (out / "report.md").read_text()
    assert np.allclose(
        [again["table1"][s]["cmaes"] for s in TABLE_SCENARIOS],
        [results["table1"][s]["cmaes"] for s in TABLE_SCENARIOS],
    )


def test_reproduce_rejects_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["reproduce", "--budget", "huge", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "budget" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
    assert main(["reproduce", "--backend", "slurm", "--out", str(tmp_path / "y")]) == 2
