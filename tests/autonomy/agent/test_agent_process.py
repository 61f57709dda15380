"""``swarm agent`` as a real process: a real ``swarm vehicle``, real MAVLink, real Zenoh.

One scenario, run in steps (module fixture), on the ``small`` scenario at speedup 50:

1. a pymavlink ground station arms the vehicle, sets GUIDED and takes off; the agent
   (which waited) starts sending setpoints and publishes plans, CIM deltas and state;
2. the GCS switches to LOITER: the agent's setpoints stop; GUIDED resumes them;
3. malformed Zenoh messages are counted in ``rejected`` and the agent lives on;
4. the vehicle is killed and restarted on the same ports: the agent reconnects, sends
   nothing while the new vehicle is disarmed, and resumes once it is armed + GUIDED;
5. SIGTERM: the agent exits 0 and writes ``agent0.json`` and ``agent0_cim.npz``.

Waits are bounded waits on queues/conditions, never bare sleeps.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
import zenoh

from protocol import mavlink as pm
from protocol.keys import KeySpace, Kind
from protocol.mavlink import mavlink2
from protocol.messages import AgentState, AgentStatus, CimDelta, decode, encode
from protocol.zenoh_cfg import free_tcp_port

pytestmark = pytest.mark.timeout(120)

MISSION = "agenttest"
SPEEDUP = "50"
ROOT = Path(__file__).resolve().parents[3]


def _free_base_port() -> int:
    import socket

    for _ in range(50):
        base = free_tcp_port()
        if base + 2 > 65535:
            continue
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", base + 2))
        except OSError:
            continue
        return base
    raise RuntimeError("no free port pair")


def _swarm(*argv: str, **kw: Any) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "autonomy.cli", *argv], text=True,
                            stdout=subprocess.PIPE, env=env, cwd=ROOT, **kw)


def _start_vehicle(base: int, *extra: str) -> subprocess.Popen[str]:
    p = _swarm("vehicle", "--instance", "0", "--base-port", str(base), "--speedup", SPEEDUP,
               "--no-gcs", "--vehicle-set", "fence_radius_m=80000", *extra)  # small is 40 x 40 km
    assert p.stdout is not None
    line = p.stdout.readline()  # the vehicle prints its ready line once its ports are open
    assert json.loads(line)["ready"], line
    return p


def _start_agent(base: int, bus: Bus, out: Path, log: IO[str], *extra: str
                 ) -> subprocess.Popen[str]:
    """``swarm agent`` for vehicle 0 on the ``small`` scenario, on the test's Zenoh hub."""
    p = _swarm(
        "-v", "agent", "--instance", "0", "--mavlink", f"tcp:127.0.0.1:{base + 2}",
        "--scenario", "small", "--clock", "local", "--out", str(out), "--mission", MISSION,
        "--zenoh-connect", f"tcp/127.0.0.1:{bus.port}", "--no-zenoh-multicast", *extra,
        stderr=log,
    )
    assert p.stdout is not None
    assert json.loads(p.stdout.readline())["ready"]
    return p


class Gcs:
    """A minimal pymavlink ground station on the vehicle's SERIAL0 port."""

    def __init__(self, url: str, kind: str = "plane") -> None:
        self.kind = kind
        self.conn = pm.MavConnection(url, pm.MavLink(255, 190, name="gcs"))
        self.hb: Any = None
        self.acks: list[tuple[int, int]] = []

    def pump(self, timeout: float = 0.05) -> None:
        for msg in self.conn.recv(timeout):
            t = msg.get_type()
            if t == "HEARTBEAT" and msg.get_srcComponent() == pm.AUTOPILOT_COMPONENT:
                self.hb = msg
            elif t == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result))

    def wait(self, pred: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.05)
            if pred():
                return True
        return False

    def command(self, cmd: int, *params: float, timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.acks.clear()
            self.conn.send(pm.command_long(1, 1, cmd, *params))
            if self.wait(lambda: any(c == cmd for c, _ in self.acks), 0.5):
                if [r for c, r in self.acks if c == cmd][-1] == mavlink2.MAV_RESULT_ACCEPTED:
                    return True
        return False

    def mode(self, name: str) -> bool:
        return self.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, pm.mode_number(name, self.kind))

    def launch(self) -> None:
        assert self.wait(lambda: self.hb is not None, 10), "no vehicle heartbeat"
        assert self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1), "arming failed"
        assert self.mode("GUIDED")
        assert self.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 100)

    def close(self) -> None:
        self.conn.close()


