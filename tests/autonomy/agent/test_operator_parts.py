"""The agent's operator-facing parts, pure: target announcements, areas, the fence reader."""

from __future__ import annotations

import numpy as np

from autonomy.agent.announce import TargetAnnouncer, target_line
from autonomy.agent.area import AreaKeeper
from autonomy.agent.config import AgentConfig
from autonomy.agent.counters import FenceCounts
from autonomy.agent.fence import FenceReader
from autonomy.core.cim import CIM
from autonomy.core.confirmed import TargetEstimate
from autonomy.core.merge import MergedCIM
from protocol.area import FENCE_POLY_IN
from protocol.mavlink import MavLink
from protocol.mavlink import mavlink2 as M
from protocol.mavlink.plan_ids import MissionCountWithId, MissionCurrentWithIds
from protocol.mavlink.statustext import statustext_chunks
from protocol.messages import TargetReport, decode, encode
from protocol.mission import load_scenario
from protocol.search import SearchConfig

SC = load_scenario("small")
FRAME = SC.area_frame()


def _est(i: int, x: float, y: float) -> TargetEstimate:
    return TargetEstimate(i, 10, int(x // 1000), int(y // 1000), 0.93, (0, 2), x, y, 150.0,
                          12, 1)


def test_targets_are_told_once_then_again_when_they_move() -> None:
    a = TargetAnnouncer(0, FRAME, moved_m=500.0, every_steps=4)
    lines, rep = a.update([_est(1, 5500.0, 7500.0)], 20, 500.0)
    assert len(lines) == 1 and lines[0].startswith("target 1 -35.") and "p0.93 s150m" in lines[0]
    assert "confirmed step 10 seen step 12" in lines[0]  # past 50 characters: in chunks
    assert len(statustext_chunks(6, "agent12: " + lines[0], 1)) == 2
    assert isinstance(rep, TargetReport) and decode(encode(rep)) == rep
    assert rep.targets()[0]["uavs"] == [0, 2]
    assert a.update([_est(1, 5700.0, 7500.0)], 21, 525.0) == ([], None)  # 200 m: not news
    lines, rep = a.update([_est(1, 6200.0, 7500.0), _est(2, 100.0, 100.0)], 22, 550.0)
    assert [ln.split()[1] for ln in lines] == ["1", "2"] and rep is not None
    assert a.update([_est(1, 6200.0, 7500.0)], 26, 650.0)[1] is not None  # periodic report
    lat, lon, _ = FRAME.ned_to_latlon(7500.0, 6200.0)
    assert target_line(float(lat), float(lon), _est(1, 6200.0, 7500.0)) == lines[0]


def _keeper() -> AreaKeeper:
    base = CIM(SC.shape, SearchConfig(), cell_m=SC.cell_m, step_s=SC.step_s)
    m = MergedCIM(base, step_s=SC.step_s, n_uavs=3, cfg=AgentConfig())
    return AreaKeeper(0, FRAME, m, window_steps=AgentConfig().window_steps)


def _square(e0: float, e1: float) -> list[tuple[int, float, float, float]]:
    out = []
    for n, e in ((-50.0, e0), (-50.0, e1), (40050.0, e1), (40050.0, e0)):
        lat, lon, _ = FRAME.ned_to_latlon(n, e, 0.0)
        out.append((FENCE_POLY_IN, 4.0, float(lat), float(lon)))
    return out


def test_a_fence_becomes_an_area_at_a_step_everyone_can_reach() -> None:
    k = _keeper()
    # UAVs in the east heading east: the agreed step leaves them time to fly in
    msg, why = k.from_fence(7, _square(-50.0, 20000.0), 10 * SC.step_s, [(35, 10, 2)])
    assert why == "" and msg is not None
    assert msg.effective_step > 10 + k.window_steps + 2 + 10
    assert k.history[-1]["cells"] == 800
    # a peer holding the same announcement schedules it the same way; twice is harmless
    peer = _keeper()
    assert peer.from_peer(decode(encode(msg))) is None
    assert peer.from_peer(decode(encode(msg))) is None
    assert len(peer.history) == 1
    # refused: a polygon cut short, a bow tie; the old area stays
    bad, why = k.from_fence(8, _square(0.0, 1000.0)[:2], 12 * SC.step_s, [(5, 5, 0)])
    assert bad is None and "cut short" in why
    sq = _square(1000.0, 30000.0)
    bow, why = k.from_fence(9, [sq[0], sq[2], sq[1], sq[3]], 12 * SC.step_s, [(5, 5, 0)])
    assert bow is None and "crosses itself" in why
    assert len(k.history) == 1 and k.refused


def _rx(msg: object) -> object:
    """``msg`` as received from vehicle 1's autopilot (real bytes through pymavlink)."""
    return MavLink(255, 190, name="rx").feed(MavLink(1, 1, name="tx").encode(msg))[0]


def test_the_fence_reader_follows_fence_id_and_retries() -> None:
    sent: list = []
    got: list[tuple[int, list]] = []
    r = FenceReader(1, lambda m: sent.append(m) or True, lambda i, items: got.append((i, items)),
                    FenceCounts(), retry_wall_s=1.0, max_tries=3)

    def current(fid: int) -> object:
        return _rx(MissionCurrentWithIds(0, 0, 0, 0, 0, fid, 0))

    r.on_message(current(0), 0.0)
    assert not sent and not got  # no fence
    r.on_message(current(55), 1.0)
    assert sent[-1].get_type() == "MISSION_REQUEST_LIST"
    r.tick(2.5)  # unanswered: asked again
    assert len(sent) == 2
    r.on_message(_rx(MissionCountWithId(255, 190, 1, M.MAV_MISSION_TYPE_FENCE, 55)), 3.0)
    assert sent[-1].get_type() == "MISSION_REQUEST_INT" and sent[-1].seq == 0
    r.on_message(_rx(M.MAVLink_mission_item_int_message(
        255, 190, 0, 0, 5001, 0, 1, 3, 0, 0, 0, -353000000, 1491000000, 0, 1)), 3.5)
    assert len(got) == 1 and got[0][0] == 55
    np.testing.assert_allclose(got[0][1][0], (5001, 3.0, -35.3, 149.1))
    assert sent[-1].get_type() == "MISSION_ACK"
    r.on_message(current(55), 4.0)  # the same id: nothing new
    assert len(got) == 1
    r.on_message(current(0), 5.0)  # cleared
    assert got[-1] == (0, [])
    # a vehicle that never answers: given up after max_tries, counted
    r.on_message(current(66), 6.0)
    for t in (7.1, 8.2, 9.3):
        r.tick(t)
    assert not r.busy and r.counts.fence_download_failures == 1


def test_a_vehicle_without_plan_ids_is_polled_and_only_changes_are_handed_on() -> None:
    sent: list = []
    got: list[tuple[int, list]] = []
    r = FenceReader(1, lambda m: sent.append(m) or True, lambda i, items: got.append((i, items)),
                    FenceCounts(), poll_wall_s=10.0)

    def download(items: list[tuple[int, int, int]], wall: float) -> None:
        r.on_message(_rx(MissionCountWithId(255, 190, len(items), M.MAV_MISSION_TYPE_FENCE,
                                            0)), wall)
        for i, (cmd, x, y) in enumerate(items):
            r.on_message(_rx(M.MAVLink_mission_item_int_message(
                255, 190, i, 0, cmd, 0, 1, len(items), 0, 0, 0, x, y, 0, 1)), wall)

    r.tick(0.0)
    r.tick(10.0)  # the first poll
    assert sent[-1].get_type() == "MISSION_REQUEST_LIST"
    download([], 10.1)
    assert got == []  # no fence: nothing to say
    r.tick(20.0)
    fence = [(5001, -353000000 + 1000 * i, 1491000000) for i in range(3)]
    download(fence, 20.1)
    assert len(got) == 1 and got[0][0] != 0 and len(got[0][1]) == 3
    r.tick(30.0)
    download(fence, 30.1)  # the same fence again: not news
    assert len(got) == 1
    r.tick(40.0)
    download([], 40.1)  # cleared
    assert got[-1] == (0, [])


def _fence_total(value: float) -> object:
    """ArduPilot's announcement of a stored fence: PARAM_VALUE FENCE_TOTAL, index -1."""
    return _rx(M.MAVLink_param_value_message(b"FENCE_TOTAL", value, M.MAV_PARAM_TYPE_INT8,
                                             1445, 65535))


def test_fence_total_starts_a_download_at_once_and_ids_of_zero_say_nothing() -> None:
    sent: list = []
    got: list[tuple[int, list]] = []
    r = FenceReader(1, lambda m: sent.append(m) or True, lambda i, items: got.append((i, items)),
                    FenceCounts(), poll_wall_s=1000.0)

    def answer(items: list[tuple[int, int, int]], wall: float) -> None:
        r.on_message(_rx(MissionCountWithId(255, 190, len(items), M.MAV_MISSION_TYPE_FENCE,
                                            0)), wall)
        for i, (cmd, x, y) in enumerate(items):
            assert sent[-1].get_type() == "MISSION_REQUEST_INT" and sent[-1].seq == i
            r.on_message(_rx(M.MAVLink_mission_item_int_message(
                255, 190, i, 0, cmd, 0, 1, len(items), 0, 0, 0, x, y, 0, 1)), wall)

    fence = [(5001, -353000000 + 1000 * i, 1491000000) for i in range(3)]
    other = [(5001, -353000000 + 2000 * i, 1491000000) for i in range(3)]
    r.tick(0.0)
    r.link_up(0.0)  # a new link: the fence is read at once
    answer([], 0.1)
    assert got == [] and not r.busy
    r.on_message(_fence_total(5.0), 1.0)
    assert sent[-1].get_type() == "MISSION_REQUEST_LIST" and r.busy
    answer(fence, 1.1)
    assert len(got) == 1 and got[0][0] != 0 and len(got[0][1]) == 3
    # ArduPilot 4.6.2's MISSION_CURRENT: no plan ids (all 0) -- not "cleared"
    r.on_message(_rx(MissionCurrentWithIds(0, 0, 1, 0, 0, 0, 0)), 1.5)
    assert len(got) == 1 and not r.busy and not r.plan_ids
    # the same fence uploaded again: announced, downloaded, not news
    r.on_message(_fence_total(5.0), 2.0)
    answer(fence, 2.1)
    assert len(got) == 1
    # a change announced while a download runs: another download once it ends
    r.on_message(_fence_total(5.0), 3.0)
    r.on_message(_fence_total(5.0), 3.05)
    answer(fence, 3.1)  # the first one read the old fence
    assert r.busy and sent[-1].get_type() == "MISSION_REQUEST_LIST"
    answer(other, 3.2)
    assert len(got) == 2 and abs(got[-1][1][1][2] - (-35.3 + 2000e-7)) < 1e-9
    r.on_message(_fence_total(0.0), 4.0)  # cleared
    answer([], 4.1)
    assert got[-1] == (0, [])
    assert r.counts.fence_announcements == 5 and r.counts.fence_polls == 0
    assert r.counts.fence_downloads == 6


def test_a_cleared_fence_is_handed_on_once_when_the_vehicle_also_says_so_by_id() -> None:
    """A vehicle with plan ids (the bundled simulator) announces a clear twice: FENCE_TOTAL
    starts a download that finds no fence, then MISSION_CURRENT says ``fence_id`` 0."""
    sent: list = []
    got: list[tuple[int, list]] = []
    r = FenceReader(1, lambda m: sent.append(m) or True, lambda i, items: got.append((i, items)),
                    FenceCounts(), poll_wall_s=0.0)
    fence = [(5001, -353000000 + 1000 * i, 1491000000) for i in range(3)]
    r.on_message(_fence_total(5.0), 1.0)
    r.on_message(_rx(MissionCountWithId(255, 190, 3, M.MAV_MISSION_TYPE_FENCE, 77)), 1.1)
    for i, (cmd, x, y) in enumerate(fence):
        r.on_message(_rx(M.MAVLink_mission_item_int_message(
            255, 190, i, 0, cmd, 0, 1, 3, 0, 0, 0, x, y, 0, 1)), 1.1)
    assert [g[0] for g in got] == [77] and r.plan_ids
    r.on_message(_rx(MissionCurrentWithIds(0, 0, 1, 0, 0, 77, 0)), 1.5)
    r.on_message(_fence_total(0.0), 2.0)
    r.on_message(_rx(MissionCountWithId(255, 190, 0, M.MAV_MISSION_TYPE_FENCE, 0)), 2.1)
    assert got[-1] == (0, []) and r.known_id == 0
    r.on_message(_rx(MissionCurrentWithIds(0, 0, 1, 0, 0, 0, 0)), 2.5)
    r.on_message(_rx(MissionCurrentWithIds(0, 0, 1, 0, 0, 0, 0)), 3.5)
    assert len(got) == 2, got


def test_the_poll_is_the_fallback_and_waits_for_the_last_download() -> None:
    sent: list = []
    r = FenceReader(1, lambda m: sent.append(m) or True, lambda i, items: None, FenceCounts(),
                    poll_wall_s=10.0)
    r.tick(0.0)
    r.on_message(_fence_total(0.0), 6.0)
    r.on_message(_rx(MissionCountWithId(255, 190, 0, M.MAV_MISSION_TYPE_FENCE, 0)), 6.1)
    r.tick(10.0)  # 10 s after the start, but only 4 s after the last download
    assert len(sent) == 1 and r.counts.fence_polls == 0
    r.tick(16.0)
    assert len(sent) == 2 and r.counts.fence_polls == 1
    assert sent[-1].get_type() == "MISSION_REQUEST_LIST"
