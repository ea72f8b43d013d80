"""Gymnasium environments and the batched SB3 vector environment (headway.envs)."""

from __future__ import annotations

import subprocess
import sys
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import headway
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario
from headway.core.simulation import dynamics
from headway.core.simulation.dynamics import initial_state, rollout
from headway.core.simulation.state import StepOutput
from headway.envs.batch import HeadwayBatch, _advance_group
from headway.envs.config import EnvConfig
from headway.envs.gym_env import HeadwayEnv, make_env
from headway.envs.registration import ENV_IDS, register_envs
from headway.envs.spaces import action_to_headway, headway_to_action, observe

RANDOM = {"demand_scale_range": (0.7, 1.3), "vehicles_scale_range": (0.8, 1.2)}


def _run_episode(env: HeadwayEnv, actions: np.ndarray, seed: int | None = 0) -> dict:
    obs, info = env.reset(seed=seed)
    out = {"obs": [obs], "rew": [], "info": [info]}
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out["obs"].append(obs)
        out["rew"].append(r)
        out["info"].append(info)
        if term:
            break
    return out


# ------------------------------------------------------------------------------ registration


def test_registered_ids_and_idempotent_registration() -> None:
    register_envs()
    register_envs()
    for env_id, name in ENV_IDS.items():
        assert env_id in gym.registry
        env = gym.make(env_id).unwrapped
        assert isinstance(env, HeadwayEnv) and env.scenario.name == name
    assert set(ENV_IDS) == {
        "headway/Braess-v0", "headway/Braess8-v0", "headway/TwoRoute-v0",
        "headway/BraessHighway-v0",
    }


