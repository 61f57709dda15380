"""The per-target belief: eq. 7 per component against brute-force Bayes, renormalisation,
hand-over, prediction, and the sum map."""

from __future__ import annotations

import numpy as np
import pytest

from autonomy.core.belief import TargetBelief, likelihood_factors
from autonomy.core.prediction import predict, step_kernel, transition_kernel
from autonomy.errors import MapError
from protocol.search import SearchConfig

CFG = SearchConfig()
L_MISS = (1 - CFG.p_d) / (1 - CFG.p_f)
L_DET = CFG.p_d / CFG.p_f


def _belief(seed: int = 0, k: int = 2, shape=(6, 5)) -> TargetBelief:
    rng = np.random.default_rng(seed)
    return TargetBelief.from_spreads(rng.uniform(0.1, 1.0, (k, *shape)),
                                     np.full(shape, 1e-3), rng.uniform(0.3, 1.0, k))


def _brute(w: float, q: np.ndarray, f: np.ndarray) -> tuple[float, np.ndarray]:
    """One target: enumerate "at each cell" and "gone", weigh by the looks, normalise."""
    post = np.append((w * q * f).ravel(), 1 - w)
    post /= post.sum()
    w2 = 1 - post[-1]
    return w2, (post[:-1] / w2).reshape(q.shape)


def test_each_component_is_exact_bayes_for_its_target() -> None:
    b = _belief()
    f = np.ones(b.shape)
    f[2, 3] = L_MISS**2  # two misses
    f[4, 1] = L_DET      # a detection
    f[0, 0] = L_MISS
    ref = [_brute(float(b.w[j]), b.q[j], f) for j in range(2)]
    b.observe(f)
    for j, (w2, q2) in enumerate(ref):
        assert b.w[j] == pytest.approx(w2, rel=1e-12)
        np.testing.assert_allclose(b.q[j], q2, rtol=1e-12)
        assert b.q[j].sum() == pytest.approx(1.0, abs=1e-12)


def test_a_miss_renormalises_the_spread_and_lowers_the_weight() -> None:
    shape = (4, 4)
    q = np.zeros((1, *shape))
    q[0, :2, :] = 1.0  # the target is in the left half
    b = TargetBelief.from_spreads(q, np.zeros(shape), [0.5])
    f = np.ones(shape)
    f[0, :] = 1e-300  # the first column searched by a perfect sensor
    b.observe(f)
    # half of the spread searched, nothing seen: w = 0.5 * 0.5 / (1 - 0.5 * 0.5), and the
    # unsearched half holds the whole spread (each cell's share doubles)
    assert b.w[0] == pytest.approx(1 / 3, rel=1e-9)
    np.testing.assert_allclose(b.q[0, 1, :], 0.25, rtol=1e-9)


def test_on_a_one_cell_spread_it_is_the_cim_eq7() -> None:
    shape = (3, 3)
    q = np.zeros((1, *shape))
    q[0, 1, 1] = 1.0
    w0 = 0.2
    b = TargetBelief.from_spreads(q, np.full(shape, w0), [w0])
    f = np.ones(shape)
    f[1, 1] = L_DET
    b.observe(f)
    eq7 = 0.9 * w0 / (0.9 * w0 + 0.05 * (1 - w0))
    assert b.w[0] == pytest.approx(eq7, rel=1e-12)
    assert b.lam[1, 1] == pytest.approx(eq7, rel=1e-12)  # the background: eq. 7 per cell
    assert b.lam[0, 0] == pytest.approx(w0)


def test_the_planner_map_is_the_sum_of_the_components() -> None:
    b = _belief(3)
    np.testing.assert_allclose(b.p_map(), b.w[0] * b.q[0] + b.w[1] * b.q[1] + b.lam)
    assert b.expected_unfound() == pytest.approx(b.w.sum() + b.lam.sum())


