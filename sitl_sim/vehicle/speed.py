"""``MAV_CMD_DO_CHANGE_SPEED`` as ArduPilot answers it: the result, and the speed to fly.

Pure. The rules, read in ArduPilot's source:

* **Plane** (``GCS_MAVLINK_Plane::handle_command_DO_CHANGE_SPEED``, ``Plane::do_change_speed``):
  only in GUIDED (and AUTO, not simulated) -- else FAILED; an airspeed (type 0) within
  ``AIRSPEED_MIN`` .. ``AIRSPEED_MAX`` inclusive is taken ("Set airspeed N m/s"), -2 goes
  back to ``AIRSPEED_CRUISE``; a ground speed (type 1) sets a minimum ground speed and is
  always ACCEPTED ("Set groundspeed N"; no wind here: no effect); a throttle (param 3) in
  (0, 100] is ACCEPTED ("Set throttle N"; no throttle model here); anything else is FAILED,
  silently -- never DENIED.
* **Copter** (ArduCopter 4.6's ``handle_MAV_CMD_DO_CHANGE_SPEED``): a speed that is not
  > 0 is FAILED; type > 2.9 sets the descent speed, > 1.9 the climb speed, anything else
  (air or ground speed) the horizontal speed (no upper clamp, the WPNAV_SPEED parameter
  unchanged), each ACCEPTED in GUIDED, AUTO and RTL (the modes whose ``set_speed_*`` take
  it) and FAILED in the others; no text.
"""

from __future__ import annotations

import enum
import math
from typing import Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_sim.vehicle.params import ParamTable

M = mavlink2


class _Keep(enum.Enum):
    KEEP = "keep"


#: "leave the commanded speed as it is" (the speed to fly is unchanged)
KEEP = _Keep.KEEP
#: a commanded speed (m/s), None (the parameter's) or :data:`KEEP`
Speed = float | None | Literal[_Keep.KEEP]


def speed_command(plane: bool, mode: str, params: ParamTable,
                  speed_type: float, v: float,
                  throttle_pct: float) -> tuple[int, Speed, str]:
    """``(MAV_RESULT, speed, text)``: ``speed`` the commanded speed to fly from now (None:
    the parameter's; :data:`KEEP`: unchanged), ``text`` what ArduPilot says ("" for
    nothing)."""
    kind = int(speed_type) if math.isfinite(speed_type) else -1
    if plane:
        if mode != "GUIDED":
            return M.MAV_RESULT_FAILED, KEEP, ""
        lo, hi = params["AIRSPEED_MIN"], params["AIRSPEED_MAX"]
        if kind == M.SPEED_TYPE_AIRSPEED:
            if v == -2.0:
                return M.MAV_RESULT_ACCEPTED, None, ""
            if math.isfinite(v) and lo <= v <= hi:
                return M.MAV_RESULT_ACCEPTED, float(v), f"Set airspeed {int(v)} m/s"
        elif kind == M.SPEED_TYPE_GROUNDSPEED:
            return M.MAV_RESULT_ACCEPTED, KEEP, \
                f"Set groundspeed {int(v) if math.isfinite(v) and v > 0 else 0}"
        if math.isfinite(throttle_pct) and 0 < throttle_pct <= 100:
            return M.MAV_RESULT_ACCEPTED, KEEP, f"Set throttle {int(throttle_pct)}"
        return M.MAV_RESULT_FAILED, KEEP, ""
    if not (math.isfinite(v) and v > 0):
        return M.MAV_RESULT_FAILED, KEEP, ""
    if mode not in ("GUIDED", "AUTO", "RTL"):
        return M.MAV_RESULT_FAILED, KEEP, ""
    if speed_type > 1.9:  # climb (2) or descent (> 2.9): no vertical speed model here
        return M.MAV_RESULT_ACCEPTED, KEEP, ""
    return M.MAV_RESULT_ACCEPTED, float(v), ""
