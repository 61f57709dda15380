"""``swarm agent``: one UAV agent process (the companion computer of one vehicle).

A thin loop around :class:`autonomy.agent.core.AgentCore`:

* **MAVLink** (:class:`protocol.mavlink.MavConnection`, MAVProxy-style URL, default the
  vehicle's companion port ``tcp:127.0.0.1:5762+10*I``): reads HEARTBEAT (armed, mode,
  vehicle type), GLOBAL_POSITION_INT and STATUSTEXT; sends a 1 Hz companion HEARTBEAT
  (``MAV_TYPE_ONBOARD_CONTROLLER`` from component 191), guided setpoints
  (``SET_POSITION_TARGET_GLOBAL_INT``, plus ``MAV_CMD_DO_REPOSITION`` with
  ``use_reposition``) and STATUSTEXT saying what it does. On each new link it turns off
  the streams it does not read (``quiet_streams``: MAV_CMD_SET_MESSAGE_INTERVAL -1 for
  ATTITUDE, VFR_HUD, SYS_STATUS, ...), which at speedup 100 is most of the link's traffic.
* **Companion convention**: it commands the vehicle only while a *fresh* HEARTBEAT (one
  received after the current link came up) says armed and GUIDED. Any other mode (a
  pilot or GCS taking over) stops the setpoints at once; GUIDED resumes them towards the
  same target cell. No HEARTBEAT for ``link_timeout_wall_s`` = link lost: it closes the
  link, reconnects with exponential back-off (``reconnect_min/max_wall_s``), never exits
  and never sends a command before a fresh HEARTBEAT shows armed + GUIDED again.
* **Decision point**: a GLOBAL_POSITION_INT within ``acceptance_radius_m`` of the target
  cell's centre while commanding (the same radius as the world's sensing trigger and the
  vehicle's WP_RADIUS, where a lockstep vehicle holds the clock). The agent then waits at
  most ``obs_wait_wall_s`` for the world's observation of that cell (``sensor/<I>``),
  calls :meth:`AgentCore.decide`, sends the next cell's centre as the setpoint and
  publishes its CIM delta (own observations of the last ``window_steps + 1`` steps, so
  one lost message is repaired), plan and state. An own observation that no decision has
  published yet (it came after the wait, or after the last decision) is published at
  once. Setpoints are re-sent at ``setpoint_rate_hz`` sim time (capped at
  ``setpoint_max_rate_wall_hz`` wall, at least 1 Hz wall) so GUID_TIMEOUT stays quiet.
* **Leg pacing** (``pace_legs``, on by default): in the paper's model (and the fast
  simulation) every move, straight or diagonal, takes one step ``step_s``; a vehicle at a
  constant speed needs ``sqrt(2)`` steps for a diagonal leg, so the targets would move and
  the map would be predicted ~20 % longer per cell searched (measured: SITL found fewer
  targets than the fast simulation). With each new target the agent therefore commands
  ``MAV_CMD_DO_CHANGE_SPEED`` to ``leg_m / step_s`` (40 m/s straight and 56.6 m/s
  diagonal on the paper's 1 km cells and 25 s steps; the paper's UAVs fly 30-50 m/s),
  capped at ``pace_speed_max_mps``, sent when the speed changes and again after a resume
  or a reconnect. A refused command (``COMMAND_ACK`` not accepted) is counted in
  ``speed_refused`` and said by STATUSTEXT once; the vehicle then flies its own speed.
* **Latency** (``decision_to_setpoint_ms`` in the report): wall time (monotonic) from the
  moment the agent has what it needs to decide -- the later of the receipt of the
  position message that reached the acceptance radius and the arrival (Zenoh callback)
  of its own observation of that cell, or the expiry of the bounded wait (from the first
  of the two) when the second did not come -- to the setpoint written to the socket.
  Either input starts a decision: the world's reading of the target cell proves a visit
  within the same radius even when a grazing pass put no position sample inside it. The
  wait itself is reported separately (``obs_wait_ms``: from the first input to "ready"),
  as is the
  core's share (``decide_ms``, and its thread CPU time ``decide_cpu_ms``: where the
  two differ the process was waiting for a core). The decision is taken in the loop pass
  in which the
  second input arrives (both wake the loop's ``select``; no polling), and between
  decisions the loop precomputes the map replay to the current step
  (:meth:`autonomy.agent.core.MergedCIM.prepare`), so a decision only folds its own step and
  plans.
* **Zenoh** (:mod:`protocol.zenoh_cfg`; keys from :mod:`protocol.keys`): subscribes to
  ``sensor/<I>``, ``obs/*``, ``plan/*``, ``clock`` and the liveliness of ``alive/*``;
  declares the token ``alive/<I>``; publishes ``obs/<I>``, ``plan/<I>``, ``state/<I>``,
  ``digest/<I>`` (at every checkpoint). Callbacks only queue raw bytes (and wake the loop
  through a pipe); everything is decoded, validated (:func:`protocol.messages.decode`
  with the area shape, then the core's checks) and counted in the main thread. A bad
  message is dropped and counted per reason in ``rejected``.
* **Clock** (``--clock``): ``zenoh`` (default) is the swarm's one
  shared clock, the world's ``ClockMaster`` followed by a
  :class:`protocol.shared_clock.ClockFollower` (least-delay filter, monotone, frozen while
  the master is held) -- the same time line the vehicles (``swarm vehicle --clock zenoh``)
  and the world run on; ``local`` uses the vehicle's ``time_boot_ms`` (a standalone
  vehicle and agent, as in the process test). The agent's time never goes backwards.

After ``--steps`` decisions it says so by STATUSTEXT and stops commanding; without
``--keep-merging`` it then exits, with it it keeps merging (and publishing its own late
observations) until SIGTERM, so that every agent of a swarm finalizes the same steps from
the same observations (``swarm sitl`` stops the agents once the shared clock has passed a
common checkpoint, see :meth:`sitl_sim.launch.run.SitlRun.drain_target_s`). On SIGTERM/SIGINT it
closes the Zenoh session and writes ``--out DIR/agent<I>.json`` (counters, latencies) and
``agent<I>_cim.npz`` (``steps`` (K,), ``p`` (K, nx, ny): the finalized map checkpoints).

Area origin: the scenario's ``origin_lat_deg``/``origin_lon_deg``/``origin_alt_m``
(:class:`protocol.mission.ScenarioConfig`), the one definition every process reads.

Intelligence file (``--intel``, JSON written by ``swarm world``): ``report_xy_m``
(T, 2) reported positions (m, x east / y north from the SW corner), ``sigma_m``,
``age_s`` (report age at the UAVs' entry), optional ``origin`` ``{lat0_deg, lon0_deg,
alt0_m}`` (must equal the scenario's, else a configuration error). Without ``--intel``
the prior is the uniform background.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import math
import os
import queue
import select
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from autonomy.agent.config import AgentConfig
from autonomy.agent.core import AgentCore, Decision
from autonomy.core.cim import CIM, Observations
from autonomy.core.config import SearchConfig
from autonomy.core.merge import Checkpoint
from autonomy.core.planner import Plan, UavState
from autonomy.core.prediction import prior_from_report
from autonomy.errors import AutonomyError
from protocol import mavlink as pm
from protocol.clock import add_clock_argument
from protocol.config import ConfigError, add_set_argument, load, set_overrides, to_dict
from protocol.errors import KeyExprError, MessageError, ProtocolError
from protocol.geodesy import LocalLinear
from protocol.keys import KeySpace, Kind
from protocol.mavlink import MavlinkError, mavlink2
from protocol.messages import (
    AgentState,
    AgentStatus,
    CimDelta,
    MapDigest,
    PlanMsg,
    SensorObservation,
    decode,
    encode,
)
from protocol.mission import decision_step, entry_cells, load_scenario_file
from protocol.shared_clock import ClockFollower
from protocol.zenoh_cfg import add_zenoh_arguments, open_session, zenoh_config_from_args

log = logging.getLogger("swarm.agent")

HELP = "run one UAV agent (companion computer): CIM merge + DMPC, MAVLink + Zenoh"

def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--instance", "-I", type=int, required=True, help="vehicle instance I (UAV id I, sysid I+1)")
    a("--mavlink", help="vehicle connection (MAVProxy style; default tcp:127.0.0.1:<5762+10I>)")
    a("--scenario", default="paper", help="paper | small | FILE.toml")
    a("--intel", help="intelligence report JSON written by swarm world")
    a("--seed", type=int, default=0, help="recorded in the report (the agent draws nothing)")
    a("--out", help="directory for agent<I>.json and agent<I>_cim.npz")
    a("--steps", type=int, default=0, help="exit after N decisions (0: run until SIGTERM)")
    add_set_argument(parser, "search")
    a("--config", help="TOML file with an [agent] table (AgentConfig)")
    add_set_argument(parser, "agent")
    add_clock_argument(parser, default="zenoh", local="the vehicle's time_boot_ms (a "
                       "standalone vehicle and agent)")
    a("--keep-merging", action="store_true",
      help="after --steps decisions stop commanding but keep merging (and sharing) "
           "observations until SIGTERM, so every agent finalizes the same steps (swarm sitl)")
    a("--signing-key", help="MAVLink 2 signing key file")
    add_zenoh_arguments(parser)


# ------------------------------------------------------------------------------ helpers


class VehicleClock:
    """Sim time from the vehicle's ``time_boot_ms`` (``--clock vehicle``); monotone.

    Not thread-safe (main loop only). Used for a standalone vehicle + agent pair; a swarm
    uses the shared clock (:class:`SharedClock`).
    """

    source = "vehicle"

    def __init__(self) -> None:
        self._base_sim: float | None = None
        self._base_wall = 0.0
        self._speedup = 0.0
        self._last = 0.0
        self._boot_offset_s = 0.0
        self.max_extrapolate_wall_s = 1.0
        self.reboots = 0

    def on_vehicle_ms(self, time_boot_ms: int, wall: float) -> None:
        t = time_boot_ms / 1000.0 + self._boot_offset_s
        if t < self._last - 1.0:
            # the vehicle rebooted (time_boot_ms restarted): continue from where we were
            self._boot_offset_s += self._last - t
            self.reboots += 1
            t = self._last
        self._base_sim = t
        self._base_wall = wall
        self._speedup = 0.0

    def now_s(self, wall: float) -> float:
        if self._base_sim is None:
            return self._last
        dt = min(max(wall - self._base_wall, 0.0), self.max_extrapolate_wall_s)
        self._last = max(self._last, self._base_sim + dt * self._speedup)
        return self._last

    def stats(self) -> dict[str, Any]:
        return {"source": self.source, "reboots": self.reboots}


class SharedClock:
    """The swarm's shared clock (``--clock zenoh``): the world's ``ClockMaster`` seen
    through a :class:`protocol.shared_clock.ClockFollower` (least-delay filter of the tick
    line, monotone, frozen while the master reports a hold, extrapolation capped at 1 s
    wall). Every process of a swarm -- world, vehicles, agents -- reads this one time line,
    so the agents finalize the same steps at the same sim time. Before the first tick
    (or before :meth:`attach`) the time is 0.
    """

    source = "zenoh"

    def __init__(self) -> None:
        self.follower: Any = None

    def attach(self, session: Any, keys: KeySpace) -> None:
        self.follower = ClockFollower(session, keys)

    def now_s(self, wall: float) -> float:  # noqa: ARG002 - same call as VehicleClock
        return 0.0 if self.follower is None else float(self.follower.now_s())

    def close(self) -> None:
        if self.follower is not None:
            self.follower.close()

    def stats(self) -> dict[str, Any]:
        f = self.follower
        return {"source": self.source, "ticks": f.ticks if f else 0,
                "rejected": dict(f.rejected) if f else {}}


def percentiles(samples: list[float]) -> dict[str, float | int | None]:
    if not samples:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    a = np.asarray(samples, dtype=np.float64)
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def _check_intel_origin(intel: dict[str, Any], origin: tuple[float, float, float]) -> None:
    """The area origin is the scenario's; an intel file that names another one was made
    for another area, and its report would be placed wrongly."""
    o = intel.get("origin")
    if o is None:
        return
    try:
        got = (float(o["lat0_deg"]), float(o["lon0_deg"]), float(o["alt0_m"]))
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"intel file: bad origin {o!r}") from None
    if any(abs(a - b) > 1e-9 for a, b in zip(got, origin, strict=True)):
        raise ConfigError(f"intel file: origin {got} differs from the scenario's "
                          f"origin_lat_deg/origin_lon_deg/origin_alt_m {origin}")


def _read_intel(path: str | None) -> dict[str, Any]:
    if not path:
        return {}
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"intel file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"intel file {path}: expected a JSON object")
    return data


def _prior(intel: dict[str, Any], shape: tuple[int, int], cell_m: float,
           cfg: SearchConfig) -> np.ndarray | None:
    if not intel:
        return None
    try:
        xy = np.asarray(intel["report_xy_m"], dtype=np.float64).reshape(-1, 2)
        sigma = float(intel["sigma_m"])
        age = float(intel["age_s"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"intel file: needs report_xy_m, sigma_m, age_s ({exc})") from None
    return prior_from_report(shape, cell_m, xy, sigma, age, cfg)


def _plan_msg(p: Plan) -> PlanMsg:
    return PlanMsg(
        uav=p.uav, step=p.step, start=(p.start.ix, p.start.iy, p.start.heading),
        moves=np.asarray(p.moves, dtype=np.int64), cells=np.asarray(p.cells, dtype=np.int64),
    )


def _plan_of(m: PlanMsg) -> Plan:
    heads = (m.start[2] + np.cumsum(np.asarray(m.moves, dtype=np.int64))) % 8
    return Plan(
        uav=m.uav, step=m.step, start=UavState(*m.start),
        moves=np.asarray(m.moves, dtype=np.int64), cells=np.asarray(m.cells, dtype=np.int64),
        headings=heads.astype(np.int64),
    )


# ------------------------------------------------------------------------------ the process


#: a full garbage collection every this many decisions (young generations after each one)
GC_FULL_EVERY = 25
#: ... and one after this long without a decision (a paused or waiting agent)
GC_IDLE_WALL_S = 5.0
#: telemetry the agent never reads; ``quiet_streams`` turns it off on the companion link
_UNREAD_STREAMS = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
)


class AgentProcess:
    """State and loop of one ``swarm agent`` process (see the module docstring)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.uav = int(args.instance)
        if not 0 <= self.uav <= 250:
            raise ConfigError(f"--instance {self.uav} is not in 0..250")
        self.sysid = self.uav + 1
        scenario, search_tab = load_scenario_file(args.scenario)
        self.scenario = scenario
        over = {**scenario.search_overrides(), **search_tab, **set_overrides(args, "search")}
        self.search = load(SearchConfig, None, over)
        self.cfg = load(AgentConfig, args.config, set_overrides(args, "agent"),
                        section="agent" if args.config else None)
        if self.uav >= scenario.n_uavs:
            raise ConfigError(f"--instance {self.uav}: the scenario has {scenario.n_uavs} UAVs")
        self.shape = scenario.shape
        self.step_s = scenario.step_s
        intel = _read_intel(args.intel)
        _check_intel_origin(intel, scenario.origin)
        self.frame = scenario.area_frame()
        prior = _prior(intel, self.shape, scenario.cell_m, self.search)
        base = CIM(self.shape, self.search, cell_m=scenario.cell_m, step_s=self.step_s,
                   prior_p=prior)
        e = entry_cells(scenario)[self.uav]
        self.core = AgentCore(self.uav, scenario.n_uavs, base, self.search, self.cfg,
                              step_s=self.step_s, start=UavState(int(e[0]), int(e[1]), 0))
        self.keys = KeySpace(args.mission)
        self.zcfg = zenoh_config_from_args(args)
        self.url = args.mavlink or f"tcp:127.0.0.1:{5762 + 10 * self.uav}"
        self.signing_key = pm.load_signing_key(args.signing_key) if args.signing_key else None
        self.clock: VehicleClock | SharedClock = (
            VehicleClock() if args.clock == "local" else SharedClock())
        self.stop = threading.Event()
        self.q: queue.SimpleQueue[tuple[str, str, bytes, float]] = queue.SimpleQueue()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        # vehicle link state
        self.conn: pm.MavConnection | None = None
        self.backoff_s = self.cfg.reconnect_min_wall_s
        self.next_connect_wall = 0.0
        self.link_up_wall = 0.0
        self.last_hb_wall = 0.0
        self.fresh_hb = False  # a HEARTBEAT since the current link came up
        self.armed = False
        self.mode = 0
        self.kind = "plane"
        self.commanding = False
        self.status = AgentStatus.STARTING
        self.pos: tuple[float, float, float] | None = None  # lat, lon, rel alt
        self.pos_wall = 0.0
        # decision state
        self.pending: float | None = None  # wall time of the first input of a decision
        self.pos_reached_wall: float | None = None  # position inside the radius (this one)
        self.reached_target: UavState | None = None  # the target a decision was taken at
        self.prev_target_d: tuple[UavState, float] | None = None  # (target, m), last sample
        self._target_geo: tuple[UavState, LocalLinear] | None = None  # _dist_to_target_m
        self.sp_latlon = self._centre(self.core.target)
        self.last_sp_wall = -math.inf
        self.last_sp_sim = -math.inf
        self.speed_sent_mps: float | None = None  # last paced speed sent on this link/resume
        self.leg_speed_mps = scenario.cell_m / self.step_s  # the current leg's paced speed
        self.own_obs_wall: dict[tuple[int, int, int], float] = {}  # (step, ix, iy) -> arrival
        self.own_dirty = False  # own observations accepted since the last publication
        self.done = False  # --steps decisions made: no more commanding
        # counters
        self.c: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.latency_ms: list[float] = []
        self.obs_wait_ms: list[float] = []
        self.decide_ms: list[float] = []
        self.decide_cpu_ms: list[float] = []  # thread CPU time of the same calls
        self.gc_ms: list[float] = []  # garbage-collector pauses of generation 2
        self._gc_t0 = 0.0
        self._gc_decisions = 0
        self._gc_wall = time.monotonic()
        gc.callbacks.append(self._on_gc)
        self.confirmed: set[tuple[int, int, int]] = set()
        self.last_hb_sent = -math.inf
        self.last_state_sent = -math.inf
        self.session: Any = None
        self.t_start_wall = time.monotonic()

    def _collect_garbage(self, wall: float) -> None:
        """The cyclic collector, run by the loop (automatic collection is off, see run()):
        the young generations after every decision, all of them every ``GC_FULL_EVERY``
        decisions, and both on a wall-clock period when no decisions come (paused)."""
        d = self.c["decisions"]
        if d != self._gc_decisions:
            self._gc_decisions = d
            gc.collect(2 if d % GC_FULL_EVERY == 0 else 1)
            self._gc_wall = wall
        elif wall - self._gc_wall >= GC_IDLE_WALL_S:
            gc.collect(2)
            self._gc_wall = wall

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if info.get("generation") != 2:
            return
        if phase == "start":
            self._gc_t0 = time.perf_counter()
        elif self._gc_t0:
            self.gc_ms.append((time.perf_counter() - self._gc_t0) * 1e3)

    # ---------------------------------------------------------------- geometry
    def _centre(self, s: UavState) -> tuple[float, float]:
        lat, lon = self.frame.cell_to_latlon(np.int64(s.ix), np.int64(s.iy))
        return float(lat), float(lon)

    def _dist_to_target_m(self, lat: float, lon: float) -> float:
        """Horizontal distance (m, area frame) from ``lat, lon`` to the target's centre.

        Called for every position sample, so the exact frame is linearised once per target
        (:class:`protocol.geodesy.LocalLinear`, < 0.3 m error within 1.5 km, far below the
        150 m radius): the exact conversion cost ~0.3 ms a sample, most of the agent's CPU
        at speedup 100."""
        t = self.core.target
        if self._target_geo is None or self._target_geo[0] != t:
            self._target_geo = (t, LocalLinear.at(self.frame, *self._centre(t)))
        return self._target_geo[1].distance_m(lat, lon)

    def _at_target(self, lat: float, lon: float) -> str | None:
        """The vehicle reached the current target: within the acceptance radius, or it
        passed it closer than the pass radius and is now moving away (a near miss, e.g. a
        fast plane whose turn circle is wider than the radius; the vehicle then circles the
        point outside the radius, so without this rule the agent would wait for ever):
        ``"radius"`` / ``"pass"``, else None (also when the position is outside the area
        frame's domain). Call once per position sample (it keeps the previous distance).
        The world takes no reading on a pass: the decision is taken after the bounded
        observation wait, without an own reading of the cell (``pass_reached`` counts)."""
        try:
            d = self._dist_to_target_m(lat, lon)
        except ProtocolError:
            self.prev_target_d = None
            return None
        prev, self.prev_target_d = self.prev_target_d, (self.core.target, d)
        if d <= self.cfg.acceptance_radius_m:
            return "radius"
        pass_m = self.cfg.pass_radius_cells * self.scenario.cell_m
        if prev is not None and prev[0] == self.core.target and prev[1] <= pass_m and \
                d > prev[1]:
            return "pass"
        return None

    # ---------------------------------------------------------------- zenoh
    def _enqueue(self, what: str, key: str, payload: bytes) -> None:
        self.q.put((what, key, payload, time.monotonic()))
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._wake_w, b"x")

    def _on_sample(self, sample: Any) -> None:
        try:
            self._enqueue("data", str(sample.key_expr), sample.payload.to_bytes())
        except Exception:  # never raise into zenoh's thread
            self._enqueue("data", "?", b"")

    def _on_alive(self, sample: Any) -> None:
        what = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        self._enqueue(what, str(sample.key_expr), b"")

    def open_zenoh(self) -> None:
        self.session = open_session(self.zcfg)
        s = self.session
        k = self.keys
        self.pub = {
            Kind.OBS: s.declare_publisher(k.obs(self.uav)),
            Kind.PLAN: s.declare_publisher(k.plan(self.uav)),
            Kind.STATE: s.declare_publisher(k.state(self.uav)),
            Kind.DIGEST: s.declare_publisher(k.digest(self.uav)),
        }
        self.subs = [
            s.declare_subscriber(k.sensor(self.uav), self._on_sample),
            s.declare_subscriber(k.wildcard(Kind.OBS), self._on_sample),
            s.declare_subscriber(k.wildcard(Kind.PLAN), self._on_sample),
        ]
        if isinstance(self.clock, SharedClock):
            self.clock.attach(s, k)
        self.token = s.liveliness().declare_token(k.alive(self.uav))
        self.subs.append(
            s.liveliness().declare_subscriber(k.wildcard(Kind.ALIVE), self._on_alive,
                                              history=True)
        )

    def close_zenoh(self) -> None:
        if self.session is None:
            return
        with contextlib.suppress(Exception):
            self.token.undeclare()
        if isinstance(self.clock, SharedClock):
            self.clock.close()
        for sub in getattr(self, "subs", []):
            with contextlib.suppress(Exception):
                sub.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()
        self.session = None

    def _put(self, kind: Kind, msg: Any) -> None:
        try:
            self.pub[kind].put(encode(msg))
            self.c["msgs_sent"] += 1
        except Exception as exc:  # a publish failure must not stop the agent
            self.c["publish_errors"] += 1
            log.warning("publish %s failed: %s", kind.value, exc)

    def _reject(self, reason: str, detail: str = "") -> None:
        self.rejected[reason] += 1
        log.info("rejected message (%s) %s", reason, detail)

    def handle_queued(self) -> None:
        while True:
            try:
                what, key, payload, wall = self.q.get_nowait()
            except queue.Empty:
                return
            try:
                pk = self.keys.parse(key)
            except KeyExprError as exc:
                self._reject("key", str(exc))
                continue
            if what in ("alive", "gone"):
                if pk.kind is Kind.ALIVE and pk.uav is not None and pk.uav != self.uav:
                    if pk.uav >= self.scenario.n_uavs:
                        self._reject("uav", f"liveliness of unknown UAV {pk.uav}")
                        continue
                    self.core.on_peer_alive(pk.uav, what == "alive")
                    log.info("peer %d %s", pk.uav, "joined" if what == "alive" else "lost")
                    self.c["peers_joined" if what == "alive" else "peers_lost"] += 1
                continue
            if pk.kind in (Kind.OBS, Kind.PLAN) and pk.uav == self.uav:
                continue  # our own publication echoed back
            self.c["msgs_received"] += 1
            try:
                msg = decode(payload, area_shape=self.shape)
            except MessageError as exc:
                self._reject(type(exc).__name__, str(exc))
                continue
            self._dispatch(pk.kind, pk.uav, msg, wall)

    def _dispatch(self, kind: Kind, uav: int | None, msg: Any, wall: float) -> None:
        now = self.clock.now_s(time.monotonic())
        if getattr(msg, "uav", None) != uav:
            got = getattr(msg, "uav", None)
            self._reject("uav_mismatch", f"key uav {uav} != message uav {got}")
            return
        if kind is Kind.SENSOR:
            if not isinstance(msg, SensorObservation):
                self._reject("type", f"{type(msg).__name__} on sensor")
                return
            n = len(msg.cells)
            obs = Observations(np.full(n, msg.step, dtype=np.int64), np.full(n, msg.uav),
                               msg.cells[:, 0], msg.cells[:, 1], msg.detected)
            res = self.core.on_own_observations(obs, max(now, msg.step * self.step_s))
            if res.rejected:
                self._reject("obs_" + res.rejected)
                return
            self.c["own_obs"] += res.accepted
            if res.accepted:
                self.own_dirty = True
            for ix, iy in msg.cells.tolist():
                self.own_obs_wall.setdefault((msg.step, ix, iy), wall)
            t = self.core.target
            if self.commanding and not self.done and self.pending is None and \
                    self.reached_target != t and [t.ix, t.iy] in msg.cells.tolist():
                # The world sensed the target cell: the vehicle visited it (<= the same
                # radius), even if no position message of ours fell inside the radius (a
                # grazing pass between two samples). Wait (bounded) for the position too.
                self.pending = wall
            if len(self.own_obs_wall) > 256:
                for k in sorted(self.own_obs_wall)[:128]:
                    del self.own_obs_wall[k]
        elif kind is Kind.OBS:
            if not isinstance(msg, CimDelta):
                self._reject("type", f"{type(msg).__name__} on obs")
                return
            n = len(msg.cells)
            obs = Observations(msg.obs_steps, np.full(n, msg.uav), msg.cells[:, 0],
                               msg.cells[:, 1], msg.detected)
            res = self.core.on_peer_observations(msg.uav, obs, max(now, msg.step * self.step_s))
            if res.rejected:
                self._reject("obs_" + res.rejected)
                return
            self.c["peer_obs"] += res.accepted
        elif kind is Kind.PLAN:
            if not isinstance(msg, PlanMsg):
                self._reject("type", f"{type(msg).__name__} on plan")
                return
            why = self.core.on_peer_plan(_plan_of(msg), max(now, msg.step * self.step_s))
            if why:
                self._reject("plan_" + why)
            else:
                self.c["peer_plans"] += 1

    # ---------------------------------------------------------------- MAVLink
    def _status_text(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        level = logging.WARNING if severity <= mavlink2.MAV_SEVERITY_WARNING else logging.INFO
        log.log(level, "agent %d: %s", self.uav, text)
        if self.conn is None:
            return
        msg = mavlink2.MAVLink_statustext_message(
            severity, f"agent{self.uav}: {text}"[:50].encode("ascii", "replace"), 0, 0)
        if self.conn.send(msg):
            self.c["statustext"] += 1

    def _connect(self, wall: float) -> None:
        if self.conn is not None or wall < self.next_connect_wall:
            return
        link = pm.MavLink(self.sysid, pm.COMPANION_COMPONENT, name=f"agent{self.uav}",
                          signing_key=self.signing_key, signing_unix_s=time.time())
        try:
            self.conn = pm.MavConnection(self.url, link)
        except MavlinkError as exc:
            self.c["connect_failures"] += 1
            self.next_connect_wall = wall + self.backoff_s
            log.info("vehicle link %s: %s; retry in %.2f s", self.url, exc, self.backoff_s)
            self.backoff_s = min(self.backoff_s * 2.0, self.cfg.reconnect_max_wall_s)
            return
        self.c["connects"] += 1
        self.link_up_wall = wall
        self.last_hb_wall = wall
        self.fresh_hb = False
        log.info("vehicle link %s open", self.url)

    def _drop_link(self, wall: float, why: str) -> None:
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.close()
        self.conn = None
        self.fresh_hb = False
        self._set_commanding(False, f"link lost ({why})", wall)
        self.status = AgentStatus.NO_LINK
        self.c["link_losses"] += 1
        self.next_connect_wall = wall + self.backoff_s
        self.backoff_s = min(self.backoff_s * 2.0, self.cfg.reconnect_max_wall_s)
        log.warning("agent %d: vehicle link lost (%s); reconnecting", self.uav, why)

    def _guided(self) -> int:
        return pm.mode_number("GUIDED", self.kind)

    def _set_commanding(self, on: bool, why: str, wall: float) -> None:
        if on == self.commanding or (on and self.done):
            return
        self.commanding = on
        if on:
            self.status = AgentStatus.SEARCHING
            self.c["resumes"] += 1
            self._status_text(f"searching ({why})")
            self.last_sp_wall = -math.inf  # send the current target at once
            self.speed_sent_mps = None  # and its paced speed (a GCS may have changed it)
        else:
            self.pending = None
            self.pos_reached_wall = None
            self.c["pauses"] += 1
            if self.conn is not None:
                fresh_armed = self.fresh_hb and self.armed
                self.status = AgentStatus.PAUSED if fresh_armed else AgentStatus.WAITING
                self._status_text(f"paused, not commanding ({why})",
                                  mavlink2.MAV_SEVERITY_NOTICE)

    def handle_mavlink(self, msgs: list[Any], wall: float) -> None:
        for m in msgs:
            t = m.get_type()
            if t == "HEARTBEAT":
                if m.get_srcComponent() != pm.AUTOPILOT_COMPONENT or \
                        m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                    continue
                if m.get_srcSystem() != self.sysid:
                    continue
                self.last_hb_wall = wall
                self.backoff_s = self.cfg.reconnect_min_wall_s
                self.kind = pm.vehicle_kind(m.type)
                self.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = int(m.custom_mode)
                if not self.fresh_hb:
                    self.fresh_hb = True
                    self.status = AgentStatus.WAITING
                    self._status_text(f"linked to sysid {self.sysid}; waiting for armed+GUIDED")
                    if self.cfg.quiet_streams:
                        self._quiet_streams()
                ok = self.armed and self.mode == self._guided()
                if ok:
                    self._set_commanding(True, "armed, GUIDED", wall)
                else:
                    why = "disarmed" if not self.armed else \
                        f"mode {pm.mode_name(self.mode, self.kind)}"
                    self._set_commanding(False, why, wall)
                    # PAUSED: armed but taken out of GUIDED; WAITING: not armed yet
                    self.status = AgentStatus.PAUSED if self.armed else AgentStatus.WAITING
            elif t == "GLOBAL_POSITION_INT":
                if m.get_srcSystem() != self.sysid:
                    continue
                if isinstance(self.clock, VehicleClock):
                    self.clock.on_vehicle_ms(int(m.time_boot_ms), wall)
                lat, lon = m.lat / 1e7, m.lon / 1e7
                self.pos = (lat, lon, m.relative_alt / 1000.0)
                self.pos_wall = wall
                at = self._at_target(lat, lon)  # every sample: it keeps the last distance
                if self.commanding and self.pending is None and \
                        self.reached_target != self.core.target:
                    if at:
                        self.pending = wall
                        self.pos_reached_wall = wall
                        if at == "pass":
                            self.c["pass_reached"] += 1
                elif self.pending is not None and self.pos_reached_wall is None and at:
                    # the world's reading came first: the position reached it now
                    self.pos_reached_wall = wall
            elif t == "COMMAND_ACK":
                if m.get_srcSystem() == self.sysid and \
                        m.command == mavlink2.MAV_CMD_DO_CHANGE_SPEED and \
                        m.result != mavlink2.MAV_RESULT_ACCEPTED:
                    self.c["speed_refused"] += 1
                    if self.c["speed_refused"] == 1:
                        self._status_text(f"paced speed refused (result {m.result}); "
                                          "flying the vehicle's own speed",
                                          mavlink2.MAV_SEVERITY_WARNING)
            elif t == "STATUSTEXT":
                log.info("vehicle: %s", pm.text_of(m.text))

    def _send_setpoint(self, wall: float, now: float, *, new: bool = False) -> bool:
        if self.conn is None or not self.commanding:
            return False
        lat, lon = self.sp_latlon
        try:
            msg = pm.position_target_global_int(self.sysid, pm.AUTOPILOT_COMPONENT, lat, lon,
                                                self.cfg.alt_m)
        except MavlinkError as exc:
            log.error("bad setpoint: %s", exc)
            return False
        ok = self.conn.send(msg)
        if ok:
            self.c["setpoints"] += 1
            self.last_sp_wall = wall
            self.last_sp_sim = now
        if new and ok and self.cfg.use_reposition:
            with contextlib.suppress(MavlinkError):
                self.conn.send(pm.do_reposition(self.sysid, pm.AUTOPILOT_COMPONENT, lat, lon,
                                                self.cfg.alt_m))
        if ok and self.cfg.pace_legs and self.speed_sent_mps != self.leg_speed_mps:
            self._send_speed(self.leg_speed_mps)
        return ok

    def _quiet_streams(self) -> None:
        """Stop the streams the agent does not read on this link: less to encode, send and
        parse (a companion link is often a slow serial line; here it is CPU on 2 cores)."""
        if self.conn is None:
            return
        for mid in _UNREAD_STREAMS:
            msg = pm.command_long(self.sysid, pm.AUTOPILOT_COMPONENT,
                                  mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1.0)
            if self.conn.send(msg):
                self.c["streams_quieted"] += 1

    def _send_speed(self, speed_mps: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED: air speed for a plane, ground speed for a copter."""
        if self.conn is None:
            return
        speed_type = 0.0 if self.kind == "plane" else 1.0
        msg = pm.command_long(self.sysid, pm.AUTOPILOT_COMPONENT,
                              mavlink2.MAV_CMD_DO_CHANGE_SPEED, speed_type, speed_mps, -1.0)
        if self.conn.send(msg):
            self.speed_sent_mps = speed_mps
            self.c["speed_commands"] += 1

    def _leg_speed_mps(self, a: UavState, b: UavState) -> float:
        """Speed that flies the leg from cell ``a`` to cell ``b`` in one step (capped)."""
        leg_m = math.hypot(b.ix - a.ix, b.iy - a.iy) * self.scenario.cell_m
        return min(leg_m / self.step_s, self.cfg.pace_speed_max_mps)

    def _maybe_resend(self, wall: float, now: float) -> None:
        if not self.commanding:
            return
        min_wall = 1.0 / self.cfg.setpoint_max_rate_wall_hz
        due_sim = now - self.last_sp_sim >= 1.0 / self.cfg.setpoint_rate_hz
        due_wall = wall - self.last_sp_wall >= 1.0
        if wall - self.last_sp_wall >= min_wall and (due_sim or due_wall):
            self._send_setpoint(wall, now)

    # ---------------------------------------------------------------- decisions
    def _own_obs_arrival(self, g: int) -> tuple[int, float] | None:
        t = self.core.target
        for s in range(max(0, g - 1), g + self.cfg.future_steps + 1):
            w = self.own_obs_wall.get((s, t.ix, t.iy))
            if w is not None:
                return s, w
        return None

    def _maybe_decide(self, wall: float) -> None:
        """Decide once the agent has what it needs (see the module docstring, *Latency*).

        ``pending`` is the receipt of the position message that reached the acceptance
        radius. The decision is *ready* at the later of that and the arrival of the
        world's observation of the reached cell, or when the bounded wait
        (``obs_wait_wall_s``) expires; it is taken in the loop pass in which the second of
        the two arrives (both wake the loop: MAVLink socket, Zenoh callback pipe).
        """
        if self.pending is None or not self.commanding or self.done:
            return
        now = self.clock.now_s(wall)
        g = decision_step(now, self.step_s)
        got = self._own_obs_arrival(g)
        pos = self.pos_reached_wall
        deadline = self.pending + self.cfg.obs_wait_wall_s
        if (got is None or pos is None) and wall < deadline:
            return  # keep waiting (bounded) for the second of the two inputs
        if got is None:
            self.c["obs_wait_timeouts"] += 1
        if pos is None:
            self.c["position_wait_timeouts"] += 1
        step = g if got is None else max(g, got[0])
        ready = deadline if (got is None or pos is None) else max(pos, got[1])
        self.obs_wait_ms.append((ready - self.pending) * 1e3)
        self.pending = None
        self.pos_reached_wall = None
        t0, c0 = time.perf_counter(), time.thread_time()
        reached = self.core.target
        try:
            d = self.core.decide(max(now, step * self.step_s))
        except AutonomyError as exc:
            self.c["decision_errors"] += 1
            self._status_text(f"decision failed: {exc}", mavlink2.MAV_SEVERITY_ERROR)
            self.reached_target = reached
            return
        self.decide_ms.append((time.perf_counter() - t0) * 1e3)
        self.decide_cpu_ms.append((time.thread_time() - c0) * 1e3)
        self.reached_target = reached
        self.sp_latlon = self._centre(d.target)
        self.leg_speed_mps = self._leg_speed_mps(d.state, d.target)
        sent = self._send_setpoint(time.monotonic(), now, new=True)
        if sent:
            # wall (monotonic, like the arrival stamps) from "ready" to the socket write
            self.latency_ms.append((time.monotonic() - ready) * 1e3)
        self.c["decisions"] += 1
        self._publish_decision(d, now)

    def _publish_decision(self, d: Decision, now: float) -> None:
        self._publish_own(d.step, now)
        self._put(Kind.PLAN, _plan_msg(d.plan))
        self._publish_state(now)

    def _publish_own(self, step: int, now: float) -> None:
        """Publish own observations of the last ``window_steps + 1`` steps (a re-send
        repairs one lost message; peers drop the duplicates)."""
        self.own_dirty = False
        w = self.cfg.window_steps + 1
        own = self.core.merge.recent(range(max(0, step - w), step + 1), self.uav)
        if len(own):
            self._put(Kind.OBS, CimDelta(
                uav=self.uav, step=step, sim_time_us=int(max(now, 0) * 1e6),
                obs_steps=own.step, cells=np.stack([own.ix, own.iy], axis=1),
                detected=own.detected))

    def _publish_state(self, now: float) -> None:
        lat, lon, alt = self.pos if self.pos is not None else (self.frame.lat0_deg,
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
                status=AgentStatus.DONE if self.done else self.status, armed=self.armed,
                guided=self.mode == self._guided(), flight_mode=self.mode,
                targets_confirmed=min(len(self.core.merge.confirmations), 0xFFFF),
                decisions=self.c["decisions"], setpoints_sent=self.c["setpoints"],
                msgs_sent=self.c["msgs_sent"], msgs_received=self.c["msgs_received"],
                msgs_rejected=sum(self.rejected.values()), digest=digest)
        except MessageError as exc:
            log.error("cannot build AgentState: %s", exc)
            return
        self._put(Kind.STATE, msg)

    def _publish_checkpoint(self, cp: Checkpoint) -> None:
        self._put(Kind.DIGEST, MapDigest(uav=self.uav, step=cp.step, digest=cp.wire_digest))

    # ---------------------------------------------------------------- loop
    def loop(self) -> None:
        while not self.stop.is_set():
            wall = time.monotonic()
            self._connect(wall)
            fds = [self._wake_r]
            if self.conn is not None and self.conn.fileno() >= 0:
                fds.append(self.conn.fileno())
            timeout = 0.02
            if self.pending is not None:  # wake exactly when the bounded wait expires
                timeout = min(timeout, max(0.0, self.pending + self.cfg.obs_wait_wall_s
                                           - wall))
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                ready = []
            if self._wake_r in ready:
                with contextlib.suppress(BlockingIOError, OSError):
                    os.read(self._wake_r, 65536)
            wall = time.monotonic()
            if self.conn is not None:
                msgs = self.conn.recv(0.0)
                self.handle_mavlink(msgs, wall)
                if self.conn is not None and not self.conn.connected:
                    self._drop_link(wall, "socket closed")
                elif self.conn is not None and wall - self.last_hb_wall > \
                        self.cfg.link_timeout_wall_s:
                    self._drop_link(wall, "no HEARTBEAT")
            self.handle_queued()
            wall = time.monotonic()
            self._maybe_decide(wall)
            self._collect_garbage(wall)
            now = self.clock.now_s(wall)
            if self.own_dirty and self.pending is None:
                # an own observation no decision has shared yet (it came after the wait,
                # or after the last decision): share it now, not a step later
                self._publish_own(max(0, decision_step(now, self.step_s)), now)
            for cp in self.core.tick(now):
                self._publish_checkpoint(cp)
            if self.pending is None and not self.done:
                # precompute the replay to this step between decisions (see Latency)
                self.core.merge.prepare(max(0, decision_step(now, self.step_s)))
            self._maybe_resend(wall, now)
            if self.conn is not None and wall - self.last_hb_sent >= 1.0 / self.cfg.heartbeat_hz:
                if self.conn.send(pm.companion_heartbeat()):
                    self.c["heartbeats"] += 1
                self.last_hb_sent = wall
            if wall - self.last_state_sent >= 1.0 / self.cfg.state_hz:
                self._publish_state(now)
                self.last_state_sent = wall
            if self.args.steps and self.c["decisions"] >= self.args.steps and not self.done:
                self.done = True
                self.commanding = False
                self.pending = None
                self.status = AgentStatus.DONE
                self._status_text(f"done after {self.c['decisions']} decisions")
                self._publish_state(now)
                self.last_state_sent = wall
                if not self.args.keep_merging:
                    break

    # ---------------------------------------------------------------- results
    def report(self) -> dict[str, Any]:
        m = self.core.merge
        return {
            "uav": self.uav,
            "sysid": self.sysid,
            "seed": self.args.seed,
            "scenario": self.args.scenario,
            "wall_s": time.monotonic() - self.t_start_wall,
            "sim_s": self.clock.now_s(time.monotonic()),
            "finalized_step": m.finalized_step,
            "decisions": self.c["decisions"],
            "setpoints": self.c["setpoints"],
            "messages_sent": self.c["msgs_sent"],
            "messages_received": self.c["msgs_received"],
            "messages_rejected": int(sum(self.rejected.values())),
            "rejected": dict(self.rejected),
            "merge": {
                "accepted": m.counters.accepted,
                "duplicates": m.counters.duplicates,
                "conflicts": m.counters.conflicts,
                "late": m.counters.late,
                "rejected": {k: v for k, v in m.counters.rejected.items() if v},
            },
            "late_observations": m.counters.late,
            "targets_confirmed": [
                {"step": c.step, "ix": c.ix, "iy": c.iy} for c in m.confirmations  # type: ignore[attr-defined]
            ],
            "counters": dict(self.c),
            "decision_to_setpoint_ms": {**percentiles(self.latency_ms),
                                        "samples": [round(x, 3) for x in self.latency_ms]},
            "decide_ms": percentiles(self.decide_ms),
            # wall >> CPU: the process waited for a core (the machine is oversubscribed)
            "decide_cpu_ms": percentiles(self.decide_cpu_ms),
            "gc_gen2_ms": percentiles(self.gc_ms),
            "obs_wait_ms": percentiles(self.obs_wait_ms),
            "clock": self.clock.stats(),
            "done": self.done,
            "checkpoints": [{"step": c.step, "digest": c.wire_digest.hex()}
                            for c in m.checkpoints],
            "agent_config": to_dict(self.cfg),
            "search_config": to_dict(self.search),
        }

    def write_outputs(self) -> None:
        out = self.args.out
        if not out:
            return
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        cps = list(self.core.merge.checkpoints)
        nx, ny = self.shape
        np.savez_compressed(
            d / f"agent{self.uav}_cim.npz",
            steps=np.array([c.step for c in cps], dtype=np.int64),
            p=np.stack([c.p for c in cps]) if cps else np.zeros((0, nx, ny)),
        )
        tmp = d / f".agent{self.uav}.json.tmp"
        tmp.write_text(json.dumps(self.report(), indent=1, default=str), encoding="utf-8")
        tmp.replace(d / f"agent{self.uav}.json")

    def close(self) -> None:
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.close()
            self.conn = None
        self.close_zenoh()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)


def run(args: argparse.Namespace) -> int:
    try:
        proc = AgentProcess(args)
    except (ConfigError, ProtocolError, AutonomyError) as exc:
        print(f"swarm agent: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # scenario errors etc.
        print(f"swarm agent: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2

    def _stop(_sig: int, _frame: Any) -> None:
        proc.stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        proc.open_zenoh()
    except ProtocolError as exc:
        print(f"swarm agent: {exc}", file=sys.stderr)
        proc.close()
        return 2
    # the set-up's objects (map, planner tables, zenoh) are long-lived: keep the cyclic
    # collector from walking them during decisions (a gen-2 pass is a latency spike)
    gc.collect()
    gc.freeze()
    # ... and run the collector in the loop's idle slot (just after a decision) instead of
    # whenever an allocation count trips it: measured, automatic generation-2 passes took
    # 50-140 ms on this 2-core machine at speedup 100, often between "ready" and the
    # setpoint (see AgentProcess._collect_garbage)
    gc.disable()
    print(json.dumps({"ready": True, "uav": proc.uav, "mavlink": proc.url,
                      "start": [proc.core.target.ix, proc.core.target.iy]}), flush=True)
    rc = 0
    try:
        proc.loop()
    except Exception:
        log.exception("agent %d failed", proc.uav)
        rc = 1
    finally:
        proc.close_zenoh()
        try:
            proc.write_outputs()
        except OSError as exc:
            print(f"swarm agent: cannot write results: {exc}", file=sys.stderr)
            rc = rc or 1
        proc.close()
    print(json.dumps({"stopped": True, "decisions": proc.c["decisions"],
                      "setpoints": proc.c["setpoints"],
                      "decision_to_setpoint_ms": percentiles(proc.latency_ms)}), flush=True)
    return rc
