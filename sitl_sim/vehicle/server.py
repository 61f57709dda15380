"""A lightweight MAVLink 2 vehicle simulator that ground stations accept as ArduPilot.

One :class:`Vehicle` is one simulated autopilot (``swarm vehicle --instance I``):

* **Ports** (ArduPilot SITL multi-instance layout): sysid ``I+1``; MAVLink on TCP
  ``base+10*I`` (SERIAL0) and TCP ``base+2+10*I`` (SERIAL1, the companion computer), each
  serving any number of simultaneous clients, plus an optional UDP stream to a ground
  station (default ``127.0.0.1:14550``) that also takes the GCS's replies. ``base_port=0``
  binds free ports (tests); :attr:`Vehicle.ports` tells which.
* **Time** is read only from the :class:`~protocol.clock.Clock` passed in: physics, telemetry
  rates, timeouts, ``time_boot_ms`` and SYSTEM_TIME are all simulated time. The only wall
  time used is the selector timeout, a >= 1 Hz *wall* HEARTBEAT keep-alive (so a client does
  not drop the link while a lockstep hold freezes sim time), the guided failsafe's wall
  minimum, and the MAVLink 2 signing timestamp (injected ``wall_unix``).
* **Flight**: fixed-wing (constant airspeed, turn rate ``g tan(bank)/V``) or copter (speed/
  acceleration limited point mass). Modes GUIDED, LOITER, RTL (+ TAKEOFF/MANUAL/CIRCLE on
  Plane, STABILIZE/LAND/BRAKE on Copter). A plane in GUIDED (and RTL) flies *to* its target
  like ArduPlane (waypoint navigation: it turns onto the bearing of the point, flying
  straight on first while the point is inside its turn circle), counts it reached within
  ``WP_RADIUS`` or once past the finish line through the point (ArduPlane's
  ``verify_nav_wp`` rule), then circles it at ``WP_LOITER_RAD``. A companion that sends the
  next point on reaching this one therefore flies the plane through the points.
* **Decision point**: "reached" is ``wp_radius_m`` (plane ``WP_RADIUS``, copter
  ``WPNAV_RADIUS``); ``swarm vehicle --decision-radius-m`` sets it to the agents' acceptance
  radius. :class:`VehiclePose` ``reached`` flags the physics step that reached it.
* **Geodesy**: north/east metres on the exact WGS-84 tangent plane of
  :class:`protocol.geodesy.AreaFrame` at ``frame_origin`` (the area's SW corner: the world's
  and the agents' plane) or at home; see :class:`LocalFrame`.
* **Failsafe**: in GUIDED, if companion setpoints (SET_POSITION_TARGET_GLOBAL_INT) were
  flowing and stop for longer than ``GUID_TIMEOUT`` (sim seconds, as on ArduPilot) *and*
  for at least ``guided_timeout_min_wall_s`` of wall time (default 1.5 s: at speedup 100 the
  10 s GUID_TIMEOUT is 0.1 s of wall time, shorter than a CPU stall on a loaded machine),
  it switches to LOITER with a STATUSTEXT. A sim-time timeout still waiting for its wall
  minimum is counted in ``failsafes_deferred``. A one-shot DO_REPOSITION (a GCS "fly here")
  does not arm that timer.
* **Lockstep**: with ``lockstep=True``, on reaching its guided target the vehicle calls
  ``clock.hold("vehicle<sysid>")`` (on a ClockFollower: the whole swarm's clock) and
  releases when the next accepted (different) setpoint arrives; the clock bounds the
  wait, and a hold that timed out is reported by STATUSTEXT and counted. At the hold it
  sends GLOBAL_POSITION_INT on every link at once (sim time, and so the streams, stop).
  The wall-clock HEARTBEAT keeps links alive while held.
* **Pose hook**: ``pose_hook(VehiclePose)`` is called after every physics step with the true
  pose (``swarm vehicle --clock zenoh`` publishes it as VehicleTruth; this module knows
  nothing of Zenoh).

Physics advances in fixed sim-time steps (``physics_dt_s``) from the socket loop; sockets are
event-driven (:mod:`selectors`); messages are built once per loop pass and encoded per link.
Streams are due on one grid of sim time (multiples of each interval), so what is due
together leaves in one pass and one send per link.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from protocol import mavlink as pm
from protocol.clock import Clock
from protocol.config import ConfigError, doc
from protocol.errors import GeodesyError
from protocol.geodesy import AreaFrame
from protocol.mavlink import mavlink2
from sitl_sim.errors import SimError
from sitl_sim.vehicle.params import FLOAT, INT16, Param, ParamTable

log = logging.getLogger(__name__)

G_MPS2 = 9.80665
#: the local-linear lat/lon step is re-anchored (exactly) when the vehicle is this far from
#: its anchor; the second-order error it neglects is < 5 mm at this distance (measured: 4.6
#: mm worst on a 40 km track), half of MAVLink's lat/lon resolution (1e-7 deg, ~1.1 cm).
#: (50 m gave 0.3 mm at 4x the re-anchors, ~5 % of a core per vehicle at speedup 100.)
GEO_ANCHOR_M = 200.0

# ArduPlane/ArduCopter flight_sw_version 4.5.7 official
FW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | mavlink2.FIRMWARE_VERSION_TYPE_OFFICIAL
CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
MAX_RATE_HZ = 50.0  # per stream, sim time; faster requests are clamped
MAX_OUTBUF_BYTES = 256 * 1024  # a client that does not read loses messages beyond this
FORCE_ARM_MAGIC = 21196


class VehicleError(SimError):
    """The vehicle simulator cannot start (ports, configuration, signing key)."""


def _cfg(default: Any, meaning: str, unit: str = "", **kw: Any) -> Any:
    return field(default=default, metadata=doc(meaning, unit, **kw))


@dataclass(frozen=True)
class VehicleConfig:
    """Configuration of one simulated vehicle (``swarm vehicle``; ``--set name=value``)."""

    instance: int = _cfg(0, "SITL instance number I (sysid I+1, ports base+10*I)", lo=0, hi=250)
    frame: str = _cfg("plane", "vehicle type", choices=("plane", "copter"))
    home: tuple[float, float, float, float] = _cfg(
        (-35.363262, 149.165237, 584.0, 353.0),
        "home lat, lon, AMSL altitude, heading (ArduPilot SITL's default CMAC field)",
        "deg,deg,m,deg",
    )
    base_port: int = _cfg(5760, "TCP port of instance 0's SERIAL0; 0 picks free ports", lo=0,
                          hi=65000)
    bind_host: str = _cfg("127.0.0.1", "address the TCP ports listen on")
    gcs_udp: str = _cfg("127.0.0.1:14550", "HOST:PORT to stream to over UDP; '' disables")
    speedup: float = _cfg(1.0, "sim time / wall time (swarm vehicle's ScaledClock)", lo=0.01,
                          hi=10000)
    airspeed_mps: float = _cfg(40.0, "plane cruise airspeed (AIRSPEED_CRUISE)", "m/s", lo=5,
                               hi=100)
    max_bank_deg: float = _cfg(45.0, "plane bank limit (ROLL_LIMIT_DEG)", "deg", lo=5, hi=80)
    loiter_radius_m: float = _cfg(250.0, "plane loiter radius (WP_LOITER_RAD)", "m", lo=10,
                                  hi=5000)
    climb_rate_mps: float = _cfg(5.0, "max climb rate", "m/s", lo=0.1, hi=50)
    sink_rate_mps: float = _cfg(4.0, "max sink rate", "m/s", lo=0.1, hi=50)
    copter_speed_mps: float = _cfg(10.0, "copter max horizontal speed (WPNAV_SPEED)", "m/s",
                                   lo=0.5, hi=50)
    copter_accel_mps2: float = _cfg(3.0, "copter max horizontal acceleration", "m/s^2", lo=0.1,
                                    hi=20)
    copter_climb_mps: float = _cfg(2.5, "copter max climb rate", "m/s", lo=0.1, hi=20)
    copter_descent_mps: float = _cfg(1.5, "copter max descent rate", "m/s", lo=0.1, hi=20)
    takeoff_alt_m: float = _cfg(50.0, "takeoff altitude when NAV_TAKEOFF gives none (TKOFF_ALT)",
                                "m", lo=1, hi=2000)
    rtl_alt_m: float = _cfg(100.0, "RTL altitude above home (RTL_ALTITUDE)", "m", lo=5, hi=2000)
    guided_timeout_s: float = _cfg(10.0, "companion setpoint timeout in GUIDED, 0 off "
                                   "(GUID_TIMEOUT)", "s (sim)", lo=0, hi=3600)
    gps_warmup_s: float = _cfg(2.0, "time after boot before GPS fix and home (arming refused "
                               "until then)", "s (sim)", lo=0, hi=600)
    fence_radius_m: float = _cfg(30000.0, "setpoints farther from home are refused "
                                 "(FENCE_RADIUS)", "m", lo=10, hi=500000)
    fence_alt_min_m: float = _cfg(0.0, "lowest accepted setpoint altitude above home", "m",
                                  lo=-100, hi=10000)
    fence_alt_max_m: float = _cfg(2000.0, "highest accepted setpoint altitude above home "
                                  "(FENCE_ALT_MAX)", "m", lo=1, hi=20000)
    area: tuple[float, float, float, float] = _cfg(
        (0.0, 0.0, 0.0, 0.0),
        "optional allowed area: SW corner lat, lon, east size, north size (0 size: off)",
        "deg,deg,m,m",
    )
    wp_radius_m: float = _cfg(5.0, "guided target counts as reached (the decision point: "
                              "lockstep holds here) within this horizontal distance; plane "
                              "WP_RADIUS, copter WPNAV_RADIUS", "m", lo=0.1, hi=5000)
    frame_origin: tuple[float, float, float] = _cfg(
        (0.0, 0.0, 0.0),
        "origin lat, lon, alt of the tangent plane the vehicle navigates on: the search "
        "area's SW corner (then vehicle, world and agents share one plane); 0,0,0 = home",
        "deg,deg,m",
    )
    guided_timeout_min_wall_s: float = _cfg(
        1.5, "the GUIDED failsafe also needs this much wall time without a setpoint, so a "
        "CPU stall at high speedup does not trip it (GUID_TIMEOUT stays sim time)",
        "s (wall)", lo=0, hi=3600)
    physics_dt_s: float = _cfg(0.1, "physics integration step", "s (sim)", lo=0.001, hi=1.0)
    rate_position_hz: float = _cfg(4.0, "default GLOBAL_POSITION_INT rate", "Hz (sim)", lo=0,
                                   hi=MAX_RATE_HZ)
    rate_attitude_hz: float = _cfg(4.0, "default ATTITUDE rate", "Hz (sim)", lo=0, hi=MAX_RATE_HZ)
    rate_vfr_hud_hz: float = _cfg(2.0, "default VFR_HUD rate", "Hz (sim)", lo=0, hi=MAX_RATE_HZ)
    rate_status_hz: float = _cfg(1.0, "default SYS_STATUS, GPS_RAW_INT, EXTENDED_SYS_STATE "
                                 "rate", "Hz (sim)", lo=0, hi=MAX_RATE_HZ)
    rate_system_time_hz: float = _cfg(1.0, "default SYSTEM_TIME rate", "Hz (sim)", lo=0,
                                      hi=MAX_RATE_HZ)
    rate_home_hz: float = _cfg(0.2, "default HOME_POSITION rate (once home is set)", "Hz (sim)",
                               lo=0, hi=MAX_RATE_HZ)
    lockstep: bool = _cfg(False, "hold the clock at each reached guided target until the "
                          "next setpoint (bounded by the clock)")
    signing_key_file: str = _cfg("", "MAVLink 2 signing key file (raw/hex/passphrase); '' off")
    epoch_unix_s: float = _cfg(0.0, "UNIX time of sim time 0 for SYSTEM_TIME; 0 = now at start",
                               "s", lo=0)

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def origin(self) -> tuple[float, float, float] | None:
        """The tangent-plane origin, or None for home (``frame_origin`` all zero)."""
        o = tuple(float(v) for v in self.frame_origin)
        return None if o == (0.0, 0.0, 0.0) else (o[0], o[1], o[2])

    def check(self) -> None:
        lat, lon, _alt, hdg = self.home
        if not (-85 <= lat <= 85 and -180 <= lon <= 180 and 0 <= hdg <= 360):
            raise ConfigError(f"home: {self.home} is not a valid lat, lon, alt, heading")
        if self.origin is not None:
            olat, olon, oalt = self.origin
            if not (-85 <= olat <= 85 and -180 <= olon <= 180 and -1000 <= oalt <= 100000):
                raise ConfigError(f"frame_origin: {self.frame_origin} is not a valid lat, lon, "
                                  "alt")
        r_min = self.airspeed_mps**2 / (G_MPS2 * math.tan(math.radians(self.max_bank_deg)))
        if self.frame == "plane" and self.loiter_radius_m < r_min:
            raise ConfigError(
                f"loiter_radius_m: {self.loiter_radius_m} m is tighter than the plane can "
                f"turn at {self.airspeed_mps} m/s and {self.max_bank_deg} deg bank "
                f"({r_min:.0f} m)"
            )
        if self.gcs_udp:
            host, _, port = self.gcs_udp.rpartition(":")
            if not host or not port.isdigit():
                raise ConfigError(f"gcs_udp: {self.gcs_udp!r} is not HOST:PORT")
        if self.base_port and self.base_port + 10 * self.instance + 2 > 65535:
            raise ConfigError("base_port: ports of this instance exceed 65535")


class VehiclePose(NamedTuple):
    """True vehicle state after a physics step (for the world process)."""

    sysid: int
    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL
    rel_alt_m: float  # above home
    north_m: float  # from home
    east_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    yaw_rad: float  # clockwise from north
    roll_rad: float
    pitch_rad: float
    armed: bool
    airborne: bool
    mode: str
    clock_s: float = 0.0  # the clock's own time (the swarm's shared time line)
    custom_mode: int = 0  # HEARTBEAT custom_mode
    reached: bool = False  # this step reached the guided target (a decision point)


class LocalFrame:
    """The vehicle's horizontal frame: north/east metres from home on an exact tangent plane.

    The plane is :class:`protocol.geodesy.AreaFrame`'s (WGS-84, exact ECEF -> ENU) at
    ``origin`` = ``(lat, lon, alt)``: the search area's south-west corner when the swarm
    passes it (``VehicleConfig.frame_origin``), so the vehicle, the world and the agents
    place cell centres on one plane and agree on distances to well under a centimetre;
    home otherwise. ``to_ne`` (setpoints: rare) is exact. ``to_latlon`` (telemetry and truth,
    up to thousands a second at speedup 100) is exact at an anchor point, re-anchored
    whenever the vehicle is more than :data:`GEO_ANCHOR_M` from it, and first order around
    it (Jacobian from two exact 1 m offsets): < 1 mm off the exact inverse within 50 m
    (``tests/sitl_sim/test_vehicle.py`` checks it), for ~1 % of the exact cost.
    """

    def __init__(self, home_lat: float, home_lon: float, home_alt_m: float,
                 origin: tuple[float, float, float] | None = None) -> None:
        try:
            o = origin if origin is not None else (home_lat, home_lon, home_alt_m)
            self.frame = AreaFrame(float(o[0]), float(o[1]), float(o[2]), 1.0, (1, 1))
            hn, he, _ = self.frame.latlon_to_ned(home_lat, home_lon)
        except GeodesyError as exc:
            raise VehicleError(f"geodetic frame: {exc}") from None
        self.home_ne = (float(hn), float(he))  # home in the frame
        self._ne_cache: dict[tuple[float, float], tuple[float, float]] = {}
        self._anchor: tuple[float, float, float, float, float, float, float, float] | None = None
        self.reanchors = 0

    def to_ne(self, lat: float, lon: float) -> tuple[float, float]:
        """Lat/lon (deg) -> north/east metres from home (exact; the last few are cached, as
        a companion re-sends the same setpoint many times a second at high speedup)."""
        key = (lat, lon)
        hit = self._ne_cache.get(key)
        if hit is None:
            n, e, _ = self.frame.latlon_to_ned(lat, lon)
            hit = (float(n) - self.home_ne[0], float(e) - self.home_ne[1])
            if len(self._ne_cache) >= 64:
                self._ne_cache.clear()
            self._ne_cache[key] = hit
        return hit

    def exact_latlon(self, n_m: float, e_m: float) -> tuple[float, float]:
        """North/east metres from home -> lat/lon (deg), exact (the slow path)."""
        lat, lon, _ = self.frame.ned_to_latlon(n_m + self.home_ne[0], e_m + self.home_ne[1])
        return float(lat), float(lon)

    def to_latlon(self, n_m: float, e_m: float) -> tuple[float, float]:
        """North/east metres from home -> lat/lon (deg), < 1 mm from :meth:`exact_latlon`."""
        a = self._anchor
        if a is None or abs(n_m - a[0]) > GEO_ANCHOR_M or abs(e_m - a[1]) > GEO_ANCHOR_M:
            a = self._reanchor(n_m, e_m)
        dn, de = n_m - a[0], e_m - a[1]
        lat = a[2] + a[4] * dn + a[5] * de
        lon = a[3] + a[6] * dn + a[7] * de
        return lat, (lon + 180.0) % 360.0 - 180.0

    def _reanchor(self, n_m: float, e_m: float) -> tuple[float, ...]:
        import numpy as np

        hn, he = self.home_ne
        lat, lon, _ = self.frame.ned_to_latlon(np.array([n_m, n_m + 1.0, n_m]) + hn,
                                               np.array([e_m, e_m, e_m + 1.0]) + he)
        la, lo = (float(v) for v in lat), (float(v) for v in lon)
        lat0, lat_n, lat_e = la
        lon0, lon_n, lon_e = lo

        def dlon(x: float) -> float:
            return (x - lon0 + 180.0) % 360.0 - 180.0

        self._anchor = (n_m, e_m, lat0, lon0, lat_n - lat0, lat_e - lat0, dlon(lon_n),
                        dlon(lon_e))
        self.reanchors += 1
        return self._anchor


# message ids of the streams
_HB = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
_SYS_STATUS = mavlink2.MAVLINK_MSG_ID_SYS_STATUS
_SYSTEM_TIME = mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME
_GPS_RAW = mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT
_ATTITUDE = mavlink2.MAVLINK_MSG_ID_ATTITUDE
_GPI = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_VFR = mavlink2.MAVLINK_MSG_ID_VFR_HUD
_HOME = mavlink2.MAVLINK_MSG_ID_HOME_POSITION
_ESS = mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
_AV = mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION

#: REQUEST_DATA_STREAM stream id -> message ids (ArduPilot's grouping, for what we send)
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: (_SYS_STATUS, _GPS_RAW, _ESS),
    mavlink2.MAV_DATA_STREAM_POSITION: (_GPI,),
    mavlink2.MAV_DATA_STREAM_EXTRA1: (_ATTITUDE,),
    mavlink2.MAV_DATA_STREAM_EXTRA2: (_VFR,),
    mavlink2.MAV_DATA_STREAM_EXTRA3: (_SYSTEM_TIME,),
}
#: target sources a plane flies to before it loiters (the others it circles at once)
_FLY_TO = ("setpoint", "reposition", "rtl")
STREAMED = (_SYS_STATUS, _GPS_RAW, _ESS, _GPI, _ATTITUDE, _VFR, _SYSTEM_TIME, _HOME)
REQUESTABLE = (_HB, *STREAMED, _AV)


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class _Link:
    """One MAVLink peer: a TCP client or the UDP GCS stream, with its own rates."""

    __slots__ = ("link", "sock", "addr", "outq", "queued", "interval", "next_due", "name",
                 "dropped", "writing", "udp")

    def __init__(self, link: pm.MavLink, sock: socket.socket, addr: Any, name: str,
                 interval: dict[int, float], udp: bool = False) -> None:
        self.link = link
        self.sock = sock
        self.addr = addr
        self.name = name
        self.outq: list[bytes] = []
        self.queued = 0
        self.interval = dict(interval)  # msgid -> sim seconds (0 = off)
        self.next_due: dict[int, float] = {}
        self.dropped = 0
        self.writing = False
        self.udp = udp


class Vehicle:
    """One simulated ArduPilot vehicle serving MAVLink on real sockets.

    ``start()`` runs it in a thread (tests); ``run(stop)`` runs it in the caller's thread
    (the CLI). ``stop()`` ends it and closes its sockets.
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
        self._wall = wall
        self.sysid = cfg.sysid
        self.compid = pm.AUTOPILOT_COMPONENT
        self.kind = cfg.frame
        self.modes = pm.mode_table(self.kind)
        self._signing_key: bytes | None = None
        if cfg.signing_key_file:
            try:
                self._signing_key = pm.load_signing_key(cfg.signing_key_file)
            except pm.MavlinkError as exc:
                raise VehicleError(str(exc)) from None
        self._wall_unix = wall_unix
        self.epoch_unix_s = cfg.epoch_unix_s or float(int(wall_unix()))
        self.params = self._make_params()

        lat0, lon0, alt0, hdg0 = cfg.home
        self.home_lat, self.home_lon, self.home_alt_m = float(lat0), float(lon0), float(alt0)
        self.geo = LocalFrame(self.home_lat, self.home_lon, self.home_alt_m, cfg.origin)
        self._ll_key: tuple[float, float] | None = None
        self._ll = (self.home_lat, self.home_lon)

        # --- state (NED metres from home; altitude above home)
        self.n_m = 0.0
        self.e_m = 0.0
        self.alt_rel_m = 0.0
        self.vn = self.ve = self.vz_up = 0.0
        self.yaw = math.radians(hdg0)
        self.roll = self.pitch = 0.0
        self.yaw_rate = 0.0
        self.armed = False
        self.airborne = False
        self.phase = "ground"  # ground | takeoff | air | landing
        self.mode = self.modes["MANUAL" if self.kind == "plane" else "STABILIZE"]
        self.home_set = False
        self.gps_ok = False
        self.takeoff_alt_m = 0.0
        # navigation target (NED + alt above home) and where it came from
        self.target: tuple[float, float, float] | None = None
        self.target_source = ""  # setpoint | reposition | takeoff | loiter | rtl
        self.target_reached = False
        self._leg_from = (0.0, 0.0)  # where the plane was when the target was set
        self._reached_now = False  # the current physics step reached the target
        self.last_setpoint_s = -1.0
        self._last_setpoint_wall = -math.inf
        self.failsafes_deferred = 0  # sim timeouts not acted on (yet) for lack of wall time
        self._fs_deferred = False
        # counters (tests and benchmarks read them)
        self.setpoints_accepted = 0
        self.setpoints_refused = 0
        self.commands_handled = 0
        self.failsafes = 0
        self.lockstep_holds = 0
        self.lockstep_timeouts = 0
        self.messages_in = 0
        self.physics_steps = 0
        self._holding = False
        self._holder = f"vehicle{self.sysid}"
        self._text_last: dict[str, float] = {}

        # --- sockets
        self._sel = selectors.DefaultSelector()
        self._links: list[_Link] = []
        self._listeners: list[socket.socket] = []
        self._udp: _Link | None = None
        self.ports: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self._t_boot = self.clock.now_s()
        self._t_phys = self._t_boot
        self._last_hb_wall = 0.0
        self._cache_hb_t = 0.0  # next sim-time HEARTBEAT slot
        self._rx_errors_closed = 0
        self._cache: dict[int, Any] = {}
        self._open_sockets()

    # ------------------------------------------------------------------ set-up
    def _make_params(self) -> ParamTable:
        c = self.cfg
        ps = [
            Param("SYSID_THISMAV", c.sysid, INT16, 1, 255, "MAVLink system id", reboot=True),
            Param("SYSID_MYGCS", 255, INT16, 1, 255, "ground station sysid"),
            Param("GUID_TIMEOUT", c.guided_timeout_s, FLOAT, 0, 3600,
                  "companion setpoint timeout in GUIDED (s, 0 off)"),
            Param("FENCE_RADIUS", c.fence_radius_m, FLOAT, 10, 500000, "setpoint radius (m)"),
            Param("FENCE_ALT_MAX", c.fence_alt_max_m, FLOAT, 1, 20000, "setpoint max alt (m)"),
            Param("RTL_ALTITUDE", c.rtl_alt_m, FLOAT, 5, 2000, "RTL altitude (m)"),
            Param("TKOFF_ALT", c.takeoff_alt_m, FLOAT, 1, 2000, "default takeoff alt (m)"),
            Param("ARMING_CHECK", 1, INT16, 0, 1, "pre-arm checks on"),
        ]
        if self.kind == "plane":
            ps += [
                Param("AIRSPEED_CRUISE", c.airspeed_mps, FLOAT, 5, 100, "cruise airspeed (m/s)"),
                Param("ROLL_LIMIT_DEG", c.max_bank_deg, FLOAT, 5, 80, "bank limit (deg)"),
                Param("WP_LOITER_RAD", c.loiter_radius_m, FLOAT, 10, 5000, "loiter radius (m)"),
                Param("WP_RADIUS", c.wp_radius_m, FLOAT, 0.1, 5000, "waypoint radius (m)"),
            ]
        else:
            ps += [
                Param("WPNAV_SPEED", c.copter_speed_mps * 100, FLOAT, 50, 5000,
                      "horizontal speed (cm/s)"),
                Param("WPNAV_ACCEL", c.copter_accel_mps2 * 100, FLOAT, 10, 2000,
                      "horizontal acceleration (cm/s/s)"),
                Param("WPNAV_RADIUS", c.wp_radius_m * 100, FLOAT, 10, 500000,
                      "waypoint radius (cm)"),
            ]
        return ParamTable(ps)

    def _default_intervals(self) -> dict[int, float]:
        c = self.cfg

        def iv(hz: float) -> float:
            return 1.0 / hz if hz > 0 else 0.0

        return {
            _GPI: iv(c.rate_position_hz), _ATTITUDE: iv(c.rate_attitude_hz),
            _VFR: iv(c.rate_vfr_hud_hz), _SYS_STATUS: iv(c.rate_status_hz),
            _GPS_RAW: iv(c.rate_status_hz), _ESS: iv(c.rate_status_hz),
            _SYSTEM_TIME: iv(c.rate_system_time_hz), _HOME: iv(c.rate_home_hz),
        }  # fmt: skip

    def _open_sockets(self) -> None:
        c = self.cfg
        want = [("serial0", 0), ("serial1", 2)]
        try:
            for name, off in want:
                port = c.base_port + 10 * c.instance + off if c.base_port else 0
                ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                ls.bind((c.bind_host, port))
                ls.listen(8)
                ls.setblocking(False)
                self._listeners.append(ls)
                self.ports[name] = ls.getsockname()[1]
                self._sel.register(ls, selectors.EVENT_READ, ("listen", name))
            if c.gcs_udp:
                host, _, port_s = c.gcs_udp.rpartition(":")
                us = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                us.bind((c.bind_host if c.bind_host != "0.0.0.0" else "", 0))
                us.setblocking(False)
                link = self._new_mavlink("udp", 2)
                self._udp = _Link(link, us, (host, int(port_s)), "udp", self._default_intervals(),
                                  udp=True)
                self._links.append(self._udp)
                self._sel.register(us, selectors.EVENT_READ, ("udp", self._udp))
                self.ports["udp_local"] = us.getsockname()[1]
        except OSError as exc:
            self._close_all()
            raise VehicleError(
                f"vehicle {self.sysid}: cannot bind {c.bind_host} ports "
                f"(base {c.base_port}, instance {c.instance}): {exc}"
            ) from None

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

    def _close_all(self) -> None:
        if self._holding:
            self.clock.release(self._holder)
            self._holding = False
        for ls in self._listeners:
            with contextlib.suppress(Exception):
                self._sel.unregister(ls)
            ls.close()
        for lk in self._links:
            self._rx_errors_closed += lk.link.rx_errors
            with contextlib.suppress(Exception):
                self._sel.unregister(lk.sock)
            lk.sock.close()
        self._listeners.clear()
        self._links.clear()
        with contextlib.suppress(Exception):
            self._sel.close()

    @property
    def clients(self) -> int:
        """Connected TCP clients."""
        return sum(1 for lk in self._links if not lk.udp)

    @property
    def rx_errors(self) -> int:
        """Bad MAVLink input dropped so far, over every link (closed ones included)."""
        return self._rx_errors_closed + sum(lk.link.rx_errors for lk in self._links)

    def now_s(self) -> float:
        """Sim seconds since this vehicle booted."""
        return self.clock.now_s() - self._t_boot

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
        next_due = self._send_due(t)
        self._flush_all()
        sp = self.clock.speedup
        if math.isinf(sp):
            timeout = 0.005
        else:
            timeout = min(max((next_due - t) / sp, 0.001), 0.05)
        for key, mask in self._sel.select(timeout):
            kind, obj = key.data
            try:
                if kind == "listen":
                    self._accept(key.fileobj, obj)  # type: ignore[arg-type]
                elif kind == "tcp":
                    if mask & selectors.EVENT_READ:
                        self._read_tcp(obj)
                    if mask & selectors.EVENT_WRITE and obj in self._links:
                        self._flush(obj)
                elif kind == "udp":
                    self._read_udp(obj)
            except Exception:  # a peer's bad input must never end the vehicle
                log.exception("vehicle %d: error handling %s input", self.sysid, kind)
        self._flush_all()

    def _accept(self, ls: socket.socket, name: str) -> None:
        while True:
            try:
                s, addr = ls.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("accept on %s failed: %s", name, exc)
                return
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            lid = 0 if name == "serial0" else 1
            lk = _Link(self._new_mavlink(f"{name}:{addr[1]}", lid), s, addr, f"{name}:{addr[1]}",
                       self._default_intervals())
            self._links.append(lk)
            self._sel.register(s, selectors.EVENT_READ, ("tcp", lk))
            log.info("vehicle %d: client %s connected on %s", self.sysid, addr, name)
            self._send_to(lk, self._heartbeat())

    def _drop(self, lk: _Link, why: str) -> None:
        log.info("vehicle %d: client %s gone (%s)", self.sysid, lk.name, why)
        self._rx_errors_closed += lk.link.rx_errors
        with contextlib.suppress(Exception):
            self._sel.unregister(lk.sock)
        with contextlib.suppress(OSError):
            lk.sock.close()
        if lk in self._links:
            self._links.remove(lk)

    def _read_tcp(self, lk: _Link) -> None:
        try:
            data = lk.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(lk, str(exc))
            return
        if not data:
            self._drop(lk, "closed")
            return
        for m in lk.link.feed(data):
            self._handle(lk, m)

    def _read_udp(self, lk: _Link) -> None:
        for _ in range(64):
            try:
                data, _addr = lk.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from a GCS that is not there
                return
            for m in lk.link.feed(data):
                self._handle(lk, m)

    # ------------------------------------------------------------------ output
    def _send_to(self, lk: _Link, msg: Any) -> None:
        """Queue ``msg`` for ``lk``; :meth:`_flush_all` writes each link's queue at once."""
        buf = lk.link.encode(msg)
        if lk.queued + len(buf) > MAX_OUTBUF_BYTES:
            lk.dropped += 1  # a peer that does not read loses messages, not the vehicle
            return
        lk.outq.append(buf)
        lk.queued += len(buf)

    def _flush_all(self) -> None:
        for lk in list(self._links):
            if lk.outq and not lk.writing:
                self._flush(lk)

    def _flush(self, lk: _Link) -> None:
        if lk.udp:
            # several frames per datagram, as ArduPilot does; every MAVLink parser copes
            dgram: list[bytes] = []
            size = 0
            for b in lk.outq:
                if size + len(b) > 1400 and dgram:
                    self._sendto(lk, b"".join(dgram))
                    dgram, size = [], 0
                dgram.append(b)
                size += len(b)
            if dgram:
                self._sendto(lk, b"".join(dgram))
            lk.outq.clear()
            lk.queued = 0
            return
        data = b"".join(lk.outq)
        lk.outq.clear()
        try:
            n = lk.sock.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self._drop(lk, str(exc))
            return
        if n < len(data):
            lk.outq.append(data[n:])
            lk.queued = len(data) - n
            if not lk.writing:
                lk.writing = True
                self._sel.modify(lk.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, ("tcp", lk))
        else:
            lk.queued = 0
            if lk.writing:
                lk.writing = False
                self._sel.modify(lk.sock, selectors.EVENT_READ, ("tcp", lk))

    def _sendto(self, lk: _Link, data: bytes) -> None:
        with contextlib.suppress(OSError):  # no GCS listening: ICMP errors are expected
            lk.sock.sendto(data, lk.addr)

    def _broadcast(self, msg: Any) -> None:
        for lk in list(self._links):
            self._send_to(lk, msg)

    def statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO,
                   *, key: str | None = None, min_gap_s: float = 1.0) -> None:
        """Send a STATUSTEXT to every link (rate-limited per ``key``) and log it."""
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
        self._broadcast(mavlink2.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def _send_due(self, t: float) -> float:
        """Send every stream that is due on every link; return the next due sim time."""
        self._cache.clear()
        nxt = t + 1.0
        w = self._wall()
        if not self._links:
            self._last_hb_wall = w
            return nxt
        # HEARTBEAT: 1 Hz sim, and at least every wall second (lockstep holds freeze sim time)
        if t >= self._cache_hb_t or w - self._last_hb_wall >= 1.0:
            self._cache_hb_t = _next_slot(t, 1.0)
            self._last_hb_wall = w
            self._broadcast(self._heartbeat())
        nxt = min(nxt, self._cache_hb_t)
        for lk in list(self._links):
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
                        self._send_to(lk, msg)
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
            m = self._build(mid)
            self._cache[mid] = m
        return m

    # ------------------------------------------------------------------ message builders
    def _time_boot_ms(self) -> int:
        return int(self.now_s() * 1000.0) & 0xFFFFFFFF

    def _latlon(self) -> tuple[float, float]:
        key = (self.n_m, self.e_m)
        if key != self._ll_key:  # once per physics step at most
            self._ll_key = key
            self._ll = self.geo.to_latlon(self.n_m, self.e_m)
        return self._ll

    def _ne_of(self, lat: float, lon: float) -> tuple[float, float]:
        return self.geo.to_ne(lat, lon)

    def _heartbeat(self) -> Any:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        name = self.mode_name
        if name not in ("MANUAL", "STABILIZE"):
            base |= mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if name in ("GUIDED", "AUTO", "RTL", "LOITER", "TAKEOFF", "CIRCLE", "LAND", "BRAKE"):
            base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        plane = self.kind == "plane"
        mtype = mavlink2.MAV_TYPE_FIXED_WING if plane else mavlink2.MAV_TYPE_QUADROTOR
        state = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        return mavlink2.MAVLink_heartbeat_message(
            mtype, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, state, 3
        )

    def _build(self, mid: int) -> Any:
        m = mavlink2
        if mid == _GPI:
            lat, lon = self._latlon()
            return m.MAVLink_global_position_int_message(
                self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round((self.home_alt_m + self.alt_rel_m) * 1000)),
                int(round(self.alt_rel_m * 1000)), _i16(self.vn * 100), _i16(self.ve * 100),
                _i16(-self.vz_up * 100), int(math.degrees(self.yaw) % 360 * 100) % 36000,
            )  # fmt: skip
        if mid == _ATTITUDE:
            return m.MAVLink_attitude_message(
                self._time_boot_ms(), self.roll, self.pitch, _wrap_pi(self.yaw), 0.0, 0.0,
                self.yaw_rate,
            )  # fmt: skip
        if mid == _VFR:
            gs = math.hypot(self.vn, self.ve)
            air = self.params["AIRSPEED_CRUISE"] if self.kind == "plane" and self.airborne else gs
            thr = (60 if self.kind == "plane" else 50) if self.airborne else 0
            return m.MAVLink_vfr_hud_message(
                air, gs, int(math.degrees(self.yaw) % 360), thr,
                self.home_alt_m + self.alt_rel_m, self.vz_up,
            )  # fmt: skip
        if mid == _SYS_STATUS:
            sensors = (m.MAV_SYS_STATUS_SENSOR_3D_GYRO | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | m.MAV_SYS_STATUS_SENSOR_3D_MAG | m.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                       | m.MAV_SYS_STATUS_SENSOR_GPS | m.MAV_SYS_STATUS_SENSOR_BATTERY
                       | m.MAV_SYS_STATUS_GEOFENCE)
            sensors |= m.MAV_SYS_STATUS_PREARM_CHECK
            health = sensors if self.gps_ok else sensors & ~(
                m.MAV_SYS_STATUS_SENSOR_GPS | m.MAV_SYS_STATUS_PREARM_CHECK)
            return m.MAVLink_sys_status_message(
                sensors, sensors, health, 200, 12600, 1000 if self.armed else 50, 100,
                0, 0, 0, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        if mid == _GPS_RAW:
            lat, lon = self._latlon()
            fix = m.GPS_FIX_TYPE_3D_FIX if self.gps_ok else m.GPS_FIX_TYPE_NO_FIX
            gs = math.hypot(self.vn, self.ve)
            return m.MAVLink_gps_raw_int_message(
                int(self.now_s() * 1e6), fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round((self.home_alt_m + self.alt_rel_m) * 1000)), 80, 120,
                int(gs * 100) & 0xFFFF, int(math.degrees(self.yaw) % 360 * 100) % 36000,
                12 if self.gps_ok else 0, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        if mid == _ESS:
            if self.phase == "takeoff":
                landed = m.MAV_LANDED_STATE_TAKEOFF
            elif self.phase == "landing":
                landed = m.MAV_LANDED_STATE_LANDING
            elif self.airborne:
                landed = m.MAV_LANDED_STATE_IN_AIR
            else:
                landed = m.MAV_LANDED_STATE_ON_GROUND
            return m.MAVLink_extended_sys_state_message(m.MAV_VTOL_STATE_UNDEFINED, landed)
        if mid == _SYSTEM_TIME:
            t = self.now_s()
            return m.MAVLink_system_time_message(
                int((self.epoch_unix_s + self.clock.now_s()) * 1e6), int(t * 1000) & 0xFFFFFFFF
            )
        if mid == _HOME:
            if not self.home_set:
                return None
            return m.MAVLink_home_position_message(
                int(round(self.home_lat * 1e7)), int(round(self.home_lon * 1e7)),
                int(round(self.home_alt_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, int(self.now_s() * 1e6),
            )  # fmt: skip
        if mid == _AV:
            return m.MAVLink_autopilot_version_message(
                CAPABILITIES, FW_VERSION, 0, 0, 0, b"swarmsim", b"\0" * 8, b"\0" * 8,
                0, 0, 0x5357_0000 + self.sysid, [0] * 18,
            )  # fmt: skip
        if mid == _HB:
            return self._heartbeat()
        return None

    # ------------------------------------------------------------------ mode helpers
    @property
    def mode_name(self) -> str:
        return pm.mode_name(self.mode, self.kind)

    def _set_mode(self, number: int) -> tuple[int, str]:
        """Switch to custom mode ``number``; (MAV_RESULT, reason)."""
        name = pm.mode_name(number, self.kind)
        supported = (
            {"MANUAL", "GUIDED", "LOITER", "RTL", "TAKEOFF", "CIRCLE"}
            if self.kind == "plane"
            else {"STABILIZE", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE", "POSHOLD"}
        )
        if name not in supported:
            return mavlink2.MAV_RESULT_FAILED, f"Mode {name} not supported by simulator"
        if number == self.mode:
            return mavlink2.MAV_RESULT_ACCEPTED, ""
        self._release_hold()
        self.mode = number
        self._enter_mode(name)
        self.statustext(f"Mode {name}", key=f"mode{name}", min_gap_s=0.0)
        return mavlink2.MAV_RESULT_ACCEPTED, ""

    def _enter_mode(self, name: str) -> None:
        alt = max(self.alt_rel_m, 0.0)
        if name in ("LOITER", "CIRCLE", "BRAKE", "POSHOLD", "STABILIZE", "MANUAL"):
            self.target = (self.n_m, self.e_m, alt) if self.airborne else None
            self.target_source = "loiter"
        elif name == "GUIDED":
            # hold here until told otherwise
            self.target = (self.n_m, self.e_m, alt) if self.airborne else None
            self.target_source = "guided-hold"
        elif name == "RTL":
            self.target = (0.0, 0.0, max(alt, self.params["RTL_ALTITUDE"]))
            self.target_source = "rtl"
            self._leg_from = (self.n_m, self.e_m)
        elif name == "LAND":
            self.target = (self.n_m, self.e_m, 0.0)
            self.target_source = "land"
            if self.airborne:
                self.phase = "landing"
        elif name == "TAKEOFF" and self.armed and not self.airborne:
            self._start_takeoff(self.params["TKOFF_ALT"])
        self.target_reached = False

    # ------------------------------------------------------------------ input handling
    def _for_us(self, ts: int, tc: int | None = None) -> bool:
        return ts in (0, self.sysid) and (tc is None or tc in (0, self.compid))

    def _handle(self, lk: _Link, msg: Any) -> None:
        self.messages_in += 1
        mid = msg.get_msgId()
        try:
            h = self._handlers.get(mid)
            if h is not None:
                h(self, lk, msg)
        except Exception:
            log.exception("vehicle %d: error handling %s", self.sysid, msg.get_type())

    def _h_command_long(self, lk: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(lk, msg, msg.command, p, None)

    def _h_command_int(self, lk: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(lk, msg, msg.command, p, msg.frame)

    def _ack(self, lk: _Link, msg: Any, command: int, result: int) -> None:
        self._send_to(lk, mavlink2.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, lk: _Link, msg: Any, cmd: int, p: tuple, frame: int | None) -> None:
        m = mavlink2
        self.commands_handled += 1
        result = m.MAV_RESULT_UNSUPPORTED
        after: Any = None
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._cmd_arm(p[0], p[1])
        elif cmd == m.MAV_CMD_DO_SET_MODE:
            result, why = self._set_mode(int(p[1]) if math.isfinite(p[1]) else -1)
            if why:
                self.statustext(why, m.MAV_SEVERITY_WARNING)
        elif cmd == m.MAV_CMD_NAV_TAKEOFF:
            result = self._cmd_takeoff(p[6])
        elif cmd == m.MAV_CMD_DO_REPOSITION:
            result = self._cmd_reposition(p, frame)
        elif cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, _ = self._set_mode(self.modes["RTL"])
        elif cmd == m.MAV_CMD_NAV_LAND:
            result = self._cmd_land()
        elif cmd == m.MAV_CMD_NAV_LOITER_UNLIM:
            result, _ = self._set_mode(self.modes["LOITER"])
        elif cmd == m.MAV_CMD_DO_CHANGE_SPEED:
            result = self._cmd_change_speed(p[1])
        elif cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._cmd_set_interval(lk, p[0], p[1])
        elif cmd == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in lk.interval or mid == _HB:
                iv = 1.0 if mid == _HB else lk.interval[mid]
                result = m.MAV_RESULT_ACCEPTED
                after = m.MAVLink_message_interval_message(mid, round(iv * 1e6) if iv > 0 else -1)
        elif cmd == m.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in REQUESTABLE:
                after = self._build(mid)
                result = m.MAV_RESULT_ACCEPTED if after is not None else m.MAV_RESULT_FAILED
        elif cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = m.MAV_RESULT_ACCEPTED, self._build(_AV)
        elif cmd == m.MAV_CMD_GET_HOME_POSITION:
            after = self._build(_HOME)
            result = m.MAV_RESULT_ACCEPTED if after is not None else m.MAV_RESULT_FAILED
        self._ack(lk, msg, cmd, result)
        if after is not None:
            self._send_to(lk, after)

    def _cmd_arm(self, p1: float, p2: float) -> int:
        m = mavlink2
        force = p2 == FORCE_ARM_MAGIC
        if p1 == 1.0:
            if self.armed:
                return m.MAV_RESULT_ACCEPTED
            reason = ""
            if self.params["ARMING_CHECK"] and not force:
                if not self.gps_ok:
                    reason = "PreArm: GPS: waiting for 3D fix"
                elif not self.home_set:
                    reason = "PreArm: waiting for home"
                elif self.mode_name in ("RTL", "LAND"):
                    reason = f"Arm: Mode {self.mode_name} not armable"
            if reason:
                self.statustext(reason, m.MAV_SEVERITY_CRITICAL)
                return m.MAV_RESULT_FAILED
            self.armed = True
            self.statustext("Arming motors", key="arm", min_gap_s=0.0)
            return m.MAV_RESULT_ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return m.MAV_RESULT_ACCEPTED
            if self.airborne and not force:
                self.statustext("Disarm refused: flying", m.MAV_SEVERITY_WARNING)
                return m.MAV_RESULT_FAILED
            self._disarm("commanded")
            return m.MAV_RESULT_ACCEPTED
        return m.MAV_RESULT_DENIED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._release_hold()
        if self.airborne:  # forced disarm in the air: it falls
            self.alt_rel_m = 0.0
        self.airborne = False
        self.phase = "ground"
        self.vn = self.ve = self.vz_up = 0.0
        self.roll = self.pitch = self.yaw_rate = 0.0
        self.target = None
        self.statustext(f"Disarming motors ({why})", key="disarm", min_gap_s=0.0)

    def _start_takeoff(self, alt_m: float) -> None:
        self.takeoff_alt_m = alt_m
        self.phase = "takeoff"
        self.airborne = True
        if self.kind == "plane":
            self.target = None  # fly straight out along the runway heading while climbing
        else:
            self.target = (self.n_m, self.e_m, alt_m)
        self.target_source = "takeoff"
        self.target_reached = False
        self.statustext(f"Takeoff to {alt_m:.0f} m", key="takeoff", min_gap_s=0.0)

    def _cmd_takeoff(self, alt: float) -> int:
        m = mavlink2
        if not math.isfinite(alt) or alt <= 0:
            alt = self.params["TKOFF_ALT"]
        if not self.armed:
            self.statustext("Takeoff refused: not armed", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_FAILED
        if self.phase == "takeoff":
            return m.MAV_RESULT_ACCEPTED  # a repeat
        if self.airborne:
            self.statustext("Takeoff refused: already flying", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_FAILED
        if self.mode_name not in ("GUIDED", "TAKEOFF"):
            self.statustext(f"Takeoff refused in {self.mode_name}", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_FAILED
        if alt > self.params["FENCE_ALT_MAX"]:
            self.statustext("Takeoff refused: above FENCE_ALT_MAX", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_DENIED
        self._start_takeoff(float(alt))
        return m.MAV_RESULT_ACCEPTED

    def _cmd_land(self) -> int:
        m = mavlink2
        if self.kind == "copter":
            r, _ = self._set_mode(self.modes["LAND"])
            return r
        if not self.airborne:
            return m.MAV_RESULT_FAILED
        # plane: circle down where it is and touch down
        self.target = (self.n_m, self.e_m, 0.0)
        self.target_source = "land"
        self.phase = "landing"
        self.statustext("Landing", key="land", min_gap_s=0.0)
        return m.MAV_RESULT_ACCEPTED

    def _cmd_change_speed(self, speed: float) -> int:
        m = mavlink2
        name = "AIRSPEED_CRUISE" if self.kind == "plane" else "WPNAV_SPEED"
        if not math.isfinite(speed) or speed <= 0:
            return m.MAV_RESULT_ACCEPTED  # -1 / 0: no change, as ArduPilot
        value = speed if self.kind == "plane" else speed * 100
        why = self.params.set(name, value)
        if why:
            self.statustext(f"Speed refused: {why}", m.MAV_SEVERITY_WARNING, key="speed")
            return m.MAV_RESULT_DENIED
        return m.MAV_RESULT_ACCEPTED

    def _cmd_set_interval(self, lk: _Link, p1: float, p2: float) -> int:
        m = mavlink2
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return m.MAV_RESULT_DENIED
        mid = int(p1)
        if mid not in STREAMED:
            return m.MAV_RESULT_UNSUPPORTED if mid != _HB else m.MAV_RESULT_ACCEPTED
        if p2 < 0:
            lk.interval[mid] = 0.0
        elif p2 == 0:
            lk.interval[mid] = self._default_intervals()[mid]
        else:
            lk.interval[mid] = max(p2 * 1e-6, 1.0 / MAX_RATE_HZ)
        lk.next_due.pop(mid, None)
        return m.MAV_RESULT_ACCEPTED

    def _h_request_data_stream(self, lk: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        sid = msg.req_stream_id
        groups = DATA_STREAMS.values() if sid == mavlink2.MAV_DATA_STREAM_ALL else (
            [DATA_STREAMS[sid]] if sid in DATA_STREAMS else [])
        rate = min(float(msg.req_message_rate), MAX_RATE_HZ)
        for ids in groups:
            for mid in ids:
                lk.interval[mid] = 1.0 / rate if (msg.start_stop and rate > 0) else 0.0
                lk.next_due.pop(mid, None)

    def _h_set_mode(self, lk: _Link, msg: Any) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        _, why = self._set_mode(int(msg.custom_mode))
        if why:
            self.statustext(why, mavlink2.MAV_SEVERITY_WARNING)

    # --- parameters
    def _param_value(self, lk: _Link, i: int) -> None:
        p = self.params.at(i)
        if p is None:
            return
        self._send_to(lk, mavlink2.MAVLink_param_value_message(
            self.params.ids[i], float(p.value), p.ptype, len(self.params), i))

    def _h_param_request_list(self, lk: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        for i in range(len(self.params)):
            self._param_value(lk, i)

    def _h_param_request_read(self, lk: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            self._param_value(lk, msg.param_index)
            return
        name = pm.text_of(msg.param_id)
        if name in self.params:
            self._param_value(lk, self.params.index(name))

    def _h_param_set(self, lk: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = pm.text_of(msg.param_id)
        if name not in self.params:
            self.statustext(f"Param {name[:30]} unknown", mavlink2.MAV_SEVERITY_WARNING,
                            key="param-unknown")
            return
        why = self.params.set(name, float(msg.param_value))
        if why:
            self.statustext(f"Param refused: {why}"[:50], mavlink2.MAV_SEVERITY_WARNING,
                            key=f"param-{name}")
        else:
            p = self.params.get(name)
            if p is not None and p.reboot:
                self.statustext(f"{name} takes effect after restart", key="reboot")
        i = self.params.index(name)
        for other in list(self._links):  # ArduPilot announces a set on every link
            self._param_value(other, i)

    # --- FTP, missions, timesync
    def _h_ftp(self, lk: _Link, msg: Any) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
        if opcode in (1, 2):  # TerminateSession, ResetSessions -> ACK
            reply_op, data = 128, b""
        else:
            reply_op = 129  # NAK: no files here; MAVProxy then falls back to PARAM_REQUEST_LIST
            data = bytes([10 if opcode in (3, 4, 6, 13) else 7])  # FileNotFound / UnknownCommand
        hdr = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, reply_op, len(data), opcode,
                          0, 0, 0)
        body = (hdr + data).ljust(251, b"\0")
        self._send_to(lk, mavlink2.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(body)))

    def _h_mission_request_list(self, lk: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._send_to(lk, mavlink2.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))

    def _h_timesync(self, lk: _Link, msg: Any) -> None:
        if msg.tc1 == 0:
            self._send_to(lk, mavlink2.MAVLink_timesync_message(
                int(self.now_s() * 1e9), msg.ts1))

    # --- guided setpoints
    def _check_target(self, lat: float, lon: float, rel_alt: float) -> str:
        """"" if the target is acceptable, otherwise why not."""
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return "lat/lon not finite"
        if not math.isfinite(rel_alt):
            return "altitude is NaN"
        if abs(lat) > 90 or abs(lon) > 180:
            return f"lat/lon {lat:.5f},{lon:.5f} invalid"
        if not (self.cfg.fence_alt_min_m <= rel_alt <= self.params["FENCE_ALT_MAX"]):
            return f"altitude {rel_alt:.0f} m outside fence"
        try:
            n, e = self._ne_of(lat, lon)
        except GeodesyError:  # the far side of the globe: no tangent-plane position
            return "too far from home"
        if math.hypot(n, e) > self.params["FENCE_RADIUS"]:
            return f"{math.hypot(n, e) / 1000:.1f} km from home > fence"
        alat, alon, aw, ah = self.cfg.area
        if aw > 0 and ah > 0:
            an, ae = self._ne_of(alat, alon)
            if not (an <= n <= an + ah and ae <= e <= ae + aw):
                return "outside the allowed area"
        return ""

    def _rel_alt(self, z: float, frame: int | None) -> float | None:
        m = mavlink2
        if frame in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT):
            return z - self.home_alt_m
        if frame in (m.MAV_FRAME_GLOBAL_RELATIVE_ALT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     m.MAV_FRAME_GLOBAL_TERRAIN_ALT, m.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            return z  # flat terrain at home altitude
        return None

    def _new_target(self, lat: float, lon: float, rel_alt: float, source: str) -> None:
        n, e = self._ne_of(lat, lon)
        self.target = (n, e, rel_alt)
        self.target_source = source
        self.target_reached = False
        self._leg_from = (self.n_m, self.e_m)
        self._release_hold()
        if self.phase == "air" or self.kind == "copter":
            if self.phase == "takeoff" and self.kind == "copter":
                self.phase = "air"

    def _cmd_reposition(self, p: tuple, frame: int | None) -> int:
        m = mavlink2
        if frame is None:  # COMMAND_LONG: degrees in params 5/6, AMSL altitude
            lat, lon, rel = p[4], p[5], p[6] - self.home_alt_m
        else:
            lat, lon = p[4] * 1e-7, p[5] * 1e-7
            r = self._rel_alt(float(p[6]), frame)
            if r is None:
                self.statustext(f"Reposition refused: frame {frame}", m.MAV_SEVERITY_WARNING,
                                key="repo-frame")
                self.setpoints_refused += 1
                return m.MAV_RESULT_DENIED
            rel = r
        if not self.airborne:
            self.statustext("Reposition refused: not flying", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_FAILED
        change_mode = math.isfinite(p[1]) and int(p[1]) & m.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode_name != "GUIDED" and not change_mode:
            self.statustext("Reposition refused: not in GUIDED", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_FAILED
        why = self._check_target(lat, lon, rel)
        if why:
            self.setpoints_refused += 1
            self.statustext(f"Reposition refused: {why}"[:50], m.MAV_SEVERITY_WARNING,
                            key="repo-" + _shape(why))
            return m.MAV_RESULT_DENIED
        if self.mode_name != "GUIDED":
            self._set_mode(self.modes["GUIDED"])
        self._new_target(lat, lon, rel, "reposition")
        self.setpoints_accepted += 1
        return m.MAV_RESULT_ACCEPTED

    def _h_set_position_target_global_int(self, lk: _Link, msg: Any) -> None:
        m = mavlink2
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if self.mode_name != "GUIDED":
            self.setpoints_refused += 1
            self.statustext("Setpoint ignored: not in GUIDED", m.MAV_SEVERITY_WARNING,
                            key="sp-mode", min_gap_s=5.0)
            return
        if msg.type_mask & pm.POSITION_IGNORE_BITS:
            self.setpoints_refused += 1
            self.statustext("Setpoint refused: position-only supported", m.MAV_SEVERITY_WARNING,
                            key="sp-mask", min_gap_s=5.0)
            return
        rel = self._rel_alt(float(msg.alt), msg.coordinate_frame)
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        why = "frame not supported" if rel is None else self._check_target(lat, lon, rel)
        if not why and not self.airborne:
            why = "not flying"
        if why:
            self.setpoints_refused += 1
            self.statustext(f"Setpoint refused: {why}"[:50], m.MAV_SEVERITY_WARNING,
                            key="sp-" + _shape(why), min_gap_s=2.0)
            return
        assert rel is not None
        self.last_setpoint_s = self.now_s()
        self._last_setpoint_wall = self._wall()
        self.setpoints_accepted += 1
        tgt_n, tgt_e = self._ne_of(lat, lon)
        if (self.target is not None and self.target_source == "setpoint"
                and abs(self.target[0] - tgt_n) < 0.05 and abs(self.target[1] - tgt_e) < 0.05
                and abs(self.target[2] - rel) < 0.05):
            return  # the same setpoint again: keep-alive only
        self._new_target(lat, lon, rel, "setpoint")

    _handlers: dict[int, Callable[..., None]] = {}

    # ------------------------------------------------------------------ supervision
    def _supervise(self, t: float) -> None:
        if not self.gps_ok and t >= self.cfg.gps_warmup_s:
            self.gps_ok = True
            self.home_set = True
            self.statustext("GPS 1: detected 3D fix; home set", key="gps", min_gap_s=0.0)
            self._broadcast(self._build(_HOME))
        # guided failsafe: companion setpoints stopped
        # (GUID_TIMEOUT is sim seconds, as on ArduPilot; the wall-time minimum keeps a CPU
        # stall -- 0.1 s wall is 10 s sim at speedup 100 -- from looking like a lost link)
        to = self.params["GUID_TIMEOUT"]
        if (to > 0 and self.mode_name == "GUIDED" and self.airborne
                and self.target_source == "setpoint" and t - self.last_setpoint_s > to):
            gap_wall = self._wall() - self._last_setpoint_wall
            if gap_wall > self.cfg.guided_timeout_min_wall_s:
                self.failsafes += 1
                self._set_mode(self.modes["LOITER"])
                self.statustext(
                    f"Failsafe LOITER: no setpoint for {t - self.last_setpoint_s:.1f}s "
                    f"({gap_wall:.1f}s wall)"[:50],
                    mavlink2.MAV_SEVERITY_CRITICAL, key="failsafe", min_gap_s=0.0)
            elif not self._fs_deferred:
                self._fs_deferred = True
                self.failsafes_deferred += 1
        else:
            self._fs_deferred = False
        # lockstep: a hold that the clock expired
        if self._holding and not getattr(self.clock, "held", True):
            self._holding = False
            self.lockstep_timeouts += 1
            self.statustext("Lockstep: hold timed out waiting for setpoint",
                            mavlink2.MAV_SEVERITY_WARNING, key="lockstep", min_gap_s=0.0)

    def _release_hold(self) -> None:
        if self._holding:
            self._holding = False
            self.clock.release(self._holder)

    def _on_reached(self) -> None:
        self.target_reached = True
        self._reached_now = True
        if (self.cfg.lockstep and self.mode_name == "GUIDED"
                and self.target_source in ("setpoint", "reposition")):
            self._holding = True
            self.lockstep_holds += 1
            self.clock.hold(self._holder)
            # sim time stops, and with it the streams: tell every link where the decision
            # point is now, or a companion waiting for it would wait out the hold
            self._broadcast(self._build(_GPI))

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
        if self.airborne:
            if self.kind == "plane":
                self._step_plane(dt)
            else:
                self._step_copter(dt)
        reached, self._reached_now = self._reached_now, False
        if self.pose_hook is not None:
            lat, lon = self._latlon()
            try:
                self.pose_hook(VehiclePose(
                    self.sysid, self._t_phys + dt - self._t_boot, lat, lon,
                    self.home_alt_m + self.alt_rel_m, self.alt_rel_m, self.n_m, self.e_m,
                    self.vn, self.ve, -self.vz_up, self.yaw, self.roll, self.pitch, self.armed,
                    self.airborne, self.mode_name, self._t_phys + dt, self.mode, reached))
            except Exception:
                log.exception("vehicle %d: pose hook failed", self.sysid)

    def _step_plane(self, dt: float) -> None:
        v = self.params["AIRSPEED_CRUISE"]
        bank = math.radians(self.params["ROLL_LIMIT_DEG"])
        w_max = G_MPS2 * math.tan(bank) / v
        r_loiter = self.params["WP_LOITER_RAD"]
        course_des = self.yaw
        alt_des = self.alt_rel_m
        if self.phase == "takeoff":
            alt_des = self.takeoff_alt_m
            if self.alt_rel_m >= self.takeoff_alt_m - 0.5:
                self.phase = "air"
                if self.target is None:
                    self.target = (self.n_m + r_loiter * math.cos(self.yaw),
                                   self.e_m + r_loiter * math.sin(self.yaw), self.takeoff_alt_m)
                    self.target_source = "takeoff"
                self.statustext("Takeoff complete", key="tkdone", min_gap_s=0.0)
        elif self.target is not None and self.mode_name != "MANUAL":
            cn, ce, alt_des = self.target
            dn, de = self.n_m - cn, self.e_m - ce
            d = math.hypot(dn, de)
            if not self.target_reached and self.target_source in _FLY_TO:
                # ArduPlane GUIDED/RTL: fly *to* the point (waypoint navigation); reached
                # is checked after the move (below), then it loiters around the point
                course_des = self._pursuit_course(-dn, -de, v / w_max)
            else:
                if d > 1e-3:
                    beta = math.atan2(de, dn)  # bearing from the centre to the plane
                    # clockwise circle of radius R: tangent course beta + 90 deg, bent
                    # towards the centre when outside (d > R), outwards when inside
                    course_des = beta + math.pi / 2 + math.atan(1.5 * (d - r_loiter) / r_loiter)
        err = _wrap_pi(course_des - self.yaw)
        turn = max(-w_max * dt, min(w_max * dt, err))
        self.yaw_rate = turn / dt
        self.yaw = (self.yaw + turn) % (2 * math.pi)
        self.roll = math.atan(v * self.yaw_rate / G_MPS2)
        climb = max(-self.cfg.sink_rate_mps, min(self.cfg.climb_rate_mps,
                                                  0.5 * (alt_des - self.alt_rel_m)))
        if self.phase == "landing":
            climb = -min(self.cfg.sink_rate_mps, max(0.5, self.alt_rel_m * 0.2))
        self.vz_up = climb
        self.pitch = math.asin(max(-1.0, min(1.0, climb / v)))
        vh = math.sqrt(max(v * v - climb * climb, 0.0))
        self.vn = vh * math.cos(self.yaw)
        self.ve = vh * math.sin(self.yaw)
        self.n_m += self.vn * dt
        self.e_m += self.ve * dt
        self.alt_rel_m += climb * dt
        if (not self.target_reached and self.target is not None and self.phase == "air"
                and self.target_source in _FLY_TO and self.mode_name != "MANUAL"):
            # reached within WP_RADIUS, or past the finish line through the point
            # (perpendicular to the leg), as ArduPlane's verify_nav_wp counts a waypoint
            cn, ce, _ = self.target
            dn, de = self.n_m - cn, self.e_m - ce
            sn, se = self._leg_from
            passed = (dn * (cn - sn) + de * (ce - se)) > 0.0
            if math.hypot(dn, de) <= self.params["WP_RADIUS"] or passed:
                self._on_reached()
        if self.alt_rel_m <= 0.0 and self.phase == "landing":
            self._touchdown()

    def _pursuit_course(self, to_n: float, to_e: float, r_turn_m: float) -> float:
        """Course towards a point ``(to_n, to_e)`` metres away; straight on while the point
        is inside the turn circle on its side (turning at once would circle it for ever)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        along = to_n * c + to_e * s
        cross = -to_n * s + to_e * c  # > 0: the point is to the right
        if math.hypot(along, abs(cross) - 1.05 * r_turn_m) < 1.05 * r_turn_m:
            return self.yaw
        return math.atan2(to_e, to_n)

    def _step_copter(self, dt: float) -> None:
        vmax = self.params["WPNAV_SPEED"] / 100.0
        amax = self.params["WPNAV_ACCEL"] / 100.0
        tn, te, talt = self.target if self.target is not None else (self.n_m, self.e_m,
                                                                      self.alt_rel_m)
        if self.mode_name == "RTL" and self.target_reached:
            talt = 0.0
            self.phase = "landing"
        dn, de = tn - self.n_m, te - self.e_m
        d = math.hypot(dn, de)
        # speed that still lets it stop at the target with amax: v = sqrt(2 a d)
        vdes = min(vmax, math.sqrt(2.0 * amax * d) * 0.9, 1.5 * d)
        wn, we = (dn / d * vdes, de / d * vdes) if d > 1e-3 else (0.0, 0.0)
        an, ae = (wn - self.vn) / dt, (we - self.ve) / dt
        a = math.hypot(an, ae)
        if a > amax:
            an, ae = an * amax / a, ae * amax / a
        self.vn += an * dt
        self.ve += ae * dt
        self.n_m += self.vn * dt
        self.e_m += self.ve * dt
        # attitude from the acceleration in the body frame
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.pitch = -math.atan((an * c + ae * s) / G_MPS2)
        self.roll = math.atan((-an * s + ae * c) / G_MPS2)
        if math.hypot(self.vn, self.ve) > 1.0:
            new_yaw = math.atan2(self.ve, self.vn) % (2 * math.pi)
            self.yaw_rate = _wrap_pi(new_yaw - self.yaw) / dt
            self.yaw = new_yaw
        else:
            self.yaw_rate = 0.0
        if self.phase == "landing":
            talt = 0.0
        vz = max(-self.cfg.copter_descent_mps, min(self.cfg.copter_climb_mps,
                                                   1.0 * (talt - self.alt_rel_m)))
        if self.phase == "landing":
            vz = min(vz, -0.3)
        self.vz_up = vz
        self.alt_rel_m += vz * dt
        if self.phase == "takeoff" and self.alt_rel_m >= self.takeoff_alt_m - 0.2:
            self.phase = "air"
            self.statustext("Takeoff complete", key="tkdone", min_gap_s=0.0)
        if (not self.target_reached and self.target is not None
                and d <= self.params["WPNAV_RADIUS"] / 100.0
                and abs(talt - self.alt_rel_m) < 1.0 and self.phase == "air"):
            self._on_reached()
        if self.alt_rel_m <= 0.0 and self.phase == "landing":
            self._touchdown()

    def _touchdown(self) -> None:
        self.alt_rel_m = 0.0
        self.statustext("Landed", key="landed", min_gap_s=0.0)
        self._disarm("landed")


def _next_slot(t: float, iv: float) -> float:
    """The first multiple of ``iv`` after ``t`` (sim seconds)."""
    k = math.floor(t / iv + 1e-9) + 1.0
    return k * iv


def _shape(reason: str) -> str:
    """A refusal reason without its numbers: the STATUSTEXT rate-limit key."""
    return _NUMBERS.sub("#", reason)


_NUMBERS = re.compile(r"[-+]?\d[\d.,eE+-]*")


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


Vehicle._handlers = {
    mavlink2.MAVLINK_MSG_ID_COMMAND_LONG: Vehicle._h_command_long,
    mavlink2.MAVLINK_MSG_ID_COMMAND_INT: Vehicle._h_command_int,
    mavlink2.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: Vehicle._h_request_data_stream,
    mavlink2.MAVLINK_MSG_ID_SET_MODE: Vehicle._h_set_mode,
    mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: Vehicle._h_param_request_list,
    mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ: Vehicle._h_param_request_read,
    mavlink2.MAVLINK_MSG_ID_PARAM_SET: Vehicle._h_param_set,
    mavlink2.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: Vehicle._h_ftp,
    mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: Vehicle._h_mission_request_list,
    mavlink2.MAVLINK_MSG_ID_TIMESYNC: Vehicle._h_timesync,
    mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
        Vehicle._h_set_position_target_global_int,
}
