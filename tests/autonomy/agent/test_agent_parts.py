"""The agent process's pure parts, without processes or sockets: the decision trigger, the
vehicle clock, the options built from the flags, the collector policy, the intel file,
the plan conversion and the vehicle link's companion convention (over a loopback TCP
link to a scripted vehicle side)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import select
import socket
import struct
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autonomy.agent import gc_policy
from autonomy.agent.bus import AgentBus, Intake, Route
from autonomy.agent.cli import add_arguments, load_configs, options_from_args
from autonomy.agent.clock import SharedClock, VehicleClock, make_clock
from autonomy.agent.config import AgentConfig
from autonomy.agent.counters import AgentCounters, declared
from autonomy.agent.intel import prior_of
from autonomy.agent.limits import PLANE_PARAMS
from autonomy.agent.link import VehicleLink
from autonomy.agent.streams import UNREAD_STREAMS
from autonomy.agent.telemetry import Position
from autonomy.agent.trigger import CellCentres, DecisionTrigger, cell_centre
from autonomy.agent.wire import delta_looks, delta_msg, plan_msg, plan_of
from autonomy.core import grid
from autonomy.core.observations import Observations
from autonomy.core.planner import Plan, UavState
from protocol import mavlink as pm
from protocol.config import ConfigError
from protocol.errors import OutOfAreaError
from protocol.geodesy import AreaFrame
from protocol.intel import IntelReport
from protocol.keys import KeySpace, Kind
from protocol.mavlink import mavlink2
from protocol.messages import (
    AgentStatus,
    CimDelta,
    DetectorReading,
    MapDigest,
    PlanMsg,
    encode,
    no_detections,
)
from protocol.search import SearchConfig
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port

FRAME = AreaFrame(-35.3632621, 149.1652374, 584.0, 1000.0, (40, 40))
T = UavState(5, 5, 0)
T2 = UavState(5, 6, 0)


def _near(t: UavState, north_m: float, east_m: float = 0.0) -> tuple[float, float]:
    """Lat/lon ``north_m``/``east_m`` from ``t``'s cell centre."""
    n, e = FRAME.cell_to_ned(t.ix, t.iy)
    lat, lon, _ = FRAME.ned_to_latlon(float(n) + north_m, float(e) + east_m)
    return float(lat), float(lon)


def _trigger(radius_m: float = 150.0, **kw: Any) -> DecisionTrigger:
    return DecisionTrigger(FRAME, AgentConfig(**kw), radius_m)


# ------------------------------------------------------------------------------ trigger


def test_radius_and_near_miss_pass() -> None:
    tr = _trigger()  # 150 m radius, pass within 0.45 cells = 450 m
    assert tr.at_target(T, *_near(T, 100.0)) == "radius"
    assert tr.at_target(T, *_near(T, 0.0, -149.0)) == "radius"
    tr = _trigger()
    assert tr.at_target(T, *_near(T, 400.0)) is None  # closing in
    assert tr.at_target(T, *_near(T, 200.0, 100.0)) is None  # still closing in
    assert tr.at_target(T, *_near(T, -100.0, 210.0)) == "pass"  # closest was < 450 m, now away
    # moving away from a point it never came within the pass radius of is no pass
    tr = _trigger()
    assert tr.at_target(T, *_near(T, 600.0)) is None
    assert tr.at_target(T, *_near(T, 700.0)) is None
    # the previous sample counts only for the same target
    tr = _trigger()
    assert tr.at_target(T2, *_near(T, 300.0)) is None
    assert tr.at_target(T, *_near(T, 310.0)) is None
    # outside the frame's domain: no decision, and no previous distance kept
    assert tr.at_target(T, float("nan"), 0.0) is None
    assert tr.at_target(T, *_near(T, 320.0)) is None


def test_position_then_reading_is_ready_at_the_reading() -> None:
    tr = _trigger(obs_wait_wall_s=0.05)
    assert tr.on_position(T, *_near(T, 50.0), 10.0, commanding=False) is None
    assert tr.pending is None  # not commanding: no decision starts
    assert tr.on_position(T, *_near(T, 50.0), 10.0, commanding=True) == "radius"
    assert tr.pending == 10.0 and tr.wait_left_s(10.01) == pytest.approx(0.04)
    assert tr.ready(T, 0, 10.01) is None  # waiting (bounded) for the world's reading
    tr.on_own_obs(T, 1, [[T.ix, T.iy], [9, 9]], 10.02, commanding=True)
    r = tr.ready(T, 0, 10.025)
    assert r is not None and r.step == 1 and r.ready_wall == 10.02
    assert r.wait_ms == pytest.approx(20.0) and not r.obs_timed_out
    assert not r.position_timed_out
    assert tr.pending is None and tr.wait_left_s(10.03) is None
    tr.decided(T)
    assert tr.on_position(T, *_near(T, 20.0), 10.1, commanding=True) is None  # decided
    assert tr.pending is None


