"""The simulated vehicle flying: arming, guidance, ArduPilot's guided rules, lockstep.

Each test runs a :class:`Vehicle` in a thread on free ports, on a fast :class:`ScaledClock`
(or a :class:`ManualClock` where the check is about sim time) and flies it through the
shared :class:`GroundStation`. The stepped flight core alone is in ``test_autopilot``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import GroundStation
from vehicle_helpers import (
    M,
    dist_m,
    fly,
    gcs,
    geo_dist_m,
    make_vehicle,
    offset,
)

from protocol import mavlink as pm
from protocol.geodesy import AreaFrame
from sitl_sim.vehicle import LocalFrame, Vehicle, VehiclePose


@pytest.fixture
def vehicle() -> Iterator[Vehicle]:
    v, _ = make_vehicle()
    yield v
    v.stop()
    assert v.error is None


@pytest.fixture
def client(vehicle: Vehicle) -> Iterator[GroundStation]:
    c = gcs(vehicle.ports["serial0"])
    c.wait("HEARTBEAT")
    yield c
    c.close()


# ------------------------------------------------------------------------ flight


@pytest.mark.slow
def test_arming_refused_during_warmup_then_accepted() -> None:
    v, _ = make_vehicle(gps_warmup_s=30.0, speedup=10.0)
    c = gcs(v.ports["serial0"])
    try:
        c.wait("HEARTBEAT")
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        assert c.text("Arm: ") == "Arm: AHRS: waiting for home"
        assert not v.autopilot.armed
        c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3, timeout_s=10)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0  # a repeat is harmless
        c.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0
    finally:
        c.close()
        v.stop()


@pytest.mark.slow
def test_plane_guided_flies_over_its_target_then_loiters() -> None:
    """ArduPlane GUIDED: DO_REPOSITION sets the point; it flies there, passes within
    WP_RADIUS of it, then circles it (no setpoints needed: no timeout)."""
    poses: list[VehiclePose] = []
    v, _ = make_vehicle(pose_hook=poses.append, wp_radius_m=5.0)
    client = gcs(v.ports["serial0"])
    try:
        fly(client, v, 60.0)
        assert v.autopilot.phase == "air"
        # behind and to the side of the plane (it climbs out northbound): it must turn back
        lat, lon = offset(v, -1500.0, 900.0)
        n0 = len(poses)
        assert client.command_int(pm.do_reposition(1, 1, lat, lon, 120.0)) == 0
        assert client.wait_until(lambda: v.autopilot.target_reached, 8.0), "plane did not get there"
        hit = next(p for p in poses[n0:] if p.reached)
        # reached by WP_RADIUS (it flew over the point), not by the finish line; the vehicle
        # checks 5 m in its own frame, this check sees the setpoint through MAVLink's 1e-7 deg
        # (~1.1 cm) and the pose through the vehicle's < 5 mm lat/lon linearisation
        assert geo_dist_m(lat, lon, hit.lat_deg, hit.lon_deg) <= 5.0 + 0.02
        assert hit.mode == "GUIDED"
        # then it keeps circling the target at the loiter radius, constant airspeed; the
        # samples start one full loop (2 pi r / 40 m/s of sim time) after it left the point,
        # so the entry onto the circle is not sampled
        out = client.wait("GLOBAL_POSITION_INT", lambda m: dist_m(v, m, lat, lon) > 200.0)
        loop_ms = 2.0 * math.pi * v.cfg.loiter_radius_m / 40.0 * 1000.0
        client.wait("GLOBAL_POSITION_INT",
                    lambda m: m.time_boot_ms > out.time_boot_ms + loop_ms, timeout_s=20.0)
        radii, banks = [], []
        for _ in range(40):
            m = client.wait("GLOBAL_POSITION_INT")
            radii.append(dist_m(v, m, lat, lon))
            banks.append(abs(client.wait("ATTITUDE").roll))
            assert abs(math.hypot(m.vx, m.vy) / 100 - 40.0) < 1.0
        assert max(banks) <= math.radians(45.0) + 1e-3
        r = v.cfg.loiter_radius_m
        assert r * 0.8 < sorted(radii)[len(radii) // 2] < r * 1.3
        assert v.autopilot.mode_name == "GUIDED" and sum(p.reached for p in poses) == 1
    finally:
        client.close()
        v.stop()


def test_plane_decision_radius_reaches_at_the_radius() -> None:
    """With wp_radius_m = the agents' acceptance radius the decision point is at 150 m."""
    poses: list[VehiclePose] = []
    v, _ = make_vehicle(pose_hook=poses.append, wp_radius_m=150.0)
    client = gcs(v.ports["serial0"])
    try:
        fly(client, v, 60.0)
        lat, lon = offset(v, 1500.0, 300.0)
        assert client.command_int(pm.do_reposition(1, 1, lat, lon, 60.0)) == 0
        assert client.wait_until(lambda: v.autopilot.target_reached, 8.0), "plane did not get there"
        hit = next(p for p in poses if p.reached)
        d = geo_dist_m(lat, lon, hit.lat_deg, hit.lon_deg)
        assert 150.0 - 40.0 * 0.1 - 0.01 <= d <= 150.0  # first physics step inside
    finally:
        client.close()
        v.stop()


