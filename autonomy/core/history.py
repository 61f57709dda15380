"""The swarm's observation history: every look folded into a finalized map, kept by step,
and the one definition of two copies of a look being the same, and of their union.

Pure (numpy only). The finalized map is a function of the prior, the search areas and the
*set* of observations of the finalized steps (:mod:`autonomy.core.merge`), so this archive
is what it takes to rebuild it exactly: an agent that restarts, or that learns of looks it
missed, replays the prior over the archive (:mod:`autonomy.core.repair`).
A step's looks are stored as one compact array block of shape (n, 5) int32 ``(uav, ix, iy,
detected, has_lr)`` beside (n,) float64 likelihood ratios, about 28 bytes per look.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from autonomy.core.observations import Observations

#: a look's identity within a step: (uav, ix, iy)
LookKey = tuple[int, int, int]
#: a logged look's outcome: (detected, likelihood ratio; NaN: the sensor model)
LookVal = tuple[bool, float]


def same_look(a: LookVal, b: LookVal) -> bool:
    """Two copies of one look say the same (NaN ratios equal)."""
    return a[0] == b[0] and (a[1] == b[1] or (math.isnan(a[1]) and math.isnan(b[1])))


def union_look(a: LookVal, b: LookVal) -> LookVal:
    """Two disagreeing copies of one look, resolved independently of their order: a
    detection wins over a miss; between equal outcomes the larger stated ratio (NaN, the
    sensor model, counts as the smallest)."""
    if a[0] != b[0]:
        return a if a[0] else b
    if math.isnan(a[1]):
        return b
    if math.isnan(b[1]):
        return a
    return a if a[1] >= b[1] else b


class ObservationArchive:
    """Looks of finalized steps, by step; :meth:`put` replaces a step's block."""

    def __init__(self) -> None:
        self._blocks: dict[int, tuple[NDArray[np.int32], NDArray[np.float64]]] = {}

    def __len__(self) -> int:
        """The number of looks kept."""
        return sum(len(b[0]) for b in self._blocks.values())

    @property
    def steps(self) -> list[int]:
        """The steps with at least one look, ascending."""
        return sorted(self._blocks)

    def put(self, step: int, obs: Observations) -> None:
        """Keep ``obs`` (every look of step ``step``; canonical order) as the step's block."""
        n = len(obs)
        if n == 0:
            self._blocks.pop(int(step), None)
            return
        lr = (np.full(n, np.nan) if obs.lr is None
              else np.asarray(obs.lr, dtype=np.float64).copy())
        a = np.stack([np.asarray(obs.uav), np.asarray(obs.ix), np.asarray(obs.iy),
                      np.asarray(obs.detected, dtype=np.int64),
                      (~np.isnan(lr)).astype(np.int64)], axis=1).astype(np.int32)
        self._blocks[int(step)] = (a, lr)

    def get(self, steps: range) -> Observations:
        """Every kept look of ``steps`` (canonical order within a step)."""
        parts = []
        for s in steps:
            blk = self._blocks.get(s)
            if blk is None:
                continue
            a, lr = blk
            n = len(a)
            parts.append(Observations(
                step=np.full(n, s, dtype=np.int64), uav=a[:, 0].astype(np.int64),
                ix=a[:, 1].astype(np.int64), iy=a[:, 2].astype(np.int64),
                detected=a[:, 3].astype(bool), lr=None if not a[:, 4].any() else lr.copy()))
        return Observations.concat(parts) if parts else Observations.empty()

    def keys(self, step: int) -> dict[LookKey, LookVal]:
        """Step ``step``'s looks as ``{(uav, ix, iy): (detected, lr)}`` (NaN: no ratio)."""
        blk = self._blocks.get(int(step))
        if blk is None:
            return {}
        a, lr = blk
        return {(int(r[0]), int(r[1]), int(r[2])): (bool(r[3]), float(v))
                for r, v in zip(a, lr, strict=True)}