def test_reading_then_position_and_the_bounded_wait() -> None:
    tr = _trigger(obs_wait_wall_s=0.05)
    tr.on_own_obs(T, 0, [[T.ix, T.iy]], 5.0, commanding=True)  # a grazing pass
    assert tr.pending == 5.0
    assert tr.ready(T, 0, 5.01) is None  # the position has not reached the radius yet
    tr.on_position(T, *_near(T, 80.0), 5.02, commanding=True)
    r = tr.ready(T, 0, 5.02)
    assert r is not None and r.ready_wall == 5.02 and r.step == 0
    # a position alone: ready when the wait expires, without the reading
    tr.on_position(T2, *_near(T2, 600.0), 6.0, commanding=True)
    assert tr.on_position(T2, *_near(T2, 10.0), 6.0, commanding=True) == "radius"
    assert tr.ready(T2, 3, 6.049) is None
    r = tr.ready(T2, 3, 6.06)
    assert r is not None and r.obs_timed_out and not r.position_timed_out
    assert r.ready_wall == pytest.approx(6.05) and r.step == 3
    # a pass starts a decision too
    tr.decided(T2)
    tr.on_position(T, *_near(T, 300.0), 7.0, commanding=True)
    assert tr.on_position(T, *_near(T, -310.0), 7.1, commanding=True) == "pass"
    tr.cancel()
    assert tr.pending is None and tr.pos_reached_wall is None


def test_own_reading_stamps_are_bounded() -> None:
    tr = _trigger()
    for s in range(300):
        tr.on_own_obs(T, s, [[1, 1]], float(s), commanding=False)
    assert len(tr.own_obs_wall) <= 256 and (299, 1, 1) in tr.own_obs_wall
    assert tr.pending is None


def test_cell_centre_is_the_cells_middle() -> None:
    lat, lon = cell_centre(FRAME, T)
    assert FRAME.latlon_to_cell(lat, lon) == (T.ix, T.iy)


def test_the_cell_centre_table_equals_the_exact_conversion() -> None:
    table = CellCentres(FRAME)
    for s in (T, UavState(0, 0, 0), UavState(39, 39, 3), UavState(17, 3, 1)):
        lat, lon = table.latlon(s)
        ref = cell_centre(FRAME, s)
        assert lat == pytest.approx(ref[0], abs=1e-12)
        assert lon == pytest.approx(ref[1], abs=1e-12)
    for bad in (UavState(40, 0, 0), UavState(-1, 3, 0)):
        with pytest.raises(OutOfAreaError):
            table.latlon(bad)


# ------------------------------------------------------------------------------ clocks


def test_vehicle_clock_is_monotone_across_a_reboot() -> None:
    c = VehicleClock()
    assert c.now_s(0.0) == 0.0  # no message yet
    c.on_vehicle_ms(100_000, 1.0)
    assert c.now_s(1.5) == 100.0
    c.on_vehicle_ms(99_500, 2.0)  # a little jitter backwards is no reboot
    assert c.now_s(2.0) == 100.0 and c.reboots == 0
    c.on_vehicle_ms(2_000, 3.0)  # time_boot_ms restarted: the vehicle rebooted
    assert c.reboots == 1 and c.now_s(3.0) == 100.0
    c.on_vehicle_ms(3_000, 4.0)  # ... and the time goes on from where it was
    assert c.now_s(4.0) == pytest.approx(101.0)
    assert c.stats() == {"source": "vehicle", "reboots": 1}


def test_clock_of_the_flag() -> None:
    assert isinstance(make_clock("local"), VehicleClock)
    shared = make_clock("zenoh")
    assert isinstance(shared, SharedClock) and shared.now_s(5.0) == 0.0  # not attached
    assert shared.stats() == {"source": "zenoh", "ticks": 0, "rejected": {}}


# ------------------------------------------------------------------------------ options


def _args(*argv: str) -> argparse.Namespace:
    """``swarm agent``'s flags; ``--clock local`` unless a clock is given (the default,
    ``system``, needs a mission start)."""
    p = argparse.ArgumentParser()
    add_arguments(p)
    extra = [] if "--clock" in argv else ["--clock", "local"]
    return p.parse_args([*argv, *extra])


