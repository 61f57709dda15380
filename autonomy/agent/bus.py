"""The agent's Zenoh side: session, publishers, subscribers, liveliness, and the intake.

:class:`AgentBus` (keys from :mod:`protocol.keys`) subscribes to ``detect/<I>`` (the
detector input), ``obs/*``, ``plan/*``, ``state/*`` (the peers'
positions, for the reactive separation), ``area/*`` (search areas from ground stations)
and the liveliness of ``alive/*``; declares the token ``alive/<I>``; publishes
``obs/<I>``, ``plan/<I>``, ``state/<I>``, ``digest/<I>``, ``area/<I>`` and
``targets/<I>``; it also subscribes to ``digest/*`` (the peers' map digests, for the
anti-entropy of :mod:`autonomy.agent.repair`), serves the queryable ``hist/<I>`` and asks
the peers' (:meth:`AgentBus.ask_history`). Zenoh's
callbacks only queue raw bytes and wake the loop through a pipe (:attr:`AgentBus.wake_fd`);
:meth:`AgentBus.intake` decodes and validates everything in the main thread
(:func:`protocol.messages.decode` with the area shape, the key's UAV against the
message's, the message type against the key) and turns it into the core's types. A bad
message is dropped and counted per reason in :attr:`AgentBus.rejected`; the agent's core
may reject more (:meth:`AgentBus.reject`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from autonomy.agent.counters import BusCounts, Rejections
from autonomy.core.merge import Checkpoint
from autonomy.core.observations import Observations
from autonomy.core.planner import Plan, UavState
from protocol.errors import KeyExprError, MessageError, NonFiniteFieldError, OutOfAreaCellError
from protocol.keys import KeySpace, Kind, hist_parameters
from protocol.messages import (
    MAX_COARSE,
    AgentState,
    CimDelta,
    DetectorReading,
    MapDigest,
    ObsHistory,
    PlanMsg,
    SearchAreaMsg,
    coarse_map,
    decode,
    encode,
)
from protocol.zenoh_cfg import ZenohConfig, open_session

log = logging.getLogger("swarm.agent")


def plan_msg(p: Plan) -> PlanMsg:
    """A core plan as its wire message."""
    return PlanMsg(
        uav=p.uav, step=p.step, start=(p.start.ix, p.start.iy, p.start.heading),
        moves=np.asarray(p.moves, dtype=np.int64), cells=np.asarray(p.cells, dtype=np.int64),
    )


def plan_of(m: PlanMsg) -> Plan:
    """A wire plan as the core's plan (headings rebuilt from the moves)."""
    heads = (m.start[2] + np.cumsum(np.asarray(m.moves, dtype=np.int64))) % 8
    return Plan(
        uav=m.uav, step=m.step, start=UavState(*m.start),
        moves=np.asarray(m.moves, dtype=np.int64), cells=np.asarray(m.cells, dtype=np.int64),
        headings=heads.astype(np.int64),
    )


@dataclass(frozen=True)
class PeerAlive:
    """Peer ``uav``'s liveliness token appeared (``alive``) or vanished."""

    uav: int
    alive: bool


@dataclass(frozen=True)
class OwnDetection:
    """A :class:`DetectorReading` for this UAV (the detector input, ``detect/<I>``)."""

    reading: DetectorReading
    wall: float  # arrival (Zenoh callback, monotonic)


@dataclass(frozen=True)
class PeerObs:
    """A peer's CIM delta (its own observations), sent at its ``step``."""

    uav: int
    step: int
    obs: Observations


@dataclass(frozen=True)
class PeerPlan:
    """A peer's plan."""

    plan: Plan


@dataclass(frozen=True)
class PeerState:
    """A peer's AgentState (position, target cell, time): the reactive separation's input."""

    state: AgentState


@dataclass(frozen=True)
class PeerArea:
    """A search area another agent announced (its vehicle's GCS drew it)."""

    msg: SearchAreaMsg


@dataclass(frozen=True)
class PeerDigest:
    """A peer's map digest at its checkpoint ``step``."""

    uav: int
    step: int
    digest: bytes


@dataclass(frozen=True)
class PeerHistory:
    """A peer's answer to a history query (:meth:`AgentBus.ask_history`)."""

    msg: ObsHistory


