"""Search for Braess-like scenarios, where giving AVs the minimum headway raises TTT.

The paper's motivation (Mehr & Horowitz 2018-19) is that more capacity can make selfish routing
worse. On `braess-paper` it does not happen in this model (minimum headway beats uniform by 2.6%,
as in the authors' notebook). This module searches variants of `braess-paper` systematically:

1. **Random search** over a documented space (:class:`SearchSpace`): lanes and length of each
   of the five links, the demand level, the rationality mu = mu^a = mu^h and the initial load.
   Every variant is simulated twice in one batched rollout, with uniform headway (AV = human)
   and with the minimum headway on every link; the score is the TTT increase of minimum over
   uniform [%]. Every link stays controllable: the loss comes from the capacity increase itself.
2. **Simplification** of the best candidates: each parameter that differs from `braess-paper` is
   put back to its `braess-paper` value, in turn, whenever the increase stays at least
   ``keep_fraction`` of what it was, so that the shipped scenario differs from the paper's in as
   few ways as possible (the "clearest" case).

``headway paradox`` runs it and writes the ranked candidates and the best one as a scenario file;
the built-in `braess-paradox` is its result (see docs/paradox.md for the command and figures).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from headway.control.evaluation import baselines, improvement_pct
from headway.core.files import atomic_write_json, atomic_write_text, csv_text, staged_folder
from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import LinkModel, ScenarioError
from headway.core.scenarios.write import scenario_to_toml


@dataclass(frozen=True)
class SearchSpace:
    """Values the random search draws from (uniformly; mu log-uniformly).

    Attributes:
        lanes: lanes of each link [lanes]; jam density is ``jam_per_lane_vpm`` x lanes.
        lengths_m: length of each link [m].
        demand_scales: multiplier of the braess-paper demand profile [-].
        mu_range: (low, high) of mu [1/s], drawn log-uniformly.
        initial_load: multiplier of braess-paper's initial densities [-].
        jam_per_lane_vpm: jam density per lane [veh/m/lane] (braess-paper: 1 on links 2 and 4).
    """

    lanes: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 6.0, 10.0)
    lengths_m: tuple[float, ...] = (500.0, 1000.0, 2000.0, 4000.0, 8000.0)
    demand_scales: tuple[float, ...] = (0.05, 0.1, 0.2, 0.5, 1.0)
    mu_range: tuple[float, float] = (1e-3, 1.0)
    initial_load: tuple[float, ...] = (0.0, 0.5, 1.0)
    jam_per_lane_vpm: float = 1.0
    link_model: LinkModel = "paper"
    """``"paper"`` or ``"ctm"``; with ``"ctm"`` every link gets one cell per ``ctm_cell_m``."""
    ctm_cell_m: float = 500.0


@dataclass(frozen=True)
class Variant:
    """One point of the search space (per-link tuples follow braess-paper's link order)."""

    lanes: tuple[float, ...]
    lengths_m: tuple[float, ...]
    demand_scale: float
    mu: float
    initial_load: float

    def as_dict(self) -> dict[str, object]:
        return {
            "lanes": list(self.lanes), "lengths_m": list(self.lengths_m),
            "demand_scale": self.demand_scale, "mu": self.mu, "initial_load": self.initial_load,
        }


@dataclass(frozen=True)
class Candidate:
    """A simulated variant: TTT [veh·h] under uniform and minimum headway."""

    variant: Variant
    ttt_uniform_veh_h: float
    ttt_minimum_veh_h: float

    @property
    def increase_pct(self) -> float:
        """TTT increase of minimum headway over uniform [%] (positive = Braess-like loss)."""
        # + 0.0: no -0.0 (printed "-0.00") when the two are equal.
        return -improvement_pct(self.ttt_minimum_veh_h, self.ttt_uniform_veh_h) + 0.0

    def as_dict(self) -> dict[str, object]:
        return {
            **self.variant.as_dict(), "ttt_uniform_veh_h": self.ttt_uniform_veh_h,
            "ttt_minimum_veh_h": self.ttt_minimum_veh_h, "increase_pct": self.increase_pct,
        }


@dataclass
class SearchResult:
    """Ranked candidates (largest increase first) and the simplified best one."""

    ranked: list[Candidate]
    best: Candidate
    simplified_from: Candidate
    samples: int
    invalid: int
    seconds: float
    seed: int
    space: SearchSpace = field(default_factory=SearchSpace)


def base_variant(base: Scenario) -> Variant:
    """The variant that reproduces ``base`` (demand, mu and load multipliers of 1)."""
    return Variant(
        lanes=tuple(lk.lanes for lk in base.links),
        lengths_m=tuple(lk.length_m for lk in base.links),
        demand_scale=1.0, mu=base.route_choice.mu_human, initial_load=1.0,
    )


def build_scenario(base: Scenario, v: Variant, space: SearchSpace, name: str = "") -> Scenario:
    """``base`` with the variant applied. Jam density = lanes x ``jam_per_lane_vpm`` on links
    whose lanes changed; initial vehicles keep the base link's density x ``initial_load``."""
    links = []
    for lk, lanes, length in zip(base.links, v.lanes, v.lengths_m, strict=True):
        jam = lk.jam_density_vpm if lanes == lk.lanes else lanes * space.jam_per_lane_vpm
        scale = v.initial_load * length / lk.length_m
        cells = max(1, round(length / space.ctm_cell_m)) if space.link_model == "ctm" else 1
        links.append(replace(
            lk, lanes=lanes, length_m=length, jam_density_vpm=jam, cells=cells,
            initial_av=lk.initial_av * scale, initial_human=lk.initial_human * scale,
        ))
    demand = tuple(
        replace(d, rates_vps=tuple(r * v.demand_scale for r in d.rates_vps)) for d in base.demand
    )
    rc = replace(base.route_choice, mu_human=v.mu, mu_av=v.mu)
    sim = replace(base.simulation, link_model=space.link_model)
    return base.with_changes(
        name=name or base.name, links=tuple(links), demand=demand, route_choice=rc,
        simulation=sim,
    )


def evaluate_variant(base: Scenario, v: Variant, space: SearchSpace) -> Candidate:
    """Simulate uniform and minimum headway in one batched rollout (B = 2)."""
    b = baselines(build_scenario(base, v, space))
    return Candidate(v, b.uniform.ttt_veh_h, b.minimum.ttt_veh_h)


def _draw(rng: np.random.Generator, n_links: int, space: SearchSpace) -> Variant:
    lo, hi = space.mu_range
    return Variant(
        lanes=tuple(float(x) for x in rng.choice(space.lanes, size=n_links)),
        lengths_m=tuple(float(x) for x in rng.choice(space.lengths_m, size=n_links)),
        demand_scale=float(rng.choice(space.demand_scales)),
        mu=float(math.exp(rng.uniform(math.log(lo), math.log(hi)))),
        initial_load=float(rng.choice(space.initial_load)),
    )


def _reset_link(v: Variant, ref: Variant, i: int, field_name: str) -> Variant:
    """``v`` with link ``i``'s ``lanes`` or ``lengths_m`` put back to ``ref``'s value."""
    values: tuple[float, ...] = getattr(v, field_name)
    changed = values[:i] + (getattr(ref, field_name)[i],) + values[i + 1:]
    return replace(v, lanes=changed) if field_name == "lanes" else replace(v, lengths_m=changed)


def simplify(
    base: Scenario, cand: Candidate, space: SearchSpace, keep_fraction: float = 0.8
) -> Candidate:
    """Put parameters back to the base values one at a time while the TTT increase stays at
    least ``keep_fraction`` of the candidate's."""
    ref = base_variant(base)
    current = cand
    floor = keep_fraction * cand.increase_pct
    moves: list[Callable[[Variant], Variant]] = []
    for i in range(len(ref.lanes)):
        moves.append(functools.partial(_reset_link, ref=ref, i=i, field_name="lanes"))
        moves.append(functools.partial(_reset_link, ref=ref, i=i, field_name="lengths_m"))
    moves += [
        lambda v: replace(v, demand_scale=ref.demand_scale),
        lambda v: replace(v, mu=ref.mu),
        lambda v: replace(v, initial_load=ref.initial_load),
    ]
    for move in moves:
        trial = move(current.variant)
        if trial == current.variant:
            continue
        try:
            c = evaluate_variant(base, trial, space)
        except ScenarioError:
            continue
        if c.increase_pct >= floor:
            current = c
    return current


def search(
    samples: int = 2000, seed: int = 0, space: SearchSpace | None = None,
    base: Scenario | None = None, top: int = 20, keep_fraction: float = 0.8,
    progress: Callable[[int, int], None] | None = None,
) -> SearchResult:
    """Random search then simplification (module docstring). Deterministic for a seed."""
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    space = space or SearchSpace()
    base = base or load_scenario("braess-paper")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    found: list[Candidate] = []
    invalid = 0
    for i in range(samples):
        v = _draw(rng, len(base.links), space)
        try:
            found.append(evaluate_variant(base, v, space))
        except ScenarioError:
            invalid += 1  # e.g. initial vehicles above storage: not a scenario
        if progress:
            progress(i + 1, samples)
    if not found:
        raise RuntimeError("no valid variant in the sample; widen the search space")
    found.sort(key=lambda c: -c.increase_pct)
    best_raw = found[0]
    simplified = simplify(base, best_raw, space, keep_fraction)
    return SearchResult(
        ranked=found[:top], best=simplified, simplified_from=best_raw, samples=samples,
        invalid=invalid, seconds=time.perf_counter() - t0, seed=seed, space=space,
    )


def write_search_folder(out: Path, result: SearchResult, link_model: str, force: bool) -> bool:
    """``headway paradox``'s files in ``out``, whole or not at all (the run-folder rule of
    :func:`headway.core.files.staged_folder`): ``candidates.csv`` (the ranked candidates, TTT
    [veh·h], lengths [m]), ``search.json`` and, when the best candidate's minimum headway
    raises TTT, that variant as ``braess-paradox.toml``. Returns whether the scenario was
    written."""
    best = result.best
    rows = [
        [f"{c.increase_pct:.4f}", f"{c.ttt_uniform_veh_h:.4f}", f"{c.ttt_minimum_veh_h:.4f}",
         " ".join(f"{x:g}" for x in c.variant.lanes),
         " ".join(f"{x:g}" for x in c.variant.lengths_m), c.variant.demand_scale,
         f"{c.variant.mu:.5g}", c.variant.initial_load]
        for c in result.ranked
    ]
    with staged_folder(out, force) as tmp:
        atomic_write_text(tmp / "candidates.csv", csv_text(
            ["increase_pct", "ttt_uniform_veh_h", "ttt_minimum_veh_h", "lanes", "lengths_m",
             "demand_scale", "mu", "initial_load"], rows))
        atomic_write_json(tmp / "search.json", {
            "samples": result.samples, "seed": result.seed, "link_model": link_model,
            "seconds": result.seconds, "invalid": result.invalid,
            "best_raw": result.simplified_from.as_dict(), "best": best.as_dict(),
        })
        if best.increase_pct <= 0:
            return False
        sc = build_scenario(load_scenario("braess-paper"), best.variant, result.space,
                            "braess-paradox")
        sc = sc.with_changes(description=(
            "Braess-like loss: the minimum AV headway raises TTT above uniform "
            "(found by `headway paradox`)"))
        note = (f"Found by: headway paradox --samples {result.samples} --seed {result.seed} "
                f"--link-model {link_model}\nTTT uniform {best.ttt_uniform_veh_h:.2f} veh·h, "
                f"minimum {best.ttt_minimum_veh_h:.2f} veh·h ({best.increase_pct:+.2f}%).\n"
                "See docs/paradox.md for the search and the mechanism.")
        atomic_write_text(tmp / "braess-paradox.toml", scenario_to_toml(sc, note))
    return True
