"""The operator's search area in the map: masking, the kernel within it, transit, merge."""

from __future__ import annotations

import numpy as np
import pytest

from autonomy.agent.config import AgentConfig
from autonomy.core import grid
from autonomy.core.area import transit_steps
from autonomy.core.cim import CIM
from autonomy.core.merge import MergedCIM
from autonomy.core.observations import Observations
from autonomy.core.planner import UavState, plan
from autonomy.errors import MapError
from protocol.search import SearchConfig

SHAPE = (16, 12)
WEST = np.zeros(SHAPE, dtype=bool)
WEST[: SHAPE[0] // 2] = True


def _cim(belief: str = "targets") -> CIM:
    rng = np.random.default_rng(1)
    spreads = rng.uniform(0.0, 1.0, (3, *SHAPE))
    cfg = SearchConfig(belief=belief)
    return CIM(SHAPE, cfg, cell_m=1000.0, step_s=25.0, prior_p=rng.uniform(0.001, 0.05, SHAPE),
               spreads=spreads if belief == "targets" else None)


@pytest.mark.parametrize("belief", ["targets", "cells"])
def test_the_map_is_kept_to_the_area(belief: str) -> None:
    cim = _cim(belief)
    w0 = None if cim.belief is None else cim.belief.w.copy()
    cim.apply_area(WEST)
    out = ~WEST
    assert np.all(cim.p[out] == cim.cfg.p_min) and np.all(cim.chi[out] == 0)
    assert np.all(cim.s_a[out] == 0)
    if cim.belief is not None:
        # renormalised to the area: each target keeps its weight, all its spread inside
        np.testing.assert_allclose(cim.belief.w, w0)
        np.testing.assert_allclose(cim.belief.q[:, out].sum(axis=1), 0.0)
        np.testing.assert_allclose(cim.belief.q.sum(axis=(1, 2)), 1.0)
    for _ in range(20):  # predictions leak mass out of the area; it stays out
        cim.advance()
        assert np.all(cim.p[out] == cim.cfg.p_min) and np.all(cim.chi[out] == 0)
    if cim.belief is not None:
        assert np.all(cim.belief.w < w0) and np.all(cim.belief.w > 0.5 * w0)


def test_the_kernel_stays_on_the_area_and_transit_gets_there() -> None:
    v = grid.viable_states(SHAPE, WEST)
    assert v.any() and not v[~WEST].any()
    # a UAV in the east, heading east, needs a few moves to get into the western kernel
    cim = _cim()
    cim.apply_area(WEST)
    st = UavState(13, 6, 2)
    need = transit_steps(SHAPE, WEST, [(st.ix, st.iy, st.heading)])
    assert 4 <= need < 20
    for k in range(need + 10):
        p = plan(cim, 0, st, {}, cim.cfg)
        nxt = p.cells[0]
        st = UavState(int(nxt[0]), int(nxt[1]), int(p.headings[0]))
        if k >= need - 1:
            assert WEST[st.ix, st.iy] and v[st.ix, st.iy, st.heading], k
    with pytest.raises(MapError, match="no cells"):
        cim.apply_area(np.zeros(SHAPE, dtype=bool))
    with pytest.raises(MapError, match="shape"):
        cim.plan_within(np.ones((3, 3), dtype=bool))
    cim.apply_area(None)  # back to the whole grid
    assert cim.area_mask is None and cim.plan_mask is None


def _merge() -> MergedCIM:
    return MergedCIM(_cim(), step_s=25.0, n_uavs=2, cfg=AgentConfig())


def _obs(step: int, uav: int, ix: int, iy: int, det: bool) -> Observations:
    return Observations(np.array([step]), np.array([uav]), np.array([ix]), np.array([iy]),
                        np.array([det]))


def test_areas_merge_to_the_same_map_whatever_the_order() -> None:
    east = ~WEST
    rng = np.random.default_rng(4)
    obs = [_obs(s, u, int(rng.integers(0, 16)), int(rng.integers(0, 12)), rng.random() < 0.2)
           for s in range(30) for u in range(2)]
    # (step, key, mask): the later key at an earlier step supersedes the earlier one
    areas = [(12, (100, 0, 1), east), (9, (200, 1, 2), WEST), (20, (300, 0, 3), None)]
    digests = []
    for order in ([0, 1, 2], [2, 1, 0], [1, 0, 2]):
        m = _merge()
        for i in order:
            assert m.schedule_area(areas[i][0], areas[i][2], areas[i][1]) in (
                None, "superseded by a later area")
        for o in obs:
            m.add(o, float(o.step[0]) * 25.0)
        m.finalize(40 * 25.0)
        digests.append(m.finalized.digest())
    assert len(set(digests)) == 1
    # what it means: the east area (key 100) was superseded by the west one (key 200,
    # earlier step); then at step 20 back to the whole grid
    m2 = _merge()
    m2.schedule_area(9, WEST, (200, 1, 2))
    m2.schedule_area(20, None, (300, 0, 3))
    for o in obs:
        m2.add(o, float(o.step[0]) * 25.0)
    m2.finalize(40 * 25.0)
    assert m2.finalized.digest() == digests[0]
    assert m2.finalized.area_mask is None


def test_an_area_for_a_finalized_step_is_refused_and_plans_fly_ahead() -> None:
    m = _merge()
    m.finalize(10 * 25.0)
    assert "already finalized" in (m.schedule_area(2, WEST, (1,)) or "")
    assert m.schedule_area(30, WEST, (1,)) is None
    w = m.working(12)
    assert w.area_mask is None and w.plan_mask is not None  # planning into it already
    assert m.pending_area(12) == (30, WEST)
