"""The pure agent core: order-independent merge, late window, duplicates, peers, decisions."""

from __future__ import annotations

import numpy as np
import pytest

from autonomy.agent.config import AgentConfig
from autonomy.agent.core import AgentCore
from autonomy.agent.limits import leg_speed_mps
from autonomy.agent.trigger import cell_centre
from autonomy.core import grid
from autonomy.core.cim import CIM
from autonomy.core.merge import MergedCIM
from autonomy.core.observations import Observations
from autonomy.core.planner import Plan, UavState, plan
from autonomy.errors import AgentError
from protocol.geodesy import AreaFrame
from protocol.messages import AgentState, AgentStatus
from protocol.mission import AreaAgentConfig, decision_step
from protocol.search import SearchConfig

SHAPE = (12, 10)
CELL_M = 1000.0
STEP_S = 25.0
N_UAVS = 3
FRAME = AreaFrame(-35.3632621, 149.1652374, 584.0, CELL_M, SHAPE)


def _cfg(**kw: object) -> AgentConfig:
    return AgentConfig(**kw)  # type: ignore[arg-type]


def _prior(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.001, 0.2, SHAPE)


def _base(search: SearchConfig | None = None, seed: int = 0) -> CIM:
    return CIM(SHAPE, search or SearchConfig(), cell_m=CELL_M, step_s=STEP_S, prior_p=_prior(seed))


def _random_obs(rng: np.random.Generator, steps: int) -> list[Observations]:
    """One single-look batch per (uav, step), with a 10 % detection rate."""
    out = []
    for s in range(steps):
        for u in range(N_UAVS):
            ix, iy = rng.integers(0, SHAPE[0]), rng.integers(0, SHAPE[1])
            out.append(
                Observations(
                    step=np.array([s]),
                    uav=np.array([u]),
                    ix=np.array([ix]),
                    iy=np.array([iy]),
                    detected=np.array([rng.random() < 0.1]),
                )
            )
    return out


def _reference(batches: list[Observations], steps: int) -> CIM:
    """The team map of the fast simulation: observe each step in order, advance."""
    cim = _base()
    allobs = Observations.concat(batches)
    for s in range(steps):
        sel = allobs.step == s
        cim.observe(
            Observations(allobs.step[sel], allobs.uav[sel], allobs.ix[sel], allobs.iy[sel],
                         allobs.detected[sel])
        )
        cim.advance()
    return cim


def _feed(m: MergedCIM, batches: list[Observations], order: np.ndarray, cfg: AgentConfig,
          rng: np.random.Generator) -> None:
    """Deliver ``batches`` in ``order``, each at a random time inside its window."""
    arrivals = []
    for i in order:
        s = int(batches[i].step[0])
        # anywhere from the start of its step to just before its window closes
        t = (s + rng.uniform(0.0, 1.0 + cfg.window_steps - 1e-3)) * STEP_S
        arrivals.append((t, i))
    # the order given, but time must not go backwards: sort by time, ties keep order
    now = 0.0
    for t, i in sorted(arrivals, key=lambda a: a[0]):
        now = max(now, t)
        m.finalize(now)
        res = m.add(batches[i], now)
        assert res.rejected is None and res.late == 0


def test_merge_is_order_independent_and_equals_the_team_map() -> None:
    rng = np.random.default_rng(1)
    steps = 30
    cfg = _cfg(window_steps=2, checkpoint_steps=5, keep_checkpoints=10)
    batches = _random_obs(rng, steps)
    ref = _reference(batches, steps)
    digests = set()
    for trial in range(5):
        m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
        order = rng.permutation(len(batches))
        _feed(m, batches, order, cfg, np.random.default_rng(100 + trial))
        m.finalize((steps + cfg.window_steps) * STEP_S)
        assert m.finalized_step == steps
        digests.add(m.finalized.digest())
        np.testing.assert_array_equal(m.finalized.p, ref.p)
        assert [c.step for c in m.checkpoints] == [0, 5, 10, 15, 20, 25, 30]
        assert m.counters.late == 0 and m.counters.duplicates == 0
    assert digests == {ref.digest()}


