"""Plane and copter kinematics: the vehicle's true motion state, moved by explicit ``dt_s`` steps.

No modes and no MAVLink here: :mod:`sitl_sim.vehicle.autopilot` decides where to go and
calls these functions once per physics step.

* **Plane**: constant airspeed ``v``; the course turns towards the desired course at most
  ``w_max = g tan(bank_max) / v`` (so a coordinated turn of bank ``atan(v w / g)``), the
  climb rate follows the altitude error (``0.5 /s``) within the climb/sink limits.
  :func:`pursuit_course` and :func:`loiter_course` are its two guidance laws.
* **Copter**: a point mass flying at the speed that still lets it stop at the target
  (``sqrt(2 a d)``) within the speed and acceleration limits; attitude from the acceleration.

State is in the vehicle's local frame: north/east metres from home, altitude above home;
yaw clockwise from north.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from sitl_sim.vehicle.config import G_MPS2

_TWO_PI = 2 * math.pi


def wrap_pi(a_rad: float) -> float:
    """``a_rad`` wrapped into [-pi, pi)."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


class FlightState:
    """Position, velocity and attitude (local frame: north/east from home, altitude above
    home; velocities in m/s, ``vz_up_mps`` positive up; angles in radians)."""

    __slots__ = ("n_m", "e_m", "alt_rel_m", "vn_mps", "ve_mps", "vz_up_mps", "yaw_rad",
                 "roll_rad", "pitch_rad", "yaw_rate_rps")

    def __init__(self, yaw_rad: float = 0.0) -> None:
        self.n_m = 0.0
        self.e_m = 0.0
        self.alt_rel_m = 0.0
        self.vn_mps = self.ve_mps = self.vz_up_mps = 0.0
        self.yaw_rad = yaw_rad
        self.roll_rad = self.pitch_rad = 0.0
        self.yaw_rate_rps = 0.0

    def stop(self) -> None:
        """At rest, level (on the ground)."""
        self.vn_mps = self.ve_mps = self.vz_up_mps = 0.0
        self.roll_rad = self.pitch_rad = self.yaw_rate_rps = 0.0


def pursuit_course(s: FlightState, to_n_m: float, to_e_m: float, r_turn_m: float) -> float:
    """Course towards a point ``(to_n_m, to_e_m)`` metres away; straight on while the point
    is inside the turn circle on its side (turning at once would circle it for ever)."""
    c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
    along = to_n_m * c + to_e_m * sn
    cross = -to_n_m * sn + to_e_m * c  # > 0: the point is to the right
    if math.hypot(along, abs(cross) - 1.05 * r_turn_m) < 1.05 * r_turn_m:
        return s.yaw_rad
    return math.atan2(to_e_m, to_n_m)


def loiter_course(s: FlightState, from_centre_n_m: float, from_centre_e_m: float,
                  radius_m: float) -> float:
    """Course that flies a clockwise circle of ``radius_m`` round a centre the plane is
    ``(from_centre_n_m, from_centre_e_m)`` from; the current course at the centre itself."""
    d = math.hypot(from_centre_n_m, from_centre_e_m)
    if d <= 1e-3:
        return s.yaw_rad
    beta = math.atan2(from_centre_e_m, from_centre_n_m)  # bearing from the centre
    # the tangent course beta + 90 deg, bent towards the centre when outside (d > R),
    # outwards when inside
    return beta + math.pi / 2 + math.atan(1.5 * (d - radius_m) / radius_m)


def plane_move(s: FlightState, course_rad: float, alt_des_m: float, landing: bool,
               airspeed_mps: float, w_max_rps: float, climb_mps: float, sink_mps: float,
               dt_s: float) -> None:
    """One step of a plane at ``airspeed_mps``: turn towards ``course_rad`` at most
    ``w_max_rps``, climb towards ``alt_des_m`` (or sink to land), move."""
    v = airspeed_mps
    err = wrap_pi(course_rad - s.yaw_rad)
    turn = max(-w_max_rps * dt_s, min(w_max_rps * dt_s, err))
    s.yaw_rate_rps = turn / dt_s
    s.yaw_rad = (s.yaw_rad + turn) % _TWO_PI
    s.roll_rad = math.atan(v * s.yaw_rate_rps / G_MPS2)
    climb = max(-sink_mps, min(climb_mps, 0.5 * (alt_des_m - s.alt_rel_m)))
    if landing:
        climb = -min(sink_mps, max(0.5, s.alt_rel_m * 0.2))
    s.vz_up_mps = climb
    s.pitch_rad = math.asin(max(-1.0, min(1.0, climb / v)))
    vh = math.sqrt(max(v * v - climb * climb, 0.0))
    s.vn_mps = vh * math.cos(s.yaw_rad)
    s.ve_mps = vh * math.sin(s.yaw_rad)
    s.n_m += s.vn_mps * dt_s
    s.e_m += s.ve_mps * dt_s
    s.alt_rel_m += climb * dt_s


def copter_move(s: FlightState, target_n_m: float, target_e_m: float, target_alt_m: float,
                landing: bool, speed_max_mps: float, accel_max_mps2: float, climb_mps: float,
                descent_mps: float, dt_s: float) -> float:
    """One step of a copter towards the target (descending at >= 0.3 m/s when
    ``landing``); returns the horizontal distance to the target *before* the move."""
    amax = accel_max_mps2
    dn, de = target_n_m - s.n_m, target_e_m - s.e_m
    d = math.hypot(dn, de)
    # speed that still lets it stop at the target with amax: v = sqrt(2 a d)
    vdes = min(speed_max_mps, math.sqrt(2.0 * amax * d) * 0.9, 1.5 * d)
    wn, we = (dn / d * vdes, de / d * vdes) if d > 1e-3 else (0.0, 0.0)
    an, ae = (wn - s.vn_mps) / dt_s, (we - s.ve_mps) / dt_s
    a = math.hypot(an, ae)
    if a > amax:
        an, ae = an * amax / a, ae * amax / a
    s.vn_mps += an * dt_s
    s.ve_mps += ae * dt_s
    s.n_m += s.vn_mps * dt_s
    s.e_m += s.ve_mps * dt_s
    # attitude from the acceleration in the body frame
    c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
    s.pitch_rad = -math.atan((an * c + ae * sn) / G_MPS2)
    s.roll_rad = math.atan((-an * sn + ae * c) / G_MPS2)
    if math.hypot(s.vn_mps, s.ve_mps) > 1.0:
        new_yaw = math.atan2(s.ve_mps, s.vn_mps) % _TWO_PI
        s.yaw_rate_rps = wrap_pi(new_yaw - s.yaw_rad) / dt_s
        s.yaw_rad = new_yaw
    else:
        s.yaw_rate_rps = 0.0
    talt = 0.0 if landing else target_alt_m
    vz = max(-descent_mps, min(climb_mps, 1.0 * (talt - s.alt_rel_m)))
    if landing:
        vz = min(vz, -0.3)
    s.vz_up_mps = vz
    s.alt_rel_m += vz * dt_s
    return d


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
