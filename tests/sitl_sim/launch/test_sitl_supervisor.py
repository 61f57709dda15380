"""The swarm launcher's supervisor with real child processes (``python -c`` dummies)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from autonomy.cli import main
from autonomy.core.stats import percentiles
from sitl_sim.errors import PortInUseError, SitlError
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.ports import check_ports_free, port_free, wait_tcp_listening
from sitl_sim.launch.preflight import preflight
from sitl_sim.launch.report import leg_times_s, load_checkpoints, max_cim_divergence, score_at
from sitl_sim.launch.run import SitlRun
from sitl_sim.launch.supervisor import ProcSpec, Supervisor, tail_lines

PY = sys.executable

# A child that says it is ready, then blocks until signalled.
SLEEPER = "import sys, time; print('ready', flush=True); time.sleep(60)"
# A child that ignores SIGTERM (needs SIGKILL).
STUBBORN = (
    "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
    "print('ready', flush=True); time.sleep(60)"
)


def _spec(name: str, code: str, **kw: object) -> ProcSpec:
    return ProcSpec(name, (PY, "-c", code), **kw)  # type: ignore[arg-type]


def _wait_log(sup: Supervisor, name: str, text: str, timeout_s: float = 10.0) -> None:
    """Wait (on the child's log file, polled with an Event timeout) for ``text``."""
    import threading

    ev = threading.Event()
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in sup.log_path(name).read_text(errors="replace"):
            return
        ev.wait(0.02)
    raise AssertionError(f"{name} never logged {text!r}: {sup.log_path(name).read_text()}")


def _pid_gone(pid: int) -> bool:
    """True if ``pid`` no longer exists (not even as a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state == "X"


def _zombie_children() -> list[int]:
    """Zombie processes whose parent is this test process."""
    me = os.getpid()
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                rest = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if rest[0] == "Z" and int(rest[1]) == me:
            out.append(int(d))
    return out


def test_start_log_and_clean_exit(tmp_path: Path) -> None:
    with Supervisor(tmp_path / "logs") as sup:
        code = "import sys; print('out line'); print('err line', file=sys.stderr)"
        sup.start(_spec("hello", code))
        ex = sup.wait("hello", timeout_s=20)
        assert ex is not None
        assert ex.returncode == 0 and not ex.crashed
        log = (tmp_path / "logs" / "hello.log").read_text()
        assert "out line" in log and "err line" in log
        assert ex.log_tail[-2:] in (("out line", "err line"), ("err line", "out line"))
        assert sup.running() == []
    assert _zombie_children() == []


def test_nice_child_shares_the_launchers_session(tmp_path: Path) -> None:
    """A child gets its own process group but stays in the launcher's session, so the
    kernel's autogroup scheduling (one group per session) lets its niceness weigh against
    the other children: in a new session a nice-15 vehicle was as heavy as an agent."""
    sup = Supervisor(tmp_path / "logs")
    try:
        pid = sup.start(_spec("sim", SLEEPER, nice=15))
        _wait_log(sup, "sim", "ready")
        assert os.getpgid(pid) == pid != os.getpgid(0)
        assert os.getsid(pid) == os.getsid(0)
        with open(f"/proc/{pid}/stat") as fh:
            nice = int(fh.read().rsplit(")", 1)[1].split()[16])
        assert nice == min(19, os.nice(0) + 15)
    finally:
        sup.stop_all(timeout_s=5)


def test_crash_is_reported_with_code_and_last_lines(tmp_path: Path) -> None:
    code = textwrap.dedent(
        """
        import sys
        for i in range(30):
            print(f"line {i}", file=sys.stderr)
        raise SystemExit(3)
        """
    )
    with Supervisor(tmp_path / "logs", tail_n=5) as sup:
        sup.start(_spec("agent0", code, role="agent", critical=False))
        sup.start(_spec("world", SLEEPER, role="world"))
        _wait_log(sup, "world", "ready")
        ex = sup.wait("agent0", timeout_s=20)
        assert ex is not None and ex.crashed
        assert ex.returncode == 3 and ex.role == "agent"
        assert ex.log_tail == tuple(f"line {i}" for i in range(25, 30))
        assert "agent0" in ex.describe() and "rc 3" in ex.describe()
        # a crash does not touch the others
        assert sup.running() == ["world"]
        assert [e.name for e in sup.crashes()] == ["agent0"]
        # poll returns each exit once
        assert [e.name for e in sup.poll()] == ["agent0"]
        assert sup.poll() == []
    assert _zombie_children() == []


def test_signal_from_outside_counts_as_crash(tmp_path: Path) -> None:
    with Supervisor(tmp_path / "logs") as sup:
        sup.start(_spec("agent1", SLEEPER, role="agent", critical=False))
        _wait_log(sup, "agent1", "ready")
        sup.signal("agent1", signal.SIGKILL)
        ex = sup.wait("agent1", timeout_s=10)
        assert ex is not None and ex.crashed and ex.returncode == -signal.SIGKILL
        assert "SIGKILL" in ex.describe()


def test_stop_all_sigterm_then_sigkill_no_zombies(tmp_path: Path) -> None:
    with Supervisor(tmp_path / "logs", term_timeout_s=1.0) as sup:
        sup.start(_spec("a", SLEEPER, role="agent"))
        sup.start(_spec("b", STUBBORN, role="vehicle"))
        sup.start(_spec("c", SLEEPER, role="world"))
        for n in "abc":
            _wait_log(sup, n, "ready")
        pids = [sup.pid(n) for n in "abc"]
        exits = {e.name: e for e in sup.stop_all()}
        assert set(exits) == {"a", "b", "c"}
        assert exits["a"].returncode == -signal.SIGTERM and not exits["a"].killed
        assert exits["b"].returncode == -signal.SIGKILL and exits["b"].killed
        assert not any(e.crashed for e in exits.values())
        # stop order: agents, vehicles, world
        assert [e.name for e in sup.exits()] == ["a", "b", "c"]
    assert all(_pid_gone(p) for p in pids)
    assert _zombie_children() == []


def test_grandchildren_are_stopped_with_their_parent(tmp_path: Path) -> None:
    code = textwrap.dedent(
        f"""
        import subprocess, sys, time
        p = subprocess.Popen([{PY!r}, "-c", "import time; time.sleep(60)"])
        print("grandchild", p.pid, flush=True)
        time.sleep(60)
        """
    )
    with Supervisor(tmp_path / "logs") as sup:
        sup.start(_spec("parent", code))
        _wait_log(sup, "parent", "grandchild")
        gpid = int(sup.log_path("parent").read_text().split("grandchild")[1].split()[0])
        sup.stop("parent", timeout_s=5)
    # the grandchild was in the child's process group: it got the signal too; it is
    # reparented (to init or a subreaper), so wait for it through /proc
    import threading
    import time

    deadline = time.monotonic() + 10
    while not _pid_gone(gpid) and time.monotonic() < deadline:
        try:
            with open(f"/proc/{gpid}/stat") as fh:
                if fh.read().rsplit(")", 1)[1].split()[0] == "Z":
                    break  # dead, waiting for its new parent to reap it
        except FileNotFoundError:
            break
        threading.Event().wait(0.02)
    else:
        if not _pid_gone(gpid):
            raise AssertionError("grandchild still running")


def test_expected_exit_is_not_a_crash(tmp_path: Path) -> None:
    with Supervisor(tmp_path / "logs") as sup:
        sup.start(_spec("agent2", "raise SystemExit(0)", role="agent"))
        sup.expect_exit("agent2")
        ex = sup.wait("agent2", timeout_s=20)
        assert ex is not None and ex.expected and not ex.crashed


def test_bad_specs_and_bad_executable(tmp_path: Path) -> None:
    with pytest.raises(SitlError):
        ProcSpec("a/b", (PY,))
    with pytest.raises(SitlError):
        ProcSpec("x", ())
    with pytest.raises(SitlError):
        ProcSpec("x", (PY,), role="pilot")
    with Supervisor(tmp_path / "logs") as sup:
        with pytest.raises(SitlError, match="cannot start"):
            sup.start(ProcSpec("nope", (str(tmp_path / "does-not-exist"),)))
        sup.start(_spec("dup", "pass"))
        with pytest.raises(SitlError, match="already"):
            sup.start(_spec("dup", "pass"))
        with pytest.raises(SitlError, match="no child"):
            sup.stop("ghost")


@pytest.mark.slow
def test_launcher_sigterm_cleans_up_children(tmp_path: Path) -> None:
    """A launcher process using the Supervisor, SIGTERMed, stops its children first."""
    code = textwrap.dedent(
        f"""
        import signal, sys, time
        from sitl_sim.launch.supervisor import ProcSpec, Supervisor

        def on_term(signum, frame):
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, on_term)
        sup = Supervisor({str(tmp_path / "logs")!r})
        try:
            for i in range(3):
                pid = sup.start(ProcSpec(f"c{{i}}", ({PY!r}, "-c", {SLEEPER!r})))
                print("child", pid, flush=True)
            print("launched", flush=True)
            time.sleep(60)
        except KeyboardInterrupt:
            exits = sup.stop_all(timeout_s=5)
            print("stopped", sorted(e.name for e in exits), flush=True)
        """
    )
    proc = subprocess.Popen(
        [PY, "-c", code], stdout=subprocess.PIPE, text=True, start_new_session=True,
        cwd=str(Path(__file__).resolve().parents[3]),
    )
    assert proc.stdout is not None
    pids = []
    for line in proc.stdout:
        if line.startswith("child"):
            pids.append(int(line.split()[1]))
        if line.startswith("launched"):
            break
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    assert "stopped ['c0', 'c1', 'c2']" in out
    assert proc.returncode == 0
    assert len(pids) == 3 and all(_pid_gone(p) for p in pids)


@pytest.mark.slow
def test_launcher_sigkill_takes_children_along(tmp_path: Path) -> None:
    """Even a SIGKILLed launcher leaves no child running (PR_SET_PDEATHSIG)."""
    code = textwrap.dedent(
        f"""
        import time
        from sitl_sim.launch.supervisor import ProcSpec, Supervisor
        sup = Supervisor({str(tmp_path / "logs")!r})
        pid = sup.start(ProcSpec("orphan", ({PY!r}, "-c", {SLEEPER!r})))
        print("child", pid, flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen(
        [PY, "-c", code], stdout=subprocess.PIPE, text=True,
        cwd=str(Path(__file__).resolve().parents[3]),
    )
    assert proc.stdout is not None
    pid = int(proc.stdout.readline().split()[1])
    proc.kill()
    proc.wait(timeout=10)
    import threading
    import time

    deadline = time.monotonic() + 10
    while not _pid_gone(pid) and time.monotonic() < deadline:
        threading.Event().wait(0.02)
    assert _pid_gone(pid)


def test_ports(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert not port_free(port)
        assert wait_tcp_listening(port, timeout_s=2)
        with pytest.raises(PortInUseError, match=f"vehicle0 gcs \\(tcp 127.0.0.1:{port}\\)"):
            check_ports_free({"vehicle0 gcs": port})
    assert port_free(port)
    check_ports_free({"vehicle0 gcs": port})
    with pytest.raises(PortInUseError, match="twice"):
        check_ports_free({"a": port, "b": port})
    assert not wait_tcp_listening(port, timeout_s=0.2)


def test_tail_lines(tmp_path: Path) -> None:
    p = tmp_path / "x.log"
    assert tail_lines(p) == ()
    p.write_bytes(b"a\n\nb\n\xff\xfe c\n")
    assert tail_lines(p, 2) == ("b", "\ufffd\ufffd c")


def test_divergence_and_checkpoints(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    base = {k: rng.random((4, 5)) for k in (10, 20, 30)}
    a = dict(base)
    b = {10: base[10], 20: base[20] + 1e-9}
    c = {10: base[10], 20: base[20].copy()}
    c[20][1, 2] += 0.25
    d = max_cim_divergence({0: a, 1: b, 2: c})
    assert d.step == 20 and d.worst_pair in ((0, 2), (1, 2))
    assert d.value == pytest.approx(0.25, abs=1e-8)
    assert max_cim_divergence({0: a}).value is None
    assert max_cim_divergence({0: {1: base[10]}, 1: {2: base[10]}}).value is None
    np.savez(tmp_path / "x.npz", steps=np.array([10, 20]), p=np.stack([base[10], base[20]]))
    got = load_checkpoints(tmp_path / "x.npz")
    assert sorted(got) == [10, 20] and np.array_equal(got[20], base[20])
    np.savez(tmp_path / "y.npz", p_30=base[30])
    assert sorted(load_checkpoints(tmp_path / "y.npz")) == [30]
    np.savez(tmp_path / "z.npz", other=base[30])
    with pytest.raises(SitlError):
        load_checkpoints(tmp_path / "z.npz")
    pc = percentiles([1.0, 2.0, 3.0, float("nan")])
    assert pc["p50"] == 2.0 and pc["n"] == 3
    assert percentiles([])["p99"] is None


def test_score_at_the_end_of_the_search() -> None:
    world = {"step_s": 25.0, "curves": {"step": [0, 1, 2, 3], "targets_found": [0, 1, 1, 2],
                                        "coverage": [0.1, 0.2, 0.3, 0.4]}}
    # the step of sim time 60 s is 2: the curves' values at the end of step 2
    assert score_at(world, 60.0) == {"step": 2, "sim_s": 60.0, "targets_found": 1,
                                     "coverage": 0.3}
    assert score_at(world, 1e6)["step"] == 3  # past the curves: the last value
    assert score_at(world, None) is None
    assert score_at({"step_s": 25.0, "curves": {}}, 10.0) is None


def test_swarm_wiring_origin_radius_drain(tmp_path: Path) -> None:
    """One origin (the scenario's) and one decision radius for vehicles, world and agents;
    the drain ends past a checkpoint every agent finalizes after the last observation."""
    from protocol.config import ConfigError

    run = SitlRun(SitlConfig(scenario="small", uavs=3, out_dir=str(tmp_path), speedup=100.0,
                             agent_set=("acceptance_radius_m=120",)))
    sc = run.scenario
    frame = sc.area_frame()
    from protocol.mission import entry_cells

    for (lat, lon, alt, _hdg), (ix, iy) in zip(run.specs.homes, entry_cells(sc), strict=True):
        clat, clon = frame.cell_to_latlon(np.int64(ix), np.int64(iy))
        assert (lat, lon, alt) == (pytest.approx(float(clat)), pytest.approx(float(clon)),
                                   sc.origin_alt_m)
    assert run.mission.agent.acceptance_radius_m == 120.0  # one source: the mission
    v = run.specs.vehicle(0).argv
    assert "--frame-origin=" + ",".join(repr(x) for x in sc.origin) in v
    assert v[v.index("--decision-radius-m") + 1] == repr(120.0 - 0.1)
    assert v[v.index("--clock") + 1] == "zenoh"
    mission_file = str(tmp_path / "mission.toml")
    w = run.specs.world().argv
    assert w[w.index("--scenario") + 1] == mission_file  # the radius is in the mission
    assert not any("acceptance_radius_m" in x or "--origin" in x for x in w)
    a = run.specs.agent(0).argv
    assert "--keep-merging" in a and a[a.index("--clock") + 1] == "zenoh"
    assert a[a.index("--scenario") + 1] == mission_file and "--intel" not in a
    assert not any("acceptance_radius_m" in x for x in a)
    # the seed's prior report is in the mission the children read
    assert run.mission.intel is not None and run.mission.intel.seed == 0
    # window 2 + 1 wall s at 100x (4 steps of 25 s) = 6; checkpoints every 10 steps:
    # last observation in step 93 -> checkpoint 100 -> finalized at (100 + 1 + 6) steps
    assert run.specs.window_steps == 6
    assert run.drain_target_s(93.5 * 25.0) == (100 + 2 + 6) * 25.0
    assert run.drain_target_s(99.0 * 25.0) == (100 + 2 + 6) * 25.0
    assert run.drain_target_s(100.0 * 25.0) == (110 + 2 + 6) * 25.0
    with pytest.raises(ConfigError, match="acceptance_radius_m"):
        SitlRun(SitlConfig(scenario="small", out_dir=str(tmp_path),
                           world_set=("acceptance_radius_m=100",)))


def test_altitude_blocks_and_bad_altitude_input(tmp_path: Path) -> None:
    """Vehicle I flies at takeoff_alt_m + I * alt_step_m; bad values fail naming the field."""
    from protocol.config import ConfigError, load

    cfg = load(SitlConfig, None, {"scenario": "small", "uavs": "3", "out_dir": str(tmp_path),
                                  "takeoff_alt_m": "100", "alt_step_m": "25"})
    run = SitlRun(cfg)
    for i, want in enumerate((100.0, 125.0, 150.0)):
        a = run.specs.agent(i).argv
        sets = [a[k + 1] for k, x in enumerate(a) if x == "--agent-set"]
        assert f"alt_m={want}" in sets
    for bad, why in (("-5", "out of range"), ("abc", "expected a number")):
        with pytest.raises(ConfigError, match=f"alt_step_m: .*{why}"):
            load(SitlConfig, None, {"alt_step_m": bad})
    with pytest.raises(SitlError, match="2 altitudes for 3 vehicles"):
        preflight(list(run.ports), [100.0, 125.0], timeout_s=1.0)


def test_leg_times_skip_the_climb_and_near_miss_gaps() -> None:
    """Legs between readings (world.json): the climb to the entry reading and a gap across
    a near-miss decision (no reading) are not legs."""
    t = [0.0, 40.0, 65.5, 91.0, 150.0, 175.0]  # climb, 2 legs, a 59 s gap, 1 leg
    world = {"step_s": 25.0, "trajectories": {"0": {"visits_t_step_ix_iy_ndet": [
        [x, 0, 0, 0, 0] for x in t]}, "1": {"visits_t_step_ix_iy_ndet": []}}}
    assert leg_times_s(world, 0).tolist() == [25.5, 25.5, 25.0]
    assert leg_times_s(world, 1).shape == (0,)
    with pytest.raises(KeyError):
        leg_times_s(world, 2)


@pytest.mark.parametrize("argv, field", [
    (["--search-set", "p_d=7"], "p_d"),
    (["--search-set", "no_such_field=1"], "no_such_field"),
    (["--agent-set", "window_steps=-1"], "window_steps"),
    (["--world-set", "tick_hz=0"], "tick_hz"),
    (["--scenario-set", "n_targets=0"], "n_targets"),
    (["--scenario-set", "bogus=1"], "bogus"),
    (["--agent-set", "acceptance_radius_m=600"], "acceptance_radius_m"),
])
def test_sitl_rejects_bad_overrides_before_starting_anything(
        argv: list[str], field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sitl", "--out", str(tmp_path), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err
    assert "bad configuration" in err and field in err
    assert not (tmp_path / "logs").exists()  # nothing was started
