"""Which links gain from a longer AV headway? One link at a time, from the minimum headway
everywhere (docs/control-network.md, "Network-scale targets", "Why the minimum is hard to beat").

For every controllable link l, the TTT of the schedule "minimum headway on every link, link l
at ``--fraction`` of its range [β_min, β_max]" held for the whole horizon, and held only for the
first ``--first`` decisions (then the minimum); all schedules of a table run as one batch of
the core (one episode per link). Prints the links whose schedule beats the minimum headway
everywhere and the links where a longer headway costs most [veh·h]. ``--observe`` prints the
mean agent observation (:data:`headway.envs.agents.AGENT_FEATURES`) of the named links over
decisions 2-5 (10-25 min on siouxfalls) of the minimum-headway episode: what a shared policy
sees there. ``--policy RUN`` runs a shared policy's last ``model.zip`` (deterministic, one
nominal episode) and prints its unclipped mean action on the ``--observe`` links for the first
10 decisions, its policy standard deviation, and per decision the share of links whose mean
action is above -1 (above the minimum headway).

    python benchmarks/link_sensitivity.py [--scenario siouxfalls] [--fraction 0.25]
                                          [--first 3] [--show 8] [--observe 17-19,16-10]
                                          [--policy RUN]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from headway.core.arrays.params import Params, make_params
from headway.core.scenarios.parse import load_scenario
from headway.core.simulation.dynamics import advance, initial_state
from headway.envs.agents import AGENT_FEATURES, AgentBatch
from headway.envs.config import EnvConfig


def schedule_ttt_veh_h(params: Params, headway_m: np.ndarray) -> np.ndarray:
    """(B,) TTT [veh·h] of B open-loop schedules ``headway_m`` (B, decisions, L) [m], each
    decision held for ``control_interval_steps`` dynamics steps, all B in one batch."""
    B = headway_m.shape[0]
    state, total = initial_state(params, B), np.zeros(B)
    ci, T = params.control_interval_steps, params.horizon_steps
    for k in range(params.num_decisions):
        state, totals, _ = advance(state, np.ascontiguousarray(headway_m[:, k]), params,
                                   min(ci, T - k * ci))
        total += totals.ttt_veh_s
    return total / 3600.0


def observe_at_minimum(params: Params, links: list[str]) -> None:
    """Print the mean observation of ``links``' agents over decisions 2-5 at the minimum."""
    batch = AgentBatch(params, EnvConfig(), 1)
    obs, _ = batch.reset([0], [np.random.default_rng(0)])
    seen = []
    for _ in range(6):
        seen.append(obs[0])
        obs, _, _, _ = batch.step(-np.ones((1, batch.n_agents)))
    mean = np.mean(seen[2:6], axis=0)  # (A, F)
    print("## mean observation, decisions 2-5, minimum headway everywhere")
    print("  " + " ".join(f"{n}" for n in AGENT_FEATURES))
    for link in links:
        a = list(batch.layout.agent_ids).index(f"link_{link}")
        print(f"  {link}: " + " ".join(f"{v:.2f}" for v in mean[a]))


def policy_actions(params: Params, run: str, links: list[str]) -> None:
    """Print a shared policy's unclipped mean actions (module doc, ``--policy``)."""
    import torch

    from headway.rl.policy import load_policy

    pol = load_policy(run, "last")
    batch = AgentBatch(params, pol.env_config.nominal(), 1)
    obs, _ = batch.reset([0], [np.random.default_rng(0)])
    means = []
    while True:
        mean = pol.act(obs[0], clip=False).reshape(1, -1)
        means.append(mean[0])
        obs, _, terminated, infos = batch.step(np.clip(mean, -1.0, 1.0))
        if terminated[0]:
            break
    m = np.array(means)  # (decisions, A)
    std = float(torch.exp(pol.model.policy.log_std.detach()).mean())
    print(f"## {run}: TTT {infos[0]['ttt_veh_h']:,.2f} veh·h, policy std {std:.2f}")
    ids = list(batch.layout.agent_ids)
    for link in links:
        a = ids.index(f"link_{link}")
        print(f"  {link}: " + " ".join(f"{v:+.2f}" for v in m[:10, a]))
    print("  share of links above -1 per decision: "
          + " ".join(f"{v:.2f}" for v in (m > -1.0).mean(axis=1)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="siouxfalls")
    ap.add_argument("--fraction", type=float, default=0.25,
                    help="the longer headway, as a fraction of the link's range [0-1]")
    ap.add_argument("--first", type=int, default=3,
                    help="decisions of the second table (then the minimum)")
    ap.add_argument("--show", type=int, default=8)
    ap.add_argument("--observe", default="", help="comma-separated link ids")
    ap.add_argument("--policy", default="", help="a shared-policy run folder")
    args = ap.parse_args()
    params = make_params(load_scenario(args.scenario))
    named = [x.strip() for x in args.observe.split(",") if x.strip()]
    if args.policy:
        policy_actions(params, args.policy, named)
        return
    if named:
        observe_at_minimum(params, named)
        return
    net = params.network
    lo = net.link_av_headway_min_m.astype(float)
    longer = lo + args.fraction * (net.link_av_headway_max_m - lo)
    links = np.flatnonzero(net.link_controllable)
    D = params.num_decisions
    minimum = schedule_ttt_veh_h(params, np.broadcast_to(lo, (1, D, lo.size)).copy())[0]
    print(f"{args.scenario}: minimum headway everywhere {minimum:,.2f} veh·h; one link at "
          f"{args.fraction:g} of its range, the others at the minimum")
    for label, until in (("whole horizon", D), (f"first {args.first} decisions", args.first)):
        sched = np.repeat(np.broadcast_to(lo, (1, D, lo.size)), links.size, axis=0).copy()
        for i, li in enumerate(links):
            sched[i, :until, li] = longer[li]
        t0 = time.perf_counter()
        delta = schedule_ttt_veh_h(params, sched) - minimum
        order = np.argsort(delta)
        print(f"## {label} ({links.size} episodes, {time.perf_counter() - t0:.1f} s)")
        better = [i for i in order if delta[i] < -0.05]  # above round-off
        print("  beats the minimum: " + (", ".join(
            f"{net.link_ids[links[i]]} {delta[i]:+,.1f}" for i in better) or "none"))
        print("  costs most: " + ", ".join(
            f"{net.link_ids[links[i]]} {delta[i]:+,.1f}" for i in order[::-1][:args.show]))


if __name__ == "__main__":
    main()
