"""The agent's history service: join with the swarm's map, and repair it after loss.

Three jobs around the merge's history (:meth:`autonomy.core.merge.MergedCIM.history`) and
re-finalization (:mod:`autonomy.core.repair`); the Zenoh side is
:class:`autonomy.agent.bus.AgentBus`:

* **Serve** the queryable ``hist/<I>``: a query for steps ``[from, to)`` gets every look this
  agent holds of them as one zlib-compressed ``ObsHistory``, cut at whole steps after
  ``MAX_LOOKS`` looks (``to_step`` says where; the asker asks on from there).
* **Join**: a starting agent asks every peer for the whole history before it commands its
  vehicle (:meth:`HistoryKeeper.join`). If the answers hold any look the mission is under
  way: the agent *rejoins* (:attr:`HistoryKeeper.rejoined`), with the swarm's map, from
  where its vehicle is (:meth:`autonomy.agent.core.AgentCore.rejoin`).
* **Anti-entropy**: every peer's ``MapDigest`` is compared with this agent's checkpoint of
  the same step. On a difference it asks that peer for the history up to that step, once
  per checkpoint; looks new to it re-finalize its map, and the peer, seeing the same
  difference, does the same with this agent's. Both then hold the union, and maps that
  hold the same looks are identical.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from autonomy.agent.bus import AgentBus
from autonomy.agent.counters import HistoryCounts, Rejections
from autonomy.core.merge import MergedCIM
from autonomy.core.observations import Observations
from autonomy.core.repair import RepairResult
from protocol.errors import KeyExprError, MessageError
from protocol.keys import HIST_MAX_STEPS, hist_params
from protocol.messages import MapDigest, ObsHistory, encode_zipped
from protocol.messages.history_msg import MAX_LOOKS

log = logging.getLogger("swarm.agent")


def history_msg(uav: int, merge: MergedCIM, start: int, stop: int,
                max_looks: int = MAX_LOOKS) -> ObsHistory:
    """The answer to a query for ``[start, stop)``: whole steps, at most ``max_looks``."""
    held = min(stop, merge.held_until)  # nothing is held past it: [held, stop) is empty
    parts: list[Observations] = []
    n = 0
    s = start
    while s < held:
        o = merge.history(range(s, s + 1))
        if n + len(o) > max_looks and n > 0:
            break
        parts.append(o)
        n += len(o)
        s += 1
    obs = Observations.concat([p for p in parts if len(p)]) if n else Observations.empty()
    return ObsHistory(uav=uav, from_step=start, to_step=stop if s >= held else s,
                      finalized_step=merge.finalized_step, uavs=obs.uav, obs_steps=obs.step,
                      cells=np.stack([obs.ix, obs.iy], axis=1).reshape(-1, 2),
                      detected=obs.detected, lr=obs.lr)


def observations_of(msg: ObsHistory) -> Observations:
    """A history answer's looks as the core's observations."""
    return Observations(msg.obs_steps, msg.uavs, msg.cells[:, 0], msg.cells[:, 1],
                        msg.detected, lr=None if msg.lr is None else np.array(msg.lr))


class HistoryKeeper:
    """UAV ``uav``'s side of the swarm's history (see the module docstring); it counts in
    ``counts`` and refuses bad queries and answers into ``rejected``."""

    def __init__(self, uav: int, merge: MergedCIM, bus: AgentBus, counts: HistoryCounts,
                 rejected: Rejections, *, query_timeout_s: float = 5.0) -> None:
        self.uav = uav
        self.merge = merge
        self.bus = bus
        self.counts = counts
        self.rejected = rejected
        self.query_timeout_s = query_timeout_s
        self.join_tag: int | None = None
        self.join_done = False
        self.rejoined = False  # the join found a mission under way
        self._asks: dict[int, tuple[int | None, int]] = {}  # tag -> (peer, stop asked)
        self.peer_digest: dict[int, tuple[int, bytes]] = {}
        self._asked_at: dict[int, int] = {}  # peer -> checkpoint step last asked about

    # ---------------------------------------------------------------- serving
    def answer(self, query: Any, parameters: str) -> None:
        """Answer a query on ``hist/<I>`` for the steps its ``parameters`` name."""
        try:
            start, stop = hist_params(parameters)
            payload: bytes | None = encode_zipped(history_msg(self.uav, self.merge, start, stop))
        except (KeyExprError, MessageError) as exc:
            self.rejected.add("hist_query", str(exc))
            payload = None
        self.bus.answer(query, payload)

    # ---------------------------------------------------------------- asking
    def _ask(self, peer: int | None, start: int, stop: int) -> int:
        tag = self.bus.ask_history(peer, start, stop, self.query_timeout_s)
        self._asks[tag] = (peer, stop)
        return tag

    def join(self) -> None:
        """Ask every peer for the whole history (the start of a process)."""
        self.join_tag = self._ask(None, 0, HIST_MAX_STEPS)

    def join_wait(self, pump: Callable[[], None], clock_ready: Callable[[], bool],
                  wait_s: float) -> bool:
        """Join, pumping the intake until every answer came (at most ``wait_s`` wall, with
        the clock's first tick); returns whether the mission is under way (a rejoin)."""
        deadline = time.monotonic() + wait_s
        while not clock_ready() and time.monotonic() < deadline:
            pump()
        self.join()
        while not self.join_done and time.monotonic() < deadline:
            pump()
        if self.rejoined:
            log.info("agent %d: rejoining a mission under way: %d looks from the peers, map "
                     "finalized to step %d", self.uav, self.counts.history_looks_new,
                     self.merge.finalized_step)
        return self.rejoined

    def on_done(self, tag: int) -> None:
        self._asks.pop(tag, None)
        if tag == self.join_tag:
            self.join_done = True

    def on_history(self, msg: ObsHistory, now_s: float) -> RepairResult:
        """A peer's answer: its looks into the map (logged or re-finalized)."""
        res = self.merge.repair(observations_of(msg), now_s)
        if res.rejected:
            self.rejected.add("hist_" + res.rejected, f"history of agent {msg.uav}")
            return res
        self.counts.history_looks_new += res.logged + res.folded
        self.counts.history_looks_known += res.known
        if res.rebuilt_steps:
            self.counts.refinalized += 1
            log.info("agent %d: %d looks from agent %d re-finalized %d steps", self.uav,
                     res.folded, msg.uav, res.rebuilt_steps)
        if not self.join_done and len(msg.cells):
            self.rejoined = True
        asked = [(t, a) for t, a in self._asks.items() if a[0] in (None, msg.uav)]
        if len(msg.cells) and msg.to_step < min((a[1] for _t, a in asked), default=0):
            self._ask(msg.uav, msg.to_step, min(a[1] for _t, a in asked))  # page on
        return res

    # ---------------------------------------------------------------- anti-entropy
    def on_peer_digest(self, msg: MapDigest) -> None:
        """A peer's map digest at its checkpoint ``msg.step``: compared with ours."""
        old = self.peer_digest.get(msg.uav)
        if old is None or msg.step >= old[0]:
            self.peer_digest[msg.uav] = (msg.step, bytes(msg.digest))
        self.compare()

    def compare(self) -> None:
        """Ask a peer whose digest differs from ours at the same checkpoint (once per step)."""
        mine = {cp.step: cp.wire_digest for cp in self.merge.checkpoints}
        for peer, (step, dig) in sorted(self.peer_digest.items()):
            own = mine.get(step)
            if own is None or own == dig or self._asked_at.get(peer) == step:
                continue
            self._asked_at[peer] = step
            self.counts.digest_mismatches += 1
            log.info("agent %d: map differs from agent %d's at step %d: asking its history",
                     self.uav, peer, step)
            self._ask(peer, 0, step)
