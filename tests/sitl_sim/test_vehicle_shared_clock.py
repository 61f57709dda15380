"""``swarm vehicle --clock zenoh``: a vehicle process on the swarm's shared clock.

A ClockMaster runs in this process on a loopback Zenoh endpoint; the vehicle is a real
subprocess following it. In lockstep mode the vehicle's hold at its decision point must
freeze the *master* (so the whole swarm waits), and the next setpoint must release it.
"""

from __future__ import annotations

import json
import selectors
import subprocess
import sys
import time
from pathlib import Path

from protocol import mavlink as pm
from protocol.keys import KeySpace
from protocol.mavlink import MavConnection, MavLink, mavlink2
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port, loopback_endpoint, open_session
from sitl_sim.clock import ScaledClock
from sitl_sim.clock_zenoh import ClockMaster

REPO = Path(__file__).resolve().parents[2]
M = mavlink2


def _wait(conn: MavConnection, pred, timeout_s: float = 10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for m in conn.recv(0.05):
            if pred(m):
                return m
    raise AssertionError("timed out waiting for the vehicle")


def _cmd(conn: MavConnection, cmd: int, *p: float) -> int:
    conn.send(pm.command_long(1, 1, cmd, *p))
    return _wait(conn, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd).result


def test_vehicle_follows_and_holds_the_shared_clock() -> None:
    ep = loopback_endpoint(free_tcp_port())
    session = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
    master = ClockMaster(session, KeySpace("vtest"), ScaledClock(20.0, max_hold_wall_s=20.0),
                         lockstep=True, uav_ids=[0]).start()
    p = subprocess.Popen(
        [sys.executable, "-m", "autonomy.cli", "vehicle", "--base-port", "0", "--no-gcs",
         "--frame", "copter", "--lockstep", "--clock", "zenoh", "--mission", "vtest",
         "--zenoh-mode", "peer", "--zenoh-connect", ep, "--no-zenoh-multicast",
         "--max-hold-s", "20", "--set", "gps_warmup_s=1"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    conn = None
    try:
        with selectors.DefaultSelector() as sel:
            sel.register(p.stdout, selectors.EVENT_READ)
            assert sel.select(20), "vehicle did not start"
        ready = json.loads(p.stdout.readline())
        assert ready["clock"] == "zenoh" and ready["speedup"] == 20.0
        conn = MavConnection(f"tcp:127.0.0.1:{ready['ports']['serial1']}", MavLink(1, 191))
        _wait(conn, lambda m: m.get_type() == "GPS_RAW_INT" and m.fix_type >= 3)
        assert _cmd(conn, M.MAV_CMD_DO_SET_MODE, 1, 4) == 0
        assert _cmd(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert _cmd(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0
        home = _wait(conn, lambda m: m.get_type() == "HOME_POSITION")
        _wait(conn, lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 9500)
        lat, lon = home.latitude * 1e-7 + 0.0002, home.longitude * 1e-7
        conn.send(pm.position_target_global_int(1, 1, lat, lon, 10.0))
        # the vehicle reaches its target and holds: the master's clock stops
        deadline = time.monotonic() + 10
        while not master.clock.held and time.monotonic() < deadline:
            conn.recv(0.05)
        assert master.clock.held and master.remote_holds == 1
        t_frozen = master.now_s()
        _wait(conn, lambda m: m.get_type() == "HEARTBEAT")  # wall keep-alive while frozen
        assert master.now_s() == t_frozen
        # the next setpoint releases the whole swarm's clock
        conn.send(pm.position_target_global_int(1, 1, lat - 0.0002, lon, 10.0))
        deadline = time.monotonic() + 5
        while master.clock.held and time.monotonic() < deadline:
            conn.recv(0.05)
        assert not master.clock.held and master.remote_releases >= 1
        gpi = _wait(conn, lambda m: m.get_type() == "GLOBAL_POSITION_INT")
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
