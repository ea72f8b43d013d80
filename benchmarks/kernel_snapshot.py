"""Bit-identity of the simulation kernel across a change: every output array of ``rollout``,
``step`` and ``advance`` on every built-in scenario (and optionally Chicago-Sketch), written to
an ``.npz`` and compared bit for bit with another.

Run (each revision with its own ``src`` on ``PYTHONPATH``):

    PYTHONPATH=src .venv/bin/python benchmarks/kernel_snapshot.py write new.npz
    PYTHONPATH=OLD/src .venv/bin/python benchmarks/kernel_snapshot.py write old.npz
    .venv/bin/python benchmarks/kernel_snapshot.py compare old.npz new.npz

The small built-ins run their whole horizon at B = 1, 5 and 300; siouxfalls 120 steps at B = 1
and 40 (its lane blocks are 32 wide); ``write --chicago DIR`` adds Chicago-Sketch (a folder
written by ``benchmarks/uxsim_to_headway.py``), 100 steps at B = 1 and 3. Arrays over 4 MB are
kept as their SHA-256 digest (a difference is still found, its size not). The cases cover both
compiled variants (one state, lane blocks, partial blocks), both link models, held and
per-step headways outside the bounds (clipped), a callable controller, a route-choice interval
above 1, a scenario without AVs and one without humans. ``compare`` prints the number of arrays
compared and every one that differs, and exits 1 if any does (or if the two files do not hold
the same arrays).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

_DIGEST_BYTES = 4 * 1024 * 1024


def _arrays(prefix: str, record: Any, out: dict[str, np.ndarray]) -> None:
    """Every ndarray field of a dataclass record, under ``prefix/field`` (a large one as its
    dtype, shape and bytes' SHA-256, under ``prefix/field#sha256``)."""
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        if not isinstance(value, np.ndarray):
            continue
        a = np.ascontiguousarray(value)
        if a.nbytes <= _DIGEST_BYTES:
            out[f"{prefix}/{f.name}"] = a
            continue
        h = hashlib.sha256(f"{a.dtype}{a.shape}".encode())
        h.update(memoryview(a).cast("B"))
        out[f"{prefix}/{f.name}#sha256"] = np.frombuffer(h.digest(), dtype=np.uint8)


def _rollout(prefix: str, run: Any, out: dict[str, np.ndarray]) -> None:
    _arrays(prefix, run, out)
    _arrays(prefix + "/final", run.final_state, out)


def _schedule(params: Any, T: int, B: int, seed: int) -> np.ndarray:
    """(T, B, L) headways [m] from 0.8 x the lower bound to 1.2 x the upper one (some clipped)."""
    net = params.network
    rng = np.random.default_rng(seed)
    lo, hi = net.link_av_headway_min_m, net.link_av_headway_max_m
    u = rng.uniform(-0.2, 1.2, size=(T, B, net.num_links))
    return lo + u * (hi - lo)


def scenario_cases(name: str, scenario: Any, steps: int | None, batches: tuple[int, ...],
                   out: dict[str, np.ndarray]) -> None:
    """All cases of one scenario into ``out``: ``steps`` of its horizon (None: all of it) at
    each batch size of ``batches``."""
    import headway

    variants = {"base": scenario}
    rc = scenario.route_choice
    variants["every3"] = scenario.with_changes(
        route_choice=dataclasses.replace(rc, update_interval_steps=3))
    variants["human"] = scenario.with_av_share(0.0)
    if steps is None:  # the small scenarios: also all AVs
        variants["av"] = scenario.with_av_share(1.0)
    for vname, sc in variants.items():
        p = headway.make_params(sc)
        if steps is not None:
            p = headway.make_params(sc.with_changes(simulation=dataclasses.replace(
                sc.simulation, horizon_steps=steps)))
        T = p.horizon_steps
        key = f"{name}/{vname}"
        for B in batches:
            sched = _schedule(p, T, B, seed=B)
            _rollout(f"{key}/rollout_B{B}", headway.rollout(p, sched), out)
        _rollout(f"{key}/rollout_nocells", headway.rollout(p, _schedule(p, T, batches[-1], 7),
                                                          record_cells=False), out)
        held = _schedule(p, 1, 1, 9)[0, 0]
        _rollout(f"{key}/rollout_held", headway.rollout(p, held, record_paths=False), out)
        if vname != "base":
            continue

        def policy(state: Any, k: int, params: Any = p) -> np.ndarray:
            return _schedule(params, 1, state.batch_size, 100 + k)[0]

        n_pol = T if steps is None else min(T, 40)
        pol_p = p if steps is None else headway.make_params(sc.with_changes(
            simulation=dataclasses.replace(sc.simulation, horizon_steps=n_pol)))
        _rollout(f"{key}/rollout_policy", headway.rollout(
            pol_p, policy, state=headway.initial_state(pol_p, 2)), out)
        for B in (1, 4):
            state = headway.initial_state(p, B, demand_scale=np.linspace(0.7, 1.3, B))
            for i in range(3):
                state, so = headway.step(state, _schedule(p, 1, B, 200 + i)[0], p)
                _arrays(f"{key}/step_B{B}_{i}", so, out)
            _arrays(f"{key}/step_B{B}/state", state, out)
            ci = max(1, min(p.control_interval_steps, 25))
            for i in range(3):
                state, tot, so = headway.advance(state, _schedule(p, 1, B, 300 + i)[0], p, ci)
                _arrays(f"{key}/advance_B{B}_{i}/totals", tot, out)
                _arrays(f"{key}/advance_B{B}_{i}/last", so, out)
            _arrays(f"{key}/advance_B{B}/state", state, out)


def write(path: Path, chicago: Path | None) -> int:
    import headway

    out: dict[str, np.ndarray] = {}
    t0 = time.perf_counter()
    for name in headway.builtin_names():
        big = headway.make_params(headway.load_scenario(name)).network.num_paths > 1000
        scenario_cases(name, headway.load_scenario(name), 120 if big else None,
                       (1, 40) if big else (1, 5, 300), out)
        print(f"{name}: {len(out)} arrays so far ({time.perf_counter() - t0:.0f} s)", flush=True)
    if chicago is not None:
        toml = chicago / "scenario.toml" if chicago.is_dir() else chicago
        scenario_cases("chicago-sketch", headway.load_scenario(toml), 100, (1, 3), out)
        print(f"chicago-sketch: {len(out)} arrays ({time.perf_counter() - t0:.0f} s)", flush=True)
    np.savez(path, **out)
    print(f"wrote {len(out)} arrays to {path}")
    return 0


def compare(a_path: Path, b_path: Path) -> int:
    a, b = np.load(a_path), np.load(b_path)
    missing = sorted(set(a.files) ^ set(b.files))
    differ = []
    for name in sorted(set(a.files) & set(b.files)):
        x, y = a[name], b[name]
        if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
            differ.append(name)
    for name in missing:
        print(f"only in one file: {name}")
    for name in differ:
        x, y = a[name], b[name]
        gap = (float(np.nanmax(np.abs(x - y))) if x.shape == y.shape and x.dtype.kind == "f"
               else float("nan"))
        print(f"differs: {name} (max |a - b| = {gap:.3g})")
    n = len(set(a.files) & set(b.files))
    print(f"{n} arrays compared, {len(differ)} differ, {len(missing)} in one file only")
    return 1 if differ or missing else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    w = sub.add_parser("write", help="simulate every case and write the arrays")
    w.add_argument("path", type=Path)
    w.add_argument("--chicago", type=Path, help="a Chicago-Sketch scenario folder")
    c = sub.add_parser("compare", help="compare two snapshots bit for bit")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    if args.command == "write":
        return write(args.path, args.chicago)
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
