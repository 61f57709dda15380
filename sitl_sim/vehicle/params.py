"""The simulated vehicle's parameters: the table PARAM_REQUEST_LIST/READ/SET see, and its list.

:class:`ParamTable` holds them (range-checked sets); :func:`vehicle_params` builds the list
from a :class:`~sitl_sim.vehicle.config.VehicleConfig`. A small, real set: every parameter
here changes what the vehicle does (except ``SYSID_THISMAV``, which, as on ArduPilot, takes
effect at the next start). Values are ArduPilot's names and units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_sim.vehicle.config import VehicleConfig

INT = mavlink2.MAV_PARAM_TYPE_INT32
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
FLOAT = mavlink2.MAV_PARAM_TYPE_REAL32


@dataclass
class Param:
    """One parameter: name (<= 16 chars), value, MAV_PARAM_TYPE, valid range, meaning."""

    name: str
    value: float
    ptype: int
    lo: float
    hi: float
    meaning: str
    reboot: bool = False


class ParamTable:
    """Ordered parameter table with range-checked sets."""

    def __init__(self, params: list[Param]) -> None:
        self._list = list(params)
        self._by_name = {p.name: p for p in self._list}
        self.ids = [p.name.encode("ascii") for p in self._list]

    def __len__(self) -> int:
        return len(self._list)

    def __getitem__(self, name: str) -> float:
        return self._by_name[name].value

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def names(self) -> list[str]:
        return [p.name for p in self._list]

    def index(self, name: str) -> int:
        return self._list.index(self._by_name[name])

    def at(self, i: int) -> Param | None:
        return self._list[i] if 0 <= i < len(self._list) else None

    def get(self, name: str) -> Param | None:
        return self._by_name.get(name)

    def set(self, name: str, value: float) -> str:
        """Set ``name``; returns "" on success or the reason it was refused."""
        p = self._by_name.get(name)
        if p is None:
            return f"unknown parameter {name}"
        if not math.isfinite(value):
            return f"{name}: {value} is not finite"
        if p.ptype != mavlink2.MAV_PARAM_TYPE_REAL32:
            value = float(round(value))
        if not (p.lo <= value <= p.hi):
            return f"{name}: {value:g} out of range [{p.lo:g}, {p.hi:g}]"
        p.value = float(value)
        return ""


def vehicle_params(cfg: VehicleConfig) -> ParamTable:
    """The parameter table of a vehicle configured by ``cfg`` (Plane or Copter names)."""
    c = cfg
    ps = [
        Param("SYSID_THISMAV", c.sysid, INT16, 1, 255, "MAVLink system id", reboot=True),
        Param("SYSID_MYGCS", 255, INT16, 1, 255, "ground station sysid"),
        Param("FENCE_RADIUS", c.fence_radius_m, FLOAT, 10, 500000, "setpoint radius (m)"),
        Param("FENCE_ALT_MAX", c.fence_alt_max_m, FLOAT, 1, 20000, "setpoint max alt (m)"),
        Param("RTL_ALTITUDE", c.rtl_alt_m, FLOAT, 5, 2000, "RTL altitude (m)"),
        Param("TKOFF_ALT", c.takeoff_alt_m, FLOAT, 1, 2000, "default takeoff alt (m)"),
        Param("ARMING_CHECK", 1, INT16, 0, 1, "pre-arm checks on"),
    ]
    if c.frame == "plane":
        ps += [
            Param("AIRSPEED_CRUISE", c.airspeed_mps, FLOAT, 5, 100, "cruise airspeed (m/s)"),
            Param("AIRSPEED_MIN", c.airspeed_min_mps, FLOAT, 5, 100,
                  "lowest airspeed DO_CHANGE_SPEED takes (m/s)"),
            Param("AIRSPEED_MAX", c.airspeed_max_mps, FLOAT, 5, 100,
                  "highest airspeed DO_CHANGE_SPEED takes (m/s)"),
            Param("ROLL_LIMIT_DEG", c.max_bank_deg, FLOAT, 5, 80, "bank limit (deg)"),
            Param("WP_LOITER_RAD", c.loiter_radius_m, FLOAT, 1, 5000, "loiter radius (m)"),
            Param("WP_RADIUS", c.wp_radius_m, FLOAT, 0.1, 5000, "waypoint radius (m)"),
        ]
    else:
        ps += [
            Param("WPNAV_SPEED", c.copter_speed_mps * 100, FLOAT, 50, 5000,
                  "horizontal speed (cm/s)"),
            Param("WPNAV_ACCEL", c.copter_accel_mps2 * 100, FLOAT, 10, 2000,
                  "horizontal acceleration (cm/s/s)"),
            Param("WPNAV_RADIUS", c.wp_radius_m * 100, FLOAT, 10, 500000,
                  "waypoint radius (cm)"),
        ]
    return ParamTable(ps)
