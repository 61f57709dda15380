"""The ``swarm sitl`` children's command lines: world, vehicles, agents, view, host routers.

:class:`SpecsMixin` builds each child's :class:`~sitl_sim.launch.supervisor.ProcSpec` from the
run's configuration (``SitlRun`` holds the attributes it reads). With ``--hosts N``
(:mod:`sitl_sim.launch.netns`) a UAV's vehicle and agent run on its host, as clients of that
host's router; the world and the view stay with the launcher.
"""

from __future__ import annotations

import math
from pathlib import Path

from autonomy.agent.config import AgentConfig
from protocol.mission import ScenarioConfig
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.files import vehicle_speed_limits
from sitl_sim.launch.hub import ZenohHub
from sitl_sim.launch.netns import ZENOH_PORT, Hosts, host_of, router_argv
from sitl_sim.launch.ports import UavPorts
from sitl_sim.launch.supervisor import ProcSpec, child_env, swarm_argv

#: wall-clock jitter the agents' merge window is sized to absorb (see SitlRun.window_steps)
WINDOW_JITTER_WALL_S = 1.0
#: niceness of the simulation's processes (world, vehicles). On real aircraft the agent runs
#: on its own companion computer; here 2 cores are shared by 7 processes at 100x, and an
#: agent preempted between "ready" and the setpoint write is a latency spike that real
#: hardware would not have. The simulators tolerate being second: they integrate on the
#: shared clock (the physics catches up) and have no deadline of their own. Effective only
#: because the children share the launcher's session (see Supervisor.start: autogroup
#: scheduling).
SIM_NICE = 15
#: the world's clock speedup while the processes start (until all agents are up). At the
#: run's speedup the start-up itself (8 s wall on a slow 2-core machine: 800 s of sim time
#: at 100x) delayed the UAVs' entry by ~32 steps against the fast simulation's t = 0, so the
#: targets had spread from the report for 44 % longer than the paper's 30 min
START_SPEEDUP = 1.0


