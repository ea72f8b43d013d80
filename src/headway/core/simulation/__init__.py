"""The dynamics and what they return: ``State`` and the step outputs (``state``), the pure
batched ``step``, ``advance`` and ``rollout`` (``dynamics``), the run-folder series and per-link
state (``series``), headway-schedule CSV files (``schedule``) and the trip statistics of a
rollout (``trips``). The top room of :mod:`headway.core` (docs/architecture.md)."""
