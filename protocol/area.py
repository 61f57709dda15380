"""The search area an operator draws: inclusion polygons with no-fly zones, checked, as cells.

A :class:`SearchArea` is what a ground station's geofence holds (QGroundControl's GeoFence
tool, MAVProxy's ``fence``, MAVSDK's ``Geofence.upload_geofence``): inclusion polygons and
circles, and exclusion polygons and circles (no-fly zones), in WGS-84 degrees. The same
area comes from a GeoJSON file (:func:`from_geojson`: a ``Polygon``'s outer ring is an
inclusion, its holes and any feature with ``"exclusion": true`` are no-fly zones; a
``Point`` with a ``radius_m`` property is a circle).

Cells (:meth:`SearchArea.cell_mask`): a cell belongs to the area when its centre is inside
every inclusion zone (ArduPilot's rule: ``AC_PolyFence_loader::breached`` checks each
inclusion fence) and inside no exclusion zone; with no inclusion zone, the whole grid.
Geometry is done in the area frame's tangent plane (:class:`protocol.geodesy.AreaFrame`).

:meth:`SearchArea.check` says why an area is refused ("" if it is fine): a polygon with
fewer than 3 distinct vertices, NaN or out-of-range coordinates, a self-intersecting
polygon, an inclusion zone that lies wholly outside the map, or no cell left.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import ConfigError, GeodesyError
from protocol.geodesy import AreaFrame

#: MAV_CMD_NAV_FENCE_* command numbers (MAVLink common.xml)
FENCE_RETURN = 5000
FENCE_POLY_IN = 5001
FENCE_POLY_OUT = 5002
FENCE_CIRCLE_IN = 5003
FENCE_CIRCLE_OUT = 5004


@dataclass(frozen=True)
class Zone:
    """One polygon (``vertices``: ((lat, lon), ...) degrees, not closed) or circle
    (``centre`` (lat, lon) and ``radius_m``); ``include`` False for a no-fly zone."""

    include: bool
    vertices: tuple[tuple[float, float], ...] = ()
    centre: tuple[float, float] | None = None
    radius_m: float = 0.0

    @property
    def is_circle(self) -> bool:
        return self.centre is not None


@dataclass(frozen=True)
class SearchArea:
    """The operator's search area (see the module docstring). ``zones`` in upload order."""

    zones: tuple[Zone, ...] = field(default_factory=tuple)

    @property
    def inclusions(self) -> list[Zone]:
        return [z for z in self.zones if z.include]

    @property
    def exclusions(self) -> list[Zone]:
        return [z for z in self.zones if not z.include]

    # ------------------------------------------------------------------ checks
    def check(self, frame: AreaFrame) -> str:
        """"" if this area is usable on ``frame``'s grid, else the reason it is not."""
        return self.checked_mask(frame)[0]

    def checked_mask(self, frame: AreaFrame) -> tuple[str, NDArray[np.bool_] | None]:
        """(:meth:`check`'s reason, the cell mask when there is none): one pass of both."""
        for i, z in enumerate(self.zones):
            what = f"zone {i}"
            pts = [z.centre] if z.centre is not None else list(z.vertices)
            for lat, lon in pts:
                if not (math.isfinite(lat) and math.isfinite(lon)):
                    return f"{what}: a coordinate is not a number", None
                if abs(lat) > 90 or abs(lon) > 180:
                    return f"{what}: ({lat:g}, {lon:g}) is not a latitude/longitude", None
            if z.is_circle:
                if not (math.isfinite(z.radius_m) and z.radius_m > 0):
                    return f"{what}: circle radius {z.radius_m:g} m", None
                try:
                    _ne(frame, [z.centre])  # type: ignore[list-item]
                except GeodesyError:
                    return f"{what} is too far from the map", None
                continue
            try:
                ne = _ne(frame, z.vertices)
            except GeodesyError:
                return f"{what} is too far from the map", None
            if len({(round(n, 3), round(e, 3)) for n, e in ne}) < 3:
                return f"{what} has fewer than 3 vertices", None
            if _self_intersects(ne):
                return f"{what} crosses itself", None
        mask = np.ones(frame.shape, dtype=bool)
        for i, z in enumerate(self.zones):
            inside = _zone_mask(frame, z)
            if z.include and not inside.any():
                return f"zone {i} covers no cell of the map", None
            mask &= inside if z.include else ~inside
        if not mask.any():
            return "no cell of the map is left", None
        return "", mask

    # ------------------------------------------------------------------ cells
    def cell_mask(self, frame: AreaFrame) -> NDArray[np.bool_]:
        """(nx, ny) bool: the cells whose centres are in the area. Raises
        :class:`~protocol.errors.ConfigError` if :meth:`check` refuses it."""
        why, mask = self.checked_mask(frame)
        if mask is None:
            raise ConfigError(f"search area refused: {why}")
        return mask

    # ------------------------------------------------------------------ conversions
    def to_geojson(self) -> dict[str, Any]:
        """A GeoJSON FeatureCollection (lon, lat order, closed rings)."""
        feats = []
        for z in self.zones:
            props: dict[str, Any] = {"exclusion": not z.include}
            if z.is_circle:
                assert z.centre is not None
                geom = {"type": "Point", "coordinates": [z.centre[1], z.centre[0]]}
                props["radius_m"] = z.radius_m
            else:
                ring = [[lon, lat] for lat, lon in z.vertices]
                geom = {"type": "Polygon", "coordinates": [ring + [ring[0]]]}
            feats.append({"type": "Feature", "geometry": geom, "properties": props})
        return {"type": "FeatureCollection", "features": feats}


