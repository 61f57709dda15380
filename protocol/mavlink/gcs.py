"""A minimal scripted ground station over one MAVLink link: wait, command, mode, launch.

What a test, a benchmark or the launcher's checks need to talk to a vehicle the way a
ground station does (sysid 255, component 190 by default), over
:class:`~protocol.mavlink.transport.MavConnection` and pymavlink's parser:

* :meth:`GroundStation.wait` -- the next message of a type matching a predicate, in order
  of arrival (messages read while waiting are kept for the next call);
* :meth:`GroundStation.command` -- one ``COMMAND_LONG`` and its ``COMMAND_ACK`` result;
  :meth:`GroundStation.command_accepted` -- re-sent until accepted (a vehicle that is
  still starting), as ground stations retry;
* :meth:`GroundStation.mode`, :meth:`GroundStation.launch` (arm, GUIDED, take off);
* :meth:`GroundStation.pump` -- read what has arrived and only record it: the last
  message of each type, the autopilot's last HEARTBEAT, COMMAND_ACKs and STATUSTEXTs.

Time is wall time: these are bounded waits for a real process on a real socket.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from functools import partial
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MavlinkError
from protocol.mavlink.commands import command_long, text_of
from protocol.mavlink.link import MavLink
from protocol.mavlink.modes import mode_number
from protocol.mavlink.transport import MavConnection

__all__ = ["GroundStation", "GroundStationTimeout"]

GCS_SYSID = 255
GCS_COMPONENT = mavlink2.MAV_COMP_ID_MISSIONPLANNER  # 190


class GroundStationTimeout(MavlinkError):
    """The vehicle did not send what was waited for in time."""


class GroundStation:
    """One scripted ground station on one vehicle link (``url``: MAVProxy style).

    ``kind`` (``"plane"`` or ``"copter"``) names the mode table for :meth:`mode`;
    ``target_system`` is the vehicle's sysid.
    """

    def __init__(
        self,
        url: str,
        *,
        kind: str = "plane",
        target_system: int = 1,
        sysid: int = GCS_SYSID,
        compid: int = GCS_COMPONENT,
        signing_key: bytes | None = None,
        name: str = "gcs",
    ) -> None:
        self.kind = kind
        self.target_system = int(target_system)
        self.link = MavLink(sysid, compid, name=name, signing_key=signing_key,
                            signing_unix_s=time.time())
        self.conn = MavConnection(url, self.link)
        #: the last message of each type read so far
        self.last: dict[str, Any] = {}
        #: the autopilot's (component 1) last HEARTBEAT
        self.hb: Any = None
        #: ``(command, result)`` of every COMMAND_ACK read, in order
        self.acks: list[tuple[int, int]] = []
        #: the text of every STATUSTEXT read, in order
        self.texts: list[str] = []
        self._pending: deque[Any] = deque()

    # ------------------------------------------------------------------ reading
    def _record(self, msgs: list[Any]) -> list[Any]:
        for m in msgs:
            t = m.get_type()
            self.last[t] = m
            if t == "HEARTBEAT" and m.get_srcComponent() == mavlink2.MAV_COMP_ID_AUTOPILOT1:
                self.hb = m
            elif t == "COMMAND_ACK":
                self.acks.append((m.command, m.result))
            elif t == "STATUSTEXT":
                self.texts.append(text_of(m.text))
        return msgs

    def pump(self, timeout_s: float = 0.05) -> list[Any]:
        """Read what arrives within ``timeout_s`` and record it (not kept for :meth:`wait`)."""
        return self._record(self.conn.recv(timeout_s))

    def wait(self, mtype: str, pred: Callable[[Any], bool] = lambda m: True,
             timeout_s: float = 5.0) -> Any:
        """The next ``mtype`` message for which ``pred`` holds; raises
        :class:`GroundStationTimeout` after ``timeout_s`` wall seconds."""
        deadline = time.monotonic() + timeout_s
        while True:
            while self._pending:
                m = self._pending.popleft()
                if m.get_type() == mtype and pred(m):
                    return m
            if time.monotonic() >= deadline:
                break
            self._pending.extend(self._record(self.conn.recv(0.05)))
        raise GroundStationTimeout(f"no matching {mtype} within {timeout_s} s; last seen: "
                                   f"{sorted(self.last)}")

    def wait_until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Pump until ``pred()`` holds (True) or ``timeout_s`` passes (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump(0.05)
            if pred():
                return True
        return False

    def collect(self, duration_s: float) -> list[Any]:
        """Every message read for ``duration_s`` (after the ones still kept for :meth:`wait`)."""
        out: list[Any] = list(self._pending)
        self._pending.clear()
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            out += self._record(self.conn.recv(0.02))
        return out

    def text(self, needle: str, timeout_s: float = 5.0) -> str:
        """The first STATUSTEXT containing ``needle`` not returned before (waits for it)."""
        for i, t in enumerate(self.texts):
            if needle in t:
                del self.texts[: i + 1]
                return t
        m = self.wait("STATUSTEXT", lambda m: needle in text_of(m.text), timeout_s)
        t = text_of(m.text)
        del self.texts[: self.texts.index(t) + 1]
        return t

    # ------------------------------------------------------------------ commanding
    def send(self, msg: Any) -> bool:
        """Send one message; False if the link has no peer right now."""
        return self.conn.send(msg)

    def command(self, cmd: int, *params: float, sysid: int | None = None,
                timeout_s: float = 3.0) -> int:
        """Send ``COMMAND_LONG`` ``cmd`` once; its ``COMMAND_ACK`` result (MAV_RESULT)."""
        ts = self.target_system if sysid is None else sysid
        self.send(command_long(ts, mavlink2.MAV_COMP_ID_AUTOPILOT1, cmd, *params))
        return int(self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s).result)

    def command_int(self, msg: Any, timeout_s: float = 3.0) -> int:
        """Send a ready ``COMMAND_INT`` once; its ``COMMAND_ACK`` result."""
        self.send(msg)
        return int(self.wait("COMMAND_ACK", lambda m: m.command == msg.command,
                             timeout_s).result)

    def command_accepted(self, cmd: int, *params: float, timeout_s: float = 10.0) -> bool:
        """Re-send ``cmd`` every 0.5 s until it is ACCEPTED (True) or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.acks.clear()
            self.send(command_long(self.target_system, mavlink2.MAV_COMP_ID_AUTOPILOT1, cmd,
                                   *params))
            if self.wait_until(lambda: any(c == cmd for c, _ in self.acks), 0.5):
                if [r for c, r in self.acks if c == cmd][-1] == mavlink2.MAV_RESULT_ACCEPTED:
                    return True
        return False

    def mode(self, name: str) -> bool:
        """Switch the vehicle to mode ``name`` (DO_SET_MODE); True once accepted."""
        return self.command_accepted(mavlink2.MAV_CMD_DO_SET_MODE, 1,
                                     mode_number(name, self.kind))

    def launch(self, alt_m: float = 100.0, timeout_s: float = 10.0) -> None:
        """Arm, GUIDED, take off to ``alt_m``; raises :class:`GroundStationTimeout` on a
        step that is not accepted in time."""
        if not self.wait_until(lambda: self.hb is not None, timeout_s):
            raise GroundStationTimeout("no vehicle HEARTBEAT")
        for what, ok in (
            ("arming", lambda: self.command_accepted(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)),
            ("GUIDED", lambda: self.mode("GUIDED")),
            ("takeoff", lambda: self.command_accepted(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0,
                                                      0, 0, alt_m)),
        ):
            if not ok():
                raise GroundStationTimeout(f"{what} was not accepted")

    # ------------------------------------------------------------------ mission protocol
    def upload_plan(self, mission_type: int, items: list[Any], timeout_s: float = 5.0) -> int:
        """Upload ``items`` (MISSION_ITEM_INT messages, ``seq`` 0..n-1) as the plan of
        ``mission_type``, answering each item request; the final MISSION_ACK's result
        (MAV_MISSION_RESULT). Raises :class:`GroundStationTimeout` if the vehicle goes quiet."""
        ts = self.target_system
        comp = mavlink2.MAV_COMP_ID_AUTOPILOT1
        self.send(mavlink2.MAVLink_mission_count_message(ts, comp, len(items), mission_type))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self._record(self.conn.recv(0.05)):
                t = m.get_type()
                if t == "MISSION_ACK" and m.mission_type == mission_type:
                    return int(m.type)
                if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and \
                        m.mission_type == mission_type and 0 <= m.seq < len(items):
                    it = items[m.seq]
                    it.target_system, it.target_component = ts, comp
                    self.send(it)
                    deadline = time.monotonic() + timeout_s
                else:
                    self._pending.append(m)
        raise GroundStationTimeout(f"plan upload (type {mission_type}): no MISSION_ACK")

    def download_plan(self, mission_type: int, timeout_s: float = 5.0) -> list[Any]:
        """The vehicle's plan of ``mission_type``: its MISSION_ITEM_INTs in order (the
        download ends with MISSION_ACK ACCEPTED, as a GCS ends it)."""
        ts = self.target_system
        comp = mavlink2.MAV_COMP_ID_AUTOPILOT1
        self.send(mavlink2.MAVLink_mission_request_list_message(ts, comp, mission_type))
        n = int(self.wait("MISSION_COUNT", lambda m: m.mission_type == mission_type,
                          timeout_s).count)
        out: list[Any] = []
        for seq in range(n):
            self.send(mavlink2.MAVLink_mission_request_int_message(ts, comp, seq,
                                                                     mission_type))
            out.append(self.wait("MISSION_ITEM_INT", partial(_is_item, seq=seq,
                                                             mission_type=mission_type),
                                 timeout_s))
        self.send(mavlink2.MAVLink_mission_ack_message(
            ts, comp, mavlink2.MAV_MISSION_ACCEPTED, mission_type))
        return out

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _is_item(m: Any, *, seq: int, mission_type: int) -> bool:
    """Is ``m`` (a MISSION_ITEM_INT) item ``seq`` of a plan of ``mission_type``?"""
    return bool(m.seq == seq and m.mission_type == mission_type)
