"""A swarm started as separate commands, as on real vehicles: no launcher, no shared
simulated clock.

Two ``swarm vehicle --frame copter --clock system`` processes, one ``swarm world --clock
system`` (only the detector stand-in: it senses from the vehicles' truth samples), two
``swarm agent --clock system`` processes, all given the same ``--mission-start`` (UTC) and
one Zenoh endpoint; a scripted ground station per vehicle arms and takes off. Real time:
copters on 30 m cells at 10 m/s, 3 s per step. Each agent makes 4 decisions; then, past
the agents' late-observation window, their finalized maps must agree bit for bit.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import GroundStation, ZenohRecorder, swarm

from protocol.mission import load_scenario
from sitl_sim.launch.files import entry_homes
from sitl_sim.launch.ports import free_port_block
from sitl_sim.launch.report import load_checkpoints, max_cim_divergence

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]

MISSION = "separate"
DECISIONS = 4
#: the agents' map checkpoints: every 3 steps, so that one falls inside the search
CHECKPOINT_STEPS = 2
SCENARIO = """\
[scenario]
grid = [14, 14]
cell_m = 30.0
n_targets = 4
n_uavs = 2
uav_speed_mps = 10.0
target_speed_min_mps = 0.5
target_speed_max_mps = 1.0
heading_change_mean_s = 60.0
heading_change_max_deg = 180.0
report_sigma_m = 40.0
report_age_s = 30.0
steps = 100
p_d = 0.9
p_f = 0.05
footprint_radius_cells = 0
origin_lat_deg = -35.3632621
origin_lon_deg = 149.1652374
origin_alt_m = 584.0

[search]
target_speed_mps = 0.75
min_separation_m = 5.0
separation_margin_m = 5.0

[agent]
acceptance_radius_m = 5.0
"""


def test_separately_started_swarm_on_the_system_clock_agrees(tmp_path: Path) -> None:
    scen = tmp_path / "tiny_copter.toml"
    scen.write_text(SCENARIO)
    sc = load_scenario(scen)
    hub = ZenohRecorder(MISSION)
    zenoh = ("--mission", MISSION, "--zenoh-connect", hub.endpoint, "--no-zenoh-multicast")
    start = time.time() + 12.0  # time to boot, arm and climb; every process gets it
    clock = ("--clock", "system", "--mission-start", repr(start))
    base, _ = free_port_block(2)
    lat0, lon0, alt0 = sc.origin
    procs: list[subprocess.Popen[str]] = []
    gcs: list[GroundStation] = []
    try:
        world = swarm("world", "--scenario", str(scen), "--out", str(tmp_path / "world"),
                      *clock, *zenoh)
        procs.append(world)
        assert world.stdout is not None
        assert "waiting_for_start_s" in json.loads(world.stdout.readline())
        for i, (lat, lon, alt, hdg) in enumerate(entry_homes(sc)):
            v = swarm("vehicle", "--instance", str(i), "--frame", "copter",
                      "--base-port", str(base), "--no-gcs", f"--home={lat},{lon},{alt},{hdg}",
                      f"--frame-origin={lat0},{lon0},{alt0}", "--decision-radius-m", "4.9",
                      "--vehicle-set", "copter_speed_mps=15", "--vehicle-set",
                      "copter_accel_mps2=6", *clock, *zenoh)
            procs.append(v)
            assert v.stdout is not None and json.loads(v.stdout.readline())["ready"]
        for i in range(2):
            a = swarm("agent", "--instance", str(i), "--mavlink",
                      f"tcp:127.0.0.1:{base + 10 * i + 2}", "--scenario", str(scen),
                      "--intel", str(tmp_path / "world" / "intel.json"), "--out",
                      str(tmp_path / "out"), "--steps", str(DECISIONS), "--keep-merging",
                      "--agent-set", f"alt_m={20 + 10 * i}", "--agent-set",
                      f"checkpoint_steps={CHECKPOINT_STEPS}", *clock, *zenoh)
            procs.append(a)
        for i in range(2):
            g = GroundStation(f"tcp:127.0.0.1:{base + 10 * i}", kind="copter", target_system=i + 1)
            gcs.append(g)
            g.launch(alt_m=20.0 + 10 * i, timeout_s=30.0)
        # the agents search at real time: DECISIONS decisions of 3 s each after the start
        done: set[int] = set()
        end = time.monotonic() + 12.0 + DECISIONS * sc.step_s * 2 + 30.0
        while len(done) < 2:
            st = hub.wait_state(lambda s: s.decisions >= DECISIONS, end - time.monotonic())
            done.add(st.uav)
        wall_search = time.time() - start
        # past the late-observation window (window_steps 2 + 1), every agent has finalized
        # the same steps
        time.sleep(4 * sc.step_s)
        for p in procs[-2:]:
            p.send_signal(signal.SIGTERM)
        for p in procs[-2:]:
            out, _ = p.communicate(timeout=30)
            assert p.returncode == 0, out[-2000:]
        maps = {i: load_checkpoints(tmp_path / "out" / f"agent{i}_cim.npz") for i in range(2)}
        div = max_cim_divergence(maps)
        reports = [json.loads((tmp_path / "out" / f"agent{i}.json").read_text())
                   for i in range(2)]
    finally:
        for g in gcs:
            g.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(10)
        hub.close()
    assert div.value == 0.0 and div.step is not None and div.step >= CHECKPOINT_STEPS, div
    for rep in reports:
        assert rep["counters"]["decisions"] == DECISIONS
        assert rep["clock"]["source"] == "system"
        assert rep["counters"]["own_obs"] >= DECISIONS // 2  # the world stand-in sensed
    # real time: DECISIONS steps of 3 s cannot be flown in much less than DECISIONS x 3 s
    assert wall_search >= DECISIONS * sc.step_s * 0.9
    np.testing.assert_array_equal(maps[0][div.step], maps[1][div.step])
