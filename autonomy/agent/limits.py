"""The vehicle's limits the agent depends on: which parameters, and the preflight check.

Pure (no sockets, no clock). At connection the agent reads :func:`needed_params` of its
vehicle kind (PARAM_REQUEST_READ); :func:`check_pace` says whether the scenario's leg
pacing can be flown within them (a plane's airspeed must lie within ``AIRSPEED_MIN`` ..
``AIRSPEED_MAX``, as ``Plane::do_change_speed`` accepts it; a copter's within the
``WPNAV_SPEED`` its owner set), naming the parameter and the value it needs;
:func:`preflight` is that check for the parameters a vehicle answered. (The acceptance
radius is the mission's, :class:`protocol.mission.AreaAgentConfig`: in GUIDED an ArduPilot
plane circles its guided point at ``WP_LOITER_RAD`` and a copter flies to it; neither uses
its waypoint radius there.)

**Leg pacing** (``pace_legs``, on by default): in the paper's model (and the fast
simulation) every move, straight or diagonal, takes one step ``step_s``; a vehicle at a
constant speed needs ``sqrt(2)`` steps for a diagonal leg, so the targets would move and
the map would be predicted ~20 % longer per cell searched (measured: SITL found fewer
targets than the fast simulation). With each new target the agent therefore commands
``MAV_CMD_DO_CHANGE_SPEED`` to ``leg_m / step_s`` (40 m/s straight and 56.6 m/s
diagonal on the paper's 1 km cells and 25 s steps; the paper's UAVs fly 30-50 m/s),
capped at ``pace_speed_max_mps``, sent when the speed changes and again after a resume
or a reconnect. A refused command (``COMMAND_ACK`` not accepted) is counted in
``speed_refused`` and said by STATUSTEXT once; the vehicle then flies its own speed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from autonomy.agent.config import AgentConfig
from autonomy.core.planner import UavState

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


def leg_speed_mps(a: UavState, b: UavState, cell_m: float, step_s: float,
                  cap_mps: float) -> float:
    """The speed that flies the leg from cell ``a`` to cell ``b`` in one step (capped)."""
    return min(math.hypot(b.ix - a.ix, b.iy - a.iy) * cell_m / step_s, cap_mps)


@dataclass(frozen=True)
class Preflight:
    """What a vehicle's parameters say about flying the mission (:func:`preflight`)."""

    refused: tuple[str, ...]  # why the paced legs cannot be flown (empty: they can)


def preflight(kind: str, params: Mapping[str, float], cfg: AgentConfig, cell_m: float,
              step_s: float) -> Preflight:
    """The preflight of a ``kind`` vehicle with ``params`` on a grid of ``cell_m`` cells and
    ``step_s`` steps: the pace check (only with ``pace_legs``)."""
    why: list[str] = []
    if cfg.pace_legs:
        straight, diag = pace_speeds_mps(cell_m, step_s, cfg.pace_speed_max_mps)
        why = check_pace(kind, params, straight, diag)
    return Preflight(tuple(why))
