"""Progress of long runs: ``rollout(progress=...)`` splits an array schedule into chunks of
kernel calls, bit-identical to the one call made without it (every output field and the final
state), and reports after each chunk; :class:`headway.viz.text.StepProgress` stays silent on
short jobs, draws a rich bar on a terminal and prints whole lines on a pipe; ``headway
simulate`` shows it."""

from __future__ import annotations

import dataclasses
import functools
import io
import time

import numpy as np
import pytest
from conftest import headway_schedule_from_seed, random_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rich.console import Console
from typer.testing import CliRunner

from headway.cli.app import app
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario
from headway.core.simulation.dynamics import Rollout, initial_state, rollout
from headway.core.simulation.state import STATE_FIELDS
from headway.viz.text import PIPE_WIDTH, StepProgress

_STATES = ("initial_state", "final_state")


def _bits(r: Rollout) -> dict[str, bytes]:
    """Every array of a rollout, and of its initial and final states, as bytes."""
    out = {}
    for f in dataclasses.fields(r):
        if f.name == "params":
            continue
        if f.name in _STATES:
            for g in STATE_FIELDS:
                out[f"{f.name}.{g}"] = np.ascontiguousarray(getattr(getattr(r, f.name), g)).tobytes()
        else:
            a = np.ascontiguousarray(getattr(r, f.name))
            out[f.name] = a.dtype.str.encode() + str(a.shape).encode() + a.tobytes()
    return out


def _assert_same(a: Rollout, b: Rollout) -> None:
    x, y = _bits(a), _bits(b)
    assert x.keys() == y.keys()
    for k in x:
        assert x[k] == y[k], f"{k} differs"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=random_scenario(), seed=st.integers(0, 2**32 - 1), chunk=st.integers(1, 40),
       record_cells=st.booleans())
def test_a_chunked_rollout_is_bit_identical_to_one_kernel_call(sc, seed, chunk,
                                                               record_cells) -> None:
    p = make_params(sc)
    B = 3
    sched = headway_schedule_from_seed(sc, B, seed)
    state = initial_state(p, B, demand_scale=np.random.default_rng(seed).uniform(0, 2, B))
    calls: list[tuple[int, int]] = []
    whole = rollout(p, sched, state=state, record_cells=record_cells)
    chunked = rollout(p, sched, state=state, record_cells=record_cells,
                      progress=lambda d, n: calls.append((d, n)), progress_every_steps=chunk)
    _assert_same(whole, chunked)
    T = p.horizon_steps
    assert calls == [(min(k, T), T) for k in range(chunk, T + chunk, chunk)]


