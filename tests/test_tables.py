"""External CSV tables in scenario files: reading (typed rows, demand profiles, errors that name
the CSV file, the line and the column), writing (small tables inline, large ones as CSV) and exact
round trips; the node field ``through``."""

from __future__ import annotations

import math
import re
import tempfile
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import minimal_scenario_dict, scenario_dicts
from hypothesis import given, settings

from headway.core.scenarios.builtins import builtin_names
from headway.core.scenarios.parse import load_scenario, parse_scenario
from headway.core.scenarios.scenario import Scenario
from headway.core.scenarios.spec import DemandSpec, ScenarioError
from headway.core.scenarios.tables import resolve_tables
from headway.core.scenarios.write import scenario_files, scenario_to_files, scenario_to_toml

_HEAD = """name = "tables"
nodes = { file = "nodes.csv" }
links = { file = "links.csv" }
demand = { file = "demand.csv" }

[simulation]
dt_s = 1.0
horizon_steps = 20

[defaults]
free_flow_speed_mps = 20.0
human_headway_m = 4.0
av_headway_min_m = 2.0
av_headway_max_m = 8.0
jam_density_vpm_per_lane = 0.5

[demand_profiles.peak]
times_s = [0.0, 10.0, 20.0]
factors = [0.25, 1.0, 0.0]
"""
_NODES = "id,x,y,through\nA,0.0,0.0,true\nB,1000.0,0.0,false\nC,2000,,\n"
_LINKS = ("id,from,to,length_m,lanes\nab,A,B,1000.0,2\nbc,B,C,1000.0,2\n"
          "ac,A,C,2500.0,1\n")
_DEMAND = "origin,destination,av_share,rate_vps,profile\nA,C,0.5,4.0,peak\nB,C,0.0,0.5,\n"


def _write(folder: Path, toml: str = _HEAD, nodes: str = _NODES, links: str = _LINKS,
           demand: str = _DEMAND) -> Path:
    for name, text in (("nodes.csv", nodes), ("links.csv", links), ("demand.csv", demand)):
        (folder / name).write_text(text, encoding="utf-8")
    (folder / "scenario.toml").write_text(toml, encoding="utf-8")
    return folder / "scenario.toml"


def _error(path: Path) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert "\n" not in str(info.value)
    return info.value


# ----------------------------------------------------------------------------- reading


def test_tables_load_like_the_inline_document(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path))
    inline = minimal_scenario_dict()
    inline["nodes"] = [{"id": "A", "x": 0.0, "y": 0.0}, {"id": "B", "x": 1000.0, "y": 0.0,
                                                         "through": False},
                      {"id": "C", "x": 2000.0}]
    inline["simulation"] = {"dt_s": 1.0, "horizon_steps": 20}
    inline["route_choice"] = {}
    inline["name"], inline["description"] = "tables", ""
    inline["demand"] = [
        {"origin": "A", "destination": "C", "av_share": 0.5, "times_s": [0.0, 10.0, 20.0],
         "rates_vps": [1.0, 4.0, 0.0]},
        {"origin": "B", "destination": "C", "av_share": 0.0, "times_s": [0.0],
         "rates_vps": [0.5]},
    ]
    expected = parse_scenario(inline, str(tmp_path / "scenario.toml"))
    assert sc == expected
    assert [n.through for n in sc.nodes] == [True, False, True]
    # Node C's y cell is empty: y is not set (and x stays, in TOML and CSV alike).
    assert sc.nodes[2].x_m == 2000.0 and sc.nodes[2].y_m is None
    assert _reload(sc, math.inf)[0] == sc and _reload(sc, 0)[0] == sc


