"""The history service's answers: whole steps, cut after a look budget, paged by ``to_step``."""

from __future__ import annotations

import numpy as np

from autonomy.agent.config import AgentConfig
from autonomy.agent.core import rejoin_state
from autonomy.agent.repair import history_msg, observations_of
from autonomy.core.cim import CIM
from autonomy.core.merge import MergedCIM
from autonomy.core.observations import Observations
from protocol.geodesy import AreaFrame
from protocol.messages import decode, encode_zipped
from protocol.search import SearchConfig

SHAPE, STEP_S = (12, 10), 25.0


def _merge(steps: int) -> MergedCIM:
    m = MergedCIM(CIM(SHAPE, SearchConfig(), cell_m=1000.0, step_s=STEP_S), step_s=STEP_S,
                  n_uavs=2, cfg=AgentConfig(window_steps=1))
    rng = np.random.default_rng(3)
    for s in range(steps):
        for u in (0, 1):
            m.add(Observations(np.array([s] * 3), np.array([u] * 3), rng.integers(0, 12, 3),
                               rng.integers(0, 10, 3), rng.random(3) < 0.2), s * STEP_S)
        m.finalize((s + 0.5) * STEP_S)
    return m


def test_answers_cover_whole_steps_and_page_on() -> None:
    m = _merge(20)  # 6 looks a step, steps 0..18 folded, 19 logged
    whole = history_msg(0, m, 0, 1 << 24)
    assert whole.to_step == 1 << 24 and len(whole.cells) == 120  # all of it, nothing cut
    assert decode(encode_zipped(whole)) == whole
    got, start = [], 0
    while True:  # a budget of 20 looks: 3 whole steps (18 looks) per answer
        part = history_msg(0, m, start, 1 << 24, max_looks=20)
        got.append(observations_of(part))
        if part.to_step == 1 << 24:
            break
        assert part.to_step == start + 3 and len(part.cells) == 18
        start = part.to_step
    paged = Observations.concat(got)
    assert len(paged) == 120
    assert np.array_equal(paged.step, observations_of(whole).step)


def test_rejoin_state_is_the_vehicles_cell_and_course() -> None:
    frame = AreaFrame(-35.36, 149.16, 584.0, 1000.0, SHAPE)
    lat, lon, _ = frame.ned_to_latlon(4500.0, 6500.0, 0.0)  # cell (6, 4)
    st = rejoin_state(frame, SHAPE, float(lat), float(lon), 92.0, None)  # course east
    assert (st.ix, st.iy, st.heading) == (6, 4, 2)
