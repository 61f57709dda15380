"""``swarm ctl start|pause|resume|rtl|land [--uav I ...]``: swarm-wide vehicle commands.

Each vehicle gets the MAVLink commands a ground station would send, on its GCS port
(ArduPilot SITL layout: vehicle ``I`` is sysid ``I+1`` on TCP ``base+10I``; or
``--connect URL --sysid S`` for a vehicle anywhere), and every ACK is reported:

* ``start``: arm, GUIDED, take off to ``--alt-m`` (+ ``--alt-step-m`` per instance) -- the
  agents search once their vehicle is armed and in GUIDED;
* ``pause``: LOITER (the agent stops commanding; its plans and map go on);
* ``resume``: GUIDED (the agent takes over again towards its target cell);
* ``rtl``: RTL; ``land``: LAND (a copter) or ``MAV_CMD_NAV_LAND`` (a plane circles down).

With ``--signing-key FILE`` every command is signed (MAVLink 2 signing, the swarm's key: a
vehicle that signs, e.g. under ``swarm sitl --secure``, ignores unsigned commands).

Exit codes: 0 every command ACCEPTED, 1 a command refused or unanswered, 2 bad flags.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from protocol.errors import MavlinkError
from protocol.mavlink import load_signing_key, mavlink2, mode_number
from protocol.mavlink.gcs import GroundStation

HELP = "swarm-wide vehicle commands: start, pause, resume, rtl, land (reports every ACK)"
ACTIONS = ("start", "pause", "resume", "rtl", "land")
M = mavlink2


@dataclass(frozen=True)
class Target:
    """One vehicle to command."""

    instance: int
    sysid: int
    url: str


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=ACTIONS)
    parser.add_argument("--uav", type=int, action="append", default=[], metavar="I",
                        help="only vehicle instance I (repeatable) [all of --uavs]")
    parser.add_argument("--uavs", type=int, default=3, help="vehicles in the swarm [3]")
    parser.add_argument("--base-port", type=int, default=5760,
                        help="vehicle I's GCS port is TCP base+10I [%(default)s]")
    parser.add_argument("--host", default="127.0.0.1", help="the vehicles' host [%(default)s]")
    parser.add_argument("--connect", action="append", default=[], metavar="URL",
                        help="a vehicle's MAVLink URL instead (MAVProxy style; with --sysid)")
    parser.add_argument("--sysid", type=int, action="append", default=[],
                        help="the sysid of each --connect vehicle, in order")
    parser.add_argument("--frame", choices=("plane", "copter"), default="plane")
    parser.add_argument("--alt-m", type=float, default=120.0,
                        help="start: take-off altitude of instance 0 [%(default)s]")
    parser.add_argument("--alt-step-m", type=float, default=30.0,
                        help="start: added per instance [%(default)s]")
    parser.add_argument("--timeout-s", type=float, default=10.0,
                        help="per command, re-sent every 0.5 s until ACCEPTED [%(default)s]")
    parser.add_argument("--signing-key", metavar="FILE", default=None,
                        help="sign every command with this MAVLink 2 key (raw 32 bytes, hex "
                        "or a passphrase; swarm sitl --secure writes DIR/signing.key)")


def targets(args: argparse.Namespace) -> list[Target]:
    """The vehicles the flags name; ValueError saying what is wrong."""
    if args.connect:
        if len(args.sysid) != len(args.connect):
            raise ValueError("give one --sysid per --connect")
        return [Target(i, s, u) for i, (u, s) in enumerate(zip(args.connect, args.sysid,
                                                               strict=True))]
    picked = args.uav or list(range(args.uavs))
    for i in picked:
        if not 0 <= i < args.uavs:
            raise ValueError(f"--uav {i}: the swarm has instances 0..{args.uavs - 1}")
    return [Target(i, i + 1, f"tcp:{args.host}:{args.base_port + 10 * i}") for i in picked]


def _steps(action: str, frame: str, alt_m: float) -> list[tuple[str, int, tuple[float, ...]]]:
    """(what, MAV_CMD, params) to send, in order."""
    mode = M.MAV_CMD_DO_SET_MODE

    def set_mode(name: str) -> tuple[str, int, tuple[float, ...]]:
        return (f"mode {name}", mode, (1.0, float(mode_number(name, frame))))

    if action == "start":
        return [("arm", M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)), set_mode("GUIDED"),
                ("takeoff", M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt_m))]
    if action == "pause":
        return [set_mode("LOITER")]
    if action == "resume":
        return [set_mode("GUIDED")]
    if action == "rtl":
        return [set_mode("RTL")]
    if frame == "copter":
        return [set_mode("LAND")]
    return [("land", M.MAV_CMD_NAV_LAND, ())]


def command_vehicle(t: Target, action: str, frame: str, alt_m: float, timeout_s: float,
                    signing_key: bytes | None = None) -> list[tuple[str, str]]:
    """Send ``action``'s commands to ``t`` (signed with ``signing_key`` if given); (what,
    result name) per command, in order."""
    out: list[tuple[str, str]] = []
    with GroundStation(t.url, kind=frame, target_system=t.sysid,
                       signing_key=signing_key) as gcs:
        if not gcs.wait_until(lambda: gcs.hb is not None, timeout_s):
            return [("connect", "NO HEARTBEAT")]
        for what, cmd, params in _steps(action, frame, alt_m):
            ok = gcs.command_accepted(cmd, *params, timeout_s=timeout_s)
            res = [r for c, r in gcs.acks if c == cmd]
            name = ("ACCEPTED" if ok else M.enums["MAV_RESULT"][res[-1]].name.removeprefix(
                "MAV_RESULT_") if res else "NO ACK")
            out.append((what, name))
            if not ok:
                break
    return out


def run(args: argparse.Namespace) -> int:
    try:
        vehicles = targets(args)
        key = None if args.signing_key is None else load_signing_key(args.signing_key)
    except (ValueError, MavlinkError) as exc:
        print(f"swarm ctl: {exc}")
        return 2
    bad = 0
    for t in vehicles:
        alt = args.alt_m + t.instance * args.alt_step_m
        try:
            results = command_vehicle(t, args.action, args.frame, alt, args.timeout_s, key)
        except MavlinkError as exc:
            results = [("connect", f"FAILED ({exc})")]
        for what, res in results:
            print(f"uav {t.instance} (sysid {t.sysid}, {t.url}): {what} -> {res}")
            bad += res != "ACCEPTED"
    return 1 if bad else 0