def test_rows_are_typed_as_toml_would_type_them(tmp_path: Path) -> None:
    _write(tmp_path)
    data = {"nodes": {"file": "nodes.csv"}, "links": {"file": "links.csv"},
            "demand": {"file": "demand.csv"},
            "demand_profiles": {"peak": {"times_s": [0, 10], "factors": [1, 0]}}}
    out, _ = resolve_tables(data, tmp_path, "x.toml")
    assert "demand_profiles" not in out
    assert out["nodes"][0] == {"id": "A", "x": 0.0, "y": 0.0, "through": True}
    assert out["nodes"][2] == {"id": "C", "x": 2000}
    assert out["links"][0] == {"id": "ab", "from": "A", "to": "B", "length_m": 1000.0, "lanes": 2}
    assert isinstance(out["links"][0]["lanes"], int)
    assert out["demand"][0] == {"origin": "A", "destination": "C", "av_share": 0.5,
                                "times_s": [0.0, 10.0], "rates_vps": [4.0, 0.0]}
    assert out["demand"][1]["times_s"] == [0.0] and out["demand"][1]["rates_vps"] == [0.5]


def test_ids_stay_text_and_bom_and_blank_lines_are_ignored(tmp_path: Path) -> None:
    nodes = "\ufeffid\n01\n1\n\nC\n"
    links = "id,from,to,length_m,lanes\n007,01,1,1000.0,1\n8,1,C,1000.0,1\n"
    demand = "origin,destination,av_share,rate_vps\n01,C,1,2.5\n"
    toml = _HEAD.replace("[demand_profiles.peak]", "[demand_profiles.unused]")
    sc = load_scenario(_write(tmp_path, toml, nodes, links, demand))
    assert [n.id for n in sc.nodes] == ["01", "1", "C"]
    assert sc.links[0].id == "007" and sc.links[0].from_node == "01"
    assert sc.demand == (DemandSpec("01", "C", 1.0, (0.0,), (2.5,)),)


def test_inline_tables_still_work_beside_csv_ones(tmp_path: Path) -> None:
    toml = _HEAD.replace('nodes = { file = "nodes.csv" }\n', "") + (
        '\n[[nodes]]\nid = "A"\n[[nodes]]\nid = "B"\n[[nodes]]\nid = "C"\nthrough = false\n')
    sc = load_scenario(_write(tmp_path, toml))
    assert [n.id for n in sc.nodes] == ["A", "B", "C"]
    assert [n.through for n in sc.nodes] == [True, True, False]


@pytest.mark.parametrize(
    ("table", "text", "field", "reason"),
    [
        ("links", _LINKS.replace("bc,B,C,1000.0,2", "bc,B,C,1000.0,x"), "line 3: lanes",
         r"expected a number, got 'x'"),
        ("links", _LINKS.replace("bc,B,C,1000.0,2", "bc,B,C,1000.0,0"), "line 3: lanes",
         r"must be > 0"),
        ("links", _LINKS.replace("bc,B,C", "bc,B,Z"), "line 3: to", r"unknown node 'Z'"),
        ("links", _LINKS.replace("bc,B,C", "ab,B,C"), "line 3: id", r"duplicate link id 'ab'"),
        ("links", _LINKS.replace("bc,B,C,1000.0,2", "bc,B,C,1000.0"), "line 3",
         r"has 4 cells, the header has 5"),
        ("links", _LINKS.replace("lanes\n", "lanes,speed\n", 1), "line 1: speed",
         r"unknown column"),
        ("links", _LINKS.replace("lanes\n", "lanes,lanes\n", 1), "line 1: lanes",
         r"column given twice"),
        ("links", "id,from,to,length_m,lanes\n", "line 2", r"no rows"),
        ("links", "", "line 1", r"empty file"),
        ("links", _LINKS.replace("ac,A,C,2500.0,1", "ac,A,C,2500.0,"), "line 4: lanes",
         r"required"),
        ("nodes", _NODES.replace("false", "maybe"), "line 3: through",
         r"expected true or false, got 'maybe'"),
        ("nodes", _NODES + "A,5,5,true\n", "line 5: id", r"duplicate node id 'A'"),
        ("demand", _DEMAND.replace("peak\n", "rush\n"), "line 2: profile",
         r"unknown profile 'rush' \(defined in \[demand_profiles\]: peak\)"),
        ("demand", _DEMAND.replace("A,C,0.5,4.0", "A,C,0.5,-4.0"), "line 2: rate_vps",
         r"must be >= 0"),
        ("demand", _DEMAND.replace("A,C,0.5,4.0", "A,C,1.5,4.0"), "line 2: av_share",
         r"must be in \[0, 1\]"),
        ("demand", _DEMAND.replace("A,C,0.5,4.0", "A,C,0.5,"), "line 2: rate_vps", r"required"),
        ("demand", _DEMAND.replace("B,C,0.0", "C,C,0.0"), "line 3: destination",
         r"must differ from the origin"),
        # A validation error of the whole scenario (human critical density at jam) names the row.
        ("links", "id,from,to,length_m,lanes,human_headway_m\nab,A,B,1000.0,2,\n"
         "bc,B,C,1000.0,2,\nac,A,C,2500.0,1,1.0\n", "line 4: human_headway_m",
         r"reaches jam density"),
    ],
)
def test_errors_name_the_csv_file_line_and_column(tmp_path: Path, table: str, text: str,
                                                  field: str, reason: str) -> None:
    kwargs = {table: text}
    err = _error(_write(tmp_path, **kwargs))
    assert err.source == str(tmp_path / f"{table}.csv")
    assert err.field_name == field, (err.field_name, err.reason)
    assert re.search(reason, err.reason), err.reason
    assert str(err) == f"{tmp_path / f'{table}.csv'}: {field}: {err.reason}"


