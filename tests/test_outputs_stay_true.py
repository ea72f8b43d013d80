"""Issue 28, outputs that stay true: interrupts, reruns, pipes, and a report that states its own
limits. Each defect of the issue is replayed through the command line as a user meets it: the
``headway`` command in a subprocess (stdout and stderr pipes, or a pseudo-terminal 80 columns
wide), Ctrl-C as a SIGINT.

The report's claims are checked on :func:`headway.experiments.report.build_report` fed with
made-up results (the report only reads them), as in ``test_newcomer.py``."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from headway.core.scenarios.parse import load_scenario
from headway.core.scenarios.write import scenario_to_files

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO / "src")}
HEADWAY = [sys.executable, "-m", "headway.cli.app"]


def headway(*args: str, cwd: Path | None = None, timeout: float = 600
            ) -> subprocess.CompletedProcess[str]:
    """``headway ARGS`` as a user runs it, its output piped."""
    return subprocess.run([*HEADWAY, *map(str, args)], capture_output=True, text=True, env=ENV,
                          cwd=cwd, timeout=timeout, check=False)


def interrupt_when(mark: str, *args: str, delay_s: float = 0.0, timeout: float = 600
                   ) -> tuple[int, str, str]:
    """Run ``headway ARGS``, press Ctrl-C (SIGINT) once a line holding ``mark`` appears on
    stdout or stderr (after ``delay_s``); return (exit status, stdout, stderr)."""
    proc = subprocess.Popen([*HEADWAY, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    out: list[str] = []
    err: list[str] = []
    seen = threading.Event()

    def read(stream: Any, into: list[str]) -> None:
        for line in stream:
            into.append(line)
            if mark in line:
                seen.set()

    readers = [threading.Thread(target=read, args=(proc.stdout, out)),
               threading.Thread(target=read, args=(proc.stderr, err))]
    for r in readers:
        r.start()
    try:
        assert seen.wait(timeout), f"no {mark!r} line: {''.join(err)}"
        time.sleep(delay_s)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
        for r in readers:
            r.join()
    return code, "".join(out), "".join(err)


def _siblings(folder: Path) -> list[str]:
    """Hidden temporary folders a command left beside ``folder``."""
    return [p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}.")]


def _long_siouxfalls(tmp_path: Path, steps: int) -> Path:
    sc = load_scenario("siouxfalls")
    sc = replace(sc, simulation=replace(sc.simulation, horizon_steps=steps))
    scenario_to_files(sc, tmp_path / "long")
    return tmp_path / "long" / "scenario.toml"


# ------------------------------------------------------------------------- run folders


def test_ctrl_c_during_a_simulation_says_so_and_writes_nothing(tmp_path: Path) -> None:
    """It used to exit 130 without a word."""
    out = tmp_path / "run"
    code, _, err = interrupt_when("simulate:", "simulate", _long_siouxfalls(tmp_path, 150_000),
                                  "--out", out)
    assert code == 130
    assert err.strip().splitlines()[-1] == f"interrupted: nothing written: {out} was not created"
    assert not out.exists() and _siblings(out) == []


def test_ctrl_c_while_writing_keeps_the_earlier_run_whole(tmp_path: Path) -> None:
    """Ctrl-C while the files were written left summary.json and network.csv without a links
    file, map or page, which `headway view` rejected. Now the folder is written beside and
    renamed: the earlier run stays as it was."""
    out = tmp_path / "run"
    assert headway("simulate", "two-route", "--out", out, "--html").returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, stdout, err = interrupt_when(
        "map.gif:", "simulate", "siouxfalls", "--out", out, "--force", "--gif",
        "--gif-frames", "400")
    assert code == 130, err
    assert "total travel time" in stdout  # the simulation was done: Ctrl-C came while writing
    assert err.strip().splitlines()[-1] == f"interrupted: nothing written: {out} is as it was"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _siblings(out) == []
    assert headway("view", out, "--out", tmp_path / "v.html").returncode == 0


def test_a_folder_of_an_earlier_run_is_refused_or_replaced_whole(tmp_path: Path) -> None:
    """`simulate --out DIR` into an earlier run's folder left its view.html and heatmap.png
    beside the new summary; now it is refused, and --force replaces the folder whole. The
    same rule holds for every command that writes a run folder."""
    out = tmp_path / "run"
    assert headway("simulate", "braess-paper", "--out", out, "--plot", "--html").returncode == 0
    earlier = sorted(p.name for p in out.iterdir())
    assert {"view.html", "heatmap.png"} <= set(earlier)
    for args in (["simulate", "two-route"],
                 ["optimize", "two-route", "--budget", "4", "--popsize", "2",
                  "--constant-budget", "3"],
                 ["paradox", "--samples", "2"],
                 ["train", "two-route", "--timesteps", "64"],
                 ["reproduce", "--budget", "smoke"]):
        res = headway(*args, "--out", out)
        assert res.returncode == 2, (args, res.stderr)
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith("error: ") and "--force" in line, (args, line)
        assert sorted(p.name for p in out.iterdir()) == earlier, args
    res = headway("simulate", "two-route", "--out", out, "--force")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "links.csv", "network.csv", "scenario.toml", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["scenario"] == "two-route"
    assert _siblings(out) == []


def test_ctrl_c_during_optimize_keeps_the_best_schedule_and_says_so(tmp_path: Path) -> None:
    out = tmp_path / "opt"
    code, _, err = interrupt_when("CMA-ES:", "optimize", "braess8-paper", "--budget", "1000000",
                                  "--popsize", "8", "--out", out, delay_s=1.0)
    assert code == 130, err
    assert re.fullmatch(rf"interrupted: kept the best schedule so far \(\d+ CMA-ES "
                        rf"evaluations\) in {out}", err.strip().splitlines()[-1]), err
    doc = json.loads((out / "optimize.json").read_text())
    assert doc["interrupted"] is True and 0 < doc["evaluations"] < 1_000_000
    assert {"schedule.csv", "optimize.json", "convergence.png"} <= {
        p.name for p in out.iterdir()}
    assert _siblings(out) == []


def test_resume_of_an_interrupted_shared_run_from_the_command_line(tmp_path: Path) -> None:
    """The command an interrupted --policy shared run prints failed: unknown config keys:
    ['agent_features']. It is run here as printed, and interrupted in turn once it trains."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "shared"
    code, stdout, err = interrupt_when(
        "train ppo/fast:", "train", "braess-paper", "--policy", "shared", "--timesteps",
        "2000000", "--out", out, delay_s=2.0)
    assert code == 130, err
    command = re.search(r"Continue with: (headway train --resume \S+)", stdout)
    assert command, stdout
    assert command.group(1) == f"headway train --resume {out}"
    done = json.loads((out / "checkpoints" / "latest.json").read_text())
    code, stdout, err = interrupt_when("train ppo/fast:", *command.group(1).split()[1:],
                                       delay_s=2.0)
    assert code == 130, err
    assert "error" not in err and "unknown config keys" not in err, err
    assert "Warning" not in err, err
    steps = re.search(r"interrupted at ([\d,]+) steps", stdout)
    assert steps, stdout
    assert int(steps.group(1).replace(",", "")) > 0
    assert json.loads((out / "checkpoints" / "latest.json").read_text()) != done


