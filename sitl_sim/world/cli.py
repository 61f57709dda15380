"""``swarm world``: the world process -- the swarm's clock master, ground truth and sensors.

A thin loop around :class:`sitl_sim.world.model.WorldModel`:

* it is the **clock master** (:class:`protocol.shared_clock.ClockMaster`): ``ClockTick`` on
  ``clock`` at ``tick_hz``, remote lockstep holds on ``clock/hold/*`` (``--lockstep``);
* it subscribes to ``truth/*`` (``VehicleTruth`` from the vehicle simulators), feeds every
  valid sample to the model with the shared sim time, and publishes each triggered
  reading as a ``SensorObservation`` on ``sensor/<uav>``;
* bad messages (undecodable, wrong type, key/uav mismatch, unknown uav, out of area) are
  dropped, counted and logged (rate-limited), never fatal;
* at start it writes ``DIR/intel.json``, the prior intelligence report (the fast sim's for
  the seed, with the area origin) in the format ``swarm agent --intel`` reads;
* the area origin is the scenario's (``origin_lat_deg``/``origin_lon_deg``/``origin_alt_m``,
  the one definition every process of a run reads); ``--origin LAT,LON,ALT`` overrides it;
* on SIGTERM / SIGINT, or when ``--steps`` steps have passed, it writes ``DIR/world.json``
  and closes its Zenoh session.

On start it prints one JSON line, ``{"ready": true, ...}``, to stdout; on stop a summary
line ``{"stopped": true, ...}``. Exit codes: 0 ok, 1 runtime failure, 2 bad configuration.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import zenoh

from protocol.clock import ScaledClock
from protocol.config import ConfigError, describe, load, parse_overrides, read_toml, to_dict
from protocol.errors import KeyExprError, MessageError, ProtocolError
from protocol.keys import KeySpace, Kind
from protocol.messages import SensorObservation, VehicleTruth, decode, encode
from protocol.mission import load_scenario
from protocol.shared_clock import ClockMaster
from protocol.zenoh_cfg import ZenohConfig, open_session
from sitl_sim.errors import SimError
from sitl_sim.world.model import SensingEvent, TruthSample, WorldConfig, WorldModel

HELP = "run the world process: shared clock master, ground-truth targets, sensor observations"
log = logging.getLogger(__name__)

#: truth samples buffered between Zenoh's callback thread and the main loop
QUEUE_MAX = 10_000
#: at most this many queued samples are folded per batch (one geodetic conversion each)
BATCH_MAX = 256


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper", help="paper | small | FILE.toml")
    parser.add_argument("--seed", type=int, default=0, help="run seed (same as swarm bench)")
    parser.add_argument("--uavs", type=int, help="number of UAVs (ids 0..N-1); default: scenario")
    parser.add_argument("--origin", help="area SW corner LAT,LON,ALT (deg, deg, m above WGS-84); "
                        "default: the scenario's origin_*")
    parser.add_argument("--speedup", type=float, default=None,
                        help="sim time runs this many times wall time (default 1)")
    parser.add_argument("--start-speedup", type=float, default=None,
                        help="run the clock at this speedup until SIGUSR1, then at --speedup "
                        "(the launcher: process start-up must not eat the mission's sim time)")
    parser.add_argument("--lockstep", action="store_true",
                        help="honour vehicles' clock holds at decision points (bounded)")
    parser.add_argument("--max-hold-s", type=float, default=None,
                        help="lockstep: longest wall-clock hold (world.max_hold_wall_s)")
    parser.add_argument("--steps", type=int, default=None,
                        help="stop after this many decision steps (default: until signalled)")
    parser.add_argument("--out", default="world-out", help="output directory for world.json")
    parser.add_argument("--mission", default="default", help="mission name (key namespace)")
    parser.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--zenoh-mode", choices=("peer", "client", "router"), default=None)
    parser.add_argument("--zenoh-config", default="", help="zenoh JSON5 config file (base)")
    parser.add_argument("--no-multicast", action="store_true",
                        help="disable zenoh multicast scouting")
    parser.add_argument("--config", help="TOML file with a [world] table")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a WorldConfig field (see --list-config)")
    parser.add_argument("--list-config", action="store_true", help="print the config fields")


def build_configs(args: argparse.Namespace) -> tuple[WorldConfig, ZenohConfig]:
    over: dict[str, Any] = parse_overrides(args.set)
    if args.max_hold_s is not None:
        over["max_hold_wall_s"] = args.max_hold_s
    base = read_toml(args.config).get("world", {}) if args.config else None
    wcfg = load(WorldConfig, base, over)
    zcfg = load(
        ZenohConfig,
        None,
        {
            k: v
            for k, v in {
                "mode": args.zenoh_mode,
                "listen": tuple(args.zenoh_listen) or None,
                "connect": tuple(args.zenoh_connect) or None,
                "config_file": args.zenoh_config or None,
                "multicast_scouting": False if args.no_multicast else None,
            }.items()
            if v is not None
        },
    )
    return wcfg, zcfg


def origin_overrides(text: str | None) -> dict[str, float]:
    """``--origin LAT,LON,ALT`` -> the scenario's ``origin_*`` overrides ({} for None)."""
    if not text:
        return {}
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--origin {text!r}: expected LAT,LON,ALT") from None
    return {"origin_lat_deg": lat, "origin_lon_deg": lon, "origin_alt_m": alt}


