"""The altitude offset the agent flies above ``alt_m``: the plan's and the reactive layer's.

Pure (no sockets, no clock: every call takes the sim time). Two reasons make a UAV fly the
mission's ``avoid_offset_m`` (:class:`protocol.mission.AreaAgentConfig`) higher, and it flies
the higher of the two offsets:

* **the plan's** (:meth:`AltitudeKeeper.after_plan`): a decision's next legs pass within
  ``avoid_near_m`` of a lower-id peer's planned legs (:meth:`AgentCore.decide
  <autonomy.agent.core.AgentCore.decide>` finds them);
* **the reactive layer's** (:meth:`AltitudeKeeper.on_position`,
  :class:`autonomy.agent.avoid.Avoider`): a peer's reported path, predicted from its latest
  ``AgentState`` (:meth:`AltitudeKeeper.on_peer_state`), comes too close to this UAV's;
  checked at most once a second of sim time.

Positions are mapped to the area frame's north/east metres by one linear map at the
area's centre (:class:`protocol.geodesy.LocalLinear`): relative positions of nearby UAVs
are what matters, and it is exact enough there. Altitudes are metres above the WGS-84
ellipsoid.
"""

from __future__ import annotations

import contextlib
import math

from autonomy.agent.avoid import Avoider, Track
from autonomy.agent.config import AgentConfig
from autonomy.agent.trigger import CellCentres
from autonomy.core.planner import UavState
from protocol.errors import ProtocolError
from protocol.geodesy import AreaFrame, LocalLinear
from protocol.messages import AgentState
from protocol.mission import AreaAgentConfig
from protocol.search import SearchConfig

#: sim seconds between two checks of the reactive layer
CHECK_EVERY_S = 1.0


class AltitudeKeeper:
    """UAV ``uav``'s altitude offset (see the module docstring); ``centres`` are the area's
    cell centres, ``step_s`` the decision step (the paced speed is one cell a step)."""

    def __init__(self, uav: int, frame: AreaFrame, centres: CellCentres,
                 search: SearchConfig, cfg: AgentConfig, swarm: AreaAgentConfig, *,
                 step_s: float) -> None:
        self.uav = uav
        self.frame = frame
        self.centres = centres
        self.offset_m = swarm.avoid_offset_m
        lookahead_s = cfg.avoid_lookahead_steps * step_s
        self.avoider = Avoider(
            uav, min_separation_m=search.min_separation_m, margin_m=search.separation_margin_m,
            offset_m=swarm.avoid_offset_m, lookahead_s=lookahead_s, clear_s=lookahead_s,
            speed_mps=frame.cell_m / step_s)
        w_m, h_m = frame.shape[0] * frame.cell_m, frame.shape[1] * frame.cell_m
        self._lin = LocalLinear.at(frame, *frame.ned_to_latlon(h_m / 2, w_m / 2)[:2])
        self.peer_tracks: dict[int, Track] = {}
        self.plan_offset_m = 0.0  # the last decision's (0 or offset_m)
        self._next_check_s = -math.inf

    @property
    def alerts(self) -> int:
        """Predicted conflicts that made this UAV climb."""
        return self.avoider.alerts

    def track(self, uav: int, t_s: float, lat_deg: float, lon_deg: float, alt_m: float,
              cell: UavState) -> Track:
        """UAV ``uav`` at sim ``t_s`` flying to ``cell``'s centre, in the area frame."""
        n, e = self._lin.offset_m(lat_deg, lon_deg)
        c = self._lin.offset_m(*self.centres.latlon(cell))
        return Track(uav, t_s, n, e, alt_m, c[0], c[1])

    def on_peer_state(self, st: AgentState) -> None:
        """A peer's reported position and target cell (one it cannot place is ignored)."""
        with contextlib.suppress(ValueError, ProtocolError):
            self.peer_tracks[st.uav] = self.track(
                st.uav, st.sim_time_us * 1e-6, st.lat_e7 * 1e-7, st.lon_e7 * 1e-7,
                st.alt_m, UavState(int(st.cell[0]), int(st.cell[1]), 0))

    def on_position(self, now_s: float, lat_deg: float, lon_deg: float, rel_alt_m: float,
                    target: UavState) -> float | None:
        """This UAV's position (``rel_alt_m`` above the area's origin) on its way to
        ``target``: the offset to fly after the reactive layer's check, or None when it is
        off (``avoid_offset_m`` 0) or not due yet."""
        if self.offset_m <= 0 or now_s < self._next_check_s:
            return None
        self._next_check_s = now_s + CHECK_EVERY_S
        own = self.track(self.uav, now_s, lat_deg, lon_deg, self.frame.alt0_m + rel_alt_m,
                         target)
        return max(self.avoider.update(own, self.peer_tracks.values(), now_s),
                   self.plan_offset_m)

    def after_plan(self, near: bool) -> float:
        """A decision was made, its next legs ``near`` a lower-id peer's or not: the offset
        to fly from now."""
        self.plan_offset_m = self.offset_m if near else 0.0
        return max(self.plan_offset_m, self.avoider.offset_now_m)
