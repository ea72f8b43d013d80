"""The differentiable twin of the dynamics (docs/model.md, "The differentiable twin"): the
model of :mod:`headway.core` (eqs. 1-8, both link models, the node model, route choice,
origin queues, demand) as array expressions (:mod:`headway.twin.step`), run by JAX
(:mod:`headway.twin.jax_twin`, the default: compiled, with bounded-memory reverse-mode
gradients) or PyTorch (:mod:`headway.twin.torch_twin`). The compiled kernel stays the forward
engine; the twin gives TTT's exact gradient with respect to every link's headway at every step.

Importing this package imports neither JAX nor torch; :func:`make_twin` does.
"""

from __future__ import annotations

from typing import Any, Literal

from headway.core.arrays.params import Params, as_params
from headway.core.scenarios.scenario import Scenario

__all__ = ["make_twin"]


def make_twin(scenario_or_params: Scenario | Params,
              backend: Literal["jax", "torch"] = "jax") -> Any:
    """The twin of a scenario's dynamics: ``twin.ttt_veh_h(headway_m)``,
    ``twin.ttt_and_grad(headway_m)`` and ``twin.records(headway_m)`` on per-step headways
    (B, T, L) [m] (:class:`headway.twin.jax_twin.JaxTwin`)."""
    from headway.twin.tables import twin_tables

    tables = twin_tables(as_params(scenario_or_params))
    if backend == "jax":
        from headway.twin.jax_twin import JaxTwin

        return JaxTwin(tables)
    if backend == "torch":
        from headway.twin.torch_twin import TorchTwin

        return TorchTwin(tables)
    raise ValueError(f"backend must be 'jax' or 'torch', got {backend!r}")
