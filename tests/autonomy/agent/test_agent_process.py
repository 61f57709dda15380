"""``swarm agent`` as a real process: a real ``swarm vehicle``, real MAVLink, real Zenoh.

Each test gets a rig -- vehicle, agent, ground station and Zenoh hub, on the ``small``
scenario at speedup 50 -- in the state it starts from: ``new_rig`` a fresh one (the agent
linked and waiting), ``searching`` one whose agent commands its vehicle. A rig that is
still searching after its test serves the next ``searching`` test (:class:`RigPool`: that
saves start-ups, nothing else), so every test holds alone and in any order:

* waiting, then searching once a ground station arms, sets GUIDED and takes off;
* a switch to LOITER pauses the setpoints, GUIDED resumes them;
* malformed Zenoh messages are counted in ``rejected`` and the agent lives on;
* the vehicle is killed and restarted on the same ports: the agent reconnects, sends
  nothing while the new vehicle is disarmed, resumes once it is armed + GUIDED, and its
  report counts both links;
* SIGTERM: the agent exits 0 and writes ``agent0.json`` and ``agent0_cim.npz``;
* a vehicle whose speed limit cannot fly the paced legs fails the agent's preflight, which
  names the parameter; the ground station on SERIAL0 hears it (the vehicle routes it).

Waits are bounded waits on queues/conditions, never bare sleeps.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import runpy
import signal
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from conftest import (
    REPO,
    GroundStation,
    LineReader,
    ZenohRecorder,
    free_base_port,
    mavproxy_cmd,
    start_vehicle,
    swarm,
)

from protocol import mavlink as pm
from protocol.keys import Kind
from protocol.mavlink import mavlink2
from protocol.messages import AgentState, AgentStatus, CimDelta, encode
from protocol.mission import load_scenario

pytestmark = [pytest.mark.timeout(120), pytest.mark.slow]

MISSION = "agenttest"
#: the vehicle's flags besides its ports (the small scenario is 40 x 40 km)
VEHICLE_FLAGS = ("--vehicle-set", "fence_radius_m=80000")
#: a plane that can fly the paced legs (56.6 m/s diagonals), as swarm sitl sets it up
PLANE_FLAGS = ("--vehicle-set", "airspeed_max_mps=60")
#: the plane tests' agent flags
PLANE_AGENT_FLAGS = ("--agent-set", "acceptance_radius_m=300")


@dataclass
class Rig:
    """One vehicle, its agent, a ground station on the vehicle's SERIAL0 and the hub."""

    base: int
    hub: ZenohRecorder
    out: Path
    log: IO[str]
    kind: str
    vehicle_flags: tuple[str, ...]
    reusable: bool = False  # a standard plane rig: it may serve the next test
    vehicle: subprocess.Popen[str] | None = None
    agent: subprocess.Popen[str] | None = None
    gcs: GroundStation | None = None
    procs: list[subprocess.Popen[str]] = field(default_factory=list)

    def start_vehicle(self) -> None:
        self.vehicle = start_vehicle(self.base, *self.vehicle_flags)
        self.procs.append(self.vehicle)
        self.gcs = GroundStation(f"tcp:127.0.0.1:{self.base}", kind=self.kind)

    def kill_vehicle(self) -> None:
        assert self.vehicle is not None and self.gcs is not None
        self.vehicle.send_signal(signal.SIGKILL)
        self.vehicle.wait(10)
        self.gcs.close()
        self.gcs = None

    def launch(self) -> None:
        """Arm, GUIDED, take off; returns once the agent commands the vehicle."""
        assert self.gcs is not None
        self.gcs.launch()
        self.hub.wait_state(lambda s: s.status == AgentStatus.SEARCHING
                            and s.setpoints_sent > 0, 15)

    def decisions_past(self, n: int, timeout_s: float = 30) -> AgentState:
        return self.hub.wait_state(lambda s: s.decisions > n, timeout_s)

    def stop_agent(self) -> dict[str, Any]:
        """SIGTERM: the agent exits 0 with its stopped line; its ``agent0.json``."""
        assert self.agent is not None
        self.agent.send_signal(signal.SIGTERM)
        out_text, _ = self.agent.communicate(timeout=20)
        assert self.agent.returncode == 0
        assert json.loads(out_text.strip().splitlines()[-1])["stopped"]
        return json.loads((self.out / "agent0.json").read_text())

    def said(self) -> str:
        """What the agent logged so far."""
        self.log.flush()
        return (self.out / "agent.log").read_text()

    def latest_state(self, timeout_s: float = 5) -> AgentState:
        """The next state published from now on (older ones are dropped)."""
        with contextlib.suppress(queue.Empty):
            while True:
                self.hub.states.get_nowait()
        return self.hub.wait_state(lambda s: True, timeout_s)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.wait(10)
        if self.gcs is not None:
            self.gcs.close()
            self.gcs = None
        self.hub.close()
        self.log.close()


