"""The compiled map filters give scipy's very bits (``autonomy.core.kernels``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from autonomy.core.kernels import separable_reflect, spread8
from autonomy.core.prediction import evidence_kernel, predict, step_kernel
from protocol.mission import resolve_mission

N8 = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.float64) / 8.0


def _kernels() -> list[np.ndarray]:
    mission = resolve_mission("paper")
    sc, se = mission.scenario, mission.search
    return [step_kernel(sc.cell_m, sc.step_s, se), evidence_kernel(sc.cell_m, sc.step_s, se),
            np.array([1.0]), np.array([0.25, 0.5, 0.25]),
            np.array([0.05, 0.1, 0.2, 0.3, 0.2, 0.1, 0.05])]


@pytest.mark.parametrize("shape", [(11, 80, 80), (1, 160, 160), (3, 7, 5), (2, 4, 3),
                                   (1, 1, 1), (2, 1, 9)])
def test_separable_reflect_is_scipy_to_the_bit(shape: tuple[int, int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    p = rng.random(shape) ** 3  # a wide range of magnitudes
    p[0, 0, 0] = 0.0
    for h in _kernels():
        ref = ndimage.correlate1d(ndimage.correlate1d(p, h, axis=-1, mode="reflect"), h,
                                  axis=-2, mode="reflect")
        got = separable_reflect(p, h)
        assert got.shape == ref.shape
        assert np.array_equal(got, ref), (shape, h.shape, float(np.abs(got - ref).max()))


def test_predict_uses_it_for_maps_and_stacks_and_keeps_scipy_for_the_rest() -> None:
    rng = np.random.default_rng(3)
    h = _kernels()[0]
    one = rng.random((20, 30))
    ref = ndimage.correlate1d(ndimage.correlate1d(one, h, axis=-1, mode="reflect"), h,
                              axis=-2, mode="reflect")
    assert np.array_equal(predict(one, h), ref)
    stack = rng.random((2, 3, 20, 30))
    assert np.array_equal(predict(stack, h)[1, 2], predict(stack[1, 2], h))
    skew = np.array([0.2, 0.5, 0.3])  # not symmetric: scipy's own path
    ref = ndimage.correlate1d(ndimage.correlate1d(one, skew, axis=-1, mode="reflect"), skew,
                              axis=-2, mode="reflect")
    assert np.array_equal(predict(one, skew), ref)


@pytest.mark.parametrize("shape", [(80, 80), (1, 1), (1, 7), (5, 2), (33, 17)])
def test_spread8_is_scipy_to_the_bit(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    s = rng.random(shape) * rng.integers(0, 2, shape)  # zeros among the values
    for g, e in ((0.5, 0.1), (0.0, 0.0), (1.0, 0.05), (0.3, 0.9)):
        inflow = ndimage.convolve(s, N8, mode="constant", cval=0.0)
        ref = (1.0 - e) * ((1.0 - g) * s + g * inflow)
        assert np.array_equal(spread8(s, g, e), ref), (shape, g, e)


def test_non_contiguous_input_is_read_as_its_values() -> None:
    rng = np.random.default_rng(5)
    base = rng.random((40, 60))
    view = base[::2, ::3]
    h = _kernels()[0]
    assert np.array_equal(separable_reflect(view[None], h)[0],
                          separable_reflect(np.ascontiguousarray(view)[None], h)[0])
    assert np.array_equal(spread8(view, 0.5, 0.1), spread8(view.copy(), 0.5, 0.1))


def _conflicts_numpy(q: np.ndarray, table: np.ndarray, r: int, nn: np.ndarray, ax0: np.ndarray,
                     ay0: np.ndarray, x1: np.ndarray, y1: np.ndarray) -> np.ndarray:
    """The numpy form of ``PeerLegs.conflicts`` (the reference of the compiled loop)."""
    m = np.minimum(np.maximum(nn + np.array([[0], [1], [2]]), 0), q.shape[1] - 2)  # (3, C)
    b0, b1 = q[:, m], q[:, m + 1]  # (P, 3, C, 2)
    w = 2 * r + 1
    rx = ax0 - b0[..., 0] + r
    ry = ay0 - b0[..., 1] + r
    ok = (rx >= 0) & (rx < w) & (ry >= 0) & (ry < w)
    mv = ((x1 - ax0 + 1) * 3 + (y1 - ay0 + 1)) * 9
    idx = ((mv + (b1[..., 0] - b0[..., 0] + 1) * 3 + (b1[..., 1] - b0[..., 1] + 1)) * w
           + np.where(ok, rx, 0)) * w + np.where(ok, ry, 0)
    return np.sum(ok & table[idx], axis=(0, 1))


@pytest.mark.parametrize("clear", [0.5, 1.0, 1.5, 2.3])
def test_leg_conflicts_count_as_the_numpy_form(clear: float) -> None:
    from autonomy.core.kernels import leg_conflicts
    from autonomy.core.separation import _conflict_table

    rng = np.random.default_rng(int(clear * 10))
    table, r = _conflict_table(clear)
    n_h = 6
    for n_peers in (1, 3, 12):
        # peers: random walks of one move a step near the origin
        steps = rng.integers(-1, 2, size=(n_peers, n_h + 2, 2))
        q = np.cumsum(steps, axis=1) + rng.integers(-4, 5, size=(n_peers, 1, 2))
        c = 500
        x0, y0 = rng.integers(-6, 7, c), rng.integers(-6, 7, c)
        x1, y1 = x0 + rng.integers(-1, 2, c), y0 + rng.integers(-1, 2, c)
        nn = rng.integers(0, n_h, c)
        got = leg_conflicts(q, table, r, nn, x0, y0, x1, y1)
        ref = _conflicts_numpy(q, table, r, nn, x0, y0, x1, y1)
        assert np.array_equal(got, ref)
        assert ref.sum() > 0  # the draw does meet the peers
