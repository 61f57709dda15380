"""The decision trigger: when the vehicle has reached its target cell and a decision is ready.

Pure (no sockets, no clock reads): every call takes the wall time (monotonic) of the input
it reports. Two inputs start a decision for the current target cell:

* a position within the mission's ``acceptance_radius_m`` of the cell's centre (the same
  radius as the world's sensing trigger), or a near miss: the vehicle passed
  the centre closer than ``pass_radius_cells`` and is now moving away ("pass");
* the reading of the cell (an own observation, from ``detect/<I>``), which proves a visit
  within the same radius even when a grazing pass put no position sample inside it.

The decision is *ready* at the later of the two, or when the bounded wait
(``obs_wait_wall_s``, from the first of them) expires: :meth:`DecisionTrigger.ready`. The
caller reports only inputs that arrive while it commands the vehicle (``commanding``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonomy.agent.config import AgentConfig
from autonomy.core.planner import UavState
from protocol.errors import OutOfAreaError, ProtocolError
from protocol.geodesy import AreaFrame, LocalLinear

#: own-observation arrival stamps kept (the oldest half is dropped beyond this)
OWN_OBS_KEEP = 256


def cell_centre(frame: AreaFrame, s: UavState) -> tuple[float, float]:
    """Lat/lon (deg) of the centre of ``s``'s cell (the exact conversion, ~0.3 ms)."""
    lat, lon = frame.cell_to_latlon(np.int64(s.ix), np.int64(s.iy))
    return float(lat), float(lon)


class CellCentres:
    """Lat/lon (deg) of every cell centre of the area, converted once, vectorised: the
    agent looks a centre up at each decision and for each peer report, and the exact
    scalar conversion would put ~0.3 ms on the decision's latency path each time."""

    def __init__(self, frame: AreaFrame) -> None:
        nx, ny = (int(v) for v in frame.shape)
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        lat, lon = frame.cell_to_latlon(ix, iy)
        self.lat_deg: NDArray[np.float64] = np.asarray(lat, dtype=np.float64)  # (nx, ny)
        self.lon_deg: NDArray[np.float64] = np.asarray(lon, dtype=np.float64)  # (nx, ny)

    def latlon(self, s: UavState) -> tuple[float, float]:
        """Lat/lon (deg) of the centre of ``s``'s cell; raises :class:`OutOfAreaError`."""
        nx, ny = self.lat_deg.shape
        if not (0 <= s.ix < nx and 0 <= s.iy < ny):
            raise OutOfAreaError(f"cell ({s.ix}, {s.iy}) is outside the {nx}x{ny} area")
        return float(self.lat_deg[s.ix, s.iy]), float(self.lon_deg[s.ix, s.iy])


@dataclass(frozen=True)
class Ready:
    """A decision that is ready to be taken (see :meth:`DecisionTrigger.ready`)."""

    step: int  # the step to decide at: the clock's, or the own reading's if later
    ready_wall: float  # when the agent had what it needed (or the wait expired)
    wait_ms: float  # from the first input to ready_wall
    obs_timed_out: bool  # no own reading of the cell came within the wait
    position_timed_out: bool  # no position inside the radius came within the wait


