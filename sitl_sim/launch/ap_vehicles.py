"""Real ArduPilot SITL vehicles in a ``swarm sitl`` run (``--autopilot ardupilot``).

* :func:`ardupilot_params` -- the parameter file the launcher writes for one vehicle of the
  scenario, loaded after ArduPilot's stock defaults: the take-off altitude, a plane's cruise
  speed (the straight paced leg) and loiter radius (inside the acceptance radius), the fence
  off (the search area is the mission's, not a fence), and every stream rate of SERIAL1 (the
  agent) and SERIAL2 (the world) at 0: each asks for what it reads.
* :func:`vehicle_spec` -- the instance's command line (``-I base_instance + I``, ``--sysid
  I+1``, ``--home`` at the UAV's entry cell, ``--speedup``), run in ``DIR/ardupilot/vehicle<I>``
  (its eeprom, terrain and dataflash logs); its stdout is ``DIR/logs/vehicle<I>.log``.
* :func:`wait_heartbeats` -- the instances are up when each sent a HEARTBEAT on SERIAL0.
* :func:`achieved_speedups` -- each vehicle's simulated time (``SYSTEM_TIME``) against the wall
  clock: a speedup the machine cannot hold is refused, naming the vehicle and what it ran at.
* :func:`ardupilot_preflight` -- arm and take off the way ArduPilot needs, then GUIDED, every
  vehicle in parallel: a plane in TAKEOFF mode (arming is retried until its pre-arm checks
  pass; it climbs to ``TKOFF_ALT``), a copter in GUIDED once its EKF uses GPS (arming is
  refused with "Need Position Estimate" before) with ``MAV_CMD_NAV_TAKEOFF``.

Everything is real MAVLink over TCP to the instances' SERIAL0 (``5760 + 10 I``), as a ground
station's; wall-time bounded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MavlinkError
from protocol.mavlink.commands import command_long
from protocol.mavlink.gcs import GroundStation
from protocol.mission import Mission
from sitl_sim.ardupilot import (
    BASE_PORT,
    PARAM_FILE,
    ArduPilotBinaries,
    ArduPilotInstance,
    Frame,
    free_instance,
    param_file_text,
)
from sitl_sim.errors import SitlError, SpeedupRefused
from sitl_sim.launch.files import Home
from sitl_sim.launch.ports import UavPorts
from sitl_sim.launch.preflight import PreflightResult
from sitl_sim.launch.supervisor import ProcSpec

#: the stream-rate parameters of a serial port (``SRn_<name>``)
STREAMS = ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2",
           "EXTRA3", "PARAMS", "ADSB")
#: a plane circles its guided point at this radius at most (ArduPlane's stock WP_LOITER_RAD).
#: ArduPlane holds ~1.2 x WP_LOITER_RAD around the point and comes no closer than ~0.9 x on
#: the way (docs/results/conformance.md): 0.6 x the acceptance radius keeps both inside it
PLANE_LOITER_MAX_M = 80.0
#: and at least this (a plane at 25-30 m/s cannot turn much tighter)
PLANE_LOITER_MIN_M = 50.0
#: a speedup is held when every vehicle's simulated time runs at least this share of it
SPEEDUP_HELD = 0.85


def ardupilot_params(frame: Frame, mission: Mission, alt_m: float,
                     straight_mps: float) -> dict[str, float]:
    """The parameters of one vehicle of ``mission`` flying at ``alt_m`` above home with
    straight paced legs of ``straight_mps`` (see the module docstring)."""
    p: dict[str, float] = {"FENCE_ENABLE": 0.0}
    for port in (1, 2):
        for s in STREAMS:
            p[f"SR{port}_{s}"] = 0.0
    if frame == "plane":
        radius = mission.agent.acceptance_radius_m
        p["TKOFF_ALT"] = float(alt_m)
        p["AIRSPEED_CRUISE"] = float(straight_mps)
        p["WP_LOITER_RAD"] = float(min(PLANE_LOITER_MAX_M, max(PLANE_LOITER_MIN_M,
                                                               round(0.6 * radius))))
    return p


def free_base_port(n_uavs: int, first_instance: int = 0) -> int:
    """A base port (vehicle 0's SERIAL0, ``5760 + 10 k``) whose ``n_uavs`` instances' ports
    are all free now (for tests and benchmarks beside other swarms)."""
    k = first_instance
    while k + n_uavs <= 250:
        k = free_instance(k)
        if all(free_instance(k + j) == k + j for j in range(1, n_uavs)):
            return BASE_PORT + 10 * k
        k += 1
    raise SitlError(f"no {n_uavs} consecutive free SITL instances from {first_instance}")


def instance_of(base_port: int, uav: int) -> int:
    """The SITL instance number of UAV ``uav`` when vehicle 0's SERIAL0 is ``base_port``."""
    return (base_port - BASE_PORT) // 10 + uav


def vehicle_spec(binaries: ArduPilotBinaries, frame: Frame, uav: int, base_port: int,
                 home: Home, speedup: float, params: dict[str, float], out: Path,
                 nice: int) -> ProcSpec:
    """UAV ``uav``'s ArduPilot instance as a supervised child; writes its parameter file."""
    inst = ArduPilotInstance(binaries, frame, instance_of(base_port, uav),
                             out / "ardupilot" / f"vehicle{uav}", home=home, speedup=speedup,
                             params=params, sysid=uav + 1)
    inst.workdir.mkdir(parents=True, exist_ok=True)
    (inst.workdir / PARAM_FILE).write_text(param_file_text(params))
    return ProcSpec(f"vehicle{uav}", tuple(inst.command()), role="vehicle", critical=True,
                    cwd=str(inst.workdir), nice=nice)


def _gcs(p: UavPorts, frame: Frame) -> GroundStation:
    return GroundStation(f"tcp:127.0.0.1:{p.gcs_tcp}", kind=frame, target_system=p.sysid,
                         name=f"preflight{p.uav}")


def wait_heartbeats(ports: Sequence[UavPorts], frame: Frame, timeout_s: float,
                    alive: Callable[[int], bool]) -> None:
    """Return once every vehicle sent a HEARTBEAT on SERIAL0; :class:`SitlError` naming the
    first that did not within ``timeout_s`` (or exited: ``alive(uav)`` False)."""
    deadline = time.monotonic() + timeout_s
    for p in ports:
        while True:
            if not alive(p.uav):
                raise SitlError(f"vehicle{p.uav} (ArduPilot) exited while starting")
            try:
                with _gcs(p, frame) as g:
                    g.wait("HEARTBEAT", partial(_from, sysid=p.sysid),
                           timeout_s=max(0.5, min(3.0, deadline - time.monotonic())))
                break
            except MavlinkError:
                if time.monotonic() > deadline:
                    raise SitlError(f"vehicle{p.uav} (ArduPilot): no HEARTBEAT on tcp "
                                    f"{p.gcs_tcp} within {timeout_s:.0f} s") from None
                time.sleep(0.2)


def _from(m: Any, *, sysid: int) -> bool:
    return bool(m.get_srcSystem() == sysid)


def achieved_speedups(gcss: Sequence[GroundStation], window_wall_s: float = 3.0) -> list[float]:
    """Each vehicle's simulated seconds per wall second over ``window_wall_s`` (its
    ``SYSTEM_TIME.time_boot_ms``, asked for at 5 Hz); NaN for one that sent none."""
    for g in gcss:
        g.send(_interval(g, mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, 200_000.0))
    first: list[tuple[float, float] | None] = [None] * len(gcss)
    last: list[tuple[float, float] | None] = [None] * len(gcss)
    end = time.monotonic() + window_wall_s
    while time.monotonic() < end:
        for k, g in enumerate(gcss):
            for m in g.pump(0.01):
                if m.get_type() == "SYSTEM_TIME" and m.get_srcSystem() == g.target_system:
                    sample = (time.monotonic(), m.time_boot_ms / 1000.0)
                    first[k] = first[k] or sample
                    last[k] = sample
    out = []
    for a, b in zip(first, last, strict=True):
        if a is None or b is None or b[0] - a[0] < 0.5 * window_wall_s:
            out.append(math.nan)
        else:
            out.append((b[1] - a[1]) / (b[0] - a[0]))
    return out


def _interval(g: GroundStation, msg_id: int,
              interval_us: float) -> mavlink2.MAVLink_command_long_message:
    return command_long(g.target_system, mavlink2.MAV_COMP_ID_AUTOPILOT1,
                        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval_us)


def check_speedup(speedup: float, achieved: Sequence[float]) -> None:
    """:class:`~sitl_sim.errors.SpeedupRefused` when a vehicle ran below
    :data:`SPEEDUP_HELD` of ``speedup``, naming it, what it ran at and the speedup to ask for
    instead (its ``carried``)."""
    bad = [(k, a) for k, a in enumerate(achieved) if not a >= SPEEDUP_HELD * speedup]
    if bad:
        k, a = min(bad, key=lambda x: x[1] if math.isfinite(x[1]) else -1.0)
        fit = max(1.0, math.floor(0.8 * a)) if math.isfinite(a) else 1.0
        ran = f"ran at {a:.1f}x" if math.isfinite(a) else "sent no SYSTEM_TIME"
        raise SpeedupRefused(f"speedup {speedup:g} cannot be held on this machine: "
                             f"vehicle{k} {ran}; try --speedup {fit:g}", carried=fit)


#: the steps of one vehicle's preflight: (name, the command sent in it) -- a plane takes off
#: in TAKEOFF mode and is put in GUIDED at altitude; a copter takes off in GUIDED
_PLANE_STEPS = ("mode_takeoff", "arm", "climb", "mode_guided")
_COPTER_STEPS = ("mode_guided", "arm", "takeoff", "climb")
#: a command without an ACK after this long (wall) is sent again; a refused one after RETRY_S
ACK_WAIT_S = 1.0
RETRY_S = 1.0


class _Preflight:
    """One vehicle's preflight as a state machine that never blocks: the caller reads every
    vehicle's link all the time (a real ArduPilot must not be left with a full TCP buffer)
    and steps each machine."""

    def __init__(self, p: UavPorts, g: GroundStation, frame: Frame, alt_m: float,
                 t0: float) -> None:
        self.p, self.g, self.frame, self.alt_m, self.t0 = p, g, frame, float(alt_m), t0
        self.steps = _PLANE_STEPS if frame == "plane" else _COPTER_STEPS
        self.k = 0
        self.sent: tuple[int, float] | None = None  # (command, wall) awaiting its ACK
        self.not_before = 0.0
        self.result: PreflightResult | None = None

    @property
    def stage(self) -> str:
        return self.steps[self.k] if self.k < len(self.steps) else "done"

    def _command(self, stage: str) -> tuple[int, tuple[float, ...]]:
        if stage == "mode_takeoff":
            return mavlink2.MAV_CMD_DO_SET_MODE, (1, 13)
        if stage == "mode_guided":
            return mavlink2.MAV_CMD_DO_SET_MODE, (1, 15 if self.frame == "plane" else 4)
        if stage == "arm":
            return mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1,)
        return mavlink2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, self.alt_m)

    def step(self, now: float) -> None:
        g, stage = self.g, self.stage
        if stage == "done" or self.result is not None:
            return
        if stage == "climb":
            pos = g.last.get("GLOBAL_POSITION_INT")
            if pos is not None and pos.relative_alt / 1000.0 >= 0.8 * self.alt_m:
                self.k += 1
        elif self.sent is not None:
            cmd, at = self.sent
            results = [r for c, r in g.acks if c == cmd]
            if results:
                g.acks.clear()
                self.sent = None
                if results[-1] == mavlink2.MAV_RESULT_ACCEPTED:
                    self.k += 1
                else:  # not yet ("PreArm: ...", "Need Position Estimate"): again later
                    self.not_before = now + RETRY_S
                    if stage in ("takeoff",):
                        self.k = self.steps.index("mode_guided")
            elif now - at > ACK_WAIT_S:
                self.sent = None
        elif now >= self.not_before:
            cmd, params = self._command(stage)
            g.acks.clear()
            g.send(command_long(g.target_system, mavlink2.MAV_COMP_ID_AUTOPILOT1, cmd,
                                *params))
            self.sent = (cmd, now)
        if self.stage == "done":
            pos = g.last["GLOBAL_POSITION_INT"]
            self.result = PreflightResult(self.p.uav, True, now - self.t0,
                                          f"GUIDED at {pos.relative_alt / 1000:.0f} m")


