"""Reinforcement-learning environments of AV-headway control: options, observation and action
spaces, the batched episode core, the Gymnasium environment, the SB3 vector environments, the
per-link agents and their PettingZoo environment, and the registration. Imports
:mod:`headway.core` and :mod:`headway.control` only (docs/architecture.md);
:mod:`headway.envs.vec_env` imports Stable-Baselines3, :mod:`headway.envs.parallel_env`
PettingZoo."""
