"""Days that differ (headway.core.arrays.days) and the honest evaluation on them: the variation off
is the nominal day bit for bit, a seed is a day, demand totals scale as configured, every
environment draws its days from its seed, bad values fail with clear messages, and a training run
chooses its best policy on validation days and reports held-out test days."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import headway
from headway.cli.app import app
from headway.control.evaluation import baselines, evaluate_on_days
from headway.core.arrays.days import Day, DayVariation, day_params
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario
from headway.core.simulation.dynamics import rollout
from headway.envs.batch import HeadwayBatch
from headway.envs.config import EnvConfig
from headway.envs.registration import ENV_IDS

#: braess-paper's demand is a triangle over [0, 100] s of a 200 s horizon: shifts of ±30 s
#: keep it inside.
BRAESS_DAYS = {"origin_scale": [0.8, 1.2], "peak_shift_s": [-30.0, 30.0]}


@pytest.fixture(scope="module")
def sioux():  # type: ignore[no-untyped-def]
    return make_params(load_scenario("siouxfalls"))


@pytest.fixture(scope="module")
def braess():  # type: ignore[no-untyped-def]
    return make_params(load_scenario("braess-paper"))


def _episode(env, seed: int) -> tuple[list[np.ndarray], list[float], dict]:  # type: ignore[no-untyped-def]
    obs, info = env.reset(seed=seed)
    seen, rewards = [obs], []
    rng = np.random.default_rng(7)
    done = False
    while not done:
        obs, r, done, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        seen.append(obs)
        rewards.append(r)
    return seen, rewards, info


def test_off_is_the_nominal_day_bit_for_bit(braess) -> None:  # type: ignore[no-untyped-def]
    # A variation that changes nothing goes through the day code path (its own Params, the
    # grouped advance and observation) and must give exactly the nominal episode.
    plain = headway.make_env("braess-paper")
    still = headway.make_env("braess-paper", days={"origin_scale": None, "peak_shift_s": None})
    a, b = _episode(plain, 5), _episode(still, 5)
    for x, y in zip(a[0], b[0], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[1] == b[1]
    assert a[2]["ttt_veh_h"] == b[2]["ttt_veh_h"]
    assert "peak_shift_s" not in a[2] and b[2]["peak_shift_s"] == 0.0
    # The default env config has no days, and the nominal day is what rollout simulates.
    assert EnvConfig().days is None
    heads = np.array([[1.0] * braess.network.num_links])
    env = headway.make_env("braess-paper")
    env.reset(seed=1)
    done = False
    lay = env.batch
    while not done:
        _, _, done, _, info = env.step(np.zeros(lay.n_actions))
    head = info["headway_m"][None]
    r = rollout(braess, np.broadcast_to(head, (braess.horizon_steps, 1, heads.shape[1])))
    assert r.summary().ttt_veh_h == info["ttt_veh_h"]
    nothing = day_params(braess, Day(np.ones(braess.network.num_ods), 0, 0.0))
    for name in ("demand_vps", "split_weight_veh", "od_table", "initial_vehicles"):
        np.testing.assert_array_equal(getattr(nothing, name), getattr(braess, name))


def test_same_seed_same_day_and_the_draw_order(sioux) -> None:  # type: ignore[no-untyped-def]
    v = DayVariation()
    (p1, d1), (p2, d2), (p3, d3) = v.seeded(sioux, [11, 11, 12])
    np.testing.assert_array_equal(p1.demand_vps, p2.demand_vps)
    assert d1.shift_steps == d2.shift_steps
    assert not np.array_equal(p1.demand_vps, p3.demand_vps)
    # The factors are drawn per origin in node order, then the shift.
    rng = np.random.default_rng(11)
    origins = np.unique(sioux.network.od_origin)
    factors = rng.uniform(0.8, 1.2, origins.size)
    shift = rng.uniform(-900, 900)
    assert d1.shift_steps == round(shift / sioux.dt_s)
    by_node = dict(zip(origins.tolist(), factors.tolist(), strict=True))
    np.testing.assert_array_equal(d1.od_factor, [by_node[o] for o in sioux.network.od_origin])


def test_demand_totals_scale_as_configured(sioux) -> None:  # type: ignore[no-untyped-def]
    T, dt = sioux.horizon_steps, sioux.dt_s
    nominal = sioux.demand_vps[:T].sum(axis=0) * dt  # (W,) vehicles over the horizon
    for seed in range(5):
        p, day = DayVariation().sample(sioux, np.random.default_rng(seed))
        total = p.demand_vps[:T].sum(axis=0) * dt
        np.testing.assert_allclose(total, day.od_factor * nominal, rtol=1e-12)
        assert np.all((day.od_factor >= 0.8) & (day.od_factor <= 1.2))
        for o in np.unique(sioux.network.od_origin):  # one factor per origin
            assert np.unique(day.od_factor[sioux.network.od_origin == o]).size == 1
        # The split weights follow the day's demand (make_params' rule).
        np.testing.assert_allclose(p.split_weight_veh - 1e-9,
                                   sioux.class_share_per_od * total, rtol=1e-12)
        assert p.nominal is sioux
    # Shift only: the same vehicles; a later day starts n steps later (siouxfalls' profile
    # is constant from t = 0), an earlier one keeps its vehicles in a shorter window.
    for shift in (600.0, -600.0):
        p, day = DayVariation(None, (shift, shift)).sample(sioux, np.random.default_rng(0))
        n = day.shift_steps
        assert n == round(shift / dt)
        np.testing.assert_allclose(p.demand_vps[:T].sum(axis=0) * dt, nominal, rtol=1e-12)
        first = np.flatnonzero(p.demand_vps.sum(axis=1) > 0)[0]
        assert first == max(n, 0)
    # Scale only: every row is the nominal one times its origin's factor.
    p, day = DayVariation((0.9, 1.1), None).sample(sioux, np.random.default_rng(3))
    np.testing.assert_allclose(p.demand_vps, sioux.demand_vps * day.od_factor, rtol=1e-12)


def test_a_day_is_simulated_with_its_demand(braess) -> None:  # type: ignore[no-untyped-def]
    p, _ = DayVariation((1.2, 1.2), None).sample(braess, np.random.default_rng(0))
    head = braess.network.link_human_headway_m
    r0, r1 = rollout(braess, head), rollout(p, head)
    assert r1.summary().ttt_veh_h > r0.summary().ttt_veh_h  # 20% more vehicles
    T = braess.horizon_steps
    assert p.demand_vps[:T].sum() == pytest.approx(1.2 * braess.demand_vps[:T].sum(), rel=1e-12)


def test_envs_draw_different_days_for_different_seeds() -> None:
    def day_of(info: dict) -> tuple[float, float]:
        return info["peak_shift_s"], info["demand_factor_mean"]

    env = headway.make_env("braess-paper", days=BRAESS_DAYS)
    _, i1 = env.reset(seed=1)
    _, i2 = env.reset(seed=2)
    _, i1b = env.reset(seed=1)
    assert day_of(i1) != day_of(i2) and day_of(i1) == day_of(i1b)
    # The vector env: member i seeded s + i, each its own day; the same as the gym env's.
    from headway.envs.vec_env import AgentVecEnv, HeadwayVecEnv

    vec = HeadwayVecEnv("braess-paper", 3, days=BRAESS_DAYS)
    vec.seed(1)
    vec.reset()
    days = [day_of(i) for i in vec.reset_infos]
    assert len(set(days)) == 3 and days[0] == day_of(i1) and days[1] == day_of(i2)
    # Its batched step with three days equals three single episodes.
    acts = np.random.default_rng(0).uniform(-1, 1, (3, vec.action_space.shape[0]))
    vec.step_async(acts)
    obs, rew, _, _ = vec.step_wait()
    for k in range(3):
        single = headway.make_env("braess-paper", days=BRAESS_DAYS)
        single.reset(seed=1 + k)
        o, r, *_ = single.step(acts[k])
        np.testing.assert_array_equal(o, obs[k])
        assert np.float32(r) == rew[k]
    agents = AgentVecEnv("braess-paper", 2, days=BRAESS_DAYS)
    agents.seed(1)
    agents.reset()
    A = agents.n_agents
    assert day_of(agents.reset_infos[0]) == day_of(i1)
    assert day_of(agents.reset_infos[A]) != day_of(agents.reset_infos[0])
    # PettingZoo: reset(seed) draws the day; its state() shows the day's demand.
    pz = headway.make_parallel_env("braess-paper", days=BRAESS_DAYS)
    _, infos1 = pz.reset(seed=1)
    _, infos2 = pz.reset(seed=2)
    first = next(iter(infos1.values()))
    assert day_of(first) == day_of(i1)
    assert day_of(next(iter(infos2.values()))) != day_of(first)
    assert EnvConfig.from_dict(json.loads(json.dumps(EnvConfig(days=BRAESS_DAYS).to_dict()))
                               ) == EnvConfig(days=BRAESS_DAYS)


def test_observed_demand_is_the_days_over_the_nominal_peak(braess) -> None:  # type: ignore[no-untyped-def]
    cfg = EnvConfig(days={"origin_scale": [1.2, 1.2], "peak_shift_s": None})
    batch = HeadwayBatch(braess, cfg, 1)
    batch.reset([0], [np.random.default_rng(0)])
    L = braess.network.num_links
    peak_step = int(np.argmax(braess.demand_vps[:, 0]))
    while int(batch.state.step[0]) < peak_step:  # type: ignore[union-attr]
        obs, *_ = batch.step(np.zeros((1, batch.n_actions)))
    t = int(batch.state.step[0])  # type: ignore[union-attr]
    want = 1.2 * braess.demand_vps[t, 0] / braess.demand_vps[:, 0].max()
    assert obs[0, 2 * L + 1] == pytest.approx(want, rel=1e-6)
    assert batch.n_obs == obs.shape[1]
    # The bound holds the largest day (1.2 here), so nothing is clipped at 1.
    assert float(headway.make_env("braess-paper", config=cfg).observation_space.high[-1]) \
        == pytest.approx(1.2)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"origin_scale": (1.2, 0.8)}, "origin_scale must be finite with low <= high"),
    ({"origin_scale": (0.0, 1.0)}, "origin_scale must be positive factors"),
    ({"origin_scale": "0.8,1.2"}, "origin_scale must be a pair"),
    ({"peak_shift_s": (float("nan"), 1.0)}, "peak_shift_s must be finite"),
    ({"peak_shift_s": (1.0,)}, "peak_shift_s must be a pair"),
])
def test_bad_days_fail_with_clear_messages(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DayVariation(**kwargs)


def test_bad_days_in_the_envs_and_the_cli(braess) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="unknown day options"):
        EnvConfig(days={"peak_shift": [0, 1]})
    with pytest.raises(ValueError, match="days must be a DayVariation"):
        EnvConfig(days=[0.8, 1.2])  # type: ignore[arg-type]
    # A shift that moves the whole demand out of the episode: at env construction.
    with pytest.raises(ValueError, match="out of the 200 s episode"):
        headway.make_env("braess-paper", days={})
    with pytest.raises(ValueError, match="nominal Params"):
        day_params(DayVariation().seeded(make_params(load_scenario("siouxfalls")), [0])[0][0],
                   Day(np.ones(1), 0, 0.0))
    runner = CliRunner()
    res = runner.invoke(app, ["evaluate", "braess-paper", "--days", "2",
                              "--origin-scale", "1.2,x"])
    assert res.exit_code == 2 and "--origin-scale must be LOW,HIGH" in res.output
    res = runner.invoke(app, ["evaluate", "braess-paper", "--days", "2",
                              "--origin-scale", "1.2,0.8"])
    assert res.exit_code == 2 and "origin_scale must be finite with low <= high" in res.output
    # train --days takes the defaults (±15 min): too long a shift for braess-paper's 200 s.
    res = runner.invoke(app, ["train", "braess-paper", "--days", "--timesteps", "32"])
    assert res.exit_code == 2 and "peak shift of -900 s moves the whole demand" in res.output


def test_evaluate_on_days_cli_and_library_agree(braess) -> None:  # type: ignore[no-untyped-def]
    v = DayVariation((0.8, 1.2), (-30.0, 30.0))
    res = CliRunner().invoke(app, ["evaluate", "braess-paper", "--days", "3", "--day-seed", "40",
                                   "--peak-shift=-30,30", "-c", "1.0", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["seeds"] == [40, 41, 42] and len(doc["drawn"]) == 3
    rows = {r["controller"]: r for r in doc["controllers"]}
    want_min = [baselines(p).minimum.ttt_veh_h for p, _ in v.seeded(braess, [40, 41, 42])]
    assert rows["minimum"]["ttt_veh_h"] == pytest.approx(want_min, rel=1e-12)
    assert rows["minimum"]["ttt_veh_h_std"] == pytest.approx(np.std(want_min, ddof=1))
    days_rows, _ = evaluate_on_days(braess, [], v, [40, 41, 42])
    assert days_rows[1].ttt_veh_h.tolist() == rows["minimum"]["ttt_veh_h"]
    table = CliRunner().invoke(app, ["evaluate", "braess-paper", "--days", "2",
                                     "--peak-shift", "none"])
    assert table.exit_code == 0 and "2 days (seeds 2000000..2000001" in table.stdout


# ------------------------------------------------------------------ honest evaluation

sb3 = pytest.importorskip("stable_baselines3")


def _days_run(tmp_path: Path):  # type: ignore[no-untyped-def]
    from headway.rl.config import TrainConfig
    from headway.rl.presets import PPOHyperParams, TrainingPreset

    params = PPOHyperParams(learning_rate=1e-3, n_steps=16, batch_size=16, n_epochs=2,
                            net_arch=(16, 16))
    tp = TrainingPreset("ppo", "fast", 2, True, True, 64, params)
    return TrainConfig(scenario="braess-paper", timesteps=64, training=tp, eval_freq=32,
                       checkpoint_freq=64, seed=3, env=EnvConfig(days=BRAESS_DAYS),
                       validation_seeds=(100, 101), test_seeds=(200, 201, 202))


def test_best_model_is_chosen_on_validation_days_and_reported_on_test_days(
        tmp_path: Path) -> None:
    from headway.rl.policy import load_policy, run_model_file
    from headway.rl.run import evaluate_policy
    from headway.rl.run import train as train_run

    cfg = _days_run(tmp_path)
    run = tmp_path / "run"
    train_run(cfg, run, progress=False)
    ev = json.loads((run / "evaluation.json").read_text())
    assert ev["selection"]["seeds"] == [100, 101]
    assert ev["test"]["seeds"] == [200, 201, 202]
    braess = make_params(load_scenario("braess-paper"))
    v = cfg.env.days
    assert v is not None
    best = load_policy(run, "best")
    # eval.csv's score is the mean over the validation days; best_model.zip is its minimum.
    val = [evaluate_policy(best.act, braess, cfg.env, "central", d).ttt_veh_h
           for d in v.seeded(braess, [100, 101])]
    rows = (run / "eval.csv").read_text().splitlines()[1:]
    scores = [float(r.split(",")[2]) for r in rows]
    assert ev["best_ttt_veh_h"] == pytest.approx(min(scores))
    assert float(np.mean(val)) == pytest.approx(min(scores), rel=1e-12)
    test = [evaluate_policy(best.act, braess, cfg.env, "central", d).ttt_veh_h
            for d in v.seeded(braess, [200, 201, 202])]
    assert ev["test"]["best"]["ttt_veh_h"] == pytest.approx(test, rel=1e-12)
    assert ev["test"]["minimum"]["ttt_veh_h"] == pytest.approx(
        [baselines(p).minimum.ttt_veh_h for p, _ in v.seeded(braess, [200, 201, 202])])
    # evaluate -c RUN_DIR and reproduce load the same file.
    assert run_model_file(run) == run / "best_model.zip"
    # A learned controller on a day (headway evaluate --days) is the training evaluation.
    (p200, _), = v.seeded(braess, [200])
    r = rollout(p200, best.controller(p200), record_cells=False).summary()
    assert r.ttt_veh_h == pytest.approx(test[0], rel=1e-12)


def test_day_seeds_must_be_held_out(tmp_path: Path) -> None:
    from dataclasses import replace

    from headway.rl.config import DEFAULT_TEST_SEEDS, DEFAULT_VALIDATION_SEEDS, TrainConfig
    from headway.rl.run import train as train_run

    with pytest.raises(ValueError, match="without env days"):
        TrainConfig(scenario="braess-paper", validation_seeds=(1,))
    cfg = _days_run(tmp_path)
    with pytest.raises(ValueError, match=r"test_seeds must be held out: \[100\]"):
        replace(cfg, test_seeds=(100, 300))
    with pytest.raises(ValueError, match="repeated seeds"):
        replace(cfg, test_seeds=(300, 300))
    with pytest.raises(ValueError, match=r"day seeds \[4\] are also training seeds"):
        train_run(replace(cfg, validation_seeds=(4,)), tmp_path / "clash", progress=False)
    made = TrainConfig.create("braess-paper", env=EnvConfig(days=BRAESS_DAYS))
    assert (made.validation_seeds, made.test_seeds) == (DEFAULT_VALIDATION_SEEDS,
                                                        DEFAULT_TEST_SEEDS)
    assert TrainConfig.from_dict(json.loads(json.dumps(made.to_dict()))) == made
    assert TrainConfig.create("braess-paper").validation_seeds == ()


def test_checkers_pass_with_days() -> None:
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env as gym_check
    from pettingzoo.test import parallel_api_test
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env_id = next(k for k, v in ENV_IDS.items() if v == "braess-paper")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # seeded resets must agree: the same seed, the same day
        gym_check(gym.make(env_id, days=BRAESS_DAYS).unwrapped)
        sb3_check(gym.make(env_id, days=BRAESS_DAYS).unwrapped, warn=True)
    parallel_api_test(headway.make_parallel_env("braess-paper", days=BRAESS_DAYS), num_cycles=5)


def test_snapshot_restores_the_members_days(braess) -> None:  # type: ignore[no-untyped-def]
    # Exact resume: a checkpoint holds each member's day, and the restored batch goes on with
    # the same days (the same observations and rewards as the run it was taken from).
    cfg = EnvConfig(days=BRAESS_DAYS)
    batch = HeadwayBatch(braess, cfg, 3)
    batch.reset(np.arange(3), [np.random.default_rng(s) for s in (1, 2, 3)])
    acts = np.random.default_rng(0).uniform(-1, 1, (4, 3, batch.n_actions))
    batch.step(acts[0])
    snap = batch.get_snapshot()
    later = [batch.step(a)[:2] for a in acts[1:]]
    fresh = HeadwayBatch(braess, cfg, 3)
    fresh.set_snapshot(snap)
    assert [d.shift_s for d in fresh.days] == [d.shift_s for d in batch.days]  # type: ignore[union-attr]
    for (o1, r1), a in zip(later, acts[1:], strict=True):
        o2, r2, *_ = fresh.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
