"""Helpers every test shares: the repository root, free ports, ``swarm`` child processes,
a scripted ground station and a Zenoh hub that records what the swarm publishes.

Import them in a test module with ``from conftest import ...`` (pytest puts ``tests/`` on
``sys.path``). Every wait here is bounded; none is a bare sleep.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol.keys import KeySpace, Kind
from protocol.mavlink.gcs import GroundStation, GroundStationTimeout
from protocol.messages import AgentState, decode
from protocol.zenoh_cfg import free_tcp_port
from sitl_sim.ardupilot import ArduPilotBinaries, Frame, find_binaries
from sitl_sim.core_cache import build_core_cache
from sitl_sim.errors import ArduPilotNotFound
from sitl_sim.launch.ports import free_port_block

__all__ = [
    "REPO", "GroundStation", "GroundStationTimeout", "ZenohRecorder", "ardupilot_or_skip",
    "free_base_port", "needs", "start_vehicle", "swarm",
]

#: the repository root (the tests run the checkout's code, installed or not)
REPO = Path(__file__).resolve().parents[1]


#: the system tools some tests need, and the Debian package that has each
TOOL_PACKAGES = {"ip": "iproute2", "iptables": "iptables", "ping": "iputils-ping",
                 "openssl": "openssl", "chromium": "chromium"}


def needs(*tools: str, root: bool = False) -> pytest.MarkDecorator:
    """Skip a test, with a reason naming each missing tool and its Debian package (``.ci/run``
    installs them all), when a system tool it runs is not on ``PATH`` or it needs root."""
    missing = [t for t in tools if shutil.which(t) is None]
    why = [f"{t} (apt-get install {TOOL_PACKAGES.get(t, t)})" for t in missing]
    if root and os.geteuid() != 0:
        why.append("root")
    return pytest.mark.skipif(bool(why), reason="needs " + ", ".join(why))


def ardupilot_or_skip(frame: Frame | None = None) -> ArduPilotBinaries:
    """The real ArduPilot SITL binaries ``SWARM_ARDUPILOT_DIR`` names (``.ci/run`` sets it to
    ``../shared/ardupilot`` when that folder exists); the test is skipped, with a reason
    naming the setting, without them (or without ``frame``'s binary and parameter file)."""
    try:
        found = find_binaries()
    except ArduPilotNotFound as exc:
        pytest.skip(f"needs the ArduPilot SITL binaries: {exc}")
    if frame is not None and not found.has(frame):
        pytest.skip(f"SWARM_ARDUPILOT_DIR={found.directory} has no {frame} binary and "
                    "parameter file")
    return found


@pytest.fixture(scope="session", autouse=True)
def _compiled_loops() -> None:
    """The compiled loops built into their disk cache (or loaded) before the first test, as
    the launcher does before its children: in two processes at once, so a fresh clone
    compiles them in about half the time (then every test and child loads them)."""
    build_core_cache()


@pytest.fixture(scope="session")
def ardupilot() -> ArduPilotBinaries:
    """The real ArduPilot SITL binaries (:func:`ardupilot_or_skip`)."""
    return ardupilot_or_skip()


def free_base_port() -> int:
    """A TCP port ``P`` with ``P`` and ``P + 2`` free: one vehicle's SERIAL0 and SERIAL1."""
    return free_port_block(1)[0]


def swarm(*argv: str, **kw: Any) -> subprocess.Popen[str]:
    """``python -m autonomy.cli ARGV`` as a child process running this checkout's code
    (text mode, stdout piped)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "autonomy.cli", *argv], text=True,
                            stdout=subprocess.PIPE, env=env, cwd=REPO, **kw)


def start_vehicle(base: int, *extra: str, speedup: str = "50") -> subprocess.Popen[str]:
    """``swarm vehicle`` instance 0 on ``base`` / ``base + 2``, without a UDP GCS stream;
    returns once it printed its ready line (its ports are open)."""
    p = swarm("vehicle", "--instance", "0", "--base-port", str(base), "--speedup", speedup,
              "--no-gcs", *extra)
    assert p.stdout is not None
    line = p.stdout.readline()
    assert line and json.loads(line)["ready"], line
    return p


class ZenohRecorder:
    """A Zenoh session the processes under test connect to (it listens on a free loopback
    port), recording every message of ``mission``: a count per key kind and every
    ``AgentState`` in a queue."""

    def __init__(self, mission: str) -> None:
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        cfg = zenoh.Config()
        cfg.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/delay", "0")
        self.session = zenoh.open(cfg)
        self.keys = KeySpace(mission)
        self.states: queue.Queue[AgentState] = queue.Queue()
        self.kinds: dict[str, int] = {}
        self.sub = self.session.declare_subscriber(self.keys.everything(), self._on)

    def _on(self, sample: Any) -> None:
        try:
            pk = self.keys.parse(str(sample.key_expr))
            msg = decode(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - a recorder ignores what it cannot read
            return
        self.kinds[pk.kind.value] = self.kinds.get(pk.kind.value, 0) + 1
        if isinstance(msg, AgentState):
            self.states.put(msg)

    def wait_state(self, pred: Callable[[AgentState], bool], timeout: float) -> AgentState:
        """The next ``AgentState`` for which ``pred`` holds; AssertionError after ``timeout``."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError("timed out waiting for an agent state")
            try:
                st = self.states.get(timeout=left)
            except queue.Empty:
                continue
            if pred(st):
                return st

    def states_for(self, n: int, timeout: float) -> list[AgentState]:
        """The next ``n`` states (an agent publishes at 2 Hz wall: about n/2 s of its life)."""
        return [self.wait_state(lambda s: True, timeout) for _ in range(n)]

    def put(self, kind: Kind, uav: int, payload: bytes) -> None:
        self.session.put(self.keys.key(kind, uav), payload)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


class LineReader:
    """Lines of a subprocess's stdout, through a queue (wait with timeouts, no sleeps)."""

    def __init__(self, stream: Any) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.lines: list[str] = []
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream: Any) -> None:
        for line in stream:
            self.q.put(line.rstrip("\n"))

    def wait_for(self, needle: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        for line in self.lines:
            if needle in line:
                return line
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            self.lines.append(line)
            if needle in line:
                return line
        raise AssertionError(f"MAVProxy never printed {needle!r}; output:\n" +
                             "\n".join(self.lines[-40:]))

    def collect(self, quiet_s: float, max_s: float = 10.0) -> list[str]:
        """Every line so far, reading on until none came for ``quiet_s`` (at most
        ``max_s``: a chatty process is never quiet)."""
        deadline = time.monotonic() + max_s
        while time.monotonic() < deadline:
            try:
                self.lines.append(self.q.get(timeout=quiet_s))
            except queue.Empty:
                break
        return list(self.lines)


def mavproxy_cmd() -> list[str]:
    exe = shutil.which("mavproxy.py")
    assert exe, ("MAVProxy is not installed: pip install pyserial && "
                 "pip install --no-deps 'MAVProxy==1.8.75'")
    return [sys.executable, exe]
