"""headway: mixed-autonomy traffic networks where the headway of autonomous cars sets link
capacity, drivers re-choose routes by exponential weights, and controllers set the headway.

Implements Ma & Mehr, "Learning to Influence Vehicles' Routing in Mixed-Autonomy Networks by
Dynamically Controlling the Headway of Autonomous Cars", ICRA 2023. Importing this package is
light: torch, Stable-Baselines3 and matplotlib load only when a function needs them. The
layout of the subpackages is described in docs/architecture.md.
"""

from headway.core.arrays.network import Network
from headway.core.arrays.params import Params, make_params
from headway.core.scenarios.builtins import builtin_names
from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.paths import PathTable, k_shortest_paths
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import ScenarioError
from headway.core.simulation.dynamics import Rollout, Summary, advance, initial_state, rollout, step
from headway.core.simulation.state import IntervalTotals, State, StepOutput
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