def test_checkpoints_equal_across_agents_and_wire_digest() -> None:
    rng = np.random.default_rng(2)
    cfg = _cfg(window_steps=1, checkpoint_steps=4, keep_checkpoints=3)
    batches = _random_obs(rng, 20)
    agents = []
    for trial in range(3):
        m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
        _feed(m, batches, rng.permutation(len(batches)), cfg, np.random.default_rng(trial))
        m.finalize(25 * STEP_S)
        agents.append(m)
    cps = [list(a.checkpoints) for a in agents]
    assert [c.step for c in cps[0]] == [16, 20, 24]
    for other in cps[1:]:
        for a, b in zip(cps[0], other, strict=True):
            assert a.step == b.step and a.digest == b.digest and a.wire_digest == b.wire_digest
            assert np.array_equal(a.p, b.p)


def test_working_map_replays_the_log_to_the_decision_step() -> None:
    rng = np.random.default_rng(3)
    cfg = _cfg(window_steps=3)
    batches = _random_obs(rng, 10)
    m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    now = 9.5 * STEP_S  # in step 9; steps < 6 finalizable
    for b in batches:
        m.add(b, now)
    m.finalize(now)
    assert m.finalized_step == 9 - cfg.window_steps
    w = m.working(9)
    assert w.step == 9
    # reference: all of 0..8 folded and advanced, step 9 observed, not advanced
    ref = _reference([b for b in batches if b.step[0] < 9], 9)
    ref.observe(Observations.concat([b for b in batches if b.step[0] == 9]))
    assert w.digest() == ref.digest()
    # the working map is a copy: the finalized map did not move
    assert m.finalized_step == 9 - cfg.window_steps


def test_precomputed_replays_equal_fresh_ones_bit_for_bit() -> None:
    """``prepare``/``working`` between arrivals (the agent's precomputation) changes
    nothing: the finalized map, the checkpoints and every working map equal those of an
    agent that never precomputes, whatever the order the observations arrive in."""
    rng = np.random.default_rng(7)
    steps = 24
    cfg = _cfg(window_steps=3, checkpoint_steps=4, keep_checkpoints=10)
    batches = _random_obs(rng, steps)
    ref = _reference(batches, steps)
    for trial in range(4):
        lazy = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
        eager = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
        order = rng.permutation(len(batches))
        t_rng = np.random.default_rng(200 + trial)
        arrivals = sorted(
            ((int(batches[i].step[0]) + t_rng.uniform(0.0, cfg.window_steps)) * STEP_S, i)
            for i in order)
        for t, i in arrivals:
            g = decision_step(t, STEP_S)
            for m in (lazy, eager):
                m.finalize(t)
                assert m.add(batches[i], t).late == 0
            eager.prepare(g + 1)  # ahead of the clock, then invalidated by arrivals
            assert eager.working(g).digest() == lazy.working(g).digest()
            eager.prepare(g)
        for m in (lazy, eager):
            m.finalize((steps + cfg.window_steps) * STEP_S)
        assert eager.chain_hits > 0
        assert eager.finalized.digest() == lazy.finalized.digest() == ref.digest()
        assert [c.digest for c in eager.checkpoints] == [c.digest for c in lazy.checkpoints]


def test_late_observations_are_counted_and_folded_at_the_next_checkpoint() -> None:
    cfg = _cfg(window_steps=1)
    m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    m.finalize(5 * STEP_S)  # steps 0..3 finalized
    assert m.finalized_step == 4
    before = m.finalized.digest()
    late = Observations(np.array([2]), np.array([1]), np.array([3]), np.array([3]),
                        np.array([True]))
    res = m.add(late, 5 * STEP_S)
    assert res.late == 1 and res.accepted == 0
    assert m.counters.late == 1
    assert list(m.late_log) == [(2, 1, 3, 3, True)]
    m.finalize(9 * STEP_S)
    ref = _reference([], 8)
    assert m.finalized.digest() == ref.digest() != before  # not yet: no checkpoint crossed
    assert m.repairer.late_pending == 1
    m.finalize(13 * STEP_S)  # F crosses the checkpoint at 10: the late look is re-finalized
    assert m.finalized_step == 12 and m.repairer.late_pending == 0 and m.repairer.repairs == 1
    assert m.finalized.digest() == _reference([late], 12).digest()
    assert m.checkpoints[-1].digest == _reference([late], 10).digest()