class SpecsMixin:
    """The children's specs of a :class:`sitl_sim.launch.run.SitlRun`."""

    cfg: SitlConfig
    scenario: ScenarioConfig
    agent_cfg: AgentConfig
    ports: list[UavPorts]
    homes: list[tuple[float, float, float, float]]
    out: Path
    n: int
    steps: int
    hub: ZenohHub | None
    hosts: Hosts | None
    zenoh_files: dict[str, Path]
    key_path: Path
    scenario_path: Path
    intel_path: Path

    def host_of_child(self, name: str) -> int | None:
        """The host of a vehicle or agent under ``--hosts`` (None: the launcher's)."""
        if self.hosts is None or not name.startswith(("vehicle", "agent")):
            return None
        return host_of(int(name.removeprefix("vehicle").removeprefix("agent")), self.hosts.n)

    def on_host(self, uav: int) -> tuple[str, ...]:
        """The argv prefix that runs UAV ``uav``'s processes on its host."""
        return () if self.hosts is None else self.hosts.prefix(host_of(uav, self.hosts.n))

    def router_spec(self, k: int) -> ProcSpec:
        """Host ``k``'s Zenoh router (``--hosts``)."""
        assert self.hosts is not None
        return ProcSpec(f"router{k}", (*self.hosts.prefix(k), *swarm_argv(
            *router_argv(self.hosts, k, self.cfg.zenoh_port))), role="other", critical=False,
            env=child_env())

    def _zenoh_flags(self, name: str) -> list[str]:
        """Every child joins the mission as a client of the launcher's router (``--secure``:
        by mutual TLS, with its own certificate, :mod:`sitl_sim.launch.secure`)."""
        assert self.hub is not None
        k = self.host_of_child(name)
        if k is not None:  # --hosts: its host's own router
            return ["--mission", self.cfg.mission, "--zenoh-mode", "client", "--zenoh-connect",
                    f"tcp/127.0.0.1:{ZENOH_PORT}", "--no-zenoh-multicast"]
        if name in self.zenoh_files:
            return ["--mission", self.cfg.mission, "--zenoh-config",
                    str(self.zenoh_files[name])]
        return ["--mission", self.cfg.mission, "--zenoh-mode", "client",
                "--zenoh-connect", self.hub.endpoint, "--no-zenoh-multicast"]

    def world_spec(self) -> ProcSpec:
        c = self.cfg
        args = ["world", "--scenario", str(self.scenario_path), "--seed", str(c.seed),
                "--uavs", str(self.n), "--speedup", str(c.speedup), "--out", str(self.out),
                *self._zenoh_flags("world")]
        if c.lockstep:
            args.append("--lockstep")
        if START_SPEEDUP < c.speedup:
            args += ["--start-speedup", str(START_SPEEDUP)]
        radius = f"acceptance_radius_m={self.agent_cfg.acceptance_radius_m!r}"
        alarm = f"separation_alarm_m={self.search.min_separation_m!r}"
        for s in [radius, alarm, *c.world_set]:  # the origin: the world reads the scenario's
            args += ["--world-set", s]
        return ProcSpec("world", swarm_argv(*args), role="world", critical=True, env=child_env(),
                        nice=SIM_NICE)

    def vehicle_spec(self, i: int) -> ProcSpec:
        c = self.cfg
        lat, lon, alt, hdg = self.homes[i]
        w_m, h_m = self.scenario.area_m
        fence = 1.2 * math.hypot(w_m, h_m) + 1000.0
        args = ["vehicle", "--instance", str(i), "--frame", c.frame,
                f"--home={lat:.8f},{lon:.8f},{alt:.2f},{hdg:.1f}",  # '=': lat may be < 0
                "--speedup", str(c.speedup), "--base-port", str(c.base_port),
                "--vehicle-set", f"fence_radius_m={fence:.0f}"]
        # One decision radius for the swarm: the vehicle's guided target counts as reached
        # (lockstep holds there) where the agent decides and the world senses. Plane and
        # copter otherwise keep their ArduPilot-like defaults (the plane flies to the point,
        # then loiters; no timeout). The vehicle's radius sits 0.1 m inside the agents' so
        # that the position it sends at a lockstep hold (GLOBAL_POSITION_INT: 1e-7 deg,
        # ~1 cm) is inside theirs. It navigates on the area's tangent plane (the world's
        # and the agents').
        lat0, lon0, alt0 = self.scenario.origin
        args += ["--decision-radius-m", f"{self.agent_cfg.acceptance_radius_m - 0.1!r}",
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
                        critical=True,
                        env=child_env(), nice=SIM_NICE)

    def speed_limits(self) -> list[str]:
        """VehicleConfig overrides that let the vehicle fly the scenario's paced legs."""
        return vehicle_speed_limits(self.cfg.frame, self.scenario.cell_m,
                                    self.scenario.step_s, self.agent_cfg.pace_speed_max_mps)

    @property
    def window_steps(self) -> int:
        """The agents' late-observation window: 2 steps plus one wall second of scheduling
        jitter at this speedup (2 shared cores can stall a process that long), so a
        peer's delta is not late just because the machine was busy."""
        if self.cfg.lockstep:
            return 2
        return 2 + math.ceil(self.cfg.speedup * WINDOW_JITTER_WALL_S / self.scenario.step_s)

    def alt_m(self, i: int) -> float:
        """Flight altitude above home of vehicle ``i`` (take-off and the agent's setpoints)."""
        return self.cfg.takeoff_alt_m + i * self.cfg.alt_step_m

    def agent_spec(self, i: int) -> ProcSpec:
        c = self.cfg
        args = ["agent", "--instance", str(i),
                "--mavlink", f"tcp:127.0.0.1:{self.ports[i].companion_tcp}",
                "--scenario", str(self.scenario_path), "--intel", str(self.intel_path),
                "--seed", str(c.seed), "--out", str(self.out), "--steps", str(self.steps),
                "--clock", "zenoh", "--keep-merging",
                *self._zenoh_flags(f"agent{i}"),
                "--agent-set", f"alt_m={self.alt_m(i)}",
                "--agent-set", f"window_steps={self.window_steps}"]
        for s in c.agent_set:
            args += ["--agent-set", s]
        if c.secure:
            args += ["--signing-key", str(self.key_path)]
        return ProcSpec(f"agent{i}", (*self.on_host(i), *swarm_argv(*args)), role="agent",
                        critical=False,
                        env=child_env())

    def view_spec(self) -> ProcSpec:
        """``swarm view`` on the run's Zenoh, its vehicles and its grid (not critical)."""
        c = self.cfg
        args = ["view", "--scenario", str(self.scenario_path), "--port", str(c.view_port),
                "--uavs", str(self.n), "--base-port", str(c.base_port), "--frame", c.frame,
                *self._zenoh_flags("view")]
        return ProcSpec("view", swarm_argv(*args), role="other", critical=False,
                        env=child_env())

