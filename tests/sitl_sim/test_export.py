"""``swarm export``: a run directory as KML and GeoJSON (area, tracks, targets)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

from autonomy.cli import main
from protocol.area import SearchArea, Zone
from protocol.mission import resolve_mission
from sitl_sim.export.files import KML_NS, collect


def _run_dir(tmp: Path) -> Path:
    mission = resolve_mission("small")
    mission.write(tmp / "mission.toml")
    f = mission.scenario.area_frame()
    lat, lon, _ = f.ned_to_latlon(5000.0, 5000.0, 0.0)
    area = SearchArea((Zone(False, centre=(float(lat), float(lon)), radius_m=800.0),))
    agent = {"uav": 0, "targets": [{"id": 4, "lat_deg": float(lat), "lon_deg": float(lon),
                                    "sigma_m": 90.0, "p": 0.93, "confirmed_step": 12,
                                    "last_seen_step": 20, "uavs": [0, 2]}],
             "areas": {"accepted": [{"key": [1, 0, 7], "geojson": area.to_geojson()}]}}
    (tmp / "agent0.json").write_text(json.dumps(agent))
    world = {"trajectories": {"0": {"track_t_n_e_alt": [[0, 0, 0, 584], [10, 400, 0, 700],
                                                         [20, 800, 300, 704]]}}}
    (tmp / "world.json").write_text(json.dumps(world))
    return tmp


def test_export_writes_kml_and_geojson(tmp_path: Path) -> None:
    d = _run_dir(tmp_path)
    assert main(["export", str(d)]) == 0
    root = ET.parse(d / "swarm.kml").getroot()
    names = [e.text for e in root.iter(f"{{{KML_NS}}}name")]
    assert "no-fly zone 0" in names and "UAV 0 track" in names and "target 4" in names
    ring = next(root.iter(f"{{{KML_NS}}}coordinates")).text.split()
    assert len(ring) == 37 and ring[0] == ring[-1]  # a 36-sided circle, closed
    gj = json.loads((d / "swarm.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    assert kinds == ["area", "track", "target"]
    assert gj["features"][1]["geometry"]["coordinates"][0][2] == 584
    m = collect(d)
    assert list(m.tracks) == [0] and m.targets[0]["id"] == 4


def test_export_of_a_non_run_directory_fails_cleanly(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert main(["export", str(tmp_path)]) == 2
    assert "no mission.toml" in capsys.readouterr().out
