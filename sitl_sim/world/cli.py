"""``swarm world``: the world process -- the swarm's clock master, ground truth and sensors.

Flags, configuration and the process's life (signals, files) around
:class:`sitl_sim.world.process.WorldProcess` and :class:`sitl_sim.world.model.WorldModel`:

* it is the **clock master** (:class:`protocol.shared_clock.ClockMaster`): ``ClockTick`` on
  ``clock`` at ``tick_hz``, remote lockstep holds on ``clock/hold/*`` (``--lockstep``);
* the vehicles' truth (``--truth``): ``zenoh`` subscribes to ``truth/*`` (``VehicleTruth``
  from the vehicle simulators); ``mavlink`` reads each vehicle's GLOBAL_POSITION_INT and
  HEARTBEAT over its SERIAL2, ``tcp:127.0.0.1:<P + 3 + 10 * I>`` with ``P`` =
  ``--mavlink-base-port`` (real ArduPilot SITL; vehicle ``I`` is system ``I + 1``;
  :mod:`sitl_sim.world.mavlink_truth`). Every valid sample goes to the model with the
  shared sim time, and each triggered reading is published as a ``DetectorReading`` on
  ``detect/<uav>``;
* ``--clock vehicles`` (with ``--truth mavlink``): the master clock follows the vehicles'
  own simulated time (:class:`protocol.vehicle_clock.VehicleClock`, vehicle 0 its
  reference, the next one if it goes silent), held at 0 until SIGUSR1 starts it (the
  launcher's signal that start-up is over); ``--speedup`` is then only the rate assumed
  until one is measured, and there is no ``--lockstep`` or ``--start-speedup`` (the
  vehicles free-run). ``world.json``'s ``clock.vehicle_clock`` has each vehicle's rate
  relative to the reference and its largest drift;
* bad messages (undecodable, wrong type, key/uav mismatch, unknown uav, out of area) are
  dropped, counted and logged (rate-limited), never fatal;
* the mission comes from :func:`protocol.mission.resolve_mission` (``--scenario`` with
  ``--scenario-set``, ``--agent-set``; ``--uavs`` and ``--origin LAT,LON,ALT`` are scenario
  overrides); its acceptance radius is the sensing trigger's;
* the prior intelligence report is the seed's (:func:`sitl_sim.truth.draw.intel_of`): a
  mission that carries one (``swarm sitl``'s ``mission.toml``) must hold exactly that
  report, else the configuration is refused; without one the world writes it to
  ``DIR/intel.json``, the file ``swarm agent --intel`` reads;
* on SIGTERM / SIGINT, or when ``--steps`` steps have passed, it writes ``DIR/world.json``
  and closes its Zenoh session; the run record (trajectories, visits, target tracks) is
  appended to ``DIR/world_record.jsonl`` as it grows and folded into ``world.json`` then.

On start it prints one JSON line, ``{"ready": true, ...}``, to stdout; on stop a summary
line ``{"stopped": true, ...}``. Exit codes: 0 ok, 1 runtime failure, 2 bad configuration.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from protocol.clock import ScaledClock, SystemClock, add_clock_argument, clock_start_from_args
from protocol.config import (
    ConfigError,
    add_set_argument,
    describe,
    load,
    read_toml,
    set_overrides,
    to_dict,
)
from protocol.errors import ProtocolError
from protocol.jsonfile import write_json
from protocol.keys import KeySpace
from protocol.mission import AREA_AGENT_FIELDS, Mission, resolve_mission, split_agent_set
from protocol.vehicle_clock import VehicleClock
from protocol.zenoh_cfg import (
    ZenohConfig,
    add_zenoh_arguments,
    open_session,
    zenoh_config_from_args,
)
from sitl_sim.errors import SimError
from sitl_sim.truth.draw import intel_of
from sitl_sim.world.model import WorldConfig, WorldModel
from sitl_sim.world.process import WorldProcess
from sitl_sim.world.record import FileRecord

HELP = "run the world process: shared clock master, ground-truth targets, sensor observations"
log = logging.getLogger(__name__)

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper",
                        help="paper | small | copter | FILE.toml (a scenario or mission file)")
    add_set_argument(parser, "scenario")
    add_set_argument(parser, "agent")
    parser.add_argument("--seed", type=int, default=0, help="run seed (same as swarm bench)")
    parser.add_argument("--uavs", type=int, help="number of UAVs (ids 0..N-1); default: scenario")
    parser.add_argument("--origin", help="area SW corner LAT,LON,ALT (deg, deg, m above WGS-84); "
                        "default: the scenario's origin_*")
    parser.add_argument("--speedup", type=float, default=None,
                        help="sim time runs this many times wall time (default 1)")
    parser.add_argument("--start-speedup", type=float, default=None,
                        help="run the clock at this speedup until SIGUSR1, then at --speedup "
                        "(the launcher: process start-up must not eat the mission's sim time)")
    parser.add_argument("--speedup-file", default=None, metavar="FILE",
                        help="with --start-speedup: on each SIGUSR1 run the clock at the speedup "
                        "written in FILE (a number; the launcher's measured choice), else at "
                        "--speedup")
    parser.add_argument("--lockstep", action="store_true",
                        help="honour vehicles' clock holds at decision points (bounded)")
    parser.add_argument("--max-hold-s", type=float, default=None,
                        help="lockstep: longest wall-clock hold (world.max_hold_wall_s)")
    parser.add_argument("--steps", type=int, default=None,
                        help="stop after this many decision steps (default: until signalled)")
    parser.add_argument("--out", default="world-out", help="output directory for world.json")
    add_clock_argument(parser, default="zenoh", local="the same (the world's clock is the "
                       "master)", extra={"vehicles": "the vehicles' own simulated time "
                                         "(needs --truth mavlink; held at 0 until SIGUSR1)"})
    parser.add_argument("--truth", choices=("zenoh", "mavlink"), default="zenoh",
                        help="where the vehicles' positions come from: zenoh = truth/<I> "
                        "from the bundled simulators; mavlink = each vehicle's SERIAL2 "
                        "(real ArduPilot SITL) [%(default)s]")
    parser.add_argument("--mavlink-base-port", type=int, default=5760, metavar="P",
                        help="--truth mavlink: instance 0's SERIAL0 port; vehicle I's "
                        "SERIAL2 is tcp:127.0.0.1:P+3+10*I [%(default)s]")
    add_zenoh_arguments(parser)
    parser.add_argument("--config", help="TOML file with a [world] table")
    add_set_argument(parser, "world")
    parser.add_argument("--list-config", action="store_true", help="print the config fields")


def build_configs(args: argparse.Namespace) -> tuple[Mission, WorldConfig, ZenohConfig]:
    """The mission (``--scenario`` and its overrides), the world's config and Zenoh's;
    ``ConfigError`` naming the field."""
    over: dict[str, Any] = set_overrides(args, "world")
    if args.max_hold_s is not None:
        over["max_hold_wall_s"] = args.max_hold_s
    base = read_toml(args.config).get("world", {}) if args.config else {}
    wcfg = load(WorldConfig, base, over)
    sc_over = {**set_overrides(args, "scenario"), **origin_overrides(args.origin)}
    if args.uavs is not None:
        sc_over["n_uavs"] = args.uavs
    agent_over = set_overrides(args, "agent")
    _, not_area = split_agent_set(agent_over)
    if not_area:
        raise ConfigError(f"agent_set: {sorted(not_area)}: the world takes only the mission's "
                          f"agent settings {sorted(AREA_AGENT_FIELDS)}")
    mission = resolve_mission(args.scenario, scenario_set=sc_over, agent_set=agent_over)
    expected = intel_of(mission.scenario, args.seed)
    if mission.intel is not None and mission.intel != expected:
        raise ConfigError(f"{mission.source} [intel]: not the report of seed {args.seed} "
                          f"(made for seed {mission.intel.seed}): the agents' prior would not "
                          "be this world's")
    return mission, wcfg, zenoh_config_from_args(args)


def origin_overrides(text: str | None) -> dict[str, float]:
    """``--origin LAT,LON,ALT`` -> the scenario's ``origin_*`` overrides ({} for None)."""
    if not text:
        return {}
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--origin {text!r}: expected LAT,LON,ALT") from None
    return {"origin_lat_deg": lat, "origin_lon_deg": lon, "origin_alt_m": alt}


