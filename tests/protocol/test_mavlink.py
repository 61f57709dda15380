"""protocol.mavlink: modes, setpoints, companion heartbeat, signing, the link and transport."""

from __future__ import annotations

import hashlib
import math
import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import mavlink as pm
from protocol.mavlink import MavConnection, MavLink, MavlinkError, mavlink2


def test_mode_numbers_match_ardupilot() -> None:
    assert pm.mode_number("GUIDED", "copter") == 4
    assert pm.mode_number("loiter", "copter") == 5
    assert pm.mode_number("RTL", "copter") == 6
    assert pm.mode_number("GUIDED", "plane") == 15
    assert pm.mode_number("LOITER", "plane") == 12
    assert pm.mode_number("RTL", "plane") == 11
    assert pm.mode_name(15, "plane") == "GUIDED"
    assert pm.mode_name(4, "copter") == "GUIDED"
    assert pm.mode_name(99, "plane") == "MODE(99)"
    for kind in pm.VEHICLE_KINDS:
        table = pm.mode_table(kind)
        assert len(set(table.values())) == len(table)
        for name, num in table.items():
            assert pm.mode_name(num, kind) == name
    with pytest.raises(MavlinkError):
        pm.mode_number("NOPE", "plane")
    with pytest.raises(MavlinkError):
        pm.mode_table("boat")
    assert pm.vehicle_kind(mavlink2.MAV_TYPE_QUADROTOR) == "copter"
    assert pm.vehicle_kind(mavlink2.MAV_TYPE_FIXED_WING) == "plane"


