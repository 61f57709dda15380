"""``swarm vehicle``: run one simulated MAVLink vehicle (ArduPilot SITL port layout).

On start it prints one JSON line to stdout, ``{"ready": true, "sysid": .., "ports": {..}}``,
so a launcher (or a test) learns the ports when ``--base-port 0`` picked free ones.

Clock: ``--clock local`` (default) runs its own :class:`~sitl_sim.clock.ScaledClock` at
``--speedup``; ``--clock zenoh`` follows the swarm's shared clock (the world's
``ClockMaster``) through a :class:`~sitl_sim.clock_zenoh.ClockFollower`, so lockstep holds
freeze the whole swarm. The vehicle core stays Zenoh-free: only this shell imports Zenoh.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from typing import Any

from protocol.config import ConfigError, describe, load, parse_overrides
from sitl_sim.clock import ScaledClock
from sitl_sim.vehicle import Vehicle, VehicleConfig, VehicleError

HELP = "run one simulated MAVLink vehicle (ArduPilot SITL port layout)"
log = logging.getLogger(__name__)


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
    parser.add_argument("--clock", choices=("local", "zenoh"), default="local",
                        help="own ScaledClock (local) or the swarm's shared clock over Zenoh")
    parser.add_argument("--mission", default="sitl", help="zenoh mission name (--clock zenoh)")
    parser.add_argument("--zenoh-mode", choices=("peer", "client", "router"))
    parser.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--zenoh-multicast", action=argparse.BooleanOptionalAction,
                        default=None, help="multicast scouting (default: zenoh's)")
    parser.add_argument("--clock-wait-s", type=float, default=30.0,
                        help="--clock zenoh: how long to wait for the first clock tick")
    parser.add_argument("--signing-key", help="MAVLink 2 signing key file (raw/hex/passphrase)")
    parser.add_argument("--config", help="TOML file with a [vehicle] table")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override any VehicleConfig field (see --list-config)")
    parser.add_argument("--list-config", action="store_true", help="print the config fields")


def build_config(args: argparse.Namespace) -> VehicleConfig:
    over: dict[str, Any] = parse_overrides(args.set)
    flags = {
        "instance": args.instance, "frame": args.frame, "home": args.home,
        "speedup": args.speedup, "base_port": args.base_port, "bind_host": args.bind,
        "gcs_udp": "" if args.no_gcs else args.gcs, "signing_key_file": args.signing_key,
        "lockstep": True if args.lockstep else None,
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
    if args.clock == "zenoh":
        try:
            session, follower = _open_shared_clock(args, cfg)
        except Exception as exc:  # zenoh set-up errors, no first tick
            print(f"swarm vehicle: shared clock: {exc}", file=sys.stderr)
            if session is not None:
                session.close()
            return 1
        clock: Any = follower
    else:
        clock = ScaledClock(cfg.speedup, max_hold_wall_s=args.max_hold_s)
    try:
        vehicle = Vehicle(cfg, clock)
    except VehicleError as exc:
        print(f"swarm vehicle: {exc}", file=sys.stderr)
        _close(follower, session)
        return 1
    stop = threading.Event()

    def _stop(_sig: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(json.dumps({"ready": True, "sysid": cfg.sysid, "frame": cfg.frame,
                      "ports": vehicle.ports, "speedup": clock.speedup, "clock": args.clock}),
          flush=True)
    try:
        vehicle.run(stop)
    finally:
        _close(follower, session)
    print(json.dumps({"stopped": True, "sim_s": round(vehicle.now_s(), 3),
                      "rx_errors": vehicle.rx_errors, "messages_in": vehicle.messages_in}),
          flush=True)
    return 0


def _open_shared_clock(args: argparse.Namespace, cfg: VehicleConfig) -> tuple[Any, Any]:
    from protocol.keys import KeySpace
    from protocol.zenoh_cfg import ZenohConfig, open_session
    from sitl_sim.clock_zenoh import ClockFollower

    zcfg = load(ZenohConfig, None, {
        k: v for k, v in {
            "mode": args.zenoh_mode,
            "listen": tuple(args.zenoh_listen) or None,
            "connect": tuple(args.zenoh_connect) or None,
            "multicast_scouting": args.zenoh_multicast,
        }.items() if v is not None
    })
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


def _close(follower: Any, session: Any) -> None:
    if follower is not None:
        follower.close()
    if session is not None:
        session.close()
