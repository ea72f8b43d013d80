"""Density maps of big networks (``headway.viz.network_map``) and ``headway simulate --map /
--gif``: the frames follow the rollout, colours follow the densities (the collection's colour
array and pixels of the rendered figure), both directions of a road sit side by side on their
right, parallel links apart, the automatic layout is said, the GIF has its frames and colours,
the files honour the umask, and bad options fail before anything is simulated."""

from __future__ import annotations

import copy
import os
import stat

import numpy as np
import pytest
from conftest import minimal_scenario_dict
from PIL import Image
from typer.testing import CliRunner

from headway.cli.app import app
from headway.core.arrays.params import make_params
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.simulation.dynamics import rollout
from headway.viz.network_map import (
    AUTO_LAYOUT_NOTE,
    CMAP,
    DensityFrames,
    animate_density_map,
    density_frames,
    density_map_figure,
    map_times_s,
    plot_density_map,
)


def _two_way() -> Scenario:
    """A (0, 0) -> B (1000, 0) and back, and B -> C (1000, 800): ab and ba are the two
    directions of one road; one CTM cell each."""
    doc = copy.deepcopy(minimal_scenario_dict())
    doc["nodes"] = [{"id": "A", "x": 0.0, "y": 0.0}, {"id": "B", "x": 1000.0, "y": 0.0},
                    {"id": "C", "x": 1000.0, "y": 800.0}]
    doc["links"] = [
        {"id": "ab", "from": "A", "to": "B", "length_m": 1000.0, "lanes": 2},
        {"id": "ba", "from": "B", "to": "A", "length_m": 1000.0, "lanes": 2},
        {"id": "bc", "from": "B", "to": "C", "length_m": 800.0, "lanes": 1},
    ]
    od = doc["demand"][0]
    doc["demand"] = [od, {**od, "origin": "B", "destination": "A"}]
    return parse_scenario(doc, "two-way")


def _frames(ratio_rows: list[list[float]], dt_s: float = 10.0) -> DensityFrames:
    r = np.asarray(ratio_rows, dtype=float)
    return DensityFrames(np.arange(r.shape[0]) * dt_s, r)


def _segments(drawn, panel: int = 0) -> np.ndarray:
    return np.asarray(drawn.collections[panel].get_segments())  # (C, 2, 2) [m]


def _pixel(drawn, xy_m: np.ndarray, panel: int = 0) -> np.ndarray:
    """RGB [0-1] of the rendered canvas at data point ``xy_m`` of map ``panel``."""
    fig = drawn.figure
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    x, y = drawn.axes[panel].transData.transform(xy_m)
    return rgba[int(round(rgba.shape[0] - y)), int(round(x)), :3] / 255.0


# ------------------------------------------------------------------------ geometry, colours


def test_both_directions_of_a_road_sit_side_by_side_on_their_right() -> None:
    sc = _two_way()
    drawn = density_map_figure(sc, _frames([[0.0, 0.0, 0.0]]), [0.0])
    seg = _segments(drawn)
    ab, ba = seg[0], seg[1]
    # ab runs +x: its right is -y; ba runs -x: its right is +y. Both parallel to the road.
    assert np.allclose(ab[:, 1], ab[0, 1]) and np.allclose(ba[:, 1], ba[0, 1])
    assert ab[0, 1] < 0.0 < ba[0, 1]
    assert ab[0, 0] < ab[1, 0] and ba[0, 0] > ba[1, 0]  # still drawn in their direction
    # Apart by more than a line width: the two strokes do not overlap.
    to_px = drawn.axes[0].transData.transform
    px_per_m = to_px([0.0, 1.0])[1] - to_px([0.0, 0.0])[1]
    width_px = drawn.collections[0].get_linewidths()[0] * drawn.figure.dpi / 72.0
    assert (ba[0, 1] - ab[0, 1]) * px_per_m > width_px


def test_colours_follow_the_densities_in_the_collection_and_the_pixels() -> None:
    sc = _two_way()
    # One direction jammed, the other empty; two frames.
    frames = _frames([[0.1, 0.9, 0.5], [1.0, 0.0, 0.25]])
    drawn = density_map_figure(sc, frames, [10.0, 0.0], panel_width_in=4.0, dpi=100)
    cmap = __import__("matplotlib").colormaps[CMAP]
    for panel, frame in ((0, 1), (1, 0)):
        lc = drawn.collections[panel]
        np.testing.assert_allclose(lc.get_array(), 100.0 * frames.ratio[frame])
        np.testing.assert_allclose(lc.to_rgba(lc.get_array()), cmap(frames.ratio[frame]))
        seg = _segments(drawn, panel)
        for c in range(3):
            mid = seg[c].mean(axis=0)
            np.testing.assert_allclose(_pixel(drawn, mid, panel), cmap(frames.ratio[frame, c])[:3],
                                       atol=0.02)
    assert [t.get_text() for t in drawn.titles] == ["t = 0.2 min", "t = 0 min"]
    assert drawn.frames == [1, 0]


