"""The simulated vehicle's parameters: the table PARAM_REQUEST_LIST/READ/SET see, and its list.

:class:`ParamTable` holds them (range-checked sets); :func:`vehicle_params` builds the list
from a :class:`~sitl_sim.vehicle.config.VehicleConfig`. Two kinds: a small set that changes
what the vehicle does (``SYSID_THISMAV``, as on ArduPilot, takes effect at the next start),
the ones QGroundControl's ArduPilot plugin reads at connection, stored but inert
(:func:`_gcs_params`; their meaning says so), and, with ``stream_defaults = "ardupilot"``,
the ``SRn_*`` stream rates a new link on each serial port starts with. Names, units and
MAVLink types (``MAV_PARAM_TYPE``) are ArduPilot 4.6's, except ``WP_RADIUS`` (here a float:
the decision radius may be a few cm inside the agents' acceptance radius; ArduPlane's is an
INT16).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_sim.vehicle.config import VehicleConfig
from sitl_sim.vehicle.streams import STOCK_STREAM_HZ, STREAM_GROUPS, STREAM_SERIALS, stream_param

INT = mavlink2.MAV_PARAM_TYPE_INT32
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
INT8 = mavlink2.MAV_PARAM_TYPE_INT8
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
        Param("FENCE_TOTAL", 0, INT8, -128, 127,
              "saved at each fence write: vertices + circles + 2 (announced on every link)"),
        Param("RTL_ALTITUDE", c.rtl_alt_m, FLOAT, 5, 2000, "RTL altitude (m)"),
        Param("TKOFF_ALT", c.takeoff_alt_m, INT16, 1, 2000, "default takeoff alt (m)"),
        Param("ARMING_CHECK", 1, INT, 0, 1, "pre-arm checks on"),
        Param("BATT_CAPACITY", c.battery_mah, INT, 1, 1e6, "battery capacity (mAh)"),
    ]
    ps += _gcs_params(c)
    if c.frame == "plane":
        ps += [
            Param("AIRSPEED_CRUISE", c.airspeed_mps, FLOAT, 5, 100, "cruise airspeed (m/s)"),
            Param("AIRSPEED_MIN", c.airspeed_min_mps, INT16, 5, 100,
                  "lowest airspeed DO_CHANGE_SPEED takes (m/s)"),
            Param("AIRSPEED_MAX", c.airspeed_max_mps, INT16, 5, 100,
                  "highest airspeed DO_CHANGE_SPEED takes (m/s)"),
            Param("ROLL_LIMIT_DEG", c.max_bank_deg, FLOAT, 5, 80, "bank limit (deg)"),
            Param("WP_LOITER_RAD", c.loiter_radius_m, INT16, 1, 5000, "loiter radius (m)"),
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
    if c.stream_defaults == "ardupilot":
        hz = STOCK_STREAM_HZ[c.frame]
        ps += [Param(stream_param(n, group), hz, INT16, 0, 50,
                     f"SERIAL{n} {group} stream rate a new link starts with (Hz)")
               for n in STREAM_SERIALS for group, _sid, _ids in STREAM_GROUPS]
    return ParamTable(ps)


def _gcs_params(c: VehicleConfig) -> list[Param]:
    """The parameters QGroundControl's ArduPilot plugin reads at connection (its setup
    pages: radio, sensors, power, flight modes, safety). They are stored, range-checked
    and announced like the others and change nothing in the simulator: a calibrated radio
    (RC1 endpoints off the 1100/1900/1500 defaults), three compasses in use, a battery
    monitor, and the flight modes a GCS shows."""
    plane = c.frame == "plane"
    ps = [Param(f"RCMAP_{axis}", ch, INT, 1, 16, f"RC channel of {axis.lower()} (inert)")
          for axis, ch in (("ROLL", 1), ("PITCH", 2), ("THROTTLE", 3), ("YAW", 4))]
    for ch in range(1, 9):
        ps += [Param(f"RC{ch}_MIN", 1000, INT16, 800, 2200, "RC min pwm (inert)"),
               Param(f"RC{ch}_MAX", 2000, INT16, 800, 2200, "RC max pwm (inert)"),
               Param(f"RC{ch}_TRIM", 1500, INT16, 800, 2200, "RC trim pwm (inert)")]
    for i, sfx in enumerate(("", "2", "3")):
        ps += [Param(f"COMPASS_DEV_ID{sfx}", 97539 + i, INT, 0, 2**24, "compass id (inert)"),
               Param(f"COMPASS_USE{sfx}", 1, INT16, 0, 1, "compass in use (inert)")]
        ofs = "OFS" if not sfx else f"OFS{sfx}"
        ps += [Param(f"COMPASS_{ofs}_{ax}", 5.0, FLOAT, -400, 400, "compass offset (inert)")
               for ax in "XYZ"]
    ps += [Param("COMPASS_DEC", 0.0, FLOAT, -3.142, 3.142, "declination, rad (inert)")]
    ps += [Param(f"INS_ACCOFFS_{ax}", 0.001, FLOAT, -3.5, 3.5, "accel offset (inert)")
           for ax in "XYZ"]
    ps += [
        Param("BATT_MONITOR", 4, INT16, 0, 30, "battery monitor type: analog V and I (inert)"),
        Param("BATT_LOW_VOLT", 21.0, FLOAT, 0, 100, "low-battery voltage (inert)"),
        Param("BATT_CRT_VOLT", 20.4, FLOAT, 0, 100, "critical voltage (inert)"),
        Param("BATT_LOW_MAH", 0, INT, 0, 1e6, "low-battery charge, mAh (inert)"),
        Param("BATT_CRT_MAH", 0, INT, 0, 1e6, "critical charge, mAh (inert)"),
        Param("BATT_FS_LOW_ACT", 0, INT16, 0, 7, "low-battery failsafe action (inert)"),
        Param("FLTMODE_CH", 8, INT16, 1, 16, "mode switch channel (inert)"),
        Param("FS_GCS_TIMEOUT", 5, FLOAT, 2, 120, "GCS failsafe timeout, s (inert)"),
        Param("FS_OPTIONS", 0, INT, 0, 2**16, "failsafe options (inert)"),
    ]
    # the mode numbers a GCS shows on the switch positions (ArduPilot's defaults)
    modes = (10, 11, 12, 5, 15, 0) if plane else (0, 5, 6, 3, 4, 9)
    ps += [Param(f"FLTMODE{i}", m, INT16, 0, 30, "mode on switch position (inert)")
           for i, m in enumerate(modes, start=1)]
    if plane:
        ps += [Param("FS_GCS_ENABL", 0, INT16, 0, 2, "GCS failsafe (inert)"),
               Param("THR_FAILSAFE", 1, INT16, 0, 2, "throttle failsafe (inert)"),
               Param("THR_FS_VALUE", 950, INT16, 925, 2200, "throttle failsafe pwm (inert)")]
    else:
        ps += [Param("FRAME_CLASS", 1, INT16, 0, 15, "frame class: quad (inert)"),
               Param("FRAME_TYPE", 1, INT16, 0, 18, "frame type: X (inert)"),
               Param("FS_GCS_ENABLE", 0, INT16, 0, 7, "GCS failsafe (inert)"),
               Param("RTL_ALT", c.rtl_alt_m * 100, INT, 200, 300000,
                     "copter RTL altitude, cm (inert: RTL_ALTITUDE is used)")]
    return ps
