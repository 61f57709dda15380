"""The launcher's speedup phases on a fake swarm: idle, probes, verification, refusal."""

from __future__ import annotations

import pytest

from sitl_sim.errors import SpeedupRefused
from sitl_sim.hostload import CpuTimes
from sitl_sim.launch.pacing import Pacer
from sitl_sim.launch.speedup import CpuSample

STEP_S = 25.0


class FakeSwarm:
    """A swarm whose children use ``base + per_speedup * S`` cores of ``cores`` (the host's
    idle share is what is left) and whose agents make a decision per step while the
    speedup is at most ``keeps_up_to``."""

    def __init__(self, *, base: float, per_speedup: float, cores: float = 2.0,
                 keeps_up_to: float = 1e9, n_uavs: int = 12) -> None:
        self.base, self.per, self.cores, self.keeps = base, per_speedup, cores, keeps_up_to
        self.n = n_uavs
        self.wall = self.sim = self.cpu = self.idle_ticks = self.busy_ticks = 0.0
        self.decisions = 0.0
        self.speedup = 1.0
        self.set_calls: list[float] = []

    def advance(self, wall_s: float) -> None:
        use = min(self.cores, self.base + self.per * self.speedup)
        self.wall += wall_s
        self.sim += self.speedup * wall_s
        self.cpu += use * wall_s
        self.busy_ticks += 100 * use * wall_s
        self.idle_ticks += 100 * (self.cores - use) * wall_s
        rate = 1.0 if self.speedup <= self.keeps else 0.5
        self.decisions += rate * self.n * self.speedup * wall_s / STEP_S

    def sample(self) -> CpuSample:
        host = CpuTimes(int(self.busy_ticks), 0, 0, int(self.idle_ticks), 0, 0, 0, 0)
        return CpuSample(self.wall, self.sim, {"agent0": self.cpu}, host, int(self.decisions))

    def set(self, s: float) -> None:
        self.speedup = s
        self.set_calls.append(s)


def _pacer(sw: FakeSwarm, mode: str = "auto", ceiling: float = 100.0) -> Pacer:
    return Pacer(mode, ceiling, sw.n, int(sw.cores), STEP_S, sw.sample, sw.set)


def _run(p: Pacer, sw: FakeSwarm, wall_s: float = 400.0) -> None:
    p.begin_idle()
    sw.advance(3.0)
    p.end_idle()
    p.begin_search()
    assert p.poll(sw.wall, 0) is None  # no probe before every agent decided once
    for _ in range(int(wall_s)):
        sw.advance(1.0)
        p.poll(sw.wall, int(sw.decisions))


def test_a_quiet_host_verifies_the_model_and_runs_at_the_ceiling() -> None:
    sw = FakeSwarm(base=0.3, per_speedup=0.01)
    p = _pacer(sw)
    _run(p, sw)
    # idle at 1, probe at 10, the model says (1.7 - 0.3) / 0.01 = 140 > 100: verified at 100
    assert sw.set_calls == [10.0, 100.0]
    assert p.run_speedup() == 100.0 and p.proven == 100.0
    assert p.idle is not None and p.idle.speedup == pytest.approx(1.0)
    assert [round(x.speedup) for x in p.probes] == [10, 100]
    d = p.to_dict()
    assert d["speedup"] == 100.0 and d["choice"]["estimate"]["cores_per_speedup"] == \
        pytest.approx(0.01)


def test_a_failed_verification_goes_back_to_half() -> None:
    sw = FakeSwarm(base=0.3, per_speedup=0.01, keeps_up_to=50.0)
    p = _pacer(sw)
    _run(p, sw)
    assert sw.set_calls == [10.0, 100.0, 50.0]
    assert p.run_speedup() == 50.0 and "did not keep up" in (p.choice.how if p.choice else "")


def test_a_loaded_host_stays_at_the_probe_that_kept_up() -> None:
    # the swarm wants more than the host gives (capped at 2 cores, nothing idle)
    sw = FakeSwarm(base=1.9, per_speedup=0.02)
    p = _pacer(sw)
    _run(p, sw)
    assert p.run_speedup() == 10.0 and sw.set_calls == [10.0]


def test_probes_halve_until_the_agents_keep_up_and_refuse_below_the_minimum() -> None:
    sw = FakeSwarm(base=0.3, per_speedup=0.01, keeps_up_to=3.0)
    p = _pacer(sw)
    _run(p, sw)
    assert sw.set_calls[:3] == [10.0, 5.0, 2.5]
    assert p.proven == 2.5
    sw = FakeSwarm(base=0.3, per_speedup=0.01, keeps_up_to=0.5)
    p = _pacer(sw)
    with pytest.raises(SpeedupRefused, match=r"speedup 1\.25 cannot be carried with 12 UAVs"
                       r".*would need speedup 0\.8 or less"):
        _run(p, sw)


def test_check_refuses_a_speedup_whose_verification_failed() -> None:
    sw = FakeSwarm(base=0.3, per_speedup=0.01, keeps_up_to=50.0)
    p = _pacer(sw, "check", 80.0)
    with pytest.raises(SpeedupRefused, match=r"speedup 80 cannot be carried.*--speedup 40"):
        _run(p, sw)


def test_fixed_mode_only_measures_the_search() -> None:
    sw = FakeSwarm(base=0.3, per_speedup=0.01)
    sw.speedup = 20.0
    p = _pacer(sw, "fixed", 20.0)
    _run(p, sw, 20.0)
    p.end_search()
    assert sw.set_calls == [] and p.probes == [] and p.run_speedup() == 20.0
    d = p.to_dict()
    # 0.5 cores at 20: 0.025 CPU s per sim s
    assert d["cpu_s_per_sim_s"] == pytest.approx(0.025) and d["choice"] is None
