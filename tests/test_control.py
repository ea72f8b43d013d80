"""Controllers, the open-loop optimisers and the ``optimize`` / ``evaluate`` commands."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from headway.cli.app import app as headway_app
from headway.control.controllers import (
    ConstantController,
    Controller,
    MaximumController,
    MinimumController,
    ScheduleController,
    UniformController,
)
from headway.control.evaluation import (
    evaluate_controllers,
    evaluate_schedules,
    expand_decisions,
    improvement_pct,
    simulate,
)
from headway.control.optimize import (
    ConstantOptimizer,
    HistoryRecord,
    OptimizeResult,
    ScheduleOptimizer,
)
from headway.core.arrays.params import Params, make_params
from headway.core.scenarios.parse import load_scenario
from headway.core.simulation.dynamics import initial_state, rollout
from headway.core.simulation.schedule import read_schedule_csv, schedule_to_csv
from headway.rl.policy import LearnedController
from headway.rl.specs import controller_from_spec

JSON_KEYS = {"controller", "ttt_veh_h", "density_sum", "improvement_vs_uniform_pct",
             "improvement_vs_minimum_pct", "label", "baseline", "clipped_links"}


@pytest.fixture(scope="module")
def braess() -> Params:
    return make_params(load_scenario("braess-paper"))


@pytest.fixture(scope="module")
def braess8() -> Params:
    return make_params(load_scenario("braess8-paper"))


@pytest.fixture(scope="module")
def short_braess() -> Params:
    """braess-paper cut to 95 steps: the last decision (of 10) holds only 5 steps."""
    sc = load_scenario("braess-paper")
    from dataclasses import replace

    return make_params(sc.with_changes(simulation=replace(sc.simulation, horizon_steps=95)))


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    return headway_app


def _state(params: Params, batch: int = 3):
    return initial_state(params, batch)


# ------------------------------------------------------------------------- controllers


def test_fixed_controllers_give_what_they_claim(braess: Params) -> None:
    net = braess.network
    L = net.num_links
    cases = {
        UniformController(): net.link_human_headway_m,
        MinimumController(): net.link_av_headway_min_m,
        MaximumController(): net.link_av_headway_max_m,
        ConstantController(2.5): np.full(L, 2.5),
        ConstantController([1.0, 2.0, 3.0, 4.0, 5.0]): np.arange(1.0, 6.0),
    }
    for ctrl, want in cases.items():
        assert isinstance(ctrl, Controller)
        ctrl.reset(braess, 3)
        for k in (0, 7, braess.horizon_steps - 1):
            h = ctrl(_state(braess), k)
            assert h.shape == (3, L) and h.dtype == float and h.flags.c_contiguous
            np.testing.assert_array_equal(h, np.broadcast_to(want, (3, L)))
        # The dynamics applies exactly that (all links of braess-paper are controllable and
        # the values are inside [1, 10] m).
        r = simulate(ctrl, braess, batch_size=2, record_cells=False)
        np.testing.assert_array_equal(r.headway_m, np.broadcast_to(want, r.headway_m.shape))


def test_constant_out_of_bounds_is_clipped_by_the_dynamics(braess: Params) -> None:
    r = simulate(ConstantController(0.2), braess, record_cells=False)
    np.testing.assert_array_equal(r.headway_m, braess.network.link_av_headway_min_m[None, None]
                                  * np.ones_like(r.headway_m))
    assert r.summary().ttt_veh_h == rollout(braess, braess.network.link_av_headway_min_m,
                                            record_cells=False).summary().ttt_veh_h


def test_schedule_controller_array_and_csv(braess: Params, tmp_path: Path) -> None:
    T, L = braess.horizon_steps, braess.network.num_links
    rng = np.random.default_rng(1)
    sched = rng.uniform(1.0, 10.0, size=(T, L))
    arr = ScheduleController(sched)
    arr.reset(braess, 2)
    for k in (0, 1, 99, T - 1):
        np.testing.assert_array_equal(arr.headway_m(_state(braess, 2), k), np.stack([sched[k]] * 2))
    np.testing.assert_array_equal(arr.headway_m(_state(braess, 2), T + 5)[0], sched[-1])
    path = tmp_path / "s.csv"
    path.write_text(schedule_to_csv(sched, braess), encoding="utf-8")
    from_csv = controller_from_spec(str(path), braess)
    assert isinstance(from_csv, ScheduleController)
    a = simulate(arr, braess, record_cells=False).summary()
    b = simulate(from_csv, braess, record_cells=False).summary()
    c = rollout(braess, sched, record_cells=False).summary()
    assert a == b == c


def test_controller_needs_reset_and_validates(braess: Params) -> None:
    with pytest.raises(RuntimeError, match="reset"):
        MinimumController().headway_m(_state(braess), 0)
    with pytest.raises(ValueError, match="5 links"):
        ConstantController([1.0, 2.0]).reset(braess)
    with pytest.raises(ValueError, match="positive"):
        ConstantController(-1.0)
    with pytest.raises(ValueError, match="shape"):
        ScheduleController(np.ones((10, 5))).reset(braess)
    with pytest.raises(ValueError, match="batch_size"):
        UniformController().reset(braess, 0)


def test_controller_from_spec(braess: Params, tmp_path: Path) -> None:
    assert isinstance(controller_from_spec("uniform", braess), UniformController)
    assert isinstance(controller_from_spec("MINIMUM"), MinimumController)
    assert isinstance(controller_from_spec("max"), MaximumController)
    c = controller_from_spec("constant:2.5", braess)
    assert isinstance(c, ConstantController) and c.name == "constant:2.5"
    np.testing.assert_array_equal(c.row_m_, np.full(5, 2.5))
    c = controller_from_spec("4", braess)
    np.testing.assert_array_equal(c.row_m_, np.full(5, 4.0))
    c = controller_from_spec("constant:1,2,3,4,5", braess)
    np.testing.assert_array_equal(c.row_m_, [1, 2, 3, 4, 5])
    for bad, match in [("nonsense", "expected"), ("constant:x", "numbers"),
                       ("constant:1,2", "5 links"), (str(tmp_path / "no.csv"), "not found"),
                       (str(tmp_path / "no.zip"), "not found"), ("", "spec"), ("-2", "positive")]:
        with pytest.raises(ValueError, match=match):
            controller_from_spec(bad, braess)
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("step,link,av_headway_m\n0,nolink,2\n", encoding="utf-8")
    with pytest.raises(ValueError, match="unknown link"):
        controller_from_spec(str(bad_csv), braess)


# ------------------------------------------------------------------------- schedules


def test_expand_decisions_holds_each_decision(short_braess: Params) -> None:
    p = short_braess
    D = p.num_decisions
    assert D == 10
    dec = np.arange(D * 5, dtype=float).reshape(D, 5)
    s = expand_decisions(dec, p)
    assert s.shape == (95, 5)
    for k in range(95):
        np.testing.assert_array_equal(s[k], dec[k // 10])
    with pytest.raises(ValueError, match="decisions"):
        expand_decisions(dec[:-1], p)


def test_evaluate_schedules_matches_rollout_summary(braess: Params) -> None:
    rng = np.random.default_rng(2)
    scheds = rng.uniform(1.0, 10.0, size=(4, braess.horizon_steps, 5))
    ttt, dsum = evaluate_schedules(braess, scheds)
    for i in range(4):
        s = rollout(braess, scheds[i], record_cells=False).summary()
        assert ttt[i] == s.ttt_veh_h and dsum[i] == s.density_sum
    ttt_c, _ = evaluate_schedules(braess, np.array([np.full(5, 3.0)]))
    assert ttt_c[0] == rollout(braess, np.full(5, 3.0)).summary().ttt_veh_h


# ------------------------------------------------------------------------- optimisers


def test_best_constant_beats_both_baselines_on_braess_paper(braess: Params) -> None:
    res = ConstantOptimizer(budget=80, seed=0).optimize(braess)
    net = braess.network
    (ttt_u, ttt_m), _ = evaluate_schedules(
        braess, np.stack([net.link_human_headway_m, net.link_av_headway_min_m]))
    assert res.value <= ttt_u and res.value <= ttt_m
    assert res.start_value == ttt_u
    assert res.evaluations <= 80 and res.method == "constant"
    np.testing.assert_array_equal(res.schedule_m, np.broadcast_to(res.constant_m, (200, 5)))
    assert rollout(braess, res.constant_m).summary().ttt_veh_h == res.ttt_veh_h
    best = [h.best_value for h in res.history]
    assert best == sorted(best, reverse=True)


def test_a_short_coordinate_sweep_still_tries_every_link(braess8: Params,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """With the budget for 3 of the 9 other grid values per link, every link gets 3 trials
    spread over its range, instead of the first links getting all 9 and the last none."""
    import headway.control.optimize as opt_module

    seen: list[np.ndarray] = []
    evaluate = opt_module._Search.evaluate

    def spy(self: opt_module._Search, z: np.ndarray, stage: str) -> np.ndarray:
        if stage == "coordinate":
            seen.append(np.array(z))
        return evaluate(self, z, stage)

    monkeypatch.setattr(opt_module._Search, "evaluate", spy)
    n = braess8.network.num_links
    ConstantOptimizer(budget=13 + 3 * n, seed=0).optimize(braess8)
    first = seen[0]
    assert first.shape == (3 * n, n)
    start = np.full(n, -1.0)  # the minimum headway wins the grid on braess8-paper
    changed = np.flatnonzero(first != start[None, :]) % n
    assert sorted(np.bincount(changed, minlength=n)) == [3] * n
    grid = np.linspace(-1.0, 1.0, 10)
    np.testing.assert_array_equal(opt_module._sweep_values(grid, -1.0, 3), grid[[1, 5, 9]])
    np.testing.assert_array_equal(opt_module._sweep_values(grid, -1.0, 20), grid[1:])


@pytest.fixture(scope="module")
def cma_result(braess8: Params) -> OptimizeResult:
    opt = ScheduleOptimizer(budget=160, popsize=16, constant_budget=40, seed=3)
    return opt.optimize(braess8)


def test_cma_never_worse_than_start_and_resimulates(braess8: Params,
                                                   cma_result: OptimizeResult) -> None:
    r = cma_result
    assert r.method == "cma-es" and r.evaluations == 160
    assert r.initial is not None and r.start_value == r.initial.value
    assert r.value <= r.start_value
    best = [h.best_value for h in r.history]
    assert best == sorted(best, reverse=True) and best[-1] == r.value
    lo, hi = braess8.network.link_av_headway_min_m, braess8.network.link_av_headway_max_m
    assert np.all(r.schedule_m >= lo) and np.all(r.schedule_m <= hi)
    # One value per decision, held for control_interval_steps.
    np.testing.assert_array_equal(r.schedule_m, expand_decisions(r.decisions_m, braess8))
    # The reported TTT is what rollout gives for the schedule (bit-for-bit).
    s = rollout(braess8, r.schedule_m).summary()
    assert s.ttt_veh_h == r.ttt_veh_h and s.density_sum == r.density_sum


def test_cma_schedule_csv_round_trip(braess8: Params, cma_result: OptimizeResult,
                                     tmp_path: Path) -> None:
    path = tmp_path / "schedule.csv"
    path.write_text(schedule_to_csv(cma_result.schedule_m, braess8), encoding="utf-8")
    back = read_schedule_csv(path, braess8)
    np.testing.assert_array_equal(back, cma_result.schedule_m)


def test_cma_is_seeded_and_leaves_global_rng_alone(braess: Params) -> None:
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    kw = dict(budget=40, popsize=8, seed=5)
    start = np.full(5, 3.0)
    a = ScheduleOptimizer(**kw).optimize(braess, initial_m=start)
    b = ScheduleOptimizer(**kw).optimize(braess, initial_m=start)
    np.testing.assert_array_equal(a.decisions_m, b.decisions_m)
    assert a.value == b.value and a.value <= a.start_value
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_density_sum_objective(braess: Params) -> None:
    r = ScheduleOptimizer(budget=20, popsize=8, objective="density_sum",
                             constant_budget=13).optimize(braess)
    assert r.value == r.density_sum and r.value <= r.start_value


def test_interrupt_keeps_best_so_far(braess: Params) -> None:
    calls = []

    def stop_after_three(rec: HistoryRecord) -> None:
        calls.append(rec)
        if len(calls) == 3:
            raise KeyboardInterrupt

    r = ScheduleOptimizer(budget=500, popsize=8).optimize(
        braess, initial_m=np.full(5, 3.0), progress=stop_after_three)
    assert r.interrupted and r.evaluations == 1 + 8 + 8
    assert rollout(braess, r.schedule_m).summary().ttt_veh_h == r.ttt_veh_h


def test_optimiser_arguments_are_validated() -> None:
    for kw in (dict(budget=0), dict(objective="speed"), dict(popsize=1), dict(sigma0=0.0),
               dict(seed=-1), dict(constant_budget=2)):
        with pytest.raises(ValueError):
            ScheduleOptimizer(**kw)
    with pytest.raises(ValueError):
        ConstantOptimizer(budget=2)


# ------------------------------------------------------------------------- evaluation


def test_improvement_arithmetic() -> None:
    assert improvement_pct(90.0, 100.0) == pytest.approx(10.0)
    assert improvement_pct(110.0, 100.0) == pytest.approx(-10.0)
    assert math.isnan(improvement_pct(1.0, 0.0))


def test_evaluate_controllers_rows_and_json(braess: Params) -> None:
    specs = ["uniform", "minimum", "constant:5"]
    rows = evaluate_controllers(braess, [controller_from_spec(s, braess) for s in specs])
    u, m, c = rows
    assert [r.controller for r in rows] == ["uniform", "minimum", "constant:5"]
    assert u.improvement_vs_uniform_pct == 0.0 and m.improvement_vs_minimum_pct == 0.0
    for r in rows:
        assert r.improvement_vs_uniform_pct == pytest.approx(
            100 * (u.ttt_veh_h - r.ttt_veh_h) / u.ttt_veh_h)
        assert r.improvement_vs_minimum_pct == pytest.approx(
            100 * (m.ttt_veh_h - r.ttt_veh_h) / m.ttt_veh_h)
        assert set(r.as_json()) == JSON_KEYS
    s = rollout(braess, np.full(5, 5.0)).summary()
    assert c.ttt_veh_h == s.ttt_veh_h and c.density_sum == s.density_sum
    assert c.vehicles_left == pytest.approx(s.vehicles_in_network + s.vehicles_queued)


# ------------------------------------------------------------------------- CLI


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--sigma", "5", "--sigma must be in (0, 2], got 5.0"),
    ("--popsize", "1", "--popsize must be an integer >= 2, got 1"),
    ("--objective", "speed", "--objective must be one of ttt, density_sum, got 'speed'"),
    ("--constant-budget", "2", "--constant-budget must be an integer >= 3, got 2"),
])
def test_cli_optimize_names_the_option_the_optimiser_refuses(
        app: typer.Typer, tmp_path: Path, option: str, value: str, message: str) -> None:
    """The optimiser checks its settings; the command reports its error with the option's
    name, before it simulates or writes anything."""
    out = tmp_path / "opt"
    res = CliRunner().invoke(app, ["optimize", "braess-paper", option, value, "--out", str(out)])
    assert res.exit_code == 2
    assert message in res.output
    assert not out.exists()


def test_cli_optimize_writes_files(app: typer.Typer, tmp_path: Path, braess: Params) -> None:
    out = tmp_path / "opt"
    res = CliRunner().invoke(app, ["optimize", "braess-paper", "--budget", "30",
                                   "--constant-budget", "20", "--popsize", "8", "--out", str(out),
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    for key in ("best_ttt_veh_h", "uniform_ttt_veh_h", "minimum_ttt_veh_h",
                "improvement_vs_uniform_pct", "improvement_vs_minimum_pct", "evaluations",
                "seconds", "seed"):
        assert key in doc, key
    assert doc["search_evaluations"] == 30 and doc["seed"] == 0
    # One meaning in every record: the whole run's evaluations and seconds (control/reports.py)
    assert doc["evaluations"] == 30 + doc["constant_evaluations"]
    assert doc["seconds"] == pytest.approx(doc["search_seconds"] + doc["constant_seconds"])
    assert doc["best_ttt_veh_h"] <= doc["uniform_ttt_veh_h"]
    assert doc["best_ttt_veh_h"] <= doc["minimum_ttt_veh_h"]
    assert doc["improvement_vs_uniform_pct"] == pytest.approx(
        100 * (doc["uniform_ttt_veh_h"] - doc["best_ttt_veh_h"]) / doc["uniform_ttt_veh_h"])
    assert json.loads((out / "optimize.json").read_text()) == doc
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    sched = read_schedule_csv(out / "schedule.csv", braess)
    assert rollout(braess, sched).summary().ttt_veh_h == doc["best_ttt_veh_h"]
    # evaluate accepts the written schedule.
    res = CliRunner().invoke(app, ["evaluate", "braess-paper", "-c", "uniform",
                                   "-c", str(out / "schedule.csv"), "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert rows[1]["ttt_veh_h"] == doc["best_ttt_veh_h"]


def test_cli_evaluate_table_and_json(app: typer.Typer) -> None:
    res = CliRunner().invoke(app, ["evaluate", "two-route", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [r["controller"] for r in rows] == ["uniform", "minimum"]
    assert [r["baseline"] for r in rows] == [True, True]
    assert all(set(r) == JSON_KEYS for r in rows)
    res = CliRunner().invoke(app, ["evaluate", "two-route", "-c", "uniform", "-c", "3"])
    assert res.exit_code == 0, res.output
    assert "TTT [veh·h]" in res.stdout and "vehicles left" in res.stdout
    assert "uniform" in res.stdout and "3" in res.stdout


@pytest.mark.parametrize("args", [
    ["evaluate", "no-such-scenario"],
    ["evaluate", "braess-paper", "-c", "bogus"],
    ["evaluate", "braess-paper", "-c", "constant:1,2"],
    ["optimize", "braess-paper", "--budget", "0"],
    ["optimize", "braess-paper", "--objective", "speed"],
    ["optimize", "no-such-scenario"],
])
def test_cli_bad_input_is_one_error_line(app: typer.Typer, args: list[str]) -> None:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert "Traceback" not in res.output and res.stdout == ""


def test_cli_optimize_out_is_a_file(app: typer.Typer, tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    res = CliRunner().invoke(app, ["optimize", "two-route", "--out", str(f)])
    assert res.exit_code == 2 and res.stderr.startswith("error: ")


# ------------------------------------------------------------------------- learned


def test_a_run_folder_as_controller_is_its_best_model(tmp_path: Path) -> None:
    """``-c DIR`` takes the run's best_model.zip (what load_policy and reproduce take), and
    names it in the row label; a folder without one (training not yet evaluated) gives its
    model.zip."""
    sb3 = pytest.importorskip("stable_baselines3")
    from headway.envs.gym_env import HeadwayEnv

    env = HeadwayEnv("two-route")
    for seed, name in ((0, "model.zip"), (1, "best_model.zip")):
        sb3.PPO("MlpPolicy", env, n_steps=32, batch_size=32, seed=seed,
                device="cpu").save(tmp_path / name)
    (tmp_path / "config.json").write_text(json.dumps({"algo": "ppo", "env": {}}))
    p = env.params

    def ttt(spec: str) -> float:
        return simulate(controller_from_spec(spec, p), p).summary().ttt_veh_h

    last, best = ttt(str(tmp_path / "model.zip")), ttt(str(tmp_path / "best_model.zip"))
    assert last != best  # the two policies differ, so the test below tells them apart
    ctrl = controller_from_spec(str(tmp_path), p)
    assert isinstance(ctrl, LearnedController) and ctrl.model_path.name == "best_model.zip"
    assert ctrl.name == f"{tmp_path} (best_model.zip)"
    assert ttt(str(tmp_path)) == best
    (tmp_path / "best_model.zip").unlink()
    assert ttt(str(tmp_path)) == last
    assert controller_from_spec(str(tmp_path), p).name.endswith("(model.zip)")


def test_learned_controller_matches_the_env(tmp_path: Path) -> None:
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from headway.envs.config import EnvConfig
    from headway.envs.gym_env import HeadwayEnv
    from headway.envs.spaces import action_to_headway, observe

    env = HeadwayEnv("two-route")
    model = sb3.PPO("MlpPolicy", env, n_steps=32, batch_size=32, seed=0, device="cpu")
    model.save(tmp_path / "model.zip")
    (tmp_path / "config.json").write_text(json.dumps({"algo": "ppo", "env": {}}))
    p = env.params
    # The env's episode TTT and the controller's must agree.
    obs, _ = env.reset()
    done = False
    while not done:
        a, _ = model.predict(obs, deterministic=True)
        obs, _, done, _, info = env.step(a)
    ctrl = controller_from_spec(str(tmp_path / "model.zip"), p)
    assert isinstance(ctrl, LearnedController) and ctrl.algorithm_ == "PPO"
    r = simulate(ctrl, p)
    assert r.summary().ttt_veh_h == pytest.approx(info["ttt_veh_h"], rel=1e-12)
    # Held between decisions.
    ci = p.control_interval_steps
    for k in range(p.horizon_steps):
        np.testing.assert_array_equal(r.headway_m[k], r.headway_m[k - k % ci])
    # With VecNormalize statistics beside the model, observations are normalised first.
    vn = VecNormalize(DummyVecEnv([lambda: HeadwayEnv("two-route")]), norm_reward=False)
    vn.obs_rms.mean = np.full(vn.observation_space.shape, 0.3)
    vn.obs_rms.var = np.full(vn.observation_space.shape, 4.0)
    vn.save(str(tmp_path / "vecnormalize.pkl"))
    ctrl = LearnedController(tmp_path)
    ctrl.reset(p, 1)
    s0 = initial_state(p, 1)
    o = observe(s0, p, EnvConfig())
    o_n = np.clip((o - 0.3) / np.sqrt(4.0 + vn.epsilon), -vn.clip_obs, vn.clip_obs)
    want = action_to_headway(model.predict(o_n.astype(np.float32), deterministic=True)[0], p,
                             EnvConfig())
    np.testing.assert_allclose(ctrl.headway_m(s0, 0), want, rtol=1e-6)
    # A model for another scenario is refused.
    with pytest.raises(ValueError, match="observations"):
        controller_from_spec(str(tmp_path / "model.zip"), load_scenario("braess-paper"))


def test_constant_controllers_run_open_loop_with_the_step_by_step_result() -> None:
    """simulate() runs a constant controller as one open-loop schedule: bit for bit the rollout
    that calls it at every step, and its clipping is still reported for the whole horizon."""
    import headway
    from headway.control.clipping import ClipMonitor
    from headway.control.controllers import ConstantController, MinimumController
    from headway.control.evaluation import simulate
    from headway.core.simulation.dynamics import rollout

    p = headway.make_params(headway.load_scenario("braess-highway"))
    for ctrl in (MinimumController(), ConstantController({"0": 5.0})):
        fast = simulate(ctrl, p, batch_size=2)
        ctrl.reset(p, 2)
        slow = rollout(p, ctrl.headway_m, state=headway.initial_state(p, 2))
        for field in ("ttt_veh_s", "cell_av_veh", "path_share", "link_stuck_s", "headway_m"):
            assert np.array_equal(getattr(fast, field), getattr(slow, field)), field
    monitor = ClipMonitor(ConstantController({"0": 5.0}))
    simulate(monitor, p)
    report = monitor.report()
    assert report.links_clipped == ("0",)
    assert report.steps_clipped == report.steps == p.horizon_steps
