"""Network-scale control: per-link agents (PettingZoo env, shared-policy VecEnv), the shared
policy's training and transfer, the feedback and best-global baselines, their errors.

Runs are tiny; quality is the benchmark's job (benchmarks/bench_control.py).
"""

from __future__ import annotations

import copy
import json
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import minimal_scenario_dict, to_toml

from headway.control.best_global import GlobalHeadwayOptimizer, search_1d
from headway.control.controllers import ConstantController, FeedbackController
from headway.control.evaluation import baselines, evaluate_schedules, simulate
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.simulation.dynamics import initial_state, rollout
from headway.core.simulation.series import link_vehicles
from headway.envs.agents import AGENT_FEATURES, N_AGENT_FEATURES, AgentBatch, agent_layout
from headway.envs.batch import HeadwayBatch
from headway.envs.config import EnvConfig
from headway.rl.specs import controller_from_spec

BUILTINS = ("braess-paper", "braess8-paper", "braess-highway")


def _cli(args: list[str]) -> Any:
    from typer.testing import CliRunner

    from headway.cli.app import app

    return CliRunner().invoke(app, args)


def _one_error_line(res: Any, message: str) -> None:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert "Traceback" not in res.output


def _write(doc: dict[str, Any], path: Path) -> Path:
    path.write_text(to_toml(doc), encoding="utf-8")
    return path


# ------------------------------------------------------------------------------ link state


def test_link_vehicles_sums_each_links_cells_per_class() -> None:
    """Initial state: the scenario's link totals; after a step the links hold every vehicle
    in the network; bit-identical whatever the batch size."""
    for name in BUILTINS:
        sc = load_scenario(name)
        p = make_params(sc)
        veh = link_vehicles(initial_state(p, 3), p)
        assert veh.shape == (3, 2, p.network.num_links)
        want = np.array([[lk.initial_av for lk in sc.links], [lk.initial_human for lk in sc.links]])
        np.testing.assert_allclose(veh[1], want, rtol=1e-12)
        r = rollout(p, p.network.link_av_headway_min_m, record_cells=False)
        end = r.final_state
        np.testing.assert_allclose(link_vehicles(end, p).sum(axis=(1, 2)),
                                   end.vehicles_in_network(), rtol=1e-12)
        both = link_vehicles(initial_state(p, 2, vehicles_scale=np.array([1.0, 0.5])), p)
        np.testing.assert_array_equal(both[1], link_vehicles(
            initial_state(p, 1, vehicles_scale=0.5), p)[0])


# ------------------------------------------------------------------------------ environments


