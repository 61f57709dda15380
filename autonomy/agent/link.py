"""The agent's one link to its vehicle: telemetry, actions and the companion convention.

:class:`VehicleLink` holds the link's state, shaped like MAVSDK's ``System``: its
:attr:`~VehicleLink.telemetry` (:class:`Telemetry`: HEARTBEAT freshness, mode, armed,
vehicle kind, position, link timeout) and its :attr:`~VehicleLink.action` (:class:`Action`:
the guided setpoint and its re-send pacing, ``MAV_CMD_DO_REPOSITION``, leg pacing by
``MAV_CMD_DO_CHANGE_SPEED`` and its refusals, quieting the unread streams, STATUSTEXT, the
companion HEARTBEAT). The link itself connects (:class:`protocol.mavlink.MavConnection`,
MAVProxy-style URL) and reconnects with exponential back-off (``reconnect_min/max_wall_s``)
and never gives up.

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
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from autonomy.agent.config import AgentConfig
from protocol import mavlink as pm
from protocol.mavlink import MavlinkError, mavlink2
from protocol.messages import AgentStatus

log = logging.getLogger("swarm.agent")

#: telemetry the agent never reads; ``quiet_streams`` turns it off on the companion link
UNREAD_STREAMS = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
)


@dataclass(frozen=True)
class Position:
    """One GLOBAL_POSITION_INT of the vehicle."""

    lat_deg: float
    lon_deg: float
    rel_alt_m: float
    time_boot_ms: int
    wall: float  # receipt (monotonic)


class Telemetry:
    """What the vehicle's own messages say; fed by :class:`VehicleLink`."""

    def __init__(self, sysid: int, link_timeout_wall_s: float) -> None:
        self.sysid = sysid
        self.link_timeout_wall_s = link_timeout_wall_s
        self.last_hb_wall = 0.0
        self.fresh = False  # a HEARTBEAT since the current link came up
        self.armed = False
        self.mode = 0
        self.kind = "plane"
        self.pos: tuple[float, float, float] | None = None  # lat, lon, rel alt
        self.pos_wall = 0.0

    @property
    def guided_mode(self) -> int:
        """GUIDED's custom_mode for this vehicle kind."""
        return pm.mode_number("GUIDED", self.kind)

    @property
    def guided(self) -> bool:
        return self.mode == self.guided_mode

    def mode_name(self) -> str:
        return pm.mode_name(self.mode, self.kind)

    def link_up(self, wall: float) -> None:
        self.last_hb_wall = wall
        self.fresh = False

    def timed_out(self, wall: float) -> bool:
        return wall - self.last_hb_wall > self.link_timeout_wall_s

    def on_heartbeat(self, m: Any, wall: float) -> bool:
        """The autopilot's HEARTBEAT (True), or someone else's (False: ignored)."""
        if m.get_srcComponent() != pm.AUTOPILOT_COMPONENT or \
                m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return False
        if m.get_srcSystem() != self.sysid:
            return False
        self.last_hb_wall = wall
        self.kind = pm.vehicle_kind(m.type)
        self.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = int(m.custom_mode)
        return True

    def on_position(self, m: Any, wall: float) -> Position | None:
        if m.get_srcSystem() != self.sysid:
            return None
        lat, lon = m.lat / 1e7, m.lon / 1e7
        self.pos = (lat, lon, m.relative_alt / 1000.0)
        self.pos_wall = wall
        return Position(lat, lon, self.pos[2], int(m.time_boot_ms), wall)


