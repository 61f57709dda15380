"""The search area on the wire: :class:`SearchAreaMsg`, one agent's announcement to all.

The agent whose vehicle received a new geofence from a ground station (or the launcher,
from ``--area FILE.geojson``) announces it on ``area/<uav>`` with the step at which every
agent's map takes it on (``effective_step``, agreed by being in the message). The zones
are those of :class:`protocol.area.SearchArea`, flattened: per zone a kind, a vertex count
and a radius, and one list of points (polygon vertices, circle centres) in zone order.
Byte layout: :mod:`protocol.messages.codec`, type 10.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from protocol.area import SearchArea, Zone
from protocol.errors import InvalidFieldError
from protocol.keys import UAV_ID_MAX
from protocol.messages.base import MessageBase, MsgType
from protocol.messages.fields import (
    U32_MAX,
    U64_MAX,
    bool_field,
    f32_array,
    int_array,
    int_field,
)

LAT_E7_MAX = 900_000_000
LON_E7_MAX = 1_800_000_000
#: zone kinds (``zone_kind``)
POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT = 0, 1, 2, 3
#: most zones and points of one area
MAX_ZONES = 64
MAX_POINTS = 4096
MAX_RADIUS_M = 1e6


@dataclass(frozen=True, eq=False)
class SearchAreaMsg(MessageBase):
    """Agent -> all, key ``area/<uav>``: the search area from ``effective_step`` on.

    ``area_id`` identifies it (the vehicle's fence plan id, or a file's); ``clear`` means
    back to the whole grid (no zones). ``zone_kind`` (Z,) in 0..3 (inclusion polygon,
    exclusion polygon, inclusion circle, exclusion circle), ``zone_len`` (Z,) points per
    zone (1 for a circle), ``radius_m`` (Z,) a circle's radius (0 for a polygon),
    ``points_e7`` (P, 2) lat/lon in 1e-7 deg, P = sum of ``zone_len``.
    """

    TYPE: ClassVar[MsgType] = MsgType.SEARCH_AREA
    uav: int
    area_id: int
    effective_step: int
    sim_time_us: int
    clear: bool
    zone_kind: NDArray[np.int64]
    zone_len: NDArray[np.int64]
    radius_m: NDArray[np.float32]
    points_e7: NDArray[np.int64]

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "area_id", int_field("area_id", self.area_id, 0, U32_MAX))
        s(self, "effective_step", int_field("effective_step", self.effective_step, 0, U32_MAX))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        s(self, "clear", bool_field("clear", self.clear))
        kind = int_array("zone_kind", self.zone_kind, (), 0, 3)
        if kind.size > MAX_ZONES:
            raise InvalidFieldError(f"at most {MAX_ZONES} zones, got {kind.size}")
        n = int(kind.size)
        lens = int_array("zone_len", self.zone_len, (), 1, MAX_POINTS)
        if lens.size != n:
            raise InvalidFieldError(f"zone_len has {lens.size} entries for {n} zones")
        circle = kind >= CIRCLE_IN
        if np.any(lens[circle] != 1):
            raise InvalidFieldError("a circle zone has exactly 1 point (its centre)")
        if np.any(lens[~circle] < 3):
            raise InvalidFieldError("a polygon zone has at least 3 points")
        radius = f32_array("radius_m", self.radius_m, n, 0.0, MAX_RADIUS_M)
        if np.any(radius[circle] <= 0):
            raise InvalidFieldError("a circle zone needs a radius > 0")
        pts = int_array("points_e7", self.points_e7, (2,), -LON_E7_MAX, LON_E7_MAX)
        if pts.size and int(np.abs(pts[:, 0]).max()) > LAT_E7_MAX:
            raise InvalidFieldError("points_e7 has a latitude beyond +-90 deg")
        if int(pts.shape[0]) != int(lens.sum()):
            raise InvalidFieldError(
                f"points_e7 has {pts.shape[0]} points, the zones {int(lens.sum())}")
        if self.clear and n:
            raise InvalidFieldError("a clear message carries no zones")
        if not self.clear and not n:
            raise InvalidFieldError("an area needs at least one zone (or clear)")
        s(self, "zone_kind", kind)
        s(self, "zone_len", lens)
        s(self, "radius_m", radius)
        s(self, "points_e7", pts)

    @classmethod
    def of(cls, uav: int, area_id: int, effective_step: int, sim_time_us: int,
           area: SearchArea | None) -> SearchAreaMsg:
        """The message for ``area`` (None: clear)."""
        kinds, lens, radii, pts = [], [], [], []
        for z in () if area is None else area.zones:
            if z.is_circle:
                assert z.centre is not None
                kinds.append(CIRCLE_IN if z.include else CIRCLE_OUT)
                lens.append(1)
                radii.append(z.radius_m)
                pts.append(z.centre)
            else:
                kinds.append(POLY_IN if z.include else POLY_OUT)
                lens.append(len(z.vertices))
                radii.append(0.0)
                pts.extend(z.vertices)
        e7 = np.round(np.array(pts, dtype=np.float64).reshape(-1, 2) * 1e7).astype(np.int64)
        return cls(uav, area_id, effective_step, sim_time_us, area is None,
                   np.array(kinds, dtype=np.int64), np.array(lens, dtype=np.int64),
                   np.array(radii, dtype=np.float32), e7)

    def to_area(self) -> SearchArea | None:
        """The :class:`SearchArea` (None for clear)."""
        if self.clear:
            return None
        zones, i = [], 0
        deg = self.points_e7.astype(np.float64) * 1e-7
        for kind, n, r in zip(self.zone_kind.tolist(), self.zone_len.tolist(),
                              self.radius_m.tolist(), strict=True):
            pts = tuple((float(a), float(b)) for a, b in deg[i:i + n])
            i += n
            if kind >= CIRCLE_IN:
                zones.append(Zone(kind == CIRCLE_IN, centre=pts[0], radius_m=float(r)))
            else:
                zones.append(Zone(kind == POLY_IN, pts))
        return SearchArea(tuple(zones))
