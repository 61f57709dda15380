"""The swarm's clock taken from the vehicles' own simulated time.

Real ArduPilot SITL instances free-run at their ``--speedup``: nothing can hold them, so a
swarm flying them must follow their time instead of imposing one. :class:`VehicleClock`
implements the :class:`~protocol.clock.Clock` protocol from samples of the vehicles' boot
time (``time_boot_ms`` of their ``SYSTEM_TIME`` or ``GLOBAL_POSITION_INT``, in seconds),
each given with the local wall time it was received at (:meth:`VehicleClock.observe`).
The wall clock is a parameter (``wall``, default :func:`time.monotonic`): tests drive it by
hand.

Each vehicle's samples give a line ``boot_s = c + rate * wall_s``:

* ``rate`` (its simulated seconds per wall second, about its ``--speedup``) is the slope
  between the least-delayed sample of each half of the last ``window_wall_s`` of samples
  (receipt delays only make a sample look older, so the sample with the largest
  ``boot_s - rate * wall_s`` is the least delayed), refitted at most every
  ``refit_wall_s``;
* ``c`` is the largest ``boot_s - rate * wall_s`` of the last ``offset_window_wall_s``
  (the same least-delay rule, NTP's).

Between samples the vehicle's time is interpolated on its line, but never past
``max_extrapolate_wall_s`` after its last sample (a vehicle that stopped does not run on)
and never below its last sample.

The swarm clock
---------------
* Before :meth:`VehicleClock.start` it is held at ``t = 0``.
* :meth:`~VehicleClock.start` sets the epoch: the reference vehicle's time then is swarm
  time 0 (a start before any vehicle was heard takes effect at the first sample). Every
  vehicle ``k`` has its own offset ``offset_s[k]``, its boot time at the epoch (a vehicle
  first heard, or heard again after a reboot, later gets the offset that maps its time to
  the swarm's then); its sample at ``boot_s`` is at swarm time ``boot_s - offset_s[k]``
  (:meth:`~VehicleClock.observe`'s return value), so every vehicle's trajectory is on one
  time line.
* The clock's time is the reference vehicle's interpolated time minus its offset. The
  reference is the first vehicle of ``uav_ids`` (vehicle 0 by default) heard within
  ``silent_wall_s``; when it goes silent the next one takes over (and the first again
  when it is back).
* It is monotonic: a sample, a refit or a switch of reference that would take it back
  holds it until the reference's time catches up.
* A vehicle's ``boot_s`` going back by more than ``reboot_back_s`` is a reboot: its line
  starts anew and its offset is re-based.

:meth:`~VehicleClock.hold` and :meth:`~VehicleClock.release` do nothing (the vehicles do not
wait); :attr:`~VehicleClock.held` says the clock is not moving (not started, or the
reference is silent past the extrapolation bound), which a
:class:`~protocol.shared_clock.ClockMaster` publishes as a paused tick.
:attr:`~VehicleClock.speedup` is the reference's rate, changed only when the measured rate
moves by more than ``rate_hysteresis`` (relative), so that followers keep one tick line.
:meth:`~VehicleClock.stats` reports each vehicle's rate relative to the reference and the
largest drift of its mapped time from the reference's.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from protocol.clock import StopFlag


@dataclass
class _Track:
    """One vehicle's samples and line (the owner's lock held)."""

    pts: deque[tuple[float, float]] = field(default_factory=deque)  # (wall_s, boot_s)
    rate: float | None = None  # boot s per wall s
    c: float = math.nan  # boot_s - rate * wall_s of the least-delayed recent sample
    last_wall: float = -math.inf
    last_boot: float = -math.inf
    refit_wall: float = -math.inf
    offset_s: float | None = None  # its boot_s at the swarm epoch
    samples: int = 0
    stale: int = 0
    reboots: int = 0
    drift_s: float = 0.0
    max_drift_s: float = 0.0


class VehicleClock:
    """The swarm clock from the vehicles' boot times (see the module docstring).

    ``uav_ids``: the vehicles in order of preference as reference; ``speedup_hint``: the
    rate assumed before one is measured (sim s per wall s). Thread-safe.
    """

    #: the hold bookkeeping a ClockMaster reads: nothing is ever held by a holder
    holds = 0
    hold_timeouts = 0
    max_hold_wall_s = 0.0

    def __init__(
        self,
        uav_ids: Iterable[int],
        *,
        speedup_hint: float = 1.0,
        wall: Callable[[], float] = time.monotonic,
        window_wall_s: float = 2.0,
        offset_window_wall_s: float = 0.5,
        refit_wall_s: float = 0.1,
        min_span_wall_s: float = 0.2,
        silent_wall_s: float = 1.0,
        max_extrapolate_wall_s: float = 0.5,
        reboot_back_s: float = 1.0,
        rate_hysteresis: float = 0.005,
    ) -> None:
        if not (speedup_hint > 0 and math.isfinite(speedup_hint)):
            raise ValueError(f"speedup_hint must be > 0 and finite, got {speedup_hint}")
        self._order: list[int] = []
        for u in uav_ids:
            if int(u) not in self._order:
                self._order.append(int(u))
        self._tracks: dict[int, _Track] = {u: _Track() for u in self._order}
        self._wall = wall
        self._hint = float(speedup_hint)
        self.window_wall_s = float(window_wall_s)
        self.offset_window_wall_s = float(offset_window_wall_s)
        self.refit_wall_s = float(refit_wall_s)
        self.min_span_wall_s = float(min_span_wall_s)
        self.silent_wall_s = float(silent_wall_s)
        self.max_extrapolate_wall_s = float(max_extrapolate_wall_s)
        self.reboot_back_s = float(reboot_back_s)
        self.rate_hysteresis = float(rate_hysteresis)
        self._cv = threading.Condition()
        self._started = False
        self._start_pending = False
        self._ref: int | None = None
        self._last = 0.0
        self._speedup = self._hint
        self.switches = 0
        self.epoch_wall_s: float | None = None

    # --- per-vehicle lines (lock held) ---------------------------------------------------

    def _refit(self, tr: _Track) -> None:
        pts = tr.pts
        w_last = pts[-1][0]
        rate = tr.rate if tr.rate is not None else self._hint
        span = w_last - pts[0][0]
        if span >= self.min_span_wall_s:
            mid = pts[0][0] + 0.5 * span
            first = max((p for p in pts if p[0] < mid), key=lambda p: p[1] - rate * p[0])
            second = max((p for p in pts if p[0] >= mid), key=lambda p: p[1] - rate * p[0])
            dw = second[0] - first[0]
            if dw >= 0.25 * self.min_span_wall_s and second[1] > first[1]:
                rate = (second[1] - first[1]) / dw
        tr.rate = rate
        tr.c = max(b - rate * w for w, b in pts if w >= w_last - self.offset_window_wall_s)
        tr.refit_wall = w_last

    def _add(self, tr: _Track, boot_s: float, wall_s: float) -> bool:
        """Fold one sample into ``tr``; True for a reboot (its line starts anew)."""
        reboot = False
        if boot_s < tr.last_boot - self.reboot_back_s:
            tr.pts.clear()
            tr.rate = None
            tr.refit_wall = -math.inf
            tr.reboots += 1
            reboot = True
        elif boot_s < tr.last_boot:
            tr.stale += 1
            return False
        tr.samples += 1
        tr.last_wall, tr.last_boot = wall_s, boot_s
        tr.pts.append((wall_s, boot_s))
        while len(tr.pts) > 2 and wall_s - tr.pts[0][0] > self.window_wall_s:
            tr.pts.popleft()
        if wall_s - tr.refit_wall >= self.refit_wall_s or tr.rate is None:
            self._refit(tr)
        else:
            assert tr.rate is not None
            tr.c = max(tr.c, boot_s - tr.rate * wall_s)
        return reboot

    def _est(self, tr: _Track, wall_s: float, *, capped: bool = True) -> float:
        """The vehicle's boot time at ``wall_s`` on its line (its last sample at least)."""
        assert tr.rate is not None
        w = min(wall_s, tr.last_wall + self.max_extrapolate_wall_s) if capped else wall_s
        return max(tr.c + tr.rate * w, tr.last_boot)

    def _live(self, tr: _Track, wall_s: float) -> bool:
        return tr.rate is not None and wall_s - tr.last_wall <= self.silent_wall_s

    # --- the swarm time (lock held) -------------------------------------------------------

    def _pick_ref(self, wall_s: float) -> int | None:
        for u in self._order:
            tr = self._tracks[u]
            if tr.offset_s is not None and self._live(tr, wall_s):
                if u != self._ref:
                    if self._ref is not None:
                        self.switches += 1
                    self._ref = u
                break
        return self._ref

    def _now_locked(self, wall_s: float) -> float:
        if not self._started:
            return 0.0
        ref = self._pick_ref(wall_s)
        if ref is None:
            return self._last
        tr = self._tracks[ref]
        if tr.offset_s is None:  # it rebooted and no other vehicle is heard: hold
            return self._last
        t = self._est(tr, wall_s) - tr.offset_s
        if t > self._last:
            self._last = t
        return self._last

    def _set_epoch(self, wall_s: float) -> None:
        """Swarm time 0 is now: every live vehicle's offset is its time now."""
        self._started, self._start_pending = True, False
        self.epoch_wall_s = wall_s
        self._last = 0.0
        for tr in self._tracks.values():
            tr.offset_s = self._est(tr, wall_s) if self._live(tr, wall_s) else None
        self._ref = None
        self._pick_ref(wall_s)

    def _update_speedup(self) -> None:
        if self._ref is None:
            return
        r = self._tracks[self._ref].rate
        if r is not None and abs(r - self._speedup) > self.rate_hysteresis * self._speedup:
            self._speedup = r

    def _drift(self, u: int, tr: _Track, wall_s: float) -> None:
        ref = self._ref
        if ref is None or ref == u or tr.offset_s is None:
            return
        rt = self._tracks[ref]
        if rt.offset_s is None or not self._live(rt, wall_s):
            return
        d = ((self._est(tr, wall_s, capped=False) - tr.offset_s)
             - (self._est(rt, wall_s, capped=False) - rt.offset_s))
        tr.drift_s = d
        tr.max_drift_s = max(tr.max_drift_s, abs(d))

    # --- samples --------------------------------------------------------------------------

    def observe(self, uav: int, boot_s: float, wall_s: float | None = None) -> float:
        """Fold in vehicle ``uav``'s boot time ``boot_s`` (s) received at ``wall_s``
        (default: now); returns the sample's swarm time (0 before the start; never below 0).
        A non-finite or negative ``boot_s`` is ignored (returns the clock's time)."""
        w = self._wall() if wall_s is None else float(wall_s)
        with self._cv:
            if not (math.isfinite(boot_s) and boot_s >= 0.0):
                return self._now_locked(w)
            tr = self._tracks.get(uav)
            if tr is None:
                tr = self._tracks[uav] = _Track()
                self._order.append(uav)
            if self._add(tr, boot_s, w):
                tr.offset_s = None  # rebooted: re-based below, to the swarm's time now
            if self._start_pending:
                self._set_epoch(w)
            if self._started and tr.offset_s is None:
                # the swarm's time now, from the others (this one has no offset yet)
                tr.offset_s = boot_s - self._now_locked(w)
                self._pick_ref(w)
            if self._started:
                self._pick_ref(w)
            self._drift(uav, tr, w)
            self._update_speedup()
            self._cv.notify_all()
            if not self._started:
                return 0.0
            assert tr.offset_s is not None
            return max(boot_s - tr.offset_s, 0.0)

    def start(self) -> None:
        """Set the epoch now (see the module docstring); a second call does nothing."""
        w = self._wall()
        with self._cv:
            if self._started or self._start_pending:
                return
            if any(self._live(tr, w) for tr in self._tracks.values()):
                self._set_epoch(w)
            else:
                self._start_pending = True
            self._cv.notify_all()

    # --- Clock protocol -------------------------------------------------------------------

    @property
    def speedup(self) -> float:
        """The reference's measured rate (sim s per wall s), with hysteresis."""
        with self._cv:
            return self._speedup

    @property
    def started(self) -> bool:
        """The epoch is set (swarm time runs)."""
        with self._cv:
            return self._started

    @property
    def reference(self) -> int | None:
        """The vehicle the clock follows now (None before the epoch)."""
        with self._cv:
            return self._pick_ref(self._wall()) if self._started else None

    @property
    def held(self) -> bool:
        """The clock is not moving: not started, or its reference is silent past the
        extrapolation bound."""
        w = self._wall()
        with self._cv:
            if not self._started:
                return True
            ref = self._pick_ref(w)
            return ref is None or w > self._tracks[ref].last_wall + self.max_extrapolate_wall_s

    def now_s(self) -> float:
        """Swarm seconds since the epoch (0 before it)."""
        w = self._wall()
        with self._cv:
            return self._now_locked(w)

    def vehicle_time_s(self, uav: int, boot_s: float) -> float | None:
        """Vehicle ``uav``'s boot time ``boot_s`` on the swarm clock (None before its
        offset is known)."""
        with self._cv:
            tr = self._tracks.get(uav)
            if tr is None or tr.offset_s is None:
                return None
            return boot_s - tr.offset_s

    def sleep_until(self, t_s: float, stop: StopFlag | None = None) -> bool:
        with self._cv:
            while True:
                if stop is not None and stop.is_set():
                    return False
                now = self._now_locked(self._wall())
                if now >= t_s:
                    return True
                wait = 0.05 if not self._started else min(0.05, (t_s - now) / self._speedup)
                self._cv.wait(max(wait, 0.0005))

    def hold(self, holder: str) -> None:  # noqa: ARG002 - the vehicles do not wait
        return

    def release(self, holder: str) -> None:  # noqa: ARG002
        return

    # --- report ---------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """The clock's figures for reports (plain data): the reference, its switches, and
        per vehicle its rate (sim s per wall s), its rate relative to the reference, its
        offset (boot s at the epoch), samples, stale samples, reboots, its last and
        largest drift from the reference (swarm s); the largest drift of all."""
        w = self._wall()
        with self._cv:
            ref = self._pick_ref(w) if self._started else None
            ref_rate = self._tracks[ref].rate if ref is not None else None
            per: dict[str, Any] = {}
            for u in self._order:
                tr = self._tracks[u]
                per[str(u)] = {
                    "rate": None if tr.rate is None else round(tr.rate, 5),
                    "rate_vs_reference": (None if tr.rate is None or not ref_rate
                                          else round(tr.rate / ref_rate, 5)),
                    "offset_s": None if tr.offset_s is None else round(tr.offset_s, 4),
                    "samples": tr.samples,
                    "stale": tr.stale,
                    "reboots": tr.reboots,
                    "drift_s": round(tr.drift_s, 4),
                    "max_drift_s": round(tr.max_drift_s, 4),
                }
            return {
                "source": "vehicles",
                "started": self._started,
                "reference_uav": ref,
                "reference_switches": self.switches,
                "speedup": round(self._speedup, 5),
                "now_s": round(self._now_locked(w), 4),
                "vehicles": per,
                "max_offset_drift_s": round(max((tr.max_drift_s for tr in
                                                 self._tracks.values()), default=0.0), 4),
            }
