"""The simulated autopilot's flight core: modes, arming, takeoff/land, targets, speed.

:class:`Autopilot` is plain logic, stepped with explicit time and free of sockets and
clocks: the server passes sim time (``t_s``, seconds since boot) in, calls
:meth:`Autopilot.step` with ``dt_s`` once per physics step, and acts on what each call
returns (:data:`~sitl_sim.vehicle.events.Events`: status texts, "target reached",
lockstep hold/release requests, "home set"). Commands return ``(MAV_RESULT, events)``.
Guided points from peers are its ``guided`` part's
(:class:`~sitl_sim.vehicle.guided.GuidedTargets`), which sets the autopilot's navigation
target through :class:`~sitl_sim.vehicle.guided.Navigator`; AUTO is its ``mission``
part's (:class:`~sitl_sim.vehicle.auto.MissionRunner`, through
:class:`~sitl_sim.vehicle.auto.Pilot`). The rules, as on ArduPilot:

* a plane in GUIDED (and RTL) flies *to* its guided point (waypoint navigation), counts it
  reached within ``WP_RADIUS`` or once past the finish line through the point (perpendicular
  to the leg, ArduPlane's ``verify_nav_wp``), then circles it at the radius DO_REPOSITION's
  param3 gave, else ``WP_LOITER_RAD``; a copter reaches it within ``WPNAV_RADIUS`` (and
  1 m of altitude) and holds there;
* a plane takes its guided point only from ``MAV_CMD_DO_REPOSITION`` (COMMAND_INT) or a
  MISSION_ITEM_INT with ``current = 2``, and SET_POSITION_TARGET_GLOBAL_INT changes only
  its altitude; a copter flies to the position of any of them (the ``guided`` part's
  rules, :mod:`~sitl_sim.vehicle.guided`);
* no timeout changes the mode: a plane keeps circling its guided point, a copter keeps
  holding (ArduCopter's GUID_TIMEOUT stops velocity/acceleration targets only, and this
  simulator takes position targets only);
* ``MAV_CMD_DO_CHANGE_SPEED`` as ArduPilot 4.6 answers it (:mod:`~sitl_sim.vehicle.speed`):
  a plane (GUIDED) takes an airspeed within ``AIRSPEED_MIN``..``AIRSPEED_MAX`` (inclusive;
  -2 = back to ``AIRSPEED_CRUISE``), anything else is FAILED; a copter takes any positive
  speed in GUIDED, AUTO and RTL, FAILED otherwise; the speed holds until the mode changes.
"""

from __future__ import annotations

import logging
import math

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from sitl_sim.vehicle.auto import MissionRunner
from sitl_sim.vehicle.battery import Battery
from sitl_sim.vehicle.config import G_MPS2, VehicleConfig
from sitl_sim.vehicle.events import Events, Outbox, Outcome, Signal
from sitl_sim.vehicle.fence import Fence
from sitl_sim.vehicle.frame import LocalFrame
from sitl_sim.vehicle.guided import GuidedTargets
from sitl_sim.vehicle.params import ParamTable
from sitl_sim.vehicle.physics import (
    FlightState,
    copter_move,
    loiter_course,
    plane_move,
    pursuit_course,
)
from sitl_sim.vehicle.plans import Plans
from sitl_sim.vehicle.speed import KEEP, speed_command

M = mavlink2
log = logging.getLogger(__name__)
FORCE_ARM_MAGIC = 21196
#: target sources a plane flies to before it loiters (the others it circles at once)
FLY_TO = ("setpoint", "reposition", "rtl", "mission", "mission-rtl")
_PLANE_MODES = frozenset({"MANUAL", "GUIDED", "LOITER", "RTL", "TAKEOFF", "CIRCLE", "AUTO"})
_COPTER_MODES = frozenset({"STABILIZE", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE", "POSHOLD",
                           "AUTO"})
