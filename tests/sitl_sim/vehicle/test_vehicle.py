"""The vehicle simulator's MAVLink services against a scripted ground station.

Identity and streams (rates checked in sim time on a :class:`ManualClock`), parameters,
FTP, missions, commands, several links, signing, the UDP stream, the port layout, config
errors, and random message contents at every handler. Flight is in ``test_vehicle_flight``.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import time
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import GroundStation
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc
from vehicle_helpers import (
    M,
    boot_ms,
    gcs,
    loop_pass,
    make_vehicle,
    manual_vehicle,
    on_grid,
    run_sim,
)

from autonomy.cli import main as swarm_main
from protocol import mavlink as pm
from protocol.clock import ManualClock
from protocol.config import ConfigError, load
from protocol.mavlink import MavLink
from sitl_sim.vehicle import Vehicle, VehicleConfig
from sitl_sim.vehicle.links import Link


@pytest.fixture
def vehicle() -> Iterator[Vehicle]:
    v, _ = make_vehicle()
    yield v
    v.stop()
    assert v.error is None


@pytest.fixture
def client(vehicle: Vehicle) -> Iterator[GroundStation]:
    c = gcs(vehicle.ports["serial0"])
    c.wait("HEARTBEAT")
    yield c
    c.close()


# ------------------------------------------------------------------------ identity, streams


def test_heartbeat_identity_and_default_streams() -> None:
    v, clock, client = manual_vehicle(port="serial0")
    try:
        hb = client.wait("HEARTBEAT")
        assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.type == M.MAV_TYPE_FIXED_WING
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.custom_mode == pm.mode_number("MANUAL", "plane")
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        msgs = run_sim(client, clock, 10.0)  # 10 s of sim time in 50 ms steps
        types = {m.get_type() for m in msgs}
        for t in ("SYS_STATUS", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "GPS_RAW_INT",
                  "HOME_POSITION", "SYSTEM_TIME", "EXTENDED_SYS_STATE"):
            assert t in types, t
        gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
        assert abs(gpi[-1].lat - round(-35.363262 * 1e7)) <= 1
        assert gpi[-1].alt == 584000
        # time_boot_ms is sim time since boot, and the default 4 Hz (sim) position stream
        # has one message on every 250 ms slot of it
        ts = boot_ms(msgs, "GLOBAL_POSITION_INT")
        assert on_grid(ts, 250) and ts[-1] == 10_000, ts
        assert on_grid(boot_ms(msgs, "SYSTEM_TIME"), 1000)
        st = next(m for m in msgs if m.get_type() == "SYSTEM_TIME")
        assert st.time_unix_usec > 1.6e15
    finally:
        client.close()
        v.stop()
    assert v.error is None


def test_autopilot_version_home_and_request_message(client: GroundStation) -> None:
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = client.wait("AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.flight_sw_version >> 24 == 4
    assert client.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0
    client.wait("AUTOPILOT_VERSION")
    client.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = client.wait("HOME_POSITION")
    assert home.latitude == round(-35.363262 * 1e7)
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_FAILED


def test_set_message_interval_and_request_data_stream() -> None:
    v, clock, client = manual_vehicle(port="serial0")
    try:
        client.wait("HEARTBEAT")
        # 10 Hz sim: one GLOBAL_POSITION_INT on every 100 ms slot of sim time
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100_000) == 0
        assert client.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 33) == 0  # reply before the ACK
        assert client.last["MESSAGE_INTERVAL"].interval_us == 100_000
        msgs = run_sim(client, clock, 3.0)
        ts = boot_ms(msgs, "GLOBAL_POSITION_INT")
        assert on_grid(ts[1:], 100) and len(ts) >= 30, ts  # [0]: due at once on the change
        # disable ATTITUDE, REQUEST_DATA_STREAM position off
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == 0
        client.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 0,
                                                          0))
        loop_pass(client)  # what was in flight
        types = [m.get_type() for m in run_sim(client, clock, 2.0)]
        assert "ATTITUDE" not in types and "GLOBAL_POSITION_INT" not in types
        assert "VFR_HUD" in types
        # ALL at 2 Hz brings them back
        client.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1))
        msgs = run_sim(client, clock, 3.0)
        assert "ATTITUDE" in {m.get_type() for m in msgs}
        assert on_grid(boot_ms(msgs, "GLOBAL_POSITION_INT")[1:], 500)
        # absurd rates are clamped (to 50 Hz), unknown ids DENIED with a text (ArduPilot)
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 1) == 0
        ts = boot_ms(run_sim(client, clock, 0.5, step_s=0.01), "GLOBAL_POSITION_INT")
        assert on_grid(ts[1:], 20), ts
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1000) == (
            M.MAV_RESULT_DENIED)
        assert client.text("No ap_message") == "No ap_message for mavlink id (12345)"
        assert client.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 12345) == M.MAV_RESULT_FAILED
        assert client.last["MESSAGE_INTERVAL"].interval_us == 0
    finally:
        client.close()
        v.stop()
    assert v.error is None


def test_rates_are_per_link(vehicle: Vehicle, client: GroundStation) -> None:
    other = gcs(vehicle.ports["serial1"])
    try:
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == 0
        client.collect(0.1)
        assert "ATTITUDE" not in {m.get_type() for m in client.collect(0.3)}
        other.wait("ATTITUDE")
    finally:
        other.close()


# ------------------------------------------------------------------------ params, ftp, misc


def test_params_list_read_set(client: GroundStation, vehicle: Vehicle) -> None:
    client.send(M.MAVLink_param_request_list_message(1, 1))
    got: dict[str, Any] = {}
    while len(got) < len(vehicle.params):
        m = client.wait("PARAM_VALUE")
        got[pm.text_of(m.param_id)] = m
    assert got["SYSID_THISMAV"].param_value == 1
    assert got["AIRSPEED_MAX"].param_value == vehicle.cfg.airspeed_max_mps
    assert {m.param_count for m in got.values()} == {len(vehicle.params)}
    client.send(M.MAVLink_param_request_read_message(1, 1, b"WP_LOITER_RAD", -1))
    assert client.wait("PARAM_VALUE").param_value == vehicle.cfg.loiter_radius_m
    client.send(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert pm.text_of(client.wait("PARAM_VALUE").param_id) == "SYSID_THISMAV"
    # WP_LOITER_RAD is an INT16 (as on ArduPlane): a set is rounded
    client.send(M.MAVLink_param_set_message(1, 1, b"WP_LOITER_RAD", 3.6, M.MAV_PARAM_TYPE_INT16))
    m = client.wait("PARAM_VALUE", lambda m: pm.text_of(m.param_id) == "WP_LOITER_RAD")
    assert m.param_value == 4.0 and vehicle.params["WP_LOITER_RAD"] == 4.0
    assert m.param_type == M.MAV_PARAM_TYPE_INT16
    # out of range: refused, current value re-sent, reason in STATUSTEXT
    client.send(M.MAVLink_param_set_message(1, 1, b"WP_LOITER_RAD", -5, M.MAV_PARAM_TYPE_INT16))
    m = client.wait("PARAM_VALUE", lambda m: pm.text_of(m.param_id) == "WP_LOITER_RAD")
    assert m.param_value == 4.0
    assert "out of range" in client.text("Param refused")
    client.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1, M.MAV_PARAM_TYPE_REAL32))
    client.text("unknown")


def test_ftp_is_nakked_and_a_new_mission_is_its_home_item(client: GroundStation) -> None:
    hdr = bytes([1, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0]) + b"@PARAM/param.pck"
    client.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(hdr.ljust(251, b"\0"))))
    r = bytes(client.wait("FILE_TRANSFER_PROTOCOL").payload)
    assert r[3] == 129 and r[5] == 4 and r[12] == 10  # NAK of OpenFileRO: FileNotFound
    assert int.from_bytes(r[0:2], "little") == 2
    client.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    assert client.wait("MISSION_COUNT").count == 1  # home (ArduPilot's AP_Mission)
    client.send(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_FENCE))
    assert client.wait("MISSION_COUNT").count == 0
    client.send(M.MAVLink_timesync_message(0, 12345))
    assert client.wait("TIMESYNC").ts1 == 12345


def test_every_command_is_acked(client: GroundStation) -> None:
    for cmd in (31000, 42424, M.MAV_CMD_DO_SET_SERVO, M.MAV_CMD_PREFLIGHT_CALIBRATION):
        assert client.command(cmd, 1, 2, 3) == M.MAV_RESULT_UNSUPPORTED
    msg = M.MAVLink_command_int_message(1, 1, 0, 31001, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert client.command_int(msg) == M.MAV_RESULT_UNSUPPORTED
    # commands for another system are not ours to answer
    client.send(pm.command_long(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    assert "COMMAND_ACK" not in {m.get_type() for m in client.collect(0.2)}


# ------------------------------------------------------------------------ robustness, links


def test_garbage_and_bad_frames_do_not_hurt(client: GroundStation, vehicle: Vehicle) -> None:
    raw = socket.create_connection(("127.0.0.1", vehicle.ports["serial0"]))
    try:
        good = MavLink(255, 190).encode(pm.command_long(1, 1, 42424))
        bad_crc = bytearray(good)
        bad_crc[-2] ^= 0x55
        unknown = bytearray(good)
        unknown[7] = 0xEE  # message id 0xEE.. (unknown, CRC unverifiable)
        raw.sendall(os.urandom(5000) + bytes(bad_crc) + good[:7] + bytes(unknown) + b"\xfd" * 50)
        raw.sendall(os.urandom(2000))
    finally:
        raw.close()
    # the vehicle still answers everybody
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    deadline = time.monotonic() + 3
    while vehicle.rx_errors == 0 and time.monotonic() < deadline:
        client.collect(0.05)
    assert vehicle.error is None


def test_multiple_clients_and_reconnect(vehicle: Vehicle) -> None:
    a = gcs(vehicle.ports["serial0"])
    b = gcs(vehicle.ports["serial0"], sysid=250)
    comp = gcs(vehicle.ports["serial1"], compid=191)
    try:
        for c in (a, b, comp):
            c.wait("HEARTBEAT")
        assert vehicle.clients == 3
        a.close()
        b.wait("GLOBAL_POSITION_INT")
        a = gcs(vehicle.ports["serial0"])
        assert a.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        deadline = time.monotonic() + 2
        while vehicle.clients != 3 and time.monotonic() < deadline:
            a.collect(0.05)
        assert vehicle.clients == 3
    finally:
        for c in (a, b, comp):
            c.close()


def test_signing_vehicle_ignores_unsigned_commands(tmp_path) -> None:
    keyfile = tmp_path / "key"
    keyfile.write_text("swarm-search test passphrase\n")
    key = pm.load_signing_key(keyfile)
    v, _ = make_vehicle(signing_key_file=str(keyfile))
    plain = gcs(v.ports["serial0"])
    signed = gcs(v.ports["serial1"], signing_key=key)
    try:
        # a peer without the key still reads the (signed) telemetry ...
        plain.wait("HEARTBEAT")
        plain.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
        # ... but its commands are ignored: no ACK, not armed
        plain.send(pm.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        assert "COMMAND_ACK" not in {m.get_type() for m in plain.collect(0.3)}
        assert not v.autopilot.armed
        assert v.rx_errors >= 1
        assert signed.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert v.autopilot.armed
    finally:
        plain.close()
        signed.close()
        v.stop()


def test_udp_gcs_stream_and_replies() -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(3.0)
    port = gcs.getsockname()[1]
    v, _ = make_vehicle(gcs_udp=f"127.0.0.1:{port}")
    try:
        link = MavLink(255, 190)
        data, addr = gcs.recvfrom(65536)
        seen = {m.get_type() for m in link.feed(data)}
        while "GLOBAL_POSITION_INT" not in seen:
            seen |= {m.get_type() for m in link.feed(gcs.recvfrom(65536)[0])}
        gcs.sendto(link.encode(pm.command_long(1, 1, 42424)), addr)
        while True:
            acks = [m for m in link.feed(gcs.recvfrom(65536)[0]) if m.get_type() == "COMMAND_ACK"]
            if acks:
                assert acks[0].result == M.MAV_RESULT_UNSUPPORTED
                break
    finally:
        gcs.close()
        v.stop()


def test_ardupilot_port_layout() -> None:
    for _ in range(5):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1] - 30
        if base < 20000:
            continue
        try:
            v, _ = make_vehicle(instance=2, base_port=base)
        except Exception:
            continue
        try:
            assert v.ports["serial0"] == base + 20 and v.ports["serial1"] == base + 22
            c = gcs(v.ports["serial0"])
            assert c.wait("HEARTBEAT").get_srcSystem() == 3
            c.close()
        finally:
            v.stop()
        return
    pytest.fail("no free port block found")


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="airspeed_mps"):
        load(VehicleConfig, None, {"airspeed_mps": "55"})  # above airspeed_max_mps 50
    with pytest.raises(ConfigError, match="frame"):
        load(VehicleConfig, None, {"frame": "boat"})
    with pytest.raises(ConfigError, match="home"):
        load(VehicleConfig, None, {"home": "95,0,0,0"})
    with pytest.raises(ConfigError, match="gcs_udp"):
        load(VehicleConfig, None, {"gcs_udp": "nohost"})
    cfg = load(VehicleConfig, None, {"instance": "3", "home": "47.1,8.2,400,90"})
    assert cfg.sysid == 4 and cfg.home == (47.1, 8.2, 400.0, 90.0)


# ------------------------------------------------------------------------ handler fuzzing

_FUZZ_IDS = [
    M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, M.MAVLINK_MSG_ID_PARAM_SET,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
    M.MAVLINK_MSG_ID_SET_MODE, M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_TIMESYNC,
]


def _crc_valid_frame(msgid: int, payload: bytes) -> bytes:
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF,
                      msgid >> 16)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([M.mavlink_map[msgid].crc_extra]))
    return hdr + payload + struct.pack("<H", crc.crc)


@pytest.fixture(scope="module")
def airborne_vehicle() -> Iterator[Vehicle]:
    """A vehicle that is not running its loop: handlers and physics are driven by hand."""
    cfg = load(VehicleConfig, None, {"base_port": 0, "gcs_udp": "", "gps_warmup_s": 0.0})
    v = Vehicle(cfg, ManualClock())
    ap = v.autopilot
    v.act(ap.supervise(0.0))
    for result, events in (ap.set_mode(pm.mode_number("GUIDED", "plane")), ap.arm(1, 0),
                           ap.takeoff(50.0)):
        assert result == M.MAV_RESULT_ACCEPTED
        v.act(events)
    yield v
    v.close()


def test_no_message_content_breaks_a_handler(airborne_vehicle: Vehicle, caplog) -> None:
    v = airborne_vehicle
    a, b = socket.socketpair()
    lk = Link(MavLink(1, 1), a, None, "serial0:fuzz", v.port_intervals("serial0"))
    parser = MavLink(1, 1)

    @settings(max_examples=250, deadline=None)
    @given(st.sampled_from(_FUZZ_IDS), st.binary(min_size=1, max_size=80))
    def one(msgid: int, payload: bytes) -> None:
        for msg in parser.feed(_crc_valid_frame(msgid, payload)):
            v.services.handle(lk, msg)  # raises on a handler bug
        lk.outq.clear()
        lk.queued = 0
        for _ in range(3):
            v.act(v.autopilot.step(0.1))
        s = v.autopilot.state
        state = (s.n_m, s.e_m, s.alt_rel_m, s.vn_mps, s.ve_mps, s.yaw_rad, s.roll_rad,
                 s.pitch_rad)
        assert all(math.isfinite(x) for x in state), state
        for iv in lk.interval.values():
            assert iv == 0.0 or iv >= 1.0 / 50.0

    try:
        with caplog.at_level("ERROR"):
            one()
        assert not [r for r in caplog.records if r.levelname == "ERROR"]
    finally:
        a.close()
        b.close()


def test_cli_config_errors_and_listing(capsys) -> None:
    assert swarm_main(["vehicle", "--vehicle-set", "frame=boat"]) == 2
    assert "frame" in capsys.readouterr().err
    assert swarm_main(["vehicle", "--list-config"]) == 0
    assert "airspeed_max_mps" in capsys.readouterr().out
