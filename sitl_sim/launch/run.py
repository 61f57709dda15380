"""One multi-process SITL swarm run: start, supervise, drain and finish (``SitlRun``).

``start()`` checks ports, writes ``mission.toml`` (the resolved mission), opens the Zenoh
router, starts the world and the vehicles, runs the MAVSDK preflight and starts the agents;
``supervise()`` waits until every agent has finished (or a world/vehicle crashed, ``stop``
was set or ``max_wall_s`` passed); ``finish()`` stops every child and writes ``report.json``
and the plots. The shared clock's speedup is the :class:`~sitl_sim.launch.pacing.Pacer`'s
(``speedup_mode``: measured on the children's CPU and chosen, or fixed); the router counts
the swarm's Zenoh bytes (:mod:`sitl_sim.launch.traffic`). Nothing here prints or exits;
progress goes through callbacks.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from autonomy.agent.config import AgentConfig
from protocol.config import ConfigError, load, parse_overrides
from protocol.jsonfile import write_json
from protocol.keys import KeySpace
from protocol.mission import (
    Mission,
    ScenarioConfig,
    decision_step,
    resolve_mission,
    split_agent_set,
)
from sitl_sim.ardupilot import Frame, find_binaries
from sitl_sim.core_cache import build_core_cache
from sitl_sim.errors import ArduPilotNotFound, SitlError, SpeedupRefused
from sitl_sim.hostload import CpuTimes, calibration_ms, cpu_share, read_cpu_times
from sitl_sim.launch.ap_vehicles import ardupilot_preflight, wait_heartbeats
from sitl_sim.launch.area_report import add_area_and_maps
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.files import (
    entry_homes,
    write_signing_key,
)
from sitl_sim.launch.hub import ZenohHub
from sitl_sim.launch.netns import LEASE_MS, Hosts, host_of
from sitl_sim.launch.pacing import Pacer
from sitl_sim.launch.ports import UavPorts, check_ports_free, uav_ports
from sitl_sim.launch.preflight import PreflightResult, preflight, signed_preflight
from sitl_sim.launch.report import build_report
from sitl_sim.launch.report_plots import fastsim_reference, write_plots
from sitl_sim.launch.secure import ZenohFiles, write_zenoh_files
from sitl_sim.launch.specs import ChildSpecs, alt_m
from sitl_sim.launch.speedup import CpuSample
from sitl_sim.launch.speedup import sample as sample_cpu
from sitl_sim.launch.supervisor import (
    ChildExit,
    DeadlineStop,
    ProcSpec,
    Supervisor,
    tail_lines,
    wait_log_line,
)
from sitl_sim.launch.traffic import Counts, traffic_report
from sitl_sim.truth.draw import intel_of
from sitl_sim.world.model import WorldConfig

READY = '{"ready": true'
#: no agent decision for this long (wall) ends the run as stalled
STALL_WALL_S = 60.0


class SitlRun:
    """One multi-process SITL swarm run: world + one vehicle and one agent per UAV.

    ``start()`` checks ports, writes ``mission.toml`` (the resolved mission), opens the Zenoh
    router, starts the world and the vehicles, runs the MAVSDK preflight and starts the
    agents; ``supervise()`` waits until every agent has finished (or a world/vehicle
    crashed, ``stop`` was set or ``max_wall_s`` passed); ``finish()`` stops every child and
    writes ``report.json`` and the plots. Use as a context manager: leaving it always
    stops the children and closes the router.
    """

    def __init__(self, cfg: SitlConfig, *,
                 on_event: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.on_event: Callable[[str], None] = on_event or (lambda _msg: None)
        sc_over: dict[str, Any] = parse_overrides(list(cfg.scenario_set))
        if cfg.uavs is not None:
            sc_over["n_uavs"] = int(cfg.uavs)
        if cfg.steps is not None:
            sc_over["steps"] = int(cfg.steps)
        agent_over = parse_overrides(list(cfg.agent_set))
        # the mission, resolved once (fail fast, naming the field) with the seed's report;
        # every child reads it from DIR/mission.toml
        self.mission: Mission = resolve_mission(
            cfg.scenario, scenario_set=sc_over, search_set=parse_overrides(list(cfg.search_set)),
            agent_set=agent_over, area_file=Path(cfg.area).resolve() if cfg.area else None)
        self.mission = self.mission.with_intel(intel_of(self.mission.scenario, cfg.seed))
        self.world_cfg = load(WorldConfig, None, parse_overrides(list(cfg.world_set)))
        #: the agents' resolved config (the launcher needs their checkpoint period)
        self.agent_cfg = load(AgentConfig, None, split_agent_set(agent_over)[1])
        self.out = Path(cfg.out_dir)
        try:  # --autopilot ardupilot: the binaries, found now (fail fast)
            binaries = find_binaries(cfg.ardupilot_dir or None) if cfg.autopilot == \
                "ardupilot" else None
            if binaries is not None:
                binaries.binary("copter" if cfg.frame == "copter" else "plane")
        except ArduPilotNotFound as exc:
            raise ConfigError(f"ardupilot_dir: {exc}") from None
        self.specs = ChildSpecs(cfg, self.mission, self.agent_cfg, self.out,
                                tuple(uav_ports(cfg.base_port, self.n)),
                                tuple(entry_homes(self.scenario)),
                                endpoint=f"tcp/127.0.0.1:{cfg.zenoh_port}",
                                ardupilot=binaries)
        self.sup: Supervisor | None = None
        self.hub: ZenohHub | None = None
        self.preflight_results: list[PreflightResult] = []
        self.t0_wall = time.monotonic()
        self.t_started: float | None = None
        self.cpu_at_start: CpuTimes | None = None
        #: the calibration kernel's time before the run (ms), and this process's and its
        #: children's CPU times then (os.times)
        self.calibration_at_start_ms = calibration_ms()
        self.os_times_at_start = os.times()
        self.ended_by = "not started"
        self.events: list[str] = []
        self.signing_key: bytes | None = None  # --secure: the key every link signs with
        self.hosts: Hosts | None = None  # --hosts: the namespaces
        self.report: dict[str, Any] | None = None
        #: shared-clock time at which the last agent finished its decisions
        self.search_end_sim_s: float | None = None
        #: the shared clock's speedup: measured and chosen, or the configured one
        self.pacer = Pacer(cfg.speedup_mode, cfg.speedup, self.n, os.cpu_count() or 1,
                           self.scenario.step_s, self._sample_cpu, self._set_speedup,
                           note=self._event)
        #: the router's traffic counts when the search started and ended, and the agents'
        #: decisions then
        self.traffic_at: list[tuple[Counts, float]] = []

    @property
    def scenario(self) -> ScenarioConfig:
        return self.mission.scenario

    @property
    def n(self) -> int:
        return self.mission.scenario.n_uavs

    @property
    def steps(self) -> int:
        return self.mission.scenario.steps

    @property
    def ports(self) -> tuple[UavPorts, ...]:
        return self.specs.ports

    @property
    def _frame(self) -> Frame:
        return "copter" if self.cfg.frame == "copter" else "plane"

    # -- helpers
    def _event(self, msg: str) -> None:
        self.events.append(msg)
        self.on_event(msg)

    def _sample_cpu(self) -> CpuSample:
        """Every running child's CPU so far (its process group), at shared-clock time."""
        sup = self.sup
        pgids = {n: sup.pid(n) for n in sup.running()} if sup is not None else {}
        hub = self.hub
        if hub is None:
            return sample_cpu(pgids, 0.0)
        return sample_cpu(pgids, hub.clock.now_s(), sum(hub.progress.decisions().values()))

    def _set_speedup(self, speedup: float) -> None:
        """The world's clock to ``speedup``: its speedup file, then SIGUSR1."""
        assert self.sup is not None
        path = self.specs.speedup_path
        tmp = path.with_suffix(".tmp")
        tmp.write_text(f"{speedup!r}\n")
        tmp.replace(path)
        self.sup.signal("world", signal.SIGUSR1)

    def _mark_traffic(self) -> None:
        if self.hub is not None:
            dec = self.hub.progress.decisions()
            self.traffic_at.append((self.hub.traffic.snapshot(),
                                    sum(dec.values()) / max(1, self.n)))

    def port_map(self) -> dict[str, int]:
        ports = {"zenoh router": self.cfg.zenoh_port}
        if self.cfg.view_port:
            ports["view"] = self.cfg.view_port
        for p in self.ports:
            ports[f"vehicle{p.uav} gcs"] = p.gcs_tcp
            ports[f"vehicle{p.uav} companion"] = p.companion_tcp
        return ports

    # -- phases
    def start(self) -> None:
        """Bring the swarm up; raises :class:`SitlError` (children are left to
        :meth:`close`)."""
        c = self.cfg
        check_ports_free(self.port_map())
        self.out.mkdir(parents=True, exist_ok=True)
        for old in [*self.out.glob("agent*.json"), *self.out.glob("agent*_cim.npz"),
                    self.out / "world.json", self.out / "report.json"]:
            old.unlink(missing_ok=True)
        if self.mission.area is not None:  # the record of the run (swarm export reads it)
            write_json(self.out / "area.geojson", self.mission.area.to_geojson())
        if c.secure:
            self.signing_key = write_signing_key(self.specs.key_path)
        self.mission.write(self.specs.mission_path)
        # the compiled loops (search core, truth) built into their disk cache here, once: the agents
        # then load them (~1 s each) rather than all compiling them at once (~14 CPU s each
        # on a fresh install or after an update: 12 agents on 2 cores overran their start
        # timeout)
        took_s = build_core_cache()
        if took_s is not None:
            self._event(f"compiled the search's loops in {took_s:.1f} s "
                        "(after an install or an update; then cached)")
        self.sup = Supervisor(self.out / "logs", term_timeout_s=c.stop_timeout_s)
        if c.hosts:
            self.hosts = Hosts(c.hosts)
            hosts = self.hosts
            self.specs = dataclasses.replace(self.specs, hosts=hosts, ports=tuple(
                dataclasses.replace(p, host=hosts.address(host_of(p.uav, c.hosts)))
                for p in self.specs.ports))
        zf = write_zenoh_files(self.out, KeySpace(c.mission), self.n, c.zenoh_port,
                               self.hosts) if c.secure else ZenohFiles("", {}, "")
        self.hub = ZenohHub(c.zenoh_port, c.mission, self.scenario.shape,
                            config_file=zf.router, endpoint=zf.endpoint, also_listen=tuple(
                                f"tcp/{self.hosts.gateway(k)}:{c.zenoh_port}"
                                for k in range(c.hosts)) if self.hosts else (),
                            lease_ms=LEASE_MS if self.hosts else None)
        self.specs = dataclasses.replace(self.specs, zenoh_files=zf.members,
                                         router_files=zf.host_routers,
                                         endpoint=self.hub.endpoint)
        if self.hosts is not None:
            self._start_all_ready([self.specs.router(k) for k in range(c.hosts)])
            self._event(f"{c.hosts} hosts (network namespaces {', '.join(self.hosts.names)}), "
                        "a Zenoh router each")
        self._event(f"zenoh router on {self.hub.endpoint}")
        self._start_all_ready([self.specs.world()])
        self._event("world up (clock master)")
        # Vehicles and agents all start before the preflight, in parallel: an agent that
        # came up later than its peers would have missed their first observations (and
        # its own), and its map would differ from theirs for the whole run. Agents only
        # command once their vehicle is armed and in GUIDED, i.e. after the preflight.
        vehicles = [self.specs.vehicle(i) for i in range(self.n)]
        if self.specs.ardupilot is not None:
            for sp in vehicles:
                self.sup.start(sp)
            sup = self.sup
            wait_heartbeats(self.ports, self._frame, c.start_timeout_s,
                            alive=lambda u: sup.is_running(f"vehicle{u}"))
        else:
            self._start_all_ready(vehicles)
        self._event(f"{self.n} vehicles up (GCS tcp {self.ports[0].gcs_tcp}"
                    f"..{self.ports[-1].gcs_tcp})")
        self._start_all_ready([self.specs.agent(i) for i in range(self.n)])
        self._event(f"{self.n} agents up, waiting for armed + GUIDED")
        if c.view_port:
            self._start_all_ready([self.specs.view()])
            self._event(f"live view on http://127.0.0.1:{c.view_port}/")
        # start-up over: the world's clock leaves START_SPEEDUP for the run's speedup, or
        # (measured modes) the children's idle load is measured first and the clock goes to
        # the probe's speedup (real ArduPilots: the clock starts once they fly, below)
        if self.pacer.measured:
            self.pacer.begin_idle()
            time.sleep(self.pacer.idle_wall_s)
            self.pacer.end_idle()
            idle = self.pacer.idle
            self._event(f"idle load {idle.cores if idle else float('nan'):.2f} cores over "
                        f"{self.pacer.idle_wall_s:g} s; probing at speedup "
                        f"{self.pacer.probe_speedup:g}")
        elif self.specs.ardupilot is None:
            self.sup.signal("world", signal.SIGUSR1)
        if c.preflight:
            alts = [alt_m(c, i) for i in range(self.n)]
            if self.specs.ardupilot is not None:
                self.preflight_results = ardupilot_preflight(
                    list(self.ports), alts, self._frame, c.speedup,
                    c.preflight_timeout_s * max(1.0, 10.0 / c.speedup))
            elif self.signing_key is not None:
                self.preflight_results = signed_preflight(
                    list(self.ports), alts, self.signing_key, c.preflight_timeout_s, c.frame)
            else:
                self.preflight_results = preflight(list(self.ports), alts,
                                                   c.preflight_timeout_s)
            bad = [r for r in self.preflight_results if not r.ok]
            if bad:
                raise SitlError("preflight failed: " + "; ".join(
                    f"vehicle{r.uav}: {r.detail}" for r in bad))
            self._event("preflight done: " + ", ".join(
                f"vehicle{r.uav} {r.detail} in {r.wall_s:.1f} s"
                for r in self.preflight_results))
        if self.specs.ardupilot is not None:  # the swarm's clock starts at the vehicles' now
            self.sup.signal("world", signal.SIGUSR1)
        self.t_started = time.monotonic()
        self.cpu_at_start = read_cpu_times()
        self.pacer.begin_search()
        self._mark_traffic()
        self._event(f"searching: {self.steps} decisions per agent")

    def _start_all_ready(self, specs: Sequence[ProcSpec]) -> None:
        assert self.sup is not None
        sup = self.sup
        for sp in specs:
            sup.start(sp)
        for sp in specs:
            line = wait_log_line(sup.log_path(sp.name), READY, self.cfg.start_timeout_s,
                                 alive=lambda n=sp.name: sup.is_running(n))
            if line is None:
                ex = [e for e in sup.exits() if e.name == sp.name]
                why = (f"exited ({ex[0].describe()})" if ex else
                       f"not ready within {self.cfg.start_timeout_s:.0f} s")
                tail = "\n  ".join(tail_lines(sup.log_path(sp.name), 15))
                raise SitlError(f"{sp.name} {why}; its log ({sup.log_path(sp.name)}):"
                                f"\n  {tail}")

    def supervise(self, stop: threading.Event | None = None,
                  on_progress: Callable[[dict[int, int]], None] | None = None) -> str:
        """Wait for the end of the run; returns why it ended."""
        assert self.sup is not None and self.hub is not None
        stop = stop or threading.Event()
        c = self.cfg
        last_total, last_change = -1, time.monotonic()
        while True:
            for ex in self.sup.poll():
                if ex.crashed:
                    self._event(f"CRASH: {ex.describe()}; last lines: "
                                + " | ".join(ex.log_tail[-5:]))
                    if ex.role not in ("agent", "other"):  # the view may go, the run not
                        self.ended_by = f"{ex.name} crashed"
                        return self.ended_by
                    if ex.role == "agent" and self.sup.restarts.get(ex.name, 0) < c.agent_restarts:
                        pid = self.sup.restart(ex.name)
                        self._event(f"RESTART: {ex.name} as pid {pid} "
                                    f"({self.sup.restarts[ex.name]}/{c.agent_restarts})")
                else:
                    self._event(f"{ex.name} finished (rc {ex.returncode})")
            dec = self.hub.progress.decisions()
            try:
                choice = self.pacer.poll(time.monotonic(), sum(dec.values()))
            except SpeedupRefused as exc:
                self.ended_by = f"refused: {exc}"
                self._event(self.ended_by)
                return self.ended_by
            if choice is not None:
                self._event(f"speedup {choice.speedup:g}: {choice.how}")
            if on_progress is not None:
                on_progress(dec)
            total = sum(dec.values())
            if total != last_total:
                last_total, last_change = total, time.monotonic()
            elif time.monotonic() - last_change > STALL_WALL_S:
                self.ended_by = f"stalled: no decision for {STALL_WALL_S:.0f} s wall"
                self._event(self.ended_by)
                return self.ended_by
            running = self.sup.running("agent")
            if not running:
                self.ended_by = "agents finished"
                return self.ended_by
            done = self.hub.progress.done()
            if all(int(n.removeprefix("agent")) in done for n in running):
                self.ended_by = self._drain(stop)
                return self.ended_by
            if stop.is_set():
                self.ended_by = "interrupted"
                return self.ended_by
            if c.max_wall_s and time.monotonic() - self.t0_wall > c.max_wall_s:
                self.ended_by = f"wall-time limit {c.max_wall_s:.0f} s"
                return self.ended_by
            stop.wait(0.1)

    def drain_target_s(self, now_s: float) -> float:
        """Sim time at which every agent has finalized a common checkpoint holding every
        observation made up to ``now_s`` (all agents done).

        Observations of steps up to ``g = decision_step(now_s, step_s)`` exist; the first
        checkpoint after them is ``K = ceil((g + 1) / checkpoint_steps) * checkpoint_steps``
        (all steps < K folded), finalized once the clock passes
        ``(K + 1 + window_steps) * step_s``; one more step of margin for the agents' and
        the launcher's clock-follower differences.
        """
        step_s = self.scenario.step_s
        cp = self.agent_cfg.checkpoint_steps
        g = decision_step(now_s, step_s)
        k = -(-(g + 1) // cp) * cp
        return (k + 2 + self.specs.window_steps) * step_s

    def _drain(self, stop: threading.Event) -> str:
        """All agents are done: they keep merging (``--keep-merging``) until the shared
        clock reaches :meth:`drain_target_s`, so their last common checkpoint holds every
        observation of the run. Bounded in wall time."""
        assert self.hub is not None and self.sup is not None
        clock = self.hub.clock
        self.search_end_sim_s = clock.now_s()
        self.pacer.end_search()
        self._mark_traffic()
        target = self.drain_target_s(self.search_end_sim_s)
        self._event(f"all agents done; draining observations until sim "
                    f"{target:.0f} s (now {clock.now_s():.0f} s)")
        # lockstep too: it runs at speedup between holds
        speed = max(self.pacer.run_speedup(), 1e-3)
        limit = time.monotonic() + 10.0 + 3.0 * (target - clock.now_s()) / speed
        while clock.now_s() < target:
            if stop.is_set():
                return "interrupted"
            if time.monotonic() > limit:
                self._event("drain timed out (the shared clock did not reach the target)")
                return "agents finished (drain timed out)"
            if not self.sup.running("agent"):
                break
            clock.sleep_until(target, DeadlineStop(stop, limit))
        return "agents finished"

    def stop_children(self) -> list[ChildExit]:
        if self.sup is None:
            return []
        # agents first (nobody commands a vanishing vehicle), then the world (it writes
        # world.json with the whole search in it), then the vehicles
        return self.sup.stop_all(order=("agent", "world", "vehicle", "other"))

    def finish(self) -> dict[str, Any]:
        """Stop everything, then write ``report.json`` and the plots; returns the report."""
        cpu_at_end = read_cpu_times()
        if self.t_started is not None and self.pacer.search is None:  # ended otherwise
            self.pacer.end_search()
            self._mark_traffic()
        self.close()
        t0, t1 = self.os_times_at_start, os.times()  # every child reaped: their CPU is in
        exits = self.sup.exits() if self.sup is not None else []
        extra: dict[str, Any] = {
            "seed": self.cfg.seed,
            "scenario": self.cfg.scenario,
            "uavs": self.n,
            "steps_requested": self.steps,
            "speedup": self.pacer.run_speedup(),
            # how the speedup came about: the children's CPU measured (idle, probes, the
            # whole search's CPU per sim second and steal share), the choice and why
            "speedup_choice": self.pacer.to_dict(),
            # the router's count of the agents' publications over the search
            "zenoh_traffic": (traffic_report(self.traffic_at[0][0], self.traffic_at[-1][0],
                                             n_uavs=self.n, steps=self.traffic_at[-1][1]
                                             - self.traffic_at[0][1])
                              if len(self.traffic_at) >= 2 else None),
            "lockstep": self.cfg.lockstep,
            "preflight": [r.to_dict() for r in self.preflight_results],
            "search_wall_s": (round(time.monotonic() - self.t_started, 3)
                              if self.t_started else None),
            "search_end_sim_s": self.search_end_sim_s,
            # the host's CPU over the search (steal: taken by a hypervisor; wall latencies
            # measured meanwhile include it)
            "host_cpu": (cpu_share(self.cpu_at_start, cpu_at_end)
                         if self.t_started is not None else None),
            # CPU seconds of the launcher and every child (user + system) over the whole run,
            # and the calibration kernel before and after: the reference of the wall times
            "cpu_s": round(sum(t1[:4]) - sum(t0[:4]), 3),
            "calibration_ms": [self.calibration_at_start_ms, calibration_ms()],
            "events": self.events,
            "restarts": dict(self.sup.restarts) if self.sup is not None else {},
            "hosts": self.cfg.hosts,
        }
        fast = None
        if self.cfg.compare_fastsim and self.t_started is not None:
            t = time.monotonic()
            fast = fastsim_reference(self.scenario, self.mission.search, self.cfg.seed)
            extra["fastsim_dmpc"] = {
                "targets_found": int(fast.targets_found[-1]),
                "coverage": float(fast.coverage[-1]),
                "steps": int(len(fast.coverage)),
                "wall_s": round(time.monotonic() - t, 3),
            }
        rep = build_report(self.out, n_uavs=self.n, exits=exits,
                           wall_s=time.monotonic() - self.t0_wall, ended_by=self.ended_by,
                           extra=extra)
        add_area_and_maps(rep, self.out, self.scenario.area_frame())
        try:
            rep["plots"] = [str(p) for p in write_plots(self.out, self.scenario,
                                                        self.cfg.seed, fast)]
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the report
            rep["plots"] = []
            rep["problems"].append(f"plots failed: {type(exc).__name__}: {exc}")
        write_json(self.out / "report.json", rep)
        self.report = rep
        return rep

    def close(self) -> None:
        """Stop every child and the Zenoh router (idempotent)."""
        try:
            self.stop_children()
        finally:
            if self.hub is not None:
                self.hub.close()
                self.hub = None
            if self.hosts is not None:
                self.hosts.close()
                self.hosts = None

    def __enter__(self) -> SitlRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
