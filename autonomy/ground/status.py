"""``swarm status``: a live table of a running swarm, read over Zenoh.

Per agent: what it is doing, its vehicle's mode, its decision step and decisions, its
peers, its messages out / in / rejected, its map digest at the latest checkpoint every
live agent published (and whether it agrees with the others'), and the confirmed targets.
It refreshes twice a second until Ctrl-C; ``--once`` prints one table after listening for
``--listen-s`` seconds (for scripts). Exit codes: 0, 1 no agent heard (``--once``),
2 bad flags.
"""

from __future__ import annotations

import argparse
import time

from rich.console import Console
from rich.live import Live
from rich.table import Table

from autonomy.ground.listen import GroundListener
from autonomy.ground.picture import SwarmPicture
from protocol.errors import ConfigError, ProtocolError
from protocol.keys import KeySpace
from protocol.zenoh_cfg import add_zenoh_arguments, zenoh_config_from_args

HELP = "live table of a running swarm (agents' state, peers, messages, map agreement)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--once", action="store_true",
                        help="print one table after --listen-s seconds and exit")
    parser.add_argument("--listen-s", type=float, default=3.0,
                        help="how long --once listens before printing [%(default)s]")
    parser.add_argument("--frame", choices=("plane", "copter"), default="plane",
                        help="vehicle type, for mode names [%(default)s]")
    add_zenoh_arguments(parser)


def _yes(v: object) -> str:
    return "?" if v is None else ("yes" if v else "NO")


def table(picture: SwarmPicture, frame: str, mission: str) -> Table:
    """The status table of ``picture``."""
    step, agree = picture.agreement()
    t = Table(title=f"swarm {mission}: map digests at step {step if step is not None else '-'}"
                    f" {'agree' if agree else 'DIFFER' if agree is False else ''}".rstrip(),
              caption=f"{picture.messages} messages heard, {picture.rejected} undecodable")
    for col in ("UAV", "status", "mode", "armed", "step", "decisions", "peers",
                "msgs out/in/rej", "digest", "agrees", "targets"):
        t.add_column(col, justify="right" if col not in ("status", "mode", "digest") else
                     "left")
    for r in picture.rows(frame):
        t.add_row(str(r["uav"]) + ("" if r["alive"] else " (gone)"), r["status"], r["mode"],
                  _yes(r["armed"]), str(r["step"]), str(r["decisions"]), str(r["peers"]),
                  f"{r['sent']}/{r['received']}/{r['rejected']}", r["digest"],
                  _yes(r["agrees"]), str(r["targets"]))
    return t


def run(args: argparse.Namespace) -> int:
    console = Console()
    if not console.is_terminal:  # a pipe or a file: the whole table, not 80 columns of it
        console = Console(width=160)
    try:
        zcfg = zenoh_config_from_args(args)
        keys = KeySpace(args.mission)
    except (ConfigError, ProtocolError) as exc:
        console.print(f"swarm status: {exc}")
        return 2
    listener = GroundListener(keys, zcfg)
    picture = SwarmPicture()
    try:
        listener.open()
    except ProtocolError as exc:
        console.print(f"swarm status: cannot join the swarm: {exc}")
        return 2
    try:
        if args.once:
            end = time.monotonic() + args.listen_s
            while time.monotonic() < end:
                listener.drain(picture)
                time.sleep(0.05)
            listener.drain(picture)
            console.print(table(picture, args.frame, args.mission))
            return 0 if picture.live() else 1
        with Live(table(picture, args.frame, args.mission), console=console,
                  refresh_per_second=2) as live:
            while True:
                listener.drain(picture)
                live.update(table(picture, args.frame, args.mission))
                time.sleep(0.5)
    except KeyboardInterrupt:
        return 0
    finally:
        listener.close()