def test_window_edge_exactly() -> None:
    cfg = _cfg(window_steps=2)
    m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    ob = Observations(np.array([0]), np.array([0]), np.array([1]), np.array([1]),
                      np.array([False]))
    # step 0 closes at (0 + 1 + 2) * step_s
    m.finalize(3 * STEP_S - 1e-3)
    assert m.finalized_step == 0
    assert m.add(ob, 3 * STEP_S - 1e-3).accepted == 1
    m.finalize(3 * STEP_S)
    assert m.finalized_step == 1


def test_duplicates_dropped_even_after_finalization_and_conflicts_union() -> None:
    rng = np.random.default_rng(4)
    cfg = _cfg(window_steps=1)
    batches = _random_obs(rng, 8)
    a = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    b = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    for s in range(8):
        now = (s + 0.5) * STEP_S
        for m in (a, b):
            m.finalize(now)
        for x in batches:
            if x.step[0] == s:
                a.add(x, now)
                b.add(x, now)
                b.add(x, now)  # re-sent at once
        # b also re-sends the previous step (already finalized by now for s >= 2)
        for x in batches:
            if x.step[0] == s - 1:
                r = b.add(x, now)
                assert r.late == 0 and r.duplicates == 1
    for m in (a, b):
        m.finalize(10 * STEP_S)
    assert a.finalized.digest() == b.finalized.digest()
    assert b.counters.duplicates == 2 * len(batches) - N_UAVS  # the last step is re-sent once
    # conflicting copies: the union (detected) wins whatever the order
    c1 = Observations(np.array([9]), np.array([2]), np.array([4]), np.array([4]),
                      np.array([False]))
    c2 = Observations(np.array([9]), np.array([2]), np.array([4]), np.array([4]),
                      np.array([True]))
    x = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    y = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    x.add(c1, 9 * STEP_S)
    x.add(c2, 9 * STEP_S)
    y.add(c2, 9 * STEP_S)
    y.add(c1, 9 * STEP_S)
    x.finalize(12 * STEP_S)
    y.finalize(12 * STEP_S)
    assert x.counters.conflicts == y.counters.conflicts == 1
    assert x.finalized.digest() == y.finalized.digest()


@pytest.mark.parametrize(
    ("obs", "sender", "reason"),
    [
        ((3, 5, 1, 1), None, "uav"),  # unknown UAV id
        ((3, 1, 1, 1), 2, "foreign_uav"),  # a peer publishing another's observations
        ((-1, 1, 1, 1), None, "step_negative"),
        ((9, 1, 1, 1), None, "step_future"),  # clock in step 3, future_steps 2
        ((3, 1, SHAPE[0], 1), None, "cell"),
        ((3, 1, 1, -1), None, "cell"),
    ],
)
def test_invalid_batches_are_rejected_whole(obs: tuple, sender: int | None, reason: str) -> None:
    m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=_cfg(future_steps=2))
    s, u, ix, iy = obs
    good = (3, sender if sender is not None else 1, 2, 2)
    batch = Observations(
        np.array([good[0], s]), np.array([good[1], u]), np.array([good[2], ix]),
        np.array([good[3], iy]), np.array([False, True]),
    )
    res = m.add(batch, 3.5 * STEP_S, sender=sender)
    assert res.rejected == reason and res.accepted == 0
    assert m.counters.rejected[reason] == 1
    assert not m.has(3, good[1], 2, 2)  # the valid half was not logged either
    m.finalize(10 * STEP_S)
    assert m.finalized.digest() == _reference([], 8).digest()


# ---------------------------------------------------------------------- the agent core


def _core(uav: int = 0, avoid_offset_m: float = 120.0, **kw: object) -> AgentCore:
    cfg = _cfg(**kw)
    start = UavState(uav * 4 + 1, 0, 0)
    return AgentCore(uav, N_UAVS, _base(), SearchConfig(), cfg, frame=FRAME, step_s=STEP_S,
                     start=start, swarm=AreaAgentConfig(avoid_offset_m=avoid_offset_m))