def _ne(frame: AreaFrame, pts: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    lat = np.array([p[0] for p in pts], dtype=np.float64)
    lon = np.array([p[1] for p in pts], dtype=np.float64)
    n, e, _ = frame.latlon_to_ned(lat, lon)
    return list(zip(np.atleast_1d(n).tolist(), np.atleast_1d(e).tolist(), strict=True))


def _centres(frame: AreaFrame) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    nx, ny = frame.shape
    c = frame.cell_m
    e = (np.arange(nx) + 0.5) * c
    n = (np.arange(ny) + 0.5) * c
    ee, nn = np.meshgrid(e, n, indexing="ij")
    return nn, ee


def _zone_mask(frame: AreaFrame, z: Zone) -> NDArray[np.bool_]:
    nn, ee = _centres(frame)
    if z.is_circle:
        assert z.centre is not None
        (cn, ce), = _ne(frame, [z.centre])
        return (nn - cn) ** 2 + (ee - ce) ** 2 <= z.radius_m**2
    ne = _ne(frame, z.vertices)
    inside = np.zeros(nn.shape, dtype=bool)
    k = len(ne)
    for i in range(k):  # even-odd ray casting, east-going rays
        n1, e1 = ne[i]
        n2, e2 = ne[(i + 1) % k]
        if n1 == n2:
            continue
        cross = (nn >= min(n1, n2)) & (nn < max(n1, n2))
        e_at = e1 + (nn - n1) * (e2 - e1) / (n2 - n1)
        inside ^= cross & (ee < e_at)
    return inside


def _segments_cross(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float],
                    d: tuple[float, float]) -> bool:
    def orient(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float]) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    d1, d2 = orient(c, d, a), orient(c, d, b)
    d3, d4 = orient(a, b, c), orient(a, b, d)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


def _self_intersects(ne: list[tuple[float, float]]) -> bool:
    k = len(ne)
    edges = [(ne[i], ne[(i + 1) % k]) for i in range(k)]
    for i in range(k):
        for j in range(i + 1, k):
            if j == i + 1 or (i == 0 and j == k - 1):
                continue  # neighbours share a vertex
            if _segments_cross(*edges[i], *edges[j]):
                return True
    return False