def test_the_default_clock_is_utc_from_the_mission_start() -> None:
    with pytest.raises(ConfigError, match="--mission-start"):
        options_from_args(_args("--instance", "0", "--clock", "system"))
    o = options_from_args(_args("--instance", "0", "--clock", "system", "--mission-start",
                                "2026-12-16T10:00:00Z"))
    assert o.clock == "system" and o.mission_start_unix_s == 1797415200.0
    c = make_clock(o.clock, o.mission_start_unix_s)
    assert c.stats() == {"source": "system", "mission_start_unix_s": 1797415200.0}
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args(["--instance", "0"]).clock == "system"


def test_options_from_flags() -> None:
    o = options_from_args(_args("--instance", "2", "--steps", "5", "--clock", "local",
                                "--agent-set", "alt_m=150", "--out", "d", "--keep-merging"))
    assert o.instance == 2 and o.sysid == 3 and o.mavlink_url == "tcp:127.0.0.1:5782"
    assert o.steps == 5 and o.clock == "local" and o.keep_merging
    assert dict(o.agent_set) == {"alt_m": "150"} and o.out_dir is not None
    assert o.intel_path is None and o.signing_key_path is None and o.mission == "default"
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.steps = 1  # type: ignore[misc]
    u = options_from_args(_args("-I", "0", "--mavlink", "udpin:0.0.0.0:14550"))
    assert u.mavlink_url == "udpin:0.0.0.0:14550"


@pytest.mark.parametrize(("argv", "field_name"), [
    (("--instance", "251"), "instance"),
    (("--instance", "-1"), "instance"),
    (("--instance", "0", "--steps", "-2"), "steps"),
    (("--instance", "0", "--mavlink", " "), "mavlink_url"),
    (("--instance", "0", "--zenoh-connect", "nonsense"), "zenoh endpoint"),
    (("--instance", "0", "--agent-set", "alt_m"), "key=value"),
])
def test_options_reject_bad_flags_by_name(argv: tuple[str, ...], field_name: str) -> None:
    with pytest.raises(ConfigError, match=field_name):
        options_from_args(_args(*argv))


@pytest.mark.parametrize(("argv", "field_name"), [
    (("--agent-set", "acceptance_radius_m=0"), "acceptance_radius_m"),
    (("--agent-set", "bogus=1"), "bogus"),
    (("--search-set", "bogus_too=1"), "bogus_too"),
    (("--scenario-set", "bogus_three=1"), "bogus_three"),
])
def test_configs_reject_bad_overrides_by_name(argv: tuple[str, ...], field_name: str) -> None:
    opts = options_from_args(_args("--instance", "0", "--scenario", "small", *argv))
    with pytest.raises(ConfigError, match=field_name):
        load_configs(opts)


def test_configs_of_the_scenario(tmp_path: Path) -> None:
    opts = options_from_args(_args("--instance", "1", "--scenario", "small",
                                   "--agent-set", "window_steps=4",
                                   "--scenario-set", "steps=77"))
    mission, cfg = load_configs(opts)
    assert mission.scenario.shape == (40, 40) and cfg.window_steps == 4
    assert mission.scenario.steps == 77
    # the copter scenario's [agent] table sets the acceptance radius; a flag still wins,
    # and so does --config's [agent] table
    mission, _ = load_configs(options_from_args(_args("--instance", "0", "--scenario",
                                                      "copter")))
    assert mission.agent.acceptance_radius_m == 21.0
    mission, _ = load_configs(options_from_args(_args(
        "--instance", "0", "--scenario", "copter", "--agent-set", "acceptance_radius_m=20")))
    assert mission.agent.acceptance_radius_m == 20.0
    (tmp_path / "a.toml").write_text("[agent]\nacceptance_radius_m = 25.0\nalt_m = 90.0\n")
    mission, cfg = load_configs(options_from_args(_args(
        "--instance", "0", "--scenario", "copter", "--config", str(tmp_path / "a.toml"))))
    assert mission.agent.acceptance_radius_m == 25.0 and cfg.alt_m == 90.0