def test_parallel_links_sit_next_to_each_other() -> None:
    sc = load_scenario("two-route")
    drawn = density_map_figure(sc, _frames([[0.0] * sum(lk.cells for lk in sc.links)]), [0.0])
    seg = _segments(drawn)
    first = {lk.id: sum(x.cells for x in sc.links[:i]) for i, lk in enumerate(sc.links)}
    pairs = [(a, b) for a in sc.links for b in sc.links
             if a.id < b.id and (a.from_node, a.to_node) == (b.from_node, b.to_node)]
    assert pairs, "two-route has parallel links"
    for a, b in pairs:
        sa, sb = seg[first[a.id]], seg[first[b.id]]
        assert np.linalg.norm(sa[0] - sb[0]) > 0.0


def test_sioux_falls_two_way_roads_are_drawn_apart() -> None:
    sc = load_scenario("siouxfalls")
    frames = _frames([[0.5] * len(sc.links)])
    drawn = density_map_figure(sc, frames, [0.0])
    seg = _segments(drawn)
    index = {(lk.from_node, lk.to_node): i for i, lk in enumerate(sc.links)}
    pairs = [(i, index[(lk.to_node, lk.from_node)]) for i, lk in enumerate(sc.links)
             if (lk.to_node, lk.from_node) in index]
    assert len(pairs) == len(sc.links)  # every road of Sioux Falls is two-way
    xy = {n.id: np.array([n.x_m, n.y_m]) for n in sc.nodes}
    for i, j in pairs:
        lk = sc.links[i]
        a, b = xy[lk.from_node], xy[lk.to_node]
        d = (b - a) / np.linalg.norm(b - a)
        v = seg[i].mean(axis=0) - (a + b) / 2
        side = d[0] * v[1] - d[1] * v[0]  # z of the cross product (direction x offset)
        assert side < 0.0, f"link {lk.id} is not on its right"  # negative: right of travel
        assert np.linalg.norm(seg[i].mean(axis=0) - seg[j].mean(axis=0)) > 0.0
    assert drawn.notes == ()
    texts = [t.get_text() for ax in drawn.axes for t in ax.texts]
    assert any(t.endswith(" km") for t in texts)  # the scale bar


def test_a_scenario_without_coordinates_is_laid_out_and_says_so(tmp_path) -> None:
    sc = parse_scenario(minimal_scenario_dict(), "no-coordinates")
    assert all(n.x_m is None for n in sc.nodes)
    drawn = plot_density_map(sc, _frames([[0.2, 0.4, 0.6]]), tmp_path / "m.png", [0.0])
    assert drawn.notes == (AUTO_LAYOUT_NOTE,)
    assert any(AUTO_LAYOUT_NOTE in t.get_text() for t in drawn.figure.texts)
    texts = [t.get_text() for ax in drawn.axes for t in ax.texts]
    assert not any(t.endswith(" km") or t.endswith(" m") for t in texts)  # no scale bar
    assert Image.open(tmp_path / "m.png").format == "PNG"


def test_the_frames_of_a_rollout_are_the_initial_state_then_each_step_end() -> None:
    sc = load_scenario("braess-highway")
    p = make_params(sc)
    r = rollout(p, p.network.link_human_headway_m)
    frames = density_frames(r)
    T = p.horizon_steps
    assert frames.ratio.shape == (T + 1, p.network.num_cells)
    np.testing.assert_allclose(frames.times_s, np.arange(T + 1) * p.dt_s)
    jam = p.cell_jam_density_vpm
    np.testing.assert_allclose(frames.ratio[1:], r.cell_density_vpm[:, 0] / jam, rtol=1e-12)
    init = (r.initial_state.vehicles[0].sum(axis=0))  # (M,) slots -> cells below
    start = np.zeros(p.network.num_cells)
    np.add.at(start, np.repeat(np.arange(p.network.num_cells),
                               np.diff(p.network.cell_slot_start)), init)
    np.testing.assert_allclose(frames.ratio[0], start / (jam * p.cell_length_m))
    assert frames.frame_at(0.0) == 0 and frames.frame_at(p.horizon_s) == T
    assert frames.frame_at(1.4 * p.dt_s) == 1 and frames.frame_at(1.6 * p.dt_s) == 2