def speedup_from_file(path: str | None, default: float) -> float:
    """The speedup written in ``path`` (a positive number), else ``default`` (no file, or
    one that does not hold one: logged)."""
    if path is None:
        return default
    try:
        v = float(Path(path).read_text().strip())
    except (OSError, ValueError) as exc:
        log.warning("--speedup-file %s: %s; speedup %g", path, exc, default)
        return default
    if not (v > 0 and v < float("inf")):
        log.warning("--speedup-file %s: %r is not a positive speedup; speedup %g", path, v,
                    default)
        return default
    return v


def check_vehicle_flags(args: argparse.Namespace) -> None:
    """``--truth``, ``--mavlink-base-port`` and ``--clock vehicles`` fit together;
    ``ConfigError`` naming the flag."""
    if not 1 <= args.mavlink_base_port <= 65535 - 3 - 10 * 255:
        raise ConfigError(f"--mavlink-base-port: {args.mavlink_base_port} is not a port "
                          "with room for the vehicles' SERIAL2 ports above it")
    if args.clock != "vehicles":
        return
    if args.truth != "mavlink":
        raise ConfigError("--clock vehicles: needs --truth mavlink (the clock follows the "
                          "vehicles' time_boot_ms read over MAVLink)")
    if args.lockstep:
        raise ConfigError("--clock vehicles: no --lockstep (free-running vehicles cannot be "
                          "held)")
    if args.start_speedup is not None or args.speedup_file is not None:
        raise ConfigError("--start-speedup: --clock vehicles holds the clock at 0 until "
                          "SIGUSR1, the vehicles run at their own speedup")


