"""The order-independent CIM merge: a finalized map, an observation log and a replay window.

Pure: no sockets, no clock reads; every entry point takes ``now_s`` (simulated seconds on
the swarm's shared clock). The agent (:mod:`autonomy.agent.core`) owns one
:class:`MergedCIM` and feeds it its own and its peers' observations.

Global steps
------------
Step ``g = decision_step(now_s, step_s)`` (:mod:`protocol.mission`) on the shared clock.
Every observation, own (from the UAV's detector on ``detect/<uav>``) or a peer's (its CIM
delta), carries the step it was made in. UAVs reach their decision points at different
times (diagonal cells take ``sqrt(2)`` longer), so the map is **not** advanced per
decision but per global step.

The merge (:class:`MergedCIM`)
------------------------------
The agent keeps

* a **finalized** CIM at step ``F``: every observation of steps ``< F`` folded in, and the
  map advanced (prediction, pheromone evolution) ``F`` times from the prior;
* an **observation log** for steps ``>= F``: ``step -> {(uav, ix, iy): (detected, lr)}``
  (``lr`` the reading's own likelihood ratio, NaN for the sensor model).

Step ``j`` is finalized when the clock passes ``(j + 1 + window_steps) * step_s``: its
logged observations are folded in canonical order (:meth:`Observations.canonical`) with
``CIM.observe`` and the map is advanced. Because folding happens only at finalization, in
a fixed order, from a set (not a sequence) of observations, **every agent that received
the same observations within the window has a bit-identical finalized map** whatever the
arrival order, and whatever the times at which it decided.

The **working** map used to plan at a decision in step ``g`` is a copy of the finalized
map with the logged steps ``F..g-1`` replayed onto it (observe, advance) and step ``g``'s
observations folded, so it sits at ``cim.step == g`` -- the point at which the fast
simulation plans (observe step ``k``, plan, advance). Peers' plans are passed as they
are: the planner reads a plan made at step ``s`` at absolute steps (``Plan.state_at``).

Precomputation: the replays ``F..s-1`` are kept as a chain of maps
(:meth:`MergedCIM.prepare`, called by the process between decisions); an entry is dropped
as soon as an observation of an earlier step is logged, and finalizing step ``F`` adopts
the chain's replay of it, so results are bit-identical to replaying afresh while a
decision only folds its own step and plans.

* **Duplicates** (same ``uav, step, ix, iy``) are dropped and counted, so re-sent deltas
  are harmless; the keys of recently finalized steps are remembered for that too. Two
  copies that disagree are a *conflict*: counted, and resolved by their union
  (:func:`autonomy.core.history.union_look`: a detection wins, then the larger ratio), so
  the result does not depend on which copy came first.
* **Late** observations (for a step already finalized, and not a duplicate) are counted,
  kept in a bounded diagnostic list (:attr:`MergedCIM.late_log`) and folded at the next
  checkpoint by re-finalizing; so are the looks a peer's history brings
  (:meth:`MergedCIM.repair`): agents with the same looks, same map. The map's
  :class:`~autonomy.core.repair.MapRepair` (:attr:`MergedCIM.repairer`) keeps what that
  takes -- the pristine start map, the archive of every folded look, the late looks
  waiting -- and plans each re-finalization, which this class replays with its own
  finalization.
* **Validation** happens before anything is logged: a batch with a cell outside the grid, a
  foreign or unknown UAV id, a negative step or one more than ``future_steps`` ahead of
  the clock is rejected whole (counted per reason), so the map never depends on a
  message that failed validation.
* **Search areas** (:meth:`MergedCIM.schedule_area`) take effect when the map reaches
  their step (:meth:`autonomy.core.cim.CIM.apply_area`), ordered by their key, so the
  areas in effect depend on the set of announcements, not on their order; the working
  map's plans keep to an area still to come, so the UAVs are inside when it takes effect.

Checkpoints: whenever ``F`` reaches a multiple of ``checkpoint_steps`` the finalized
``p`` map is copied into :attr:`MergedCIM.checkpoints` (last ``keep_checkpoints``) with its
digest; the process publishes the digest and writes the checkpoints to
``agent<I>_cim.npz`` so the launcher can compare agents at a common step.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from autonomy.core.cim import CIM
from autonomy.core.confirmed import Confirmation
from autonomy.core.history import LookKey, LookVal, same_look, union_look
from autonomy.core.observations import Observations
from autonomy.core.repair import MapRepair, RepairResult, StepLookKey
from autonomy.errors import MapError
from protocol.messages import map_digest
from protocol.mission import decision_step

#: reasons an observation batch is rejected (keys of the ``rejected`` counters)
REJECT_REASONS = ("shape", "uav", "step_negative", "step_future", "cell", "foreign_uav")


class MergeSettings(Protocol):
    """The merge's knobs (``autonomy.agent.config.AgentConfig`` has them; see its docs)."""

    @property
    def window_steps(self) -> int: ...

    @property
    def future_steps(self) -> int: ...

    @property
    def checkpoint_steps(self) -> int: ...

    @property
    def keep_checkpoints(self) -> int: ...


