"""Tune the feedback rule's gain once (docs/control-agents.md, "Feedback baseline").

Grid over the gain K and the activation threshold r0 of
:class:`headway.control.controllers.FeedbackController` on the paper networks; for each pair,
the TTT of one deterministic episode per network, its improvement over the uniform headway
[%], and the mean improvement over the networks. Prints a table and the best pair (the
defaults ``FEEDBACK_GAIN`` / ``FEEDBACK_THRESHOLD`` were set from it).

    python benchmarks/tune_feedback.py [--scenarios braess-paper,braess8-paper]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from headway.control.controllers import FeedbackController
from headway.control.evaluation import baselines, improvement_pct, simulate
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario

GAINS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
THRESHOLDS = (0.0, 0.25, 0.5, 0.75, 0.9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="braess-paper,braess8-paper")
    args = ap.parse_args()
    names = args.scenarios.split(",")
    params = {n: make_params(load_scenario(n)) for n in names}
    base = {n: baselines(p) for n, p in params.items()}
    for n in names:
        print(f"{n}: uniform {base[n].uniform.ttt_veh_h:.3f}, minimum "
              f"{base[n].minimum.ttt_veh_h:.3f} veh·h")
    print("| K | r0 | " + " | ".join(f"{n} TTT [veh·h] | vs uniform [%]" for n in names)
          + " | mean vs uniform [%] |")
    print("|---" * (2 + 2 * len(names) + 1) + "|")
    best = None
    for gain, r0 in itertools.product(GAINS, THRESHOLDS):
        cells, imps = [], []
        for n in names:
            ttt = simulate(FeedbackController(gain, r0), params[n], record_cells=False
                           ).summary().ttt_veh_h
            imp = improvement_pct(ttt, base[n].uniform.ttt_veh_h)
            cells += [f"{ttt:.3f}", f"{imp:+.2f}"]
            imps.append(imp)
        mean = float(np.mean(imps))
        print(f"| {gain:g} | {r0:g} | " + " | ".join(cells) + f" | {mean:+.3f} |")
        if best is None or mean > best[0] + 1e-9:
            best = (mean, gain, r0)
    assert best is not None
    print(f"best: K = {best[1]:g}, r0 = {best[2]:g} (mean {best[0]:+.3f}% vs uniform)")


if __name__ == "__main__":
    main()
