"""The world's separation monitor: the closest approach of two vehicles, and every violation.

Pure: fed the true position of a vehicle at sim ``t_s`` with the others' latest samples
(position, ground velocity, time). The other's sample is propagated to ``t_s`` along its
velocity when the two are less than ``max_dt_s`` apart (older pairs are skipped). Every
approach closer than ``alarm_m`` is one violation per pair and episode (it ends when the
pair is farther apart again), with its start time and closest distance.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any


class SeparationMonitor:
    """Closest 3-D approach between vehicles, and the episodes under ``alarm_m``."""

    def __init__(self, alarm_m: float, max_dt_s: float) -> None:
        self.alarm_m = alarm_m
        self.max_dt_s = max_dt_s
        self.min_m = math.inf
        self.min_pair: tuple[int, int] | None = None
        self.min_t_s: float | None = None
        self.violations: list[dict[str, Any]] = []
        self._open: dict[tuple[int, int], dict[str, Any]] = {}

    def sample(self, uav: int, t_s: float, pos_ned: tuple[float, float, float],
               others: Iterable[tuple[int, float, tuple[float, float, float],
                                      tuple[float, float]]]) -> None:
        """Vehicle ``uav`` at ``pos_ned`` (m); ``others``: ``(uav, t_s, pos_ned, vel_ne)``."""
        for other, ot, (on, oe, od), (vn, ve) in others:
            if other == uav:
                continue
            dt = t_s - ot
            if abs(dt) > self.max_dt_s:
                continue
            d = math.sqrt((pos_ned[0] - on - vn * dt) ** 2 + (pos_ned[1] - oe - ve * dt) ** 2
                          + (pos_ned[2] - od) ** 2)
            pair = (min(uav, other), max(uav, other))
            if d < self.min_m:
                self.min_m, self.min_pair, self.min_t_s = d, pair, t_s
            ep = self._open.get(pair)
            if d < self.alarm_m:
                if ep is None:
                    ep = {"pair": list(pair), "t_s": round(t_s, 3), "min_m": round(d, 2)}
                    self._open[pair] = ep
                    self.violations.append(ep)
                ep["min_m"] = min(ep["min_m"], round(d, 2))
            elif ep is not None:
                del self._open[pair]

    def report(self) -> dict[str, Any]:
        return {
            "min_separation_m": self.min_m if math.isfinite(self.min_m) else None,
            "min_separation_pair": list(self.min_pair) if self.min_pair else None,
            "min_separation_t_s": self.min_t_s,
            "separation_alarm_m": self.alarm_m,
            "separation_violations": self.violations,
        }
