"""The compiled map filters give scipy's very bits (``autonomy.core.kernels``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from autonomy.core.costs import cell_gain_maps
from autonomy.core.kernels import (
    _pairwise_sum,
    best_gathered,
    best_sequence,
    convolve_reflect,
    finish_planner_map,
    gain_window,
    looked_cells,
    predict_clipped,
    predict_spreads,
    release_spread8,
    separable_reflect,
    spread8,
    viable_rows,
)
from autonomy.core.planner import Plan, UavState
from autonomy.core.prediction import evidence_kernel, predict, step_kernel, transition_kernel
from protocol.mission import resolve_mission


def _ro(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Read-only views, as the planner's cached tables and rows are: a kernel then runs the
    compiled form a decision uses (loaded from the cache) instead of compiling another."""
    out = []
    for a in arrays:
        v = np.asarray(a).view()
        v.setflags(write=False)
        out.append(v)
    return tuple(out)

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


def test_pairwise_sum_is_numpys_sum_to_the_bit() -> None:
    rng = np.random.default_rng(11)
    for n in [*range(0, 300), 6400, 25600, 7777, 100_003]:
        a = rng.random(n) ** int(rng.integers(1, 30))  # a wide range of magnitudes
        assert _pairwise_sum(a, n) == np.sum(a), n


@pytest.mark.parametrize("shape", [(10, 80, 80), (1, 160, 160), (3, 7, 5), (1, 1, 1),
                                   (0, 4, 4), (2, 1, 9)])
def test_fused_predictions_are_the_numpy_forms_to_the_bit(shape: tuple[int, int, int]) -> None:
    rng = np.random.default_rng(sum(shape) + 1)
    q = rng.random(shape) ** 3
    q /= np.maximum(q.sum(axis=(1, 2), keepdims=True), 1e-300)
    for h in _kernels():
        r = separable_reflect(q, h)
        ref = r * (1.0 / r.sum(axis=(1, 2), keepdims=True))
        assert np.array_equal(predict_spreads(q, h), ref), (shape, h.shape)
        # into a slice of a larger stack, as the belief does
        out = np.empty((shape[0] + 1, *shape[1:]))
        predict_spreads(q, h, out=out[:shape[0]])
        assert np.array_equal(out[:shape[0]], ref)
        m = rng.random(shape[1:]) * 1.5 - 0.1  # some values beyond the bounds
        ref_c = np.clip(separable_reflect(m[None], h)[0], 0.0, 1.0)
        assert np.array_equal(predict_clipped(m, h, 0.0, 1.0), ref_c), (shape, h.shape)
        assert np.array_equal(predict_clipped(m, h, 1e-3, 0.9),
                              np.clip(separable_reflect(m[None], h)[0], 1e-3, 0.9))


def test_viable_rows_are_numpys_rows_of_viable_states() -> None:
    rng = np.random.default_rng(23)
    for trial in range(50):
        viable = rng.random(400) < (1.0 if trial % 5 == 0 else 0.97)
        win_v = rng.integers(0, 400, size=(int(rng.integers(1, 800)), 6))
        got = viable_rows(viable, win_v)
        if viable.all():
            assert got is None
        else:
            assert np.array_equal(got, np.flatnonzero(viable[win_v].all(axis=1)))


