"""Shared fixtures and hypothesis strategies for the headway test suite.

Strategies (importable as ``from conftest import ...``; pytest puts ``tests/`` on the path):

- :func:`scenario_dicts`: random small *valid* scenario documents (the dict form of a TOML
  file, for :func:`headway.core.scenarios.parse.parse_scenario`): 2-5 nodes in a layered DAG, 2-7
  links, both link models (CTM cells and ``dt_s`` chosen to satisfy CFL for the free-flow and the
  backward wave speeds), 1-2 OD pairs, random piecewise-linear demand up to rates that saturate
  every link, initial vehicles up to storage, rationality mu from 0 to 5, degenerate (jam-spacing)
  minimum AV headways included.
- :func:`random_scenario`: the same, parsed into a
  :class:`headway.core.scenarios.scenario.Scenario`.
- :func:`headway_schedule`: a (T, B, L) AV-headway schedule [m] for a scenario, different per
  batch member and per step, with values outside the bounds (which the dynamics clips).
- :func:`scenario_cases`: a scenario with a batch setup (schedule, demand and vehicle scales).
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from headway.core.scenarios.builtins import builtin_path
from headway.core.scenarios.parse import parse_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import CRITICAL_DENSITY_MARGIN
from headway.core.simulation.state import STATE_FIELDS, State


def copy_state(s: State) -> State:
    """A deep copy of a batched state (every field a new array)."""
    return State(*(np.array(getattr(s, f), copy=True) for f in STATE_FIELDS))


def assert_state_equal(a: State, b: State) -> None:
    """Every field of two states equal bit for bit, with the same shape and dtype."""
    for f in STATE_FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and x.dtype == y.dtype, f
        assert np.ascontiguousarray(x).tobytes() == np.ascontiguousarray(y).tobytes(), (
            f"State.{f} differs")


#: Relative tolerance of the property tests [-].
REL = 1e-9
#: Hypothesis settings of the dynamics' property tests (random scenarios are slow to build).
PROPERTY_SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


HYPOTHESIS_SOURCE = "<hypothesis>"

# Numbers that keep the generated networks physical (SI units).
_LANES = st.one_of(st.integers(1, 5).map(float), st.floats(0.5, 5.0))
_LENGTH_M = st.floats(50.0, 3000.0)
_SPEED_MPS = st.floats(5.0, 40.0)
_JAM_PER_LANE_VPM = st.floats(0.1, 0.25)
_UNIT = st.floats(0.0, 1.0)


def builtin_scenario_dict(name: str) -> dict[str, Any]:
    """The parsed TOML document of a built-in scenario (a fresh, mutable copy)."""
    return tomllib.loads(builtin_path(name).read_text(encoding="utf-8"))


def minimal_scenario_dict() -> dict[str, Any]:
    """A small valid scenario document: nodes A, B, C; links ab (A->B), bc (B->C), ac (A->C);
    one OD A->C. Tests mutate a copy to provoke one validation error at a time."""
    return {
        "name": "minimal",
        "description": "three nodes, two routes",
        "simulation": {"dt_s": 1.0, "horizon_steps": 20, "link_model": "paper"},
        "route_choice": {"mu_human": 0.1, "mu_av": 0.1},
        "defaults": {
            "free_flow_speed_mps": 20.0,
            "human_headway_m": 4.0,
            "av_headway_min_m": 2.0,
            "av_headway_max_m": 8.0,
            "jam_density_vpm_per_lane": 0.5,
        },
        "nodes": [{"id": "A"}, {"id": "B"}, {"id": "C"}],
        "links": [
            {"id": "ab", "from": "A", "to": "B", "length_m": 1000.0, "lanes": 2},
            {"id": "bc", "from": "B", "to": "C", "length_m": 1000.0, "lanes": 2},
            {"id": "ac", "from": "A", "to": "C", "length_m": 2500.0, "lanes": 1},
        ],
        "demand": [
            {
                "origin": "A",
                "destination": "C",
                "av_share": 0.5,
                "times_s": [0.0, 10.0, 20.0],
                "rates_vps": [1.0, 4.0, 0.0],
            }
        ],
    }


def to_toml(doc: dict[str, Any]) -> str:
    """A minimal TOML writer for scenario documents (scalars, arrays, tables, arrays of tables)."""

    def val(x: Any) -> str:
        if isinstance(x, bool):
            return "true" if x else "false"
        if isinstance(x, str):
            return json.dumps(x)
        if isinstance(x, float):
            if math.isnan(x):
                return "nan"
            if math.isinf(x):
                return "inf" if x > 0 else "-inf"
            return repr(x)
        if isinstance(x, int):
            return str(x)
        if isinstance(x, list | tuple):
            return "[" + ", ".join(val(v) for v in x) + "]"
        raise TypeError(x)

    def body(d: dict[str, Any]) -> list[str]:
        return [f"{k} = {val(v)}" for k, v in d.items()]

    lines = body({k: v for k, v in doc.items() if not isinstance(v, dict | list)
                  or (isinstance(v, list) and not (v and isinstance(v[0], dict)))})
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]", *body(v)]
    for k, v in doc.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]", *body(item)]
    return "\n".join(lines) + "\n"



def max_wave_speed_mps(link: dict[str, Any]) -> float:
    """max(v, w_max) [m/s] of a link document: the free-flow speed, or the backward wave speed
    w = v n_c / (jam - n_c) at the largest critical density the link can reach (all AVs at the
    minimum headway, or humans only), clamped as the dynamics does."""
    v = link["free_flow_speed_mps"]
    jam = link["jam_density_vpm"]
    nc = link["lanes"] / min(link["av_headway_min_m"], link["human_headway_m"])
    nc = min(nc, jam * (1.0 - CRITICAL_DENSITY_MARGIN))
    return max(v, v * nc / (jam - nc))


@st.composite
def scenario_dicts(
    draw: st.DrawFn,
    link_models: tuple[str, ...] = ("paper", "ctm"),
    max_nodes: int = 5,
    max_links: int = 7,
    max_horizon: int = 40,
) -> dict[str, Any]:
    """A random small valid scenario document (see the module docstring)."""
    model = draw(st.sampled_from(link_models))
    n_nodes = draw(st.integers(2, max_nodes))
    n_links = draw(st.integers(max(2, n_nodes - 1), max(max_links, n_nodes - 1)))
    # Layered DAG: a spine n0 -> n1 -> ... -> n_last makes every node pair i < j connected,
    # and every link i -> j lies on some path from n0 to n_last.
    pairs = [(i, i + 1) for i in range(n_nodes - 1)]
    while len(pairs) < n_links:
        i = draw(st.integers(0, n_nodes - 2))
        j = draw(st.integers(i + 1, n_nodes - 1))
        pairs.append((i, j))
    links = []
    for k, (i, j) in enumerate(pairs):
        lanes = draw(_LANES)
        jpl = draw(_JAM_PER_LANE_VPM)
        jam_spacing = 1.0 / jpl  # [m]: the smallest headway with n_c <= jam
        if model == "ctm":
            # Mostly n_c <= jam / 2 (backward wave no faster than v); sometimes up to the
            # degenerate point, which forces a small dt through the CFL condition on w.
            av_min = jam_spacing * draw(st.one_of(
                st.floats(2.0, 4.0), st.floats(2.0, 4.0), st.floats(1.0, 2.0), st.just(1.0)))
            human = jam_spacing * draw(st.one_of(
                st.floats(2.0, 5.0), st.floats(2.0, 5.0), st.floats(1.02, 2.0)))
        else:
            av_min = jam_spacing * draw(st.one_of(st.just(1.0), st.floats(1.0, 3.0)))
            human = jam_spacing * draw(st.floats(1.02, 5.0))
        av_max = av_min * draw(st.one_of(st.just(1.0), st.floats(1.0, 4.0)))
        length = draw(_LENGTH_M)
        jam = lanes * jpl
        storage = jam * length
        fill = draw(st.one_of(st.just(0.0), st.just(1.0), _UNIT))
        av_frac = draw(st.one_of(st.just(0.0), st.just(1.0), _UNIT))
        links.append(
            {
                "id": f"l{k}",
                "from": f"n{i}",
                "to": f"n{j}",
                "length_m": length,
                "lanes": lanes,
                "free_flow_speed_mps": draw(_SPEED_MPS),
                "jam_density_vpm": jam,
                "human_headway_m": human,
                "av_headway_min_m": av_min,
                "av_headway_max_m": av_max,
                "controllable": draw(st.booleans()) if k else True,
                "cells": draw(st.integers(1, 4)) if model == "ctm" else 1,
                "initial_av": storage * fill * av_frac,
                "initial_human": storage * fill * (1.0 - av_frac),
            }
        )
    if model == "ctm":
        # CFL on every link for both characteristic speeds, max(v, w) dt <= cell length, where
        # w = C / (jam - n_c) is largest at the largest critical density (clamped below jam as
        # in the dynamics); Courant number 1 included.
        dt = draw(st.one_of(st.just(1.0), st.floats(0.2, 1.0))) * min(
            lk["length_m"] / lk["cells"] / max_wave_speed_mps(lk) for lk in links
        )
    else:
        dt = draw(st.floats(0.5, 10.0))
    horizon = draw(st.integers(3, max_horizon))
    ods = [(0, n_nodes - 1)]
    if n_nodes > 2 and draw(st.booleans()):
        i = draw(st.integers(0, n_nodes - 2))
        ods.append((i, draw(st.integers(i + 1, n_nodes - 1))))
    demand = []
    for o, d in ods:
        n_breaks = draw(st.integers(1, 4))
        times = sorted(draw(st.floats(0.0, horizon * dt)) for _ in range(n_breaks))
        # Up to 60 veh/s: above the capacity of every generated link (saturating demand).
        rates = [draw(st.one_of(st.just(0.0), st.floats(0.0, 60.0))) for _ in range(n_breaks)]
        demand.append(
            {
                "origin": f"n{o}",
                "destination": f"n{d}",
                "av_share": draw(st.one_of(st.just(0.0), st.just(1.0), _UNIT)),
                "times_s": times,
                "rates_vps": rates,
            }
        )
    mu = st.one_of(st.just(0.0), st.just(5.0), st.floats(0.0, 5.0))
    mu_h = draw(mu)
    mu_a = mu_h if draw(st.booleans()) else draw(mu)
    return {
        "name": "random",
        "simulation": {
            "dt_s": dt,
            "horizon_steps": horizon,
            "control_interval_steps": draw(st.integers(1, 10)),
            "link_model": model,
            "max_latency_factor": draw(st.floats(1.0, 200.0)),
        },
        # All simple paths (at most 12 on these graphs), so every link is on some path.
        "route_choice": {"mu_human": mu_h, "mu_av": mu_a, "max_paths_per_od": 64},
        "nodes": [{"id": f"n{i}"} for i in range(n_nodes)],
        "links": links,
        "demand": demand,
    }


def random_scenario(**kwargs: Any) -> st.SearchStrategy[Scenario]:
    """Random small valid scenarios (keyword arguments as for :func:`scenario_dicts`)."""
    return scenario_dicts(**kwargs).map(lambda d: parse_scenario(d, HYPOTHESIS_SOURCE))


def headway_schedule_from_seed(scenario: Scenario, batch: int, seed: int) -> np.ndarray:
    """A (T, B, L) AV headway schedule [m]: per link uniform in [0.5 min, 1.5 max] (so some
    values are outside the bounds and get clipped), with some entries exactly at the bounds."""
    rng = np.random.default_rng(seed)
    T = scenario.simulation.horizon_steps
    lo = np.array([lk.av_headway_min_m for lk in scenario.links])
    hi = np.array([lk.av_headway_max_m for lk in scenario.links])
    sched = rng.uniform(0.5 * lo, 1.5 * hi, size=(T, batch, lo.size))
    pick = rng.integers(0, 4, size=sched.shape)
    sched = np.where(pick == 0, lo, np.where(pick == 1, hi, sched))
    return sched


def headway_schedule(scenario: Scenario, batch: int) -> st.SearchStrategy[np.ndarray]:
    """Random (T, B, L) AV headway schedules [m] for ``scenario`` (see
    :func:`headway_schedule_from_seed`)."""
    return st.integers(0, 2**32 - 1).map(lambda s: headway_schedule_from_seed(scenario, batch, s))


@dataclass(frozen=True)
class Case:
    """A scenario with a batch to simulate: B = ``schedule.shape[1]``."""

    scenario: Scenario
    schedule: np.ndarray
    """(T, B, L) AV headways [m]."""
    demand_scale: np.ndarray
    """(B,) demand multipliers."""
    vehicles_scale: np.ndarray
    """(B,) initial-vehicle multipliers, at most 1 (initial vehicles stay within storage)."""


@st.composite
def scenario_cases(draw: st.DrawFn, min_batch: int = 2, max_batch: int = 4, **kwargs: Any) -> Case:
    """A random scenario and a batch of B >= 2 different headway sequences and scales."""
    sc = draw(random_scenario(**kwargs))
    batch = draw(st.integers(min_batch, max_batch))
    sched = draw(headway_schedule(sc, batch))
    scale = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 3.0))
    dscale = np.array([draw(scale) for _ in range(batch)])
    vscale = np.array([draw(st.one_of(st.just(1.0), _UNIT)) for _ in range(batch)])
    return Case(sc, sched, dscale, vscale)


# ---------------------------------------------------------------------------------- fixtures


@pytest.fixture
def minimal_dict() -> dict[str, Any]:
    """A fresh copy of :func:`minimal_scenario_dict`."""
    return copy.deepcopy(minimal_scenario_dict())


@pytest.fixture(scope="session")
def two_route() -> Scenario:
    """The built-in ``two-route`` scenario."""
    from headway.core.scenarios.parse import load_scenario

    return load_scenario("two-route")


@pytest.fixture(scope="session")
def braess_paper() -> Scenario:
    """The built-in ``braess-paper`` scenario."""
    from headway.core.scenarios.parse import load_scenario

    return load_scenario("braess-paper")
