"""The vehicle simulator against a pymavlink client on real loopback sockets.

Each test runs a :class:`Vehicle` in a thread on free ports with a fast :class:`ScaledClock`
and talks to it through :class:`protocol.mavlink.MavConnection` (pymavlink's parser).
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from protocol import mavlink as pm
from protocol.clock import ManualClock, ScaledClock
from protocol.config import ConfigError, load
from protocol.geodesy import AreaFrame
from protocol.mavlink import MavConnection, MavLink, mavlink2
from sitl_sim.vehicle.server import LocalFrame, Vehicle, VehicleConfig, VehiclePose

M = mavlink2
SPEEDUP = 50.0


class Client:
    """A GCS/companion on one TCP port of the vehicle."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190,
                 key: bytes | None = None) -> None:
        self.link = MavLink(sysid, compid, signing_key=key, signing_unix_s=time.time())
        self.conn = MavConnection(f"tcp:127.0.0.1:{port}", self.link)
        self.last: dict[str, Any] = {}
        self.pending: deque[Any] = deque()
        self.texts: list[str] = []  # every STATUSTEXT seen, in order

    def send(self, msg: Any) -> None:
        assert self.conn.send(msg)

    def wait(self, mtype: str, pred: Callable[[Any], bool] = lambda m: True,
             timeout_s: float = 5.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.pending:
                self.pending.extend(self.conn.recv(0.05))
            while self.pending:
                m = self.pending.popleft()
                self.last[m.get_type()] = m
                if m.get_type() == "STATUSTEXT":
                    self.texts.append(pm.text_of(m.text))
                if m.get_type() == mtype and pred(m):
                    return m
        raise AssertionError(f"no matching {mtype} within {timeout_s} s; last: {self.last}")

    def collect(self, duration_s: float) -> list[Any]:
        out: list[Any] = list(self.pending)
        self.pending.clear()
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            out += self.conn.recv(0.02)
        return out

    def command(self, cmd: int, *params: float, sysid: int = 1, timeout_s: float = 3.0) -> int:
        self.send(pm.command_long(sysid, 1, cmd, *params))
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s).result

    def command_int(self, msg: Any, timeout_s: float = 3.0) -> int:
        self.send(msg)
        return self.wait("COMMAND_ACK", lambda m: m.command == msg.command, timeout_s).result

    def text(self, needle: str, timeout_s: float = 5.0) -> str:
        for i, t in enumerate(self.texts):
            if needle in t:
                del self.texts[: i + 1]
                return t
        m = self.wait("STATUSTEXT", lambda m: needle in pm.text_of(m.text), timeout_s)
        t = pm.text_of(m.text)
        del self.texts[: self.texts.index(t) + 1]
        return t

    def close(self) -> None:
        self.conn.close()


def make_vehicle(**over: Any) -> tuple[Vehicle, ScaledClock]:
    hook = over.pop("pose_hook", None)
    max_hold = over.pop("max_hold_wall_s", 2.0)
    base = {"base_port": 0, "gcs_udp": "", "gps_warmup_s": 1.0}
    cfg = load(VehicleConfig, None, {**base, **over})
    clock = ScaledClock(over.get("speedup", SPEEDUP), max_hold_wall_s=max_hold)
    v = Vehicle(cfg, clock, pose_hook=hook).start()
    assert v.ready.wait(5)
    return v, clock


@pytest.fixture
def vehicle() -> Iterator[Vehicle]:
    v, _ = make_vehicle()
    yield v
    v.stop()
    assert v.error is None


@pytest.fixture
def client(vehicle: Vehicle) -> Iterator[Client]:
    c = Client(vehicle.ports["serial0"])
    c.wait("HEARTBEAT")
    yield c
    c.close()


def fly(c: Client, v: Vehicle, alt_m: float = 60.0) -> None:
    """Wait for GPS, arm, GUIDED, take off and climb to ``alt_m``."""
    c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
    assert c.command(M.MAV_CMD_DO_SET_MODE, 1, pm.mode_number("GUIDED", v.kind)) == 0
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
    c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > (alt_m - 1) * 1000, 10)
    c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR)


def offset(v: Vehicle, north_m: float, east_m: float) -> tuple[float, float]:
    lat0, lon0 = v.home_lat, v.home_lon
    lat = lat0 + math.degrees(north_m / 6371000.0)
    lon = lon0 + math.degrees(east_m / (6371000.0 * math.cos(math.radians(lat0))))
    return lat, lon


# ------------------------------------------------------------------------ identity, streams


