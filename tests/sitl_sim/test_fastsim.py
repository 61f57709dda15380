"""Fast in-process simulation: determinism, shared truth across methods, invariants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autonomy.core import grid
from protocol.mission import entry_cells, load_scenario, resolve_search
from sitl_sim.fastsim import RunResult, run
from sitl_sim.oracle import run_oracle
from sitl_sim.truth.draw import make_world

SC = dataclasses.replace(load_scenario("small"), steps=60)
CFG = resolve_search(SC)


@pytest.fixture(scope="module")
def runs() -> dict[str, RunResult]:
    return {m: run(m, SC, CFG, seed=3) for m in ("dmpc", "lawnmower", "greedy", "dmpc-nopred")}


def test_same_seed_same_result(runs: dict[str, RunResult]) -> None:
    again = run("dmpc", SC, CFG, seed=3)
    a = runs["dmpc"]
    np.testing.assert_array_equal(a.targets_found, again.targets_found)
    np.testing.assert_array_equal(a.coverage, again.coverage)
    np.testing.assert_array_equal(a.trajectories, again.trajectories)
    np.testing.assert_array_equal(a.found_step, again.found_step)
    np.testing.assert_array_equal(a.final_p, again.final_p)
    assert a.confirmations == again.confirmations


def test_method_does_not_change_the_truth(runs: dict[str, RunResult]) -> None:
    ref = runs["dmpc"]
    for r in runs.values():
        np.testing.assert_array_equal(r.target_tracks_m, ref.target_tracks_m)
        np.testing.assert_array_equal(r.report_xy_m, ref.report_xy_m)
    other = run("lawnmower", SC, CFG, seed=4)
    assert not np.array_equal(other.target_tracks_m, ref.target_tracks_m)


def test_sensor_stream_redraws_only_the_sensor_noise(runs: dict[str, RunResult]) -> None:
    ref = runs["dmpc"]
    a = run("dmpc", SC, CFG, seed=3, sensor_stream=1)
    b = run("dmpc", SC, CFG, seed=3, sensor_stream=1)
    np.testing.assert_array_equal(a.final_p, b.final_p)  # a stream is reproducible
    # same world (targets, report, motion), other readings: another map
    np.testing.assert_array_equal(a.target_tracks_m, ref.target_tracks_m)
    np.testing.assert_array_equal(a.report_xy_m, ref.report_xy_m)
    assert not np.array_equal(a.final_p, ref.final_p)


def test_world_setup_report_is_stale() -> None:
    targets, report, _, _ = make_world(SC, 3)
    # the targets moved for report_age_s (1800 s at 3-5 m/s) after the report was taken
    drift = np.linalg.norm(targets.pos_m - report, axis=1)
    assert targets.t_s == pytest.approx(SC.report_age_s)
    assert drift.mean() > 2000.0


def test_result_shapes_and_invariants(runs: dict[str, RunResult]) -> None:
    n_u, steps = SC.n_uavs, SC.steps
    entry = entry_cells(SC)
    for r in runs.values():
        assert r.targets_found.shape == (steps,) and r.coverage.shape == (steps,)
        assert r.decision_s.shape == (steps * n_u,) and np.all(r.decision_s >= 0)
        assert r.trajectories.shape == (n_u, steps + 1, 2)
        assert r.target_tracks_m.shape == (steps + 1, SC.n_targets, 2)
        assert r.final_p.shape == SC.shape
        assert np.all(np.diff(r.targets_found) >= 0) and np.all(np.diff(r.coverage) >= 0)
        assert r.targets_found[-1] == (r.found_step >= 0).sum() <= SC.n_targets
        assert r.coverage[-1] <= steps * n_u / (SC.shape[0] * SC.shape[1])
        np.testing.assert_array_equal(r.trajectories[:, 0], entry)
        assert np.all(r.headings[:, 0] == 0)
        assert np.all(grid.in_area(r.trajectories[..., 0], r.trajectories[..., 1], SC.shape))
        # every step is one legal move: turn at most 45 degrees, then one cell along it
        dh = (np.diff(r.headings, axis=1) + 4) % 8 - 4
        assert np.all(np.abs(dh) <= 1)
        d = np.diff(r.trajectories, axis=1)
        np.testing.assert_array_equal(d, grid.DIRS[r.headings[:, 1:]])
        assert np.all((r.final_p > 0) & (r.final_p < 1))


def test_found_targets_were_under_a_uav(runs: dict[str, RunResult]) -> None:
    checked = 0
    for r in runs.values():
        for t in np.flatnonzero(r.found_step >= 0):
            checked += 1
            k = r.found_step[t]
            cell = np.floor(r.target_tracks_m[k, t] / SC.cell_m).astype(int)
            cell = np.minimum(cell, np.array(SC.shape) - 1)
            assert any(np.array_equal(cell, r.trajectories[i, k]) for i in range(SC.n_uavs))
    assert checked >= 2, "too few targets found for the check to mean anything"


def test_unknown_method() -> None:
    from protocol.config import ConfigError

    with pytest.raises(ConfigError, match="unknown"):
        run("spiral", SC, CFG, seed=0)


def test_in_a_search_area_every_method_looks_only_inside_it() -> None:
    """An L-shaped search area (the western half and a southern band): the UAVs enter inside
    it, no look of any method (the ceiling's included) falls outside, coverage is of the
    area's cells, and the lawnmower's is close to the area's physical limit."""
    nx, ny = SC.shape
    area = np.zeros(SC.shape, dtype=bool)
    area[: nx // 2, :] = True
    area[nx // 2:, : ny // 4] = True
    n_cells = int(area.sum())
    for m in ("dmpc", "dmpc-nopred", "greedy", "lawnmower", "oracle"):
        r = run_oracle(SC, 3, area) if m == "oracle" else run(m, SC, CFG, seed=3, area=area)
        assert r.looks_outside_area == 0, m
        assert r.area_cells == n_cells
        tr = r.trajectories
        assert area[tr[..., 0], tr[..., 1]].all(), m
        seen = np.zeros(SC.shape, dtype=bool)
        seen[tr[:, :-1, 0], tr[:, :-1, 1]] = True
        assert r.coverage[-1] == pytest.approx(seen.sum() / n_cells), m
        if m == "lawnmower":
            limit = SC.n_uavs * SC.steps / n_cells
            assert r.coverage[-1] > 0.9 * limit
    # without an area nothing is counted, and coverage is of the whole grid
    r = run("lawnmower", SC, CFG, seed=3)
    assert r.area_cells is None and r.looks_outside_area == 0


def test_every_step_reports_its_plans_and_looks_and_decisions_cost_cpu() -> None:
    seen: list[tuple[int, int, int]] = []
    r = run("dmpc", SC, CFG, seed=3,
            on_step=lambda k, plans, looks: seen.append((k, len(plans), len(looks))))
    assert [s[0] for s in seen] == list(range(SC.steps))
    assert all(n == SC.n_uavs and m >= SC.n_uavs for _, n, m in seen)
    assert r.decision_cpu_s is not None and r.decision_cpu_s.shape == r.decision_s.shape
    assert np.all(r.decision_cpu_s >= 0) and r.decision_cpu_s.sum() > 0
