"""Training behaviour (headway.rl, headway.cli.train): files, presets, resume, Ctrl-C, CLI.

Runs are tiny (a few hundred steps); quality is the benchmark's job
(benchmarks/bench_training.py).
"""

from __future__ import annotations

import csv
import json
import signal
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario  # noqa: E402
from headway.core.simulation.dynamics import rollout  # noqa: E402
from headway.rl.config import TrainConfig, load_run_config
from headway.rl.policy import load_policy
from headway.rl.presets import ALGOS, PRESETS, PPOHyperParams, TrainingPreset, preset
from headway.rl.run import _Run
from headway.rl.run import train as train_run

EXPECTED_FILES = {"model.zip", "config.json", "eval.csv", "evaluation.json", "best_model.zip",
                  "normalization.json", "best_normalization.json"}


def _tiny_ppo(timesteps: int = 160, **kwargs) -> TrainConfig:
    """PPO, 2 envs x 16 steps per update (32-step rollouts), linear learning-rate decay."""
    params = PPOHyperParams(learning_rate=1e-3, lr_schedule="linear", n_steps=16,
                               batch_size=16, n_epochs=2, net_arch=(16, 16))
    tp = TrainingPreset("ppo", "fast", 2, True, True, timesteps, params)
    base = {"eval_freq": 32, "checkpoint_freq": 64, "seed": 3}
    base.update(kwargs)
    return TrainConfig(scenario="braess-paper", algo="ppo", hp="fast", timesteps=timesteps,
                          training=tp, **base)