def test_heartbeat_identity_and_default_streams(client: Client, vehicle: Vehicle) -> None:
    hb = client.wait("HEARTBEAT")
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == M.MAV_TYPE_FIXED_WING
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == pm.mode_number("MANUAL", "plane")
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    msgs = client.collect(0.5)  # 25 s of sim time at speedup 50
    types = {m.get_type() for m in msgs}
    for t in ("SYS_STATUS", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "GPS_RAW_INT",
              "HOME_POSITION", "SYSTEM_TIME", "EXTENDED_SYS_STATE"):
        assert t in types, t
    gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    assert abs(gpi[-1].lat - round(-35.363262 * 1e7)) <= 1
    assert gpi[-1].alt == 584000
    # time_boot_ms is sim time: 0.5 s wall -> ~25 s sim
    span_ms = gpi[-1].time_boot_ms - gpi[0].time_boot_ms
    assert 15000 < span_ms < 30000
    st = next(m for m in msgs if m.get_type() == "SYSTEM_TIME")
    assert st.time_unix_usec > 1.6e15


def test_autopilot_version_home_and_request_message(client: Client) -> None:
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = client.wait("AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.flight_sw_version >> 24 == 4
    assert client.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0
    client.wait("AUTOPILOT_VERSION")
    client.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = client.wait("HOME_POSITION")
    assert home.latitude == round(-35.363262 * 1e7)
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_UNSUPPORTED


def test_set_message_interval_and_request_data_stream(client: Client) -> None:
    # 10 Hz sim -> 500 msgs/s wall at speedup 50
    assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100_000) == 0
    assert client.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 33) == 0
    assert client.wait("MESSAGE_INTERVAL").interval_us == 100_000
    msgs = client.collect(0.6)
    gpi = [m.time_boot_ms for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    rate_hz = (len(gpi) - 1) / ((gpi[-1] - gpi[0]) / 1000.0)
    assert 8.0 < rate_hz < 11.0, rate_hz
    # disable ATTITUDE, REQUEST_DATA_STREAM position off
    assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == 0
    client.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 0, 0))
    client.collect(0.1)
    types = [m.get_type() for m in client.collect(0.4)]
    assert "ATTITUDE" not in types and "GLOBAL_POSITION_INT" not in types
    assert "VFR_HUD" in types
    # ALL at 2 Hz brings them back
    client.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1))
    client.wait("ATTITUDE")
    client.wait("GLOBAL_POSITION_INT")
    # absurd rates are clamped, unknown ids unsupported, other links unaffected
    assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 1) == 0
    assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1000) == M.MAV_RESULT_UNSUPPORTED


def test_rates_are_per_link(vehicle: Vehicle, client: Client) -> None:
    other = Client(vehicle.ports["serial1"])
    try:
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == 0
        client.collect(0.1)
        assert "ATTITUDE" not in {m.get_type() for m in client.collect(0.3)}
        other.wait("ATTITUDE")
    finally:
        other.close()


# ------------------------------------------------------------------------ params, ftp, misc


def test_params_list_read_set(client: Client, vehicle: Vehicle) -> None:
    client.send(M.MAVLink_param_request_list_message(1, 1))
    got: dict[str, Any] = {}
    while len(got) < len(vehicle.params):
        m = client.wait("PARAM_VALUE")
        got[pm.text_of(m.param_id)] = m
    assert got["SYSID_THISMAV"].param_value == 1
    assert got["GUID_TIMEOUT"].param_value == vehicle.cfg.guided_timeout_s
    assert {m.param_count for m in got.values()} == {len(vehicle.params)}
    client.send(M.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1))
    assert client.wait("PARAM_VALUE").param_value == vehicle.cfg.guided_timeout_s
    client.send(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert pm.text_of(client.wait("PARAM_VALUE").param_id) == "SYSID_THISMAV"
    client.send(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 3.5, M.MAV_PARAM_TYPE_REAL32))
    m = client.wait("PARAM_VALUE", lambda m: pm.text_of(m.param_id) == "GUID_TIMEOUT")
    assert m.param_value == 3.5 and vehicle.params["GUID_TIMEOUT"] == 3.5
    # out of range: refused, current value re-sent, reason in STATUSTEXT
    client.send(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", -5, M.MAV_PARAM_TYPE_REAL32))
    m = client.wait("PARAM_VALUE", lambda m: pm.text_of(m.param_id) == "GUID_TIMEOUT")
    assert m.param_value == 3.5
    assert "out of range" in client.text("Param refused")
    client.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1, M.MAV_PARAM_TYPE_REAL32))
    client.text("unknown")


