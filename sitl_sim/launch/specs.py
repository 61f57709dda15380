"""The ``swarm sitl`` children's command lines: world, vehicles, agents, view, host routers.

:class:`ChildSpecs` is a value built from the run's resolved configuration (the launcher's
:class:`~sitl_sim.launch.config.SitlConfig`, the :class:`~protocol.mission.Mission`, the
agents' :class:`~autonomy.agent.config.AgentConfig`) and its network (the Zenoh endpoint,
``--secure``'s per-process config files, ``--hosts``' namespaces, ``--autopilot
ardupilot``'s binaries: :mod:`sitl_sim.launch.ap_vehicles`); each method returns one
child's :class:`~sitl_sim.launch.supervisor.ProcSpec`. Every child reads the mission from
``DIR/mission.toml``. With ``--hosts N`` (:mod:`sitl_sim.launch.netns`) a UAV's vehicle and
agent run on its host, as clients of that host's router; the world and the view stay with
the launcher.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from autonomy.agent.config import AgentConfig
from autonomy.agent.limits import pace_speeds_mps
from protocol.mission import AREA_AGENT_FIELDS, MISSION_FILE, Mission
from sitl_sim.ardupilot import ArduPilotBinaries, Frame
from sitl_sim.launch.ap_vehicles import ardupilot_params
from sitl_sim.launch.ap_vehicles import vehicle_spec as ardupilot_vehicle_spec
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.files import Home, vehicle_speed_limits
from sitl_sim.launch.netns import ZENOH_PORT, Hosts, host_of, router_argv
from sitl_sim.launch.ports import UavPorts
from sitl_sim.launch.supervisor import ProcSpec, child_env, swarm_argv

#: wall-clock jitter the agents' merge window is sized to absorb (see :func:`window_steps`)
WINDOW_JITTER_WALL_S = 1.0
#: niceness of the simulation's processes (world, vehicles). On real aircraft the agent runs
#: on its own companion computer; here 2 cores are shared by 7 processes at 100x, and an
#: agent preempted between "ready" and the setpoint write is a latency spike that real
#: hardware would not have. The simulators tolerate being second: they integrate on the
#: shared clock (the physics catches up) and have no deadline of their own. Effective only
#: because the children share the launcher's session (see Supervisor.start: autogroup
#: scheduling).
SIM_NICE = 15
#: the world's clock speedup while the processes start (until all agents are up): at the
#: run's speedup the start-up's wall seconds would pass as many sim minutes, and the UAVs
#: would enter later than the fast simulation's t = 0 while the targets spread on
START_SPEEDUP = 1.0
#: the run directory's file of the world's next speedup (``speedup_mode`` auto and check)
SPEEDUP_FILE = "clock_speedup"
#: the run directory's MAVLink 2 signing passphrase (``--secure``)
KEY_FILE = "signing.key"


def window_steps(cfg: SitlConfig, step_s: float) -> int:
    """The agents' late-observation window: 2 steps plus one wall second of scheduling
    jitter at this speedup (2 shared cores can stall a process that long), so a peer's
    delta is not late just because the machine was busy; 2 in lockstep."""
    if cfg.lockstep:
        return 2
    return 2 + math.ceil(cfg.speedup * WINDOW_JITTER_WALL_S / step_s)


def alt_m(cfg: SitlConfig, i: int) -> float:
    """Flight altitude above home of vehicle ``i`` (take-off and the agent's setpoints)."""
    return cfg.takeoff_alt_m + i * cfg.alt_step_m


@dataclass(frozen=True)
class ChildSpecs:
    """Every child's command line for one run (a value: build it again to change it).

    ``endpoint`` is the launcher's Zenoh router, ``zenoh_files`` each child's JSON5 config
    under ``--secure`` (by child name), ``hosts`` the namespaces under ``--hosts``.
    """

    cfg: SitlConfig
    mission: Mission
    agent_cfg: AgentConfig
    out: Path
    ports: tuple[UavPorts, ...]
    homes: tuple[Home, ...]
    endpoint: str
    zenoh_files: Mapping[str, Path] = field(default_factory=dict)
    #: ``--secure --hosts``: each host's router's zenoh config (mutual TLS, the list)
    router_files: tuple[Path, ...] = ()
    hosts: Hosts | None = None
    #: the real ArduPilot binaries (``--autopilot ardupilot``; None: the bundled simulator)
    ardupilot: ArduPilotBinaries | None = None

    @property
    def n(self) -> int:
        return self.mission.scenario.n_uavs

    @property
    def mission_path(self) -> Path:
        return self.out / MISSION_FILE

    @property
    def speedup_path(self) -> Path:
        """The file the world reads its next speedup from on SIGUSR1 (measured modes)."""
        return self.out / SPEEDUP_FILE

    @property
    def key_path(self) -> Path:
        return self.out / KEY_FILE

    @property
    def window_steps(self) -> int:
        return window_steps(self.cfg, self.mission.scenario.step_s)

    def host_of_child(self, name: str) -> int | None:
        """The host of a vehicle or agent under ``--hosts`` (None: the launcher's)."""
        if self.hosts is None or not name.startswith(("vehicle", "agent")):
            return None
        return host_of(int(name.removeprefix("vehicle").removeprefix("agent")), self.hosts.n)

    def on_host(self, uav: int) -> tuple[str, ...]:
        """The argv prefix that runs UAV ``uav``'s processes on its host."""
        return () if self.hosts is None else self.hosts.prefix(host_of(uav, self.hosts.n))

    def router(self, k: int) -> ProcSpec:
        """Host ``k``'s Zenoh router (``--hosts``)."""
        assert self.hosts is not None
        argv = (("router", "--zenoh-config", str(self.router_files[k])) if self.router_files
                else router_argv(self.hosts, k, self.cfg.zenoh_port))
        return ProcSpec(f"router{k}", (*self.hosts.prefix(k), *swarm_argv(*argv)),
                        role="other", critical=False, env=child_env())

    def _zenoh_flags(self, name: str) -> list[str]:
        """Every child joins the mission as a client of the launcher's router (``--secure``:
        by mutual TLS, with its own certificate, :mod:`sitl_sim.launch.secure`)."""
        if name in self.zenoh_files:  # --secure: its file names its router (its host's)
            return ["--mission", self.cfg.mission, "--zenoh-config",
                    str(self.zenoh_files[name])]
        k = self.host_of_child(name)
        if k is not None:  # --hosts: its host's own router
            return ["--mission", self.cfg.mission, "--zenoh-mode", "client", "--zenoh-connect",
                    f"tcp/127.0.0.1:{ZENOH_PORT}", "--no-zenoh-multicast"]
        return ["--mission", self.cfg.mission, "--zenoh-mode", "client",
                "--zenoh-connect", self.endpoint, "--no-zenoh-multicast"]

    def world(self) -> ProcSpec:
        c = self.cfg
        args = ["world", "--scenario", str(self.mission_path), "--seed", str(c.seed),
                "--speedup", str(c.speedup), "--out", str(self.out),
                *self._zenoh_flags("world")]
        if c.lockstep:
            args.append("--lockstep")
        if self.ardupilot is not None:  # the vehicles' own positions and time, over SERIAL2
            args += ["--truth", "mavlink", "--mavlink-base-port", str(c.base_port),
                     "--clock", "vehicles"]
        elif c.speedup_mode != "fixed":  # the launcher measures, then sets the speedup
            args += ["--start-speedup", str(START_SPEEDUP), "--speedup-file",
                     str(self.speedup_path)]
        elif START_SPEEDUP < c.speedup:
            args += ["--start-speedup", str(START_SPEEDUP)]
        alarm = f"separation_alarm_m={self.mission.search.min_separation_m!r}"
        for s in [alarm, *c.world_set]:
            args += ["--world-set", s]
        return ProcSpec("world", swarm_argv(*args), role="world", critical=True, env=child_env(),
                        nice=SIM_NICE)

    def vehicle(self, i: int) -> ProcSpec:
        if self.ardupilot is not None:
            return self.ardupilot_vehicle(i)
        c = self.cfg
        sc = self.mission.scenario
        lat, lon, alt, hdg = self.homes[i]
        w_m, h_m = sc.area_m
        fence = 1.2 * math.hypot(w_m, h_m) + 1000.0
        args = ["vehicle", "--instance", str(i), "--frame", c.frame,
                f"--home={lat:.8f},{lon:.8f},{alt:.2f},{hdg:.1f}",  # '=': lat may be < 0
                "--speedup", str(c.speedup), "--base-port", str(c.base_port),
                "--vehicle-set", f"fence_radius_m={fence:.0f}"]
        # One decision radius for the swarm: the vehicle's guided target counts as reached
        # (lockstep holds there) where the agent decides and the world senses. Plane and
        # copter otherwise keep their ArduPilot-like defaults (the plane flies to the point,
        # then loiters; no timeout). The vehicle's radius sits 0.1 m inside the mission's
        # so that the position it sends at a lockstep hold (GLOBAL_POSITION_INT: 1e-7 deg,
        # ~1 cm) is inside the agents'. It navigates on the area's tangent plane (the
        # world's and the agents').
        lat0, lon0, alt0 = sc.origin
        args += ["--decision-radius-m", f"{self.mission.agent.acceptance_radius_m - 0.1!r}",
                 f"--frame-origin={lat0!r},{lon0!r},{alt0!r}"]
        # Speed limits that fit the scenario's paced legs, as an owner sets them on their
        # vehicle (the agents' preflight checks them): AIRSPEED_MIN/MAX, or WPNAV_SPEED.
        for s in self.speed_limits():
            args += ["--vehicle-set", s]
        args += ["--gcs", c.gcs_udp] if c.gcs_udp else ["--no-gcs"]
        if c.secure:
            args += ["--signing-key", str(self.key_path)]
        # one time line for the whole swarm: the vehicles follow the world's ClockMaster
        args += ["--clock", "zenoh", *self._zenoh_flags(f"vehicle{i}")]
        if c.lockstep:
            args.append("--lockstep")
        for s in c.vehicle_set:
            args += ["--vehicle-set", s]
        if self.hosts is not None:  # the launcher's preflight reaches it on its host's address
            args += ["--vehicle-set", "bind_host=0.0.0.0"]
        return ProcSpec(f"vehicle{i}", (*self.on_host(i), *swarm_argv(*args)), role="vehicle",
                        critical=True, env=child_env(), nice=SIM_NICE)

    def ardupilot_vehicle(self, i: int) -> ProcSpec:
        """UAV ``i``'s real ArduPilot instance, with the scenario's parameter file."""
        assert self.ardupilot is not None
        c, sc = self.cfg, self.mission.scenario
        frame: Frame = "copter" if c.frame == "copter" else "plane"
        straight, _diag = pace_speeds_mps(sc.cell_m, sc.step_s, self.agent_cfg.pace_speed_max_mps)
        params = ardupilot_params(frame, self.mission, alt_m(c, i), straight)
        return ardupilot_vehicle_spec(self.ardupilot, frame, i, c.base_port, self.homes[i],
                                      c.speedup, params, self.out, SIM_NICE)

    def speed_limits(self) -> list[str]:
        """VehicleConfig overrides that let the vehicle fly the scenario's paced legs."""
        sc = self.mission.scenario
        return vehicle_speed_limits(self.cfg.frame, sc.cell_m, sc.step_s,
                                    self.agent_cfg.pace_speed_max_mps)

    def agent(self, i: int) -> ProcSpec:
        c = self.cfg
        args = ["agent", "--instance", str(i),
                "--mavlink", f"tcp:127.0.0.1:{self.ports[i].companion_tcp}",
                "--scenario", str(self.mission_path),
                "--seed", str(c.seed), "--out", str(self.out),
                "--steps", str(self.mission.scenario.steps),
                "--clock", "zenoh", "--keep-merging",
                *self._zenoh_flags(f"agent{i}"),
                "--agent-set", f"alt_m={alt_m(c, i)}",
                "--agent-set", f"window_steps={self.window_steps}"]
        for s in c.agent_set:  # the mission's own (acceptance radius) are in mission.toml
            if s.split("=", 1)[0].strip() not in AREA_AGENT_FIELDS:
                args += ["--agent-set", s]
        if c.secure:
            args += ["--signing-key", str(self.key_path)]
        return ProcSpec(f"agent{i}", (*self.on_host(i), *swarm_argv(*args)), role="agent",
                        critical=False, env=child_env())

    def view(self) -> ProcSpec:
        """``swarm view`` on the run's Zenoh, its vehicles and its grid (not critical)."""
        c = self.cfg
        args = ["view", "--scenario", str(self.mission_path), "--port", str(c.view_port),
                "--uavs", str(self.n), "--base-port", str(c.base_port), "--frame", c.frame,
                *self._zenoh_flags("view")]
        if self.hosts is not None:  # the controls reach each vehicle on its host's address
            for p in self.ports:
                args += ["--vehicle", f"tcp:{p.host}:{p.gcs_tcp}"]
        if c.secure:  # ... and sign their commands
            args += ["--signing-key", str(self.key_path)]
        return ProcSpec("view", swarm_argv(*args), role="other", critical=False,
                        env=child_env())
