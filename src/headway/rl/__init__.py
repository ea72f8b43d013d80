"""Learning headway policies with Stable-Baselines3: presets, run configuration, the policy file
format and its controller, checkpoints, the training run, and controller specs of every kind.
Imports :mod:`headway.core`, :mod:`headway.control` and :mod:`headway.envs`
(docs/architecture.md); torch and SB3 only inside the functions that need them."""
