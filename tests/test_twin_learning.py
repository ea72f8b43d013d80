"""The twin policy gradient (headway.rl.twin_learning, ``headway train --algo twin``): the
policy is trained by TTT's exact gradient through the differentiable twin, and its run folder,
resume and CLI are the SB3 runs'.

braess-paradox is the test network: its minimum headway (153.92 veh·h) is far worse than the
uniform one (106.01, docs/paradox.md), so a policy that starts at the minimum must move away
from it, and only a correct gradient moves it the right way.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("jax")

from headway.core.arrays.params import Params, make_params  # noqa: E402
from headway.core.scenarios.parse import load_scenario  # noqa: E402
from headway.rl.config import TrainConfig, load_run_config, twin_steps_per_iteration  # noqa: E402
from headway.rl.policy import OpenLoopBase, load_policy  # noqa: E402
from headway.rl.presets import TwinHyperParams, preset  # noqa: E402
from headway.rl.run import train as train_run  # noqa: E402
from headway.rl.twin_learning import BaseLearner  # noqa: E402

SCENARIO = "braess-paradox"


def _cfg(iterations: int, schedule_iterations: int = 0, lr: float = 3e-3) -> TrainConfig:
    """A shared twin run of ``iterations`` policy-gradient steps; by default without the warm
    start, so that the gradient steps alone are tested."""
    per = twin_steps_per_iteration(SCENARIO, TrainConfig(SCENARIO).env, "shared")
    cfg = TrainConfig.create(SCENARIO, "twin", policy="shared", timesteps=iterations * per,
                             checkpoint_freq=3 * per)
    hp = replace(cfg.training.params, schedule_iterations=schedule_iterations,
                 imitation_steps=300, learning_rate=lr)
    return replace(cfg, training=replace(cfg.training, params=hp))


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / "eval.csv", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _weights(run: Path) -> dict[str, np.ndarray]:
    from stable_baselines3 import PPO

    model = PPO.load(run / "model.zip", device="cpu")
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


def test_the_twin_preset_counts_episodes_and_refuses_paper() -> None:
    cfg = TrainConfig.create(SCENARIO, "twin", policy="shared")
    per = twin_steps_per_iteration(SCENARIO, cfg.env, "shared")
    assert cfg.timesteps == TwinHyperParams().iterations * per
    assert cfg.eval_freq == per and cfg.training.n_envs == 1
    assert TrainConfig(SCENARIO, algo="twin", policy="shared").timesteps == cfg.timesteps
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="only the 'fast' preset"):
        preset("twin", "paper")
    with pytest.raises(ValueError, match="one nominal episode"):
        TrainConfig.create(SCENARIO, "twin", policy="shared", n_envs=4)


def test_twin_steps_leave_the_bad_minimum(tmp_path: Path) -> None:
    """Started at the minimum headway, 8 gradient steps cut TTT by more than a fifth; every
    step's TTT is the evaluation of the policy that played it, the first one the minimum's."""
    res = train_run(_cfg(8), tmp_path / "run", progress=False)
    rows = _rows(tmp_path / "run")
    ttt = np.array([float(r["ttt_veh_h"]) for r in rows])
    minimum = res.baselines["minimum"]["ttt_veh_h"]
    assert len(rows) == 9  # one per step, and the final policy's
    assert ttt[0] == pytest.approx(minimum, rel=1e-9)
    assert ttt.min() < 0.8 * minimum
    assert res.best_ttt_veh_h == pytest.approx(ttt.min(), rel=1e-12)
    # best_model.zip is the policy of the best row, and it plays that TTT again.
    from headway.rl.run import evaluate_policy

    best = load_policy(tmp_path / "run")
    again = evaluate_policy(best.act, _params(), best.env_config, "shared")
    assert again.ttt_veh_h == pytest.approx(ttt.min(), rel=1e-9)


def _params() -> Params:
    return make_params(load_scenario(SCENARIO))


def test_the_warm_start_fits_the_open_loop_schedule(tmp_path: Path) -> None:
    """The warm start writes its schedule, fits the policy to it (most of the variance of its
    actions explained) and the policy gradient starts from a policy far from the minimum."""
    res = train_run(_cfg(1, schedule_iterations=20, lr=1e-3), tmp_path / "run", progress=False)
    run = tmp_path / "run"
    assert (run / "warm_start_schedule.csv").is_file()
    warm = json.loads((run / "evaluation.json").read_text())["twin_warm_start"]
    assert warm["schedule_iterations"] == 20
    assert warm["schedule_ttt_veh_h"] < 0.8 * res.baselines["minimum"]["ttt_veh_h"]
    assert warm["imitation_mse"] < 0.5 * warm["imitation_target_variance"]
    first = float(_rows(run)[0]["ttt_veh_h"])
    assert first < 0.9 * res.baselines["minimum"]["ttt_veh_h"]
    # The open-loop base holds what the fit left out: the first policy plays the schedule.
    assert warm["open_loop_base"] is True
    assert first == pytest.approx(warm["schedule_ttt_veh_h"], rel=1e-6)


def test_without_the_base_the_fitted_network_alone_plays(tmp_path: Path) -> None:
    cfg = _cfg(1, schedule_iterations=20, lr=1e-3)
    cfg = replace(cfg, training=replace(cfg.training, params=replace(
        cfg.training.params, open_loop_base=False)))
    train_run(cfg, tmp_path / "run", progress=False)
    run = tmp_path / "run"
    warm = json.loads((run / "evaluation.json").read_text())["twin_warm_start"]
    assert warm["open_loop_base"] is False
    assert not list(run.glob("*open_loop_base.json"))
    # The fit is not exact, so the network alone does not play the schedule's TTT.
    first = float(_rows(run)[0]["ttt_veh_h"])
    assert first != pytest.approx(warm["schedule_ttt_veh_h"], rel=1e-6)


def test_the_base_is_in_the_policy_file_and_acts_on_its_own_network_only(
        tmp_path: Path) -> None:
    """best_model.zip's base plays the best row's TTT again through the controller; act()
    without a network is refused; on another network the base is off and the network alone
    acts."""
    res = train_run(_cfg(2, schedule_iterations=5, lr=1e-3), tmp_path / "run", progress=False)
    run = tmp_path / "run"
    assert (run / "best_open_loop_base.json").is_file() and (run / "open_loop_base.json").is_file()
    best = load_policy(run)
    assert best.base is not None and best.base_on is None
    with pytest.raises(ValueError, match="for_network"):
        best.act(np.zeros((len(best.base.agent_ids), 16), dtype=np.float32))
    from headway.core.simulation.dynamics import rollout

    params = _params()
    again = rollout(params, best.controller(params)).summary().ttt_veh_h
    assert again == pytest.approx(res.best_ttt_veh_h, rel=1e-9)
    other = make_params(load_scenario("braess-highway"))
    off = best.for_network(other)
    assert off.base_on is False
    obs = np.random.default_rng(0).random((7, 16)).astype(np.float32)
    np.testing.assert_array_equal(off.act(obs), replace(best, base=None).act(obs))


def test_open_loop_base_offsets_and_file_format() -> None:
    base = OpenLoopBase(("a", "b"), np.array([1.0, 0.5]), np.array([[0.1, 0.2], [0.3, 0.4]]),
                        "0" * 64)
    obs = np.zeros((4, 16), dtype=np.float32)
    obs[:, 14] = [0.98, 0.98, 0.52, 0.52]  # time_left_fraction: decision 0, then 1
    np.testing.assert_array_equal(base.offsets(obs), [0.1, 0.2, 0.3, 0.4])
    again = OpenLoopBase.from_json(json.loads(json.dumps(base.to_json())))
    np.testing.assert_array_equal(again.action, base.action)
    assert again.agent_ids == base.agent_ids and again.network_sha256 == base.network_sha256
    with pytest.raises(ValueError, match=r"\(B x 2, F\)"):
        base.offsets(obs[:3])
    with pytest.raises(ValueError, match="A = 2 agents"):
        OpenLoopBase(("a", "b"), np.array([1.0]), np.zeros((1, 3)), "0" * 64)


def test_base_adam_first_step_moves_each_offset_by_the_rate_against_its_gradient() -> None:
    learner = BaseLearner(("a", "b", "c"), np.array([1.0]), np.zeros((1, 3)), "0" * 64)
    learner.step(np.array([[2.0, -0.5, 0.0]]), 0.1)
    np.testing.assert_allclose(learner.action, [[-0.1, 0.1, 0.0]], rtol=1e-6)


def test_interrupted_and_resumed_twin_run_is_the_uninterrupted_one(tmp_path: Path) -> None:
    per = twin_steps_per_iteration(SCENARIO, TrainConfig(SCENARIO).env, "shared")
    cfg = _cfg(6, schedule_iterations=5)
    train_run(cfg, tmp_path / "full", progress=False)
    part = train_run(cfg, tmp_path / "part", progress=False, stop_at_timesteps=4 * per)
    assert part.interrupted and part.timesteps_done == 4 * per
    train_run(load_run_config(tmp_path / "part"), tmp_path / "part", resume=True,
              progress=False)
    a, b = _weights(tmp_path / "full"), _weights(tmp_path / "part")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    base_a, base_b = (json.loads((tmp_path / r / "open_loop_base.json").read_text())
                      for r in ("full", "part"))
    assert base_a == base_b
    assert [r["ttt_veh_h"] for r in _rows(tmp_path / "full")] == \
        [r["ttt_veh_h"] for r in _rows(tmp_path / "part")]


@pytest.mark.parametrize("args, message", [
    (["--hp", "paper"], "only the 'fast' preset"),
    (["--n-envs", "3"], "one nominal episode"),
    (["--reward", "density_sum"], "takes no --reward"),
    (["--demand-scale-range", "0.9,1.1"], "trains on the nominal day"),
])
def test_cli_twin_bad_options_are_one_error_line(args: list[str], message: str) -> None:
    from typer.testing import CliRunner

    from headway.cli.app import app

    result = CliRunner().invoke(app, ["train", SCENARIO, "--algo", "twin", "--policy", "shared",
                                      *args])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
