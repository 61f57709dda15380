"""The mission definition every process loads: bundled scenarios, bad files, the step."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.errors import ConfigError, ScenarioError
from protocol.mission import decision_step, entry_cells, load_scenario, load_scenario_file


def test_bundled_scenarios_load() -> None:
    paper, search = load_scenario_file("paper")
    assert paper.shape == (80, 80) and paper.step_s == 25.0 and search == {}
    small = load_scenario("small", {"n_uavs": 2})
    assert small.shape == (40, 40) and small.n_uavs == 2
    assert entry_cells(small).tolist() == [[9, 0], [29, 0]]


def test_unknown_name_and_missing_file_are_scenario_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="bundled: \\['copter', 'paper', 'small'\\]"):
        load_scenario("no-such-scenario")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    assert issubclass(ScenarioError, ConfigError)  # the CLIs report it as a bad configuration


@pytest.mark.parametrize("text, match", [
    ("[scenario]\ngrid = [80, 80]\nn_targets = -1\n", "n_targets"),
    ("[scenario]\nbogus = 1\n", "unknown field"),
    ("[sceanrio]\n", "unknown table"),
    ("[scenario\n", "bad.toml"),
])
def test_bad_scenario_files_name_what_is_wrong(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_scenario(f)


def test_decision_step_is_exact_at_boundaries() -> None:
    step_s = 1000.0 / 30.0  # not a binary fraction
    for k in (0, 1, 7, 999, 10**6):
        assert decision_step(k * step_s, step_s) == k
    assert decision_step(3 * step_s - 1e-3, step_s) == 2
    assert decision_step(-1.0, step_s) == -1
