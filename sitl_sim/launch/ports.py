"""The swarm's TCP ports: ArduPilot SITL's per-instance layout, free-port checks and waits.

Vehicle ``I`` serves ground stations on ``base + 10 I`` and its agent on ``base + 10 I + 2``
(:func:`uav_ports`). :func:`check_ports_free` fails with
:class:`~sitl_sim.errors.PortInUseError` naming the port and its user before anything is
started.
"""

from __future__ import annotations

import errno
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sitl_sim.errors import PortInUseError, SitlError

# ----------------------------------------------------------------------------- ports


def port_free(port: int, host: str = "127.0.0.1", *, udp: bool = False) -> bool:
    """True if ``port`` can be bound on ``host`` right now (TCP, or UDP with ``udp``)."""
    kind = socket.SOCK_DGRAM if udp else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        if not udp:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, int(port)))
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                return False
            raise
    return True


def free_port_block(n_uavs: int) -> tuple[int, int]:
    """A base port whose whole SITL block (``base+10I`` and ``base+10I+2``) is free right now,
    and a free Zenoh port outside it. For tests and benchmarks running beside other swarms."""
    for _ in range(200):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        block = {base + 10 * i + k for i in range(n_uavs) for k in (0, 2)}
        if max(block) > 65000 or not all(port_free(p) for p in block):
            continue
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            zport = s.getsockname()[1]
        if zport not in block:
            return base, zport
    raise SitlError("no free port block")


def check_ports_free(ports: Mapping[str, int], host: str = "127.0.0.1") -> None:
    """Raise :class:`PortInUseError` listing every TCP port of ``ports`` (what -> port)
    that is taken, with a hint to move them."""
    bad = []
    for what, port in ports.items():
        if not 1 <= int(port) <= 65535:
            raise PortInUseError(f"{what}: port {port} is out of range 1..65535")
        if not port_free(int(port), host):
            bad.append(f"{what} (tcp {host}:{port})")
    dup = _duplicates(ports)
    if dup:
        raise PortInUseError(f"ports assigned twice: {dup}")
    if bad:
        raise PortInUseError(
            "port(s) already in use: " + ", ".join(bad)
            + "; another swarm or SITL may be running -- stop it or move the ports with "
            "--base-port / --zenoh-port"
        )


def _duplicates(ports: Mapping[str, int]) -> dict[int, list[str]]:
    by: dict[int, list[str]] = {}
    for what, port in ports.items():
        by.setdefault(int(port), []).append(what)
    return {p: w for p, w in by.items() if len(w) > 1}


def wait_tcp_listening(
    port: int,
    host: str = "127.0.0.1",
    *,
    timeout_s: float = 10.0,
    alive: Any = None,
) -> bool:
    """Poll until something accepts on ``host:port`` (True) or ``timeout_s`` passes.

    ``alive``: optional callable; when it returns False the wait gives up early.
    The probe connection is closed straight away (a served TCP client may come and go).
    """
    deadline = time.monotonic() + timeout_s
    delay = 0.02
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return True
        except OSError:
            pass
        if alive is not None and not alive():
            return False
        if time.monotonic() >= deadline:
            return False
        threading.Event().wait(delay)
        delay = min(delay * 1.5, 0.2)


@dataclass(frozen=True)
class UavPorts:
    """Where UAV ``uav``'s vehicle serves MAVLink (ArduPilot SITL layout)."""

    uav: int
    gcs_tcp: int  # SERIAL0: ground stations, MAVSDK preflight
    companion_tcp: int  # SERIAL1: the agent
    host: str = "127.0.0.1"  # where the launcher reaches the GCS port (--hosts: the host's)

    @property
    def sysid(self) -> int:
        return self.uav + 1


def uav_ports(base_port: int, n_uavs: int) -> list[UavPorts]:
    """Ports of each vehicle: GCS on ``base + 10 I``, companion on ``base + 10 I + 2``."""
    return [UavPorts(i, base_port + 10 * i, base_port + 10 * i + 2) for i in range(n_uavs)]
