"""The way into an operator's search area: how many moves the UAVs need to get inside.

An operator may draw a smaller area than the grid (a fence polygon from a ground station,
or a GeoJSON file; :mod:`protocol.area` turns it into a cell mask). From the step the swarm
agreed on, every agent's map is kept to it, the same way on every agent, so the maps stay
bit-identical (:meth:`autonomy.core.cim.CIM.apply_area`, which writes the map's arrays).
Plans may keep to the area before it takes effect (:meth:`~autonomy.core.cim.CIM.plan_within`),
so that the UAVs are inside by the agreed step; :func:`transit_steps` says how long that
takes, and a UAV outside the area's kernel flies the shortest way in
(:func:`autonomy.core.planner.transit_plan`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from autonomy.core import grid


def transit_steps(shape: tuple[int, int], mask: NDArray[np.bool_],
                  states: list[tuple[int, int, int]]) -> int:
    """The most moves any of ``states`` (ix, iy, heading) needs to get into the kernel of
    ``mask`` (nx, ny) (0 if all are in it, or if one cannot get in at all)."""
    dist = grid.steps_to_kernel(shape, mask)
    far = np.iinfo(np.int64).max // 4
    worst = 0
    for ix, iy, h in states:
        d = int(dist[ix, iy, h])
        worst = max(worst, d if d < far else 0)
    return worst