@dataclass(frozen=True)
class HistoryQuery:
    """A query on this agent's ``hist/<I>``: answer it with :meth:`AgentBus.answer`."""

    query: Any
    parameters: str


@dataclass(frozen=True)
class HistoryDone:
    """A history query this agent sent is over (every answer came, or it timed out)."""

    tag: int


Intake = (PeerAlive | OwnDetection | PeerObs | PeerPlan | PeerState | PeerArea
          | PeerDigest | PeerHistory | HistoryQuery | HistoryDone)


class AgentBus:
    """UAV ``uav``'s Zenoh session (see the module docstring). It counts in ``counts``
    (messages, peers, queries) and refuses bad input into ``rejected``."""

    def __init__(self, keys: KeySpace, zcfg: ZenohConfig, *, uav: int, n_uavs: int,
                 shape: tuple[int, int], counts: BusCounts, rejected: Rejections) -> None:
        self.keys = keys
        self.zcfg = zcfg
        self.uav = uav
        self.n_uavs = n_uavs
        self.shape = shape
        self.counts = counts
        self.rejected = rejected
        self.q: queue.SimpleQueue[tuple[str, str, Any, float]] = queue.SimpleQueue()
        self.queryable: Any = None
        self._asks = 0
        self.wake_fd, self._wake_w = os.pipe()
        os.set_blocking(self.wake_fd, False)
        os.set_blocking(self._wake_w, False)
        self.session: Any = None
        self.pub: dict[Kind, Any] = {}
        self.subs: list[Any] = []
        self.token: Any = None

    # ---------------------------------------------------------------- zenoh's threads
    def _enqueue(self, what: str, key: str, payload: Any) -> None:
        self.q.put((what, key, payload, time.monotonic()))
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._wake_w, b"x")

    def _on_sample(self, sample: Any) -> None:
        try:
            self._enqueue("data", str(sample.key_expr), sample.payload.to_bytes())
        except Exception:  # never raise into zenoh's thread
            self._enqueue("data", "?", b"")

    def _on_query(self, query: Any) -> None:  # answered from the main loop
        try:
            self._enqueue("query", self.keys.hist(self.uav), query)
        except Exception:  # never raise into zenoh's thread
            pass

    def _on_reply(self, reply: Any) -> None:
        try:
            ok = reply.ok
            if ok is None:
                self._enqueue("data", "?", b"")  # an error reply: counted as a bad key
            else:
                self._enqueue("hist", str(ok.key_expr), ok.payload.to_bytes())
        except Exception:
            self._enqueue("data", "?", b"")

    def _on_alive(self, sample: Any) -> None:
        what = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        self._enqueue(what, str(sample.key_expr), b"")

    # ---------------------------------------------------------------- session
    def open(self) -> None:
        """Open the session and declare everything (raises ``ProtocolError``)."""
        self.session = open_session(self.zcfg)
        s = self.session
        k = self.keys
        self.pub = {
            Kind.OBS: s.declare_publisher(k.obs(self.uav)),
            Kind.PLAN: s.declare_publisher(k.plan(self.uav)),
            Kind.STATE: s.declare_publisher(k.state(self.uav)),
            Kind.DIGEST: s.declare_publisher(k.digest(self.uav)),
            Kind.AREA: s.declare_publisher(k.area(self.uav)),
            Kind.TARGETS: s.declare_publisher(k.targets(self.uav)),
        }
        self.subs = [
            s.declare_subscriber(k.detect(self.uav), self._on_sample),
            s.declare_subscriber(k.wildcard(Kind.OBS), self._on_sample),
            s.declare_subscriber(k.wildcard(Kind.PLAN), self._on_sample),
            s.declare_subscriber(k.wildcard(Kind.STATE), self._on_sample),
            s.declare_subscriber(k.wildcard(Kind.AREA), self._on_sample),
            s.declare_subscriber(k.wildcard(Kind.DIGEST), self._on_sample),
        ]
        self.queryable = s.declare_queryable(k.hist(self.uav), self._on_query)
        self.token = s.liveliness().declare_token(k.alive(self.uav))
        self.subs.append(
            s.liveliness().declare_subscriber(k.wildcard(Kind.ALIVE), self._on_alive,
                                              history=True)
        )

    def close(self) -> None:
        """Undeclare everything and close the session (a live one hangs the exit)."""
        if self.session is None:
            return
        with contextlib.suppress(Exception):
            self.token.undeclare()
        with contextlib.suppress(Exception):
            self.queryable.undeclare()
        for sub in self.subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()
        self.session = None

    def close_pipe(self) -> None:
        for fd in (self.wake_fd, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def drain_wake(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.read(self.wake_fd, 65536)

    # ---------------------------------------------------------------- publishing
    def put(self, kind: Kind, msg: Any) -> None:
        try:
            self.pub[kind].put(encode(msg))
            self.counts.msgs_sent += 1
        except Exception as exc:  # a publish failure must not stop the agent
            self.counts.publish_errors += 1
            log.warning("publish %s failed: %s", kind.value, exc)

    def publish_plan(self, p: Plan) -> None:
        self.put(Kind.PLAN, plan_msg(p))

    def publish_own(self, step: int, now_s: float, own: Observations) -> None:
        """Own observations (``own``, possibly several steps) as a CIM delta."""
        self.put(Kind.OBS, CimDelta(
            uav=self.uav, step=step, sim_time_us=int(max(now_s, 0) * 1e6),
            obs_steps=own.step, cells=np.stack([own.ix, own.iy], axis=1),
            detected=own.detected, lr=own.lr))

    def publish_digest(self, cp: Checkpoint) -> None:
        """The checkpoint's digest, with the map itself as block means (full resolution up
        to 255 cells a side) for viewers' heatmaps."""
        nx, ny = cp.p.shape
        coarse = coarse_map(cp.p, (min(nx, MAX_COARSE), min(ny, MAX_COARSE)))
        self.put(Kind.DIGEST, MapDigest(uav=self.uav, step=cp.step, digest=cp.wire_digest,
                                        coarse=coarse))

    # ---------------------------------------------------------------- history
    def ask_history(self, uav: int | None, start: int, stop: int, timeout_s: float) -> int:
        """Ask peer ``uav``'s (None: every peer's) ``hist/`` queryable for steps
        ``[start, stop)``; the answers come as :class:`PeerHistory`, then one
        :class:`HistoryDone` with the returned tag."""
        self._asks += 1
        tag = self._asks
        key = self.keys.wildcard(Kind.HIST) if uav is None else self.keys.hist(uav)
        try:
            self.session.get(f"{key}?{hist_parameters(start, stop)}", zenoh.handlers.Callback(
                self._on_reply, lambda: self._enqueue("hist_done", "", tag)),
                timeout=timeout_s)
            self.counts.history_asked += 1
        except Exception as exc:  # a failed get must not stop the agent
            self.counts.publish_errors += 1
            log.warning("history query failed: %s", exc)
            self._enqueue("hist_done", "", tag)
        return tag

    def ask_readings(self, start: int, stop: int, timeout_s: float = 2.0) -> None:
        """Ask the world's ``readings/<I>`` again for this UAV's readings of steps
        ``[start, stop)`` (one missed); they come in as :class:`OwnDetection`."""
        try:
            # every reply has the same key: no consolidation, or only the last would come
            self.session.get(f"{self.keys.readings(self.uav)}?{hist_parameters(start, stop)}",
                             self._on_reading_reply, timeout=timeout_s,
                             consolidation=zenoh.ConsolidationMode.NONE)
            self.counts.readings_asked += 1
        except Exception as exc:
            self.counts.publish_errors += 1
            log.warning("readings query failed: %s", exc)

    def _on_reading_reply(self, reply: Any) -> None:
        try:
            ok = reply.ok
            if ok is not None:
                self._enqueue("data", str(ok.key_expr), ok.payload.to_bytes())
        except Exception:
            self._enqueue("data", "?", b"")

    def answer(self, query: Any, payload: bytes | None) -> None:
        """Reply to a :class:`HistoryQuery` (``payload`` None: no answer) and finish it."""
        try:
            if payload is not None:
                query.reply(self.keys.hist(self.uav), payload)
                self.counts.history_answered += 1
        except Exception as exc:
            self.counts.publish_errors += 1
            log.warning("history answer failed: %s", exc)
        finally:
            with contextlib.suppress(Exception):
                query.drop()

    # ---------------------------------------------------------------- intake
    def reject(self, reason: str, detail: str = "") -> None:
        self.rejected.add(reason, detail)

    def intake(self) -> Iterator[Intake]:
        """What the callbacks queued, decoded and checked, in order of arrival."""
        while True:
            try:
                what, key, payload, wall = self.q.get_nowait()
            except queue.Empty:
                return
            if what == "hist_done":
                yield HistoryDone(int(payload))
                continue
            if what == "query":
                yield HistoryQuery(payload, str(payload.parameters))
                continue
            try:
                pk = self.keys.parse(key)
            except KeyExprError as exc:
                self.reject("key", str(exc))
                continue
            if what in ("alive", "gone"):
                if pk.kind is Kind.ALIVE and pk.uav is not None and pk.uav != self.uav:
                    if pk.uav >= self.n_uavs:
                        self.reject("uav", f"liveliness of unknown UAV {pk.uav}")
                        continue
                    yield PeerAlive(pk.uav, what == "alive")
                    log.info("peer %d %s", pk.uav, "joined" if what == "alive" else "lost")
                    if what == "alive":
                        self.counts.peers_joined += 1
                    else:
                        self.counts.peers_lost += 1
                continue
            if pk.kind in (Kind.OBS, Kind.PLAN, Kind.STATE, Kind.AREA, Kind.DIGEST, Kind.HIST) \
                    and pk.uav == self.uav:
                continue  # our own publication echoed back
            self.counts.msgs_received += 1
            try:
                msg = decode(payload, area_shape=self.shape)
            except MessageError as exc:
                if pk.kind is Kind.DETECT:  # the detector input's own reasons
                    why = ("nan" if isinstance(exc, NonFiniteFieldError) else "out_of_area"
                           if isinstance(exc, OutOfAreaCellError) else type(exc).__name__)
                    self.reject("detect_" + why, str(exc))
                else:
                    self.reject(type(exc).__name__, str(exc))
                continue
            item = self._checked(pk.kind, pk.uav, msg, wall)
            if item is not None:
                yield item

    def _checked(self, kind: Kind, uav: int | None, msg: Any, wall: float) -> Intake | None:
        got = getattr(msg, "uav", None)
        if got != uav:
            self.reject("uav_mismatch", f"key uav {uav} != message uav {got}")
            return None
        if kind in (Kind.DETECT, Kind.READINGS):  # a reading, or one asked again
            if not isinstance(msg, DetectorReading):
                self.reject("type", f"{type(msg).__name__} on {kind.value}")
                return None
            if kind is Kind.READINGS:
                self.counts.readings_resent += 1
            return OwnDetection(msg, wall)
        if kind is Kind.OBS:
            if not isinstance(msg, CimDelta):
                self.reject("type", f"{type(msg).__name__} on obs")
                return None
            n = len(msg.cells)
            obs = Observations(msg.obs_steps, np.full(n, msg.uav), msg.cells[:, 0],
                               msg.cells[:, 1], msg.detected,
                               lr=None if msg.lr is None else np.array(msg.lr))
            return PeerObs(msg.uav, msg.step, obs)
        if kind is Kind.PLAN:
            if not isinstance(msg, PlanMsg):
                self.reject("type", f"{type(msg).__name__} on plan")
                return None
            return PeerPlan(plan_of(msg))
        if kind is Kind.STATE:
            if not isinstance(msg, AgentState):
                self.reject("type", f"{type(msg).__name__} on state")
                return None
            return PeerState(msg)
        if kind is Kind.DIGEST:
            if not isinstance(msg, MapDigest):
                self.reject("type", f"{type(msg).__name__} on digest")
                return None
            return PeerDigest(msg.uav, msg.step, bytes(msg.digest))
        if kind is Kind.HIST:
            if not isinstance(msg, ObsHistory):
                self.reject("type", f"{type(msg).__name__} on hist")
                return None
            return PeerHistory(msg)
        if kind is Kind.AREA:
            if not isinstance(msg, SearchAreaMsg):
                self.reject("type", f"{type(msg).__name__} on area")
                return None
            return PeerArea(msg)
        return None