class DecisionTrigger:
    """Acceptance radius, near-miss pass and the bounded wait for the second input."""

    def __init__(self, frame: AreaFrame, cfg: AgentConfig, acceptance_radius_m: float,
                 centres: CellCentres | None = None) -> None:
        self.frame = frame
        self.centres = centres if centres is not None else CellCentres(frame)
        #: the mission's (:class:`protocol.mission.AreaAgentConfig`): the world senses there
        self.acceptance_radius_m = float(acceptance_radius_m)
        self.pass_radius_m = cfg.pass_radius_cells * frame.cell_m
        self.obs_wait_wall_s = cfg.obs_wait_wall_s
        self.future_steps = cfg.future_steps
        self.pending: float | None = None  # wall time of the first input of a decision
        self.pos_reached_wall: float | None = None  # position inside the radius (this one)
        self.reached_target: UavState | None = None  # the target a decision was taken at
        self.own_obs_wall: dict[tuple[int, int, int], float] = {}  # (step, ix, iy) -> arrival
        self._prev_d: tuple[UavState, float] | None = None  # (target, m), last sample
        self._geo: tuple[UavState, LocalLinear] | None = None  # target's linearised frame

    # ---------------------------------------------------------------- geometry
    def distance_m(self, target: UavState, lat: float, lon: float) -> float:
        """Horizontal distance (m, area frame) from ``lat, lon`` to ``target``'s centre.

        Called for every position sample, so the exact frame is linearised once per target
        (:class:`protocol.geodesy.LocalLinear`, < 0.3 m error within 1.5 km, far below the
        150 m radius): the exact conversion cost ~0.3 ms a sample, most of the agent's CPU
        at speedup 100."""
        if self._geo is None or self._geo[0] != target:
            self._geo = (target, LocalLinear.at(self.frame, *self.centres.latlon(target)))
        return self._geo[1].distance_m(lat, lon)

    def at_target(self, target: UavState, lat: float, lon: float) -> str | None:
        """The vehicle reached ``target``: within the acceptance radius, or it passed it
        closer than the pass radius and is now moving away (a near miss, e.g. a fast plane
        whose turn circle is wider than the radius; the vehicle then circles the point
        outside the radius, so without this rule the agent would wait for ever):
        ``"radius"`` / ``"pass"``, else None (also when the position is outside the area
        frame's domain). Call once per position sample (it keeps the previous distance).
        The world takes no reading on a pass: the decision is taken after the bounded
        observation wait, without an own reading of the cell (``pass_reached`` counts)."""
        try:
            d = self.distance_m(target, lat, lon)
        except ProtocolError:
            self._prev_d = None
            return None
        prev, self._prev_d = self._prev_d, (target, d)
        if d <= self.acceptance_radius_m:
            return "radius"
        if prev is not None and prev[0] == target and prev[1] <= self.pass_radius_m and \
                d > prev[1]:
            return "pass"
        return None

    # ---------------------------------------------------------------- inputs
    def on_position(self, target: UavState, lat: float, lon: float, wall: float, *,
                    commanding: bool) -> str | None:
        """A position sample; returns ``"radius"``/``"pass"`` when it starts a decision."""
        at = self.at_target(target, lat, lon)  # every sample: it keeps the last distance
        if commanding and self.pending is None and self.reached_target != target:
            if at:
                self.pending = wall
                self.pos_reached_wall = wall
                return at
        elif self.pending is not None and self.pos_reached_wall is None and at:
            # the world's reading came first: the position reached it now
            self.pos_reached_wall = wall
        return None

    def on_own_obs(self, target: UavState, step: int, cells: list[list[int]], wall: float,
                   *, commanding: bool) -> None:
        """The world's reading of ``cells`` (``[ix, iy]`` each) at ``step``, arrived at
        ``wall``."""
        for ix, iy in cells:
            self.own_obs_wall.setdefault((step, ix, iy), wall)
        if commanding and self.pending is None and self.reached_target != target and \
                [target.ix, target.iy] in cells:
            # The world sensed the target cell: the vehicle visited it (<= the same
            # radius), even if no position message of ours fell inside the radius (a
            # grazing pass between two samples). Wait (bounded) for the position too.
            self.pending = wall
        if len(self.own_obs_wall) > OWN_OBS_KEEP:
            for k in sorted(self.own_obs_wall)[:OWN_OBS_KEEP // 2]:
                del self.own_obs_wall[k]

    def cancel(self) -> None:
        """Forget a decision in progress (the agent stopped commanding)."""
        self.pending = None
        self.pos_reached_wall = None

    # ---------------------------------------------------------------- the wait
    def wait_left_s(self, wall: float) -> float | None:
        """Wall seconds until the bounded wait expires (None: no decision in progress)."""
        if self.pending is None:
            return None
        return max(0.0, self.pending + self.obs_wait_wall_s - wall)

    def _own_obs_arrival(self, target: UavState, g: int) -> tuple[int, float] | None:
        for s in range(max(0, g - 1), g + self.future_steps + 1):
            w = self.own_obs_wall.get((s, target.ix, target.iy))
            if w is not None:
                return s, w
        return None

    def ready(self, target: UavState, g: int, wall: float) -> Ready | None:
        """The decision for ``target`` at clock step ``g``, if it is ready at ``wall``:
        both inputs are in, or the wait expired. Ends the wait (the caller decides now)."""
        if self.pending is None:
            return None
        got = self._own_obs_arrival(target, g)
        pos = self.pos_reached_wall
        deadline = self.pending + self.obs_wait_wall_s
        if (got is None or pos is None) and wall < deadline:
            return None  # keep waiting (bounded) for the second of the two inputs
        step = g if got is None else max(g, got[0])
        ready = deadline if (got is None or pos is None) else max(pos, got[1])
        r = Ready(step=step, ready_wall=ready, wait_ms=(ready - self.pending) * 1e3,
                  obs_timed_out=got is None, position_timed_out=pos is None)
        self.cancel()
        return r

    def decided(self, target: UavState) -> None:
        """A decision was taken (or failed) at ``target``: it starts no other one."""
        self.reached_target = target
