"""The ``swarm`` subcommands of the simulator and its compositions (entry points).

``pyproject.toml`` registers each :class:`protocol.command.Subcommand` here in the group
``swarm_search.commands``; each imports its module only when it runs.
"""

from __future__ import annotations

from protocol.command import CommandModule, Subcommand


def _bench() -> CommandModule:
    from sitl_sim.bench import cli

    return cli


def _vehicle() -> CommandModule:
    from sitl_sim.vehicle import cli

    return cli


def _world() -> CommandModule:
    from sitl_sim.world import cli

    return cli


def _sitl() -> CommandModule:
    from sitl_sim.launch import cli

    return cli


def _export() -> CommandModule:
    from sitl_sim.export import cli

    return cli


def _router() -> CommandModule:
    from sitl_sim.launch import router

    return router


bench = Subcommand("compare dmpc, dmpc-nopred, lawnmower and greedy in the fast simulation",
                   _bench)
vehicle = Subcommand("run one simulated MAVLink vehicle (ArduPilot SITL port layout)", _vehicle)
world = Subcommand("run the world process: ground-truth targets and sensor observations",
                   _world)
sitl = Subcommand("launch a whole multi-process SITL swarm", _sitl)
export = Subcommand("write a run's area, tracks and confirmed targets as KML and GeoJSON",
                    _export)
router = Subcommand("run a Zenoh router for one host of the swarm", _router)
