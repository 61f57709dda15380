"""The mission protocol: upload, download and clear of mission, fence and rally plans.

:class:`PlanTransfer` is ArduPilot's ``MissionItemProtocol`` for the three
``MAV_MISSION_TYPE`` s, over :class:`~sitl_sim.vehicle.plans.Plans`:

* **upload**: MISSION_COUNT -> the vehicle requests each item with MISSION_REQUEST_INT ->
  MISSION_ITEM_INT (or the float MISSION_ITEM) -> ... -> MISSION_ACK with the result and
  the new plan's ``opaque_id``. An item out of order is ``MAV_MISSION_INVALID_SEQUENCE``
  (the transfer goes on, and the request is repeated); an item from another system than
  the uploader's, or a second uploader, ``MAV_MISSION_DENIED``; a bad item ends the upload
  with its error (:func:`~sitl_sim.vehicle.plans.check_item`); a bad whole plan too, the
  stored plan unchanged. MISSION_WRITE_PARTIAL_LIST replaces a range of the stored plan.
* **timeouts and retries** (wall time, as a ground station's own timers run on it; a
  vehicle at speedup 100 must not time a GCS out in 80 ms): a request unanswered for
  :data:`REQUEST_RETRY_S` is sent again; an upload with nothing received for
  :data:`UPLOAD_TIMEOUT_S` is cancelled (MISSION_ACK ``OPERATION_CANCELLED`` and a
  STATUSTEXT), ArduPilot's ``MissionItemProtocol::update``.
* **download**: MISSION_REQUEST_LIST -> MISSION_COUNT (with ``opaque_id``) -> the client
  requests each item. Refused (DENIED) while an upload of that type is in progress.
* **clear**: MISSION_CLEAR_ALL -> MISSION_ACK (ERROR during an upload).

After a plan changes, :attr:`on_change` is called with its type (the server sends
MISSION_CURRENT, whose plan ids tell clients; the autopilot re-reads a mission).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from protocol.mavlink import mavlink2
from protocol.mavlink.plan_ids import MissionAckWithId, MissionCountWithId
from sitl_sim.vehicle.links import Link
from sitl_sim.vehicle.plans import MAX_ITEMS, TYPE_NAMES, TYPES, PlanItem, Plans, check_item

M = mavlink2
#: an unanswered item request is sent again after this long (ArduPilot: 1 s + slowdown)
REQUEST_RETRY_S = 1.0
#: an upload that received nothing for this long is cancelled (ArduPilot: 8 s)
UPLOAD_TIMEOUT_S = 8.0


class TransferHost(Protocol):
    """What the protocol needs from the vehicle: sending, texts, its wall clock."""

    def send_to(self, lk: Link, msg: Any) -> None: ...

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO, *,
                   key: str | None = None, min_gap_s: float = 1.0) -> None: ...

    def wall_s(self) -> float: ...


@dataclass
class _Upload:
    """One upload in progress (ArduPilot's ``receiving`` state)."""

    link: Link
    sysid: int
    compid: int
    first: int
    last: int
    items: list[PlanItem | None]
    next_seq: int
    t_receive_s: float
    t_request_s: float
    base: list[PlanItem] = field(default_factory=list)  # a partial update's stored plan


class PlanTransfer:
    """The mission protocol of one vehicle (see the module docstring)."""

    def __init__(self, host: TransferHost, plans: Plans,
                 on_change: Callable[[int], None] = lambda _t: None) -> None:
        self.host = host
        self.plans = plans
        self.on_change = on_change
        self._up: dict[int, _Upload | None] = {t: None for t in TYPES}
        #: MISSION_ACK results sent, by name (tests and reports)
        self.acks: dict[str, int] = {}
        self.timeouts = 0
        self.retries = 0

    def receiving(self, mtype: int) -> bool:
        return self._up.get(mtype) is not None

    # ------------------------------------------------------------------ replies
    def _ack(self, lk: Link, sysid: int, compid: int, mtype: int, result: int) -> None:
        name = M.enums["MAV_MISSION_RESULT"][result].name if result in M.enums[
            "MAV_MISSION_RESULT"] else str(result)
        self.acks[name] = self.acks.get(name, 0) + 1
        oid = self.plans.plan_id(mtype) if result == M.MAV_MISSION_ACCEPTED else 0
        self.host.send_to(lk, MissionAckWithId(sysid, compid, result, mtype, oid))

    def _request(self, up: _Upload, mtype: int) -> None:
        up.t_request_s = self.host.wall_s()
        self.host.send_to(up.link, M.MAVLink_mission_request_int_message(
            up.sysid, up.compid, up.next_seq, mtype))

    # ------------------------------------------------------------------ upload
    def count(self, lk: Link, msg: Any) -> None:
        """MISSION_COUNT: start an upload of ``msg.count`` items."""
        mtype = int(msg.mission_type)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype not in TYPES:
            self._ack(lk, *src, mtype, M.MAV_MISSION_UNSUPPORTED)
            return
        up = self._up[mtype]
        if up is not None and (up.sysid, up.compid) != src:
            self._ack(lk, *src, mtype, M.MAV_MISSION_DENIED)
            return
        n = int(msg.count)
        limit = MAX_ITEMS[mtype]
        if n > limit:
            self._up[mtype] = None
            self.host.statustext(f"Only {limit} items are supported", M.MAV_SEVERITY_WARNING)
            self._ack(lk, *src, mtype, M.MAV_MISSION_NO_SPACE)
            return
        if n == 0:
            self._up[mtype] = None
            self.plans.clear(mtype)
            self._ack(lk, *src, mtype, M.MAV_MISSION_ACCEPTED)
            self.on_change(mtype)
            return
        now = self.host.wall_s()
        up = _Upload(lk, *src, 0, n - 1, [None] * n, 0, now, now)
        self._up[mtype] = up
        self._request(up, mtype)

    def write_partial(self, lk: Link, msg: Any) -> None:
        """MISSION_WRITE_PARTIAL_LIST: replace items ``start_index..end_index``."""
        mtype = int(msg.mission_type)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype not in TYPES or self._up[mtype] is not None:
            self._ack(lk, *src, mtype, M.MAV_MISSION_DENIED if mtype in TYPES
                      else M.MAV_MISSION_UNSUPPORTED)
            return
        stored = self.plans.items(mtype)
        first, last = int(msg.start_index), int(msg.end_index)
        if first < 0 or last < first or last >= len(stored):
            self.host.statustext("Flight plan update rejected", M.MAV_SEVERITY_WARNING)
            self._ack(lk, *src, mtype, M.MAV_MISSION_ERROR)
            return
        now = self.host.wall_s()
        up = _Upload(lk, *src, first, last, list(stored), first, now, now, base=stored)
        self._up[mtype] = up
        self._request(up, mtype)

    def item(self, lk: Link, msg: Any) -> None:
        """MISSION_ITEM_INT / MISSION_ITEM of an upload."""
        mtype = int(msg.mission_type)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        up = self._up.get(mtype)
        if up is None:
            self._ack(lk, *src, mtype, M.MAV_MISSION_ERROR)  # no upload in progress
            return
        if src != (up.sysid, up.compid):
            self._ack(lk, *src, mtype, M.MAV_MISSION_DENIED)
            return
        if int(msg.seq) != up.next_seq:
            self._ack(lk, *src, mtype, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = PlanItem.from_msg(msg)
        result = check_item(it)
        if result != M.MAV_MISSION_ACCEPTED:
            self._up[mtype] = None
            self._ack(lk, *src, mtype, result)
            return
        up.items[up.next_seq] = it
        up.next_seq += 1
        up.t_receive_s = self.host.wall_s()
        if up.next_seq <= up.last:
            self._request(up, mtype)
            return
        self._up[mtype] = None
        items = [i for i in up.items if i is not None]
        result, why = self.plans.store(mtype, items)
        if why:
            self.host.statustext(f"{TYPE_NAMES[mtype].capitalize()} refused: {why}",
                                 M.MAV_SEVERITY_WARNING)
        self._ack(lk, *src, mtype, result)
        if result == M.MAV_MISSION_ACCEPTED:
            self.on_change(mtype)

    # ------------------------------------------------------------------ download, clear
    def _download(self, lk: Link, msg: Any) -> tuple[int, tuple[int, int]] | None:
        """(mission type, sender) of a download request, or None once refused:
        UNSUPPORTED for an unknown type, DENIED while that type is being uploaded."""
        mtype = int(msg.mission_type)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype not in TYPES:
            self._ack(lk, *src, mtype, M.MAV_MISSION_UNSUPPORTED)
            return None
        if self._up[mtype] is not None:
            self._ack(lk, *src, mtype, M.MAV_MISSION_DENIED)
            return None
        return mtype, src

    def request_list(self, lk: Link, msg: Any) -> None:
        """MISSION_REQUEST_LIST: the count and the plan's id."""
        ok = self._download(lk, msg)
        if ok is None:
            return
        mtype, src = ok
        self.host.send_to(lk, MissionCountWithId(*src, self.plans.count(mtype), mtype,
                                                 self.plans.plan_id(mtype)))

    def request_item(self, lk: Link, msg: Any) -> None:
        """MISSION_REQUEST_INT (or the float MISSION_REQUEST) of a download."""
        ok = self._download(lk, msg)
        if ok is None:
            return
        mtype, src = ok
        it = self.plans.item(mtype, int(msg.seq))
        if it is None:
            self._ack(lk, *src, mtype, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_REQUEST:
            self.host.send_to(lk, it.to_item(*src))
        else:
            self.host.send_to(lk, it.to_item_int(*src))

    def clear_all(self, lk: Link, msg: Any) -> None:
        """MISSION_CLEAR_ALL."""
        mtype = int(msg.mission_type)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype not in TYPES and mtype != M.MAV_MISSION_TYPE_ALL:
            self._ack(lk, *src, mtype, M.MAV_MISSION_UNSUPPORTED)
            return
        types = TYPES if mtype == M.MAV_MISSION_TYPE_ALL else (mtype,)
        if any(self._up[t] is not None for t in types):
            self._ack(lk, *src, mtype, M.MAV_MISSION_ERROR)
            return
        for t in types:
            self.plans.clear(t)
        self._ack(lk, *src, mtype, M.MAV_MISSION_ACCEPTED)
        for t in types:
            self.on_change(t)

    # ------------------------------------------------------------------ timers
    def update(self) -> None:
        """Re-request a late item; cancel an upload that went quiet (call every loop)."""
        now = self.host.wall_s()
        for mtype in TYPES:
            up = self._up[mtype]
            if up is None:
                continue
            if now - up.t_receive_s > UPLOAD_TIMEOUT_S:
                self._up[mtype] = None
                self.timeouts += 1
                self.host.statustext(f"{TYPE_NAMES[mtype].capitalize()} upload timeout",
                                     M.MAV_SEVERITY_WARNING, min_gap_s=0.0)
                self._ack(up.link, up.sysid, up.compid, mtype,
                          M.MAV_MISSION_OPERATION_CANCELLED)
            elif now - up.t_request_s > REQUEST_RETRY_S:
                self.retries += 1
                self._request(up, mtype)
