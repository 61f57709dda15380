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
them) never changes ``fence_id`` from 0: its fence is not followed (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from typing import Any

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from protocol.mavlink.plan_ids import mission_current_ids, opaque_id

log = logging.getLogger("swarm.agent")
FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
Item = tuple[int, float, float, float]


class FenceReader:
    """Follows vehicle ``sysid``'s fence (see the module docstring)."""

    def __init__(self, sysid: int, send: Callable[[Any], bool],
                 on_fence: Callable[[int, list[Item]], None], counters: Counter[str], *,
                 retry_wall_s: float = 1.0, max_tries: int = 5) -> None:
        self.sysid = sysid
        self._send = send
        self._on_fence = on_fence
        self.c = counters
        self.retry_wall_s = retry_wall_s
        self.max_tries = max_tries
        self.known_id = 0  # the fence id handed on last (0: none)
        self._want_id = 0  # the id being downloaded
        self._count: int | None = None
        self._items: list[Item] = []
        self._sent_wall = 0.0
        self._tries = 0
        self.busy = False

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
        self.c["fence_download_failures"] += 1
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
                    self._on_fence(0, [])
                    return
                self.busy, self._want_id, self._count, self._items = True, fid, None, []
                self._tries = 0
                self._request(wall)
            return
        if not self.busy or getattr(m, "mission_type", None) != FENCE:
            return
        if t == "MISSION_COUNT" and self._count is None:
            self._count = int(m.count)
            oid = opaque_id(m)
            if oid:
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

    def _done(self) -> None:
        self.busy = False
        self.known_id = self._want_id
        self.c["fence_downloads"] += 1
        self._on_fence(self._want_id, list(self._items))

    def tick(self, wall: float) -> None:
        """Repeat a request that went unanswered; give up after ``max_tries``."""
        if self.busy and wall - self._sent_wall >= self.retry_wall_s:
            if self._tries >= self.max_tries:
                self._fail(f"no answer after {self._tries} tries")
                return
            self.c["fence_retries"] += 1
            self._request(wall)

    def link_lost(self) -> None:
        """A new link: an unfinished download starts again at the next MISSION_CURRENT."""
        self.busy = False
