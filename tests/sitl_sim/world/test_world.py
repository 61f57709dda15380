"""The world: the pure sensing/scoring model, the Zenoh process, and ``swarm world``."""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import zenoh

from protocol.clock import ScaledClock
from protocol.config import ConfigError, load
from protocol.keys import KeySpace
from protocol.messages import DetectorReading, MapDigest, VehicleTruth, decode, encode
from protocol.mission import ScenarioConfig, decision_step, load_scenario, resolve_search
from protocol.zenoh_cfg import ZenohConfig, free_tcp_port, loopback_endpoint, open_session
from sitl_sim import fastsim
from sitl_sim.truth.draw import intel_of, make_world
from sitl_sim.world.model import TruthSample, WorldConfig, WorldModel
from sitl_sim.world.process import WorldProcess
from sitl_sim.world.record import FileRecord

REPO = Path(__file__).resolve().parents[3]
ALT_M = 584.0 + 120.0  # 120 m above the default origin altitude


def _small(**over: object) -> ScenarioConfig:
    """A fixed 24 x 24 world (independent of edits to the bundled ``small``)."""
    base = {"grid": [24, 24], "n_targets": 6, "n_uavs": 2, "steps": 150}
    return load_scenario("small", {**base, **over})


def _sample(w: WorldModel, uav: int, north: float, east: float, t: float, *, now: float | None
            = None, armed: bool = True, alt: float = ALT_M, course: float = 0.0):
    lat, lon, _ = w.frame.ned_to_latlon(north, east)
    return w.on_truth(uav, t, float(lat), float(lon), alt, armed=armed,
                      now_s=t if now is None else now, course_deg=course, groundspeed_mps=40.0)


def _centre(w: WorldModel, ix: int, iy: int) -> tuple[float, float]:
    n, e = w.frame.cell_to_ned(ix, iy)
    return float(n), float(e)


# --------------------------------------------------------------------------- pure model


def test_trigger_once_per_cell_visit_and_rearm() -> None:
    sc = _small()
    w = WorldModel(sc, 1)
    r = w.acceptance_radius_m
    events = []
    # fly north along column 5 at 40 m/s, 0.5 s samples, from cell (5, 0)'s centre
    t = 0.0
    while t <= 4 * 25.0:
        ev = _sample(w, 0, 500.0 + 40.0 * t, 5500.0, t)
        if ev is not None:
            events.append(ev)
        t += 0.5
    assert [e.cell for e in events] == [(5, 0), (5, 1), (5, 2), (5, 3), (5, 4)]
    # each fires on entering the disk: at distance r before the centre
    for e in events[1:]:
        n_c, _ = _centre(w, *e.cell)
        t_enter = (n_c - r - 500.0) / 40.0
        assert t_enter <= e.sim_time_s < t_enter + 0.5
        assert e.step == decision_step(e.sim_time_s, sc.step_s) == math.floor(e.sim_time_s / 25)
        assert e.cells.tolist() == [list(e.cell)]
    # loitering around a centre inside the disk: no repeat
    n_c, e_c = _centre(w, 5, 4)
    assert all(_sample(w, 0, n_c + 100 * math.cos(a), e_c + 100 * math.sin(a), 101 + a) is None
               for a in np.linspace(0, 6, 20))
    # leaving the disk and coming back: re-armed, one more reading
    assert _sample(w, 0, n_c + 300, e_c, 110.0) is None
    again = _sample(w, 0, n_c + 10, e_c, 120.0)
    assert again is not None and again.cell == (5, 4)
    assert w.readings == 6 and w.rejected == {}


def test_no_sensing_when_disarmed_or_low() -> None:
    w = WorldModel(_small(), 1)
    n, e = _centre(w, 3, 3)
    assert _sample(w, 0, n, e, 1.0, armed=False) is None
    assert _sample(w, 0, n, e, 2.0, alt=584.0 + 5.0) is None  # below min_sense_alt_m
    assert _sample(w, 0, n, e, 3.0) is not None  # and it did not latch meanwhile
    assert w.readings == 1