class _ReachedOnly:
    """A pose hook that wants only the decision points (``wants``), counting its calls."""

    def __init__(self) -> None:
        self.asked = 0
        self.poses: list[VehiclePose] = []

    def wants(self, clock_s: float, reached: bool, armed: bool, custom_mode: int) -> bool:
        self.asked += 1
        return reached

    def __call__(self, pose: VehiclePose) -> None:
        self.poses.append(pose)


def test_a_pose_hook_with_wants_gets_only_the_poses_it_wants() -> None:
    hook = _ReachedOnly()
    v, _ = make_vehicle(pose_hook=hook, wp_radius_m=150.0)
    client = gcs(v.ports["serial0"])
    try:
        fly(client, v, 60.0)
        lat, lon = offset(v, 1500.0, 300.0)
        assert client.command_int(pm.do_reposition(1, 1, lat, lon, 60.0)) == 0
        assert client.wait_until(lambda: v.autopilot.target_reached, 8.0), "plane did not get there"
        assert hook.asked > 100  # asked on every physics step ...
        assert len(hook.poses) == 1 and hook.poses[0].reached  # ... built only when wanted
        d = geo_dist_m(lat, lon, hook.poses[0].lat_deg, hook.poses[0].lon_deg)
        assert d <= 150.0
    finally:
        client.close()
        v.stop()


def test_plane_change_speed_flies_the_new_speed_and_refuses_out_of_range() -> None:
    """MAV_CMD_DO_CHANGE_SPEED (the agents' leg pacing): the plane flies the commanded speed
    from the next physics step, saying so ("Set airspeed N m/s"); a speed outside
    AIRSPEED_MIN..AIRSPEED_MAX is FAILED, silently (as ArduPlane answers), and changes
    nothing."""
    v, _ = make_vehicle(airspeed_max_mps=60.0)
    c = gcs(v.ports["serial0"])
    try:
        fly(c, v, 60.0)
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 56.57, -1) == M.MAV_RESULT_ACCEPTED
        assert c.text("Set airspeed") == "Set airspeed 56 m/s"
        m = c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 59_000)
        m = c.wait("GLOBAL_POSITION_INT")
        assert abs(math.hypot(m.vx, m.vy) / 100 - 56.57) < 0.5
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 60.5, -1) == M.MAV_RESULT_FAILED
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 19.0, -1) == M.MAV_RESULT_FAILED
        assert v.autopilot.airspeed_mps() == pytest.approx(56.57)
        assert v.params["AIRSPEED_CRUISE"] == 40.0  # the parameter is not the target
    finally:
        c.close()
        v.stop()


