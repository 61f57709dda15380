"""The world's truth over MAVLink: the pure conversion and stream requests, then the links
against an in-process fake of ArduPilot's SERIAL2 (streams nothing until asked)."""

from __future__ import annotations

import argparse
import math
import queue
import socket
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from protocol.errors import ConfigError
from protocol.keys import KeySpace
from protocol.mavlink import MavLink, mavlink2
from protocol.messages import ClockTick, DetectorReading, decode
from protocol.mission import load_scenario
from protocol.vehicle_clock import VehicleClock
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port, loopback_endpoint, open_session
from sitl_sim.world.cli import add_arguments, check_vehicle_flags
from sitl_sim.world.mavlink_samples import (
    IntervalRequests,
    LinkCounts,
    armed_of,
    course_speed,
    position_sample,
    sender_ok,
    wanted_intervals,
)
from sitl_sim.world.mavlink_truth import MavlinkTruth, ReceiptTime, serial2_port
from sitl_sim.world.model import TruthSample, WorldModel
from sitl_sim.world.process import WorldProcess

M = mavlink2
GPI = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
SYSTIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
LAT, LON, ALT_MM = -35.3587, 149.1707, 704_000  # 120 m above the small scenario's origin


def _gpi(lat_deg: float = LAT, lon_deg: float = LON, *, vx: int = 0, vy: int = 0,
         alt_mm: int = ALT_MM, boot_ms: int = 1000) -> M.MAVLink_global_position_int_message:
    return M.MAVLink_global_position_int_message(
        boot_ms, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), alt_mm, 120_000,
        vx, vy, 0, 0)


def _parsed(msg: M.MAVLink_message, sysid: int, compid: int) -> M.MAVLink_message:
    """``msg`` as received from system ``sysid`` component ``compid``."""
    out = MavLink(255, 25).feed(MavLink(sysid, compid).encode(msg))
    assert len(out) == 1
    return out[0]


# --------------------------------------------------------------------------- pure


@pytest.mark.parametrize(("vx", "vy", "course", "speed"), [
    (1000, 0, 0.0, 10.0), (0, 1000, 90.0, 10.0), (-1000, 0, 180.0, 10.0),
    (0, -1000, 270.0, 10.0), (300, 400, math.degrees(math.atan2(4, 3)), 5.0), (0, 0, 0.0, 0.0),
])
def test_course_and_ground_speed_from_vx_vy(vx: int, vy: int, course: float,
                                            speed: float) -> None:
    c, s = course_speed(vx, vy)
    assert c == pytest.approx(course) and s == pytest.approx(speed)


def test_a_global_position_int_is_the_sample_truth_gives() -> None:
    s = position_sample(_gpi(vx=-1200, vy=1600), uav=2, t_s=12.5, armed=True)
    assert s == TruthSample(2, 12.5, pytest.approx(LAT, abs=1e-9), pytest.approx(LON, abs=1e-9),
                            704.0, True, pytest.approx(180.0 - math.degrees(math.atan2(16, 12))),
                            pytest.approx(20.0))
    # before its first fix ArduPilot dead-reckons from (0, 0): no position
    assert position_sample(_gpi(0.0002969, -0.0000687, alt_mm=80), 0, 1.0, False) is None
    assert position_sample(_gpi(0.0, 0.0), 0, 1.0, False) is None


def test_armed_flag_and_sender() -> None:
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                     | M.MAV_MODE_FLAG_SAFETY_ARMED, 15, 4, 3)
    assert armed_of(hb)
    hb.base_mode = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not armed_of(hb)
    assert sender_ok(_parsed(_gpi(), 3, 1), 3)
    assert not sender_ok(_parsed(_gpi(), 4, 1), 3)  # another vehicle
    assert not sender_ok(_parsed(_gpi(), 3, 191), 3)  # its companion computer


