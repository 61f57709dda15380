"""The plan ids of the mission protocol: MAVLink 2 extension fields pymavlink's dialect lacks.

MAVLink's ``common.xml`` gives a vehicle's stored plans opaque ids so that a client can tell
when a plan changed without downloading it: ``MISSION_CURRENT.mission_id``, ``fence_id``
and ``rally_points_id``, and ``opaque_id`` on ``MISSION_COUNT`` (download) and
``MISSION_ACK`` (upload). pymavlink 2.4.50's generated dialects end these messages before
those fields, so this module encodes them as MAVLink 2 extensions are encoded: appended to
the payload after the fields pymavlink packs, in declaration order. Extensions do not enter
``CRC_EXTRA``, so the frames are the dialect's own and a receiver with the older definition
reads the known fields and ignores the rest (pymavlink truncates to its size).

Reading: :func:`mission_current_ids` and :func:`opaque_id` take the fields back from a
received message's frame (``get_msgbuf()``); a sender that stopped before them (or an
older one) reads as 0, MAVLink's "no id / no plan".
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

M = mavlink2
_U32 = struct.Struct("<I")
_IDS3 = struct.Struct("<III")
#: MAVLink 2 header bytes before the payload
_HDR2 = 10


class MissionCurrentWithIds(mavlink2.MAVLink_mission_current_message):
    """MISSION_CURRENT with ``mission_id``, ``fence_id`` and ``rally_points_id`` (uint32)."""

    def __init__(self, seq: int, total: int, mission_state: int, mission_mode: int,
                 mission_id: int, fence_id: int, rally_points_id: int) -> None:
        super().__init__(seq, total, mission_state, mission_mode)
        self.mission_id = int(mission_id) & 0xFFFFFFFF
        self.fence_id = int(fence_id) & 0xFFFFFFFF
        self.rally_points_id = int(rally_points_id) & 0xFFFFFFFF

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        base = self.unpacker.pack(self.seq, self.total, self.mission_state, self.mission_mode)
        ext = _IDS3.pack(self.mission_id, self.fence_id, self.rally_points_id)
        return self._pack(mav, self.crc_extra, base + ext, force_mavlink1=force_mavlink1)


class MissionCountWithId(mavlink2.MAVLink_mission_count_message):
    """MISSION_COUNT with ``opaque_id`` (uint32): the id of the plan being downloaded."""

    def __init__(self, target_system: int, target_component: int, count: int,
                 mission_type: int, opaque_id: int) -> None:
        super().__init__(target_system, target_component, count, mission_type)
        self.opaque_id = int(opaque_id) & 0xFFFFFFFF

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        base = self.unpacker.pack(self.count, self.target_system, self.target_component,
                                  self.mission_type)
        return self._pack(mav, self.crc_extra, base + _U32.pack(self.opaque_id),
                          force_mavlink1=force_mavlink1)


class MissionAckWithId(mavlink2.MAVLink_mission_ack_message):
    """MISSION_ACK with ``opaque_id`` (uint32): the id of the plan an upload stored."""

    def __init__(self, target_system: int, target_component: int, type: int,  # noqa: A002
                 mission_type: int, opaque_id: int) -> None:
        super().__init__(target_system, target_component, type, mission_type)
        self.opaque_id = int(opaque_id) & 0xFFFFFFFF

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        base = self.unpacker.pack(self.target_system, self.target_component, self.type,
                                  self.mission_type)
        return self._pack(mav, self.crc_extra, base + _U32.pack(self.opaque_id),
                          force_mavlink1=force_mavlink1)


def _payload(msg: Any) -> bytes:
    """The received payload as sent (MAVLink 2 trims trailing zero bytes; 0 pads back)."""
    buf = bytes(msg.get_msgbuf())
    if not buf or buf[0] != 0xFD:
        return b""  # MAVLink 1 carries no extensions
    return buf[_HDR2:_HDR2 + buf[1]]


def _u32_at(payload: bytes, offset: int) -> int:
    chunk = payload[offset:offset + 4].ljust(4, b"\0")
    return int(_U32.unpack(chunk)[0])


def mission_current_ids(msg: Any) -> tuple[int, int, int]:
    """``(mission_id, fence_id, rally_points_id)`` of a received MISSION_CURRENT (0 = none)."""
    p = _payload(msg)
    return _u32_at(p, 6), _u32_at(p, 10), _u32_at(p, 14)


def opaque_id(msg: Any) -> int:
    """``opaque_id`` of a received MISSION_COUNT or MISSION_ACK (0 = none or not sent)."""
    p = _payload(msg)
    offset = 5 if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_COUNT else 4
    return _u32_at(p, offset)