def _healthy(r: Rig) -> bool:
    """Agent and vehicle alive, the agent commanding it (what a searching test needs)."""
    if r.agent is None or r.agent.poll() is not None or r.vehicle is None or \
            r.vehicle.poll() is not None or r.gcs is None:
        return False
    try:
        st = r.latest_state()
    except AssertionError:
        return False
    return st.status == AgentStatus.SEARCHING


class RigPool:
    """Makes rigs, and keeps one healthy searching plane rig for the next test that needs
    one (a test that leaves its rig stopped or out of GUIDED makes the next one build
    anew). Each test gets what it needs in any order; the pool only saves start-ups."""

    def __init__(self, tmp: pytest.TempPathFactory) -> None:
        self.tmp = tmp
        self.spare: Rig | None = None

    def new(self, *agent_flags: str, frame: str | None = None) -> Rig:
        """A vehicle (``--frame frame``) and its agent, up; the agent is linked (WAITING)
        and has sent nothing when it returns."""
        out = self.tmp.mktemp("agent")
        frame_flags = ("--frame", frame) if frame else ()
        r = Rig(base=free_base_port(), hub=ZenohRecorder(MISSION), out=out,
                log=open(out / "agent.log", "w"),  # noqa: SIM115
                kind=frame or "plane",
                vehicle_flags=(*VEHICLE_FLAGS, *(frame_flags or PLANE_FLAGS)),
                reusable=agent_flags == PLANE_AGENT_FLAGS and frame is None)
        try:
            # the agent first: its start-up (imports, planner tables) overlaps the
            # vehicle's, and it retries the link until the vehicle listens
            r.agent = swarm(
                "-v", "agent", "--instance", "0", "--mavlink", f"tcp:127.0.0.1:{r.base + 2}",
                "--scenario", "small", "--clock", "local", "--out", str(out),
                "--mission", MISSION, "--zenoh-connect", r.hub.endpoint,
                "--no-zenoh-multicast", *agent_flags, stderr=r.log)
            r.procs.append(r.agent)
            r.start_vehicle()
            assert r.agent.stdout is not None
            line = r.agent.stdout.readline()
            assert line and json.loads(line)["ready"], r.said()[-2000:]
            st = r.hub.wait_state(lambda s: s.status == AgentStatus.WAITING, 15)
            assert st.setpoints_sent == 0  # linked, but not armed + GUIDED: no commands
        except BaseException:
            r.close()
            raise
        return r

    def searching(self) -> Rig:
        """A plane rig whose agent commands its vehicle: the spare if healthy, else new."""
        r, self.spare = self.spare, None
        if r is not None and _healthy(r):
            return r
        if r is not None:
            r.close()
        r = self.new(*PLANE_AGENT_FLAGS)
        r.launch()
        return r

    def settle(self, r: Rig) -> None:
        """After a test: keep ``r`` as the spare if it can serve another, else stop it."""
        if r.reusable and self.spare is None and _healthy(r):
            self.spare = r
        else:
            r.close()

    def close(self) -> None:
        if self.spare is not None:
            self.spare.close()
            self.spare = None


