"""AUTO mode: flying the stored mission, item by item, as ArduPilot's ``AP_Mission`` does.

:class:`MissionRunner` walks the mission of :class:`~sitl_sim.vehicle.plans.Plans` from
its current item, giving the autopilot one navigation target at a time through the small
:class:`Pilot` interface, and moves on when the autopilot reports the target reached (or
when a loiter's time is up, checked by :meth:`MissionRunner.tick` with sim time). Items:

* ``NAV_TAKEOFF``: climb to ``z`` from the ground (already flying: done at once);
* ``NAV_WAYPOINT``: fly to the point (lat/lon 0: where the vehicle is), reached by the
  autopilot's own rule (``WP_RADIUS`` or the finish line; ``WPNAV_RADIUS`` on a copter);
* ``NAV_LOITER_UNLIM``: circle / hold at the point for ever;
* ``NAV_LOITER_TIME`` (param1 s) and ``NAV_LOITER_TURNS`` (param1 turns, timed as that many
  circles of ``WP_LOITER_RAD`` at the cruise speed): hold there, then go on;
* ``NAV_RETURN_TO_LAUNCH``: home at ``RTL_ALTITUDE`` (a plane circles there, a copter lands);
* ``NAV_LAND``: land at the point (a plane circles down where it is);
* ``DO_CHANGE_SPEED``: the speed, as the command would set it; ``DO_JUMP``: back to item
  param1, param2 more times (-1: for ever).

At the end a plane switches to RTL ("Mission complete, changing mode to RTL", ArduPlane's
``exit_mission_callback``); a copter holds where it is (ArduCopter's mission-end loiter).
Altitudes: a relative or terrain frame is above home (the terrain is flat), a global one
is AMSL.
"""

from __future__ import annotations

import math
from typing import Protocol

from protocol.mavlink import mavlink2
from sitl_sim.vehicle.plans import MISSION, NAV_COMMANDS, PlanItem, Plans

M = mavlink2
#: DO_JUMPs followed in a row before the runner gives up (a jump loop with no navigation)
MAX_JUMPS_IN_A_ROW = 64


class Pilot(Protocol):
    """What the runner needs from the autopilot."""

    airborne: bool
    armed: bool

    def fly_to(self, lat: float | None, lon: float | None, rel_alt_m: float,
               source: str) -> None: ...

    def start_takeoff(self, alt_m: float) -> None: ...

    def land_here(self) -> None: ...

    def mission_speed(self, speed_type: float, speed_mps: float) -> None: ...

    def mission_complete(self) -> None: ...

    def rel_alt(self, alt: float, frame: int) -> float | None: ...

    def loiter_period_s(self) -> float: ...

    def text(self, text: str) -> None: ...


