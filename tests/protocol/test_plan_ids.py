"""The plan ids appended to MISSION_CURRENT / MISSION_COUNT / MISSION_ACK, against fixed bytes."""

from __future__ import annotations

from protocol.mavlink import MavLink, mavlink2
from protocol.mavlink.plan_ids import (
    MissionAckWithId,
    MissionCountWithId,
    MissionCurrentWithIds,
    mission_current_ids,
    opaque_id,
)

M = mavlink2


def _roundtrip(msg: object) -> tuple[bytes, object]:
    tx, rx = MavLink(1, 1, name="tx"), MavLink(255, 190, name="rx")
    buf = tx.encode(msg)
    (got,) = rx.feed(buf)
    return buf, got


def test_mission_current_ids_bytes_and_back() -> None:
    buf, got = _roundtrip(MissionCurrentWithIds(3, 5, M.MISSION_STATE_ACTIVE, 1,
                                                0x11223344, 0xA1B2C3D4, 7))
    # payload: seq, total (u16), state, mode (u8), then the three u32 ids in order (the
    # trailing zero bytes trimmed, as MAVLink 2 sends them)
    payload = buf[10:10 + buf[1]]
    assert payload == bytes.fromhex("0300 0500 03 01 44332211 d4c3b2a1 07".replace(" ", ""))
    assert got.get_type() == "MISSION_CURRENT"
    assert (got.seq, got.total, got.mission_state, got.mission_mode) == (3, 5, 3, 1)
    assert mission_current_ids(got) == (0x11223344, 0xA1B2C3D4, 7)


def test_trailing_zero_ids_are_trimmed_and_read_back_as_zero() -> None:
    buf, got = _roundtrip(MissionCurrentWithIds(0, 0, M.MISSION_STATE_NO_MISSION, 0, 0, 9, 0))
    assert buf[1] == 11  # MAVLink 2 drops trailing zeros: fence_id 9 is its last byte
    assert mission_current_ids(got) == (0, 9, 0)
    # a sender without ids (pymavlink's own message): all zero
    _, plain = _roundtrip(M.MAVLink_mission_current_message(2, 4, 0, 0))
    assert mission_current_ids(plain) == (0, 0, 0)


def test_opaque_id_on_count_and_ack() -> None:
    buf, got = _roundtrip(MissionCountWithId(255, 190, 4, M.MAV_MISSION_TYPE_FENCE, 0xDEADBEEF))
    assert buf[10:10 + buf[1]] == bytes.fromhex("0400ffbe01efbeadde")
    assert (got.count, got.mission_type) == (4, M.MAV_MISSION_TYPE_FENCE)
    assert opaque_id(got) == 0xDEADBEEF
    buf, got = _roundtrip(MissionAckWithId(255, 190, M.MAV_MISSION_ACCEPTED,
                                           M.MAV_MISSION_TYPE_RALLY, 0x01020304))
    assert buf[10:10 + buf[1]] == bytes.fromhex("ffbe000204030201")
    assert (got.type, got.mission_type) == (0, M.MAV_MISSION_TYPE_RALLY)
    assert opaque_id(got) == 0x01020304