def test_bad_samples_are_rejected_and_counted() -> None:
    w = WorldModel(_small(), 1)
    n, e = _centre(w, 2, 2)
    assert w.on_truth(7, 1.0, -35.3, 149.2, ALT_M, armed=True, now_s=1.0) is None
    assert w.on_truth(0, 1.0, math.nan, 149.2, ALT_M, armed=True, now_s=1.0) is None
    assert w.on_truth(0, 1.0, -35.3, 149.2, ALT_M, armed=True, now_s=1.0,
                      groundspeed_mps=1e5) is None
    assert _sample(w, 0, -500.0, e, 1.0) is None  # south of the area
    assert _sample(w, 0, n, e, 5.0) is not None
    assert _sample(w, 0, n + 400, e, 4.0) is None  # older than the last sample
    assert dict(w.rejected) == {"unknown_uav": 1, "invalid": 2, "out_of_area": 1, "stale": 1}
    assert w.samples == 1 and w.readings == 1
    assert w.report()["rejected_total"] == 5


def test_a_position_half_a_world_away_is_rejected_alone() -> None:
    """A vehicle's position before its first fix (ArduPilot dead-reckons from lat 0, lon 0)
    cannot be put in the area's frame: only that sample is rejected, not its batch."""
    w = WorldModel(_small(), 1)
    n, e = _centre(w, 2, 2)
    lat, lon, _ = w.frame.ned_to_latlon(n, e)
    far = TruthSample(1, 1.0, 0.0003, -0.00007, 0.1, False)
    good = TruthSample(0, 1.0, float(lat), float(lon), ALT_M, True, 0.0, 40.0)
    out = w.on_truths([far, good], 1.0)
    assert out[0] is None and out[1] is not None and out[1].cell == (2, 2)
    assert dict(w.rejected) == {"invalid": 1} and w.samples == 1


def test_batch_equals_one_by_one() -> None:
    sc = _small()
    a, b = WorldModel(sc, 3), WorldModel(sc, 3)  # uav ids 0, 1
    rng = np.random.default_rng(1)
    samples = []
    for i in range(400):
        u = int(rng.integers(0, 3))  # uav 2 is unknown
        n, e = rng.uniform(-300, 24_300, size=2)  # some outside the area
        lat, lon, _ = a.frame.ned_to_latlon(n, e)
        t = i * 0.5 - (3.0 if i % 37 == 0 else 0.0)  # a few stale ones
        samples.append(TruthSample(u, t, float(lat), float(lon), ALT_M, bool(i % 11), 90.0,
                                   40.0 if i % 53 else math.nan))
    one = [a.on_truth(*s[:5], armed=s.armed, now_s=s.t_s + 0.1, course_deg=s.course_deg,
                      groundspeed_mps=s.groundspeed_mps) for s in samples]
    assert set(a.rejected) == {"unknown_uav", "out_of_area", "stale", "invalid"}
    assert a.readings > 10
    # batches of 64 with one now_s each: the same visits and rejections (stamps may
    # differ since a batch shares one now_s)
    batch: list = []
    for k in range(0, len(samples), 64):
        chunk = samples[k : k + 64]
        batch += b.on_truths(chunk, chunk[-1].t_s + 0.1)
    assert [e and e.cell for e in batch] == [e and e.cell for e in one]
    assert b.rejected == a.rejected and b.readings == a.readings
    assert b.separation.min_m == pytest.approx(a.separation.min_m)


def test_the_area_origin_is_the_scenarios() -> None:
    """One origin: the world's frame is the scenario's (no copy of its own)."""
    sc = _small(origin_lat_deg=47.5, origin_lon_deg=8.25, origin_alt_m=410.0)
    w = WorldModel(sc, 3)
    assert (w.frame.lat0_deg, w.frame.lon0_deg, w.frame.alt0_m) == sc.origin
    assert intel_of(sc, 3).origin == (47.5, 8.25, 410.0)
    assert not {"lat0_deg", "lon0_deg", "alt0_m"} & {f.name for f in fields(WorldConfig)}
    n, e = _centre(w, 3, 4)
    # min_sense_alt_m is above the scenario's origin altitude: 120 m above 410 m senses
    assert _sample(w, 0, n, e, 1.0, alt=410.0 + 120.0) is not None
    assert _sample(w, 1, n, e, 1.0, alt=410.0 + 5.0) is None


def test_radius_must_be_below_half_a_cell() -> None:
    with pytest.raises(ConfigError, match="acceptance_radius_m"):
        WorldModel(_small(), 0, acceptance_radius_m=600.0)