class _Limiter:
    """Log the first few of each kind of rejection, then every 100th."""

    def __init__(self) -> None:
        self.n: Counter[str] = Counter()

    def __call__(self, reason: str, msg: str, *a: object) -> None:
        self.n[reason] += 1
        k = self.n[reason]
        if k <= 5 or k % 100 == 0:
            log.warning("rejected (%s, #%d): " + msg, reason, k, *a)


class WorldProcess:
    """The world's I/O around a :class:`WorldModel` (one per process; used by tests too)."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        model: WorldModel,
        clock: ScaledClock,
        *,
        lockstep: bool,
    ) -> None:
        self.session = session
        self.keys = keys
        self.model = model
        self.queue: queue.Queue[tuple[str, bytes, float]] = queue.Queue(QUEUE_MAX)
        self.limiter = _Limiter()
        self.published = 0
        self.publish_errors = 0
        self.overflow = 0
        self.internal_errors = 0
        self.master = ClockMaster(session, keys, clock, lockstep=lockstep,
                                  tick_hz=model.cfg.tick_hz, uav_ids=model.uav_ids)
        self._pubs = {
            u: session.declare_publisher(
                keys.sensor(u), congestion_control=zenoh.CongestionControl.BLOCK
            )
            for u in model.uav_ids
        }
        self._sub = session.declare_subscriber(keys.wildcard(Kind.TRUTH), self._on_truth)
        self.t_wall0 = time.monotonic()

    def _on_truth(self, sample: zenoh.Sample) -> None:  # zenoh's thread: just enqueue
        try:
            self.queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes(),
                                   time.monotonic()))
        except queue.Full:
            self.overflow += 1  # only this thread writes it

    def _decode(self, key: str, payload: bytes) -> TruthSample | None:
        m = self.model
        try:
            key_uav = self.keys.parse(key).uav
            msg = decode(payload)
        except (KeyExprError, MessageError) as exc:
            m.reject("decode")
            self.limiter("decode", "%s on %s", exc, key)
            return None
        if not isinstance(msg, VehicleTruth):
            m.reject("wrong_type")
            self.limiter("wrong_type", "%s on %s", type(msg).__name__, key)
            return None
        if msg.uav != key_uav:
            m.reject("key_mismatch")
            self.limiter("key_mismatch", "uav %s on %s", msg.uav, key)
            return None
        return TruthSample(msg.uav, msg.sim_time_us / 1e6, msg.lat_e7 / 1e7, msg.lon_e7 / 1e7,
                           float(msg.alt_m), bool(msg.armed), float(msg.course_deg),
                           float(msg.groundspeed_mps))

    def handle_batch(self, items: list[tuple[str, bytes]]) -> list[SensingEvent]:
        """Decode, validate and fold truth messages in order; publish their readings."""
        m = self.model
        samples = [s for s in (self._decode(k, p) for k, p in items) if s is not None]
        if not samples:
            return []
        before = Counter(m.rejected)
        events = [ev for ev in m.on_truths(samples, self.master.now_s()) if ev is not None]
        for reason in m.rejected - before:
            s = samples[-1]
            self.limiter(reason, "%d sample(s) in a batch (last: uav %d at %.7f,%.7f alt %.1f m)",
                         (m.rejected - before)[reason], s.uav, s.lat_deg, s.lon_deg, s.alt_m)
        for ev in events:
            self.publish(ev)
        return events

    def handle(self, key: str, payload: bytes) -> SensingEvent | None:
        """One truth message (:meth:`handle_batch` of one)."""
        evs = self.handle_batch([(key, payload)])
        return evs[0] if evs else None

    def publish(self, ev: SensingEvent) -> None:
        obs = SensorObservation(
            uav=ev.uav, step=max(ev.step, 0), sim_time_us=int(round(ev.sim_time_s * 1e6)),
            cells=ev.cells, detected=ev.detected,
            target_ids=tuple(int(t) for t in ev.true_target_ids),
        )
        try:
            self._pubs[ev.uav].put(encode(obs))
            self.published += 1
        except Exception as exc:  # zenoh.ZError: keep running, count it
            self.publish_errors += 1
            log.error("could not publish sensor/%d: %s", ev.uav, exc)

    def run(self, stop: threading.Event, steps: int | None = None,
            progress_every_s: float = 10.0) -> str:
        """Serve until ``stop`` is set or ``steps`` steps have passed; returns why it ended."""
        self.master.start()
        next_log = time.monotonic() + progress_every_s
        while not stop.is_set():
            try:
                key, payload, _ = self.queue.get(timeout=0.02)
            except queue.Empty:
                pass
            else:
                # gather what arrives within batch_wall_s: one geodetic conversion per batch
                batch = [(key, payload)]
                deadline = time.monotonic() + self.model.cfg.batch_wall_s
                while len(batch) < BATCH_MAX:
                    left = deadline - time.monotonic()
                    try:
                        key, payload, _ = (self.queue.get(timeout=left) if left > 0
                                           else self.queue.get_nowait())
                    except queue.Empty:
                        break
                    batch.append((key, payload))
                try:
                    self.handle_batch(batch)
                except Exception:  # a bug must not take the swarm's clock down with it
                    self.internal_errors += 1
                    log.exception("dropped a batch of %d truth samples", len(batch))
            self.model.advance(self.master.now_s())
            if steps is not None and self.model.step >= steps:
                return "steps"
            if time.monotonic() >= next_log:
                next_log += progress_every_s
                log.info("step %d sim %.0f s: %d/%d targets, coverage %.3f, %d readings",
                         self.model.step, self.model.t_s, self.model.targets_found,
                         len(self.model.targets), self.model.coverage, self.model.readings)
        return "signal"

    def result(self, why: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """``world.json``: the model's report + clock + I/O counters."""
        out = self.model.report()
        out["clock"] = self.master.stats()
        if self.overflow:
            out["rejected"]["overflow"] = self.overflow
            out["rejected_total"] += self.overflow
        out["internal_errors"] = self.internal_errors
        out["published_observations"] = self.published
        out["publish_errors"] = self.publish_errors
        out["wall_s"] = round(time.monotonic() - self.t_wall0, 3)
        out["ended_by"] = why
        out["final"] = {
            "targets_found": out["targets_found"],
            "n_targets": out["n_targets"],
            "coverage": out["coverage"],
            "steps": out["steps"],
            "sim_s": out["sim_s"],
            "wall_s": out["wall_s"],
            "min_separation_m": out["min_separation_m"],
            "clock_holds": out["clock"]["remote_holds"],
            "clock_hold_timeouts": out["clock"]["hold_timeouts"],
            "rejected_total": out["rejected_total"] + sum(out["clock"]["rejected"].values()),
        }
        if extra:
            out.update(extra)
        return out

    def close(self) -> None:
        self.master.close()
        for ent in (self._sub, *self._pubs.values()):
            try:
                ent.undeclare()
            except Exception:  # the session may already be closing
                pass


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` atomically (tmp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def run(args: argparse.Namespace) -> int:
    if args.list_config:
        for name, default, unit, meaning in describe(WorldConfig):
            print(f"{name:22s} {default!s:14s} {unit:10s} {meaning}")
        return 0
    try:
        wcfg, zcfg = build_configs(args)
        over: dict[str, Any] = {} if args.uavs is None else {"n_uavs": args.uavs}
        over.update(origin_overrides(args.origin))
        scenario = load_scenario(args.scenario, over or None)
        speedup = 1.0 if args.speedup is None else float(args.speedup)
        if not speedup > 0:
            raise ConfigError(f"--speedup: {speedup} must be > 0")
        start_speedup = speedup if args.start_speedup is None else float(args.start_speedup)
        if not start_speedup > 0:
            raise ConfigError(f"--start-speedup: {start_speedup} must be > 0")
        if args.steps is not None and args.steps < 1:
            raise ConfigError(f"--steps: {args.steps} must be >= 1")
        keys = KeySpace(args.mission)
        model = WorldModel(scenario, args.seed, wcfg)
    except (ConfigError, SimError, ProtocolError) as exc:
        print(f"swarm world: bad configuration: {exc}", file=sys.stderr)
        return 2
    out_dir = Path(args.out)
    stop = threading.Event()

    def _stop(_sig: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    go = threading.Event()  # SIGUSR1: start-up is over, run at --speedup
    signal.signal(signal.SIGUSR1, lambda _s, _f: go.set())
    try:
        session = open_session(zcfg)
    except ProtocolError as exc:
        print(f"swarm world: {exc}", file=sys.stderr)
        return 1
    proc: WorldProcess | None = None
    rc = 0
    try:
        write_json(out_dir / "intel.json", model.intel())
        clock = ScaledClock(start_speedup, max_hold_wall_s=wcfg.max_hold_wall_s)
        if start_speedup != speedup:
            # set the speedup from a thread, not the handler (the clock's lock may be held)
            def _go() -> None:
                while not stop.is_set():
                    if go.wait(0.2):
                        log.info("start-up over at sim %.1f s: speedup %g", clock.now_s(),
                                 speedup)
                        clock.set_speedup(speedup)
                        return

            threading.Thread(target=_go, name="world-go", daemon=True).start()
        proc = WorldProcess(session, keys, model, clock, lockstep=args.lockstep)
        print(json.dumps({"ready": True, "mission": args.mission, "uavs": list(model.uav_ids),
                          "speedup": speedup, "lockstep": bool(args.lockstep),
                          "step_s": model.step_s, "intel": str(out_dir / "intel.json"),
                          "listen": list(zcfg.listen),
                          "connect": list(zcfg.connect)}), flush=True)
        why = proc.run(stop, args.steps)
    except Exception as exc:  # report, still write what we have and close the session
        log.exception("world failed")
        print(f"swarm world: {exc}", file=sys.stderr)
        why, rc = f"error: {exc}", 1
    finally:
        if proc is not None:
            proc.close()
            extra = {"scenario": to_dict(scenario), "scenario_name": str(args.scenario),
                     "world_config": to_dict(wcfg), "mission": args.mission,
                     "speedup": speedup}
            result = proc.result(why, extra)
            try:
                write_json(out_dir / "world.json", result)
            except OSError as exc:
                print(f"swarm world: cannot write {out_dir / 'world.json'}: {exc}",
                      file=sys.stderr)
                rc = 1
            print(json.dumps({"stopped": True, "ended_by": why, **result["final"]}), flush=True)
        session.close()
    return rc
