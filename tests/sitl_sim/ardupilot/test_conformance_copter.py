"""Conformance, copter: the bundled simulator and ArduCopter 4.6.2 answer a ground station and
a companion computer alike (each test body runs against both backends; ``conformance.py``).

One copter per backend serves the module: it is started once, its boot answers recorded,
and the first test that needs it in the air takes it off; the others find it flying.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from conformance import COMPARED, Backend, backend_params, dist_m, offset, record, running
from conformance_checks import (
    check_autopilot_version,
    check_battery_status,
    check_home_position,
    check_interval_request,
    check_mission_current,
    check_parameters,
    check_plans_round_trip,
    check_routing,
)

from protocol import mavlink as pm
from protocol.mavlink import mavlink2

M = mavlink2
GUIDED = pm.mode_number("GUIDED", "copter")


@pytest.fixture(scope="module", params=backend_params(pytest.mark.slow))
def copter(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
           ) -> Iterator[Backend]:
    yield from running(request.param, "copter", tmp_path_factory.mktemp("copter"))


# ------------------------------------------------------------------------ on the ground


def test_arming_is_refused_until_the_copter_has_a_position(copter: Backend) -> None:
    """In GUIDED right after boot, and again a few sim seconds later: FAILED, with the
    reasons as "Arm: ..." STATUSTEXTs (the texts are recorded: ArduCopter's own checks are
    many, the simulator says "Arm: Need Position Estimate"); in LAND: "Arm: LAND mode not
    armable"."""
    assert copter.boot["guided_at_boot"] == M.MAV_RESULT_ACCEPTED
    assert copter.boot["arm"] == M.MAV_RESULT_FAILED and copter.boot["arm_texts"]
    again, texts = copter.boot["arm_again"]
    assert again == M.MAV_RESULT_FAILED and [t for t in texts if t.startswith("Arm: ")]
    copter.airborne_guided()
    result, texts = copter.ground["arm_in_land"]
    assert result == M.MAV_RESULT_FAILED and "Arm: LAND mode not armable" in texts


def test_streams_a_link_gets_unasked(copter: Backend) -> None:
    """A stock ArduCopter sends nothing but HEARTBEAT on SERIAL0 and SERIAL1 until asked."""
    for link in ("serial0", "serial1"):
        got = copter.boot["unasked"][link]
        assert got.get("HEARTBEAT", 0.0) >= 0.8
        assert {t: got[t] for t in COMPARED if got.get(t)} == {}, link


def test_set_message_interval_is_per_link(copter: Backend) -> None:
    check_interval_request(copter, default_hz=0.0)


def test_heartbeat_and_statustext_of_the_companion_reach_serial0(copter: Backend) -> None:
    check_routing(copter)


def test_parameters_a_ground_station_reads(copter: Backend) -> None:
    check_parameters(copter, {
        "WPNAV_SPEED": (1000.0, M.MAV_PARAM_TYPE_REAL32),
        "WPNAV_RADIUS": (200.0, M.MAV_PARAM_TYPE_REAL32),
        "WPNAV_ACCEL": (250.0, M.MAV_PARAM_TYPE_REAL32),
        "RTL_ALT": (1500.0, M.MAV_PARAM_TYPE_INT32),
        "SR1_POSITION": (0.0, M.MAV_PARAM_TYPE_INT16),
    })


def test_autopilot_version(copter: Backend) -> None:
    check_autopilot_version(copter)


def test_home_position(copter: Backend) -> None:
    check_home_position(copter)


def test_battery_status(copter: Backend) -> None:
    check_battery_status(copter)


def test_mission_fence_and_rally_round_trips(copter: Backend) -> None:
    check_plans_round_trip(copter)


def test_mission_current(copter: Backend) -> None:
    check_mission_current(copter)


# ------------------------------------------------------------------------ in the air


def _fly_to(copter: Backend, lat: float, lon: float, alt: float, send: object | None,
            within_m: float, sim_s: float) -> float:
    """Sim seconds until the copter is within ``within_m`` (and 1 m of ``alt``), sending
    ``send`` (a setpoint) twice a sim second meanwhile; AssertionError after ``sim_s``."""
    t0 = copter.now_s()
    while copter.now_s() - t0 < sim_s:
        if send is not None:
            copter.g1.send(send)
        for m in copter.watch(0.5):
            if dist_m(lat, lon, m.lat * 1e-7, m.lon * 1e-7) < within_m and \
                    abs(m.relative_alt / 1000.0 - alt) < 1.0:
                return m.time_boot_ms / 1000.0 - t0
    raise AssertionError(f"not within {within_m} m of the point in {sim_s} s")


