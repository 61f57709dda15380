"""Guided targets from a companion computer or a GCS: DO_REPOSITION, "fly to here" mission
items and SET_POSITION_TARGET_GLOBAL_INT, with ArduPilot's rules (see
:mod:`~sitl_sim.vehicle.autopilot`, whose :class:`~sitl_sim.vehicle.autopilot.Autopilot`
mixes these in).
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from sitl_sim.vehicle.events import Events, Outcome
from sitl_sim.vehicle.fence import Fence

M = mavlink2
_NUMBERS = re.compile(r"[-+]?\d[\d.,eE+-]*")


def _shape(reason: str) -> str:
    """A refusal reason without its numbers: the STATUSTEXT rate-limit key."""
    return _NUMBERS.sub("#", reason)


class GuidedTargets:
    """The guided-target commands of :class:`~sitl_sim.vehicle.autopilot.Autopilot`."""

    if TYPE_CHECKING:
        airborne: bool
        fence: Fence
        mode_name: str
        modes: dict[str, int]
        setpoints_accepted: int
        setpoints_refused: int
        altitude_only_setpoints: int
        last_setpoint_s: float
        loiter_radius_m: float
        target: tuple[float, float, float] | None
        _plane: bool

        def _take(self) -> Events: ...
        def _text(self, text: str, severity: int = ..., key: str | None = ...,
                  min_gap_s: float = ...) -> None: ...
        def _set_mode(self, number: int) -> tuple[int, str]: ...
        def _new_target(self, lat: float, lon: float, rel_alt_m: float, source: str) -> None: ...
        def _same_target(self, lat: float, lon: float, rel: float, source: str) -> bool: ...

    def reposition(self, p: tuple[float, ...], frame: int) -> Outcome:
        """MAV_CMD_DO_REPOSITION by COMMAND_INT (``p``: params 1-4, x, y, z; x/y are
        degE7, z in ``frame``), as ArduPlane's ``handle_command_int_do_reposition``: a bad
        frame DENIED, not GUIDED without the CHANGE_MODE flag or outside the fence FAILED;
        param3 > 0 sets a plane's loiter radius."""
        return self._reposition(p, frame), self._take()

    def _reposition(self, p: tuple[float, ...], frame: int) -> int:
        lat, lon = p[4] * 1e-7, p[5] * 1e-7
        rel = self.fence.rel_alt(float(p[6]), frame)
        if rel is None:
            self._text(f"Reposition refused: frame {frame}", M.MAV_SEVERITY_WARNING,
                       key="repo-frame")
            self.setpoints_refused += 1
            return M.MAV_RESULT_DENIED
        if not self.airborne:
            self._text("Reposition refused: not flying", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_FAILED
        change_mode = math.isfinite(p[1]) and int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode_name != "GUIDED" and not change_mode:
            self._text("Reposition refused: not in GUIDED", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_FAILED
        why = self.fence.check(lat, lon, rel)
        if why:
            self.setpoints_refused += 1
            self._text(f"Reposition refused: {why}"[:50], M.MAV_SEVERITY_WARNING,
                       key="repo-" + _shape(why))
            return M.MAV_RESULT_FAILED
        if self.mode_name != "GUIDED":
            self._set_mode(self.modes["GUIDED"])
        if not self._same_target(lat, lon, rel, "reposition"):
            self._new_target(lat, lon, rel, "reposition")
        if self._plane and math.isfinite(p[2]) and p[2] > 0:
            self.loiter_radius_m = float(p[2])
        self.setpoints_accepted += 1
        return M.MAV_RESULT_ACCEPTED

    def guided_item(self, lat: float, lon: float, alt: float, frame: int) -> tuple[int, Events]:
        """A MISSION_ITEM_INT with ``current = 2`` ("fly to here"): a guided point in GUIDED
        only; returns the MAV_MISSION_RESULT for its MISSION_ACK (GCS_MAVLINK's
        ``handle_mission_item`` -> ``handle_guided_request``)."""
        rel = self.fence.rel_alt(alt, frame)
        if rel is None:
            return M.MAV_MISSION_UNSUPPORTED_FRAME, self._take()
        if self.mode_name != "GUIDED" or not self.airborne or self.fence.check(lat, lon, rel):
            self.setpoints_refused += 1
            return M.MAV_MISSION_ERROR, self._take()
        self._new_target(lat, lon, rel, "reposition")
        self.setpoints_accepted += 1
        return M.MAV_MISSION_ACCEPTED, self._take()

    def setpoint(self, lat: float, lon: float, alt: float, frame: int, type_mask: int,
                 t_s: float) -> Events:
        """A companion's SET_POSITION_TARGET_GLOBAL_INT (``lat``/``lon`` in degrees, ``alt``
        in ``frame``) received at sim ``t_s``. Outside GUIDED it is ignored (silently, as on
        ArduPilot: it is a message, not a command). A plane takes only its altitude; a
        copter flies to the point (the same point again changes nothing)."""
        if self.mode_name != "GUIDED":
            self.setpoints_refused += 1
            return self._take()
        if self._plane:
            return self._plane_altitude(alt, frame, type_mask)
        if type_mask & pm.POSITION_IGNORE_BITS:
            self.setpoints_refused += 1
            self._text("Setpoint refused: position-only supported", M.MAV_SEVERITY_WARNING,
                       key="sp-mask", min_gap_s=5.0)
            return self._take()
        rel = self.fence.rel_alt(alt, frame)
        why = "frame not supported" if rel is None else self.fence.check(lat, lon, rel)
        if not why and not self.airborne:
            why = "not flying"
        if why or rel is None:
            self.setpoints_refused += 1
            self._text(f"Setpoint refused: {why}"[:50], M.MAV_SEVERITY_WARNING,
                       key="sp-" + _shape(why), min_gap_s=2.0)
            return self._take()
        self.last_setpoint_s = t_s
        self.setpoints_accepted += 1
        if self._same_target(lat, lon, rel, "setpoint"):
            return self._take()  # the same setpoint again
        self._new_target(lat, lon, rel, "setpoint")
        return self._take()

    def _plane_altitude(self, alt: float, frame: int, type_mask: int) -> Events:
        """ArduPlane's global setpoint: latitude and longitude ignored, the altitude taken
        unless the Z bit is masked (``handle_change_alt_request``)."""
        self.altitude_only_setpoints += 1
        if type_mask & M.POSITION_TARGET_TYPEMASK_Z_IGNORE or not self.airborne:
            return self._take()
        rel = self.fence.rel_alt(alt, frame)
        if rel is None:
            self._text(f"Setpoint: bad frame {frame}", M.MAV_SEVERITY_WARNING,
                       key="sp-frame", min_gap_s=5.0)
            return self._take()
        if self.fence.check_alt(rel):
            self.setpoints_refused += 1
            return self._take()
        if self.target is not None:
            n, e, _ = self.target
            self.target = (n, e, rel)
        return self._take()