def test_interval_requests_one_per_ack_with_retries_refusals_reboots_and_silence() -> None:
    c = LinkCounts()
    r = IntervalRequests(wanted_intervals(10.0, 4.0), c, timeout_wall_s=0.5, retries=1,
                         silent_wall_s=3.0)
    assert r.due(0.0) is None and r.done  # nothing before a link
    r.restart(0.0)
    assert r.due(0.0) == (GPI, 1e5)
    assert r.due(0.1) is None  # waiting for its ACK
    assert r.on_ack(M.MAV_RESULT_ACCEPTED) is None
    assert r.due(0.2) == (SYSTIME, 2.5e5)
    assert r.due(0.8) == (SYSTIME, 2.5e5)  # unanswered: once more
    assert r.due(1.4) is None and r.done  # given up
    assert (c.streams_asked, c.streams_unanswered, c.requests_sent) == (1, 1, 3)
    assert r.on_ack(M.MAV_RESULT_ACCEPTED) is None  # a late duplicate is not ours
    assert c.streams_asked == 1
    # a reboot: time_boot_ms back by more than a second, asked again; a refusal is kept
    assert not r.on_boot_time(50_000, 2.0)
    assert not r.on_boot_time(49_500, 2.1)
    assert r.on_boot_time(300, 2.2)
    assert (c.reboots, c.streams_reasked) == (1, 1)
    assert r.due(2.2) == (GPI, 1e5)
    assert r.on_ack(M.MAV_RESULT_DENIED) == (GPI, 1e5)
    assert r.refused == {GPI: M.MAV_RESULT_DENIED} and c.streams_refused == 1
    assert r.due(2.3) == (SYSTIME, 2.5e5)
    r.on_ack(M.MAV_RESULT_ACCEPTED)
    # positions flowing: no re-ask; silent for 3 s: asked again
    r.on_position(3.0)
    assert not r.check_silence(5.9)
    assert r.check_silence(6.1) and c.streams_reasked == 2 and r.refused == {}


def test_unread_streams_are_turned_off_once_per_round() -> None:
    c = LinkCounts()
    r = IntervalRequests(wanted_intervals(10.0, 4.0), c)
    r.restart(0.0)
    assert r.quiet(ATTITUDE) and not r.quiet(ATTITUDE)  # once
    assert not r.quiet(GPI) and not r.quiet(SYSTIME)  # read
    assert not r.quiet(M.MAVLINK_MSG_ID_HEARTBEAT) and not r.quiet(M.MAVLINK_MSG_ID_COMMAND_ACK)
    assert r.quiet(M.MAVLINK_MSG_ID_VFR_HUD)
    sent = []
    for k in range(4):
        sent.append(r.due(0.1 * k))
        r.on_ack(M.MAV_RESULT_ACCEPTED if k != 3 else M.MAV_RESULT_FAILED)
    assert sent == [(GPI, 1e5), (SYSTIME, 2.5e5), (ATTITUDE, -1.0),
                    (M.MAVLINK_MSG_ID_VFR_HUD, -1.0)]
    assert (c.streams_asked, c.streams_quieted, c.quiet_refused, c.streams_refused) == \
        (2, 1, 1, 0)
    assert r.refused == {} and r.done
    r.restart(1.0)  # a new round (a new link, a reboot): asked again
    assert r.quiet(ATTITUDE)


def test_receipt_time_is_the_clocks_time() -> None:
    class Fixed:
        speedup = 1.0

        def now_s(self) -> float:
            return 42.0

    assert ReceiptTime(Fixed()).observe(0, 1234.0) == 42.0  # type: ignore[arg-type]
    assert serial2_port(5760, 0) == 5763 and serial2_port(6260, 2) == 6283


# --------------------------------------------------------------------------- a fake SERIAL2


