"""The way into an operator's search area: how many moves the UAVs need to get inside.

An operator may draw a smaller area than the grid (a fence polygon from a ground station,
or a GeoJSON file; :mod:`protocol.area` turns it into a cell mask). From the step the swarm
agreed on, every agent's map is kept to it, the same way on every agent, so the maps stay
bit-identical (:meth:`autonomy.core.cim.CIM.apply_area`, which writes the map's arrays).
Plans may keep to the area before it takes effect (:meth:`~autonomy.core.cim.CIM.plan_within`),
so that the UAVs are inside by the agreed step; :func:`transit_steps` says how long that
takes, and a UAV outside the area's kernel flies the shortest way in
(:func:`autonomy.core.planner.transit_plan`). A search that starts inside the area (the
bench's) enters it at :func:`entry_states`, one per UAV's strip of the area's columns
(:func:`area_strips`, the lawnmower's strips too).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from autonomy.core import grid
from autonomy.errors import MapError
from protocol.mission import strips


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


def area_strips(mask: NDArray[np.bool_], n_uavs: int) -> list[tuple[int, int]]:
    """Equal vertical strips ``[(a, b), ...]`` of the columns the area ``mask`` (nx, ny)
    spans (its westmost to its eastmost column with a cell), one per UAV, west to east:
    :func:`protocol.mission.strips` over those columns. Raises :class:`MapError` for an
    empty mask or fewer columns than UAVs."""
    cols = np.flatnonzero(np.asarray(mask, dtype=bool).any(axis=1))
    if cols.size == 0:
        raise MapError("the area has no cells")
    lo, hi = int(cols[0]), int(cols[-1]) + 1
    if hi - lo < n_uavs:
        raise MapError(f"the area spans {hi - lo} columns: too few for {n_uavs} UAVs' strips")
    return [(lo + a, lo + b) for a, b in strips(hi - lo, n_uavs)]


def entry_states(shape: tuple[int, int], n_uavs: int,
                 mask: NDArray[np.bool_]) -> list[tuple[int, int, int]]:
    """Each UAV's entry state ``(ix, iy, heading)`` inside the area ``mask`` (nx, ny): in
    its strip (:func:`area_strips`), the southmost cell heading north that lies in the
    area's viability kernel (``grid.viable_states(shape, mask)``), in the strip's middle
    column or the nearest column to it that has one. On the whole grid this is
    :func:`protocol.mission.entry_cells`. Raises :class:`MapError` when a strip has no
    such state."""
    kern = grid.viable_states(shape, mask)[:, :, 0]
    out: list[tuple[int, int, int]] = []
    for a, b in area_strips(mask, n_uavs):
        mid = (a + b - 1) // 2
        for c in sorted(range(a, b), key=lambda c: (abs(c - mid), c)):
            rows = np.flatnonzero(kern[c])
            if rows.size:
                out.append((c, int(rows[0]), 0))
                break
        else:
            raise MapError(f"no cell of columns {a}..{b - 1} lets a UAV heading north keep "
                            "to the area")
    return out
