"""Repairing a finalized map: what it takes to fold late and missed looks by re-finalizing.

Pure. A finalized step is never patched in place (``docs/ARCHITECTURE.md``, *Repair*).
When an agent learns of looks of finalized steps that it did not fold -- a late delta, or
the history a peer serves after the two maps' digests differed -- its map is
**re-finalized**: the pristine start map is replayed over the union of the archive of
folded looks (:class:`autonomy.core.history.ObservationArchive`) and the new looks, step by
step with the same fold as finalization, back up to the step it was at. The result is
bit-identical to the map of an agent that had every look in time, because a finalized map
depends only on the set of looks (and the search areas), not on when they came. A
restarting agent is the same case from step 0.

:class:`MapRepair` holds what that needs and nothing of the merge: the start map, the
archive, the late looks waiting and the counts. :class:`autonomy.core.merge.MergedCIM`
owns one, archives every step it finalizes into it, and runs the replay itself (its own
finalization) from the :class:`Refinalization` that :meth:`MapRepair.plan` returns.

Re-finalizing costs one replay step (about the cost of one finalization) per finalized
step, so late looks are not repaired one by one: they wait in :class:`MapRepair` for the
next checkpoint boundary and are folded together then.
"""

from __future__ import annotations

from dataclasses import dataclass

from autonomy.core.cim import CIM
from autonomy.core.history import LookKey, LookVal, ObservationArchive, same_look, union_look

#: a look of a finalized step: (step, uav, ix, iy)
StepLookKey = tuple[int, int, int, int]

#: late looks kept for the next repair at most (the oldest are dropped and counted)
LATE_PENDING_MAX = 200_000


@dataclass
class RepairResult:
    """What one :meth:`autonomy.core.merge.MergedCIM.repair` did."""

    logged: int = 0  # looks of open steps (>= F) taken into the log
    folded: int = 0  # looks of finalized steps (< F) folded by re-finalizing
    known: int = 0  # looks already held
    rebuilt_steps: int = 0  # steps replayed (0: no re-finalization)
    rejected: str | None = None


@dataclass(frozen=True)
class Refinalization:
    """What a re-finalization replays: ``looks`` ``{step: {(uav, ix, iy): (detected,
    lr)}}`` of every finalized step with a look (the archive's and the new ones), onto
    ``start``, a fresh copy of the pristine start map; ``new`` looks are new to the map."""

    looks: dict[int, dict[LookKey, LookVal]]
    start: CIM
    new: int


class MapRepair:
    """The start map, the archive of folded looks and the late looks waiting for a repair.

    ``base`` is copied: the map's state before any finalization (its prior at its start
    step), what every re-finalization starts from.
    """

    def __init__(self, base: CIM, *, late_max: int = LATE_PENDING_MAX) -> None:
        self._base0 = base.copy()
        self._late_max = int(late_max)
        #: every look folded into the finalized map, by step
        self.archive = ObservationArchive()
        self._late: dict[StepLookKey, LookVal] = {}
        #: late looks dropped because ``late_max`` were already waiting
        self.late_dropped = 0
        #: re-finalizations planned, and the looks new to the map they brought
        self.repairs = 0
        self.repaired_looks = 0

    # ------------------------------------------------------------------ late looks
    def note_late(self, step: int, key: LookKey, val: LookVal) -> None:
        """Keep a look of the finalized ``step`` for the next repair (copies of one look
        are united, independently of their order)."""
        if len(self._late) >= self._late_max:
            self.late_dropped += 1
            return
        k = (int(step), *key)
        old = self._late.get(k)
        self._late[k] = val if old is None else union_look(old, val)

    @property
    def late_pending(self) -> int:
        """Late looks waiting for the next re-finalization."""
        return len(self._late)

    def take_late(self) -> dict[StepLookKey, LookVal]:
        """The late looks waiting, which stop waiting."""
        late, self._late = self._late, {}
        return late

    # ------------------------------------------------------------------ re-finalization
    def plan(self, extra: dict[StepLookKey, LookVal]) -> Refinalization | None:
        """The re-finalization that folds ``extra`` (looks of finalized steps), or None
        when every one of them is already folded as it is (nothing to replay).

        A planned re-finalization is counted and empties the archive: the replay archives
        every step again as it finalizes it."""
        by_step: dict[int, dict[LookKey, LookVal]] = {}
        new = 0
        for (s, u, x, y), val in extra.items():
            cur = by_step.get(s)
            if cur is None:
                cur = by_step[s] = self.archive.keys(s)
            old = cur.get((u, x, y))
            merged = val if old is None else union_look(old, val)
            if old is None or not same_look(merged, old):
                cur[(u, x, y)] = merged
                new += 1
        if new == 0:
            return None
        steps = set(self.archive.steps) | set(by_step)
        looks = {s: by_step[s] if s in by_step else self.archive.keys(s) for s in steps}
        self.archive = ObservationArchive()
        self.repairs += 1
        self.repaired_looks += new
        return Refinalization(looks=looks, start=self._base0.copy(), new=new)