# ----------------------------------------------------------------------------- progress


def test_reproduce_shows_progress_on_a_pipe_and_ctrl_c_says_what_it_kept(
        tmp_path: Path) -> None:
    """`headway reproduce` piped to a file printed nothing for the whole run."""
    out = tmp_path / "rep"
    code, _, err = interrupt_when("reproduce (smoke, 1 jobs):  10%", "reproduce", "--budget",
                                  "smoke", "--jobs", "1", "--out", out)
    assert code == 130, err
    lines = err.strip().splitlines()
    assert lines[0].startswith("reproduce (smoke, 1 jobs):   0% (0 of ")
    kept = len(list((out / "runs").glob("*.json")))
    assert kept >= 1
    assert re.fullmatch(rf"interrupted: {kept} of \d+ runs kept in {out / 'runs'}; the same "
                        "command resumes from them", lines[-1]), lines[-1]
    # the progress lines fit 80 columns; the closing "interrupted" line names a folder, as long
    # as its path, and is checked above
    progress = [ln for ln in lines if ln.startswith(("reproduce", "  last:"))]
    assert len(progress) >= 2 and all(len(ln) <= 80 for ln in progress), progress


def _pty_run(args: list[str], columns: int = 80, timeout: float = 600) -> str:
    """``headway ARGS`` in a pseudo-terminal ``columns`` wide; everything it showed."""
    import fcntl
    import pty
    import struct
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 40, columns, 0, 0))
    env = {**ENV, "COLUMNS": str(columns), "TERM": "xterm-256color"}
    env.pop("NO_COLOR", None)
    proc = subprocess.Popen([*HEADWAY, *args], stdin=follower, stdout=follower, stderr=follower,
                            env=env, close_fds=True)
    os.close(follower)
    chunks = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            data = os.read(leader, 65536)
        except OSError:  # the command ended and closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=60)
    os.close(leader)
    assert proc.returncode == 0, b"".join(chunks).decode(errors="replace")[-2000:]
    return b"".join(chunks).decode("utf-8", errors="replace")