def _eval_rows(run: Path) -> list[dict[str, str]]:
    with open(run / "eval.csv", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _weights(run: Path, name: str = "model.zip") -> dict[str, np.ndarray]:
    from stable_baselines3 import PPO

    model = PPO.load(run / name, device="cpu")
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


def _assert_same_run(a: Path, b: Path) -> None:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        np.testing.assert_array_equal(wa[k], wb[k], err_msg=k)
    ra, rb = _eval_rows(a), _eval_rows(b)
    assert [r["timesteps"] for r in ra] == [r["timesteps"] for r in rb]
    for x, y in zip(ra, rb, strict=True):
        for col in ("ttt_veh_h", "density_sum", "episode_return"):
            assert x[col] == y[col], (col, x, y)


# ------------------------------------------------------------------------------ presets


def test_paper_preset_is_the_papers_ppo() -> None:
    p = preset("ppo", "paper")
    assert p.n_envs == 1 and not p.normalize_obs and not p.normalize_reward
    hp = p.params
    assert isinstance(hp, PPOHyperParams)
    assert (hp.learning_rate, hp.n_steps, hp.batch_size, hp.clip_range) == (2e-4, 2048, 64, 0.2)
    # Everything else at SB3's defaults.
    import inspect

    from stable_baselines3 import PPO

    sig = inspect.signature(PPO.__init__).parameters
    for name in ("n_epochs", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"):
        assert getattr(hp, name) == sig[name].default, name


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_resolves_and_roundtrips(algo: str, name: str) -> None:
    """Each algorithm x preset: the config holds that preset (settings, environments,
    normalisation, default steps), config.json says so, and reading it back gives the same
    config. The twin policy gradient has only ``fast``, and its steps depend on the scenario
    (tests/test_twin_learning.py)."""
    if algo == "twin" and name != "fast":
        with pytest.raises(ValueError, match="only the 'fast' preset"):
            TrainConfig.create("braess-paper", algo, name)
        return
    cfg = TrainConfig.create("braess-paper", algo, name)
    tp = preset(algo, name)
    if algo == "twin":
        tp = replace(tp, timesteps=cfg.timesteps)
    assert cfg.training == tp and (cfg.algo, cfg.hp) == (algo, name)
    assert cfg.timesteps == tp.timesteps
    doc = json.loads(json.dumps(cfg.to_dict()))
    assert (doc["algo"], doc["hp"], doc["training"]["name"]) == (algo, name, name)
    assert doc["training"]["params"] == json.loads(json.dumps(asdict(tp.params)))
    assert doc["training"]["n_envs"] == tp.n_envs
    again = TrainConfig.from_dict(doc)
    assert again == cfg
    assert again.training.params.sb3_kwargs().keys() == tp.params.sb3_kwargs().keys()


def test_bad_presets_and_configs_raise() -> None:
    with pytest.raises(ValueError, match="unknown algorithm"):
        preset("dqn")
    with pytest.raises(ValueError, match="preset"):
        preset("ppo", "slow")
    with pytest.raises(ValueError, match="timesteps"):
        TrainConfig.create("braess-paper", timesteps=0)
    with pytest.raises(ValueError, match="learning_rate"):
        PPOHyperParams(learning_rate=-1.0)
    for bad in (1.5, -2.0, True, "min"):
        with pytest.raises(ValueError, match="initial_action"):
            PPOHyperParams(initial_action=bad)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ runs


def test_tiny_run_writes_expected_files(tmp_path: Path) -> None:
    cfg = _tiny_ppo(timesteps=96)
    res = train_run(cfg, tmp_path / "run", progress=False)
    run = tmp_path / "run"
    assert EXPECTED_FILES <= {p.name for p in run.iterdir()}
    # One policy format: the normalisation is JSON only, never a pickle beside the model.
    assert not list(run.glob("*.pkl"))
    assert not res.interrupted and res.timesteps_done == 96
    assert load_run_config(run) == cfg
    rows = _eval_rows(run)
    assert [int(r["timesteps"]) for r in rows] == [0, 32, 64, 96]
    ev = json.loads((run / "evaluation.json").read_text())
    assert ev["final"]["ttt_veh_h"] == pytest.approx(res.final.ttt_veh_h)
    assert float(rows[-1]["ttt_veh_h"]) == pytest.approx(res.final.ttt_veh_h)
    assert set(ev["baselines"]) == {"uniform", "minimum"}
    # The uniform baseline is the scenario's uniform-headway rollout.
    uniform = rollout(make_params(load_scenario("braess-paper")),
                      make_params(load_scenario("braess-paper")).network.link_human_headway_m)
    assert ev["baselines"]["uniform"]["ttt_veh_h"] == pytest.approx(
        uniform.summary().ttt_veh_h, rel=1e-12)
    assert ev["steps_per_s"] > 0
    assert json.loads((run / "checkpoints" / "latest.json").read_text())["timesteps"] == 96
    # The best model is the one with the lowest evaluated TTT.
    best = min(float(r["ttt_veh_h"]) for r in rows)
    assert ev["best_ttt_veh_h"] == pytest.approx(best)
    # A second run into the same directory is refused.
    with pytest.raises(FileExistsError, match="--resume"):
        train_run(cfg, run, progress=False)


def test_learned_policy_controller_matches_training_evaluation(tmp_path: Path) -> None:
    cfg = _tiny_ppo(timesteps=64)
    res = train_run(cfg, tmp_path / "run", progress=False)
    pol = load_policy(tmp_path / "run", which="last")
    params = make_params(load_scenario("braess-paper"))
    r = rollout(params, pol.controller(params), record_cells=False).summary()
    assert r.ttt_veh_h == pytest.approx(res.final.ttt_veh_h, rel=1e-12)
    obs = np.random.default_rng(0).uniform(0, 1, (3, 12)).astype(np.float32)
    a = pol.act(obs)
    assert a.shape == (3, 5) and np.all(np.abs(a) <= 1)
    # What a consumer without headway.rl does: model.zip + normalization.json.
    from stable_baselines3 import PPO

    norm = json.loads((tmp_path / "run" / "normalization.json").read_text())
    o = np.clip((obs - np.array(norm["obs_mean"])) / np.sqrt(np.array(norm["obs_var"])
                + norm["epsilon"]), -norm["clip_obs"], norm["clip_obs"]).astype(np.float32)
    raw, _ = PPO.load(tmp_path / "run" / "model.zip", device="cpu").predict(o, deterministic=True)
    np.testing.assert_array_equal(raw, a)


def test_interrupt_and_resume_reproduce_uninterrupted_run(tmp_path: Path) -> None:
    cfg = _tiny_ppo(timesteps=160)
    full = tmp_path / "full"
    train_run(cfg, full, progress=False)
    part = tmp_path / "part"
    # Stop in the middle of the third rollout (rollouts end at 32, 64, 96, ...).
    res = train_run(cfg, part, progress=False, stop_at_timesteps=80)
    assert res.interrupted and res.timesteps_done == 64
    assert json.loads((part / "checkpoints" / "latest.json").read_text())["timesteps"] == 64
    assert (part / "model.zip").exists() and (part / "evaluation.json").exists()
    res2 = train_run(load_run_config(part), part, resume=True, progress=False)
    assert not res2.interrupted and res2.timesteps_done == 160
    _assert_same_run(full, part)


def test_sigint_saves_and_stops_cleanly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    original = _Run.on_step
    sent = []

    def on_step(self: _Run) -> None:
        if self.model.num_timesteps >= 40 and not sent:
            sent.append(True)
            signal.raise_signal(signal.SIGINT)  # as from Ctrl-C; handled by the run
        original(self)

    monkeypatch.setattr(_Run, "on_step", on_step)
    cfg = _tiny_ppo(timesteps=160)
    res = train_run(cfg, tmp_path / "run", progress=False)
    assert sent and res.interrupted and res.timesteps_done == 32
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    monkeypatch.setattr(_Run, "on_step", original)
    res2 = train_run(cfg, tmp_path / "run", resume=True, progress=False)
    assert res2.timesteps_done == 160


def test_resume_can_extend_a_finished_run(tmp_path: Path) -> None:
    cfg = replace(_tiny_ppo(timesteps=64), training=replace(
        _tiny_ppo().training, params=replace(_tiny_ppo().training.params,
                                             lr_schedule="constant")))
    long_cfg = replace(cfg, timesteps=128)
    train_run(long_cfg, tmp_path / "long", progress=False)
    train_run(cfg, tmp_path / "short", progress=False)
    train_run(long_cfg, tmp_path / "short", resume=True, progress=False)
    _assert_same_run(tmp_path / "long", tmp_path / "short")


@pytest.mark.parametrize("algo", ["sac", "td3", "a2c"])
def test_other_algorithms_tiny_run_and_resume(algo: str, tmp_path: Path) -> None:
    tp = preset(algo, "fast")
    p = tp.params
    if algo in ("sac", "td3"):
        p = replace(p, learning_starts=16, batch_size=16, buffer_size=1000, net_arch=(16, 16))
    else:
        p = replace(p, net_arch=(16, 16))
    tp = replace(tp, n_envs=2, params=p)
    cfg = TrainConfig(scenario="braess-paper", algo=algo, hp="fast", timesteps=60,
                         eval_freq=20, checkpoint_freq=20, training=tp, seed=1)
    res = train_run(cfg, tmp_path / "run", progress=False, stop_at_timesteps=30)
    assert res.interrupted
    if algo != "a2c":
        ck = json.loads((tmp_path / "run" / "checkpoints" / "latest.json").read_text())
        assert (tmp_path / "run" / "checkpoints" / ck["path"] / "replay_buffer.pkl").exists()
    res = train_run(cfg, tmp_path / "run", resume=True, progress=False)
    assert res.timesteps_done >= 60 and np.isfinite(res.final.ttt_veh_h)


# ------------------------------------------------------------------------------ CLI


def _cli():
    """``headway train ARGS`` through the headway app."""
    from typer.testing import CliRunner

    from headway.cli.app import app

    runner = CliRunner()

    class _Train:
        def invoke(self, _app: object, args: list[str]):
            return runner.invoke(app, ["train", *args])

    return app, _Train()


@pytest.mark.parametrize(
    "args, message",
    [
        (["no-such-scenario"], "no such file"),
        (["braess-paper", "--algo", "dqn"], "unknown --algo"),
        (["braess-paper", "--hp", "slow"], "unknown --hp"),
        (["braess-paper", "--controlled-links", "9"], "unknown link"),
        (["braess-paper", "--demand-scale-range", "1.5"], "LOW,HIGH"),
        (["braess-paper", "--demand-scale-range", "1.5,0.5"], "low <= high"),
        (["braess-paper", "--timesteps", "0"], "positive"),
        ([], "give a SCENARIO"),
        (["--resume", "/nonexistent/run"], "cannot resume"),
    ],
)
def test_cli_bad_input_is_one_error_line(args: list[str], message: str) -> None:
    app, runner = _cli()
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert "Traceback" not in result.output


def test_cli_tiny_run_and_resume_checks(tmp_path: Path) -> None:
    app, runner = _cli()
    out = tmp_path / "cli"
    args = ["braess-paper", "--timesteps", "64", "--n-envs", "2", "--out", str(out),
            "--no-progress", "--eval-freq", "0", "--seed", "2"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert {"model.zip", "config.json", "eval.csv", "evaluation.json"} <= {
        p.name for p in out.iterdir()}
    cfg = load_run_config(out)
    assert cfg.training.n_envs == 2 and cfg.seed == 2 and cfg.hp == "fast"
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "already holds a training run" in again.stderr
    bad = runner.invoke(app, ["--resume", str(out), "--algo", "sac"])
    assert bad.exit_code == 2 and "differs" in bad.stderr


def test_tensorboard_logs_are_optional(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    train_run(_tiny_ppo(timesteps=64, tensorboard=True), tmp_path / "tb", progress=False)
    events = list((tmp_path / "tb" / "tensorboard").rglob("events.out.tfevents.*"))
    assert events, "no TensorBoard event file written"
    train_run(_tiny_ppo(timesteps=64), tmp_path / "plain", progress=False)
    assert not (tmp_path / "plain" / "tensorboard").exists()


def test_shared_policy_defaults_batch_several_episodes_and_count_rows() -> None:
    """A shared run defaults to at least SHARED_MIN_EPISODES episodes and SHARED_N_STEPS steps
    per row (fast PPO); the minibatch is clamped against rows (episodes x agents), not
    episodes."""
    from headway.rl.config import SHARED_MIN_EPISODES, SHARED_N_STEPS

    for name, agents in (("braess-paper", 5), ("siouxfalls", 76)):
        cfg = TrainConfig.create(name, policy="shared")
        assert cfg.training.n_envs == max(SHARED_MIN_EPISODES, -(-32 // agents)), name
        assert cfg.training.params.n_steps == SHARED_N_STEPS
    # 2 episodes x 5 agents x 32 steps = 320 rows per rollout: the preset's 256 fits.
    two = TrainConfig.create("braess-paper", policy="shared", n_envs=2)
    assert two.training.params.batch_size == preset("ppo", "fast").params.batch_size
    # A central run with 2 environments: 2 x 64 = 128 rows, so the minibatch is clamped.
    assert TrainConfig.create("braess-paper", n_envs=2).training.params.batch_size == 128
    assert TrainConfig.create("braess-paper", "ppo", "paper", policy="shared").training.params \
        .n_steps == preset("ppo", "paper").params.n_steps


def test_shared_defaults_start_at_the_minimum_and_evaluate_every_rollout(
        tmp_path: Path) -> None:
    """A shared fast PPO run starts from SHARED_INITIAL_ACTION (-1: the minimum headway) and
    evaluates after every rollout; a central one keeps SB3's initial action and the
    default eval_freq. The first evaluation (before any update) of a shared run is the
    minimum-headway policy up to the near-zero initial weights, far from SB3's middle."""
    from headway.rl.config import SHARED_INITIAL_ACTION

    cfg = TrainConfig.create("braess-paper", policy="shared")
    p = cfg.training.params
    assert isinstance(p, PPOHyperParams) and p.initial_action == SHARED_INITIAL_ACTION == -1.0
    assert cfg.eval_freq == p.n_steps * cfg.training.n_envs * 5  # 5 agents on braess-paper
    assert TrainConfig.create("braess-paper", policy="shared", eval_freq=7).eval_freq == 7
    central = TrainConfig.create("braess-paper")
    assert central.training.params.initial_action is None  # type: ignore[union-attr]
    assert central.eval_freq == TrainConfig(scenario="braess-paper").eval_freq
    # The field round-trips through config.json.
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg

    firsts = {}
    for start in (-1.0, None):
        tp = replace(cfg.training, params=replace(p, initial_action=start, n_steps=8,
                                                  batch_size=40, n_epochs=1))
        run = tmp_path / str(start)
        train_run(replace(cfg, timesteps=40, training=tp, eval_freq=40), run, progress=False)
        firsts[start] = float(_eval_rows(run)[0]["ttt_veh_h"])
        assert _eval_rows(run)[0]["timesteps"] == "0"
    base = json.loads((tmp_path / "-1.0" / "evaluation.json").read_text())["baselines"]
    u, m = base["uniform"]["ttt_veh_h"], base["minimum"]["ttt_veh_h"]
    assert abs(firsts[-1.0] - m) < 0.05 * abs(u - m)
    assert abs(firsts[None] - m) > 0.2 * abs(u - m)
