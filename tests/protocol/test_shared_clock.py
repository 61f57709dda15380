"""The swarm-wide clock over real Zenoh sessions on loopback (explicit tcp endpoints)."""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from protocol.clock import ScaledClock
from protocol.errors import ClockError
from protocol.keys import KeySpace
from protocol.messages import ClockHold, ClockTick, HoldReason, decode, encode
from protocol.shared_clock import ClockFollower, ClockMaster
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port, loopback_endpoint, open_session

KEYS = KeySpace("clocktest")


def measure_tracking(
    master: ClockMaster, follower: ClockFollower, duration_wall_s: float, period_wall_s: float
) -> dict[str, float]:
    """Sample ``follower.now_s() - master.now_s()`` for ``duration_wall_s``.

    Returns ``{"n", "mean_s", "max_abs_s", "p99_abs_s"}`` in sim seconds. Both clocks
    must be in this process (a loopback measurement across two Zenoh sessions).
    """
    errs: list[float] = []
    stop = threading.Event()
    t_end = time.monotonic() + duration_wall_s
    while time.monotonic() < t_end:
        m = master.now_s()
        f = follower.now_s()
        m2 = master.now_s()
        errs.append(f - 0.5 * (m + m2))
        stop.wait(period_wall_s)
    errs_abs = sorted(abs(e) for e in errs)
    n = len(errs)
    return {
        "n": float(n),
        "mean_s": sum(errs) / n if n else math.nan,
        "max_abs_s": errs_abs[-1] if n else math.nan,
        "p99_abs_s": errs_abs[min(n - 1, int(0.99 * n))] if n else math.nan,
    }



@pytest.fixture()
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    ep = loopback_endpoint(free_tcp_port())
    a = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
    b = open_session(
        ZenohConfig(mode="peer", connect=(ep,), multicast_scouting=False, require_connect=True)
    )
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def _wait(pred, timeout_s: float) -> bool:
    """Wait (on an event, never a bare sleep) until ``pred()`` is true."""
    ev = threading.Event()
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        ev.wait(0.005)
    return bool(pred())


def _pair(sessions, speedup: float, *, lockstep: bool = False, max_hold_wall_s: float = 2.0):
    a, b = sessions
    master = ClockMaster(
        a, KEYS, ScaledClock(speedup, max_hold_wall_s=max_hold_wall_s), lockstep=lockstep
    ).start()
    follower = ClockFollower(b, KEYS, uav=3, max_hold_wall_s=max_hold_wall_s)
    assert follower.wait_started(5.0), "no clock tick reached the follower"
    return master, follower


@pytest.mark.parametrize("speedup,tol_s", [(20.0, 0.1), (100.0, 0.5)])
def test_follower_tracks_master(sessions, speedup: float, tol_s: float) -> None:
    master, follower = _pair(sessions, speedup)
    try:
        # let it settle a few ticks, then measure for 1 s wall
        assert follower.sleep_until(master.now_s() + 0.1 * speedup)
        m = measure_tracking(master, follower, 1.0, 0.002)
        print(f"speedup {speedup}: follower - master error {m}")
        assert m["n"] > 100
        # tolerance = measured worst case on this machine x ~5 (see the report)
        assert m["max_abs_s"] < tol_s, m
        assert follower.speedup == speedup
        assert not follower.lockstep
    finally:
        follower.close()
        master.close()


def test_follower_is_monotonic_and_zero_before_first_tick(sessions) -> None:
    a, b = sessions
    follower = ClockFollower(b, KEYS, uav=1)
    try:
        assert follower.now_s() == 0.0
        assert not follower.started
        stop = threading.Event()
        stop.set()
        assert follower.sleep_until(1.0, stop) is False  # waits (stopped), does not return True
        master = ClockMaster(a, KEYS, ScaledClock(100.0)).start()
        try:
            assert follower.wait_started(5.0)
            last = -1.0
            t_end = time.monotonic() + 0.5
            n = 0
            while time.monotonic() < t_end:
                v = follower.now_s()
                assert v >= last
                last = v
                n += 1
            assert n > 1000 and last > 10.0
            # a tick behind what the follower has returned never moves it back
            pub = a.declare_publisher(KEYS.clock())
            before = follower.now_s()
            pub.put(encode(ClockTick(seq=10**9, sim_time_us=0, speedup=100.0)))
            assert _wait(lambda: follower.ticks > 0, 1.0)
            assert follower.now_s() >= before
            pub.undeclare()
        finally:
            master.close()
    finally:
        follower.close()