def test_hand_over_takes_the_whole_spread_down_in_proportion() -> None:
    # target 0 spread around (2, 2), target 1 mostly elsewhere
    sp = np.full((2, 6, 5), 0.01)
    sp[0, 1:4, 1:4] = 1.0
    sp[1, 4:, :] = 1.0
    b = TargetBelief.from_spreads(sp, np.full((6, 5), 1e-3), np.array([0.9, 0.8]))
    before = b.copy()
    pi = b.responsibilities(2, 2)
    r = b.hand_over(2, 2)
    assert r.sum() == pytest.approx(1.0)
    assert r[:2] == pytest.approx(pi / (pi.sum() + before.lam[2, 2]))
    assert r[0] > 0.9
    # target 0 was found: its weight goes almost entirely, on every cell of its spread
    assert b.w[0] == pytest.approx((1 - r[0]) * before.w[0] * (1 - before.q[0, 2, 2])
                                   / (1 - pi[0]))
    assert b.w[0] < 0.1 * before.w[0]
    far = before.q[0] > 0
    far[2, 2] = False
    assert np.all(b.w[0] * b.q[0][far] < 0.2 * (before.w[0] * before.q[0])[far])
    assert b.q[0, 2, 2] == 0.0 and b.q[0].sum() == pytest.approx(1.0)
    # the other target is only told it is not at (2, 2)
    assert b.w[1] == pytest.approx((1 - r[1]) * before.w[1] * (1 - before.q[1, 2, 2])
                                   / (1 - pi[1]))
    assert b.lam[2, 2] == pytest.approx(before.lam[2, 2] * (1 - r[2]))


def test_prediction_keeps_every_spread_whole() -> None:
    b = _belief(2, shape=(20, 20))
    kernel = transition_kernel(1000.0, CFG.target_speed_mps, 25.0, CFG)
    for _ in range(30):
        b.predict(kernel)
    assert np.allclose(b.q.sum(axis=(1, 2)), 1.0)
    assert np.all(b.lam <= 1.0) and np.all(b.lam >= 0.0)


@pytest.mark.parametrize("n_targets", [0, 1, 3])
def test_prediction_is_the_plain_numpy_steps_for_either_kernel(n_targets: int) -> None:
    """The fused compiled prediction (a symmetric 1-D kernel) and the 2-D kernel's path give
    what predicting, renormalising and clipping one after the other gives, to the bit."""
    for kernel in (step_kernel(1000.0, 25.0, CFG),
                   transition_kernel(1000.0, CFG.target_speed_mps, 25.0, CFG)):
        b = _belief(n_targets, k=n_targets, shape=(20, 17))
        b.lam = b.lam * 40.0  # some background above 1 before the clip
        q = predict(b.q, kernel)
        q = q * (1.0 / q.sum(axis=(1, 2), keepdims=True))
        lam = np.clip(predict(b.lam, kernel), 0.0, 1.0)
        b.predict(kernel)
        assert np.array_equal(b.q, q) and np.array_equal(b.lam, lam), kernel.shape
        assert b.q.shape == (n_targets, 20, 17)


def _observe_numpy(b: TargetBelief, flat: np.ndarray, f: np.ndarray) -> None:
    """:meth:`TargetBelief.observe_cells` as plain numpy steps (the compiled fold's
    reference)."""
    g = f - 1.0
    keep = g != 0.0
    flat, f, g = flat[keep], f[keep], g[keep]
    q = b.q.reshape(b.q.shape[0], b.lam.size)
    qx = q[:, flat]
    s = qx @ g
    z = 1.0 + b.w * s
    b.w = np.clip(b.w * (1.0 + s) / z, 0.0, 1.0)
    q[:, flat] = qx * f
    b.q *= (1.0 / (1.0 + s))[:, None, None]
    lam = b.lam.reshape(-1)
    lam_x = lam[flat]
    lam[flat] = lam_x * f / (1.0 + lam_x * g)


