"""The swarm clock from the vehicles' own time: a fake wall clock and fake boot-time samples."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from protocol.clock import Clock, MasterClock
from protocol.vehicle_clock import VehicleClock


class Wall:
    """A wall clock moved by hand."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def feed(clock: VehicleClock, wall: Wall, uav: int, boot0_s: float, rate: float,
         until_wall_s: float, period_wall_s: float = 0.01, w0: float | None = None) -> float:
    """Vehicle ``uav`` at ``rate`` (boot ``boot0_s`` at wall ``w0``, default now): a sample
    every ``period_wall_s`` until ``until_wall_s``; returns its last boot time."""
    w0 = wall.t if w0 is None else w0
    b = boot0_s
    while wall.t < until_wall_s - 1e-9:
        wall.t = round(wall.t + period_wall_s, 9)
        b = boot0_s + rate * (wall.t - w0)
        clock.observe(uav, b)
    return b


def test_it_is_a_clock_a_master_can_publish() -> None:
    c = VehicleClock([0])
    assert isinstance(c, Clock)
    m: MasterClock = c  # the ClockMaster's protocol (mypy checks the assignment)
    assert m.holds == 0 and m.hold_timeouts == 0 and m.held


def test_held_at_zero_until_started_then_the_reference_vehicles_time() -> None:
    wall = Wall()
    c = VehicleClock([0], speedup_hint=10.0, wall=wall)
    feed(c, wall, 0, 7.0, 10.0, wall.t + 1.0)  # boot 7 s at wall 100, 10x
    assert c.now_s() == 0.0 and c.held and not c.started
    assert c.observe(0, 17.0, wall.t) == 0.0  # a sample before the start is at 0
    c.hold("x")  # no-ops
    c.release("x")
    t_start = wall.t
    c.start()
    assert c.started and not c.held and c.reference == 0
    assert c.now_s() == pytest.approx(0.0, abs=1e-9)
    feed(c, wall, 0, 7.0, 10.0, t_start + 2.0, w0=t_start - 1.0)
    assert c.now_s() == pytest.approx(20.0, abs=1e-6)
    # a vehicle sample maps by its offset, the boot time at the epoch (17 s)
    assert c.stats()["vehicles"]["0"]["offset_s"] == pytest.approx(17.0, abs=1e-4)
    assert c.observe(0, 37.2) == pytest.approx(20.2, abs=1e-6)
    assert c.vehicle_time_s(0, 40.0) == pytest.approx(23.0, abs=1e-6)
    c.start()  # a second start changes nothing
    assert c.stats()["vehicles"]["0"]["offset_s"] == pytest.approx(17.0, abs=1e-4)


def test_interpolates_between_samples_at_the_measured_rate() -> None:
    wall = Wall()
    c = VehicleClock([0], speedup_hint=1.0, wall=wall)  # hint far from the true 8x
    feed(c, wall, 0, 0.0, 8.0, wall.t + 1.0, period_wall_s=0.1)
    c.start()
    w_start = wall.t
    feed(c, wall, 0, 8.0, 8.0, wall.t + 1.0, period_wall_s=0.1)
    assert c.speedup == pytest.approx(8.0, rel=1e-9)
    base = c.now_s()
    for dw in (0.0, 0.025, 0.05, 0.075, 0.1):  # between two samples, no sample in between
        wall.t = w_start + 1.0 + dw
        assert c.now_s() == pytest.approx(base + 8.0 * dw, abs=1e-9)
    # a silent vehicle: no further than max_extrapolate_wall_s past its last sample
    wall.t = w_start + 1.0 + 5.0
    assert c.now_s() == pytest.approx(base + 8.0 * c.max_extrapolate_wall_s, abs=1e-9)
    assert c.held


def test_receipt_delays_do_not_bias_the_line() -> None:
    """Samples delayed by 0..20 ms wall (their boot time looks older): the least-delay rule
    keeps the clock within the smallest delay of the vehicle's time."""
    rng = np.random.default_rng(3)
    wall = Wall()
    c = VehicleClock([0], speedup_hint=10.0, wall=wall)
    c.start()
    w0 = wall.t
    errs = []
    for k in range(1, 600):  # 6 s at 100 samples per wall second
        sent = w0 + 0.01 * k
        delay = 0.0005 + float(rng.exponential(0.004))
        wall.t = max(wall.t, sent + delay)  # a stream: in order
        c.observe(0, 3.0 + 10.0 * (sent - w0))
        if k > 250:
            errs.append(c.now_s() - (10.0 * (wall.t - w0)))
    # the epoch came at the first sample (boot 3.0 s + 10 x its delay)
    errs_a = np.asarray(errs) + c.stats()["vehicles"]["0"]["offset_s"] - 3.0
    assert np.max(np.abs(errs_a)) < 0.03  # 3 ms of wall at 10x
    assert c.speedup == pytest.approx(10.0, rel=0.02)
    assert c.stats()["vehicles"]["0"]["rate"] == pytest.approx(10.0, rel=0.005)


