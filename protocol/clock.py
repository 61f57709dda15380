"""Simulation clocks.

Everything in the simulator reads time from a :class:`Clock` object that is
passed in, never from ``time`` directly, so a run can be wall-clock, sped up,
lock-stepped or driven by hand in a test.

* :class:`ManualClock` -- time moves only when :meth:`ManualClock.advance` is called (tests).
* :class:`SystemClock` -- real deployments: UTC (the companion computer's clock, kept by
  GPS or NTP) counted from a mission start time every process shares; it never holds.
* :class:`ScaledClock` -- sim time runs ``speedup`` times faster than wall time, like
  ArduPilot SITL's ``--speedup``; it can be *held* (frozen) by named holders, which is how
  lockstep mode makes the clock wait at a decision point until a vehicle's next setpoint
  arrives. Every hold is bounded by ``max_hold_wall_s``; a hold that times out is released
  automatically and counted in :attr:`ScaledClock.hold_timeouts`.

Sharing one clock across the processes of a swarm is done by a follower clock that
tracks ticks published by a master (see :mod:`protocol.shared_clock`); it implements
the same :class:`Clock` protocol.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable, Mapping
from typing import Protocol, runtime_checkable

from protocol.errors import ConfigError
from protocol.utc import parse_utc


class StopFlag(Protocol):
    """What a sleep can be stopped by: a :class:`threading.Event`, or anything that answers
    ``is_set()`` and ``wait(timeout_s)`` the same way."""

    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


@runtime_checkable
class Clock(Protocol):
    """Simulated time source shared by the simulator's components."""

    @property
    def speedup(self) -> float:
        """Sim seconds per wall second (about)."""
        ...

    def now_s(self) -> float:
        """Simulated seconds since the clock's epoch."""
        ...

    def sleep_until(self, t_s: float, stop: StopFlag | None = None) -> bool:
        """Block until sim time reaches ``t_s``; False if ``stop`` was set first."""
        ...

    def hold(self, holder: str) -> None:
        """Freeze sim time until every holder has released (lockstep)."""
        ...

    def release(self, holder: str) -> None:
        """Drop ``holder``'s hold; unknown holders are ignored."""
        ...


class MasterClock(Clock, Protocol):
    """A clock a :class:`~protocol.shared_clock.ClockMaster` publishes: the
    :class:`Clock` protocol and its hold bookkeeping."""

    @property
    def held(self) -> bool:
        """Time is not moving (held, or not started)."""
        ...

    @property
    def holds(self) -> int:
        """Holds taken so far."""
        ...

    @property
    def hold_timeouts(self) -> int:
        """Holds dropped for lasting over :attr:`max_hold_wall_s`."""
        ...

    @property
    def max_hold_wall_s(self) -> float:
        """The longest hold (wall seconds)."""
        ...