def test_sioux_falls_chunked_is_bit_identical_and_reports_a_hundred_times() -> None:
    sc = load_scenario("siouxfalls")
    p = make_params(sc)
    T = p.horizon_steps
    row = np.linspace(1.0, 1.2, p.network.num_links) * p.network.link_human_headway_m
    whole = rollout(p, row)
    calls: list[int] = []
    chunked = rollout(p, row, progress=lambda d, n: calls.append(d))
    _assert_same(whole, chunked)
    every = -(-T // 100)
    assert calls == [min(k, T) for k in range(every, T + every, every)]
    odd = rollout(p, row, progress=lambda d, n: None, progress_every_steps=7)  # 7 divides no T
    _assert_same(whole, odd)


def test_a_feedback_rollout_reports_progress_without_changing_results() -> None:
    p = make_params(load_scenario("braess-highway"))
    sched = headway_schedule_from_seed(load_scenario("braess-highway"), 1, 3)
    calls: list[tuple[int, int]] = []
    plain = rollout(p, lambda s, k: sched[k], state=initial_state(p))
    reported = rollout(p, lambda s, k: sched[k], state=initial_state(p),
                       progress=lambda d, n: calls.append((d, n)), progress_every_steps=50)
    _assert_same(plain, reported)
    T = p.horizon_steps
    assert calls == [(min(k, T), T) for k in range(50, T + 50, 50)]


def test_progress_every_steps_must_be_positive() -> None:
    p = make_params(load_scenario("two-route"))
    with pytest.raises(ValueError, match="progress_every_steps"):
        rollout(p, p.network.link_human_headway_m, progress=lambda d, n: None,
                progress_every_steps=0)


# ------------------------------------------------------------------------- the display


class _Clock:
    """A clock that the test moves."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _run(seconds_per_step: float, terminal: bool, total: int = 100,
         first_extra_s: float = 0.0) -> str:
    """Feed a StepProgress ``total`` steps in chunks of 10, the first chunk taking
    ``first_extra_s`` longer; return what it printed."""
    buf = io.StringIO()
    out = Console(file=buf, force_terminal=terminal, width=PIPE_WIDTH if not terminal else 100)
    clock = _Clock()
    with StepProgress("simulate", "steps", show_after_s=3.0, clock=clock, out=out) as bar:
        for done in range(10, total + 1, 10):
            clock.now += 10 * seconds_per_step + (first_extra_s if done == 10 else 0.0)
            bar(done, total)
    return buf.getvalue()


def test_a_short_job_shows_nothing_even_after_a_slow_start() -> None:
    # 1 s of start-up (loading the compiled kernel), then 0.1 s for the whole job.
    assert _run(0.001, terminal=False, first_extra_s=1.0) == ""
    assert _run(0.001, terminal=True, first_extra_s=1.0) == ""


def test_a_long_job_prints_whole_lines_on_a_pipe() -> None:
    text = _run(0.1, terminal=False)  # 10 s in all: projected long after the second chunk
    lines = text.splitlines()
    assert lines[0].startswith("simulate:  20% (20 of 100 steps), 2.0 s, about 8 s left")
    assert lines[-1] == "simulate: done, 100 steps in 10.0 s"
    assert len(lines) == 9  # 20 % ... 90 %, done
    assert "\x1b" not in text and "…" not in text


def test_the_time_left_leaves_out_a_slow_start() -> None:
    """A minute of start-up (compiling the kernel on a fresh install), then 0.1 s per step:
    the time left is projected from the rate since the first report, not from the start."""
    lines = _run(0.1, terminal=False, first_extra_s=60.0).splitlines()
    assert lines[0] == "simulate:  10% (10 of 100 steps), 61.0 s"  # no rate yet
    assert lines[1] == "simulate:  20% (20 of 100 steps), 62.0 s, about 8 s left"
    assert lines[-1] == "simulate: done, 100 steps in 70.0 s"
    # The same start, then a job that is as good as done: no line of "about 0 s left".
    assert _run(0.001, terminal=False, first_extra_s=60.0).splitlines() == [
        "simulate:  10% (10 of 100 steps), 60.0 s", "simulate: done, 100 steps in 60.1 s"]


def test_a_slow_first_report_prints_the_waiting_note_once() -> None:
    buf = io.StringIO()
    out = Console(file=buf, force_terminal=False, width=PIPE_WIDTH)
    with StepProgress("simulate", show_after_s=0.05, out=out, waiting_note="compiling") as bar:
        deadline = time.monotonic() + 30.0
        while "compiling" not in buf.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
        bar(10, 100)
        bar(100, 100)
    text = buf.getvalue()
    assert text.splitlines()[0] == "simulate: compiling"
    assert text.count("compiling") == 1
    buf = io.StringIO()
    out = Console(file=buf, force_terminal=False, width=PIPE_WIDTH)
    with StepProgress("simulate", show_after_s=0.2, out=out, waiting_note="compiling") as bar:
        bar(10, 100)  # before the note is due: the timer is stopped
        time.sleep(0.4)
    assert "compiling" not in buf.getvalue()


def test_a_long_job_draws_a_bar_on_a_terminal() -> None:
    text = _run(0.1, terminal=True)
    assert "simulate" in text and "100/100 steps" in text and "━" in text


def test_simulate_shows_progress_lines_when_piped(monkeypatch, tmp_path) -> None:
    import headway.cli.simulate as cli

    monkeypatch.setattr(cli, "StepProgress", functools.partial(StepProgress, show_after_s=0.0))
    res = CliRunner().invoke(app, ["simulate", "two-route"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "simulate: done, 120 steps in" in res.stderr
    assert "total travel time" in res.stdout and "simulate:" not in res.stdout
