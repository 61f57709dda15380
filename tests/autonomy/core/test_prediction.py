"""Ring transition kernel and prediction (eqs. 19-24) and the prior report (§3.3.1)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autonomy.core import prediction as pr
from protocol.search import SearchConfig

CFG = SearchConfig()


def test_eq19_variance_closed_form_matches_the_sum() -> None:
    # delta^2 = dt^4/4 sum_{i=1}^m (2i-1)^2 xi = dt^4/12 m (4m^2-1) xi, dt = 250/10 = 25 s
    m, xi, sub = 10, 0.02, 25.0
    by_sum = sub**4 / 4 * sum((2 * i - 1) ** 2 for i in range(1, m + 1)) * xi
    assert pr.blur_variance_m2(250.0, m, xi) == pytest.approx(by_sum)
    assert pr.blur_variance_m2(250.0, 10, 1.0) == pytest.approx(390625 * 10 * 399 / 12)


def test_kernel_without_ring_is_the_cell_integrated_gaussian() -> None:
    # v = 0, m = 1, dt = 100 s: delta^2 = dt^4 * 1 * 3 * xi / 12 = 1e8 xi / 4; xi = 0.04 ->
    # delta = 1000 m = one cell. Centre cell: erf(0.5/sqrt 2)^2 = 0.146631 (eq. 23).
    cfg = dataclasses.replace(CFG, prediction_substeps=1, accel_noise_var=0.04)
    k = pr.transition_kernel(1000.0, 0.0, 100.0, cfg)
    c = k.shape[0] // 2
    assert k[c, c] == pytest.approx(0.14663149630841185, rel=1e-6)
    edge = 0.5 * (math.erf(1.5 / math.sqrt(2)) - math.erf(0.5 / math.sqrt(2)))
    assert k[c + 1, c] == pytest.approx(edge * math.erf(0.5 / math.sqrt(2)), rel=1e-6)


def test_kernel_is_a_normalised_symmetric_ring() -> None:
    # ballistic: radius v dt = 3 cells, small blur -> ring (Fig. 2b), empty centre
    cfg = dataclasses.replace(CFG, accel_noise_var=1e-5)
    k = pr.transition_kernel(1000.0, 4.0, 750.0, cfg)
    r = k.shape[0] // 2
    assert k.sum() == pytest.approx(1.0)
    assert np.array_equal(k, k[::-1, :]) and np.array_equal(k, k[:, ::-1])
    dx, dy = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    dist = np.hypot(dx, dy)
    assert k[r, r] < 1e-6
    assert k[dist > 4.5].sum() < 1e-3
    on_ring = k[(dist > 2.0) & (dist < 4.0)].sum()
    assert on_ring > 0.95
    # mean radius of the mass ~ v dt
    assert (k * dist).sum() == pytest.approx(3.0, abs=0.15)


def test_default_kernel_matches_the_target_variance_per_interval() -> None:
    k = pr.transition_kernel(1000.0, CFG.target_speed_mps, CFG.prediction_interval_s, CFG)
    r = k.shape[0] // 2
    d = np.arange(-r, r + 1)
    var_km2 = float((k.sum(axis=1) * d**2).sum())
    want = pr.displacement_variance_m2(4.0, 600.0, 3600.0) * 250.0 / 3600.0 / 1e6
    assert var_km2 == pytest.approx(want, rel=0.03)
    assert CFG.accel_noise_var == pytest.approx(
        pr.matched_accel_noise(4.0, 600.0, 250.0, 10, cell_m=1000.0), rel=0.01
    )


def test_displacement_variance_formula_against_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    n, v, tau, t_end = 20000, 4.0, 600.0, 1800.0
    th = rng.uniform(0, 2 * np.pi, n)
    t = np.zeros(n)
    x = np.zeros(n)
    while np.any(t < t_end):
        dt = np.minimum(rng.exponential(tau, n), t_end - t)
        x += v * np.cos(th) * dt
        t += dt
        th = rng.uniform(0, 2 * np.pi, n)  # uniform re-draw = heading change in [-180, 180]
    assert x.var() == pytest.approx(pr.displacement_variance_m2(v, tau, t_end), rel=0.05)


@settings(max_examples=30, deadline=None)
@given(
    nx=st.integers(1, 12),
    ny=st.integers(1, 12),
    seed=st.integers(0, 2**16),
    speed=st.floats(0.0, 6.0),
)
def test_predict_conserves_mass_with_reflecting_edges(nx: int, ny: int, seed: int,
                                                      speed: float) -> None:
    p = np.random.default_rng(seed).uniform(0, 1, (nx, ny))
    k = pr.transition_kernel(1000.0, speed, 250.0, CFG)
    q = pr.predict(p, k)
    assert q.sum() == pytest.approx(p.sum(), rel=1e-12)
    assert np.all(q >= 0)


def test_predict_away_from_edges_is_the_kernel() -> None:
    k = pr.transition_kernel(1000.0, 4.0, 250.0, CFG)
    r = k.shape[0] // 2
    p = np.zeros((40, 40))
    p[20, 20] = 0.3
    q = pr.predict(p, k)
    assert q.sum() == pytest.approx(0.3)
    assert q[20 - r : 20 + r + 1, 20 - r : 20 + r + 1] == pytest.approx(0.3 * k)


def test_predict_reflects_at_the_edge() -> None:
    # a mass in the corner cell: what crosses the edges is mirrored back
    k = pr.transition_kernel(1000.0, 4.0, 250.0, CFG)
    p = np.zeros((20, 20))
    p[0, 0] = 1.0
    q = pr.predict(p, k)
    assert q.sum() == pytest.approx(1.0)
    r = k.shape[0] // 2
    # folded kernel: cell (0, 0) gets the 4 quadrants' images of itself
    fold = k[r, r] + k[r - 1, r] + k[r, r - 1] + k[r - 1, r - 1]
    assert q[0, 0] == pytest.approx(fold)


def test_prior_without_prediction_is_the_stale_report() -> None:
    cfg = dataclasses.replace(CFG, use_prediction=False, prior_background_p=0.0, p_min=1e-12)
    xy = np.array([[20500.0, 30500.0], [60500.0, 10500.0]])
    p = pr.prior_from_report((80, 80), 1000.0, xy, 2000.0, 1800.0, cfg)
    assert p.sum() == pytest.approx(2.0, abs=1e-4)
    assert np.unravel_index(np.argmax(p), p.shape) in ((20, 30), (60, 10))
    # cell mass of a Gaussian of sigma 2 cells centred in a cell: erf(0.25/sqrt2)^2
    assert p[20, 30] == pytest.approx(math.erf(0.25 / math.sqrt(2)) ** 2, rel=1e-6)


def test_prior_with_prediction_spreads_as_the_model() -> None:
    cfg = dataclasses.replace(CFG, prior_background_p=0.0, p_min=1e-12)
    xy = np.array([[40500.0, 40500.0]])
    stale = pr.prior_from_report((80, 80), 1000.0, xy, 2000.0, 0.0, cfg)
    p = pr.prior_from_report((80, 80), 1000.0, xy, 2000.0, 1800.0, cfg)
    assert p.sum() == pytest.approx(1.0, abs=1e-6)
    d = np.arange(80) - 40
    var = float((p.sum(axis=1) * d**2).sum())
    var0 = float((stale.sum(axis=1) * d**2).sum())
    k = pr.transition_kernel(1000.0, 4.0, 250.0, cfg)
    r = k.shape[0] // 2
    kv = float((k.sum(axis=1) * np.arange(-r, r + 1) ** 2).sum())
    k2 = pr.transition_kernel(1000.0, 4.0, 50.0, cfg)  # 1800 = 7 * 250 + 50
    r2 = k2.shape[0] // 2
    kv2 = float((k2.sum(axis=1) * np.arange(-r2, r2 + 1) ** 2).sum())
    assert var == pytest.approx(var0 + 7 * kv + kv2, rel=1e-3)
    assert p.max() < stale.max()


def test_prior_ring_for_ballistic_targets() -> None:
    # One interval covering the whole delay and no blur: the ring of Fig. 2b.
    cfg = dataclasses.replace(CFG, prediction_interval_s=1800.0, accel_noise_var=0.0,
                              prior_background_p=0.0, p_min=1e-12)
    p = pr.prior_from_report((80, 80), 1000.0, np.array([[40500.0, 40500.0]]), 500.0,
                             1800.0, cfg)
    assert p[40, 40] < 0.1 * p.max()
    ix, iy = np.unravel_index(np.argmax(p), p.shape)
    assert math.hypot(ix - 40, iy - 40) == pytest.approx(7.2, abs=1.0)


def test_prior_is_clamped_and_floored() -> None:
    p = pr.prior_from_report((10, 10), 1000.0, np.array([[5500.0, 5500.0]] * 3), 0.0, 0.0,
                             dataclasses.replace(CFG, use_prediction=False))
    assert p.max() == CFG.p_max  # 3 targets in one cell clamp below 1
    assert p.min() == pytest.approx(CFG.prior_background_p)
    far = pr.prior_from_report((10, 10), 1000.0, np.array([[-1e7, 5500.0]]), 10.0, 0.0, CFG)
    # a report far outside the area puts its target in the nearest edge cell
    assert np.unravel_index(np.argmax(far), far.shape) == (0, 5)
    assert far[0, 5] == CFG.p_max


def test_per_target_spreads_sum_to_the_prior() -> None:
    """spreads_from_report is prior_from_report per target: each spread sums to 1 and
    together (plus the background) they are the prior."""
    cfg = SearchConfig()
    report = np.array([[5_500.0, 7_200.0], [12_000.0, 3_000.0], [-4_000.0, 9_000.0]])
    sp = pr.spreads_from_report((20, 15), 1000.0, report, 1500.0, 1800.0, cfg)
    assert sp.shape == (3, 20, 15)
    np.testing.assert_allclose(sp.sum(axis=(1, 2)), 1.0)
    prior = pr.prior_from_report((20, 15), 1000.0, report, 1500.0, 1800.0, cfg)
    np.testing.assert_allclose(np.clip(sp.sum(axis=0) + cfg.prior_background_p, cfg.p_min,
                                       cfg.p_max), prior, rtol=1e-9, atol=1e-12)


def test_predict_writes_into_out_and_refuses_a_wrong_one() -> None:
    """``out`` receives the same values as a new array would (compiled 1-D and 2-D paths
    and scipy's); one of the wrong shape, dtype or layout is a MapError, written to not at
    all."""
    from autonomy.errors import MapError

    cfg = SearchConfig()
    p = np.random.default_rng(4).random((2, 9, 7))
    kernels = [pr.step_kernel(1000.0, 25.0, cfg),
               pr.transition_kernel(1000.0, cfg.target_speed_mps, 250.0, cfg),
               np.array([0.2, 0.5, 0.3])]
    for k in kernels:
        out = np.empty((3, 9, 7))
        got = pr.predict(p, k, out=out[1:])
        assert np.shares_memory(got, out) and np.array_equal(out[1:], pr.predict(p, k))
    for bad in (np.empty((2, 9, 6)), np.empty((2, 9, 7), dtype=np.float32),
                np.empty((2, 7, 9)).transpose(0, 2, 1)):
        keep = bad.copy()
        with pytest.raises(MapError, match="out"):
            pr.predict(p, kernels[0], out=bad)
        assert np.array_equal(bad, keep, equal_nan=True)
