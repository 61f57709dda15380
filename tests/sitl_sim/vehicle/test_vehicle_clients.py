"""The vehicle simulator against clients nobody here wrote: MAVSDK-Python 4.x and MAVProxy.

Each vehicle is a real ``python -m autonomy.cli vehicle`` process on free ports. Slow (each
third-party client takes seconds to connect): ``pytest -m 'not slow'`` leaves them out.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import selectors
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, GroundStation, LineReader, mavproxy_cmd

from protocol.mavlink import mavlink2
from sitl_sim.vehicle.config import VehicleConfig
from sitl_sim.vehicle.params import vehicle_params

pytestmark = pytest.mark.slow


class VehicleProc:
    """A ``swarm vehicle`` subprocess; ``ports`` from its ready line."""

    def __init__(self, *args: str, timeout_s: float = 15.0) -> None:
        cmd = [sys.executable, "-m", "autonomy.cli", "vehicle", "--base-port", "0", "--no-gcs",
               *args]
        self.p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True,
                                  stderr=subprocess.DEVNULL)
        assert self.p.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(self.p.stdout, selectors.EVENT_READ)
            if not sel.select(timeout_s):
                self.stop()
                raise AssertionError("vehicle did not start")
        ready = json.loads(self.p.stdout.readline())
        self.ports: dict[str, int] = ready["ports"]

    def stop(self) -> int:
        if self.p.poll() is None:
            self.p.terminate()
        try:
            return self.p.wait(10)
        except subprocess.TimeoutExpired:
            self.p.kill()
            return self.p.wait(5)


@pytest.fixture
def plane() -> Iterator[VehicleProc]:
    v = VehicleProc("--speedup", "20", "--frame", "plane")
    yield v
    assert v.stop() == 0


@pytest.fixture
def copter() -> Iterator[VehicleProc]:
    v = VehicleProc("--speedup", "20", "--frame", "copter")
    yield v
    assert v.stop() == 0


def _quiet_mavsdk() -> None:
    import mavsdk

    mavsdk.log_subscribe(lambda level, msg, file, line: True)


def _dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    dn = math.radians(lat2 - lat1) * 6371000.0
    de = math.radians(lon2 - lon1) * 6371000.0 * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


async def mavsdk_fly(port: int, dlat: float, dlon: float, climb_m: float,
                     reach_m: float) -> dict[str, Any]:
    """Connect MAVSDK, read position, arm, take off, goto; return what it saw."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    out: dict[str, Any] = {}
    conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(conf) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=10)
        assert drone is not None, "MAVSDK found no autopilot"
        tel, act = TelemetryAsync(drone), ActionAsync(drone)
        async for h in tel.subscribe_health():
            if h.is_global_position_ok and h.is_home_position_ok:
                out["armable"] = h.is_armable
                break
        async for pos in tel.subscribe_position():
            out["start"] = pos
            break
        await act.set_takeoff_altitude(40.0)
        await act.arm()
        async for armed in tel.subscribe_armed():
            if armed:
                break
        await act.takeoff()
        async for in_air in tel.subscribe_in_air():
            if in_air:
                break
        async for pos in tel.subscribe_position():
            if pos.relative_altitude_m > 35.0:
                break
        tgt = (out["start"].latitude_deg + dlat, out["start"].longitude_deg + dlon,
               out["start"].absolute_altitude_m + climb_m)
        await act.goto_location(*tgt, 0.0)
        async for pos in tel.subscribe_position():
            d = _dist_m(pos.latitude_deg, pos.longitude_deg, tgt[0], tgt[1])
            if d < reach_m and abs(pos.absolute_altitude_m - tgt[2]) < 3.0:
                out["reached"] = pos
                break
        async for fm in tel.subscribe_flight_mode():
            out["mode"] = fm
            break
    return out


def test_mavsdk_plane_arm_takeoff_goto(plane: VehicleProc) -> None:
    from mavsdk.plugins.telemetry.telemetry import FlightMode

    _quiet_mavsdk()
    t0 = time.monotonic()
    seen = asyncio.run(asyncio.wait_for(
        mavsdk_fly(plane.ports["serial0"], 0.01, 0.01, 80.0, 300.0), 60))
    assert abs(seen["start"].latitude_deg - (-35.363262)) < 1e-6
    assert seen["armable"]
    assert "reached" in seen
    # MAVSDK 4.1 has no ArduPlane GUIDED entry in its mode table: it shows UNKNOWN (measured
    # here: plane LOITER -> HOLD, RTL -> RETURN_TO_LAUNCH, TAKEOFF -> TAKEOFF, GUIDED ->
    # UNKNOWN); on a copter GUIDED is OFFBOARD (next test)
    assert seen["mode"] == FlightMode.UNKNOWN
    assert time.monotonic() - t0 < 30


def test_mavsdk_copter_arm_takeoff_goto(copter: VehicleProc) -> None:
    from mavsdk.plugins.telemetry.telemetry import FlightMode

    _quiet_mavsdk()
    seen = asyncio.run(asyncio.wait_for(
        mavsdk_fly(copter.ports["serial1"], 0.002, -0.002, 50.0, 2.0), 60))
    assert "reached" in seen
    assert seen["mode"] == FlightMode.OFFBOARD  # ArduCopter GUIDED as MAVSDK shows it


def test_mavproxy_sees_mode_position_and_params(plane: VehicleProc, tmp_path: Path) -> None:
    cmd = [*mavproxy_cmd(), f"--master=tcp:127.0.0.1:{plane.ports['serial0']}",
           "--non-interactive", f"--state-basedir={tmp_path}",
           "--cmd=repeat add 1 status GLOBAL_POSITION_INT"]
    mp = subprocess.Popen(cmd, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True,
                          env={**os.environ, "MAVLINK20": "1"})
    companion = None
    try:
        out = LineReader(mp.stdout)
        out.wait_for("Detected vehicle 1:1", 20)
        out.wait_for("Mode MANUAL", 10)
        t0 = time.monotonic()
        # MAVFTP is NAKked, so the parameter download falls back to PARAM_REQUEST_LIST fast
        n_params = len(vehicle_params(VehicleConfig()))
        out.wait_for(f"Received {n_params} parameters", 10)
        assert time.monotonic() - t0 < 8
        line = out.wait_for("GLOBAL_POSITION_INT {", 10)
        assert "lat : -353632620" in line and "lon : 1491652370" in line
        # a mode change made by another client (the companion port) shows up in MAVProxy
        companion = GroundStation(f"tcp:127.0.0.1:{plane.ports['serial1']}", sysid=1,
                                  compid=191)
        assert companion.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 12) == 0
        out.wait_for("LOITER", 10)
    finally:
        if companion is not None:
            companion.close()
        mp.terminate()
        try:
            mp.wait(10)
        except subprocess.TimeoutExpired:
            mp.kill()
            mp.wait(5)
