"""The simulated vehicle's server: its loop, the clock, stream schedules and lockstep holds.

One :class:`Vehicle` is one simulated autopilot (``swarm vehicle --instance I``):

* **Ports** (ArduPilot SITL multi-instance layout): sysid ``I+1``; MAVLink on TCP
  ``base+10*I`` (SERIAL0) and TCP ``base+2+10*I`` (SERIAL1, the companion computer), each
  serving any number of simultaneous clients, plus an optional UDP stream to a ground
  station (default ``127.0.0.1:14550``) that also takes the GCS's replies. ``base_port=0``
  binds free ports (tests); :attr:`Vehicle.ports` tells which.
* **Sockets** are :class:`~sitl_sim.vehicle.links.LinkSet`'s; the MAVLink services are
  :class:`~sitl_sim.vehicle.handlers.Services`; this module runs both. What arrives is first
  routed (:class:`~sitl_sim.vehicle.routing.Router`, ArduPilot's rules: forwarded to the
  other links unchanged, then handled if it is also for the vehicle).
* **Time** is read only here, from the :class:`~protocol.clock.Clock` passed in: physics,
  telemetry rates, timeouts, ``time_boot_ms`` and SYSTEM_TIME are all simulated time. The
  only wall time used is the selector timeout, a >= 1 Hz *wall* HEARTBEAT keep-alive (so a
  client does not drop the link while a lockstep hold freezes sim time) and the MAVLink 2
  signing timestamp (injected ``wall_unix``).
* **Flight** is the :class:`~sitl_sim.vehicle.autopilot.Autopilot`'s (modes, targets, the
  reached rule) over :mod:`~sitl_sim.vehicle.physics`; this module steps it in
  fixed sim-time steps (``physics_dt_s``) and acts on what it returns.
* **Lockstep**: with ``lockstep=True``, on reaching its guided target the vehicle calls
  ``clock.hold("vehicle<sysid>")`` (on a ClockFollower: the whole swarm's clock) and
  releases when the next accepted (different) setpoint arrives; the clock bounds the
  wait, and a hold that timed out is reported by STATUSTEXT and counted. At the hold it
  sends GLOBAL_POSITION_INT on every link at once (sim time, and so the streams, stop).
  The wall-clock HEARTBEAT keeps links alive while held.
* **Pose hook**: ``pose_hook(VehiclePose)`` is called after every physics step with the true
  pose (``swarm vehicle --clock zenoh`` publishes it as VehicleTruth; this module knows
  nothing of Zenoh). A hook with a ``wants(clock_s, reached, armed, custom_mode) -> bool``
  method is called only on the steps it wants: the pose's lat/lon conversion, most of the
  cost of a plane's physics step, is then skipped on the others.

Sockets are event-driven (:mod:`selectors`); messages are built once per loop pass and
encoded per link. Streams are due on one grid of sim time (multiples of each interval), so
what is due together leaves in one pass and one send per link.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from protocol import mavlink as pm
from protocol.clock import Clock
from protocol.mavlink import mavlink2
from protocol.mavlink.statustext import TextIds, statustext_chunks
from sitl_sim.vehicle.autopilot import Autopilot
from sitl_sim.vehicle.config import VehicleConfig, VehicleError
from sitl_sim.vehicle.events import Events, Signal, Text
from sitl_sim.vehicle.frame import LocalFrame
from sitl_sim.vehicle.handlers import Services
from sitl_sim.vehicle.links import Link, LinkSet
from sitl_sim.vehicle.params import vehicle_params
from sitl_sim.vehicle.physics import VehiclePose
from sitl_sim.vehicle.plans import fence_total
from sitl_sim.vehicle.routing import Router
from sitl_sim.vehicle.streams import (
    GPI,
    HOME,
    MISSION_CURRENT,
    default_intervals,
    serial_intervals,
)
from sitl_sim.vehicle.telemetry import Telemetry

log = logging.getLogger(__name__)


def _next_slot(t: float, iv: float) -> float:
    """The first multiple of ``iv`` after ``t`` (sim seconds)."""
    k = math.floor(t / iv + 1e-9) + 1.0
    return k * iv


class Vehicle:
    """One simulated ArduPilot vehicle serving MAVLink on real sockets.

    ``start()`` runs it in a thread (tests); ``run(stop)`` runs it in the caller's thread
    (the CLI). ``stop()`` ends it and closes its sockets. The flight state (mode, arming,
    target, home) is its ``autopilot``'s, the guided-setpoint counts its
    ``autopilot.guided``'s; the vehicle itself counts messages, physics steps and lockstep
    holds.
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        clock: Clock,
        *,
        pose_hook: Callable[[VehiclePose], None] | None = None,
        wall: Callable[[], float] = time.monotonic,
        wall_unix: Callable[[], float] = time.time,
    ) -> None:
        self.cfg = cfg
        self.clock = clock
        self.pose_hook = pose_hook
        self._pose_wants: Callable[[float, bool, bool, int], bool] | None = getattr(
            pose_hook, "wants", None)
        self._wall = wall
        self.sysid = cfg.sysid
        self.compid = pm.AUTOPILOT_COMPONENT
        self.kind = cfg.frame
        self._signing_key: bytes | None = None
        if cfg.signing_key_file:
            try:
                self._signing_key = pm.load_signing_key(cfg.signing_key_file)
            except pm.MavlinkError as exc:
                raise VehicleError(str(exc)) from None
        self._wall_unix = wall_unix
        self.epoch_unix_s = cfg.epoch_unix_s or float(int(wall_unix()))
        self.params = vehicle_params(cfg)
        lat0, lon0, alt0, _ = cfg.home
        self.geo = LocalFrame(float(lat0), float(lon0), float(alt0), cfg.origin)
        self.autopilot = Autopilot(cfg, self.params, self.geo)
        # counters (tests and benchmarks read them)
        self.lockstep_holds = 0
        self.lockstep_timeouts = 0
        self.messages_in = 0
        self.physics_steps = 0
        self._holding = False
        self._holder = f"vehicle{self.sysid}"
        self._text_last: dict[str, float] = {}
        self._text_ids = TextIds()  # the ids of its chunked STATUSTEXTs
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self._t_boot = self.clock.now_s()
        self._t_phys = self._t_boot
        self.telemetry = Telemetry(self.sysid, self.autopilot, self._t_boot, self.epoch_unix_s)
        self.services = Services(self)
        self.router: Router[Link] = Router(self.sysid, self.compid)
        self._intervals = default_intervals(cfg)
        self._last_hb_wall = 0.0
        self._cache_hb_t = 0.0  # next sim-time HEARTBEAT slot
        self._cache: dict[int, Any] = {}
        self._net = LinkSet(self.sysid, self._new_mavlink, self.port_intervals,
                            self.telemetry.heartbeat)
        self._net.open(cfg)
        self.ports: dict[str, int] = self._net.ports

    # ------------------------------------------------------------------ set-up
    def default_intervals(self, lk: Link) -> dict[int, float]:
        """Stream intervals (sim s per message id) a new link on ``lk``'s port starts with."""
        return self.port_intervals(lk.port)

    def port_intervals(self, port: str) -> dict[int, float]:
        """Stream intervals a new link on ``port`` (``serial0``, ``serial1``, ``udp``) starts
        with: the ``rate_*`` fields, or (``stream_defaults = "ardupilot"``) the port's
        ``SRn_*`` parameters."""
        if self.cfg.stream_defaults == "ardupilot":  # SERIAL1: SR1_*; SERIAL0 and UDP: SR0_*
            return serial_intervals(lambda name: self.params[name],
                                    1 if port == "serial1" else 0)
        return dict(self._intervals)

    def _new_mavlink(self, name: str, link_id: int) -> pm.MavLink:
        return pm.MavLink(
            self.sysid, self.compid, name=name, signing_key=self._signing_key,
            signing_unix_s=self._wall_unix(), link_id=link_id,
        )  # fmt: skip

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Vehicle:
        self._thread = threading.Thread(target=self._thread_main, name=self._holder, daemon=True)
        self._thread.start()
        return self

    def _thread_main(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # surfaced to the owner via .error
            self.error = exc
            log.exception("vehicle %d crashed", self.sysid)
            self.ready.set()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def __enter__(self) -> Vehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def close(self) -> None:
        """Close the sockets of a vehicle that is not running (one built but not started)."""
        self._close_all()

    def _close_all(self) -> None:
        self._release_hold()
        self._net.close()

    @property
    def clients(self) -> int:
        """Connected TCP clients."""
        return self._net.clients

    @property
    def rx_errors(self) -> int:
        """Bad MAVLink input dropped so far, over every link (closed ones included)."""
        return self._net.rx_errors

    def now_s(self) -> float:
        """Sim seconds since this vehicle booted."""
        return self.clock.now_s() - self._t_boot

    def wall_s(self) -> float:
        """Wall seconds (the injected wall clock)."""
        return self._wall()

    def run(self, stop: threading.Event | None = None) -> None:
        """Serve until ``stop`` (or :meth:`stop`) is set."""
        stop_ev = stop or self._stop
        self.ready.set()
        try:
            while not stop_ev.is_set() and not self._stop.is_set():
                self._tick()
        finally:
            self._close_all()

    # ------------------------------------------------------------------ main loop
    def _tick(self) -> None:
        now = self.clock.now_s()
        self._advance(now)
        t = now - self._t_boot
        self._supervise(t)
        self.services.transfer.update()
        next_due = self._send_due(t)
        net = self._net
        net.flush_all()
        sp = self.clock.speedup
        if math.isinf(sp):
            timeout = 0.005
        else:
            timeout = min(max((next_due - t) / sp, 0.001), 0.05)
        net.poll(timeout, self._handle)
        net.flush_all()

    def _handle(self, lk: Link, msg: Any) -> None:
        self.messages_in += 1
        forward, local = self.router.route(lk, msg, self._net.links)
        if forward:
            buf = bytes(msg.get_msgbuf())
            for other in forward:
                other.queue_raw(buf)
        if not local:
            return
        try:
            self.services.handle(lk, msg)
        except Exception:
            log.exception("vehicle %d: error handling %s", self.sysid, msg.get_type())

    # ------------------------------------------------------------------ output
    def send_to(self, lk: Link, msg: Any) -> None:
        """Queue ``msg`` for ``lk``; the loop writes each link's queue at once."""
        lk.queue(msg)

    def peers(self) -> list[Link]:
        """Every link (TCP clients and the UDP stream)."""
        return self._net.links

    def active_peers(self) -> list[Link]:
        """The links that sent something (ArduPilot's active channels)."""
        return [lk for lk in self._net.links if self.router.is_active(lk)]

    def build(self, mid: int) -> Any:
        """Message ``mid`` as of now (None if not available)."""
        return self.telemetry.build(mid, self.clock.now_s())

    def mission_current(self) -> None:
        """MISSION_CURRENT to every link now (the plan or the current item changed)."""
        self._net.broadcast(self.build(MISSION_CURRENT))

    def plan_changed(self, mtype: int) -> None:
        """A plan was stored or cleared: a mission restarts from item 1 (in AUTO, at once);
        a fence saves ``FENCE_TOTAL``, which every active link hears (PARAM_VALUE, as
        ArduPilot's ``write_fence`` does: how a companion learns of a new fence there); then
        every link hears the new plan ids."""
        if mtype == mavlink2.MAV_MISSION_TYPE_MISSION:
            self.act(self.autopilot.mission_changed())
        elif mtype == mavlink2.MAV_MISSION_TYPE_FENCE:
            fence = self.autopilot.plans.items(mtype)
            self.params.set("FENCE_TOTAL", fence_total(fence))
            self.services.announce_param("FENCE_TOTAL")
        self.mission_current()

    def statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO,
                   *, key: str | None = None, min_gap_s: float = 1.0) -> None:
        """Send a STATUSTEXT (rate-limited per ``key``) to every link that sent something or
        streams (ArduPilot's active and streaming channels), and log it."""
        t = self.now_s()
        k = key or text
        last = self._text_last.get(k)
        if last is not None and t - last < min_gap_s:
            return
        if len(self._text_last) > 256:
            self._text_last.clear()
        self._text_last[k] = t
        log.log(logging.WARNING if severity <= mavlink2.MAV_SEVERITY_WARNING else logging.INFO,
                "vehicle %d: %s", self.sysid, text)
        # a text longer than one STATUSTEXT goes out in MAVLink 2's chunks
        msgs = statustext_chunks(severity, text, self._text_ids.next())
        for lk in list(self._net.links):  # ArduPilot: the links that spoke or stream
            if lk.streaming or self.router.is_active(lk):
                for msg in msgs:
                    lk.queue(msg)

    def _send_due(self, t: float) -> float:
        """Send every stream that is due on every link; return the next due sim time."""
        self._cache.clear()
        nxt = t + 1.0
        w = self._wall()
        links = self._net.links
        if not links:
            self._last_hb_wall = w
            return nxt
        # HEARTBEAT: 1 Hz sim, and at least every wall second (lockstep holds freeze sim time)
        if t >= self._cache_hb_t or w - self._last_hb_wall >= 1.0:
            self._cache_hb_t = _next_slot(t, 1.0)
            self._last_hb_wall = w
            self._net.broadcast(self.telemetry.heartbeat())
        nxt = min(nxt, self._cache_hb_t)
        for lk in list(links):
            nd = lk.next_due
            for mid, iv in lk.interval.items():
                if iv <= 0.0:
                    continue
                due = nd.get(mid)
                if due is None:
                    due = nd[mid] = t
                if due <= t:
                    msg = self._message(mid)
                    if msg is not None:
                        lk.queue(msg)
                    # every stream on one grid of sim time (multiples of its interval):
                    # what is due together goes out in one pass and one send per link;
                    # no catch-up bursts after a stall
                    due = nd[mid] = _next_slot(t, iv)
                if due < nxt:
                    nxt = due
        return nxt

    def _message(self, mid: int) -> Any:
        m = self._cache.get(mid)
        if m is None and mid not in self._cache:
            m = self.telemetry.build(mid, self.clock.now_s())
            self._cache[mid] = m
        return m

    # ------------------------------------------------------------------ acting, lockstep
    def act(self, events: Events) -> bool:
        """Do what the autopilot asked for, in order; True if it reached its target."""
        reached = False
        for ev in events:
            if isinstance(ev, Text):
                self.statustext(ev.text, ev.severity, key=ev.key, min_gap_s=ev.min_gap_s)
            elif ev is Signal.RELEASE:
                self._release_hold()
            elif ev is Signal.REACHED:
                reached = True
            elif ev is Signal.HOLD:
                self._holding = True
                self.lockstep_holds += 1
                self.clock.hold(self._holder)
                # sim time stops, and with it the streams: tell every link where the
                # decision point is now, or a companion waiting for it would wait out the hold
                self._net.broadcast(self.build(GPI))
            elif ev is Signal.HOME_SET:
                self._net.broadcast(self.build(HOME))
        return reached

    def _release_hold(self) -> None:
        if self._holding:
            self._holding = False
            self.clock.release(self._holder)

    def _supervise(self, t: float) -> None:
        events = self.autopilot.supervise(t)
        if events:
            self.act(events)
        # lockstep: a hold that the clock expired
        if self._holding and not getattr(self.clock, "held", True):
            self._holding = False
            self.lockstep_timeouts += 1
            self.statustext("Lockstep: hold timed out waiting for setpoint",
                            mavlink2.MAV_SEVERITY_WARNING, key="lockstep", min_gap_s=0.0)

    # ------------------------------------------------------------------ physics
    def _advance(self, now: float) -> None:
        dt = self.cfg.physics_dt_s
        gap = now - self._t_phys
        if gap > 600.0:  # a huge jump (a clock re-sync): do not spend minutes catching up
            self._t_phys = now - 600.0
        while self._t_phys + dt <= now:
            self._step(dt)
            self._t_phys += dt

    def _step(self, dt: float) -> None:
        self.physics_steps += 1
        ap = self.autopilot
        events = ap.step(dt)
        reached = self.act(events) if events else False
        if self.pose_hook is not None and (
                self._pose_wants is None
                or self._pose_wants(self._t_phys + dt, reached, ap.armed, ap.mode)):
            s = ap.state
            lat, lon = self.telemetry.latlon()
            try:
                self.pose_hook(VehiclePose(
                    self.sysid, self._t_phys + dt - self._t_boot, lat, lon,
                    ap.home_alt_m + s.alt_rel_m, s.alt_rel_m, s.n_m, s.e_m, s.vn_mps, s.ve_mps,
                    -s.vz_up_mps, s.yaw_rad, s.roll_rad, s.pitch_rad, ap.armed, ap.airborne,
                    ap.mode_name, self._t_phys + dt, ap.mode, reached))
            except Exception:
                log.exception("vehicle %d: pose hook failed", self.sysid)