def test_best_sequence_is_the_depth_ordered_sum_and_first_maximum() -> None:
    rng = np.random.default_rng(5)
    for trial in range(200):
        n_seq, n_h = int(rng.integers(1, 800)), int(rng.integers(1, 9))
        v = rng.standard_normal((n_seq, n_h)) * 10.0 ** rng.integers(-3, 3)
        if trial % 3 == 0:  # ties: repeated rows, the first one wins
            v[rng.integers(n_seq, size=n_seq // 2)] = v[0]
        d = (0.9 if trial % 2 else 1.0) ** np.arange(n_h, dtype=np.float64)
        score = 0.0 + d[0] * v[:, 0]
        for n in range(1, n_h):
            score = score + d[n] * v[:, n]
        assert best_sequence(v, d) == (int(np.argmax(score)), float(score.max()))
        # the same from a look-up table, over some of its rows
        gain = rng.standard_normal(50)
        fc = rng.integers(0, 50, size=(n_seq, n_h))
        rows = np.flatnonzero(rng.random(n_seq) < 0.7)
        if rows.size == 0:
            rows = np.array([0])
        vg = gain[fc[rows]]
        sg = 0.0 + d[0] * vg[:, 0]
        for n in range(1, n_h):
            sg = sg + d[n] * vg[:, n]
        assert best_gathered(gain, fc, rows, d) == (int(np.argmax(sg)), float(sg.max()))


def test_prefix_tables_share_their_prefixes_sums_to_the_bit() -> None:
    """On a prefix table (each step's id set by the moves so far, all 3^N sequences in move
    order: the planner's, and random ones built so), the prefixes' shared sums give the
    row-by-row pass's best and value, ties to the first; with the peers' per-combo terms
    likewise (as the planner's one-call decision adds them)."""
    import itertools

    from autonomy.core.kernels import _prefix_best
    from autonomy.core.planner import _tables

    rng = np.random.default_rng(8)
    for trial in range(60):
        n_h = int(rng.integers(1, 7))
        if trial % 2:  # the planner's own table
            fc = np.array(_tables(n_h, int(rng.integers(0, 8)), 0).win_fc)
        else:  # random ids, each a function of the prefix
            ids: dict[tuple[int, ...], int] = {}
            fc = np.array([[ids.setdefault(m[:n + 1], int(rng.integers(0, 40)))
                            for n in range(n_h)]
                           for m in itertools.product(range(3), repeat=n_h)], dtype=np.int64)
        gain = rng.standard_normal(int(fc.max()) + 1)
        if trial % 3 == 0:
            gain = np.round(gain)  # ties
        d = (0.9 if trial % 4 < 2 else 1.0) ** np.arange(n_h, dtype=np.float64)
        rows = np.flatnonzero(rng.random(fc.shape[0]) < 0.7)
        if rows.size == 0:
            rows = np.array([0])
        fc, rows, d = _ro(fc, rows, d)
        assert best_gathered(gain, fc, rows, d, tree=True) == best_gathered(gain, fc, rows, d)
        # with the competition's and the conflicts' per-combo terms on the combos = ids
        comp_u, pen_u = rng.standard_normal(gain.size), rng.integers(0, 2, gain.size) * 1e3
        for with_comp, hit in ((True, False), (False, True), (True, True)):
            got = _prefix_best(gain, fc, fc, with_comp, comp_u, hit, pen_u, rows, d)
            v = gain[fc[rows]] + (comp_u[fc[rows]] if with_comp else 0.0)
            v = v - pen_u[fc[rows]] if hit else v
            assert got == best_sequence(v, d)
    with pytest.raises(ValueError, match="prefix table"):
        best_gathered(np.zeros(3), np.zeros((4, 1), dtype=np.int64), np.array([0]), np.ones(1),
                      tree=True)


@pytest.mark.parametrize("shape", [(3, 80, 80), (1, 7, 5), (2, 1, 3), (1, 20, 33), (1, 2, 2)])
def test_convolve_reflect_is_scipy_to_the_bit(shape: tuple[int, int, int]) -> None:
    """The 2-D prediction kernels (the interval ring and shorter ones, and one with weights
    below DBL_EPSILON, which ndimage leaves out) where they reach at most one side past an
    edge; predict() keeps scipy for the rest."""
    mission = resolve_mission("paper")
    sc, se = mission.scenario, mission.search
    ks = [transition_kernel(sc.cell_m, se.target_speed_mps, dt, se) for dt in (250.0, 50.0)]
    ks.append(np.array([[1e-17, 0.2, 1e-17], [0.2, 0.2, 0.2], [1e-17, 0.2, 1e-17]]))
    p = np.random.default_rng(sum(shape)).random(shape) ** 3
    for k in ks:
        ref = ndimage.convolve(p, k[None], mode="reflect")
        if k.shape[0] // 2 <= shape[1] and k.shape[1] // 2 <= shape[2]:
            got = convolve_reflect(p, k)
            assert np.array_equal(got, ref), (k.shape, float(np.abs(got - ref).max()))
        assert np.array_equal(predict(p, k), ref)


@pytest.mark.parametrize("k", [0, 1, 3, 40])
def test_looked_cells_is_numpys_unique_with_counts(k: int) -> None:
    rng = np.random.default_rng(k)
    flat = rng.integers(0, 12, k)
    detected = rng.random(k) < 0.3
    cells, n_look, n_det, inv = looked_cells(flat, detected)
    ref, ref_inv = np.unique(flat, return_inverse=True)
    assert np.array_equal(cells, ref) and np.array_equal(inv, ref_inv.reshape(-1))
    assert np.array_equal(n_look, np.bincount(ref_inv.reshape(-1), minlength=ref.size))
    assert np.array_equal(n_det, np.bincount(ref_inv.reshape(-1)[detected], minlength=ref.size))


@pytest.mark.parametrize("origin", [(3, 4), (-3, -2), (5, 8), (-20, 0)])
def test_gain_window_is_cell_gain_maps_to_the_bit(origin: tuple[int, int]) -> None:
    """The planner's window gains are costs.cell_gain_maps on the window's cells, also with
    probabilities at 0 and 1 (the guarded forms) and the window leaving the grid."""
    cfg = resolve_mission("paper").search
    rng = np.random.default_rng(origin[0] + 50)
    nx, ny, w = 12, 13, 9
    p = rng.random((nx, ny)) ** 4
    s_a, s_r = rng.random((nx, ny)), rng.random((nx, ny)) * rng.integers(0, 2, (nx, ny))
    for edge in (None, 0.0, 1.0):
        if edge is not None:
            p[2, 5] = p[7, 9] = edge
        x0, y0 = origin
        gx0, gx1, gy0, gy1 = max(0, x0), min(nx, x0 + w), max(0, y0), min(ny, y0 + w)
        refs = [np.zeros((w, w)) for _ in range(3)]
        if gx1 > gx0 and gy1 > gy0:
            win = (slice(gx0, gx1), slice(gy0, gy1))
            for full, part in zip(refs, cell_gain_maps(p[win], s_a[win], s_r[win], cfg),
                                  strict=True):
                full[gx0 - x0:gx1 - x0, gy0 - y0:gy1 - y0] = part
        got = gain_window(p, s_a, s_r, origin, w, cfg.p_d, cfg.p_f, cfg.lambda_entropy,
                          cfg.lambda_target, cfg.lambda_coop * cfg.alpha_coop)
        for g, r in zip(got, refs, strict=True):
            assert np.array_equal(g, r), (origin, edge, float(np.abs(g - r).max()))


@pytest.mark.parametrize("shape", [(80, 80), (1, 1), (1, 7), (5, 2), (33, 17)])
def test_spread8_is_scipy_to_the_bit(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    s = rng.random(shape) * rng.integers(0, 2, shape)  # zeros among the values
    for g, e in ((0.5, 0.1), (0.0, 0.0), (1.0, 0.05), (0.3, 0.9)):
        inflow = ndimage.convolve(s, N8, mode="constant", cval=0.0)
        ref = (1.0 - e) * ((1.0 - g) * s + g * inflow)
        assert np.array_equal(spread8(s, g, e), ref), (shape, g, e)


def test_release_spread8_is_the_release_then_spread8_to_the_bit() -> None:
    rng = np.random.default_rng(17)
    never = np.iinfo(np.int64).min // 2  # the CIM's "never looked at"
    for shape in ((80, 80), (5, 7), (1, 1)):
        s = rng.random(shape) * rng.integers(0, 2, shape)
        last = np.where(rng.random(shape) < 0.3, never, rng.integers(0, 50, shape))
        for step, revisit, release in ((60, 20, 0.3), (60, 1_000_000, 0.3), (5, 0, 0.0)):
            k = (step - last) > revisit
            ref = spread8(s + k * release, 0.5, 0.1)
            assert np.array_equal(release_spread8(s, last, step, revisit, release, 0.5, 0.1),
                                  ref), (shape, step, revisit)


def test_finish_planner_map_is_the_cims_numpy_steps_to_the_bit() -> None:
    rng = np.random.default_rng(19)
    for shape in ((80, 80), (3, 5)):
        raw = rng.random(shape) ** 2 * 0.8
        lam = rng.random(shape) * 0.3
        ev = rng.random(shape)
        det = rng.integers(-5, 40, shape)
        ref = np.clip(raw + lam, 0.01, 0.95)
        assert np.array_equal(finish_planner_map(raw.copy(), lam, 0.01, 0.95), ref)
        promising = (ev >= 0.5) & (det >= 30)
        ref[promising] = np.maximum(ref[promising], ev[promising])
        got = finish_planner_map(raw.copy(), lam, 0.01, 0.95, ev, det, 0.5, 30)
        assert np.array_equal(got, ref) and promising.any()
    with pytest.raises(ValueError, match="writable C-contiguous"):
        finish_planner_map(np.ones((4, 4))[:, ::2], np.ones((4, 2)), 0.0, 1.0)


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


@pytest.mark.parametrize("clear", [0.1, 0.35, 0.5, 1.0, 1.5, 2.3])
def test_no_legs_conflict_past_the_near_half_width(clear: float) -> None:
    """``PeerLegs.table``'s ``r_near``: the table marks no pair whose starts lie farther
    apart than it in an axis (the compiled combo conflicts look at the nearer ones only)."""
    from autonomy.core.separation import PeerLegs

    table, r, r_near = PeerLegs(np.zeros((1, 2, 2), dtype=np.int64), clear).table()
    t = table.reshape(3, 3, 3, 3, 2 * r + 1, 2 * r + 1)
    off = np.abs(np.arange(-r, r + 1))
    far = (off[:, None] > r_near) | (off[None, :] > r_near)
    assert r_near <= r and not t[..., far].any() and t[..., ~far].any()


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


def test_competition_forces_are_the_numpy_forces_to_the_bit() -> None:
    from autonomy.core.costs import UNIT_DIRS, competition_force, competition_limits
    from autonomy.core.kernels import competition_forces
    from protocol.search import SearchConfig

    cfg = SearchConfig()
    rng = np.random.default_rng(11)
    cell = 1000.0
    n_h = 6
    for n_peers in (1, 2, 5, 13):
        # states and peers on cells near the origin: some share a cell (rho = 0), some are
        # out of range
        peer_xy = rng.integers(-4, 5, size=(n_peers, n_h, 2)).astype(float) * cell
        peer_h = rng.integers(0, 8, size=(n_peers, n_h))
        side = np.where(rng.random(n_peers) < 0.5, 1.0, -1.0)
        s = 400
        pos = rng.integers(-4, 5, size=(s, 2)).astype(float) * cell
        n = rng.integers(0, n_h, s)
        h = rng.integers(0, 8, s)
        near, i, got = competition_forces(
            pos, n, h, peer_xy, peer_h, side, UNIT_DIRS, cfg.apf_range_m,
            cfg.apf_decay_per_m, *competition_limits(cfg), cfg.apf_k, cfg.apf_k_collision)
        # the numpy form, as the planner called it before
        d = pos[None, :, :] - peer_xy[:, n]
        within = d[..., 0] ** 2 + d[..., 1] ** 2 < cfg.apf_range_m**2
        assert np.array_equal(near, np.any(within, axis=0))
        assert np.array_equal(i, np.flatnonzero(near))
        pk = np.flatnonzero(np.any(within, axis=1))
        ref = competition_force(pos[i], h[i], peer_xy[pk][:, n[i]], peer_h[pk][:, n[i]], cfg,
                                side[pk].reshape(-1, 1))
        assert np.array_equal(got, ref), float(np.abs(got - ref).max())
        assert np.any(got != 0.0)
        same_cell = np.hypot(*(pos[i][None] - peer_xy[pk][:, n[i]]).transpose(2, 0, 1)) == 0
        assert same_cell.any() or n_peers == 1


def test_claimed_cells_mark_what_the_numpy_form_marks() -> None:
    from autonomy.core.kernels import claimed_cells

    rng = np.random.default_rng(21)
    n_h, w, shape = 6, 15, (30, 25)
    for radius in (0, 1):
        r = np.arange(-radius, radius + 1)
        dx, dy = np.meshgrid(r, r, indexing="ij")
        offs = np.stack([dx.ravel(), dy.ravel()], axis=1)
        for n_peers in (1, 4, 9):
            st = rng.integers(-3, 33, size=(n_peers, n_h + 2, 3))
            after = rng.integers(-2, n_h + 3, size=(n_peers, n_h + 2))
            lens = rng.integers(0, n_h + 1, n_peers)
            x0, y0 = int(rng.integers(-5, 20)), int(rng.integers(-5, 15))
            seen, center = claimed_cells(st, after, lens, shape, x0, y0, w, offs)
            # the planner's numpy form
            ref_seen = np.zeros((w, w), dtype=bool)
            ref_center = np.zeros((w, w), dtype=bool)
            fut = st[:, 2:]
            held = after[:, 2:] <= lens[:, None]
            fx, fy = fut[..., 0][held], fut[..., 1][held]
            ok = (fx >= 0) & (fx < shape[0]) & (fy >= 0) & (fy < shape[1])
            cx, cy = fx[ok] - x0, fy[ok] - y0
            inw = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < w)
            ref_center[cx[inw], cy[inw]] = True
            sx = (cx[:, None] + offs[:, 0]).ravel()
            sy = (cy[:, None] + offs[:, 1]).ravel()
            inw = (sx >= 0) & (sx < w) & (sy >= 0) & (sy < w)
            ref_seen[sx[inw], sy[inw]] = True
            assert np.array_equal(seen, ref_seen) and np.array_equal(center, ref_center)
            assert ref_seen.any() or n_peers == 1


def test_competition_penalties_are_forces_then_numpy_penalty_to_the_bit() -> None:
    """The planner's fused call against what it replaced: :func:`competition_forces` on the
    unique states, scattered to the combos, then ``costs.competition_penalty``. The fused
    call leaves out the combos whose state feels no force: their reference penalty is 0. Its
    pair terms come from a table by cell offset: one that covers the range, one cut short
    (the farther pairs computed as met), and cells small against the range."""
    from autonomy.core.costs import UNIT_DIRS, competition_limits, competition_penalty
    from autonomy.core.kernels import competition_forces, competition_penalties, pair_table
    from protocol.search import SearchConfig

    cfg = SearchConfig()
    rng = np.random.default_rng(12)
    n_h = 6
    args = (cfg.apf_range_m, cfg.apf_decay_per_m, *competition_limits(cfg), cfg.apf_k,
            cfg.apf_k_collision)
    for cell, max_half in ((1000.0, None), (1000.0, 2), (140.0, None), (50.0, None)):
        checked = left_out = 0
        pairs = None if max_half is None else pair_table(cell, *args[:2], *args[4:], args[2],
                                                         UNIT_DIRS, max_half)
        assert pairs is None or not pairs[1]
        for n_peers in (1, 3, 8):
            for _ in range(4):
                s = 300
                s_dx, s_dy = rng.integers(-6, 7, s), rng.integers(-6, 7, s)
                s_n, s_h = rng.integers(0, n_h, s), rng.integers(0, 8, s)
                u = 900
                u_to_s, u_h2 = rng.integers(0, s, u), rng.integers(0, 8, u)
                s_dx, s_dy, s_n, s_h, u_to_s, u_h2 = _ro(s_dx, s_dy, s_n, s_h, u_to_s, u_h2)
                ix, iy = int(rng.integers(20, 30)), int(rng.integers(20, 30))
                peer_cells = rng.integers(-5, 6, size=(n_peers, n_h, 2)) + [ix, iy]
                peer_xy = peer_cells.astype(float) * cell
                peer_h = rng.integers(0, 8, size=(n_peers, n_h))
                side = np.where(rng.random(n_peers) < 0.5, 1.0, -1.0)
                iu, pen = competition_penalties(ix, iy, s_dx, s_dy, s_n, s_h, cell, peer_cells,
                                                peer_h, side, UNIT_DIRS, *args, u_to_s, u_h2,
                                                cfg.apf_gamma0, pairs)
                pos = np.stack([ix + s_dx, iy + s_dy], axis=-1).astype(np.float64) * cell
                near, i, f = competition_forces(pos, s_n, s_h, peer_xy, peer_h, side,
                                                UNIT_DIRS, *args)
                force = np.zeros((s, 2))
                force[i] = f
                ref_iu = np.flatnonzero(near[u_to_s])
                ref = competition_penalty(force[u_to_s[ref_iu]], u_h2[ref_iu], cfg)
                full = np.zeros(u)
                full[iu] = pen
                full_ref = np.zeros(u)
                full_ref[ref_iu] = ref
                assert np.array_equal(full, full_ref), float(np.abs(full - full_ref).max())
                assert set(iu.tolist()) <= set(ref_iu.tolist())
                checked += int(np.count_nonzero(ref))
                left_out += int(ref_iu.size - iu.size)
        assert checked > 0  # the draws feel forces
        assert left_out > 0 or cell < 1000.0  # and some states none (all are near on small cells)


def test_peer_statics_and_peer_decision_refuse_what_they_cannot_read() -> None:
    """A footprint of more than one cell, tables that are not all 3^N sequences of N
    steps, or discounts of another length are refused when the statics are built; a
    decision with no sequence to choose from is refused before the compiled call."""
    from autonomy.core.costs import UNIT_DIRS
    from autonomy.core.grid import DIRS
    from autonomy.core.kernels import PeerStatics, pair_table, peer_decision
    from autonomy.core.planner import _footprint_offsets, _tables

    t = _tables(2, 0, 0)
    seq = (t.s_dx, t.s_dy, t.s_n, t.s_h, t.u_to_s, t.u_h2, t.l_h2, t.u_n, t.u_to_l,
           t.comp_idx, t.win_fc)
    good = dict(offs=_footprint_offsets(0), cell_m=1000.0, n_h=2, apf_range_m=5000.0,
                locality=True, w_comp=1.0, cos_sector=0.5, heading_deg=45.0,
                decay_per_m=1e-4, k=1.0, k_coll=2.0, gamma0=0.5,
                pairs=pair_table(1000.0, 5000.0, 1e-4, 1.0, 2.0, 0.5, UNIT_DIRS),
                clear_cells=0.0, legs=None, csr=None, lists=None, n_legs=2, penalty=1e6,
                seq=seq, units=UNIT_DIRS, dirs=DIRS, discounts=np.ones(2))
    statics = PeerStatics(**good)
    for bad in ({"offs": _footprint_offsets(1)}, {"n_h": 3},
                {"discounts": np.ones(3)}, {"seq": seq[:9] + (seq[9][:4], seq[10][:4])}):
        with pytest.raises(ValueError, match="PeerStatics"):
            PeerStatics(**{**good, **bad})
    z = np.zeros(1, dtype=np.int64)
    with pytest.raises(ValueError, match="no sequence"):
        peer_decision((z, z, z, np.zeros((1, 2, 3), dtype=np.int64)), z, 1, 0, (9, 9), 0, 0,
                      np.zeros((5, 5)), np.zeros((5, 5)), np.zeros((5, 5)), (2, 2),
                      np.zeros(0, dtype=np.int64), statics)


def test_pair_table_refuses_bad_parameters() -> None:
    from autonomy.core.costs import UNIT_DIRS
    from autonomy.core.kernels import pair_table

    for bad in ((0.0, 5000.0, 0), (1000.0, -1.0, 0), (1000.0, 5000.0, -1)):
        with pytest.raises(ValueError, match="pair_table"):
            pair_table(bad[0], bad[1], 1e-4, 1.0, 2.0, 0.5, UNIT_DIRS, bad[2])


def test_add_peer_terms_is_the_planners_numpy_form() -> None:
    """The planner's fused pass against what it replaced: the competition term scattered to
    the combos and gathered per sequence step (``v + comp_u[comp_idx[idx]]``), then the
    conflicts of ``PeerLegs.conflicts`` on the unique legs handed to the combos
    (``np.where(u_n < legs, conf_l[u_to_l], 0)``) and subtracted, ``penalty`` each."""
    from autonomy.core.grid import DIRS
    from autonomy.core.kernels import add_peer_terms, conflict_lists, leg_csr
    from autonomy.core.separation import PeerLegs

    rng = np.random.default_rng(13)
    n_h, n_l, u, s = 6, 200, 500, 300
    hits = 0
    for n_peers in (1, 4):
        # the peers' planned cells: walks of one move per step, near the start cell
        q = 20 + np.cumsum(rng.integers(-1, 2, size=(n_peers, n_h + 2, 2)), axis=1) \
            - rng.integers(-2, 3, size=(n_peers, 1, 2))
        legs = PeerLegs(np.ascontiguousarray(q, dtype=np.int64), 1.2)
        l_n, l_h2 = rng.integers(0, n_h, n_l), rng.integers(0, 8, n_l)
        l_dx, l_dy = rng.integers(-3, 4, n_l), rng.integers(-3, 4, n_l)
        # a combo's leg is at the combo's depth
        u_to_l = rng.integers(0, n_l, u)
        u_n = l_n[u_to_l]
        comp_idx = rng.integers(0, u, size=(s, n_h))
        idx = np.sort(rng.choice(s, 250, replace=False))
        # the planner's sequence tables and rows are read-only
        l_n, l_dx, l_dy, l_h2, u_to_l, u_n, comp_idx, idx = _ro(l_n, l_dx, l_dy, l_h2, u_to_l,
                                                                u_n, comp_idx, idx)
        iu = np.sort(rng.choice(u, 90, replace=False))
        pen = -rng.random(90)
        v0 = rng.normal(size=(idx.size, n_h))
        lx0, ly0 = 20 + l_dx, 20 + l_dy
        conf_l = legs.conflicts(l_n, lx0, ly0, lx0 + DIRS[l_h2, 0], ly0 + DIRS[l_h2, 1])
        conf_u = np.where(u_n < 3, conf_l[u_to_l], 0)
        comp_u = np.zeros(u)
        comp_u[iu] = 0.7 * pen
        ci = comp_idx[idx]
        for comp, with_legs in ((None, True), ((iu, pen, 0.7), False), ((iu, pen, 0.7), True)):
            ref = v0 + comp_u[ci] if comp is not None else v0.copy()
            if with_legs and conf_u.any():
                ref -= 1e6 * conf_u[ci]
            got = v0.copy()
            add_peer_terms(got, idx, comp_idx, comp, (legs.q, *legs.table()) if with_legs
                           else None, 20, 20, l_n, l_dx, l_dy, l_h2, DIRS, u_n, u_to_l, 3, 1e6)
            assert np.array_equal(got, ref)
            if with_legs:  # the conflicts looked up in the table's lists: the same counts
                table, r, r_near = legs.table()
                csr = leg_csr(l_n, l_dx, l_dy, 3)
                lists = conflict_lists(table, r, r_near, l_h2, DIRS, csr, 3)
                looked = v0.copy()
                add_peer_terms(looked, idx, comp_idx, comp, (legs.q, table, r, r_near), 20, 20,
                               l_n, l_dx, l_dy, l_h2, DIRS, u_n, u_to_l, 3, 1e6, csr=csr,
                               lists=lists)
                assert np.array_equal(looked, ref)
                # a plan that jumps two cells in a step (no planner makes one) is scanned for
                # as without the lists
                jumpy = legs.q.copy()
                jumpy[0, 3:] += 2
                a_v, b_v = v0.copy(), v0.copy()
                for vv, li in ((a_v, None), (b_v, lists)):
                    add_peer_terms(vv, idx, comp_idx, comp, (jumpy, table, r, r_near), 20, 20,
                                   l_n, l_dx, l_dy, l_h2, DIRS, u_n, u_to_l, 3, 1e6, csr=csr,
                                   lists=li)
                assert np.array_equal(a_v, b_v)
            # the same with the step values read from gains in the pass (fill=): v0 is
            # gain[win[idx]] for a win whose rows idx point at v0's values
            gain = np.concatenate([v0.ravel(), rng.normal(size=7)])
            win = rng.integers(0, gain.size, size=(s, n_h))
            win[idx] = np.arange(v0.size).reshape(v0.shape)
            (win,) = _ro(win)
            filled = np.full_like(v0, np.nan)
            add_peer_terms(filled, idx, comp_idx, comp, (legs.q, *legs.table()) if with_legs
                           else None, 20, 20, l_n, l_dx, l_dy, l_h2, DIRS, u_n, u_to_l, 3, 1e6,
                           fill=(gain, win))
            assert np.array_equal(filled, ref)
            # and the best sequence chosen in the same pass, as best_sequence chooses it
            (d,) = _ro(0.9 ** np.arange(n_h, dtype=np.float64))
            for fill in (None, (gain, win)):
                both = v0.copy()
                got_b = add_peer_terms(both, idx, comp_idx, comp, (legs.q, *legs.table())
                                       if with_legs else None, 20, 20, l_n, l_dx, l_dy, l_h2,
                                       DIRS, u_n, u_to_l, 3, 1e6, fill=fill, discounts=d)
                assert np.array_equal(both, ref) and got_b == best_sequence(ref, d)
            # fill ids of another shape than the combos' table are refused, v untouched
            for bad in ((gain, win[:, :-1]), (gain.reshape(1, -1), win)):
                kept = filled.copy()
                with pytest.raises(ValueError, match="fill needs gains"):
                    add_peer_terms(kept, idx, comp_idx, comp, None, 20, 20, l_n, l_dx, l_dy,
                                   l_h2, DIRS, u_n, u_to_l, 3, 1e6, fill=bad)
                assert np.array_equal(kept, filled)
        hits += int(conf_u.sum())
    assert hits > 0  # the draws do conflict


def _plan_walk(rng: np.random.Generator, uav: int, step: int, start: tuple[int, int],
               n_moves: int) -> Plan:
    """A peer's plan: a walk of ``n_moves`` moves of one cell from ``start``."""
    cells = np.asarray(start) + np.cumsum(rng.integers(-1, 2, size=(n_moves, 2)), axis=0)
    return Plan(uav=uav, step=step, start=UavState(int(start[0]), int(start[1]),
                                                    int(rng.integers(0, 8))),
                moves=rng.integers(-1, 2, n_moves), cells=cells.astype(np.int64),
                headings=rng.integers(0, 8, n_moves))


@pytest.mark.parametrize("locality", [True, False])
def test_peer_context_is_the_planners_numpy_forms(locality: bool) -> None:
    """The planner's near-peer set-up, from a :class:`PeerTable`, against the Python and
    numpy forms it replaced: the peers chosen (:func:`near_peer_plans`, every other peer
    without the locality rule), their states gathered from the plans
    (``track[clip(k + m - step, 0, len)]``), ``claimed_cells`` and two ``np.where`` on the
    gain maps, the competition peers' distance test with their positions, headings and
    tie-break, and ``PeerLegs.of_cells``'s choice of legs (:func:`legs_near`)."""
    from autonomy.core.kernels import claimed_cells, legs_near, near_rows, peer_context
    from autonomy.core.planner import PeerTable, near_peer_plans

    rng = np.random.default_rng(14)
    n_h, w, cell_m, apf_m, k = 6, 17, 1000.0, 3000.0, 40
    offs = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)
    ix, iy, me = 30, 30, 5
    x0, y0 = ix - w // 2, iy - w // 2
    reach = 13.0
    seen_counts = np.zeros(4, dtype=np.int64)  # left out, chosen, feeling the force, legs kept
    for n_peers in (1, 6, 14):
        plans = {}
        for u in rng.choice([u for u in range(20) if u != me], n_peers, replace=False):
            start = (ix + int(rng.integers(-22, 23)), iy + int(rng.integers(-22, 23)))
            plans[int(u)] = _plan_walk(rng, int(u), k - int(rng.integers(0, 4)), start,
                                       int(rng.integers(0, n_h + 1)))
        plans[me] = _plan_walk(rng, me, k, (ix, iy), n_h)  # its own plan: left out
        table = PeerTable(plans)
        rows = near_rows(table.ids, table.lens, table.tracks, me, (ix, iy), reach, locality)
        chosen = (near_peer_plans(me, UavState(ix, iy, 0), plans, reach) if locality
                  else [plans[u] for u in sorted(plans) if u != me])
        assert [int(table.ids[r]) for r in rows] == [p.uav for p in chosen]
        seen_counts[:2] += (n_peers - len(chosen), len(chosen))
        if not chosen:
            continue
        rel = np.arange(-1, n_h + 1)
        after = k + rel[None, :] - np.array([p.step for p in chosen])[:, None]
        lens = np.array([len(p) for p in chosen])
        st = np.stack([p.track[t] for p, t in
                       zip(chosen, np.clip(after, 0, lens[:, None]), strict=True)])
        info, coop, coop_rep = (rng.random((w, w)) for _ in range(3))
        for clear in (0.0, 1.5):
            got = peer_context(table.ids, table.steps, table.lens, table.tracks, rows, me, k,
                               (60, 60), x0, y0, offs, info, coop, coop_rep, (ix, iy), cell_m,
                               n_h, apf_m, locality, clear)
            seen, center = claimed_cells(st, after, lens, (60, 60), x0, y0, w, offs)
            pxy = st[:, 1:n_h + 1, :2] * cell_m
            if locality:
                lim = apf_m + (np.arange(n_h) * math.sqrt(2.0) + 1e-6) * cell_m
                d = np.hypot(pxy[..., 0] - ix * cell_m, pxy[..., 1] - iy * cell_m)
                feels = np.any(d <= lim, axis=1)
            else:
                near = apf_m + 2.0 * n_h * 1.5 * cell_m
                feels = np.hypot(st[:, 1, 0] - ix, st[:, 1, 1] - iy) * cell_m <= near
            # PeerLegs.of_cells's rule as numpy: an end of leg m within (max(m, 1) + 1)
            # sqrt 2 + clear of the start
            d = np.hypot((st[..., 0] - ix).astype(float), (st[..., 1] - iy).astype(float))
            m = np.arange(n_h + 1)
            lim_l = (np.maximum(m, 1) + 1) * math.sqrt(2.0) + clear + 1e-9
            keep = np.any(np.minimum(d[:, :-1], d[:, 1:]) <= lim_l, axis=1) & (clear > 0)
            if clear > 0:
                assert np.array_equal(legs_near(st[:, :, :2], (ix, iy), clear), keep)
            uavs = np.array([p.uav for p in chosen])[feels]
            assert np.array_equal(got[0], np.where(seen, 0.0, info))
            assert np.array_equal(got[1], np.where(center, coop_rep, coop))
            assert np.array_equal(got[2], center)
            assert np.array_equal(got[3], st[feels, 1:n_h + 1, :2])
            assert got[3].dtype == np.int64
            assert np.array_equal(got[4], st[feels, 1:n_h + 1, 2])
            assert np.array_equal(got[5], np.where(me < uavs, 1.0, -1.0))
            assert np.array_equal(got[6], st[keep, :, :2])
            seen_counts[2:] += (int(feels.sum()), int(keep.sum()))
    assert np.all(seen_counts[1:] > 0) and (seen_counts[0] > 0) == locality
