"""What the vehicle's own messages say, as the agent keeps it: Telemetry and Position.

Fed by :class:`autonomy.agent.link.VehicleLink` with the wall time (monotonic) of each
message's arrival: HEARTBEAT freshness, mode, armed, vehicle kind, position, the
parameters read on the current link, and the link timeout. Nothing here sends or reads a
clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from protocol import mavlink as pm
from protocol.mavlink import mavlink2


@dataclass(frozen=True)
class Position:
    """One GLOBAL_POSITION_INT of the vehicle."""

    lat_deg: float
    lon_deg: float
    rel_alt_m: float
    time_boot_ms: int
    wall: float  # receipt (monotonic)
    course_deg: float = 0.0  # over the ground, clockwise from north (the heading when slow)


class Telemetry:
    """What the vehicle's own messages say; fed by :class:`VehicleLink`."""

    def __init__(self, sysid: int, link_timeout_wall_s: float) -> None:
        self.sysid = sysid
        self.link_timeout_wall_s = link_timeout_wall_s
        self.last_hb_wall = 0.0
        self.heard = False
        self.fresh = False  # a HEARTBEAT since the current link came up
        self.armed = False
        self.mode = 0
        self.kind = "plane"
        self.pos: tuple[float, float, float] | None = None  # lat, lon, rel alt
        self.pos_wall = 0.0
        self.params: dict[str, float] = {}  # the parameters read on this link
        self.params_done = False  # all read, or given up waiting

    @property
    def plane(self) -> bool:
        return self.kind == "plane"

    @property
    def guided_mode(self) -> int:
        """GUIDED's custom_mode for this vehicle kind."""
        return pm.mode_number("GUIDED", self.kind)

    @property
    def guided(self) -> bool:
        return self.mode == self.guided_mode

    def mode_name(self) -> str:
        return pm.mode_name(self.mode, self.kind)

    def link_up(self, wall: float) -> None:
        self.last_hb_wall = wall
        self.heard = False  # the autopilot's HEARTBEAT since this link came up
        self.fresh = False
        self.params = {}
        self.params_done = False

    def timed_out(self, wall: float) -> bool:
        return wall - self.last_hb_wall > self.link_timeout_wall_s

    def on_heartbeat(self, m: Any, wall: float) -> bool:
        """The autopilot's HEARTBEAT (True), or someone else's (False: ignored)."""
        if m.get_srcComponent() != pm.AUTOPILOT_COMPONENT or \
                m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return False
        if m.get_srcSystem() != self.sysid:
            return False
        self.last_hb_wall = wall
        self.heard = True
        self.kind = pm.vehicle_kind(m.type)
        self.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = int(m.custom_mode)
        return True

    def on_position(self, m: Any, wall: float) -> Position | None:
        if m.get_srcSystem() != self.sysid:
            return None
        lat, lon = m.lat / 1e7, m.lon / 1e7
        self.pos = (lat, lon, m.relative_alt / 1000.0)
        self.pos_wall = wall
        vn, ve = m.vx / 100.0, m.vy / 100.0
        course = (math.degrees(math.atan2(ve, vn)) if math.hypot(vn, ve) > 1.0
                  else (m.hdg / 100.0 if m.hdg != 65535 else 0.0))
        return Position(lat, lon, self.pos[2], int(m.time_boot_ms), wall, course % 360.0)