class Action:
    """Commands to the vehicle over :class:`VehicleLink`'s current connection.

    :meth:`send_guided_target` is how the guided target is written: a vehicle variant
    (a plane taking its target from DO_REPOSITION) specialises it there.
    """

    def __init__(self, link: VehicleLink, cfg: AgentConfig, counters: Counter[str]) -> None:
        self._link = link
        self.cfg = cfg
        self.c = counters
        self.sysid = link.sysid
        self.sp_latlon: tuple[float, float] = (0.0, 0.0)  # the current target's centre
        self.leg_speed_mps = 0.0  # the current leg's paced speed
        self.speed_sent_mps: float | None = None  # last paced speed sent on this link/resume
        self.last_sp_wall = -math.inf
        self.last_sp_sim = -math.inf
        self.last_hb_sent = -math.inf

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
        msg = mavlink2.MAVLink_statustext_message(
            severity, f"{self._link.name}: {text}"[:50].encode("ascii", "replace"), 0, 0)
        if self.send(msg):
            self.c["statustext"] += 1

    # ---------------------------------------------------------------- guided target
    def set_target(self, latlon: tuple[float, float], leg_speed_mps: float) -> None:
        """The cell centre to fly to next, and the speed that flies its leg in one step."""
        self.sp_latlon = latlon
        self.leg_speed_mps = leg_speed_mps

    def send_guided_target(self, lat: float, lon: float, *, new: bool) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT (plus DO_REPOSITION on a ``new`` target with
        ``use_reposition``); True if the setpoint was written."""
        try:
            msg = pm.position_target_global_int(self.sysid, pm.AUTOPILOT_COMPONENT, lat, lon,
                                                self.cfg.alt_m)
        except MavlinkError as exc:
            log.error("bad setpoint: %s", exc)
            return False
        ok = self.send(msg)
        if new and ok and self.cfg.use_reposition:
            with contextlib.suppress(MavlinkError):
                self.send(pm.do_reposition(self.sysid, pm.AUTOPILOT_COMPONENT, lat, lon,
                                           self.cfg.alt_m))
        return ok

    def send_setpoint(self, wall: float, now_s: float, *, new: bool = False) -> bool:
        """Send the current target (only while commanding), and its paced speed if that
        changed; True if the setpoint was written."""
        if self._link.conn is None or not self._link.commanding:
            return False
        ok = self.send_guided_target(*self.sp_latlon, new=new)
        if ok:
            self.c["setpoints"] += 1
            self.last_sp_wall = wall
            self.last_sp_sim = now_s
        if ok and self.cfg.pace_legs and self.speed_sent_mps != self.leg_speed_mps:
            self.send_speed(self.leg_speed_mps)
        return ok

    def maybe_resend(self, wall: float, now_s: float) -> None:
        """Re-send the setpoint at ``setpoint_rate_hz`` sim time (capped at
        ``setpoint_max_rate_wall_hz`` wall, at least 1 Hz wall) so GUID_TIMEOUT stays quiet."""
        if not self._link.commanding:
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

    # ---------------------------------------------------------------- other commands
    def send_speed(self, speed_mps: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED: air speed for a plane, ground speed for a copter."""
        if self._link.conn is None:
            return
        speed_type = 0.0 if self._link.telemetry.kind == "plane" else 1.0
        msg = pm.command_long(self.sysid, pm.AUTOPILOT_COMPONENT,
                              mavlink2.MAV_CMD_DO_CHANGE_SPEED, speed_type, speed_mps, -1.0)
        if self.send(msg):
            self.speed_sent_mps = speed_mps
            self.c["speed_commands"] += 1

    def on_command_ack(self, m: Any) -> None:
        """A refused paced speed is counted (``speed_refused``) and said once."""
        if m.get_srcSystem() == self.sysid and \
                m.command == mavlink2.MAV_CMD_DO_CHANGE_SPEED and \
                m.result != mavlink2.MAV_RESULT_ACCEPTED:
            self.c["speed_refused"] += 1
            if self.c["speed_refused"] == 1:
                self.status_text(f"paced speed refused (result {m.result}); "
                                 "flying the vehicle's own speed", mavlink2.MAV_SEVERITY_WARNING)

    def quiet_streams(self) -> None:
        """Stop the streams the agent does not read on this link: less to encode, send and
        parse (a companion link is often a slow serial line; here it is CPU on 2 cores)."""
        if self._link.conn is None:
            return
        for mid in UNREAD_STREAMS:
            msg = pm.command_long(self.sysid, pm.AUTOPILOT_COMPONENT,
                                  mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1.0)
            if self.send(msg):
                self.c["streams_quieted"] += 1

    def heartbeat(self, wall: float) -> None:
        """The companion HEARTBEAT (``MAV_TYPE_ONBOARD_CONTROLLER``) at ``heartbeat_hz``."""
        if self._link.conn is not None and \
                wall - self.last_hb_sent >= 1.0 / self.cfg.heartbeat_hz:
            if self.send(pm.companion_heartbeat()):
                self.c["heartbeats"] += 1
            self.last_hb_sent = wall