def test_a_bad_agent_table_in_a_scenario_file_names_the_field(tmp_path: Path) -> None:
    src = (Path(__file__).parents[3] / "protocol" / "scenarios" / "small.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src + "\n[agent]\nacceptance_radius_m = -5.0\n")
    with pytest.raises(ConfigError, match="acceptance_radius_m"):
        load_configs(options_from_args(_args("--instance", "0", "--scenario", str(bad))))
    odd = tmp_path / "odd.toml"
    odd.write_text(src + "\n[agnet]\nalt_m = 100.0\n")
    with pytest.raises(ConfigError, match="unknown table"):
        load_configs(options_from_args(_args("--instance", "0", "--scenario", str(odd))))


# ------------------------------------------------------------------------------ collector


def test_collector_runs_after_decisions_and_when_idle(monkeypatch: pytest.MonkeyPatch) -> None:
    runs: list[int] = []
    monkeypatch.setattr(gc_policy.gc, "collect", lambda gen=2: runs.append(gen) or 0)
    pol = gc_policy.CollectorPolicy(0.0)
    try:
        pol.after_pass(0, 1.0)
        assert runs == []
        pol.after_pass(1, 1.1)
        assert runs == [1]  # the young generations after a decision
        pol.after_pass(1, 1.2)
        assert runs == [1]
        pol.after_pass(gc_policy.GC_FULL_EVERY, 1.3)
        assert runs == [1, 2]  # all of them every GC_FULL_EVERY decisions
        pol.after_pass(gc_policy.GC_FULL_EVERY, 1.3 + gc_policy.GC_IDLE_WALL_S)
        assert runs == [1, 2, 2]  # and after a quiet spell
    finally:
        pol.close()
    assert pol._on_gc not in gc_policy.gc.callbacks


# ------------------------------------------------------------------------------ intel, plans


def test_the_prior_of_an_intel_report() -> None:
    assert prior_of(None, (40, 40), 1000.0, SearchConfig()) is None  # uniform background
    intel = IntelReport.of([[5500.0, 5500.0], [30500.0, 20500.0]], 2000.0, 1800.0)
    prior = prior_of(intel, (40, 40), 1000.0, SearchConfig())
    assert prior is not None and prior.p.shape == (40, 40)
    assert prior.spreads is not None and prior.spreads.shape == (2, 40, 40)
    cells = prior_of(intel, (40, 40), 1000.0, SearchConfig(belief="cells"))
    assert cells is not None and cells.spreads is None


def test_looks_survive_the_wire_conversion() -> None:
    own = Observations(np.array([3, 4]), np.array([2, 2]), np.array([5, 6]), np.array([7, 8]),
                       np.array([True, False]), lr=np.array([18.0, np.nan]))
    m = delta_msg(2, 4, -1.0, own)
    assert (m.uav, m.step, m.sim_time_us) == (2, 4, 0)
    back = delta_looks(m)
    for a, b in ((back.step, own.step), (back.uav, own.uav), (back.ix, own.ix),
                 (back.iy, own.iy), (back.detected, own.detected), (back.lr, own.lr)):
        np.testing.assert_array_equal(a, b)


def test_plan_survives_the_wire_conversion() -> None:
    start = UavState(5, 5, 0)
    moves = np.array([0, 1, -1], dtype=np.int64)
    cells, heads = [], []
    x, y, h = start.ix, start.iy, start.heading
    for m in moves:
        x, y, h = (int(v) for v in grid.step(x, y, h, int(m)))
        cells.append((x, y))
        heads.append(h)
    p = Plan(uav=1, step=7, start=start, moves=moves, cells=np.array(cells, dtype=np.int64),
             headings=np.array(heads, dtype=np.int64))
    q = plan_of(plan_msg(p))
    assert (q.uav, q.step, q.start) == (1, 7, start)
    for a, b in ((q.moves, p.moves), (q.cells, p.cells), (q.headings, p.headings)):
        np.testing.assert_array_equal(a, b)


class _Taken:
    """An intake whose handlers record what they were handed, in order."""

    def __init__(self) -> None:
        self.got: list[tuple[str, Any]] = []

        def take(name: str) -> Callable[[Any, float], None]:
            return lambda msg, wall: self.got.append((name, msg))

        self.intake = Intake(
            routes={Kind.DETECT: Route(DetectorReading, take("detect")),
                    Kind.READINGS: Route(DetectorReading, take("readings")),
                    Kind.OBS: Route(CimDelta, take("obs")),
                    Kind.PLAN: Route(PlanMsg, take("plan"))},
            alive=lambda uav, alive: self.got.append(("alive", (uav, alive))),
            query=lambda q, params: self.got.append(("query", params)),
            query_done=lambda tag: self.got.append(("done", tag)))

    def names(self) -> list[str]:
        return [n for n, _ in self.got]


def test_bus_dispatch_decodes_checks_and_counts() -> None:
    keys = KeySpace("parts")
    c = AgentCounters()
    bus = AgentBus(keys, ZenohConfig(), uav=0, n_uavs=3, shape=(40, 40), counts=c.bus,
                   rejected=c.rejected)
    taken = _Taken()
    try:
        delta = CimDelta(uav=1, step=2, sim_time_us=0, obs_steps=np.array([2]),
                         cells=np.array([[5, 6]]), detected=np.array([False]))
        own_delta = CimDelta(uav=0, step=2, sim_time_us=0, obs_steps=np.array([2]),
                             cells=np.array([[5, 6]]), detected=np.array([False]))
        moves = np.array([0], dtype=np.int64)
        x, y, _ = grid.step(5, 5, 0, 0)
        plan = Plan(uav=2, step=2, start=UavState(5, 5, 0), moves=moves,
                    cells=np.array([[int(x), int(y)]], dtype=np.int64),
                    headings=np.array([0], dtype=np.int64))
        for what, key, payload in [
            ("data", "not/a/key", b""),                       # key
            ("data", keys.obs(0), encode(delta)),             # our own echo: skipped
            ("data", keys.obs(1), b"junk"),                   # undecodable
            ("data", keys.obs(2), encode(delta)),             # uav_mismatch
            ("data", keys.detect(0), encode(own_delta)),      # type
            ("data", keys.digest(1), encode(MapDigest(uav=1, step=2, digest=bytes(16)))),
            ("data", keys.obs(1), encode(delta)),
            ("data", keys.plan(2), encode(plan_msg(plan))),
            ("alive", keys.alive(7), b""),                    # uav: not in the scenario
            ("alive", keys.alive(2), b""),
            ("gone", keys.alive(2), b""),
            ("alive", keys.alive(0), b""),                    # our own token: ignored
            ("hist_done", "", 4),
        ]:
            bus._enqueue(what, key, payload)
        bus.dispatch(taken.intake)
        assert taken.names() == ["obs", "plan", "alive", "alive", "done"]
        assert taken.got[0][1] == delta and plan_of(taken.got[1][1]).step == 2
        assert taken.got[2:] == [("alive", (2, True)), ("alive", (2, False)), ("done", 4)]
        # a digest has no route in this intake: refused as of a type the key does not carry
        assert c.rejected.as_dict() == {"key": 1, "TruncatedMessageError": 1,
                                        "uav_mismatch": 1, "type": 2, "uav": 1}
        assert c.bus.msgs_received == 6 and c.bus.peers_joined == 1 and c.bus.peers_lost == 1
        assert all(declared(r) for r in c.rejected.as_dict())
    finally:
        bus.close_pipe()


def _nan_sigma(payload: bytes) -> bytes:
    """A DetectorReading's bytes with its first det_sigma_m set to NaN (CRC re-made)."""
    b = bytearray(payload)
    body = bytes(b[12:])
    # fixed part 31 bytes; then cells (n*4), det_pos (k*8), sigma (k*4)
    n = struct.unpack_from("<I", body, 21)[0]
    at = 12 + 31 + 4 * n + 8
    struct.pack_into("<f", b, at, float("nan"))
    struct.pack_into("<I", b, 8, zlib.crc32(bytes(b[:8]) + bytes(b[12:])))
    return bytes(b)


def test_bus_dispatch_of_the_detector_input() -> None:
    keys = KeySpace("parts")
    c = AgentCounters()
    bus = AgentBus(keys, ZenohConfig(), uav=0, n_uavs=3, shape=(40, 40), counts=c.bus,
                   rejected=c.rejected)
    taken = _Taken()
    try:
        good = DetectorReading(uav=0, sensor_id=1, time_us=50_000_000, p_d=0.9, p_f=0.05,
                               cells=[[3, 4], [3, 5]], det_pos_e7=[[0, 0]], det_sigma_m=[9.0],
                               det_lr=[18.0])
        far = DetectorReading(uav=0, sensor_id=1, time_us=0, p_d=0.9, p_f=0.05,
                              cells=[[45, 4]], **no_detections())
        for key, payload in [
            (keys.detect(0), encode(good)),
            (keys.detect(0), _nan_sigma(encode(good))),   # NaN on the wire
            (keys.detect(0), encode(far)),                # a cell outside the 40x40 area
            (keys.detect(1), encode(good)),               # uav 0's reading on uav 1's key
            (keys.readings(0), encode(good)),             # asked again: its own route
            (keys.readings(0), encode(far)),              # not the detector input's reasons
        ]:
            bus._enqueue("data", key, payload)
        bus.dispatch(taken.intake)
        assert taken.got == [("detect", good), ("readings", good)]
        assert c.rejected.as_dict() == {"detect_nan": 1, "detect_out_of_area": 1,
                                        "uav_mismatch": 1, "OutOfAreaCellError": 1}
    finally:
        bus.close_pipe()


# ------------------------------------------------------------------------------ vehicle link


class _Vehicle:
    """The vehicle's side of a real loopback TCP link (sysid 1, the autopilot component)."""

    def __init__(self) -> None:
        self.port = free_tcp_port()
        self.conn = pm.MavConnection(f"tcpin:127.0.0.1:{self.port}",
                                     pm.MavLink(1, pm.AUTOPILOT_COMPONENT, name="vehicle"))
        self.last: list[Any] = []  # what heard() read last

    def say(self, link: VehicleLink, wall: float, until: Callable[[], bool], *msgs: Any) -> None:
        """Send ``msgs``; ``link`` reads (its poll at ``wall``) until ``until()`` holds."""
        deadline = time.monotonic() + 5.0
        while not self.conn.send(msgs[0]):  # the link's connection is accepted on demand
            assert time.monotonic() < deadline, "the link did not connect"
            self.conn.recv(0.01)
        for m in msgs[1:]:
            assert self.conn.send(m)
        while not until():
            assert time.monotonic() < deadline, "the link did not act on the messages"
            fd = link.fileno()
            if fd is not None:
                select.select([fd], [], [], 0.01)
            link.poll(wall)

    def heard(self, n: int) -> list[str]:
        """The types of the next ``n`` messages from the link (waits up to 5 s)."""
        out: list[Any] = []
        deadline = time.monotonic() + 5.0
        while len(out) < n and time.monotonic() < deadline:
            out += self.conn.recv(0.02)
        assert len(out) >= n, [m.get_type() for m in out]
        self.last = out
        return [m.get_type() for m in out]

    def quiet(self) -> bool:
        """Nothing more from the link within 0.1 s."""
        return not self.conn.recv(0.1)


def _hb(armed: bool, mode: int) -> Any:
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode,
        mavlink2.MAV_STATE_ACTIVE, 3)