class MissionRunner:
    """Runs the stored mission in AUTO (see the module docstring)."""

    def __init__(self, plans: Plans) -> None:
        self.plans = plans
        self.current = 1  # the item flown now, or flown first
        self._chosen = False  # started, or an item made current, since the mission was stored
        self.state = M.MISSION_STATE_NOT_STARTED
        self.item: PlanItem | None = None
        self._hold_until_s: float | None = None
        self._jumps_left: dict[int, int] = {}
        self._t_s = 0.0

    def reset(self) -> None:
        """A new mission was stored: start again from item 1."""
        self.current = 1
        self._chosen = False
        self.state = M.MISSION_STATE_NOT_STARTED
        self.item = None
        self._hold_until_s = None
        self._jumps_left.clear()

    def set_current(self, seq: int, pilot: Pilot, running: bool) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: go on from ``seq``."""
        if not 1 <= seq < self.plans.count(MISSION):
            return False
        self.current = seq
        self._chosen = True
        self._jumps_left.clear()
        if running:
            self._run(pilot)
        return True

    def start(self, pilot: Pilot) -> str:
        """Entering AUTO: "" and the current item started, or why AUTO is refused."""
        if not self.plans.has_plan(MISSION):
            return "Mode change to AUTO failed: no mission"
        if self.state == M.MISSION_STATE_COMPLETE or self.current >= self.plans.count(MISSION):
            self.current = 1
            self._jumps_left.clear()
        if not pilot.armed:
            return ""  # it starts when armed (AUTO_OPTIONS: arm and take off in AUTO)
        if not pilot.airborne and not self._first_nav_is_takeoff():
            pilot.text("AutoMode: Missing Takeoff Cmd")
            return ""
        self.state = M.MISSION_STATE_ACTIVE
        self._chosen = True
        self._run(pilot)
        return ""

    @property
    def reported_seq(self) -> int:
        """MISSION_CURRENT's ``seq``: the current item, but 0 for a stored mission that was
        neither started nor given a current item (ArduPilot's ``AP_Mission`` nav index)."""
        return self.current if self._chosen else 0

    def _first_nav_is_takeoff(self) -> bool:
        for seq in range(self.current, self.plans.count(MISSION)):
            it = self.plans.item(MISSION, seq)
            if it is not None and it.command in NAV_COMMANDS:
                return it.command == M.MAV_CMD_NAV_TAKEOFF
        return False

    def pause(self) -> None:
        """Leaving AUTO: the mission resumes from the current item next time."""
        if self.state == M.MISSION_STATE_ACTIVE:
            self.state = M.MISSION_STATE_PAUSED

    def reached(self, pilot: Pilot) -> None:
        """The autopilot reached the current navigation target."""
        it = self.item
        if it is None or self.state != M.MISSION_STATE_ACTIVE:
            return
        if it.command == M.MAV_CMD_NAV_LOITER_UNLIM or it.command == M.MAV_CMD_NAV_LAND:
            return
        if it.command in (M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_TURNS):
            if self._hold_until_s is None:
                dur = it.param1 if it.command == M.MAV_CMD_NAV_LOITER_TIME else (
                    it.param1 * pilot.loiter_period_s())
                self._hold_until_s = self._t_s + max(0.0, dur)
            return
        if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return  # the autopilot circles home (plane) or lands (copter)
        self._advance(pilot)

    def tick(self, t_s: float, pilot: Pilot) -> None:
        """Sim time ``t_s``: ends a timed loiter."""
        self._t_s = t_s
        if (self._hold_until_s is not None and t_s >= self._hold_until_s
                and self.state == M.MISSION_STATE_ACTIVE):
            self._advance(pilot)

    def takeoff_done(self, pilot: Pilot) -> None:
        """The takeoff item's climb is complete."""
        if self.item is not None and self.item.command == M.MAV_CMD_NAV_TAKEOFF:
            self._advance(pilot)

    # ------------------------------------------------------------------ walking the items
    def _advance(self, pilot: Pilot) -> None:
        self.current += 1
        self._run(pilot)

    def _run(self, pilot: Pilot) -> None:
        """Start items from ``current`` until one navigates (or the mission ends)."""
        self._hold_until_s = None
        jumps = 0
        n = self.plans.count(MISSION)
        while self.current < n:
            it = self.plans.item(MISSION, self.current)
            assert it is not None
            if it.command == M.MAV_CMD_DO_JUMP:
                jumps += 1
                if jumps > MAX_JUMPS_IN_A_ROW:
                    break
                self._jump(it)
                continue
            if it.command == M.MAV_CMD_DO_CHANGE_SPEED:
                pilot.mission_speed(it.param1, it.param2)
                self.current += 1
                continue
            if it.command in NAV_COMMANDS and self._navigate(it, pilot):
                self.item = it
                return
            self.current += 1
        self.item = None
        self.state = M.MISSION_STATE_COMPLETE
        pilot.mission_complete()

    def _jump(self, it: PlanItem) -> None:
        target, repeat = int(it.param1), int(it.param2)
        left = self._jumps_left.get(it.seq, repeat)
        if left == 0 or not 1 <= target < self.plans.count(MISSION):
            self.current += 1
            return
        if left > 0:
            self._jumps_left[it.seq] = left - 1
        self.current = target

    def _navigate(self, it: PlanItem, pilot: Pilot) -> bool:
        """Start navigation item ``it``; False if it is already done (takeoff in the air)."""
        rel = pilot.rel_alt(it.z, it.frame)
        cmd = it.command
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if pilot.airborne or not pilot.armed:
                return False
            pilot.start_takeoff(rel if rel is not None and rel > 0 else math.nan)
            return True
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            pilot.fly_to(None, None, math.nan, "mission-rtl")
            return True
        if cmd == M.MAV_CMD_NAV_LAND:
            pilot.land_here()
            return True
        here = it.x == 0 and it.y == 0
        lat = None if here else it.lat_deg
        lon = None if here else it.lon_deg
        pilot.fly_to(lat, lon, rel if rel is not None else math.nan, "mission")
        return True
