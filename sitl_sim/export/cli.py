"""``swarm export DIR``: write DIR/swarm.kml and DIR/swarm.geojson of a ``swarm sitl`` run.

The search area (with its no-fly zones), each UAV's flown track and the swarm's confirmed
targets; QGroundControl (Plan view: import KML) and Google Earth open the KML.
Exit codes: 0 written, 2 not a run directory.
"""

from __future__ import annotations

import argparse

from protocol.errors import ConfigError
from sitl_sim.export.files import export_run

HELP = "write a run's search area, UAV tracks and confirmed targets as KML and GeoJSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", help="a swarm sitl output directory")
    parser.add_argument("--out", default=None, help="write the files here [DIR]")


def run(args: argparse.Namespace) -> int:
    try:
        kml, gj = export_run(args.run_dir, args.out)
    except ConfigError as exc:
        print(f"swarm export: {exc}")
        return 2
    print(f"wrote {kml} and {gj}")
    return 0
