"""Repairing a finalized map: late and missed observations are folded by re-finalizing.

Pure. The decision (``docs/ARCHITECTURE.md``, *Repair*): a finalized step is never patched
in place. When an agent learns of looks of finalized steps that it did not fold -- a late
delta, or the history a peer serves after the two maps' digests differed -- it
**re-finalizes**: it replays its pristine start map over the union of its archive
(:class:`autonomy.core.history.ObservationArchive`) and the new looks, step by step with
the same fold as finalization, back up to the step it was at. The result is bit-identical
to the map of an agent that had every look in time, because a finalized map depends only
on the set of looks (and the search areas), not on when they came. A restarting agent is
the same case from step 0.

Re-finalizing costs one replay step (about the cost of one finalization) per finalized
step, so late looks are not repaired one by one: they wait for the next checkpoint
boundary and are folded together then (:meth:`RepairMixin.repair_late`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from autonomy.core.history import LookVal, ObservationArchive
from autonomy.core.history import same_look as _same
from autonomy.core.history import union_look as _union
from autonomy.core.observations import Observations

if TYPE_CHECKING:
    from autonomy.core.cim import CIM

_Key = tuple[int, int, int]
_Val = LookVal

#: late looks kept for the next repair at most (the oldest are dropped and counted)
LATE_PENDING_MAX = 200_000


@dataclass
class RepairResult:
    """What one :meth:`RepairMixin.repair` did."""

    logged: int = 0  # looks of open steps (>= F) taken into the log
    folded: int = 0  # looks of finalized steps (< F) folded by re-finalizing
    known: int = 0  # looks already held
    rebuilt_steps: int = 0  # steps replayed (0: no re-finalization)
    rejected: str | None = None


class RepairMixin:
    """History and re-finalization for :class:`autonomy.core.merge.MergedCIM`."""

    # provided by MergedCIM
    _final: CIM
    _base0: CIM
    _log: dict[int, dict[_Key, _Val]]
    _done_keys: dict[int, dict[_Key, _Val]]
    _chain: dict[int, Any]
    archive: ObservationArchive
    confirmations: list[object]
    checkpoints: deque[Any]
    late_dropped: int
    repairs: int

    def _init_repair(self) -> None:
        self._late_pending: dict[tuple[int, int, int, int], _Val] = {}
        self.late_dropped = 0
        self.repairs = 0
        self.repaired_looks = 0

    @property
    def held_until(self) -> int:
        """One past the last step of which a look is held (at least ``F``)."""
        return max([int(self._final.step), *(s + 1 for s in self._log)])

    def history(self, steps: range) -> Observations:
        """Every look this agent holds of ``steps``: folded (the archive) or logged."""
        F = int(self._final.step)
        parts = [self.archive.get(range(steps.start, min(steps.stop, F)))]
        for s in range(max(steps.start, F), steps.stop):
            entries = self._log.get(s)
            if entries:
                parts.append(self._observations(s, entries, None).canonical())  # type: ignore[attr-defined]
        parts = [p for p in parts if len(p)]
        return Observations.concat(parts) if parts else Observations.empty()

    def _note_late(self, s: int, key: _Key, val: _Val) -> None:
        if len(self._late_pending) >= LATE_PENDING_MAX:
            self.late_dropped += 1
            return
        k = (s, *key)
        old = self._late_pending.get(k)
        self._late_pending[k] = val if old is None else _union(old, val)

    @property
    def late_pending(self) -> int:
        """Late looks waiting for the next re-finalization."""
        return len(self._late_pending)

    def repair(self, obs: Observations, now_s: float) -> RepairResult:
        """Take looks of any UAV and any step (a peer's history): open steps are logged as
        :meth:`add` does, finalized ones re-finalize the map if any is new to it."""
        res = RepairResult()
        reason = self.validate(obs, now_s)  # type: ignore[attr-defined]
        if reason is not None:
            res.rejected = reason
            return res
        if len(obs) == 0:
            return res
        F = int(self._final.step)
        step = np.asarray(obs.step)
        open_ = step >= F
        if open_.any():
            r = self.add(obs.select(open_), now_s)  # type: ignore[attr-defined]
            res.logged = r.accepted
            res.known += r.duplicates
        old = ~open_
        if old.any():
            lrs = (np.full(len(obs), np.nan) if obs.lr is None
                   else np.asarray(obs.lr, dtype=np.float64))
            extra: dict[tuple[int, int, int, int], _Val] = {}
            for s, u, x, y, d, r_ in zip(step[old].tolist(), np.asarray(obs.uav)[old].tolist(),
                                         np.asarray(obs.ix)[old].tolist(),
                                         np.asarray(obs.iy)[old].tolist(),
                                         np.asarray(obs.detected)[old].tolist(),
                                         lrs[old].tolist(), strict=True):
                extra[(s, u, x, y)] = (bool(d), float(r_))
            folded, rebuilt = self._refinalize(extra)
            res.folded = folded
            res.known += len(extra) - folded
            res.rebuilt_steps = rebuilt
        return res

    def repair_late(self) -> int:
        """Fold the late looks waiting since the last repair (re-finalizing once); returns
        how many were new to the map."""
        if not self._late_pending:
            return 0
        extra, self._late_pending = self._late_pending, {}
        return self._refinalize(extra)[0]

    def _refinalize(self, extra: dict[tuple[int, int, int, int], _Val]) -> tuple[int, int]:
        """Re-finalize with ``extra`` looks of finalized steps; returns (new looks, steps
        replayed). Nothing is replayed when every look is already folded as it is."""
        by_step: dict[int, dict[_Key, _Val]] = {}
        new = 0
        for (s, u, x, y), val in extra.items():
            cur = by_step.get(s)
            if cur is None:
                cur = by_step[s] = self.archive.keys(s)
            old = cur.get((u, x, y))
            merged = val if old is None else _union(old, val)
            if old is None or not _same(merged, old):
                cur[(u, x, y)] = merged
                new += 1
        if new == 0:
            return 0, 0
        F = int(self._final.step)
        steps = set(self.archive.steps) | set(by_step)
        full = {s: by_step[s] if s in by_step else self.archive.keys(s) for s in steps}
        open_log = self._log
        self._log = {**full, **open_log}  # the open steps (>= F) are untouched
        self._final = self._base0.copy()
        self._chain = {}
        self._done_keys = {}
        self.archive = ObservationArchive()
        self.confirmations = []
        self.checkpoints.clear()
        start = int(self._final.step)
        if start % self.cfg.checkpoint_steps == 0:  # type: ignore[attr-defined]
            self._checkpoint()  # type: ignore[attr-defined]
        self._finalize_to(F)  # type: ignore[attr-defined]
        self.repairs += 1
        self.repaired_looks += new
        return new, F - start