_HOLD_HERE = ("LOITER", "CIRCLE", "BRAKE", "POSHOLD", "STABILIZE", "MANUAL")
#: the guided targets a copter flies with its waypoint controller (ArduCopter's SubMode::WP)
_WAYPOINT_NAV = ("setpoint", "reposition")
#: the copter modes ArduCopter arms in only with a position estimate
_NEEDS_POSITION = ("GUIDED", "LOITER", "AUTO", "BRAKE", "POSHOLD", "RTL", "LAND")


class Autopilot:
    """One vehicle's flight state and the rules that change it (see the module docstring).

    ``state`` is the motion (:class:`~sitl_sim.vehicle.physics.FlightState`); ``target``
    is ``(north_m, east_m, alt_rel_m)`` from home, or None, and ``target_source`` says where
    it came from (setpoint | reposition | takeoff | loiter | guided-hold | rtl | land |
    mission | mission-rtl). Its parts: ``guided``
    (:class:`~sitl_sim.vehicle.guided.GuidedTargets`: DO_REPOSITION, "fly to here", global
    setpoints, their counts), ``fence``, ``plans`` and ``mission`` (AUTO) and ``battery``.
    """

    def __init__(self, cfg: VehicleConfig, params: ParamTable, geo: LocalFrame) -> None:
        self.cfg = cfg
        self.params = params
        self.geo = geo
        self.fence = Fence(cfg, params, geo)
        self.kind = cfg.frame
        self._plane = self.kind == "plane"
        self.modes = pm.mode_table(self.kind)
        lat0, lon0, alt0, hdg0 = cfg.home
        self.home_lat, self.home_lon, self.home_alt_m = float(lat0), float(lon0), float(alt0)
        self.state = FlightState(math.radians(hdg0))
        self.armed = False
        self.airborne = False
        self.phase = "ground"  # ground | takeoff | air | landing
        self.mode = self.modes["MANUAL" if self._plane else "STABILIZE"]
        self.home_set = False
        self.gps_ok = False
        self.takeoff_alt_m = 0.0
        self.target: tuple[float, float, float] | None = None
        self.target_source = ""
        self.target_reached = False
        self._leg_from = (0.0, 0.0)  # where the plane was when the target was set
        self.speed_mps: float | None = None  # DO_CHANGE_SPEED's speed (None: the parameter)
        self.plans = Plans()  # mission, fence and rally, as uploaded
        self.mission = MissionRunner(self.plans)  # AUTO
        self.battery = Battery(params["BATT_CAPACITY"])
        self._out = Outbox()
        self.guided = GuidedTargets(self, self.fence, geo, self._plane, self._out)

    # ------------------------------------------------------------------ mode, events
    @property
    def mode(self) -> int:
        """The HEARTBEAT custom_mode."""
        return self._mode

    @mode.setter
    def mode(self, number: int) -> None:
        self._mode = number
        self._mode_name = pm.mode_name(number, self.kind)

    @property
    def mode_name(self) -> str:
        return self._mode_name

    # ------------------------------------------------------------------ modes
    def set_mode(self, number: int) -> Outcome:
        """Switch to custom mode ``number``; an unsupported mode is FAILED, with a text."""
        result, why = self._set_mode(number)
        if why:
            self._out.text(why, M.MAV_SEVERITY_WARNING)
        return result, self._out.take()

    def _set_mode(self, number: int) -> tuple[int, str]:
        name = pm.mode_name(number, self.kind)
        if name not in (_PLANE_MODES if self._plane else _COPTER_MODES):
            return M.MAV_RESULT_FAILED, f"Mode {name} not supported by simulator"
        if number == self.mode:
            return M.MAV_RESULT_ACCEPTED, ""
        if name == "AUTO" and not self.plans.has_plan(pm.mavlink2.MAV_MISSION_TYPE_MISSION):
            return M.MAV_RESULT_FAILED, "Mode change to AUTO failed: no mission"
        if self._mode_name == "AUTO":
            self.mission.pause()
        self._out.signal(Signal.RELEASE)
        self.mode = number
        self.speed_mps = None  # a commanded speed lasts until the mode changes
        self.guided.mode_changed()
        self._enter_mode(name)
        self._out.text(f"Mode {name}", key=f"mode{name}", min_gap_s=0.0)
        return M.MAV_RESULT_ACCEPTED, ""

    def _enter_mode(self, name: str) -> None:
        s = self.state
        alt = max(s.alt_rel_m, 0.0)
        if name in _HOLD_HERE:
            self.target = (s.n_m, s.e_m, alt) if self.airborne else None
            self.target_source = "loiter"
        elif name == "GUIDED":  # hold here until told otherwise
            self.target = (s.n_m, s.e_m, alt) if self.airborne else None
            self.target_source = "guided-hold"
        elif name == "RTL":
            self.target = (0.0, 0.0, max(alt, self.params["RTL_ALTITUDE"]))
            self.target_source = "rtl"
            self._leg_from = (s.n_m, s.e_m)
        elif name == "LAND":
            self.target = (s.n_m, s.e_m, 0.0)
            self.target_source = "land"
            if self.airborne:
                self.phase = "landing"
        elif name == "TAKEOFF" and self.armed and not self.airborne:
            self._start_takeoff(self.params["TKOFF_ALT"])
        self.target_reached = False
        if name == "AUTO":
            self.mission.start(self)

    # ------------------------------------------------------------------ arming, takeoff, land
    def arm(self, p1: float, p2: float) -> Outcome:
        """MAV_CMD_COMPONENT_ARM_DISARM: ``p1`` 1 arm / 0 disarm, ``p2`` 21196 forces."""
        return self._arm(p1, p2), self._out.take()

    def _arm(self, p1: float, p2: float) -> int:
        force = p2 == FORCE_ARM_MAGIC
        if p1 == 1.0:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            reasons: list[str] = []
            if self.params["ARMING_CHECK"] and not force:
                # ArduPilot says every failing check, as "Arm: " (the periodic ones "PreArm: ")
                if not self.gps_ok and not self._plane and self.mode_name in _NEEDS_POSITION:
                    reasons.append("Arm: Need Position Estimate")
                elif not self.gps_ok or not self.home_set:
                    reasons.append("Arm: AHRS: waiting for home")
            if self.mode_name in ("RTL", "LAND") and not force:
                reasons.append(f"Arm: {self.mode_name} mode not armable")
            if reasons:
                for why in reasons:
                    self._out.text(why, M.MAV_SEVERITY_CRITICAL, key=why)
                return M.MAV_RESULT_FAILED
            self.armed = True
            self._out.text("Throttle armed" if self._plane else "Arming motors", key="arm",
                           min_gap_s=0.0)
            # armed in TAKEOFF (QGC's plane Takeoff) or AUTO: the mode's own takeoff starts
            if self.mode_name == "TAKEOFF":
                self._start_takeoff(self.params["TKOFF_ALT"])
            elif self.mode_name == "AUTO":
                self.mission.start(self)
            return M.MAV_RESULT_ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED
            if self.airborne and not force:
                return M.MAV_RESULT_FAILED  # silently, as ArduPilot
            self._disarm("commanded")
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._out.signal(Signal.RELEASE)
        if self.airborne:  # forced disarm in the air: it falls
            self.state.alt_rel_m = 0.0
        self.airborne = False
        self.phase = "ground"
        self.state.stop()
        self.target = None
        log.info("disarmed (%s)", why)
        self._out.text("Throttle disarmed" if self._plane else "Disarming motors", key="disarm",
                       min_gap_s=0.0)

    def _start_takeoff(self, alt_m: float) -> None:
        self.takeoff_alt_m = alt_m
        self.phase = "takeoff"
        self.airborne = True
        if self._plane:
            self.target = None  # fly straight out along the runway heading while climbing
        else:
            self.target = (self.state.n_m, self.state.e_m, alt_m)
        self.target_source = "takeoff"
        self.target_reached = False
        self._out.text(f"Takeoff to {alt_m:.0f} m", key="takeoff", min_gap_s=0.0)

    def takeoff(self, alt_m: float) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home (TKOFF_ALT if not positive)."""
        return self._takeoff(alt_m), self._out.take()

    def _takeoff(self, alt: float) -> int:
        if not math.isfinite(alt) or alt <= 0:
            alt = self.params["TKOFF_ALT"]
        why, result = "", M.MAV_RESULT_FAILED
        if not self.armed:
            why = "Takeoff refused: not armed"
        elif self.phase == "takeoff":
            return M.MAV_RESULT_ACCEPTED  # a repeat
        elif self.airborne:
            why = "Takeoff refused: already flying"
        elif self.mode_name not in ("GUIDED", "TAKEOFF"):
            why = f"Takeoff refused in {self.mode_name}"
        elif alt > self.params["FENCE_ALT_MAX"]:
            why, result = "Takeoff refused: above FENCE_ALT_MAX", M.MAV_RESULT_DENIED
        if why:
            self._out.text(why, M.MAV_SEVERITY_WARNING)
            return result
        self._start_takeoff(float(alt))
        return M.MAV_RESULT_ACCEPTED

    def land(self) -> Outcome:
        """MAV_CMD_NAV_LAND: a copter switches to LAND; a plane circles down where it is."""
        if not self._plane:
            result, _ = self._set_mode(self.modes["LAND"])
            return result, self._out.take()
        if not self.airborne:
            return M.MAV_RESULT_FAILED, self._out.take()
        s = self.state
        self.target = (s.n_m, s.e_m, 0.0)
        self.target_source = "land"
        self.phase = "landing"
        self._out.text("Landing", key="land", min_gap_s=0.0)
        return M.MAV_RESULT_ACCEPTED, self._out.take()

    def change_speed(self, speed_type: float, speed_mps: float, throttle_pct: float) -> Outcome:
        """MAV_CMD_DO_CHANGE_SPEED (params 1-3), answered as ArduPilot does (module docstring;
        ``Plane::do_change_speed``, ArduCopter's ``handle_MAV_CMD_DO_CHANGE_SPEED``)."""
        return self._change_speed(speed_type, speed_mps, throttle_pct), self._out.take()

    def _change_speed(self, speed_type: float, v: float, throttle_pct: float) -> int:
        result, speed, why = speed_command(self._plane, self.mode_name, self.params,
                                           speed_type, v, throttle_pct)
        if speed is not KEEP:
            self.speed_mps = speed
        if why:
            self._out.text(why, key="speed", min_gap_s=0.0)
        return result

    def airspeed_mps(self) -> float:
        """The plane's airspeed now: the commanded one, else AIRSPEED_CRUISE."""
        return self.speed_mps if self.speed_mps is not None else self.params["AIRSPEED_CRUISE"]

    def copter_speed_mps(self) -> float:
        """The copter's horizontal speed limit now: the commanded one, else WPNAV_SPEED."""
        return self.speed_mps if self.speed_mps is not None else \
            self.params["WPNAV_SPEED"] / 100.0

    # ------------------------------------------------------------------ targets (Navigator)
    def new_target(self, north_m: float, east_m: float, rel_alt_m: float,
                   source: str) -> None:
        """Fly to ``(north_m, east_m)`` from home at ``rel_alt_m`` above home, on a leg that
        starts here; a lockstep hold is released (a copter's takeoff ends: it goes there). A
        copter that starts waypoint navigation here (its target came from elsewhere: the
        takeoff, a hold) flies WPNAV_SPEED again: ArduCopter's GUIDED starts its waypoint
        controller with the parameter's speed, so a DO_CHANGE_SPEED given before is lost."""
        if not self._plane and source in _WAYPOINT_NAV and \
                self.target_source not in _WAYPOINT_NAV:
            self.speed_mps = None
        self.target = (north_m, east_m, rel_alt_m)
        self.target_source = source
        self.target_reached = False
        self._leg_from = (self.state.n_m, self.state.e_m)
        self._out.signal(Signal.RELEASE)
        if self.phase == "takeoff" and not self._plane:
            self.phase = "air"

    def change_target_alt(self, rel_alt_m: float) -> None:
        """The target's altitude above home only (no target: nothing)."""
        if self.target is not None:
            n, e, _ = self.target
            self.target = (n, e, rel_alt_m)

    def enter_guided(self) -> None:
        """Switch to GUIDED (always supported: no refusal to report)."""
        self._set_mode(self.modes["GUIDED"])

    # ------------------------------------------------------------------ AUTO's pilot
    def mission_changed(self) -> Events:
        """A new mission was stored: it starts again from item 1 (at once in AUTO)."""
        self.mission.reset()
        if self._mode_name == "AUTO":
            self.mission.start(self)
        return self._out.take()

    def fly_to(self, lat: float | None, lon: float | None, rel_alt_m: float,
               source: str) -> None:
        """A mission's navigation target (:class:`~sitl_sim.vehicle.auto.Pilot`): None
        lat/lon is here (``mission-rtl``: home), a NaN altitude the current one
        (``mission-rtl``: RTL_ALTITUDE or higher)."""
        s = self.state
        alt = max(s.alt_rel_m, 0.0)
        if source == "mission-rtl":
            self._leg_from = (s.n_m, s.e_m)
            self.target = (0.0, 0.0, max(alt, self.params["RTL_ALTITUDE"]))
            self.target_source, self.target_reached = source, False
            return
        rel = alt if math.isnan(rel_alt_m) else rel_alt_m
        if lat is None or lon is None:
            lat, lon = self.geo.to_latlon(s.n_m, s.e_m)
        n, e = self.geo.to_ne(lat, lon)
        self.new_target(n, e, rel, source)

    def start_takeoff(self, alt_m: float) -> None:
        self._start_takeoff(self.params["TKOFF_ALT"] if math.isnan(alt_m) else alt_m)

    def land_here(self) -> None:
        if self._plane:
            self.land()
        else:
            s = self.state
            self.target = (s.n_m, s.e_m, 0.0)
            self.target_source, self.phase = "land", "landing"

    def mission_speed(self, speed_type: float, speed_mps: float) -> None:
        self._change_speed(speed_type, speed_mps, -1.0)

    def mission_complete(self) -> None:
        if self._plane:
            self._out.text("Mission complete, changing mode to RTL", min_gap_s=0.0)
            self._set_mode(self.modes["RTL"])
        else:
            self._out.text("Mission complete", min_gap_s=0.0)

    def rel_alt(self, alt: float, frame: int) -> float | None:
        return self.fence.rel_alt(alt, frame)

    def loiter_period_s(self) -> float:
        return 2.0 * math.pi * self.params["WP_LOITER_RAD"] / self.airspeed_mps() \
            if self._plane else 10.0

    def text(self, text: str) -> None:
        self._out.text(text, M.MAV_SEVERITY_WARNING)

    # ------------------------------------------------------------------ supervision
    def supervise(self, t_s: float) -> Events:
        """GPS fix and home after the warm-up (sim ``t_s`` since boot)."""
        if self._mode_name == "AUTO":
            self.mission.tick(t_s, self)
        if not self.gps_ok and t_s >= self.cfg.gps_warmup_s:
            self.gps_ok = True
            self.home_set = True
            self.plans.set_home(self.home_lat, self.home_lon, self.home_alt_m)
            self._out.text("GPS 1: detected 3D fix; home set", key="gps", min_gap_s=0.0)
            self._out.signal(Signal.HOME_SET)
        return self._out.take()

    def _on_reached(self) -> None:
        self.target_reached = True
        self._out.signal(Signal.REACHED)
        if self._mode_name == "AUTO":
            self.mission.reached(self)
        if (self.cfg.lockstep and self._mode_name == "GUIDED"
                and self.target_source in ("setpoint", "reposition")):
            self._out.signal(Signal.HOLD)

    # ------------------------------------------------------------------ physics step
    def step(self, dt_s: float) -> Events:
        """Fly ``dt_s`` sim seconds (nothing moves on the ground)."""
        self.battery.capacity_mah = self.params["BATT_CAPACITY"]
        self.battery.step(dt_s, self.armed, self.airborne)
        if self.airborne:
            if self._plane:
                self._step_plane(dt_s)
            else:
                self._step_copter(dt_s)
        return self._out.take()

    def _step_plane(self, dt_s: float) -> None:
        s, p = self.state, self.params
        v = self.airspeed_mps()
        w_max = G_MPS2 * math.tan(math.radians(p["ROLL_LIMIT_DEG"])) / v
        r_loiter = self.guided.loiter_radius_m or p["WP_LOITER_RAD"]
        course_des, alt_des = s.yaw_rad, s.alt_rel_m
        if self.phase == "takeoff":
            alt_des = self.takeoff_alt_m
            if s.alt_rel_m >= self.takeoff_alt_m - 0.5:
                self.phase = "air"
                if self.target is None:  # then circle a point ahead
                    self.target = (s.n_m + r_loiter * math.cos(s.yaw_rad),
                                   s.e_m + r_loiter * math.sin(s.yaw_rad), self.takeoff_alt_m)
                    self.target_source = "takeoff"
                self._out.text("Takeoff complete", key="tkdone", min_gap_s=0.0)
                if self._mode_name == "AUTO":
                    self.mission.takeoff_done(self)
        elif self.target is not None and self._mode_name != "MANUAL":
            cn, ce, alt_des = self.target
            dn, de = s.n_m - cn, s.e_m - ce
            if not self.target_reached and self.target_source in FLY_TO:
                # ArduPlane GUIDED/RTL: fly *to* the point; reached is checked after the
                # move (below), then it loiters around the point
                course_des = pursuit_course(s, -dn, -de, v / w_max)
            else:
                course_des = loiter_course(s, dn, de, r_loiter)
        plane_move(s, course_des, alt_des, self.phase == "landing", v, w_max,
                   self.cfg.climb_rate_mps, self.cfg.sink_rate_mps, dt_s)
        tg = self.target
        if (not self.target_reached and tg is not None and self.phase == "air"
                and self.target_source in FLY_TO and self._mode_name != "MANUAL"):
            # reached within WP_RADIUS, or past the finish line through the point
            cn, ce, _ = tg
            dn, de = s.n_m - cn, s.e_m - ce
            sn, se = self._leg_from
            passed = (dn * (cn - sn) + de * (ce - se)) > 0.0
            if math.hypot(dn, de) <= p["WP_RADIUS"] or passed:
                self._on_reached()
        if s.alt_rel_m <= 0.0 and self.phase == "landing":
            self._touchdown()

    def _step_copter(self, dt_s: float) -> None:
        s, p = self.state, self.params
        tn, te, talt = self.target if self.target is not None else (s.n_m, s.e_m, s.alt_rel_m)
        if self.target_reached and (self._mode_name == "RTL"
                                    or self.target_source == "mission-rtl"):
            talt = 0.0
            self.phase = "landing"
        d = copter_move(s, tn, te, talt, self.phase == "landing", self.copter_speed_mps(),
                        p["WPNAV_ACCEL"] / 100.0, self.cfg.copter_climb_mps,
                        self.cfg.copter_descent_mps, dt_s)
        if self.phase == "takeoff" and s.alt_rel_m >= self.takeoff_alt_m - 0.2:
            self.phase = "air"
            self._out.text("Takeoff complete", key="tkdone", min_gap_s=0.0)
            if self._mode_name == "AUTO":
                self.mission.takeoff_done(self)
        if (not self.target_reached and self.target is not None
                and d <= p["WPNAV_RADIUS"] / 100.0
                and abs(talt - s.alt_rel_m) < 1.0 and self.phase == "air"):
            self._on_reached()
        if s.alt_rel_m <= 0.0 and self.phase == "landing":
            self._touchdown()

    def _touchdown(self) -> None:
        self.state.alt_rel_m = 0.0
        self._out.text("Landed", key="landed", min_gap_s=0.0)
        self._disarm("landed")
