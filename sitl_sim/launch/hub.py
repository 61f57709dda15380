"""The launcher's Zenoh router and what it learns from the agents' messages.

:class:`ZenohHub` is the router every child connects to (so killing a child never
partitions the others); :class:`Progress` holds each agent's latest ``AgentState`` for the
progress bar, the stall check and the end of the run; its
:class:`~sitl_sim.launch.traffic.Traffic` counts the payload bytes of every publication on
the agents' keys (and ``detect/*``), per key kind.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from protocol.errors import MessageError
from protocol.keys import KeySpace, Kind
from protocol.messages import AgentState, AgentStatus, decode
from protocol.shared_clock import ClockFollower
from protocol.zenoh_cfg import ZenohConfig, loopback_endpoint, open_session
from sitl_sim.launch.traffic import AGENT_KINDS, OTHER_KINDS, Traffic


@dataclass
class Progress:
    """What the launcher knows of each agent from its ``AgentState`` messages."""

    states: dict[int, Any] = field(default_factory=dict)  # uav -> latest AgentState
    received: int = 0
    rejected: int = 0
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    changed: threading.Condition = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.changed = threading.Condition(self.lock)

    def decisions(self) -> dict[int, int]:
        with self.lock:
            return {u: int(s.decisions) for u, s in self.states.items()}

    def done(self) -> set[int]:
        """UAVs whose agent reported DONE (its ``--steps`` decisions made)."""
        with self.lock:
            return {u for u, s in self.states.items() if s.status == AgentStatus.DONE}

    def wait_for(self, pred: Any, timeout_s: float) -> bool:
        """Wait until ``pred(decisions dict)`` is true (True) or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while True:
                if pred({u: int(s.decisions) for u, s in self.states.items()}):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.changed.wait(min(left, 0.5))


class ZenohHub:
    """The launcher's Zenoh router: every child connects to it, so killing a child never
    partitions the others; it also listens to the agents' ``state/*`` for progress."""

    def __init__(self, port: int, mission: str, shape: tuple[int, int], *,
                 config_file: str = "", endpoint: str = "",
                 also_listen: tuple[str, ...] = (), lease_ms: int | None = None) -> None:
        """``config_file``: a router config (``--secure``: TLS and the access-control list,
        :mod:`sitl_sim.launch.secure`) whose members connect to ``endpoint``."""
        self.endpoint = endpoint or loopback_endpoint(port)
        self.keys = KeySpace(mission)
        self.shape = shape
        self.progress = Progress()
        self.traffic = Traffic()
        self._session = open_session(
            ZenohConfig(config_file=config_file) if config_file else
            ZenohConfig(mode="router", listen=(self.endpoint, *also_listen),
                        multicast_scouting=False, lease_ms=lease_ms)
        )
        self.session = self._session
        try:
            self._sub = self._session.declare_subscriber(
                self.keys.wildcard(Kind.STATE), self._on_state
            )
            self._counters = [
                self._session.declare_subscriber(self.keys.wildcard(k), self._counter(k))
                for k in (*AGENT_KINDS, *OTHER_KINDS)]
            #: the swarm's shared clock as the launcher sees it (for the final drain)
            self.clock = ClockFollower(self._session, self.keys)
        except Exception:
            self._session.close()
            raise

    def _counter(self, kind: Kind) -> Any:
        def count(sample: Any) -> None:
            try:
                self.traffic.add(kind, len(sample.payload))
            except Exception:  # noqa: BLE001 - never raise into zenoh's thread
                pass
        return count

    def _on_state(self, sample: Any) -> None:
        pr = self.progress
        try:
            msg = decode(bytes(sample.payload.to_bytes()), area_shape=self.shape)
            if not isinstance(msg, AgentState):
                raise MessageError(f"{type(msg).__name__} on a state key")
        except Exception:  # a bad message must never kill the hub's callback thread
            with pr.lock:
                pr.rejected += 1
            return
        with pr.changed:
            pr.received += 1
            prev = pr.states.get(msg.uav)
            if prev is None or msg.decisions >= prev.decisions:
                pr.states[msg.uav] = msg
            pr.changed.notify_all()

    def close(self) -> None:
        self.clock.close()
        for sub in (self._sub, *self._counters):
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._session.close()
