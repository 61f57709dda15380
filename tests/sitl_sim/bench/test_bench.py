"""``swarm bench`` end to end on tiny scenarios, and the bench's reductions."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from autonomy.cli import main
from protocol.config import from_dict
from protocol.mission import ScenarioConfig, load_scenario, resolve_mission, resolve_search
from protocol.search import SearchConfig
from sitl_sim import fastsim
from sitl_sim.bench import runner, summary, sweep
from sitl_sim.bench.cli import _table

#: seeds of the small-scenario comparison (sized to run in ~15 s on 2 cores)
SMALL_SEEDS = 12


def test_cli_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b"
    rc = main([
        "bench", "--scenario", "small", "--steps", "25", "--seeds", "2", "--grid", "16x14",
        "--targets", "4", "--uavs", "2", "--horizon", "3", "--workers", "1",
        "--search-set", "lambda_coop=1.5", "--out", str(out), "--no-progress",
    ])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["methods"]) == {"dmpc", "dmpc-nopred", "lawnmower", "greedy"}
    for m in s["methods"].values():
        assert 0 <= m["targets_found"]["mean"] <= 4 and m["targets_found"]["std"] >= 0
        assert 0 < m["coverage"]["mean"] <= 2 * 25 / (16 * 14)
        assert 0 <= m["decision_ms"]["p50"] <= m["decision_ms"]["p99"]
        assert m["n_runs"] == 2
    assert s["wall_s"] > 0
    assert s["scenario"]["grid"] == [16, 14] and s["scenario"]["steps"] == 25
    assert s["search"]["horizon"] == 3 and s["search"]["lambda_coop"] == 1.5
    assert s["search"]["p_d"] == s["scenario"]["p_d"]
    rows = list(csv.DictReader((out / "curves.csv").open()))
    assert len(rows) == 4 * 25
    assert {r["method"] for r in rows} == set(s["methods"])
    for name in ("targets_found.png", "coverage.png", "trajectories_dmpc.png"):
        assert (out / name).stat().st_size > 1000
    text = capsys.readouterr().out
    assert "dmpc vs lawnmower" in text and "coverage" in text
    # how firm: on 2 seeds it says what 100 would give; on 100 it does not
    assert "on 2 seeds a paired s.e." in text and "100 seeds would bring that" in text
    s100 = {**s, "methods": {k: {**v, "n_runs": 100} for k, v in s["methods"].items()}}
    firm = [x for x in _table(s100).splitlines() if x.startswith("how firm")]
    assert firm and "on 100 seeds" in firm[0] and "would bring" not in firm[0], firm
    # the figures are the fast simulation's own, seed by seed (it is deterministic)
    sc = from_dict(ScenarioConfig, s["scenario"])
    cfg = from_dict(SearchConfig, s["search"])
    for name, m in s["methods"].items():
        direct = [fastsim.run(name, sc, cfg, seed) for seed in m["seeds"]]
        assert m["targets_found"]["per_seed"] == [float(r.targets_found[-1]) for r in direct]
        assert m["coverage"]["per_seed"] == [float(r.coverage[-1]) for r in direct]
        mean_cov = np.mean([r.coverage for r in direct], axis=0)
        got = [float(r["coverage_mean"]) for r in rows if r["method"] == name]
        np.testing.assert_allclose(got, mean_cov, rtol=1e-5)


@pytest.mark.slow
def test_cli_sweep_lambda(tmp_path: Path) -> None:
    rc = main([
        "bench", "--scenario", "small", "--steps", "15", "--seeds", "1", "--grid", "12",
        "--methods", "dmpc,lawnmower", "--workers", "1", "--sweep-lambda",
        "--out", str(tmp_path), "--no-progress",
    ])
    assert rc == 0
    sw = json.loads((tmp_path / "sweep.json").read_text())
    assert len(sw["points"]) == len(sweep.SWEEP_MULTIPLIERS)
    assert set(sw["methods"]) == {"dmpc", "lawnmower"}
    assert (tmp_path / "sweep.png").stat().st_size > 1000
    assert len(list(csv.reader((tmp_path / "sweep.csv").open()))) == 1 + len(sw["points"])


@pytest.mark.parametrize("argv", [
    ["--methods", "dmpc,spiral"],
    ["--search-set", "p_d=7"],
    ["--grid", "axb"],
    ["--scenario", "no-such-scenario"],
    ["--seeds", "0"],
    ["--scenario-set", "n_targetz=4"],
    ["--area", "/nonexistent/area.geojson"],
])
def test_cli_rejects_bad_input(argv: list[str], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--out", str(tmp_path), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err
    assert "swarm bench:" in err
    if argv[0] == "--scenario-set":
        assert "n_targetz" in err  # the field is named


def test_parallel_equals_serial() -> None:
    sc = dataclasses.replace(load_scenario("small"), steps=20, grid=(12, 12))
    cfg = resolve_search(sc, overrides={"horizon": 3})
    a = runner.run_bench(sc, cfg, ["dmpc", "lawnmower"], range(2), workers=1)
    b = runner.run_bench(sc, cfg, ["dmpc", "lawnmower"], range(2), workers=2)
    for m in a:
        for ra, rb in zip(a[m], b[m], strict=True):
            assert ra.seed == rb.seed
            np.testing.assert_array_equal(ra.trajectories, rb.trajectories)
            np.testing.assert_array_equal(ra.targets_found, rb.targets_found)


def test_summary_statistics() -> None:
    sc = dataclasses.replace(load_scenario("small"), steps=10, grid=(10, 10))
    cfg = resolve_search(sc, overrides={"horizon": 2})
    res = runner.run_bench(sc, cfg, ["lawnmower"], range(3), workers=1)
    s = summary.summarize(res, scenario=sc, search=cfg, wall_s=1.0, workers=1)
    found = [r.targets_found[-1] for r in res["lawnmower"]]
    m = s["methods"]["lawnmower"]
    assert m["targets_found"]["mean"] == pytest.approx(np.mean(found))
    assert m["targets_found"]["std"] == pytest.approx(np.std(found, ddof=1))
    assert m["decision_ms"]["n"] == 3 * 10 * sc.n_uavs


@pytest.mark.slow
def test_dmpc_finds_more_targets_than_greedy_and_lawnmower_on_small() -> None:
    """Issue 2's small-scenario check, at the core's default coefficients."""
    mission = resolve_mission("small")
    sc, cfg = mission.scenario, mission.search
    seeds = range(SMALL_SEEDS)
    res = runner.run_bench(sc, cfg, ["dmpc", "greedy", "lawnmower"], seeds, workers=2)
    mean = {m: np.mean([r.targets_found[-1] for r in rs]) for m, rs in res.items()}
    assert mean["dmpc"] > mean["greedy"], mean
    assert mean["dmpc"] > mean["lawnmower"], mean


def test_compare_paired_and_unpaired_standard_errors() -> None:
    def m(vals: list[float], seeds: list[int]) -> dict:
        v = np.asarray(vals)
        sd = float(v.std(ddof=1))
        return {"seeds": seeds, "targets_found": {
            "mean": float(v.mean()), "sem": sd / np.sqrt(v.size), "per_seed": vals}}

    s = {"dmpc": m([3.0, 5.0, 7.0], [0, 1, 2]), "greedy": m([2.0, 4.0, 7.0], [0, 1, 2]),
         "other": m([1.0, 2.0], [5, 6])}
    c = summary.compare(s)
    g = c["greedy"]
    assert g["margin"] == pytest.approx(2.0 / 3.0)
    assert g["se"] == pytest.approx(np.hypot(2.0 / np.sqrt(3), np.sqrt(19.0) / 3.0))
    # per-seed differences 1, 1, 0: sd 0.577, s.e. 0.333
    assert g["se_paired"] == pytest.approx(np.std([1, 1, 0], ddof=1) / np.sqrt(3))
    assert g["beats_paired"] and not g["beats"]
    assert (g["wins"], g["ties"], g["losses"]) == (2, 1, 0)
    assert c["other"]["se_paired"] is None  # different seeds: no pairing


def test_cli_area_keeps_every_method_inside_and_counts_coverage_over_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``swarm bench --area FILE.geojson``: the western half of a small grid; no method looks
    outside it, coverage is of its cells, the summary and the table say so."""
    sc = load_scenario("small")
    frame = sc.area_frame()
    nx, ny = sc.shape
    ring = [frame.ned_to_latlon(n * sc.cell_m, e * sc.cell_m)
            for n, e in [(0, 0), (0, nx // 2), (ny, nx // 2), (ny, 0), (0, 0)]]
    area = tmp_path / "west.geojson"
    area.write_text(json.dumps({"type": "Feature", "properties": {}, "geometry": {
        "type": "Polygon", "coordinates": [[[float(p[1]), float(p[0])] for p in ring]]}}))
    out = tmp_path / "b"
    rc = main(["bench", "--scenario", "small", "--steps", "30", "--seeds", "2",
               "--methods", "lawnmower,greedy", "--workers", "1", "--area", str(area),
               "--out", str(out), "--no-progress"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["area_cells"] == (nx // 2) * ny
    assert s["coverage_limit"] == pytest.approx(min(1.0, sc.n_uavs * 30 / s["area_cells"]))
    for name, m in s["methods"].items():
        assert m["looks_outside_area"] == 0, name
        assert 0 < m["coverage"]["mean"] <= s["coverage_limit"] + 1e-12
    assert "looks outside it: lawnmower 0, greedy 0" in capsys.readouterr().out
