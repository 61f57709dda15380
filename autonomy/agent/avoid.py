"""The reactive separation layer below the planner: a vertical offset when a peer comes close.

Pure (no sockets, no clock: every call takes the sim time). The planner keeps planned legs
apart (:mod:`autonomy.core.separation`); flight still deviates from them (turns, a peer
out of phase, a peer paused by its pilot). This layer predicts, from the peers' reported
states (position, the cell they fly to, the time of the report), each one's straight path
towards its target cell at the paced speed, and its own; when any two predicted paths come
within ``min_separation_m + separation_margin_m`` (3-D) inside ``lookahead_s``, the UAV with
the higher id climbs by ``offset_m`` (the lower one holds: exactly one of each pair
yields, with no negotiation), and descends again once no conflict has been predicted for
``clear_s``. Positions are in the area frame (north/east metres), altitudes above home.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Track:
    """Where a UAV was at sim ``t_s`` (``n_m``, ``e_m``, ``alt_m``) and the point it flies to
    (``to_n_m``, ``to_e_m``)."""

    uav: int
    t_s: float
    n_m: float
    e_m: float
    alt_m: float
    to_n_m: float
    to_e_m: float

    def at(self, t_s: float, speed_mps: float) -> tuple[float, float]:
        """Position at ``t_s``: on the straight line to its target, stopped there."""
        dn, de = self.to_n_m - self.n_m, self.to_e_m - self.e_m
        d = math.hypot(dn, de)
        if d <= 0:
            return self.n_m, self.e_m
        f = min(max(t_s - self.t_s, 0.0) * speed_mps / d, 1.0)
        return self.n_m + f * dn, self.e_m + f * de


def closest_approach_m(a: Track, b: Track, now_s: float, lookahead_s: float,
                       speed_mps: float) -> float:
    """Least 3-D distance between the two predicted paths over ``[now_s, now_s +
    lookahead_s]``, exact: each path is straight until its target and then still, so the
    pair moves linearly between the arrival times and each piece's minimum is closed-form
    (called about once a second of sim time per peer: at speedup 100, sampling the paths
    in Python was the agent's largest CPU cost)."""
    t_end = now_s + max(lookahead_s, 0.0)
    times = [now_s]
    for tr in (a, b):
        if speed_mps > 0:
            t_arr = tr.t_s + math.hypot(tr.to_n_m - tr.n_m, tr.to_e_m - tr.e_m) / speed_mps
            if now_s < t_arr < t_end:
                times.append(t_arr)
    times.sort()
    times.append(t_end)
    dz2 = (a.alt_m - b.alt_m) ** 2
    best2 = math.inf
    an, ae = a.at(now_s, speed_mps)
    bn, be = b.at(now_s, speed_mps)
    r0n, r0e = an - bn, ae - be
    for t1 in times[1:]:
        an, ae = a.at(t1, speed_mps)
        bn, be = b.at(t1, speed_mps)
        r1n, r1e = an - bn, ae - be
        dn, de = r1n - r0n, r1e - r0e
        dd = dn * dn + de * de
        f = 0.0 if dd <= 0 else min(max(-(r0n * dn + r0e * de) / dd, 0.0), 1.0)
        best2 = min(best2, (r0n + f * dn) ** 2 + (r0e + f * de) ** 2)
        r0n, r0e = r1n, r1e
    return math.sqrt(best2 + dz2)


class Avoider:
    """Decides the vertical offset of UAV ``uav`` (see the module docstring)."""

    def __init__(self, uav: int, *, min_separation_m: float, margin_m: float, offset_m: float,
                 lookahead_s: float, clear_s: float, speed_mps: float) -> None:
        self.uav = uav
        self.alarm_m = min_separation_m + margin_m
        self.offset_m = offset_m
        self.lookahead_s = lookahead_s
        self.clear_s = clear_s
        self.speed_mps = speed_mps
        self.offset_now_m = 0.0
        self._last_conflict_s = -math.inf
        self.alerts = 0  # predicted conflicts that made this UAV climb
        self.closest_predicted_m = math.inf

    def update(self, own: Track, peers: Iterable[Track], now_s: float) -> float:
        """The altitude offset (m, >= 0) to fly now, given the latest tracks."""
        yield_to = False
        for p in peers:
            if p.uav == self.uav or now_s - p.t_s > self.lookahead_s + self.clear_s:
                continue  # stale: a peer that stopped reporting is not predicted
            # compare at the altitudes they fly without our offset: whether to climb
            base = Track(own.uav, own.t_s, own.n_m, own.e_m, own.alt_m - self.offset_now_m,
                         own.to_n_m, own.to_e_m)
            d = closest_approach_m(base, p, now_s, self.lookahead_s, self.speed_mps)
            self.closest_predicted_m = min(self.closest_predicted_m, d)
            if d < self.alarm_m and self.uav > p.uav:
                yield_to = True
        if yield_to:
            if self.offset_now_m == 0.0:
                self.alerts += 1
            self._last_conflict_s = now_s
            self.offset_now_m = self.offset_m
        elif self.offset_now_m and now_s - self._last_conflict_s >= self.clear_s:
            self.offset_now_m = 0.0
        return self.offset_now_m