def test_import_headway_stays_light() -> None:
    code = (
        "import sys, headway, gymnasium as gym; "
        "assert 'headway/Braess-v0' in gym.registry; "
        "bad = [m for m in ('torch', 'stable_baselines3', 'matplotlib', 'pettingzoo') "
        "if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_checkers_pass_without_warnings(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check(gym.make(env_id).unwrapped)
        sb3_check(gym.make(env_id).unwrapped, warn=True)
        # Randomised variant: the seeded reset must stay deterministic.
        gym_check(gym.make(env_id, **RANDOM).unwrapped)
        sb3_check(gym.make(env_id, **RANDOM).unwrapped, warn=True)


# ------------------------------------------------------------------------------ spaces and maps


def test_spaces_and_initial_observation_braess_paper() -> None:
    env = make_env("braess-paper")
    L, W = 5, 1
    assert env.observation_space.shape == (2 * L + 1 + W,)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.shape == (5,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    obs, info = env.reset(seed=0)
    # Link 0: 1600 AVs and 400 humans on 4000 m at jam 4 veh/m (16000 veh of storage).
    np.testing.assert_allclose(obs[0], 1600 / 16000, rtol=1e-6)
    np.testing.assert_allclose(obs[L + 0], 400 / 16000, rtol=1e-6)
    # Link 4: 160 + 40 on 1000 m at 10 veh/m.
    np.testing.assert_allclose(obs[4], 160 / 10000, rtol=1e-6)
    assert obs[2 * L] == 1.0  # all of the horizon remains
    assert obs[2 * L + 1] == 0.0  # demand is 0 at t = 0
    assert info["ttt_veh_h"] == 0.0 and info["demand_scale"] == 1.0
    assert env.observation_space.contains(obs)


def test_action_mapping_and_inverse() -> None:
    p = make_params(load_scenario("braess-paper"))
    cfg = EnvConfig()
    h = action_to_headway(np.array([[-1, 0, 1, -0.5, 0.5]]), p, cfg)
    np.testing.assert_allclose(h, [[1.0, 5.5, 10.0, 3.25, 7.75]])
    a = headway_to_action(h, p, cfg)
    np.testing.assert_allclose(a, [[-1, 0, 1, -0.5, 0.5]], atol=1e-7)
    # A subset of controlled links: the others keep the human headway.
    cfg4 = EnvConfig(controlled_links=("4", "0"))
    h = action_to_headway(np.array([-1.0, 1.0]), p, cfg4)
    np.testing.assert_allclose(h, [[10.0, 3.0, 3.0, 3.0, 1.0]])


def test_controlled_links_option_env() -> None:
    env = make_env("braess-paper", controlled_links=["4"])
    assert env.action_space.shape == (1,)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-1.0]))
    np.testing.assert_allclose(info["headway_m"], [3, 3, 3, 3, 1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"reward": "speed"}, "reward"),
        ({"controlled_links": ["9"]}, "unknown link"),
        ({"controlled_links": []}, "at least one"),
        ({"controlled_links": ["0", "0"]}, "duplicates"),
        ({"demand_scale_range": (1.2, 0.8)}, "low <= high"),
        ({"vehicles_scale_range": (0.0, 1.0)}, "0 < low"),
        ({"reward_scale": -1.0}, "positive"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_invalid_options_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_env("braess-paper", **kwargs)


def test_non_controllable_link_rejected(tmp_path) -> None:
    sc = load_scenario("two-route")
    links = tuple(replace(lk, controllable=(lk.id == "fast")) for lk in sc.links)
    sc = sc.with_changes(links=links)
    env = make_env(sc)
    assert env.action_space.shape == (1,)
    with pytest.raises(ValueError, match="not controllable"):
        make_env(sc, controlled_links=["slow"])


# ------------------------------------------------------------------------------ reward and episode


def test_reward_is_scaled_minus_ttt_and_matches_rollout() -> None:
    env = make_env("braess-paper")
    p = env.params
    n_dec = p.num_decisions
    ep = _run_episode(env, -np.ones((n_dec, 5)))
    assert len(ep["rew"]) == n_dec == 20
    scale = env.batch.reward_scale
    ttt_total = ep["info"][-1]["ttt_veh_h"]
    np.testing.assert_allclose(-sum(ep["rew"]) * scale / 3600.0, ttt_total, rtol=1e-12)
    # The same schedule through the independent rollout path.
    ref = rollout(p, p.network.link_av_headway_min_m, record_cells=False).summary()
    np.testing.assert_allclose(ttt_total, ref.ttt_veh_h, rtol=1e-12)
    np.testing.assert_allclose(ep["info"][-1]["density_sum"], ref.density_sum, rtol=1e-12)
    # The default scale makes a uniform-headway episode return -n_decisions.
    uni = headway_to_action(p.network.link_human_headway_m, p, env.config)
    ep_u = _run_episode(env, np.repeat(uni, n_dec, axis=0))
    np.testing.assert_allclose(sum(ep_u["rew"]), -n_dec, rtol=1e-6)  # float32 action


def test_density_sum_reward_is_eq8() -> None:
    env = make_env("braess-paper", reward="density_sum", reward_scale=2.0)
    ep = _run_episode(env, np.zeros((20, 5)))
    np.testing.assert_allclose(-2.0 * sum(ep["rew"]), ep["info"][-1]["density_sum"], rtol=1e-12)


def test_partial_last_interval_and_terminal_flags() -> None:
    sc = load_scenario("two-route")
    sc = sc.with_changes(
        simulation=replace(sc.simulation, horizon_steps=95, control_interval_steps=10)
    )
    env = make_env(sc)
    ep = _run_episode(env, np.zeros((50, 2)))
    assert len(ep["rew"]) == 10
    assert ep["info"][-1]["step"] == 95
    env.reset(seed=0)
    for _ in range(9):
        _, _, term, trunc, _ = env.step(np.zeros(2))
        assert not term and not trunc
    _, _, term, trunc, _ = env.step(np.zeros(2))
    assert term and not trunc
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


# ------------------------------------------------------------------------------ bad actions


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_and_leaves_state(bad: float) -> None:
    env = make_env("braess-paper")
    env.reset(seed=0)
    a = np.zeros(5)
    a[2] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(a)
    obs, r, *_ = env.step(np.zeros(5))
    ref = make_env("braess-paper")
    ref.reset(seed=0)
    obs_ref, r_ref, *_ = ref.step(np.zeros(5))
    np.testing.assert_array_equal(obs, obs_ref)
    assert r == r_ref


def test_wrong_action_shape_raises() -> None:
    env = make_env("braess-paper")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))


def test_out_of_range_actions_clipped_and_counted() -> None:
    env = make_env("braess-paper")
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.array([-3.0, 0.0, 1.5, 1.0, -1.0], dtype=np.float32))
    assert info["action_clipped"] == 2
    assert info["action_clipped_total"] == 2
    np.testing.assert_allclose(info["headway_m"], [1.0, 5.5, 10.0, 10.0, 1.0])
    _, _, _, _, info = env.step(np.array([5.0, 0, 0, 0, 0]))
    assert info["action_clipped"] == 1 and info["action_clipped_total"] == 3
    ref = make_env("braess-paper")
    ref.reset(seed=0)
    _, r_ref, _, _, info_ref = ref.step(np.array([-1.0, 0.0, 1.0, 1.0, -1.0]))
    assert r == r_ref and info_ref["action_clipped"] == 0
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.zeros(5))
    assert info["action_clipped_total"] == 0


# ------------------------------------------------------------------------------ seeding


