"""What a ``swarm`` subcommand is: :class:`Subcommand`, found by entry points.

Every package registers its own subcommands in the entry-point group
:data:`ENTRY_POINT_GROUP` (``[project.entry-points."swarm_search.commands"]`` in its
``pyproject.toml``): the entry point's name is the subcommand's, its object a
:class:`Subcommand` (a one-line help and a function that imports the implementing module
only when the subcommand runs, so ``swarm vehicle`` does not pay for matplotlib). A third
party adds a subcommand the same way. The module it loads is a :class:`CommandModule`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

#: the entry-point group the ``swarm`` dispatcher reads
ENTRY_POINT_GROUP = "swarm_search.commands"


class CommandModule(Protocol):
    """A subcommand's implementation: its help, its flags and its run (the exit code)."""

    HELP: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> int: ...


@dataclass(frozen=True)
class Subcommand:
    """One ``swarm`` subcommand: ``help`` for ``swarm --help``, ``load`` imports its
    implementation."""

    help: str
    load: Callable[[], CommandModule]
