"""Message schemas and their binary codec: every byte swarm-search sends over Zenoh.

One :func:`encode` and one :func:`decode` for every message type. Messages are frozen
dataclasses; array fields are read-only numpy arrays. ``decode(encode(m)) == m`` for
every valid ``m`` (float fields sent as float32 are rounded to float32 when the
message is built, so the round trip is exact).

Wire format (schema version 1)
==============================

All integers and floats are **little-endian**; ``uN``/``iN`` are unsigned/signed
N-bit integers, ``f32``/``f64`` IEEE floats. Cells are ``(ix, iy)`` grid indices
(``ix`` east, ``iy`` north, see ``autonomy/grid.py``) sent as ``u16`` pairs.

Header, 12 bytes::

    offset size field
    0      2    magic         b"SW" (0x53 0x57)
    2      1    version       u8, schema version, currently 1
    3      1    type          u8, :class:`MsgType`
    4      4    payload_len   u32, bytes after the header
    8      4    crc32         u32, zlib CRC-32 of header bytes 0..7 followed by the payload

The message is exactly ``12 + payload_len`` bytes and at most :data:`MAX_MESSAGE_BYTES`.

Payloads (fixed part, then the variable arrays in the order listed)::

    1 SensorObservation  world -> agent, key sensor/<uav>
        u16 uav, u32 step, u64 sim_time_us, u8 flags (bit 0: target_ids present),
        u32 n_cells, u32 n_targets,
        u16[n_cells][2] cells, u8[n_cells] detected (0/1), u32[n_targets] target_ids
    2 CimDelta           agent -> peers, key obs/<uav>
        u16 uav, u32 step, u64 sim_time_us, u32 n,
        u32[n] obs_steps (step at which each cell was observed, <= step),
        u16[n][2] cells, u8[n] detected (0/1)
    3 PlanMsg            agent -> peers, key plan/<uav>
        u16 uav, u32 step, u16 start_ix, u16 start_iy, u8 start_heading (0..7), u16 n,
        i8[n] moves (-1, 0, +1), u16[n][2] cells (the cells the moves lead to)
    4 AgentState         agent -> all, key state/<uav>
        u16 uav, u32 step, u64 sim_time_us, i32 lat_e7, i32 lon_e7 (1e-7 deg),
        f32 alt_m (above the WGS-84 ellipsoid), u16 ix, u16 iy, u8 heading (0..7),
        u8 status (:class:`AgentStatus`), u8 flags (bit 0 armed, bit 1 guided),
        u32 flight_mode (ArduPilot custom_mode), u16 targets_confirmed,
        u32 decisions, u32 setpoints_sent, u32 msgs_sent, u32 msgs_received,
        u32 msgs_rejected, 16 bytes map digest
    5 MapDigest          agent -> all, key digest/<uav>
        u16 uav, u32 step, 16 bytes digest, u8 bx, u8 by,
        f32[bx*by] coarse (block means of the map, C order; bx = by = 0: none)
    6 ClockTick          clock master -> all, key clock
        u64 seq, u64 sim_time_us, f64 speedup (> 0, may be inf), u8 flags
        (bit 0 lockstep, bit 1 paused)
    7 ClockHold          agent/vehicle -> clock master, key clock/hold/<uav>
        u16 uav, u8 hold (0/1), u64 sim_time_us, u8 reason (:class:`HoldReason`)
    8 VehicleTruth       vehicle simulator -> world ONLY, key truth/<uav>
        u16 uav, u64 sim_time_us, i32 lat_e7, i32 lon_e7, f32 alt_m,
        f32 heading_deg [0, 360), f32 course_deg [0, 360), f32 groundspeed_mps (>= 0),
        u8 armed (0/1), u32 flight_mode

``VehicleTruth`` is simulator-internal ground truth; agents must never subscribe to it.

Validation on decode raises a :class:`~protocol.errors.MessageError` subclass and
nothing else: truncated / oversized / bad magic / unknown version / unknown type /
bad CRC / inconsistent lengths or trailing bytes / out-of-range or NaN fields /
cells outside ``area_shape`` (when given) / a plan whose cells do not follow its moves.
Units: ``sim_time_us`` is simulated microseconds since the clock epoch; ``step`` is the
decision step (one cell move per UAV).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.errors import (
    BadMagicError,
    ChecksumError,
    InvalidFieldError,
    MalformedMessageError,
    MessageError,
    OutOfAreaCellError,
    OversizedMessageError,
    TruncatedMessageError,
    UnknownMessageTypeError,
    UnknownVersionError,
)
from protocol.keys import UAV_ID_MAX

MAGIC = b"SW"
SCHEMA_VERSION = 1
#: largest encoded message, header included, bytes
MAX_MESSAGE_BYTES = 1 << 20
HEADER = struct.Struct("<2sBBII")
HEADER_BYTES = HEADER.size  # 12
DIGEST_BYTES = 16
#: largest coarse-map side in a MapDigest
MAX_COARSE = 255

_U16 = 0xFFFF
_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF
_I32_MIN, _I32_MAX = -(2**31), 2**31 - 1

#: heading -> (dx, dy), same table as autonomy.core.grid.DIRS (protocol may not import it)
_DIRS = np.array(
    [(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)], dtype=np.int64
)


class MsgType(IntEnum):
    """Message type codes of the header."""

    SENSOR_OBSERVATION = 1
    CIM_DELTA = 2
    PLAN = 3
    AGENT_STATE = 4
    MAP_DIGEST = 5
    CLOCK_TICK = 6
    CLOCK_HOLD = 7
    VEHICLE_TRUTH = 8


class AgentStatus(IntEnum):
    """What an agent is doing (``AgentState.status``)."""

    STARTING = 0  #: process up, vehicle link not yet established
    WAITING = 1  #: linked, waiting for armed + GUIDED to start searching
    SEARCHING = 2  #: commanding the vehicle
    PAUSED = 3  #: a pilot/GCS switched the vehicle out of GUIDED; not commanding
    NO_LINK = 4  #: vehicle link lost; reconnecting, not commanding
    DONE = 5  #: mission finished
    FAILED = 6  #: stopped on an error


class HoldReason(IntEnum):
    """Why a clock hold is taken (``ClockHold.reason``)."""

    NONE = 0  #: no particular reason (e.g. on release)
    DECISION = 1  #: at a decision point, waiting for the next setpoint (lockstep)
    STARTUP = 2  #: process starting, not ready for time to run
    SHUTDOWN = 3  #: process stopping
    OPERATOR = 4  #: paused by an operator


# --- field validation helpers --------------------------------------------------------------


def _int(name: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise InvalidFieldError(f"{name} must be an integer, got {v!r}")
    v = int(v)
    if not lo <= v <= hi:
        raise InvalidFieldError(f"{name}={v} is out of range [{lo}, {hi}]")
    return v


def _bool(name: str, v: Any) -> bool:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    raise InvalidFieldError(f"{name} must be a bool, got {v!r}")


def _f32(
    name: str, v: Any, lo: float = -math.inf, hi: float = math.inf, *, hi_open: bool = False
) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise InvalidFieldError(f"{name} must be a number, got {v!r}")
    try:
        with np.errstate(over="ignore"):
            f = float(np.float32(float(v)))
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise InvalidFieldError(f"{name}={v!r} is not finite (NaN/inf or beyond float32)")
    if f < lo or f > hi or (hi_open and f >= hi):
        close = ")" if hi_open else "]"
        raise InvalidFieldError(f"{name}={f!r} is out of range [{lo}, {hi}{close}")
    return f


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    if a.flags.writeable:
        a = a.copy()
        a.flags.writeable = False
    return a


def _int_array(
    name: str, v: ArrayLike, shape_tail: tuple[int, ...], lo: int, hi: int
) -> NDArray[np.int64]:
    try:
        a = np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise InvalidFieldError(f"{name}: not an array ({exc})") from None
    if a.size == 0:
        a = a.reshape((0, *shape_tail)).astype(np.int64)
    if a.dtype.kind == "b" or a.dtype.kind not in "iu":
        raise InvalidFieldError(f"{name} must be integers, got dtype {a.dtype}")
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise InvalidFieldError(
            f"{name} must have shape (N, {shape_tail}), got {a.shape}"
            if shape_tail
            else f"{name} must be 1-D, got shape {a.shape}"
        )
    if a.size and (int(a.min()) < lo or int(a.max()) > hi):
        raise InvalidFieldError(f"{name} has values outside [{lo}, {hi}]")
    if a.dtype != np.int64:
        a = a.astype(np.int64)
    return _ro(a)


def _bool_array(name: str, v: ArrayLike, n: int) -> NDArray[np.bool_]:
    try:
        a = np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise InvalidFieldError(f"{name}: not an array ({exc})") from None
    if a.size == 0:
        a = a.reshape(0).astype(bool)
    if a.dtype.kind == "u" or a.dtype.kind == "i":
        if a.size and (int(a.min()) < 0 or int(a.max()) > 1):
            raise InvalidFieldError(f"{name} must be 0/1")
        a = a.astype(bool)
    if a.dtype != np.bool_:
        raise InvalidFieldError(f"{name} must be booleans, got dtype {a.dtype}")
    if a.shape != (n,):
        raise InvalidFieldError(f"{name} must have shape ({n},) to match the cells, got {a.shape}")
    return _ro(a)


def _digest(name: str, v: Any) -> bytes:
    if not isinstance(v, (bytes, bytearray, memoryview)):
        raise InvalidFieldError(f"{name} must be bytes, got {type(v).__name__}")
    b = bytes(v)
    if len(b) != DIGEST_BYTES:
        raise InvalidFieldError(f"{name} must be {DIGEST_BYTES} bytes, got {len(b)}")
    return b


def _check_cells(name: str, cells: NDArray[np.int64], shape: tuple[int, int]) -> None:
    if cells.size and (int(cells[:, 0].max()) >= shape[0] or int(cells[:, 1].max()) >= shape[1]):
        bad = np.argwhere((cells[:, 0] >= shape[0]) | (cells[:, 1] >= shape[1]))[0, 0]
        raise OutOfAreaCellError(
            f"{name}[{bad}] = {tuple(int(c) for c in cells[bad])} is outside the {shape} grid"
        )


def _area(shape: Any) -> tuple[int, int]:
    try:
        nx, ny = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise InvalidFieldError(f"area_shape must be (nx, ny), got {shape!r}") from None
    return nx, ny


class _Message:
    """Common behaviour: array-aware equality and the area check."""

    TYPE: ClassVar[MsgType]

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]

    def check_area(self, shape: tuple[int, int]) -> None:
        """Raise :class:`OutOfAreaCellError` if a cell lies outside grid ``shape``."""


# --- messages --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SensorObservation(_Message):
    """World -> agent: what ``uav``'s sensor saw at decision ``step``.

    ``cells`` (N, 2) int64 looked-at cells, ``detected`` (N,) bool detection flags;
    ``target_ids`` are the true targets sighted (for scoring only), None if not sent.
    """

    TYPE: ClassVar[MsgType] = MsgType.SENSOR_OBSERVATION
    uav: int
    step: int
    sim_time_us: int
    cells: NDArray[np.int64]
    detected: NDArray[np.bool_]
    target_ids: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", _int("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", _int("step", self.step, 0, _U32))
        s(self, "sim_time_us", _int("sim_time_us", self.sim_time_us, 0, _U64))
        cells = _int_array("cells", self.cells, (2,), 0, _U16)
        s(self, "cells", cells)
        s(self, "detected", _bool_array("detected", self.detected, len(cells)))
        if self.target_ids is not None:
            try:
                ids = tuple(_int("target_ids[]", t, 0, _U32) for t in self.target_ids)
            except TypeError:
                raise InvalidFieldError("target_ids must be a sequence of ints") from None
            s(self, "target_ids", ids)

    def check_area(self, shape: tuple[int, int]) -> None:
        _check_cells("cells", self.cells, shape)


@dataclass(frozen=True, eq=False)
class CimDelta(_Message):
    """Agent -> peers: ``uav``'s own observations, the delta peers fold into their CIM.

    May carry a window of past steps: observation ``k`` is cell ``cells[k]`` (N, 2)
    observed at step ``obs_steps[k]`` (N,) with result ``detected[k]`` (N,).
    ``step`` is the sender's decision step when sent; every ``obs_steps <= step``.
    """

    TYPE: ClassVar[MsgType] = MsgType.CIM_DELTA
    uav: int
    step: int
    sim_time_us: int
    obs_steps: NDArray[np.int64]
    cells: NDArray[np.int64]
    detected: NDArray[np.bool_]

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", _int("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", _int("step", self.step, 0, _U32))
        s(self, "sim_time_us", _int("sim_time_us", self.sim_time_us, 0, _U64))
        cells = _int_array("cells", self.cells, (2,), 0, _U16)
        s(self, "cells", cells)
        steps = _int_array("obs_steps", self.obs_steps, (), 0, self.step)
        if steps.shape != (len(cells),):
            raise InvalidFieldError(
                f"obs_steps must have shape ({len(cells)},) to match the cells, got {steps.shape}"
            )
        s(self, "obs_steps", steps)
        s(self, "detected", _bool_array("detected", self.detected, len(cells)))

    def check_area(self, shape: tuple[int, int]) -> None:
        _check_cells("cells", self.cells, shape)


@dataclass(frozen=True, eq=False)
class PlanMsg(_Message):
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
        s(self, "uav", _int("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", _int("step", self.step, 0, _U32))
        try:
            ix, iy, h = self.start
        except (TypeError, ValueError):
            raise InvalidFieldError(
                f"start must be (ix, iy, heading), got {self.start!r}"
            ) from None
        start = (
            _int("start ix", ix, 0, _U16),
            _int("start iy", iy, 0, _U16),
            _int("start heading", h, 0, 7),
        )
        s(self, "start", start)
        moves = _int_array("moves", self.moves, (), -1, 1)
        if len(moves) > _U16:
            raise InvalidFieldError(f"a plan has at most {_U16} moves, got {len(moves)}")
        s(self, "moves", moves)
        cells = _int_array("cells", self.cells, (2,), 0, _U16)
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
        _check_cells("start", st, shape)
        _check_cells("cells", self.cells, shape)


def plan_cells(start: tuple[int, int, int], moves: ArrayLike) -> NDArray[np.int64]:
    """Cells (N, 2) reached by ``moves`` (N,) from ``start = (ix, iy, heading)``."""
    m = np.asarray(moves, dtype=np.int64)
    heads = (start[2] + np.cumsum(m)) % 8
    return np.array(start[:2], dtype=np.int64) + np.cumsum(_DIRS[heads], axis=0).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class AgentState(_Message):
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
        s(self, "uav", _int("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", _int("step", self.step, 0, _U32))
        s(self, "sim_time_us", _int("sim_time_us", self.sim_time_us, 0, _U64))
        s(self, "lat_e7", _int("lat_e7", self.lat_e7, -900_000_000, 900_000_000))
        s(self, "lon_e7", _int("lon_e7", self.lon_e7, -1_800_000_000, 1_800_000_000))
        s(self, "alt_m", _f32("alt_m", self.alt_m, -1e5, 1e6))
        try:
            ix, iy = self.cell
        except (TypeError, ValueError):
            raise InvalidFieldError(f"cell must be (ix, iy), got {self.cell!r}") from None
        s(self, "cell", (_int("cell ix", ix, 0, _U16), _int("cell iy", iy, 0, _U16)))
        s(self, "heading", _int("heading", self.heading, 0, 7))
        try:
            s(self, "status", AgentStatus(_int("status", self.status, 0, 255)))
        except ValueError:
            raise InvalidFieldError(f"status {self.status!r} is not an AgentStatus") from None
        s(self, "armed", _bool("armed", self.armed))
        s(self, "guided", _bool("guided", self.guided))
        s(self, "flight_mode", _int("flight_mode", self.flight_mode, 0, _U32))
        s(self, "targets_confirmed", _int("targets_confirmed", self.targets_confirmed, 0, _U16))
        for name in ("decisions", "setpoints_sent", "msgs_sent", "msgs_received", "msgs_rejected"):
            s(self, name, _int(name, getattr(self, name), 0, _U32))
        s(self, "digest", _digest("digest", self.digest))

    def check_area(self, shape: tuple[int, int]) -> None:
        _check_cells("cell", np.array([self.cell], dtype=np.int64), shape)


@dataclass(frozen=True, eq=False)
class MapDigest(_Message):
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
        s(self, "uav", _int("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "step", _int("step", self.step, 0, _U32))
        s(self, "digest", _digest("digest", self.digest))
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
            s(self, "coarse", _ro(c))


@dataclass(frozen=True, eq=False)
class ClockTick(_Message):
    """Clock master -> all: simulated time ``sim_time_us`` as of tick ``seq``."""

    TYPE: ClassVar[MsgType] = MsgType.CLOCK_TICK
    seq: int
    sim_time_us: int
    speedup: float
    lockstep: bool = False
    paused: bool = False

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "seq", _int("seq", self.seq, 0, _U64))
        s(self, "sim_time_us", _int("sim_time_us", self.sim_time_us, 0, _U64))
        sp = self.speedup
        if isinstance(sp, bool) or not isinstance(sp, (int, float, np.integer, np.floating)):
            raise InvalidFieldError(f"speedup must be a number, got {sp!r}")
        sp = float(sp)
        if math.isnan(sp) or sp <= 0:
            raise InvalidFieldError(f"speedup={sp!r} must be > 0 (inf allowed)")
        s(self, "speedup", sp)
        s(self, "lockstep", _bool("lockstep", self.lockstep))
        s(self, "paused", _bool("paused", self.paused))


@dataclass(frozen=True, eq=False)
class ClockHold(_Message):
    """``uav`` takes (``hold=True``) or releases its hold on the shared clock."""

    TYPE: ClassVar[MsgType] = MsgType.CLOCK_HOLD
    uav: int
    hold: bool
    sim_time_us: int
    reason: HoldReason = HoldReason.NONE

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", _int("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "hold", _bool("hold", self.hold))
        s(self, "sim_time_us", _int("sim_time_us", self.sim_time_us, 0, _U64))
        try:
            s(self, "reason", HoldReason(_int("reason", self.reason, 0, 255)))
        except ValueError:
            raise InvalidFieldError(f"reason {self.reason!r} is not a HoldReason") from None


@dataclass(frozen=True, eq=False)
class VehicleTruth(_Message):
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
        s(self, "uav", _int("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "sim_time_us", _int("sim_time_us", self.sim_time_us, 0, _U64))
        s(self, "lat_e7", _int("lat_e7", self.lat_e7, -900_000_000, 900_000_000))
        s(self, "lon_e7", _int("lon_e7", self.lon_e7, -1_800_000_000, 1_800_000_000))
        s(self, "alt_m", _f32("alt_m", self.alt_m, -1e5, 1e6))
        s(self, "heading_deg", _f32("heading_deg", self.heading_deg, 0.0, 360.0, hi_open=True))
        s(self, "course_deg", _f32("course_deg", self.course_deg, 0.0, 360.0, hi_open=True))
        s(self, "groundspeed_mps", _f32("groundspeed_mps", self.groundspeed_mps, 0.0, 1e4))
        s(self, "armed", _bool("armed", self.armed))
        s(self, "flight_mode", _int("flight_mode", self.flight_mode, 0, _U32))


Message = (
    SensorObservation
    | CimDelta
    | PlanMsg
    | AgentState
    | MapDigest
    | ClockTick
    | ClockHold
    | VehicleTruth
)

# --- map helpers -----------------------------------------------------------------------------


def map_digest(p: ArrayLike, *, decimals: int | None = None) -> bytes:
    """16-byte BLAKE2b digest of a map ``p`` (nx, ny): equal maps give equal digests.

    The digest covers the shape and the float64 little-endian C-order values; with
    ``decimals`` the values are rounded first, so maps equal to that precision agree.
    """
    a = np.asarray(p, dtype="<f8")
    if decimals is not None:
        a = np.round(a, decimals) + 0.0  # + 0.0 folds -0.0 into 0.0
    h = hashlib.blake2b(digest_size=DIGEST_BYTES)
    h.update(struct.pack("<B", a.ndim) + struct.pack(f"<{a.ndim}Q", *a.shape))
    h.update(np.ascontiguousarray(a).tobytes())
    return h.digest()


def coarse_map(p: ArrayLike, blocks: tuple[int, int]) -> NDArray[np.float32]:
    """Block means of map ``p`` (nx, ny) on a ``blocks = (bx, by)`` grid -> (bx, by) float32.

    Cell ``ix`` falls in block ``ix * bx // nx`` (blocks differ by at most one cell).
    """
    a = np.asarray(p, dtype=np.float64)
    bx, by = blocks
    if (
        a.ndim != 2
        or not (1 <= bx <= min(a.shape[0], MAX_COARSE))
        or not (1 <= by <= min(a.shape[1], MAX_COARSE))
    ):
        raise InvalidFieldError(f"cannot make {blocks} blocks of a map of shape {a.shape}")
    gx = np.arange(a.shape[0]) * bx // a.shape[0]
    gy = np.arange(a.shape[1]) * by // a.shape[1]
    sums = np.zeros((bx, by))
    np.add.at(sums, (gx[:, None], gy[None, :]), a)
    counts = np.bincount(gx, minlength=bx)[:, None] * np.bincount(gy, minlength=by)[None, :]
    return (sums / counts).astype(np.float32)


# --- codec -----------------------------------------------------------------------------------

_SO = struct.Struct("<HIQBII")
_CD = struct.Struct("<HIQI")
_PL = struct.Struct("<HIHHBH")
_AS = struct.Struct("<HIQiifHHBBBIHIIIII16s")
_MD = struct.Struct("<HI16sBB")
_CT = struct.Struct("<QQdB")
_CH = struct.Struct("<HBQB")
_VT = struct.Struct("<HQiiffffBI")

_CT_LOCKSTEP, _CT_PAUSED = 1, 2
_AS_ARMED, _AS_GUIDED = 1, 2
_SO_HAS_TARGETS = 1


def _cells_bytes(cells: NDArray[np.int64]) -> bytes:
    return cells.astype("<u2").tobytes()


def _encode_payload(msg: Message) -> bytes:
    if isinstance(msg, SensorObservation):
        ids = msg.target_ids
        head = _SO.pack(
            msg.uav,
            msg.step,
            msg.sim_time_us,
            _SO_HAS_TARGETS if ids is not None else 0,
            len(msg.cells),
            len(ids) if ids is not None else 0,
        )
        tail = np.asarray(ids or (), dtype="<u4").tobytes()
        return b"".join((head, _cells_bytes(msg.cells), msg.detected.astype("u1").tobytes(), tail))
    if isinstance(msg, CimDelta):
        return b"".join(
            (
                _CD.pack(msg.uav, msg.step, msg.sim_time_us, len(msg.cells)),
                msg.obs_steps.astype("<u4").tobytes(),
                _cells_bytes(msg.cells),
                msg.detected.astype("u1").tobytes(),
            )
        )
    if isinstance(msg, PlanMsg):
        ix, iy, h = msg.start
        return b"".join(
            (
                _PL.pack(msg.uav, msg.step, ix, iy, h, len(msg.moves)),
                msg.moves.astype("i1").tobytes(),
                _cells_bytes(msg.cells),
            )
        )
    if isinstance(msg, AgentState):
        flags = (_AS_ARMED if msg.armed else 0) | (_AS_GUIDED if msg.guided else 0)
        return _AS.pack(
            msg.uav,
            msg.step,
            msg.sim_time_us,
            msg.lat_e7,
            msg.lon_e7,
            msg.alt_m,
            msg.cell[0],
            msg.cell[1],
            msg.heading,
            int(msg.status),
            flags,
            msg.flight_mode,
            msg.targets_confirmed,
            msg.decisions,
            msg.setpoints_sent,
            msg.msgs_sent,
            msg.msgs_received,
            msg.msgs_rejected,
            msg.digest,
        )
    if isinstance(msg, MapDigest):
        c = msg.coarse
        bx, by = c.shape if c is not None else (0, 0)
        body = c.astype("<f4").tobytes() if c is not None else b""
        return _MD.pack(msg.uav, msg.step, msg.digest, bx, by) + body
    if isinstance(msg, ClockTick):
        flags = (_CT_LOCKSTEP if msg.lockstep else 0) | (_CT_PAUSED if msg.paused else 0)
        return _CT.pack(msg.seq, msg.sim_time_us, msg.speedup, flags)
    if isinstance(msg, ClockHold):
        return _CH.pack(msg.uav, 1 if msg.hold else 0, msg.sim_time_us, int(msg.reason))
    if isinstance(msg, VehicleTruth):
        return _VT.pack(
            msg.uav,
            msg.sim_time_us,
            msg.lat_e7,
            msg.lon_e7,
            msg.alt_m,
            msg.heading_deg,
            msg.course_deg,
            msg.groundspeed_mps,
            1 if msg.armed else 0,
            msg.flight_mode,
        )
    raise MessageError(f"cannot encode {type(msg).__name__}: not a swarm-search message")


def encode(msg: Message) -> bytes:
    """Encode a message: header + payload. Raises :class:`MessageError` if too large."""
    payload = _encode_payload(msg)
    if HEADER_BYTES + len(payload) > MAX_MESSAGE_BYTES:
        raise OversizedMessageError(
            f"{type(msg).__name__} needs {HEADER_BYTES + len(payload)} bytes, "
            f"more than MAX_MESSAGE_BYTES={MAX_MESSAGE_BYTES}"
        )
    head8 = struct.pack("<2sBBI", MAGIC, SCHEMA_VERSION, int(msg.TYPE), len(payload))
    crc = zlib.crc32(payload, zlib.crc32(head8))
    return head8 + struct.pack("<I", crc) + payload


@dataclass(frozen=True)
class Header:
    """A decoded message header."""

    version: int
    type: MsgType
    payload_len: int


def _as_bytes(data: Any) -> bytes | bytearray | memoryview:
    if isinstance(data, (bytes, bytearray)):
        return data
    if isinstance(data, memoryview):
        ok = data.format == "B" and data.ndim == 1 and data.c_contiguous
        return data if ok else data.tobytes()
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None and not isinstance(data, (int, bool)):
        try:
            out = to_bytes()
        except Exception as exc:  # noqa: BLE001 - foreign object, report any failure
            raise MalformedMessageError(
                f"cannot read bytes from {type(data).__name__}: {exc}"
            ) from None
        if isinstance(out, (bytes, bytearray)):
            return out
    raise MalformedMessageError(f"expected bytes, got {type(data).__name__}")


def decode_header(data: Any) -> Header:
    """Check and decode the header of a whole message (CRC included)."""
    buf = _as_bytes(data)
    n = len(buf)
    if n > MAX_MESSAGE_BYTES:
        raise OversizedMessageError(f"{n} bytes is more than MAX_MESSAGE_BYTES={MAX_MESSAGE_BYTES}")
    if n < HEADER_BYTES:
        raise TruncatedMessageError(f"{n} bytes is shorter than the {HEADER_BYTES}-byte header")
    magic, version, mtype, plen, crc = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise BadMagicError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != SCHEMA_VERSION:
        raise UnknownVersionError(
            f"schema version {version} is not supported (this code speaks {SCHEMA_VERSION})"
        )
    try:
        t = MsgType(mtype)
    except ValueError:
        raise UnknownMessageTypeError(f"unknown message type {mtype}") from None
    if HEADER_BYTES + plen > MAX_MESSAGE_BYTES:
        raise OversizedMessageError(f"declared payload of {plen} bytes exceeds the maximum")
    if n < HEADER_BYTES + plen:
        raise TruncatedMessageError(
            f"{t.name}: {n - HEADER_BYTES} payload bytes, header declares {plen}"
        )
    if n > HEADER_BYTES + plen:
        raise MalformedMessageError(
            f"{t.name}: {n - HEADER_BYTES - plen} trailing bytes after the declared payload"
        )
    mv = memoryview(buf)
    got = zlib.crc32(mv[HEADER_BYTES:], zlib.crc32(mv[:8]))
    if got != crc:
        raise ChecksumError(f"{t.name}: CRC32 mismatch (header {crc:#010x}, bytes {got:#010x})")
    return Header(version, t, plen)


class _Reader:
    """Bounds-checked reads from a payload."""

    __slots__ = ("buf", "pos", "end", "what")

    def __init__(self, buf: Any, start: int, what: str) -> None:
        self.buf = buf
        self.pos = start
        self.end = len(buf)
        self.what = what

    def fixed(self, st: struct.Struct) -> tuple[Any, ...]:
        if self.pos + st.size > self.end:
            raise TruncatedMessageError(
                f"{self.what}: payload too short for its {st.size}-byte fixed part"
            )
        out = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return out

    def array(self, dtype: str, count: int, field: str) -> NDArray[Any]:
        size = np.dtype(dtype).itemsize * count
        if self.pos + size > self.end:
            raise MalformedMessageError(
                f"{self.what}: payload too short for {count} {field} ({size} bytes)"
            )
        a = np.frombuffer(self.buf, dtype=dtype, count=count, offset=self.pos)
        self.pos += size
        return a

    def expect(self, size: int, what: str) -> None:
        """The rest of the payload must be exactly ``size`` bytes for ``what``."""
        left = self.end - self.pos
        if left != size:
            raise MalformedMessageError(
                f"{self.what}: {what} need {size} more payload bytes, found {left}"
            )

    def done(self) -> None:
        if self.pos != self.end:
            raise MalformedMessageError(
                f"{self.what}: {self.end - self.pos} unexpected bytes after the last field"
            )


def _cells(r: _Reader, n: int) -> NDArray[np.int64]:
    a = r.array("<u2", 2 * n, "cells").reshape(n, 2).astype(np.int64)
    a.flags.writeable = False
    return a


def _flags01(r: _Reader, n: int, field: str) -> NDArray[np.bool_]:
    raw = r.array("u1", n, field)
    if n and int(raw.max()) > 1:
        raise InvalidFieldError(f"{r.what}: {field} must be 0/1")
    a = raw.astype(bool)
    a.flags.writeable = False
    return a


def _known_flags(what: str, flags: int, known: int) -> None:
    if flags & ~known:
        raise InvalidFieldError(f"{what}: unknown flag bits {flags & ~known:#04x}")


def _decode_payload(t: MsgType, buf: Any) -> Message:
    r = _Reader(buf, HEADER_BYTES, t.name)
    if t is MsgType.SENSOR_OBSERVATION:
        uav, step, tus, flags, n, m = r.fixed(_SO)
        _known_flags(t.name, flags, _SO_HAS_TARGETS)
        if not flags & _SO_HAS_TARGETS and m:
            raise MalformedMessageError(f"{t.name}: {m} target ids but the flag is clear")
        r.expect(5 * n + 4 * m, f"{n} cells and {m} target ids")
        cells = _cells(r, n)
        det = _flags01(r, n, "detected")
        ids = r.array("<u4", m, "target_ids")
        r.done()
        tids = tuple(ids.tolist()) if flags & _SO_HAS_TARGETS else None
        return SensorObservation(uav, step, tus, cells, det, tids)
    if t is MsgType.CIM_DELTA:
        uav, step, tus, n = r.fixed(_CD)
        r.expect(9 * n, f"{n} observations")
        steps = r.array("<u4", n, "obs_steps").astype(np.int64)
        steps.flags.writeable = False
        cells = _cells(r, n)
        det = _flags01(r, n, "detected")
        r.done()
        return CimDelta(uav, step, tus, steps, cells, det)
    if t is MsgType.PLAN:
        uav, step, ix, iy, h, n = r.fixed(_PL)
        r.expect(5 * n, f"{n} moves")
        moves = r.array("i1", n, "moves").astype(np.int64)
        moves.flags.writeable = False
        cells = _cells(r, n)
        r.done()
        return PlanMsg(uav, step, (ix, iy, h), moves, cells)
    if t is MsgType.AGENT_STATE:
        (
            uav,
            step,
            tus,
            lat,
            lon,
            alt,
            ix,
            iy,
            h,
            status,
            flags,
            mode,
            tc,
            dec,
            sp,
            ms,
            mr,
            mj,
            dig,
        ) = r.fixed(_AS)
        r.done()
        _known_flags(t.name, flags, _AS_ARMED | _AS_GUIDED)
        return AgentState(
            uav,
            step,
            tus,
            lat,
            lon,
            alt,
            (ix, iy),
            h,
            status,
            bool(flags & _AS_ARMED),
            bool(flags & _AS_GUIDED),
            mode,
            tc,
            dec,
            sp,
            ms,
            mr,
            mj,
            dig,
        )
    if t is MsgType.MAP_DIGEST:
        uav, step, dig, bx, by = r.fixed(_MD)
        if (bx == 0) != (by == 0):
            raise MalformedMessageError(f"{t.name}: coarse shape ({bx}, {by}) is half empty")
        r.expect(4 * bx * by, f"{bx}x{by} coarse values")
        coarse = None
        if bx:
            coarse = r.array("<f4", bx * by, "coarse values").reshape(bx, by)
        r.done()
        return MapDigest(uav, step, dig, coarse)
    if t is MsgType.CLOCK_TICK:
        seq, tus, speedup, flags = r.fixed(_CT)
        r.done()
        _known_flags(t.name, flags, _CT_LOCKSTEP | _CT_PAUSED)
        return ClockTick(seq, tus, speedup, bool(flags & _CT_LOCKSTEP), bool(flags & _CT_PAUSED))
    if t is MsgType.CLOCK_HOLD:
        uav, hold, tus, reason = r.fixed(_CH)
        r.done()
        if hold > 1:
            raise InvalidFieldError(f"{t.name}: hold must be 0/1, got {hold}")
        return ClockHold(uav, bool(hold), tus, reason)
    if t is MsgType.VEHICLE_TRUTH:
        uav, tus, lat, lon, alt, hdg, crs, gs, armed, mode = r.fixed(_VT)
        r.done()
        if armed > 1:
            raise InvalidFieldError(f"{t.name}: armed must be 0/1, got {armed}")
        return VehicleTruth(uav, tus, lat, lon, alt, hdg, crs, gs, bool(armed), mode)
    raise UnknownMessageTypeError(f"no decoder for {t!r}")  # pragma: no cover


def decode(data: Any, *, area_shape: tuple[int, int] | None = None) -> Message:
    """Decode and validate one message from ``data`` (bytes-like or ``zenoh.ZBytes``).

    With ``area_shape = (nx, ny)`` every cell is also checked to lie in the grid.
    Raises only :class:`~protocol.errors.MessageError` subclasses.
    """
    buf = _as_bytes(data)
    hdr = decode_header(buf)
    try:
        msg = _decode_payload(hdr.type, buf)
    except MessageError:
        raise
    except (struct.error, ValueError, TypeError, IndexError, OverflowError) as exc:
        # Safety net: a gap in the checks above must not crash a receiver. Tests assert
        # that no decode error has a __cause__, i.e. that this path is never taken.
        raise MalformedMessageError(f"{hdr.type.name}: undecodable payload ({exc})") from exc
    if area_shape is not None:
        msg.check_area(_area(area_shape))
    return msg