@pytest.mark.parametrize("name", BUILTINS)
@pytest.mark.parametrize("reward", ["global", "local"])
def test_parallel_env_passes_the_pettingzoo_api_test(name: str, reward: str) -> None:
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test

    import headway

    env = headway.make_parallel_env(name, reward=reward, demand_scale_range=(0.8, 1.2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=100)
    p = env.params
    assert env.possible_agents == [f"link_{i}" for i in p.network.link_ids]
    for a in env.possible_agents:
        assert env.observation_space(a).shape == (N_AGENT_FEATURES,)
        assert env.action_space(a).shape == (1,)
    assert env.state_space.shape == (2 * p.network.num_links + 1 + p.network.num_ods,)


def test_agent_observation_entries_on_braess_paper() -> None:
    """At the start of braess-paper (human headway 3 m in [1, 10] m, no demand yet), entry by
    entry from the link totals and paper eq. 1 with every vehicle at the human headway."""
    sc = load_scenario("braess-paper")
    p = make_params(sc)
    net = p.network
    batch = AgentBatch(p, EnvConfig(), 1)
    obs, _ = batch.reset([0], [np.random.default_rng(0)])
    assert obs.shape == (1, 5, N_AGENT_FEATURES) == (1, 5, len(AGENT_FEATURES))
    av = np.array([lk.initial_av for lk in sc.links]) / net.link_length_m
    hu = np.array([lk.initial_human for lk in sc.links]) / net.link_length_m
    crit = net.link_lanes / 3.0  # eq. 1 at the human headway [veh/m]
    dens = av + hu
    q = dens / (dens + crit)
    o = obs[0].astype(float)
    np.testing.assert_allclose(o[:, 0], av / (dens + crit), rtol=1e-6)
    np.testing.assert_allclose(o[:, 1], hu / (dens + crit), rtol=1e-6)
    np.testing.assert_allclose(o[:, 2], 0.5, rtol=1e-6)  # the human headway: no capacity gain
    np.testing.assert_allclose(o[:, 3], (3.0 - 1.0) / 9.0, rtol=1e-6)
    for a in range(5):
        up = [j for j in range(5) if net.link_to[j] == net.link_from[a]]
        down = [j for j in range(5) if net.link_from[j] == net.link_to[a]]
        for base, side in ((4, up), (9, down)):
            want = ([np.mean(q[side]), np.max(q[side]), 0.5, 0.5,
                     np.mean(dens[side] > crit[side])] if side else [0.0] * 5)
            np.testing.assert_allclose(o[a, base:base + 5], want, rtol=1e-6, err_msg=str(a))
    np.testing.assert_allclose(o[:, 14], 1.0)
    np.testing.assert_allclose(o[:, 15], p.demand_vps[0].sum() / p.demand_vps.sum(axis=1).max())


def _reset_obs(doc: dict[str, Any]) -> np.ndarray:
    p = make_params(parse_scenario(doc))
    obs, _ = AgentBatch(p, EnvConfig(), 1).reset([0], [np.random.default_rng(0)])
    return obs[0].astype(float)


def test_agent_observation_does_not_depend_on_jam_density_or_node_degree() -> None:
    """The observation of a link is a function of its and its neighbours' congestion, not of
    network-specific scales: the same vehicles per metre and critical density give the same
    entries whatever the jam density (which set the scale of the old density-over-jam entries,
    so that a policy trained on one network misread another's), and an extra upstream link in
    the same state as the existing one changes no entry (the old count ``n / (n + 1)`` did)."""
    doc = minimal_scenario_dict()
    for lk, veh in zip(doc["links"], (300.0, 120.0, 200.0), strict=True):
        lk["initial_av"], lk["initial_human"] = 0.4 * veh, 0.6 * veh
    base = _reset_obs(doc)
    assert 0.0 < base[:, 0].max() < base[:, 0].sum() and base[:, 4].max() > 0.0
    jam = copy.deepcopy(doc)
    jam["defaults"]["jam_density_vpm_per_lane"] *= 2.0
    np.testing.assert_allclose(_reset_obs(jam), base, rtol=1e-6, atol=1e-7)

    more = copy.deepcopy(doc)
    more["nodes"].append({"id": "D"})
    twin = {**copy.deepcopy(doc["links"][0]), "id": "db", "from": "D"}  # a copy of ab into B
    more["links"].append(twin)
    more["links"].append({"id": "ad", "from": "A", "to": "D", "length_m": 10.0, "lanes": 2})
    obs = _reset_obs(more)
    # agent 1 is bc (upstream: ab, and now db in the state of ab); its own entries and its
    # upstream summary are unchanged
    np.testing.assert_allclose(obs[1, :9], base[1, :9], rtol=1e-6, atol=1e-7)


def test_rewards_global_and_local_under_the_uniform_headway() -> None:
    """Global: every agent gets the single-agent reward. Local: scaled so that a uniform-headway
    episode returns -n_decisions on average over the agents (c_local is computed by its own
    loop, the episode through the batch)."""
    p = make_params(load_scenario("braess8-paper"))
    uniform = np.full((1, 8), -1.0 + 2.0 * (3.0 - 1.0) / 9.0)  # the human headway, 3 m
    single = HeadwayBatch(p, EnvConfig(), 1)
    single.reset([0], [np.random.default_rng(0)])
    glob = AgentBatch(p, EnvConfig(), 1)
    loc = AgentBatch(p, EnvConfig(agent_reward="local"), 1)
    for b in (glob, loc):
        b.reset([0], [np.random.default_rng(0)])
    ret_local = np.zeros(8)
    for _ in range(p.num_decisions):
        _, r1, t1, _ = single.step(uniform)
        _, rg, _, _ = glob.step(uniform)
        _, rl, tl, _ = loc.step(uniform)
        np.testing.assert_array_equal(rg[0], np.full(8, r1[0]))
        ret_local += rl[0]
        assert t1[0] == tl[0]
    assert t1[0]
    assert ret_local.mean() == pytest.approx(-p.num_decisions, rel=1e-9)
    assert np.ptp(ret_local) > 0  # agents on busier neighbourhoods get lower local returns


def test_agent_vec_env_rows_are_agents_of_episodes_with_auto_reset() -> None:
    """Row e*A + a is agent a of episode e: the same as a PettingZoo env of that episode, step
    for step, through an auto-reset (terminal observation kept)."""
    pytest.importorskip("stable_baselines3")
    import headway
    from headway.envs.vec_env import AgentVecEnv

    opts = {"demand_scale_range": (0.7, 1.3)}
    venv = AgentVecEnv("braess-paper", 2, **opts)
    venv.seed(10)
    obs = venv.reset()
    A = venv.n_agents
    assert venv.num_envs == 2 * A and obs.shape == (2 * A, N_AGENT_FEATURES)
    envs = [headway.make_parallel_env("braess-paper", **opts) for _ in range(2)]
    per = [env.reset(seed=10 + e * A)[0] for e, env in enumerate(envs)]
    rng = np.random.default_rng(1)
    for k in range(p_decisions := envs[0].params.num_decisions):
        for e in range(2):
            np.testing.assert_array_equal(obs[e * A:(e + 1) * A],
                                          np.stack([per[e][a] for a in envs[e].possible_agents]))
        act = rng.uniform(-1, 1, size=(2 * A, 1)).astype(np.float32)
        obs, rew, dones, infos = venv.step(act)
        outs = [env.step({a: act[e * A + i] for i, a in enumerate(env.possible_agents)})
                for e, env in enumerate(envs)]
        for e, (o, r, term, _, _) in enumerate(outs):
            np.testing.assert_allclose(rew[e * A:(e + 1) * A], list(r.values()), rtol=1e-6)
            assert all(dones[e * A:(e + 1) * A] == (k == p_decisions - 1)) and \
                all(term.values()) == (k == p_decisions - 1)
            if k == p_decisions - 1:
                np.testing.assert_array_equal(infos[e * A]["terminal_observation"],
                                              o[envs[e].possible_agents[0]])
                assert infos[e * A + 1]["link"] == "1" and not infos[e * A]["TimeLimit.truncated"]
            per[e] = o
    assert not np.array_equal(obs[:A], per[0][envs[0].possible_agents[0]])  # reset happened


# ------------------------------------------------------------------------------ shared policy


@pytest.fixture(scope="module")
def shared_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny shared-policy run on braess-paper (2 episodes x 5 agents, 320 agent decisions)."""
    pytest.importorskip("stable_baselines3")
    from headway.rl.config import TrainConfig
    from headway.rl.presets import PPOHyperParams, TrainingPreset
    from headway.rl.run import train

    hp = PPOHyperParams(learning_rate=1e-3, n_steps=16, batch_size=32, n_epochs=2,
                        net_arch=(16, 16))
    cfg = TrainConfig(scenario="braess-paper", timesteps=320, eval_freq=0, seed=1,
                      training=TrainingPreset("ppo", "fast", 2, True, True, 320, hp),
                      policy="shared")
    out = tmp_path_factory.mktemp("shared") / "run"
    train(cfg, out, progress=False)
    return out


def test_shared_policy_files_and_transfer(shared_run: Path) -> None:
    """config.json records the kind and the per-agent observation size; the controller
    reproduces the training evaluation exactly; the same model.zip runs on networks of other
    sizes (CLI transfer)."""
    from headway.rl.policy import load_policy

    cfg = json.loads((shared_run / "config.json").read_text())
    assert cfg["policy"] == "shared" and cfg["observation_size"] == N_AGENT_FEATURES
    ev = json.loads((shared_run / "evaluation.json").read_text())
    pol = load_policy(shared_run, "last")
    assert pol.kind == "shared"
    p = make_params(load_scenario("braess-paper"))
    # Equal up to the order of the TTT sum (per interval in the env, per step in a rollout).
    assert rollout(p, pol.controller(p)).summary().ttt_veh_h == pytest.approx(
        ev["final"]["ttt_veh_h"], rel=1e-12)
    res = _cli(["evaluate", "braess8-paper", "-c", str(shared_run / "model.zip"), "--json"])
    assert res.exit_code == 0, res.output
    (ttt8,) = [r["ttt_veh_h"] for r in json.loads(res.stdout) if not r["baseline"]]
    p8 = make_params(load_scenario("braess8-paper"))
    assert ttt8 == rollout(p8, pol.controller(p8)).summary().ttt_veh_h
    assert np.isfinite(ttt8)
    res = _cli(["evaluate", "braess-highway", "-c", str(shared_run / "model.zip")])
    assert res.exit_code == 0, res.output


def test_cli_train_shared_writes_a_shared_run(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "cli"
    res = _cli(["train", "two-route", "--policy", "shared", "--reward", "local", "--timesteps",
                "64", "--n-envs", "2", "--eval-freq", "0", "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["policy"] == "shared" and cfg["env"]["agent_reward"] == "local"
    assert cfg["training"]["n_envs"] == 2


def test_bad_policies_and_scenarios_are_one_error_line(shared_run: Path, tmp_path: Path) -> None:
    # An unknown policy kind, on the command line and in a run folder.
    _one_error_line(_cli(["train", "braess-paper", "--policy", "swarm"]), "unknown --policy")
    bad = tmp_path / "bad"
    shutil.copytree(shared_run, bad, ignore=shutil.ignore_patterns("checkpoints"))
    cfg = json.loads((bad / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**cfg, "policy": "swarm"}))
    _one_error_line(_cli(["evaluate", "braess-paper", "-c", str(bad / "model.zip")]),
                    "unknown policy kind 'swarm'")
    # A shared policy of an older version, whose 16 entries meant other things.
    assert cfg["agent_features"] == list(AGENT_FEATURES)
    (bad / "config.json").write_text(json.dumps({k: v for k, v in cfg.items()
                                                 if k != "agent_features"}))
    _one_error_line(_cli(["evaluate", "braess-paper", "-c", str(bad / "model.zip")]),
                    "another version's agent observation")
    # A model whose observations have another size: a central braess-paper model (12 entries)
    # labelled shared, and a central model on another network.
    from headway.rl.config import TrainConfig
    from headway.rl.presets import PPOHyperParams, TrainingPreset
    from headway.rl.run import train

    hp = PPOHyperParams(n_steps=16, batch_size=16, n_epochs=1, net_arch=(8,))
    central = tmp_path / "central"
    train(TrainConfig(scenario="braess-paper", timesteps=32, eval_freq=0,
                      training=TrainingPreset("ppo", "fast", 2, False, False, 32, hp)),
          central, progress=False)
    _one_error_line(_cli(["evaluate", "braess8-paper", "-c", str(central / "model.zip")]),
                    "trained on another scenario")
    cfg = json.loads((central / "config.json").read_text())
    (central / "config.json").write_text(json.dumps({**cfg, "policy": "shared"}))
    _one_error_line(_cli(["evaluate", "braess-paper", "-c", str(central / "model.zip")]),
                    "observes 12 entries")
    # No controllable link: training (either kind), the baselines that need one, and a
    # shared model run on it.
    doc = minimal_scenario_dict()
    for lk in doc["links"]:
        lk["controllable"] = False
    path = _write(doc, tmp_path / "fixed.toml")
    for args in (["train", str(path)], ["train", str(path), "--policy", "shared"],
                 ["evaluate", str(path), "-c", str(shared_run / "model.zip")],
                 ["evaluate", str(path), "-c", "best-global"],
                 ["optimize", str(path)]):
        _one_error_line(_cli(args), "no controllable link")
    with pytest.raises(ValueError, match="no controllable link"):
        agent_layout(make_params(parse_scenario(doc, "fixed")), EnvConfig())
    _one_error_line(_cli(["train", "braess-paper", "--reward", "local"]), "--policy shared")


# ------------------------------------------------------------------------------ baselines


def _one_link(initial_veh: float) -> Any:
    """One link A->B, 1000 m, 2 lanes, jam 1 veh/m, human headway 4 m (n_c^h = 0.5 veh/m),
    AV headway in [2, 8] m, holding ``initial_veh`` vehicles (half AVs)."""
    doc = copy.deepcopy(minimal_scenario_dict())
    doc["nodes"] = [{"id": "A"}, {"id": "B"}]
    doc["links"] = [{"id": "ab", "from": "A", "to": "B", "length_m": 1000.0, "lanes": 2,
                     "initial_av": initial_veh / 2, "initial_human": initial_veh / 2}]
    doc["demand"][0]["destination"] = "B"
    return make_params(parse_scenario(doc, "one-link"))


@pytest.mark.parametrize("gain, threshold", [(1.0, 0.5), (0.5, 0.5), (2.0, 0.2), (0.0, 0.5)])
def test_feedback_rule_closed_form_on_one_link(gain: float, threshold: float) -> None:
    """beta = clip(beta_h - K (beta_h - beta_min)(r - r0)/(1 - r0), beta_min, beta_h) with
    r = density / (lanes / beta_h): from the human headway below r0 down to the minimum."""
    for r in (0.1, 0.5, 0.75, 1.0, 1.6):
        p = _one_link(r * 0.5 * 1000.0)
        ctrl = FeedbackController(gain, threshold)
        ctrl.reset(p, 1)
        got = ctrl.headway_m(initial_state(p, 1), 0)[0, 0]
        want = min(4.0, max(2.0, 4.0 - gain * 2.0 * (r - threshold) / (1.0 - threshold)))
        assert got == pytest.approx(want, abs=1e-12), (r, got, want)
    # Held between decisions: a step inside the interval keeps the last decision.
    ctrl = FeedbackController(gain, threshold)
    ctrl.reset(_one_link(0.0), 1)
    first = ctrl.headway_m(initial_state(_one_link(0.0), 1), 0)
    assert ctrl.headway_m(initial_state(_one_link(800.0), 1), 1)[0, 0] == first[0, 0] == 4.0
    with pytest.raises(ValueError, match="threshold"):
        FeedbackController(1.0, 1.0)
    spec = controller_from_spec("feedback:2,0.2")
    assert isinstance(spec, FeedbackController) and (spec.gain, spec.threshold) == (2.0, 0.2)


def test_search_1d_finds_the_minimum_of_a_known_function() -> None:
    for x0 in (1.0, 3.7, 9.2, 10.0):
        calls: list[int] = []

        def f(x: np.ndarray, x0: float = x0, calls: list[int] = calls) -> np.ndarray:
            calls.append(x.size)
            return (x - x0) ** 2 + 2.0

        x, fx, n = search_1d(f, 1.0, 10.0, 17, 3)
        assert abs(x - x0) <= 9.0 / 16 / 8 ** 3 + 1e-12 and fx == pytest.approx(2.0, abs=1e-5)
        assert n == sum(calls) == 17 * 4


def test_best_global_is_the_best_single_headway_on_braess_paradox() -> None:
    """braess-paradox's best single headway is inside the range (minimum and uniform are both
    worse); the search beats a 401-point grid and its TTT resimulates."""
    p = make_params(load_scenario("braess-paradox"))
    opt = GlobalHeadwayOptimizer()
    res = opt.optimize(p)
    net = p.network
    xs = np.linspace(1.0, 10.0, 401)
    dense, _ = evaluate_schedules(p, opt.rows_m(p, xs))
    assert res.ttt_veh_h <= dense.min() + 1e-6
    base = baselines(p)
    assert res.ttt_veh_h < min(base.uniform.ttt_veh_h, base.minimum.ttt_veh_h)
    assert 1.0 < res.common_headway_m < 10.0
    np.testing.assert_array_equal(res.constant_m, np.clip(res.common_headway_m,
                                                          net.link_av_headway_min_m,
                                                          net.link_av_headway_max_m))
    again = simulate(ConstantController(res.constant_m), p, record_cells=False).summary()
    assert again.ttt_veh_h == pytest.approx(res.ttt_veh_h, rel=1e-12)


def test_evaluate_runs_the_baselines_or_reads_them_from_optimize(tmp_path: Path) -> None:
    res = _cli(["evaluate", "braess-paradox", "-c", "best-global", "-c", "best-constant", "-c",
                "feedback", "--json"])
    assert res.exit_code == 0, res.output
    rows = {r["controller"].split(" ")[0]: r["ttt_veh_h"] for r in json.loads(res.stdout)
            if not r["baseline"]}
    assert set(rows) == {"best-global", "best-constant", "feedback"}
    assert rows["best-constant"] <= rows["best-global"] + 1e-9
    out = tmp_path / "opt"
    assert _cli(["optimize", "braess-paradox", "--budget", "40", "--out", str(out)]).exit_code == 0
    doc = json.loads((out / "optimize.json").read_text())
    assert doc["best_global_ttt_veh_h"] == pytest.approx(rows["best-global"], rel=1e-12)
    res = _cli(["evaluate", "braess-paradox", "-c", "best-global", "--from", str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)[-1]["ttt_veh_h"] == pytest.approx(rows["best-global"],
                                                                     rel=1e-12)
    _one_error_line(_cli(["evaluate", "braess-paper", "-c", "best-global", "--from", str(out)]),
                    "optimised for scenario 'braess-paradox'")
    _one_error_line(_cli(["evaluate", "braess-paper", "-c", "best-global", "--from",
                          str(tmp_path)]), "no best_global.csv")


def test_reproduce_kinds_and_headway_map(tmp_path: Path) -> None:
    from headway.experiments.execute import execute
    from headway.experiments.runner import RunSpec
    from headway.viz.maps import plot_headway_map

    p = make_params(load_scenario("braess8-paper"))
    fb = execute(RunSpec("feedback", "braess8-paper"), str(tmp_path))
    assert fb["ttt_veh_h"] == simulate(FeedbackController(), p).summary().ttt_veh_h
    bg = execute(RunSpec("best_global", "braess8-paper"), str(tmp_path))
    assert bg["ttt_veh_h"] == pytest.approx(bg["resimulated_ttt_veh_h"], rel=1e-12)
    path = tmp_path / "map.png"
    plot_headway_map(load_scenario("braess8-paper"), p, np.asarray(fb["headway_m"]), path,
                     panels=3)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_and_report_carry_the_new_baselines_and_the_shared_policy(tmp_path: Path) -> None:
    """Table 1 gets best-global and feedback runs; a budget's ``shared_scenarios`` get
    shared-policy runs (Table 1 only, not the sweeps), which the report tabulates and draws on
    the network map."""
    from dataclasses import replace

    from headway.experiments.budgets import BUDGETS, TABLE_SCENARIOS
    from headway.experiments.plan import plan
    from headway.experiments.report import build_report

    budget = replace(BUDGETS["smoke"], shared_scenarios=("braess-paper",))
    specs = plan(budget)
    for sc in TABLE_SCENARIOS:
        kinds = [s.kind for s in specs if s.scenario == sc and s.mu is None and s.av_share is None]
        assert kinds.count("best_global") == kinds.count("feedback") == 1
        assert kinds.count("train_shared") == (budget.seeds if sc == "braess-paper" else 0)
    assert all(s.mu is None and s.av_share is None for s in specs if s.kind == "train_shared")
    results = {}
    for s in specs:
        p = make_params(load_scenario(s.scenario))
        L, T = p.network.num_links, p.horizon_steps
        trace = {"density_ratio": np.zeros((L, 4)).tolist(),
                 "headway_m": np.full((T, L), 2.0).tolist()}
        r: dict[str, Any] = ({"uniform": {"ttt_veh_h": 100.0, **trace},
                              "minimum": {"ttt_veh_h": 99.0, **trace}}
                             if s.kind == "baselines" else {"ttt_veh_h": 90.0, **trace})
        results[s.run_id] = {"spec": s.as_dict(), **r}
    summary = build_report(budget, tmp_path, specs, results, "test", 1.0)
    assert summary["table1"]["braess-paper"]["shared_mean"] == 90.0
    assert summary["table1"]["braess8-paper"]["feedback"] == 90.0
    text = (tmp_path / "report.md").read_text()
    assert "shared per-link policy" in text and "best global" in text and "feedback" in text
    assert (tmp_path / "figures" / "headway-map-braess-paper.png").is_file()
    assert not (tmp_path / "figures" / "headway-map-braess8-paper.png").exists()


def test_shared_run_interrupted_and_resumed_is_the_uninterrupted_run(tmp_path: Path) -> None:
    """Exact resume holds for the shared policy too: the checkpoint carries the agents' held
    headways and link vehicles (the local reward's interval start) with the episodes."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from headway.rl.config import TrainConfig
    from headway.rl.presets import PPOHyperParams, TrainingPreset
    from headway.rl.run import train

    hp = PPOHyperParams(n_steps=8, batch_size=20, n_epochs=1, net_arch=(8,))
    cfg = TrainConfig(scenario="braess-paper", timesteps=240, eval_freq=80, seed=2,
                      checkpoint_freq=80, policy="shared",
                      env=EnvConfig(agent_reward="local", demand_scale_range=(0.8, 1.2)),
                      training=TrainingPreset("ppo", "fast", 2, True, True, 240, hp))
    train(cfg, tmp_path / "whole", progress=False)
    part = train(cfg, tmp_path / "split", progress=False, stop_at_timesteps=100)
    assert part.interrupted and part.timesteps_done == 80
    train(cfg, tmp_path / "split", resume=True, progress=False)
    w = [PPO.load(tmp_path / d / "model.zip", device="cpu").policy.state_dict()
         for d in ("whole", "split")]
    for k in w[0]:
        np.testing.assert_array_equal(w[0][k].numpy(), w[1][k].numpy(), err_msg=k)
    assert (tmp_path / "whole" / "eval.csv").read_text().splitlines()[1:] and [
        ln.split(",")[2] for ln in (tmp_path / "whole" / "eval.csv").read_text().splitlines()
    ] == [ln.split(",")[2] for ln in (tmp_path / "split" / "eval.csv").read_text().splitlines()]
