"""The reproduction report: results.json, figures, report.md and a self-contained report.html.

Built only from the per-run result files of :mod:`headway.experiments.execute`, so it can be
rebuilt without rerunning anything. Every sentence with a number or a finding is computed from
this run's results, or names the document and the command that measured it; every comparison
with the paper states whether we agree.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from headway.control.evaluation import improvement_pct
from headway.core.arrays.params import make_params
from headway.core.files import atomic_write_json, atomic_write_text
from headway.core.scenarios.parse import load_scenario
from headway.experiments.budgets import (
    NETWORK_SCENARIOS,
    PAPER_TABLE1,
    PAPER_TIME_FACTOR,
    SWEEP_SCENARIO,
    TABLE_SCENARIOS,
    Budget,
)
from headway.experiments.claims import (
    fmt,
    losses,
    seeds_sentence,
    selection_text,
    span,
    sweep_losses,
)
from headway.experiments.render import Block, render_html, render_markdown
from headway.experiments.runner import RunSpec
from headway.viz import maps, plots

__all__ = ["build_report", "mean_std", "versions"]


class _Style:
    """How the report words its numbers: a spread only with more than one seed, verdicts
    (agrees / disagrees, shares of a bound) only at a budget that can support them."""

    def __init__(self, budget: Budget) -> None:
        self.conclusive = budget.conclusive

    def pm(self, mean: float, std: float, n: int, nd: int = 2) -> str:
        """``mean ± std (n)`` over the ``n`` seeds the results hold, or the mean alone with one
        (no spread to show)."""
        return fmt(mean, nd) if n < 2 else f"{fmt(mean, nd)} ± {fmt(std, nd)} ({n})"

    def verdict(self, agrees: bool) -> str:
        """`` (agrees)`` / `` (disagrees)``, or nothing at an inconclusive budget."""
        if not self.conclusive:
            return ""
        return " (agrees)" if agrees else " (disagrees)"


def _pair(values: Any) -> tuple[float, float]:
    """A (mean, std) pair as stored in an entry."""
    mean, std = values
    return float(mean), float(std)


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation; NaN for an empty list."""
    if not values:
        return float("nan"), float("nan")
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std())


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("headway", "numpy", "numba", "scipy", "gymnasium", "stable_baselines3", "torch",
                "cma"):
        try:
            out[pkg] = importlib.metadata.version(pkg.replace("_", "-"))
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


class _Results:
    """Look-up of finished runs by (kind, scenario, mu, alpha)."""

    def __init__(self, specs: list[RunSpec], results: dict[str, dict[str, Any]]) -> None:
        self.by_key: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
        for s in specs:
            r = results.get(s.run_id)
            if r is not None:
                self.by_key.setdefault((s.kind, s.scenario, s.mu, s.av_share), []).append(r)

    def get(self, kind: str, scenario: str, mu: float | None = None,
            alpha: float | None = None) -> list[dict[str, Any]]:
        return self.by_key.get((kind, scenario, mu, alpha), [])

    def runs(self, kind: str) -> list[dict[str, Any]]:
        """Every finished run of ``kind``, on any scenario variant."""
        return [r for key, rs in self.by_key.items() if key[0] == kind for r in rs]

    def all_runs(self) -> list[dict[str, Any]]:
        """Every finished run."""
        return [r for rs in self.by_key.values() for r in rs]

    def entry(self, scenario: str, mu: float | None = None,
              alpha: float | None = None) -> dict[str, Any]:
        """TTT [veh·h] of every controller on one scenario variant."""
        base = self.get("baselines", scenario, mu, alpha)
        const = self.get("best_constant", scenario, mu, alpha)
        cma = self.get("cmaes", scenario, mu, alpha)
        grad = self.get("gradient", scenario, mu, alpha)
        learned = [r["ttt_veh_h"] for r in self.get("train", scenario, mu, alpha)]
        shared = [r["ttt_veh_h"] for r in self.get("train_shared", scenario, mu, alpha)]
        twin = [r["ttt_veh_h"] for r in self.get("train_twin", scenario, mu, alpha)]
        one = {kind: (runs[0]["ttt_veh_h"] if runs else float("nan")) for kind, runs in (
            (k, self.get(k, scenario, mu, alpha)) for k in ("best_global", "feedback"))}
        e: dict[str, Any] = {
            "uniform": base[0]["uniform"]["ttt_veh_h"] if base else float("nan"),
            "minimum": base[0]["minimum"]["ttt_veh_h"] if base else float("nan"),
            "best_constant": const[0]["ttt_veh_h"] if const else float("nan"),
            "cmaes": cma[0]["ttt_veh_h"] if cma else float("nan"),
            "gradient": grad[0]["ttt_veh_h"] if grad else float("nan"),
            "learned": learned,
            "shared": shared,
            "twin": twin,
            **one,
        }
        e["learned_mean"], e["learned_std"] = mean_std(learned)
        e["shared_mean"], e["shared_std"] = mean_std(shared)
        e["twin_mean"], e["twin_std"] = mean_std(twin)
        for ref in ("uniform", "minimum"):
            imps = [improvement_pct(x, e[ref]) for x in learned]
            e[f"learned_vs_{ref}_pct"] = mean_std(imps)
            e[f"cmaes_vs_{ref}_pct"] = improvement_pct(e["cmaes"], e[ref])
        return e


