"""Conformance checks a plane and a copter share: one body each, run by both frames' modules
against both backends (the ground-station side of ArduPilot is ``GCS_Common.cpp``'s, the
same in ArduPlane and ArduCopter). Each check records what it measured
(:func:`conformance.record`) for ``docs/results/conformance.md``.
"""

from __future__ import annotations

import math
import time
from typing import Any

from conformance import HOME, Backend, dist_m, offset, param_list, param_read, rates_hz, record

from autonomy.agent.counters import FenceCounts
from autonomy.agent.fence import FenceReader
from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from protocol.mavlink.gcs import GroundStation
from protocol.mavlink.plan_ids import mission_current_ids

M = mavlink2
#: what a vehicle of ours must advertise: what the project's ground tools and agent use
NEEDED_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT, M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
    M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
    M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
    M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
)
GPI = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


# ------------------------------------------------------------------------ streams, routing


def check_interval_request(b: Backend, default_hz: float) -> None:
    """SET_MESSAGE_INTERVAL from the companion on SERIAL1 changes SERIAL1 only: 5 Hz of
    GLOBAL_POSITION_INT there (ACCEPTED; GET_MESSAGE_INTERVAL says 200000 us) while SERIAL0
    keeps its 10 Hz; -1 stops it, 0 restores the link's default (``default_hz``); an id the
    vehicle has no message for is DENIED."""
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 200_000) == M.MAV_RESULT_ACCEPTED
    b.watch(1.0)
    fast = rates_hz(b, 6.0, ("GLOBAL_POSITION_INT",))
    s1, s0 = fast["serial1"]["GLOBAL_POSITION_INT"], fast["serial0"]["GLOBAL_POSITION_INT"]
    # a vehicle that lags (a loaded host: the bundled one at 40x sent 8.5 and 4.6 Hz once)
    # drops the same share on both links, so the links' ratio is the firm part
    assert 3.5 < s1 < 6.0 and 7.0 < s0 < 11.5, fast
    assert abs(s0 / s1 - 2.0) < 0.4, fast
    b.g1.last.pop("MESSAGE_INTERVAL", None)
    assert b.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, GPI) == M.MAV_RESULT_ACCEPTED
    b.g1.wait_until(lambda: "MESSAGE_INTERVAL" in b.g1.last, 2.0)
    got_iv = b.g1.last["MESSAGE_INTERVAL"].interval_us
    assert got_iv == 200_000
    unknown, texts = b.texts_during(
        b.g1, lambda: b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000), 1.0)
    assert unknown == M.MAV_RESULT_DENIED
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, -1) == M.MAV_RESULT_ACCEPTED
    b.watch(1.0)
    off = rates_hz(b, 4.0, ("GLOBAL_POSITION_INT",))
    assert off["serial1"]["GLOBAL_POSITION_INT"] == 0.0, off
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 0) == M.MAV_RESULT_ACCEPTED
    b.watch(1.0)
    back = rates_hz(b, 6.0, ("GLOBAL_POSITION_INT",))
    assert abs(back["serial1"]["GLOBAL_POSITION_INT"] - default_hz) < 0.5, back
    record(b, "set_message_interval", {
        "serial1_hz_at_200ms": round(fast["serial1"]["GLOBAL_POSITION_INT"], 2),
        "serial0_hz_meanwhile": round(fast["serial0"]["GLOBAL_POSITION_INT"], 2),
        "get_interval_us": got_iv, "unknown_id_ack": unknown,
        "unknown_id_texts": [t for t in texts if "9999" in t],
        "serial1_hz_after_minus1": off["serial1"]["GLOBAL_POSITION_INT"],
        "serial1_hz_after_0": round(back["serial1"]["GLOBAL_POSITION_INT"], 2)})


