"""The vehicle's flight core stepped by hand: no sockets, no clock, explicit ``dt_s``.

:class:`~sitl_sim.vehicle.autopilot.Autopilot` over :mod:`~sitl_sim.vehicle.physics`:
the plane's turn rate and loiter circle, the copter's speed and acceleration limits, the
"reached" rule (WP_RADIUS or the finish line), takeoff, no position-target timeout, and
the lockstep hold/release requests it returns; its guided part
(:class:`~sitl_sim.vehicle.guided.GuidedTargets`): which guided points each frame takes,
what a repeat changes, DO_REPOSITION's loiter radius.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from protocol import mavlink as pm
from protocol.config import load
from protocol.mavlink import mavlink2
from sitl_sim.vehicle.autopilot import Autopilot
from sitl_sim.vehicle.config import G_MPS2, VehicleConfig
from sitl_sim.vehicle.events import Events, Signal, Text
from sitl_sim.vehicle.frame import LocalFrame
from sitl_sim.vehicle.params import vehicle_params

M = mavlink2
DT_S = 0.1


def make_autopilot(**over: Any) -> Autopilot:
    """An autopilot on the ground with its GPS fix (no warm-up)."""
    cfg = load(VehicleConfig, None, {"gps_warmup_s": 0.0, **over})
    ap = Autopilot(cfg, vehicle_params(cfg), LocalFrame(*cfg.home[:3], cfg.origin))
    assert Signal.HOME_SET in ap.supervise(0.0)
    return ap


def texts(events: Events) -> list[str]:
    return [e.text for e in events if isinstance(e, Text)]


def take_off(ap: Autopilot, alt_m: float) -> list[Events]:
    """GUIDED, arm, take off and climb until the takeoff is complete; the steps' events."""
    for result, _ in (ap.set_mode(ap.modes["GUIDED"]), ap.arm(1, 0), ap.takeoff(alt_m)):
        assert result == M.MAV_RESULT_ACCEPTED
    steps = []
    while ap.phase == "takeoff":
        steps.append(ap.step(DT_S))
        assert len(steps) < 10_000
    return steps


def setpoint(ap: Autopilot, north_m: float, east_m: float, alt_m: float,
             t_s: float = 0.0) -> Events:
    """A companion SET_POSITION_TARGET_GLOBAL_INT at ``north_m``/``east_m`` from home."""
    lat, lon = ap.geo.exact_latlon(north_m, east_m)
    return ap.guided.setpoint(lat, lon, alt_m, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                              pm.POSITION_ONLY_TYPE_MASK, t_s)


