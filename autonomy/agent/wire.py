"""The agent's plans and looks as wire messages and back (``PlanMsg``, ``CimDelta``).

Pure conversions between :mod:`autonomy.core`'s types and :mod:`protocol.messages`:
:func:`plan_msg` / :func:`plan_of` for a plan, :func:`delta_msg` / :func:`delta_looks` for
a UAV's own looks shared with its peers. Cells are ``(ix, iy)`` grid indices.
"""

from __future__ import annotations

import numpy as np

from autonomy.core.observations import Observations
from autonomy.core.planner import Plan, UavState
from protocol.messages import CimDelta, PlanMsg


def plan_msg(p: Plan) -> PlanMsg:
    """A core plan as its wire message."""
    return PlanMsg(
        uav=p.uav, step=p.step, start=(p.start.ix, p.start.iy, p.start.heading),
        moves=np.asarray(p.moves, dtype=np.int64), cells=np.asarray(p.cells, dtype=np.int64),
    )


def plan_of(m: PlanMsg) -> Plan:
    """A wire plan as the core's plan (headings rebuilt from the moves)."""
    heads = (m.start[2] + np.cumsum(np.asarray(m.moves, dtype=np.int64))) % 8
    return Plan(
        uav=m.uav, step=m.step, start=UavState(*m.start),
        moves=np.asarray(m.moves, dtype=np.int64), cells=np.asarray(m.cells, dtype=np.int64),
        headings=heads.astype(np.int64),
    )


def delta_msg(uav: int, step: int, now_s: float, own: Observations) -> CimDelta:
    """UAV ``uav``'s looks ``own`` (N looks, possibly of several steps) as the CIM delta it
    sends at decision ``step``, sim time ``now_s`` (clamped at 0)."""
    return CimDelta(uav=uav, step=step, sim_time_us=int(max(now_s, 0) * 1e6),
                    obs_steps=own.step, cells=np.stack([own.ix, own.iy], axis=1),
                    detected=own.detected, lr=own.lr)


def delta_looks(m: CimDelta) -> Observations:
    """A peer's CIM delta as the core's observations (all of them the sender's)."""
    n = len(m.cells)
    return Observations(m.obs_steps, np.full(n, m.uav), m.cells[:, 0], m.cells[:, 1],
                        m.detected, lr=None if m.lr is None else np.array(m.lr))
