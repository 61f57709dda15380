"""One simulated clock for a whole swarm of processes, shared over Zenoh.

* :class:`ClockMaster` (in the world process) owns a clock: a
  :class:`~protocol.clock.ScaledClock`, a :class:`~protocol.clock.SystemClock` or a
  :class:`~protocol.vehicle_clock.VehicleClock`.
  It publishes a ``ClockTick`` on the mission's ``clock`` key at a steady wall rate
  (``tick_hz``) and at once on every hold or release, and it subscribes to
  ``clock/hold/*`` so that remote holders freeze it.
* :class:`ClockFollower` (in every other process) implements the
  :class:`~protocol.clock.Clock` protocol from the received ticks.

Follower semantics
------------------
Between ticks the follower extrapolates along the tick line ``sim = offset + wall *
speedup``, where ``offset`` is the largest ``tick.sim - wall_at_receipt * speedup`` of
the ticks of the last ``filter_wall_s`` (receipt delays only ever lower a tick's offset,
so the least-delayed tick is the best estimate); a tick flagged *paused* (the master is
held) freezes it at the tick's time. Extrapolation is capped at
``max_extrapolate_wall_s`` past the last tick, so a follower whose master died stops
instead of running on alone. Its time never goes backwards: a tick that lands behind
what the follower already returned is absorbed by holding the returned value until the
tick's line catches up. Before the first tick ``now_s()`` is 0 and ``sleep_until`` waits.
The error against the master is about the smallest one-way latency times the
speedup: a fraction of a millisecond of wall time against a 25 s decision step
(``tests/protocol/test_shared_clock.py`` measures it; ``-s`` prints the figures, and
``docs/results/README.md`` keeps them).

Lockstep
--------
In lockstep mode a vehicle that reaches its decision point (its current guided target)
calls ``clock.hold(name)`` and ``clock.release(name)`` when the next setpoint arrives.
On a follower that freezes its own time at once and publishes a ``ClockHold`` on
``clock/hold/<uav>``; the master then holds the shared clock (and says so in its next
tick, sent immediately). Every hold is bounded: the master's ScaledClock drops a hold
older than ``max_hold_wall_s`` and counts it (:attr:`ClockMaster.hold_timeouts`, per UAV
in :meth:`ClockMaster.stats`, logged as a warning); a follower's local freeze has the
same bound. A master not in lockstep mode ignores remote holds and counts them.
Between decision points the clock still runs on wall time at ``speedup``, so lockstep
removes the dependence of *decisions* on agent latency, not every timing effect: a hold
reaches the master about one latency (x speedup) after the vehicle froze its own clock.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from protocol.clock import MasterClock, StopFlag
from protocol.errors import ClockError, KeyExprError, MessageError
from protocol.keys import KeySpace, Kind
from protocol.messages import ClockHold, ClockTick, HoldReason, decode, encode

log = logging.getLogger(__name__)

US = 1_000_000


def _us(t_s: float) -> int:
    return int(round(t_s * US))


class ClockMaster:
    """The swarm's clock master: a clock (a ScaledClock, a SystemClock, a
    :class:`~protocol.vehicle_clock.VehicleClock`) published over Zenoh.

    It implements the :class:`~protocol.clock.Clock` protocol itself (the world reads
    time from it). ``uav_ids``: if given, holds from other UAVs are rejected (counted).
    Call :meth:`start` to begin ticking and :meth:`close` to stop (it does not close
    ``session``).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        clock: MasterClock,
        *,
        lockstep: bool = False,
        tick_hz: float = 50.0,
        uav_ids: Iterable[int] | None = None,
    ) -> None:
        if not tick_hz > 0:
            raise ValueError(f"tick_hz must be > 0, got {tick_hz}")
        self.clock = clock
        self.keys = keys
        self.lockstep = bool(lockstep)
        self.uav_ids = None if uav_ids is None else frozenset(int(u) for u in uav_ids)
        self.tick_period_wall_s = 1.0 / float(tick_hz)
        self._session = session
        self._lock = threading.Lock()
        self._kick = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self._remote: dict[int, float] = {}  # uav -> wall time its hold started
        self._wall: Callable[[], float] = getattr(clock, "_wall", time.monotonic)
        self._seen_timeouts = clock.hold_timeouts
        self.timeouts_by_uav: Counter[int] = Counter()
        self.rejected: Counter[str] = Counter()
        self.remote_holds = 0
        self.remote_releases = 0
        self.ignored_holds = 0
        self.ticks_sent = 0
        self._pub = session.declare_publisher(
            keys.clock(),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._sub = session.declare_subscriber(keys.wildcard(Kind.CLOCK_HOLD), self._on_hold)

    # --- Clock protocol ------------------------------------------------------------------

    @property
    def speedup(self) -> float:
        return self.clock.speedup

    def now_s(self) -> float:
        return self.clock.now_s()

    def sleep_until(self, t_s: float, stop: StopFlag | None = None) -> bool:
        return self.clock.sleep_until(t_s, stop)

    def hold(self, holder: str) -> None:
        self.clock.hold(holder)
        self._kick.set()

    def release(self, holder: str) -> None:
        self.clock.release(holder)
        self._kick.set()

    @property
    def hold_timeouts(self) -> int:
        """Holds (local or remote) that were dropped for lasting over ``max_hold_wall_s``."""
        return self.clock.hold_timeouts

    # --- remote holds --------------------------------------------------------------------

    def _on_hold(self, sample: zenoh.Sample) -> None:
        try:
            key_uav = self.keys.parse(str(sample.key_expr)).uav
            msg = decode(sample.payload.to_bytes())
        except (KeyExprError, MessageError) as exc:
            self.rejected["decode"] += 1
            log.warning("dropped a bad clock hold on %s: %s", sample.key_expr, exc)
            return
        if not isinstance(msg, ClockHold):
            self.rejected["wrong_type"] += 1
            log.warning("dropped a %s on %s", type(msg).__name__, sample.key_expr)
            return
        if msg.uav != key_uav:
            self.rejected["key_mismatch"] += 1
            log.warning("dropped a clock hold of uav %s on %s", msg.uav, sample.key_expr)
            return
        if self.uav_ids is not None and msg.uav not in self.uav_ids:
            self.rejected["unknown_uav"] += 1
            log.warning("dropped a clock hold from unknown uav %d", msg.uav)
            return
        if not self.lockstep:
            if msg.hold:
                self.ignored_holds += 1
                log.info("uav %d asked to hold the clock; not in lockstep mode, ignored", msg.uav)
            return
        name = f"uav{msg.uav}"
        with self._lock:
            if msg.hold:
                if msg.uav not in self._remote:
                    self._remote[msg.uav] = self._wall()
                    self.remote_holds += 1
                self.clock.hold(name)
            else:
                if self._remote.pop(msg.uav, None) is not None:
                    self.remote_releases += 1
                self.clock.release(name)
        log.debug("uav %d %s the clock (%s)", msg.uav, "holds" if msg.hold else "releases",
                  msg.reason.name)
        self._kick.set()

    def _check_timeouts(self) -> None:
        n = self.clock.hold_timeouts
        if n == self._seen_timeouts:
            return
        with self._lock:
            w = self._wall()
            late = [u for u, t0 in self._remote.items()
                    if w - t0 > self.clock.max_hold_wall_s]
            for u in late:
                del self._remote[u]
                self.timeouts_by_uav[u] += 1
        log.warning(
            "%d clock hold(s) timed out after %.2f s wall%s (total %d)",
            n - self._seen_timeouts,
            self.clock.max_hold_wall_s,
            f": uav {', '.join(map(str, late))}" if late else "",
            n,
        )
        self._seen_timeouts = n

    # --- ticking -------------------------------------------------------------------------

    def publish_tick(self) -> ClockTick:
        """Publish one tick now (the ticking thread calls this); returns it."""
        now = self.clock.now_s()  # also expires over-long holds
        self._check_timeouts()
        with self._lock:
            self._seq += 1
            tick = ClockTick(
                seq=self._seq,
                sim_time_us=_us(now),
                speedup=self.clock.speedup,
                lockstep=self.lockstep,
                paused=self.clock.held,
            )
        self._pub.put(encode(tick))
        self.ticks_sent += 1
        return tick

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.publish_tick()
            except Exception:  # a failed put must not stop the swarm's clock
                log.exception("clock tick failed")
            self._kick.wait(self.tick_period_wall_s)
            self._kick.clear()

    def start(self) -> ClockMaster:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="clock-master", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop ticking and undeclare the publisher and subscriber (idempotent)."""
        self._stop.set()
        self._kick.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for ent in (self._sub, self._pub):
            try:
                ent.undeclare()
            except Exception:  # already undeclared or the session is closed
                pass

    def stats(self) -> dict[str, Any]:
        """Counters for reports (all plain data)."""
        return {
            "lockstep": self.lockstep,
            "speedup": self.clock.speedup,
            "ticks_sent": self.ticks_sent,
            "holds": self.clock.holds,
            "remote_holds": self.remote_holds,
            "remote_releases": self.remote_releases,
            "ignored_holds": self.ignored_holds,
            "hold_timeouts": self.clock.hold_timeouts,
            "hold_timeouts_by_uav": {str(k): v for k, v in sorted(self.timeouts_by_uav.items())},
            "max_hold_wall_s": self.clock.max_hold_wall_s,
            "rejected": dict(self.rejected),
        }


@dataclass(frozen=True)
class _Tick:
    seq: int
    sim_s: float
    speedup: float
    paused: bool
    lockstep: bool
    wall: float  # local wall time of receipt
    offset: float  # filtered sim - wall * speedup of the current running segment


class ClockFollower:
    """The shared clock seen from another process (implements the Clock protocol).

    ``uav`` is the UAV id this process holds the clock for (needed for :meth:`hold`);
    ``wall`` is injectable for tests. Call :meth:`close` when done (it does not close
    ``session``).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        *,
        uav: int | None = None,
        max_extrapolate_wall_s: float = 1.0,
        max_hold_wall_s: float = 2.0,
        filter_wall_s: float = 0.5,
        jump_wall_s: float = 0.05,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.keys = keys
        self.filter_wall_s = float(filter_wall_s)
        self.jump_wall_s = float(jump_wall_s)
        self._offsets: deque[tuple[float, float]] = deque()  # (wall, sim - wall * speedup)
        self.uav = uav
        self.max_extrapolate_wall_s = float(max_extrapolate_wall_s)
        self.max_hold_wall_s = float(max_hold_wall_s)
        self._wall = wall
        self._session = session
        self._cv = threading.Condition()
        self._tick: _Tick | None = None
        self._last = 0.0
        self._holders: set[str] = set()
        self._frozen_at: float | None = None
        self._hold_wall = 0.0
        self.ticks = 0
        self.rejected: Counter[str] = Counter()
        self.local_hold_timeouts = 0
        self._hold_key = keys.clock_hold(uav) if uav is not None else None
        self._sub = session.declare_subscriber(keys.clock(), self._on_tick)

    # --- ticks ---------------------------------------------------------------------------

    def _on_tick(self, sample: zenoh.Sample) -> None:
        w = self._wall()
        try:
            msg = decode(sample.payload.to_bytes())
        except MessageError as exc:
            self.rejected["decode"] += 1
            log.warning("dropped a bad clock tick: %s", exc)
            return
        if not isinstance(msg, ClockTick):
            self.rejected["wrong_type"] += 1
            return
        with self._cv:
            if self._tick is not None and msg.seq <= self._tick.seq:
                # an older tick (reordered) or a restarted master: only a restart resets
                if msg.seq != 1 and msg.seq > self._tick.seq - 1000:
                    self.rejected["reordered"] += 1
                    return
            sim_s, sp, paused = msg.sim_time_us / US, float(msg.speedup), bool(msg.paused)
            self._tick = _Tick(msg.seq, sim_s, sp, paused, bool(msg.lockstep), w,
                               self._filter(sim_s, sp, paused, w))
            self.ticks += 1
            self._cv.notify_all()

    def _filter(self, sim_s: float, speedup: float, paused: bool, w: float) -> float:
        """Least-delay filter of the tick line (lock held).

        While the master runs at a constant speedup every tick lies on one line
        ``sim = offset + wall * speedup``; receipt delays only push a tick's offset down.
        The best estimate is the largest offset of the recent ticks (NTP's minimum-delay
        rule). A pause, a speedup change or an offset drop larger than ``jump_wall_s``
        (a hold/release that fell between two ticks) starts a new line.
        """
        prev = self._tick
        if paused or math.isinf(speedup):
            self._offsets.clear()
            return math.nan
        off = sim_s - w * speedup
        if (
            prev is None
            or prev.paused
            or prev.speedup != speedup
            or (self._offsets and off < prev.offset - self.jump_wall_s * speedup)
        ):
            self._offsets.clear()
        while self._offsets and w - self._offsets[0][0] > self.filter_wall_s:
            self._offsets.popleft()
        self._offsets.append((w, off))
        return max(o for _, o in self._offsets)

    def _now_locked(self) -> float:
        t = self._tick
        if self._frozen_at is not None:
            if self._wall() - self._hold_wall > self.max_hold_wall_s:
                self._frozen_at = None  # same bound as the master's
                self.local_hold_timeouts += 1
                log.warning("local clock hold by %s timed out", sorted(self._holders))
                self._holders.clear()
            else:
                return self._last
        if t is None:
            return self._last
        if t.paused or math.isinf(t.speedup):
            v = t.sim_s
        else:
            # on the filtered line, but no further than max_extrapolate past the last tick
            w = min(self._wall(), t.wall + self.max_extrapolate_wall_s)
            v = max(t.offset + w * t.speedup, t.sim_s)
        if v > self._last:
            self._last = v
        return self._last

    # --- Clock protocol ------------------------------------------------------------------

    @property
    def speedup(self) -> float:
        with self._cv:
            return self._tick.speedup if self._tick is not None else 1.0

    @property
    def started(self) -> bool:
        """True once a tick has been received."""
        with self._cv:
            return self._tick is not None

    @property
    def lockstep(self) -> bool:
        """The master's lockstep flag from the latest tick (False before any)."""
        with self._cv:
            return self._tick is not None and self._tick.lockstep

    @property
    def paused(self) -> bool:
        """True while the master reports itself held or this follower holds."""
        with self._cv:
            return self._frozen_at is not None or (self._tick is not None and self._tick.paused)

    @property
    def held(self) -> bool:
        """True while a local hold is in effect (False once it timed out), like ScaledClock."""
        with self._cv:
            self._now_locked()  # applies the hold timeout
            return self._frozen_at is not None

    def wait_started(self, timeout_wall_s: float) -> bool:
        """Wait for the first tick; False on timeout."""
        with self._cv:
            return self._cv.wait_for(lambda: self._tick is not None, timeout_wall_s)

    def now_s(self) -> float:
        with self._cv:
            return self._now_locked()

    def sleep_until(self, t_s: float, stop: StopFlag | None = None) -> bool:
        with self._cv:
            while True:
                if stop is not None and stop.is_set():
                    return False
                now = self._now_locked()
                if now >= t_s:
                    return True
                t = self._tick
                if t is None or t.paused or self._frozen_at is not None or math.isinf(t.speedup):
                    wait = 0.05
                else:
                    wait = min(0.05, (t_s - now) / t.speedup)
                self._cv.wait(max(wait, 0.0005))

    def hold(self, holder: str, reason: HoldReason = HoldReason.DECISION) -> None:
        """Freeze local time now and ask the master to hold (publishes a ClockHold).

        Several local holders share one remote hold: it is published when the first
        holds and released when the last releases.
        """
        if self._hold_key is None:
            raise ClockError("this ClockFollower has no uav id, it cannot hold the shared clock")
        with self._cv:
            first = not self._holders
            self._holders.add(holder)
            if first:
                self._frozen_at = self._now_locked()
                self._hold_wall = self._wall()
                now = self._frozen_at
        if first:
            self._publish(True, now, reason)

    def release(self, holder: str) -> None:
        with self._cv:
            if holder not in self._holders:
                return
            self._holders.discard(holder)
            last = not self._holders
            if last:
                self._frozen_at = None
                now = self._now_locked()
                self._cv.notify_all()
        if last:
            self._publish(False, now, HoldReason.NONE)

    def _publish(self, hold: bool, now_s: float, reason: HoldReason) -> None:
        assert self._hold_key is not None and self.uav is not None
        msg = ClockHold(uav=self.uav, hold=hold, sim_time_us=_us(now_s), reason=reason)
        self._session.put(self._hold_key, encode(msg),
                          congestion_control=zenoh.CongestionControl.BLOCK,
                          priority=zenoh.Priority.REAL_TIME, express=True)

    def close(self) -> None:
        """Undeclare the tick subscriber (idempotent)."""
        try:
            self._sub.undeclare()
        except Exception:  # already undeclared or the session is closed
            pass