def test_monotonic_when_a_sample_jumps_back_or_the_rate_drops() -> None:
    wall = Wall()
    c = VehicleClock([0], speedup_hint=5.0, wall=wall)
    feed(c, wall, 0, 0.0, 5.0, wall.t + 0.5)
    c.start()
    b = feed(c, wall, 0, 2.5, 5.0, wall.t + 1.0)
    t1 = c.now_s()
    c.observe(0, b - 0.4)  # back by 0.4 s: stale (not a reboot), dropped
    assert c.stats()["vehicles"]["0"]["stale"] == 1
    assert c.now_s() >= t1
    # the vehicle stalls (its host is loaded) then runs on at half the rate: never back
    seen = [c.now_s()]
    wall.t += 0.3
    seen.append(c.now_s())
    w_stall = wall.t
    feed(c, wall, 0, b, 2.5, wall.t + 2.0, w0=w_stall)
    for _ in range(50):
        wall.t += 0.01
        c.observe(0, b + 2.5 * (wall.t - w_stall))
        seen.append(c.now_s())
    assert all(y >= x for x, y in zip(seen, seen[1:], strict=False))
    assert c.speedup == pytest.approx(2.5, rel=0.02)


def test_each_vehicle_has_its_own_offset() -> None:
    """Vehicle 1 booted 30 s (of its time) after vehicle 0: at one wall instant both map
    to the same swarm time."""
    wall = Wall()
    c = VehicleClock([0, 1], speedup_hint=10.0, wall=wall)
    for _ in range(100):
        wall.t += 0.01
        c.observe(0, 40.0 + 10.0 * (wall.t - 100.0))
        c.observe(1, 10.0 + 10.0 * (wall.t - 100.0))
    c.start()
    for _ in range(50):
        wall.t += 0.01
        t0 = c.observe(0, 40.0 + 10.0 * (wall.t - 100.0))
        t1 = c.observe(1, 10.0 + 10.0 * (wall.t - 100.0))
        assert t0 == pytest.approx(t1, abs=1e-6)
        assert t0 == pytest.approx(c.now_s(), abs=1e-6)
    st = c.stats()
    assert st["vehicles"]["0"]["offset_s"] - st["vehicles"]["1"]["offset_s"] == pytest.approx(30.0)
    assert st["max_offset_drift_s"] < 1e-6
    assert st["vehicles"]["1"]["rate_vs_reference"] == pytest.approx(1.0, abs=1e-6)


def test_switches_reference_when_it_goes_silent_and_back() -> None:
    wall = Wall()
    c = VehicleClock([0, 1], speedup_hint=10.0, wall=wall, silent_wall_s=1.0)

    def both(until: float, silent0: bool = False) -> None:
        while wall.t < until - 1e-9:
            wall.t = round(wall.t + 0.01, 9)
            if not silent0:
                c.observe(0, 10.0 * (wall.t - 100.0))
            c.observe(1, 5.0 + 10.03 * (wall.t - 100.0))  # 0.3 % fast

    both(101.0)
    c.start()
    both(103.0)
    assert c.reference == 0
    before = c.now_s()
    both(106.0, silent0=True)  # vehicle 0 silent for 3 s: vehicle 1 leads after 1 s
    assert c.reference == 1
    assert c.stats()["reference_switches"] == 1
    # the clock ran on through the switch: 3 s of wall at ~10x
    assert c.now_s() == pytest.approx(before + 30.0, abs=0.2)
    assert not c.held
    both(107.0)
    assert c.reference == 0 and c.stats()["reference_switches"] == 2
    st = c.stats()
    assert st["vehicles"]["1"]["rate_vs_reference"] == pytest.approx(1.003, abs=2e-4)
    # 0.3 % of the 6 s of swarm time since the epoch
    assert st["vehicles"]["1"]["max_drift_s"] == pytest.approx(0.003 * 60.0, rel=0.05)
    assert st["max_offset_drift_s"] == st["vehicles"]["1"]["max_drift_s"]


