"""How much work a reproduction does (:data:`BUDGETS`), and which scenarios it covers."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["ALPHA_VALUES", "BUDGETS", "MU_VALUES", "NETWORK_SCENARIOS", "PAPER_TABLE1",
           "PAPER_TIME_FACTOR", "SWEEP_SCENARIO", "TABLE_SCENARIOS", "Budget", "NetworkBudget"]

#: Scenarios of Table 1 (the paper's two networks and our Braess-like case).
TABLE_SCENARIOS: tuple[str, ...] = ("braess-paper", "braess8-paper", "braess-paradox")
#: Table 1's network row: a real network, controlled by the shared per-link policy.
NETWORK_SCENARIOS: tuple[str, ...] = ("siouxfalls",)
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
class NetworkBudget:
    """How much work Table 1's network row does (:data:`NETWORK_SCENARIOS`): the baselines,
    the best constant headway per link, and the shared per-link policy of ``headway train
    SCENARIO --policy shared`` (its defaults, except the number of decisions and, for the
    smoke budget, the steps per update).

    Attributes:
        seeds: shared-policy training seeds.
        timesteps: agent decisions per training run [decisions].
        constant_budget: evaluations of the best-constant search.
        n_steps: PPO steps per agent row between two updates (None: the preset's); the smoke
            budget shortens it so that one update is a few network steps.
        global_grid: the best-global search's (grid points, refinements)
            (:class:`headway.control.best_global.GlobalHeadwayOptimizer`; None: its defaults).
        gradient_iterations: Adam iterations of the gradient schedule
            (:class:`headway.control.gradient.GradientOptimizer`, from the minimum and the best
            constant; 0: none), the bound the shared policy is measured against.
        cma_budget: evaluations of the CMA-ES schedule (0: none), the other bound.
        test_days: held-out days that differ (:class:`headway.core.arrays.days.DayVariation`'s
            defaults, seeds ``TEST_SEED_START + j``) on which the shared policy, the bounds'
            nominal schedules (open-loop) and the baselines are also evaluated (0: none); the
            run results hold them as ``test_days``.
        twin_seeds: training seeds of the twin policy gradient's shared policy (``headway
            train SCENARIO --policy shared --algo twin``, its defaults; 0: none).
        twin_settings: TwinHyperParams fields that replace the twin preset's (the smoke
            budget shortens the run), as ``(name, value)`` pairs.
    """

    seeds: int
    timesteps: int
    constant_budget: int
    n_steps: int | None = None
    global_grid: tuple[int, int] | None = None
    gradient_iterations: int = 0
    cma_budget: int = 0
    test_days: int = 0
    twin_seeds: int = 0
    twin_settings: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        for name in ("seeds", "timesteps", "constant_budget"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"NetworkBudget.{name} must be a positive integer, got {v!r}")
        for name in ("gradient_iterations", "cma_budget", "test_days", "twin_seeds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"NetworkBudget.{name} must be a non-negative integer, got "
                                 f"{v!r}")
        if self.n_steps is not None and (not isinstance(self.n_steps, int) or self.n_steps < 1):
            raise ValueError(f"NetworkBudget.n_steps must be None or a positive integer, got "
                             f"{self.n_steps!r}")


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
        eval_freq: evaluate every this many decisions during training (0 = only at the end).
        n_envs: batched environments of a central training run (None: the preset's).
        lr_schedule: PPO learning-rate schedule, ``constant`` or ``linear`` (None: the
            preset's).
        ppo: PPO arguments that replace the preset's, as sorted (name, value) pairs of
            :class:`headway.rl.presets.PPOHyperParams` fields (Table 1 and sweep runs).
        sweep_seeds: seeds per entry of the mu and alpha sweeps (None: ``seeds``).
        sweep_timesteps: decisions per training run of the sweeps (None: as Table 1's
            ``braess-paper``).
        shared_scenarios: Table 1 scenarios that also train a shared per-link policy.
        network: the network row's work (None: no network row).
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
    ppo: tuple[tuple[str, Any], ...] = ()
    sweep_seeds: int | None = None
    sweep_timesteps: int | None = None
    shared_scenarios: tuple[str, ...] = ()
    network: NetworkBudget | None = None
    notes: str = ""
    conclusive: bool = True

    def timesteps(self, scenario: str) -> int:
        """Decisions per Table 1 training run on ``scenario``."""
        return self.train_timesteps.get(scenario, self.train_timesteps["*"])


MU_VALUES = (1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0)
ALPHA_VALUES = (0.1, 0.3, 0.5, 0.8, 1.0)

BUDGETS: dict[str, Budget] = {
    "smoke": Budget(
        name="smoke", seeds=1, train_timesteps={"*": 256}, hp="fast",
        mu_values=(1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0), alpha_values=ALPHA_VALUES,
        cma_budget=64, constant_budget=16, gif_frames=8, n_envs=8,
        # One PPO update: 4 steps x the shared default's 4 episodes x siouxfalls' 76 agents
        # (PPO always trains whole rollouts); a 3-point best-global grid.
        network=NetworkBudget(seeds=1, timesteps=4 * 4 * 76, constant_budget=4, n_steps=4,
                              global_grid=(3, 0), gradient_iterations=2, cma_budget=8,
                              test_days=2),
        notes="pipeline check only: policies are barely trained", conclusive=False,
    ),
    "quick": Budget(
        name="quick", seeds=5,
        train_timesteps={"*": 100_000, "braess8-paper": 200_000}, hp="fast",
        mu_values=(1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0), alpha_values=ALPHA_VALUES,
        cma_budget=1500, constant_budget=150, gif_frames=30, n_envs=16, lr_schedule="constant",
        eval_freq=2000, sweep_seeds=3, sweep_timesteps=30_000,
        # 16 environments and a constant learning rate: at 30k decisions these trained better
        # policies on all three Table 1 networks than the fast preset's 32 environments with a
        # linearly decaying rate (tuned for 300k decisions). At 30k decisions braess8-paper
        # stops at 17% of the CMA-ES improvement; 100k reach 88% there and >= 99% on the other
        # two (benchmarks/tune_training.py, docs/control-network.md "The quick budget"), so Table 1
        # trains longer and keeps the best of an evaluation every 2000 decisions; the sweeps
        # stay at 30k, 3 seeds. The network row trains the shared default of `headway train
        # siouxfalls --policy shared` unchanged (300k decisions; it starts at the minimum
        # headway and keeps the best of an evaluation per rollout): at 200k, with the learning
        # rate decaying over 200k, both seeds kept their untrained first evaluation.
        # The best-constant search gets the `-c best-constant` default (300 evaluations, about
        # 40 s): with 30 it never leaves the common grid on 76 links (docs/control-network.md).
        # The bounds: 60 gradient iterations from the minimum and the best constant, and CMA-ES
        # at 1,000 evaluations (docs/optimize.md, "Gradient").
        network=NetworkBudget(seeds=2, timesteps=300_000, constant_budget=300,
                              gradient_iterations=60, cma_budget=1000, test_days=10,
                              twin_seeds=1),
        notes=("minutes-scale: 100k decisions per Table 1 training run (200k on braess8-paper) "
               "and 30k per sweep run, where the paper trains 4M time steps (Training details)"),
    ),
    "paper": Budget(
        name="paper", seeds=5,
        train_timesteps={"*": 4_000_000, "braess8-paper": 10_000_000},
        hp="paper", mu_values=MU_VALUES, alpha_values=ALPHA_VALUES, cma_budget=6000,
        constant_budget=300, gif_frames=60, eval_freq=50_000,
        network=NetworkBudget(seeds=5, timesteps=300_000, constant_budget=300,
                              gradient_iterations=300, cma_budget=3000, test_days=10,
                              twin_seeds=5),
        notes=("the paper's step counts: 4M environment steps (Braess) and 10M (8-link) per "
               "training run with its PPO settings; hours per run at the --hp paper throughput of "
               "docs/benchmarks-training.md (benchmarks/bench_training.py), so meant for --jobs "
               "on a large machine or --backend ray"),
    ),
}

