"""Zenoh session set-up: a typed config (flags / TOML) turned into a ``zenoh.Config``.

:class:`ZenohConfig` is the component config (load it with ``protocol.config.load``);
:func:`build_config` turns it into a ``zenoh.Config`` and :func:`open_session` opens
a session, raising :class:`~protocol.errors.ZenohSetupError` on any failure.
:func:`add_zenoh_arguments` and :func:`zenoh_config_from_args` are the one definition of
the Zenoh flags every command shares.

Layering: an optional zenoh JSON5 file (``config_file``, zenoh's own format, passed
through untouched) is the base; every field below that is set (not None / not empty)
overrides it. Fields left at None keep the file's or zenoh's default.

Facts this relies on (``/work/shared/TOOLCHAIN-NOTES.md``, re-checked in the tests):

* the loopback of these machines has no multicast, so processes on one host must be
  wired with explicit endpoints: one ``listen`` s on ``tcp/127.0.0.1:P``, the others
  ``connect`` to it (:func:`loopback_endpoint`, :func:`free_tcp_port`);
* with explicit endpoints ``zenoh.open`` waits 0.5 s for scouting unless
  ``scouting/delay`` is 0 -- set automatically when endpoints are given;
* ``connect/exit_on_failure`` without ``connect/timeout_ms`` can block ``open`` for
  ever, so ``require_connect`` always sets both;
* ``transport/link/tx/lease`` (ms) bounds how long a frozen peer's liveliness token
  survives (10 s by default, about 1 s with 1000).

Close every session (``with open_session(cfg) as s:`` or ``s.close()``): a live
session with subscribers can hang the interpreter at exit.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from protocol.config import ConfigError, doc, load
from protocol.errors import ZenohSetupError

MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"[a-z][a-z0-9\-]*/\S+")


@dataclass(frozen=True)
class ZenohConfig:
    """How a process joins the swarm's Zenoh network."""

    mode: str | None = field(
        default=None,
        metadata=doc("zenoh session mode (None: zenoh's default, peer)", choices=(None, *MODES)),
    )
    listen: tuple[str, ...] = field(
        default=(), metadata=doc("endpoints to listen on, e.g. tcp/127.0.0.1:7447")
    )
    connect: tuple[str, ...] = field(
        default=(), metadata=doc("endpoints to connect to, e.g. tcp/10.0.0.1:7447")
    )
    multicast_scouting: bool | None = field(
        default=None,
        metadata=doc("discover peers by UDP multicast (None: zenoh's default, on)"),
    )
    config_file: str = field(
        default="", metadata=doc("zenoh JSON5 config file used as the base (empty: none)")
    )
    lease_ms: int | None = field(
        default=None,
        metadata=doc("link lease: a silent peer is dropped after this", "ms", lo=100, hi=600_000),
    )
    require_connect: bool = field(
        default=False,
        metadata=doc("fail to open unless the connect endpoints are reached in time"),
    )
    connect_timeout_ms: int = field(
        default=5000,
        metadata=doc("how long open may wait for connect endpoints", "ms", lo=1, hi=600_000),
    )

    def check(self) -> None:
        """Cross-field checks (called by ``protocol.config.load``)."""
        for ep in (*self.listen, *self.connect):
            if not isinstance(ep, str) or not _ENDPOINT.fullmatch(ep):
                raise ConfigError(f"zenoh endpoint {ep!r} is not of the form proto/address")
        if self.require_connect and not self.connect:
            raise ConfigError("require_connect needs at least one connect endpoint")
        if self.mode is not None and self.mode not in MODES:
            raise ConfigError(f"mode: {self.mode!r} is not one of {list(MODES)}")


def _insert(cfg: zenoh.Config, path: str, value: Any) -> None:
    try:
        cfg.insert_json5(path, json.dumps(value))
    except Exception as exc:  # zenoh raises ZError / ValueError for rejected values
        raise ZenohSetupError(f"zenoh rejected {path}={value!r}: {exc}") from None


