"""Guided targets from a companion computer or a GCS, answered with ArduPilot's rules.

:class:`GuidedTargets` is the part of the :class:`~sitl_sim.vehicle.autopilot.Autopilot`
that takes a guided point from a peer, in one of three ways:

* ``MAV_CMD_DO_REPOSITION`` by COMMAND_INT (:meth:`GuidedTargets.reposition`, ArduPlane's
  and ArduCopter's ``handle_command_int_do_reposition``): a bad frame DENIED; not in GUIDED
  without the CHANGE_MODE flag FAILED on a plane, DENIED on a copter; not flying or outside
  the fence FAILED; param3 > 0 sets a plane's loiter radius round the point (until the mode
  changes);
* a MISSION_ITEM_INT with ``current = 2``, "fly to here" (:meth:`GuidedTargets.mission_item`,
  GCS_MAVLINK's ``handle_mission_item`` -> ``handle_guided_request``): in GUIDED only;
* SET_POSITION_TARGET_GLOBAL_INT (:meth:`GuidedTargets.setpoint`): ignored outside GUIDED;
  a plane takes only its altitude (``GCS_MAVLINK_Plane::handle_set_position_target_global_int``),
  a copter flies to the position (position-only type masks).

The same point again (within 5 cm, from the same source) changes nothing: no new leg, no
lockstep release, as a repeated command on ArduPilot. The part keeps what is its own (the
accepted / refused / altitude-only counts, the time of the last accepted setpoint, the
plane's loiter radius); the navigation target is the autopilot's, which every mode sets,
and is read and set through the narrow :class:`Navigator` interface. Status texts and
lockstep releases go to the autopilot's :class:`~sitl_sim.vehicle.events.Outbox`, so one
answer carries them in the order they happened.
"""

from __future__ import annotations

import math
import re
from typing import Protocol

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from sitl_sim.vehicle.events import Events, Outbox, Outcome
from sitl_sim.vehicle.fence import Fence
from sitl_sim.vehicle.frame import LocalFrame

M = mavlink2
_NUMBERS = re.compile(r"[-+]?\d[\d.,eE+-]*")
#: a guided point within this of the current target (each axis, m) is the same point
SAME_POINT_M = 0.05


def _shape(reason: str) -> str:
    """A refusal reason without its numbers: the STATUSTEXT rate-limit key."""
    return _NUMBERS.sub("#", reason)


class Navigator(Protocol):
    """What the guided targets need from the autopilot that owns them."""

    @property
    def airborne(self) -> bool: ...

    @property
    def mode_name(self) -> str: ...

    @property
    def target(self) -> tuple[float, float, float] | None:
        """``(north_m, east_m, alt_rel_m)`` from home, or None."""

    @property
    def target_source(self) -> str: ...

    def enter_guided(self) -> None:
        """Switch to GUIDED."""

    def new_target(self, north_m: float, east_m: float, rel_alt_m: float,
                   source: str) -> None:
        """Fly to this point (north/east metres from home, altitude above home) from here."""

    def change_target_alt(self, rel_alt_m: float) -> None:
        """Keep the target's position, change its altitude above home."""


