"""The repository's own rules (issue 8): files honour the umask, no text cites documents that are
not in the repository, configurations resolve the preset they name, one environment-options
conversion, older run folders still load, and the report states only what its data shows."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from headway.core.arrays.params import make_params
from headway.core.files import atomic_write_json, atomic_write_text
from headway.core.scenarios.builtins import builtin_names, builtin_path
from headway.core.scenarios.parse import load_scenario
from headway.envs.config import EnvConfig
from headway.envs.gym_env import HeadwayEnv
from headway.experiments.budgets import BUDGETS, TABLE_SCENARIOS
from headway.experiments.plan import plan
from headway.experiments.report import build_report
from headway.rl.config import TrainConfig
from headway.rl.presets import ALGOS, PRESETS, preset

REPO = Path(__file__).resolve().parents[1]

# ------------------------------------------------------------------------------ files


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_atomic_writes_honour_the_umask(tmp_path: Path, umask: int) -> None:
    """A result file gets the mode any new file gets (0o666 & ~umask), as a colleague on a
    shared machine expects, not mkstemp's 0o600; the write replaces the old file whole."""
    old = os.umask(umask)
    try:
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
        atomic_write_text(tmp_path / "a.txt", "first")
        atomic_write_json(tmp_path / "sub" / "b.json", {"x": float("nan")})
        atomic_write_text(tmp_path / "a.txt", "second")
    finally:
        os.umask(old)
    want = stat.S_IMODE(plain.stat().st_mode)
    assert want == 0o666 & ~umask
    for f in (tmp_path / "a.txt", tmp_path / "sub" / "b.json"):
        assert stat.S_IMODE(f.stat().st_mode) == want, f
    assert (tmp_path / "a.txt").read_text() == "second"
    assert (tmp_path / "sub" / "b.json").read_text() == '{\n  "x": null\n}\n'  # strict JSON
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.txt", "b.json", "plain.txt", "sub"]


# ------------------------------------------------------------------------------ text


def _repository_text() -> dict[Path, str]:
    files = [*REPO.glob("src/**/*.py"), *REPO.glob("docs/*.md"), REPO / "README.md",
             *REPO.glob("benchmarks/*.py"), *(builtin_path(n) for n in builtin_names()),
             *(f for f in REPO.glob("tests/*.py") if f.name != "test_house.py")]
    return {f: f.read_text(encoding="utf-8") for f in files}


def test_no_text_cites_documents_outside_the_repository() -> None:
    """Sources, docs, README, tests, benchmarks and the built-in scenarios cite docs/ pages,
    never the design notes that are not in the repository ("DESIGN §n", DESIGN.md)."""
    hits = [f"{f.relative_to(REPO)}:{t[:m.start()].count(chr(10)) + 1}"
            for f, t in _repository_text().items()
            for m in re.finditer(r"DESIGN(\.md| §)", t)]
    assert hits == []


def test_docstrings_describe_the_code_not_how_it_was_written() -> None:
    phrases = ("The lead registers", "dispatch table", "DEVELOPERS:")
    hits = [f"{f.relative_to(REPO)}: {p}" for f, t in _repository_text().items()
            for p in phrases if p in t]
    assert hits == []


# ------------------------------------------------------------------------------ configs


@pytest.mark.parametrize("algo", [a for a in ALGOS if a != "twin"])
@pytest.mark.parametrize("hp", PRESETS)
def test_train_config_resolves_the_preset_it_names(algo: str, hp: str) -> None:
    """``TrainConfig(scenario, algo=..., hp=...)`` holds that preset's settings (it used to keep
    the fast PPO preset whatever ``hp`` said, and to raise for any other algorithm). The twin
    policy gradient has one preset and scenario-dependent steps (tests/test_twin_learning.py)."""
    cfg = TrainConfig("braess-paper", algo=algo, hp=hp)
    assert cfg.training == preset(algo, hp)
    assert (cfg.training.algo, cfg.training.name) == (algo, hp)
    assert TrainConfig.create("braess-paper", algo, hp).training == preset(algo, hp)
    other_hp = next(p for p in PRESETS if p != hp)
    with pytest.raises(ValueError, match="preset's settings"):
        TrainConfig("braess-paper", algo=algo, hp=hp, training=preset(algo, other_hp))
    other_algo = next(a for a in ALGOS if a != algo)
    with pytest.raises(ValueError, match="preset's settings"):
        TrainConfig("braess-paper", algo=algo, hp=hp, training=preset(other_algo, hp))


def test_env_options_are_converted_once_and_config_is_accepted() -> None:
    """HeadwayEnv takes ``config=`` like HeadwayVecEnv; keyword options give the same config
    (sequences become tuples); both at once, or an unknown option, are refused."""
    cfg = EnvConfig(reward="density_sum", controlled_links=("0", "4"),
                    demand_scale_range=(0.5, 1.5))
    by_config = HeadwayEnv("braess-paper", config=cfg)
    by_words = HeadwayEnv("braess-paper", reward="density_sum", controlled_links=["0", "4"],
                          demand_scale_range=[0.5, 1.5])
    assert by_config.config == by_words.config == cfg
    assert by_config.action_space.shape == (2,)
    with pytest.raises(TypeError, match="not both"):
        HeadwayEnv("braess-paper", config=cfg, reward="ttt")
    with pytest.raises(TypeError, match="unknown environment options"):
        HeadwayEnv("braess-paper", rewards="ttt")


