"""The world process's I/O around a :class:`~sitl_sim.world.model.WorldModel`: the clock
master, the truth intake and the ``detect/<uav>`` readings.

:class:`WorldProcess` is the clock master (:class:`protocol.shared_clock.ClockMaster`:
``ClockTick`` on ``clock`` at ``tick_hz``, remote lockstep holds on ``clock/hold/*``), over a
scaled, a UTC or a vehicle-driven clock (:class:`protocol.vehicle_clock.VehicleClock`). The
vehicles' truth comes from one of two sources (``truth``): ``"zenoh"``, the simulators'
``VehicleTruth`` on ``truth/*`` (Zenoh's callback thread only queues them), or
``"mavlink"``, each vehicle's GLOBAL_POSITION_INT over its SERIAL2
(:class:`~sitl_sim.world.mavlink_truth.MavlinkTruth`, whose thread queues ready
:class:`~sitl_sim.world.model.TruthSample` s, timed by the vehicle clock when it is the
master's, else at receipt). The loop (:meth:`WorldProcess.run`) folds
what arrives within ``batch_wall_s`` as one batch (one geodetic conversion), publishes each
triggered reading as a ``DetectorReading`` on ``detect/<uav>`` (the agents' detector input,
the one a real sensor uses: the footprint's cells, each detection at its cell's centre
with the cell's uniform spread as sigma and the scenario's ``p_d / p_f`` as its likelihood
ratio) and closes the steps the clock passes. Bad messages (undecodable, wrong type,
key/uav mismatch, unknown uav, out of area) are dropped, counted and logged
(rate-limited), never fatal. It keeps each UAV's last ``RECENT_READINGS`` readings and
serves them on the queryable ``readings/<uav>?from=A;to=B``: an agent whose reading of a
cell did not come asks again (:mod:`autonomy.agent.process`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections import Counter, deque
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import zenoh

from protocol.clock import MasterClock, SystemClock
from protocol.errors import KeyExprError, MessageError
from protocol.keys import KeySpace, Kind, hist_params
from protocol.messages import DetectorReading, TruthTargets, VehicleTruth, decode, encode
from protocol.shared_clock import ClockMaster
from protocol.vehicle_clock import VehicleClock
from sitl_sim.world.mavlink_truth import MavlinkTruth, ReceiptTime, TimeSource
from sitl_sim.world.model import SensingEvent, TruthSample, WorldModel

#: the sensor id of the world's stand-in detector in its DetectorReadings
WORLD_SENSOR_ID = 0

log = logging.getLogger(__name__)

#: truth samples buffered between Zenoh's callback thread and the main loop
QUEUE_MAX = 10_000
#: readings kept per UAV for the agents' re-requests (``readings/<uav>``)
RECENT_READINGS = 64
#: at most this many queued samples are folded per batch (one geodetic conversion each)
BATCH_MAX = 256

#: where the vehicles' truth comes from: the simulators' ``truth/*``, or MAVLink (SERIAL2)
TruthSourceName = Literal["zenoh", "mavlink"]
#: one queued truth input: a ``truth/*`` message (key, payload, wall) or a ready sample
_Item = tuple[str, bytes, float] | TruthSample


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
        clock: MasterClock,
        *,
        lockstep: bool,
        truth: TruthSourceName = "zenoh",
        mavlink_base_port: int = 5760,
    ) -> None:
        self.session = session
        self.keys = keys
        self.model = model
        self.truth = truth
        self.clock = clock
        self.queue: queue.Queue[_Item] = queue.Queue(QUEUE_MAX)
        self.limiter = _Limiter()
        self.published = 0
        self.publish_errors = 0
        self.overflow = 0
        self.internal_errors = 0
        # on --clock system the readings are stamped in UTC, as a real detector's would be
        # (agents on the system clock take only UTC readings)
        self.utc_start_s: float | None = (clock.start_unix_s if isinstance(clock, SystemClock)
                                          else None)
        self.master = ClockMaster(session, keys, clock, lockstep=lockstep,
                                  tick_hz=model.cfg.tick_hz, uav_ids=model.uav_ids)
        # DROP, not BLOCK: a link to a cut-off host must not stall the readings of the
        # others (BLOCK back-pressure through the routers stalled the whole swarm)
        self._pubs = {
            u: session.declare_publisher(
                keys.detect(u), congestion_control=zenoh.CongestionControl.DROP
            )
            for u in model.uav_ids
        }
        self._sub = (session.declare_subscriber(keys.wildcard(Kind.TRUTH), self._on_truth)
                     if truth == "zenoh" else None)
        self.mavlink: MavlinkTruth | None = None
        if truth == "mavlink":
            times: TimeSource = (clock if isinstance(clock, VehicleClock)
                                 else ReceiptTime(self.master))
            self.mavlink = MavlinkTruth(model.uav_ids, times, self._on_sample,
                                        base_port=mavlink_base_port,
                                        position_hz=model.cfg.mavlink_position_hz,
                                        time_hz=model.cfg.mavlink_time_hz)
        # each UAV's recent readings, asked again by an agent that missed one
        self.recent: dict[int, deque[tuple[int, bytes]]] = {
            u: deque(maxlen=RECENT_READINGS) for u in model.uav_ids}
        self.queries: queue.Queue[Any] = queue.Queue(QUEUE_MAX)
        self.resent = 0
        self._readings_q = session.declare_queryable(
            keys.wildcard(Kind.READINGS), self._on_query)
        # the true targets, once a step, for viewers (swarm view's toggle); agents never read it
        self._truth_pub = session.declare_publisher(keys.sim_targets())
        self._truth_step = -1
        self.t_wall0 = time.monotonic()

    def _on_truth(self, sample: zenoh.Sample) -> None:  # zenoh's thread: just enqueue
        try:
            self.queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes(),
                                   time.monotonic()))
        except queue.Full:
            self.overflow += 1  # only this thread writes it

    def _on_sample(self, s: TruthSample) -> None:  # the MAVLink thread: just enqueue
        try:
            self.queue.put_nowait(s)
        except queue.Full:
            self.overflow += 1  # only this thread writes it

    def _on_query(self, query: Any) -> None:  # zenoh's thread: answered by the loop
        try:
            self.queries.put_nowait(query)
        except queue.Full:
            query.drop()

    def answer_queries(self) -> None:
        """Answer ``readings/<uav>?from=A;to=B`` with that UAV's kept readings of steps
        ``[A, B)`` (one reply each); a bad query gets none, counted."""
        while True:
            try:
                q = self.queries.get_nowait()
            except queue.Empty:
                return
            try:
                uav = self.keys.parse(str(q.key_expr)).uav
                a, b = hist_params(q.parameters)
                if uav is None:
                    raise KeyExprError(f"{q.key_expr}: a readings query names no UAV")
                for step, payload in list(self.recent.get(uav, ())):
                    if a <= step < b:
                        q.reply(self.keys.readings(uav), payload)
                        self.resent += 1
            except KeyExprError as exc:
                self.model.reject("readings_query")
                self.limiter("readings_query", "%s", exc)
            except Exception as exc:  # a query must not stop the clock master
                self.publish_errors += 1
                log.warning("readings query failed: %s", exc)
            finally:
                with contextlib.suppress(Exception):
                    q.drop()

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

    def handle_batch(self, items: Sequence[tuple[str, bytes] | TruthSample]
                     ) -> list[SensingEvent]:
        """Decode, validate and fold truth messages (``(key, payload)``) or ready samples
        in order; publish their readings."""
        m = self.model
        samples = [s for s in (it if isinstance(it, TruthSample) else self._decode(*it)
                               for it in items) if s is not None]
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
        try:
            msg = self.reading_of(ev)
            data = encode(msg)
            self.recent[ev.uav].append((ev.step, data))
            self._pubs[ev.uav].put(data)
            self.published += 1
        except Exception as exc:  # zenoh.ZError or a codec range error: count, keep running
            self.publish_errors += 1
            log.error("could not publish detect/%d: %s", ev.uav, exc)

    def publish_truth(self) -> None:
        """The true targets on ``sim/targets`` (simulator-internal: viewers only)."""
        m = self.model
        xy = np.asarray(m.targets.pos_m, dtype=np.float64).reshape(-1, 2)
        try:
            lat, lon, _ = m.frame.ned_to_latlon(xy[:, 1], xy[:, 0], np.zeros(len(xy)))
            pos = np.stack([np.round(np.atleast_1d(lat) * 1e7),
                            np.round(np.atleast_1d(lon) * 1e7)], axis=1).astype(np.int64)
            self._truth_pub.put(encode(TruthTargets(
                step=max(m.step, 0), sim_time_us=int(max(m.t_s, 0.0) * 1e6), pos_e7=pos)))
        except Exception as exc:  # a viewer's aid: count, never stop the world for it
            self.publish_errors += 1
            log.debug("could not publish sim/targets: %s", exc)

    def reading_of(self, ev: SensingEvent) -> DetectorReading:
        """The stand-in detector's reading of ``ev`` (see the module docstring)."""
        sc = self.model.scenario
        det_cells = ev.cells[ev.detected]
        k = len(det_cells)
        pos = np.zeros((k, 2), dtype=np.int64)
        if k:
            lat, lon = self.model.frame.cell_to_latlon(det_cells[:, 0], det_cells[:, 1])
            pos = np.stack([np.round(np.atleast_1d(lat) * 1e7),
                            np.round(np.atleast_1d(lon) * 1e7)], axis=1).astype(np.int64)
        t_s = max(ev.sim_time_s, 0.0) + (self.utc_start_s or 0.0)
        return DetectorReading(
            uav=ev.uav, sensor_id=WORLD_SENSOR_ID, time_us=int(round(t_s * 1e6)),
            utc=self.utc_start_s is not None, p_d=sc.p_d, p_f=sc.p_f,
            cells=ev.cells, det_pos_e7=pos,
            det_sigma_m=np.full(k, sc.cell_m / math.sqrt(12.0)),
            det_lr=np.full(k, sc.p_d / sc.p_f))

    def run(self, stop: threading.Event, steps: int | None = None,
            progress_every_s: float = 10.0) -> str:
        """Serve until ``stop`` is set or ``steps`` steps have passed; returns why it ended."""
        self.master.start()
        if self.mavlink is not None:
            self.mavlink.start()
        next_log = time.monotonic() + progress_every_s
        while not stop.is_set():
            try:
                item = self.queue.get(timeout=0.02)
            except queue.Empty:
                pass
            else:
                # gather what arrives within batch_wall_s: one geodetic conversion per batch
                batch = [_input(item)]
                deadline = time.monotonic() + self.model.cfg.batch_wall_s
                while len(batch) < BATCH_MAX:
                    left = deadline - time.monotonic()
                    try:
                        item = (self.queue.get(timeout=left) if left > 0
                                else self.queue.get_nowait())
                    except queue.Empty:
                        break
                    batch.append(_input(item))
                try:
                    self.handle_batch(batch)
                except Exception:  # a bug must not take the swarm's clock down with it
                    self.internal_errors += 1
                    log.exception("dropped a batch of %d truth samples", len(batch))
            self.answer_queries()
            self.model.advance(self.master.now_s())
            if self.model.step != self._truth_step:
                self._truth_step = self.model.step
                self.publish_truth()
            if steps is not None and self.model.step >= steps:
                return "steps"
            if time.monotonic() >= next_log:
                next_log += progress_every_s
                log.info("step %d sim %.0f s: %d/%d targets, coverage %.3f, %d readings",
                         self.model.step, self.model.t_s, self.model.score.targets_found,
                         len(self.model.targets), self.model.score.coverage,
                         self.model.readings)
        return "signal"

    def result(self, why: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """``world.json``: the model's report + clock + I/O counters."""
        out = self.model.report()
        out["truth"] = self.truth
        out["clock"] = self.master.stats()
        if isinstance(self.clock, VehicleClock):
            out["clock"]["vehicle_clock"] = self.clock.stats()
        dropped = 0
        if self.mavlink is not None:
            out["mavlink_truth"] = mt = self.mavlink.stats()
            dropped = mt["total"].get("foreign", 0) + mt["total"].get("rx_errors", 0)
        if self.overflow:
            out["rejected"]["overflow"] = self.overflow
            out["rejected_total"] += self.overflow
        out["internal_errors"] = self.internal_errors
        out["published_observations"] = self.published
        out["readings_resent"] = self.resent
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
            "rejected_total": (out["rejected_total"] + sum(out["clock"]["rejected"].values())
                               + dropped),
        }
        if isinstance(self.clock, VehicleClock):
            out["final"]["max_offset_drift_s"] = out["clock"]["vehicle_clock"][
                "max_offset_drift_s"]
        if extra:
            out.update(extra)
        return out

    def close(self) -> None:
        if self.mavlink is not None:
            self.mavlink.close()
        self.master.close()
        entities: list[zenoh.Subscriber[None] | zenoh.Queryable[None] | zenoh.Publisher] = [
            self._readings_q, *self._pubs.values()]
        if self._sub is not None:
            entities.append(self._sub)
        for ent in entities:
            try:
                ent.undeclare()
            except Exception:  # the session may already be closing
                pass


def _input(item: _Item) -> tuple[str, bytes] | TruthSample:
    """A queued item as :meth:`WorldProcess.handle_batch` takes it."""
    if isinstance(item, TruthSample):
        return item
    return item[0], item[1]
