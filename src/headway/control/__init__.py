"""Controllers of the AV headway, their evaluation against the paper's baselines, and the
open-loop reference optimisers. Imports :mod:`headway.core` only (docs/architecture.md)."""
