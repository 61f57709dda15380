"""The agent's Zenoh side: session, publishers, subscribers, liveliness, and the intake.

:class:`AgentBus` (keys from :mod:`protocol.keys`) subscribes to ``detect/<I>`` (the
detector input), ``obs/*``, ``plan/*``, ``state/*`` (the peers' positions, for the reactive
separation), ``area/*`` (search areas from ground stations), ``digest/*`` (the peers' map
digests, for the anti-entropy of :mod:`autonomy.agent.repair`) and the liveliness of
``alive/*``; declares the token ``alive/<I>``; publishes ``obs/<I>``, ``plan/<I>``,
``state/<I>``, ``digest/<I>``, ``area/<I>`` and ``targets/<I>``; serves the queryable
``hist/<I>``, asks the peers' (:meth:`AgentBus.ask_history`) and the world's
``readings/<I>`` (:meth:`AgentBus.ask_readings`).

Zenoh's callbacks only queue raw bytes and wake the loop through a pipe
(:attr:`AgentBus.wake_fd`). :meth:`AgentBus.dispatch` then, in the main thread and in order
of arrival, hands everything to an :class:`Intake`: its table of :class:`Route` by key
kind says which message type each kind carries and which handler takes it. Every message
is checked the same way first -- the key parsed (:meth:`protocol.keys.KeySpace.parse`),
the agent's own publications echoed back skipped, :func:`protocol.messages.decode` with
the area shape, the key's UAV against the message's, the message's type against the
route's -- and a message that fails is dropped, counted per reason in ``rejected``
(:class:`autonomy.agent.counters.Rejections`) and logged: ``key``, ``uav`` (liveliness of
a UAV not in the scenario), the decode error's name (on ``detect/<I>``: ``detect_nan``,
``detect_out_of_area`` or ``detect_<error name>``), ``uav_mismatch``, ``type``. A handler
may refuse more (the core's reasons).
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh

from autonomy.agent.counters import BusCounts, Rejections
from autonomy.agent.wire import delta_msg, plan_msg
from autonomy.core.merge import Checkpoint
from autonomy.core.observations import Observations
from autonomy.core.planner import Plan
from protocol.errors import KeyExprError, MessageError, NonFiniteFieldError, OutOfAreaCellError
from protocol.keys import KeySpace, Kind, ParsedKey, hist_parameters
from protocol.messages import MAX_COARSE, MapDigest, Message, coarse_map, decode, encode
from protocol.zenoh_cfg import ZenohConfig, open_session

log = logging.getLogger("swarm.agent")

M = TypeVar("M")

#: the kinds this agent also publishes: its own key of them is its echo, skipped uncounted
ECHOED = frozenset({Kind.OBS, Kind.PLAN, Kind.STATE, Kind.AREA, Kind.DIGEST, Kind.HIST})


@dataclass(frozen=True)
class Route(Generic[M]):
    """What a key kind carries (``msg_type``) and who takes it: ``handle(msg, wall)``, with
    the message checked and ``wall`` its arrival (the Zenoh callback's monotonic time)."""

    msg_type: type[M]
    handle: Callable[[M, float], None]


@dataclass(frozen=True)
class Intake:
    """Where :meth:`AgentBus.dispatch` hands things: messages by their key's kind
    (``routes``), a peer's liveliness token appearing or vanishing (``alive(uav, alive)``),
    a query on ``hist/<I>`` (``query(query, parameters)``: answer it with
    :meth:`AgentBus.answer`) and the end of a history query this agent sent
    (``query_done(tag)``: every answer came, or it timed out)."""

    routes: Mapping[Kind, Route[Any]]
    alive: Callable[[int, bool], None]
    query: Callable[[Any, str], None]
    query_done: Callable[[int], None]


def decode_reason(kind: Kind, exc: MessageError) -> str:
    """The rejection reason of a message that did not decode: the error's name, or on the
    detector input its own reasons (``detect_nan``, ``detect_out_of_area``,
    ``detect_<error name>``)."""
    if kind is not Kind.DETECT:
        return type(exc).__name__
    if isinstance(exc, NonFiniteFieldError):
        return "detect_nan"
    if isinstance(exc, OutOfAreaCellError):
        return "detect_out_of_area"
    return "detect_" + type(exc).__name__


def sends_map(step: int, checkpoint_steps: int, uav: int, n_uavs: int) -> bool:
    """Whether ``uav`` sends the map with its digest of checkpoint ``step``: the agents
    take turns, one map per checkpoint for the swarm (every agent holds the same one)."""
    return (step // max(1, checkpoint_steps)) % max(1, n_uavs) == uav % max(1, n_uavs)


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
        self.put(Kind.OBS, delta_msg(self.uav, step, now_s, own))

    def publish_digest(self, cp: Checkpoint, map_blocks: int = 0) -> None:
        """The checkpoint's digest; with ``map_blocks`` > 0 also the map itself as block
        means on at most ``map_blocks`` blocks a side, for viewers' heatmaps."""
        coarse = None
        if map_blocks > 0:
            nx, ny = cp.p.shape
            side = min(map_blocks, MAX_COARSE)
            coarse = coarse_map(cp.p, (min(nx, side), min(ny, side)))
        self.put(Kind.DIGEST, MapDigest(uav=self.uav, step=cp.step, digest=cp.wire_digest,
                                        coarse=coarse))

    # ---------------------------------------------------------------- history
    def ask_history(self, uav: int | None, start: int, stop: int, timeout_s: float) -> int:
        """Ask peer ``uav``'s (None: every peer's) ``hist/`` queryable for steps
        ``[start, stop)``; the answers come on the ``hist`` route, then the intake's
        ``query_done`` with the returned tag."""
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
        ``[start, stop)`` (one missed); they come on the ``readings`` route."""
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
        """Reply to a query on ``hist/<I>`` (``payload`` None: no answer) and finish it."""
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
    def dispatch(self, intake: Intake) -> None:
        """Hand what the callbacks queued to ``intake``, checked (module docstring), in
        order of arrival."""
        while True:
            try:
                what, key, payload, wall = self.q.get_nowait()
            except queue.Empty:
                return
            if what == "hist_done":
                intake.query_done(int(payload))
                continue
            if what == "query":
                intake.query(payload, str(payload.parameters))
                continue
            try:
                pk = self.keys.parse(key)
            except KeyExprError as exc:
                self.rejected.add("key", str(exc))
                continue
            if what in ("alive", "gone"):
                self._liveliness(pk, what == "alive", intake)
                continue
            if pk.kind in ECHOED and pk.uav == self.uav:
                continue  # our own publication echoed back
            self.counts.msgs_received += 1
            checked = self._checked(pk, payload, intake.routes)
            if checked is not None:
                route, msg = checked
                route.handle(msg, wall)

    def _liveliness(self, pk: ParsedKey, alive: bool, intake: Intake) -> None:
        if pk.kind is not Kind.ALIVE or pk.uav is None or pk.uav == self.uav:
            return  # our own token (or not a token at all)
        if pk.uav >= self.n_uavs:
            self.rejected.add("uav", f"liveliness of unknown UAV {pk.uav}")
            return
        intake.alive(pk.uav, alive)
        log.info("peer %d %s", pk.uav, "joined" if alive else "lost")
        if alive:
            self.counts.peers_joined += 1
        else:
            self.counts.peers_lost += 1

    def _checked(self, pk: ParsedKey, payload: Any,
                 routes: Mapping[Kind, Route[Any]]) -> tuple[Route[Any], Message] | None:
        """The route and the decoded message, or None (rejected: counted and logged)."""
        try:
            msg = decode(payload, area_shape=self.shape)
        except MessageError as exc:
            self.rejected.add(decode_reason(pk.kind, exc), str(exc))
            return None
        got = getattr(msg, "uav", None)
        if got != pk.uav:
            self.rejected.add("uav_mismatch", f"key uav {pk.uav} != message uav {got}")
            return None
        route = routes.get(pk.kind)
        if route is None or not isinstance(msg, route.msg_type):
            self.rejected.add("type", f"{type(msg).__name__} on {pk.kind.value}")
            return None
        return route, msg
