"""A search area drawn mid-run from a ground station, end to end (no mocks).

``swarm sitl`` on the ``small`` scenario; after 25 decisions a pymavlink ground station
uploads a self-intersecting fence to vehicle 1 (refused: its agent says why by
STATUSTEXT, the area is unchanged), then MAVSDK's ``Geofence.upload_geofence`` uploads the
western half to vehicle 0. Every agent takes the area on at the same agreed step; from then
on every decision point is inside it, the maps still agree, and the area's coverage grows
faster than before.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import pytest
from test_sitl_e2e import _cfg, _state, _wait

from protocol import mavlink as pm
from protocol.mavlink.gcs import GroundStation
from sitl_sim.launch.run import SitlRun

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]
STEPS = 75


def _corners(frame, e0: float, e1: float, n0: float, n1: float) -> list[tuple[float, float]]:  # noqa: ANN001
    out = []
    for n, e in ((n0, e0), (n0, e1), (n1, e1), (n1, e0)):
        lat, lon, _ = frame.ned_to_latlon(n, e, 0.0)
        out.append((float(lat), float(lon)))
    return out


async def _mavsdk_fence(port: int, pts: list[tuple[float, float]]) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.geofence import GeofenceAsync
    from mavsdk.plugins.geofence.geofence import FenceType, GeofenceData, Point, Polygon

    conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(conf) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=10)
        assert drone is not None
        poly = Polygon([Point(la, lo) for la, lo in pts], FenceType.INCLUSION)
        await GeofenceAsync(drone).upload_geofence(GeofenceData([poly], []))


def test_fence_from_a_gcs_becomes_every_agents_search_area(tmp_path: Path) -> None:
    import mavsdk

    mavsdk.log_subscribe(lambda level, msg, file, line: True)
    cfg = _cfg(tmp_path, compare_fastsim=False, steps=STEPS)
    with SitlRun(cfg) as run:
        run.start()
        _wait(lambda: all((s := _state(run, u)) is not None and s.decisions >= 25
                          for u in range(3)), 120, "25 decisions each", run)
        frame = run.scenario.area_frame()
        w_m = frame.shape[0] * frame.cell_m
        h_m = frame.shape[1] * frame.cell_m
        # a bow tie to vehicle 1: refused by its agent, which says why
        bow = _corners(frame, 1000.0, w_m - 1000.0, 1000.0, h_m - 1000.0)
        bow = [bow[0], bow[2], bow[1], bow[3]]
        with GroundStation(f"tcp:127.0.0.1:{run.ports[1].gcs_tcp}", target_system=2) as gcs:
            items = [pm.mav.MAVLink_mission_item_int_message(
                2, 1, i, pm.mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                pm.mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1, 4, 0, 0, 0,
                round(la * 1e7), round(lo * 1e7), 0.0, pm.mav.MAV_MISSION_TYPE_FENCE)
                for i, (la, lo) in enumerate(bow)]
            assert gcs.upload_plan(pm.mav.MAV_MISSION_TYPE_FENCE, items) == 0  # the vehicle
            assert "crosses itself" in gcs.text("area refused", timeout_s=20)  # the agent
        # the western half (cell centres east < w/2) to vehicle 0, by MAVSDK
        west = _corners(frame, -100.0, w_m / 2, -100.0, h_m + 100.0)
        asyncio.run(asyncio.wait_for(_mavsdk_fence(run.ports[0].gcs_tcp, west), 60))
        why = run.supervise(threading.Event())
        rep = run.finish()
    assert why == "agents finished", rep["events"]
    area = rep["area"]
    assert area is not None and area["same_on_every_agent"], area
    assert area["area_cells"] == frame.shape[0] * frame.shape[1] // 2
    assert area["effective_step"] < STEPS - 10  # enough of the run is left to check it
    assert area["decision_points_after"] > 0 and area["outside_after"] == 0, area
    assert rep["max_cim_divergence"] < 1e-6, rep["cim_divergence"]
    assert area["area_coverage_per_step_after"] > area["area_coverage_per_step_before"], area
