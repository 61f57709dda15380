"""The truth's compiled loops are their numpy forms to the bit: the targets' motion (mirror
walls, heading changes, stopped targets), their cells, and the sensor's looks and detections
(footprints clipped at the edges, several targets in a cell, two UAVs over one cell)."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_sim.truth.loops import detected_targets, footprint_looks, grid_cells
from sitl_sim.truth.sensor import Sensor
from sitl_sim.truth.targets import Targets


def _reflect_numpy(x: np.ndarray, w: float) -> tuple[np.ndarray, np.ndarray]:
    period = 2.0 * w
    m = np.mod(x, period)
    flipped = m > w
    return np.where(flipped, period - m, m), flipped


def _advance_numpy(t: Targets, dt_s: float, rng: np.random.Generator) -> None:
    """``Targets.advance`` as it was written in numpy (the reference)."""
    left = np.full(len(t), float(dt_s))
    while True:
        idx = np.flatnonzero(left > 0)
        if idx.size == 0:
            break
        dt = np.minimum(left[idx], t.next_change_s[idx])
        vx = t.speed_mps[idx] * np.sin(t.course_rad[idx])
        vy = t.speed_mps[idx] * np.cos(t.course_rad[idx])
        x, fx = _reflect_numpy(t.pos_m[idx, 0] + vx * dt, t.area_m[0])
        y, fy = _reflect_numpy(t.pos_m[idx, 1] + vy * dt, t.area_m[1])
        t.pos_m[idx, 0] = x
        t.pos_m[idx, 1] = y
        vx = np.where(fx, -vx, vx)
        vy = np.where(fy, -vy, vy)
        moving = t.speed_mps[idx] > 0
        t.course_rad[idx] = np.where(moving, np.mod(np.arctan2(vx, vy), 2.0 * np.pi),
                                     t.course_rad[idx])
        left[idx] -= dt
        t.next_change_s[idx] -= dt
        due = idx[t.next_change_s[idx] <= 0]
        if due.size:
            turn = rng.uniform(-t.heading_change_max_rad, t.heading_change_max_rad, size=due.size)
            t.course_rad[due] = np.mod(t.course_rad[due] + turn, 2.0 * np.pi)
            t.next_change_s[due] = rng.exponential(t.heading_change_mean_s, due.size)
            t.n_heading_changes[due] += 1
    t.t_s += float(dt_s)


def _pair(seed: int, n: int, area: tuple[float, float]) -> tuple[Targets, Targets]:
    def make() -> Targets:
        rng = np.random.default_rng(seed)
        t = Targets.random(n, area, rng, speed_mps=(3.0, 40.0), heading_change_mean_s=20.0)
        t.speed_mps[: n // 5] = 0.0  # stopped targets keep their course
        return t
    return make(), make()


@pytest.mark.parametrize("seed", range(4))
def test_targets_move_as_the_numpy_form_to_the_bit(seed: int) -> None:
    area = (1000.0, 700.0)
    a, b = _pair(seed, 40, area)
    ra, rb = np.random.default_rng(seed + 10), np.random.default_rng(seed + 10)
    for dt in [25.0] * 60 + [0.0, 0.5, 300.0]:
        a.advance(dt, ra)
        _advance_numpy(b, dt, rb)
        np.testing.assert_array_equal(a.pos_m, b.pos_m)
        np.testing.assert_array_equal(a.course_rad, b.course_rad)
        np.testing.assert_array_equal(a.next_change_s, b.next_change_s)
        np.testing.assert_array_equal(a.n_heading_changes, b.n_heading_changes)
    assert a.n_heading_changes.sum() > 100  # changes and walls were exercised
    assert np.all((a.pos_m >= 0) & (a.pos_m <= area))
    assert ra.random() == rb.random()  # the same draws, in the same order


def test_cells_are_floor_clipped_to_the_grid() -> None:
    pos = np.array([[0.0, 0.0], [999.999, 1000.0], [1000.0, 250.0], [512.5, 0.1]])
    got = grid_cells(pos, 100.0, 10, 8)
    ref = np.clip(np.floor(pos / 100.0).astype(np.int64), 0, np.array([9, 7]))
    np.testing.assert_array_equal(got, ref)


def _sense_numpy(s: Sensor, uav_cells: np.ndarray, tc: np.ndarray, u: np.ndarray):  # noqa: ANN202
    nx, ny = s.shape
    owner = np.repeat(np.arange(uav_cells.shape[0]), s._offsets.shape[0])
    allc = (uav_cells[:, None, :] + s._offsets[None, :, :]).reshape(-1, 2)
    ok = (allc[:, 0] >= 0) & (allc[:, 0] < nx) & (allc[:, 1] >= 0) & (allc[:, 1] < ny)
    owner, seen = owner[ok], allc[ok]
    same = (seen[:, 0] * ny + seen[:, 1])[:, None] == (tc[:, 0] * ny + tc[:, 1])[None, :]
    detected = np.where(same.any(axis=1), u[: seen.shape[0]] < s.p_d, u[: seen.shape[0]] < s.p_f)
    true_ids = np.flatnonzero(same[detected].any(axis=0)).astype(np.int64)
    return owner, seen, detected, true_ids


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_looks_and_detections_are_the_numpy_forms(radius: int) -> None:
    s = Sensor((9, 7), 0.9, 0.3, radius)
    rng = np.random.default_rng(radius)
    for _ in range(200):
        uav_cells = rng.integers(-1, 10, size=(int(rng.integers(1, 5)), 2))
        uav_cells[:, 1] = np.minimum(uav_cells[:, 1], 7)
        tc = rng.integers(0, 7, size=(int(rng.integers(0, 12)), 2))  # shared cells too
        owner, seen, has = footprint_looks(uav_cells, s._offsets, 9, 7, tc)
        u = rng.random(seen.shape[0])
        r_owner, r_seen, r_det, r_ids = _sense_numpy(s, uav_cells, tc, u)
        np.testing.assert_array_equal(owner, r_owner)
        np.testing.assert_array_equal(seen, r_seen)
        det = np.where(has, u < s.p_d, u < s.p_f)
        np.testing.assert_array_equal(det, r_det)
        np.testing.assert_array_equal(detected_targets(seen, det, tc), r_ids)


def test_sense_draws_one_number_per_look_in_order() -> None:
    s = Sensor((9, 7), 0.9, 0.05, 1)
    cells = np.array([[0, 0], [0, 0], [4, 3]])
    tc = np.array([[0, 1], [4, 3], [4, 3]])
    r = s.sense(5, cells, tc, np.random.default_rng(3))
    u = np.random.default_rng(3).random(4 + 4 + 9)
    _o, seen, det, ids = _sense_numpy(s, cells, tc, u)
    np.testing.assert_array_equal(r.obs.detected, det)
    np.testing.assert_array_equal(np.stack([r.obs.ix, r.obs.iy], axis=1), seen)
    np.testing.assert_array_equal(r.true_detections, ids)
    assert r.obs.step.tolist() == [5] * 17
