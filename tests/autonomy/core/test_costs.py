"""Performance-index terms (eqs. 26-34) against hand-worked values."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autonomy.core import costs
from protocol.search import SearchConfig

CFG = SearchConfig()


def test_entropy_eq26_hand_values() -> None:
    assert costs.entropy_bits(0.5) == pytest.approx(1.0)
    # H(0.25) = -0.25 log2 0.25 - 0.75 log2 0.75 = 0.5 + 0.311278
    assert costs.entropy_bits(0.25) == pytest.approx(0.8112781244591328)
    # z = 0 at p = 0 and p = 1 (eq. 26's second case), no NaN
    assert costs.entropy_bits(np.array([0.0, 1.0])).tolist() == [0.0, 0.0]


def test_posteriors_eq7_hand_values() -> None:
    p_det, post1, post0 = costs.posteriors(0.2, 0.9, 0.05)
    assert p_det == pytest.approx(0.9 * 0.2 + 0.05 * 0.8)  # 0.22
    assert post1 == pytest.approx(0.18 / 0.22)  # 0.818181...
    assert post0 == pytest.approx(0.02 / 0.78)  # 0.025641...


def test_expected_entropy_reduction_eq27_hand_value() -> None:
    # p = 0.5: P(b=1) = 0.475, p+ = 0.45/0.475 = 0.947368, p- = 0.05/0.525 = 0.095238,
    # H(p+) = 0.297472, H(p-) = 0.453716 -> 1 - 0.475*0.297472 - 0.525*0.453716 = 0.620500
    assert costs.expected_entropy_reduction(0.5, 0.9, 0.05) == pytest.approx(0.6204996036901913)
    # uninformative sensor: no information
    assert costs.expected_entropy_reduction(0.3, 0.4, 0.4) == pytest.approx(0.0, abs=1e-12)
    # never negative, largest for uncertain cells
    p = np.linspace(0.0, 1.0, 101)
    g = costs.expected_entropy_reduction(p, 0.9, 0.05)
    assert np.all(g >= 0) and g[0] == 0 and g[-1] == 0
    assert 0.2 < p[np.argmax(g)] < 0.8


def test_discovery_eq28_and_coop_eq29() -> None:
    assert costs.discovery(0.2, 0.9, 0.05) == pytest.approx(0.85 * 0.2 + 0.05)  # 0.22
    assert costs.discovery(0.0, 0.9, 0.05) == pytest.approx(0.05)
    assert costs.pheromone_coop(np.array([0.9]), np.array([0.4]))[0] == pytest.approx(0.5)


def _force(pi, hi, pj, hj, cfg=CFG):
    return costs.competition_force(
        np.array(pi, float), np.array(hi), np.array([pj], float), np.array([hj]), cfg
    )


def test_competition_force_eq30_both_conditions() -> None:
    cfg = dataclasses.replace(CFG, apf_k=1.0, apf_decay_per_m=5e-4, apf_range_m=5000.0)
    # j 2 km straight ahead, same heading: both conditions hold.
    # F = k exp(-alpha rho) u_ji = exp(-1) * (0, -1)
    f = _force((0, 0), 0, (0, 2000), 0, cfg)
    assert f == pytest.approx(np.array([0.0, -math.exp(-1.0)]))
    # j behind i: condition 1 (forward sector) fails
    assert np.all(_force((0, 0), 0, (0, -2000), 0, cfg) == 0)
    # j ahead but heading east (90 deg > alpha_th = 45 deg): condition 2 fails
    assert np.all(_force((0, 0), 0, (0, 2000), 2, cfg) == 0)
    # heading difference of 45 deg is inside alpha_th
    assert np.any(_force((0, 0), 0, (0, 2000), 1, cfg) != 0)
    # beyond R: condition 1 fails
    assert np.all(_force((0, 0), 0, (0, 6000), 0, cfg) == 0)
    # outside the +-60 deg sector (j at 90 deg to the right)
    assert np.all(_force((0, 0), 0, (2000, 0), 0, cfg) == 0)
    # inside the sector at 45 deg
    assert np.any(_force((0, 0), 0, (1500, 1500), 0, cfg) != 0)


def test_competition_force_at_rho_zero_uses_larger_k() -> None:
    cfg = dataclasses.replace(CFG, apf_k=1.0, apf_k_collision=3.0)
    # same cell, headings N and NE: along u_N - u_NE, magnitude k_collision
    f = _force((0, 0), 0, (0, 0), 1, cfg)
    assert np.hypot(*f) == pytest.approx(3.0)
    d = costs.UNIT_DIRS[0] - costs.UNIT_DIRS[1]
    assert f == pytest.approx(3.0 * d / np.linalg.norm(d))
    # same cell, same heading: the lower id yields right (east for a north-bound UAV),
    # the higher id left, so the pair separates
    assert _force((0, 0), 0, (0, 0), 0, cfg) == pytest.approx(np.array([3.0, 0.0]))
    left = costs.competition_force(np.zeros(2), np.array(0), np.zeros((1, 2)), np.array([0]),
                                   cfg, np.array([-1.0]))
    assert left == pytest.approx(np.array([-3.0, 0.0]))


def test_resultant_force_eq31_is_the_sum() -> None:
    pj = np.array([[0.0, 2000.0], [1000.0, 1000.0]])
    hj = np.array([0, 0])
    both = costs.competition_force(np.zeros(2), np.array(0), pj, hj, CFG)
    one = [costs.competition_force(np.zeros(2), np.array(0), pj[k : k + 1], hj[k : k + 1], CFG)
           for k in range(2)]
    assert both == pytest.approx(one[0] + one[1])


def test_competition_value_eq32_hand_values() -> None:
    f = np.array([0.0, -math.exp(-1.0)])  # pointing south, |F| = e^-1
    # move south: beta = 0 -> exp(gamma0 |F|) = exp(e^-1) = 1.444668
    assert costs.competition_value(f, np.array(4), CFG) == pytest.approx(1.444667861009766)
    # move north: beta = pi -> cos(pi/2) = 0 -> 1
    assert costs.competition_value(f, np.array(0), CFG) == pytest.approx(1.0)
    # move NE: beta = 135 deg -> exp(e^-1 cos(67.5 deg)) = 1.151173
    assert costs.competition_value(f, np.array(1), CFG) == pytest.approx(1.1511729363578795)
    # no force: 1
    assert costs.competition_value(np.zeros(2), np.array(3), CFG) == pytest.approx(1.0)


def test_competition_penalty_is_eq32_shifted_to_its_maximum() -> None:
    f = np.array([0.0, -math.exp(-1.0)])
    top = math.exp(math.exp(-1.0))  # exp(gamma0 |F|) = 1.444668
    assert costs.competition_penalty(f, np.array(4), CFG) == pytest.approx(0.0)
    assert costs.competition_penalty(f, np.array(0), CFG) == pytest.approx(1.0 - top)
    assert costs.competition_penalty(f, np.array(1), CFG) == pytest.approx(1.1511729363578795
                                                                           - top)
    assert costs.competition_penalty(np.zeros(2), np.array(3), CFG) == pytest.approx(0.0)


def test_weighted_sums_eq33_eq34() -> None:
    cfg = dataclasses.replace(CFG, lambda_entropy=2.0, lambda_target=3.0, lambda_coop=5.0)
    jc = costs.coop_value(0.4, 1.5, 0.25)  # 0.25*0.4 + 0.75*1.5 = 1.225
    assert jc == pytest.approx(1.225)
    assert costs.total_value(0.1, 0.2, jc, cfg) == pytest.approx(0.2 + 0.6 + 6.125)


def test_cell_gain_maps_split_the_index() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, (4, 5))
    s_a, s_r = rng.uniform(0, 1, (4, 5)), rng.uniform(0, 1, (4, 5))
    info, coop, rep = costs.cell_gain_maps(p, s_a, s_r, CFG)
    want = CFG.lambda_entropy * costs.expected_entropy_reduction(p, CFG.p_d, CFG.p_f)
    want += CFG.lambda_target * costs.discovery(p, CFG.p_d, CFG.p_f)
    assert info == pytest.approx(want)
    assert coop == pytest.approx(CFG.lambda_coop * CFG.alpha_coop * (s_a - s_r))
    assert rep == pytest.approx(np.minimum(coop, 0.0))
