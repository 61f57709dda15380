"""The ``swarm`` subcommands of the agent and the ground tools (entry points).

``pyproject.toml`` registers each :class:`protocol.command.Subcommand` here in the group
``swarm_search.commands``; each imports its module only when it runs.
"""

from __future__ import annotations

from protocol.command import CommandModule, Subcommand


def _agent() -> CommandModule:
    from autonomy.agent import cli

    return cli


def _status() -> CommandModule:
    from autonomy.ground import status

    return status


def _ctl() -> CommandModule:
    from autonomy.ground import ctl

    return ctl


def _view() -> CommandModule:
    from autonomy.ground import view

    return view


agent = Subcommand("run one UAV agent (companion computer) for one vehicle", _agent)
status = Subcommand("live table of a running swarm, read over Zenoh", _status)
ctl = Subcommand("swarm-wide commands to the vehicles: start, pause, resume, rtl, land", _ctl)
view = Subcommand("live web view of a running swarm", _view)
