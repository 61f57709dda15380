"""``SitlConfig``: one ``swarm sitl`` run's configuration (the flags of ``swarm sitl``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from protocol.config import ConfigError, doc


@dataclass(frozen=True)
class SitlConfig:
    """One ``swarm sitl`` run (flags of :mod:`sitl_sim.launch.cli`)."""

    uavs: int | None = field(
        default=3, metadata=doc("number of UAVs (None: the scenario's)", "", lo=1, hi=64)
    )
    scenario: str = field(default="paper", metadata=doc("bundled scenario name or TOML file"))
    speedup: float = field(
        default=100.0, metadata=doc("sim time / wall time of the shared clock: the run's "
                                    "(speedup_mode check, fixed) or the most it may run at "
                                    "(auto)", "", lo=0.1, hi=10000.0)
    )
    speedup_mode: str = field(
        default="fixed",
        metadata=doc("auto: measure the children's CPU on a probe at a low speedup and run at "
                     "the largest speedup up to `speedup` the machine carries; check: the "
                     "same probe, then run at `speedup` or refuse naming the one it carries; "
                     "fixed: run at `speedup` unmeasured (swarm sitl: auto without --speedup, "
                     "check with it; lockstep and autopilot ardupilot: fixed)",
                     choices=("auto", "check", "fixed")),
    )
    lockstep: bool = field(
        default=False,
        metadata=doc("deterministic lockstep clock: it waits at each decision point for the "
                     "next setpoint (bounded)"),
    )
    steps: int | None = field(
        default=None, metadata=doc("decisions per agent (None: the scenario's)", "", lo=1)
    )
    seed: int = field(default=0, metadata=doc("world seed (targets, report, sensor)", "", lo=0))
    view_port: int = field(
        default=0, metadata=doc("also serve swarm view's live page on 127.0.0.1:P (0: no view)",
                                "", lo=0, hi=65535)
    )
    area: str = field(
        default="", metadata=doc("GeoJSON search area every agent starts with ('' = the "
                                 "scenario's); written into DIR/mission.toml")
    )
    out_dir: str = field(default="sitl-out", metadata=doc("output directory"))
    base_port: int = field(
        default=5760,
        metadata=doc("vehicle I serves its GCS on TCP base+10I, the companion on base+10I+2",
                     "", lo=1024, hi=65000),
    )
    zenoh_port: int = field(
        default=7447, metadata=doc("the launcher's Zenoh router listens on tcp/127.0.0.1:P",
                                   "", lo=1024, hi=65535)
    )
    gcs_udp: str = field(
        default="127.0.0.1:14550",
        metadata=doc("vehicles also stream MAVLink to this UDP HOST:PORT ('' = none)"),
    )
    preflight: bool = field(
        default=True,
        metadata=doc("arm, take off and enter GUIDED with MAVSDK before the agents start"),
    )
    frame: str = field(default="plane", metadata=doc("vehicle type", choices=("plane", "copter")))
    autopilot: str = field(
        default="sim",
        metadata=doc("the vehicles: 'sim' = the bundled simulator (swarm vehicle), "
                     "'ardupilot' = one real ArduPilot SITL per UAV", "",
                     choices=("sim", "ardupilot")),
    )
    ardupilot_dir: str = field(
        default="",
        metadata=doc("folder of arduplane/arducopter and their .parm files, or an ArduPilot "
                     "build's build/sitl/bin ('' = $SWARM_ARDUPILOT_DIR)"),
    )
    mission: str = field(default="sitl", metadata=doc("Zenoh key namespace (swarm/<mission>)"))
    takeoff_alt_m: float = field(
        default=120.0, metadata=doc("take-off altitude above home of vehicle 0 (= its agent's "
                                    "alt_m)", "m", lo=10.0, hi=2000.0)
    )
    # Vertical separation: two planes whose cells cross fly through the same point at the
    # same time in the grid model; 30 m per instance keeps them apart like a ground
    # station's altitude blocks would (docs/results/README.md: closest approaches).
    alt_step_m: float = field(
        default=30.0, metadata=doc("altitude added per vehicle instance: vehicle I flies at "
                                   "takeoff_alt_m + I * alt_step_m", "m", lo=0.0, hi=500.0)
    )
    start_timeout_s: float = field(
        default=30.0, metadata=doc("a child must be up (ports open) within", "s (wall)", lo=1.0)
    )
    preflight_timeout_s: float = field(
        default=60.0, metadata=doc("connect+arm+takeoff per vehicle within", "s (wall)", lo=1.0)
    )
    stop_timeout_s: float = field(
        default=10.0, metadata=doc("SIGTERM -> SIGKILL after", "s (wall)", lo=0.1)
    )
    max_wall_s: float = field(
        default=0.0, metadata=doc("stop the run after this long, 0 = no limit", "s (wall)",
                                  lo=0.0)
    )
    hosts: int = field(
        default=0,
        metadata=doc("spread the UAVs over this many Linux network namespaces, each a host "
                     "with its own Zenoh router (root only; 0: one host)", "", lo=0, hi=200),
    )
    secure: bool = field(
        default=False,
        metadata=doc("MAVLink 2 signing on every link (agent<->vehicle and the GCS ports), with "
                     "a passphrase written to DIR/signing.key; the preflight signs too"),
    )
    agent_restarts: int = field(
        default=3, metadata=doc("a crashed agent is started again at most this many times "
                                "(it rejoins with the swarm's map)", "", lo=0, hi=100)
    )
    compare_fastsim: bool = field(
        default=True,
        metadata=doc("also run fastsim dmpc on the same scenario and seed for the report"),
    )
    scenario_set: tuple[str, ...] = field(
        default=(), metadata=doc("ScenarioConfig overrides KEY=VALUE of the mission (written "
                                 "to the run's mission.toml)")
    )
    search_set: tuple[str, ...] = field(
        default=(), metadata=doc("SearchConfig overrides KEY=VALUE of the mission, for the "
                                 "agents and the fast reference run (in mission.toml)")
    )
    agent_set: tuple[str, ...] = field(
        default=(), metadata=doc("AgentConfig overrides KEY=VALUE: the mission's "
                                 "(acceptance_radius_m, in mission.toml) and every agent's")
    )
    vehicle_set: tuple[str, ...] = field(
        default=(), metadata=doc("VehicleConfig overrides KEY=VALUE passed to every vehicle")
    )
    world_set: tuple[str, ...] = field(
        default=(), metadata=doc("WorldConfig overrides KEY=VALUE passed to the world")
    )

    def check(self) -> None:
        if self.speedup_mode != "fixed" and (self.lockstep or self.autopilot == "ardupilot"):
            raise ConfigError(f"speedup_mode: {self.speedup_mode} needs a clock the launcher "
                              "sets: lockstep and autopilot ardupilot run fixed")
        if self.autopilot == "ardupilot":
            if self.lockstep:
                raise ConfigError("lockstep: a real ArduPilot runs its own clock; no lockstep "
                                  "with autopilot ardupilot")
            if self.hosts:
                raise ConfigError("hosts: --hosts with --autopilot ardupilot is not supported")
            if self.secure:
                raise ConfigError("secure: --secure with --autopilot ardupilot is not "
                                  "supported (the instances are not given a signing key)")
            if (self.base_port - 5760) % 10 or self.base_port < 5760:
                raise ConfigError(f"base_port: {self.base_port}: a real ArduPilot's ports are "
                                  "5760 + 10 I (instance I); give 5760 + 10 k")
        if self.gcs_udp:
            host, _, port = self.gcs_udp.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ConfigError(f"gcs_udp: {self.gcs_udp!r} is not HOST:PORT")