def test_targets_match_the_fast_sim_whatever_the_clock_increments() -> None:
    sc = _small()
    targets, report, rng_t, _ = make_world(sc, 11)
    w = WorldModel(sc, 11)
    np.testing.assert_array_equal(w.report_xy_m, report)
    rng = np.random.default_rng(0)
    t = 0.0
    for k in range(1, 41):  # 1000 s, with many heading changes and reflections
        while t < k * sc.step_s:
            t = min(t + float(rng.uniform(0.01, 3.0)), k * sc.step_s)
            w.advance(t)
        targets.advance(sc.step_s, rng_t)
        np.testing.assert_allclose(w.targets.pos_m, targets.pos_m, atol=1e-6)
    tracks = w.report()["target_tracks"]
    assert len(tracks["t_s"]) == 41 and tracks["t_s"][-1] == pytest.approx(40 * sc.step_s)


def test_scores_equal_the_fast_sim_on_its_own_trajectories(tmp_path: Path) -> None:
    """Fly the fast sim's cell trajectories through the world: same curves, exactly.

    With the UAVs' samples arriving in id order at each step, the world draws the sensor
    stream in the fast sim's order, so even the noise matches. A second world keeps its
    run record in a file (as ``swarm world`` does): the same report, to the byte.
    """
    sc = _small(n_uavs=2, steps=120)
    res = fastsim.run("greedy", sc, resolve_search(sc), 5)
    assert res.targets_found[-1] >= 1  # a run where something is found
    rec = FileRecord(tmp_path / "rec.jsonl")
    w = WorldModel(sc, 5)
    wf = WorldModel(sc, 5, record=rec)
    step_s = sc.step_s
    for k in range(sc.steps):
        for u in range(2):
            n, e = _centre(w, *res.trajectories[u, k])
            ev = _sample(w, u, n, e, k * step_s)
            assert ev is not None and ev.step == k
            _sample(wf, u, n, e, k * step_s)
        for u in range(2):  # half way to the next centre: leaves the disk, re-arms
            n0, e0 = _centre(w, *res.trajectories[u, k])
            n1, e1 = _centre(w, *res.trajectories[u, k + 1])
            _sample(w, u, (n0 + n1) / 2, (e0 + e1) / 2, (k + 0.5) * step_s)
            _sample(wf, u, (n0 + n1) / 2, (e0 + e1) / 2, (k + 0.5) * step_s)
    w.advance(sc.steps * step_s)
    wf.advance(sc.steps * step_s)
    rep = w.report()
    assert json.dumps(wf.report()) == json.dumps(rep)
    assert len(rep["trajectories"]["0"]["visits_t_step_ix_iy_ndet"]) == sc.steps
    rec.close()
    assert rep["curves"]["step"][: sc.steps] == list(range(sc.steps))
    np.testing.assert_array_equal(rep["curves"]["targets_found"][: sc.steps], res.targets_found)
    np.testing.assert_allclose(rep["curves"]["coverage"][: sc.steps], res.coverage)
    np.testing.assert_array_equal(rep["found_step"], res.found_step)
    # separation: the samples were simultaneous, at the centres and the midpoints
    c = (res.trajectories.astype(float) + 0.5) * sc.cell_m  # (2, steps + 1, 2)
    mid = (c[:, :-1] + c[:, 1:]) / 2
    d_c = np.linalg.norm(c[0, : sc.steps] - c[1, : sc.steps], axis=1)
    d_m = np.linalg.norm(mid[0] - mid[1], axis=1)
    assert rep["min_separation_m"] == pytest.approx(min(d_c.min(), d_m.min()), abs=1e-3)


def test_min_separation_propagates_the_older_sample_and_reports_violations() -> None:
    w = WorldModel(_small(), 1, load(WorldConfig, None, {"separation_alarm_m": 150.0}))
    # uav 0 flies north at 40 m/s; uav 1 sampled 0.5 s later 100 m east of where 0 is then
    _sample(w, 0, 5000.0, 5000.0, 10.0, course=0.0)
    _sample(w, 1, 5000.0 + 20.0, 5100.0, 10.5, course=180.0)
    assert w.separation.min_m == pytest.approx(100.0, abs=1e-3)
    # samples farther apart in time than sep_max_dt_s are not paired
    _sample(w, 0, 5020.0, 5100.0, 20.0)
    assert w.separation.min_m == pytest.approx(100.0, abs=1e-3)
    # one violation episode (under 150 m) so far; apart again, then a second one
    _sample(w, 1, 5020.0, 5400.0, 20.2)
    _sample(w, 0, 5020.0, 5280.0, 20.4)
    rep = w.report()
    assert rep["separation_alarm_m"] == 150.0 and rep["min_separation_pair"] == [0, 1]
    assert [(v["pair"], v["t_s"]) for v in rep["separation_violations"]] == [
        ([0, 1], 10.5), ([0, 1], 20.4)]
    assert rep["separation_violations"][0]["min_m"] == pytest.approx(100.0, abs=0.01)


