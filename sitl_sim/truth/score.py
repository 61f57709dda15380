"""A run's score against ground truth: distinct targets found, coverage, per-step curves.

Pure. One :class:`Score` per run is given every sensor reading as it is taken
(:meth:`Score.add`, a :class:`~sitl_sim.truth.sensor.SensorReading`) and closed at the end
of each decision step (:meth:`Score.close_step`). ``targets_found`` counts the distinct
targets truly detected at least once (a target counts once, at its first true detection);
``coverage`` is the fraction of the grid's cells observed at least once (of the search
area's cells, when one is given; looks outside it are counted). The curves hold
both at the end of each closed step. The fast simulation, the oracle and the world score
with it, so their numbers mean the same and agree bit for bit on the same readings.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sitl_sim.errors import SimError
from sitl_sim.truth.sensor import SensorReading


class Score:
    """Targets found and coverage over a grid of ``shape`` (nx, ny) with ``n_targets``.

    ``found_step`` (n_targets,) int64: the step of each target's first true detection (-1:
    never); ``found_time_s`` (n_targets,): its time, s (NaN: never, or not given);
    ``found_by`` (n_targets,) int64: the UAV whose reading found it (-1: never, or not
    given); ``covered`` (nx, ny) bool: the cells observed. ``curve_steps``,
    ``curve_found``, ``curve_coverage``: the closed steps and their end-of-step values.
    ``area`` (nx, ny) bool, if given: the search area; coverage is then of its cells, and
    ``looks_outside`` counts the looks at cells outside it.
    """

    def __init__(self, shape: tuple[int, int], n_targets: int,
                 area: NDArray[np.bool_] | None = None) -> None:
        self.shape = (int(shape[0]), int(shape[1]))
        self.area = None if area is None else np.asarray(area, dtype=bool)
        if self.area is not None and self.area.shape != self.shape:
            raise SimError(f"area of shape {self.area.shape} for a {self.shape} grid")
        self.n_cells = (self.shape[0] * self.shape[1] if self.area is None
                        else int(self.area.sum()))
        self.looks_outside = 0
        self.covered = np.zeros(self.shape, dtype=bool)
        self.n_covered = 0
        self.found_step = np.full(int(n_targets), -1, dtype=np.int64)
        self.found_time_s = np.full(int(n_targets), math.nan)
        self.found_by = np.full(int(n_targets), -1, dtype=np.int64)
        self.n_found = 0
        self.curve_steps: list[int] = []
        self.curve_found: list[int] = []
        self.curve_coverage: list[float] = []

    @property
    def targets_found(self) -> int:
        """Distinct targets truly detected so far."""
        return self.n_found

    @property
    def coverage(self) -> float:
        """The fraction of the grid's (the area's) cells observed so far, in [0, 1]."""
        return self.n_covered / self.n_cells

    def add(self, reading: SensorReading, step: int, *, time_s: float = math.nan,
            uav: int = -1) -> None:
        """Score one reading taken in decision ``step`` (at ``time_s``, by ``uav`` when it
        is one UAV's): its truly detected targets not found before are found now; its
        looked-at cells are covered."""
        det = reading.true_detections
        if det.size:
            new = det[self.found_step[det] < 0]
            if new.size:
                self.found_step[new] = step
                self.found_time_s[new] = time_s
                self.found_by[new] = uav
                self.n_found += int(new.size)
        obs = reading.obs
        if self.area is not None:
            self.looks_outside += int((~self.area[obs.ix, obs.iy]).sum())
        if not self.covered[obs.ix, obs.iy].all():
            self.covered[obs.ix, obs.iy] = True
            self.n_covered = int(self.covered.sum() if self.area is None
                                 else (self.covered & self.area).sum())

    def close_step(self, step: int) -> None:
        """Step ``step`` has ended: the curves get its values."""
        self.curve_steps.append(int(step))
        self.curve_found.append(self.targets_found)
        self.curve_coverage.append(self.coverage)

    def found_curve(self) -> NDArray[np.int64]:
        """``curve_found`` as an array (closed steps,)."""
        return np.asarray(self.curve_found, dtype=np.int64)

    def coverage_curve(self) -> NDArray[np.float64]:
        """``curve_coverage`` as an array (closed steps,)."""
        return np.asarray(self.curve_coverage, dtype=np.float64)
