"""The run viewer without a browser: run folders (read, write, errors), the page's encoding and
``headway view`` on the command line. The page itself is tested in Chromium in
``test_viewer_browser.py``."""

from __future__ import annotations

import base64
import builtins
import csv
import gzip
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner
from viewer_support import make_test_runs

from headway.cli.app import app
from headway.viz.viewer import (
    LINK_COLUMNS,
    RunFolderError,
    ViewerOptions,
    build_viewer,
    read_run_folder,
)
from headway.viz.viewer.build import STORED, delta_code, quantise


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return make_test_runs(tmp_path_factory.mktemp("runs"))


def csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------------ run folders


def test_read_csv_run_matches_the_file(runs: dict[str, Path]) -> None:
    run = read_run_folder(runs["uniform"])
    rows = csv_rows(runs["uniform"] / "links.csv")
    assert list(rows[0]) == list(LINK_COLUMNS)
    ids = [lk.id for lk in run.scenario.links]
    assert run.links.density_vpm.shape == (200, len(ids))
    for r in rows[::37]:
        f, c = int(r["step"]), ids.index(r["link"])
        for name in ("density_vpm", "flow_vps", "speed_mps", "av_headway_m", "av_share"):
            assert getattr(run.links, name)[f, c] == pytest.approx(float(r[name]), rel=1e-9)
    net = csv_rows(runs["uniform"] / "network.csv")
    assert run.network.ttt_so_far_veh_h[-1] == pytest.approx(float(net[-1]["ttt_so_far_veh_h"]))
    assert run.summary["ttt_veh_h"] == pytest.approx(run.network.ttt_so_far_veh_h[-1])


def test_parquet_run_with_cells_reads_like_its_rollout(runs: dict[str, Path]) -> None:
    import pyarrow.parquet as pq  # a test dependency: the highway run is written as Parquet
    run = read_run_folder(runs["highway"])
    table = pq.read_table(runs["highway"] / "links.parquet").to_pydict()
    cells = [lk.cells for lk in run.scenario.links]
    assert max(cells) > 1 and run.links.density_vpm.shape[1] == sum(cells)
    base = np.concatenate([[0], np.cumsum(cells)[:-1]])
    ids = [lk.id for lk in run.scenario.links]
    for i in range(0, len(table["step"]), 997):
        col = base[ids.index(table["link"][i])] + table["cell"][i]
        assert run.links.flow_vps[table["step"][i], col] == table["flow_vps"][i]
    assert list(run.cell_in_link[: cells[0] + 1]) == [*range(cells[0]), 0]


def test_rows_in_any_order_read_the_same(runs: dict[str, Path], tmp_path: Path) -> None:
    shuffled = tmp_path / "run"
    shutil.copytree(runs["two_route"], shuffled)
    lines = (shuffled / "links.csv").read_text().splitlines()
    body = lines[1:]
    np.random.default_rng(0).shuffle(body)
    (shuffled / "links.csv").write_text("\n".join([lines[0], *body]) + "\n")
    a, b = read_run_folder(runs["two_route"]), read_run_folder(shuffled)
    np.testing.assert_array_equal(a.links.density_vpm, b.links.density_vpm)
    np.testing.assert_array_equal(a.links.time_s, b.links.time_s)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: (d / "scenario.toml").unlink(), r"not a run folder: no scenario\.toml"),
        (lambda d: (d / "links.csv").unlink(), r"no links\.csv or links\.parquet"),
        (lambda d: (d / "network.csv").unlink(), r"no network\.csv"),
        (lambda d: _edit_csv(d / "links.csv", 12, "link", "zz"),
         r"links\.csv: row 12: link 'zz' is not in scenario\.toml"),
        (lambda d: _edit_csv(d / "links.csv", 3, "cell", "3"),
         r"links\.csv: row 3: link '\w+' has 1 cell\(s\), got cell 3"),
        (lambda d: _edit_csv(d / "links.csv", 4, "cell", "0.5"), r"row 4: cell must be an integer"),
        (lambda d: _edit_csv(d / "links.csv", 9, "flow_vps", "fast"),
         r"links\.csv: row 9: flow_vps: not a number: 'fast'"),
        (lambda d: _edit_csv(d / "links.csv", 9, "flow_vps", "inf"), r"row 9: flow_vps is infinite"),
        (lambda d: _drop_line(d / "links.csv", 7), r"no row for step 1, link '1', cell 0"),
        (lambda d: _dup(d / "links.csv", 3), r"2 rows for step 0, link '2', cell 0"),
        (lambda d: _edit_csv(d / "network.csv", 4, "time_s", "x"),
         r"network\.csv: row 4: time_s: not a number"),
        (lambda d: _replace(d / "links.csv", "step,", "stop,", 1), r"links\.csv: no column step"),
        (lambda d: (d / "summary.json").write_text("[1, 2]"), r"summary\.json: expected a JSON object"),
        (lambda d: _replace(d / "scenario.toml", "lanes = 4", "lanes = -4", 1),
         r"scenario\.toml: links\[0\]\.lanes: must be > 0"),
    ],
)
def test_malformed_run_folders(runs: dict[str, Path], tmp_path: Path, edit, message) -> None:
    d = tmp_path / "run"
    shutil.copytree(runs["uniform"], d)
    edit(d)
    with pytest.raises(RunFolderError, match=message):
        read_run_folder(d)