def _minimum_effect(e: dict[str, Any]) -> str:
    """How the minimum headway changes TTT against uniform, in words, from this run."""
    change = -improvement_pct(e["minimum"], e["uniform"])
    if not np.isfinite(change):
        return "could not be compared (a baseline run is missing)"
    if change > 0:
        return f"raises TTT by {change:.2f}% over uniform"
    return f"lowers TTT by {-change:.2f}% below uniform"


def _agreement_table1(name: str, e: dict[str, Any], style: _Style) -> str:
    """Our Table 1 row beside the paper's; with a conclusive budget, whether we agree."""
    ours_u = e["learned_vs_uniform_pct"][0]
    ours_m = e["learned_vs_minimum_pct"][0]
    bound_u, bound_m = e["cmaes_vs_uniform_pct"], e["cmaes_vs_minimum_pct"]
    parts = []
    if name in PAPER_TABLE1:
        pu, pm = PAPER_TABLE1[name]
        text = (f"Paper: {pu:+.2f}% vs uniform, {pm:+.2f}% vs minimum. Ours: {ours_u:+.2f}% and "
                f"{ours_m:+.2f}%.")
        if style.conclusive:
            agree_u = np.sign(ours_u) == np.sign(pu)
            agree_m = np.sign(ours_m) == np.sign(pm)
            text += (f" Direction vs uniform: {'agrees' if agree_u else 'disagrees'}; "
                     f"vs minimum: {'agrees' if agree_m else 'disagrees'}.")
        parts.append(text)
    parts.append(
        f"The CMA-ES open-loop schedule improves {bound_u:+.2f}% on uniform and {bound_m:+.2f}% "
        f"on minimum."
    )
    beats = np.isfinite(e["learned_mean"]) and e["learned_mean"] < e["cmaes"] - 1e-9
    if style.conclusive and beats:
        parts.append(
            "The learned policy beats that schedule: on a deterministic scenario a policy is "
            "equivalent to the open-loop schedule it produces, so CMA-ES stopped at a local "
            "optimum here and is not a bound."
        )
    elif style.conclusive and np.isfinite(bound_u) and bound_u > 1e-9:
        parts.append(
            f"On this deterministic scenario the schedule bounds what a policy can reach (if "
            f"CMA-ES found the optimum); the policy reaches {100 * ours_u / bound_u:.0f}% of its "
            f"improvement over uniform."
        )
    if name == "braess-paper" and e["minimum"] < e["uniform"]:
        if style.conclusive:
            parts.append(
                "Why we differ from the paper: in our implementation of the paper's equations "
                f"the minimum headway {_minimum_effect(e)} on this network (the authors' "
                "published notebook shows the same direction, docs/model.md), so there is no "
                "Braess-like loss for the policy to avoid; the paper's 11.16% over minimum "
                f"cannot appear when the best schedule itself is only {bound_m:+.2f}% better "
                "than minimum.")
        else:
            parts.append(f"The minimum headway {_minimum_effect(e)} on this network (both "
                         "baselines are exact simulations, whatever the budget).")
    if name == "braess8-paper":
        parts.append("The 8-link network is our reconstruction (its figure is missing from the "
                     "paper's source; docs/scenarios.md), so only the qualitative comparison is "
                     "meaningful.")
    if name == "braess-paradox":
        parts.append(f"Our Braess-like case (docs/paradox.md): the minimum headway "
                     f"{_minimum_effect(e)}.")
    return " ".join(parts)