@dataclass(frozen=True)
class Checkpoint:
    """The finalized map at ``step`` (all observations of steps < step folded)."""

    step: int
    p: NDArray[np.float64]  # shape (nx, ny), read-only copy
    digest: str  # CIM.digest(): SHA-256 hex of every array of the map
    wire_digest: bytes  # protocol.messages.map_digest(p): the 16 bytes published


@dataclass
class AddResult:
    """What one :meth:`MergedCIM.add` did with a batch."""

    accepted: int = 0
    duplicates: int = 0
    conflicts: int = 0
    late: int = 0
    rejected: str | None = None  # reason, when the whole batch was rejected


@dataclass
class MergeCounters:
    """Running totals of :class:`MergedCIM` (for the agent's report)."""

    accepted: int = 0
    duplicates: int = 0
    conflicts: int = 0
    late: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r: 0 for r in REJECT_REASONS})


def _obs_arrays(obs: Observations) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    return (
        np.asarray(obs.step),
        np.asarray(obs.uav),
        np.asarray(obs.ix),
        np.asarray(obs.iy),
        np.asarray(obs.detected),
    )


class MergedCIM:
    """Finalized CIM + observation log; see the module docstring for the rules.

    ``base`` is the CIM at its start step (usually 0, holding the prior); it is owned by
    this object from now on.
    """

    def __init__(
        self,
        base: CIM,
        *,
        step_s: float,
        n_uavs: int,
        cfg: MergeSettings,
        late_log_max: int = 1000,
    ) -> None:
        if not step_s > 0:
            raise MapError(f"step_s must be > 0, got {step_s}")
        self._final = base
        #: the pristine start map, every folded look and the late looks: what
        #: re-finalizing replays (:mod:`autonomy.core.repair`)
        self.repairer = MapRepair(base)
        self.step_s = float(step_s)
        self.n_uavs = int(n_uavs)
        self.cfg = cfg
        self.shape: tuple[int, int] = (int(base.p.shape[0]), int(base.p.shape[1]))
        self._log: dict[int, dict[LookKey, LookVal]] = {}
        # keys of recently finalized steps, so a re-sent delta is a duplicate, not late
        self._done_keys: dict[int, dict[LookKey, LookVal]] = {}
        self._done_keep = max(8, 2 * cfg.window_steps + cfg.future_steps + 2)
        self.counters = MergeCounters()
        self.late_log: deque[tuple[int, int, int, int, bool]] = deque(maxlen=late_log_max)
        self.checkpoints: deque[Checkpoint] = deque(maxlen=cfg.keep_checkpoints)
        #: confirmations (found targets) returned by the finalized map's observe calls
        self.confirmations: list[Confirmation] = []
        # Replay chain (precomputation, see :meth:`prepare`): step s -> (the map at
        # ``cim.step == s`` with logged steps F..s-1 folded and advanced, the
        # confirmations of step s-1's fold). An entry is dropped as soon as an
        # observation of a step < s is logged, so it always equals a fresh replay.
        self._chain: dict[int, tuple[CIM, list[Confirmation]]] = {}
        self.chain_hits = 0
        self.chain_misses = 0
        # search areas to take effect: (step, order key, mask or None for the whole grid)
        self._areas: list[tuple[int, tuple[int, ...], NDArray[np.bool_] | None]] = []
        if self._final.step % cfg.checkpoint_steps == 0:
            self._checkpoint()

    # ------------------------------------------------------------------ queries
    @property
    def finalized_step(self) -> int:
        """``F``: observations of steps < F are folded into the finalized map."""
        return int(self._final.step)

    @property
    def finalized(self) -> CIM:
        """The finalized map (do not modify; :meth:`CIM.copy` it)."""
        return self._final

    @property
    def held_until(self) -> int:
        """One past the last step of which a look is held (at least ``F``)."""
        return max([int(self._final.step), *(s + 1 for s in self._log)])

    def history(self, steps: range) -> Observations:
        """Every look this agent holds of ``steps``: folded (the archive) or logged."""
        F = int(self._final.step)
        parts = [self.repairer.archive.get(range(steps.start, min(steps.stop, F)))]
        for s in range(max(steps.start, F), steps.stop):
            entries = self._log.get(s)
            if entries:
                parts.append(self._observations(s, entries, None).canonical())
        parts = [p for p in parts if len(p)]
        return Observations.concat(parts) if parts else Observations.empty()

    # the repair's archive and counts, as the agent's report reads them
    def has(self, step: int, uav: int, ix: int, iy: int) -> bool:
        """Whether the observation ``(step, uav, ix, iy)`` has been received."""
        key = (int(uav), int(ix), int(iy))
        return key in self._log.get(int(step), {}) or key in self._done_keys.get(int(step), {})

    def senders(self, step: int) -> frozenset[int]:
        """The UAVs with a logged (not yet finalized) observation of ``step``."""
        return frozenset(k[0] for k in self._log.get(int(step), {}))

    def logged(self, steps: range | None = None, uav: int | None = None) -> Observations:
        """The logged (not yet finalized) observations, optionally of one UAV / step range."""
        parts = []
        for s in sorted(self._log):
            if steps is not None and s not in steps:
                continue
            parts.append(self._observations(s, self._log[s], uav))
        return Observations.concat(parts).canonical() if parts else Observations.empty()

    def recent(self, steps: range, uav: int) -> Observations:
        """``uav``'s observations of ``steps``, finalized or not (for re-sending deltas)."""
        parts = []
        for s in steps:
            for src in (self._done_keys.get(s), self._log.get(s)):
                if src:
                    parts.append(self._observations(s, src, uav))
        return Observations.concat(parts).canonical() if parts else Observations.empty()

    @staticmethod
    def _observations(step: int, entries: Mapping[LookKey, LookVal],
                      uav: int | None) -> Observations:
        keys = [k for k in entries if uav is None or k[0] == uav]
        n = len(keys)
        if n == 0:
            return Observations.empty()
        arr = np.asarray(keys, dtype=np.int64).reshape(n, 3)
        vals = [entries[k] for k in keys]
        lr = np.asarray([v[1] for v in vals], dtype=np.float64)
        return Observations(
            step=np.full(n, step, dtype=np.int64),
            uav=arr[:, 0],
            ix=arr[:, 1],
            iy=arr[:, 2],
            detected=np.asarray([v[0] for v in vals], dtype=bool),
            lr=None if np.all(np.isnan(lr)) else lr,
        )

    # ------------------------------------------------------------------ input
    def validate(self, obs: Observations, now_s: float, *, sender: int | None = None) -> str | None:
        """The rejection reason for a batch, or None when every element is valid."""
        try:
            step, uav, ix, iy, det = _obs_arrays(obs)
        except (AttributeError, TypeError, ValueError):
            return "shape"
        n = step.shape[0] if step.ndim == 1 else -1
        if n < 0 or any(a.ndim != 1 or a.shape[0] != n for a in (uav, ix, iy, det)):
            return "shape"
        if n == 0:
            return None
        for a in (step, uav, ix, iy):
            if not np.issubdtype(a.dtype, np.integer):
                return "shape"
        if np.any(uav < 0) or np.any(uav >= self.n_uavs):
            return "uav"
        if sender is not None and np.any(uav != sender):
            return "foreign_uav"
        if np.any(step < 0):
            return "step_negative"
        if np.any(step > decision_step(now_s, self.step_s) + self.cfg.future_steps):
            return "step_future"
        if np.any(ix < 0) or np.any(ix >= self.shape[0]) or np.any(iy < 0) or np.any(
            iy >= self.shape[1]
        ):
            return "cell"
        return None

    def add(self, obs: Observations, now_s: float, *, sender: int | None = None) -> AddResult:
        """Validate and log a batch of observations (any steps, any order).

        ``sender``: when given, every observation must be that UAV's own (a peer only
        publishes its own observations; a UAV's ``detect/<uav>`` holds only that UAV's).
        """
        res = AddResult()
        reason = self.validate(obs, now_s, sender=sender)
        if reason is not None:
            res.rejected = reason
            self.counters.rejected[reason] = self.counters.rejected.get(reason, 0) + 1
            return res
        step, uav, ix, iy, det = _obs_arrays(obs)
        lrs = ([math.nan] * len(step) if getattr(obs, "lr", None) is None
               else np.asarray(obs.lr, dtype=np.float64).tolist())
        F = self.finalized_step
        changed = math.inf  # smallest step whose logged set changed
        for s, u, x, y, d, r in zip(
            step.tolist(), uav.tolist(), ix.tolist(), iy.tolist(), det.tolist(), lrs,
            strict=True,
        ):
            key = (u, x, y)
            val = (bool(d), float(r))
            if s < F:
                done = self._done_keys.get(s)
                if done is not None and key in done:
                    if same_look(done[key], val):
                        res.duplicates += 1
                    else:
                        res.conflicts += 1  # too late to change a folded step
                    continue
                res.late += 1
                self.late_log.append((s, u, x, y, val[0]))
                self.repairer.note_late(s, key, val)  # folded at the next checkpoint
                continue
            entries = self._log.setdefault(s, {})
            old = entries.get(key)
            if old is None:
                entries[key] = val
                res.accepted += 1
                changed = min(changed, s)
            elif same_look(old, val):
                res.duplicates += 1
            else:
                new = union_look(old, val)  # independent of arrival order
                if not same_look(new, old):
                    changed = min(changed, s)
                entries[key] = new
                res.conflicts += 1
        if changed != math.inf:
            self._invalidate(int(changed))
        c = self.counters
        c.accepted += res.accepted
        c.duplicates += res.duplicates
        c.conflicts += res.conflicts
        c.late += res.late
        return res

    # ------------------------------------------------------------------ time
    def finalizable_step(self, now_s: float) -> int:
        """The F the clock allows: steps j with ``(j + 1 + window) * step_s <= now_s``."""
        return decision_step(now_s, self.step_s) - self.cfg.window_steps

    def _invalidate(self, step: int) -> None:
        """Observations of ``step`` changed: replays past it are stale."""
        for k in [k for k in self._chain if k > step]:
            del self._chain[k]

    def _replay_one(self, cim: CIM, s: int) -> list[Confirmation]:
        """Fold step ``s``'s logged observations into ``cim`` (at step s) and advance it;
        a search area due at step ``s + 1`` takes effect then.

        The one implementation of a step's fold, shared by finalization and the working
        map, so a precomputed replay is bit-identical to finalizing the same log."""
        entries = self._log.get(s)
        found: list[Confirmation] = []
        if entries:
            found = list(cim.observe(self._observations(s, entries, None).canonical()))
        cim.advance()
        due, mask = self._area_due(s + 1)
        if due:
            cim.apply_area(mask)
        return found

    # ------------------------------------------------------------------ search areas
    def schedule_area(self, step: int, mask: NDArray[np.bool_] | None,
                      key: tuple[int, ...] = ()) -> str | None:
        """The search area ``mask`` (None: the whole grid) takes effect when the map reaches
        ``step``; None if scheduled, else why not.

        Areas are ordered by ``key`` (when and by whom each was drawn): one is superseded by
        any with a larger key that takes effect at the same step or earlier, so the areas
        in effect depend on the set of announcements, not on the order they arrived in."""
        step, key = int(step), tuple(key)
        if step <= int(self._final.step):
            return f"step {step} is already finalized (F = {self._final.step})"
        if any(k == key for _s, k, _m in self._areas):
            return None  # the same announcement again
        if any(k > key and s <= step for s, k, _m in self._areas):
            return "superseded by a later area"
        gone = [a for a in self._areas if a[1] < key and a[0] >= step]
        self._areas = [a for a in self._areas if a not in gone]
        self._areas.append((step, key, mask))
        self._areas.sort(key=lambda a: (a[0], a[1]))
        self._invalidate(min([step] + [a[0] for a in gone]) - 1)
        return None

    def pending_area(self, step: int) -> tuple[int, NDArray[np.bool_] | None] | None:
        """The last area that takes effect after ``step``: (its step, mask)."""
        later = [a for a in self._areas if a[0] > step]
        if not later:
            return None
        s, _k, m = later[-1]
        return s, m

    def _area_due(self, step: int) -> tuple[bool, NDArray[np.bool_] | None]:
        due = [a for a in self._areas if a[0] == step]
        return (True, due[-1][2]) if due else (False, None)

    def _replayed(self, step: int) -> CIM:
        """The map at ``cim.step == step`` (logged steps F..step-1 replayed), from the
        chain, extending it as needed. Do not modify the result (copy it)."""
        F = int(self._final.step)
        if step <= F:
            return self._final
        if step in self._chain:
            self.chain_hits += 1
            return self._chain[step][0]
        self.chain_misses += 1
        s = max((k for k in self._chain if k < step), default=F)
        cur = self._final if s == F else self._chain[s][0]
        while s < step:
            nxt = cur.copy()
            found = self._replay_one(nxt, s)
            s += 1
            self._chain[s] = (nxt, found)
            cur = nxt
        return cur

    def prepare(self, step: int) -> None:
        """Precompute the replay up to ``step`` (the agent calls it between decisions, so
        that a decision in ``step`` only folds that step's observations and plans)."""
        self._replayed(int(step))

    def finalize(self, now_s: float) -> list[Checkpoint]:
        """Fold and advance every step whose window has closed; new checkpoints.

        Late looks waiting for a repair are folded (re-finalizing, :meth:`repair_late`)
        just before a checkpoint is due, so the checkpoint's digest includes them."""
        target = self.finalizable_step(now_s)
        cp = self.cfg.checkpoint_steps
        if self.repairer.late_pending and target // cp > int(self._final.step) // cp:
            self.repair_late()
        return self._finalize_to(target)

    def _finalize_to(self, target: int) -> list[Checkpoint]:
        out: list[Checkpoint] = []
        while self._final.step < target:
            s = int(self._final.step)
            pre = self._chain.pop(s + 1, None)
            if pre is not None:
                # the chain's replay of step s from this very map and log (still valid:
                # any change to step s's log would have dropped it)
                self._final, found = pre
            else:
                found = self._replay_one(self._final, s)
            if found:
                self.confirmations.extend(found)
            entries = self._log.pop(s, {})
            if entries:
                self.repairer.archive.put(s, self._observations(s, entries, None).canonical())
            self._done_keys[s] = entries
            self._done_keys.pop(s - self._done_keep, None)
            if self._final.step % self.cfg.checkpoint_steps == 0:
                out.append(self._checkpoint())
        return out

    def _checkpoint(self) -> Checkpoint:
        p = np.array(self._final.p, dtype=np.float64, copy=True)
        p.setflags(write=False)
        cp = Checkpoint(
            step=int(self._final.step), p=p, digest=self._final.digest(), wire_digest=map_digest(p)
        )
        self.checkpoints.append(cp)
        return cp

    def working(self, step: int) -> CIM:
        """The map to plan with at a decision in ``step``, at ``cim.step == step``.

        A copy of the finalized map; logged steps ``F..step-1`` are replayed (observe,
        advance) and then step ``step``'s observations are folded without advancing --
        the same point in the step at which the fast simulation plans
        (:mod:`sitl_sim.fastsim`: observe step k, plan, advance). When ``step < F``
        (a clock far behind) the finalized map itself is copied.
        """
        cim = self._replayed(int(step)).copy()
        if int(step) >= int(self._final.step):
            entries = self._log.get(int(step))
            if entries:
                cim.observe(self._observations(int(step), entries, None).canonical())
        pending = self.pending_area(int(cim.step))
        if pending is not None:
            cim.plan_within(pending[1])  # fly into an area before it takes effect
        return cim

    # ------------------------------------------------------------------ repair
    def repair(self, obs: Observations, now_s: float) -> RepairResult:
        """Take looks of any UAV and any step (a peer's history): open steps are logged as
        :meth:`add` does, finalized ones re-finalize the map if any is new to it."""
        res = RepairResult()
        reason = self.validate(obs, now_s)
        if reason is not None:
            res.rejected = reason
            return res
        if len(obs) == 0:
            return res
        F = int(self._final.step)
        step = np.asarray(obs.step)
        open_ = step >= F
        if open_.any():
            r = self.add(obs.select(open_), now_s)
            res.logged = r.accepted
            res.known += r.duplicates
        old = ~open_
        if old.any():
            lrs = (np.full(len(obs), np.nan) if obs.lr is None
                   else np.asarray(obs.lr, dtype=np.float64))
            extra: dict[StepLookKey, LookVal] = {}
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
        if not self.repairer.late_pending:
            return 0
        return self._refinalize(self.repairer.take_late())[0]

    def _refinalize(self, extra: dict[StepLookKey, LookVal]) -> tuple[int, int]:
        """Re-finalize with ``extra`` looks of finalized steps; returns (new looks, steps
        replayed). Nothing is replayed when every look is already folded as it is.

        The pristine start map is replayed over every finalized step's looks with this
        object's own finalization, back to ``F``; the open steps' log is untouched."""
        plan = self.repairer.plan(extra)
        if plan is None:
            return 0, 0
        F = int(self._final.step)
        self._log = {**plan.looks, **self._log}
        self._final = plan.start
        self._chain = {}
        self._done_keys = {}
        self.confirmations = []
        self.checkpoints.clear()
        start = int(self._final.step)
        if start % self.cfg.checkpoint_steps == 0:
            self._checkpoint()
        self._finalize_to(F)
        return plan.new, F - start