class GuidedTargets:
    """The guided-target commands of one autopilot (see the module docstring).

    ``nav`` is the autopilot; ``fence`` checks each point; ``geo`` converts lat/lon to
    north/east; ``plane`` selects ArduPlane's rules (else ArduCopter's); ``out`` is the
    autopilot's outbox.
    """

    def __init__(self, nav: Navigator, fence: Fence, geo: LocalFrame, plane: bool,
                 out: Outbox) -> None:
        self._nav = nav
        self._fence = fence
        self._geo = geo
        self._plane = plane
        self._out = out
        self.setpoints_accepted = 0
        self.setpoints_refused = 0
        self.altitude_only_setpoints = 0  # a plane's global setpoints: altitude taken only
        self.last_setpoint_s = -1.0  # sim time of the last accepted setpoint (copter)
        self.loiter_radius_m = 0.0  # DO_REPOSITION's param3 (0: WP_LOITER_RAD)

    def mode_changed(self) -> None:
        """The mode changed: the plane loiters at WP_LOITER_RAD again (ArduPlane)."""
        self.loiter_radius_m = 0.0

    # ------------------------------------------------------------------ DO_REPOSITION
    def reposition(self, p: tuple[float, ...], frame: int) -> Outcome:
        """MAV_CMD_DO_REPOSITION by COMMAND_INT (``p``: params 1-4, x, y, z; x/y are
        degE7, z in ``frame``), as ``handle_command_int_do_reposition``: a bad frame DENIED,
        not GUIDED without the CHANGE_MODE flag FAILED (a copter: DENIED), outside the fence
        FAILED; param3 > 0 sets a plane's loiter radius."""
        return self._reposition(p, frame), self._out.take()

    def _reposition(self, p: tuple[float, ...], frame: int) -> int:
        nav, fence = self._nav, self._fence
        lat, lon = p[4] * 1e-7, p[5] * 1e-7
        rel = fence.rel_alt(float(p[6]), frame)
        if rel is None:
            self._out.text(f"Reposition refused: frame {frame}", M.MAV_SEVERITY_WARNING,
                           key="repo-frame")
            self.setpoints_refused += 1
            return M.MAV_RESULT_DENIED
        if not nav.airborne:
            self._out.text("Reposition refused: not flying", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_FAILED
        change_mode = math.isfinite(p[1]) and int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if nav.mode_name != "GUIDED" and not change_mode:
            self._out.text("Reposition refused: not in GUIDED", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_FAILED if self._plane else M.MAV_RESULT_DENIED
        why = fence.check(lat, lon, rel)
        if why:
            self.setpoints_refused += 1
            self._out.text(f"Reposition refused: {why}", M.MAV_SEVERITY_WARNING,
                           key="repo-" + _shape(why))
            return M.MAV_RESULT_FAILED
        if nav.mode_name != "GUIDED":
            nav.enter_guided()
        n, e = self._geo.to_ne(lat, lon)
        if not self._same_target(n, e, rel, "reposition"):
            nav.new_target(n, e, rel, "reposition")
        if self._plane and math.isfinite(p[2]) and p[2] > 0:
            self.loiter_radius_m = float(p[2])
        self.setpoints_accepted += 1
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ "fly to here"
    def mission_item(self, lat: float, lon: float, alt: float, frame: int) -> tuple[int, Events]:
        """A MISSION_ITEM_INT with ``current = 2`` ("fly to here"; ``lat``/``lon`` in
        degrees, ``alt`` in ``frame``): a guided point in GUIDED only; returns the
        MAV_MISSION_RESULT for its MISSION_ACK."""
        nav, fence = self._nav, self._fence
        rel = fence.rel_alt(alt, frame)
        if rel is None:
            return M.MAV_MISSION_UNSUPPORTED_FRAME, self._out.take()
        if nav.mode_name != "GUIDED" or not nav.airborne or fence.check(lat, lon, rel):
            self.setpoints_refused += 1
            return M.MAV_MISSION_ERROR, self._out.take()
        n, e = self._geo.to_ne(lat, lon)
        nav.new_target(n, e, rel, "reposition")
        self.setpoints_accepted += 1
        return M.MAV_MISSION_ACCEPTED, self._out.take()

    # ------------------------------------------------------------------ global setpoints
    def setpoint(self, lat: float, lon: float, alt: float, frame: int, type_mask: int,
                 t_s: float) -> Events:
        """A companion's SET_POSITION_TARGET_GLOBAL_INT (``lat``/``lon`` in degrees, ``alt``
        in ``frame``) received at sim ``t_s``. Outside GUIDED it is ignored (silently, as on
        ArduPilot: it is a message, not a command). A plane takes only its altitude; a
        copter flies to the point (the same point again changes nothing)."""
        nav, fence = self._nav, self._fence
        if nav.mode_name != "GUIDED":
            self.setpoints_refused += 1
            return self._out.take()
        if self._plane:
            return self._plane_altitude(alt, frame, type_mask)
        if type_mask & pm.POSITION_IGNORE_BITS:
            self.setpoints_refused += 1
            self._out.text("Setpoint refused: position-only supported",
                           M.MAV_SEVERITY_WARNING, key="sp-mask", min_gap_s=5.0)
            return self._out.take()
        rel = fence.rel_alt(alt, frame)
        why = "frame not supported" if rel is None else fence.check(lat, lon, rel)
        if not why and not nav.airborne:
            why = "not flying"
        if why or rel is None:
            self.setpoints_refused += 1
            self._out.text(f"Setpoint refused: {why}", M.MAV_SEVERITY_WARNING,
                           key="sp-" + _shape(why), min_gap_s=2.0)
            return self._out.take()
        self.last_setpoint_s = t_s
        self.setpoints_accepted += 1
        n, e = self._geo.to_ne(lat, lon)
        if not self._same_target(n, e, rel, "setpoint"):
            nav.new_target(n, e, rel, "setpoint")
        return self._out.take()

    def _plane_altitude(self, alt: float, frame: int, type_mask: int) -> Events:
        """ArduPlane's global setpoint: latitude and longitude ignored, the altitude taken
        unless the Z bit is masked (``handle_change_alt_request``)."""
        nav, fence = self._nav, self._fence
        self.altitude_only_setpoints += 1
        if type_mask & M.POSITION_TARGET_TYPEMASK_Z_IGNORE or not nav.airborne:
            return self._out.take()
        rel = fence.rel_alt(alt, frame)
        if rel is None:
            self._out.text(f"Setpoint: bad frame {frame}", M.MAV_SEVERITY_WARNING,
                           key="sp-frame", min_gap_s=5.0)
            return self._out.take()
        if fence.check_alt(rel):
            self.setpoints_refused += 1
            return self._out.take()
        nav.change_target_alt(rel)
        return self._out.take()

    def _same_target(self, north_m: float, east_m: float, rel_alt_m: float,
                     source: str) -> bool:
        """The current target again (within :data:`SAME_POINT_M`, from ``source``)."""
        tg = self._nav.target
        if tg is None or self._nav.target_source != source:
            return False
        return (abs(tg[0] - north_m) < SAME_POINT_M and abs(tg[1] - east_m) < SAME_POINT_M
                and abs(tg[2] - rel_alt_m) < SAME_POINT_M)
