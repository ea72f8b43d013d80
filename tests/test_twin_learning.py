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

from headway.core.params import Params, make_params  # noqa: E402
from headway.core.parse import load_scenario  # noqa: E402
from headway.rl.config import TrainConfig, load_run_config, twin_steps_per_iteration  # noqa: E402
from headway.rl.policy import load_policy  # noqa: E402
from headway.rl.presets import TwinHyperParams, preset  # noqa: E402
from headway.rl.run import train as train_run  # noqa: E402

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