def test_ftp_is_nakked_and_missions_empty(client: Client) -> None:
    hdr = bytes([1, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0]) + b"@PARAM/param.pck"
    client.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(hdr.ljust(251, b"\0"))))
    r = bytes(client.wait("FILE_TRANSFER_PROTOCOL").payload)
    assert r[3] == 129 and r[5] == 4 and r[12] == 10  # NAK of OpenFileRO: FileNotFound
    assert int.from_bytes(r[0:2], "little") == 2
    client.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    assert client.wait("MISSION_COUNT").count == 0
    client.send(M.MAVLink_timesync_message(0, 12345))
    assert client.wait("TIMESYNC").ts1 == 12345


def test_every_command_is_acked(client: Client) -> None:
    for cmd in (31000, 42424, M.MAV_CMD_DO_SET_SERVO, M.MAV_CMD_PREFLIGHT_CALIBRATION):
        assert client.command(cmd, 1, 2, 3) == M.MAV_RESULT_UNSUPPORTED
    msg = M.MAVLink_command_int_message(1, 1, 0, 31001, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert client.command_int(msg) == M.MAV_RESULT_UNSUPPORTED
    # commands for another system are not ours to answer
    client.send(pm.command_long(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    assert "COMMAND_ACK" not in {m.get_type() for m in client.collect(0.2)}


# ------------------------------------------------------------------------ flight


def test_arming_refused_during_warmup_then_accepted() -> None:
    v, _ = make_vehicle(gps_warmup_s=30.0, speedup=5.0)
    c = Client(v.ports["serial0"])
    try:
        c.wait("HEARTBEAT")
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        assert "GPS" in c.text("PreArm")
        assert not v.armed
        c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3, timeout_s=10)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0  # a repeat is harmless
        c.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0
    finally:
        c.close()
        v.stop()


def _geo_dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Exact horizontal distance on the tangent plane at point 1 (protocol.geodesy)."""
    n, e, _ = AreaFrame(lat1, lon1, 0.0, 1.0, (1, 1)).latlon_to_ned(lat2, lon2)
    return math.hypot(float(n), float(e))


def test_plane_guided_flies_over_its_target_then_loiters() -> None:
    """ArduPlane GUIDED: fly to the point, pass within WP_RADIUS of it, then circle it."""
    poses: list[VehiclePose] = []
    v, _ = make_vehicle(pose_hook=poses.append, wp_radius_m=5.0)
    client = Client(v.ports["serial0"])
    try:
        fly(client, v, 60.0)
        assert v.phase == "air"
        # behind and to the side of the plane (it climbs out northbound): it must turn back
        lat, lon = offset(v, -1500.0, 900.0)
        sp = pm.position_target_global_int(1, 1, lat, lon, 120.0)
        n0 = len(poses)
        deadline = time.monotonic() + 8
        while not v.target_reached:  # ~60 s sim; a companion streams its setpoint
            client.send(sp)
            client.wait("GLOBAL_POSITION_INT")
            assert time.monotonic() < deadline, "plane did not reach its setpoint"
        hit = next(p for p in poses[n0:] if p.reached)
        # reached by WP_RADIUS (it flew over the point), not by the finish line; the vehicle
        # checks 5 m in its own frame, this check sees the setpoint through MAVLink's 1e-7 deg
        # (~1.1 cm) and the pose through the vehicle's < 5 mm lat/lon linearisation
        assert _geo_dist_m(lat, lon, hit.lat_deg, hit.lon_deg) <= 5.0 + 0.02
        assert hit.mode == "GUIDED"
        # then it keeps circling the target at the loiter radius, constant airspeed
        client.wait("GLOBAL_POSITION_INT", lambda m: _dist(v, m, lat, lon) > 200.0)
        radii, banks = [], []
        for _ in range(40):
            client.send(sp)
            m = client.wait("GLOBAL_POSITION_INT")
            radii.append(_dist(v, m, lat, lon))
            banks.append(abs(client.wait("ATTITUDE").roll))
            assert abs(math.hypot(m.vx, m.vy) / 100 - 40.0) < 1.0
        assert max(banks) <= math.radians(45.0) + 1e-3
        r = v.cfg.loiter_radius_m
        assert r * 0.8 < sorted(radii)[len(radii) // 2] < r * 1.3
        assert v.mode_name == "GUIDED" and sum(p.reached for p in poses) == 1
    finally:
        client.close()
        v.stop()


def test_plane_decision_radius_reaches_at_the_radius() -> None:
    """With wp_radius_m = the agents' acceptance radius the decision point is at 150 m."""
    poses: list[VehiclePose] = []
    v, _ = make_vehicle(pose_hook=poses.append, wp_radius_m=150.0)
    client = Client(v.ports["serial0"])
    try:
        fly(client, v, 60.0)
        lat, lon = offset(v, 1500.0, 300.0)
        sp = pm.position_target_global_int(1, 1, lat, lon, 60.0)
        deadline = time.monotonic() + 8
        while not v.target_reached:
            client.send(sp)
            client.wait("GLOBAL_POSITION_INT")
            assert time.monotonic() < deadline, "plane did not reach its setpoint"
        hit = next(p for p in poses if p.reached)
        d = _geo_dist_m(lat, lon, hit.lat_deg, hit.lon_deg)
        assert 150.0 - 40.0 * 0.1 - 0.01 <= d <= 150.0  # first physics step inside
    finally:
        client.close()
        v.stop()


def test_plane_change_speed_flies_the_new_speed_and_refuses_out_of_range() -> None:
    """MAV_CMD_DO_CHANGE_SPEED (the agents' leg pacing): the plane flies the commanded speed
    from the next physics step; a speed outside AIRSPEED_CRUISE's range is DENIED, said by
    STATUSTEXT, and changes nothing."""
    v, _ = make_vehicle()
    c = Client(v.ports["serial0"])
    try:
        fly(c, v, 60.0)
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 56.57, -1) == M.MAV_RESULT_ACCEPTED
        m = c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 59_000)
        m = c.wait("GLOBAL_POSITION_INT")
        assert abs(math.hypot(m.vx, m.vy) / 100 - 56.57) < 0.5
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 500.0, -1) == M.MAV_RESULT_DENIED
        assert "Speed refused" in c.text("Speed refused")
        assert abs(v.params["AIRSPEED_CRUISE"] - 56.57) < 1e-3
    finally:
        c.close()
        v.stop()


