"""The runs of a reproduction of the paper's results section (:func:`plan`): Table 1, the
sweeps over mu and alpha. Each run is a :class:`headway.experiments.runner.RunSpec`, executed by
:func:`headway.experiments.execute.execute`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from headway.experiments.budgets import BUDGETS, SWEEP_SCENARIO, TABLE_SCENARIOS, Budget
from headway.experiments.runner import RunSpec

__all__ = ["Reproduction", "plan"]


def plan(budget: Budget) -> list[RunSpec]:
    """Every run of a reproduction, in a deterministic order."""
    specs: list[RunSpec] = []

    def entries(scenario: str, mu: float | None = None, alpha: float | None = None,
                table: bool = False) -> None:
        ts = budget.timesteps(scenario)
        specs.append(RunSpec("baselines", scenario, 0, mu, alpha))
        if table:  # the baselines a control engineer asks for: Table 1 only
            specs.append(RunSpec("best_global", scenario, 0, mu, alpha))
            specs.append(RunSpec("feedback", scenario, 0, mu, alpha))
        specs.append(RunSpec("best_constant", scenario, 0, mu, alpha,
                             (("budget", budget.constant_budget),)))
        specs.append(RunSpec("cmaes", scenario, 0, mu, alpha, (("budget", budget.cma_budget),)))
        train_settings = {"hp": budget.hp, "timesteps": ts}
        if budget.eval_freq:
            train_settings["eval_freq"] = budget.eval_freq
        if budget.n_envs:
            train_settings["n_envs"] = budget.n_envs
        if budget.lr_schedule:
            train_settings["lr_schedule"] = budget.lr_schedule
        shared = table and scenario in budget.shared_scenarios
        kinds = ["train"] + (["train_shared"] if shared else [])
        for kind in kinds:
            for seed in range(budget.seeds):
                specs.append(RunSpec(kind, scenario, seed, mu, alpha,
                                     tuple(sorted(train_settings.items()))))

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

