"""The ``swarm`` command: one entry point, one subcommand per component.

Each subcommand lives in its own module that exposes

* ``HELP: str`` -- a one-line description,
* ``add_arguments(parser: argparse.ArgumentParser) -> None``,
* ``run(args: argparse.Namespace) -> int`` -- the exit code.

Modules are imported lazily so that ``swarm vehicle`` does not pay for
matplotlib and ``swarm bench`` does not pay for zenoh.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys
from collections.abc import Sequence

#: subcommand name -> module implementing it
SUBCOMMANDS: dict[str, str] = {
    "bench": "sitl_sim.bench.cli",
    "vehicle": "sitl_sim.vehicle.cli",
    "world": "sitl_sim.world.cli",
    "agent": "autonomy.agent.cli",
    "sitl": "sitl_sim.launch.cli",
    "export": "sitl_sim.export.cli",
    "status": "autonomy.ground.status",
    "ctl": "autonomy.ground.ctl",
    "view": "autonomy.ground.view",
    "router": "sitl_sim.launch.router",
}

#: short help shown before a module is imported
_SHORT_HELP: dict[str, str] = {
    "bench": "compare dmpc, dmpc-nopred, lawnmower and greedy in the fast simulation",
    "vehicle": "run one simulated MAVLink vehicle (ArduPilot SITL port layout)",
    "world": "run the world process: ground-truth targets and sensor observations",
    "agent": "run one UAV agent (companion computer) for one vehicle",
    "sitl": "launch a whole multi-process SITL swarm",
    "export": "write a run's area, tracks and confirmed targets as KML and GeoJSON",
    "status": "live table of a running swarm, read over Zenoh",
    "ctl": "swarm-wide commands to the vehicles: start, pause, resume, rtl, land",
    "view": "live web view of a running swarm",
    "router": "run a Zenoh router for one host of the swarm",
}


def _available() -> dict[str, str]:
    out = {}
    for name, mod in SUBCOMMANDS.items():
        if importlib.util.find_spec(mod) is not None:
            out[name] = mod
    return out


def build_parser(argv: Sequence[str]) -> tuple[argparse.ArgumentParser, dict[str, str]]:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="swarm-search: cooperative UAV search for moving targets (DMPC over a "
        "cognitive information map), MAVLink vehicles and Zenoh agents.",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    avail = _available()
    # Only the chosen subcommand's module is imported.
    chosen = next((a for a in argv if a in avail), None)
    for name, mod in avail.items():
        p = sub.add_parser(name, help=_SHORT_HELP.get(name, ""))
        if name == chosen:
            module = importlib.import_module(mod)
            p.description = getattr(module, "HELP", _SHORT_HELP.get(name, ""))
            module.add_arguments(p)
    return parser, avail


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, avail = build_parser(argv)
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    module = importlib.import_module(avail[args.command])
    try:
        return int(module.run(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