def test_a_udpin_link_waits_for_the_vehicle_without_losing_it() -> None:
    """``udpin`` before the vehicle's first HEARTBEAT is waiting, not a lost link: no
    reconnect loop; the first HEARTBEAT links it."""

    c = AgentCounters()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    cfg = AgentConfig()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", cfg, uav=0, sysid=1, counters=c,
                       on_position=lambda p: None, on_pause=lambda: None)
    try:
        link.connect(0.0)
        for k in range(1, 5):  # polls well past the HEARTBEAT timeout
            link.poll(k * (cfg.link_timeout_wall_s + 1.0))
        assert c.link.link_losses == 0 and c.link.connects == 1
        assert link.status == AgentStatus.NO_LINK and not link.telemetry.fresh
        veh = pm.MavConnection(f"udpout:127.0.0.1:{port}",
                               pm.MavLink(1, pm.AUTOPILOT_COMPONENT, name="vehicle"))
        try:
            deadline = time.monotonic() + 5.0
            while not link.telemetry.heard:
                assert time.monotonic() < deadline, "the HEARTBEAT did not arrive"
                veh.send(_hb(False, 0))
                select.select([link.fileno()], [], [], 0.05)
                link.poll(30.0)
            assert link.status == AgentStatus.WAITING and c.link.link_losses == 0
        finally:
            veh.close()
    finally:
        link.close()


