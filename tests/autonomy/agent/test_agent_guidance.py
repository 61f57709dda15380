"""The agent's pure pieces for a real autopilot: the vehicle's limits and the preflight,
commands waiting for their ACK, and the reactive separation layer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.agent.acks import CommandTracker
from autonomy.agent.avoid import Avoider, Track, closest_approach_m
from autonomy.agent.config import AgentConfig
from autonomy.agent.counters import AckCounts
from autonomy.agent.limits import (
    Preflight,
    check_pace,
    needed_params,
    pace_speeds_mps,
    preflight,
)
from protocol.mavlink import mavlink2 as M


def test_pace_and_preflight_name_the_parameter_and_the_value() -> None:
    straight, diag = pace_speeds_mps(1000.0, 25.0, 60.0)
    assert straight == 40.0 and diag == pytest.approx(56.5685, abs=1e-4)
    assert pace_speeds_mps(1000.0, 25.0, 50.0) == (40.0, 50.0)  # the cap
    plane = {"AIRSPEED_MIN": 20.0, "AIRSPEED_MAX": 60.0}
    assert check_pace("plane", plane, straight, diag) == []
    assert check_pace("plane", {**plane, "AIRSPEED_MAX": 22.0}, straight, diag) == [
        "AIRSPEED_MAX is 22 m/s; the diagonal legs need >= 56.6"]
    assert check_pace("plane", {**plane, "AIRSPEED_MIN": 45.0}, straight, diag) == [
        "AIRSPEED_MIN is 45 m/s; the straight legs need <= 40"]
    assert check_pace("copter", {"WPNAV_SPEED": 1000.0}, 10.0, 14.14) == [
        "WPNAV_SPEED is 1000 cm/s; the diagonal legs need >= 1414"]
    assert check_pace("copter", {}, 10.0, 14.14) == []  # unknown: nothing to check
    assert needed_params("plane")[:2] == ("AIRSPEED_MIN", "AIRSPEED_MAX")
    assert "WPNAV_RADIUS" in needed_params("copter")


def test_preflight_refuses_unflyable_pacing() -> None:
    cfg = AgentConfig()
    ok = preflight("plane", {"AIRSPEED_MIN": 20.0, "AIRSPEED_MAX": 60.0, "WP_RADIUS": 200.0},
                   cfg, 1000.0, 25.0)
    assert ok == Preflight(())
    slow = preflight("plane", {"AIRSPEED_MAX": 22.0}, cfg, 1000.0, 25.0)
    assert slow.refused == ("AIRSPEED_MAX is 22 m/s; the diagonal legs need >= 56.6",)
    unpaced = preflight("plane", {"AIRSPEED_MAX": 22.0}, AgentConfig(pace_legs=False),
                        1000.0, 25.0)
    assert unpaced.refused == ()  # nothing paced: nothing to refuse


def test_commands_are_retried_until_acked_and_refusals_counted() -> None:
    c = AckCounts()
    t = CommandTracker(c, timeout_wall_s=0.3, retries=2)
    t.sent(M.MAV_CMD_DO_REPOSITION, "rep1", 0.0)
    assert t.due(0.2) == []
    assert t.due(0.31) == ["rep1"] and c.ack_retries == 1
    t.sent(M.MAV_CMD_DO_REPOSITION, "rep2", 0.4)  # a new point supersedes the old
    assert t.due(0.71) == ["rep2"]
    assert t.due(1.02) == ["rep2"]
    assert t.due(1.33) == [] and c.ack_lost == 1 and not t.pending  # out of retries
    t.sent(M.MAV_CMD_DO_CHANGE_SPEED, "speed", 2.0)
    assert t.on_ack(M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_RESULT_FAILED) is False
    assert c.commands_refused == 1 and c.refused == {M.MAV_CMD_DO_CHANGE_SPEED: 1}
    assert t.on_ack(M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_RESULT_FAILED) is None  # a duplicate
    t.sent(M.MAV_CMD_DO_REPOSITION, "rep3", 3.0)
    assert t.on_ack(M.MAV_CMD_DO_REPOSITION, M.MAV_RESULT_ACCEPTED) is True
    assert t.due(10.0) == []


def _track(uav: int, n: float, e: float, alt: float, to: tuple[float, float],
           t: float = 0.0) -> Track:
    return Track(uav, t, n, e, alt, *to)


def test_closest_approach_of_straight_paths() -> None:
    # head-on along the same line at 40 m/s each, 2 km apart: they meet after 25 s
    a = _track(0, 0.0, 0.0, 120.0, (2000.0, 0.0))
    b = _track(1, 2000.0, 0.0, 150.0, (0.0, 0.0))
    assert closest_approach_m(a, b, 0.0, 50.0, 40.0) == pytest.approx(30.0, abs=1e-6)
    assert closest_approach_m(a, b, 0.0, 10.0, 40.0) == pytest.approx(
        math.hypot(1200.0, 30.0), rel=1e-6)
    # a track stops at its target
    assert a.at(100.0, 40.0) == (2000.0, 0.0)


def test_closest_approach_is_the_minimum_over_the_paths() -> None:
    # exact (piecewise closed form) against dense sampling, tracks stopping mid-window
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = _track(0, *rng.uniform(-2000, 2000, 2), 120.0, tuple(rng.uniform(-2000, 2000, 2)),
                   t=float(rng.uniform(-20, 0)))
        b = _track(1, *rng.uniform(-2000, 2000, 2), 150.0, tuple(rng.uniform(-2000, 2000, 2)),
                   t=float(rng.uniform(-20, 0)))
        look = float(rng.uniform(0, 100))
        ts = np.linspace(0.0, look, 4001)
        dense = min(math.dist((*a.at(t, 40.0), 120.0), (*b.at(t, 40.0), 150.0)) for t in ts)
        got = closest_approach_m(a, b, 0.0, look, 40.0)
        assert got <= dense + 1e-6
        assert got >= dense - 40.0 * look / 4000 * 2  # within the sampling step


def test_the_higher_id_climbs_while_a_conflict_is_predicted_then_descends() -> None:
    kw = dict(min_separation_m=100.0, margin_m=250.0, offset_m=120.0, lookahead_s=50.0,
              clear_s=50.0, speed_mps=40.0)
    low, high = Avoider(0, **kw), Avoider(1, **kw)
    a = _track(0, 0.0, 0.0, 704.0, (2000.0, 0.0))
    b = _track(1, 2000.0, 0.0, 734.0, (0.0, 0.0))
    assert low.update(a, [b], 0.0) == 0.0  # the lower id holds
    assert high.update(b, [a], 0.0) == 120.0 and high.alerts == 1
    # still in conflict with the offset flown: it stays up (the test ignores its own offset)
    b_up = _track(1, 1500.0, 0.0, 854.0, (0.0, 0.0), t=12.5)
    assert high.update(b_up, [a], 12.5) == 120.0 and high.alerts == 1
    # apart: held for clear_s after the last conflict, then down
    away = _track(0, 0.0, 5000.0, 704.0, (0.0, 6000.0), t=20.0)
    assert high.update(b_up, [away], 40.0) == 120.0
    assert high.update(b_up, [_track(0, 0.0, 5000.0, 704.0, (0.0, 6000.0), t=70.0)],
                       70.0) == 0.0
    # a stale peer (no report for longer than lookahead + clear) is not predicted
    assert high.update(b, [a], 1000.0) == 0.0
