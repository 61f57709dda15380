"""What the operator hears about confirmed targets: STATUSTEXT lines and TargetReports.

:class:`TargetAnnouncer` is pure: given the swarm's confirmed targets as now estimated
(:meth:`autonomy.core.cim.CIM.confirmed`, the same on every agent) it says what to tell:

* a STATUSTEXT line per new target, and per target whose estimate moved more than
  ``moved_m`` since it was last told: ``target <id> <lat> <lon> p<posterior> s<sigma>m``
  (it fits MAVLink's 50 characters with the agent's name in front), which the vehicle
  routes to every ground station on it;
* a :class:`~protocol.messages.TargetReport` (the whole list) on any such change, and
  every ``every_steps`` steps for a late joiner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from autonomy.core.confirmed import TargetEstimate
from protocol.geodesy import AreaFrame
from protocol.messages import TargetReport


def target_line(lat: float, lon: float, t: TargetEstimate) -> str:
    """The STATUSTEXT body of one target: id, position, posterior, 1-sigma, the steps it was
    confirmed and last seen at (past one STATUSTEXT's 50 characters: sent in chunks)."""
    return (f"target {t.id} {lat:.5f} {lon:.5f} p{t.p:.2f} s{min(t.sigma_m, 99999):.0f}m "
            f"confirmed step {t.confirmed_step} seen step {t.last_seen_step}")


@dataclass
class TargetAnnouncer:
    """Announcements of UAV ``uav``'s agent (see the module docstring)."""

    uav: int
    frame: AreaFrame
    moved_m: float
    every_steps: int = 4
    _told: dict[int, tuple[float, float]] = field(default_factory=dict)
    _last_report_step: int = -(10**9)

    def update(self, estimates: Sequence[TargetEstimate], step: int,
               now_s: float) -> tuple[list[str], TargetReport | None]:
        """Lines to say and the report to publish (None: nothing due) at ``step``."""
        lines: list[str] = []
        rows = []
        for t in estimates:
            lat, lon, _ = self.frame.ned_to_latlon(t.y_m, t.x_m)
            lat, lon = float(lat), float(lon)
            rows.append((t, lat, lon))
            old = self._told.get(t.id)
            if old is None or math.hypot(t.x_m - old[0], t.y_m - old[1]) > self.moved_m:
                self._told[t.id] = (t.x_m, t.y_m)
                lines.append(target_line(lat, lon, t))
        due = bool(lines) or (rows and step - self._last_report_step >= self.every_steps)
        if not due:
            return lines, None
        self._last_report_step = step
        uav_ids = [u for t, _, _ in rows for u in t.uavs]
        report = TargetReport(
            uav=self.uav, step=max(step, 0), sim_time_us=int(max(now_s, 0.0) * 1e6),
            ids=np.array([t.id for t, _, _ in rows], dtype=np.int64),
            pos_e7=np.array([[round(la * 1e7), round(lo * 1e7)] for _, la, lo in rows],
                            dtype=np.int64).reshape(-1, 2),
            sigma_m=np.array([t.sigma_m for t, _, _ in rows], dtype=np.float32),
            p=np.array([min(max(t.p, 0.0), 1.0) for t, _, _ in rows], dtype=np.float32),
            confirmed_step=np.array([t.confirmed_step for t, _, _ in rows], dtype=np.int64),
            last_seen_step=np.array([t.last_seen_step for t, _, _ in rows], dtype=np.int64),
            uav_count=np.array([len(t.uavs) for t, _, _ in rows], dtype=np.int64),
            uav_ids=np.array(uav_ids, dtype=np.int64))
        return lines, report
