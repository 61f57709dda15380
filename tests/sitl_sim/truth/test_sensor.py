"""Downward sensor: footprint, p_d / p_f statistics, true detections."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_sim.errors import SimError
from sitl_sim.truth.sensor import Sensor


def test_one_cell_footprint_by_default() -> None:
    s = Sensor((10, 10), 0.9, 0.05)
    owner, cells = s.footprint(np.array([[3, 4], [0, 0]]))
    np.testing.assert_array_equal(owner, [0, 1])
    np.testing.assert_array_equal(cells, [[3, 4], [0, 0]])


def test_square_footprint_clipped_to_area() -> None:
    s = Sensor((10, 8), 0.9, 0.05, footprint_radius_cells=1)
    owner, cells = s.footprint(np.array([[5, 5], [0, 7]]))
    assert (owner == 0).sum() == 9  # interior: full 3x3
    corner = cells[owner == 1]
    assert len(corner) == 4  # corner (0, 7): 2x2 inside
    assert corner[:, 0].min() == 0 and corner[:, 1].max() == 7


def test_detection_and_false_alarm_rates() -> None:
    rng = np.random.default_rng(1)
    s = Sensor((20, 20), 0.9, 0.05)
    calls, per = 2_000, 10
    n = calls * per  # looks at a target, and looks at an empty cell
    over = np.stack([np.arange(per), np.zeros(per, dtype=int)], axis=1)  # cells (i, 0)
    empty = over + [0, 10]  # cells (i, 10): no target
    uavs = np.concatenate([over, empty])
    targets = over.copy()  # target i in cell (i, 0)
    hits = np.zeros(2)
    truly = 0
    for k in range(calls):
        r = s.sense(k, uavs, targets, rng)
        hits += [r.obs.detected[:per].sum(), r.obs.detected[per:].sum()]
        truly += int(r.true_detections.size)
        # a true detection is exactly a detection over a target's cell
        np.testing.assert_array_equal(r.true_detections, np.flatnonzero(r.obs.detected[:per]))
    # binomial s.e.: 0.0021 (p_d) and 0.0015 (p_f); allow ~4 s.e.
    assert hits[0] / n == pytest.approx(0.9, abs=0.009)
    assert hits[1] / n == pytest.approx(0.05, abs=0.006)
    assert truly == hits[0]  # false alarms never count as true detections


def test_observation_fields_and_two_targets_in_one_cell() -> None:
    rng = np.random.default_rng(2)
    s = Sensor((6, 6), 1.0, 0.0, footprint_radius_cells=1)
    r = s.sense(7, np.array([[1, 1]]), np.array([[0, 0], [0, 0], [5, 5]]), rng,
                uav_ids=np.array([4]))
    o = r.obs
    assert len(o.ix) == 9
    assert np.all(np.asarray(o.step) == 7) and np.all(np.asarray(o.uav) == 4)
    assert o.detected.sum() == 1  # only cell (0, 0) holds targets; p_f = 0
    np.testing.assert_array_equal(r.true_detections, [0, 1])  # both targets in that cell


def test_readings_are_deterministic_from_rng() -> None:
    s = Sensor((8, 8), 0.9, 0.05, footprint_radius_cells=1)
    uavs, tg = np.array([[3, 3], [6, 1]]), np.array([[3, 4]])
    a = s.sense(0, uavs, tg, np.random.default_rng(9))
    b = s.sense(0, uavs, tg, np.random.default_rng(9))
    np.testing.assert_array_equal(a.obs.detected, b.obs.detected)


def test_bad_model() -> None:
    with pytest.raises(SimError):
        Sensor((4, 4), 0.05, 0.9)
    with pytest.raises(SimError):
        Sensor((4, 4), 0.9, 0.05, footprint_radius_cells=-1)