def _ack_streams(veh: _Vehicle, link: VehicleLink, c: AgentCounters, n: int,
                 result: int = mavlink2.MAV_RESULT_ACCEPTED, *, last: bool = True) -> None:
    """ACK the link's stream requests one by one (the first already heard), ``n`` in all."""
    for k in range(n):
        if k:
            assert veh.heard(1) == ["COMMAND_LONG"]
        assert veh.last[-1].command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
        done = c.streams.streams_asked + c.streams.streams_quieted + c.streams.streams_refused
        veh.say(link, 0.1, lambda d=done: c.streams.streams_asked + c.streams.streams_quieted
                + c.streams.streams_refused > d,
                mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                     result, 0, 0, 255, 0))
    assert link.streams.done == last


def test_link_asks_for_what_it_reads_and_turns_off_the_rest() -> None:
    """At a new link: GLOBAL_POSITION_INT at position_rate_hz and MISSION_CURRENT at 1 Hz,
    then each unread stream off, one request per ACK; a refusal is said by STATUSTEXT; a
    reboot (time_boot_ms back) asks again."""
    c = AgentCounters()
    veh = _Vehicle()
    link = VehicleLink(f"tcp:127.0.0.1:{veh.port}", AgentConfig(position_rate_hz=5.0), uav=0,
                       sysid=1, counters=c, on_position=lambda _p: None, on_pause=lambda: None)
    try:
        link.connect(0.0)
        veh.say(link, 0.1, lambda: link.telemetry.fresh, _hb(False, 0))
        assert veh.heard(1 + len(PLANE_PARAMS) + 1)[-1] == "COMMAND_LONG"
        first = veh.last[-1]
        assert (first.param1, first.param2) == (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                                 200_000.0)  # 5 Hz
        _ack_streams(veh, link, c, 2, last=False)
        assert veh.last[-1].param1 == mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT
        # ... then each unread stream off; the vehicle refuses the first
        assert veh.heard(1) == ["COMMAND_LONG"] and veh.last[-1].param2 == -1.0
        veh.say(link, 0.1, lambda: c.streams.streams_refused == 1,
                mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                     mavlink2.MAV_RESULT_FAILED, 0, 0, 255, 0))
        assert sorted(veh.heard(2)) == ["COMMAND_LONG", "STATUSTEXT"]  # said, and the next
        assert "refused" in pm.text_of(next(m.text for m in veh.last
                                            if m.get_type() == "STATUSTEXT"))
        _ack_streams(veh, link, c, len(UNREAD_STREAMS) - 1)
        assert (c.streams.streams_asked, c.streams.streams_quieted) == (
            2, len(UNREAD_STREAMS) - 1)
        assert veh.quiet()
        # an unanswered request is sent again after the ACK timeout
        pos = mavlink2.MAVLink_global_position_int_message(90_000, 0, 0, 0, 0, 0, 0, 0, 0)
        veh.say(link, 0.2, lambda: link.streams._last_boot_ms == 90_000, pos)
        rebooted = mavlink2.MAVLink_global_position_int_message(3_000, 0, 0, 0, 0, 0, 0, 0, 0)
        veh.say(link, 0.3, lambda: c.streams.streams_reasked == 1, rebooted)
        assert veh.heard(1) == ["COMMAND_LONG"]  # the position stream asked again
        link.poll(0.3 + AgentConfig().ack_timeout_wall_s + 0.01)
        assert veh.heard(1) == ["COMMAND_LONG"] and veh.last[-1].param1 == 33  # a retry
    finally:
        link.close()
        veh.conn.close()


