"""The vehicle's stored plans: mission, fence and rally items, checked as ArduPilot checks them.

:class:`Plans` holds one list of :class:`PlanItem` per ``MAV_MISSION_TYPE`` and the plan's
opaque id (:func:`plan_id`). It is plain data and rules, with no sockets and no clock; the
transfer protocol (:mod:`~sitl_sim.vehicle.plan_transfer`) feeds it items and stores them
once an upload is complete. The rules follow ArduPilot:

* **mission** (``AP_Mission``, ``MissionItemProtocol_Waypoints``): item 0 is home, and is
  always there: an empty mission downloads as 1 item, and clearing keeps it. An upload's
  item 0 is taken as a placeholder; a download answers the vehicle's home there once it is
  set (zeros before), and every item in ArduPilot's download frame
  (:attr:`PlanItem.download_frame`). Each item is checked on arrival: a command this
  simulator does not fly is ``MAV_MISSION_UNSUPPORTED``; a navigation command in a frame
  other than the global ones is ``MAV_MISSION_UNSUPPORTED_FRAME``; a latitude or longitude
  out of range is ``MAV_MISSION_INVALID_PARAM5_X`` / ``..._PARAM6_Y``; a NaN altitude
  ``..._PARAM7``.
* **fence** (``MissionItemProtocol_Fence``, ``AC_PolyFence_loader``): the polygon vertex,
  circle and return-point commands in a global frame, param1 finite (a vertex count of
  0-255); the whole fence is validated when complete (each polygon's vertices consecutive,
  with the same count, at least 3; circle radii positive; at most one return point) and a
  bad one is ``MAV_MISSION_ERROR`` with the previous fence kept.
* **rally** (``MissionItemProtocol_Rally``): ``MAV_CMD_NAV_RALLY_POINT`` in a global frame.

Each type holds at most :data:`MAX_ITEMS` items (``MAV_MISSION_NO_SPACE`` beyond).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import Any

from protocol.mavlink import mavlink2

M = mavlink2
MISSION = M.MAV_MISSION_TYPE_MISSION
FENCE = M.MAV_MISSION_TYPE_FENCE
RALLY = M.MAV_MISSION_TYPE_RALLY
TYPES = (MISSION, FENCE, RALLY)
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
#: storage of the simulated board, items per plan type (a Cube's FRAM holds ~700 waypoints)
MAX_ITEMS = {MISSION: 700, FENCE: 256, RALLY: 50}

GLOBAL_FRAMES = frozenset({
    M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
#: navigation commands the mission runner flies (position in x/y/z)
NAV_COMMANDS = frozenset({
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TURNS,
    M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_TAKEOFF,
})
#: other mission commands it takes (DO_CHANGE_SPEED acts; DO_JUMP jumps)
DO_COMMANDS = frozenset({M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_JUMP})
FENCE_POLY_IN = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
FENCE_POLY_OUT = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
FENCE_CIRCLE_IN = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
FENCE_CIRCLE_OUT = M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
FENCE_RETURN = M.MAV_CMD_NAV_FENCE_RETURN_POINT
FENCE_COMMANDS = frozenset({FENCE_POLY_IN, FENCE_POLY_OUT, FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT,
                            FENCE_RETURN})
#: the mission commands ArduPilot stores with a position (``AP_Mission::stored_in_location``)
_LOCATED = NAV_COMMANDS - {M.MAV_CMD_NAV_RETURN_TO_LAUNCH}
#: an ``_INT`` frame's float twin (what a download says)
_FLOAT_FRAME = {M.MAV_FRAME_GLOBAL_INT: M.MAV_FRAME_GLOBAL,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: M.MAV_FRAME_GLOBAL_TERRAIN_ALT}
_ITEM = struct.Struct("<HHBffffiif")


@dataclass(frozen=True)
class PlanItem:
    """One stored item, as MISSION_ITEM_INT carries it (``x``/``y`` degE7, ``z`` in
    ``frame``; params per the command's definition)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    @classmethod
    def from_msg(cls, msg: Any) -> PlanItem:
        """From a MISSION_ITEM_INT, or a MISSION_ITEM (float degrees, converted)."""
        x, y = msg.x, msg.y
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM:
            x, y = _deg_e7(x), _deg_e7(y)
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                   int(msg.autocontinue), float(msg.param1), float(msg.param2),
                   float(msg.param3), float(msg.param4), int(x), int(y), float(msg.z),
                   int(msg.mission_type))

    @property
    def download_frame(self) -> int:
        """The frame a download gives: ArduPilot keeps an item's position and altitude kind,
        not its MAVLink frame, so it answers ``MAV_FRAME_GLOBAL``, ``..._RELATIVE_ALT`` or
        ``..._TERRAIN_ALT`` (never the ``_INT`` ones); a mission command without a position
        (RTL, DO_*) and every fence item ``MAV_FRAME_GLOBAL``."""
        if self.mission_type == FENCE or (self.mission_type == MISSION
                                          and self.command not in _LOCATED):
            return M.MAV_FRAME_GLOBAL
        return _FLOAT_FRAME.get(self.frame, self.frame)

    def to_item_int(self, target_system: int, target_component: int) -> Any:
        return M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.download_frame, self.command,
            self.current, self.autocontinue, self.param1, self.param2, self.param3,
            self.param4, self.x, self.y, self.z, self.mission_type)

    def to_item(self, target_system: int, target_component: int) -> Any:
        """As a (deprecated, float) MISSION_ITEM, for a MISSION_REQUEST."""
        return M.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.download_frame, self.command,
            self.current, self.autocontinue, self.param1, self.param2, self.param3,
            self.param4, self.x * 1e-7, self.y * 1e-7, self.z, self.mission_type)

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7


