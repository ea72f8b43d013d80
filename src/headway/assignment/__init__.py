"""Static assignment on TNTP networks: the TNTP readers and a user equilibrium by the paper's
exponential-weights route choice (docs/assignment.md). Imports only :mod:`headway.core`."""
