"""Issue 28: the figures the docs state for the built-in scenarios are either printed by the
current code (these tests run ``headway evaluate NAME --json`` as a user would and compare) or
sit in a section that says when and at which commit they were measured.

The constant-headway figures from before the destination-based core (the "before" columns of
docs/model.md's table) are the ones that went stale: each occurrence of one outside that table
must be in a section carrying ``measured on YYYY-MM-DD at commit HASH``, HASH a commit of this
repository.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
MARK = re.compile(r"measured on (\d{4}-\d{2}-\d{2}) at commit ([0-9a-f]{7,40})")


@cache
def baselines(name: str) -> tuple[float, float]:
    """(uniform, minimum) TTT [veh·h] as ``headway evaluate NAME --json`` prints them."""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    res = subprocess.run([sys.executable, "-m", "headway.cli.app", "evaluate", name, "--json"],
                         capture_output=True, text=True, env=env, timeout=600, check=False)
    assert res.returncode == 0, res.stderr
    rows = {r["controller"]: r["ttt_veh_h"] for r in json.loads(res.stdout)}
    return rows["uniform"], rows["minimum"]


def _model_table() -> dict[str, list[str]]:
    """docs/model.md's table of the constant-headway figures: scenario -> [uniform before,
    uniform now, minimum before, minimum now] as written."""
    text = (DOCS / "model.md").read_text(encoding="utf-8")
    start = text.index("| scenario | uniform before | uniform now | minimum before | minimum now |")
    rows = {}
    for line in text[start:].splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def _number(text: str) -> float:
    return float(text.replace(",", ""))


def test_model_md_states_the_baselines_the_code_prints() -> None:
    rows = _model_table()
    assert set(rows) == {"braess-paper", "braess8-paper", "braess-paradox", "braess-highway",
                         "two-route"}
    for name, (_, uniform_now, _, minimum_now) in rows.items():
        u, m = baselines(name)
        assert _number(uniform_now) == round(u, 2), name
        assert _number(minimum_now) == round(m, 2), name


def test_paradox_md_opens_with_the_current_braess_paper_figures() -> None:
    text = (DOCS / "paradox.md").read_text(encoding="utf-8")
    m = re.search(r"the minimum headway is ([\d.]+)% \*better\* than uniform\s*\n?\s*"
                  r"\(`headway simulate braess-paper --headway uniform\|minimum`: ([\d.]+) vs "
                  r"([\d.]+) veh·h[;)]", text)
    assert m, "the opening sentence of docs/paradox.md changed"
    u, mn = baselines("braess-paper")
    assert (float(m.group(2)), float(m.group(3))) == (round(u, 2), round(mn, 2))
    assert float(m.group(1)) == round(100 * (u - mn) / u, 1)
    m = re.search(r"`braess-paradox` today:\s+uniform\s+([\d.]+) veh·h,\s+minimum\s+([\d.]+) veh·h",
                  text)
    assert m, "docs/paradox.md no longer states the built-in's current figures"
    u, mn = baselines("braess-paradox")
    assert (float(m.group(1)), float(m.group(2))) == (round(u, 2), round(mn, 2))


def _sections(text: str) -> list[str]:
    """The text between headings (any level)."""
    return re.split(r"(?m)^#{1,6} ", text)


def _is_commit(ref: str) -> bool:
    res = subprocess.run(["git", "-C", str(REPO), "cat-file", "-e", f"{ref}^{{commit}}"],
                         capture_output=True, check=False)
    return res.returncode == 0


def test_every_pre_core_figure_says_when_it_was_measured() -> None:
    stale: set[str] = set()
    for before_u, _, before_m, _ in _model_table().values():
        for fig in (before_u, before_m):
            if fig not in {r[1] for r in _model_table().values()} | {
                    r[3] for r in _model_table().values()}:  # not also a current figure
                stale.add(fig.replace(",", ""))
    assert "704.78" in stale and "686.41" in stale
    pattern = re.compile(r"(?<![\d.,])(" + "|".join(re.escape(f) for f in sorted(stale))
                         + r")\d?(?![\d])")
    have_git = (REPO / ".git").exists()
    unmarked = []
    for doc in sorted(DOCS.glob("*.md")) + [REPO / "README.md"]:
        for section in _sections(doc.read_text(encoding="utf-8")):
            if doc.name == "model.md" and "uniform before" in section:
                continue  # the table of before and now itself
            found = pattern.findall(section.replace(",", ""))
            if not found:
                continue
            mark = MARK.search(section)
            if mark is None:
                unmarked.append(f"{doc.name}: '{section.splitlines()[0]}' states {found[0]}")
            elif have_git:
                assert _is_commit(mark.group(2)), f"{doc.name}: no commit {mark.group(2)}"
    assert not unmarked, "\n".join(unmarked)


@pytest.mark.parametrize("doc", ["control.md", "control-training.md", "control-agents.md",
                                 "control-network.md", "control-twin.md", "optimize.md",
                                 "benchmarks.md", "benchmarks-networks.md",
                                 "benchmarks-training.md"])
def test_digit_for_digit_claims_name_their_commit(doc: str) -> None:
    """A doc that says its table is a run's "digit for digit" says which run: the section
    names the commit it was measured at."""
    for section in _sections((DOCS / doc).read_text(encoding="utf-8")):
        if "digit for digit" in section:
            assert MARK.search(section), f"{doc}: '{section.splitlines()[0]}'"
