"""Message schemas: the type codes, enums and frozen message dataclasses with their validation.

Messages are frozen dataclasses; array fields are read-only numpy arrays. Every field is
checked when a message is built (by a sender or by the decoder), so a message that exists
is a valid one. Float fields sent as float32 are rounded to float32 on construction, so an
encode/decode round trip is exact. The byte layouts live in :mod:`protocol.messages.codec`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.errors import InvalidFieldError
from protocol.keys import UAV_ID_MAX
from protocol.messages.area_msg import SearchAreaMsg
from protocol.messages.base import AgentStatus, HoldReason, MessageBase, MsgType
from protocol.messages.detection import DetectorReading
from protocol.messages.fields import (
    DIGEST_BYTES,
    MAX_COARSE,
    U16_MAX,
    U32_MAX,
    U64_MAX,
    bool_array,
    bool_field,
    check_cells,
    digest_field,
    f32_field,
    int_array,
    int_field,
    lr_array,
    read_only,
)
from protocol.messages.history_msg import ObsHistory
from protocol.messages.targets_msg import TargetReport, TruthTargets

#: heading -> (dx, dy), same table as autonomy.core.grid.DIRS (protocol may not import it)
_DIRS = np.array(
    [(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)], dtype=np.int64
)


# --- messages --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CimDelta(MessageBase):
    """Agent -> peers: ``uav``'s own observations, the delta peers fold into their CIM.

    May carry a window of past steps: observation ``k`` is cell ``cells[k]`` (N, 2)
    observed at step ``obs_steps[k]`` (N,) with result ``detected[k]`` (N,).
    ``step`` is the sender's decision step when sent; every ``obs_steps <= step``.
    ``lr`` (N,) float64, optional: each look's likelihood ratio when its reading stated
    one (NaN: the receiver's sensor model), see :class:`autonomy.core.cim.Observations`.
    """

    TYPE: ClassVar[MsgType] = MsgType.CIM_DELTA
    uav: int
    step: int
    sim_time_us: int
    obs_steps: NDArray[np.int64]
    cells: NDArray[np.int64]
    detected: NDArray[np.bool_]
    lr: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", int_field("step", self.step, 0, U32_MAX))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        cells = int_array("cells", self.cells, (2,), 0, U16_MAX)
        s(self, "cells", cells)
        steps = int_array("obs_steps", self.obs_steps, (), 0, self.step)
        if steps.shape != (len(cells),):
            raise InvalidFieldError(
                f"obs_steps must have shape ({len(cells)},) to match the cells, got {steps.shape}"
            )
        s(self, "obs_steps", steps)
        s(self, "detected", bool_array("detected", self.detected, len(cells)))
        if self.lr is not None:
            s(self, "lr", lr_array("lr", self.lr, len(cells)))

    def check_area(self, shape: tuple[int, int]) -> None:
        check_cells("cells", self.cells, shape)


@dataclass(frozen=True, eq=False)
class PlanMsg(MessageBase):
    """Agent -> peers: ``uav``'s plan made at ``step`` from state ``start``.

    ``start = (ix, iy, heading)``; ``moves`` (N,) in {-1, 0, +1}; ``cells`` (N, 2) the
    cells the moves lead to (turn, then advance one cell), checked against the moves.
    """

    TYPE: ClassVar[MsgType] = MsgType.PLAN
    uav: int
    step: int
    start: tuple[int, int, int]
    moves: NDArray[np.int64]
    cells: NDArray[np.int64]

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", int_field("step", self.step, 0, U32_MAX))
        try:
            ix, iy, h = self.start
        except (TypeError, ValueError):
            raise InvalidFieldError(
                f"start must be (ix, iy, heading), got {self.start!r}"
            ) from None
        start = (
            int_field("start ix", ix, 0, U16_MAX),
            int_field("start iy", iy, 0, U16_MAX),
            int_field("start heading", h, 0, 7),
        )
        s(self, "start", start)
        moves = int_array("moves", self.moves, (), -1, 1)
        if len(moves) > U16_MAX:
            raise InvalidFieldError(f"a plan has at most {U16_MAX} moves, got {len(moves)}")
        s(self, "moves", moves)
        cells = int_array("cells", self.cells, (2,), 0, U16_MAX)
        if cells.shape != (len(moves), 2):
            raise InvalidFieldError(
                f"cells must have shape ({len(moves)}, 2) to match the moves, got {cells.shape}"
            )
        expect = plan_cells(start, moves)
        if not np.array_equal(expect, cells):
            bad = int(np.argwhere(np.any(expect != cells, axis=1))[0, 0])
            raise InvalidFieldError(
                f"cells[{bad}] = {tuple(int(c) for c in cells[bad])} does not follow the moves "
                f"(expected {tuple(int(c) for c in expect[bad])})"
            )
        s(self, "cells", cells)

    def check_area(self, shape: tuple[int, int]) -> None:
        st = np.array([self.start[:2]], dtype=np.int64)
        check_cells("start", st, shape)
        check_cells("cells", self.cells, shape)


def plan_cells(start: tuple[int, int, int], moves: ArrayLike) -> NDArray[np.int64]:
    """Cells (N, 2) reached by ``moves`` (N,) from ``start = (ix, iy, heading)``."""
    m = np.asarray(moves, dtype=np.int64)
    heads = (start[2] + np.cumsum(m)) % 8
    return np.array(start[:2], dtype=np.int64) + np.cumsum(_DIRS[heads], axis=0).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class AgentState(MessageBase):
    """Agent -> all: ``uav``'s status and position at ``step``.

    ``lat_e7``/``lon_e7`` in 1e-7 deg, ``alt_m`` above the WGS-84 ellipsoid (float32),
    ``cell = (ix, iy)`` and ``heading`` (0..7) its grid state, ``flight_mode`` the
    vehicle's ArduPilot custom mode, ``digest`` the 16-byte :func:`map_digest` of its CIM.
    """

    TYPE: ClassVar[MsgType] = MsgType.AGENT_STATE
    uav: int
    step: int
    sim_time_us: int
    lat_e7: int
    lon_e7: int
    alt_m: float
    cell: tuple[int, int]
    heading: int
    status: AgentStatus
    armed: bool
    guided: bool
    flight_mode: int
    targets_confirmed: int = 0
    decisions: int = 0
    setpoints_sent: int = 0
    msgs_sent: int = 0
    msgs_received: int = 0
    msgs_rejected: int = 0
    digest: bytes = bytes(DIGEST_BYTES)

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", int_field("step", self.step, 0, U32_MAX))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        s(self, "lat_e7", int_field("lat_e7", self.lat_e7, -900_000_000, 900_000_000))
        s(self, "lon_e7", int_field("lon_e7", self.lon_e7, -1_800_000_000, 1_800_000_000))
        s(self, "alt_m", f32_field("alt_m", self.alt_m, -1e5, 1e6))
        try:
            ix, iy = self.cell
        except (TypeError, ValueError):
            raise InvalidFieldError(f"cell must be (ix, iy), got {self.cell!r}") from None
        cell = (int_field("cell ix", ix, 0, U16_MAX), int_field("cell iy", iy, 0, U16_MAX))
        s(self, "cell", cell)
        s(self, "heading", int_field("heading", self.heading, 0, 7))
        try:
            s(self, "status", AgentStatus(int_field("status", self.status, 0, 255)))
        except ValueError:
            raise InvalidFieldError(f"status {self.status!r} is not an AgentStatus") from None
        s(self, "armed", bool_field("armed", self.armed))
        s(self, "guided", bool_field("guided", self.guided))
        s(self, "flight_mode", int_field("flight_mode", self.flight_mode, 0, U32_MAX))
        tc = int_field("targets_confirmed", self.targets_confirmed, 0, U16_MAX)
        s(self, "targets_confirmed", tc)
        for name in ("decisions", "setpoints_sent", "msgs_sent", "msgs_received", "msgs_rejected"):
            s(self, name, int_field(name, getattr(self, name), 0, U32_MAX))
        s(self, "digest", digest_field("digest", self.digest))

    def check_area(self, shape: tuple[int, int]) -> None:
        check_cells("cell", np.array([self.cell], dtype=np.int64), shape)


@dataclass(frozen=True, eq=False)
class MapDigest(MessageBase):
    """Agent -> all: a digest of ``uav``'s CIM after ``step``.

    ``digest`` is :func:`map_digest` of the map (16 bytes); ``coarse`` optionally the
    map's block means (bx, by) float32 from :func:`coarse_map`, to measure divergence.
    """

    TYPE: ClassVar[MsgType] = MsgType.MAP_DIGEST
    uav: int
    step: int
    digest: bytes
    coarse: NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", int_field("step", self.step, 0, U32_MAX))
        s(self, "digest", digest_field("digest", self.digest))
        if self.coarse is not None:
            try:
                c = np.asarray(self.coarse)
            except (TypeError, ValueError):
                raise InvalidFieldError("coarse must be a 2-D float array") from None
            if c.dtype.kind not in "fiu" or c.ndim != 2 or c.size == 0:
                raise InvalidFieldError(
                    f"coarse must be a non-empty 2-D float array, got {c.dtype} {c.shape}"
                )
            if max(c.shape) > MAX_COARSE:
                raise InvalidFieldError(f"coarse is at most {MAX_COARSE} per side, got {c.shape}")
            if c.dtype != np.float32:
                with np.errstate(over="ignore"):
                    c = c.astype(np.float32)
            if not np.all(np.isfinite(c)):
                raise InvalidFieldError("coarse has NaN or infinite values")
            s(self, "coarse", read_only(c))


@dataclass(frozen=True, eq=False)
class ClockTick(MessageBase):
    """Clock master -> all: simulated time ``sim_time_us`` as of tick ``seq``."""

    TYPE: ClassVar[MsgType] = MsgType.CLOCK_TICK
    seq: int
    sim_time_us: int
    speedup: float
    lockstep: bool = False
    paused: bool = False

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "seq", int_field("seq", self.seq, 0, U64_MAX))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        sp = self.speedup
        if isinstance(sp, bool) or not isinstance(sp, (int, float, np.integer, np.floating)):
            raise InvalidFieldError(f"speedup must be a number, got {sp!r}")
        sp = float(sp)
        if math.isnan(sp) or sp <= 0:
            raise InvalidFieldError(f"speedup={sp!r} must be > 0 (inf allowed)")
        s(self, "speedup", sp)
        s(self, "lockstep", bool_field("lockstep", self.lockstep))
        s(self, "paused", bool_field("paused", self.paused))


@dataclass(frozen=True, eq=False)
class ClockHold(MessageBase):
    """``uav`` takes (``hold=True``) or releases its hold on the shared clock."""

    TYPE: ClassVar[MsgType] = MsgType.CLOCK_HOLD
    uav: int
    hold: bool
    sim_time_us: int
    reason: HoldReason = HoldReason.NONE

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "hold", bool_field("hold", self.hold))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        try:
            s(self, "reason", HoldReason(int_field("reason", self.reason, 0, 255)))
        except ValueError:
            raise InvalidFieldError(f"reason {self.reason!r} is not a HoldReason") from None


@dataclass(frozen=True, eq=False)
class VehicleTruth(MessageBase):
    """Simulated vehicle -> world: its true pose. Simulator-internal; agents never read it.

    ``heading_deg`` (yaw) and ``course_deg`` (track) clockwise from north in [0, 360).
    """

    TYPE: ClassVar[MsgType] = MsgType.VEHICLE_TRUTH
    uav: int
    sim_time_us: int
    lat_e7: int
    lon_e7: int
    alt_m: float
    heading_deg: float
    course_deg: float
    groundspeed_mps: float
    armed: bool
    flight_mode: int

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "sim_time_us", int_field("sim_time_us", self.sim_time_us, 0, U64_MAX))
        s(self, "lat_e7", int_field("lat_e7", self.lat_e7, -900_000_000, 900_000_000))
        s(self, "lon_e7", int_field("lon_e7", self.lon_e7, -1_800_000_000, 1_800_000_000))
        s(self, "alt_m", f32_field("alt_m", self.alt_m, -1e5, 1e6))
        s(self, "heading_deg", f32_field("heading_deg", self.heading_deg, 0.0, 360.0, hi_open=True))
        s(self, "course_deg", f32_field("course_deg", self.course_deg, 0.0, 360.0, hi_open=True))
        s(self, "groundspeed_mps", f32_field("groundspeed_mps", self.groundspeed_mps, 0.0, 1e4))
        s(self, "armed", bool_field("armed", self.armed))
        s(self, "flight_mode", int_field("flight_mode", self.flight_mode, 0, U32_MAX))


Message = (
    CimDelta
    | PlanMsg
    | AgentState
    | MapDigest
    | ClockTick
    | ClockHold
    | VehicleTruth
    | DetectorReading
    | SearchAreaMsg
    | TargetReport
    | TruthTargets
    | ObsHistory
)

__all__ = [
    "AgentState", "AgentStatus", "CimDelta", "ClockHold", "ClockTick", "DetectorReading",
    "HoldReason", "MapDigest", "Message", "MessageBase", "MsgType", "ObsHistory", "PlanMsg",
    "SearchAreaMsg", "TargetReport", "TruthTargets", "VehicleTruth",
    "plan_cells",
]