@pytest.fixture(scope="module")
def pool(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RigPool]:
    p = RigPool(tmp_path_factory)
    try:
        yield p
    finally:
        p.close()


@pytest.fixture
def new_rig(pool: RigPool) -> Iterator[Callable[..., Rig]]:
    """``new_rig(*agent_flags, frame=None)``: a rig of its own, linked and waiting."""
    made: list[Rig] = []

    def make(*agent_flags: str, frame: str | None = None) -> Rig:
        made.append(pool.new(*agent_flags, frame=frame))
        return made[-1]

    yield make
    for r in made:
        pool.settle(r)


@pytest.fixture
def searching(pool: RigPool) -> Iterator[Rig]:
    """A plane rig whose agent is searching (armed, GUIDED, setpoints sent)."""
    r = pool.searching()
    yield r
    pool.settle(r)


def test_waits_then_searches_in_guided(new_rig: Callable[..., Rig]) -> None:
    r = new_rig(*PLANE_AGENT_FLAGS)  # linked and waiting, nothing sent yet
    r.launch()
    # it flies to its entry cell, then decides cell after cell
    st = r.hub.wait_state(lambda s: s.decisions >= 3, 30)
    assert st.guided and st.armed
    assert r.hub.kinds.get("plan", 0) >= 3 and r.hub.kinds.get("state", 0) > 0


def test_mode_switch_pauses_and_guided_resumes_and_mavproxy_hears_it(
        searching: Rig, tmp_path: Path) -> None:
    """A ground station switches to LOITER and back: the agent pauses and resumes, and
    MAVProxy on the vehicle's SERIAL0 prints the agent's STATUSTEXT for both (the vehicle
    routes the companion's messages, as ArduPilot does; ``--target-component 0`` makes
    MAVProxy print every component's texts, not only the autopilot's)."""
    r = searching
    mp = subprocess.Popen(
        [*mavproxy_cmd(), f"--master=tcp:127.0.0.1:{r.base}", "--non-interactive",
         f"--state-basedir={tmp_path}", "--target-system=1", "--target-component=0"],
        cwd=tmp_path, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "MAVLINK20": "1"})
    try:
        out = LineReader(mp.stdout)
        out.wait_for("Detected vehicle 1:1", 20)
        _pause_and_resume(r)
        assert "agent0: paused, not commanding (mode LOITER)" in out.wait_for(
            "agent0: paused", 10)
        assert "agent0: searching (armed, GUIDED)" in out.wait_for("agent0: searching", 10)
    finally:
        mp.kill()
        mp.wait(10)


def _pause_and_resume(r: Rig) -> None:
    assert r.gcs is not None and r.gcs.mode("LOITER")
    paused = r.hub.wait_state(lambda s: s.status == AgentStatus.PAUSED, 10)
    later = r.hub.states_for(4, 10)  # ~2 s wall = ~100 s sim: many re-send periods
    assert all(s.setpoints_sent == paused.setpoints_sent for s in later)
    assert all(s.status == AgentStatus.PAUSED for s in later)
    assert r.gcs.mode("GUIDED")
    r.hub.wait_state(lambda s: s.status == AgentStatus.SEARCHING
                     and s.setpoints_sent > paused.setpoints_sent, 10)
    r.decisions_past(paused.decisions)