# ---------------------------------------------------------------- the world over Zenoh


@pytest.fixture()
def world_net() -> Iterator[tuple[WorldProcess, zenoh.Session, KeySpace]]:
    ep = loopback_endpoint(free_tcp_port())
    keys = KeySpace("worldtest")
    ws = open_session(ZenohConfig(mode="peer", listen=(ep,), multicast_scouting=False))
    ts = open_session(ZenohConfig(mode="peer", connect=(ep,), multicast_scouting=False,
                                  require_connect=True))
    model = WorldModel(_small(), 2)
    proc = WorldProcess(ws, keys, model, ScaledClock(10.0), lockstep=False)
    stop = threading.Event()
    th = threading.Thread(target=proc.run, args=(stop,), daemon=True)
    th.start()
    try:
        yield proc, ts, keys
    finally:
        stop.set()
        th.join(5.0)
        proc.close()
        ts.close()
        ws.close()


def _truth(proc: WorldProcess, uav: int, north: float, east: float, t_s: float) -> bytes:
    lat, lon, _ = proc.model.frame.ned_to_latlon(north, east)
    return encode(VehicleTruth(
        uav=uav, sim_time_us=int(t_s * 1e6), lat_e7=int(round(float(lat) * 1e7)),
        lon_e7=int(round(float(lon) * 1e7)), alt_m=ALT_M, heading_deg=0.0, course_deg=0.0,
        groundspeed_mps=40.0, armed=True, flight_mode=15,
    ))


def test_world_publishes_detector_readings_on_cell_crossings(world_net) -> None:
    proc, ts, keys = world_net
    got: queue.Queue[tuple[str, DetectorReading]] = queue.Queue()
    sub = ts.declare_subscriber(keys.wildcard("detect"),  # type: ignore[arg-type]
                                lambda s: got.put((str(s.key_expr),
                                                   decode(s.payload.to_bytes()))))  # type: ignore[arg-type]
    try:
        # the subscriber must be known to the world before the first crossing: wait for a
        # clock tick, which proves the link is up in both directions' routing tables
        ticks: queue.Queue[bytes] = queue.Queue()
        tsub = ts.declare_subscriber(keys.clock(), lambda s: ticks.put(s.payload.to_bytes()))
        ticks.get(timeout=5.0)
        tsub.undeclare()
        pub = ts.declare_publisher(keys.truth(1))
        # uav 1 flies north along column 7 through the centres of rows 2, 3, 4
        for i, north in enumerate(np.arange(2500.0, 4600.0, 50.0)):
            pub.put(_truth(proc, 1, float(north), 7500.0, 0.1 * i))
        cells = []
        for _ in range(3):
            key, obs = got.get(timeout=5.0)
            assert key == keys.detect(1)
            assert isinstance(obs, DetectorReading) and obs.uav == 1 and not obs.utc
            assert obs.time_us > 0 and obs.cells is not None and obs.cells.shape == (1, 2)
            assert obs.p_d == pytest.approx(proc.model.scenario.p_d, rel=1e-6)
            cells.append(tuple(obs.cells[0]))
            assert obs.n_detections <= 1
        assert cells == [(7, 2), (7, 3), (7, 4)]
        with pytest.raises(queue.Empty):
            got.get(timeout=0.2)  # exactly one per visit
        # a reading an agent missed is asked again on readings/<uav>: the same bytes
        step = decode(proc.recent[1][1][1]).time_us  # the second reading's stamp
        replies = list(ts.get(f"{keys.readings(1)}?from=0;to=100000", timeout=3.0,
                              consolidation=zenoh.ConsolidationMode.NONE))
        got_again = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
        assert got_again == [p for _s, p in proc.recent[1]] and len(got_again) == 3
        assert step > 0 and proc.resent == 3
        assert list(ts.get(f"{keys.readings(1)}?from=nonsense", timeout=3.0)) == []
        assert proc.model.rejected["readings_query"] == 1
        assert proc.published == 3
        pub.undeclare()
    finally:
        sub.undeclare()


