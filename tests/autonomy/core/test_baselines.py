"""The comparison methods: lawnmower routes, method wiring, unknown names."""

from __future__ import annotations

import numpy as np
import pytest

from autonomy.core import grid
from autonomy.core.area import area_strips, entry_states
from autonomy.core.baselines import (
    METHODS,
    Lawnmower,
    column_order,
    lawnmower_route,
    make_method,
)
from autonomy.core.cim import CIM
from autonomy.core.planner import UavState
from autonomy.core.prediction import prior_from_report
from autonomy.errors import MapError
from protocol.config import ConfigError
from protocol.mission import entry_cells, load_scenario, strips
from protocol.search import SearchConfig


def _check_legal(route: np.ndarray, shape: tuple[int, int]) -> None:
    assert np.all(grid.in_area(route[:, 0], route[:, 1], shape))
    dh = (np.diff(route[:, 2]) + 4) % 8 - 4
    assert np.all(np.abs(dh) <= 1), "turned more than 45 degrees"
    np.testing.assert_array_equal(np.diff(route[:, :2], axis=0), grid.DIRS[route[1:, 2]])
    assert np.all(grid.viable_states(shape)[route[:, 0], route[:, 1], route[:, 2]])


@pytest.mark.parametrize("shape,strip,start", [
    ((24, 20), (0, 12), (5, 0, 0)),
    ((24, 20), (12, 24), (17, 0, 0)),
    ((9, 12), (0, 9), (4, 0, 0)),
    ((13, 7), (4, 13), (8, 0, 0)),
])
def test_lawnmower_legal_in_strip_and_covers_it(shape, strip, start) -> None:
    nx, ny = shape
    width = strip[1] - strip[0]
    n = 3 * width * ny  # enough for more than one full sweep
    route = lawnmower_route(shape, strip, start, n)
    assert route.shape == (n + 1, 3)
    _check_legal(route, shape)
    assert np.all((route[:, 0] >= strip[0]) & (route[:, 0] < strip[1])), "left its strip"
    seen = np.zeros(shape, dtype=bool)
    seen[route[:, 0], route[:, 1]] = True
    strip_cells = seen[strip[0]:strip[1], :]
    # every column of the strip is swept over its whole track (rows 1 .. ny-2)
    assert strip_cells[:, 1:ny - 1].all()
    assert strip_cells.mean() > 0.9


