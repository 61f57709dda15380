"""Codec tests: golden bytes, round trips, every rejection, and fuzzing."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import errors as E
from protocol.messages import (
    HEADER_BYTES,
    MAX_MESSAGE_BYTES,
    AgentState,
    AgentStatus,
    CimDelta,
    ClockHold,
    ClockTick,
    DetectorReading,
    HoldReason,
    MapDigest,
    MsgType,
    PlanMsg,
    VehicleTruth,
    coarse_map,
    decode,
    decode_header,
    encode,
    encode_zipped,
    map_digest,
    no_detections,
    plan_cells,
    reading_from_json,
)
from protocol.messages.area_msg import SearchAreaMsg
from protocol.messages.history_msg import ObsHistory
from protocol.messages.targets_msg import TargetReport, TruthTargets

# One message of each type and its exact bytes. If a golden string changes, the wire
# format changed: bump SCHEMA_VERSION and update the module docstring, do not just
# paste the new hex.
GOLDEN = [
    (
        CimDelta(
            uav=1,
            step=9,
            sim_time_us=225_000_000,
            obs_steps=[8, 9],
            cells=[[5, 6], [6, 6]],
            detected=[True, False],
        ),
        "53570202250000006b9c7e89010009000000403a690d0000000000020000000800000009000000050006"
        "00060006000100",
    ),
    (
        PlanMsg(uav=3, step=4, start=(5, 5, 2), moves=[0, 1, -1], cells=[[6, 5], [7, 4], [8, 4]]),
        "535702031c0000004760716e030004000000050005000203000001ff060005000700040008000400",
    ),
    (
        AgentState(
            uav=1,
            step=12,
            sim_time_us=300_000_000,
            lat_e7=-353_632_610,
            lon_e7=1_491_652_300,
            alt_m=584.25,
            cell=(7, 8),
            heading=6,
            status=AgentStatus.SEARCHING,
            armed=True,
            guided=True,
            flight_mode=15,
            targets_confirmed=2,
            decisions=12,
            setpoints_sent=240,
            msgs_sent=50,
            msgs_received=99,
            msgs_rejected=1,
            digest=bytes(range(16)),
        ),
        "535702044b0000007206353501000c00000000a3e111000000009efeebeacccee8580010124407000800"
        "0602030f00000002000c000000f0000000320000006300000001000000000102030405060708090a0b0c"
        "0d0e0f",
    ),
    (
        MapDigest(
            uav=2, step=5, digest=bytes(range(16, 32)), coarse=np.array([[0.25, 0.5]], np.float32)
        ),
        "535702052000000069d7d300020005000000101112131415161718191a1b1c1d1e1f01020000803e0000"
        "003f",
    ),
    (
        ClockTick(seq=42, sim_time_us=1_000_000, speedup=20.0, lockstep=True, paused=False),
        "5357020619000000b0fb162e2a0000000000000040420f0000000000000000000000344001",
    ),
    (
        ClockHold(uav=4, hold=True, sim_time_us=2_500_000, reason=HoldReason.DECISION),
        "535702070c000000b2c7ce81040001a02526000000000001",
    ),
    (
        VehicleTruth(
            uav=0,
            sim_time_us=123_456_789,
            lat_e7=-353_632_610,
            lon_e7=1_491_652_300,
            alt_m=600.5,
            heading_deg=90.0,
            course_deg=92.5,
            groundspeed_mps=40.0,
            armed=True,
            flight_mode=15,
        ),
        "53570208270000003b75edca000015cd5b07000000009efeebeacccee858002016440000b4420000b942"
        "00002042010f000000",
    ),
    (
        DetectorReading(
            uav=1, sensor_id=3, time_us=250_000_000, p_d=0.9, p_f=0.05, cells=[[3, 4], [4, 4]],
            det_pos_e7=[[-353_632_610, 1_491_652_300]], det_sigma_m=[50.0], det_lr=[18.0],
        ),
        "5357020937000000958902e90100030080b2e60e00000000026666663fcdcc4c3d020000000000010000"
        "0003000400040004009efeebeacccee8580000484200009041",
    ),
    (
        DetectorReading(
            uav=0, sensor_id=0, time_us=1_765_000_000_000_000, utc=True, p_d=0.8, p_f=0.1,
            polygon_e7=[[-353_600_000, 1_491_600_000], [-353_600_000, 1_491_700_000],
                        [-353_500_000, 1_491_650_000]],
            **no_detections(),
        ),
        "5357020937000000a13c893000000000005007164245060005cdcc4c3fcdcccc3d000000000300000000"
        "00007eecea8002e858007eecea2089e958a004eeead0c5e858",
    ),
    (
        CimDelta(
            uav=1, step=9, sim_time_us=225_000_000, obs_steps=[8, 9], cells=[[5, 6], [6, 6]],
            detected=[True, False], lr=[18.0, float("nan")],
        ),
        "5357020235000000f79f2477010009000000403a690d0000000001020000000800000009000000050006"
        "000600060001000000000000003240000000000000f87f",
    ),
]
GOLDEN.append((
    SearchAreaMsg(
        uav=3, area_id=77, effective_step=120, sim_time_us=5_000_000, clear=False,
        zone_kind=[0, 3], zone_len=[3, 1], radius_m=[0.0, 100.0],
        points_e7=[[-350_000_000, 1_490_000_000], [-350_000_000, 1_491_000_000],
                   [-349_000_000, 1_491_000_000], [-349_500_000, 1_490_500_000]],
    ),
    "5357020a45000000157fff0c03004d00000078000000404b4c00000000000002000400000303000100"
    "000000000000c842806c23eb8098cf58806c23ebc0dade58c0ae32ebc0dade58a00d2beba039d758",
))
GOLDEN.append((
    TargetReport(
        uav=1, step=50, sim_time_us=1_250_000_000, ids=[3, 7],
        pos_e7=[[-353_000_000, 1_491_000_000], [-353_100_000, 1_491_100_000]],
        sigma_m=[120.0, 80.5], p=[0.95, 0.91], confirmed_step=[40, 45],
        last_seen_step=[48, 45], uav_count=[2, 1], uav_ids=[0, 2, 1],
    ),
    "5357020b5200000010bb653b010032000000807c814a00000000020003000300000007000000c0a5f5ea"
    "c0dade58201ff4ea6061e0580000f0420000a1423333733fc3f5683f280000002d000000300000002d00"
    "00000201000002000100",
))
GOLDEN.append((
    TruthTargets(step=33, sim_time_us=825_000_000,
                 pos_e7=[[-353_100_000, 1_491_200_000], [-352_900_000, 1_491_500_000]]),
    "5357020c1e000000a1bdf23e2100000040802c31000000000200201ff4ea00e8e158602cf7eae07be658"
    "",
))
GOLDEN.append((
    ObsHistory(uav=1, from_step=0, to_step=10, finalized_step=7, uavs=[0, 1, 2],
               obs_steps=[0, 3, 9], cells=[[1, 2], [3, 4], [5, 6]],
               detected=[True, False, False]),
    "5357020d34000000db66e0370100000000000a00000007000000000300000000000100020000000000030000"
    "0009000000010002000300040005000600010000",
))
MSGS = [m for m, _ in GOLDEN]
DELTA, PLAN, STATE, DIGEST, TICK, HOLD, TRUTH, READING = MSGS[:8]
DELTA_LR = MSGS[9]
#: what type code 1 carried in an earlier schema: no longer a message of this one
RETIRED_TYPE_1 = bytes.fromhex("5357020117000000e4e1530d000000000000000000000000000000000000000000"
                               "0000")


def _frame(mtype: int, payload: bytes, version: int = 2, magic: bytes = b"SW") -> bytes:
    """Build a frame by hand from the documented header layout (with a valid CRC)."""
    head8 = struct.pack("<2sBBI", magic, version, mtype, len(payload))
    return head8 + struct.pack("<I", zlib.crc32(head8 + payload)) + payload


def _payload(msg) -> bytes:
    return encode(msg)[HEADER_BYTES:]


# --- golden bytes and round trips -------------------------------------------------------------


@pytest.mark.parametrize("msg,hexstr", GOLDEN, ids=lambda x: type(x).__name__)
def test_golden_bytes(msg, hexstr):
    assert encode(msg).hex() == hexstr
    assert decode(bytes.fromhex(hexstr)) == msg


def test_every_type_has_a_golden_message():
    assert {m.TYPE for m in MSGS} == set(MsgType) - {MsgType.ZIPPED}  # a wrapper: below


@pytest.mark.parametrize("msg", MSGS, ids=lambda m: type(m).__name__)
def test_zipped_round_trip_and_layout(msg):
    z = encode_zipped(msg)
    assert decode(z) == msg
    inner = encode(msg)
    body = struct.pack("<BI", int(msg.TYPE), len(inner)) + zlib.compress(inner, 6)
    assert _frame(14, body) == z  # the documented layout, built by hand


def test_a_history_of_a_long_run_compresses_well():
    rng = np.random.default_rng(0)
    n = 30_000  # 1000 steps of 3 UAVs with a 3x3 footprint, over an 80x80 map
    steps = np.sort(rng.integers(0, 1000, n))
    msg = ObsHistory(uav=0, from_step=0, to_step=1000, finalized_step=997,
                     uavs=rng.integers(0, 3, n), obs_steps=steps,
                     cells=rng.integers(0, 80, (n, 2)), detected=rng.random(n) < 0.05)
    z = encode_zipped(msg)
    assert decode(z) == msg and len(z) < 0.6 * len(encode(msg))


def test_hostile_zipped_messages_are_refused():
    inner = encode(DELTA)
    t = int(DELTA.TYPE)
    good = struct.pack("<BI", t, len(inner)) + zlib.compress(inner)
    cases = {
        "bad stream": struct.pack("<BI", t, len(inner)) + b"not zlib at all",
        "short": good[:3],
        "inflates longer than stated": struct.pack("<BI", t, 20) + zlib.compress(inner),
        "inflates shorter than stated": struct.pack("<BI", t, len(inner) + 5)
        + zlib.compress(inner),
        "a bomb": struct.pack("<BI", t, MAX_MESSAGE_BYTES + 1)
        + zlib.compress(bytes(2 * MAX_MESSAGE_BYTES)),
        "wrong inner type": struct.pack("<BI", 3, len(inner)) + zlib.compress(inner),
        "an unassigned inner type": struct.pack("<BI", 1, len(inner)) + zlib.compress(inner),
        "nested": struct.pack("<BI", 14, len(inner)) + zlib.compress(inner),
        "trailing": good + b"\x00",
    }
    for why, body in cases.items():
        with pytest.raises(E.MessageError):
            decode(_frame(14, body))
        assert why


def test_documented_layout_matches_encoder():
    # CimDelta built field by field from the docstring's table, without and with lr
    fixed = struct.pack("<HIQ", 1, 9, 225_000_000)
    arrays = struct.pack("<2I", 8, 9) + struct.pack("<4H", 5, 6, 6, 6) + bytes([1, 0])
    assert _frame(2, fixed + struct.pack("<BI", 0, 2) + arrays) == encode(DELTA)
    lr = struct.pack("<2d", 18.0, float("nan"))
    assert _frame(2, fixed + struct.pack("<BI", 1, 2) + arrays + lr) == encode(DELTA_LR)
    tick = struct.pack("<QQdB", 42, 1_000_000, 20.0, 1)
    assert _frame(6, tick) == encode(TICK)


@pytest.mark.parametrize("msg", MSGS, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    data = encode(msg)
    back = decode(data, area_shape=(20, 20))
    assert back == msg and type(back) is type(msg)
    # bytearray, memoryview and zenoh.ZBytes are accepted too
    assert decode(bytearray(data)) == msg
    assert decode(memoryview(data)) == msg
    assert decode(memoryview(data).cast("B", (1, len(data)))) == msg
    strided = np.repeat(np.frombuffer(data, np.uint8), 2)[::2]  # non-contiguous view
    assert decode(memoryview(strided)) == msg
    import zenoh

    assert decode(zenoh.ZBytes(data)) == msg


def test_decoded_arrays_are_read_only_and_typed():
    m = decode(encode(DELTA))
    assert isinstance(m, CimDelta)
    assert m.cells.dtype == np.int64 and m.cells.shape == (2, 2)
    assert m.detected.dtype == np.bool_ and m.obs_steps.dtype == np.int64
    for a in (m.cells, m.detected, m.obs_steps):
        with pytest.raises(ValueError):
            a[0] = 0


def test_constructor_copies_callers_arrays():
    cells = np.array([[1, 1]], dtype=np.int64)
    m = CimDelta(0, 0, 0, [0], cells, [True])
    cells[0, 0] = 9
    assert m.cells[0, 0] == 1


def test_float32_fields_are_rounded_so_round_trip_is_exact():
    m = VehicleTruth(0, 0, 0, 0, 100.1, 1.1, 2.2, 39.9, False, 0)
    assert decode(encode(m)) == m
    assert m.alt_m == float(np.float32(100.1))


def test_large_cim_window_round_trip():
    rng = np.random.default_rng(1)
    n = 50_000
    m = CimDelta(
        uav=65535,
        step=2**32 - 1,
        sim_time_us=2**64 - 1,
        obs_steps=np.sort(rng.integers(0, 2**32 - 1, n)),
        cells=rng.integers(0, 65536, (n, 2)),
        detected=rng.random(n) < 0.5,
    )
    assert decode(encode(m)) == m


def test_plan_cells_follow_grid_kinematics():
    from autonomy.core.grid import step  # the convention the agent plans with

    rng = np.random.default_rng(3)
    moves = rng.integers(-1, 2, 20)
    x, y, h = 30, 30, 5
    expect = []
    for mv in moves:
        x, y, h = (int(v) for v in step(x, y, h, int(mv)))
        expect.append((x, y))
    assert plan_cells((30, 30, 5), moves).tolist() == [list(c) for c in expect]


def test_empty_plan():
    m = PlanMsg(0, 0, (0, 0, 0), [], np.zeros((0, 2), int))
    assert decode(encode(m)) == m


# --- construction-time validation -----------------------------------------------------------


def _reading(**kw) -> DetectorReading:
    base = dict(uav=0, sensor_id=0, time_us=0, p_d=0.9, p_f=0.05, cells=[[1, 1]],
                **no_detections())
    base.update(kw)
    return DetectorReading(**base)


def test_a_non_finite_reading_field_is_its_own_error():
    with pytest.raises(E.NonFiniteFieldError):
        _reading(det_pos_e7=[[0, 0]], det_sigma_m=[float("nan")], det_lr=[2.0])
    with pytest.raises(E.NonFiniteFieldError):
        _reading(p_f=float("inf"))


@pytest.mark.parametrize(
    "make",
    [
        lambda: CimDelta(-1, 0, 0, [0], [[0, 0]], [True]),
        lambda: CimDelta(65536, 0, 0, [0], [[0, 0]], [True]),
        lambda: CimDelta(0, 2**32, 0, [0], [[0, 0]], [True]),
        lambda: CimDelta(0, 0, -5, [0], [[0, 0]], [True]),
        lambda: CimDelta(0, 0, 0, [0], [[0, 0]], [True, False]),
        lambda: CimDelta(0, 0, 0, [0], [[0.5, 0]], [True]),
        lambda: CimDelta(0, 0, 0, [0], [[0, 0, 0]], [True]),
        lambda: CimDelta(0, 0, 0, [0], [[-1, 0]], [True]),
        lambda: CimDelta(0, 0, 0, [0], [[0, 0]], [2]),
        lambda: CimDelta(True, 0, 0, [0], [[0, 0]], [True]),
        lambda: CimDelta(0, 5, 0, [6], [[0, 0]], [True]),
        lambda: CimDelta(0, 5, 0, [1, 2], [[0, 0]], [True]),
        lambda: CimDelta(0, 5, 0, [1], [[0, 0]], [True], lr=[0.0]),
        lambda: CimDelta(0, 5, 0, [1], [[0, 0]], [True], lr=[float("inf")]),
        lambda: CimDelta(0, 5, 0, [1], [[0, 0]], [True], lr=[2.0, 3.0]),
        lambda: PlanMsg(0, 0, (0, 0, 8), [], np.zeros((0, 2), int)),
        lambda: PlanMsg(0, 0, (5, 5, 0), [2], [[5, 6]]),
        lambda: PlanMsg(0, 0, (5, 5, 0), [0], [[5, 7]]),
        lambda: PlanMsg(0, 0, (5, 5), [0], [[5, 6]]),
        lambda: AgentState(0, 0, 0, 0, 0, float("nan"), (0, 0), 0, 2, True, True, 0),
        lambda: AgentState(0, 0, 0, 900_000_001, 0, 0.0, (0, 0), 0, 2, True, True, 0),
        lambda: AgentState(0, 0, 0, 0, 0, 0.0, (0, 0), 8, 2, True, True, 0),
        lambda: AgentState(0, 0, 0, 0, 0, 0.0, (0, 0), 0, 99, True, True, 0),
        lambda: AgentState(0, 0, 0, 0, 0, 0.0, (0, 0), 0, 2, True, True, 0, digest=b"x"),
        lambda: AgentState(0, 0, 0, 0, 0, 1e39, (0, 0), 0, 2, True, True, 0),
        lambda: MapDigest(0, 0, bytes(16), np.full((2, 2), np.nan)),
        lambda: MapDigest(0, 0, bytes(16), np.zeros((256, 1))),
        lambda: ClockTick(0, 0, float("nan")),
        lambda: ClockTick(0, 0, 0.0),
        lambda: ClockHold(0, 1, 0),
        lambda: ClockHold(0, True, 0, reason=77),
        lambda: VehicleTruth(0, 0, 0, 0, 0.0, 360.0, 0.0, 0.0, False, 0),
        lambda: VehicleTruth(0, 0, 0, 0, 0.0, 0.0, 0.0, -1.0, False, 0),
        lambda: VehicleTruth(0, 0, 0, 0, 0.0, 0.0, float("inf"), 0.0, False, 0),
        lambda: _reading(p_d=0.05, p_f=0.1),  # p_d must beat p_f
        lambda: _reading(p_f=0.0),
        lambda: _reading(p_d=float("nan")),
        lambda: _reading(polygon_e7=[[0, 0], [1, 1], [2, 0]]),  # two footprints
        lambda: _reading(cells=None),  # none
        lambda: _reading(cells=None, polygon_e7=[[0, 0], [1, 1]]),  # two vertices
        lambda: _reading(det_pos_e7=[[900_000_001, 0]], det_sigma_m=[1.0], det_lr=[2.0]),
        lambda: _reading(det_pos_e7=[[0, 0]], det_sigma_m=[0.0], det_lr=[2.0]),
        lambda: _reading(det_pos_e7=[[0, 0]], det_sigma_m=[float("nan")], det_lr=[2.0]),
        lambda: _reading(det_pos_e7=[[0, 0]], det_sigma_m=[5.0], det_lr=[-1.0]),
        lambda: _reading(det_pos_e7=[[0, 0]], det_sigma_m=[5.0, 5.0], det_lr=[2.0]),
        lambda: _reading(sensor_id=65536),
    ],
)
def test_invalid_fields_rejected_at_construction(make):
    with pytest.raises(E.InvalidFieldError):
        make()


def test_oversized_message_cannot_be_encoded():
    n = MAX_MESSAGE_BYTES // 9 + 1
    m = CimDelta(0, 0, 0, np.zeros(n, int), np.zeros((n, 2), int), np.zeros(n, bool))
    with pytest.raises(E.OversizedMessageError):
        encode(m)


def test_encode_rejects_foreign_objects():
    with pytest.raises(E.MessageError):
        encode(object())  # type: ignore[arg-type]


# --- decode rejections ------------------------------------------------------------------------


def _expect(exc_type, data, **kw):
    with pytest.raises(exc_type) as ei:
        decode(data, **kw)
    assert ei.value.__cause__ is None  # a checked rejection, not the safety net
    assert str(ei.value)
    return ei.value


def test_rejects_truncated():
    data = encode(DELTA)
    _expect(E.TruncatedMessageError, b"")
    _expect(E.TruncatedMessageError, data[:5])
    for cut in (HEADER_BYTES, len(data) - 1):
        _expect(E.TruncatedMessageError, data[:cut])


def test_rejects_trailing_bytes():
    _expect(E.MalformedMessageError, encode(TICK) + b"\x00")


def test_rejects_oversized():
    _expect(E.OversizedMessageError, b"SW" + bytes(MAX_MESSAGE_BYTES))
    head = struct.pack("<2sBBII", b"SW", 2, 2, MAX_MESSAGE_BYTES, 0)
    _expect(E.OversizedMessageError, head)


def test_rejects_bad_magic_version_type():
    data = bytearray(encode(TICK))
    _expect(E.BadMagicError, b"XX" + bytes(data[2:]))
    _expect(E.UnknownVersionError, _frame(6, _payload(TICK), version=3))
    _expect(E.UnknownVersionError, _frame(6, _payload(TICK), version=1))
    _expect(E.UnknownVersionError, _frame(2, _payload(DELTA), version=1))
    _expect(E.UnknownVersionError, _frame(1, RETIRED_TYPE_1[HEADER_BYTES:], version=1))
    _expect(E.UnknownVersionError, _frame(6, _payload(TICK), version=0))
    _expect(E.UnknownMessageTypeError, _frame(0, _payload(TICK)))
    _expect(E.UnknownMessageTypeError, _frame(200, _payload(TICK)))
    # type code 1 is not assigned: its bytes of an earlier schema are refused
    _expect(E.UnknownMessageTypeError, RETIRED_TYPE_1)
    _expect(E.UnknownMessageTypeError, _frame(1, _payload(DELTA)))


def test_rejects_bad_crc():
    data = bytearray(encode(STATE))
    data[-1] ^= 0x01
    _expect(E.ChecksumError, bytes(data))
    data = bytearray(encode(STATE))
    data[9] ^= 0x80  # the CRC itself
    _expect(E.ChecksumError, bytes(data))


def test_rejects_payload_of_wrong_length_for_type():
    # a ClockHold payload under a ClockTick type code, with a valid CRC
    _expect(E.TruncatedMessageError, _frame(6, _payload(HOLD)))
    _expect(E.MalformedMessageError, _frame(7, _payload(HOLD) + b"\x00"))


def test_rejects_counts_that_do_not_match_payload():
    p = bytearray(_payload(DELTA))
    struct.pack_into("<I", p, 15, 1000)  # n larger than sent
    _expect(E.MalformedMessageError, _frame(2, bytes(p)))
    p = bytearray(_payload(DELTA))
    struct.pack_into("<I", p, 15, 1)  # n smaller than sent -> trailing bytes
    _expect(E.MalformedMessageError, _frame(2, bytes(p)))


def test_rejects_unknown_flags_and_non_boolean_bytes():
    p = bytearray(_payload(DELTA))
    p[14] = 0x03  # CimDelta flags: bit 1 is not defined
    _expect(E.InvalidFieldError, _frame(2, bytes(p)))
    p = bytearray(_payload(DELTA_LR))
    p[14] = 0x00  # flag clear but the likelihood ratios present
    _expect(E.MalformedMessageError, _frame(2, bytes(p)))
    p = bytearray(_payload(DELTA))
    p[19 + 8 + 8] = 2  # detected byte of the first cell
    _expect(E.InvalidFieldError, _frame(2, bytes(p)))
    p = bytearray(_payload(TICK))
    p[24] = 0x04  # ClockTick flags
    _expect(E.InvalidFieldError, _frame(6, bytes(p)))
    p = bytearray(_payload(HOLD))
    p[2] = 2  # ClockHold hold byte
    _expect(E.InvalidFieldError, _frame(7, bytes(p)))
    p = bytearray(_payload(TRUTH))
    p[34] = 5  # VehicleTruth armed byte
    _expect(E.InvalidFieldError, _frame(8, bytes(p)))
    p = bytearray(_payload(STATE))
    p[32] = 0x80  # AgentState flags
    _expect(E.InvalidFieldError, _frame(4, bytes(p)))


def test_rejects_out_of_range_fields_on_the_wire():
    p = bytearray(_payload(PLAN))
    p[10] = 8  # plan start heading
    _expect(E.InvalidFieldError, _frame(3, bytes(p)))
    p = bytearray(_payload(PLAN))
    p[13] = 2  # first move
    _expect(E.InvalidFieldError, _frame(3, bytes(p)))
    p = bytearray(_payload(PLAN))
    p[16] = 9  # a cell that does not follow the moves
    _expect(E.InvalidFieldError, _frame(3, bytes(p)))
    p = bytearray(_payload(STATE))
    struct.pack_into("<f", p, 22, float("nan"))  # AgentState alt_m
    _expect(E.InvalidFieldError, _frame(4, bytes(p)))
    p = bytearray(_payload(STATE))
    p[31] = 77  # AgentState status
    _expect(E.InvalidFieldError, _frame(4, bytes(p)))
    p = bytearray(_payload(STATE))
    struct.pack_into("<i", p, 14, 2**31 - 1)  # lat_e7 beyond 90 deg
    _expect(E.InvalidFieldError, _frame(4, bytes(p)))
    p = bytearray(_payload(DELTA))
    struct.pack_into("<I", p, 19, 10)  # obs step after the message step
    _expect(E.InvalidFieldError, _frame(2, bytes(p)))
    p = bytearray(_payload(DIGEST))
    struct.pack_into("<f", p, 24, float("inf"))  # coarse value
    _expect(E.InvalidFieldError, _frame(5, bytes(p)))
    p = bytearray(_payload(DIGEST))
    p[23] = 0  # by = 0 with bx = 1
    _expect(E.MalformedMessageError, _frame(5, bytes(p)))
    p = bytearray(_payload(TICK))
    struct.pack_into("<d", p, 16, -1.0)  # speedup
    _expect(E.InvalidFieldError, _frame(6, bytes(p)))
    p = bytearray(_payload(HOLD))
    p[11] = 99  # hold reason
    _expect(E.InvalidFieldError, _frame(7, bytes(p)))
    p = bytearray(_payload(TRUTH))
    struct.pack_into("<f", p, 22, 400.0)  # heading_deg
    _expect(E.InvalidFieldError, _frame(8, bytes(p)))


def test_rejects_out_of_area_cells():
    for m in (DELTA, PLAN, STATE, READING):
        data = encode(m)
        decode(data, area_shape=(9, 9))
        _expect(E.OutOfAreaCellError, data, area_shape=(4, 4))
    # the plan's start state is checked as well as its cells
    p = PlanMsg(0, 0, (10, 1, 6), [0], [[9, 1]])
    _expect(E.OutOfAreaCellError, encode(p), area_shape=(10, 10))
    # messages without cells ignore area_shape
    decode(encode(TICK), area_shape=(1, 1))
    _expect(E.InvalidFieldError, encode(DELTA), area_shape="bad")


def test_rejects_non_bytes():
    for bad in (None, 12, "SW", 3.0, [1, 2]):
        with pytest.raises(E.MessageError):
            decode(bad)


def test_decode_header():
    h = decode_header(encode(PLAN))
    assert h.type is MsgType.PLAN and h.version == 2 and h.payload_len == 28


# --- fuzzing: nothing but MessageError, ever --------------------------------------------------


def _decode_or_error(data: bytes, **kw) -> None:
    try:
        decode(data, **kw)
    except E.MessageError as exc:
        assert exc.__cause__ is None, f"safety net used: {exc!r}"


_FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_FUZZ
@given(st.binary(max_size=200))
def test_fuzz_random_bytes(data):
    _decode_or_error(data)
    _decode_or_error(b"SW\x01" + data)


@_FUZZ
@given(st.sampled_from(range(len(MSGS))), st.data())
def test_fuzz_mutated_valid_messages(i, data):
    buf = bytearray(encode(MSGS[i]))
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(buf) - 1))
        buf[pos] = data.draw(st.integers(0, 255))
    _decode_or_error(bytes(buf), area_shape=(10, 10))


@_FUZZ
@given(st.sampled_from(range(len(MSGS))), st.data())
def test_fuzz_mutated_payload_with_valid_crc(i, data):
    # Fix the CRC after mutating, so the payload validation itself is exercised.
    m = MSGS[i]
    p = bytearray(_payload(m))
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(p) - 1))
        p[pos] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, 3))
    extra = data.draw(st.binary(max_size=3))
    body = bytes(p[: len(p) - cut]) + extra
    mtype = data.draw(st.sampled_from([int(m.TYPE)] * 3 + list(range(1, 9))))
    _decode_or_error(_frame(mtype, body), area_shape=(10, 10))


@_FUZZ
@given(
    st.integers(0, 65535),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**64 - 1),
    st.lists(st.tuples(st.integers(0, 65535), st.integers(0, 65535), st.booleans(),
                       st.floats(0.0, 1.0), st.none() | st.floats(1e-6, 1e6)), max_size=30),
    st.booleans(),
)
def test_property_delta_round_trip(uav, step, t, obs, with_lr):
    cells = np.array([(x, y) for x, y, *_ in obs], dtype=np.int64).reshape(-1, 2)
    det = np.array([o[2] for o in obs], dtype=bool)
    steps = np.array([int(step * o[3]) for o in obs], dtype=np.int64)
    lr = [float("nan") if o[4] is None else o[4] for o in obs] if with_lr else None
    m = CimDelta(uav, step, t, steps, cells, det, lr=lr)
    assert decode(encode(m)) == m


@_FUZZ
@given(
    st.integers(0, 40),
    st.integers(0, 40),
    st.integers(0, 7),
    st.lists(st.integers(-1, 1), max_size=12),
)
def test_property_plan_round_trip(x, y, h, moves):
    cells = plan_cells((x + 20, y + 20, h), moves)
    m = PlanMsg(1, 2, (x + 20, y + 20, h), moves, cells)
    assert decode(encode(m)) == m


# --- map helpers ------------------------------------------------------------------------------


def test_map_digest():
    rng = np.random.default_rng(0)
    p = rng.random((12, 10))
    d = map_digest(p)
    assert len(d) == 16 and map_digest(p.copy()) == d
    q = p.copy()
    q[3, 4] = np.nextafter(q[3, 4], 2.0)
    assert map_digest(q) != d
    assert map_digest(q, decimals=9) == map_digest(p, decimals=9)
    assert map_digest(p.reshape(10, 12)) != d  # shape is part of the digest
    assert map_digest(np.asfortranarray(p)) == d


def test_coarse_map():
    p = np.arange(12.0).reshape(4, 3)
    c = coarse_map(p, (2, 1))
    assert c.dtype == np.float32 and c.shape == (2, 1)
    assert c[0, 0] == pytest.approx(p[:2].mean()) and c[1, 0] == pytest.approx(p[2:].mean())
    assert coarse_map(p, (4, 3)).tolist() == p.astype(np.float32).tolist()
    with pytest.raises(E.InvalidFieldError):
        coarse_map(p, (5, 1))
    m = MapDigest(0, 1, map_digest(p), coarse_map(p, (2, 3)))
    assert decode(encode(m)) == m


# --- the JSON form of a detector reading ------------------------------------------------------


def test_reading_from_json() -> None:
    r = reading_from_json({"uav": 2, "sensor_id": 3, "time_s": 250.0, "p_d": 0.8, "p_f": 0.01,
                           "cells": [[3, 4], [4, 4]],
                           "detections": [{"lat": -35.25, "lon": 149.27, "sigma_m": 80,
                                           "lr": 1e6}]})
    assert (r.uav, r.sensor_id, r.time_us, r.utc) == (2, 3, 250_000_000, False)
    assert r.det_pos_e7.tolist() == [[-352_500_000, 1_492_700_000]]
    assert r.det_lr.tolist() == [pytest.approx(1e6)]
    u = reading_from_json({"uav": 0, "utc": "2026-12-16T10:00:00Z", "p_d": 0.9, "p_f": 0.05,
                           "polygon": [[-35.0, 149.0], [-35.0, 149.1], [-35.1, 149.05]]})
    assert u.utc and u.time_us == 1_797_415_200_000_000 and u.polygon_e7.shape == (3, 2)
    assert u.n_detections == 0


@pytest.mark.parametrize("obj,needle", [
    ([], "JSON object"),
    ({"uav": 0, "time_s": 1, "p_d": 0.9, "p_f": 0.05, "cells": [[1, 1]], "x": 1}, "unknown keys"),
    ({"time_s": 1, "p_d": 0.9, "p_f": 0.05, "cells": [[1, 1]]}, "missing 'uav'"),
    ({"uav": 0, "p_d": 0.9, "p_f": 0.05, "cells": [[1, 1]]}, "exactly one of 'time_s'"),
    ({"uav": 0, "time_s": 1, "utc": "2026-12-16T10:00:00Z", "p_d": 0.9, "p_f": 0.05,
      "cells": [[1, 1]]}, "exactly one of 'time_s'"),
    ({"uav": 0, "utc": "noon", "p_d": 0.9, "p_f": 0.05, "cells": [[1, 1]]}, "time"),
    ({"uav": 0, "time_s": -1, "p_d": 0.9, "p_f": 0.05, "cells": [[1, 1]]}, ">= 0"),
    ({"uav": 0, "time_s": 1, "p_d": 0.9, "p_f": 0.05, "cells": [[1, 1]],
      "detections": [{"lat": 1.0, "lon": 2.0}]}, "detections[0]"),
    ({"uav": 0, "time_s": 1, "p_d": 0.9, "p_f": 0.05, "cells": [[1, 1]],
      "detections": [{"lat": 1.0, "lon": 2.0, "sigma_m": float("nan"), "lr": 2.0}]},
     "NaN or infinite"),
    ({"uav": 0, "time_s": 1, "p_d": 0.9, "p_f": 0.05, "polygon": "x"}, "polygon"),
])
def test_bad_json_readings_are_refused_naming_the_key(obj, needle) -> None:
    with pytest.raises(E.InvalidFieldError) as ei:
        reading_from_json(obj)
    assert needle in str(ei.value)