def _trend(values: list[float]) -> float:
    """Spearman-like sign of a trend: correlation of ranks with position (-1..1)."""
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    if ok.sum() < 3:
        return float("nan")
    r = np.argsort(np.argsort(v[ok]))
    pos = np.arange(ok.sum())
    return float(np.corrcoef(r, pos)[0, 1])


def _header(budget: Budget, res: _Results, command: str, wall_s: float,
            runs_reused: int, style: _Style) -> list[Block]:
    blocks = [Block("h1", "headway: reproduction of Ma & Mehr (ICRA 2023)")]
    if not budget.conclusive:
        blocks.append(Block("p", f"**The {budget.name} budget is too small to conclude "
                                 "anything**: it checks that the pipeline runs end to end. "
                                 "The numbers below are not findings, so the report draws no "
                                 "comparison with the paper from them."))
    runs = res.all_runs()
    compute_s = sum(float(r.get("wall_s", 0.0)) for r in runs)
    timing = (f"Compute: {compute_s / 60:.1f} min, summed over the {len(runs)} runs (each "
              f"run's own wall time); this invocation took {wall_s / 60:.1f} min")
    timing += (f" and read {runs_reused} finished run(s) from an earlier one." if runs_reused
               else ".")
    seeds = seeds_sentence(
        [len(res.get("train", n)) for n in TABLE_SCENARIOS],
        [len(res.get("train", SWEEP_SCENARIO, mu=v)) for v in budget.mu_values]
        + [len(res.get("train", SWEEP_SCENARIO, alpha=v)) for v in budget.alpha_values],
        [len(res.get("train_shared", n)) for n in NETWORK_SCENARIOS
         if res.get("train_shared", n)])
    blocks += [
        Block("p", f"Command: `{command}`. Budget: **{budget.name}** ({budget.notes}). "
                   f"{timing} Machine: {platform.machine()} with {os.cpu_count()} cores, "
                   f"Python {platform.python_version()}."),
        Block("p", _budgets_used(budget, res) + f" Learned policies: {seeds}."),
        Block("p", "Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()) + "."),
        Block("p", "TTT is the total travel time including origin queues [veh·h]; improvements "
                   "are (baseline − controller) / baseline × 100. Learned policies are evaluated "
                   "deterministically on the nominal scenario."),
    ]
    return blocks


def _budgets_used(budget: Budget, res: _Results) -> str:
    """The work each method did, as the runs recorded it: evaluations of every optimiser,
    decisions of every training run (PPO trains whole rollouts, so it may exceed the budget)."""
    parts = []
    for kind, label, planned in (
            ("best_constant", "best constant per link", budget.constant_budget),
            ("cmaes", "CMA-ES schedule", budget.cma_budget),
            ("best_global", "best global headway", None),
            ("gradient", "gradient schedule (value + gradient of each start)", None)):
        done = [int(r["evaluations"]) for r in res.runs(kind) if "evaluations" in r]
        if not done:
            continue
        text = f"{label} {span(done)} evaluations"
        if kind == "cmaes":
            start = [int(r["constant_evaluations"]) for r in res.runs(kind)
                     if "constant_evaluations" in r]
            if start:
                text = (f"{label} {span([d - c for d, c in zip(done, start, strict=True)])} "
                        f"evaluations (+ {span(start)} for its best-constant start)")
        parts.append(text + (f" (budget {planned:,})" if planned is not None else ""))
    sentence = ("Optimisers (simulated episodes per run): " + "; ".join(parts) + ".") if parts \
        else ""
    trained = [int(r["timesteps"]) for kind in ("train", "train_shared") for r in res.runs(kind)
               if "timesteps" in r]
    target = f"{budget.timesteps('*'):,}" if len(set(budget.train_timesteps.values())) == 1 \
        else ", ".join(f"{k}: {v:,}" for k, v in budget.train_timesteps.items())
    if budget.sweep_timesteps:
        target = f"Table 1 {target}, the μ and α sweeps {budget.sweep_timesteps:,}"
    target += " decisions per run"
    if budget.network is not None:
        target += (f" (the network row's shared policy {budget.network.timesteps:,}; its "
                   f"best constant search {budget.network.constant_budget:,} evaluations)")
    if trained:
        sentence += (f" Training: PPO, `--hp {budget.hp}`, budget {target}; "
                     f"the runs trained {span(trained)} (whole rollouts of n_steps × n_envs "
                     "decisions).")
    return sentence.strip()


def _table1(res: _Results, summary: dict[str, Any], style: _Style) -> list[Block]:
    rows = []
    pm = style.pm
    for name in TABLE_SCENARIOS:
        e = res.entry(name)
        summary["table1"][name] = e
        pu, pmin = PAPER_TABLE1.get(name, (float("nan"), float("nan")))
        rows.append((
            name, fmt(e["uniform"]), fmt(e["minimum"]), fmt(e["best_global"]),
            fmt(e["best_constant"]), fmt(e["feedback"]), fmt(e["cmaes"]),
            pm(e["learned_mean"], e["learned_std"], len(e["learned"])),
            pm(*_pair(e["learned_vs_uniform_pct"]), len(e["learned"])), fmt(pu),
            pm(*_pair(e["learned_vs_minimum_pct"]), len(e["learned"])),
            fmt(pmin),
        ))
    blocks = [Block("h2", "Table 1: TTT under each controller"), Block("table", header=(
        "network", "uniform", "minimum", "best global", "best constant", "feedback",
        "CMA-ES schedule", "learned", "learned vs uniform [%]", "paper [%]",
        "learned vs minimum [%]", "paper [%]"), rows=tuple(rows))]
    shared = [n for n in TABLE_SCENARIOS if summary["table1"][n]["shared"]]
    if shared:
        t1 = summary["table1"]
        blocks.append(Block("table", header=("network", "shared per-link policy",
                                             "vs uniform [%]", "central policy"), rows=tuple(
            (n, pm(t1[n]["shared_mean"], t1[n]["shared_std"], len(t1[n]["shared"])),
             fmt(improvement_pct(t1[n]["shared_mean"], t1[n]["uniform"])),
             pm(t1[n]["learned_mean"], t1[n]["learned_std"], len(t1[n]["learned"])))
            for n in shared)))
    for name in TABLE_SCENARIOS:
        e = summary["table1"][name]
        blocks.append(Block("p", f"**{name}.** " + " ".join(filter(None, (
            _agreement_table1(name, e, style),
            (f"The learned policy: {selection_text(res.get('train', name))}."
             if e["learned"] else ""),
            losses("Its mean TTT", e["learned_mean"], e),
            losses("The shared policy's mean TTT", e["shared_mean"], e) if e["shared"] else "",
        )))))
    return blocks + _network_row(res, summary, style)


def _network_row(res: _Results, summary: dict[str, Any], style: _Style) -> list[Block]:
    """Table 1's network row: the baselines, the open-loop bounds (the gradient schedule and
    the CMA-ES schedule, where the budget runs them) and the shared per-link policy on a real
    network; the policy's gain over the minimum headway as a share of the bound's."""
    rows, notes = [], []
    for name in NETWORK_SCENARIOS:
        e = res.entry(name)
        if not np.isfinite(e["uniform"]):
            continue
        summary["network"][name] = e
        gain = e["uniform"] - e["best_constant"]
        share = 100.0 * (e["uniform"] - e["shared_mean"]) / gain if gain > 0 else float("nan")
        e["shared_share_of_best_constant_pct"] = share
        bounds = [e[k] for k in ("gradient", "cmaes") if np.isfinite(e[k])]
        e["bound"] = min(bounds) if bounds else float("nan")
        room = e["minimum"] - e["bound"]
        way = 100.0 * (e["minimum"] - e["shared_mean"]) / room if room > 0 else float("nan")
        e["shared_way_to_bound_pct"] = way
        twin_way = 100.0 * (e["minimum"] - e["twin_mean"]) / room if room > 0 else float("nan")
        e["twin_way_to_bound_pct"] = twin_way
        shared, twin = ((fmt(e[f"{k}_mean"]) if len(e[k]) < 2
                         else f"{fmt(e[f'{k}_mean'])} ± {fmt(e[f'{k}_std'])}")
                        for k in ("shared", "twin"))
        rows.append((name, fmt(e["uniform"]), fmt(e["minimum"]), fmt(e["best_global"]),
                     fmt(e["best_constant"]), fmt(e["feedback"]), fmt(e["gradient"]),
                     fmt(e["cmaes"]), shared,
                     fmt(improvement_pct(e["shared_mean"], e["minimum"])), fmt(way, 0),
                     fmt(share, 0),
                     twin, fmt(twin_way, 0)))
        if np.isfinite(e["bound"]):
            which = "gradient" if e["bound"] == e["gradient"] else "CMA-ES"
            notes.append(f"**{name} bound.** The best open-loop schedule found ({which}, "
                         f"{fmt(e['bound'])} veh·h) is "
                         f"{fmt(improvement_pct(e['bound'], e['minimum']))}% below the minimum "
                         f"headway; the shared policy goes {fmt(way, 0)}% of the way from the "
                         "minimum to it.")
        runs = res.get("train_shared", name)
        note = f"**{name}.** The shared policy: {selection_text(runs)}. " + losses(
            "Its mean TTT", e["shared_mean"], e)
        if style.conclusive and np.isfinite(share):
            note += (f" It reaches {fmt(share, 0)}% of the best constant headway's improvement "
                     "over uniform.")
        notes.append(note)
        twin_runs = res.get("train_twin", name)
        if twin_runs:
            notes.append(
                f"**{name}, twin policy gradient.** The shared policy of `headway train {name} "
                f"--policy shared --algo twin`: {selection_text(twin_runs)}. "
                + losses("Its mean TTT", e["twin_mean"], e)
                + (f" It goes {fmt(twin_way, 0)}% of the way from the minimum to the bound."
                   if np.isfinite(twin_way) else "")
                + " On its own network it adds an open-loop base (an offset per link and "
                  "decision, trained by the same exact gradient) to the network's action, so "
                  "on the nominal day it is as good as an open-loop schedule, not better; on "
                  "another network the network alone acts (docs/control.md, \"The open-loop "
                  "base\").")
    if not rows:
        return []
    return [Block("p", "**Network row**: the shared per-link policy of `headway train SCENARIO "
                       "--policy shared` (PPO) and of `... --algo twin` (the twin policy "
                       "gradient) on a real network, against the baselines and two "
                       "open-loop bounds, the gradient schedule (`headway optimize --method "
                       "gradient`) and the CMA-ES schedule (TTT [veh·h]; no central policy at "
                       "this scale)."),
            Block("table", header=("network", "uniform", "minimum", "best global",
                                   "best constant", "feedback", "gradient schedule",
                                   "CMA-ES schedule", "shared policy (PPO)",
                                   "PPO vs minimum [%]", "PPO: % of the way to the bound",
                                   "PPO: % of best-constant improvement",
                                   "shared policy (twin)", "twin: % of the way to the bound"),
                  rows=tuple(rows)),
            *(Block("p", n) for n in notes)]


def _mu_finding(entries: list[dict[str, Any]], style: _Style) -> str:
    lo = min(e["uniform"] for e in entries)
    hi = max(e["uniform"] for e in entries)
    spread = -improvement_pct(hi, lo)  # how much higher the highest is [%]
    text = "Paper: TTT decreases and the improvement grows as μ increases."
    if style.conclusive:
        t = _trend([e["learned_mean"] for e in entries])
        g = _trend([e["learned_vs_uniform_pct"][0] for e in entries])
        text += (f" Ours: rank correlation of learned TTT with μ = {t:+.2f}"
                 f"{style.verdict(t < 0)}, of the improvement over uniform with μ = {g:+.2f}"
                 f"{style.verdict(g > 0)}.")
    text += (f" Over this μ range the uniform-headway TTT spans {fmt(lo)}–{fmt(hi)} veh·h "
             f"({fmt(spread)}% of its lowest value)")
    if spread < 1.0:
        return text + ", so on this network route choice moves TTT by under 1%, which limits " \
                      "what any headway policy can gain through it."
    return text + "."


def _alpha_finding(entries: list[dict[str, Any]], style: _Style) -> str:
    text = "Paper: the savings grow with the autonomy share, with more variance at low α."
    if not style.conclusive:
        return text
    g = _trend([e["learned_vs_uniform_pct"][0] for e in entries])
    text += f" Ours: rank correlation of the improvement over uniform with α = {g:+.2f}" \
            f"{style.verdict(g > 0)}"
    if max(len(e["learned"]) for e in entries) < 2:
        return text + "."
    stds = [e["learned_std"] for e in entries]
    return text + (f"; std over seeds at the lowest α {fmt(stds[0])} vs the highest "
                   f"{fmt(stds[-1])} veh·h.")


def _sweeps(budget: Budget, res: _Results, summary: dict[str, Any], out_dir: Path,
            fig_dir: Path, style: _Style) -> list[Block]:
    blocks = []
    for key, label, values, xlabel, logx in (
        ("mu_sweep", "TTT vs driver rationality μ (μ^a = μ^h)", budget.mu_values, "μ [1/s]", True),
        ("alpha_sweep", "TTT vs autonomy share α_OD", budget.alpha_values, "α_OD", False),
    ):
        blocks.append(Block("h2", label))
        entries = [
            res.entry(SWEEP_SCENARIO, mu=v) if key == "mu_sweep"
            else res.entry(SWEEP_SCENARIO, alpha=v) for v in values
        ]
        summary[key] = {f"{v:g}": e for v, e in zip(values, entries, strict=True)}
        path = fig_dir / f"{key}.png"
        plots.plot_sweep(
            list(values), [e["learned_mean"] for e in entries], [e["learned_std"] for e in entries],
            {"uniform": [e["uniform"] for e in entries], "minimum": [e["minimum"] for e in entries]},
            path, xlabel, f"{SWEEP_SCENARIO}: {label}", logx=logx,
            extra={"CMA-ES schedule": [e["cmaes"] for e in entries]},
            seeds=[len(e["learned"]) for e in entries],
        )
        blocks.append(Block("img", label, path=str(path.relative_to(out_dir))))
        blocks.append(Block("table", header=(
            xlabel, "uniform", "minimum", "CMA-ES", "learned", "learned vs uniform [%]"),
            rows=tuple((f"{v:g}", fmt(e["uniform"]), fmt(e["minimum"]), fmt(e["cmaes"]),
                        style.pm(e["learned_mean"], e["learned_std"], len(e["learned"])),
                        style.pm(*_pair(e["learned_vs_uniform_pct"]), len(e["learned"]))) for v, e in zip(
                            values, entries, strict=True))))
        finding = (_mu_finding(entries, style) if key == "mu_sweep"
                   else _alpha_finding(entries, style))
        blocks.append(Block("p", " ".join(filter(None, (
            finding, sweep_losses(entries, "μ" if key == "mu_sweep" else "α"))))))
    return blocks


def _heatmaps(res: _Results, out_dir: Path, fig_dir: Path) -> list[Block]:
    k = PAPER_TIME_FACTOR
    blocks = [Block("h2", "Density heat maps: constant vs learned headway (paper Fig. 5)"),
              Block("p", f"Time axes: these networks run 1 s steps where the paper's text uses "
                         f"one-minute steps, the same system with time rescaled by {k:g} "
                         "(docs/model.md), so the paper's 200 minutes are our 200 s = 3.3 min. "
                         f"Each heat map shows our minutes below and the paper's (× {k:g}) "
                         "above.")]
    for name in TABLE_SCENARIOS:
        params = make_params(load_scenario(name))
        base = res.get("baselines", name)
        learned = sorted(res.get("train", name), key=lambda r: r["spec"]["seed"])
        if not base or not learned:
            continue
        path = fig_dir / f"heatmap-{name}.png"
        plots.plot_heatmaps(
            [base[0]["uniform"]["density_ratio"], base[0]["minimum"]["density_ratio"],
             learned[0]["density_ratio"]],
            ["uniform constant headway", "minimum constant headway",
             f"learned headway (seed {learned[0]['spec']['seed']})"],
            params.network.link_ids, params.dt_s, path, name, paper_time_factor=k)
        blocks.append(Block("img", f"{name}: density / jam density", path=str(
            path.relative_to(out_dir))))
        hpath = fig_dir / f"headways-{name}.png"
        plots.plot_headways(np.asarray(learned[0]["headway_m"]), params.network.link_ids,
                            params.dt_s, hpath, f"{name}: AV headway chosen by the policy")
        blocks.append(Block("img", f"{name}: headway per link", path=str(
            hpath.relative_to(out_dir))))
    return blocks


def _viewer_links(res: _Results, out_dir: Path, summary: dict[str, Any]) -> list[Block]:
    """One run-viewer page per network of Table 1 (``DIR/viewer/<network>.html``): the uniform
    headway beside the first seed's learned policy (or beside the minimum headway, without a
    learned run), from the run folders the runs wrote."""
    from headway.viz.viewer import RunFolderError, read_run_folder, write_viewer

    links, notes = [], []
    summary["viewer_pages"] = {}
    for name in TABLE_SCENARIOS:
        base = res.get("baselines", name)
        learned = sorted(res.get("train", name), key=lambda r: r["spec"]["seed"])
        folders = [base[0]["uniform"].get("run_folder")] if base else []
        second = learned[0].get("run_folder") if learned else None
        if second is None and base:
            second = base[0]["minimum"].get("run_folder")
        folders.append(second)
        if len(folders) < 2 or None in folders:
            notes.append(name)
            continue
        page = out_dir / "viewer" / f"{name}.html"
        try:
            write_viewer([read_run_folder(f) for f in folders], page)
        except RunFolderError as exc:
            notes.append(f"{name} ({exc})")
            continue
        rel = str(page.relative_to(out_dir))
        summary["viewer_pages"][name] = rel
        what = "learned policy (seed 0)" if learned and learned[0].get("run_folder") else (
            "minimum headway")
        links.append(Block("link", f"{name}: uniform headway beside the {what}", path=rel))
    if not links and not notes:
        return []
    blocks = [Block("h2", "Run viewer"), Block(
        "p", "Each page plays a network's runs on its map, side by side on one clock (density, "
             "speed, flow, AV headway and AV share per link over time; docs/viewer.md). The "
             "pages sit in this folder beside the report.")] + links
    if notes:
        blocks.append(Block("p", "No viewer page for " + ", ".join(notes) + ": their runs "
                                 "wrote no run folder (results of an older version)."))
    return blocks


def _headway_maps(res: _Results, out_dir: Path, fig_dir: Path) -> list[Block]:
    """The shared policy's headway on the network map at a few times (first seed)."""
    blocks = []
    for name in (*NETWORK_SCENARIOS, *TABLE_SCENARIOS):
        runs = sorted(res.get("train_shared", name), key=lambda r: r["spec"]["seed"])
        if not runs:
            continue
        sc = load_scenario(name)
        path = fig_dir / f"headway-map-{name}.png"
        maps.plot_headway_map(sc, make_params(sc), np.asarray(runs[0]["headway_m"]), path,
                              title=f"{name}: AV headway of the shared policy "
                                    f"(seed {runs[0]['spec']['seed']})")
        blocks.append(Block("img", f"{name}: learned headway on the map",
                            path=str(path.relative_to(out_dir))))
    return ([Block("h2", "Learned headway on the network (shared per-link policy)")] + blocks
            if blocks else [])


def _networks(budget: Budget, res: _Results, out_dir: Path, fig_dir: Path) -> list[Block]:
    blocks = [Block("h2", "Networks and demand")]
    for name in TABLE_SCENARIOS:
        sc = load_scenario(name)
        npath = fig_dir / f"network-{name}.png"
        maps.plot_network(sc, make_params(sc).network, npath)
        blocks.append(Block("img", f"{name}: links and paths", path=str(npath.relative_to(out_dir))))
    sc = load_scenario(SWEEP_SCENARIO)
    params = make_params(sc)
    same_demand = [n for n in TABLE_SCENARIOS if load_scenario(n).demand == sc.demand]
    dpath = fig_dir / "demand.png"
    plots.plot_demand(params, dpath, f"demand at O ({', '.join(same_demand)})")
    blocks.append(Block("img", "demand profile (paper Fig. 4)", path=str(dpath.relative_to(out_dir))))
    learned = sorted(res.get("train", SWEEP_SCENARIO), key=lambda r: r["spec"]["seed"])
    if learned:
        gpath = fig_dir / f"densities-{SWEEP_SCENARIO}.gif"
        maps.animate_densities(sc, np.asarray(learned[0]["density_ratio"]), params.dt_s, gpath,
                               frames=budget.gif_frames)
        blocks.append(Block("img", f"{SWEEP_SCENARIO}: densities over the episode under the "
                                   "learned policy", path=str(gpath.relative_to(out_dir))))
    return blocks


def _braess_effect(summary: dict[str, Any]) -> list[Block]:
    blocks = [Block("h2", "The Braess-like effect")]
    pe = summary["table1"].get("braess-paradox")
    if pe:
        blocks.append(Block("p", (
            f"On `braess-paradox` the minimum headway gives {fmt(pe['minimum'])} veh·h against "
            f"{fmt(pe['uniform'])} with uniform headway: more AV capacity {_minimum_effect(pe)}. "
            "The scenario was found by a systematic search (`headway paradox`); docs/paradox.md "
            "gives the mechanism and the result of the same search under the CTM link model "
            "(`headway paradox --samples 3000 --seed 0 --link-model ctm`).")))
    return blocks


def build_report(
    budget: Budget, out_dir: Path, specs: list[RunSpec], results: dict[str, dict[str, Any]],
    command: str, wall_s: float, runs_reused: int = 0,
) -> dict[str, Any]:
    """Write figures, results.json, report.md, report.html and the viewer pages; return the
    results summary.

    Args:
        wall_s: this invocation's wall time [s].
        runs_reused: finished runs this invocation read from an earlier one (a resumed
            reproduction); the report gives their time summed over runs beside ``wall_s``.
    """
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    res = _Results(specs, results)
    style = _Style(budget)
    compute_s = sum(float(r.get("wall_s", 0.0)) for r in res.all_runs())
    summary: dict[str, Any] = {"budget": budget.name, "command": command, "wall_s": wall_s,
                               "compute_s": compute_s, "runs_reused": runs_reused,
                               "versions": versions(), "table1": {}, "network": {},
                               "mu_sweep": {},
                               "alpha_sweep": {}}
    blocks = _header(budget, res, command, wall_s, runs_reused, style)
    blocks += _viewer_links(res, out_dir, summary)
    blocks += _table1(res, summary, style)
    blocks += _sweeps(budget, res, summary, out_dir, fig_dir, style)
    blocks += _heatmaps(res, out_dir, fig_dir)
    blocks += _headway_maps(res, out_dir, fig_dir)
    blocks += _networks(budget, res, out_dir, fig_dir)
    blocks += _braess_effect(summary)
    atomic_write_json(out_dir / "results.json", summary)
    atomic_write_text(out_dir / "report.md", render_markdown(blocks))
    atomic_write_text(out_dir / "report.html", render_html(blocks, out_dir))
    return summary