def test_copter_limits_speed_and_reaches_target() -> None:
    v, _ = make_vehicle(frame="copter", copter_speed_mps=8.0)
    c = gcs(v.ports["serial0"])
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
            if dist_m(v, m, lat, lon) < 1.0 and abs(m.relative_alt - 30000) < 500:
                break
        else:
            raise AssertionError("copter did not reach its target")
        assert max(speeds) <= 8.0 + 0.05
        assert max(speeds) > 7.0
        # it stops there
        m = c.wait("GLOBAL_POSITION_INT", lambda m: math.hypot(m.vx, m.vy) < 20)
        assert dist_m(v, m, lat, lon) < 1.5
    finally:
        c.close()
        v.stop()


def test_out_of_range_targets_refused_and_keeps_flying(client: GroundStation,
                                                      vehicle: Vehicle) -> None:
    """A plane's bad guided points (DO_REPOSITION) are refused with ArduPlane's results and a
    STATUSTEXT; a bad altitude in a global setpoint is refused; the plane flies on."""
    fly(client, vehicle, 50.0)
    lat, lon = offset(vehicle, 1000.0, 0.0)
    assert client.command_int(pm.do_reposition(1, 1, lat, lon, 100.0)) == 0
    ap = vehicle.autopilot
    good = ap.target
    accepted = ap.guided.setpoints_accepted
    far_lat, far_lon = offset(vehicle, 200_000.0, 0.0)
    assert client.command_int(pm.do_reposition(1, 1, far_lat, far_lon, 100.0)) == (
        M.MAV_RESULT_FAILED)
    assert "fence" in client.text("km from home")
    assert client.command_int(pm.do_reposition(1, 1, lat, lon, 5000.0)) == M.MAV_RESULT_FAILED
    client.text("Reposition refused: altitude")
    # the antipode has no tangent-plane position: refused, not an internal error
    assert client.command_int(pm.do_reposition(1, 1, -lat, lon - 180.0, 100.0)) == (
        M.MAV_RESULT_FAILED)
    assert "too far" in client.text("Reposition refused")
    body = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_BODY_NED, M.MAV_CMD_DO_REPOSITION,
                                         0, 0, -1, 1, 0, math.nan, int(lat * 1e7),
                                         int(lon * 1e7), 100.0)
    assert client.command_int(body) == M.MAV_RESULT_DENIED
    # a global setpoint: its altitude only; NaN or above the fence is refused
    nan_alt = M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, pm.POSITION_ONLY_TYPE_MASK,
        int(lat * 1e7), int(lon * 1e7), math.nan, 0, 0, 0, 0, 0, 0, 0, 0)
    client.send(nan_alt)
    client.send(pm.position_target_global_int(1, 1, lat, lon, 5000.0))
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    assert ap.target == good and ap.guided.setpoints_accepted == accepted
    assert ap.guided.setpoints_refused >= 5
    m0 = client.wait("GLOBAL_POSITION_INT")
    m1 = client.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > m0.time_boot_ms + 2000)
    assert m1.relative_alt > 40000 and (m1.lat, m1.lon) != (m0.lat, m0.lon)
    assert ap.mode_name == "GUIDED" and ap.armed


def test_area_limits_setpoints() -> None:
    v, _ = make_vehicle()
    try:
        sw = offset(v, -1000.0, -1000.0)
        v2, _ = make_vehicle(area=f"{sw[0]},{sw[1]},2000,2000")
        try:
            fence = v2.autopilot.fence
            assert fence.check(*offset(v, 500.0, 500.0), 100.0) == ""
            assert "area" in fence.check(*offset(v, 1500.0, 0.0), 100.0)
        finally:
            v2.stop()
    finally:
        v.stop()


