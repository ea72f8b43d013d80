"""Tables and figures of the SUMO cross-check of eq. 1 (docs/capacity.md).

Reads what ``capacity.py`` and ``dynamic.py`` wrote (``runs/sumo/capacity.csv``,
``fd_samples.csv``, ``dynamic.csv``), prints the markdown tables of docs/capacity.md and writes
its figures to ``docs/img/``:

    python benchmarks/sumo/report.py --runs runs/sumo --img docs/img > runs/sumo/tables.md

Error of a model at a grid point: (model - SUMO) / SUMO, SUMO's queue-discharge flow, both
models evaluated for the vehicles actually measured (their AV share and, for the platoon
variant, their share of AVs behind an AV on the same lane). The model each AV type is judged
by: eq. 1 for ACC (an ACC vehicle keeps its time gap behind any leader, eq. 1's premise), the
platoon variant for CACC (behind a human a CACC vehicle falls back to ACC at the human gap, the
variant's premise).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import capacity  # noqa: E402  (the benchmark's own folder)

TOLERANCE = 0.10
MODEL_FOR = {"acc": "eq1", "cacc": "platoon"}
MODEL_NAME = {"eq1": "eq. 1", "platoon": "platoon variant"}


def read_rows(path: Path) -> list[dict[str, float | str]]:
    """A CSV as dicts, numbers as floats."""
    out: list[dict[str, float | str]] = []
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            conv: dict[str, float | str] = {}
            for k, v in row.items():
                try:
                    conv[k] = float(v)
                except ValueError:
                    conv[k] = v
            out.append(conv)
    return out


def error(row: dict[str, float | str], model: str) -> float:
    """Relative error (model - SUMO) / SUMO of ``model`` ("eq1" or "platoon") at a point."""
    sumo = float(row["discharge_vph"])
    return (float(row[f"{model}_sample_vph"]) - sumo) / sumo


def _f(row: dict[str, float | str], key: str) -> float:
    return float(row[key])


def cause(row: dict[str, float | str], by_key: dict[tuple[str, float, float, int], dict]) -> str:
    """The named cause of a point where the model judged for its AV type errs by > 10%."""
    one_lane = by_key.get((str(row["model"]), _f(row, "tau_s"), _f(row, "alpha"), 1))
    model = MODEL_FOR[str(row["model"])]
    if _f(row, "lanes") == 2 and one_lane is not None and abs(error(one_lane, model)) <= TOLERANCE:
        return ("the shorter queue: 100 vehicles a lane against 200 on one lane, so the start-up "
                "weighs more (the same point on one lane is within "
                f"{100 * abs(error(one_lane, model)):.0f}%)")
    swing = (_f(row, "flow_30s_max_vph") - _f(row, "flow_30s_min_vph")) / _f(row, "discharge_vph")
    best = _f(row, "detector_max_vph")
    pred = _f(row, f"{model}_sample_vph")
    if row["model"] == "acc":
        return ("string instability of ACC at a short gap: 30 s flows at the loop swing by "
                f"{100 * swing:.0f}% of the mean, and no 30 s state of any downstream section "
                f"reaches the model ({best:,.0f} of {pred:,.0f} veh/h)")
    return ("string instability of mixed CACC strings (CACC-to-ACC switches behind humans): 30 s "
            f"flows at the loop swing by {100 * swing:.0f}% of the mean")


def ratio_table(rows: Sequence[dict[str, float | str]], lanes: int) -> str:
    """Errors of eq. 1 / the platoon variant [%] per (AV model, time gap) and AV share."""
    alphas = [a for a in capacity.ALPHAS if a > 0.0]
    head = "| AV model, gap | " + " | ".join(f"α {a:.1f}" for a in alphas) + " |"
    lines = [head, "|---|" + "---|" * len(alphas)]
    for model in capacity.MODELS:
        for tau in capacity.TAUS:
            cells = []
            for a in alphas:
                r = next((r for r in rows if r["model"] == model and _f(r, "tau_s") == tau
                          and _f(r, "alpha") == a and _f(r, "lanes") == lanes
                          and _f(r, "sigma") == 0.0), None)
                if r is None:
                    cells.append("–")
                    continue
                e1, ep = 100 * error(r, "eq1"), 100 * error(r, "platoon")
                mark = "**" if abs(error(r, MODEL_FOR[model])) > TOLERANCE else ""
                cells.append(f"{mark}{e1:+.0f} / {ep:+.0f}{mark}")
            lines.append(f"| {model.upper()} {tau:g} s | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_table(rows: Sequence[dict[str, float | str]]) -> str:
    """Per lane count and AV model: points within 10% and the largest error of each model."""
    lines = ["| lanes | AV model | points | eq. 1 within 10% | eq. 1 largest error | "
             "platoon within 10% | platoon largest error |", "|---|---|---|---|---|---|---|"]
    for lanes in capacity.LANES:
        for model in capacity.MODELS:
            sel = [r for r in rows if r["model"] == model and _f(r, "lanes") == lanes
                   and _f(r, "alpha") > 0.0 and _f(r, "sigma") == 0.0]
            cells = []
            for m in ("eq1", "platoon"):
                errs = [error(r, m) for r in sel]
                worst = max(errs, key=abs)
                cells += [f"{sum(abs(e) <= TOLERANCE for e in errs)}", f"{100 * worst:+.1f}%"]
            lines.append(f"| {lanes} | {model.upper()} | {len(sel)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def human_table(rows: Sequence[dict[str, float | str]]) -> str:
    """All-human runs: SUMO against eq. 1 (the human capacity), sigma 0 and 0.5."""
    lines = ["| lanes | Krauss sigma | SUMO discharge [veh/h] | eq. 1 [veh/h] | error of eq. 1 |",
             "|---|---|---|---|---|"]
    for r in rows:
        if _f(r, "alpha") == 0.0:
            lines.append(f"| {r['lanes']:.0f} | {_f(r, 'sigma'):g} | "
                         f"{_f(r, 'discharge_vph'):,.0f} | {_f(r, 'eq1_vph'):,.0f} | "
                         f"{100 * error(r, 'eq1'):+.1f}% |")
    return "\n".join(lines)


def outside_table(rows: Sequence[dict[str, float | str]]) -> str:
    """Every point where the model judged for its AV type errs by more than 10%, with cause."""
    by_key = {(str(r["model"]), _f(r, "tau_s"), _f(r, "alpha"), int(_f(r, "lanes"))): r
              for r in rows if _f(r, "sigma") == 0.0}
    lines = ["| lanes | AV model, gap | α | SUMO [veh/h] | model [veh/h] | error | cause |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if _f(r, "alpha") == 0.0 or _f(r, "sigma") != 0.0:
            continue
        m = MODEL_FOR[str(r["model"])]
        if abs(error(r, m)) > TOLERANCE:
            lines.append(f"| {r['lanes']:.0f} | {str(r['model']).upper()} {_f(r, 'tau_s'):g} s | "
                         f"{_f(r, 'alpha'):.1f} | {_f(r, 'discharge_vph'):,.0f} | "
                         f"{_f(r, f'{m}_sample_vph'):,.0f} ({MODEL_NAME[m]}) | "
                         f"{100 * error(r, m):+.1f}% | {cause(r, by_key)} |")
    return "\n".join(lines)


def plot_discharge(rows: Sequence[dict[str, float | str]], path: Path) -> None:
    """Discharge per lane against alpha: SUMO (markers), eq. 1 (solid), platoon (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True, sharey=True)
    colors = dict(zip(capacity.TAUS, ("tab:red", "tab:orange", "tab:green", "tab:blue"),
                      strict=True))
    grid_a = np.linspace(0.0, 1.0, 101)
    for i, lanes in enumerate(capacity.LANES):
        for j, model in enumerate(capacity.MODELS):
            ax = axes[i, j]
            human = next(r for r in rows if _f(r, "alpha") == 0.0 and _f(r, "lanes") == lanes
                         and _f(r, "sigma") == 0.0)
            for tau in capacity.TAUS:
                sel = sorted((r for r in rows if r["model"] == model and _f(r, "tau_s") == tau
                              and _f(r, "lanes") == lanes and _f(r, "sigma") == 0.0),
                             key=lambda r: _f(r, "alpha"))
                a = [0.0] + [_f(r, "alpha") for r in sel]
                q = [_f(human, "discharge_vph")] + [_f(r, "discharge_vph") for r in sel]
                c = colors[tau]
                ax.plot(a, np.array(q) / lanes, "o", color=c, label=f"SUMO, AV gap {tau:g} s")
                ax.plot(grid_a, [capacity.eq1_capacity_vph(1, x, tau) for x in grid_a], "-",
                        color=c, lw=1)
                ax.plot(grid_a, [capacity.platoon_capacity_vph(1, x, tau) for x in grid_a],
                        "--", color=c, lw=1)
            ax.set_title(f"{lanes} lane{'s' if lanes > 1 else ''}, AVs {model.upper()}")
            ax.grid(alpha=0.3)
            if i == 1:
                ax.set_xlabel("AV share α")
            if j == 0:
                ax.set_ylabel("queue-discharge flow [veh/h/lane]")
    axes[0, 0].legend(fontsize=8, title="solid: eq. 1, dashed: platoon", title_fontsize=8)
    fig.suptitle("SUMO 1.28 queue discharge against eq. 1 and its platoon variant (30 m/s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fd(samples: Sequence[dict[str, float | str]], path: Path) -> None:
    """Flow against density per 250 m section and 30 s, with eq. 1's triangular diagram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    jam = 1000.0 / (capacity.LENGTH_M + capacity.MIN_GAP_M)  # veh/km/lane
    styles = {0.0: ("tab:gray", "α 0"), 0.5: ("tab:purple", "α 0.5"), 1.0: ("tab:red", "α 1")}
    for ax, model in zip(axes, capacity.MODELS, strict=True):
        for alpha, (c, lab) in styles.items():
            sel = [s for s in samples if _f(s, "alpha") == alpha
                   and (s["model"] == model or alpha == 0.0)]
            ax.plot([_f(s, "density_vpkm_per_lane") for s in sel],
                    [_f(s, "flow_vph_per_lane") for s in sel], ".", ms=3, color=c, alpha=0.5,
                    label=f"SUMO {lab}")
            qc = capacity.eq1_capacity_vph(1, alpha, 0.6)
            kc = qc / (3.6 * capacity.SPEED_MPS)
            ax.plot([0.0, kc, jam], [0.0, qc, 0.0], "-", color=c, lw=1,
                    label=f"eq. 1 + eq. 3, {lab}")
            if model == "cacc" and 0.0 < alpha < 1.0:
                qp = capacity.platoon_capacity_vph(1, alpha, 0.6)
                kp = qp / (3.6 * capacity.SPEED_MPS)
                ax.plot([0.0, kp, jam], [0.0, qp, 0.0], "--", color=c, lw=1,
                        label=f"platoon variant + eq. 3, {lab}")
        ax.set_title(f"AVs {model.upper()} at 0.6 s, one lane")
        ax.set_xlabel("density [veh/km/lane]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("flow [veh/h/lane]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_dynamic(rows: Sequence[dict[str, float | str]], path: Path) -> None:
    """Origin queue and discharge of braess-highway's link 0 over time, SUMO against CTM."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for j, name in enumerate(("uniform", "minimum")):
        sel = [r for r in rows if r["headway"] == name]
        t = np.array([_f(r, "time_s") for r in sel]) / 60.0
        for i, (key, label) in enumerate((("queue_veh", "queue at the origin [veh]"),
                                          ("discharge_vph", "discharge [veh/h]"))):
            ax = axes[i, j]
            ax.plot(t, [_f(r, f"sumo_{key}") for r in sel], "-", color="tab:red", label="SUMO")
            ax.plot(t, [_f(r, f"ctm_{key}") for r in sel], "-", color="tab:blue",
                    label="headway CTM (eq. 1)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"braess-highway link 0, {name} AV headway")
            else:
                ax.set_xlabel("time [min]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def dynamic_table(rows: Sequence[dict[str, float | str]]) -> str:
    """Peak queue, vehicles-hours of queueing and the mean discharge while a queue stands."""
    lines = ["| AV headway | model | peak queue [veh] | queued time [veh·h] | "
             "discharge while queued [veh/h] | queue gone at [min] |", "|---|---|---|---|---|---|"]
    for name in ("uniform", "minimum"):
        sel = [r for r in rows if r["headway"] == name]
        dt = _f(sel[1], "time_s") - _f(sel[0], "time_s")
        for sim, label in (("sumo", "SUMO"), ("ctm", "CTM")):
            q = np.array([_f(r, f"{sim}_queue_veh") for r in sel])
            d = np.array([_f(r, f"{sim}_discharge_vph") for r in sel])
            t = np.array([_f(r, "time_s") for r in sel])
            queued = q > 1.0
            gone = t[np.nonzero(queued)[0][-1]] / 60.0 if queued.any() else float("nan")
            mean_d = d[queued].mean() if queued.any() else float("nan")
            lines.append(f"| {name} | {label} | {q.max():,.0f} | {q.sum() * dt / 3600.0:,.1f} | "
                         f"{mean_d:,.0f} | {gone:.0f} |")
    return "\n".join(lines)


def stability_table(rows: Sequence[dict[str, float | str]]) -> str:
    """Lowest speed down a 60-AV platoon after a 5 m/s dip of its leader."""
    lines = ["| AV model, gap | vehicle 2 | 10 | 20 | 40 | 60 [m/s] | platoon flow [veh/h] | "
             "eq. 1 [veh/h] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {str(r['model']).upper()} {_f(r, 'tau_s'):g} s | "
                     + " | ".join(f"{_f(r, k):.1f}" for k in ("lowest_2_mps", "lowest_10_mps",
                                                              "lowest_20_mps", "lowest_40_mps",
                                                              "lowest_60_mps"))
                     + f" | {_f(r, 'flow_vph'):,.0f} | {_f(r, 'eq1_vph'):,.0f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("runs/sumo"))
    ap.add_argument("--img", type=Path, default=Path("docs/img"))
    args = ap.parse_args(argv)
    table = args.runs / "capacity.csv"
    if not table.exists():
        print(f"error: {table} not found: run benchmarks/sumo/capacity.py first", file=sys.stderr)
        return 2
    rows = read_rows(table)
    args.img.mkdir(parents=True, exist_ok=True)
    print("## All-human\n\n" + human_table(rows))
    print("\n## Summary\n\n" + summary_table(rows))
    for lanes in capacity.LANES:
        print(f"\n## Errors, {lanes} lane(s): eq. 1 / platoon [%]\n\n" + ratio_table(rows, lanes))
    print("\n## Outside 10%\n\n" + outside_table(rows))
    plot_discharge(rows, args.img / "capacity-discharge.png")
    if (args.runs / "fd_samples.csv").exists():
        plot_fd(read_rows(args.runs / "fd_samples.csv"), args.img / "capacity-fd.png")
    if (args.runs / "stability.csv").exists():
        print("\n## String stability\n\n" + stability_table(read_rows(args.runs / "stability.csv")))
    if (args.runs / "dynamic.csv").exists():
        dyn = read_rows(args.runs / "dynamic.csv")
        print("\n## Dynamic check\n\n" + dynamic_table(dyn))
        plot_dynamic(dyn, args.img / "capacity-dynamic.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