def check_routing(b: Backend) -> None:
    """The companion's HEARTBEAT and STATUSTEXT (component 191, sent on SERIAL1) reach the
    ground station on SERIAL0 (a link that has spoken); a link that never sent anything
    gets neither (ArduPilot forwards a HEARTBEAT to active links only, a broadcast to links
    with a learned route)."""
    passive = GroundStation(b.urls["listen"], kind=b.frame, target_system=b.sysid,
                            name="passive")
    try:
        b.watch(1.0, lambda _l, _m: passive.pump(0.0))
        got0: list[Any] = []
        got_p: list[Any] = []

        def keep(link: str, m: Any) -> None:
            if link == "serial0" and m.get_srcComponent() == pm.COMPANION_COMPONENT:
                got0.append(m)
            got_p.extend(x for x in passive.pump(0.0)
                         if x.get_srcComponent() == pm.COMPANION_COMPONENT)

        for k in range(3):
            b.g1.send(pm.companion_heartbeat())
            b.g1.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO,
                                                   f"companion says {k}".encode(), 0, 0))
            b.watch(0.5, keep)
        b.watch(1.0, keep)
        kinds0 = sorted({m.get_type() for m in got0})
        assert kinds0 == ["HEARTBEAT", "STATUSTEXT"], kinds0
        assert all(m.get_srcSystem() == b.sysid for m in got0)
        assert "companion says 2" in [pm.text_of(m.text) for m in got0
                                      if m.get_type() == "STATUSTEXT"]
        assert got_p == [], [m.get_type() for m in got_p]
        record(b, "routing", {"serial0_from_191": kinds0, "passive_from_191":
                              sorted({m.get_type() for m in got_p})})
    finally:
        passive.close()


# ------------------------------------------------------------------------ parameters


def check_parameters(b: Backend, expected: dict[str, tuple[float, int | None]]) -> None:
    """PARAM_REQUEST_LIST: the whole list (every index 0..count-1, each once, count
    consistent), SYSID_THISMAV the vehicle's sysid; the named ones with their value and
    MAVLink type (``None``: not compared); PARAM_REQUEST_READ by name the same."""
    got = param_list(b)
    count = next(iter(got.values())).param_count
    assert sorted(m.param_index for m in got.values()) == list(range(count))
    assert got["SYSID_THISMAV"].param_value == b.sysid
    seen: dict[str, Any] = {}
    for name, (value, ptype) in expected.items():
        m = got[name]
        seen[name] = [m.param_value, m.param_type]
        assert m.param_value == value, (name, m.param_value)
        if ptype is not None:
            assert m.param_type == ptype, (name, m.param_type)
        again = param_read(b, name)
        assert again.param_value == m.param_value, (name, again.param_value)
        seen[name].append(again.param_index)
    record(b, "parameters", {"count": count, "named": seen})


# ------------------------------------------------------------------------ requested messages


def check_autopilot_version(b: Backend) -> None:
    """AUTOPILOT_VERSION on REQUEST_MESSAGE and on REQUEST_AUTOPILOT_CAPABILITIES (both
    ACCEPTED): 4.6.2 official, with the capabilities the project relies on; a message the
    vehicle has not (AVAILABLE_MODES, an unknown id) FAILED."""
    g = b.g0
    g.last.pop("AUTOPILOT_VERSION", None)
    assert b.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                     on="serial0") == M.MAV_RESULT_ACCEPTED
    assert g.wait_until(lambda: "AUTOPILOT_VERSION" in g.last, 5)
    av = g.last.pop("AUTOPILOT_VERSION")
    assert av.flight_sw_version == (4 << 24) | (6 << 16) | (2 << 8) | 0xFF, \
        hex(av.flight_sw_version)
    missing = [c for c in NEEDED_CAPABILITIES if not av.capabilities & c]
    assert not missing, missing
    assert b.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1,
                     on="serial0") == M.MAV_RESULT_ACCEPTED
    assert g.wait_until(lambda: "AUTOPILOT_VERSION" in g.last, 5)
    others = {mid: b.command(M.MAV_CMD_REQUEST_MESSAGE, mid, on="serial0")
              for mid in (435, 9999)}
    assert others == {435: M.MAV_RESULT_FAILED, 9999: M.MAV_RESULT_FAILED}
    record(b, "autopilot_version", {
        "flight_sw_version": hex(av.flight_sw_version), "capabilities": hex(av.capabilities),
        "flight_custom_version": bytes(av.flight_custom_version).hex(),
        "request_available_modes": others[435], "request_unknown": others[9999]})