# ---------------------------------------------------------------------- sources


def from_fence_items(items: Iterable[tuple[int, float, float, float]]) -> SearchArea:
    """An area from a downloaded geofence: ``(command, param1, lat_deg, lon_deg)`` per
    item, in order (a polygon's ``param1`` vertices are consecutive; a circle's radius is
    its ``param1``; the return point is not part of the area). Raises ConfigError on a
    polygon cut short."""
    its = list(items)
    zones: list[Zone] = []
    i = 0
    while i < len(its):
        cmd, p1, lat, lon = its[i]
        if cmd in (FENCE_POLY_IN, FENCE_POLY_OUT):
            n = int(p1)
            group = its[i:i + n]
            if n < 1 or len(group) < n or any(g[0] != cmd for g in group):
                raise ConfigError(f"fence item {i}: a polygon of {n} vertices is cut short")
            zones.append(Zone(cmd == FENCE_POLY_IN, tuple((g[2], g[3]) for g in group)))
            i += n
            continue
        if cmd in (FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT):
            zones.append(Zone(cmd == FENCE_CIRCLE_IN, centre=(lat, lon), radius_m=float(p1)))
        i += 1
    return SearchArea(tuple(zones))


def from_geojson(obj: Mapping[str, Any]) -> SearchArea:
    """An area from a GeoJSON Feature, FeatureCollection or bare geometry (module
    docstring). Raises :class:`~protocol.errors.ConfigError` naming what is wrong."""
    zones: list[Zone] = []

    def geometry(g: Any, props: Mapping[str, Any]) -> None:
        if not isinstance(g, Mapping):
            raise ConfigError("GeoJSON: a geometry must be an object")
        kind = g.get("type")
        excl = bool(props.get("exclusion", False))
        coords: Any = g.get("coordinates")
        try:
            if kind == "Polygon":
                for r, ring in enumerate(coords):
                    pts = [(float(p[1]), float(p[0])) for p in ring]
                    if len(pts) > 1 and pts[0] == pts[-1]:
                        pts = pts[:-1]
                    zones.append(Zone(not excl and r == 0, tuple(pts)))
            elif kind == "MultiPolygon":
                for poly in coords:
                    geometry({"type": "Polygon", "coordinates": poly}, props)
            elif kind == "Point":
                radius = float(props.get("radius_m", 0.0))
                zones.append(Zone(not excl, centre=(float(coords[1]), float(coords[0])),
                                  radius_m=radius))
            else:
                raise ConfigError(f"GeoJSON: geometry type {kind!r} is not an area "
                                  "(Polygon, MultiPolygon or Point with radius_m)")
        except (TypeError, IndexError, ValueError):
            raise ConfigError(f"GeoJSON: bad coordinates in a {kind}") from None

    if not isinstance(obj, Mapping):
        raise ConfigError("GeoJSON: the document must be an object")
    t = obj.get("type")
    if t == "FeatureCollection":
        feats = obj.get("features")
        if not isinstance(feats, list):
            raise ConfigError("GeoJSON: FeatureCollection without a features list")
        for f in feats:
            if not isinstance(f, Mapping):
                raise ConfigError("GeoJSON: a feature must be an object")
            geometry(f.get("geometry"), f.get("properties") or {})
    elif t == "Feature":
        geometry(obj.get("geometry"), obj.get("properties") or {})
    else:
        geometry(obj, {})
    if not zones:
        raise ConfigError("GeoJSON: no area in the document")
    return SearchArea(tuple(zones))


def load_geojson(path: str | Path) -> SearchArea:
    """:func:`from_geojson` of a file; ConfigError naming the file if unreadable."""
    p = Path(path)
    try:
        obj = json.loads(p.read_text())
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the area file ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{p}: not JSON ({exc.msg}, line {exc.lineno})") from None
    try:
        return from_geojson(obj)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
