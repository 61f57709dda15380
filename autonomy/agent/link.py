"""The agent's one link to its vehicle: telemetry, actions and the companion convention.

:class:`VehicleLink` holds the link's state, shaped like MAVSDK's ``System``: its
:attr:`~VehicleLink.telemetry` (:class:`autonomy.agent.telemetry.Telemetry`: HEARTBEAT
freshness, mode, armed, vehicle kind, position, parameters, link timeout) and its
:attr:`~VehicleLink.action` (:class:`Action`: the guided target, leg pacing by
``MAV_CMD_DO_CHANGE_SPEED``, the ACKs, STATUSTEXT, the companion HEARTBEAT) and its
:attr:`~VehicleLink.streams` (:class:`autonomy.agent.streams.StreamRequests`: the telemetry
it asks for -- a real ArduPilot sends a link only what it is asked for -- and the streams it
turns off, each request's ACK checked, again after a reconnect or a reboot) and, when
``on_fence`` is given, its :attr:`~VehicleLink.fence` (:class:`autonomy.agent.fence.
FenceReader`: the vehicle's geofence, read at each new link and again whenever the vehicle
announces a stored fence -- PARAM_VALUE ``FENCE_TOTAL`` -- with a slow poll behind).

**Each frame the way ArduPilot takes it**, picked from the HEARTBEAT's vehicle type: a
plane's guided point is ``MAV_CMD_DO_REPOSITION`` (COMMAND_INT; ArduPlane takes only the
altitude of SET_POSITION_TARGET_GLOBAL_INT), sent once per new target and retried while its
ACK is missing (:class:`autonomy.agent.acks.CommandTracker`); a copter's is
SET_POSITION_TARGET_GLOBAL_INT (a message, no ACK), re-sent at ``setpoint_rate_hz`` so a lost
one is repaired. A refused command is counted and said once by STATUSTEXT. At each new link
the agent reads the parameters it depends on (:mod:`autonomy.agent.limits`) and commands
nothing before it has them (or ``params_timeout_wall_s`` passed); ``on_params`` gets them.

The link itself connects (:class:`protocol.mavlink.MavConnection`, MAVProxy-style URL)
and reconnects with exponential back-off (``reconnect_min/max_wall_s``) and never gives up.

**Companion convention**: it commands the vehicle only while a *fresh* HEARTBEAT (one
received after the current link came up) says armed and GUIDED (:attr:`VehicleLink.commanding`).
Any other mode (a pilot or GCS taking over) stops the setpoints at once; GUIDED resumes
them towards the same target cell; each change is said by STATUSTEXT. No HEARTBEAT for
``link_timeout_wall_s`` = link lost: it closes the link and reconnects, and sends no
command before a fresh HEARTBEAT shows armed + GUIDED again.

Every wall time is the caller's loop pass (monotonic); nothing here reads the clock but
the signing timestamp of a new link.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from autonomy.agent.acks import CommandTracker
from autonomy.agent.config import AgentConfig
from autonomy.agent.counters import AckCounts, ActionCounts, AgentCounters
from autonomy.agent.fence import FenceReader, Item
from autonomy.agent.limits import needed_params
from autonomy.agent.streams import StreamRequests, wanted_intervals
from autonomy.agent.telemetry import Position, Telemetry
from protocol import mavlink as pm
from protocol.mavlink import MavlinkError, mavlink2
from protocol.mavlink.statustext import TextIds, statustext_chunks
from protocol.messages import AgentStatus

log = logging.getLogger("swarm.agent")

#: what the fence reader reads (MISSION_CURRENT's fence id, then the download; PARAM_VALUE
#: FENCE_TOTAL goes to it too)
_FENCE_MSGS = frozenset({"MISSION_CURRENT", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK"})


class Action:
    """Commands to the vehicle over :class:`VehicleLink`'s current connection.

    :meth:`send_guided_target` writes the guided target the way the vehicle's frame takes
    it (module docstring); commands wait for their ACK in :attr:`acks`.
    """

    def __init__(self, link: VehicleLink, cfg: AgentConfig, counts: ActionCounts,
                 acks: AckCounts) -> None:
        self._link = link
        self.cfg = cfg
        self.counts = counts
        self.sysid = link.sysid
        self.sp_latlon: tuple[float, float] = (0.0, 0.0)  # the current target's centre
        self.leg_speed_mps = 0.0  # the current leg's paced speed
        self.speed_sent_mps: float | None = None  # last paced speed sent on this link/resume
        self.last_sp_wall = -math.inf
        self.last_sp_sim = -math.inf
        self.last_hb_sent = -math.inf
        self.acks = CommandTracker(acks, timeout_wall_s=cfg.ack_timeout_wall_s,
                                   retries=cfg.ack_retries)
        self._refusals_said: set[int] = set()
        self._unsent = False  # commanding (re)started and the target not yet sent
        self._send_after_wall = -math.inf  # a refused guided point is sent again from then
        self.alt_offset_m = 0.0  # the reactive separation's climb (autonomy.agent.avoid)
        self._text_ids = TextIds()  # the ids of its chunked STATUSTEXTs

    def send(self, msg: Any) -> bool:
        """Send one message; False without a link (or a peer on it)."""
        conn = self._link.conn
        return conn is not None and conn.send(msg)

    def status_text(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        """Log ``text`` and say it to the vehicle (and its GCS) by STATUSTEXT."""
        level = logging.WARNING if severity <= mavlink2.MAV_SEVERITY_WARNING else logging.INFO
        log.log(level, "agent %d: %s", self._link.uav, text)
        if self._link.conn is None:
            return
        # a text longer than one STATUSTEXT goes out in MAVLink 2's chunks
        for msg in statustext_chunks(severity, f"{self._link.name}: {text}",
                                     self._text_ids.next()):
            if self.send(msg):
                self.counts.statustext += 1

    # ---------------------------------------------------------------- guided target
    def set_target(self, latlon: tuple[float, float], leg_speed_mps: float) -> None:
        """The cell centre to fly to next, and the speed that flies its leg in one step."""
        self.sp_latlon = latlon
        self.leg_speed_mps = leg_speed_mps

    def send_guided_target(self, lat: float, lon: float, wall: float) -> bool:
        """The guided point for this frame: DO_REPOSITION (plane, ACK tracked) or
        SET_POSITION_TARGET_GLOBAL_INT (copter); True if it was written."""
        try:
            if self._link.telemetry.plane:
                msg = pm.do_reposition(self.sysid, pm.AUTOPILOT_COMPONENT, lat, lon,
                                       self.cfg.alt_m + self.alt_offset_m, change_mode=False)
            else:
                msg = pm.position_target_global_int(self.sysid, pm.AUTOPILOT_COMPONENT, lat,
                                                    lon, self.cfg.alt_m + self.alt_offset_m)
        except MavlinkError as exc:
            log.error("bad guided target: %s", exc)
            return False
        ok = self.send(msg)
        if ok and self._link.telemetry.plane:
            self.acks.sent(mavlink2.MAV_CMD_DO_REPOSITION, msg, wall)
        return ok

    def send_setpoint(self, wall: float, now_s: float, *, new: bool = False) -> bool:
        """Send the current target (only while commanding), and its paced speed if that
        changed; True if the setpoint was written."""
        if self._link.conn is None or not self._link.commanding:
            return False
        if not new and self._link.telemetry.plane:
            return False  # a plane's point is ACKed and retried, never streamed
        ok = self.send_guided_target(*self.sp_latlon, wall)
        if ok:
            self._unsent = False
            self.counts.setpoints += 1
            self.last_sp_wall = wall
            self.last_sp_sim = now_s
        if ok and self.cfg.pace_legs and self.speed_sent_mps != self.leg_speed_mps:
            self.send_speed(self.leg_speed_mps, wall)
        return ok

    def set_alt_offset(self, offset_m: float, wall: float, now_s: float) -> None:
        """Fly ``offset_m`` above ``alt_m`` from now: the current target again, higher."""
        self.alt_offset_m = offset_m
        self.send_setpoint(wall, now_s, new=True)

    def maybe_resend(self, wall: float, now_s: float) -> None:
        """Retry the commands whose ACK is overdue; re-send a copter's setpoint at
        ``setpoint_rate_hz`` sim time (capped at ``setpoint_max_rate_wall_hz`` wall, at least
        1 Hz wall): it has no ACK, so a lost one is repaired by the next."""
        if not self._link.commanding:
            return
        for msg in self.acks.due(wall):
            self.send(msg)
        if self._unsent and wall >= self._send_after_wall:
            # commanding (re)started, or the point was refused (e.g. still taking off):
            # the current target now
            self._unsent = not self.send_setpoint(wall, now_s, new=True)
            return
        if self._link.telemetry.plane:
            return
        min_wall = 1.0 / self.cfg.setpoint_max_rate_wall_hz
        due_sim = now_s - self.last_sp_sim >= 1.0 / self.cfg.setpoint_rate_hz
        due_wall = wall - self.last_sp_wall >= 1.0
        if wall - self.last_sp_wall >= min_wall and (due_sim or due_wall):
            self.send_setpoint(wall, now_s)

    def resumed(self) -> None:
        """Commanding (re)started: send the target at once, and its paced speed (a GCS may
        have changed it)."""
        self.last_sp_wall = -math.inf
        self.speed_sent_mps = None
        self.acks.clear()
        self._unsent = True

    # ---------------------------------------------------------------- other commands
    def send_speed(self, speed_mps: float, wall: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED: air speed for a plane, ground speed for a copter."""
        if self._link.conn is None:
            return
        speed_type = 0.0 if self._link.telemetry.plane else 1.0
        msg = pm.command_long(self.sysid, pm.AUTOPILOT_COMPONENT,
                              mavlink2.MAV_CMD_DO_CHANGE_SPEED, speed_type, speed_mps, -1.0)
        if self.send(msg):
            self.speed_sent_mps = speed_mps
            self.counts.speed_commands += 1
            self.acks.sent(mavlink2.MAV_CMD_DO_CHANGE_SPEED, msg, wall)

    def on_command_ack(self, m: Any, wall: float) -> None:
        """An ACK from the autopilot: a refusal is counted and said once per command."""
        if m.get_srcSystem() != self.sysid or m.get_srcComponent() != pm.AUTOPILOT_COMPONENT:
            return
        ok = self.acks.on_ack(int(m.command), int(m.result))
        if ok is not False:
            return
        if m.command == mavlink2.MAV_CMD_DO_CHANGE_SPEED:
            self.counts.speed_refused += 1
        elif m.command == mavlink2.MAV_CMD_DO_REPOSITION:
            # the vehicle may not take a point yet (climbing out): try the same one again
            # after one ACK timeout, not never
            self._unsent = True
            self._send_after_wall = wall + self.cfg.ack_timeout_wall_s
        if m.command not in self._refusals_said:
            self._refusals_said.add(m.command)
            what = {mavlink2.MAV_CMD_DO_CHANGE_SPEED: "paced speed",
                    mavlink2.MAV_CMD_DO_REPOSITION: "guided point"}.get(
                        m.command, f"command {m.command}")
            self.status_text(f"{what} refused (result {m.result})",
                             mavlink2.MAV_SEVERITY_WARNING)

    def heartbeat(self, wall: float) -> None:
        """The companion HEARTBEAT (``MAV_TYPE_ONBOARD_CONTROLLER``) at ``heartbeat_hz``."""
        if self._link.conn is not None and \
                wall - self.last_hb_sent >= 1.0 / self.cfg.heartbeat_hz:
            if self.send(pm.companion_heartbeat()):
                self.counts.heartbeats += 1
            self.last_hb_sent = wall


