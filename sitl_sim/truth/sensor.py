"""Downward-looking sensor of §2.1 / eq. (7): detections with p_d, false alarms with p_f.

A UAV over cell ``(ix, iy)`` looks at its footprint: that cell alone for radius 0
(the paper's default), else the ``(2r+1)^2`` square around it, clipped to the area.
Each looked-at cell yields one Bernoulli reading: ``detected = True`` with
probability ``p_d`` if at least one target is in the cell, else with ``p_f``
(the paper's hypothesis (1): at most one target per cell, so one draw per cell).
A reading that is True in a cell holding targets *truly detects* all of them.
Two UAVs over the same cell take independent readings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonomy.core.observations import Observations
from sitl_sim.errors import SimError
from sitl_sim.truth.loops import detected_targets, footprint_looks


@dataclass(frozen=True)
class SensorReading:
    """One step's readings of the whole team.

    ``obs``: the observations (K readings); ``true_detections``: sorted ids of the
    targets truly detected this step, shape (D,).
    """

    obs: Observations
    true_detections: NDArray[np.int64]


class Sensor:
    """The team's sensors over a grid of ``shape`` (all UAVs carry the same model)."""

    def __init__(
        self, shape: tuple[int, int], p_d: float, p_f: float, footprint_radius_cells: int = 0
    ) -> None:
        if not (0.0 <= p_f < p_d <= 1.0):
            raise SimError(f"need 0 <= p_f < p_d <= 1, got p_d={p_d}, p_f={p_f}")
        if footprint_radius_cells < 0:
            raise SimError(f"footprint_radius_cells must be >= 0, got {footprint_radius_cells}")
        self.shape = (int(shape[0]), int(shape[1]))
        self.p_d = float(p_d)
        self.p_f = float(p_f)
        self.radius = int(footprint_radius_cells)
        r = np.arange(-self.radius, self.radius + 1)
        dx, dy = np.meshgrid(r, r, indexing="ij")
        self._offsets = np.ascontiguousarray(np.stack([dx.ravel(), dy.ravel()], axis=1),
                                            dtype=np.int64)  # (F, 2)

    def footprint(self, cells: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Cells seen from UAV cells ``(U, 2)``: ``(owner (K,), cells (K, 2))``, clipped."""
        owner, seen, _has = self._looks(cells, np.zeros((0, 2), dtype=np.int64))
        return owner, seen

    def _looks(self, cells: NDArray[np.int64], tc: NDArray[np.int64]
               ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """``(owner (K,), cells (K, 2), has_target (K,))`` of UAVs at ``cells`` (U, 2) over
        targets at ``tc`` (T, 2), C-contiguous int64 (:func:`footprint_looks`)."""
        cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 2)
        return footprint_looks(cells, self._offsets, self.shape[0], self.shape[1], tc)

    def sense(
        self,
        step: int,
        uav_cells: NDArray[np.int64],
        target_cells: NDArray[np.int64],
        rng: np.random.Generator,
        uav_ids: NDArray[np.int64] | None = None,
    ) -> SensorReading:
        """Readings of all UAVs at ``uav_cells`` (U, 2) over targets at ``target_cells`` (T, 2).

        ``uav_ids`` (U,) names the UAVs in the observations (default ``0..U-1``).
        """
        tc = np.ascontiguousarray(target_cells, dtype=np.int64).reshape(-1, 2)
        owner, seen, has_target = self._looks(uav_cells, tc)  # compiled: few looks, few targets
        ids = np.arange(len(uav_cells)) if uav_ids is None else np.asarray(uav_ids, np.int64)
        u = rng.random(seen.shape[0])
        detected = np.where(has_target, u < self.p_d, u < self.p_f)
        # a true detection finds every target in its cell
        true_ids = detected_targets(seen, detected, tc)
        k = seen.shape[0]
        obs = Observations(
            step=np.full(k, int(step), dtype=np.int64),
            uav=ids[owner].astype(np.int64),
            ix=seen[:, 0].copy(),
            iy=seen[:, 1].copy(),
            detected=detected,
        )
        return SensorReading(obs=obs, true_detections=true_ids)