def _wait_home(b: Backend) -> Any:
    """HOME_POSITION, asked for once a sim second until home is set."""
    g = b.g0
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        g.last.pop("HOME_POSITION", None)
        r = b.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, on="serial0")
        assert r == M.MAV_RESULT_ACCEPTED
        b.watch(1.0)
        if "HOME_POSITION" in g.last:
            return g.last["HOME_POSITION"]
    raise AssertionError("home never set")


def check_home_position(b: Backend) -> None:
    """Before home is set a HOME_POSITION request is ACCEPTED and nothing is sent; once it
    is, HOME_POSITION on request (ACCEPTED; GET_HOME_POSITION too) is the given home."""
    assert b.boot["home_request"] == M.MAV_RESULT_ACCEPTED
    assert b.boot["home_sent"] is False
    h = _wait_home(b)
    lat, lon, alt, _ = HOME
    assert dist_m(lat, lon, h.latitude * 1e-7, h.longitude * 1e-7) < 0.5
    assert abs(h.altitude / 1000.0 - alt) < 1.0
    assert b.command(M.MAV_CMD_GET_HOME_POSITION, on="serial0") == M.MAV_RESULT_ACCEPTED
    record(b, "home_position", {
        "before_home": [b.boot["home_request"], b.boot["home_sent"]],
        "lat_lon_alt": [h.latitude, h.longitude, h.altitude],
        "q": ["nan" if math.isnan(q) else q for q in h.q]})


def check_battery_status(b: Backend) -> None:
    """BATTERY_STATUS on request: battery 0, the pack voltage in the first cell entry and
    UINT16_MAX in the other nine, no temperature (INT16_MAX), charge drawn and left."""
    g = b.g0
    g.last.pop("BATTERY_STATUS", None)
    assert b.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_BATTERY_STATUS,
                     on="serial0") == M.MAV_RESULT_ACCEPTED
    assert g.wait_until(lambda: "BATTERY_STATUS" in g.last, 5)
    bs = g.last["BATTERY_STATUS"]
    assert bs.id == 0 and bs.temperature == 0x7FFF
    assert 0 < bs.voltages[0] < 0xFFFF and list(bs.voltages[1:]) == [0xFFFF] * 9
    assert bs.current_consumed >= 0 and 0 <= bs.battery_remaining <= 100
    assert bs.battery_function == M.MAV_BATTERY_FUNCTION_UNKNOWN
    assert bs.type == M.MAV_BATTERY_TYPE_UNKNOWN
    record(b, "battery_status", {k: getattr(bs, k) for k in (
        "id", "battery_function", "type", "temperature", "current_battery",
        "current_consumed", "energy_consumed", "battery_remaining", "charge_state")}
        | {"voltages": list(bs.voltages)})


# ------------------------------------------------------------------------ plans


def _item(b: Backend, seq: int, cmd: int, lat: float, lon: float, alt: float, mtype: int,
          frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p1: float = 0.0) -> Any:
    return M.MAVLink_mission_item_int_message(
        b.sysid, 1, seq, frame, cmd, 0, 1, p1, 0, 0, 0, int(round(lat * 1e7)),
        int(round(lon * 1e7)), alt, mtype)


