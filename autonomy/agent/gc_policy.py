"""The agent's garbage-collector policy: the cyclic collector runs in the loop's idle slot.

The set-up's objects (map, planner tables, zenoh) are long-lived, so :func:`hand_over`
freezes them out of the collector's walk and turns automatic collection off; the loop
then calls :meth:`CollectorPolicy.after_pass` once a pass, which collects just after a
decision (never between "ready" and the setpoint) or after a quiet spell. Generation-2
pauses are measured for the report (``gc_gen2_ms``).
"""

from __future__ import annotations

import gc
import time

#: a full garbage collection every this many decisions (young generations after each one)
GC_FULL_EVERY = 25
#: ... and one after this long without a decision (a paused or waiting agent)
GC_IDLE_WALL_S = 5.0


def hand_over() -> None:
    """Freeze what exists and switch automatic collection off (call once, after set-up)."""
    # the set-up's objects are long-lived: keep the cyclic collector from walking them
    # during decisions (a gen-2 pass is a latency spike)
    gc.collect()
    gc.freeze()
    # ... and run the collector in the loop's idle slot (just after a decision) instead of
    # whenever an allocation count trips it: automatic generation-2 passes often fell
    # between "ready" and the setpoint (docs/results/README.md; CollectorPolicy.after_pass)
    gc.disable()


class CollectorPolicy:
    """When the loop collects, and how long generation-2 passes take (``gen2_ms``).

    Registers a ``gc.callbacks`` hook at construction (every generation-2 pass of the
    process is timed, :func:`hand_over`'s included); :meth:`close` removes it.
    """

    def __init__(self, wall: float) -> None:
        self.gen2_ms: list[float] = []
        self._t0 = 0.0
        self._decisions = 0
        self._wall = wall
        gc.callbacks.append(self._on_gc)

    def after_pass(self, decisions: int, wall: float) -> None:
        """The young generations after every decision, all of them every ``GC_FULL_EVERY``
        decisions, and both on a wall-clock period when no decisions come (paused)."""
        if decisions != self._decisions:
            self._decisions = decisions
            gc.collect(2 if decisions % GC_FULL_EVERY == 0 else 1)
            self._wall = wall
        elif wall - self._wall >= GC_IDLE_WALL_S:
            gc.collect(2)
            self._wall = wall

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if info.get("generation") != 2:
            return
        if phase == "start":
            self._t0 = time.perf_counter()
        elif self._t0:
            self.gen2_ms.append((time.perf_counter() - self._t0) * 1e3)

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