def test_copter_limits_speed_and_reaches_target() -> None:
    v, _ = make_vehicle(frame="copter", copter_speed_mps=8.0)
    c = Client(v.ports["serial0"])
    try:
        assert c.wait("HEARTBEAT").type == M.MAV_TYPE_QUADROTOR
        fly(c, v, 20.0)
        lat, lon = offset(v, 300.0, -200.0)
        c.send(pm.position_target_global_int(1, 1, lat, lon, 30.0))
        speeds = []
        deadline = time.monotonic() + 8
        while time.monotonic() < deadline:
            c.send(pm.position_target_global_int(1, 1, lat, lon, 30.0))
            m = c.wait("GLOBAL_POSITION_INT")
            speeds.append(math.hypot(m.vx, m.vy) / 100)
            if _dist(v, m, lat, lon) < 1.0 and abs(m.relative_alt - 30000) < 500:
                break
        else:
            raise AssertionError("copter did not reach its target")
        assert max(speeds) <= 8.0 + 0.05
        assert max(speeds) > 7.0
        # it stops there
        m = c.wait("GLOBAL_POSITION_INT", lambda m: math.hypot(m.vx, m.vy) < 20)
        assert _dist(v, m, lat, lon) < 1.5
    finally:
        c.close()
        v.stop()


def test_out_of_range_setpoints_refused_and_keeps_flying(client: Client, vehicle: Vehicle) -> None:
    fly(client, vehicle, 50.0)
    lat, lon = offset(vehicle, 1000.0, 0.0)
    client.send(pm.position_target_global_int(1, 1, lat, lon, 100.0))
    client.wait("GLOBAL_POSITION_INT")
    good = vehicle.target
    accepted = vehicle.setpoints_accepted
    far_lat, far_lon = offset(vehicle, 200_000.0, 0.0)
    nan_alt = M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, pm.POSITION_ONLY_TYPE_MASK,
        int(lat * 1e7), int(lon * 1e7), math.nan, 0, 0, 0, 0, 0, 0, 0, 0)
    client.send(nan_alt)
    assert "NaN" in client.text("Setpoint refused")
    client.send(pm.position_target_global_int(1, 1, far_lat, far_lon, 100.0))
    assert "fence" in client.text("km from home")
    client.send(pm.position_target_global_int(1, 1, lat, lon, 5000.0))
    client.text("Setpoint refused: altitude")
    # the antipode has no tangent-plane position: refused, not an internal error
    client.send(pm.position_target_global_int(1, 1, -lat, lon - 180.0, 100.0))
    assert "too far" in client.text("Setpoint refused")
    bad_rep = pm.do_reposition(1, 1, far_lat, far_lon, 100.0)
    assert client.command_int(bad_rep) == M.MAV_RESULT_DENIED
    assert vehicle.target == good and vehicle.setpoints_accepted == accepted
    assert vehicle.setpoints_refused >= 4
    m0 = client.wait("GLOBAL_POSITION_INT")
    m1 = client.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > m0.time_boot_ms + 2000)
    assert m1.relative_alt > 40000 and (m1.lat, m1.lon) != (m0.lat, m0.lon)
    assert vehicle.mode_name == "GUIDED" and vehicle.armed