def _edit_csv(path: Path, row: int, column: str, value: str) -> None:
    """Set ``column`` of data row ``row`` (1-based) of a CSV file."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    rows[row][rows[0].index(column)] = value
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)


def _replace(path: Path, old: str, new: str, count: int) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, count))


def _drop_line(path: Path, n: int) -> None:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:n] + lines[n + 1:]))


def _dup(path: Path, n: int) -> None:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines + [lines[n]]))


def test_parquet_without_pyarrow_is_a_clear_error(
    runs: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    real_import = builtins.__import__

    def no_pyarrow(name: str, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    with pytest.raises(RunFolderError, match=r"links\.parquet: reading Parquet needs the pyarrow"):
        read_run_folder(runs["highway"])


# ------------------------------------------------------------------------ encoding


def test_quantise_keeps_values_within_half_a_step_and_marks_nan() -> None:
    rng = np.random.default_rng(1)
    values = rng.uniform(-3, 50, size=(300, 7))
    values[:, 2] = 4.25  # a constant cell
    values[10:20, 4] = np.nan
    for bits in (8, 16):
        codes, lo, hi = quantise(values, bits)
        top = (1 << bits) - 2
        assert codes.shape == (7, 300)
        back = lo[:, None] + codes * ((hi - lo) / top)[:, None]
        finite = np.isfinite(values.T)
        step = (hi - lo) / top
        err = np.abs(np.where(finite, back - values.T, 0.0))
        assert np.all(err <= step[:, None] / 2 + 1e-5)
        assert np.all(codes[~finite] == top + 1) and np.all(codes[finite] <= top)
        assert np.all(back[2] == 4.25)
        # The delta code is undone by a running sum modulo 2^bits (what the page does).
        d = delta_code(codes)
        np.testing.assert_array_equal(np.cumsum(d.astype(np.int64), axis=1) % (1 << bits), codes)


def _page_meta_and_blobs(page_html: str) -> tuple[dict, list[bytes]]:
    meta = json.loads(re.search(r'<script type="application/json" id="hw-meta">(.*?)</script>',
                                page_html, re.S).group(1))
    blobs = [gzip.decompress(base64.b64decode(
        re.search(rf'<script type="application/octet-stream" id="{r["blob"]}">(.*?)</script>',
                  page_html, re.S).group(1))) for r in meta["runs"]]
    return meta, blobs


@pytest.mark.parametrize("bits", [8, 16])
def test_page_data_decodes_to_links_csv(runs: dict[str, Path], bits: int) -> None:
    """Decoding the page's data as the page does gives back links.csv to within a step."""
    page = build_viewer([read_run_folder(runs["uniform"])], ViewerOptions(bits=bits))
    meta, (blob,) = _page_meta_and_blobs(page.html)
    rm = meta["runs"][0]
    C, F = len(meta["cells"]["link"]), rm["frames"]
    codes = np.frombuffer(blob, dtype="<u1" if bits == 8 else "<u2").reshape(len(STORED), C, F)
    codes = np.cumsum(codes.astype(np.int64), axis=2) % (1 << bits)
    lo = np.frombuffer(base64.b64decode(rm["lo"]), "<f4").reshape(len(STORED), C)
    hi = np.frombuffer(base64.b64decode(rm["hi"]), "<f4").reshape(len(STORED), C)
    top = (1 << bits) - 2
    step = (hi.astype(float) - lo) / top
    ids = meta["links"]["id"]
    for r in csv_rows(runs["uniform"] / "links.csv")[::11]:
        f, c = int(r["step"]), ids.index(r["link"])
        for q, name in enumerate(STORED):
            value = lo[q, c] + codes[q, c, f] * step[q, c]
            assert abs(value - float(r[name])) <= step[q, c] / 2 + 1e-6 * abs(float(r[name]))
    assert rm["time_s"] == [float(r["time_s"]) for r in csv_rows(runs["uniform"] / "network.csv")]