class FakeSerial2:
    """ArduPilot's SERIAL2 as a stock ArduCopter's: a HEARTBEAT a second of its clock, an
    ATTITUDE five times a second (unread: the world turns it off) and nothing else until
    SET_MESSAGE_INTERVAL asks (ACKed, or refused for ``refuse``); its
    clock runs ``speedup`` times the wall clock from ``boot0_s``; one client at a time.
    ``noise`` adds junk bytes and another system's messages to every write."""

    def __init__(self, port: int, *, sysid: int = 1, speedup: float = 10.0,
                 boot0_s: float = 5.0, armed: bool = True, refuse: frozenset[int] = frozenset(),
                 noise: bool = False, vx_cms: int = 1000) -> None:
        self.sysid, self.speedup, self.boot0_s = sysid, speedup, boot0_s
        self.armed, self.refuse, self.noise, self.vx_cms = armed, refuse, noise, vx_cms
        self.lat_deg, self.lon_deg = LAT, LON
        self.w0 = time.monotonic()
        self.asked: list[tuple[int, float]] = []
        self.sent_gpi_ms: list[int] = []
        self.attitudes = 0
        self.clients = 0
        self._ls = socket.socket()
        self._ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._ls.bind(("127.0.0.1", port))
        self._ls.listen(1)
        self._ls.settimeout(0.05)
        self._stop = threading.Event()
        self._drop = threading.Event()
        self._th = threading.Thread(target=self._serve, daemon=True)
        self._th.start()

    def boot_s(self) -> float:
        return self.boot0_s + self.speedup * (time.monotonic() - self.w0)

    def drop_client(self) -> None:
        self._drop.set()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._ls.accept()
            except (TimeoutError, OSError):
                continue
            self.clients += 1
            self._drop.clear()
            with sock:
                self._session(sock)

    def _session(self, sock: socket.socket) -> None:
        sock.settimeout(0.002)
        me, other = MavLink(self.sysid, 1), MavLink(self.sysid + 10, 1)
        intervals: dict[int, float] = {M.MAVLINK_MSG_ID_HEARTBEAT: 1e6, ATTITUDE: 2e5}
        due: dict[int, float] = {}
        while not (self._stop.is_set() or self._drop.is_set()):
            try:
                data = sock.recv(4096)
                if not data:
                    return
            except TimeoutError:
                data = b""
            except OSError:
                return
            out = b""
            for m in me.feed(data):
                if m.get_type() == "COMMAND_LONG" and \
                        m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                    mid = int(m.param1)
                    self.asked.append((mid, m.param2))
                    ok = mid not in self.refuse
                    if ok:
                        intervals[mid] = m.param2
                    out += me.encode(M.MAVLink_command_ack_message(
                        m.command, M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED))
            b = self.boot_s()
            ms = int(b * 1000)
            for mid, iv in intervals.items():
                if iv <= 0 or b < due.get(mid, 0.0):
                    continue
                due[mid] = b + iv / 1e6
                if mid == GPI:
                    msg: M.MAVLink_message = _gpi(self.lat_deg, self.lon_deg, vx=self.vx_cms,
                                                  boot_ms=ms)
                    self.sent_gpi_ms.append(ms)
                elif mid == SYSTIME:
                    msg = M.MAVLink_system_time_message(0, ms)
                elif mid == ATTITUDE:
                    msg = M.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0)
                    self.attitudes += 1
                else:
                    mode = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                        M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    msg = M.MAVLink_heartbeat_message(
                        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, mode, 4, 4, 3)
                out += me.encode(msg)
                if self.noise:
                    out += b"\xfd\x09junk\x00\x01" + other.encode(_gpi(boot_ms=ms))
            if out:
                try:
                    sock.sendall(out)
                except OSError:
                    return

    def close(self) -> None:
        self._stop.set()
        self._th.join(2.0)
        self._ls.close()


