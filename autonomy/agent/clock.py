"""The agent's time sources: UTC, the vehicle's ``time_boot_ms`` or the swarm's shared clock.

``--clock system`` (the default) gives :class:`UtcClock`: real deployments, UTC counted
from ``--mission-start`` (:class:`protocol.clock.SystemClock`), so every agent counts the
same steps with no clock master; ``--clock local`` gives :class:`VehicleClock` (a
standalone vehicle and agent, as in the process test); ``--clock zenoh`` (``swarm sitl``)
gives :class:`SharedClock`, the world's
``ClockMaster`` followed by a :class:`protocol.shared_clock.ClockFollower` (least-delay
filter, monotone, frozen while the master is held) -- the same time line the vehicles
(``swarm vehicle --clock zenoh``) and the world run on. Either way the agent's time never
goes backwards. Both take the wall time (monotonic) of the caller's loop pass.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from protocol.clock import SystemClock
from protocol.keys import KeySpace
from protocol.shared_clock import ClockFollower


class VehicleClock:
    """Sim time from the vehicle's ``time_boot_ms`` (``--clock local``); monotone.

    Not thread-safe (main loop only). Used for a standalone vehicle + agent pair; a swarm
    uses the shared clock (:class:`SharedClock`).
    """

    source = "vehicle"

    def __init__(self) -> None:
        self._base_sim: float | None = None
        self._base_wall = 0.0
        self._speedup = 0.0
        self._last = 0.0
        self._boot_offset_s = 0.0
        self.max_extrapolate_wall_s = 1.0
        self.reboots = 0

    def on_vehicle_ms(self, time_boot_ms: int, wall: float) -> None:
        t = time_boot_ms / 1000.0 + self._boot_offset_s
        if t < self._last - 1.0:
            # the vehicle rebooted (time_boot_ms restarted): continue from where we were
            self._boot_offset_s += self._last - t
            self.reboots += 1
            t = self._last
        self._base_sim = t
        self._base_wall = wall
        self._speedup = 0.0

    def now_s(self, wall: float) -> float:
        if self._base_sim is None:
            return self._last
        dt = min(max(wall - self._base_wall, 0.0), self.max_extrapolate_wall_s)
        self._last = max(self._last, self._base_sim + dt * self._speedup)
        return self._last

    def stats(self) -> dict[str, Any]:
        return {"source": self.source, "reboots": self.reboots}


class SharedClock:
    """The swarm's shared clock (``--clock zenoh``): the world's ``ClockMaster`` seen
    through a :class:`protocol.shared_clock.ClockFollower` (least-delay filter of the tick
    line, monotone, frozen while the master reports a hold, extrapolation capped at 1 s
    wall). Every process of a swarm -- world, vehicles, agents -- reads this one time line,
    so the agents finalize the same steps at the same sim time. Before the first tick
    (or before :meth:`attach`) the time is 0.
    """

    source = "zenoh"

    def __init__(self) -> None:
        self.follower: ClockFollower | None = None

    def attach(self, session: Any, keys: KeySpace) -> None:
        self.follower = ClockFollower(session, keys)

    def now_s(self, wall: float) -> float:  # noqa: ARG002 - same call as VehicleClock
        return 0.0 if self.follower is None else float(self.follower.now_s())

    def close(self) -> None:
        if self.follower is not None:
            self.follower.close()

    def stats(self) -> dict[str, Any]:
        f = self.follower
        return {"source": self.source, "ticks": f.ticks if f else 0,
                "rejected": dict(f.rejected) if f else {}}


class UtcClock:
    """Mission time from UTC (``--clock system``): :class:`protocol.clock.SystemClock`."""

    source = "system"

    def __init__(self, start_unix_s: float, *, utc: Callable[[], float] = time.time) -> None:
        self.clock = SystemClock(start_unix_s, utc=utc)

    def now_s(self, wall: float) -> float:  # noqa: ARG002 - same call as VehicleClock
        return self.clock.now_s()

    def stats(self) -> dict[str, Any]:
        return {"source": self.source, "mission_start_unix_s": self.clock.start_unix_s}


#: the clock an agent reads (``--clock system`` / ``local`` / ``zenoh``)
AgentClock = UtcClock | VehicleClock | SharedClock


def make_clock(source: str, start_unix_s: float | None = None) -> AgentClock:
    """The clock of ``--clock SOURCE`` (``system`` needs ``start_unix_s``)."""
    if source == "system":
        if start_unix_s is None:
            raise ValueError("--clock system needs a mission start")
        return UtcClock(start_unix_s)
    return VehicleClock() if source == "local" else SharedClock()
