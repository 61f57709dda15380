"""A run directory as map files: KML (QGroundControl, Google Earth) and GeoJSON.

:func:`collect` reads what ``swarm sitl`` left in its directory -- ``mission.toml`` (the
grid's anchor and the mission's search area), ``world.json`` (each UAV's flown track) and
``agent<I>.json`` (the confirmed targets and the areas accepted from ground stations) --
into :class:`RunMap`; :func:`to_kml` and :func:`to_geojson` write it. The search area is
the last one the agents accepted (else the mission's, else the whole grid); circles
are written as 36-sided polygons in KML (GeoJSON keeps the centre and ``radius_m``).
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.area import SearchArea, Zone, from_geojson
from protocol.errors import ConfigError
from protocol.geodesy import AreaFrame
from protocol.mission import MISSION_FILE, resolve_mission

KML_NS = "http://www.opengis.net/kml/2.2"


@dataclass
class RunMap:
    """What a run's map shows. Tracks are ((lat, lon, alt_amsl_m), ...) per UAV."""

    frame: AreaFrame
    area: SearchArea | None
    tracks: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    targets: list[dict[str, Any]] = field(default_factory=list)

    def area_zones(self) -> list[Zone]:
        if self.area is not None:
            return list(self.area.zones)
        f = self.frame
        w, h = f.shape[0] * f.cell_m, f.shape[1] * f.cell_m
        pts = []
        for n, e in ((0.0, 0.0), (0.0, w), (h, w), (h, 0.0)):
            lat, lon, _ = f.ned_to_latlon(n, e, 0.0)
            pts.append((float(lat), float(lon)))
        return [Zone(True, tuple(pts))]


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def collect(run_dir: str | Path) -> RunMap:
    """Read a ``swarm sitl`` run directory; ConfigError naming what is missing."""
    d = Path(run_dir)
    sc = d / MISSION_FILE
    if not sc.is_file():
        raise ConfigError(f"{d}: no {MISSION_FILE} (not a swarm sitl run directory?)")
    mission = resolve_mission(sc)
    frame = mission.scenario.area_frame()
    agents = [a for p in sorted(d.glob("agent*.json")) if (a := _json(p)) is not None]
    area = mission.area
    accepted = [x for a in agents for x in ((a.get("areas") or {}).get("accepted") or [])]
    if accepted:
        last = max(accepted, key=lambda x: x["key"])
        area = None if last.get("geojson") is None else from_geojson(last["geojson"])
    out = RunMap(frame, area)
    world = _json(d / "world.json") or {}
    for u, tr in sorted((world.get("trajectories") or {}).items(), key=lambda kv: int(kv[0])):
        pts = tr.get("track_t_n_e_alt") or []
        if pts:
            n = [p[1] for p in pts]
            e = [p[2] for p in pts]
            lat, lon, _ = frame.ned_to_latlon(n, e, [0.0] * len(n))
            out.tracks[int(u)] = [(float(a), float(b), float(p[3]))
                                  for a, b, p in zip(lat, lon, pts, strict=True)]
    if agents:
        out.targets = list(agents[0].get("targets") or [])
    return out


def _circle(z: Zone, frame: AreaFrame, sides: int = 36) -> list[tuple[float, float]]:
    assert z.centre is not None
    n0, e0, _ = frame.latlon_to_ned(*z.centre)
    pts = []
    for k in range(sides):
        a = 2 * math.pi * k / sides
        lat, lon, _ = frame.ned_to_latlon(float(n0) + z.radius_m * math.cos(a),
                                          float(e0) + z.radius_m * math.sin(a), 0.0)
        pts.append((float(lat), float(lon)))
    return pts


def _coords(pts: Sequence[tuple[float, ...]], close: bool = False) -> str:
    seq = list(pts) + ([pts[0]] if close and pts else [])
    return " ".join(f"{p[1]:.7f},{p[0]:.7f}" + (f",{p[2]:.1f}" if len(p) > 2 else ",0")
                    for p in seq)


