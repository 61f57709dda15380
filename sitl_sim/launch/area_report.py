"""The search area's figures in a run's report: what took effect, and whether it held.

:func:`area_figures` reads the agents' accepted areas (``agent<I>.json`` ``areas``) and the
world's readings (``world.json``: every UAV's decision points with their step) and says,
for the last area that took effect:

* ``effective_step`` and whether every agent took it at that same step;
* ``outside_after``: decision points (readings) at or after that step whose cell is not
  in the area (0 is the bar: the UAVs flew in before it took effect);
* the area's coverage (the share of its cells read at least once) at the change and at
  the end, and its growth per step before and after the change.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from protocol.area import from_geojson
from protocol.geodesy import AreaFrame


def area_figures(world: Mapping[str, Any] | None, agents: Sequence[Mapping[str, Any]],
                 frame: AreaFrame) -> dict[str, Any] | None:
    """The figures above (None when no agent accepted an area from a ground station)."""
    last = [((a.get("areas") or {}).get("accepted") or [None])[-1] for a in agents]
    if not any(last) or world is None:
        return None
    ref = next(x for x in last if x)
    same = all(x is not None and x["key"] == ref["key"] for x in last)
    step = int(ref["effective_step"])
    if ref.get("geojson") is None:
        mask = np.ones(frame.shape, dtype=bool)
    else:
        mask = from_geojson(ref["geojson"]).cell_mask(frame)
    visits = []
    for tr in (world.get("trajectories") or {}).values():
        visits += [(int(v[1]), int(v[2]), int(v[3])) for v in tr["visits_t_step_ix_iy_ndet"]]
    visits.sort()
    outside = [v for v in visits if v[0] >= step and not mask[v[1], v[2]]]
    seen = np.zeros(frame.shape, dtype=bool)
    n = max(int(mask.sum()), 1)
    curve: dict[int, float] = {}
    for s, ix, iy in visits:
        seen[ix, iy] = True
        curve[s] = float((seen & mask).sum()) / n
    steps = sorted(curve)
    if not steps:
        return None
    first, end = steps[0], steps[-1]

    def at(k: int) -> float:
        prior = [s for s in steps if s <= k]
        return curve[prior[-1]] if prior else 0.0

    cov_at = at(step)
    before = cov_at / max(step - first, 1)
    after = (curve[end] - cov_at) / max(end - step, 1) if end > step else None
    return {
        "effective_step": step, "same_on_every_agent": same, "area_cells": int(mask.sum()),
        "from_uav": ref["from_uav"], "area_id": ref["area_id"],
        "decision_points_after": sum(1 for v in visits if v[0] >= step),
        "outside_after": len(outside), "outside_cells": [list(v) for v in outside[:20]],
        "area_coverage_at_change": round(cov_at, 4), "area_coverage_end": round(curve[end], 4),
        "area_coverage_per_step_before": round(before, 5),
        "area_coverage_per_step_after": None if after is None else round(after, 5),
    }
