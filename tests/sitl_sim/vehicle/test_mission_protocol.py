"""The vehicle's mission protocol on real sockets: mission, fence and rally upload, download,
clear, each MISSION_ACK error, retries and the upload timeout, plan ids, and AUTO flying."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from vehicle_helpers import dist_m, fly, gcs, make_vehicle, offset

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from protocol.mavlink.gcs import GroundStation
from protocol.mavlink.plan_ids import mission_current_ids, opaque_id
from sitl_sim.vehicle import Vehicle, plan_transfer

M = mavlink2
MISSION, FENCE, RALLY = (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                         M.MAV_MISSION_TYPE_RALLY)
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def item(seq: int, cmd: int, lat: float = 0.0, lon: float = 0.0, alt: float = 0.0, *,
         p1: float = 0.0, p2: float = 0.0, frame: int = REL, mtype: int = MISSION) -> object:
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0, 0.0, int(round(lat * 1e7)),
        int(round(lon * 1e7)), alt, mtype)


def waypoints(v: Vehicle, legs: list[tuple[float, float]], alt: float = 80.0) -> list[object]:
    """Home placeholder, then a waypoint at each (north, east) offset from home."""
    out = [item(0, M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL)]
    for n, e in legs:
        lat, lon = offset(v, n, e)
        out.append(item(len(out), M.MAV_CMD_NAV_WAYPOINT, lat, lon, alt))
    return out


def square_fence(v: Vehicle, half_m: float, cmd: int = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 first_seq: int = 0, n: int = 4) -> list[object]:
    corners = [(-half_m, -half_m), (-half_m, half_m), (half_m, half_m), (half_m, -half_m)][:n]
    out = []
    for i, (dn, de) in enumerate(corners):
        lat, lon = offset(v, dn, de)
        out.append(item(first_seq + i, cmd, lat, lon, p1=float(n), mtype=FENCE))
    return out


@pytest.fixture
def plane() -> Iterator[tuple[Vehicle, GroundStation]]:
    v, _ = make_vehicle()
    c = gcs(v.ports["serial0"])
    c.wait("HEARTBEAT")
    c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
    yield v, c
    c.close()
    v.stop()
    assert v.error is None


def _ids(c: GroundStation) -> tuple[int, int, int]:
    return mission_current_ids(c.wait("MISSION_CURRENT"))


def test_mission_round_trip_home_first_and_its_id(plane) -> None:  # noqa: ANN001
    v, c = plane
    # an empty mission is its home item (ArduPilot's AP_Mission), with no id
    empty = c.download_plan(MISSION)
    assert len(empty) == 1 and empty[0].x == round(v.autopilot.home_lat * 1e7)
    assert _ids(c) == (0, 0, 0)
    plan = waypoints(v, [(500, 0), (500, 500), (0, 500)])
    c.send(M.MAVLink_mission_count_message(1, 1, len(plan), MISSION))
    acks = []
    while True:  # answer the requests by hand to read the final ACK's opaque id
        m = c.wait("MISSION_REQUEST_INT", timeout_s=3) if not acks else None
        if m is None:
            break
        c.send(plan[m.seq])
        if m.seq == len(plan) - 1:
            acks.append(c.wait("MISSION_ACK", lambda a: a.mission_type == MISSION))
    ack = acks[0]
    assert ack.type == M.MAV_MISSION_ACCEPTED and opaque_id(ack) != 0
    got = c.download_plan(MISSION)
    assert len(got) == 4
    ap = v.autopilot
    assert (got[0].x, got[0].y) == (round(ap.home_lat * 1e7), round(ap.home_lon * 1e7))
    for a, b in zip(got[1:], plan[1:], strict=True):  # frames as ArduPilot gives them back
        assert (a.command, a.x, a.y, a.z) == (b.command, b.x, b.y, b.z)
        assert (b.frame, a.frame) == (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                      M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    # MISSION_CURRENT: 3 items (home not counted), not started, the new plan's id
    mc = c.wait("MISSION_CURRENT", lambda m: m.total == 3)
    assert mc.mission_state == M.MISSION_STATE_NOT_STARTED and mc.seq == 0  # none chosen
    assert mission_current_ids(mc)[0] == opaque_id(ack)
    # MISSION_COUNT carries the same id on download
    c.send(M.MAVLink_mission_request_list_message(1, 1, MISSION))
    assert opaque_id(c.wait("MISSION_COUNT")) == opaque_id(ack)


def test_fence_and_rally_round_trip_and_ids_change(plane) -> None:  # noqa: ANN001
    v, c = plane
    c.send(pm.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    caps = c.wait("AUTOPILOT_VERSION").capabilities
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    fence = square_fence(v, 2000.0) + [
        item(4, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, *offset(v, 300, 300), p1=150.0,
             mtype=FENCE)]
    assert c.upload_plan(FENCE, fence) == M.MAV_MISSION_ACCEPTED
    got = c.download_plan(FENCE)
    assert [(g.command, g.x, g.y, g.param1) for g in got] == \
        [(f.command, f.x, f.y, f.param1) for f in fence]
    fid = c.wait("MISSION_CURRENT", lambda m: mission_current_ids(m)[1] != 0)
    first = mission_current_ids(fid)[1]
    # another fence: another id
    assert c.upload_plan(FENCE, square_fence(v, 1500.0)) == M.MAV_MISSION_ACCEPTED
    c.wait("MISSION_CURRENT", lambda m: mission_current_ids(m)[1] not in (0, first))
    rally = [item(0, M.MAV_CMD_NAV_RALLY_POINT, *offset(v, 100, -100), 60.0, mtype=RALLY),
             item(1, M.MAV_CMD_NAV_RALLY_POINT, *offset(v, -100, 100), 60.0, mtype=RALLY)]
    assert c.upload_plan(RALLY, rally) == M.MAV_MISSION_ACCEPTED
    assert [(g.x, g.y, g.z) for g in c.download_plan(RALLY)] == [(r.x, r.y, r.z) for r in rally]
    c.wait("MISSION_CURRENT", lambda m: mission_current_ids(m)[2] != 0)
    # clear: the fence and its id go; the mission keeps its home item
    c.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert c.wait("MISSION_ACK", lambda m: m.mission_type == FENCE).type == 0
    assert c.download_plan(FENCE) == []
    c.wait("MISSION_CURRENT", lambda m: mission_current_ids(m)[1] == 0)


def test_each_fence_write_announces_fence_total_on_the_active_links(plane) -> None:  # noqa: ANN001
    """ArduPilot's write_fence saves FENCE_TOTAL (vertices + circles + 2, 0 below 3), and the
    save reaches every link that sent something as PARAM_VALUE index 65535, changed or not;
    a refused fence is no write. Measured on ArduPilot 4.6.2 SITL (docs/results/conformance.md)."""
    v, c = plane
    companion = gcs(v.ports["serial1"], sysid=1, compid=pm.COMPANION_COMPONENT)
    silent = gcs(v.ports["serial1"], name="silent")  # never sends: not an active link
    companion.send(pm.companion_heartbeat())
    companion.wait("HEARTBEAT")

    def total_after(result: int) -> tuple[float, int]:
        assert result == M.MAV_MISSION_ACCEPTED
        m = companion.wait("PARAM_VALUE", lambda m: pm.text_of(m.param_id) == "FENCE_TOTAL", 3)
        assert m.param_type == M.MAV_PARAM_TYPE_INT8
        return m.param_value, m.param_index

    fence = square_fence(v, 2000.0) + [
        item(4, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, *offset(v, 300, 300), p1=150.0,
             mtype=FENCE)]
    assert total_after(c.upload_plan(FENCE, fence)) == (7.0, 65535)
    assert total_after(c.upload_plan(FENCE, fence)) == (7.0, 65535)  # the same again
    assert total_after(c.upload_plan(FENCE, square_fence(v, 900.0))) == (6.0, 65535)
    c.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert total_after(int(c.wait("MISSION_ACK", lambda m: m.mission_type == FENCE).type)) == \
        (0.0, 65535)
    bad = square_fence(v, 900.0, n=2)
    assert c.upload_plan(FENCE, bad) == M.MAV_MISSION_ERROR  # refused: no write
    assert not any(m.get_type() == "PARAM_VALUE" for m in companion.collect(0.3))
    assert not any(m.get_type() == "PARAM_VALUE" for m in silent.collect(0.1))
    companion.close()
    silent.close()


@pytest.mark.parametrize(("bad", "result"), [
    (item(1, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 1.0, 1.0), M.MAV_MISSION_UNSUPPORTED),
    (item(1, M.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, 50.0, frame=M.MAV_FRAME_BODY_NED),
     M.MAV_MISSION_UNSUPPORTED_FRAME),
    (item(1, M.MAV_CMD_NAV_WAYPOINT, 95.0, 1.0, 50.0), M.MAV_MISSION_INVALID_PARAM5_X),
    (item(1, M.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, float("nan")), M.MAV_MISSION_INVALID_PARAM7),
])
def test_a_bad_item_ends_the_upload_with_its_error(plane, bad, result) -> None:  # noqa: ANN001
    v, c = plane
    good = waypoints(v, [(300, 0)])
    assert c.upload_plan(MISSION, good) == M.MAV_MISSION_ACCEPTED
    assert c.upload_plan(MISSION, [good[0], bad]) == result
    assert len(c.download_plan(MISSION)) == 2  # the stored mission is unchanged


def test_protocol_errors_sequence_space_denied_and_bad_fence(plane) -> None:  # noqa: ANN001
    v, c = plane
    # a 2-vertex polygon: the whole fence is refused, with a text, and the old one stays
    assert c.upload_plan(FENCE, square_fence(v, 1000.0)) == M.MAV_MISSION_ACCEPTED
    assert c.upload_plan(FENCE, square_fence(v, 500.0, n=2)) == M.MAV_MISSION_ERROR
    assert "polygon of 2 vertices" in c.text("Fence refused")
    assert len(c.download_plan(FENCE)) == 4
    # no space
    c.send(M.MAVLink_mission_count_message(1, 1, 100_00, MISSION))
    assert c.wait("MISSION_ACK").type == M.MAV_MISSION_NO_SPACE
    # an item with no upload in progress
    c.send(item(0, M.MAV_CMD_NAV_WAYPOINT))
    assert c.wait("MISSION_ACK").type == M.MAV_MISSION_ERROR
    # out of sequence: INVALID_SEQUENCE, and the upload goes on
    plan = waypoints(v, [(300, 0), (300, 300)])
    c.send(M.MAVLink_mission_count_message(1, 1, len(plan), MISSION))
    c.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0)
    c.send(plan[1])
    assert c.wait("MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
    # a second ground station may neither upload nor download meanwhile
    other = gcs(v.ports["serial0"], sysid=254)
    try:
        other.send(M.MAVLink_mission_count_message(1, 1, 2, MISSION))
        assert other.wait("MISSION_ACK").type == M.MAV_MISSION_DENIED
        other.send(M.MAVLink_mission_request_list_message(1, 1, MISSION))
        assert other.wait("MISSION_ACK").type == M.MAV_MISSION_DENIED
    finally:
        other.close()
    # the first one finishes its upload
    for seq in range(len(plan)):
        c.wait("MISSION_REQUEST_INT", lambda m, s=seq: m.seq == s)
        c.send(plan[seq])
    assert c.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert len(c.download_plan(MISSION)) == 3


def test_unanswered_requests_are_repeated_then_the_upload_is_cancelled(
        plane, monkeypatch) -> None:  # noqa: ANN001
    _, c = plane
    monkeypatch.setattr(plan_transfer, "REQUEST_RETRY_S", 0.2)
    monkeypatch.setattr(plan_transfer, "UPLOAD_TIMEOUT_S", 1.0)
    c.send(M.MAVLink_mission_count_message(1, 1, 3, FENCE))
    reqs = [c.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0) for _ in range(3)]
    assert len(reqs) == 3  # the first request and two repeats
    ack = c.wait("MISSION_ACK", lambda m: m.mission_type == FENCE, timeout_s=3)
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert "upload timeout" in c.text("Fence upload timeout")


def test_copter_auto_flies_takeoff_waypoints_and_lands() -> None:
    v, _ = make_vehicle(frame="copter", speedup=100.0)
    c = gcs(v.ports["serial0"], kind="copter")
    try:
        c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
        plan = waypoints(v, [(200, 0), (200, 200)], alt=30.0)
        plan.insert(1, item(1, M.MAV_CMD_NAV_TAKEOFF, alt=30.0))
        plan.append(item(4, M.MAV_CMD_NAV_LAND))
        for i, it in enumerate(plan):
            it.seq = i
        assert c.upload_plan(MISSION, plan) == M.MAV_MISSION_ACCEPTED
        assert c.mode("AUTO")
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        # it climbs, flies both legs in order, then lands and disarms
        c.wait("MISSION_CURRENT", lambda m: m.seq == 3 and m.mission_state == 3, 20)
        lat, lon = offset(v, 200, 200)
        # reached within WPNAV_RADIUS (5 m), at the mission's altitude
        c.wait("GLOBAL_POSITION_INT", lambda m: dist_m(v, m, lat, lon) < 6.0
               and m.relative_alt > 25_000, 30)
        c.wait("MISSION_CURRENT", lambda m: m.seq == 4, 20)
        c.text("Landed", timeout_s=60)
        assert not v.autopilot.armed
    finally:
        c.close()
        v.stop()
    assert v.error is None


def test_plane_auto_then_rtl_at_mission_end_and_qgc_takeoff() -> None:
    v, _ = make_vehicle(speedup=100.0)
    c = gcs(v.ports["serial0"])
    try:
        c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
        # QGroundControl's plane Takeoff: TAKEOFF mode, then arm -- it takes off from that
        assert c.mode("TAKEOFF")
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state in (
            M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_IN_AIR), 10)
        c.text("Takeoff complete", timeout_s=30)
        plan = waypoints(v, [(1500, 0), (1500, 1500)], alt=100.0)
        assert c.upload_plan(MISSION, plan) == M.MAV_MISSION_ACCEPTED
        assert c.mode("AUTO")
        c.wait("MISSION_CURRENT", lambda m: m.seq == 2 and m.mission_mode == 1, 30)
        c.text("Mission complete, changing mode to RTL", timeout_s=60)
        c.wait("HEARTBEAT", lambda m: m.custom_mode == pm.mode_number("RTL", "plane"), 5)
    finally:
        c.close()
        v.stop()
    assert v.error is None


def test_auto_needs_a_mission_and_battery_status_streams(plane) -> None:  # noqa: ANN001
    v, c = plane
    c.send(pm.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, 1, pm.mode_number("AUTO", "plane")))
    assert c.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_MODE).result == \
        M.MAV_RESULT_FAILED
    assert "no mission" in c.text("AUTO failed")
    b0 = c.wait("BATTERY_STATUS")
    assert b0.battery_remaining == 100 and b0.voltages[0] > 20000
    fly(c, v, 60.0)
    b1 = c.wait("BATTERY_STATUS", lambda m: m.current_consumed > b0.current_consumed, 10)
    assert b1.current_battery == 1500  # 15 A in the air, in cA
    assert c.wait("SYS_STATUS").current_battery == 1500