@pytest.mark.parametrize(
    ("old", "new", "field", "reason"),
    [
        ('links = { file = "links.csv" }', 'links = { file = "nope.csv" }', "file",
         "no such file"),
        ('links = { file = "links.csv" }', 'links = { path = "links.csv" }', "links.path",
         "unknown field"),
        ('links = { file = "links.csv" }', "links = { file = 3 }", "links.file", "required"),
        ("factors = [0.25, 1.0, 0.0]", "factors = [0.25, 1.0]", "demand_profiles.peak.factors",
         "has 2 values but times_s has 3"),
        ("times_s = [0.0, 10.0, 20.0]", "times_s = [0.0, 30.0, 20.0]",
         r"demand_profiles.peak.times_s[2]", "non-decreasing"),
        ("factors = [0.25, 1.0, 0.0]", "factors = [0.25, -1.0, 0.0]",
         r"demand_profiles.peak.factors[1]", "must be >= 0"),
    ],
)
def test_errors_of_the_toml_side(tmp_path: Path, old: str, new: str, field: str,
                                 reason: str) -> None:
    assert old in _HEAD
    err = _error(_write(tmp_path, _HEAD.replace(old, new)))
    assert err.field_name == field
    assert reason in err.reason
    expected = tmp_path / "nope.csv" if field == "file" else tmp_path / "scenario.toml"
    assert err.source == str(expected)


# ----------------------------------------------------------------------------- writing


def _reload(s: Scenario, inline_limit: float) -> tuple[Scenario, list[str]]:
    with tempfile.TemporaryDirectory() as tmp:
        paths = scenario_to_files(s, Path(tmp), inline_limit, "a header\n\nline 3")
        loaded = load_scenario(paths[0])
        names = sorted(p.name for p in paths)
        assert (Path(tmp) / "scenario.toml").read_text().startswith("# a header\n#\n# line 3\n")
    return loaded.with_changes(source=s.source), names


@pytest.mark.parametrize("name", builtin_names())
@pytest.mark.parametrize("inline_limit", [0, 2, math.inf])
def test_builtins_round_trip_through_tables(name: str, inline_limit: float) -> None:
    sc = load_scenario(name)
    again, names = _reload(sc, inline_limit)
    assert again == sc
    expected = {"scenario.toml"}
    for table, items in (("nodes.csv", sc.nodes), ("links.csv", sc.links)):
        if len(items) > inline_limit:
            expected.add(table)
    if len(sc.demand) > inline_limit and all(d.paths is None for d in sc.demand):
        expected.add("demand.csv")
    assert set(names) == expected


