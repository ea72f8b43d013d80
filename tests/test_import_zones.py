"""GMNS zones as osm2gmns writes them: a zone_id on several nodes, its centroid node without
links, activity nodes marked by activity_zone_id (tests/data/gmns_osm2gmns, made for these
tests), and what the import builds from them."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import headway
from headway import make_params, rollout
from headway.networks import ImportOptions, gmns_to_scenario, write_scenario_dir

OSM = Path(__file__).resolve().parent / "data" / "gmns_osm2gmns"


def _load(tmp_path: Path, **options: object) -> headway.Scenario:
    r = gmns_to_scenario(OSM, ImportOptions(**options))  # type: ignore[arg-type]
    write_scenario_dir(r, tmp_path / "s")
    return headway.load_scenario(tmp_path / "s" / "scenario.toml")


def test_centroid_node_gets_connectors_to_its_activity_nodes(tmp_path: Path) -> None:
    sc = _load(tmp_path)
    by_id = {n.id: n for n in sc.nodes}
    # The centroid nodes 4 and 5 (activity_type 'centroid node', no links in the file) are the
    # zones; paths may not pass through them.
    assert not by_id["4"].through and not by_id["5"].through
    assert sum(not n.through for n in sc.nodes) == 2
    connectors = sorted(lk.id for lk in sc.links if ">" in lk.id)
    # Only the activity nodes (activity_zone_id = zone): 0 for zone 1, 3 for zone 2.
    assert connectors == ["0>4", "3>5", "4>0", "5>3"]
    # The tram link (no speed, not open to cars) is dropped; node 7 is left without links.
    assert "8" not in sc.link_index
    # Demand goes from centroid to centroid; the intra-zonal row is dropped.
    assert sorted((d.origin, d.destination) for d in sc.demand) == [("4", "5"), ("5", "4")]
    # Connector capacity: the capacity out of node 0 over real links (one lane at the
    # 1,900 veh/h default), length 100 m at 50 km/h.
    lk = sc.links[sc.link_index["4>0"]]
    assert lk.length_m == 100.0
    cap = lk.free_flow_speed_mps * lk.lanes / lk.human_headway_m * 3600.0
    assert cap == pytest.approx(1900.0)


def test_all_option_connects_every_node_of_the_zone(tmp_path: Path) -> None:
    sc = _load(tmp_path, gmns_zone_connectors="all")
    connectors = sorted(lk.id for lk in sc.links if ">" in lk.id)
    # Zone 1: nodes 0, 1, 6; zone 2: nodes 2, 3 (7 has no road link).
    assert connectors == sorted(["4>0", "0>4", "4>1", "1>4", "4>6", "6>4", "5>2", "2>5", "5>3",
                                 "3>5"])


def test_error_option_refuses_zones_on_several_nodes() -> None:
    with pytest.raises(ValueError, match=r"node\.csv: line 3: zone_id: zone '1' is also node "
                                         r"'0'.s \(line 2\); headway needs one node per zone"):
        gmns_to_scenario(OSM, ImportOptions(gmns_zone_connectors="error"))


def test_new_centroid_when_the_file_marks_none(tmp_path: Path) -> None:
    folder = tmp_path / "g"
    shutil.copytree(OSM, folder)
    text = (folder / "node.csv").read_text().replace("centroid node", "")
    (folder / "node.csv").write_text(text)
    r = gmns_to_scenario(folder)
    sc = r.scenario
    ids = [n.id for n in sc.nodes]
    # Nodes 4 and 5 are now plain zone members without links; zones get new centroids placed
    # at the mean of the nodes they connect.
    assert "zone-1" in ids and "zone-2" in ids
    node = sc.nodes[ids.index("zone-1")]
    assert not node.through
    assert sorted(lk.id for lk in sc.links if lk.id.startswith("zone-")) == ["zone-1>0",
                                                                           "zone-2>3"]


def test_trips_through_the_centroids_arrive(tmp_path: Path) -> None:
    sc = _load(tmp_path)
    p = make_params(sc)
    s = rollout(p, np.asarray(p.network.link_human_headway_m), record_cells=False).summary()
    assert s.vehicles_entered == pytest.approx(900.0)
    assert s.vehicles_exited / s.vehicles_entered > 0.99


def test_unknown_zone_rows_are_dropped_and_counted(tmp_path: Path) -> None:
    folder = tmp_path / "g"
    shutil.copytree(OSM, folder)
    with (folder / "demand.csv").open("a") as f:
        f.write('9,A9,1,A1,0.5,50,"LINESTRING (0 0,1 1)"\n')
    r = gmns_to_scenario(folder)
    (adj,) = [a for a in r.adjustments if a.what.startswith("demand rows dropped")]
    assert adj.count == 1 and "line 5: '9'" in adj.what
    assert r.vehicles == pytest.approx(900.0)
