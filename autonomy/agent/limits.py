"""The vehicle's limits the agent depends on: which parameters, the preflight check, the fit.

Pure (no sockets, no clock). At connection the agent reads :func:`needed_params` of its
vehicle kind (PARAM_REQUEST_READ); :func:`check_pace` says whether the scenario's leg
pacing can be flown within them (a plane's airspeed must lie within ``AIRSPEED_MIN`` ..
``AIRSPEED_MAX``, as ``Plane::do_change_speed`` accepts it; a copter's within the
``WPNAV_SPEED`` its owner set), naming the parameter and the value it needs; and
:func:`fit_acceptance_m` widens the acceptance radius to the vehicle's own waypoint radius,
inside which the autopilot already counts the point reached (and a plane starts circling).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

#: parameters read at connection, per vehicle kind
PLANE_PARAMS = ("AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE", "WP_RADIUS", "WP_LOITER_RAD")
COPTER_PARAMS = ("WPNAV_SPEED", "WPNAV_RADIUS")


def needed_params(kind: str) -> tuple[str, ...]:
    """Parameter names the agent reads from a ``kind`` ("plane" | "copter") vehicle."""
    return PLANE_PARAMS if kind == "plane" else COPTER_PARAMS


def pace_speeds_mps(cell_m: float, step_s: float, cap_mps: float) -> tuple[float, float]:
    """``(straight, diagonal)`` paced leg speeds: one cell (or sqrt 2) per step, the
    diagonal capped at ``cap_mps``."""
    straight = cell_m / step_s
    return min(straight, cap_mps), min(math.sqrt(2.0) * straight, cap_mps)


def check_pace(kind: str, params: Mapping[str, float], straight_mps: float,
               diagonal_mps: float) -> list[str]:
    """Why the paced legs cannot be flown with ``params`` (empty: they can). Each reason
    names the parameter and the value it needs."""
    why: list[str] = []
    if kind == "plane":
        lo, hi = params.get("AIRSPEED_MIN"), params.get("AIRSPEED_MAX")
        if lo is not None and straight_mps < lo:
            why.append(f"AIRSPEED_MIN is {lo:g} m/s; the straight legs need <= "
                       f"{math.floor(straight_mps * 10) / 10:g}")
        if hi is not None and diagonal_mps > hi:
            why.append(f"AIRSPEED_MAX is {hi:g} m/s; the diagonal legs need >= "
                       f"{math.ceil(diagonal_mps * 10) / 10:g}")
    else:
        v = params.get("WPNAV_SPEED")
        if v is not None and diagonal_mps > v / 100.0:
            why.append(f"WPNAV_SPEED is {v:g} cm/s; the diagonal legs need >= "
                       f"{math.ceil(diagonal_mps * 100):d}")
    return why


def fit_acceptance_m(kind: str, params: Mapping[str, float], acceptance_m: float) -> float:
    """The acceptance radius to use: at least the vehicle's own waypoint radius
    (``WP_RADIUS`` m for a plane, ``WPNAV_RADIUS`` cm for a copter)."""
    if kind == "plane":
        r = params.get("WP_RADIUS")
    else:
        r = params.get("WPNAV_RADIUS")
        r = None if r is None else r / 100.0
    return acceptance_m if r is None or not math.isfinite(r) else max(acceptance_m, float(r))
