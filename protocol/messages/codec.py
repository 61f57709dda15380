"""The binary codec: the wire format, the registry of payload layouts, encode and decode.

One :func:`encode` and one :func:`decode` for every message type (see
:mod:`protocol.messages.schema`); each payload's layout is declared once, in
:data:`LAYOUTS`, and walked by :class:`~protocol.messages.layout.Layout`.
``decode(encode(m)) == m`` for every valid ``m``.

Wire format (schema version 2)
==============================

Schema version 2 is the only one spoken: a message of any other version is refused with
:class:`~protocol.errors.UnknownVersionError` (every process of a swarm speaks the same
version), and a type code the receiver does not know with
:class:`~protocol.errors.UnknownMessageTypeError` (type code 1 is not assigned).

All integers and floats are **little-endian**; ``uN``/``iN`` are unsigned/signed
N-bit integers, ``f32``/``f64`` IEEE floats. Cells are ``(ix, iy)`` grid indices
(``ix`` east, ``iy`` north, see ``autonomy/core/grid.py``) sent as ``u16`` pairs.

Header, 12 bytes::

    offset size field
    0      2    magic         b"SW" (0x53 0x57)
    2      1    version       u8, schema version, currently 2
    3      1    type          u8, :class:`MsgType`
    4      4    payload_len   u32, bytes after the header
    8      4    crc32         u32, zlib CRC-32 of header bytes 0..7 followed by the payload

The message is exactly ``12 + payload_len`` bytes and at most :data:`MAX_MESSAGE_BYTES`.

Payloads (fixed part, then the variable arrays in the order listed)::

    2 CimDelta           agent -> peers, key obs/<uav>
        u16 uav, u32 step, u64 sim_time_us, u8 flags (bit 0: lr present), u32 n,
        u32[n] obs_steps (step at which each cell was observed, <= step),
        u16[n][2] cells, u8[n] detected (0/1), f64[n] lr (likelihood ratios, NaN: the
        receiver's sensor model)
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
    9 DetectorReading    detector -> agent, key detect/<uav>
        u16 uav, u16 sensor_id, u64 time_us (bit 0 of flags: UTC Unix time, else sim),
        u8 flags (bit 0 utc, bit 1 cells present, bit 2 polygon_e7 present; exactly one
        of bits 1 and 2), f32 p_d, f32 p_f, u32 n_cells, u16 n_vertices, u32 n_det,
        u16[n_cells][2] cells, i32[n_vertices][2] polygon_e7 (lat, lon in 1e-7 deg),
        i32[n_det][2] det_pos_e7 (lat, lon), f32[n_det] det_sigma_m, f32[n_det] det_lr

   10 SearchAreaMsg      agent (or launcher) -> all, key area/<uav>
        u16 uav, u32 area_id, u32 effective_step, u64 sim_time_us, u8 flags (bit 0 clear),
        u16 n_zones, u16 n_points, u8[n_zones] zone_kind (0 incl. polygon, 1 excl. polygon,
        2 incl. circle, 3 excl. circle), u16[n_zones] zone_len, f32[n_zones] radius_m,
        i32[n_points][2] points_e7 (lat, lon in 1e-7 deg)

   11 TargetReport       agent -> all, key targets/<uav>
        u16 uav, u32 step, u64 sim_time_us, u16 n, u16 n_uav_ids,
        u32[n] ids, i32[n][2] pos_e7 (lat, lon), f32[n] sigma_m, f32[n] p,
        u32[n] confirmed_step, u32[n] last_seen_step, u8[n] uav_count, u16[n_uav_ids] uav_ids

   12 TruthTargets       world -> viewers ONLY, key sim/targets
        u32 step, u64 sim_time_us, u16 n, i32[n][2] pos_e7 (lat, lon)

   13 ObsHistory         agent -> asker, a reply on the queryable hist/<uav>
        u16 uav, u32 from_step, u32 to_step (exclusive), u32 finalized_step,
        u8 flags (bit 0: lr present), u32 n,
        u16[n] uavs, u32[n] obs_steps, u16[n][2] cells, u8[n] detected (0/1), f64[n] lr

   14 Zipped             any message, zlib-compressed (ObsHistory replies)
        u8 inner type, u32 inner_len (the whole inner message, header included, at most
        MAX_MESSAGE_BYTES), zlib stream; decoding inflates at most inner_len bytes and
        decodes the inner message, which must be of the stated type and not Zipped again

``VehicleTruth`` is simulator-internal ground truth; agents must never subscribe to it.

Validation on decode raises a :class:`~protocol.errors.MessageError` subclass and
nothing else: truncated / oversized / bad magic / unknown version / unknown type /
bad CRC / inconsistent lengths or trailing bytes / out-of-range or NaN fields /
cells outside ``area_shape`` (when given) / a plan whose cells do not follow its moves.
Units: ``sim_time_us`` is simulated microseconds since the clock epoch; ``step`` is the
decision step (one cell move per UAV).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Any

from protocol.errors import (
    BadMagicError,
    ChecksumError,
    MalformedMessageError,
    MessageError,
    OversizedMessageError,
    TruncatedMessageError,
    UnknownMessageTypeError,
    UnknownVersionError,
)
from protocol.messages.detection import DetectorReading
from protocol.messages.fields import area_shape as _area_shape
from protocol.messages.layout import Array, Bool01, Count, Flags, Layout, Tup
from protocol.messages.schema import (
    AgentState,
    CimDelta,
    ClockHold,
    ClockTick,
    MapDigest,
    Message,
    MsgType,
    ObsHistory,
    PlanMsg,
    SearchAreaMsg,
    TargetReport,
    TruthTargets,
    VehicleTruth,
)

MAGIC = b"SW"
SCHEMA_VERSION = 2
#: largest encoded message, header included, bytes
MAX_MESSAGE_BYTES = 1 << 20
HEADER = struct.Struct("<2sBBII")
HEADER_BYTES = HEADER.size  # 12

_HEAD8 = struct.Struct("<2sBBI")  # header bytes 0..7, the CRC's prefix
_CRC = struct.Struct("<I")

#: every payload layout, in type-code order; the module docstring is their specification
# fmt: off
LAYOUTS: tuple[Layout, ...] = (
    Layout(
        CimDelta,
        fixed=(("uav", "H"), ("step", "I"), ("sim_time_us", "Q"), Flags("flags", {"lr": 1}),
               Count("n", "I")),
        arrays=(
            Array("obs_steps", "<u4", ("n",)),
            Array("cells", "<u2", ("n", 2)),
            Array("detected", "u1", ("n",), to="bool"),
            Array("lr", "<f8", ("n",), to="float64", optional=True),
        ),
    ),
    Layout(
        PlanMsg,
        fixed=(
            ("uav", "H"), ("step", "I"),
            Tup("start", (("start_ix", "H"), ("start_iy", "H"), ("start_heading", "B"))),
            Count("n", "H"),
        ),
        arrays=(
            Array("moves", "i1", ("n",)),
            Array("cells", "<u2", ("n", 2)),
        ),
    ),
    Layout(
        AgentState,
        fixed=(
            ("uav", "H"), ("step", "I"), ("sim_time_us", "Q"), ("lat_e7", "i"), ("lon_e7", "i"),
            ("alt_m", "f"), Tup("cell", (("ix", "H"), ("iy", "H"))), ("heading", "B"),
            ("status", "B"), Flags("flags", {"armed": 1, "guided": 2}),
            ("flight_mode", "I"), ("targets_confirmed", "H"),
            ("decisions", "I"), ("setpoints_sent", "I"), ("msgs_sent", "I"),
            ("msgs_received", "I"), ("msgs_rejected", "I"),
            ("digest", "16s"),
        ),
    ),
    Layout(
        MapDigest,
        fixed=(("uav", "H"), ("step", "I"), ("digest", "16s"), Count("bx", "B"), Count("by", "B")),
        arrays=(Array("coarse", "<f4", ("bx", "by"), to="float32", optional=True),),
    ),
    Layout(
        ClockTick,
        fixed=(
            ("seq", "Q"), ("sim_time_us", "Q"), ("speedup", "d"),
            Flags("flags", {"lockstep": 1, "paused": 2}),
        ),
    ),
    Layout(
        ClockHold,
        fixed=(("uav", "H"), Bool01("hold"), ("sim_time_us", "Q"), ("reason", "B")),
    ),
    Layout(
        VehicleTruth,
        fixed=(
            ("uav", "H"), ("sim_time_us", "Q"), ("lat_e7", "i"), ("lon_e7", "i"), ("alt_m", "f"),
            ("heading_deg", "f"), ("course_deg", "f"), ("groundspeed_mps", "f"),
            Bool01("armed"), ("flight_mode", "I"),
        ),
    ),
    Layout(
        DetectorReading,
        fixed=(
            ("uav", "H"), ("sensor_id", "H"), ("time_us", "Q"),
            Flags("flags", {"utc": 1, "cells": 2, "polygon_e7": 4}), ("p_d", "f"), ("p_f", "f"),
            Count("n_cells", "I"), Count("n_vertices", "H"), Count("n_det", "I"),
        ),
        arrays=(
            Array("cells", "<u2", ("n_cells", 2), optional=True),
            Array("polygon_e7", "<i4", ("n_vertices", 2), optional=True),
            Array("det_pos_e7", "<i4", ("n_det", 2)),
            Array("det_sigma_m", "<f4", ("n_det",), to="float32"),
            Array("det_lr", "<f4", ("n_det",), to="float32"),
        ),
    ),
    Layout(
        SearchAreaMsg,
        fixed=(
            ("uav", "H"), ("area_id", "I"), ("effective_step", "I"), ("sim_time_us", "Q"),
            Flags("flags", {"clear": 1}), Count("n_zones", "H"), Count("n_points", "H"),
        ),
        arrays=(
            Array("zone_kind", "u1", ("n_zones",)),
            Array("zone_len", "<u2", ("n_zones",)),
            Array("radius_m", "<f4", ("n_zones",), to="float32"),
            Array("points_e7", "<i4", ("n_points", 2)),
        ),
    ),
    Layout(
        TargetReport,
        fixed=(("uav", "H"), ("step", "I"), ("sim_time_us", "Q"), Count("n", "H"),
               Count("n_uav_ids", "H")),
        arrays=(
            Array("ids", "<u4", ("n",)),
            Array("pos_e7", "<i4", ("n", 2)),
            Array("sigma_m", "<f4", ("n",), to="float32"),
            Array("p", "<f4", ("n",), to="float32"),
            Array("confirmed_step", "<u4", ("n",)),
            Array("last_seen_step", "<u4", ("n",)),
            Array("uav_count", "u1", ("n",)),
            Array("uav_ids", "<u2", ("n_uav_ids",)),
        ),
    ),
    Layout(
        ObsHistory,
        fixed=(("uav", "H"), ("from_step", "I"), ("to_step", "I"), ("finalized_step", "I"),
               Flags("flags", {"lr": 1}), Count("n", "I")),
        arrays=(
            Array("uavs", "<u2", ("n",)),
            Array("obs_steps", "<u4", ("n",)),
            Array("cells", "<u2", ("n", 2)),
            Array("detected", "u1", ("n",), to="bool"),
            Array("lr", "<f8", ("n",), to="float64", optional=True),
        ),
    ),
    Layout(
        TruthTargets,
        fixed=(("step", "I"), ("sim_time_us", "Q"), Count("n", "H")),
        arrays=(Array("pos_e7", "<i4", ("n", 2)),),
    ),
)
# fmt: on
_BY_TYPE = {layout.cls.TYPE: layout for layout in LAYOUTS}
_BY_CLASS = {layout.cls: layout for layout in LAYOUTS}
if set(_BY_TYPE) != set(MsgType) - {MsgType.ZIPPED}:
    raise TypeError("every MsgType needs exactly one layout")


def _layout_of(msg: Message) -> Layout:
    layout = _BY_CLASS.get(type(msg))
    if layout is not None:
        return layout
    for cls, layout in _BY_CLASS.items():  # a subclass of a message class
        if isinstance(msg, cls):
            return layout
    raise MessageError(f"cannot encode {type(msg).__name__}: not a swarm-search message")


def encode(msg: Message) -> bytes:
    """Encode a message: header + payload. Raises :class:`MessageError` if too large."""
    payload = _layout_of(msg).encode(msg)
    if HEADER_BYTES + len(payload) > MAX_MESSAGE_BYTES:
        raise OversizedMessageError(
            f"{type(msg).__name__} needs {HEADER_BYTES + len(payload)} bytes, "
            f"more than MAX_MESSAGE_BYTES={MAX_MESSAGE_BYTES}"
        )
    head8 = _HEAD8.pack(MAGIC, SCHEMA_VERSION, int(msg.TYPE), len(payload))
    crc = zlib.crc32(payload, zlib.crc32(head8))
    return head8 + _CRC.pack(crc) + payload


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


def decode(data: Any, *, area_shape: tuple[int, int] | None = None) -> Message:
    """Decode and validate one message from ``data`` (bytes-like or ``zenoh.ZBytes``).

    With ``area_shape = (nx, ny)`` every cell is also checked to lie in the grid.
    Raises only :class:`~protocol.errors.MessageError` subclasses.
    """
    buf = _as_bytes(data)
    hdr = decode_header(buf)
    if hdr.type == MsgType.ZIPPED:
        buf = _unzip(buf)
        hdr = decode_header(buf)
    try:
        msg = _BY_TYPE[hdr.type].decode(buf, HEADER_BYTES)
    except MessageError:
        raise
    except (struct.error, ValueError, TypeError, IndexError, OverflowError) as exc:
        # Safety net: a gap in the checks must not crash a receiver. Tests assert that no
        # decode error has a __cause__, i.e. that this path is never taken.
        raise MalformedMessageError(f"{hdr.type.name}: undecodable payload ({exc})") from exc
    if area_shape is not None:
        msg.check_area(_area_shape(area_shape))
    return msg


_ZIP_HEAD = struct.Struct("<BI")


def encode_zipped(msg: Message, level: int = 6) -> bytes:
    """``msg`` encoded, then zlib-compressed into a Zipped message (type 14);
    :func:`decode` gives ``msg`` back."""
    inner = encode(msg)
    body = _ZIP_HEAD.pack(int(msg.TYPE), len(inner)) + zlib.compress(inner, level)
    if HEADER_BYTES + len(body) > MAX_MESSAGE_BYTES:
        raise OversizedMessageError(f"zipped {msg.TYPE.name} of {len(body)} bytes is too big")
    head8 = _HEAD8.pack(MAGIC, SCHEMA_VERSION, int(MsgType.ZIPPED), len(body))
    return head8 + _CRC.pack(zlib.crc32(body, zlib.crc32(head8))) + body


def _unzip(buf: bytes | bytearray | memoryview) -> bytes:
    """The inner message of a Zipped one (its header already checked)."""
    if len(buf) < HEADER_BYTES + _ZIP_HEAD.size:
        raise TruncatedMessageError("Zipped: shorter than its 5-byte head")
    inner_type, inner_len = _ZIP_HEAD.unpack_from(buf, HEADER_BYTES)
    if inner_len > MAX_MESSAGE_BYTES:
        raise OversizedMessageError(f"Zipped: inner message of {inner_len} bytes is too big")
    if inner_type == int(MsgType.ZIPPED) or inner_type not in _BY_TYPE_INT:
        raise UnknownMessageTypeError(f"Zipped: cannot hold a message of type {inner_type}")
    z = zlib.decompressobj()
    try:
        out = z.decompress(bytes(buf[HEADER_BYTES + _ZIP_HEAD.size:]), inner_len)
    except zlib.error as exc:
        raise MalformedMessageError(f"Zipped: bad zlib stream ({exc})") from None
    if len(out) != inner_len or z.unconsumed_tail or not z.eof or z.unused_data:
        raise MalformedMessageError(
            f"Zipped: the stream inflates to other than the stated {inner_len} bytes")
    if len(out) < HEADER_BYTES or out[3] != inner_type:
        raise MalformedMessageError("Zipped: the inner message is not of the stated type")
    return out


_BY_TYPE_INT = {int(t) for t in _BY_TYPE}
