"""Figures and network drawings. matplotlib is imported only inside the functions that draw.
Imports :mod:`headway.core` only (docs/architecture.md)."""