def _pump(truth: MavlinkTruth, until, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        truth.poll(0.01)
        if until():
            return True
    return False


@pytest.fixture
def base_port() -> int:
    """A base port whose vehicle 0 SERIAL2 (base + 3) is free."""
    return free_tcp_port() - 3


def test_reads_a_vehicle_that_comes_up_late_asking_for_its_streams(base_port: int) -> None:
    got: list[TruthSample] = []
    clock = VehicleClock([0], speedup_hint=10.0)
    truth = MavlinkTruth([0], clock, got.append, base_port=base_port, position_hz=10.0,
                         time_hz=4.0, backoff_min_wall_s=0.05, backoff_max_wall_s=0.2)
    try:
        assert not _pump(truth, lambda: bool(got), 0.5)  # nobody there: retried, backed off
        assert truth.links[0].counts.connect_failures >= 2
        fake = FakeSerial2(serial2_port(base_port, 0), speedup=10.0, boot0_s=5.0)
        try:
            assert _pump(truth, lambda: len(got) >= 30, 5.0)
            c = truth.links[0].counts
            assert c.connects == 1 and c.streams_asked == 2 and c.streams_refused == 0
            # what it reads, then off what it does not
            assert fake.asked == [(GPI, 1e5), (SYSTIME, 2.5e5), (ATTITUDE, -1.0)]
            assert c.streams_quieted == 1
            n_att = fake.attitudes
            s = got[-1]
            assert (s.uav, s.armed) == (0, True)
            assert (s.lat_deg, s.lon_deg, s.alt_m) == (pytest.approx(LAT), pytest.approx(LON),
                                                       704.0)
            assert (s.course_deg, s.groundspeed_mps) == (0.0, 10.0)
            assert all(x.t_s == 0.0 for x in got)  # the clock is held at 0 until started
            clock.start()
            n = len(got)
            assert _pump(truth, lambda: len(got) >= n + 20, 5.0)
            ts = [x.t_s for x in got[n:]]
            assert ts == sorted(ts) and ts[-1] > 0.5
            # each sample is at the vehicle's own time of it, minus one offset
            sent = fake.sent_gpi_ms[n:n + len(ts)]
            assert [t - ms / 1000 for t, ms in zip(ts[1:], sent[1:], strict=True)] == \
                pytest.approx([ts[-1] - sent[-1] / 1000] * (len(ts) - 1), abs=1e-9)
            assert clock.now_s() == pytest.approx(ts[-1], abs=0.5)
            assert c.foreign == 0 and c.rx_errors == 0
            assert fake.attitudes == n_att  # turned off
        finally:
            fake.close()
    finally:
        truth.close()


def test_a_dropped_link_is_reopened_and_asked_again(base_port: int) -> None:
    got: list[TruthSample] = []
    fake = FakeSerial2(serial2_port(base_port, 0), speedup=5.0)
    truth = MavlinkTruth([0], VehicleClock([0]), got.append, base_port=base_port,
                         backoff_min_wall_s=0.05)
    try:
        assert _pump(truth, lambda: len(got) >= 5, 5.0)
        fake.drop_client()
        c = truth.links[0].counts
        assert _pump(truth, lambda: c.lost == 1 and c.connects == 2 and c.streams_asked == 4,
                     5.0)
        n = len(got)
        assert _pump(truth, lambda: len(got) >= n + 5, 5.0)
        assert fake.clients == 2
    finally:
        truth.close()
        fake.close()


def test_junk_foreign_messages_and_refusals_are_counted_never_fatal(base_port: int) -> None:
    got: list[TruthSample] = []
    fake = FakeSerial2(serial2_port(base_port, 0), noise=True, refuse=frozenset({SYSTIME}),
                       armed=False)
    truth = MavlinkTruth([0], ReceiptTime(VehicleClock([0])), got.append, base_port=base_port)
    try:
        c = truth.links[0].counts
        assert _pump(truth, lambda: len(got) >= 20 and c.streams_refused == 1, 5.0)
        assert c.foreign > 0 and c.rx_errors > 0
        assert c.streams_asked == 1 and truth.links[0].requests.refused == {
            SYSTIME: M.MAV_RESULT_DENIED}
        assert not any(s.armed for s in got)
        st = truth.stats()
        assert st["vehicles"]["0"]["refused"] == {str(SYSTIME): M.MAV_RESULT_DENIED}
        assert st["total"]["samples"] == len(got) and truth.internal_errors == 0
    finally:
        truth.close()
        fake.close()


# --------------------------------------------------------------------------- the world process


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    port = free_tcp_port()
    a = open_session(ZenohConfig(mode="peer", listen=(loopback_endpoint(port),),
                                 multicast_scouting=False))
    b = open_session(ZenohConfig(mode="peer", connect=(loopback_endpoint(port),),
                                 multicast_scouting=False, require_connect=True))
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_world_process_on_mavlink_truth_and_the_vehicle_clock(
        zenoh_pair: tuple[zenoh.Session, zenoh.Session], base_port: int) -> None:
    """The world reads a (fake) vehicle's SERIAL2; its clock ticks are paused at 0 until the
    start, then follow the vehicle's time; a cell centre crossed gives a reading."""
    ws, ts = zenoh_pair
    keys = KeySpace("wmav")
    sc = load_scenario("small", {"n_uavs": 1, "grid": [24, 24]})
    model = WorldModel(sc, 2)
    # fly north through cell (0, 0)'s centre at 10 m/s
    n_c, e_c = (float(v) for v in model.frame.cell_to_ned(0, 0))
    lat0, lon_c, _ = model.frame.ned_to_latlon(n_c - 150.0, e_c)
    clock = VehicleClock(model.uav_ids, speedup_hint=10.0)
    proc = WorldProcess(ws, keys, model, clock, lockstep=False, truth="mavlink",
                        mavlink_base_port=base_port)
    ticks: queue.Queue[ClockTick] = queue.Queue()
    got: queue.Queue[bytes] = queue.Queue()
    subs = [ts.declare_subscriber(keys.clock(), lambda s: ticks.put(decode(
        s.payload.to_bytes()))), ts.declare_subscriber(keys.detect(0), lambda s: got.put(
            s.payload.to_bytes()))]
    fake = FakeSerial2(serial2_port(base_port, 0), speedup=10.0, boot0_s=20.0, vx_cms=0)
    fake.lat_deg, fake.lon_deg = float(lat0), float(lon_c)
    stop = threading.Event()
    th = threading.Thread(target=proc.run, args=(stop,), daemon=True)
    th.start()
    try:
        first = ticks.get(timeout=5.0)
        assert first.paused and first.sim_time_us == 0
        deadline = time.monotonic() + 5.0
        while proc.mavlink is not None and proc.mavlink.links[0].counts.samples < 10:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        clock.start()
        b_start = fake.boot_s()
        time.sleep(0.3)
        while not ticks.empty():
            ticks.get_nowait()
        t = ticks.get(timeout=2.0)
        assert not t.paused and t.speedup == 10.0
        # the tick is the vehicle's time since the start (a tick's receipt: a few ms late)
        assert t.sim_time_us / 1e6 == pytest.approx(fake.boot_s() - b_start, abs=0.25)
        fake.vx_cms = 1000  # now it moves north across the centre, 150 m in 15 s of its time
        w0 = time.monotonic()
        while got.empty() and time.monotonic() - w0 < 4.0:
            fake.lat_deg = float(lat0) + (fake.boot_s() - b_start - 3.0) * 10.0 / 111_000
            time.sleep(0.005)
        obs = decode(got.get(timeout=1.0))
        assert isinstance(obs, DetectorReading) and tuple(obs.cells[0]) == (0, 0)
    finally:
        stop.set()
        th.join(5.0)
        for s in subs:
            s.undeclare()
        proc.close()
        fake.close()
    out = proc.result("test")
    assert out["truth"] == "mavlink"
    assert out["mavlink_truth"]["vehicles"]["0"]["streams_asked"] == 2
    vc = out["clock"]["vehicle_clock"]
    assert vc["started"] and vc["reference_uav"] == 0
    assert vc["vehicles"]["0"]["rate"] == pytest.approx(10.0, rel=0.05)
    assert out["trajectories"]["0"]["samples"] > 10 and out["rejected_total"] == 0


# --------------------------------------------------------------------------- swarm world's flags


@pytest.mark.parametrize(("argv", "needle"), [
    (["--clock", "vehicles"], "--truth mavlink"),
    (["--clock", "vehicles", "--truth", "mavlink", "--lockstep"], "--lockstep"),
    (["--clock", "vehicles", "--truth", "mavlink", "--start-speedup", "1"], "--start-speedup"),
    (["--truth", "mavlink", "--mavlink-base-port", "65000"], "--mavlink-base-port"),
    (["--truth", "mavlink", "--mavlink-base-port", "0"], "--mavlink-base-port"),
])
def test_world_flags_that_do_not_fit_are_refused_naming_the_flag(argv: list[str],
                                                                 needle: str) -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(ConfigError, match=needle):
        check_vehicle_flags(parser.parse_args(argv))


def test_world_flags_defaults_and_a_fitting_set() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    a = parser.parse_args([])
    assert (a.truth, a.clock, a.mavlink_base_port) == ("zenoh", "zenoh", 5760)
    check_vehicle_flags(a)
    b = parser.parse_args(["--truth", "mavlink", "--clock", "vehicles", "--speedup", "10",
                           "--mavlink-base-port", "6260"])
    check_vehicle_flags(b)
    assert "vehicles" in parser.format_help()
