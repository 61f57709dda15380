"""The planner's window-and-near-peers form against the full-grid reference
(``planner_reference.py``): the same plans and values on random maps, states and peers, at
the grid's edges, with the beam, the terminal value and both peer rules."""

from __future__ import annotations

import dataclasses

import numpy as np
import planner_reference as ref
import pytest

from autonomy.core import grid
from autonomy.core.cim import CIM
from autonomy.core.planner import Plan, UavState, near_peer_plans, peer_reach_cells, plan
from protocol.search import SearchConfig


def _cim(rng: np.random.Generator, shape: tuple[int, int], cfg: SearchConfig) -> CIM:
    cim = CIM(shape, cfg, cell_m=1000.0, step_s=25.0, step=7)
    cim.p = rng.uniform(1e-4, 0.9, shape) ** 2
    cim.s_a = rng.uniform(0, 1, shape)
    cim.s_r = rng.uniform(0, 1, shape) * (rng.random(shape) < 0.4)
    return cim


def _state(rng: np.random.Generator, shape: tuple[int, int]) -> UavState:
    v = np.argwhere(grid.viable_states(shape))
    ix, iy, h = v[rng.integers(len(v))]
    return UavState(int(ix), int(iy), int(h))


def _walk(rng: np.random.Generator, uav: int, step: int, start: UavState, n: int,
          shape: tuple[int, int]) -> Plan:
    x, y, h = start.ix, start.iy, start.heading
    mv, cells, heads = [], [], []
    for _ in range(n):
        m = int(rng.choice(grid.legal_moves(x, y, h, shape)))
        x, y, h = (int(v) for v in grid.step(x, y, h, m))
        mv.append(m)
        cells.append((x, y))
        heads.append(h)
    return Plan(uav, step, start, np.array(mv, dtype=np.int64),
                np.array(cells, dtype=np.int64).reshape(-1, 2), np.array(heads, dtype=np.int64))


def _peers(rng, me: UavState, shape, n_peers: int, step: int) -> dict[int, Plan]:
    out = {}
    for u in range(1, n_peers + 1):
        if rng.random() < 0.6:  # near: a few cells away (forces, claims, separation)
            for _ in range(50):
                s = _state(rng, shape)
                if abs(s.ix - me.ix) <= 5 and abs(s.iy - me.iy) <= 5:
                    break
        else:
            s = _state(rng, shape)
        out[u] = _walk(rng, u, step - int(rng.integers(0, 3)), s, int(rng.integers(1, 9)),
                       shape)
    return out


CASES = [
    ("exhaustive", {}),
    ("beam", {"horizon": 9, "beam_width": 30}),
    ("terminal", {"terminal_weight": 0.5}),
    ("footprint", {"footprint_radius_cells": 1, "horizon": 4}),
    ("all peers", {"peer_locality": False}),
]


@pytest.mark.parametrize(("name", "over"), CASES, ids=[c[0] for c in CASES])
def test_the_fast_plan_is_the_reference_plan(name: str, over: dict) -> None:
    cfg = dataclasses.replace(SearchConfig(), **over)
    rng = np.random.default_rng(len(name))
    for trial in range(12):
        shape = (int(rng.integers(12, 30)), int(rng.integers(12, 30)))
        cim = _cim(rng, shape, cfg)
        me = _state(rng, shape)
        peers = _peers(rng, me, shape, int(rng.integers(0, 5)), cim.step)
        got = plan(cim, 0, me, peers, cfg)
        want = ref.plan(cim, 0, me, peers, cfg)
        assert np.array_equal(got.moves, want.moves), (name, trial)
        assert np.array_equal(got.cells, want.cells)
        assert np.array_equal(got.headings, want.headings)
        assert got.value == pytest.approx(want.value, rel=1e-12, abs=1e-9)


