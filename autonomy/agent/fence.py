"""Reading the vehicle's geofence: a new ``fence_id`` on MISSION_CURRENT, then a download.

:class:`FenceReader` watches the fence plan id that MISSION_CURRENT carries
(:func:`protocol.mavlink.plan_ids.mission_current_ids`). When it changes -- a ground
station uploaded a fence to this vehicle, or cleared it -- it downloads the fence with the
mission protocol (MISSION_REQUEST_LIST, then MISSION_REQUEST_INT per item, each repeated
after ``retry_wall_s`` without an answer, up to ``max_tries`` times) and hands the items to
``on_fence(fence_id, items)`` as ``(command, param1, lat_deg, lon_deg)``; a fence id of 0 is
"no fence" (``items`` empty). A download that fails is counted and tried again at the next
MISSION_CURRENT. Wall times are the caller's (monotonic); nothing here reads a clock.

A vehicle that sends no plan ids (an ArduPilot of today: its MISSION_CURRENT stops before
them) never changes ``fence_id`` from 0, so the reader also downloads the fence every
``poll_wall_s`` and hands it on when its content changed (its id is then the CRC-32 of the
items); on a vehicle with plan ids the same poll finds nothing new.
"""

from __future__ import annotations

import logging
import struct
import zlib
from collections.abc import Callable
from typing import Any

from autonomy.agent.counters import FenceCounts
from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from protocol.mavlink.plan_ids import mission_current_ids, opaque_id

log = logging.getLogger("swarm.agent")
FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
Item = tuple[int, float, float, float]
_ITEM = struct.Struct("<Hfii")


class FenceReader:
    """Follows vehicle ``sysid``'s fence (see the module docstring)."""

    def __init__(self, sysid: int, send: Callable[[Any], bool],
                 on_fence: Callable[[int, list[Item]], None], counts: FenceCounts, *,
                 retry_wall_s: float = 1.0, max_tries: int = 5,
                 poll_wall_s: float = 10.0) -> None:
        self.sysid = sysid
        self._send = send
        self._on_fence = on_fence
        self.counts = counts
        self.retry_wall_s = retry_wall_s
        self.max_tries = max_tries
        self.known_id = 0  # the fence id handed on last (0: none)
        self._want_id = 0  # the id being downloaded
        self._count: int | None = None
        self._items: list[Item] = []
        self._sent_wall = 0.0
        self._tries = 0
        self.busy = False
        self.poll_wall_s = poll_wall_s
        self._next_poll_wall: float | None = None  # set at the first tick
        self._polling = False  # this download is a poll (hand on only a changed content)
        self.known_crc: int | None = None  # content of the fence handed on last

    def _request(self, wall: float) -> None:
        self._sent_wall = wall
        self._tries += 1
        comp = pm.AUTOPILOT_COMPONENT
        if self._count is None:
            self._send(mavlink2.MAVLink_mission_request_list_message(self.sysid, comp, FENCE))
        else:
            self._send(mavlink2.MAVLink_mission_request_int_message(
                self.sysid, comp, len(self._items), FENCE))

    def _fail(self, why: str) -> None:
        self.busy = False
        self.counts.fence_download_failures += 1
        log.warning("fence download from sysid %d failed: %s", self.sysid, why)

    def on_message(self, m: Any, wall: float) -> None:
        """MISSION_CURRENT, MISSION_COUNT, MISSION_ITEM_INT or MISSION_ACK from the vehicle."""
        if m.get_srcSystem() != self.sysid:
            return
        t = m.get_type()
        if t == "MISSION_CURRENT":
            fid = mission_current_ids(m)[1]
            if fid != self.known_id and not self.busy:
                if fid == 0:
                    self.known_id = 0
                    self.known_crc = _content_crc([])
                    self._on_fence(0, [])
                    return
                self._start(fid, wall, polling=False)
            return
        if not self.busy or getattr(m, "mission_type", None) != FENCE:
            return
        if t == "MISSION_COUNT" and self._count is None:
            self._count = int(m.count)
            oid = opaque_id(m)
            if oid and not self._polling:
                self._want_id = oid
            self._tries = 0
            if self._count == 0:
                self._done()
            else:
                self._request(wall)
        elif t == "MISSION_ITEM_INT" and self._count is not None and m.seq == len(self._items):
            self._items.append((int(m.command), float(m.param1), m.x * 1e-7, m.y * 1e-7))
            self._tries = 0
            if len(self._items) == self._count:
                self._send(mavlink2.MAVLink_mission_ack_message(
                    self.sysid, pm.AUTOPILOT_COMPONENT, mavlink2.MAV_MISSION_ACCEPTED, FENCE))
                self._done()
            else:
                self._request(wall)
        elif t == "MISSION_ACK" and m.type != mavlink2.MAV_MISSION_ACCEPTED:
            self._fail(f"MISSION_ACK {m.type}")

    def _start(self, fid: int, wall: float, *, polling: bool) -> None:
        self.busy, self._want_id, self._count, self._items = True, fid, None, []
        self._polling = polling
        self._tries = 0
        self._request(wall)

    def _done(self) -> None:
        self.busy = False
        self.counts.fence_downloads += 1
        crc = _content_crc(self._items)
        if self.known_crc is None and not self._items and self._polling:
            self.known_crc = crc  # no fence at the first poll: nothing to hand on
            return
        if crc == self.known_crc:
            if not self._polling:
                self.known_id = self._want_id  # a new id for the fence already handed on
            return
        if not self._want_id:
            self._want_id = crc or 1
        self.known_id = self._want_id
        self.known_crc = crc
        self._on_fence(self._want_id if self._items else 0, list(self._items))

    def tick(self, wall: float) -> None:
        """Repeat a request that went unanswered (give up after ``max_tries``); poll the
        fence every ``poll_wall_s``."""
        if self._next_poll_wall is None:
            self._next_poll_wall = wall + self.poll_wall_s
        if not self.busy and self.poll_wall_s > 0 and wall >= self._next_poll_wall:
            self._next_poll_wall = wall + self.poll_wall_s
            self._start(0, wall, polling=True)
            return
        if self.busy and wall - self._sent_wall >= self.retry_wall_s:
            if self._tries >= self.max_tries:
                self._fail(f"no answer after {self._tries} tries")
                return
            self.counts.fence_retries += 1
            self._request(wall)

    def link_lost(self) -> None:
        """A new link: an unfinished download starts again at the next MISSION_CURRENT."""
        self.busy = False


def _content_crc(items: list[Item]) -> int:
    """CRC-32 of a fence's items (commands, params and positions to 1e-7 deg)."""
    crc = 0
    for cmd, p1, lat, lon in items:
        crc = zlib.crc32(_ITEM.pack(cmd, p1, round(lat * 1e7), round(lon * 1e7)), crc)
    return crc
