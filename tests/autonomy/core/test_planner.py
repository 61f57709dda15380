"""DMPC planner (§4.3): vectorised search == plain enumeration, kinematics, peers, beam."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autonomy.core import grid
from autonomy.core.cim import CIM
from autonomy.core.costs import cell_gain_maps, competition_force, competition_penalty
from autonomy.core.planner import MOVE_ORDER, Plan, UavState, _tables, plan, warm_up
from autonomy.core.separation import SEPARATION_PENALTY, segment_distance
from autonomy.errors import PlanningError
from protocol.search import SearchConfig

CFG = SearchConfig()


def random_cim(rng: np.random.Generator, shape, cfg=CFG, step: int = 0) -> CIM:
    cim = CIM(shape, cfg, cell_m=1000.0, step_s=25.0, step=step)
    cim.p = rng.uniform(1e-4, 0.9, shape) ** 2
    cim.s_a = rng.uniform(0, 1, shape)
    cim.s_r = rng.uniform(0, 1, shape) * (rng.random(shape) < 0.4)
    return cim


def random_state(rng: np.random.Generator, shape) -> UavState:
    v = np.argwhere(grid.viable_states(shape))
    ix, iy, h = v[rng.integers(len(v))]
    return UavState(int(ix), int(iy), int(h))


def random_walk_plan(rng, uav: int, step: int, start: UavState, n: int, shape) -> Plan:
    x, y, h = start.ix, start.iy, start.heading
    mv, cells, heads = [], [], []
    for _ in range(n):
        m = int(rng.choice(grid.legal_moves(x, y, h, shape)))
        x2, y2, h2 = grid.step(x, y, h, m)
        x, y, h = int(x2), int(y2), int(h2)
        mv.append(m)
        cells.append((x, y))
        heads.append(h)
    return Plan(uav, step, start, np.array(mv, dtype=np.int64),
                np.array(cells, dtype=np.int64).reshape(-1, 2), np.array(heads, dtype=np.int64))


def footprint(x: int, y: int, r: int, shape) -> list[tuple[int, int]]:
    return [(x + dx, y + dy) for dx in range(-r, r + 1) for dy in range(-r, r + 1)
            if 0 <= x + dx < shape[0] and 0 <= y + dy < shape[1]]


def reference_plan(cim: CIM, uav: int, s: UavState, peers: dict[int, Plan],
                   cfg: SearchConfig, n_h: int) -> tuple[tuple[int, ...], float]:
    """Plain enumeration of all 3^N sequences with itertools, one at a time."""
    shape = cim.shape
    r = cfg.footprint_radius_cells
    info, coop, rep = cell_gain_maps(cim.p, cim.s_a, cim.s_r, cfg)
    claimed_c: set[tuple[int, int]] = set()
    claimed_s: set[tuple[int, int]] = set()
    pxy, ph, sides = [], [], []
    for k in sorted(peers):
        if k == uav:
            continue
        pp = peers[k]
        for t in range(cim.step + 1, cim.step + n_h + 1):
            if t - pp.step <= len(pp):
                q = pp.state_at(t)
                claimed_c.add((q.ix, q.iy))
                claimed_s.update(footprint(q.ix, q.iy, r, shape))
        sides.append(1.0 if uav < pp.uav else -1.0)
        sts = [pp.state_at(cim.step + n) for n in range(n_h)]
        pxy.append([(q.ix * cim.cell_m, q.iy * cim.cell_m) for q in sts])
        ph.append([q.heading for q in sts])
    pxy_a = np.array(pxy, dtype=float).reshape(len(pxy), n_h, 2)
    ph_a = np.array(ph, dtype=np.int64).reshape(len(ph), n_h)
    w_comp = cfg.lambda_apf
    # peers' planned cells at steps k-1 .. k+N, for the separation term
    clear = (cfg.min_separation_m + cfg.separation_margin_m) / cim.cell_m
    legs = [[(q.ix, q.iy) for q in (peers[k].state_at(cim.step + m)
                                     for m in range(-1, n_h + 1))]
            for k in sorted(peers) if k != uav]
    best, best_v = None, -np.inf
    for seq in itertools.product(MOVE_ORDER, repeat=n_h):
        x, y, h = s.ix, s.iy, s.heading
        seen = set(footprint(x, y, r, shape))
        centres = {(x, y)}
        total, ok = 0.0, True
        for n, m in enumerate(seq):
            if m not in grid.legal_moves(x, y, h, shape):
                ok = False
                break
            if len(pxy):
                f = competition_force(np.array([x, y], float) * cim.cell_m, np.array(h),
                                      pxy_a[:, n], ph_a[:, n], cfg, np.array(sides))
            else:
                f = np.zeros(2)
            x2, y2, h2 = (int(a) for a in grid.step(x, y, h, m))
            v = 0.0
            for q in legs:
                for j in (n - 1, n, n + 1):
                    j = min(max(j + 1, 0), n_h)  # peer leg q[j] -> q[j + 1]
                    d = segment_distance(np.array([x, y], float), np.array([x2, y2], float),
                                         np.array(q[j], float), np.array(q[j + 1], float))
                    if d < clear:
                        v -= SEPARATION_PENALTY
            for c in footprint(x2, y2, r, shape):
                if c not in seen and c not in claimed_s:
                    v += info[c]
                seen.add(c)
            v += rep[x2, y2] if ((x2, y2) in centres or (x2, y2) in claimed_c) else coop[x2, y2]
            centres.add((x2, y2))
            v += w_comp * float(competition_penalty(f, np.array(h2), cfg))
            total += cfg.discount**n * v
            x, y, h = x2, y2, h2
        if ok and cfg.terminal_weight > 0:
            rel = cim.relative_mass(cfg.terminal_sigma_cells)
            total += cfg.discount**n_h * cfg.terminal_weight * rel[x, y]
        if ok and total > best_v:
            best, best_v = seq, total
    assert best is not None
    return best, best_v


CASES = [
    # (shape, horizon, footprint radius, discount, n_peers)
    ((12, 10), 1, 0, 1.0, 0),
    ((12, 10), 3, 0, 1.0, 2),
    ((12, 10), 5, 0, 1.0, 2),
    ((9, 9), 4, 1, 1.0, 1),
    ((12, 10), 5, 0, 0.8, 1),
    ((6, 6), 5, 0, 1.0, 2),
    ((14, 12), 4, 0, 0.9, 1, 2.0),  # with the terminal value
]


@pytest.mark.parametrize("shape,n_h,radius,discount,n_peers,terminal",
                         [c if len(c) == 6 else (*c, 0.0) for c in CASES])
def test_vectorised_planner_equals_reference_enumeration(shape, n_h, radius, discount,
                                                         n_peers, terminal) -> None:
    cfg = dataclasses.replace(CFG, footprint_radius_cells=radius, discount=discount,
                              apf_range_m=6000.0, terminal_weight=terminal,
                              terminal_sigma_cells=2.0)
    rng = np.random.default_rng(hash((shape, n_h, radius, discount, n_peers)) % 2**32)
    for trial in range(5):
        cim = random_cim(rng, shape, cfg, step=int(rng.integers(0, 50)))
        s = random_state(rng, shape)
        peers = {}
        for k in range(1, n_peers + 1):
            # peers close by, so the competition force and the claims matter
            ps = random_state(rng, shape)
            peers[k] = random_walk_plan(rng, k, cim.step - int(rng.integers(0, 2)), ps,
                                        n_h + 1, shape)
        got = plan(cim, 0, s, peers, cfg, horizon=n_h)
        want, want_v = reference_plan(cim, 0, s, peers, cfg, n_h)
        assert tuple(got.moves.tolist()) == want, (trial, s)
        assert got.value == pytest.approx(want_v, rel=1e-9, abs=1e-9)


def test_beam_with_full_width_equals_exhaustive() -> None:
    rng = np.random.default_rng(5)
    shape = (30, 30)
    full = dataclasses.replace(CFG, exhaustive_max_horizon=8, terminal_weight=1.0)
    beam = dataclasses.replace(full, exhaustive_max_horizon=1, beam_width=3**7)
    for _ in range(4):
        cim = random_cim(rng, shape)
        s = random_state(rng, shape)
        peers = {1: random_walk_plan(rng, 1, 0, random_state(rng, shape), 8, shape)}
        a = plan(cim, 0, s, peers, full, horizon=7)
        b = plan(cim, 0, s, peers, beam, horizon=7)
        assert np.array_equal(a.moves, b.moves)
        assert a.value == pytest.approx(b.value, rel=1e-12)


def check_plan(p: Plan, s: UavState, shape, n_h: int) -> None:
    v = grid.viable_states(shape)
    assert p.moves.shape == (n_h,) and p.cells.shape == (n_h, 2) and p.headings.shape == (n_h,)
    x, y, h = s.ix, s.iy, s.heading
    for m, c, h2 in zip(p.moves.tolist(), p.cells.tolist(), p.headings.tolist(), strict=True):
        assert m in (-1, 0, 1)
        assert h2 == (h + m) % 8  # never more than 45 degrees
        dx, dy = grid.DIRS[h2]
        assert c == [x + dx, y + dy]
        x, y, h = c[0], c[1], h2
        assert 0 <= x < shape[0] and 0 <= y < shape[1]  # never leaves the area
        assert v[x, y, h]


@settings(max_examples=60, deadline=None)
@given(
    nx=st.integers(4, 16),
    ny=st.integers(4, 16),
    seed=st.integers(0, 2**16),
    n_h=st.sampled_from([1, 2, 4, 6, 9]),
    corner=st.booleans(),
)
def test_plans_never_turn_more_than_45_deg_nor_leave_the_area(nx, ny, seed, n_h,
                                                              corner) -> None:
    rng = np.random.default_rng(seed)
    shape = (nx, ny)
    cim = random_cim(rng, shape)
    if corner:  # corners and edges heading along the edge
        v = np.argwhere(grid.viable_states(shape))
        edge = v[(v[:, 0] == 0) | (v[:, 1] == 0) | (v[:, 0] == nx - 1) | (v[:, 1] == ny - 1)]
        ix, iy, h = edge[rng.integers(len(edge))]
        s = UavState(int(ix), int(iy), int(h))
    else:
        s = random_state(rng, shape)
    peers = {1: random_walk_plan(rng, 1, 0, random_state(rng, shape), n_h, shape)}
    p = plan(cim, 0, s, peers, CFG, horizon=n_h)
    check_plan(p, s, shape, n_h)
    # receding horizon: executing the first move keeps the UAV viable forever
    for _ in range(3):
        s = p.shifted().start
        p = plan(cim, 0, s, peers, CFG, horizon=n_h)
        check_plan(p, s, shape, n_h)


def test_long_horizon_beam_is_usable_on_the_paper_grid() -> None:
    rng = np.random.default_rng(2)
    shape = (80, 80)
    cim = random_cim(rng, shape)
    s = UavState(40, 0, 0)
    for n_h in (10, 12):
        p = plan(cim, 0, s, {}, CFG, horizon=n_h)
        check_plan(p, s, shape, n_h)


def test_non_viable_state_is_a_clear_error() -> None:
    cim = random_cim(np.random.default_rng(0), (10, 10))
    with pytest.raises(PlanningError, match="viability"):
        plan(cim, 0, UavState(0, 0, 5), {}, CFG)  # corner heading south-west
    with pytest.raises(PlanningError):
        plan(cim, 0, UavState(10, 0, 0), {}, CFG)
    with pytest.raises(PlanningError):
        plan(cim, 0, UavState(5, 5, 0), {}, CFG, horizon=0)


def test_warm_up_builds_every_heading_table_before_the_first_plan() -> None:
    """An agent warms the planner at start (a table build is ~10x a planning call)."""
    _tables.cache_clear()
    warm_up((30, 30), CFG)
    assert _tables.cache_info().currsize == 8
    plan(uniform_cim((30, 30)), 0, UavState(15, 15, 3), {}, CFG)
    assert _tables.cache_info().misses == 8  # the plan found its table built
    with pytest.raises(PlanningError, match="horizon"):
        warm_up((30, 30), CFG, horizon=0)


def uniform_cim(shape=(20, 20), cfg=CFG) -> CIM:
    return CIM(shape, cfg, cell_m=1000.0, step_s=25.0, prior_p=np.full(shape, 1e-3))


def test_greedy_horizon_one_takes_the_best_next_cell() -> None:
    cim = uniform_cim()
    cim.p[9, 6] = 0.3  # north-west of (10, 5)
    p = plan(cim, 0, UavState(10, 5, 0), {}, CFG, horizon=1)
    assert p.moves.tolist() == [-1] and p.cells.tolist() == [[9, 6]]
    # uniform map: straight is the tie-break
    p = plan(uniform_cim(), 0, UavState(10, 5, 0), {}, CFG, horizon=1)
    assert p.moves.tolist() == [0]


def test_peer_claimed_cells_are_not_double_counted() -> None:
    cim = uniform_cim()
    cim.p[10, 8] = 0.5  # straight ahead, 3 steps
    cim.p[8, 8] = 0.4  # reachable by left, straight, right
    s = UavState(10, 5, 0)
    alone = plan(cim, 0, s, {}, CFG, horizon=3)
    assert [10, 8] in alone.cells.tolist()
    peer = Plan(1, 0, UavState(10, 9, 4), np.array([0]), np.array([[10, 8]]), np.array([4]))
    shared = plan(cim, 0, s, {1: peer}, CFG, horizon=3)
    assert [10, 8] not in shared.cells.tolist()
    assert [8, 8] in shared.cells.tolist()
    # the UAV's own old plan in `peers` is ignored
    own = Plan(0, 0, s, np.array([0]), np.array([[10, 8]]), np.array([0]))
    assert np.array_equal(plan(cim, 0, s, {0: own}, CFG, horizon=3).moves, alone.moves)


def test_competition_force_turns_a_uav_away_from_a_peer_ahead() -> None:
    cfg = dataclasses.replace(CFG, lambda_entropy=0.0, lambda_target=0.0, alpha_coop=0.0)
    cim = uniform_cim(cfg=cfg)
    s = UavState(10, 5, 0)
    ahead_same = Plan(1, 0, UavState(10, 7, 0), np.array([0]), np.array([[10, 8]]),
                      np.array([0]))
    p = plan(cim, 0, s, {1: ahead_same}, cfg, horizon=1)
    assert p.moves.tolist() != [0]
    # condition 2 fails (peer flies east): no force, straight
    ahead_east = Plan(1, 0, UavState(10, 7, 2), np.array([0]), np.array([[11, 7]]),
                      np.array([2]))
    assert plan(cim, 0, s, {1: ahead_east}, cfg, horizon=1).moves.tolist() == [0]
    # condition 1 fails (peer behind): straight
    behind = Plan(1, 0, UavState(10, 3, 0), np.array([0]), np.array([[10, 4]]), np.array([0]))
    assert plan(cim, 0, s, {1: behind}, cfg, horizon=1).moves.tolist() == [0]


def test_plan_shift_and_state_at() -> None:
    p = Plan(3, 10, UavState(5, 5, 0), np.array([0, 1, 0]),
             np.array([[5, 6], [6, 7], [7, 8]]), np.array([0, 1, 1]))
    q = p.shifted()
    assert q.step == 11 and q.start == UavState(5, 6, 0) and len(q) == 2
    assert q.cells.tolist() == [[6, 7], [7, 8]]
    assert p.state_at(9) == p.start and p.state_at(10) == p.start
    assert p.state_at(12) == UavState(6, 7, 1)
    assert p.state_at(50) == UavState(7, 8, 1)  # holds the last planned state
    assert q.state_at(12) == p.state_at(12)
    with pytest.raises(PlanningError):
        q.shifted().shifted().shifted()


def test_two_uavs_in_the_same_state_separate() -> None:
    # Same map, same state, each other's plans: without an id tie-break both would
    # choose the same moves forever.
    cim = uniform_cim()
    s = UavState(10, 5, 0)
    p0 = plan(cim, 0, s, {}, CFG, horizon=4)
    p1 = plan(cim, 1, s, {}, CFG, horizon=4)
    a = plan(cim, 0, s, {1: p1}, CFG, horizon=4)
    b = plan(cim, 1, s, {0: p0}, CFG, horizon=4)
    assert a.cells[0].tolist() != b.cells[0].tolist()


def test_terminal_value_pulls_towards_mass_beyond_the_horizon() -> None:
    cim = uniform_cim((40, 40))
    cim.p[5:9, 20:24] = 0.05  # west, far beyond a 3-step horizon
    s = UavState(20, 20, 0)
    assert plan(cim, 0, s, {}, CFG, horizon=3).moves[0] == 0  # paper's index: no pull
    cfg = dataclasses.replace(CFG, terminal_weight=2.0, terminal_sigma_cells=8.0)
    assert plan(cim, 0, s, {}, cfg, horizon=3).moves[0] == -1  # turns west
    rel = cim.relative_mass(8.0)
    assert rel.mean() == pytest.approx(1.0, rel=1e-6) and rel[6, 21] > rel[30, 21]


def test_plans_keep_clear_of_a_peer_crossing_ahead() -> None:
    """A peer's plan crosses straight ahead of the UAV at the same steps: every plan through
    its legs (within one step, min_separation_m + separation_margin_m) loses to one that
    keeps clear, even against a strong target on the crossing."""
    cim = uniform_cim()
    s = UavState(10, 5, 0)  # heading north
    cim.p[10, 8] = 0.5  # just past the crossing, three steps ahead
    alone = plan(cim, 0, s, {}, CFG, horizon=3)
    assert [10, 8] in alone.cells.tolist()
    # the peer flies west along y = 7 through x = 10 at steps 1-2
    peer = Plan(1, 0, UavState(12, 7, 6), np.array([0, 0, 0, 0]),
                np.array([[11, 7], [10, 7], [9, 7], [8, 7]]), np.array([6, 6, 6, 6]))
    p = plan(cim, 0, s, {1: peer}, CFG, horizon=3)
    assert [10, 8] not in p.cells.tolist() and [10, 7] not in p.cells.tolist()
    assert p.value > -SEPARATION_PENALTY / 2  # a plan without conflicts existed
    # no separation asked: the target wins again, through the peer's path
    free = dataclasses.replace(CFG, min_separation_m=0.0, separation_margin_m=0.0)
    assert [10, 8] in plan(cim, 0, s, {1: peer}, free, horizon=3).cells.tolist()


def test_segment_distance_by_hand() -> None:
    a = np.array
    # an X crossing: 0; parallel one apart: 1; end to end along a line: the gap
    assert segment_distance(a([0., 0.]), a([1., 1.]), a([1., 0.]), a([0., 1.])) == 0.0
    assert segment_distance(a([0., 0.]), a([1., 0.]), a([0., 1.]), a([1., 1.])) == 1.0
    assert segment_distance(a([0., 0.]), a([1., 0.]), a([3., 0.]), a([4., 0.])) == 2.0
    # a point (a peer holding its cell) beside a leg: the perpendicular distance
    assert segment_distance(a([0., 0.]), a([2., 0.]), a([1., 0.5]), a([1., 0.5])) == 0.5
    # broadcasting over leading axes
    d = segment_distance(a([[0., 0.], [0., 2.]]), a([[1., 0.], [1., 2.]]),
                         a([0., 1.]), a([1., 1.]))
    assert d.tolist() == [1.0, 1.0]


def test_lambda_apf_weighs_the_competition_term_alone() -> None:
    """lambda_apf = 0 turns the competition term off without touching lambda_3's pheromone
    term; its default is the paper's lambda_3 (1 - alpha)."""
    assert CFG.lambda_apf == pytest.approx(CFG.lambda_coop * (1 - CFG.alpha_coop))
    cfg = dataclasses.replace(CFG, lambda_entropy=0.0, lambda_target=0.0, alpha_coop=0.0,
                              min_separation_m=0.0, separation_margin_m=0.0)
    cim = uniform_cim(cfg=cfg)
    s = UavState(10, 5, 0)
    ahead = Plan(1, 0, UavState(10, 7, 0), np.array([0]), np.array([[10, 8]]), np.array([0]))
    assert plan(cim, 0, s, {1: ahead}, cfg, horizon=1).moves.tolist() != [0]
    off = dataclasses.replace(cfg, lambda_apf=0.0)
    assert plan(cim, 0, s, {1: ahead}, off, horizon=1).moves.tolist() == [0]
