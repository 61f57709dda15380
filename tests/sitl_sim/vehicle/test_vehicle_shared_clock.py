"""``swarm vehicle --clock zenoh``: a vehicle process on the swarm's shared clock.

A ClockMaster runs in this process on a loopback Zenoh endpoint; the vehicle is a real
subprocess following it. In lockstep mode the vehicle's hold at its decision point must
freeze the *master* (so the whole swarm waits), and the next setpoint must release it.
"""

from __future__ import annotations

import json
import math
import selectors
import subprocess
import sys
import threading
import time

import pytest
from conftest import REPO, GroundStation

from protocol import mavlink as pm
from protocol.clock import ScaledClock
from protocol.errors import MessageError
from protocol.keys import KeySpace, Kind
from protocol.mavlink import mavlink2
from protocol.messages import VehicleTruth, decode
from protocol.shared_clock import ClockMaster
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port, loopback_endpoint, open_session

pytestmark = pytest.mark.slow

M = mavlink2

def test_vehicle_follows_and_holds_the_shared_clock() -> None:
    ep = loopback_endpoint(free_tcp_port())
    session = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
    master = ClockMaster(session, KeySpace("vtest"), ScaledClock(20.0, max_hold_wall_s=20.0),
                         lockstep=True, uav_ids=[0]).start()
    p = subprocess.Popen(
        [sys.executable, "-m", "autonomy.cli", "vehicle", "--base-port", "0", "--no-gcs",
         "--frame", "copter", "--lockstep", "--clock", "zenoh", "--mission", "vtest",
         "--zenoh-mode", "peer", "--zenoh-connect", ep, "--no-zenoh-multicast",
         "--max-hold-s", "20", "--vehicle-set", "gps_warmup_s=1"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    conn = None
    try:
        with selectors.DefaultSelector() as sel:
            sel.register(p.stdout, selectors.EVENT_READ)
            assert sel.select(20), "vehicle did not start"
        ready = json.loads(p.stdout.readline())
        assert ready["clock"] == "zenoh" and ready["speedup"] == 20.0
        conn = GroundStation(f"tcp:127.0.0.1:{ready['ports']['serial1']}", kind="copter",
                             sysid=1, compid=191)
        conn.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3, 10)
        assert conn.command(M.MAV_CMD_DO_SET_MODE, 1, 4, timeout_s=10.0) == 0
        assert conn.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=10.0) == 0
        assert conn.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10, timeout_s=10.0) == 0
        home = conn.wait("HOME_POSITION", timeout_s=10)
        conn.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 9500, 10)
        lat, lon = home.latitude * 1e-7 + 0.0002, home.longitude * 1e-7
        conn.send(pm.position_target_global_int(1, 1, lat, lon, 10.0))
        # the vehicle reaches its target and holds: the master's clock stops
        conn.wait_until(lambda: master.clock.held, 10)
        assert master.clock.held and master.remote_holds == 1
        t_frozen = master.now_s()
        conn.wait("HEARTBEAT", timeout_s=10)  # wall keep-alive while frozen
        assert master.now_s() == t_frozen
        # the next setpoint releases the whole swarm's clock
        conn.send(pm.position_target_global_int(1, 1, lat - 0.0002, lon, 10.0))
        conn.wait_until(lambda: not master.clock.held, 5)
        assert not master.clock.held and master.remote_releases >= 1
        gpi = conn.wait("GLOBAL_POSITION_INT", timeout_s=10)
        # time_boot_ms is the shared clock's time since the vehicle booted (< master's)
        assert 0 < gpi.time_boot_ms / 1000.0 <= master.now_s() + 1.0
        assert master.stats()["hold_timeouts"] == 0
    finally:
        if conn is not None:
            conn.close()
        p.terminate()
        assert p.wait(15) == 0
        master.close()
        session.close()


# ---------------------------------------------------------------------- helpers (swarm)


