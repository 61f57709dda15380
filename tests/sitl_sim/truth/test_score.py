"""A run's score: distinct targets found once, coverage of distinct cells, the curves."""

from __future__ import annotations

import math

import numpy as np

from autonomy.core.observations import Observations
from sitl_sim.truth.score import Score
from sitl_sim.truth.sensor import SensorReading


def _reading(step: int, cells: list[tuple[int, int]], found: list[int]) -> SensorReading:
    c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    n = len(c)
    obs = Observations(np.full(n, step), np.zeros(n, dtype=np.int64), c[:, 0], c[:, 1],
                       np.zeros(n, dtype=bool))
    return SensorReading(obs=obs, true_detections=np.asarray(found, dtype=np.int64))


def test_a_target_counts_once_and_a_cell_covers_once() -> None:
    s = Score((4, 5), n_targets=3)
    assert s.targets_found == 0 and s.coverage == 0.0
    s.add(_reading(0, [(0, 0), (1, 0)], [2]), 0, time_s=12.5, uav=1)
    s.close_step(0)
    s.add(_reading(1, [(0, 0)], [2]), 1)  # the same cell, the same target again
    s.add(_reading(1, [(3, 4)], [0, 2]), 1, uav=0)
    s.close_step(1)
    assert s.targets_found == 2 and s.coverage == 3 / 20
    np.testing.assert_array_equal(s.found_step, [1, -1, 0])
    np.testing.assert_array_equal(s.found_by, [0, -1, 1])
    assert s.found_time_s[2] == 12.5 and math.isnan(s.found_time_s[0])
    assert s.curve_steps == [0, 1]
    np.testing.assert_array_equal(s.found_curve(), [1, 2])
    np.testing.assert_array_equal(s.coverage_curve(), [2 / 20, 3 / 20])
    assert s.found_curve().dtype == np.int64 and s.coverage_curve().dtype == np.float64


def test_no_steps_give_empty_curves() -> None:
    s = Score((2, 2), n_targets=0)
    assert s.found_curve().shape == (0,) and s.coverage_curve().shape == (0,)
