"""The benchmark's ceiling: footprint picking, the particle belief, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np

from protocol.mission import load_scenario
from sitl_sim.oracle import ParticleBelief, best_cells, run_oracle
from sitl_sim.truth.draw import make_world


def test_best_cells_pick_the_heaviest_footprints_without_overlap() -> None:
    p = np.zeros((10, 10))
    p[2, 2] = 1.0
    p[2, 3] = 0.9  # inside (2, 2)'s 3x3 footprint: not a second pick
    p[7, 7] = 0.5
    assert best_cells(p, 2, 0).tolist() == [[2, 2], [2, 3]]
    (x0, y0), (x1, y1) = best_cells(p, 2, 1).tolist()
    assert abs(x0 - 2) <= 1 and abs(y0 - 2) <= 1 and abs(y0 - 3) <= 1  # holds both: 1.9
    assert abs(x1 - 7) <= 1 and abs(y1 - 7) <= 1


def test_the_particle_belief_keeps_each_target_whole_and_hands_over() -> None:
    sc = load_scenario("small")
    _, report, _, _ = make_world(sc, 3)
    b = ParticleBelief(sc, report, np.random.default_rng(0), n=300)
    assert np.isclose(b.p_map().sum(), b.w.sum()) and np.all(b.w == 1.0)
    f = np.ones(sc.shape)
    ix, iy = np.unravel_index(int(np.argmax(b.p_map())), sc.shape)
    f[ix, iy] = (1 - sc.p_d) / (1 - sc.p_f)
    before = b.p_map()[ix, iy]
    b.observe(f, np.zeros(sc.shape, dtype=bool))
    assert b.p_map()[ix, iy] < before  # a miss moves the mass off the cell
    assert np.isclose(b.p_map().sum(), b.w.sum())
    det = np.zeros(sc.shape, dtype=bool)
    det[ix, iy] = True
    b.observe(np.ones(sc.shape), det)
    assert b.p_map()[ix, iy] == 0.0  # handed over
    assert np.all((b.w >= 0) & (b.w <= 1))


def test_the_oracle_is_deterministic_and_finds_targets() -> None:
    sc = dataclasses.replace(load_scenario("small"), steps=80)
    a, b = run_oracle(sc, 6), run_oracle(sc, 6)
    assert np.array_equal(a.targets_found, b.targets_found)
    assert np.array_equal(a.trajectories, b.trajectories)
    assert a.targets_found[-1] >= 1 and a.coverage[-1] > 0