def test_start_before_any_vehicle_is_heard_takes_effect_at_the_first_sample() -> None:
    wall = Wall()
    c = VehicleClock([0], speedup_hint=10.0, wall=wall)
    c.start()
    assert not c.started and c.now_s() == 0.0
    wall.t += 5.0
    assert c.observe(0, 12.0) == 0.0
    assert c.started and c.stats()["vehicles"]["0"]["offset_s"] == 12.0
    feed(c, wall, 0, 12.0, 10.0, wall.t + 1.0)
    assert c.now_s() == pytest.approx(10.0, abs=1e-6)


def test_a_vehicle_heard_first_after_the_start_joins_at_the_swarms_time() -> None:
    wall = Wall()
    c = VehicleClock([0, 1], speedup_hint=10.0, wall=wall)
    feed(c, wall, 0, 0.0, 10.0, wall.t + 1.0)
    c.start()
    w = wall.t
    feed(c, wall, 0, 10.0, 10.0, wall.t + 2.0, w0=w)
    now = c.now_s()
    assert c.observe(1, 3.0) == pytest.approx(now, abs=1e-9)
    assert c.reference == 0


def test_a_reboot_rebases_the_vehicle() -> None:
    wall = Wall()
    c = VehicleClock([0, 1], speedup_hint=10.0, wall=wall)

    def tick(b1: float) -> float:
        wall.t = round(wall.t + 0.01, 9)
        c.observe(0, 10.0 * (wall.t - 100.0))
        return c.observe(1, b1)

    for _ in range(100):
        tick(50.0 + 10.0 * (wall.t + 0.01 - 100.0))
    c.start()
    for _ in range(100):
        tick(50.0 + 10.0 * (wall.t + 0.01 - 100.0))
    now = c.now_s()
    t1 = tick(0.5)  # vehicle 1 rebooted: boot 0.5 s
    assert c.stats()["vehicles"]["1"]["reboots"] == 1
    assert t1 == pytest.approx(now + 0.1, abs=1e-6)  # joins at the swarm's time
    w = wall.t
    for _ in range(50):
        t1 = tick(0.5 + 10.0 * (wall.t + 0.01 - w))
        assert t1 == pytest.approx(c.now_s(), abs=1e-6)


def test_the_reference_rebooting_alone_holds_then_runs_on() -> None:
    wall = Wall()
    c = VehicleClock([0], speedup_hint=10.0, wall=wall)
    feed(c, wall, 0, 0.0, 10.0, wall.t + 1.0)
    c.start()
    b = feed(c, wall, 0, 10.0, 10.0, wall.t + 1.0, w0=wall.t)
    now = c.now_s()
    assert b > 15.0
    wall.t += 0.01
    c.observe(0, 0.2)  # rebooted
    after = c.now_s()
    assert after >= now
    feed(c, wall, 0, 0.2, 10.0, wall.t + 1.0, w0=wall.t)
    assert c.now_s() == pytest.approx(after + 10.0, abs=0.2)


def test_speedup_changes_only_past_the_hysteresis() -> None:
    wall = Wall()
    c = VehicleClock([0], speedup_hint=10.0, wall=wall, rate_hysteresis=0.02)
    feed(c, wall, 0, 0.0, 10.1, wall.t + 1.0)
    c.start()
    feed(c, wall, 0, 10.1, 10.1, wall.t + 2.0, w0=wall.t)
    assert c.speedup == 10.0  # 1 % off: the followers' tick line is kept
    feed(c, wall, 0, 30.3, 11.0, wall.t + 3.0, w0=wall.t)
    assert c.speedup == pytest.approx(11.0, rel=1e-6)
    assert c.stats()["speedup"] == pytest.approx(11.0, rel=1e-5)


def test_bad_boot_times_are_ignored() -> None:
    wall = Wall()
    c = VehicleClock([0], wall=wall)
    c.start()
    for bad in (float("nan"), float("inf"), -1.0):
        assert c.observe(0, bad) == 0.0
    assert c.stats()["vehicles"]["0"]["samples"] == 0 and not c.started


def test_sleep_until_wakes_on_samples_and_stops_on_the_flag() -> None:
    c = VehicleClock([0], speedup_hint=10.0)  # the real wall clock
    stop = threading.Event()
    stop.set()
    assert c.sleep_until(1.0, stop) is False
    assert c.sleep_until(0.0) is True
    done = threading.Event()

    def vehicle() -> None:
        import time
        w0 = time.monotonic()
        c.observe(0, 0.0)
        c.start()
        while not done.is_set():
            time.sleep(0.005)
            c.observe(0, 10.0 * (time.monotonic() - w0))

    th = threading.Thread(target=vehicle, daemon=True)
    th.start()
    try:
        assert c.sleep_until(2.0, threading.Event()) is True  # 2 s of swarm time, ~0.2 s
        assert c.now_s() >= 2.0
    finally:
        done.set()
        th.join(2.0)