def test_global_setpoints_fly_and_hold_with_no_guided_timeout(copter: Backend) -> None:
    """SET_POSITION_TARGET_GLOBAL_INT (position only) 150 m north at 30 m from the companion:
    the copter flies there at about WPNAV_SPEED; once the setpoints stop, it holds the
    point for 30 s of sim time and stays in GUIDED (no timeout)."""
    copter.airborne_guided()
    lat0, lon0, _ = copter.position()
    lat, lon = offset(lat0, lon0, 150.0, 0.0)
    sp = pm.position_target_global_int(copter.sysid, 1, lat, lon, 30.0)
    took = _fly_to(copter, lat, lon, 30.0, sp, 1.0, 60.0)
    modes: set[int] = set()
    held = copter.watch(30.0, lambda link, m: modes.add(m.custom_mode) if (
        link == "serial0" and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
        else None)
    drift = max(dist_m(lat, lon, m.lat * 1e-7, m.lon * 1e-7) for m in held)
    assert drift < 1.5, drift
    assert modes == {GUIDED}
    record(copter, "setpoints", {"150m_in_s": round(took, 1), "hold_drift_m": round(drift, 2),
                                 "modes": sorted(modes)})
    assert 15.0 < took < 40.0, took  # 150 m at 10 m/s, with the acceleration


def test_do_change_speed_limits_and_result(copter: Backend) -> None:
    """In GUIDED: a positive horizontal speed ACCEPTED (50 m/s too: no clamp) and flown;
    0 or below FAILED; climb and descent speeds ACCEPTED; in LOITER FAILED; no text."""
    copter.airborne_guided()
    here = copter.position()
    copter.g1.send(pm.position_target_global_int(copter.sysid, 1, *here))  # holding here
    copter.watch(2.0)
    ok, failed = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED
    cases = {(1, 50.0): ok, (0, 8.0): ok, (1, 0.0): failed, (1, -1.0): failed,
             (2, 2.0): ok, (3, 1.0): ok, (1, 5.0): ok}
    got = {}
    said: list[str] = []
    for (kind, v), _want in cases.items():
        got[(kind, v)], texts = copter.texts_during(
            copter.g1, lambda k=kind, v=v: copter.command(M.MAV_CMD_DO_CHANGE_SPEED, k, v, -1),
            0.2)
        said += texts
    assert got == cases
    lat0, lon0, alt0 = copter.position()
    lat, lon = offset(lat0, lon0, 0.0, 120.0)
    sp = pm.position_target_global_int(copter.sysid, 1, lat, lon, alt0)
    copter.g1.send(sp)
    gpis = copter.watch(16.0)[-50:]  # from the sixth second on, 5 s: cruising at 5 m/s
    speed = sum(math.hypot(m.vx, m.vy) / 100.0 for m in gpis) / len(gpis)
    assert abs(speed - 5.0) < 0.75, speed
    _fly_to(copter, lat, lon, alt0, sp, 1.0, 40.0)
    copter.set_mode("LOITER")
    loiter = copter.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 5.0, -1)
    assert loiter == failed
    copter.set_mode("GUIDED")
    assert copter.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 10.0, -1) == ok
    record(copter, "change_speed", {"results": {f"{k}:{v:g}": r for (k, v), r in got.items()},
                                    "loiter": loiter, "flown_at_5_mps": round(speed, 2),
                                    "texts": [t for t in said if "peed" in t]})
    assert not [t for t in said if "peed" in t]


def test_do_reposition(copter: Backend) -> None:
    """DO_REPOSITION (COMMAND_INT) in GUIDED without the CHANGE_MODE flag: ACCEPTED, and the
    copter goes there; in LOITER without the flag DENIED (the mode stays), with it ACCEPTED
    and GUIDED."""
    copter.airborne_guided()
    lat0, lon0, alt0 = copter.position()
    lat, lon = offset(lat0, lon0, -80.0, 0.0)
    msg = pm.do_reposition(copter.sysid, 1, lat, lon, alt0, change_mode=False)
    assert copter.command_int(msg) == M.MAV_RESULT_ACCEPTED
    took = _fly_to(copter, lat, lon, alt0, None, 1.5, 40.0)
    copter.set_mode("LOITER")
    denied = copter.command_int(msg)
    copter.watch(1.0)
    assert denied == M.MAV_RESULT_DENIED and copter.mode_name == "LOITER"
    msg = pm.do_reposition(copter.sysid, 1, lat0, lon0, alt0, change_mode=True)
    assert copter.command_int(msg) == M.MAV_RESULT_ACCEPTED
    copter.watch(1.0)
    assert copter.mode_name == "GUIDED"
    record(copter, "do_reposition", {"80m_in_s": round(took, 1), "loiter_no_flag": denied})


def _leg_speed(copter: Backend, east_m: float, sim_s: float) -> float:
    """Setpoints ``east_m`` east, twice a sim second for ``sim_s``; the mean ground speed
    over the last 3 s (m/s)."""
    lat0, lon0, alt0 = copter.position()
    sp = pm.position_target_global_int(copter.sysid, 1, *offset(lat0, lon0, 0.0, east_m),
                                       alt0)
    gpis = []
    for _ in range(int(sim_s * 2)):
        copter.g1.send(sp)
        gpis += copter.watch(0.5)
    last = gpis[-30:]
    return sum(math.hypot(m.vx, m.vy) / 100.0 for m in last) / len(last)


def test_a_speed_given_before_the_first_setpoint_is_lost(copter: Backend) -> None:
    """Just in GUIDED (from LOITER), DO_CHANGE_SPEED 4 m/s is ACCEPTED, but the first
    setpoint starts the waypoint controller at WPNAV_SPEED (10 m/s); given while flying
    setpoints, it is flown."""
    copter.airborne_guided()
    copter.set_mode("LOITER")
    copter.set_mode("GUIDED")
    assert copter.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0, -1) == M.MAV_RESULT_ACCEPTED
    first = _leg_speed(copter, 200.0, 10.0)
    assert copter.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0, -1) == M.MAV_RESULT_ACCEPTED
    then = _leg_speed(copter, -200.0, 10.0)
    assert copter.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 10.0, -1) == M.MAV_RESULT_ACCEPTED
    record(copter, "speed_before_first_setpoint", {"first_leg_mps": round(first, 2),
                                                   "after_speed_4_mps": round(then, 2)})
    assert abs(first - 10.0) < 1.0 and abs(then - 4.0) < 0.5, (first, then)
