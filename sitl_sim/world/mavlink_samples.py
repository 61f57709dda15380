"""The world's reading of a real vehicle's MAVLink: truth samples and the streams it asks for.

Pure (no sockets, no clock reads): :mod:`sitl_sim.world.mavlink_truth` is the I/O around it.

* :func:`position_sample` -- a ``GLOBAL_POSITION_INT`` as the
  :class:`~sitl_sim.world.model.TruthSample` the world's model takes from ``truth/<I>``:
  ``lat``/``lon`` (degE7) in degrees, ``alt`` (mm above mean sea level, which ArduPilot SITL
  takes as the ellipsoid) in metres, course (degrees clockwise from north) and ground speed
  (m/s) from ``vx`` (north) and ``vy`` (east) in cm/s; the sample's time is given (the
  vehicle's ``time_boot_ms`` mapped onto the swarm clock by the caller). A message without
  a position gives None: ArduPilot sends GLOBAL_POSITION_INT before its first GPS fix,
  with its estimator dead-reckoning from latitude 0, longitude 0 (measured on ArduPlane
  4.6.2 SITL: ``lat`` 2969, ``lon`` -687 degE7), so a position within
  :data:`NO_FIX_DEG` of (0, 0) is taken as none.
* :func:`armed_of` -- the armed flag of an autopilot's HEARTBEAT (``base_mode``).
* :func:`sender_ok` -- the message comes from vehicle ``sysid``'s autopilot (component 1);
  anything else on the link is foreign.
* :class:`IntervalRequests` -- the ``MAV_CMD_SET_MESSAGE_INTERVAL`` requests of one link, one
  at a time (a COMMAND_ACK does not say which message's interval it answers): the next is
  sent when the last is answered, or retried after ``timeout_wall_s`` (``retries`` times,
  then counted as unanswered). A stock ArduPilot streams on SERIAL2 only what its ``SR2_*``
  parameters or such requests ask for, on its own clock (a SITL vehicle at speedup ``s``
  sends ``s`` times as often per wall second); an interval does not survive a reboot. The
  requests start again (:meth:`IntervalRequests.restart`) on each new link, after a reboot
  (``time_boot_ms`` back) and when no position came for ``silent_wall_s`` while the link is
  up. What the vehicle streams unasked and the world does not read (a stock ArduPlane sends
  some thirty messages a second of its clock on SERIAL2) is turned off, each message id once
  per round as it is first seen (:meth:`IntervalRequests.quiet`: interval -1, after the
  wanted requests; a refusal is only counted): at speedup 10 that halves what the world
  parses.
* :class:`LinkCounts` -- what one vehicle link counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_sim.world.model import TruthSample

#: MAVLink message ids the world reads
POSITION_ID = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
SYSTEM_TIME_ID = mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME
#: a reboot: the vehicle's ``time_boot_ms`` went back by more than this
REBOOT_BACK_MS = 1000
#: a GLOBAL_POSITION_INT this close (deg) to latitude 0, longitude 0 holds no position yet
NO_FIX_DEG = 0.01
#: messages never turned off: the world reads them, or they are not streams
NEVER_QUIET = frozenset({
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink2.MAVLINK_MSG_ID_STATUSTEXT, POSITION_ID, SYSTEM_TIME_ID,
})


def course_speed(vx_cms: float, vy_cms: float) -> tuple[float, float]:
    """Course (deg clockwise from north, [0, 360)) and ground speed (m/s) of a velocity
    north ``vx_cms`` and east ``vy_cms`` in cm/s."""
    course = math.degrees(math.atan2(vy_cms, vx_cms)) % 360.0
    return course, math.hypot(vx_cms, vy_cms) / 100.0


def position_sample(msg: Any, uav: int, t_s: float, armed: bool) -> TruthSample | None:
    """``msg`` (a GLOBAL_POSITION_INT) as vehicle ``uav``'s truth sample at swarm time
    ``t_s``; None when it holds no position yet (see the module docstring)."""
    lat_deg, lon_deg = msg.lat / 1e7, msg.lon / 1e7
    if abs(lat_deg) < NO_FIX_DEG and abs(lon_deg) < NO_FIX_DEG:
        return None
    course, speed = course_speed(float(msg.vx), float(msg.vy))
    return TruthSample(int(uav), float(t_s), lat_deg, lon_deg, msg.alt / 1000.0,
                       bool(armed), course, speed)


def armed_of(heartbeat: Any) -> bool:
    """The armed flag of an autopilot's HEARTBEAT."""
    return bool(int(heartbeat.base_mode) & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


def sender_ok(msg: Any, sysid: int) -> bool:
    """``msg`` comes from system ``sysid``'s autopilot (component 1)."""
    return bool(msg.get_srcSystem() == sysid
                and msg.get_srcComponent() == mavlink2.MAV_COMP_ID_AUTOPILOT1)


def wanted_intervals(position_hz: float, time_hz: float) -> tuple[tuple[int, float], ...]:
    """``(message id, interval_us)`` the world asks each vehicle for, in order:
    GLOBAL_POSITION_INT at ``position_hz`` and SYSTEM_TIME at ``time_hz`` (the vehicle's
    clock)."""
    return ((POSITION_ID, 1e6 / position_hz), (SYSTEM_TIME_ID, 1e6 / time_hz))


@dataclass
class LinkCounts:
    """What one vehicle link counted (plain integers; :meth:`as_dict` for reports)."""

    connects: int = 0
    connect_failures: int = 0
    lost: int = 0
    heartbeats: int = 0
    positions: int = 0
    times: int = 0
    samples: int = 0
    no_position: int = 0
    foreign: int = 0
    rx_errors: int = 0
    requests_sent: int = 0
    streams_asked: int = 0
    streams_refused: int = 0
    streams_unanswered: int = 0
    streams_reasked: int = 0
    streams_quieted: int = 0
    quiet_refused: int = 0
    reboots: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(vars(self))


@dataclass
class _Pending:
    msg_id: int
    interval_us: float
    tries: int = 0
    sent_wall: float = -math.inf


@dataclass
class IntervalRequests:
    """The interval requests of one link, one at a time (see the module docstring)."""

    wanted: tuple[tuple[int, float], ...]
    counts: LinkCounts
    timeout_wall_s: float = 0.5
    retries: int = 3
    silent_wall_s: float = 3.0
    #: message id -> MAV_RESULT of the requests refused in this round
    refused: dict[int, int] = field(default_factory=dict)
    _queue: list[_Pending] = field(default_factory=list)
    _quieted: set[int] = field(default_factory=set)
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
        self._quieted = set()
        self._last_pos_wall = wall

    def quiet(self, msg_id: int) -> bool:
        """A message the world does not read arrived: ask for it to stop (once per round,
        after what is queued); True when a request was queued."""
        if msg_id in self._quieted or msg_id in NEVER_QUIET or \
                any(msg_id == mid for mid, _ in self.wanted):
            return False
        self._quieted.add(msg_id)
        self._queue.append(_Pending(msg_id, -1.0))
        return True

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
                self.counts.requests_sent += 1
                return head.msg_id, head.interval_us
            return None
        return None

    def on_ack(self, result: int) -> tuple[int, float] | None:
        """The COMMAND_ACK of ``SET_MESSAGE_INTERVAL``: it answers the request in flight.
        Returns the refused request ``(message id, interval_us)`` of a wanted stream, else
        None (a refused :meth:`quiet` is only counted)."""
        if not self._queue or self._queue[0].tries == 0:
            return None  # not ours (a late duplicate)
        head = self._queue.pop(0)
        if head.interval_us < 0:
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                self.counts.streams_quieted += 1
            else:
                self.counts.quiet_refused += 1
            return None
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            self.counts.streams_asked += 1
            return None
        self.counts.streams_refused += 1
        self.refused[head.msg_id] = int(result)
        return head.msg_id, head.interval_us

    def on_boot_time(self, time_boot_ms: int, wall: float) -> bool:
        """A ``time_boot_ms`` arrived; True when it shows a reboot (the requests start
        again, counted)."""
        last, self._last_boot_ms = self._last_boot_ms, int(time_boot_ms)
        if last is not None and time_boot_ms < last - REBOOT_BACK_MS:
            self.counts.reboots += 1
            self.counts.streams_reasked += 1
            self.restart(wall)
            return True
        return False

    def on_position(self, wall: float) -> None:
        """A position arrived (the stream is alive)."""
        self._last_pos_wall = wall

    def check_silence(self, wall: float) -> bool:
        """No position for ``silent_wall_s`` with every request answered: ask again (True)."""
        if self.done and wall - self._last_pos_wall > self.silent_wall_s:
            self.counts.streams_reasked += 1
            self.restart(wall)
            return True
        return False