def _put_malformed(hub: ZenohRecorder) -> None:
    """Three bad messages on UAV 1's obs key, each rejected for another reason."""
    hub.put(Kind.OBS, 1, b"not a swarm message")
    hub.put(Kind.OBS, 1, encode(CimDelta(  # valid bytes, but a cell outside the 40x40 area
        uav=1, step=1, sim_time_us=0, obs_steps=np.array([1]), cells=np.array([[45, 2]]),
        detected=np.array([True]))))
    hub.put(Kind.OBS, 1, encode(CimDelta(  # UAV 1 claiming UAV 1's key with UAV 0's id
        uav=0, step=1, sim_time_us=0, obs_steps=np.array([1]), cells=np.array([[3, 2]]),
        detected=np.array([True]))))


def test_malformed_zenoh_messages_are_counted_and_survived(searching: Rig) -> None:
    r = searching
    before = r.latest_state()
    _put_malformed(r.hub)
    st = r.hub.wait_state(lambda s: s.msgs_rejected >= before.msgs_rejected + 3, 10)
    assert r.agent is not None and r.agent.poll() is None
    r.decisions_past(st.decisions)  # still deciding


def test_vehicle_restart_reconnects_without_stale_commands(searching: Rig) -> None:
    r = searching
    r.kill_vehicle()
    lost = r.hub.wait_state(lambda s: s.status == AgentStatus.NO_LINK, 15)
    r.start_vehicle()
    waiting = r.hub.wait_state(lambda s: s.status == AgentStatus.WAITING, 15)
    assert waiting.setpoints_sent == lost.setpoints_sent  # nothing sent to a disarmed vehicle
    later = r.hub.states_for(2, 10)
    assert all(s.setpoints_sent == lost.setpoints_sent for s in later)
    assert r.agent is not None and r.agent.poll() is None
    assert r.gcs is not None
    r.gcs.launch()
    r.hub.wait_state(lambda s: s.status == AgentStatus.SEARCHING
                     and s.setpoints_sent > lost.setpoints_sent, 15)
    r.decisions_past(lost.decisions, 40)
    c = r.stop_agent()["counters"]
    assert c["connects"] >= 2 and c["link_losses"] >= 1
    # leg pacing: the speed is commanded on each link (again after the reconnect) and taken
    assert c["speed_commands"] >= 2
    assert c.get("speed_refused", 0) == 0
    # it turned off the 7 streams it does not read, on each link
    assert c["streams_quieted"] >= 2 * 7


def test_sigterm_writes_results(searching: Rig) -> None:
    r = searching
    r.hub.wait_state(lambda s: s.decisions >= 3, 30)
    before = r.latest_state()
    _put_malformed(r.hub)
    r.hub.wait_state(lambda s: s.msgs_rejected >= before.msgs_rejected + 3, 10)
    rep = r.stop_agent()
    assert rep["decisions"] >= 3 and rep["setpoints"] > 0
    assert rep["messages_rejected"] >= 3
    assert sum(rep["rejected"].values()) == rep["messages_rejected"]
    c = rep["counters"]
    assert c["connects"] >= 1 and c["speed_commands"] >= 1
    assert c.get("speed_refused", 0) == 0
    assert c["streams_quieted"] >= 7
    d2s = rep["decision_to_setpoint_ms"]
    assert d2s["n"] == len(d2s["samples"]) >= 1
    for key in ("decide_ms", "decide_cpu_ms", "obs_wait_ms", "gc_gen2_ms"):
        assert set(rep[key]) == {"n", "p50", "p99", "max"}, key
    with np.load(r.out / "agent0_cim.npz") as z:
        assert z["p"].shape[1:] == (40, 40) and z["p"].shape[0] == z["steps"].shape[0] >= 1


