"""The router's count of the swarm's Zenoh bytes, per key kind and per UAV per step."""

from __future__ import annotations

import threading

from protocol.keys import Kind
from sitl_sim.launch.traffic import Traffic, traffic_report


def test_counts_per_kind_and_the_agents_bytes_per_uav_per_step() -> None:
    t = Traffic()
    t.add(Kind.STATE, 87)
    before = t.snapshot()
    for _ in range(10):
        t.add(Kind.STATE, 87)
        t.add(Kind.PLAN, 75)
    t.add(Kind.DETECT, 500)  # the world's: counted beside, not in the agents' figure
    rep = traffic_report(before, t.snapshot(), n_uavs=2, steps=5)
    assert rep["kinds"]["state"] == {"msgs": 10, "bytes": 870, "bytes_per_uav_step": 87.0,
                                     "agent": True}
    assert rep["kinds"]["plan"]["bytes_per_uav_step"] == 75.0
    assert rep["kinds"]["detect"]["agent"] is False
    assert rep["agent_bytes"] == 1620 and rep["agent_bytes_per_uav_step"] == 162.0
    assert traffic_report({}, {}, n_uavs=3, steps=0)["agent_bytes_per_uav_step"] is None


def test_adds_from_many_threads_are_all_counted() -> None:
    t = Traffic()

    def add() -> None:
        for _ in range(1000):
            t.add(Kind.OBS, 3)

    threads = [threading.Thread(target=add) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert t.snapshot() == {"obs": (4000, 12000)}