def _mission(b: Backend) -> list[Any]:
    lat, lon, alt, _ = HOME
    mt = M.MAV_MISSION_TYPE_MISSION
    wp1, wp2 = offset(lat, lon, 200.0, 0.0), offset(lat, lon, 200.0, 200.0)
    return [_item(b, 0, M.MAV_CMD_NAV_WAYPOINT, lat, lon, alt, mt, M.MAV_FRAME_GLOBAL_INT),
            _item(b, 1, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 30.0, mt),
            _item(b, 2, M.MAV_CMD_NAV_WAYPOINT, *wp1, 40.0, mt),
            _item(b, 3, M.MAV_CMD_NAV_WAYPOINT, *wp2, 50.0, mt),
            _item(b, 4, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0, mt)]


def _same(up: Any, down: Any, seq0_is_home: bool) -> bool:
    if seq0_is_home and up.seq == 0:
        return down.command == M.MAV_CMD_NAV_WAYPOINT  # home: the vehicle's own
    if up.command != down.command or abs(up.param1 - down.param1) > 1e-6:
        return False
    if up.command in (M.MAV_CMD_NAV_RETURN_TO_LAUNCH,):
        return True
    return (up.x, up.y) == (down.x, down.y) and abs(up.z - down.z) < 1e-3


def check_plans_round_trip(b: Backend) -> None:
    """Mission (home, takeoff, 2 waypoints, RTL), fence (an inclusion polygon of 4 vertices
    and an exclusion circle) and rally (2 points) each uploaded (MAV_MISSION_ACCEPTED) and
    downloaded back the same (commands, positions, params), in ArduPilot's frames (the
    ``_INT`` ones as their float twins, RTL and fence items MAV_FRAME_GLOBAL); a polygon of
    2 vertices is refused whole (MAV_MISSION_ERROR) and the stored fence stays."""
    lat, lon, _, _ = HOME
    g = b.g0
    fence_t, rally_t = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY
    corners = [offset(lat, lon, n, e) for n, e in ((-5e3, -5e3), (-5e3, 5e3), (5e3, 5e3),
                                                    (5e3, -5e3))]
    fence = [_item(b, k, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, la, lo, 0.0, fence_t,
                   M.MAV_FRAME_GLOBAL, 4.0) for k, (la, lo) in enumerate(corners)]
    fence.append(_item(b, 4, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                       *offset(lat, lon, 4000.0, 0.0), 0.0, fence_t, M.MAV_FRAME_GLOBAL, 100.0))
    rally = [_item(b, 0, M.MAV_CMD_NAV_RALLY_POINT, *offset(lat, lon, 300.0, 0.0), 50.0,
                   rally_t),
             _item(b, 1, M.MAV_CMD_NAV_RALLY_POINT, *offset(lat, lon, 0.0, 300.0), 60.0,
                   rally_t)]
    frames: dict[str, list[int]] = {}
    g_, r_ = M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    want_frames = {"mission": [g_, r_, r_, r_, g_], "fence": [g_] * 5, "rally": [r_, r_]}
    for name, mtype, items in (("mission", M.MAV_MISSION_TYPE_MISSION, _mission(b)),
                               ("fence", fence_t, fence), ("rally", rally_t, rally)):
        assert g.upload_plan(mtype, items, timeout_s=10) == M.MAV_MISSION_ACCEPTED, name
        down = g.download_plan(mtype, timeout_s=10)
        assert len(down) == len(items), name
        for up, dn in zip(items, down, strict=True):
            assert _same(up, dn, name == "mission"), (name, up.seq, up, dn)
        frames[name] = [dn.frame for dn in down]
        assert frames[name] == want_frames[name], (name, frames[name])
    bad = fence[:2]
    for it in bad:
        it.param1 = 2.0
    g.texts.clear()
    bad_result = g.upload_plan(fence_t, bad, timeout_s=10)
    assert bad_result == M.MAV_MISSION_ERROR
    assert len(g.download_plan(fence_t, timeout_s=10)) == len(fence)
    cleared = []
    for mtype in (fence_t, rally_t):
        g.send(M.MAVLink_mission_clear_all_message(b.sysid, 1, mtype))
        cleared.append(int(g.wait("MISSION_ACK", lambda m, t=mtype: m.mission_type == t,
                                  10).type))
    assert cleared == [M.MAV_MISSION_ACCEPTED] * 2
    record(b, "plans", {"download_frames": frames, "bad_fence_result": bad_result,
                        "bad_fence_texts": list(g.texts)[-3:]})


