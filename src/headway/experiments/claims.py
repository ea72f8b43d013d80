"""The claims the reproduction report makes about learned policies, each computed from the
results it reads: how many seeds stand behind an entry, how each scored policy was chosen, and
where a learned policy loses to a baseline (:mod:`headway.experiments.report` words the rest).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["BASELINE_LABELS", "fmt", "losses", "seed_count", "seeds_sentence",
           "selection_text", "span", "sweep_losses"]


def fmt(x: float, nd: int = 2) -> str:
    """``x`` with ``nd`` decimals, ``n/a`` when missing or not finite."""
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def span(values: list[int]) -> str:
    """``"512"`` or ``"512–1,024"``."""
    lo, hi = min(values), max(values)
    return f"{lo:,}" if lo == hi else f"{lo:,}–{hi:,}"


def seed_count(values: list[int]) -> str:
    """``"3 seeds"``, ``"2–3 seeds"`` or ``"one seed"``: how many results each entry holds."""
    lo, hi = min(values, default=0), max(values, default=0)
    if hi <= 1:
        return "one seed" if hi == 1 else "no seed"
    return f"{lo} seeds" if lo == hi else f"{lo}–{hi} seeds"


def seeds_sentence(table: list[int], sweep: list[int], network: list[int]) -> str:
    """The seeds behind each learned entry, as counted in the results (not the budget's plan):
    ``table``, ``sweep`` and ``network`` hold the count of each Table 1, sweep and network-row
    entry (the network row's without a run left out)."""
    if max(table + sweep + network, default=0) < 2:
        return "one seed per entry (no spread to show)"
    text = f"{seed_count(table)} per Table 1 entry, {seed_count(sweep)} per sweep entry"
    if network:
        text += f", {seed_count(network)} per network-row entry"
    return text + "; mean ± std (seeds) over them"


def losses(who: str, mean: float, e: dict[str, Any]) -> str:
    """Where a learned policy's mean TTT is above a baseline's, in words, or that it is not."""
    if not np.isfinite(mean):
        return ""
    refs = [(label, e[k]) for k, label in BASELINE_LABELS if k in e and np.isfinite(e[k])]
    worse = [f"{label} ({fmt(v)} veh·h)" for label, v in refs if mean > v + 1e-9]
    if not worse:
        return f"{who} ({fmt(mean)} veh·h) is at or below every baseline."
    return f"{who} ({fmt(mean)} veh·h) loses to: {', '.join(worse)}."


#: The baselines a learned policy is compared with, and their names in the report.
BASELINE_LABELS = (("uniform", "uniform headway"), ("minimum", "minimum headway"),
                    ("best_global", "best global headway"),
                    ("best_constant", "best constant per link"), ("feedback", "feedback rule"),
                    ("cmaes", "CMA-ES schedule"))


def selection_text(runs: list[dict[str, Any]]) -> str:
    """The seeds of a learned entry and how each scored policy was chosen."""
    if not runs:
        return ""
    seeds = sorted(int(r["spec"]["seed"]) for r in runs)
    parts = [f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"]
    chosen = [r for r in runs if "selected_at_timesteps" in r]
    if chosen:
        counts = [int(r["selection_evaluations"]) for r in chosen]
        untrained = sorted(int(r["spec"]["seed"]) for r in chosen
                           if int(r["selected_at_timesteps"]) == 0)
        if max(counts) == 1:
            parts.append("each scored on the nominal episode after training (one evaluation, "
                         "no selection)")
        else:
            parts.append(f"each scored with its best checkpoint, the lowest TTT of "
                         f"{span(counts)} deterministic evaluations on the nominal episode, "
                         "the same episode it is scored on (an optimistic score)")
        if untrained:
            parts.append(f"for seed{'s' if len(untrained) > 1 else ''} "
                         f"{', '.join(map(str, untrained))} that is the untrained policy "
                         "(0 steps)")
    return "; ".join(parts)


def sweep_losses(entries: list[dict[str, Any]], symbol: str) -> str:
    """At how many of the sweep's values the learned policy's mean TTT is above each
    baseline."""
    means = [e["learned_mean"] for e in entries]
    n = sum(np.isfinite(m) for m in means)
    if not n:
        return ""
    parts = []
    for k, label in BASELINE_LABELS:
        worse = sum(bool(np.isfinite(m) and np.isfinite(e.get(k, np.nan))
                         and m > e[k] + 1e-9) for m, e in zip(means, entries, strict=True))
        if worse:
            where = f"every {symbol}" if worse == n else f"{worse} of the {n} {symbol} values"
            parts.append(f"{label} at {where}")
    if not parts:
        return f"The learned policy's mean TTT is at or below every baseline at every {symbol}."
    return "The learned policy's mean TTT is above that of: " + ", ".join(parts) + "."