def test_map_times_take_fractions_or_times_with_units() -> None:
    assert map_times_s("0.25,0.5,0.75,1", 7200.0) == (1800.0, 3600.0, 5400.0, 7200.0)
    assert map_times_s("30min, 1h,900s", 7200.0) == (1800.0, 3600.0, 900.0)
    with pytest.raises(ValueError, match="fraction of the horizon"):
        map_times_s("30", 7200.0)
    with pytest.raises(ValueError, match="past the horizon"):
        map_times_s("3h", 7200.0)
    with pytest.raises(ValueError, match="neither"):
        map_times_s("soon", 7200.0)


# ----------------------------------------------------------------------------------- GIF


def test_the_gif_has_its_frames_and_their_colours(tmp_path) -> None:
    import matplotlib

    sc = _two_way()
    ratio = np.stack([np.linspace(0, 1, 11), np.linspace(1, 0, 11), np.full(11, 0.5)], axis=1)
    frames = DensityFrames(np.arange(11) * 60.0, ratio)
    path = tmp_path / "m.gif"
    calls = []
    drawn, size = animate_density_map(sc, frames, path, max_frames=6, fps=5.0,
                                      progress=lambda d, n: calls.append((d, n)))
    assert size == path.stat().st_size
    assert calls == [(k, 6) for k in range(1, 7)]
    gif = Image.open(path)
    assert gif.n_frames == 6 and gif.info["duration"] == 200
    picks = [0, 2, 4, 6, 8, 10]  # 6 frames evenly over 11
    cmap = matplotlib.colormaps[CMAP]
    seg = _segments(drawn)
    # The figure keeps its geometry after saving: its transform locates the links' pixels.
    x, y = drawn.axes[0].transData.transform(seg[0].mean(axis=0))
    h = gif.size[1]
    for i, k in enumerate(picks):
        gif.seek(i)
        rgb = np.asarray(gif.convert("RGB"))[int(round(h - y)), int(round(x))] / 255.0
        np.testing.assert_allclose(rgb, cmap(ratio[k, 0])[:3], atol=0.03)


# ----------------------------------------------------------------------------------- CLI


def _invoke(*args: str):
    return CliRunner().invoke(app, list(args), catch_exceptions=False)


def test_simulate_writes_map_and_gif_with_the_umask(tmp_path) -> None:
    out = tmp_path / "run"
    old = os.umask(0o027)
    try:
        res = _invoke("simulate", "two-route", "--out", str(out), "--map", "--gif",
                      "--map-times", "0.5,1", "--gif-frames", "5")
    finally:
        os.umask(old)
    assert res.exit_code == 0, res.output
    assert "map.png, map.gif" in res.stdout
    assert res.stderr == ""  # coordinates given: no note; a short run: no progress
    for name in ("map.png", "map.gif"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o640
    assert Image.open(out / "map.gif").n_frames == 5
    assert Image.open(out / "map.png").format == "PNG"


def test_simulate_notes_an_automatic_layout(tmp_path) -> None:
    from conftest import to_toml

    path = tmp_path / "s.toml"
    path.write_text(to_toml(minimal_scenario_dict()))
    res = _invoke("simulate", str(path), "--out", str(tmp_path / "run"), "--map")
    assert res.exit_code == 0, res.output
    assert res.stderr.strip() == f"note: {AUTO_LAYOUT_NOTE}"


@pytest.mark.parametrize("args, message", [
    (["--map"], "--map needs --out"),
    (["--gif"], "--gif needs --out"),
    (["--out", "OUT", "--map", "--map-times", "2"], "--map-times: '2': a bare number"),
    (["--out", "OUT", "--gif", "--gif-frames", "0"], "--gif-frames must be a positive"),
])
def test_bad_map_options_fail_before_simulating(tmp_path, args, message) -> None:
    out = tmp_path / "run"
    res = _invoke("simulate", "two-route", *[str(out) if a == "OUT" else a for a in args])
    assert res.exit_code == 2
    assert res.stderr.startswith(f"error: {message}"), res.stderr
    assert res.stdout == "" and not out.exists()
