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


HOME = (-35.363262, 149.165237)


def _square(half_deg: float, centre: tuple[float, float] = HOME) -> list[tuple[float, float]]:
    la, lo = centre
    return [(la - half_deg, lo - half_deg), (la - half_deg, lo + half_deg),
            (la + half_deg, lo + half_deg), (la + half_deg, lo - half_deg)]


async def mavsdk_plans(port: int) -> dict[str, Any]:
    """Upload and download a geofence (Geofence plugin) and a mission (MissionRaw)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.geofence import GeofenceAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.plugins.geofence.geofence import Circle, FenceType, GeofenceData, Point, Polygon
    from mavsdk.plugins.mission_raw.mission_raw import MissionItem

    out: dict[str, Any] = {}
    conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(conf) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=10)
        assert drone is not None, "MAVSDK found no autopilot"
        fence, raw = GeofenceAsync(drone), MissionRawAsync(drone)
        poly = Polygon([Point(la, lo) for la, lo in _square(0.01)], FenceType.INCLUSION)
        hole = Circle(Point(HOME[0] + 0.002, HOME[1]), 150.0, FenceType.EXCLUSION)
        await fence.upload_geofence(GeofenceData([poly], [hole]))
        out["fence"] = await fence.download_geofence()
        rel = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        items = [MissionItem(0, mavlink2.MAV_FRAME_GLOBAL, 16, 1, 1, 0, 0, 0, 0,
                             int(HOME[0] * 1e7), int(HOME[1] * 1e7), 584.0, 0)]
        for i, (la, lo) in enumerate(_square(0.005)[:3], start=1):
            items.append(MissionItem(i, rel, 16, 0, 1, 0, 0, 0, 0, int(la * 1e7),
                                     int(lo * 1e7), 100.0, 0))
        await raw.upload_mission(items)
        out["mission"] = await raw.download_mission()
        out["sent"] = items
    return out


def test_mavsdk_geofence_and_mission_raw_round_trip(plane: VehicleProc) -> None:
    _quiet_mavsdk()
    seen = asyncio.run(asyncio.wait_for(mavsdk_plans(plane.ports["serial0"]), 60))
    f = seen["fence"]
    assert len(f.polygons) == 1 and len(f.polygons[0].points) == 4
    got = [(round(p.latitude_deg, 6), round(p.longitude_deg, 6)) for p in f.polygons[0].points]
    assert got == [(round(a, 6), round(b, 6)) for a, b in _square(0.01)]
    assert len(f.circles) == 1 and abs(f.circles[0].radius - 150.0) < 1e-3
    m = seen["mission"]
    assert len(m) == 4  # home + 3 waypoints
    for a, b in zip(m[1:], seen["sent"][1:], strict=True):
        assert (a.command, a.x, a.y, a.z) == (b.command, b.x, b.y, b.z)


def test_mavproxy_wp_and_fence_load_non_interactively(plane: VehicleProc,
                                                       tmp_path: Path) -> None:
    wp = tmp_path / "mission.txt"
    lines = ["QGC WPL 110",
             f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME[0]:.7f}\t{HOME[1]:.7f}\t584.0\t1"]
    for i, (la, lo) in enumerate(_square(0.005)[:3], start=1):
        lines.append(f"{i}\t0\t3\t16\t0\t0\t0\t0\t{la:.7f}\t{lo:.7f}\t100.0\t1")
    wp.write_text("\n".join(lines) + "\n")
    fence = tmp_path / "fence.txt"  # MAVProxy's fence file: polygon vertices as items
    fence.write_text("QGC WPL 110\n" + "".join(
        f"{i}\t0\t0\t5001\t4\t0\t0\t0\t{la:.7f}\t{lo:.7f}\t0\t1\n"
        for i, (la, lo) in enumerate(_square(0.01))))
    # --cmd runs before the vehicle is detected, and MAVProxy's own download on detection
    # would race a load made then: the loads repeat every 4 s until both were sent
    cmd = [*mavproxy_cmd(), f"--master=tcp:127.0.0.1:{plane.ports['serial0']}",
           "--non-interactive", f"--state-basedir={tmp_path}",
           f"--cmd=repeat add 4 wp load {wp}; repeat add 4 fence load {fence}"]
    mp = subprocess.Popen(cmd, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True,
                          env={**os.environ, "MAVLINK20": "1"})
    try:
        out = LineReader(mp.stdout)
        out.wait_for("Detected vehicle 1:1", 20)
        out.wait_for("Sent all 4 waypoints", 20)
        out.wait_for("Sent all 4 fence items", 20)
    finally:
        mp.kill()
        mp.wait(5)
    # the vehicle holds what MAVProxy sent: read back over our own link
    with GroundStation(f"tcp:127.0.0.1:{plane.ports['serial1']}", compid=191) as c:
        mission = c.download_plan(mavlink2.MAV_MISSION_TYPE_MISSION)
        assert [round(m.x * 1e-7, 6) for m in mission[1:]] == \
            [round(la, 6) for la, _ in _square(0.005)[:3]]
        fence_items = c.download_plan(mavlink2.MAV_MISSION_TYPE_FENCE)
        assert [i.command for i in fence_items] == \
            [mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4
