"""headway: mixed-autonomy traffic networks where the headway of autonomous cars sets link
capacity, drivers re-choose routes by exponential weights, and controllers set the headway.

Implements Ma & Mehr, "Learning to Influence Vehicles' Routing in Mixed-Autonomy Networks by
Dynamically Controlling the Headway of Autonomous Cars", ICRA 2023. Importing this package is
light: torch, Stable-Baselines3 and matplotlib load only when a function needs them. The
layout of the subpackages is described in docs/architecture.md.
"""

from headway.core.builtins import builtin_names
from headway.core.dynamics import Rollout, Summary, advance, initial_state, rollout, step
from headway.core.network import Network
from headway.core.params import Params, make_params
from headway.core.parse import load_scenario
from headway.core.paths import PathTable, k_shortest_paths
from headway.core.scenario import Scenario
from headway.core.spec import ScenarioError
from headway.core.state import IntervalTotals, State, StepOutput
from headway.envs.gym_env import make_env
from headway.envs.registration import make_parallel_env, register_envs

__version__ = "0.1.0"

__all__ = [
    "IntervalTotals",
    "Network",
    "Params",
    "PathTable",
    "Rollout",
    "Scenario",
    "ScenarioError",
    "State",
    "StepOutput",
    "Summary",
    "advance",
    "builtin_names",
    "k_shortest_paths",
    "initial_state",
    "load_scenario",
    "make_env",
    "make_parallel_env",
    "make_params",
    "register_envs",
    "rollout",
    "step",
]

register_envs()