def to_kml(m: RunMap, path: str | Path, name: str = "swarm-search run") -> Path:
    """Write ``m`` as a KML document: the area (no-fly zones red), a track per UAV, a
    point per confirmed target with its posterior and 1-sigma."""
    ET.register_namespace("", KML_NS)
    k = f"{{{KML_NS}}}"
    root = ET.Element(k + "kml")
    doc = ET.SubElement(root, k + "Document")
    ET.SubElement(doc, k + "name").text = name
    for sid, line, poly in (("area", "ff00ff00", "3300ff00"), ("nofly", "ff0000ff", "660000ff"),
                            ("track", "ffffaa00", "00000000")):
        st = ET.SubElement(doc, k + "Style", id=sid)
        ls = ET.SubElement(st, k + "LineStyle")
        ET.SubElement(ls, k + "color").text = line
        ET.SubElement(ls, k + "width").text = "2"
        ps = ET.SubElement(st, k + "PolyStyle")
        ET.SubElement(ps, k + "color").text = poly
    for i, z in enumerate(m.area_zones()):
        pm = ET.SubElement(doc, k + "Placemark")
        ET.SubElement(pm, k + "name").text = (f"search area {i}" if z.include
                                              else f"no-fly zone {i}")
        ET.SubElement(pm, k + "styleUrl").text = "#area" if z.include else "#nofly"
        ring = _circle(z, m.frame) if z.is_circle else list(z.vertices)
        pg = ET.SubElement(pm, k + "Polygon")
        ob = ET.SubElement(ET.SubElement(pg, k + "outerBoundaryIs"), k + "LinearRing")
        ET.SubElement(ob, k + "coordinates").text = _coords(ring, close=True)
    for u, pts in m.tracks.items():
        pm = ET.SubElement(doc, k + "Placemark")
        ET.SubElement(pm, k + "name").text = f"UAV {u} track"
        ET.SubElement(pm, k + "styleUrl").text = "#track"
        ls = ET.SubElement(pm, k + "LineString")
        ET.SubElement(ls, k + "altitudeMode").text = "absolute"
        ET.SubElement(ls, k + "coordinates").text = _coords(pts)
    for t in m.targets:
        pm = ET.SubElement(doc, k + "Placemark")
        ET.SubElement(pm, k + "name").text = f"target {t['id']}"
        ET.SubElement(pm, k + "description").text = (
            f"p {t['p']:.2f}, 1-sigma {t['sigma_m']:.0f} m, confirmed at step "
            f"{t['confirmed_step']} by UAVs {t['uavs']}, last seen at step {t['last_seen_step']}")
        pt = ET.SubElement(pm, k + "Point")
        ET.SubElement(pt, k + "coordinates").text = f"{t['lon_deg']:.7f},{t['lat_deg']:.7f},0"
    p = Path(path)
    ET.ElementTree(root).write(p, encoding="utf-8", xml_declaration=True)
    return p


def to_geojson(m: RunMap, path: str | Path) -> Path:
    """Write ``m`` as a GeoJSON FeatureCollection (``kind``: area, track or target)."""
    feats: list[dict[str, Any]] = []
    area = SearchArea(tuple(m.area_zones())).to_geojson()
    for f in area["features"]:
        f["properties"]["kind"] = "area"
        feats.append(f)
    for u, pts in m.tracks.items():
        feats.append({"type": "Feature", "properties": {"kind": "track", "uav": u},
                      "geometry": {"type": "LineString",
                                   "coordinates": [[p[1], p[0], p[2]] for p in pts]}})
    for t in m.targets:
        props = {"kind": "target", **{key: t[key] for key in ("id", "p", "sigma_m",
                                                               "confirmed_step",
                                                               "last_seen_step", "uavs")}}
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "Point", "coordinates": [t["lon_deg"], t["lat_deg"]]}})
    p = Path(path)
    p.write_text(json.dumps({"type": "FeatureCollection", "features": feats}, indent=1))
    return p


def export_run(run_dir: str | Path, out_dir: str | Path | None = None) -> tuple[Path, Path]:
    """``swarm.kml`` and ``swarm.geojson`` of a run, written into ``out_dir`` (the run's)."""
    m = collect(run_dir)
    out = Path(out_dir or run_dir)
    out.mkdir(parents=True, exist_ok=True)
    return to_kml(m, out / "swarm.kml"), to_geojson(m, out / "swarm.geojson")
