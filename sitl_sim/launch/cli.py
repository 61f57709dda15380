"""``swarm sitl``: a whole multi-process SITL swarm from one command.

With no options it is the project's main job: the ``paper`` scenario, 3 UAVs, at the
largest speedup up to 100 the machine carries (1000 decisions of 25 s sim each in a few
minutes of wall time at 100). The speedup is measured (``--speedup-mode``,
:mod:`sitl_sim.launch.pacing`): the children's CPU at start-up and over the first wall
seconds of the search at a low speedup give the CPU per sim second; ``--speedup S`` asks
for S and is refused, naming the speedup the machine carries, when it cannot be carried.
It starts the world (clock master, ground truth), one simulated vehicle and one agent per
UAV, each its own OS process wired to the launcher's Zenoh router, takes the vehicles
through arm, takeoff and GUIDED with MAVSDK, shows a progress bar of the agents'
decisions, then writes ``DIR/report.json`` (+ the bench's plots) and prints a summary.
Ctrl-C or SIGTERM stops every child cleanly (SIGTERM, then SIGKILL) and still writes the
report.

Ports (ArduPilot SITL layout, moved with ``--base-port``): vehicle I serves ground
stations on TCP ``base+10I`` (MAVProxy: ``mavproxy.py --master=tcp:127.0.0.1:5760``) and
its agent on ``base+10I+2``; every vehicle also streams to ``--gcs-udp`` (QGroundControl's
default 127.0.0.1:14550). Children's output: ``DIR/logs/<name>.log``.

Steps: ``--steps N`` is N decisions per agent, i.e. N cell moves per UAV -- the fast
simulation's N steps, so the report's ``targets_found``/``coverage`` compare with
``swarm bench``'s for the same N and seed (``fastsim_dmpc`` in the report). The shared
clock's step index ``floor(t / step_s)`` (``world_steps``) runs ahead of it: a diagonal
cell takes sqrt(2) steps of time and turns take longer, so the targets move for more sim
time than in the fast simulation. After the last decision the agents stop commanding and
keep merging until the clock has passed a checkpoint every agent finalized with every
observation of the run (the CIM divergence is measured there), then everything stops.

Exit codes: 0 the run finished (even if an agent died: see the report), 1 the swarm could
not start or the world/a vehicle crashed, 2 bad configuration, 130 interrupted.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

from tqdm import tqdm

from protocol.config import ConfigError, add_set_argument, load
from protocol.errors import ProtocolError
from sitl_sim.errors import SimError
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.run import SitlRun

HELP = (
    "launch a whole multi-process SITL swarm (world + a vehicle and an agent per UAV), "
    "preflight it with MAVSDK, supervise it and write DIR/report.json; with no options: "
    "the paper scenario, 3 UAVs, the largest speedup up to 100 the machine carries"
)


#: the default speedup of a swarm of real ArduPilot SITL instances (benchmarks/ardupilot_clock.py:
#: three instances hold it on 2 cores with 0.5 of a core)
ARDUPILOT_SPEEDUP = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = SitlConfig()
    a = parser.add_argument
    a("--uavs", type=int, default=None, help=f"number of UAVs [{d.uavs}]")
    a("--scenario", default=d.scenario, help="paper | small | FILE.toml [%(default)s]")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--speedup", type=float, default=None,
                   help=f"sim time / wall time [{d.speedup:g}]")
    g.add_argument("--lockstep", action="store_true",
                   help="deterministic lockstep clock (waits at decision points, bounded)")
    a("--speedup-mode", choices=("auto", "check", "fixed"), default=None,
      help="auto: measure the children's CPU, run at the largest speedup up to --speedup "
           "the machine carries; check: run at --speedup or refuse, naming the one it "
           "carries; fixed: run at --speedup unmeasured [auto without --speedup, check with "
           "it; fixed with --lockstep or --autopilot ardupilot]")
    a("--steps", type=int, default=None, help="decisions per agent [scenario's]")
    a("--seed", type=int, default=d.seed, help="world seed, as swarm bench [%(default)s]")
    a("--view", nargs="?", type=int, const=8765, default=0, metavar="PORT",
      help="also serve the live web view (swarm view) on http://127.0.0.1:PORT [8765]")
    a("--area", default=d.area, metavar="FILE.geojson",
      help="search area inside the grid: polygons, holes and no-fly zones [the scenario's]")
    a("--out", default=d.out_dir, help="output directory [%(default)s]")
    a("--base-port", type=int, default=d.base_port,
      help="vehicle I: GCS TCP base+10I, companion base+10I+2 [%(default)s]")
    a("--zenoh-port", type=int, default=d.zenoh_port,
      help="launcher's Zenoh router tcp/127.0.0.1:P [%(default)s]")
    a("--gcs-udp", default=d.gcs_udp,
      help="vehicles stream MAVLink to this UDP HOST:PORT, '' for none [%(default)s]")
    a("--frame", choices=("plane", "copter"), default=d.frame, help="vehicle type [plane]")
    a("--autopilot", choices=("sim", "ardupilot"), default=d.autopilot,
      help="sim = the bundled vehicle simulator; ardupilot = a real ArduPilot SITL per UAV "
           "(default speedup 10) [%(default)s]")
    a("--ardupilot-dir", default=d.ardupilot_dir, metavar="DIR",
      help="arduplane/arducopter and their .parm files, or an ArduPilot build/sitl/bin "
           "[$SWARM_ARDUPILOT_DIR]")
    a("--no-preflight", action="store_true",
      help="do not arm/take off (a ground station does it; agents wait for armed+GUIDED)")
    a("--no-compare", action="store_true",
      help="skip the fast-simulation dmpc reference run in the report")
    a("--max-wall-s", type=float, default=0.0, help="stop after this long (0: no limit)")
    a("--hosts", type=int, default=0, metavar="N",
      help="spread the UAVs over N network namespaces, a Zenoh router each (root) [one host]")
    a("--secure", action="store_true",
      help="MAVLink 2 signing on every link; the passphrase goes to OUT/signing.key")
    a("--mission", default=d.mission, help="Zenoh key namespace swarm/<mission>")
    for component in ("scenario", "search", "agent", "vehicle", "world"):
        add_set_argument(parser, component)
    a("--no-progress", action="store_true", help="no progress bar")


def build_config(args: argparse.Namespace) -> SitlConfig:
    over: dict[str, Any] = {
        "scenario": args.scenario, "seed": args.seed, "out_dir": args.out, "area": args.area,
        "view_port": args.view,
        "base_port": args.base_port, "zenoh_port": args.zenoh_port, "gcs_udp": args.gcs_udp,
        "frame": args.frame, "preflight": not args.no_preflight,
        "autopilot": args.autopilot, "ardupilot_dir": args.ardupilot_dir,
        "compare_fastsim": not args.no_compare, "max_wall_s": args.max_wall_s,
        "mission": args.mission, "lockstep": bool(args.lockstep), "secure": args.secure,
        "hosts": args.hosts,
        "scenario_set": tuple(args.scenario_set),
        "search_set": tuple(args.search_set), "agent_set": tuple(args.agent_set),
        "vehicle_set": tuple(args.vehicle_set), "world_set": tuple(args.world_set),
    }  # fmt: skip
    if args.uavs is not None:
        over["uavs"] = args.uavs
    if args.steps is not None:
        over["steps"] = args.steps
    if args.speedup is not None:
        over["speedup"] = args.speedup
    elif args.autopilot == "ardupilot":
        over["speedup"] = ARDUPILOT_SPEEDUP
    if args.speedup_mode is not None:
        over["speedup_mode"] = args.speedup_mode
    elif args.lockstep or args.autopilot == "ardupilot":
        over["speedup_mode"] = "fixed"
    else:
        over["speedup_mode"] = "check" if args.speedup is not None else "auto"
    return load(SitlConfig, None, over)


def _fmt(v: Any, spec: str = "") -> str:
    return "n/a" if v is None else format(v, spec)


def summary(rep: dict[str, Any]) -> str:
    """The human summary printed at the end of a run."""
    d2s = rep.get("decision_to_setpoint_ms") or {}
    lines = [
        f"swarm sitl: {rep.get('ended_by')} -- scenario {rep.get('scenario')}, seed "
        f"{rep.get('seed')}, {rep.get('uavs')} UAVs",
        f"  targets found   {_fmt(rep.get('targets_found'))} of {_fmt(rep.get('n_targets'))}",
        f"  coverage        {_fmt(rep.get('coverage'), '.3f')}",
        f"  decisions       {_fmt(rep.get('steps_min'))}..{_fmt(rep.get('steps'))} per agent "
        f"(world steps {_fmt(rep.get('world_steps'))}, sim {_fmt(rep.get('sim_s'), '.0f')} s, "
        f"wall {_fmt(rep.get('wall_s'), '.1f')} s)",
        f"  CIM divergence  {_fmt(rep.get('max_cim_divergence'), '.3g')} (at step "
        f"{_fmt((rep.get('cim_divergence') or {}).get('step'))})",
        f"  min separation  {_fmt(rep.get('min_separation_m'), '.0f')} m (3-D; "
        f"{len(rep.get('separation_violations') or [])} approaches under "
        f"{_fmt(rep.get('separation_alarm_m'), '.0f')} m)",
        f"  decision->setpoint p50 {_fmt(d2s.get('p50'), '.2f')} ms, p99 "
        f"{_fmt(d2s.get('p99'), '.2f')} ms (n {_fmt(d2s.get('n'))})",
        f"  clock hold timeouts {_fmt(rep.get('clock_hold_timeouts'))}",
    ]
    sc = rep.get("speedup_choice") or {}
    if sc:
        lines.append(f"  speedup         {_fmt(rep.get('speedup'), 'g')} ({sc.get('mode')}, asked "
                     f"{_fmt(sc.get('requested'), 'g')}); the search's CPU "
                     f"{_fmt(sc.get('cpu_s_per_sim_s'), '.4f')} s per sim s, steal "
                     f"{_fmt(sc.get('steal_pct'))}%")
    zt = rep.get("zenoh_traffic") or {}
    if zt:
        kinds = ", ".join(f"{k} {v['bytes_per_uav_step']}" for k, v in zt["kinds"].items())
        lines.append(f"  zenoh traffic   {_fmt(zt.get('agent_bytes_per_uav_step'))} B per UAV per "
                     f"step from the agents (by key: {kinds})")
    ar = rep.get("area")
    if ar:
        lines.append(f"  search area     {ar['area_cells']} cells from step {ar['effective_step']} "
                     f"(every agent: {'yes' if ar['same_on_every_agent'] else 'NO'}); "
                     f"{ar['outside_after']} of {ar['decision_points_after']} decision points "
                     f"outside it after")
    if rep.get("map_files"):
        lines.append(f"  map files       {', '.join(rep['map_files'])}")
    cl = rep.get("claims")
    if cl:
        lines.append(f"  claims          {cl['n_claims']} confirmed targets, precision "
                     f"{_fmt(cl['precision'], '.2f')}, recall {_fmt(cl['recall'], '.2f')} "
                     f"({cl['n_found_claimed']} of {cl['n_found']} found targets confirmed)")
        for t in (cl.get("targets") or [])[:10]:
            lines.append(f"    target {t['id']}: {t['lat_deg']:.5f}, {t['lon_deg']:.5f} "
                         f"+- {t['sigma_m']:.0f} m, confirmed at {t['confirmed_s']:.0f} s "
                         f"(p {t['p']:.2f}, UAVs {t['uavs']}), last seen step "
                         f"{t['last_seen_step']}")
    host = rep.get("host_cpu")
    if host:
        cal = rep.get("calibration_ms") or [None, None]
        lines.append(f"  host CPU        busy {host['busy_pct']:.0f}%, idle "
                     f"{host['idle_pct']:.0f}%, stolen by the hypervisor "
                     f"{host['steal_pct']:.0f}%; the run's CPU {_fmt(rep.get('cpu_s'), '.0f')} s; "
                     f"calibration {cal[0]} / {cal[1]} ms (before / after)")
    fast = rep.get("fastsim_dmpc")
    if fast:
        lines.append(f"  fastsim dmpc    targets {fast['targets_found']}, coverage "
                     f"{fast['coverage']:.3f} ({fast['steps']} steps, same seed)")
    for a in rep.get("agents", []):
        ex = a.get("exit") or {}
        frac = a.get("cells_entered_frac")
        entered = "" if frac is None else f", cells entered in the step {100 * frac:.0f}%"
        lines.append(
            f"  agent{a['uav']}: decisions {_fmt(a.get('decisions'))}, setpoints "
            f"{_fmt(a.get('setpoints'))}, msgs sent/recv/rejected {_fmt(a.get('messages_sent'))}"
            f"/{_fmt(a.get('messages_received'))}/{_fmt(a.get('messages_rejected'))}"
            f"{entered}, commands refused {_fmt(a.get('commands_refused'))}, exit "
            f"{_fmt(ex.get('returncode'))}{' CRASHED' if ex.get('crashed') else ''}")
    for c in rep.get("crashes", []):
        lines.append(f"  CRASH {c['name']} rc {c['returncode']}: "
                     + " | ".join(c.get("log_tail", [])[-3:]))
    for p in rep.get("problems", []):
        lines.append(f"  problem: {p}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = build_config(args)
        sitl = SitlRun(cfg, on_event=lambda m: print(f"swarm sitl: {m}", file=sys.stderr,
                                                     flush=True))
    except (ConfigError, SimError, ProtocolError) as exc:
        print(f"swarm sitl: bad configuration: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    interrupted = False

    def _on_signal(_sig: int, _frame: Any) -> None:
        nonlocal interrupted
        interrupted = True
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    bar = None
    rc = 0
    try:
        try:
            sitl.start()
            if stop.is_set():
                sitl.ended_by = "interrupted"
            else:
                if not args.no_progress:
                    bar = tqdm(total=sitl.steps, desc="decisions (slowest agent)", unit="step",
                               dynamic_ncols=True, file=sys.stderr)

                def on_progress(dec: dict[int, int]) -> None:
                    if bar is None or not dec:
                        return
                    lo = min(dec.values())
                    if lo > bar.n:
                        bar.update(lo - bar.n)
                    bar.set_postfix_str(" ".join(f"{u}:{n}" for u, n in sorted(dec.items())),
                                        refresh=False)

                why = sitl.supervise(stop, on_progress)
                if not why.startswith("agents finished") and why != "interrupted" \
                        and "limit" not in why:
                    rc = 1
        except (SimError, ProtocolError, ConfigError) as exc:
            print(f"swarm sitl: {exc}", file=sys.stderr)
            sitl.ended_by = f"failed to start: {exc}"
            rc = 1
        finally:
            if bar is not None:
                bar.close()
            # a second Ctrl-C while cleaning up must not leave children behind
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            rep = sitl.finish()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(summary(rep))
    print(f"swarm sitl: report in {sitl.out / 'report.json'}", file=sys.stderr)
    if interrupted:
        return 130
    return rc