class ManualClock:
    """A clock that only moves when told to. Thread-safe."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.speedup = float("inf")
        self._t = float(start_s)
        self._cv = threading.Condition()
        self._holders: set[str] = set()

    def now_s(self) -> float:
        with self._cv:
            return self._t

    def advance(self, dt_s: float) -> float:
        if dt_s < 0:
            raise ValueError("a clock cannot go backwards")
        with self._cv:
            self._t += dt_s
            self._cv.notify_all()
            return self._t

    def sleep_until(self, t_s: float, stop: StopFlag | None = None) -> bool:
        with self._cv:
            while self._t < t_s:
                if stop is not None and stop.is_set():
                    return False
                self._cv.wait(0.05)
            return True

    def hold(self, holder: str) -> None:
        with self._cv:
            self._holders.add(holder)

    def release(self, holder: str) -> None:
        with self._cv:
            self._holders.discard(holder)

    @property
    def held(self) -> bool:
        with self._cv:
            return bool(self._holders)


class ScaledClock:
    """Sim time = ``speedup`` x (wall time not spent held).

    ``wall`` is injectable (default :func:`time.monotonic`) so tests can drive it.
    """

    def __init__(
        self,
        speedup: float = 1.0,
        *,
        start_s: float = 0.0,
        max_hold_wall_s: float = 2.0,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self.max_hold_wall_s = float(max_hold_wall_s)
        self._wall = wall
        self._cv = threading.Condition()
        self._base_wall = wall()
        self._base_sim = float(start_s)
        self._holders: dict[str, float] = {}  # holder -> wall time it started holding
        self._frozen_at: float | None = None  # sim time while held
        self.hold_timeouts = 0
        self.holds = 0

    # --- internal, call with the lock held
    def _expire(self) -> None:
        if not self._holders:
            return
        w = self._wall()
        expired = [h for h, t0 in self._holders.items() if w - t0 > self.max_hold_wall_s]
        for h in expired:
            del self._holders[h]
            self.hold_timeouts += 1
        if not self._holders:
            self._unfreeze()

    def _unfreeze(self) -> None:
        if self._frozen_at is not None:
            self._base_sim = self._frozen_at
            self._base_wall = self._wall()
            self._frozen_at = None
            self._cv.notify_all()

    def _now(self) -> float:
        if self._frozen_at is not None:
            return self._frozen_at
        return self._base_sim + (self._wall() - self._base_wall) * self.speedup

    # --- public
    def now_s(self) -> float:
        with self._cv:
            self._expire()
            return self._now()

    def set_speedup(self, speedup: float) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        with self._cv:
            now = self._now()
            self._base_sim, self._base_wall = now, self._wall()
            self.speedup = float(speedup)
            self._cv.notify_all()

    def sleep_until(self, t_s: float, stop: StopFlag | None = None) -> bool:
        with self._cv:
            while True:
                if stop is not None and stop.is_set():
                    return False
                self._expire()
                now = self._now()
                if now >= t_s:
                    return True
                if self._frozen_at is not None:
                    wait = 0.05
                else:
                    wait = min(0.05, (t_s - now) / self.speedup)
                self._cv.wait(max(wait, 0.0))

    def hold(self, holder: str) -> None:
        with self._cv:
            if holder in self._holders:
                return
            if self._frozen_at is None:
                self._frozen_at = self._now()
            self._holders[holder] = self._wall()
            self.holds += 1

    def release(self, holder: str) -> None:
        with self._cv:
            if self._holders.pop(holder, None) is not None and not self._holders:
                self._unfreeze()

    @property
    def held(self) -> bool:
        with self._cv:
            self._expire()
            return bool(self._holders)


class SystemClock:
    """Mission time from UTC: ``utc() - start_unix_s`` seconds (negative before the start).

    ``utc`` is injectable (default :func:`time.time`). Every process given the same
    ``start_unix_s`` counts the same decision steps without exchanging a tick, within the
    accuracy of their clocks (GPS or NTP: milliseconds). Holds are ignored: real time does
    not wait (no lockstep on real vehicles).
    """

    speedup = 1.0
    #: the hold bookkeeping a ClockMaster reads: nothing is ever held
    held = False
    holds = 0
    hold_timeouts = 0
    max_hold_wall_s = 0.0

    def __init__(self, start_unix_s: float, *, utc: Callable[[], float] = time.time) -> None:
        if not (start_unix_s == start_unix_s and abs(start_unix_s) < 1e11):  # finite, sane
            raise ValueError(f"mission start {start_unix_s!r} is not a UNIX time")
        self.start_unix_s = float(start_unix_s)
        self._utc = utc

    def now_s(self) -> float:
        return self._utc() - self.start_unix_s

    def sleep_until(self, t_s: float, stop: StopFlag | None = None) -> bool:
        while True:
            left = t_s - self.now_s()
            if left <= 0:
                return True
            if stop is not None:
                if stop.wait(min(left, 0.05)):
                    return False
            else:
                time.sleep(min(left, 0.05))

    def hold(self, holder: str) -> None:  # noqa: ARG002 - real time does not wait
        return

    def release(self, holder: str) -> None:  # noqa: ARG002
        return


# --- the --clock flag ----------------------------------------------------------------------

#: values of ``--clock`` on every command: the swarm's shared clock over Zenoh, no shared
#: clock (the process's local time line), or UTC from a shared mission start
CLOCK_SOURCES = ("zenoh", "local", "system")


def add_clock_argument(parser: argparse.ArgumentParser, *, default: str, local: str,
                       extra: Mapping[str, str] | None = None) -> None:
    """Add ``--clock {zenoh,local,system}`` and ``--mission-start``; ``local`` says what the
    local time line is here; ``extra`` adds the command's own sources (name -> meaning)."""
    more = dict(extra or {})
    parser.add_argument("--clock", choices=(*CLOCK_SOURCES, *more), default=default,
                        help="where time comes from: zenoh = the swarm's shared simulated "
                        f"clock (the world's clock master); local = {local}; system = UTC "
                        "counted from --mission-start (real vehicles)"
                        + "".join(f"; {k} = {v}" for k, v in more.items())
                        + " [%(default)s]")
    parser.add_argument("--mission-start", metavar="UTC", default="",
                        help="with --clock system: the mission's start, shared by every "
                        "process (UNIX seconds or ISO 8601, e.g. 2026-12-16T10:00:00Z); "
                        "decision step k begins k steps after it")


def clock_start_from_args(args: argparse.Namespace) -> float | None:
    """The ``--mission-start`` of ``--clock system`` as UNIX seconds (None for the other
    clocks); ConfigError naming the flag when it is missing or bad."""
    if args.clock != "system":
        return None
    if not args.mission_start:
        raise ConfigError("--mission-start: --clock system needs the UTC start time every "
                          "agent counts its decision steps from")
    try:
        return parse_utc(args.mission_start)
    except ValueError as exc:
        raise ConfigError(f"--mission-start: {exc}") from None
