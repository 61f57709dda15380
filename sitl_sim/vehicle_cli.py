"""``swarm vehicle``: run one simulated MAVLink vehicle (ArduPilot SITL port layout).

On start it prints one JSON line to stdout, ``{"ready": true, "sysid": .., "ports": {..}}``,
so a launcher (or a test) learns the ports when ``--base-port 0`` picked free ones.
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
    clock = ScaledClock(cfg.speedup, max_hold_wall_s=args.max_hold_s)
    try:
        vehicle = Vehicle(cfg, clock)
    except VehicleError as exc:
        print(f"swarm vehicle: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()

    def _stop(_sig: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(json.dumps({"ready": True, "sysid": cfg.sysid, "frame": cfg.frame,
                      "ports": vehicle.ports, "speedup": cfg.speedup}), flush=True)
    vehicle.run(stop)
    print(json.dumps({"stopped": True, "sim_s": round(vehicle.now_s(), 3),
                      "rx_errors": vehicle.rx_errors, "messages_in": vehicle.messages_in}),
          flush=True)
    return 0