def ardupilot_preflight(ports: Sequence[UavPorts], alts: Sequence[float], frame: Frame,
                        speedup: float, timeout_s: float) -> list[PreflightResult]:
    """Check the speedup, then arm, take off and enter GUIDED every vehicle (module
    docstring), all at once, every link read all the time; one :class:`PreflightResult`
    each. :class:`SitlError` if the speedup is not held (nothing is armed then)."""
    if len(alts) != len(ports):
        raise SitlError(f"preflight: {len(alts)} altitudes for {len(ports)} vehicles")
    t0 = time.monotonic()
    gcss = [_gcs(p, frame) for p in ports]
    try:
        for g in gcss:
            g.send(_interval(g, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 250_000.0))
        check_speedup(speedup, achieved_speedups(gcss))
        machines = [_Preflight(p, g, frame, a, t0)
                    for p, g, a in zip(ports, gcss, alts, strict=True)]
        deadline = t0 + timeout_s
        while any(m.result is None for m in machines) and time.monotonic() < deadline:
            for m in machines:
                m.g.pump(0.005)
                m.step(time.monotonic())
        return [m.result if m.result is not None else PreflightResult(
                    m.p.uav, False, time.monotonic() - t0, f"stuck at {m.stage} after "
                    f"{timeout_s:.0f} s: last text {m.g.texts[-1:]}") for m in machines]
    finally:
        for g in gcss:
            g.close()