def test_world_survives_and_counts_malformed_messages(world_net) -> None:
    proc, ts, keys = world_net
    got: queue.Queue[bytes] = queue.Queue()
    sub = ts.declare_subscriber(keys.detect(0), lambda s: got.put(s.payload.to_bytes()))
    ticks: queue.Queue[bytes] = queue.Queue()
    tsub = ts.declare_subscriber(keys.clock(), lambda s: ticks.put(s.payload.to_bytes()))
    try:
        ticks.get(timeout=5.0)
        good = _truth(proc, 0, 2500.0, 2500.0, 1.0)
        ts.put(keys.truth(0), b"\x00garbage")
        ts.put(keys.truth(0), good[:-3])  # truncated
        ts.put(keys.truth(0), good[:20] + bytes([good[20] ^ 0xFF]) + good[21:])  # bad CRC
        ts.put(keys.truth(1), good)  # uav 0's truth on uav 1's key
        ts.put(keys.truth(9), _truth(proc, 9, 2500.0, 2500.0, 1.0))  # unknown uav
        ts.put(keys.truth(0), _truth(proc, 0, 2500.0, 99_000.0, 1.0))  # out of the area
        ts.put(keys.truth(0), encode(MapDigest(uav=0, step=0, digest=bytes(16))))
        ts.put(keys.truth(0), good)  # and a good one still works
        obs = decode(got.get(timeout=5.0))
        assert isinstance(obs, DetectorReading) and tuple(obs.cells[0]) == (2, 2)
        expect = {"decode": 3, "key_mismatch": 1, "unknown_uav": 1, "out_of_area": 1,
                  "wrong_type": 1}
        assert dict(proc.model.rejected) == expect
        # the clock kept ticking through it all
        while not ticks.empty():
            ticks.get_nowait()
        ticks.get(timeout=1.0)
    finally:
        tsub.undeclare()
        sub.undeclare()


# ---------------------------------------------------------------- swarm world, a process


def _read_line(p: subprocess.Popen, timeout_s: float) -> dict:
    q: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: q.put(p.stdout.readline()), daemon=True).start()  # type: ignore[union-attr]
    line = q.get(timeout=timeout_s)
    return json.loads(line)


def _start_world(tmp_path: Path, port: int, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-m", "autonomy.cli", "world", "--scenario", "small", "--seed", "4",
         "--zenoh-listen", loopback_endpoint(port), "--no-zenoh-multicast", "--mission", "wcli",
         "--out", str(tmp_path), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=str(REPO), env=env,
    )


@pytest.mark.slow
def test_swarm_world_stops_cleanly_on_sigterm_and_writes_world_json(tmp_path: Path) -> None:
    port = free_tcp_port()
    p = _start_world(tmp_path, port, "--speedup", "20", "--lockstep")
    try:
        ready = _read_line(p, 30.0)
        assert ready["ready"] is True and ready["lockstep"] is True
        assert ready["uavs"] == list(range(load_scenario("small").n_uavs))
        keys = KeySpace("wcli")
        ts = open_session(ZenohConfig(mode="peer", connect=(loopback_endpoint(port),),
                                      multicast_scouting=False, require_connect=True))
        try:
            got: queue.Queue[bytes] = queue.Queue()
            sub = ts.declare_subscriber(keys.detect(0), lambda s: got.put(s.payload.to_bytes()))
            ticks: queue.Queue[bytes] = queue.Queue()
            tsub = ts.declare_subscriber(keys.clock(), lambda s: ticks.put(s.payload.to_bytes()))
            ticks.get(timeout=5.0)
            w = WorldModel(load_scenario("small"), 4)  # only for the frame
            lat, lon, _ = w.frame.ned_to_latlon(1500.0, 1500.0)
            ts.put(keys.truth(0), b"junk")
            ts.put(keys.truth(0), encode(VehicleTruth(
                uav=0, sim_time_us=1_000_000, lat_e7=int(round(float(lat) * 1e7)),
                lon_e7=int(round(float(lon) * 1e7)), alt_m=ALT_M, heading_deg=0.0,
                course_deg=0.0, groundspeed_mps=40.0, armed=True, flight_mode=15)))
            obs = decode(got.get(timeout=5.0))
            assert isinstance(obs, DetectorReading) and tuple(obs.cells[0]) == (1, 1)
            tsub.undeclare()
            sub.undeclare()
        finally:
            ts.close()
        p.send_signal(signal.SIGTERM)
        rc = p.wait(timeout=15.0)
        err = p.stderr.read()  # type: ignore[union-attr]
        assert rc == 0, err
        stopped = json.loads(p.stdout.read().strip().splitlines()[-1])  # type: ignore[union-attr]
        assert stopped["stopped"] is True and stopped["ended_by"] == "signal"
        data = json.loads((tmp_path / "world.json").read_text())
        assert data["ended_by"] == "signal" and data["readings"] == 1
        assert data["rejected"] == {"decode": 1}
        assert data["clock"]["lockstep"] is True and data["clock"]["hold_timeouts"] == 0
        assert data["clock"]["ticks_sent"] > 0
        nx, ny = load_scenario("small").shape
        assert data["coverage"] == pytest.approx(1 / (nx * ny))
        # the agents' prior: the fast sim's report for the seed, with the origin
        intel = json.loads((tmp_path / "intel.json").read_text())
        _, report, _, _ = make_world(load_scenario("small"), 4)
        np.testing.assert_allclose(intel["report_xy_m"], report, atol=1e-3)
        sc = load_scenario("small")
        assert intel["origin"] == {"lat0_deg": sc.origin_lat_deg, "lon0_deg": sc.origin_lon_deg,
                                   "alt0_m": sc.origin_alt_m}
        assert ready["intel"] == str(tmp_path / "intel.json")
        for k in ("targets_found", "coverage", "curves", "trajectories", "target_tracks",
                  "min_separation_m", "final"):
            assert k in data
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5.0)


