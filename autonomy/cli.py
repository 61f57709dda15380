"""The ``swarm`` command: one entry point, the subcommands every installed package registers.

Subcommands are entry points of the group ``swarm_search.commands``
(:data:`protocol.command.ENTRY_POINT_GROUP`), read with :mod:`importlib.metadata`: this
dispatcher names no implementing module. Each entry point is a
:class:`protocol.command.Subcommand`; only the chosen one's implementation is imported
(``swarm vehicle`` does not pay for matplotlib, ``swarm bench`` not for zenoh). A broken
registration (an entry point that fails to load, or is not a Subcommand) is listed as
unavailable with the reason, never a crash of the other subcommands.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

from protocol.command import ENTRY_POINT_GROUP, Subcommand


def subcommands() -> dict[str, Subcommand | str]:
    """Every registered subcommand by name: its :class:`Subcommand`, or why it cannot be
    loaded."""
    out: dict[str, Subcommand | str] = {}
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        try:
            obj = ep.load()
        except Exception as exc:  # noqa: BLE001 - a broken plug-in must not break the rest
            out[ep.name] = f"cannot load {ep.value}: {type(exc).__name__}: {exc}"
            continue
        out[ep.name] = (obj if isinstance(obj, Subcommand)
                        else f"{ep.value} is not a protocol.command.Subcommand")
    return out


def build_parser(argv: Sequence[str]) -> tuple[argparse.ArgumentParser,
                                               dict[str, Subcommand | str]]:
    """The parser with every subcommand; only the one named in ``argv`` gets its flags."""
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="swarm-search: cooperative UAV search for moving targets (DMPC over a "
        "cognitive information map), MAVLink vehicles and Zenoh agents.",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands = subcommands()
    chosen = next((a for a in argv if a in commands), None)
    for name, cmd in commands.items():
        if isinstance(cmd, str):
            sub.add_parser(name, help=f"(unavailable: {cmd})")
            continue
        p = sub.add_parser(name, help=cmd.help)
        if name == chosen:
            module = cmd.load()
            p.description = module.HELP
            module.add_arguments(p)
    return parser, commands


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, commands = build_parser(argv)
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    cmd = commands[args.command]
    if isinstance(cmd, str):
        print(f"swarm {args.command}: {cmd}", file=sys.stderr)
        return 2
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    try:
        return int(cmd.load().run(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