def test_link_commands_only_while_a_fresh_heartbeat_says_armed_and_guided() -> None:
    c = AgentCounters()
    positions: list[Position] = []
    pauses: list[bool] = []
    veh = _Vehicle()
    cfg = AgentConfig(quiet_streams=False)  # the stream requests: test_link_asks_for_*
    link = VehicleLink(f"tcp:127.0.0.1:{veh.port}", cfg, uav=0, sysid=1, counters=c,
                       on_position=positions.append, on_pause=lambda: pauses.append(True))
    try:
        link.connect(0.0)
        assert link.conn is not None and c.link.connects == 1
        act = link.action
        act.set_target((-35.3, 149.2), 40.0)
        veh.say(link, 0.1, lambda: link.telemetry.fresh, _hb(False, 0))  # linked, disarmed
        assert link.status == AgentStatus.WAITING and not link.commanding
        # "linked ...", the plane's parameters it depends on, the first stream request
        n = 1 + len(PLANE_PARAMS) + 1
        assert veh.heard(n) == (["STATUSTEXT"] + ["PARAM_REQUEST_READ"] * len(PLANE_PARAMS)
                                + ["COMMAND_LONG"])
        _ack_streams(veh, link, c, 2)  # its position and MISSION_CURRENT: both accepted
        assert not act.send_setpoint(0.1, 1.0)  # disarmed: nothing
        act.maybe_resend(5.0, 50.0)
        assert veh.quiet()
        # armed + GUIDED, but no parameters yet: still waiting (and asking again)
        veh.say(link, 1.2, lambda: link.telemetry.armed, _hb(True, 15))
        assert link.status == AgentStatus.WAITING
        assert not link.commanding
        assert veh.heard(len(PLANE_PARAMS)) == ["PARAM_REQUEST_READ"] * len(PLANE_PARAMS)
        values = [mavlink2.MAVLink_param_value_message(name.encode(), v, 9, 20, i)
                  for i, (name, v) in enumerate(zip(PLANE_PARAMS, (20, 60, 40, 150, 100),
                                                    strict=True))]
        # a malformed value (NaN) is ignored and counted, not taken as a limit
        nan = mavlink2.MAVLink_param_value_message(b"AIRSPEED_MAX", math.nan, 9, 20, 1)
        veh.say(link, 1.25, lambda: c.link.params_rejected == 1, nan)
        assert "AIRSPEED_MAX" not in link.telemetry.params
        veh.say(link, 1.3, lambda: link.telemetry.params_done, *values)
        assert link.telemetry.params == dict(zip(PLANE_PARAMS, (20, 60, 40, 150, 100),
                                                 strict=True))
        # armed + GUIDED (Plane) but still on the ground: no command before the take-off
        ground = mavlink2.MAVLink_global_position_int_message(
            4000, -353000000, 1492000000, 586_000, 2_000, 0, 0, 0, 0)
        veh.say(link, 1.35, lambda: len(positions) == 1, _hb(True, 15), ground)
        assert not link.commanding and link.status == AgentStatus.WAITING
        veh.say(link, 1.4, lambda: link.commanding, mavlink2.MAVLink_global_position_int_message(
            4500, -353000000, 1492000000, 700_000, 116_000, 0, 0, 0, 0))  # airborne
        assert link.commanding and link.status == AgentStatus.SEARCHING and c.link.resumes == 1
        positions.clear()
        assert veh.heard(1) == ["STATUSTEXT"]
        act.maybe_resend(1.4, 2.0)  # commanding started: the target at once
        # a plane's guided point is DO_REPOSITION (COMMAND_INT), then the paced speed
        assert veh.heard(2) == ["COMMAND_INT", "COMMAND_LONG"]
        rep, speed = veh.last
        assert rep.command == mavlink2.MAV_CMD_DO_REPOSITION and rep.x == -353000000
        assert not int(rep.param2) & mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        assert speed.command == mavlink2.MAV_CMD_DO_CHANGE_SPEED and speed.param2 == 40.0
        act.maybe_resend(1.5, 10.0)  # no periodic re-send for a plane; ACKs not yet overdue
        assert veh.quiet()
        act.maybe_resend(1.95, 11.0)  # both ACKs overdue (0.5 s): both sent again
        assert sorted(veh.heard(2)) == ["COMMAND_INT", "COMMAND_LONG"]
        assert c.acks.ack_retries == 2
        ok = mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_DO_REPOSITION,
                                                  mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
        deny = mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_DO_CHANGE_SPEED,
                                                    mavlink2.MAV_RESULT_FAILED, 0, 0, 1, 191)
        veh.say(link, 2.0, lambda: c.action.speed_refused == 1, ok, deny, deny)
        assert c.acks.commands_refused == 1 and veh.heard(1) == ["STATUSTEXT"]  # said once
        act.maybe_resend(5.0, 50.0)  # nothing waits for an ACK any more
        assert veh.quiet() and c.acks.ack_lost == 0
        veh.say(link, 2.1, lambda: bool(positions), mavlink2.MAVLink_global_position_int_message(
            5000, -353000000, 1492000000, 704_000, 120_000, 0, 0, 0, 0))
        assert [(p.lat_deg, p.rel_alt_m, p.time_boot_ms) for p in positions] == [
            (-35.3, 120.0, 5000)]
        veh.say(link, 2.2, lambda: not link.commanding, _hb(True, 12))  # LOITER: pilot took over
        assert not link.commanding and link.status == AgentStatus.PAUSED and pauses == [True]
        assert veh.heard(1) == ["STATUSTEXT"]
        assert not act.send_setpoint(2.3, 23.0)
        act.maybe_resend(3.0, 30.0)
        assert veh.quiet()
        link.poll(2.2 + AgentConfig().link_timeout_wall_s + 0.1)  # no HEARTBEAT: link lost
        assert link.conn is None and link.status == AgentStatus.NO_LINK
        assert c.link.link_losses == 1 and not link.telemetry.fresh and pauses == [True]
        assert link.next_connect_wall > 2.2
    finally:
        link.close()
        veh.conn.close()