def test_sleep_until_wakes_at_sim_time(sessions) -> None:
    master, follower = _pair(sessions, 50.0)
    try:
        target = follower.now_s() + 5.0  # 0.1 s wall
        t0 = time.monotonic()
        assert follower.sleep_until(target)
        wall = time.monotonic() - t0
        assert follower.now_s() >= target
        assert master.now_s() >= target - 0.5
        assert wall < 1.0
    finally:
        follower.close()
        master.close()


def test_remote_hold_freezes_master_and_follower(sessions) -> None:
    master, follower = _pair(sessions, 50.0, lockstep=True, max_hold_wall_s=5.0)
    try:
        assert _wait(lambda: follower.lockstep, 2.0)
        follower.hold("decision")
        frozen_f = follower.now_s()
        # the master hears the hold and reports itself paused
        assert _wait(lambda: master.clock.held, 2.0), "master did not get the hold"
        assert _wait(lambda: follower._tick is not None and follower._tick.paused, 2.0)
        m1, f1 = master.now_s(), follower.now_s()
        assert f1 == frozen_f  # frozen locally at once
        # ten more (paused) ticks = 0.2 s wall = 10 s sim if the clock were running
        n0 = follower.ticks
        assert _wait(lambda: follower.ticks >= n0 + 10, 2.0)
        assert master.now_s() == m1
        assert follower.now_s() == f1
        assert abs(m1 - f1) < 0.5
        follower.release("decision")
        assert _wait(lambda: not master.clock.held, 2.0)
        assert _wait(lambda: follower.now_s() > f1 + 1.0, 2.0)
        st = master.stats()
        assert st["remote_holds"] == 1 and st["remote_releases"] == 1
        assert st["hold_timeouts"] == 0
    finally:
        follower.close()
        master.close()


def test_hold_times_out_and_is_counted(sessions) -> None:
    master, follower = _pair(sessions, 50.0, lockstep=True, max_hold_wall_s=0.3)
    try:
        follower.hold("decision")
        assert follower.held
        assert _wait(lambda: master.clock.held, 2.0)
        t_held = time.monotonic()
        # nobody releases: the master drops the hold after max_hold_wall_s and counts it
        assert _wait(lambda: master.hold_timeouts == 1, 3.0)
        assert time.monotonic() - t_held >= 0.25
        assert _wait(lambda: not master.clock.held, 1.0)
        st = master.stats()
        assert st["hold_timeouts"] == 1
        assert st["hold_timeouts_by_uav"] == {"3": 1}
        # the follower's own freeze has the same bound, so it runs again too
        f0 = follower.now_s()
        assert _wait(lambda: follower.now_s() > f0 + 1.0, 2.0)
        assert follower.local_hold_timeouts == 1
        assert not follower.held  # what a vehicle checks to report its own timeout
        follower.release("decision")  # a late release is harmless
        n0 = follower.ticks
        assert _wait(lambda: follower.ticks >= n0 + 3, 2.0)
        assert master.hold_timeouts == 1 and not master.clock.held
    finally:
        follower.close()
        master.close()


def test_holds_ignored_without_lockstep(sessions) -> None:
    master, follower = _pair(sessions, 50.0, lockstep=False)
    try:
        follower.hold("decision")
        assert _wait(lambda: master.stats()["ignored_holds"] == 1, 2.0)
        assert not master.clock.held
        follower.release("decision")
    finally:
        follower.close()
        master.close()


def test_bad_hold_messages_are_counted_and_survived(sessions) -> None:
    a, b = sessions
    master = ClockMaster(a, KEYS, ScaledClock(20.0), lockstep=True, uav_ids=[2, 5]).start()
    ticks: queue.Queue[ClockTick] = queue.Queue()
    sub = b.declare_subscriber(
        KEYS.clock(), lambda s: ticks.put(decode(s.payload.to_bytes()))  # type: ignore[arg-type]
    )
    try:
        assert isinstance(ticks.get(timeout=5.0), ClockTick)
        b.put(KEYS.clock_hold(2), b"garbage")
        b.put(KEYS.clock_hold(2), encode(ClockTick(seq=1, sim_time_us=0, speedup=1.0)))
        b.put(KEYS.clock_hold(2), encode(ClockHold(uav=5, hold=True, sim_time_us=0,
                                                    reason=HoldReason.DECISION)))
        b.put(KEYS.clock_hold(9), encode(ClockHold(uav=9, hold=True, sim_time_us=0,
                                                    reason=HoldReason.DECISION)))
        assert _wait(lambda: sum(master.rejected.values()) == 4, 2.0), master.rejected
        assert master.rejected == {"decode": 1, "wrong_type": 1, "key_mismatch": 1,
                                   "unknown_uav": 1}
        assert not master.clock.held
        # still ticking
        while not ticks.empty():
            ticks.get_nowait()
        assert isinstance(ticks.get(timeout=1.0), ClockTick)
    finally:
        sub.undeclare()
        master.close()