def _screen_lines(raw: str) -> list[str]:
    """What was drawn, line by line, without the terminal's control sequences."""
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b\][^\x07]*\x07", "", raw)
    return [seg for line in text.split("\n") for seg in line.split("\r") if seg.strip()]


def test_train_progress_fits_an_80_column_terminal(tmp_path: Path) -> None:
    """The train progress line was cut to `train pp… 4,271 s…` at 80 columns."""
    pytest.importorskip("stable_baselines3")
    lines = _screen_lines(_pty_run(["train", "braess-paper", "--timesteps", "256",
                                    "--n-envs", "2", "--eval-freq", "128", "--out",
                                    str(tmp_path / "t")]))
    progress = [ln for ln in lines if "256/256 steps" in ln or "/256 steps" in ln]
    assert progress, lines
    assert any(ln.lstrip().startswith("train ppo/fast") for ln in progress), progress
    status = [ln for ln in lines if "steps/s" in ln and "TTT" in ln]
    assert status, lines
    for ln in progress + status:
        assert "…" not in ln and len(ln) <= 80, ln


def test_optimize_counts_cma_path_diagnostics_instead_of_showing_them(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """cma's internal `UserWarning: elements of z2[k] are larger than 55` reached the user, two
    lines each, dozens of times. cma is made to raise it at every generation here (in-process:
    a subprocess cannot be patched); `headway optimize` shows none, counts them in
    optimize.json, and still shows any other warning."""
    import warnings

    import cma
    from typer.testing import CliRunner

    from headway.cli.app import app

    tell = cma.CMAEvolutionStrategy.tell
    told = []

    def noisy_tell(self: Any, *args: Any, **kwargs: Any) -> Any:
        told.append(1)
        warnings.warn("elements of z2[k] are larger than 55: [(k, idx, values)]=[(0, [3], "
                      "[60.1])]", UserWarning, stacklevel=1)
        return tell(self, *args, **kwargs)

    monkeypatch.setattr(cma.CMAEvolutionStrategy, "tell", noisy_tell)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = CliRunner().invoke(app, ["optimize", "braess-paper", "--budget", "64",
                                       "--popsize", "8", "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert not [w for w in caught if "z2" in str(w.message)]
    assert "z2" not in res.stderr and "Warning" not in res.stderr, res.stderr
    doc = json.loads((tmp_path / "o" / "optimize.json").read_text())
    assert doc["cma_path_diagnostics"] == len(told) > 0  # one per generation told

    def other_tell(self: Any, *args: Any, **kwargs: Any) -> Any:
        warnings.warn("something else", RuntimeWarning, stacklevel=1)
        return tell(self, *args, **kwargs)

    monkeypatch.setattr(cma.CMAEvolutionStrategy, "tell", other_tell)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = CliRunner().invoke(app, ["optimize", "braess-paper", "--budget", "16",
                                       "--popsize", "8", "--out", str(tmp_path / "p")])
    assert res.exit_code == 0, res.output
    assert any("something else" in str(w.message) for w in caught)


# ------------------------------------------------------------------------- small defects


def test_a_mistyped_scenario_gets_a_did_you_mean() -> None:
    for args in (["simulate", "braess-papr"], ["scenarios", "show", "siouxfals"],
                 ["evaluate", "two-rout"]):
        res = headway(*args)
        assert res.returncode == 2
        (line,) = res.stderr.strip().splitlines()
        close = {"braess-papr": "braess-paper", "siouxfals": "siouxfalls",
                 "two-rout": "two-route"}[args[-1]]
        assert line.startswith("error: ") and f"did you mean {close!r}?" in line, line


def test_a_policy_at_the_minimum_is_a_note_not_a_warning(tmp_path: Path) -> None:
    """`evaluate` of a policy sitting at the minimum warned "clipped on 76 of 76 links during
    1440 of 1440 steps", which read like a bug."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    run = tmp_path / "ppo"
    res = headway("train", "braess-paper", "--timesteps", "64", "--n-envs", "2", "--out", run,
                  "--no-progress", "--eval-freq", "0")
    assert res.returncode == 0, res.stderr
    model = PPO.load(run / "model.zip", device="cpu")
    with torch.no_grad():  # the mean action a little below -1 on every link, at every step
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.fill_(-1.2)
    model.save(run / "model.zip")
    res = headway("evaluate", "braess-paper", "-c", run / "model.zip")
    assert res.returncode == 0, res.stderr
    lines = res.stderr.strip().splitlines()
    assert not [ln for ln in lines if ln.startswith("warning:")], lines
    (note,) = [ln for ln in lines if ln.startswith("note:")]
    assert "sits at its minimum AV headway" in note and "5 of 5 controllable" in note
    assert "at every step" in note


# --------------------------------------------------------------------------- the report


#: The made-up minimum-headway TTT of every entry [veh·h] (test_newcomer's fake results).
MINIMUM_TTT = 99.0


def fake_results(shared_ttt: dict[int, float], selected_at: dict[int, int]
                 ) -> tuple[list, dict]:
    """test_newcomer's made-up results of the quick budget, with every central policy worse
    than the minimum headway and the network row's shared policy at ``shared_ttt`` (by seed),
    its checkpoint taken at ``selected_at`` steps (0: the untrained policy)."""
    from test_newcomer import _fake_results

    specs, results = _fake_results("quick")
    for r in results.values():
        kind, seed = r["spec"]["kind"], int(r["spec"]["seed"])
        if kind == "train":
            r["ttt_veh_h"] = 100.5 + 0.1 * seed
        elif kind == "train_shared":
            r |= {"ttt_veh_h": shared_ttt[seed], "selection_evaluations": 31,
                  "selected_at_timesteps": selected_at[seed]}
    return specs, results


def _report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
            shared_ttt: dict[int, float], selected_at: dict[int, int]) -> tuple[str, dict]:
    """The quick report of :func:`fake_results`, with the figures' legends recorded."""
    from headway.experiments.budgets import BUDGETS
    from headway.experiments.report import build_report
    from headway.viz import plots

    legends: dict[str, list[str]] = {}
    save = plots.save_png

    def recording(fig: Any, path: Any) -> None:
        legend = fig.axes[0].get_legend()
        if legend is not None:
            legends[Path(path).name] = [t.get_text() for t in legend.get_texts()]
        save(fig, path)

    monkeypatch.setattr(plots, "save_png", recording)
    specs, results = fake_results(shared_ttt, selected_at)
    summary = build_report(BUDGETS["quick"], tmp_path, specs, results, "test", 1.0)
    return (tmp_path / "report.md").read_text(), {"legends": legends, "summary": summary}


def test_sweep_legends_and_tables_count_the_seeds_the_results_hold(tmp_path, monkeypatch):
    """The sweep figures said "mean ± std over 5 seeds"; results.json held 3 per entry."""
    text, got = _report(tmp_path, monkeypatch, {0: 98.0, 1: 98.5}, {0: 0, 1: 9_600})
    summary = got["summary"]
    for key in ("mu_sweep", "alpha_sweep"):
        counts = {len(e["learned"]) for e in summary[key].values()}
        assert counts == {3}
        (label,) = [t for t in got["legends"][f"{key}.png"] if t.startswith("learned")]
        assert label == "learned policy (mean ± std over 3 seeds)"
    assert {len(e["learned"]) for e in summary["table1"].values()} == {5}
    assert "5 seeds per Table 1 entry, 3 seeds per sweep entry, 2 seeds per network-row entry" \
        in text
    assert re.search(r"± [\d.]+ \(3\) \|", text) and re.search(r"± [\d.]+ \(5\) \|", text)


def test_the_report_says_where_the_learned_policy_loses(tmp_path, monkeypatch) -> None:
    """The network row said the shared policy "has a lower mean TTT than … minimum" on 2 seeds,
    both scored on the episode their checkpoint was selected on, one the untrained policy; the
    sweeps showed the learned policy worse than the minimum everywhere, unsaid."""
    text, _ = _report(tmp_path, monkeypatch, {0: MINIMUM_TTT + 5.0, 1: MINIMUM_TTT - 1.0},
                      {0: 0, 1: 9_600})
    network = next(ln for ln in text.splitlines() if ln.startswith("**siouxfalls.**"))
    assert "seeds 0, 1" in network
    assert "the same episode it is scored on" in network and "untrained policy" in network
    assert "for seed 0 that is the untrained policy" in network
    loses = network.split("loses to: ", 1)[1]
    assert f"minimum headway ({MINIMUM_TTT:.2f} veh·h)" in loses
    for symbol in ("μ", "α"):
        assert f"above that of: uniform headway at every {symbol}, minimum headway at every " \
               f"{symbol}" in text
    assert "lower mean TTT than" not in text
