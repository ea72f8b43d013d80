"""The differentiable twin (headway.twin) against the compiled kernel: the contract (the same
TTT and series, float64) and the gradient check (directional derivatives against central finite
differences of the kernel), on every built-in; and the gradient optimiser (bounds, resume, CLI).
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

import headway
import headway.core.scenarios.builtins
from headway.control.evaluation import expand_decisions
from headway.control.gradient import GradientOptimizer, GradientState, decision_gradient
from headway.twin import make_twin

BUILTINS = headway.builtin_names()


def _params(name: str) -> headway.Params:
    return headway.make_params(headway.load_scenario(name))


def _schedules(p: headway.Params, seed: int = 0) -> dict[str, np.ndarray]:
    net = p.network
    T, L = p.horizon_steps, net.num_links
    lo, hi = np.asarray(net.link_av_headway_min_m), np.asarray(net.link_av_headway_max_m)
    rng = np.random.default_rng(seed)
    return {
        "uniform": np.broadcast_to(net.link_human_headway_m, (T, L)).copy(),
        "minimum": np.broadcast_to(lo, (T, L)).copy(),
        # outside the bounds too: the twin clips as the kernel does
        "random": lo + (hi - lo) * (1.4 * rng.random((T, L)) - 0.2),
    }


@pytest.fixture(scope="module", params=BUILTINS)
def scenario(request: pytest.FixtureRequest) -> tuple[str, headway.Params, object]:
    p = _params(request.param)
    return request.param, p, make_twin(p)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    scale = max(float(np.abs(b).max()), 1e-300)
    return float(np.abs(a - b).max()) / scale


def test_contract_with_the_kernel(scenario: tuple[str, headway.Params, object]) -> None:
    """TTT to 1e-6 relative, per-step and per-cell series to 1e-6 of their largest value, at
    constant and random time-varying schedules (the figures reach round-off: ~1e-15)."""
    name, p, twin = scenario
    net = p.network
    for label, sched in _schedules(p).items():
        r = headway.rollout(p, sched)
        rec = twin.records(sched)  # type: ignore[attr-defined]
        ttt_kernel = r.ttt_veh_s[:, 0].sum() / 3600.0
        ttt_twin = float(np.asarray(twin.ttt_veh_h(sched))[0])  # type: ignore[attr-defined]
        assert abs(ttt_twin - ttt_kernel) <= 1e-6 * ttt_kernel, (name, label)
        assert _rel(rec["ttt_veh_s"][:, 0], r.ttt_veh_s[:, 0]) <= 1e-6, (name, label)
        for field, ours in (("cell_critical_density_vpm", rec["cell_critical_density_vpm"]),
                            ("cell_outflow_vps", rec["cell_outflow_vps"]),
                            ("cell_latency_s", rec["cell_latency_s"])):
            assert _rel(ours[:, 0], getattr(r, field)[:, 0]) <= 1e-6, (name, label, field)
        cells = rec["cell_vehicles"][:, 0]  # (T, 2, K)
        assert _rel(cells[:, 0], r.cell_av_veh[:, 0]) <= 1e-6, (name, label)
        assert _rel(cells[:, 1], r.cell_human_veh[:, 0]) <= 1e-6, (name, label)
        link = np.zeros((cells.shape[0], 2, net.num_links))
        np.add.at(link.transpose(2, 0, 1), np.asarray(net.cell_link), cells.transpose(2, 0, 1))
        assert _rel(link, r.link_vehicles[:, 0]) <= 1e-6, (name, label)
        assert _rel(rec["vehicles_queued"][:, 0], r.vehicles_queued[:, 0]) <= 1e-6 or (
            np.abs(r.vehicles_queued).max() == 0), (name, label)


def test_batch_members_are_independent(scenario: tuple[str, headway.Params, object]) -> None:
    name, p, twin = scenario
    s = _schedules(p, seed=3)
    batch = np.stack([s["random"], s["minimum"]])
    both = np.asarray(twin.ttt_veh_h(batch))  # type: ignore[attr-defined]
    one = np.asarray(twin.ttt_veh_h(s["minimum"]))  # type: ignore[attr-defined]
    assert both[1] == pytest.approx(float(one[0]), rel=1e-13), name
    scaled = np.asarray(twin.ttt_veh_h(batch, demand_scale=[1.0, 1.2]))  # type: ignore[attr-defined]
    kernel = headway.rollout(p, s["minimum"], state=headway.initial_state(p, 1, 1.2),
                             record_cells=False).ttt_veh_s[:, 0].sum() / 3600.0
    assert scaled[1] == pytest.approx(kernel, rel=1e-9), name


def test_gradient_matches_finite_differences(
        scenario: tuple[str, headway.Params, object]) -> None:
    """Directional derivative of TTT along random directions at interior schedules against
    central differences of the compiled kernel: relative error at most 1e-4. The step 1e-5 m
    is small enough that no min/max of the model switches branch between the two points on
    these schedules (the difference at 1e-6 m agrees too)."""
    name, p, twin = scenario
    net = p.network
    T, L = p.horizon_steps, net.num_links
    lo, hi = np.asarray(net.link_av_headway_min_m), np.asarray(net.link_av_headway_max_m)
    rng = np.random.default_rng(11)

    def kernel_ttt(h: np.ndarray) -> float:
        return float(headway.rollout(p, h, record_cells=False).ttt_veh_s[:, 0].sum() / 3600.0)

    for _ in range(2):
        s = lo + (hi - lo) * (0.1 + 0.8 * rng.random((T, L)))
        d = rng.standard_normal((T, L))
        _, g = twin.ttt_and_grad(s)  # type: ignore[attr-defined]
        ad = float((np.asarray(g)[0] * d).sum())
        errs = []
        for eps in (1e-5, 1e-6):
            fd = (kernel_ttt(s + eps * d) - kernel_ttt(s - eps * d)) / (2 * eps)
            errs.append(abs(fd - ad) / max(abs(ad), 1e-12))
        assert min(errs) <= 1e-4, (name, ad, errs)


def test_gradient_is_zero_on_links_nobody_controls(tmp_path: object) -> None:
    text = headway.core.scenarios.builtins.builtin_path("two-route").read_text(encoding="utf-8")
    marked = text.replace('id = "slow"\n', 'id = "slow"\ncontrollable = false\n', 1)
    assert marked != text
    path = tmp_path / "two-route-fixed.toml"  # type: ignore[operator]
    path.write_text(marked, encoding="utf-8")
    p = headway.make_params(headway.load_scenario(str(path)))
    fixed = ~np.asarray(p.network.link_controllable, dtype=bool)
    assert fixed.sum() == 1
    twin = make_twin(p)
    s = _schedules(p)["random"]
    ttt, g = twin.ttt_and_grad(s)
    assert np.all(np.asarray(g)[0][:, fixed] == 0.0)
    assert np.any(np.asarray(g)[0][:, ~fixed] != 0.0)
    kernel = headway.rollout(p, s, record_cells=False).ttt_veh_s[:, 0].sum() / 3600.0
    assert float(np.asarray(ttt)[0]) == pytest.approx(kernel, rel=1e-12)


@pytest.mark.parametrize("backend", ["jax", "torch"])
def test_platoon_capacity_model_matches_the_kernel(backend: str) -> None:
    """A link with ``capacity_model = "platoon"`` (two-route's first link): the twin's critical
    densities and TTT are the kernel's, and differ from the all-"mixed" scenario's."""
    sc = headway.load_scenario("two-route")
    links = (replace(sc.links[0], capacity_model="platoon"), *sc.links[1:])
    p = headway.make_params(sc.with_changes(links=links))
    sched = _schedules(p, seed=3)["random"]
    r = headway.rollout(p, sched)
    if backend == "jax":  # the JAX twin records the series
        rec = make_twin(p, backend).records(sched)  # type: ignore[attr-defined]
        assert _rel(rec["cell_critical_density_vpm"][:, 0],
                    r.cell_critical_density_vpm[:, 0]) <= 1e-6
    ttt = float(np.asarray(make_twin(p, backend).ttt_veh_h(sched))[0])  # type: ignore[attr-defined]
    assert ttt == pytest.approx(r.ttt_veh_s[:, 0].sum() / 3600.0, rel=1e-6)
    mixed = headway.rollout(_params("two-route"), sched)
    assert not np.allclose(mixed.cell_critical_density_vpm, r.cell_critical_density_vpm)


def test_torch_backend_gives_the_same_numbers() -> None:
    p = _params("two-route")
    s = _schedules(p, seed=5)["random"]
    v_jax, g_jax = make_twin(p, "jax").ttt_and_grad(s)
    v_t, g_t = make_twin(p, "torch").ttt_and_grad(s)
    assert float(v_t[0]) == pytest.approx(float(np.asarray(v_jax)[0]), rel=1e-12)
    assert _rel(np.asarray(g_t), np.asarray(g_jax)) <= 1e-10


def test_decision_gradient_is_the_chain_rule() -> None:
    p = _params("braess8-paper")
    g = np.random.default_rng(0).standard_normal((2, p.horizon_steps, p.network.num_links))
    gd = decision_gradient(g, p)
    d = np.random.default_rng(1).standard_normal((p.num_decisions, p.network.num_links))
    # <g, expand(d)> == <decision_gradient(g), d>
    assert (g[0] * expand_decisions(d, p)).sum() == pytest.approx((gd[0] * d).sum(), rel=1e-12)


def test_gradient_optimizer_stays_in_bounds_and_improves() -> None:
    p = _params("braess8-paper")
    net = p.network
    seen: list[np.ndarray] = []
    opt = GradientOptimizer(iterations=12, starts=("minimum", "uniform"), learning_rate=0.2)
    res = opt.optimize(p, checkpoint=lambda s: seen.append(s.z.copy()), checkpoint_every=1)
    assert seen and all(((z >= 0) & (z <= 1)).all() for z in seen)
    lo, hi = np.asarray(net.link_av_headway_min_m), np.asarray(net.link_av_headway_max_m)
    assert np.all(res.decisions_m >= lo - 1e-12) and np.all(res.decisions_m <= hi + 1e-12)
    minimum = headway.rollout(p, lo).ttt_veh_s[:, 0].sum() / 3600.0
    # braess8-paper's best schedule is below the minimum headway's TTT (docs/optimize.md)
    assert res.ttt_veh_h < minimum
    assert res.ttt_veh_h == pytest.approx(res.history[-1].best_value, rel=1e-9)


def test_resume_gives_the_same_schedule(tmp_path: object) -> None:
    p = _params("braess-paradox")
    full = GradientOptimizer(iterations=8, starts=("minimum",)).optimize(p)
    path = tmp_path / "state.npz"  # type: ignore[operator]
    saved: list[int] = []

    def stop_at_four(state: GradientState) -> None:
        state.save(path)
        saved.append(state.iteration)
        if state.iteration == 4 and saved.count(4) == 1:  # Ctrl-C once, as a user would
            raise KeyboardInterrupt

    part = GradientOptimizer(iterations=8, starts=("minimum",)).optimize(
        p, checkpoint=stop_at_four, checkpoint_every=2)
    assert part.interrupted and saved[-1] == 4
    resumed = GradientOptimizer(iterations=8, starts=("minimum",)).optimize(
        p, resume=GradientState.load(path))
    assert not resumed.interrupted
    np.testing.assert_array_equal(resumed.decisions_m, full.decisions_m)
    assert resumed.ttt_veh_h == full.ttt_veh_h


@pytest.mark.parametrize("args,message", [
    (["--method", "newton"], "--method"),
    (["--method", "gradient", "--lr", "0"], "--lr"),
    (["--method", "gradient", "--starts", "minimum,best"], "--starts"),
    (["--method", "gradient", "--budget", "0"], "--budget"),
    (["--method", "gradient", "--objective", "density_sum"], "TTT only"),
    (["--resume"], "--resume"),
])
def test_cli_bad_options(args: list[str], message: str, tmp_path: object) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "headway.cli.app", "optimize", "braess-paper", "--out",
         str(tmp_path), *args], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and message in errors[0], out.stderr


def test_cli_gradient_run_and_resume(tmp_path: object) -> None:
    base = [sys.executable, "-m", "headway.cli.app", "optimize", "braess8-paper", "--method",
            "gradient", "--budget", "6", "--starts", "minimum", "--out", str(tmp_path),
            "--json"]
    first = subprocess.run(base, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    import json

    doc = json.loads(first.stdout)
    assert doc["iterations"] == 6 and doc["best_ttt_veh_h"] <= doc["minimum_ttt_veh_h"]
    assert (tmp_path / "schedule.csv").is_file()  # type: ignore[operator]
    again = subprocess.run([*base, "--resume"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["best_ttt_veh_h"] == doc["best_ttt_veh_h"]


def test_checkpoint_blocks_do_not_change_the_numbers() -> None:
    """Blocks of 7 steps do not divide braess8-paper's 200: the padded steps change nothing."""
    from headway.twin.jax_twin import JaxTwin
    from headway.twin.tables import twin_tables

    p = _params("braess8-paper")
    s = _schedules(p, seed=2)["random"]
    a = JaxTwin(twin_tables(p))
    b = JaxTwin(twin_tables(p), block_steps=7)
    assert a.block_steps != 7 and p.horizon_steps % 7 != 0
    va, ga = a.ttt_and_grad(s)
    vb, gb = b.ttt_and_grad(s)
    assert float(np.asarray(vb)[0]) == pytest.approx(float(np.asarray(va)[0]), rel=1e-13)
    assert _rel(np.asarray(gb), np.asarray(ga)) <= 1e-12
