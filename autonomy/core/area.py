"""The operator's search area in the map: a cell mask applied to a CIM and to its plans.

An operator may draw a smaller area than the grid (a fence polygon from a ground station,
or a GeoJSON file; :mod:`protocol.area` turns it into a cell mask). From the step the swarm
agreed on, every agent's map is kept to it (:func:`apply_area`), the same way on every
agent, so the maps stay bit-identical:

* the belief is renormalised to the area (each reported target taken to be in it) and,
  after every later prediction, what moved out of the area leaves with its share of the
  weight (:meth:`autonomy.core.belief.TargetBelief.restrict`); on the ``cells`` belief the
  map is ``p_min`` outside;
* uncertainty, the attractant pheromone and the confirmation evidence are 0 (``p_min``)
  outside: nothing there is worth a look;
* plans keep to the area's viability kernel (``grid.viable_states(shape, mask)``), and a
  UAV outside it flies the shortest way in (:func:`autonomy.core.planner.transit_plan`).

``plan_mask`` may be set before ``area_mask`` takes effect (:func:`plan_within`), so the
UAVs are inside by the agreed step; :func:`transit_steps` says how long that takes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from autonomy.core import grid
from autonomy.errors import MapError

if TYPE_CHECKING:
    from autonomy.core.cim import CIM


def _check(cim: CIM, mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    m = np.asarray(mask, dtype=bool)
    if m.shape != cim.shape:
        raise MapError(f"area mask of shape {m.shape} for a {cim.shape} map")
    if not grid.viable_states(cim.shape, m).any():
        raise MapError("the area has no cells a UAV can keep flying over")
    return m


def plan_within(cim: CIM, mask: NDArray[np.bool_] | None) -> None:
    """Plans keep to ``mask`` from now on (None: the whole grid); the map is unchanged."""
    cim.plan_mask = None if mask is None else _check(cim, mask)


def apply_area(cim: CIM, mask: NDArray[np.bool_] | None) -> None:
    """Keep the map and its plans to ``mask`` (None: back to the whole grid) from now on."""
    if mask is None:
        cim.area_mask = cim.plan_mask = None
        return
    m = _check(cim, mask)
    m.setflags(write=False)
    cim.area_mask = cim.plan_mask = m
    restrict_to_area(cim, m, renormalise=True)


def restrict_to_area(cim: CIM, mask: NDArray[np.bool_], *, renormalise: bool) -> None:
    """Zero what lies outside ``mask`` (see the module docstring); called by
    :func:`apply_area` and after each of the CIM's steps."""
    cfg = cim.cfg
    out = ~mask
    cim.chi[out] = 0.0
    cim.s_a[out] = 0.0
    cim.ev[out] = cfg.p_min
    if cim.belief is not None:
        cim.belief.restrict(mask, renormalise=renormalise)
        cim.p = cim.planner_map()
    else:
        cim.p[out] = cfg.p_min


def transit_steps(shape: tuple[int, int], mask: NDArray[np.bool_],
                  states: list[tuple[int, int, int]]) -> int:
    """The most moves any of ``states`` (ix, iy, heading) needs to get into the kernel of
    ``mask`` (0 if all are in it)."""
    dist = grid.steps_to_kernel(shape, mask)
    far = np.iinfo(np.int64).max // 4
    worst = 0
    for ix, iy, h in states:
        d = int(dist[ix, iy, h])
        worst = max(worst, d if d < far else 0)
    return worst