class Bus:
    """The test's Zenoh session: the hub the agent connects to, and a recorder."""

    def __init__(self) -> None:
        self.port = free_tcp_port()
        cfg = zenoh.Config()
        cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/delay", "0")
        self.session = zenoh.open(cfg)
        self.keys = KeySpace(MISSION)
        self.states: queue.Queue[AgentState] = queue.Queue()
        self.kinds: dict[str, int] = {}
        self.sub = self.session.declare_subscriber(self.keys.everything(), self._on)

    def _on(self, sample: Any) -> None:
        try:
            pk = self.keys.parse(str(sample.key_expr))
            msg = decode(sample.payload.to_bytes())
        except Exception:
            return
        self.kinds[pk.kind.value] = self.kinds.get(pk.kind.value, 0) + 1
        if isinstance(msg, AgentState):
            self.states.put(msg)

    def wait_state(self, pred: Callable[[AgentState], bool], timeout: float) -> AgentState:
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
        """The next ``n`` states (2 Hz wall), i.e. about n/2 s of the agent's life."""
        return [self.wait_state(lambda s: True, timeout) for _ in range(n)]

    def put(self, kind: Kind, uav: int, payload: bytes) -> None:
        self.session.put(self.keys.key(kind, uav), payload)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    out = tmp_path_factory.mktemp("agent")
    base = _free_base_port()
    bus = Bus()
    vehicle = _start_vehicle(base)
    log = open(out / "agent.log", "w")  # noqa: SIM115
    agent = _start_agent(base, bus, out, log, "--agent-set", "acceptance_radius_m=300")
    gcs = Gcs(f"tcp:127.0.0.1:{base}")
    rig = {"bus": bus, "vehicle": vehicle, "agent": agent, "gcs": gcs, "base": base,
           "out": out}
    try:
        yield rig
    finally:
        for p in (rig["agent"], rig["vehicle"]):
            if p.poll() is None:
                p.kill()
            p.wait(10)
        rig["gcs"].close()
        bus.close()
        log.close()


def test_waits_then_searches_in_guided(rig: dict[str, Any]) -> None:
    bus, gcs = rig["bus"], rig["gcs"]
    st = bus.wait_state(lambda s: s.status == AgentStatus.WAITING, 15)
    assert st.setpoints_sent == 0  # linked, but not armed + GUIDED: no commands
    gcs.launch()
    bus.wait_state(lambda s: s.status == AgentStatus.SEARCHING and s.setpoints_sent > 0, 15)
    # it flies to its entry cell, then decides cell after cell
    st = bus.wait_state(lambda s: s.decisions >= 3, 30)
    assert st.guided and st.armed
    assert bus.kinds.get("plan", 0) >= 3 and bus.kinds.get("state", 0) > 0


def test_mode_switch_pauses_and_guided_resumes(rig: dict[str, Any]) -> None:
    bus, gcs = rig["bus"], rig["gcs"]
    assert gcs.mode("LOITER")
    paused = bus.wait_state(lambda s: s.status == AgentStatus.PAUSED, 10)
    later = bus.states_for(4, 10)  # ~2 s wall = ~100 s sim: many re-send periods
    assert all(s.setpoints_sent == paused.setpoints_sent for s in later)
    assert all(s.status == AgentStatus.PAUSED for s in later)
    assert gcs.mode("GUIDED")
    bus.wait_state(lambda s: s.status == AgentStatus.SEARCHING
                   and s.setpoints_sent > paused.setpoints_sent, 10)
    d0 = paused.decisions
    bus.wait_state(lambda s: s.decisions > d0, 30)


def test_malformed_zenoh_messages_are_counted_and_survived(rig: dict[str, Any]) -> None:
    bus = rig["bus"]
    before = bus.wait_state(lambda s: True, 10)
    bus.put(Kind.OBS, 1, b"not a swarm message")
    bus.put(Kind.OBS, 1, encode(CimDelta(  # valid bytes, but a cell outside the 40x40 area
        uav=1, step=1, sim_time_us=0, obs_steps=np.array([1]), cells=np.array([[45, 2]]),
        detected=np.array([True]))))
    bus.put(Kind.OBS, 1, encode(CimDelta(  # UAV 1 claiming UAV 1's key with UAV 0's id
        uav=0, step=1, sim_time_us=0, obs_steps=np.array([1]), cells=np.array([[3, 2]]),
        detected=np.array([True]))))
    st = bus.wait_state(lambda s: s.msgs_rejected >= before.msgs_rejected + 3, 10)
    assert rig["agent"].poll() is None
    d = st.decisions
    bus.wait_state(lambda s: s.decisions > d, 30)  # still deciding