class VehicleLink:
    """Agent ``uav``'s link to its vehicle ``sysid`` (see the module docstring).

    ``on_position`` gets every position sample of the vehicle, in order of arrival;
    ``on_pause`` is called when commanding stops (a decision in progress is void).
    ``counters`` is the agent's tally (``connects``, ``setpoints``, ...).
    """

    def __init__(self, url: str, cfg: AgentConfig, *, uav: int, sysid: int,
                 counters: Counter[str], on_position: Callable[[Position], None],
                 on_pause: Callable[[], None], signing_key: bytes | None = None) -> None:
        self.url = url
        self.cfg = cfg
        self.uav = uav
        self.sysid = sysid
        self.name = f"agent{uav}"
        self.c = counters
        self.signing_key = signing_key
        self._on_position = on_position
        self._on_pause = on_pause
        self.conn: pm.MavConnection | None = None
        self.backoff_s = cfg.reconnect_min_wall_s
        self.next_connect_wall = 0.0
        self.link_up_wall = 0.0
        self.commanding = False
        self.finished = False  # the mission is over: never command again
        self.status = AgentStatus.STARTING
        self.telemetry = Telemetry(sysid, cfg.link_timeout_wall_s)
        self.action = Action(self, cfg, counters)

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
            self.c["connect_failures"] += 1
            self.next_connect_wall = wall + self.backoff_s
            log.info("vehicle link %s: %s; retry in %.2f s", self.url, exc, self.backoff_s)
            self.backoff_s = min(self.backoff_s * 2.0, self.cfg.reconnect_max_wall_s)
            return
        self.c["connects"] += 1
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
        self._set_commanding(False, f"link lost ({why})")
        self.status = AgentStatus.NO_LINK
        self.c["link_losses"] += 1
        self.next_connect_wall = wall + self.backoff_s
        self.backoff_s = min(self.backoff_s * 2.0, self.cfg.reconnect_max_wall_s)
        log.warning("agent %d: vehicle link lost (%s); reconnecting", self.uav, why)

    def poll(self, wall: float) -> None:
        """Handle what has arrived, then drop the link if it closed or went silent."""
        if self.conn is None:
            return
        for m in self.conn.recv(0.0):
            self._handle(m, wall)
        if self.conn is not None and not self.conn.connected:
            self.drop(wall, "socket closed")
        elif self.conn is not None and self.telemetry.timed_out(wall):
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
                self._on_position(pos)
        elif t == "COMMAND_ACK":
            self.action.on_command_ack(m)
        elif t == "STATUSTEXT":
            log.info("vehicle: %s", pm.text_of(m.text))

    def _on_heartbeat(self, m: Any, wall: float) -> None:
        tel = self.telemetry
        if not tel.on_heartbeat(m, wall):
            return
        self.backoff_s = self.cfg.reconnect_min_wall_s
        if not tel.fresh:
            tel.fresh = True
            self.status = AgentStatus.WAITING
            self.action.status_text(f"linked to sysid {self.sysid}; waiting for armed+GUIDED")
            if self.cfg.quiet_streams:
                self.action.quiet_streams()
        if tel.armed and tel.guided:
            self._set_commanding(True, "armed, GUIDED")
        else:
            why = "disarmed" if not tel.armed else f"mode {tel.mode_name()}"
            self._set_commanding(False, why)
            # PAUSED: armed but taken out of GUIDED; WAITING: not armed yet
            self.status = AgentStatus.PAUSED if tel.armed else AgentStatus.WAITING

    def _set_commanding(self, on: bool, why: str) -> None:
        if on == self.commanding or (on and self.finished):
            return
        self.commanding = on
        if on:
            self.status = AgentStatus.SEARCHING
            self.c["resumes"] += 1
            self.action.status_text(f"searching ({why})")
            self.action.resumed()
        else:
            self._on_pause()
            self.c["pauses"] += 1
            if self.conn is not None:
                fresh_armed = self.telemetry.fresh and self.telemetry.armed
                self.status = AgentStatus.PAUSED if fresh_armed else AgentStatus.WAITING
                self.action.status_text(f"paused, not commanding ({why})",
                                        mavlink2.MAV_SEVERITY_NOTICE)