@pytest.mark.slow
def test_reposition_flies_there(client: GroundStation, vehicle: Vehicle) -> None:
    fly(client, vehicle, 50.0)
    lat, lon = offset(vehicle, -1500.0, 500.0)
    # MAVSDK 4 sends frame 0 (GLOBAL, AMSL altitude) with x/y in 1e7 degrees
    msg = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                        -1, 1, 0, math.nan, int(lat * 1e7), int(lon * 1e7), 684.0)
    assert client.command_int(msg) == 0
    assert client.command_int(msg) == 0  # repeats are harmless
    client.wait("GLOBAL_POSITION_INT", lambda m: dist_m(vehicle, m, lat, lon) < 300
                and abs(m.relative_alt - 100000) < 2000, timeout_s=6)


def test_plane_ignores_a_global_setpoints_position_and_takes_guided_points(
        client: GroundStation, vehicle: Vehicle) -> None:
    """The ArduPlane rules a companion computer meets, over MAVLink: the position of
    SET_POSITION_TARGET_GLOBAL_INT is ignored (altitude taken), DO_REPOSITION as COMMAND_LONG
    is UNSUPPORTED, a MISSION_ITEM_INT with current = 2 sets the guided point (MISSION_ACK
    ACCEPTED), and it stays in GUIDED with no setpoints at all."""
    fly(client, vehicle, 50.0)
    ap = vehicle.autopilot
    hold = ap.target
    lat, lon = offset(vehicle, 2000.0, 1000.0)
    client.send(pm.position_target_global_int(1, 1, lat, lon, 90.0))
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    assert ap.target[:2] == hold[:2] and ap.target[2] == 90.0
    assert ap.guided.altitude_only_setpoints == 1
    assert client.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, 684.0) == (
        M.MAV_RESULT_UNSUPPORTED)
    item = M.MAVLink_mission_item_int_message(
        1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0,
        math.nan, int(lat * 1e7), int(lon * 1e7), 80.0, M.MAV_MISSION_TYPE_MISSION)
    client.send(item)
    assert client.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    n, e = ap.geo.to_ne(lat, lon)
    assert ap.target == pytest.approx((n, e, 80.0), abs=0.05)
    m0 = client.wait("GLOBAL_POSITION_INT")
    client.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > m0.time_boot_ms + 30_000,
                timeout_s=10)
    assert ap.mode_name == "GUIDED" and dist_m(vehicle, client.wait(
        "GLOBAL_POSITION_INT"), lat, lon) < dist_m(vehicle, m0, lat, lon) - 500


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


def test_rtl_and_modes_via_set_mode(client: GroundStation, vehicle: Vehicle) -> None:
    fly(client, vehicle, 50.0)
    ap = vehicle.autopilot
    assert client.command(M.MAV_CMD_DO_SET_MODE, 1, 12) == 0
    client.wait("HEARTBEAT", lambda m: m.custom_mode == 12)
    client.send(M.MAVLink_set_mode_message(1, 1, 11))
    client.wait("HEARTBEAT", lambda m: m.custom_mode == 11)
    assert client.command(M.MAV_CMD_DO_SET_MODE, 1, pm.mode_number("AUTOTUNE", "plane")) == (
        M.MAV_RESULT_FAILED)
    # RTL climbs to RTL_ALTITUDE and circles home
    client.wait("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt - 100000) < 2000
                and dist_m(vehicle, m, ap.home_lat, ap.home_lon) < 400, timeout_s=8)
    # disarming in flight is refused
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED
    assert ap.armed


@pytest.mark.slow
def test_lockstep_holds_clock_until_next_setpoint() -> None:
    v, clock = make_vehicle(lockstep=True, frame="copter", max_hold_wall_s=30.0)
    c = gcs(v.ports["serial1"], compid=191)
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
    c = gcs(v.ports["serial0"])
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
    c = gcs(v.ports["serial0"])
    try:
        fly(c, v, 30.0)
    finally:
        c.close()
        v.stop()
    assert len(poses) == v.physics_steps > 50
    dts = {round(b.t_s - a.t_s, 6) for a, b in zip(poses, poses[1:], strict=False)}
    assert dts == {0.1}
    assert poses[-1].airborne and poses[-1].rel_alt_m > 29 and poses[-1].sysid == 1
