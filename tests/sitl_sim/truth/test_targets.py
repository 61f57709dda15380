"""Ground-truth targets: reflection, staying in the area, Poisson heading changes, report."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_sim.errors import SimError
from sitl_sim.truth.targets import Targets, intelligence_report


def _one(x: float, y: float, course_deg: float, speed: float, area=(1000.0, 1000.0)) -> Targets:
    return Targets(
        np.array([[x, y]]),
        np.array([np.deg2rad(course_deg)]),
        np.array([speed]),
        area,
        heading_change_mean_s=1e12,  # effectively never
        heading_change_max_rad=np.pi,
        rng=np.random.default_rng(0),
    )


def test_reflects_at_east_wall_exactly() -> None:
    t = _one(900.0, 500.0, 90.0, 10.0)  # heading east at 10 m/s
    t.advance(15.0, np.random.default_rng(1))  # 150 m: 100 to the wall, 50 back
    np.testing.assert_allclose(t.pos_m[0], [950.0, 500.0], atol=1e-9)
    assert np.rad2deg(t.course_rad[0]) == pytest.approx(270.0)  # now heading west


def test_reflects_in_corner_diagonally() -> None:
    t = _one(990.0, 990.0, 45.0, np.sqrt(2) * 20.0)  # NE, 20 m/s per axis
    t.advance(1.0, np.random.default_rng(1))  # 20 m per axis: 10 to the walls, 10 back
    np.testing.assert_allclose(t.pos_m[0], [990.0, 990.0], atol=1e-9)
    assert np.rad2deg(t.course_rad[0]) == pytest.approx(225.0)  # SW


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), dt=st.floats(0.1, 500.0))
def test_stays_in_area(seed: int, dt: float) -> None:
    rng = np.random.default_rng(seed)
    area = (5000.0, 3000.0)
    t = Targets.random(20, area, rng, speed_mps=(3.0, 50.0), heading_change_mean_s=100.0)
    for _ in range(20):
        t.advance(dt, rng)
        assert np.all(t.pos_m >= 0.0)
        assert np.all(t.pos_m[:, 0] <= area[0]) and np.all(t.pos_m[:, 1] <= area[1])
        cells = t.cells(1000.0, (5, 3))
        assert cells[:, 0].max() <= 4 and cells[:, 1].max() <= 2 and cells.min() >= 0
    # speed is constant: reflection and heading changes only turn the target
    assert np.all((t.speed_mps >= 3.0) & (t.speed_mps <= 50.0))


def test_heading_changes_are_poisson() -> None:
    rng = np.random.default_rng(7)
    n, mean_s, total_s = 400, 600.0, 36_000.0
    t = Targets.random(n, (80_000.0, 80_000.0), rng, heading_change_mean_s=mean_s)
    for _ in range(int(total_s / 25.0)):
        t.advance(25.0, rng)
    counts = t.n_heading_changes
    lam = total_s / mean_s  # 60 expected changes per target
    assert counts.mean() == pytest.approx(lam, rel=0.03)  # s.e. of the mean ~ 0.65%
    # Poisson: variance equals the mean (dispersion index within sampling error)
    assert counts.var(ddof=1) / counts.mean() == pytest.approx(1.0, abs=0.2)


def test_heading_change_angles_uniform_in_range() -> None:
    rng = np.random.default_rng(3)
    # slow targets far from the walls: every course change is a Poisson change
    t = Targets.random(1, (1e9, 1e9), rng, speed_mps=(0.0, 0.0), heading_change_mean_s=1.0,
                       heading_change_max_deg=30.0)
    turns = []
    for _ in range(3000):
        before = t.course_rad.copy()
        n0 = t.n_heading_changes.copy()
        t.advance(0.5, rng)
        if t.n_heading_changes[0] - n0[0] == 1:
            d = (t.course_rad[0] - before[0] + np.pi) % (2 * np.pi) - np.pi
            turns.append(np.rad2deg(d))
    turns = np.array(turns)
    assert turns.size > 500
    assert np.all(np.abs(turns) <= 30.0 + 1e-9)
    assert turns.mean() == pytest.approx(0.0, abs=2.0)
    assert turns.std() == pytest.approx(30.0 / np.sqrt(3.0), rel=0.1)


def test_deterministic_from_rng() -> None:
    def go(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        t = Targets.random(10, (80_000.0, 80_000.0), rng)
        for _ in range(200):
            t.advance(25.0, rng)
        return t.pos_m.copy()

    np.testing.assert_array_equal(go(5), go(5))
    assert not np.array_equal(go(5), go(6))


def test_report_error_and_clipping() -> None:
    rng = np.random.default_rng(11)
    area = (80_000.0, 80_000.0)
    t = Targets.random(4000, area, rng)
    rep = intelligence_report(t, 2000.0, rng)
    assert rep.shape == t.pos_m.shape
    assert np.all(rep >= 0.0) and np.all(rep <= 80_000.0)
    inner = np.all((t.pos_m > 10_000.0) & (t.pos_m < 70_000.0), axis=1)
    err = rep[inner] - t.pos_m[inner]
    assert err.std(axis=0) == pytest.approx([2000.0, 2000.0], rel=0.05)
    assert np.abs(err.mean(axis=0)).max() < 150.0
    np.testing.assert_array_equal(intelligence_report(t, 0.0, rng), t.pos_m)


def test_bad_inputs() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(SimError):
        Targets(np.array([[-1.0, 0.0]]), np.zeros(1), np.ones(1), (10.0, 10.0),
                heading_change_mean_s=1.0, heading_change_max_rad=1.0, rng=rng)
    t = Targets.random(1, (10.0, 10.0), rng)
    with pytest.raises(SimError):
        t.advance(-1.0, rng)
