"""``swarm vehicle``: run one simulated MAVLink vehicle (ArduPilot SITL port layout).

On start it prints one JSON line to stdout, ``{"ready": true, "sysid": .., "ports": {..}}``,
so a launcher (or a test) learns the ports when ``--base-port 0`` picked free ones.

Clock: ``--clock local`` (default) runs its own :class:`~protocol.clock.ScaledClock` at
``--speedup``; ``--clock zenoh`` follows the swarm's shared clock (the world's
``ClockMaster``) through a :class:`~protocol.shared_clock.ClockFollower`, so lockstep holds
freeze the whole swarm. The vehicle core stays Zenoh-free: only this shell (and the truth
publisher it attaches) use Zenoh.

``--clock system --mission-start T`` runs at real time on UTC counted from ``T`` (the time
line of agents on real vehicles), with a Zenoh session for the truth samples.

Truth: attached to the swarm (``--clock zenoh`` or ``system``), the vehicle publishes its
true pose as ``VehicleTruth`` on ``truth/<instance>`` over the same Zenoh session (the world
senses from it; :mod:`sitl_sim.vehicle.truth`), at ``--truth-hz`` of *sim* time (default
2 Hz) plus on every decision point, arming and mode change. ``--truth-hz 0`` turns it off.

Decision point: ``--decision-radius-m R`` sets ``wp_radius_m`` (plane WP_RADIUS, copter
WPNAV_RADIUS); in lockstep the vehicle holds the shared clock there. Set it a few cm inside
the agents' ``acceptance_radius_m`` (e.g. 149.9 for 150: GLOBAL_POSITION_INT is quantised
to 1e-7 deg ~ 1 cm), so the position sent at the hold is inside the agent's radius.
``--frame-origin LAT,LON,ALT`` (the area's SW corner) puts the vehicle on the world's and
the agents' tangent plane.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from protocol.clock import ScaledClock, SystemClock, add_clock_argument, clock_start_from_args
from protocol.config import ConfigError, add_set_argument, describe, load, set_overrides
from protocol.keys import KeySpace
from protocol.shared_clock import ClockFollower
from protocol.zenoh_cfg import add_zenoh_arguments, open_session, zenoh_config_from_args
from sitl_sim.vehicle.config import VehicleConfig, VehicleError
from sitl_sim.vehicle.server import Vehicle
from sitl_sim.vehicle.truth import DEFAULT_TRUTH_HZ, TruthPublisher

HELP = "run one simulated MAVLink vehicle (ArduPilot SITL port layout)"

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--instance", "-I", type=int, help="SITL instance I (sysid I+1)")
    parser.add_argument("--frame", choices=("plane", "copter"), help="vehicle type")
    parser.add_argument("--home", help="home LAT,LON,ALT,HEADING (deg, deg, m AMSL, deg)")
    parser.add_argument("--speedup", type=float, help="sim time runs this many times wall time")
    parser.add_argument("--base-port", type=int, help="SERIAL0 TCP port of instance 0 "
                        "(default 5760; 0 = free ports)")
    parser.add_argument("--bind", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--gcs", help="UDP ground station HOST:PORT (default 127.0.0.1:14550)")
    parser.add_argument("--no-gcs", action="store_true", help="no UDP ground-station stream")
    parser.add_argument("--lockstep", action="store_true",
                        help="hold the clock at each reached guided target until the next setpoint")
    parser.add_argument("--max-hold-s", type=float, default=2.0,
                        help="lockstep: longest wall-clock hold before the clock moves on")
    add_clock_argument(parser, default="local", local="its own clock at --speedup")
    add_zenoh_arguments(parser)
    parser.add_argument("--clock-wait-s", type=float, default=30.0,
                        help="--clock zenoh: how long to wait for the first clock tick")
    parser.add_argument("--truth-hz", type=float, default=DEFAULT_TRUTH_HZ,
                        help="--clock zenoh: VehicleTruth rate in sim Hz, plus one at each "
                        "decision point / arming / mode change (0: no truth)")
    parser.add_argument("--decision-radius-m", type=float,
                        help="guided target reached (lockstep hold) within this distance "
                        "(sets wp_radius_m)")
    parser.add_argument("--frame-origin", help="LAT,LON,ALT of the tangent plane to navigate "
                        "on: the area's SW corner (default: home)")
    parser.add_argument("--signing-key", help="MAVLink 2 signing key file (raw/hex/passphrase)")
    parser.add_argument("--config", help="TOML file with a [vehicle] table")
    add_set_argument(parser, "vehicle")
    parser.add_argument("--list-config", action="store_true", help="print the config fields")


def build_config(args: argparse.Namespace) -> VehicleConfig:
    over: dict[str, Any] = set_overrides(args, "vehicle")
    flags = {
        "instance": args.instance, "frame": args.frame, "home": args.home,
        "speedup": args.speedup, "base_port": args.base_port, "bind_host": args.bind,
        "gcs_udp": "" if args.no_gcs else args.gcs, "signing_key_file": args.signing_key,
        "lockstep": True if args.lockstep else None,
        "wp_radius_m": args.decision_radius_m, "frame_origin": args.frame_origin,
    }  # fmt: skip
    for k, v in flags.items():
        if v is not None:
            over[k] = v
    return load(VehicleConfig, args.config, over, section="vehicle" if args.config else None)


def run(args: argparse.Namespace) -> int:
    if args.list_config:
        for name, default, unit, meaning in describe(VehicleConfig):
            print(f"{name:22s} {default!s:28s} {unit:10s} {meaning}")
        return 0
    try:
        cfg = build_config(args)
    except ConfigError as exc:
        print(f"swarm vehicle: bad configuration: {exc}", file=sys.stderr)
        return 2
    session: Any = None
    follower: Any = None
    try:
        start_unix_s = clock_start_from_args(args)
    except ConfigError as exc:
        print(f"swarm vehicle: {exc}", file=sys.stderr)
        return 2
    if start_unix_s is not None:
        # UTC from the shared mission start: the time line of real agents (and of a world
        # process standing in for their detectors), which the truth samples carry
        try:
            session = open_session(zenoh_config_from_args(args))
        except Exception as exc:
            print(f"swarm vehicle: zenoh: {exc}", file=sys.stderr)
            return 1
        clock: Any = SystemClock(start_unix_s)
    elif args.clock == "zenoh":
        try:
            session, follower = _open_shared_clock(args, cfg)
        except Exception as exc:  # zenoh set-up errors, no first tick
            print(f"swarm vehicle: shared clock: {exc}", file=sys.stderr)
            _close(None, None, session)
            return 1
        clock = follower
    else:
        clock = ScaledClock(cfg.speedup, max_hold_wall_s=args.max_hold_s)
    truth: TruthPublisher | None = None
    try:
        if session is not None and args.truth_hz > 0:
            truth = TruthPublisher(session, KeySpace(args.mission), cfg.instance, args.truth_hz)
        vehicle = Vehicle(cfg, clock, pose_hook=truth)
    except (VehicleError, ConfigError) as exc:
        print(f"swarm vehicle: {exc}", file=sys.stderr)
        _close(truth, follower, session)
        return 1
    stop = threading.Event()

    def _stop(_sig: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(json.dumps({"ready": True, "sysid": cfg.sysid, "frame": cfg.frame,
                      "ports": vehicle.ports, "speedup": clock.speedup, "clock": args.clock,
                      "truth": ({"key": truth.key, "hz": args.truth_hz} if truth else None)}),
          flush=True)
    try:
        vehicle.run(stop)
    finally:
        _close(truth, follower, session)
    print(json.dumps({"stopped": True, "sim_s": round(vehicle.now_s(), 3),
                      "rx_errors": vehicle.rx_errors, "messages_in": vehicle.messages_in,
                      "altitude_only_setpoints":
                          vehicle.autopilot.guided.altitude_only_setpoints,
                      "lockstep_holds": vehicle.lockstep_holds,
                      "lockstep_timeouts": vehicle.lockstep_timeouts,
                      "truth_published": truth.published if truth else 0,
                      "truth_errors": truth.errors if truth else 0}),
          flush=True)
    return 0


def _open_shared_clock(args: argparse.Namespace, cfg: VehicleConfig) -> tuple[Any, Any]:
    zcfg = zenoh_config_from_args(args)
    session = open_session(zcfg)
    try:
        follower = ClockFollower(session, KeySpace(args.mission), uav=cfg.instance,
                                 max_hold_wall_s=args.max_hold_s)
    except Exception:
        session.close()
        raise
    if not follower.wait_started(args.clock_wait_s):
        follower.close()
        session.close()
        raise VehicleError(f"no clock tick on mission {args.mission!r} "
                           f"within {args.clock_wait_s} s")
    return session, follower


def _close(truth: Any, follower: Any, session: Any) -> None:
    if truth is not None:
        truth.close()
    if follower is not None:
        follower.close()
    if session is not None:
        session.close()