class _VehicleProc:
    """A ``swarm vehicle --clock zenoh`` subprocess and a ground station on its SERIAL1."""

    def __init__(self, ep: str, mission: str, instance: int, *extra: str) -> None:
        self.p = subprocess.Popen(
            [sys.executable, "-m", "autonomy.cli", "vehicle", "--instance", str(instance),
             "--base-port", "0", "--no-gcs", "--clock", "zenoh", "--mission", mission,
             "--zenoh-mode", "peer", "--zenoh-connect", ep, "--no-zenoh-multicast",
             "--vehicle-set", "gps_warmup_s=1", *extra],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.gcs: GroundStation | None = None
        self.sysid = instance + 1

    def connect(self) -> dict:
        with selectors.DefaultSelector() as sel:
            sel.register(self.p.stdout, selectors.EVENT_READ)
            assert sel.select(20), "vehicle did not start"
        ready = json.loads(self.p.stdout.readline())
        self.gcs = GroundStation(f"tcp:127.0.0.1:{ready['ports']['serial1']}",
                                 target_system=self.sysid, sysid=self.sysid, compid=191)
        return ready

    @property
    def conn(self) -> GroundStation:
        assert self.gcs is not None, "not connected"
        return self.gcs

    def wait(self, mtype: str, pred=lambda m: True, timeout_s: float = 10.0):
        """The next ``mtype`` from this vehicle for which ``pred`` holds."""
        return self.conn.wait(mtype, lambda m: m.get_srcSystem() == self.sysid and pred(m),
                              timeout_s)

    def cmd(self, cmd: int, *p: float) -> int:
        return self.conn.command(cmd, *p, timeout_s=10.0)

    def take_off(self, guided: int, alt_m: float) -> tuple[float, float]:
        self.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
        assert self.cmd(M.MAV_CMD_DO_SET_MODE, 1, guided) == 0
        assert self.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
        home = self.wait("HOME_POSITION")
        self.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > (alt_m - 0.5) * 1000, 20)
        return home.latitude * 1e-7, home.longitude * 1e-7

    def stop(self) -> dict:
        if self.gcs is not None:
            self.gcs.close()
        self.p.terminate()
        out, _ = self.p.communicate(timeout=15)
        assert self.p.returncode == 0
        return json.loads(out.strip().splitlines()[-1])


class _Truths:
    """Every VehicleTruth on ``truth/*``, decoded, with the master's time at receipt."""

    def __init__(self, session, keys: KeySpace, master: ClockMaster) -> None:
        self.items: list[tuple[str, VehicleTruth, float]] = []
        self.bad = 0
        self.cv = threading.Condition()
        self.master = master
        self.sub = session.declare_subscriber(keys.wildcard(Kind.TRUTH), self._on)

    def _on(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except MessageError:
            self.bad += 1
            return
        with self.cv:
            self.items.append((str(sample.key_expr), msg, self.master.now_s()))
            self.cv.notify_all()

    def wait(self, pred, timeout_s: float = 10.0) -> VehicleTruth:
        with self.cv:
            hit = self.cv.wait_for(lambda: next((m for _, m, _ in self.items if pred(m)), None),
                                   timeout_s)
        assert hit, "no matching VehicleTruth"
        return hit

    def of(self, uav: int) -> list[VehicleTruth]:
        with self.cv:
            return [m for _, m, _ in self.items if m.uav == uav]


def _swarm(mission: str, speedup: float, lockstep: bool, uav_ids):
    ep = loopback_endpoint(free_tcp_port())
    session = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
    master = ClockMaster(session, KeySpace(mission), ScaledClock(speedup, max_hold_wall_s=20.0),
                         lockstep=lockstep, uav_ids=uav_ids).start()
    return ep, session, master


def test_vehicle_publishes_truth_on_the_shared_clock() -> None:
    """The vehicle's own pose as VehicleTruth on truth/<instance>, stamped on the swarm
    clock, matching its MAVLink position, at --truth-hz of sim time plus on arming."""
    ep, session, master = _swarm("vtruth", 20.0, False, [2])
    truths = _Truths(session, KeySpace("vtruth"), master)
    v = _VehicleProc(ep, "vtruth", 2, "--truth-hz", "4")
    try:
        ready = v.connect()
        assert ready["truth"] == {"key": KeySpace("vtruth").truth(2), "hz": 4.0}
        first = truths.wait(lambda m: True)
        assert first.uav == 2 and not first.armed
        v.take_off(pm.mode_number("GUIDED", "plane"), 30.0)
        armed = truths.wait(lambda m: m.armed)
        gpi = v.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 29_000)
        t_gpi = master.now_s()
        truths.wait(lambda m: m.sim_time_us / 1e6 > t_gpi + 1.0)

        def dist(m: VehicleTruth) -> float:
            dn = (m.lat_e7 - gpi.lat) * 1e-7 * 111_000
            de = (m.lon_e7 - gpi.lon) * 1e-7 * 111_000 * math.cos(math.radians(gpi.lat * 1e-7))
            return math.hypot(dn, de)

        # the same track as its MAVLink telemetry: a sample within half a sample's travel
        near = min(truths.of(2), key=dist)
        assert dist(near) < 40.0 * 0.25 / 2 + 1.0
        assert near.flight_mode == pm.mode_number("GUIDED", "plane")
        assert abs(near.groundspeed_mps - 40.0) < 1.0
        # stamped on the master's time line, about when the world receives it
        lags = [recv - m.sim_time_us / 1e6 for _, m, recv in truths.items[-20:]]
        assert max(abs(x) for x in lags) < 0.05 * 20.0
        ts = [m.sim_time_us / 1e6 for m in truths.of(2)]
        assert ts == sorted(ts)
        steady = [t for t in ts if t > armed.sim_time_us / 1e6 + 1.0]
        rate_hz = (len(steady) - 1) / (steady[-1] - steady[0])
        assert 3.8 < rate_hz < 4.3  # 4 Hz sim (+ the odd mode change)
        assert t_gpi > 0 and truths.bad == 0
    finally:
        out = v.stop()
        truths.sub.undeclare()
        master.close()
        session.close()
    assert out["truth_published"] >= len(truths.of(2)) > 10 and out["truth_errors"] == 0


