"""The world's truth source for real vehicles: each vehicle's position over its own MAVLink link.

A real ArduPilot does not publish ``truth/<I>``; :class:`MavlinkTruth` reads what the world's
model needs from each vehicle's SERIAL2 instead (ArduPilot SITL's ``tcp:127.0.0.1:<base + 3 +
10 * I>``, ``base`` = instance 0's SERIAL0 port; vehicle ``I`` is system ``I + 1``):

* one TCP link per vehicle (:class:`~protocol.mavlink.transport.MavConnection` carrying its
  own :class:`~protocol.mavlink.link.MavLink`, system :data:`WORLD_SYSID`, component
  :data:`WORLD_COMPONENT`), opened again with a doubling back-off
  (``backoff_min_wall_s`` .. ``backoff_max_wall_s``) while the instance is not up or after
  it dropped the link;
* on each new link (and after a reboot, or a silent position stream) it asks for
  GLOBAL_POSITION_INT at ``position_hz`` and SYSTEM_TIME at ``time_hz`` of the vehicle's
  clock with ``MAV_CMD_SET_MESSAGE_INTERVAL``, one request per ACK
  (:class:`~sitl_sim.world.mavlink_samples.IntervalRequests`; a refusal is logged and
  counted), and turns off every other stream of the vehicle's as it first sees it;
* every ``time_boot_ms`` (SYSTEM_TIME, GLOBAL_POSITION_INT) goes to the time source
  (:class:`TimeSource`: a :class:`~protocol.vehicle_clock.VehicleClock`, which maps it onto
  the swarm clock by the vehicle's own offset, or :class:`ReceiptTime`, the world clock's
  time at receipt), with the wall time the bytes arrived;
* each GLOBAL_POSITION_INT with the last HEARTBEAT's armed flag becomes a
  :class:`~sitl_sim.world.model.TruthSample`
  (:func:`~sitl_sim.world.mavlink_samples.position_sample`) handed to ``sink`` (the world
  process's queue).

Bad input is dropped and counted per link (:class:`~sitl_sim.world.mavlink_samples.LinkCounts`),
never fatal: bytes the parser rejects (``rx_errors``), messages from another system or
component (``foreign``), positions before the vehicle has one (``no_position``).
One thread serves every link (``select`` over their sockets), a round at most every
``min_poll_wall_s`` (what arrives meanwhile is read at once: fewer wake-ups, measured 8 ->
6 % of a core for three ArduPlanes at speedup 10, for at most that much more latency);
:meth:`MavlinkTruth.poll` is one round of it, for tests.
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any, Protocol

from protocol.clock import Clock
from protocol.errors import MavlinkError
from protocol.mavlink import MavConnection, MavLink, command_long, mavlink2
from sitl_sim.world.mavlink_samples import (
    IntervalRequests,
    LinkCounts,
    armed_of,
    position_sample,
    sender_ok,
    wanted_intervals,
)
from sitl_sim.world.model import TruthSample

log = logging.getLogger(__name__)

#: the world reads as a ground station would (SYSID_MYGCS's default), from a component of
#: its own so that the vehicle's answers are routed to its link only
WORLD_SYSID = 255
WORLD_COMPONENT = mavlink2.MAV_COMP_ID_USER1
#: ArduPilot SITL's SERIAL2 is SERIAL0's port + 3; each instance adds 10
SERIAL2_OFFSET = 3
INSTANCE_STRIDE = 10


class TimeSource(Protocol):
    """Where a vehicle's ``time_boot_ms`` goes: it returns the sample's swarm time."""

    def observe(self, uav: int, boot_s: float, wall_s: float | None = None) -> float: ...


class ReceiptTime:
    """A time source for a clock that does not follow the vehicles: a sample is at the
    clock's time when it was received."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock

    def observe(self, uav: int, boot_s: float, wall_s: float | None = None) -> float:  # noqa: ARG002
        return self.clock.now_s()


def serial2_port(base_port: int, uav: int) -> int:
    """The TCP port of vehicle ``uav``'s SERIAL2 (ArduPilot SITL's layout)."""
    return base_port + SERIAL2_OFFSET + INSTANCE_STRIDE * uav