def check_mission_current(b: Backend) -> None:
    """MISSION_CURRENT after a 5-item upload (home + 4): ``seq`` 0, ``total`` 4,
    NOT_STARTED outside AUTO; DO_SET_MISSION_CURRENT 2 ACCEPTED and said by MISSION_CURRENT,
    an item that does not exist DENIED; MISSION_SET_CURRENT 3 answered by MISSION_CURRENT
    seq 3; a cleared mission NO_MISSION."""
    g = b.g0
    assert g.upload_plan(M.MAV_MISSION_TYPE_MISSION, _mission(b), timeout_s=10) == \
        M.MAV_MISSION_ACCEPTED

    def current() -> Any:
        g.last.pop("MISSION_CURRENT", None)
        assert b.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_MISSION_CURRENT,
                         on="serial0") == M.MAV_RESULT_ACCEPTED
        assert g.wait_until(lambda: "MISSION_CURRENT" in g.last, 5)
        return g.last["MISSION_CURRENT"]

    mc = current()
    assert mc.total == 4 and mc.mission_state == M.MISSION_STATE_NOT_STARTED, mc
    assert mc.seq == 0, mc  # no item chosen yet
    assert b.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2, on="serial0") == \
        M.MAV_RESULT_ACCEPTED  # MISSION_CURRENT comes with it (before or after the ACK)
    assert g.wait_until(lambda: g.last["MISSION_CURRENT"].seq == 2, 5)
    assert b.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 99, on="serial0") == \
        M.MAV_RESULT_DENIED
    g.send(M.MAVLink_mission_set_current_message(b.sysid, 1, 3))
    assert g.wait("MISSION_CURRENT", lambda m: m.seq == 3, 5)
    ids = mission_current_ids(current())
    g.send(M.MAVLink_mission_clear_all_message(b.sysid, 1, M.MAV_MISSION_TYPE_MISSION))
    assert g.wait("MISSION_ACK", lambda m: m.mission_type == 0, 10).type == 0
    empty = current()
    assert empty.mission_state == M.MISSION_STATE_NO_MISSION and empty.total == 0, empty
    record(b, "mission_current", {"after_upload": [mc.seq, mc.total, mc.mission_state,
                                                   mc.mission_mode],
                                  "plan_ids": list(ids),
                                  "cleared": [empty.seq, empty.total, empty.mission_state]})


#: the most sim time from a fence's MISSION_ACK on SERIAL0 to the companion's reader handing
#: it on (the poll this replaces waited up to 10 s of wall time: 100 s of sim time at 10x)
FENCE_NOTICE_SIM_S = 3.0


