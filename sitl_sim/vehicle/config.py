"""Configuration of one simulated vehicle: :class:`VehicleConfig`, its limits, VehicleError.

Every field is a ``swarm vehicle --vehicle-set name=value`` (and a ``[vehicle]`` TOML key);
its metadata (meaning, unit, bounds) is what ``--list-config`` prints and what
:func:`protocol.config.load` checks. :meth:`VehicleConfig.check` adds the checks that
involve several fields (a cruise speed within the limits, ports that exist).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from protocol.config import ConfigError, doc
from sitl_sim.errors import SimError

G_MPS2 = 9.80665
MAX_RATE_HZ = 50.0  # per stream, sim time; faster requests are clamped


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
    airspeed_min_mps: float = _cfg(20.0, "plane's lowest commanded airspeed (AIRSPEED_MIN)",
                                   "m/s", lo=5, hi=100)
    airspeed_max_mps: float = _cfg(50.0, "plane's highest commanded airspeed (AIRSPEED_MAX)",
                                   "m/s", lo=5, hi=100)
    max_bank_deg: float = _cfg(45.0, "plane bank limit (ROLL_LIMIT_DEG)", "deg", lo=5, hi=80)
    loiter_radius_m: float = _cfg(250.0, "plane loiter radius (WP_LOITER_RAD)", "m", lo=1,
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
    battery_mah: float = _cfg(30000.0, "battery capacity (BATT_CAPACITY); it drains at 15 A in "
                              "the air", "mAh", lo=1, hi=1e6)
    rtl_alt_m: float = _cfg(100.0, "RTL altitude above home (RTL_ALTITUDE)", "m", lo=5, hi=2000)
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
    stream_defaults: str = _cfg(
        "sim", "what a new link streams unasked: 'sim' (the rate_* fields, on every link) or "
        "'ardupilot' (its serial port's SRn_* parameters at ArduPilot 4.6's stock values: a "
        "plane 1 Hz of every group on SERIAL0 and SERIAL1, a copter nothing)",
        choices=("sim", "ardupilot"))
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
        if not self.airspeed_min_mps <= self.airspeed_mps <= self.airspeed_max_mps:
            raise ConfigError(
                f"airspeed_mps: {self.airspeed_mps} m/s is outside airspeed_min_mps.."
                f"airspeed_max_mps ({self.airspeed_min_mps}..{self.airspeed_max_mps})")
        if self.gcs_udp:
            host, _, port = self.gcs_udp.rpartition(":")
            if not host or not port.isdigit():
                raise ConfigError(f"gcs_udp: {self.gcs_udp!r} is not HOST:PORT")
        if self.base_port and self.base_port + 10 * self.instance + 2 > 65535:
            raise ConfigError("base_port: ports of this instance exceed 65535")