def test_area_limits_setpoints() -> None:
    v, _ = make_vehicle()
    try:
        sw = offset(v, -1000.0, -1000.0)
        v2, _ = make_vehicle(area=f"{sw[0]},{sw[1]},2000,2000")
        try:
            assert v2._check_target(*offset(v, 500.0, 500.0), 100.0) == ""
            assert "area" in v2._check_target(*offset(v, 1500.0, 0.0), 100.0)
        finally:
            v2.stop()
    finally:
        v.stop()


def test_reposition_flies_there(client: Client, vehicle: Vehicle) -> None:
    fly(client, vehicle, 50.0)
    lat, lon = offset(vehicle, -1500.0, 500.0)
    # MAVSDK 4 sends frame 0 (GLOBAL, AMSL altitude) with x/y in 1e7 degrees
    msg = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                        -1, 1, 0, math.nan, int(lat * 1e7), int(lon * 1e7), 684.0)
    assert client.command_int(msg) == 0
    assert client.command_int(msg) == 0  # repeats are harmless
    client.wait("GLOBAL_POSITION_INT", lambda m: _dist(vehicle, m, lat, lon) < 300
                and abs(m.relative_alt - 100000) < 2000, timeout_s=6)


def test_guided_timeout_failsafe_to_loiter(client: Client, vehicle: Vehicle) -> None:
    fly(client, vehicle, 50.0)
    client.send(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 4.0, M.MAV_PARAM_TYPE_REAL32))
    client.wait("PARAM_VALUE", lambda m: pm.text_of(m.param_id) == "GUID_TIMEOUT")
    lat, lon = offset(vehicle, 3000.0, 0.0)
    t_last = None
    for _ in range(5):  # a few seconds (sim) of setpoints, then silence
        client.send(pm.position_target_global_int(1, 1, lat, lon, 80.0))
        t_last = client.wait("GLOBAL_POSITION_INT").time_boot_ms
    assert vehicle.mode_name == "GUIDED"
    assert "LOITER" in client.text("Failsafe")
    hb = client.wait("HEARTBEAT", lambda m: m.custom_mode == pm.mode_number("LOITER", "plane"))
    assert hb.custom_mode == 12
    assert vehicle.failsafes == 1 and vehicle.airborne
    gpi = client.wait("GLOBAL_POSITION_INT")
    assert gpi.time_boot_ms - t_last > 4000