@pytest.mark.slow
def test_swarm_world_ends_by_itself_after_steps(tmp_path: Path) -> None:
    p = _start_world(tmp_path, free_tcp_port(), "--speedup", "1000", "--steps", "4",
                     "--origin", "47.5,8.25,410.5")
    try:
        rc = p.wait(timeout=30.0)
        assert rc == 0, p.stderr.read()  # type: ignore[union-attr]
        data = json.loads((tmp_path / "world.json").read_text())
        # --origin overrides the scenario's origin (and is what the agents are told)
        intel = json.loads((tmp_path / "intel.json").read_text())
        assert intel["origin"] == {"lat0_deg": 47.5, "lon0_deg": 8.25, "alt0_m": 410.5}
        assert data["scenario"]["origin_lat_deg"] == 47.5
        assert data["ended_by"] == "steps"
        assert data["curves"]["step"][:4] == [0, 1, 2, 3]
        assert data["sim_s"] >= 4 * 25.0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5.0)


@pytest.mark.slow
def test_swarm_world_rejects_bad_configuration(tmp_path: Path) -> None:
    p = _start_world(tmp_path, free_tcp_port(), "--agent-set", "acceptance_radius_m=-3")
    assert p.wait(timeout=30.0) == 2
    assert "acceptance_radius_m" in p.stderr.read()  # type: ignore[union-attr]
    p = _start_world(tmp_path, free_tcp_port(), "--scenario-set", "n_targetz=3")
    assert p.wait(timeout=30.0) == 2
    assert "n_targetz" in p.stderr.read()  # type: ignore[union-attr]


@pytest.mark.slow
def test_swarm_world_start_speedup_until_sigusr1(tmp_path: Path) -> None:
    """The launcher's start-up clock: ticks at --start-speedup until SIGUSR1, then at
    --speedup; a bad value fails naming the flag."""
    from protocol.messages import ClockTick

    port = free_tcp_port()
    p = _start_world(tmp_path, port, "--speedup", "50", "--start-speedup", "1")
    try:
        assert _read_line(p, 30.0)["ready"] is True
        keys = KeySpace("wcli")
        ts = open_session(ZenohConfig(mode="peer", connect=(loopback_endpoint(port),),
                                      multicast_scouting=False, require_connect=True))
        try:
            ticks: queue.Queue[ClockTick] = queue.Queue()
            sub = ts.declare_subscriber(keys.clock(),
                                        lambda s: ticks.put(decode(s.payload.to_bytes())))
            first = ticks.get(timeout=5.0)
            assert first.speedup == 1.0
            p.send_signal(signal.SIGUSR1)
            while (t := ticks.get(timeout=5.0)).speedup != 50.0:
                assert t.speedup == 1.0
            assert t.sim_time_us >= first.sim_time_us
            sub.undeclare()
        finally:
            ts.close()
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=15.0) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5.0)
    bad = _start_world(tmp_path, free_tcp_port(), "--start-speedup", "0")
    assert bad.wait(timeout=30.0) == 2
    assert "--start-speedup" in bad.stderr.read()  # type: ignore[union-attr]
