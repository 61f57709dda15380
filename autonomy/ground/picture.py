"""The swarm as a ground station sees it: the latest of every agent's messages, in one place.

:class:`SwarmPicture` is pure: :meth:`SwarmPicture.on_message` takes a decoded message
with the UAV of its key and the wall time of its arrival; the queries say, per UAV, what it
is doing (:meth:`rows`), whether the maps agree (:meth:`agreement`: the map digests of the
latest checkpoint step every live agent published), the planned paths, the tracks flown
(from each ``AgentState``'s position), the coarse belief map, the search area and the
confirmed targets.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.keys import Kind
from protocol.mavlink import mode_name
from protocol.messages import (
    AgentState,
    AgentStatus,
    MapDigest,
    PlanMsg,
    SearchAreaMsg,
    TargetReport,
    TruthTargets,
)


@dataclass
class UavView:
    """What the ground knows of one UAV's agent."""

    uav: int
    state: AgentState | None = None
    plan: PlanMsg | None = None
    digests: dict[int, bytes] = field(default_factory=dict)  # checkpoint step -> digest
    coarse: Any = None  # the latest MapDigest's block means (bx, by) float32, if sent
    coarse_step: int = -1
    track: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=4000))
    track_total: int = 0  # positions ever appended (the deque keeps the last 4000)
    alive: bool = False
    last_wall: float = 0.0


class SwarmPicture:
    """The latest of each agent's messages (see the module docstring)."""

    def __init__(self, *, keep_digests: int = 16) -> None:
        self.uavs: dict[int, UavView] = {}
        self.area: SearchAreaMsg | None = None
        self.targets: TargetReport | None = None
        self.truth: TruthTargets | None = None  # a simulation's true targets
        self.keep_digests = keep_digests
        self.messages = 0
        self.rejected = 0

    def _uav(self, uav: int) -> UavView:
        v = self.uavs.get(uav)
        if v is None:
            v = self.uavs[uav] = UavView(uav)
        return v

    def on_alive(self, uav: int, alive: bool) -> None:
        self._uav(uav).alive = alive

    def on_message(self, kind: Kind, uav: int, msg: Any, wall: float) -> None:
        """One decoded message from key ``kind/uav`` (others are ignored; ``sim/targets``
        has no UAV: -1)."""
        self.messages += 1
        if kind is Kind.SIM_TARGETS:
            if isinstance(msg, TruthTargets):
                self.truth = msg
            return
        v = self._uav(uav)
        v.last_wall = wall
        if kind is Kind.STATE and isinstance(msg, AgentState):
            if v.state is None or msg.sim_time_us >= v.state.sim_time_us:
                v.state = msg
                pos = (msg.lat_e7 * 1e-7, msg.lon_e7 * 1e-7)
                if msg.armed and (not v.track or v.track[-1] != pos):
                    v.track.append(pos)
                    v.track_total += 1
        elif kind is Kind.PLAN and isinstance(msg, PlanMsg):
            if v.plan is None or msg.step >= v.plan.step:
                v.plan = msg
        elif kind is Kind.DIGEST and isinstance(msg, MapDigest):
            v.digests[msg.step] = bytes(msg.digest)
            for old in sorted(v.digests)[:-self.keep_digests]:
                del v.digests[old]
            if msg.coarse is not None and msg.step >= v.coarse_step:
                v.coarse, v.coarse_step = msg.coarse, msg.step
        elif kind is Kind.AREA and isinstance(msg, SearchAreaMsg):
            if self.area is None or msg.sim_time_us >= self.area.sim_time_us:
                self.area = msg
        elif kind is Kind.TARGETS and isinstance(msg, TargetReport):
            if self.targets is None or msg.step >= self.targets.step:
                self.targets = msg

    # ------------------------------------------------------------------ queries
    def live(self) -> list[UavView]:
        return [v for _, v in sorted(self.uavs.items()) if v.alive or v.state is not None]

    def agreement(self) -> tuple[int | None, bool | None]:
        """(the latest checkpoint step every live agent published a digest of, whether
        their digests there are equal); (None, None) before there is one."""
        views = [v for v in self.live() if v.digests]
        if not views:
            return None, None
        common = set.intersection(*(set(v.digests) for v in views))
        if not common:
            return None, None
        step = max(common)
        return step, len({v.digests[step] for v in views}) == 1

    def rows(self, frame: str = "plane") -> list[dict[str, Any]]:
        """One dict per UAV for a table (the agent's own counters and its map digest)."""
        step, _ = self.agreement()
        ref = None
        views = self.live()
        if step is not None:
            vals = [v.digests[step] for v in views if step in v.digests]
            ref = max(set(vals), key=vals.count)
        n_alive = sum(v.alive for v in views)
        out = []
        for v in views:
            s = v.state
            d = v.digests.get(step) if step is not None else None
            out.append({
                "uav": v.uav, "alive": v.alive,
                "status": AgentStatus(s.status).name if s else "?",
                "mode": mode_name(s.flight_mode, frame) if s else "?",
                "armed": bool(s.armed) if s else None,
                "step": s.step if s else None, "decisions": s.decisions if s else None,
                "peers": max(n_alive - (1 if v.alive else 0), 0),
                "sent": s.msgs_sent if s else None, "received": s.msgs_received if s else None,
                "rejected": s.msgs_rejected if s else None,
                "digest": d.hex()[:8] if d else "", "agrees": None if d is None else d == ref,
                "targets": s.targets_confirmed if s else None,
            })
        return out

    def coarse_map(self) -> tuple[int, Any] | None:
        """(step, block means) of the newest coarse map any agent sent."""
        best = max((v for v in self.uavs.values() if v.coarse is not None),
                   key=lambda v: v.coarse_step, default=None)
        if best is None:
            return None
        return best.coarse_step, np.asarray(best.coarse)
