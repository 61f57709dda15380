"""Confirmed targets: the confirmation events and the targets as the swarm now believes
them (pure records and their estimate; the CIM of :mod:`autonomy.core.cim` makes and
updates them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: steps over which earlier detections near a confirmed cell count towards ``Confirmation.uavs``
SIGHTING_STEPS = 20


@dataclass(frozen=True)
class Confirmation:
    """A detection confirmed as a target: step, cell and the posterior there (eq. 7).

    ``id``: the confirmed target's number (0, 1, ... in confirmation order; -1 on the
    ``cells`` belief, which keeps no tracks); ``uavs``: the UAVs whose detections near
    the cell (within one cell, in the last ``SIGHTING_STEPS`` steps) led to it.
    """

    step: int
    ix: int
    iy: int
    p: float
    id: int = -1
    uavs: tuple[int, ...] = ()


@dataclass(frozen=True)
class TargetEstimate:
    """A confirmed target as the swarm now believes it (re-estimated from later looks).

    ``x_m``, ``y_m``: mean position, metres east / north of the area's south-west corner;
    ``sigma_m``: its per-axis standard deviation (the root of the mean of the x and y
    variances); ``last_seen_step``: the last step with a detection attributed to it;
    ``sightings``: confirmations attributed to it (1 + re-sightings).
    """

    id: int
    confirmed_step: int
    ix: int
    iy: int
    p: float
    uavs: tuple[int, ...]
    x_m: float
    y_m: float
    sigma_m: float
    last_seen_step: int
    sightings: int


@dataclass(frozen=True)
class Track:
    """A confirmed target's bookkeeping (its position belief is a row of ``CIM.track_q``)."""

    conf: Confirmation
    last_seen_step: int
    sightings: int
    uavs: tuple[int, ...]


def estimate(track: Track, q: NDArray[np.float64], cell_m: float) -> TargetEstimate:
    """A confirmed target as believed from its track's position belief ``q`` (nx, ny):
    the mean over the cell centres and the per-axis standard deviation."""
    nx, ny = q.shape
    cx = (np.arange(nx) + 0.5) * cell_m
    cy = (np.arange(ny) + 0.5) * cell_m
    mx, my = q.sum(axis=1), q.sum(axis=0)
    x, y = float(mx @ cx), float(my @ cy)
    var = 0.5 * (float(mx @ (cx - x) ** 2) + float(my @ (cy - y) ** 2))
    c = track.conf
    return TargetEstimate(c.id, c.step, c.ix, c.iy, c.p, track.uavs, x, y,
                          float(np.sqrt(var)), track.last_seen_step, track.sightings)
