"""The map side of a run's report: the search area's figures, and the KML/GeoJSON files.

:func:`area_figures` reads the agents' accepted areas (``agent<I>.json`` ``areas``) and the
world's readings (``world.json``: every UAV's decision points with their step) and says,
for the last area that took effect:

* ``effective_step`` and whether every agent took it at that same step;
* ``outside_after``: decision points (readings) at or after that step whose cell is not
  in the area (0 is the bar: the UAVs flew in before it took effect);
* the area's coverage (the share of its cells read at least once) at the change and at
  the end, and its growth per step before and after the change.

:func:`add_area_and_maps` puts them in the report and writes ``swarm.kml`` and
``swarm.geojson`` (:mod:`sitl_sim.export`); a failure of either is a report problem, not
a lost report.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from protocol.area import from_geojson
from protocol.geodesy import AreaFrame
from sitl_sim.export.files import export_run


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


def add_area_and_maps(rep: dict[str, Any], out: Path, frame: AreaFrame) -> None:
    """``rep["area"]`` (:func:`area_figures`) and ``rep["map_files"]`` for run dir ``out``."""
    try:
        world = json.loads((out / "world.json").read_text())
        agents = [json.loads(p.read_text()) for p in sorted(out.glob("agent*.json"))]
        rep["area"] = area_figures(world, agents, frame)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        rep["area"] = None
        rep["problems"].append(f"area figures: {type(exc).__name__}: {exc}")
    try:
        rep["map_files"] = [str(p) for p in export_run(out)]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        rep["map_files"] = []
        rep["problems"].append(f"map export: {type(exc).__name__}: {exc}")
