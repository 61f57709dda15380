"""The CIM on the per-target belief (``belief = "targets"``): the prior from the report's
spreads, confirmation by a second look, false alarms, hand-over of the whole spread, the
confirmed targets' tracks, prediction on every step, and determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autonomy.core.cim import CIM
from autonomy.core.observations import Observations
from autonomy.core.prediction import (
    kernel_variance_m2,
    predict,
    prior_from_report,
    spreads_from_report,
    step_kernel,
    transition_kernel,
)
from autonomy.errors import ObservationError
from protocol.search import SearchConfig

# the defaults (targets belief, prediction on every step), with two looks enough to confirm
CFG = SearchConfig(confirm_p=0.5)
SHAPE = (20, 20)
CELL_M = 1000.0
STEP_S = 25.0


def obs(step: int, looks: list[tuple[int, int, int, bool]]) -> Observations:
    """looks: (uav, ix, iy, detected)"""
    k = len(looks)
    a = np.array([lk[:3] for lk in looks], dtype=np.int64).reshape(k, 3)
    return Observations(np.full(k, step, dtype=np.int64), a[:, 0].copy(), a[:, 1].copy(),
                        a[:, 2].copy(), np.array([lk[3] for lk in looks], dtype=bool))


def make(cfg: SearchConfig = CFG, xy=((5500.0, 5500.0), (15500.0, 14500.0)),
         sigma_m: float = 4000.0) -> CIM:
    rep = (SHAPE, CELL_M, np.array(xy), sigma_m, 0.0, cfg)
    return CIM(SHAPE, cfg, cell_m=CELL_M, step_s=STEP_S, prior_p=prior_from_report(*rep),
               spreads=spreads_from_report(*rep))


def test_defaults_are_the_targets_belief_with_prediction_on_every_step() -> None:
    m = make()
    assert m.belief is not None and m.belief.q.shape == (2, *SHAPE)
    assert m.pred_every_steps == 1 and m.kernel is not None and m.kernel.ndim == 1
    # the planner's map is the report's prior map (the sum of the components)
    rep = (SHAPE, CELL_M, np.array(((5500.0, 5500.0), (15500.0, 14500.0))), 4000.0, 0.0, CFG)
    np.testing.assert_allclose(m.p, prior_from_report(*rep), rtol=1e-12)


def test_the_step_kernel_spreads_as_the_interval_jump_does() -> None:
    k1 = step_kernel(CELL_M, STEP_S, CFG)
    jump = transition_kernel(CELL_M, CFG.target_speed_mps, CFG.prediction_interval_s, CFG)
    m = round(CFG.prediction_interval_s / STEP_S)
    assert m * kernel_variance_m2(np.outer(k1, k1), CELL_M) == pytest.approx(
        kernel_variance_m2(jump, CELL_M), rel=1e-9)
    # and m steps of it move a point mass as far (per axis) as one jump does
    p = np.zeros((41, 41))
    p[20, 20] = 1.0
    a = p.copy()
    for _ in range(m):
        a = predict(a, k1)
    b = predict(p, jump)
    x = (np.arange(41) - 20.0) ** 2
    assert a.sum() == pytest.approx(1.0) and b.sum() == pytest.approx(1.0)
    assert a.sum(axis=1) @ x == pytest.approx(b.sum(axis=1) @ x, rel=1e-9)


def test_a_false_alarm_never_confirms_and_a_miss_takes_it_back() -> None:
    m = make()
    p0 = float(m.p[5, 5])
    assert m.observe(obs(0, [(0, 5, 5, True)])) == []
    p1 = float(m.ev[5, 5])
    assert p1 > 5 * p0 and p1 < CFG.confirm_p
    # the planner's belief hands the detected cell over (no loop back to a false alarm)
    assert m.p[5, 5] < 0.01 * p0
    m.advance()
    m.observe(obs(1, [(1, 5, 5, False)]))
    assert m.ev[5, 5] < p1 / 3
    assert m.confirmations == [] and m.confirmed() == []


def test_a_second_look_confirms_and_hands_the_whole_spread_over() -> None:
    m = make()
    b0 = m.belief.copy()  # type: ignore[union-attr]
    m.observe(obs(0, [(0, 5, 5, True)]))
    m.advance()
    confs = m.observe(obs(1, [(2, 5, 5, True)]))
    assert len(confs) == 1
    c = confs[0]
    assert (c.id, c.step, c.ix, c.iy, c.uavs) == (0, 1, 5, 5, (0, 2))
    assert c.p >= CFG.confirm_p
    b = m.belief
    assert b is not None
    # target 0 (reported at (5, 5)) is found: most of its weight is gone, everywhere
    assert b.w[0] < 0.5 * b0.w[0]
    p_prior = b0.p_map()
    assert m.p[3, 3] < 0.5 * p_prior[3, 3] and m.p[7, 4] < 0.5 * p_prior[7, 4]
    # target 1 (reported far away) is nearly untouched
    assert b.w[1] == pytest.approx(b0.w[1], rel=0.05)
    # the confirmed target: id, estimate in the cell's centre, about one cell's spread
    (t,) = m.confirmed()
    assert (t.id, t.confirmed_step, t.sightings, t.uavs) == (0, 1, 1, (0, 2))
    assert (t.x_m, t.y_m) == pytest.approx((5500.0, 5500.0))
    assert t.sigma_m < 400.0


def test_a_confirmed_target_is_re_estimated_as_it_moves() -> None:
    m = make()
    m.observe(obs(0, [(0, 5, 5, True)]))
    m.advance()
    m.observe(obs(1, [(0, 5, 5, True)]))
    sig = []
    for k in range(2, 8):
        m.advance()
        sig.append(m.confirmed()[0].sigma_m)
        m.observe(obs(k, [(1, 15, 15, False)]))
    assert sig == sorted(sig) and sig[-1] > sig[0]  # prediction spreads the track
    # a detection next door pulls the estimate there; a later confirmation there is the
    # same target seen again, not a new one
    m.advance()
    m.observe(obs(8, [(1, 6, 5, True)]))
    t = m.confirmed()[0]
    assert t.x_m > 5500.0 and t.y_m == pytest.approx(5500.0, abs=1.0)
    assert len(m.confirmed()) == 1
    m.advance()
    b = m.belief
    assert b is not None
    # make the cell likely enough that a detection confirms, then detect
    b.lam[6, 5] = 0.2
    new = m.observe(obs(9, [(2, 6, 5, True)]))
    assert new == []
    (t,) = m.confirmed()
    assert (t.sightings, t.last_seen_step, t.uavs) == (2, 9, (0, 1, 2))
    assert (t.x_m, t.y_m) == pytest.approx((6500.0, 5500.0))


def test_arrival_order_and_repeated_calls_give_bit_identical_maps() -> None:
    looks = [(0, 5, 5, True), (1, 5, 6, False), (2, 5, 5, True), (1, 9, 9, False)]
    a, b = make(), make()
    a.observe(obs(0, looks))
    for lk in reversed(looks):
        b.observe(obs(0, [lk]))
    assert a.digest() == b.digest()
    assert [c for c in a.confirmations] == [c for c in b.confirmations]
    c = a.copy()
    a.advance()
    c.advance()
    assert a.digest() == c.digest()


def test_the_jump_variant_predicts_every_interval() -> None:
    cfg = dataclasses.replace(CFG, prediction_every_step=False)
    m = make(cfg)
    assert m.pred_every_steps == 10 and m.kernel is not None and m.kernel.ndim == 2
    p = m.p.copy()
    for _ in range(9):
        m.advance()
        np.testing.assert_array_equal(m.p, p)
    m.advance()
    assert not np.array_equal(m.p, p)


def test_certain_sensors_do_not_break_the_belief() -> None:
    cfg = dataclasses.replace(CFG, p_d=1.0, p_f=0.0)
    m = make(cfg)
    m.observe(obs(0, [(0, 5, 5, False), (1, 6, 6, True)]))
    assert np.all(np.isfinite(m.p)) and np.all((m.p > 0) & (m.p < 1))


def test_without_hand_over_the_planner_sees_the_detection() -> None:
    cfg = dataclasses.replace(CFG, handover_on_detection=False)
    m = make(cfg)
    p0 = float(m.p[5, 5])
    m.observe(obs(0, [(0, 5, 5, True)]))
    assert m.p[5, 5] > 5 * p0
    assert m.belief is not None and m.belief.q[0, 5, 5] > 10 * m.belief.q[1, 5, 5]


def test_promising_evidence_brings_the_planner_back_until_it_confirms() -> None:
    cfg = SearchConfig()  # confirm_p 0.9: two detections of this prior are not enough
    m = make(cfg)
    m.observe(obs(0, [(0, 5, 5, True)]))
    assert m.ev[5, 5] < cfg.revisit_p and m.p[5, 5] < 0.01  # a lone detection: handed over
    m.advance()
    assert m.observe(obs(1, [(0, 5, 5, True)])) == []
    assert cfg.revisit_p <= m.ev[5, 5] < cfg.confirm_p
    assert m.p[5, 5] == m.ev[5, 5]  # the planner sees the evidence: worth a look back
    m.advance()
    assert m.p[5, 5] == m.ev[5, 5]  # (predicted with the evidence kernel)
    (c,) = m.observe(obs(2, [(1, 5, 5, True)]))
    assert c.p >= cfg.confirm_p and c.uavs == (0, 1)
    assert m.p[5, 5] < 0.01  # confirmed and handed over: the planner leaves


def test_the_planners_map_read_late_is_the_map_read_at_once() -> None:
    """``p`` on this belief is derived when first read: a map read after every look and
    advance, one read only at the end and one copied mid-way give the same maps, and ``p``
    is always :meth:`CIM.planner_map` of the state it is read in."""
    rng = np.random.default_rng(21)
    eager, late = make(), make()
    for k in range(12):
        looks = [(u, int(rng.integers(0, 20)), int(rng.integers(0, 20)), bool(rng.random() < 0.3))
                 for u in range(3)]
        for m in (eager, late):
            m.observe(obs(k, looks), complete=True)
        assert np.array_equal(eager.p, eager.planner_map())
        if k == 6:
            mid = late.copy()  # copies the map without it having been read
        eager.advance()
        late.advance()
        assert np.array_equal(eager.p, eager.planner_map())
    assert eager.digest() == late.digest()
    assert np.array_equal(eager.p, late.p)
    assert mid.step == 6 and np.array_equal(mid.p, mid.planner_map())


@pytest.mark.parametrize("belief", ["targets", "cells"])
def test_looks_of_the_sensor_model_fold_as_the_numpy_form_to_the_bit(belief: str) -> None:
    """Looks without ``lr`` go through the compiled per-cell pass; the same looks with an
    all-NaN ``lr`` (the sensor model too) through the numpy forms: every map stays the same
    to the bit, step after step, with detections, confirmations and hand-overs (two UAVs
    on one cell, repeated looks)."""
    cfg = dataclasses.replace(CFG, belief=belief, p_d=0.95, p_f=0.05)
    a, b = make(cfg), make(cfg)
    rng = np.random.default_rng(11)
    hot = [(5, 5), (15, 14), (6, 5)]
    for k in range(40):
        n = int(rng.integers(1, 7))
        cells = [hot[int(rng.integers(0, 3))] if rng.random() < 0.5 else
                 (int(rng.integers(0, 20)), int(rng.integers(0, 20))) for _ in range(n)]
        looks = [(int(rng.integers(0, 3)), x, y, bool(rng.random() < 0.4)) for x, y in cells]
        o = obs(k, looks)
        nan = Observations(o.step, o.uav, o.ix, o.iy, o.detected, lr=np.full(len(o), np.nan))
        ca, cb = a.observe(o, complete=True), b.observe(nan, complete=True)
        assert ca == cb
        for name in ("p", "ev", "chi", "s_r", "last_visit_step", "visits", "det_uavs",
                     "det_step", "track_q"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        if a.belief is not None:
            np.testing.assert_array_equal(a.belief.q, b.belief.q)
            np.testing.assert_array_equal(a.belief.w, b.belief.w)
            np.testing.assert_array_equal(a.belief.lam, b.belief.lam)
        a.advance()
        b.advance()
    assert a.confirmations and a.confirmations == b.confirmations
    assert int(a.visits.sum()) > 100


def test_bad_looks_are_still_named_and_change_nothing() -> None:
    m = make()
    before = m.digest()
    with pytest.raises(ObservationError, match=r"stamped \[3\] given to a map at step 0"):
        m.observe(Observations(np.array([0, 3]), np.array([0, 1]), np.array([1, 2]),
                               np.array([1, 2]), np.array([False, True])))
    with pytest.raises(ObservationError, match=r"cell \(20, 1\) outside the 20x20 grid"):
        m.observe(obs(0, [(0, 1, 1, False), (1, 20, 1, True)]))
    assert m.digest() == before