class VehicleLink:
    """Agent ``uav``'s link to its vehicle ``sysid`` (see the module docstring).

    ``on_position`` gets every position sample of the vehicle, in order of arrival;
    ``on_pause`` is called when commanding stops (a decision in progress is void).
    ``counters`` is the agent's tally: the link counts in its ``link`` group, the action
    in ``action`` and ``acks``, the fence reader in ``fence``.
    """

    def __init__(self, url: str, cfg: AgentConfig, *, uav: int, sysid: int,
                 counters: AgentCounters, on_position: Callable[[Position], None],
                 on_pause: Callable[[], None], signing_key: bytes | None = None,
                 on_params: Callable[[str, dict[str, float]], None] | None = None,
                 on_fence: Callable[[int, list[Item]], None] | None = None) -> None:
        self.url = url
        self.cfg = cfg
        self.uav = uav
        self.sysid = sysid
        self.name = f"agent{uav}"
        self.counts = counters.link
        self.signing_key = signing_key
        self._on_position = on_position
        self._on_pause = on_pause
        self._on_params = on_params
        self._params_asked_wall = -math.inf
        self.conn: pm.MavConnection | None = None
        self._said_waiting = False  # "waiting for the vehicle's HEARTBEAT" said on this link
        self.backoff_s = cfg.reconnect_min_wall_s
        self.next_connect_wall = 0.0
        self.link_up_wall = 0.0
        self.commanding = False
        self.finished = False  # the mission is over: never command again
        self.status = AgentStatus.STARTING
        self.telemetry = Telemetry(sysid, cfg.link_timeout_wall_s)
        self.action = Action(self, cfg, counters.action, counters.acks)
        #: the telemetry it asks for and turns off, one request at a time
        self.streams = StreamRequests(
            wanted_intervals(cfg.position_rate_hz, cfg.quiet_streams), counters.streams,
            timeout_wall_s=cfg.ack_timeout_wall_s, retries=cfg.ack_retries,
            silent_wall_s=cfg.position_silence_wall_s)
        #: the vehicle's geofence, followed when ``on_fence`` is given (a GCS's search area)
        self.fence = None if on_fence is None else FenceReader(
            sysid, self.action.send, on_fence, counters.fence,
            poll_wall_s=cfg.fence_poll_wall_s)

    def fileno(self) -> int | None:
        """The connection's socket for ``select`` (None without one)."""
        if self.conn is None:
            return None
        fd = self.conn.fileno()
        return fd if fd >= 0 else None

    # ---------------------------------------------------------------- connection
    def connect(self, wall: float) -> None:
        """Open the link if it is down and the back-off has passed."""
        if self.conn is not None or wall < self.next_connect_wall:
            return
        link = pm.MavLink(self.sysid, pm.COMPANION_COMPONENT, name=self.name,
                          signing_key=self.signing_key, signing_unix_s=time.time())
        try:
            self.conn = pm.MavConnection(self.url, link)
        except MavlinkError as exc:
            self.counts.connect_failures += 1
            self.next_connect_wall = wall + self.backoff_s
            log.info("vehicle link %s: %s; retry in %.2f s", self.url, exc, self.backoff_s)
            self.backoff_s = min(self.backoff_s * 2.0, self.cfg.reconnect_max_wall_s)
            return
        self.counts.connects += 1
        self._said_waiting = False
        self.link_up_wall = wall
        self.telemetry.link_up(wall)
        log.info("vehicle link %s open", self.url)

    def drop(self, wall: float, why: str) -> None:
        """Close the link (lost) and schedule the reconnect."""
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.close()
        self.conn = None
        self.telemetry.fresh = False
        if self.fence is not None:
            self.fence.link_lost()
        self._set_commanding(False, f"link lost ({why})")
        self.status = AgentStatus.NO_LINK
        self.counts.link_losses += 1
        self.next_connect_wall = wall + self.backoff_s
        self.backoff_s = min(self.backoff_s * 2.0, self.cfg.reconnect_max_wall_s)
        log.warning("agent %d: vehicle link lost (%s); reconnecting", self.uav, why)

    def poll(self, wall: float) -> None:
        """Handle what has arrived, then drop the link if it closed or went silent."""
        if self.conn is None:
            return
        for m in self.conn.recv(0.0):
            self._handle(m, wall)
        if self.conn is not None and self.telemetry.fresh:
            self.streams.check_silence(wall)
            req = self.streams.due(wall)
            if req is not None:
                self.action.send(pm.command_long(
                    self.sysid, pm.AUTOPILOT_COMPONENT, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                    float(req[0]), req[1]))
        if self.fence is not None and self.conn is not None:
            self.fence.tick(wall)
        if self.conn is not None and self.conn.lost:
            self.drop(wall, "socket closed")
        elif self.conn is not None and self.telemetry.timed_out(wall):
            if self.conn.waits_for_peer and not self.telemetry.heard:
                # udpin/serial/tcpin before the vehicle's first HEARTBEAT: waiting, not lost
                if not self._said_waiting:
                    self._said_waiting = True
                    log.info("agent %d: waiting for the vehicle's HEARTBEAT on %s",
                             self.uav, self.url)
                self.status = AgentStatus.NO_LINK
            else:
                self.drop(wall, "no HEARTBEAT")

    def close(self) -> None:
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.close()
            self.conn = None

    # ---------------------------------------------------------------- companion convention
    def finish(self) -> None:
        """The mission is over: stop commanding for good."""
        self.finished = True
        self.commanding = False
        self.status = AgentStatus.DONE

    def _handle(self, m: Any, wall: float) -> None:
        t = m.get_type()
        if t == "HEARTBEAT":
            self._on_heartbeat(m, wall)
        elif t == "GLOBAL_POSITION_INT":
            pos = self.telemetry.on_position(m, wall)
            if pos is not None:
                if self.streams.on_position(pos.time_boot_ms, wall):
                    log.warning("agent %d: the vehicle rebooted (time_boot_ms went back); "
                                "asking for its streams again", self.uav)
                if not self.commanding and self._airborne():
                    self._update_commanding()
                self._on_position(pos)
        elif t == "COMMAND_ACK":
            if m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
                self._on_stream_ack(m)
            else:
                self.action.on_command_ack(m, wall)
        elif t == "PARAM_VALUE":
            self._on_param(m, wall)
            if self.fence is not None:
                self.fence.on_message(m, wall)  # FENCE_TOTAL: a fence was stored
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(m)
        elif t == "STATUSTEXT":
            log.info("vehicle: %s", pm.text_of(m.text))
        elif t in _FENCE_MSGS and self.fence is not None:
            self.fence.on_message(m, wall)

    def _on_heartbeat(self, m: Any, wall: float) -> None:
        tel = self.telemetry
        if not tel.on_heartbeat(m, wall):
            return
        self.backoff_s = self.cfg.reconnect_min_wall_s
        if not tel.fresh:
            tel.fresh = True
            self.status = AgentStatus.WAITING
            self.action.status_text(f"linked to sysid {self.sysid}, waiting: armed+GUIDED")
            self.streams.restart(wall)
            if self.fence is not None:
                self.fence.link_up(wall)
        self._ask_params(wall)
        self._update_commanding()

    def _airborne(self) -> bool:
        """The vehicle is at least ``airborne_alt_m`` above home (its last position)."""
        pos = self.telemetry.pos
        return pos is not None and pos[2] >= self.cfg.airborne_alt_m

    def _update_commanding(self) -> None:
        """Command while a fresh HEARTBEAT says armed and GUIDED, the parameters are read
        and the vehicle is airborne; otherwise say why not."""
        tel = self.telemetry
        if not tel.fresh:
            return
        if tel.armed and tel.guided and tel.params_done and self._airborne():
            self._set_commanding(True, "armed, GUIDED")
        elif tel.armed and tel.guided:
            # reading the vehicle's parameters first, or waiting for its take-off
            self._set_commanding(False, "waiting for the take-off")
            self.status = AgentStatus.WAITING
        else:
            why = "disarmed" if not tel.armed else f"mode {tel.mode_name()}"
            self._set_commanding(False, why)
            # PAUSED: armed but taken out of GUIDED; WAITING: not armed yet
            self.status = AgentStatus.PAUSED if tel.armed else AgentStatus.WAITING

    def _on_stream_ack(self, m: Any) -> None:
        """The vehicle's answer to the interval request in flight (ACKs of other clients'
        requests go to their own links; one addressed to another component is not ours)."""
        if m.get_srcSystem() != self.sysid:
            return
        if getattr(m, "target_component", 0) not in (0, pm.COMPANION_COMPONENT):
            return
        refused = self.streams.on_ack(int(m.result))
        if refused is not None:
            name = mavlink2.mavlink_map[refused[0]].msgname if refused[0] in \
                mavlink2.mavlink_map else str(refused[0])
            what = "stop" if refused[1] < 0 else "stream"
            self.action.status_text(f"{what} {name} refused (result {m.result})",
                                    mavlink2.MAV_SEVERITY_WARNING)

    # ---------------------------------------------------------------- parameters, commands
    def _ask_params(self, wall: float) -> None:
        """PARAM_REQUEST_READ for what is still missing, once a second of wall time; after
        ``params_timeout_wall_s`` without them the agent goes on (said once)."""
        tel = self.telemetry
        if tel.params_done or wall - self._params_asked_wall < 1.0:
            return
        missing = [n for n in needed_params(tel.kind) if n not in tel.params]
        if wall - self.link_up_wall > self.cfg.params_timeout_wall_s:
            tel.params_done = True
            self.counts.params_missing += len(missing)
            self.action.status_text(f"no answer for {','.join(missing)}; going on",
                                    mavlink2.MAV_SEVERITY_WARNING)
            if self._on_params is not None:
                self._on_params(tel.kind, dict(tel.params))
            return
        self._params_asked_wall = wall
        for name in missing:
            self.action.send(mavlink2.MAVLink_param_request_read_message(
                self.sysid, pm.AUTOPILOT_COMPONENT, name.encode("ascii"), -1))

    def _on_param(self, m: Any, wall: float) -> None:
        tel = self.telemetry
        if m.get_srcSystem() != self.sysid or tel.params_done:
            return
        name = pm.text_of(m.param_id)
        if name not in needed_params(tel.kind):
            return
        value = float(m.param_value)
        if not math.isfinite(value):
            self.counts.params_rejected += 1
            log.warning("agent %d: vehicle parameter %s = %r ignored (not finite)", self.uav,
                        name, value)
            return
        tel.params[name] = value
        if all(n in tel.params for n in needed_params(tel.kind)):
            tel.params_done = True
            log.info("agent %d: vehicle parameters %s", self.uav, tel.params)
            if self._on_params is not None:
                self._on_params(tel.kind, dict(tel.params))

    def _on_command(self, m: Any) -> None:
        """A command for the companion computer (routed by the autopilot from a ground
        station): none is implemented yet, so it is ACKed UNSUPPORTED, and counted."""
        if m.target_system != self.sysid or m.target_component != pm.COMPANION_COMPONENT:
            return
        self.counts.gcs_commands += 1
        self.action.send(mavlink2.MAVLink_command_ack_message(
            m.command, mavlink2.MAV_RESULT_UNSUPPORTED, 0, 0, m.get_srcSystem(),
            m.get_srcComponent()))

    def _set_commanding(self, on: bool, why: str) -> None:
        if on == self.commanding or (on and self.finished):
            return
        self.commanding = on
        if on:
            self.status = AgentStatus.SEARCHING
            self.counts.resumes += 1
            self.action.status_text(f"searching ({why})")
            self.action.resumed()
        else:
            self._on_pause()
            self.counts.pauses += 1
            if self.conn is not None:
                fresh_armed = self.telemetry.fresh and self.telemetry.armed
                self.status = AgentStatus.PAUSED if fresh_armed else AgentStatus.WAITING
                self.action.status_text(f"paused, not commanding ({why})",
                                        mavlink2.MAV_SEVERITY_NOTICE)
