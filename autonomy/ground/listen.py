"""A ground tool's Zenoh side: every key of the mission in, decoded, into a SwarmPicture.

:class:`GroundListener` opens a session (the swarm's Zenoh flags), subscribes to the keys
it reads (:data:`READ`: not the observations, readings, truth samples and clock ticks, which
are most of the traffic) and the agents' liveliness, and queues what arrives from zenoh's
threads; :meth:`GroundListener.drain` decodes and feeds it to a
:class:`~autonomy.ground.picture.SwarmPicture` in the caller's thread. A message that does
not decode is counted (``picture.rejected``) and dropped.
"""

from __future__ import annotations

import contextlib
import queue
import time
from typing import Any

import zenoh

from autonomy.ground.picture import SwarmPicture
from protocol.errors import KeyExprError, MessageError
from protocol.keys import KeySpace, Kind
from protocol.messages import decode
from protocol.zenoh_cfg import ZenohConfig, open_session

#: keys a ground tool reads (the clock and the vehicles' truth are the simulator's; a
#: simulation's true targets are read for the view's toggle)
READ = frozenset({Kind.STATE, Kind.PLAN, Kind.DIGEST, Kind.AREA, Kind.TARGETS,
                  Kind.SIM_TARGETS})


class GroundListener:
    """Zenoh in for a ground tool (see the module docstring)."""

    def __init__(self, keys: KeySpace, zcfg: ZenohConfig) -> None:
        self.keys = keys
        self.zcfg = zcfg
        self.q: queue.SimpleQueue[tuple[str, str, bytes, float]] = queue.SimpleQueue()
        self.session: Any = None
        self._subs: list[Any] = []

    def open(self) -> None:
        """Open and subscribe (raises ``ProtocolError``)."""
        self.session = open_session(self.zcfg)
        s = self.session
        self._subs = [
            *(s.declare_subscriber(self.keys.wildcard(k), self._on_sample) for k in
              sorted(READ, key=lambda k: k.value)),
            s.liveliness().declare_subscriber(self.keys.wildcard(Kind.ALIVE), self._on_alive,
                                              history=True),
        ]

    def _on_sample(self, sample: Any) -> None:
        try:
            self.q.put(("data", str(sample.key_expr), sample.payload.to_bytes(),
                        time.monotonic()))
        except Exception:  # never raise into zenoh's thread
            pass

    def _on_alive(self, sample: Any) -> None:
        what = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        self.q.put((what, str(sample.key_expr), b"", time.monotonic()))

    def drain(self, picture: SwarmPicture) -> int:
        """Feed everything queued to ``picture``; how many items."""
        n = 0
        while True:
            try:
                what, key, payload, wall = self.q.get_nowait()
            except queue.Empty:
                return n
            n += 1
            try:
                pk = self.keys.parse(key)
            except KeyExprError:
                picture.rejected += 1
                continue
            if pk.uav is None and pk.kind is not Kind.SIM_TARGETS:
                continue
            if what != "data":
                if pk.kind is Kind.ALIVE and pk.uav is not None:
                    picture.on_alive(pk.uav, what == "alive")
                continue
            if pk.kind not in READ:
                continue
            try:
                msg = decode(payload)
            except MessageError:
                picture.rejected += 1
                continue
            picture.on_message(pk.kind, -1 if pk.uav is None else pk.uav, msg, wall)

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None
