"""Experiments: reproducing the paper's results section (budgets, the plan of runs, a resumable
parallel runner, the executor, the report) and the search for Braess-like scenarios. Imports
every layer below it except the CLI (docs/architecture.md)."""
