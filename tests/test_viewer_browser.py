"""The viewer page in a real browser: headless Chromium (Debian's ``chromium``) driven by
playwright. Values are checked against the run folder's own files, read here with the csv
module or pyarrow, not through the viewer's reader.

Without Chromium or playwright these tests skip locally and FAIL under CI (``CI=true``).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from viewer_support import make_test_runs

from headway import load_scenario
from headway.viz.viewer import ViewerOptions, read_run_folder, write_viewer
from headway.viz.viewer.browser import browser_missing, open_browser

# After an input, the page draws on the next animation frame: wait for two.
NEXT_FRAMES = "() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))"


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    reason = browser_missing()
    if reason:
        if os.environ.get("CI") == "true":
            pytest.fail(f"browser tests need Chromium and playwright under CI: {reason}")
        pytest.skip(reason)
    with open_browser(1280, 900) as ctx:
        yield ctx


@dataclass
class Loaded:
    page: Any
    url: str
    console: list[tuple[str, str]] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def eval(self, js: str, arg: Any = None) -> Any:
        return self.page.evaluate(js, arg)

    def settle(self) -> None:
        self.page.evaluate(NEXT_FRAMES)


def load(ctx: Any, html: Path) -> Loaded:
    page = ctx.new_page()
    loaded = Loaded(page, html.as_uri())
    page.on("console", lambda m: loaded.console.append((m.type, m.text)))
    page.on("pageerror", lambda e: loaded.errors.append(str(e)))
    page.on("request", lambda r: loaded.requests.append(r.url))
    page.goto(loaded.url)
    page.evaluate("window.headwayViewer.ready")
    loaded.settle()
    return loaded


@pytest.fixture(scope="module")
def pages(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Run folders and their pages (16-bit values, so that hover values are precise)."""
    root = tmp_path_factory.mktemp("viewer")
    runs = make_test_runs(root)
    out = dict(runs)
    opts = ViewerOptions(bits=16)
    for name in ("uniform", "highway", "bare"):
        out[f"{name}.html"] = root / f"{name}.html"
        write_viewer([read_run_folder(runs[name])], out[f"{name}.html"], opts)
    out["two.html"] = root / "two.html"
    write_viewer([read_run_folder(runs["uniform"]), read_run_folder(runs["minimum"])],
                 out["two.html"], opts)
    return out


def links_csv(run: Path) -> dict[tuple[int, str, int], dict[str, float]]:
    """links.csv as {(step, link, cell): {column: value}}."""
    with open(run / "links.csv", newline="") as fh:
        return {(int(r["step"]), r["link"], int(r["cell"])):
                {k: float(v) for k, v in r.items() if k not in ("link",)}
                for r in csv.DictReader(fh)}


def jam_vpm(run: Path) -> dict[str, float]:
    return {lk.id: lk.jam_density_vpm for lk in load_scenario(run / "scenario.toml").links}


def move_slider_to(p: Loaded, frame: int) -> None:
    """Move the time slider with the keyboard, as a person would."""
    slider = p.page.locator("#hw-slider")
    slider.focus()
    slider.press("Home")
    for _ in range(frame):
        slider.press("ArrowRight")
    p.settle()
    assert int(slider.input_value()) == frame
    assert p.eval("window.headwayViewer.tick") == frame


def pixel_at_cell(p: Loaded, map_index: int, link: str, cell: int = 0) -> tuple[int, ...]:
    pt = p.eval(f"window.headwayViewer.cellPoint({map_index}, {link!r}, {cell})")
    return tuple(p.eval(f"window.headwayViewer.pixel({map_index}, {pt['x']}, {pt['y']})"))


def close(a: tuple[int, ...], b: list[int] | tuple[int, ...], tol: int = 2) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=False))


def shown(p: Loaded, row: str, run: int = 0) -> str:
    return p.page.locator(f'#hw-tip tr[data-q="{row}"] td.v[data-run="{run}"]').inner_text()