def _look(uav: int, step: int, cell: tuple[int, int], det: bool = False) -> Observations:
    return Observations(np.array([step]), np.array([uav]), np.array([cell[0]]),
                        np.array([cell[1]]), np.array([det]))


def test_decisions_never_violate_kinematics_and_stay_in_area() -> None:
    core = _core(0)
    v = grid.viable_states(SHAPE)
    t = 0.0
    prev = core.target
    for _k in range(60):
        t += STEP_S
        core.on_own_observations(_look(0, decision_step(t, STEP_S), (prev.ix, prev.iy)), t)
        d = core.decide(t)
        assert d.state == prev
        legal = []
        for mv in grid.legal_moves(prev.ix, prev.iy, prev.heading, SHAPE):
            x, y, h = grid.step(prev.ix, prev.iy, prev.heading, mv)
            legal.append((int(x), int(y), int(h)))
        assert (d.target.ix, d.target.iy, d.target.heading) in legal
        assert v[d.target.ix, d.target.iy, d.target.heading]
        prev = d.target
    assert core.decisions == 60


def test_prepare_replays_the_next_step_once_every_alive_uav_reported() -> None:
    """Between decisions the core replays step g into the map of g + 1 once this UAV and
    every alive peer logged g, so the decision in g + 1 finds it done; the decisions are
    the same as a core that never precomputes."""
    eager, lazy = _core(0), _core(0)
    for c in (eager, lazy):
        c.on_peer_alive(1, True)
        c.on_peer_alive(2, True)
    rng = np.random.default_rng(5)
    for k in range(1, 12):
        t = k * STEP_S + 1.0
        looks = [_look(u, k, (int(rng.integers(SHAPE[0])), int(rng.integers(SHAPE[1]))))
                 for u in range(N_UAVS)]
        for c in (eager, lazy):
            c.on_own_observations(looks[0], t)
            c.on_peer_observations(1, looks[1], t)
        eager.prepare(t + 2.0)  # peer 2 of step k is missing: no replay of k yet
        assert k + 1 not in eager.merge._chain
        for c in (eager, lazy):
            c.on_peer_observations(2, looks[2], t + 3.0)
        eager.prepare(t + 4.0)
        assert k + 1 in eager.merge._chain
        misses = eager.merge.chain_misses
        da, db = eager.decide((k + 1) * STEP_S + 1.0), lazy.decide((k + 1) * STEP_S + 1.0)
        assert eager.merge.chain_misses == misses  # the decision only folded its own step
        assert da.target == db.target and np.array_equal(da.plan.cells, db.plan.cells)
    assert eager.merge.finalized.digest() == lazy.merge.finalized.digest()


def test_bad_construction_raises_agent_error() -> None:
    with pytest.raises(AgentError):
        AgentCore(5, N_UAVS, _base(), SearchConfig(), _cfg(), frame=FRAME, step_s=STEP_S,
                  start=UavState(0, 0, 0))
    with pytest.raises(AgentError):  # bottom-left corner heading south-west: not viable
        AgentCore(0, N_UAVS, _base(), SearchConfig(), _cfg(), frame=FRAME, step_s=STEP_S,
                  start=UavState(0, 0, 5))


def _peer_plan(core: AgentCore, uav: int, step: int, state: UavState) -> Plan:
    return plan(core.merge.working(step), uav, state, {}, core.search_cfg)


def test_plan_uses_peers_plans_and_drops_lost_or_stale_peers() -> None:
    search = SearchConfig()
    core = _core(0, peer_plan_max_age_steps=2)
    t = 4.2 * STEP_S
    g = decision_step(t, STEP_S)
    me = UavState(5, 4, 0)
    core.target = me
    peer_state = UavState(5, 3, 0)  # right behind me, same heading
    pp = _peer_plan(core, 1, g, peer_state)
    assert core.on_peer_plan(pp, t) is None
    # not alive yet -> not used
    assert core.usable_peers(g) == {}
    core.on_peer_alive(1, True)
    assert set(core.usable_peers(g)) == {1}
    d = core.decide(t)
    assert d.peers_used == (1,)
    # exactly what the planner returns given that peer's plan
    want = plan(core.merge.working(g), 0, me, core.usable_peers(g), search)
    assert np.array_equal(np.asarray(d.plan.moves), np.asarray(want.moves))
    # stale: three steps later the plan no longer counts
    assert core.usable_peers(g + 3) == {}
    assert set(core.usable_peers(g + 2)) == {1}
    # lost: the liveliness token goes -> dropped at once
    core.on_peer_alive(1, False)
    assert core.usable_peers(g) == {} and 1 not in core.peer_plans
    # a new one joins
    core.on_peer_alive(2, True)
    assert core.on_peer_plan(_peer_plan(core, 2, g, UavState(8, 3, 0)), t) is None
    assert set(core.usable_peers(g)) == {2}