def test_seeded_episodes_are_deterministic() -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 5))
    a = _run_episode(make_env("braess-paper", **RANDOM), actions, seed=7)
    b = _run_episode(make_env("braess-paper", **RANDOM), actions, seed=7)
    for x, y in zip(a["obs"], b["obs"], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a["rew"] == b["rew"]


def test_randomisation_seeded_in_range_and_off_by_default() -> None:
    env = make_env("braess-paper", **RANDOM)
    draws = []
    for s in range(6):
        _, info = env.reset(seed=s)
        draws.append((info["demand_scale"], info["vehicles_scale"]))
    d = np.array(draws)
    assert np.all((d[:, 0] >= 0.7) & (d[:, 0] <= 1.3))
    assert np.all((d[:, 1] >= 0.8) & (d[:, 1] <= 1.2))
    assert len(set(d[:, 0])) == 6
    _, info = env.reset(seed=3)
    assert (info["demand_scale"], info["vehicles_scale"]) == tuple(draws[3])
    # Unseeded resets continue the generator: consecutive episodes differ.
    _, i1 = env.reset()
    _, i2 = env.reset()
    assert i1["demand_scale"] != i2["demand_scale"]
    # The scales act on the state: initial vehicles scale the link densities.
    obs, info = env.reset(seed=3)
    np.testing.assert_allclose(obs[0], 0.1 * info["vehicles_scale"], rtol=1e-6)
    plain = make_env("braess-paper")
    for s in range(3):
        _, info = plain.reset(seed=s)
        assert info["demand_scale"] == 1.0 and info["vehicles_scale"] == 1.0


# ------------------------------------------------------------------------------ vector env


def _compare_infos(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)


@pytest.mark.parametrize("scenario", ["braess-paper", "braess-highway"])
def test_vec_env_matches_single_envs_step_for_step(scenario: str) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from headway.envs.vec_env import HeadwayVecEnv

    N = 3
    ref = DummyVecEnv([lambda: HeadwayEnv(scenario, **RANDOM) for _ in range(N)])
    vec = HeadwayVecEnv(scenario, N, **RANDOM)
    ref.seed(11)
    vec.seed(11)
    np.testing.assert_array_equal(ref.reset(), vec.reset())
    for a, b in zip(ref.reset_infos, vec.reset_infos, strict=True):
        _compare_infos(a, b)
    n_dec = vec.params.num_decisions
    rng = np.random.default_rng(1)
    episodes_done = 0
    for _ in range(2 * n_dec + 3):  # crosses two auto-resets
        act = rng.uniform(-1.2, 1.2, (N, vec.action_space.shape[0])).astype(np.float32)
        o1, r1, d1, i1 = ref.step(act)
        o2, r2, d2, i2 = vec.step(act)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        assert r1.dtype == r2.dtype == np.float32
        np.testing.assert_array_equal(d1, d2)
        for a, b in zip(i1, i2, strict=True):
            _compare_infos(a, b)
        episodes_done += int(d2.sum())
        if d2.any():
            for a, b in zip(ref.reset_infos, vec.reset_infos, strict=True):
                _compare_infos(a, b)
    assert episodes_done == 2 * N
    assert "terminal_observation" in i2[0] or episodes_done


def test_vec_env_terminal_observation_and_auto_reset() -> None:
    from headway.envs.vec_env import HeadwayVecEnv

    vec = HeadwayVecEnv("two-route", 2)
    vec.seed(0)
    obs = vec.reset()
    n_dec = vec.params.num_decisions
    for k in range(n_dec):
        obs, rew, done, infos = vec.step(np.zeros((2, 2), dtype=np.float32))
        if k < n_dec - 1:
            assert not done.any()
    assert done.all()
    for i in range(2):
        term = infos[i]["terminal_observation"]
        assert term[2 * 2] == 0.0  # no time remaining at the end
        assert obs[i][2 * 2] == 1.0  # already reset
        assert infos[i]["TimeLimit.truncated"] is False
    with pytest.raises(ValueError, match="NaN or inf"):
        vec.step(np.full((2, 2), np.nan, dtype=np.float32))


def test_vec_env_attribute_api() -> None:
    from headway.envs.vec_env import HeadwayVecEnv, make_vec_env

    vec = make_vec_env("two-route", 3, seed=5)
    assert vec.get_attr("render_mode") == [None, None, None]
    assert vec._seeds == [5, 6, 7]
    vec.reset()
    assert vec._seeds == [None, None, None]
    assert vec.env_is_wrapped(gym.Wrapper) == [False] * 3
    with pytest.raises(ValueError):
        HeadwayVecEnv("two-route", 0)


# ------------------------------------------------------------------------------ fast path


def _step_loop(state, headway_m, params, n, reward):  # noqa: ANN001 - test helper
    """Reference: the same interval as ``n`` calls of
    :func:`headway.core.simulation.dynamics.step`."""
    B = state.batch_size
    cost, ttt, dsum = np.zeros(B), np.zeros(B), np.zeros(B)
    head = np.ascontiguousarray(headway_m, dtype=float)
    out = None
    for _ in range(n):
        state, out = dynamics.step(state, head, params)
        ttt += out.ttt_veh_s
        dsum += out.density_sum_vpm
        cost += out.ttt_veh_s if reward == "ttt" else out.density_sum_vpm
    assert out is not None
    return state, cost, ttt, dsum, out


@pytest.mark.parametrize("scenario", ["braess-paper", "braess-highway", "braess8-paper"])
def test_interval_advance_matches_dynamics_step_loop(scenario: str) -> None:
    p = make_params(load_scenario(scenario))
    rng = np.random.default_rng(0)
    state = initial_state(p, 3, demand_scale=[0.8, 1.0, 1.3])
    head = rng.uniform(p.network.link_av_headway_min_m, p.network.link_av_headway_max_m,
                       (3, p.network.num_links))
    for _ in range(3):
        s1, c1, t1, d1, o1 = _advance_group(state, head, p, p.control_interval_steps, "ttt")
        s2, c2, t2, d2, o2 = _step_loop(state, head, p, p.control_interval_steps, "ttt")
        for f in ("vehicles", "queue", "log_share", "step", "demand_scale"):
            np.testing.assert_array_equal(getattr(s1, f), getattr(s2, f))
        for x, y in ((c1, c2), (t1, t2), (d1, d2)):
            np.testing.assert_array_equal(x, y)
        for f in StepOutput.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(o1, f), getattr(o2, f), err_msg=f)
        state = s1


