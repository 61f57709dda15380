"""Reading the vehicle's geofence: told of a change, then a download; a slow poll behind.

:class:`FenceReader` downloads its vehicle's fence with the mission protocol
(MISSION_REQUEST_LIST, then MISSION_REQUEST_INT per item, each repeated after
``retry_wall_s`` without an answer, up to ``max_tries`` times) and hands the items to
``on_fence(fence_id, items)`` as ``(command, param1, lat_deg, lon_deg)``; a fence id of 0 is
"no fence" (``items`` empty). A download starts when the vehicle says its fence changed:

* **PARAM_VALUE ``FENCE_TOTAL``** -- what ArduPilot 4.6 sends: every fence it stores (an
  upload, a partial write, a clear) saves ``FENCE_TOTAL`` (``AC_PolyFence_loader::
  write_fence``), and a saved parameter is sent to every active link with
  ``param_index`` -1 (``AP_Param::save_sync``, ``GCS::send_parameter_value``), whether its
  value changed or not. Measured on 4.6.2 SITL: it reaches the companion's link right
  after the uploader's MISSION_ACK. The same name also comes for reasons that are not a
  new fence (a ground station setting or reading it), so such a download hands on only a
  changed content (its id is then the MISSION_COUNT's ``opaque_id`` if the vehicle gives one,
  else the CRC-32 of the items);
* **a new ``fence_id`` on MISSION_CURRENT** (:func:`protocol.mavlink.plan_ids.
  mission_current_ids`), once the vehicle has shown that it fills MAVLink's plan ids (a plan
  id or an ``opaque_id`` not 0): then a ``fence_id`` of 0 is a cleared fence. ArduPilot
  4.6.2 sends none (all 0), and its 0 says nothing;
* **a new link** (:meth:`FenceReader.link_up`: a change while the link was down was not
  heard);
* **the poll**, the fallback for a missed announcement: every ``poll_wall_s`` after the
  last download started (0: never), handed on only when the content changed.

A change announced while a download runs starts another once it ends (the one running may
have read the old fence, or been refused while a ground station uploaded). A download that
fails is counted. Wall times are the caller's (monotonic); nothing here reads a clock.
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
#: the parameter ArduPilot saves, and announces on every active link, at each fence write
FENCE_TOTAL = "FENCE_TOTAL"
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
        self._by_content = False  # no id asked for: hand on only a changed content
        self._again = False  # a change was announced during this download: another after it
        self.known_crc: int | None = None  # content of the fence handed on last
        #: the vehicle fills MAVLink's plan ids (one was not 0): only then is a
        #: MISSION_CURRENT ``fence_id`` of 0 "no fence" rather than "no id"
        self.plan_ids = False

    def _request(self, wall: float) -> None:
        self._sent_wall = wall
        self._tries += 1
        comp = pm.AUTOPILOT_COMPONENT
        if self._count is None:
            self._send(mavlink2.MAVLink_mission_request_list_message(self.sysid, comp, FENCE))
        else:
            self._send(mavlink2.MAVLink_mission_request_int_message(
                self.sysid, comp, len(self._items), FENCE))

    def _fail(self, why: str, wall: float) -> None:
        self.busy = False
        self.counts.fence_download_failures += 1
        log.warning("fence download from sysid %d failed: %s", self.sysid, why)
        self._after(wall)

    def on_message(self, m: Any, wall: float) -> None:
        """PARAM_VALUE, MISSION_CURRENT, MISSION_COUNT, MISSION_ITEM_INT or MISSION_ACK from
        the vehicle."""
        if m.get_srcSystem() != self.sysid:
            return
        t = m.get_type()
        if t == "PARAM_VALUE":
            if pm.text_of(m.param_id) == FENCE_TOTAL:
                self.counts.fence_announcements += 1
                self.changed(wall)
            return
        if t == "MISSION_CURRENT":
            ids = mission_current_ids(m)
            self.plan_ids = self.plan_ids or any(ids)
            fid = ids[1]
            if self.plan_ids and fid != self.known_id and not self.busy:
                if fid == 0:
                    self.known_id = 0
                    if self.known_crc != _content_crc([]):  # "no fence" is said once
                        self.known_crc = _content_crc([])
                        self._on_fence(0, [])
                    return
                self._start(fid, wall, by_content=False)
            return
        if not self.busy or getattr(m, "mission_type", None) != FENCE:
            return
        if t == "MISSION_COUNT" and self._count is None:
            self._count = int(m.count)
            oid = opaque_id(m)
            self.plan_ids = self.plan_ids or bool(oid)
            if oid:
                self._want_id = oid  # the vehicle's id of what it sends now
            self._tries = 0
            if self._count == 0:
                self._done(wall)
            else:
                self._request(wall)
        elif t == "MISSION_ITEM_INT" and self._count is not None and m.seq == len(self._items):
            self._items.append((int(m.command), float(m.param1), m.x * 1e-7, m.y * 1e-7))
            self._tries = 0
            if len(self._items) == self._count:
                self._send(mavlink2.MAVLink_mission_ack_message(
                    self.sysid, pm.AUTOPILOT_COMPONENT, mavlink2.MAV_MISSION_ACCEPTED, FENCE))
                self._done(wall)
            else:
                self._request(wall)
        elif t == "MISSION_ACK" and m.type != mavlink2.MAV_MISSION_ACCEPTED:
            self._fail(f"MISSION_ACK {m.type}", wall)

    def changed(self, wall: float) -> None:
        """The fence may have changed: download it now, or after the download running."""
        if self.busy:
            self._again = True
        else:
            self._start(0, wall, by_content=True)

    def link_up(self, wall: float) -> None:
        """A new link (its first HEARTBEAT): download the fence now."""
        self.changed(wall)

    def _start(self, fid: int, wall: float, *, by_content: bool) -> None:
        self.busy, self._want_id, self._count, self._items = True, fid, None, []
        self._by_content = by_content
        self._tries = 0
        self._next_poll_wall = wall + self.poll_wall_s
        self._request(wall)

    def _after(self, wall: float) -> None:
        """A download ended: start the one a change announced meanwhile asked for."""
        if self._again:
            self._again = False
            self._start(0, wall, by_content=True)

    def _done(self, wall: float) -> None:
        self.busy = False
        self.counts.fence_downloads += 1
        self._hand_on()
        self._after(wall)

    def _hand_on(self) -> None:
        crc = _content_crc(self._items)
        if self.known_crc is None and not self._items and self._by_content:
            self.known_crc = crc  # no fence at the first look: nothing to hand on
            return
        if crc == self.known_crc:
            if self._want_id:
                self.known_id = self._want_id  # a new id for the fence already handed on
            return
        # a fence's id is the vehicle's, else its CRC-32 (never 0); no fence is id 0, as
        # MISSION_CURRENT's fence_id says it
        fid = (self._want_id or crc or 1) if self._items else 0
        self.known_id = fid
        self.known_crc = crc
        self._on_fence(fid, list(self._items))

    def tick(self, wall: float) -> None:
        """Repeat a request that went unanswered (give up after ``max_tries``); poll the
        fence ``poll_wall_s`` after the last download started."""
        if self._next_poll_wall is None:
            self._next_poll_wall = wall + self.poll_wall_s
        if not self.busy and self.poll_wall_s > 0 and wall >= self._next_poll_wall:
            self.counts.fence_polls += 1
            self._start(0, wall, by_content=True)
            return
        if self.busy and wall - self._sent_wall >= self.retry_wall_s:
            if self._tries >= self.max_tries:
                self._fail(f"no answer after {self._tries} tries", wall)
                return
            self.counts.fence_retries += 1
            self._request(wall)

    def link_lost(self) -> None:
        """The link went down: an unfinished download is dropped (:meth:`link_up` starts
        again)."""
        self.busy = False
        self._again = False


def _content_crc(items: list[Item]) -> int:
    """CRC-32 of a fence's items (commands, params and positions to 1e-7 deg)."""
    crc = 0
    for cmd, p1, lat, lon in items:
        crc = zlib.crc32(_ITEM.pack(cmd, p1, round(lat * 1e7), round(lon * 1e7)), crc)
    return crc
