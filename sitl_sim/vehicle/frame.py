"""The vehicle's local horizontal frame: north/east metres from home <-> lat/lon.

:class:`LocalFrame` converts setpoints (lat/lon -> north/east, exact) and the simulated
position (north/east -> lat/lon, a re-anchored first-order step that is < 1 mm off the
exact inverse) on the WGS-84 tangent plane of :class:`protocol.geodesy.AreaFrame`.
"""

from __future__ import annotations

import numpy as np

from protocol.errors import GeodesyError
from protocol.geodesy import AreaFrame
from sitl_sim.vehicle.config import VehicleError

#: the local-linear lat/lon step is re-anchored (exactly) when the vehicle is this far from
#: its anchor: the second-order error it neglects stays under half of MAVLink's lat/lon
#: resolution (1e-7 deg, ~1.1 cm); a shorter distance costs re-anchors for nothing visible
GEO_ANCHOR_M = 200.0
#: an anchor: (north_m, east_m, lat_deg, lon_deg) there, then d lat / d north, d lat / d east,
#: d lon / d north, d lon / d east (deg per m)
_Anchor = tuple[float, float, float, float, float, float, float, float]


class LocalFrame:
    """The vehicle's horizontal frame: north/east metres from home on an exact tangent plane.

    The plane is :class:`protocol.geodesy.AreaFrame`'s (WGS-84, exact ECEF -> ENU) at
    ``origin`` = ``(lat, lon, alt)``: the search area's south-west corner when the swarm
    passes it (``VehicleConfig.frame_origin``), so the vehicle, the world and the agents
    place cell centres on one plane and agree on distances to well under a centimetre;
    home otherwise. ``to_ne`` (setpoints: rare) is exact. ``to_latlon`` (telemetry and truth,
    up to thousands a second at speedup 100) is exact at an anchor point, re-anchored
    whenever the vehicle is more than :data:`GEO_ANCHOR_M` from it, and first order around
    it (Jacobian from two exact 1 m offsets): < 1 mm off the exact inverse within 50 m
    (``tests/sitl_sim/vehicle/test_vehicle.py`` checks it), for ~1 % of the exact cost.
    """

    def __init__(self, home_lat: float, home_lon: float, home_alt_m: float,
                 origin: tuple[float, float, float] | None = None) -> None:
        try:
            o = origin if origin is not None else (home_lat, home_lon, home_alt_m)
            self.frame = AreaFrame(float(o[0]), float(o[1]), float(o[2]), 1.0, (1, 1))
            hn, he, _ = self.frame.latlon_to_ned(home_lat, home_lon)
        except GeodesyError as exc:
            raise VehicleError(f"geodetic frame: {exc}") from None
        self.home_ne = (float(hn), float(he))  # home in the frame
        self._ne_cache: dict[tuple[float, float], tuple[float, float]] = {}
        self._anchor: _Anchor | None = None
        self.reanchors = 0

    def to_ne(self, lat: float, lon: float) -> tuple[float, float]:
        """Lat/lon (deg) -> north/east metres from home (exact; the last few are cached, as
        a companion re-sends the same setpoint many times a second at high speedup)."""
        key = (lat, lon)
        hit = self._ne_cache.get(key)
        if hit is None:
            n, e, _ = self.frame.latlon_to_ned(lat, lon)
            hit = (float(n) - self.home_ne[0], float(e) - self.home_ne[1])
            if len(self._ne_cache) >= 64:
                self._ne_cache.clear()
            self._ne_cache[key] = hit
        return hit

    def exact_latlon(self, n_m: float, e_m: float) -> tuple[float, float]:
        """North/east metres from home -> lat/lon (deg), exact (the slow path)."""
        lat, lon, _ = self.frame.ned_to_latlon(n_m + self.home_ne[0], e_m + self.home_ne[1])
        return float(lat), float(lon)

    def to_latlon(self, n_m: float, e_m: float) -> tuple[float, float]:
        """North/east metres from home -> lat/lon (deg), < 1 mm from :meth:`exact_latlon`."""
        a = self._anchor
        if a is None or abs(n_m - a[0]) > GEO_ANCHOR_M or abs(e_m - a[1]) > GEO_ANCHOR_M:
            a = self._reanchor(n_m, e_m)
        dn, de = n_m - a[0], e_m - a[1]
        lat = a[2] + a[4] * dn + a[5] * de
        lon = a[3] + a[6] * dn + a[7] * de
        return lat, (lon + 180.0) % 360.0 - 180.0

    def _reanchor(self, n_m: float, e_m: float) -> _Anchor:
        hn, he = self.home_ne
        lat, lon, _ = self.frame.ned_to_latlon(np.array([n_m, n_m + 1.0, n_m]) + hn,
                                               np.array([e_m, e_m, e_m + 1.0]) + he)
        la, lo = (float(v) for v in lat), (float(v) for v in lon)
        lat0, lat_n, lat_e = la
        lon0, lon_n, lon_e = lo

        def dlon(x: float) -> float:
            return (x - lon0 + 180.0) % 360.0 - 180.0

        anchor = (n_m, e_m, lat0, lon0, lat_n - lat0, lat_e - lat0, dlon(lon_n), dlon(lon_e))
        self._anchor = anchor
        self.reanchors += 1
        return anchor
