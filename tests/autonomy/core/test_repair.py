"""Repair of a finalized map: history, re-finalization, a restart from the peers' history."""

from __future__ import annotations

import numpy as np

from autonomy.agent.config import AgentConfig
from autonomy.core import grid
from autonomy.core.cim import CIM
from autonomy.core.merge import MergedCIM
from autonomy.core.observations import Observations
from autonomy.core.repair import MapRepair
from protocol.search import SearchConfig

SHAPE = (12, 10)
STEP_S = 25.0
N_UAVS = 3
CFG = AgentConfig(window_steps=1, checkpoint_steps=5)


def _merge() -> MergedCIM:
    prior = np.random.default_rng(0).uniform(0.001, 0.2, SHAPE)
    return MergedCIM(CIM(SHAPE, SearchConfig(), cell_m=1000.0, step_s=STEP_S, prior_p=prior),
                     step_s=STEP_S, n_uavs=N_UAVS, cfg=CFG)


def _looks(steps: int, seed: int = 1) -> list[Observations]:
    rng = np.random.default_rng(seed)
    return [Observations(np.array([s, s]), np.array([u, u]), rng.integers(0, 12, 2),
                         rng.integers(0, 10, 2), rng.random(2) < 0.2)
            for s in range(steps) for u in range(N_UAVS)]


def _run(m: MergedCIM, looks: list[Observations], steps: int,
         drop: frozenset[tuple[int, int]] = frozenset()) -> None:
    for s in range(steps):
        for o in looks:
            if int(o.step[0]) == s and (s, int(o.uav[0])) not in drop:
                m.add(o, s * STEP_S)
        m.finalize((s + 0.5) * STEP_S)


def test_history_of_the_peer_repairs_a_missed_partition_bit_for_bit() -> None:
    steps = 40
    looks = _looks(steps)
    full, cut = _merge(), _merge()
    _run(full, looks, steps)
    _run(cut, looks, steps, frozenset((s, 2) for s in range(10, 20)))  # UAV 2 cut off
    assert full.finalized_step == cut.finalized_step == 38
    assert full.finalized.digest() != cut.finalized.digest()
    assert len(full.repairer.archive) == 2 * N_UAVS * 38
    res = cut.repair(full.history(range(0, 100)), steps * STEP_S)
    assert res.rejected is None and res.folded == 20 and res.rebuilt_steps == 38
    assert cut.finalized.digest() == full.finalized.digest()
    assert [c.digest for c in cut.checkpoints] == [c.digest for c in full.checkpoints]
    # the same history again changes nothing and replays nothing
    again = cut.repair(full.history(range(0, 100)), steps * STEP_S)
    assert again.folded == 0 and again.rebuilt_steps == 0 and cut.repairer.repairs == 1


def test_a_fresh_merge_joins_with_the_history_and_agrees() -> None:
    steps = 30
    looks = _looks(steps, seed=2)
    old = _merge()
    _run(old, looks, steps)
    new = _merge()
    res = new.repair(old.history(range(0, 1000)), steps * STEP_S)
    assert res.logged == 2 * N_UAVS * steps and res.folded == 0  # all open steps at F = 0
    new.finalize((steps - 0.5) * STEP_S)
    assert new.finalized_step == old.finalized_step
    assert new.finalized.digest() == old.finalized.digest()


def test_a_bad_history_is_refused_whole_and_changes_nothing() -> None:
    m = _merge()
    _run(m, _looks(12), 12)
    before = m.finalized.digest()
    bad = Observations(np.array([3, 4]), np.array([0, 7]), np.array([1, 1]), np.array([1, 1]),
                       np.array([True, True]))  # UAV 7 does not exist
    res = m.repair(bad, 12 * STEP_S)
    assert res.rejected == "uav" and m.finalized.digest() == before and m.repairer.repairs == 0


def test_the_repairer_plans_only_new_looks_and_unites_late_copies() -> None:
    m = _merge()
    _run(m, _looks(12), 12)
    rep = m.repairer
    s = rep.archive.steps[0]
    key, val = next(iter(rep.archive.keys(s).items()))
    assert rep.plan({(s, *key): val}) is None and rep.repairs == 0  # folded as it is
    free = next((u, x, y) for u in range(N_UAVS) for x in range(12) for y in range(10)
                if (u, x, y) not in rep.archive.keys(s))
    rep.note_late(s, free, (False, float("nan")))
    rep.note_late(s, free, (True, float("nan")))  # a detection wins, whatever the order
    assert rep.late_pending == 1
    late = rep.take_late()
    assert rep.late_pending == 0 and late[(s, *free)][0] is True
    n_steps = len(rep.archive.steps)
    plan = rep.plan(late)
    assert plan is not None and plan.new == 1 and plan.start.step == 0
    assert len(plan.looks) == n_steps and free in plan.looks[s]
    assert len(rep.archive) == 0 and rep.repairs == 1 and rep.repaired_looks == 1
    # at most late_max late looks wait; the others are counted
    small = MapRepair(m.finalized, late_max=1)
    small.note_late(1, (0, 1, 1), (True, float("nan")))
    small.note_late(1, (0, 2, 1), (True, float("nan")))
    assert small.late_pending == 1 and small.late_dropped == 1


def test_nearest_viable_state() -> None:
    ok = grid.viable_states((8, 8))
    assert grid.nearest_viable(4, 4, 2, (8, 8)) == (4, 4, 2)  # interior: itself
    x, y, h = grid.nearest_viable(0, 0, 6, (8, 8))  # a corner heading out of the grid
    assert ok[x, y, h] and max(abs(x), abs(y)) <= 1
    x, y, h = grid.nearest_viable(-5, 20, 0, (8, 8))  # outside: clipped in first
    assert ok[x, y, h] and max(abs(x - 0), abs(y - 7)) <= 1
