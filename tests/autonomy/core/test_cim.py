"""CIM (§3): Bayes (eq. 7), uncertainty (eq. 1), pheromones (eqs. 2-6), prediction schedule,
confirmation/hand-over, order independence and snapshots."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from autonomy.core.cim import CIM, NEVER
from autonomy.core.confirmed import Confirmation
from autonomy.core.costs import cell_gain_maps
from autonomy.core.observations import Observations
from autonomy.errors import MapError, ObservationError
from protocol.search import SearchConfig

# the paper's cell-by-cell map with jumps every interval (the targets belief: test_cim_targets.py)
CFG = SearchConfig(belief="cells", prediction_every_step=False, confirm_p=0.5)
#: no hand-over in the pure equation tests
NOCONF = dataclasses.replace(CFG, confirm_p=0.99, handover_on_detection=False)
#: the confirmation rule alone (hand-over of confirmed detections only)
CONF_ONLY = dataclasses.replace(CFG, handover_on_detection=False)


def obs(step: int, looks: list[tuple[int, int, int, bool]]) -> Observations:
    """looks: (uav, ix, iy, detected)"""
    k = len(looks)
    a = np.array([lk[:3] for lk in looks], dtype=np.int64).reshape(k, 3)
    return Observations(
        step=np.full(k, step, dtype=np.int64),
        uav=a[:, 0].copy(),
        ix=a[:, 1].copy(),
        iy=a[:, 2].copy(),
        detected=np.array([lk[3] for lk in looks], dtype=bool),
    )


def make(shape=(5, 5), cfg=CFG, p=0.2, **kw) -> CIM:
    return CIM(shape, cfg, cell_m=1000.0, step_s=25.0, prior_p=np.full(shape, p), **kw)


def test_bayes_eq7_hand_values() -> None:
    m = make(cfg=NOCONF)
    m.observe(obs(0, [(0, 1, 1, True), (0, 2, 2, False)]))
    assert m.p[1, 1] == pytest.approx(0.18 / 0.22)  # 0.9*0.2 / (0.9*0.2 + 0.05*0.8)
    assert m.p[2, 2] == pytest.approx(0.02 / 0.78)  # 0.1*0.2 / (0.1*0.2 + 0.95*0.8)
    assert m.p[0, 0] == pytest.approx(0.2)


def test_two_looks_equal_two_sequential_updates() -> None:
    m = make(cfg=NOCONF)
    m.observe(obs(0, [(0, 1, 1, True), (1, 1, 1, False)]))
    p1 = 0.18 / 0.22
    p2 = 0.1 * p1 / (0.1 * p1 + 0.95 * (1 - p1))
    assert m.p[1, 1] == pytest.approx(p2)


def test_uncertainty_eq1() -> None:
    m = make(cfg=dataclasses.replace(CFG, mu=0.5))
    m.observe(obs(0, [(0, 1, 1, False), (1, 1, 1, False), (0, 3, 3, True)]))
    assert m.chi[1, 1] == pytest.approx(0.25)
    assert m.chi[3, 3] == pytest.approx(0.5)
    assert m.chi[0, 0] == 1.0


def test_attractant_eq4_hand_values() -> None:
    cfg = dataclasses.replace(CFG, attract_release=0.1, attract_propagation=0.2,
                              attract_evaporation=0.1)
    m = make((3, 3), cfg)
    m.s_a = np.zeros((3, 3))
    m.s_a[1, 1] = 1.0
    m.advance()  # never visited: k = 1 everywhere, d_a = 0.1 released, then spread
    # centre: 0.9 [0.8 (1 + 0.1) + 0.2/8 * 8 * 0.1] = 0.81
    assert m.s_a[1, 1] == pytest.approx(0.81)
    # corner (3 neighbours: 1.1 + 0.1 + 0.1): 0.9 [0.8*0.1 + 0.025*1.3] = 0.10125
    assert m.s_a[0, 0] == pytest.approx(0.10125)
    # edge (5 neighbours: 1.1 + 4*0.1): 0.9 [0.08 + 0.025*1.5] = 0.10575
    assert m.s_a[0, 1] == pytest.approx(0.10575)


def test_repulsion_eq5_hand_values() -> None:
    cfg = dataclasses.replace(CFG, repulse_release=1.0, repulse_propagation=0.2,
                              repulse_evaporation=0.05)
    m = make((3, 3), cfg)
    m.observe(obs(0, [(0, 1, 1, False), (1, 1, 1, False)]))  # n_xy = 2
    assert m.s_r[1, 1] == pytest.approx(2.0)
    m.advance()
    assert m.s_r[1, 1] == pytest.approx(0.95 * 0.8 * 2.0)
    assert m.s_r[0, 0] == pytest.approx(0.95 * 0.2 / 8 * 2.0)
    # eq. 6 net pheromone is what the index uses; visits keep N_p (eq. 3)
    assert m.visits[1, 1] == 2 and m.visits.sum() == 2


def test_attractant_switch_eq2_after_T0() -> None:
    cfg = dataclasses.replace(CFG, revisit_steps=2, attract_propagation=0.0)
    m = make((3, 3), cfg)
    m.observe(obs(0, [(0, 0, 0, False)]))
    assert m.last_visit_step[0, 0] == 0 and m.last_visit_step[1, 1] == NEVER
    released = []
    for _ in range(5):
        before = m.s_a[0, 0]
        m.advance()
        # with G = 0: s' = (1 - E)(s + k d) -> k = s'/(1-E) - s, in units of d
        released.append(round((m.s_a[0, 0] / 0.9 - before) / cfg.attract_release, 9))
    # steps 0, 1, 2: t - t_xy <= T_0 -> k = 0; steps 3, 4 -> k = 1
    assert released == [0.0, 0.0, 0.0, 1.0, 1.0]


def test_initial_attractant_is_the_unvisited_steady_state() -> None:
    m = make((9, 9))
    s0 = m.s_a[4, 4]
    assert s0 == pytest.approx(0.9 * 0.1 / 0.1)
    m.advance()
    assert m.s_a[4, 4] == pytest.approx(s0)  # interior: unchanged


def test_prediction_runs_every_interval_and_conserves_mass() -> None:
    rng = np.random.default_rng(0)
    prior = rng.uniform(0.001, 0.01, (30, 30))
    m = CIM((30, 30), CFG, cell_m=1000.0, step_s=25.0, prior_p=prior)
    assert m.pred_every_steps == 10
    total = m.p.sum()
    for k in range(9):
        m.advance()
        assert np.array_equal(m.p, prior), k
    m.advance()  # end of step 9 -> predicted
    assert not np.array_equal(m.p, prior)
    assert m.p.sum() == pytest.approx(total, rel=1e-12)
    assert m.step == 10


def test_nopred_never_predicts() -> None:
    m = make(cfg=dataclasses.replace(CFG, use_prediction=False))
    before = m.p.copy()
    for _ in range(25):
        m.advance()
    assert np.array_equal(m.p, before) and m.kernel is None


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    p_d=st.sampled_from([0.9, 1.0, 0.6]),
    p_f=st.sampled_from([0.05, 0.0, 0.3]),
)
def test_probabilities_stay_strictly_inside_0_1(seed: int, p_d: float, p_f: float) -> None:
    cfg = dataclasses.replace(CFG, p_d=p_d, p_f=p_f)
    rng = np.random.default_rng(seed)
    m = CIM((6, 6), cfg, cell_m=1000.0, step_s=100.0, prior_p=rng.uniform(0, 1, (6, 6)))
    for _ in range(15):
        k = int(rng.integers(0, 30))
        o = Observations(
            step=np.full(k, m.step, dtype=np.int64),
            uav=rng.integers(0, 3, k),
            ix=rng.integers(0, 6, k),
            iy=rng.integers(0, 6, k),
            detected=rng.random(k) < 0.5,
        )
        m.observe(o)
        assert np.all(m.p >= cfg.p_min) and np.all(m.p <= cfg.p_max)
        assert np.all(m.p > 0) and np.all(m.p < 1)
        assert np.all(np.isfinite(m.p))
        m.advance()
        assert np.all(m.p >= cfg.p_min) and np.all(m.p <= cfg.p_max)


def _random_obs(rng: np.random.Generator, step: int, k: int, shape) -> Observations:
    return Observations(
        step=np.full(k, step, dtype=np.int64),
        uav=rng.integers(0, 4, k),
        ix=rng.integers(0, shape[0], k),
        iy=rng.integers(0, shape[1], k),
        detected=rng.random(k) < 0.3,
    )


def test_observe_is_order_independent_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    shape = (8, 8)
    prior = rng.uniform(0.001, 0.3, shape)
    a = CIM(shape, CFG, cell_m=1000.0, step_s=25.0, prior_p=prior)
    b = a.copy()
    c = a.copy()
    for step in range(25):
        o = _random_obs(rng, step, 40, shape)
        perm = rng.permutation(len(o))
        shuffled = Observations(*(getattr(o, f)[perm] for f in
                                  ("step", "uav", "ix", "iy", "detected")))
        ca = a.observe(o)
        cb = b.observe(shuffled)
        # c gets the same looks in three separate calls (own looks, then peers')
        cut = sorted(rng.choice(len(o), 2, replace=False))
        parts = [Observations(*(getattr(shuffled, f)[s] for f in
                                ("step", "uav", "ix", "iy", "detected")))
                 for s in (slice(0, cut[0]), slice(cut[0], cut[1]), slice(cut[1], None))]
        for part in parts:
            c.observe(part)
        assert ca == cb
        # the map's record is the same however the step's looks were split
        assert a.confirmations == b.confirmations == c.confirmations
        for m in (a, b, c):
            m.advance()
        assert a.digest() == b.digest() == c.digest()
        assert np.array_equal(a.p, c.p) and np.array_equal(a.s_r, c.s_r)
    assert a.max_divergence(c) == 0.0


def test_canonical_order() -> None:
    o = obs(3, [(2, 1, 1, True), (0, 4, 0, False), (0, 1, 2, True), (0, 1, 2, False)])
    c = o.canonical()
    assert c.uav.tolist() == [0, 0, 0, 2]
    assert list(zip(c.ix.tolist(), c.iy.tolist(), c.detected.tolist(), strict=True)) == [
        (1, 2, False), (1, 2, True), (4, 0, False), (1, 1, True)]
    assert len(Observations.concat([o, Observations.empty(), o])) == 8
    assert len(Observations.concat([])) == 0


def test_bad_observations_are_rejected_and_nothing_changes() -> None:
    m = make()
    m.observe(obs(0, [(0, 1, 1, True)]))
    d = m.digest()
    with pytest.raises(ObservationError, match="stamped"):
        m.observe(obs(1, [(0, 2, 2, True)]))
    with pytest.raises(ObservationError, match="outside"):
        m.observe(obs(0, [(0, 5, 0, True)]))
    with pytest.raises(ObservationError, match="outside"):
        m.observe(obs(0, [(0, 0, -1, True)]))
    with pytest.raises(ObservationError):
        Observations(np.zeros(2, np.int64), np.zeros(2, np.int64), np.zeros(3, np.int64),
                     np.zeros(2, np.int64), np.zeros(2, bool))
    with pytest.raises(ObservationError):
        Observations(np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1),
                     np.zeros(1, np.int64), np.zeros(1, bool))
    assert m.digest() == d
    with pytest.raises(MapError):
        CIM((3, 3), CFG, cell_m=1000.0, step_s=25.0, prior_p=np.zeros((2, 2)))


def test_confirmation_by_second_look_and_hand_over() -> None:
    ring_p = 4e-3
    m = make((6, 6), cfg=CONF_ONLY, p=ring_p)
    # one detection (a possible false alarm) does not confirm
    assert m.observe(obs(0, [(0, 2, 3, True)])) == []
    p1 = m.p[2, 3]
    assert p1 == pytest.approx(0.9 * ring_p / (0.9 * ring_p + 0.05 * (1 - ring_p)))
    assert p1 < CFG.confirm_p
    m.advance()
    # the second look detects again: posterior 0.56 >= 0.5 -> confirmed and handed over
    confs = m.observe(obs(1, [(1, 2, 3, True)]))
    p2 = 0.9 * p1 / (0.9 * p1 + 0.05 * (1 - p1))
    # both UAVs' detections led to it
    assert confs == [Confirmation(1, 2, 3, pytest.approx(p2), uavs=(0, 1))]
    assert m.p[2, 3] == pytest.approx(CFG.handover_p)  # its mass stops attracting
    assert m.confirmations == confs
    # not reported twice when more looks of the same step arrive
    assert m.observe(obs(1, [(2, 0, 0, False)])) == []
    assert m.confirmations == confs


def test_false_alarm_does_not_trap() -> None:
    ring_p = 4e-3
    m = make((6, 6), cfg=CONF_ONLY, p=ring_p)
    m.observe(obs(0, [(0, 2, 3, True)]))  # false alarm
    m.advance()
    after_alarm = float(m.p[2, 3])
    const = CFG.lambda_target * CFG.p_f  # eq. 28's constant, the same for every cell
    info_alarm = cell_gain_maps(m.p, m.s_a, m.s_r, CFG)[0][2, 3] - const
    m.observe(obs(1, [(0, 2, 3, False)]))  # second look: nothing
    # odds x 18 then x 0.105: 1.9 x the prior, far below the alarm's 0.067
    odds = ring_p / (1 - ring_p) * (0.9 / 0.05) * (0.1 / 0.95)
    assert m.p[2, 3] == pytest.approx(odds / (1 + odds))
    assert m.p[2, 3] < 0.12 * after_alarm
    # the planner's pull (info term, eqs. 26-28) collapses after the one re-look
    info_after = cell_gain_maps(m.p, m.s_a, m.s_r, CFG)[0][2, 3] - const
    info_prior = cell_gain_maps(np.full((1, 1), ring_p), np.zeros((1, 1)),
                                np.zeros((1, 1)), CFG)[0][0, 0] - const
    assert info_after < 0.2 * info_alarm
    assert info_after < 2.5 * info_prior
    m.advance()
    m.observe(obs(2, [(0, 2, 3, False)]))  # a further miss: below the prior
    assert m.p[2, 3] < ring_p
    assert m.confirmations == []


def test_hand_over_on_detection() -> None:
    """Default rule: every detected cell drops to the background (no unfound target left);
    only a posterior >= confirm_p is reported as a confirmation."""
    ring_p = 4e-3
    m = make((6, 6), p=ring_p)
    assert CFG.handover_on_detection
    # a single detection on a ring cell: handed over, not confirmed (posterior 0.067)
    assert m.observe(obs(0, [(0, 2, 3, True), (1, 4, 4, False)])) == []
    assert m.p[2, 3] == pytest.approx(CFG.handover_p)
    miss = 0.1 * ring_p / (0.1 * ring_p + 0.95 * (1 - ring_p))
    assert m.p[4, 4] == pytest.approx(miss)  # misses follow eq. 7
    assert m.confirmations == []
    m.advance()
    # a detection on a cell already below the background is not raised to it
    m.p[1, 1] = 2e-6
    m.observe(obs(1, [(0, 1, 1, True)]))
    assert m.p[1, 1] == pytest.approx(1.8e-6 / (1.8e-6 + 0.05 * (1 - 2e-6)))
    assert m.p[1, 1] < CFG.handover_p
    m.advance()
    # two detections of one cell in one step: posterior 0.56 -> confirmed and handed over
    confs = m.observe(obs(2, [(0, 0, 0, True), (1, 0, 0, True)]))
    assert [(c.ix, c.iy) for c in confs] == [(0, 0)] and confs[0].p > CFG.confirm_p
    assert m.p[0, 0] == pytest.approx(CFG.handover_p)


def test_copy_is_independent_and_digest_tracks_state() -> None:
    m = make()
    c = m.copy()
    assert c.digest() == m.digest()
    c.observe(obs(0, [(0, 1, 1, True)]))
    assert c.digest() != m.digest()
    assert m.p[1, 1] == pytest.approx(0.2)
    c.advance()
    assert m.step == 0 and c.step == 1
    assert m.max_divergence(c) > 0


def test_search_config_is_documented_and_validated() -> None:
    from protocol.config import ConfigError, describe, load

    for name, _default, _unit, meaning in describe(SearchConfig):
        assert meaning, f"{name} has no documented meaning"
    cfg = load(SearchConfig, {"horizon": 4}, {"lambda_coop": "3.5", "use_prediction": "false"})
    assert cfg.horizon == 4 and cfg.lambda_coop == 3.5 and cfg.use_prediction is False
    with pytest.raises(ConfigError, match="p_d"):
        load(SearchConfig, None, {"p_d": "1.5"})
    with pytest.raises(ConfigError, match="p_d"):
        load(SearchConfig, None, {"p_d": "0.04"})  # must exceed p_f
    with pytest.raises(ConfigError, match="horizon"):
        load(SearchConfig, None, {"horizon": "0"})
    with pytest.raises(ConfigError, match="unknown"):
        load(SearchConfig, None, {"no_such_field": "1"})
    with pytest.raises(ConfigError, match="p_min"):
        dataclasses.replace(CFG, p_min=0.6, p_max=0.55)



# --------------------------------------------------------------- a reading's own confidence


def _with_lr(o: Observations, lr: list[float]) -> Observations:
    return dataclasses.replace(o, lr=np.array(lr, dtype=np.float64))


def test_stated_likelihood_ratios_equal_to_the_model_give_the_model_posterior() -> None:
    looks = [(0, 1, 1, True), (0, 2, 2, False), (1, 2, 2, False), (0, 3, 3, True)]
    a, b = make(cfg=NOCONF), make(cfg=NOCONF)
    a.observe(obs(0, looks))
    lr_det, lr_miss = CFG.p_d / CFG.p_f, (1 - CFG.p_d) / (1 - CFG.p_f)
    b.observe(_with_lr(obs(0, looks), [lr_det, lr_miss, float("nan"), lr_det]))
    np.testing.assert_allclose(b.p, a.p, rtol=1e-12)


def test_a_stated_likelihood_ratio_sets_the_update() -> None:
    m = make(cfg=NOCONF)
    m.observe(_with_lr(obs(0, [(0, 1, 1, True), (0, 2, 2, False)]), [100.0, 0.5]))
    # posterior odds = prior odds (0.25) * lr
    assert m.p[1, 1] == pytest.approx(25.0 / 26.0)
    assert m.p[2, 2] == pytest.approx(0.125 / 1.125)


def test_likelihood_ratios_are_checked_and_kept_through_concat_and_sort() -> None:
    with pytest.raises(ObservationError):
        _with_lr(obs(0, [(0, 1, 1, True)]), [0.0])
    with pytest.raises(ObservationError):
        _with_lr(obs(0, [(0, 1, 1, True)]), [1.0, 2.0])
    both = Observations.concat([_with_lr(obs(0, [(1, 4, 4, True)]), [7.0]),
                                obs(0, [(0, 1, 1, False)])]).canonical()
    assert both.uav.tolist() == [0, 1]
    assert np.isnan(both.lr[0]) and both.lr[1] == 7.0


def test_complete_looks_give_the_same_map_and_refuse_later_looks() -> None:
    looks = obs(0, [(0, 1, 1, True), (1, 2, 3, False), (2, 1, 1, False)])
    a, b = make(), make()
    assert a.observe(looks) == b.observe(looks, complete=True)
    assert a.digest() == b.digest()
    with pytest.raises(ObservationError):
        b.observe(obs(0, [(0, 4, 4, False)]))
    a.advance()
    b.advance()
    assert a.digest() == b.digest()
    b.observe(obs(1, [(0, 4, 4, False)]))  # a new step takes looks again
    c = make()
    c.observe(obs(0, [(0, 0, 0, False)]))
    with pytest.raises(ObservationError):
        c.observe(obs(0, [(0, 4, 4, False)]), complete=True)


def test_relative_mass_is_cached_until_the_map_changes_even_in_place() -> None:
    rng = np.random.default_rng(5)
    m = CIM((12, 9), CFG, cell_m=1000.0, step_s=25.0, prior_p=rng.uniform(0.01, 0.5, (12, 9)))
    first = m.relative_mass(2.0)
    assert m.relative_mass(2.0) is first  # same map: served from the cache
    m.p[3, 4] = 0.9  # changed in place (as a hand-over does on the cells belief)
    again = m.relative_mass(2.0)
    assert again is not first
    ref = ndimage.gaussian_filter(m.p, 2.0, mode="reflect", truncate=3.0) / m.p.mean()
    np.testing.assert_array_equal(again, ref)
    assert not again.flags.writeable
