"""Helpers of the vehicle tests: a vehicle in a thread, a ground station on it, sim time by hand.

:func:`make_vehicle` runs a :class:`Vehicle` on free ports and a fast :class:`ScaledClock`;
:func:`manual_vehicle` runs one on a :class:`ManualClock` that only :func:`run_sim` moves,
waiting at each step until the vehicle has run a loop pass at the new time (so what is
checked there is sim time, whatever the machine's load). Every wait is bounded.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from typing import Any

from conftest import GroundStation

from protocol import mavlink as pm
from protocol.clock import ManualClock, ScaledClock
from protocol.config import load
from protocol.geodesy import AreaFrame
from protocol.mavlink import mavlink2
from sitl_sim.vehicle import Vehicle, VehicleConfig

M = mavlink2
SPEEDUP = 50.0


def gcs(port: int, **kw: Any) -> GroundStation:
    """A ground station (sysid 255, component 190 unless told) on the vehicle's TCP ``port``."""
    return GroundStation(f"tcp:127.0.0.1:{port}", **kw)


def make_vehicle(**over: Any) -> tuple[Vehicle, ScaledClock]:
    hook = over.pop("pose_hook", None)
    max_hold = over.pop("max_hold_wall_s", 2.0)
    base = {"base_port": 0, "gcs_udp": "", "gps_warmup_s": 1.0}
    cfg = load(VehicleConfig, None, {**base, **over})
    clock = ScaledClock(over.get("speedup", SPEEDUP), max_hold_wall_s=max_hold)
    v = Vehicle(cfg, clock, pose_hook=hook).start()
    assert v.ready.wait(5)
    return v, clock


def fly(c: GroundStation, v: Vehicle, alt_m: float = 60.0) -> None:
    """Wait for GPS, arm, GUIDED, take off and climb to ``alt_m``."""
    c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
    assert c.command(M.MAV_CMD_DO_SET_MODE, 1, pm.mode_number("GUIDED", v.kind)) == 0
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
    c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > (alt_m - 1) * 1000, 10)
    c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR)


def offset(v: Vehicle, north_m: float, east_m: float) -> tuple[float, float]:
    lat0, lon0 = v.autopilot.home_lat, v.autopilot.home_lon
    lat = lat0 + math.degrees(north_m / 6371000.0)
    lon = lon0 + math.degrees(east_m / (6371000.0 * math.cos(math.radians(lat0))))
    return lat, lon


# ------------------------------------------------------------------------ sim time by hand


class ManualWall:
    """An injected wall clock that moves only when told to."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def manual_vehicle(port: str = "serial1", wall: Callable[[], float] = time.monotonic,
                    **over: Any) -> tuple[Vehicle, ManualClock, GroundStation]:
    """A running vehicle on a :class:`ManualClock` (at 0: sim time moves only by
    :func:`run_sim`) and a ground station on its ``port`` (component 191 on SERIAL1)."""
    clock = ManualClock()
    cfg = load(VehicleConfig, None, {"base_port": 0, "gcs_udp": "", "gps_warmup_s": 1.0,
                                     **over})
    v = Vehicle(cfg, clock, wall=wall).start()
    assert v.ready.wait(5)
    return v, clock, gcs(v.ports[port], compid=191 if port == "serial1" else 190)


_TIMESYNC_IDS = itertools.count(1)


def loop_pass(c: GroundStation) -> list[Any]:
    """Every message until the vehicle has run one whole loop pass that started after this
    call, in order of arrival (two TIMESYNC round trips: the second request reaches the
    vehicle after it answered the first, so in a later pass, whose streams were due at the
    clock's time as it is now and are queued before that answer)."""
    out = c.collect(0.0)  # what an earlier wait read and kept
    for _ in range(2):
        ts1 = next(_TIMESYNC_IDS)
        c.send(M.MAVLink_timesync_message(0, ts1))
        deadline = time.monotonic() + 10.0
        answered = False
        while not answered:
            assert time.monotonic() < deadline, "the vehicle did not answer TIMESYNC"
            got = c.pump(0.05)
            out += got
            answered = any(m.get_type() == "TIMESYNC" and m.ts1 == ts1 for m in got)
    return out


def run_sim(c: GroundStation, clock: ManualClock, sim_s: float,
             step_s: float = 0.05) -> list[Any]:
    """Wait for a loop pass at the current time, then move sim time on by ``sim_s`` in steps
    to 1 us past each multiple of ``step_s``, waiting for a loop pass at each. Returns every
    message received, in order. A stream whose interval is a multiple of ``step_s`` is then
    stamped with the exact slots of its grid; one of another interval (> ``step_s``) is not."""
    out = loop_pass(c)
    t_end = clock.now_s() + sim_s
    k = math.floor(clock.now_s() / step_s + 1e-6) + 1
    while k * step_s <= t_end + 1e-9:
        clock.advance(k * step_s + 1e-6 - clock.now_s())
        out += loop_pass(c)
        k += 1
    return out


def boot_ms(msgs: list[Any], mtype: str) -> list[int]:
    return [m.time_boot_ms for m in msgs if m.get_type() == mtype]


def on_grid(ts: list[int], interval_ms: int) -> bool:
    """``ts`` are consecutive slots of a stream of ``interval_ms``: one every interval."""
    return len(ts) > 1 and ts == list(range(ts[0], ts[0] + interval_ms * len(ts), interval_ms))


def geo_dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Exact horizontal distance on the tangent plane at point 1 (protocol.geodesy)."""
    n, e, _ = AreaFrame(lat1, lon1, 0.0, 1.0, (1, 1)).latlon_to_ned(lat2, lon2)
    return math.hypot(float(n), float(e))


def dist_m(v: Vehicle, m: Any, lat: float, lon: float) -> float:
    dn = math.radians(m.lat * 1e-7 - lat) * 6371000.0
    de = math.radians(m.lon * 1e-7 - lon) * 6371000.0 * math.cos(math.radians(lat))
    return math.hypot(dn, de)
