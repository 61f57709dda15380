"""The speedup choice: the children's load measured, the model, carried or refused."""

from __future__ import annotations

import math

import pytest

from sitl_sim.hostload import CpuTimes
from sitl_sim.launch.speedup import (
    CARRY_SHARE,
    MIN_SPEEDUP,
    CpuSample,
    Estimate,
    Load,
    choose,
    estimate,
    kept_up,
    measure,
    nice_speedup,
    probe_wall_s,
    role_of,
)


def _host(idle: int, busy: int, steal: int = 0) -> CpuTimes:
    return CpuTimes(user=busy, nice=0, system=0, idle=idle, iowait=0, irq=0, softirq=0,
                    steal=steal)


def _load(speedup: float, cores: float, idle: float = 0.0, decisions: int = 0,
          sim_s: float = 0.0) -> Load:
    return Load(10.0, speedup, cores, {"agent": cores}, idle, 0.0, decisions, sim_s)


def test_roles_of_child_names() -> None:
    assert [role_of(n) for n in ("vehicle3", "agent11", "world", "launcher")] == [
        "vehicle", "agent", "world", "launcher"]


def test_measure_sums_cpu_by_role_and_reads_the_host_idle_share() -> None:
    a = CpuSample(100.0, 0.0, {"agent0": 1.0, "agent1": 2.0, "vehicle0": 0.5}, _host(0, 0),
                  decisions=3)
    b = CpuSample(110.0, 100.0, {"agent0": 3.0, "agent1": 5.0, "vehicle0": 1.5, "world": 1.0},
                  _host(500, 1500, 0), decisions=15)
    load = measure(a, b, n_cores=2)
    assert load.speedup == pytest.approx(10.0)
    assert load.cores_by_role == pytest.approx({"agent": 0.5, "vehicle": 0.1, "world": 0.1})
    assert load.cores == pytest.approx(0.7)
    assert load.idle_cores == pytest.approx(0.5)  # 25 % of 2 cores
    assert load.available_cores == pytest.approx(1.2)
    assert load.decisions == 12 and load.sim_s == pytest.approx(100.0)
    d = load.to_dict()
    assert d["cores_by_role"]["agent"] == 0.5 and d["steal_pct"] == 0.0


def test_a_line_through_the_idle_load_and_the_probe() -> None:
    est = estimate(_load(1.0, 0.3), [_load(10.0, 0.48, idle=1.5)])
    assert est.cores_per_speedup == pytest.approx(0.02)
    assert est.base_cores == pytest.approx(0.28)
    assert est.available_cores == pytest.approx(1.98)
    assert est.cores_at(50.0) == pytest.approx(1.28)
    # 85 % of 1.98 cores = 1.683: (1.683 - 0.28) / 0.02 = 70.15
    assert est.modelled() == pytest.approx((CARRY_SHARE * 1.98 - 0.28) / 0.02)


def test_one_point_puts_every_core_on_the_clock() -> None:
    est = estimate(None, [_load(10.0, 0.5, idle=1.5)])
    assert est.base_cores == 0.0 and est.cores_per_speedup == pytest.approx(0.05)


def test_a_proven_speedup_is_carried_even_when_the_model_has_no_room() -> None:
    # a loaded host: the swarm got 0.6 cores, nothing idle; the probe at 10 kept up
    est = Estimate(0.55, 0.005, 0.6, proven=10.0)
    assert est.modelled() == 0.0
    assert est.carried(10.0) and not est.carried(15.0)
    c = choose(est, "auto", 100.0, n_uavs=12)
    assert c.speedup == 10.0 and "most carried" in c.how


def test_auto_takes_the_ceiling_or_the_most_carried_rounded_down() -> None:
    est = Estimate(0.2, 0.01, 2.0, proven=10.0)  # carries (1.7 - 0.2) / 0.01 = 150
    assert choose(est, "auto", 100.0, n_uavs=3).speedup == 100.0
    est = Estimate(0.2, 0.02, 2.0, proven=10.0)  # 75
    assert choose(est, "auto", 100.0, n_uavs=3).speedup == 75.0
    est = Estimate(0.2, 0.0, 2.0)  # nothing follows the clock: anything is carried
    assert math.isinf(est.most()) and choose(est, "auto", 40.0, n_uavs=3).speedup == 40.0


def test_check_keeps_a_carried_speedup_and_refuses_one_naming_what_would_be() -> None:
    est = Estimate(0.2, 0.02, 2.0, proven=10.0)
    assert choose(est, "check", 60.0, n_uavs=12).speedup == 60.0
    c = choose(est, "check", 100.0, n_uavs=12)
    assert c.refused
    assert "speedup 100 cannot be carried with 12 UAVs" in c.how
    assert "--speedup 75" in c.how and "2.20 cores" in c.how


def test_auto_refuses_when_not_even_the_minimum_is_carried() -> None:
    c = choose(Estimate(1.9, 0.05, 2.0), "auto", 100.0, n_uavs=24)
    assert c.refused and f"speedup {MIN_SPEEDUP:g} cannot be carried" in c.how
    assert "fewer than 24 UAVs" in c.how


def test_nice_speedups_round_down() -> None:
    assert [nice_speedup(x) for x in (0.0, -1.0, 0.05, 0.37, 1.0, 7.9, 10.0, 14.99, 73.2)] == [
        0.0, 0.0, 0.0, 0.3, 1.0, 7.0, 10.0, 10.0, 70.0]


def test_keeping_up_counts_the_decisions_due_in_the_probes_sim_time() -> None:
    # 12 agents, 250 s sim of 25 s steps: 12 * (10 - 1) = 108 due, 75 % = 81
    assert kept_up(_load(25.0, 1.0, decisions=81, sim_s=250.0), n_uavs=12, step_s=25.0)
    assert not kept_up(_load(25.0, 1.0, decisions=80, sim_s=250.0), n_uavs=12, step_s=25.0)
    assert probe_wall_s(10.0, 25.0) == 10.0
    assert probe_wall_s(1.0, 25.0) == 100.0  # four steps of sim time


@pytest.mark.parametrize(("argv", "mode", "speedup"), [
    ([], "auto", 100.0),
    (["--speedup", "40"], "check", 40.0),
    (["--speedup", "40", "--speedup-mode", "fixed"], "fixed", 40.0),
    (["--lockstep"], "fixed", 100.0),
    (["--autopilot", "ardupilot"], "fixed", 10.0),
])
def test_swarm_sitl_measures_unless_the_clock_is_not_the_launchers(
        argv: list[str], mode: str, speedup: float) -> None:
    import argparse

    from sitl_sim.launch.cli import add_arguments, build_config

    ap = argparse.ArgumentParser()
    add_arguments(ap)
    cfg = build_config(ap.parse_args(argv))
    assert (cfg.speedup_mode, cfg.speedup) == (mode, speedup)


def test_a_measured_mode_needs_the_launchers_clock() -> None:
    from protocol.config import ConfigError, load
    from sitl_sim.launch.config import SitlConfig

    with pytest.raises(ConfigError, match="speedup_mode"):
        load(SitlConfig, None, {"speedup_mode": "auto", "lockstep": True})
