"""Scenario schema and validation: every validation error names the file, the field and the
reason (``"{source}: {field}: {reason}"``); valid documents parse to the values they give."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from conftest import builtin_scenario_dict, minimal_scenario_dict, scenario_dicts, to_toml
from hypothesis import given, settings

from headway.core.arrays.params import make_params
from headway.core.scenarios.builtins import builtin_descriptions, builtin_names
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.scenarios.spec import DemandSpec, ScenarioError
from headway.core.simulation.dynamics import initial_state, step

SRC = "scenarios/bad.toml"


def expect_error(data: dict[str, Any], field: str, *reason_parts: str,
                 source: str = SRC) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, source)
    err = info.value
    assert err.source == source
    assert err.field_name == field, f"field {err.field_name!r}, reason {err.reason!r}"
    for part in reason_parts:
        assert re.search(part, err.reason), f"{part!r} not in {err.reason!r}"
    assert str(err) == f"{source}: {field}: {err.reason}"
    assert "\n" not in str(err)
    assert isinstance(err, ValueError)
    return err


def _set(path: str, value: Any) -> Callable[[dict], None]:
    """A mutation ``doc[a][b]... = value`` for a dotted path with integer list indices."""

    def apply(d: dict) -> None:
        keys = [int(k) if k.isdigit() else k for k in path.split(".")]
        obj = d
        for k in keys[:-1]:
            obj = obj[k]
        if value is _DELETE:
            del obj[keys[-1]]
        else:
            obj[keys[-1]] = value

    return apply


_DELETE = object()


def _add_isolated_node_od(d: dict) -> None:
    d["nodes"].append({"id": "D"})
    d["demand"].append({"origin": "A", "destination": "D", "av_share": 0.0,
                        "times_s": [0.0], "rates_vps": [1.0]})


def _ctm(cells: int, dt: float = 1.0) -> Callable[[dict], None]:
    """CTM with ``cells`` cells on link bc. The minimum AV headway is raised to 4 m (n_c at most
    jam / 2), so that the backward wave is no faster than v and only v dt matters for CFL."""

    def apply(d: dict) -> None:
        d["simulation"]["link_model"] = "ctm"
        d["simulation"]["dt_s"] = dt
        d["defaults"]["av_headway_min_m"] = 4.0
        d["links"][1]["cells"] = cells

    return apply


# (id, mutation, field, reason regexes). The minimal document: A->B "ab", B->C "bc" (2 lanes,
# 1000 m), A->C "ac" (1 lane, 2500 m); v = 20 m/s, human headway 4 m, AV headway [2, 8] m,
# jam 0.5 veh/m/lane; one OD A->C; dt = 1 s; paper model.
REQUIRED_ERRORS = [
    # Unknown node.
    ("unknown-from", _set("links.1.from", "Z"), "links[1].from", r"unknown node 'Z'"),
    ("unknown-to", _set("links.2.to", "Q"), "links[2].to", r"unknown node 'Q'"),
    ("unknown-origin", _set("demand.0.origin", "X"), "demand[0].origin", r"unknown node 'X'"),
    ("unknown-destination", _set("demand.0.destination", 7), "demand[0].destination",
     r"unknown node '7'"),
    # Negative or zero length, lanes, speed (in the link, or inherited from [defaults]).
    ("zero-length", _set("links.0.length_m", 0.0), "links[0].length_m", r"> 0", r"got 0"),
    ("negative-length", _set("links.2.length_m", -5), "links[2].length_m", r"> 0", r"-5"),
    ("zero-lanes", _set("links.1.lanes", 0), "links[1].lanes", r"> 0", r"got 0"),
    ("negative-lanes", _set("links.2.lanes", -1.5), "links[2].lanes", r"> 0", r"-1\.5"),
    ("zero-speed", _set("links.2.free_flow_speed_mps", 0.0), "links[2].free_flow_speed_mps",
     r"> 0"),
    ("negative-speed", _set("links.0.free_flow_speed_mps", -3.0),
     "links[0].free_flow_speed_mps", r"> 0", r"-3"),
    ("negative-default-speed", _set("defaults.free_flow_speed_mps", -20.0),
     "links[0].free_flow_speed_mps", r"> 0", r"-20"),
    # An OD with no path.
    ("od-no-path-reversed", lambda d: d["demand"][0].update(origin="C", destination="A"),
     "demand[0]", r"no path from 'C' to 'A'"),
    ("od-no-path-isolated", _add_isolated_node_od, "demand[1]", r"no path from 'A' to 'D'"),
    # Unequal times_s / rates_vps.
    ("rates-shorter", _set("demand.0.rates_vps", [1.0, 2.0]), "demand[0].rates_vps",
     r"2 values", r"times_s has 3", r"equal"),
    ("times-shorter", _set("demand.0.times_s", [0.0]), "demand[0].rates_vps",
     r"3 values", r"times_s has 1"),
    # Critical density above jam density at the minimum headway: names link and values.
    # bc: 2 lanes / 1 m = 2 veh/m > jam 2 x 0.5 = 1 veh/m.
    ("nc-above-jam-min-headway", _set("links.1.av_headway_min_m", 1.0),
     "links[1].av_headway_min_m",
     r"link 'bc'", r"2/1 m", r"= 2 veh/m", r"jam density 1 veh/m", r"at least 2 m"),
    # ab: human-only n_c = 2 / 1.5 = 1.333 veh/m >= jam 1 veh/m.
    ("nc-above-jam-human", _set("links.0.human_headway_m", 1.5), "links[0].human_headway_m",
     r"link 'ab'", r"2/1\.5 m", r"1\.333 veh/m", r"jam density 1 veh/m"),
    # Reaching jam exactly with humans only is an error too (the diagram would be degenerate
    # for every AV fraction).
    ("nc-equal-jam-human", _set("links.2.human_headway_m", 2.0), "links[2].human_headway_m",
     r"link 'ac'", r"1/2 m", r"0\.5 veh/m reaches jam density 0\.5 veh/m"),
    # A CTM step breaking CFL: v dt = 20 m > cell length 1000 m / 100 = 10 m.
    ("cfl-cells", _ctm(100), "links[1].cells", r"CFL", r"link 'bc'", r"20 m/s \* 1 s = 20 m",
     r"cell length 10 m"),
    ("cfl-dt", _ctm(20, dt=5.0), "links[1].cells", r"CFL", r"20 m/s \* 5 s = 100 m",
     r"cell length 50 m"),
]

OTHER_ERRORS = [
    ("paper-model-cells", _set("links.0.cells", 3), "links[0].cells", r"one cell per link"),
    ("headway-bounds-order", _set("links.0.av_headway_max_m", 1.5),
     "links[0].av_headway_min_m", r"2(\.0)? m exceeds av_headway_max_m = 1\.5 m"),
    ("initial-above-storage", _set("links.0.initial_av", 1500.0), "links[0].initial_av",
     r"link 'ab'", r"1500", r"storage", r"1000 veh"),
    ("initial-on-unused-link",
     lambda d: (d["demand"][0].update(paths=[["ab", "bc"]]), d["links"][2].update(
         initial_human=5.0)),
     "links[2].initial_av", r"link 'ac'", r"no path uses it"),
    ("path-not-consecutive", _set("demand.0.paths", [["ab", "ac"]]), "demand[0].paths[0]",
     r"'ab' and 'ac' are not consecutive"),
    ("path-wrong-origin", _set("demand.0.paths", [["bc"]]), "demand[0].paths[0]",
     r"does not start at origin 'A'"),
    ("path-wrong-destination", _set("demand.0.paths", [["ab"]]), "demand[0].paths[0]",
     r"does not end at destination 'C'"),
    ("path-unknown-link", _set("demand.0.paths", [["ac"], ["zz"]]), "demand[0].paths[1]",
     r"unknown link 'zz'"),
    ("unknown-top-field", _set("horizon", 5), "horizon", r"unknown field"),
    ("unknown-link-field", _set("links.1.lane", 2), "links[1].lane", r"unknown field"),
    ("unknown-sim-field", _set("simulation.dt", 2), "simulation.dt", r"unknown field"),
    ("missing-link-to", _set("links.0.to", _DELETE), "links[0].to", r"required"),
    ("missing-jam", lambda d: d["defaults"].pop("jam_density_vpm_per_lane"),
     "links[0].jam_density_vpm", r"required"),
    ("both-jam-forms",
     lambda d: d["links"][0].update(jam_density_vpm=1.0, jam_density_vpm_per_lane=0.5),
     "links[0].jam_density_vpm", r"not both"),
    ("duplicate-link", _set("links.2.id", "ab"), "links[2].id", r"duplicate link id 'ab'"),
    ("duplicate-node", _set("nodes.2.id", "A"), "nodes[2].id", r"duplicate node id 'A'"),
    ("self-loop", _set("links.0.to", "A"), "links[0].to", r"same node"),
    ("av-share-range", _set("demand.0.av_share", 1.5), "demand[0].av_share", r"\[0, 1\]"),
    ("times-decreasing", _set("demand.0.times_s", [0.0, 20.0, 10.0]), "demand[0].times_s[2]",
     r"non-decreasing"),
    ("negative-rate", _set("demand.0.rates_vps", [1.0, -2.0, 0.0]), "demand[0].rates_vps[1]",
     r">= 0"),
    ("not-a-number", _set("links.0.lanes", "two"), "links[0].lanes", r"expected a number"),
    ("bool-not-a-number", _set("links.0.length_m", True), "links[0].length_m",
     r"expected a number"),
    ("infinite", _set("links.1.length_m", math.inf), "links[1].length_m", r"finite"),
    ("nan", _set("demand.0.rates_vps", [1.0, math.nan, 0.0]), "demand[0].rates_vps[1]",
     r"finite"),
    ("link-model", _set("simulation.link_model", "lwr"), "simulation.link_model",
     r"'paper' or 'ctm'"),
    ("zero-dt", _set("simulation.dt_s", 0.0), "simulation.dt_s", r"> 0"),
    ("zero-horizon", _set("simulation.horizon_steps", 0), "simulation.horizon_steps", r">= 1"),
    ("float-horizon", _set("simulation.horizon_steps", 10.5), "simulation.horizon_steps",
     r"integer"),
    ("negative-mu", _set("route_choice.mu_human", -0.1), "route_choice.mu_human", r">= 0"),
    ("no-name", _set("name", _DELETE), "name", r"required"),
    ("no-demand", _set("demand", []), "demand", r"required"),
    ("controllable-type", _set("links.0.controllable", "yes"), "links[0].controllable",
     r"true or false"),
    ("capacity-model", _set("links.1.capacity_model", "cacc"), "links[1].capacity_model",
     r"'mixed' or 'platoon', got 'cacc'"),
]


@pytest.mark.parametrize(("mutate", "field", "reasons"),
                         [pytest.param(m, f, r, id=i) for i, m, f, *r in REQUIRED_ERRORS])
def test_required_validation_errors(minimal_dict, mutate, field, reasons) -> None:
    parse_scenario(minimal_scenario_dict(), SRC)  # the unmutated document is valid
    mutate(minimal_dict)
    expect_error(minimal_dict, field, *reasons)


@pytest.mark.parametrize(("mutate", "field", "reasons"),
                         [pytest.param(m, f, r, id=i) for i, m, f, *r in OTHER_ERRORS])
def test_other_validation_errors(minimal_dict, mutate, field, reasons) -> None:
    mutate(minimal_dict)
    expect_error(minimal_dict, field, *reasons)


@pytest.mark.parametrize(("mutate", "field", "reasons"),
                         [pytest.param(m, f, r, id=i) for i, m, f, *r in REQUIRED_ERRORS[::3]])
def test_validation_errors_from_a_file_name_the_file(tmp_path, minimal_dict, mutate, field,
                                                     reasons) -> None:
    """Through load_scenario, the source in the message is the file path."""
    mutate(minimal_dict)
    path = tmp_path / "my scenario.toml"
    path.write_text(to_toml(minimal_dict), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.source == str(path)
    assert info.value.field_name == field
    assert str(info.value).startswith(f"{path}: {field}: ")
    # Also when given as a string path.
    with pytest.raises(ScenarioError) as info2:
        load_scenario(str(path))
    assert str(info2.value) == str(info.value)


def test_degenerate_critical_density_is_accepted(minimal_dict) -> None:
    """lanes / av_headway_min == jam exactly (jam spacing = minimum AV headway) is the
    braess-paper case: accepted, and the dynamics clamps n_c below jam."""
    minimal_dict["defaults"]["av_headway_min_m"] = 2.0  # = 1 / 0.5 veh/m/lane
    sc = parse_scenario(minimal_dict, SRC)
    assert sc.links[0].max_critical_density_vpm == pytest.approx(sc.links[0].jam_density_vpm)
    paper = load_scenario("braess-paper")
    assert paper.links[0].lanes / paper.links[0].av_headway_min_m == paper.links[0].jam_density_vpm


def test_cfl_at_the_limit_is_accepted(minimal_dict) -> None:
    """v dt == cell length exactly (Courant number 1) satisfies CFL."""
    _ctm(50)(minimal_dict)  # 1000 m / 50 = 20 m = 20 m/s x 1 s
    sc = parse_scenario(minimal_dict, SRC)
    assert sc.links[1].cells == 50
    _ctm(51)(minimal_dict)
    expect_error(minimal_dict, "links[1].cells", r"CFL")


def test_cfl_includes_backward_wave_speed(minimal_dict) -> None:
    """CFL bounds both characteristic speeds of the CTM: max(v, w) dt <= cell length, with the
    backward wave speed w = C / (jam - n_c) (Daganzo's CTM assumes w <= v). Here link bc has
    2 lanes, jam 1 veh/m and n_c up to 2 / 2.5 m = 0.8 veh/m, so w = 20 x 0.8 / 0.2 = 80 m/s;
    in 50 cells of 20 m with dt = 1 s, v dt = 20 m passes but w dt = 80 m is four cells per
    step. The scenario must be rejected (test_closed_form shows the wrong LWR states and shock
    speed that the CTM produces when only v dt is checked)."""
    minimal_dict["defaults"].update(human_headway_m=2.5, av_headway_min_m=2.5)
    minimal_dict["simulation"].update(link_model="ctm", dt_s=0.25)
    minimal_dict["links"][1]["cells"] = 50
    parse_scenario(minimal_dict, SRC)  # w dt = 20 m = the cell length: valid
    minimal_dict["simulation"]["dt_s"] = 1.0
    expect_error(minimal_dict, "links[1].cells", r"CFL", r"link 'bc'")


def test_missing_file_and_bad_toml(tmp_path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(missing)
    assert info.value.field_name == "file"
    assert str(info.value).startswith(f"{missing}: file: ")
    assert "two-route" in info.value.reason  # lists the built-ins
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[[links]\n", encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert info.value.field_name == "toml"
    assert str(info.value).startswith(f"{bad}: toml: ")
    with pytest.raises(ScenarioError, match="not a built-in"):
        load_scenario("no-such-builtin")


def test_non_utf8_file_is_a_scenario_error(tmp_path) -> None:
    """A file that is not UTF-8 text is an unreadable scenario: a ScenarioError naming the file,
    not a UnicodeDecodeError."""
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "Stra\xdfe"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert info.value.source == str(bad)
    assert info.value.field_name in ("file", "toml")


def test_file_roundtrip(tmp_path, minimal_dict) -> None:
    path = tmp_path / "ok.toml"
    path.write_text(to_toml(minimal_dict), encoding="utf-8")
    a = load_scenario(path)
    b = parse_scenario(minimal_dict, str(path))
    assert a == b
    assert a.source == str(path)


# ------------------------------------------------------------------------ parsed values


def test_parsed_values_and_defaults(minimal_dict) -> None:
    minimal_dict["links"][2]["jam_density_vpm"] = 0.8  # own whole-link value beats the default
    minimal_dict["links"][2]["controllable"] = False
    sc = parse_scenario(minimal_dict, SRC)
    ab, bc, ac = sc.links
    assert (ab.from_node, ab.to_node, ab.length_m, ab.lanes) == ("A", "B", 1000.0, 2.0)
    assert ab.free_flow_speed_mps == 20.0 and ab.human_headway_m == 4.0
    assert (ab.av_headway_min_m, ab.av_headway_max_m) == (2.0, 8.0)
    assert ab.jam_density_vpm == pytest.approx(1.0)  # 2 lanes x 0.5 per lane
    assert ac.jam_density_vpm == 0.8
    assert ab.controllable and not ac.controllable
    assert ab.cells == 1 and ab.initial_av == 0.0
    assert sc.simulation.link_model == "paper" and sc.simulation.horizon_steps == 20
    assert sc.simulation.control_interval_steps == 10
    assert sc.simulation.max_latency_factor == 100.0
    assert sc.link_index == {"ab": 0, "bc": 1, "ac": 2}
    assert sc.horizon_s == 20.0
    d = sc.demand[0]
    assert d.times_s == (0.0, 10.0, 20.0) and d.rates_vps == (1.0, 4.0, 0.0)
    assert d.paths is None
    assert bc.id == "bc"


def test_path_order_is_by_free_flow_time(minimal_dict) -> None:
    """Paths are sorted by free-flow time: ab-bc (2000 m / 20) = 100 s before ac = 125 s
    (it has 2500 m)."""
    sc = parse_scenario(minimal_dict, SRC)
    paths = sc.path_ids(0)
    fft = {lk.id: lk.length_m / lk.free_flow_speed_mps for lk in sc.links}
    times = [sum(fft[x] for x in p) for p in paths]
    assert times == sorted(times)
    assert paths == [("ab", "bc"), ("ac",)]


@pytest.mark.parametrize("limit", [3, 8])
def test_auto_paths_k_shortest_keeps_parallel_links(minimal_dict, limit) -> None:
    """With more simple paths than max_paths_per_od, ``paths = "auto"`` uses the max_paths_per_od
    shortest by free-flow time, and parallel links are distinct paths: 9 parallel links A -> C of
    1000, 1100, ... m give the ``limit`` shortest of them."""
    minimal_dict["nodes"] = [{"id": "A"}, {"id": "C"}]
    minimal_dict["links"] = [
        {"id": f"p{i}", "from": "A", "to": "C", "length_m": 1000.0 + 100.0 * i, "lanes": 1}
        for i in range(9)
    ]
    minimal_dict["route_choice"]["max_paths_per_od"] = limit
    sc = parse_scenario(minimal_dict, SRC)
    assert sc.path_ids(0) == [(f"p{i}",) for i in range(limit)]


def test_auto_paths_k_shortest_in_a_braess_graph(braess_paper) -> None:
    """Without parallel links: the k shortest simple paths by free-flow time."""
    d = replace(braess_paper.demand[0], paths=None)

    # Without initial vehicles: with k < 3, link 4's would lie on no path (invalid).
    empty = tuple(replace(lk, initial_av=0.0, initial_human=0.0) for lk in braess_paper.links)

    def limited(k: int):
        rc = replace(braess_paper.route_choice, max_paths_per_od=k)
        return replace(braess_paper, demand=(d,), route_choice=rc, links=empty)

    # Free-flow times: 0-2 and 1-3 take 8000 / 30 s, 0-4-3 takes 9000 / 30 s.
    assert limited(2).path_ids(0) == [("0", "2"), ("1", "3")]
    assert limited(1).path_ids(0) == [("0", "2")]
    assert limited(3).path_ids(0) == [("0", "2"), ("1", "3"), ("0", "4", "3")]


def test_demand_profile_is_piecewise_linear() -> None:
    d = DemandSpec("A", "B", 0.5, (10.0, 20.0, 20.0, 40.0), (0.0, 10.0, 4.0, 8.0))
    assert d.rate_vps(0.0) == 0.0  # held before the first breakpoint
    assert d.rate_vps(10.0) == 0.0
    assert d.rate_vps(15.0) == pytest.approx(5.0)
    assert d.rate_vps(19.999) == pytest.approx(10.0, rel=1e-3)
    assert d.rate_vps(20.0) == 4.0  # a step at duplicate times: the later value from then on
    assert d.rate_vps(30.0) == pytest.approx(6.0)
    assert d.rate_vps(40.0) == pytest.approx(8.0)
    assert d.rate_vps(1e6) == 8.0  # held after the last
    # A window [0, 3600) s at r veh/s releases r * 3600 vehicles at dt = 5 s, not one step more.
    window = DemandSpec("A", "B", 0.5, (0.0, 3600.0, 3600.0), (0.25, 0.25, 0.0))
    released = sum(window.rate_vps(k * 5.0) * 5.0 for k in range(1440))
    assert released == pytest.approx(0.25 * 3600.0, rel=1e-12)
    one = DemandSpec("A", "B", 0.5, (0.0,), (3.0,))
    assert one.rate_vps(0.0) == one.rate_vps(99.0) == 3.0


def test_braess_paper_demand_profile(braess_paper) -> None:
    """braess-paper's demand (the authors' notebook, docs/model.md): 0 at step 0, rising
    linearly to 250 veh/s at step 50, 0 at step 100 and after."""
    p = make_params(braess_paper)
    dem = p.demand_vps[:, 0]
    assert dem.shape == (braess_paper.simulation.horizon_steps + 1,)
    np.testing.assert_allclose(dem[:51], 5.0 * np.arange(51), rtol=1e-12)
    np.testing.assert_allclose(dem[50:101], 250.0 - 5.0 * np.arange(51), rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(dem[100:], 0.0)


def test_with_av_share_and_with_mu(braess_paper) -> None:
    s = braess_paper.with_av_share(0.3)
    for a, b in zip(braess_paper.links, s.links, strict=True):
        total = a.initial_av + a.initial_human
        assert b.initial_av + b.initial_human == pytest.approx(total)
        assert b.initial_av == pytest.approx(0.3 * total)
    assert all(d.av_share == 0.3 for d in s.demand)
    m = braess_paper.with_mu(2.5)
    assert m.route_choice.mu_av == m.route_choice.mu_human == 2.5
    with pytest.raises(ScenarioError):
        braess_paper.with_changes(links=tuple(
            type(lk)(**{**lk.__dict__, "av_headway_min_m": 0.1}) for lk in braess_paper.links))


# ----------------------------------------------------------------------------- built-ins


def test_builtin_registry() -> None:
    names = builtin_names()
    assert {"two-route", "braess-paper", "braess8-paper", "braess-highway"} <= set(names)
    assert names == sorted(names)
    desc = builtin_descriptions()
    assert set(desc) == set(names)
    assert all(isinstance(v, str) and "\n" not in v for v in desc.values())


@pytest.mark.parametrize("name", builtin_names())
def test_builtins_load_validate_and_step(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.source == f"<builtin {name}>"
    again = parse_scenario(builtin_scenario_dict(name), "x")  # same content as the file
    assert (again.links, again.demand, again.simulation) == (sc.links, sc.demand, sc.simulation)
    p = make_params(sc)
    state = initial_state(p, 2)
    total0 = state.total_vehicles()
    entered = np.zeros(2)
    exited = np.zeros(2)
    h = np.stack([p.network.link_av_headway_min_m, p.network.link_av_headway_max_m])
    for _ in range(5):
        state, out = step(state, h, p)
        entered += out.vehicles_entered
        exited += out.vehicles_exited
        assert all(np.all(np.isfinite(getattr(out, f))) for f in out.__dataclass_fields__)
    np.testing.assert_allclose(state.total_vehicles(), total0 + entered - exited, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(doc=scenario_dicts())
def test_random_documents_validate_and_roundtrip(doc) -> None:
    """The shared random-scenario strategy produces valid documents, and their TOML text loads
    to the same scenario."""
    sc = parse_scenario(doc, "<x>")
    assert len(sc.links) == len(doc["links"])
    import tomllib

    assert parse_scenario(tomllib.loads(to_toml(doc)), "<x>") == sc
