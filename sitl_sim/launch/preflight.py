"""Preflight like a ground station: MAVSDK 4.x arms, takes off and leaves each vehicle in GUIDED.

With MAVLink 2 signing (``swarm sitl --secure``) a pymavlink ground station that signs does it
instead (:func:`signed_preflight`): the vehicles then ignore an unsigned command.

All vehicles in parallel, each bounded by a timeout; a vehicle's failure is a
:class:`PreflightResult`, never an exception (the launcher decides).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import mavsdk
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from protocol import mavlink as pm
from protocol.errors import MavlinkError
from protocol.mavlink.gcs import GroundStation
from sitl_sim.errors import SitlError
from sitl_sim.launch.ports import UavPorts

# ----------------------------------------------------------------------------- preflight


@dataclass(frozen=True)
class PreflightResult:
    uav: int
    ok: bool
    wall_s: float
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"uav": self.uav, "ok": self.ok, "wall_s": round(self.wall_s, 3),
                "detail": self.detail}


async def _preflight_one(p: UavPorts, alt_m: float, timeout_s: float) -> PreflightResult:
    t0 = time.monotonic()
    stage = "connect"

    async def flow() -> str:
        nonlocal stage
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"tcpout://{p.host}:{p.gcs_tcp}")
            drone = await sdk.first_autopilot(timeout_s=max(1.0, timeout_s / 2))
            if drone is None:
                raise SitlError(f"no autopilot heartbeat on tcp {p.host}:{p.gcs_tcp}")
            tel, act = TelemetryAsync(drone), ActionAsync(drone)
            stage = "position/home"
            while True:
                h = await tel.health()
                if h.is_global_position_ok and h.is_home_position_ok:
                    break
                await asyncio.sleep(0.05)
            stage = "arm"
            await act.set_takeoff_altitude(float(alt_m))
            await act.arm()
            stage = "takeoff"
            await act.takeoff()  # MAVSDK 4.x on ArduPilot: DO_SET_MODE GUIDED + NAV_TAKEOFF
            stage = "climb"
            while True:
                pos = await tel.position()
                if pos.relative_altitude_m >= 0.8 * alt_m:
                    break
                await asyncio.sleep(0.05)
            return f"at {pos.relative_altitude_m:.0f} m"

    try:
        detail = await asyncio.wait_for(flow(), timeout_s)
    except TimeoutError:
        return PreflightResult(p.uav, False, time.monotonic() - t0,
                               f"timed out after {timeout_s:.0f} s at stage {stage!r}")
    except Exception as exc:  # MAVSDK's ActionError etc.: report, do not crash the launcher
        return PreflightResult(p.uav, False, time.monotonic() - t0,
                               f"failed at stage {stage!r}: {type(exc).__name__}: {exc}")
    return PreflightResult(p.uav, True, time.monotonic() - t0, detail)


def preflight(ports: Sequence[UavPorts], alt_m: float | Sequence[float],
              timeout_s: float) -> list[PreflightResult]:
    """Arm, take off and leave in GUIDED every vehicle, like a ground station (MAVSDK 4.x).

    ``alt_m``: one take-off altitude for all, or one per vehicle (same order as ``ports``).
    All vehicles in parallel; each bounded by ``timeout_s``. Returns one result per
    vehicle (never raises for a vehicle's failure: the caller decides).
    """
    alts = [float(alt_m)] * len(ports) if isinstance(alt_m, int | float) else list(alt_m)
    if len(alts) != len(ports):
        raise SitlError(f"preflight: {len(alts)} altitudes for {len(ports)} vehicles")


    mavsdk.log_subscribe(lambda *_a: True)  # True = swallowed; MAVSDK's debug would flood

    async def all_() -> list[PreflightResult]:
        return list(await asyncio.gather(*(_preflight_one(p, a, timeout_s)
                                           for p, a in zip(ports, alts, strict=True))))

    return asyncio.run(all_())


def signed_preflight(ports: Sequence[UavPorts], alts: Sequence[float], key: bytes,
                     timeout_s: float, kind: str = "plane") -> list[PreflightResult]:
    """:func:`preflight` with a signing ground station (pymavlink): arm, GUIDED, take off,
    climb to 80 % of the altitude; one vehicle after the other, the climbs overlap."""
    out: list[PreflightResult] = []
    gcss: list[tuple[UavPorts, float, GroundStation, float]] = []
    try:
        for p, alt in zip(ports, alts, strict=True):
            t0 = time.monotonic()
            gcs = GroundStation(f"tcp:{p.host}:{p.gcs_tcp}", kind=kind,
                                target_system=p.sysid, signing_key=key,
                                name=f"preflight{p.uav}")
            try:
                gcs.launch(float(alt), timeout_s=timeout_s)
            except MavlinkError as exc:
                gcs.close()
                out.append(PreflightResult(p.uav, False, time.monotonic() - t0,
                                           f"signed launch failed: {exc}"))
                continue
            gcss.append((p, float(alt), gcs, t0))
        for p, alt, gcs, t0 in gcss:
            try:
                m = gcs.wait("GLOBAL_POSITION_INT", partial(_climbed, alt_m=alt), timeout_s)
                out.append(PreflightResult(p.uav, True, time.monotonic() - t0,
                                           f"at {m.relative_alt / 1000.0:.0f} m (signed)"))
            except MavlinkError as exc:
                out.append(PreflightResult(p.uav, False, time.monotonic() - t0,
                                           f"climb: {exc}"))
    finally:
        for *_x, gcs, _t in gcss:
            gcs.close()
    return sorted(out, key=lambda r: r.uav)


def check_guided(port: int, sysid: int, mode_guided: int, timeout_s: float = 5.0) -> bool:
    """True if vehicle ``sysid`` on TCP ``port`` reports armed + ``mode_guided`` (pymavlink)."""
    link = pm.MavLink(255, 190, name="preflight-check")
    deadline = time.monotonic() + timeout_s
    with pm.MavConnection(f"tcp:127.0.0.1:{port}", link) as conn:
        while time.monotonic() < deadline:
            for msg in conn.recv(0.2):
                if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == sysid:
                    armed = bool(msg.base_mode & pm.mav.MAV_MODE_FLAG_SAFETY_ARMED)
                    if armed and int(msg.custom_mode) == mode_guided:
                        return True
    return False


def _climbed(m: Any, *, alt_m: float) -> bool:
    """Has the vehicle of ``m`` (a GLOBAL_POSITION_INT) climbed to 80 % of ``alt_m``?"""
    return bool(m.relative_alt / 1000.0 >= 0.8 * alt_m)