def test_follower_without_uav_cannot_hold(sessions) -> None:
    follower = ClockFollower(sessions[1], KEYS)
    try:
        with pytest.raises(ClockError):
            follower.hold("x")
    finally:
        follower.close()


def test_follower_stops_when_master_goes_silent(sessions) -> None:
    a, b = sessions
    master = ClockMaster(a, KEYS, ScaledClock(100.0)).start()
    follower = ClockFollower(b, KEYS, uav=0, max_extrapolate_wall_s=0.2)
    try:
        assert follower.wait_started(5.0)
        v0 = follower.now_s()
        master.close()
        # extrapolation is capped at 0.2 s wall (20 s sim) past the last tick: it stops
        seen: list[float] = []

        def stopped() -> bool:
            seen.append(follower.now_s())
            return len(seen) > 20 and seen[-1] == seen[-20]

        assert _wait(stopped, 3.0)
        assert seen[-1] <= v0 + 0.25 * 100.0
    finally:
        follower.close()
        master.close()


_FOLLOWER_CHILD = r"""
import sys
from protocol.keys import KeySpace
from protocol.zenoh_cfg import ZenohConfig, open_session
from protocol.shared_clock import ClockFollower

s = open_session(ZenohConfig(mode="peer", connect=(sys.argv[1],), multicast_scouting=False,
                             require_connect=True))
f = ClockFollower(s, KeySpace(sys.argv[2]), uav=0)
ok = f.wait_started(10.0)
qq = s.declare_queryable(sys.argv[2] + "/now", lambda q: q.reply(q.key_expr,
                                                                   repr(f.now_s()).encode()))
print("ready" if ok else "no tick", flush=True)
sys.stdin.readline()
qq.undeclare()
f.close()
s.close()
"""


@pytest.mark.parametrize("speedup", [20.0, 100.0])
def test_follower_in_another_process_tracks_master(speedup: float) -> None:
    """Ask a follower in a child process for its time; compare with the master's."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    ep = loopback_endpoint(free_tcp_port())
    s = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
    master = ClockMaster(s, KEYS, ScaledClock(speedup)).start()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    p = subprocess.Popen([sys.executable, "-c", _FOLLOWER_CHILD, ep, KEYS.mission],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    try:
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: lines.put(p.stdout.readline()), daemon=True).start()  # type: ignore[union-attr]
        assert lines.get(timeout=30.0).strip() == "ready"
        errs: list[float] = []
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end and len(errs) < 400:
            a = master.now_s()
            w0 = time.monotonic()
            replies = s.get(KEYS.mission + "/now", timeout=1.0)
            vals = [float(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
            rtt = time.monotonic() - w0
            b = master.now_s()
            if vals and rtt < 0.002:  # keep the samples whose own timing is sharp
                errs.append(vals[0] - 0.5 * (a + b))
        assert len(errs) > 50
        ae = sorted(abs(e) for e in errs)
        p50, p99 = ae[len(ae) // 2], ae[int(0.99 * (len(ae) - 1))]
        print(f"speedup {speedup}: cross-process |error| p50 {p50:.4f} s, p99 {p99:.4f} s, "
              f"max {ae[-1]:.4f} s sim (n={len(ae)})")
        # measured here: p50 2.4 ms (20x) / 17 ms (100x), i.e. ~0.15 ms of wall latency
        assert p50 < 2e-3 * speedup, (p50, p99)
    finally:
        if p.poll() is None:
            p.stdin.write("\n")  # type: ignore[union-attr]
            p.stdin.flush()  # type: ignore[union-attr]
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
        master.close()
        s.close()