def goto(ap: Autopilot, north_m: float, east_m: float, alt_m: float,
         t_s: float = 0.0) -> Events:
    """A guided point the way each frame takes one: DO_REPOSITION for a plane (its global
    setpoints change only the altitude), SET_POSITION_TARGET_GLOBAL_INT for a copter."""
    if ap.kind == "copter":
        return setpoint(ap, north_m, east_m, alt_m, t_s)
    lat, lon = ap.geo.exact_latlon(north_m, east_m)
    result, ev = ap.guided.reposition((-1, 0, 0, math.nan, lat * 1e7, lon * 1e7, alt_m),
                                      M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert result == M.MAV_RESULT_ACCEPTED, texts(ev)
    return ev


def fly_until_reached(ap: Autopilot, max_steps: int = 20_000) -> tuple[int, Events]:
    """Step until a step returns REACHED: (steps taken, that step's events)."""
    for k in range(1, max_steps + 1):
        ev = ap.step(DT_S)
        if Signal.REACHED in ev:
            return k, ev
    raise AssertionError("the target was never reached")


# ------------------------------------------------------------------------ takeoff


def test_plane_takeoff_climbs_straight_out_then_circles_a_point_ahead() -> None:
    ap = make_autopilot()
    hdg = math.radians(ap.cfg.home[3])
    steps = take_off(ap, 60.0)
    s = ap.state
    assert texts(steps[-1]) == ["Takeoff complete"]
    assert sum(len(texts(e)) for e in steps) == 1
    assert s.alt_rel_m >= 60.0 - 0.5 and ap.airborne and ap.phase == "air"
    assert s.yaw_rad == pytest.approx(hdg)  # straight out along the runway heading
    # climbing at most climb_rate_mps: 60 m took >= 12 s
    assert len(steps) * DT_S >= 60.0 / ap.cfg.climb_rate_mps - DT_S
    # then it circles a point one loiter radius ahead of where it was at the start of the
    # step that completed the takeoff (it flew 40 m/s x 0.1 s towards it since)
    assert ap.target_source == "takeoff" and ap.target is not None
    tn, te, talt = ap.target
    r = ap.params["WP_LOITER_RAD"]
    assert math.hypot(tn - s.n_m, te - s.e_m) == pytest.approx(r - 40.0 * DT_S, abs=0.01)
    assert math.atan2(te - s.e_m, tn - s.n_m) % (2 * math.pi) == pytest.approx(hdg)
    assert talt == 60.0


def test_copter_takeoff_completes_at_its_altitude() -> None:
    ap = make_autopilot(frame="copter")
    steps = take_off(ap, 20.0)
    assert texts(steps[-1]) == ["Takeoff complete"]
    assert 20.0 - 0.2 <= ap.state.alt_rel_m <= 20.0
    # climbing at most copter_climb_mps
    assert len(steps) * DT_S >= 20.0 / ap.cfg.copter_climb_mps - DT_S


# ------------------------------------------------------------------------ plane


def test_plane_turns_at_g_tan_bank_over_v() -> None:
    ap = make_autopilot(airspeed_mps=40.0, max_bank_deg=45.0)
    take_off(ap, 60.0)
    s = ap.state
    # a point far behind: a full-rate turn, banked at the limit, at constant airspeed
    behind = (s.n_m - 3000 * math.cos(s.yaw_rad), s.e_m - 3000 * math.sin(s.yaw_rad))
    goto(ap, *behind, 60.0)
    w_max = G_MPS2 * math.tan(math.radians(45.0)) / 40.0
    rates, banks, yaws = [], [], []
    for _ in range(50):
        ap.step(DT_S)
        rates.append(abs(s.yaw_rate_rps))
        banks.append(abs(s.roll_rad))
        yaws.append(s.yaw_rad)
        assert math.hypot(math.hypot(s.vn_mps, s.ve_mps), s.vz_up_mps) == pytest.approx(40.0)
    assert rates[:40] == pytest.approx([w_max] * 40, rel=1e-12)
    assert banks[:40] == pytest.approx([math.radians(45.0)] * 40, rel=1e-12)
    # the turn circle's radius is V / w
    assert 40.0 / max(rates) == pytest.approx(40.0**2 / (G_MPS2 * math.tan(math.radians(45))))


@pytest.mark.parametrize("radius_m", [250.0, 600.0])
def test_plane_loiters_at_its_loiter_radius(radius_m: float) -> None:
    ap = make_autopilot(loiter_radius_m=radius_m)
    take_off(ap, 60.0)
    s = ap.state
    result, _ = ap.set_mode(ap.modes["LOITER"])
    assert result == M.MAV_RESULT_ACCEPTED and ap.target is not None
    cn, ce, _ = ap.target
    for _ in range(3000):  # settle onto the circle
        ap.step(DT_S)
    radii = []
    for _ in range(1000):
        ap.step(DT_S)
        radii.append(math.hypot(s.n_m - cn, s.e_m - ce))
        assert abs(s.roll_rad) <= math.radians(ap.params["ROLL_LIMIT_DEG"]) + 1e-9
    # within 1 % (the discrete guidance settles a little outside the circle)
    assert min(radii) > 0.99 * radius_m and max(radii) < 1.01 * radius_m


def test_plane_reaches_a_point_ahead_within_wp_radius() -> None:
    ap = make_autopilot(wp_radius_m=5.0)
    take_off(ap, 60.0)
    s = ap.state
    tgt = (s.n_m + 2000 * math.cos(s.yaw_rad), s.e_m + 2000 * math.sin(s.yaw_rad))
    goto(ap, *tgt, 60.0)
    steps, ev = fly_until_reached(ap)
    assert math.hypot(s.n_m - tgt[0], s.e_m - tgt[1]) <= 5.0
    assert steps * DT_S == pytest.approx(2000 / 40.0, abs=0.2)
    assert ap.target_reached and Signal.HOLD not in ev  # no lockstep here
    # reached once; then it circles the point at the loiter radius, in GUIDED
    assert not any(Signal.REACHED in ap.step(DT_S) for _ in range(2000))
    assert ap.mode_name == "GUIDED"
    d = math.hypot(s.n_m - tgt[0], s.e_m - tgt[1])
    assert abs(d - ap.params["WP_LOITER_RAD"]) < 0.05 * ap.params["WP_LOITER_RAD"]


def test_reposition_param3_sets_the_plane_loiter_radius_until_the_mode_changes() -> None:
    """DO_REPOSITION's param3 > 0: the plane circles its point at that radius (ArduPlane);
    any mode change brings WP_LOITER_RAD back; a copter has no loiter radius."""
    ap = make_autopilot(loiter_radius_m=250.0)
    take_off(ap, 60.0)
    s = ap.state
    tgt = (s.n_m + 1500.0 * math.cos(s.yaw_rad), s.e_m + 1500.0 * math.sin(s.yaw_rad))
    lat, lon = ap.geo.exact_latlon(*tgt)
    result, _ = ap.guided.reposition((-1, 0, 400.0, math.nan, lat * 1e7, lon * 1e7, 60.0),
                                     M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert result == M.MAV_RESULT_ACCEPTED and ap.guided.loiter_radius_m == 400.0
    fly_until_reached(ap)
    for _ in range(3000):  # settle onto the circle
        ap.step(DT_S)
    d = math.hypot(s.n_m - tgt[0], s.e_m - tgt[1])
    assert abs(d - 400.0) < 0.02 * 400.0
    ap.set_mode(ap.modes["LOITER"])
    assert ap.guided.loiter_radius_m == 0.0
    ap.set_mode(ap.modes["GUIDED"])
    for _ in range(3000):  # GUIDED again: round the point it holds at WP_LOITER_RAD
        ap.step(DT_S)
    cn, ce, _ = ap.target
    assert abs(math.hypot(s.n_m - cn, s.e_m - ce) - 250.0) < 0.02 * 250.0
    cp = make_autopilot(frame="copter")
    take_off(cp, 20.0)
    lat, lon = cp.geo.exact_latlon(50.0, 0.0)
    assert cp.guided.reposition((-1, 0, 400.0, math.nan, lat * 1e7, lon * 1e7, 20.0),
                                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)[0] == M.MAV_RESULT_ACCEPTED
    assert cp.guided.loiter_radius_m == 0.0


def test_plane_reaches_a_point_it_cannot_turn_onto_at_the_finish_line() -> None:
    """A point inside the turn circle: the plane flies straight on past it and counts it
    reached where it crosses the line through the point perpendicular to the leg."""
    ap = make_autopilot(wp_radius_m=5.0)
    take_off(ap, 60.0)
    s = ap.state
    c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
    start = (s.n_m, s.e_m)
    tgt = (s.n_m + 100 * c - 60 * sn, s.e_m + 100 * sn + 60 * c)  # 100 m ahead, 60 m right
    leg = (tgt[0] - start[0], tgt[1] - start[1])

    def past_line() -> float:  # > 0: beyond the finish line
        return (s.n_m - tgt[0]) * leg[0] + (s.e_m - tgt[1]) * leg[1]

    goto(ap, *tgt, 60.0)
    before = past_line()
    for _ in range(100):
        before = past_line()
        if Signal.REACHED in ap.step(DT_S):
            break
    else:
        raise AssertionError("never reached")
    assert before <= 0.0 < past_line()
    assert math.hypot(s.n_m - tgt[0], s.e_m - tgt[1]) > 50.0  # not by WP_RADIUS
    assert s.yaw_rate_rps == 0.0  # straight on all the way


# ------------------------------------------------------------------------ copter


def test_copter_limits_speed_and_acceleration_and_reaches_its_target() -> None:
    ap = make_autopilot(frame="copter", copter_speed_mps=8.0, copter_accel_mps2=3.0,
                        wp_radius_m=2.0)
    take_off(ap, 20.0)
    s = ap.state
    tgt = (s.n_m + 300.0, s.e_m - 200.0)
    goto(ap, *tgt, 30.0)
    speeds, reached_at = [], []
    v_prev = (s.vn_mps, s.ve_mps)
    for k in range(1200):
        d_before = math.hypot(tgt[0] - s.n_m, tgt[1] - s.e_m)
        ev = ap.step(DT_S)
        speeds.append(math.hypot(s.vn_mps, s.ve_mps))
        accel = math.hypot(s.vn_mps - v_prev[0], s.ve_mps - v_prev[1]) / DT_S
        v_prev = (s.vn_mps, s.ve_mps)
        assert accel <= 3.0 + 1e-9
        assert -ap.cfg.copter_descent_mps - 1e-9 <= s.vz_up_mps <= ap.cfg.copter_climb_mps
        if Signal.REACHED in ev:
            reached_at.append(k)
            assert d_before <= 2.0 and abs(s.alt_rel_m - 30.0) < 1.0
    assert max(speeds) <= 8.0 + 1e-9 and max(speeds) > 7.9
    assert len(reached_at) == 1
    # and it stops there
    assert speeds[-1] < 0.01
    assert math.hypot(tgt[0] - s.n_m, tgt[1] - s.e_m) < 0.5
    assert s.alt_rel_m == pytest.approx(30.0, abs=0.01)


def test_copter_rtl_lands_at_home_and_disarms() -> None:
    ap = make_autopilot(frame="copter")
    take_off(ap, 20.0)
    goto(ap, 200.0, 100.0, 20.0)
    fly_until_reached(ap)
    result, _ = ap.set_mode(ap.modes["RTL"])
    assert result == M.MAV_RESULT_ACCEPTED
    said: list[str] = []
    for _ in range(5000):
        said += texts(ap.step(DT_S))
        if not ap.armed:
            break
    assert said[-2:] == ["Landed", "Disarming motors"]
    s = ap.state
    assert math.hypot(s.n_m, s.e_m) < 1.0 and s.alt_rel_m == 0.0 and ap.phase == "ground"


# ------------------------------------------------------------------------ timeouts, lockstep


def test_no_timeout_changes_the_mode_of_a_position_target() -> None:
    """ArduPilot has no position-target timeout: a plane keeps circling its guided point and
    a copter keeps holding, however long no setpoint comes."""
    for frame in ("plane", "copter"):
        ap = make_autopilot(frame=frame)
        take_off(ap, 60.0)
        goto(ap, 800.0, 300.0, 60.0, t_s=100.0)
        for k in range(6000):  # 600 s sim with nothing sent
            ap.step(DT_S)
            assert ap.supervise(100.0 + k * DT_S) == ()
        assert ap.mode_name == "GUIDED"
        d = math.hypot(ap.state.n_m - 800.0, ap.state.e_m - 300.0)
        if frame == "plane":
            assert abs(d - ap.params["WP_LOITER_RAD"]) < 30.0  # on its loiter circle
        else:
            assert d < 1.0  # holding the point


def test_lockstep_holds_at_a_reached_setpoint_and_releases_on_the_next() -> None:
    ap = make_autopilot(frame="copter", lockstep=True)
    take_off(ap, 20.0)
    setpoint(ap, 50.0, 0.0, 20.0)
    _, ev = fly_until_reached(ap)
    assert ev[-2:] == (Signal.REACHED, Signal.HOLD)
    # the same point again changes nothing; a new one releases the hold
    assert Signal.RELEASE not in setpoint(ap, 50.0, 0.0, 20.0, t_s=1.0)
    assert setpoint(ap, 0.0, 0.0, 20.0, t_s=2.0) == (Signal.RELEASE,)
    # a target reached in LOITER (where it is) is no decision point: no hold
    ap.set_mode(ap.modes["LOITER"])
    assert ap.target_source == "loiter"
    _, ev = fly_until_reached(ap)
    assert Signal.HOLD not in ev


def test_copter_setpoints_refused_outside_guided_or_the_fence() -> None:
    ap = make_autopilot(frame="copter", fence_radius_m=1000.0)
    take_off(ap, 60.0)
    assert texts(setpoint(ap, 2000.0, 0.0, 60.0)) == [
        "Setpoint refused: 2.0 km from home > fence"]
    ap.set_mode(ap.modes["LOITER"])
    # outside GUIDED a setpoint is ignored without a word, as on ArduPilot (a message, no ACK)
    assert texts(setpoint(ap, 100.0, 0.0, 60.0)) == []
    assert ap.guided.setpoints_refused == 2 and ap.guided.setpoints_accepted == 0


def test_plane_global_setpoint_changes_only_the_altitude() -> None:
    """ArduPlane's SET_POSITION_TARGET_GLOBAL_INT handler: latitude and longitude ignored,
    the altitude taken (unless its bit is masked); the plane stays on its guided point."""
    ap = make_autopilot()
    take_off(ap, 60.0)
    goto(ap, 1500.0, 0.0, 60.0)
    n0, e0, _ = ap.target
    setpoint(ap, -3000.0, 2000.0, 150.0)
    assert ap.target == (n0, e0, 150.0) and ap.target_source == "reposition"
    assert ap.guided.altitude_only_setpoints == 1 and ap.mode_name == "GUIDED"
    lat, lon = ap.geo.exact_latlon(0.0, 0.0)
    ap.guided.setpoint(lat, lon, 90.0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                       pm.POSITION_ONLY_TYPE_MASK | M.POSITION_TARGET_TYPEMASK_Z_IGNORE, 0.0)
    assert ap.target == (n0, e0, 150.0)


def test_change_speed_answers_as_ardupilot() -> None:
    """Plane: AIRSPEED_MIN <= v <= AIRSPEED_MAX in GUIDED, else FAILED; -2 back to cruise.
    Copter (4.6): any positive speed in GUIDED, FAILED for v <= 0 and in LOITER; climb and
    descent speeds (type 2, 3 and above) ACCEPTED without changing the horizontal speed."""
    ap = make_autopilot(airspeed_min_mps=25.0, airspeed_mps=40.0, airspeed_max_mps=60.0)
    take_off(ap, 60.0)
    ok, failed = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED
    assert [ap.change_speed(0, v, -1)[0] for v in (24.9, 25.0, 60.0, 60.1, -1.0)] == [
        failed, ok, ok, failed, failed]
    assert ap.airspeed_mps() == 60.0 and ap.params["AIRSPEED_CRUISE"] == 40.0
    assert ap.change_speed(0, -2, -1)[0] == ok and ap.airspeed_mps() == 40.0
    ap.change_speed(0, 30.0, -1)
    ap.set_mode(ap.modes["LOITER"])
    assert ap.airspeed_mps() == 40.0  # a mode change ends a commanded speed
    assert ap.change_speed(0, 30.0, -1)[0] == failed
    cp = make_autopilot(frame="copter")
    take_off(cp, 20.0)
    assert cp.change_speed(1, 35.0, -1)[0] == ok and cp.copter_speed_mps() == 35.0
    assert cp.change_speed(1, 0.0, -1)[0] == failed
    assert [cp.change_speed(t, 2.0, -1)[0] for t in (2, 3, 4)] == [ok, ok, ok]
    assert cp.copter_speed_mps() == 35.0
    cp.set_mode(cp.modes["LOITER"])
    assert cp.change_speed(1, 5.0, -1)[0] == failed


def test_a_copter_speed_lasts_while_it_flies_waypoints_only() -> None:
    """ArduCopter's GUIDED starts its waypoint controller at WPNAV_SPEED: a speed given
    during the takeoff (or a hold) is lost at the first setpoint after it; one given while
    flying setpoints lasts from leg to leg."""
    cp = make_autopilot(frame="copter")
    for result, _ in (cp.set_mode(cp.modes["GUIDED"]), cp.arm(1, 0), cp.takeoff(20.0)):
        assert result == M.MAV_RESULT_ACCEPTED
    cp.step(DT_S)
    assert cp.change_speed(1, 4.0, -1)[0] == M.MAV_RESULT_ACCEPTED  # during the takeoff
    while cp.phase == "takeoff":
        cp.step(DT_S)
    setpoint(cp, 100.0, 0.0, 20.0)
    assert cp.copter_speed_mps() == 10.0  # WPNAV_SPEED again
    assert cp.change_speed(1, 4.0, -1)[0] == M.MAV_RESULT_ACCEPTED
    setpoint(cp, 200.0, 0.0, 20.0)
    assert cp.copter_speed_mps() == 4.0


def test_a_fly_to_here_item_sets_the_point_in_guided_only() -> None:
    ap = make_autopilot()
    take_off(ap, 60.0)
    lat, lon = ap.geo.exact_latlon(1000.0, 0.0)
    frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert ap.guided.mission_item(lat, lon, 80.0, frame)[0] == M.MAV_MISSION_ACCEPTED
    assert ap.target_source == "reposition" and ap.target[2] == 80.0
    assert ap.guided.mission_item(lat, lon, 80.0, M.MAV_FRAME_BODY_NED)[0] == (
        M.MAV_MISSION_UNSUPPORTED_FRAME)
    ap.set_mode(ap.modes["LOITER"])
    assert ap.guided.mission_item(lat, lon, 80.0, frame)[0] == M.MAV_MISSION_ERROR


def test_a_repeated_reposition_changes_nothing() -> None:
    """The same guided point again (an ACK retry) starts no new leg and releases no
    lockstep hold; a new point does both."""
    ap = make_autopilot(lockstep=True)
    take_off(ap, 60.0)
    goto(ap, 1500.0, 0.0, 60.0)
    _, ev = fly_until_reached(ap)
    assert Signal.HOLD in ev and ap.target_reached
    assert Signal.RELEASE not in goto(ap, 1500.0, 0.0, 60.0)
    assert ap.target_reached
    assert Signal.RELEASE in goto(ap, 2500.0, 0.0, 60.0) and not ap.target_reached
