"""The telemetry the agent asks its vehicle for, and the streams it turns off.

A real ArduPilot sends on a link only what that link's ``SRn_*`` parameters or a
``MAV_CMD_SET_MESSAGE_INTERVAL`` ask for (``GCS_MAVLINK::set_message_interval``: ACCEPTED;
4.6.2 answers DENIED for an id it has no message for): a stock ArduCopter sends nothing but
HEARTBEAT on SERIAL1, a stock ArduPlane one position a second. So the agent asks for what it reads
-- ``GLOBAL_POSITION_INT`` at ``position_rate_hz`` and ``MISSION_CURRENT`` once a second (the
fence's id) -- and, with ``quiet_streams``, turns off what it does not read
(:data:`UNREAD_STREAMS`, interval -1). The intervals run on the vehicle's own clock (a SITL
vehicle at speedup ``s`` sends ``s`` times as often per wall second).

:class:`StreamRequests` is the pure part: the requests go one at a time, because a
COMMAND_ACK does not say which message's interval it answers; the next is sent when the last
is answered, or retried after ``timeout_wall_s`` (``retries`` times, then counted as
unanswered). It starts again (:meth:`StreamRequests.restart`) on each new link, when the
vehicle rebooted (its ``time_boot_ms`` went back: intervals do not survive a reboot) and when
no position came for ``silent_wall_s`` while the link is up (a stream a ground station turned
off, or a lost request).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from autonomy.agent.counters import StreamCounts

#: telemetry the agent never reads; with ``quiet_streams`` it is turned off on its link
UNREAD_STREAMS = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION, mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
)
#: a reboot: the vehicle's ``time_boot_ms`` went back by more than this
REBOOT_BACK_MS = 1000


def wanted_intervals(position_rate_hz: float, quiet: bool) -> tuple[tuple[int, float], ...]:
    """``(message id, interval_us)`` to ask for, in order: what the agent reads, then (with
    ``quiet``) -1 for each unread stream."""
    read = ((mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6 / position_rate_hz),
            (mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT, 1e6))
    off = tuple((mid, -1.0) for mid in UNREAD_STREAMS) if quiet else ()
    return read + off


@dataclass
class _Pending:
    msg_id: int
    interval_us: float
    tries: int = 0
    sent_wall: float = -math.inf


@dataclass
class StreamRequests:
    """The interval requests of one link, one at a time (see the module docstring).

    ``wanted`` is :func:`wanted_intervals`' list; ``counts`` the link's stream tally.
    """

    wanted: tuple[tuple[int, float], ...]
    counts: StreamCounts
    timeout_wall_s: float = 0.5
    retries: int = 3
    silent_wall_s: float = 5.0
    #: the message ids whose request the vehicle refused, with its result (last round)
    refused: dict[int, int] = field(default_factory=dict)
    _queue: list[_Pending] = field(default_factory=list)
    _last_boot_ms: int | None = None
    _last_pos_wall: float = -math.inf

    @property
    def done(self) -> bool:
        """Every request of this round answered (or given up)."""
        return not self._queue

    def restart(self, wall: float) -> None:
        """Ask for everything again from the first request (a new link, a reboot)."""
        self._queue = [_Pending(mid, iv) for mid, iv in self.wanted]
        self.refused = {}
        self._last_pos_wall = wall

    def due(self, wall: float) -> tuple[int, float] | None:
        """The request to send now, ``(message id, interval_us)``, or None (waiting for an
        ACK, or nothing left). A request unanswered after its retries is dropped, counted."""
        while self._queue:
            head = self._queue[0]
            if head.tries == 0 or wall - head.sent_wall >= self.timeout_wall_s:
                if head.tries > self.retries:
                    self.counts.streams_unanswered += 1
                    self._queue.pop(0)
                    continue
                head.tries += 1
                head.sent_wall = wall
                return head.msg_id, head.interval_us
            return None
        return None

    def on_ack(self, result: int) -> tuple[int, float] | None:
        """The COMMAND_ACK of ``SET_MESSAGE_INTERVAL``: it answers the request in flight.
        Returns the refused request ``(message id, interval_us)``, else None."""
        if not self._queue or self._queue[0].tries == 0:
            return None  # not ours (another client's request, or a late duplicate)
        head = self._queue.pop(0)
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            if head.interval_us < 0:
                self.counts.streams_quieted += 1
            else:
                self.counts.streams_asked += 1
            return None
        self.counts.streams_refused += 1
        self.refused[head.msg_id] = int(result)
        return head.msg_id, head.interval_us

    def on_position(self, time_boot_ms: int, wall: float) -> bool:
        """A position arrived; True when it shows a reboot (the requests start again)."""
        self._last_pos_wall = wall
        last, self._last_boot_ms = self._last_boot_ms, int(time_boot_ms)
        if last is not None and time_boot_ms < last - REBOOT_BACK_MS:
            self.counts.streams_reasked += 1
            self.restart(wall)
            return True
        return False

    def check_silence(self, wall: float) -> bool:
        """No position for ``silent_wall_s`` with every request answered: ask again (True)."""
        if self.done and wall - self._last_pos_wall > self.silent_wall_s:
            self.counts.streams_reasked += 1
            self.restart(wall)
            return True
        return False
