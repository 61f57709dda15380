"""The agent process's loop: vehicle link and Zenoh in, the core's commands out.

:class:`AgentProcess` wires one :class:`autonomy.agent.core.AgentCore` to its vehicle
(:class:`autonomy.agent.link.VehicleLink`), the swarm (:class:`autonomy.agent.bus.AgentBus`)
and the clock (:mod:`autonomy.agent.clock`), and does only I/O: :meth:`AgentProcess.loop`
reads the inputs, calls the core, and sends and publishes what it returns.

* **Intake**: one table, :attr:`AgentProcess.intake`, from each key kind to the message
  type it carries and the handler that takes it (:class:`autonomy.agent.bus.Intake`); the
  bus checks every message before a handler sees it, and whatever is refused is counted
  per reason (:class:`autonomy.agent.counters.Rejections`).
* **Decision point** (:class:`autonomy.agent.trigger.DecisionTrigger`): the vehicle reached
  the target cell (acceptance radius or near-miss pass) or the reading of that cell came;
  the agent then waits at most ``obs_wait_wall_s`` for the other input, calls
  :meth:`AgentCore.decide` and acts on its :class:`~autonomy.agent.core.Command`: the
  guided point and its leg speed (leg pacing, :mod:`autonomy.agent.limits`) go out as the
  setpoint, a new altitude offset as the same point at the new height, then its CIM delta
  (:meth:`AgentCore.own_to_share`), plan and state are published and, when the reading of
  the cell never came, the world is asked for it again. An own observation that no
  decision has published yet (it came after the wait, or after the last decision) is
  published at once.
* **Latency** (``decision_to_setpoint_ms`` in the report): from the moment the agent has
  what it needs to decide to the setpoint written to the socket (the definition, and the
  precomputation that keeps it short: :mod:`autonomy.agent.report`).
* **Publishing**: an ``AgentState`` with each decision and each status change, between
  them at most ``state_hz`` (wall) and ``state_min_steps`` decision steps of sim time apart
  (so the state bytes per step stay bounded at any speedup); each checkpoint's digest (the
  last ``DIGESTS_PER_PASS`` of a pass that finalizes several), the
  map's block means with it from one agent per checkpoint in turn
  (:func:`autonomy.agent.bus.sends_map`).
* **Joining** (:mod:`autonomy.agent.repair`): before the loop it asks the peers for the
  swarm's history; a mission under way makes it rejoin from its vehicle's cell and course
  (:meth:`AgentCore.rejoin`).
* **Preflight** (:func:`autonomy.agent.limits.preflight`): the vehicle's parameters at
  connection; a vehicle that cannot fly the paced legs stops the agent.

After ``steps`` decisions it says so by STATUSTEXT and stops commanding; without
``keep_merging`` the loop then ends, with it it keeps merging (and publishing its own
late observations) until :attr:`AgentProcess.stop` is set.
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from typing import Any

from autonomy.agent.announce import TargetAnnouncer
from autonomy.agent.area import AreaKeeper
from autonomy.agent.bus import AgentBus, Intake, Route, sends_map
from autonomy.agent.clock import AgentClock, SharedClock, VehicleClock, make_clock
from autonomy.agent.config import AgentConfig
from autonomy.agent.core import AgentCore, Command
from autonomy.agent.counters import AgentCounters
from autonomy.agent.detector import DetectorContext
from autonomy.agent.gc_policy import CollectorPolicy
from autonomy.agent.intel import prior_of
from autonomy.agent.limits import preflight
from autonomy.agent.link import VehicleLink
from autonomy.agent.operator import OperatorChannel
from autonomy.agent.options import AgentOptions
from autonomy.agent.repair import HistoryKeeper
from autonomy.agent.report import Latencies, agent_report, write_outputs
from autonomy.agent.telemetry import Position
from autonomy.agent.trigger import DecisionTrigger
from autonomy.agent.wire import delta_looks, plan_of
from autonomy.core.cim import CIM
from autonomy.core.planner import UavState
from autonomy.errors import AutonomyError
from protocol.config import ConfigError
from protocol.errors import MessageError
from protocol.keys import KeySpace, Kind
from protocol.mavlink import mavlink2
from protocol.messages import (
    AgentState,
    AgentStatus,
    CimDelta,
    DetectorReading,
    MapDigest,
    ObsHistory,
    PlanMsg,
    SearchAreaMsg,
)
from protocol.mission import Mission, decision_step, entry_cells

log = logging.getLogger("swarm.agent")

#: the loop's longest wait for input (it also paces the state and heartbeat timers)
LOOP_WAIT_WALL_S = 0.02
#: the checkpoint digests one pass of the loop publishes at most: the latest ones it
#: finalized, oldest first. A slow pass can finalize two (and a peer's comparison or a
#: joining agent's repair may look for either); a joining agent finalizes its whole history
#: at once and sends only these.
DIGESTS_PER_PASS = 3


class AgentProcess:
    """State and loop of one ``swarm agent`` process (see the module docstring).

    ``mission`` is what every agent of the swarm shares (scenario, search config, the
    acceptance radius, the intelligence prior, the search area), ``cfg`` this agent's own
    settings; ``signing_key`` the MAVLink 2 key (None: unsigned). Raises ``ConfigError`` /
    ``ProtocolError`` / ``AutonomyError`` for a configuration that cannot run.
    """

    def __init__(self, opts: AgentOptions, mission: Mission, cfg: AgentConfig, *,
                 signing_key: bytes | None = None) -> None:
        self.opts = opts
        self.uav = opts.instance
        self.sysid = opts.sysid
        scenario, search, area = mission.scenario, mission.search, mission.area
        if self.uav >= scenario.n_uavs:
            raise ConfigError(f"--instance {self.uav}: the scenario has {scenario.n_uavs} UAVs")
        self.mission = mission
        self.scenario = scenario
        self.search = search
        self.cfg = cfg
        prior = prior_of(mission.intel, scenario.shape, scenario.cell_m, search)
        self.shape = scenario.shape
        self.step_s = scenario.step_s
        self.frame = scenario.area_frame()
        base = CIM(self.shape, search, cell_m=scenario.cell_m, step_s=self.step_s,
                   prior_p=None if prior is None else prior.p,
                   spreads=None if prior is None else prior.spreads)
        if area is not None:  # the mission's search area
            base.apply_area(area.cell_mask(self.frame))
        e = entry_cells(scenario)[self.uav]
        detector = DetectorContext(
            uav=self.uav, frame=self.frame, step_s=self.step_s, p_d=search.p_d, p_f=search.p_f,
            sensor_ids=frozenset(cfg.sensor_ids) or None,
            utc_start_s=(opts.mission_start_unix_s if opts.clock == "system" else None),
            future_s=cfg.detect_future_s)
        self.core = AgentCore(self.uav, scenario.n_uavs, base, search, cfg, frame=self.frame,
                              step_s=self.step_s, start=UavState(int(e[0]), int(e[1]), 0),
                              detector=detector,
                              swarm=mission.agent)
        self.keys = KeySpace(opts.mission)
        self.clock: AgentClock = make_clock(opts.clock, opts.mission_start_unix_s)
        self.stop = threading.Event()
        self.counts = AgentCounters()  # the agent's tally: each part counts in its group
        self.latencies = Latencies()
        #: one (step, sim_s, ix, iy, entered) per decision: the cell reached, and whether the
        #: vehicle entered it (a position in the acceptance radius or the world's reading)
        self.decision_log: list[tuple[int, float, int, int, int]] = []
        self.trigger = DecisionTrigger(self.frame, cfg, mission.agent.acceptance_radius_m,
                                       self.core.centres)
        self.link = VehicleLink(opts.mavlink_url, cfg, uav=self.uav, sysid=self.sysid,
                                counters=self.counts, on_position=self._on_position,
                                on_pause=self.trigger.cancel, signing_key=signing_key,
                                on_params=self._on_params, on_fence=self._on_fence)
        self.areas = AreaKeeper(self.uav, self.frame, self.core.merge, cfg.window_steps)
        self.preflight_error = ""  # the vehicle cannot fly this scenario (ends the loop)
        self.link.action.set_target(*self.core.first_leg())
        self.bus = AgentBus(self.keys, opts.zenoh, uav=self.uav, n_uavs=scenario.n_uavs,
                            shape=self.shape, counts=self.counts.bus,
                            rejected=self.counts.rejected)
        self.operator = OperatorChannel(
            self.core, self.areas, TargetAnnouncer(self.uav, self.frame, scenario.cell_m / 2),
            self.link.action, self.bus, self.counts.operator, self.counts.rejected)
        self.history = HistoryKeeper(self.uav, self.core.merge, self.bus, self.counts.history,
                                     self.counts.rejected)
        #: the intake: what each key kind carries and which handler takes it
        self.intake = Intake(
            routes={
                Kind.DETECT: Route(DetectorReading, self._on_reading),
                Kind.READINGS: Route(DetectorReading, self._on_reading_again),
                Kind.OBS: Route(CimDelta, self._on_peer_obs),
                Kind.PLAN: Route(PlanMsg, self._on_peer_plan),
                Kind.STATE: Route(AgentState, lambda m, _w: self.core.on_peer_state(m)),
                Kind.DIGEST: Route(MapDigest, lambda m, _w: self.history.on_peer_digest(m)),
                Kind.HIST: Route(ObsHistory, self._on_history),
                Kind.AREA: Route(SearchAreaMsg, lambda m, _w: self.operator.on_peer_area(m)),
            },
            alive=self.core.on_peer_alive, query=self.history.answer,
            query_done=self.history.on_done)
        self.rejoin_pending = False  # the swarm's mission is under way: start from the vehicle
        self.decisions_before = 0  # a rejoining agent's estimate of its predecessor's decisions
        self.own_dirty = False  # own observations accepted since the last publication
        self.done = False  # ``steps`` decisions made: no more commanding
        self.last_state_sent = -math.inf  # wall, the last periodic AgentState
        #: sim time and status of the last AgentState sent (periodic or not)
        self.last_state_sim_s = -math.inf
        self.last_state_status: AgentStatus | None = None
        self.t_start_wall = time.monotonic()
        self.collector = CollectorPolicy(self.t_start_wall)

    # ---------------------------------------------------------------- zenoh
    def open_zenoh(self) -> None:
        """Join the swarm (raises ``ProtocolError``); the shared clock follows its ticks."""
        self.bus.open()
        if isinstance(self.clock, SharedClock):
            self.clock.attach(self.bus.session, self.keys)
        self._join()

    def _join(self) -> None:
        """Ask the peers for the swarm's history before commanding (:mod:`.repair`)."""
        def pump() -> None:
            self._wait_for_input(time.monotonic())
            self.handle_intake()

        clock = self.clock
        ticking = ((lambda: clock.stats()["ticks"] > 0) if isinstance(clock, SharedClock)
                   else (lambda: True))  # the looks' steps are checked against the clock
        self.rejoin_pending = self.history.join_wait(pump, ticking, self.cfg.join_wait_wall_s)

    def _rejoin(self, pos: Position) -> None:
        """Start from the vehicle's cell and course (not the entry cell)."""
        t = self.core.rejoin(pos.lat_deg, pos.lon_deg, pos.course_deg)
        self.link.action.set_target(*self.core.first_leg())
        self.decisions_before = g = max(0, decision_step(self.clock.now_s(pos.wall), self.step_s))
        self.counts.loop.rejoined += 1
        self.link.action.status_text(f"rejoined at step {g} from cell {t.ix},{t.iy}")
        log.info("agent %d: rejoined at step %d, course %.0f deg: first target %s", self.uav,
                 g, pos.course_deg, t)

    def close_zenoh(self) -> None:
        if self.bus.session is None:
            return
        if isinstance(self.clock, SharedClock):
            self.clock.close()
        self.bus.close()

    # ---------------------------------------------------------------- inputs
    def _on_position(self, pos: Position) -> None:
        if isinstance(self.clock, VehicleClock):
            self.clock.on_vehicle_ms(pos.time_boot_ms, pos.wall)
        if self.rejoin_pending:
            self.rejoin_pending = False
            self._rejoin(pos)
        if self.mission.agent.avoid_offset_m > 0 and self.link.commanding:
            self._avoid(pos)
        at = self.trigger.on_position(self.core.target, pos.lat_deg, pos.lon_deg, pos.wall,
                                      commanding=self.link.commanding)
        if at == "pass":
            self.counts.loop.pass_reached += 1

    def _on_params(self, kind: str, params: dict[str, float]) -> None:
        """The vehicle's parameters at connection (:func:`autonomy.agent.limits.preflight`):
        a refused preflight stops the agent, naming the parameter and the value it needs."""
        pf = preflight(kind, params, self.cfg, self.scenario.cell_m, self.step_s)
        if pf.refused:
            self.preflight_error = "; ".join(pf.refused)
            self.link.action.status_text("preflight: " + pf.refused[0],
                                         mavlink2.MAV_SEVERITY_ERROR)
            self.link.finish()
            self.stop.set()

    def _on_fence(self, fence_id: int, items: list[tuple[int, float, float, float]]) -> None:
        self.operator.on_fence(fence_id, items, self.clock.now_s(time.monotonic()))

    def _avoid(self, pos: Position) -> None:
        """The reactive separation (:mod:`autonomy.agent.altitude`): fly the offset it says
        when it checked."""
        now = self.clock.now_s(pos.wall)
        offset = self.core.on_position(now, pos.lat_deg, pos.lon_deg, pos.rel_alt_m)
        if offset is None:
            return
        self.counts.loop.separation_alerts = self.core.altitude.alerts
        if offset != self.link.action.alt_offset_m:
            self.counts.loop.altitude_changes += 1
            log.info("agent %d: separation: altitude offset %+.0f m", self.uav, offset)
            self.link.action.set_alt_offset(offset, pos.wall, now)

    def handle_intake(self) -> None:
        """Hand what Zenoh brought to the handlers of :attr:`intake`."""
        self.bus.dispatch(self.intake)

    def _now(self) -> float:
        return self.clock.now_s(time.monotonic())

    def _on_reading(self, msg: DetectorReading, wall: float) -> None:
        """A reading of this UAV's detector: merged; its cells go to the trigger."""
        res, conv = self.core.on_detector_reading(msg, self._now())
        if res.rejected or conv is None:
            self.counts.rejected.add(res.rejected or "detect", f"reading of sensor "
                                     f"{msg.sensor_id} at {msg.time_us} us")
            return
        self.counts.intake.own_obs += res.accepted
        self.counts.intake.detector_readings += 1
        if res.accepted:
            self.own_dirty = True
        self.trigger.on_own_obs(self.core.target, conv.step, conv.cells.tolist(), wall,
                                commanding=self.link.commanding and not self.done)

    def _on_reading_again(self, msg: DetectorReading, wall: float) -> None:
        """A reading the world sent again on ``readings/<I>`` (asked for: one was lost)."""
        self.counts.intake.readings_resent += 1
        self._on_reading(msg, wall)

    def _on_peer_obs(self, msg: CimDelta, _wall: float) -> None:
        res = self.core.on_peer_observations(msg.uav, delta_looks(msg),
                                             max(self._now(), msg.step * self.step_s))
        if res.rejected:
            self.counts.rejected.add("obs_" + res.rejected)
            return
        self.counts.intake.peer_obs += res.accepted

    def _on_peer_plan(self, msg: PlanMsg, _wall: float) -> None:
        p = plan_of(msg)
        why = self.core.on_peer_plan(p, max(self._now(), p.step * self.step_s))
        if why:
            self.counts.rejected.add("plan_" + why)
        else:
            self.counts.intake.peer_plans += 1

    def _on_history(self, msg: ObsHistory, _wall: float) -> None:
        self.history.on_history(msg, self._now())

    # ---------------------------------------------------------------- decisions
    def _maybe_decide(self, wall: float) -> None:
        """Decide once the trigger says the decision is ready (module docstring, *Latency*);
        it is taken in the loop pass in which the second input arrives."""
        if self.trigger.pending is None or not self.link.commanding or self.done:
            return
        now = self.clock.now_s(wall)
        if now < 0.0:
            return  # before the mission start (--clock system): the first decision waits
        r = self.trigger.ready(self.core.target, decision_step(now, self.step_s), wall)
        if r is None:
            return
        if r.obs_timed_out:
            self.counts.loop.obs_wait_timeouts += 1
        if r.position_timed_out:
            self.counts.loop.position_wait_timeouts += 1
        lat = self.latencies
        lat.obs_wait_ms.append(r.wait_ms)
        t0, c0 = time.perf_counter(), time.thread_time()
        reached = self.core.target
        try:
            cmd = self.core.decide(max(now, r.step * self.step_s),
                                   reading_missed=r.obs_timed_out)
        except AutonomyError as exc:
            self.counts.loop.decision_errors += 1
            self.link.action.status_text(f"decision failed: {exc}", mavlink2.MAV_SEVERITY_ERROR)
            self.trigger.decided(reached)
            return
        lat.decide_ms.append((time.perf_counter() - t0) * 1e3)
        lat.decide_cpu_ms.append((time.thread_time() - c0) * 1e3)
        self.trigger.decided(reached)
        self.decision_log.append((cmd.step, round(now, 3), reached.ix, reached.iy,
                                  int(r.entered)))
        action = self.link.action
        action.set_target(cmd.latlon, cmd.leg_speed_mps)
        sent = action.send_setpoint(time.monotonic(), now, new=True)
        if sent:
            # wall (monotonic, like the arrival stamps) from "ready" to the socket write
            lat.decision_to_setpoint_ms.append((time.monotonic() - r.ready_wall) * 1e3)
        self.counts.loop.decisions += 1
        if cmd.near_peers:
            self.counts.loop.plan_climbs += 1
        if cmd.alt_offset_m != action.alt_offset_m:  # the same point again, at the new height
            self.counts.loop.altitude_changes += 1
            action.set_alt_offset(cmd.alt_offset_m, time.monotonic(), now)
        self._publish_decision(cmd, now)
        if cmd.ask_readings is not None:  # the reading of this cell did not come
            self.bus.ask_readings(*cmd.ask_readings)

    def _finish(self, wall: float, now: float) -> None:
        """``steps`` decisions made: stop commanding, say so."""
        self.done = True
        self.link.finish()
        self.trigger.cancel()
        self.link.action.status_text(f"done after {self.counts.loop.decisions} decisions")
        self._publish_state(now)
        self.last_state_sent = wall

    # ---------------------------------------------------------------- publishing
    def _publish_decision(self, cmd: Command, now: float) -> None:
        self._publish_own(cmd.step, now)
        self.bus.publish_plan(cmd.plan)
        self._publish_state(now)

    def _publish_own(self, step: int, now: float) -> None:
        """Publish what :meth:`AgentCore.own_to_share` says for ``step``."""
        self.own_dirty = False
        own = self.core.own_to_share(step)
        if len(own):
            self.bus.publish_own(step, now, own)

    def _status(self) -> AgentStatus:
        return AgentStatus.DONE if self.done else self.link.status

    def _publish_state(self, now: float) -> None:
        tel = self.link.telemetry
        lat, lon, alt = tel.pos if tel.pos is not None else (self.frame.lat0_deg,
                                                             self.frame.lon0_deg, 0.0)
        cps = self.core.merge.checkpoints
        digest = cps[-1].wire_digest if cps else bytes(16)
        t = self.core.target
        try:
            msg = AgentState(
                uav=self.uav, step=max(0, decision_step(now, self.step_s)),
                sim_time_us=int(max(now, 0) * 1e6), lat_e7=int(round(lat * 1e7)),
                lon_e7=int(round(lon * 1e7)), alt_m=float(self.frame.alt0_m + alt),
                cell=(t.ix, t.iy), heading=t.heading,
                status=self._status(), armed=tel.armed,
                guided=tel.guided, flight_mode=tel.mode,
                targets_confirmed=min(len(self.core.merge.confirmations), 0xFFFF),
                decisions=self.counts.loop.decisions,
                setpoints_sent=self.counts.action.setpoints,
                msgs_sent=self.counts.bus.msgs_sent, msgs_received=self.counts.bus.msgs_received,
                msgs_rejected=self.counts.rejected.total, digest=digest)
        except MessageError as exc:
            log.error("cannot build AgentState: %s", exc)
            return
        self.bus.put(Kind.STATE, msg)
        self.last_state_sim_s, self.last_state_status = now, msg.status

    # ---------------------------------------------------------------- loop
    def _wait_for_input(self, wall: float) -> None:
        """Block until the vehicle or Zenoh has something, the bounded wait of a decision
        expires, or ``LOOP_WAIT_WALL_S`` passes."""
        fds = [self.bus.wake_fd]
        fd = self.link.fileno()
        if fd is not None:
            fds.append(fd)
        timeout = LOOP_WAIT_WALL_S
        left = self.trigger.wait_left_s(wall)
        if left is not None:  # wake exactly when the bounded wait expires
            timeout = min(timeout, left)
        try:
            ready, _, _ = select.select(fds, [], [], timeout)
        except (OSError, ValueError):
            ready = []
        if self.bus.wake_fd in ready:
            self.bus.drain_wake()

    def loop(self) -> None:
        while not self.stop.is_set():
            wall = time.monotonic()
            self.link.connect(wall)
            self._wait_for_input(wall)
            self.link.poll(time.monotonic())
            self.handle_intake()
            wall = time.monotonic()
            self._maybe_decide(wall)
            self.collector.after_pass(self.counts.loop.decisions, wall)
            now = self.clock.now_s(wall)
            step = max(0, decision_step(now, self.step_s))
            if self.own_dirty and self.trigger.pending is None:
                # an own observation no decision has shared yet (it came after the wait,
                # or after the last decision): share it now, not a step later
                self._publish_own(step, now)
            cps = self.core.tick(now)
            if cps:  # a slow pass finalizes several: the latest few, oldest first
                for cp in cps[-DIGESTS_PER_PASS:]:
                    self.bus.publish_digest(cp, self.cfg.digest_map_blocks if sends_map(
                        cp.step, self.cfg.checkpoint_steps, self.uav, self.bus.n_uavs) else 0)
                self.history.compare()
            self.operator.announce(now)
            if self.trigger.pending is None and not self.done:
                # precompute the replay to this step between decisions (see Latency)
                self.core.prepare(now)
            self.link.action.maybe_resend(wall, now)
            self.link.action.heartbeat(wall)
            if wall - self.last_state_sent >= 1.0 / self.cfg.state_hz and (
                    now - self.last_state_sim_s >= self.cfg.state_min_steps * self.step_s
                    or self._status() != self.last_state_status):
                self._publish_state(now)
                self.last_state_sent = wall
            made = self.counts.loop.decisions + self.decisions_before
            if self.opts.steps and made >= self.opts.steps and not self.done:
                self._finish(wall, now)
                if not self.opts.keep_merging:
                    break

    # ---------------------------------------------------------------- results
    def report(self) -> dict[str, Any]:
        rep = agent_report(
            uav=self.uav, sysid=self.sysid, seed=self.opts.seed, scenario=self.opts.scenario,
            wall_s=time.monotonic() - self.t_start_wall, cpu_s=time.process_time(),
            sim_s=self.clock.now_s(time.monotonic()), merge=self.core.merge,
            counters=self.counts, latencies=self.latencies,
            gc_gen2_ms=self.collector.gen2_ms, clock=self.clock.stats(), done=self.done,
            cfg=self.cfg, search=self.search, frame=self.frame)
        rep["areas"] = {"accepted": list(self.areas.history), "refused": dict(self.areas.refused)}
        rep["decision_log"] = [list(d) for d in self.decision_log]
        return rep

    def write_outputs(self) -> None:
        """``agent<I>.json`` and ``agent<I>_cim.npz`` into ``out_dir`` (if any)."""
        if self.opts.out_dir is None:
            return
        write_outputs(self.opts.out_dir, self.uav, self.report(),
                      self.core.merge.checkpoints, self.shape)

    def close(self) -> None:
        self.link.close()
        self.close_zenoh()
        self.bus.close_pipe()
        self.collector.close()

