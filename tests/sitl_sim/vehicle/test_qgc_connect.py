"""QGroundControl's connection sequence, played with pymavlink against a simulated vehicle.

The steps and their order are QGC's ``InitialConnectStateMachine`` and its ArduPilot
firmware plugin (read in QGC's sources): AUTOPILOT_VERSION, standard modes, component
information, parameters (MAVFTP first, then PARAM_REQUEST_LIST), the mission, fence and
rally plans, then the streams (REQUEST_DATA_STREAM at QGC's ArduPilot rates, and
SET_MESSAGE_INTERVAL for HOME_POSITION and EXTENDED_SYS_STATE). Every step must get a
complete answer: a missing one costs QGC a timeout and a retry, or hides a tool.
"""

from __future__ import annotations

import time

from vehicle_helpers import gcs, make_vehicle, offset

from protocol import mavlink as pm
from protocol.mavlink import mavlink2

M = mavlink2
#: parameters QGC's ArduPilot plugin reads at connection without a guard (radio, sensors,
#: power, flight modes): absent ones make it report "Parameters are missing from firmware"
QGC_PARAMS = (
    ["RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_YAW", "RCMAP_THROTTLE", "BATT_CAPACITY",
     "BATT_MONITOR", "COMPASS_DEC", "FLTMODE_CH", "SYSID_MYGCS"]
    + [f"RC{c}_{k}" for c in range(1, 5) for k in ("MIN", "MAX", "TRIM")]
    + [f"COMPASS_DEV_ID{s}" for s in ("", "2", "3")]
    + [f"COMPASS_USE{s}" for s in ("", "2", "3")]
    + [f"COMPASS_OFS{s}_{a}" for s in ("", "2", "3") for a in "XYZ"]
    + [f"INS_ACCOFFS_{a}" for a in "XYZ"] + [f"FLTMODE{i}" for i in range(1, 7)]
)
STREAMS = ("SYS_STATUS", "GPS_RAW_INT", "ATTITUDE", "VFR_HUD", "GLOBAL_POSITION_INT",
           "BATTERY_STATUS")


def test_qgroundcontrol_connection_sequence_gets_complete_answers() -> None:
    v, _ = make_vehicle(speedup=10.0)
    c = gcs(v.ports["serial0"])
    try:
        c.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        c.wait("HEARTBEAT")
        # 1. AUTOPILOT_VERSION: MAVLink 2, mission int, fence and rally (the Plan tools)
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        caps = c.wait("AUTOPILOT_VERSION").capabilities
        for bit in (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                    M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                    M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY):
            assert caps & bit, bit
        # 2-3. standard modes and component information: a prompt "no" (FAILED, as ArduPilot
        # 4.6.2 answers), so QGC moves on
        for mid in (435, 397, 395):  # AVAILABLE_MODES, COMPONENT_METADATA, _INFORMATION
            assert c.command(M.MAV_CMD_REQUEST_MESSAGE, mid) == M.MAV_RESULT_FAILED
        # 4. parameters: MAVFTP's param.pck is not found, so PARAM_REQUEST_LIST at once
        hdr = bytes([1, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0]) + b"@PARAM/param.pck?withdefaults=1"
        c.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(hdr.ljust(251, b"\0"))))
        r = bytes(c.wait("FILE_TRANSFER_PROTOCOL").payload)
        assert r[3] == 129 and r[12] == 10  # NAK, FileNotFound
        c.send(M.MAVLink_param_request_list_message(1, 1))
        first = c.wait("PARAM_VALUE")
        n = first.param_count
        seen = {first.param_index: pm.text_of(first.param_id)}
        deadline = time.monotonic() + 10
        while len(seen) < n and time.monotonic() < deadline:
            m = c.wait("PARAM_VALUE")
            seen[m.param_index] = pm.text_of(m.param_id)
        assert sorted(seen) == list(range(n))  # every index
        missing = sorted(set(QGC_PARAMS) - set(seen.values()))
        assert not missing, missing
        c.send(M.MAVLink_system_time_message(int(time.time() * 1e6), 0))
        # 5. the plans: a mission (its home item), no fence, no rally points
        counts = {}
        for mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                      M.MAV_MISSION_TYPE_RALLY):
            counts[mtype] = len(c.download_plan(mtype))
        assert counts == {0: 1, 1: 0, 2: 0}
        # 6. the streams, at QGC's ArduPilot rates, and HOME_POSITION on request
        for sid, hz in ((M.MAV_DATA_STREAM_RAW_SENSORS, 2), (M.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
                        (M.MAV_DATA_STREAM_RC_CHANNELS, 2), (M.MAV_DATA_STREAM_POSITION, 3),
                        (M.MAV_DATA_STREAM_EXTRA1, 10), (M.MAV_DATA_STREAM_EXTRA2, 10),
                        (M.MAV_DATA_STREAM_EXTRA3, 3)):
            c.send(M.MAVLink_request_data_stream_message(1, 1, sid, hz, 1))
        for mid in (M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
            assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6) == 0
        got = {m.get_type() for m in c.collect(3.0)}
        assert set(STREAMS) <= got, sorted(set(STREAMS) - got)
        c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3, 10)
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
        home = c.wait("HOME_POSITION")
        assert home.latitude == round(v.autopilot.home_lat * 1e7)
        # 7. a 3-waypoint mission and a 4-vertex fence, each uploaded and read back
        rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        wps = [M.MAVLink_mission_item_int_message(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0)]
        for i, (dn, de) in enumerate([(800, 0), (800, 800), (0, 800)], start=1):
            la, lo = offset(v, dn, de)
            wps.append(M.MAVLink_mission_item_int_message(
                1, 1, i, rel, 16, 0, 1, 0, 0, 0, 0, round(la * 1e7), round(lo * 1e7), 90.0, 0))
        assert c.upload_plan(M.MAV_MISSION_TYPE_MISSION, wps) == M.MAV_MISSION_ACCEPTED
        back = c.download_plan(M.MAV_MISSION_TYPE_MISSION)
        assert [(b.x, b.y, b.z) for b in back[1:]] == [(w.x, w.y, w.z) for w in wps[1:]]
        fence = []
        for i, (dn, de) in enumerate([(-2e3, -2e3), (-2e3, 2e3), (2e3, 2e3), (2e3, -2e3)]):
            la, lo = offset(v, dn, de)
            fence.append(M.MAVLink_mission_item_int_message(
                1, 1, i, rel, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1, 4, 0, 0, 0,
                round(la * 1e7), round(lo * 1e7), 0.0, M.MAV_MISSION_TYPE_FENCE))
        assert c.upload_plan(M.MAV_MISSION_TYPE_FENCE, fence) == M.MAV_MISSION_ACCEPTED
        back = c.download_plan(M.MAV_MISSION_TYPE_FENCE)
        assert [(b.x, b.y, b.param1) for b in back] == [(f.x, f.y, f.param1) for f in fence]
    finally:
        c.close()
        v.stop()
    assert v.error is None