def test_page_is_self_contained(runs: dict[str, Path]) -> None:
    page = build_viewer([read_run_folder(runs["uniform"]), read_run_folder(runs["minimum"])])
    html = page.html
    assert "default-src 'none'" in html  # the browser itself refuses any request
    assert not re.search(r"""(?:src|href)\s*=\s*["'](?!data:)""", html)
    assert not re.search(r"https?://", html)
    assert not re.search(r"\{\{(TITLE|STYLE|SCRIPT|DATA)\}\}", html)
    assert html.count('type="application/octet-stream"') == 2
    assert page.notes == ()


def test_two_runs_of_different_networks_are_refused(runs: dict[str, Path]) -> None:
    with pytest.raises(RunFolderError, match="different networks"):
        build_viewer([read_run_folder(runs["uniform"]), read_run_folder(runs["two_route"])])


def test_missing_coordinates_give_a_layout_and_a_note(runs: dict[str, Path]) -> None:
    page = build_viewer([read_run_folder(runs["bare"])])
    meta, _ = _page_meta_and_blobs(page.html)
    assert meta["layout_auto"] is True
    xy = np.array([meta["nodes"]["x_m"], meta["nodes"]["y_m"]]).T
    assert np.all(np.isfinite(xy)) and len({tuple(p) for p in xy.round(3)}) == 4
    assert len(page.notes) == 1 and "laid out automatically" in page.notes[0]


# ------------------------------------------------------------------------ command line


def _cli(args: list[str]) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, ["view", *args])
    return result.exit_code, result.stdout, result.stderr


def test_cli_writes_one_html_file(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "page.html"
    code, stdout, stderr = _cli([str(runs["uniform"]), str(runs["minimum"]), "--out", str(out)])
    assert code == 0, stderr
    assert f"wrote {out}" in stdout and stderr == ""
    assert out.read_text().startswith("<!doctype html>")


@pytest.mark.parametrize("case", ["not_a_run", "no_folder", "different_networks", "bad_bits"])
def test_cli_bad_input_is_one_error_line_and_exit_2(
    runs: dict[str, Path], tmp_path: Path, case: str
) -> None:
    (tmp_path / "empty").mkdir()
    args = {
        "not_a_run": [str(tmp_path / "empty")],
        "no_folder": [str(tmp_path / "nowhere")],
        "different_networks": [str(runs["uniform"]), str(runs["two_route"])],
        "bad_bits": [str(runs["uniform"]), "--bits", "12"],
    }[case]
    code, stdout, stderr = _cli([*args, "--out", str(tmp_path / "page.html")])
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert not (tmp_path / "page.html").exists()


def test_cli_says_when_it_lays_out_the_nodes(runs: dict[str, Path], tmp_path: Path) -> None:
    code, _, stderr = _cli([str(runs["bare"]), "--out", str(tmp_path / "p.html")])
    assert code == 0
    assert stderr.startswith("note: ") and "laid out automatically" in stderr


def test_csv_columns_are_written_by_dtype_as_each_cell_would_be() -> None:
    """links.csv formats a column by its dtype (one format per column, not a type test per
    cell): the text of every cell is the per-cell rule's, NaN, infinities, -0, denormals,
    integers, booleans, strings and mixed objects included."""
    import csv
    import io

    from headway.viz.viewer.run_folder import _cell_text, _csv

    table = {
        "f": np.array([1.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 123456789.123456, 1 / 3]),
        "i": np.array([0, -5, 2**40, 7, 8, 9, 10, 11], dtype=np.int64),
        "b": np.array([True, False] * 4),
        "s": np.array(["a", "b,c", "", "d", "e", "f", "g", "h"]),
        "o": np.array([1, "x", 2.5, np.nan, 3, 4, 5, 6], dtype=object),
        "f32": np.linspace(0.1, 0.8, 8, dtype=np.float32),
    }
    rows = list(csv.reader(io.StringIO(_csv(table))))
    assert rows[0] == list(table)
    for j, col in enumerate(table.values()):
        assert [r[j] for r in rows[1:]] == [_cell_text(v) for v in col.tolist()]
    assert [r[0] for r in rows[1:4]] == ["1", "-0", "nan"]