class _VehicleLink:
    """One vehicle's link and its state (the reader thread's only)."""

    def __init__(self, uav: int, url: str, requests: IntervalRequests, counts: LinkCounts,
                 backoff_min_wall_s: float) -> None:
        self.uav = uav
        self.sysid = uav + 1
        self.url = url
        self.conn: MavConnection | None = None
        self.next_try_wall = -float("inf")
        self.backoff_wall_s = backoff_min_wall_s
        self.requests = requests
        self.counts = counts
        self.armed = False
        self._rx_errors_closed = 0

    def rx_errors(self) -> int:
        live = self.conn.link.rx_errors if self.conn is not None else 0
        return self._rx_errors_closed + live

    def drop(self) -> None:
        if self.conn is not None:
            self._rx_errors_closed += self.conn.link.rx_errors
            with contextlib.suppress(Exception):
                self.conn.close()
        self.conn = None


class MavlinkTruth:
    """The truth of vehicles ``uav_ids`` over MAVLink (see the module docstring).

    ``times`` maps boot times onto the swarm clock; ``sink`` takes each truth sample (it is
    called on the reader thread: it must only queue). Call :meth:`start`, then
    :meth:`close`.
    """

    def __init__(
        self,
        uav_ids: Iterable[int],
        times: TimeSource,
        sink: Callable[[TruthSample], None],
        *,
        base_port: int = 5760,
        host: str = "127.0.0.1",
        position_hz: float = 10.0,
        time_hz: float = 4.0,
        backoff_min_wall_s: float = 0.2,
        backoff_max_wall_s: float = 5.0,
        min_poll_wall_s: float = 0.005,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (position_hz > 0 and time_hz > 0):
            raise MavlinkError(f"stream rates must be > 0 (got {position_hz}, {time_hz} Hz)")
        self.times = times
        self.sink = sink
        self.base_port = int(base_port)
        self.backoff_min_wall_s = float(backoff_min_wall_s)
        self.backoff_max_wall_s = float(backoff_max_wall_s)
        self.min_poll_wall_s = float(min_poll_wall_s)
        self._wall = wall
        wanted = wanted_intervals(position_hz, time_hz)
        self.links: dict[int, _VehicleLink] = {}
        for u in sorted({int(u) for u in uav_ids}):
            counts = LinkCounts()
            url = f"tcp:{host}:{serial2_port(self.base_port, u)}"
            self.links[u] = _VehicleLink(u, url, IntervalRequests(wanted, counts), counts,
                                         self.backoff_min_wall_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.internal_errors = 0
        self._warned: Counter[str] = Counter()

    # --- links ----------------------------------------------------------------------------

    def _connect(self, lk: _VehicleLink, now: float) -> None:
        try:
            lk.conn = MavConnection(lk.url, MavLink(WORLD_SYSID, WORLD_COMPONENT,
                                                    name=f"world-uav{lk.uav}"))
        except MavlinkError as exc:
            lk.counts.connect_failures += 1
            lk.next_try_wall = now + lk.backoff_wall_s
            lk.backoff_wall_s = min(2.0 * lk.backoff_wall_s, self.backoff_max_wall_s)
            if lk.counts.connect_failures in (1, 10) or lk.counts.connect_failures % 100 == 0:
                log.info("uav %d: %s (try %d, again in %.1f s)", lk.uav, exc,
                         lk.counts.connect_failures, lk.next_try_wall - now)
            return
        lk.counts.connects += 1
        lk.backoff_wall_s = self.backoff_min_wall_s
        lk.armed = False
        lk.requests.restart(now)
        log.info("uav %d: reading %s", lk.uav, lk.url)

    def _lost(self, lk: _VehicleLink, now: float) -> None:
        lk.counts.lost += 1
        lk.drop()
        lk.next_try_wall = now + lk.backoff_wall_s
        log.warning("uav %d: %s lost; reconnecting", lk.uav, lk.url)

    def _warn(self, what: str, msg: str, *a: object) -> None:
        self._warned[what] += 1
        n = self._warned[what]
        if n <= 5 or n % 100 == 0:
            log.warning(msg + " (#%d)", *a, n)

    # --- messages -------------------------------------------------------------------------

    def _boot(self, lk: _VehicleLink, time_boot_ms: int, wall: float) -> float:
        if lk.requests.on_boot_time(int(time_boot_ms), wall):
            log.warning("uav %d rebooted (time_boot_ms %d): asking for its streams again",
                        lk.uav, time_boot_ms)
        return self.times.observe(lk.uav, time_boot_ms / 1000.0, wall)

    def handle(self, lk: _VehicleLink, msg: Any, wall: float) -> None:
        """One message of vehicle ``lk``'s link, received at ``wall``."""
        c = lk.counts
        if not sender_ok(msg, lk.sysid):
            c.foreign += 1
            self._warn("foreign", "uav %d: dropped a %s from %d/%d (expected %d/1)", lk.uav,
                       msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), lk.sysid)
            return
        t = msg.get_type()
        lk.requests.quiet(msg.get_msgId())
        if t == "GLOBAL_POSITION_INT":
            c.positions += 1
            lk.requests.on_position(wall)
            t_s = self._boot(lk, msg.time_boot_ms, wall)
            s = position_sample(msg, lk.uav, t_s, lk.armed)
            if s is None:
                c.no_position += 1
                return
            c.samples += 1
            self.sink(s)
        elif t == "SYSTEM_TIME":
            c.times += 1
            self._boot(lk, msg.time_boot_ms, wall)
        elif t == "HEARTBEAT":
            if msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                c.heartbeats += 1
                lk.armed = armed_of(msg)
        elif t == "COMMAND_ACK" and msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            refused = lk.requests.on_ack(int(msg.result))
            if refused is not None:
                self._warn("refused", "uav %d refused SET_MESSAGE_INTERVAL %d at %.0f us: "
                           "MAV_RESULT %d", lk.uav, refused[0], refused[1], int(msg.result))

    def _request(self, lk: _VehicleLink, now: float) -> None:
        assert lk.conn is not None
        lk.requests.check_silence(now)
        due = lk.requests.due(now)
        if due is not None:
            lk.conn.send(command_long(lk.sysid, mavlink2.MAV_COMP_ID_AUTOPILOT1,
                                      mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, due[0], due[1]))

    # --- the loop -------------------------------------------------------------------------

    def poll(self, timeout_s: float = 0.05) -> int:
        """One round: open the links that are due, read what arrives within ``timeout_s``
        wall seconds, send the requests due; returns the messages read."""
        now = self._wall()
        for lk in self.links.values():
            if lk.conn is None and now >= lk.next_try_wall:
                self._connect(lk, now)
        fds: dict[int, _VehicleLink] = {}
        for lk in self.links.values():
            if lk.conn is not None:
                fd = lk.conn.fileno()
                if fd >= 0:
                    fds[fd] = lk
        waits = [lk.next_try_wall - now for lk in self.links.values() if lk.conn is None]
        wait = max(0.0, min([timeout_s, *waits]))
        n = 0
        if not fds:
            self._stop.wait(wait)
        else:
            try:
                ready, _, _ = select.select(list(fds), [], [], wait)
            except (OSError, ValueError):
                ready = []
            wall = self._wall()
            for fd in ready:
                lk = fds[fd]
                assert lk.conn is not None
                msgs = lk.conn.recv(0.0)
                for m in msgs:
                    self.handle(lk, m, wall)
                n += len(msgs)
                if lk.conn.lost:
                    self._lost(lk, wall)
        now = self._wall()
        for lk in self.links.values():
            if lk.conn is not None:
                self._request(lk, now)
                lk.counts.rx_errors = lk.rx_errors()
        return n

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = self._wall()
            try:
                self.poll()
            except Exception:  # a bug must not stop the world's truth
                self.internal_errors += 1
                log.exception("MAVLink truth round failed")
                self._stop.wait(0.1)
            left = self.min_poll_wall_s - (self._wall() - t0)
            if left > 0:
                self._stop.wait(left)

    def start(self) -> MavlinkTruth:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mavlink-truth",
                                            daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and close every link (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for lk in self.links.values():
            lk.counts.rx_errors = lk.rx_errors()
            lk.drop()

    def stats(self) -> dict[str, Any]:
        """Per vehicle: its link, whether it is up, its armed flag, its counters and the
        stream requests it refused; the totals of the counters."""
        per: dict[str, Any] = {}
        total: Counter[str] = Counter()
        for u, lk in self.links.items():
            counts = lk.counts.as_dict()
            total.update(counts)
            per[str(u)] = {"url": lk.url, "connected": lk.conn is not None,
                           "armed": lk.armed, **counts,
                           "refused": {str(k): v for k, v in lk.requests.refused.items()}}
        return {"base_port": self.base_port, "vehicles": per, "total": dict(total),
                "internal_errors": self.internal_errors}