def test_paths_are_enumerated_once_per_scenario(monkeypatch: pytest.MonkeyPatch) -> None:
    """Validation enumerates the path sets and the network reuses them (it used to enumerate
    them again)."""
    import headway.core.scenarios.validate as validate

    calls = []
    real = validate.scenario_paths
    monkeypatch.setattr(validate, "scenario_paths", lambda s: calls.append(s) or real(s))
    sc = load_scenario("braess8-paper")
    net = make_params(sc).network
    assert len(calls) == 1
    assert net.num_paths == sc.paths.num_paths > 0


# ------------------------------------------------------------------------------ old runs


def test_older_run_folders_still_load(tmp_path: Path) -> None:
    """A run folder written before this layout: the model pickled its learning-rate schedule
    from a module that no longer exists, and its normalisation is SB3's vecnormalize.pkl
    (no normalization.json). It loads, and acts on normalised observations; a broken
    vecnormalize.pkl is reported by name."""
    pytest.importorskip("stable_baselines3")
    script = tmp_path / "make_old_run.py"
    script.write_text(f'''
import sys
sys.path.insert(0, {str(tmp_path)!r})
import old_schedules
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from headway.envs.gym_env import HeadwayEnv
env = HeadwayEnv("two-route")
model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, seed=0, device="cpu",
            learning_rate=old_schedules.Linear(1e-3))
model.save({str(tmp_path / "run" / "model.zip")!r})
vn = VecNormalize(DummyVecEnv([lambda: HeadwayEnv("two-route")]), norm_reward=False)
vn.obs_rms.mean = np.full(vn.observation_space.shape, 0.3)
vn.obs_rms.var = np.full(vn.observation_space.shape, 4.0)
vn.save({str(tmp_path / "run" / "vecnormalize.pkl")!r})
''')
    (tmp_path / "old_schedules.py").write_text(
        "class Linear:\n    def __init__(self, s):\n        self.s = s\n"
        "    def __call__(self, p):\n        return self.s * p\n")
    (tmp_path / "run").mkdir()
    subprocess.run([sys.executable, str(script)], check=True, cwd=tmp_path)
    (tmp_path / "old_schedules.py").unlink()  # the module the model pickled is gone

    from headway.envs.spaces import observe
    from headway.rl.policy import load_policy

    pol = load_policy(tmp_path / "run", which="last")
    assert pol.algorithm == "PPO" and pol.normalizer is not None
    params = make_params(load_scenario("two-route"))
    from headway.core.simulation.dynamics import initial_state

    obs = observe(initial_state(params, 1), params, EnvConfig())
    want = np.clip((obs - 0.3) / np.sqrt(4.0 + pol.normalizer.epsilon), -10.0, 10.0)
    np.testing.assert_allclose(pol.normalizer(obs), want.astype(np.float32), rtol=1e-6)
    assert pol.act(obs).shape == (1, 2)
    (tmp_path / "run" / "vecnormalize.pkl").write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "run" / "vecnormalize.pkl"))):
        load_policy(tmp_path / "run", which="last")


# ------------------------------------------------------------------------------ report


def _fake_results(uniform_ttt: dict[tuple[float | None, float | None], float],
                  paradox_minimum_ttt: float) -> tuple[list, dict]:
    """Results of every smoke run, with made-up TTTs (the report only reads the files)."""
    specs = plan(BUDGETS["smoke"])
    results = {}
    for s in specs:
        net = make_params(load_scenario(s.scenario)).network
        ratio = np.zeros((net.num_links, 4)).tolist()
        uni = uniform_ttt.get((s.mu, s.av_share), 100.0)
        if s.kind == "baselines":
            mini = paradox_minimum_ttt if s.scenario == "braess-paradox" else 99.0
            r = {name: {"ttt_veh_h": ttt, "density_ratio": ratio}
                 for name, ttt in (("uniform", uni), ("minimum", mini))}
        elif s.kind in ("train", "train_shared"):
            r = {"ttt_veh_h": uni - 0.5, "density_ratio": ratio,
                 "headway_m": np.ones((4, net.num_links)).tolist()}
        else:
            r = {"ttt_veh_h": uni - 1.0}
        results[s.run_id] = {"spec": s.as_dict(), **r}
    return specs, results


def test_report_claims_follow_the_results(tmp_path: Path) -> None:
    """The sweep's sentence about how much route choice moves TTT, and the Braess-like
    paragraph, are computed from the run (they used to be fixed text whatever the data)."""
    mus = BUDGETS["smoke"].mu_values
    flat = {(mu, None): 100.0 + 0.01 * i for i, mu in enumerate(mus)}
    steep = {(mu, None): 100.0 + 5.0 * i for i, mu in enumerate(mus)}
    texts = {}
    for name, uniform, paradox_min in (("flat", flat, 120.0), ("steep", steep, 90.0)):
        specs, results = _fake_results(uniform, paradox_min)
        build_report(BUDGETS["smoke"], tmp_path / name, specs, results, "test", 1.0)
        texts[name] = (tmp_path / name / "report.md").read_text()
    assert "route choice moves TTT by under 1%" in texts["flat"]
    assert "route choice moves TTT by under 1%" not in texts["steep"]
    spread = 100.0 * 5.0 * (len(mus) - 1) / 100.0
    assert f"({spread:.2f}% of its lowest value)" in texts["steep"]
    assert "more AV capacity raises TTT by 20.00% over uniform" in texts["flat"]
    assert "more AV capacity lowers TTT by 10.00% below uniform" in texts["steep"]
    for text in texts.values():
        assert "DESIGN" not in text and "found no such case" not in text
        assert "docs/paradox.md" in text
    assert set(TABLE_SCENARIOS) <= {ln.split("**")[1].rstrip(".") for ln in
                                    texts["flat"].splitlines() if ln.startswith("**")}