@pytest.mark.parametrize("k", [0, 1, 4])
def test_the_compiled_fold_is_the_numpy_steps_to_the_bit(k: int) -> None:
    rng = np.random.default_rng(20 + k)
    b = _belief(k, k=k, shape=(12, 9))
    ref = b.copy()
    for _ in range(30):
        flat = np.sort(rng.choice(b.lam.size, int(rng.integers(1, 20)), replace=False))
        f = rng.choice([L_MISS, L_DET, 1.0, 40.0, 0.3], flat.size)  # 1.0: no change there
        b.observe_cells(flat, f)
        _observe_numpy(ref, flat, f)
        assert np.array_equal(b.q, ref.q) and np.array_equal(b.w, ref.w)
        assert np.array_equal(b.lam, ref.lam)


def test_bad_factors_are_refused_before_anything_changes() -> None:
    b = _belief(3, shape=(6, 5))
    before = b.copy()
    for bad in (np.nan, np.inf, 0.0, -1.0):
        with pytest.raises(MapError, match="finite and > 0"):
            b.observe_cells(np.array([0, 3, 7]), np.array([L_MISS, bad, L_DET]))
        assert np.array_equal(b.q, before.q) and np.array_equal(b.w, before.w)
        assert np.array_equal(b.lam, before.lam)


def test_factors_from_canonical_looks_are_bit_identical_in_any_arrival_order() -> None:
    rng = np.random.default_rng(4)
    ix = rng.integers(0, 6, 50)
    iy = rng.integers(0, 5, 50)
    lr = np.log(rng.choice([L_MISS, L_DET, 40.0], 50))
    order = np.lexsort((lr, iy, ix))
    a = likelihood_factors((6, 5), ix[order], iy[order], lr[order])
    perm = rng.permutation(50)
    order2 = np.lexsort((lr[perm], iy[perm], ix[perm]))
    b = likelihood_factors((6, 5), ix[perm][order2], iy[perm][order2], lr[perm][order2])
    assert a.tobytes() == b.tobytes()


def test_bad_beliefs_and_factors_are_refused() -> None:
    with pytest.raises(MapError):
        TargetBelief(np.ones((1, 2, 2)), np.ones(1), np.zeros((2, 2)))  # spread sums to 4
    with pytest.raises(MapError):
        TargetBelief.from_spreads(np.zeros((1, 2, 2)), np.zeros((2, 2)))
    b = _belief()
    with pytest.raises(MapError):
        b.observe(np.zeros(b.shape))
    with pytest.raises(MapError):
        b.observe(np.full(b.shape, np.nan))


def test_hand_over_of_an_unconfirmed_detection_takes_only_its_cell() -> None:
    b = _belief(4)
    before = b.copy()
    r = b.hand_over(2, 2, found=False)
    np.testing.assert_allclose(r[:-1], before.responsibilities(2, 2))
    np.testing.assert_allclose(b.w, before.w * (1 - before.q[:, 2, 2]))
    assert b.p_map()[2, 2] == 0.0
    keep = np.ones(b.shape, dtype=bool)
    keep[2, 2] = False
    np.testing.assert_allclose(b.p_map()[keep], before.p_map()[keep], rtol=1e-12)


def test_observe_cells_is_observe_and_refuses_bad_factors_unchanged() -> None:
    """The looked-at cells' form gives the whole-map form's very bits; factors that are not
    finite and > 0 are refused with a MapError and leave the belief as it was."""
    a, b = _belief(3), _belief(3)
    f = np.ones(a.shape)
    f[1, 2], f[4, 0] = 0.3, 5.0
    a.observe(f)
    b.observe_cells(np.array([1 * 5 + 2, 4 * 5 + 0]), np.array([0.3, 5.0]))
    assert np.array_equal(a.q, b.q) and np.array_equal(a.w, b.w)
    assert np.array_equal(a.lam, b.lam)
    before = b.copy()
    for bad in (np.array([np.nan]), np.array([0.0]), np.array([-1.0]), np.array([np.inf])):
        with pytest.raises(MapError):
            b.observe_cells(np.array([3]), bad)
    assert np.array_equal(b.q, before.q) and np.array_equal(b.w, before.w)
    assert np.array_equal(b.lam, before.lam)
