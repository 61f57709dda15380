"""The agent's vehicle link follows the fence a ground station uploads, without the poll.

A bundled simulator vehicle (in a thread, on free ports, at :data:`SPEEDUP`) and the agent's
:class:`~autonomy.agent.link.VehicleLink` on its SERIAL1, as ``swarm agent`` runs it, with
the fallback poll off (``fence_poll_wall_s = 0``). A ground station on SERIAL0 uploads a
fence, then clears it: the link hands each on within :data:`BOUND_SIM_S` of sim time after
the ground station's MISSION_ACK, from the vehicle's announcement (PARAM_VALUE
``FENCE_TOTAL``, as ArduPilot 4.6.2 sends it). The same against the real ArduPilot:
``tests/sitl_sim/ardupilot/test_conformance_plane.py``.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from conftest import GroundStation

from autonomy.agent.config import AgentConfig
from autonomy.agent.counters import AgentCounters
from autonomy.agent.link import VehicleLink
from protocol.clock import ScaledClock
from protocol.config import load
from protocol.mavlink import mavlink2
from sitl_sim.vehicle import Vehicle, VehicleConfig

M = mavlink2
SPEEDUP = 5.0
#: the most sim time from the ground station's MISSION_ACK to the link handing the fence on
#: (measured ~0.01-0.03 s here; the poll it replaces took up to 10 s of wall time)
BOUND_SIM_S = 1.0


class _Agent:
    """The link's loop in a thread, as the agent's process runs it; what it handed on, with
    the vehicle's sim time then."""

    def __init__(self, v: Vehicle) -> None:
        self.v = v
        self.counters = AgentCounters()
        self.got: list[tuple[float, int, list[tuple[int, float, float, float]]]] = []
        self.link = VehicleLink(
            f"tcp:127.0.0.1:{v.ports['serial1']}", AgentConfig(fence_poll_wall_s=0.0), uav=0,
            sysid=v.sysid, counters=self.counters, on_position=lambda _p: None,
            on_pause=lambda: None, on_fence=self._on_fence)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="agent-link", daemon=True)
        self._thread.start()

    def _on_fence(self, fence_id: int, items: list[tuple[int, float, float, float]]) -> None:
        self.got.append((self.v.clock.now_s(), fence_id, items))

    def _run(self) -> None:
        while not self._stop.is_set():
            wall = time.monotonic()
            self.link.connect(wall)
            fd = self.link.fileno()
            if fd is not None:
                select.select([fd], [], [], 0.005)
            self.link.poll(time.monotonic())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.link.close()


def _wait(pred: Callable[[], bool], what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, what
        time.sleep(0.002)


@pytest.fixture
def vehicle() -> Iterator[Vehicle]:
    cfg = load(VehicleConfig, None, {"base_port": 0, "gcs_udp": "", "gps_warmup_s": 1.0})
    v = Vehicle(cfg, ScaledClock(SPEEDUP)).start()
    assert v.ready.wait(5)
    yield v
    v.stop()
    assert v.error is None


def _square(v: Vehicle, half_m: float) -> list[Any]:
    lat0, lon0 = v.autopilot.home_lat, v.autopilot.home_lon
    out = []
    for i, (n, e) in enumerate(((-1, -1), (-1, 1), (1, 1), (1, -1))):
        lat = lat0 + math.degrees(n * half_m / 6371000.0)
        lon = lon0 + math.degrees(e * half_m / (6371000.0 * math.cos(math.radians(lat0))))
        out.append(M.MAVLink_mission_item_int_message(
            v.sysid, 1, i, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0,
            1, 4.0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, M.MAV_MISSION_TYPE_FENCE))
    return out


def test_a_fence_from_the_ground_station_is_followed_at_once_without_the_poll(
        vehicle: Vehicle) -> None:
    v = vehicle
    agent = _Agent(v)
    g = GroundStation(f"tcp:127.0.0.1:{v.ports['serial0']}", target_system=v.sysid)
    try:
        fc = agent.counters.fence
        _wait(lambda: fc.fence_downloads >= 1, "the link's first look at the fence")
        assert agent.got == []  # no fence yet: nothing handed on
        fence = _square(v, 1500.0)
        assert g.upload_plan(M.MAV_MISSION_TYPE_FENCE, fence) == M.MAV_MISSION_ACCEPTED
        t_ack = v.clock.now_s()
        _wait(lambda: len(agent.got) == 1, "the new fence handed on")
        t_got, fid, items = agent.got[0]
        assert fid != 0 and [(c, round(la * 1e7), round(lo * 1e7)) for c, _p, la, lo in items] \
            == [(f.command, f.x, f.y) for f in fence]
        assert t_got - t_ack < BOUND_SIM_S, (t_got, t_ack)
        g.send(M.MAVLink_mission_clear_all_message(v.sysid, 1, M.MAV_MISSION_TYPE_FENCE))
        assert g.wait("MISSION_ACK", lambda m: m.mission_type == M.MAV_MISSION_TYPE_FENCE).type \
            == M.MAV_MISSION_ACCEPTED
        t_ack = v.clock.now_s()
        _wait(lambda: len(agent.got) == 2, "the cleared fence handed on")
        assert agent.got[1][1:] == (0, [])
        assert agent.got[1][0] - t_ack < BOUND_SIM_S
        assert fc.fence_announcements == 2 and fc.fence_polls == 0
        assert fc.fence_download_failures == 0
    finally:
        g.close()
        agent.close()
