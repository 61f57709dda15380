"""``swarm router``: a Zenoh router, for a host of the swarm (or a namespace of ``--hosts``).

A session in router mode on the ``--zenoh-*`` flags (listen for the host's processes,
connect to the other routers) that serves until SIGTERM / SIGINT. The router mesh is Zenoh's
own: this process adds nothing to what it carries. It prints ``{"ready": true, ...}`` once
open. Exit codes: 0 ok, 1 the session could not be opened, 2 bad configuration.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
from dataclasses import replace
from typing import Any

from protocol.config import ConfigError
from protocol.errors import ProtocolError
from protocol.zenoh_cfg import add_zenoh_arguments, open_session, zenoh_config_from_args

HELP = "run a Zenoh router for one host of the swarm (until SIGTERM)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace) -> int:
    try:
        zcfg = zenoh_config_from_args(args)
    except (ConfigError, ProtocolError) as exc:
        print(f"swarm router: bad configuration: {exc}", flush=True)
        return 2
    if zcfg.mode not in (None, "router"):
        print(f"swarm router: --zenoh-mode {zcfg.mode}: a router runs in router mode",
              flush=True)
        return 2
    stop = threading.Event()

    def _stop(_sig: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        session = open_session(replace(zcfg, mode="router"))
    except ProtocolError as exc:
        print(f"swarm router: {exc}", flush=True)
        return 1
    try:
        print(json.dumps({"ready": True, "listen": list(zcfg.listen),
                          "connect": list(zcfg.connect)}), flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0
