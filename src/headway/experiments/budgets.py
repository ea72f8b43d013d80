"""How much work a reproduction does (:data:`BUDGETS`), and which scenarios it covers."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ALPHA_VALUES", "BUDGETS", "MU_VALUES", "PAPER_TABLE1", "PAPER_TIME_FACTOR",
           "SWEEP_SCENARIO", "TABLE_SCENARIOS", "Budget"]

#: Scenarios of Table 1 (the paper's two networks and our Braess-like case).
TABLE_SCENARIOS: tuple[str, ...] = ("braess-paper", "braess8-paper", "braess-paradox")
#: The scenario of the sensitivity sweeps (the paper uses the classic Braess network).
SWEEP_SCENARIO = "braess-paper"

#: The paper's minutes per second of ours on the Table 1 networks: its text has one-minute
#: steps and 240 km links, the authors' notebook (and our scenarios) 1 s steps and 4 km links,
#: the same system with time rescaled by 60 (docs/model.md).
PAPER_TIME_FACTOR = 60.0

#: The paper's Table 1: policy improvement [%] vs (uniform, minimum) headway.
PAPER_TABLE1: dict[str, tuple[float, float]] = {
    "braess-paper": (4.03, 11.16),
    "braess8-paper": (2.80, 0.20),
}


@dataclass(frozen=True)
class Budget:
    """How much work a reproduction does.

    Attributes:
        name: ``smoke``, ``quick`` or ``paper``.
        seeds: training seeds per learned-policy entry.
        train_timesteps: PPO environment steps (decisions) per training run, per scenario;
            ``"*"`` is the default.
        hp: training preset (``fast`` or ``paper``).
        mu_values: rationality values of the mu sweep [1/s].
        alpha_values: AV shares of the alpha sweep [0-1].
        cma_budget: schedule evaluations of each CMA-ES run.
        constant_budget: evaluations of each best-constant search.
        gif_frames: frames of the animated density GIF.
        conclusive: whether the budget can support findings; the report of one that cannot
            says so once and draws no verdicts (agrees / disagrees) from its numbers.
    """

    name: str
    seeds: int
    train_timesteps: dict[str, int]
    hp: str
    mu_values: tuple[float, ...]
    alpha_values: tuple[float, ...]
    cma_budget: int
    constant_budget: int
    gif_frames: int
    eval_freq: int = 0
    n_envs: int | None = None
    lr_schedule: str | None = None
    """PPO learning-rate schedule, ``constant`` or ``linear``; None keeps the preset's."""
    shared_scenarios: tuple[str, ...] = ()
    """Table 1 scenarios that also train a shared per-link policy (``train_shared`` runs)."""
    notes: str = ""
    conclusive: bool = True

    def timesteps(self, scenario: str) -> int:
        return self.train_timesteps.get(scenario, self.train_timesteps["*"])


MU_VALUES = (1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0)
ALPHA_VALUES = (0.1, 0.3, 0.5, 0.8, 1.0)

BUDGETS: dict[str, Budget] = {
    "smoke": Budget(
        name="smoke", seeds=1, train_timesteps={"*": 256}, hp="fast",
        mu_values=(1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0), alpha_values=ALPHA_VALUES,
        cma_budget=64, constant_budget=16, gif_frames=8, n_envs=8,
        notes="pipeline check only: policies are barely trained", conclusive=False,
    ),
    "quick": Budget(
        name="quick", seeds=5, train_timesteps={"*": 30_000}, hp="fast",
        mu_values=(1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0), alpha_values=ALPHA_VALUES,
        cma_budget=1500, constant_budget=150, gif_frames=30, n_envs=16, lr_schedule="constant",
        # 16 environments and a constant learning rate: at 30k decisions these trained better
        # policies on all three Table 1 networks than the fast preset's 32 environments with a
        # linearly decaying rate (tuned for 300k decisions); figures in docs/benchmarks.md.
        notes=("minutes-scale: 30k decisions per training run, where the paper trains 4M time "
               "steps (Training details)"),
    ),
    "paper": Budget(
        name="paper", seeds=5,
        train_timesteps={"*": 4_000_000, "braess8-paper": 10_000_000},
        hp="paper", mu_values=MU_VALUES, alpha_values=ALPHA_VALUES, cma_budget=6000,
        constant_budget=300, gif_frames=60, eval_freq=50_000,
        notes=("the paper's step counts: 4M environment steps (Braess) and 10M (8-link) per "
               "training run with its PPO settings; hours per run at the --hp paper throughput of "
               "docs/benchmarks.md (benchmarks/bench_training.py), so meant for --jobs on a large "
               "machine or --backend ray"),
    ),
}