def display_tolerance(text: str, quant_step: float) -> float:
    """Half a unit of the last digit shown, plus half a quantisation step."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return 0.5 * 10.0 ** -decimals + quant_step / 2 + 1e-9


# ------------------------------------------------------------------------------ tests


def test_page_loads_with_no_console_error_and_no_request(browser: Any, pages: dict) -> None:
    for name in ("uniform.html", "two.html", "highway.html"):
        p = load(browser, pages[name])
        assert p.errors == []
        assert [m for m in p.console if m[0] in ("error", "warning")] == []
        assert p.requests == [p.url]  # the file itself, nothing else
        assert p.page.locator("#hw-error").is_hidden()
        p.page.close()


def test_moving_the_slider_recolours_a_link_as_its_density_changes(browser: Any, pages: dict) -> None:
    rows, jam = links_csv(pages["uniform"]), jam_vpm(pages["uniform"])
    ratio = {(s, lk): v["density_vpm"] / jam[lk] for (s, lk, _), v in rows.items()}
    # The link and step whose density ratio moved furthest from step 0.
    step, link = max(ratio, key=lambda k: abs(ratio[k] - ratio[(0, k[1])]))
    assert abs(ratio[(step, link)] - ratio[(0, link)]) > 0.1
    p = load(browser, pages["uniform.html"])
    before = pixel_at_cell(p, 0, link)
    assert close(before, p.eval("([v]) => window.headwayViewer.colourOf(0, v)", [ratio[(0, link)]]))
    move_slider_to(p, step)
    after = pixel_at_cell(p, 0, link)
    assert close(after, p.eval("([v]) => window.headwayViewer.colourOf(0, v)", [ratio[(step, link)]]))
    assert not close(before, after, tol=10)
    # The colour map runs from green (free) to red (jam): the denser moment is redder.
    dense, light = (after, before) if ratio[(step, link)] > ratio[(0, link)] else (before, after)
    assert dense[0] - dense[1] > light[0] - light[1]


@pytest.mark.parametrize("link, step", [("0", 60), ("3", 150), ("4", 17)])
def test_hovering_a_link_shows_the_value_links_csv_holds(
    browser: Any, pages: dict, link: str, step: int
) -> None:
    rows = links_csv(pages["uniform"])
    series = np.array([rows[(s, link, 0)]["density_vpm"] for s in range(200)])
    flows = np.array([rows[(s, link, 0)]["flow_vps"] for s in range(200)])
    p = load(browser, pages["uniform.html"])
    move_slider_to(p, step)
    pt = p.eval(f"window.headwayViewer.cellPoint(0, {link!r}, 0)")
    p.page.mouse.move(pt["x"], pt["y"])
    p.settle()
    tip = p.page.locator("#hw-tip")
    assert tip.is_visible()
    assert tip.locator(".hw-tip-head").inner_text().startswith(f"link {link}:")
    text = shown(p, "density")
    step_vpkm = (series.max() - series.min()) / 65534 * 1000
    assert abs(float(text) - rows[(step, link, 0)]["density_vpm"] * 1000) <= display_tolerance(
        text, step_vpkm)
    text = shown(p, "flow")
    step_vph = (flows.max() - flows.min()) / 65534 * 3600
    assert abs(float(text) - rows[(step, link, 0)]["flow_vps"] * 3600) <= display_tolerance(
        text, step_vph)
    assert float(shown(p, "av_headway")) == pytest.approx(rows[(step, link, 0)]["av_headway_m"],
                                                          abs=0.01)


def test_hovering_a_cell_of_a_ctm_link_shows_that_cell(browser: Any, pages: dict) -> None:
    import pyarrow.parquet as pq  # a test dependency: the highway run is written as Parquet
    t = pq.read_table(pages["highway"] / "links.parquet").to_pydict()
    sc = load_scenario(pages["highway"] / "scenario.toml")
    steps = sorted(set(t["step"]))
    value = {(s, lk, c): d for s, lk, c, d in zip(t["step"], t["link"], t["cell"],
                                                   t["density_vpm"], strict=True)}
    # A step and a link whose cells differ most in density.
    link = next(lk for lk in sc.links if lk.cells > 2)
    step = max(steps[::10], key=lambda s: np.ptp([value[(s, link.id, c)] for c in range(link.cells)]))
    cell = int(np.argmax([value[(step, link.id, c)] for c in range(link.cells)]))
    other = int(np.argmin([value[(step, link.id, c)] for c in range(link.cells)]))
    assert value[(step, link.id, cell)] > value[(step, link.id, other)]
    p = load(browser, pages["highway.html"])
    p.eval(f"window.headwayViewer.setTick({steps.index(step)})")
    p.settle()
    for k in (cell, other):
        pt = p.eval(f"window.headwayViewer.cellPoint(0, {link.id!r}, {k})")
        p.page.mouse.move(pt["x"], pt["y"])
        p.settle()
        head = p.page.locator("#hw-tip .hw-tip-head").inner_text()
        assert f"cell {k + 1} of {link.cells}" in head
        cells = [value[(s, link.id, k)] for s in steps]
        text = shown(p, "density")
        tol = display_tolerance(text, (max(cells) - min(cells)) / 65534 * 1000)
        assert abs(float(text) - value[(step, link.id, k)] * 1000) <= tol


def test_two_runs_share_one_clock(browser: Any, pages: dict) -> None:
    p = load(browser, pages["two.html"])
    clocks = """() => {
        const v = window.headwayViewer;
        return {master: v.times[v.tick],
                maps: [...document.querySelectorAll('.hw-map-clock')].map((e) => Number(e.dataset.timeS))};
    }"""
    assert p.page.locator(".hw-map").count() == 2
    p.page.locator("#hw-play").click()
    seen = set()
    for _ in range(6):
        p.page.wait_for_timeout(120)
        c = p.eval(clocks)
        assert c["maps"] == [c["master"], c["master"]]
        seen.add(c["master"])
    p.page.locator("#hw-play").click()
    assert len(seen) >= 3  # the clock moved while playing
    move_slider_to(p, 60)
    c = p.eval(clocks)
    times = {int(r["step"]): float(r["time_s"]) for r in csv.DictReader(open(pages["uniform"] / "network.csv"))}
    assert c["maps"] == [times[60], times[60]]
    # Both columns of the hover box hold their own run's links.csv value.
    pt = p.eval("window.headwayViewer.cellPoint(1, '0', 0)")
    p.page.mouse.move(pt["x"], pt["y"])
    p.settle()
    for run, name in ((0, "uniform"), (1, "minimum")):
        rows = links_csv(pages[name])
        series = [rows[(s, "0", 0)]["density_vpm"] for s in range(200)]
        text = shown(p, "density", run)
        tol = display_tolerance(text, (max(series) - min(series)) / 65534 * 1000)
        assert abs(float(text) - rows[(60, "0", 0)]["density_vpm"] * 1000) <= tol
    assert shown(p, "av_headway", 0) != shown(p, "av_headway", 1)


def test_colour_by_speed_uses_the_speed_column(browser: Any, pages: dict) -> None:
    rows = links_csv(pages["uniform"])
    p = load(browser, pages["uniform.html"])
    p.page.select_option("#hw-mode", label="speed [km/h]")
    move_slider_to(p, 40)
    mode = p.eval("document.getElementById('hw-mode').value")
    assert "km/h" in p.page.locator("#hw-legend-canvas").get_attribute("aria-label")
    for link in ("0", "1", "4"):
        kmh = rows[(40, link, 0)]["speed_mps"] * 3.6
        expected = p.eval(f"([v]) => window.headwayViewer.colourOf({mode}, v)", [kmh])
        assert close(pixel_at_cell(p, 0, link), expected)


def test_missing_coordinates_are_said_on_the_page(browser: Any, pages: dict) -> None:
    p = load(browser, pages["bare.html"])
    note = p.page.locator("#hw-note")
    assert note.is_visible() and "laid out automatically" in note.inner_text()
    assert p.errors == []
    p0 = load(browser, pages["uniform.html"])
    assert p0.page.locator("#hw-note").is_hidden()


def test_play_advances_and_pause_stops(browser: Any, pages: dict) -> None:
    p = load(browser, pages["uniform.html"])
    p.page.select_option("#hw-speed", "60")
    p.page.keyboard.press("Space")
    p.page.wait_for_timeout(500)
    p.page.keyboard.press("Space")
    p.settle()
    tick = p.eval("window.headwayViewer.tick")
    assert 5 <= tick < 200 and not p.eval("window.headwayViewer.playing")
    p.page.wait_for_timeout(200)
    assert p.eval("window.headwayViewer.tick") == tick
    assert math.isclose(float(p.page.locator("#hw-slider").input_value()), tick)


def test_a_clicked_link_keeps_its_box_and_follows_the_clock(browser: Any, pages: dict) -> None:
    rows = links_csv(pages["uniform"])
    p = load(browser, pages["uniform.html"])
    move_slider_to(p, 30)
    pt = p.eval("window.headwayViewer.cellPoint(0, '1', 0)")
    p.page.mouse.click(pt["x"], pt["y"])
    p.page.mouse.move(5, 5)  # leaving the map does not close a clicked box
    for step in (30, 31, 90):
        if step != 30:
            move_slider_to(p, step)
        assert p.page.locator("#hw-tip").is_visible()
        text = shown(p, "av_share")
        assert abs(float(text) - rows[(step, "1", 0)]["av_share"] * 100) <= display_tolerance(
            text, 100 / 65534)
        end_s = int(rows[(step, "1", 0)]["time_s"])  # the row is the state at the step's end
        assert end_s == step + 1
        assert f"t = 0:{end_s // 60:02d}:{end_s % 60:02d}" in p.page.locator(
            "#hw-tip .hw-tip-sub").inner_text()
    box = p.page.locator("#hw-maps canvas").bounding_box()
    p.page.mouse.click(box["x"] + 3, box["y"] + 3)  # a click on no link closes it
    p.settle()
    assert p.page.locator("#hw-tip").is_hidden()


def test_wheel_zooms_about_the_pointer_and_double_click_resets(browser: Any, pages: dict) -> None:
    p = load(browser, pages["uniform.html"])
    nodes = "() => window.headwayViewer.maps[0].P.map((q) => [q[0], q[1]])"
    box = p.page.locator("#hw-maps canvas").bounding_box()
    before = np.array(p.eval(nodes))
    at = (round(box["x"] + box["width"] * 0.3), round(box["y"] + box["height"] * 0.6))
    pointer = np.array([at[0] - box["x"], at[1] - box["y"]])  # in canvas coordinates
    p.page.mouse.move(*at)
    p.page.mouse.wheel(0, -400)
    p.settle()
    after = np.array(p.eval(nodes))
    # Every node moved away from the pointer by one common factor > 1: a zoom about the pointer.
    factor = np.linalg.norm(after - pointer, axis=1) / np.linalg.norm(before - pointer, axis=1)
    assert factor.min() > 1.5 and np.ptp(factor) < 1e-3 * factor.mean()
    np.testing.assert_allclose(after - pointer, factor.mean() * (before - pointer), atol=0.5)
    p.page.mouse.dblclick(*at)
    p.settle()
    np.testing.assert_allclose(np.array(p.eval(nodes)), before, atol=1e-6)


def test_the_time_axis_unit_never_runs_into_a_tick_label(browser: Any, pages: dict) -> None:
    """Issue 28: the last tick label was drawn into the unit ("time [min]120")."""
    for name in ("uniform.html", "highway.html"):
        for width in (640, 1280):
            p = load(browser, pages[name])
            p.page.set_viewport_size({"width": width, "height": 900})
            p.page.evaluate("window.dispatchEvent(new Event('resize'))")
            p.settle()
            axis = p.eval("window.headwayViewer.timeAxis()")
            assert axis["unit"]["text"] in ("time [min]", "time [h]")
            assert len(axis["ticks"]) >= 2, axis
            for tick in axis["ticks"]:
                assert tick["right"] < axis["unit"]["left"], (name, width, tick, axis["unit"])
            p.page.close()