def test_lawnmower_paper_scale_wastes_almost_no_step() -> None:
    shape, steps = (80, 80), 1000
    total = np.zeros(shape, dtype=bool)
    for strip in [(0, 26), (26, 53), (53, 80)]:
        start = ((strip[0] + strip[1] - 1) // 2, 0, 0)
        route = lawnmower_route(shape, strip, start, steps)
        _check_legal(route, shape)
        seen = np.zeros(shape, dtype=bool)
        seen[route[:steps, 0], route[:steps, 1]] = True
        assert seen.sum() >= 0.97 * steps  # tight 3-column turns: ~987 new cells / 1000
        total |= seen
    assert total.mean() > 0.45  # physical limit 3000 / 6400 = 0.469


def test_column_order_visits_each_column_once() -> None:
    order = column_order((10, 30), 14)
    assert sorted(order) == list(range(10, 30))
    assert order[:6] == [14, 17, 20, 23, 26, 29]


def test_lawnmower_decide_follows_route_and_recovers() -> None:
    cfg = SearchConfig()
    shape = (24, 20)
    m = make_method("lawnmower", cfg)
    assert isinstance(m, Lawnmower)
    starts = [UavState(5, 0, 0), UavState(17, 0, 0)]
    m.reset(shape, starts, steps=100)
    cim = CIM(shape, m.cfg, cell_m=1000.0, step_s=25.0)
    state = starts[0]
    path = [state]
    for _ in range(60):
        p = m.decide(cim, 0, state, {})
        assert len(p.moves) == cfg.horizon and p.step == cim.step
        state = UavState(int(p.cells[0][0]), int(p.cells[0][1]), int(p.headings[0]))
        path.append(state)
        cim.advance()
    route = lawnmower_route(shape, (0, 12), (5, 0, 0), 100)
    np.testing.assert_array_equal([(s.ix, s.iy, s.heading) for s in path], route[:61])
    # pushed off its route (e.g. by an operator), it re-plans from where it is
    off = UavState(2, 10, 2)
    p = m.decide(cim, 0, off, {})
    cells = np.vstack([[off.ix, off.iy], np.asarray(p.cells)])
    heads = np.concatenate([[off.heading], np.asarray(p.headings)])
    _check_legal(np.column_stack([cells, heads]), shape)


def test_methods_wiring() -> None:
    cfg = SearchConfig()
    assert set(METHODS) == {"dmpc", "dmpc-nopred", "lawnmower", "greedy"}
    assert make_method("dmpc", cfg).cfg.use_prediction
    assert not make_method("dmpc-nopred", cfg).cfg.use_prediction
    assert make_method("greedy", cfg).cfg.use_prediction
    shape, cell = (30, 30), 1000.0
    rep = np.array([[15_000.0, 15_000.0]])
    stale = prior_from_report(shape, cell, rep, 2000.0, 1800.0,
                              make_method("dmpc-nopred", cfg).cfg)
    np.testing.assert_allclose(
        make_method("dmpc-nopred", cfg).prior(shape, cell, rep, 2000.0, 1800.0), stale)
    pred = make_method("dmpc", cfg).prior(shape, cell, rep, 2000.0, 1800.0)
    assert pred is not None and pred.max() < stale.max()  # prediction spreads the report
    assert make_method("lawnmower", cfg).prior(shape, cell, rep, 2000.0, 1800.0) is None
    # greedy plans one step ahead on the same index
    g = make_method("greedy", cfg, horizon=8)
    cim = CIM(shape, g.cfg, cell_m=cell, step_s=25.0, prior_p=pred)
    p = g.decide(cim, 0, UavState(15, 0, 0), {})
    assert len(p.moves) == 1
    d = make_method("dmpc", cfg, horizon=4).decide(cim, 0, UavState(15, 0, 0), {})
    assert len(d.moves) == 4


def test_unknown_method_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="spiral"):
        make_method("spiral", SearchConfig())


def _l_shape(shape: tuple[int, int]) -> np.ndarray:
    """An L-shaped area: the western half, and the southern third of the rest."""
    nx, ny = shape
    m = np.zeros(shape, dtype=bool)
    m[: nx // 2, :] = True
    m[nx // 2:, : ny // 3] = True
    return m


@pytest.mark.parametrize("n_uavs", [1, 2, 3])
def test_lawnmower_in_an_area_keeps_to_it_and_sweeps_its_strip(n_uavs: int) -> None:
    """In a search area the strips split the area's columns, every state of the route lies
    in the area's kernel, and each strip's in-area cells are swept (tracks plus turns)."""
    shape = (24, 18)
    mask = _l_shape(shape)
    starts = entry_states(shape, n_uavs, mask)
    strips_ = area_strips(mask, n_uavs)
    kern = grid.viable_states(shape, mask)
    for (a, b), st in zip(strips_, starts, strict=True):
        assert a <= st[0] < b and kern[st]
        width = b - a
        route = lawnmower_route(shape, (a, b), st, 3 * width * shape[1], mask)
        _check_legal(route, shape)
        assert np.all(kern[route[:, 0], route[:, 1], route[:, 2]]), "left the area's kernel"
        seen = np.zeros(shape, dtype=bool)
        seen[route[:, 0], route[:, 1]] = True
        inside = mask[a:b]
        assert seen[a:b][inside].mean() > 0.85


def test_entry_states_on_the_whole_grid_are_the_scenarios_entry_cells() -> None:
    sc = load_scenario("paper")
    full = np.ones(sc.shape, dtype=bool)
    got = entry_states(sc.shape, sc.n_uavs, full)
    assert [(x, y) for x, y, _ in got] == [tuple(c) for c in entry_cells(sc).tolist()]
    assert area_strips(full, sc.n_uavs) == strips(sc.shape[0], sc.n_uavs)


def test_an_area_too_narrow_for_the_strips_is_refused() -> None:
    m = np.zeros((20, 20), dtype=bool)
    m[5:7, :] = True
    with pytest.raises(MapError, match="too few"):
        area_strips(m, 3)
    with pytest.raises(MapError, match="no cells"):
        area_strips(np.zeros((4, 4), dtype=bool), 1)