def test_peer_plans_change_decisions_somewhere() -> None:
    """Over random maps, a peer heading for the same cells changes some decisions."""
    changed = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        core = AgentCore(0, N_UAVS, _base(seed=seed), SearchConfig(), _cfg(), frame=FRAME,
                         step_s=STEP_S, start=UavState(5, 4, 0))
        t = 0.5 * STEP_S
        alone = plan(core.merge.working(0), 0, UavState(5, 4, 0), {}, core.search_cfg)
        # a peer that flies exactly my best plan one cell ahead of me
        ph = int(rng.integers(0, 3)) - 1
        peer = _peer_plan(core, 1, 0, UavState(5, 5, (0 + ph) % 8))
        core.on_peer_alive(1, True)
        core.on_peer_plan(peer, t)
        d = core.decide(t)
        if not np.array_equal(np.asarray(d.plan.moves), np.asarray(alone.moves)):
            changed += 1
    assert changed > 0


def test_peer_messages_validated() -> None:
    core = _core(0)
    t = 2.5 * STEP_S
    assert core.on_peer_observations(0, _look(0, 2, (1, 1)), t).rejected == "uav"  # myself
    assert core.on_peer_observations(1, _look(2, 2, (1, 1)), t).rejected == "foreign_uav"
    assert core.on_peer_observations(1, _look(1, 2, (1, 1)), t).accepted == 1
    assert core.on_own_observations(_look(1, 2, (1, 2)), t).rejected == "foreign_uav"
    good = _peer_plan(core, 1, 2, UavState(5, 3, 0))
    assert core.on_peer_plan(good, t) is None
    old = _peer_plan(core, 1, 1, UavState(5, 3, 0))
    core.on_peer_plan(old, t)
    assert core.peer_plans[1].step == 2  # an older plan never replaces a newer one
    future = _peer_plan(core, 1, 9, UavState(5, 3, 0))
    assert core.on_peer_plan(future, t) == "step"


def test_stated_likelihood_ratios_merge_order_independently() -> None:
    """Looks with their own likelihood ratio: a re-sent copy is a duplicate (NaN too), two
    copies that differ resolve to the same value whatever their order."""
    cfg = _cfg(window_steps=1)

    def look(uav: int, det: bool, lr: float) -> Observations:
        return Observations(np.array([2]), np.array([uav]), np.array([3]), np.array([4]),
                            np.array([det]), lr=np.array([lr]))

    results = []
    for order in ((0, 1, 2), (2, 1, 0), (1, 0, 2)):
        m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
        batches = [look(1, True, 30.0), look(1, True, 80.0), look(1, False, float("nan"))]
        for i in order:
            m.add(batches[i], 2.5 * STEP_S)
        assert m.add(look(1, True, 80.0), 2.5 * STEP_S).duplicates == 1
        m.finalize(10 * STEP_S)
        results.append(m.finalized.digest())
    assert len(set(results)) == 1
    m = MergedCIM(_base(), step_s=STEP_S, n_uavs=N_UAVS, cfg=cfg)
    m.add(look(2, False, float("nan")), 2.5 * STEP_S)
    assert m.add(look(2, False, float("nan")), 2.5 * STEP_S).duplicates == 1


# ---------------------------------------------------------------------- the command


