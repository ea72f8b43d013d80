"""headway: mixed-autonomy traffic networks where the headway of autonomous cars sets link
capacity, drivers re-choose routes by exponential weights, and controllers set the headway.

Implements Ma & Mehr, "Learning to Influence Vehicles' Routing in Mixed-Autonomy Networks by
Dynamically Controlling the Headway of Autonomous Cars", ICRA 2023. Importing this package is
light: torch, Stable-Baselines3 and matplotlib load only when a function needs them.
"""

from headway.dynamics import (
    Params,
    Rollout,
    State,
    StepOutput,
    Summary,
    initial_state,
    make_params,
    rollout,
    step,
)
from headway.env import make_env, register_envs
from headway.network import Network, enumerate_paths
from headway.scenario import Scenario, ScenarioError, builtin_names, load_scenario

__version__ = "0.1.0"

__all__ = [
    "Network",
    "Params",
    "Rollout",
    "Scenario",
    "ScenarioError",
    "State",
    "StepOutput",
    "Summary",
    "builtin_names",
    "enumerate_paths",
    "initial_state",
    "load_scenario",
    "make_env",
    "make_params",
    "register_envs",
    "rollout",
    "step",
]

register_envs()
