"""The agent's side that faces the operator: search areas from the GCS, targets told back.

:class:`OperatorChannel` joins the pure parts (:class:`~autonomy.agent.area.AreaKeeper`,
:class:`~autonomy.agent.announce.TargetAnnouncer`) to the agent's outputs: the vehicle
link's STATUSTEXT (which the vehicle routes to every ground station on it) and the Zenoh
bus (``area/<I>``, ``targets/<I>``). The process calls it from its loop.
"""

from __future__ import annotations

import logging

from autonomy.agent.announce import TargetAnnouncer
from autonomy.agent.area import AreaKeeper
from autonomy.agent.bus import AgentBus
from autonomy.agent.core import AgentCore
from autonomy.agent.counters import OperatorCounts, Rejections
from autonomy.agent.link import Action
from protocol.keys import Kind
from protocol.mavlink import mavlink2
from protocol.messages import SearchAreaMsg

log = logging.getLogger("swarm.agent")


class OperatorChannel:
    """Areas in, targets out, for one agent (see the module docstring)."""

    def __init__(self, core: AgentCore, areas: AreaKeeper, announcer: TargetAnnouncer,
                 action: Action, bus: AgentBus, counts: OperatorCounts,
                 rejected: Rejections) -> None:
        self.core = core
        self.areas = areas
        self.announcer = announcer
        self.action = action  # STATUSTEXT to the vehicle and its ground stations
        self.bus = bus
        self.counts = counts
        self.rejected = rejected
        self._announced_f = -1  # the finalized step the targets were last looked at

    def on_fence(self, fence_id: int, items: list[tuple[int, float, float, float]],
                 now: float) -> None:
        """The vehicle's geofence changed (a GCS uploaded one): announce the new search
        area, or say by STATUSTEXT why it was refused (the old area stays)."""
        msg, why = self.areas.from_fence(fence_id, items, now, self.core.uav_states(now))
        if msg is None:
            log.warning("agent %d: search area refused: %s", self.core.uav, why)
            self.action.status_text(f"area refused: {why}", mavlink2.MAV_SEVERITY_WARNING)
            return
        what = "whole grid" if msg.clear else f"{self.areas.history[-1]['cells']} cells"
        log.info("agent %d: search area %s from step %d", self.core.uav, what,
                 msg.effective_step)
        self.action.status_text(f"search area: {what} from step {msg.effective_step}")
        self.bus.put(Kind.AREA, msg)

    def on_peer_area(self, msg: SearchAreaMsg) -> None:
        """A search area another agent announced (its vehicle's GCS drew it)."""
        why = self.areas.from_peer(msg)
        if why:
            self.rejected.add("area", f"from agent {msg.uav}: {why}")
        else:
            self.counts.peer_areas += 1

    def announce(self, now: float) -> None:
        """New or moved confirmed targets: STATUSTEXT and a TargetReport on
        ``targets/<I>``; looked at each time the finalized map moves on."""
        final = self.core.merge.finalized
        if final.step == self._announced_f:
            return
        self._announced_f = final.step
        lines, report = self.announcer.update(final.confirmed(), final.step, now)
        for line in lines:
            self.action.status_text(line, mavlink2.MAV_SEVERITY_NOTICE)
            self.counts.targets_announced += 1
        if report is not None:
            self.bus.put(Kind.TARGETS, report)
