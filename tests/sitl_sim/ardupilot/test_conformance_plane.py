"""Conformance, plane: the bundled simulator and ArduPlane 4.6.2 answer a ground station and a
companion computer alike (each test body runs against both backends; ``conformance.py``).

One plane per backend serves the module: it is started once, its boot answers recorded,
and the first test that needs it in the air takes it off; the others find it flying.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest
from conformance import (
    COMPARED,
    Backend,
    backend_params,
    dist_m,
    offset,
    record,
    running,
)
from conformance_checks import (
    check_autopilot_version,
    check_battery_status,
    check_fence_announcement,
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
WP_LOITER_RAD = 80.0


@pytest.fixture(scope="module", params=backend_params(pytest.mark.slow))
def plane(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
          ) -> Iterator[Backend]:
    yield from running(request.param, "plane", tmp_path_factory.mktemp("plane"))


# ------------------------------------------------------------------------ on the ground


def test_arming_is_refused_until_the_plane_is_ready(plane: Backend) -> None:
    """Right after boot: FAILED, with the reasons as "Arm: ..." STATUSTEXTs; arming in RTL:
    FAILED, "Arm: RTL mode not armable"."""
    assert plane.boot["arm"] == M.MAV_RESULT_FAILED
    assert plane.boot["arm_texts"], "no Arm: reason said"
    plane.airborne_guided()
    result, texts = plane.ground["arm_in_rtl"]
    assert result == M.MAV_RESULT_FAILED
    assert "Arm: RTL mode not armable" in texts


def test_streams_a_link_gets_unasked(plane: Backend) -> None:
    """A stock ArduPlane streams 1 Hz of every group on SERIAL0 and on SERIAL1."""
    for link in ("serial0", "serial1"):
        got = plane.boot["unasked"][link]
        for mtype in COMPARED:
            assert 0.6 <= got.get(mtype, 0.0) <= 1.5, (link, mtype, got.get(mtype))


def test_set_message_interval_is_per_link(plane: Backend) -> None:
    check_interval_request(plane, default_hz=1.0)


def test_heartbeat_and_statustext_of_the_companion_reach_serial0(plane: Backend) -> None:
    check_routing(plane)


def test_parameters_a_ground_station_reads(plane: Backend) -> None:
    check_parameters(plane, {
        "AIRSPEED_CRUISE": (22.0, M.MAV_PARAM_TYPE_REAL32),
        "AIRSPEED_MIN": (10.0, M.MAV_PARAM_TYPE_INT16),
        "AIRSPEED_MAX": (30.0, M.MAV_PARAM_TYPE_INT16),
        "WP_LOITER_RAD": (WP_LOITER_RAD, M.MAV_PARAM_TYPE_INT16),
        "TKOFF_ALT": (50.0, M.MAV_PARAM_TYPE_INT16),
        "WP_RADIUS": (50.0, None),
        "SR1_POSITION": (1.0, M.MAV_PARAM_TYPE_INT16),
    })


def test_autopilot_version(plane: Backend) -> None:
    check_autopilot_version(plane)


def test_home_position(plane: Backend) -> None:
    check_home_position(plane)


def test_battery_status(plane: Backend) -> None:
    check_battery_status(plane)


def test_mission_fence_and_rally_round_trips(plane: Backend) -> None:
    check_plans_round_trip(plane)


def test_mission_current(plane: Backend) -> None:
    check_mission_current(plane)


def test_a_fence_write_is_announced_to_the_companion(plane: Backend) -> None:
    check_fence_announcement(plane)


# ------------------------------------------------------------------------ in the air


def _loiter_distances(plane: Backend, lat: float, lon: float, sim_s: float) -> list[float]:
    return [dist_m(lat, lon, m.lat * 1e-7, m.lon * 1e-7) for m in plane.watch(sim_s)]


def _loiter_here(plane: Backend) -> tuple[float, float, float]:
    """DO_REPOSITION to where the plane is, and once it circles there (a whole circle, 25 s
    of sim time, within 1.5 WP_LOITER_RAD): that point."""
    lat, lon, alt = plane.position()
    r = plane.command_int(pm.do_reposition(plane.sysid, 1, lat, lon, round(alt),
                                           change_mode=False))
    assert r == M.MAV_RESULT_ACCEPTED
    for _ in range(6):
        d = _loiter_distances(plane, lat, lon, 25.0)
        if max(d) < 1.5 * WP_LOITER_RAD:
            return lat, lon, round(alt)
    raise AssertionError("the plane does not circle the point")


def test_global_setpoint_changes_only_the_altitude(plane: Backend) -> None:
    """Circling a point, SET_POSITION_TARGET_GLOBAL_INT 1 km away and 30 m higher from the
    companion, once a sim second for 30 s: the plane climbs to the new altitude and keeps
    circling its point; nothing is ACKed and the mode stays GUIDED."""
    plane.airborne_guided()
    lat0, lon0, alt0 = _loiter_here(plane)
    target = offset(lat0, lon0, 1000.0, 0.0)
    new_alt = alt0 + 30.0
    plane.g1.acks.clear()
    sp = pm.position_target_global_int(plane.sysid, 1, *target, new_alt)
    seen: list[Any] = []
    for _ in range(30):
        plane.g1.send(sp)
        seen += plane.watch(1.0)
    lat1, lon1, alt1 = plane.position()
    assert abs(alt1 - new_alt) < 5.0, (alt0, alt1)
    far = max(dist_m(lat0, lon0, m.lat * 1e-7, m.lon * 1e-7) for m in seen)
    assert far < 1.6 * WP_LOITER_RAD, far  # flying there would be 660 m
    assert dist_m(*target, lat1, lon1) > 1000.0 - 1.6 * WP_LOITER_RAD
    assert plane.g1.acks == [] and plane.mode_name == "GUIDED"
    record(plane, "global_setpoint", {"alt_from_to": [alt0, round(alt1, 1)],
                                      "farthest_from_circle_centre_m": round(far, 1),
                                      "acks": list(plane.g1.acks)})


def test_do_reposition_flies_there_and_loiters_at_wp_loiter_rad(plane: Backend) -> None:
    """DO_REPOSITION (COMMAND_INT, in GUIDED, no CHANGE_MODE flag) 600 m east at 80 m:
    ACCEPTED; the plane flies there and circles it at about WP_LOITER_RAD (80 m)."""
    plane.airborne_guided()
    lat0, lon0, _ = plane.position()
    lat, lon = offset(lat0, lon0, 0.0, 600.0)
    r = plane.command_int(pm.do_reposition(plane.sysid, 1, lat, lon, 80.0, change_mode=False))
    assert r == M.MAV_RESULT_ACCEPTED
    d = _loiter_distances(plane, lat, lon, 60.0)
    assert min(d) < 1.6 * WP_LOITER_RAD, min(d)
    circle = _loiter_distances(plane, lat, lon, 40.0)
    mean = sum(circle) / len(circle)
    record(plane, "do_reposition", {"ack": r, "closest_m": round(min(d), 1),
                                    "circle_m": [round(min(circle), 1), round(mean, 1),
                                                 round(max(circle), 1)],
                                    "alt_m": round(plane.position()[2], 1)})
    assert 0.8 * WP_LOITER_RAD <= mean <= 1.4 * WP_LOITER_RAD, mean
    assert max(circle) - min(circle) < 0.4 * WP_LOITER_RAD, (min(circle), max(circle))
    assert abs(plane.position()[2] - 80.0) < 5.0


def test_do_reposition_outside_guided(plane: Backend) -> None:
    """In LOITER: without the CHANGE_MODE flag FAILED (the mode stays); with it ACCEPTED
    and the plane is in GUIDED; as COMMAND_LONG UNSUPPORTED."""
    plane.airborne_guided()
    lat0, lon0, alt0 = plane.position()
    plane.set_mode("LOITER")
    lat, lon = offset(lat0, lon0, 300.0, 0.0)
    msg = pm.do_reposition(plane.sysid, 1, lat, lon, alt0, change_mode=False)
    assert plane.command_int(msg) == M.MAV_RESULT_FAILED
    plane.watch(1.0)
    assert plane.mode_name == "LOITER"
    msg = pm.do_reposition(plane.sysid, 1, lat, lon, alt0, change_mode=True)
    assert plane.command_int(msg) == M.MAV_RESULT_ACCEPTED
    plane.watch(1.0)
    assert plane.mode_name == "GUIDED"
    assert plane.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon,
                         alt0) == M.MAV_RESULT_UNSUPPORTED


def test_no_guided_timeout(plane: Backend) -> None:
    """Circling a DO_REPOSITION point, nothing sent for 60 s of sim time: the plane stays in
    GUIDED, circling at the point's altitude (ArduPlane has no GUIDED timeout)."""
    plane.airborne_guided()
    _, _, alt0 = _loiter_here(plane)
    modes: set[int] = set()
    gpis = plane.watch(60.0, lambda link, m: modes.add(m.custom_mode) if (
        link == "serial0" and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
        else None)
    drift = max(abs(m.relative_alt / 1000.0 - alt0) for m in gpis)
    record(plane, "no_guided_timeout", {"modes": sorted(modes), "alt_drift_m": round(drift, 1)})
    assert modes == {pm.mode_number("GUIDED", "plane")}
    assert drift < 8.0


def test_do_change_speed_limits_and_result(plane: Backend) -> None:
    """In GUIDED: an airspeed within AIRSPEED_MIN..MAX (10..30, ends included) ACCEPTED,
    said as "Set airspeed N m/s", and flown; outside FAILED; -2 (cruise) ACCEPTED; a ground
    speed ACCEPTED ("Set groundspeed N"); a climb speed FAILED; in LOITER FAILED."""
    plane.airborne_guided()
    said: dict[float, list[str]] = {}
    results = {}
    for v in (9.0, 31.0, 10.0, 30.0, 25.0):
        results[v], said[v] = plane.texts_during(
            plane.g1, lambda v=v: plane.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, v, -1), 1.0)
    ok, failed = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED
    assert results == {9.0: failed, 31.0: failed, 10.0: ok, 30.0: ok, 25.0: ok}
    assert "Set airspeed 25 m/s" in said[25.0]
    assert not [t for t in said[9.0] + said[31.0] if "airspeed" in t.lower()]
    gpis = plane.watch(30.0)[-50:]  # the last 5 s
    vfr = plane.g0.last["VFR_HUD"]
    ground = sum(math.hypot(m.vx, m.vy) / 100.0 for m in gpis) / len(gpis)
    assert abs(vfr.airspeed - 25.0) < 2.5 and abs(ground - 25.0) < 3.5, (vfr.airspeed, ground)
    r, texts = plane.texts_during(
        plane.g1, lambda: plane.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 15, -1), 1.0)
    assert r == ok and "Set groundspeed 15" in texts
    assert plane.command(M.MAV_CMD_DO_CHANGE_SPEED, 2, 5, -1) == failed
    assert plane.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, -2, -1) == ok
    plane.set_mode("LOITER")
    loiter = plane.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 25, -1)
    plane.set_mode("GUIDED")
    record(plane, "change_speed", {"results": {f"0:{v:g}": r for v, r in results.items()},
                                   "texts_25": [t for t in said[25.0] if "peed" in t],
                                   "flown_at_25": [round(vfr.airspeed, 1), round(ground, 1)],
                                   "groundspeed_15": [r, [t for t in texts if "peed" in t]],
                                   "loiter": loiter})
    assert loiter == failed
