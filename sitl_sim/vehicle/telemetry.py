"""The vehicle's MAVLink telemetry: messages built from the autopilot's state, and the streams.

:class:`Telemetry` builds HEARTBEAT, GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD, SYS_STATUS,
GPS_RAW_INT, EXTENDED_SYS_STATE, SYSTEM_TIME, HOME_POSITION, AUTOPILOT_VERSION,
BATTERY_STATUS and MISSION_CURRENT (with the plan ids of :mod:`protocol.mavlink.plan_ids`) as
ArduPilot 4.6 fills them, from the state and a clock reading passed in (``clock_s``: the
clock's time; ``time_boot_ms`` counts from the vehicle's boot on it). Which of them stream
at what rates is :mod:`~sitl_sim.vehicle.streams`'; the server schedules them per link.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from protocol.mavlink import mavlink2
from protocol.mavlink.plan_ids import MissionCurrentWithIds
from sitl_sim.vehicle.autopilot import Autopilot
from sitl_sim.vehicle.physics import wrap_pi
from sitl_sim.vehicle.plans import FENCE, MISSION, RALLY
from sitl_sim.vehicle.streams import (
    ATTITUDE,
    AV,
    BATTERY,
    ESS,
    GPI,
    GPS_RAW,
    HB,
    HOME,
    MISSION_CURRENT,
    SYS_STATUS,
    SYSTEM_TIME,
    VFR,
)

M = mavlink2
# ArduPlane/ArduCopter flight_sw_version 4.6.2 official (the version the rules are read in)
FW_VERSION = (4 << 24) | (6 << 16) | (2 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)

_GUIDED_FLAG_MODES = ("GUIDED", "AUTO", "RTL", "LOITER", "TAKEOFF", "CIRCLE", "LAND", "BRAKE")
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_BATTERY
            | M.MAV_SYS_STATUS_GEOFENCE | M.MAV_SYS_STATUS_PREARM_CHECK)


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


class Telemetry:
    """Builds the vehicle's messages from ``autopilot``'s state (see the module docstring).

    ``t_boot_s`` is the clock's time at boot; ``epoch_unix_s`` the UNIX time of the clock's
    zero (SYSTEM_TIME).
    """

    def __init__(self, sysid: int, autopilot: Autopilot, t_boot_s: float,
                 epoch_unix_s: float) -> None:
        self.sysid = sysid
        self.ap = autopilot
        self.t_boot_s = t_boot_s
        self.epoch_unix_s = epoch_unix_s
        self._plane = autopilot.kind == "plane"
        self._ll_key: tuple[float, float] | None = None
        self._ll = (autopilot.home_lat, autopilot.home_lon)
        self._builders: dict[int, Callable[[float, float], Any]] = {
            GPI: self._gpi, ATTITUDE: self._attitude, VFR: self._vfr_hud,
            SYS_STATUS: self._sys_status, GPS_RAW: self._gps_raw, ESS: self._ess,
            SYSTEM_TIME: self._system_time, HOME: self._home, AV: self._version,
            BATTERY: self._battery, MISSION_CURRENT: self._mission_current,
            HB: lambda _t, _c: self.heartbeat(),
        }  # fmt: skip

    def latlon(self) -> tuple[float, float]:
        """The vehicle's lat/lon (deg), converted at most once per physics step."""
        s = self.ap.state
        key = (s.n_m, s.e_m)
        if key != self._ll_key:
            self._ll_key = key
            self._ll = self.ap.geo.to_latlon(s.n_m, s.e_m)
        return self._ll

    def build(self, mid: int, clock_s: float) -> Any:
        """Message ``mid`` now (``clock_s``: the clock's time); None if it is not one of
        ours or not available (HOME_POSITION before home is set)."""
        f = self._builders.get(mid)
        return None if f is None else f(clock_s - self.t_boot_s, clock_s)

    def heartbeat(self) -> Any:
        ap = self.ap
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        name = ap.mode_name
        if name not in ("MANUAL", "STABILIZE"):
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if name in _GUIDED_FLAG_MODES:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        mtype = M.MAV_TYPE_FIXED_WING if self._plane else M.MAV_TYPE_QUADROTOR
        state = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(mtype, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, ap.mode,
                                           state, 3)

    def _gpi(self, t_s: float, _clock_s: float) -> Any:
        s = self.ap.state
        lat, lon = self.latlon()
        home_alt = self.ap.home_alt_m
        return M.MAVLink_global_position_int_message(
            int(t_s * 1000.0) & 0xFFFFFFFF, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((home_alt + s.alt_rel_m) * 1000)), int(round(s.alt_rel_m * 1000)),
            _i16(s.vn_mps * 100), _i16(s.ve_mps * 100), _i16(-s.vz_up_mps * 100),
            int(math.degrees(s.yaw_rad) % 360 * 100) % 36000,
        )  # fmt: skip

    def _attitude(self, t_s: float, _clock_s: float) -> Any:
        s = self.ap.state
        return M.MAVLink_attitude_message(
            int(t_s * 1000.0) & 0xFFFFFFFF, s.roll_rad, s.pitch_rad, wrap_pi(s.yaw_rad), 0.0,
            0.0, s.yaw_rate_rps,
        )  # fmt: skip

    def _vfr_hud(self, _t_s: float, _clock_s: float) -> Any:
        ap = self.ap
        s = ap.state
        gs = math.hypot(s.vn_mps, s.ve_mps)
        air = ap.airspeed_mps() if self._plane and ap.airborne else gs
        thr = (60 if self._plane else 50) if ap.airborne else 0
        return M.MAVLink_vfr_hud_message(
            air, gs, int(math.degrees(s.yaw_rad) % 360), thr, ap.home_alt_m + s.alt_rel_m,
            s.vz_up_mps,
        )  # fmt: skip

    def _sys_status(self, _t_s: float, _clock_s: float) -> Any:
        ap = self.ap
        health = _SENSORS if ap.gps_ok else _SENSORS & ~(
            M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_PREARM_CHECK)
        b = ap.battery
        return M.MAVLink_sys_status_message(
            _SENSORS, _SENSORS, health, 200, int(b.voltage_v * 1000), int(b.current_a * 100),
            int(round(b.remaining_frac * 100)),
            0, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def _gps_raw(self, t_s: float, _clock_s: float) -> Any:
        ap = self.ap
        s = ap.state
        lat, lon = self.latlon()
        fix = M.GPS_FIX_TYPE_3D_FIX if ap.gps_ok else M.GPS_FIX_TYPE_NO_FIX
        gs = math.hypot(s.vn_mps, s.ve_mps)
        return M.MAVLink_gps_raw_int_message(
            int(t_s * 1e6), fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((ap.home_alt_m + s.alt_rel_m) * 1000)), 80, 120,
            int(gs * 100) & 0xFFFF, int(math.degrees(s.yaw_rad) % 360 * 100) % 36000,
            12 if ap.gps_ok else 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def _ess(self, _t_s: float, _clock_s: float) -> Any:
        ap = self.ap
        if ap.phase == "takeoff":
            landed = M.MAV_LANDED_STATE_TAKEOFF
        elif ap.phase == "landing":
            landed = M.MAV_LANDED_STATE_LANDING
        elif ap.airborne:
            landed = M.MAV_LANDED_STATE_IN_AIR
        else:
            landed = M.MAV_LANDED_STATE_ON_GROUND
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)

    def _system_time(self, t_s: float, clock_s: float) -> Any:
        return M.MAVLink_system_time_message(
            int((self.epoch_unix_s + clock_s) * 1e6), int(t_s * 1000) & 0xFFFFFFFF)

    def _home(self, t_s: float, _clock_s: float) -> Any:
        ap = self.ap
        if not ap.home_set:
            return None
        return M.MAVLink_home_position_message(
            int(round(ap.home_lat * 1e7)), int(round(ap.home_lon * 1e7)),
            int(round(ap.home_alt_m * 1000)), 0.0, 0.0, 0.0, [math.nan] * 4,
            0.0, 0.0, 0.0, int(t_s * 1e6),
        )  # fmt: skip

    def _version(self, _t_s: float, _clock_s: float) -> Any:
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, FW_VERSION, 0, 0, 0, b"swarmsim", b"\0" * 8, b"\0" * 8,
            0, 0, 0x5357_0000 + self.sysid, [0] * 18,
        )  # fmt: skip


    def _battery(self, _t_s: float, _clock_s: float) -> Any:
        b = self.ap.battery
        # ArduPilot: one entry per cell up to 10, UINT16_MAX for the rest (no cell monitor:
        # the pack voltage in the first, capped at 65.534 V); function and type UNKNOWN;
        # the energy drawn in hJ (Wh x 36)
        volts = [min(int(b.voltage_v * 1000), 65534)] + [0xFFFF] * 9
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_UNKNOWN, M.MAV_BATTERY_TYPE_UNKNOWN, 0x7FFF, volts,
            int(b.current_a * 100), int(b.consumed_mah), int(b.consumed_wh * 36),
            int(round(b.remaining_frac * 100)), 0, M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0],
            0, 0,
        )  # fmt: skip

    def _mission_current(self, _t_s: float, _clock_s: float) -> Any:
        ap = self.ap
        plans, run = ap.plans, ap.mission
        total = max(plans.count(MISSION) - 1, 0)  # home is not counted (ArduPilot)
        state = run.state if plans.has_plan(MISSION) else M.MISSION_STATE_NO_MISSION
        return MissionCurrentWithIds(
            run.reported_seq if plans.has_plan(MISSION) else 0, total, state,
            1 if ap.mode_name == "AUTO" else 0, plans.plan_id(MISSION), plans.plan_id(FENCE),
            plans.plan_id(RALLY))