def test_far_peers_are_left_out_and_change_nothing() -> None:
    cfg = SearchConfig()
    rng = np.random.default_rng(3)
    shape = (120, 120)
    cim = _cim(rng, shape, cfg)
    me = UavState(20, 20, 0)
    far = {u: _walk(rng, u, cim.step, UavState(100, 20 + 10 * u, 0), 6, shape)
           for u in range(1, 6)}
    near = {9: _walk(rng, 9, cim.step, UavState(22, 21, 0), 6, shape)}
    reach = peer_reach_cells(cfg, cfg.horizon, cim.cell_m)
    assert [p.uav for p in near_peer_plans(0, me, {**far, **near}, reach)] == [9]
    a = plan(cim, 0, me, {**far, **near}, cfg)
    b = plan(cim, 0, me, near, cfg)
    assert np.array_equal(a.moves, b.moves) and a.value == b.value


def test_a_plans_track_and_box_hold_every_state() -> None:
    rng = np.random.default_rng(5)
    p = _walk(rng, 1, 10, UavState(8, 8, 2), 6, (20, 20))
    for step in range(8, 20):
        s = p.state_at(step)
        t = p.track[int(np.clip(step - p.step, 0, len(p)))]
        assert (s.ix, s.iy, s.heading) == tuple(int(v) for v in t)
        x0, x1, y0, y1 = p.box
        assert x0 <= s.ix <= x1 and y0 <= s.iy <= y1


def test_a_peer_table_is_its_plans_and_plans_as_they_do() -> None:
    """A :class:`PeerTable` reads as the mapping it was built from, holds each plan's states
    (the last one repeated past a shorter plan's end), and one table handed to every UAV --
    its own plan in it too -- gives each the plan it makes from the others' plans alone."""
    from autonomy.core.planner import PeerTable
    from autonomy.errors import PlanningError

    cfg = SearchConfig()
    rng = np.random.default_rng(8)
    shape = (40, 40)
    cim = _cim(rng, shape, cfg)
    starts = {u: _state(rng, shape) for u in range(5)}
    plans = {u: _walk(rng, u, cim.step - 1, s, 3 + u, shape) for u, s in starts.items()}
    table = PeerTable(plans)
    assert list(table) == sorted(plans) and len(table) == 5 and table[3] is plans[3]
    assert table.tracks.shape == (5, 8, 3) and not table.tracks.flags.writeable
    for row, u in enumerate(table.ids):
        t = plans[int(u)].track
        assert np.array_equal(table.tracks[row, :len(t)], t)
        assert np.all(table.tracks[row, len(t):] == t[-1])
    for u, s in starts.items():
        others = {k: p for k, p in plans.items() if k != u}
        a, b = plan(cim, u, s, table, cfg), plan(cim, u, s, others, cfg)
        assert np.array_equal(a.moves, b.moves) and a.value == b.value
    # plans of one length (the usual case) are stacked in one go: the same table
    same = {u: _walk(rng, u, cim.step - 1, s, 4, shape) for u, s in starts.items()}
    st = PeerTable(same)
    assert st.tracks.shape == (5, 5, 3) and not st.tracks.flags.writeable
    assert np.array_equal(st.tracks, np.stack([same[u].track for u in sorted(same)]))
    assert st.lens.tolist() == [4] * 5 and st.steps.tolist() == [cim.step - 1] * 5
    assert len(PeerTable({})) == 0
    with pytest.raises(PlanningError, match="the plan under id 7 is UAV 2's"):
        PeerTable({7: plans[2]})


