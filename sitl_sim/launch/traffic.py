"""The swarm's Zenoh traffic as the launcher's router sees it: payload bytes per key kind.

:class:`Traffic` counts, per key kind, the messages and their payload bytes (the encoded
message, without Zenoh's framing) that reach a subscriber in the launcher's router
session; it is fed by :class:`sitl_sim.launch.hub.ZenohHub`. :meth:`Traffic.snapshot` is
taken when the search starts and when it ends; :func:`traffic_report` turns the two into
the report's ``zenoh_traffic``: per kind and in all, bytes per UAV per decision step over
the search. The agents' publications (:data:`AGENT_KINDS`) make the bar's figure; the
world's ``detect/*`` readings are counted beside them. Query replies (``hist/*``,
``readings/*``) go to the asker only and are not seen here (each agent counts its own
bytes per kind, ``bytes_sent`` in ``agent<I>.json``).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from protocol.keys import Kind

#: what the agents publish (the bar's bytes per UAV per step)
AGENT_KINDS = (Kind.OBS, Kind.PLAN, Kind.STATE, Kind.DIGEST, Kind.TARGETS, Kind.AREA)
#: counted beside them: the detector input (the world's readings)
OTHER_KINDS = (Kind.DETECT,)

#: kind value -> (messages, payload bytes)
Counts = dict[str, tuple[int, int]]


@dataclass
class Traffic:
    """Messages and payload bytes per key kind (thread-safe: Zenoh's callbacks add)."""

    _counts: dict[str, list[int]] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, kind: Kind, nbytes: int) -> None:
        with self._lock:
            c = self._counts.setdefault(kind.value, [0, 0])
            c[0] += 1
            c[1] += int(nbytes)

    def snapshot(self) -> Counts:
        """The counts so far."""
        with self._lock:
            return {k: (v[0], v[1]) for k, v in self._counts.items()}


def traffic_report(before: Mapping[str, tuple[int, int]], after: Mapping[str, tuple[int, int]],
                   *, n_uavs: int, steps: float) -> dict[str, Any]:
    """The traffic between two snapshots: per kind ``msgs``, ``bytes`` and
    ``bytes_per_uav_step`` (bytes / (``n_uavs`` * ``steps``)), and the agents' total
    ``agent_bytes_per_uav_step`` (the kinds of :data:`AGENT_KINDS`). ``steps``: decision
    steps per agent over the interval (the figures are None when it is not positive)."""
    denom = float(n_uavs) * float(steps)
    kinds: dict[str, dict[str, Any]] = {}
    total = 0
    for k in sorted(set(before) | set(after)):
        m0, b0 = before.get(k, (0, 0))
        m1, b1 = after.get(k, (0, 0))
        msgs, nbytes = m1 - m0, b1 - b0
        kinds[k] = {"msgs": msgs, "bytes": nbytes,
                    "bytes_per_uav_step": round(nbytes / denom, 1) if denom > 0 else None,
                    "agent": k in {a.value for a in AGENT_KINDS}}
        if kinds[k]["agent"]:
            total += nbytes
    return {"kinds": kinds, "uavs": int(n_uavs), "steps": round(float(steps), 2),
            "agent_bytes": total,
            "agent_bytes_per_uav_step": round(total / denom, 1) if denom > 0 else None,
            "counted_at": "the launcher's router: payload bytes of every publication on the "
                          "agents' keys (and detect/*) between the search's start and end"}
