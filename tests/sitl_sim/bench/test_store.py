"""The bench's runs on disk: an interrupted comparison resumes, a changed one does not, and a
damaged file is run again."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from autonomy.cli import main
from protocol.mission import load_scenario, resolve_search
from sitl_sim.bench.runner import Task, run_tasks
from sitl_sim.bench.store import RunStore, task_key

SC = dataclasses.replace(load_scenario("small"), steps=15, grid=(12, 12))


def test_stored_runs_come_back_identical_and_are_keyed_by_their_config(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "runs")
    t = Task("dmpc", 3, SC, resolve_search(SC))
    assert store.load(t) is None
    r = run_tasks([t], workers=1, on_task=store.save)["dmpc"][0]
    back = store.load(t)
    assert back is not None
    np.testing.assert_array_equal(back.coverage, r.coverage)
    assert back.targets_found.tolist() == r.targets_found.tolist()
    other = dataclasses.replace(t, search=resolve_search(SC, overrides={"horizon": 3}))
    assert task_key(other) != task_key(t) and store.load(other) is None
    store.path(t).write_bytes(b"not a pickle")  # damaged: run again, said in the log
    assert store.load(t) is None
    assert store.clear() == 1


def test_the_same_bench_again_resumes_every_run(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "--scenario", "small", "--grid", "12", "--steps", "15", "--seeds", "2",
            "--methods", "dmpc,greedy", "--workers", "1", "--no-progress", "--out",
            str(tmp_path)]
    assert main(argv) == 0
    first = json.loads((tmp_path / "summary.json").read_text())
    assert first["timing"]["runs_made"] == 4 and first["timing"]["runs_resumed"] == 0
    assert len(list((tmp_path / "runs").glob("*.pkl"))) == 4
    capsys.readouterr()
    assert main(argv) == 0
    assert "resuming: 4 of 4 runs" in capsys.readouterr().err
    second = json.loads((tmp_path / "summary.json").read_text())
    assert second["timing"]["runs_made"] == 0
    for m in ("dmpc", "greedy"):
        assert second["methods"][m]["targets_found"] == first["methods"][m]["targets_found"]
        assert second["methods"][m]["coverage"] == first["methods"][m]["coverage"]
    assert main([*argv, "--fresh"]) == 0
    assert json.loads((tmp_path / "summary.json").read_text())["timing"]["runs_made"] == 4