def test_a_shifted_peer_table_is_the_table_of_the_shifted_plans() -> None:
    """``PeerTable(plans, shift=1)`` holds what a table of every ``Plan.shifted()`` holds,
    reads as those plans, and plans the same; an empty plan cannot be shifted."""
    from autonomy.core.planner import PeerTable
    from autonomy.errors import PlanningError

    cfg = SearchConfig()
    rng = np.random.default_rng(9)
    shape = (40, 40)
    cim = _cim(rng, shape, cfg)
    starts = {u: _state(rng, shape) for u in range(4)}
    for lens in ([3, 4, 5, 6], [5] * 4):  # unequal lengths (padded) and one length
        plans = {u: _walk(rng, u, cim.step - 1, s, n, shape)
                 for (u, s), n in zip(starts.items(), lens, strict=True)}
        want = PeerTable({u: p.shifted() for u, p in plans.items()})
        got = PeerTable(plans, shift=1)
        for name in ("ids", "steps", "lens", "tracks"):
            a, b = getattr(got, name), getattr(want, name)
            assert np.array_equal(a, b) and not a.flags.writeable, name
        assert list(got) == list(want) and len(got) == len(want)
        for u in plans:
            g, w = got[u], want[u]
            assert (g.step, g.start) == (w.step, w.start) and got[u] is g  # made once
            assert np.array_equal(g.cells, w.cells) and np.array_equal(g.moves, w.moves)
        me = _state(rng, shape)
        a, b = plan(cim, 9, me, got, cfg), plan(cim, 9, me, want, cfg)
        assert np.array_equal(a.moves, b.moves) and a.value == b.value
    empty = Plan(1, 0, starts[1], np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.int64),
                 np.zeros(0, dtype=np.int64))
    with pytest.raises(PlanningError, match="cannot shift an empty plan"):
        PeerTable({1: empty}, shift=1)
    with pytest.raises(PlanningError, match="shift 2 must be 0 or 1"):
        PeerTable({}, shift=2)
    with pytest.raises(KeyError):
        PeerTable({}, shift=1)[3]


_FORMS_SCRIPT = """
import numba, numpy as np
from autonomy.core import kernels, separation
from autonomy.core.cim import CIM
from autonomy.core.planner import PeerTable, Plan, UavState, plan, warm_up
from protocol.search import SearchConfig

cfg = SearchConfig()
shape = (40, 40)
warm_up(shape, cfg)
forms = {n: len(f.signatures) for n, f in vars(kernels).items()
         if isinstance(f, numba.core.registry.CPUDispatcher)}
rng = np.random.default_rng(2)
cim = CIM(shape, cfg, cell_m=1000.0, step_s=25.0, step=7)
cim.p = rng.uniform(1e-4, 0.9, shape) ** 2
cim.s_a = rng.uniform(0, 1, shape)
me = UavState(20, 20, 2)
peer = Plan(1, 6, UavState(22, 21, 6), np.zeros(6, dtype=np.int64),
            np.array([[21 - i, 21] for i in range(6)], dtype=np.int64),
            np.full(6, 6, dtype=np.int64))
for peers in ({1: peer}, PeerTable({1: peer})):
    p = plan(cim, 0, me, peers, cfg)
    plan(cim, 0, me, peers, cfg, horizon=cfg.exhaustive_max_horizon + 1)  # the beam
states = [peer.state_at(s) for s in range(6, 10)]
separation.near_peers(2, me, np.asarray(p.cells), {1: states}, 2, 1.5)
# a peer's looks as the agent folds them: decoded from a message, so read-only arrays
from autonomy.core.observations import Observations
ro = [np.array(a) for a in ([7, 7], [1, 1], [3, 4], [5, 6])] + [np.array([True, False])]
for a in ro:
    a.setflags(write=False)
cim.observe(Observations(*ro))
cim.advance()
grown = [n for n, f in vars(kernels).items()
         if isinstance(f, numba.core.registry.CPUDispatcher) and len(f.signatures) != forms[n]]
print(",".join(grown))
"""


def test_warm_up_compiles_every_form_a_decision_calls() -> None:
    """In a fresh process, decisions with a near peer (a dict and a table, the exhaustive
    search and the beam), the agent's near-peers check and a map step over a peer's
    (read-only, decoded) looks compile no kernel form that
    ``warm_up`` did not: a form compiled inside a decision costs a real vehicle's agent
    ~0.4 s of CPU on a fresh clone (a leg then ends late)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    r = subprocess.run([sys.executable, "-c", _FORMS_SCRIPT], cwd=root, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "", f"compiled inside a decision: {r.stdout.strip()}"