def test_a_decision_commands_the_guided_point_speed_and_reasks() -> None:
    core = _core(0, pace_speed_max_mps=50.0)
    t = 2.5 * STEP_S
    latlon, speed = core.first_leg()
    assert latlon == cell_centre(FRAME, core.target) and speed == CELL_M / STEP_S
    cmd = core.decide(t)
    assert cmd.latlon == cell_centre(FRAME, cmd.target)
    assert cmd.leg_speed_mps == leg_speed_mps(cmd.state, cmd.target, CELL_M, STEP_S, 50.0)
    assert cmd.ask_readings is None and cmd.near_peers == () and cmd.alt_offset_m == 0.0
    again = core.decide(t + STEP_S, reading_missed=True)  # no own reading of the cell came
    assert again.step == 3 and again.ask_readings == (2, 4)
    assert again.state == cmd.target


def test_a_decision_near_a_lower_id_peers_legs_climbs() -> None:
    core = _core(1)
    t = 4.2 * STEP_S
    g = decision_step(t, STEP_S)
    core.target = UavState(5, 4, 0)
    core.on_peer_alive(0, True)
    assert core.on_peer_plan(_peer_plan(core, 0, g, UavState(5, 5, 0)), t) is None
    cmd = core.decide(t)
    assert cmd.near_peers == (0,) and cmd.alt_offset_m == core.swarm.avoid_offset_m
    core.on_peer_alive(0, False)  # gone: the next legs are clear again
    assert core.decide(t + STEP_S).alt_offset_m == 0.0
    off = _core(1, avoid_offset_m=0.0)  # the layer off: never near, never higher
    off.target = UavState(5, 4, 0)
    off.on_peer_alive(0, True)
    off.on_peer_plan(_peer_plan(off, 0, g, UavState(5, 5, 0)), t)
    assert off.decide(t).near_peers == () and off.on_position(t, 0.0, 0.0, 120.0) is None


def test_the_reactive_layer_climbs_for_a_lower_id_peer_head_on() -> None:
    core = _core(1)
    me = UavState(5, 4, 0)
    core.target = UavState(5, 8, 0)  # flying north
    lat, lon = cell_centre(FRAME, me)
    peer_at = cell_centre(FRAME, UavState(5, 6, 4))
    st = AgentState(uav=0, step=4, sim_time_us=100_000_000, lat_e7=round(peer_at[0] * 1e7),
                    lon_e7=round(peer_at[1] * 1e7), alt_m=FRAME.alt0_m + 120.0, cell=(5, 2),
                    heading=4, status=AgentStatus.SEARCHING, armed=True, guided=True,
                    flight_mode=15)
    core.on_peer_state(st)  # coming south, straight at us, at our height
    assert core.on_position(100.0, lat, lon, 120.0) == core.swarm.avoid_offset_m
    assert core.altitude.alerts == 1
    assert core.on_position(100.5, lat, lon, 120.0) is None  # checked once a second
    cmd = core.decide(4.2 * STEP_S)  # a decision keeps the reactive climb
    assert cmd.near_peers == () and cmd.alt_offset_m == core.swarm.avoid_offset_m


def test_rejoin_starts_from_the_vehicle_and_shares_the_recent_window() -> None:
    core = _core(0, window_steps=1)
    lat, lon, _ = FRAME.ned_to_latlon(4500.0, 6500.0, 0.0)  # cell (6, 4)
    assert core.rejoin(float(lat), float(lon), 92.0) == UavState(6, 4, 2) == core.target
    for s in range(5):
        core.on_own_observations(_look(0, s, (s, 1)), s * STEP_S + 1.0)
    assert sorted(core.own_to_share(4).step.tolist()) == [2, 3, 4]


def test_own_looks_are_re_sent_for_resend_steps_within_the_window() -> None:
    core = _core(0, window_steps=6, resend_steps=2)  # a wide window re-sends no more
    core.rejoin(*(float(x) for x in FRAME.ned_to_latlon(4500.0, 6500.0, 0.0)[:2]), 92.0)
    for s in range(8):
        core.on_own_observations(_look(0, s, (s, 1)), s * STEP_S + 1.0)
    assert sorted(core.own_to_share(7).step.tolist()) == [5, 6, 7]


def test_the_frame_must_be_the_maps() -> None:
    with pytest.raises(AgentError, match="frame"):
        AgentCore(0, N_UAVS, _base(), SearchConfig(), _cfg(), step_s=STEP_S,
                  frame=AreaFrame(-35.0, 149.0, 584.0, CELL_M, (10, 10)),
                  start=UavState(1, 0, 0))