def check_fence_announcement(b: Backend) -> None:
    """What the companion's link hears when a ground station stores a fence, and the agent's
    own fence reader (``autonomy.agent.fence.FenceReader``, its poll off) on it: each write
    (an upload, a clear) is announced on SERIAL1 by PARAM_VALUE ``FENCE_TOTAL`` (index 65535,
    INT8: the polygon's 4 vertices + 2, then 0), and the reader hands the fence on within
    :data:`FENCE_NOTICE_SIM_S` of sim time; the plane's MISSION_CURRENT (1 Hz on SERIAL1)
    over the next 3 sim seconds does not undo it."""
    handed: list[tuple[float, float, int, list[Any]]] = []  # wall, sim, fence id, items
    heard: list[Any] = []  # SERIAL1's PARAM_VALUE FENCE_TOTAL and MISSION_CURRENT
    counts = FenceCounts()
    reader = FenceReader(b.sysid, b.g1.send,
                         lambda fid, items: handed.append((time.monotonic(), b.now_s(), fid,
                                                           items)), counts, poll_wall_s=0.0)

    def feed(link: str, m: Any) -> None:
        if link != "serial1":
            return
        reader.on_message(m, time.monotonic())
        if m.get_type() == "MISSION_CURRENT" or (
                m.get_type() == "PARAM_VALUE" and pm.text_of(m.param_id) == "FENCE_TOTAL"):
            heard.append(m)

    def run_until(done: Any, what: str) -> None:
        deadline = time.monotonic() + 20.0
        while not done():
            assert time.monotonic() < deadline, what
            b.pump(0.01, feed)
            reader.tick(time.monotonic())

    for _ in range(200):  # what SERIAL1 holds from the tests before: not part of it
        if not b.g1.pump(0.0):
            break
    reader.link_up(time.monotonic())
    run_until(lambda: not reader.busy, "the reader's first look")
    announced0 = counts.fence_announcements
    lat, lon, _, _ = HOME
    corners = [offset(lat, lon, n, e) for n, e in ((-3e3, -3e3), (-3e3, 3e3), (3e3, 3e3),
                                                   (3e3, -3e3))]
    fence = [M.MAVLink_mission_item_int_message(
        b.sysid, 1, k, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1,
        4.0, 0, 0, 0, round(la * 1e7), round(lo * 1e7), 0, M.MAV_MISSION_TYPE_FENCE)
        for k, (la, lo) in enumerate(corners)]
    delays: dict[str, list[float]] = {"sim_s": [], "wall_s": []}

    def noticed(n: int) -> tuple[int, list[Any]]:
        t_wall, t_sim = time.monotonic(), b.now_s()  # the MISSION_ACK was just read
        run_until(lambda: len(handed) >= n, f"fence change {n} handed on")
        assert len(handed) == n, f"fence change {n} handed on more than once: {handed}"
        delays["sim_s"].append(round(handed[-1][1] - t_sim, 3))
        delays["wall_s"].append(round(handed[-1][0] - t_wall, 4))
        return handed[-1][2], handed[-1][3]

    n0 = len(handed)
    heard.clear()
    assert b.g0.upload_plan(M.MAV_MISSION_TYPE_FENCE, fence, timeout_s=10) == \
        M.MAV_MISSION_ACCEPTED
    fid, items = noticed(n0 + 1)
    assert fid != 0 and [(round(la * 1e7), round(lo * 1e7)) for _c, _p, la, lo in items] == \
        [(f.x, f.y) for f in fence]
    totals = [(m.param_value, m.param_index, m.param_type) for m in heard
              if m.get_type() == "PARAM_VALUE"]
    heard.clear()
    b.watch(3.0, feed)
    currents = [mission_current_ids(m) for m in heard if m.get_type() == "MISSION_CURRENT"]
    assert len(handed) == n0 + 1, handed[-1]  # MISSION_CURRENT did not clear it
    if b.frame == "plane":
        assert currents, "no MISSION_CURRENT on SERIAL1"
    heard.clear()
    b.g0.send(M.MAVLink_mission_clear_all_message(b.sysid, 1, M.MAV_MISSION_TYPE_FENCE))
    assert b.g0.wait("MISSION_ACK", lambda m: m.mission_type == M.MAV_MISSION_TYPE_FENCE,
                     10).type == M.MAV_MISSION_ACCEPTED
    assert noticed(n0 + 2) == (0, [])
    totals += [(m.param_value, m.param_index, m.param_type) for m in heard
               if m.get_type() == "PARAM_VALUE"]
    int8 = M.MAV_PARAM_TYPE_INT8
    assert totals == [(6.0, 65535, int8), (0.0, 65535, int8)], totals
    assert max(delays["sim_s"]) < FENCE_NOTICE_SIM_S, delays
    assert (counts.fence_announcements - announced0, counts.fence_download_failures) == (2, 0)
    record(b, "fence_announcement", {
        "fence_total_heard_on_serial1": totals, "notice": delays,
        "mission_current_ids_after": sorted(set(currents)),
        "downloads": counts.fence_downloads, "retries": counts.fence_retries})