def test_replayed_detections_reach_the_agent_and_confirm_a_target(
        new_rig: Callable[..., Rig], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The detector input's example adapter (examples/replay_detections.py) replays a JSON
    Lines file into the running agent: a confident detection is merged and confirmed (in
    the agent's report), a bad line is named and skipped. The adapter's ``main`` runs in
    this process (no interpreter start-up between the reading's time and its sending) and
    the merge window is widened to 12 steps (6 s of wall time here), so that a loaded
    host cannot make the reading late."""
    window = 12
    r = new_rig(*PLANE_AGENT_FLAGS, "--agent-set", f"window_steps={window}")
    r.launch()
    adapter = runpy.run_path(str(REPO / "examples" / "replay_detections.py"),
                             run_name="replay_detections")
    frame = load_scenario("small").area_frame()
    lat, lon = (float(v) for v in frame.cell_to_latlon(np.int64(10), np.int64(12)))
    t_s = r.latest_state().sim_time_us * 1e-6 - 1.0
    lines = [
        json.dumps({"uav": 0, "sensor_id": 3, "time_s": t_s, "p_d": 0.8, "p_f": 0.01,
                    "cells": [[10, 12], [11, 12]],
                    "detections": [{"lat": lat, "lon": lon, "sigma_m": 80.0, "lr": 1e6}]}),
        json.dumps({"uav": 0, "time_s": t_s, "p_d": 0.8, "p_f": 0.01, "cels": [[1, 1]]}),
    ]
    f = tmp_path / "readings.jsonl"
    f.write_text("\n".join(lines) + "\n")
    rc = adapter["main"]([str(f), "--mission", MISSION, "--zenoh-connect", r.hub.endpoint,
                          "--no-zenoh-multicast"])
    out, err = capsys.readouterr()
    assert rc == 1, err
    assert json.loads(out.strip().splitlines()[-1]) == {"sent": 1, "unheard": 0,
                                                        "bad_lines": 1}
    assert "line 2: unknown keys ['cels']" in err
    # the reading's step is finalized window_steps after it: then the confirmation exists
    step = int(t_s // load_scenario("small").step_s)
    r.hub.wait_state(lambda s: s.step > step + window + 2, 60)
    rep = r.stop_agent()
    assert rep["counters"]["detector_readings"] == 1, (rep["rejected"], rep["counters"])
    assert {"ix": 10, "iy": 12} in [{"ix": c["ix"], "iy": c["iy"]}
                                     for c in rep["targets_confirmed"]]


def test_preflight_fails_naming_the_parameter_and_the_ground_station_hears_it(
        tmp_path: Path) -> None:
    """A vehicle whose limits cannot fly the scenario's paced legs (a copter at its default
    WPNAV_SPEED 10 m/s, against 56.6 m/s diagonals on 1 km cells): the agent reads the
    parameter at connection, says why by STATUSTEXT -- which the vehicle routes to the
    ground station on SERIAL0 -- commands nothing, and exits 2 naming the parameter."""
    base = free_base_port()
    vehicle = start_vehicle(base, *VEHICLE_FLAGS, "--frame", "copter")
    gcs = GroundStation(f"tcp:127.0.0.1:{base}", kind="copter")
    agent = None
    try:
        gcs.send(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))  # a route
        gcs.wait("HEARTBEAT")
        agent = swarm("agent", "--instance", "0", "--mavlink", f"tcp:127.0.0.1:{base + 2}",
                      "--scenario", "small", "--clock", "local", "--no-zenoh-multicast",
                      "--mission", MISSION, "--zenoh-listen", "tcp/127.0.0.1:0",
                      stderr=subprocess.PIPE)
        text = pm.text_of(gcs.wait("STATUSTEXT", lambda m: "preflight" in pm.text_of(m.text),
                                   timeout_s=30).text)
        assert text.startswith("agent0: preflight: WPNAV_SPEED is 1000 cm/s"), text
        _, err = agent.communicate(timeout=30)
        assert agent.returncode == 2
        assert "preflight failed: WPNAV_SPEED is 1000 cm/s; the diagonal legs need >= 5657" \
            in err, err[-2000:]
        assert not any(m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
                       for m in gcs.pump(0.1))
    finally:
        if agent is not None and agent.poll() is None:
            agent.kill()
        gcs.close()
        vehicle.kill()
        vehicle.wait(10)