def test_demand_with_explicit_paths_stays_inline() -> None:
    sc = load_scenario("braess-paper")
    explicit = tuple(replace(d, paths=tuple(sc.path_ids(w))) for w, d in enumerate(sc.demand))
    sc = sc.with_changes(demand=explicit)
    text, tables = scenario_files(sc, inline_limit=0)
    assert "demand.csv" not in tables and "[[demand]]" in text
    again, _ = _reload(sc, 0)
    assert again == sc


def test_profiles_are_shared_and_constant_demand_has_none(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path))
    extra = (DemandSpec("A", "B", 0.2, (0.0, 10.0, 20.0), (0.5, 2.0, 0.0)),
             DemandSpec("A", "B", 0.2, (0.0, 10.0, 20.0), (0.0, 0.0, 0.0)),
             DemandSpec("A", "C", 0.2, (5.0,), (3.0,)))
    sc = sc.with_changes(demand=sc.demand + extra)
    text, tables = scenario_files(sc, inline_limit=0)
    # (1, 4, 0) x 1/4 and (0.5, 2, 0) share one profile; all-zero rows reuse it; a single
    # breakpoint away from t = 0 needs its own; constant demand from t = 0 needs none.
    assert text.count("[demand_profiles.") == 2
    rows = tables["demand.csv"].splitlines()
    assert rows[0] == "origin,destination,av_share,rate_vps,profile"
    assert rows[2] == "B,C,0.0,0.5,"
    assert rows[3].endswith(",2.0,profile1") and rows[4].endswith(",0.0,profile1")
    again, _ = _reload(sc.with_changes(), 0)
    assert again == replace(sc, source=sc.source)


@settings(max_examples=25, deadline=None)
@given(doc=scenario_dicts())
def test_random_scenarios_round_trip_exactly(doc) -> None:
    sc = parse_scenario(doc, "<x>")
    for limit in (0, 1, math.inf):
        again, _ = _reload(sc, limit)
        assert again == sc


def test_scenario_to_toml_is_the_all_inline_form() -> None:
    sc = load_scenario("braess-highway")
    assert scenario_to_toml(sc, "h") == scenario_files(sc, math.inf, "h")[0]
    assert scenario_files(sc, math.inf)[1] == {}


@pytest.mark.parametrize("inline_limit", [0, math.inf])
def test_platoon_capacity_model_round_trips_and_default_is_not_written(inline_limit) -> None:
    """A link's ``capacity_model = "platoon"`` survives writing (inline and links.csv); files
    of scenarios with the default keep their fields (no capacity_model written)."""
    sc = load_scenario("braess-highway")
    assert "capacity_model" not in "".join(
        [scenario_files(sc, inline_limit)[0], *scenario_files(sc, inline_limit)[1].values()])
    links = (replace(sc.links[0], capacity_model="platoon"), *sc.links[1:])
    sc = sc.with_changes(links=links)
    again, _ = _reload(sc, inline_limit)
    assert again == sc
    assert [lk.capacity_model for lk in again.links] == ["platoon"] + ["mixed"] * (
        len(links) - 1)


def test_through_false_is_written_and_read_inline() -> None:
    doc = minimal_scenario_dict()
    doc["nodes"][1]["through"] = False
    sc = parse_scenario(doc, "<x>")
    assert [n.through for n in sc.nodes] == [True, False, True]
    text = scenario_to_toml(sc)
    assert text.count("through = false") == 1
    import tomllib

    assert parse_scenario(tomllib.loads(text), "<x>") == sc
    doc["nodes"][1]["through"] = "no"
    with pytest.raises(ScenarioError, match=r"nodes\[1\]\.through: must be true or false"):
        parse_scenario(doc, "<x>")