def _deg_e7(v: float) -> int:
    """Float degrees to degE7 (out-of-range values saturate, and are refused later)."""
    if not math.isfinite(v):
        return 2**31 - 1
    return max(-(2**31), min(2**31 - 1, int(round(v * 1e7))))


def _lat_ok(x: int) -> bool:
    return -900_000_000 <= x <= 900_000_000


def _lon_ok(y: int) -> bool:
    return -1_800_000_000 <= y <= 1_800_000_000


def check_item(item: PlanItem) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT refusing ``item`` on arrival."""
    t = item.mission_type
    if t == MISSION:
        if item.seq == 0:
            return M.MAV_MISSION_ACCEPTED  # the home placeholder (module docstring)
        if item.command in DO_COMMANDS:
            return M.MAV_MISSION_ACCEPTED
        if item.command not in NAV_COMMANDS:
            return M.MAV_MISSION_UNSUPPORTED
        return _check_position(item)
    if t == FENCE:
        if item.frame not in GLOBAL_FRAMES:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        if not math.isfinite(item.param1):
            return M.MAV_MISSION_INVALID_PARAM1
        if item.command not in FENCE_COMMANDS:
            return M.MAV_MISSION_UNSUPPORTED
        if item.command in (FENCE_POLY_IN, FENCE_POLY_OUT) and not 0 <= item.param1 <= 255:
            return M.MAV_MISSION_INVALID_PARAM1
        return _check_latlon(item)
    if t == RALLY:
        if item.command != M.MAV_CMD_NAV_RALLY_POINT:
            return M.MAV_MISSION_UNSUPPORTED
        return _check_position(item)
    return M.MAV_MISSION_UNSUPPORTED


def _check_position(item: PlanItem) -> int:
    if item.frame not in GLOBAL_FRAMES:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if not math.isfinite(item.z):
        return M.MAV_MISSION_INVALID_PARAM7
    return _check_latlon(item)


def _check_latlon(item: PlanItem) -> int:
    if not _lat_ok(item.x):
        return M.MAV_MISSION_INVALID_PARAM5_X
    if not _lon_ok(item.y):
        return M.MAV_MISSION_INVALID_PARAM6_Y
    return M.MAV_MISSION_ACCEPTED


def check_fence(items: list[PlanItem]) -> str:
    """"" if ``items`` make a valid fence, else why not (``AC_PolyFence_loader``'s checks)."""
    i, returns = 0, 0
    while i < len(items):
        it = items[i]
        if it.command in (FENCE_POLY_IN, FENCE_POLY_OUT):
            n = int(it.param1)
            if n < 3:
                return f"fence item {i}: polygon of {n} vertices (needs 3)"
            if i + n > len(items):
                return f"fence item {i}: polygon of {n} vertices runs past the end"
            for j in range(i, i + n):
                o = items[j]
                if o.command != it.command or int(o.param1) != n:
                    return f"fence item {j}: vertex {j - i} of a {n}-vertex polygon differs"
            i += n
            continue
        if it.command in (FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT) and not it.param1 > 0:
            return f"fence item {i}: circle radius {it.param1:g} m"
        if it.command == FENCE_RETURN:
            returns += 1
            if returns > 1:
                return f"fence item {i}: a second return point"
        i += 1
    return ""


def fence_total(items: list[PlanItem]) -> int:
    """ArduPilot's ``FENCE_TOTAL`` for a stored fence (``AC_PolyFence_loader::write_fence``):
    the polygons' vertices and the circles, plus 2, or 0 below 3; an ``AP_Int8``, so it wraps
    as one."""
    n = sum(1 for it in items if it.command in (FENCE_POLY_IN, FENCE_POLY_OUT,
                                                FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT))
    total = n + 2 if n >= 3 else 0
    return (total + 128) % 256 - 128


def plan_id(items: list[PlanItem]) -> int:
    """The opaque id of a plan: CRC-32 of its items' content (not of a mission's home item,
    which changes with home), never 0 for a stored plan; 0 for none."""
    body = [it for it in items if not (it.mission_type == MISSION and it.seq == 0)]
    if not body:
        return 0
    crc = 0
    for it in body:
        crc = zlib.crc32(_ITEM.pack(it.seq, it.command, it.frame, it.param1, it.param2,
                                    it.param3, it.param4, it.x, it.y, it.z), crc)
    return crc or 1


class Plans:
    """The stored plans of one vehicle, by MAV_MISSION_TYPE (see the module docstring)."""

    def __init__(self) -> None:
        self._items: dict[int, list[PlanItem]] = {t: [] for t in TYPES}
        self._items[MISSION] = [_HOME0]
        self._ids: dict[int, int] = {t: 0 for t in TYPES}
        self.home: PlanItem | None = None
        #: times each type was stored or cleared (counters for tests and reports)
        self.changes: dict[int, int] = {t: 0 for t in TYPES}

    def set_home(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> None:
        """The mission's item 0 from now on (the vehicle's home, AMSL)."""
        self.home = PlanItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0,
                             0.0, 0.0, _deg_e7(lat_deg), _deg_e7(lon_deg), float(alt_amsl_m),
                             MISSION)

    def items(self, mtype: int) -> list[PlanItem]:
        """The stored items of ``mtype`` (a mission's item 0 is home, once set)."""
        items = self._items[mtype]
        if mtype == MISSION and self.home is not None:
            return [self.home, *items[1:]]
        return list(items)

    def count(self, mtype: int) -> int:
        """Items a download of ``mtype`` gets (a mission counts its home item)."""
        return len(self._items[mtype])

    def has_plan(self, mtype: int) -> bool:
        """A plan is stored (a mission: more than its home item)."""
        return len(self._items[mtype]) > (1 if mtype == MISSION else 0)

    def item(self, mtype: int, seq: int) -> PlanItem | None:
        items = self._items[mtype]
        if not 0 <= seq < len(items):
            return None
        if mtype == MISSION and seq == 0 and self.home is not None:
            return self.home
        return items[seq]

    def plan_id(self, mtype: int) -> int:
        return self._ids[mtype]

    def store(self, mtype: int, items: list[PlanItem]) -> tuple[int, str]:
        """Replace the plan of ``mtype`` with ``items`` (each already :func:`check_item`-ed);
        returns (MAV_MISSION_RESULT, why refused)."""
        if len(items) > MAX_ITEMS[mtype]:
            return M.MAV_MISSION_NO_SPACE, f"only {MAX_ITEMS[mtype]} items are supported"
        if mtype == MISSION and not items:
            items = [_HOME0]
        if mtype == FENCE:
            why = check_fence(items)
            if why:
                return M.MAV_MISSION_ERROR, why
        self._items[mtype] = [_renumber(it, i) for i, it in enumerate(items)]
        self._ids[mtype] = plan_id(self._items[mtype])
        self.changes[mtype] += 1
        return M.MAV_MISSION_ACCEPTED, ""

    def clear(self, mtype: int) -> None:
        """MISSION_CLEAR_ALL (a mission keeps its home item)."""
        self._items[mtype] = [_HOME0] if mtype == MISSION else []
        self._ids[mtype] = 0
        self.changes[mtype] += 1


#: a mission's item 0 before home is set
_HOME0 = PlanItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0,
                  0.0, MISSION)


def _renumber(it: PlanItem, seq: int) -> PlanItem:
    if it.seq == seq and it.current == 0:
        return it
    return PlanItem(seq, it.frame, it.command, 0, it.autocontinue, it.param1, it.param2,
                    it.param3, it.param4, it.x, it.y, it.z, it.mission_type)
