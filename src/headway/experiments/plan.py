"""The runs of a reproduction of the paper's results section (:func:`plan`): Table 1 and its
network row, the sweeps over mu and alpha. Each run is a
:class:`headway.experiments.runner.RunSpec`, executed by
:func:`headway.experiments.execute.execute`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from headway.experiments.budgets import (
    BUDGETS,
    NETWORK_SCENARIOS,
    SWEEP_SCENARIO,
    TABLE_SCENARIOS,
    Budget,
)
from headway.experiments.runner import RunSpec

__all__ = ["Reproduction", "plan"]


def plan(budget: Budget) -> list[RunSpec]:
    """Every run of a reproduction, in a deterministic order: the network row first (its
    training runs are the longest, so a parallel run does not end on them), then Table 1, the
    mu sweep and the alpha sweep."""
    specs: list[RunSpec] = []

    def train_settings(timesteps: int) -> tuple[tuple[str, Any], ...]:
        settings: dict[str, Any] = {"hp": budget.hp, "timesteps": timesteps, **dict(budget.ppo)}
        if budget.eval_freq:
            settings["eval_freq"] = budget.eval_freq
        if budget.n_envs:
            settings["n_envs"] = budget.n_envs
        if budget.lr_schedule:
            settings["lr_schedule"] = budget.lr_schedule
        return tuple(sorted(settings.items()))

    def baselines(scenario: str, mu: float | None, alpha: float | None, table: bool,
                  constant_budget: int, global_grid: tuple[tuple[str, Any], ...] = ()) -> None:
        specs.append(RunSpec("baselines", scenario, 0, mu, alpha))
        if table:  # the baselines a control engineer asks for: Table 1 only
            specs.append(RunSpec("best_global", scenario, 0, mu, alpha, global_grid))
            specs.append(RunSpec("feedback", scenario, 0, mu, alpha))
        specs.append(RunSpec("best_constant", scenario, 0, mu, alpha,
                             (("budget", constant_budget),)))

    def entries(scenario: str, mu: float | None = None, alpha: float | None = None,
                table: bool = False) -> None:
        baselines(scenario, mu, alpha, table, budget.constant_budget)
        specs.append(RunSpec("cmaes", scenario, 0, mu, alpha, (("budget", budget.cma_budget),)))
        sweep = not table
        seeds = (budget.sweep_seeds or budget.seeds) if sweep else budget.seeds
        ts = budget.sweep_timesteps if sweep and budget.sweep_timesteps else (
            budget.timesteps(scenario))
        shared = table and scenario in budget.shared_scenarios
        kinds = ["train"] + (["train_shared"] if shared else [])
        for kind in kinds:
            for seed in range(seeds):
                specs.append(RunSpec(kind, scenario, seed, mu, alpha, train_settings(ts)))

    if budget.network is not None:
        net = budget.network
        shared = {"hp": "fast", "timesteps": net.timesteps}
        if net.n_steps is not None:
            shared["n_steps"] = net.n_steps
        days: tuple[tuple[str, Any], ...] = (("days", net.test_days),) if net.test_days \
            else ()
        shared.update(dict(days))
        grid: tuple[tuple[str, Any], ...] = ()
        if net.global_grid is not None:  # validated by GlobalHeadwayOptimizer when it runs
            grid = (("grid_points", net.global_grid[0]), ("refinements", net.global_grid[1]))
        for sc in NETWORK_SCENARIOS:
            # The shared policy of `headway train SCENARIO --policy shared`: its defaults.
            for seed in range(net.seeds):
                specs.append(RunSpec("train_shared", sc, seed,
                                     settings=tuple(sorted(shared.items()))))
            # The twin policy gradient's, `headway train SCENARIO --policy shared --algo twin`.
            for seed in range(net.twin_seeds):
                specs.append(RunSpec("train_twin", sc, seed,
                                     settings=tuple(sorted((*net.twin_settings, *days)))))
            baselines(sc, None, None, True, net.constant_budget, grid)
            if net.gradient_iterations:  # the bounds the shared policy is measured against
                specs.append(RunSpec("gradient", sc, 0, settings=(
                    ("constant_budget", net.constant_budget),
                    ("iterations", net.gradient_iterations), *days)))
            if net.cma_budget:
                specs.append(RunSpec("cmaes", sc, 0, settings=(("budget", net.cma_budget),
                                                               *days)))
    for sc in TABLE_SCENARIOS:
        entries(sc, table=True)
    for mu in budget.mu_values:
        entries(SWEEP_SCENARIO, mu=mu)
    for alpha in budget.alpha_values:
        entries(SWEEP_SCENARIO, alpha=alpha)
    return specs


@dataclass
class Reproduction:
    """Everything ``headway reproduce`` needs: the budget, the output folder, the runs."""

    budget: Budget
    out_dir: Path
    specs: list[RunSpec] = field(default_factory=list)

    @classmethod
    def create(cls, budget: str, out_dir: Path) -> Reproduction:
        if budget not in BUDGETS:
            raise ValueError(f"budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
        b = BUDGETS[budget]
        return cls(b, out_dir, plan(b))