def _roundtrip(msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    tx, rx = MavLink(1, 191), MavLink(2, 1)
    out = rx.feed(tx.encode(msg))
    assert len(out) == 1
    return out[0]


def test_position_target_is_position_only_relative_alt() -> None:
    msg = pm.position_target_global_int(1, 1, -35.1234567, 149.7654321, 120.0, time_boot_ms=5)
    m = _roundtrip(msg)
    assert m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
    assert m.coordinate_frame == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT == 6
    assert m.type_mask == 0b110111111000  # x, y, z used; velocity/accel/yaw ignored
    assert m.type_mask & pm.POSITION_IGNORE_BITS == 0
    assert (m.lat_int, m.lon_int, m.alt) == (-351234567, 1497654321, 120.0)
    assert (m.target_system, m.target_component) == (1, 1)
    for bad in ((math.nan, 0.0, 10.0), (0.0, 181.0, 10.0), (0.0, 0.0, math.inf)):
        with pytest.raises(MavlinkError):
            pm.position_target_global_int(1, 1, *bad)


def test_do_reposition_is_command_int() -> None:
    m = _roundtrip(pm.do_reposition(3, 1, 47.5, 8.25, 100.0))
    assert m.get_type() == "COMMAND_INT"
    assert m.command == mavlink2.MAV_CMD_DO_REPOSITION == 192
    assert m.frame == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (m.x, m.y, m.z) == (475000000, 82500000, 100.0)
    assert int(m.param2) & mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert m.param1 == -1.0 and math.isnan(m.param4)


def test_companion_heartbeat() -> None:
    tx = MavLink(1, pm.COMPANION_COMPONENT)
    m = MavLink(9, 1).feed(tx.encode(pm.companion_heartbeat()))[0]
    assert m.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
    assert m.get_srcComponent() == mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER == 191


def test_command_long_params() -> None:
    m = _roundtrip(pm.command_long(1, 1, 400, 1))
    assert (m.command, m.param1, m.param7) == (400, 1.0, 0.0)
    with pytest.raises(MavlinkError):
        pm.command_long(1, 1, 400, *range(8))


def test_signing_key_file_forms(tmp_path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex().upper() + "\n")
    (tmp_path / "pass").write_text("  correct horse battery staple \n")
    (tmp_path / "empty").write_text(" \n")
    assert pm.load_signing_key(tmp_path / "raw") == raw
    assert pm.load_signing_key(tmp_path / "hex") == raw
    want = hashlib.sha256(b"correct horse battery staple").digest()
    assert pm.load_signing_key(tmp_path / "pass") == want
    with pytest.raises(MavlinkError):
        pm.load_signing_key(tmp_path / "empty")
    with pytest.raises(MavlinkError):
        pm.load_signing_key(tmp_path / "missing")
    with pytest.raises(MavlinkError):
        pm.setup_signing(MavLink(1, 1).mav, b"short", unix_s=time.time())


def test_signed_link_rejects_unsigned_and_wrong_key() -> None:
    key = bytes(32)
    now = time.time()
    rx = MavLink(1, 1, signing_key=key, signing_unix_s=now)
    hb = pm.companion_heartbeat()
    assert rx.feed(MavLink(2, 191).encode(hb)) == []
    assert rx.rx_bad_signature == 1
    wrong = MavLink(2, 191, signing_key=b"\x01" * 32, signing_unix_s=now)
    assert rx.feed(wrong.encode(hb)) == []
    assert rx.rx_bad_signature == 2
    good = MavLink(2, 191, signing_key=key, signing_unix_s=now)
    assert [m.get_type() for m in rx.feed(good.encode(hb))] == ["HEARTBEAT"]
    # the timestamp must advance: a replayed frame is refused
    frame = good.encode(hb)
    assert len(rx.feed(frame)) == 1
    assert rx.feed(frame) == []
    # a forged frame far in the future does not lock the genuine sender out
    forger = MavLink(2, 191, signing_key=b"\x02" * 32, signing_unix_s=now + 3600)
    assert rx.feed(forger.encode(hb)) == []
    assert len(rx.feed(good.encode(hb))) == 1


def test_feed_survives_garbage_truncation_and_bad_crc() -> None:
    tx, rx = MavLink(1, 1), MavLink(2, 1)
    frame = tx.encode(pm.companion_heartbeat())
    bad_crc = bytearray(tx.encode(pm.companion_heartbeat()))
    bad_crc[-1] ^= 0xFF
    stream = b"\x00garbage\xfe\x03" + bytes(bad_crc) + frame[:5]
    assert rx.feed(stream) == []
    assert rx.rx_errors >= 1
    # the truncated frame's tail arrives later and a good frame follows
    out = rx.feed(frame[5:] + frame)
    assert [m.get_type() for m in out] == ["HEARTBEAT", "HEARTBEAT"]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_feed_never_raises(chunks: list[bytes]) -> None:
    rx = MavLink(2, 1)
    good = MavLink(1, 1).encode(pm.companion_heartbeat())
    for c in chunks:
        rx.feed(c)
    # after any garbage the parser finds clean frames again: at worst a fake start marker
    # claims a 255-byte payload (MAVLink 1 has no header check), then the frame fails its
    # CRC and the parser re-scans, recovering the frames it had swallowed
    got = []
    for _ in range(14):  # 14 * 21 bytes > 263 bytes, the longest claimed frame
        got += rx.feed(good)
    assert sum(m.get_type() == "HEARTBEAT" for m in got) >= 10


@pytest.mark.parametrize(
    ("url", "want"),
    [
        ("tcp:127.0.0.1:5760", ("tcp", "127.0.0.1", 5760)),
        ("tcpin:0.0.0.0:5762", ("tcpin", "0.0.0.0", 5762)),
        ("udpin:0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
        ("udp::14550", ("udpin", "0.0.0.0", 14550)),
        ("udpout:10.0.0.2:14550", ("udpout", "10.0.0.2", 14550)),
        ("/dev/ttyACM0,115200", ("serial", "/dev/ttyACM0", 115200)),
        ("/dev/ttyUSB0", ("serial", "/dev/ttyUSB0", 57600)),
        ("serial:/dev/ttyS1:921600", ("serial", "/dev/ttyS1", 921600)),
    ],
)
def test_parse_url(url: str, want: tuple) -> None:
    assert pm.parse_url(url) == want


@pytest.mark.parametrize("url", ["tcp:host", "tcp:h:99999", "http://x", "/dev/tty,fast"])
def test_parse_url_rejects(url: str) -> None:
    with pytest.raises(MavlinkError):
        pm.parse_url(url)


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _recv_until(conn: MavConnection, other: MavConnection | None, msg, timeout_s: float = 3.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if other is not None:
            other.send(msg)
        got = conn.recv(0.05)
        if got:
            return got
    raise AssertionError("nothing received")


def test_connection_tcp_pair_and_reconnect() -> None:
    port = _free_port()
    server = MavConnection(f"tcpin:127.0.0.1:{port}", MavLink(1, 1))
    client = MavConnection(f"tcp:127.0.0.1:{port}", MavLink(255, 190))
    try:
        got = _recv_until(server, client, pm.companion_heartbeat())
        assert got[0].get_srcSystem() == 255
        assert client.connected
        back = _recv_until(client, server, pm.command_long(255, 190, 511, 33, 1e6))
        assert back[0].get_type() == "COMMAND_LONG"
        # the client drops; the server serves the next one
        client.close()
        client2 = MavConnection(f"tcp:127.0.0.1:{port}", MavLink(254, 190))
        try:
            deadline = time.monotonic() + 3.0
            seen: set[int] = set()
            while time.monotonic() < deadline and 254 not in seen:
                client2.send(pm.companion_heartbeat())
                seen |= {m.get_srcSystem() for m in server.recv(0.05)}
            assert 254 in seen
        finally:
            client2.close()
    finally:
        server.close()
        client.close()


def test_connection_udp_answers_last_sender() -> None:
    port = _free_port(socket.SOCK_DGRAM)
    server = MavConnection(f"udpin:127.0.0.1:{port}", MavLink(1, 1))
    client = MavConnection(f"udpout:127.0.0.1:{port}", MavLink(255, 190))
    try:
        assert not server.send(pm.companion_heartbeat())  # nobody to answer yet
        _recv_until(server, client, pm.companion_heartbeat())
        got = _recv_until(client, server, pm.companion_heartbeat())
        assert got[0].get_srcSystem() == 1
    finally:
        server.close()
        client.close()
