"""``swarm sitl --autopilot ardupilot``: a swarm of three real ArduCopter 4.6.2 SITL instances
flown by the same agents, the world reading them over SERIAL2 and following their clock.

One run (module-scoped, speedup 10 -- or the one the launcher names if the host cannot hold
10 --, 6 decisions per agent, checkpoints every 5 steps so
that the drain is short) serves every check. The full bar
(30 decisions, ArduCopters and ArduPlanes) is ``benchmarks/sitl_ardupilot.py``'s. Skipped
without the binaries (``SWARM_ARDUPILOT_DIR``). A speedup the machine cannot hold is refused
before anything is armed: that check needs only the binaries' start-up.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import ardupilot_or_skip

from sitl_sim.errors import SpeedupRefused
from sitl_sim.launch.ap_vehicles import check_speedup, free_base_port
from sitl_sim.launch.config import SitlConfig
from sitl_sim.launch.ports import free_port_block
from sitl_sim.launch.run import SitlRun

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]
STEPS = 6


def _fly(binaries_dir: str, out: Path, speedup: float) -> dict[str, Any]:
    _base, zport = free_port_block(3)
    cfg = SitlConfig(scenario="copter", frame="copter", autopilot="ardupilot",
                     ardupilot_dir=binaries_dir, uavs=3, steps=STEPS,
                     speedup=speedup, out_dir=str(out), base_port=free_base_port(3, 60),
                     zenoh_port=zport, gcs_udp="", compare_fastsim=False, max_wall_s=240.0,
                     agent_set=("checkpoint_steps=5",))
    with SitlRun(cfg) as run:
        run.start()
        why = run.supervise()
        rep = run.finish()
    assert why == "agents finished", rep["events"]
    return rep


@pytest.fixture(scope="module")
def copter_run(tmp_path_factory: pytest.TempPathFactory
               ) -> Iterator[tuple[dict[str, Any], Path, float]]:
    """The run at speedup 10; on a host too loaded to hold it (the launcher refuses before
    arming, naming the speedup it could hold), again at that speedup, as a user would (three
tries)."""
    binaries = ardupilot_or_skip("copter")
    out = tmp_path_factory.mktemp("ap-copter") / "out"
    speedup = 10.0
    for attempt in range(3):
        try:
            rep = _fly(str(binaries.directory), out, speedup)
            break
        except SpeedupRefused as e:
            if e.carried is None or attempt == 2:
                raise
            speedup = e.carried
            out = tmp_path_factory.mktemp("ap-copter-slower") / "out"
    yield rep, out, speedup


def test_real_copters_search_with_agreeing_maps(
        copter_run: tuple[dict[str, Any], Path, float]) -> None:
    rep, _out, _speedup = copter_run
    assert rep["crashes"] == [] and all(a["decisions"] == STEPS for a in rep["agents"])
    assert rep["max_cim_divergence"] == 0.0, rep["cim_divergence"]
    assert rep["min_separation_m"] >= 30.0
    assert all(r["ok"] for r in rep["preflight"]), rep["preflight"]


def test_every_copter_stays_in_guided_and_takes_every_command(
        copter_run: tuple[dict[str, Any], Path, float]) -> None:
    rep, _out, _speedup = copter_run
    for a in rep["agents"]:
        assert (a["resumes"], a["pauses"]) == (1, 0), a  # GUIDED from the start to the end
        assert a["commands_refused"] == 0 and a["ack_lost"] == 0 and a["speed_refused"] == 0
        # the agent asked for its position and MISSION_CURRENT, and both were accepted
        assert a["streams_asked"] == 2 and a["streams_refused"] == 0, a
        assert a["cells_entered_frac"] >= 0.9, a  # entered within the step


def test_the_swarm_clock_follows_the_vehicles(
        copter_run: tuple[dict[str, Any], Path, float]) -> None:
    _rep, out, speedup = copter_run
    world = json.loads((out / "world.json").read_text())
    vc = world["clock"]["vehicle_clock"]
    assert vc["started"] and vc["reference_uav"] == 0
    assert all(abs(v["rate"] - speedup) < 0.05 * speedup for v in vc["vehicles"].values()), vc
    # free-running instances drift apart when the machine starves one (0.2 s at speedup 10
    # on a quiet host; 10 s seen with the whole suite beside it): under a 20 s step
    assert vc["max_offset_drift_s"] < 20.0, vc
    # the world saw each copter fly, over its SERIAL2
    assert all(len(t["track_t_n_e_alt"]) > 10 for t in world["trajectories"].values())
    # the parameter file set the scenario's stream rates and fence
    parm = (out / "ardupilot" / "vehicle0" / "swarm.parm").read_text()
    assert "SR1_POSITION 0" in parm and "FENCE_ENABLE 0" in parm


def test_a_speedup_that_is_not_held_is_refused_naming_the_vehicle() -> None:
    with pytest.raises(SpeedupRefused, match=r"speedup 40 cannot be held.*vehicle1 ran at "
                                             r"17\.0x; try --speedup 13") as refused:
        check_speedup(40.0, [39.0, 17.0, 38.0])
    assert refused.value.carried == 13
    check_speedup(10.0, [9.9, 10.02, 8.6])  # 86 %: held
