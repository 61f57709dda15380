"""``swarm world --truth mavlink --clock vehicles`` against one real ArduPlane 4.6.2 SITL
(``SWARM_ARDUPILOT_DIR``; the pure parts and a fake SERIAL2 are ``test_mavlink_truth.py``'s).

The vehicle boots at ``SPEEDUP``; the world reads it over
MAVLink, holds its clock at 0 until SIGUSR1, then its ticks follow the vehicle's own time.
The test reads the vehicle's ``time_boot_ms`` on a link of its own and measures each tick's
error against it; ``-s`` prints the figures (and the world's CPU).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from protocol.keys import KeySpace
from protocol.mavlink import MavConnection, MavLink, command_long, mavlink2
from protocol.messages import ClockTick, decode
from protocol.mission import load_scenario
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port, loopback_endpoint, open_session
from sitl_sim.world.model import WorldModel

REPO = Path(__file__).resolve().parents[3]
ENV_VAR = "SWARM_ARDUPILOT_DIR"
SPEEDUP = 10.0
#: the vehicle's home: 500 m north and east of the small scenario's SW corner
HOME_NE_M = (500.0, 500.0)
RUN_WALL_S = 8.0
#: a tick's error against the vehicle's own time, in swarm (= vehicle) seconds; measured
#: on a loaded 2-core machine at speedup 10 (see the module docstring for how)
TOL_MEDIAN_S = 0.05
TOL_P95_S = 0.15


def _home() -> tuple[float, float]:
    frame = WorldModel(load_scenario("small", {"n_uavs": 1}), 0).frame
    lat, lon, _ = frame.ned_to_latlon(*HOME_NE_M)
    return float(lat), float(lon)


def _free(port: int, kind: int = socket.SOCK_STREAM) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _arduplane_or_skip() -> tuple[Path, Path]:
    d = os.environ.get(ENV_VAR, "")
    if not d:
        pytest.skip(f"needs the ArduPilot SITL binaries: {ENV_VAR} is not set")
    exe, parm = Path(d) / "arduplane", Path(d) / "plane.parm"
    if not (exe.is_file() and os.access(exe, os.X_OK) and parm.is_file()):
        pytest.skip(f"{ENV_VAR}={d} has no arduplane and plane.parm")
    return exe, parm


@dataclass
class Backend:
    """A running vehicle: the world's --mavlink-base-port and the test's own link."""

    world_base_port: int
    probe_url: str
    proc: subprocess.Popen[bytes]


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5.0)


@pytest.fixture
def arduplane(tmp_path: Path) -> Iterator[Backend]:
    """One real ArduPlane, instance 50..89 (ports clear of other users), sysid 1."""
    exe, parm = _arduplane_or_skip()
    inst = next((i for i in range(50, 90) if all(_free(5760 + 10 * i + k) for k in (0, 2, 3))
                 and _free(5501 + 10 * i, socket.SOCK_DGRAM)), None)
    if inst is None:
        pytest.skip("no free ArduPilot SITL instance number in 50..89")
    work = tmp_path / "arduplane"
    work.mkdir()
    (work / "swarm.parm").write_text("LOG_BACKEND_TYPE 0\n")
    lat, lon = _home()
    log = open(work / "arduplane.log", "wb")  # noqa: SIM115 - closed below
    p = subprocess.Popen(
        [str(exe), "--model", "plane", "--speedup", f"{SPEEDUP:g}", "-I", str(inst),
         "--sysid", "1", "--home", f"{lat:.7f},{lon:.7f},584,0",
         "--defaults", f"{parm},{work / 'swarm.parm'}", "--serial0", "tcp:0", "-w"],
        cwd=work, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True)
    base = 5760 + 10 * inst
    try:
        yield Backend(world_base_port=base, probe_url=f"tcp:127.0.0.1:{base + 2}", proc=p)
    finally:
        _stop(p)
        log.close()


class Probe:
    """The test's own link to the vehicle: SYSTEM_TIME at 10 Hz of its clock, recorded as
    ``(wall at receipt, time_boot_ms / 1000)``."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        conn: MavConnection | None = None
        asked = False
        while not self._stop.is_set():
            if conn is None:
                try:
                    conn = MavConnection(self.url, MavLink(255, 190, name="probe"))
                except Exception:  # noqa: BLE001 - not up yet
                    self._stop.wait(0.1)
                    continue
            msgs = conn.recv(0.02)
            w = time.monotonic()
            for m in msgs:
                t = m.get_type()
                if t == "SYSTEM_TIME" and m.get_srcSystem() == 1:
                    self.samples.append((w, m.time_boot_ms / 1000.0))
                elif t == "COMMAND_ACK" and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
                    asked = m.result == mavlink2.MAV_RESULT_ACCEPTED
            if not asked:
                conn.send(command_long(1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, 1e5))
        if conn is not None:
            conn.close()

    def boot_at(self, wall: np.ndarray) -> np.ndarray:
        """The vehicle's boot time at ``wall`` (its samples' upper envelope, interpolated)."""
        w, b = np.asarray(self.samples).T
        return np.interp(wall, w, b)

    def close(self) -> None:
        self._stop.set()
        self._th.join(2.0)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _run_world(b: Backend, out: Path) -> None:
    port = free_tcp_port()
    mission = f"wv{os.getpid()}"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    world = subprocess.Popen(
        [sys.executable, "-m", "autonomy.cli", "world", "--scenario", "small", "--uavs", "1",
         "--truth", "mavlink", "--clock", "vehicles", "--mavlink-base-port",
         str(b.world_base_port), "--speedup", f"{SPEEDUP:g}", "--zenoh-listen",
         loopback_endpoint(port), "--no-zenoh-multicast", "--mission", mission,
         "--out", str(out)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    probe = Probe(b.probe_url)
    ticks: queue.Queue[tuple[float, ClockTick]] = queue.Queue()
    ts: zenoh.Session | None = None
    try:
        assert world.stdout is not None
        ready = json.loads(world.stdout.readline())
        assert ready["ready"] and ready["clock"] == "vehicles" and ready["truth"] == "mavlink"
        ts = open_session(ZenohConfig(mode="peer", connect=(loopback_endpoint(port),),
                                      multicast_scouting=False, require_connect=True))
        sub = ts.declare_subscriber(KeySpace(mission).clock(), lambda s: ticks.put(
            (time.monotonic(), decode(s.payload.to_bytes()))))
        deadline = time.monotonic() + 20.0
        while len(probe.samples) < 20:  # the vehicle is up (and the world reads it)
            assert time.monotonic() < deadline, "the vehicle did not come up"
            assert b.proc.poll() is None and world.poll() is None
            time.sleep(0.05)
        time.sleep(1.0)
        _, t_held = ticks.get(timeout=2.0)
        assert t_held.paused and t_held.sim_time_us == 0  # held at 0 until the start
        cpu0, w0 = _cpu_s(world.pid), time.monotonic()
        world.send_signal(signal.SIGUSR1)
        boot_at_start = probe.samples[-1][1]
        time.sleep(RUN_WALL_S)
        cpu = (_cpu_s(world.pid) - cpu0) / (time.monotonic() - w0)
        sub.undeclare()
        world.send_signal(signal.SIGTERM)
        assert world.wait(15.0) == 0, world.stderr.read() if world.stderr else ""
    finally:
        probe.close()
        if ts is not None:
            ts.close()
        if world.poll() is None:
            world.kill()
            world.wait(5.0)
    data = json.loads((out / "world.json").read_text())
    vc = data["clock"]["vehicle_clock"]
    v0 = vc["vehicles"]["0"]
    assert vc["started"] and vc["reference_uav"] == 0 and v0["reboots"] == 0
    assert v0["rate"] == pytest.approx(SPEEDUP, rel=0.1)
    # the epoch: the vehicle's time at SIGUSR1 (the probe's last sample then, 0.1 s apart)
    assert v0["offset_s"] == pytest.approx(boot_at_start, abs=0.5)
    # the ticks follow the vehicle's own time since the epoch
    got = [(w, t.sim_time_us / 1e6) for w, t in list(ticks.queue)
           if not t.paused and t.sim_time_us > 1e6]
    assert len(got) > 50
    w, sim = np.asarray(got).T
    err = sim - (probe.boot_at(w) - v0["offset_s"])
    med, p95, mx = (float(np.median(err)), float(np.percentile(np.abs(err), 95)),
                    float(np.max(np.abs(err))))
    print(f"\nclock-follow error over {len(err)} ticks (swarm s at speedup {SPEEDUP:g}): "
          f"median {med:+.4f}, p95 |err| {p95:.4f}, max |err| {mx:.4f}; rate "
          f"{v0['rate']}; world CPU {100 * cpu:.1f} % of a core")
    assert abs(med) < TOL_MEDIAN_S and p95 < TOL_P95_S
    assert data["sim_s"] == pytest.approx(SPEEDUP * RUN_WALL_S, rel=0.25)
    # the world saw the vehicle at its home, on the vehicle clock's time line
    mt = data["mavlink_truth"]["vehicles"]["0"]
    assert mt["streams_asked"] == 2 and mt["foreign"] == 0 and mt["rx_errors"] == 0
    assert mt["streams_quieted"] > 0  # both stream unasked what the world does not read
    print(f"streams turned off: {mt['streams_quieted']} (refused {mt['quiet_refused']})")
    tr = data["trajectories"]["0"]
    assert tr["samples"] > 5 * SPEEDUP * RUN_WALL_S  # >= 5 of the 10 Hz asked
    t_s, n_m, e_m, alt_m = np.asarray(tr["track_t_n_e_alt"][-5:]).T
    assert np.all(np.diff(t_s) > 0) and t_s[-1] <= data["sim_s"] + 1.0
    np.testing.assert_allclose(n_m, HOME_NE_M[0], atol=5.0)
    np.testing.assert_allclose(e_m, HOME_NE_M[1], atol=5.0)
    np.testing.assert_allclose(alt_m, 584.0, atol=5.0)
    assert data["rejected_total"] == 0


@pytest.mark.slow
def test_world_follows_a_real_arduplane(arduplane: Backend, tmp_path: Path) -> None:
    _run_world(arduplane, tmp_path)


def test_no_binaries_skips_naming_the_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    with pytest.raises(pytest.skip.Exception, match=ENV_VAR):
        _arduplane_or_skip()
    monkeypatch.setenv(ENV_VAR, str(REPO))
    with pytest.raises(pytest.skip.Exception, match=ENV_VAR):
        _arduplane_or_skip()