def test_one_agent_per_checkpoint_sends_the_map_in_turn_at_most_the_blocks_asked() -> None:
    from autonomy.agent.bus import sends_map
    from autonomy.core.merge import Checkpoint
    from protocol.messages import decode

    # checkpoints every 10 steps, 12 agents: checkpoint k's map comes from agent k mod 12
    senders = [[u for u in range(12) if sends_map(step, 10, u, 12)] for step in
               range(0, 300, 10)]
    assert senders == [[k % 12] for k in range(30)]
    keys = KeySpace("parts")
    c = AgentCounters()
    bus = AgentBus(keys, ZenohConfig(), uav=0, n_uavs=3, shape=(80, 80), counts=c.bus,
                   rejected=c.rejected)
    sent: list[bytes] = []
    bus.pub = {Kind.DIGEST: type("P", (), {"put": lambda _s, b: sent.append(b)})()}
    try:
        p = np.full((80, 80), 1.0 / 6400)
        cp = Checkpoint(step=10, p=p, digest="", wire_digest=bytes(16))
        bus.publish_digest(cp, 40)
        bus.publish_digest(cp)
        with_map, without = (decode(b) for b in sent)
        assert with_map.coarse.shape == (40, 40) and without.coarse is None
        assert len(sent[1]) < 64 < 6400 < len(sent[0])  # 40 x 40 float32 blocks
    finally:
        bus.close_pipe()