def run(args: argparse.Namespace) -> int:
    if args.list_config:
        for name, default, unit, meaning in describe(WorldConfig):
            print(f"{name:22s} {default!s:14s} {unit:10s} {meaning}")
        return 0
    try:
        mission, wcfg, zcfg = build_configs(args)
        scenario = mission.scenario
        speedup = 1.0 if args.speedup is None else float(args.speedup)
        if not speedup > 0:
            raise ConfigError(f"--speedup: {speedup} must be > 0")
        start_speedup = speedup if args.start_speedup is None else float(args.start_speedup)
        if not start_speedup > 0:
            raise ConfigError(f"--start-speedup: {start_speedup} must be > 0")
        if args.steps is not None and args.steps < 1:
            raise ConfigError(f"--steps: {args.steps} must be >= 1")
        start_unix_s = clock_start_from_args(args)
        if start_unix_s is not None and (args.lockstep or speedup != 1.0):
            raise ConfigError("--clock system runs at real time: no --lockstep or --speedup")
        check_vehicle_flags(args)
        keys = KeySpace(args.mission)
        out_dir = Path(args.out)
        # the run record goes to a file as it grows: flat memory over a long run
        record = FileRecord(out_dir / "world_record.jsonl")
        model = WorldModel(scenario, args.seed, wcfg, record=record,
                           acceptance_radius_m=mission.agent.acceptance_radius_m)
    except (ConfigError, SimError, ProtocolError) as exc:
        print(f"swarm world: bad configuration: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _stop(_sig: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    go = threading.Event()  # SIGUSR1: start-up is over, run at --speedup
    signal.signal(signal.SIGUSR1, lambda _s, _f: go.set())
    try:
        session = open_session(zcfg)
    except ProtocolError as exc:
        print(f"swarm world: {exc}", file=sys.stderr)
        return 1
    proc: WorldProcess | None = None
    rc = 0
    try:
        intel_path = None
        if mission.intel is None:
            intel_path = out_dir / "intel.json"
            intel_of(scenario, args.seed).write_json(intel_path)
        clock: Any = ScaledClock(start_speedup, max_hold_wall_s=wcfg.max_hold_wall_s)
        if args.clock == "vehicles":
            vclock = clock = VehicleClock(model.uav_ids, speedup_hint=speedup)

            def _start() -> None:  # from a thread, not the handler (the clock's lock)
                while not stop.is_set():
                    if go.wait(0.2):
                        vclock.start()
                        log.info("start-up over: the swarm clock follows vehicle %s from "
                                 "now", vclock.reference)
                        return

            threading.Thread(target=_start, name="world-go", daemon=True).start()
        elif start_unix_s is not None:
            # real time: the detector stand-in of a real deployment; targets start moving
            # at the mission start
            clock = SystemClock(start_unix_s)
            print(json.dumps({"waiting_for_start_s": round(-clock.now_s(), 3)}), flush=True)
            if not clock.sleep_until(0.0, stop):
                return 0
        elif start_speedup != speedup or args.speedup_file is not None:
            # set the speedup from a thread, not the handler (the clock's lock may be held)
            def _go() -> None:
                while not stop.is_set():
                    if go.wait(0.2):
                        go.clear()
                        to = speedup_from_file(args.speedup_file, speedup)
                        log.info("at sim %.1f s: speedup %g", clock.now_s(), to)
                        clock.set_speedup(to)
                        if args.speedup_file is None:
                            return

            threading.Thread(target=_go, name="world-go", daemon=True).start()
        proc = WorldProcess(session, keys, model, clock, lockstep=args.lockstep,
                            truth=args.truth, mavlink_base_port=args.mavlink_base_port)
        print(json.dumps({"ready": True, "mission": args.mission, "uavs": list(model.uav_ids),
                          "speedup": speedup, "lockstep": bool(args.lockstep),
                          "clock": args.clock, "truth": args.truth,
                          "step_s": model.step_s,
                          "intel": None if intel_path is None else str(intel_path),
                          "listen": list(zcfg.listen),
                          "connect": list(zcfg.connect)}), flush=True)
        why = proc.run(stop, args.steps)
    except Exception as exc:  # report, still write what we have and close the session
        log.exception("world failed")
        print(f"swarm world: {exc}", file=sys.stderr)
        why, rc = f"error: {exc}", 1
    finally:
        if proc is not None:
            proc.close()
            extra = {"scenario": to_dict(scenario), "scenario_name": str(args.scenario),
                     "acceptance_radius_m": mission.agent.acceptance_radius_m,
                     "world_config": to_dict(wcfg), "mission": args.mission,
                     "speedup": float(getattr(proc.clock, "speedup", speedup))}
            result = proc.result(why, extra)
            try:
                write_json(out_dir / "world.json", result)
            except OSError as exc:
                print(f"swarm world: cannot write {out_dir / 'world.json'}: {exc}",
                      file=sys.stderr)
                rc = 1
            print(json.dumps({"stopped": True, "ended_by": why, **result["final"]}), flush=True)
        record.close()
        session.close()
    return rc