def test_batch_members_at_different_steps_match_single_episodes() -> None:
    sc = load_scenario("two-route")
    sc = sc.with_changes(
        simulation=replace(sc.simulation, horizon_steps=95, control_interval_steps=10)
    )
    p = make_params(sc)
    cfg = EnvConfig()
    rng = [np.random.default_rng(0)]
    batch = HeadwayBatch(p, cfg, 2)
    batch.reset([0, 1], rng * 2)
    singles = [HeadwayBatch(p, cfg, 1) for _ in range(2)]
    for b in singles:
        b.reset([0], rng)
    acts = np.random.default_rng(1).uniform(-1, 1, (12, 2, 2))
    for k in range(9):  # member 0 reaches step 90
        batch.step(acts[k])
        singles[0].step(acts[k][:1])
    batch.reset([1], rng)  # member 1 restarts: the members are now 90 steps apart
    _, r, term, _ = batch.step(acts[9])  # member 0: a 5-step interval; member 1: 10 steps
    _, r0, t0, _ = singles[0].step(acts[9][:1])
    _, r1, t1, _ = singles[1].step(acts[9][1:])
    np.testing.assert_array_equal(r, [r0[0], r1[0]])
    assert list(term) == [True, False] and t0[0] and not t1[0]
    np.testing.assert_array_equal(batch.state.step, [95, 10])
    with pytest.raises(RuntimeError, match="end of its episode"):
        batch.step(acts[10])


def test_observe_is_batch_size_independent() -> None:
    p = make_params(load_scenario("braess8-paper"))
    cfg = EnvConfig()
    s = initial_state(p, 4, demand_scale=[1.0, 1.1, 0.9, 1.2], vehicles_scale=[1, 0.5, 2, 1])
    full = observe(s, p, cfg)
    for i in range(4):
        np.testing.assert_array_equal(observe(s.take([i]), p, cfg)[0], full[i])
    assert full.dtype == np.float32


def test_package_exports() -> None:
    assert headway.make_env is make_env
    assert headway.register_envs is register_envs


def test_layouts_and_reward_scales_live_on_their_params() -> None:
    """The layout and the uniform-headway reward scale are kept on the Params they describe
    (one per options value), not in a global cache that would keep every Params alive."""
    import gc
    import weakref

    from headway.envs.batch import reference_cost
    from headway.envs.spaces import layout

    p = make_params(load_scenario("braess-paper"))
    cfg = EnvConfig()
    lay = layout(p, cfg)
    assert layout(p, EnvConfig()) is lay  # equal options: the same layout
    assert layout(make_params(load_scenario("braess-paper")), cfg) is not lay
    cost = reference_cost(p, cfg)
    assert cost > 0 and reference_cost(p, cfg) == cost
    gone = weakref.ref(p)
    del p, lay
    gc.collect()
    assert gone() is None