def test_lockstep_hold_freezes_the_whole_swarm() -> None:
    """Two vehicles on one lockstep clock: while one holds at its decision point, the
    other's physics, time_boot_ms and truth stop too (its heartbeat keeps the link up);
    the next setpoint releases both."""
    ep, session, master = _swarm("vlock", 20.0, True, [0, 1])
    truths = _Truths(session, KeySpace("vlock"), master)
    a = _VehicleProc(ep, "vlock", 0, "--frame", "copter", "--lockstep", "--max-hold-s", "20",
                     "--decision-radius-m", "2")
    b = _VehicleProc(ep, "vlock", 1, "--frame", "plane", "--lockstep", "--max-hold-s", "20")
    try:
        a.connect()
        b.connect()
        lat, lon = a.take_off(pm.mode_number("GUIDED", "copter"), 10.0)
        b.take_off(pm.mode_number("GUIDED", "plane"), 30.0)
        a.conn.send(pm.position_target_global_int(1, 1, lat + 0.0003, lon, 10.0))
        deadline = time.monotonic() + 15
        while not master.clock.held and time.monotonic() < deadline:
            a.conn.pump(0.05)
            b.conn.pump(0.05)
        assert master.clock.held and master.remote_holds == 1
        t_frozen = master.now_s()
        # the held vehicle re-sent its position at the decision point: within 2 m
        hold_truth = truths.wait(lambda m: m.uav == 0 and m.armed
                                 and abs(m.lat_e7 - round((lat + 0.0003) * 1e7)) < 200)
        # the other vehicle: its clock and physics stand still while the link stays alive
        def collect(wall_s: float) -> list:
            return [m for m in b.conn.collect(wall_s) if m.get_srcSystem() == b.sysid]

        def boot_ms(msgs: list) -> list[int]:
            return [m.time_boot_ms for m in msgs
                    if m.get_type() in ("GLOBAL_POSITION_INT", "SYSTEM_TIME", "ATTITUDE")]

        settle = collect(0.5)  # what was in flight when the hold started
        n_truth = len(truths.of(1))
        ref_ms = max(boot_ms(settle), default=0)
        frozen = collect(2.2)
        assert sum(m.get_type() == "HEARTBEAT" for m in frozen) >= 2  # wall 1 Hz keep-alive
        assert all(t <= ref_ms for t in boot_ms(frozen))
        assert len(truths.of(1)) == n_truth
        assert master.now_s() == t_frozen
        # where the other vehicle stands still: asked for, as no stream sends it while frozen
        assert b.cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 0
        g0 = b.wait("GLOBAL_POSITION_INT")
        assert g0.time_boot_ms >= ref_ms and master.now_s() == t_frozen
        # the next setpoint releases the whole swarm
        a.conn.send(pm.position_target_global_int(1, 1, lat, lon, 10.0))
        g1 = b.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > g0.time_boot_ms + 2000)
        assert (g1.lat, g1.lon) != (g0.lat, g0.lon)
        assert master.now_s() > t_frozen and master.remote_releases >= 1
        assert hold_truth.sim_time_us / 1e6 <= t_frozen + 0.5
    finally:
        outs = [a.stop(), b.stop()]
        truths.sub.undeclare()
        master.close()
        session.close()
    assert master.stats()["hold_timeouts"] == 0
    assert outs[0]["lockstep_holds"] >= 1 and outs[0]["lockstep_timeouts"] == 0
