"""Which guided targets the vehicle accepts (the fence), and their altitude above home.

:class:`Fence` checks a target (lat/lon in degrees, altitude above home) against
``FENCE_ALT_MAX`` / ``fence_alt_min_m``, ``FENCE_RADIUS`` round home and the optional
allowed area, and converts a MAVLink frame's altitude to one above home (terrain is flat at
home's altitude). Parameters are read at each check, so a PARAM_SET applies at once.
"""

from __future__ import annotations

import math

from protocol.errors import GeodesyError
from protocol.mavlink import mavlink2
from sitl_sim.vehicle.config import VehicleConfig
from sitl_sim.vehicle.frame import LocalFrame
from sitl_sim.vehicle.params import ParamTable

M = mavlink2
_AMSL = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
_ABOVE_HOME = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


class Fence:
    """The limits of ``cfg`` and ``params`` on the tangent plane ``geo``."""

    def __init__(self, cfg: VehicleConfig, params: ParamTable, geo: LocalFrame) -> None:
        self.cfg = cfg
        self.params = params
        self.geo = geo
        self.home_alt_m = float(cfg.home[2])

    def check(self, lat: float, lon: float, rel_alt_m: float) -> str:
        """"" if a target at ``lat``/``lon`` (deg) and ``rel_alt_m`` is acceptable, else why."""
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return "lat/lon not finite"
        if not math.isfinite(rel_alt_m):
            return "altitude is NaN"
        if abs(lat) > 90 or abs(lon) > 180:
            return f"lat/lon {lat:.5f},{lon:.5f} invalid"
        why = self.check_alt(rel_alt_m)
        if why:
            return why
        try:
            n, e = self.geo.to_ne(lat, lon)
        except GeodesyError:  # the far side of the globe: no tangent-plane position
            return "too far from home"
        if math.hypot(n, e) > self.params["FENCE_RADIUS"]:
            return f"{math.hypot(n, e) / 1000:.1f} km from home > fence"
        alat, alon, aw, ah = self.cfg.area
        if aw > 0 and ah > 0:
            an, ae = self.geo.to_ne(alat, alon)
            if not (an <= n <= an + ah and ae <= e <= ae + aw):
                return "outside the allowed area"
        return ""

    def check_alt(self, rel_alt_m: float) -> str:
        """"" if ``rel_alt_m`` above home is inside the altitude fence, else why."""
        if not math.isfinite(rel_alt_m):
            return "altitude is NaN"
        if not (self.cfg.fence_alt_min_m <= rel_alt_m <= self.params["FENCE_ALT_MAX"]):
            return f"altitude {rel_alt_m:.0f} m outside fence"
        return ""

    def rel_alt(self, z: float, frame: int | None) -> float | None:
        """Altitude above home of ``z`` in MAVLink ``frame``; None for other frames."""
        if frame in _AMSL:
            return z - self.home_alt_m
        if frame in _ABOVE_HOME:
            return z  # flat terrain at home altitude
        return None