class _Wall:
    """An injected wall clock that moves only when told to."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _manual_vehicle(**over: Any) -> tuple[Vehicle, ManualClock, _Wall, Client]:
    clock, wall = ManualClock(), _Wall()
    cfg = load(VehicleConfig, None, {"base_port": 0, "gcs_udp": "", "gps_warmup_s": 1.0,
                                     **over})
    v = Vehicle(cfg, clock, wall=wall).start()
    assert v.ready.wait(5)
    return v, clock, wall, Client(v.ports["serial1"], compid=191)


def _advance(c: Client, clock: ManualClock, sim_s: float, step_s: float = 0.5) -> None:
    """Move sim time on and wait until the vehicle has streamed a position at that time."""
    end = clock.now_s() + sim_s
    while clock.now_s() < end - 1e-9:
        t = clock.advance(min(step_s, end - clock.now_s()))
        c.wait("GLOBAL_POSITION_INT", lambda m, t=t: m.time_boot_ms >= int(t * 1000) - 250)


@pytest.mark.parametrize("min_wall_s", [1.5, 0.0])
def test_guided_timeout_needs_sim_and_wall_time(min_wall_s: float) -> None:
    """GUID_TIMEOUT is sim time; a sim-time gap with no wall-time gap (a stall at high
    speedup) defers the failsafe until guided_timeout_min_wall_s of wall time has passed."""
    v, clock, wall, c = _manual_vehicle(guided_timeout_s=10.0,
                                        guided_timeout_min_wall_s=min_wall_s)
    try:
        _advance(c, clock, 1.5)
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, pm.mode_number("GUIDED", "plane")) == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20.0) == 0
        _advance(c, clock, 12.0)
        assert v.phase == "air"
        lat, lon = offset(v, 3000.0, 0.0)
        c.send(pm.position_target_global_int(1, 1, lat, lon, 30.0))
        # an acked command behind it on the same link: the setpoint has been handled
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
        _advance(c, clock, 1.0)
        assert v.setpoints_accepted == 1 and v.target_source == "setpoint"
        wall.t += 0.5
        _advance(c, clock, 30.0, step_s=1.0)  # 30 s sim in 0.5 s wall: a CPU stall
        if min_wall_s > 0:
            assert v.mode_name == "GUIDED" and v.failsafes == 0 and v.failsafes_deferred == 1
            wall.t += min_wall_s  # now the wall-time gap is there too
            _advance(c, clock, 0.5)
        assert "LOITER" in c.text("Failsafe")
        assert v.mode_name == "LOITER" and v.failsafes == 1
    finally:
        c.close()
        v.stop()
    assert v.error is None


def test_local_frame_is_exact_geodesy() -> None:
    """The vehicle's fast lat/lon is within 5 mm (half of MAVLink's 1e-7 deg resolution)
    of protocol.geodesy's exact inverse, and
    with frame_origin = the area's SW corner its north/east are the area frame's."""
    home = (-35.0, 149.0, 584.0)
    origin = (-35.2, 148.9, 584.0)
    area = AreaFrame(*origin, 1000.0, (80, 80))
    geo = LocalFrame(*home, origin)
    hn, he, _ = area.latlon_to_ned(home[0], home[1])
    worst = 0.0
    for k in range(4000):  # a 40 km track with turns: many re-anchors
        n = 40_000.0 * k / 4000 * math.cos(k / 300.0)
        e = 30_000.0 * math.sin(k / 500.0) + k * 3.7
        lat, lon = geo.to_latlon(n, e)
        n2, e2, _ = area.latlon_to_ned(lat, lon)
        worst = max(worst, math.hypot(float(n2) - hn - n, float(e2) - he - e))
    assert worst < 5e-3 and geo.reanchors > 100
    # a cell centre: the vehicle's idea of it is the area frame's, to 1e-6 m
    clat, clon = area.cell_to_latlon(np.int64(7), np.int64(41))
    cn, ce = geo.to_ne(float(clat), float(clon))
    assert abs(cn + hn - 41.5 * 1000.0) < 1e-6 and abs(ce + he - 7.5 * 1000.0) < 1e-6


def test_rtl_and_modes_via_set_mode(client: Client, vehicle: Vehicle) -> None:
    fly(client, vehicle, 50.0)
    assert client.command(M.MAV_CMD_DO_SET_MODE, 1, 12) == 0
    client.wait("HEARTBEAT", lambda m: m.custom_mode == 12)
    client.send(M.MAVLink_set_mode_message(1, 1, 11))
    client.wait("HEARTBEAT", lambda m: m.custom_mode == 11)
    assert client.command(M.MAV_CMD_DO_SET_MODE, 1, pm.mode_number("AUTOTUNE", "plane")) == (
        M.MAV_RESULT_FAILED)
    # RTL climbs to RTL_ALTITUDE and circles home
    client.wait("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt - 100000) < 2000
                and _dist(vehicle, m, vehicle.home_lat, vehicle.home_lon) < 400, timeout_s=8)
    # disarming in flight is refused
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED
    assert vehicle.armed


def test_lockstep_holds_clock_until_next_setpoint() -> None:
    v, clock = make_vehicle(lockstep=True, frame="copter", max_hold_wall_s=30.0)
    c = Client(v.ports["serial1"], compid=191)
    try:
        fly(c, v, 20.0)
        lat, lon = offset(v, 60.0, 0.0)
        c.send(pm.position_target_global_int(1, 1, lat, lon, 20.0))
        deadline = time.monotonic() + 8
        while not clock.held and time.monotonic() < deadline:
            c.collect(0.05)
        assert clock.held and v.lockstep_holds == 1
        t_held = clock.now_s()
        c.wait("HEARTBEAT")  # wall-clock keep-alive while sim time is frozen
        c.wait("HEARTBEAT")
        assert clock.now_s() == t_held
        lat2, lon2 = offset(v, 0.0, 0.0)
        c.send(pm.position_target_global_int(1, 1, lat2, lon2, 20.0))
        c.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > 1000 * (t_held + 1))
        assert clock.now_s() > t_held
    finally:
        c.close()
        v.stop()
    assert v.lockstep_timeouts == 0


def test_lockstep_hold_timeout_is_reported() -> None:
    v, clock = make_vehicle(lockstep=True, frame="copter", max_hold_wall_s=0.3)
    c = Client(v.ports["serial0"])
    try:
        fly(c, v, 20.0)
        lat, lon = offset(v, 40.0, 0.0)
        c.send(pm.position_target_global_int(1, 1, lat, lon, 20.0))
        c.text("Lockstep: hold timed out", timeout_s=8)
        assert clock.hold_timeouts == 1 and v.lockstep_timeouts == 1
    finally:
        c.close()
        v.stop()


def test_pose_hook_sees_every_physics_step() -> None:
    poses: list[VehiclePose] = []
    v, _ = make_vehicle(pose_hook=poses.append)
    c = Client(v.ports["serial0"])
    try:
        fly(c, v, 30.0)
    finally:
        c.close()
        v.stop()
    assert len(poses) == v.physics_steps > 50
    dts = {round(b.t_s - a.t_s, 6) for a, b in zip(poses, poses[1:], strict=False)}
    assert dts == {0.1}
    assert poses[-1].airborne and poses[-1].rel_alt_m > 29 and poses[-1].sysid == 1


# ------------------------------------------------------------------------ robustness, links


def test_garbage_and_bad_frames_do_not_hurt(client: Client, vehicle: Vehicle) -> None:
    raw = socket.create_connection(("127.0.0.1", vehicle.ports["serial0"]))
    try:
        good = MavLink(255, 190).encode(pm.command_long(1, 1, 42424))
        bad_crc = bytearray(good)
        bad_crc[-2] ^= 0x55
        unknown = bytearray(good)
        unknown[7] = 0xEE  # message id 0xEE.. (unknown, CRC unverifiable)
        raw.sendall(os.urandom(5000) + bytes(bad_crc) + good[:7] + bytes(unknown) + b"\xfd" * 50)
        raw.sendall(os.urandom(2000))
    finally:
        raw.close()
    # the vehicle still answers everybody
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    deadline = time.monotonic() + 3
    while vehicle.rx_errors == 0 and time.monotonic() < deadline:
        client.collect(0.05)
    assert vehicle.error is None


def test_multiple_clients_and_reconnect(vehicle: Vehicle) -> None:
    a = Client(vehicle.ports["serial0"])
    b = Client(vehicle.ports["serial0"], sysid=250)
    comp = Client(vehicle.ports["serial1"], compid=191)
    try:
        for c in (a, b, comp):
            c.wait("HEARTBEAT")
        assert vehicle.clients == 3
        a.close()
        b.wait("GLOBAL_POSITION_INT")
        a = Client(vehicle.ports["serial0"])
        assert a.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        deadline = time.monotonic() + 2
        while vehicle.clients != 3 and time.monotonic() < deadline:
            a.collect(0.05)
        assert vehicle.clients == 3
    finally:
        for c in (a, b, comp):
            c.close()


def test_signing_vehicle_ignores_unsigned_commands(tmp_path) -> None:
    keyfile = tmp_path / "key"
    keyfile.write_text("swarm-search test passphrase\n")
    key = pm.load_signing_key(keyfile)
    v, _ = make_vehicle(signing_key_file=str(keyfile))
    plain = Client(v.ports["serial0"])
    signed = Client(v.ports["serial1"], key=key)
    try:
        # a peer without the key still reads the (signed) telemetry ...
        plain.wait("HEARTBEAT")
        plain.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
        # ... but its commands are ignored: no ACK, not armed
        plain.send(pm.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        assert "COMMAND_ACK" not in {m.get_type() for m in plain.collect(0.3)}
        assert not v.armed
        assert v.rx_errors >= 1
        assert signed.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert v.armed
    finally:
        plain.close()
        signed.close()
        v.stop()


def test_udp_gcs_stream_and_replies() -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(3.0)
    port = gcs.getsockname()[1]
    v, _ = make_vehicle(gcs_udp=f"127.0.0.1:{port}")
    try:
        link = MavLink(255, 190)
        data, addr = gcs.recvfrom(65536)
        seen = {m.get_type() for m in link.feed(data)}
        while "GLOBAL_POSITION_INT" not in seen:
            seen |= {m.get_type() for m in link.feed(gcs.recvfrom(65536)[0])}
        gcs.sendto(link.encode(pm.command_long(1, 1, 42424)), addr)
        while True:
            acks = [m for m in link.feed(gcs.recvfrom(65536)[0]) if m.get_type() == "COMMAND_ACK"]
            if acks:
                assert acks[0].result == M.MAV_RESULT_UNSUPPORTED
                break
    finally:
        gcs.close()
        v.stop()


def test_ardupilot_port_layout() -> None:
    for _ in range(5):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1] - 30
        if base < 20000:
            continue
        try:
            v, _ = make_vehicle(instance=2, base_port=base)
        except Exception:
            continue
        try:
            assert v.ports["serial0"] == base + 20 and v.ports["serial1"] == base + 22
            c = Client(v.ports["serial0"])
            assert c.wait("HEARTBEAT").get_srcSystem() == 3
            c.close()
        finally:
            v.stop()
        return
    pytest.fail("no free port block found")


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="loiter_radius_m"):
        load(VehicleConfig, None, {"loiter_radius_m": "50"})
    with pytest.raises(ConfigError, match="frame"):
        load(VehicleConfig, None, {"frame": "boat"})
    with pytest.raises(ConfigError, match="home"):
        load(VehicleConfig, None, {"home": "95,0,0,0"})
    with pytest.raises(ConfigError, match="gcs_udp"):
        load(VehicleConfig, None, {"gcs_udp": "nohost"})
    cfg = load(VehicleConfig, None, {"instance": "3", "home": "47.1,8.2,400,90"})
    assert cfg.sysid == 4 and cfg.home == (47.1, 8.2, 400.0, 90.0)


def _dist(v: Vehicle, m: Any, lat: float, lon: float) -> float:
    dn = math.radians(m.lat * 1e-7 - lat) * 6371000.0
    de = math.radians(m.lon * 1e-7 - lon) * 6371000.0 * math.cos(math.radians(lat))
    return math.hypot(dn, de)


# ------------------------------------------------------------------------ handler fuzzing

_FUZZ_IDS = [
    M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, M.MAVLINK_MSG_ID_PARAM_SET,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
    M.MAVLINK_MSG_ID_SET_MODE, M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_TIMESYNC,
]


def _crc_valid_frame(msgid: int, payload: bytes) -> bytes:
    import struct

    from pymavlink.generator.mavcrc import x25crc

    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF,
                      msgid >> 16)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([M.mavlink_map[msgid].crc_extra]))
    return hdr + payload + struct.pack("<H", crc.crc)


@pytest.fixture(scope="module")
def airborne_vehicle() -> Iterator[Vehicle]:
    """A vehicle that is not running its loop: handlers and physics are driven by hand."""
    from protocol.clock import ManualClock

    cfg = load(VehicleConfig, None, {"base_port": 0, "gcs_udp": "", "gps_warmup_s": 0.0})
    v = Vehicle(cfg, ManualClock())
    v._supervise(0.0)
    v.armed, v.mode = True, pm.mode_number("GUIDED", "plane")
    v._start_takeoff(50.0)
    yield v
    v._close_all()


def test_no_message_content_breaks_a_handler(airborne_vehicle: Vehicle, caplog) -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from sitl_sim.vehicle.server import _Link

    v = airborne_vehicle
    a, b = socket.socketpair()
    lk = _Link(MavLink(1, 1), a, None, "fuzz", v._default_intervals())
    parser = MavLink(1, 1)

    @settings(max_examples=250, deadline=None)
    @given(st.sampled_from(_FUZZ_IDS), st.binary(min_size=1, max_size=80))
    def one(msgid: int, payload: bytes) -> None:
        for msg in parser.feed(_crc_valid_frame(msgid, payload)):
            v._handle(lk, msg)
        lk.outq.clear()
        lk.queued = 0
        for _ in range(3):
            v._step(0.1)
        state = (v.n_m, v.e_m, v.alt_rel_m, v.vn, v.ve, v.yaw, v.roll, v.pitch)
        assert all(math.isfinite(x) for x in state), state
        for iv in lk.interval.values():
            assert iv == 0.0 or iv >= 1.0 / 50.0

    try:
        with caplog.at_level("ERROR", logger="sitl_sim.vehicle.server"):
            one()
        assert not [r for r in caplog.records if r.levelname == "ERROR"]
    finally:
        a.close()
        b.close()


def test_cli_config_errors_and_listing(capsys) -> None:
    from autonomy.cli import main

    assert main(["vehicle", "--vehicle-set", "frame=boat"]) == 2
    assert "frame" in capsys.readouterr().err
    assert main(["vehicle", "--list-config"]) == 0
    assert "guided_timeout_s" in capsys.readouterr().out