def build_config(cfg: ZenohConfig) -> zenoh.Config:
    """Build the ``zenoh.Config`` for ``cfg`` (see the module docstring for layering)."""
    try:
        cfg.check()
    except ConfigError as exc:
        raise ZenohSetupError(str(exc)) from None
    if cfg.config_file:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise ZenohSetupError(f"zenoh config file {path} does not exist")
        try:
            zc = zenoh.Config.from_file(str(path))
        except Exception as exc:
            raise ZenohSetupError(f"zenoh config file {path}: {exc}") from None
    else:
        zc = zenoh.Config()
    if cfg.mode is not None:
        _insert(zc, "mode", cfg.mode)
    if cfg.listen:
        _insert(zc, "listen/endpoints", list(cfg.listen))
    if cfg.connect:
        _insert(zc, "connect/endpoints", list(cfg.connect))
    if cfg.listen or cfg.connect:
        # explicit endpoints: do not wait for scouting replies in open()
        _insert(zc, "scouting/delay", 0)
    if cfg.multicast_scouting is not None:
        _insert(zc, "scouting/multicast/enabled", cfg.multicast_scouting)
    if cfg.lease_ms is not None:
        _insert(zc, "transport/link/tx/lease", cfg.lease_ms)
    if cfg.require_connect:
        _insert(zc, "connect/timeout_ms", cfg.connect_timeout_ms)
        _insert(zc, "connect/exit_on_failure", True)
    return zc


def open_session(cfg: ZenohConfig | zenoh.Config) -> zenoh.Session:
    """Open a Zenoh session; raise :class:`ZenohSetupError` saying why if it fails."""
    zc = build_config(cfg) if isinstance(cfg, ZenohConfig) else cfg
    try:
        return zenoh.open(zc)
    except Exception as exc:
        raise ZenohSetupError(f"cannot open a zenoh session: {exc}") from None


def zenoh_version() -> str:
    """The installed eclipse-zenoh version, e.g. ``"1.10.2"``."""
    try:
        return importlib.metadata.version("eclipse-zenoh")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def loopback_endpoint(port: int, host: str = "127.0.0.1") -> str:
    """The TCP endpoint string ``tcp/<host>:<port>``."""
    if not 0 < int(port) < 65536:
        raise ZenohSetupError(f"port {port} is not in 1..65535")
    return f"tcp/{host}:{int(port)}"


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


# --- command-line flags (the same on every command that joins the swarm) --------------------

#: the mission namespace a command joins when ``--mission`` is not given
DEFAULT_MISSION = "default"


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the swarm's Zenoh flags: ``--mission``, ``--zenoh-mode``, ``--zenoh-listen``,
    ``--zenoh-connect``, ``--[no-]zenoh-multicast``, ``--zenoh-config``, ``--zenoh-lease-ms``."""
    g = parser.add_argument_group("zenoh (the swarm's network)")
    g.add_argument("--mission", default=DEFAULT_MISSION,
                   help="mission name: the Zenoh key namespace swarm/<mission> [%(default)s]")
    g.add_argument("--zenoh-mode", choices=MODES, default=None,
                   help="zenoh session mode [zenoh's default: peer]")
    g.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable)")
    g.add_argument("--zenoh-multicast", action=argparse.BooleanOptionalAction, default=None,
                   help="multicast scouting for peers [zenoh's default: on]")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="zenoh JSON5 config file used as the base (the flags override it)")
    g.add_argument("--zenoh-lease-ms", type=int, default=None,
                   help="link lease: a silent peer is dropped after this many ms")


def zenoh_config_from_args(args: argparse.Namespace) -> ZenohConfig:
    """The :class:`ZenohConfig` of :func:`add_zenoh_arguments`' flags (unset flags keep the
    file's or zenoh's defaults). Raises :class:`~protocol.errors.ConfigError` naming the
    field of a bad value."""
    flags = {
        "mode": args.zenoh_mode,
        "listen": tuple(args.zenoh_listen) or None,
        "connect": tuple(args.zenoh_connect) or None,
        "multicast_scouting": args.zenoh_multicast,
        "config_file": args.zenoh_config or None,
        "lease_ms": args.zenoh_lease_ms,
    }
    return load(ZenohConfig, None, {k: v for k, v in flags.items() if v is not None})
