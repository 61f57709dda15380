"""The pure core of one UAV agent: peers, plans, DMPC decisions and the command they give.

No sockets, no clock reads: every entry point takes ``now_s`` (simulated seconds on the
swarm's shared clock). The process around it (:mod:`autonomy.agent.process`) reads MAVLink
and Zenoh, calls these methods and sends or publishes what they return. The map itself is
a :class:`autonomy.core.merge.MergedCIM` (the order-independent merge of every UAV's
observations); global steps are :func:`protocol.mission.decision_step` of the shared clock.

Decisions (:class:`AgentCore`)
------------------------------
The decision point is the vehicle reaching the centre of its target cell. The core then
finalizes what the clock allows, builds the working map, drops peers that are not alive or
whose latest plan is older than ``peer_plan_max_age_steps``, plans with
:func:`autonomy.core.planner.plan` and returns the :class:`Command` of the step: the next
cell (the first move of the plan, always a legal move of §2.2: it is checked) and its
centre as the guided point, the speed that flies the leg in one step
(:func:`autonomy.agent.limits.leg_speed_mps`), the lower-id peers whose planned legs pass
near the next two and the altitude offset that follows (:mod:`autonomy.agent.altitude`),
and, when the own reading of the reached cell never came, the steps to ask the world for
again. Between decisions it keeps the reactive separation's input (the peers' reported
states, the vehicle's positions) and says where a rejoining UAV starts
(:func:`rejoin_state`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonomy.agent.altitude import AltitudeKeeper
from autonomy.agent.config import AgentConfig
from autonomy.agent.detector import Converted, DetectorContext, convert
from autonomy.agent.limits import leg_speed_mps
from autonomy.agent.trigger import CellCentres
from autonomy.core import grid
from autonomy.core.cim import CIM
from autonomy.core.merge import AddResult, Checkpoint, MergedCIM
from autonomy.core.observations import Observations
from autonomy.core.planner import Plan, UavState, plan, warm_up
from autonomy.core.separation import near_peers
from autonomy.errors import AgentError
from protocol.geodesy import AreaFrame
from protocol.messages import AgentState, DetectorReading
from protocol.mission import AreaAgentConfig, decision_step
from protocol.search import SearchConfig


@dataclass(frozen=True)
class Command:
    """What one decision commands (see the module docstring)."""

    step: int  # global step of the decision
    plan: Plan
    state: UavState  # the state the plan starts from (the reached cell)
    target: UavState  # the next cell and the heading flown into it
    peers_used: tuple[int, ...]
    latlon: tuple[float, float]  # the guided point: the target cell's centre (deg)
    leg_speed_mps: float  # flies the leg from ``state`` to ``target`` in one step (capped)
    near_peers: tuple[int, ...]  # lower-id peers whose planned legs pass near the next two
    alt_offset_m: float  # to fly above ``alt_m`` from now (the plan's or the reactive one)
    ask_readings: tuple[int, int] | None  # steps [start, stop) to ask the world for again


def rejoin_state(frame: AreaFrame, shape: tuple[int, int], lat_deg: float, lon_deg: float,
                 course_deg: float, mask: NDArray[np.bool_] | None) -> UavState:
    """A rejoining agent's first target: the viable state nearest to the vehicle's cell
    (clipped into the grid) and its course rounded to one of the 8 headings."""
    n, e, _ = frame.latlon_to_ned(lat_deg, lon_deg, frame.alt0_m)
    ix, iy = int(math.floor(e / frame.cell_m)), int(math.floor(n / frame.cell_m))
    h = int(round(course_deg / 45.0)) % grid.N_HEADINGS
    return UavState(*grid.nearest_viable(ix, iy, h, shape, mask))


class AgentCore:
    """One UAV's agent logic: merge, peers, decisions. Pure; see the module docstring.

    ``frame`` is the area (of ``base``'s shape and cell size); ``start`` the state of the
    first target cell (the UAV's entry cell and heading): the process flies there first,
    and the first decision happens on reaching it. ``detector`` says how readings of the
    detector input are checked (None: none is accepted).
    """

    def __init__(
        self,
        uav: int,
        n_uavs: int,
        base: CIM,
        search_cfg: SearchConfig,
        cfg: AgentConfig,
        *,
        frame: AreaFrame,
        step_s: float,
        start: UavState,
        horizon: int | None = None,
        detector: DetectorContext | None = None,
        swarm: AreaAgentConfig | None = None,
    ) -> None:
        if not 0 <= uav < n_uavs:
            raise AgentError(f"uav {uav} is not in [0, {n_uavs})")
        self.uav = int(uav)
        self.n_uavs = int(n_uavs)
        self.cfg = cfg
        #: the mission's settings every agent shares (the give-way rule)
        self.swarm = swarm if swarm is not None else AreaAgentConfig()
        self.search_cfg = search_cfg
        self.horizon = horizon
        self.merge = MergedCIM(base, step_s=step_s, n_uavs=n_uavs, cfg=cfg)
        self.shape = self.merge.shape
        if not grid.viable_states(self.shape)[start.ix, start.iy, start.heading]:
            raise AgentError(f"start state {start} is not in the viability kernel")
        if tuple(frame.shape) != self.shape or frame.cell_m != base.cell_m:
            raise AgentError(f"area frame {frame.shape} x {frame.cell_m} m is not the map's "
                             f"{self.shape} x {base.cell_m} m")
        self.step_s = float(step_s)
        self.cell_m = float(base.cell_m)
        self.frame = frame
        #: every cell centre's lat/lon (the guided points)
        self.centres = CellCentres(frame)
        #: the altitude offset flown: the plan's and the reactive layer's
        self.altitude = AltitudeKeeper(self.uav, frame, self.centres, search_cfg, cfg,
                                       self.swarm, step_s=self.step_s)
        #: the cell the vehicle is flying to (its state on arrival)
        self.target: UavState = start
        self.peer_plans: dict[int, Plan] = {}
        self.alive: set[int] = set()
        self.decisions = 0
        self.last_plan: Plan | None = None
        #: how readings of the detector input are checked (None: not accepted)
        self.detector = detector
        warm_up(self.shape, search_cfg, horizon=horizon)

    # ------------------------------------------------------------------ inputs
    def on_own_observations(self, obs: Observations, now_s: float) -> AddResult:
        """Own looks, already as observations (the same merge as a detector reading's)."""
        return self.merge.add(obs, now_s, sender=self.uav)

    def on_detector_reading(self, reading: DetectorReading,
                            now_s: float) -> tuple[AddResult, Converted | None]:
        """A reading of this UAV's detector (the detector input; the Python way in,
        :mod:`autonomy.agent.detector`): checked, turned into looks and merged. A refused
        reading changes nothing; ``AddResult.rejected`` is then ``detect_<reason>``."""
        if self.detector is None:
            return AddResult(rejected="detect_off"), None
        conv, why = convert(reading, self.detector, now_s)
        if conv is None:
            return AddResult(rejected=f"detect_{why}"), None
        return self.merge.add(conv.looks, now_s, sender=self.uav), conv

    def on_peer_observations(self, peer: int, obs: Observations, now_s: float) -> AddResult:
        """A peer's CIM delta (its own observations)."""
        if peer == self.uav or not 0 <= peer < self.n_uavs:
            r = AddResult(rejected="uav")
            self.merge.counters.rejected["uav"] += 1
            return r
        return self.merge.add(obs, now_s, sender=peer)

    def on_peer_plan(self, p: Plan, now_s: float) -> str | None:
        """Store a peer's latest plan; returns a rejection reason or None."""
        u = int(p.uav)
        if u == self.uav or not 0 <= u < self.n_uavs:
            return "uav"
        cells = np.asarray(p.cells)
        if cells.ndim != 2 or cells.shape[1] != 2:
            return "shape"
        if not np.all(grid.in_area(cells[:, 0], cells[:, 1], self.shape)):
            return "cell"
        g = decision_step(now_s, self.step_s)
        if p.step < 0 or p.step > g + self.cfg.future_steps:
            return "step"
        old = self.peer_plans.get(u)
        if old is None or p.step >= old.step:
            self.peer_plans[u] = p
        return None

    def on_peer_alive(self, peer: int, alive: bool) -> None:
        """Liveliness token ``alive/<peer>`` appeared (True) or vanished (False)."""
        if peer == self.uav:
            return
        if alive:
            self.alive.add(int(peer))
        else:
            self.alive.discard(int(peer))
            self.peer_plans.pop(int(peer), None)

    def tick(self, now_s: float) -> list[Checkpoint]:
        """Advance the finalized map as far as the clock allows (call often)."""
        return self.merge.finalize(now_s)

    def prepare(self, now_s: float) -> None:
        """Precompute between decisions the replay a decision will need (off its latency
        path): to the current step ``g``, and to ``g + 1`` once this UAV and every alive
        peer have logged an observation of ``g`` (the next decision, in ``g + 1``, then
        only folds its own step; a later observation of ``g`` drops the replay again)."""
        g = decision_step(now_s, self.step_s)
        if g < 0:
            return
        self.merge.prepare(g)
        if self.merge.senders(g) >= self.alive | {self.uav}:
            self.merge.prepare(g + 1)

    def uav_states(self, now_s: float) -> list[tuple[int, int, int]]:
        """Where the UAVs are as far as this agent knows: its own target cell and each
        alive peer's latest plan at the current step, as (ix, iy, heading)."""
        g = decision_step(now_s, self.step_s)
        t = self.target
        out = [(t.ix, t.iy, t.heading)]
        for p in self.usable_peers(g).values():
            st = p.state_at(g)
            out.append((int(st.ix), int(st.iy), int(st.heading)))
        return out

    # ------------------------------------------------------------------ decisions
    def usable_peers(self, g: int) -> dict[int, Plan]:
        """Peers' plans that count: alive and not older than the max age."""
        max_age = self.cfg.peer_plan_max_age_steps
        return {
            u: p
            for u, p in sorted(self.peer_plans.items())
            if u in self.alive and g - int(p.step) <= max_age
        }

    def decide(self, now_s: float, *, reading_missed: bool = False) -> Command:
        """The vehicle reached :attr:`target`: plan from there and command the next cell
        (``reading_missed``: the own reading of the reached cell never came)."""
        g = decision_step(now_s, self.step_s)
        self.merge.finalize(now_s)
        state = self.target
        cim = self.merge.working(g)
        peers = self.usable_peers(g)
        pl = plan(cim, self.uav, state, peers, self.search_cfg, horizon=self.horizon)
        nxt = UavState(
            int(np.asarray(pl.cells)[0][0]), int(np.asarray(pl.cells)[0][1]),
            int(np.asarray(pl.headings)[0]),
        )
        self._check_move(state, nxt)
        self.target = nxt
        self.decisions += 1
        self.last_plan = pl
        used = tuple(peers)
        near = self._near_peers(g, state, pl, used)
        return Command(
            step=g, plan=pl, state=state, target=nxt, peers_used=used,
            latlon=self.centres.latlon(nxt),
            leg_speed_mps=leg_speed_mps(state, nxt, self.cell_m, self.step_s,
                                        self.cfg.pace_speed_max_mps),
            near_peers=near, alt_offset_m=self.altitude.after_plan(bool(near)),
            ask_readings=(max(0, g - 1), g + 1) if reading_missed else None)

    def _near_peers(self, g: int, state: UavState, pl: Plan,
                    peers_used: tuple[int, ...]) -> tuple[int, ...]:
        """Lower-id peers whose planned legs (one step before, at or after) pass within
        ``avoid_near_m`` of the next two legs of plan ``pl``, made at step ``g`` from
        ``state``: the higher id flies those legs at its vertical offset, with a leg's time
        to climb."""
        if self.swarm.avoid_offset_m <= 0:
            return ()
        lower = {u: [p.state_at(g + m) for m in range(-1, 3)]
                 for u in peers_used if u < self.uav and (p := self.peer_plans.get(u))}
        return near_peers(self.uav, state, np.asarray(pl.cells), lower, 2,
                          self.swarm.avoid_near_m / self.cell_m)

    # ------------------------------------------------------------------ guidance
    def first_leg(self) -> tuple[tuple[float, float], float]:
        """The guided point of :attr:`target` and the speed of a straight leg (one cell a
        step): what the vehicle flies before the first decision."""
        return self.centres.latlon(self.target), self.cell_m / self.step_s

    def rejoin(self, lat_deg: float, lon_deg: float, course_deg: float) -> UavState:
        """A mission under way: the first target is where the vehicle is, on its course
        (:func:`rejoin_state` within the finalized map's search area), not the entry cell."""
        self.target = rejoin_state(self.frame, self.shape, lat_deg, lon_deg, course_deg,
                                   self.merge.finalized.plan_mask)
        return self.target

    def on_position(self, now_s: float, lat_deg: float, lon_deg: float,
                    rel_alt_m: float) -> float | None:
        """The vehicle's position (``rel_alt_m`` above the area origin): the altitude offset
        to fly after the reactive separation's check, or None (no check now)."""
        return self.altitude.on_position(now_s, lat_deg, lon_deg, rel_alt_m, self.target)

    def on_peer_state(self, st: AgentState) -> None:
        """A peer's reported position and target cell (the reactive separation's input)."""
        self.altitude.on_peer_state(st)

    def own_to_share(self, step: int) -> Observations:
        """This UAV's looks of ``step`` and the ``min(window_steps + 1, resend_steps)``
        steps before it: what it publishes (a re-send repairs a lost message; the peers
        drop the duplicates; a look older than the window is final on every peer anyway)."""
        w = min(self.cfg.window_steps + 1, self.cfg.resend_steps)
        return self.merge.recent(range(max(0, step - w), step + 1), self.uav)

    def _check_move(self, a: UavState, b: UavState) -> None:
        for m in grid.legal_moves(a.ix, a.iy, a.heading, self.shape):
            x2, y2, h2 = grid.step(a.ix, a.iy, a.heading, m)
            if (int(x2), int(y2), int(h2)) == (b.ix, b.iy, b.heading):
                return
        raise AgentError(f"planner returned an illegal move {a} -> {b}")
