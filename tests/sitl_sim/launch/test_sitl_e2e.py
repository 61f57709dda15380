"""The multi-process SITL swarm end to end on the ``small`` scenario (no mocks).

Three ``swarm vehicle`` + three ``swarm agent`` processes + ``swarm world``, real Zenoh
through the launcher's router, real MAVLink on loopback, MAVSDK preflight. Two launches:

* a clean run (compared with the fast simulation, so nothing is injected into it);
* a fault run: a ground-station client (pymavlink) switches one vehicle to LOITER and
  back to GUIDED, then one agent is SIGKILLed mid-run.

Tolerance against ``fastsim.run('dmpc', ...)`` on the same scenario, steps and seed: the
SITL world's sensor noise is drawn in the order its readings happen and its targets move
during the extra sim time of turns and take-off (legs are paced to a step each), so the SITL
run is another sensor-noise draw of the same world. One fast-simulation draw is a poor
reference for the targets found: on this scenario, steps and seed, 30 sensor-noise streams
(``fastsim.run(..., sensor_stream=j)``; same targets, report and motion) found 2..6 targets
(mean 3.8, std 1.17), and the seed's own stream found 6, the top of that range. So the
test draws ``NOISE_DRAWS`` streams and requires the SITL figure within 3 standard
deviations (at least 2 targets) of their mean; coverage varies far less (2.2 % relative
std), and is held within 20 % of the seed's own draw. The scores are taken at the end of
the search (the last agent's last decision), not after the agents' final drain, in which
vehicles loiter over their last cell.

Seed and steps: "targets are found" must be a property of the search, not a coin flip.
On seed 1 with 70 steps the fast simulation finds no target in 1 of 40 noise draws (and a
SITL repeat failed 1 of 20 that way); seed 6 with 100 steps found at least 2 in all 30.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import threading
from pathlib import Path

import aiohttp
import numpy as np
import pytest
import zenoh
from conftest import LineReader, mavproxy_cmd, needs

from autonomy.ground.ctl import Target, command_vehicle
from protocol import mavlink as pm
from protocol.errors import ZenohSetupError
from protocol.keys import KeySpace, Kind
from protocol.messages import CimDelta, decode, encode
from protocol.mission import resolve_mission
from protocol.zenoh_cfg import ZenohConfig, open_session
from sitl_sim import fastsim
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.netns import host_of
from sitl_sim.launch.ports import free_port_block
from sitl_sim.launch.report import leg_times_s
from sitl_sim.launch.run import SitlRun

#: the bundled scenario files
SCENARIOS = Path(__file__).resolve().parents[3] / "protocol" / "scenarios"
SEED = 6
STEPS = 100
SPEEDUP = 100.0
COVERAGE_REL_TOL = 0.20
NOISE_DRAWS = 6

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]


def _cfg(tmp: Path, **kw: object) -> SitlConfig:
    base, zport = free_port_block(3)
    args: dict[str, object] = dict(
        uavs=3, scenario="small", speedup=SPEEDUP, steps=STEPS, seed=SEED,
        out_dir=str(tmp / "out"), base_port=base, zenoh_port=zport, gcs_udp="",
        start_timeout_s=30.0, preflight_timeout_s=30.0, max_wall_s=180.0,
    )
    args.update(kw)
    return SitlConfig(**args)  # type: ignore[arg-type]


def _fast_noise_draws(cfg: SitlConfig) -> np.ndarray:
    """Targets found by the fast simulation on ``NOISE_DRAWS`` sensor-noise streams."""
    mission = resolve_mission(cfg.scenario, scenario_set={"n_uavs": cfg.uavs,
                                                          "steps": cfg.steps})
    scenario, search = mission.scenario, mission.search
    return np.array([
        int(fastsim.run("dmpc", scenario, search, cfg.seed, sensor_stream=j).targets_found[-1])
        for j in range(NOISE_DRAWS)
    ])


def _state(run: SitlRun, uav: int):  # noqa: ANN202 - AgentState
    assert run.hub is not None
    with run.hub.progress.lock:
        return run.hub.progress.states.get(uav)


def _wait(pred, timeout_s: float, what: str, run: SitlRun) -> None:  # noqa: ANN001
    assert run.hub is not None
    ok = run.hub.progress.wait_for(lambda _d: pred(), timeout_s)
    assert ok, f"timed out waiting for {what}; events: {run.events[-5:]}"


def test_clean_run_searches_agrees_and_matches_fastsim(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path)
    with SitlRun(cfg) as run:
        run.start()
        why = run.supervise()
        rep = run.finish()
    assert why == "agents finished", rep["events"]
    assert rep["crashes"] == []
    assert all(a["decisions"] == STEPS for a in rep["agents"])
    # the search proceeds: coverage grows over the run and targets are found
    import json

    world = json.loads((Path(cfg.out_dir) / "world.json").read_text())
    cov = np.asarray(world["curves"]["coverage"])
    assert cov[-1] > 0.05 and cov[len(cov) // 3] < cov[-1]
    assert np.all(np.diff(cov) >= 0)
    assert rep["targets_found"] >= 1
    # the agents' maps agree (lossless links on loopback)
    assert rep["cim_divergence"]["step"] is not None
    assert rep["max_cim_divergence"] < 1e-6, rep["cim_divergence"]
    assert all(a["late_observations"] == 0 for a in rep["agents"])
    # within the stated tolerance of the fast simulation, same scenario/steps/seed
    fast = rep["fastsim_dmpc"]
    assert fast["steps"] == STEPS
    assert abs(rep["coverage"] - fast["coverage"]) <= COVERAGE_REL_TOL * fast["coverage"], (
        rep["coverage"], fast)
    draws = _fast_noise_draws(cfg)
    tol = max(3.0 * float(draws.std()), 2.0)
    assert abs(rep["targets_found"] - draws.mean()) <= tol, (
        rep["targets_found"], draws.tolist(), fast)
    # paced legs: a cell per step on straight and diagonal legs alike (a constant-speed
    # plane needs ~1.2 steps per move here), and the vehicles took every speed command
    step_s = world["step_s"]
    for u, a in enumerate(rep["agents"]):
        legs = leg_times_s(world, u)  # at altitude, not across a near-miss decision
        assert len(legs) > STEPS // 2
        assert 0.9 * step_s <= legs.mean() <= 1.1 * step_s, (u, legs.mean())
        assert a["speed_commands"] > 0 and a["speed_refused"] == 0
    # report contents
    assert rep["decision_to_setpoint_ms"]["n"] == 3 * STEPS
    assert rep["min_separation_m"] is not None and rep["min_separation_m"] > 0
    for name in ("report.json", "targets_found.png", "coverage.png", "trajectories_sitl.png"):
        assert (Path(cfg.out_dir) / name).stat().st_size > 0


@needs("ip", "iptables", root=True)
def test_two_hosts_gcs_pause_a_killed_agent_rejoins_and_a_partition_heals(
        tmp_path: Path) -> None:
    """On two hosts (network namespaces, a Zenoh router each): a ground station pauses a
    vehicle; agent 1 is SIGKILLed, restarted and rejoins with the swarm's map; then its host
    is cut off (iptables) for longer than the routers' lease and healed; every map agrees
    at the end."""
    cfg = _cfg(tmp_path, compare_fastsim=False, steps=60, hosts=2)
    loiter = pm.mode_number("LOITER", "plane")
    guided = pm.mode_number("GUIDED", "plane")
    with SitlRun(cfg) as run:
        run.start()
        # every digest from the start (the restarted agent's first may be of an early step)
        digests: dict[tuple[int, int], bytes] = {}
        first_after: dict[str, tuple[int, int]] = {}
        killed = threading.Event()

        def on_digest(sample) -> None:  # noqa: ANN001 - zenoh.Sample
            m = decode(sample.payload.to_bytes())
            digests[(m.uav, m.step)] = bytes(m.digest)
            if m.uav == 1 and killed.is_set() and "agent1" not in first_after:
                first_after["agent1"] = (m.step, max(st.step for st in
                                                     run.hub.progress.states.values()))

        zs = run.hub.session
        sub = zs.declare_subscriber(KeySpace(cfg.mission).wildcard(Kind.DIGEST), on_digest)
        _wait(lambda: all((s := _state(run, u)) is not None and s.decisions >= 3
                          for u in range(3)), 60, "3 decisions each", run)
        # --- a ground station takes vehicle 0 (pymavlink on its GCS port) -------------
        link = pm.MavLink(255, 190, name="test-gcs")
        p0 = run.ports[0]
        with pm.MavConnection(f"tcp:{p0.host}:{p0.gcs_tcp}", link) as gcs:

            def set_mode(mode: int) -> None:
                gcs.send(pm.mav.MAVLink_set_mode_message(
                    1, pm.mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode))

            set_mode(loiter)
            _wait(lambda: (s := _state(run, 0)) is not None and not s.guided
                  and s.flight_mode == loiter, 10, "agent0 to see LOITER", run)
            paused = _state(run, 0)
            others0 = {u: _state(run, u).decisions for u in (1, 2)}
            # while the others make 3 more decisions, agent 0 sends nothing
            _wait(lambda: all(_state(run, u).decisions >= others0[u] + 3 for u in (1, 2)),
                  60, "others to keep deciding", run)
            now = _state(run, 0)
            assert now.setpoints_sent == paused.setpoints_sent
            assert now.decisions == paused.decisions
            set_mode(guided)
            _wait(lambda: (s := _state(run, 0)) is not None and s.guided
                  and s.setpoints_sent > paused.setpoints_sent, 10, "setpoints to resume",
                  run)
        # --- kill agent 1 mid-run: restarted, it rejoins with the swarm's map ---------
        if True:  # (indentation kept: the subscriber was declared at the start)
            sup = threading.Thread(target=lambda: ends.append(run.supervise(threading.Event())),
                                   daemon=True)
            ends: list[str] = []
            sup.start()
            kill_step = _state(run, 0).step
            run.sup.signal("agent1", signal.SIGKILL)
            killed.set()
            _wait(lambda: run.sup.restarts.get("agent1") == 1, 20, "agent1 restarted", run)
            _wait(lambda: "agent1" in first_after, 30, "agent1's first digest after", run)
            # --- cut agent 1's host off for 16 of agent 0's decisions (4 s wall > the lease)
            assert run.hosts is not None and host_of(1, 2) == 1
            d0 = _state(run, 0).decisions
            run.hosts.partition(1)
            _wait(lambda: _state(run, 0).decisions >= min(d0 + 16, 60), 60, "16 decisions", run)
            run.hosts.heal(1)
            sup.join(120)
            sub.undeclare()
        rep = run.finish()
    assert ends == ["agents finished"], rep["events"]
    assert rep["restarts"] == {"agent1": 1} and rep["hosts"] == 2
    assert any(e.startswith("RESTART: agent1") for e in rep["events"])
    # at its join the restarted agent's map is the swarm's: its first digest after the
    # restart equals the other host's agents' of the same checkpoint (one of the two must
    # have it: a pass of an agent's loop publishes at most the last DIGESTS_PER_PASS it
    # finalizes, and the cause of a digest missing here twice is not known for sure)
    step, seen_at = first_after["agent1"]
    theirs = [digests[(u, step)] for u in (0, 2) if (u, step) in digests]
    assert theirs, (step, seen_at, kill_step, sorted(digests))
    assert all(d == digests[(1, step)] for d in theirs), (step, seen_at, kill_step)
    by = {a["uav"]: a for a in rep["agents"]}
    assert by[0]["decisions"] == 60 and by[2]["decisions"] == 60
    a1 = json.loads((Path(cfg.out_dir) / "agent1.json").read_text())
    assert a1["counters"]["rejoined"] == 1 and a1["counters"]["history_looks_new"] > 0
    # all three agree at the end, the restarted one included
    assert rep["cim_divergence"]["agents"] == [0, 1, 2]
    assert rep["max_cim_divergence"] < 1e-6, rep["cim_divergence"]
    # no child left behind
    for e in rep["children"]:
        assert not Path(f"/proc/{e['pid']}").exists() or _zombie_free(e["pid"])
    assert rep["coverage"] > 0.0


def _zombie_free(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return True



def test_copter_scenario_runs_end_to_end(tmp_path: Path) -> None:
    """``swarm sitl --scenario copter --frame copter``: copters on 200 m cells, setpoints by
    SET_POSITION_TARGET_GLOBAL_INT, WPNAV_SPEED raised by the launcher for the paced
    diagonals; every agent decides, the maps agree, the copters keep apart."""
    cfg = _cfg(tmp_path, scenario="copter", frame="copter", steps=25, compare_fastsim=False)
    with SitlRun(cfg) as run:
        run.start()
        why = run.supervise()
        rep = run.finish()
    assert why == "agents finished", rep["events"]
    assert rep["crashes"] == [] and all(a["decisions"] == 25 for a in rep["agents"])
    assert rep["max_cim_divergence"] == 0.0, rep["cim_divergence"]
    assert all(a["speed_refused"] == 0 and a["commands_refused"] == 0 for a in rep["agents"])
    assert rep["coverage"] > 0.02
    assert rep["separation_violations"] == []


def test_a_three_by_three_footprint_confirms_targets_and_tells_mavproxy(tmp_path: Path) -> None:
    """``footprint_radius_cells = 1`` in the scenario file: the world's readings carry the
    3 x 3 footprint as DetectorReadings, every agent folds all nine cells, the maps agree;
    the swarm confirms targets and every confirmed target reaches MAVProxy on vehicle 0's
    SERIAL0 as a STATUSTEXT from the agents. 25 targets, seed 4, 60 steps: 5 to 9
    confirmations in 8 fast-simulation noise draws (with the scenario's 10 targets, 2 to 6:
    too few for a SITL run on a loaded host, which sometimes confirmed none)."""
    text = (SCENARIOS / "small.toml").read_text().replace(
        "footprint_radius_cells = 0", "footprint_radius_cells = 1").replace(
        "n_targets = 10", "n_targets = 25")
    assert "footprint_radius_cells = 1" in text and "n_targets = 25" in text
    sc = tmp_path / "small3x3.toml"
    sc.write_text(text)
    steps = 60
    cfg = _cfg(tmp_path, scenario=str(sc), steps=steps, seed=4, compare_fastsim=False)
    with SitlRun(cfg) as run:
        run.start()
        mp = subprocess.Popen(
            # --target-component 0: MAVProxy shows the STATUSTEXT of every component of
            # vehicle 1, the agent (191) too; by default only the autopilot's
            [*mavproxy_cmd(), f"--master=tcp:127.0.0.1:{run.ports[0].gcs_tcp}",
             "--target-system", "1", "--target-component", "0",
             "--non-interactive", f"--state-basedir={tmp_path}"],
            cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, env={**os.environ, "MAVLINK20": "1"})
        try:
            out = LineReader(mp.stdout)
            why = run.supervise()
            # before the vehicles stop: MAVProxy then retries its link every second, never
            # quiet (read on to collect's 10 s cap)
            lines = out.collect(2.0)
            rep = run.finish()
        finally:
            mp.kill()
            mp.wait(5)
    assert why == "agents finished", rep["events"]
    assert rep["crashes"] == [] and all(a["decisions"] == steps for a in rep["agents"])
    assert rep["max_cim_divergence"] == 0.0, rep["cim_divergence"]
    a0 = json.loads((Path(cfg.out_dir) / "agent0.json").read_text())
    looks = a0["merge"]["accepted"]
    # own and peers' looks: nine per reading away from the area's edges
    assert looks >= 6 * rep["world_readings"], (looks, rep["world_readings"])
    assert rep["coverage"] > 0.1
    # every confirmed target, as MAVProxy printed the agents' STATUSTEXT
    ids = [t["id"] for t in a0["targets"]]
    assert ids, "no target confirmed"
    said = "\n".join(lines)
    for t in a0["targets"]:
        assert f"target {t['id']} " in said, (t, [x for x in lines if "target" in x])
    # the line is longer than one STATUSTEXT: MAVProxy put the agent's chunks back together
    assert any("target " in x and "seen step" in x for x in lines), [
        x for x in lines if "target" in x]
    # ... and in the run's KML (as `swarm export` writes it), with the UAVs' tracks
    kml = (Path(cfg.out_dir) / "swarm.kml").read_text()
    for t in a0["targets"]:
        assert f"<name>target {t['id']}</name>" in kml
    assert all(f"<name>UAV {u} track</name>" in kml for u in range(3))


@needs("openssl", "ip", root=True)
def test_secure_on_three_hosts_signs_the_ground_tools_and_keeps_certless_sessions_out(
        tmp_path: Path) -> None:
    """``--hosts 3 --secure``: every link signed (the preflight itself signs, the key file is
    the owner's only), a router per host with mutual TLS and the list; an unsigned
    ``swarm ctl pause --uav 1`` is ignored (not even refused), a signed one ACKed; the view's
    buttons sign and reach the vehicles in their namespaces; a Zenoh session without a
    certificate cannot join the launcher's router or any host's (one with a certificate
    can); a member may not publish another's keys through its host's router, and may ask
    the world again for its own readings; every map agrees at the end."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        view_port = s.getsockname()[1]
    cfg = _cfg(tmp_path, compare_fastsim=False, steps=12, secure=True, hosts=3,
               view_port=view_port)
    out = Path(cfg.out_dir)
    with SitlRun(cfg) as run:
        run.start()  # the preflight itself signs (pymavlink), else nothing would fly
        assert oct((out / "signing.key").stat().st_mode & 0o777) == "0o600"
        assert run.hosts is not None
        hosts = run.hosts
        _wait(lambda: all((s := _state(run, u)) is not None and s.decisions >= 2
                          for u in range(3)), 90, "2 decisions each", run)
        key = pm.load_signing_key(out / "signing.key")
        p1 = run.ports[1]
        v1 = Target(1, 2, f"tcp:{p1.host}:{p1.gcs_tcp}")
        assert p1.host == hosts.address(host_of(1, 3))
        # swarm ctl: unsigned, ignored (no ACK at all); signed, ACCEPTED
        assert command_vehicle(v1, "pause", "plane", 0.0, 2.0) == [("mode LOITER", "NO ACK")]
        assert command_vehicle(v1, "pause", "plane", 0.0, 5.0, key) == [
            ("mode LOITER", "ACCEPTED")]
        _wait(lambda: not _state(run, 1).guided, 10, "agent1 to see LOITER", run)
        assert command_vehicle(v1, "resume", "plane", 0.0, 5.0, key) == [
            ("mode GUIDED", "ACCEPTED")]
        # the view's buttons (started by the launcher with the key and the hosts' addresses)
        acks = asyncio.run(_view_commands(view_port, [("pause", 2), ("resume", 2)]))
        assert acks == [[{"uav": 2, "what": "mode LOITER", "result": "ACCEPTED"}],
                        [{"uav": 2, "what": "mode GUIDED", "result": "ACCEPTED"}]]
        # Zenoh: no certificate, no session on the launcher's router or any host's; the
        # view's certificate joins each host's
        with pytest.raises(ZenohSetupError):
            open_session(ZenohConfig(mode="client", connect=(run.hub.endpoint,),
                                     multicast_scouting=False, require_connect=True,
                                     connect_timeout_ms=700)).close()
        for k in range(3):
            for ep in (f"tcp/{hosts.address(k)}:7447", f"tls/{hosts.address(k)}:7447"):
                with pytest.raises(ZenohSetupError):
                    open_session(ZenohConfig(mode="client", connect=(ep,),
                                             multicast_scouting=False, require_connect=True,
                                             connect_timeout_ms=700)).close()
            view_cfg = json.loads((out / "zenoh" / "view.json5").read_text())
            view_cfg["connect"] = {"endpoints": [f"tls/{hosts.address(k)}:7447"],
                                   "timeout_ms": 5000, "exit_on_failure": True}
            zenoh.open(zenoh.Config.from_json5(json.dumps(view_cfg))).close()
        # agent 2's certificate, through its own host's router, may not publish agent 0's
        # observations; on its own key the list lets it through and the agents refuse it
        forged = CimDelta(uav=0, step=1, sim_time_us=25_000_000, obs_steps=[1, 1],
                          cells=[[3, 3], [4, 4]], detected=[True, True])
        a2 = json.loads((out / "zenoh" / "agent2.json5").read_text())
        a2["connect"] = {"endpoints": [f"tls/{hosts.address(host_of(2, 3))}:7447"],
                         "timeout_ms": 5000, "exit_on_failure": True}
        with zenoh.open(zenoh.Config.from_json5(json.dumps(a2))) as zs:
            keys = KeySpace(cfg.mission)
            for _ in range(5):
                zs.put(keys.obs(0), encode(forged))
            zs.put(keys.obs(2), encode(forged))
            # the list lets an agent ask the world again for its readings (readings/2)
            again = [r.ok for r in zs.get(f"{keys.readings(2)}?from=0;to=100000", timeout=3.0,
                                          consolidation=zenoh.ConsolidationMode.NONE)
                     if r.ok is not None]
            assert again and all(decode(r.payload.to_bytes()).uav == 2 for r in again)
        why = run.supervise(threading.Event())
        rep = run.finish()
    assert why == "agents finished", rep["events"]
    assert rep["hosts"] == 3
    assert all(a["decisions"] == 12 for a in rep["agents"])
    assert rep["max_cim_divergence"] < 1e-6
    assert any("(signed)" in e for e in rep["events"])
    # the forged deltas changed no map: the maps never differed (anti-entropy would have
    # spread a forged look to agent 0 and hidden it from the final divergence)
    for u in range(3):
        a = json.loads((out / f"agent{u}.json").read_text())
        assert a["counters"].get("digest_mismatches", 0) == 0 and a["merge"]["repairs"] == 0
        assert a["rejected"].get("uav_mismatch", 0) == (1 if u != 2 else 0), a["rejected"]


async def _view_commands(port: int, cmds: list[tuple[str, int]]) -> list[list[dict]]:
    """Send each (command, uav) on the view's websocket as its buttons do; their ACK lists."""
    out = []
    async with aiohttp.ClientSession() as http, \
            http.ws_connect(f"http://127.0.0.1:{port}/ws") as ws:
        for cmd, uav in cmds:
            await ws.send_str(json.dumps({"cmd": cmd, "uav": uav}))
            while True:
                m = json.loads((await asyncio.wait_for(ws.receive(), 30)).data)
                if "ack" in m:
                    out.append(m["ack"])
                    break
    return out