def test_vehicle_restart_reconnects_without_stale_commands(rig: dict[str, Any]) -> None:
    bus = rig["bus"]
    rig["vehicle"].send_signal(signal.SIGKILL)
    rig["vehicle"].wait(10)
    rig["gcs"].close()
    lost = bus.wait_state(lambda s: s.status == AgentStatus.NO_LINK, 15)
    rig["vehicle"] = _start_vehicle(rig["base"])
    waiting = bus.wait_state(lambda s: s.status == AgentStatus.WAITING, 15)
    assert waiting.setpoints_sent == lost.setpoints_sent  # nothing sent to a disarmed vehicle
    later = bus.states_for(3, 10)
    assert all(s.setpoints_sent == lost.setpoints_sent for s in later)
    assert rig["agent"].poll() is None
    rig["gcs"] = Gcs(f"tcp:127.0.0.1:{rig['base']}")
    rig["gcs"].launch()
    bus.wait_state(lambda s: s.status == AgentStatus.SEARCHING
                   and s.setpoints_sent > lost.setpoints_sent, 15)
    d = lost.decisions
    bus.wait_state(lambda s: s.decisions > d, 40)


def test_sigterm_writes_results(rig: dict[str, Any]) -> None:
    agent = rig["agent"]
    agent.send_signal(signal.SIGTERM)
    out_text, _ = agent.communicate(timeout=20)
    assert agent.returncode == 0
    assert json.loads(out_text.strip().splitlines()[-1])["stopped"]
    rep = json.loads((rig["out"] / "agent0.json").read_text())
    assert rep["decisions"] >= 3 and rep["setpoints"] > 0
    assert rep["messages_rejected"] >= 3
    assert rep["counters"]["connects"] >= 2 and rep["counters"]["link_losses"] >= 1
    # leg pacing: the speed is commanded on each link (again after the reconnect) and taken
    assert rep["counters"]["speed_commands"] >= 2
    assert rep["counters"].get("speed_refused", 0) == 0
    # it turned off the 7 streams it does not read, on each link
    assert rep["counters"]["streams_quieted"] >= 2 * 7
    assert rep["decision_to_setpoint_ms"]["n"] == len(rep["decision_to_setpoint_ms"]["samples"])
    with np.load(rig["out"] / "agent0_cim.npz") as z:
        assert z["p"].shape[1:] == (40, 40) and z["p"].shape[0] == z["steps"].shape[0] >= 1


def test_copter_refuses_a_paced_diagonal_and_the_agent_says_so(tmp_path: Path) -> None:
    """Leg pacing against a vehicle that refuses the speed: a copter's WPNAV_SPEED tops out
    at 50 m/s, so the 56.6 m/s of a diagonal leg on 1 km cells is DENIED; the agent counts
    it (``speed_refused``), warns once, and keeps searching at the vehicle's own speed."""
    base = _free_base_port()
    bus = Bus()
    vehicle = _start_vehicle(base, "--frame", "copter")
    log = open(tmp_path / "agent.log", "w")  # noqa: SIM115
    gcs = Gcs(f"tcp:127.0.0.1:{base}", kind="copter")
    procs = [vehicle]
    try:
        agent = _start_agent(base, bus, tmp_path, log)
        procs.append(agent)
        bus.wait_state(lambda s: s.status == AgentStatus.WAITING, 15)
        gcs.launch()
        # a 45-degree turn from the entry heading (north) makes the next leg diagonal
        diag = bus.wait_state(lambda s: s.heading % 2 == 1, 60)
        bus.wait_state(lambda s: s.decisions > diag.decisions, 30)  # it flew that leg
        agent.send_signal(signal.SIGTERM)
        agent.communicate(timeout=20)
        assert agent.returncode == 0
        rep = json.loads((tmp_path / "agent0.json").read_text())
        assert rep["counters"]["speed_refused"] >= 1
        assert rep["counters"]["speed_commands"] > rep["counters"]["speed_refused"]  # 40 m/s ok
        log.flush()
        said = (tmp_path / "agent.log").read_text()
        assert said.count("paced speed refused") == 1, said[-2000:]  # said once, not per leg
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(10)
        gcs.close()
        bus.close()
        log.close()
